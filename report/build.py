"""Building a report: every result of the plan, its figures, captions, tables and page, in one call.

Contract: :func:`build_report` gets each result from :mod:`.store` (reused or computed, with
progress bars), draws the figures with :mod:`macromol.plots`, writes each as PNG and SVG,
and writes ``report.html`` and ``tables.json`` atomically; a second build with the same plan
recomputes nothing.
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ..progress import progress_bar
from ..fileio import atomic_write, json_default
from ..core.spectra import corner_psd, free_bar_frequencies
from ..verification.cases import window_overrides
from .captions import caption_acceleration, caption_energy, caption_hysteresis, caption_psd, caption_raw, caption_wp, \
    convergence_data, draw_plasticity, run_label
from .html import report_html
from .plan import DEFAULT_OUT, PLASTIC_SCENE, RUN_BACKEND, ReportPlan
from .store import RunStore, bench_references, bench_sweep, check_records, find_bench_table, read_bench_table, write_json
from .tables import report_tables, reproducibility

__all__ = ["PartsBar", "build_report"]


@dataclass
class PartsBar:
    """One tqdm bar over the report's parts (the back ends draw their own bar under it).

    Attributes
    ----------
    total : int
        Parts of the report.
    enabled : bool
        False: every method does nothing.
    """

    total: int
    enabled: bool
    bar: object = None
    _part: float = 0.0

    def __post_init__(self):
        self.bar = progress_bar(self.enabled, total=self.total, desc="report", unit="part", position=0, leave=True)

    def set_description(self, text):
        """Show ``report: TEXT`` beside the bar.

        Parameters
        ----------
        text : str
        """
        if self.bar is not None:
            self.bar.set_description(f"report: {text}")

    def step(self, text=""):
        """Finish the current part (the rest of it, when it moved in fractions); ``text`` describes the next.

        Parameters
        ----------
        text : str
        """
        if self.bar is not None:
            # the rest of the part (a part that advanced in fractions already has moved the bar)
            self.bar.update(1 - self._part)
            self._part = 0.0
            if text:
                self.set_description(text)

    def fraction(self, done: int, total: int, text: str = ""):
        """Move within the current part: ``done`` of its ``total`` runs are finished.

        Parameters
        ----------
        done, total : int
        text : str
        """
        if self.bar is not None and total > 0:
            f = min(done / total, 1.0)
            self.bar.update(f - self._part)
            self._part = f
            if text:
                self.set_description(text)

    def close(self):
        """Close the bar."""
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
    from ..core import build_model, load_scene
    from .. import plots

    t_start = time.perf_counter()
    out = Path(out)
    cache = out / "cache"
    figdir = out / "figures"
    store = RunStore(cache, runs_dir, refresh=refresh, progress=progress)
    n_parts = 2 * len(plan.lattices) + len(plan.window_lattices) + len(plan.checks) + 2 + 8 + ("plasticity" in plan.checks)
    bar = PartsBar(n_parts, progress)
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
            checks[name], check_info[name] = check_records(name, opts, cache, refresh)
            bar.step()
        # work–precision
        bar.set_description("work–precision")
        table_path = find_bench_table(bench)
        if table_path is not None:
            wp_source = f"bench table {table_path}"
        else:
            table_path = bench_sweep(plan, cache / "work-precision", progress,
                                      on_run=lambda done, total: bar.fraction(done, total, f"work–precision run {done}/{total}"))
            wp_source = (f"a small `bench work-precision` sweep run by the report ({', '.join(plan.wp_lattices)}; "
                         f"table {table_path})")
        wp = read_bench_table(table_path)
        wp_refs = bench_references(table_path)
        bar.step()

        # the paper's claims (verification/claims.py), from the runs above; what they add
        # (damping off, the explicit slice on the finest lattice) is kept in the cache
        bar.set_description("the paper's claims")
        claim_records, claims_wall, claim_data = _claims(plan, full, windows, wp, wp_refs, wp_source, checks, cache)
        bar.step()

        figures, captions = {}, {}
        finest = full[plan.lattices[-1]]
        flabel = run_label(finest)

        bar.set_description("figure: hysteresis")
        curves = {run_label(r): (r.particles, r.result.samples) for r in full.values()}
        yielding = {run_label(r): (r.particles, r.result.samples) for r in plastic.values()}
        figures["hysteresis"] = plots.save_figure(plots.hysteresis_figure(curves, yielding), figdir, "hysteresis")
        captions["hysteresis"] = caption_hysteresis(full, plastic)
        bar.step()

        bar.set_description("figure: raw torque")
        figures["raw_torque"] = plots.save_figure(plots.raw_torque_figure(finest.result.samples, flabel), figdir, "raw_torque")
        captions["raw_torque"] = caption_raw(finest)
        bar.step()

        bar.set_description("figure: corner acceleration")
        wfin = windows[plan.window_lattices[-1]] if windows else None
        fig = plots.corner_acceleration_figure(finest.result.samples, f"nine-mode run, {flabel}",
                                               wfin.result.samples if wfin else None,
                                               f"high-rate window run, {run_label(wfin)}" if wfin else "")
        figures["corner_acceleration"] = plots.save_figure(fig, figdir, "corner_acceleration")
        captions["corner_acceleration"] = caption_acceleration(finest, wfin, plan)
        bar.step()

        bar.set_description("figure: spectrum")
        spectra, psd_info = [], []
        for lat, w in windows.items():
            spec = corner_psd(w.result.samples)
            eig = free_bar_frequencies(build_model(load_scene(plan.scene, overrides=list(plan.overrides), lattice=lat)))
            spectra.append({"label": f"window, {run_label(w)}", "particles": w.particles, "f": spec["f"], "psd": spec["psd"],
                            "eigen_hz": eig})
            psd_info.append((w, spec, eig))
        coarse_spec = corner_psd(finest.result.samples)
        aliased = [{"label": f"nine-mode run, {flabel}, {coarse_spec['fs']:.3g} Hz samples (aliased)",
                    "f": coarse_spec["f"], "psd": coarse_spec["psd"]}]
        figures["acceleration_psd"] = plots.save_figure(plots.acceleration_psd_figure(spectra, aliased), figdir, "acceleration_psd")
        captions["acceleration_psd"] = caption_psd(psd_info, coarse_spec)
        bar.step()

        bar.set_description("figure: energy ledger")
        residuals = {run_label(r): (r.particles, r.result.samples) for r in full.values()}
        figures["energy_ledger"] = plots.save_figure(plots.energy_ledger_figure(finest.result.samples, flabel, residuals),
                                                     figdir, "energy_ledger")
        captions["energy_ledger"] = caption_energy(full, finest)
        bar.step()

        bar.set_description("figure: convergence")
        space, time_recs, vib_recs, conv_text = convergence_data(checks.get("convergence", []))
        figures["convergence"] = plots.save_figure(plots.convergence_figure(space, time_recs, vib_recs), figdir, "convergence")
        captions["convergence"] = conv_text
        bar.step()

        bar.set_description("figure: work–precision")
        figures["work_precision"] = plots.save_figure(plots.work_precision_figure(wp, references=wp_refs, source=f"lattice {', '.join(sorted(map(str, wp['lattice'].unique())))}" if "lattice" in wp else ""),
                                                      figdir, "work_precision")
        captions["work_precision"] = caption_wp(wp, wp_source, wp_refs)
        bar.step()

        bar.set_description("figure: damping claim")
        label, (damped, undamped) = next(iter(claim_data.undamped.items()))
        eta0 = load_scene(plan.scene, overrides=list(plan.overrides)).material.eta0
        fig = plots.damping_claim_figure(damped.samples, undamped.samples, f"{label.split(',')[0]}, {run_label(full[plan.lattices[0]])}",
                                         f"η0 = {eta0:g} Pa·s")
        figures["damping_claim"] = plots.save_figure(fig, figdir, "damping_claim")
        c6 = next(r for r in claim_records if r["case"]["claim"] == 6)
        captions["damping_claim"] = (f"The paper (l. 106): 'integration of the equations (2) is practically impossible unless "
                                     f"damping is taken into account'. Measured: {c6['figures']['measured']}. Verdict: "
                                     f"{c6['verdict']}. {c6['note']}")
        bar.step()

        if "plasticity" in checks:
            bar.set_description("figure: plasticity")
            figures["plasticity"], captions["plasticity"] = draw_plasticity(checks["plasticity"], figdir)
            bar.step()
    finally:
        bar.close()

    from ..verification.claims import claim_table

    tables = {"the paper's claims": claim_table(claim_records), **report_tables(plan, store, full, checks, check_info, wp, wp_source)}
    wall = time.perf_counter() - t_start
    meta = reproducibility(plan, full, wall, check_info, wp_source)
    tables["reproducibility"] = meta["table"]
    page = report_html(plan, figures, captions, tables, meta)
    html_path = out / "report.html"
    atomic_write(html_path, lambda p: Path(p).write_text(page, encoding="utf-8"))
    write_json(out / "tables.json", {k: v.to_dict(orient="records") for k, v in tables.items()})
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
    from ..verification.claims import ClaimData, claims
    from ..verification.records import VerifyOptions

    t0 = time.perf_counter()
    wl = windows.get(plan.lattices[0]) if windows else None
    data = ClaimData(plan.scene, tuple(plan.overrides), tuple(plan.lattices),
                     nine_mode={lat: r.result for lat, r in full.items()}, window=wl.result if wl is not None else None,
                     work_precision=wp.to_dict(orient="records"), wp_source=wp_source, plasticity=checks.get("plasticity"),
                     wp_floor={lat: r["distance"] for lat, r in wp_refs.items() if r.get("distance") is not None})
    opts = VerifyOptions(scene=plan.scene, lattices=tuple(plan.lattices), overrides=tuple(plan.overrides),
                         cache_dir=str(cache / "verify"))
    records = json.loads(json.dumps([r.as_dict() for r in claims(opts, data, progress=False)], default=json_default))
    return records, time.perf_counter() - t0, data
