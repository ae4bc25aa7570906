"""``macromol bench``: work-precision, scaling and speed, as sub-commands of the main CLI.

Contract: :func:`add_arguments` fills the ``bench`` parser, :func:`run_command` runs the
chosen sub-command and returns the exit status. Bad input raises ValueError with a
one-line message (the main CLI prints it as ``macromol: error: …``).
"""
from __future__ import annotations

import math
import os

__all__ = ["add_arguments", "run_command"]


def add_arguments(p) -> None:
    """The ``bench`` sub-commands and their options."""
    sub = p.add_subparsers(dest="bench_command", required=True)
    s = sub.add_parser("work-precision", help="sweep each back end's accuracy knob: error against wall time, log-log")
    s.add_argument("scene", nargs="?", default="reversed-torsion", help="bundled scene or .toml (default: %(default)s)")
    s.add_argument("--lattice", default="16,63", help="comma-separated lattices (default: %(default)s)")
    s.add_argument("--backends", help="comma-separated back ends (default: every registered one)")
    s.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override added after the sweep case's (repeatable)")
    s.add_argument("--scene-as-is", action="store_true",
                   help="sweep the scene as it is, without the documented sweep case (docs/benchmarks.md)")
    s.add_argument("--range", dest="ranges", action="append", default=[], metavar="BACKEND=V1,V2,...",
                   help="knob values of one back end, replacing the default range (repeatable)")
    s.add_argument("--reference", metavar="BACKEND:KEY=VALUE", help="reference run (default: heyoka:tol=1e-13)")
    s.add_argument("--check-reference", metavar="BACKEND:KEY=VALUE",
                   help="independent run that checks the reference (default: numba-explicit:dt_factor=0.5)")
    s.add_argument("--insist", action="store_true",
                   help="sweep against a reference or check that decides the mode switches elsewhere than the swept "
                        "points (located events against control instants), which is otherwise refused")
    s.add_argument("--repeats", type=int, default=3, help="timed runs after the warm-up (default: %(default)s)")
    s.add_argument("--timing-budget", type=float, default=60.0,
                   help="no further timed repeat starts after this many seconds of one point (default: %(default)s)")
    s.add_argument("--max-wall", type=float, default=900.0, help="wall-time cap of one run [s] (default: %(default)s)")
    _dask_args(s)
    s.add_argument("--out", default="runs/bench/work-precision", help="output folder (default: %(default)s)")
    s.add_argument("--json", action="store_true", help="print the measurements as JSON on stdout (for scripts)")
    s = sub.add_parser("scaling", help="explicit step cost and peak memory against the lattice size (default 16 … 1e5 particles; 208x70x70 = 1e6 runs in ~6 GB)")
    s.add_argument("--sizes", help="comma-separated lattices (default: 16 … 97x33x33 = 105633 particles)")
    s.add_argument("--steps", type=int, default=300, help="steps per timed stretch (default: %(default)s)")
    s.add_argument("--repeats", type=int, default=3, help="timed stretches per lattice (default: %(default)s)")
    s.add_argument("--backends", default="numba-explicit",
                   help="comma-separated explicit back ends, e.g. numba-explicit,lammps (default: %(default)s)")
    s.add_argument("--ranks", default="1", help="comma-separated MPI rank counts of the back ends with a 'ranks' option: lammps (default: %(default)s)")
    s.add_argument("--out", default="runs/bench/scaling", help="output folder (default: %(default)s)")
    s.add_argument("--json", action="store_true", help="print the measurements as JSON on stdout (for scripts)")
    s = sub.add_parser("compile", help="compile time of each back end in a fresh process, cold and warm caches")
    s.add_argument("--backends", help="comma-separated back ends (default: every registered one)")
    s.add_argument("--lattice", default="16,63", help="comma-separated lattices (default: %(default)s)")
    s.add_argument("--cache", default="cold,warm",
                   help="cache states: cold (empty Numba/heyoka disk caches), warm (default: %(default)s)")
    s.add_argument("--out", default="runs/bench/compile", help="output folder (default: %(default)s)")
    s.add_argument("--json", action="store_true", help="print the measurements as JSON on stdout (for scripts)")
    s = sub.add_parser("speed", help="kernel and step timings (ns per pair, µs per step)")
    s.add_argument("--pair-lattices", default="160,28x10x10")
    s.add_argument("--step-lattices", default="160,28x10x10")
    s.add_argument("--json", action="store_true", help="print the measurements as JSON on stdout (for scripts)")


def _dask_args(s) -> None:
    s.add_argument("--scheduler", help="Dask scheduler address (tcp://… or a scheduler-file .json) or 'serial'; "
                                       "default: a LocalCluster on this machine")
    s.add_argument("--workers", type=int, default=2, help="workers of the default LocalCluster (default: %(default)s)")


def _positive(name: str, value, integer: bool = False):
    if value is None:
        return value
    ok = value >= 1 if integer else (value > 0 and math.isfinite(value))
    if not ok:
        raise ValueError(f"--{name} = {value!r} is not allowed: {'an integer ≥ 1' if integer else 'a number > 0'}")
    return value


def run_command(args, print_json) -> int:
    """Run ``macromol bench SUBCOMMAND``; returns the exit status."""
    # one BLAS thread per process before numpy's BLAS starts its pool (see docs/benchmarks.md)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    if args.bench_command == "work-precision":
        return _work_precision(args, print_json)
    if args.bench_command == "scaling":
        return _scaling(args, print_json)
    if args.bench_command == "compile":
        return _compile(args, print_json)
    from .speed import main as speed_main

    argv = ["--pair-lattices", args.pair_lattices, "--step-lattices", args.step_lattices] + (["--json"] if args.json else [])
    return speed_main(argv)


def _work_precision(args, print_json) -> int:
    from .work_precision import parse_backend_spec, parse_range, work_precision

    _positive("repeats", args.repeats, integer=True)
    _positive("workers", args.workers, integer=True)
    _positive("timing-budget", args.timing_budget)
    _positive("max-wall", args.max_wall)
    lattices = [x.strip() for x in args.lattice.split(",") if x.strip()]
    if not lattices:
        raise ValueError(f"--lattice = {args.lattice!r} is not allowed: comma-separated lattices, e.g. 16,63")
    backends = [b.strip() for b in args.backends.split(",")] if args.backends else None
    ranges = dict(parse_range(r) for r in args.ranges)
    out = work_precision(args.scene, lattices, backends, args.out, overrides=tuple(args.overrides), ranges=ranges,
                         scheduler=args.scheduler, n_workers=args.workers, repeats=args.repeats,
                         timing_budget_s=args.timing_budget, max_wall_s=args.max_wall, progress=not args.json,
                         use_sweep_case=not args.scene_as_is,
                         reference=parse_backend_spec(args.reference) if args.reference else None,
                         check_reference=parse_backend_spec(args.check_reference) if args.check_reference else None,
                         insist=args.insist)
    import sys

    for w in out["warnings"]:
        print(f"macromol: warning: {w}", file=sys.stderr)
    if args.json:
        print_json({"records": [{k: v for k, v in r.items() if k != "options"} for r in out["records"]],
                    "references": out["references"], "cost_to_reach_error": out["cost_to_reach_error"], "outputs": out["outputs"],
                    "warnings": out["warnings"]})
        return 0
    for lat, ref in out["references"].items():
        print(f"lattice {lat}: reference {ref['reference']['backend']} {ref['reference']['setting']}, "
              f"check {ref['check']['backend']} {ref['check']['setting']}: distance {ref['distance']:.3g}")
    print(f"{'lattice':<8} {'backend':<15} {'setting':<18} {'status':<11} {'error':>10} {'wall_s':>9} {'steps':>9}")
    for r in out["records"]:
        print(f"{r['lattice']:<8} {r['backend']:<15} {r['setting']:<18} {r['status']:<11} {r['error']:>10.3g} "
              f"{r['wall_s']:>9.3g} {r['steps']:>9d}")
    print("outputs: " + ", ".join(f"{v}" for v in out["outputs"].values()))
    return 0


def _scaling(args, print_json) -> int:
    from .scaling import DEFAULT_SIZES, scaling

    _positive("steps", args.steps, integer=True)
    _positive("repeats", args.repeats, integer=True)
    sizes = [x.strip() for x in args.sizes.split(",")] if args.sizes else list(DEFAULT_SIZES)
    backends = [x.strip() for x in args.backends.split(",") if x.strip()]
    from ..backends import OPTIONAL_BACKENDS, get_backend
    from .scaling import explicit_backends

    for b in backends:
        if b in OPTIONAL_BACKENDS:
            get_backend(b)  # a missing extra says what to install, before any lattice is built
    allowed = explicit_backends()
    for b in backends:
        if b not in allowed:
            raise ValueError(f"--backends {b!r} is not allowed: {', '.join(allowed)} (the fixed-step explicit back ends, on the clamped scene)")
    try:
        ranks = [int(x) for x in args.ranks.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--ranks {args.ranks!r} is not allowed: comma-separated integers ≥ 1") from None
    if not ranks or min(ranks) < 1:
        raise ValueError(f"--ranks {args.ranks!r} is not allowed: comma-separated integers ≥ 1")
    out = scaling(sizes, args.steps, args.repeats, args.out, progress=not args.json, backends=backends, ranks=ranks)
    if args.json:
        print_json(out)
        return 0
    print(f"{'lattice':<10} {'particles':>9} {'backend':<15} {'ranks':>5} {'µs/step':>10} {'ns/particle/step':>17} "
          f"{'peak RSS MB':>12}  status")
    for r in out["rows"]:
        if r.get("status") == "completed":
            print(f"{r['lattice']:<10} {r['particles']:>9d} {r['backend']:<15} {r['ranks']:>5d} {r['step_us']:>10.4g} "
                  f"{r['ns_per_particle_step']:>17.4g} {r['peak_rss_bytes'] / 2**20:>12.1f}  completed")
        else:
            print(f"{r['lattice']:<10} {'':>9} {r.get('backend', ''):<15} {r.get('ranks', 1):>5} {'':>10} {'':>17} {'':>12}  "
                  f"{r['status']}")
    for key, fit in out["fits"].items():
        if fit:
            print(f"{key}: cost ∝ N^{fit['cost_exponent_large']:.3f} (N ≥ 1000), memory ≈ {fit['memory_base_bytes'] / 2**20:.0f} MB + "
                  f"{fit['memory_bytes_per_particle']:.0f} B/particle; largest lattice that fits in "
                  f"{fit['memory_available_bytes'] / 2**30:.1f} GB available: {fit.get('largest_fitting_lattice')} "
                  f"({fit.get('largest_fitting_particles', 0):,} particles)")
    print(f"outputs: {out['outputs']['json']}")
    return 0


def _compile(args, print_json) -> int:
    from .compile_times import compile_times

    words = lambda text: [x.strip() for x in text.split(",") if x.strip()]  # noqa: E731
    lattices, caches = words(args.lattice), words(args.cache)
    if not lattices:
        raise ValueError(f"--lattice = {args.lattice!r} is not allowed: comma-separated lattices, e.g. 16,63")
    out = compile_times(words(args.backends) if args.backends else None, lattices, caches, args.out,
                        progress=not args.json)
    if args.json:
        print_json(out)
        return 0 if all(r["status"] == "completed" for r in out["rows"]) else 1
    print(f"{'backend':<15} {'lattice':<8} {'cache':<6} {'wall s':>8} {'CPU s':>8}  status")
    for r in out["rows"]:
        print(f"{r['backend']:<15} {r['lattice']:<8} {r['cache']:<6} {r['wall_s']:>8.3g} {r['cpu_s']:>8.3g}  "
              f"{r['status']}{(': ' + r['message']) if r['message'] else ''}")
    print(f"outputs: {out['outputs']['json']}")
    return 0 if all(r["status"] == "completed" for r in out["rows"]) else 1
