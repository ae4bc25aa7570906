"""A pair law that yields by a rate-independent slider in every shear-carrying bond (issue 16 §3).

Not the paper's law (scene ``material.law = "slider"``; docs/model.md "A law that yields").
The paper's eq. (3) acts between every two particles as before; in addition each *bond* — a
pair that is, at rest, a lattice distance whose bonds carry shear (R = 2: l√2 and l√3; R = 3
adds l√5, l√6, l√8) with a component along the bar's axis — carries a plastic elongation λ
(its rest length moves by λ·l). Its force is

    F_bond = A0 l² [η φ(ξ) + (1 − η) φ(ξ − λ)]          (eq. 3 with a shifted rest length)

with ξ = x/l and φ the paper's characteristic, so the rest lattice, its stability and its
elastic constants are the paper's (λ = 0 at rest). λ evolves by a smooth, rate-independent
flow rule of the Bouc–Wen type on the bond's elastic stretch e = ξ − d − λ (d the bond's
lattice distance, e_y its yield stretch):

    λ̇ = ξ̇ |e / e_y|ⁿ   when ξ̇ e > 0 (loading),   0 otherwise (elastic unloading).

At |e| = e_y the slip rate equals the stretch rate: the bond's force stops growing (perfect
plasticity for η = 0; linear kinematic hardening of η·k_d per unit stretch for η > 0). The
rule is homogeneous of degree one in the velocities, so no rate enters: the loop is the same
at any loading rate (apart from inertia and the pair damping). n sets the sharpness of the
elastic–plastic transition (the slope is (1 − (e/e_y)ⁿ) of the elastic one on loading).

Energy: the stored energy is ``A0 l³ [η u(ξ) + (1 − η) u(ξ − λ)]`` (u the exact potential of
eq. 3); the slip dissipates ``(1 − η) A0 l² φ(ξ − λ) λ̇ l ≥ 0`` (φ(d + e) has the sign of e in
the basin of d, and λ̇ has it too), so the ledger closes with it as a separate term (it is
added to the pair dissipation, ``D_pair``).

The yield stretch of each class follows the chosen yield shear stress as in the staircase
law: ``γ_y = τ_y / C44`` and ``e_y = γ_y c`` with ``c = max|v_i v_j| / d`` (the bond's stretch
per unit engineering shear in its most favourable plane), so every class yields at γ_y.

Time-stepping back ends integrate λ over a step with the implicit midpoint rule, eliminated
bond by bond (:func:`slip_update`: one monotone scalar equation, and its consistent tangent
dλ₁/dξ₁); ODE back ends carry λ as part of the state (:func:`slip_rate`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .forcelaw import ForceLaw, shear_classes, shear_stiffness_factor

__all__ = ["SliderLaw", "SlipBonds", "shear_classes", "slider_bonds", "slip_rate", "slip_update", "bond_slip_terms",
           "slip_jacobian"]

#: default sharpness n of the elastic–plastic transition: the loading slope is 1 − (e/e_y)ⁿ of
#: the elastic one, so at half the yield stretch the bond has lost 0.4 % of its stiffness
DEFAULT_SLIP_EXPONENT = 8.0


@dataclass(frozen=True)
class SliderLaw(ForceLaw):
    """Eq. (3) between all pairs, plus a rate-independent slider in every shear-carrying bond.

    Parameters (beyond :class:`~macromol.core.forcelaw.ForceLaw`'s)
    ----------
    yield_shear : float
        Shear yield stress τ_y [Pa] of the lattice (AlMg6: σ0.2/√3 ≈ 90 MPa).
    hardening : float
        η ∈ [0, 1): the share of each bond kept elastic (the paper's law at the true length),
        in parallel with the slider; linear kinematic hardening of η k_d per unit stretch.
    slip_exponent : float
        n ≥ 2: sharpness of the elastic–plastic transition of the flow rule.
    """

    yield_shear: float = 90e6
    hardening: float = 0.0
    slip_exponent: float = DEFAULT_SLIP_EXPONENT

    def __post_init__(self):
        super().__post_init__()
        for name, value, ok, allowed in (
            ("yield_shear", self.yield_shear, self.yield_shear > 0, "> 0"),
            ("hardening", self.hardening, 0 <= self.hardening < 1, "in [0, 1)"),
            ("slip_exponent", self.slip_exponent, self.slip_exponent >= 2, "≥ 2"),
        ):
            if not ok or not math.isfinite(value):
                raise ValueError(f"force law {name} = {value!r} is not allowed: {allowed}")
        for d, c, lo, hi in shear_classes(self.interaction_range):
            # the elastic stretch saturates at e_y: it must stay well inside the basin of d
            room = 0.25 * min(d - lo, hi - d)
            if self.yield_strain * c > room:
                limit = self.yield_shear * room / (self.yield_strain * c)
                raise ValueError(
                    f"force law yield_shear = {self.yield_shear / 1e6:g} MPa is too large for the slider: the yield "
                    f"stretch of the l·{d:.4g} bonds would reach a quarter of their basin; allowed: yield_shear < "
                    f"{limit / 1e6:.3g} MPa (or a larger shear modulus)")

    @property
    def yield_strain(self) -> float:
        """γ_y = τ_y / C44: engineering shear strain at which the slider bonds yield."""
        return self.yield_shear / (self.A0 * shear_stiffness_factor(self.interaction_range, self.p, self.s))

    def class_yield_stretch(self) -> dict:
        """{d: e_y} in units of l for every shear-carrying lattice distance d."""
        g = self.yield_strain
        return {d: g * c for d, c, _, _ in shear_classes(self.interaction_range)}


@dataclass(frozen=True)
class SlipBonds:
    """The slider bonds of a model: particle pairs, their lattice distance d and yield stretch e_y (units of l)."""

    pairs: np.ndarray        # (B, 2) int64
    distance: np.ndarray     # (B,) d
    yield_stretch: np.ndarray  # (B,) e_y
    exponent: float
    hardening: float

    def __len__(self) -> int:
        return len(self.pairs)


def slider_bonds(law, rest_positions, spacing) -> SlipBonds | None:
    """The :class:`SlipBonds` of a lattice under ``law`` (None unless it is a :class:`SliderLaw`).

    Every pair at a shear-carrying lattice distance whose rest vector has an x component:
    torsion about x shears the xy and xz planes only; the bonds inside one cross-section
    layer hold the section's shape against the grips' corner loads and stay elastic (as in
    the staircase law, docs/model.md).
    """
    if not isinstance(law, SliderLaw):
        return None
    from .lattice import pair_candidates

    p = np.asarray(rest_positions, dtype=float)
    classes = law.class_yield_stretch()
    dmax = max(classes)
    pairs = pair_candidates(p, (dmax + 0.01) * spacing)
    xi = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1) / spacing
    along_x = np.abs(p[pairs[:, 0], 0] - p[pairs[:, 1], 0]) > 0.5 * spacing
    dist = np.full(len(pairs), np.nan)
    ey = np.full(len(pairs), np.nan)
    for d, e in classes.items():
        hit = np.abs(xi - d) < 1e-6 * d
        dist[hit], ey[hit] = d, e
    keep = along_x & np.isfinite(dist)
    return SlipBonds(np.ascontiguousarray(pairs[keep], dtype=np.int64), dist[keep], ey[keep],
                     float(law.slip_exponent), float(law.hardening))


# ---- the flow rule -------------------------------------------------------------------------
def slip_rate(xi, xi_dot, lam, bonds: SlipBonds):
    """λ̇ of every bond (units of l per second): ``ξ̇ |e/e_y|ⁿ`` where ξ̇ e > 0, else 0 (module docstring)."""
    e = np.asarray(xi) - bonds.distance - np.asarray(lam)
    loading = np.asarray(xi_dot) * e > 0.0
    return np.where(loading, xi_dot * np.abs(e / bonds.yield_stretch) ** bonds.exponent, 0.0)


def slip_update(xi0, lam0, xi1, bonds: SlipBonds, iterations: int = 60):
    """λ₁ over one step by the implicit midpoint rule, and its consistent tangent dλ₁/dξ₁.

    ``λ₁ − λ₀ = Δ |ē/e_y|ⁿ`` when Δ ē > 0 (else λ₁ = λ₀), with Δ = ξ₁ − ξ₀ and the midpoint
    elastic stretch ē = (ξ₀ + ξ₁)/2 − d − (λ₀ + λ₁)/2. The equation is monotone in λ₁ and its
    root lies between λ₀ and λ₀ + 2ē(λ₀): safeguarded Newton (bisection where a Newton step
    leaves the bracket).
    """
    xi0, lam0, xi1 = (np.asarray(a, dtype=float) for a in (xi0, lam0, xi1))
    n, ey, d = bonds.exponent, bonds.yield_stretch, bonds.distance
    delta = xi1 - xi0
    e0 = 0.5 * (xi0 + xi1) - d - lam0
    active = delta * e0 > 0.0
    lo = np.where(active, np.minimum(lam0, lam0 + 2 * e0), lam0)
    hi = np.where(active, np.maximum(lam0, lam0 + 2 * e0), lam0)
    lam = lam0.copy()
    for _ in range(iterations):
        e = 0.5 * (xi0 + xi1) - d - 0.5 * (lam0 + lam)
        on = active & (delta * e > 0)
        g = lam - lam0 - np.where(on, delta * np.abs(e / ey) ** n, 0.0)
        dg = 1.0 + np.where(on, 0.5 * n * np.abs(delta) * np.abs(e) ** (n - 1) / ey**n, 0.0)
        lo = np.where(g < 0, lam, lo)
        hi = np.where(g > 0, lam, hi)
        new = lam - g / dg
        new = np.where((new > lo) & (new < hi), new, 0.5 * (lo + hi))
        if np.all(np.abs(new - lam) <= 1e-15 * np.maximum(1.0, np.abs(lam))):
            lam = new
            break
        lam = new
    e = 0.5 * (xi0 + xi1) - d - 0.5 * (lam0 + lam)
    on = active & (delta * e > 0)
    phi_e = np.where(on, n * np.abs(delta) * np.abs(e) ** (n - 1) / ey**n, 0.0)
    phi_d = np.where(on, np.abs(e / ey) ** n, 0.0)
    return lam, (phi_d + 0.5 * phi_e) / (1.0 + 0.5 * phi_e)


def bond_slip_terms(law: ForceLaw, xi, xi_dot, lam, bonds: SlipBonds, dlam_dxi=None):
    """What the sliders add to the pairs of eq. (3) (which already hold A0 l² φ(ξ) for every pair).

    Returns a dict of per-bond arrays: ``force`` ΔF = (1 − η) A0 l² [φ(ξ − λ) − φ(ξ)] (F > 0
    attraction, along the line of centres), ``stiffness`` dΔF/dx (with the step's tangent
    dλ/dξ when given, else at fixed λ), ``energy`` (1 − η) A0 l³ [u(ξ − λ) − u(ξ)],
    ``dissipation`` (1 − η) A0 l² φ(ξ − λ) λ̇ l, and ``rate`` λ̇ (units of l per second).
    """
    eta = bonds.hardening
    xe = np.asarray(xi, dtype=float) - np.asarray(lam, dtype=float)
    w = 1.0 - eta
    fs = law.force_scale
    ks = law.A0 * law.spacing
    rate = slip_rate(xi, xi_dot, lam, bonds)
    tangent = 0.0 if dlam_dxi is None else np.asarray(dlam_dxi)
    return {
        "force": w * fs * (law.phi(xe) - law.phi(xi)),
        "stiffness": w * ks * (law.dphi(xe) * (1.0 - tangent) - law.dphi(xi)),
        "energy": w * law.A0 * law.spacing**3 * (law.u(xe) - law.u(xi)),
        "dissipation": w * fs * law.phi(xe) * rate * law.spacing,
        "rate": rate,
    }


def slip_jacobian(law: ForceLaw, bonds: SlipBonds, pos, vel, slot, ndof: int, lam):
    """The blocks the bonds' λ adds to a first-order Jacobian (ODE back ends), as CSR matrices.

    ``dQ_dlam`` (ndof × B): ∂Q/∂λ of the generalised forces; ``drate_dq``, ``drate_dv``
    (B × ndof) and ``drate_dlam`` (B × B, diagonal): the derivatives of λ̇ (:func:`slip_rate`).
    ``pos``, ``vel`` are every particle's position and velocity; ``slot`` maps a particle to its
    free slot (−1 when glued). Derivatives of the kink at ξ̇ e = 0 are taken one-sided (0).
    """
    import scipy.sparse as sp

    j, k = bonds.pairs[:, 0], bonds.pairs[:, 1]
    l = law.spacing
    d = pos[j] - pos[k]
    x = np.linalg.norm(d, axis=1)
    u = d / x[:, None]
    w = vel[j] - vel[k]
    xi, xdot_phys = x / l, np.einsum("ij,ij->i", u, w)
    xi_dot = xdot_phys / l
    lam = np.asarray(lam, dtype=float)
    e = xi - bonds.distance - lam
    n, ey = bonds.exponent, bonds.yield_stretch
    on = xi_dot * e > 0.0
    r_xi = np.where(on, n * np.abs(xi_dot) * np.abs(e) ** (n - 1) / ey**n, 0.0)   # ∂λ̇/∂ξ
    r_xidot = np.where(on, np.abs(e / ey) ** n, 0.0)                               # ∂λ̇/∂ξ̇
    # ∂ξ/∂r_j = u/l; ∂ξ̇/∂r_j = (w − (u·w) u)/(x l); ∂ξ̇/∂v_j = u/l (minus for k)
    wp = (w - xdot_phys[:, None] * u) / x[:, None]
    g_r = (r_xi[:, None] * u + r_xidot[:, None] * wp) / l
    g_v = r_xidot[:, None] * u / l
    # ∂ΔF/∂λ = −(1 − η) A0 l² φ'(ξ − λ); the force on j is −ΔF u
    dF = -(1.0 - bonds.hardening) * law.force_scale * law.dphi(xi - lam)
    B = len(x)
    rows_q, cols_q, vals_q = [], [], []
    rows_r, cols_r, vals_r, vals_v = [], [], [], []
    for part, sign in ((j, 1.0), (k, -1.0)):
        s = slot[part]
        ok = s >= 0
        idx = (3 * s[ok][:, None] + np.arange(3)).ravel()
        b = np.repeat(np.flatnonzero(ok), 3)
        rows_q.append(idx); cols_q.append(b); vals_q.append((-sign * dF[ok][:, None] * u[ok]).ravel())
        rows_r.append(b); cols_r.append(idx)
        vals_r.append((sign * g_r[ok]).ravel()); vals_v.append((sign * g_v[ok]).ravel())
    cat = np.concatenate
    dQ_dlam = sp.csr_matrix((cat(vals_q), (cat(rows_q), cat(cols_q))), shape=(ndof, B))
    drate_dq = sp.csr_matrix((cat(vals_r), (cat(rows_r), cat(cols_r))), shape=(B, ndof))
    drate_dv = sp.csr_matrix((cat(vals_v), (cat(rows_r), cat(cols_r))), shape=(B, ndof))
    drate_dlam = sp.diags(-r_xi).tocsr()
    return dQ_dlam, drate_dq, drate_dv, drate_dlam
