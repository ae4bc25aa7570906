"""Compiled (numba) kernels that reproduce :meth:`macromol.core.Model.evaluate` to round-off.

One module per job: :mod:`.arrays` (the model flattened, :func:`flatten_model`),
:mod:`.forces` (pair law, slider bonds, grip contacts, :func:`generalized_force`),
:mod:`.jacobian` (the analytic tangent), :mod:`.neighbours` (the Verlet list on a cell
list) and :mod:`.compiled` (:class:`CompiledModel`); this package is their public API (the
names below), the aux layout is :mod:`macromol.backends.layout`'s. Their speed is measured
by :mod:`macromol.benchmarks.kernel_speed`.

Contract
--------
:class:`CompiledModel` flattens a :class:`~macromol.core.Model` once into contiguous arrays
(:class:`ModelArrays`, a namedtuple numba passes as ONE argument) and answers the same
questions as the pure-numpy reference, fast:

* ``forces(q, v, θ_R, ω_R) -> (Q, aux)``: generalised force of paper eq. (2) in the layout of
  the reference (the free particles' xyz, particle-major, then the left rotor angle when the
  grips are sockets) and the aux vector (:data:`AUX_NAMES`, index constants ``AUX_*``, declared in
  ``backends/layout.py``). Fresh arrays each call.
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
    cm.update_neighbours(q, theta_R); cm.jacobian_pattern(q, v, theta_R, omega_R)  # from Python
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

from ..layout import (AUX_CONTACT_TORQUE_LEFT, AUX_CONTACT_TORQUE_RIGHT, AUX_D_CONTACT, AUX_D_FRICTION, AUX_D_GRIP, AUX_D_PAIR,
                      AUX_DRIVE_TORQUE, AUX_DRIVEN_POWER, AUX_KE, AUX_NAMES, AUX_TORQUE, AUX_U_CONTACT, AUX_U_GRAVITY,
                      AUX_U_PAIR, AUX_U_SPRING, N_AUX)
from .arrays import BATCH, KERNEL, ModelArrays, flatten_model
from .compiled import CompiledModel
from .forces import (STICK_MIN_PENETRATION, contact_forces, fill_positions, generalized_force, slider_commit, slider_reset,
                     stick_commit, stick_reset)
from .jacobian import jacobian_csr_data, jacobian_size, jacobian_triplets
from .neighbours import build_neighbours, neighbour_status, refresh_neighbours

__all__ = [
    "AUX_NAMES", "N_AUX", "ModelArrays", "CompiledModel", "flatten_model", "BATCH", "KERNEL",
    "generalized_force", "contact_forces", "jacobian_size", "jacobian_triplets", "jacobian_csr_data", "fill_positions",
    "neighbour_status", "build_neighbours", "refresh_neighbours", "slider_commit", "slider_reset",
    "stick_commit", "stick_reset", "STICK_MIN_PENETRATION",
    "AUX_TORQUE", "AUX_DRIVE_TORQUE", "AUX_CONTACT_TORQUE_LEFT", "AUX_CONTACT_TORQUE_RIGHT",
    "AUX_U_PAIR", "AUX_U_CONTACT", "AUX_U_SPRING", "AUX_U_GRAVITY", "AUX_KE", "AUX_DRIVEN_POWER",
    "AUX_D_PAIR", "AUX_D_CONTACT", "AUX_D_FRICTION", "AUX_D_GRIP",
]
