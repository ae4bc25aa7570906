"""Spectra of the model and of a run: the free bar's natural frequencies and the corner particle's PSD.

Contract: pure functions of a :class:`~macromol.core.model.Model` or a samples DataFrame; the
report's spectrum figure and the claims check (paper Fig. 10) use the same ones.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .columns import COL

__all__ = ["corner_psd", "free_bar_frequencies", "power_band"]


def corner_psd(samples: pd.DataFrame, segments: int = 16) -> dict:
    """Welch PSD of the corner particle's acceleration (sum of the x, y and z spectra).

    The run's samples sit at control instants, with extra samples where a mode changes, so
    the series is first put on a uniform grid at the median sample interval (linear
    interpolation). Hann window, 50 % overlap, ``segments`` segments about, constant detrend.

    Returns
    -------
    dict
        ``f`` [Hz], ``psd`` [(m/s²)²/Hz], ``fs`` [Hz], ``nperseg``, ``rms`` [m/s²].
    """
    from scipy.signal import welch

    t = samples[COL.t].to_numpy(dtype=float)
    if len(t) < 16:
        raise ValueError(f"samples = {len(t)} rows is not allowed for a spectrum: at least 16")
    dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1], dt)
    fs = 1.0 / dt
    nperseg = int(2 ** math.floor(math.log2(max(len(grid) * 2 // (segments + 1), 8))))
    total = None
    rms2 = 0.0
    for comp in (COL.corner_ax, COL.corner_ay, COL.corner_az):
        a = np.interp(grid, t, samples[comp].to_numpy(dtype=float))
        f, P = welch(a, fs=fs, window="hann", nperseg=nperseg, noverlap=nperseg // 2, detrend="constant")
        total = P if total is None else total + P
        rms2 += float(np.var(a))
    return {"f": f, "psd": total, "fs": fs, "nperseg": nperseg, "rms": math.sqrt(rms2)}


def free_bar_frequencies(model) -> np.ndarray:
    """Natural frequencies [Hz] of the free bar at rest (pairs only, the six rigid-body modes dropped)."""
    K, _ = model.rest_matrices(include_contact=False)
    n3 = 3 * model.n_free
    K = K[:n3, :n3].toarray()
    minv = 1.0 / np.sqrt(model.mass_vector[:n3])
    lam = np.sort(np.linalg.eigvalsh(0.5 * (K + K.T) * minv[:, None] * minv[None, :]))
    lam = lam[lam > 1e-9 * np.max(np.abs(lam))]
    return np.sqrt(lam) / (2 * math.pi)


def power_band(f, psd, lo: float = 0.05, hi: float = 0.95) -> tuple[float, float]:
    """Frequencies [Hz] below which the fractions ``lo`` and ``hi`` of the spectrum's power lie.

    The band between them holds ``hi − lo`` of the power (the zero-frequency bin left out:
    it is the mean the Welch detrend removed); its width says how wide a spectrum is.
    """
    f = np.asarray(f, dtype=float)[1:]
    P = np.asarray(psd, dtype=float)[1:]
    c = np.cumsum(P)
    if not len(c) or c[-1] <= 0:
        return math.nan, math.nan
    c = c / c[-1]
    return float(f[np.searchsorted(c, lo)]), float(f[min(np.searchsorted(c, hi), len(f) - 1)])
