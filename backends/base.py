"""One interface for every integrator back end, and the run loop they share.

Contract (scipy ``OdeSolver`` style): the base owns option validation, the load-schedule
controller, timing, counting, divergence checks, status, sampling and writing; a back end
owns only its stepping. It implements ``_prepare`` (compile), ``_start(q, v, t)`` and
``_advance(t_end, theta_a, omega)`` — carry the state from the current time to ``t_end``
with the driven grip at ``θ_R(t) = theta_a + omega (t − t_now)`` — and keeps ``self.q``,
``self.v``, ``self.t``, ``self.work`` (time integrals of the driven power and dissipation
rates, accumulated at its own step resolution) and ``self.stats`` up to date.

Before each ``_advance`` the run loop sets ``self.segment`` (the schedule segment being
driven) and ``self.segment_end`` (its end time when known — an "angle" end — else inf). A
back end with native events may use them: land on ``segment_end`` exactly, and return from
``_advance`` early (``self.t < t_end``) where the segment's state condition ("contact",
"zero_torque") becomes true; the controller then switches at ``self.t``. Back ends that
ignore them advance to ``t_end`` and the controller samples the condition there.

To add a back end: subclass :class:`Backend`, set ``name``, ``capabilities`` (data, not
branches), ``options`` (each with default, check and help), implement the three methods,
and register it with :func:`register`.
"""
from __future__ import annotations

import abc
import dataclasses
import difflib
import enum
import importlib
import importlib.util
import pkgutil
import re
import json
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar

import numpy as np

from ..core.schedule import MODE_NAMES, ScheduleError
from ..core.units import format_duration as _duration
from ..progress import progress_bar
from ..runfiles import RunResult, Statistics
from ..snapshots import snapshot_from_backend
from .layout import AUX

__all__ = [
    "Capabilities", "Option", "Status", "Statistics", "Divergence", "BackendError", "Backend",
    "BACKENDS", "OPTIONAL_BACKENDS", "positive", "register", "get_backend", "load_backends", "WORK_TERMS", "SAMPLE_COLUMNS", "RunInterrupted",
    "estimated_duration", "divergence_cause", "parse_key_values", "load_backends", "BACKEND_MODULES", "backend_modules",
    "Ladder", "verification_ladders", "verification_full_extra",
]

# the samples' column names live in one place (core/columns.py, unit-suffixed); these
# two names stay for the readers that import them from here
from ..core.columns import COL, SAMPLE_COLUMNS, STORED_COLUMNS, WORK_COLUMNS as WORK_TERMS  # noqa: E402


#: a ``prepare()`` still busy after this many seconds is compiling, not loading the on-disk
#: cache (warm loads take 0.24–1 s, docs/benchmarks.md): say so then, once
COMPILE_NOTICE_AFTER_S = 1.0
#: cold compile times measured by ``macromol bench compile`` (docs/benchmarks.md), by name prefix
_COLD_COMPILE_S = {"numba-": 21.0, "scipy-": 25.0, "heyoka": 13.0}
#: the projected wall time of a run is measured at these wall times, and said when it exceeds
#: LONG_RUN_NOTICE_S (issue 21: load.rate_deg_s = 1e-6 ran for a projected 25 h silently); said
#: again when it has more than doubled since (the first steps are cheap: at 1e-6 °/s the
#: projection at 3 s was 32 min, the run's true pace 23 h)
PROJECT_AT_S = (3.0, 30.0, 300.0)
LONG_RUN_NOTICE_S = 600.0


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by SIGINT or SIGTERM, raised after its files are final.

    :meth:`Backend.run` turns the signal into a flag polled at each control instant (never
    an exception inside compiled code), ends the run with status ``interrupted``, writes
    the result, restores the handlers it found, and raises this when those were the
    defaults, so that a caller looping over runs (``verify``, ``report``, ``calibrate``)
    stops too. ``result`` is the interrupted run's result; ``signum`` the signal.
    """

    def __init__(self, signum: int, result=None):
        self.signum, self.result = signum, result
        super().__init__(f"interrupted by {_signal_name(signum)}")

    @property
    def exit_code(self) -> int:
        """The shell's convention: 128 + the signal number (130 SIGINT, 143 SIGTERM)."""
        return 128 + int(self.signum)


def _signal_name(signum: int) -> str:
    import signal

    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class _StopSignals:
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


class BackendError(ValueError):
    """Bad back-end name or option; the message names the option, the value and what is allowed."""


class Divergence(RuntimeError):
    """Raised by a back end's stepping when the solution cannot be continued.

    Parameters
    ----------
    status : Status
    t : float
        Simulated time reached.
    quantity : str
        What diverged or failed (e.g. "Newton residual", "kinetic energy").
    detail : str
    """

    def __init__(self, status: "Status", t: float, quantity: str, detail: str = ""):
        self.status, self.t, self.quantity, self.detail = status, t, quantity, detail
        super().__init__(status.message(t, quantity, detail))


class Status(enum.Enum):
    """How a run ended; :meth:`message` tells the user what to do."""

    COMPLETED = "completed"
    DIVERGED = "diverged"
    NEWTON_FAILED = "newton-failed"
    STEP_TOO_SMALL = "step-too-small"
    SCHEDULE_FAILED = "schedule-failed"
    INTERRUPTED = "interrupted"
    WALL_LIMIT = "wall-limit"
    GRIP_BREACH = "grip-breach"

    def message(self, t: float = 0.0, quantity: str = "", detail: str = "", hint: str | None = None) -> str:
        hints = {
            Status.COMPLETED: "all modes of the schedule completed",
            Status.DIVERGED: "try a smaller dt (explicit: stay below the critical step), a tighter tol, "
                             "or more damping (material.eta0_Pa_s, contact.damping_ratio)",
            Status.NEWTON_FAILED: "try a smaller dt or a tighter tol, or more damping (material.eta0_Pa_s)",
            Status.STEP_TOO_SMALL: "try a looser tol, a larger min_dt, or more damping (material.eta0_Pa_s)",
            Status.SCHEDULE_FAILED: "check load.contact_torque_Nm, load.zero_torque_Nm and grips.backlash_deg",
            Status.INTERRUPTED: "the run was interrupted; the samples up to that time are kept",
            Status.WALL_LIMIT: "the wall-time limit was reached; raise max_wall_s or use --time-scale; samples so far are kept",
            Status.GRIP_BREACH: "the bar rearranged beyond what the sockets hold (docs/model.md, Grips); the samples "
                                "up to that time are kept",
        }
        if self is Status.COMPLETED:
            return hints[self]
        what = f"{quantity} " if quantity else ""
        extra = f" ({detail})" if detail else ""
        advice = hints[self] if hint is None else hint
        return f"{self.value} at t = {t:.6g} s: {what}{extra}; {advice}".replace("  ", " ").replace(" ;", ";")


@dataclass(frozen=True)
class Capabilities:
    """What a back end is, as data the driver and the tests query (diffrax-style markers)."""

    kind: str  # "explicit" | "implicit" | "taylor"
    order: int
    adaptive: bool
    native_events: bool
    uses_jacobian: bool
    knob: str  # the one accuracy knob: "dt" | "tol" | "rtol"


def positive(x) -> bool:
    """The check of an option whose value must be > 0 (a step, a time, a factor).

    Parameters
    ----------
    x : float
        The converted value.
    """
    return x > 0


@dataclass(frozen=True)
class Ladder:
    """An accuracy ladder of a back end: its one knob's values, loose → tight.

    Attributes
    ----------
    option : str
        The option the ladder sets ("dt", "tol", "rtol", or "dt_factor": a multiple of the
        back end's own default step, so that the ladder follows the lattice).
    values : tuple of float
        The rungs, loose → tight.
    fixed : dict
        Other options every rung sets (work–precision: ``events=False`` where a back end could
        locate the schedule's switches).
    full_extra : tuple of float
        Rungs added by ``macromol verify --full``.
    """

    option: str
    values: tuple
    fixed: dict = dataclasses.field(default_factory=dict)
    full_extra: tuple = ()


@dataclass(frozen=True)
class Option:
    """A back-end option: default, a check returning True when the value is allowed, help text."""

    default: Any
    check: Callable[[Any], bool]
    allowed: str
    help: str = ""
    convert: Callable[[Any], Any] = float


BACKENDS: dict[str, type] = {}
#: ``observer(backend, result)`` for every finished :meth:`Backend.run` of this process: what
#: lets a command that runs many (``macromol verify``) move a bar per run without threading
#: a callback through every check
RUN_OBSERVERS: list = []
#: back ends that need an optional extra (name → the extra of ``pip install "macromol[extra]"``);
#: without it the name is not registered and :func:`get_backend` says what to install
OPTIONAL_BACKENDS = {"heyoka": "heyoka", "lammps": "lammps"}


def parse_key_values(items, what: str = "--option") -> dict:
    """Back-end options from ``KEY=VALUE`` words: a value is JSON when it parses (numbers,
    true/false, lists), else the string itself."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"{what} {item!r} is not KEY=VALUE")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v.strip()
    return out


#: the shipped back-end modules in the order they register (the order of :data:`BACKENDS`);
#: :func:`backend_modules` finds any other module of the package that registers one after them
BACKEND_MODULES = ("numba_hht", "numba_explicit", "scipy_ivp", "heyoka_taylor", "lammps")
_REGISTERS = re.compile(r"^@register\b", re.M)


def backend_modules(package: str = __name__.rsplit(".", 1)[0]) -> list[str]:
    """The modules of ``package`` that define a back end: :data:`BACKEND_MODULES`, then every
    other module whose source has a class decorated ``@register`` (so a new back end is one new
    file), by name.

    Parameters
    ----------
    package : str
        The package holding the modules (``macromol.backends``).
    """
    spec = importlib.util.find_spec(package)
    found = []
    for info in pkgutil.iter_modules(list(spec.submodule_search_locations or ())):
        if info.ispkg or info.name in BACKEND_MODULES or info.name.startswith("_"):
            continue
        path = Path(info.module_finder.path) / f"{info.name}.py"
        if path.exists() and _REGISTERS.search(path.read_text(encoding="utf-8")):
            found.append(info.name)
    return [*BACKEND_MODULES, *sorted(found)]


def load_backends(package: str = __name__.rsplit(".", 1)[0], modules=None) -> None:
    """Import every back-end module so it registers (optional ones skip when their package is missing).

    Parameters
    ----------
    package : str
        The package holding the modules (``macromol.backends``).
    modules : sequence of str, optional
        Their names in it (default: :func:`backend_modules`).
    """
    # by name at run time, not by an import statement: the back-end modules import this one
    for mod in (backend_modules(package) if modules is None else modules):
        if importlib.util.find_spec(f"{package}.{mod}") is None:
            continue
        try:
            importlib.import_module(f"{package}.{mod}")
        except ModuleNotFoundError as exc:  # a back end whose optional dependency is absent
            if exc.name and exc.name.split(".")[0] in OPTIONAL_BACKENDS:
                continue
            raise


def _table_order(cls) -> int:
    # fixed-step first, then implicit, explicit adaptive and Taylor: how the checks list them
    c = cls.capabilities
    return {"explicit": 0 if not c.adaptive else 2, "implicit": 1}.get(c.kind, 3)


def verification_ladders() -> dict:
    """Every registered back end's ladder of ``macromol verify``: name → (option, values).

    In :func:`_table_order` (then registration order), as ``verification.dynamics.LADDERS``
    has always listed them: the report's cache key includes its repr.
    """
    load_backends()
    return {name: (lad.option, lad.values) for name, cls in sorted(BACKENDS.items(), key=lambda kv: _table_order(kv[1]))
            for lad in [cls.verify_ladder_or_default()]}


def verification_full_extra() -> dict:
    """name → the rungs ``macromol verify --full`` adds, for the back ends that have any."""
    load_backends()
    return {name: cls.verify_ladder.full_extra for name, cls in BACKENDS.items()
            if cls.verify_ladder is not None and cls.verify_ladder.full_extra}


def register(cls):
    """Class decorator: add a back end to :data:`BACKENDS` under ``cls.name``."""
    BACKENDS[cls.name] = cls
    return cls


def get_backend(name_or_cls) -> type:
    """A registered back-end class by name (or the class itself, scipy ``METHODS`` style)."""
    if isinstance(name_or_cls, type):
        return name_or_cls
    load_backends()
    try:
        return BACKENDS[name_or_cls]
    except KeyError:
        extra = OPTIONAL_BACKENDS.get(str(name_or_cls))
        if extra is not None:
            raise BackendError(f"backend = {name_or_cls!r} needs the {extra} package, which is not installed: "
                               f"pip install \"macromol[{extra}]\"") from None
        near = difflib.get_close_matches(str(name_or_cls), list(BACKENDS), n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise BackendError(f"backend = {name_or_cls!r} is not registered{hint} allowed: {', '.join(sorted(BACKENDS))}") from None


class Backend(abc.ABC):
    """Base class of the integrator back ends.

    Parameters
    ----------
    model : macromol.core.Model
    **options
        Back-end options (see ``options``); unknown names are errors.
    """

    name: ClassVar[str] = "base"
    capabilities: ClassVar[Capabilities]
    options: ClassVar[dict[str, Option]] = {}
    #: what a caller needs besides the options, on the back end (issue 18): its colour and
    #: marker in figures (None: one of the extra palette, chosen by name; plots.backend_colour)
    colour: ClassVar[str | None] = None
    marker: ClassVar[str] = "o"
    #: its accuracy ladder in ``macromol verify`` (convergence, agreement) and in the
    #: work–precision sweep (``macromol bench work-precision``); None: one from its knob
    #: (:meth:`verify_ladder_or_default`, :meth:`work_precision_ladder_or_default`)
    verify_ladder: ClassVar[Ladder | None] = None
    work_precision_ladder: ClassVar[Ladder | None] = None

    @classmethod
    def tolerance_option(cls) -> str:
        """The option the command line's ``--tol`` sets: "rtol" for a back end whose knob is
        scipy's relative tolerance, else "tol" (a fixed-step back end has none: its error names
        the option)."""
        return "rtol" if cls.capabilities.knob == "rtol" else "tol"

    @classmethod
    def verify_ladder_or_default(cls) -> Ladder:
        """:attr:`verify_ladder`, or for a back end without one a ladder from its knob
        (tolerances 1e-4 → 1e-8, or the default step and its half)."""
        if cls.verify_ladder is not None:
            return cls.verify_ladder
        knob = cls.capabilities.knob
        return Ladder(knob, (1e-4, 1e-6, 1e-8)) if knob != "dt" else Ladder("dt_factor", (1.0, 0.5))

    @classmethod
    def work_precision_ladder_or_default(cls) -> Ladder:
        """:attr:`work_precision_ladder`, or for a back end without one a ladder from its knob
        (tolerances 1e-3 → 1e-7, or the default step down to a quarter)."""
        if cls.work_precision_ladder is not None:
            return cls.work_precision_ladder
        knob = cls.capabilities.knob
        return Ladder("dt_factor", (1.0, 0.5, 0.25)) if knob == "dt" else Ladder(knob, (1e-3, 1e-5, 1e-7))

    def __init__(self, model, **options):
        self.model = model
        self.opts = self.validate_options(options)
        self.stats = Statistics()
        self.work = np.zeros(len(WORK_TERMS))
        self.t = 0.0
        self.q = self.v = None
        self._prepared = False
        self.segment = None  # set by the run loop before each _advance (see the module docstring)
        self.segment_end = math.inf

    # ---- options -------------------------------------------------------------------------
    @classmethod
    def validate_options(cls, given: dict) -> dict:
        """The back end's options with ``given`` applied, converted and checked.

        Parameters
        ----------
        given : dict
            Option name → value; names not in ``options`` are errors (the nearest name is
            suggested), missing ones take their default.

        Returns
        -------
        dict
            Every option of the back end with its converted value.

        Raises
        ------
        BackendError
            An unknown name or a value its option does not allow.
        """
        out = {}
        for key in given:
            if key not in cls.options:
                near = difflib.get_close_matches(key, list(cls.options), n=1)
                hint = f"; did you mean {near[0]!r}?" if near else ""
                raise BackendError(f"unknown option {key!r} for backend {cls.name!r}{hint} allowed: {', '.join(cls.options) or 'none'}")
        for key, opt in cls.options.items():
            value = given.get(key, opt.default)
            if value is not None:
                try:
                    value = opt.convert(value)
                    ok = opt.check(value)
                except (TypeError, ValueError):
                    ok = False
                if not ok or (isinstance(value, float) and not math.isfinite(value)):
                    raise BackendError(f"{cls.name} option {key} = {given.get(key)!r} is not allowed: {opt.allowed}")
            out[key] = value
        return out

    # ---- what a back end implements ---------------------------------------------------------
    def _prepare(self) -> None:
        """Compile or set up (timed separately from the run)."""

    def slip_state(self):
        """The slider law's committed bond slip λ (units of l, a copy), or None for the other laws."""
        return None

    def stick_state(self):
        """The elastic-stick friction's committed ξ (M, 2) [m, a copy], or None for the regularised law."""
        return None

    @abc.abstractmethod
    def _start(self, q, v, t: float, theta: float) -> None:
        """Take the initial state."""

    @abc.abstractmethod
    def _advance(self, t_end: float, theta_a: float, omega: float) -> None:
        """Advance (self.q, self.v, self.t, self.work, self.stats) to ``t_end``."""

    @abc.abstractmethod
    def _measure(self, theta: float, omega: float):
        """(Q, aux) at the current state: generalised force and the aux vector of the kernels."""

    # ---- the shared run loop ------------------------------------------------------------------
    def prepare(self, notify: Callable[[str], None] | None = None) -> float:
        """Compile or set up once; ``notify(line)`` hears "compiling kernels (…)" when it takes long."""
        if not self._prepared:
            t0 = time.perf_counter()
            timer = None
            if notify is not None:
                # a timer, not a guess about the cache: only a real compile outlasts it
                est = next((v for k, v in _COLD_COMPILE_S.items() if self.name.startswith(k)), 20.0)
                # heyoka compiles a Taylor integrator per model (its cache keeps only some): no "first run only"
                line = (f"compiling the Taylor integrator (~{est:.0f} s cold, less when cached)" if self.name == "heyoka"
                        else f"compiling kernels (first run only, ~{est:.0f} s)")
                timer = threading.Timer(COMPILE_NOTICE_AFTER_S, notify, args=(line,))
                timer.daemon = True
                timer.start()
            try:
                self._prepare()
            finally:
                if timer is not None:
                    timer.cancel()
            self.stats.compile_s += time.perf_counter() - t0
            self._prepared = True
        return self.stats.compile_s

    def run(self, sink=None, progress: bool = False, max_wall_s: float | None = None, start=None,
            notify: Callable[[str], None] | None = None):
        """Run the model's load schedule to its end (or to a failure) and return a RunResult.

        Parameters
        ----------
        sink : callable, optional
            ``sink(rows, final=False)`` receives new sample rows as they are produced (the
            writer that keeps finished work on disk); a sink with a ``state`` method also
            receives each particle-state snapshot (:mod:`macromol.snapshots`).
        progress : bool
            Show a progress bar (simulated time, mode, steps/s).
        max_wall_s : float, optional
            Stop cleanly (status wall-limit) after this much wall time.
        start : macromol.snapshots.Snapshot, optional
            Restart from a saved snapshot (its time, grip angles, particle state and schedule
            position) instead of the undeformed lattice at rest. The work and dissipation
            integrals, and the stored energies of the ledger, count from the restart.
        notify : callable, optional
            ``notify(line)`` hears what a user waiting at a terminal should know, with or
            without the progress bar: a compile that takes long, and a projected wall time
            above :data:`LONG_RUN_NOTICE_S` (measured at :data:`PROJECT_AT_S`).

        Raises
        ------
        RunInterrupted
            After SIGINT or SIGTERM (when their handlers were Python's defaults): the run
            stopped at the next control instant, its result (status ``interrupted``) went to
            ``sink``, and the exception carries it.
        """
        stop = _StopSignals()
        with stop:
            result = self._run(stop, sink, progress, max_wall_s, start, notify)
        stop.redeliver(result)
        return result

    def _run(self, stop, sink, progress, max_wall_s, start, notify):
        model = self.model
        ctrl = model.controller
        self.prepare(notify)
        wall0 = time.perf_counter()
        if start is None:
            cs = ctrl.initial_state()
            q0, v0 = model.initial_state()
            t_start = 0.0
        else:
            cs, q0, v0, t_start = start.restart_state(model)
        # the slider law's plastic slip to start from (None: zero, a fresh run)
        self.start_slip = None if start is None else start.slip
        # and the elastic-stick friction's stick displacement (None: zero)
        self.start_stick = None if start is None else start.stick
        self._start(q0, v0, t_start, cs.theta0)
        self.snapshots = []

        def snapshot(kind, mode, state, theta, omega):
            # the particles' state at a mode end and at the end of the run: what the
            # plasticity check reads (which bonds changed basin) and what a restart needs
            snap = snapshot_from_backend(self, kind, mode, state, theta, omega)
            self.snapshots.append(snap)
            if sink is not None and hasattr(sink, "state"):
                sink.state(self.snapshots)
        rows: list[dict] = []
        pending: list[dict] = []
        status, message = Status.COMPLETED, Status.COMPLETED.message()
        corner_slot = model.slot[model.corner_particle]
        e_guard = 0.5 * model.saint_venant * math.radians(0.1) ** 2
        bar = _Progress(progress, model, self)
        # the projection is measured at each of PROJECT_AT_S, by a timer (a control interval
        # can last minutes: at load.rate_deg_s = 1e-6 the first took 131 s) or at the first
        # control instant after it, whichever comes first
        lock = threading.Lock()
        said = {"next": 0, "last": None}

        def project(i):
            with lock:
                if notify is None or said["next"] > i:
                    return
                said["next"] = i + 1
                said["last"] = self._say_projection(notify, time.perf_counter() - wall0, t_start, max_wall_s, said["last"])
        timers = [threading.Timer(at, project, args=(i,)) for i, at in enumerate(PROJECT_AT_S)]
        for timer in timers if notify is not None else ():
            timer.daemon = True
            timer.start()
        last_sample_theta = None
        max_ke_ratio = 0.0

        # stored energies are written as changes since the first sample (the rest lattice, or
        # the restart state): the pair energy is a binding energy (~ -2.4e4 J on the default
        # scene) whose absolute value says nothing to a reader
        e0: dict = {}

        def sample(theta, omega, mode, Q, aux):
            nonlocal last_sample_theta
            th_L = model.left_angle(self.q)
            stored = {COL.KE: aux[AUX["KE"]], COL.U_pair: aux[AUX["U_pair"]], COL.U_contact: aux[AUX["U_contact"]],
                      COL.U_spring: aux[AUX["U_spring"]], COL.U_gravity: aux[AUX["U_gravity"]]}
            if not e0:
                e0.update(stored)
            row = {COL.t: self.t, COL.theta_R: theta, COL.theta_L: th_L, COL.twist: theta - th_L,
                   COL.torque: aux[AUX["torque"]], COL.drive_torque: aux[AUX["drive_torque"]],
                   COL.contact_torque_left: aux[AUX["contact_torque_left"]],
                   COL.contact_torque_right: aux[AUX["contact_torque_right"]], COL.mode: mode,
                   **{k: float(v - e0[k]) for k, v in stored.items()}}
            for name, value in zip(WORK_TERMS, self.work):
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
        Q, aux = self._measure(theta, omega)
        sample(theta, omega, ctrl.mode(cs), Q, aux)
        sample_angle = model.scene.output.sample_angle if model.scene is not None else math.radians(0.05)
        last_good = (self.t, self.q.copy(), theta)  # (t, q, θ_R) of the last state that passed the checks
        clean_stop = False  # stopped at a control instant on request (signal, wall time): Q, aux are of self.t
        try:
            while not cs.finished:
                if stop.signum is not None:  # polled between compiled chunks, at a control instant
                    status = Status.INTERRUPTED
                    message = status.message(self.t, _signal_name(stop.signum))
                    clean_stop = True
                    break
                t_next = ctrl.next_control_time(cs, self.t)
                theta_a, omega = ctrl.drive(cs, self.t)
                self.segment = ctrl.segment(cs)
                self.segment_end = ctrl.angle_end_time(cs) if self.segment.end == "angle" else math.inf
                self._advance(t_next, theta_a, omega)
                theta, _ = ctrl.drive(cs, self.t)
                Q, aux = self._measure(theta, omega)
                self._check(Q, aux, e_guard)
                last_good = (self.t, self.q.copy(), theta)
                if model.guard is not None:
                    # nothing passes through a socket face unseen (issue 16): every control instant
                    breach = model.guard.breach(self.q, model.left_angle(self.q), theta)
                    if breach is not None:
                        raise Divergence(Status.GRIP_BREACH, self.t, "socket contact", breach)
                mode = ctrl.mode(cs)
                new = ctrl.update(cs, self.t, aux[AUX["torque"]], aux[AUX["drive_torque"]])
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
                    snapshot("mode_end", mode, new, theta, 0.0 if new.finished else ctrl.drive(new, self.t)[1])
                cs = new
                bar.update(self.t, mode, self.stats.steps)
                if sink is not None and pending and bar.due_checkpoint():
                    sink(pending, final=False)
                    pending = []
                if said["next"] < len(PROJECT_AT_S) and time.perf_counter() - wall0 >= PROJECT_AT_S[said["next"]]:
                    project(said["next"])
                if max_wall_s is not None and time.perf_counter() - wall0 > max_wall_s:
                    status = Status.WALL_LIMIT
                    message = status.message(self.t, "wall time", f"{max_wall_s:g} s")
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
            status, message = Status.INTERRUPTED, Status.INTERRUPTED.message(self.t, "keyboard interrupt")
        finally:
            for timer in timers:
                timer.cancel()
            bar.close(done=status is Status.COMPLETED, t=self.t)
        theta_end, omega_end = ctrl.drive(cs, self.t)
        if clean_stop and rows[-1][COL.t] < self.t:
            # the state of the final snapshot is a sample too: a resumed run (macromol run
            # --resume) continues the work integrals and stored energies from exactly there
            sample(theta_end, omega_end, ctrl.mode(cs), Q, aux)
        snapshot("final", ctrl.mode(cs), cs, theta_end, omega_end)
        self.stats.wall_s = time.perf_counter() - wall0
        result = RunResult.from_rows(rows, self, status, message, max_ke_ratio)
        result.states = self.snapshots
        if status is Status.INTERRUPTED and stop.signum is not None:
            result.stop_signal = _signal_name(stop.signum)
        if sink is not None:
            sink(pending, final=True, result=result)
        for observer in list(RUN_OBSERVERS):
            observer(self, result)
        return result

    def _say_projection(self, notify, elapsed, t_start, max_wall_s, last=None):
        """Tell the user a run will be long, from the step rate measured so far; returns the
        projection said (or ``last`` when nothing was said: short, or not twice ``last``)."""
        ctrl = self.model.controller
        total = estimated_duration(self.model)
        t = self.t  # a back end stepping in Python moves it step by step; a compiled loop per chunk
        if t > t_start:
            wall_left, bound = elapsed * max(total - t, 0.0) / (t - t_start), "~"
        else:  # not one step reported yet: at least this long per control interval still to come
            wall_left, bound = elapsed * max(total - t_start, 0.0) / ctrl.control_interval, "more than "
        if wall_left <= LONG_RUN_NOTICE_S or (last is not None and wall_left <= 2 * last):
            return last
        cap = (f"--max-wall stops it after {_duration(max_wall_s)}" if max_wall_s is not None
               else "cap it with --max-wall, or raise load.rate_deg_s / --time-scale")
        notify(f"projected wall time {'now ' if last is not None else ''}{bound}{_duration(wall_left)} (about {total:.4g} s "
               f"simulated at {math.degrees(ctrl.rate):.3g} °/s, {(t - t_start) / elapsed:.3g} s simulated per wall second "
               f"so far); {cap}")
        return wall_left

    def _check(self, Q, aux, e_guard):
        """Stop with a diagnosis on NaN/inf or on energy created by the integrator."""
        if not (np.all(np.isfinite(self.q)) and np.all(np.isfinite(self.v)) and np.all(np.isfinite(Q))):
            bad = "position" if not np.all(np.isfinite(self.q)) else "velocity" if not np.all(np.isfinite(self.v)) else "force"
            raise Divergence(Status.DIVERGED, self.t, f"{bad} became NaN or infinite")
        ke = aux[AUX["KE"]]
        w = self.work[0]
        if ke > 10.0 * (abs(w) + e_guard) + 1e3 * e_guard:
            raise Divergence(Status.DIVERGED, self.t, "kinetic energy",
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


class _Progress:
    """tqdm bar over simulated time with the current mode and steps/s; silent when disabled."""

    def __init__(self, enabled: bool, model, backend):
        self.bar = None
        self._last_ckpt = time.perf_counter()
        self._t0 = time.perf_counter()
        self._last_ui = 0.0
        if not enabled:
            return
        self.total = estimated_duration(model)
        self.bar = progress_bar(True, total=self.total, unit="s", unit_scale=False, desc=f"{backend.name}",
                                bar_format="{desc}: {percentage:3.0f}%|{bar}| t={n:.4g}/{total:.4g} s sim [{elapsed}<{remaining}{postfix}]")
        self._last = 0.0

    def update(self, t, mode, steps):
        if self.bar is None:
            return
        now = time.perf_counter()
        if now - self._last_ui < 0.2:  # redraw at most five times a second
            return
        self._last_ui = now
        if t > self.bar.total:  # the estimate was short: grow it (tqdm drops a total below n)
            self.bar.total = 1.1 * t
        self.bar.n = t
        rate = steps / max(now - self._t0, 1e-9)
        self.bar.set_postfix_str(f"mode {mode} ({MODE_NAMES[mode]}), {rate:,.0f} steps/s", refresh=False)
        self.bar.refresh()

    def due_checkpoint(self, every_s: float = 2.0) -> bool:
        now = time.perf_counter()
        if now - self._last_ckpt >= every_s:
            self._last_ckpt = now
            return True
        return False

    def close(self, done: bool = False, t: float | None = None):
        if self.bar is not None:
            if done and t is not None:
                # the total was an estimate that grew as the run went: a finished run is at 100 %
                self.bar.total = self.bar.n = t
                self.bar.refresh()
            self.bar.close()


def estimated_duration(model) -> float:
    """Rough simulated duration of the schedule: torsion angles + backlash travel + spring-back
    (an unloading returns at most the angle of the torsion before it: the elastic bound).

    Parameters
    ----------
    model : macromol.core.Model
        Its controller (segments, rate) and grip backlash.

    Returns
    -------
    float
        Simulated seconds (1.0 for a schedule at rate 0); the progress bars' total.
    """
    ctrl = model.controller
    total = 0.0
    last_angle = 0.0
    for seg in ctrl.segments:
        if seg.end == "angle":
            total += seg.angle
            last_angle = seg.angle
        elif seg.end == "contact":
            total += (1.0 if seg.mode == 1 else 2.0) * model.backlash
        else:
            total += last_angle
    return total / ctrl.rate if ctrl.rate > 0 else 1.0
