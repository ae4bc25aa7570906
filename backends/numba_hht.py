"""Implicit HHT-α back end, as MSC.Adams integrates the paper's model (``numba-hht``).

Contract: Hilber–Hughes–Taylor α-method on ``M a = Q(q, v, t)`` (paper eq. 2):
``M a₊ = (1+α) Q(q₊, v₊) − α Q(qₙ, vₙ)`` with Newmark updates, ``β = (1−α)²/4``,
``γ = (1−2α)/2``, α ∈ [−1/3, 0] (Adams default −0.3). Newton iterations on the analytic
tangent ``M − (1+α)(β h² K + γ h C)`` (modified Newton: the factorisation is reused while it
converges), and step control on the local truncation error estimate
``e = (β − 1/6) h² (a₊ − aₙ)`` (Zienkiewicz & Xie 1991) against ``tol``·l; ``dt`` fixes the step.
Forces and tangents come from the compiled kernels (or the numpy reference, for checks).
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .base import Backend, Capabilities, Divergence, Option, Status, register
from .layout import RATE_INDEX

__all__ = ["NumbaHHT", "make_evaluator"]

DENSE_LIMIT = 300  # below this many DOF a dense LU beats a sparse one


def make_evaluator(model, kind: str):
    """The force evaluator a back end steps with: "compiled" (numba kernels) or "reference" (numpy)."""
    if kind == "reference":
        from .reference import ReferenceEvaluator

        return ReferenceEvaluator(model)
    from .kernels import CompiledModel

    return CompiledModel(model)


def _positive(x):
    return x > 0


@register
class NumbaHHT(Backend):
    """HHT-α with Newton on the analytic sparse tangent and LTE-based adaptive steps."""

    name = "numba-hht"
    capabilities = Capabilities(kind="implicit", order=2, adaptive=True, native_events=False, uses_jacobian=True, knob="tol")
    options = {
        "tol": Option(1e-4, lambda x: 0 < x < 1, "a number in (0, 1)", "local truncation error per step, relative to the lattice spacing"),
        "dt": Option(None, _positive, "a step > 0 s", "fixed step: turns the error control off"),
        "alpha": Option(-0.3, lambda a: -1 / 3 - 1e-12 <= a <= 0, "a number in [-1/3, 0]", "HHT α (numerical damping; Adams default −0.3)"),
        "min_dt": Option(1e-12, _positive, "a step > 0 s", "smallest step before the run stops"),
        "max_dt": Option(None, _positive, "a step > 0 s", "largest step (default: the control interval)"),
        "newton_tol": Option(1e-3, lambda x: 0 < x < 1, "a number in (0, 1)", "Newton stops when the position correction is below newton_tol × the step's error allowance"),
        "max_newton": Option(15, lambda n: n >= 1, "an integer ≥ 1", "Newton iterations before the step is retried smaller", convert=int),
        "evaluator": Option("compiled", lambda s: s in ("compiled", "reference"), "'compiled' or 'reference'", "force kernels", convert=str),
    }

    def _prepare(self):
        m = self.model
        self.ev = make_evaluator(m, self.opts["evaluator"])
        q, v = m.initial_state()
        th = m.controller.theta_start
        self.ev.forces(q, v, th, 0.0)  # compile
        self.ev.jacobian(q, v, th, 0.0)
        self.M = m.mass_vector
        a = self.opts["alpha"]
        self.alpha, self.beta, self.gamma = a, (1 - a) ** 2 / 4, (1 - 2 * a) / 2
        # LTE weights: metres for particle DOF, the grip half-width for the rotor angle
        self.weight = np.ones(m.ndof)
        if m.rotor is not None:
            self.weight[m.rotor_dof] = m.lattice.width / 2
        self.length_scale = m.lattice.spacing

    def _start(self, q, v, t, theta):
        self.q, self.v, self.t = q.copy(), v.copy(), t
        self.Q, self.aux = self.ev.forces(self.q, self.v, theta, 0.0)
        self.stats.force_evaluations += 1
        self.a = self.Q / self.M
        self.h = self.opts["dt"] or min(self.opts["max_dt"] or np.inf, 0.01 * self.model.critical_time_step()["critical_dt"] * 10)
        self.lu = None
        self.lu_h = None
        self._omega = 0.0
        self._substep = False

    def _measure(self, theta, omega):
        Q, aux = self.ev.forces(self.q, self.v, theta, omega)
        self.stats.force_evaluations += 1
        return Q, aux

    # ---- one step -------------------------------------------------------------------------
    def _factor(self, q1, v1, th1, omega, h):
        K, C = self.ev.jacobian(q1, v1, th1, omega)
        self.stats.jacobian_evaluations += 1
        c = 1.0 + self.alpha
        J = sp.diags(self.M) - c * (self.beta * h * h * K + self.gamma * h * C)
        if J.shape[0] <= DENSE_LIMIT:
            lu = sla.lu_factor(J.toarray(), check_finite=False)
            solve = lambda r: sla.lu_solve(lu, r, check_finite=False)
        else:
            lu = spla.splu(J.tocsc())
            solve = lu.solve
        self.stats.factorizations += 1
        self.lu, self.lu_h = solve, h

    def _try_step(self, h, theta_a, omega, t_a):
        """Newton solve of one HHT step; returns (q1, v1, a1, Q1, aux1) or None if it failed."""
        al, be, ga = self.alpha, self.beta, self.gamma
        qn, vn, an, Qn = self.q, self.v, self.a, self.Q
        t1 = self.t + h
        th1 = theta_a + omega * (t1 - t_a)
        q_pred = qn + h * vn + h * h * (0.5 - be) * an
        v_pred = vn + h * (1 - ga) * an
        a = an.copy()
        allowance = (self.opts["tol"] if self.opts["dt"] is None else 1e-6) * self.length_scale
        target = self.opts["newton_tol"] * allowance
        refreshed = False
        # modified Newton: a tangent factorised for a step within ±30 % still converges
        if self.lu is None or abs(h / self.lu_h - 1.0) > 0.3:
            self._factor(q_pred + h * h * be * a, v_pred + h * ga * a, th1, omega, h)
            refreshed = True
        prev = np.inf
        growing = 0
        for it in range(self.opts["max_newton"]):
            q1 = q_pred + h * h * be * a
            v1 = v_pred + h * ga * a
            Q1, _ = self.ev.forces(q1, v1, th1, omega)
            self.stats.force_evaluations += 1
            self.stats.newton_iterations += 1
            R = self.M * a - (1 + al) * Q1 + al * Qn
            da = -self.lu(R)
            a = a + da
            corr = be * h * h * float(np.max(np.abs(da) * self.weight))
            if not math.isfinite(corr):
                return None
            if corr <= target:
                q1 = q_pred + h * h * be * a
                v1 = v_pred + h * ga * a
                Q1, aux1 = self.ev.forces(q1, v1, th1, omega)
                self.stats.force_evaluations += 1
                return q1, v1, a, Q1, aux1
            growing = growing + 1 if corr > prev else 0
            if growing >= 3:
                return None  # diverging: retry with a smaller step
            if corr > 0.5 * prev:
                # slow convergence (contact onset, an old tangent): refresh it at the iterate
                self._factor(q_pred + h * h * be * a, v_pred + h * ga * a, th1, omega, h)
            prev = corr
        return None

    def _advance(self, t_end, theta_a, omega):
        t_a = self.t
        if omega != self._omega:
            # the drive rate jumps at a mode switch: restart the step history (forces, rates)
            # with the new rate so neither the HHT average nor the work integrals mix them
            self.Q, self.aux = self.ev.forces(self.q, self.v, theta_a, omega)
            self.stats.force_evaluations += 1
            self._omega = omega
        fixed = self.opts["dt"] is not None
        max_dt = self.opts["max_dt"] or (t_end - t_a)
        min_dt = self.opts["min_dt"]
        tol_len = self.opts["tol"] * self.length_scale
        c_lte = abs(self.beta - 1.0 / 6.0)
        while self.t < t_end - 1e-15 * max(1.0, t_end):
            if fixed and not self._substep:
                self.h = self.opts["dt"]
            h_nominal = min(self.h, max_dt)
            remaining = t_end - self.t
            h = min(h_nominal, remaining)
            if remaining - h < 1e-3 * h_nominal:  # do not leave a sliver at the control instant
                h = remaining
            res = self._try_step(h, theta_a, omega, t_a)
            if res is None:
                self.stats.rejected_steps += 1
                self.lu = None
                # fixed-step mode too retries a failed step in substeps (counted as rejected)
                self.h = 0.25 * h
                self._substep = fixed
                if self.h < min_dt:
                    raise Divergence(Status.NEWTON_FAILED, self.t, "Newton iteration",
                                     f"no convergence even at dt = {h:.3g} s (min_dt = {min_dt:.3g} s)")
                continue
            q1, v1, a1, Q1, aux1 = res
            if not fixed:
                lte = c_lte * h * h * float(np.max(np.abs(a1 - self.a) * self.weight))
                err = lte / tol_len
                factor = 0.9 * err ** (-1.0 / 3.0) if err > 0 else 2.0
                if err > 1.0:
                    self.stats.rejected_steps += 1
                    self.h = h * min(0.9, max(0.2, factor))
                    if self.h < min_dt:
                        raise Divergence(Status.STEP_TOO_SMALL, self.t, "local truncation error",
                                         f"error {err:.3g}× tol at dt = {h:.3g} s (min_dt = {min_dt:.3g} s)")
                    continue
                # grow cautiously; keep the factorised tangent when the change is small
                new_h = h * min(2.0, max(0.2, factor))
                if h == h_nominal or new_h < h:
                    self.h = new_h if abs(new_h / h - 1.0) > 0.2 else h
            # accept; after a substep the fixed step grows back
            if fixed and self._substep:
                self.h = min(2.0 * h, self.opts["dt"])
                self._substep = self.h < self.opts["dt"]
            rates_n = self.aux[list(RATE_INDEX)]
            rates_1 = aux1[list(RATE_INDEX)]
            self.work += 0.5 * h * (rates_n + rates_1)
            self.q, self.v, self.a, self.Q, self.aux = q1, v1, a1, Q1, aux1
            self.t += h
            self.stats.steps += 1
        self.t = t_end
        self.stats.neighbour_rebuilds = int(getattr(self.ev, "n_rebuilds", 0))
