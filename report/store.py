"""The report's results on disk: runs reused or computed (:class:`RunStore`), cached check
records, and the work–precision table (found, or swept into the cache).

Contract: a run, a check or a sweep that matches what the plan asks for is read back, never
recomputed (``refresh`` recomputes); new results go to the report's cache only, each file
written atomically, so a user's run folders are never overwritten.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..progress import progress_bar
from ..fileio import atomic_write, json_default
from ..runfiles import RunResult, RunWriter
from ..core.columns import COL
from .plan import RUN_BACKEND, ReportPlan

__all__ = ["canonical_json", "cache_key", "write_json", "StoredRun", "RunStore", "matching_run", "check_records",
           "read_bench_table", "bench_references", "find_bench_table", "bench_sweep"]


#: statuses of a finished run (reusable from disk); "running", "interrupted" and "wall-limit"
#: are work in progress or cut short by the machine, not answers of the method
_FINAL = {"completed", "diverged", "newton-failed", "step-too-small", "schedule-failed", "grip-breach"}


def canonical_json(obj) -> str:
    """``obj`` as JSON with sorted keys (numpy values converted): the text cache keys are made of.

    Parameters
    ----------
    obj : object

    Returns
    -------
    str
    """
    return json.dumps(obj, sort_keys=True, default=json_default)


def cache_key(obj) -> str:
    """Twelve hex digits of the SHA-256 of :func:`canonical_json` of ``obj``.

    Parameters
    ----------
    obj : object

    Returns
    -------
    str
    """
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:12]


def write_json(path: Path, payload) -> None:
    """Write ``payload`` as indented JSON to ``path``, atomically.

    Parameters
    ----------
    path : path
    payload : object
    """
    atomic_write(Path(path), lambda p: Path(p).write_text(json.dumps(payload, indent=1, default=json_default)))


@dataclass
class StoredRun:
    """A run the report uses: its result, where it came from, and what it was asked for.

    Attributes
    ----------
    label : str
    lattice : str
    backend : str
    options : dict
    overrides : tuple
    result : RunResult
    folder : Path
    source : str
        "reused" (found on disk) or "computed".
    """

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
        """Particles of the run's lattice."""
        return int(self.result.metadata["particles"])

    @property
    def shape(self) -> str:
        """The lattice as ``NX×NY×NZ``."""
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
        """The run, from disk or computed now (its ``samples.parquet`` and ``run.json`` are written as it goes).

        Parameters
        ----------
        label : str
            What the report calls the run (tables, progress bar).
        scene : str
        lattice : str
        overrides : sequence of str
        backend : str
        **options
            Back-end options.

        Returns
        -------
        StoredRun
        """
        from ..backends import get_backend
        from ..core import build_model, load_scene

        sc = load_scene(scene, overrides=list(overrides), lattice=lattice)
        cls = get_backend(backend)
        wanted = {"scene_hash": sc.hash(), "backend": cls.name,
                  "options": json.loads(canonical_json(cls.validate_options(dict(options))))}
        shape = "x".join(map(str, sc.lattice))
        cached = self.cache_dir / "runs" / f"{sc.name}-{shape}-{cls.name}-{cache_key(wanted)}"
        candidates = [cached]
        if self.runs_dir is not None:
            from ..outputs import run_folder_name

            # macromol run's default folder (per scene, options and back end), then the name it
            # had before issue 21 (one folder per scene, lattice and back end)
            candidates[:0] = [self.runs_dir / run_folder_name(sc, cls, options), self.runs_dir / f"{sc.name}-{shape}-{cls.name}"]
        if not self.refresh:
            for folder in candidates:
                result = matching_run(folder, wanted)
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
        from ..backends.sinks import estimated_duration

        self.writer = writer
        self.bar = progress_bar(True, total=estimated_duration(model), desc=desc, unit="s sim", leave=False,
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


def matching_run(folder: Path, wanted: dict) -> RunResult | None:
    """The finished run in ``folder`` if it is the one ``wanted`` describes, else None.

    Parameters
    ----------
    folder : Path
    wanted : dict
        ``scene_hash``, ``backend`` and validated ``options``.

    Returns
    -------
    RunResult or None
        None also for a missing, unfinished or unreadable run.
    """
    try:
        meta = json.loads((folder / "run.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    md = meta.get("metadata") or {}
    if meta.get("status") not in _FINAL or not (folder / "samples.parquet").exists():
        return None
    if md.get("scene_hash") != wanted["scene_hash"] or md.get("backend") != wanted["backend"]:
        return None
    if json.loads(canonical_json(md.get("options", {}))) != wanted["options"]:
        return None
    try:
        return RunResult.load(folder)
    except (OSError, ValueError, KeyError):
        return None


def check_records(name: str, opts, cache_dir: Path, refresh: bool) -> tuple[list[dict], dict]:
    """Records of ``CHECKS[name](opts)`` as dicts, from the cache when the same check ran with the same options.

    The key holds the options and the hash of the scene they name (an edited scene file is
    a new key); a code change is not detected — ``--refresh`` recomputes.

    Parameters
    ----------
    name : str
        A check of :data:`macromol.verification.registry.CHECKS`.
    opts : VerifyOptions
    cache_dir : Path
    refresh : bool

    Returns
    -------
    records : list of dict
    info : dict
        ``check``, ``options``, ``wall_s``, ``created`` and ``source`` ("reused" or "computed").

    Raises
    ------
    ValueError
        An unknown check name.
    """
    from ..core import load_scene
    from ..verification.registry import CHECKS

    if name not in CHECKS:
        raise ValueError(f"check = {name!r} is not allowed: {', '.join(CHECKS)}")
    from ..verification import dynamics

    # the run checks' cases are module constants (short schedule, ladders, reference step):
    # a change to them is a different check, so they are part of the key
    cases = {k: repr(getattr(dynamics, k, None)) for k in ("SHORT_OVERRIDES", "LADDERS", "REFERENCE_DT", "DEFAULT_BACKENDS")}
    ident = {"check": name, "options": dataclasses.asdict(opts), "cases": cases,
             "scene_hash": load_scene(opts.scene, overrides=list(opts.overrides)).hash()}
    path = cache_dir / "checks" / f"{name}-{cache_key(ident)}.json"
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
    records = json.loads(json.dumps(records, default=json_default))
    write_json(path, {"info": info, "records": records})
    return records, {**info, "source": "computed"}


_WP_COLUMNS = ("backend", "knob", "value", "error", "wall_s")


def read_bench_table(path: Path) -> pd.DataFrame:
    """The work–precision table of a CSV.

    Parameters
    ----------
    path : Path

    Returns
    -------
    pandas.DataFrame

    Raises
    ------
    ValueError
        A table without the columns backend, knob, value, error, wall_s.
    """
    df = pd.read_csv(path)
    missing = [c for c in _WP_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"bench table {str(path)!r} lacks columns {', '.join(missing)}: needs {', '.join(_WP_COLUMNS)}")
    return df


def bench_references(table: Path) -> dict:
    """lattice → the bench sweep's reference record (``reference_<lattice>.json`` beside its CSV), where present.

    Parameters
    ----------
    table : Path
        The work–precision CSV.

    Returns
    -------
    dict
    """
    out = {}
    for path in sorted(Path(table).parent.glob("reference_*.json")):
        try:
            out[path.stem.split("_", 1)[1]] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
    return out


def find_bench_table(bench) -> Path | None:
    """A work–precision CSV: ``bench`` itself, or the newest ``*work*precision*.csv`` under it.

    Parameters
    ----------
    bench : path or None

    Returns
    -------
    Path or None
    """
    if bench is None:
        return None
    bench = Path(bench)
    if bench.is_file():
        return bench
    if bench.is_dir():
        found = sorted(bench.rglob("*work*precision*.csv"), key=lambda p: p.stat().st_mtime)
        return found[-1] if found else None
    return None


def bench_sweep(plan: ReportPlan, folder: Path, progress: bool, on_run=None) -> Path:
    """Run a small ``macromol bench work-precision`` sweep into ``folder`` and return its CSV.

    The bench module's own function, serially (a shared two-core machine) with one timed
    run per point; its points are cached in ``folder/points`` and reused on a re-run.

    Parameters
    ----------
    plan : ReportPlan
        Its ``wp_*`` fields say what the sweep runs.
    folder : Path
    progress : bool
    on_run : callable, optional
        ``on_run(done, total)`` after each finished run.

    Returns
    -------
    Path
    """
    from ..benchmarks.work_precision import work_precision

    out = work_precision(plan.scene, tuple(plan.wp_lattices), tuple(plan.wp_ranges), folder, overrides=tuple(plan.overrides),
                         ranges={k: tuple(v) for k, v in plan.wp_ranges.items()}, scheduler="serial", repeats=1,
                         timing_budget_s=30.0, max_wall_s=300.0, progress=progress,
                         reference=plan.wp_reference, check_reference=plan.wp_check_reference, on_run=on_run)
    return Path(out["outputs"]["csv"])
