"""``macromol report``: the command behind the parser (its arguments are in :mod:`macromol.cli`)."""
from __future__ import annotations

from pathlib import Path

from .build import build_report
from .plan import DEFAULT_BENCH, REPORT_FILES, make_plan
from .store import find_bench_table

__all__ = ["run_command"]


def run_command(args, print_json) -> int:
    """``macromol report``: build the report of the parsed ``args``.

    The output folder is claimed (refused when occupied without ``--overwrite``, or locked by
    another report) before any run; an unfinished report's cache is continued from.

    Parameters
    ----------
    args : argparse.Namespace
        The ``macromol report`` arguments (:mod:`macromol.cli`).
    print_json : callable
        Prints the result with ``--json``.

    Returns
    -------
    int
        Exit status 0.

    Raises
    ------
    ValueError
        A ``--bench`` that holds no work–precision table, a bad plan or folder.
    """
    plan = make_plan(args.scene, args.lattices, quick=args.quick, overrides=args.overrides)
    bench = args.bench if args.bench is not None else (DEFAULT_BENCH if Path(DEFAULT_BENCH).exists() else None)
    if args.bench is not None and find_bench_table(args.bench) is None:
        raise ValueError(f"--bench = {args.bench!r} is not allowed: a CSV file or a folder holding a *work*precision*.csv")
    from ..outputs import claim_folder

    # before any run: a bad or occupied folder, or one another report writes (issue 21); the
    # cache alone (an unfinished report) is continued from, not refused
    lock = claim_folder(args.out, overwrite=args.overwrite, results=REPORT_FILES, resumable=("cache",))
    try:
        out = build_report(plan, args.out, runs_dir=args.runs, bench=bench, refresh=args.refresh,
                           progress=not (args.no_progress or args.json))
    finally:
        lock.release()
    if args.json:
        print_json(out)
    else:
        print(f"report: {out['html']} ({len(out['figures'])} figures, {len(out['tables'])} tables) in {out['wall_s']:.1f} s")
        print(f"  figures (PNG + SVG): {Path(out['html']).parent / 'figures'}")
        print(f"  work–precision: {out['work_precision_source']}")
        computed = sum(r["source"] == "computed" for r in out["runs"])
        print(f"  runs: {len(out['runs'])} ({computed} computed, {len(out['runs']) - computed} reused)")
    return 0
