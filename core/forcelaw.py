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

#: weights of the pair damping over the distance (:attr:`ForceLaw.damping_envelope`)
DAMPING_ENVELOPES = ("literal", "step")

__all__ = ["DAMPING_ENVELOPES", "lattice_distances", "force_roots", "shear_classes", "ForceLaw", "shear_stiffness_factor", "StaircaseLaw",
           "sawtooth", "staircase_pairs"]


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


def shear_classes(interaction_range: int):
    """Shear-carrying lattice distances below R: (d, c, lower root, upper root) in units of l.

    A class carries shear when one of its integer vectors has two non-zero components:
    ``c = max|v_i v_j| / d`` is the bond's stretch (units of l) per unit engineering shear
    strain in its most favourable plane. The bracketing unstable roots of eq. (1) are the
    edges of its basin.
    """
    R = int(interaction_range)
    d = lattice_distances(R)
    roots = force_roots(R)
    rng = np.arange(-R, R + 1)
    v = np.array(np.meshgrid(rng, rng, rng, indexing="ij")).reshape(3, -1).T
    n2 = (v**2).sum(axis=1)
    out = []
    for dist in d[:-1]:
        vs = v[n2 == int(round(dist**2))]
        cross = np.max(np.abs(np.stack([vs[:, 0] * vs[:, 1], vs[:, 1] * vs[:, 2], vs[:, 0] * vs[:, 2]])))
        if cross == 0:
            continue  # bonds along the axes only: no first-order stretch in shear
        i = int(np.argmin(np.abs(roots - dist)))
        out.append((float(dist), float(cross) / float(dist), float(roots[i - 1]), float(roots[i + 1])))
    return tuple(out)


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
    damping_envelope : {"literal", "step"}
        Weight of the pair damping f ẋ over the distance: "literal" is the paper's constant f
        inside the cutoff and 0 beyond (a jump at R·l, where the second neighbours of the
        resting lattice sit for R = 2); "step" multiplies f by the positional part's STEP
        envelope S(ξ), so that the damping falls smoothly (C¹) to 0 at the cutoff (issue 17).
    """

    spacing: float
    A0: float
    eta0: float = 0.0
    p: int = 0
    s: float = 0.75
    interaction_range: int = 2
    damping_envelope: str = "literal"
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.damping_envelope not in DAMPING_ENVELOPES:
            raise ValueError(f"force law damping_envelope = {self.damping_envelope!r} is not allowed: "
                             f"{' or '.join(DAMPING_ENVELOPES)}")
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

    def damping_coefficient(self, x):
        """Pair damping coefficient c(x) [N·s/m] of eq. (3)'s ``f ẋ`` term.

        ``literal``: f inside the cutoff, 0 at and beyond it; ``step``: f·S(x/l), the STEP
        envelope of the positional part — f up to R·s·l, C¹ down to 0 at the cutoff, so
        nothing switches at R·l.
        """
        x = np.asarray(x, dtype=float)
        if self.damping_envelope == "step":
            return self.f * self._envelope(x / self.spacing)
        return np.where(x < self.cutoff, self.f, 0.0)

    def damping_coefficient_derivative(self, x):
        """dc/dx [N·s/m²]: 0 for the literal weight (constant inside, a jump at the cutoff)."""
        x = np.asarray(x, dtype=float)
        if self.damping_envelope == "step":
            return self.f * self._envelope_derivative(x / self.spacing) / self.spacing
        return np.zeros_like(x)

    def force(self, x, xdot=0.0):
        """Pair force of eq. (3) [N]: positional part plus damping ``c(x) ẋ`` (F > 0 attraction).

        Damping acts only inside the cutoff, where the pair interacts (:meth:`damping_coefficient`).
        """
        x = np.asarray(x, dtype=float)
        return self.positional_force(x) + self.damping_coefficient(x) * np.asarray(xdot, dtype=float)

    def stiffness(self, x):
        """dF/dx of the positional force [N/m]."""
        return self.A0 * self.spacing * self.dphi(np.asarray(x, dtype=float) / self.spacing)

    def potential(self, x):
        """Pair potential U(x) [J], U' = positional force, U = 0 beyond the cutoff."""
        return self.A0 * self.spacing**3 * self.u(np.asarray(x, dtype=float) / self.spacing)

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


# =============================================================================================
# A law that yields: the staircase (Prandtl–Tomlinson) variant of eq. (3) — not in the paper
# =============================================================================================
#: Gauss–Legendre nodes and weights on [-1, 1], 4 points: exact for polynomials of degree ≤ 7.
#: Inside one piece of the staircase the force is a cubic tooth times a cubic window (degree
#: 6), so these four points give the potential exactly (to round-off), with no coefficient table.
GAUSS4_NODES = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526])
GAUSS4_WEIGHTS = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538])
#: Fraction of each half-basin over which the staircase window falls from 1 to 0 (STEP):
#: the teeth carry their full height over the inner 70 % of a basin, i.e. up to ±10 % stretch
#: of a face diagonal — past any strain the reversed-torsion schedule reaches.
STAIRCASE_RAMP = 0.3


def sawtooth(z, rise_half_width, drop_width):
    """Unit C¹ sawtooth of period 1 and its derivative (staircase law, docs/model.md).

    ``S(z) = z - n`` on the rise ``|z - n| ≤ a`` (slope 1, zero at every integer n); between two
    rises, over ``ε = 1 - 2a``, a cubic Hermite drop from ``+a`` to ``-a`` with slope 1 at both
    ends (so S is C¹ everywhere; its slope in the drop reaches ``1 - 3a/ε·…`` ≈ -13 for ε = 0.1).
    """
    a, eps = rise_half_width, drop_width
    z = np.asarray(z, dtype=float)
    zr = z - np.floor(z + 0.5)                      # ∈ [-1/2, 1/2): offset from the nearest tooth
    t = np.where(zr > a, (zr - a) / eps, (zr + 1.0 - a) / eps)
    p = a * (4 * t**3 - 6 * t**2 + 1) + eps * (2 * t**3 - 3 * t**2 + t)
    dp = (a * (12 * t**2 - 12 * t) + eps * (6 * t**2 - 6 * t + 1)) / eps
    rise = np.abs(zr) <= a
    return np.where(rise, zr, p), np.where(rise, 1.0, dp)


def _window(xi, lo, ramp_lo, ramp_hi, hi):
    """Staircase window W(ξ) and W'(ξ): 0 at the basin edges, STEP up to 1, 1 inside, STEP down."""
    up, dup = step(xi, lo, 0.0, ramp_lo, 1.0), step_derivative(xi, lo, 0.0, ramp_lo, 1.0)
    down, ddown = step(xi, ramp_hi, 1.0, hi, 0.0), step_derivative(xi, ramp_hi, 1.0, hi, 0.0)
    below = np.asarray(xi) < ramp_lo
    return np.where(below, up, down), np.where(below, dup, ddown)


@dataclass(frozen=True)
class PlasticClass:
    """One shear-carrying lattice distance of the staircase law (all in units of l)."""

    distance: float     # d: the lattice distance (a stable root of eq. 1)
    lower: float        # the unstable root below d (midpoint, paper eq. 1): basin edge
    upper: float        # the unstable root above d: basin edge
    ramp_lower: float   # window is 1 from here ...
    ramp_upper: float   # ... to here
    period: float       # ω: tooth period
    slope: float        # φ'(d) of the paper's law: the elastic bond stiffness, kept
    shear_factor: float  # c = max |v_i v_j| / d: bond stretch per unit engineering shear


@dataclass(frozen=True)
class StaircaseLaw(ForceLaw):
    """Eq. (3) with a staircase in every shear-carrying basin: a pair law that yields.

    Not the paper's law (scene ``material.law = "staircase"``; docs/model.md "A law that
    yields"). Inside the basin of each lattice distance whose bonds carry shear (R = 2: l√2 and
    l√3; R = 3 adds l√5, l√6, l√8) the paper's positional force is replaced by
    ``A0 l² · k_d ω sawtooth((ξ - d)/ω) · W(ξ)``: teeth of the paper's own stiffness
    ``k_d = φ'(d)`` that rise to a yield force and drop to the next well, a Prandtl–Tomlinson
    staircase. A bond stretched past ``a·ω`` snaps into the next well; the energy of the snap
    goes to the pair damping whatever the rate, so the loop is rate-independent. The nearest
    bond (l), 2l and 3l carry no shear (their stretch is second order in torsion) and keep the
    paper's law: the bulk response stays elastic, as a metal's does.

    The period follows the chosen yield shear stress: ``γ_y = τ_y / C44`` and ``ω = γ_y c / a``
    with ``c = max|v_i v_j|/d`` (the bond's stretch per unit shear in its most favourable
    plane), so every class reaches its yield force at the same shear strain. The law is
    conservative and positional (its potential is exact), C¹ inside each basin and C⁰ at the
    basin edges (the unstable roots, where both laws vanish).

    Parameters
    ----------
    yield_shear : float
        Shear yield stress τ_y [Pa] of the lattice (AlMg6: σ0.2/√3 ≈ 90 MPa).
    tooth_drop : float
        ε: fraction of the tooth period over which the force drops (0 < ε ≤ 0.5).
    hardening : float
        η ∈ [0, 1): the share of the bond stiffness kept as a linear spring under the teeth,
        ``φ = k_d W(ξ) [η (ξ - d) + (1 - η) ω S((ξ - d)/ω)]``: the yield force grows by
        ``η k_d`` per unit stretch past yield (linear kinematic hardening, with its Bauschinger
        effect); the elastic stiffness stays ``k_d`` and the first yield stays at ``γ_y``.
    """

    yield_shear: float = 90e6
    tooth_drop: float = 0.1
    hardening: float = 0.0

    def __post_init__(self):
        super().__post_init__()
        for name, value, ok, allowed in (
            ("yield_shear", self.yield_shear, self.yield_shear > 0, "> 0"),
            ("tooth_drop", self.tooth_drop, 0 < self.tooth_drop <= 0.5, "in (0, 0.5]"),
            ("hardening", self.hardening, 0 <= self.hardening < 1, "in [0, 1)"),
        ):
            if not ok or not math.isfinite(value):
                raise ValueError(f"force law {name} = {value!r} is not allowed: {allowed}")
        gamma = self.yield_strain
        for c in self.plastic_classes:
            teeth = (c.upper - c.ramp_upper) / c.period
            if teeth < 2:
                limit = self.yield_shear * teeth / 2
                raise ValueError(
                    f"force law yield_shear = {self.yield_shear / 1e6:g} MPa is too large for the staircase: "
                    f"the yield strain {gamma:.3g} leaves fewer than two teeth in the l·{c.distance:.4g} basin; "
                    f"allowed: yield_shear < {limit / 1e6:.3g} MPa (or a larger shear modulus)")

    # ---- the staircase's constants -------------------------------------------------------
    @property
    def rise_half_width(self) -> float:
        """a = (1 - ε)/2: a tooth rises over ±a·ω around its well."""
        return 0.5 * (1.0 - self.tooth_drop)

    @property
    def yield_strain(self) -> float:
        """γ_y = τ_y / C44: engineering shear strain at which the staircase bonds yield."""
        return self.yield_shear / self.elastic_constants()["C44"]

    @cached_property
    def plastic_classes(self) -> tuple:
        """The :class:`PlasticClass` of every shear-carrying lattice distance below R."""
        R = self.interaction_range
        base = ForceLaw(spacing=1.0, A0=1.0, p=self.p, s=self.s, interaction_range=R)
        # = yield_strain, computed on the paper's law: yield_strain asks this law's own elastic
        # constants, whose stiffness needs these classes
        gamma = self.yield_shear / (self.A0 * shear_stiffness_factor(R, self.p, self.s))
        a = self.rise_half_width
        out = []
        for dist, c, lo, hi in shear_classes(R):
            out.append(PlasticClass(
                distance=float(dist), lower=lo, upper=hi,
                ramp_lower=lo + STAIRCASE_RAMP * (dist - lo), ramp_upper=hi - STAIRCASE_RAMP * (hi - dist),
                period=gamma * c / a, slope=float(base.dphi(dist)), shear_factor=c))
        return tuple(out)

    def _class_force(self, c: PlasticClass, xi):
        S, dS = sawtooth((xi - c.distance) / c.period, self.rise_half_width, self.tooth_drop)
        W, dW = _window(xi, c.lower, c.ramp_lower, c.ramp_upper, c.upper)
        h = self.hardening
        g = h * (xi - c.distance) + (1.0 - h) * c.period * S  # linear (kinematic) hardening + teeth
        dg = h + (1.0 - h) * dS
        return c.slope * g * W, c.slope * (dg * W + g * dW)

    @cached_property
    def breakpoints(self) -> tuple:
        """Per class: (sorted breakpoints b_i in ξ, J(b_i) = ∫_{b_i}^{upper} φ) — the exact potential's table."""
        out = []
        a = self.rise_half_width
        for c in self.plastic_classes:
            n_lo = math.floor((c.lower - c.distance) / c.period) - 1
            n_hi = math.ceil((c.upper - c.distance) / c.period) + 1
            n = np.arange(n_lo, n_hi + 1)
            teeth = c.distance + c.period * np.concatenate([n - a, n + a])
            b = np.concatenate([[c.lower, c.ramp_lower, c.ramp_upper, c.upper],
                                teeth[(teeth > c.lower) & (teeth < c.upper)]])
            b = np.unique(b)
            seg = np.array([self._gauss(c, b[i], b[i + 1]) for i in range(len(b) - 1)])
            J = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
            out.append((b, J))
        return tuple(out)

    def _gauss(self, c, x0, x1):
        """∫_{x0}^{x1} φ over one piece (exact: the piece is a polynomial of degree ≤ 6)."""
        x0, x1 = np.asarray(x0, float), np.asarray(x1, float)
        half = 0.5 * (x1 - x0)
        pts = 0.5 * (x0 + x1)[..., None] + half[..., None] * GAUSS4_NODES
        f, _ = self._class_force(c, pts)
        return half * (f @ GAUSS4_WEIGHTS)

    @cached_property
    def _offsets(self):
        # Δ_k = ∫_basin (φ_paper - φ_staircase): what the potential below basin k gains
        base_u = super().u
        deltas, tops = [], []
        for c, (b, J) in zip(self.plastic_classes, self.breakpoints):
            deltas.append(float(base_u(c.upper) - base_u(c.lower)) - float(J[0]))
        for k, c in enumerate(self.plastic_classes):
            tops.append(float(base_u(c.upper)) + sum(deltas[k + 1:]))
        return np.array(deltas), np.array(tops)

    # ---- the law ------------------------------------------------------------------------
    # ``plastic`` (bool or array broadcast against ξ) says which pairs are staircase bonds: a
    # pair whose rest vector lies in one cross-section layer (no x component) keeps the paper's
    # law (:func:`staircase_pairs`, docs/model.md); True by default (the law on its own).
    def _replace_in_basins(self, xi, paper, which, plastic):
        # the paper's value outside the staircase basins (and for in-layer pairs), the staircase's inside
        xi = np.asarray(xi, dtype=float)
        out = np.asarray(paper(xi), dtype=float)
        for c in self.plastic_classes:
            value = self._class_force(c, xi)[which]
            out = np.where((xi > c.lower) & (xi < c.upper) & plastic, value, out)
        return out

    def phi(self, xi, plastic=True):
        """φ(ξ): eq. (3) outside the shear-carrying basins, the staircase inside them."""
        return self._replace_in_basins(xi, super().phi, 0, plastic)

    def dphi(self, xi, plastic=True):
        """dφ/dξ."""
        return self._replace_in_basins(xi, super().dphi, 1, plastic)

    def positional_force(self, x, plastic=True):
        return self.force_scale * self.phi(np.asarray(x, dtype=float) / self.spacing, plastic)

    def stiffness(self, x, plastic=True):
        return self.A0 * self.spacing * self.dphi(np.asarray(x, dtype=float) / self.spacing, plastic)

    def potential(self, x, plastic=True):
        return self.A0 * self.spacing**3 * self.u(np.asarray(x, dtype=float) / self.spacing, plastic)

    def u(self, xi, plastic=True):
        """Exact potential: ``u = -∫_ξ^R φ`` (the paper's pieces shifted by the basins above ξ)."""
        xi = np.asarray(xi, dtype=float)
        paper = np.asarray(super().u(xi), dtype=float)
        out = paper
        deltas, tops = self._offsets
        for k, c in enumerate(self.plastic_classes):
            out = out + np.where(xi <= c.lower, deltas[k], 0.0)
        for k, (c, (b, J)) in enumerate(zip(self.plastic_classes, self.breakpoints)):
            inside = (xi > c.lower) & (xi < c.upper)
            if np.any(inside):
                xin = np.clip(xi, c.lower, c.upper)
                i = np.clip(np.searchsorted(b, xin, side="right") - 1, 0, len(b) - 2)
                Jx = J[i + 1] + self._gauss(c, xin, b[i + 1])
                out = np.where(inside, tops[k] - Jx, out)
        return np.where(plastic, out, paper)


def staircase_pairs(rest_positions, pairs, spacing) -> np.ndarray:
    """Which pairs are staircase bonds: those whose rest vector has an x component.

    Torsion about x shears the xy and xz planes only; the bonds inside one cross-section layer
    (rest vector ⊥ x) hold the section's shape against the grips' corner loads and keep the
    paper's law (docs/model.md "A law that yields": with them plastic, the gripped end layer
    sheared into a rhombus and turned inside its socket at ~16° on the 63 lattice).
    """
    p = np.asarray(rest_positions)
    pairs = np.asarray(pairs)
    return np.abs(p[pairs[:, 0], 0] - p[pairs[:, 1], 0]) > 0.5 * spacing
