"""``macromol run --resume DIR``: a run stopped before its end continues in its folder.

A long run (heyoka's nine modes take hours) must not lose finished work: one stopped by
``--max-wall``, a signal or at a mode end continues from its last state snapshot, and the
folder then holds one run — samples in order, the work integrals and stored energies running
on across the restart, the statistics of each part in ``metadata["segments"]``.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from macromol.runfiles import RunResult
from macromol.cli import main
from macromol.core.columns import COL

# the nine modes on 16 at the scene's rate (quasi-static: at ×5 a mode switch one control
# instant off moved a peak by 5e-4, the run is dynamic there), at a tenth of the angles and
# backlash (2.4 s simulated, ~1 s of numba-hht)
SCENE = ["--lattice", "16", "--set", "load.angles_deg=[3,-2,1]", "--set", "grips.backlash_deg=0.6",
         "--no-progress", "--json"]


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def whole_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole") / "r"
    assert main(["run", *SCENE, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def whole(whole_folder):
    """The same run, never stopped."""
    return RunResult.load(whole_folder)


def test_a_run_starts_from_another_run_s_mode_end(capsys, tmp_path, whole_folder, whole):
    """``--start-from DIR:3``: modes 4–9 only, from that run's state at the end of mode 3 — the
    curve, peaks and residual twists are the whole run's (its twist measured from the origin's
    backlash-free twist there: without it the residuals came out 0.01° off, the mode-3
    residual), and run.json names where it started."""
    out = tmp_path / "relay"
    ends = {s.mode: s for s in whole.states if s.kind == "mode_end"}
    code, text, err = run_cli(capsys, "run", *SCENE, "--out", str(out), "--start-from", f"{whole_folder}:3")
    assert code == 0, err
    summary = json.loads(text)
    assert summary["status"] == "completed" and summary["modes_seen"] == [4, 5, 6, 7, 8, 9]
    r = RunResult.load(out)
    assert r.samples[COL.t].iloc[0] == pytest.approx(ends[3].t, abs=1e-12)
    origin = r.metadata["started_from"]
    assert {k: origin[k] for k in ("folder", "mode", "t_s", "backend")} == {
        "folder": str(whole_folder.resolve()), "mode": 3, "t_s": ends[3].t, "backend": "numba-hht"}
    full = whole.summary()
    assert set(summary["peak_torque_Nm"]) == {"5", "8"} and set(summary["residual_twist_deg"]) == {"6", "9"}
    for mode in ("5", "8"):
        assert summary["peak_torque_Nm"][mode] == pytest.approx(full["peak_torque_Nm"][mode], rel=1e-5)
    for mode in ("6", "9"):
        assert summary["residual_twist_deg"][mode] == pytest.approx(full["residual_twist_deg"][mode], abs=1e-4)


@pytest.mark.parametrize("value,needle", [
    ("nowhere:3", "no run.json in 'nowhere'"),
    ("{whole}:x", "DIR:MODE, the folder of a run and a mode it ended"),
    ("{whole}:12", "that run has no state at the end of mode 12; allowed: 1, 2, 3, 4, 5, 6, 7, 8, 9"),
    ("{whole}:9", "mode 9 ends the schedule"),
])
def test_start_from_names_what_is_wrong(capsys, tmp_path, whole_folder, value, needle):
    code, _, err = run_cli(capsys, "run", *SCENE, "--out", str(tmp_path / "x"), "--start-from",
                           value.format(whole=whole_folder))
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1


def test_start_from_another_scene_is_refused(capsys, tmp_path, whole_folder):
    code, _, err = run_cli(capsys, "run", *SCENE, "--set", "material.s=0.8", "--out", str(tmp_path / "x"),
                           "--start-from", f"{whole_folder}:3")
    assert code == 2 and "that run's scene (hash" in err and "allowed: a run of the same scene" in err


def test_a_stopped_run_continues_where_it_stopped(capsys, tmp_path, whole):
    out = tmp_path / "r"
    # stopped by --max-wall (in mode 1 or 2, depending on the machine): the run ends at a control
    # instant, with a sample and a snapshot of that state
    code, text, _ = run_cli(capsys, "run", *SCENE, "--out", str(out), "--max-wall", "0.1")
    first = json.loads(text)
    assert code == 1 and first["status"] == "wall-limit"
    stopped = RunResult.load(out)
    assert stopped.states[-1].kind == "final"
    assert stopped.samples[COL.t].iloc[-1] == pytest.approx(stopped.states[-1].t, abs=1e-12)
    code, text, err = run_cli(capsys, "run", "--resume", str(out), "--no-progress", "--json")
    assert code == 0, err
    summary = json.loads(text)
    assert summary["status"] == "completed" and summary["modes_seen"] == list(range(1, 10))
    r = RunResult.load(out)
    t = r.samples[COL.t].to_numpy()
    assert np.all(np.diff(t) > 0), "one sample per instant, in order, across the restart"
    # the mode ends are state conditions met at control instants (2 ms apart here): the
    # restarted integrator may meet one an instant or two from where the whole run did
    assert t[0] == 0.0 and t[-1] == pytest.approx(whole.samples[COL.t].iloc[-1], abs=3 * 2e-3)
    # the curve is the uninterrupted run's to the integrator's tolerance
    for key in ("peak_torque_Nm", "residual_twist_deg"):
        for mode, value in whole.summary()[key].items():
            scale = 1e-5 * abs(value) if key == "peak_torque_Nm" else 1e-4
            assert summary[key][mode] == pytest.approx(value, abs=scale), (key, mode)
    # the ledger runs on: no jump at the restart, and it closes as the whole run's does
    res = r.samples[COL.residual].to_numpy()
    k = int(np.searchsorted(t, r.metadata["segments"][1]["t_start_s"] - 1e-12))
    assert abs(res[k + 1] - res[k]) < 1e-3 * abs(r.samples[COL.W_driven]).max()
    assert r.energy_residual_rel() == pytest.approx(whole.energy_residual_rel(), rel=0.2)
    w_max = float(np.max(np.abs(whole.samples[COL.W_driven])))
    assert r.samples[COL.W_driven].iloc[-1] == pytest.approx(whole.samples[COL.W_driven].iloc[-1], abs=1e-4 * w_max)
    # each part's statistics, and the counters summed
    segs = r.metadata["segments"]
    assert [s["status"] for s in segs] == ["wall-limit", "completed"]
    assert r.statistics["steps"] == sum(s["statistics"]["steps"] for s in segs)
    # the snapshots of both parts: every mode end once, then the end
    assert [s.mode for s in r.states if s.kind == "mode_end"] == list(range(1, 10))
    # and a completed run has nothing left to continue
    code, _, err = run_cli(capsys, "run", "--resume", str(out))
    assert code == 2 and "its run completed" in err


@pytest.mark.parametrize("extra,needle", [
    (["--lattice", "63"], "--lattice cannot be given"),
    (["--backend", "numba-explicit"], "--backend cannot be given"),
    (["--set", "material.s=0.8"], "--set cannot be given"),
])
def test_resume_takes_nothing_the_run_fixed(capsys, tmp_path, extra, needle):
    code, _, err = run_cli(capsys, "run", "--resume", str(tmp_path), *extra)
    assert code == 2 and needle in err and "allowed with --resume" in err


def test_resume_of_a_folder_without_a_run_is_refused(capsys, tmp_path):
    code, _, err = run_cli(capsys, "run", "--resume", str(tmp_path / "nothing"))
    assert code == 2 and "no run.json there" in err


def test_a_killed_run_continues_from_its_last_mode_end(capsys, tmp_path, whole):
    """A run killed mid-mode (SIGKILL: run.json left ``running``, no final snapshot or sample)
    continues from its last mode end, where both a snapshot and a sample were written."""
    import os

    from macromol.snapshots import STATE_FILE, write_states
    from macromol.core.columns import write_samples

    src = whole
    out = tmp_path / "killed"
    out.mkdir()
    end4 = next(s for s in src.states if s.kind == "mode_end" and s.mode == 4)
    t = src.samples[COL.t].to_numpy()
    cut = int(np.searchsorted(t, end4.t + 0.6 * (src.states[5].t - end4.t)))  # killed inside mode 5
    write_samples(src.samples.iloc[:cut], out / "samples.parquet")
    write_states(out / STATE_FILE, [s for s in src.states if s.kind == "mode_end" and s.mode <= 4], (4, 2, 2), None, None)
    meta = {"status": "running", "message": "running", "metadata": src.metadata, "statistics": src.statistics,
            "pid": 2**22 + os.getpid(), "host": "gone", "heartbeat_unix": 0.0}
    (out / "run.json").write_text(json.dumps(meta))
    code, text, err = run_cli(capsys, "run", "--resume", str(out), "--no-progress", "--json")
    assert code == 0, err
    summary = json.loads(text)
    r = RunResult.load(out)
    assert r.metadata["segments"][1]["t_start_s"] == pytest.approx(end4.t, abs=1e-12)
    assert np.all(np.diff(r.samples[COL.t].to_numpy()) > 0)
    for mode, value in whole.summary()["peak_torque_Nm"].items():
        assert summary["peak_torque_Nm"][mode] == pytest.approx(value, rel=1e-5)


def test_a_killed_run_continues_from_its_last_checkpoint(capsys, tmp_path, whole):
    """Inside a mode a run writes resumable snapshots (``resume_every_s``; here at every control
    instant): the folder a SIGKILL leaves (copied at a checkpoint inside mode 5, run.json still
    ``running``, its process gone) continues from that checkpoint, not from the mode end before
    it, and gives the uninterrupted run's figures. The finished run keeps no checkpoint."""
    import os
    import shutil

    from macromol.backends import get_backend
    from macromol.core import build_model, load_scene
    from macromol.outputs import LOCK_FILE
    from macromol.runfiles import RunWriter

    end4 = next(s for s in whole.states if s.kind == "mode_end" and s.mode == 4)
    end5 = next(s for s in whole.states if s.kind == "mode_end" and s.mode == 5)
    t_kill = end4.t + 0.6 * (end5.t - end4.t)
    killed = tmp_path / "killed"
    seen = {}

    class KilledInMode5(RunWriter):
        def state(self, snapshots):
            super().state(snapshots)
            kinds = [s.kind for s in snapshots]
            assert kinds.count("checkpoint") <= 1, kinds  # each checkpoint replaces the one before
            last = snapshots[-1]
            if "t" not in seen and last.kind == "checkpoint" and last.t > t_kill:
                seen["t"] = last.t
                shutil.copytree(self.folder, killed)  # what a SIGKILL right now leaves

    scene = load_scene("reversed-torsion", overrides=["load.angles_deg=[3,-2,1]", "grips.backlash_deg=0.6"], lattice="16")
    backend = get_backend("numba-hht")(build_model(scene))
    done = backend.run(sink=KilledInMode5(tmp_path / "full", backend), resume_every_s=0.0)
    assert done.ok and "t" in seen
    assert [s.kind for s in RunResult.load(tmp_path / "full").states].count("checkpoint") == 0
    (killed / LOCK_FILE).unlink(missing_ok=True)
    meta = json.loads((killed / "run.json").read_text())
    assert meta["status"] == "running"
    meta.update(pid=2**22 + os.getpid(), host="gone", heartbeat_unix=0.0)
    (killed / "run.json").write_text(json.dumps(meta))
    # the checkpoint's instant has its sample: the ledger's values the resumed run adds to
    left = RunResult.load(killed)
    assert left.states[-1].kind == "checkpoint" and left.samples[COL.t].iloc[-1] == pytest.approx(seen["t"], abs=1e-12)
    code, text, err = run_cli(capsys, "run", "--resume", str(killed), "--no-progress", "--json")
    assert code == 0, err
    r = RunResult.load(killed)
    assert r.metadata["segments"][1]["t_start_s"] == pytest.approx(seen["t"], abs=1e-12) and seen["t"] > end4.t
    assert np.all(np.diff(r.samples[COL.t].to_numpy()) > 0)
    summary = json.loads(text)
    for mode, value in whole.summary()["peak_torque_Nm"].items():
        assert summary["peak_torque_Nm"][mode] == pytest.approx(value, rel=1e-5)


def test_snapshot_every_must_be_a_wall_time(capsys):
    code, _, err = run_cli(capsys, "run", *SCENE, "--snapshot-every", "-1")
    assert code != 0 and "--snapshot-every = -1.0 is not allowed" in err
