"""The fit: :func:`calibrate` (least squares in ln p, Jacobian columns as model runs), its statistics and files.

Contract: :func:`calibrate` validates its request before any run, evaluates the model through
:class:`_Runner` (cached by parameters; the Dask cluster is :mod:`macromol.sweeps`'), writes
``evaluations.jsonl`` as it goes and returns (and writes) the report ``calibration.json``
with the overlay plot (:func:`macromol.plots.calibration_overlay_figure`).
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from ..progress import progress_bar
from ..fileio import atomic_write, json_default
from ..sweeps import LocalClusterSession, dask_available, run_tasks
from .data import Experiment, check_units
from .objective import Objective, evaluate
from .parameters import ALL_PARAMETERS, LIMIT_MARGIN, PARAMETERS, parameters_for, parse_bounds, report_key, \
    with_material, yield_limit_ratio
from .start import precalibrate, precalibrate_yield

__all__ = ["PROFILE_FACTOR", "CLUSTER_MIN_RUN_S", "calibrate"]


#: the profile check moves one parameter by this factor each way from the fit
PROFILE_FACTOR = 10.0
#: default scheduler: a LocalCluster is started only when one model run takes at least this long [s]
CLUSTER_MIN_RUN_S = 2.0


class _Log:
    """The evaluation log in the output folder, rewritten atomically after every evaluation."""

    def __init__(self, folder: Path | None):
        self.folder = folder
        self.rows: list[dict] = []
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)

    def add(self, row: dict):
        self.rows.append(row)
        if self.folder is not None:
            text = "".join(json.dumps(r, default=json_default) + "\n" for r in self.rows)
            atomic_write(self.folder / "evaluations.jsonl", lambda p: Path(p).write_text(text))

    def write_json(self, name: str, payload: dict):
        if self.folder is not None:
            text = json.dumps(payload, indent=2, default=json_default)
            atomic_write(self.folder / name, lambda p: Path(p).write_text(text))




class _Runner:
    """Model evaluations through the Dask sweep runner (or serially), cached by parameters."""

    def __init__(self, base: dict, objective: Objective, log: _Log, scheduler, progress: bool,
                 names: Sequence[str] = PARAMETERS):
        self.base, self.obj, self.log = base, objective, log
        self.names = tuple(names)  # the order of the parameter tuples given to run()
        self.cache: dict[tuple, dict] = {}
        self.count = {"point": 0, "jacobian": 0, "profile": 0}
        if "yield_shear" in self.names:
            self.count["precalibration"] = 0  # the probe run of precalibrate_yield
        self.wall = 0.0
        self.scheduler = scheduler
        self._session = LocalClusterSession()
        self.used_dask = False
        if scheduler is not None and not isinstance(scheduler, str):
            raise ValueError(f"scheduler = {scheduler!r} is not allowed: None, 'local', 'serial' or a scheduler address")
        if dask_available():
            self.dask = scheduler != "serial"
        else:
            # no Dask: serial, unless the user asked for a cluster by name
            if scheduler not in (None, "serial"):
                raise ValueError(f"scheduler = {scheduler!r} needs dask.distributed and macromol.sweeps; "
                                 f"pip install 'macromol[bench]' or use --scheduler serial") from None
            self.dask = False
        self.bar = progress_bar(progress, desc="calibrate", unit="run", bar_format="{desc}: {n} runs [{elapsed}{postfix}]")

    def _worth_a_cluster(self) -> bool:
        """Default scheduler: start the LocalCluster only for runs longer than its start-up.

        Starting two worker processes (and loading the numba cache in each) takes a few
        seconds; with runs of a fraction of a second (the 16 and 63 twins) the cluster made
        the fit slower (5.7 → 8.1 s on 16) on this two-core machine.
        """
        if self._session.started:
            return True
        walls = [r["wall_s"] for r in self.cache.values()]
        return bool(walls) and float(np.median(walls)) >= CLUSTER_MIN_RUN_S

    def _address_for_dask(self):
        if self.scheduler not in (None, "local"):
            return self.scheduler
        # one LocalCluster for the whole fit: a cluster per Jacobian would pay the worker
        # start-up (and the numba cache load) every iteration
        return self._session.address()

    def close(self):
        self._session.close()
        if self.bar is not None:
            self.bar.close()

    def run(self, params: Sequence[tuple], kind: str) -> list[dict]:
        """Evaluate [(A0, eta0[, yield_shear]), ...] (the order of ``names``); returns the
        evaluation dicts with ``residual`` added."""
        # 12 significant digits: the same point reached by two routes (x and a profile step
        # back, say) is one run, and ulp differences of exp(ln p) do not make a new one
        key = lambda p: tuple(float(f"{v:.12e}") for v in p)
        todo = [p for p in dict.fromkeys(key(p) for p in params) if p not in self.cache]
        if todo:
            tasks = [{**self.base, **dict(zip(self.names, p))} for p in todo]
            t0 = time.perf_counter()
            if self.dask and (self.scheduler is not None or (len(tasks) > 1 and self._worth_a_cluster())):
                results = run_tasks(evaluate, tasks, scheduler=self._address_for_dask(), progress=False,
                                    description="calibrate")
                self.used_dask = True
            else:
                results = [evaluate(t) for t in tasks]
            self.wall += time.perf_counter() - t0
            for p, r in zip(todo, results):
                r["residual"] = self.obj.residual(r["branches"])
                r["rms_rel"] = float(np.linalg.norm(r["residual"]))
                self.cache[p] = r
                self.count[kind] += 1
                self.log.add({"index": sum(self.count.values()), "kind": kind,
                              **{report_key(n): v for n, v in zip(self.names, p)},
                              "rms_rel": r["rms_rel"], "status": r["status"], "wall_s": r["wall_s"], "steps": r["steps"]})
                if self.bar is not None:
                    self.bar.update(1)
                    shown = {"A0": f"A0 = {p[0]:.4g} Pa", "eta0": f"eta0 = {p[1]:.4g} Pa·s"}
                    if len(p) > 2:
                        shown["yield_shear"] = f"τ_y = {p[2] / 1e6:.4g} MPa"
                    self.bar.set_postfix_str(", ".join(shown.values()) + f", distance {r['rms_rel']:.3g}")
        return [self.cache[key(p)] for p in params]


def _free_parameters(names, law_name: str, fix: list, start, bounds, max_evals, fd_step) -> list:
    """The fitted parameters (``names`` less ``fix``), after the request's names and numbers are checked.

    Everything that can be refused before a run is refused here, one line each naming the
    value and what is allowed: a held, started or bounded name the law does not have, nothing
    left to fit, ``max_evals`` not an integer ≥ 1, ``fd_step`` outside (0, 1). The bound
    values are checked once the start is known (:func:`~macromol.calibrate.parameters.parse_bounds`).
    """
    for name in fix:
        if name not in names:
            why = f" for material.law = {law_name!r}" if name in ALL_PARAMETERS else ""
            raise ValueError(f"fix = {name!r} is not allowed{why}: one of {', '.join(names)}")
    free = [p for p in names if p not in fix]
    if not free:
        raise ValueError(f"fix: all of {', '.join(names)} are fixed; nothing to calibrate")
    if isinstance(max_evals, bool) or not isinstance(max_evals, int) or max_evals < 1:
        raise ValueError(f"max_evals = {max_evals!r} is not allowed: an integer ≥ 1")
    if not (0 < fd_step < 1):
        raise ValueError(f"fd_step = {fd_step!r} is not allowed: a number in (0, 1)")
    for p in (bounds or {}):  # names only here, before any run; the values once the start is known
        if p not in names:
            what = (f"{p} is not a parameter of material.law = {law_name!r}" if p in ALL_PARAMETERS
                    else f"unknown parameter {p!r}")
            raise ValueError(f"bounds: {what}; allowed: {', '.join(names)}")
    for p in (start or {}):
        if p not in names:
            why = f" for material.law = {law_name!r}" if p in ALL_PARAMETERS else ""
            raise ValueError(f"start {p} is not allowed{why}: start values of {', '.join(names)}")
    return free


def _first_loading_warnings(experiment: Experiment, scene) -> list:
    """Warnings where a specimen's first loading does not reach the scene's first torsion angle (±10 %).

    Raises
    ------
    ValueError
        A first loading of the opposite sign to the scene's first angle.
    """
    warnings = []
    first_angle = math.degrees(scene.load.angles[0])
    for s in experiment.specimens:
        b0 = experiment.of(s)[0]
        reach = float(b0.twist[np.argmax(np.abs(b0.twist))])
        if reach * first_angle < 0:
            raise ValueError(f"{experiment.path} specimen {s!r}: the first loading twists to {reach:.4g}°, the scene's "
                             f"load.angles_deg starts with {first_angle:g}°; allowed: the same sign (flip the data's "
                             f"signs or set load.angles_deg)")
        if abs(abs(reach) - abs(first_angle)) > 0.1 * abs(first_angle):
            warnings.append(f"specimen {s!r}: the first loading reaches {reach:.4g}°, the scene's first torsion angle is "
                            f"{first_angle:g}° (set load.angles_deg to the test's schedule)")
    return warnings


def _elastic_start(experiment: Experiment, scene, start: dict, source: dict, damping_ratio: float, kappa) -> dict | None:
    """Fill the missing A0, eta0 of ``start`` (and ``source``) from :func:`precalibrate`; check every start value.

    Returns the pre-calibration's report (None when both were given).

    Raises
    ------
    ValueError
        A start value that is not a finite number > 0, or a τ_y the law refuses at the start A0.
    """
    pre = None
    if any(p not in start for p in PARAMETERS):
        pre = precalibrate(experiment, scene, damping_ratio)
        for p in PARAMETERS:
            if p not in start:
                start[p] = pre[p]
                source[p] = "pre-calibration"
    for p in start:
        if not (start[p] > 0 and math.isfinite(start[p])):
            raise ValueError(f"start {p} = {start[p]!r} is not allowed: a finite number > 0")
    if "yield_shear" in start:
        limit0 = kappa * start["A0"] * (1.0 - LIMIT_MARGIN)
        if start["yield_shear"] > limit0:
            raise ValueError(f"start yield_shear = {start['yield_shear']:.4g} Pa is not allowed for material.law = "
                             f"{scene.material.law!r} at the start A0 = {start['A0']:.4g} Pa: the law refuses τ_y above "
                             f"{kappa:.4g} × A0; allowed: below {limit0:.4g} Pa ({limit0 / 1e6:.4g} MPa)")
    return pre


def _yield_start(experiment: Experiment, scene, start: dict, source: dict, kappa: float, runner, warnings: list) -> dict:
    """Fill τ_y of ``start`` (and ``source``) from :func:`precalibrate_yield`'s probe run through ``runner``.

    The start is kept at 0.9 × the law's limit at the start A0 when the data asks for more
    (a warning says so). Returns the pre-calibration's report.
    """
    pre_yield = precalibrate_yield(experiment, scene, start["A0"], start["eta0"],
                                   run=lambda a, e, y: runner.run([(a, e, y)], "precalibration")[0])
    if pre_yield["note"]:
        warnings.append(f"yield_shear pre-calibration: {pre_yield['note']}")
    cap = 0.9 * kappa * start["A0"]
    if pre_yield["yield_shear"] > cap:
        # the data is stronger than the law can be at this A0: start inside the limit
        warnings.append(f"yield_shear pre-calibration: {pre_yield['yield_shear'] / 1e6:.4g} MPa is above 0.9 × the "
                        f"law's limit at the start A0 ({kappa * start['A0'] / 1e6:.4g} MPa); starting at {cap / 1e6:.4g} MPa")
    start["yield_shear"] = min(pre_yield["yield_shear"], cap)
    source["yield_shear"] = "pre-calibration"
    return pre_yield


class _LogSpace:
    """The optimiser's coordinates x = ln(p / p_start) of the free parameters, and the way back.

    ``lo``, ``hi``: the box bounds in x. A τ_y past the law's limit at a point's A0 (reachable
    only when A0 is below its upper bound) is run on the limit (:meth:`project`): the refusal
    acts as a bound that moves with A0.
    """

    def __init__(self, start: dict, names, free, bnd: dict, kappa, fd_step: float):
        self.start, self.names, self.free, self.kappa, self.fd_step = start, tuple(names), list(free), kappa, fd_step
        self.i_y = self.names.index("yield_shear") if "yield_shear" in self.names else None
        self.lo = np.array([math.log(bnd[n][0] / start[n]) for n in free])
        self.hi = np.array([math.log(bnd[n][1] / start[n]) for n in free])

    def raw_params(self, x) -> dict:
        """Every parameter's value at x (the held ones at their start), not projected."""
        v = dict(self.start)
        for name, xi in zip(self.free, x):
            v[name] = self.start[name] * math.exp(float(xi))
        return v

    def x_limit(self, x) -> float:
        """The largest x of yield_shear the law accepts at this point's A0 (+inf: none)."""
        if self.i_y is None or "yield_shear" not in self.free:
            return math.inf
        return math.log(self.kappa * self.raw_params(x)["A0"] * (1.0 - LIMIT_MARGIN) / self.start["yield_shear"])

    def project(self, x):
        """x with τ_y moved onto the law's limit where it is past it."""
        x = np.array(x, dtype=float)
        if self.i_y is not None and "yield_shear" in self.free:
            j = self.free.index("yield_shear")
            x[j] = min(x[j], self.x_limit(x))
        return x

    def params(self, x) -> tuple:
        """The parameter tuple run at x (the order of ``names``)."""
        v = self.raw_params(self.project(x))
        return tuple(v[n] for n in self.names)

    def steps(self, x):
        """Finite-difference steps at x: forward, backward where the forward one would leave
        the bounds (or, for yield_shear, pass the law's limit, where the distance is flat)."""
        top = self.hi.copy()
        if self.i_y is not None and "yield_shear" in self.free:
            j = self.free.index("yield_shear")
            top[j] = min(top[j], self.x_limit(x))
        return np.array([self.fd_step if x[i] + self.fd_step <= top[i] else -self.fd_step for i in range(len(x))])

    def profile_points(self, x):
        """The profile check's points (one parameter ×/÷ PROFILE_FACTOR, within the bounds) and
        their keys (name, sign, factor actually taken)."""
        pts, keys = [], []
        for i, name in enumerate(self.free):
            for sign in (-1.0, 1.0):
                xi = np.array(x, dtype=float)
                xi[i] = min(max(xi[i] + sign * math.log(PROFILE_FACTOR), self.lo[i]), self.hi[i])
                xi = self.project(xi)
                pts.append(xi)
                keys.append((name, sign, float(math.exp(xi[i] - x[i]))))
        return pts, keys


def _uncertainty(J, r, free, inflation: float, prof_keys, prof_runs) -> dict:
    """Gauss–Newton uncertainty of x = ln p at the fit, and the profile check's Δχ².

    Covariance s² (JᵀJ)⁻¹ with s² = Σr²/(N − k), inflated where the grid is denser than the
    data (interpolated points are not independent errors); Δχ² < 4 both ways: the data cannot
    tell the parameter apart over a factor PROFILE_FACTOR (2σ).

    Returns
    -------
    dict
        ``std_ln``, ``correlation`` (two parameters only), ``correlation_matrix``,
        ``sensitivity_rms_rel_per_ln``, ``identifiable`` and ``profile``, by parameter.
    """
    n, k = len(r), len(free)
    s2 = float(r @ r) / max(n - k, 1) * inflation
    JTJ = J.T @ J
    sens = {name: float(np.linalg.norm(J[:, i])) for i, name in enumerate(free)}  # RMS d(e)/d(ln p)
    try:
        cov = s2 * np.linalg.inv(JTJ)
        if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) < 0):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.inf)
    std = {name: float(math.sqrt(cov[i, i])) if math.isfinite(cov[i, i]) else float("inf") for i, name in enumerate(free)}
    corr_matrix = None
    if k >= 2 and np.all(np.isfinite(np.diag(cov))) and np.all(np.diag(cov) > 0):
        d = np.sqrt(np.diag(cov))
        corr_matrix = {a: {b: float(cov[i, j] / (d[i] * d[j])) for j, b in enumerate(free)} for i, a in enumerate(free)}
    # the one correlation of a two-parameter fit (the report's key since issue 9)
    corr = corr_matrix[free[0]][free[1]] if (k == 2 and corr_matrix is not None) else None
    rb2 = float(r @ r)
    profile = {}
    for (name, sign, factor), pr in zip(prof_keys, prof_runs):
        dchi2 = (float(pr["residual"] @ pr["residual"]) - rb2) / max(s2, 1e-300)
        entry = profile.setdefault(name, {})
        entry["low" if sign < 0 else "high"] = {"factor": factor, "rms_rel": pr["rms_rel"], "delta_chi2": dchi2,
                                                "status": pr["status"]}
    identifiable = {name: bool(std[name] < 0.5 and min(profile[name]["low"]["delta_chi2"],
                                                       profile[name]["high"]["delta_chi2"]) > 4.0) for name in free}
    return {"std_ln": std, "correlation": corr, "correlation_matrix": corr_matrix, "sensitivity_rms_rel_per_ln": sens,
            "identifiable": identifiable, "profile": profile}


def _fit_warnings(free, std, sens, profile, identifiable, on_limit: bool) -> list:
    """Warnings of a finished fit: each parameter the data cannot identify (and why), and a
    profile point clearly below the fit (not at a minimum)."""
    warnings = []
    for name in free:
        if not identifiable[name]:
            other = [o for o in free if o != name]
            ratio = f"; d(curve)/d(ln {name}) is {sens[name] / sens[other[0]]:.2g}× d(curve)/d(ln {other[0]})" if other and sens[other[0]] > 0 else ""
            why = {"eta0": " — the pair damping acts only through velocities: at a quasi-static rate the curve hardly depends "
                           "on it; fix it (--fix eta0) or fit data taken at a rate where the damping shows",
                   "yield_shear": (" — it ended on the law's limit, where the distance is flat by construction (next warning)"
                                   if on_limit else
                                   " — the yield stress shows only where the curve yields: the test must twist past the "
                                   "point where the first loading leaves its initial slope; otherwise fix it (--fix yield_shear)"),
                   }.get(name, "")
            dch = min(profile[name]["low"]["delta_chi2"], profile[name]["high"]["delta_chi2"])
            warnings.append(f"{name} is not identifiable from these curves: std of ln {name} = {std[name]:.3g}, "
                            f"Δχ² = {dch:.3g} for {name} ×/÷ {PROFILE_FACTOR:g}{ratio}{why}")
    for name in free:
        for side in ("low", "high"):
            e = profile[name][side]
            if e["delta_chi2"] < -4.0:
                warnings.append(f"the fit is not at a minimum: {name} × {e['factor']:.3g} lowers the distance to "
                                f"{e['rms_rel']:.4g} (Δχ² = {e['delta_chi2']:.3g}); start {name} nearer that value "
                                f"or allow more evaluations")
    return warnings


def calibrate(scene, experiment: Experiment, *, lattice=None, backend: str = "numba-hht",
              backend_options: dict | None = None, start: dict | None = None, fix: Sequence[str] = (),
              bounds: dict | None = None, damping_ratio: float = 0.1, points: int = 400, max_evals: int = 30,
              fd_step: float = 0.03, scheduler: str | None = None, out=None, progress: bool = True,
              plot: bool = True, unit_check: bool = True, max_wall_s: float | None = None) -> dict:
    """Fit (A0, eta0) — and τ_y for a law that yields — so that the computed curve matches the measured ones.

    Minimises ‖(T_model − T_exp)/T_peak‖ over the common twist grid of :class:`Objective`
    (the paper's "as close as possible", Fig. 11) with :func:`scipy.optimize.least_squares`
    (trust-region reflective, bounds) in x = ln(p / p_start). The Jacobian is forward
    differences of step ``fd_step`` in x, its columns run together on the Dask sweep runner.

    The parameters are :func:`parameters_for` the scene: (A0, eta0) for the paper's law,
    (A0, eta0, yield_shear) when ``material.law`` is "slider" or "staircase". Such a law
    refuses τ_y > κ·A0 (:func:`yield_limit_ratio`); the box bounds keep τ_y below the limit at
    the largest A0, and a point below that A0 whose τ_y would pass the limit is run with τ_y
    on the limit (1e-3 below it): the distance is flat past it, so the limit acts as a bound
    that moves with A0, and the report says when the fit ends there.

    Parameters
    ----------
    scene : Scene
        The scene whose schedule matches the test (angles, rate, backlash).
    experiment : Experiment
        From :func:`read_experiment`.
    lattice : str, optional
        Replaces the scene's lattice.
    backend : str
        Back-end name.
    backend_options : dict, optional
        Back-end options (e.g. ``{"tol": 1e-5}``).
    start : dict, optional
        ``{"A0": Pa, "eta0": Pa·s, "yield_shear": Pa}``; missing entries come from
        :func:`precalibrate` (A0, eta0) and :func:`precalibrate_yield` (yield_shear, one probe run).
    fix : sequence of str
        Parameters held at their start values (names from :func:`parameters_for`).
    bounds : dict, optional
        ``{name: (lo, hi)}`` in SI; default start ×/÷ 100 (A0), ×/÷ 1e4 (eta0) and ×/÷ 10
        (yield_shear, its upper end cut to the law's limit).
    damping_ratio : float
        ζ for the eta0 pre-calibration.
    points : int
        Grid points per specimen.
    max_evals : int
        Largest number of objective evaluations of the optimiser (Jacobian runs come on top).
    fd_step : float
        Finite-difference step in ln p (0.03 = 3 %): well above the integrator's noise in the
        curve (tol 1e-4), small against the curvature of the objective.
    scheduler : str, optional
        None: a LocalCluster for the fit's duration when one run takes ≥ CLUSTER_MIN_RUN_S (2 s),
        else this process; "local": that LocalCluster always; "serial": this process; an
        address (or a scheduler-file path ending in .json): that cluster.
    out : str or Path, optional
        Folder for ``evaluations.jsonl``, ``calibration.json``, ``overlay.png``, ``fitted_curve.csv``.
    progress : bool
        tqdm bar over the evaluations.
    plot : bool
        Write the overlay plot.
    unit_check : bool
        Run :func:`check_units` first.
    max_wall_s : float, optional
        Wall-time cap per model run (a run that reaches it counts as failed).

    Returns
    -------
    dict
        The report (also written to ``calibration.json``): fitted values lattice-independent
        and raw, start and pre-calibration, residual at start and end, per-specimen distances,
        specimen scatter, uncertainty (std of ln p, relative std, correlation, sensitivities,
        identifiable flags), evaluations, wall time, optimiser status, warnings, outputs.
    """
    from scipy.optimize import least_squares

    from ..core.model import build_model

    t_start = time.perf_counter()
    if lattice is not None:
        from ..core.scene import parse_lattice

        shape = tuple(lattice) if not isinstance(lattice, str) else parse_lattice(lattice, scene.specimen.length, scene.specimen.width, "--lattice")
        scene = scene.replace(lattice=shape)
    law_name = scene.material.law
    names = parameters_for(scene)
    kappa = yield_limit_ratio(scene)
    fix = list(fix)
    free = _free_parameters(names, law_name, fix, start, bounds, max_evals, fd_step)
    start = dict(start or {})
    unit_ratio = check_units(experiment, scene) if unit_check else None
    warnings = _first_loading_warnings(experiment, scene)
    folder = Path(out) if out is not None else None
    log = _Log(folder)

    source = {p: "given" for p in start}
    pre = _elastic_start(experiment, scene, start, source, damping_ratio, kappa)
    objective = Objective(experiment, points)
    base = {"scene": scene, "backend": backend, "options": dict(backend_options or {}), "max_wall_s": max_wall_s}
    # validate the back end and its options here, not in a worker
    from ..backends import get_backend

    get_backend(backend).validate_options(base["options"])
    runner = _Runner(base, objective, log, scheduler, progress, names)
    pre_yield = None
    try:
        if "yield_shear" in names and "yield_shear" not in start:
            pre_yield = _yield_start(experiment, scene, start, source, kappa, runner, warnings)
        bnd = parse_bounds(bounds, start, names, law_name, kappa, fix)
    except BaseException:
        runner.close()
        raise
    i_y = names.index("yield_shear") if "yield_shear" in names else None
    space = _LogSpace(start, names, free, bnd, kappa, fd_step)
    lo, hi, project, params, steps = space.lo, space.hi, space.project, space.params, space.steps

    def fun(x):
        return runner.run([params(x)], "point")[0]["residual"]

    def jac(x):
        x = project(x)
        h = steps(x)
        pts = [params(x)]
        for i in range(len(x)):
            xi = np.array(x, dtype=float)
            xi[i] += h[i]
            pts.append(params(xi))
        rs = runner.run(pts, "jacobian")
        r0 = rs[0]["residual"]
        return np.column_stack([(rs[i + 1]["residual"] - r0) / h[i] for i in range(len(x))])

    status_payload = {"status": "running", "scene": scene.name, "lattice": list(scene.lattice), "start": start}
    log.write_json("calibration.json", status_payload)
    x0 = np.zeros(len(free))

    restarts, nfev, njev, x_from = [], 0, 0, x0
    try:
        while True:
            res = least_squares(fun, x_from, jac=jac, bounds=(lo, hi), method="trf", x_scale=1.0,
                                ftol=1e-6, xtol=1e-4, gtol=1e-8, max_nfev=max_evals - nfev)
            nfev += int(res.nfev)
            njev += int(res.njev or 0)
            x_fit = project(res.x)  # the point actually run (τ_y on the law's limit if past it)
            J = jac(x_fit)  # at the solution (cached runs when res.jac was taken there)
            best = runner.run([params(x_fit)], "point")[0]
            # profile check, robust where the finite-difference Jacobian only sees integrator
            # noise: the distance with one parameter ×/÷ PROFILE_FACTOR (the others at the fit)
            prof_x, prof_keys = space.profile_points(x_fit)
            prof_runs = runner.run([params(x) for x in prof_x], "profile")
            # a profile point clearly better than the fit: the optimiser stopped on a plateau
            # (d(curve)/d(ln eta0) → 0 as eta0 → 0, so a start far below the damping that
            # shows in the curve sees no slope): start again from there, twice at most
            s2_here = float(best["residual"] @ best["residual"]) / max(len(best["residual"]) - len(free), 1) * objective.inflation
            gains = [float(best["residual"] @ best["residual"] - pr["residual"] @ pr["residual"]) / max(s2_here, 1e-300)
                     for pr in prof_runs]
            j = int(np.argmax(gains))
            if gains[j] > 4.0 and len(restarts) < 2 and max_evals - nfev >= 3:
                restarts.append({"from_x": x_fit.tolist(), "to_x": prof_x[j].tolist(), "delta_chi2_gain": gains[j],
                                 **{report_key(n): v for n, v in zip(names, params(prof_x[j]))}})
                x_from = prof_x[j]
                continue
            break
        fit = dict(zip(names, params(x_fit)))
        first = runner.run([params(x0)], "point")[0]
    finally:
        runner.close()
    A0_fit, eta0_fit = fit["A0"], fit["eta0"]
    r = best["residual"]
    n = len(r)
    u = _uncertainty(J, r, free, objective.inflation, prof_keys, prof_runs)
    std, sens, profile, identifiable = u["std_ln"], u["sensitivity_rms_rel_per_ln"], u["profile"], u["identifiable"]
    on_limit = (i_y is not None and "yield_shear" in free
                and fit["yield_shear"] >= kappa * A0_fit * (1.0 - 2 * LIMIT_MARGIN))
    warnings += _fit_warnings(free, std, sens, profile, identifiable, on_limit)
    yield_limit = None
    if i_y is not None:
        at_fit = kappa * A0_fit
        yield_limit = {"ratio_to_A0": kappa, "at_fitted_A0_Pa": at_fit, "reached": bool(on_limit),
                       "note": "the law refuses yield_shear above ratio_to_A0 × A0 (material.law = "
                               f"{law_name!r}: the bonds' yield stretch would leave their basins)"}
        if on_limit:
            warnings.append(f"yield_shear ended on the law's limit ({at_fit / 1e6:.4g} MPa = {kappa:.4g} × A0): the data asks "
                            f"for a larger yield stress than material.law = {law_name!r} can carry at this A0")
    if best["status"] != "completed":
        warnings.append(f"the run at the fitted values did not complete: {best['message']}")
    if res.status == 0 or nfev >= max_evals:
        warnings.append(f"the optimiser stopped at the evaluation budget (max_evals = {max_evals}) before converging")

    fitted_model = build_model(with_material(scene, A0_fit, eta0_fit, fit.get("yield_shear")))
    law = fitted_model.law
    fitted = {"A0_Pa": A0_fit, "A0_GPa": A0_fit / 1e9, "eta0_Pa_s": eta0_fit,
              "raw": {"A": law.A, "A_unit": f"N/m^{7 + law.p}", "f_N_s_per_m": law.f, "p": law.p},
              "shear_modulus_C44_Pa": law.elastic_constants()["C44"]}
    start_report = {"A0_Pa": start["A0"], "eta0_Pa_s": start["eta0"], "source": source, "precalibration": pre}
    bounds_report = {"A0_Pa": list(bnd["A0"]), "eta0_Pa_s": list(bnd["eta0"])}
    if i_y is not None:
        fitted.update(yield_shear_Pa=fit["yield_shear"], yield_shear_MPa=fit["yield_shear"] / 1e6,
                      yield_strain=fit["yield_shear"] / fitted["shear_modulus_C44_Pa"])
        start_report.update(yield_shear_Pa=start["yield_shear"], precalibration_yield=pre_yield)
        bounds_report["yield_shear_Pa"] = list(bnd["yield_shear"])
    report = {
        "status": "completed" if res.success else "stopped",
        "fitted_run_status": best["status"],
        "scene": scene.name, "lattice": list(scene.lattice), "spacing_mm": law.spacing * 1e3,
        "backend": backend, "backend_options": base["options"],
        "experiment": experiment.summary(),
        "unit_check_slope_to_saint_venant": unit_ratio,
        "law": law_name, "parameters": list(names),
        "fitted_parameters": free, "fixed_parameters": list(fix),
        "start": start_report,
        "bounds": bounds_report,
        "fitted": fitted,
        "yield_limit": yield_limit,
        "residual": {"rms_rel": float(np.linalg.norm(r)), "rms_Nm": float(np.linalg.norm(r)) * objective.scale,
                     "start_rms_rel": first["rms_rel"], "grid_points": n, "per_specimen": objective.per_specimen(best["branches"])},
        "scatter": objective.scatter(),
        "uncertainty": {"method": "Gauss–Newton: s²(JᵀJ)⁻¹ from the finite-difference Jacobian at the solution, "
                                  "s² = residual variance × grid/data inflation; assumes independent errors",
                        "std_ln": std, "rel_std_pct": {n_: 100.0 * (math.exp(v) - 1.0) if math.isfinite(v) and v < 50 else float("inf")
                                                       for n_, v in std.items()},
                        "correlation": u["correlation"], "correlation_matrix": u["correlation_matrix"],
                        "sensitivity_rms_rel_per_ln": sens, "identifiable": identifiable,
                        "inflation": objective.inflation, "profile": profile,
                        "profile_note": f"distance with one parameter ×/÷ {PROFILE_FACTOR:g} (others at the fit); "
                                        "Δχ² = change of the residual sum of squares / s²; identifiable: std of ln p < 0.5 "
                                        "and Δχ² > 4 both ways"},
        "evaluations": {"total": sum(runner.count.values()), **runner.count, "optimizer_nfev": nfev,
                        "optimizer_njev": njev},
        "wall_s": time.perf_counter() - t_start, "model_wall_s": runner.wall,
        "optimizer": {"status": int(res.status), "message": res.message, "x_ln_ratio": res.x.tolist(),
                      "restarts": restarts},
        "parallel": ("dask " + (scheduler if scheduler not in (None, "local") else "LocalCluster")) if runner.used_dask else
                    "serial" + (f" (runs shorter than {CLUSTER_MIN_RUN_S:g} s: no LocalCluster)" if runner.dask else ""),
        "warnings": warnings,
    }
    outputs = {}
    if folder is not None:
        outputs["evaluations"] = str(folder / "evaluations.jsonl")
        outputs["report"] = str(folder / "calibration.json")
        _write_curve(folder / "fitted_curve.csv", best["branches"])
        outputs["fitted_curve"] = str(folder / "fitted_curve.csv")
        if plot:
            tau = f", τ_y = {fit['yield_shear'] / 1e6:.4g} MPa" if i_y is not None else ""
            _write_overlay(experiment, best["branches"], folder / "overlay.png", start_branches=first["branches"],
                         title=f"{scene.name} [{'x'.join(map(str, scene.lattice))}]: A0 = {A0_fit / 1e9:.4g} GPa, "
                               f"eta0 = {eta0_fit:.3g} Pa·s{tau}, distance {np.linalg.norm(r):.3g}")
            outputs["overlay"] = str(folder / "overlay.png")
    report["outputs"] = outputs
    report["wall_s"] = time.perf_counter() - t_start
    report = _finite(report)  # strict JSON: an undetermined std is null, not Infinity
    log.write_json("calibration.json", report)
    return report


def _finite(o):
    """Non-finite floats → None, recursively (``json`` would write Infinity/NaN)."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, (float, np.floating)) and not math.isfinite(o):
        return None
    return o


def _write_curve(path: Path, branches: dict):

    lines = ["branch,twist_deg,torque_Nm"]
    for b, (tw, T) in sorted(branches.items()):
        lines += [f"{b},{a:.9g},{t:.9g}" for a, t in zip(tw, T)]
    text = "\n".join(lines) + "\n"
    atomic_write(path, lambda p: Path(p).write_text(text))


def _write_overlay(exp: Experiment, branches: dict, path, start_branches: dict | None = None, title: str = ""):
    """``overlay.png``: :func:`macromol.plots.calibration_overlay_figure`, written atomically at 120 dpi."""
    from .. import plots

    fig = plots.calibration_overlay_figure(exp, branches, start_branches, title)
    atomic_write(Path(path), lambda p: fig.savefig(p, dpi=120, format="png"))
    plots.plt.close(fig)
