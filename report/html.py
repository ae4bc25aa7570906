"""The report's page: ``report.html`` with every figure embedded (base64 PNG, SVG link) and the tables.

Contract: :func:`report_html` is a pure function of the plan, the figure files, captions,
tables and metadata; the page needs no other file (no network, an empty icon).
"""
from __future__ import annotations

import base64
import html
from pathlib import Path

import numpy as np
import pandas as pd

from .captions import fmt
from .plan import ReportPlan

__all__ = ["FIGURE_TITLES", "report_html"]


FIGURE_TITLES = {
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
        return f"<td>{fmt(float(v), 4)}</td>"
    s = "" if v is None else str(v)
    cls = "text"
    if s in ("pass", "fail", "stable", "marginal", "unstable", "claim-true", "claim-false", "info"):
        cls += f" verdict-{s}"
    return f'<td class="{cls}">{html.escape(s)}</td>'


def _table_html(name: str, df: pd.DataFrame) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = "".join("<tr>" + "".join(_cell(v) for v in row) + "</tr>" for row in df.itertuples(index=False, name=None))
    return f'<h3>{html.escape(name)}</h3>\n<table data-name="{html.escape(name)}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def report_html(plan: ReportPlan, figures, captions, tables, meta) -> str:
    """The page: header, contents, the paper's claims, every figure (base64 PNG, SVG link) with its caption, the tables.

    Parameters
    ----------
    plan : ReportPlan
    figures : dict
        Figure key (of :data:`FIGURE_TITLES`) → ``{"png": path, "svg": path}``.
    captions : dict
        Figure key → caption.
    tables : dict
        Title → :class:`pandas.DataFrame`; "the paper's claims" comes first.
    meta : dict
        ``created`` (the timestamp the header quotes).

    Returns
    -------
    str
        The HTML.
    """
    from ..core import load_scene

    sc = load_scene(plan.scene, overrides=list(plan.overrides))
    # the empty icon: served over HTTP, a page without one makes the browser ask for
    # /favicon.ico and log the 404 as a console error (found by the headless-Chromium test)
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><link rel='icon' href='data:,'><title>macromol report — {html.escape(sc.name)}</title>",
             f"<style>{_CSS}</style></head><body>",
             "<h1>Reversed torsion of an AlMg6 bar — macro-molecule model report</h1>",
             f"<p class='meta'>scene <b>{html.escape(sc.name)}</b> ({html.escape(sc.description)}), lattices "
             f"{html.escape(', '.join(plan.lattices))}{' — quick report' if plan.quick else ''}; created {html.escape(meta['created'])}."
             f" Every figure is embedded below as PNG; the SVG link beside each holds the vector version.</p>",
             "<h2>Contents</h2><ol><li><a href='#claims'>The paper's claims, checked</a></li>"
             + "".join(f"<li><a href='#{k}'>{html.escape(FIGURE_TITLES[k])}</a></li>" for k in figures)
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
        parts.append(f"<h2 id='{k}'>{html.escape(FIGURE_TITLES[k])}</h2><figure>"
                     f"<img alt='{html.escape(FIGURE_TITLES[k])}' src='data:image/png;base64,{png}'>"
                     f"<figcaption>{html.escape(captions[k])}"
                     f"<a class='svg' download='{k}.svg' href='data:image/svg+xml;base64,{svg}'>SVG</a></figcaption></figure>")
    parts.append("<h2 id='tables'>Tables</h2>")
    for name, df in tables.items():
        parts.append(_table_html(name, df))
    parts.append("</body></html>")
    return "\n".join(parts)
