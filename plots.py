"""The report's figures: one function per figure, one style, SI-derived units on every axis.

Contract: each ``*_figure`` function takes plain data (sample DataFrames, check records as
dicts, a work–precision table) and returns a :class:`matplotlib.figure.Figure`; nothing
here runs a model or reads a file. :func:`save_figure` writes a figure as PNG and SVG,
each atomically. The style (:data:`STYLE`), the lattice colours (the paper's Fig. 11:
16 red, 63 blue, 160 green) and the mode shading are shared by all figures.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: the report never opens a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from .backends import BACKENDS  # noqa: E402
from .core.curves import BACKLASH_MODES, TORSION_MODES, remove_backlash  # noqa: E402
from .core.columns import COL  # noqa: E402
from .core.schedule import MODE_NAMES  # noqa: E402

__all__ = [
    "STYLE", "lattice_colour", "backend_colour", "backend_marker", "save_figure", "publish", "knob_series", "hysteresis_figure", "raw_torque_figure",
    "corner_acceleration_figure", "acceleration_psd_figure", "energy_ledger_figure", "convergence_figure",
    "work_precision_figure", "envelope", "plasticity_figure", "calibration_overlay_figure",
]

STYLE = {
    "figure.dpi": 110,
    "savefig.dpi": 150,
    "font.size": 9.5,
    "axes.titlesize": 10,
    "axes.labelsize": 9.5,
    "legend.fontsize": 8,
    "xtick.labelsize": 8.5,
    "ytick.labelsize": 8.5,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "lines.linewidth": 1.3,
    "legend.frameon": False,
    "svg.fonttype": "none",  # text stays text in the SVG (searchable, editable)
}

#: the paper's Fig. 11 colours: red 16, blue 63, green 160; finer lattices continue the cycle
_LATTICE_COLOURS = {16: "#d62728", 63: "#1f77b4", 160: "#2ca02c"}
_EXTRA_COLOURS = ("#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
#: mode shading by kind: backlash grey, torsion warm, unloading cool
_MODE_FILL = {"backlash": "#bdbdbd", "torsion": "#fdd0a2", "unloading": "#c6dbef"}
_MODE_LINE = {1: "#636363", 2: "#e6550d", 3: "#3182bd", 4: "#969696", 5: "#a63603",
              6: "#08519c", 7: "#bdbdbd", 8: "#fd8d3c", 9: "#6baed6"}


def _mode_kind(mode: int) -> str:
    return "backlash" if mode in BACKLASH_MODES else ("torsion" if mode in TORSION_MODES else "unloading")


def lattice_colour(particles: int) -> str:
    """Colour of a lattice by its particle count (paper Fig. 11 colours for 16, 63, 160)."""
    if particles in _LATTICE_COLOURS:
        return _LATTICE_COLOURS[particles]
    return _EXTRA_COLOURS[hash(particles) % len(_EXTRA_COLOURS)]


def backend_colour(name: str) -> str:
    """Colour of a back end, the same in every figure: its own (``Backend.colour``), else one
    of the extra palette chosen by its name.

    Parameters
    ----------
    name : str
        The back end's registered name (an unregistered one, from an old table, gets a palette colour).
    """
    cls = BACKENDS.get(name)
    if cls is not None and cls.colour is not None:
        return cls.colour
    return _EXTRA_COLOURS[sum(map(ord, name)) % len(_EXTRA_COLOURS)]


def backend_marker(name: str) -> str:
    """Marker of a back end in the work–precision diagrams: its own (``Backend.marker``), else "o".

    Parameters
    ----------
    name : str
        The back end's registered name.
    """
    cls = BACKENDS.get(name)
    return cls.marker if cls is not None else "o"


def save_figure(fig, folder, stem: str) -> dict:
    """Write ``fig`` as ``folder/stem.png`` and ``folder/stem.svg`` (each atomically) and close it.

    Returns
    -------
    dict
        ``{"png": Path, "svg": Path}``.
    """
    from .fileio import atomic_write

    folder = Path(folder)
    out = {}
    for ext in ("png", "svg"):
        path = folder / f"{stem}.{ext}"
        atomic_write(path, lambda p, ext=ext: fig.savefig(p, format=ext, bbox_inches="tight"))
        publish(path)
        out[ext] = path
    plt.close(fig)
    return out


def publish(path) -> None:
    """Give a written file the permissions of an ordinary one (the atomic writer's temporary file is 0600)."""
    import os

    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def envelope(x: np.ndarray, y: np.ndarray, bins: int = 2000):
    """Min–max decimation of a long series to about ``2·bins`` points.

    A plain stride would drop the short acceleration bursts at contact; keeping each bin's
    minimum and maximum draws the same envelope a full-resolution plot shows, at a size an
    SVG can hold.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if len(x) <= 2 * bins:
        return x, y
    edges = np.linspace(0, len(x), bins + 1).astype(int)
    xs, ys = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        seg = y[a:b]
        i, j = int(np.argmin(seg)), int(np.argmax(seg))
        for k in sorted((i, j)):
            xs.append(x[a + k])
            ys.append(seg[k])
    return np.asarray(xs), np.asarray(ys)


def _mode_runs(t: np.ndarray, mode: np.ndarray):
    """(mode, t_start, t_end) of each contiguous stretch of one mode."""
    out = []
    start = 0
    for i in range(1, len(mode) + 1):
        if i == len(mode) or mode[i] != mode[start]:
            # a stretch ends at the next stretch's first sample, so the bands tile the axis
            end = t[i] if i < len(mode) else t[-1]
            out.append((int(mode[start]), float(t[start]), float(end)))
            start = i
    return out


def shade_modes(ax, t, mode, label_top: bool = True, time_unit: float = 1.0) -> None:
    """Shade each mode's time span (backlash grey, torsion orange, unloading blue) and number it."""
    t = np.asarray(t, dtype=float) / time_unit
    runs = _mode_runs(t, np.asarray(mode))
    for m, a, b in runs:
        ax.axvspan(a, b, color=_MODE_FILL[_mode_kind(m)], alpha=0.45, lw=0, zorder=0)
        if label_top and b > a:
            ax.text(0.5 * (a + b), 1.0, str(m), transform=ax.get_xaxis_transform(), ha="center", va="bottom",
                    fontsize=7.5, color="#444444")


def _mode_legend_handles():
    from matplotlib.patches import Patch

    return [Patch(color=_MODE_FILL[k], alpha=0.6, label=f"{k} modes ({', '.join(str(m) for m in ms)})")
            for k, ms in (("backlash", BACKLASH_MODES), ("torsion", TORSION_MODES), ("unloading", (3, 6, 9)))]


# ---- Fig. 11 form ----------------------------------------------------------------------------------
def hysteresis_figure(curves: dict, plastic: dict | None = None) -> plt.Figure:
    """Torque–twist curves of several lattices overlaid, backlash modes removed (paper Fig. 11).

    Parameters
    ----------
    curves : dict
        label → (particles, samples DataFrame) of a nine-mode run (the paper's law).
    plastic : dict, optional
        The same for a law that yields (the plastic scene's slider law): drawn in a second panel beside the first.
    """
    panels = [("the paper's law (eq. 3)", curves)]
    if plastic:
        panels.append(("slider law (yields; not the paper's)", plastic))
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, len(panels), figsize=(7.0 * len(panels), 4.6), squeeze=False)
        for ax, (title, runs) in zip(axes[0], panels):
            for label, (particles, samples) in runs.items():
                nb = remove_backlash(samples)
                # one line per mode: the backlash travel removed leaves gaps between the modes
                first = True
                for _, seg in nb.groupby((nb[COL.mode] != nb[COL.mode].shift()).cumsum()):
                    ax.plot(np.degrees(seg[COL.twist_nb]), seg[COL.torque], color=lattice_colour(particles),
                            lw=0.9, label=label if first else None)
                    first = False
            ax.axhline(0.0, color="k", lw=0.6)
            ax.axvline(0.0, color="k", lw=0.6)
            ax.set_xlabel("twist, backlash removed  [deg]")
            ax.set_ylabel("torque at the left grip  [N·m]")
            ax.set_title(f"Torque–twist, {title}" if plastic else "Torque–twist hysteresis (backlash modes 1, 4, 7 removed)")
            ax.legend(title="lattice", loc="upper left")
        fig.tight_layout()
    return fig


def damping_claim_figure(damped: pd.DataFrame, undamped: pd.DataFrame, label: str, f_label: str) -> plt.Figure:
    """The paper's "practically impossible unless damping" (claim 6) against a run without it.

    (a) torque–twist of the same nine modes with the scene's pair damping and with f = 0
    (backlash removed); (b) the torque difference between the two over time, log scale, with
    the modes shaded: what the pair damping changes in the curve.
    """
    a, b = remove_backlash(damped), remove_backlash(undamped)
    with plt.rc_context(STYLE):
        fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11.5, 4.3), gridspec_kw={"width_ratios": [1.0, 1.25]})
        ax0.plot(np.degrees(a[COL.twist_nb]), a[COL.torque], color="#1f77b4", lw=2.4, alpha=0.5, label=f"pair damping {f_label}")
        ax0.plot(np.degrees(b[COL.twist_nb]), b[COL.torque], color="k", lw=0.8, ls="--", label="no pair damping (f = 0)")
        ax0.axhline(0.0, color="k", lw=0.5)
        ax0.set_xlabel("twist, backlash removed  [deg]")
        ax0.set_ylabel("torque at the left grip  [N·m]")
        ax0.set_title(f"(a) nine modes, {label}")
        ax0.legend(loc="upper left")
        t = damped[COL.t].to_numpy()
        other = np.interp(t, undamped[COL.t].to_numpy(), undamped[COL.torque].to_numpy())
        diff = np.abs(damped[COL.torque].to_numpy() - other)
        peak = float(np.max(np.abs(damped[COL.torque]))) or 1.0
        shade_modes(ax1, t, damped[COL.mode].to_numpy())
        ax1.semilogy(t, np.maximum(diff / peak, 1e-16), color="k", lw=0.8)
        ax1.set_xlabel("time  [s]")
        ax1.set_ylabel("|T(f) − T(f = 0)| / peak torque")
        ax1.set_title("(b) what the pair damping changes", pad=14)  # above the mode numbers
        fig.tight_layout()
    return fig


def raw_torque_figure(samples: pd.DataFrame, label: str) -> plt.Figure:
    """Raw torque against the driven-grip angle coloured by mode, and both against time with the modes shaded."""
    with plt.rc_context(STYLE):
        fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11.0, 4.3), gridspec_kw={"width_ratios": [1.0, 1.25]})
        th = np.degrees(samples[COL.theta_R].to_numpy())
        T = samples[COL.torque].to_numpy()
        mode = samples[COL.mode].to_numpy()
        # draw each contiguous stretch with its mode's colour; join stretches at their first sample
        idx = np.arange(len(mode))
        bounds = np.flatnonzero(np.diff(mode)) + 1
        starts = np.concatenate([[0], bounds])
        ends = np.concatenate([bounds, [len(mode)]])
        seen = set()
        for a, b in zip(starts, ends):
            m = int(mode[a])
            sl = idx[max(a - 1, 0):b]
            ax0.plot(th[sl], T[sl], color=_MODE_LINE[m], lw=1.6,
                     label=f"{m} {MODE_NAMES[m]}" if m not in seen else None)
            seen.add(m)
        ax0.axhline(0.0, color="k", lw=0.6)
        ax0.set_xlabel("driven-grip angle θ_R  [deg]")
        ax0.set_ylabel("torque at the left grip  [N·m]")
        ax0.set_title(f"Raw torque vs driven-grip angle, {label}")
        ax0.legend(title="mode", ncol=1, loc="best")
        t = samples[COL.t].to_numpy()
        shade_modes(ax1, t, mode)
        ax1.plot(t, T, color="k", lw=1.2, label="torque [N·m]")
        ax1.set_xlabel("time  [s]")
        ax1.set_ylabel("torque at the left grip  [N·m]")
        ax2 = ax1.twinx()
        ax2.plot(t, th, color="#e6550d", lw=1.0, ls="--", label="θ_R [deg]")
        ax2.set_ylabel("driven-grip angle θ_R  [deg]", color="#e6550d")
        ax2.grid(False)
        ax2.spines["right"].set_visible(True)
        h1, l1 = ax1.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax1.legend(h1 + h2 + _mode_legend_handles(), l1 + l2 + [h.get_label() for h in _mode_legend_handles()],
                   loc="lower left", fontsize=7)
        ax1.set_title("Torque and drive angle against time, modes 1–9 shaded", pad=14)
        fig.tight_layout()
    return fig


# ---- Fig. 10 form ----------------------------------------------------------------------------------
def _plot_acceleration(ax, samples, time_unit, title):
    t = samples[COL.t].to_numpy()
    shade_modes(ax, t, samples[COL.mode].to_numpy(), time_unit=time_unit)
    for comp, colour in (("x", "#1b9e77"), ("y", "#d95f02"), ("z", "#7570b3")):
        x, y = envelope(t / time_unit, samples[getattr(COL, f"corner_a{comp}")].to_numpy())
        ax.plot(x, y, color=colour, lw=0.6, label=f"a_{comp}")
    ax.set_ylabel("corner acceleration  [m/s²]")
    ax.set_title(title, pad=14)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))


def corner_acceleration_figure(full: pd.DataFrame, full_label: str, window: pd.DataFrame | None,
                               window_label: str = "") -> plt.Figure:
    """Acceleration of the corner particle against time with the modes shaded (paper Fig. 10, left).

    (a) the nine-mode run at its sample instants; (b) a high-rate window run (short
    schedule, fixed step, dense samples) that resolves the lattice's vibrations.
    """
    with plt.rc_context(STYLE):
        rows = 2 if window is not None else 1
        fig, axes = plt.subplots(rows, 1, figsize=(10.0, 3.3 * rows), squeeze=False)
        dt = float(np.median(np.diff(full[COL.t].to_numpy())))
        _plot_acceleration(axes[0, 0], full, 1.0,
                           f"(a) {full_label}: samples every {dt * 1e3:.3g} ms ({1 / dt:.3g} Hz)")
        axes[0, 0].set_xlabel("time  [s]")
        if window is not None:
            dtw = float(np.median(np.diff(window[COL.t].to_numpy())))
            _plot_acceleration(axes[1, 0], window, 1e-3,
                               f"(b) {window_label}: samples every {dtw * 1e6:.3g} µs ({1e-3 / dtw:.3g} kHz)")
            axes[1, 0].set_xlabel("time  [ms]")
        fig.tight_layout()
    return fig


def acceleration_psd_figure(spectra: list, aliased: list | None = None) -> plt.Figure:
    """Welch power spectral density of the corner acceleration (paper Fig. 10, right).

    Parameters
    ----------
    spectra : list of dict
        Each: ``label``, ``particles``, ``f`` [Hz], ``psd`` [(m/s²)²/Hz] and optionally
        ``eigen_hz`` (the free bar's natural frequencies, drawn as a rug).
    aliased : list of dict, optional
        The same for the nine-mode runs' coarse samples, drawn grey (their band ends at
        half their sampling rate; everything above it is folded into it).
    """
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(8.0, 4.6))
        for k, s in enumerate(spectra):
            c = lattice_colour(s["particles"])
            f, P = np.asarray(s["f"]), np.asarray(s["psd"])
            keep = f > 0
            ax.loglog(f[keep], P[keep], color=c, lw=1.1, label=f"{s['label']}")
            eig = s.get("eigen_hz")
            if eig is not None and len(eig):
                # rug of the free bar's natural frequencies, one row per lattice
                y0, y1 = 0.0 + 0.03 * k, 0.025 + 0.03 * k
                for e in eig:
                    ax.axvline(e, ymin=y0, ymax=y1, color=c, lw=0.8)
                ax.axvline(eig[0], color=c, lw=0.8, ls=":", label=f"{s['label']}: lowest free-bar mode {eig[0] / 1e3:.3g} kHz")
        for s in aliased or []:
            f, P = np.asarray(s["f"]), np.asarray(s["psd"])
            keep = f > 0
            ax.loglog(f[keep], P[keep], color="#888888", lw=0.9, ls="-", alpha=0.8, label=s["label"])
        ax.set_xlabel("frequency  [Hz]")
        ax.set_ylabel("PSD of the corner acceleration  [(m/s²)²/Hz]")
        ax.set_title("Power spectral density (Welch, Hann window, sum of x, y, z)")
        ax.legend(loc="lower left", fontsize=7)
        fig.tight_layout()
    return fig


# ---- energy ledger ---------------------------------------------------------------------------------
_LEDGER_TERMS = (("KE", "ΔKE (kinetic)", "#9e9ac8"), ("U_pair", "ΔU_pair (bonds)", "#3182bd"),
                 ("U_contact", "ΔU_contact", "#6baed6"), ("U_spring", "ΔU_spring (left grip)", "#9ecae1"),
                 ("U_gravity", "ΔU_gravity", "#c7e9c0"), ("D_pair", "D_pair (bond damping)", "#e6550d"),
                 ("D_contact", "D_contact", "#fd8d3c"), ("D_friction", "D_friction", "#fdae6b"),
                 ("D_grip", "D_grip (left damper)", "#a63603"))


def ledger_terms(samples: pd.DataFrame) -> dict:
    """The ledger's terms over time [J]: stored energies relative to the first sample, dissipations as they are."""
    out = {}
    for key, _, _ in _LEDGER_TERMS:
        v = samples[getattr(COL, key)].to_numpy(dtype=float)
        out[key] = v - v[0] if key in ("KE", "U_pair", "U_contact", "U_spring", "U_gravity") else v
    return out


def energy_ledger_figure(samples: pd.DataFrame, label: str, residuals: dict) -> plt.Figure:
    """The energy ledger of one run stacked over time, with W_driven on top; the residual below.

    Parameters
    ----------
    samples : DataFrame
        The run whose ledger is stacked.
    label : str
    residuals : dict
        label → (particles, samples) of every run whose residual is drawn (relative to max W_driven).
    """
    with plt.rc_context(STYLE):
        fig, (ax0, axd, ax1) = plt.subplots(3, 1, figsize=(10.0, 8.6), sharex=False,
                                            gridspec_kw={"height_ratios": [2.2, 1.2, 1.0]})
        t = samples[COL.t].to_numpy()
        terms = ledger_terms(samples)
        shade_modes(ax0, t, samples[COL.mode].to_numpy())
        ys, labels, colours = [], [], []
        for key, name, colour in _LEDGER_TERMS:
            v = terms[key]
            if np.max(np.abs(v)) == 0.0:
                continue  # a term this scene does not have (gravity off) would only crowd the legend
            ys.append(v)
            labels.append(f"{name}: max {np.max(v):.3g} J")
            colours.append(colour)
        ax0.stackplot(t, *ys, labels=labels, colors=colours, alpha=0.9, lw=0)
        ax0.plot(t, samples[COL.W_driven], color="k", lw=1.3, label=f"W_driven: max {samples[COL.W_driven].max():.3g} J")
        ax0.set_ylabel("energy  [J]")
        ax0.set_xlabel("time  [s]")
        ax0.set_title(f"Energy ledger, {label}: W_driven = ΔKE + ΔU + D + residual (stacked)", pad=14)
        ax0.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
        # the dissipations are 3–6 decades below the stored energy: on their own log axis, with
        # the residual's magnitude beside them (for HHT it is of the same order as friction)
        for key, name, colour in _LEDGER_TERMS[5:]:
            v = terms[key]
            if np.max(v) > 0:
                axd.semilogy(t, np.where(v > 0, v, np.nan), color=colour, lw=1.4, label=f"{name}: end {v[-1]:.3g} J")
        r = np.abs(samples[COL.residual].to_numpy())
        axd.semilogy(t, np.where(r > 0, r, np.nan), color="k", ls="--", lw=1.0, label=f"|residual|: end {r[-1]:.3g} J")
        top = max([float(np.max(terms[k])) for k, _, _ in _LEDGER_TERMS[5:]] + [float(np.max(r))])
        if top > 0:
            axd.set_ylim(top * 1e-7, top * 3)  # the first contact's 1e-30 J are no part of the story
        axd.set_xlabel("time  [s]")
        axd.set_ylabel("energy  [J]")
        axd.set_title(f"Dissipated energy and |residual|, {label} (log scale)")
        axd.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
        for rlabel, (particles, s) in residuals.items():
            w = float(np.max(np.abs(s[COL.W_driven].to_numpy())))
            ax1.plot(s[COL.t], s[COL.residual] / w, color=lattice_colour(particles),
                     label=f"{rlabel}: end {s[COL.residual].iloc[-1]:.3g} J = {s[COL.residual].iloc[-1] / w:.2%} of max W_driven")
        ax1.axhline(0.0, color="k", lw=0.6)
        ax1.set_xlabel("time  [s]")
        ax1.set_ylabel("residual / max W_driven  [–]")
        ax1.set_title("Ledger residual (for HHT: its numerical dissipation, plus the work quadrature)")
        ax1.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
        fig.tight_layout()
    return fig


# ---- convergence -----------------------------------------------------------------------------------
_KNOB_KEY = re.compile(r"^(?P<name>[a-z_]+)\[(?P<knob>[a-z_]+)=(?P<value>[^\]]+)\]$")


def knob_series(figures: dict, prefix: str):
    """``(knob, values, errors)`` from figure keys like ``curve_error[dt=4e-05]``, sorted by value."""
    pts, knob = [], None
    for k, v in figures.items():
        m = _KNOB_KEY.match(k)
        if m and m.group("name") == prefix:
            knob = m.group("knob")
            pts.append((float(m.group("value")), float(v)))
    pts.sort()
    return knob, np.array([p[0] for p in pts]), np.array([p[1] for p in pts])


def convergence_figure(space: list, time: list, vibration: list) -> plt.Figure:
    """Convergence in space (lattice spacing) and in time (each back end's knob), with observed orders.

    Parameters
    ----------
    space : list of dict
        ``spacing_mm``, ``label``, and the series to draw: ``stiffness_ratio`` and
        ``peaks`` {mode: N·m}; plus ``order`` {series name: observed order} on the first row.
    time, vibration : list of dict
        Convergence records (``case`` and ``figures``) of kind "time" / "vibration".
    """
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.3))
        ax = axes[0]
        l = np.array([s["spacing_mm"] for s in space])
        order = space[0].get("order", {}) if space else {}
        ratio = np.array([s["stiffness_ratio"] for s in space])
        ax.plot(l, ratio, "o-", color="k", label=f"T/θ ÷ Saint-Venant (order {order.get('stiffness', float('nan')):.2f})")
        ax.axhline(1.0, color="k", lw=0.6, ls=":")
        for lab, x, y in zip([s["label"] for s in space], l, ratio):
            ax.annotate(lab, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7.5)
        ax.set_xlabel("lattice spacing l  [mm]")
        ax.set_ylabel("small-angle stiffness / Saint-Venant  [–]")
        ax.set_xlim(0, max(l) * 1.1 if len(l) else 1)
        ax.set_ylim(bottom=0)
        axr = ax.twinx()
        axr.grid(False)
        axr.spines["right"].set_visible(True)
        for mode, colour in zip(TORSION_MODES, ("#e6550d", "#a63603", "#fd8d3c")):
            pk = np.array([abs(s["peaks"].get(mode, np.nan)) for s in space])
            if np.all(np.isnan(pk)):
                continue
            axr.plot(l, pk, "s--", color=colour, ms=4, lw=1.0,
                     label=f"|peak torque| mode {mode} (order {order.get(f'peak{mode}', float('nan')):.2f})")
        axr.set_ylabel("|peak torque|, short schedule  [N·m]")
        axr.set_ylim(bottom=0)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = axr.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=7)
        ax.set_title("(a) in space: lattice refinement")
        for ax, recs, prefix, ylabel, title in (
                (axes[1], time, "curve_error", "curve error (L2 / peak torque)  [–]", "(b) in time: quasi-static short schedule"),
                (axes[2], vibration, "torque_error", "torque error, relative  [–]", "(c) in time: free vibration vs exact")):
            for r in recs:
                name = r["case"]["backend"]
                knob, x, e = knob_series(r["figures"], prefix)
                ok = np.isfinite(e) & (e > 0)
                if not ok.any():
                    continue
                orders = [r["figures"].get(f"observed_order_{i}", np.nan) for i in range(len(x) - 1)]
                fin = [p for p in orders if np.isfinite(p)]
                ordtxt = ", ".join(f"{p:.2f}" for p in fin) if fin else "n/a"
                ax.loglog(x[ok], e[ok], "o-", color=backend_colour(name),
                          label=f"{name} ({knob}); observed order {ordtxt}; nominal {r['figures'].get('nominal_order', '?')}")
                ax.set_xlabel(f"accuracy knob ({knob}{' [s]' if knob == 'dt' else ''})" if len({rr['case'].get('knob') for rr in recs}) <= 1
                              else "accuracy knob (dt [s], rtol or tol)")
            if prefix == "curve_error" and recs:
                ref = recs[0]["figures"].get("reference_self_error")
                if ref is not None and np.isfinite(ref) and ref > 0:
                    ax.axhline(ref, color="#888888", ls=":", lw=0.9, label=f"reference self-error {ref:.2g}")
            if prefix == "torque_error":
                _slope_guide(ax, 2)
            ax.set_ylabel(ylabel)
            ax.set_title(title)
            ax.legend(loc="best", fontsize=6.8)
        fig.tight_layout()
    return fig


def _slope_guide(ax, p: int) -> None:
    """A dashed line of slope ``p`` through the data's upper-right corner, for reading orders."""
    lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 1]
    if not lines:
        return
    x = np.concatenate([np.asarray(ln.get_xdata(), float) for ln in lines])
    y = np.concatenate([np.asarray(ln.get_ydata(), float) for ln in lines])
    xs = np.array([x.min(), x.max()])
    ys = y.max() * 1.5 * (xs / xs.max()) ** p
    ax.loglog(xs, ys, color="#888888", ls="--", lw=0.8, label=f"slope {p}")


# ---- work–precision --------------------------------------------------------------------------------
#: markers per lattice where one diagram draws several (per back end: backend_marker, colours: backend_colour)
_LATTICE_MARKERS = ("o", "s", "^", "D", "v")
_TIME_LABELS = {"wall_s": "wall time of the run  [s]  (median; compile excluded)",
                "cpu_s": "CPU time of the run  [s]  (median; compile excluded)"}


def work_precision_figure(table: pd.DataFrame, source: str = "", references: dict | None = None,
                          time_key: str = "wall_s", title: str | None = None) -> plt.Figure:
    """Work–precision diagram: error and energy-ledger residual against time, log–log.

    Left panel: the torque–twist error against the reference, one line per back end (and
    lattice, when the table holds several), traced loose → tight and each point labelled with
    its knob value; points whose own energy ledger misses by more than
    :data:`~macromol.runfiles.LEDGER_TRUST` are ringed (their curve may be close by
    luck: scipy-dop853 at rtol 1e-3, docs/benchmarks.md). Right panel: each run's own ledger
    residual, which needs no reference. One legend below both panels.

    Parameters
    ----------
    table : DataFrame
        One row per sweep point: ``backend, knob, value, error`` and the time column; optional
        ``lattice``, ``status`` (runs that did not complete are counted in the legend, not
        drawn), ``energy_residual_rel``.
    source : str
        Where the table came from (shown in the default title).
    references : dict, optional
        lattice → the sweep's reference record (``distance`` between the reference and its
        independent check): drawn as the error floor the sweep can resolve.
    time_key : {"wall_s", "cpu_s"}
        The time axis: the median wall time of a run, or its CPU time (on a shared machine the
        wall time also counts other load).
    title : str, optional
        Title of the error panel (default "Work–precision (source)").
    """
    if time_key not in _TIME_LABELS:
        raise ValueError(f"time_key={time_key!r}: allowed are {', '.join(map(repr, _TIME_LABELS))}")
    from .runfiles import LEDGER_TRUST

    table = table.copy()
    table["error"] = pd.to_numeric(table["error"], errors="coerce")
    table[time_key] = pd.to_numeric(table[time_key], errors="coerce")
    has_ledger = "energy_residual_rel" in table.columns
    if has_ledger:
        table["energy_residual_rel"] = pd.to_numeric(table["energy_residual_rel"], errors="coerce")
    status = table["status"] if "status" in table.columns else pd.Series("completed", index=table.index)
    by_lattice = "lattice" in table.columns and table["lattice"].nunique() > 1
    references = {str(k): v for k, v in (references or {}).items()}
    with plt.rc_context(STYLE):
        if has_ledger:
            fig, (ax, ax_e) = plt.subplots(1, 2, figsize=(12.5, 5.9), gridspec_kw={"width_ratios": [1.45, 1]})
        else:
            fig, ax = plt.subplots(figsize=(7.5, 5.4))
            ax_e = None
        for lat, ref in references.items():
            d = ref.get("distance")
            if d is not None and np.isfinite(d) and d > 0:
                where = f"lattice {lat}: " if by_lattice else ""
                ax.axhline(d, color="k", ls=":", lw=1.0,
                           label=f"{where}reference vs its check ({ref['check']['backend']} {ref['check']['setting']}): {d:.2g}")
        groups = ["backend"] + (["lattice"] if by_lattice else [])
        lattice_marker: dict = {}
        flagged = []
        for key, g in table.groupby(groups, sort=True):
            key = key if isinstance(key, tuple) else (key,)
            name, lat = str(key[0]), (key[1] if by_lattice else None)
            marker = (lattice_marker.setdefault(lat, _LATTICE_MARKERS[len(lattice_marker) % len(_LATTICE_MARKERS)])
                      if by_lattice else backend_marker(name))
            colour = backend_colour(name)
            st = status.loc[g.index]
            capped, failed = int((st == "wall-limit").sum()), int((~st.isin(["completed", "wall-limit"])).sum())
            # traced loose → tight (a larger tol, rtol or dt is looser): the line shows what
            # tightening buys, also where a looser setting costs more (HHT far from its default)
            done = g[(st == "completed") & np.isfinite(g["error"]) & (g["error"] > 0) & np.isfinite(g[time_key])]
            done = done.sort_values("value", ascending=False)
            notes = ([f"{capped} stopped at the wall cap"] if capped else []) + ([f"{failed} failed"] if failed else [])
            label = name + (f", lattice {lat}" if lat is not None else "") + (f" ({', '.join(notes)})" if notes else "")
            if done.empty:
                if notes:  # nothing to draw, but the legend says what happened to its runs
                    ax.plot([], [], marker=marker, color=colour, ls="-", label=label)
                continue
            ax.loglog(done[time_key], done["error"], marker=marker, ls="-", color=colour, label=label)
            for i, (_, row) in enumerate(done.iterrows()):
                # above and below the line in turn: two settings that cost and miss alike (HHT at
                # tol 1e-5 and 1e-6 on 16) drew their labels over each other
                ax.annotate(_knob_text(row), (row[time_key], row["error"]), textcoords="offset points",
                            xytext=(4, 3) if i % 2 == 0 else (4, -9), fontsize=6.5, color=colour)
            if has_ledger:
                led = done[np.isfinite(done["energy_residual_rel"]) & (done["energy_residual_rel"] != 0)]
                if not led.empty:
                    ax_e.loglog(led[time_key], led["energy_residual_rel"].abs(), marker=marker, ls="-", color=colour)
                flagged.append(done[done["energy_residual_rel"].abs() > LEDGER_TRUST])
        flagged = pd.concat(flagged) if flagged else pd.DataFrame()
        if not flagged.empty:
            ax.scatter(flagged[time_key], flagged["error"], s=160, facecolors="none", edgecolors="k", linewidths=1.2,
                       zorder=5, label=f"energy ledger residual > {LEDGER_TRUST:.0%}")
        for thr in (1e-2, 1e-3):
            ax.axhline(thr, color="0.7", lw=0.8, ls="--")
        ax.set_xlabel(_TIME_LABELS[time_key])
        ax.set_ylabel("torque–twist L2 error / peak torque  [–]")
        if title is None:
            title = "Work–precision" + (f" ({source})" if source else "")
        if len(references) == 1:
            ref = next(iter(references.values()))
            if "reference" in ref:
                title += f"\nreference: {ref['reference']['backend']} {ref['reference']['setting']}"
        ax.set_title(title, fontsize=9)
        if ax_e is not None:
            ax_e.axhline(LEDGER_TRUST, color="0.7", lw=0.8, ls="--")
            ax_e.set_xlabel(_TIME_LABELS[time_key])
            ax_e.set_ylabel("|energy-ledger residual| / max(driven work, dissipation)  [–]")
            ax_e.set_title("energy balance of each run (needs no reference)", fontsize=9)
        for a in (ax, ax_e):
            if a is not None:
                tidy_log_ticks(a)
        # one legend for both panels, below them: inside an axes it covered points (lattice 160)
        handles, labels = ax.get_legend_handles_labels()
        ncol = 3 if len(labels) > 4 else max(len(labels), 1)
        rows = -(-len(labels) // ncol)
        fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=7.5, frameon=False)
        fig.tight_layout(rect=(0, min(0.02 + 0.035 * rows, 0.4), 1, 1))
    return fig


def tidy_log_ticks(ax) -> None:
    """Log axes whose tick labels do not collide.

    On an axis spanning less than a decade matplotlib labels the minor ticks too, and on a
    short axis ``3×10⁻¹`` and ``4×10⁻¹`` are drawn over each other (the work–precision
    figure's time axis, issue 21, seen in the headless-browser screenshot). Here: labels only
    at major ticks, chosen per axis from its span (1·10ᵏ on wide axes; 1, 2, 5 · 10ᵏ on one to
    three decades; more on a short axis), minor ticks unlabelled.
    """
    from matplotlib.ticker import FuncFormatter, LogFormatterSciNotation, LogLocator, NullFormatter

    ax.autoscale_view()
    for axis in (ax.xaxis, ax.yaxis):
        if axis.get_scale() != "log":
            continue
        lo, hi = sorted(axis.get_view_interval())
        if not (lo > 0 and np.isfinite(hi) and hi > lo):
            continue
        decades = math.log10(hi / lo)
        if decades > 3:
            axis.set_major_locator(LogLocator(base=10, subs=(1.0,), numticks=12))
            axis.set_major_formatter(LogFormatterSciNotation(base=10))
        else:
            subs = (1.0, 2.0, 5.0) if decades > 1 else (1.0, 1.5, 2.0, 3.0, 5.0, 7.0)
            axis.set_major_locator(LogLocator(base=10, subs=subs, numticks=12))
            axis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:.3g}"))
        axis.set_minor_formatter(NullFormatter())


def _knob_text(row) -> str:
    """The knob's value as the sweep set it: "1e-05" for tol=1e-05, "0.5" for dt_factor=0.5
    (the ``value`` column holds the resulting step there), else the value itself."""
    setting = row.get("setting") if hasattr(row, "get") else None
    if isinstance(setting, str) and "=" in setting:
        return setting.split(",")[0].split("=", 1)[1]
    return f"{row['value']:g}"



def plasticity_figure(records: list, laws: list, yield_twist_deg: float, paper_angle_deg: float = 30.0) -> plt.Figure:
    """``verify plasticity`` in three panels: onset twist against lattice and (p, s, R); the law
    φ(ξ) of eq. (3) with its basins; the viscous loop energy against eta0 × rate.

    Parameters
    ----------
    records : list of dict
        ``plasticity`` check records (``Record.as_dict()``); the parts ``onset`` and ``viscous`` are drawn.
    laws : list of dict
        :func:`macromol.verification.plasticity.law_curve` outputs; the first one's basins are shaded.
    yield_twist_deg : float
        Twist of the part at AlMg6's shear yield strain (a horizontal line).
    paper_angle_deg : float
        The paper's modelled first torsion angle.
    """
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.4), gridspec_kw={"width_ratios": [1.25, 1.2, 1.0]})
        ax = axes[0]
        onset = [r for r in records if r["case"].get("part") == "onset"]
        lattices = sorted({r["case"]["lattice"] for r in onset}, key=lambda s: int(s) if s.isdigit() else 10**6)
        combos = sorted({(r["case"]["range"], r["case"]["p"], r["case"]["s"]) for r in onset})
        s_colour = {0.55: "#1b9e77", 0.75: "#d95f02", 0.95: "#7570b3"}
        for n_c, (R, p, s) in enumerate(combos):
            xs, ys, open_ = [], [], []
            for i, lat in enumerate(lattices):
                rec = next((r for r in onset if r["case"]["lattice"] == lat and (r["case"]["range"], r["case"]["p"], r["case"]["s"]) == (R, p, s)), None)
                if rec is None:
                    continue
                f = rec["figures"]
                x = i + (n_c - (len(combos) - 1) / 2) * 0.045
                y = f.get("onset_twist_deg", float("nan"))
                found = bool(f.get("onset_found")) and np.isfinite(y)
                xs.append(x)
                ys.append(y if found else f.get("bracket_lo_deg", np.nan))
                open_.append(not found)
            xs, ys, open_ = np.array(xs), np.array(ys), np.array(open_, dtype=bool)
            colour = s_colour.get(s, "k")
            marker = "o" if R == 2 else "s"
            ax.plot(xs[~open_], ys[~open_], marker=marker, ls="none", color=colour, mfc=colour if p == 0 else "white", ms=6)
            if open_.any():  # no onset below the bracket's top: an arrow up from it
                ax.plot(xs[open_], ys[open_], marker="^", ls="none", color=colour, ms=7)
        ax.axhline(paper_angle_deg, color="k", ls="--", lw=0.9)
        ax.text(len(lattices) - 0.5, paper_angle_deg * 1.05, f"paper: +{paper_angle_deg:g}°", ha="right", va="bottom", fontsize=8)
        ax.axhline(yield_twist_deg, color="#b2182b", ls=":", lw=1.1)
        ax.text(len(lattices) - 0.5, yield_twist_deg * 1.08, f"AlMg6 shear yield ≈ {yield_twist_deg:.2g}°", ha="right",
                va="bottom", fontsize=8, color="#b2182b")
        ax.set_yscale("log")
        ax.set_ylim(0.5, 200)
        ax.set_xticks(range(len(lattices)), [f"{lat}" for lat in lattices])
        ax.set_xlim(-0.6, len(lattices) - 0.4)
        ax.set_xlabel("lattice (particles)")
        ax.set_ylabel("twist of the part at onset of irreversible twist  [deg]")
        ax.set_title("Onset of irreversible twist (one-way torsion + unloading)")
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], marker="o", ls="none", color="k", label="R = 2"),
                   Line2D([], [], marker="s", ls="none", color="k", label="R = 3"),
                   Line2D([], [], marker="o", ls="none", color="k", mfc="white", label="p = 2 (open)"),
                   Line2D([], [], marker="^", ls="none", color="k", label="no onset below")]
        handles += [Line2D([], [], marker="o", ls="none", color=c, label=f"s = {s}") for s, c in s_colour.items()]
        ax.legend(handles=handles, loc="lower left", ncol=2, fontsize=7.5)

        ax = axes[1]
        for n_l, law in enumerate(laws):
            xi, phi = np.asarray(law["xi"]), np.asarray(law["phi"])
            # each basin scaled to its own extremum: the lobes span four decades (l-bond 8e-4,
            # 2l-bond 6e-6 A0·l²), and what matters here is where they peak and end
            cuts = np.concatenate([[-np.inf], law["unstable"], [np.inf]])
            scale = np.ones_like(phi)
            for a, b in zip(cuts[:-1], cuts[1:]):
                inside = (xi > a) & (xi <= b) & (xi >= 0.9)
                if inside.any() and np.max(np.abs(phi[inside])) > 0:
                    scale[(xi > a) & (xi <= b)] = np.max(np.abs(phi[inside]))
            ax.plot(xi, phi / scale, lw=1.2 if n_l == 0 else 0.9, ls="-" if n_l == 0 else "--", label=law["label"])
            if n_l == 0:
                edges = [0.8, *law["unstable"], xi[-1]]
                for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
                    ax.axvspan(a, b, color="#deebf7" if k % 2 == 0 else "#fee6ce", alpha=0.6, lw=0)
                for dk in law["stable"]:
                    ax.axvline(dk, color="#2171b5", lw=0.7)
                for u in law["unstable"]:
                    ax.axvline(u, color="#cb181d", lw=0.7, ls="--")
                for x, y in law["extrema"]:
                    ax.plot(x, y / float(np.interp(x, xi, scale)), "kx", ms=5)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylim(-1.5, 1.5)
        ax.set_xlabel("pair distance x / l")
        ax.set_ylabel("φ(x/l), each basin scaled to its extremum")
        ax.set_title("Eq. (3): basins between unstable roots (red); × extrema")
        ax.legend(loc="lower right", fontsize=7)

        ax = axes[2]
        visc = [r for r in records if r["case"].get("part") == "viscous"]
        for rate, mk in ((1.0, "o"), (10.0, "s")):
            pts = sorted((r["figures"]["kv_product_Pa_s"], r["figures"]["loop_over_elastic_energy"]) for r in visc
                         if r["case"]["rate_factor"] == rate and np.isfinite(r["figures"]["loop_over_elastic_energy"]))
            if pts:
                x, y = zip(*pts)
                ax.loglog(x, np.maximum(y, 1e-6), marker=mk, ls="-" if rate == 1.0 else "--",
                          label=f"rate × {rate:g}" + (f" ({visc[0]['case']['lattice']})" if rate == 1.0 else ""))
        ax.set_xlabel("eta0 × rate factor  [Pa·s]")
        ax.set_ylabel("loop energy / elastic energy at peak")
        ax.set_title("Viscous (Kelvin–Voigt) loop: one curve in eta0 × rate")
        if visc:
            ax.legend(loc="upper left")
        else:
            ax.text(0.5, 0.5, "no viscous-route records", transform=ax.transAxes, ha="center", va="center")
        fig.tight_layout()
    return fig


def calibration_overlay_figure(exp, branches: dict, start_branches: dict | None = None, title: str = "") -> plt.Figure:
    """Measured curves (markers, one colour per specimen) under the fitted one (line), paper Fig. 11 form.

    Drawn in matplotlib's default style (not :data:`STYLE`): the calibration's own plot.

    Parameters
    ----------
    exp : macromol.calibrate.Experiment
        The measured branches, backlash removed.
    branches : dict
        Branch → (twist [deg], torque [N·m]) of the fitted run.
    start_branches : dict, optional
        The same of the run at the start values (dotted, grey).
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, s in enumerate(exp.specimens):
        for j, b in enumerate(exp.of(s)):
            ax.plot(b.twist, b.torque, ".", ms=2.5, color=colours[i % len(colours)], alpha=0.6,
                    label=f"measured, specimen {s}" if j == 0 else None)
    if start_branches:
        for j, (_, (tw, T)) in enumerate(sorted(start_branches.items())):
            ax.plot(tw, T, ":", color="grey", lw=1.2, label="start" if j == 0 else None)
    for j, (_, (tw, T)) in enumerate(sorted(branches.items())):
        ax.plot(tw, T, "-", color="black", lw=1.5, label="fitted" if j == 0 else None)
    ax.set_xlabel("twist, backlash removed [deg]")
    ax.set_ylabel("torque [N·m]")
    ax.axhline(0, color="0.8", lw=0.8)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
