"""The pure-numpy reference core behind the kernels' calling convention.

Contract: :class:`ReferenceEvaluator` wraps :meth:`macromol.core.Model.evaluate` as
``forces(q, v, θ_R, ω_R) -> (Q, aux)`` and ``jacobian(...) -> (∂Q/∂q, ∂Q/∂v)``, the same
calls the compiled kernels answer, so any back end can run on the truth for a check.
"""
from __future__ import annotations

import numpy as np

from .layout import AUX, AUX_NAMES

__all__ = ["ReferenceEvaluator", "aux_vector"]


def aux_vector(ev) -> np.ndarray:
    """The aux vector (layout :data:`AUX_NAMES`) of a reference Evaluation."""
    aux = np.zeros(len(AUX_NAMES))
    aux[AUX["torque"]] = ev.torque
    aux[AUX["drive_torque"]] = ev.drive_torque
    aux[AUX["contact_torque_left"]], aux[AUX["contact_torque_right"]] = ev.contact_torque
    aux[AUX["U_pair"]] = ev.energy["pair"]
    aux[AUX["U_contact"]] = ev.energy["contact"]
    aux[AUX["U_spring"]] = ev.energy["spring"]
    aux[AUX["U_gravity"]] = ev.energy["gravity"]
    aux[AUX["KE"]] = ev.energy["kinetic"]
    aux[AUX["driven_power"]] = ev.rates["driven_power"]
    aux[AUX["D_pair_rate"]] = ev.rates["pair"]
    aux[AUX["D_contact_rate"]] = ev.rates["contact"]
    aux[AUX["D_friction_rate"]] = ev.rates["friction"]
    aux[AUX["D_grip_rate"]] = ev.rates["grip"]
    return aux


class ReferenceEvaluator:
    """Reference right-hand side with the compiled kernels' interface (slow; for checks)."""

    def __init__(self, model):
        self.model = model
        self.n_rebuilds = 0
        self.compile_seconds = 0.0

    def forces(self, q, v, theta_R, omega_R):
        ev = self.model.evaluate(q, v, theta_R, omega_R)
        return ev.force, aux_vector(ev)

    def jacobian(self, q, v, theta_R, omega_R):
        ev = self.model.evaluate(q, v, theta_R, omega_R, jacobian=True)
        return ev.stiffness, ev.damping
