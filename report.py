"""``macromol report``: runs, checks and benchmarks turned into one self-contained HTML report.

Contract: :func:`make_plan` states what a report contains (scene, lattices, the high-rate
window, which checks with which :class:`~macromol.verification.records.VerifyOptions`, the
work–precision source); :func:`build_report` gets every result it needs — from disk when a
matching one is there (``macromol run`` folders, the report's own cache), computed with
progress bars otherwise — draws the figures (:mod:`macromol.plots`), writes each as PNG and
SVG, and writes ``report.html`` with every figure embedded (base64) and the tables. Every
file is written atomically; a second build with the same plan recomputes nothing.
"""
from __future__ import annotations

import base64
import dataclasses
import hashlib
import html
import json
import math
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .fileio import atomic_write as _atomic_write_bytes, json_default as _jsonable, versions
from .runfiles import RunResult, RunWriter
from .core.columns import COL, read_samples
from .core.curves import curve_figures, observed_order_nonuniform
from .core.spectra import corner_psd, free_bar_frequencies
from .verification.cases import WindowSpec, window_overrides

__all__ = ["WindowSpec", "ReportPlan", "make_plan", "build_report", "add_arguments", "run_command", "RunStore", "corner_psd",
           "free_bar_frequencies", "observed_order_nonuniform", "window_overrides", "DEFAULT_OUT"]

DEFAULT_OUT = "report"
#: the files of a finished report (what ``macromol report --overwrite`` replaces; ``cache`` stays)
REPORT_FILES = ("report.html", "tables.json", "figures")
#: where a work–precision table is looked for when --bench is not given: the default output
#: folder of ``macromol bench work-precision``
DEFAULT_BENCH = "runs/bench/work-precision"
#: the back end of the nine-mode runs (the paper's integrator: HHT, as MSC.Adams)
RUN_BACKEND = "numba-hht"
#: the scene of the yielding-law runs (slider law) shown beside the paper's in the hysteresis figure
PLASTIC_SCENE = "reversed-torsion-plastic"
#: lattices when none are given, and with --quick
FULL_LATTICES = ("16", "63", "160")
QUICK_LATTICES = ("16", "63")
#: statuses of a finished run (reusable from disk); "running", "interrupted" and "wall-limit"
#: are work in progress or cut short by the machine, not answers of the method
_FINAL = {"completed", "diverged", "newton-failed", "step-too-small", "schedule-failed", "grip-breach"}


@dataclass(frozen=True)
class ReportPlan:
    """What one report contains (built by :func:`make_plan`; fields may be replaced for tests).

    Attributes
    ----------
    scene : str
        Bundled scene name or TOML path.
    lattices : tuple of str
        Lattices of the nine-mode runs (hysteresis, energy, run statistics).
    overrides : tuple of str
        ``key=value`` scene overrides applied to every run and check.
    quick : bool
    window : WindowSpec
    window_lattices : tuple of str
        Lattices of the high-rate window runs (the spectrum).
    checks : dict
        check name → VerifyOptions (``stability``, ``convergence``, ``agreement``).
    wp_lattices : tuple of str
        Lattices of the work–precision sweep computed when no bench table is found.
    wp_ranges : dict
        back end → knob values of that sweep (the knob is the bench module's).
    wp_reference, wp_check_reference : (str, dict) or None
        Reference of that sweep and its independent check (None: the bench module's default).
    """

    scene: str
    lattices: tuple
    overrides: tuple
    quick: bool
    window: WindowSpec
    window_lattices: tuple
    checks: dict
    wp_lattices: tuple
    wp_ranges: dict
    wp_reference: tuple | None = None
    wp_check_reference: tuple | None = None


def _parse_lattices(lattices) -> tuple:
    from .core.scene import parse_lattice

    if isinstance(lattices, str):
        lattices = [x.strip() for x in lattices.split(",") if x.strip()]
    lattices = tuple(str(x) for x in lattices)
    if not lattices:
        raise ValueError("lattices = '' is not allowed: a comma-separated list such as 16,63,160 or NXxNYxNZ")
    for lat in lattices:
        try:
            parse_lattice(lat, 0.030, 0.010)
        except ValueError as exc:
            raise ValueError(f"lattices = {lat!r} is not allowed: 16, 63, 160 or a cubic NXxNYxNZ ({exc})") from None
    if len(set(lattices)) != len(lattices):
        raise ValueError(f"lattices = {','.join(lattices)!r} is not allowed: each lattice once")
    return lattices


def make_plan(scene: str = "reversed-torsion", lattices=None, quick: bool = False, overrides=()) -> ReportPlan:
    """The report's contents for a scene and lattices; ``quick`` keeps the costly parts small.

    Parameters
    ----------
    scene : str
    lattices : str or sequence of str, optional
        Default 16, 63, 160 (``quick``: 16, 63).
    quick : bool
        A complete report in a few minutes: convergence in time with ``numba-hht`` only,
        agreement of ``numba-hht`` and ``scipy-radau`` on the coarsest lattice, the
        work–precision sweep on the coarsest lattice.
    overrides : sequence of str
        Scene overrides (``--set``).

    Raises
    ------
    ValueError
        A lattice that is not allowed, or a scene that does not load.
    """
    from .core import load_scene
    from .verification.records import VerifyOptions

    lats = _parse_lattices(lattices if lattices is not None else (QUICK_LATTICES if quick else FULL_LATTICES))
    overrides = tuple(overrides)
    load_scene(scene, overrides=list(overrides))  # a bad scene or override fails here, before any run
    # the lattices are ordered coarse → fine by particle count so "finest" means the last one
    lats = tuple(sorted(lats, key=_particles))
    coarse = lats[:1]
    if quick:
        checks = {
            "stability": VerifyOptions(scene=scene, lattices=lats, overrides=overrides),
            "convergence": VerifyOptions(scene=scene, lattices=coarse, backends=("numba-hht",), overrides=overrides),
            "agreement": VerifyOptions(scene=scene, lattices=coarse, backends=("numba-hht", "scipy-radau"), overrides=overrides),
        }
    else:
        checks = {
            "stability": VerifyOptions(scene=scene, lattices=lats, overrides=overrides),
            "convergence": VerifyOptions(scene=scene, lattices=coarse, backends=("numba-hht", "numba-explicit"), overrides=overrides),
            "agreement": VerifyOptions(scene=scene, lattices=lats[:2], backends=("numba-hht", "numba-explicit", "scipy-radau"),
                                       overrides=overrides),
            # issue 16: the onset map on the two coarsest lattices (a few minutes; 160 via `verify plasticity --full`)
            "plasticity": VerifyOptions(scene=scene, lattices=lats[:2], overrides=overrides),
        }
    # quick: the two back ends the brief names, HHT's tol ladder and Radau's rtol ladder, on
    # the coarsest lattice, against the explicit method at half its step (ledger residual 3e-9
    # on 16), checked by HHT at a fixed 2.5 µs. The other way round (the bench module's pair
    # without heyoka) every point floored at 0.026, the HHT reference's own distance from the
    # explicit run. The full report keeps the bench default (heyoka at tol 1e-13).
    # (HHT at tol 1e-2 and Radau at rtol 1e-3 are left out of the quick ladder: the loosest
    # settings cost the most there — 6 s and 11 s on 16 — and sit at errors of order one)
    ranges = {"numba-hht": (1e-3, 1e-4, 1e-5, 1e-6), "scipy-radau": (1e-4, 1e-5, 1e-6)}
    ref = (("numba-explicit", {"dt_factor": 0.5}), ("numba-hht", {"dt": 2.5e-6})) if quick else (None, None)
    if not quick:
        ranges["numba-explicit"] = (1.0, 0.5)
    return ReportPlan(scene=scene, lattices=lats, overrides=overrides, quick=quick, window=WindowSpec(),
                      window_lattices=lats if quick else lats[:2], checks=checks,
                      wp_lattices=coarse if quick else lats[:2], wp_ranges=ranges,
                      wp_reference=ref[0], wp_check_reference=ref[1])


def _particles(lattice: str) -> int:
    from .core.scene import parse_lattice

    nx, ny, nz = parse_lattice(lattice, 0.030, 0.010)
    return nx * ny * nz


# ---- results on disk -------------------------------------------------------------------------------
def _canon(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=_jsonable)


def _key(obj) -> str:
    return hashlib.sha256(_canon(obj).encode()).hexdigest()[:12]


def _write_json(path: Path, payload) -> None:
    _atomic_write_bytes(Path(path), lambda p: Path(p).write_text(json.dumps(payload, indent=1, default=_jsonable)))


@dataclass
class StoredRun:
    """A run the report uses: its result, where it came from, and what it was asked for."""

    label: str
    lattice: str
    backend: str
    options: dict
    overrides: tuple
    result: RunResult
    folder: Path
    source: str  # "reused" | "computed"

    @property
    def particles(self) -> int:
        return int(self.result.metadata["particles"])

    @property
    def shape(self) -> str:
        return "×".join(str(n) for n in self.result.metadata["lattice"])


class RunStore:
    """Runs by (scene, lattice, overrides, back end, options): reused from disk when they match.

    A run on disk matches when its ``run.json`` says it finished, and its scene hash, back
    end and validated options equal the ones asked for; it is looked for in the folder
    ``macromol run`` would have written (``runs_dir/SCENE-SHAPE-BACKEND-KEY``, and the older
    ``runs_dir/SCENE-SHAPE-BACKEND``) and in the
    report's cache. New runs go to the cache only: a user's run folders are never
    overwritten.

    Parameters
    ----------
    cache_dir : path
        The report's cache (``OUT/cache``).
    runs_dir : path or None
        Where ``macromol run`` outputs are looked for.
    refresh : bool
        Recompute even when a matching run is on disk.
    progress : bool
        Show the back end's progress bar while a run is computed.
    """

    def __init__(self, cache_dir, runs_dir="runs", refresh: bool = False, progress: bool = True):
        self.cache_dir = Path(cache_dir)
        self.runs_dir = Path(runs_dir) if runs_dir is not None else None
        self.refresh = refresh
        self.progress = progress
        self.runs: list[StoredRun] = []

    def get(self, label: str, scene: str, lattice: str, overrides=(), backend: str = RUN_BACKEND, **options) -> StoredRun:
        """The run, from disk or computed now (its ``samples.parquet`` and ``run.json`` are written as it goes)."""
        from .backends import get_backend
        from .core import build_model, load_scene

        sc = load_scene(scene, overrides=list(overrides), lattice=lattice)
        cls = get_backend(backend)
        wanted = {"scene_hash": sc.hash(), "backend": cls.name,
                  "options": json.loads(_canon(cls.validate_options(dict(options))))}
        shape = "x".join(map(str, sc.lattice))
        cached = self.cache_dir / "runs" / f"{sc.name}-{shape}-{cls.name}-{_key(wanted)}"
        candidates = [cached]
        if self.runs_dir is not None:
            from .outputs import run_folder_name

            # macromol run's default folder (per scene, options and back end), then the name it
            # had before issue 21 (one folder per scene, lattice and back end)
            candidates[:0] = [self.runs_dir / run_folder_name(sc, cls, options), self.runs_dir / f"{sc.name}-{shape}-{cls.name}"]
        if not self.refresh:
            for folder in candidates:
                result = _matching_run(folder, wanted)
                if result is not None:
                    return self._keep(StoredRun(label, lattice, cls.name, dict(options), tuple(overrides), result, folder, "reused"))
        model = build_model(sc)
        backend_obj = cls(model, **options)
        writer = RunWriter(cached, backend_obj)
        sink = _ProgressSink(writer, f"{label}: {cls.name}", model) if self.progress else writer
        try:
            # the base's own bar is not used: it fails once the simulated time passes its
            # estimate (tqdm drops a total that n exceeds and its bar_format needs one)
            result = backend_obj.run(sink=sink)
        finally:
            if sink is not writer:
                sink.close()
        return self._keep(StoredRun(label, lattice, cls.name, dict(options), tuple(overrides), result, cached, "computed"))

    def _keep(self, run: StoredRun) -> StoredRun:
        self.runs.append(run)
        return run


class _ProgressSink:
    """Run sink that writes through ``RunWriter`` and moves a bar over simulated time at each checkpoint."""

    def __init__(self, writer, desc: str, model):
        from tqdm.auto import tqdm

        from .backends.sinks import estimated_duration as _estimated_duration

        self.writer = writer
        self.bar = tqdm(total=_estimated_duration(model), desc=desc, unit="s sim", leave=False,
                        bar_format="{desc}: {percentage:3.0f}%|{bar}| t={n:.4g} s sim [{elapsed}{postfix}]")

    def __call__(self, rows, final=False, result=None):
        self.writer(rows, final=final, result=result)
        if rows:
            t = float(rows[-1][COL.t])
            if t > self.bar.total:  # the duration is an estimate: the state-condition modes may last longer
                self.bar.total = 1.25 * t
            self.bar.n = t
            self.bar.set_postfix_str(f"mode {int(rows[-1][COL.mode])}", refresh=False)
            self.bar.refresh()

    def close(self):
        self.bar.close()


def _matching_run(folder: Path, wanted: dict) -> RunResult | None:
    try:
        meta = json.loads((folder / "run.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    md = meta.get("metadata") or {}
    if meta.get("status") not in _FINAL or not (folder / "samples.parquet").exists():
        return None
    if md.get("scene_hash") != wanted["scene_hash"] or md.get("backend") != wanted["backend"]:
        return None
    if json.loads(_canon(md.get("options", {}))) != wanted["options"]:
        return None
    try:
        return RunResult.load(folder)
    except (OSError, ValueError, KeyError):
        return None


def _check_records(name: str, opts, cache_dir: Path, refresh: bool) -> tuple[list[dict], dict]:
    """Records of ``CHECKS[name](opts)`` as dicts, from the cache when the same check ran with the same options.

    The key holds the options and the hash of the scene they name (an edited scene file is
    a new key); a code change is not detected — ``--refresh`` recomputes.
    """
    from .core import load_scene
    from .verification.checks import CHECKS

    if name not in CHECKS:
        raise ValueError(f"check = {name!r} is not allowed: {', '.join(CHECKS)}")
    from .verification import dynamics

    # the run checks' cases are module constants (short schedule, ladders, reference step):
    # a change to them is a different check, so they are part of the key
    cases = {k: repr(getattr(dynamics, k, None)) for k in ("SHORT_OVERRIDES", "LADDERS", "REFERENCE_DT", "DEFAULT_BACKENDS")}
    ident = {"check": name, "options": dataclasses.asdict(opts), "cases": cases,
             "scene_hash": load_scene(opts.scene, overrides=list(opts.overrides)).hash()}
    path = cache_dir / "checks" / f"{name}-{_key(ident)}.json"
    if not refresh and path.exists():
        try:
            payload = json.loads(path.read_text())
            return payload["records"], {**payload["info"], "source": "reused"}
        except (OSError, json.JSONDecodeError, KeyError):
            pass  # a damaged cache file is recomputed
    t0 = time.perf_counter()
    records = [r.as_dict() for r in CHECKS[name](opts)]
    info = {"check": name, "options": ident["options"], "wall_s": time.perf_counter() - t0,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    records = json.loads(json.dumps(records, default=_jsonable))
    _write_json(path, {"info": info, "records": records})
    return records, {**info, "source": "computed"}


# ---- work–precision ---------------------------------------------------------------------------------
_WP_COLUMNS = ("backend", "knob", "value", "error", "wall_s")


def _read_bench_table(path: Path) -> pd.DataFrame:
    df = pd.read_csv(path)
    missing = [c for c in _WP_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"bench table {str(path)!r} lacks columns {', '.join(missing)}: needs {', '.join(_WP_COLUMNS)}")
    return df


def _bench_references(table: Path) -> dict:
    """lattice → the bench sweep's reference record (``reference_<lattice>.json`` beside its CSV), where present."""
    out = {}
    for path in sorted(Path(table).parent.glob("reference_*.json")):
        try:
            out[path.stem.split("_", 1)[1]] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
    return out


def _find_bench_table(bench) -> Path | None:
    """A work–precision CSV: ``bench`` itself, or the newest ``*work*precision*.csv`` under it."""
    if bench is None:
        return None
    bench = Path(bench)
    if bench.is_file():
        return bench
    if bench.is_dir():
        found = sorted(bench.rglob("*work*precision*.csv"), key=lambda p: p.stat().st_mtime)
        return found[-1] if found else None
    return None


def _bench_sweep(plan: ReportPlan, folder: Path, progress: bool, on_run=None) -> Path:
    """Run a small ``macromol bench work-precision`` sweep into ``folder`` and return its CSV.

    The bench module's own function, serially (a shared two-core machine) with one timed
    run per point; its points are cached in ``folder/points`` and reused on a re-run.
    """
    from .benchmarks.work_precision import work_precision

    out = work_precision(plan.scene, tuple(plan.wp_lattices), tuple(plan.wp_ranges), folder, overrides=tuple(plan.overrides),
                         ranges={k: tuple(v) for k, v in plan.wp_ranges.items()}, scheduler="serial", repeats=1,
                         timing_budget_s=30.0, max_wall_s=300.0, progress=progress,
                         reference=plan.wp_reference, check_reference=plan.wp_check_reference, on_run=on_run)
    return Path(out["outputs"]["csv"])


# ---- assembly ---------------------------------------------------------------------------------------
@dataclass
class _Bar:
    """One tqdm bar over the report's parts (the back ends draw their own bar under it)."""

    total: int
    enabled: bool
    bar: object = None
    _part: float = 0.0

    def __post_init__(self):
        if self.enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, desc="report", unit="part", position=0, leave=True)

    def set_description(self, text):
        if self.bar is not None:
            self.bar.set_description(f"report: {text}")

    def step(self, text=""):
        if self.bar is not None:
            # the rest of the part (a part that advanced in fractions already has moved the bar)
            self.bar.update(1 - self._part)
            self._part = 0.0
            if text:
                self.set_description(text)

    def fraction(self, done: int, total: int, text: str = ""):
        """Move within the current part: ``done`` of its ``total`` runs are finished."""
        if self.bar is not None and total > 0:
            f = min(done / total, 1.0)
            self.bar.update(f - self._part)
            self._part = f
            if text:
                self.set_description(text)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def build_report(plan: ReportPlan, out=DEFAULT_OUT, runs_dir="runs", bench=None, refresh: bool = False,
                 progress: bool = True) -> dict:
    """Build the report of ``plan`` into ``out`` and return what was written.

    Parameters
    ----------
    plan : ReportPlan
    out : path
        Output folder: ``report.html``, ``figures/*.png|svg``, ``tables.json`` and the cache.
    runs_dir : path or None
        Folder of ``macromol run`` outputs to reuse.
    bench : path, optional
        A work–precision CSV or a folder holding one (``macromol bench work-precision``
        output); without one the report runs a small sweep of its own.
    refresh : bool
        Recompute runs and checks even when they are cached.
    progress : bool

    Returns
    -------
    dict
        ``html``, ``figures`` {name: {png, svg}}, ``tables`` (names), ``wall_s``, ``runs``,
        ``checks`` (source and wall time of each), ``work_precision_source``.
    """
    from .core import build_model, load_scene
    from . import plots

    t_start = time.perf_counter()
    out = Path(out)
    cache = out / "cache"
    figdir = out / "figures"
    store = RunStore(cache, runs_dir, refresh=refresh, progress=progress)
    n_parts = 2 * len(plan.lattices) + len(plan.window_lattices) + len(plan.checks) + 2 + 8 + ("plasticity" in plan.checks)
    bar = _Bar(n_parts, progress)
    try:
        # nine-mode runs
        full = {}
        for lat in plan.lattices:
            bar.set_description(f"nine-mode run {lat} ({RUN_BACKEND})")
            full[lat] = store.get(f"nine modes {lat}", plan.scene, lat, plan.overrides, RUN_BACKEND)
            bar.step()
        # the same schedule with the slider law (a pair law that yields; docs/model.md), beside the paper's
        plastic = {}
        for lat in plan.lattices:
            bar.set_description(f"nine-mode run {lat}, slider law ({RUN_BACKEND})")
            plastic[lat] = store.get(f"nine modes slider {lat}", PLASTIC_SCENE, lat, (), RUN_BACKEND)
            bar.step()
        # high-rate windows
        wover = window_overrides(plan.scene, plan.overrides, plan.window)
        windows = {}
        for lat in plan.window_lattices:
            bar.set_description(f"high-rate window {lat}")
            windows[lat] = store.get(f"window {lat}", plan.scene, lat, wover, RUN_BACKEND, dt=plan.window.dt)
            bar.step()
        # checks
        checks, check_info = {}, {}
        for name, opts in plan.checks.items():
            bar.set_description(f"check {name}")
            if name == "plasticity":  # its runs live in the report's cache, not in ./runs
                opts = dataclasses.replace(opts, cache_dir=str(cache / "verify"))
            checks[name], check_info[name] = _check_records(name, opts, cache, refresh)
            bar.step()
        # work–precision
        bar.set_description("work–precision")
        table_path = _find_bench_table(bench)
        if table_path is not None:
            wp_source = f"bench table {table_path}"
        else:
            table_path = _bench_sweep(plan, cache / "work-precision", progress,
                                      on_run=lambda done, total: bar.fraction(done, total, f"work–precision run {done}/{total}"))
            wp_source = (f"a small `bench work-precision` sweep run by the report ({', '.join(plan.wp_lattices)}; "
                         f"table {table_path})")
        wp = _read_bench_table(table_path)
        wp_refs = _bench_references(table_path)
        bar.step()

        # the paper's claims (verification/claims.py), from the runs above; what they add
        # (damping off, the explicit slice on the finest lattice) is kept in the cache
        bar.set_description("the paper's claims")
        claim_records, claims_wall, claim_data = _claims(plan, full, windows, wp, wp_refs, wp_source, checks, cache)
        bar.step()

        figures, captions = {}, {}
        finest = full[plan.lattices[-1]]
        flabel = _run_label(finest)

        bar.set_description("figure: hysteresis")
        curves = {_run_label(r): (r.particles, r.result.samples) for r in full.values()}
        yielding = {_run_label(r): (r.particles, r.result.samples) for r in plastic.values()}
        figures["hysteresis"] = plots.save_figure(plots.hysteresis_figure(curves, yielding), figdir, "hysteresis")
        captions["hysteresis"] = _caption_hysteresis(full, plastic)
        bar.step()

        bar.set_description("figure: raw torque")
        figures["raw_torque"] = plots.save_figure(plots.raw_torque_figure(finest.result.samples, flabel), figdir, "raw_torque")
        captions["raw_torque"] = _caption_raw(finest)
        bar.step()

        bar.set_description("figure: corner acceleration")
        wfin = windows[plan.window_lattices[-1]] if windows else None
        fig = plots.corner_acceleration_figure(finest.result.samples, f"nine-mode run, {flabel}",
                                               wfin.result.samples if wfin else None,
                                               f"high-rate window run, {_run_label(wfin)}" if wfin else "")
        figures["corner_acceleration"] = plots.save_figure(fig, figdir, "corner_acceleration")
        captions["corner_acceleration"] = _caption_acceleration(finest, wfin, plan)
        bar.step()

        bar.set_description("figure: spectrum")
        spectra, psd_info = [], []
        for lat, w in windows.items():
            spec = corner_psd(w.result.samples)
            eig = free_bar_frequencies(build_model(load_scene(plan.scene, overrides=list(plan.overrides), lattice=lat)))
            spectra.append({"label": f"window, {_run_label(w)}", "particles": w.particles, "f": spec["f"], "psd": spec["psd"],
                            "eigen_hz": eig})
            psd_info.append((w, spec, eig))
        coarse_spec = corner_psd(finest.result.samples)
        aliased = [{"label": f"nine-mode run, {flabel}, {coarse_spec['fs']:.3g} Hz samples (aliased)",
                    "f": coarse_spec["f"], "psd": coarse_spec["psd"]}]
        figures["acceleration_psd"] = plots.save_figure(plots.acceleration_psd_figure(spectra, aliased), figdir, "acceleration_psd")
        captions["acceleration_psd"] = _caption_psd(psd_info, coarse_spec)
        bar.step()

        bar.set_description("figure: energy ledger")
        residuals = {_run_label(r): (r.particles, r.result.samples) for r in full.values()}
        figures["energy_ledger"] = plots.save_figure(plots.energy_ledger_figure(finest.result.samples, flabel, residuals),
                                                     figdir, "energy_ledger")
        captions["energy_ledger"] = _caption_energy(full, finest)
        bar.step()

        bar.set_description("figure: convergence")
        space, time_recs, vib_recs, conv_text = _convergence_data(checks.get("convergence", []))
        figures["convergence"] = plots.save_figure(plots.convergence_figure(space, time_recs, vib_recs), figdir, "convergence")
        captions["convergence"] = conv_text
        bar.step()

        bar.set_description("figure: work–precision")
        figures["work_precision"] = plots.save_figure(plots.work_precision_figure(wp, references=wp_refs, source=f"lattice {', '.join(sorted(map(str, wp['lattice'].unique())))}" if "lattice" in wp else ""),
                                                      figdir, "work_precision")
        captions["work_precision"] = _caption_wp(wp, wp_source, wp_refs)
        bar.step()

        bar.set_description("figure: damping claim")
        label, (damped, undamped) = next(iter(claim_data.undamped.items()))
        eta0 = load_scene(plan.scene, overrides=list(plan.overrides)).material.eta0
        fig = plots.damping_claim_figure(damped.samples, undamped.samples, f"{label.split(',')[0]}, {_run_label(full[plan.lattices[0]])}",
                                         f"η0 = {eta0:g} Pa·s")
        figures["damping_claim"] = plots.save_figure(fig, figdir, "damping_claim")
        c6 = next(r for r in claim_records if r["case"]["claim"] == 6)
        captions["damping_claim"] = (f"The paper (l. 106): 'integration of the equations (2) is practically impossible unless "
                                     f"damping is taken into account'. Measured: {c6['figures']['measured']}. Verdict: "
                                     f"{c6['verdict']}. {c6['note']}")
        bar.step()

        if "plasticity" in checks:
            bar.set_description("figure: plasticity")
            figures["plasticity"], captions["plasticity"] = _plasticity_figure(checks["plasticity"], figdir)
            bar.step()
    finally:
        bar.close()

    from .verification.claims import claim_table

    tables = {"the paper's claims": claim_table(claim_records), **_tables(plan, store, full, checks, check_info, wp, wp_source)}
    wall = time.perf_counter() - t_start
    meta = _reproducibility(plan, full, wall, check_info, wp_source)
    tables["reproducibility"] = meta["table"]
    page = _html(plan, figures, captions, tables, meta)
    html_path = out / "report.html"
    _atomic_write_bytes(html_path, lambda p: Path(p).write_text(page, encoding="utf-8"))
    _write_json(out / "tables.json", {k: v.to_dict(orient="records") for k, v in tables.items()})
    for path in (html_path, out / "tables.json"):
        plots.publish(path)
    return {"html": str(html_path), "figures": {k: {e: str(p) for e, p in v.items()} for k, v in figures.items()},
            "tables": list(tables), "wall_s": wall,
            "runs": [{"label": r.label, "folder": str(r.folder), "source": r.source, "status": r.result.status} for r in store.runs],
            "checks": {k: {"source": v["source"], "wall_s": v["wall_s"]} for k, v in check_info.items()},
            "work_precision_source": wp_source, "claims_wall_s": claims_wall}


def _claims(plan: ReportPlan, full, windows, wp: pd.DataFrame, wp_refs: dict, wp_source: str, checks, cache: Path):
    """Records of the claims check from the report's own runs, tables and check records; its
    wall time [s]; and the filled :class:`~macromol.verification.claims.ClaimData`."""
    from .verification.claims import ClaimData, claims
    from .verification.records import VerifyOptions

    t0 = time.perf_counter()
    wl = windows.get(plan.lattices[0]) if windows else None
    data = ClaimData(plan.scene, tuple(plan.overrides), tuple(plan.lattices),
                     nine_mode={lat: r.result for lat, r in full.items()}, window=wl.result if wl is not None else None,
                     work_precision=wp.to_dict(orient="records"), wp_source=wp_source, plasticity=checks.get("plasticity"),
                     wp_floor={lat: r["distance"] for lat, r in wp_refs.items() if r.get("distance") is not None})
    opts = VerifyOptions(scene=plan.scene, lattices=tuple(plan.lattices), overrides=tuple(plan.overrides),
                         cache_dir=str(cache / "verify"))
    records = json.loads(json.dumps([r.as_dict() for r in claims(opts, data, progress=False)], default=_jsonable))
    return records, time.perf_counter() - t0, data


def _run_label(r: StoredRun | None) -> str:
    if r is None:
        return ""
    return f"{r.particles} ({r.shape})"


# ---- captions: what each figure shows, with its numbers ----------------------------------------------
def _fmt(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}g}"


def _caption_hysteresis(full, plastic=None) -> str:
    def figures_of(runs):
        parts = []
        for r in runs.values():
            f = curve_figures(r.result.samples)
            pk = ", ".join(f"mode {m}: {_fmt(v, 4)} N·m" for m, v in f["peak_torque_Nm"].items())
            res = ", ".join(f"after {m}: {_fmt(v, 3)}°" for m, v in f["residual_twist_deg"].items())
            parts.append(f"{_run_label(r)}: peak torque {pk}; residual twist {res}; loop energy {_fmt(f['loop_energy_J'])} J")
        return "; ".join(parts)

    text = ("Torque at the left grip against twist with the backlash modes (1, 4, 7) removed — the paper's Fig. 11 form "
            "(16 red, 63 blue, 160 green), numba-hht at its default tolerance. Left, the paper's law: " + figures_of(full) + ".")
    if plastic:
        text += (" Right, the same schedule with the slider law (scene reversed-torsion-plastic: not the paper's law, "
                 "eq. (3) with a rate-independent slider in every shear-carrying bond, yielding at τ_y = 90 MPa; docs/model.md): "
                 + figures_of(plastic) + ".")
    return text


def _caption_raw(r: StoredRun) -> str:
    s = r.result.samples
    spans = s.groupby(COL.mode)[COL.theta_R].agg(["min", "max"])
    bl = [f"mode {m}: {math.degrees(spans.loc[m, 'max'] - spans.loc[m, 'min']):.3g}°" for m in (1, 4, 7) if m in spans.index]
    return (f"Raw torque against the driven-grip angle θ_R for {_run_label(r)} (left), coloured by mode, and torque and θ_R "
            f"against time with the nine modes shaded (right). The torque is zero while the drive crosses the backlash "
            f"(drive travel {', '.join(bl)}).")


def _burst(s: pd.DataFrame) -> pd.Series:
    a = np.sqrt(s[COL.corner_ax] ** 2 + s[COL.corner_ay] ** 2 + s[COL.corner_az] ** 2)
    return a.groupby(s[COL.mode]).max()


def _caption_acceleration(full: StoredRun, window: StoredRun | None, plan: ReportPlan) -> str:
    pf = _burst(full.result.samples)
    text = (f"Acceleration of the corner particle (right grip, lower right-hand corner, paper Fig. 10) against time, "
            f"modes shaded and numbered. (a) the nine-mode run of {_run_label(full)} at its sample instants: largest |a| "
            f"{_fmt(pf.max())} m/s² (mode {int(pf.idxmax())}).")
    if window is not None:
        pw = _burst(window.result.samples)
        per = ", ".join(f"{m}: {_fmt(v)}" for m, v in pw.items())
        text += (f" (b) the high-rate window run of {_run_label(window)}: the same scene with its schedule shrunk to "
                 f"{plan.window.first_angle_deg:g}° first torsion and {plan.window.backlash_deg:g}° backlash at the same drive "
                 f"rate, fixed HHT step {plan.window.dt:g} s, a sample every {plan.window.sample_s * 1e6:g} µs. Largest |a| "
                 f"per mode [m/s²] — {per}.")
    return text


def _caption_psd(info, coarse) -> str:
    parts = []
    for w, spec, eig in info:
        f, P = spec["f"], spec["psd"]
        # below the lattice's lowest mode the spectrum is the envelope of the contact bursts
        # (a few hundred Hz); the peak worth naming is the vibration's, above half that mode
        band = f >= 0.5 * eig[0]
        peak = float(f[band][np.argmax(P[band])]) if band.any() else math.nan
        parts.append(f"{_run_label(w)}: sampled at {spec['fs'] / 1e3:.4g} kHz (Nyquist {spec['fs'] / 2e3:.4g} kHz), "
                     f"{spec['nperseg']} points per segment ({spec['fs'] / spec['nperseg']:.3g} Hz resolution), highest peak above "
                     f"{0.5 * eig[0] / 1e3:.3g} kHz at {peak / 1e3:.4g} kHz, rms {_fmt(spec['rms'])} m/s²; free-bar natural frequencies {eig[0] / 1e3:.3g}–"
                     f"{eig[-1] / 1e3:.4g} kHz (rug at the bottom)")
    return ("Welch power spectral density of the corner acceleration (Hann window, 50 % overlap, x + y + z), from the "
            "high-rate window runs: " + "; ".join(parts) + f". Grey: the nine-mode run's own samples at {coarse['fs']:.3g} Hz — "
            f"its band ends at {coarse['fs'] / 2:.3g} Hz, far below the lattice's lowest mode, so that spectrum is aliasing, "
            "which is why the window run is there.")


def _caption_energy(full, finest: StoredRun) -> str:
    s = finest.result.samples
    last = s.iloc[-1]
    res = []
    for r in full.values():
        ss = r.result.samples
        res.append(f"{_run_label(r)}: {_fmt(ss[COL.residual].iloc[-1])} J ({100 * r.result.energy_residual_rel():.3g} % of max W_driven)")
    return (f"Energy ledger of {_run_label(finest)} over time: changes of kinetic and stored energies and the dissipated "
            f"energies stacked, W_driven on top (max {_fmt(s[COL.W_driven].max())} J; at the end D_friction "
            f"{_fmt(last[COL.D_friction])} J, D_grip {_fmt(last[COL.D_grip])} J, D_pair {_fmt(last[COL.D_pair])} J, D_contact "
            f"{_fmt(last[COL.D_contact])} J). Below: the residual relative to the largest driven work — " + "; ".join(res) + ".")


def _convergence_data(records: list[dict]):
    from .plots import knob_series

    space_rows = [r for r in records if r["case"].get("kind") == "space" and "spacing_mm" in r["figures"]]
    extrap = next((r for r in records if r["case"].get("kind") == "space" and "spacing_mm" not in r["figures"]), None)
    time_recs = [r for r in records if r["case"].get("kind") == "time"]
    vib_recs = [r for r in records if r["case"].get("kind") == "vibration" and "nominal_order" in r["figures"]]
    space_rows.sort(key=lambda r: -r["figures"]["spacing_mm"])
    space = []
    for r in space_rows:
        f = r["figures"]
        space.append({"label": str(r["case"]["lattice"]), "spacing_mm": f["spacing_mm"],
                      "stiffness_ratio": f["stiffness_ratio_to_saint_venant"],
                      "peaks": {m: f[f"peak_torque_mode{m}_Nm"] for m in (2, 5, 8) if f"peak_torque_mode{m}_Nm" in f}})
    order = {}
    if len(space) >= 3:
        h = [s["spacing_mm"] for s in space]
        order["stiffness"] = observed_order_nonuniform(h, [s["stiffness_ratio"] for s in space])
        for m in (2, 5, 8):
            order[f"peak{m}"] = observed_order_nonuniform(h, [abs(s["peaks"].get(m, math.nan)) for s in space])
        space[0]["order"] = order
    text = "Convergence. (a) In space: "
    if space:
        text += ", ".join(f"l = {s['spacing_mm']:.3g} mm: stiffness ratio {s['stiffness_ratio']:.3g}" for s in space)
        text += f"; observed order in l {_fmt(order.get('stiffness'))} (stiffness), {_fmt(order.get('peak2'))} (mode-2 peak torque)"
        if extrap is not None:
            text += f"; first-order Richardson to l → 0: stiffness ratio {_fmt(extrap['figures'].get('stiffness_ratio_extrapolated'))}"
    text += ". Peak torques are from the verification's short reversed schedule (+1/−0.6/+0.3°). (b) In time, quasi-static: "
    for r in time_recs:
        knob, x, e = knob_series(r["figures"], "curve_error")
        text += f"{r['case']['backend']} {knob} {_fmt(x.max())}→{_fmt(x.min())}: error {_fmt(e[np.argmax(x)])}→{_fmt(e[np.argmin(x)])}; "
    text += "(c) free vibration against the exact linear solution: "
    for r in vib_recs:
        knob, x, e = knob_series(r["figures"], "torque_error")
        orders = [r["figures"].get(f"observed_order_{i}") for i in range(len(x) - 1)]
        text += (f"{r['case']['backend']} observed orders {', '.join(_fmt(o) for o in orders)} (nominal "
                 f"{r['figures']['nominal_order']}); ")
    return space, time_recs, vib_recs, text.rstrip("; ") + "."


def _switch_shift(a_path, b_path) -> float | None:
    """Largest time difference [s] between the mode switches of two runs' samples (None: not comparable).

    The controller samples the state conditions (contact, zero torque) at control
    instants, so two accurate runs can switch a control interval apart; the curve distance
    of such a pair says more about that than about either run's accuracy.
    """
    try:
        a, b = read_samples(a_path, columns=[COL.t, COL.mode]), read_samples(b_path, columns=[COL.t, COL.mode])
    except (OSError, ValueError, TypeError):
        return None
    ta = a[COL.t].to_numpy()[np.flatnonzero(np.diff(a[COL.mode].to_numpy())) + 1]
    tb = b[COL.t].to_numpy()[np.flatnonzero(np.diff(b[COL.mode].to_numpy())) + 1]
    if len(ta) != len(tb) or not len(ta):
        return None
    return float(np.max(np.abs(ta - tb)))


def _plasticity_figure(records: list, figdir: Path):
    """The plasticity figure and its caption from the check's records (verification/plasticity.py)."""
    from . import plots
    from .verification import plasticity as P

    gy = sum(P.almg6_yield_strain()) / 2
    yield_twist = math.degrees(gy * 0.030 / 0.005)  # γ = hθ/L on the 30 mm part, h = 5 mm
    laws = [P.law_curve(0, 0.75, 2), P.law_curve(2, 0.55, 2), P.law_curve(0, 0.95, 3)]
    files = plots.save_figure(plots.plasticity_figure(records, laws, yield_twist, P.PAPER_ANGLE_DEG), figdir, "plasticity")
    onset = [r for r in records if r["case"].get("part") == "onset"]
    found = [r["figures"]["onset_twist_deg"] for r in onset if r["figures"].get("onset_found")]
    text = (f"Left: the smallest twist of the part whose unloading leaves an irreversible twist (> {P.IRREVERSIBLE_DEG:g}°), "
            f"by bisection on one-way torsion with unloading, per lattice and (p, s, R); ")
    if found:
        text += (f"onset between {min(found):.3g}° and {max(found):.3g}° over {len(found)} of {len(onset)} cases, "
                 f"against the paper's +{P.PAPER_ANGLE_DEG:g}° and AlMg6's shear yield at ≈ {yield_twist:.2g}°. ")
    text += ("Middle: the law of eq. (3); a bond leaves its basin at the neighbouring unstable root, fixed by the lattice "
             "geometry for every s, p and A0. Right: the loop a large eta0 opens is a Kelvin–Voigt loop: "
             "its energy is one function of eta0 × rate, not plasticity.")
    return files, text


def _caption_wp(wp: pd.DataFrame, source: str, refs: dict) -> str:
    parts = []
    if "status" in wp.columns:
        wp = wp[wp["status"] == "completed"]
    for name, g in wp.groupby("backend"):
        g = g[np.isfinite(g["error"])]
        if g.empty:
            continue
        best = g.loc[g["error"].idxmin()]
        parts.append(f"{name}: {len(g)} settings, smallest error {_fmt(best['error'])} at {best['knob']} = {best['value']:g} "
                     f"in {_fmt(best['wall_s'])} s")
    ref_parts = []
    for lat, r in refs.items():
        text = (f"lattice {lat}: reference {r['reference']['backend']} {r['reference']['setting']}, its independent check "
                f"{r['check']['backend']} {r['check']['setting']} differs from it by {_fmt(r.get('distance'))} (dotted line)")
        shift = _switch_shift(r["reference"].get("samples"), r["check"].get("samples"))
        if shift is not None:
            text += f", its mode switches landing up to {shift * 1e3:.3g} ms from the reference's"
        ref_parts.append(text)
    ref_text = "; ".join(ref_parts)
    return (f"Work–precision: error of the torque–twist curve (L2 distance relative to the peak torque) against the run's "
            f"wall time, from {source}. " + "; ".join(parts) + ". " + (ref_text + ". " if ref_text else "")
            + "Wall times are from a shared two-core machine.")


# ---- tables -----------------------------------------------------------------------------------------
def _tables(plan, store: RunStore, full, checks, check_info, wp, wp_source) -> dict:
    t = {}
    rows = []
    for r in store.runs:
        st, res = r.result.statistics, r.result
        opts = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.options.items()) or "defaults"
        rows.append({"run": r.label, "lattice": r.shape, "particles": r.particles, "backend": r.backend, "options": opts,
                     "status": res.status, "simulated_s": float(res.samples[COL.t].iloc[-1]), "samples": len(res.samples),
                     "steps": st["steps"], "rejected": st["rejected_steps"], "force_evals": st["force_evaluations"],
                     "jacobians": st["jacobian_evaluations"], "newton_iters": st["newton_iterations"],
                     "compile_s": st["compile_s"], "wall_s": st["wall_s"],
                     "energy_residual_rel": res.energy_residual_rel(), "max_kinetic_ratio": res.max_kinetic_ratio,
                     "source": r.source})
    t["run statistics"] = pd.DataFrame(rows).drop_duplicates(subset=["run"])
    rows = []
    for lat, r in full.items():
        f = curve_figures(r.result.samples)
        row = {"lattice": r.shape, "particles": r.particles}
        row.update({f"peak torque mode {m} [N·m]": v for m, v in f["peak_torque_Nm"].items()})
        row.update({f"residual twist after mode {m} [deg]": v for m, v in f["residual_twist_deg"].items()})
        row["loop energy [J]"] = f["loop_energy_J"]
        rows.append(row)
    t["torque–twist figures"] = pd.DataFrame(rows)
    onset = [r for r in checks.get("plasticity", []) if r["case"].get("part") == "onset"]
    if onset:
        t["plasticity onset"] = pd.DataFrame([{
            "lattice": r["case"]["lattice"], "p": r["case"]["p"], "s": r["case"]["s"], "range R": r["case"]["range"],
            "onset twist [deg]": r["figures"].get("onset_twist_deg"), "bracket [deg]": f"{r['figures']['bracket_lo_deg']:.4g}–"
            f"{r['figures']['bracket_hi_deg']:.4g}", "γ at onset": r["figures"].get("gamma_onset"),
            "γ / AlMg6 yield": r["figures"].get("gamma_over_almg6_yield"), "outcome": r["figures"]["outcome_at_hi"],
            "verdict (paper: yields by +30°)": r["verdict"]} for r in onset])
    stab = [r for r in checks.get("stability", []) if r["check"] == "stability"]
    if stab:
        rows = []
        for r in stab:
            c, f = r["case"], r["figures"]
            rows.append({"lattice": c["lattice"], "range R": c["range"], "p": c["p"], "s": c["s"], "verdict": r["verdict"],
                         "zero modes": f["zero_modes"], "negative modes": f["negative_modes"],
                         "lowest free-bar frequency [kHz]": math.sqrt(max(f["smallest_positive"], 0.0)) / (2 * math.pi) / 1e3})
        df = pd.DataFrame(rows)
        t["stability verdicts"] = df
        summary = (df.groupby(["lattice", "range R", "p"])
                   .apply(lambda g: ", ".join(f"s={s:g}: {v}" for s, v in zip(g["s"], g["verdict"])), include_groups=False)
                   .rename("verdict by s").reset_index())
        t["stability summary"] = summary
    roots = [r for r in checks.get("stability", []) if r["check"] == "root-stiffness"]
    if roots:
        rows = []
        for r in roots:
            row = {"range R": r["case"]["range"], "p": r["case"]["p"], "s": r["case"]["s"]}
            row.update({k.replace("dphi_at_", "φ′ at ").replace("_sqrt", "√"): v for k, v in r["figures"].items()
                        if k.startswith("dphi_at_")})
            row["verdict"] = r["verdict"]
            rows.append(row)
        t["bond stiffness at the roots (paper's claim: positive at all four)"] = pd.DataFrame(rows)
    agr = checks.get("agreement", [])
    if agr:
        rows = []
        for r in agr:
            row = {"lattice": r["case"]["lattice"], "back end / pair": r["case"].get("backend", r["case"].get("pair"))}
            row.update(r["figures"])
            row["verdict"] = r["verdict"]
            rows.append(row)
        t["back-end agreement (short schedule, tightest setting)"] = pd.DataFrame(rows)
    conv = checks.get("convergence", [])
    if conv:
        rows = []
        for r in conv:  # long form: one row per figure, the value in a column of its own
            case = ", ".join(f"{k}={v}" for k, v in r["case"].items() if k != "kind")
            for k, v in r["figures"].items():
                rows.append({"kind": r["case"].get("kind"), "case": case, "figure": k, "value": v, "verdict": r["verdict"]})
        t["convergence records"] = pd.DataFrame(rows)
    t["work–precision"] = wp.copy()
    rows = [{"part": k, "source": v["source"], "wall_s": v["wall_s"], "created": v.get("created", "")} for k, v in check_info.items()]
    t["checks: cost and source"] = pd.DataFrame(rows)
    return t


def _git_commit() -> str:
    root = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True,
                               text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if head.returncode != 0:
        return "unknown"
    return head.stdout.strip() + (" (with uncommitted changes)" if dirty.stdout.strip() else "")


def _reproducibility(plan: ReportPlan, full, wall, check_info, wp_source) -> dict:
    from .core import load_scene

    sc = load_scene(plan.scene, overrides=list(plan.overrides))
    rows = [("scene", sc.name), ("scene file", str(plan.scene)), ("scene hash (lattice of the file)", sc.hash()),
            ("overrides", " ".join(plan.overrides) or "none"), ("lattices", ", ".join(plan.lattices)),
            ("quick", str(plan.quick)), ("window run", _canon(dataclasses.asdict(plan.window))),
            ("window lattices", ", ".join(plan.window_lattices))]
    for lat, r in full.items():
        rows.append((f"scene hash of the {r.shape} run", r.result.metadata.get("scene_hash")))
    for name, opts in plan.checks.items():
        rows.append((f"check {name}", _canon(dataclasses.asdict(opts))))
    rows.append(("work–precision", wp_source))
    for section, values in sc.to_dict().items():
        for key, v in values.items():
            rows.append((f"{section}.{key}", json.dumps(v)))
    for pkg, v in versions().items():
        rows.append((f"version {pkg}", str(v)))
    try:
        import matplotlib

        rows.append(("version matplotlib", matplotlib.__version__))
    except ImportError:  # pragma: no cover - plots imported it already
        pass
    rows += [("git commit", _git_commit()), ("platform", platform.platform()), ("python", sys.version.split()[0]),
             ("command", " ".join(["macromol", *sys.argv[1:]]) if Path(sys.argv[0]).name == "macromol" else "build_report()"),
             ("created", time.strftime("%Y-%m-%dT%H:%M:%S%z")), ("report wall time [s]", f"{wall:.1f}")]
    return {"table": pd.DataFrame(rows, columns=["item", "value"]), "created": rows[-2][1]}


# ---- HTML --------------------------------------------------------------------------------------------
_FIGURE_TITLES = {
    "hysteresis": "Torque–twist hysteresis, 16 / 63 / 160 (paper Fig. 11 form)",
    "raw_torque": "Raw torque against the driven-grip angle, nine modes",
    "corner_acceleration": "Corner-particle acceleration (paper Fig. 10, time history)",
    "acceleration_psd": "Corner-particle acceleration spectrum (paper Fig. 10, PSD)",
    "energy_ledger": "Energy ledger",
    "convergence": "Convergence in space and in time",
    "work_precision": "Work–precision",
    "plasticity": "What the law can do plastically: onset of irreversible twist, basins, viscous loop (full report)",
    "damping_claim": "Integration without the pair damping (the paper's claim 6, refuted)",
}

_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1180px;margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em;margin-bottom:.2em} h2{font-size:1.25em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}
figure{margin:1.2em 0} figure img{max-width:100%;border:1px solid #eee} figcaption{font-size:.92em;color:#333;margin-top:.4em}
table{border-collapse:collapse;font-size:.8em;margin:.6em 0 1.4em 0;display:block;overflow-x:auto}
th,td{border:1px solid #ddd;padding:2px 6px;text-align:right;white-space:nowrap} th{background:#f3f3f3}
td.text{text-align:left} .meta{color:#555;font-size:.9em} a.svg{font-size:.85em;margin-left:.6em}
.verdict-pass,.verdict-stable,.verdict-claim-true{color:#1a7f37} .verdict-fail,.verdict-unstable{color:#c62828;font-weight:600}
.verdict-marginal,.verdict-claim-false{color:#b26a00}
"""


def _cell(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return f'<td class="text">{v}</td>'
    if isinstance(v, (int, np.integer)):
        return f"<td>{int(v)}</td>"
    if isinstance(v, (float, np.floating)):
        return f"<td>{_fmt(float(v), 4)}</td>"
    s = "" if v is None else str(v)
    cls = "text"
    if s in ("pass", "fail", "stable", "marginal", "unstable", "claim-true", "claim-false", "info"):
        cls += f" verdict-{s}"
    return f'<td class="{cls}">{html.escape(s)}</td>'


def _table_html(name: str, df: pd.DataFrame) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = "".join("<tr>" + "".join(_cell(v) for v in row) + "</tr>" for row in df.itertuples(index=False, name=None))
    return f'<h3>{html.escape(name)}</h3>\n<table data-name="{html.escape(name)}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _html(plan: ReportPlan, figures, captions, tables, meta) -> str:
    from .core import load_scene

    sc = load_scene(plan.scene, overrides=list(plan.overrides))
    # the empty icon: served over HTTP, a page without one makes the browser ask for
    # /favicon.ico and log the 404 as a console error (found by the headless-Chromium test)
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><link rel='icon' href='data:,'><title>macromol report — {html.escape(sc.name)}</title>",
             f"<style>{_CSS}</style></head><body>",
             f"<h1>Reversed torsion of an AlMg6 bar — macro-molecule model report</h1>",
             f"<p class='meta'>scene <b>{html.escape(sc.name)}</b> ({html.escape(sc.description)}), lattices "
             f"{html.escape(', '.join(plan.lattices))}{' — quick report' if plan.quick else ''}; created {html.escape(meta['created'])}."
             f" Every figure is embedded below as PNG; the SVG link beside each holds the vector version.</p>",
             "<h2>Contents</h2><ol><li><a href='#claims'>The paper's claims, checked</a></li>"
             + "".join(f"<li><a href='#{k}'>{html.escape(_FIGURE_TITLES[k])}</a></li>" for k in figures)
             + "<li><a href='#tables'>Tables</a></li></ol>"]
    claims_df = tables.get("the paper's claims")
    if claims_df is not None:
        parts.append("<h2 id='claims'>The paper's claims, checked</h2><p class='meta'>One row per claim of the paper: its "
                     "words and line, what this harness measured, the verdict and the command that reproduces the row "
                     "(verification/claims.py; recomputed with every report).</p>")
        parts.append(_table_html("the paper's claims", claims_df))
        tables = {k: v for k, v in tables.items() if k != "the paper's claims"}
    for k, files in figures.items():
        png = base64.b64encode(Path(files["png"]).read_bytes()).decode("ascii")
        svg = base64.b64encode(Path(files["svg"]).read_bytes()).decode("ascii")
        parts.append(f"<h2 id='{k}'>{html.escape(_FIGURE_TITLES[k])}</h2><figure>"
                     f"<img alt='{html.escape(_FIGURE_TITLES[k])}' src='data:image/png;base64,{png}'>"
                     f"<figcaption>{html.escape(captions[k])}"
                     f"<a class='svg' download='{k}.svg' href='data:image/svg+xml;base64,{svg}'>SVG</a></figcaption></figure>")
    parts.append("<h2 id='tables'>Tables</h2>")
    for name, df in tables.items():
        parts.append(_table_html(name, df))
    parts.append("</body></html>")
    return "\n".join(parts)


# ---- command line -------------------------------------------------------------------------------------
def add_arguments(p) -> None:
    """The ``macromol report`` arguments (the parser block in ``cli.py`` calls this)."""
    p.add_argument("scene", nargs="?", default="reversed-torsion", help="bundled scene name or .toml path (default: %(default)s)")
    p.add_argument("--lattices", help="comma-separated lattices of the nine-mode runs (default 16,63,160; --quick: 16,63)")
    p.add_argument("--out", default=DEFAULT_OUT, help="output folder: report.html, figures/, cache/ (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="a complete report from the 16 and 63 lattices in a few minutes")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override for every run and check (repeatable)")
    p.add_argument("--runs", default="runs", help="folder of `macromol run` outputs to reuse (default: %(default)s)")
    p.add_argument("--bench", help=f"work–precision CSV, or a folder holding one (default: {DEFAULT_BENCH} when it holds one); "
                   "without one the report runs a small `bench work-precision` sweep of its own")
    p.add_argument("--refresh", action="store_true", help="recompute runs and checks even when they are cached")
    p.add_argument("--overwrite", action="store_true", help="replace the report in an occupied output folder (its cache is "
                   "reused; --refresh recomputes)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")


def run_command(args, print_json) -> int:
    """``macromol report``: build the report of the parsed ``args``; exit status 0."""
    plan = make_plan(args.scene, args.lattices, quick=args.quick, overrides=args.overrides)
    bench = args.bench if args.bench is not None else (DEFAULT_BENCH if Path(DEFAULT_BENCH).exists() else None)
    if args.bench is not None and _find_bench_table(args.bench) is None:
        raise ValueError(f"--bench = {args.bench!r} is not allowed: a CSV file or a folder holding a *work*precision*.csv")
    from .outputs import claim_folder

    # before any run: a bad or occupied folder, or one another report writes (issue 21); the
    # cache alone (an unfinished report) is continued from, not refused
    lock = claim_folder(args.out, overwrite=args.overwrite, results=REPORT_FILES, resumable=("cache",))
    try:
        out = build_report(plan, args.out, runs_dir=args.runs, bench=bench, refresh=args.refresh,
                           progress=not (args.no_progress or args.json))
    finally:
        lock.release()
    if args.json:
        print_json(out)
    else:
        print(f"report: {out['html']} ({len(out['figures'])} figures, {len(out['tables'])} tables) in {out['wall_s']:.1f} s")
        print(f"  figures (PNG + SVG): {Path(out['html']).parent / 'figures'}")
        print(f"  work–precision: {out['work_precision_source']}")
        computed = sum(r["source"] == "computed" for r in out["runs"])
        print(f"  runs: {len(out['runs'])} ({computed} computed, {len(out['runs']) - computed} reused)")
    return 0
