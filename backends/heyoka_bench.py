"""Measurements of the heyoka back end: compile time, run time, accuracy against tol.

Contract: ``python -m macromol.backends.heyoka_bench COMMAND`` prints one table (``--json``:
one JSON object per line) of figures the docs quote, so they can be re-measured:

* ``compile --lattice 16 63 160 --switches events select``: expression construction and JIT
  time, cold (an empty on-disk cache in a temporary folder, in-memory cache cleared), warm
  (the on-disk cache of the cold compile, in-memory cleared: what a second process pays) and
  hot (in-memory cache). ``--trace`` turns heyoka's logger to trace (where compile time goes).
* ``run --lattice 16 63 160 --switches events select``: CPU time per Taylor step on the
  clamped one-way case (glued grips, 0.5° at ×50; pair switches only).
* ``accuracy --scene ... --set key=value --tols 1e-6 1e-9 1e-12``: each tol, with and
  without event-located switches, against the event-located run at tol 1e-15 (curve
  distance over twist, largest torque difference over the common samples relative to the
  peak, final displacement difference in l, ledger residual).

CPU times are ``time.process_time()`` of this process (the machine is shared; wall times
are printed too).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time

import numpy as np

import heyoka as hy

from ..core import build_model, load_scene
from ..core.columns import COL
from ..core.curves import curve_distance
from . import get_backend


def _emit(row: dict, as_json: bool):
    if as_json:
        print(json.dumps(row), flush=True)
    else:
        print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)


def _clamped(lattice: str):
    return build_model(load_scene("clamped-torsion", overrides=["load.angles_deg=[0.5]", "load.time_scale=50"]), lattice)


def cmd_compile(args):
    if args.trace:
        hy.set_logger_level_trace()
    orig = hy.llvm_state.get_diskcache_path()
    with tempfile.TemporaryDirectory(prefix="heyoka_cold_") as tmp:
        hy.llvm_state.set_diskcache_path(tmp)
        try:
            for lat in args.lattice:
                m = _clamped(lat) if args.scene is None else build_model(load_scene(args.scene, overrides=args.set), lat)
                for sw in args.switches:
                    row = {"lattice": lat, "switches": sw}
                    for phase in ("cold", "warm", "hot"):
                        if phase != "hot":
                            hy.llvm_state.clear_memcache()
                        if phase == "cold":
                            hy.llvm_state.clear_diskcache()
                        b = get_backend("heyoka")(m, tol=args.tol, switches=sw)
                        t0 = time.perf_counter()
                        b.prepare()
                        row[f"{phase}_s"] = time.perf_counter() - t0
                        row[f"{phase}_jit_s"] = b.stats.jit_s
                        if phase == "cold":
                            row["build_s"] = b.stats.build_s
                            row["dim"] = b.system.dim
                            row["pairs"] = len(b.system.pairs)
                            row["events"] = len(b.system.events)
                            row["disk_bytes"] = b.stats.jit_cache_growth_bytes
                    _emit(row, args.json)
        finally:
            hy.llvm_state.set_diskcache_path(orig)


def cmd_run(args):
    for lat in args.lattice:
        m = _clamped(lat) if args.scene is None else build_model(load_scene(args.scene, overrides=args.set), lat)
        for sw in args.switches:
            b = get_backend("heyoka")(m, tol=args.tol, switches=sw)
            b.prepare()
            c0, w0 = time.process_time(), time.perf_counter()
            r = b.run(max_wall_s=args.max_wall)
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            st = r.statistics
            _emit({"lattice": lat, "switches": sw, "tol": args.tol, "status": r.status,
                   "t_sim": float(r.samples[COL.t].iloc[-1]), "steps": st["steps"], "events": st["events"],
                   "cpu_us_per_step": cpu / max(st["steps"], 1) * 1e6, "cpu_s": cpu, "wall_s": wall,
                   "compile_s": st["compile_s"], "max_step_s": st["max_step_s"], "missed": st["missed_switches"],
                   "residual": r.energy_residual_rel()}, args.json)


def _compare(r, ref, q, q_ref, l):
    a, b = r.samples, ref.samples
    common = a.merge(b, on=COL.t, suffixes=("", "_ref"))
    peak = float(np.max(np.abs(b[COL.torque])))
    dT = float(np.max(np.abs(common[COL.torque] - common[COL.torque + "_ref"]))) / peak if len(common) else math.nan
    return {"curve_distance": curve_distance(a, ref.samples), "max_dT_rel": dT, "common_samples": len(common),
            "final_dq_l": float(np.max(np.abs(q[:-1] - q_ref[:-1]))) / l if len(q) > 1 else math.nan}


def cmd_accuracy(args):
    m = build_model(load_scene(args.scene, overrides=args.set), args.lattice[0])
    l = m.lattice.spacing
    ref = None
    # event-located runs first: their tol 1e-15 run is the reference of every run
    for sw in sorted(args.switches, key=lambda x: x != "events"):
        runs = {}
        for tol in [*args.tol_list, 1e-15]:
            b = get_backend("heyoka")(m, tol=tol, switches=sw, high_accuracy=tol <= 1e-14 and args.high_accuracy)
            b.prepare()
            c0 = time.process_time()
            r = b.run()
            runs[tol] = (r, b.q.copy(), time.process_time() - c0)
            if args.save:
                r.samples.to_parquet(f"{args.save}/{sw}_{tol:g}.parquet")
        if ref is None:
            ref = runs[1e-15]
        for tol, (r, q, cpu) in runs.items():
            st = r.statistics
            row = {"switches": sw, "tol": tol, "status": r.status, "steps": st["steps"], "events": st["events"],
                   "cpu_s": cpu, "missed": st["missed_switches"], "residual": r.energy_residual_rel()}
            if r is not ref[0]:
                row.update(_compare(r, ref[0], q, ref[1], l))
            _emit(row, args.json)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m macromol.backends.heyoka_bench", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name, func in (("compile", cmd_compile), ("run", cmd_run), ("accuracy", cmd_accuracy)):
        s = sub.add_parser(name)
        s.add_argument("--lattice", nargs="+", default=["16"])
        s.add_argument("--switches", nargs="+", default=["events", "select"], choices=["events", "select"])
        s.add_argument("--scene", default=None if name != "accuracy" else "one-way-torsion")
        s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
        s.add_argument("--json", action="store_true")
        s.set_defaults(func=func)
        if name != "accuracy":
            s.add_argument("--tol", type=float, default=1e-12)
        if name == "compile":
            s.add_argument("--trace", action="store_true", help="heyoka logger at trace level")
        if name == "run":
            s.add_argument("--max-wall", type=float, default=600.0)
        if name == "accuracy":
            s.add_argument("--tols", nargs="+", type=float, default=[1e-6, 1e-9, 1e-12], dest="tol_list")
            s.add_argument("--high-accuracy", action="store_true", help="heyoka high-accuracy mode for the 1e-15 reference")
            s.add_argument("--save", help="folder for the samples of every run (parquet)")
    args = p.parse_args(argv)
    args.func(args)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
