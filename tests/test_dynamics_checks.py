"""The run-based verification checks (energy, convergence, agreement, extremes) on tiny cases."""
from __future__ import annotations

import math

import pytest

from macromol.verification import dynamics
from macromol.verification.checks import CHECKS, VerifyOptions

TINY = ("load.angles_deg=[0.2,-0.1,0.05]", "grips.backlash_deg=0.1")


def test_every_check_of_the_issue_is_registered():
    assert list(CHECKS) == ["equilibrium", "stability", "energy", "convergence", "agreement", "continuum", "extremes"]


def test_vibration_case_observes_hht_second_order():
    (rec,) = dynamics._convergence_in_vibration(VerifyOptions(backends=("numba-hht",)))
    assert rec.verdict == "pass", rec
    orders = [v for k, v in rec.figures.items() if k.startswith("observed_order")]
    assert all(abs(p - 2.0) < 0.1 for p in orders), orders


def test_vibration_case_exposes_the_explicit_lagged_damping_as_first_order():
    """The explicit back end evaluates damping at v_{n-1/2} = (q_n - q_{n-1})/h (for stability):
    with damping in the model that is first order, and the check must say so (fail vs nominal 2)."""
    (rec,) = dynamics._convergence_in_vibration(VerifyOptions(backends=("numba-explicit",)))
    orders = [v for k, v in rec.figures.items() if k.startswith("observed_order")]
    assert all(0.8 < p < 1.3 for p in orders), orders
    assert rec.verdict == "fail"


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
            self.samples = pd.DataFrame({"t": [0.0, 1.0], "torque": [0.0, value]})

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
