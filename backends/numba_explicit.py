"""Explicit generalized-α back end (Hulbert & Chung 1996), compiled loop (``numba-explicit``).

Contract: ``M [(1−α_m) a₊ + α_m aₙ] = Q(qₙ, vₙ, tₙ)`` with Newmark updates
``q₊ = qₙ + h vₙ + h²((½−β) aₙ + β a₊)``, ``v₊ = vₙ + h((1−γ) aₙ + γ a₊)`` and
``α_m = (2ρ_b − 1)/(1 + ρ_b)``, ``β = (5 − 3ρ_b)/((1 + ρ_b)²(2 − ρ_b))``, ``γ = 3/2 − α_m``:
second order, spectral radius ρ_b at the bifurcation; ρ_b = 1 is the central-difference
method. Stable for ``h ω_max ≤ Ω_s(ρ_b)``. The whole stretch between two control instants
runs in one compiled loop (forces, Verlet-list refresh, work integrals); the knob is ``dt``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .base import Backend, BackendError, Capabilities, Divergence, Option, Status, register
from .kernels import CompiledModel, generalized_force, refresh_neighbours
from .layout import RATE_INDEX

__all__ = ["NumbaExplicit", "explicit_parameters", "stability_limit"]


def explicit_parameters(rho_b: float):
    """(α_m, β, γ) of the explicit generalized-α method for spectral radius ρ_b (Hulbert & Chung 1996)."""
    am = (2.0 * rho_b - 1.0) / (1.0 + rho_b)
    beta = (5.0 - 3.0 * rho_b) / ((1.0 + rho_b) ** 2 * (2.0 - rho_b))
    gamma = 1.5 - am
    return am, beta, gamma


def _spectral_radius(rho_b: float, Omega: float) -> float:
    am, beta, gamma = explicit_parameters(rho_b)
    A = np.zeros((3, 3))
    for j in range(3):  # amplification matrix of (q, v, a) for q'' = -Ω² q, h = 1
        q, v, a = np.eye(3)[j]
        an = (-Omega * Omega * q - am * a) / (1 - am)
        A[:, j] = (q + v + (0.5 - beta) * a + beta * an, v + (1 - gamma) * a + gamma * an, an)
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def stability_limit(rho_b: float) -> float:
    """Ω_s = h ω_max at the stability limit of the undamped oscillator (2 at ρ_b = 1).

    Hulbert & Chung give Ω_s = √(12(1+ρ)³(2−ρ)/(10+15ρ−ρ²+ρ³−ρ⁴)) for the bifurcation;
    the spectral radius already exceeds 1 slightly below that for ρ_b < 1 (0.3 % at ρ_b = 0.3),
    so the limit is found by bisection on the amplification matrix, starting from the formula.
    """
    r = rho_b
    hi = math.sqrt(12.0 * (1 + r) ** 3 * (2 - r) / (10 + 15 * r - r * r + r**3 - r**4)) * 1.001
    lo = 0.9 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _spectral_radius(r, mid) <= 1.0 + 1e-8:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True, fastmath=False)
def _advance(q, v, a, Q, aux, minv, work, rate_idx, t, t_end, dt, theta_a, omega, t_a,
             am, beta, gamma, m, pairs, pos_build, counters):
    """Explicit generalized-α steps from t to t_end (uniform h ≤ dt landing on t_end).

    ``counters`` = [steps, rebuilds, failed]; failed = 1 when a position or force went
    non-finite (the loop stops at that step).
    """
    n = int(math.ceil((t_end - t) / dt - 1e-9))
    if n < 1:
        n = 1
    h = (t_end - t) / n
    ndof = q.shape[0]
    nr = rate_idx.shape[0]
    old = np.empty(nr)
    c1 = 1.0 / (1.0 - am)
    for step in range(n):
        for i in range(ndof):
            a_new = (Q[i] * minv[i] - am * a[i]) * c1
            q[i] += h * v[i] + h * h * ((0.5 - beta) * a[i] + beta * a_new)
            v[i] += h * ((1.0 - gamma) * a[i] + gamma * a_new)
            a[i] = a_new
        t = t + h
        th = theta_a + omega * (t - t_a)
        pairs, status = refresh_neighbours(q, th, m, pairs, pos_build)
        if status == 2:
            counters[2] = 1
            return pairs, t
        if status == 1:
            counters[1] += 1
        for r in range(nr):
            old[r] = aux[rate_idx[r]]
        generalized_force(q, v, th, omega, m, pairs, Q, aux, False)
        for r in range(nr):
            work[r] += 0.5 * h * (old[r] + aux[rate_idx[r]])
        counters[0] += 1
        if not math.isfinite(aux[rate_idx[0]]) or not math.isfinite(Q[0]):
            counters[2] = 1
            return pairs, t
    return pairs, t


@register
class NumbaExplicit(Backend):
    """Explicit generalized-α; dt defaults to ``safety`` × the critical step of the model."""

    name = "numba-explicit"
    capabilities = Capabilities(kind="explicit", order=2, adaptive=False, native_events=False, uses_jacobian=False, knob="dt")
    options = {
        "dt": Option(None, lambda x: x > 0, "a step > 0 s", "time step (default: safety × critical step)"),
        "rho_b": Option(0.8, lambda r: 0.3 <= r <= 1.0, "a number in [0.3, 1]", "spectral radius at the bifurcation (1 = central difference)"),
        "safety": Option(0.8, lambda s: 0 < s <= 1, "a number in (0, 1]", "fraction of the critical step used by default"),
        "unsafe_dt": Option(False, lambda b: isinstance(b, bool), "true or false", "allow a dt above the critical step", convert=bool),
    }

    def _prepare(self):
        m = self.model
        crit = m.critical_time_step()
        rho = self.opts["rho_b"]
        omega_s = stability_limit(rho)
        # critical step of this method: Ω_s/ω_max, lowered by damping as for central difference
        self.dt_critical = omega_s / crit["omega_max"]
        self.dt_critical_damped = self.dt_critical * crit["critical_dt_damped"] / crit["critical_dt"]
        dt = self.opts["dt"]
        if dt is None:
            dt = self.opts["safety"] * self.dt_critical_damped
        elif dt > self.dt_critical_damped and not self.opts["unsafe_dt"]:
            raise BackendError(
                f"numba-explicit option dt = {dt:.4g} s is above the critical step {self.dt_critical_damped:.4g} s "
                f"(undamped {self.dt_critical:.4g} s, ρ_b = {rho:g}); allowed: dt ≤ {self.dt_critical_damped:.4g} s, "
                f"or pass --unsafe-dt to try it anyway")
        self.dt = dt
        self.opts["dt"] = dt
        self.am, self.beta, self.gamma = explicit_parameters(rho)
        self.cm = CompiledModel(m)
        self.minv = 1.0 / m.mass_vector
        self.rate_idx = np.array(RATE_INDEX, dtype=np.int64)
        # compile the loop on a throw-away copy of the state
        q, v = m.initial_state()
        Q, aux = self.cm.forces(q, v, m.controller.theta_start, 0.0)
        pairs = self.cm.neighbours
        _advance(q.copy(), v.copy(), np.zeros_like(q), Q.copy(), aux.copy(), self.minv, np.zeros(len(RATE_INDEX)),
                 self.rate_idx, 0.0, dt, dt, m.controller.theta_start, 0.0, 0.0, self.am, self.beta, self.gamma,
                 self.cm.private_args(), pairs, self.cm._pos_build.copy(), np.zeros(3, dtype=np.int64))

    def _start(self, q, v, t, theta):
        self.q, self.v, self.t = q.copy(), v.copy(), t
        self.Q, self.aux = self.cm.forces(self.q, self.v, theta, 0.0)
        self.a = self.Q * self.minv
        self.pairs = self.cm.neighbours
        self.pos_build = self.cm._pos_build.copy()
        self.counters = np.zeros(3, dtype=np.int64)
        self._omega = 0.0
        self.stats.force_evaluations += 1

    def _measure(self, theta, omega):
        Q, aux = self.cm.forces(self.q, self.v, theta, omega)
        self.stats.force_evaluations += 1
        return Q, aux

    def _advance(self, t_end, theta_a, omega):
        if omega != self._omega:  # drive rate jumps at a mode switch: forces with the new rate
            generalized_force(self.q, self.v, theta_a, omega, self.cm.args, self.pairs, self.Q, self.aux, False)
            self._omega = omega
        steps0 = int(self.counters[0])
        self.pairs, t = _advance(self.q, self.v, self.a, self.Q, self.aux, self.minv, self.work, self.rate_idx,
                                 self.t, t_end, self.dt, theta_a, omega, self.t, self.am, self.beta, self.gamma,
                                 self.cm.args, self.pairs, self.pos_build, self.counters)
        self.stats.steps = int(self.counters[0])
        self.stats.force_evaluations += int(self.counters[0]) - steps0
        self.stats.neighbour_rebuilds = int(self.counters[1]) + self.cm.n_rebuilds
        if self.counters[2]:
            self.t = t
            raise Divergence(Status.DIVERGED, t, "position or force became NaN or infinite",
                             f"dt = {self.dt:.4g} s vs critical {self.dt_critical_damped:.4g} s")
        self.t = t_end
