"""Explicit generalized-α back end (Hulbert & Chung 1996), compiled loop (``numba-explicit``).

Contract: ``M [(1−α_m) a₊ + α_m aₙ] = Q(qₙ, vₙ, tₙ)`` with Newmark updates
``q₊ = qₙ + h vₙ + h²((½−β) aₙ + β a₊)``, ``v₊ = vₙ + h((1−γ) aₙ + γ a₊)`` and
``α_m = (2ρ_b − 1)/(1 + ρ_b)``, ``β = (5 − 3ρ_b)/((1 + ρ_b)²(2 − ρ_b))``, ``γ = 3/2 − α_m``:
second order, spectral radius ρ_b at the bifurcation; ρ_b = 1 is the central-difference
method. Stable for ``h ω_max ≤ Ω_s(ρ_b)``. The whole stretch between two control instants
runs in one compiled loop (forces, Verlet-list refresh, work integrals); the knob is ``dt``.

Damping forces need a velocity the explicit update has not produced yet. They take the
midpoint velocity v₋½ = (qₙ − qₙ₋₁)/h extrapolated to tₙ, 1.5 v₋½ − 0.5 v₋₃⁄₂ (default,
``damping_velocity="extrapolated"``, second order: observed 2.01–2.02 on the damped free
vibration of ``macromol verify convergence``) or v₋½ itself (``"lagged"``, central
difference's rule, first order: observed 1.04–1.07). The damped critical step is each
rule's own, the smallest Ω_s(ζ)/ω over the modes with Ω_s(ζ) from the amplification matrix
of the scheme as coded (:func:`damped_stability_limit`): 3.07e-7 s (extrapolated) vs
3.29e-7 s (lagged) on 16; runs blow up between 1.0× and 1.05× of it in both.

Friction (the regularised law; the elastic-stick law of core.stick needs none of this: its
spring is stiffness, κ times the normal contact's, and enters the critical step as such, and
its ξ is updated contact by contact from the step's positions): the regularised Coulomb law acts, in stick, as a damper of up to 1.5 μ Fn / v_s —
at the contact forces of this problem some 10⁷ N·s/m, which no explicit step carries (the
stable step would be ~1e-11 s). So friction alone is integrated implicitly, particle by
particle (backward Euler on the slip): with the other forces of the step known, the slip
speed s₊ at the end of the step solves ``s₊ + κ Fn μ(s₊) = s*`` (s* the slip the step would
give without friction, κ = γ h / (m (1 − α_m))), and the friction force is ``Fn μ(s₊)``
against the predicted slip. It is the reference law evaluated at the end of the step, stable
for any stiction velocity, and tends to the explicit one as h → 0.
"""
from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from .base import Backend, BackendError, Capabilities, Divergence, Ladder, Option, Status, register
from .kernels import (AUX_CONTACT_TORQUE_LEFT, AUX_CONTACT_TORQUE_RIGHT, AUX_D_FRICTION, AUX_DRIVE_TORQUE,
                      AUX_DRIVEN_POWER, AUX_KE, N_AUX, CompiledModel, generalized_force, refresh_neighbours, slider_commit,
                      stick_commit)
from .layout import RATE_INDEX

__all__ = ["NumbaExplicit", "explicit_parameters", "stability_limit", "explicit_step"]


def explicit_parameters(rho_b: float):
    """(α_m, β, γ) of the explicit generalized-α method for spectral radius ρ_b (Hulbert & Chung 1996)."""
    am = (2.0 * rho_b - 1.0) / (1.0 + rho_b)
    beta = (5.0 - 3.0 * rho_b) / ((1.0 + rho_b) ** 2 * (2.0 - rho_b))
    gamma = 1.5 - am
    return am, beta, gamma


def _spectral_radius(rho_b: float, Omega: float, zeta: float = 0.0, extrapolate: bool = True) -> float:
    """Spectral radius of one step of the scheme as coded in :func:`_advance`, h = 1, on
    ``q'' = −Ω² q − 2ζΩ v_d``: state (q, v, a, f, v_{n−1/2}), with f the force of the step's
    start and v_d the damping velocity (lagged midpoint, or its extrapolation to t_{n+1})."""
    am, beta, gamma = explicit_parameters(rho_b)
    c = 2.0 * zeta * Omega
    A = np.zeros((5, 5))
    for j in range(5):
        q, v, a, f, vm_prev = np.eye(5)[j]
        an = (f - am * a) / (1 - am)
        q1 = q + v + (0.5 - beta) * a + beta * an
        v1 = v + (1 - gamma) * a + gamma * an
        vm = q1 - q
        vd = 1.5 * vm - 0.5 * vm_prev if extrapolate else vm
        A[:, j] = (q1, v1, an, -Omega * Omega * q1 - c * vd, vm)
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def damped_stability_limit(rho_b: float, zeta: float, extrapolate: bool = True) -> float:
    """Ω_s(ζ) = h ω at the stability limit of a mode with damping ratio ζ, by bisection on
    the amplification matrix of the scheme (:func:`_spectral_radius`)."""
    lo, hi = 0.0, stability_limit(rho_b) * 1.001
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if _spectral_radius(rho_b, mid, zeta, extrapolate) <= 1.0 + 1e-8:
            lo = mid
        else:
            hi = mid
    return lo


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
def pressed_contact(m, c, th, om):
    """Grip contact ``c``'s normal state from the particle rows of ``m.state`` (positions,
    velocities), its face turned by θ at rate ω: ``(Fn, ex, ey, ez, gy, gz, vrx, vry, vrz, ddot)``
    — the IMPACT normal force (core.contact, DESIGN §4), the face normal in the world, the
    rotation's lever (−z, y), the velocity relative to the face and its normal part. ``Fn = 0``
    where the particle is off its face or the contact would pull: no friction there.

    The start of the implicit friction of this back end and of LAMMPS' socket callback.
    """
    st = m.state
    p = m.c_particle[c]
    ca = math.cos(th)
    sa = math.sin(th)
    nx, ny, nz = m.c_normal[c, 0], m.c_normal[c, 1], m.c_normal[c, 2]
    ex_, ey_, ez_ = nx, ca * ny - sa * nz, sa * ny + ca * nz
    px, py, pz = st[p, 0], st[p, 1], st[p, 2]
    gy, gz = -pz, py
    vrx, vry, vrz = st[p, 3], st[p, 4] - om * gy, st[p, 5] - om * gz
    ddot = ex_ * vrx + ey_ * vry + ez_ * vrz
    delta = ex_ * px + ey_ * py + ez_ * pz + m.c_radius - m.c_offset[c]
    Fn = 0.0
    if delta > 0.0:
        D = min(delta / m.c_depth, 1.0)
        raw = m.c_k * delta**m.c_exp + m.c_damp * D * D * (3.0 - 2.0 * D) * ddot
        if raw > 0.0:
            Fn = raw
    return Fn, ex_, ey_, ez_, gy, gz, vrx, vry, vrz, ddot


@njit(cache=True, fastmath=False)
def implicit_friction(Fn, wx, wy, wz, ex_, ey_, ez_, kFn, mu, vs):
    """The regularised Coulomb force ``−Fn μ STEP(s₊, 0, 0, v_s, 1) t̂`` (core.contact) at the
    slip s₊ after the step: ``(w_x, w_y, w_z)`` is the predicted velocity relative to the face
    without friction, ``kFn`` its step coefficient (slip_after_step). ``(0, 0, 0)`` at no slip."""
    wn = ex_ * wx + ey_ * wy + ez_ * wz
    tx, ty, tz = wx - wn * ex_, wy - wn * ey_, wz - wn * ez_
    s_star = math.sqrt(tx * tx + ty * ty + tz * tz)
    if s_star <= 0.0:
        return 0.0, 0.0, 0.0
    s_new = slip_after_step(s_star, kFn, mu, vs)
    if s_new < vs:
        d = s_new / vs
        F = Fn * mu * d * d * (3.0 - 2.0 * d)
    else:
        F = Fn * mu
    return -F * tx / s_star, -F * ty / s_star, -F * tz / s_star


@njit(cache=True, fastmath=False)
def slip_after_step(s_star, kFn, mu, vs):
    """Solve ``s + κ Fn μ STEP(s, 0, 0, v_s, 1) = s*`` for s ∈ [0, s*] (monotone: Newton + bisection)."""
    if s_star <= 0.0:
        return 0.0
    lo, hi = 0.0, s_star
    s = s_star
    for _ in range(60):
        if s < vs:
            d = s / vs
            g = s + kFn * mu * d * d * (3.0 - 2.0 * d) - s_star
            dg = 1.0 + kFn * mu * 6.0 * d * (1.0 - d) / vs
        else:
            g = s + kFn * mu - s_star
            dg = 1.0
        if g > 0.0:
            hi = s
        else:
            lo = s
        step = g / dg
        s_new = s - step
        if not (lo <= s_new <= hi):
            s_new = 0.5 * (lo + hi)
        if abs(s_new - s) <= 1e-15 * (s_star + vs):
            return s_new
        s = s_new
    return s


@njit(cache=True, fastmath=False)
def step_force(q, v, v_lag, a, theta_R, omega_R, m, mu, pairs, Q, aux, with_energy, h, am, gamma):
    """Generalised force of one explicit step at (q, v): every force of the kernel (its
    friction switched off: ``m.c_mu`` must be 0), then friction per contact, implicit on the
    slip (module docstring), added to Q, the grip torques, the driven power and D_friction."""
    # velocity-dependent forces (pair and contact damping, the grip damper) at v_lag, built
    # from midpoint velocities (q_n − q_{n−1})/h by _advance: with v_n the scheme is the
    # leapfrog rule for a decay, which is unstable at any step (measured: the 160 lattice
    # blows up from rest at 0.4× the critical step); the midpoint velocity itself is central
    # difference's v_{n−1/2} (first order); extrapolated to t_n it is second order
    generalized_force(q, v_lag, theta_R, omega_R, m, pairs, Q, aux, with_energy)
    if mu == 0.0:
        return
    kappa_c = gamma * h / (1.0 - am)
    rd = 3 * m.n_free
    theta_L = q[rd] if m.has_rotor else 0.0
    omega_L = v[rd] if m.has_rotor else 0.0
    vs = m.c_vs
    Df = 0.0
    for c in range(m.c_particle.shape[0]):
        i = m.c_particle[c]
        si = m.slot[i]
        if si < 0:
            continue
        if m.c_grip[c] == 0:
            th, om = theta_L, omega_L
        else:
            th, om = theta_R, omega_R
        Fn, ex_, ey_, ez_, gy, gz, vrx, vry, vrz, ddot = pressed_contact(m, c, th, om)
        if not Fn > 0.0:
            continue
        mi = m.mass[i]
        # the particle's velocity at the end of the step without (further) friction, relative to the face
        b = 3 * si
        wx = v[b] + h * (1.0 - gamma) * a[b] + h * gamma * (Q[b] / mi - am * a[b]) / (1.0 - am)
        wy = v[b + 1] + h * (1.0 - gamma) * a[b + 1] + h * gamma * (Q[b + 1] / mi - am * a[b + 1]) / (1.0 - am) - om * gy
        wz = v[b + 2] + h * (1.0 - gamma) * a[b + 2] + h * gamma * (Q[b + 2] / mi - am * a[b + 2]) / (1.0 - am) - om * gz
        fx, fy, fz = implicit_friction(Fn, wx, wy, wz, ex_, ey_, ez_, kappa_c / mi * Fn, mu, vs)
        if fx == 0.0 and fy == 0.0 and fz == 0.0:
            continue
        Q[b] += fx
        Q[b + 1] += fy
        Q[b + 2] += fz
        T = -(fy * gy + fz * gz)
        if m.c_grip[c] == 0:
            aux[AUX_CONTACT_TORQUE_LEFT] += T
            if m.has_rotor:
                Q[rd] += T
        else:
            aux[AUX_CONTACT_TORQUE_RIGHT] += T
            aux[AUX_DRIVE_TORQUE] -= T
            aux[AUX_DRIVEN_POWER] -= T * omega_R
        # dissipation as the power of this force on the present slip (what the trapezoidal
        # ledger integrates consistently), not on the predicted one
        Df -= fx * (vrx - ddot * ex_) + fy * (vry - ddot * ey_) + fz * (vrz - ddot * ez_)
    aux[AUX_D_FRICTION] += Df


@njit(cache=True, fastmath=False)
def _advance(q, v, v_lag, v_mid, a, Q, aux, minv, work, rate_idx, t, t_end, dt, theta_a, omega, t_a,
             am, beta, gamma, m, mu, pairs, pos_build, counters, extrapolate):
    """Explicit generalized-α steps from t to t_end (uniform h ≤ dt landing on t_end).

    ``counters`` = [steps, rebuilds, failed]; failed = 1 when a position or force went
    non-finite (the loop stops at that step). ``v_lag`` receives the damping velocity of the
    next force evaluation, ``v_mid`` keeps the last midpoint velocity (q₊ − qₙ)/h.
    """
    n = int(math.ceil((t_end - t) / dt - 1e-9))
    if n < 1:
        n = 1
    h = (t_end - t) / n
    ndof = q.shape[0]
    nr = rate_idx.shape[0]
    old = np.empty(nr)
    c1 = 1.0 / (1.0 - am)
    q_old = np.empty(ndof)
    for step in range(n):
        q_old[:] = q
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
        for i in range(ndof):
            vm = (q[i] - q_old[i]) / h
            if extrapolate:
                # v_{n+1} ≈ v_{n+1/2} + (v_{n+1/2} − v_{n−1/2})/2: second order (the midpoint
                # velocity alone lags by h/2·a and makes the damping forces first order)
                v_lag[i] = 1.5 * vm - 0.5 * v_mid[i]
            else:
                v_lag[i] = vm
            v_mid[i] = vm
        step_force(q, v, v_lag, a, th, omega, m, mu, pairs, Q, aux, False, h, am, gamma)
        if m.sl_n > 0:  # slider law: this step's λ₁ (from q₊) is the next step's history
            work[1] += slider_commit(m)  # its slip's dissipation joins D_pair (WORK_TERMS order)
        if m.fr_on == 1:  # elastic-stick friction: this step's ξ₁ (from q₊) is the next step's history
            work[3] += stick_commit(m)  # its stick–slip's dissipation joins D_friction
        for r in range(nr):
            work[r] += 0.5 * h * (old[r] + aux[rate_idx[r]])
        counters[0] += 1
        if not math.isfinite(aux[rate_idx[0]]) or not math.isfinite(Q[0]):
            counters[2] = 1
            return pairs, t
    return pairs, t


def explicit_step(name, opts, dt_critical, dt_critical_damped, detail="", override="pass --unsafe-dt") -> float:
    """The step of an explicit back end: ``opts["dt"]``, or ``safety`` × the damped critical step.

    A given dt above the damped critical step is refused (BackendError naming the limit)
    unless ``opts["unsafe_dt"]``; ``detail`` and ``override`` complete the message.
    """
    dt = opts["dt"]
    if dt is None:
        return opts["safety"] * dt_critical_damped
    if dt > dt_critical_damped and not opts["unsafe_dt"]:
        raise BackendError(
            f"{name} option dt = {dt:.4g} s is above the critical step {dt_critical_damped:.4g} s "
            f"(undamped {dt_critical:.4g} s{detail}); allowed: dt ≤ {dt_critical_damped:.4g} s, "
            f"or {override} to try it anyway")
    return dt


@functools.lru_cache(maxsize=8)
def damped_limit_table(rho_b: float, extrapolate: bool):
    """Ω_s(ζ) for arrays of ζ, interpolated from a table (ζ from 0 to 10, log-spaced above
    1e-4); above 10 the limit falls as 1/ζ (a decay rate 2ζω that the step must resolve)."""
    zetas = np.concatenate([[0.0], np.geomspace(1e-4, 10.0, 49)])
    limits = np.array([damped_stability_limit(rho_b, z, extrapolate) for z in zetas])

    def limit(z):
        z = np.maximum(np.asarray(z, dtype=float), 0.0)
        return np.where(z <= 10.0, np.interp(np.minimum(z, 10.0), zetas, limits), limits[-1] * 10.0 / np.maximum(z, 10.0))

    return limit


@register
class NumbaExplicit(Backend):
    """Explicit generalized-α; dt defaults to ``safety`` × the critical step of the model."""

    name = "numba-explicit"
    capabilities = Capabilities(kind="explicit", order=2, adaptive=False, native_events=False, uses_jacobian=False, knob="dt")
    colour, marker = "#ff7f0e", "s"
    # its default step only, halved and quartered by --full: stability sets the step far below
    # what accuracy needs
    verify_ladder = Ladder("dt_factor", (1.0,), full_extra=(0.5, 0.25))
    # a larger step is unstable, so the sweep can only go tighter
    work_precision_ladder = Ladder("dt_factor", (1.0, 0.5))
    options = {
        "dt": Option(None, lambda x: x > 0, "a step > 0 s", "time step (default: safety × critical step)"),
        "rho_b": Option(0.8, lambda r: 0.3 <= r <= 1.0, "a number in [0.3, 1]", "spectral radius at the bifurcation (1 = central difference)"),
        "safety": Option(0.8, lambda s: 0 < s <= 1, "a number in (0, 1]", "fraction of the critical step used by default"),
        "unsafe_dt": Option(False, lambda b: isinstance(b, bool), "true or false", "allow a dt above the critical step", convert=bool),
        "damping_velocity": Option("extrapolated", lambda x: x in ("extrapolated", "lagged"), "'extrapolated' or 'lagged'",
                                   "velocity of the damping forces: the midpoint velocity extrapolated to the step's end "
                                   "(second order) or the midpoint velocity itself (first order, central difference's rule)", convert=str),
    }

    def _prepare(self):
        m = self.model
        crit = m.critical_time_step()
        self.critical_method = crit["method"]  # dense, lanczos…, gershgorin (benchmarks/scaling.py records it)
        rho = self.opts["rho_b"]
        omega_s = stability_limit(rho)
        self.extrapolate = self.opts["damping_velocity"] == "extrapolated"
        # critical step of this method: Ω_s/ω_max undamped; damped, the smallest Ω_s(ζ)/ω over
        # the modes, Ω_s(ζ) from this scheme's own amplification matrix (the extrapolated
        # damping velocity is less stable in damping than central difference's lagged one)
        self.dt_critical = omega_s / crit["omega_max"]
        w, z = crit["modes_omega"], crit["modes_zeta"]
        self.dt_critical_damped = float(np.min(damped_limit_table(rho, self.extrapolate)(z) / w))
        dt = explicit_step(self.name, self.opts, self.dt_critical, self.dt_critical_damped, f", ρ_b = {rho:g}", "pass --unsafe-dt")
        self.dt = dt
        self.opts["dt"] = dt
        self.am, self.beta, self.gamma = explicit_parameters(rho)
        self.cm = CompiledModel(m)
        # friction is applied by step_force, implicitly on the slip: the kernel's own is off
        self.mu = float(self.cm.args.c_mu)
        self.args = self.cm.args._replace(c_mu=0.0)
        self.minv = 1.0 / m.mass_vector
        self.rate_idx = np.array(RATE_INDEX, dtype=np.int64)
        # compile the loop on a throw-away copy of the state
        q, v = m.initial_state()
        Q, aux = self.cm.forces(q, v, m.controller.theta_start, 0.0)
        pairs = self.cm.neighbours
        scratch = self.cm.private_args()._replace(c_mu=0.0)
        _advance(q.copy(), v.copy(), v.copy(), v.copy(), np.zeros_like(q), Q.copy(), aux.copy(), self.minv, np.zeros(len(RATE_INDEX)),
                 self.rate_idx, 0.0, dt, dt, m.controller.theta_start, 0.0, 0.0, self.am, self.beta, self.gamma,
                 scratch, self.mu, pairs, self.cm._pos_build.copy(), np.zeros(3, dtype=np.int64), self.extrapolate)

    def _force(self, theta, omega, with_energy):
        Q = np.empty(self.model.ndof)
        aux = np.empty(N_AUX)
        self.pairs, status = refresh_neighbours(self.q, theta, self.args, self.pairs, self.pos_build)
        step_force(self.q, self.v, self.v_lag, self.a, theta, omega, self.args, self.mu, self.pairs, Q, aux,
                   with_energy, self.dt, self.am, self.gamma)
        if with_energy:  # kinetic energy of the state's own velocity, not the lagged one
            aux[AUX_KE] = 0.5 * float(np.sum(self.model.mass_vector * self.v * self.v))
        return Q, aux

    def _start(self, q, v, t, theta):
        self.q, self.v, self.t = q.copy(), v.copy(), t
        if self.cm.has_slip:  # slider law: the bonds' slip starts at zero at this state, or at a restart's
            self.cm.reset_slip(self.q, theta, getattr(self, "start_slip", None))
        if self.cm.has_stick:  # elastic-stick friction: the contacts' ξ starts at zero, or at a restart's
            self.cm.reset_stick(self.q, theta, getattr(self, "start_stick", None))
        self.pairs = self.cm.neighbours
        self.pos_build = self.cm._pos_build.copy()
        self.a = np.zeros_like(self.q)
        self.v_lag = self.v.copy()
        self.v_mid = self.v.copy()
        self.aux = np.zeros(N_AUX)
        self.Q, self.aux = self._force(theta, 0.0, False)
        self.a = self.Q * self.minv
        self.counters = np.zeros(3, dtype=np.int64)
        self._omega = 0.0
        self.stats.force_evaluations += 1

    def slip_state(self):
        return self.cm.slip if self.cm.has_slip else None

    def stick_state(self):
        return self.cm.stick if self.cm.has_stick else None

    def _measure(self, theta, omega):
        Q, aux = self._force(theta, omega, True)
        self.stats.force_evaluations += 1
        return Q, aux

    def _advance(self, t_end, theta_a, omega):
        if omega != self._omega:  # drive rate jumps at a mode switch: forces with the new rate
            self.Q, self.aux = self._force(theta_a, omega, False)
            self._omega = omega
        steps0 = int(self.counters[0])
        self.pairs, t = _advance(self.q, self.v, self.v_lag, self.v_mid, self.a, self.Q, self.aux, self.minv, self.work, self.rate_idx,
                                 self.t, t_end, self.dt, theta_a, omega, self.t, self.am, self.beta, self.gamma,
                                 self.args, self.mu, self.pairs, self.pos_build, self.counters, self.extrapolate)
        self.stats.steps = int(self.counters[0])
        self.stats.force_evaluations += int(self.counters[0]) - steps0
        self.stats.neighbour_rebuilds = int(self.counters[1])
        if self.counters[2]:
            self.t = t
            raise Divergence(Status.DIVERGED, t, "position or force became NaN or infinite",
                             f"dt = {self.dt:.4g} s vs critical {self.dt_critical_damped:.4g} s")
        self.t = t_end
