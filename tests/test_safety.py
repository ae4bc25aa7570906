"""Issue 21, points 1 and 3–7: nothing lost, nothing silent (output folders, limits, geometry, modes).

Each test failed on the code before issue 21 (see the note in the issue) and passes now.
"""
from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

import macromol
from macromol.cli import main

#: a run of a second or two: clamped, one small twist, 20× faster
TINY = ["clamped-torsion", "--set", "load.angles_deg=[1.0]", "--time-scale", "20", "--no-progress"]


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("macromol: error: "), err
    return lines[0]


def _env():
    # the subprocess imports this very package (a worktree on PYTHONPATH, or the install)
    return {**os.environ, "PYTHONPATH": os.pathsep.join([os.path.dirname(os.path.dirname(macromol.__file__)),
                                                         os.environ.get("PYTHONPATH", "")])}


# ---- 1. runs do not overwrite each other ------------------------------------------------------------------
def test_run_refuses_an_occupied_folder_unless_overwrite(capsys, tmp_path):
    out = tmp_path / "x"
    code, _, err = run_cli(capsys, "run", *TINY, "--out", str(out))
    assert code == 0, err
    first = json.loads((out / "run.json").read_text())
    code, _, err = run_cli(capsys, "run", *TINY, "--lattice", "7x3x3", "--out", str(out))
    line = one_error_line(err)
    assert code == 2
    assert f"output folder '{out}' is not empty" in line and "--overwrite" in line
    # the first result is untouched
    assert json.loads((out / "run.json").read_text())["metadata"]["lattice"] == first["metadata"]["lattice"] == [4, 2, 2]
    code, _, err = run_cli(capsys, "run", *TINY, "--lattice", "7x3x3", "--out", str(out), "--overwrite")
    assert code == 0, err
    assert json.loads((out / "run.json").read_text())["metadata"]["lattice"] == [7, 3, 3]


def test_default_run_folder_is_distinct_per_setting(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for extra in ([], ["--time-scale", "40"], ["--set", "material.eta0_Pa_s=6000"], ["--tol", "3e-5"]):
        code, _, err = run_cli(capsys, "run", *TINY, *extra)
        assert code == 0, err
    folders = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert len(folders) == 4, folders
    assert all(f.startswith("clamped-torsion-4x2x2-numba-hht-") for f in folders)
    # and a repeat of the same settings is refused (the same folder), not silently overwritten
    code, _, err = run_cli(capsys, "run", *TINY)
    assert code == 2 and "is not empty" in one_error_line(err)


def test_a_second_run_into_a_running_folder_names_the_pid(capsys, tmp_path):
    out = tmp_path / "busy"
    proc = subprocess.Popen([sys.executable, "-m", "macromol.cli", "run", "--lattice", "16", "--out", str(out), "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env())
    try:
        deadline = time.monotonic() + 120
        while not (out / "run.json").exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline
            time.sleep(0.2)
        code, _, err = run_cli(capsys, "run", *TINY, "--out", str(out), "--overwrite")
        line = one_error_line(err)
        assert code == 2
        assert f"output folder '{out}' is in use by another run (PID {proc.pid})" in line
        from macromol.outputs import run_is_alive

        assert run_is_alive(out)
    finally:
        proc.kill()
        proc.wait()
    from macromol.outputs import run_is_alive

    assert not run_is_alive(out)  # killed: its run.json still says running, the lock is gone


def test_calibrate_and_report_refuse_an_occupied_folder(capsys, tmp_path):
    data = Path(__file__).parent / "data" / "sample_experiment.csv"
    cal = tmp_path / "cal"
    cal.mkdir()
    (cal / "calibration.json").write_text("{}")
    t0 = time.perf_counter()
    code, _, err = run_cli(capsys, "calibrate", "--experiment", str(data), "--out", str(cal), "--scheduler", "serial")
    assert code == 2 and f"output folder '{cal}' is not empty" in one_error_line(err)
    rep = tmp_path / "rep"
    rep.mkdir()
    (rep / "report.html").write_text("<html></html>")
    code, _, err = run_cli(capsys, "report", "--quick", "--out", str(rep), "--no-progress")
    assert code == 2 and f"output folder '{rep}' is not empty" in one_error_line(err)
    assert time.perf_counter() - t0 < 20  # refused before any model run


# ---- 3. output errors are one line, before any work -------------------------------------------------------
def _read_only_dir(tmp_path) -> Path:
    if os.geteuid() == 0:  # root writes through permission bits: use a read-only file system
        return Path("/sys/macromol-test-out")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    return ro / "out"


@pytest.mark.parametrize("command", ["run", "calibrate", "report"])
@pytest.mark.parametrize("case", ["file", "under-file", "read-only"])
def test_bad_output_folder_is_one_line_before_any_work(capsys, tmp_path, command, case):
    f = tmp_path / "a-file"
    f.write_text("x")
    out = {"file": f, "under-file": f / "sub", "read-only": _read_only_dir(tmp_path)}[case]
    argv = {"run": ["run", *TINY], "calibrate": ["calibrate", "--experiment", str(Path(__file__).parent / "data" / "sample_experiment.csv")],
            "report": ["report", "--quick", "--no-progress"]}[command]
    t0 = time.perf_counter()
    code, _, err = run_cli(capsys, *argv, "--out", str(out))
    line = one_error_line(err)
    assert code == 2
    reason = {"file": "is a file", "under-file": f"lies under the file '{f}'", "read-only": "not writable"}[case]
    assert f"--out = '{out}' is not allowed" in line and reason in line, line
    assert time.perf_counter() - t0 < 10


# ---- 4. huge lattices are refused with the estimate ----------------------------------------------------------
def test_huge_lattice_is_refused_with_the_estimate(capsys, monkeypatch):
    from macromol.core import memory

    # this machine's memory, pinned (24 GB, 2 of them in use): the refusal must not depend on
    # the machine the suite runs on
    monkeypatch.setattr(memory, "available_memory", lambda: 22e9)
    t0 = time.perf_counter()
    code, _, err = run_cli(capsys, "show", "--lattice", "301x101x101")
    line = one_error_line(err)
    assert code == 2 and time.perf_counter() - t0 < 5
    assert "lattice.size = 301x101x101 needs an estimated" in line and "GiB" in line
    assert "of memory is available" in line and "MACROMOL_ALLOW_LARGE=1" in line


def test_memory_estimate_counts_the_back_end_and_the_override_lets_it_through(monkeypatch, capsys):
    from macromol.core import load_scene
    from macromol.core import memory

    scene = load_scene("reversed-torsion", lattice="31x11x11")
    model_only = memory.estimate_memory(scene)
    # measured peaks on 31x11x11 (issue 21): the model ~3 MB + show's stability limit; HHT ~0.5 GB in all
    assert memory.estimate_memory(scene, "numba-hht")["bytes"] > 2 * model_only["bytes"]
    assert 3e8 < memory.estimate_memory(scene, "numba-hht")["bytes"] < 2e9
    monkeypatch.setattr(memory, "available_memory", lambda: 1e8)
    code, _, err = run_cli(capsys, "run", "--lattice", "31x11x11", "--no-progress", "--max-wall", "1")
    assert code == 2 and "the numba-hht back end" in one_error_line(err) and "95.4 MiB of memory is available" in err
    monkeypatch.setenv("MACROMOL_ALLOW_LARGE", "1")
    code, out, err = run_cli(capsys, "show", "--lattice", "31x11x11", "--json")
    assert code == 0, err


# ---- 5. impossible geometry -------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["45", "90", "180", "360", "1e6"])
def test_backlash_is_bounded_by_the_socket_geometry(capsys, value):
    code, _, err = run_cli(capsys, "show", "--set", f"grips.backlash_deg={value}")
    line = one_error_line(err)
    assert code == 2
    assert f"grips.backlash_deg = {value}" in line or "grips.backlash_deg = 1000000.0" in line
    assert "0 ≤ backlash < 45 deg" in line


def test_backlash_bound_is_where_the_socket_stops_growing():
    import numpy as np

    from macromol.core.grips import MAX_BACKLASH, socket_half_width

    phi = np.linspace(0, np.pi / 2, 901)
    w = socket_half_width(1.0, phi, 0.0)
    assert phi[np.argmax(w)] == pytest.approx(MAX_BACKLASH, abs=1e-3)
    # beyond it an angle names the socket of 90° − φ: the same free play
    assert socket_half_width(1.0, np.radians(80), 0.0) == pytest.approx(socket_half_width(1.0, np.radians(10), 0.0))


def test_divergence_hint_names_a_bar_out_of_its_socket():
    from macromol.backends.driver import divergence_cause
    from macromol.core import build_model, load_scene

    model = build_model(load_scene("reversed-torsion"))
    q, _ = model.initial_state()
    assert divergence_cause(model, 0.0, q, 0.0) is None  # the rest state shows nothing
    held = int(next(i for i in range(model.lattice.n) if model.guard.held[1][i]))
    q2 = q.copy()
    q2[3 * held + 1] += 3e-3 * (1 if q[3 * held + 1] > 0 else -1)  # 3 mm outwards: its centre beyond the socket face
    hint = divergence_cause(model, 1.5, q2, 0.0)
    assert hint is not None and f"particle {held}" in hint and "right socket" in hint and "not the step" in hint
    q3 = q.copy()
    free_mid = model.n_free // 2
    q3[3 * free_mid] += 20e-3  # an inner particle 20 mm off: torn
    assert "the lattice tore" in divergence_cause(model, 2.0, q3, 0.0)


def test_a_divergence_after_the_bar_left_its_socket_says_so_not_smaller_dt():
    from macromol.backends import get_backend
    from macromol.backends.base import Divergence, Status
    from macromol.core import build_model, load_scene

    model = build_model(load_scene("reversed-torsion"))
    backend = get_backend("numba-hht")(model)
    calls = {"n": 0}
    advance = backend._advance
    held = int(next(i for i in range(model.lattice.n) if model.guard.held[1][i]))

    def advance_then_fail(*a):
        calls["n"] += 1
        if calls["n"] == 4:  # the chunk after: it blows up
            raise Divergence(Status.DIVERGED, backend.t, "position became NaN or infinite")
        advance(*a)
        if calls["n"] == 3:  # a held particle pushed out of the right socket, as a too-wide socket lets it
            backend.q[3 * held + 1] *= 2.0

    backend._advance = advance_then_fail
    result = backend.run()
    assert result.status == "diverged"
    assert f"particle {held}" in result.message and "right socket" in result.message
    assert "try a smaller dt" not in result.message


# ---- 6. command-line values -----------------------------------------------------------------------------------
@pytest.mark.parametrize("argv,needle", [
    (["run", "--max-wall", "-1"], "run: --max-wall = -1.0 is not allowed: a wall time > 0 s"),
    (["run", "--max-wall", "0"], "run: --max-wall = 0.0 is not allowed"),
    (["run", "--out", ""], "--out = '' is not allowed: an empty path"),
    (["run", "--set", "scene.name=../../escape"], "scene.name = '../../escape' is not allowed"),
    (["show", "--set", "scene.name=a/b"], "scene.name = 'a/b' is not allowed"),
], ids=["max-wall-negative", "max-wall-zero", "out-empty", "name-escape", "name-slash"])
def test_command_line_values_are_one_line_errors(capsys, tmp_path, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(capsys, *argv, "--no-progress") if argv[0] == "run" else run_cli(capsys, *argv)
    assert code == 2 and needle in one_error_line(err)
    assert not any(tmp_path.parent.glob("escape*"))  # runs/../../escape from tmp_path
    assert not (tmp_path / "runs").exists()  # nothing written


# ---- 7. result files get the umask's permissions ---------------------------------------------------------------
@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_result_files_follow_the_umask(capsys, tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        code, _, err = run_cli(capsys, "run", *TINY, "--out", str(tmp_path / "r"))
    finally:
        os.umask(old)
    assert code == 0, err
    for name in ("samples.parquet", "run.json", "state.parquet"):
        assert stat.S_IMODE((tmp_path / "r" / name).stat().st_mode) == mode, name


# ---- the lock and the liveness helper ---------------------------------------------------------------------------
def test_run_json_records_pid_and_heartbeat_and_the_lock_is_released(capsys, tmp_path):
    out = tmp_path / "r"
    code, _, err = run_cli(capsys, "run", *TINY, "--out", str(out))
    assert code == 0, err
    meta = json.loads((out / "run.json").read_text())
    assert meta["pid"] == os.getpid() and meta["status"] == "completed"
    assert abs(meta["heartbeat_unix"] - time.time()) < 120 and "heartbeat" in meta and "started" in meta
    assert not (out / ".macromol.lock").exists()
    from macromol.outputs import run_is_alive

    assert not run_is_alive(out)
    # a dead writer's "running" file (SIGKILL) is told apart from a live one by the PID
    meta.update(status="running", pid=2**22 + 12345)
    (out / "run.json").write_text(json.dumps(meta))
    assert not run_is_alive(out)
    meta.update(pid=os.getpid())
    (out / "run.json").write_text(json.dumps(meta))
    assert run_is_alive(out)
