"""The report's figure captions: what each figure shows, with its numbers.

Contract: each ``caption_*`` function turns the results a figure was drawn from into one
paragraph of text (numbers formatted by :func:`fmt`; "n/a" for a missing or non-finite one).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..core.columns import COL, read_samples
from ..core.convergence import observed_order_nonuniform
from ..core.curves import curve_figures
from .plan import ReportPlan
from .store import StoredRun

__all__ = ["fmt", "run_label", "caption_hysteresis", "caption_raw", "caption_acceleration", "caption_psd", "caption_energy",
           "convergence_data", "draw_plasticity", "caption_wp"]


def run_label(r: StoredRun | None) -> str:
    """A run's label in captions and legends: ``"PARTICLES (NXxNYxNZ)"``; ``""`` for None.

    Parameters
    ----------
    r : StoredRun or None

    Returns
    -------
    str
    """
    if r is None:
        return ""
    return f"{r.particles} ({r.shape})"


def fmt(x, digits=3) -> str:
    """``x`` to ``digits`` significant digits; "n/a" for None or a non-finite float.

    Parameters
    ----------
    x : float or None
    digits : int

    Returns
    -------
    str
    """
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}g}"


def caption_hysteresis(full, plastic=None) -> str:
    """Caption of the hysteresis figure: peak torque, residual twist and loop energy of every run.

    Parameters
    ----------
    full : dict
        Lattice → :class:`StoredRun` of the paper's law.
    plastic : dict, optional
        The same with the slider law (the right panel).

    Returns
    -------
    str
    """
    def figures_of(runs):
        parts = []
        for r in runs.values():
            f = curve_figures(r.result.samples)
            pk = ", ".join(f"mode {m}: {fmt(v, 4)} N·m" for m, v in f["peak_torque_Nm"].items())
            res = ", ".join(f"after {m}: {fmt(v, 3)}°" for m, v in f["residual_twist_deg"].items())
            parts.append(f"{run_label(r)}: peak torque {pk}; residual twist {res}; loop energy {fmt(f['loop_energy_J'])} J")
        return "; ".join(parts)

    text = ("Torque at the left grip against twist with the backlash modes (1, 4, 7) removed — the paper's Fig. 11 form "
            "(16 red, 63 blue, 160 green), numba-hht at its default tolerance. Left, the paper's law: " + figures_of(full) + ".")
    if plastic:
        text += (" Right, the same schedule with the slider law (scene reversed-torsion-plastic: not the paper's law, "
                 "eq. (3) with a rate-independent slider in every shear-carrying bond, yielding at τ_y = 90 MPa; docs/model.md): "
                 + figures_of(plastic) + ".")
    return text


def caption_raw(r: StoredRun) -> str:
    """Caption of the raw-torque figure: the drive's travel in each backlash mode.

    Parameters
    ----------
    r : StoredRun
        The finest lattice's nine-mode run.

    Returns
    -------
    str
    """
    s = r.result.samples
    spans = s.groupby(COL.mode)[COL.theta_R].agg(["min", "max"])
    bl = [f"mode {m}: {math.degrees(spans.loc[m, 'max'] - spans.loc[m, 'min']):.3g}°" for m in (1, 4, 7) if m in spans.index]
    return (f"Raw torque against the driven-grip angle θ_R for {run_label(r)} (left), coloured by mode, and torque and θ_R "
            f"against time with the nine modes shaded (right). The torque is zero while the drive crosses the backlash "
            f"(drive travel {', '.join(bl)}).")


def _burst(s: pd.DataFrame) -> pd.Series:
    a = np.sqrt(s[COL.corner_ax] ** 2 + s[COL.corner_ay] ** 2 + s[COL.corner_az] ** 2)
    return a.groupby(s[COL.mode]).max()


def caption_acceleration(full: StoredRun, window: StoredRun | None, plan: ReportPlan) -> str:
    """Caption of the corner-acceleration figure (paper Fig. 10): the largest |a| of the run and per mode of the window.

    Parameters
    ----------
    full : StoredRun
        The finest nine-mode run.
    window : StoredRun or None
        The high-rate window run.
    plan : ReportPlan
        Its window settings are quoted.

    Returns
    -------
    str
    """
    pf = _burst(full.result.samples)
    text = (f"Acceleration of the corner particle (right grip, lower right-hand corner, paper Fig. 10) against time, "
            f"modes shaded and numbered. (a) the nine-mode run of {run_label(full)} at its sample instants: largest |a| "
            f"{fmt(pf.max())} m/s² (mode {int(pf.idxmax())}).")
    if window is not None:
        pw = _burst(window.result.samples)
        per = ", ".join(f"{m}: {fmt(v)}" for m, v in pw.items())
        text += (f" (b) the high-rate window run of {run_label(window)}: the same scene with its schedule shrunk to "
                 f"{plan.window.first_angle_deg:g}° first torsion and {plan.window.backlash_deg:g}° backlash at the same drive "
                 f"rate, fixed HHT step {plan.window.dt:g} s, a sample every {plan.window.sample_s * 1e6:g} µs. Largest |a| "
                 f"per mode [m/s²] — {per}.")
    return text


def caption_psd(info, coarse) -> str:
    """Caption of the acceleration PSD: sampling, resolution, highest vibration peak and the free-bar frequencies.

    Parameters
    ----------
    info : list of (StoredRun, dict, ndarray)
        Per window run: the run, its :func:`~macromol.core.spectra.corner_psd` and its
        :func:`~macromol.core.spectra.free_bar_frequencies`.
    coarse : dict
        :func:`~macromol.core.spectra.corner_psd` of the nine-mode run's own samples (aliased).

    Returns
    -------
    str
    """
    parts = []
    for w, spec, eig in info:
        f, P = spec["f"], spec["psd"]
        # below the lattice's lowest mode the spectrum is the envelope of the contact bursts
        # (a few hundred Hz); the peak worth naming is the vibration's, above half that mode
        band = f >= 0.5 * eig[0]
        peak = float(f[band][np.argmax(P[band])]) if band.any() else math.nan
        parts.append(f"{run_label(w)}: sampled at {spec['fs'] / 1e3:.4g} kHz (Nyquist {spec['fs'] / 2e3:.4g} kHz), "
                     f"{spec['nperseg']} points per segment ({spec['fs'] / spec['nperseg']:.3g} Hz resolution), highest peak above "
                     f"{0.5 * eig[0] / 1e3:.3g} kHz at {peak / 1e3:.4g} kHz, rms {fmt(spec['rms'])} m/s²; free-bar natural frequencies {eig[0] / 1e3:.3g}–"
                     f"{eig[-1] / 1e3:.4g} kHz (rug at the bottom)")
    return ("Welch power spectral density of the corner acceleration (Hann window, 50 % overlap, x + y + z), from the "
            "high-rate window runs: " + "; ".join(parts) + f". Grey: the nine-mode run's own samples at {coarse['fs']:.3g} Hz — "
            f"its band ends at {coarse['fs'] / 2:.3g} Hz, far below the lattice's lowest mode, so that spectrum is aliasing, "
            "which is why the window run is there.")


def caption_energy(full, finest: StoredRun) -> str:
    """Caption of the energy-ledger figure: the finest run's terms at the end and every run's residual.

    Parameters
    ----------
    full : dict
        Lattice → :class:`StoredRun`.
    finest : StoredRun

    Returns
    -------
    str
    """
    s = finest.result.samples
    last = s.iloc[-1]
    res = []
    for r in full.values():
        ss = r.result.samples
        res.append(f"{run_label(r)}: {fmt(ss[COL.residual].iloc[-1])} J ({100 * r.result.energy_residual_rel():.3g} % of max W_driven)")
    return (f"Energy ledger of {run_label(finest)} over time: changes of kinetic and stored energies and the dissipated "
            f"energies stacked, W_driven on top (max {fmt(s[COL.W_driven].max())} J; at the end D_friction "
            f"{fmt(last[COL.D_friction])} J, D_grip {fmt(last[COL.D_grip])} J, D_pair {fmt(last[COL.D_pair])} J, D_contact "
            f"{fmt(last[COL.D_contact])} J). Below: the residual relative to the largest driven work — " + "; ".join(res) + ".")


def convergence_data(records: list[dict]):
    """The convergence figure's data and caption from the convergence check's records.

    Parameters
    ----------
    records : list of dict
        ``convergence`` check records (``Record.as_dict()``).

    Returns
    -------
    space : list of dict
        Per lattice, coarse → fine: label, spacing [mm], stiffness ratio to Saint-Venant and
        peak torques; the first holds the observed orders in l
        (:func:`~macromol.core.convergence.observed_order_nonuniform`).
    time : list of dict
        The quasi-static records in time.
    vibration : list of dict
        The free-vibration records.
    text : str
        The caption.
    """
    from ..plots import knob_series

    space_rows = [r for r in records if r["case"].get("kind") == "space" and "spacing_mm" in r["figures"]]
    extrap = next((r for r in records if r["case"].get("kind") == "space" and "spacing_mm" not in r["figures"]), None)
    time_recs = [r for r in records if r["case"].get("kind") == "time"]
    vib_recs = [r for r in records if r["case"].get("kind") == "vibration" and "nominal_order" in r["figures"]]
    space_rows.sort(key=lambda r: -r["figures"]["spacing_mm"])
    space = []
    for r in space_rows:
        f = r["figures"]
        space.append({"label": str(r["case"]["lattice"]), "spacing_mm": f["spacing_mm"],
                      "stiffness_ratio": f["stiffness_ratio_to_saint_venant"],
                      "peaks": {m: f[f"peak_torque_mode{m}_Nm"] for m in (2, 5, 8) if f"peak_torque_mode{m}_Nm" in f}})
    order = {}
    if len(space) >= 3:
        h = [s["spacing_mm"] for s in space]
        order["stiffness"] = observed_order_nonuniform(h, [s["stiffness_ratio"] for s in space])
        for m in (2, 5, 8):
            order[f"peak{m}"] = observed_order_nonuniform(h, [abs(s["peaks"].get(m, math.nan)) for s in space])
        space[0]["order"] = order
    text = "Convergence. (a) In space: "
    if space:
        text += ", ".join(f"l = {s['spacing_mm']:.3g} mm: stiffness ratio {s['stiffness_ratio']:.3g}" for s in space)
        text += f"; observed order in l {fmt(order.get('stiffness'))} (stiffness), {fmt(order.get('peak2'))} (mode-2 peak torque)"
        if extrap is not None:
            text += f"; first-order Richardson to l → 0: stiffness ratio {fmt(extrap['figures'].get('stiffness_ratio_extrapolated'))}"
    text += ". Peak torques are from the verification's short reversed schedule (+1/−0.6/+0.3°). (b) In time, quasi-static: "
    for r in time_recs:
        knob, x, e = knob_series(r["figures"], "curve_error")
        text += f"{r['case']['backend']} {knob} {fmt(x.max())}→{fmt(x.min())}: error {fmt(e[np.argmax(x)])}→{fmt(e[np.argmin(x)])}; "
    text += "(c) free vibration against the exact linear solution: "
    for r in vib_recs:
        knob, x, e = knob_series(r["figures"], "torque_error")
        orders = [r["figures"].get(f"observed_order_{i}") for i in range(len(x) - 1)]
        text += (f"{r['case']['backend']} observed orders {', '.join(fmt(o) for o in orders)} (nominal "
                 f"{r['figures']['nominal_order']}); ")
    return space, time_recs, vib_recs, text.rstrip("; ") + "."


def _switch_shift(a_path, b_path) -> float | None:
    """Largest time difference [s] between the mode switches of two runs' samples (None: not comparable).

    The controller samples the state conditions (contact, zero torque) at control
    instants, so two accurate runs can switch a control interval apart; the curve distance
    of such a pair says more about that than about either run's accuracy.
    """
    try:
        a, b = read_samples(a_path, columns=[COL.t, COL.mode]), read_samples(b_path, columns=[COL.t, COL.mode])
    except (OSError, ValueError, TypeError):
        return None
    ta = a[COL.t].to_numpy()[np.flatnonzero(np.diff(a[COL.mode].to_numpy())) + 1]
    tb = b[COL.t].to_numpy()[np.flatnonzero(np.diff(b[COL.mode].to_numpy())) + 1]
    if len(ta) != len(tb) or not len(ta):
        return None
    return float(np.max(np.abs(ta - tb)))


def draw_plasticity(records: list, figdir: Path):
    """Draw the plasticity figure (:func:`macromol.plots.plasticity_figure`) and write its caption.

    Parameters
    ----------
    records : list of dict
        ``plasticity`` check records (verification/plasticity.py).
    figdir : path
        Where the PNG and SVG go.

    Returns
    -------
    files : dict
        ``{"png": path, "svg": path}``.
    text : str
        The caption, with the onset range found.
    """
    from .. import plots
    from ..verification import plasticity as P

    gy = sum(P.almg6_yield_strain()) / 2
    yield_twist = math.degrees(gy * 0.030 / 0.005)  # γ = hθ/L on the 30 mm part, h = 5 mm
    laws = [P.law_curve(0, 0.75, 2), P.law_curve(2, 0.55, 2), P.law_curve(0, 0.95, 3)]
    files = plots.save_figure(plots.plasticity_figure(records, laws, yield_twist, P.PAPER_ANGLE_DEG), figdir, "plasticity")
    onset = [r for r in records if r["case"].get("part") == "onset"]
    found = [r["figures"]["onset_twist_deg"] for r in onset if r["figures"].get("onset_found")]
    text = (f"Left: the smallest twist of the part whose unloading leaves an irreversible twist (> {P.IRREVERSIBLE_DEG:g}°), "
            f"by bisection on one-way torsion with unloading, per lattice and (p, s, R); ")
    if found:
        text += (f"onset between {min(found):.3g}° and {max(found):.3g}° over {len(found)} of {len(onset)} cases, "
                 f"against the paper's +{P.PAPER_ANGLE_DEG:g}° and AlMg6's shear yield at ≈ {yield_twist:.2g}°. ")
    text += ("Middle: the law of eq. (3); a bond leaves its basin at the neighbouring unstable root, fixed by the lattice "
             "geometry for every s, p and A0. Right: the loop a large eta0 opens is a Kelvin–Voigt loop: "
             "its energy is one function of eta0 × rate, not plasticity.")
    return files, text


def caption_wp(wp: pd.DataFrame, source: str, refs: dict) -> str:
    """Caption of the work–precision figure: each back end's best setting and the reference's independent check.

    Parameters
    ----------
    wp : pandas.DataFrame
        The work–precision table (completed rows are used).
    source : str
        Where the table came from.
    refs : dict
        Lattice → the sweep's reference record (:func:`~macromol.report.store.bench_references`).

    Returns
    -------
    str
    """
    parts = []
    if "status" in wp.columns:
        wp = wp[wp["status"] == "completed"]
    for name, g in wp.groupby("backend"):
        g = g[np.isfinite(g["error"])]
        if g.empty:
            continue
        best = g.loc[g["error"].idxmin()]
        parts.append(f"{name}: {len(g)} settings, smallest error {fmt(best['error'])} at {best['knob']} = {best['value']:g} "
                     f"in {fmt(best['wall_s'])} s")
    ref_parts = []
    for lat, r in refs.items():
        text = (f"lattice {lat}: reference {r['reference']['backend']} {r['reference']['setting']}, its independent check "
                f"{r['check']['backend']} {r['check']['setting']} differs from it by {fmt(r.get('distance'))} (dotted line)")
        shift = _switch_shift(r["reference"].get("samples"), r["check"].get("samples"))
        if shift is not None:
            text += f", its mode switches landing up to {shift * 1e3:.3g} ms from the reference's"
        ref_parts.append(text)
    ref_text = "; ".join(ref_parts)
    return (f"Work–precision: error of the torque–twist curve (L2 distance relative to the peak torque) against the run's "
            f"wall time, from {source}. " + "; ".join(parts) + ". " + (ref_text + ". " if ref_text else "")
            + "Wall times are from a shared two-core machine.")
