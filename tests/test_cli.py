"""The command line as a user types it: figures with --json, one-line errors, exit codes."""
from __future__ import annotations

import json
import math

import pytest

from macromol.cli import main

SHOW_KEYS = {"particles", "lattice", "spacing_mm", "particle_mass_kg", "roots_mm", "pairs_interacting",
             "pair_candidates", "contact_candidates", "elastic", "saint_venant_Nm_per_rad", "critical_dt_s", "segments"}
RUN_KEYS = {"backend", "status", "wall_s", "compile_s", "steps", "modes_seen", "peak_torque_Nm",
            "residual_twist_deg", "energy_residual_rel", "outputs"}


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_scenes_lists_the_bundled_five(capsys):
    code, out, _ = run_cli(capsys, "scenes", "--json")
    assert code == 0
    assert {r["name"] for r in json.loads(out)} == {"reversed-torsion", "one-way-torsion", "clamped-torsion", "reversed-torsion-plastic",
                                                 "reversed-torsion-stick"}


@pytest.mark.parametrize("lattice,particles,pairs", [("16", 16, 72), ("63", 63, 434), ("160", 160, 1320)])
def test_show_json_figures(capsys, lattice, particles, pairs):
    code, out, _ = run_cli(capsys, "show", "reversed-torsion", "--lattice", lattice, "--json")
    assert code == 0
    info = json.loads(out)
    assert SHOW_KEYS <= set(info)
    assert info["particles"] == particles and info["pairs_interacting"] == pairs
    assert info["elastic"]["C44_GPa"] == pytest.approx(26.5, rel=1e-9)
    assert info["elastic"]["C12_GPa"] == pytest.approx(info["elastic"]["C44_GPa"], rel=1e-12)
    assert 1e-7 < info["critical_dt_s"] < 1e-6
    assert [s["mode"] for s in info["segments"]] == list(range(1, 10))
    assert len(info["roots_mm"]) == 7 and info["roots_mm"][0] == pytest.approx(info["spacing_mm"])


def test_show_saint_venant_value(capsys):
    _, out, _ = run_cli(capsys, "show", "--json")
    info = json.loads(out)
    # β G a⁴ / L with β = 0.1406, G = 26.5 GPa, a = 10 mm, L = 30 mm
    assert info["saint_venant_Nm_per_rad"] == pytest.approx(0.1406 * 26.5e9 * 0.01**4 / 0.03, rel=1e-9)


@pytest.mark.parametrize("argv,needle", [
    (["show", "--lattice", "8x3x3"], "lattice.size = '8x3x3' is not cubic"),
    (["show", "--set", "material.s=1.2"], "material.s = 1.2"),
    (["show", "--set", "material.shear_modulus_Gpa=20"], "did you mean 'material.shear_modulus_GPa'"),
    (["show", "no-such-scene"], "no-such-scene"),
    (["run", "--backend", "numba-hhtt"], "did you mean 'numba-hht'"),
    (["run", "clamped-torsion", "--option", "bogus=1"], "unknown option 'bogus'"),
], ids=["lattice", "s", "key", "scene", "backend", "option"])
def test_bad_input_is_one_line_exit_2(capsys, argv, needle):
    code, out, err = run_cli(capsys, *argv)
    assert code == 2
    assert needle in err
    assert err.count("\n") == 1 and err.startswith("macromol: error: ")


def test_run_json_has_the_figures_and_writes_files(capsys, tmp_path):
    out_dir = tmp_path / "r"
    code, out, err = run_cli(capsys, "run", "clamped-torsion", "--set", "load.angles_deg=[1.0]", "--time-scale", "20",
                             "--out", str(out_dir), "--json")
    assert code == 0, err
    s = json.loads(out)
    assert RUN_KEYS <= set(s)
    assert s["status"] == "completed" and s["modes_seen"] == [2, 3]
    assert s["peak_torque_Nm"]["2"] > 0 and math.isfinite(s["energy_residual_rel"])
    assert (out_dir / "samples.parquet").exists() and json.loads((out_dir / "run.json").read_text())["status"] == "completed"


def test_run_time_scale_warns_when_not_quasi_static(capsys, tmp_path):
    code, out, err = run_cli(capsys, "run", "clamped-torsion", "--set", "load.angles_deg=[1.0]", "--time-scale", "30000",
                             "--out", str(tmp_path / "fast"), "--json")
    s = json.loads(out)
    assert s["max_kinetic_ratio"] > 0.05
    assert "not quasi-static" in err


def _completes_the_reversed_torsion(s):
    assert s["status"] == "completed", s
    assert s["modes_seen"] == list(range(1, 10))
    peaks = s["peak_torque_Nm"]
    assert set(peaks) == {"2", "5", "8"}
    # torsion forward, backward, forward again: alternating signs, the reverse below the first
    assert peaks["2"] > 0 > peaks["5"] and peaks["8"] > 0
    assert abs(peaks["5"]) < peaks["2"]
    assert set(s["residual_twist_deg"]) == {"3", "6", "9"}
    assert s["energy_residual_rel"] < 1e-2


def test_run_with_no_argument_completes_the_nine_modes(capsys, tmp_path, monkeypatch):
    """The README's first command: the bundled scene, default lattice (16) and back end."""
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(capsys, "run", "--json", "--no-progress")
    assert code == 0, err
    s = json.loads(out)
    assert s["backend"] == "numba-hht"
    _completes_the_reversed_torsion(s)


@pytest.mark.parametrize("lattice", ["63", pytest.param("160", marks=pytest.mark.slow)])
def test_hht_completes_the_nine_modes_on_the_finer_lattices(capsys, tmp_path, lattice):
    code, out, err = run_cli(capsys, "run", "reversed-torsion", "--lattice", lattice, "--out", str(tmp_path / "r"),
                             "--json", "--no-progress")
    assert code == 0, err
    _completes_the_reversed_torsion(json.loads(out))


def test_run_warns_at_a_loose_scipy_rtol_with_contact(capsys, tmp_path):
    """rtol 1e-4 stalled Radau and switched BDF/LSODA modes on noise on the reversed scene."""
    code = main(["run", "reversed-torsion", "--backend", "scipy-radau", "--tol", "1e-4", "--max-wall", "0.5",
                 "--json", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code in (0, 1)
    assert "warning" in err and "rtol = 0.0001" in err and "1e-6" in err, err


def test_run_warns_when_its_energy_ledger_does_not_close(capsys, tmp_path):
    """scipy-dop853 at rtol 1e-3 on a contact case: the torque curve looks fine, the ledger
    misses by ~100 % (energy pumped into the stiffest modes, taken out by pair damping);
    the run says so, in the JSON and on stderr. HHT at its default closes it: no warning."""
    case = ["one-way-torsion", "--set", "load.angles_deg=[0.1]", "--set", "grips.backlash_deg=0.02",
            "--set", "contact.stiction_velocity_mm_s=100", "--set", "output.sample_angle_deg=0.01", "--json", "--no-progress"]
    code, out, err = run_cli(capsys, "run", *case, "--backend", "scipy-dop853", "--tol", "1e-3",
                             "--option", "events=false", "--out", str(tmp_path / "dop"))
    s = json.loads(out)
    assert code == 0 and s["energy_residual_rel"] > 0.1
    assert any("energy ledger misses" in w for w in s["warnings"]) and "energy ledger misses" in err
    code, out, err = run_cli(capsys, "run", *case, "--out", str(tmp_path / "hht"))
    s = json.loads(out)
    assert code == 0 and s["energy_residual_rel"] < 1e-2 and "ledger" not in err and "warnings" not in s


# ---------------------------------------------------------------- issue 16: odd p said up front
@pytest.mark.parametrize("p,warned", [(0, False), (1, True), (2, False), (3, True)])
def test_show_warns_about_odd_p_before_any_run(capsys, p, warned):
    code, out, err = run_cli(capsys, "show", "--set", f"material.p={p}", "--json")
    assert code == 0
    warnings = json.loads(out)["warnings"]
    if warned:
        assert len(warnings) == 1 and f"material.p = {p} is odd" in warnings[0]
        assert "unstable in compression" in warnings[0] and "even p" in warnings[0]  # the reason, and what is safe
        assert f"macromol: warning: material.p = {p} is odd" in err
    else:
        assert warnings == [] and "warning" not in err


def test_run_warns_about_odd_p_before_the_run_starts(capsys, tmp_path, monkeypatch):
    from macromol.backends.base import Backend

    seen = {}
    original = Backend.run

    def run(self, *args, **kwargs):  # what the user had been told when the run began
        seen["err"] = capsys.readouterr().err
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Backend, "run", run)
    code, out, err = run_cli(capsys, "run", "clamped-torsion", "--set", "material.p=1", "--set", "load.angles_deg=[0.01]",
                             "--json", "--no-progress", "--out", str(tmp_path / "p1"))
    assert "macromol: warning: material.p = 1 is odd" in seen["err"]
    s = json.loads(out)
    assert any("material.p = 1 is odd" in w for w in s["warnings"])
