"""Statics of the model at rest: the small-angle torsional stiffness by one linear solve.

Contract: a pure function of a :class:`~macromol.core.model.Model`; the continuum and
convergence-in-space checks compare it with Saint-Venant's stiffness (``Model.saint_venant``),
and calibration uses it to correct the Saint-Venant start of A0 for the lattice.
"""
from __future__ import annotations

import scipy.sparse.linalg as spla

__all__ = ["static_torsional_stiffness"]


def static_torsional_stiffness(m, angle: float = 1e-7) -> float:
    """Small-angle torsional stiffness T/θ of a glued (clamped) model by one static linear solve.

    The right layer is turned by θ; ``K u = Q(q0, θ)`` gives the free particles'
    displacement (K = −∂Q/∂q at rest, pairs only), and T is the reaction torque of the
    left layer. The paper states no stiffness formula; its continuum counterpart is
    Saint-Venant's β G a⁴ / L (:func:`~macromol.core.grips.saint_venant_stiffness`) with the
    lattice's own C44.

    Parameters
    ----------
    m : Model
        A model whose grips are glued layers (the ``clamped-torsion`` scene, or any scene
        with ``grips.kind = glued``): the solve needs a stiffness without rigid-body modes.
    angle : float
        Turn of the right layer [rad]; small enough that the response is linear.

    Returns
    -------
    float
        T/θ [N·m/rad].
    """
    K, _ = m.rest_matrices(include_contact=False)
    q0, v0 = m.initial_state()
    f = m.evaluate(q0, v0, angle, 0.0).force
    u = spla.spsolve(K.tocsc(), f)
    return float(m.evaluate(q0 + u, v0, angle, 0.0).torque / angle)
