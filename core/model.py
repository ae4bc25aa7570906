"""Model assembly: plain arrays every back end consumes, and the pure-numpy reference.

Contract: :func:`build_model` turns a validated scene into a :class:`Model` (positions,
masses, pair candidates within cutoff + skin, grip contact candidates or glued layers,
parameters, load controller). :meth:`Model.evaluate` is the reference right-hand side of
paper eq. (2) — generalised forces, accelerations, grip torques, energy terms and rates —
with, on request, its analytic sparse Jacobian with respect to positions and velocities.
Generalised coordinates: the free particles' positions (3 per particle, particle-major),
then the left grip's angle when the grips are sockets.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from .contact import ContactParameters, contact_forces
from .forcelaw import ForceLaw, StaircaseLaw, lattice_distances, shear_stiffness_factor, staircase_pairs
from .memory import MATRIX_FREE_ABOVE, STABILITY_BOUND_ABOVE
from .units import SceneError
from .grips import GripContacts, SocketGuard, contact_candidates, glued_layers, saint_venant_stiffness, socket_guard, socket_half_width
from .lattice import Lattice, build_lattice, pair_candidates
from .slider import SliderLaw, SlipBonds, bond_slip_terms, slider_bonds
from .schedule import LoadController, build_segments

__all__ = ["RotorParameters", "Model", "Evaluation", "build_model", "model_warnings", "ENERGY_TERMS", "DISSIPATION_TERMS"]

ENERGY_TERMS = ("kinetic", "pair", "contact", "spring", "gravity")
DISSIPATION_TERMS = ("pair", "contact", "friction", "grip")


@dataclass(frozen=True)
class RotorParameters:
    """Left grip: inertia J [kg·m²] on a torsional spring k [N·m/rad] and damper c [N·m·s/rad] to ground."""

    inertia: float
    stiffness: float
    damping: float


@dataclass
class Evaluation:
    """One evaluation of the reference right-hand side at (q, v, θ_R, ω_R).

    ``force`` generalised forces; ``acceleration`` = force / mass; ``torque`` the curve torque
    (left element, or reaction of the left glued layer); ``drive_torque`` the torque the drive
    applies to the right grip; ``contact_torque`` raw contact torques on (left, right) grips;
    ``energy`` dict of stored energies; ``rates`` dict with ``driven_power`` and the
    dissipation rates (all ≥ 0); ``stiffness`` = ∂force/∂q and ``damping`` = ∂force/∂v as
    CSR matrices when the Jacobian was requested.
    """

    force: np.ndarray
    acceleration: np.ndarray
    torque: float
    drive_torque: float
    contact_torque: tuple
    energy: dict
    rates: dict
    positions: np.ndarray
    stiffness: sp.csr_matrix | None = None
    damping: sp.csr_matrix | None = None
    slip_rate: np.ndarray | None = None
    stick_rate: np.ndarray | None = None  # elastic-stick friction: ξ̇ (M, 2) of the contact candidates
    stick_terms: dict | None = None       # and its per-contact terms (core.stick.stick_forces / stick_jacobian)
    pair_terms: "PairOperator | None" = None  # evaluate(..., pair_jacobian=False): the pair blocks, matrix-free


@dataclass(frozen=True)
class Model:
    """Everything a back end needs, as plain arrays and numbers (SI units).

    Attributes
    ----------
    lattice : Lattice
    law : ForceLaw
    pairs : ndarray (P, 2)
        Pair candidates: all pairs closer than ``cutoff + skin`` at rest.
    skin : float
        Verlet skin [m].
    free : ndarray
        Indices of the particles that are degrees of freedom.
    glued_left, glued_right : ndarray
        Particles moving with the left (fixed) and right (driven) grip, clamped scene only.
    contacts : GripContacts
        (particle, face) contact candidates; empty for glued grips.
    contact : ContactParameters
    rotor : RotorParameters or None
        The left grip rotor (socket grips only).
    gravity : float
        Gravity along -z [m/s²].
    controller : LoadController
    backlash : float
        Free rotation each way [rad].
    saint_venant : float
        Continuum torsional stiffness of the part with the lattice's C44 [N·m/rad].
    corner_particle : int
        The particle of paper Fig. 10 (lower right-hand corner of the right grip).
    initial_rotation : float
        Angle [rad] about x of the bar at t = 0: zero when the schedule starts centred in the
        sockets; ±backlash when it starts in contact (``load.initial_backlash = false``), the
        bar then touching the left socket's faces and the drive at ±2·backlash touching it.
    guard : SocketGuard or None
        Socket grips: checks during a run that the contact candidates still cover every
        particle touching a face (the run loop stops with ``grip-breach`` otherwise).
    bonds : SlipBonds or None
        Slider law only (:mod:`macromol.core.slider`): the bonds that carry a plastic slip λ.
    """

    lattice: Lattice
    law: ForceLaw
    pairs: np.ndarray
    skin: float
    free: np.ndarray
    glued_left: np.ndarray
    glued_right: np.ndarray
    contacts: GripContacts
    contact: ContactParameters
    rotor: RotorParameters | None
    gravity: float
    controller: LoadController
    backlash: float
    saint_venant: float
    corner_particle: int
    scene: object = None
    slot: np.ndarray = field(default=None, repr=False)
    initial_rotation: float = 0.0
    guard: SocketGuard | None = field(default=None, repr=False)
    bonds: SlipBonds | None = field(default=None, repr=False)

    # ---- layout ----------------------------------------------------------------------------
    @property
    def n_free(self) -> int:
        return len(self.free)

    @property
    def ndof(self) -> int:
        return 3 * self.n_free + (1 if self.rotor is not None else 0)

    @property
    def rotor_dof(self) -> int | None:
        return 3 * self.n_free if self.rotor is not None else None

    @property
    def mass_vector(self) -> np.ndarray:
        m = np.repeat(self.lattice.masses[self.free], 3)
        if self.rotor is not None:
            m = np.append(m, self.rotor.inertia)
        return m

    def initial_state(self):
        """(q0, v0): the undeformed lattice at rest, turned by :attr:`initial_rotation`, left grip at zero.

        A rigid rotation leaves every pair distance, hence the equilibrium of eq. (2), unchanged.
        """
        rest = self.lattice.positions[self.free]
        if self.initial_rotation:
            rest = _rotate_x(rest, self.initial_rotation)
        q = rest.ravel().copy()
        if self.rotor is not None:
            q = np.append(q, 0.0)
        return q, np.zeros_like(q)

    def left_angle(self, q) -> float:
        return float(q[self.rotor_dof]) if self.rotor is not None else 0.0

    def positions(self, q, theta_R: float) -> np.ndarray:
        """All particle positions [m] (free ones from q, glued ones from their grips)."""
        pos = self.lattice.positions.copy()
        pos[self.free] = np.asarray(q)[: 3 * self.n_free].reshape(-1, 3)
        if len(self.glued_right):
            pos[self.glued_right] = _rotate_x(self.lattice.positions[self.glued_right], theta_R)
        return pos

    def velocities(self, v, theta_R: float, omega_R: float) -> np.ndarray:
        vel = np.zeros_like(self.lattice.positions)
        vel[self.free] = np.asarray(v)[: 3 * self.n_free].reshape(-1, 3)
        if len(self.glued_right):
            p = _rotate_x(self.lattice.positions[self.glued_right], theta_R)
            vel[self.glued_right] = omega_R * np.stack([np.zeros(len(p)), -p[:, 2], p[:, 1]], axis=1)
        return vel

    @cached_property
    def _staircase_kw(self) -> dict:
        # the staircase law needs to know which pairs are its bonds (rest vector with an x
        # component); the pairs are fixed, so once per model
        if not isinstance(self.law, StaircaseLaw):
            return {}
        return {"plastic": staircase_pairs(self.lattice.positions, self.pairs, self.lattice.spacing)}

    # ---- the reference right-hand side --------------------------------------------------
    @cached_property
    def stick_basis(self):
        """(M, 2, 3) face-plane bases of the contact candidates (core.stick.tangent_basis)."""
        from .stick import tangent_basis

        return tangent_basis(self.contacts.local_normal)

    def evaluate(self, q, v, theta_R: float, omega_R: float, jacobian: bool = False, slip=None,
                 stick=None, pair_jacobian: bool = True) -> Evaluation:
        """Reference right-hand side of paper eq. (2) at one state (pure numpy).

        ``m_j r̈_j = Σ_k F_jk + F_j,left + F_j,right (+ m_j g)`` with F_jk from eq. (3) along
        the line of centres, contact forces from :func:`contact_forces`, and, for socket
        grips, ``J θ̈_L = T_contact,left − k θ_L − c θ̇_L``. With the slider law, ``slip`` is
        the bonds' λ (units of l; zeros when None) and the bonds add
        :func:`~macromol.core.slider.bond_slip_terms` (its dissipation joins the pair's);
        ``Evaluation.slip_rate`` is then λ̇ (the Jacobian is taken at fixed λ). With the
        elastic-stick friction (``contact.friction_law``), ``stick`` is the (M, 2) stick
        displacement ξ of the contact candidates (zeros when None): the tangential force is
        :func:`~macromol.core.stick.stick_forces`' (its energy joins U_contact, its dissipation
        D_friction) and ``Evaluation.stick_rate`` is ξ̇ (the Jacobian is taken at fixed ξ).

        ``pair_jacobian=False`` (with ``jacobian``) leaves the pair blocks out of
        ``ev.stiffness`` and ``ev.damping`` and keeps what they are made of in ``ev.pair_terms``
        instead (a :class:`PairOperator`, which applies them without assembling: at 10⁶
        particles the assembled pair blocks would take ~30 GB).
        """
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        pos = self.positions(q, theta_R)
        vel = self.velocities(v, theta_R, omega_R)
        N = self.lattice.n
        law = self.law
        force = np.zeros((N, 3))
        # pairs — eq. (3): F > 0 pulls j towards k
        j, k = self.pairs[:, 0], self.pairs[:, 1]
        d = pos[j] - pos[k]
        x = np.linalg.norm(d, axis=1)
        u = d / x[:, None]
        w = vel[j] - vel[k]
        xdot = np.einsum("ij,ij->i", u, w)
        inside = x < law.cutoff
        staircase = self._staircase_kw
        Fpos = law.positional_force(x, **staircase)
        fcoef = law.damping_coefficient(x)
        F = Fpos + fcoef * xdot
        fj = -F[:, None] * u
        np.add.at(force, j, fj)
        np.add.at(force, k, -fj)
        energy = {t: 0.0 for t in ENERGY_TERMS}
        rates = {"driven_power": 0.0, **{t: 0.0 for t in DISSIPATION_TERMS}}
        energy["pair"] = float(np.sum(law.potential(x, **staircase)))
        rates["pair"] = float(np.sum(fcoef * xdot**2))
        bond_terms = None
        if self.bonds is not None and len(self.bonds):
            bj, bk = self.bonds.pairs[:, 0], self.bonds.pairs[:, 1]
            bd = pos[bj] - pos[bk]
            bx = np.linalg.norm(bd, axis=1)
            bu = bd / bx[:, None]
            bxdot = np.einsum("ij,ij->i", bu, vel[bj] - vel[bk])
            lam = np.zeros(len(bx)) if slip is None else np.asarray(slip, dtype=float)
            bond_terms = bond_slip_terms(law, bx / law.spacing, bxdot / law.spacing, lam, self.bonds)
            bf = -bond_terms["force"][:, None] * bu
            np.add.at(force, bj, bf)
            np.add.at(force, bk, -bf)
            energy["pair"] += float(np.sum(bond_terms["energy"]))
            rates["pair"] += float(np.sum(bond_terms["dissipation"]))

        theta_L = self.left_angle(q)
        omega_L = float(v[self.rotor_dof]) if self.rotor is not None else 0.0
        contact_torque = [0.0, 0.0]
        ct = None
        stick_terms = None
        if len(self.contacts.particle):
            cp = self.contacts.particle
            grip = self.contacts.grip
            th = np.where(grip == 0, theta_L, theta_R)
            om = np.where(grip == 0, omega_L, omega_R)
            ct = contact_forces(pos[cp], vel[cp], th, om, self.contacts.local_normal, self.contacts.offset,
                                self.contact, jacobian=jacobian)
            if self.contact.has_stick:
                from .stick import stick_forces, stick_jacobian

                xi = np.zeros((len(cp), 2)) if stick is None else np.asarray(stick, dtype=float).reshape(-1, 2)
                args = (pos[cp], vel[cp], th, om, self.contacts.local_normal, self.contacts.offset, self.contact.radius,
                        xi, self.contact.stick())
                stk = (stick_jacobian if jacobian else stick_forces)(*args, basis=self.stick_basis)
                ct["force"] = ct["force"] + stk["force"]
                ct["torque"] = ct["torque"] + stk["torque"]
                ct["energy"] = ct["energy"] + stk["energy"]
                ct["dissipation_friction"] = stk["dissipation"]
                stick_terms = stk
                if jacobian:
                    gg = np.stack([np.zeros(len(cp)), -pos[cp, 2], pos[cp, 1]], axis=1)
                    Fs = stk["force"]
                    ct["dF_dp"] = ct["dF_dp"] + stk["dF_dp"]
                    ct["dF_dtheta"] = ct["dF_dtheta"] + stk["dF_dtheta"]
                    ct["dT_dp"] = (ct["dT_dp"] - np.einsum("mi,mij->mj", gg, stk["dF_dp"])
                                   + np.stack([np.zeros(len(cp)), -Fs[:, 2], Fs[:, 1]], axis=1))
                    ct["dT_dtheta"] = ct["dT_dtheta"] - np.einsum("mi,mi->m", gg, stk["dF_dtheta"])
            np.add.at(force, cp, ct["force"])
            contact_torque = [float(ct["torque"][grip == 0].sum()), float(ct["torque"][grip == 1].sum())]
            energy["contact"] = float(ct["energy"].sum())
            rates["contact"] = float(ct["dissipation_normal"].sum())
            rates["friction"] = float(ct["dissipation_friction"].sum())
        m = self.lattice.masses
        if self.gravity:
            force[:, 2] -= m * self.gravity
            energy["gravity"] = float(np.sum(m[self.free] * self.gravity * pos[self.free, 2]))

        Q = np.zeros(self.ndof)
        Q[: 3 * self.n_free] = force[self.free].ravel()
        if self.rotor is not None:
            r = self.rotor
            element = r.stiffness * theta_L + r.damping * omega_L
            Q[self.rotor_dof] = contact_torque[0] - element
            torque = element
            drive_torque = -contact_torque[1]
            energy["spring"] = 0.5 * r.stiffness * theta_L**2
            energy["kinetic"] += 0.5 * r.inertia * omega_L**2
            rates["grip"] = r.damping * omega_L**2
        else:
            # glued: reaction torques of the glued layers, (p × F)_x summed
            torque = float(np.sum(_moment_x(pos[self.glued_left], force[self.glued_left])))
            drive_torque = -float(np.sum(_moment_x(pos[self.glued_right], force[self.glued_right])))
            contact_torque = [torque, -drive_torque]
        energy["kinetic"] += 0.5 * float(np.sum(m[self.free][:, None] * vel[self.free] ** 2))
        rates["driven_power"] = drive_torque * omega_R
        acc = Q / self.mass_vector
        ev = Evaluation(Q, acc, float(torque), float(drive_torque), tuple(contact_torque), energy, rates, pos)
        if bond_terms is not None:
            ev.slip_rate = bond_terms["rate"]
        if stick_terms is not None:
            ev.stick_rate = stick_terms["rate"]
            ev.stick_terms = stick_terms
        if jacobian:
            kdamp = law.damping_coefficient_derivative(x) * xdot
            ev.stiffness, ev.damping = self._jacobian(x, u, F, w, fcoef, kdamp, inside, ct, omega_L, pairs=pair_jacobian)
            if not pair_jacobian:
                ev.pair_terms = PairOperator(self.slot[j], self.slot[k], x, u, F, w, fcoef,
                                             law.stiffness(x, **self._staircase_kw) + kdamp, self.ndof)
            if bond_terms is not None:
                ev.stiffness = ev.stiffness + self._bond_stiffness(bu, bx, bond_terms)
        return ev

    def _bond_stiffness(self, u, x, terms):
        """The sliders' ∂Q/∂q at fixed λ: blocks ``−[u k uᵀ + ΔF (I − uuᵀ)/x]`` (as a pair without damping)."""
        I3 = np.eye(3)
        Pu = I3[None] - u[:, :, None] * u[:, None, :]
        B = -(terms["stiffness"][:, None, None] * u[:, :, None] * u[:, None, :] + (terms["force"] / x)[:, None, None] * Pu)
        rows, cols, vals = [], [], []
        sj, sk = self.slot[self.bonds.pairs[:, 0]], self.slot[self.bonds.pairs[:, 1]]
        for sa in (sj, sk):
            for sb in (sj, sk):
                sign = 1.0 if sa is sb else -1.0
                ok = (sa >= 0) & (sb >= 0)
                _blocks(rows, cols, vals, sa[ok], sb[ok], sign * B[ok])
        return _csr(rows, cols, vals, (self.ndof, self.ndof))

    def _jacobian(self, x, u, F, w, fcoef, kdamp, inside, ct, omega_L, pairs: bool = True):
        """Analytic ∂Q/∂q and ∂Q/∂v (CSR), assembled from 3×3 pair and contact blocks
        (``pairs=False``: without the pair blocks, see :class:`PairOperator`).

        ``kdamp`` = (dc/dx) ẋ: the damping's share of the bond stiffness (zero for the
        literal weight, which is constant inside the cutoff)."""
        law = self.law
        rows_K, cols_K, vals_K = [], [], []
        rows_C, cols_C, vals_C = [], [], []
        if pairs:
            # pair block ∂F_j/∂r_j = -[u (k uᵀ + f wᵀ(I-uuᵀ)/x) + F (I-uuᵀ)/x]
            kpos = law.stiffness(x, **self._staircase_kw) + kdamp
            Pu = np.eye(3)[None] - u[:, :, None] * u[:, None, :]
            wP = np.einsum("mi,mij->mj", w, Pu) / x[:, None]
            Brr = -(u[:, :, None] * (kpos[:, None] * u + fcoef[:, None] * wP)[:, None, :] + (F / x)[:, None, None] * Pu)
            Bvv = -fcoef[:, None, None] * u[:, :, None] * u[:, None, :]
            sj, sk = self.slot[self.pairs[:, 0]], self.slot[self.pairs[:, 1]]
            for a, sa in (("j", sj), ("k", sk)):
                for b, sb in (("j", sj), ("k", sk)):
                    sign = 1.0 if a == b else -1.0
                    ok = (sa >= 0) & (sb >= 0)
                    _blocks(rows_K, cols_K, vals_K, sa[ok], sb[ok], sign * Brr[ok])
                    _blocks(rows_C, cols_C, vals_C, sa[ok], sb[ok], sign * Bvv[ok])
        if ct is not None:
            cs = self.slot[self.contacts.particle]
            ok = cs >= 0
            _blocks(rows_K, cols_K, vals_K, cs[ok], cs[ok], ct["dF_dp"][ok])
            _blocks(rows_C, cols_C, vals_C, cs[ok], cs[ok], ct["dF_dv"][ok])
            if self.rotor is not None:
                rd = self.rotor_dof
                left = ok & (self.contacts.grip == 0)
                idx = (3 * cs[left][:, None] + np.arange(3)).ravel()
                for rows, cols, vals, dF, dT in ((rows_K, cols_K, vals_K, ct["dF_dtheta"], ct["dT_dp"]),
                                                 (rows_C, cols_C, vals_C, ct["dF_domega"], ct["dT_dv"])):
                    rows.append(idx); cols.append(np.full(len(idx), rd)); vals.append(dF[left].ravel())
                    rows.append(np.full(len(idx), rd)); cols.append(idx); vals.append(dT[left].ravel())
                lg = self.contacts.grip == 0
                rows_K.append([rd]); cols_K.append([rd]); vals_K.append([ct["dT_dtheta"][lg].sum() - self.rotor.stiffness])
                rows_C.append([rd]); cols_C.append([rd]); vals_C.append([ct["dT_domega"][lg].sum() - self.rotor.damping])
        elif self.rotor is not None:
            rd = self.rotor_dof
            rows_K.append([rd]); cols_K.append([rd]); vals_K.append([-self.rotor.stiffness])
            rows_C.append([rd]); cols_C.append([rd]); vals_C.append([-self.rotor.damping])
        shape = (self.ndof, self.ndof)
        K = _csr(rows_K, cols_K, vals_K, shape)
        C = _csr(rows_C, cols_C, vals_C, shape)
        return K, C

    # ---- linear properties at rest ------------------------------------------------------
    def rest_matrices(self, include_contact: bool = True):
        """Stiffness K = -∂Q/∂q and damping C = -∂Q/∂v at rest (CSR).

        With ``include_contact`` every contact candidate is given its linearised contact
        stiffness and damping at the reference penetration along its face normal: the
        explicit step must stay stable once the grips bite.
        """
        q, v = self.initial_state()
        ev = self.evaluate(q, v, self.controller.theta_start, 0.0, jacobian=True)
        return self._with_rest_contacts(-ev.stiffness, -ev.damping, include_contact)

    def rest_operators(self, include_contact: bool = True):
        """K and C of :meth:`rest_matrices` as ``scipy.sparse.linalg.LinearOperator`` s, with
        the pairs applied matrix-free (:class:`PairOperator`): the same matrices, in memory
        O(pairs) vectors instead of 36 assembled entries per pair and matrix."""
        from scipy.sparse.linalg import LinearOperator

        K_rest, C_rest, pairs = self._rest_parts(include_contact)
        n = self.ndof
        K = LinearOperator((n, n), matvec=lambda x: K_rest @ x + pairs.stiffness(x), dtype=float)
        C = LinearOperator((n, n), matvec=lambda x: C_rest @ x + pairs.damping(x), dtype=float)
        return K, C

    def stability_bounds(self, include_contact: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Gershgorin row sums of S K S and S C S at rest (S = M^-½): bounds of their spectra.

        Row i's sums R_K,i = Σ_j |(S K S)_ij| and R_C,i bound every mode x (‖x‖ = 1):
        xᵀ(αSKS + βSCS)x ≤ max_i (α R_K,i + β R_C,i) for α, β ≥ 0 (Gershgorin's circle
        theorem on the combination, and the triangle inequality), so max R_K ≥ λ_max(SKS) —
        a bound, never an underestimate — and each mode's point (ω², c) = (xᵀSKSx, xᵀSCSx) lies
        under the rows' points. One pass over the pairs, O(pairs) memory. Measured against the
        eigenvalue (``tests/test_model.py``, docs/benchmarks.md): max R_K is 1.01–1.15× λ_max from
        16 to 931 particles.

        Returns
        -------
        (R_K, R_C) : ndarrays, shape (ndof,), in 1/s² and 1/s
        """
        K_rest, C_rest, pairs = self._rest_parts(include_contact)
        s = 1.0 / np.sqrt(self.mass_vector)
        rows = []
        for M_rest, damping in ((K_rest, False), (C_rest, True)):
            local = M_rest
            off = np.zeros(self.ndof)
            if pairs is not None and pairs.n_free:
                n = pairs.n_free
                diagonal, off_pairs = pairs.gershgorin_parts(s[0: 3 * n: 3], damping)
                r, c_, vals = [], [], []
                _blocks(r, c_, vals, np.arange(n), np.arange(n), diagonal)
                local = M_rest + _csr(r, c_, vals, M_rest.shape)
                off[: 3 * n] = off_pairs
            rows.append(s * (abs(local) @ s) + s * off)
        return rows[0], rows[1]

    def _rest_parts(self, include_contact: bool):
        """At rest: K and C without the pair blocks (CSR, contacts included as asked) and the
        pair blocks as a :class:`PairOperator` (shared by the matrix-free operators and the bounds)."""
        q, v = self.initial_state()
        ev = self.evaluate(q, v, self.controller.theta_start, 0.0, jacobian=True, pair_jacobian=False)
        K_rest, C_rest = self._with_rest_contacts(-ev.stiffness, -ev.damping, include_contact)
        return K_rest, C_rest, ev.pair_terms

    def _with_rest_contacts(self, K, C, include_contact: bool):
        """K and C (CSR) plus, with ``include_contact``, every facing candidate's linearised contact."""
        if include_contact and len(self.contacts.particle) and self.scene is not None:
            k_lin, c_lin = self.contact_linear
            cs = self.slot[self.contacts.particle]
            # only the faces each particle faces at rest: one particle cannot touch opposite
            # faces (or bottom and clamp) at once, so counting every candidate would double
            # the contact spring along each axis and halve the explicit step for nothing
            ok = (cs >= 0) & self.contacts.facing
            e = self.contacts.local_normal[ok]
            blocks = e[:, :, None] * e[:, None, :]
            if self.contact.has_stick:
                # the stick spring: κ times the normal tangent stiffness along the face (core.stick),
                # so the explicit step sees it (it cannot limit the step more than the normal one)
                blocks = blocks + self.contact.tangential_ratio * (np.eye(3)[None] - blocks)
            r, c_, vk = [], [], []
            _blocks(r, c_, vk, cs[ok], cs[ok], blocks)
            E = _csr(r, c_, vk, K.shape)
            K = K + k_lin * E
            C = C + c_lin * E
        return K.tocsr(), C.tocsr()

    @property
    def contact_linear(self):
        """(k_lin, c_lin): linearised contact stiffness and damping at the reference penetration."""
        c = self.contact
        d_ref = c.damping_depth
        k_lin = c.stiffness * c.exponent * d_ref ** (c.exponent - 1.0)
        return k_lin, c.damping

    def critical_time_step(self, matrix_free: bool | None = None, method: str = "auto") -> dict:
        """Explicit stability limit from the largest eigenvalue of M⁻¹K at rest.

        Returns ``critical_dt`` = 2/ω_max (central difference, undamped), ``omega_max``,
        ``zeta_max`` (modal damping ratio of that mode) and ``critical_dt_damped`` = the
        smallest ``(2/ω)(√(1+ζ²) − ζ)`` over the modes (dense) or over the top mode and the
        left-grip rotor (large models); ``modes_omega`` and ``modes_zeta``, the modes that
        entered it (ω > 0), so a back end can apply its own scheme's damped limit.

        Up to 2 500 DOF a dense eigen-solve; above, ARPACK's Lanczos on the assembled sparse
        matrices or, above :data:`~macromol.core.memory.MATRIX_FREE_ABOVE` particles (or with ``matrix_free=True``),
        on :meth:`rest_operators` (the same λ to 1e-10; ~7× slower per product in numpy, but
        ~6 kB per particle instead of ~57 kB: 10⁶ particles fit in this machine's 24 GB).

        ``method``: ``"eigen"`` (the above), ``"bound"`` (Gershgorin bounds of K and C,
        :meth:`stability_bounds`: a step 0.93–0.99× the eigenvalue's undamped, 0.58–0.98× damped, on the stable
        side, in one pass over the pairs) or ``"auto"``: the bound above
        :data:`~macromol.core.memory.STABILITY_BOUND_ABOVE` particles, where Lanczos needs
        more products as the top of the spectrum crowds (232 on 9 675 particles, 621 on
        105 633: 94 s) and would take most of an hour at 10⁶. ``method`` in the result says
        which one gave it: ``dense``, ``lanczos``, ``lanczos-matrix-free`` or ``gershgorin``.
        """
        if method not in ("auto", "eigen", "bound"):
            raise ValueError(f"critical_time_step: method = {method!r} is not known; allowed: 'auto', 'eigen', 'bound'")
        if method == "bound" or (method == "auto" and self.lattice.n > STABILITY_BOUND_ABOVE):
            return self._critical_time_step_bound()
        if matrix_free is None:
            matrix_free = self.lattice.n > MATRIX_FREE_ABOVE
        m = self.mass_vector
        s = 1.0 / np.sqrt(m)
        if self.ndof <= 2500 and not matrix_free:
            K, C = self.rest_matrices()
            Kt = sp.diags(s) @ K @ sp.diags(s)
            Ct = sp.diags(s) @ C @ sp.diags(s)
            lam, vec = np.linalg.eigh(Kt.toarray())
            lam = np.maximum(lam, 0.0)
            omega = np.sqrt(lam)
            zeta = np.einsum("ij,ij->j", vec, Ct.toarray() @ vec) / (2.0 * np.where(omega > 0, omega, np.inf))
            i = int(np.argmax(omega))
            with np.errstate(divide="ignore"):
                dts = np.where(omega > 0, 2.0 / omega * (np.sqrt(1 + zeta**2) - zeta), np.inf)
            pos = omega > 0
            return {"critical_dt": 2.0 / omega[i], "omega_max": float(omega[i]), "zeta_max": float(zeta[i]),
                    "critical_dt_damped": float(dts.min()), "modes_omega": omega[pos], "modes_zeta": zeta[pos],
                    "method": "dense"}
        from scipy.sparse.linalg import LinearOperator, eigsh

        # large models: Lanczos (ARPACK) on M^-1/2 K M^-1/2, assembled or applied matrix-free
        # (the assembled pair blocks take ~57 kB per particle, 58 GB at 10⁶; rest_operators)
        K, C = self.rest_operators() if matrix_free else self.rest_matrices()
        Kt = LinearOperator(K.shape, matvec=lambda x: s * (K @ (s * x)), dtype=float)
        # tol 1e-10 (relative, on λ): ~330 products instead of ~520 at machine precision on
        # 61x21x21, the same λ to 14 digits there
        lam, vec = eigsh(Kt, k=1, which="LA", tol=1e-10)
        omega = float(np.sqrt(lam[0]))
        x = vec[:, 0]
        zeta = float(x @ (s * (C @ (s * x)))) / (2 * omega)
        return self._top_and_rotor(omega, zeta, "lanczos-matrix-free" if matrix_free else "lanczos")

    def _critical_time_step_bound(self) -> dict:
        """:meth:`critical_time_step` from the Gershgorin rows (``method="bound"``).

        Undamped: ω_max ≤ √(max R_K). Damped: central difference with the lagged damping
        velocity is stable for a mode (ω², c) iff h²ω²/4 + h c/2 ≤ 1 — linear in (ω², c) — so
        with :meth:`stability_bounds` every mode is stable at the smallest of the rows' limits
        (√(R_C² + 4R_K) − R_C)/R_K, i.e. (2/ω)(√(1+ζ²) − ζ) at ω = √R_K, ζ = R_C/(2ω). The
        rows returned as ``modes_omega``/``modes_zeta`` are the ones no other row exceeds in
        both R_K and R_C; a scheme whose stable set in the (ω², c) plane is convex (the
        explicit back end's tables: ``tests/test_model.py``) is stable at their smallest limit.
        """
        r_k, r_c = self.stability_bounds()
        order = np.lexsort((-r_c, -r_k))  # R_K falling, ties by R_C falling
        r_k, r_c = r_k[order], r_c[order]
        best_c = np.maximum.accumulate(r_c)
        front = np.ones(len(r_k), bool)
        front[1:] = r_c[1:] > best_c[:-1]  # exceeds every row of larger R_K in R_C
        front &= r_k > 0
        w = np.sqrt(r_k[front])
        z = r_c[front] / (2.0 * w)
        out = self._top_and_rotor(float(w[0]), float(z[0]), "gershgorin")
        dts = 2.0 / w * (np.sqrt(1 + z**2) - z)
        out["critical_dt_damped"] = float(min(out["critical_dt_damped"], dts.min()))
        out["modes_omega"] = np.concatenate([w, out["modes_omega"][1:]])
        out["modes_zeta"] = np.concatenate([z, out["modes_zeta"][1:]])
        return out

    def _top_and_rotor(self, omega: float, zeta: float, method: str) -> dict:
        """The result of :meth:`critical_time_step` from its top mode (ω, ζ) and the left-grip rotor."""
        dt = 2.0 / omega * (np.sqrt(1 + zeta**2) - zeta)
        modes = [(omega, zeta)]
        if self.rotor is not None:
            r = self.rotor
            wr = np.sqrt(r.stiffness / r.inertia)
            zr = r.damping / (2 * np.sqrt(r.stiffness * r.inertia))
            dt = min(dt, 2.0 / wr * (np.sqrt(1 + zr**2) - zr))
            modes.append((wr, zr))
        return {"critical_dt": 2.0 / omega, "omega_max": omega, "zeta_max": zeta, "critical_dt_damped": float(dt),
                "modes_omega": np.array([w for w, _ in modes]), "modes_zeta": np.array([z for _, z in modes]),
                "method": method}

    def interacting_pairs_at_rest(self) -> int:
        """Pairs closer than the cutoff in the undeformed lattice."""
        p = self.lattice.positions
        x = np.linalg.norm(p[self.pairs[:, 0]] - p[self.pairs[:, 1]], axis=1)
        return int(np.sum(x < self.law.cutoff * (1 - 1e-12)))


def model_warnings(model) -> list[str]:
    """What the model is known to do badly, said before it runs (``show`` and ``run``, issue 16).

    Parameters
    ----------
    model : Model

    Returns
    -------
    list of str
        One line each, naming the scene key, its value and what is safe. Warnings, not errors:
        these models are legitimate experiments (the verification suite's stability and
        extremes checks build odd p on purpose).
    """
    out = []
    law = model.law
    if law.nearest_bond_attracts_in_compression:
        # measured on the reversed scene, 16: p = 1 diverged at t = 2.1 s, p = 3 completed:
        # "can", not "will"
        out.append(f"material.p = {law.p} is odd: the nearest-neighbour bond of eq. (3) attracts when compressed "
                   f"(φ ~ (ξ−1)^{law.p + 1} keeps one sign across l), so it is unstable in compression and a run can "
                   f"collapse and diverge (reversed, 16: p = 1 diverged at t = 2.1 s, p = 3 completed); allowed for a "
                   f"stable bond: an even p (0, the default, or 2)")
    return out


def _rotate_x(p, theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([p[:, 0], c * p[:, 1] - s * p[:, 2], s * p[:, 1] + c * p[:, 2]], axis=1)


def _moment_x(p, F):
    return p[:, 1] * F[:, 2] - p[:, 2] * F[:, 1]


class PairOperator:
    """The pair blocks of ``−∂Q/∂q`` and ``−∂Q/∂v`` applied to a vector, never assembled.

    Per pair (slots ``sj``, ``sk``; −1 for a glued particle, whose rows and columns are not
    DOFs) the stiffness block is ``A = u (k uᵀ + f wᵀ(I − uuᵀ)/x) + (F/x)(I − uuᵀ)`` and the
    damping block ``f uuᵀ`` (:meth:`Model._jacobian`'s ``−Brr`` and ``−Bvv``); with
    ``d = y_j − y_k``, ``A d = (k − F/x)(u·d) u + (F/x) d + (f/x)(w⊥·d) u`` goes to j and
    ``−A d`` to k. Memory: ~12 floats and 2 slots per pair (the assembled pair blocks of K
    and C: 72 entries of 24 bytes per pair). Components are kept as separate 1-D arrays:
    numpy's gathers and sums are 2–3× faster on them than on (P, 3) rows.
    """

    def __init__(self, sj, sk, x, u, F, w, fcoef, kpos, ndof):
        sj, sk = np.asarray(sj), np.asarray(sk)
        keep = (sj >= 0) | (sk >= 0)
        self.n_free = int(ndof) // 3
        self.ndof = int(ndof)
        # a glued particle's slot → n_free: a zero entry when gathering, a dropped bin when scattering
        self.sj = np.where(sj[keep] >= 0, sj[keep], self.n_free)
        self.sk = np.where(sk[keep] >= 0, sk[keep], self.n_free)
        u = np.asarray(u)[keep]
        self.u = [np.ascontiguousarray(u[:, a]) for a in range(3)]
        F_x = (np.asarray(F) / x)[keep]
        self.F_x = F_x
        self.radial = np.asarray(kpos)[keep] - F_x  # k − F/x
        w = np.asarray(w)[keep]
        wperp = w - np.einsum("mi,mi->m", w, u)[:, None] * u
        fw = (np.asarray(fcoef)[keep] / x[keep])[:, None] * wperp
        # at rest w = 0: the velocity term is left out, not multiplied by zeros
        self.fw = [np.ascontiguousarray(fw[:, a]) for a in range(3)] if np.any(fw) else None
        self.f = np.asarray(fcoef)[keep]

    def _gather(self, y):
        """The components of d = y_j − y_k per pair (a glued particle's part is zero)."""
        y = np.asarray(y, dtype=float)
        out = []
        for a in range(3):
            Y = np.zeros(self.n_free + 1)
            Y[: self.n_free] = y[a: 3 * self.n_free: 3]
            out.append(np.take(Y, self.sj) - np.take(Y, self.sk))
        return out

    def _scatter(self, b):
        """Σ over pairs: +b at j, −b at k (a vector of ndof; glued particles and the rotor get 0)."""
        out = np.zeros(self.ndof)
        n = self.n_free
        for a in range(3):
            out[a: 3 * n: 3] = (np.bincount(self.sj, weights=b[a], minlength=n + 1)
                                - np.bincount(self.sk, weights=b[a], minlength=n + 1))[:n]
        return out

    def _dot(self, v, d):
        return v[0] * d[0] + v[1] * d[1] + v[2] * d[2]

    def stiffness(self, y) -> np.ndarray:
        """(pair part of K) @ y."""
        d = self._gather(y)
        c = self.radial * self._dot(self.u, d)
        if self.fw is not None:
            c += self._dot(self.fw, d)
        return self._scatter([c * self.u[a] + self.F_x * d[a] for a in range(3)])

    def damping(self, y) -> np.ndarray:
        """(pair part of C) @ y."""
        d = self._gather(y)
        c = self.f * self._dot(self.u, d)
        return self._scatter([c * self.u[a] for a in range(3)])

    def gershgorin_parts(self, s_particle, damping: bool = False):
        """The pair blocks' share of the Gershgorin row sums of ``S K S`` (or ``S C S``), S = M^-1/2.

        Parameters
        ----------
        s_particle : ndarray, shape (n_free,)
            1/√m per free particle.
        damping : bool
            C's blocks ``f uuᵀ`` instead of K's ``A``.

        Returns
        -------
        diagonal : ndarray, shape (n_free, 3, 3)
            Σ of the blocks A over each particle's pairs (K_ii's pair part, signed: the caller
            adds the non-pair part before taking absolute values).
        off_diagonal : ndarray, shape (3 n_free,)
            Σ over each row's off-diagonal pair blocks of |A_ab| · s of the column (the other
            particle's; a glued one has no column).
        """
        n = self.n_free
        s_ext = np.append(np.asarray(s_particle, dtype=float), 0.0)  # a glued particle's column is not a DOF
        s_j, s_k = s_ext[self.sj], s_ext[self.sk]
        diagonal = np.zeros((n, 3, 3))
        off = np.zeros(3 * n)
        for a in range(3):
            row_abs = np.zeros(len(self.sj))
            for b in range(3):
                if damping:
                    A_ab = self.f * self.u[a] * self.u[b]
                else:
                    A_ab = self.radial * self.u[a] * self.u[b]
                    if a == b:
                        A_ab = A_ab + self.F_x
                    if self.fw is not None:
                        A_ab = A_ab + self.u[a] * self.fw[b]
                diagonal[:, a, b] = (np.bincount(self.sj, weights=A_ab, minlength=n + 1)
                                     + np.bincount(self.sk, weights=A_ab, minlength=n + 1))[:n]
                row_abs += np.abs(A_ab)
            # row (j, a) sees −A at column k and row (k, a) −A at column j
            off[a::3] = (np.bincount(self.sj, weights=row_abs * s_k, minlength=n + 1)
                         + np.bincount(self.sk, weights=row_abs * s_j, minlength=n + 1))[:n]
        return diagonal, off


def _blocks(rows, cols, vals, si, sj, B):
    """Append 3×3 blocks B[m] at (slot si[m], slot sj[m])."""
    if len(si) == 0:
        return
    a = np.arange(3)
    r = 3 * si[:, None, None] + a[None, :, None]
    c = 3 * sj[:, None, None] + a[None, None, :]
    rows.append(np.broadcast_to(r, B.shape).ravel())
    cols.append(np.broadcast_to(c, B.shape).ravel())
    vals.append(np.asarray(B).ravel())


def _csr(rows, cols, vals, shape):
    if not rows:
        return sp.csr_matrix(shape)
    return sp.coo_matrix((np.concatenate([np.asarray(v, float) for v in vals]),
                          (np.concatenate([np.asarray(r) for r in rows]), np.concatenate([np.asarray(c) for c in cols]))),
                         shape=shape).tocsr()


def force_law(material, spacing: float, A0: float) -> ForceLaw:
    """The pair law a scene's ``[material]`` asks for: the paper's eq. (3), or a variant that yields."""
    common = dict(spacing=spacing, A0=A0, eta0=material.eta0, p=material.p, s=material.s,
                  interaction_range=material.interaction_range, damping_envelope=material.damping_envelope)
    # law → (class, its own scene keys: (field, key named in the error))
    yielding = {
        "slider": (SliderLaw, (("yield_shear", "yield_shear_MPa"), ("hardening", "hardening"), ("slip_exponent", "slip_exponent"))),
        "staircase": (StaircaseLaw, (("yield_shear", "yield_shear_MPa"), ("tooth_drop", "tooth_drop"), ("hardening", "hardening"))),
    }
    if material.law not in yielding:
        return ForceLaw(**common)
    cls, keys = yielding[material.law]
    try:
        return cls(**common, **{f: getattr(material, f) for f, _ in keys})
    except ValueError as err:
        raise SceneError(f"{' / '.join('material.' + k for _, k in keys)}: {err}") from None


def build_model(scene, lattice: str | tuple | None = None) -> Model:
    """Assemble the :class:`Model` of a validated scene (DESIGN §2 decisions applied here).

    ``lattice`` (a preset name, "NXxNYxNZ" or a shape tuple) overrides the scene's.
    """
    from .scene import parse_lattice

    spec = scene.specimen
    if lattice is not None:
        shape = tuple(lattice) if not isinstance(lattice, str) else parse_lattice(lattice, spec.length, spec.width)
        scene = scene.replace(lattice=shape)  # re-validates (grip depth against nx, ...)
    from .memory import check_memory

    check_memory(scene)  # before the first large array: a one-line refusal, not a MemoryError
    lat = build_lattice(scene.lattice, spec.length, spec.width, spec.density)
    mat = scene.material
    A0 = mat.A0 if mat.A0 is not None else mat.shear_modulus / shear_stiffness_factor(mat.interaction_range, mat.p, mat.s)
    law = force_law(mat, lat.spacing, A0)
    skin = scene.numerics.pair_skin * lat.spacing
    pairs = pair_candidates(lat.positions, law.cutoff + skin)
    C44 = law.elastic_constants()["C44"]
    K_sv = saint_venant_stiffness(C44, spec.width, spec.length)
    mass = float(lat.masses[0])

    grips = scene.grips
    depth = grips.depth_layers
    glued = grips.kind == "glued"
    # contact constants: linearised stiffness at the reference penetration = ratio × stiffest bond;
    # damping = ratio × critical damping of one particle on that spring (Adams' guidance)
    cs = scene.contact
    k_bond = float(np.max(law.stiffness(lattice_distances(law.interaction_range) * lat.spacing)))
    d_ref = cs.reference_penetration * lat.spacing
    k_lin = cs.stiffness_ratio * k_bond
    k_c = k_lin / (cs.exponent * d_ref ** (cs.exponent - 1.0))
    c_c = cs.damping_ratio * 2.0 * np.sqrt(k_lin * mass)
    contact = ContactParameters(k_c, cs.exponent, c_c, d_ref, cs.friction, cs.stiction_velocity, cs.radius,
                                cs.friction_law, cs.tangential_stiffness_ratio, cs.stick_exponent)
    if contact.has_stick:
        contact.stick()  # its own checks (e > 1), with the key names

    if glued:
        gl, gr = glued_layers(lat, depth)
        free = np.setdiff1d(np.arange(lat.n), np.concatenate([gl, gr]))
        empty = np.zeros(0)
        contacts = GripContacts(empty.astype(np.int64), empty.astype(np.int64), np.zeros((0, 3)), empty, empty.astype(str))
        rotor = None
        guard = None
    else:
        gl = gr = np.zeros(0, dtype=np.int64)
        free = np.arange(lat.n)
        clearance = socket_half_width(spec.width / 2, grips.backlash, cs.radius) - spec.width / 2 - cs.radius
        gap = grips.axial_gap if grips.axial_gap is not None else clearance
        contacts = contact_candidates(lat, depth, grips.backlash, cs.radius, gap)
        guard = socket_guard(lat, depth, grips.backlash, cs.radius, gap)
        k_g = grips.left_stiffness_ratio * K_sv
        J = grips.left_inertia
        rotor = RotorParameters(J, k_g, grips.left_damping_ratio * 2.0 * np.sqrt(k_g * J))
    slot = np.full(lat.n, -1, dtype=np.int64)
    slot[free] = np.arange(len(free))

    load = scene.load
    segments = build_segments(load.schedule, load.angles, load.initial_backlash, load.unload, glued)
    rate = load.rate * load.time_scale
    # the torque of a 0.001° elastic twist of the part: K_sv comes from the lattice's own C44
    # (the scene's A0 when given), so both thresholds follow the material
    torque_unit = K_sv * np.radians(1e-3)
    theta_start = bar_start = 0.0
    if not glued and not load.initial_backlash:
        # start in contact with both grips: the free play is 2·backlash (the bar turns ±backlash
        # in each socket), so the bar starts turned by one backlash against the left socket's
        # faces and the drive by two against the bar; torsion then counts from contact, as
        # after mode 1 of the reversed schedule (issue 16: starting the drive at one backlash
        # left the other inside the first torsion mode's angle)
        bar_start = segments[0].direction * grips.backlash
        theta_start = 2.0 * bar_start
    controller = LoadController(
        segments=segments,
        rate=rate,
        control_interval=load.control_angle / rate,
        contact_torque=load.contact_torque if load.contact_torque is not None else torque_unit,
        zero_torque=load.zero_torque if load.zero_torque is not None else torque_unit,
        theta_start=theta_start,
    )
    nx, ny, nz = lat.shape
    corner = lat.index(nx - 1, ny - 1, 0)  # right grip, y = +h ("right-hand"), z = -h ("lower")
    return Model(lat, law, pairs, skin, free, gl, gr, contacts, contact, rotor,
                 scene.environment.gravity, controller, grips.backlash, K_sv, int(corner), scene, slot,
                 float(bar_start), guard, slider_bonds(law, lat.positions, lat.spacing))
