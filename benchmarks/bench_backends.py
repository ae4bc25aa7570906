"""Per back end: compile time, one step, the full 16-particle schedule (time, peak memory), and
the error against a reference next to the timings, so an accuracy regression shows beside a
speed one.

Compilation happens in ``setup`` and is timed apart (``time_compile``, ``timeraw_compile_*``):
the step and run timings never include it.
"""
from __future__ import annotations

from .common import (ALL_BACKENDS, LATTICES, Benchmark, build_model, require_backend, require_scene, require_xslow,
                     stability_limited)

#: the case of the accuracy track: the reversed schedule shrunk to +0.06°/−0.04°/+0.02° after
#: 0.04° backlash at the physical rate (all nine modes, contact, friction; 0.13 s simulated),
#: stiction transition 100 mm/s and each back end at its default knob with the fixed options of its
#: work–precision ladder (scipy without event location), as in the sweep (docs/benchmarks.md)
ACCURACY_OVERRIDES = ("load.angles_deg=[0.06,-0.04,0.02]", "grips.backlash_deg=0.04", "contact.stiction_velocity_mm_s=100")


def _backend(name, model, **options):
    return require_backend(name)(model, **options)


class Compile(Benchmark):
    """``prepare()`` of a fresh back end on a built model, in this process (in-memory caches cleared where possible)."""

    params = [list(ALL_BACKENDS), list(LATTICES)]
    param_names = ["backend", "lattice"]
    number = 1
    repeat = 3
    warmup_time = 0.0

    def setup(self, backend, lattice):
        require_backend(backend)
        self.model = build_model(lattice)
        require_scene(backend, self.model)
        if backend == "heyoka":
            import heyoka

            heyoka.llvm_state.clear_memcache()  # else every repeat after the first is a cache hit

    def time_compile(self, backend, lattice):
        _backend(backend, self.model).prepare()


class CompileFreshProcess(Benchmark):
    """Compile time as a new process pays it: imports and model built untimed, then ``prepare()``.

    ``warm``: the on-disk caches (Numba ``cache=True``, heyoka's disk cache) of earlier runs;
    ``cold``: empty caches in a temporary folder (full JIT; long: MACROMOL_BENCH_XSLOW=1).
    """

    params = [list(ALL_BACKENDS), ["16"], ["warm", "cold"]]
    param_names = ["backend", "lattice", "cache"]
    number = 1
    repeat = 1
    timeout = 900.0

    def setup(self, backend, lattice, cache):
        require_backend(backend)
        require_scene(backend, build_model(lattice))
        if cache == "cold":
            require_xslow("cold JIT of every kernel")

    def timeraw_compile(self, backend, lattice, cache):
        from macromol.benchmarks.compile_times import child_setup

        return "cls(model).prepare()", child_setup(backend, lattice, cache)


class Step(Benchmark):
    """One step of each back end on the clamped lattice, twisting (its typical step size there).

    Fixed-step back ends: one step at their dt (explicit: its default, HHT: 1e-5 s). Adaptive
    ones: the stretch of one average step, measured in ``setup`` over one control interval
    at the default knob. ``track_steps_per_control_interval`` records that step count.
    """

    params = [list(ALL_BACKENDS), list(LATTICES)]
    param_names = ["backend", "lattice"]

    def setup(self, backend, lattice):
        cls = require_backend(backend)
        if stability_limited(cls) and lattice != "16":
            require_xslow("stability-limited back end on a large lattice")
        m = build_model(lattice, "clamped-torsion", ["load.angles_deg=[1.0]"])
        options = {"dt": 1e-5} if backend == "numba-hht" else {}
        self.b = b = cls(m, **options)
        b.prepare()
        q0, v0 = m.initial_state()
        b._start(q0, v0, 0.0, 0.0)
        self.omega = m.controller.rate
        interval = m.controller.control_interval
        s0 = b.stats.steps
        b._advance(b.t + interval, 0.0, self.omega)
        self.steps_per_interval = max(b.stats.steps - s0, 1)
        self.h = getattr(b, "dt", None) or interval / self.steps_per_interval

    def time_step(self, backend, lattice):
        b = self.b
        b._advance(b.t + self.h, self.omega * b.t, self.omega)

    def track_steps_per_control_interval(self, backend, lattice):
        return self.steps_per_interval

    track_steps_per_control_interval.unit = "steps"


class FullSchedule(Benchmark):
    """The nine-mode reversed-torsion schedule of the bundled scene, numba-hht at its default tol."""

    params = [["16", "63"]]
    param_names = ["lattice"]
    number = 1
    repeat = 1
    timeout = 600.0

    def setup(self, lattice):
        if lattice != "16":
            require_xslow("full schedule beyond 16 particles")
        self.model = build_model(lattice)
        _backend("numba-hht", self.model).prepare()  # compile outside the timing

    def time_full_schedule(self, lattice):
        r = _backend("numba-hht", self.model).run()
        if not r.ok:
            raise RuntimeError(r.message)

    def peakmem_full_schedule(self, lattice):
        _backend("numba-hht", self.model).run()


def _reference_runs() -> dict:
    """Samples of the accuracy reference (explicit, half its default step) and of its check (HHT, dt = 2.5e-6 s)."""
    m = build_model("16", overrides=ACCURACY_OVERRIDES)
    explicit = require_backend("numba-explicit")
    probe = explicit(m)
    probe.prepare()
    ref = explicit(m, dt=0.5 * probe.dt).run()
    check = require_backend("numba-hht")(m, dt=2.5e-6).run()
    if not (ref.ok and check.ok):
        raise RuntimeError(f"accuracy reference did not complete: {ref.message}; {check.message}")
    return {"reference": ref.samples, "check": check.samples}


class Accuracy(Benchmark):
    """Curve error (torque–twist L2 / peak) of each back end at its default knob against a reference.

    The reference is numba-explicit at half its default step on :data:`ACCURACY_OVERRIDES`
    (made once per benchmark run in ``setup_cache``); :class:`AccuracyReference` tracks its
    distance to HHT at dt = 2.5e-6 s, so a reference that drifts shows.
    """

    params = [list(ALL_BACKENDS), ["16"]]
    param_names = ["backend", "lattice"]
    timeout = 900.0

    def setup_cache(self):
        return _reference_runs()

    def setup(self, cache, backend, lattice):
        cls = require_backend(backend)
        if stability_limited(cls):
            require_xslow("stability-limited back end: minutes per run")
        self.model = build_model(lattice, overrides=ACCURACY_OVERRIDES)
        require_scene(backend, self.model)
        self.b = cls(self.model, **cls.work_precision_ladder_or_default().fixed)
        self.b.prepare()

    def track_curve_error(self, cache, backend, lattice):
        from macromol.core.curves import curve_distance

        r = self.b.run()
        if not r.ok:
            raise RuntimeError(r.message)
        return curve_distance(r.samples, cache["reference"])

    track_curve_error.unit = "relative"


class AccuracyReference(Benchmark):
    """Distance between the accuracy reference and its independent check (must stay far below the tracked errors)."""

    timeout = 900.0

    def setup_cache(self):
        return _reference_runs()

    def track_reference_check(self, cache):
        from macromol.core.curves import curve_distance

        return curve_distance(cache["check"], cache["reference"])

    track_reference_check.unit = "relative"
