"""Compile time of each back end as a new process pays it, with cold and warm on-disk caches.

Contract: :func:`compile_times` starts one fresh Python process per (back end, lattice, cache
state), builds the model there untimed and times ``prepare()`` — the Numba JIT of the force
and step kernels (``cache=True``) and, for heyoka, the Taylor integrator's LLVM compilation —
in wall and CPU seconds of that process. ``cold``: empty Numba and heyoka disk caches in a
temporary folder (what a first run after installing pays); ``warm``: the caches of earlier
runs (every later run). Rows are written to ``compile_times.json`` as they finish.

The asv suite measures the same quantity (``bench_backends.CompileFreshProcess``); this tool
gives the table of the issue note in one command: ``macromol bench compile``.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from macromol.fileio import atomic_write
from macromol.progress import progress_bar

__all__ = ["CACHE_STATES", "child_setup", "compile_times", "measure_compile"]

CACHE_STATES = ("cold", "warm")

def child_setup(backend: str, lattice: str, cache: str) -> str:
    """Python source that prepares a fresh process: the cache folders (a temporary one when
    ``cache == "cold"``), imports, the model and back-end class ``cls`` — all untimed.
    Shared with the asv benchmark ``bench_backends.CompileFreshProcess``."""
    cold = ""
    if cache == "cold":
        cold = ("import os, tempfile; d = tempfile.mkdtemp(prefix='macromol_cold_'); os.environ['NUMBA_CACHE_DIR'] = d\n"
                "try:\n    import heyoka; heyoka.llvm_state.set_diskcache_path(d)\nexcept ImportError:\n    pass\n")
    return (cold + "import os; os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')\n"
            "from macromol.core import build_model, load_scene\nfrom macromol.backends import get_backend\n"
            f"model = build_model(load_scene('reversed-torsion', lattice={str(lattice)!r}))\n"
            f"cls = get_backend({backend!r})\n")


#: the timed part of the child: prepare() in wall and CPU seconds
_TIMED = ("import json, time\nb = cls(model)\nw0, c0 = time.perf_counter(), time.process_time()\nb.prepare()\n"
          "print(json.dumps({'wall_s': time.perf_counter() - w0, 'cpu_s': time.process_time() - c0}))\n")


def measure_compile(backend: str, lattice: str, cache: str, timeout_s: float = 900.0) -> dict:
    """One fresh process: ``prepare()`` of ``backend`` on ``lattice`` with ``cache`` (cold|warm)."""
    if cache not in CACHE_STATES:
        raise ValueError(f"cache = {cache!r} is not allowed: one of {', '.join(CACHE_STATES)}")
    row = {"backend": backend, "lattice": str(lattice), "cache": cache}
    try:
        proc = subprocess.run([sys.executable, "-c", child_setup(backend, lattice, cache) + _TIMED], capture_output=True,
                              text=True, timeout=timeout_s, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    except subprocess.TimeoutExpired:
        return {**row, "status": "timeout", "wall_s": math.nan, "cpu_s": math.nan, "message": f"> {timeout_s:g} s"}
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        tail = proc.stderr.strip().splitlines()[-1:] or ["no output"]
        return {**row, "status": "failed", "wall_s": math.nan, "cpu_s": math.nan, "message": tail[0]}
    return {**row, "status": "completed", **json.loads(lines[-1]), "message": ""}


def compile_times(backends=None, lattices=("16", "63"), caches=CACHE_STATES, folder="runs/bench/compile",
                  progress: bool = True) -> dict:
    """Cold and warm compile time of every back end on every lattice, one fresh process each.

    Parameters
    ----------
    backends : sequence of str, optional
        Default: every registered back end.
    lattices : sequence of str
    caches : sequence of {"cold", "warm"}
        A warm measurement after a cold one of the same back end reuses the caches the
        ordinary runs of this machine keep (the cold one writes to its own temporary folder).
    folder : path
        ``compile_times.json`` is rewritten atomically after each measurement.

    Returns
    -------
    dict
        ``rows`` (backend, lattice, cache, status, wall_s, cpu_s, message) and ``outputs``.
    """
    from macromol.backends import BACKENDS, get_backend
    names = list(backends) if backends else sorted(BACKENDS)
    for n in names:
        get_backend(n)  # an unknown name: one line with the close matches, before any process starts
    for c in caches:
        if c not in CACHE_STATES:
            raise ValueError(f"--cache = {c!r} is not allowed: one of {', '.join(CACHE_STATES)}")
    from macromol.core import load_scene

    for lat in lattices:
        load_scene("reversed-torsion", lattice=str(lat))  # a bad lattice: one line here
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [(n, str(lat), c) for lat in lattices for n in names for c in caches]
    bar = progress_bar(progress, total=len(jobs), desc="compile", unit="process")
    rows = []
    path = folder / "compile_times.json"
    for n, lat, c in jobs:
        rows.append(measure_compile(n, lat, c))
        atomic_write(path, lambda p: Path(p).write_text(json.dumps(rows, indent=2)))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return {"rows": rows, "outputs": {"json": str(path)}}
