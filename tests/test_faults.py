"""Issue 21, point 2: fault injection. ``macromol run`` is stopped with SIGINT, SIGTERM and
SIGKILL at random (seeded) instants after it started stepping, for every Numba back end; the
files must stay readable and ``run.json`` must say what happened.

Before issue 21, SIGINT inside numba-explicit's compiled loop ended in ``SystemError:
CPUDispatcher(...) returned a result with an exception set`` and a ``run.json`` left
``running``; SIGTERM left ``running`` too, and nothing told a killed run from a live one.
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

import macromol
from macromol.core.columns import COL
from macromol.runfiles import RunResult
from macromol.outputs import run_is_alive

BACKENDS = ("numba-explicit", "numba-hht")
SIGNALS = ("SIGINT", "SIGTERM", "SIGKILL")
#: (back end, signal) cases of the default suite: the crash the issue reported, and a kill
FAST = {("numba-explicit", "SIGINT"), ("numba-hht", "SIGKILL")}


def _env():
    return {**os.environ, "PYTHONPATH": os.pathsep.join([os.path.dirname(os.path.dirname(macromol.__file__)),
                                                         os.environ.get("PYTHONPATH", "")])}


def _cases():
    for b in BACKENDS:
        for s in SIGNALS:
            marks = () if (b, s) in FAST else (pytest.mark.slow,)
            yield pytest.param(b, s, marks=marks, id=f"{b}-{s}")


@pytest.mark.parametrize("backend,signame", list(_cases()))
def test_a_signal_at_a_random_instant_leaves_readable_files_and_the_right_status(tmp_path, backend, signame):
    rng = random.Random(f"issue21-{backend}-{signame}")  # seeded: the same instants on every machine
    out = tmp_path / "r"
    # long enough that the signal always lands midway: the nine modes on 16 take minutes with the
    # explicit back end, but only ~5 s with HHT, so HHT drives 20× slower (~1.5 min); a signal
    # after the run ended found Python's own handlers back (exit −2, seen on a loaded machine)
    slow = ["--set", "load.rate_deg_s=0.25"] if backend == "numba-hht" else []
    proc = subprocess.Popen([sys.executable, "-m", "macromol.cli", "run", "--lattice", "16", "--backend", backend,
                             "--out", str(out), "--no-progress", "--json", *slow], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=_env())
    try:
        deadline = time.monotonic() + 180
        # stepping has started once the first checkpoint wrote samples.parquet (~2 s of stepping)
        while not (out / "samples.parquet").exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the run never started stepping"
            time.sleep(0.05)
        time.sleep(rng.uniform(0.0, 2.0))
        assert proc.poll() is None
        proc.send_signal(getattr(signal, signame))
        stdout, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = err.decode()
    meta = json.loads((out / "run.json").read_text())  # readable whatever the signal
    samples = pd.read_parquet(out / "samples.parquet")
    assert len(samples) >= 1 and samples[COL.t].is_monotonic_increasing
    assert meta["pid"] == proc.pid and "heartbeat" in meta
    if signame == "SIGKILL":
        assert proc.returncode == -signal.SIGKILL
        assert meta["status"] == "running"
        assert not run_is_alive(out)  # dead PID, lock released by the kernel: not a live run
        return
    assert "Traceback" not in err and "SystemError" not in err, err
    assert proc.returncode == 128 + getattr(signal, signame), err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"macromol: interrupted by {signame} at t = ") and str(out) in last, err
    assert meta["status"] == "interrupted" and meta["signal"] == signame
    # --json still prints the figures of the part that ran, with its status
    printed = json.loads(stdout.decode())
    assert printed["status"] == "interrupted" and printed["outputs"]
    assert not run_is_alive(out)
    result = RunResult.load(out)
    assert result.status == "interrupted" and result.stop_signal == signame
    assert float(samples[COL.t].iloc[-1]) > 0
    assert result.states is not None and result.states[-1].kind == "final"


def test_run_restores_the_signal_handlers_it_found():
    from macromol.backends import get_backend
    from macromol.core import build_model, load_scene

    model = build_model(load_scene("clamped-torsion", overrides=["load.angles_deg=[0.2]", "load.time_scale=20"]))
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    result = get_backend("numba-hht")(model).run()
    assert result.ok
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_sigint_in_process_stops_at_the_next_control_instant_and_raises_after_writing(tmp_path):
    """A caller that loops over runs (verify, report) stops too: RunInterrupted, after the files are final."""
    from macromol.backends import get_backend
    from macromol.backends.base import RunInterrupted
    from macromol.runfiles import RunWriter
    from macromol.core import build_model, load_scene

    model = build_model(load_scene("clamped-torsion", overrides=["load.angles_deg=[1.0]", "load.time_scale=20"]))
    backend = get_backend("numba-explicit")(model)
    calls = {"n": 0}
    writer = RunWriter(tmp_path / "r", backend)
    advance = backend._advance

    def advance_then_signal(*a):
        advance(*a)
        calls["n"] += 1
        if calls["n"] == 5:
            os.kill(os.getpid(), signal.SIGINT)  # arrives while the back end steps, as a Ctrl-C does

    backend._advance = advance_then_signal
    with pytest.raises(RunInterrupted) as info:
        backend.run(sink=writer)
    assert info.value.exit_code == 130
    assert info.value.result.status == "interrupted" and info.value.result.stop_signal == "SIGINT"
    assert calls["n"] == 5  # stopped at the control instant after the signal
    assert json.loads((tmp_path / "r" / "run.json").read_text())["status"] == "interrupted"
