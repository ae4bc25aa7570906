"""Sphere-on-face contact of a particle with a grip face (paper: Adams CONTACT).

Contract: the normal force is Adams IMPACT, ``Fn = max(0, k δ^e + STEP(δ,0,0,d,c) δ̇)`` for
δ > 0 and never attractive; the tangential force is Coulomb friction regularised as Adams
does (μ rises smoothly from 0 over the stiction-transition velocity) and opposes the slip.
A face is a plane ``e·p = w`` with outward unit normal ``e = R(θ) e'`` that turns with its
grip about the x axis; forces act on the particle centre, so the grip's torque and the slip
velocity are taken there too, which keeps the energy balance exact.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .step import step, step_derivative

__all__ = [
    "impact_normal_force",
    "friction_coefficient",
    "ContactParameters",
    "face_normals",
    "contact_forces",
]

_X = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # p ↦ x̂ × p


def impact_normal_force(delta, delta_dot, k, e, c, d):
    """Adams IMPACT normal force: ``max(0, k δ^e + STEP(δ, 0, 0, d, c) δ̇)`` for δ > 0, else 0.

    Paper: "the normal component depending on the mutual penetration depth". Never
    attractive: the max() clips the damping pull when the particle leaves fast.
    """
    delta = np.asarray(delta, dtype=float)
    pen = np.maximum(delta, 0.0)
    raw = k * pen**e + step(pen, 0.0, 0.0, d, c) * np.asarray(delta_dot, dtype=float)
    return np.where(delta > 0.0, np.maximum(raw, 0.0), 0.0)


def friction_coefficient(slip_speed, mu, v_transition):
    """Regularised Coulomb coefficient ``μ·STEP(|v|, 0, 0, v_s, 1)`` (paper: μ = 0.61 steel/Al)."""
    return mu * step(np.abs(slip_speed), 0.0, 0.0, v_transition, 1.0)


@dataclass(frozen=True)
class ContactParameters:
    """Contact law constants (SI): stiffness k, exponent e, damping c, full-damping depth d,
    friction μ, stiction-transition velocity, and the particle's contact radius."""

    stiffness: float
    exponent: float
    damping: float
    damping_depth: float
    friction: float
    stiction_velocity: float
    radius: float
    #: "regularised" (Adams, below) or "elastic-stick" (core.stick: a Mindlin-type tangential
    #: spring capped at μ Fn_el, whose displacement is part of the state)
    friction_law: str = "regularised"
    tangential_ratio: float = 0.8
    stick_exponent: float = 8.0

    @property
    def has_stick(self) -> bool:
        return self.friction_law == "elastic-stick"

    def stick(self):
        """The :class:`~macromol.core.stick.StickParameters` of the elastic-stick law."""
        from .stick import StickParameters

        return StickParameters(self.stiffness, self.exponent, self.friction, self.tangential_ratio, self.stick_exponent)


def face_normals(local_normals: np.ndarray, theta: np.ndarray):
    """Outward normals e = R(θ) e' and their θ-derivative x̂ × e, for arrays of faces."""
    c, s = np.cos(theta), np.sin(theta)
    ex, ey, ez = local_normals[:, 0], local_normals[:, 1], local_normals[:, 2]
    e = np.stack([ex, c * ey - s * ez, s * ey + c * ez], axis=1)
    e_theta = np.stack([np.zeros_like(ex), -e[:, 2], e[:, 1]], axis=1)
    return e, e_theta


def contact_forces(p, v, theta, omega, local_normals, offsets, params: ContactParameters, jacobian: bool = False):
    """Forces of a set of (particle, face) contacts, with energy rates and optionally derivatives.

    Parameters
    ----------
    p, v : ndarray, shape (M, 3)
        Particle positions and velocities, one row per contact candidate.
    theta, omega : ndarray, shape (M,)
        Angle and angular velocity of the grip that owns each face.
    local_normals : ndarray, shape (M, 3)
        Outward normal e' of each face in its grip's frame.
    offsets : ndarray, shape (M,)
        Plane offset w of each face (``e·p = w``), with the contact radius not included.
    params : ContactParameters
    jacobian : bool
        Also return the derivatives of the particle force and grip torque with respect to
        the particle (p, v) and the grip (θ, ω).

    Returns
    -------
    dict
        ``force`` (M, 3) on the particle; ``torque`` (M,) on the grip about x (= −F·(x̂ × p));
        ``penetration``, ``normal_force``; ``energy`` (U_contact per contact); ``dissipation_normal``
        and ``dissipation_friction`` rates (both ≥ 0). With ``jacobian``: ``dF_dp``, ``dF_dv``
        (M, 3, 3), ``dF_dtheta``, ``dF_domega`` (M, 3), ``dT_dp``, ``dT_dv`` (M, 3), ``dT_dtheta``,
        ``dT_domega`` (M,).
    """
    k, ex, cmax, dd = params.stiffness, params.exponent, params.damping, params.damping_depth
    if params.has_stick:
        # the elastic-stick law's tangential force is the state's (core.stick.stick_forces), not this one
        import dataclasses

        params = dataclasses.replace(params, friction=0.0, friction_law="regularised")
    e, e_theta = face_normals(local_normals, theta)
    g = np.stack([np.zeros(len(p)), -p[:, 2], p[:, 1]], axis=1)  # x̂ × p
    v_rel = v - omega[:, None] * g
    delta = np.einsum("ij,ij->i", e, p) + params.radius - offsets
    delta_dot = np.einsum("ij,ij->i", e, v_rel)
    active = delta > 0.0
    pen = np.where(active, delta, 0.0)
    elastic = k * pen**ex
    c_eff = step(pen, 0.0, 0.0, dd, cmax)
    raw = elastic + c_eff * delta_dot
    Fn = np.where(active, np.maximum(raw, 0.0), 0.0)
    pushing = active & (raw > 0.0)

    # friction: F_T = -Fn φ(s) v_t with φ(s) = μ(s)/s, smooth at s = 0
    vt = v_rel - delta_dot[:, None] * e
    s = np.linalg.norm(vt, axis=1)
    vs, mu = params.stiction_velocity, params.friction
    dlt = np.clip(s / vs, 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = np.where(s < vs, mu * (3.0 * dlt - 2.0 * dlt**2) / vs, mu / np.where(s > 0, s, 1.0))
        s_dphi = np.where(s < vs, mu * (3.0 * dlt - 4.0 * dlt**2) / vs, -mu / np.where(s > 0, s, 1.0))
        vhat = np.where(s[:, None] > 0, vt / np.where(s > 0, s, 1.0)[:, None], 0.0)
    F = -Fn[:, None] * e - (Fn * phi)[:, None] * vt
    torque = -np.einsum("ij,ij->i", F, g)
    out = {
        "force": F,
        "torque": torque,
        "penetration": delta,
        "normal_force": Fn,
        "energy": np.where(active, k * pen ** (ex + 1.0) / (ex + 1.0), 0.0),
        "dissipation_normal": np.where(active, (Fn - elastic) * delta_dot, 0.0),
        "dissipation_friction": Fn * phi * s * s,
    }
    if not jacobian:
        return out

    M = len(p)
    I3 = np.eye(3)
    # normal force magnitude derivatives (zero where not pushing)
    dFn_ddelta = np.where(pushing, k * ex * np.where(active, pen, 1.0) ** (ex - 1.0) + step_derivative(pen, 0.0, 0.0, dd, cmax) * delta_dot, 0.0)
    dFn_ddeltadot = np.where(pushing, c_eff, 0.0)
    Xp = _X  # ∂g/∂p
    ddd_dp = -omega[:, None] * (e @ Xp)  # ∂δ̇/∂p = -ω eᵀX
    ddd_dtheta = np.einsum("ij,ij->i", e_theta, v_rel)
    ddd_domega = -np.einsum("ij,ij->i", e, g)
    dFn_dp = dFn_ddelta[:, None] * e + dFn_ddeltadot[:, None] * ddd_dp
    dFn_dv = dFn_ddeltadot[:, None] * e
    dFn_dtheta = dFn_ddelta * np.einsum("ij,ij->i", e_theta, p) + dFn_ddeltadot * ddd_dtheta
    dFn_domega = dFn_ddeltadot * ddd_domega

    # tangential velocity derivatives: v_t = P v_rel, P = I - e eᵀ
    P = I3[None] - e[:, :, None] * e[:, None, :]
    dvt_dv = P
    dvt_dp = -omega[:, None, None] * (P @ Xp)
    dvt_domega = -np.einsum("mij,mj->mi", P, g)
    dvt_dtheta = -(e_theta * delta_dot[:, None] + e * ddd_dtheta[:, None])
    # ∂(φ v_t)/∂v_t = φ I + s φ'(s) v̂ v̂ᵀ
    G = phi[:, None, None] * I3[None] + s_dphi[:, None, None] * vhat[:, :, None] * vhat[:, None, :]
    FnG = Fn[:, None, None] * G
    phivt = phi[:, None] * vt

    def d_force(dFn, dvt, de=None):
        # F = -Fn e - Fn φ v_t ; dFn: (M,) or (M,3); dvt: (M,3) or (M,3,3)
        if dFn.ndim == 1:
            out_ = -(e + phivt) * dFn[:, None] - np.einsum("mij,mj->mi", FnG, dvt)
            if de is not None:
                out_ = out_ - Fn[:, None] * de
            return out_
        return -(e + phivt)[:, :, None] * dFn[:, None, :] - FnG @ dvt

    dF_dp = d_force(dFn_dp, dvt_dp)
    dF_dv = d_force(dFn_dv, dvt_dv)
    dF_dtheta = d_force(dFn_dtheta, dvt_dtheta, de=e_theta)
    dF_domega = d_force(dFn_domega, dvt_domega)
    # T = -F·g, ∂g/∂p = X
    dT_dp = -np.einsum("mi,mij->mj", g, dF_dp) - F @ Xp
    dT_dv = -np.einsum("mi,mij->mj", g, dF_dv)
    dT_dtheta = -np.einsum("mi,mi->m", g, dF_dtheta)
    dT_domega = -np.einsum("mi,mi->m", g, dF_domega)
    out.update(dF_dp=dF_dp, dF_dv=dF_dv, dF_dtheta=dF_dtheta, dF_domega=dF_domega,
               dT_dp=dT_dp, dT_dv=dT_dv, dT_dtheta=dT_dtheta, dT_domega=dT_domega)
    return out
