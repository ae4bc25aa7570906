"""Friction with an elastic stick state: a Mindlin-type tangential spring capped at μ Fn (issue 17).

Not the paper's friction (scene ``contact.friction_law = "elastic-stick"``; the paper's Adams
contact uses the regularised Coulomb law of :mod:`macromol.core.contact`; docs/model.md
"Friction with an elastic stick state"). Every (particle, face) contact candidate carries a
tangential elastic displacement ξ, two components on an orthonormal basis (t₁, t₂) of the
face's plane in the **grip frame** (where the face is fixed, so ξ stays in it). The force on
the particle is

    F_t = −k_t(δ) R(θ) (ξ₁ t₁ + ξ₂ t₂),     k_t = κ dFn_el/dδ = κ k e δ^(e−1)      (Mindlin)

with κ the tangential-to-normal stiffness ratio (Hertz–Mindlin: 2(1 − ν)/(2 − ν) = 0.8 for
ν = 1/3), so the stick stiffness follows the normal one and never limits an explicit step
more than the normal contact does. Its cap is the Coulomb limit on the elastic normal force,
``|F_t| ≤ μ Fn_el``, i.e. ``|ξ| ≤ y = μ Fn_el / k_t = μ δ / (κ e)``. ξ evolves by a smooth,
rate-independent flow rule (vector Bouc–Wen with a circular yield surface), written with the
tangential slip u̇ = T q̇ of the particle centre over the face (q the particle's position in
the grip frame) and the normal rate r = δ̇/δ:

    ξ̇ = u̇ − [ (u̇·ξ)₊ |ξ|^(n−2)/yⁿ + (−r)₊ (|ξ|/y)ⁿ + (e − 1) r₊ ] ξ        (δ > 0)

- the first term is the slip: at |ξ| = y a load along ξ no longer grows it (sliding at μFn_el);
  below y it softens the stick by (|ξ|/y)ⁿ (n sets the sharpness; rate-independent: the rule
  is homogeneous of degree one in the rates);
- the second keeps |ξ| ≤ y when the normal force falls (y ∝ δ shrinks): Cundall–Strack's
  rescale in smooth form; it drives ξ → 0 as the contact opens, so the history resets with
  no jump (k_t → 0 there, so the stored energy is zero too);
- the third keeps k_t ξ (the force) fixed when the normal force grows at no slip: the new
  contact area joins in stick with zero traction (Mindlin's incremental rule), so the stored
  energy cannot grow without work.

Energy: stored ``U_t = ½ k_t |ξ|²`` (joins ``U_contact``); dissipated at the rate

    D_t = k_t |ξ|² [ (u̇·ξ)₊ |ξ|^(n−2)/yⁿ + (−r)₊ (|ξ|/y)ⁿ + ½ (e − 1) |r| ] ≥ 0

(``D_friction``), so ``−F_t·v_rel = dU_t/dt + D_t`` exactly: the ledger closes with the
spring's energy and its dissipation as separate terms. The cap is on the *elastic* normal
force: while the contact opens fast its damping lowers Fn below Fn_el, and |F_t| may exceed
μ Fn there (never μ Fn_el); taking the total Fn would make the yield surface depend on δ̇
and its rate on δ̈.

ODE back ends carry ξ in their state (:func:`stick_rate`, :func:`stick_jacobian`); time-
stepping ones update it over a step by the implicit midpoint rule, eliminated contact by
contact (:func:`stick_update`: a 2×2 Newton solve, and its consistent tangent).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MINDLIN_RATIO", "DEFAULT_STICK_EXPONENT", "StickParameters", "tangent_basis", "grip_frame",
           "stick_stiffness", "yield_displacement", "stick_rate", "stick_update",
           "stick_forces", "stick_jacobian"]

#: Hertz–Mindlin ratio of the tangential to the normal contact stiffness, 2(1 − ν)/(2 − ν), at ν = 1/3
#: (AlMg6 0.33, steel 0.29: 0.80 and 0.83)
MINDLIN_RATIO = 2.0 * (1.0 - 1.0 / 3.0) / (2.0 - 1.0 / 3.0)
#: penetrations below this [m] count as open for the stick state: its cap y ∝ δ would underflow
#: in y² (1e-150 m is 140 orders below any contact of the model)
MIN_PENETRATION = 1e-150
#: sharpness n of the stick–slip transition: at half the cap the stick stiffness is 1 − 2⁻ⁿ of the elastic one
DEFAULT_STICK_EXPONENT = 8.0


@dataclass(frozen=True)
class StickParameters:
    """What the stick law needs of a contact: normal law (k, e), friction μ, ratio κ, exponent n."""

    stiffness: float
    exponent: float
    friction: float
    tangential_ratio: float = MINDLIN_RATIO
    stick_exponent: float = DEFAULT_STICK_EXPONENT

    def __post_init__(self):
        for name, value, ok, allowed in (
            ("tangential_stiffness_ratio", self.tangential_ratio, self.tangential_ratio > 0, "> 0"),
            ("stick_exponent", self.stick_exponent, self.stick_exponent >= 2, "≥ 2"),
            ("exponent", self.exponent, self.exponent > 1, "> 1 (a Hertz-type law: k_t ∝ δ^(e−1) must vanish at δ = 0)"),
        ):
            if not ok or not math.isfinite(value):
                raise ValueError(f"contact {name} = {value!r} is not allowed with friction_law = 'elastic-stick': {allowed}")

    @property
    def yield_ratio(self) -> float:
        """c in y = c δ: μ / (κ e)."""
        return self.friction / (self.tangential_ratio * self.exponent)


def tangent_basis(local_normals) -> np.ndarray:
    """(M, 2, 3): an orthonormal basis (t₁, t₂) of each face plane in the grip frame, t₂ = e' × t₁.

    t₁ is the bar axis x̂ for the side faces, ŷ for the faces normal to x (bottom, clamp).
    """
    e = np.asarray(local_normals, dtype=float).reshape(-1, 3)
    ref = np.where(np.abs(e[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = ref - np.einsum("ij,ij->i", ref, e)[:, None] * e
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t2 = np.cross(e, t1)
    return np.stack([t1, t2], axis=1)


def grip_frame(p, v, theta, omega):
    """(q, q̇): particle positions in the frame of the grip turned by θ, and the velocity relative to it.

    ``q = R(θ)ᵀ p``, ``q̇ = R(θ)ᵀ (v − ω x̂ × p)`` (rotation about x).
    """
    c, s = np.cos(theta), np.sin(theta)
    p = np.asarray(p, dtype=float)
    v = np.asarray(v, dtype=float)
    vr = np.stack([v[:, 0], v[:, 1] + omega * p[:, 2], v[:, 2] - omega * p[:, 1]], axis=1)

    def back(a):
        return np.stack([a[:, 0], c * a[:, 1] + s * a[:, 2], -s * a[:, 1] + c * a[:, 2]], axis=1)

    return back(p), back(vr)


def stick_stiffness(delta, par: StickParameters):
    """k_t = κ k e δ^(e−1) for δ > 0, else 0 (Mindlin: κ times the normal tangent stiffness)."""
    pen = np.maximum(np.asarray(delta, dtype=float), 0.0)
    return np.where(pen > 0, par.tangential_ratio * par.stiffness * par.exponent * pen ** (par.exponent - 1.0), 0.0)


def yield_displacement(delta, par: StickParameters):
    """y = μ Fn_el / k_t = μ δ / (κ e): the stick displacement at which the contact slides."""
    return par.yield_ratio * np.maximum(np.asarray(delta, dtype=float), 0.0)


def _brackets(xi, udot, delta, ddot, par):
    """The flow rule's three coefficients (B_slip, B_release, B_stiffen) per contact (module docstring)."""
    n = par.stick_exponent
    y = par.yield_ratio * delta
    s2 = np.einsum("ij,ij->i", xi, xi)
    a = np.einsum("ij,ij->i", udot, xi)
    r = ddot / delta
    # in ratios to y (|ξ| ≤ y: no under- or overflow of yⁿ at small δ)
    w = s2 / (y * y)
    b_slip = np.where(a > 0, a / (y * y) * w ** (0.5 * n - 1.0), 0.0)
    b_rel = np.where(r < 0, -r * w ** (0.5 * n), 0.0)
    b_stiff = (par.exponent - 1.0) * np.maximum(r, 0.0)
    return b_slip, b_rel, b_stiff, r


def stick_rate(xi, udot, delta, ddot, par: StickParameters):
    """ξ̇ (M, 2) and the dissipation rate D_t (M,) of the flow rule; zero where δ ≤ 0 (≤ MIN_PENETRATION).

    ``xi`` (M, 2) stick displacements, ``udot`` (M, 2) tangential slip rates T q̇, ``delta`` and
    ``ddot`` (M,) penetration and its rate.
    """
    xi = np.asarray(xi, dtype=float).reshape(-1, 2)
    udot = np.asarray(udot, dtype=float).reshape(-1, 2)
    delta = np.asarray(delta, dtype=float)
    on = delta > MIN_PENETRATION
    d = np.where(on, delta, 1.0)
    b_slip, b_rel, b_stiff, r = _brackets(xi, udot, d, np.where(on, ddot, 0.0), par)
    rate = np.where(on[:, None], udot - (b_slip + b_rel + b_stiff)[:, None] * xi, 0.0)
    kt = stick_stiffness(delta, par)
    s2 = np.einsum("ij,ij->i", xi, xi)
    diss = np.where(on, kt * s2 * (b_slip + b_rel + 0.5 * (par.exponent - 1.0) * np.abs(r)), 0.0)
    return rate, diss


def _midpoint_residual(xi1, xi0, du, dbar, rho, par):
    """G(ξ₁) of the midpoint rule and its parts: ξ̄, B̄ = B_slip + B_release + B_stiffen, and the pieces."""
    n = par.stick_exponent
    xb = 0.5 * (xi0 + xi1)
    y = par.yield_ratio * dbar
    s2 = xb @ xb
    a = du @ xb
    w = s2 / (y * y)
    b_slip = a / (y * y) * w ** (0.5 * n - 1.0) if a > 0 else 0.0
    b_rel = -rho * w ** (0.5 * n) if rho < 0 else 0.0
    b_stiff = (par.exponent - 1.0) * max(rho, 0.0)
    B = b_slip + b_rel + b_stiff
    return xi1 - xi0 - du + B * xb, xb, B, b_slip, b_rel, b_stiff, a, s2, y


def stick_update(xi0, u0, delta0, u1, delta1, par: StickParameters, tol: float = 1e-14, iterations: int = 50):
    """ξ₁ over one step by the implicit midpoint rule, with its consistent tangent (one contact).

    ``ξ₁ − ξ₀ = Δu − B̄ ξ̄`` with ξ̄ = (ξ₀ + ξ₁)/2, Δu = u₁ − u₀ (tangential coordinates T q of the
    particle in the grip frame), and B̄ the flow rule's coefficients at the midpoint: the slip
    rate taken as Δu, r as ρ = Δδ/δ̄ (δ̄ = (δ₀ + δ₁)/2). A step that opens the contact resets ξ₁
    = 0; one that closes it starts from ξ = 0 at the crossing δ = 0 (Δu and Δδ scaled by the share
    f = δ₁/(δ₁ − δ₀) of the step inside). Newton on the 2×2 system, from the elastic trial.

    Returns
    -------
    xi1 : ndarray (2,)
    dxi_du : ndarray (2, 2)
        ∂ξ₁/∂u₁.
    dxi_ddelta : ndarray (2,)
        ∂ξ₁/∂δ₁.
    dissipated : float
        The energy the step dissipated, the midpoint rule's increment of D_t (module
        docstring): ``k̄ |ξ̄|² (B̄_slip + B̄_release) + ½ |k₁ − k₀| |ξ̄|²``, plus what a return to
        the cap removes, ``½ k₁ (|ξ₁*|² − y₁²)``, or, where the step opens the contact, the
        stick energy ``½ k₀ |ξ₀|²`` that k_t → 0 releases. ≥ 0.
    """
    xi0 = np.asarray(xi0, dtype=float)
    u0 = np.asarray(u0, dtype=float)
    u1 = np.asarray(u1, dtype=float)
    zero2 = np.zeros(2)
    if not delta1 > MIN_PENETRATION:
        return zero2, np.zeros((2, 2)), zero2, 0.5 * float(stick_stiffness(delta0, par)) * float(xi0 @ xi0)
    du = u1 - u0
    f = 1.0
    dfd = 0.0
    if not delta0 > MIN_PENETRATION:  # closes inside the step: from ξ = 0 at δ = 0
        f = delta1 / (delta1 - delta0)
        dfd = -delta0 / (delta1 - delta0) ** 2
        xi0 = zero2
        delta0 = 0.0
    dus = f * du
    dbar = 0.5 * (delta0 + delta1)
    rho = (delta1 - delta0) / dbar
    n = par.stick_exponent
    xi1 = xi0 + dus
    # start no farther than the cap (a step far beyond it would overflow (|ξ̄|/ȳ)ⁿ)
    y1 = par.yield_ratio * delta1
    s_trial = math.sqrt(xi1 @ xi1)
    if s_trial > y1:
        xi1 = xi1 * (y1 / s_trial)
    for _ in range(iterations):
        G, xb, B, b_slip, b_rel, b_stiff, a, s2, y = _midpoint_residual(xi1, xi0, dus, dbar, rho, par)
        J = _dG_dxi1(xb, B, a, s2, y, dus, rho, n)
        step = np.linalg.solve(J, G)
        scale = max(np.sqrt(s2), y, np.sqrt(dus @ dus), 1e-300)
        # backtrack while the residual does not fall (the flow term is steep near the cap)
        g0 = np.sqrt(G @ G)
        t = 1.0
        trial = xi1
        for _ in range(40):
            cand = xi1 - t * step
            Gt = _midpoint_residual(cand, xi0, dus, dbar, rho, par)[0]
            if np.all(np.isfinite(Gt)) and np.sqrt(Gt @ Gt) < g0:
                trial = cand
                break
            t *= 0.5
        else:
            break  # no descent left: at the root to round-off
        xi1 = trial
        if np.sqrt(step @ step) * t <= tol * scale:
            break
    G, xb, B, b_slip, b_rel, b_stiff, a, s2, y = _midpoint_residual(xi1, xi0, dus, dbar, rho, par)
    J = _dG_dxi1(xb, B, a, s2, y, dus, rho, n)
    # ∂G/∂Δu = −I + ξ̄ ⊗ ∂B_slip/∂Δu (∂B_slip/∂Δu = ξ̄ |ξ̄|^(n−2)/yⁿ where loading)
    dG_ddu = -np.eye(2)
    if a > 0:
        dG_ddu = dG_ddu + np.outer(xb, xb) * (s2 / (y * y)) ** (0.5 * n - 1.0) / (y * y)
    # ∂G/∂δ₁ through δ̄ (∂/∂δ₁ = ½) and ρ (∂ρ/∂δ₁ = 4 δ₀/(δ₀ + δ₁)²)
    drho = 4.0 * delta0 / (delta0 + delta1) ** 2
    dB = -0.5 * n * b_slip / dbar - 0.5 * n * b_rel / dbar
    if rho < 0:
        dB += -drho * (s2 / (y * y)) ** (0.5 * n)  # (|ξ̄|/ȳ)ⁿ
    if rho > 0:
        dB += (par.exponent - 1.0) * drho
    dG_dd = dB * xb
    dxi_ddu = -np.linalg.solve(J, dG_ddu)        # ∂ξ₁/∂(Δu_scaled)
    dxi_du = f * dxi_ddu
    dxi_dd = -np.linalg.solve(J, dG_dd) + dxi_ddu @ (dfd * du)
    # the midpoint rule keeps |ξ| ≤ y only to the step's order (a long slip or a fast opening
    # in one step overshoots the cap): return to the cap radially, so |F_t| ≤ μ Fn_el holds
    # after every step as it does along the ODE
    k0, k1, kbar = (float(stick_stiffness(d_, par)) for d_ in (delta0, delta1, dbar))
    dissipated = kbar * s2 * (b_slip + b_rel) + 0.5 * abs(k1 - k0) * s2
    s1 = math.sqrt(xi1 @ xi1)
    if s1 > y1:
        dissipated += 0.5 * k1 * (s1 * s1 - y1 * y1)
        nhat = xi1 / s1
        Pn = (y1 / s1) * (np.eye(2) - np.outer(nhat, nhat))
        xi1 = nhat * y1
        dxi_du = Pn @ dxi_du
        dxi_dd = Pn @ dxi_dd + nhat * par.yield_ratio
    return xi1, dxi_du, dxi_dd, dissipated


def _dG_dxi1(xb, B, a, s2, y, du, rho, n):
    """∂G/∂ξ₁ = I + ½ (B̄ I + ξ̄ ⊗ ∇_ξ̄ B̄) (in ratios to y, as the residual)."""
    grad = np.zeros(2)
    y2 = y * y
    w = s2 / y2
    if a > 0:
        grad = grad + du * w ** (0.5 * n - 1.0) / y2
        if s2 > 0:
            grad = grad + a * (n - 2.0) * w ** (0.5 * n - 2.0) / (y2 * y2) * xb
    if rho < 0 and s2 > 0:
        grad = grad + (-rho) * n * w ** (0.5 * n - 1.0) / y2 * xb
    return np.eye(2) + 0.5 * (B * np.eye(2) + np.outer(xb, grad))


def stick_forces(p, v, theta, omega, local_normals, offsets, radius, xi, par: StickParameters, basis=None):
    """The stick law's tangential forces at given ξ (ODE form), with energies and rates.

    Returns a dict: ``force`` (M, 3) on the particle (world), ``torque`` (M,) on the grip about
    x (= −F·(x̂ × p)), ``energy`` U_t (M,), ``dissipation`` D_t (M,), ``rate`` ξ̇ (M, 2), and
    the grip-frame kinematics ``q``, ``qdot``, ``delta``, ``ddot``, ``udot``.
    """
    T = tangent_basis(local_normals) if basis is None else basis
    q, qd = grip_frame(p, v, theta, omega)
    en = np.asarray(local_normals, dtype=float)
    delta = np.einsum("ij,ij->i", en, q) + radius - np.asarray(offsets, dtype=float)
    ddot = np.einsum("ij,ij->i", en, qd)
    udot = np.einsum("mai,mi->ma", T, qd)
    xi = np.asarray(xi, dtype=float).reshape(-1, 2)
    kt = stick_stiffness(delta, par)
    f_grip = -kt[:, None] * np.einsum("ma,mai->mi", xi, T)  # force in the grip frame
    c, s = np.cos(theta), np.sin(theta)
    F = np.stack([f_grip[:, 0], c * f_grip[:, 1] - s * f_grip[:, 2], s * f_grip[:, 1] + c * f_grip[:, 2]], axis=1)
    p = np.asarray(p, dtype=float)
    g = np.stack([np.zeros(len(p)), -p[:, 2], p[:, 1]], axis=1)
    rate, diss = stick_rate(xi, udot, delta, ddot, par)
    return {"force": F, "torque": -np.einsum("ij,ij->i", F, g), "energy": 0.5 * kt * np.einsum("ij,ij->i", xi, xi),
            "dissipation": diss, "rate": rate, "q": q, "qdot": qd, "delta": delta, "ddot": ddot, "udot": udot}


def _rotate(theta, a):
    """R(θ) a for rows a (rotation about x)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([a[..., 0], c * a[..., 1] - s * a[..., 2], s * a[..., 1] + c * a[..., 2]], axis=-1)


def stick_jacobian(p, v, theta, omega, local_normals, offsets, radius, xi, par: StickParameters, basis=None):
    """Derivatives of the ODE form (ξ state) per contact, for the implicit ODE back ends.

    Returns a dict of per-contact blocks: ``dF_dp`` (M, 3, 3) and ``dF_dtheta`` (M, 3) of the
    tangential force at fixed ξ (∂F/∂v = ∂F/∂ω = 0), ``dF_dxi`` (M, 3, 2); ``dR_dp``, ``dR_dv``
    (M, 2, 3), ``dR_dtheta``, ``dR_domega`` (M, 2), ``dR_dxi`` (M, 2, 2) of the rate ξ̇.
    Torque derivatives follow from T = −F·g (the caller's contact Jacobian does the same).
    """
    T = tangent_basis(local_normals) if basis is None else basis
    out = stick_forces(p, v, theta, omega, local_normals, offsets, radius, xi, par, basis=T)
    p = np.asarray(p, dtype=float)
    v = np.asarray(v, dtype=float)
    M = len(p)
    xi = np.asarray(xi, dtype=float).reshape(-1, 2)
    en = np.asarray(local_normals, dtype=float)
    delta, ddot, udot = out["delta"], out["ddot"], out["udot"]
    on = delta > MIN_PENETRATION
    d = np.where(on, delta, 1.0)
    n, e_ = par.stick_exponent, par.exponent
    kt = stick_stiffness(delta, par)
    dkt = np.where(on, kt * (e_ - 1.0) / d, 0.0)
    e_world = _rotate(theta, en)
    g = np.stack([np.zeros(M), -p[:, 2], p[:, 1]], axis=1)
    F = out["force"]
    t_world = _rotate(theta[:, None], T)  # (M, 2, 3)
    # force at fixed ξ: F = −k_t(δ) R Tᵀ ξ
    dF_dxi = -kt[:, None, None] * np.transpose(t_world, (0, 2, 1))
    dF_dp = (dkt / np.where(kt > 0, kt, 1.0))[:, None, None] * F[:, :, None] * e_world[:, None, :]
    dF_dp = np.where(on[:, None, None], dF_dp, 0.0)
    xF = np.stack([np.zeros(M), -F[:, 2], F[:, 1]], axis=1)
    dF_dtheta = xF - np.einsum("mij,mj->mi", dF_dp, g)
    # rate: ξ̇ = u̇ − B ξ, B = B_slip(ξ, u̇, δ) + B_release(ξ, δ, δ̇) + B_stiffen(δ, δ̇)
    b_slip, b_rel, b_stiff, r = _brackets(xi, udot, d, np.where(on, ddot, 0.0), par)
    y = par.yield_ratio * d
    s2 = np.einsum("ij,ij->i", xi, xi)
    a = np.einsum("ij,ij->i", udot, xi)
    load = on & (a > 0)
    y2 = y * y
    w = s2 / y2
    wp = np.where(s2 > 0, w, 1.0)
    grad = np.where(load[:, None], udot * (w ** (0.5 * n - 1.0) / y2)[:, None]
                    + (a * (n - 2.0) * wp ** (0.5 * n - 2.0) / (y2 * y2) * (s2 > 0))[:, None] * xi, 0.0)
    grad += np.where((on & (r < 0))[:, None], ((-r) * n * wp ** (0.5 * n - 1.0) / y2 * (s2 > 0))[:, None] * xi, 0.0)
    B = b_slip + b_rel + b_stiff
    I2 = np.eye(2)[None]
    dR_dxi = -(B[:, None, None] * I2 + xi[:, :, None] * grad[:, None, :])
    dR_dudot = I2 - np.where(load[:, None, None], xi[:, :, None] * xi[:, None, :] * (w ** (0.5 * n - 1.0) / y2)[:, None, None], 0.0)
    dB_ddelta = (n * b_slip + (n + 1.0) * b_rel + b_stiff) / d * (-1.0)
    dB_dddot = np.where(r < 0, -w ** (0.5 * n) / d, 0.0) + np.where(r > 0, (e_ - 1.0) / d, 0.0)
    dR_ddelta = -dB_ddelta[:, None] * xi      # (M, 2)
    dR_dddot = -dB_dddot[:, None] * xi
    # grip-frame chain: δ = e'·q, δ̇ = e'·q̇, u̇ = T q̇;  q = Rᵀp, q̇ = Rᵀ(v − ω g)
    A_q = dR_ddelta[:, :, None] * en[:, None, :]                         # ∂ξ̇/∂q (M, 2, 3)
    A_v = np.einsum("mab,mbi->mai", dR_dudot, T) + dR_dddot[:, :, None] * en[:, None, :]  # ∂ξ̇/∂q̇
    # to world: ∂/∂p (·) = A Rᵀ → rows rotated by R
    Aq_w = _rotate(theta[:, None], A_q)
    Av_w = _rotate(theta[:, None], A_v)
    X = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    vr = v - omega[:, None] * g
    dR_dp = Aq_w - omega[:, None, None] * (Av_w @ X)
    dR_dv = Av_w
    dR_dtheta = -np.einsum("mai,mi->ma", Aq_w, g) - np.einsum("mai,mi->ma", Av_w, vr @ X.T)
    dR_domega = -np.einsum("mai,mi->ma", Av_w, g)
    z = ~on
    for arr in (dR_dp, dR_dv, dR_dtheta, dR_domega, dR_dxi):
        arr[z] = 0.0
    return {"dF_dp": dF_dp, "dF_dtheta": dF_dtheta, "dF_dxi": dF_dxi, "dR_dp": dR_dp, "dR_dv": dR_dv,
            "dR_dtheta": dR_dtheta, "dR_domega": dR_domega, "dR_dxi": dR_dxi, **out}
