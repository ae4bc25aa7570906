"""The model flattened for the compiled kernels: :class:`ModelArrays` and :func:`flatten_model`.

A :class:`~macromol.core.Model` becomes one namedtuple of contiguous float64 / int64 arrays
and scalars (numba passes it as ONE argument; one compiled specialisation serves every model
and its on-disk cache is reused), with the scratch arrays every kernel call overwrites.
:data:`KERNEL` is the one set of ``@njit`` options of the kernels.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np



__all__ = ['ModelArrays', 'BATCH', 'flatten_model']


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
KERNEL = dict(cache=True, fastmath=False, error_model="numpy")  # numpy semantics: x/0 → inf/nan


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
        from ...core.stick import tangent_basis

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
