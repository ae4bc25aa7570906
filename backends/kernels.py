"""Compiled (numba) kernels that reproduce :meth:`macromol.core.Model.evaluate` to round-off.

Contract
--------
:class:`CompiledModel` flattens a :class:`~macromol.core.Model` once into contiguous arrays
(:class:`ModelArrays`, a namedtuple numba passes as ONE argument) and answers the same
questions as the pure-numpy reference, fast:

* ``forces(q, v, θ_R, ω_R) -> (Q, aux)``: generalised force of paper eq. (2) in the layout of
  the reference (the free particles' xyz, particle-major, then the left rotor angle when the
  grips are sockets) and the aux vector (:data:`AUX_NAMES`, index constants ``AUX_*``, the
  order of ``backends/layout.py``). Fresh arrays each call.
* ``jacobian(q, v, θ_R, ω_R) -> (K, C)``: ∂Q/∂q and ∂Q/∂v as CSR, the blocks of
  ``Model._jacobian``; the sparsity pattern (COO → CSR map) is cached per neighbour-list
  build, so a call only refills the data arrays.
* ``evaluate(q, v, θ_R, ω_R)``: a dict with the keys and meaning of the reference
  :class:`~macromol.core.model.Evaluation` (force, acceleration, torque, drive_torque,
  contact_torque, energy, rates, positions), for one-to-one comparisons.

Agreement with the reference is to round-off (same formulas in the same form: the product
form of φ, Adams STEP, the exact piecewise-polynomial potential, the contact law); only the
order of summation differs.

Neighbour list: a Verlet list of every pair closer than ``cutoff + skin`` at the positions
of the last build (cell list, O(N), :func:`build_neighbours`), int64 (P, 2), j < k, sorted.
``forces``/``jacobian`` rebuild it when any particle (free or glued) has moved more than
``skin/2`` since that build, so no interacting pair is ever missed (two particles that each
moved ≤ skin/2 came closer by ≤ skin). A non-finite state makes ``forces`` return NaN
everywhere (never a partial answer, never an exception).

Low-level kernels
-----------------
All ``@njit(cache=True, fastmath=False, error_model="numpy")``, callable from other njit
code (the integrators' compiled time loops), flat array arguments, preallocated outputs, no
allocation in the force path::

    m = cm.args                     # ModelArrays: model arrays + scratch, passed as ONE argument
    pairs = cm.neighbours           # or from build_neighbours / refresh_neighbours
    Q = np.empty(cm.ndof); aux = np.empty(N_AUX)
    generalized_force(q, v, theta_R, omega_R, m, pairs, Q, aux, with_energy)
    pairs, status = refresh_neighbours(q, theta_R, m, pairs, pos_build)  # Verlet check in a loop
    n = jacobian_size(m, pairs)     # depends on the pair list only
    jacobian_triplets(q, v, theta_R, omega_R, m, pairs, rows, cols, valsK, valsC)   # COO
    jacobian_csr_data(q, v, theta_R, omega_R, m, pairs, index, dataK, dataC)        # cached map

``with_energy=False`` skips the potentials (aux U_* and KE are then 0); torques, driven
power and dissipation rates are always filled. ``m`` carries scratch arrays (``state``: the
position/velocity/force row of every particle; ``pbuf``/``ibuf``: pair batches; ``jtmp``,
``jdiag``: Jacobian work): every call overwrites them, so concurrent callers each need their
own copy (:meth:`CompiledModel.private_args`). ``pairs`` must hold valid indices (not
checked). From Python each kernel call costs a few µs of dispatch (numba unboxes the tuple);
compiled callers pay none.

Physics, each kernel naming its source: pair force = paper eq. (3),
``F = A0 l² (ξ-1)^p Π(ξ-α_i) STEP(ξ, R s, 1, R, 0) + f ẋ`` (F > 0 attraction), potential =
its exact antiderivative (``ForceLaw._potential_pieces``, Horner in t = ξ − c); equations of
motion = paper eq. (2); grip contact per DESIGN (Adams IMPACT normal force and regularised
Coulomb friction at the particle centre, :mod:`macromol.core.contact`); left rotor
``J θ̈_L = T_contact,left − k θ_L − c θ̇_L``.
"""
from __future__ import annotations

import math
import time
from collections import namedtuple

import numpy as np
import scipy.sparse as sp
from numba import njit

__all__ = [
    "AUX_NAMES", "N_AUX", "ModelArrays", "CompiledModel", "flatten_model",
    "generalized_force", "jacobian_size", "jacobian_triplets", "jacobian_csr_data", "fill_positions",
    "neighbour_status", "build_neighbours", "refresh_neighbours", "time_pair_force", "slider_commit", "slider_reset",
    "AUX_TORQUE", "AUX_DRIVE_TORQUE", "AUX_CONTACT_TORQUE_LEFT", "AUX_CONTACT_TORQUE_RIGHT",
    "AUX_U_PAIR", "AUX_U_CONTACT", "AUX_U_SPRING", "AUX_U_GRAVITY", "AUX_KE", "AUX_DRIVEN_POWER",
    "AUX_D_PAIR", "AUX_D_CONTACT", "AUX_D_FRICTION", "AUX_D_GRIP",
]

# ---- aux vector layout (same order as backends/layout.py) -------------------------------------
AUX_TORQUE = 0                # curve torque: left element (socket) or left glued-layer reaction
AUX_DRIVE_TORQUE = 1          # torque the drive applies to the right grip
AUX_CONTACT_TORQUE_LEFT = 2   # raw contact torque on the left grip
AUX_CONTACT_TORQUE_RIGHT = 3  # raw contact torque on the right grip
AUX_U_PAIR = 4
AUX_U_CONTACT = 5
AUX_U_SPRING = 6
AUX_U_GRAVITY = 7
AUX_KE = 8
AUX_DRIVEN_POWER = 9
AUX_D_PAIR = 10
AUX_D_CONTACT = 11
AUX_D_FRICTION = 12
AUX_D_GRIP = 13
N_AUX = 14
AUX_NAMES = (
    "torque", "drive_torque", "contact_torque_left", "contact_torque_right",
    "U_pair", "U_contact", "U_spring", "U_gravity", "KE",
    "driven_power", "D_pair_rate", "D_contact_rate", "D_friction_rate", "D_grip_rate",
)

#: Everything the kernels read, flattened once. Arrays are C-contiguous float64 / int64 so
#: one compiled specialisation serves every model (and the on-disk cache is reused).
ModelArrays = namedtuple("ModelArrays", [
    # layout
    "rest",              # (N, 3) rest positions [m]
    "mass",              # (N,) particle masses [kg]
    "slot",              # (N,) free slot of each particle, -1 for glued
    "free",              # (n_free,) particle index of each free slot
    "glued_left",        # (nl,) particles glued to the fixed left grip (clamped scene)
    "glued_right",       # (nr,) particles glued to the driven right grip
    "glued_right_rest",  # (nr, 3) their rest positions (rotated by θ_R about x)
    # force law, eq. (3), dimensionless ξ = x / l
    "roots",             # (n_r,) unit roots with the first root repeated p more times
    "inv_spacing",       # 1 / l
    "force_scale",       # A0 l² [N]
    "stiffness_scale",   # A0 l [N/m]
    "energy_scale",      # A0 l³ [J]
    "f",                 # pair damping f = eta0 l [N s/m]
    "f_step",            # 1.0: the damping is weighted by the STEP envelope (smooth at the cutoff), 0.0: literal f
    "xi_s",              # envelope start R s
    "xi_R",              # envelope end R (= cutoff / l)
    "cutoff",            # R l [m]
    "skin",              # Verlet skin [m]
    "pot_c",             # centre c of the potential polynomials (t = ξ - c)
    "pot_inner",         # coefficients (low → high) of u on ξ < R s, zero-padded
    "pot_outer",         # coefficients of u on R s ≤ ξ < R, zero-padded to the same length
    # staircase law (core.forcelaw.StaircaseLaw; st_n = 0 for the paper's law): per class k
    "st_n",              # number of shear-carrying classes whose basin is a staircase
    "st_class",          # (K, 8): d, lower, upper, ramp_lower, ramp_upper, period ω, slope φ'(d), u(upper)
    "st_delta",          # (K,) potential offset below basin k: ∫_basin (φ_paper - φ_staircase)
    "st_nb",             # (K,) breakpoints of basin k
    "st_bp",             # (K, NB) breakpoints in ξ, padded with +inf
    "st_J",              # (K, NB) ∫_{b_i}^{upper} φ at each breakpoint
    "st_a", "st_eps",    # tooth rise half-width a and drop width ε (units of the period)
    "st_hard",           # hardening η: share of the bond stiffness kept as a linear spring
    # slider law (core.slider; sl_n = 0 otherwise): per bond b
    "sl_n",              # number of slider bonds
    "sl_pairs",          # (B, 2) particle pair of bond b
    "sl_d",              # (B,) its lattice distance d (units of l)
    "sl_ey",             # (B,) its yield stretch e_y (units of l)
    "sl_exp",            # flow-rule exponent n
    "sl_eta",            # hardening η: the share of the bond kept elastic
    "sl_ode",            # (1,) int64: 1 = λ is given in sl_lam1 by the caller (ODE back ends), 0 = λ₁ from the step's midpoint rule
    # slider history and scratch (mutable): committed (ξ₀, λ₀), and the last evaluation's ξ₁, λ₁, dλ₁/dξ₁, λ̇
    "sl_xi0", "sl_lam0", "sl_xi1", "sl_lam1", "sl_dlam", "sl_rate",
    # grip contacts (DESIGN: Adams IMPACT + regularised Coulomb friction)
    "c_particle", "c_grip", "c_normal", "c_offset",
    "c_k", "c_exp", "c_damp", "c_depth", "c_mu", "c_vs", "c_radius",
    "c_secant",          # 1.0: Jacobian uses max(tangent, secant) of the friction law (Newton tangent)
    # elastic-stick friction (core.stick; fr_on = 0 for the regularised law, whose c_mu then is μ; c_mu = 0 otherwise)
    "fr_on",             # 1: the tangential force is the stick spring's, −k_t(δ) R Tᵀξ
    "fr_kcoef",          # κ k e: k_t = fr_kcoef δ^(e−1)
    "fr_cy",             # μ / (κ e): the cap y = fr_cy δ
    "fr_n",              # flow-rule exponent n
    "fr_T",              # (M, 2, 3) face-plane basis (t₁, t₂) of each candidate in the grip frame
    "fr_ode",            # (1,) int64: 1 = ξ is given in fr_xi1 by the caller (ODE back ends), 0 = ξ₁ from the step's midpoint rule
    # stick history and scratch (mutable): committed grip-frame position q₀, δ₀, ξ₀; the last
    # evaluation's q₁, δ₁, ξ₁, its tangent ∂ξ₁/∂u₁ (2×2, row-major) and ∂ξ₁/∂δ₁, ξ̇ (ODE) and step dissipation
    "fr_q0", "fr_d0", "fr_xi0", "fr_q1", "fr_d1", "fr_xi1", "fr_dxu", "fr_dxd", "fr_rate", "fr_diss",
    # left rotor (socket grips)
    "has_rotor", "rotor_J", "rotor_k", "rotor_c",
    "gravity",           # along -z [m/s²]
    "n_free", "ndof",
    # scratch, overwritten by every call
    "state",             # (N, 9): position (0:3), velocity (3:6), force (6:9) of every particle
    "pbuf",              # (6, BATCH) float batch buffers of the pair kernel
    "ibuf",              # (2, BATCH) uint64 batch buffers (row offsets of j and k in state)
    "jtmp",              # (36, 3) small vectors and 3×3 blocks of the Jacobian kernels
    "jdiag",             # (N, 18) diagonal blocks ∂F_i/∂r_i (0:9) and ∂F_i/∂v_i (9:18), row-major
])

#: list entries per batch of the pair kernel: the law is evaluated in vectorised passes over
#: a batch that stays in L1 (64 to 512 measured within noise of each other)
BATCH = 256
_KERNEL = dict(cache=True, fastmath=False, error_model="numpy")  # numpy semantics: x/0 → inf/nan


def _f64(a, shape=None):
    out = np.array(a, dtype=np.float64, copy=True)
    if shape is not None:
        out = out.reshape(shape)
    return np.ascontiguousarray(out)


def _i64(a):
    return np.ascontiguousarray(np.array(a, dtype=np.int64, copy=True).ravel())


def _coefficients(poly) -> np.ndarray:
    # Polynomial in t with the identity domain/window mapping → plain monomial coefficients
    return _f64(poly.convert().coef)


def _staircase_arrays(law) -> dict:
    """The staircase law's tables (empty, st_n = 0, for the paper's law)."""
    classes = getattr(law, "plastic_classes", ())
    K = len(classes)
    if K == 0:
        return dict(st_n=0, st_class=np.zeros((0, 8)), st_delta=np.zeros(0), st_nb=np.zeros(0, dtype=np.int64),
                    st_bp=np.zeros((0, 1)), st_J=np.zeros((0, 1)), st_a=0.5, st_eps=0.0, st_hard=0.0)
    deltas, tops = law._offsets
    tables = law.breakpoints
    nb = max(len(b) for b, _ in tables)
    bp = np.full((K, nb), np.inf)
    J = np.zeros((K, nb))
    for k, (b, Jk) in enumerate(tables):
        bp[k, : len(b)] = b
        J[k, : len(b)] = Jk
    cls = np.array([[c.distance, c.lower, c.upper, c.ramp_lower, c.ramp_upper, c.period, c.slope, tops[k]]
                    for k, c in enumerate(classes)])
    return dict(st_n=K, st_class=_f64(cls), st_delta=_f64(deltas), st_nb=_i64([len(b) for b, _ in tables]),
                st_bp=_f64(bp), st_J=_f64(J), st_a=float(law.rise_half_width), st_eps=float(law.tooth_drop),
                st_hard=float(law.hardening))


def _slider_arrays(model) -> dict:
    """The slider bonds and their history arrays (empty, sl_n = 0, for the other laws)."""
    bonds = getattr(model, "bonds", None)
    B = 0 if bonds is None else len(bonds)
    law = model.law
    pairs = np.zeros((0, 2), dtype=np.int64) if B == 0 else bonds.pairs
    rest = np.asarray(model.lattice.positions)
    xi0 = (np.linalg.norm(rest[pairs[:, 0]] - rest[pairs[:, 1]], axis=1) / law.spacing) if B else np.zeros(0)
    return dict(sl_n=int(B), sl_pairs=_i64(pairs).reshape(-1, 2), sl_d=_f64(bonds.distance if B else []),
                sl_ey=_f64(bonds.yield_stretch if B else []), sl_exp=float(bonds.exponent) if B else 2.0,
                sl_eta=float(bonds.hardening) if B else 0.0, sl_ode=np.zeros(1, dtype=np.int64),
                sl_xi0=_f64(xi0), sl_lam0=np.zeros(B), sl_xi1=_f64(xi0), sl_lam1=np.zeros(B),
                sl_dlam=np.zeros(B), sl_rate=np.zeros(B))


def _stick_arrays(model) -> dict:
    """The elastic-stick friction's constants and history arrays (fr_on = 0 for the regularised law)."""
    con = model.contact
    M = len(model.contacts.particle)
    on = bool(getattr(con, "has_stick", False))
    if on:
        from ..core.stick import tangent_basis

        par = con.stick()
        T = tangent_basis(model.contacts.local_normal) if M else np.zeros((0, 2, 3))
        kcoef, cy, n = par.tangential_ratio * par.stiffness * par.exponent, par.yield_ratio, par.stick_exponent
    else:
        T, kcoef, cy, n = np.zeros((M, 2, 3)), 0.0, 0.0, 2.0
    return dict(fr_on=1 if on else 0, fr_kcoef=float(kcoef), fr_cy=float(cy), fr_n=float(n),
                fr_T=_f64(T, (M, 2, 3)), fr_ode=np.zeros(1, dtype=np.int64),
                fr_q0=np.zeros((M, 3)), fr_d0=np.full(M, -1.0), fr_xi0=np.zeros((M, 2)), fr_q1=np.zeros((M, 3)),
                fr_d1=np.full(M, -1.0), fr_xi1=np.zeros((M, 2)), fr_dxu=np.zeros((M, 4)), fr_dxd=np.zeros((M, 2)),
                fr_rate=np.zeros((M, 2)), fr_diss=np.zeros(M))


def flatten_model(model) -> ModelArrays:
    """The :class:`ModelArrays` of a :class:`~macromol.core.Model` (copies; built once)."""
    lat, law, con = model.lattice, model.law, model.contact
    N = lat.n
    c, xs, R, u_inner, u_outer = law._potential_pieces
    roots = np.concatenate([np.ones(law.p), law.unit_roots])  # = law._all_roots(): product order
    assert len(roots) >= 2, "the pair kernel peels the first and last root off its product loop"
    # both potential pieces padded with zero high-order coefficients to one length: Horner
    # through leading zeros is exact (0·t + 0 = 0), and one length lets the pair kernel pick
    # the piece per pair inside a single vectorised Horner pass
    pot_inner, pot_outer = _coefficients(u_inner), _coefficients(u_outer)
    n_pot = max(len(pot_inner), len(pot_outer))
    pot_inner = np.concatenate([pot_inner, np.zeros(n_pot - len(pot_inner))])
    pot_outer = np.concatenate([pot_outer, np.zeros(n_pot - len(pot_outer))])
    st = _staircase_arrays(law)
    sl = _slider_arrays(model)
    fr = _stick_arrays(model)
    cts = model.contacts
    rotor = model.rotor
    n_free = len(model.free)
    slot = np.full(N, -1, dtype=np.int64)
    slot[np.asarray(model.free, dtype=np.int64)] = np.arange(n_free)
    return ModelArrays(
        rest=_f64(lat.positions, (N, 3)),
        mass=_f64(lat.masses),
        slot=slot,
        free=_i64(model.free),
        glued_left=_i64(model.glued_left),
        glued_right=_i64(model.glued_right),
        glued_right_rest=_f64(lat.positions[np.asarray(model.glued_right, dtype=np.int64)], (-1, 3)),
        roots=_f64(roots),
        inv_spacing=1.0 / float(law.spacing),
        force_scale=float(law.force_scale),
        stiffness_scale=float(law.A0 * law.spacing),
        energy_scale=float(law.A0 * law.spacing**3),
        f=float(law.f),
        f_step=1.0 if getattr(law, "damping_envelope", "literal") == "step" else 0.0,
        xi_s=float(xs),
        xi_R=float(R),
        cutoff=float(law.cutoff),
        skin=float(model.skin),
        pot_c=float(c),
        pot_inner=pot_inner,
        pot_outer=pot_outer,
        **st,
        **sl,
        c_particle=_i64(cts.particle),
        c_grip=_i64(cts.grip),
        c_normal=_f64(cts.local_normal, (-1, 3)),
        c_offset=_f64(cts.offset),
        c_k=float(con.stiffness), c_exp=float(con.exponent), c_damp=float(con.damping),
        c_depth=float(con.damping_depth), c_mu=0.0 if fr["fr_on"] else float(con.friction),
        c_vs=float(con.stiction_velocity),
        c_radius=float(con.radius),
        c_secant=0.0,
        **fr,
        has_rotor=rotor is not None,
        rotor_J=float(rotor.inertia) if rotor is not None else 0.0,
        rotor_k=float(rotor.stiffness) if rotor is not None else 0.0,
        rotor_c=float(rotor.damping) if rotor is not None else 0.0,
        gravity=float(model.gravity),
        n_free=int(n_free),
        ndof=int(model.ndof),
        state=np.zeros((N, 9)),
        pbuf=np.zeros((6, BATCH)),
        ibuf=np.zeros((2, BATCH), dtype=np.uint64),
        jtmp=np.zeros((36, 3)),
        jdiag=np.zeros((N, 18)),
    )


# =============================================================================================
# state → particle positions and velocities (columns 0:3 and 3:6 of m.state)
# =============================================================================================
@njit(**_KERNEL, inline="always")
def _row(i):
    """Offset of particle i's row in the flat state view. Unsigned, so numba emits no
    negative-index wraparound code for the W[...] accesses (measurably faster)."""
    return np.uint64(i) * np.uint64(9)


@njit(**_KERNEL)
def fill_positions(q, theta_R, m):
    """Positions of all particles into ``m.state[:, 0:3]`` (free from q, glued right turned by θ_R about x)."""
    W = m.state.reshape(m.state.size)  # flat view: row i at 9 i
    u1 = np.uint64(1)
    u2 = np.uint64(2)
    rest = m.rest
    for i in range(m.glued_left.shape[0]):
        p = m.glued_left[i]
        b = _row(p)
        W[b] = rest[p, 0]
        W[b + u1] = rest[p, 1]
        W[b + u2] = rest[p, 2]
    free = m.free
    for s in range(free.shape[0]):
        b = _row(free[s])
        W[b] = q[3 * s]
        W[b + u1] = q[3 * s + 1]
        W[b + u2] = q[3 * s + 2]
    nr = m.glued_right.shape[0]
    if nr:
        c = math.cos(theta_R)
        sn = math.sin(theta_R)
        gr = m.glued_right_rest
        for r in range(nr):
            b = _row(m.glued_right[r])
            W[b] = gr[r, 0]
            W[b + u1] = c * gr[r, 1] - sn * gr[r, 2]
            W[b + u2] = sn * gr[r, 1] + c * gr[r, 2]


@njit(**_KERNEL)
def _fill_state(q, v, theta_R, omega_R, m):
    """Positions, velocities and zeroed forces of all particles into ``m.state``.

    One pass writing whole rows (free, glued left, glued right partition the particles):
    the state of a large model lives in L2, and each extra pass over it costs as much as
    the pair work of a few hundred pairs.
    """
    W = m.state.reshape(m.state.size)
    u1 = np.uint64(1)
    u2 = np.uint64(2)
    u3 = np.uint64(3)
    u4 = np.uint64(4)
    u5 = np.uint64(5)
    u6 = np.uint64(6)
    u7 = np.uint64(7)
    u8 = np.uint64(8)
    free = m.free
    for s in range(free.shape[0]):
        b = _row(free[s])
        W[b] = q[3 * s]
        W[b + u1] = q[3 * s + 1]
        W[b + u2] = q[3 * s + 2]
        W[b + u3] = v[3 * s]
        W[b + u4] = v[3 * s + 1]
        W[b + u5] = v[3 * s + 2]
        W[b + u6] = 0.0
        W[b + u7] = 0.0
        W[b + u8] = 0.0
    rest = m.rest
    for i in range(m.glued_left.shape[0]):
        p = m.glued_left[i]
        b = _row(p)
        W[b] = rest[p, 0]  # the left grip of the clamped scene is fixed
        W[b + u1] = rest[p, 1]
        W[b + u2] = rest[p, 2]
        for c in range(3, 9):
            W[b + np.uint64(c)] = 0.0
    nr = m.glued_right.shape[0]
    if nr:
        c = math.cos(theta_R)
        sn = math.sin(theta_R)
        gr = m.glued_right_rest
        for r in range(nr):
            b = _row(m.glued_right[r])
            y = c * gr[r, 1] - sn * gr[r, 2]
            z = sn * gr[r, 1] + c * gr[r, 2]
            W[b] = gr[r, 0]
            W[b + u1] = y
            W[b + u2] = z
            # rigid rotation about x: v = ω x̂ × p
            W[b + u3] = 0.0
            W[b + u4] = omega_R * (-z)
            W[b + u5] = omega_R * y
            W[b + u6] = 0.0
            W[b + u7] = 0.0
            W[b + u8] = 0.0


# =============================================================================================
# pair force law, paper eq. (3)
# =============================================================================================
@njit(**_KERNEL, inline="always")
def _step(x, x0, h0, x1, h1):
    """Adams STEP(x, x0, h0, x1, h1) and its derivative (core.step)."""
    w = x1 - x0
    d = min(max((x - x0) / w, 0.0), 1.0)
    return h0 + (h1 - h0) * d * d * (3.0 - 2.0 * d), (h1 - h0) * 6.0 * d * (1.0 - d) / w


@njit(**_KERNEL, inline="always")
def _envelope(xi, xi_s, xi_R):
    """STEP(ξ, R s, 1, R, 0) and its derivative (Adams STEP, cubic; 1 below R s, 0 above R)."""
    return _step(xi, xi_s, 1.0, xi_R, 0.0)


@njit(**_KERNEL, inline="always")
def _sawtooth(z, a, eps):
    """Unit C¹ sawtooth and its slope (:func:`macromol.core.forcelaw.sawtooth`)."""
    zr = z - math.floor(z + 0.5)
    if abs(zr) <= a:
        return zr, 1.0
    t = (zr - a) / eps if zr > a else (zr + 1.0 - a) / eps
    p = a * (4.0 * t * t * t - 6.0 * t * t + 1.0) + eps * (2.0 * t * t * t - 3.0 * t * t + t)
    dp = (a * (12.0 * t * t - 12.0 * t) + eps * (6.0 * t * t - 6.0 * t + 1.0)) / eps
    return p, dp


@njit(**_KERNEL)
def _staircase_class_force(xi, k, m):
    """φ and φ' of the staircase in basin k (:meth:`StaircaseLaw._class_force`)."""
    c = m.st_class[k]
    S, dS = _sawtooth((xi - c[0]) / c[5], m.st_a, m.st_eps)
    if xi < c[3]:
        W, dW = _step(xi, c[1], 0.0, c[3], 1.0)
    else:
        W, dW = _step(xi, c[4], 1.0, c[2], 0.0)
    h = m.st_hard
    g = h * (xi - c[0]) + (1.0 - h) * c[5] * S
    return c[6] * g * W, c[6] * ((h + (1.0 - h) * dS) * W + g * dW)


@njit(**_KERNEL, inline="always")
def _staircase_bond(j, k, m):
    """Is pair (j, k) a staircase bond: its rest vector has an x component (core.forcelaw.staircase_pairs)."""
    return abs(m.rest[j, 0] - m.rest[k, 0]) > 0.5 / m.inv_spacing


@njit(**_KERNEL)
def _staircase_basin(xi, m):
    """The staircase basin that holds ξ, or -1 (the paper's law applies there)."""
    for k in range(m.st_n):
        if m.st_class[k, 1] < xi < m.st_class[k, 2]:
            return k
    return -1


_GAUSS_X = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526])
_GAUSS_W = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538])


@njit(**_KERNEL)
def _staircase_potential(xi, u_paper, m):
    """Exact dimensionless potential of the staircase law (:meth:`StaircaseLaw.u`).

    Inside basin k: ``u(upper) - J(b_i) - ∫_ξ^{b_i+1} φ`` by 4-point Gauss–Legendre over the
    one polynomial piece (exact); elsewhere the paper's ``u`` plus the offsets of the basins above.
    """
    k = _staircase_basin(xi, m)
    if k < 0:
        u = u_paper
        for kk in range(m.st_n):
            if xi <= m.st_class[kk, 1]:
                u += m.st_delta[kk]
        return u
    nb = m.st_nb[k]
    b = m.st_bp[k]
    i = np.searchsorted(b[:nb], xi, side="right") - 1
    i = min(max(i, 0), nb - 2)
    x1 = b[i + 1]
    half = 0.5 * (x1 - xi)
    mid = 0.5 * (x1 + xi)
    s = 0.0
    for g in range(4):
        f, _ = _staircase_class_force(mid + half * _GAUSS_X[g], k, m)
        s += _GAUSS_W[g] * f
    return m.st_class[k, 7] - (m.st_J[k, i + 1] + half * s)


@njit(**_KERNEL)
def _pair_forces(pairs, m, with_energy):
    """Accumulate the pair forces of eq. (3) into the force columns of ``m.state``.

    ``F = A0 l² (ξ-1)^p Π(ξ-α_i) S(ξ) + f ẋ`` (F > 0 attraction) along the line of centres:
    ``F_j = -F u``, ``F_k = +F u``, ``u = (r_j - r_k)/x``. Returns (U_pair, D_pair_rate).

    Work in batches of BATCH list entries, in three passes (a plain one-pass scalar loop
    measured ≈10.5 ns per list entry on the development machine, this ≈7.5):
    1. gather + compaction (scalar, branch-free): r² of every entry; r² and the state-row
       offsets of j and k are kept for the pairs inside the cutoff only (the reference gives
       exactly zero beyond it: S = 0 and no damping). NaN distances are kept: they propagate.
    2. the positional law (vectorised by LLVM: contiguous batch arrays, no branches, one
       pass per root of the product) — the product form and STEP of the reference.
    3. damping ``f ẋ`` and scatter (scalar); d = r_j - r_k is recomputed here (cheaper than
       storing it for every entry in pass 1) and j's force is accumulated in registers over
       its run of entries (the list is sorted by j).
    State rows are addressed through unsigned offsets (no negative-index wraparound code).
    """
    W = m.state.reshape(m.state.size)  # view: row i at 9 i
    br2 = m.pbuf[0]   # r² (pass 1), then ξ (pass 2)
    binv = m.pbuf[1]  # 1/x
    bF = m.pbuf[2]    # positional force
    bfd = m.pbuf[3]   # damping coefficient: f inside the cutoff, else 0
    bt = m.pbuf[4]    # t = ξ - c (energy only)
    bu = m.pbuf[5]    # u(ξ) (energy only)
    bjb = m.ibuf[0]   # row offset of j in W
    bkb = m.ibuf[1]   # row offset of k in W
    roots = m.roots
    nr = roots.shape[0]  # ≥ 7
    r_first = roots[0]
    r_last = roots[nr - 1]
    inv_l = m.inv_spacing
    xi_s = m.xi_s
    xi_R = m.xi_R
    w = xi_R - xi_s
    pot_c = m.pot_c
    pot_inner = m.pot_inner
    pot_outer = m.pot_outer
    n_pot = pot_inner.shape[0]
    cutoff = m.cutoff
    cut2 = cutoff * cutoff
    fs = m.force_scale
    f = m.f
    f_step = m.f_step
    u1 = np.uint64(1)
    u2 = np.uint64(2)
    u3 = np.uint64(3)
    u4 = np.uint64(4)
    u5 = np.uint64(5)
    u6 = np.uint64(6)
    u7 = np.uint64(7)
    u8 = np.uint64(8)
    u9 = np.uint64(9)
    U = 0.0
    D = 0.0
    P = pairs.shape[0]
    jl = -1                 # j whose position is cached (pass 1)
    jbl = np.uint64(0)
    pjx = 0.0
    pjy = 0.0
    pjz = 0.0
    run = False             # a j-run is open (pass 3)
    bj = np.uint64(0)
    ax = 0.0
    ay = 0.0
    az = 0.0
    qjx = 0.0
    qjy = 0.0
    qjz = 0.0
    vjx = 0.0
    vjy = 0.0
    vjz = 0.0
    for start in range(0, P, BATCH):
        stop = min(start + BATCH, P)
        # ---- pass 1: distances, keep the pairs inside the cutoff (branch-free compaction)
        n = 0
        for p in range(start, stop):
            j = pairs[p, 0]
            if j != jl:
                jl = j
                jbl = _row(j)
                pjx = W[jbl]
                pjy = W[jbl + u1]
                pjz = W[jbl + u2]
            kb = _row(pairs[p, 1])
            dx = pjx - W[kb]
            dy = pjy - W[kb + u1]
            dz = pjz - W[kb + u2]
            r2 = dx * dx + dy * dy + dz * dz
            br2[n] = r2
            bjb[n] = jbl
            bkb[n] = kb
            n += 0 if r2 >= cut2 else 1
        # ---- pass 2: positional force of eq. (3), vectorised over the batch
        for i in range(n):
            x = math.sqrt(br2[i])
            binv[i] = 1.0 / x
            bfd[i] = f if x < cutoff else 0.0  # damping only where the pair interacts (× S below for "step")
            xi = x * inv_l
            br2[i] = xi
            bF[i] = xi - r_first
        for r in range(1, nr - 1):  # (ξ-1)^p Π(ξ-α_i): product form, in the reference's order
            a = roots[r]
            for i in range(n):
                bF[i] *= br2[i] - a
        for i in range(n):  # last root, × STEP(ξ, R s, 1, R, 0) (d clipped to [0, 1] like Adams STEP)
            xi = br2[i]
            d = min(max((xi - xi_s) / w, 0.0), 1.0)
            env = 1.0 - d * d * (3.0 - 2.0 * d)
            bF[i] = fs * ((bF[i] * (xi - r_last)) * env)
            # damping weight: 1 (literal f) or the same envelope (f_step = 1), branch-free
            bfd[i] *= 1.0 - f_step * (1.0 - env)
        if m.st_n > 0:  # staircase law: the shear-carrying basins (scalar pass, only for that law)
            for i in range(n):
                k = _staircase_basin(br2[i], m)
                if k >= 0 and _staircase_bond(bjb[i] // u9, bkb[i] // u9, m):
                    ph, _ = _staircase_class_force(br2[i], k, m)
                    bF[i] = fs * ph
        if with_energy:
            # u(ξ): Horner over the padded coefficients of the piece of each pair, one
            # vectorised pass per coefficient (a scalar Horner per pair is latency-bound)
            for i in range(n):
                bt[i] = br2[i] - pot_c
                bu[i] = 0.0
            for c in range(n_pot - 1, -1, -1):
                ci = pot_inner[c]
                co = pot_outer[c]
                for i in range(n):
                    bu[i] = bu[i] * bt[i] + (ci if br2[i] < xi_s else co)
            if m.st_n > 0:
                for i in range(n):
                    if _staircase_bond(bjb[i] // u9, bkb[i] // u9, m):
                        bu[i] = _staircase_potential(br2[i], bu[i], m)
            for i in range(n):
                U += bu[i] if br2[i] < xi_R else 0.0
        # ---- pass 3: damping f ẋ, scatter F_j = -F u, F_k = +F u
        for i in range(n):
            jb = bjb[i]
            if jb != bj or not run:
                if run:
                    W[bj + u6] += ax
                    W[bj + u7] += ay
                    W[bj + u8] += az
                run = True
                bj = jb
                ax = 0.0
                ay = 0.0
                az = 0.0
                qjx = W[jb]
                qjy = W[jb + u1]
                qjz = W[jb + u2]
                vjx = W[jb + u3]
                vjy = W[jb + u4]
                vjz = W[jb + u5]
            kb = bkb[i]
            # recomputing d here is cheaper than storing it for every entry in pass 1
            dx = qjx - W[kb]
            dy = qjy - W[kb + u1]
            dz = qjz - W[kb + u2]
            inv_x = binv[i]
            xdot = (dx * (vjx - W[kb + u3]) + dy * (vjy - W[kb + u4]) + dz * (vjz - W[kb + u5])) * inv_x
            fd = bfd[i]
            F = bF[i] + fd * xdot
            D += fd * xdot * xdot
            Fi = F * inv_x
            fx = Fi * dx
            fy = Fi * dy
            fz = Fi * dz
            ax -= fx
            ay -= fy
            az -= fz
            W[kb + u6] += fx
            W[kb + u7] += fy
            W[kb + u8] += fz
    if run:
        W[bj + u6] += ax
        W[bj + u7] += ay
        W[bj + u8] += az
    return U * m.energy_scale, D


# =============================================================================================
# slider law (core.slider): a rate-independent slip λ in every shear-carrying bond
# =============================================================================================
@njit(**_KERNEL)
def _paper_phi(xi, m):
    """φ(ξ) and φ'(ξ) of paper eq. (3) (product form × STEP envelope), 0 beyond the cutoff."""
    if xi >= m.xi_R:
        return 0.0, 0.0
    roots = m.roots
    poly = 1.0
    dpoly = 0.0
    for i in range(roots.shape[0]):
        di = xi - roots[i]
        dpoly = dpoly * di + poly
        poly *= di
    S, dS = _envelope(xi, m.xi_s, m.xi_R)
    return poly * S, dpoly * S + poly * dS


@njit(**_KERNEL)
def _paper_u(xi, m):
    """Exact dimensionless potential u(ξ) of eq. (3) (the pair kernel's Horner pieces), 0 beyond R."""
    if xi >= m.xi_R:
        return 0.0
    coef = m.pot_inner if xi < m.xi_s else m.pot_outer
    t = xi - m.pot_c
    u = 0.0
    for c in range(coef.shape[0] - 1, -1, -1):
        u = u * t + coef[c]
    return u


@njit(**_KERNEL)
def _slip_solve(xi0, lam0, xi1, d, ey, n):
    """λ₁ and dλ₁/dξ₁ of the implicit midpoint rule over a step (:func:`macromol.core.slider.slip_update`)."""
    delta = xi1 - xi0
    e0 = 0.5 * (xi0 + xi1) - d - lam0
    if delta * e0 <= 0.0:
        return lam0, 0.0
    lo = min(lam0, lam0 + 2.0 * e0)
    hi = max(lam0, lam0 + 2.0 * e0)
    lam = lam0
    for _ in range(60):
        e = 0.5 * (xi0 + xi1) - d - 0.5 * (lam0 + lam)
        g = lam - lam0
        dg = 1.0
        if delta * e > 0.0:
            g -= delta * abs(e / ey) ** n
            dg += 0.5 * n * abs(delta) * abs(e) ** (n - 1.0) / ey**n
        if g < 0.0:
            lo = lam
        elif g > 0.0:
            hi = lam
        new = lam - g / dg
        if not (lo < new < hi):
            new = 0.5 * (lo + hi)
        if abs(new - lam) <= 1e-15 * max(1.0, abs(lam)):
            lam = new
            break
        lam = new
    e = 0.5 * (xi0 + xi1) - d - 0.5 * (lam0 + lam)
    if delta * e <= 0.0:
        return lam, 0.0
    phi_e = n * abs(delta) * abs(e) ** (n - 1.0) / ey**n
    phi_d = abs(e / ey) ** n
    return lam, (phi_d + 0.5 * phi_e) / (1.0 + 0.5 * phi_e)


@njit(**_KERNEL, inline="always")
def _bond_geometry(m, b):
    """Unit vector u (j − k), length ξ (units of l) and stretch rate ξ̇ of slider bond b (from m.state)."""
    st = m.state
    j = m.sl_pairs[b, 0]
    k = m.sl_pairs[b, 1]
    dx = st[j, 0] - st[k, 0]
    dy = st[j, 1] - st[k, 1]
    dz = st[j, 2] - st[k, 2]
    x = math.sqrt(dx * dx + dy * dy + dz * dz)
    inv_x = 1.0 / x
    u0 = dx * inv_x
    u1 = dy * inv_x
    u2 = dz * inv_x
    xdot = u0 * (st[j, 3] - st[k, 3]) + u1 * (st[j, 4] - st[k, 4]) + u2 * (st[j, 5] - st[k, 5])
    return j, k, u0, u1, u2, x, x * m.inv_spacing, xdot * m.inv_spacing


@njit(**_KERNEL)
def _bond_lambda(m, b, xi):
    """λ of bond b at length ξ: the caller's (ODE back ends) or the step's midpoint rule, and dλ/dξ."""
    if m.sl_ode[0] == 1:
        return m.sl_lam1[b], 0.0
    return _slip_solve(m.sl_xi0[b], m.sl_lam0[b], xi, m.sl_d[b], m.sl_ey[b], m.sl_exp)


@njit(**_KERNEL)
def _slider_forces(m, with_energy):
    """Add the sliders' forces ΔF = (1 − η) A0 l² [φ(ξ − λ) − φ(ξ)] to the force columns of m.state.

    (The pair kernel already applied A0 l² φ(ξ) to every pair, bonds included.) Fills
    ``sl_xi1``, ``sl_lam1``, ``sl_dlam`` and the flow-rule rate ``sl_rate`` (core.slider);
    returns (ΔU_pair [J], slip dissipation rate [W]).
    """
    st = m.state
    w = 1.0 - m.sl_eta
    U = 0.0
    D = 0.0
    for b in range(m.sl_n):
        j, k, u0, u1, u2, x, xi, xi_dot = _bond_geometry(m, b)
        lam, dlam = _bond_lambda(m, b, xi)
        m.sl_xi1[b] = xi
        m.sl_lam1[b] = lam
        m.sl_dlam[b] = dlam
        e = xi - m.sl_d[b] - lam
        rate = xi_dot * abs(e / m.sl_ey[b]) ** m.sl_exp if xi_dot * e > 0.0 else 0.0
        m.sl_rate[b] = rate
        ph_e, _ = _paper_phi(xi - lam, m)
        ph, _ = _paper_phi(xi, m)
        F = w * m.force_scale * (ph_e - ph)
        if m.sl_ode[0] == 1:
            # ODE back ends integrate this rate; time-stepping ones add the step's exact
            # increment at commit instead (slider_commit: the velocity-based rate of a large
            # quasi-static step is not the slip the step made)
            D += w * m.force_scale * ph_e * rate / m.inv_spacing
        if with_energy:
            U += w * m.energy_scale * (_paper_u(xi - lam, m) - _paper_u(xi, m))
        st[j, 6] -= F * u0
        st[j, 7] -= F * u1
        st[j, 8] -= F * u2
        st[k, 6] += F * u0
        st[k, 7] += F * u1
        st[k, 8] += F * u2
    return U, D


@njit(**_KERNEL)
def _slider_jacobian(m, rows, cols, index, valsK, valsC, t, B):
    """The sliders' stiffness blocks ``B = −[u k uᵀ + ΔF (I − uuᵀ)/x]`` with the step's consistent
    tangent ``k = (1 − η) A0 l [φ'(ξ − λ)(1 − dλ/dξ) − φ'(ξ)]`` (no velocity terms: the flow
    rule's λ₁ depends on the positions only). Diagonal blocks go to m.jdiag; returns t."""
    slot = m.slot
    dg = m.jdiag
    w = 1.0 - m.sl_eta
    Bv = m.jtmp[21:24]
    Bv[:, :] = 0.0
    for b in range(m.sl_n):
        j, k, u0, u1, u2, x, xi, xi_dot = _bond_geometry(m, b)
        sj = slot[j]
        sk = slot[k]
        if sj < 0 and sk < 0:
            continue
        lam, dlam = _bond_lambda(m, b, xi)
        ph_e, dph_e = _paper_phi(xi - lam, m)
        ph, dph = _paper_phi(xi, m)
        F = w * m.force_scale * (ph_e - ph)
        kb = w * m.stiffness_scale * (dph_e * (1.0 - dlam) - dph)
        Fx = F / x
        uu = (u0, u1, u2)
        for a in range(3):
            for c in range(3):
                B[a, c] = -(uu[a] * kb * uu[c] + Fx * ((1.0 if a == c else 0.0) - uu[a] * uu[c]))
        t = _place_pair_blocks(dg, rows, cols, index, valsK, valsC, t, j, k, sj, sk, B, Bv)
    return t


@njit(**_KERNEL)
def slider_commit(m):
    """Accept the last evaluation's (ξ₁, λ₁) as the history of the next step (after an accepted step).

    Returns the energy the step's slip dissipated [J], by the midpoint rule the update itself
    uses: ``Σ (1 − η) A0 l² φ(ξ̄ − λ̄) (λ₁ − λ₀) l`` — the time-stepping back ends add it to
    the pair dissipation (their force kernels leave the slip's rate out of D_pair).
    """
    w = 1.0 - m.sl_eta
    D = 0.0
    for b in range(m.sl_n):
        dl = m.sl_lam1[b] - m.sl_lam0[b]
        if dl != 0.0:
            ph, _ = _paper_phi(0.5 * (m.sl_xi0[b] + m.sl_xi1[b] - m.sl_lam0[b] - m.sl_lam1[b]), m)
            D += w * m.force_scale * ph * dl / m.inv_spacing
        m.sl_xi0[b] = m.sl_xi1[b]
        m.sl_lam0[b] = m.sl_lam1[b]
    return D


@njit(**_KERNEL)
def slider_reset(q, theta_R, m, lam):
    """Set the history to λ = ``lam`` at the bond lengths of state q (a run's start)."""
    fill_positions(q, theta_R, m)
    st = m.state
    for b in range(m.sl_n):
        j = m.sl_pairs[b, 0]
        k = m.sl_pairs[b, 1]
        dx = st[j, 0] - st[k, 0]
        dy = st[j, 1] - st[k, 1]
        dz = st[j, 2] - st[k, 2]
        xi = math.sqrt(dx * dx + dy * dy + dz * dz) * m.inv_spacing
        m.sl_xi0[b] = xi
        m.sl_xi1[b] = xi
        m.sl_lam0[b] = lam[b]
        m.sl_lam1[b] = lam[b]
        m.sl_dlam[b] = 0.0
        m.sl_rate[b] = 0.0


# =============================================================================================
# grip contact (DESIGN: Adams IMPACT normal force, regularised Coulomb friction)
# =============================================================================================
@njit(**_KERNEL, inline="always")
def _friction_phi(s, mu, vs):
    """φ(s) = μ(s)/s of the regularised friction (smooth at s = 0) and s φ'(s)."""
    if s < vs:
        d = s / vs
        return mu * (3.0 * d - 2.0 * d * d) / vs, mu * (3.0 * d - 4.0 * d * d) / vs
    return mu / s, -mu / s


# ---- elastic-stick friction (core.stick) --------------------------------------------------
STICK_MIN_PENETRATION = 1e-150  # core.stick.MIN_PENETRATION: below it the stick state counts as open

@njit(**_KERNEL, inline="always")
def _stick_residual(x1a, x1b, x0a, x0b, dua, dub, dbar, rho, cy, n, em1):
    """G(ξ₁) of the midpoint rule (core.stick._midpoint_residual) and its parts."""
    xa = 0.5 * (x0a + x1a)
    xb = 0.5 * (x0b + x1b)
    y = cy * dbar
    s2 = xa * xa + xb * xb
    a = dua * xa + dub * xb
    w = s2 / (y * y)  # in ratios to y: no under- or overflow of yⁿ at small δ
    b_slip = a / (y * y) * w ** (0.5 * n - 1.0) if a > 0.0 else 0.0
    b_rel = -rho * w ** (0.5 * n) if rho < 0.0 else 0.0
    b_st = em1 * rho if rho > 0.0 else 0.0
    B = b_slip + b_rel + b_st
    return x1a - x0a - dua + B * xa, x1b - x0b - dub + B * xb, xa, xb, B, b_slip, b_rel, a, s2, y


@njit(**_KERNEL, inline="always")
def _stick_dG(xa, xb, B, a, s2, y, dua, dub, rho, n):
    """∂G/∂ξ₁ = I + ½ (B̄ I + ξ̄ ⊗ ∇B̄), as (J00, J01, J10, J11)."""
    ga = 0.0
    gb = 0.0
    y2 = y * y
    w = s2 / y2
    if a > 0.0:
        sm = w ** (0.5 * n - 1.0) / y2
        ga += dua * sm
        gb += dub * sm
        if s2 > 0.0:
            c = a * (n - 2.0) * w ** (0.5 * n - 2.0) / (y2 * y2)
            ga += c * xa
            gb += c * xb
    if rho < 0.0 and s2 > 0.0:
        c = -rho * n * w ** (0.5 * n - 1.0) / y2
        ga += c * xa
        gb += c * xb
    return 1.0 + 0.5 * (B + xa * ga), 0.5 * xa * gb, 0.5 * xb * ga, 1.0 + 0.5 * (B + xb * gb)


@njit(**_KERNEL)
def _stick_update(x0a, x0b, u0a, u0b, d0, u1a, u1b, d1, kcoef, ex, cy, n):
    """ξ₁, ∂ξ₁/∂u₁ (row-major), ∂ξ₁/∂δ₁ and the step's dissipation (core.stick.stick_update)."""
    em1 = ex - 1.0
    if not d1 > STICK_MIN_PENETRATION:  # opened: reset, the stick energy k_t(δ₀)|ξ₀|²/2 released
        k0 = kcoef * d0**em1 if d0 > 0.0 else 0.0
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5 * k0 * (x0a * x0a + x0b * x0b)
    dua = u1a - u0a
    dub = u1b - u0b
    f = 1.0
    dfd = 0.0
    if not d0 > STICK_MIN_PENETRATION:  # closes inside the step: from ξ = 0 at δ = 0
        f = d1 / (d1 - d0)
        dfd = -d0 / ((d1 - d0) * (d1 - d0))
        x0a = 0.0
        x0b = 0.0
        d0 = 0.0
    sa = f * dua
    sb = f * dub
    dbar = 0.5 * (d0 + d1)
    rho = (d1 - d0) / dbar
    xa1 = x0a + sa
    xb1 = x0b + sb
    y1 = cy * d1
    s_trial = math.sqrt(xa1 * xa1 + xb1 * xb1)
    if s_trial > y1:  # start no farther than the cap ((|ξ̄|/ȳ)ⁿ would overflow far beyond it)
        xa1 *= y1 / s_trial
        xb1 *= y1 / s_trial
    for _ in range(50):
        Ga, Gb, xa, xb, B, b_slip, b_rel, a, s2, y = _stick_residual(xa1, xb1, x0a, x0b, sa, sb, dbar, rho, cy, n, em1)
        J00, J01, J10, J11 = _stick_dG(xa, xb, B, a, s2, y, sa, sb, rho, n)
        det = J00 * J11 - J01 * J10
        sta = (J11 * Ga - J01 * Gb) / det
        stb = (-J10 * Ga + J00 * Gb) / det
        scale = max(math.sqrt(s2), y, math.sqrt(sa * sa + sb * sb), 1e-300)
        g0 = math.sqrt(Ga * Ga + Gb * Gb)
        t = 1.0
        found = False
        for _ in range(40):
            ta = xa1 - t * sta
            tb = xb1 - t * stb
            Ha, Hb, _, _, _, _, _, _, _, _ = _stick_residual(ta, tb, x0a, x0b, sa, sb, dbar, rho, cy, n, em1)
            gt = math.sqrt(Ha * Ha + Hb * Hb)
            if math.isfinite(gt) and gt < g0:
                found = True
                break
            t *= 0.5
        if not found:
            break  # no descent left: at the root to round-off
        xa1 = ta
        xb1 = tb
        if math.sqrt(sta * sta + stb * stb) * t <= 1e-14 * scale:
            break
    Ga, Gb, xa, xb, B, b_slip, b_rel, a, s2, y = _stick_residual(xa1, xb1, x0a, x0b, sa, sb, dbar, rho, cy, n, em1)
    J00, J01, J10, J11 = _stick_dG(xa, xb, B, a, s2, y, sa, sb, rho, n)
    det = J00 * J11 - J01 * J10
    # ∂G/∂Δu = −I + [a > 0] ξ̄ ξ̄ᵀ |ξ̄|^(n−2)/yⁿ
    c = (s2 / (y * y)) ** (0.5 * n - 1.0) / (y * y) if a > 0.0 else 0.0
    H00 = -1.0 + c * xa * xa
    H01 = c * xa * xb
    H10 = c * xb * xa
    H11 = -1.0 + c * xb * xb
    # ∂ξ₁/∂Δu_s = −J⁻¹ H
    D00 = -(J11 * H00 - J01 * H10) / det
    D01 = -(J11 * H01 - J01 * H11) / det
    D10 = -(-J10 * H00 + J00 * H10) / det
    D11 = -(-J10 * H01 + J00 * H11) / det
    drho = 4.0 * d0 / ((d0 + d1) * (d0 + d1))
    dB = -0.5 * n * (b_slip + b_rel) / dbar
    if rho < 0.0:
        dB -= drho * (s2 / (y * y)) ** (0.5 * n)
    if rho > 0.0:
        dB += em1 * drho
    Pa = dB * xa
    Pb = dB * xb
    Dda = -(J11 * Pa - J01 * Pb) / det + D00 * dfd * dua + D01 * dfd * dub
    Ddb = -(-J10 * Pa + J00 * Pb) / det + D10 * dfd * dua + D11 * dfd * dub
    D00 *= f
    D01 *= f
    D10 *= f
    D11 *= f
    k0 = kcoef * d0**em1 if d0 > 0.0 else 0.0
    k1 = kcoef * d1**em1
    kbar = kcoef * dbar**em1
    diss = kbar * s2 * (b_slip + b_rel) + 0.5 * abs(k1 - k0) * s2
    # back to the cap radially where the step overshot it (core.stick.stick_update)
    s1 = math.sqrt(xa1 * xa1 + xb1 * xb1)
    if s1 > y1:
        diss += 0.5 * k1 * (s1 * s1 - y1 * y1)
        na = xa1 / s1
        nb = xb1 / s1
        r = y1 / s1
        P00 = r * (1.0 - na * na)
        P01 = -r * na * nb
        P11 = r * (1.0 - nb * nb)
        E00 = P00 * D00 + P01 * D10
        E01 = P00 * D01 + P01 * D11
        E10 = P01 * D00 + P11 * D10
        E11 = P01 * D01 + P11 * D11
        D00, D01, D10, D11 = E00, E01, E10, E11
        Fa = P00 * Dda + P01 * Ddb + na * cy
        Fb = P01 * Dda + P11 * Ddb + nb * cy
        Dda, Ddb = Fa, Fb
        xa1 = na * y1
        xb1 = nb * y1
    return xa1, xb1, D00, D01, D10, D11, Dda, Ddb, diss


@njit(**_KERNEL, inline="always")
def _stick_rate(xa, xb, uda, udb, delta, ddot, cy, n, em1):
    """ξ̇ and D_t of the flow rule at δ > 0 (core.stick.stick_rate), without k_t in D: (ξ̇a, ξ̇b, D/k_t)."""
    if not delta > STICK_MIN_PENETRATION:
        return 0.0, 0.0, 0.0
    y = cy * delta
    s2 = xa * xa + xb * xb
    a = uda * xa + udb * xb
    r = ddot / delta
    w = s2 / (y * y)
    b_slip = a / (y * y) * w ** (0.5 * n - 1.0) if a > 0.0 else 0.0
    b_rel = -r * w ** (0.5 * n) if r < 0.0 else 0.0
    b_st = em1 * r if r > 0.0 else 0.0
    B = b_slip + b_rel + b_st
    return uda - B * xa, udb - B * xb, s2 * (b_slip + b_rel + 0.5 * em1 * abs(r))


@njit(**_KERNEL)
def stick_commit(m):
    """Accept the last evaluation's (q₁, δ₁, ξ₁) as the stick history of the next step; returns the
    energy the step's stick–slip dissipated [J] (the time-stepping back ends add it to D_friction:
    their force kernels leave the stick's rate out of it)."""
    D = 0.0
    for c in range(m.c_particle.shape[0]):
        D += m.fr_diss[c]
        m.fr_diss[c] = 0.0
        for a in range(3):
            m.fr_q0[c, a] = m.fr_q1[c, a]
        m.fr_d0[c] = m.fr_d1[c]
        m.fr_xi0[c, 0] = m.fr_xi1[c, 0]
        m.fr_xi0[c, 1] = m.fr_xi1[c, 1]
    return D


@njit(**_KERNEL)
def stick_reset(q, theta_R, m, xi):
    """Set the stick history to ξ = ``xi`` (M, 2) at the grip-frame positions of state q (a run's start)."""
    fill_positions(q, theta_R, m)
    st = m.state
    theta_L = q[3 * m.n_free] if m.has_rotor else 0.0
    for c in range(m.c_particle.shape[0]):
        i = m.c_particle[c]
        th = theta_L if m.c_grip[c] == 0 else theta_R
        ca = math.cos(th)
        sa = math.sin(th)
        qx = st[i, 0]
        qy = ca * st[i, 1] + sa * st[i, 2]
        qz = -sa * st[i, 1] + ca * st[i, 2]
        m.fr_q0[c, 0] = qx
        m.fr_q0[c, 1] = qy
        m.fr_q0[c, 2] = qz
        m.fr_d0[c] = m.c_normal[c, 0] * qx + m.c_normal[c, 1] * qy + m.c_normal[c, 2] * qz + m.c_radius - m.c_offset[c]
        for a in range(3):
            m.fr_q1[c, a] = m.fr_q0[c, a]
        m.fr_d1[c] = m.fr_d0[c]
        m.fr_xi0[c, 0] = xi[c, 0]
        m.fr_xi0[c, 1] = xi[c, 1]
        m.fr_xi1[c, 0] = xi[c, 0]
        m.fr_xi1[c, 1] = xi[c, 1]
        m.fr_diss[c] = 0.0


@njit(**_KERNEL, inline="always")
def _stick_at(m, c, qx, qy, qz, delta):
    """ξ₁ of contact c at grip-frame position q and penetration δ > 0 in step mode: from the
    committed history by the midpoint rule; stores ξ₁, its tangent and the step dissipation."""
    T = m.fr_T[c]
    u1a = T[0, 0] * qx + T[0, 1] * qy + T[0, 2] * qz
    u1b = T[1, 0] * qx + T[1, 1] * qy + T[1, 2] * qz
    u0a = T[0, 0] * m.fr_q0[c, 0] + T[0, 1] * m.fr_q0[c, 1] + T[0, 2] * m.fr_q0[c, 2]
    u0b = T[1, 0] * m.fr_q0[c, 0] + T[1, 1] * m.fr_q0[c, 1] + T[1, 2] * m.fr_q0[c, 2]
    xa, xb, D00, D01, D10, D11, Dda, Ddb, diss = _stick_update(
        m.fr_xi0[c, 0], m.fr_xi0[c, 1], u0a, u0b, m.fr_d0[c], u1a, u1b, delta, m.fr_kcoef, m.c_exp, m.fr_cy, m.fr_n)
    m.fr_q1[c, 0] = qx
    m.fr_q1[c, 1] = qy
    m.fr_q1[c, 2] = qz
    m.fr_d1[c] = delta
    m.fr_xi1[c, 0] = xa
    m.fr_xi1[c, 1] = xb
    m.fr_dxu[c, 0] = D00
    m.fr_dxu[c, 1] = D01
    m.fr_dxu[c, 2] = D10
    m.fr_dxu[c, 3] = D11
    m.fr_dxd[c, 0] = Dda
    m.fr_dxd[c, 1] = Ddb
    m.fr_diss[c] = diss
    return xa, xb


@njit(**_KERNEL)
def contact_forces(theta_L, omega_L, theta_R, omega_R, m, aux, with_energy):
    """Contact forces into ``m.state``; grip torques, energy and dissipation rates into aux.

    Face ``e·p = w`` with ``e = R(θ) e'``; ``δ = e·p + r - w``; ``Fn = max(0, k δ^e +
    STEP(δ, 0, 0, d, c) δ̇)`` for δ > 0; friction ``F_T = -Fn φ(|v_t|) v_t`` with the slip
    velocity taken at the particle centre relative to the turning face; torque on the grip
    about x ``T = -F·(x̂ × p)``. Mirrors :func:`macromol.core.contact.contact_forces`.
    """
    st = m.state
    k = m.c_k
    ex = m.c_exp
    cmax = m.c_damp
    dd = m.c_depth
    mu = m.c_mu
    vs = m.c_vs
    rad = m.c_radius
    # one cos/sin per grip, not per contact (same values as the reference's per-row cos)
    cL = math.cos(theta_L)
    sL = math.sin(theta_L)
    cR = math.cos(theta_R)
    sR = math.sin(theta_R)
    TL = 0.0
    TR = 0.0
    Uc = 0.0
    Dn = 0.0
    Df = 0.0
    stick = m.fr_on == 1
    ode = m.fr_ode[0] == 1
    for c in range(m.c_particle.shape[0]):
        i = m.c_particle[c]
        if m.c_grip[c] == 0:
            ca, sa, om = cL, sL, omega_L
        else:
            ca, sa, om = cR, sR, omega_R
        nx = m.c_normal[c, 0]
        ny = m.c_normal[c, 1]
        nz = m.c_normal[c, 2]
        ex_ = nx
        ey_ = ca * ny - sa * nz
        ez_ = sa * ny + ca * nz
        px = st[i, 0]
        py = st[i, 1]
        pz = st[i, 2]
        delta = ex_ * px + ey_ * py + ez_ * pz + rad - m.c_offset[c]
        qx = 0.0
        qy = 0.0
        qz = 0.0
        if stick:
            # the particle in the grip frame, q = R(θ)ᵀ p: where the stick history lives
            qx = px
            qy = ca * py + sa * pz
            qz = -sa * py + ca * pz
            m.fr_q1[c, 0] = qx
            m.fr_q1[c, 1] = qy
            m.fr_q1[c, 2] = qz
            m.fr_d1[c] = delta
            if not delta > 0.0:
                m.fr_rate[c, 0] = 0.0
                m.fr_rate[c, 1] = 0.0
                if not ode:  # the step opened (or kept open) the contact: reset the history
                    k0 = m.fr_kcoef * m.fr_d0[c] ** (ex - 1.0) if m.fr_d0[c] > 0.0 else 0.0
                    m.fr_diss[c] = 0.5 * k0 * (m.fr_xi0[c, 0] ** 2 + m.fr_xi0[c, 1] ** 2)
                    m.fr_xi1[c, 0] = 0.0
                    m.fr_xi1[c, 1] = 0.0
                    for a in range(4):
                        m.fr_dxu[c, a] = 0.0
                    m.fr_dxd[c, 0] = 0.0
                    m.fr_dxd[c, 1] = 0.0
        if not delta > 0.0:
            continue  # inactive: zero force, torque, energy and rates in the reference
        # g = x̂ × p, v_rel = v - ω g
        gy = -pz
        gz = py
        vrx = st[i, 3]
        vry = st[i, 4] - om * gy
        vrz = st[i, 5] - om * gz
        ddot = ex_ * vrx + ey_ * vry + ez_ * vrz
        elastic = k * delta**ex
        D = min(delta / dd, 1.0)
        c_eff = cmax * D * D * (3.0 - 2.0 * D)  # STEP(δ, 0, 0, d, c)
        raw = elastic + c_eff * ddot
        Fn = raw if raw > 0.0 else 0.0  # never attractive
        vtx = vrx - ddot * ex_
        vty = vry - ddot * ey_
        vtz = vrz - ddot * ez_
        s = math.sqrt(vtx * vtx + vty * vty + vtz * vtz)
        phi, _ = _friction_phi(s, mu, vs)
        Ft = Fn * phi
        Fx = -Fn * ex_ - Ft * vtx
        Fy = -Fn * ey_ - Ft * vty
        Fz = -Fn * ez_ - Ft * vtz
        if stick:  # the stick spring, F_t = −k_t(δ) R Tᵀ ξ (core.stick)
            Tb = m.fr_T[c]
            kt = m.fr_kcoef * delta ** (ex - 1.0)
            if ode:
                xa = m.fr_xi1[c, 0]
                xb = m.fr_xi1[c, 1]
                qdx = vrx
                qdy = ca * vry + sa * vrz
                qdz = -sa * vry + ca * vrz
                uda = Tb[0, 0] * qdx + Tb[0, 1] * qdy + Tb[0, 2] * qdz
                udb = Tb[1, 0] * qdx + Tb[1, 1] * qdy + Tb[1, 2] * qdz
                ra, rb, dk = _stick_rate(xa, xb, uda, udb, delta, ddot, m.fr_cy, m.fr_n, ex - 1.0)
                m.fr_rate[c, 0] = ra
                m.fr_rate[c, 1] = rb
                Df += kt * dk
            else:
                xa, xb = _stick_at(m, c, qx, qy, qz, delta)
            fgx = -kt * (xa * Tb[0, 0] + xb * Tb[1, 0])
            fgy = -kt * (xa * Tb[0, 1] + xb * Tb[1, 1])
            fgz = -kt * (xa * Tb[0, 2] + xb * Tb[1, 2])
            Fx += fgx
            Fy += ca * fgy - sa * fgz
            Fz += sa * fgy + ca * fgz
            if with_energy:
                Uc += 0.5 * kt * (xa * xa + xb * xb)
        st[i, 6] += Fx
        st[i, 7] += Fy
        st[i, 8] += Fz
        T = -(Fy * gy + Fz * gz)
        if m.c_grip[c] == 0:
            TL += T
        else:
            TR += T
        if with_energy:
            Uc += k * delta ** (ex + 1.0) / (ex + 1.0)
        Dn += (Fn - elastic) * ddot
        Df += Ft * s * s
    aux[AUX_CONTACT_TORQUE_LEFT] = TL
    aux[AUX_CONTACT_TORQUE_RIGHT] = TR
    aux[AUX_U_CONTACT] = Uc
    aux[AUX_D_CONTACT] = Dn
    aux[AUX_D_FRICTION] = Df


# =============================================================================================
# generalised force, paper eq. (2)
# =============================================================================================
@njit(**_KERNEL)
def generalized_force(q, v, theta_R, omega_R, m, pairs, Q_out, aux_out, with_energy=True):
    """Generalised force Q of paper eq. (2) and the aux vector at (q, v, θ_R, ω_R).

    ``m_j r̈_j = Σ_k F_jk (eq. 3) + F_j,contact (+ m_j g)`` for the free particles and, with
    socket grips, ``J θ̈_L = T_contact,left − k θ_L − c θ̇_L``. Glued grips: the curve torque
    is the reaction ``Σ (p × F)_x`` of the left glued layers, the drive torque minus that of
    the right ones. ``pairs`` must hold every pair closer than the cutoff, sorted by j for
    speed (any order is correct), with valid indices 0 ≤ j, k < N (not checked).
    """
    _fill_state(q, v, theta_R, omega_R, m)
    aux_out[:] = 0.0
    st = m.state
    U_pair, D_pair = _pair_forces(pairs, m, with_energy)
    if m.sl_n > 0:  # slider law: the bonds' slip (core.slider)
        dU, dD = _slider_forces(m, with_energy)
        U_pair += dU
        D_pair += dD
    aux_out[AUX_D_PAIR] = D_pair
    rd = 3 * m.n_free
    theta_L = 0.0
    omega_L = 0.0
    if m.has_rotor:
        theta_L = q[rd]
        omega_L = v[rd]
    if m.c_particle.shape[0]:
        contact_forces(theta_L, omega_L, theta_R, omega_R, m, aux_out, with_energy)
    mass = m.mass
    g = m.gravity
    if g != 0.0:
        for i in range(st.shape[0]):
            st[i, 8] -= mass[i] * g
    free = m.free
    for s in range(free.shape[0]):
        p = free[s]
        Q_out[3 * s] = st[p, 6]
        Q_out[3 * s + 1] = st[p, 7]
        Q_out[3 * s + 2] = st[p, 8]
    KE = 0.0
    if m.has_rotor:
        element = m.rotor_k * theta_L + m.rotor_c * omega_L
        Q_out[rd] = aux_out[AUX_CONTACT_TORQUE_LEFT] - element
        torque = element
        drive_torque = -aux_out[AUX_CONTACT_TORQUE_RIGHT]
        aux_out[AUX_D_GRIP] = m.rotor_c * omega_L * omega_L
        if with_energy:
            aux_out[AUX_U_SPRING] = 0.5 * m.rotor_k * theta_L * theta_L
            KE += 0.5 * m.rotor_J * omega_L * omega_L
    else:
        # glued: reaction torques of the glued layers, (p × F)_x summed
        torque = 0.0
        for i in range(m.glued_left.shape[0]):
            p = m.glued_left[i]
            torque += st[p, 1] * st[p, 8] - st[p, 2] * st[p, 7]
        right = 0.0
        for i in range(m.glued_right.shape[0]):
            p = m.glued_right[i]
            right += st[p, 1] * st[p, 8] - st[p, 2] * st[p, 7]
        drive_torque = -right
        aux_out[AUX_CONTACT_TORQUE_LEFT] = torque
        aux_out[AUX_CONTACT_TORQUE_RIGHT] = -drive_torque
    aux_out[AUX_TORQUE] = torque
    aux_out[AUX_DRIVE_TORQUE] = drive_torque
    aux_out[AUX_DRIVEN_POWER] = drive_torque * omega_R
    if with_energy:
        aux_out[AUX_U_PAIR] = U_pair
        Ug = 0.0
        for s in range(free.shape[0]):
            p = free[s]
            mp = mass[p]
            KE += 0.5 * mp * (st[p, 3] * st[p, 3] + st[p, 4] * st[p, 4] + st[p, 5] * st[p, 5])
            Ug += mp * g * st[p, 2]
        aux_out[AUX_U_GRAVITY] = Ug
        aux_out[AUX_KE] = KE


# =============================================================================================
# analytic Jacobian ∂Q/∂q, ∂Q/∂v (COO triplets), as Model._jacobian
# =============================================================================================
@njit(**_KERNEL)
def jacobian_size(m, pairs):
    """Number of COO triplets :func:`jacobian_triplets` writes (a function of the pair list).

    18 per pair of free particles (its two off-diagonal blocks), 9 per free particle (its
    diagonal block, all pairs and contacts summed in place), 6 per left-grip contact of a
    free particle and 1 for the rotor (socket grips).
    """
    slot = m.slot
    n = 9 * m.n_free
    for p in range(pairs.shape[0]):
        if slot[pairs[p, 0]] >= 0 and slot[pairs[p, 1]] >= 0:
            n += 18
    for b in range(m.sl_n):
        if slot[m.sl_pairs[b, 0]] >= 0 and slot[m.sl_pairs[b, 1]] >= 0:
            n += 18
    if m.has_rotor:
        n += 1
        for c in range(m.c_particle.shape[0]):
            if slot[m.c_particle[c]] >= 0 and m.c_grip[c] == 0:
                n += 6
    return n


@njit(**_KERNEL, inline="always")
def _emit(rows, cols, index, vK, vC, t, r, c, kval, cval):
    """Write entry t: a COO triplet (empty ``index``), or, with the cached COO → CSR map,
    add it straight into the CSR data arrays vK, vC (no triplet arrays: half the memory
    traffic of the Jacobian)."""
    if index.shape[0] == 0:
        rows[t] = r
        cols[t] = c
        vK[t] = kval
        vC[t] = cval
    else:
        i = index[t]
        vK[i] += kval
        vC[i] += cval


@njit(**_KERNEL, inline="always")
def _put_block(rows, cols, index, vK, vC, t, r0, c0, sign, B, Bv):
    for a in range(3):
        for b in range(3):
            _emit(rows, cols, index, vK, vC, t, r0 + a, c0 + b, sign * B[a, b], sign * Bv[a, b])
            t += 1
    return t


@njit(**_KERNEL, inline="always")
def _add_block(dg, i, B, Bv):
    """Sum a 3×3 block pair (∂/∂q, ∂/∂v) into particle i's diagonal block (row of m.jdiag)."""
    for a in range(3):
        for b in range(3):
            dg[i, 3 * a + b] += B[a, b]
            dg[i, 9 + 3 * a + b] += Bv[a, b]


@njit(**_KERNEL, inline="always")
def _place_pair_blocks(dg, rows, cols, index, vK, vC, t, j, k, sj, sk, B, Bv):
    """A central pair's blocks: B at (j, j) and (k, k), −B at (j, k) and (k, j), free particles only.

    The diagonal blocks are summed in place (one emitted block per particle, at the end): half
    the scattered writes of emitting (j, j) and (k, k) for every pair. Returns the next t.
    """
    if sj >= 0:
        _add_block(dg, j, B, Bv)
    if sk >= 0:
        _add_block(dg, k, B, Bv)
    if sj >= 0 and sk >= 0:
        t = _put_block(rows, cols, index, vK, vC, t, 3 * sj, 3 * sk, -1.0, B, Bv)
        t = _put_block(rows, cols, index, vK, vC, t, 3 * sk, 3 * sj, -1.0, B, Bv)
    return t


@njit(**_KERNEL)
def jacobian_triplets(q, v, theta_R, omega_R, m, pairs, rows, cols, valsK, valsC):
    """COO triplets of K = ∂Q/∂q (valsK) and C = ∂Q/∂v (valsC) on one shared pattern.

    Pair blocks (eq. 3 differentiated): ``B = ∂F_j/∂r_j = -[u (k uᵀ + f wᵀ(I-uuᵀ)/x) +
    F (I-uuᵀ)/x]``, ``∂F_j/∂v_j = -f u uᵀ`` placed at (j,j), (k,k) with + and (j,k), (k,j)
    with −, free particles only; contact blocks ∂F/∂p, ∂F/∂v (DESIGN contact); rotor
    coupling ∂F/∂θ_L, ∂T/∂p and ``∂T/∂θ_L − k`` (eq. 2 rotor row). Duplicates are summed
    by the CSR conversion. Arrays of length :func:`jacobian_size`; returns the count written.
    """
    return _jacobian_fill(q, v, theta_R, omega_R, m, pairs, rows, cols, rows[:0], valsK, valsC)


@njit(**_KERNEL)
def jacobian_csr_data(q, v, theta_R, omega_R, m, pairs, index, dataK, dataC):
    """The same entries summed straight into CSR data arrays through ``index`` (triplet t →
    CSR slot, from the pattern of :func:`jacobian_triplets` for this pair list)."""
    dataK[:] = 0.0
    dataC[:] = 0.0
    return _jacobian_fill(q, v, theta_R, omega_R, m, pairs, index[:0], index[:0], index, dataK, dataC)


@njit(**_KERNEL)
def _jacobian_fill(q, v, theta_R, omega_R, m, pairs, rows, cols, index, valsK, valsC):
    """The Jacobian entries in a fixed order (see :func:`jacobian_triplets`), emitted as
    triplets or into CSR data (:func:`_emit`); returns the number of entries."""
    _fill_state(q, v, theta_R, omega_R, m)
    st = m.state
    slot = m.slot
    dg = m.jdiag
    dg[:, :] = 0.0
    roots = m.roots
    nr = roots.shape[0]
    inv_l = m.inv_spacing
    cutoff = m.cutoff
    cut2 = cutoff * cutoff
    B = m.jtmp[24:27]   # ∂F_j/∂r_j of one pair (scratch: no allocation per call)
    Bv = m.jtmp[27:30]  # ∂F_j/∂v_j
    t = 0
    for p in range(pairs.shape[0]):
        j = pairs[p, 0]
        k = pairs[p, 1]
        sj = slot[j]
        sk = slot[k]
        if sj < 0 and sk < 0:
            continue
        dx = st[j, 0] - st[k, 0]
        dy = st[j, 1] - st[k, 1]
        dz = st[j, 2] - st[k, 2]
        r2 = dx * dx + dy * dy + dz * dz
        if r2 >= cut2:
            B[:, :] = 0.0
            Bv[:, :] = 0.0
        else:
            x = math.sqrt(r2)
            inv_x = 1.0 / x
            u0 = dx * inv_x
            u1 = dy * inv_x
            u2 = dz * inv_x
            w0 = st[j, 3] - st[k, 3]
            w1 = st[j, 4] - st[k, 4]
            w2 = st[j, 5] - st[k, 5]
            xdot = u0 * w0 + u1 * w1 + u2 * w2
            xi = x * inv_l
            poly = 1.0
            dpoly = 0.0
            for i in range(nr):
                di = xi - roots[i]
                dpoly = dpoly * di + poly  # product rule, running
                poly *= di
            S, dS = _envelope(xi, m.xi_s, m.xi_R)
            # damping coefficient c(x): f, or f·S for the smooth weight, whose slope f S′/l
            # makes the damping force position-dependent: (dc/dx) ẋ joins the bond stiffness
            fco = (m.f * (1.0 - m.f_step * (1.0 - S))) if x < cutoff else 0.0
            kdamp = m.f * m.f_step * dS * inv_l * xdot
            F = m.force_scale * (poly * S) + fco * xdot
            kpos = m.stiffness_scale * (dpoly * S + poly * dS) + kdamp
            if m.st_n > 0:
                kb_ = _staircase_basin(xi, m)
                if kb_ >= 0 and _staircase_bond(j, k, m):
                    ph, dph = _staircase_class_force(xi, kb_, m)
                    F = m.force_scale * ph + fco * xdot
                    kpos = m.stiffness_scale * dph + kdamp
            # wP = wᵀ(I - uuᵀ)/x
            wp0 = (w0 - xdot * u0) * inv_x
            wp1 = (w1 - xdot * u1) * inv_x
            wp2 = (w2 - xdot * u2) * inv_x
            Fx = F * inv_x
            r0 = kpos * u0 + fco * wp0
            r1 = kpos * u1 + fco * wp1
            r2_ = kpos * u2 + fco * wp2
            B[0, 0] = -(u0 * r0 + Fx * (1.0 - u0 * u0))
            B[0, 1] = -(u0 * r1 + Fx * (-u0 * u1))
            B[0, 2] = -(u0 * r2_ + Fx * (-u0 * u2))
            B[1, 0] = -(u1 * r0 + Fx * (-u1 * u0))
            B[1, 1] = -(u1 * r1 + Fx * (1.0 - u1 * u1))
            B[1, 2] = -(u1 * r2_ + Fx * (-u1 * u2))
            B[2, 0] = -(u2 * r0 + Fx * (-u2 * u0))
            B[2, 1] = -(u2 * r1 + Fx * (-u2 * u1))
            B[2, 2] = -(u2 * r2_ + Fx * (1.0 - u2 * u2))
            Bv[0, 0] = -fco * u0 * u0
            Bv[0, 1] = -fco * u0 * u1
            Bv[0, 2] = -fco * u0 * u2
            Bv[1, 0] = -fco * u1 * u0
            Bv[1, 1] = -fco * u1 * u1
            Bv[1, 2] = -fco * u1 * u2
            Bv[2, 0] = -fco * u2 * u0
            Bv[2, 1] = -fco * u2 * u1
            Bv[2, 2] = -fco * u2 * u2
        t = _place_pair_blocks(dg, rows, cols, index, valsK, valsC, t, j, k, sj, sk, B, Bv)
    rd = 3 * m.n_free
    if m.sl_n > 0:
        t = _slider_jacobian(m, rows, cols, index, valsK, valsC, t, B)
    if m.c_particle.shape[0]:
        t = _contact_jacobian(q, v, theta_R, omega_R, m, rows, cols, index, valsK, valsC, t, B, Bv)
    elif m.has_rotor:
        _emit(rows, cols, index, valsK, valsC, t, rd, rd, -m.rotor_k, -m.rotor_c)
        t += 1
    free = m.free
    for s in range(free.shape[0]):
        i = free[s]
        for a in range(3):
            for b in range(3):
                _emit(rows, cols, index, valsK, valsC, t, 3 * s + a, 3 * s + b, dg[i, 3 * a + b], dg[i, 9 + 3 * a + b])
                t += 1
    return t


@njit(**_KERNEL)
def _stick_jacobian_blocks(m, c, ca, sa, px, py, pz, delta, g, Fv, dFdp, dFdth, K, W):
    """Add the stick spring's force to Fv and its ∂F/∂p, ∂F/∂θ to the contact's blocks (δ > 0).

    F = R f(q), f = −k_t(δ) Tᵀ ξ in the grip frame, q = Rᵀp: ∂F/∂p = R (∂f/∂q) Rᵀ with ∂f/∂q =
    −k_t' Tᵀξ e'ᵀ − k_t Tᵀ (∂ξ/∂u T + ∂ξ/∂δ e'ᵀ) (step mode: the midpoint rule's consistent
    tangent; ODE mode: ξ is state, only the first term), and ∂F/∂θ = x̂ × F − (∂F/∂p) g. No
    velocity terms: the stick law is rate-independent. ``K``, ``W``: 3×3 scratch.
    """
    Tb = m.fr_T[c]
    ex = m.c_exp
    kt = m.fr_kcoef * delta ** (ex - 1.0)
    dkt = kt * (ex - 1.0) / delta
    qx = px
    qy = ca * py + sa * pz
    qz = -sa * py + ca * pz
    if m.fr_ode[0] == 1:
        xa = m.fr_xi1[c, 0]
        xb = m.fr_xi1[c, 1]
        D00 = 0.0
        D01 = 0.0
        D10 = 0.0
        D11 = 0.0
        Dda = 0.0
        Ddb = 0.0
    else:
        xa, xb = _stick_at(m, c, qx, qy, qz, delta)
        D00 = m.fr_dxu[c, 0]
        D01 = m.fr_dxu[c, 1]
        D10 = m.fr_dxu[c, 2]
        D11 = m.fr_dxu[c, 3]
        Dda = m.fr_dxd[c, 0]
        Ddb = m.fr_dxd[c, 1]
    en = m.c_normal[c]
    for a in range(3):
        txi = xa * Tb[0, a] + xb * Tb[1, a]  # (Tᵀ ξ)_a
        for b in range(3):
            # ∂ξ_α/∂q_b = Σ_β D_αβ T_βb + Dd_α e'_b
            dxa = D00 * Tb[0, b] + D01 * Tb[1, b] + Dda * en[b]
            dxb = D10 * Tb[0, b] + D11 * Tb[1, b] + Ddb * en[b]
            K[a, b] = -dkt * txi * en[b] - kt * (Tb[0, a] * dxa + Tb[1, a] * dxb)
    # W = R K Rᵀ (R about x: rows/columns 1, 2 turn by θ)
    for a in range(3):  # W = K Rᵀ
        W[a, 0] = K[a, 0]
        W[a, 1] = ca * K[a, 1] - sa * K[a, 2]
        W[a, 2] = sa * K[a, 1] + ca * K[a, 2]
    for b in range(3):  # K = R W
        K[0, b] = W[0, b]
        K[1, b] = ca * W[1, b] - sa * W[2, b]
        K[2, b] = sa * W[1, b] + ca * W[2, b]
    fgx = -kt * (xa * Tb[0, 0] + xb * Tb[1, 0])
    fgy = -kt * (xa * Tb[0, 1] + xb * Tb[1, 1])
    fgz = -kt * (xa * Tb[0, 2] + xb * Tb[1, 2])
    Fsx = fgx
    Fsy = ca * fgy - sa * fgz
    Fsz = sa * fgy + ca * fgz
    Fv[0] += Fsx
    Fv[1] += Fsy
    Fv[2] += Fsz
    xF = (0.0, -Fsz, Fsy)
    for a in range(3):
        dFdth[a] += xF[a] - (K[a, 0] * g[0] + K[a, 1] * g[1] + K[a, 2] * g[2])
        for b in range(3):
            dFdp[a, b] += K[a, b]


@njit(**_KERNEL)
def _contact_jacobian(q, v, theta_R, omega_R, m, rows, cols, index, valsK, valsC, t, dFdp, dFdv):
    """Contact blocks of the Jacobian (mirrors the ``jacobian=True`` branch of contact_forces)."""
    st = m.state
    slot = m.slot
    k = m.c_k
    ex = m.c_exp
    cmax = m.c_damp
    dd = m.c_depth
    mu = m.c_mu
    vs = m.c_vs
    rad = m.c_radius
    rd = 3 * m.n_free
    theta_L = q[rd] if m.has_rotor else 0.0
    omega_L = v[rd] if m.has_rotor else 0.0
    w = m.jtmp  # scratch rows: 3-vectors of one contact
    e = w[0]
    et = w[1]
    g = w[2]
    vrel = w[3]
    vt = w[4]
    vhat = w[5]
    A = w[6]
    dFn_dp = w[7]
    dFdth = w[8]
    dFdom = w[9]
    dTdp = w[10]
    dTdv = w[11]
    dvt_dth = w[12]
    dvt_dom = w[13]
    Fv = w[14]
    P = w[15:18]
    FnG = w[18:21]
    dvt_dp = w[21:24]
    dT_dth_left = 0.0
    dT_dom_left = 0.0
    for c in range(m.c_particle.shape[0]):
        i = m.c_particle[c]
        si = slot[i]
        left = m.c_grip[c] == 0
        th = theta_L if left else theta_R
        om = omega_L if left else omega_R
        ca = math.cos(th)
        sa = math.sin(th)
        e[0] = m.c_normal[c, 0]
        e[1] = ca * m.c_normal[c, 1] - sa * m.c_normal[c, 2]
        e[2] = sa * m.c_normal[c, 1] + ca * m.c_normal[c, 2]
        et[0] = 0.0
        et[1] = -e[2]
        et[2] = e[1]
        px = st[i, 0]
        py = st[i, 1]
        pz = st[i, 2]
        delta = e[0] * px + e[1] * py + e[2] * pz + rad - m.c_offset[c]
        dF_dp_zero = not delta > 0.0
        dTth = 0.0
        dTom = 0.0
        if dF_dp_zero:
            dFdp[:, :] = 0.0
            dFdv[:, :] = 0.0
            dFdth[:] = 0.0
            dFdom[:] = 0.0
            dTdp[:] = 0.0
            dTdv[:] = 0.0
        else:
            g[0] = 0.0
            g[1] = -pz
            g[2] = py
            for a in range(3):
                vrel[a] = st[i, 3 + a] - om * g[a]
            ddot = e[0] * vrel[0] + e[1] * vrel[1] + e[2] * vrel[2]
            pen = delta
            elastic = k * pen**ex
            D = pen / dd
            if D > 1.0:
                D = 1.0
            c_eff = cmax * D * D * (3.0 - 2.0 * D)
            raw = elastic + c_eff * ddot
            pushing = raw > 0.0
            Fn = raw if pushing else 0.0
            for a in range(3):
                vt[a] = vrel[a] - ddot * e[a]
            s = math.sqrt(vt[0] * vt[0] + vt[1] * vt[1] + vt[2] * vt[2])
            phi, s_dphi = _friction_phi(s, mu, vs)
            if m.c_secant > 0.0 and s_dphi < 0.0:
                # Newton tangent, not the derivative: along the slip the friction law's slope
                # is μ'(s) = φ + s φ' (zero once sliding), its secant is φ = μ(s)/s. Taking
                # the larger keeps the linear model pointing at s = 0, so an iterate that
                # slides is not thrown across the stick zone (the sigmoid's Newton cycle).
                s_dphi = 0.0
            for a in range(3):
                vhat[a] = vt[a] / s if s > 0.0 else 0.0
                Fv[a] = -Fn * e[a] - (Fn * phi) * vt[a]
                A[a] = e[a] + phi * vt[a]
            if pushing:
                sd = cmax * 6.0 * D * (1.0 - D) / dd  # STEP'(δ, 0, 0, d, c), zero once D = 1
                dFn_ddelta = k * ex * pen ** (ex - 1.0) + sd * ddot
                dFn_dddot = c_eff
            else:
                dFn_ddelta = 0.0
                dFn_dddot = 0.0
            # ∂δ̇/∂p = -ω eᵀX with X p = x̂ × p  →  -ω (0, e_z, -e_y)
            dFn_dp[0] = dFn_ddelta * e[0]
            dFn_dp[1] = dFn_ddelta * e[1] + dFn_dddot * (-om * e[2])
            dFn_dp[2] = dFn_ddelta * e[2] + dFn_dddot * (om * e[1])
            ddd_dth = et[0] * vrel[0] + et[1] * vrel[1] + et[2] * vrel[2]
            ddd_dom = -(e[0] * g[0] + e[1] * g[1] + e[2] * g[2])
            dFn_dth = dFn_ddelta * (et[0] * px + et[1] * py + et[2] * pz) + dFn_dddot * ddd_dth
            dFn_dom = dFn_dddot * ddd_dom
            for a in range(3):
                for b in range(3):
                    P[a, b] = (1.0 if a == b else 0.0) - e[a] * e[b]
                    FnG[a, b] = Fn * ((phi if a == b else 0.0) + s_dphi * vhat[a] * vhat[b])
            for a in range(3):
                # ∂v_t/∂p = -ω P X: columns (0, P[:,2], -P[:,1])
                dvt_dp[a, 0] = 0.0
                dvt_dp[a, 1] = -om * P[a, 2]
                dvt_dp[a, 2] = -om * (-P[a, 1])
                dvt_dom[a] = -(P[a, 0] * g[0] + P[a, 1] * g[1] + P[a, 2] * g[2])
                dvt_dth[a] = -(et[a] * ddot + e[a] * ddd_dth)
            for a in range(3):
                gth = 0.0
                gom = 0.0
                for mm in range(3):
                    gth += FnG[a, mm] * dvt_dth[mm]
                    gom += FnG[a, mm] * dvt_dom[mm]
                dFdth[a] = -A[a] * dFn_dth - gth - Fn * et[a]
                dFdom[a] = -A[a] * dFn_dom - gom
                for b in range(3):
                    sp_ = 0.0
                    sv_ = 0.0
                    for mm in range(3):
                        sp_ += FnG[a, mm] * dvt_dp[mm, b]
                        sv_ += FnG[a, mm] * P[mm, b]
                    dFdp[a, b] = -A[a] * dFn_dp[b] - sp_
                    dFdv[a, b] = -A[a] * (dFn_dddot * e[b]) - sv_
            if m.fr_on == 1:
                _stick_jacobian_blocks(m, c, ca, sa, px, py, pz, delta, g, Fv, dFdp, dFdth, w[30:33], w[33:36])
            # T = -F·g with ∂g/∂p = X: ∂T/∂p = -gᵀ ∂F/∂p - (0, F_z, -F_y)
            for b in range(3):
                dTdp[b] = -(g[0] * dFdp[0, b] + g[1] * dFdp[1, b] + g[2] * dFdp[2, b])
                dTdv[b] = -(g[0] * dFdv[0, b] + g[1] * dFdv[1, b] + g[2] * dFdv[2, b])
            dTdp[1] -= Fv[2]
            dTdp[2] -= -Fv[1]
            dTth = -(g[0] * dFdth[0] + g[1] * dFdth[1] + g[2] * dFdth[2])
            dTom = -(g[0] * dFdom[0] + g[1] * dFdom[1] + g[2] * dFdom[2])
        if left:
            dT_dth_left += dTth
            dT_dom_left += dTom
        if si < 0:
            continue
        _add_block(m.jdiag, i, dFdp, dFdv)
        if m.has_rotor and left:
            for a in range(3):
                _emit(rows, cols, index, valsK, valsC, t, 3 * si + a, rd, dFdth[a], dFdom[a])
                t += 1
            for a in range(3):
                _emit(rows, cols, index, valsK, valsC, t, rd, 3 * si + a, dTdp[a], dTdv[a])
                t += 1
    if m.has_rotor:
        _emit(rows, cols, index, valsK, valsC, t, rd, rd, dT_dth_left - m.rotor_k, dT_dom_left - m.rotor_c)
        t += 1
    return t


# =============================================================================================
# Verlet neighbour list on a cell list
# =============================================================================================
@njit(**_KERNEL)
def neighbour_status(q, theta_R, m, pos_build, limit2):
    """0: list valid; 1: some particle moved more than √limit2 since the build (rebuild);
    2: a non-finite position (no list can be built). Fills ``m.state[:, 0:3]`` as a side effect."""
    fill_positions(q, theta_R, m)
    pos = m.state
    status = 0
    for i in range(pos.shape[0]):
        dx = pos[i, 0] - pos_build[i, 0]
        dy = pos[i, 1] - pos_build[i, 1]
        dz = pos[i, 2] - pos_build[i, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if not d2 <= limit2:
            if not (math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1]) and math.isfinite(pos[i, 2])):
                return 2
            status = 1
    return status


@njit(**_KERNEL)
def build_neighbours(pos, radius):
    """All pairs (j, k), j < k, with ``|r_j - r_k| ≤ radius``: int64 (P, 2) sorted by (j, k).

    ``pos`` is (N, ≥3): columns 0-2 are the positions (``m.state`` can be passed directly).

    Cell list with cells of side ≥ radius (27-cell stencil, scanned as 9 contiguous z rows
    of a cell-ordered copy of the positions), O(N) for bounded density; the grid is
    coarsened if the particles spread out, so the cell count stays O(N). Raises ValueError
    on a non-finite position.
    """
    n = pos.shape[0]
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    lo = np.empty(3)
    hi = np.empty(3)
    for a in range(3):
        lo[a] = pos[0, a]
        hi[a] = pos[0, a]
    for i in range(n):
        for a in range(3):
            x = pos[i, a]
            if not math.isfinite(x):
                raise ValueError("non-finite particle position: no neighbour list")
            if x < lo[a]:
                lo[a] = x
            if x > hi[a]:
                hi[a] = x
    cell = radius if radius > 0.0 else 1.0
    max_cells = 2 * n + 64
    nc = np.empty(3, dtype=np.int64)
    while True:  # in floating point first: a runaway particle must not overflow the ints
        total_f = 1.0
        for a in range(3):
            total_f *= math.floor((hi[a] - lo[a]) / cell) + 1.0
        if total_f <= max_cells:
            break
        cell *= 2.0
    total = 1
    for a in range(3):
        nc[a] = int((hi[a] - lo[a]) / cell) + 1
        total *= nc[a]
    inv = 1.0 / cell
    # counting sort of the particles by cell (stable: ascending index within a cell)
    ci = np.empty((n, 3), dtype=np.int64)
    cid = np.empty(n, dtype=np.int64)
    start = np.zeros(total + 1, dtype=np.int64)
    for i in range(n):
        for a in range(3):
            c = int((pos[i, a] - lo[a]) * inv)
            if c >= nc[a]:
                c = nc[a] - 1
            ci[i, a] = c
        cid[i] = (ci[i, 0] * nc[1] + ci[i, 1]) * nc[2] + ci[i, 2]
        start[cid[i] + 1] += 1
    for c in range(total):
        start[c + 1] += start[c]
    order = np.empty(n, dtype=np.int64)
    fill = start[:-1].copy()
    for i in range(n):
        order[fill[cid[i]]] = i
        fill[cid[i]] += 1
    # positions in cell order: the candidates of a cell row are read contiguously
    ps = np.empty((n, 3))
    for idx in range(n):
        i = order[idx]
        ps[idx, 0] = pos[i, 0]
        ps[idx, 1] = pos[i, 1]
        ps[idx, 2] = pos[i, 2]
    r2max = radius * radius
    cap = 16 * n + 64
    out = np.empty((cap, 2), dtype=np.int64)
    npairs = 0
    for j in range(n):  # in index order: the output comes grouped by j
        first = npairs
        cx = ci[j, 0]
        cy = ci[j, 1]
        cz = ci[j, 2]
        pjx = pos[j, 0]
        pjy = pos[j, 1]
        pjz = pos[j, 2]
        z0 = max(cz - 1, 0)
        z1 = min(cz + 1, nc[2] - 1)
        for ax in range(max(cx - 1, 0), min(cx + 2, nc[0])):
            for ay in range(max(cy - 1, 0), min(cy + 2, nc[1])):
                # the (up to) three cells of a z row are consecutive in the cell order
                row = (ax * nc[1] + ay) * nc[2]
                lo_i = start[row + z0]
                hi_i = start[row + z1 + 1]
                if npairs + (hi_i - lo_i) > cap:  # grow (amortised doubling; builds are rare)
                    cap = 2 * cap + (hi_i - lo_i)
                    bigger = np.empty((cap, 2), dtype=np.int64)
                    bigger[:npairs] = out[:npairs]
                    out = bigger
                for idx in range(lo_i, hi_i):
                    k = order[idx]
                    dx = pjx - ps[idx, 0]
                    dy = pjy - ps[idx, 1]
                    dz = pjz - ps[idx, 2]
                    out[npairs, 0] = j
                    out[npairs, 1] = k
                    # branch-free accept (the test is unpredictable: ~15 % of candidates pass)
                    npairs += 1 if (k > j and dx * dx + dy * dy + dz * dz <= r2max) else 0
        # insertion sort of this j's partners (nearly sorted already: cells follow x)
        for a in range(first + 1, npairs):
            key = out[a, 1]
            b = a - 1
            while b >= first and out[b, 1] > key:
                out[b + 1, 1] = out[b, 1]
                b -= 1
            out[b + 1, 1] = key
    return out[:npairs].copy()


@njit(**_KERNEL)
def refresh_neighbours(q, theta_R, m, pairs, pos_build):
    """Verlet check for compiled time loops: ``(pairs, status)``.

    status 0: ``pairs`` still valid; 1: rebuilt (new array returned, ``pos_build`` updated
    in place); 2: non-finite positions, list left as is (the force will not be finite).
    """
    half = 0.5 * m.skin
    status = neighbour_status(q, theta_R, m, pos_build, half * half)
    if status == 1:
        pairs = build_neighbours(m.state, m.cutoff + m.skin)
        pos_build[:, :] = m.state[:, 0:3]
    return pairs, status


@njit(**_KERNEL)
def _checked_force(q, v, theta_R, omega_R, m, pairs, pos_build, limit2, Q_out, aux_out, with_energy):
    """Verlet check, then the force if the list is valid: one Python→numba dispatch instead
    of two (unboxing the ModelArrays tuple costs a few µs per call). Returns the status of
    :func:`neighbour_status`; Q_out and aux_out are filled only for status 0."""
    status = neighbour_status(q, theta_R, m, pos_build, limit2)
    if status == 0:
        generalized_force(q, v, theta_R, omega_R, m, pairs, Q_out, aux_out, with_energy)
    return status


@njit(**_KERNEL)
def _repeat_force(n, q, v, theta_R, omega_R, m, pairs, Q, aux):
    for _ in range(n):
        generalized_force(q, v, theta_R, omega_R, m, pairs, Q, aux, False)


# =============================================================================================
# Python-level model
# =============================================================================================
#: the stick law's mutable arrays: a private copy of the model arrays must not share them
_STICK_MUTABLE = ("fr_ode", "fr_q0", "fr_d0", "fr_xi0", "fr_q1", "fr_d1", "fr_xi1", "fr_dxu", "fr_dxd", "fr_rate", "fr_diss")


class CompiledModel:
    """Compiled right-hand side of a :class:`~macromol.core.Model` (same answers, fast).

    Attributes
    ----------
    model : Model
    args : ModelArrays
        The flattened arrays, passed as ONE argument to the njit kernels.
    neighbours : ndarray, int64 (P, 2)
        Current Verlet list (pairs within cutoff + skin at the last build).
    n_rebuilds : int
        Automatic rebuilds since construction (the initial build is not counted).
    compile_seconds : float or None
        Wall time of the first neighbour build and force call, made by the constructor
        (numba compile, or load from its on-disk cache); None with ``warmup=False``.
    jacobian_compile_seconds : float or None
        The same for the first Jacobian call.
    pair_evaluations : int
        Pair-list entries processed by force and Jacobian calls made through this object.
    """

    def __init__(self, model, warmup: bool = True):
        self.model = model
        self.args = flatten_model(model)
        self.ndof = int(model.ndof)
        self.n_free = int(model.n_free)
        self.mass_vector = np.asarray(model.mass_vector, dtype=float)
        self.radius = self.args.cutoff + self.args.skin
        self.n_rebuilds = 0
        self.n_builds = 0
        self.pair_evaluations = 0
        self.compile_seconds = None
        self.jacobian_compile_seconds = None
        self._pattern = None
        q0, v0 = model.initial_state()
        th0 = float(model.controller.theta_start) if model.controller is not None else 0.0
        t0 = time.perf_counter()
        fill_positions(np.ascontiguousarray(q0, dtype=float), th0, self.args)
        self._build()  # the initial list, at the initial state
        if warmup:
            self.forces(q0, v0, th0, 0.0)
            # first build + first force call: numba compile, or its on-disk cache load
            self.compile_seconds = time.perf_counter() - t0
            self.pair_evaluations = 0

    # ---- slider history (core.slider) -------------------------------------------------------
    @property
    def has_slip(self) -> bool:
        return self.args.sl_n > 0

    def reset_slip(self, q, theta_R, lam=None):
        """History λ (zeros when None) at the bond lengths of state q: a run's start."""
        lam = np.zeros(self.args.sl_n) if lam is None else np.ascontiguousarray(lam, dtype=np.float64)
        slider_reset(np.ascontiguousarray(q, dtype=np.float64), float(theta_R), self.args, lam)

    def commit_slip(self) -> float:
        """The last evaluation's (ξ₁, λ₁) become the committed history (an accepted step); returns
        the energy the step's slip dissipated [J] (:func:`slider_commit`)."""
        return float(slider_commit(self.args))

    @property
    def slip(self) -> np.ndarray:
        """The committed λ of every bond (units of l), a copy."""
        return self.args.sl_lam0.copy()

    # ---- elastic-stick friction history (core.stick) ------------------------------------------
    @property
    def has_stick(self) -> bool:
        return self.args.fr_on == 1 and self.args.c_particle.shape[0] > 0

    def reset_stick(self, q, theta_R, xi=None):
        """Stick history ξ (zeros when None; (M, 2)) at the contacts' grip-frame positions of state q."""
        M = self.args.c_particle.shape[0]
        xi = np.zeros((M, 2)) if xi is None else np.ascontiguousarray(np.reshape(xi, (M, 2)), dtype=np.float64)
        stick_reset(np.ascontiguousarray(q, dtype=np.float64), float(theta_R), self.args, xi)

    def commit_stick(self) -> float:
        """The last evaluation's (q₁, δ₁, ξ₁) become the committed stick history (an accepted step);
        returns the energy the step's stick–slip dissipated [J] (:func:`stick_commit`)."""
        return float(stick_commit(self.args))

    @property
    def stick(self) -> np.ndarray:
        """The committed stick displacement ξ (M, 2) of every contact candidate [m], a copy."""
        return self.args.fr_xi0.copy()

    # ---- neighbour list ----------------------------------------------------------------------
    @property
    def neighbours(self) -> np.ndarray:
        return self._pairs

    def _build(self):
        """Build the list from the positions in ``args.state[:, 0:3]``."""
        self._pairs = build_neighbours(self.args.state, self.radius)
        self._pos_build = self.args.state[:, 0:3].copy()
        self.n_builds += 1

    def update_neighbours(self, q, theta_R) -> bool:
        """Rebuild when a particle moved more than skin/2; False if a position is not finite."""
        half = 0.5 * self.args.skin
        status = neighbour_status(q, theta_R, self.args, self._pos_build, half * half)
        if status == 2:
            return False
        if status == 1:
            self._build()
            self.n_rebuilds += 1
        return True

    def private_args(self) -> ModelArrays:
        """A copy of :attr:`args` with its own scratch arrays (for concurrent kernel calls)."""
        a = self.args
        return a._replace(state=np.zeros_like(a.state), pbuf=np.zeros_like(a.pbuf), ibuf=np.zeros_like(a.ibuf),
                          jtmp=np.zeros_like(a.jtmp), jdiag=np.zeros_like(a.jdiag),
                          # the slider history too: a private caller must not commit into the owner's
                          sl_ode=a.sl_ode.copy(), sl_xi0=a.sl_xi0.copy(), sl_lam0=a.sl_lam0.copy(), sl_xi1=a.sl_xi1.copy(),
                          sl_lam1=a.sl_lam1.copy(), sl_dlam=a.sl_dlam.copy(), sl_rate=a.sl_rate.copy(),
                          # and the stick history
                          **{k: getattr(a, k).copy() for k in _STICK_MUTABLE})

    def _state(self, q, v, theta_R, omega_R):
        q = np.ascontiguousarray(q, dtype=np.float64)
        v = np.ascontiguousarray(v, dtype=np.float64)
        if q.shape != (self.ndof,) or v.shape != (self.ndof,):
            raise ValueError(f"q and v must have shape ({self.ndof},), got {q.shape} and {v.shape}")
        return q, v, float(theta_R), float(omega_R)

    def positions(self, q, theta_R) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64)
        fill_positions(q, float(theta_R), self.args)
        return self.args.state[:, 0:3].copy()

    # ---- force -----------------------------------------------------------------------------
    def forces(self, q, v, theta_R, omega_R, with_energy: bool = True):
        """(Q, aux) at (q, v, θ_R, ω_R), fresh arrays; rebuilds the neighbour list when needed."""
        q, v, theta_R, omega_R = self._state(q, v, theta_R, omega_R)
        Q = np.empty(self.ndof)
        aux = np.empty(N_AUX)
        half = 0.5 * self.args.skin
        status = _checked_force(q, v, theta_R, omega_R, self.args, self._pairs, self._pos_build, half * half,
                                Q, aux, bool(with_energy))
        if status == 1:  # stale list: rebuild at these positions, then evaluate
            self._build()
            self.n_rebuilds += 1
            generalized_force(q, v, theta_R, omega_R, self.args, self._pairs, Q, aux, bool(with_energy))
        if status == 2 or not math.isfinite(theta_R):
            Q[:] = np.nan
            aux[:] = np.nan
            return Q, aux
        self.pair_evaluations += len(self._pairs)
        return Q, aux

    # ---- Jacobian --------------------------------------------------------------------------
    def jacobian_pattern(self, q, v, theta_R, omega_R):
        """The COO → CSR map of the Jacobian, cached per neighbour-list build.

        The triplet rows/cols depend only on the pair list, so the sort/unique that maps
        them to CSR slots runs once per build; later calls only refill the data arrays
        (:func:`jacobian_csr_data`, summing duplicates on the fly).
        """
        key = (self.n_builds, id(self._pairs))
        if self._pattern is not None and self._pattern[0] == key:
            return self._pattern
        n = jacobian_size(self.args, self._pairs)
        rows = np.empty(n, dtype=np.int64)
        cols = np.empty(n, dtype=np.int64)
        jacobian_triplets(q, v, theta_R, omega_R, self.args, self._pairs, rows, cols, np.empty(n), np.empty(n))
        nd = self.ndof
        uniq, inverse = np.unique(rows * nd + cols, return_inverse=True)
        indices = (uniq % nd).astype(np.int32 if nd < 2**31 else np.int64)
        indptr = np.zeros(nd + 1, dtype=indices.dtype)
        np.cumsum(np.bincount(uniq // nd, minlength=nd), out=indptr[1:])
        self._pattern = (key, np.ascontiguousarray(inverse.ravel(), dtype=np.int64), indices, indptr)
        return self._pattern

    def jacobian(self, q, v, theta_R, omega_R):
        """(K, C) = (∂Q/∂q, ∂Q/∂v) as CSR matrices (duplicates summed), as Model._jacobian."""
        q, v, theta_R, omega_R = self._state(q, v, theta_R, omega_R)
        t0 = time.perf_counter()
        if not (self.update_neighbours(q, theta_R) and math.isfinite(theta_R)):
            nan = sp.diags(np.full(self.ndof, np.nan)).tocsr()  # O(ndof), never a dense matrix
            return nan, nan.copy()
        _, index, indices, indptr = self.jacobian_pattern(q, v, theta_R, omega_R)
        dK = np.empty(len(indices))
        dC = np.empty(len(indices))
        jacobian_csr_data(q, v, theta_R, omega_R, self.args, self._pairs, index, dK, dC)
        shape = (self.ndof, self.ndof)
        # fresh index arrays: callers may modify the structure of what they get
        K = sp.csr_matrix((dK, indices.copy(), indptr.copy()), shape=shape)
        C = sp.csr_matrix((dC, indices.copy(), indptr.copy()), shape=shape)
        self.pair_evaluations += len(self._pairs)
        if self.jacobian_compile_seconds is None:
            self.jacobian_compile_seconds = time.perf_counter() - t0
        return K, C

    # ---- reference-shaped evaluation -------------------------------------------------------
    def evaluate(self, q, v, theta_R, omega_R, jacobian: bool = False) -> dict:
        """The reference Evaluation's content as a dict (keys and meaning of Model.evaluate)."""
        Q, aux = self.forces(q, v, theta_R, omega_R, with_energy=True)
        out = {
            "force": Q,
            "acceleration": Q / self.mass_vector,
            "torque": float(aux[AUX_TORQUE]),
            "drive_torque": float(aux[AUX_DRIVE_TORQUE]),
            "contact_torque": (float(aux[AUX_CONTACT_TORQUE_LEFT]), float(aux[AUX_CONTACT_TORQUE_RIGHT])),
            "energy": {"kinetic": float(aux[AUX_KE]), "pair": float(aux[AUX_U_PAIR]),
                       "contact": float(aux[AUX_U_CONTACT]), "spring": float(aux[AUX_U_SPRING]),
                       "gravity": float(aux[AUX_U_GRAVITY])},
            "rates": {"driven_power": float(aux[AUX_DRIVEN_POWER]), "pair": float(aux[AUX_D_PAIR]),
                      "contact": float(aux[AUX_D_CONTACT]), "friction": float(aux[AUX_D_FRICTION]),
                      "grip": float(aux[AUX_D_GRIP])},
            "positions": self.args.state[:, 0:3].copy(),
            "aux": aux,
        }
        if jacobian:
            out["stiffness"], out["damping"] = self.jacobian(q, v, theta_R, omega_R)
        return out


def time_pair_force(model, repeats: int = 7, min_seconds: float = 0.02, seed: int = 0, clock: str = "thread") -> float:
    """Nanoseconds per pair-list entry of the force-only path (median of ``repeats``).

    ``model`` is a Model or a CompiledModel. The state is the rest lattice with a small
    random displacement (well inside skin/2, no rebuild) and random velocities; the kernel
    (:func:`generalized_force`, ``with_energy=False``) is looped inside compiled code, as an
    integrator calls it, so no Python dispatch is timed. Divides by the number of entries of
    the neighbour list (cutoff + skin; about half of them interact at rest), every O(N) part
    of the call included. ``clock="thread"`` times the CPU time of this thread (robust on a
    shared machine), ``"wall"`` the elapsed time.
    """
    timer = {"thread": time.thread_time, "wall": time.perf_counter}[clock]
    cm = model if isinstance(model, CompiledModel) else CompiledModel(model)
    m = cm.model
    rng = np.random.default_rng(seed)
    q, v = m.initial_state()
    q = q.copy()
    q[: 3 * cm.n_free] += 0.05 * m.skin * rng.uniform(-1.0, 1.0, 3 * cm.n_free)
    v = 1e-3 * rng.standard_normal(len(v))
    th = float(m.controller.theta_start)
    Q, aux = cm.forces(q, v, th, 0.0)  # places the list for this state
    pairs = cm.neighbours
    args = cm.args
    _repeat_force(1, q, v, th, 0.0, args, pairs, Q, aux)
    n = 1
    while True:  # calibrate the inner loop count
        t0 = timer()
        _repeat_force(n, q, v, th, 0.0, args, pairs, Q, aux)
        if timer() - t0 >= min_seconds:
            break
        n *= 2
    times = []
    for _ in range(max(int(repeats), 1)):
        t0 = timer()
        _repeat_force(n, q, v, th, 0.0, args, pairs, Q, aux)
        times.append((timer() - t0) / n)
    return float(np.median(times)) * 1e9 / max(len(pairs), 1)
