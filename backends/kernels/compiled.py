"""The Python-level compiled model: :class:`CompiledModel` answers ``Model.evaluate``'s questions fast."""
from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp
from numba import njit

from ..layout import (AUX_CONTACT_TORQUE_LEFT, AUX_CONTACT_TORQUE_RIGHT, AUX_DRIVEN_POWER, AUX_DRIVE_TORQUE,
                      AUX_D_CONTACT, AUX_D_FRICTION, AUX_D_GRIP, AUX_D_PAIR, AUX_KE, AUX_TORQUE, AUX_U_CONTACT,
                      AUX_U_GRAVITY, AUX_U_PAIR, AUX_U_SPRING, N_AUX)
from .arrays import KERNEL, ModelArrays, flatten_model
from .forces import fill_positions, generalized_force, slider_commit, slider_reset, stick_commit, stick_reset
from .jacobian import jacobian_csr_data, jacobian_size, jacobian_triplets
from .neighbours import build_neighbours, neighbour_status

__all__ = ['CompiledModel']


@njit(**KERNEL)
def _checked_force(q, v, theta_R, omega_R, m, pairs, pos_build, limit2, Q_out, aux_out, with_energy):
    """Verlet check, then the force if the list is valid: one Python→numba dispatch instead
    of two (unboxing the ModelArrays tuple costs a few µs per call). Returns the status of
    :func:`neighbour_status`; Q_out and aux_out are filled only for status 0."""
    status = neighbour_status(q, theta_R, m, pos_build, limit2)
    if status == 0:
        generalized_force(q, v, theta_R, omega_R, m, pairs, Q_out, aux_out, with_energy)
    return status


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
