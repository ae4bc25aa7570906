"""Work–precision sweeps: each back end's one accuracy knob against the error and the wall time it buys.

Contract: :func:`work_precision` sweeps every requested back end's knob (:data:`KNOB_RANGES`)
on one case, as Dask tasks (:func:`macromol.sweeps.run_tasks`), against a reference run that
is itself checked by a second, independent tight run; each finished point is written at once
(``points/…json`` + samples), the CSV and JSON tables are rewritten atomically after every
point, and :func:`plot_work_precision` draws error against wall time, log–log, one line per
back end. Point files are reused on a re-run with the same case and settings, so an
interrupted sweep continues where it stopped.

The case (:data:`SWEEP_OVERRIDES`, documented in ``docs/benchmarks.md``): the scene's
schedule shrunk to +0.3°/−0.2°/+0.1° after 0.2017° backlash at the physical rate (all nine
modes, contact, friction, the rotor; 0.65 s simulated). The backlash is not a round 0.2°:
first contact comes after 2× the backlash, the reversals' after 4×, and with 0.2° both
fell exactly on a control instant (every 0.01°), where the sign of a 1e-9 penetration
decided whether the controller saw contact one interval earlier (a 3 % jump of the curve
between two references that agree everywhere else); 0.2017° puts them a third of an
interval away. With a stiction-transition velocity of 100 mm/s — the
default 1 mm/s makes the friction a 5e8 1/s stiffness that drives the Taylor back end to
1e-8 s steps —, a sample at every control instant (0.01°: the default 0.05° leaves two
samples on the last torsion mode), a contact threshold of 1 N·m (the derived one, 0.022 N·m, sits
on the slow torque ramp of the bar dragging on the clamp faces while the drive pushes it across
the backlash — issue 16's sockets — where the explicit back end's implicit slip crossed it one
control instant before HHT and Radau: the two references differed by 3.3 %; at 1 N·m the
decision falls in the steep elastic rise and they agree to 1.0e-6, issue 22) and the scipy back
ends with ``events=False``, so that every back end solves
the same controller-sampled problem (event location moves a mode switch by up to one
control interval: several per cent of the curve on this case).

Names here avoid asv's prefixes (time_, track_, peakmem_, mem_): asv imports every module of
``benchmarks/`` while it discovers the suite.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import statistics
import time
from dataclasses import dataclass, field
from typing import Callable
from pathlib import Path

from macromol.backends import BACKENDS, get_backend
from macromol.runfiles import LEDGER_TRUST
from macromol.core.columns import COL, read_samples, write_samples
from macromol.fileio import atomic_write

__all__ = [
    "SWEEP_OVERRIDES", "KNOB_RANGES", "REFERENCE", "CHECK_REFERENCE", "CSV_COLUMNS", "PointSpec",
    "measure_point", "work_precision", "plot_work_precision", "cost_to_reach_error", "parse_range", "parse_backend_spec",
]

#: the sweep case: the short nine-mode schedule at the physical rate (see the module docstring)
SWEEP_OVERRIDES = ("load.angles_deg=[0.3,-0.2,0.1]", "grips.backlash_deg=0.2017", "contact.stiction_velocity_mm_s=100",
                   "output.sample_angle_deg=0.01", "load.contact_torque_Nm=1")

#: per back end: (option swept, values loose → tight, fixed options), each back end's own
#: (``Backend.work_precision_ladder``). "dt_factor" multiplies the back end's own default step
#: (explicit: safety × damped critical step), so it follows the lattice.
KNOB_RANGES: dict[str, tuple[str, tuple, dict]] = {
    name: (lad.option, lad.values, dict(lad.fixed)) for name, cls in BACKENDS.items() if cls.work_precision_ladder is not None
    for lad in [cls.work_precision_ladder]}
#: the reference: the tightest setting of the most accurate back end — Taylor at tol 1e-13
#: (order ~15, its ledger closes to 1e-10); checked by CHECK_REFERENCE, another method family
#: (explicit generalized-α at half its default step, itself a sweep point)
REFERENCE = ("heyoka", {"tol": 1e-13})
CHECK_REFERENCE = ("numba-explicit", {"dt_factor": 0.5})
#: a run whose energy ledger misses by more than this is ringed on the diagram and is not
#: "trusted" in the cost table (one threshold with `macromol run`'s warning)
LEDGER_FLAG = LEDGER_TRUST
#: fallback reference pair where heyoka is not installed
REFERENCE_WITHOUT_HEYOKA = (("numba-explicit", {"dt_factor": 0.5}), ("numba-hht", {"dt": 2.5e-6}))

CSV_COLUMNS = ("lattice", "backend", "knob", "value", "setting", "status", "error", "residual_twist_error_deg",
               "energy_residual_rel", "wall_s", "cpu_s", "wall_s_all", "timed_runs", "compile_s", "steps",
               "force_evaluations", "simulated_s", "reproducible", "message")

#: a run whose warm-up takes longer than this is timed on the warm-up itself (no repeats):
#: at that length the warm-up effects (caches, JIT) are far below the machine's noise
LONG_RUN_S = 60.0


@dataclass(frozen=True)
class PointSpec:
    """One sweep point: everything a worker needs, picklable.

    Parameters
    ----------
    scene, lattice : str
    overrides : tuple of str
        Scene overrides (``key=value``).
    backend : str
    knob : str
        The option swept (``dt_factor`` for the explicit back end's ``dt``).
    value : float
    fixed : dict
        Other back-end options held fixed.
    repeats : int
        Timed runs after the warm-up (fewer when the budget ``timing_budget_s`` is spent).
    timing_budget_s : float
        Wall time after which no further timed repeat starts.
    max_wall_s : float
        Cap of one run; a run that reaches it is recorded with status ``wall-limit``.
    folder : str
        Where the point's record and samples are written.
    reference : str or None
        Samples file of the reference; the worker computes the errors itself.
    """

    scene: str
    lattice: str
    overrides: tuple
    backend: str
    knob: str
    value: float
    fixed: dict = field(default_factory=dict)
    repeats: int = 3
    timing_budget_s: float = 60.0
    max_wall_s: float = 900.0
    folder: str = "."
    reference: str | None = None

    @property
    def setting(self) -> str:
        return f"{self.knob}={self.value:g}"

    def options(self) -> dict:
        return {**self.fixed, self.knob: self.value}

    def key(self) -> str:
        """Hash of what determines a completed result (not the timing budget, the wall cap or the folder)."""
        payload = json.dumps([self.scene, self.lattice, list(self.overrides), self.backend, self.knob, self.value,
                              sorted(self.fixed.items())], default=str)
        return hashlib.sha1(payload.encode()).hexdigest()[:12]

    def path(self, suffix: str) -> Path:
        """The point's file with ``suffix`` (``.json``, ``.parquet``); the setting's dots stay in the name."""
        fixed = "".join(f",{k}={v}" for k, v in sorted(self.fixed.items()))
        return Path(self.folder) / "points" / self.lattice / f"{self.backend}-{self.setting}{fixed}{suffix}"


def _atomic_write_text(path: Path, text: str) -> None:
    atomic_write(Path(path), lambda p: Path(p).write_text(text))


def _build(spec: PointSpec):
    from macromol.core import build_model, load_scene

    return build_model(load_scene(spec.scene, overrides=list(spec.overrides), lattice=spec.lattice))


def _resolve_options(cls, model, spec: PointSpec) -> tuple[dict, float | None]:
    """The options the back end gets (``dt_factor`` becomes a ``dt`` from the back end's own
    default) and, when that took a probe instance, the probe's ``prepare()`` time — then the
    first, compiling one of this process."""
    opts = spec.options()
    factor = opts.pop("dt_factor", None)
    if factor is None:
        return opts, None
    probe = cls(model, **opts)
    first = probe.prepare()
    opts["dt"] = factor * probe.dt
    return opts, first


def measure_point(spec: PointSpec) -> dict:
    """Run one sweep point: warm-up, timed repeats, errors against the reference; write it.

    The warm-up is the first run of this back end in this process (its ``prepare`` time is
    the compile time reported). Timed runs are fresh back-end instances on the same model;
    the time is the median of their ``wall_s`` (run only, compile excluded) and of their CPU
    time. The runs are deterministic: ``reproducible`` says whether every timed run ended
    on the same torque as the warm-up (bit for bit).

    Returns
    -------
    dict
        The point's record (keys :data:`CSV_COLUMNS`, plus ``options``, ``key``, ``samples``).
    """
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    cached = _load_cached(spec)
    if cached is not None:
        return cached
    model = _build(spec)
    cls = get_backend(spec.backend)
    opts, probe_compile_s = _resolve_options(cls, model, spec)
    runs, cpu = [], []
    warm = cls(model, **opts)
    compile_s = warm.prepare() if probe_compile_s is None else probe_compile_s + warm.prepare()
    c0 = time.process_time()
    result = warm.run(max_wall_s=spec.max_wall_s)
    warm_cpu = time.process_time() - c0
    reproducible = True
    if result.ok and result.statistics["wall_s"] >= LONG_RUN_S:
        runs, cpu = [result.statistics["wall_s"]], [warm_cpu]
    elif result.ok:
        spent = 0.0
        for _ in range(max(1, spec.repeats)):
            b = cls(model, **opts)
            b.prepare()
            c0 = time.process_time()
            r = b.run(max_wall_s=spec.max_wall_s)
            cpu.append(time.process_time() - c0)
            runs.append(r.statistics["wall_s"])
            spent += r.statistics["wall_s"]
            reproducible &= bool(r.ok and r.samples[COL.torque].iloc[-1] == result.samples[COL.torque].iloc[-1]
                                 and len(r.samples) == len(result.samples))
            if spent >= spec.timing_budget_s:
                break
    st = result.statistics
    record = {
        "lattice": spec.lattice, "backend": spec.backend,
        "knob": "dt" if spec.knob == "dt_factor" else spec.knob,
        "value": float(opts.get("dt", spec.value)) if spec.knob == "dt_factor" else float(spec.value),
        "setting": spec.setting, "status": result.status,
        "error": math.nan, "residual_twist_error_deg": math.nan,
        "energy_residual_rel": float(result.energy_residual_rel()) if len(result.samples) > 1 else math.nan,
        "wall_s": statistics.median(runs) if runs else float(st["wall_s"]),
        "cpu_s": statistics.median(cpu) if cpu else warm_cpu,
        "wall_s_all": ";".join(f"{w:.4g}" for w in runs),
        "timed_runs": len(runs), "compile_s": float(compile_s), "steps": int(st["steps"]),
        "force_evaluations": int(st["force_evaluations"]),
        "simulated_s": float(result.samples[COL.t].iloc[-1]), "reproducible": reproducible,
        "message": result.message, "options": {k: v for k, v in opts.items()}, "key": spec.key(),
        "max_wall_s": spec.max_wall_s,
    }
    samples_path = spec.path(".parquet")
    atomic_write(samples_path, lambda p: write_samples(result.samples, p))
    record["samples"] = str(samples_path)
    if spec.reference is not None and result.ok:
        record.update(errors_against(result.samples, spec.reference))
    _atomic_write_text(spec.path(".json"), json.dumps(record, indent=2, default=str))
    return record


def _load_cached(spec: PointSpec) -> dict | None:
    """A point written by an earlier sweep with the same key (and errors against the same reference)."""
    path = spec.path(".json")
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    if record.get("key") != spec.key() or not Path(record.get("samples", "")).exists():
        return None
    # a run stopped by its wall cap is retried under a longer cap
    if record["status"] == "wall-limit" and spec.max_wall_s > record.get("max_wall_s", math.inf):
        return None
    if spec.reference is not None and record["status"] == "completed":
        record.update(errors_against(read_samples(record["samples"]), spec.reference))
    return record


def errors_against(samples, reference_path: str) -> dict:
    """The three error figures of a run against the reference samples.

    ``error``: torque–twist L2 distance relative to the reference's peak torque
    (:func:`macromol.core.curves.curve_distance`); ``residual_twist_error_deg``: difference
    of the residual twist after the last unloading [°].
    """
    from macromol.core.curves import curve_distance, curve_figures

    ref = read_samples(reference_path)
    out = {"error": float(curve_distance(samples, ref))}
    fr, fs = curve_figures(ref)["residual_twist_deg"], curve_figures(samples)["residual_twist_deg"]
    last = max(set(fr) & set(fs), default=None)
    out["residual_twist_error_deg"] = abs(fs[last] - fr[last]) if last is not None else math.nan
    return out


def parse_range(text: str) -> tuple[str, tuple]:
    """``BACKEND=V1,V2,…`` → (backend, values); the one-line error names what is wrong."""
    if "=" not in text:
        raise ValueError(f"--range {text!r} is not BACKEND=V1,V2,... (e.g. numba-hht=1e-2,1e-4)")
    name, values = text.split("=", 1)
    get_backend(name)
    try:
        vals = tuple(float(v) for v in values.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"--range {text!r}: values must be numbers separated by commas") from None
    if not vals or not all(v > 0 and math.isfinite(v) for v in vals):
        raise ValueError(f"--range {text!r}: values must be finite numbers > 0")
    return name, vals


def knob_range(name: str, override: tuple | None = None) -> tuple[str, tuple, dict]:
    """(option, values loose → tight, fixed options) of a back end; a back end without an entry gets one from its knob."""
    lad = get_backend(name).work_precision_ladder_or_default()
    knob, values, fixed = lad.option, lad.values, lad.fixed
    if override is not None:
        values = tuple(sorted(override, reverse=True))
    return knob, values, dict(fixed)


def _refusal(name: str, scene, lattices, case) -> str | None:
    """Why back end ``name`` refuses the swept scene at ``prepare()`` (its module's
    ``unsupported(model)``, lammps), or None; checked on each lattice's model."""
    import sys

    from macromol.core import build_model, load_scene

    check = getattr(sys.modules[get_backend(name).__module__], "unsupported", None)
    if check is None:
        return None
    for lat in lattices:
        reason = check(build_model(load_scene(scene, overrides=list(case), lattice=str(lat))))
        if reason is not None:
            return f"{name} cannot run this scene: {reason}"
    return None


def _knob_of(name: str, opts: dict) -> str:
    """The accuracy option among a reference's options (its back end's knob, or dt / dt_factor)."""
    candidates = [k for k in ("dt_factor", "dt", get_backend(name).capabilities.knob) if k in opts]
    if not candidates:
        raise ValueError(f"reference {name}:{','.join(f'{k}={v}' for k, v in opts.items())} sets no accuracy knob; "
                         f"allowed: {get_backend(name).capabilities.knob}, dt or dt_factor")
    return candidates[0]


def parse_backend_spec(text: str) -> tuple[str, dict]:
    """``BACKEND:KEY=VALUE[,KEY=VALUE…]`` → (back end, options), validated against the back end."""
    from macromol.backends.base import parse_key_values

    name, _, rest = text.partition(":")
    cls = get_backend(name.strip())
    opts = parse_key_values(filter(None, (i.strip() for i in rest.split(","))), what=f"--reference {text!r}:")
    checked = {k: v for k, v in opts.items() if k != "dt_factor"}
    cls.validate_options(checked)  # unknown option or bad value: the back end's own one-line error
    _knob_of(cls.name, opts)
    return cls.name, opts


def switches_at_events(name: str, options: dict) -> bool:
    """Does this run decide the schedule's contact / zero-torque switches at located events
    (scipy with ``events = true``, their default) rather than at control instants (every other
    back end, and scipy with ``events = false``, as the sweep's scipy points run)?"""
    cls = get_backend(name)
    if "events" not in cls.options:
        return False
    resolved = cls.validate_options({k: v for k, v in options.items() if k in cls.options})
    return bool(resolved["events"])


def _check_switching(runs: dict, swept: dict, insist: bool) -> list[str]:
    """Refuse a reference or check whose mode switches fall elsewhere than the swept points' (issue 20).

    ``runs``: {label: (back end, options)} of the reference and its check; ``swept``: {back end:
    fixed options} of the sweep. A run that locates the switches at events while the points
    switch at control instants (or the reverse) differs from them by up to one control interval
    at every switch — the 3.9 % floor that hid every point of a sweep against
    ``scipy-radau:rtol=1e-9``. Raises ValueError unless ``insist``; returns the warnings then.
    """
    point_events = {name: switches_at_events(name, fixed) for name, fixed in swept.items()}
    out = []
    for label, (name, opts) in runs.items():
        mine = switches_at_events(name, opts)
        other = sorted(n for n, ev in point_events.items() if ev != mine)
        if not other:
            continue
        how = "at located events (events = true)" if mine else "at control instants"
        theirs = "at control instants" if mine else "at located events"
        spec = f"{name}:" + ",".join(f"{k}={v}" for k, v in {**opts, **({'events': 'false'} if mine else {})}.items())
        text = (f"--{label} {name} decides the mode switches {how}, the swept points of {', '.join(other)} {theirs}: "
                f"their curves differ by up to one control interval at every switch, so the sweep would measure that, "
                f"not the integration error")
        if not insist:
            raise ValueError(f"{text}; allowed: the same switching ({spec if mine else 'events=false on the swept scipy back ends'}), "
                             f"or --insist to sweep anyway")
        out.append(text + " (--insist)")
    return out


def unresolved_warnings(references: dict, records: list[dict], runs: dict) -> list[str]:
    """Per lattice: a warning when the reference–check distance exceeds the errors the sweep measured.

    Points below that distance are not resolved: the reference is not known to that accuracy.
    The likely cause named: the two switch at different places (events on one side only), or
    the check is not converged.
    """
    out = []
    for lat, ref in references.items():
        d = ref.get("distance")
        errs = [r["error"] for r in records if r["lattice"] == str(lat) and r["status"] == "completed"
                and math.isfinite(r["error"]) and r["error"] > 0]
        if d is None or not math.isfinite(d) or not errs or d <= min(errs):
            continue
        below = sum(e < d for e in errs)
        (rn, ro), (cn, co) = runs["reference"], runs["check-reference"]
        cause = ("the reference and its check switch modes differently (events on one side only)"
                 if switches_at_events(rn, ro) != switches_at_events(cn, co) else
                 "the check (or the reference) is not converged, or a mode switch falls one control instant apart")
        out.append(f"lattice {lat}: the reference and its check differ by {d:.3g}, more than {below} of the {len(errs)} "
                   f"errors measured (down to {min(errs):.3g}): those are not resolved; likely cause: {cause}")
    return out


def _reference_pair(backends_available) -> tuple:
    if "heyoka" in backends_available:
        return REFERENCE, CHECK_REFERENCE
    return REFERENCE_WITHOUT_HEYOKA


def _write_tables(folder: Path, records: list[dict]) -> dict:
    """CSV + JSON of this sweep's points and the points of other lattices already in the folder's table."""
    path = folder / "work_precision.json"
    mine = {r["lattice"] for r in records}
    kept = []
    if path.exists():
        try:
            kept = [r for r in json.loads(path.read_text()) if r.get("lattice") not in mine]
        except (json.JSONDecodeError, TypeError):
            kept = []
    records = kept + list(records)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), extrasaction="ignore")
    w.writeheader()
    for r in sorted(records, key=lambda r: (r["lattice"], r["backend"], -r["value"])):
        w.writerow(r)
    _atomic_write_text(folder / "work_precision.csv", buf.getvalue())
    _atomic_write_text(folder / "work_precision.json", json.dumps(records, indent=2, default=str))
    return {"csv": str(folder / "work_precision.csv"), "json": str(folder / "work_precision.json")}


def work_precision(scene: str = "reversed-torsion", lattices=("16", "63"), backends=None, folder="runs/bench/work-precision",
                   overrides=(), ranges: dict | None = None, scheduler=None, n_workers: int = 2, repeats: int = 3,
                   timing_budget_s: float = 60.0, max_wall_s: float = 900.0, progress: bool = True,
                   use_sweep_case: bool = True, reference: tuple | None = None, check_reference: tuple | None = None,
                   on_run: Callable[[int, int], None] | None = None, insist: bool = False) -> dict:
    """Sweep each back end's knob on each lattice against a checked reference; write tables and figures.

    Parameters
    ----------
    scene : str
        Bundled scene name or TOML path.
    lattices : sequence of str
    backends : sequence of str, optional
        Default: every registered back end.
    folder : path
        Output folder (``work_precision.csv``, ``.json``, ``work_precision_<lattice>.png``,
        ``reference_<lattice>.json``, ``points/``).
    overrides : sequence of str
        Scene overrides added after :data:`SWEEP_OVERRIDES`.
    ranges : dict, optional
        {back end: values} replacing :data:`KNOB_RANGES` values.
    scheduler, n_workers
        See :func:`macromol.sweeps.run_tasks`.
    repeats, timing_budget_s, max_wall_s
        See :class:`PointSpec`.
    on_run : callable, optional
        ``on_run(done, total)`` after each finished run (references and points): what moves
        the bar of a caller that runs the sweep as one of its parts (``macromol report``).
    use_sweep_case : bool
        Apply :data:`SWEEP_OVERRIDES` (the documented case); False sweeps the scene as it is.
    reference, check_reference : (str, dict), optional
        (back end, options) of the reference and of its independent check; default
        :data:`REFERENCE` and :data:`CHECK_REFERENCE`. One that decides the mode switches
        elsewhere than the swept points (located events against control instants) is refused
        (ValueError) unless ``insist``.
    insist : bool
        Sweep against such a reference anyway (its warning is in ``warnings``).

    Returns
    -------
    dict
        ``records`` (one per point), ``references`` (per lattice: the two reference runs and
        their distance), ``cost_to_reach_error``, ``outputs``, ``warnings`` (a refused-but-insisted
        reference; per lattice, a reference–check distance above measured errors).
    """
    from macromol.sweeps import run_tasks

    names = list(backends) if backends else sorted(BACKENDS)
    for n in names:
        get_backend(n)
    ranges = ranges or {}
    case0 = (*(SWEEP_OVERRIDES if use_sweep_case else ()), *overrides)
    refused = {n: r for n in names if (r := _refusal(n, scene, lattices, case0)) is not None}
    if backends:
        for n, reason in refused.items():  # asked for by name: say why not, in one line
            raise ValueError(f"--backends {n}: {reason}")
    # every registered one: those that cannot express the scene (lammps: elastic-stick friction) stay out
    names = [n for n in names if n not in refused]
    for n in ranges:
        if n not in names:
            raise ValueError(f"--range {n}=...: back end {n!r} is not in the sweep; swept: {', '.join(names)}")
    folder = Path(folder)
    case = (*(SWEEP_OVERRIDES if use_sweep_case else ()), *overrides)
    from macromol.core import load_scene

    for lat in lattices:  # bad scene, lattice or override: one line here, not a traceback from a worker
        load_scene(scene, overrides=list(case), lattice=str(lat))
    default_ref, default_chk = _reference_pair(BACKENDS)
    (ref_name, ref_opts), (chk_name, chk_opts) = reference or default_ref, check_reference or default_chk
    runs = {"reference": (ref_name, ref_opts), "check-reference": (chk_name, chk_opts)}
    warnings = _check_switching(runs, {n: knob_range(n, ranges.get(n))[2] for n in names}, insist)
    # only now: a refused command leaves no empty folder behind (issue 21: the test suite left
    # an empty runs/bench/work-precision/ in the checkout)
    folder.mkdir(parents=True, exist_ok=True)

    def spec(lattice, backend, knob, value, fixed, reference=None, reps=repeats):
        return PointSpec(scene, str(lattice), tuple(case), backend, knob, float(value), dict(fixed), reps,
                         timing_budget_s, max_wall_s, str(folder), reference)

    # phase 1: the two references of every lattice (timed once: they are not on the diagram)
    ref_specs = []
    for lat in lattices:
        for name, opts in ((ref_name, ref_opts), (chk_name, chk_opts)):
            knob = _knob_of(name, opts)
            fixed = {k: v for k, v in opts.items() if k != knob}
            ref_specs.append(spec(lat, name, knob, opts[knob], fixed, reps=1))
    n_runs = len(ref_specs) + len(lattices) * sum(len(knob_range(n, ranges.get(n))[1]) for n in names)
    done = [0]

    def ran(_i, _record):
        done[0] += 1
        if on_run is not None:
            on_run(done[0], n_runs)
    ref_records = run_tasks(measure_point, ref_specs, scheduler=scheduler, progress=progress, n_workers=n_workers,
                            on_result=ran, description="references")
    references = {}
    for i, lat in enumerate(lattices):
        primary, check = ref_records[2 * i], ref_records[2 * i + 1]
        if primary["status"] != "completed":
            raise ValueError(f"reference {ref_name} {primary['setting']} on lattice {lat} did not complete: {primary['message']}")
        agree = errors_against(read_samples(check["samples"]), primary["samples"]) \
            if check["status"] == "completed" else {"error": math.nan, "residual_twist_error_deg": math.nan}
        references[str(lat)] = {
            "reference": {k: primary[k] for k in ("backend", "setting", "wall_s", "steps", "energy_residual_rel", "samples")},
            "check": {k: check[k] for k in ("backend", "setting", "status", "wall_s", "steps", "energy_residual_rel", "samples")},
            "distance": agree["error"], "residual_twist_difference_deg": agree["residual_twist_error_deg"],
        }
        _atomic_write_text(folder / f"reference_{lat}.json", json.dumps(references[str(lat)], indent=2, default=str))

    # phase 2: the sweep points, each measuring its own error against its lattice's reference
    specs = []
    for lat in lattices:
        ref_path = references[str(lat)]["reference"]["samples"]
        for name in names:
            knob, values, fixed = knob_range(name, ranges.get(name))
            specs.extend(spec(lat, name, knob, v, fixed, reference=ref_path) for v in values)
    records: list[dict] = []
    outputs = {}

    def keep(_i, record):  # written as they finish: an interrupted sweep keeps its points
        records.append(record)
        outputs.update(_write_tables(folder, records))
        ran(_i, record)

    run_tasks(measure_point, specs, scheduler=scheduler, progress=progress, n_workers=n_workers,
              on_result=keep, description="work-precision")
    # the table in the sweep's own order, whatever order the workers finished in
    order = {s.path(".parquet").as_posix(): i for i, s in enumerate(specs)}
    records.sort(key=lambda r: order.get(Path(r["samples"]).as_posix(), 0))
    outputs.update(_write_tables(folder, records))
    warnings += unresolved_warnings(references, records, runs)
    for lat in lattices:
        mine = [r for r in records if r["lattice"] == str(lat)]
        title = f"{scene}, lattice {lat} (sweep case: docs/benchmarks.md)"
        if any(w.startswith(f"lattice {lat}:") for w in warnings):
            title += "\nWARNING: the reference and its check differ by more than some errors: those are not resolved"
        outputs[f"figure_{lat}"] = plot_work_precision(mine, folder / f"work_precision_{lat}.png", references[str(lat)], title)
        outputs[f"figure_{lat}_cpu"] = plot_work_precision(mine, folder / f"work_precision_{lat}_cpu.png",
                                                           references[str(lat)], title, time_key="cpu_s")
    table = cost_to_reach_error(json.loads((folder / "work_precision.json").read_text()))  # every lattice in the folder
    _atomic_write_text(folder / "cost_to_reach_error.json", json.dumps(table, indent=2, default=str))
    outputs["cost_to_reach_error"] = str(folder / "cost_to_reach_error.json")
    return {"records": records, "references": references, "cost_to_reach_error": table, "outputs": outputs,
            "warnings": warnings}


def cost_to_reach_error(records: list[dict], thresholds=(1e-2, 1e-3)) -> list[dict]:
    """Per lattice and back end: the least measured wall time of a point whose error is ≤ each threshold.

    Measured, not interpolated: the figure is the cheapest swept setting that reached the
    error, so it is an upper bound of the true time-to-error (``loosest_reached`` says the
    loosest setting swept already did, i.e. the bound may be loose). ``ledger_residual_at_*``
    is the chosen point's own energy-ledger residual; ``*_trusted`` repeat the choice among
    the points whose ledger also closes to :data:`LEDGER_FLAG`.
    """
    out = []
    groups: dict = {}
    for r in records:
        groups.setdefault((r["lattice"], r["backend"]), []).append(r)
    for (lat, name), rows in sorted(groups.items()):
        done = [r for r in rows if r["status"] == "completed" and math.isfinite(r["error"])]
        row = {"lattice": lat, "backend": name, "compile_s": max((r["compile_s"] for r in rows), default=math.nan),
               # error 0: the point is the reference run itself (a sweep point of its back end)
               "min_error": min((r["error"] for r in done if r["error"] > 0), default=math.nan)}
        loosest = max(done, key=lambda r: r["value"], default=None)
        for thr in thresholds:
            hits = [r for r in done if r["error"] <= thr]
            best = min(hits, key=lambda r: r["wall_s"], default=None)
            tag = f"{thr:g}"
            row[f"wall_s_to_{tag}"] = best["wall_s"] if best else math.nan
            row[f"setting_to_{tag}"] = best["setting"] if best else None
            # the point's own energy balance: a small torque error with a broken ledger is luck
            row[f"ledger_residual_at_{tag}"] = best.get("energy_residual_rel", math.nan) if best else math.nan
            # CPU time of the cheapest point by CPU (the machine may be shared: wall counts others' load)
            best_cpu = min(hits, key=lambda r: r.get("cpu_s", math.nan), default=None)
            row[f"cpu_s_to_{tag}"] = best_cpu.get("cpu_s", math.nan) if best_cpu else math.nan
            row[f"loosest_reached_{tag}"] = bool(loosest is not None and loosest["error"] <= thr)
            # the same among points whose own ledger also closes (|residual| ≤ LEDGER_FLAG)
            trusted = [r for r in hits if abs(r.get("energy_residual_rel", math.nan)) <= LEDGER_FLAG]
            best_trusted = min(trusted, key=lambda r: r["wall_s"], default=None)
            row[f"wall_s_to_{tag}_trusted"] = best_trusted["wall_s"] if best_trusted else math.nan
            row[f"cpu_s_to_{tag}_trusted"] = best_trusted.get("cpu_s", math.nan) if best_trusted else math.nan
            row[f"setting_to_{tag}_trusted"] = best_trusted["setting"] if best_trusted else None
        out.append(row)
    return out


def plot_work_precision(records: list[dict], path, reference: dict | None = None, title: str = "",
                        time_key: str = "wall_s") -> str:
    """Write the work–precision diagram of one lattice's points (:func:`macromol.plots.work_precision_figure`).

    ``time_key``: ``"wall_s"`` (the median wall time of the run, compile excluded) or
    ``"cpu_s"`` (its CPU time: on a shared machine the wall time also counts other load).
    Returns the PNG's path; the file is replaced atomically.
    """
    import matplotlib.pyplot as plt
    import pandas as pd

    from macromol.plots import work_precision_figure

    lattice = records[0]["lattice"] if records else ""
    refs = {lattice: reference} if reference is not None else None
    fig = work_precision_figure(pd.DataFrame(records), references=refs, time_key=time_key, title=title)
    path = Path(path)
    atomic_write(path, lambda p: fig.savefig(p, dpi=120, format="png"))
    plt.close(fig)
    return str(path)
