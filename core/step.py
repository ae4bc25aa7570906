"""Adams STEP smoothing function and the paper's cubic form of it (eq. 4).

STEP is C¹ but not C²: its second derivative jumps at both ends. That jump is exposed
(:func:`step_second_derivative_jump`) because high-order integrators feel it.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "step",
    "step_derivative",
    "step_second_derivative",
    "step_second_derivative_jump",
    "eq4_coefficients",
    "eq4_polynomial",
]


def _delta(x, x0, x1):
    return np.clip((np.asarray(x, dtype=float) - x0) / (x1 - x0), 0.0, 1.0)


def step(x, x0, h0, x1, h1):
    """Adams STEP(x, x0, h0, x1, h1) — the envelope ``step(...)`` of paper eq. (3).

    ``h0`` for x ≤ x0, ``h1`` for x ≥ x1 and the cubic
    ``h0 + (h1 - h0) Δ² (3 - 2Δ)``, ``Δ = (x - x0)/(x1 - x0)``, in between.
    """
    d = _delta(x, x0, x1)
    return h0 + (h1 - h0) * d * d * (3.0 - 2.0 * d)


def step_derivative(x, x0, h0, x1, h1):
    """dSTEP/dx (continuous: zero at both ends)."""
    d = _delta(x, x0, x1)
    return (h1 - h0) * 6.0 * d * (1.0 - d) / (x1 - x0)


def step_second_derivative(x, x0, h0, x1, h1):
    """d²STEP/dx²: ``6 (h1-h0)(1 - 2Δ)/(x1-x0)²`` strictly inside, zero outside."""
    x = np.asarray(x, dtype=float)
    d = (x - x0) / (x1 - x0)
    inside = (d > 0.0) & (d < 1.0)
    return np.where(inside, (h1 - h0) * 6.0 * (1.0 - 2.0 * d) / (x1 - x0) ** 2, 0.0)


def step_second_derivative_jump(x0, h0, x1, h1):
    """Jumps of d²STEP/dx² at x0 and at x1.

    Returns ``(jump_at_x0, jump_at_x1)`` = (S''(x0⁺) − S''(x0⁻), S''(x1⁺) − S''(x1⁻)); both
    equal ``6 (h1 − h0)/(x1 − x0)²`` (at x0 it goes 0 → +a, at x1 it goes −a → 0).
    """
    a = 6.0 * (h1 - h0) / (x1 - x0) ** 2
    return a, a


def eq4_coefficients(s: float, l: float):
    """Coefficients (a, b, c, d) of the paper's eq. (4) cubic ``y = a x³ + b x² + c x + d``.

    ``B = -(s-1)³/2, a = 1/(B l³), b = -3(1+s)/(2 B l²), c = 3 s/(B l), d = (1-3s)/(2B)``.
    As printed, this cubic runs from 1 at x = s·l to 0 at x = l: it is STEP(x, s l, 1, l, 0).
    It reproduces the envelope STEP(x, 2 s l, 1, 2 l, 0) of eq. (3) only when its ``l`` is
    read as the cutoff 2l (see DESIGN §2 and the tests).
    """
    if not 0.5 < s < 1.0:
        raise ValueError(f"s = {s!r} is outside the allowed range: open interval (0.5, 1)")
    B = -((s - 1.0) ** 3) / 2.0
    a = 1.0 / (B * l**3)
    b = -3.0 * (1.0 + s) / (2.0 * B * l**2)
    c = 3.0 * s / (B * l)
    d = (1.0 - 3.0 * s) / (2.0 * B)
    return a, b, c, d


def eq4_polynomial(x, s: float, l: float):
    """The paper's eq. (4) cubic evaluated at x (no clipping: valid on [s l, l])."""
    a, b, c, d = eq4_coefficients(s, l)
    x = np.asarray(x, dtype=float)
    return ((a * x + b) * x + c) * x + d
