"""macromol bench: work–precision sweep end to end on a tiny case, its tables, the scaling fit, the asv suite."""
from __future__ import annotations

import csv
import json
import math

import pytest

from macromol.cli import main

#: a tiny reversed schedule on 16: all nine modes in a few hundred HHT steps
TINY = ["--set", "load.angles_deg=[0.02,-0.012,0.006]", "--set", "grips.backlash_deg=0.01", "--set", "output.sample_angle_deg=0.001"]


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("argv,needle", [
    (["work-precision", "--lattice", "17"], "lattice.size = '17'"),
    (["work-precision", "--backends", "numba-hhtt"], "did you mean 'numba-hht'"),
    (["work-precision", "--range", "numba-hht=abc"], "values must be numbers"),
    (["work-precision", "--range", "numba-hht"], "is not BACKEND=V1,V2"),
    (["work-precision", "--reference", "numba-hht:tl=1e-9"], "unknown option 'tl'"),
    (["work-precision", "--reference", "numba-hht:alpha=-0.1"], "sets no accuracy knob"),
    (["work-precision", "--repeats", "0"], "--repeats = 0"),
    (["scaling", "--sizes", "5x2x2"], "not cubic"),
    (["scaling", "--sizes", "big"], "lattice 'big'"),
    (["scaling", "--backends", "scipy-dop853"], "--backends 'scipy-dop853' is not allowed: numba-explicit, lammps (the fixed-step explicit"),
    (["compile", "--cache", "hot"], "--cache = 'hot' is not allowed"),
    (["compile", "--backends", "numba-hhtt"], "did you mean 'numba-hht'"),
    (["compile", "--lattice", "17"], "lattice.size = '17'"),
])
def test_bad_input_is_one_line_naming_the_value(capsys, argv, needle):
    code, _, err = run_cli(capsys, "bench", *argv)
    assert code == 2
    assert err.startswith("macromol: error:") and needle in err and len(err.strip().splitlines()) == 1


def test_tiny_work_precision_sweep_writes_tables_figure_and_checked_reference(capsys, tmp_path):
    argv = ["bench", "work-precision", "--lattice", "16", "--backends", "numba-hht", "--range", "numba-hht=1e-2,1e-5",
            "--reference", "numba-hht:dt=1e-5", "--check-reference", "numba-hht:dt=2e-5", *TINY,
            "--scheduler", "serial", "--repeats", "1", "--out", str(tmp_path), "--json"]
    code, out, _ = run_cli(capsys, *argv)
    assert code == 0
    payload = json.loads(out)
    recs = payload["records"]
    assert [r["setting"] for r in recs] == ["tol=0.01", "tol=1e-05"]
    for r in recs:
        assert {"backend", "knob", "value", "error", "wall_s", "steps"} <= set(r)
        assert r["status"] == "completed" and r["knob"] == "tol" and r["wall_s"] > 0 and r["timed_runs"] == 1
        assert r["reproducible"]
    # tightening the knob buys accuracy (HHT at tol 1e-2 is both wrong and slow: no step-count claim)
    assert recs[1]["error"] < 1e-2 * recs[0]["error"]
    ref = payload["references"]["16"]
    assert ref["reference"]["setting"] == "dt=1e-05" and ref["check"]["setting"] == "dt=2e-05"
    assert 0 < ref["distance"] < recs[0]["error"]
    rows = list(csv.DictReader((tmp_path / "work_precision.csv").open()))
    assert [row["setting"] for row in rows] == ["tol=0.01", "tol=1e-05"]
    assert (tmp_path / "work_precision_16.png").stat().st_size > 10_000
    table = {(t["lattice"], t["backend"]): t for t in payload["cost_to_reach_error"]}
    assert table[("16", "numba-hht")]["min_error"] == pytest.approx(recs[1]["error"])
    # a second call reuses the finished points (an interrupted sweep continues): same figures
    code, out2, _ = run_cli(capsys, *argv)
    again = json.loads(out2)["records"]
    assert [(r["error"], r["wall_s"]) for r in again] == [(r["error"], r["wall_s"]) for r in recs]


def _record(backend, value, error, wall, status="completed", lattice="16", ledger=1e-6):
    return {"lattice": lattice, "backend": backend, "knob": "tol", "value": value, "setting": f"tol={value:g}",
            "status": status, "error": error, "wall_s": wall, "compile_s": 0.1, "energy_residual_rel": ledger}


def test_cost_to_reach_error_takes_the_cheapest_measured_point_below_each_threshold():
    from macromol.benchmarks.work_precision import cost_to_reach_error

    recs = [_record("a", 1e-2, 3e-2, 1.0), _record("a", 1e-3, 5e-3, 2.0), _record("a", 1e-4, 4e-4, 5.0),
            _record("a", 1e-5, 1e-4, 4.0),  # cheaper than the 1e-4 point (noise): the cheaper one counts
            _record("a", 1e-7, 0.0, 50.0),  # the reference run itself, a sweep point of its back end
            _record("b", 1e-2, 2e-3, 3.0, ledger=0.9), _record("b", 1e-3, 1e-3, 9.0, status="wall-limit")]
    rows = {r["backend"]: r for r in cost_to_reach_error(recs)}
    assert rows["a"]["wall_s_to_0.01"] == 2.0 and rows["a"]["setting_to_0.01"] == "tol=0.001"
    assert rows["a"]["wall_s_to_0.001"] == 4.0 and not rows["a"]["loosest_reached_0.01"]
    assert rows["b"]["wall_s_to_0.01"] == 3.0 and rows["b"]["loosest_reached_0.01"]
    assert math.isnan(rows["b"]["wall_s_to_0.001"])  # the failed run does not count
    # the chosen point's own energy balance comes with it: b reached 1 % with a broken ledger
    assert rows["a"]["min_error"] == 1e-4  # not the reference's own 0
    assert rows["b"]["ledger_residual_at_0.01"] == 0.9 and rows["a"]["ledger_residual_at_0.01"] == 1e-6
    assert math.isnan(rows["b"]["wall_s_to_0.01_trusted"]) and rows["a"]["wall_s_to_0.01_trusted"] == 2.0


def test_work_precision_diagram_rings_points_whose_ledger_is_broken(tmp_path, monkeypatch):
    """The diagram has a torque-error and an energy-ledger panel; a run whose ledger misses by
    more than LEDGER_FLAG is ringed on the torque panel, a capped run is named as such."""
    import matplotlib.pyplot as plt

    from macromol.benchmarks import work_precision as wp

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to inspect it
    recs = [_record("a", 1e-3, 5e-3, 2.0), _record("a", 1e-5, 1e-4, 4.0, ledger=0.5),
            _record("b", 1e-3, 1e-3, 9.0, status="wall-limit"), _record("b", 1e-6, 1e-5, 30.0),
            dict(_record("c", 3.2e-8, 2e-6, 50.0), knob="dt_factor", setting="dt_factor=0.5")]
    wp.plot_work_precision(recs, tmp_path / "wp.png", title="t")
    assert (tmp_path / "wp.png").stat().st_size > 10_000
    fig = figures[0]
    err_ax, ledger_ax = fig.axes[:2]
    # one legend for both panels, below them (inside an axes it covered points on lattice 160)
    assert err_ax.get_legend() is None and ledger_ax.get_legend() is None and len(fig.legends) == 1
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "b (1 stopped at the wall cap)" in labels and any("ledger residual > 1%" in t for t in labels)
    fig.canvas.draw()
    legend_top = fig.legends[0].get_window_extent().y1
    assert legend_top <= min(a.get_window_extent().y0 for a in (err_ax, ledger_ax)) + 1
    # points are labelled with the knob as set (tol=1e-05 → "1e-05"), not with the step it gave
    assert sorted(t.get_text() for t in err_ax.texts) == sorted(["0.001", "1e-05", "1e-06", "0.5"])
    rings = [c for c in err_ax.collections if len(c.get_offsets()) == 1]
    assert [tuple(c.get_offsets()[0]) for c in rings] == [(4.0, 1e-4)]
    assert sorted(len(line.get_xdata()) for line in ledger_ax.get_lines() if line.get_marker() not in (None, "None", "")) == [1, 1, 2]


def test_scaling_fit_recovers_a_linear_cost_and_the_memory_line():
    from macromol.benchmarks.scaling import fit_scaling

    rows = [{"status": "completed", "lattice": f"n{n}", "particles": n, "step_us": 0.02 * n,
             "peak_rss_bytes": 200e6 + 1500 * n} for n in (1000, 10_000, 100_000)]
    fit = fit_scaling(rows)
    assert fit["cost_exponent_large"] == pytest.approx(1.0, abs=1e-9)
    assert fit["memory_bytes_per_particle"] == pytest.approx(1500, rel=1e-9)
    n = fit["largest_fitting_particles"]
    k = int(fit["largest_fitting_lattice"].split("x")[1])
    assert 200e6 + 1500 * n < fit["memory_available_bytes"] <= 200e6 + 1500 * (3 * k + 1) * (k + 1) ** 2


def test_scaling_measures_a_lattice_in_a_child_process(tmp_path):
    from macromol.benchmarks.scaling import scaling

    out = scaling(["16"], steps=50, repeats=1, folder=tmp_path, progress=False)
    (row,) = out["rows"]
    assert row["status"] == "completed" and row["particles"] == 16 and row["lattice"] == "4x2x2"
    assert row["step_us"] > 0 and row["pair_candidates"] > 0 and row["peak_rss_bytes"] > 10 * 2**20
    assert json.loads((tmp_path / "scaling.json").read_text())["rows"] == out["rows"]


def test_asv_suite_parametrizes_every_registered_backend():
    """A back end registered later but missing from the suite's grid would never be benchmarked."""
    from macromol.backends import BACKENDS
    from macromol.benchmarks import bench_backends, common

    assert set(BACKENDS) <= set(common.ALL_BACKENDS)
    for cls in (bench_backends.Compile, bench_backends.Step, bench_backends.Accuracy):
        assert cls.params[0] == list(common.ALL_BACKENDS)


def test_asv_discovery_finds_no_benchmark_names_outside_the_suite():
    """asv imports every module of benchmarks/: the tool modules must define no time_/track_/peakmem_ names."""
    import inspect

    from macromol.benchmarks import command, scaling, speed, work_precision

    prefixes = ("time_", "timeraw_", "track_", "peakmem_", "mem_")
    for mod in (command, scaling, speed, work_precision):
        for name, obj in vars(mod).items():
            assert not name.startswith(prefixes), f"{mod.__name__}.{name}"
            if inspect.isclass(obj) and obj.__module__ == mod.__name__:
                assert not [m for m in vars(obj) if m.startswith(prefixes)], f"{mod.__name__}.{name}"


@pytest.mark.parametrize("cache", ["warm", pytest.param("cold", marks=pytest.mark.slow)])
def test_compile_time_is_measured_in_a_fresh_process(capsys, tmp_path, cache):
    """A fresh process per measurement: warm reuses the disk caches (well under a second of
    prepare() for HHT on 16 here), cold JITs every kernel into an empty cache (~20 s)."""
    from macromol.benchmarks.compile_times import measure_compile

    if cache == "warm":  # this file run alone on a fresh clone: the first process fills the caches
        assert measure_compile("numba-hht", "16", "warm")["status"] == "completed"
    code, out, _ = run_cli(capsys, "bench", "compile", "--backends", "numba-hht", "--lattice", "16", "--cache", cache,
                           "--out", str(tmp_path), "--json")
    assert code == 0
    (row,) = json.loads(out)["rows"]
    assert row["status"] == "completed" and row["cache"] == cache and row["cpu_s"] > 0
    assert (row["cpu_s"] > 5.0) if cache == "cold" else (row["cpu_s"] < 5.0)
    assert json.loads((tmp_path / "compile_times.json").read_text()) == json.loads(out)["rows"]


def test_a_reference_that_switches_at_events_is_refused_against_control_instant_points(capsys):
    # issue 20: scipy-radau with events (its default) against the sweep's scipy points without
    # them put every point at 3.9 % error; now refused before any run, naming the fix
    code, _, err = run_cli(capsys, "bench", "work-precision", "--lattice", "16", "--backends", "scipy-radau,numba-hht",
                           "--reference", "scipy-radau:rtol=1e-9", "--check-reference", "numba-hht:dt=2.5e-6")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "located events (events = true)" in err and "scipy-radau" in err
    assert "scipy-radau:rtol=1e-09,events=false" in err and "--insist" in err


def test_switching_check_accepts_matching_runs_and_warns_when_insisted():
    from macromol.benchmarks.work_precision import KNOB_RANGES, _check_switching, switches_at_events

    swept = {n: KNOB_RANGES[n][2] for n in ("numba-hht", "scipy-radau", "scipy-bdf")}
    assert switches_at_events("scipy-radau", {}) and not switches_at_events("scipy-radau", {"events": False})
    assert not switches_at_events("numba-hht", {}) and not switches_at_events("heyoka", {})
    ok = {"reference": ("scipy-radau", {"rtol": 1e-9, "events": False}), "check-reference": ("numba-hht", {"dt": 2.5e-6})}
    assert _check_switching(ok, swept, insist=False) == []
    bad = {"reference": ("scipy-radau", {"rtol": 1e-9}), "check-reference": ("numba-hht", {"dt": 2.5e-6})}
    with pytest.raises(ValueError, match="decides the mode switches at located events"):
        _check_switching(bad, swept, insist=False)
    (w,) = _check_switching(bad, swept, insist=True)
    assert "(--insist)" in w


def test_a_reference_check_distance_above_the_measured_errors_is_named():
    from macromol.benchmarks.work_precision import unresolved_warnings

    runs = {"reference": ("heyoka", {"tol": 1e-13}), "check-reference": ("numba-explicit", {"dt_factor": 0.5})}
    recs = [_record("numba-hht", 1e-3, 5e-2, 1.0), _record("numba-hht", 1e-5, 1e-3, 2.0), _record("numba-hht", 1e-7, 2e-5, 3.0)]
    assert unresolved_warnings({"16": {"distance": 1e-6}}, recs, runs) == []
    (w,) = unresolved_warnings({"16": {"distance": 3.9e-2}}, recs, runs)
    assert "lattice 16" in w and "differ by 0.039" in w and "2 of the 3" in w
    assert "not converged" in w
    mixed = {"reference": ("scipy-radau", {"rtol": 1e-9}), "check-reference": ("numba-hht", {"dt": 2.5e-6})}
    assert "events on one side only" in unresolved_warnings({"16": {"distance": 3.9e-2}}, recs, mixed)[0]
