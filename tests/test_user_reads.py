"""Issue 21, points 8–15: what a user reads — units in the files, warnings that fire on what
changes, advice that can be followed, no long silences, help that names what is allowed."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from macromol.cli import main
from macromol.core.columns import COL, LEGACY_NAMES, SAMPLE_COLUMNS, UNITS, read_samples

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["clamped-torsion", "--set", "load.angles_deg=[1.0]", "--time-scale", "20"]


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# ---- 11. samples.parquet says its units --------------------------------------------------------
def test_samples_file_names_its_units_and_counts_energies_from_rest(capsys, tmp_path):
    code, _, err = run_cli(capsys, "run", *SHORT, "--out", str(tmp_path / "r"), "--json")
    assert code == 0, err
    path = tmp_path / "r" / "samples.parquet"
    schema = pq.read_schema(path)
    assert schema.names == list(SAMPLE_COLUMNS)
    for name in schema.names:
        assert name == "mode" or re.search(r"_(s|rad|Nm|J|m_s2)$", name), name
        assert schema.field(name).metadata[b"unit"].decode() == UNITS[name][0]
    assert json.loads(schema.metadata[b"macromol.units"])["torque_Nm"] == "N m"
    df = pd.read_parquet(path)
    # energies are changes since the rest state: the pair energy no longer reads -2e4 J
    for name in (COL.KE, COL.U_pair, COL.U_contact, COL.U_spring, COL.U_gravity):
        assert df[name].iloc[0] == 0.0
    assert abs(df[COL.U_pair]).max() < 10 * df[COL.W_driven].abs().max() + 1e-9
    # the ledger closes row by row with the relative energies
    stored = sum(df[c] for c in (COL.KE, COL.U_pair, COL.U_contact, COL.U_spring, COL.U_gravity))
    dissipated = sum(df[c] for c in (COL.D_pair, COL.D_contact, COL.D_friction, COL.D_grip))
    np.testing.assert_allclose(df[COL.W_driven] - stored - dissipated, df[COL.residual], atol=1e-9)


def test_a_samples_file_from_before_the_units_still_reads(tmp_path, capsys):
    """Runs cached on disk by verify/report/bench before the rename load through read_samples."""
    code, _, err = run_cli(capsys, "run", *SHORT, "--out", str(tmp_path / "r"), "--json")
    assert code == 0, err
    from macromol.runfiles import RunResult

    new = RunResult.load(tmp_path / "r")
    old = new.samples.rename(columns={v: k for k, v in LEGACY_NAMES.items()})
    old["U_pair"] = old["U_pair"] - 23664.0  # old files stored the absolute binding energy
    old.to_parquet(tmp_path / "r" / "samples.parquet", index=False)
    back = RunResult.load(tmp_path / "r")
    assert list(back.samples.columns) == list(SAMPLE_COLUMNS)
    np.testing.assert_allclose(back.samples[COL.U_pair], new.samples[COL.U_pair], atol=1e-9)
    assert back.summary()["peak_torque_Nm"] == new.summary()["peak_torque_Nm"]
    sub = read_samples(tmp_path / "r" / "samples.parquet", columns=[COL.t, COL.mode])
    assert list(sub.columns) == [COL.t, COL.mode]


_OLD_LITERAL = re.compile(r"""(?<!AUX)\[["'](%s)["']\]""" % "|".join(
    n for n in (*LEGACY_NAMES, "twist_nb") if n not in ("residual", "torque", "t")))


@pytest.mark.parametrize("module", [*[f"report/{p.name}" for p in (ROOT / "report").glob("*.py")],
                                    *[f"calibrate/{p.name}" for p in (ROOT / "calibrate").glob("*.py")],
                                    "plots.py", "core/curves.py", "runfiles.py",
                                    "backends/base.py", *[f"verification/{p.name}" for p in (ROOT / "verification").glob("*.py")],
                                    *[f"benchmarks/{p.name}" for p in (ROOT / "benchmarks").glob("*.py")]])
def test_readers_use_the_column_constants(module):
    """The next reader cannot misspell a column: readers index samples with COL, not literals."""
    text = (ROOT / module).read_text()
    hits = [m.group(0) for m in _OLD_LITERAL.finditer(text)]
    assert not hits, f"{module} indexes samples by old literal names {hits}: use macromol.core.columns.COL"


# ---- 8. not quasi-static: warn on what changes with the rate ------------------------------------
@pytest.mark.parametrize("scale,warned", [(1, False), (10, True), (100, True)])
def test_rate_warning_fires_where_the_loop_moves(capsys, tmp_path, scale, warned):
    """×10 raises the loop energy 77× (0.171 → 13.0 J) and ×100 removes the mode-8 peak; the
    kinetic-energy ratio stays below 1e-2 % at both, so the old warning (×1000 only) said nothing."""
    code, out, err = run_cli(capsys, "run", "--lattice", "16", "--time-scale", str(scale), "--out", str(tmp_path / "r"),
                             "--json", "--no-progress")
    assert code == 0, err
    s = json.loads(out)
    assert s["max_kinetic_ratio"] < 0.05  # the old criterion is silent at all three
    assert (s["dissipation_rel"] > 0.01) is warned
    line = "damping and friction dissipated"
    assert (line in err) is warned, err
    if warned:
        assert f"lower --time-scale (now {scale})" in err
        assert any(line in w for w in s["warnings"])


# ---- 9. advice the user can follow -------------------------------------------------------------
def test_soft_material_at_time_scale_one_is_not_told_to_lower_the_time_scale(capsys, tmp_path):
    code, out, err = run_cli(capsys, "run", "--set", "material.A0_GPa=1e-6", "--out", str(tmp_path / "r"),
                             "--json", "--no-progress")
    s = json.loads(out)
    assert "not quasi-static" in err
    assert "--time-scale (now" not in err and "lower --time-scale" not in err, err
    assert "lower load.rate_deg_s (now 5 °/s; --time-scale is 1 already)" in err
    assert all("lower --time-scale" not in w for w in s["warnings"])


# ---- 10. a long run says so up front, with or without the bar ----------------------------------
def test_a_very_slow_rate_says_its_projected_wall_time(capsys, tmp_path):
    code, out, err = run_cli(capsys, "run", "--set", "load.rate_deg_s=1e-6", "--set", "load.control_angle_deg=1e-5",
                             "--max-wall", "4", "--out", str(tmp_path / "r"), "--no-progress")
    lines = [ln for ln in err.splitlines() if "projected wall time" in ln]
    assert len(lines) == 1, err
    assert lines[0].startswith("macromol: projected wall time ") and lines[0].endswith("--max-wall stops it after 4 s")
    assert re.search(r"projected wall time (~|more than )[\d.]+ (h|days|min)", lines[0]), lines[0]


def test_a_short_run_says_no_projection(capsys, tmp_path):
    code, _, err = run_cli(capsys, "run", *SHORT, "--out", str(tmp_path / "r"), "--no-progress")
    assert code == 0 and "projected" not in err


# ---- 12. the compile is said, not silent -------------------------------------------------------
def test_a_long_compile_is_announced(capsys, tmp_path, monkeypatch):
    """A cold Numba compile takes ~21 s; simulated here by a prepare that outlasts the notice delay."""
    import time as _time

    from macromol.backends import get_backend
    from macromol.backends import base

    cls = get_backend("numba-hht")
    original = cls._prepare

    def slow(self):
        _time.sleep(base.COMPILE_NOTICE_AFTER_S + 0.5)
        original(self)
    monkeypatch.setattr(cls, "_prepare", slow)
    code, _, err = run_cli(capsys, "run", *SHORT, "--out", str(tmp_path / "r"), "--no-progress", "--json")
    assert code == 0
    assert "macromol: compiling kernels (first run only, ~21 s)\n" in err


# ---- 13. a finished run's bar ends at 100 % ----------------------------------------------------
def test_progress_bar_of_a_finished_run_ends_at_100_percent(capsys, tmp_path):
    code, _, err = run_cli(capsys, "run", "--lattice", "16", "--out", str(tmp_path / "r"))
    assert code == 0
    bars = re.findall(r"(\d+)%\|", err)
    assert bars and bars[-1] == "100", bars[-3:]


# ---- 14. --help names what is allowed ----------------------------------------------------------
def _help(capsys, *argv) -> str:
    with pytest.raises(SystemExit):
        main([*argv, "--help"])
    # argparse wraps lines, also after a hyphen ("scipy-" / "bdf"): compare without line breaks
    return " ".join(re.sub(r"-\n\s*", "-", capsys.readouterr().out).split())


def test_run_help_lists_the_backends_and_says_what_tol_is(capsys):
    from macromol.backends import BACKENDS

    text = _help(capsys, "run")
    assert "back end: " + ", ".join(sorted(BACKENDS)) + " (default: numba-hht)" in text
    assert "rtol of the scipy back ends" in text
    assert "--json print the figures as JSON on stdout" in text


@pytest.mark.parametrize("argv", [["scenes"], ["show"], ["run"], ["verify"], ["calibrate"], ["bench", "speed"],
                                  ["bench", "work-precision"], ["bench", "scaling"], ["bench", "compile"], ["report"]])
def test_every_json_flag_and_verify_scene_have_help(capsys, argv):
    text = _help(capsys, *argv)
    assert re.search(r"--json \w", text), text  # a help text follows the flag
    if argv == ["verify"]:
        assert re.search(r"--scene SCENE \w", text)


def test_heyoka_without_its_extra_says_what_to_install(capsys, monkeypatch):
    """Simulate a machine without heyoka: its module cannot be imported, so it does not register."""
    import sys

    from macromol.backends import BACKENDS

    monkeypatch.setitem(sys.modules, "heyoka", None)  # `import heyoka` → ModuleNotFoundError
    monkeypatch.delitem(sys.modules, "macromol.backends.heyoka_taylor", raising=False)
    monkeypatch.delitem(BACKENDS, "heyoka")
    code, _, err = run_cli(capsys, "run", "--backend", "heyoka", "--no-progress")
    assert code == 2
    assert err == ("macromol: error: backend = 'heyoka' needs the heyoka package, which is not installed: "
                   "pip install \"macromol[heyoka]\"\n")
    assert 'heyoka (needs pip install "macromol[heyoka]")' in _help(capsys, "run")


# ---- 15. a refused bench command leaves nothing behind -----------------------------------------
def test_a_refused_work_precision_sweep_creates_no_folder(capsys, tmp_path):
    out = tmp_path / "wp"
    code, _, err = run_cli(capsys, "bench", "work-precision", "--lattice", "17", "--out", str(out))
    assert code == 2 and "lattice.size = '17'" in err
    assert not out.exists()


# ---- 12. bench speed: a table (or --json), and a line per figure while it measures ---------------
@pytest.fixture
def fast_speed(monkeypatch):
    from macromol.benchmarks import speed

    monkeypatch.setattr(speed, "pair_force_ns", lambda lat: 12.5)
    monkeypatch.setattr(speed, "explicit_step_us", lambda lat: 40.0)
    monkeypatch.setattr(speed, "hht_step_us", lambda lat: 300.0)
    monkeypatch.setattr(speed, "hht_factor_ms", lambda lat, dense: 1.5 if dense else 0.7)


def test_bench_speed_prints_a_table(capsys, fast_speed):
    code, out, err = run_cli(capsys, "bench", "speed", "--pair-lattices", "16", "--step-lattices", "16")
    assert code == 0
    lines = out.splitlines()
    assert lines[0].split() == ["figure", "lattice", "value", "unit"]
    assert "{" not in out  # not a Python dict
    assert ["pair-force", "evaluation", "16", "12.5", "ns", "per", "pair"] in [ln.split() for ln in lines]
    assert ["numba-hht", "Newton-matrix", "factorisation", "(dense)", "160", "1.5", "ms"] in [ln.split() for ln in lines]
    # progress on stderr, a line before and after each figure
    assert "macromol: bench speed [1/8] pair-force evaluation on 16 …" in err and "[8/8] done in" in err


def test_bench_speed_json(capsys, fast_speed):
    code, out, _ = run_cli(capsys, "bench", "speed", "--pair-lattices", "16", "--step-lattices", "16", "--json")
    data = json.loads(out)
    assert data["pair_force_ns"] == {"16": 12.5} and data["hht_factor_ms"]["63"] == {"dense": 1.5, "sparse": 0.7}


# ---- 12. the report's bar moves through the work–precision part, run by run ---------------------
def test_work_precision_reports_each_finished_run(tmp_path):
    from macromol.benchmarks.work_precision import work_precision

    calls = []
    tiny = ("load.angles_deg=[0.02,-0.012,0.006]", "grips.backlash_deg=0.01", "output.sample_angle_deg=0.001")
    work_precision("reversed-torsion", ["16"], ["numba-hht"], tmp_path, overrides=tiny, ranges={"numba-hht": (1e-2, 1e-5)},
                   scheduler="serial", repeats=1, progress=False, reference=("numba-hht", {"dt": 1e-5}),
                   check_reference=("numba-hht", {"dt": 2e-5}), on_run=lambda done, total: calls.append((done, total)))
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]  # two references, two points


def test_report_bar_advances_in_fractions_of_a_part():
    from macromol.report.build import PartsBar as _Bar

    bar = _Bar(3, True)
    bar.step()
    for done in (1, 2, 3, 4):
        bar.fraction(done, 4)
        assert bar.bar.n == pytest.approx(1 + done / 4)
    bar.step()  # the part ends: no double count
    assert bar.bar.n == pytest.approx(2)
    bar.close()


# ---- 12. verify: a bar per check over its runs, a line per finished check -----------------------
def test_verify_says_each_finished_check(capsys):
    code, out, err = run_cli(capsys, "verify", "equilibrium", "--lattice", "16")
    assert code == 0
    assert re.search(r"^macromol: verify \[1/1\] equilibrium: 4 cases \(4 pass\) in [\d.]+ s, 0 runs$", err.replace("\r", "\n"), re.M), err


def test_verify_bar_counts_the_runs_of_a_check(capsys, monkeypatch):
    from macromol.backends import get_backend
    from macromol.core import build_model, load_scene
    from macromol.verification import registry
    from macromol.verification.records import Record

    def one_run(opts):
        m = build_model(load_scene("clamped-torsion", overrides=["load.angles_deg=[1.0]", "load.time_scale=20"]))
        r = get_backend("numba-hht")(m).run()
        return [Record("equilibrium", {"lattice": "16"}, {"status": r.status}, "pass")]
    monkeypatch.setitem(registry.CHECKS, "equilibrium", one_run)
    code, _, err = run_cli(capsys, "verify", "equilibrium")
    assert code == 0
    assert "verify [1/1] equilibrium: 1 runs" in err and "last: numba-hht 4x2x2 completed" in err
    assert "macromol: verify [1/1] equilibrium: 1 cases (1 pass) in " in err and err.rstrip().endswith(", 1 runs")
