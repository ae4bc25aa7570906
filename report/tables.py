"""The report's tables: runs, torque–twist figures, check records and the reproducibility table.

Contract: every table is a :class:`pandas.DataFrame` keyed by its title; the HTML page and
``tables.json`` show the same ones.
"""
from __future__ import annotations

import dataclasses
import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

from ..fileio import versions
from ..core.columns import COL
from ..core.curves import curve_figures
from .plan import ReportPlan
from .store import RunStore, canonical_json

__all__ = ["report_tables", "reproducibility"]


def report_tables(plan, store: RunStore, full, checks, check_info, wp, wp_source) -> dict:
    """The report's tables, by title: runs, torque–twist figures, plasticity onset, stability,
    bond stiffness at the roots, agreement, convergence records, work–precision, check costs.

    Parameters
    ----------
    plan : ReportPlan
    store : RunStore
        Every run the report used (the run-statistics table).
    full : dict
        Lattice → :class:`~macromol.report.store.StoredRun` of the nine-mode runs.
    checks : dict
        Check name → records (dicts).
    check_info : dict
        Check name → source and wall time.
    wp : pandas.DataFrame
    wp_source : str

    Returns
    -------
    dict
        Title → :class:`pandas.DataFrame` (a table without records is left out).
    """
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


def reproducibility(plan: ReportPlan, full, wall, check_info, wp_source) -> dict:
    """The reproducibility table: scene, hashes, overrides, plan, every scene value, versions, commit, platform, command.

    Parameters
    ----------
    plan : ReportPlan
    full : dict
        Lattice → nine-mode :class:`~macromol.report.store.StoredRun`.
    wall : float
        The report's wall time [s].
    check_info : dict
    wp_source : str

    Returns
    -------
    dict
        ``table`` (a :class:`pandas.DataFrame` of item, value) and ``created`` (timestamp).
    """
    from ..core import load_scene

    sc = load_scene(plan.scene, overrides=list(plan.overrides))
    rows = [("scene", sc.name), ("scene file", str(plan.scene)), ("scene hash (lattice of the file)", sc.hash()),
            ("overrides", " ".join(plan.overrides) or "none"), ("lattices", ", ".join(plan.lattices)),
            ("quick", str(plan.quick)), ("window run", canonical_json(dataclasses.asdict(plan.window))),
            ("window lattices", ", ".join(plan.window_lattices))]
    for lat, r in full.items():
        rows.append((f"scene hash of the {r.shape} run", r.result.metadata.get("scene_hash")))
    for name, opts in plan.checks.items():
        rows.append((f"check {name}", canonical_json(dataclasses.asdict(opts))))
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
