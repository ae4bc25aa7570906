"""Implicit HHT-α back end, as MSC.Adams integrates the paper's model (``numba-hht``).

Contract: Hilber–Hughes–Taylor α-method on ``M a = Q(q, v, t)`` (paper eq. 2):
``M a₊ = (1+α) Q(q₊, v₊) − α Q(qₙ, vₙ)`` with Newmark updates, ``β = (1−α)²/4``,
``γ = (1−2α)/2``, α ∈ [−1/3, 0] (Adams default −0.3).

Newton: damped modified Newton on the acceleration with the analytic tangent
``J = M − (1+α)(β h² K + γ h C)`` (``K = ∂Q/∂q``, ``C = ∂Q/∂v`` from the compiled kernels'
CSR data, assembled without scipy.sparse objects; a compiled dense LU up to
:data:`DENSE_LIMIT` DOF, SuperLU above). The factorisation is reused while the iteration
contracts (Deuflhard's natural monotonicity test) and refreshed when it does not. Along
the slip of a sliding contact the tangent uses the friction law's secant instead of its
zero slope (option ``friction_tangent``): with the exact slope, an iterate that slides is
thrown across the stick zone and cycles, which collapsed the step at contact onset.

Step control: local truncation error estimate ``e = (β − 1/6) h² (a₊ − aₙ)``
(Zienkiewicz & Xie 1991) against ``tol``·l with a PI controller (Gustafsson); ``dt``
fixes the step (failed Newton solves are retried in counted substeps). Forces and tangents
come from the compiled kernels, or from the numpy reference for checks (that path
always takes the exact friction tangent).
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit

from .base import Backend, BackendError, Capabilities, Divergence, Ladder, Option, Status, positive, register
from .kernels import jacobian_csr_data
from .layout import RATE_INDEX

__all__ = ["NumbaHHT", "make_evaluator"]

# Up to this many DOF the compiled dense LU beats SuperLU. Measured (tangent assembly +
# factorisation; ``macromol.benchmarks.speed.hht_factor_ms``, 2 shared cores):
# 49 DOF (16) dense 0.056 ms vs sparse 0.16 ms; 190 DOF (63) 0.56 vs 0.80 ms; 481 DOF (160)
# 9.9 vs 4.2 ms (one run, shared machine).
DENSE_LIMIT = 300

_MIN_DAMPING = 1.0 / 16.0  # smallest Newton damping factor before the step is retried smaller
_RATES = np.array(RATE_INDEX, dtype=np.int64)
_D_PAIR = 1  # the pair dissipation's place in the work vector (WORK_TERMS order)
_D_FRICTION = 3  # and the friction's


@njit(cache=True)
def _lu_factor(A, piv):
    """In-place LU with partial pivoting of the Fortran-ordered A (LAPACK getrf, unblocked).

    Compiled rather than LAPACK: the iteration matrix is small and ~90 % zeros here, and the
    column updates skip zero multipliers; threaded BLAS also stalls badly when the cores are
    shared (measured below, see DENSE_LIMIT). Returns 0, or k + 1 if U[k, k] is exactly zero
    (a solve then gives inf/NaN, and the Newton iteration fails as it should).
    """
    n = A.shape[0]
    info = 0
    for k in range(n):
        p = k
        amax = abs(A[k, k])
        for i in range(k + 1, n):
            v = abs(A[i, k])
            if v > amax:
                amax = v
                p = i
        piv[k] = p
        if p != k:
            for j in range(n):
                t = A[k, j]
                A[k, j] = A[p, j]
                A[p, j] = t
        d = A[k, k]
        if d == 0.0:
            if info == 0:
                info = k + 1
            continue
        inv = 1.0 / d
        for i in range(k + 1, n):
            A[i, k] *= inv
        for j in range(k + 1, n):
            akj = A[k, j]
            if akj != 0.0:
                for i in range(k + 1, n):
                    A[i, j] -= A[i, k] * akj
    return info


@njit(cache=True)
def _lu_solve(A, piv, b):
    """x with J x = b from the factors of :func:`_lu_factor` (column-oriented sweeps)."""
    n = A.shape[0]
    x = b.copy()
    for k in range(n):
        p = piv[k]
        if p != k:
            t = x[k]
            x[k] = x[p]
            x[p] = t
    for j in range(n):
        xj = x[j]
        if xj != 0.0:
            for i in range(j + 1, n):
                x[i] -= A[i, j] * xj
    for j in range(n - 1, -1, -1):
        x[j] /= A[j, j]
        xj = x[j]
        if xj != 0.0:
            for i in range(j):
                x[i] -= A[i, j] * xj
    return x


@njit(cache=True)
def _dense_iteration_matrix(J, mass, indptr, indices, dK, dC, c, bK, bC):
    """J = diag(mass) − c (bK K + bC C), K and C given as CSR data on one (duplicate-free) pattern."""
    J[:, :] = 0.0
    for i in range(mass.shape[0]):
        for p in range(indptr[i], indptr[i + 1]):
            J[i, indices[p]] = -(c * (bK * dK[p] + bC * dC[p]))
        J[i, i] += mass[i]


@njit(cache=True)
def _sparse_iteration_data(out, diag, mass, dK, dC, c, bK, bC):
    """CSR data of J = diag(mass) − c (bK K + bC C) on K's pattern (``diag``: the slots of (i, i))."""
    for p in range(out.shape[0]):
        out[p] = -(c * (bK * dK[p] + bC * dC[p]))
    for i in range(mass.shape[0]):
        out[diag[i]] += mass[i]


def _warm_up():
    """Compile (or load from numba's cache) the assembly kernels with the argument types used."""
    idx = np.zeros(3, dtype=np.int32)
    idx[1:] = (1, 2)
    two = np.ones(2)
    J = np.zeros((2, 2), order="F")
    _dense_iteration_matrix(J, two, idx, idx[:2], two, two, 1.0, 1.0, 1.0)
    piv = np.zeros(2, dtype=np.int64)
    _lu_factor(J, piv)
    _lu_solve(J, piv, two)
    one = np.ones(1)
    _sparse_iteration_data(np.zeros(1), np.zeros(1, dtype=np.int64), one, one, one, 1.0, 1.0, 1.0)


def _diagonal_slots(indices, indptr):
    """Slot of entry (i, i) in each CSR row, or None if some diagonal entry is not stored."""
    n = len(indptr) - 1
    rows = np.repeat(np.arange(n), np.diff(indptr))
    hit = np.flatnonzero(indices == rows)
    if len(hit) != n:
        return None
    return hit.astype(np.int64)


def make_evaluator(model, kind: str):
    """The force evaluator a back end steps with: "compiled" (numba kernels) or "reference" (numpy)."""
    if kind == "reference":
        from .reference import ReferenceEvaluator

        return ReferenceEvaluator(model)
    from .kernels import CompiledModel

    return CompiledModel(model)


@register
class NumbaHHT(Backend):
    """HHT-α with Newton on the analytic sparse tangent and LTE-based adaptive steps."""

    name = "numba-hht"
    capabilities = Capabilities(kind="implicit", order=2, adaptive=True, native_events=False, uses_jacobian=True, knob="tol")
    colour, marker = "#1f77b4", "o"
    verify_ladder = Ladder("dt", (4e-5, 2e-5, 1e-5))
    work_precision_ladder = Ladder("tol", (3e-2, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7))
    options = {
        "tol": Option(1e-4, lambda x: 0 < x < 1, "a number in (0, 1)", "local truncation error per step, relative to the lattice spacing"),
        "dt": Option(None, positive, "a step > 0 s", "fixed step: turns the error control off"),
        "alpha": Option(-0.3, lambda a: -1 / 3 - 1e-12 <= a <= 0, "a number in [-1/3, 0]", "HHT α (numerical damping; Adams default −0.3)"),
        "min_dt": Option(1e-12, positive, "a step > 0 s", "smallest step before the run stops"),
        "max_dt": Option(None, positive, "a step > 0 s", "largest step (default: the control interval)"),
        "newton_tol": Option(1e-3, lambda x: 0 < x < 1, "a number in (0, 1)", "Newton stops when the position correction is below newton_tol × the step's error allowance"),
        "max_newton": Option(15, lambda n: n >= 1, "an integer ≥ 1", "Newton iterations before the step is retried smaller", convert=int),
        "friction_tangent": Option("secant", lambda s: s in ("secant", "exact"), "'secant' or 'exact'",
                                   "Newton tangent of the friction law along the slip: the larger of its slope and secant, or the exact slope", convert=str),
        "evaluator": Option("compiled", lambda s: s in ("compiled", "reference"), "'compiled' or 'reference'", "force kernels", convert=str),
    }

    def _prepare(self):
        m = self.model
        if m.contact.has_stick and len(m.contacts.particle) and self.opts["evaluator"] != "compiled":
            raise BackendError("numba-hht option evaluator = 'reference' cannot run the elastic-stick friction "
                               "(contact.friction_law = 'elastic-stick'): the numpy reference has no step history for the "
                               "contacts' stick displacement; allowed: evaluator = 'compiled'")
        if m.bonds is not None and self.opts["evaluator"] != "compiled":
            raise BackendError("numba-hht option evaluator = 'reference' cannot run the slider law (material.law = 'slider'): "
                               "the numpy reference has no step history for the bonds' slip; allowed: evaluator = 'compiled'")
        self.ev = make_evaluator(m, self.opts["evaluator"])
        q, v = m.initial_state()
        th = m.controller.theta_start
        self.ev.forces(q, v, th, 0.0)  # compile
        self.ev.jacobian(q, v, th, 0.0)
        self.M = np.ascontiguousarray(m.mass_vector, dtype=np.float64)
        self._compiled = self.opts["evaluator"] == "compiled"
        self._pattern_key = None
        self._Jdense = None  # the dense iteration matrix, allocated once (ndof ≤ DENSE_LIMIT)
        a = self.opts["alpha"]
        self.alpha, self.beta, self.gamma = a, (1 - a) ** 2 / 4, (1 - 2 * a) / 2
        # LTE weights: metres for particle DOF, the grip half-width for the rotor angle
        self.weight = np.ones(m.ndof)
        if m.rotor is not None:
            self.weight[m.rotor_dof] = m.lattice.width / 2
        self.length_scale = m.lattice.spacing
        if self._compiled:
            _warm_up()
            secant = 1.0 if self.opts["friction_tangent"] == "secant" else 0.0
            self._tangent_args = self.ev.args._replace(c_secant=secant)

    def _start(self, q, v, t, theta):
        self.q, self.v, self.t = q.copy(), v.copy(), t
        self._slip = getattr(self.ev, "has_slip", False)
        if self._slip:  # slider law: the bonds' slip starts at zero at this state, or at a restart's
            self.ev.reset_slip(self.q, theta, getattr(self, "start_slip", None))
        self._stick = getattr(self.ev, "has_stick", False)
        if self._stick:  # elastic-stick friction: the contacts' ξ starts at zero, or at a restart's
            self.ev.reset_stick(self.q, theta, getattr(self, "start_stick", None))
        self.Q, self.aux = self.ev.forces(self.q, self.v, theta, 0.0)
        self.stats.force_evaluations += 1
        self.a = self.Q / self.M
        # first trial step: a tenth of the explicit critical step (the controller grows it)
        self.h = self.opts["dt"] or min(self.opts["max_dt"] or np.inf, 0.1 * self.model.critical_time_step()["critical_dt"])
        self.lu = None
        self.lu_h = None
        self._omega = 0.0
        self._substep = False
        self._rejected = False
        self._err_prev = 1.0
        self._newton_iters = 1
        self._fail = "newton"

    def slip_state(self):
        return self.ev.slip if getattr(self, "_slip", False) else None

    def stick_state(self):
        return self.ev.stick if getattr(self, "_stick", False) else None

    def _measure(self, theta, omega):
        Q, aux = self.ev.forces(self.q, self.v, theta, omega)
        self.stats.force_evaluations += 1
        return Q, aux

    # ---- one step -------------------------------------------------------------------------
    def _factor(self, q1, v1, th1, omega, h):
        """Factorise the iteration matrix ``J = M − (1+α)(β h² K + γ h C)`` at (q1, v1)."""
        self.stats.jacobian_evaluations += 1
        self.stats.factorizations += 1
        c, bK, bC = 1.0 + self.alpha, self.beta * h * h, self.gamma * h
        n = self.model.ndof
        dense = n <= DENSE_LIMIT
        self.lu_h = h
        if not self._compiled:
            K, C = self.ev.jacobian(q1, v1, th1, omega)
            J = (sp.diags(self.M) - c * (bK * K + bC * C)).tocsr()
            if dense:
                self._dense_factor(np.asfortranarray(J.toarray()))
            else:
                self._sparse_factor(J.data, J.indices, J.indptr)
            return
        # compiled kernels: the CSR data of K and C straight into J's storage (no scipy.sparse
        # objects); the pattern is cached per neighbour-list build, which may happen here
        ev = self.ev
        q1 = np.ascontiguousarray(q1, dtype=np.float64)
        v1 = np.ascontiguousarray(v1, dtype=np.float64)
        th1, omega = float(th1), float(omega)
        if not (ev.update_neighbours(q1, th1) and math.isfinite(th1)):
            self.lu = lambda r: np.full(np.shape(r), np.nan)  # a non-finite state: Newton fails
            return
        key, index, indices, indptr = ev.jacobian_pattern(q1, v1, th1, omega)
        if key != self._pattern_key:
            self._pattern_key = key
            self._dK = np.empty(len(indices))
            self._dC = np.empty(len(indices))
            self._diag = _diagonal_slots(indices, indptr)
        dK, dC = self._dK, self._dC
        jacobian_csr_data(q1, v1, th1, omega, self._tangent_args, ev.neighbours, index, dK, dC)
        ev.pair_evaluations += len(ev.neighbours)
        if dense:
            if self._Jdense is None:
                self._Jdense = np.zeros((n, n), order="F")
            J = self._Jdense
            _dense_iteration_matrix(J, self.M, indptr, indices, dK, dC, c, bK, bC)
            self._dense_factor(J)
        elif self._diag is not None:
            data = np.empty(len(indices))
            _sparse_iteration_data(data, self._diag, self.M, dK, dC, c, bK, bC)
            self._sparse_factor(data, indices, indptr)
        else:  # a pattern without some diagonal entry (not made by the kernels): via scipy
            shape = (n, n)
            K = sp.csr_matrix((dK, indices, indptr), shape=shape)
            C = sp.csr_matrix((dC, indices, indptr), shape=shape)
            J = (sp.diags(self.M) - c * (bK * K + bC * C)).tocsr()
            self._sparse_factor(J.data, J.indices, J.indptr)

    def _dense_factor(self, J):
        """LU of the Fortran-ordered J in place (compiled, see :func:`_lu_factor`)."""
        piv = np.empty(J.shape[0], dtype=np.int64)
        _lu_factor(J, piv)
        self.lu = lambda r: _lu_solve(J, piv, r)

    def _sparse_factor(self, data, indices, indptr):
        """SuperLU of J from its CSR arrays: read as CSC they are Jᵀ, so solve with trans='T'."""
        n = len(indptr) - 1
        lu = spla.splu(sp.csc_matrix((data, indices, indptr), shape=(n, n)))
        self.lu = lambda r: lu.solve(r, trans="T")

    def _try_step(self, h, theta_a, omega, t_a):
        """Newton solve of one HHT step: (q1, v1, a1, Q1, aux1), or None if it failed.

        Damped modified Newton on the acceleration. A correction is accepted when the next
        one (same tangent) is smaller by the natural monotonicity test (Deuflhard):
        ``|Δa_{k+1}| ≤ (1 − λ/4) |Δa_k|``. When it is not, an old tangent is refreshed at the
        last accepted iterate; a fresh one has its step halved (λ) — this is what makes the
        iteration converge where the friction law saturates (Newton on a sigmoid overshoots
        and cycles). A tangent is also refreshed when the contraction is slow (θ > 1/2).
        On failure ``self._fail`` says why: "newton" (no convergence) or ("lte", err) when
        the iterates already prove the step's error estimate exceeds the tolerance.
        """
        al, be, ga = self.alpha, self.beta, self.gamma
        qn, vn, an = self.q, self.v, self.a
        t1 = self.t + h
        th1 = theta_a + omega * (t1 - t_a)
        bh2, gh, c1 = be * h * h, ga * h, 1.0 + al
        q_pred = qn + h * vn + h * h * (0.5 - be) * an
        v_pred = vn + h * (1 - ga) * an
        base = al * self.Q  # the constant part of the residual M a − (1+α) Q₊ + α Qₙ
        M, w, ev, stats = self.M, self.weight, self.ev, self.stats
        fixed = self.opts["dt"] is not None
        allowance = (self.opts["tol"] if not fixed else 1e-6) * self.length_scale
        target = self.opts["newton_tol"] * allowance
        max_newton = self.opts["max_newton"]
        # LTE of an iterate, relative to the tolerance: c h² |a − aₙ| / (tol l)
        lte_scale = abs(be - 1.0 / 6.0) * h * h / allowance
        self._fail = "newton"

        def residual(a):
            Q1, _ = ev.forces(q_pred + bh2 * a, v_pred + gh * a, th1, omega)
            stats.force_evaluations += 1
            stats.newton_iterations += 1
            return M * a - c1 * Q1 + base

        def correction(R):
            da = -self.lu(R)
            return da, bh2 * float(np.max(np.abs(da) * w))

        a = self._newton_start(h)
        # modified Newton: a tangent factorised for a step within ±30 % still converges
        fresh = self.lu is None or abs(h / self.lu_h - 1.0) > 0.3
        if fresh:
            self._factor(q_pred + bh2 * a, v_pred + gh * a, th1, omega, h)
        R = residual(a)
        da, corr = correction(R)
        if not math.isfinite(corr) and not fresh:
            self._factor(q_pred + bh2 * a, v_pred + gh * a, th1, omega, h)
            fresh = True
            da, corr = correction(R)
        if not math.isfinite(corr):
            return None
        lam, theta, iters = 1.0, 1.0, 1
        while corr > target:
            if iters >= max_newton:
                return None
            step = lam  # Newton damping λ
            trial = a + step * da
            R_t = residual(trial)
            iters += 1
            da_t, corr_t = correction(R_t)
            if corr_t <= (1.0 - 0.25 * step) * corr:  # false for NaN too
                theta = corr_t / corr
                a, R, da, corr = trial, R_t, da_t, corr_t
                if not fixed and theta < 0.9:
                    # the solution is within corr θ/(1−θ)/... of this iterate: if even that bound
                    # is past the error control, the step is lost whatever Newton does next
                    err_lo = lte_scale * float(np.max(np.abs(a - an) * w)) - (abs(be - 1.0 / 6.0) / be) * corr / (1.0 - theta) / allowance
                    if err_lo > 2.0:
                        self._fail = ("lte", err_lo)
                        return None
                if corr > target and (theta > 0.5 or step < 1.0):
                    # slow contraction (contact onset, an old tangent): refresh it at the iterate
                    self._factor(q_pred + bh2 * a, v_pred + gh * a, th1, omega, h)
                    da, corr = correction(R)
                    if not math.isfinite(corr):
                        return None
                    fresh = True
                else:
                    fresh = False
                lam = min(1.0, 2.0 * lam)
            elif not fresh:
                # an old tangent does not contract here: refresh it at the last accepted iterate
                self._factor(q_pred + bh2 * a, v_pred + gh * a, th1, omega, h)
                da, corr = correction(R)
                if not math.isfinite(corr):
                    return None
                fresh, lam = True, 1.0
            else:
                lam *= 0.5
                if lam < _MIN_DAMPING:
                    return None
        a = a + da
        self._newton_iters = iters
        q1 = q_pred + bh2 * a
        v1 = v_pred + gh * a
        Q1, aux1 = ev.forces(q1, v1, th1, omega)
        stats.force_evaluations += 1
        return q1, v1, a, Q1, aux1

    def _newton_start(self, h):
        """Starting acceleration of Newton: aₙ (the Newmark predictor)."""
        return self.a.copy()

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
        nmax = self.opts["max_newton"]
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
                self._rejected = True
                if not fixed and isinstance(self._fail, tuple):
                    # the Newton iterates already bound the error estimate from below
                    err = self._fail[1]
                    self.h = h * min(0.9, max(0.2, 0.9 * err ** (-1.0 / 3.0)))
                    if self.h < min_dt:
                        raise Divergence(Status.STEP_TOO_SMALL, self.t, "local truncation error",
                                         f"error {err:.3g}× tol at dt = {h:.3g} s (min_dt = {min_dt:.3g} s)")
                    continue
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
                if err > 1.0:
                    self.stats.rejected_steps += 1
                    self._rejected = True
                    factor = 0.9 * err ** (-1.0 / 3.0)
                    self.h = h * min(0.9, max(0.2, factor))
                    if self.h < min_dt:
                        raise Divergence(Status.STEP_TOO_SMALL, self.t, "local truncation error",
                                         f"error {err:.3g}× tol at dt = {h:.3g} s (min_dt = {min_dt:.3g} s)")
                    continue
                # PI control (Gustafsson): the error history damps the step-size oscillation;
                # fewer growth after a hard Newton solve (RADAU5) and none right after a rejection
                safety = 0.9 * (2 * nmax + 1) / (2 * nmax + self._newton_iters)
                e = max(err, 1e-10)
                factor = safety * e ** (-0.7 / 3.0) * self._err_prev ** (0.4 / 3.0)
                self._err_prev = e
                factor = min(1.0 if self._rejected else 2.0, max(0.2, factor))
                self._rejected = False
                # keep the factorised tangent when the change is small
                new_h = h * factor
                if h == h_nominal or new_h < h:
                    self.h = new_h if abs(new_h / h - 1.0) > 0.2 else h
            # accept; after a substep the fixed step grows back
            if fixed and self._substep:
                self.h = min(2.0 * h, self.opts["dt"])
                self._substep = self.h < self.opts["dt"]
            rates_n = self.aux[_RATES]
            rates_1 = aux1[_RATES]
            self.work += 0.5 * h * (rates_n + rates_1)
            self.q, self.v, self.a, self.Q, self.aux = q1, v1, a1, Q1, aux1
            if self._slip:  # the last evaluation (_try_step's, at q1) holds the bonds' λ₁
                self.work[_D_PAIR] += self.ev.commit_slip()
            if self._stick:  # and the contacts' ξ₁ (the stick–slip's step dissipation joins D_friction)
                self.work[_D_FRICTION] += self.ev.commit_stick()
            self.t += h
            self.stats.steps += 1
        self.t = t_end
        self.stats.neighbour_rebuilds = int(getattr(self.ev, "n_rebuilds", 0))
