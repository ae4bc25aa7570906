"""The paper's equations of motion as a heyoka expression system (used by ``heyoka_taylor``).

Contract
--------
:func:`build_system` turns a :class:`~macromol.core.Model` into a :class:`HeyokaSystem`: the
right-hand side of paper eq. (2) as heyoka expressions, its switch functions (the places where
the right-hand side is not analytic) and the layout of the state and of the runtime parameters.
Nothing numeric that a sweep may change is compiled in: material, damping, contact, grip and
drive values are ``par[i]`` (:func:`parameter_values` computes them from the same core objects
the compiled kernels read), so a new material reuses the compiled integrator (and heyoka's JIT
caches). What is compiled in is structure: the pair list, the contact candidates and their face
normals, the lattice coordinates (integers in units of l), the roots of eq. (1) in units of l
(a function of the interaction range and p only), the cutoff R and the damping weight.

Equations (dimensionless: lengths in l, time in T0 = sqrt(m / k_bond), k_bond the stiffest
bond of the lattice, energies in E0 = m l² / T0²; ũ = displacement / l, w = velocity T0 / l)::

    dũ_i/dτ = w_i
    dw_i/dτ = Σ_k F̃_ik + Σ_c F̃_c + g̃                    (paper eq. 2)
    F̃_jk   = c_φ (ξ−1)^p Π(ξ−α_i) STEP(ξ, R s, 1, R, 0) + c_f w(ξ) ξ̇   along the line of centres (eq. 3;
             w = 1, or the STEP envelope for ``material.damping_envelope = "step"``)
    Fn     = max(0, c_k δ^e + c_c STEP(δ, 0, 0, d, 1) δ̇)  for δ > 0   (Adams IMPACT)
    F_T    = −Fn μ STEP(|v_t|, 0, 0, v_s, 1) v_t / |v_t|            (regularised Coulomb)
    dθ_L/dτ = ω̃_L,   dω̃_L/dτ = c_J T̃_L − c_kL θ_L − c_dL ω̃_L       (left grip rotor)
    dW̃/dτ  = (driven power, D_pair, D_contact, D_friction, D_grip rates)

with the driven grip at ``θ_R(τ) = par[theta_a] + par[omega] (τ − par[tau_a])`` (ω in 1/T0).
The five work integrals are ODE components, so the energy ledger closes to the tolerance.

Switches
--------
The right-hand side changes branch at: a pair crossing the cutoff ξ = R (the damping f ξ̇ jumps
there, and φ is only C²) and the envelope start ξ = R s (STEP is C¹ only); a contact's onset and
loss δ = 0, its damping depth δ = d (STEP, C¹), the clipping ``raw = 0`` of the max(), and the
friction transition |v_t| = v_s (C¹). Two ways to build them (``switches``):

* ``"select"``: heyoka ``select()`` on the state. heyoka evaluates the condition on the
  order-zero values, so a whole step is taken on the branch valid at its start: a switch inside
  a step goes unnoticed (the DESIGN's y′ = S(x) example returns 2.0 for 0.958).
* ``"events"``: every branch is chosen by a 0/1 flag held in ``par[]`` and every switch
  function h (positive where the flag is 1) gives a terminal event ``(2f − 1) h + η``, which
  falls through zero only when the state has crossed the switch by the band η
  (:data:`HYSTERESIS`, ~100× the round-off of h); its callback flips the flag, the step is cut
  at the switch and the next one starts on the right branch, so each step integrates an
  analytic right-hand side. Flags of a contact other than its penetration flag are gated by
  it (their events are constant while the particle is off the face). The push switch uses
  ``raw / (k δ^e)``, which has the sign of raw without raw's root at δ = 0; while a contact is
  clipped, that function drives a leaky "sentinel" state component no equation reads, so
  heyoka's step control resolves its series (δ^e is singular at δ = 0) and cannot step over
  its root.

Two regularisations keep the Taylor recurrences finite where the law itself is singular, at
a scale far below any tolerance: ``δ^e`` is evaluated as ``(δ² + ε_δ²)^(e/2)`` with
``ε_δ = 1e-15`` (l units: the force differs by at most c_k ε_δ^e ≈ 1e-22 c_k) and the slip
speed as ``sqrt(|v_t|² + ε_v²)`` with ``ε_v = slip_eps · v_s`` (the friction force differs by
at most 3 μ Fn slip_eps², 3e-12 Fn at the default 1e-6). Both leave the non-analytic points
of the law where they are (steps still shrink near them) but never produce 0/0.

Elastic-stick friction (``contact.friction_law = "elastic-stick"``, :mod:`macromol.core.stick`)
-------------------------------------------------------------------------------------------
F_T above is replaced by the stick spring ``F_t = −k_t R(θ)(ξ₁t₁ + ξ₂t₂)`` with its flow rule
for ξ (core.stick's module docstring). The state carries, per contact candidate after the
slider bonds' λ, ζ = ξ / y — the stick displacement in units of its cap y = μδ/(κe) — because
ξ (~1e-13 l after an onset, ≤ 1e-4 l) lies far below heyoka's absolute tolerance while the flow
rule depends on |ξ|/y; in ζ the law is a polynomial with one 1/δ (:func:`_stick_terms`). Three
flags per contact (:data:`STICK_FLAGS`): ``touch`` (the law is on for δ > 2η ± η, so 1/δ is
never taken near δ = 0; ζ is reset to 0 when it flips), ``tload`` (sign of u̇·ξ, the kink of
(u̇·ξ)₊) and ``ngrow`` (sign of δ̇, the kink of r₊ and (−r)₊), the last two gated by ``touch``.
The regularised friction and its slip switch are not built.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import heyoka as hy

from ..core.forcelaw import lattice_distances

__all__ = ["HeyokaSystem", "build_system", "parameter_values", "time_unit", "lattice_coordinates",
           "SCALAR_PARS", "PAIR_FLAGS", "CONTACT_FLAGS", "BOND_FLAGS", "STICK_FLAGS", "EPS_DELTA", "HYSTERESIS"]

#: scalar runtime parameters, in this order at the start of ``par[]``
SCALAR_PARS = (
    "theta_a",     # drive angle at tau_a [rad]
    "omega",       # drive rate ω_R T0 [rad per time unit]
    "tau_a",       # time of theta_a [T0]
    "c_phi",       # A0 l T0² / m: positional pair force, eq. (3)
    "c_f",         # f T0 / m: pair damping
    "xi_s",        # R s: envelope start [l]
    "inv_w",       # 1 / (R − R s)
    "c_k",         # k l^(e−1) T0² / m: contact stiffness
    "c_exp",       # e: contact force exponent
    "c_c",         # c T0 / m: contact damping at full depth
    "inv_d",       # l / d: 1 / damping depth
    "mu",          # Coulomb friction coefficient
    "v_s",         # v_s T0 / l: stiction transition velocity
    "eps_v2",      # (slip_eps · v_s)²: slip-speed regularisation
    "c_J",         # m l² / J: contact torque → rotor acceleration
    "c_kL",        # k_L T0² / J
    "c_dL",        # c_L T0 / J
    "c_gL",        # c_L T0 / (m l²): rotor damper dissipation rate
    "gravity",     # g T0² / l, along −z
    "inv_stick_c", # κ e / μ: elastic-stick law, 1/c with the cap y = c δ (core.stick)
)
PAIR_FLAGS = ("inside", "envelope")             # ξ < R, ξ > R s
CONTACT_FLAGS = ("pen", "push", "full", "slip")  # δ > 0, raw > 0, δ ≥ d, |v_t| ≥ v_s
BOND_FLAGS = ("load",)                           # slider law: ξ̇ e > 0 (the bond's slip is loading)
#: elastic-stick law (core.stick), per contact: δ > 2η (the law is on, 1/δ is safe: see
#: _stick_terms), u̇·ξ > 0 (the slip loads the stick spring) and δ̇ > 0 (the normal force
#: grows): the kinks (u̇·ξ)₊ and r₊, (−r)₊ of its flow rule
STICK_FLAGS = ("touch", "tload", "ngrow")
EPS_DELTA = 1e-15  # l units; see the module docstring
#: half-width of the hysteresis band of each switch, in the units of its switch function h
#: (flag 1 where h > 0): a flag flips only once h is past the switch by this much. Without
#: it a pair resting on the cutoff (2l apart along an axis, in the rigid motion of a free
#: bar) keeps its switch function at round-off level and fires an event at every step; the
#: band is ~100× the round-off of h, and the law inside it differs from the kernels' by
#: less than the band (1e-13 l of penetration, damping switched 1e-13 l late).
HYSTERESIS = {"inside": 1e-13, "envelope": 1e-13, "pen": 1e-13, "push": 1e-12, "full": 1e-12, "slip": 1e-12,
              # ξ̇ e in (l/T0)·l: a loading bond's is ~1e-12 at 5 °/s (ξ̇ ~ 1e-9, e ~ e_y ~ 1e-3), its
              # round-off ~1e-25; the band flips the flag 1e-18 past the switch
              "load": 1e-18,
              # elastic-stick law: u̇·ζ in l/T0 (ζ = ξ/y ≲ 1, u̇ ~ 1e-7–1e-6 l/T0 when slipping, round-off
              # ~1e-22) and δ̇ in l/T0 (~1e-7, round-off ~1e-23): flipped 1e-18 past the switch
              "tload": 1e-18, "ngrow": 1e-18,
              # δ − 2η in l: the law switches on at δ = 3η and off at δ = η, never at δ ≤ 0
              "touch": 1e-13}


def time_unit(model) -> float:
    """T0 = sqrt(m / k_bond) [s]: the period scale of the stiffest bond (the unit of τ).

    k_bond is the largest pair stiffness at the lattice distances (as ``build_model`` uses for
    the contact stiffness), so the velocity of the fastest mode is of the order of its
    displacement in the scaled state and heyoka's one tolerance weighs both alike.
    """
    law = model.law
    k_bond = float(np.max(law.stiffness(lattice_distances(law.interaction_range) * law.spacing)))
    return math.sqrt(float(model.lattice.masses[0]) / k_bond)


def lattice_coordinates(lattice) -> np.ndarray:
    """Rest positions in units of l from the node indices (exact integers / half-integers)."""
    nx, ny, nz = lattice.shape
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    c = np.stack([i.ravel(), j.ravel() - (ny - 1) / 2.0, k.ravel() - (nz - 1) / 2.0], axis=1).astype(float)
    # the core's positions, divided by l, are the same numbers to round-off
    ref = lattice.positions / lattice.spacing
    if not np.allclose(c, ref, atol=1e-9):
        raise ValueError("lattice positions are not on the cubic nodes x = i l, y, z = (j − (n−1)/2) l")
    return c


@dataclass
class HeyokaSystem:
    """The symbolic system and everything needed to map it to and from the core's arrays.

    Attributes
    ----------
    sys : list of (expression, expression)
        heyoka ODE system ``[(var, rhs), ...]`` in state order.
    events : list of (expression, str, int)
        Event functions (event mode only): (expression, kind, index into pairs or contacts),
        kind one of ``PAIR_FLAGS`` / ``CONTACT_FLAGS``. Each is ``(2f − 1) h + η`` with f the
        flag, h its switch function and η its :data:`HYSTERESIS`: positive on the flag's side
        of the switch, it crosses zero downwards exactly when the flag must flip, so the
        event is direction-negative and its callback toggles the flag.
    par : dict
        Name → index into ``par[]`` of the scalars (:data:`SCALAR_PARS`), plus the first index
        of the per-contact gaps ``"gap"`` and of the flags ``"pair_flags"``, ``"contact_flags"``.
    n_pars : int
        Length of the layout; heyoka is given the first ``n_pars_used`` (up to the highest
        index the expressions use).
    pairs : ndarray (P, 2)
        The compiled pair list (particle indices, j < k), without pairs inside one rigid body.
    switches : str
        ``"events"`` or ``"select"``.
    n_free, has_rotor : int, bool
    l, T0, E0 : float
        Length [m], time [s] and energy [J] units of the scaled state.
    """

    sys: list
    events: list
    par: dict
    n_pars: int
    pairs: np.ndarray
    switches: str
    n_free: int
    has_rotor: bool
    l: float
    T0: float
    E0: float
    coords: np.ndarray = field(repr=False)
    free: np.ndarray = field(repr=False)
    glued_left: np.ndarray = field(repr=False)
    glued_right: np.ndarray = field(repr=False)
    contacts: object = field(repr=False)
    R: float = 2.0
    sentinel: bool = False
    n_pars_used: int = 0
    #: slider law (core.slider): its bonds (particle pairs), lattice distance d and yield stretch e_y [l]
    bond_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64), repr=False)
    bond_distance: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    bond_yield: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    #: elastic-stick law (core.stick): the contacts carry ζ = ξ/y (2 per contact) on these
    #: face-plane bases (M, 2, 3) of the grip frame (core.stick.tangent_basis)
    stick_basis: np.ndarray | None = field(default=None, repr=False)
    #: which of the core's contact candidates (indices into ``model.contacts``) are compiled in,
    #: in the order of ``contacts``
    contact_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False)

    @property
    def n_bonds(self) -> int:
        return len(self.bond_pairs)

    @property
    def has_stick(self) -> bool:
        return self.stick_basis is not None

    @property
    def n_stick(self) -> int:
        """State components of the stick law: 2 per contact candidate (0 for the other laws)."""
        return 2 * len(self.contacts.particle) if self.has_stick else 0

    # ---- state layout -----------------------------------------------------------------
    @property
    def n_pos(self) -> int:
        """Position-like components: 3 per free particle (+ θ_L)."""
        return 3 * self.n_free + (1 if self.has_rotor else 0)

    @property
    def dim(self) -> int:
        return 2 * self.n_pos + 5 + self.n_bonds + self.n_stick + (1 if self.sentinel else 0)

    @property
    def sentinel_index(self) -> int | None:
        return 2 * self.n_pos + 5 + self.n_bonds + self.n_stick if self.sentinel else None

    @property
    def stick_slice(self) -> slice:
        """The contacts' stick displacements as ζ = ξ / y (y = μδ/(κe) the cap; ζ₁, ζ₂ per contact), after the bonds' λ."""
        a = 2 * self.n_pos + 5 + self.n_bonds
        return slice(a, a + self.n_stick)

    def stick_flag_index(self, contact: int, kind: str) -> int:
        return self.par["stick_flags"] + 3 * contact + STICK_FLAGS.index(kind)

    @property
    def slip_slice(self) -> slice:
        """The slider bonds' λ (units of l), after the work integrals."""
        return slice(2 * self.n_pos + 5, 2 * self.n_pos + 5 + self.n_bonds)

    def bond_flag_index(self, bond: int, kind: str = "load") -> int:
        return self.par["bond_flags"] + bond

    @property
    def work_slice(self) -> slice:
        return slice(2 * self.n_pos, 2 * self.n_pos + 5)

    def pair_flag_index(self, pair: int, kind: str) -> int:
        return self.par["pair_flags"] + 2 * pair + PAIR_FLAGS.index(kind)

    def contact_flag_index(self, contact: int, kind: str) -> int:
        return self.par["contact_flags"] + 4 * contact + CONTACT_FLAGS.index(kind)

    # ---- core arrays <-> scaled state ---------------------------------------------------
    def to_state(self, q, v, work, slip=None) -> np.ndarray:
        """Scaled state from the core's (q, v) [SI, positions not displacements], work [J] and,
        for the slider law, the bonds' slip λ [l] (zeros when None). The elastic-stick law's ζ
        are zero (a run's start; :meth:`set_stick` puts a restart's ξ in)."""
        n3 = 3 * self.n_free
        y = np.zeros(self.dim)
        rest = self.coords[self.free].ravel()
        y[:n3] = np.asarray(q[:n3]) / self.l - rest
        y[self.n_pos: self.n_pos + n3] = np.asarray(v[:n3]) * (self.T0 / self.l)
        if self.has_rotor:
            y[n3] = q[n3]
            y[self.n_pos + n3] = v[n3] * self.T0
        y[self.work_slice] = np.asarray(work) / self.E0
        if self.n_bonds and slip is not None:
            y[self.slip_slice] = np.asarray(slip, dtype=float)
        return y

    def _stick_cap(self, y, pars, tau):
        """y_cap = c δ [l] per contact where the law is on (δ > 2η, the touch switch), else 0."""
        delta = self.switch_values(y, pars, tau)["pen"]
        on = delta > 2.0 * HYSTERESIS["touch"]
        return np.where(on, delta / pars[self.par["inv_stick_c"]], 0.0)

    def stick_from_state(self, y, pars, tau) -> np.ndarray | None:
        """The contacts' ξ = y ζ (M, 2) [m] of a scaled state (None for the other friction laws)."""
        if not self.n_stick:
            return None
        zeta = np.asarray(y[self.stick_slice], dtype=float).reshape(-1, 2)
        return zeta * (self._stick_cap(y, pars, tau) * self.l)[:, None]

    def set_stick(self, y, pars, tau, xi) -> None:
        """Put the contacts' ξ (M, 2) [m] into the scaled state ``y`` in place, as ζ = ξ / y_cap
        (0 where the law is off: there ξ is 0 by the law)."""
        cap = self._stick_cap(y, pars, tau) * self.l
        xi = np.asarray(xi, dtype=float).reshape(-1, 2)
        y[self.stick_slice] = np.where(cap[:, None] > 0, xi / np.where(cap > 0, cap, 1.0)[:, None], 0.0).ravel()

    def from_state(self, y):
        """(q, v, work) in the core's SI layout from the scaled state."""
        n3 = 3 * self.n_free
        rest = self.coords[self.free].ravel()
        q = np.empty(self.n_pos)
        v = np.empty(self.n_pos)
        q[:n3] = (y[:n3] + rest) * self.l
        v[:n3] = y[self.n_pos: self.n_pos + n3] * (self.l / self.T0)
        if self.has_rotor:
            q[n3] = y[n3]
            v[n3] = y[self.n_pos + n3] / self.T0
        return q, v, np.asarray(y[self.work_slice]) * self.E0

    # ---- numeric switch functions (numpy), the same formulas as the expressions ----------
    def particle_state(self, y, pars, tau):
        """Positions and velocities (l, l/T0) of all particles, θ_R, ω_R, θ_L, ω_L."""
        N = len(self.coords)
        p = self.coords.copy()
        vel = np.zeros((N, 3))
        n3 = 3 * self.n_free
        p[self.free] += np.asarray(y[:n3]).reshape(-1, 3)
        vel[self.free] = np.asarray(y[self.n_pos: self.n_pos + n3]).reshape(-1, 3)
        P = self.par
        om = pars[P["omega"]]
        th = pars[P["theta_a"]] + om * (tau - pars[P["tau_a"]])
        if len(self.glued_right):
            c, s = math.cos(th), math.sin(th)
            r = self.coords[self.glued_right]
            p[self.glued_right] = np.stack([r[:, 0], c * r[:, 1] - s * r[:, 2], s * r[:, 1] + c * r[:, 2]], axis=1)
            pr = p[self.glued_right]
            vel[self.glued_right] = om * np.stack([np.zeros(len(pr)), -pr[:, 2], pr[:, 1]], axis=1)
        thL = float(y[n3]) if self.has_rotor else 0.0
        omL = float(y[self.n_pos + n3]) if self.has_rotor else 0.0
        return p, vel, th, om, thL, omL

    def switch_values(self, y, pars, tau) -> dict:
        """The switch functions h at a state, positive where the flag is 1: pair ``R − ξ``,
        ``ξ − R s``; contact ``δ``, ``raw / (k δ^e)``, ``δ/d − 1`` and ``(s² − v_s²)/v_s²`` (with
        the ε_v regularisation), plus ``delta_dot``. Same formulas as :func:`build_system`."""
        P = self.par
        p, vel, th, om, thL, omL = self.particle_state(y, pars, tau)
        j, k = self.pairs[:, 0], self.pairs[:, 1]
        xi = np.linalg.norm(p[j] - p[k], axis=1)
        out = {"inside": self.R - xi, "envelope": xi - pars[P["xi_s"]]}
        ct = self.contacts
        if len(ct.particle):
            cp = ct.particle
            thg = np.where(ct.grip == 0, thL, th)
            omg = np.where(ct.grip == 0, omL, om)
            n = ct.local_normal
            c, s = np.cos(thg), np.sin(thg)
            e = np.stack([n[:, 0], c * n[:, 1] - s * n[:, 2], s * n[:, 1] + c * n[:, 2]], axis=1)
            pc = p[cp]
            gvec = np.stack([np.zeros(len(cp)), -pc[:, 2], pc[:, 1]], axis=1)
            vrel = vel[cp] - omg[:, None] * gvec
            gap = pars[P["gap"]: P["gap"] + len(cp)]
            delta = np.einsum("ij,ij->i", e, pc) - gap
            ddot = np.einsum("ij,ij->i", e, vrel)
            # push is gated by pen: evaluate it as the expressions do with f_pen = 1
            hertz = pars[P["c_k"]] * (delta**2 + EPS_DELTA**2) ** (0.5 * pars[P["c_exp"]])
            D = delta * pars[P["inv_d"]]
            stepc = np.where(D >= 1.0, 1.0, D * D * (3.0 - 2.0 * D))
            raw = hertz + pars[P["c_c"]] * stepc * ddot
            vt = vrel - ddot[:, None] * e
            s2 = np.einsum("ij,ij->i", vt, vt) + pars[P["eps_v2"]]
            vs2 = pars[P["v_s"]] ** 2
            out.update(pen=delta, push=raw / hertz, full=D - 1.0, slip=(s2 - vs2) / vs2, delta_dot=ddot,
                       normal=np.where(delta > 0, np.maximum(raw, 0.0), 0.0), slip_speed=np.sqrt(s2))
            if self.has_stick:
                # u̇_a = (R t_a)·v_rel (= t_a·q̇ in the grip frame), ξ from the state (l)
                tb = self.stick_basis
                tw = np.stack([tb[:, :, 0], c[:, None] * tb[:, :, 1] - s[:, None] * tb[:, :, 2],
                               s[:, None] * tb[:, :, 1] + c[:, None] * tb[:, :, 2]], axis=-1)
                udot = np.einsum("mai,mi->ma", tw, vrel)
                zeta = np.asarray(y[self.stick_slice], dtype=float).reshape(-1, 2)
                out.update(touch=delta - 2.0 * HYSTERESIS["touch"], tload=np.einsum("ma,ma->m", udot, zeta), ngrow=ddot)
        else:
            z = np.zeros(0)
            out.update(pen=z, push=z, full=z, slip=z, delta_dot=z, normal=z, slip_speed=z)
        if not self.has_stick:
            out.update(touch=np.zeros(0), tload=np.zeros(0), ngrow=np.zeros(0))
        if self.n_bonds:
            bj, bk = self.bond_pairs[:, 0], self.bond_pairs[:, 1]
            d = p[bj] - p[bk]
            xb = np.linalg.norm(d, axis=1)
            xdot = np.einsum("ij,ij->i", d, vel[bj] - vel[bk]) / xb
            e = xb - self.bond_distance - np.asarray(y[self.slip_slice])
            out["load"] = xdot * e
        else:
            out["load"] = np.zeros(0)
        return out

    def friction_stiffness(self, y, pars, tau) -> float:
        """Largest rate (1/T0) of the regularised friction's velocity Jacobian over the contacts.

        ``F_T = −Fn μ g(s) v_t``: its derivative along the slip has the eigenvalues
        ``μ Fn g`` and ``μ Fn (g + s g')`` = ``μ Fn (6 s − 6 s²/v_s)/v_s²`` below v_s, ``μ Fn / s``
        above. An explicit method (Taylor included) is stable only for steps of the order of
        (Taylor order)/rate: this is what limits heyoka in sticking contact.
        """
        if self.has_stick:
            return 0.0  # the elastic-stick law replaces the regularised friction (core.stick)
        sv = self.switch_values(y, pars, tau)
        if not len(sv["normal"]):
            return 0.0
        P = self.par
        vs, mu = pars[P["v_s"]], pars[P["mu"]]
        s = sv["slip_speed"]
        g = np.where(s < vs, (3.0 * s - 2.0 * s * s / vs) / vs**2, 1.0 / np.maximum(s, 1e-300))
        gd = np.where(s < vs, (6.0 * s - 6.0 * s * s / vs) / vs**2, 0.0)
        return float(np.max(mu * sv["normal"] * np.maximum(g, gd)))


def subset_contacts(contacts, index):
    """The grip contact candidates ``index`` (into ``contacts``) as a GripContacts of their own."""
    from ..core.grips import GripContacts

    i = np.asarray(index, dtype=np.int64)
    return GripContacts(particle=contacts.particle[i], grip=contacts.grip[i], local_normal=contacts.local_normal[i].reshape(-1, 3),
                        offset=contacts.offset[i], face=contacts.face[i], facing=contacts.facing[i])


def _step_expr(D, h0, h1):
    """Adams STEP's cubic (core.step) in the normalised argument D ∈ [0, 1]: h0 + (h1−h0) D²(3−2D)."""
    return h0 + (h1 - h0) * (D * D * (3.0 - 2.0 * D))


def _hysteretic(flag, h, kind):
    """Event function ``(2 f − 1) h + η``: positive on the flag's side, falls through zero
    when h has crossed the switch by η (see :data:`HYSTERESIS`)."""
    return (2.0 * flag - 1.0) * h + HYSTERESIS[kind]


def _sum(terms):
    terms = [t for t in terms if not (isinstance(t, float) and t == 0.0)]
    if not terms:
        return hy.expression(0.0)
    if len(terms) == 1:
        return terms[0] if isinstance(terms[0], hy.expression) else hy.expression(float(terms[0]))
    return hy.sum([t if isinstance(t, hy.expression) else hy.expression(float(t)) for t in terms])


def _stick_terms(P, vrel, delta, ddot, hertz, zeta, basis, rot, n_exp, events, flag0, c, gate):
    """The elastic-stick law of one contact (core.stick's module docstring) in the scaled state.

    The state is ζ = ξ / y, the stick displacement in units of its cap y = c δ, c = μ/(κe): ξ
    itself is ~1e-13 l after an onset and at most y ~ 1e-4 l, far below heyoka's absolute
    tolerance, while the flow rule depends on |ξ|/y (a ξ off by 1e-11 l at onset was 100 y:
    the slip term blew the run up). In ζ the tolerance is relative to the cap, and the law reads
    (k_t y = κ e k δ^(e−1) c δ = μ k δ^e = μ Fn_el; ξ̇ = c (δ̇ ζ + δ ζ̇))::

        F_t = −μ Fn_el R(θ)(ζ₁ t₁ + ζ₂ t₂)
        ζ̇   = (1/δ) { [u̇ − (u̇·ζ)₊ |ζ|^(n−2) ζ] / c − δ̇ [1 − (−)|ζ|ⁿ + (+)(e − 1)] ζ }
        D_t = μ Fn_el |ζ|² { (u̇·ζ)₊ |ζ|^(n−2) + c [(−δ̇)₊ |ζ|ⁿ + ½ (e − 1) |δ̇|] }

    ((−) = 1 where δ̇ < 0, (+) = 1 where δ̇ > 0): a polynomial in ζ (even n: |ζ|² powers, no
    pow() of a base through zero) with a single 1/δ. The law holds for δ > 0; the contact's
    ``touch`` flag (``gate``) switches it on at δ = 3η and off at δ = η (η = HYSTERESIS["touch"]),
    so 1/δ is never taken near δ = 0, and ζ is reset to 0 when it flips (the law's reset; what
    it drops, ≤ ½ μ Fn_el(η) c η, is ~1e-30 of the contact energy). ``flag0`` is the par index
    of the contact's STICK_FLAGS (events) or None (select, where ``gate`` is the condition).
    Returns (force on the particle (3, world), [ζ̇₁, ζ̇₂], D_t).
    """
    ca, sa = rot
    nz = lambda x: not (isinstance(x, float) and x == 0.0)
    # the face-plane basis in the world: t_a^w = R(θ) t_a, so u̇_a = t_a^w · v_rel (= t_a · Rᵀ v_rel)
    tw = []
    for a in range(2):
        t = [float(x) for x in basis[a]]
        tw.append([t[0], ca * t[1] - sa * t[2] if (t[1] or t[2]) else 0.0, sa * t[1] + ca * t[2] if (t[1] or t[2]) else 0.0])
    ud = [_sum([tw[a][k] * vrel[k] for k in range(3) if nz(tw[a][k]) and nz(vrel[k])]) for a in range(2)]
    z1, z2 = zeta
    s2 = z1 * z1 + z2 * z2                     # |ζ|²
    a_ = ud[0] * z1 + ud[1] * z2               # u̇·ζ (the sign of u̇·ξ)
    m = int(round(0.5 * n_exp))
    pm1 = hy.expression(1.0)                   # |ζ|^(n−2)
    for _ in range(m - 1):
        pm1 = pm1 * s2
    pm = pm1 * s2                              # |ζ|ⁿ
    em1 = P["c_exp"] - 1.0
    if flag0 is not None:
        f_on, f_tl, f_ng = (hy.par[flag0 + k] for k in range(3))
        slip = f_tl * (a_ * pm1)               # (u̇·ζ)₊ |ζ|^(n−2)
        normal = 1.0 - (1.0 - f_ng) * pm + f_ng * em1
        abs_dd = (2.0 * f_ng - 1.0) * ddot
        rel = (1.0 - f_ng) * (-(ddot * pm))    # (−δ̇)₊ |ζ|ⁿ
        events.append((_hysteretic(f_on, delta - 2.0 * HYSTERESIS["touch"], "touch"), "touch", c))
        # gated by the touch flag: constant 1 while the law is off
        events.append((f_on * _hysteretic(f_tl, a_, "tload") + (1.0 - f_on), "tload", c))
        events.append((f_on * _hysteretic(f_ng, ddot, "ngrow") + (1.0 - f_on), "ngrow", c))
        g = f_on
    else:
        zero, one = hy.expression(0.0), hy.expression(1.0)
        grow = hy.gt(ddot, 0.0)
        slip = hy.select(hy.gt(a_, 0.0), a_ * pm1, zero)
        normal = hy.select(grow, 1.0 + em1, 1.0 - pm)
        abs_dd = hy.select(grow, ddot, -ddot)
        rel = hy.select(grow, zero, -(ddot * pm))
        g = hy.select(gate, one, zero)
    # safe while the law is off (δ may be ≤ 0 there): 1/δ of 1
    inv_d = 1.0 / (g * delta + (1.0 - g))
    inv_c = P["inv_stick_c"]
    # off (g = 0): ζ relaxes to 0 at the rate 1/T0. With events the touch callback has already
    # set it to 0 (the law's reset) and this term is 0; with select() there is no callback, and
    # without it a contact would re-touch with the |ζ| ≈ 1 it left with (sliding at once, where
    # the law starts in stick from ξ = 0)
    rate = [g * (inv_d * ((ud[k] - slip * zk) * inv_c - (ddot * normal) * zk)) - (1.0 - g) * zk
            for k, zk in enumerate((z1, z2))]
    mf = g * (P["mu"] * hertz)                 # μ Fn_el
    ft = []
    for k in range(3):
        comp = [zk * tw[a][k] for a, zk in enumerate((z1, z2)) if nz(tw[a][k])]
        ft.append(-(mf * _sum(comp)) if comp else 0.0)
    diss = mf * (s2 * (slip + (rel + (0.5 * em1) * abs_dd) / inv_c))
    return ft, rate, diss


def build_system(model, pairs=None, switches: str = "events", contacts=None) -> HeyokaSystem:
    """Build the heyoka system of a model (see the module docstring for the equations).

    Parameters
    ----------
    model : macromol.core.Model
    pairs : ndarray (P, 2), optional
        The pair list to compile (default: the core's candidates ``model.pairs``, all pairs
        closer than cutoff + skin at rest).
    switches : {"events", "select"}
        How the non-smooth points of the law are handled.
    contacts : array of int, optional
        Which of the core's grip contact candidates (``model.contacts``, by index) to compile
        in (default: all). The others exert no force while they are off their faces (δ < 0,
        and the stick law's ξ = 0 there), so leaving them out changes no equation; the back
        end keeps the set to the candidates near their faces (``contact_skin``).

    Returns
    -------
    HeyokaSystem
    """
    if switches not in ("events", "select"):
        raise ValueError(f"switches = {switches!r}; allowed: 'events' or 'select'")
    lat, law = model.lattice, model.law
    masses = np.asarray(lat.masses, dtype=float)
    if not np.allclose(masses, masses[0], rtol=1e-12):
        raise ValueError("the heyoka back end assumes equal particle masses (DESIGN: ρV shared equally)")
    pairs = np.asarray(model.pairs if pairs is None else pairs, dtype=np.int64).reshape(-1, 2)
    coords = lattice_coordinates(lat)
    free = np.asarray(model.free, dtype=np.int64)
    gl = np.asarray(model.glued_left, dtype=np.int64)
    gr = np.asarray(model.glued_right, dtype=np.int64)
    # a pair inside one rigid body (both glued to the same grip) moves no DOF and, its force
    # being central, adds no torque: it is left out (not even a flag)
    body = np.zeros(lat.n, dtype=np.int64)  # 0 free, 1 left grip, 2 right grip
    body[gl], body[gr] = 1, 2
    rigid = (body[pairs[:, 0]] != 0) & (body[pairs[:, 0]] == body[pairs[:, 1]])
    pairs = pairs[~rigid]
    contact_index = np.arange(len(model.contacts.particle)) if contacts is None else np.asarray(contacts, dtype=np.int64)
    cts = subset_contacts(model.contacts, contact_index)
    n_c = len(cts.particle)
    has_rotor = model.rotor is not None
    n_free = len(free)
    events_on = switches == "events"
    R = float(law.interaction_range)
    # the damping weight is structure (compiled in): f constant inside the cutoff, or f·S(ξ)
    damp_step = getattr(law, "damping_envelope", "literal") == "step"

    # ---- parameters -------------------------------------------------------------------
    par = {name: i for i, name in enumerate(SCALAR_PARS)}
    par["gap"] = len(SCALAR_PARS)
    par["pair_flags"] = par["gap"] + n_c
    par["contact_flags"] = par["pair_flags"] + (2 * len(pairs) if events_on else 0)
    bonds = getattr(model, "bonds", None)
    n_b = 0 if bonds is None else len(bonds)
    par["bond_flags"] = par["contact_flags"] + (4 * n_c if events_on else 0)
    con = model.contact
    stick = bool(getattr(con, "has_stick", False)) and n_c > 0
    par["stick_flags"] = par["bond_flags"] + (n_b if events_on else 0)
    n_pars = par["stick_flags"] + (3 * n_c if events_on and stick else 0)
    P = {name: hy.par[i] for name, i in par.items() if name in SCALAR_PARS}

    # ---- variables ----------------------------------------------------------------------
    n3 = 3 * n_free
    n_pos = n3 + (1 if has_rotor else 0)
    names_u = [f"u{a}_{i}" for i in range(n_free) for a in "xyz"]
    names_w = [f"w{a}_{i}" for i in range(n_free) for a in "xyz"]
    u = list(hy.make_vars(*names_u)) if n3 else []
    w = list(hy.make_vars(*names_w)) if n3 else []
    if n3 == 1:  # make_vars returns a bare expression for one name
        u, w = [u], [w]
    thL = omL = None
    if has_rotor:
        thL, omL = hy.make_vars("theta_L", "omega_L")
    works = list(hy.make_vars("W_driven", "D_pair", "D_contact", "D_friction", "D_grip"))
    lams = []
    if n_b:
        lams = hy.make_vars(*[f"lam_{b}" for b in range(n_b)])
        lams = [lams] if n_b == 1 else list(lams)
    xis = []
    if stick:
        from ..core.stick import tangent_basis

        n_stick = float(con.stick_exponent)
        if n_stick != 2 * round(0.5 * n_stick):
            raise ValueError(f"contact.stick_exponent = {n_stick:g}: heyoka runs the elastic-stick law with an even integer "
                             f"exponent only ((|ξ|/y)ⁿ as a product of squares); allowed: 2, 4, 6, 8, …")
        basis = tangent_basis(cts.local_normal)
        xis = hy.make_vars(*[f"zeta{a}_{c}" for c in range(n_c) for a in (1, 2)])
        xis = [xis] if 2 * n_c == 1 else list(xis)
    rhs_xi = []
    sentinel_terms = []

    # drive: θ_R(τ) = θ_a + ω (τ − τ_a); ω in 1/T0
    om = P["omega"]
    thR = P["theta_a"] + om * (hy.time - P["tau_a"])
    cR, sR = hy.cos(thR), hy.sin(thR)
    slot = np.full(lat.n, -1, dtype=np.int64)
    slot[free] = np.arange(n_free)
    is_left = np.zeros(lat.n, bool)
    is_left[gl] = True
    is_right = np.zeros(lat.n, bool)
    is_right[gr] = True

    def position(i):
        """(p, v, const) of particle i: expressions (or floats) in l and l/T0 units."""
        c = coords[i]
        if slot[i] >= 0:
            s = slot[i]
            return [u[3 * s + a] + float(c[a]) if c[a] != 0.0 else u[3 * s + a] for a in range(3)], w[3 * s: 3 * s + 3], "free"
        if is_right[i]:
            py = cR * float(c[1]) - sR * float(c[2])
            pz = sR * float(c[1]) + cR * float(c[2])
            return [float(c[0]), py, pz], [0.0, -om * pz, om * py], "right"
        return [float(c[0]), float(c[1]), float(c[2])], [0.0, 0.0, 0.0], "left"

    def diff(a, b):
        return [x - y for x, y in zip(a, b)]

    force = [[[] for _ in range(3)] for _ in range(lat.n)]  # per particle, per axis: terms
    rate_pair = []
    events = []
    # product order of eq. (3) as the core and the kernels evaluate it: (ξ−1)^p Π(ξ−α_i)
    roots = [float(a) for a in law._all_roots()]

    # ---- slider law (core.slider): each bond's force at its shifted rest length ----------
    bond_of = {}
    rhs_lam = [hy.expression(0.0)] * n_b
    if n_b:
        eta = float(bonds.hardening)
        n_exp = float(bonds.exponent)
        bond_of = {(int(a), int(b_)): i for i, (a, b_) in enumerate(bonds.pairs)}
        xs = float(R * law.s)
        if n_exp != 2 * round(0.5 * n_exp):
            raise ValueError(f"slider slip_exponent = {n_exp:g}: heyoka runs the slider with an even integer "
                             f"exponent only (|e/e_y|ⁿ as a product of squares); allowed: 2, 4, 6, 8, …")
        for dist, ey in zip(bonds.distance, bonds.yield_stretch):
            # the elastic stretch stays within ~e_y of d: the envelope's branch at ξ − λ is fixed
            if abs(dist - xs) < 4.0 * ey:
                raise ValueError(f"slider bonds at l·{dist:.4g} sit within 4 e_y of the envelope start R s = {xs:.4g}: "
                                 f"their force would cross the envelope's switch, not built for heyoka")

    def bond_phi(x, dist):
        """φ(x) of eq. (3) near the lattice distance ``dist`` (the envelope's branch fixed there)."""
        poly = x - roots[0]
        for a in roots[1:]:
            poly = poly * (x - a)
        if dist < float(R * law.s):
            return poly
        D = (x - P["xi_s"]) * P["inv_w"]
        return poly * (1.0 - D * D * (3.0 - 2.0 * D))

    # ---- pairs: paper eq. (3) -------------------------------------------------------------
    for ip, (j, k) in enumerate(pairs):
        pj, vj, kj = position(j)
        pk, vk, kk = position(k)
        # exact integer lattice offsets plus the displacement difference
        d = []
        for a in range(3):
            off = float(coords[j, a] - coords[k, a])
            if kj == "free" and kk == "free":
                t = u[3 * slot[j] + a] - u[3 * slot[k] + a]
                d.append(t + off if off != 0.0 else t)
            else:
                d.append(pj[a] - pk[a])
        r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        xi = hy.sqrt(r2)
        dv = diff(vj, vk)
        dv_terms = [d[a] * dv[a] for a in range(3) if not (isinstance(dv[a], float) and dv[a] == 0.0)]
        xidot = _sum(dv_terms) / xi
        poly = xi - roots[0]
        for a in roots[1:]:
            poly = poly * (xi - a)
        D = (xi - P["xi_s"]) * P["inv_w"]
        b = bond_of.get((int(j), int(k)), -1) if n_b else -1
        slip_force = None
        if b >= 0:
            # F = A0 l² [η φ(ξ) + (1 − η) φ(ξ − λ)]; the slider part is not gated by the cutoff
            # flag (the bond's rest length moves with λ); λ̇ = ξ̇ |e/e_y|ⁿ while ξ̇ e > 0
            lam = lams[b]
            dist, ey = float(bonds.distance[b]), float(bonds.yield_stretch[b])
            e_el = xi - dist - lam
            slip_force = (1.0 - eta) * (P["c_phi"] * bond_phi(xi - lam, dist))
            # |e/e_y|ⁿ as a product of (e/e_y)²: heyoka's pow() recurrence divides by its base,
            # which is 0 at rest (an even integer n is required, checked above)
            q2 = (e_el * e_el) * (1.0 / (ey * ey))
            flow = xidot
            for _ in range(int(round(0.5 * n_exp))):
                flow = flow * q2
            if events_on:
                f_load = hy.par[par["bond_flags"] + b]
                rhs_lam[b] = f_load * flow
                events.append((_hysteretic(f_load, xidot * e_el, "load"), "load", b))
            else:
                rhs_lam[b] = hy.select(hy.gt(xidot * e_el, 0.0), flow, hy.expression(0.0))
            rate_pair.append(slip_force * rhs_lam[b])
        c_pos = P["c_phi"] * eta if b >= 0 else P["c_phi"]
        if events_on:
            f_in = hy.par[par["pair_flags"] + 2 * ip]
            f_env = hy.par[par["pair_flags"] + 2 * ip + 1]
            # STEP(ξ, R s, 1, R, 0): 1 below R s, the cubic on [R s, R] (flag), 0 beyond R (f_in)
            env = 1.0 - f_env * (D * D * (3.0 - 2.0 * D))
            cdamp = P["c_f"] * env if damp_step else P["c_f"]  # f, or f·S: the smooth weight (issue 17)
            F = f_in * (c_pos * (poly * env) + cdamp * xidot)
            rate_pair.append(f_in * (cdamp * (xidot * xidot)))
            events.append((_hysteretic(f_in, R - xi, "inside"), "inside", ip))
            events.append((_hysteretic(f_env, xi - P["xi_s"], "envelope"), "envelope", ip))
        else:
            env = hy.select(hy.lt(xi, P["xi_s"]), hy.expression(1.0), _step_expr(D, 1.0, 0.0))
            inside = hy.lt(xi, R)
            cdamp = P["c_f"] * env if damp_step else P["c_f"]
            F = hy.select(inside, c_pos * (poly * env) + cdamp * xidot, hy.expression(0.0))
            rate_pair.append(hy.select(inside, cdamp * (xidot * xidot), hy.expression(0.0)))
        if slip_force is not None:
            F = F + slip_force
        Fx = F / xi  # F > 0 is attraction: F_j = −F d/ξ, F_k = +F d/ξ
        for a in range(3):
            force[j][a].append(-(Fx * d[a]))
            force[k][a].append(Fx * d[a])

    # ---- grip contacts (DESIGN: Adams IMPACT + regularised Coulomb) -----------------------
    torque = {0: [], 1: []}
    rate_contact, rate_friction = [], []
    if n_c:
        cL, sL = hy.cos(thL), hy.sin(thL)
    for c in range(n_c):
        i = int(cts.particle[c])
        p, v, kind = position(i)
        if kind != "free":
            raise ValueError("grip contacts of glued particles are not modelled")
        grip = int(cts.grip[c])
        ca, sa, omg = (cL, sL, omL) if grip == 0 else (cR, sR, om)
        n = [float(x) for x in cts.local_normal[c]]
        e = [n[0], ca * n[1] - sa * n[2] if (n[1] or n[2]) else 0.0, sa * n[1] + ca * n[2] if (n[1] or n[2]) else 0.0]
        gap = hy.par[par["gap"] + c]
        delta = _sum([e[a] * p[a] for a in range(3) if not (isinstance(e[a], float) and e[a] == 0.0)]) - gap
        g = [0.0, -p[2], p[1]]  # x̂ × p
        vrel = [v[0], v[1] - omg * g[1], v[2] - omg * g[2]]
        ddot = _sum([e[a] * vrel[a] for a in range(3) if not (isinstance(e[a], float) and e[a] == 0.0)])
        vt = [vrel[a] - ddot * e[a] if not (isinstance(e[a], float) and e[a] == 0.0) else vrel[a] for a in range(3)]
        s2 = vt[0] * vt[0] + vt[1] * vt[1] + vt[2] * vt[2]
        Dd = delta * P["inv_d"]
        if events_on:
            fi = par["contact_flags"] + 4 * c
            f_pen, f_push, f_full, f_slip = (hy.par[fi + m] for m in range(4))
            # safe arguments while the particle is off the face: the base 1, slip speed 1
            dsafe = f_pen * delta + (1.0 - f_pen)
            hertz = P["c_k"] * hy.expression(dsafe * dsafe + EPS_DELTA**2) ** (0.5 * P["c_exp"])
            elastic = f_pen * hertz
            stepc = f_full + (1.0 - f_full) * _step_expr(Dd, 0.0, 1.0)
            raw = elastic + P["c_c"] * (stepc * ddot)
            Fn = (f_pen * f_push) * raw
            s_e2 = f_pen * s2 + (1.0 - f_pen) + P["eps_v2"]
            s = hy.sqrt(s_e2)
            # μ STEP(s, 0, 0, v_s, 1) / s = μ (3 s − 2 s²/v_s) / v_s² below v_s, μ / s above
            gs = (1.0 - f_slip) * ((3.0 * s - 2.0 * s_e2 / P["v_s"]) / (P["v_s"] * P["v_s"])) + f_slip / s
            events.append((_hysteretic(f_pen, delta, "pen"), "pen", c))
            # the other three are gated by f_pen: constant 1 while the particle is off the face.
            # raw / (k δ^e) has the sign of raw but no root at δ = 0, where raw itself vanishes
            # with the penetration (raw would fire spurious events at every onset and loss)
            events.append((f_pen * _hysteretic(f_push, raw / hertz, "push") + (1.0 - f_pen), "push", c))
            events.append((f_pen * _hysteretic(f_full, Dd - 1.0, "full") + (1.0 - f_pen), "full", c))
            vs2 = P["v_s"] * P["v_s"]
            if not stick:  # the elastic-stick law has no regularised friction: no slip-speed switch
                events.append((f_pen * _hysteretic(f_slip, (s_e2 - vs2) / vs2, "slip") + (1.0 - f_pen), "slip", c))
            # while a penetrating contact is clipped (raw ≤ 0, Fn = 0) raw enters no equation,
            # so heyoka's step control would not resolve the series of raw / (k δ^e) (singular
            # at δ = 0, where it returns to +1 as the particle leaves) and could step over its
            # root: it drives the sentinel component instead
            sentinel_terms.append((f_pen * (1.0 - f_push)) * (raw / hertz))
        else:
            on = hy.gt(delta, 0.0)
            dsafe = hy.select(on, delta, hy.expression(1.0))
            hertz = P["c_k"] * hy.expression(dsafe * dsafe + EPS_DELTA**2) ** (0.5 * P["c_exp"])
            elastic = hy.select(on, hertz, hy.expression(0.0))
            f_pen = None
            stepc = hy.select(hy.lt(Dd, 1.0), _step_expr(Dd, 0.0, 1.0), hy.expression(1.0))
            raw = elastic + P["c_c"] * (stepc * ddot)
            Fn = hy.select(on, hy.select(hy.gt(raw, 0.0), raw, hy.expression(0.0)), hy.expression(0.0))
            s_e2 = hy.select(on, s2, hy.expression(1.0)) + P["eps_v2"]
            s = hy.sqrt(s_e2)
            gs = hy.select(hy.lt(s, P["v_s"]), (3.0 * s - 2.0 * s_e2 / P["v_s"]) / (P["v_s"] * P["v_s"]), 1.0 / s)
        if stick:
            Fs, rate_xi, diss = _stick_terms(P, vrel, delta, ddot, hertz, xis[2 * c: 2 * c + 2], basis[c], (ca, sa),
                                             n_stick, events, par["stick_flags"] + 3 * c if events_on else None, c,
                                             hy.gt(delta, 2.0 * HYSTERESIS["touch"]))
            rhs_xi += rate_xi
            F = [-(Fn * e[a]) + Fs[a] if not (isinstance(e[a], float) and e[a] == 0.0) else Fs[a] for a in range(3)]
            rate_friction.append(diss)
        else:
            Ft = Fn * (P["mu"] * gs)
            F = [-(Fn * e[a]) - Ft * vt[a] if not (isinstance(e[a], float) and e[a] == 0.0) else -(Ft * vt[a]) for a in range(3)]
            rate_friction.append(Ft * s2)
        for a in range(3):
            force[i][a].append(F[a])
        torque[grip].append(F[1] * p[2] - F[2] * p[1])  # T = −F·(x̂ × p) on the grip
        rate_contact.append((Fn - elastic) * ddot)

    # ---- equations of motion --------------------------------------------------------------
    rhs_u, rhs_w = [], []
    for sl in range(n_free):
        i = int(free[sl])
        for a in range(3):
            rhs_u.append(w[3 * sl + a])
            terms = list(force[i][a])
            if a == 2 and model.gravity:
                terms.append(-P["gravity"])
            rhs_w.append(_sum(terms))
    if has_rotor:
        T_L = _sum(torque[0])
        rhs_thL = omL
        rhs_omL = P["c_J"] * T_L - P["c_kL"] * thL - P["c_dL"] * omL
        T_R = _sum(torque[1])
        power = -(T_R * om)
        rate_grip = P["c_gL"] * (omL * omL)
    else:
        # glued: the drive holds the right layers; its torque is minus their pair-force moment
        moment = []
        for i in gr:
            py, pz = position(int(i))[0][1:]
            Fy, Fz = _sum(force[i][1]), _sum(force[i][2])
            if force[i][1] or force[i][2]:
                moment.append(py * Fz - pz * Fy)
        power = -(_sum(moment) * om)
        rate_grip = hy.expression(0.0)
    rates = [power, _sum(rate_pair), _sum(rate_contact), _sum(rate_friction), rate_grip]

    sys = [(u[m], rhs_u[m]) for m in range(n3)]
    if has_rotor:
        sys.append((thL, rhs_thL))
    sys += [(w[m], rhs_w[m]) for m in range(n3)]
    if has_rotor:
        sys.append((omL, rhs_omL))
    sys += [(works[m], rates[m]) for m in range(5)]
    sys += [(lams[b], rhs_lam[b]) for b in range(n_b)]
    sys += [(xis[m], rhs_xi[m]) for m in range(len(xis))]
    sentinel = bool(sentinel_terms)
    if sentinel:
        # a component no equation reads: it only puts the clipped contacts' raw force into
        # heyoka's error norm (see above); its value is meaningless
        z = hy.make_vars("sentinel")
        # leaky (−z): it stays O(1) and below 1, where heyoka's tolerance is absolute
        sys.append((z, 0.25 * _sum(sentinel_terms) - z))

    # heyoka counts the parameters up to the highest index used: trailing scalars a scene does
    # not use (e.g. the contact constants of a clamped scene in select mode) are not passed
    used = hy.get_params([r for _, r in sys] + [ev for ev, _, _ in events])
    n_used = 1 + max((int(str(p_)[1:]) for p_ in used), default=-1)
    l = float(lat.spacing)
    T0 = time_unit(model)
    E0 = float(masses[0]) * l * l / (T0 * T0)
    return HeyokaSystem(sys=sys, events=events, par=par, n_pars=n_pars, pairs=pairs, switches=switches,
                        n_free=n_free, has_rotor=has_rotor, l=l, T0=T0, E0=E0, coords=coords, free=free,
                        glued_left=gl, glued_right=gr, contacts=cts, R=R, sentinel=sentinel,
                        n_pars_used=n_used, contact_index=contact_index,
                        bond_pairs=np.zeros((0, 2), dtype=np.int64) if not n_b else np.asarray(bonds.pairs, dtype=np.int64),
                        bond_distance=np.zeros(0) if not n_b else np.asarray(bonds.distance, dtype=float),
                        bond_yield=np.zeros(0) if not n_b else np.asarray(bonds.yield_stretch, dtype=float),
                        stick_basis=basis if stick else None)


def parameter_values(model, system: HeyokaSystem, slip_eps: float = 1e-6) -> np.ndarray:
    """``par[]`` of a model: the physical constants of the core objects in the scaled form.

    Drive entries (theta_a, omega, tau_a) and flags are zero; the back end sets them.
    """
    law, con, rot = model.law, model.contact, model.rotor
    l, T0 = system.l, system.T0
    m = float(model.lattice.masses[0])
    out = np.zeros(system.n_pars)
    P = system.par
    R = law.interaction_range
    vals = {
        "c_phi": law.A0 * l * T0 * T0 / m,  # A0 l² φ · T0²/(m l)
        "c_f": law.f * T0 / m,
        "xi_s": R * law.s,
        "inv_w": 1.0 / (R - R * law.s),
        "c_k": con.stiffness * l ** (con.exponent - 1.0) * T0 * T0 / m,
        "c_exp": con.exponent,
        "c_c": con.damping * T0 / m,
        "inv_d": l / con.damping_depth,
        "mu": con.friction,
        "v_s": con.stiction_velocity * T0 / l,
        "eps_v2": (slip_eps * con.stiction_velocity * T0 / l) ** 2,
        "gravity": model.gravity * T0 * T0 / l,
    }
    if system.has_stick:
        # core.stick: y = c δ, c = μ / (κ e) (dimensionless: ξ and δ both in l)
        vals.update(inv_stick_c=1.0 / con.stick().yield_ratio)
    if rot is not None:
        vals.update(c_J=m * l * l / rot.inertia, c_kL=rot.stiffness * T0 * T0 / rot.inertia,
                    c_dL=rot.damping * T0 / rot.inertia, c_gL=rot.damping * T0 / (m * l * l))
    for name, value in vals.items():
        out[P[name]] = float(value)
    cts = system.contacts
    if len(cts.particle):
        # δ = e·p + r − w: per-contact gap (w − r)/l
        out[P["gap"]: P["gap"] + len(cts.particle)] = (np.asarray(cts.offset) - con.radius) / l
    return out
