"""One interface for every integrator back end: the contract, the registry, the options.

Contract (scipy ``OdeSolver`` style): the base owns option validation, the load-schedule
controller, timing, counting, divergence checks, status, sampling and writing (the run loop
is :mod:`macromol.backends.driver`, its bar and notices :mod:`macromol.backends.sinks`, how a
run ends :mod:`macromol.backends.status`, the files :mod:`macromol.runfiles`); a back end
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

To add a back end: one new module in this package. Subclass :class:`Backend`, set ``name``,
``capabilities`` (data, not branches), ``options`` (each with default, check and help), its
``colour``/``marker`` and ladders (``verify_ladder``, ``work_precision_ladder``) if the
defaults do not fit, implement the three methods, and decorate it with :func:`register`:
:func:`load_backends` finds the module by that decorator (``tests/test_new_backend.py``).
"""
from __future__ import annotations

import abc
import dataclasses
import difflib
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

from ..runfiles import Statistics
from .driver import RESUME_EVERY_S, StopSignals, drive
from .status import BackendError, Divergence, RunInterrupted, Status

__all__ = [
    "Capabilities", "Option", "Status", "Statistics", "Divergence", "BackendError", "Backend",
    "BACKENDS", "OPTIONAL_BACKENDS", "positive", "register", "get_backend", "load_backends", "WORK_TERMS", "SAMPLE_COLUMNS", "RunInterrupted",
    "parse_key_values", "load_backends", "BACKEND_MODULES", "backend_modules",
    "Ladder", "verification_ladders", "verification_full_extra",
]

# the samples' column names live in one place (core/columns.py, unit-suffixed); these
# two names stay for the readers that import them from here
from ..core.columns import SAMPLE_COLUMNS, WORK_COLUMNS as WORK_TERMS  # noqa: E402


#: a ``prepare()`` still busy after this many seconds is compiling, not loading the on-disk
#: cache (warm loads take 0.24–1 s, docs/benchmarks.md): say so then, once
COMPILE_NOTICE_AFTER_S = 1.0
#: cold compile times measured by ``macromol bench compile`` (docs/benchmarks.md), by name prefix
_COLD_COMPILE_S = {"numba-": 21.0, "scipy-": 25.0, "heyoka": 13.0}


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
            notify: Callable[[str], None] | None = None, resume_every_s: float | None = RESUME_EVERY_S):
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
            above :data:`~macromol.backends.sinks.LONG_RUN_NOTICE_S` (measured at
            :data:`~macromol.backends.sinks.PROJECT_AT_S`).
        resume_every_s : float or None
            Wall seconds between resumable snapshots (kind ``"checkpoint"``: a state snapshot
            with a sample at its instant, written through a ``sink`` with a ``state`` method)
            inside a mode, so that a run killed without warning (SIGKILL, a machine that goes
            away) loses at most this much work to ``macromol run --resume``; None: snapshots
            at mode ends only.

        Raises
        ------
        RunInterrupted
            After SIGINT or SIGTERM (when their handlers were Python's defaults): the run
            stopped at the next control instant, its result (status ``interrupted``) went to
            ``sink``, and the exception carries it.
        """
        stop = StopSignals()
        with stop:
            result = drive(self, stop, sink, progress, max_wall_s, start, notify, resume_every_s)
        stop.redeliver(result)
        return result
