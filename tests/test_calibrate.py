"""Calibration of (A0, eta0) against measured curves (issue 9): CSV validation, objective,
pre-calibration, and twin experiments where the model plays the testing machine."""
from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from macromol import calibrate as C
from macromol.cli import main
from macromol.core import build_model, load_scene
from macromol.core.statics import static_torsional_stiffness

DATA = Path(__file__).parent / "data"

#: the twin experiment's schedule: the short reversed case (+1/−0.6/+0.3°) without backlash,
#: ten times the paper's rate, where the pair damping shows in the curve (see
#: docs/calibration.md: at the physical rate d(curve)/d(ln eta0) is ~1e-5 of d(curve)/d(ln A0);
#: with backlash the contact impact makes the curve jump with eta0 at any faster rate)
TWIN = ("load.angles_deg=[1.0,-0.6,0.3]", "grips.backlash_deg=0", "load.initial_backlash=false",
        "load.time_scale=10", "output.sample_angle_deg=0.01")
#: the same schedule at the physical rate (quasi-static)
PHYSICAL = ("load.angles_deg=[1.0,-0.6,0.3]", "grips.backlash_deg=0", "load.initial_backlash=false",
            "output.sample_angle_deg=0.01")
A_TRUE, ETA_TRUE = 2.0e13, 1.0e7


def write(tmp_path, text, name="exp.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def elastic_loop_csv(k=100.0, peak=1.0, n=21, specimen=None, backlash=0.0, mode_column=True, scale=1.0):
    """A linear-elastic reversed loop +peak / −0.6 peak, torque k·(elastic twist), as a machine
    records it: the raw angle includes the free travel b of the initial backlash (0 → b) and
    of the crossing (b → −b) at zero torque."""
    b = backlash
    rows = []  # (mode, raw angle, torque)
    if b:
        rows += [(1, t, 0.0) for t in np.linspace(0.0, b, 5)]
    rows += [(2, b + e, k * e) for e in np.linspace(0, peak, n)]
    rows += [(3, b + e, k * e) for e in np.linspace(peak, 0, n)[1:]]
    if b:
        rows += [(4, t, 0.0) for t in np.linspace(b, -b, 6)[1:]]
    rows += [(5, -b + e, k * e) for e in np.linspace(0, -0.6 * peak, n)[1:]]
    rows += [(6, -b + e, k * e) for e in np.linspace(-0.6 * peak, 0, n)[1:]]
    head = (["specimen"] if specimen else []) + (["mode"] if mode_column else []) + ["twist_deg", "torque_Nm"]
    lines = [",".join(head)]
    for m, t, T in rows:
        cells = ([specimen] if specimen else []) + ([str(m)] if mode_column else []) + [f"{t:.9g}", f"{scale * T:.9g}"]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- CSV: bad input
@pytest.mark.parametrize("text,needle", [
    ("", "is empty"),
    ("# only a comment\n\n", "is empty"),
    ("twist_deg,torque_Nm\n", "no data rows"),
    ("twist_deg,mode\n0.1,2\n", "no column 'torque_Nm'"),
    ("twist_deg,torque_Nm,temperature\n0.1,2,20\n", "column 'temperature'"),
    ("twist_deg,torque_Nmm\n0.1,2000\n", "N·mm"),
    ("twist_rad,torque_Nm\n0.1,2\n", "radians"),
    ("twist_deg,torque_Nm\n0,0\n0.1,abc\n", "row 3, column torque_Nm: 'abc' is not a number"),
    ("twist_deg,torque_Nm\n0,0\nnan,1\n", "row 3, column twist_deg: 'nan' is not finite"),
    ("twist_deg,torque_Nm\n0,0\n0.1\n", "row 3: 1 fields"),
    ("twist_deg,torque_Nm,mode\n0,0,2\n0.1,1,10\n", "row 3, column mode: '10'"),
    ("twist_deg,torque_Nm,mode\n0,0,2\n0.1,1,3\n0.05,0.5,2\n", "row 4 (specimen '1'): mode 2 after mode 3"),
    ("twist_deg,torque_Nm,mode\n0,0,2\n0.1,10,2\n0.2,20,2\n0.15,15,2\n0.3,30,2\n",
     "row 5 (specimen '1', mode 2): twist 0.15° after 0.2°; twist must be monotonic within a mode"),
    ("twist_deg,torque_Nm,specimen\n0,0,\n", "column specimen: empty"),
])
def test_bad_csv_is_one_clear_error(tmp_path, text, needle):
    with pytest.raises(ValueError) as e:
        C.read_experiment(write(tmp_path, text))
    msg = str(e.value)
    assert needle in msg and "\n" not in msg


def test_unreadable_file_names_the_path(tmp_path):
    with pytest.raises(ValueError, match="cannot read experiment file"):
        C.read_experiment(tmp_path / "missing.csv")


def test_unit_check_catches_torque_in_Nmm_and_twist_in_rad(tmp_path):
    scene = load_scene("reversed-torsion", lattice="16")
    k_sv = build_model(scene).saint_venant * math.pi / 180  # N·m/deg of the part
    ok = C.read_experiment(write(tmp_path, elastic_loop_csv(k=2 * k_sv), "ok.csv"))
    assert C.check_units(ok, scene)["1"] == pytest.approx(2.0, rel=1e-6)
    nmm = C.read_experiment(write(tmp_path, elastic_loop_csv(k=2 * k_sv, scale=1000.0), "nmm.csv"))
    with pytest.raises(ValueError, match=r"2e\+03× the Saint-Venant.*N·mm"):
        C.check_units(nmm, scene)
    rad = C.read_experiment(write(tmp_path, elastic_loop_csv(k=2 * k_sv * 180 / math.pi), "rad.csv"))
    with pytest.raises(ValueError, match="radians"):
        C.check_units(rad, scene)


def test_cli_bad_csv_is_exit_2_with_one_line(tmp_path, capsys):
    p = write(tmp_path, "twist_deg,torque_Nm\n0,0\n0.1,oops\n")
    code = main(["calibrate", "reversed-torsion", "--experiment", str(p), "--scheduler", "serial", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("macromol: error: ") and "row 3, column torque_Nm" in err and err.count("\n") == 1


# ---------------------------------------------------------------------------- CSV: reading
def test_mode_column_backlash_removed_as_the_paper_does(tmp_path):
    exp = C.read_experiment(write(tmp_path, elastic_loop_csv(k=50.0, backlash=0.25)))
    assert [b.index for b in exp.branches] == [0, 1, 2]  # 2 | 3 (+4 removed) + 5 | 6
    # the initial backlash (0.25° to contact) and the 0.5° crossing are taken out of the twist:
    # what is left is the elastic twist, T = k·twist on every branch
    assert exp.backlash_removed_deg["1"] == pytest.approx(0.25 + 0.5, rel=1e-9)
    for b in exp.branches:
        np.testing.assert_allclose(b.torque, 50.0 * b.twist, atol=1e-9)
    assert exp.branches[0].twist[0] == pytest.approx(0.0, abs=1e-12)
    assert exp.branches[1].twist.min() == pytest.approx(-0.6, abs=1e-9)


def test_reversals_and_backlash_flag_without_mode_column(tmp_path):
    text = elastic_loop_csv(k=50.0, backlash=0.25, mode_column=False)
    exp = C.read_experiment(write(tmp_path, text), backlash=True)
    assert [b.index for b in exp.branches] == [0, 1, 2]
    for b in exp.branches:  # once the zero-torque stretches are out, the loop is T = k·twist again
        np.testing.assert_allclose(b.torque, 50.0 * b.twist, atol=1e-7)
    kept = C.read_experiment(write(tmp_path, text, "b.csv"), backlash=False)
    assert kept.backlash_removed_deg["1"] == 0.0
    assert sum(len(b.twist) for b in kept.branches) > sum(len(b.twist) for b in exp.branches)


def test_specimens_twist_factor_and_the_sample_file():
    exp = C.read_experiment(DATA / "sample_experiment.csv")
    assert exp.specimens == ["A", "B"] and exp.modes_given
    assert [b.index for b in exp.of("A")] == [0, 1, 2, 3]
    third = C.read_experiment(DATA / "sample_experiment.csv", twist_factor=1 / 3)
    assert third.branches[0].twist.max() == pytest.approx(exp.branches[0].twist.max() / 3, rel=1e-12)
    with pytest.raises(ValueError, match="twist_factor"):
        C.read_experiment(DATA / "sample_experiment.csv", twist_factor=0.0)


# ---------------------------------------------------------------------------- objective
def test_objective_is_the_relative_L2_distance_over_twist(tmp_path):
    exp = C.read_experiment(write(tmp_path, elastic_loop_csv(k=80.0)))
    obj = C.Objective(exp, points=300)
    own = {b.index: (b.twist, b.torque) for b in exp.branches}
    assert np.linalg.norm(obj.residual(own)) == pytest.approx(0.0, abs=1e-14)
    # a curve 3 % stiffer: the distance is 0.03 × RMS(T) / peak over the grid, analytically
    stiffer = {i: (tw, 1.03 * T) for i, (tw, T) in own.items()}
    T_grid = np.concatenate([g[3] for g in obj.grids])
    expect = 0.03 * math.sqrt(np.mean(T_grid**2)) / exp.peak_torque
    assert np.linalg.norm(obj.residual(stiffer)) == pytest.approx(expect, rel=1e-9)
    # one grid spacing: points in proportion to each branch's twist span (≈ 1 : 1.55 : 0.57)
    counts = [len(g[2]) for g in obj.grids]
    spans = np.array([b.span for b in exp.branches])
    assert sum(counts) == obj.n == 300
    np.testing.assert_allclose(counts, 300 * spans / spans.sum(), atol=0.5)
    # a branch the model never reached counts as zero torque
    missing = {0: own[0], 1: own[1]}
    e = obj.errors(missing)
    np.testing.assert_allclose(e[-counts[2]:], -obj.grids[2][3] / exp.peak_torque)


def test_scatter_of_two_specimens(tmp_path):
    a = elastic_loop_csv(k=80.0, specimen="a")
    b = elastic_loop_csv(k=80.0 * 1.02, specimen="b").split("\n", 1)[1]
    exp = C.read_experiment(write(tmp_path, a + b))
    sc = C.Objective(exp).scatter()
    # curves T and 1.02 T: each deviates 1 % from the mean 1.01 T
    T = np.concatenate([np.interp(np.linspace(br.twist.min(), br.twist.max(), 100), np.sort(br.twist),
                                  br.torque[np.argsort(br.twist)]) for br in exp.of("a")])
    assert sc["rms_rel"] == pytest.approx(0.01 * math.sqrt(np.mean(T**2)) / exp.peak_torque, rel=1e-6)


# ---------------------------------------------------------------------------- pre-calibration
def test_precalibration_inverts_saint_venant_and_the_lattice_stiffness(tmp_path):
    scene = load_scene("reversed-torsion", lattice="16")
    glued = scene.replace(grips=dataclasses.replace(scene.grips, kind="glued", backlash=0.0),
                          load=dataclasses.replace(scene.load, initial_backlash=False))
    A_true = 1.7e13
    k = static_torsional_stiffness(build_model(C.with_material(glued, A_true, 5e3)))  # N·m/rad
    exp = C.read_experiment(write(tmp_path, elastic_loop_csv(k=k * math.pi / 180)))
    pre = C.precalibrate(exp, scene, damping_ratio=0.3)
    assert pre["A0"] == pytest.approx(A_true, rel=1e-6)
    # the eta0 start gives the highest lattice mode the damping ratio asked for
    m = build_model(C.with_material(scene, pre["A0"], pre["eta0"]))
    assert C.top_mode_damping_ratio(m) == pytest.approx(0.3, rel=1e-9)
    with pytest.raises(ValueError, match="damping_ratio"):
        C.precalibrate(exp, scene, damping_ratio=-1)


# ---------------------------------------------------------------------------- fits
def test_one_parameter_recovery_at_the_physical_rate(tmp_path):
    """eta0 held; A0 from a start 2× too low, on the quasi-static curve where A0 alone matters."""
    scene = load_scene("reversed-torsion", overrides=list(PHYSICAL), lattice="16")
    C.synthesize_experiment(scene, A_TRUE, 5e3, tmp_path / "phys.csv", noise_rel=0.005, seed=3)
    exp = C.read_experiment(tmp_path / "phys.csv")
    rep = C.calibrate(scene, exp, start={"A0": A_TRUE / 2, "eta0": 5e3}, fix=["eta0"], scheduler="serial",
                      out=tmp_path / "out", progress=False, plot=False, max_evals=15)
    assert rep["status"] == "completed" and rep["fitted_parameters"] == ["A0"]
    assert rep["fitted"]["A0_Pa"] == pytest.approx(A_TRUE, rel=0.01)
    assert rep["fitted"]["eta0_Pa_s"] == 5e3
    log = (tmp_path / "out" / "evaluations.jsonl").read_text().splitlines()
    assert len(log) == rep["evaluations"]["total"]
    assert json.loads((tmp_path / "out" / "calibration.json").read_text())["fitted"]["A0_Pa"] == rep["fitted"]["A0_Pa"]


def test_damping_is_not_identifiable_at_the_physical_rate(tmp_path):
    """The physics caution, measured: quasi-static curve, both free → eta0 flagged, A0 still found."""
    scene = load_scene("reversed-torsion", overrides=list(PHYSICAL), lattice="16")
    C.synthesize_experiment(scene, A_TRUE, 5e3, tmp_path / "phys.csv", noise_rel=0.005, seed=4)
    rep = C.calibrate(scene, C.read_experiment(tmp_path / "phys.csv"), start={"A0": A_TRUE / 2, "eta0": 5e3 * 3},
                      scheduler="serial", progress=False, max_evals=12)
    u = rep["uncertainty"]
    assert u["identifiable"] == {"A0": True, "eta0": False}
    assert u["sensitivity_rms_rel_per_ln"]["eta0"] < 1e-2 * u["sensitivity_rms_rel_per_ln"]["A0"]
    assert abs(u["profile"]["eta0"]["high"]["delta_chi2"]) < 4 or u["std_ln"]["eta0"] > 0.5
    assert any("eta0 is not identifiable" in w for w in rep["warnings"])
    assert rep["fitted"]["A0_Pa"] == pytest.approx(A_TRUE, rel=0.01)


@pytest.mark.parametrize("lattice", ["16", pytest.param("63", marks=pytest.mark.slow)])
def test_twin_experiment_recovers_A_and_f(tmp_path, capsys, lattice):
    """Issue 9's criterion: known (A0, eta0), 0.5 % torque noise, start 2× / 3× away, both within 5 %.

    Through the command line, as a researcher would run it.
    """
    scene = load_scene("reversed-torsion", overrides=list(TWIN), lattice=lattice)
    C.synthesize_experiment(scene, A_TRUE, ETA_TRUE, tmp_path / "twin.csv", noise_rel=0.005, seed=1)
    argv = ["calibrate", "reversed-torsion", "--lattice", lattice, "--experiment", str(tmp_path / "twin.csv"),
            "--start-A0", str(A_TRUE / 2 / 1e9), "--start-eta0", str(ETA_TRUE * 3), "--scheduler", "serial",
            "--out", str(tmp_path / "out"), "--json"]
    for o in TWIN:
        argv += ["--set", o]
    code = main(argv)
    out, _ = capsys.readouterr()
    rep = json.loads(out)
    assert code == 0, rep["warnings"]
    assert rep["fitted"]["A0_Pa"] == pytest.approx(A_TRUE, rel=0.05)
    assert rep["fitted"]["eta0_Pa_s"] == pytest.approx(ETA_TRUE, rel=0.05)
    assert rep["uncertainty"]["identifiable"] == {"A0": True, "eta0": True}
    # the fit reaches the noise floor: 0.5 % noise, linearly interpolated on the grid
    assert rep["residual"]["rms_rel"] < 0.006 < rep["residual"]["start_rms_rel"]
    # the raw per-lattice values of eq. (3): A = A0 l^-(p+5), f = eta0 l
    l = rep["spacing_mm"] * 1e-3
    assert rep["fitted"]["raw"]["A"] == pytest.approx(rep["fitted"]["A0_Pa"] * l**-5, rel=1e-12)
    assert rep["fitted"]["raw"]["f_N_s_per_m"] == pytest.approx(rep["fitted"]["eta0_Pa_s"] * l, rel=1e-12)
    assert (tmp_path / "out" / "overlay.png").stat().st_size > 1000
    assert len((tmp_path / "out" / "evaluations.jsonl").read_text().splitlines()) == rep["evaluations"]["total"]


@pytest.mark.slow
def test_dask_evaluations_reproduce_the_serial_fit(tmp_path):
    """The Jacobian columns on a LocalCluster of the sweep runner give the serial answer exactly."""
    pytest.importorskip("dask.distributed")
    scene = load_scene("reversed-torsion", overrides=list(TWIN), lattice="16")
    C.synthesize_experiment(scene, A_TRUE, ETA_TRUE, tmp_path / "twin.csv", noise_rel=0.005, seed=2)
    exp = C.read_experiment(tmp_path / "twin.csv")
    kw = dict(start={"A0": A_TRUE / 2, "eta0": ETA_TRUE * 3}, progress=False, plot=False, max_evals=6)
    serial = C.calibrate(scene, exp, scheduler="serial", **kw)
    dask = C.calibrate(scene, exp, scheduler="local", **kw)
    assert dask["parallel"] == "dask LocalCluster"
    # the default does not start a cluster for runs of a fraction of a second
    assert C.calibrate(scene, exp, scheduler=None, **kw)["parallel"].startswith("serial")
    assert dask["fitted"]["A0_Pa"] == serial["fitted"]["A0_Pa"]
    assert dask["fitted"]["eta0_Pa_s"] == serial["fitted"]["eta0_Pa_s"]


# ---------------------------------------------------------------------------- the yield parameter (issue 16 §3)
#: the yield twin's schedule: the plastic scene (slider law, 90 MPa) at +3/−2/+1°, ten times the
#: paper's rate (one run ≈ 0.25 s on 16 with numba-hht), without backlash: with it, the switch
#: from the backlash mode to contact falls on a control instant, which moves the whole curve by
#: a fraction of a control interval and makes the distance jump 0.004 → 0.0095 for A0 × 1.001
#: (measured; without backlash it is a smooth parabola around the truth, docs/calibration.md)
YIELD_TWIN = ("load.angles_deg=[3,-2,1]", "load.time_scale=10", "grips.backlash_deg=0", "load.initial_backlash=false")
#: truth of the yield twin: A0 of the other twins, τ_y 70 MPa where the scene says 90
TAU_TRUE = 70e6
ETA_PLASTIC = 5e3  # the plastic scene's eta0; held: at this rate the damping does not show


def _yield_twin(folder: Path, lattice: str):
    """The slider law as the testing machine: (A0, τ_y) = (2e13 Pa, 70 MPa), 0.5 % torque noise."""
    scene = load_scene("reversed-torsion-plastic", overrides=list(YIELD_TWIN), lattice=lattice)
    path = folder / f"twin-{lattice}.csv"
    info = C.synthesize_experiment(scene, A_TRUE, ETA_PLASTIC, path, noise_rel=0.005, seed=1, yield_shear=TAU_TRUE)
    assert info["status"] == "completed"
    return scene, path


@pytest.fixture(scope="module")
def yield_twin(tmp_path_factory):
    """The 16 yield twin, shared by the tests below (one synthesis, ~1.5 s)."""
    return _yield_twin(tmp_path_factory.mktemp("yield"), "16")


def test_the_parameter_list_follows_the_law():
    paper = load_scene("reversed-torsion", lattice="16")
    assert C.parameters_for(paper) == C.PARAMETERS == ("A0", "eta0")
    assert C.yield_limit_ratio(paper) is None
    for law in ("slider", "staircase"):
        scene = load_scene("reversed-torsion-plastic", overrides=[f"material.law={law}"], lattice="16")
        assert C.parameters_for(scene) == ("A0", "eta0", "yield_shear")
        # the limit κ·A0 is the law's own: 0.1 % below it is built, 0.1 % above it is refused
        kappa = C.yield_limit_ratio(scene)
        for A0 in (2e13, 5e12):
            build_model(C.with_material(scene, A0, 5e3, 0.999 * kappa * A0))
            with pytest.raises(ValueError, match="too large"):
                build_model(C.with_material(scene, A0, 5e3, 1.001 * kappa * A0))
    with pytest.raises(ValueError, match="material.law = 'paper' has no yield stress"):
        C.precalibrate_yield(None, paper, A_TRUE, 5e3)


def test_elastic_precalibration_of_a_yielding_law_far_below_its_limit(tmp_path):
    """A soft start A0 at which the scene's 90 MPa is refused (staircase: κ·A0 = 13 MPa at
    A0 = 5e11): the elastic probes take a τ_y the law accepts, and the stiffness at rest does
    not depend on it, so A0 is found as for the paper's law (this raised SceneError before)."""
    scene = load_scene("reversed-torsion-plastic", overrides=["material.law=staircase"], lattice="16")
    glued = scene.replace(grips=dataclasses.replace(scene.grips, kind="glued", backlash=0.0),
                          load=dataclasses.replace(scene.load, initial_backlash=False))
    A_soft = 5e11
    assert C.yield_limit_ratio(scene) * A_soft < scene.material.yield_shear
    k = static_torsional_stiffness(build_model(C.with_material(glued, A_soft, 5e3, 1e6)))
    exp = C.read_experiment(write(tmp_path, elastic_loop_csv(k=k * math.pi / 180)))
    assert C.precalibrate(exp, scene)["A0"] == pytest.approx(A_soft, rel=1e-6)


def test_yield_precalibration_reads_the_peak_through_the_lattice(yield_twin):
    """One probe run at the scene's 90 MPa: the measured peak gives τ_y within 2 % (measured +1.0 %),
    where the continuum's fully plastic torque τ_y a³/3 is 4.1× off on the 16 lattice."""
    scene, path = yield_twin
    exp = C.read_experiment(path)
    pre = C.precalibrate_yield(exp, scene, A_TRUE / 1.5, ETA_PLASTIC)
    assert pre["probe_yield_shear_Pa"] == 90e6 and pre["probe_status"] == "completed" and pre["note"] is None
    assert pre["yield_shear"] == pytest.approx(TAU_TRUE, rel=0.02)
    assert pre["plastic_torque_factor"] == pytest.approx(4.1, rel=0.05)


@pytest.mark.parametrize("lattice", ["16", pytest.param("63", marks=pytest.mark.slow)])
def test_twin_experiment_recovers_the_yield_stress_and_A(request, tmp_path, capsys, lattice):
    """Issue 16 §3: known (A0, τ_y), start A0/1.5 and the scene's 90 MPa, eta0 held: both within
    0.5 % (measured on 16: A0 +0.007 %, τ_y −0.04 %, 22 runs, 7–11 s serial; on 63: −0.03 %,
    −0.001 %, 22 runs, 29 s). Through the command line, as a researcher would run it."""
    scene, path = request.getfixturevalue("yield_twin") if lattice == "16" else _yield_twin(tmp_path, lattice)
    argv = ["calibrate", "reversed-torsion-plastic", "--lattice", lattice, "--experiment", str(path),
            "--start-A0", str(A_TRUE / 1.5 / 1e9), "--start-eta0", str(ETA_PLASTIC), "--start-yield-shear", "90",
            "--fix", "eta0", "--scheduler", "serial", "--out", str(tmp_path / "out"), "--json"]
    for o in YIELD_TWIN:
        argv += ["--set", o]
    code = main(argv)
    rep = json.loads(capsys.readouterr().out)
    assert code == 0, rep["warnings"]
    assert rep["law"] == "slider" and rep["parameters"] == ["A0", "eta0", "yield_shear"]
    assert rep["fitted_parameters"] == ["A0", "yield_shear"] and rep["fixed_parameters"] == ["eta0"]
    f = rep["fitted"]
    assert f["yield_shear_Pa"] == pytest.approx(TAU_TRUE, rel=0.005)
    assert f["A0_Pa"] == pytest.approx(A_TRUE, rel=0.005)
    assert f["yield_shear_MPa"] == pytest.approx(f["yield_shear_Pa"] / 1e6, rel=1e-12)
    assert f["eta0_Pa_s"] == ETA_PLASTIC
    assert rep["start"]["yield_shear_Pa"] == 90e6 and rep["start"]["source"]["yield_shear"] == "given"
    u = rep["uncertainty"]
    assert u["identifiable"] == {"A0": True, "yield_shear": True}
    assert u["correlation"] == u["correlation_matrix"]["A0"]["yield_shear"]
    # the fit reaches the noise floor (0.5 % noise, interpolated on the grid: 0.0036 at the truth)
    assert rep["residual"]["rms_rel"] < 0.005 < 0.1 < rep["residual"]["start_rms_rel"]
    # the default bounds: start ×/÷ 10, below the law's limit at A0's upper bound
    assert rep["bounds"]["yield_shear_Pa"] == pytest.approx([9e6, 9e8], rel=1e-12)
    assert rep["yield_limit"]["reached"] is False
    rows = [json.loads(line) for line in (tmp_path / "out" / "evaluations.jsonl").read_text().splitlines()]
    assert len(rows) == rep["evaluations"]["total"] and all("yield_shear_Pa" in r for r in rows)


def test_fix_yield_shear_fits_A0_alone(yield_twin, tmp_path, capsys):
    """``--fix yield_shear`` at the truth: A0 alone from A0/1.5, within 0.5 %; the yield stress
    stays exactly where it was put, and A0's lower bound keeps it inside the law's limit."""
    scene, path = yield_twin
    argv = ["calibrate", "reversed-torsion-plastic", "--lattice", "16", "--experiment", str(path),
            "--start-A0", str(A_TRUE / 1.5 / 1e9), "--start-eta0", str(ETA_PLASTIC), "--start-yield-shear", "70",
            "--fix", "eta0", "--fix", "yield_shear", "--scheduler", "serial", "--no-plot", "--max-evals", "12",
            "--out", str(tmp_path / "out"), "--json"]
    for o in YIELD_TWIN:
        argv += ["--set", o]
    code = main(argv)
    rep = json.loads(capsys.readouterr().out)
    assert code == 0, rep["warnings"]
    assert rep["fitted_parameters"] == ["A0"]
    assert rep["fitted"]["yield_shear_Pa"] == TAU_TRUE
    assert rep["fitted"]["A0_Pa"] == pytest.approx(A_TRUE, rel=0.005)
    kappa = C.yield_limit_ratio(scene)
    assert rep["bounds"]["A0_Pa"][0] == pytest.approx(max(A_TRUE / 1.5 / 100, TAU_TRUE / kappa / (1 - 1e-3)), rel=1e-12)


def test_the_law_s_limit_is_a_bound_not_a_crash(yield_twin):
    """A0 held where the slider refuses τ_y above 65 MPa, data at 70 MPa: the limit is the
    optimiser's bound, every run completes, and the report says where the fit ended — on the
    limit (with the warning that says so) or, as with scipy 1.17, whose first Gauss–Newton step
    from 30 MPa lands at 63.8 MPa where this 29×-too-soft bar no longer yields at 3°, in a flat
    stretch below it (with the warning that τ_y is not identifiable there)."""
    scene, path = yield_twin
    kappa = C.yield_limit_ratio(scene)
    A0 = 65e6 / kappa
    rep = C.calibrate(scene, C.read_experiment(path), start={"A0": A0, "eta0": ETA_PLASTIC, "yield_shear": 30e6},
                      fix=["A0", "eta0"], scheduler="serial", progress=False, plot=False, max_evals=6, unit_check=False)
    limit = 65e6 * (1 - 1e-3)
    assert rep["bounds"]["yield_shear_Pa"][1] == pytest.approx(limit, rel=1e-12)
    assert rep["fitted_run_status"] == "completed"
    fitted = rep["fitted"]["yield_shear_Pa"]
    assert 30e6 < fitted <= limit * (1 + 1e-12)  # moved toward the data's 70 MPa, never past the limit
    if rep["yield_limit"]["reached"]:
        assert fitted == pytest.approx(65e6, rel=2e-3)
        assert any("ended on the law's limit" in w for w in rep["warnings"])
    else:
        assert rep["uncertainty"]["identifiable"]["yield_shear"] is False
        assert any("yield_shear is not identifiable" in w for w in rep["warnings"])


def test_a_point_past_the_moving_limit_is_run_on_it(yield_twin, tmp_path):
    """Start on A0's upper bound with τ_y just under the law's limit there: the Jacobian's A0
    column steps A0 down (3 %), which moves the limit below τ_y; that point is run with τ_y on
    the limit (1e-3 under it), not refused."""
    scene, path = yield_twin
    kappa = C.yield_limit_ratio(scene)
    A0 = 65e6 / kappa
    rep = C.calibrate(scene, C.read_experiment(path), start={"A0": A0, "eta0": ETA_PLASTIC, "yield_shear": 0.998 * kappa * A0},
                      bounds={"A0": (A0 / 2, A0)}, fix=["eta0"], scheduler="serial", out=tmp_path / "out",
                      progress=False, plot=False, max_evals=1, unit_check=False)
    rows = [json.loads(line) for line in (tmp_path / "out" / "evaluations.jsonl").read_text().splitlines()]
    assert all(r["status"] == "completed" for r in rows)
    assert all(r["yield_shear_Pa"] <= (1 - 1e-3) * kappa * r["A0_Pa"] * (1 + 1e-12) for r in rows)
    projected = [r for r in rows if r["kind"] == "jacobian" and r["A0_Pa"] < A0
                 and r["yield_shear_Pa"] == pytest.approx((1 - 1e-3) * kappa * r["A0_Pa"], rel=1e-9)]
    assert projected and projected[0]["A0_Pa"] == pytest.approx(A0 * math.exp(-0.03), rel=1e-9)
    assert rep["fitted_run_status"] == "completed"


@pytest.mark.parametrize("kw,needle", [
    (dict(bounds={"yield_shear": (1e9, 5e9)}),
     r"bounds of yield_shear = \(1e\+09, 5e\+09\) Pa do not contain the start 9e\+07 Pa; allowed: low ≤ start ≤ high"),
    (dict(bounds={"yield_shear": (1e6, 5e9)}, fix=["A0", "eta0"]),
     r"bounds of yield_shear = \(1e\+06, 5e\+09\) Pa are not allowed for material.law = 'slider': the law refuses "
     r"τ_y above 9.334e-05 × A0 .* at A0 = 1.333e\+13 Pa \(A0's value\); allowed: high ≤ 1.243e\+09 Pa \(1243 MPa\)"),
    (dict(bounds={"yield_shear": (1e6, 5e11)}),  # A0 free: the limit at A0's upper bound, start × 100
     r"at A0 = 1.333e\+15 Pa \(A0's upper bound\); allowed: high ≤ 1.243e\+11 Pa"),
    (dict(bounds={"yield_shear": (5e7, 1e7)}), r"bounds of yield_shear = \(50000000.0, 10000000.0\) Pa are not allowed: 0 < low < high"),
    (dict(bounds={"yield_shear": (1e7,)}), r"bounds of yield_shear = \(10000000.0,\) are not allowed: \(low, high\), two numbers in Pa"),
    (dict(bounds={"tau": (1e7, 1e8)}), r"bounds: unknown parameter 'tau'; allowed: A0, eta0, yield_shear"),
    (dict(fix=["A0", "eta0", "yield_shear"]), r"fix: all of A0, eta0, yield_shear are fixed; nothing to calibrate"),
    (dict(start={"A0": 1e12, "eta0": 5e3, "yield_shear": 2e8}),
     r"start yield_shear = 2e\+08 Pa is not allowed for material.law = 'slider' at the start A0 = 1e\+12 Pa: .*allowed: below 9.32\d*e\+07 Pa"),
])
def test_bad_yield_settings_are_one_line_errors(yield_twin, kw, needle):
    scene, path = yield_twin
    kw = {"start": {"A0": A_TRUE / 1.5, "eta0": ETA_PLASTIC, "yield_shear": 90e6}, **kw}
    with pytest.raises(ValueError) as e:
        C.calibrate(scene, C.read_experiment(path), scheduler="serial", progress=False, plot=False, max_evals=1,
                    unit_check=False, **kw)
    assert re.search(needle, str(e.value)) and "\n" not in str(e.value), str(e.value)


@pytest.mark.parametrize("extra,needle", [
    (["--fix", "yield_shear"], "fix = 'yield_shear' is not allowed for material.law = 'paper': one of A0, eta0"),
    (["--yield-shear-bounds", "10,100"], "bounds: yield_shear is not a parameter of material.law = 'paper'; allowed: A0, eta0"),
    (["--start-yield-shear", "70"], "start yield_shear is not allowed for material.law = 'paper': start values of A0, eta0"),
    (["--yield-shear-bounds", "10"], "--yield-shear-bounds '10' is not allowed: LO,HI (two numbers)"),
])
def test_the_paper_law_has_no_yield_parameter_on_the_command_line(tmp_path, capsys, extra, needle):
    code = main(["calibrate", "reversed-torsion", "--experiment", str(DATA / "sample_experiment.csv"), "--scheduler", "serial",
                 "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and err == f"macromol: error: {needle}\n"
    assert not (tmp_path / "o" / "evaluations.jsonl").exists()  # refused before any model run


def test_the_paper_law_still_fits_only_A0_and_eta0(tmp_path):
    """The paper's law: the parameter set, the report's and the log's keys are those of issue 9."""
    scene = load_scene("reversed-torsion", overrides=list(PHYSICAL), lattice="16")
    C.synthesize_experiment(scene, A_TRUE, 5e3, tmp_path / "phys.csv", noise_rel=0.005, seed=3)
    rep = C.calibrate(scene, C.read_experiment(tmp_path / "phys.csv"), start={"A0": A_TRUE / 2, "eta0": 5e3},
                      scheduler="serial", out=tmp_path / "out", progress=False, plot=False, max_evals=3)
    assert rep["law"] == "paper" and rep["parameters"] == ["A0", "eta0"] and rep["fitted_parameters"] == ["A0", "eta0"]
    assert set(rep["fitted"]) == {"A0_Pa", "A0_GPa", "eta0_Pa_s", "raw", "shear_modulus_C44_Pa"}
    assert set(rep["bounds"]) == {"A0_Pa", "eta0_Pa_s"} and "yield_shear_Pa" not in rep["start"]
    assert set(rep["evaluations"]) == {"total", "point", "jacobian", "profile", "optimizer_nfev", "optimizer_njev"}
    assert rep["yield_limit"] is None and set(rep["uncertainty"]["std_ln"]) == {"A0", "eta0"}
    row = json.loads((tmp_path / "out" / "evaluations.jsonl").read_text().splitlines()[0])
    assert set(row) == {"index", "kind", "A0_Pa", "eta0_Pa_s", "rms_rel", "status", "wall_s", "steps"}
