"""The run loop every back end shares: schedule → advance → measure and check → sample → sinks.

:func:`drive` is what :meth:`~macromol.backends.base.Backend.run` runs: it walks the model's
load schedule (the controller of :mod:`macromol.core.schedule`), asks the back end to advance
to each control instant (``_advance``) and to measure there (``_measure``), checks the state
(:func:`check_state`, the sockets' guard), samples the curve and the energy ledger, and hands
the rows to the file sink (``sink``, :class:`macromol.runfiles.RunWriter`) at checkpoints;
the progress bar and the long-run notices are :mod:`macromol.backends.sinks`. SIGINT and
SIGTERM become a flag polled at each control instant (:class:`StopSignals`).

The ledger is the back end's: its work integrals (``backend.work``) are accumulated at the back
end's own step resolution and the stored energies are the kernels' at the sample. It is not
:class:`macromol.core.energy.EnergyLedger`, which integrates the rates by the trapezoidal rule
between the instants it is given (the samples here, 0.05° of twist apart): on a run that is
another, coarser figure, so the run keeps its own; the residual is the same formula
(``W_driven − ΔU − D``).
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..core.columns import COL, STORED_COLUMNS, WORK_COLUMNS as WORK_TERMS
from ..core.schedule import ScheduleError
from ..runfiles import RunResult
from ..snapshots import snapshot_from_backend
from .layout import AUX
from .sinks import ProgressBar, ProjectionNotices
from .status import Divergence, RunInterrupted, Status, signal_name

__all__ = ["drive", "StopSignals", "RUN_OBSERVERS", "RESUME_EVERY_S", "Checkpoints", "check_state", "divergence_cause"]

#: ``observer(backend, result)`` for every finished :meth:`Backend.run` of this process: what
#: lets a command that runs many (``macromol verify``) move a bar per run without threading
#: a callback through every check
RUN_OBSERVERS: list = []


class StopSignals:
    """SIGINT and SIGTERM set a flag for the lifetime of a run (issue 21).

    Python runs a signal handler between bytecodes of the main thread, so while a compiled
    loop runs the flag is set as soon as it returns, and the run loop stops at the next
    control instant. The default SIGINT handler raised ``KeyboardInterrupt`` there instead,
    inside numba's dispatcher: ``SystemError: CPUDispatcher(...) returned a result with an
    exception set`` and a ``run.json`` left ``running``. Nothing is installed outside the
    main thread (signal.signal refuses there) nor for a signal the process ignores.
    """

    SIGNALS = ("SIGINT", "SIGTERM")

    def __init__(self):
        self.signum = None
        self.previous = {}

    def _handler(self, signum, frame):
        self.signum = signum

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for name in self.SIGNALS:
                sig = getattr(signal, name)
                prev = signal.getsignal(sig)
                if prev is signal.SIG_IGN or prev is None:
                    continue
                self.previous[sig] = prev
                signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        import signal

        for sig, prev in self.previous.items():
            signal.signal(sig, prev)
        return False

    def redeliver(self, result) -> None:
        """After the run: pass the signal on to the handler that was there before it."""
        import signal

        if self.signum is None:
            return
        prev = self.previous.get(self.signum)
        if prev in (signal.default_int_handler, signal.SIG_DFL):
            raise RunInterrupted(self.signum, result)
        if callable(prev):
            prev(self.signum, None)

#: default wall seconds between resumable snapshots inside a mode (Backend.run's
#: ``resume_every_s``, ``macromol run --snapshot-every``): a killed run loses at most this much.
#: (the state file is rewritten whole, mode ends and the checkpoint, atomically)
RESUME_EVERY_S = 300.0


class Checkpoints:
    """When the run loop hands its new rows to the file sink: every ``every_s`` of wall time.

    Parameters
    ----------
    every_s : float
        Wall seconds between checkpoints.
    """

    def __init__(self, every_s: float = 2.0):
        self.every_s = every_s
        self._last = time.perf_counter()

    def due(self) -> bool:
        """True (and the clock restarts) when ``every_s`` have passed since the last checkpoint."""
        now = time.perf_counter()
        if now - self._last >= self.every_s:
            self._last = now
            return True
        return False


def drive(backend, stop: StopSignals, sink=None, progress: bool = False, max_wall_s: float | None = None, start=None,
          notify=None, resume_every_s: float | None = RESUME_EVERY_S) -> RunResult:
    """Run ``backend``'s model through its load schedule (what :meth:`Backend.run` does inside
    :class:`StopSignals`).

    Parameters
    ----------
    backend : macromol.backends.base.Backend
        A back end (prepared here when it is not yet).
    stop : StopSignals
        The signal flag polled at each control instant.
    sink, progress, max_wall_s, start, notify, resume_every_s
        As :meth:`macromol.backends.base.Backend.run`.

    Returns
    -------
    macromol.runfiles.RunResult
    """
    model = backend.model
    ctrl = model.controller
    backend.prepare(notify)
    wall0 = time.perf_counter()
    if start is None:
        cs = ctrl.initial_state()
        q0, v0 = model.initial_state()
        t_start = 0.0
    else:
        cs, q0, v0, t_start = start.restart_state(model)
    # the slider law's plastic slip to start from (None: zero, a fresh run)
    backend.start_slip = None if start is None else start.slip
    # and the elastic-stick friction's stick displacement (None: zero)
    backend.start_stick = None if start is None else start.stick
    # the drive angle at the start itself: a restart inside a mode (a checkpoint, a run stopped
    # by a signal or --max-wall) is past its segment's start angle θ0 (at 7.644 s into mode 3 of
    # heyoka's stick run, 0.44° past: the right grip's faces put back there moved every δ, so
    # the stick law's ζ = ξ/(cδ) and touch flags came out wrong and 2 J of stick energy vanished)
    backend._start(q0, v0, t_start, ctrl.drive(cs, t_start)[0])
    backend.snapshots = []

    def snapshot(kind, mode, state, theta, omega):
        # the particles' state at a mode end and at the end of the run: what the
        # plasticity check reads (which bonds changed basin) and what a restart needs; a
        # checkpoint replaces the one before it, and the final snapshot replaces the last
        snap = snapshot_from_backend(backend, kind, mode, state, theta, omega)
        if kind in ("checkpoint", "final"):
            backend.snapshots = [s for s in backend.snapshots if s.kind != "checkpoint"]
        backend.snapshots.append(snap)
        if sink is not None and hasattr(sink, "state"):
            sink.state(backend.snapshots)
    rows: list[dict] = []
    pending: list[dict] = []
    status, message = Status.COMPLETED, Status.COMPLETED.message()
    corner_slot = model.slot[model.corner_particle]
    e_guard = 0.5 * model.saint_venant * math.radians(0.1) ** 2
    # the sinks besides the file: the bar and the long-run notices; the file sink's checkpoints
    bar = ProgressBar(progress, model, backend)
    checkpoints = Checkpoints()
    resumable = Checkpoints(resume_every_s) if resume_every_s is not None and sink is not None and hasattr(sink, "state") else None
    notices = ProjectionNotices(backend, notify, wall0, t_start, max_wall_s)
    last_sample_theta = None
    max_ke_ratio = 0.0

    # stored energies are written as changes since the first sample (the rest lattice, or
    # the restart state): the pair energy is a binding energy (~ -2.4e4 J on the default
    # scene) whose absolute value says nothing to a reader
    e0: dict = {}

    def sample(theta, omega, mode, Q, aux):
        nonlocal last_sample_theta
        th_L = model.left_angle(backend.q)
        stored = {COL.KE: aux[AUX["KE"]], COL.U_pair: aux[AUX["U_pair"]], COL.U_contact: aux[AUX["U_contact"]],
                  COL.U_spring: aux[AUX["U_spring"]], COL.U_gravity: aux[AUX["U_gravity"]]}
        if not e0:
            e0.update(stored)
        row = {COL.t: backend.t, COL.theta_R: theta, COL.theta_L: th_L, COL.twist: theta - th_L,
               COL.torque: aux[AUX["torque"]], COL.drive_torque: aux[AUX["drive_torque"]],
               COL.contact_torque_left: aux[AUX["contact_torque_left"]],
               COL.contact_torque_right: aux[AUX["contact_torque_right"]], COL.mode: mode,
               **{k: float(v - e0[k]) for k, v in stored.items()}}
        for name, value in zip(WORK_TERMS, backend.work):
            row[name] = float(value)
        row[COL.residual] = row[COL.W_driven] - sum(row[k] for k in STORED_COLUMNS) - sum(row[k] for k in WORK_TERMS[1:])
        if corner_slot >= 0:
            acc = Q[3 * corner_slot: 3 * corner_slot + 3] / model.lattice.masses[model.corner_particle]
        else:
            acc = np.zeros(3)
        row[COL.corner_ax], row[COL.corner_ay], row[COL.corner_az] = (float(a) for a in acc)
        rows.append(row)
        pending.append(row)
        last_sample_theta = theta

    # the first sample at the run's own start (a restart's t_start, not 0: the drive angle
    # there sets the reference energies of the ledger; at 0 a restart's ledger was ~44× off)
    theta, omega = ctrl.drive(cs, t_start)
    Q, aux = backend._measure(theta, omega)
    sample(theta, omega, ctrl.mode(cs), Q, aux)
    sample_angle = model.scene.output.sample_angle if model.scene is not None else math.radians(0.05)
    last_good = (backend.t, backend.q.copy(), theta)  # (t, q, θ_R) of the last state that passed the checks
    clean_stop = False  # stopped at a control instant on request (signal, wall time): Q, aux are of backend.t
    try:
        while not cs.finished:
            if stop.signum is not None:  # polled between compiled chunks, at a control instant
                status = Status.INTERRUPTED
                message = status.message(backend.t, signal_name(stop.signum))
                clean_stop = True
                break
            t_next = ctrl.next_control_time(cs, backend.t)
            theta_a, omega = ctrl.drive(cs, backend.t)
            backend.segment = ctrl.segment(cs)
            backend.segment_end = ctrl.angle_end_time(cs) if backend.segment.end == "angle" else math.inf
            backend._advance(t_next, theta_a, omega)
            theta, _ = ctrl.drive(cs, backend.t)
            Q, aux = backend._measure(theta, omega)
            check_state(backend, Q, aux, e_guard)
            last_good = (backend.t, backend.q.copy(), theta)
            if model.guard is not None:
                # nothing passes through a socket face unseen (issue 16): every control instant
                breach = model.guard.breach(backend.q, model.left_angle(backend.q), theta)
                if breach is not None:
                    raise Divergence(Status.GRIP_BREACH, backend.t, "socket contact", breach)
            mode = ctrl.mode(cs)
            new = ctrl.update(cs, backend.t, aux[AUX["torque"]], aux[AUX["drive_torque"]])
            seg = ctrl.segment(cs)
            if seg.end == "angle" and abs(theta - cs.theta0) >= 0.1 * seg.angle:
                # past the start-up transient of the torsion mode (first 10 % of its angle)
                # stored elastic energy relative to the rest lattice (U_pair is a binding energy < 0)
                internal = (aux[AUX["U_pair"]] - e0[COL.U_pair]) + aux[AUX["U_contact"]] + aux[AUX["U_spring"]]
                if internal > e_guard:
                    max_ke_ratio = max(max_ke_ratio, aux[AUX["KE"]] / internal)
            if new is not cs or abs(theta - last_sample_theta) >= sample_angle - 1e-15:
                sample(theta, omega, mode, Q, aux)
            if new is not cs:
                # the mode that just ended, with the controller already at the next one
                # (a restart from here continues the schedule)
                snapshot("mode_end", mode, new, theta, 0.0 if new.finished else ctrl.drive(new, backend.t)[1])
            switched = new is not cs
            cs = new
            bar.update(backend.t, mode, backend.stats.steps)
            if resumable is not None and not switched and not cs.finished and resumable.due():
                # a resumable moment inside a mode: a sample at this instant (the ledger's values
                # a resumed run continues from), written before the snapshot that points at it —
                # killed in between, the folder still holds the checkpoint before, complete
                if rows[-1][COL.t] < backend.t:
                    sample(theta, omega, mode, Q, aux)
                sink(pending, final=False)
                pending = []
                snapshot("checkpoint", mode, cs, theta, omega)
            if sink is not None and pending and checkpoints.due():
                sink(pending, final=False)
                pending = []
            notices.poll()
            if max_wall_s is not None and time.perf_counter() - wall0 > max_wall_s:
                status = Status.WALL_LIMIT
                message = status.message(backend.t, "wall time", f"{max_wall_s:g} s")
                clean_stop = True
                break
    except Divergence as exc:
        status, message = exc.status, str(exc)
        if exc.status is Status.DIVERGED and last_good is not None:
            # name the cause the state shows before blaming the step (issue 21: a bar
            # out of its socket "diverged — try a smaller dt")
            cause = divergence_cause(model, *last_good)
            if cause is not None:
                message = exc.status.message(exc.t, exc.quantity, exc.detail, hint=cause)
    except ScheduleError as exc:
        status, message = Status.SCHEDULE_FAILED, f"schedule-failed: {exc}"
    except KeyboardInterrupt:
        status, message = Status.INTERRUPTED, Status.INTERRUPTED.message(backend.t, "keyboard interrupt")
    finally:
        notices.cancel()
        bar.close(done=status is Status.COMPLETED, t=backend.t)
    theta_end, omega_end = ctrl.drive(cs, backend.t)
    if clean_stop and rows[-1][COL.t] < backend.t:
        # the state of the final snapshot is a sample too: a resumed run (macromol run
        # --resume) continues the work integrals and stored energies from exactly there
        sample(theta_end, omega_end, ctrl.mode(cs), Q, aux)
    snapshot("final", ctrl.mode(cs), cs, theta_end, omega_end)
    backend.stats.wall_s = time.perf_counter() - wall0
    result = RunResult.from_rows(rows, backend, status, message, max_ke_ratio)
    result.states = backend.snapshots
    if status is Status.INTERRUPTED and stop.signum is not None:
        result.stop_signal = signal_name(stop.signum)
    if sink is not None:
        sink(pending, final=True, result=result)
    for observer in list(RUN_OBSERVERS):
        observer(backend, result)
    return result


def check_state(backend, Q, aux, e_guard: float) -> None:
    """Stop with a diagnosis on NaN/inf or on energy created by the integrator.

    Parameters
    ----------
    backend : macromol.backends.base.Backend
        Its state (q, v) and driven work.
    Q, aux : ndarray
        The generalised force and the aux vector at that state.
    e_guard : float
        The energy scale below which nothing is measured [J].

    Raises
    ------
    Divergence
        A non-finite state or force, or a kinetic energy far above the driven work.
    """
    if not (np.all(np.isfinite(backend.q)) and np.all(np.isfinite(backend.v)) and np.all(np.isfinite(Q))):
        bad = "position" if not np.all(np.isfinite(backend.q)) else "velocity" if not np.all(np.isfinite(backend.v)) else "force"
        raise Divergence(Status.DIVERGED, backend.t, f"{bad} became NaN or infinite")
    ke = aux[AUX["KE"]]
    w = backend.work[0]
    if ke > 10.0 * (abs(w) + e_guard) + 1e3 * e_guard:
        raise Divergence(Status.DIVERGED, backend.t, "kinetic energy",
                         f"KE = {ke:.3g} J exceeds the driven work {w:.3g} J: energy created by the integrator")


def divergence_cause(model, t: float, q, theta_R: float) -> str | None:
    """What a state shows about why a run went on to diverge, as advice; None when nothing.

    Looked at in the last state that passed the checks: a held particle whose centre is
    beyond a side face of its socket (the bar left the socket: contact lost), or a particle
    more than half a spacing from its place in the rigidly turned lattice (the lattice tore).

    Parameters
    ----------
    model : macromol.core.Model
    t : float
        Time of the state [s].
    q : ndarray
        Its generalised coordinates.
    theta_R : float
        Driven grip angle [rad].
    """
    guard = model.guard
    if guard is not None and np.all(np.isfinite(q)):
        n = guard.held.shape[1]
        pos = np.asarray(q[: 3 * n]).reshape(-1, 3)
        for g, theta in ((0, model.left_angle(q)), (1, theta_R)):
            idx = np.flatnonzero(guard.held[g])
            c, s_ = math.cos(theta), math.sin(theta)
            y, z = pos[idx, 1], pos[idx, 2]
            reach = np.maximum(np.abs(c * y + s_ * z), np.abs(-s_ * y + c * z)) - guard.half_width
            k = int(np.argmax(reach))
            if reach[k] > 0.0:
                return (f"at t = {t:.6g} s particle {int(idx[k])} was {reach[k] * 1e3:.3g} mm beyond a side face of the "
                        f"{('left', 'right')[g]} socket: the bar left its socket and lost contact; check "
                        f"grips.backlash_deg, grips.depth_layers and the twist (load.angles_deg), not the step")
    if np.all(np.isfinite(q)) and model.n_free:
        pos = np.asarray(q[: 3 * model.n_free]).reshape(-1, 3)
        rest = model.lattice.positions[model.free]
        left, right = model.left_angle(q), theta_R
        # the rest lattice turned rigidly by the bar's mean angle (least squares about x):
        # what a twisted bar stays near, within half its twist times the half-diagonal
        y0, z0 = rest[:, 1] - rest[:, 1].mean(), rest[:, 2] - rest[:, 2].mean()
        y, z = pos[:, 1] - rest[:, 1].mean(), pos[:, 2] - rest[:, 2].mean()
        mean_angle = math.atan2(float(np.sum(y0 * z - z0 * y)), float(np.sum(y0 * y + z0 * z)))
        turned = _turn_x(rest - [0.0, rest[:, 1].mean(), rest[:, 2].mean()], mean_angle) + [0.0, rest[:, 1].mean(), rest[:, 2].mean()]
        d = np.linalg.norm(pos - turned, axis=1)
        k = int(np.argmax(d))
        twist_reach = abs(right - left) * 0.5 * math.hypot(model.lattice.width, model.lattice.width) + 0.5 * model.lattice.spacing
        if d[k] > twist_reach:
            return (f"at t = {t:.6g} s particle {int(model.free[k])} was {d[k] * 1e3:.3g} mm from its place in the turned "
                    f"lattice (spacing {model.lattice.spacing * 1e3:.3g} mm): the lattice tore; check the material "
                    f"(material.*), the contact (contact.*) and the twist before the step")
    return None


def _turn_x(p, angle):
    c, s_ = math.cos(angle), math.sin(angle)
    out = p.copy()
    out[:, 1] = c * p[:, 1] - s_ * p[:, 2]
    out[:, 2] = s_ * p[:, 1] + c * p[:, 2]
    return out
