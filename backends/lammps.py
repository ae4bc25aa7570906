"""LAMMPS back end (``lammps``): the same model advanced by LAMMPS between control instants.

Contract
--------
The scene's lattice becomes LAMMPS atoms (``units si``, one atom type, ids = particle index + 1),
the core's pair law of paper eq. (3) a ``pair_style table spline`` of 65536 points written from
the law itself (force from eq. 3, energy from its exact potential; LAMMPS' spline between the
nodes differs from the law by ≤ 1e-14 of the force scale, measured with ``pair_write``; an
analytic ``pair_style lepton`` energy expression of the same piecewise polynomial was tried and
took 70 µs per pair and step, ~100× the table), and the pair damping ``f ẋ``
along the line of centres LAMMPS' granular normal damping (``pair_style gran/hooke`` with
``kn = 0``, no tangential force): ``−m_eff γn ẋ r̂`` while two spheres of diameter ``R l``
overlap, i.e. inside the cutoff — the scene's "literal" weight — with ``γn = f / m_eff``,
overlaid on it (``pair_style hybrid/overlay``). The grips of the clamped scene are rigid end
layers: the left layers are not integrated (held at rest), the right ones turn with ``fix move
rotate`` at the drive rate; the curve torque is the reaction ``Σ (p × F)_x`` of the held layers,
the drive torque minus that of the driven ones, as in the core (``Model.evaluate``).

Integration: LAMMPS' velocity Verlet (``fix nve``) on the free particles. Its pair damping sees
the half-step velocity ``v_{n+1/2} = (x_{n+1} − x_n)/h``: the scheme is central difference with
the lagged damping velocity, i.e. ``numba-explicit`` with ``rho_b = 1`` and
``damping_velocity = "lagged"``, and the default step is ``safety`` × that scheme's damped
critical step (:func:`macromol.backends.numba_explicit.damped_stability_limit`, the same rule).
The step is uniform between two control instants and lands on each exactly (h ≤ dt).

The load controller of the core decides the modes at its control instants; LAMMPS advances
between them (``run N pre no post no``; ``pre yes`` only where the step or the drive rate
changes, since ``fix move`` must then be defined anew). Torques, energies and the work
integrals are read back at each control instant.

Work integrals (the energy ledger, trapezoidal per step as in ``numba-explicit``): the driven
power ``T_drive ω`` from the forces on the driven layers, and the pair dissipation rate
``−Σ_i F^D_i · v_i`` with ``F^D_i = f_i − F^C_i`` the damping force on atom i: ``F^C`` comes
from ``compute force/tally`` (LAMMPS' TALLY package), which sees only the pair styles that
tally a scalar pair force — the table; gran/hooke tallies per component and is not
seen (checked against ``numba-explicit``'s ledger in tests/test_lammps.py). Each step's rates
enter a ``fix ave/time ... ave running`` sum, so nothing is sampled in Python per step.

Parallel runs: option ``ranks=K`` starts K MPI ranks of a worker (``mpiexec -n K python -m
macromol.backends.lammps --worker ADDRESS``; ``MACROMOL_MPIEXEC`` names another launcher) that
this process drives over a local UNIX socket; rank 0 answers. Every LAMMPS call the back end makes goes through :class:`_Engine`, in-process for
``ranks=1``.

Loading: the ``lammps`` wheel links ``libmpi.so.12`` without carrying it; the ``mpich`` wheel
installs it under the environment's ``lib/``. :func:`load_lammps` loads that library with
``RTLD_GLOBAL`` before LAMMPS itself, so no system package is needed; a cluster's own LAMMPS
(its ``python`` module on ``PYTHONPATH``, its ``liblammps.so`` and MPI on ``LD_LIBRARY_PATH``)
is used as it is when ``MACROMOL_LAMMPS_MPI=system`` (docs/lammps.md).

Socket scene (``grips.kind = 'socket'``, issue 19): every particle is integrated by ``fix nve``;
the two sockets' faces, their contact law and the left grip's rotor are a ``fix external
pf/callback`` of this process (:func:`_socket_contact`), called at every step's force stage. It
computes the normal force with the core's own compiled kernel (``kernels.contact_forces``, the
one numba-hht steps with: Adams IMPACT, exact), the regularised Coulomb friction implicitly on the
slip (as ``numba-explicit``: in stick the law is a damper no explicit step carries), and advances
the rotor ``J θ̈ = T_contact,left − k θ − c θ̇`` by the same velocity Verlet in the same step (no
splitting); the right grip's faces turn with ``θ_R(t)`` of the step. LAMMPS' granular walls
(``fix wall/gran/region``) cannot express this law (docs/lammps.md, "The socket scene"). One rank only.

What the back end refuses at ``prepare()``, one line each (:func:`unsupported`): any law but the
paper's (staircase, slider), the "step" damping weight, gravity, the elastic-stick friction, and
``ranks > 1`` with socket grips.
"""
from __future__ import annotations

import ctypes
import math
import os
import sys

import numpy as np
from numba import njit

from .base import Backend, BackendError, Capabilities, Divergence, Ladder, Option, Status, register
from .kernels import (AUX_CONTACT_TORQUE_LEFT, AUX_CONTACT_TORQUE_RIGHT, AUX_D_CONTACT, AUX_D_FRICTION, AUX_U_CONTACT,
                      N_AUX, contact_forces)
from .layout import AUX
from .numba_explicit import implicit_friction, pressed_contact

import importlib.util

if importlib.util.find_spec("lammps") is None:
    # registered only with the extra (OPTIONAL_BACKENDS: get_backend then says what to install)
    raise ModuleNotFoundError("No module named 'lammps': pip install \"macromol[lammps]\"", name="lammps")

__all__ = ["LammpsBackend", "load_lammps", "unsupported", "write_pair_table", "TABLE_POINTS", "mpi_library", "mpiexec_path", "MPIEngine"]

#: ids of the LAMMPS computes, fixes and variables (prefixed: a user's own input cannot clash)
_RUN_FIX, _INST_FIX = "mm_run", "mm_inst"
#: the values the run-sum and the last-step fixes hold, in this order (1-based in LAMMPS)
_RUN_VALUES = ("v_mm_pw", "v_mm_pd")       # h·driven power, h·pair dissipation rate
_INST_VALUES = ("v_mm_pw", "v_mm_pd", "c_mm_pe", "c_mm_ke", "c_mm_tl", "c_mm_tr")


def mpi_library() -> str | None:
    """Path of the ``libmpi.so.12`` the ``mpich`` wheel installed, or None without it."""
    import importlib.metadata as md

    try:
        dist = md.distribution("mpich")
    except md.PackageNotFoundError:
        return None
    for f in dist.files or ():
        if str(f).endswith("libmpi.so.12"):
            path = str(dist.locate_file(f))
            if os.path.exists(path):
                return path
    candidate = os.path.join(sys.prefix, "lib", "libmpi.so.12")
    return candidate if os.path.exists(candidate) else None


def mpiexec_path() -> str | None:
    """The ``mpiexec`` of this environment (the mpich wheel's), else the one on PATH."""
    import shutil

    here = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    return here if os.path.exists(here) else shutil.which("mpiexec")


_LOADED = {}


def load_lammps():
    """Import the ``lammps`` Python module with its MPI library loaded first.

    The PyPI ``lammps`` wheel links ``libmpi.so.12`` and does not carry it; the ``mpich`` wheel
    installs it under ``sys.prefix/lib``, which the dynamic loader does not search. Loading it
    with ``RTLD_GLOBAL`` before ``liblammps.so`` resolves the symbols with no system package.
    ``MACROMOL_LAMMPS_MPI`` overrides: a path to another ``libmpi``, or ``system`` to load
    nothing (a cluster's LAMMPS finds its own MPI through ``LD_LIBRARY_PATH``).

    Raises
    ------
    ModuleNotFoundError
        Without the ``lammps`` module (``exc.name == "lammps"``, what the registry skips).
    """
    if "module" in _LOADED:
        return _LOADED["module"]
    choice = os.environ.get("MACROMOL_LAMMPS_MPI", "").strip()
    path = None if choice == "system" else (choice or mpi_library())
    if path:
        try:
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
        except OSError as exc:
            raise BackendError(f"MACROMOL_LAMMPS_MPI = {path!r} could not be loaded ({exc}); allowed: the path "
                               f"of a libmpi.so.12, or 'system'") from None
    import lammps  # noqa: F401  (ModuleNotFoundError when the extra is not installed)

    _LOADED["module"] = lammps
    return lammps


def unsupported(model) -> str | None:
    """Why the LAMMPS back end cannot run ``model`` as the core states it (one line), or None.

    Parameters
    ----------
    model : macromol.core.Model
    """
    from ..core.forcelaw import ForceLaw

    scene = model.scene
    socket = model.rotor is not None or len(model.contacts.particle)
    if socket and model.contact.friction_law != "regularised":
        # the elastic-stick law's ξ history per contact is not in the callback (_socket_contact)
        return (f"contact.friction_law = {model.contact.friction_law!r} is not modelled by the lammps back end; "
                f"allowed: contact.friction_law = 'regularised'")
    if type(model.law) is not ForceLaw:
        # the laws that yield (staircase, slider, …) act on some pairs only, or carry a state of
        # their own: neither is one LAMMPS pair style of the distance
        name = getattr(getattr(scene, "material", None), "law", type(model.law).__name__)
        return (f"material.law = {name!r} is not expressible as one LAMMPS pair style (it acts on some pairs only, "
                f"or carries a plastic state); allowed: material.law = 'paper'")
    if model.law.damping_envelope != "literal":
        return (f"material.damping_envelope = {model.law.damping_envelope!r}: the LAMMPS damping weight is "
                f"(1 - r/rc)^ws, which the STEP weight is not; allowed: 'literal'")
    if model.gravity:
        return (f"environment.gravity_m_s2 = {model.gravity:g} is not modelled by the lammps back end; allowed: 0")
    if scene is not None and not socket and len(model.glued_left) == 0:
        return "the clamped scene needs glued end layers (grips.depth_layers ≥ 1)"
    return None


#: points of the pair table (uniform in r², LAMMPS' own spacing, so its nodes are the file's) and
#: its inner end in units of l: ``pair_style table spline`` then reproduces the core's force to
#: 1e-14 and its energy to 5e-16 of their scales (measured with ``pair_write``, tests/test_lammps.py)
TABLE_POINTS = 65536
TABLE_INNER = 0.4


def write_pair_table(law, path, points: int = TABLE_POINTS, inner: float = TABLE_INNER, keyword: str = "MM_LAW") -> None:
    """Write the core's pair law (paper eq. 3) as a LAMMPS ``pair_style table`` file.

    Energy ``E(r) = A0 l³ u(r/l)`` (the law's exact potential, :meth:`ForceLaw.potential`) and
    force ``−A0 l² φ(r/l)`` (LAMMPS counts repulsion positive; eq. 3 attraction), at ``points``
    distances uniform in r² from ``inner·l`` to the cutoff ``R l`` (``RSQ``): the spacing of
    LAMMPS' internal table, so its nodes are these values and only the spline between them
    differs from the law (bounded in tests/test_lammps.py).

    Parameters
    ----------
    law : macromol.core.forcelaw.ForceLaw
    path : str or os.PathLike
    points : int
    inner : float
        Inner end in units of l; a pair closer than that stops LAMMPS (a collapsed lattice).
    keyword : str
        The section name ``pair_coeff`` refers to.
    """
    lo, hi = inner * law.spacing, float(law.cutoff)
    r = np.sqrt(np.linspace(lo * lo, hi * hi, points))
    r[-1] = hi
    table = np.column_stack([np.arange(1, points + 1), r, law.potential(r), -law.positional_force(r)])
    with open(path, "w") as fh:
        fh.write(f"# macromol: the pair law of paper eq. (3), SI units (J, N)\n{keyword}\nN {points} RSQ {lo!r} {hi!r}\n\n")
        np.savetxt(fh, table, fmt=["%d", "%.17g", "%.17g", "%.17g"])


# ---- the socket scene: grip contact and the left rotor, computed per step by a callback ------
#: indices of :func:`_socket_contact`'s ``out`` vector (the last evaluation's terms)
_S_TL, _S_TR, _S_UC, _S_PW, _S_DC, _S_DF, _S_DG, _S_ELEM, _S_OMEGA_USED = range(9)
_S_N = 9


@njit(cache=True, fastmath=False, error_model="numpy")
def _socket_contact(m, mu, x, v, f, tag, nlocal, loc, fext, cx, cy, cz, rot, theta_R, omega_R, h, advance,
                    aux, out, rates_prev, work):
    """Grip contact forces of one velocity-Verlet step into ``fext``; the left rotor advanced with it.

    Called from LAMMPS' ``fix external`` (``post_force``) at x_{n+1} with the velocities LAMMPS
    holds there: the half-step ones u_{n+1/2} in a step, the state's own v_n at a run's set-up.

    * Normal force: :func:`macromol.backends.kernels.contact_forces` (the compiled mirror of
      :func:`macromol.core.contact.contact_forces`, Adams IMPACT ``Fn = max(0, k δ^e + STEP(δ,0,0,d,c) δ̇)``)
      with its friction off (``m.c_mu = 0``).
    * Friction: the regularised Coulomb law ``Fn μ STEP(s, 0, 0, v_s, 1)`` (core.contact.friction_coefficient)
      taken implicitly on the slip, as ``numba-explicit`` does (its module docstring: in stick the
      law is a damper of ~1e7 N·s/m no explicit step carries): the slip speed s₊ of the next
      midpoint velocity u_{n+3/2} = u_{n+1/2} + h F/m solves ``s₊ + (h/m) Fn μ(s₊) = s*``, s* the
      slip without friction (numba_explicit.slip_after_step), against the predicted slip's direction.
    * Left rotor ``J θ̈ = T_contact,left − k θ − c θ̇`` (Model.evaluate) by the same velocity
      Verlet as the particles, its damper at the lagged ω_{n+1/2}: ``rot = [θ, ω, α]`` is the
      committed state, advanced here when ``advance`` (a step), re-evaluated otherwise (set-up).
    * Work integrals, trapezoidal per step (driven power −T_R ω_R, D_contact, D_friction,
      D_grip) into ``work``; ``rates_prev`` holds the last evaluation's rates.

    ``f`` is LAMMPS' force at the callback (the pair styles' only: fix external adds ``fext``
    after it); ``loc`` (N,) receives the local index of each particle; ``cx, cy, cz`` the contact
    force (LAMMPS' per-atom property, for the pair dissipation's ledger).
    """
    st = m.state
    for i in range(nlocal):
        p = tag[i] - 1
        loc[p] = i
        for a in range(3):
            st[p, a] = x[i, a]
            st[p, 3 + a] = v[i, a]
            st[p, 6 + a] = 0.0
    theta = rot[0]
    omega = rot[1]
    if advance:
        omega = rot[1] + 0.5 * h * rot[2]   # ω_{n+1/2}
        theta = rot[0] + h * omega          # θ_{n+1}
    contact_forces(theta, omega, theta_R, omega_R, m, aux, True)
    TL = aux[AUX_CONTACT_TORQUE_LEFT]
    TR = aux[AUX_CONTACT_TORQUE_RIGHT]
    Df = 0.0
    if mu > 0.0:
        vs = m.c_vs
        for c in range(m.c_particle.shape[0]):
            p = m.c_particle[c]
            if m.c_grip[c] == 0:
                th, om = theta, omega
            else:
                th, om = theta_R, omega_R
            Fn, ex_, ey_, ez_, gy, gz, vrx, vry, vrz, ddot = pressed_contact(m, c, th, om)
            if not Fn > 0.0:
                continue
            mi = m.mass[p]
            i = loc[p]
            # the next midpoint velocity without (further) friction, relative to the face:
            # u_{n+1/2} + h (pair + contact so far)/m
            wx = st[p, 3] + h * (f[i, 0] + st[p, 6]) / mi
            wy = st[p, 4] + h * (f[i, 1] + st[p, 7]) / mi - om * gy
            wz = st[p, 5] + h * (f[i, 2] + st[p, 8]) / mi - om * gz
            fx, fy, fz = implicit_friction(Fn, wx, wy, wz, ex_, ey_, ez_, h / mi * Fn, mu, vs)
            if fx == 0.0 and fy == 0.0 and fz == 0.0:
                continue
            st[p, 6] += fx
            st[p, 7] += fy
            st[p, 8] += fz
            T = -(fy * gy + fz * gz)
            if m.c_grip[c] == 0:
                TL += T
            else:
                TR += T
            # its power on the present slip (what the trapezoidal ledger integrates consistently)
            Df -= fx * (vrx - ddot * ex_) + fy * (vry - ddot * ey_) + fz * (vrz - ddot * ez_)
    for i in range(nlocal):
        p = tag[i] - 1
        fext[i, 0] = st[p, 6]
        fext[i, 1] = st[p, 7]
        fext[i, 2] = st[p, 8]
        cx[i] = st[p, 6]
        cy[i] = st[p, 7]
        cz[i] = st[p, 8]
    element = m.rotor_k * theta + m.rotor_c * omega
    alpha = (TL - element) / m.rotor_J
    rot[0] = theta
    rot[1] = omega + 0.5 * h * alpha if advance else omega   # ω_{n+1}
    rot[2] = alpha
    out[_S_TL] = TL
    out[_S_TR] = TR
    out[_S_UC] = aux[AUX_U_CONTACT]
    out[_S_PW] = -TR * omega_R
    out[_S_DC] = aux[AUX_D_CONTACT]
    out[_S_DF] = aux[AUX_D_FRICTION] + Df
    out[_S_DG] = m.rotor_c * omega * omega
    out[_S_ELEM] = element
    out[_S_OMEGA_USED] = omega
    # trapezoid per step over (driven power, D_contact, D_friction, D_grip); a set-up only restarts it
    for r in range(4):
        if advance:
            work[r] += 0.5 * h * (rates_prev[r] + out[_S_PW + r])
        rates_prev[r] = out[_S_PW + r]


class _Engine:
    """The LAMMPS calls the back end makes, on an in-process instance (one rank)."""

    def __init__(self, lammps_module):
        args = ["-log", "none", "-screen", "none", "-nocite"]
        self.lmp = lammps_module.lammps(cmdargs=args)
        from lammps import LMP_STYLE_GLOBAL, LMP_TYPE_SCALAR, LMP_TYPE_VECTOR

        self._g, self._s, self._v = LMP_STYLE_GLOBAL, LMP_TYPE_SCALAR, LMP_TYPE_VECTOR

    def commands(self, text: str) -> None:
        self.lmp.commands_string(text)

    def create_atoms(self, positions, types):
        n = len(positions)
        ids = list(range(1, n + 1))
        self.lmp.create_atoms(n, ids, [int(t) for t in types], np.ascontiguousarray(positions, float).ravel().tolist())

    def gather(self, name: str) -> np.ndarray:
        """Per-atom ``x``, ``v`` or ``f`` of every atom, ordered by id, shape (N, 3)."""
        data = self.lmp.gather_atoms(name, 1, 3)
        return np.ctypeslib.as_array(data).reshape(-1, 3).copy()

    def scatter(self, name: str, values) -> None:
        arr = np.ascontiguousarray(values, dtype=float).ravel()
        self.lmp.scatter_atoms(name, 1, 3, np.ctypeslib.as_ctypes(arr))

    def compute_scalar(self, compute_id: str) -> float:
        return float(self.lmp.extract_compute(compute_id, self._g, self._s))

    def fix_vector(self, fix_id: str, n: int) -> np.ndarray:
        return np.array([self.lmp.extract_fix(fix_id, self._g, self._v, i) for i in range(n)])

    def natoms(self) -> int:
        return int(self.lmp.get_natoms())

    def close(self):
        if self.lmp is not None:
            self.lmp.close()
            self.lmp = None


def _send(sock, obj) -> None:
    import pickle
    import struct

    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    sock.sendall(struct.pack("!Q", len(data)) + data)


def _recv(sock):
    import pickle
    import struct

    def exact(n):
        buf = bytearray()
        while len(buf) < n:
            chunk = sock.recv(min(n - len(buf), 1 << 22))
            if not chunk:
                raise ConnectionError("the LAMMPS worker closed the connection")
            buf += chunk
        return bytes(buf)

    (n,) = struct.unpack("!Q", exact(8))
    return pickle.loads(exact(n))


#: what the driver may ask a worker to run (the methods of :class:`_Engine`)
_WORKER_CALLS = ("commands", "create_atoms", "gather", "scatter", "compute_scalar", "fix_vector", "natoms")


class MPIEngine:
    """The same calls as :class:`_Engine`, on K MPI ranks of a worker started with ``mpiexec``.

    Every rank connects to a UNIX socket of this process and receives every call (LAMMPS' calls
    are collective: ``commands``, ``gather``, ``scatter`` run on all ranks with the same data);
    rank 0's answer is returned, the others only acknowledge (which keeps them in step and
    reports an error of any rank).

    Parameters
    ----------
    ranks : int
        MPI ranks (≥ 2).
    timeout_s : float
        How long to wait for the ranks to connect.
    """

    def __init__(self, ranks: int, timeout_s: float = 120.0):
        import socket
        import subprocess
        import tempfile

        import shlex

        launcher = os.environ.get("MACROMOL_MPIEXEC", "").strip()
        mpiexec = shlex.split(launcher) if launcher else ([mpiexec_path()] if mpiexec_path() else None)
        if mpiexec is None:
            raise BackendError(f"lammps option ranks = {ranks} needs mpiexec, which is not installed: "
                               f"pip install \"macromol[lammps]\" (the mpich wheel brings one), or name the "
                               f"launcher in MACROMOL_MPIEXEC (e.g. 'srun')")
        self._dir = tempfile.TemporaryDirectory(prefix="macromol-lammps-mpi-")
        address = os.path.join(self._dir.name, "engine.sock")
        server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        server.bind(address)
        server.listen(ranks)
        server.settimeout(timeout_s)
        cmd = [*mpiexec, "-n", str(int(ranks)), sys.executable, "-m", f"{__package__}.lammps", "--worker", address]
        # a session of its own: Ctrl-C at the terminal stops the run loop at its next control
        # instant (which then closes the ranks), not the ranks in the middle of a LAMMPS run;
        # a driver that dies outright leaves the ranks at EOF on their socket, and they exit
        # stderr to a file: a pipe nobody reads would block the ranks once it fills
        self._err_path = os.path.join(self._dir.name, "ranks.err")
        with open(self._err_path, "wb") as err:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                         start_new_session=True)
        self.socks = [None] * ranks
        try:
            for _ in range(ranks):
                conn, _ = server.accept()
                rank = _recv(conn)
                self.socks[int(rank)] = conn
        except (socket.timeout, OSError, ConnectionError) as exc:
            err = self._stderr_tail()
            self.close()
            raise BackendError(f"lammps option ranks = {ranks}: the MPI ranks did not start ({exc}); {err}") from None
        finally:
            server.close()

    def _stderr_tail(self) -> str:
        if self.proc is None:
            return "mpiexec was closed"
        try:
            with open(self._err_path, "rb") as fh:
                text = fh.read().decode(errors="replace").strip().splitlines()
        except OSError:
            text = []
        if text:
            return text[-1]
        return "mpiexec is still running" if self.proc.poll() is None else f"mpiexec exited with {self.proc.returncode}"

    def _call(self, name, *args):
        try:
            for sock in self.socks:
                _send(sock, (name, args))
            replies = [_recv(sock) for sock in self.socks]
        except (ConnectionError, OSError) as exc:
            raise RuntimeError(f"LAMMPS under mpiexec stopped: {exc}; {self._stderr_tail()}") from None
        for status, value in replies:
            if status == "error":
                raise RuntimeError(value)
        return replies[0][1]

    def __getattr__(self, name):
        if name in _WORKER_CALLS:
            return lambda *args: self._call(name, *args)
        raise AttributeError(name)

    def peak_rss_bytes(self) -> int:
        """Sum of the peak resident memory (VmHWM) of every process under this engine's mpiexec."""
        if self.proc is None:
            return 0
        children: dict[int, list[int]] = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    with open(f"/proc/{entry}/stat") as fh:
                        ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
                except (OSError, ValueError, IndexError):
                    continue
                children.setdefault(ppid, []).append(int(entry))
        total, todo = 0, [self.proc.pid]
        while todo:
            pid = todo.pop()
            todo.extend(children.get(pid, ()))
            try:
                with open(f"/proc/{pid}/status") as fh:
                    for line in fh:
                        if line.startswith("VmHWM:"):
                            total += int(line.split()[1]) * 1024
            except OSError:
                continue
        return total

    def close(self):
        for sock in getattr(self, "socks", ()):
            if sock is None:
                continue
            try:
                _send(sock, ("close", ()))
                sock.close()
            except OSError:
                pass
        self.socks = []
        proc = getattr(self, "proc", None)
        if proc is not None:
            try:
                proc.wait(timeout=30)
            except Exception:
                proc.kill()  # our own child, by its handle
                proc.wait()
            self.proc = None


def _worker(address: str) -> None:
    """One MPI rank of :class:`MPIEngine`: run every call the driver sends, answer from rank 0."""
    import socket

    engine = _Engine(load_lammps())
    rank = int(engine.lmp.extract_setting("world_rank"))
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.connect(address)
    _send(sock, rank)
    while True:
        name, args = _recv(sock)
        if name == "close":
            break
        try:
            value = getattr(engine, name)(*args) if name in _WORKER_CALLS else None
            _send(sock, ("ok", value if rank == 0 else None))
        except Exception as exc:  # reported to the driver, which raises it
            _send(sock, ("error", f"rank {rank}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"))
    engine.close()
    sock.close()


@register
class LammpsBackend(Backend):
    """LAMMPS velocity Verlet between control instants; dt defaults to ``safety`` × the damped
    critical step of central difference with the lagged damping velocity (module docstring)."""

    name = "lammps"
    capabilities = Capabilities(kind="explicit", order=2, adaptive=False, native_events=False, uses_jacobian=False, knob="dt")
    # velocity Verlet at the explicit rule's step: stability-limited like numba-explicit, so its
    # default step only in the checks (a halving doubles the dearest run of the check;
    # docs/lammps.md); the sweep runs it on the clamped and the socket scenes
    verify_ladder = Ladder("dt_factor", (1.0,))
    work_precision_ladder = Ladder("dt_factor", (1.0, 0.5))
    options = {
        "dt": Option(None, lambda x: x > 0, "a step > 0 s", "time step (default: safety × critical step)"),
        "safety": Option(0.8, lambda s: 0 < s <= 1, "a number in (0, 1]", "fraction of the critical step used by default"),
        "unsafe_dt": Option(False, lambda b: isinstance(b, bool), "true or false",
                            "take dt as given: no critical-step check (nor its eigenvalue problem)", convert=bool),
        "ranks": Option(1, lambda k: k >= 1 and k == int(k), "an integer ≥ 1", "MPI ranks of the one simulation "
                        "(> 1 starts them with mpiexec)", convert=lambda x: _to_int(x)),
    }

    # ---- set-up ----------------------------------------------------------------------------
    def _prepare(self):
        from .numba_explicit import damped_limit_table, explicit_step, stability_limit

        m = self.model
        reason = unsupported(m)
        if reason is not None:
            raise BackendError(f"lammps cannot run this scene: {reason}")
        self.socket = m.rotor is not None
        if self.socket and int(self.opts["ranks"]) != 1:
            # the contact callback runs in this process, on the atoms of one rank (_socket_contact)
            raise BackendError(f"lammps option ranks = {self.opts['ranks']} is not allowed with grips.kind = 'socket' "
                               f"(the grip contact is a callback of this process): ranks = 1")
        dt = self.opts["dt"]
        if dt is not None and self.opts["unsafe_dt"]:
            # the step is the caller's: the eigenvalue problem of the critical step is skipped (at
            # 10⁶ particles it needs more memory than the stepping: 57 kB per particle, docs/benchmarks.md)
            self.dt_critical = self.dt_critical_damped = math.nan
            self.critical_method = "given"
        else:
            crit = m.critical_time_step()
            self.critical_method = crit["method"]  # dense, lanczos…, gershgorin (benchmarks/scaling.py records it)
            # central difference (ρ_b = 1) with the lagged damping velocity: what LAMMPS' velocity
            # Verlet is with a velocity-dependent pair force (module docstring)
            self.dt_critical = stability_limit(1.0) / crit["omega_max"]
            self.dt_critical_damped = float(np.min(damped_limit_table(1.0, False)(crit["modes_zeta"]) / crit["modes_omega"]))
        dt = explicit_step(self.name, {**self.opts, "dt": dt}, self.dt_critical, self.dt_critical_damped,
                           override="pass --option unsafe_dt=true")
        self.dt = float(dt)
        self.opts["dt"] = self.dt
        self._close_engine()
        self.engine = self._make_engine()
        self._build()

    def _make_engine(self):
        ranks = int(self.opts["ranks"])
        if ranks == 1:
            return _Engine(load_lammps())
        load_lammps()  # the same error as one rank when the extra is missing
        return MPIEngine(ranks)

    def _close_engine(self):
        eng = getattr(self, "engine", None)
        if eng is not None:
            eng.close()
            self.engine = None

    def __del__(self):
        try:
            self._close_engine()
        except Exception:  # interpreter shutdown: nothing left to close politely
            pass

    def _build(self):
        """Atoms, pair styles, groups, integrator and the per-step sums (module docstring)."""
        m = self.model
        law = m.law
        lat = m.lattice
        pos = lat.positions
        rc = float(law.cutoff)
        # a box around the bar however it turns about x (the corners reach h√2), shrink-wrapped
        # with that minimum ('m'): nothing is lost when the lattice deforms
        h = 0.5 * lat.width * math.sqrt(2.0) + 2.0 * rc
        lo = np.array([pos[:, 0].min() - 2 * rc, -h, -h])
        hi = np.array([pos[:, 0].max() + 2 * rc, h, h])
        masses = lat.masses
        if not np.allclose(masses, masses[0], rtol=0, atol=0):
            raise BackendError("lammps back end: the lattice has unequal masses; allowed: one mass for all particles")
        e = self.engine
        e.commands("\n".join([
            "units si",
            # spheres: the damping is LAMMPS' granular normal damping (below), which needs radii
            "atom_style sphere",
            "atom_modify map array",
            "boundary m m m",
            "newton on",
            "region mm_box block " + " ".join(repr(float(b)) for pair in zip(lo, hi) for b in pair),
            "create_box 1 mm_box",
            # dpd needs the ghost atoms' velocities
            "comm_modify vel yes",
        ]))
        e.create_atoms(pos, np.ones(lat.n, dtype=int))
        if e.natoms() != lat.n:
            raise BackendError(f"lammps created {e.natoms()} atoms of {lat.n}: the box does not hold the lattice")
        # diameter R l: two spheres "touch" exactly inside the cutoff, where eq. (3)'s damping acts
        e.commands(f"set group all diameter {rc!r}\nset group all mass {float(masses[0])!r}")
        # gran/hooke with kn = 0, no tangential force (γt = 0, μ = 0): F = −m_eff γn ẋ r̂ while the
        # spheres overlap (r < R l), m_eff = m/2 — eq. (3)'s f ẋ with the literal weight for
        # γn = f / m_eff; it draws no random numbers (dpd/ext/tstat at T = 0 drew four per pair
        # and step: 1.6 µs per atom and step of the 2 µs)
        gamma_n = float(law.f) / (0.5 * float(masses[0]))
        skin = float(max(m.skin, 1e-6 * lat.spacing))
        import tempfile

        self._tmp = tempfile.TemporaryDirectory(prefix="macromol-lammps-")
        table = os.path.join(self._tmp.name, "pair.table")
        write_pair_table(law, table)
        if self.socket:
            # every particle is free; the grips are the callback's faces (_socket_contact): empty groups
            groups = ["group mm_left empty", "group mm_right empty", "group mm_glued empty", "group mm_free union all"]
        else:
            left, right = _id_ranges(m.glued_left), _id_ranges(m.glued_right)
            groups = [f"group mm_left id {left}", f"group mm_right id {right}", "group mm_glued union mm_left mm_right",
                      "group mm_free subtract all mm_glued"]
        # the contact force of each atom (socket), which the pair dissipation's F^D = f − F^C − F^contact subtracts
        contact_f = ("-d_mm_cx", "-d_mm_cy", "-d_mm_cz") if self.socket else ("", "", "")
        socket_fixes = ["fix mm_cf all property/atom d_mm_cx d_mm_cy d_mm_cz",
                        "fix mm_ext all external pf/callback 1 1"] if self.socket else []
        e.commands("\n".join([
            f"pair_style hybrid/overlay table spline {TABLE_POINTS} gran/hooke 0.0 0.0 {gamma_n!r} 0.0 0.0 0",
            f"pair_coeff * * table {table} MM_LAW {rc!r}",
            "pair_coeff * * gran/hooke",
            f"neighbor {skin!r} bin",
            "neigh_modify every 1 delay 0 check yes",
            *groups,
            *socket_fixes,
            "fix mm_nve mm_free nve",
            f"timestep {self.dt!r}",
            f"variable mm_h equal {self.dt!r}",
            "variable mm_om equal 0.0",
            # conservative (table) pair force per atom: only ev_tally's scalar pair forces are tallied
            "compute mm_fc all force/tally all",
            "compute mm_pe all pe pair",
            "compute mm_ke mm_free ke",
            "variable mm_tq atom y*fz-z*fy",
            "compute mm_tl mm_left reduce sum v_mm_tq",
            "compute mm_tr mm_right reduce sum v_mm_tq",
            # the damping force f − F^C on each atom times the velocity it was computed with:
            # the half-step velocity of the integrated atoms (v_{n+1} − h/2 f/m at the step's end),
            # the grip velocity of the driven ones (fix move sets it before the force), 0 for the held
            "variable mm_vh atom gmask(mm_free)*0.5*v_mm_h/mass",
            f"variable mm_p atom (fx-c_mm_fc[1]{contact_f[0]})*(vx-v_mm_vh*fx)+(fy-c_mm_fc[2]{contact_f[1]})*(vy-v_mm_vh*fy)"
            f"+(fz-c_mm_fc[3]{contact_f[2]})*(vz-v_mm_vh*fz)",
            "compute mm_dp all reduce sum v_mm_p",
            # driven power T_drive ω (T_drive = −Σ_right (p × F)_x) and dissipation rate −Σ F^D·v, times h
            "variable mm_pw equal -v_mm_om*c_mm_tr*v_mm_h",
            "variable mm_pd equal -c_mm_dp*v_mm_h",
            f"fix {_RUN_FIX} all ave/time 1 1 1 {' '.join(_RUN_VALUES)} ave running",
            f"fix {_INST_FIX} all ave/time 1 1 1 {' '.join(_INST_VALUES)}",
        ]))
        self._h = self.dt
        self._omega = 0.0
        self._moving = False
        self._steps_since_fix = None  # the run-sum fix counts from its first sample
        if self.socket:
            self._build_socket()

    def _build_socket(self):
        """The socket scene's per-step callback (:func:`_socket_contact`) and its state."""
        from .kernels import flatten_model

        m = self.model
        args = flatten_model(m)
        # friction is applied by the callback, implicitly on the slip: the kernel's own is off
        self._mu = float(args.c_mu)
        self._cargs = args._replace(c_mu=0.0)
        n = m.lattice.n
        self._loc = np.zeros(n, dtype=np.int64)
        self._rot = np.zeros(3)            # committed left rotor [θ_L, ω_L, α_L]
        self._sout = np.zeros(_S_N)        # the last evaluation's torques, energy, rates
        self._saux = np.zeros(N_AUX)
        self._srates = np.zeros(4)         # last rates of (driven power, D_contact, D_friction, D_grip)
        self._swork = np.zeros(4)          # their trapezoidal integrals since the start
        self._swork_read = np.zeros(4)
        self._last_step = -1
        # the drive of the run under way: θ_R = θ_a + ω (step − step_a) h
        self._drive = (0, 0.0, 0.0, self.dt)
        lmp = self.engine.lmp
        self._views()
        lmp.set_fix_external_callback("mm_ext", self._contact_callback, None)
        # compile (or load) the kernel now, not inside the first run: a throw-away call on copies
        x = np.array(m.lattice.positions, float)
        tag = np.arange(1, n + 1, dtype=np.int32)
        _socket_contact(args._replace(c_mu=0.0, state=np.zeros_like(args.state)), self._mu, x, np.zeros_like(x),
                        np.zeros_like(x), tag, n, np.zeros(n, dtype=np.int64), np.zeros_like(x), np.zeros(n), np.zeros(n),
                        np.zeros(n), np.zeros(3), 0.0, 0.0, self.dt, True, np.zeros(N_AUX), np.zeros(_S_N), np.zeros(4),
                        np.zeros(4))

    def _views(self):
        """LAMMPS' per-atom arrays the callback reads and writes (views; fetched again before each run)."""
        npy = self.engine.lmp.numpy
        self._v_view = npy.extract_atom("v")
        self._f_view = npy.extract_atom("f")
        self._c_views = tuple(npy.extract_atom(name) for name in ("d_mm_cx", "d_mm_cy", "d_mm_cz"))

    def contact_forces(self) -> np.ndarray:
        """The grip contact force on each particle (N, 3) [N] of the last evaluation, by particle index
        (socket scene, one rank: what the callback gave LAMMPS)."""
        if not getattr(self, "socket", False):
            raise BackendError("lammps back end: contact forces exist in the socket scene only (grips.kind = 'socket')")
        tag = self.engine.lmp.numpy.extract_atom("id")
        out = np.zeros((self.model.lattice.n, 3))
        out[np.asarray(tag) - 1] = np.column_stack([np.asarray(c) for c in self._c_views])
        return out

    def _contact_callback(self, caller, ntimestep, nlocal, tag, x, fext):
        """``fix external`` callback: the grip contact of this step (a set-up when the step is not new)."""
        step_a, theta_a, omega, h = self._drive
        advance = ntimestep != self._last_step
        theta_R = theta_a + omega * ((ntimestep - step_a) * h)
        cx, cy, cz = self._c_views
        _socket_contact(self._cargs, self._mu, x, self._v_view, self._f_view, tag, nlocal, self._loc, fext, cx, cy, cz,
                        self._rot, theta_R, omega, h, advance, self._saux, self._sout, self._srates, self._swork)
        self._last_step = ntimestep

    # ---- the interface ---------------------------------------------------------------------
    def _set_state(self, q, v, theta, omega):
        m = self.model
        self.engine.scatter("x", m.positions(q, theta))
        self.engine.scatter("v", m.velocities(v, theta, omega))

    def _start(self, q, v, t, theta):
        if getattr(self, "engine", None) is None:
            self._prepared = False
            self.prepare()
        self.q, self.v, self.t = np.array(q, float), np.array(v, float), float(t)
        self._theta = theta
        if self._moving:
            self.engine.commands("unfix mm_move")
            self._moving = False
        self._omega = 0.0
        self.engine.commands(f"variable mm_om equal 0.0\nvariable mm_h equal {self._h!r}")
        self._set_state(self.q, self.v, theta, 0.0)
        if self.socket:
            rd = self.model.rotor_dof
            self._rot[:] = (self.q[rd], self.v[rd], 0.0)
            self._swork[:] = 0.0
            self._swork_read[:] = 0.0
            self._last_step = self._ntimestep()  # the set-up below evaluates this step, it does not advance
            self._drive = (self._last_step, float(theta), 0.0, self._h)
            self._views()
        # forces of the start state, and the sums' first sample (at this step, counted once)
        self._lmp_run(0, pre=True)
        e = self.engine
        self._sum_prev = self._sums()
        self._drive_torque = -e.compute_scalar("mm_tr")
        self._rate_prev = np.array([0.0, -e.compute_scalar("mm_dp")])
        self.stats.force_evaluations += 1

    def _ntimestep(self) -> int:
        return int(self.engine.lmp.extract_global("ntimestep"))

    def _lmp_run(self, n: int, pre: bool):
        try:
            self.engine.commands(f"run {int(n)} pre {'yes' if pre else 'no'} post no")
        except Exception as exc:  # LAMMPS errors come as Python exceptions (lost atoms, NaN boxes)
            raise Divergence(Status.DIVERGED, self.t, "LAMMPS stopped", str(exc).splitlines()[0][:300]) from None
        if self._steps_since_fix is None:
            self._steps_since_fix = 0
        else:
            self._steps_since_fix += int(n)

    def _sums(self) -> np.ndarray:
        """Σ h·rate over every step since the run-sum fix started (the running mean × count)."""
        mean = self.engine.fix_vector(_RUN_FIX, len(_RUN_VALUES))
        return mean * (self._steps_since_fix + 1)

    def _read(self, h):
        inst = self.engine.fix_vector(_INST_FIX, len(_INST_VALUES))
        self._inst = inst
        # the last step's rates (driven power, pair dissipation), without the h of the sums
        self._last_rates = np.array([inst[0], inst[1]]) / h

    def _set_drive(self, h: float, omega: float) -> None:
        """Step ``h`` and drive rate ``omega`` for the next run (its set-up recomputes the forces).

        ``fix move`` refuses a new timestep and keeps its rate, so it is defined anew; the driven
        layers get their velocities at the new rate first, for the forces of the set-up (the
        core's rule at a rate jump: the forces with the new grip velocity).
        """
        e = self.engine
        if self._moving:
            e.commands("unfix mm_move")
            self._moving = False
        if h != self._h:
            self._h = h
            e.commands(f"timestep {h!r}\nvariable mm_h equal {h!r}")
        e.commands(f"variable mm_om equal {omega!r}")
        if self.socket:
            # no particle is driven: the right grip's faces turn in the callback (self._drive)
            self._omega = omega
            return
        if omega != 0.0:
            x = e.gather("x")
            vel = e.gather("v")
            r = self.model.glued_right
            vel[r, 0] = 0.0
            vel[r, 1] = -omega * x[r, 2]
            vel[r, 2] = omega * x[r, 1]
            e.scatter("v", vel)
            axis = "1 0 0" if omega > 0 else "-1 0 0"
            e.commands(f"fix mm_move mm_right move rotate 0.0 0.0 0.0 {axis} {2.0 * math.pi / abs(omega)!r}")
            self._moving = True
        self._omega = omega

    def _advance(self, t_end, theta_a, omega):
        n = int(math.ceil((t_end - self.t) / self.dt - 1e-9))
        n = max(n, 1)
        h = (t_end - self.t) / n
        # the same step to round-off (control instants are sums of floats): keep LAMMPS' own
        h = self._h if abs(h - self._h) <= 1e-12 * self._h else h
        pre = h != self._h or omega != self._omega
        if pre:
            self._set_drive(h, omega)
            # the trapezoid's start rate: the driven power at the new rate (socket: the callback's
            # trapezoid carries the driven work, LAMMPS' sum of it is zero)
            self._rate_prev[0] = 0.0 if self.socket else self._drive_torque * omega
        if self.socket:
            # the callback's drive: θ_R = θ_a + ω (step − step_a) h from this run's first step
            self._drive = (self._ntimestep(), float(theta_a), float(omega), self._h)
            self._views()
        self._lmp_run(n, pre=pre)
        self._read(self._h)
        sums = self._sums()
        h = self._h
        # trapezoid per step: Σ_{k=1..n} h r_k − h/2 r_n + h/2 r_0 (the sums hold h r_k at each step's end)
        inc = (sums - self._sum_prev) - 0.5 * h * self._last_rates + 0.5 * h * self._rate_prev
        self.work[0] += inc[0]
        self.work[1] += inc[1]
        self._sum_prev = sums
        self._rate_prev = self._last_rates.copy()
        self._drive_torque = -float(self._inst[5])
        if self.socket:
            # driven work, D_contact, D_friction, D_grip: the callback's trapezoid (WORK_TERMS 0, 2, 3, 4)
            inc_s = self._swork - self._swork_read
            self._swork_read = self._swork.copy()
            self.work[0] += inc_s[0]
            self.work[2:5] += inc_s[1:4]
            self._drive_torque = -float(self._sout[_S_TR])
        self.stats.steps += n
        self.stats.force_evaluations += n
        self._theta = theta_a + omega * (t_end - self.t)
        self.t = t_end
        self._pull_state()

    def _pull_state(self):
        m = self.model
        x = self.engine.gather("x")
        v = self.engine.gather("v")
        self.q = x[m.free].ravel().copy()
        self.v = v[m.free].ravel().copy()
        if self.socket:  # the left rotor's committed state (the callback's velocity Verlet)
            self.q = np.append(self.q, self._rot[0])
            self.v = np.append(self.v, self._rot[1])
        if not (np.all(np.isfinite(self.q)) and np.all(np.isfinite(self.v))):
            raise Divergence(Status.DIVERGED, self.t, "position or velocity became NaN or infinite",
                             f"dt = {self._h:.4g} s vs critical {self.dt_critical_damped:.4g} s")

    def _measure(self, theta, omega):
        m = self.model
        e = self.engine
        if omega != self._omega:
            # forces of this state with the grip at the asked rate (the start, before the first mode)
            self._set_drive(self._h, omega)
            if self.socket:
                self._drive = (self._ntimestep(), float(theta), float(omega), self._h)
                self._views()
            self._lmp_run(0, pre=True)
            self._rate_prev = np.array([-omega * e.compute_scalar("mm_tr"), -e.compute_scalar("mm_dp")])
        f = e.gather("f")  # with the contact forces: fix external adds them in post_force
        Q = f[m.free].ravel().copy()
        aux = np.zeros(len(AUX))
        if self.socket:
            return self._measure_socket(Q, aux, omega)
        torque = e.compute_scalar("mm_tl")
        drive = -e.compute_scalar("mm_tr")
        self._drive_torque = drive
        aux[AUX["torque"]] = torque
        aux[AUX["drive_torque"]] = drive
        aux[AUX["contact_torque_left"]] = torque
        aux[AUX["contact_torque_right"]] = -drive
        aux[AUX["U_pair"]] = e.compute_scalar("mm_pe")
        aux[AUX["KE"]] = e.compute_scalar("mm_ke")
        aux[AUX["driven_power"]] = drive * omega
        aux[AUX["D_pair_rate"]] = -e.compute_scalar("mm_dp")
        return Q, aux

    def _measure_socket(self, Q, aux, omega):
        """The socket scene's (Q, aux): the callback's last evaluation plus LAMMPS' pair terms.

        The curve torque is the left element's ``k θ_L + c ω_L`` at the state (θ_L, ω_L of
        t_{n+1}, as Model.evaluate); the rotor's generalised force is that of the step's own
        evaluation (its damper at the lagged ω_{n+1/2}).
        """
        e = self.engine
        r = self.model.rotor
        out = self._sout
        theta_L, omega_L = float(self._rot[0]), float(self._rot[1])
        Q = np.append(Q, out[_S_TL] - out[_S_ELEM])
        element = r.stiffness * theta_L + r.damping * omega_L
        drive = -float(out[_S_TR])
        self._drive_torque = drive
        aux[AUX["torque"]] = element
        aux[AUX["drive_torque"]] = drive
        aux[AUX["contact_torque_left"]] = out[_S_TL]
        aux[AUX["contact_torque_right"]] = out[_S_TR]
        aux[AUX["U_pair"]] = e.compute_scalar("mm_pe")
        aux[AUX["U_contact"]] = out[_S_UC]
        aux[AUX["U_spring"]] = 0.5 * r.stiffness * theta_L**2
        aux[AUX["KE"]] = e.compute_scalar("mm_ke") + 0.5 * r.inertia * omega_L**2
        aux[AUX["driven_power"]] = drive * omega
        aux[AUX["D_pair_rate"]] = -e.compute_scalar("mm_dp")
        aux[AUX["D_contact_rate"]] = out[_S_DC]
        aux[AUX["D_friction_rate"]] = out[_S_DF]
        aux[AUX["D_grip_rate"]] = out[_S_DG]
        return Q, aux


def _id_ranges(indices) -> str:
    """LAMMPS ids (index + 1) of ``indices`` as ``a:b`` ranges (the glued layers are runs of indices)."""
    idx = np.sort(np.asarray(indices, dtype=np.int64)) + 1
    if not len(idx):
        return ""
    breaks = np.flatnonzero(np.diff(idx) != 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return " ".join(f"{a}:{b}" if b > a else f"{a}" for a, b in zip(starts, ends))


def _to_int(x):
    """An integer option from an int, an integral float or its text; ValueError otherwise."""
    if isinstance(x, bool):
        raise ValueError("a boolean is no rank count")
    v = float(x)
    if v != int(v):
        raise ValueError(f"{x!r} is not an integer")
    return int(v)


if __name__ == "__main__":  # the MPI worker of MPIEngine: python -m macromol.backends.lammps --worker ADDRESS
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        _worker(sys.argv[2])
    else:
        sys.exit("usage: python -m macromol.backends.lammps --worker ADDRESS (started by the lammps back end)")
