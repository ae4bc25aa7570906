"""Torque–twist curves from a run's samples: the paper's Fig. 11 form and its figures.

Contract: pure functions over a samples DataFrame (columns ``t, theta_R, theta_L, twist,
torque, mode``): backlash removal, peak torque of each torsion mode, residual twist after
each unloading, hysteresis loop energy, and the L2 distance between two curves over twist.
"""
from __future__ import annotations


import numpy as np
import pandas as pd

from .columns import COL

__all__ = ["BACKLASH_MODES", "TORSION_MODES", "UNLOADING_MODES", "remove_backlash", "curve_figures", "curve_distance"]

BACKLASH_MODES = (1, 4, 7)
TORSION_MODES = (2, 5, 8)
UNLOADING_MODES = (3, 6, 9)


def remove_backlash(samples: pd.DataFrame, start_twist_nb: float = 0.0) -> pd.DataFrame:
    """Samples without the backlash modes, with ``twist_nb`` = twist less the backlash travel.

    The drive turns freely in modes 1, 4 and 7; the paper's Fig. 11 omits them, so the
    curve's twist axis is the driven-grip angle minus the left-grip angle minus the angle
    travelled in backlash so far, minus the twist at t = 0: zero at first contact, also for a
    schedule that starts in contact (``load.initial_backlash = false``: the twist then starts
    at the free play, twice the backlash, which is no deformation of the bar).
    ``start_twist_nb``: the twist without backlash at the first sample, for samples that start
    inside a schedule (``run --start-from``: the origin run's value at that instant).
    """
    df = samples.sort_values(COL.t, kind="stable")
    in_backlash = df[COL.mode].isin(BACKLASH_MODES).to_numpy()
    dtw = np.diff(df[COL.twist].to_numpy(), prepend=df[COL.twist].to_numpy()[:1])
    # travel during a backlash mode: increments whose END sample is in backlash
    offset = np.cumsum(np.where(in_backlash, dtw, 0.0)) + df[COL.twist].to_numpy()[0] - start_twist_nb
    out = df.assign(**{COL.twist_nb: df[COL.twist].to_numpy() - offset})
    return out[~in_backlash].reset_index(drop=True)


def curve_figures(samples: pd.DataFrame, start_twist_nb: float = 0.0) -> dict:
    """Peak torque of each torsion mode, residual twist after each unloading, loop energy.

    ``peak_torque_Nm`` {mode: signed torque of largest magnitude}; ``residual_twist_deg``
    {mode: twist (backlash removed) at the end of the unloading, in degrees};
    ``loop_energy_J`` = ∫ T d(twist) over the curve without backlash (the hysteresis area
    for a closed loop, the net work into the bar otherwise). ``start_twist_nb``: as
    :func:`remove_backlash`.
    """
    nb = remove_backlash(samples, start_twist_nb)
    peaks, residual = {}, {}
    for mode in TORSION_MODES:
        seg = nb[nb[COL.mode] == mode]
        if len(seg):
            i = int(np.argmax(np.abs(seg[COL.torque].to_numpy())))
            peaks[mode] = float(seg[COL.torque].to_numpy()[i])
    for mode in UNLOADING_MODES:
        seg = nb[nb[COL.mode] == mode]
        if len(seg):
            residual[mode] = float(np.degrees(seg[COL.twist_nb].to_numpy()[-1]))
    tw = nb[COL.twist_nb].to_numpy()
    T = nb[COL.torque].to_numpy()
    loop = float(np.sum(0.5 * (T[1:] + T[:-1]) * np.diff(tw))) if len(tw) > 1 else 0.0
    return {"peak_torque_Nm": peaks, "residual_twist_deg": residual, "loop_energy_J": loop}


def curve_distance(a: pd.DataFrame, b: pd.DataFrame, points: int = 400) -> float:
    """L2 distance of two torque–twist curves over twist, relative to the peak torque.

    Each torsion/unloading mode present in both is resampled on a common twist grid
    (backlash removed) — the curves are multi-valued in twist, so they are compared mode
    by mode — and ``sqrt(mean((T_a − T_b)²)) / max|T_a|`` is returned.
    """
    na, nb = remove_backlash(a), remove_backlash(b)
    errs, npts = 0.0, 0
    for mode in sorted(set(na[COL.mode]) & set(nb[COL.mode])):
        sa, sb = na[na[COL.mode] == mode], nb[nb[COL.mode] == mode]
        if len(sa) < 2 or len(sb) < 2:
            continue
        lo = max(sa[COL.twist_nb].min(), sb[COL.twist_nb].min())
        hi = min(sa[COL.twist_nb].max(), sb[COL.twist_nb].max())
        if hi <= lo:
            continue
        grid = np.linspace(lo, hi, points)
        ta = _interp_monotone(sa, grid)
        tb = _interp_monotone(sb, grid)
        errs += float(np.sum((ta - tb) ** 2))
        npts += points
    if npts == 0:
        raise ValueError("the two curves share no torsion or unloading mode with overlapping twist")
    scale = float(np.max(np.abs(na[COL.torque].to_numpy())))
    return float(np.sqrt(errs / npts) / scale)


def _interp_monotone(seg: pd.DataFrame, grid: np.ndarray) -> np.ndarray:
    tw = seg[COL.twist_nb].to_numpy()
    T = seg[COL.torque].to_numpy()
    order = np.argsort(tw, kind="stable")
    return np.interp(grid, tw[order], T[order])
