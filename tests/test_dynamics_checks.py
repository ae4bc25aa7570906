"""The run-based verification checks (energy, convergence, agreement, extremes) on tiny cases."""
from __future__ import annotations

import math

import pytest

from macromol.core.columns import COL

from macromol.verification import dynamics
from macromol.verification.records import VerifyOptions
from macromol.verification.registry import CHECKS

TINY = ("load.angles_deg=[0.2,-0.1,0.05]", "grips.backlash_deg=0.1")


def test_every_check_of_the_issue_is_registered():
    assert list(CHECKS) == ["equilibrium", "stability", "energy", "convergence", "agreement", "continuum", "extremes", "plasticity", "slider", "staircase", "claims"]


def test_vibration_case_observes_hht_second_order():
    (rec,) = dynamics._convergence_in_vibration(VerifyOptions(backends=("numba-hht",)))
    assert rec.verdict == "pass", rec
    orders = [v for k, v in rec.figures.items() if k.startswith("observed_order")]
    assert all(abs(p - 2.0) < 0.1 for p in orders), orders


def test_vibration_case_observes_the_explicit_second_order():
    """Damping at the midpoint velocity extrapolated to the step's end: order 2 with damping."""
    (rec,) = dynamics._convergence_in_vibration(VerifyOptions(backends=("numba-explicit",)))
    orders = [v for k, v in rec.figures.items() if k.startswith("observed_order")]
    assert all(abs(p - 2.0) < 0.2 for p in orders), orders
    assert rec.verdict == "pass", rec


def test_vibration_case_exposes_lagged_damping_as_first_order(monkeypatch):
    """With damping at v_{n-1/2} = (q_n - q_{n-1})/h (central difference's rule, the option
    ``damping_velocity="lagged"``) the method is first order, and the check must say so."""
    import dataclasses

    from macromol.backends.numba_explicit import NumbaExplicit

    lagged = dataclasses.replace(NumbaExplicit.options["damping_velocity"], default="lagged")
    monkeypatch.setitem(NumbaExplicit.options, "damping_velocity", lagged)
    (rec,) = dynamics._convergence_in_vibration(VerifyOptions(backends=("numba-explicit",)))
    orders = [v for k, v in rec.figures.items() if k.startswith("observed_order")]
    assert all(0.8 < p < 1.3 for p in orders), orders
    assert rec.verdict == "fail"


def test_explicit_blows_up_just_above_its_own_damped_critical_step():
    """The damped limit comes from the scheme's own amplification matrix: runs at 0.95× the
    predicted step complete, at 1.1× they diverge (both damping-velocity rules)."""
    from macromol.backends import get_backend
    from macromol.verification.records import case_model

    m = case_model("clamped-torsion", "16", ["load.angles_deg=[0.2]", "load.time_scale=100"])
    E = get_backend("numba-explicit")
    for rule in ("extrapolated", "lagged"):
        probe = E(m, damping_velocity=rule)
        probe.prepare()
        crit = probe.dt_critical_damped
        assert E(m, dt=0.95 * crit, unsafe_dt=True, damping_velocity=rule).run().ok, rule
        assert E(m, dt=1.1 * crit, unsafe_dt=True, damping_velocity=rule).run().status == "diverged", rule


def test_agreement_compares_integrators_on_one_controller():
    """scipy locates contact / zero torque natively; in the agreement check it switches at
    control instants like the others (else the pair differs by the controller's angle
    resolution: 1.4 % on the short case), and that difference is reported on its own."""
    opts = VerifyOptions(lattices=("16",), backends=("numba-hht", "scipy-radau"), overrides=TINY)
    records = dynamics.agreement(opts)
    radau = next(r for r in records if r.case.get("backend") == "scipy-radau")
    assert radau.case["events"] is False
    pair = next(r for r in records if r.case.get("pair") == "numba-hht vs scipy-radau")
    assert pair.verdict == "pass" and pair.figures["curve_distance"] < 1e-4, pair
    located = next(r for r in records if "event location" in r.case.get("pair", ""))
    assert located.figures["curve_distance"] > 10 * pair.figures["curve_distance"], (located, pair)


def test_own_cases_keep_only_the_material_overrides():
    """A user's schedule/grip overrides are for their scene; the checks' own cases on the
    clamped scene take the material ones (a grip override used to fail there)."""
    from macromol.verification.records import material_overrides

    given = ("load.angles_deg=[0.4,-0.2,0.1]", "grips.backlash_deg=0.1", "material.s=0.8", "contact.friction=0.3")
    assert material_overrides(given) == ["material.s=0.8", "contact.friction=0.3"]
    (rec,) = dynamics._convergence_in_vibration(VerifyOptions(backends=("numba-hht",), overrides=given))
    assert rec.verdict == "pass", rec


def test_a_run_cut_by_the_wall_cap_is_unfinished_not_failed():
    opts = VerifyOptions(lattices=("16",), backends=("numba-hht", "numba-explicit"), overrides=TINY, run_wall_s=0.3)
    records = dynamics.agreement(opts)
    explicit = next(r for r in records if r.case.get("backend") == "numba-explicit")
    assert explicit.verdict == "unfinished" and "wall" in explicit.note.lower(), explicit
    (pair,) = [r for r in records if "pair" in r.case]
    assert pair.verdict == "unfinished", pair
    # with a larger cap the cut run is made again, not reused
    records = dynamics.agreement(VerifyOptions(lattices=("16",), backends=("numba-hht", "numba-explicit"), overrides=TINY))
    (pair,) = [r for r in records if "pair" in r.case]
    assert pair.verdict == "pass", pair


def test_energy_and_agreement_on_a_tiny_schedule():
    opts = VerifyOptions(lattices=("16",), backends=("numba-hht",), overrides=TINY)
    (rec,) = dynamics.energy(opts)
    assert rec.verdict == "pass", rec
    residuals = [v for k, v in rec.figures.items() if k.startswith("residual_rel")]
    assert len(residuals) == 3 and all(math.isfinite(r) and r < 1e-2 for r in residuals)
    records = dynamics.agreement(opts)
    assert [r.verdict for r in records] == ["info"]  # one back end: no pair to compare


def test_extreme_outcomes_are_classified():
    class R:  # the four outcomes of a run the extremes check tells apart
        def __init__(self, status, message, value=0.0):
            import pandas as pd

            self.status, self.message = status, message
            self.samples = pd.DataFrame({COL.t: [0.0, 1.0], COL.torque: [0.0, value]})

        @property
        def ok(self):
            return self.status == "completed"

    assert dynamics._outcome(R("completed", "")) == "runs"
    assert dynamics._outcome(R("diverged", "diverged at t = 0.1 s: kinetic energy; try a smaller dt")) == "stops"
    assert dynamics._outcome(R("wall-limit", "wall-limit at t = 1 s")) == "hangs"
    assert dynamics._outcome(R("completed", "", float("nan"))) == "silent-nan"


def test_verify_cli_rejects_unknown_words_and_backends(capsys):
    from macromol.cli import main

    assert main(["verify", "energyy"]) == 2
    assert "neither a check nor a scene" in capsys.readouterr().err
    assert main(["verify", "energy", "--backend", "numba-hhtt"]) == 2
    assert "numba-hht" in capsys.readouterr().err


def test_a_back_end_that_does_not_model_the_case_is_reported_not_run():
    # "--backend all" with lammps (elastic-stick friction not modelled) and heyoka (no staircase): each is
    # an "info" record saying why, and the others still run (issue 19's merge)
    from macromol.verification.dynamics import _refusal
    from macromol.verification.staircase import LAW_OVERRIDES

    assert "contact.friction_law = 'elastic-stick'" in _refusal("lammps", "reversed-torsion-stick", "16", ())
    assert _refusal("lammps", "reversed-torsion", "16", ()) is None  # the socket scene (issue 19)
    assert _refusal("lammps", "clamped-torsion", "16", ()) is None
    assert _refusal("numba-hht", "reversed-torsion", "16", ()) is None
    assert "staircase" in _refusal("heyoka", "reversed-torsion-plastic", "16", LAW_OVERRIDES["staircase"])
