"""scipy's ODE solvers on the shared interface: ``scipy-radau``, ``scipy-bdf``, ``scipy-lsoda``, ``scipy-dop853``.

Contract
--------
Paper eq. (2), ``M a = Q(q, v, θ_R(t), ω_R)``, in first-order form with the five work
integrals of the energy ledger appended as extra components::

    y = (q, v, W),   y' = (v,  M⁻¹ Q(q, v, θ_R, ω_R),  r(q, v, θ_R, ω_R))

``r`` are the driven power and the dissipation rates (``aux[layout.RATE_INDEX]``), so
``W = (W_driven, D_pair, D_contact, D_friction, D_grip)`` is integrated by the solver itself,
to its own order and under its own error control (the ledger residual falls with rtol).
The drive angle is linear within a schedule segment, ``θ_R(t) = θ_a + ω (t − t_a)``.

* ``scipy-radau`` (Radau IIA, order 5) and ``scipy-bdf`` (NDF, orders 1–``max_order``) get
  the analytic Jacobian of the first-order system,
  ``J = [[0, I, 0], [M⁻¹K, M⁻¹C, 0], [0, 0, 0]]`` with ``K = ∂Q/∂q``, ``C = ∂Q/∂v`` from the
  compiled kernels (CSC sparse, or dense up to :data:`DENSE_LIMIT` components). The work
  rows ∂r/∂(q, v) are left out: W feeds back into nothing, so the simplified Newton
  iteration still converges at the rate of (q, v) and W follows one iteration behind.
  Linear algebra (``linalg``): every iteration matrix the solvers factorise has the form
  ``α I − β J``; with ``a = α/β`` its solve reduces exactly to the n×n second-order system
  ``(a² M − a C − K) x_q = M b_v + (a M − C) b_q``, ``x_v = a x_q − b_q``, ``x_W = b_W / a``
  (``b`` scaled by 1/β) — the HHT tangent's form, half the dimension of the first-order
  matrix, so an eighth of the dense LU work. ``"reduced"`` (the default with the analytic
  Jacobian) installs that solve as the solver's ``lu``/``solve_lu`` (LAPACK up to
  :data:`REDUCED_DENSE_LIMIT` DOF, SuperLU above); ``"dense"`` / ``"sparse"`` leave the
  2n+5 first-order matrix to scipy's own LAPACK / SuperLU path.
* scipy's BDF is capped at order 2 by default (``max_order``): the lattice's lowest modes
  have damping ratios of ~6 %, eigenvalues ~86° from the negative real axis, outside the
  stability wedges of NDF orders 3–5 (80°, 66°, 51°). Uncapped, its error-based order
  choice sits at order 3 and the step collapses to the stability limit (clamped 16, 1°:
  158 000 steps, 56 s; capped at 2: 3 970 steps, 1.3 s).
* ``scipy-lsoda`` (automatic Adams/BDF switching) takes a Jacobian dense or not at all (its
  Fortran core has no sparse path): ``jacobian="analytic"`` hands it the dense ``J``,
  ``"fd"`` lets it difference. Its stiff (BDF) order is capped by ``max_order`` as scipy-bdf's
  is: 2 by default with the elastic-stick law, where uncapped it sat at order 4 in grip
  contact with ~1e-7 s steps and did not finish the nine modes on 16 in 900 s (capped: 54 s);
  LSODA's own 5 with the regularised law, whose LSODA figures in the docs were measured so
  (capped there: 11 702 steps against 27 304 on 16, same peaks, ledger 2.6e-5 against 3.9e-6).
* ``scipy-dop853`` (explicit Dormand–Prince, order 8) is the explicit high-order comparison:
  its step is bounded by the stability limit (``≈ 2/ω_max``, see
  :meth:`Model.critical_time_step`) and, in grip contact, by the stiff stick branch of the
  friction law, so it is for short, contact-free cases only.

The accuracy knob is ``rtol`` (``--tol`` on the command line). The absolute tolerance is
``atol_i = rtol · atol_factor · s_i`` with the physical scale ``s_i`` of each component::

    particle positions      s = l                       (lattice spacing)
    particle velocities     s = l / t_c                 (one spacing per control interval t_c)
    left-grip angle         s = (K_sv / k_g) · l/(a/2)  (the rotor deflection at the torque that
                                                          turns the bar's rim by l; a = bar width,
                                                          K_sv the Saint-Venant stiffness, k_g the
                                                          grip spring)
    left-grip rate          s = (K_sv / k_g) · l/(a/2) / t_c
    work integrals          s = ½ K_sv (1°)²            (elastic energy of a 1° twist of the part)

``t_c`` is the (time-scaled) control interval. The rotor scales are the particle scales
carried through the grip spring, so a unit of error means the same torque on either side of
it (the curve torque is the rotor element's, ``k_g θ_L + c_g θ̇_L``). The velocity scale is
the position scale over the control interval, not the drive's rim speed ω·a/2 (~5·10⁻⁴ of
it): with the rim speed, atol_v at rtol 1e-8 is 4e-12 m/s, below the velocity noise of the
rest lattice itself (~1e-11 m/s from its residual forces and the damping switch at the
cutoff), and Radau resolved that noise with 1e-9 s steps for ever (measured on 16).

The elastic-stick friction (``contact.friction_law = "elastic-stick"``, core.stick)
---------------------------------------------------------------------------------
Every contact candidate's stick displacement ξ (2 components, grip frame) is part of the
state, after the work integrals and the slider's λ: ``y = (q, v, W[, λ], ξ)``. The RHS puts ξ
into the kernel's ODE form (``fr_ode = 1``, ``fr_xi1``) and returns its flow rule ``fr_rate``;
the stick energy joins U_contact and its dissipation D_friction in the kernel. The analytic
Jacobian adds the blocks of :func:`stick_blocks` (``core.stick.stick_jacobian``: ∂F/∂ξ, the
left rotor's ∂T/∂ξ = −gᵀ∂F/∂ξ, ∂ξ̇/∂(q, v, θ_L, ω_L, ξ)); ``linalg = 'reduced'`` is refused
(ξ couples to the velocities) and ``'auto'`` takes the first-order matrix, dense up to
:data:`DENSE_LIMIT` components (199 on 16). ξ's atol scale is the cap at the reference
penetration (:func:`stick_scale`). Where δ ≤ δ_ε = 100·rtol·d the state's ξ decays to 0
instead of following the flow rule, whose stiffness grows like 1/δ at contact opening and
closing (:func:`stick_window`: why, and what it changes). Restarts take ξ from the snapshot
(``start_stick``); ``stick_state()`` is the state's ξ (M, 2). Inside the window the analytic
Jacobian's ξ rows are −ρ I and nothing else, as the RHS's are: the flow rule's
∂ξ̇/∂(q, v, θ_L, ω_L) must not leak into them. They once did (zeroed after the blocks were
assembled), and scipy-bdf stopped at the first grip opening of the nine modes on 16 (t =
1.147 s, "step too small"): a contact sliding at its cap opened through δ_ε, the BDF
predictor carried its |ξ| to 25 y at δ = 8e-10 m, the Jacobian evaluated there had
∂ξ̇/∂q ≈ 5.5e19 1/s against a true 0, and Newton diverged (two equal and opposite
increments) at every step size down to 3e-15 s; with a fresh, correct Jacobian the same
solve converges quadratically. LSODA, which had stalled at 4.9 % of the nine modes in 900 s,
reached 52 % in 200 s with the correct rows (and then sat in its order-4 BDF: ``max_order``).

No events for the law's kinks. The scipy back ends locate only the schedule's conditions
(contact, zero torque), not the model's switches (contact onset, the regularised friction's
stick branch, the damping cutoff): those are C⁰ or C¹ in the RHS and the step control takes
them. The stick law's switches — the sign of u̇·ξ (slip term), the sign of δ̇ (release or
stiffen) — are of the same kind: every bracket of the flow rule is zero on its switch
surface, so ξ̇ is continuous across it and only its Jacobian jumps. Measured on the nine
modes on 16 (rtol 1e-6): Radau completes with 14 509 steps (15 709 before the window's
Jacobian rows were fixed, same peaks and residuals) against the regularised law's 6 305 and closes the ledger
to 3e-8, BDF with 16 979 against 6 721 (ledger 3e-5), LSODA with 41 912, with no step
collapse at the kinks; what did stop the solvers was the 1/δ singularity at δ → 0, which the
window removes, and the window's Jacobian rows, not a kink (docs/benchmarks.md "Friction
law, damping weight and cost").

Stepping and the schedule
-------------------------
One :class:`scipy.integrate.OdeSolver` is kept per drive line (constant ω) and stepped on
its own step-size sequence, past control instants; the state at a control instant comes
from the solver's dense output. The solver is restarted only when ω changes (the angle ends
of the schedule, which the base run loop announces as ``segment_end`` so the solver lands on
them exactly) — or at every control instant with ``restart="control"``, the naive baseline
kept for the measurement. The state conditions of the schedule ("contact", "zero torque")
are located natively (``events=True``): within the stretch to the next control instant the
condition is checked at every step end and at the control instant, and a crossing is
bracketed on the dense output to ``event_xtol`` (Illinois false position), on the side
where the condition holds; ``_advance`` then returns at the crossing and the controller
switches there, not at the next control instant. The event is terminal for the stretch,
not for the solver: the drive rate does not change at these conditions in any schedule of
:func:`~macromol.core.schedule.build_segments`, so the solver goes on with its step history.

Where the drive reverses, the velocities of particles in frictional stick follow the grip
within ~1e-11 s (``m v_s / (μ F_n)``): a jump on every solver's time scale. Radau, L-stable
and stiffly accurate, steps over it; scipy's BDF and LSODA see it in their error estimate at
every step size down to ~1e-12 s and stop. So ``scipy-bdf`` and ``scipy-lsoda`` carry the
first ``relax_step`` (1 µs) after a reversal with Radau (counted in the statistics), then
start their own solver.

Known limit of the model at tight tolerances: the pair damping ``f ẋ`` switches off
discontinuously at the cutoff ``2l``, where pairs of the rest lattice sit exactly (8 on the
16 lattice). Near rest the crossings are at round-off level, yet scipy's Newton test
(successive increments must shrink) fails at any size of increment, so Radau/BDF can cut the
step to ~1e-12 s and never recover (seen on the 63 lattice at t ≈ 2 µs with a tighter
velocity scale than the one above): an increment below ``NEWTON_NOISE`` (1 %) of the Newton
tolerance counts as converged (:mod:`macromol.backends.scipy_newton`) — with the literal
damping weight only: ``material.damping_envelope = "step"`` weights f by the STEP envelope,
nothing switches at 2l, and scipy's own Newton test runs unchanged (issue 17). The wall limit
(``max_wall_s``) is also checked between solver steps, not only at control instants, so a
stretch that grinds still stops on time.

Right-hand side: one compiled call per evaluation (:func:`_first_order_rhs`: Verlet check,
generalised force, first-order assembly). The model arrays travel in a numba *structref*
(:class:`_System`), so numba unboxes one pointer per call instead of the ~40 arrays of
:class:`~macromol.backends.kernels.ModelArrays` (5 µs a call on the 16 lattice).

Statistics: ``nfev``, ``njev``, ``nlu`` of the solvers (summed over restarts) plus the
back end's own evaluations (event probes, the run loop's measurements) land in
``force_evaluations``, ``jacobian_evaluations`` and ``factorizations``; ``steps`` counts
accepted steps. scipy counts neither rejected steps nor Newton iterations, so those stay 0.
Failures (``Required step size is less than spacing between numbers``, LSODA's error
codes, a singular iteration matrix) end the run with ``step-too-small`` / ``newton-failed``
and say what to change.
"""
from __future__ import annotations

import math
import time
from typing import ClassVar

import numpy as np
import scipy.integrate as si
import scipy.sparse as sp
from numba import njit, types
from numba.experimental import structref

from .base import Backend, BackendError, Capabilities, Divergence, Ladder, Option, Status, positive, register
from .driver import RESUME_EVERY_S
from .kernels import AUX_TORQUE, N_AUX, CompiledModel, build_neighbours, generalized_force, neighbour_status
from .layout import RATE_INDEX
from .scipy_newton import CappedBDF, NoiseTolerantRadau

__all__ = ["ScipyRadau", "ScipyBDF", "ScipyLSODA", "ScipyDOP853", "DENSE_LIMIT", "REDUCED_DENSE_LIMIT", "absolute_tolerance",
           "first_order_jacobian", "stick_blocks", "stick_scale", "stick_window"]

#: first-order Jacobians up to this many components are handed to the solvers dense
DENSE_LIMIT = 250
#: reduced (second-order) iteration matrices up to this many DOF are factorised by LAPACK
REDUCED_DENSE_LIMIT = 300
N_WORK = len(RATE_INDEX)
_KERNEL = dict(cache=True, fastmath=False, error_model="numpy")


# =============================================================================================
# compiled right-hand side
# =============================================================================================
@structref.register
class _SystemType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class _System(structref.StructRefProxy):
    """The model arrays, neighbour list and drive line of one first-order system (numba structref)."""


structref.define_proxy(_System, _SystemType, [
    "m", "pairs", "pos_build", "inv_mass", "Q", "aux", "rate_index", "limit2",
    "theta_ref", "t_ref", "omega", "n_rebuilds", "open_rate", "stick_floor",
])


@njit(**_KERNEL)
def _new_system(m, pairs, pos_build, inv_mass, rate_index, limit2, open_rate, stick_floor):
    return _System(m, pairs, pos_build, inv_mass, np.zeros(inv_mass.shape[0]), np.zeros(N_AUX),
                   rate_index, limit2, 0.0, 0.0, 0.0, 0, open_rate, stick_floor)


@njit(**_KERNEL)
def _set_drive(s, theta_ref, t_ref, omega):
    s.theta_ref = theta_ref
    s.t_ref = t_ref
    s.omega = omega


@njit(**_KERNEL)
def _system_aux(s):
    return s.aux


@njit(**_KERNEL)
def _system_rebuilds(s):
    return s.n_rebuilds


@njit(**_KERNEL)
def _first_order_rhs(s, t, y, out):
    """``out = (v, M⁻¹Q, rates)`` at (t, y); the drive from the structref's drive line.

    Rebuilds the Verlet list when a particle moved more than skin/2 since its build; a
    non-finite state gives NaN everywhere (the solver then rejects the step). Returns the
    :func:`~macromol.backends.kernels.neighbour_status` code.
    """
    n = s.inv_mass.shape[0]
    q = y[:n]
    v = y[n:2 * n]
    theta = s.theta_ref + s.omega * (t - s.t_ref)
    status = neighbour_status(q, theta, s.m, s.pos_build, s.limit2)
    if status == 2 or not math.isfinite(theta):
        out[:] = np.nan
        s.aux[:] = np.nan
        return 2
    if status == 1:
        s.pairs = build_neighbours(s.m.state, s.m.cutoff + s.m.skin)
        s.pos_build[:, :] = s.m.state[:, 0:3]
        s.n_rebuilds += 1
    nw = s.rate_index.shape[0]
    for b in range(s.m.sl_n):  # slider law: the bonds' λ follow the work integrals in y
        s.m.sl_lam1[b] = y[2 * n + nw + b]
    # elastic-stick friction: the contacts' ξ (M, 2) are the last 2M components of y (after λ);
    # the kernel's ODE form (fr_ode = 1) reads them from fr_xi1 and writes ξ̇ to fr_rate
    stick = s.m.fr_on == 1 and s.m.fr_ode[0] == 1
    nc = s.m.c_particle.shape[0] if stick else 0
    off = 2 * n + nw + s.m.sl_n
    for c in range(nc):
        s.m.fr_xi1[c, 0] = y[off + 2 * c]
        s.m.fr_xi1[c, 1] = y[off + 2 * c + 1]
    generalized_force(q, v, theta, s.omega, s.m, s.pairs, s.Q, s.aux, False)
    for i in range(n):
        out[i] = v[i]
        out[n + i] = s.Q[i] * s.inv_mass[i]
    for k in range(nw):
        out[2 * n + k] = s.aux[s.rate_index[k]]
    for b in range(s.m.sl_n):
        out[2 * n + nw + b] = s.m.sl_rate[b]
    for c in range(nc):
        if s.m.fr_d1[c] > s.stick_floor:
            out[off + 2 * c] = s.m.fr_rate[c, 0]
            out[off + 2 * c + 1] = s.m.fr_rate[c, 1]
        else:
            # an open (or barely touching) contact's ξ is 0 in the exact solution (the cap
            # y ∝ δ took it there); the discrete residue decays to 0 at open_rate
            # (stick_window: why)
            out[off + 2 * c] = -s.open_rate * y[off + 2 * c]
            out[off + 2 * c + 1] = -s.open_rate * y[off + 2 * c + 1]
    return status


# =============================================================================================
# tolerances and the first-order Jacobian
# =============================================================================================
def absolute_tolerance(model, rtol: float, factor: float = 1.0) -> np.ndarray:
    """Per-component atol of y = (q, v, W[, λ][, ξ]): ``rtol · factor · s_i`` (scales in the module
    docstring; a slider bond's λ on its yield stretch e_y, units of l; a contact's stick
    displacement ξ on the cap y = μ d/(κ e) at the reference penetration d, :func:`stick_scale`)."""
    n = model.ndof
    l = model.lattice.spacing
    half = 0.5 * model.lattice.width
    t_c = model.controller.control_interval
    nb = 0 if model.bonds is None else len(model.bonds)
    nx = 2 * len(model.contacts.particle) if model.contact.has_stick else 0
    s = np.empty(2 * n + N_WORK + nb + nx)
    s[:n] = l
    s[n:2 * n] = l / t_c
    if model.rotor is not None:
        ratio = model.saint_venant / model.rotor.stiffness
        s[model.rotor_dof] = ratio * l / half
        s[n + model.rotor_dof] = ratio * l / half / t_c
    s[2 * n:2 * n + N_WORK] = 0.5 * model.saint_venant * math.radians(1.0) ** 2
    if nb:
        s[2 * n + N_WORK:2 * n + N_WORK + nb] = model.bonds.yield_stretch
    if nx:
        s[2 * n + N_WORK + nb:] = stick_scale(model)
    return rtol * factor * s


def stick_scale(model) -> float:
    """The physical scale of a stick displacement ξ [m]: its cap ``y = μ d / (κ e)`` at the
    contact's reference penetration d (the depth at which the contact's damping is full and its
    stiffness matches the stiffest bond, docs/model.md): the ξ at which a typical contact slides,
    as e_y is the λ at which a slider bond yields."""
    return model.contact.stick().yield_ratio * model.contact.damping_depth


def stick_window(model, rtol: float):
    """``(δ_ε, ρ)``: below the penetration δ_ε the scipy state's ξ̇ is ``−ρ ξ`` (decay to 0), not the flow rule.

    The flow rule keeps |ξ| ≤ y = μ δ/(κ e), so ξ → 0 as a contact opens, with the rates
    r = δ̇/δ and (|ξ|/y)ⁿ in it: its stiffness grows like 1/δ there, without bound. Integrated
    to δ = 0 it stopped Radau twice on the short reversed case on 16 (steps of 3e-16 s): once
    where a contact re-closed with the residue the integration had left in its ξ (ξ̇ = 0 while
    open, and the residue sat outside a cap y → 0), once where one opened (δ = 1e-16 m, |ξ| =
    2.5 y, r = −4e12 1/s). So within ``δ ≤ δ_ε = 100 rtol d`` (d the contact's reference
    penetration; 1e-8 m on 16 at rtol 1e-6, the position atol) the state's ξ decays at ``ρ = 1/τ``, ``τ = 1e-3 √(m/k_d)`` (m the lightest particle, k_d the contact's
    stiffness at d: τ ≈ 3e-10 s on 16, a thousandth of the time a contact takes to bounce open
    and shut), and a contact closing from there starts the flow rule from ξ = 0 at δ_ε, where
    its stiffness is bounded by |δ̇|/δ_ε. δ_ε follows rtol because ξ's atol is rtol·y(d): at
    the window's edge the cap is 100 atol, so the solver's error in |ξ|/y is ~1 % there (with
    δ_ε = 1e-6 d, independent of rtol, the cap at the edge equalled atol at rtol 1e-6 and
    scipy-bdf stopped at 1.19 s of the nine modes on 16 with |ξ| = 5.5 y at δ = 1.7 δ_ε). The
    window vanishes as rtol → 0. The force and energy stay the kernel's at the state's ξ; what
    the window changes is at most the stick energy ½ k_t y² at δ_ε, ~3e-10 J a contact opening
    on 16 at rtol 1e-6 (not in the ledger's D_friction), and the stick that builds between
    δ = 0 and δ_ε. It holds while a contact crosses the window slower than ξ decays there,
    |δ̇| < δ_ε/τ (30 m/s on 16 at rtol 1e-6; the quasi-static runs' contacts move at ~1e-3 m/s).
    L-stable Radau and BDF take the decay in one step of any size (its −ρ is in the analytic
    Jacobian); an explicit method with contacts is stability-bound anyway.
    """
    c = model.contact
    k_ref = c.stiffness * c.exponent * c.damping_depth ** (c.exponent - 1.0)
    tau = 1e-3 * math.sqrt(float(np.min(model.lattice.masses)) / k_ref)
    return 100.0 * rtol * c.damping_depth, 1.0 / tau


def first_order_jacobian(K, C, inv_mass, dense: bool, slip=None, stick=None):
    """``[[0, I, 0], [M⁻¹K, M⁻¹C, 0], [0, 0, 0]]`` (work rows left out, see module docstring).

    ``slip``: the slider bonds' blocks (:func:`macromol.core.slider.slip_jacobian`), and
    ``stick``: the contacts' stick blocks (:func:`stick_blocks`), each ``(∂Q/∂z, ∂ż/∂q, ∂ż/∂v,
    ∂ż/∂z)`` for its state z (λ, then ξ: the order of y). They add rows and columns:
    ``[[0, I, 0, 0], [M⁻¹K, M⁻¹C, 0, M⁻¹Q_z], [0, 0, 0, 0], [ż_q, ż_v, 0, ż_z]]``, with ż_z
    block-diagonal (λ and ξ do not act on each other's rates).
    """
    n = len(inv_mass)
    N = 2 * n + N_WORK
    extra = [b for b in (slip, stick) if b is not None]
    if extra:
        # one COO triplet list, not bmat/hstack: this runs at every Jacobian evaluation
        # (bmat's block bookkeeping cost more than the stick blocks themselves on 16)
        parts = [(np.arange(n), n + np.arange(n), np.ones(n))]
        for B, r0, c0, scale in ((K, n, 0, inv_mass), (C, n, n, inv_mass)):
            B = B.tocoo()
            parts.append((B.row + r0, B.col + c0, B.data * scale[B.row]))
        z0 = N
        for dQ, Rq, Rv, Rz in extra:
            nz = Rz.shape[0]
            for B, r0, c0, scale in ((dQ, n, z0, inv_mass), (Rq, z0, 0, None), (Rv, z0, n, None), (Rz, z0, z0, None)):
                B = B.tocoo()
                parts.append((B.row + r0, B.col + c0, B.data if scale is None else B.data * scale[B.row]))
            z0 += nz
        rows, cols, vals = (np.concatenate(x) for x in zip(*parts))
        if dense:
            J = np.zeros((z0, z0))
            np.add.at(J, (rows, cols), vals)
            return J
        return sp.csc_matrix((vals, (rows, cols)), shape=(z0, z0))
    if dense:
        J = np.zeros((N, N))
        J[np.arange(n), n + np.arange(n)] = 1.0
        J[n:2 * n, :n] = inv_mass[:, None] * K.toarray()
        J[n:2 * n, n:2 * n] = inv_mass[:, None] * C.toarray()
        return J
    Minv = sp.diags(inv_mass)
    return sp.bmat([[None, sp.identity(n), None],
                    [Minv @ K, Minv @ C, None],
                    [None, None, sp.csr_matrix((N_WORK, N_WORK))]], format="csc")


def stick_blocks(model, q, v, theta_R: float, omega_R: float, xi, window=(0.0, 0.0)):
    """The blocks the contacts' stick displacement ξ adds to the first-order Jacobian, as CSR.

    ``(dQ_dxi (ndof × 2M), drate_dq (2M × ndof), drate_dv (2M × ndof), drate_dxi (2M × 2M,
    2×2 blocks))`` from :func:`macromol.core.stick.stick_jacobian` at fixed (q, v): the
    particle rows and columns of each candidate's free slot, and, for the left grip's
    candidates when the model has a rotor, the rotor's: its torque ``T = −F·g`` (g = x̂ × p)
    gives ``∂T/∂ξ = −gᵀ ∂F/∂ξ``, and ξ̇ depends on θ_L, ω_L through the grip frame. ∂Q/∂q at
    fixed ξ is the kernel's (:meth:`CompiledModel.jacobian` in ODE form). Component order of ξ
    in y: contact c's (ξ₁, ξ₂) at 2c, 2c + 1. ``window = (δ_ε, ρ)`` (:func:`stick_window`): at
    δ ≤ δ_ε the scipy state's ξ̇ is ``−ρ ξ``, so there ∂ξ̇/∂ξ = −ρ I and ξ̇ depends on nothing else.
    """
    from ..core.stick import stick_jacobian

    n = model.ndof
    cp = model.contacts.particle
    grip = model.contacts.grip
    M = len(cp)
    xi = np.asarray(xi, dtype=float).reshape(M, 2)
    pos = model.positions(q, theta_R)
    vel = model.velocities(v, theta_R, omega_R)
    theta_L = model.left_angle(q)
    omega_L = float(v[model.rotor_dof]) if model.rotor is not None else 0.0
    th = np.where(grip == 0, theta_L, theta_R)
    om = np.where(grip == 0, omega_L, omega_R)
    J = stick_jacobian(pos[cp], vel[cp], th, om, model.contacts.local_normal, model.contacts.offset,
                       model.contact.radius, xi, model.contact.stick(), basis=model.stick_basis)
    # inside the window the state's ξ̇ is −ρ ξ and depends on nothing else: zero the flow rule's
    # ∂ξ̇/∂(q, v, θ_L, ω_L) *before* they are gathered into the CSR blocks below. (Zeroed after,
    # they stayed in the Jacobian: at a contact opening, BDF's predictor carries |ξ| past the cap
    # into δ < δ_ε, where those entries reach 5.5e19 1/s (the release term's (|ξ|/y)ⁿ/δ at
    # |ξ| = 25 y, δ = 8e-10 m) against a true 0; Newton diverged (increments ±equal) at every step
    # size down to 3e-15 s: scipy-bdf's step-too-small at t = 1.147 s of the nine modes on 16.)
    floor, rate = window
    shut = ~(J["delta"] > floor)
    for key in ("dR_dp", "dR_dv", "dR_dtheta", "dR_domega"):
        J[key][shut] = 0.0
    slot = model.slot[cp]
    free = np.flatnonzero(slot >= 0)
    rows_c = 2 * np.arange(M)[:, None] + np.arange(2)                       # (M, 2): ξ components
    rows_p = 3 * slot[:, None] + np.arange(3)                               # (M, 3): particle dof
    # ∂Q/∂ξ: the particle's force rows
    r = np.broadcast_to(rows_p[free][:, :, None], (len(free), 3, 2)).ravel()
    c = np.broadcast_to(rows_c[free][:, None, :], (len(free), 3, 2)).ravel()
    vals = J["dF_dxi"][free].ravel()
    # ξ̇'s ∂/∂p and ∂/∂v: the particle's columns
    rr = np.broadcast_to(rows_c[free][:, :, None], (len(free), 2, 3)).ravel()
    cc = np.broadcast_to(rows_p[free][:, None, :], (len(free), 2, 3)).ravel()
    vq, vv = J["dR_dp"][free].ravel(), J["dR_dv"][free].ravel()
    if model.rotor is not None:
        left = np.flatnonzero(grip == 0)
        rd = model.rotor_dof
        g = np.stack([np.zeros(len(left)), -pos[cp[left], 2], pos[cp[left], 1]], axis=1)
        dT = -np.einsum("mi,mia->ma", g, J["dF_dxi"][left])                 # (L, 2)
        r = np.concatenate([r, np.full(2 * len(left), rd)])
        c = np.concatenate([c, rows_c[left].ravel()])
        vals = np.concatenate([vals, dT.ravel()])
        rr = np.concatenate([rr, rows_c[left].ravel()])
        cc = np.concatenate([cc, np.full(2 * len(left), rd)])
        vq = np.concatenate([vq, J["dR_dtheta"][left].ravel()])
        vv = np.concatenate([vv, J["dR_domega"][left].ravel()])
    dQ = sp.csr_matrix((vals, (r, c)), shape=(n, 2 * M))
    Rq = sp.csr_matrix((vq, (rr, cc)), shape=(2 * M, n))
    Rv = sp.csr_matrix((vv, (rr, cc)), shape=(2 * M, n))
    dR_dxi = J["dR_dxi"].copy()
    dR_dxi[shut] = -rate * np.eye(2)
    # 2×2 blocks on the diagonal: contact c's rows and columns 2c, 2c + 1
    Rx = sp.csr_matrix((dR_dxi.ravel(), (np.repeat(rows_c, 2, axis=1).ravel(), np.tile(rows_c, (1, 2)).ravel())),
                       shape=(2 * M, 2 * M))
    return dQ, Rq, Rv, Rx


def _as_bool(value):
    """Booleans as given on the command line (``-o events=false``) or in Python."""
    if isinstance(value, bool):
        return value
    return {"true": True, "false": False, "1": True, "0": False}.get(str(value).strip().lower(), value)


# =============================================================================================
# the back ends
# =============================================================================================
class _ScipyBackend(Backend):
    """One scipy OdeSolver per drive line, dense output at control instants, native events."""

    method: ClassVar[str] = ""
    solver_class: ClassVar[type] = None
    finite_horizon: ClassVar[bool] = False  # the solver needs a finite t_bound (LSODA)
    carry_first_step: ClassVar[bool] = True  # a restarted solver starts with the last step size
    common_options: ClassVar[dict] = {
        "rtol": Option(1e-6, lambda x: 1e-13 <= x < 1, "a number in [1e-13, 1)", "relative tolerance (the accuracy knob)"),
        "atol_factor": Option(1.0, positive, "a number > 0", "multiplies every physical atol scale (module docstring)"),
        "max_step": Option(None, positive, "a step > 0 s", "largest step (default: unbounded)"),
        "first_step": Option(None, positive, "a step > 0 s", "first step (default: scipy's estimate)"),
        "min_step": Option(None, positive, "a step > 0 s", "stop (step-too-small) when an accepted step is shorter"),
        "events": Option(True, lambda b: isinstance(b, bool), "true or false",
                         "locate contact / zero torque on the dense output (else: at control instants)", convert=_as_bool),
        "restart": Option("segment", lambda s: s in ("segment", "control"), "'segment' or 'control'",
                          "keep the solver for a whole drive line, or restart it at every control instant (baseline)", convert=str),
        "event_xtol": Option(None, positive, "a time > 0 s", "event location tolerance (default 1e-9 × control interval)"),
    }
    options: ClassVar[dict] = common_options

    # ---- set-up ----------------------------------------------------------------------------
    def _prepare(self):
        m = self.model
        self.cm = CompiledModel(m)
        self.n = m.ndof
        self.nb = 0 if m.bonds is None else len(m.bonds)
        # elastic-stick friction: every contact candidate's ξ (2 components) after λ in y
        self.M = len(m.contacts.particle) if m.contact.has_stick else 0
        self.nx = 2 * self.M
        self.N = 2 * self.n + N_WORK + self.nb + self.nx
        self.inv_mass = 1.0 / np.asarray(m.mass_vector, dtype=float)
        a = self.cm.args
        if self.nb:
            a.sl_ode[0] = 1  # λ comes from the state vector (the nb components after the work integrals)
        if self.nx:
            a.fr_ode[0] = 1  # ξ comes from the state vector (its last 2M components), ξ̇ goes to it
        q0, v0 = m.initial_state()
        th0 = float(m.controller.theta_start)
        pos_build = self.cm.positions(q0, th0)
        self.stick_floor, self.open_rate = stick_window(m, self.opts["rtol"]) if self.nx else (0.0, 0.0)
        self.sys = _new_system(a, build_neighbours(a.state, a.cutoff + a.skin), pos_build, self.inv_mass,
                               np.asarray(RATE_INDEX, dtype=np.int64), (0.5 * a.skin) ** 2, self.open_rate, self.stick_floor)
        self._sys_aux = _system_aux(self.sys)  # the structref's aux buffer (shared memory)
        self.atol = absolute_tolerance(m, self.opts["rtol"], self.opts["atol_factor"])
        self.dense = self._use_dense()
        self.xtol = self.opts["event_xtol"] or 1e-9 * m.controller.control_interval
        # compile (or load from numba's cache) everything the run calls
        self.solver = None
        self._theta_ref, self._t_ref, self._omega = th0, 0.0, None
        _set_drive(self.sys, th0, 0.0, 0.0)
        y0 = np.concatenate([q0, v0, np.zeros(N_WORK + self.nb + self.nx)])
        self._rhs(0.0, y0)
        self._jac(0.0, y0)
        self.cm.forces(q0, v0, th0, 0.0)

    def _use_dense(self) -> bool:
        return True

    def _solver_kwargs(self) -> dict:
        return {"jac": self._jac}

    def _start(self, q, v, t, theta):
        self.q, self.v, self.t = np.array(q, float), np.array(v, float), float(t)
        # slider law: the bonds' slip starts at zero, or at a restart's
        start_slip = getattr(self, "start_slip", None)
        self.lam = np.zeros(self.nb) if start_slip is None or not self.nb else np.array(start_slip, dtype=float)
        # elastic-stick friction: the contacts' ξ starts at zero, or at a restart's (M, 2)
        start_stick = getattr(self, "start_stick", None)
        if start_stick is None or not self.nx:
            self.xi = np.zeros(self.nx)
        else:
            xi = np.asarray(start_stick, dtype=float)
            if xi.size != self.nx:
                raise BackendError(f"{self.name} restart: the snapshot's stick displacement has {xi.size // 2} contacts, "
                                   f"the model {self.M}; allowed: a snapshot of this scene and lattice")
            self.xi = xi.reshape(-1).copy()
        self.y = np.concatenate([self.q, self.v, np.zeros(N_WORK), self.lam, self.xi])
        self.work = self.y[2 * self.n:2 * self.n + N_WORK].copy()
        self.solver = None
        self._theta_ref, self._t_ref, self._omega = float(theta), float(t), None
        self._bound = math.inf
        self._dense_out = None
        self._done = {"nfev": 0, "njev": 0, "nlu": 0}
        self._own_evals = self._own_jac = self._own_lu = 0
        self._cached = None  # (t, -, theta, omega, Q, aux) of the last full evaluation (run-loop measure)
        self._last_h = self.opts["first_step"]
        self._deadline = getattr(self, "_deadline", None)
        self.n_solvers = 0  # solver (re)starts: one per drive line unless restart="control"

    def run(self, sink=None, progress: bool = False, max_wall_s: float | None = None, start=None, notify=None,
            resume_every_s: float | None = RESUME_EVERY_S):
        """:meth:`Backend.run` (``start``: restart from a state snapshot, ``notify``: long-run
        notices, ``resume_every_s``: resumable checkpoints); the wall limit is also
        checked between solver steps.

        One stretch between control instants can take many steps (contact onset, or the
        damping switch at the cutoff at tight rtol), so the limit is enforced inside
        ``_advance`` too and the run stops at the last control instant reached.
        """
        self._deadline = (time.perf_counter() + max_wall_s) if max_wall_s is not None else None
        self._max_wall = max_wall_s
        return super().run(sink=sink, progress=progress, max_wall_s=max_wall_s, start=start, notify=notify,
                           resume_every_s=resume_every_s)

    # ---- evaluations ---------------------------------------------------------------------------
    def _rhs(self, t, y):
        out = np.empty(self.N)  # fresh: the solvers keep references to returned derivatives
        _first_order_rhs(self.sys, t, y, out)
        if not math.isfinite(out.sum()):
            self.stats.nonfinite_trial_evaluations += 1  # a trial stage the solver will reject (see _step)
        return out

    def _jac(self, t, y):
        n = self.n
        theta = self._theta(t)
        omega = self._omega or 0.0
        slip = stick = None
        m = self.model
        if self.nb:
            from ..core.slider import slip_jacobian

            lam = y[2 * n + N_WORK:2 * n + N_WORK + self.nb]
            self.cm.args.sl_lam1[:] = lam
            slip = slip_jacobian(m.law, m.bonds, m.positions(y[:n], theta), m.velocities(y[n:2 * n], theta, omega),
                                 m.slot, n, lam)
        if self.nx:
            xi = y[2 * n + N_WORK + self.nb:].reshape(self.M, 2)
            self.cm.args.fr_xi1[:] = xi  # the kernel's ∂Q/∂q at this ξ (ODE form)
            stick = stick_blocks(m, y[:n], y[n:2 * n], theta, omega, xi, (self.stick_floor, self.open_rate))
        K, C = self.cm.jacobian(y[:n], y[n:2 * n], theta, omega)
        self._n_jac = getattr(self, "_n_jac", 0) + 1
        self._KC = (K, C, self._n_jac)  # the blocks of the J the solver factorises next (reduced solve)
        return first_order_jacobian(K, C, self.inv_mass, self.dense, slip, stick)

    def _theta(self, t):
        """θ_R(t) on the current drive line (the one the structref holds)."""
        return self._theta_ref + (self._omega or 0.0) * (t - self._t_ref)

    def _probe(self, t, y):
        """aux (torques, rates; no energies) at (t, y) on the solver's drive line."""
        self._own_evals += 1
        _first_order_rhs(self.sys, t, y, np.empty(self.N))
        return self._sys_aux

    def slip_state(self):
        return self.lam.copy() if self.nb else None

    def stick_state(self):
        return self.xi.reshape(self.M, 2).copy() if self.nx else None

    def _measure(self, theta, omega):
        c = self._cached
        if c is not None and c[0] == self.t and c[2] == theta and c[3] == omega:
            return c[4], c[5]
        if self.nb:
            self.cm.args.sl_lam1[:] = self.lam
        if self.nx:
            self.cm.args.fr_xi1[:] = self.xi.reshape(self.M, 2)
        Q, aux = self.cm.forces(self.q, self.v, theta, omega)
        self._own_evals += 1
        self._cached = (self.t, None, theta, omega, Q, aux)
        self._sync_stats()
        return Q, aux

    # ---- solver management -------------------------------------------------------------------
    def _set_line(self, theta, t, omega):
        """The drive line θ_R(t') = theta + omega (t' − t) of the RHS, the Jacobian and the probes."""
        self._theta_ref, self._t_ref, self._omega = float(theta), float(t), float(omega)
        _set_drive(self.sys, self._theta_ref, self._t_ref, self._omega)

    def _new_solver(self, t, y, theta, omega, bound):
        if self.solver is not None:
            self._retire()
        self._set_line(theta, t, omega)
        if self.finite_horizon and not math.isfinite(bound):
            # a state-condition segment ends within max_segment_angle of drive (else the
            # controller raises), so this is a true bound on where the solver is needed
            ctrl = self.model.controller
            bound = t + 1.01 * ctrl.max_segment_angle / ctrl.rate
        kw = dict(rtol=self.opts["rtol"], atol=self.atol)
        if self.opts["max_step"] is not None:
            kw["max_step"] = self.opts["max_step"]
        if self._last_h is not None and self.carry_first_step:
            kw["first_step"] = min(self._last_h, bound - t) if bound > t else None
            if kw["first_step"] is None:
                del kw["first_step"]
        kw.update(self._solver_kwargs())
        try:
            self.solver = self.solver_class(self._rhs, t, y, bound, **kw)
            # the noise-floor Newton acceptance is for the literal damping switch at the
            # cutoff only: with the smooth weight nothing switches there (issue 17)
            self.solver.noise_tolerant = getattr(self.model.law, "damping_envelope", "literal") == "literal"
        except (np.linalg.LinAlgError, RuntimeError, ZeroDivisionError) as exc:
            raise Divergence(Status.NEWTON_FAILED, t, "solver start", f"{type(exc).__name__}: {exc}") from None
        self._bound = bound
        self._dense_out = None
        self.n_solvers += 1
        self._configure(self.solver)

    def _configure(self, solver):
        """Adjust a fresh solver (the reduced linear algebra, the BDF order cap)."""

    def _retire(self):
        s = self.solver
        for k in self._done:
            self._done[k] += int(getattr(s, k, 0))
        self.solver = None

    def _sync_stats(self):
        s = self.solver
        st = self.stats
        st.force_evaluations = self._done["nfev"] + (s.nfev if s is not None else 0) + self._own_evals
        st.jacobian_evaluations = self._done["njev"] + (int(getattr(s, "njev", 0)) if s is not None else 0) + self._own_jac
        st.factorizations = self._done["nlu"] + (int(getattr(s, "nlu", 0)) if s is not None else 0) + self._own_lu
        st.neighbour_rebuilds = int(_system_rebuilds(self.sys)) + int(self.cm.n_rebuilds)

    def _step(self):
        s = self.solver
        try:
            # an explicit RK trial step far past its stability limit overflows inside a stage;
            # scipy then sees a NaN error norm and rejects the step (h × 0.2) — a rejection, not
            # a result: its RuntimeWarning is silenced here, the accepted state is checked for
            # finiteness by the base class and the trial evaluations are counted (_rhs)
            with np.errstate(invalid="ignore", over="ignore"):
                message = s.step()
        except (np.linalg.LinAlgError, RuntimeError, ZeroDivisionError) as exc:
            # SuperLU: "Factor is exactly singular"; LAPACK: singular matrix
            raise Divergence(Status.NEWTON_FAILED, s.t, "iteration matrix",
                             f"{type(exc).__name__}: {exc} (I − h·J singular at h = {s.step_size or 0.0:.3g} s); "
                             f"check the Jacobian or add damping") from None
        self._dense_out = None
        if s.status == "failed":
            h = s.step_size if s.step_size is not None else float("nan")
            text = str(message or "solver failed")
            low = text.lower()
            status = Status.NEWTON_FAILED if ("convergence" in low or "singular" in low) else Status.STEP_TOO_SMALL
            raise Divergence(status, s.t, f"{self.method} step",
                             f"scipy: {text.rstrip('.')}; last step {h:.3g} s at rtol = {self.opts['rtol']:.3g}")
        self.stats.steps += 1
        h = s.step_size
        self._last_h = h
        if self._deadline is not None and self.stats.steps % 64 == 0 and time.perf_counter() > self._deadline:
            self._sync_stats()
            raise Divergence(Status.WALL_LIMIT, self.t, "wall time", f"{self._max_wall:g} s, inside a stretch at solver t = {s.t:.6g} s")
        if self.opts["min_step"] is not None and h < self.opts["min_step"] and s.t < self._bound:
            raise Divergence(Status.STEP_TOO_SMALL, s.t, f"{self.method} step",
                             f"accepted step {h:.3g} s < min_step = {self.opts['min_step']:.3g} s")

    def _at(self, t):
        """y at t within the solver's last step (its end, or its dense output)."""
        s = self.solver
        if t == s.t:
            return s.y.copy()
        if self._dense_out is None:
            self._dense_out = s.dense_output()
        return self._dense_out(t)

    def _set_state(self, t, y):
        n = self.n
        self.t = float(t)
        self.y = y
        self.q = y[:n].copy()
        self.v = y[n:2 * n].copy()
        self.work = y[2 * n:2 * n + N_WORK].copy()
        self.lam = y[2 * n + N_WORK:2 * n + N_WORK + self.nb].copy()
        self.xi = y[2 * n + N_WORK + self.nb:].copy()

    def _relax(self, t, y, h):
        """Carry (t, y) over [t, t + h] with Radau IIA (analytic J, reduced solve); return the end.

        Used where the drive rate reverses: the velocities of particles in stick follow the
        grip within ~1e-11 s (m v_s / (μ F_n)), a jump on the solvers' time scale. scipy's
        BDF and LSODA see that jump in their error estimate at every step size down to
        ~1e-12 s and stop (step-too-small, measured at the first reversal of the nine-mode
        scene on 16); Radau, L-stable and stiffly accurate, steps over it. Its counters are
        added to the statistics.
        """
        r = NoiseTolerantRadau(self._rhs, t, y, t + h, rtol=self.opts["rtol"], atol=self.atol, jac=self._jac)
        if not (self.nb or self.nx):  # the reduction assumes the (q, v) blocks only: not with λ or ξ
            r.lu, r.solve_lu = reduced_linear_algebra(r, self.n, np.asarray(self.model.mass_vector, float), lambda: self._KC)
        try:
            while r.status == "running":
                message = r.step()
                self.stats.steps += 1
        except (np.linalg.LinAlgError, RuntimeError, ZeroDivisionError) as exc:
            message = f"{type(exc).__name__}: {exc}"
            r.status = "failed"
        for k in self._done:
            self._done[k] += int(getattr(r, k, 0))
        if r.status == "failed":
            raise Divergence(Status.STEP_TOO_SMALL, r.t, "Radau start-up at the drive reversal",
                             f"scipy: {message}; change relax_step (now {h:.3g} s)")
        return r.t, r.y.copy()

    # ---- the schedule's state conditions ---------------------------------------------------------
    def _condition(self):
        """``done(aux) -> bool`` of the current segment's state condition, or None (angle end)."""
        seg = getattr(self, "segment", None)
        if seg is None or not self.opts["events"] or seg.end not in ("contact", "zero_torque"):
            return None
        ctrl = self.model.controller
        d = float(seg.direction)
        if seg.end == "contact":
            thr = ctrl.contact_torque
            # the curve torque, as LoadController.update: torque through the bar to the fixed grip
            return lambda aux: d * aux[AUX_TORQUE] >= thr
        thr = ctrl.zero_torque
        return lambda aux: -d * aux[AUX_TORQUE] <= thr

    def _locate(self, done, t_lo, t_hi):
        """The crossing of ``done`` in (t_lo, t_hi] on the dense output: the first time found where it holds."""
        seg = self.segment
        ctrl = self.model.controller
        if seg.end == "contact":
            d, thr = float(seg.direction), ctrl.contact_torque
            g = lambda aux: d * aux[AUX_TORQUE] - thr
        else:
            d, thr = float(seg.direction), ctrl.zero_torque
            g = lambda aux: thr + d * aux[AUX_TORQUE]
        g_lo = g(self._probe(t_lo, self._at(t_lo)))
        g_hi = g(self._probe(t_hi, self._at(t_hi)))
        side = 0
        for _ in range(200):
            if t_hi - t_lo <= self.xtol:
                break
            # Illinois false position, kept inside the bracket
            t = t_hi - g_hi * (t_hi - t_lo) / (g_hi - g_lo) if g_hi != g_lo else 0.5 * (t_lo + t_hi)
            width = t_hi - t_lo
            t = min(max(t, t_lo + 0.01 * width), t_hi - 0.01 * width)
            val = g(self._probe(t, self._at(t)))
            if done(self._sys_aux):
                t_hi, g_hi = t, val
                if side == 1:
                    g_lo *= 0.5
                side = 1
            else:
                t_lo, g_lo = t, val
                if side == -1:
                    g_hi *= 0.5
                side = -1
        return t_hi

    # ---- stepping ------------------------------------------------------------------------------
    def _advance(self, t_end, theta_a, omega):
        t_a = self.t
        bound = getattr(self, "segment_end", math.inf)
        bound = bound if bound >= t_end else math.inf
        s = self.solver
        y = self.y
        restart = (s is None or omega != self._omega or self.opts["restart"] == "control"
                   or abs(theta_a - self._theta(t_a)) > 1e-12 * max(1.0, abs(theta_a))
                   or (bound < self._bound and s.t < bound) or s.status != "running" and s.t < t_end)
        if restart:
            reversal = s is not None and omega != self._omega
            h0 = self.opts.get("relax_step")
            if reversal and h0:
                # the drive rate jumped: let the stick-friction velocities follow it (Radau)
                # before the multistep solver starts
                self._set_line(theta_a, t_a, omega)
                t_a, y = self._relax(t_a, y, min(h0, 0.5 * (t_end - t_a)))
                theta_a = self._theta(t_a)
            self._new_solver(t_a, y, theta_a, omega, t_end if self.opts["restart"] == "control" else bound)
        s = self.solver
        done = self._condition()
        if done is not None:
            c = self._cached
            aux0 = c[5] if (c is not None and c[0] == t_a) else self._probe(t_a, y)
            if done(aux0):
                done = None  # already met: the controller switches at the next control instant
        t_lo = t_a
        while True:
            if s.t < t_end and s.status == "running":
                self._step()
                if done is None:
                    continue
                t_chk = min(s.t, t_end)
            else:
                t_chk = t_end
            if done is not None:
                if done(self._probe(t_chk, self._at(t_chk))):
                    t_e = self._locate(done, max(t_lo, s.t_old if s.t_old is not None else t_lo), t_chk)
                    self._finish(t_e)
                    return
                t_lo = t_chk
            if t_chk >= t_end:
                break
        self._finish(t_end)

    def _finish(self, t):
        s = self.solver
        if s.t < t:
            raise Divergence(Status.STEP_TOO_SMALL, s.t, f"{self.method} solver", f"stopped short of t = {t:.6g} s")
        self._set_state(t, self._at(t))
        self._cached = None
        self._sync_stats()


#: the accuracy ladders of the scipy solvers: ``macromol verify``'s, and the work–precision
#: sweep's, which switches the schedule at control instants (``events=False``) as every back end can
_VERIFY_LADDER = Ladder("rtol", (1e-4, 1e-6, 1e-8))
_WORK_PRECISION_LADDER = Ladder("rtol", (1e-3, 1e-4, 1e-5, 1e-6, 1e-7), {"events": False})
#: the option of the solvers that carry the first stretch after a reversal with Radau (BDF, LSODA)
RELAX_STEP = Option(1e-6, positive, "a time > 0 s", "Radau start-up stretch where the drive reverses (module docstring)")


def _radau_bdf_options():
    return {**_ScipyBackend.common_options,
            "jacobian": Option("analytic", lambda s: s in ("analytic", "fd"), "'analytic' or 'fd'",
                               "the analytic Jacobian, or scipy's (dense) finite differences", convert=str),
            "linalg": Option("auto", lambda s: s in ("auto", "reduced", "sparse", "dense"), "'auto', 'reduced', 'sparse' or 'dense'",
                             "iteration matrix: the n×n second-order reduction (reduced; auto with the analytic Jacobian), "
                             "or scipy's LU of the first-order matrix (dense: LAPACK, sparse: SuperLU)", convert=str)}


class _ImplicitWithSparseJacobian(_ScipyBackend):
    options = _radau_bdf_options()

    def _use_dense(self):
        la = self.opts["linalg"]
        return la == "dense" or (la in ("auto", "reduced") and self.N <= DENSE_LIMIT)

    def _solver_kwargs(self):
        # "fd": scipy's (dense) finite differences, N evaluations a Jacobian, for comparison
        return {"jac": self._jac} if self.opts["jacobian"] == "analytic" else {}

    def _prepare(self):
        if self.opts["linalg"] == "reduced" and self.opts["jacobian"] != "analytic":
            raise BackendError(f"{self.name} option linalg = 'reduced' needs jacobian = 'analytic' "
                               f"(the reduction uses the blocks K, C); allowed with jacobian = 'fd': 'auto', 'dense', 'sparse'")
        if self.opts["linalg"] == "reduced" and self.model.bonds is not None:
            raise BackendError(f"{self.name} option linalg = 'reduced' cannot run the slider law (material.law = 'slider'): "
                               f"the bonds' λ couple to the velocities; allowed: 'auto', 'dense', 'sparse'")
        m = self.model
        if self.opts["linalg"] == "reduced" and m.contact.has_stick and len(m.contacts.particle):
            raise BackendError(f"{self.name} option linalg = 'reduced' cannot run contact.friction_law = 'elastic-stick': "
                               f"the contacts' stick displacement ξ couples to the velocities; allowed: 'auto', 'dense', 'sparse'")
        super()._prepare()

    def _configure(self, solver):
        la = self.opts["linalg"]
        if self.opts["jacobian"] == "analytic" and la in ("auto", "reduced") and not (self.nb or self.nx):
            lu, solve = reduced_linear_algebra(solver, self.n, np.asarray(self.model.mass_vector, float), lambda: self._KC)
            solver.lu, solver.solve_lu = lu, solve


def reduced_linear_algebra(solver, n: int, mass, blocks):
    """``(lu, solve_lu)`` for a Radau/BDF solver whose J is :func:`first_order_jacobian`'s.

    ``lu(A)`` receives the solver's iteration matrix ``A = α I − β J`` and reads α = A[0, 0]
    and β = −A[0, n] (J's first row is the identity block's); it factorises the n×n matrix
    ``S = a² M − a C − K`` (a = α/β) of the blocks ``(K, C) = blocks()`` of the J that A was
    formed from (the solver's current J is always the last one its ``jac`` returned; the
    third item of ``blocks()`` numbers the Jacobians).
    ``solve_lu(LU, b)`` then solves ``A x = b`` exactly (module docstring). Counts the
    factorisations in ``solver.nlu`` as scipy's own ``lu`` does.
    """
    import scipy.linalg as sla
    import scipy.sparse.linalg as spla

    dense = n <= REDUCED_DENSE_LIMIT
    cache = {}

    def lu(A):
        solver.nlu += 1
        alpha, beta = A[0, 0], -A[0, n]
        a = alpha / beta
        K, C, key = blocks()
        if dense:
            if cache.get("key") != key:  # dense copies once per Jacobian, not per factorisation
                cache.update(key=key, K=K.toarray(), C=C.toarray())
            S = -(a * cache["C"] + cache["K"])
            S[np.diag_indices(n)] += a * a * mass
            f = sla.lu_factor(S, overwrite_a=True, check_finite=False)
            fsolve = lambda r: sla.lu_solve(f, r, check_finite=False)
        else:
            S = (sp.diags(a * a * mass) - a * C - K).tocsc()
            fsolve = spla.splu(S).solve
        return fsolve, a, beta, C

    def solve_lu(LU, b):
        fsolve, a, beta, C = LU
        b = b / beta
        bq, bv, bw = b[:n], b[n:2 * n], b[2 * n:]
        xq = fsolve(mass * (bv + a * bq) - C @ bq)
        return np.concatenate([xq, a * xq - bq, bw / a])

    return lu, solve_lu


@register
class ScipyRadau(_ImplicitWithSparseJacobian):
    """Radau IIA (order 5, L-stable) on the analytic sparse Jacobian."""

    name = "scipy-radau"
    method = "Radau"
    solver_class = NoiseTolerantRadau
    capabilities = Capabilities(kind="implicit", order=5, adaptive=True, native_events=True, uses_jacobian=True, knob="rtol")
    colour, marker = "#2ca02c", "^"
    verify_ladder = _VERIFY_LADDER
    work_precision_ladder = _WORK_PRECISION_LADDER


@register
class ScipyBDF(_ImplicitWithSparseJacobian):
    """Variable-order BDF (NDF, orders 1–``max_order``) on the analytic sparse Jacobian."""

    name = "scipy-bdf"
    method = "BDF"
    solver_class = CappedBDF
    capabilities = Capabilities(kind="implicit", order=2, adaptive=True, native_events=True, uses_jacobian=True, knob="rtol")
    colour, marker = "#d62728", "v"
    verify_ladder = _VERIFY_LADDER
    work_precision_ladder = _WORK_PRECISION_LADDER
    options = {**_radau_bdf_options(),
               "relax_step": RELAX_STEP,
               "max_order": Option(2, lambda k: 1 <= k <= 5, "an integer in [1, 5]",
                                   "highest BDF order (orders ≥ 3 are not A-stable: see the module docstring)", convert=int)}

    def _configure(self, solver):
        super()._configure(solver)
        solver.max_order = self.opts["max_order"]


@register
class ScipyLSODA(_ScipyBackend):
    """LSODA: Adams (non-stiff) / BDF (stiff) with automatic switching; dense Jacobian or none."""

    name = "scipy-lsoda"
    method = "LSODA"
    solver_class = si.LSODA
    # t_bound = inf makes LSODA's first step huge: "repeated convergence failures" at t = 0;
    # its own first-step estimate also fares better after a reversal than the carried step
    finite_horizon = True
    carry_first_step = False
    capabilities = Capabilities(kind="implicit", order=12, adaptive=True, native_events=True, uses_jacobian=True, knob="rtol")
    colour, marker = "#9467bd", "D"
    verify_ladder = _VERIFY_LADDER
    work_precision_ladder = _WORK_PRECISION_LADDER
    options = {**_ScipyBackend.common_options,
               "relax_step": RELAX_STEP,
               "jacobian": Option("analytic", lambda s: s in ("analytic", "fd"), "'analytic' or 'fd'",
                                  "the analytic Jacobian (dense: LSODA has no sparse path), or LSODA's own differences", convert=str),
               "max_order": Option(None, lambda k: 1 <= k <= 5, "an integer in [1, 5]",
                                   "highest order of LSODA's stiff (BDF) method (orders ≥ 3 are not A-stable: module docstring; "
                                   "default 2 with contact.friction_law = 'elastic-stick', LSODA's own 5 otherwise)",
                                   convert=int)}

    def _solver_kwargs(self):
        return {"jac": self._jac} if self.opts["jacobian"] == "analytic" else {}

    def _configure(self, solver):
        # scipy's LSODA class has no order option, but its core reads the stiff order cap
        # MXORDS from IWORK(9) at the first call (istate = 1, before any step): the cap of
        # scipy-bdf, for the same reason (the lattice's lightly damped low modes lie outside
        # the stability wedges of BDF orders 3-5). With the stick law LSODA's BDF sat at order
        # 4 with ~1e-7 s steps in grip contact (from numba-hht's end of mode 7 on 16: 83 399
        # steps, 40 s; capped at 2: 895 steps, 0.9 s), and the nine modes did not finish in
        # 900 s. The regularised law completes uncapped, and its published LSODA figures
        # (docs/benchmarks.md, docs/verification.md) were measured so: its default stays
        # LSODA's own 5 until they are re-measured (capped: 11 702 steps against 27 304 on 16,
        # same peaks, ledger 2.6e-5 against 3.9e-6). tests/test_scipy.py checks that the cap
        # holds, so a scipy release that moves the work array fails a test instead of
        # silently ignoring the option.
        cap = self.opts["max_order"]
        if cap is None:
            cap = 2 if self.nx else 5
        solver._lsoda_solver._integrator.iwork[8] = cap


@register
class ScipyDOP853(_ScipyBackend):
    """Explicit Dormand–Prince 8(5,3): the explicit high-order comparison (stability-bound steps)."""

    name = "scipy-dop853"
    method = "DOP853"
    solver_class = si.DOP853
    capabilities = Capabilities(kind="explicit", order=8, adaptive=True, native_events=True, uses_jacobian=False, knob="rtol")
    colour, marker = "#8c564b", "P"
    verify_ladder = _VERIFY_LADDER
    # stability-limited: the cost hardly depends on the knob (at rtol 1e-2 and 1e-3 it lands
    # close while its ledger is broken: docs/benchmarks.md)
    work_precision_ladder = Ladder("rtol", (1e-2, 1e-3, 1e-7), {"events": False})

    def _solver_kwargs(self):
        return {}
