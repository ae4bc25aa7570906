"""The macro-molecule pair force characteristic (paper eqs. 1 and 3) and its exact potential.

Contract: :class:`ForceLaw` evaluates, vectorised over numpy arrays, the positional force
``A (x-a1)^p Π(x-a_i) STEP(x, R s l, 1, R l, 0)`` (F > 0 is attraction), its derivative,
its exact antiderivative (a piecewise polynomial) and the pair damping ``f ẋ``.
Material constants are lattice-independent (A0 [Pa], eta0 [Pa·s]); the raw per-lattice
A and f of eq. (3) are derived from them (DESIGN §2).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.polynomial import Polynomial

from .step import step, step_derivative

__all__ = ["lattice_distances", "force_roots", "ForceLaw", "shear_stiffness_factor"]


def _is_sum_of_three_squares(n: int) -> bool:
    # Legendre: n is a sum of three squares unless n = 4^a (8b + 7).
    while n > 0 and n % 4 == 0:
        n //= 4
    return n % 8 != 7


def lattice_distances(interaction_range: int) -> np.ndarray:
    """Distinct distances (units of l) between nodes of a cubic lattice up to ``R`` (paper §roots).

    ``l·√k`` for every k = i² + j² + k² ≤ R²: R = 2 → 1, √2, √3, 2; R = 3 adds √5, √6, √8, 3
    (√7 is no lattice distance).
    """
    R = int(interaction_range)
    if R < 1:
        raise ValueError(f"interaction range = {interaction_range!r}; allowed: an integer ≥ 1")
    ks = [k for k in range(1, R * R + 1) if _is_sum_of_three_squares(k)]
    return np.sqrt(np.array(ks, dtype=float))


def force_roots(interaction_range: int) -> np.ndarray:
    """Roots a_i/l of the force characteristic for range R (paper eq. 1, generalised).

    The lattice distances plus the midpoint between each two neighbours, so that the
    stiffness alternates in sign and is positive at every lattice distance. R = 2 gives the
    seven roots of eq. (1); R = 3 the 15-root medium-range scheme.
    """
    d = lattice_distances(interaction_range)
    mids = 0.5 * (d[:-1] + d[1:])
    return np.sort(np.concatenate([d, mids]))


def shear_stiffness_factor(interaction_range: int, p: int, s: float) -> float:
    """Dimensionless C44/A0 of the cubic lattice: ``Σ_half φ'(|n|)|n|² n_x² n_y²``.

    From the central-force cubic-lattice elastic constants ``C_ijkl = l⁻³ Σ_half k_b |d|² n_i n_j n_k n_l``
    with ``k_b = A0 l φ'(|d|/l)``; the l-dependence cancels (DESIGN §2, lattice-independent constants).
    """
    law = ForceLaw(spacing=1.0, A0=1.0, eta0=0.0, p=p, s=s, interaction_range=interaction_range)
    return law.elastic_constants()["C44"]


@dataclass(frozen=True)
class ForceLaw:
    """Pair force characteristic of paper eq. (3), written as ``F = A0 l² φ(x/l) + f ẋ``.

    Parameters
    ----------
    spacing : float
        Lattice spacing l [m].
    A0 : float
        Lattice-independent force factor [Pa]; the raw A of eq. (3) is ``A0 l^-(p+5)``.
    eta0 : float
        Lattice-independent damping [Pa·s]; the raw f of eq. (3) is ``eta0·l`` [N·s/m].
    p : int
        Envelope growth-rate factor (integer ≥ 0).
    s : float
        Envelope decrease-rate factor, in (0.5, 1).
    interaction_range : int
        R: the cutoff is R·l (2 short range, 3 medium range).
    """

    spacing: float
    A0: float
    eta0: float = 0.0
    p: int = 0
    s: float = 0.75
    interaction_range: int = 2
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        checks = [
            ("spacing", self.spacing, self.spacing > 0, "> 0"),
            ("A0", self.A0, self.A0 > 0, "> 0"),
            ("eta0", self.eta0, self.eta0 >= 0, "≥ 0"),
            ("p", self.p, isinstance(self.p, (int, np.integer)) and not isinstance(self.p, bool) and self.p >= 0, "an integer ≥ 0"),
            ("s", self.s, 0.5 < self.s < 1.0, "open interval (0.5, 1)"),
            ("interaction_range", self.interaction_range, self.interaction_range in (2, 3), "2 or 3"),
        ]
        for name, value, ok, allowed in checks:
            if not ok or (isinstance(value, float) and not math.isfinite(value)):
                raise ValueError(f"force law {name} = {value!r} is not allowed: {allowed}")

    # ---- derived constants -------------------------------------------------------------
    @property
    def unit_roots(self) -> np.ndarray:
        """Roots a_i / l (dimensionless)."""
        return force_roots(self.interaction_range)

    @property
    def roots(self) -> np.ndarray:
        """Roots a_i [m] of eq. (1)."""
        return self.unit_roots * self.spacing

    @property
    def cutoff(self) -> float:
        """R·l [m]: no interaction at or beyond it."""
        return self.interaction_range * self.spacing

    @property
    def envelope_start(self) -> float:
        """R·s·l [m], where the STEP envelope starts to fall from 1."""
        return self.interaction_range * self.s * self.spacing

    @property
    def A(self) -> float:
        """Raw force factor A of eq. (3) for this lattice [N/m^(7+p)]."""
        return self.A0 * self.spacing ** (-(self.p + 5))

    @property
    def f(self) -> float:
        """Raw damping factor f of eq. (3) for this lattice [N·s/m]."""
        return self.eta0 * self.spacing

    @property
    def force_scale(self) -> float:
        """A0·l² [N]: the unit of force of φ."""
        return self.A0 * self.spacing**2

    @property
    def nearest_bond_attracts_in_compression(self) -> bool:
        """True when a compressed nearest pair (ξ < 1) attracts: odd p (paper eq. 3).

        Near ξ = 1, eq. (3) is ``φ ≈ c (ξ − 1)^(p+1)`` with c = Π_{i≥2}(1 − α_i) S(1) ≠ 0 (the
        first root a1 = l counted p + 1 times). With p odd the power is even: φ has the sign
        of the stretched side (attraction) on both sides of l, so a nearest bond pushed
        shorter is pulled shorter still and the lattice collapses in compression.
        """
        return self.p % 2 == 1

    # ---- dimensionless law φ(ξ) ------------------------------------------------------
    def _all_roots(self) -> np.ndarray:
        # (ξ-1)^p Π(ξ-α_i): the first root repeated p more times.
        return np.concatenate([np.ones(self.p), self.unit_roots])

    def _envelope(self, xi):
        R = self.interaction_range
        return step(xi, R * self.s, 1.0, R, 0.0)

    def _envelope_derivative(self, xi):
        R = self.interaction_range
        return step_derivative(xi, R * self.s, 1.0, R, 0.0)

    def _poly_and_derivative(self, xi):
        diffs = np.asarray(xi, dtype=float)[..., None] - self._all_roots()
        poly = np.prod(diffs, axis=-1)
        n = diffs.shape[-1]
        dpoly = np.zeros_like(poly)
        for i in range(n):
            dpoly = dpoly + np.prod(np.delete(diffs, i, axis=-1), axis=-1)
        return poly, dpoly

    def phi(self, xi):
        """Dimensionless positional force φ(ξ) = (ξ-1)^p Π(ξ-α_i) S(ξ), zero for ξ ≥ R (eq. 3)."""
        poly, _ = self._poly_and_derivative(xi)
        return poly * self._envelope(xi)

    def dphi(self, xi):
        """dφ/dξ."""
        poly, dpoly = self._poly_and_derivative(xi)
        return dpoly * self._envelope(xi) + poly * self._envelope_derivative(xi)

    @cached_property
    def _potential_pieces(self):
        # Exact antiderivative, piecewise: u(ξ) = -∫_ξ^R φ. Polynomials in t = ξ - c keep
        # the monomial coefficients small (roots cluster in [1, R]).
        R, xs = float(self.interaction_range), self.interaction_range * self.s
        c = 0.5 * (1.0 + R)
        P = Polynomial.fromroots(self._all_roots() - c)
        # STEP(ξ, xs, 1, R, 0) on [xs, R] as a polynomial in t.
        w = R - xs
        delta = Polynomial([(c - xs) / w, 1.0 / w])
        S = 1.0 - delta**2 * (3.0 - 2.0 * delta)
        outer = (P * S).integ()  # antiderivative on [xs, R]
        inner = P.integ()  # antiderivative on ξ < xs
        tR, ts = R - c, xs - c
        u_outer = outer - outer(tR)  # u = -∫_ξ^R φ = F(ξ) - F(R)
        u_inner = inner - inner(ts) + u_outer(ts)
        return c, xs, R, u_inner, u_outer

    def u(self, xi):
        """Dimensionless pair potential u(ξ) with du/dξ = φ and u(ξ ≥ R) = 0 (antiderivative of eq. 3)."""
        c, xs, R, u_inner, u_outer = self._potential_pieces
        xi = np.asarray(xi, dtype=float)
        t = xi - c
        return np.where(xi < xs, u_inner(t), np.where(xi < R, u_outer(t), 0.0))

    # ---- physical law ------------------------------------------------------------------
    def positional_force(self, x):
        """Positional component of eq. (3) [N], F > 0 attraction."""
        return self.force_scale * self.phi(np.asarray(x, dtype=float) / self.spacing)

    def force(self, x, xdot=0.0):
        """Pair force of eq. (3) [N]: positional part plus damping ``f ẋ`` (F > 0 attraction).

        Damping acts only inside the cutoff, where the pair interacts.
        """
        x = np.asarray(x, dtype=float)
        inside = x < self.cutoff
        return self.positional_force(x) + np.where(inside, self.f * np.asarray(xdot, dtype=float), 0.0)

    def stiffness(self, x):
        """dF/dx of the positional force [N/m]."""
        return self.A0 * self.spacing * self.dphi(np.asarray(x, dtype=float) / self.spacing)

    def potential(self, x):
        """Pair potential U(x) [J], U' = positional force, U = 0 beyond the cutoff."""
        return self.A0 * self.spacing**3 * self.u(np.asarray(x, dtype=float) / self.spacing)

    def damping_coefficient(self, x):
        """f where the pair interacts (x < cutoff), else 0 [N·s/m]."""
        return np.where(np.asarray(x, dtype=float) < self.cutoff, self.f, 0.0)

    # ---- lattice elastic constants ---------------------------------------------------------
    def elastic_constants(self) -> dict:
        """C11, C12, C44 [Pa] of the infinite cubic lattice with these central pair stiffnesses.

        ``C_ijkl = l⁻³ Σ_half k(|d|) |d|² n_i n_j n_k n_l`` over lattice vectors within the
        cutoff (no pre-stress: every lattice distance is a root). For R = 2 this is
        ``C11 = (k1 + 2k2 + 4k3/3)/l``, ``C12 = C44 = (k2 + 4k3/3)/l`` (DESIGN §2).
        """
        R = self.interaction_range
        rng = np.arange(-R, R + 1)
        v = np.array(np.meshgrid(rng, rng, rng, indexing="ij")).reshape(3, -1).T.astype(float)
        n2 = (v**2).sum(axis=1)
        keep = (n2 > 0) & (n2 < R * R + 1e-9)
        v = v[keep]
        d = np.sqrt(n2[keep])
        k = self.stiffness(d * self.spacing)  # N/m
        n = v / d[:, None]
        # full sum over all neighbours counts each bond twice → factor 1/2
        w = 0.5 * k * (d * self.spacing) ** 2 / self.spacing**3
        C11 = float(np.sum(w * n[:, 0] ** 4))
        C12 = float(np.sum(w * n[:, 0] ** 2 * n[:, 1] ** 2))
        return {"C11": C11, "C12": C12, "C44": C12}
