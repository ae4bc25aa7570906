"""``macromol calibrate``: the command behind the parser (its arguments are in :mod:`macromol.cli`).

Contract: :func:`run_command` reads the data, claims the output folder before any run,
fits and prints the report (or its JSON); exit status 0 converged, 1 stopped or failed.
"""
from __future__ import annotations

import json
from pathlib import Path

from .data import read_experiment
from ..fileio import json_default
from .fit import PROFILE_FACTOR, calibrate
from .parameters import BOUNDS_OPTION

__all__ = ["run_command", "CALIBRATION_FILES"]


def _bounds_arg(text: str | None, name: str, unit_factor: float):
    """``LO,HI`` of a ``--NAME-bounds`` option in its command-line unit → (lo, hi) in SI (None: not given)."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        lo, hi = (float(x) * unit_factor for x in parts)
    except ValueError:
        raise ValueError(f"{BOUNDS_OPTION[name]} {text!r} is not allowed: LO,HI (two numbers)") from None
    return lo, hi


def run_command(args, print_json) -> int:
    """``macromol calibrate``: read, fit, report.

    The data is read and the output folder claimed (refused when occupied without
    ``--overwrite``) before any model run.

    Parameters
    ----------
    args : argparse.Namespace
        The ``macromol calibrate`` arguments (:mod:`macromol.cli`).
    print_json : callable
        Prints the report with ``--json``.

    Returns
    -------
    int
        Exit status: 0 converged and the fitted run completed, 1 stopped or failed.
    """
    from ..core import load_scene

    overrides = list(args.overrides)
    if args.time_scale is not None:
        overrides.append(f"load.time_scale={args.time_scale}")
    scene = load_scene(args.scene, overrides=overrides, lattice=args.lattice)
    exp = read_experiment(args.experiment, backlash=args.backlash, twist_factor=args.twist_factor)
    from ..backends.base import parse_key_values

    options = parse_key_values(args.option)
    if args.tol is not None:
        from ..backends import get_backend

        options[get_backend(args.backend).tolerance_option()] = args.tol
    start = {}
    if args.start_A0 is not None:
        start["A0"] = args.start_A0 * 1e9
    if args.start_eta0 is not None:
        start["eta0"] = args.start_eta0
    if args.start_yield_shear is not None:
        start["yield_shear"] = args.start_yield_shear * 1e6
    bounds = {}
    for name, text, factor in (("A0", args.A0_bounds, 1e9), ("eta0", args.eta0_bounds, 1.0),
                               ("yield_shear", args.yield_shear_bounds, 1e6)):
        b = _bounds_arg(text, name, factor)
        if b is not None:
            bounds[name] = b
    out = args.out if args.out is not None else Path("runs") / _default_folder_name(scene, args, options)
    from ..outputs import claim_folder

    # before any model run: a bad or occupied folder, or one another process writes (issue 21)
    lock = claim_folder(out, overwrite=args.overwrite, results=CALIBRATION_FILES)
    out = Path(out)
    try:
        return _calibrate_into(args, scene, exp, options, start, bounds, out, print_json)
    finally:
        lock.release()
#: the files of one calibration (what ``--overwrite`` replaces)
CALIBRATION_FILES = ("evaluations.jsonl", "calibration.json", "fitted_curve.csv", "overlay.png")


def _default_folder_name(scene, args, options) -> str:
    """``calibrate-SCENE-LATTICE-KEY``, KEY a short hash of what the fit depends on."""
    import hashlib

    try:
        data = hashlib.sha256(Path(args.experiment).read_bytes()).hexdigest()
    except OSError:
        data = str(args.experiment)
    ident = {"scene_hash": scene.hash(), "experiment": data, "backend": args.backend, "options": options,
             **{k: getattr(args, k, None) for k in ("backlash", "twist_factor", "start_A0", "start_eta0", "damping_ratio",
                                                     "fix", "A0_bounds", "eta0_bounds", "points", "max_evals", "fd_step")}}
    # the yield parameter's options only when given: the paper's law keeps its folder names
    ident.update({k: getattr(args, k) for k in ("start_yield_shear", "yield_shear_bounds")
                  if getattr(args, k, None) is not None})
    key = hashlib.sha256(json.dumps(ident, sort_keys=True, default=json_default).encode()).hexdigest()[:12]
    return f"calibrate-{scene.name}-{'x'.join(map(str, scene.lattice))}-{key}"


def _calibrate_into(args, scene, exp, options, start, bounds, out, print_json) -> int:
    import sys

    rep = calibrate(scene, exp, backend=args.backend, backend_options=options, start=start, fix=args.fix, bounds=bounds,
                    damping_ratio=args.damping_ratio, points=args.points, max_evals=args.max_evals, fd_step=args.fd_step,
                    scheduler=args.scheduler, out=out, progress=not (args.json or args.no_progress), plot=not args.no_plot,
                    unit_check=not args.skip_unit_check, max_wall_s=args.max_wall)
    if args.json:
        print_json(rep)
    else:
        _print_report(rep)
    for w in rep["warnings"]:
        print(f"macromol: warning: {w}", file=sys.stderr)
    return 0 if rep["status"] == "completed" and rep["fitted_run_status"] == "completed" else 1


def _print_report(rep: dict) -> None:
    f, st, u, res, ev = rep["fitted"], rep["start"], rep["uncertainty"], rep["residual"], rep["evaluations"]
    lat = "x".join(map(str, rep["lattice"]))
    print(f"calibrate {rep['scene']} [{lat}] with {rep['backend']} against {rep['experiment']['path']} "
          f"({len(rep['experiment']['specimens'])} specimen(s)): {rep['status']} — {rep['optimizer']['message']}")
    tau_st = (f", τ_y = {st['yield_shear_Pa'] / 1e6:.6g} MPa ({st['source']['yield_shear']})"
              if "yield_shear_Pa" in st else "")
    tau_fit = f", τ_y = {f['yield_shear_MPa']:.6g} MPa" if "yield_shear_MPa" in f else ""
    print(f"  start : A0 = {st['A0_Pa'] / 1e9:.6g} GPa ({st['source']['A0']}), eta0 = {st['eta0_Pa_s']:.6g} Pa·s "
          f"({st['source']['eta0']}){tau_st}")
    print(f"  fitted: A0 = {f['A0_GPa']:.6g} GPa, eta0 = {f['eta0_Pa_s']:.6g} Pa·s{tau_fit}   (lattice-independent)")
    print(f"          A = {f['raw']['A']:.6g} {f['raw']['A_unit']}, f = {f['raw']['f_N_s_per_m']:.6g} N·s/m   "
          f"(raw eq. 3, l = {rep['spacing_mm']:.4g} mm); lattice C44 = {f['shear_modulus_C44_Pa'] / 1e9:.4g} GPa")
    g = lambda v, fmt=".3g": "undetermined" if v is None else format(v, fmt)
    for name in rep["fitted_parameters"]:
        prof = u["profile"][name]
        print(f"  {name:<5}: std of ln = {g(u['std_ln'][name])} (±{g(u['rel_std_pct'][name])} %), sensitivity "
              f"{u['sensitivity_rms_rel_per_ln'][name]:.3g} per ln, Δχ² ×/÷{PROFILE_FACTOR:g} = "
              f"{g(prof['low']['delta_chi2'])} / {g(prof['high']['delta_chi2'])}, "
              f"{'identifiable' if u['identifiable'][name] else 'NOT identifiable'}")
    cm, names = u.get("correlation_matrix"), rep["fitted_parameters"]
    if cm is not None:
        pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
        print("  correlation of " + "; ".join(f"ln {a}, ln {b}: {cm[a][b]:.3f}" for a, b in pairs))
    if rep.get("yield_limit"):
        yl = rep["yield_limit"]
        print(f"  yield_shear limit of the law at the fitted A0: {yl['at_fitted_A0_Pa'] / 1e6:.4g} MPa "
              f"({yl['ratio_to_A0']:.4g} × A0){' — reached' if yl['reached'] else ''}")
    print(f"  distance (RMS / peak torque): {res['rms_rel']:.4g} ({res['rms_Nm']:.4g} N·m), start {res['start_rms_rel']:.4g}; "
          + ", ".join(f"specimen {s}: {v:.4g}" for s, v in res["per_specimen"].items()))
    sc = rep["scatter"]
    if sc.get("rms_rel") is not None:
        print(f"  specimen scatter: {sc['rms_rel']:.4g} of the peak torque ({sc['rms_Nm']:.4g} N·m) on branches {sc['branches']}")
    pre_runs = f", {ev['precalibration']} pre-calibration" if "precalibration" in ev else ""
    print(f"  {ev['total']} model runs ({ev['point']} points, {ev['jacobian']} Jacobian, {ev['profile']} profile{pre_runs}), "
          f"{rep['wall_s']:.3g} s wall ({rep['parallel']})")
    for k, v in rep["outputs"].items():
        print(f"  {k}: {v}")
