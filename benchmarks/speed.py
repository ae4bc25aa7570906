"""Speed figures of the compiled kernels and the Numba back ends (issue figures, asv helpers).

Contract: small functions that each measure one figure on a freshly built model and return
it (medians of repeats measured in one process): ns per pair-force evaluation, µs per
explicit step, wall time of a run. ``python -m macromol.benchmarks.speed --json`` prints the
table; asv benchmarks call the same functions so both report the same quantities.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

from macromol.benchmarks.kernel_speed import ns_per_pair_entry
from macromol.core.columns import COL

__all__ = ["pair_force_ns", "explicit_step_us", "hht_step_us", "hht_factor_ms", "run_wall_s", "main"]


def _model(lattice: str, scene: str = "reversed-torsion", overrides=()):
    from macromol.core import build_model, load_scene

    return build_model(load_scene(scene, overrides=list(overrides)), lattice)


def pair_force_ns(lattice: str, repeats: int = 7) -> float:
    """Nanoseconds per pair-list entry of the compiled force kernel (median of repeats)."""
    return ns_per_pair_entry(_model(lattice), repeats=repeats)


def explicit_step_us(lattice: str, steps: int = 20000, repeats: int = 5) -> float:
    """Microseconds per explicit generalized-α step (compiled loop incl. Verlet checks), median.

    The clamped scene (no contact) twisted slowly, so the figure is the lattice's own cost.
    """
    from macromol.backends import get_backend

    m = _model(lattice, "clamped-torsion")
    b = get_backend("numba-explicit")(m)
    b.prepare()
    return _median_step_us(b, steps, b.dt, repeats)


def _median_step_us(b, steps: int, dt: float, repeats: int) -> float:
    """Median µs per step of ``repeats`` stretches of ``steps`` steps, driven at the scene's rate.

    Timed in CPU time of this thread (the kernels are single-threaded): on a shared machine
    wall time also counts the time the scheduler gave to other processes.
    """
    m = b.model
    q0, v0 = m.initial_state()
    b._start(q0, v0, 0.0, 0.0)
    omega = m.controller.rate
    times = []
    for _ in range(repeats):
        t0 = time.thread_time()
        s0 = b.stats.steps
        b._advance(b.t + steps * dt, omega * b.t, omega)
        times.append((time.thread_time() - t0) / (b.stats.steps - s0))
    return statistics.median(times) * 1e6


def hht_step_us(lattice: str, dt: float = 1e-5, steps: int = 300, repeats: int = 3) -> float:
    """Microseconds per fixed-step HHT step (Newton, tangent refresh, LU) on the clamped scene."""
    from macromol.backends import get_backend

    m = _model(lattice, "clamped-torsion")
    b = get_backend("numba-hht")(m, dt=dt)
    b.prepare()
    return _median_step_us(b, steps, dt, repeats)


def hht_factor_ms(lattice: str, dense: bool, repeats: int = 7) -> float:
    """Milliseconds per HHT tangent refresh (Jacobian, iteration-matrix assembly, LU), median.

    ``dense`` picks the compiled dense LU or SuperLU whatever the model's size: the figure
    that sets :data:`macromol.backends.numba_hht.DENSE_LIMIT`.
    """
    from macromol.backends import get_backend, numba_hht

    m = _model(lattice)
    b = get_backend("numba-hht")(m)
    b.prepare()
    q, v = m.initial_state()
    theta = m.controller.theta_start
    saved = numba_hht.DENSE_LIMIT
    numba_hht.DENSE_LIMIT = 10**9 if dense else 0
    try:
        b._factor(q, v, theta, 0.0, 1e-4)  # first call: allocation, pattern
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            b._factor(q, v, theta, 0.0, 1e-4)
            times.append(time.perf_counter() - t0)
    finally:
        numba_hht.DENSE_LIMIT = saved
    return statistics.median(times) * 1e3


def run_wall_s(lattice: str, backend: str, scene: str = "reversed-torsion", time_scale: float = 1.0, **options) -> dict:
    """Wall and compile time of a whole run of the scene's schedule, with its status and steps."""
    from macromol.backends import get_backend

    m = _model(lattice, scene, [f"load.time_scale={time_scale}"])
    b = get_backend(backend)(m, **options)
    r = b.run()
    return {"lattice": lattice, "backend": backend, "time_scale": time_scale, "status": r.status,
            "wall_s": r.statistics["wall_s"], "compile_s": r.statistics["compile_s"], "steps": r.statistics["steps"],
            "simulated_s": float(r.samples[COL.t].iloc[-1]), "modes_seen": r.modes_seen()}


#: what each figure of ``main`` is, for the table: (title, unit)
_FIGURES = {"pair_force_ns": ("pair-force evaluation", "ns per pair"),
            "explicit_step_us": ("numba-explicit step", "µs per step"),
            "hht_step_us": ("numba-hht step", "µs per step"),
            "hht_factor_ms": ("numba-hht Newton-matrix factorisation", "ms")}


def format_table(out: dict) -> str:
    """The measurements of :func:`main` as a text table, one row per figure and lattice."""
    rows = [("figure", "lattice", "value", "unit")]
    for key, per_lattice in out.items():
        title, unit = _FIGURES[key]
        for lat, value in per_lattice.items():
            if isinstance(value, dict):  # dense and sparse factorisations
                for kind, v in value.items():
                    rows.append((f"{title} ({kind})", lat, f"{v:.4g}", unit))
            else:
                rows.append((title, lat, f"{value:.4g}", unit))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(c.ljust(w) if i != 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip()
             for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m macromol.benchmarks.speed", description=__doc__.split("\n")[0])
    p.add_argument("--pair-lattices", default="160,28x10x10")
    p.add_argument("--step-lattices", default="160,28x10x10")
    p.add_argument("--json", action="store_true", help="print the measurements as JSON on stdout (for scripts)")
    args = p.parse_args(argv)
    out = {"pair_force_ns": {}, "explicit_step_us": {}, "hht_step_us": {}, "hht_factor_ms": {}}
    plan = ([("pair_force_ns", lat, lambda lat=lat: pair_force_ns(lat)) for lat in args.pair_lattices.split(",")]
            + [("explicit_step_us", lat, lambda lat=lat: explicit_step_us(lat)) for lat in args.step_lattices.split(",")]
            + [item for lat in ("16", "63", "160") for item in (
                ("hht_step_us", lat, lambda lat=lat: hht_step_us(lat)),
                ("hht_factor_ms", lat, lambda lat=lat: {"dense": hht_factor_ms(lat, True), "sparse": hht_factor_ms(lat, False)}))])
    for i, (key, lat, measure) in enumerate(plan, 1):
        # a line per figure on stderr: the first ones include a cold compile (~20 s)
        print(f"macromol: bench speed [{i}/{len(plan)}] {_FIGURES[key][0]} on {lat} …", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        out[key][lat] = measure()
        print(f"macromol: bench speed [{i}/{len(plan)}] done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(format_table(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
