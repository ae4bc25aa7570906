"""Particle-state snapshots of a run: at the end of every mode and at the end of the run.

Contract: :class:`Snapshot` holds the positions and velocities of every particle, the grip
angles and rates, the time and the schedule position (segment index, its start time and
angle) — enough to look at the lattice (which bonds changed basin, where a layer slipped)
and to restart the run from there (:meth:`Snapshot.restart_state`, ``Backend.run(start=)``).
:func:`write_states` / :func:`read_states` store a list of them as ``state.parquet``, one row
per (snapshot, particle), columns :data:`STATE_COLUMNS` (docs/outputs.md). With the slider law
the bonds' plastic slip λ is part of the state: it goes to ``slip.parquet`` beside it, one row
per (snapshot, bond), columns :data:`SLIP_COLUMNS`, written atomically before ``state.parquet``
and read back with it. With the elastic-stick friction (core.stick) the contacts' stick
displacement ξ is state too: ``stick.parquet``, one row per (snapshot, contact candidate),
columns :data:`STICK_COLUMNS`, the same way. Writing is atomic.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .core.schedule import ControllerState
from .fileio import atomic_write

__all__ = ["Snapshot", "STATE_COLUMNS", "STATE_FILE", "SLIP_COLUMNS", "SLIP_FILE", "STICK_COLUMNS", "STICK_FILE", "snapshot_from_backend", "states_frame",
           "write_states", "read_states"]

STATE_FILE = "state.parquet"
#: the slider law's bond slip beside the particle state (core.slider)
SLIP_FILE = "slip.parquet"
SLIP_COLUMNS = ("snapshot", "bond", "j", "k", "distance_l", "slip_l")
#: the elastic-stick friction's stick displacement of every contact candidate (core.stick), on the
#: face-plane basis (t₁, t₂) of core.stick.tangent_basis, in metres
STICK_FILE = "stick.parquet"
STICK_COLUMNS = ("snapshot", "contact", "particle", "grip", "face", "xi1_m", "xi2_m")

#: one row per (snapshot, particle); the first twelve repeat the snapshot's own values
STATE_COLUMNS = (
    "snapshot", "kind", "mode", "t", "theta_R", "omega_R", "theta_L", "omega_L",
    "segment_index", "segment_t0", "segment_theta0", "finished",
    "particle", "i", "j", "k", "free", "x", "y", "z", "vx", "vy", "vz",
)


@dataclass
class Snapshot:
    """The state of the whole model at one instant (SI units, grip angles in rad).

    Attributes
    ----------
    kind : str
        ``"mode_end"`` (a mode of the schedule just ended), ``"checkpoint"`` (a moment of a
        long run, every ``resume_every_s`` of wall time: what ``macromol run --resume``
        continues from after a kill; only the latest is kept, and none once the run has its
        final one) or ``"final"`` (the end of the run: completed, diverged, interrupted or at
        the wall-time cap).
    mode : int
        The mode that ended (``mode_end``) or the mode the run was in (``checkpoint``, ``final``).
    t : float
        Simulated time [s].
    theta_R, omega_R : float
        Driven (right) grip angle [rad] and rate [rad/s] the schedule continues with.
    theta_L, omega_L : float
        Left grip rotor angle and rate (0 for glued grips).
    segment_index, segment_t0, segment_theta0 : int, float, float
        The controller's position: the segment that runs next, its start time and drive angle.
    finished : bool
        The schedule has no segment left.
    positions, velocities : ndarray, shape (N, 3)
        Every particle, glued ones included (they follow their grip).
    free : ndarray of bool, shape (N,)
        Which particles are degrees of freedom.
    slip : ndarray, shape (B,), or None
        Slider law only: every bond's plastic slip λ (units of l, the order of ``model.bonds``).
    stick : ndarray, shape (M, 2), or None
        Elastic-stick friction only: every contact candidate's stick displacement ξ [m] (the
        order of ``model.contacts``).
    """

    kind: str
    mode: int
    t: float
    theta_R: float
    omega_R: float
    theta_L: float
    omega_L: float
    segment_index: int
    segment_t0: float
    segment_theta0: float
    finished: bool
    positions: np.ndarray
    velocities: np.ndarray
    free: np.ndarray
    slip: np.ndarray | None = None
    stick: np.ndarray | None = None

    def restart_state(self, model):
        """(controller state, q, v, t) to continue ``model``'s schedule from this snapshot.

        Raises
        ------
        ValueError
            When the snapshot does not fit the model (other particle count or free set) or
            holds a non-finite state (a diverged run's last snapshot).
        """
        n = model.lattice.n
        if self.positions.shape != (n, 3):
            raise ValueError(f"state snapshot particles = {self.positions.shape[0]} is not allowed for this model: "
                             f"{n} particles (lattice {'x'.join(map(str, model.lattice.shape))})")
        free = np.zeros(n, dtype=bool)
        free[model.free] = True
        if not np.array_equal(free, self.free):
            raise ValueError("state snapshot free particles do not match the model's: "
                             "allowed: a snapshot of a run with the same grips (socket or glued) and depth")
        bonds = getattr(model, "bonds", None)
        if bonds is not None and (self.slip is None or len(self.slip) != len(bonds)):
            got = "none" if self.slip is None else f"{len(self.slip)} bonds"
            raise ValueError(f"state snapshot slip = {got} is not allowed for this model: the slider law's restart needs "
                             f"the plastic slip of its {len(bonds)} bonds (slip.parquet beside state.parquet, written by "
                             f"runs of this law); allowed: a snapshot of a slider-law run of the same lattice")
        M = len(model.contacts.particle)
        if model.contact.has_stick and M and (self.stick is None or np.shape(self.stick) != (M, 2)):
            got = "none" if self.stick is None else f"{len(self.stick)} contacts"
            raise ValueError(f"state snapshot stick = {got} is not allowed for this model: the elastic-stick friction's "
                             f"restart needs the stick displacement of its {M} contact candidates (stick.parquet beside "
                             f"state.parquet, written by runs of this law); allowed: a snapshot of an elastic-stick run "
                             f"of the same scene")
        if not (np.all(np.isfinite(self.positions)) and np.all(np.isfinite(self.velocities))):
            raise ValueError(f"state snapshot at t = {self.t:.6g} s holds NaN or infinite values: "
                             f"allowed: a snapshot of a finite state (not a diverged run's last one)")
        q = self.positions[model.free].ravel().copy()
        v = self.velocities[model.free].ravel().copy()
        if model.rotor is not None:
            q, v = np.append(q, self.theta_L), np.append(v, self.omega_L)
        cs = ControllerState(int(self.segment_index), float(self.segment_t0), float(self.segment_theta0),
                             finished=bool(self.finished))
        return cs, q, v, float(self.t)


def snapshot_from_backend(backend, kind: str, mode: int, state, theta_R: float, omega_R: float) -> Snapshot:
    """A :class:`Snapshot` of a back end's current state (``backend.q``, ``backend.v``, ``backend.t``)."""
    model = backend.model
    q = np.asarray(backend.q, dtype=float)
    v = np.asarray(backend.v, dtype=float)
    free = np.zeros(model.lattice.n, dtype=bool)
    free[model.free] = True
    omega_L = float(v[model.rotor_dof]) if model.rotor is not None else 0.0
    slip = backend.slip_state() if getattr(model, "bonds", None) is not None else None
    stick = backend.stick_state() if model.contact.has_stick else None
    return Snapshot(kind, int(mode), float(backend.t), float(theta_R), float(omega_R), model.left_angle(q), omega_L,
                    int(state.index), float(state.t0), float(state.theta0), bool(state.finished),
                    model.positions(q, theta_R), model.velocities(v, theta_R, omega_R), free, slip, stick)


def states_frame(snapshots, lattice_shape) -> pd.DataFrame:
    """The long table of :data:`STATE_COLUMNS` for a list of snapshots."""
    nx, ny, nz = lattice_shape
    n = nx * ny * nz
    idx = np.arange(n)
    i, j, k = idx // (ny * nz), (idx // nz) % ny, idx % nz
    parts = []
    for s_i, s in enumerate(snapshots):
        parts.append(pd.DataFrame({
            "snapshot": np.full(n, s_i, dtype=np.int32), "kind": s.kind, "mode": np.int8(s.mode), "t": s.t,
            "theta_R": s.theta_R, "omega_R": s.omega_R, "theta_L": s.theta_L, "omega_L": s.omega_L,
            "segment_index": np.int32(s.segment_index), "segment_t0": s.segment_t0,
            "segment_theta0": s.segment_theta0, "finished": s.finished,
            "particle": idx.astype(np.int32), "i": i.astype(np.int16), "j": j.astype(np.int16), "k": k.astype(np.int16),
            "free": s.free, "x": s.positions[:, 0], "y": s.positions[:, 1], "z": s.positions[:, 2],
            "vx": s.velocities[:, 0], "vy": s.velocities[:, 1], "vz": s.velocities[:, 2]}))
    if not parts:
        return pd.DataFrame({c: [] for c in STATE_COLUMNS})
    return pd.concat(parts, ignore_index=True)[list(STATE_COLUMNS)]


def write_states(path, snapshots, lattice_shape, bonds=None, contacts=None) -> None:
    """Write snapshots to ``path`` (Parquet) through a temporary file and ``os.replace``.

    With ``bonds`` (the model's :class:`~macromol.core.slider.SlipBonds`) and snapshots that
    hold a slip, the slip goes to :data:`SLIP_FILE` in the same folder first (so a reader that
    finds the new state also finds its slip). With ``contacts`` (the model's
    :class:`~macromol.core.grips.GripContacts`) the snapshots' stick displacements go to
    :data:`STICK_FILE` the same way.
    """
    if bonds is not None and any(s.slip is not None for s in snapshots):
        B = len(bonds)
        parts = [pd.DataFrame({"snapshot": np.full(B, i, dtype=np.int32), "bond": np.arange(B, dtype=np.int32),
                               "j": bonds.pairs[:, 0].astype(np.int32), "k": bonds.pairs[:, 1].astype(np.int32),
                               "distance_l": bonds.distance, "slip_l": np.asarray(s.slip, dtype=float)})
                 for i, s in enumerate(snapshots) if s.slip is not None]
        slip = pd.concat(parts, ignore_index=True)[list(SLIP_COLUMNS)]
        atomic_write(Path(path).with_name(SLIP_FILE), lambda p: slip.to_parquet(p, index=False))
    if contacts is not None and any(s.stick is not None for s in snapshots):
        M = len(contacts.particle)
        parts = [pd.DataFrame({"snapshot": np.full(M, i, dtype=np.int32), "contact": np.arange(M, dtype=np.int32),
                               "particle": contacts.particle.astype(np.int32), "grip": contacts.grip.astype(np.int8),
                               "face": contacts.face.astype(str), "xi1_m": np.asarray(s.stick, dtype=float)[:, 0],
                               "xi2_m": np.asarray(s.stick, dtype=float)[:, 1]})
                 for i, s in enumerate(snapshots) if s.stick is not None]
        stick = pd.concat(parts, ignore_index=True)[list(STICK_COLUMNS)]
        atomic_write(Path(path).with_name(STICK_FILE), lambda p: stick.to_parquet(p, index=False))
    df = states_frame(snapshots, lattice_shape)
    atomic_write(Path(path), lambda p: df.to_parquet(p, index=False))


def read_states(path) -> list[Snapshot]:
    """The snapshots stored in a ``state.parquet`` file, in the order they were taken.

    Raises
    ------
    ValueError
        A file without the columns of :data:`STATE_COLUMNS`.
    """
    df = pd.read_parquet(path)
    missing = [c for c in STATE_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"state file {path} lacks the columns {', '.join(missing)}; allowed: a state.parquet "
                         f"written by macromol (columns {', '.join(STATE_COLUMNS)})")
    slip_path = Path(path).with_name(SLIP_FILE)
    slips = {}
    if slip_path.exists():
        sl = pd.read_parquet(slip_path)
        slips = {int(i): g.sort_values("bond")["slip_l"].to_numpy(dtype=float) for i, g in sl.groupby("snapshot")}
    stick_path = Path(path).with_name(STICK_FILE)
    sticks = {}
    if stick_path.exists():
        sk = pd.read_parquet(stick_path)
        sticks = {int(i): g.sort_values("contact")[["xi1_m", "xi2_m"]].to_numpy(dtype=float) for i, g in sk.groupby("snapshot")}
    out = []
    for snap_i, g in df.groupby("snapshot", sort=True):
        g = g.sort_values("particle")
        r = g.iloc[0]
        out.append(Snapshot(str(r["kind"]), int(r["mode"]), float(r["t"]), float(r["theta_R"]), float(r["omega_R"]),
                            float(r["theta_L"]), float(r["omega_L"]), int(r["segment_index"]), float(r["segment_t0"]),
                            float(r["segment_theta0"]), bool(r["finished"]),
                            g[["x", "y", "z"]].to_numpy(dtype=float), g[["vx", "vy", "vz"]].to_numpy(dtype=float),
                            g["free"].to_numpy(dtype=bool), slips.get(int(snap_i)), sticks.get(int(snap_i))))
    return out
