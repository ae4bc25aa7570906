"""``macromol verify slider`` and ``verify staircase``: what the two pair laws that yield do.

Contract: :func:`slider` and :func:`staircase` return :class:`~macromol.verification.records.Record`
rows, check ``"slider"`` / ``"staircase"``, for the ``reversed-torsion-plastic`` scene (whose law
is the slider; the staircase check forces its own law and constants on, :data:`LAW_OVERRIDES`)
or the scene given, with the check's law forced on, with ``numba-hht``:

* ``loop`` per lattice: the first loading's departure from its initial slope (5 %) against the
  continuum's first-yield twist, peak and flow torque of every torsion mode (flow: mean over the
  last quarter of the mode; serration: its spread there), residual twist and elastic
  spring-back after every unloading, the energy ledger (the snaps' energy is in ``D_pair``).
* ``rate``: the same figures at 0.5 and 5 °/s (issue 16 §3), and beside them the viscous route
  of the paper's law (a large eta0: a Kelvin–Voigt loop) at the same two rates.
* ``convergence``: peaks, flow torques and residuals over the lattices, monotone or not, with
  the observed order in l and a Richardson estimate from the three finest.
* ``agreement``: a short schedule (+3/−2/+1°) on the first lattice with ``numba-explicit`` and
  ``scipy-radau`` against ``numba-hht`` at a tight tolerance: curve distance and residuals.

Runs are cached on disk beside the plasticity check's (``VerifyOptions.cache_dir``/<law>);
a re-run reuses every finished run whose scene, back end and options match.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.convergence import richardson
from ..core.curves import curve_distance, curve_figures, remove_backlash
from ..core.columns import COL
from .records import Record, VerifyOptions

__all__ = ["slider", "staircase", "loop_figures", "STAIRCASE_CHECKS", "LAW_OVERRIDES"]

SCENE = "reversed-torsion-plastic"
#: what each check sets on its scene: the slider is the plastic scene's own law; the staircase
#: keeps the constants it was measured with (its snaps need the 100× pair damping to be
#: overdamped, and it was run with 1 % hardening, docs/model.md)
LAW_OVERRIDES = {
    "slider": ("material.law=slider",),
    "staircase": ("material.law=staircase", "material.eta0_Pa_s=5e5", "material.hardening=0.01", "material.tooth_drop=0.1"),
}
#: samples every 0.01° (the departure from the initial slope is read on them)
LOOP_OVERRIDES = ("output.sample_angle_deg=0.01",)
RATES_DEG_S = (0.5, 5.0)
#: the viscous route: the paper's law with a damping large enough to open a loop at 5 °/s
VISCOUS_OVERRIDES = ("material.law=paper", "material.eta0_Pa_s=2e9", "load.angles_deg=[30,-20,10]")
#: the short agreement case; its contact threshold is 1 N·m (as the work–precision case's): with the
#: derived 0.022 N·m, numba-hht at its default tolerance took the ringing of the drive reversal at
#: the start of mode 4 for contact (−0.023 N·m one control instant in), skipped the backlash and
#: ended 0.29 of the peak away (tol 1e-7: no false contact); at 1 N·m both agree to 2e-4
SHORT_OVERRIDES = ("load.angles_deg=[3,-2,1]", "grips.backlash_deg=0.25", "load.time_scale=10",
                   "load.control_angle_deg=0.001", "output.sample_angle_deg=0.005", "load.contact_torque_Nm=1")
#: the reference of the agreement case and the back ends compared with it, per law. The slider's
#: reference is BDF: Radau steps down at each bond's loading/unloading kink (252 s on the short
#: case on 16 at rtol 1e-7, against 24 s for BDF, the two agreeing to 2e-5 in peaks)
AGREEMENT = {
    "staircase": (("scipy-radau", {"rtol": 1e-7}),
                  (("numba-explicit", {}), ("numba-hht", {}), ("numba-hht", {"tol": 1e-7}), ("scipy-bdf", {"rtol": 1e-6}))),
    "slider": (("scipy-bdf", {"rtol": 1e-8}),
               (("numba-explicit", {}), ("numba-hht", {}), ("numba-hht", {"tol": 1e-7}), ("scipy-radau", {"rtol": 1e-6}))),
}
#: issue 16 §3 criteria
PEAK_RANGE_NM = (30.0, 70.0)
RATE_TOLERANCE = 0.05
AGREEMENT_TOLERANCE = 0.01
LEDGER_TOLERANCE = 0.01
DEPARTURE = 0.05


def loop_figures(samples) -> dict:
    """Figures of one reversed-torsion loop (backlash removed, twist from contact).

    ``first_yield_twist_deg``: twist past contact where the first loading falls ``DEPARTURE``
    below its initial slope (fitted over the first 0.2° past contact); per torsion mode its
    peak |torque|, its flow torque (mean |torque| over the mode's last quarter of twist) and
    serration (std / mean there); per unloading the residual twist and the spring-back (the
    twist recovered by unloading), and ``residual_twist_zero_deg``: the residual at zero torque,
    the unloading's last two samples extrapolated (free of the control step's quantisation).

    Parameters
    ----------
    samples : pandas.DataFrame
        A run's samples.

    Returns
    -------
    dict
    """
    nb = remove_backlash(samples)
    figs = curve_figures(samples)
    out = {"peak_torque_Nm": {}, "flow_torque_Nm": {}, "serration": {}, "residual_twist_deg": {}, "spring_back_deg": {}}
    for mode in (2, 5, 8):
        s = nb[nb[COL.mode] == mode]
        if len(s) < 4:
            continue
        tw = np.degrees(s[COL.twist_nb].to_numpy())
        T = np.abs(s[COL.torque].to_numpy())
        travel = np.abs(tw - tw[0])
        last = travel >= 0.75 * travel[-1]
        out["peak_torque_Nm"][mode] = float(T.max())
        out["flow_torque_Nm"][mode] = float(T[last].mean())
        out["serration"][mode] = float(T[last].std() / max(T[last].mean(), 1e-300))
        if mode == 2:
            fit = (travel > 0.02) & (travel <= 0.2)
            if fit.sum() >= 3:
                k0 = float(np.polyfit(travel[fit], T[fit], 1)[0])
                below = (travel > 0.2) & (T < (1 - DEPARTURE) * k0 * travel)
                out["initial_slope_Nm_per_deg"] = k0
                out["first_yield_twist_deg"] = float(travel[np.argmax(below)]) if below.any() else float("nan")
    out["residual_twist_zero_deg"] = {}
    for mode, residual in figs["residual_twist_deg"].items():
        out["residual_twist_deg"][mode] = float(residual)
        # the unloading ends at the first control instant with |torque| below the threshold, so
        # the residual above is quantised by the control step (0.01°: 0.85 N·m of unloading on
        # 16); the elastic unloading is straight near zero torque, so its last two samples
        # extrapolated to zero torque give the residual to the sampling's accuracy
        s = nb[nb[COL.mode] == mode]
        if len(s) >= 2:
            tw = np.degrees(s[COL.twist_nb].to_numpy()[-2:])
            T = s[COL.torque].to_numpy()[-2:]
            if T[1] != T[0]:
                out["residual_twist_zero_deg"][mode] = float(tw[1] - T[1] * (tw[1] - tw[0]) / (T[1] - T[0]))
        prev = nb[nb[COL.mode] == mode - 1]
        if len(prev):
            out["spring_back_deg"][mode] = float(abs(math.degrees(prev[COL.twist_nb].iloc[-1]) - residual))
    out["loop_energy_J"] = float(figs["loop_energy_J"])
    return out


def _cache_folder(opts: VerifyOptions, law: str):
    cache = getattr(opts, "cache_dir", "runs/verify-cache")
    return Path(cache) / law if cache else None


def _store(opts: VerifyOptions, scene: str, law: str):
    from .runstore import RunStore

    folder = _cache_folder(opts, law)
    return RunStore(folder, max_wall_s=opts.run_wall_s, scene=scene)


def _scene(opts: VerifyOptions) -> str:
    # the check's own scene unless the user named another one (then the check's law is forced on)
    return SCENE if opts.scene in ("reversed-torsion", SCENE) else opts.scene


def _overrides(opts, law, *extra):
    base = () if (_scene(opts) == SCENE and law == "slider") else LAW_OVERRIDES[law]
    return (*base, *opts.overrides, *extra)


def _loop_record(result, model, lattice, case, law):
    figs = loop_figures(result.samples)
    law = model.law
    spec = model.scene.specimen
    from ..core.grips import first_yield_twist

    continuum = math.degrees(first_yield_twist(law.yield_strain, spec.width, spec.length))
    ledger = result.energy_residual_rel()
    flat = {"first_yield_twist_deg": figs.get("first_yield_twist_deg", float("nan")),
            "first_yield_twist_continuum_deg": continuum,
            "initial_slope_Nm_per_deg": figs.get("initial_slope_Nm_per_deg", float("nan")),
            "saint_venant_Nm_per_deg": model.saint_venant * math.pi / 180,
            "ledger_residual_rel": ledger, "dissipated_pair_J": float(result.samples[COL.D_pair].iloc[-1]),
            "driven_work_max_J": float(result.samples[COL.W_driven].abs().max()),
            "loop_energy_J": figs["loop_energy_J"], "steps": result.statistics["steps"],
            "wall_s": result.statistics["wall_s"]}
    for key in ("peak_torque_Nm", "flow_torque_Nm", "serration", "residual_twist_deg", "residual_twist_zero_deg", "spring_back_deg"):
        for mode, v in figs.get(key, {}).items():
            flat[f"{key}[{mode}]"] = v
    peak = figs["peak_torque_Nm"].get(2, float("nan"))
    ok = (result.ok and ledger < LEDGER_TOLERANCE and PEAK_RANGE_NM[0] <= peak <= PEAK_RANGE_NM[1])
    note = (f"status {result.status}; peak at +30° {peak:.3g} N·m (AlMg6 order {PEAK_RANGE_NM[0]:g}–{PEAK_RANGE_NM[1]:g}); "
            f"ledger {ledger:.2g} of the driven work")
    return Record(law, {"part": "loop", "lattice": lattice, **case}, flat, "pass" if ok else "fail", note), figs


def _relative_change(a: dict, b: dict) -> dict:
    return {k: abs(b[k] - a[k]) / max(abs(a[k]), 1e-300) for k in a if k in b}


def _rate_record(store, opts, lattice, law):
    figs = {}
    rows = {}
    for rate in RATES_DEG_S:
        r, _ = store.run(lattice, _overrides(opts, law, *LOOP_OVERRIDES, f"load.rate_deg_s={rate}"))
        rows[rate] = loop_figures(r.samples) if r.ok else None
        v, _ = store.run(lattice, (*opts.overrides, *VISCOUS_OVERRIDES, *LOOP_OVERRIDES, f"load.rate_deg_s={rate}"))
        rows[("viscous", rate)] = loop_figures(v.samples) if v.ok else None
    worst = {}
    for kind, (a, b) in ((law, (rows[RATES_DEG_S[0]], rows[RATES_DEG_S[1]])),
                         ("viscous", (rows[("viscous", RATES_DEG_S[0])], rows[("viscous", RATES_DEG_S[1])]))):
        if a is None or b is None:
            worst[kind] = float("nan")
            continue
        for key in ("residual_twist_deg", "flow_torque_Nm", "peak_torque_Nm"):
            for mode, change in _relative_change(a[key], b[key]).items():
                figs[f"{kind}:{key}[{mode}]_rel_change"] = change
            for rate, row in zip(RATES_DEG_S, (a, b)):
                for mode, value in row[key].items():
                    figs[f"{kind}:{key}[{mode}]@{rate:g}deg_s"] = value
        figs[f"{kind}:loop_energy_J@{RATES_DEG_S[0]:g}deg_s"] = a["loop_energy_J"]
        figs[f"{kind}:loop_energy_J@{RATES_DEG_S[1]:g}deg_s"] = b["loop_energy_J"]
        changes = [v for k, v in figs.items() if k.startswith(f"{kind}:") and k.endswith("_rel_change")
                   and ("residual" in k or "flow" in k)]
        worst[kind] = max(changes) if changes else float("nan")
    figs[f"{law}_worst_rel_change"] = worst[law]
    figs["viscous_worst_rel_change"] = worst["viscous"]
    ok = worst[law] < RATE_TOLERANCE
    note = (f"10× rate change: {law} residuals/flow torques move ≤ {worst[law]:.2g}, the viscous route "
            f"(paper's law, eta0 = 2e9 Pa·s, a Kelvin–Voigt loop) ≤ {worst['viscous']:.2g}")
    return Record(law, {"part": "rate", "lattice": lattice, "rates_deg_s": list(RATES_DEG_S)}, figs,
                  "pass" if ok else "fail", note)


def _convergence_record(lattices, loops, spacings, law):
    figs = {}
    monotone = True
    # the staircase's peaks are decided by one snap (reported, not judged); the slider's flow is smooth
    judged = ("flow_torque_Nm", "residual_twist_deg") + (("peak_torque_Nm",) if law == "slider" else ())
    for key in ("flow_torque_Nm", "residual_twist_deg", "residual_twist_zero_deg", "peak_torque_Nm"):
        modes = sorted(set.intersection(*(set(loops[l].get(key, {})) for l in lattices))) if lattices else []
        for mode in modes:
            values = [loops[l][key][mode] for l in lattices]
            for l, v in zip(lattices, values):
                figs[f"{key}[{mode}]@{l}"] = v
            d = np.diff(values)
            mono = bool(np.all(d > 0) or np.all(d < 0))
            figs[f"{key}[{mode}]_monotone"] = mono
            if key in judged:
                monotone &= mono
            if len(values) >= 3:
                order, limit = richardson(spacings[-3:], values[-3:])
                figs[f"{key}[{mode}]_observed_order"] = order
                figs[f"{key}[{mode}]_richardson"] = limit
    verdict = "pass" if monotone and len(lattices) >= 2 else ("fail" if len(lattices) >= 2 else "unfinished")
    note = ("flow torques, residuals and peaks over the lattices" if law == "slider" else
            "flow torques and residuals over the lattices (peaks are reported, not judged: a snap decides them)")
    return Record(law, {"part": "convergence", "lattices": list(lattices)}, figs, verdict, note)


def _agreement_record(opts, lattice, law):
    from .runstore import RunStore

    folder = _cache_folder(opts, law)
    (name, options), compared = AGREEMENT[law]
    ref_label = name + "".join(f" {k}={v:g}" for k, v in options.items())
    ref_store = RunStore(folder, max_wall_s=opts.run_wall_s, scene=_scene(opts), backend=name, options=options)
    ref, _ = ref_store.run(lattice, _overrides(opts, law, *SHORT_OVERRIDES))
    figs, worst = {}, 0.0
    rf = loop_figures(ref.samples) if ref.ok else None
    for name, options in compared:
        st = RunStore(folder, max_wall_s=opts.run_wall_s, scene=_scene(opts), backend=name, options=options)
        r, _ = st.run(lattice, _overrides(opts, law, *SHORT_OVERRIDES))
        label = name + "".join(f" {k}={v:g}" for k, v in options.items())
        if not (r.ok and ref.ok):
            figs[f"{label}:status"] = r.status
            worst = float("inf")
            continue
        dist = curve_distance(r.samples, ref.samples)
        figs[f"{label}:curve_distance"] = dist
        f = loop_figures(r.samples)
        for mode, v in f["residual_twist_deg"].items():
            figs[f"{label}:residual_twist_deg[{mode}]"] = v
        for mode, v in f["peak_torque_Nm"].items():
            figs[f"{label}:peak_torque_Nm[{mode}]"] = v
            rel = abs(v - rf["peak_torque_Nm"].get(mode, np.nan)) / rf["peak_torque_Nm"].get(mode, np.nan)
            figs[f"{label}:peak_torque_Nm[{mode}]_rel_diff"] = rel
        figs[f"{label}:wall_s"] = r.statistics["wall_s"]
        worst = max(worst, dist)
    for mode, v in (rf or {}).get("residual_twist_deg", {}).items():
        figs[f"reference:residual_twist_deg[{mode}]"] = v
    figs["worst_curve_distance"] = worst
    return Record(law, {"part": "agreement", "lattice": lattice, "schedule": "+3/-2/+1 deg, backlash 0.25 deg",
                                "reference": ref_label}, figs,
                  "pass" if worst < AGREEMENT_TOLERANCE else "fail",
                  "curve distance: L2 of the torque–twist curves / peak torque, mode by mode")


def _yielding(opts: VerifyOptions, law: str) -> list[Record]:
    """A yielding law's loops, rate-(in)dependence, convergence over lattices and agreement."""
    scene = _scene(opts)
    store = _store(opts, scene, law)
    lattices = opts.lattice_list()
    out, loops, spacings = [], {}, []
    for lattice in lattices:
        r, model = store.run(lattice, _overrides(opts, law, *LOOP_OVERRIDES))
        rec, figs = _loop_record(r, model, lattice, {"rate_deg_s": math.degrees(model.controller.rate)}, law)
        out.append(rec)
        if r.ok:
            loops[lattice] = figs
            spacings.append(model.lattice.spacing)
    done = [l for l in lattices if l in loops]
    out.append(_convergence_record(done, loops, spacings, law))
    out.append(_rate_record(store, opts, lattices[0] if not opts.full or len(lattices) < 2 else lattices[1], law))
    out.append(_agreement_record(opts, lattices[0], law))
    return out


def slider(opts: VerifyOptions) -> list[Record]:
    """The slider law (the plastic scene's): loops, 10× rate, convergence over lattices, agreement of back ends.

    Parameters
    ----------
    opts : VerifyOptions
        Scene, lattices, overrides, back ends, ``full`` and the wall-time cap.

    Returns
    -------
    list of Record
    """
    return _yielding(opts, "slider")


def staircase(opts: VerifyOptions) -> list[Record]:
    """The staircase law: loops, 10× rate, convergence over lattices, agreement of back ends.

    Parameters
    ----------
    opts : VerifyOptions
        Scene, lattices, overrides, back ends, ``full`` and the wall-time cap.

    Returns
    -------
    list of Record
    """
    return _yielding(opts, "staircase")


STAIRCASE_CHECKS = {"slider": slider, "staircase": staircase}
