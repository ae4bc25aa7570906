"""Speed of the compiled force kernel: nanoseconds per pair-list entry (``benchmarks/speed.py``, the asv suite).

Moved here from ``backends/kernels.py``: measuring the kernels is not their job.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit

from macromol.backends.kernels import KERNEL, CompiledModel, generalized_force

__all__ = ["ns_per_pair_entry"]

# (not named time_*: asv imports every module of benchmarks/ and would take it for a benchmark)


@njit(**KERNEL)
def _repeat_force(n, q, v, theta_R, omega_R, m, pairs, Q, aux):
    for _ in range(n):
        generalized_force(q, v, theta_R, omega_R, m, pairs, Q, aux, False)


def ns_per_pair_entry(model, repeats: int = 7, min_seconds: float = 0.02, seed: int = 0, clock: str = "thread") -> float:
    """Nanoseconds per pair-list entry of the force-only path (median of ``repeats``).

    ``model`` is a Model or a CompiledModel. The state is the rest lattice with a small
    random displacement (well inside skin/2, no rebuild) and random velocities; the kernel
    (:func:`generalized_force`, ``with_energy=False``) is looped inside compiled code, as an
    integrator calls it, so no Python dispatch is timed. Divides by the number of entries of
    the neighbour list (cutoff + skin; about half of them interact at rest), every O(N) part
    of the call included. ``clock="thread"`` times the CPU time of this thread (robust on a
    shared machine), ``"wall"`` the elapsed time.
    """
    timer = {"thread": time.thread_time, "wall": time.perf_counter}[clock]
    cm = model if isinstance(model, CompiledModel) else CompiledModel(model)
    m = cm.model
    rng = np.random.default_rng(seed)
    q, v = m.initial_state()
    q = q.copy()
    q[: 3 * cm.n_free] += 0.05 * m.skin * rng.uniform(-1.0, 1.0, 3 * cm.n_free)
    v = 1e-3 * rng.standard_normal(len(v))
    th = float(m.controller.theta_start)
    Q, aux = cm.forces(q, v, th, 0.0)  # places the list for this state
    pairs = cm.neighbours
    args = cm.args
    _repeat_force(1, q, v, th, 0.0, args, pairs, Q, aux)
    n = 1
    while True:  # calibrate the inner loop count
        t0 = timer()
        _repeat_force(n, q, v, th, 0.0, args, pairs, Q, aux)
        if timer() - t0 >= min_seconds:
            break
        n *= 2
    times = []
    for _ in range(max(int(repeats), 1)):
        t0 = timer()
        _repeat_force(n, q, v, th, 0.0, args, pairs, Q, aux)
        times.append((timer() - t0) / n)
    return float(np.median(times)) * 1e9 / max(len(pairs), 1)
