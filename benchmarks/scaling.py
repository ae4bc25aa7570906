"""Scaling of the explicit back ends with the lattice size: step cost and peak memory, 16 to 10⁶ particles.

Contract: :func:`scaling` measures each lattice in a fresh child process (so its peak
resident memory is that lattice's own): model build time, back-end prepare time, the median
CPU time per step over a few hundred explicit steps on the clamped scene (no contact, the
lattice's own cost), and the child's peak RSS. :func:`fit_scaling` fits cost ∝ N^k and
memory = a + b·N, and from the fit, the largest lattice that fits in this machine's memory.

Names here avoid asv's prefixes (time_, track_, peakmem_, mem_): asv imports every module of
``benchmarks/`` while it discovers the suite.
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

__all__ = ["explicit_backends", "runs_on_ranks", "DEFAULT_SIZES", "cubic_lattice", "measure_size", "scaling", "fit_scaling", "available_memory_bytes"]

#: cubic lattices of the 30×10×10 mm part (nx = 3(ny − 1) + 1), 16 … 105 633 particles
DEFAULT_SIZES = ("16", "63", "160", "13x5x5", "19x7x7", "28x10x10", "43x15x15", "64x22x22", "97x33x33")


def cubic_lattice(text: str) -> tuple[str, int]:
    """(``NXxNYxNZ``, particles) of a lattice name the scenes accept (``16``, ``63``, ``160`` or ``NXxNYxNZ``)."""
    named = {"16": (4, 2, 2), "63": (7, 3, 3), "160": (10, 4, 4)}
    if text in named:
        nx, ny, nz = named[text]
    else:
        try:
            nx, ny, nz = (int(v) for v in text.lower().split("x"))
        except ValueError:
            raise ValueError(f"--sizes: lattice {text!r} is not allowed: 16, 63, 160 or NXxNYxNZ (e.g. 28x10x10)") from None
    if ny != nz or ny < 2 or nx != 3 * (ny - 1) + 1:
        raise ValueError(f"--sizes: lattice {text!r} is not cubic on the 30x10x10 mm part: "
                         f"allowed NXxNYxNZ with NY = NZ ≥ 2 and NX = 3(NY − 1) + 1 (13x5x5, 19x7x7, 28x10x10, …)")
    return f"{nx}x{ny}x{nz}", nx * ny * nz


def explicit_backends() -> tuple[str, ...]:
    """The registered back ends this benchmark times: the fixed-step explicit ones (capabilities
    ``kind == "explicit"`` and not ``adaptive``: a step count times ``dt`` is their work)."""
    from macromol.backends import BACKENDS

    return tuple(n for n, cls in BACKENDS.items() if cls.capabilities.kind == "explicit" and not cls.capabilities.adaptive)


def runs_on_ranks(backend: str) -> bool:
    """Does ``backend`` run one simulation on several MPI ranks (it has a ``ranks`` option)?"""
    from macromol.backends import get_backend

    return "ranks" in get_backend(backend).options


def measure_size(lattice: str, steps: int = 300, repeats: int = 3, backend: str = "numba-explicit", ranks: int = 1) -> dict:
    """Build, prepare and step one lattice in this process; figures of this process only.

    Call it in a fresh process (as :func:`scaling` does): the peak RSS it reports is the
    process's, imports included — and, for ``lammps`` on ``ranks`` > 1, the sum of its MPI
    ranks' peaks. Step time is the stepping thread's CPU time, except with MPI ranks (the work
    is in other processes): wall time there (``clock`` says which).
    """
    import resource
    import statistics
    import time

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from macromol.backends import get_backend
    from macromol.core import build_model, load_scene

    t0 = time.perf_counter()
    model = build_model(load_scene("clamped-torsion", lattice=lattice))
    build_s = time.perf_counter() - t0
    options = {"ranks": int(ranks)} if runs_on_ranks(backend) else {}
    if ranks != 1 and not options:
        raise ValueError(f"--ranks {ranks}: {backend} does not run on MPI ranks (no 'ranks' option); allowed: 1 for {backend}")
    # each back end takes its own default step: above core.memory.STABILITY_BOUND_ABOVE
    # particles its stability limit is the Gershgorin bound (one pass over the pairs)
    b = get_backend(backend)(model, **options)
    t0 = time.perf_counter()
    b.prepare()
    prepare_s = time.perf_counter() - t0
    q0, v0 = model.initial_state()
    b._start(q0, v0, 0.0, 0.0)
    omega = model.controller.rate
    b._advance(b.t + 2 * b.dt, omega * b.t, omega)  # the drive's rate set (lammps: its set-up run) before timing
    wall = ranks > 1
    clock = time.perf_counter if wall else time.thread_time
    per_step = []
    for _ in range(repeats):
        # thread CPU time: the kernels are single-threaded, and wall time on a shared machine
        # also counts the time the scheduler gave to other processes
        c0, s0 = clock(), b.stats.steps
        b._advance(b.t + steps * b.dt, omega * b.t, omega)
        per_step.append((clock() - c0) / max(b.stats.steps - s0, 1))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports kB
    engine = getattr(b, "engine", None)
    if engine is not None and hasattr(engine, "peak_rss_bytes"):
        rss += engine.peak_rss_bytes()
    us = statistics.median(per_step) * 1e6
    n = int(model.lattice.n)
    return {"backend": backend, "ranks": int(ranks), "clock": "wall" if wall else "thread CPU", "dt_method": getattr(b, "critical_method", None),
            "lattice": "x".join(map(str, model.lattice.shape)), "particles": n, "pair_candidates": int(len(model.pairs)),
            "build_s": build_s, "prepare_s": prepare_s, "dt_s": float(b.dt), "steps_per_repeat": steps, "repeats": repeats,
            "step_us": us, "ns_per_particle_step": us * 1e3 / n, "ns_per_pair_step": us * 1e3 / max(len(model.pairs), 1),
            "peak_rss_bytes": int(rss), "neighbour_rebuilds": int(b.stats.neighbour_rebuilds)}


def _child(lattice: str, steps: int, repeats: int, timeout_s: float, backend: str = "numba-explicit", ranks: int = 1) -> dict:
    code = ("import json, sys; from macromol.benchmarks.scaling import measure_size; "
            f"print('RESULT ' + json.dumps(measure_size({lattice!r}, {steps}, {repeats}, {backend!r}, {int(ranks)})))")
    # a lattice past the memory estimate is what this measures: MACROMOL_ALLOW_LARGE tries it
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MACROMOL_ALLOW_LARGE": "1"}
    try:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        return {"backend": backend, "ranks": int(ranks), "lattice": lattice, "status": f"timeout after {timeout_s:g} s"}
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return {**json.loads(line[7:]), "status": "completed"}
    tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
    # a child killed by the kernel's OOM killer ends with SIGKILL (-9) and no traceback
    status = "out of memory (killed)" if proc.returncode == -9 else f"failed (exit {proc.returncode}): {tail}"
    return {"backend": backend, "ranks": int(ranks), "lattice": lattice, "status": status}


def available_memory_bytes() -> int:
    """MemAvailable of /proc/meminfo (what a new process can take without swapping)."""
    with open("/proc/meminfo") as fh:
        for line in fh:
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("MemAvailable not found in /proc/meminfo")


def fit_scaling(rows: list[dict]) -> dict:
    """Exponent k of step cost ∝ N^k (least squares in log–log), memory = a + b·N, and the largest N that fits.

    The memory fit uses the lattices of 1000 particles and more (below, the interpreter and
    the compiled code dominate); ``largest_fitting_*`` is the lattice of the bar's cubic
    family whose predicted peak RSS stays below the memory available now.
    """
    import numpy as np

    ok = [r for r in rows if r.get("status") == "completed"]
    out: dict = {}
    if len(ok) >= 2:
        n = np.array([r["particles"] for r in ok], float)
        us = np.array([r["step_us"] for r in ok], float)
        big = n >= 1000
        sel = big if big.sum() >= 2 else np.ones_like(big)
        out["cost_exponent_all"] = float(np.polyfit(np.log(n), np.log(us), 1)[0])
        out["cost_exponent_large"] = float(np.polyfit(np.log(n[sel]), np.log(us[sel]), 1)[0])
        rss = np.array([r["peak_rss_bytes"] for r in ok], float)
        b, a = np.polyfit(n[sel], rss[sel], 1)
        out["memory_bytes_per_particle"] = float(b)
        out["memory_base_bytes"] = float(a)
        avail = available_memory_bytes()
        out["memory_available_bytes"] = avail
        if b > 0:
            k = 2
            while (3 * (k - 1) + 1) * k * k * b + a < avail:
                k += 1
            k -= 1
            out["largest_fitting_lattice"] = f"{3 * (k - 1) + 1}x{k}x{k}"
            out["largest_fitting_particles"] = (3 * (k - 1) + 1) * k * k
        out["largest_measured"] = max(ok, key=lambda r: r["particles"])["lattice"]
    return out


def scaling(sizes=DEFAULT_SIZES, steps: int = 300, repeats: int = 3, folder="runs/bench/scaling", progress: bool = True,
            timeout_s: float = 1800.0, backends=("numba-explicit",), ranks=(1,)) -> dict:
    """Measure every lattice (one child process each, one after the other) and fit the scaling.

    Returns ``rows`` (one per lattice, back end and rank count), ``fit`` (:func:`fit_scaling`,
    of the first back end on one rank) and ``fits`` (one per back end and rank count, keyed
    ``backend@ranks``) and ``outputs``; the JSON table is rewritten atomically after each row.
    Rank counts other than 1 apply to the back ends with a ``ranks`` option (lammps).
    """
    names = [cubic_lattice(s)[0] for s in sizes]
    combos = [(b, k) for b in backends for k in ranks if k == 1 or runs_on_ranks(b)]
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    bar = progress_bar(progress, total=len(names) * len(combos), desc="scaling", unit="run")

    def fits():
        return {f"{b}@{k}": fit_scaling([r for r in rows if r.get("backend") == b and r.get("ranks") == k]) for b, k in combos}

    path = folder / "scaling.json"
    try:
        for lat in names:
            for backend, k in combos:
                rows.append(_child(lat, steps, repeats, timeout_s, backend, k))
                f = fits()
                payload = {"rows": rows, "fit": f[f"{combos[0][0]}@{combos[0][1]}"], "fits": f}
                atomic_write(path, lambda p: Path(p).write_text(json.dumps(payload, indent=2)))
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(f"{lat} {backend}@{k}: {rows[-1].get('step_us', math.nan):.4g} µs/step")
    finally:
        if bar is not None:
            bar.close()
    f = fits()
    return {"rows": rows, "fit": f[f"{combos[0][0]}@{combos[0][1]}"], "fits": f, "outputs": {"json": str(path)}}
