"""``macromol`` command line: scenes, show, run, verify, report, calibrate, bench.

Every verb that prints figures takes ``--json``; every verb that builds a model takes
``--lattice`` and ``--set key=value`` (scene overrides, validated like the file). Bad input
ends with one line ``macromol: error: …`` naming the key, the value and what is allowed,
exit status 2; a run that does not complete exits 1.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

# One BLAS thread unless the user says otherwise, set before numpy loads OpenBLAS: the
# solvers' matrices are small (≤ ~3 000 DOF), and multithreaded OpenBLAS ran the scipy back
# ends 3–10× slower on a shared 2-core machine (issue 4 measurement)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

__all__ = ["main", "describe_model"]

#: `macromol run` warns when the run's own energy ledger misses by more than this fraction of
#: the driven work (the defaults close it to ≤ 0.05 % on the nine-mode scene); one threshold
#: for the warning, the diagrams' rings and the cost table's "trusted" settings
from .runfiles import LEDGER_TRUST as LEDGER_WARNING  # noqa: E402
from .core.columns import COL  # noqa: E402
from .fileio import json_default  # noqa: E402
from .progress import progress_bar  # noqa: E402


class _LazyHelp(str):
    """Help text computed when ``--help`` prints it, not when the parser is built (the back-end
    registry imports Numba: every command would pay for it)."""

    def __new__(cls, fn):
        obj = super().__new__(cls, "(computed)")
        obj.fn = fn
        return obj

    def __mod__(self, params):
        return self.fn() % params


def _backend_names() -> str:
    from .backends import BACKENDS, OPTIONAL_BACKENDS

    missing = [f"{n} (needs pip install \"macromol[{extra}]\")" for n, extra in OPTIONAL_BACKENDS.items() if n not in BACKENDS]
    return ", ".join([*sorted(BACKENDS), *missing])


JSON_HELP = "print the figures as JSON on stdout (for scripts); warnings stay on stderr"


def _print_json(payload) -> None:
    print(json.dumps(payload, indent=2, default=json_default))


def _scene_args(p: argparse.ArgumentParser, scene_default: str | None = "reversed-torsion") -> None:
    p.add_argument("scene", nargs="?", default=scene_default, help="bundled scene name or path to a .toml file (default: %(default)s)")
    p.add_argument("--lattice", help="16, 63, 160 or NXxNYxNZ (cubic); default: the scene's")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, e.g. --set material.s=0.8 (repeatable)")


def _load(args):
    from .core import build_model, load_scene

    scene = load_scene(args.scene, overrides=args.overrides, lattice=args.lattice)
    return scene, build_model(scene)


def describe_law(model) -> dict:
    """The pair law in words and figures: the paper's, or a law that yields (slider, staircase) and where.

    Parameters
    ----------
    model : Model

    Returns
    -------
    dict
        ``kind`` ("paper", "slider" or "staircase"); for a law that yields its yield stress
        and strain, hardening, the bond classes with their yield stretch (and teeth), and the
        continuum's first-yield twist of the specimen (the ``law`` entry of ``macromol show --json``).
    """
    law = model.law
    classes = getattr(law, "plastic_classes", ())
    spec = model.scene.specimen if model.scene is not None else None
    if model.bonds is not None:
        gamma = law.yield_strain
        stretch = law.class_yield_stretch()
        out = {"kind": "slider", "yield_shear_MPa": law.yield_shear / 1e6, "yield_shear_strain": gamma,
               "hardening": law.hardening, "slip_exponent": law.slip_exponent, "bonds": len(model.bonds),
               "classes": [{"distance_l": d, "yield_stretch_percent": 100 * e / d,
                            "bonds": int(np.sum(np.isclose(model.bonds.distance, d)))} for d, e in stretch.items()]}
    elif not classes:
        return {"kind": "paper", "equation": "eq. (3)"}
    else:
        gamma = law.yield_strain
        out = {"kind": "staircase", "yield_shear_MPa": law.yield_shear / 1e6, "yield_shear_strain": gamma,
               "hardening": law.hardening, "tooth_drop": law.tooth_drop,
               "classes": [{"distance_l": c.distance, "tooth_period_percent": 100 * c.period / c.distance,
                            "yield_stretch_percent": 100 * law.rise_half_width * c.period / c.distance,
                            "teeth_in_basin": (c.upper - c.lower) / c.period} for c in classes]}
    if spec is not None:
        # the twist at which the continuum's surface (mid-face) reaches the yield strain
        from .core.grips import first_yield_twist

        out["first_yield_twist_deg_continuum"] = math.degrees(first_yield_twist(gamma, spec.width, spec.length))
    return out


def describe_model(model) -> dict:
    """The figures ``macromol show --json`` prints: the model a user is about to run.

    Parameters
    ----------
    model : Model

    Returns
    -------
    dict
        Scene and its hash, lattice, masses, roots and cutoff, material (lattice-independent
        and raw), the law (:func:`describe_law`), pair and contact candidates, elastic
        constants, Saint-Venant stiffness, critical steps, contact, grips, load schedule and
        its segments, and the model's warnings.
    """
    from .core.model import model_warnings

    law, lat = model.law, model.lattice
    el = law.elastic_constants()
    crit = model.critical_time_step()
    ctrl = model.controller
    scene = model.scene
    out = {
        "scene": scene.name if scene is not None else None,
        "scene_hash": scene.hash() if scene is not None else None,
        "particles": lat.n,
        "lattice": list(lat.shape),
        "spacing_mm": lat.spacing * 1e3,
        "particle_mass_kg": float(lat.masses[0]),
        "total_mass_kg": float(lat.masses.sum()),
        "roots_mm": (law.roots * 1e3).tolist(),
        "cutoff_mm": law.cutoff * 1e3,
        "envelope_start_mm": law.envelope_start * 1e3,
        "material": {
            "A0_Pa": law.A0, "eta0_Pa_s": law.eta0, "p": law.p, "s": law.s, "range": law.interaction_range,
            "A_raw": law.A, "A_raw_unit": f"N/m^{7 + law.p}", "f_raw_N_s_per_m": law.f,
            "bond_stiffness_N_per_m": {"l": float(law.stiffness(lat.spacing)),
                                       "l*sqrt2": float(law.stiffness(lat.spacing * math.sqrt(2))),
                                       "l*sqrt3": float(law.stiffness(lat.spacing * math.sqrt(3))),
                                       "2l": float(law.stiffness(2 * lat.spacing))},
        },
        "law": describe_law(model),
        "pairs_interacting": model.interacting_pairs_at_rest(),
        "pair_candidates": int(len(model.pairs)),
        "contact_candidates": {"left": model.contacts.count(0), "right": model.contacts.count(1)},
        "glued": {"left": int(len(model.glued_left)), "right": int(len(model.glued_right))},
        "elastic": {"C11_GPa": el["C11"] / 1e9, "C12_GPa": el["C12"] / 1e9, "C44_GPa": el["C44"] / 1e9},
        "saint_venant_Nm_per_rad": model.saint_venant,
        "critical_dt_s": float(crit["critical_dt"]),
        "critical_dt_damped_s": float(crit["critical_dt_damped"]),
        "critical_dt_method": crit["method"],
        "omega_max_rad_s": float(crit["omega_max"]),
        "contact": {"stiffness": model.contact.stiffness, "exponent": model.contact.exponent,
                    "damping_N_s_per_m": model.contact.damping, "damping_depth_mm": model.contact.damping_depth * 1e3,
                    "friction": model.contact.friction, "stiction_velocity_mm_s": model.contact.stiction_velocity * 1e3,
                    "radius_mm": model.contact.radius * 1e3, "friction_law": model.contact.friction_law,
                    **({"tangential_stiffness_ratio": model.contact.tangential_ratio,
                        "stick_exponent": model.contact.stick_exponent,
                        "stick_cap_per_penetration": model.contact.stick().yield_ratio} if model.contact.has_stick else {})},
        "backlash_deg": math.degrees(model.backlash),
        "left_grip": None if model.rotor is None else {
            "inertia_kg_m2": model.rotor.inertia, "stiffness_Nm_per_rad": model.rotor.stiffness,
            "damping_Nm_s_per_rad": model.rotor.damping},
        "load": {"rate_deg_s": math.degrees(ctrl.rate), "control_interval_s": ctrl.control_interval,
                 "contact_torque_Nm": ctrl.contact_torque, "zero_torque_Nm": ctrl.zero_torque,
                 "start_angle_deg": math.degrees(ctrl.theta_start),
                 "bar_start_angle_deg": math.degrees(model.initial_rotation)},
        "segments": [{"mode": s.mode, "name": s.name, "direction": s.direction, "end": s.end,
                      **({"angle_deg": math.degrees(s.angle)} if s.end == "angle" else {})} for s in ctrl.segments],
        "ndof": model.ndof,
        # known trouble, said before any run (issue 16: odd p diverged only after the run started)
        "warnings": model_warnings(model),
    }
    return out


def _cmd_scenes(args) -> int:
    from .core import bundled_scenes, load_scene

    rows = []
    for name, path in bundled_scenes().items():
        sc = load_scene(path)
        rows.append({"name": name, "description": sc.description, "lattice": "x".join(map(str, sc.lattice)), "path": str(path)})
    if args.json:
        _print_json(rows)
    else:
        width = max(len(r["name"]) for r in rows)
        for r in rows:
            print(f"{r['name']:<{width}}  [{r['lattice']}]  {r['description']}")
    return 0


def _note(line: str) -> None:
    """What a waiting user should know (a compile, a long projected wall time): stderr, always."""
    print(f"macromol: {line}", file=sys.stderr, flush=True)


def _warn(lines) -> None:
    for line in lines:
        print(f"macromol: warning: {line}", file=sys.stderr)


def _cmd_show(args) -> int:
    scene, model = _load(args)
    info = describe_model(model)
    _warn(info["warnings"])
    if args.json:
        _print_json(info)
        return 0
    el = info["elastic"]
    print(f"scene {info['scene']} ({info['scene_hash']})")
    print(f"  lattice {'x'.join(map(str, info['lattice']))}: {info['particles']} particles, l = {info['spacing_mm']:.4g} mm, "
          f"m = {info['particle_mass_kg']:.4g} kg")
    print(f"  roots [mm]: {', '.join(f'{r:.4g}' for r in info['roots_mm'])}")
    mat = info["material"]
    print(f"  material: A0 = {mat['A0_Pa']:.4g} Pa, eta0 = {mat['eta0_Pa_s']:.4g} Pa·s, p = {mat['p']}, s = {mat['s']}, "
          f"R = {mat['range']}  →  raw A = {mat['A_raw']:.4g} {mat['A_raw_unit']}, f = {mat['f_raw_N_s_per_m']:.4g} N·s/m")
    lw = info["law"]
    if lw["kind"] == "staircase":
        teeth = ", ".join(f"l·{c['distance_l']:.4g}: period {c['tooth_period_percent']:.3g} %, yield at {c['yield_stretch_percent']:.3g} %"
                          for c in lw["classes"])
        print(f"  law: staircase (not the paper's eq. 3; docs/model.md): τ_y = {lw['yield_shear_MPa']:.4g} MPa, "
              f"γ_y = {lw['yield_shear_strain']:.3g}, hardening {lw['hardening']:g}; first yield of the continuum at "
              f"{lw.get('first_yield_twist_deg_continuum', float('nan')):.3g}° twist")
        print(f"    teeth (stretch of the bond): {teeth}")
    elif lw["kind"] == "slider":
        bonds = ", ".join(f"l·{c['distance_l']:.4g}: {c['bonds']} bonds, yield at {c['yield_stretch_percent']:.3g} % stretch"
                          for c in lw["classes"])
        print(f"  law: eq. (3) + a rate-independent slider in every shear-carrying bond (not the paper's law; docs/model.md): "
              f"τ_y = {lw['yield_shear_MPa']:.4g} MPa, γ_y = {lw['yield_shear_strain']:.3g}, hardening {lw['hardening']:g}, "
              f"n = {lw['slip_exponent']:g}; first yield of the continuum at "
              f"{lw.get('first_yield_twist_deg_continuum', float('nan')):.3g}° twist")
        print(f"    sliders: {bonds}")
    else:
        print("  law: the paper's eq. (3)")
    print(f"  pairs: {info['pairs_interacting']} interacting at rest, {info['pair_candidates']} candidates (cutoff + skin)")
    print(f"  contact candidates: left {info['contact_candidates']['left']}, right {info['contact_candidates']['right']}; "
          f"glued: left {info['glued']['left']}, right {info['glued']['right']}")
    c = info["contact"]
    has_contact = bool(info["contact_candidates"]["left"] or info["contact_candidates"]["right"])  # glued: no friction
    if has_contact and c["friction_law"] == "elastic-stick":
        print(f"  friction: μ = {c['friction']:g} with an elastic stick state (not the paper's; docs/model.md): k_t = "
              f"{c['tangential_stiffness_ratio']:g} × dFn/dδ, slides at |ξ| = {c['stick_cap_per_penetration']:.3g} δ, n = {c['stick_exponent']:g}")
    elif has_contact:
        print(f"  friction: μ = {c['friction']:g}, regularised over v_s = {c['stiction_velocity_mm_s']:g} mm/s (Adams, the paper's)")
    print(f"  elastic: C11 = {el['C11_GPa']:.4g} GPa, C12 = {el['C12_GPa']:.4g} GPa, C44 = {el['C44_GPa']:.4g} GPa; "
          f"Saint-Venant T/θ = {info['saint_venant_Nm_per_rad']:.4g} N·m/rad")
    how = {"gershgorin": "Gershgorin bound: a safe step below the eigenvalue's"}.get(info["critical_dt_method"], "largest eigenvalue")
    print(f"  critical explicit step: {info['critical_dt_s']:.4g} s (undamped), {info['critical_dt_damped_s']:.4g} s (damped); {how}")
    print(f"  load: {info['load']['rate_deg_s']:.4g} °/s, control every {info['load']['control_interval_s']:.3g} s, "
          f"backlash ±{info['backlash_deg']:.3g}°")
    if info["load"]["start_angle_deg"]:
        print(f"    starts in contact: drive at {info['load']['start_angle_deg']:+.4g}°, bar at "
              f"{info['load']['bar_start_angle_deg']:+.4g}° (twist counts from there)")
    for s in info["segments"]:
        end = f"{s['angle_deg']:.4g}° past its start" if s["end"] == "angle" else s["end"].replace("_", " ")
        print(f"    mode {s['mode']} {s['name']:<18} direction {s['direction']:+d}  until {end}")
    return 0


def _cmd_run(args) -> int:
    from .backends import get_backend
    from .backends.base import parse_key_values
    from .runfiles import RUN_FILES
    from .core import load_scene
    from .core.memory import check_memory
    from .outputs import claim_folder, run_folder_name

    # what the command line says is checked before the scene is built (issue 21: -1 was accepted)
    if args.max_wall is not None and not args.max_wall > 0:  # as verify: NaN and ≤ 0 refused
        raise ValueError(f"run: --max-wall = {args.max_wall!r} is not allowed: a wall time > 0 s")
    if not args.snapshot_every >= 0:  # NaN refused too
        raise ValueError(f"run: --snapshot-every = {args.snapshot_every!r} is not allowed: wall seconds ≥ 0")
    if args.resume is not None:
        return _resume(args)
    if args.time_scale is not None:
        args.overrides = [*args.overrides, f"load.time_scale={args.time_scale}"]
    scene = load_scene(args.scene, overrides=args.overrides, lattice=args.lattice)
    cls = get_backend(args.backend)
    options = parse_key_values(args.option)
    if args.dt is not None:
        options["dt"] = args.dt
    if args.tol is not None:  # the tolerance knob: "tol" (HHT) or "rtol" (scipy solvers)
        options[cls.tolerance_option()] = args.tol
    if args.unsafe_dt:
        options["unsafe_dt"] = True
    cls.validate_options(options)  # a bad option is an error before the folder is touched
    check_memory(scene, cls.name)
    # the default folder is distinct per resolved scene, lattice, back end and options; an
    # occupied folder needs --overwrite; the lock keeps a second run out while this one runs
    out = args.out if args.out is not None else Path("runs") / run_folder_name(scene, cls, options)
    start, origin = _start_from(args.start_from, scene) if args.start_from is not None else (None, None)
    lock = claim_folder(out, overwrite=args.overwrite, results=RUN_FILES)
    out = Path(out)
    try:
        return _run_in(args, scene, cls, options, out, start=start, origin=origin)
    finally:
        lock.release()


def _start_from(text: str, scene):
    """The mode-end snapshot ``run --start-from DIR:MODE`` names, checked against ``scene``.

    A relay: each mode of the schedule starts from a state, so an expensive back end can take
    the later modes from the end of a cheaper one's earlier modes (issue 17: heyoka's modes 4–9
    from numba-hht's state at the end of mode 3, beside heyoka's own run through mode 3, and
    the two compared where they overlap). Returns the snapshot and where it came from (the
    run's metadata keeps it as ``started_from``).
    """
    from .runfiles import RunResult

    folder, sep, mode_text = text.rpartition(":")
    try:
        mode = int(mode_text)
    except ValueError:
        mode = None
    if not sep or not folder or mode is None or mode < 1:
        raise ValueError(f"run --start-from = {text!r} is not allowed: DIR:MODE, the folder of a run and a mode "
                         f"it ended (an integer ≥ 1), e.g. runs/hht:3")
    if not (Path(folder) / "run.json").is_file():
        raise ValueError(f"run --start-from = {text!r} is not allowed: no run.json in '{folder}'")
    prior = RunResult.load(folder)
    if prior.metadata.get("scene_hash") != scene.hash():
        raise ValueError(f"run --start-from = {text!r} is not allowed: that run's scene (hash "
                         f"{prior.metadata.get('scene_hash')}) is not this one ({scene.hash()}); allowed: a run of the "
                         f"same scene, lattice and --set values")
    ends = {s.mode: s for s in prior.states if s.kind == "mode_end"}
    if mode not in ends:
        raise ValueError(f"run --start-from = {text!r} is not allowed: that run has no state at the end of mode {mode}; "
                         f"allowed: {', '.join(map(str, sorted(ends))) or 'none (it kept no mode end)'}")
    start = ends[mode]
    if start.finished:
        raise ValueError(f"run --start-from = {text!r} is not allowed: mode {mode} ends the schedule; nothing follows it")
    from .core.curves import remove_backlash

    # the twist without backlash there, from the origin's own samples: this run's curve
    # continues that one's (its residual twists are then the same quantity)
    nb = remove_backlash(prior.samples)
    at = np.nonzero(np.abs(nb[COL.t].to_numpy() - start.t) <= 1e-12 * max(1.0, abs(start.t)))[0]
    if not len(at):
        raise ValueError(f"run --start-from = {text!r} is not allowed: that run has no sample at the end of mode {mode} "
                         f"(t = {start.t:.9g} s) to continue its curve from")
    origin = {"folder": str(Path(folder).resolve()), "mode": mode, "t_s": float(start.t),
              "backend": prior.metadata.get("backend"), "twist_nb_rad": float(nb[COL.twist_nb].to_numpy()[at[-1]])}
    return start, origin


#: what ``run --resume`` takes from the run it continues, not from the command line
_RESUME_FIXED = {"scene": "reversed-torsion", "lattice": None, "overrides": [], "backend": "numba-hht", "option": [], "start_from": None,
                 "dt": None, "tol": None, "time_scale": None, "unsafe_dt": False, "out": None, "overwrite": False}


def _resume(args) -> int:
    """``macromol run --resume DIR``: continue the run in DIR from its last state snapshot, in DIR."""
    from .backends import get_backend
    from .runfiles import RunResult
    from .core.scene import Scene
    from .outputs import FolderLock, run_is_alive

    given = [k for k, default in _RESUME_FIXED.items() if getattr(args, k) != default]
    if given:
        names = ", ".join("scene" if k == "scene" else "--" + k.replace("_", "-").replace("overrides", "set") for k in given)
        raise ValueError(f"run --resume: {names} cannot be given: the scene, lattice, back end, options and folder are "
                         f"the run's own (run.json); allowed with --resume: --max-wall, --snapshot-every, --no-progress, --json")
    out = Path(args.resume)
    if not (out / "run.json").is_file():
        raise ValueError(f"run --resume = '{out}' is not allowed: no run.json there; allowed: the folder of a run that "
                         f"stopped before its end")
    if run_is_alive(out):
        raise ValueError(f"run --resume = '{out}' is not allowed: its run is still running; allowed: a run that stopped")
    lock = FolderLock(out).acquire()
    try:
        prior = RunResult.load(out)
        if prior.ok:
            raise ValueError(f"run --resume = '{out}' is not allowed: its run completed (status completed); nothing to continue")
        if not prior.states:
            raise ValueError(f"run --resume = '{out}' is not allowed: it holds no state snapshot (state.parquet); "
                             f"allowed: a run stopped by a signal, --max-wall or after a mode end")
        start = _resumable_snapshot(prior)
        if start.finished:
            raise ValueError(f"run --resume = '{out}' is not allowed: its last snapshot is at the end of the schedule")
        meta = prior.metadata
        scene = Scene.from_dict(meta["scene_values"], name=meta["scene"])
        if scene.hash() != meta["scene_hash"]:
            raise ValueError(f"run --resume = '{out}': its scene values give hash {scene.hash()}, run.json says "
                             f"{meta['scene_hash']}; allowed: a folder written by this version of macromol")
        cls = get_backend(meta["backend"])
        options = {k: v for k, v in meta["options"].items() if v is not None}
        return _run_in(args, scene, cls, options, out, prior=prior, start=start, origin=meta.get("started_from"))
    finally:
        lock.release()


def _resumable_snapshot(prior):
    """The latest state snapshot of ``prior`` that has a sample at its instant (the ledger's
    values there are what the continued run adds to): the final one of a run stopped at a
    control instant, else (a run killed, or written before the final sample was taken) its
    last checkpoint or mode end, whichever is later."""
    t = prior.samples[COL.t].to_numpy()
    for snap in reversed(prior.states):
        if len(t) and np.min(np.abs(t - snap.t)) <= 1e-12 * max(1.0, abs(snap.t)):
            return snap
    return prior.states[-1]  # RunWriter names what is missing


def _run_in(args, scene, cls, options, out, prior=None, start=None, origin=None) -> int:
    """The run of ``macromol run`` into the folder ``out`` it has claimed (``prior``, ``start``:
    the run it continues there and the snapshot it starts from, ``--resume``; ``start`` and
    ``origin`` without ``prior``: another run's mode end, ``--start-from``)."""
    from .backends.base import RunInterrupted
    from .runfiles import RunWriter
    from .core import build_model
    from .core.model import model_warnings

    model = build_model(scene)
    # before the run, not after a blow-up: the model's known trouble (odd p, ...)
    warnings = model_warnings(model)
    _warn(warnings)
    backend = cls(model, **options)
    if origin is not None:
        backend.started_from = origin  # make_metadata writes it into run.json
    rtol = backend.opts.get("rtol")
    if rtol is not None and rtol >= 1e-4 and model.controller.segments and any(
            seg.end == "contact" for seg in model.controller.segments):
        print(f"macromol: warning: {cls.name} at rtol = {rtol:g} with contact: on the reversed-torsion scene rtol 1e-4 "
              f"stalled (Radau) or switched modes on noise (BDF, LSODA: curves 10–14 % off); use 1e-6 or tighter",
              file=sys.stderr)
    writer = RunWriter(out, backend, prior=prior, start=start)
    try:
        result = backend.run(sink=writer, progress=not args.json and not args.no_progress, max_wall_s=args.max_wall,
                             resume_every_s=args.snapshot_every,
                             notify=_note, start=start)
    except RunInterrupted as exc:  # SIGINT / SIGTERM: the files are final, status "interrupted"
        t = float(exc.result.samples[COL.t].iloc[-1]) if exc.result is not None and len(exc.result.samples) else 0.0
        if args.json and exc.result is not None:
            # a script reading --json gets the figures of what was run, with its status
            summary = writer.combined(exc.result).summary()
            summary["outputs"] = writer.outputs
            _print_json(summary)
        print(f"macromol: interrupted by {exc.result.stop_signal if exc.result else exc} at t = {t:.6g} s; the results so "
              f"far are in '{out}' (run.json status: interrupted)", file=sys.stderr)
        return exc.exit_code
    result = writer.combined(result)  # with --resume: the whole run, from its first start
    summary = result.summary()
    summary["outputs"] = writer.outputs
    before = len(warnings)  # the model's warnings were printed already
    warnings += rate_warnings(result, model)
    ledger = summary.get("energy_residual_rel")
    if result.ok and ledger is not None and ledger > LEDGER_WARNING:
        # the torque curve can look right while the integration is not (scipy-dop853 at rtol 1e-3:
        # curve within 1e-4 of the reference, ledger residual ~100 %): the ledger needs no reference
        warnings.append(f"the energy ledger misses by {100 * ledger:.3g}% of the driven work (> {100 * LEDGER_WARNING:g}%): "
                        f"the integration is not to be trusted at these settings; use a tighter --tol or a smaller --dt")
    if warnings:
        summary["warnings"] = warnings
    if args.json:
        _print_json(summary)
    else:
        _print_summary(summary)
    _warn(warnings[before:])
    return 0 if result.ok else 1


def _slower(model) -> str:
    """Advice the user can follow from where they are: --time-scale only when it is above 1."""
    k = model.scene.load.time_scale if model.scene is not None else 1.0
    base_rate = math.degrees(model.controller.rate) / k
    if k > 1:
        return f"lower --time-scale (now {k:g})"
    return f"lower load.rate_deg_s (now {base_rate:.4g} °/s; --time-scale is 1 already)"


def rate_warnings(result, model) -> list[str]:
    """The run's not-quasi-static warnings, on what a user sees change with the rate.

    The kinetic-energy ratio catches a run that is dynamic outright (at ×1000); the share of
    the driven work dissipated by damping and friction catches the loop and peaks that move
    with the rate long before (×10: loop energy 77× that of ×1). The share measures the rate
    only for the paper's elastic law; a yielding law's teeth or sliders and its Coulomb sliding
    dissipate at any rate (there `macromol verify staircase` runs it 10× faster instead).

    Parameters
    ----------
    result : RunResult
    model : Model
        The model the run was made with (its law and rate decide the advice).

    Returns
    -------
    list of str
        One line per warning, each with what to change; empty for a quasi-static run.
    """
    from .runfiles import RATE_DISSIPATION_WARNING

    out = []
    if result.max_kinetic_ratio > 0.05:
        out.append(f"kinetic energy reached {100 * result.max_kinetic_ratio:.1f}% of the internal energy in the "
                   f"torsion modes (> 5%): the run is not quasi-static; {_slower(model)}")
    elastic = not getattr(model.law, "plastic_classes", ()) and model.bonds is None
    share = result.dissipation_rel() if len(result.samples) > 1 else 0.0
    if elastic and result.ok and share > RATE_DISSIPATION_WARNING:
        out.append(f"damping and friction dissipated {100 * share:.3g}% of the driven work (> {100 * RATE_DISSIPATION_WARNING:g}% "
                   f"for the elastic law): the loop energy and peak torques depend on the loading rate, the run is not "
                   f"quasi-static; {_slower(model)}")
    return out


def _print_summary(s) -> None:
    print(f"{s['backend']} on {s['scene']} [{'x'.join(map(str, s['lattice']))}]: {s['status']} — {s['message']}")
    print(f"  simulated {s['simulated_s']:.4g} s in {s['wall_s']:.3g} s wall (+{s['compile_s']:.3g} s compile), "
          f"{s['steps']} steps, modes seen {s['modes_seen']}")
    st = s["statistics"]
    print(f"  rejected {st['rejected_steps']}, force evaluations {st['force_evaluations']}, Jacobians {st['jacobian_evaluations']}, "
          f"Newton iterations {st['newton_iterations']}, neighbour rebuilds {st['neighbour_rebuilds']}")
    for mode, T in s["peak_torque_Nm"].items():
        print(f"  peak torque, mode {mode}: {T:10.4g} N·m")
    for mode, tw in s["residual_twist_deg"].items():
        print(f"  residual twist after mode {mode}: {tw:10.4g}°")
    print(f"  hysteresis loop energy {s['loop_energy_J']:.4g} J; energy-ledger residual {s['energy_residual_rel']:.3g} of the driven work")
    print(f"  outputs: {s['outputs']['samples']}, {s['outputs']['run']}, {s['outputs']['state']}")


def _cmd_verify(args) -> int:
    from .core.scene import bundled_scenes
    from .verification.records import VerifyOptions
    from .verification.registry import CHECKS, OPT_IN

    # positional words are check names, "all", or one scene (a bundled name or a .toml path)
    names, scene = [], args.scene
    for word in args.checks:
        if word == "all" or word in CHECKS:
            names.append(word)
        elif word in bundled_scenes() or word.endswith(".toml"):
            scene = word
        else:
            raise ValueError(f"verify: {word!r} is neither a check nor a scene; allowed checks: "
                             f"{', '.join(CHECKS)} or all; scenes: {', '.join(bundled_scenes())} or a .toml file")
    if "all" in names:
        names = list(CHECKS)
    elif not names:
        names = [n for n in CHECKS if n not in OPT_IN]
    args.scene = scene
    backends = tuple(args.backend.split(",")) if args.backend else ()
    if backends:
        from .backends import get_backend

        for b in backends:
            if b != "all":
                get_backend(b)  # unknown name: an error that lists the registered ones
    if args.lattice:
        lattices = tuple(args.lattice.split(","))
    elif names == ["claims"]:
        from .verification.claims import LATTICES as lattices  # the paper's three (Fig. 11)
    else:
        lattices = ("16", "63")
    if args.max_wall is not None and not args.max_wall > 0:
        raise ValueError(f"verify: --max-wall = {args.max_wall!r} is not allowed: a wall time > 0 s per run")
    claim_numbers = ()
    if args.claim:
        from .verification.claims import CLAIMS

        try:
            claim_numbers = tuple(int(x) for x in args.claim.split(","))
        except ValueError:
            claim_numbers = (0,)
        if not all(1 <= n <= len(CLAIMS) for n in claim_numbers):
            raise ValueError(f"verify: --claim = {args.claim!r} is not allowed: comma-separated claim numbers 1–{len(CLAIMS)}")
    opts = VerifyOptions(scene=args.scene, lattices=lattices, backends=backends, full=args.full, overrides=tuple(args.overrides),
                         claims=claim_numbers,
                         cache_dir=None if args.cache == "none" else args.cache,
                         **({"run_wall_s": args.max_wall} if args.max_wall is not None else {}))
    records = []
    for i, name in enumerate(names, 1):
        records += _run_check(name, CHECKS[name], opts, f"[{i}/{len(names)}]", progress=not args.no_progress and not args.json)
    failed = [r for r in records if r.verdict == "fail"]
    if args.json:
        _print_json([r.as_dict() for r in records])
    else:
        claim_records = [r for r in records if r.check == "claims"]
        if claim_records:
            from .verification.claims import format_claims

            print(format_claims(claim_records))
        for r in records:
            if r.check == "claims":
                continue
            case = ", ".join(f"{k}={v}" for k, v in r.case.items())
            figs = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.figures.items())
            print(f"{r.check:<15} {r.verdict:<12} {case:<40} {figs}")
        print(f"{len(records)} cases, {len(failed)} failed")
    return 1 if failed else 0


def _run_check(name, check, opts, counter, progress=True) -> list:
    """One check with a bar over its runs (stderr) and a line when it is done: plain
    ``macromol verify`` takes ~6 minutes, which used to pass in silence."""
    import time

    from .backends import driver

    bar = progress_bar(progress, desc=f"verify {counter} {name}", unit=" run", leave=False, file=sys.stderr,
                       bar_format="{desc}: {n} runs [{elapsed}{postfix}]")

    n_runs = [0]

    def ran(backend, result):
        n_runs[0] += 1
        if bar is not None:
            lat = "x".join(map(str, backend.model.lattice.shape))
            bar.set_postfix_str(f"last: {backend.name} {lat} {result.status}, {result.statistics['wall_s']:.3g} s", refresh=False)
            bar.update(1)
            bar.refresh()  # a run's end is rare: always drawn (tqdm skips updates within its mininterval)
    driver.RUN_OBSERVERS.append(ran)
    t0 = time.perf_counter()
    try:
        records = check(opts)
    finally:
        driver.RUN_OBSERVERS.remove(ran)
        if bar is not None:
            bar.close()
    verdicts = {}
    for r in records:
        verdicts[r.verdict] = verdicts.get(r.verdict, 0) + 1
    counts = ", ".join(f"{n} {v}" for v, n in sorted(verdicts.items()))
    extra = f", {n_runs[0]} runs"
    print(f"macromol: verify {counter} {name}: {len(records)} cases ({counts or 'none'}) in {time.perf_counter() - t0:.1f} s{extra}",
          file=sys.stderr, flush=True)
    return records


def _calibrate_arguments(p) -> None:
    """Add the options of ``macromol calibrate`` to its sub-parser ``p`` (the scene arguments come from :func:`_scene_args`)."""
    from .calibrate import ALL_PARAMETERS

    p.add_argument("--experiment", required=True, metavar="FILE.csv",
                   help="measured curves: columns twist_deg, torque_Nm [, specimen, mode, time_s] (README 'Calibration data')")
    p.add_argument("--backlash", action="store_true",
                   help="the data (without a mode column) still contains the backlash stretches: find and remove them")
    p.add_argument("--twist-factor", type=float, default=1.0,
                   help="multiply the measured twist, e.g. 0.3333 for full-specimen angles on the modelled third (default 1)")
    p.add_argument("--backend", default="numba-hht", help="back end name (default: %(default)s)")
    p.add_argument("--tol", type=float, help="the back end's tolerance knob")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="other back-end option (repeatable)")
    p.add_argument("--time-scale", type=float, help="run the schedule K times faster (sets load.time_scale)")
    p.add_argument("--start-A0", type=float, metavar="GPA", help="start A0 [GPa] (default: elastic pre-calibration)")
    p.add_argument("--start-eta0", type=float, metavar="PA_S", help="start eta0 [Pa·s] (default: from --damping-ratio)")
    p.add_argument("--damping-ratio", type=float, default=0.1,
                   help="damping ratio of the highest lattice mode for the eta0 start (default %(default)s)")
    p.add_argument("--start-yield-shear", type=float, metavar="MPA",
                   help="start yield stress τ_y [MPa] (laws that yield, material.law = slider or staircase; default: "
                        "pre-calibrated from the measured peak torque with one probe run at the scene's value)")
    p.add_argument("--fix", action="append", default=[], choices=list(ALL_PARAMETERS),
                   help="hold a parameter at its start (repeatable); the fitted set is A0, eta0 for the paper's law "
                        "and A0, eta0, yield_shear for a law that yields")
    p.add_argument("--A0-bounds", metavar="LO,HI", help="bounds of A0 [GPa] (default: start ×/÷ 100)")
    p.add_argument("--eta0-bounds", metavar="LO,HI", help="bounds of eta0 [Pa·s] (default: start ×/÷ 1e4)")
    p.add_argument("--yield-shear-bounds", metavar="LO,HI",
                   help="bounds of yield_shear [MPa] (laws that yield; default: start ×/÷ 10, the upper end cut to the "
                        "largest τ_y the law accepts, which is proportional to A0)")
    p.add_argument("--points", type=int, default=400, help="twist-grid points per specimen (default %(default)s)")
    p.add_argument("--max-evals", type=int, default=30, help="objective evaluations of the optimiser (default %(default)s)")
    p.add_argument("--fd-step", type=float, default=0.03, help="finite-difference step in ln p of every fitted parameter (default %(default)s)")
    p.add_argument("--scheduler", help="Dask scheduler address, 'local' (a LocalCluster), or 'serial' "
                                       "(default: a LocalCluster when one run takes 2 s or more, else serial)")
    p.add_argument("--max-wall", type=float, help="wall-time cap of one model run [s]")
    p.add_argument("--skip-unit-check", action="store_true", help="accept data whose initial slope looks like the wrong units")
    p.add_argument("--out", help="output folder (default: runs/calibrate-SCENE-LATTICE-KEY, KEY a hash of the scene, "
                                 "the data and the options)")
    p.add_argument("--overwrite", action="store_true", help="replace the calibration in an occupied output folder")
    p.add_argument("--no-plot", action="store_true", help="no overlay plot")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the fit (parameters, uncertainty, residual) as JSON on stdout")


def _cmd_calibrate(args) -> int:
    from .calibrate import run_command

    return run_command(args, _print_json)


def _report_arguments(p) -> None:
    """Add the arguments of ``macromol report`` to its sub-parser ``p``."""
    from .report import DEFAULT_BENCH, DEFAULT_OUT

    p.add_argument("scene", nargs="?", default="reversed-torsion", help="bundled scene name or .toml path (default: %(default)s)")
    p.add_argument("--lattices", help="comma-separated lattices of the nine-mode runs (default 16,63,160; --quick: 16,63)")
    p.add_argument("--out", default=DEFAULT_OUT, help="output folder: report.html, figures/, cache/ (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="a complete report from the 16 and 63 lattices in a few minutes")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override for every run and check (repeatable)")
    p.add_argument("--runs", default="runs", help="folder of `macromol run` outputs to reuse (default: %(default)s)")
    p.add_argument("--bench", help=f"work–precision CSV, or a folder holding one (default: {DEFAULT_BENCH} when it holds one); "
                   "without one the report runs a small `bench work-precision` sweep of its own")
    p.add_argument("--refresh", action="store_true", help="recompute runs and checks even when they are cached")
    p.add_argument("--overwrite", action="store_true", help="replace the report in an occupied output folder (its cache is "
                   "reused; --refresh recomputes)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")


def _cmd_report(args) -> int:
    from .report import run_command

    return run_command(args, _print_json)


def _cmd_bench(args) -> int:
    from .benchmarks.command import run_command

    return run_command(args, _print_json)


def build_parser() -> argparse.ArgumentParser:
    """The ``macromol`` argument parser: one sub-parser per verb, each with its ``func``.

    Returns
    -------
    argparse.ArgumentParser
    """
    p = argparse.ArgumentParser(prog="macromol", description="Macro-molecule model of the reversed torsion of an AlMg6 bar: "
                                "run it, check it, measure what each integrator's answer costs.")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("scenes", help="list the bundled scenes")
    s.add_argument("--json", action="store_true", help=JSON_HELP)
    s.set_defaults(func=_cmd_scenes)
    s = sub.add_parser("show", help="print the model a scene builds (lattice, law, contacts, stability limit, schedule)")
    _scene_args(s)
    s.add_argument("--json", action="store_true", help=JSON_HELP)
    s.set_defaults(func=_cmd_show)
    s = sub.add_parser("run", help="run a scene's load schedule with one back end")
    _scene_args(s)
    s.add_argument("--backend", default="numba-hht",
                   help=_LazyHelp(lambda: f"back end: {_backend_names()} (default: %(default)s)"))
    s.add_argument("--dt", type=float, help="fixed step [s] (the knob of fixed-step back ends: numba-explicit; "
                   "the fixed-step mode of numba-hht)")
    s.add_argument("--tol", type=float, help="accuracy knob of the adaptive back ends: the local error tolerance of "
                   "numba-hht and heyoka, rtol of the scipy back ends (scipy.integrate)")
    s.add_argument("--time-scale", type=float, help="run the schedule K times faster (quasi-static acceleration)")
    s.add_argument("--unsafe-dt", action="store_true", help="explicit: allow a dt above the critical step")
    s.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="other back-end option (repeatable)")
    s.add_argument("--out", help="output folder (default: runs/SCENE-LATTICE-BACKEND-KEY, KEY a hash of the scene and options)")
    s.add_argument("--overwrite", action="store_true", help="replace the result in an occupied output folder")
    s.add_argument("--max-wall", type=float, help="stop cleanly after this many wall seconds")
    s.add_argument("--resume", metavar="DIR", help="continue the run in DIR (stopped by --max-wall, a signal or a kill) "
                   "from its last state snapshot, in DIR, with its own scene, back end and options")
    s.add_argument("--start-from", metavar="DIR:MODE",
                   help="start at the end of mode MODE of the run in DIR (its state snapshot there; the same scene "
                        "and lattice), e.g. a cheap back end's run, to spend this back end on the later modes only")
    s.add_argument("--snapshot-every", type=float, default=300.0, metavar="SECONDS",
                   help="wall seconds between resumable state snapshots inside a mode (default 300: a killed run "
                        "loses at most that much to --resume); 0: at every control instant")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.add_argument("--json", action="store_true", help=JSON_HELP + " (no progress bar)")
    s.set_defaults(func=_cmd_run)
    s = sub.add_parser("verify", help="run verification checks: equilibrium, stability, energy, convergence, agreement, continuum, extremes; "
                       "plasticity, slider, staircase and claims when named (slider, staircase: the two pair laws that yield; claims: the paper's claims, one verdict each)")
    s.add_argument("checks", nargs="*", help="check names or 'all' (default: all), and optionally a scene")
    s.add_argument("--backend", help=_LazyHelp(lambda: "comma-separated back ends for the run checks, or 'all' "
                                               f"(default: numba-hht,numba-explicit); registered: {_backend_names()}"))
    s.add_argument("--scene", default="reversed-torsion",
                   help="bundled scene name or path to a .toml file the checks run (default: %(default)s; a scene "
                        "named among the positional words wins)")
    s.add_argument("--lattice", help="comma-separated lattices (default: 16,63; claims alone: 16,63,160)")
    s.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, e.g. --set material.s=0.8 (repeatable)")
    s.add_argument("--full", action="store_true", help="add 160 and finer lattices")
    s.add_argument("--max-wall", type=float, help="wall-time cap of one run [s] (default 600); a run that reaches it is 'unfinished'")
    s.add_argument("--cache", default="runs/verify-cache",
                   help="folder where plasticity, slider, staircase and claims keep their runs for reuse, or 'none' (default: %(default)s)")
    s.add_argument("--claim", metavar="N[,N…]", help="claims check only: evaluate these claim numbers (1–13; default all)")
    s.add_argument("--json", action="store_true", help=JSON_HELP + " (one record per case; no progress bars)")
    s.add_argument("--no-progress", action="store_true", help="no progress bars (the line per finished check stays)")
    s.set_defaults(func=_cmd_verify)
    s = sub.add_parser("calibrate", help="fit the material pair (A0, eta0) of eq. (3) to measured torque–twist curves (CSV), "
                       "and the yield stress τ_y (yield_shear) when the scene's law yields (material.law = slider or staircase)")
    _scene_args(s)
    _calibrate_arguments(s)
    s.set_defaults(func=_cmd_calibrate)
    s = sub.add_parser("report", help="one self-contained HTML report: hysteresis, acceleration and its spectrum, energy, "
                       "convergence, work–precision, tables")
    _report_arguments(s)
    s.set_defaults(func=_cmd_report)
    s = sub.add_parser("bench", help="benchmarks: work-precision sweeps, scaling with the lattice, kernel speed")
    from .benchmarks.command import add_arguments as _bench_arguments

    _bench_arguments(s)
    s.set_defaults(func=_cmd_bench)
    return p


def main(argv=None) -> int:
    """Run the ``macromol`` command line.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 done, 1 a run or fit that did not complete, 2 bad input (one line
        ``macromol: error: …`` naming the key, the value and what is allowed), 130 interrupted.
    """
    from .backends.base import BackendError
    from .core.scene import SceneError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (SceneError, BackendError, ValueError) as exc:
        print(f"macromol: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:  # past the estimate of core.memory: still one line, not a traceback
        print("macromol: error: out of memory; allowed: a smaller lattice (the estimate before the build passed: "
              "docs/outputs.md)", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C outside a run, or a run's RunInterrupted passed on
        print(f"macromol: {exc or 'interrupted'}; stopped", file=sys.stderr)
        return getattr(exc, "exit_code", 130)
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
