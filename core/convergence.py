"""Observed orders of convergence and Richardson's limit, from a measured sequence.

Contract: pure functions of (knob or spacing, value) sequences. The run checks report the
slope of error against their knob between neighbouring rungs (:func:`pairwise_orders`);
the convergence-in-space figures, the claims and the yielding-law checks use the
three-point order for any refinement ratios (:func:`observed_order_nonuniform`) and its
limit (:func:`richardson`).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["pairwise_orders", "observed_order_nonuniform", "richardson"]


def pairwise_orders(knobs, errors) -> list:
    """Slopes ``log(e_i/e_{i+1}) / log(k_i/k_{i+1})`` of error against the knob.

    Parameters
    ----------
    knobs, errors : sequence of float
        The ladder (a step, a tolerance) and the error measured at each rung.

    Returns
    -------
    list of float
        One slope per neighbouring pair (``len(knobs) - 1``); NaN where an error is not
        positive or two knobs are equal.
    """
    out = []
    for (k0, e0), (k1, e1) in zip(zip(knobs, errors), zip(knobs[1:], errors[1:])):
        out.append(math.log(e0 / e1) / math.log(k0 / k1) if e0 > 0 and e1 > 0 and k0 != k1 else float("nan"))
    return out


def observed_order_nonuniform(h, f) -> float:
    """Observed order p of ``f(h) = f0 + c·h^p`` from the last three (h, f) points, any refinement ratios.

    Solves (f1 − f2)/(f2 − f3) = (h1^p − h2^p)/(h2^p − h3^p) for p (h1 > h2 > h3).

    Parameters
    ----------
    h, f : sequence of float
        Spacings (coarse → fine) and the values measured at them.

    Returns
    -------
    float
        p; NaN with fewer than three points, a non-finite value among the last three, when
        the differences change sign (no asymptotic range) or no root lies in [0.05, 12].
    """
    from scipy.optimize import brentq

    h = np.asarray(h, dtype=float)
    f = np.asarray(f, dtype=float)
    if len(h) < 3 or not np.all(np.isfinite(f[-3:])):
        return math.nan
    (h1, h2, h3), (f1, f2, f3) = h[-3:], f[-3:]
    d1, d2 = f1 - f2, f2 - f3
    if d2 == 0 or d1 / d2 <= 0:
        return math.nan
    target = d1 / d2

    def g(p):
        return (h1 ** p - h2 ** p) / (h2 ** p - h3 ** p) - target

    try:
        return float(brentq(g, 0.05, 12.0))
    except ValueError:
        return math.nan


def richardson(h, v) -> tuple[float, float]:
    """Observed order p and limit v∞ of ``v = v∞ + C h^p`` through the last three (h, v) points.

    p is :func:`observed_order_nonuniform`'s; ``C = (v1 − v2)/(h1^p − h2^p)`` and
    ``v∞ = v2 − C h2^p`` (h1 > h2 the two finest spacings).

    Parameters
    ----------
    h, v : sequence of float
        Spacings (coarse → fine) and the values measured at them.

    Returns
    -------
    (float, float)
        p and v∞; both NaN where p is.
    """
    p = observed_order_nonuniform(h, v)
    if math.isnan(p):
        return float("nan"), float("nan")
    h1, h2 = float(h[-2]), float(h[-1])
    v1, v2 = float(v[-2]), float(v[-1])
    C = (v1 - v2) / (h1 ** p - h2 ** p)
    return float(p), float(v2 - C * h2 ** p)
