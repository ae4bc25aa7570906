"""Spectra of the model and of a run: the free bar's natural frequencies and the corner particle's PSD.

Contract: pure functions of a :class:`~macromol.core.model.Model` or a samples DataFrame; the
report's spectrum figure, the claims check (paper Fig. 10) and the stability check use the
same ones.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .columns import COL

__all__ = ["corner_psd", "free_bar_eigenvalues", "free_bar_spectrum", "free_bar_frequencies", "power_band"]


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


def free_bar_eigenvalues(model) -> np.ndarray:
    """Eigenvalues [rad²/s²] of the free bar's mass-normalised stiffness at rest, ascending.

    ``M^{-1/2} K M^{-1/2}`` with K = −∂Q/∂q of the pairs only (no grips, no contact) over the
    free particles: the linearised eq. (3) lattice. The rotor and glued layers are left out
    (a socket scene's particles are all free).

    Parameters
    ----------
    model : Model

    Returns
    -------
    numpy.ndarray
        All ``3 n_free`` eigenvalues, the six rigid-body zero modes included.
    """
    K, _ = model.rest_matrices(include_contact=False)
    n3 = 3 * model.n_free
    K = K[:n3, :n3].toarray()
    minv = 1.0 / np.sqrt(model.mass_vector[:n3])
    return np.sort(np.linalg.eigvalsh(0.5 * (K + K.T) * minv[:, None] * minv[None, :]))


def free_bar_spectrum(model) -> dict:
    """The free bar's spectrum at rest summarised: zero, negative and extreme modes, and a verdict.

    Zero modes are those with |λ| ≤ 1e-9 λ_max (:func:`free_bar_eigenvalues`).

    Parameters
    ----------
    model : Model

    Returns
    -------
    dict
        ``zero_modes``, ``extra_zero_modes`` (beyond the six rigid-body ones),
        ``negative_modes``, ``most_negative`` and ``smallest_positive`` [rad²/s²],
        ``largest`` (max |λ|) and ``verdict``: "stable" = exactly the six rigid-body zero
        modes and none negative; "marginal" = extra zero modes (mechanisms); "unstable" =
        a negative eigenvalue.
    """
    lam = free_bar_eigenvalues(model)
    top = float(np.max(np.abs(lam)))
    tol = 1e-9 * top
    zero = int(np.sum(np.abs(lam) <= tol))
    neg = lam[lam < -tol]
    pos = lam[lam > tol]
    verdict = "unstable" if len(neg) else ("marginal" if zero > 6 else "stable")
    return {"zero_modes": zero, "extra_zero_modes": max(zero - 6, 0), "negative_modes": int(len(neg)),
            "most_negative": float(neg.min()) if len(neg) else 0.0,
            "smallest_positive": float(pos.min()) if len(pos) else 0.0, "largest": top, "verdict": verdict}


def free_bar_frequencies(model) -> np.ndarray:
    """Natural frequencies [Hz] of the free bar at rest, the six rigid-body modes dropped.

    ``sqrt(λ) / 2π`` of the eigenvalues above 1e-9 λ_max (:func:`free_bar_eigenvalues`).

    Parameters
    ----------
    model : Model

    Returns
    -------
    numpy.ndarray
        Ascending frequencies [Hz].
    """
    lam = free_bar_eigenvalues(model)
    lam = lam[lam > 1e-9 * np.max(np.abs(lam))]
    return np.sqrt(lam) / (2 * math.pi)


def power_band(f, psd, lo: float = 0.05, hi: float = 0.95) -> tuple[float, float]:
    """Frequencies [Hz] below which the fractions ``lo`` and ``hi`` of the spectrum's power lie.

    The band between them holds ``hi − lo`` of the power (the zero-frequency bin left out:
    it is the mean the Welch detrend removed); its width says how wide a spectrum is.

    Parameters
    ----------
    f, psd : array_like
        A spectrum (:func:`corner_psd`'s ``f`` and ``psd``).
    lo, hi : float
        Fractions of the power.

    Returns
    -------
    (float, float)
        NaN, NaN for a spectrum without power.
    """
    f = np.asarray(f, dtype=float)[1:]
    P = np.asarray(psd, dtype=float)[1:]
    c = np.cumsum(P)
    if not len(c) or c[-1] <= 0:
        return math.nan, math.nan
    c = c / c[-1]
    return float(f[np.searchsorted(c, lo)]), float(f[min(np.searchsorted(c, hi), len(f) - 1)])
