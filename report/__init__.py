"""``macromol report``: runs, checks and benchmarks turned into one self-contained HTML report.

Contract: :func:`make_plan` states what a report contains (scene, lattices, the high-rate
window, which checks with which :class:`~macromol.verification.records.VerifyOptions`, the
work–precision source); :func:`build_report` gets every result it needs — from disk when a
matching one is there (``macromol run`` folders, the report's own cache), computed with
progress bars otherwise — draws the figures (:mod:`macromol.plots`), writes each as PNG and
SVG, and writes ``report.html`` with every figure embedded (base64) and the tables. Every
file is written atomically; a second build with the same plan recomputes nothing.

The package: :mod:`.plan` (what a report contains), :mod:`.store` (runs, check records and
the work–precision table, reused or computed), :mod:`.captions` and :mod:`.tables` (the text
and tables beside the figures), :mod:`.html` (the page), :mod:`.build` (:func:`build_report`)
and :mod:`.command` (``macromol report``; its arguments are declared in :mod:`macromol.cli`).
"""
from ..verification.cases import WindowSpec, window_overrides
from .build import build_report
from .command import run_command
from .plan import DEFAULT_BENCH, DEFAULT_OUT, REPORT_FILES, ReportPlan, make_plan
from .store import RunStore

__all__ = ["WindowSpec", "ReportPlan", "make_plan", "build_report", "run_command", "RunStore", "window_overrides",
           "DEFAULT_OUT", "DEFAULT_BENCH", "REPORT_FILES"]
