"""``macromol verify plasticity`` (issue 16 §1) and the particle-state file it reads.

Real runs on the 16 lattice (numba-hht, one-way torsion with unloading); the bisection
test makes three runs of at most 90°, a few seconds after the Numba compile.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from macromol.backends import get_backend
from macromol.runfiles import RunResult, RunWriter
from macromol.snapshots import STATE_COLUMNS, read_states, states_frame
from macromol.core import build_model, load_scene
from macromol.verification import plasticity as P

SHORT = [*P.ONSET_OVERRIDES, "load.angles_deg=[0.5]", "grips.backlash_deg=0.2"]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("short")
    model = build_model(load_scene(P.SCENE, overrides=SHORT, lattice="16"))
    backend = get_backend("numba-hht")(model)
    result = backend.run(sink=RunWriter(folder, backend))
    assert result.ok, result.message
    return model, result, folder


def test_state_file_round_trip(short_run):
    model, result, folder = short_run
    assert [(s.kind, s.mode) for s in result.states] == [("mode_end", 2), ("mode_end", 3), ("final", 3)]
    stored = read_states(folder / "state.parquet")
    assert len(stored) == len(result.states)
    for a, b in zip(result.states, stored):
        assert (a.kind, a.mode, a.segment_index, a.finished) == (b.kind, b.mode, b.segment_index, b.finished)
        assert a.t == b.t and a.theta_R == b.theta_R and a.theta_L == b.theta_L
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.velocities, b.velocities)
    loaded = RunResult.load(folder)
    assert loaded.states is not None and len(loaded.states) == 3
    df = states_frame(stored, model.lattice.shape)
    assert list(df.columns) == list(STATE_COLUMNS) and len(df) == 3 * model.lattice.n
    # the mode-2 snapshot is the bar at the scheduled angle: the drive has turned 0.5° past its start
    start = model.controller.theta_start
    assert math.degrees(stored[0].theta_R - start) == pytest.approx(0.5, abs=1e-9)
    # the bar is deformed there, not the rest lattice
    assert np.max(np.abs(stored[0].positions - model.lattice.positions)) > 1e-7


def test_restart_from_the_mode_end_snapshot_continues_the_schedule(short_run):
    model, result, _ = short_run
    snap = result.states[0]  # end of the torsion mode: the unloading comes next
    backend = get_backend("numba-hht")(model)
    again = backend.run(start=snap)
    assert again.ok, again.message
    assert again.modes_seen() == [2, 3] or again.modes_seen() == [3]
    # the unloading ends where the uninterrupted run's did, to the control resolution
    resolution = model.controller.control_interval * model.controller.rate
    assert abs(again.states[-1].theta_R - result.states[-1].theta_R) <= 2 * resolution


def test_restart_refuses_a_snapshot_of_another_lattice(short_run):
    _, result, _ = short_run
    other = build_model(load_scene(P.SCENE, overrides=SHORT, lattice="63"))
    with pytest.raises(ValueError, match="particles = 16 is not allowed.*63 particles"):
        result.states[0].restart_state(other)


def test_residual_is_measured_from_contact_not_from_the_schedule_start(short_run):
    model, result, _ = short_run
    irr = P.irreversibility(result, model)
    assert irr["outcome"] == "elastic"
    assert abs(irr["residual_twist_deg"]) < irr["threshold_deg"]
    # the one-way schedule without initial backlash starts in contact at both grips: the drive
    # stands at twice the 0.2° free play, and the bar takes the whole 0.5° past it
    assert irr["contact_twist_deg"] == pytest.approx(0.4, abs=0.02)
    assert irr["peak_twist_deg"] == pytest.approx(0.5, abs=0.03)


def test_tiny_onset_bisection_on_16():
    store = P.RunStore(None)
    res = P.onset_bisection(store, "16", [], max_deg=90.0, tol_deg=1.0, max_steps=2)
    assert store.computed == len(res["runs"])
    angles = [a for a, _ in res["runs"]]
    ladder = [a for a in (30.0, 60.0, 90.0) if a in angles]
    assert angles[: len(ladder)] == ladder  # the paper's 30° first, then 60°, 90° (the cap)
    if not res["found"]:  # elastic up to 90°: reported as such, nothing bisected
        assert angles == [30.0, 60.0, 90.0] and res["runs"][-1][1]["outcome"] == "elastic"
        return
    assert res["steps"] == 2 and len(angles) == len(ladder) + 2
    width0 = ladder[-1] - (ladder[-2] if len(ladder) > 1 else 0.0)
    assert res["hi_deg"] - res["lo_deg"] == pytest.approx(width0 / 4)
    outcomes = dict(res["runs"])
    assert outcomes[res["hi_deg"]]["outcome"] != "elastic"
    if res["lo_deg"] > 0:
        assert outcomes[res["lo_deg"]]["outcome"] == "elastic"
        assert abs(outcomes[res["lo_deg"]]["residual_twist_deg"]) <= P.IRREVERSIBLE_DEG
    if res["hi"]["outcome"] == "irreversible":
        assert res["hi"]["residual_twist_deg"] > P.IRREVERSIBLE_DEG
        mech = P.mechanism(res["hi_model"], res["hi_result"].states[-1].positions)
        assert mech["left_basin_total"] > 0 or abs(mech["largest_slip_deg"]) > P.IRREVERSIBLE_DEG


def test_mechanism_of_a_rigid_layer_slip():
    model = build_model(load_scene(P.SCENE, lattice="16"))
    lat = model.lattice
    rest = P.mechanism(model, lat.positions)
    assert rest["left_basin_total"] == 0 and rest["new_bonds"] == 0
    assert rest["bonds_l"] == 28  # 4×2×2: 12 along x, 8 along y, 8 along z
    # layers 1–3 turned 45° about the axis against layer 0: a slip in the gap next to the left grip
    pos = lat.positions.copy()
    c, s = math.cos(math.radians(45)), math.sin(math.radians(45))
    moved = np.arange(lat.n) >= lat.shape[1] * lat.shape[2]
    y, z = pos[moved, 1].copy(), pos[moved, 2].copy()
    pos[moved, 1], pos[moved, 2] = c * y - s * z, s * y + c * z
    mech = P.mechanism(model, pos)
    assert mech["largest_slip_deg"] == pytest.approx(45.0)
    assert mech["largest_slip_gap"] == "0-1 (grip)"
    assert mech["left_basin_total"] > 0
    assert sum(mech[k] for k in mech if k.startswith("left_") and k.endswith("_inside")) == 0
    assert mech["left_by_layer_gap"].startswith("0-1:")


@pytest.mark.parametrize("R", [2, 3])
def test_basin_edges_are_the_unstable_roots_for_every_s_and_p(R):
    d = np.sqrt([1, 2])
    edge = 0.5 * (d[0] + d[1])
    figs = [P.law_figures(p, s, R) for p in (0, 2) for s in (0.55, 0.95)]
    for f in figs:
        assert f["l_tension_edge_stretch"] == pytest.approx(edge - 1.0)
        assert f["l*sqrt2_compression_edge_stretch"] == pytest.approx((edge - d[1]) / d[1])
        for name in ("l*sqrt2", "l*sqrt3"):
            for side in ("tension", "compression"):
                ext, e = f[f"{name}_{side}_extremum_stretch"], f[f"{name}_{side}_edge_stretch"]
                assert 0 < ext / e < 1  # the force peaks inside the basin, before its edge
    # the extremum moves with the envelope (s) and p; the edges do not
    assert len({round(f["l*sqrt3_tension_extremum_stretch"], 6) for f in figs}) > 1


def test_rigid_twist_estimate_matches_the_small_strain_face_diagonal():
    # a face diagonal in uniform twist stretches by γ/2 (γ = hθ/L at the surface)
    model = build_model(load_scene(P.SCENE, lattice="63"))
    law = P.law_figures(model.law.p, model.law.s, model.law.interaction_range)
    fig = P.rigid_twist_figures(model)
    assert fig["l*sqrt2_gamma_at_extremum"] == pytest.approx(2 * law["l*sqrt2_tension_extremum_stretch"], rel=0.1)


def test_almg6_yield_strain_is_about_a_degree_on_the_part():
    lo, hi = P.almg6_yield_strain()
    theta = [math.degrees(g * 0.030 / 0.005) for g in (lo, hi)]
    assert 0.9 < theta[0] < theta[1] < 1.4


def test_verify_alone_leaves_the_plasticity_map_out(monkeypatch):
    from macromol import cli
    from macromol.verification import registry

    called = []
    for name in list(registry.CHECKS):
        monkeypatch.setitem(registry.CHECKS, name, lambda opts, name=name: called.append((name, opts)) or [])
    assert cli.main(["verify", "--json"]) == 0
    assert [n for n, _ in called] == [n for n in registry.CHECKS if n not in registry.OPT_IN]
    called.clear()
    assert cli.main(["verify", "plasticity", "--lattice", "16", "--cache", "none", "--json"]) == 0
    (name, opts), = called
    assert name == "plasticity" and opts.cache_dir is None and opts.lattice_list() == ["16"]
    called.clear()
    assert cli.main(["verify", "all", "--json"]) == 0
    assert "plasticity" in [n for n, _ in called]


def test_check_records_and_figure_for_a_tiny_grid(tmp_path):
    from macromol import report
    from macromol.report.captions import draw_plasticity
    from macromol.verification.records import VerifyOptions

    opts = VerifyOptions(lattices=("16",), cache_dir=str(tmp_path))
    grid = {"p": (0,), "s": (0.75,), "range": (2,)}
    recs = P.plasticity(opts, grid=grid, max_deg=60.0, tol_deg=30.0, viscous_route=False, progress=False)
    parts = [r.case["part"] for r in recs]
    assert parts.count("law") == 1 and parts.count("onset") == 1 and parts.count("law-twist") == 1
    onset = next(r for r in recs if r.case["part"] == "onset")
    probes = onset.figures["probes"]
    assert probes.startswith("30°: ")  # the paper's angle is always run
    if onset.figures["onset_found"]:
        assert onset.verdict in ("claim-true", "claim-false") and parts.count("mechanism") == 2
    else:  # the 16 lattice stays elastic to 60° at the defaults (measured onset ≈ 63°)
        assert onset.verdict == "claim-false" and "no onset below 60°" in onset.note
    # records and runs were written as they went, and a second call reuses every run
    assert (tmp_path / "plasticity" / "records.json").exists()
    again = P.plasticity(opts, grid=grid, max_deg=60.0, tol_deg=30.0, viscous_route=False, progress=False)
    import json

    def text(rs):  # NaN figures (no extremum in a basin) compare equal as text
        return json.dumps([r.as_dict() for r in rs], default=str)

    assert text(again) == text(recs)
    files, caption = draw_plasticity([r.as_dict() for r in recs], tmp_path / "fig")
    assert files["png"].stat().st_size > 10_000 and "Kelvin–Voigt" in caption
    assert "plasticity" in report.make_plan("reversed-torsion", "16,63").checks
    assert "plasticity" not in report.make_plan("reversed-torsion", "16", quick=True).checks
