"""``macromol report``: a real report from a tiny case, opened and checked like a reader would.

One report is built per module from a tiny reversed schedule on the 16 lattice (all nine
modes in a few tens of milliseconds simulated) with the verification's short case shrunk
the same way, so every figure comes from real runs and real check records; the tests then
decode every embedded image, read every table, and rebuild to see the cache at work.
"""
from __future__ import annotations

import base64
import dataclasses
import io
import json
import math
import xml.etree.ElementTree as ET
from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest

from macromol.core.columns import COL

from macromol.core.convergence import observed_order_nonuniform
from macromol.core.spectra import corner_psd
from macromol.report import WindowSpec, build_report, make_plan, window_overrides
from macromol.report.html import FIGURE_TITLES as _FIGURE_TITLES
from macromol.report.store import matching_run as _matching_run

# nine modes in ≈ 0.03 s at the scene's 5 °/s; samples every 0.0005° of drive (100 µs)
TINY = ("load.angles_deg=[0.02,-0.012,0.006]", "grips.backlash_deg=0.01", "output.sample_angle_deg=0.0005",
        "load.control_angle_deg=0.0005")
WINDOW = WindowSpec(first_angle_deg=0.01, backlash_deg=0.005, sample_s=4e-6, dt=1e-6)
RANGES = {"numba-hht": (1e-3, 1e-5), "scipy-radau": (1e-6,)}
# a cheap reference pair for the tiny case (the quick report's explicit reference takes 5 s here)
REFERENCE = (("numba-hht", {"dt": 5e-6}), ("numba-hht", {"dt": 1e-5}))


#: the quick report leaves out the plasticity map (issue 16: a full-report figure, minutes of runs)
QUICK_FIGURES = [k for k in _FIGURE_TITLES if k != "plasticity"]


def _plan():
    plan = make_plan("reversed-torsion", "16", quick=True)
    # the convergence check's lattice runs take only the short case's angles; the small
    # backlash (valid for its clamped scene too) keeps their 160 run short
    checks = {k: dataclasses.replace(v, overrides=("grips.backlash_deg=0.01",)) for k, v in plan.checks.items()}
    return dataclasses.replace(plan, overrides=TINY, window=WINDOW, checks=checks, wp_ranges=RANGES,
                               wp_reference=REFERENCE[0], wp_check_reference=REFERENCE[1])


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    from macromol.verification import dynamics

    mp = pytest.MonkeyPatch()
    # the run checks' short case shrunk to the tiny schedule (the checks read it at call time)
    mp.setattr(dynamics, "SHORT_OVERRIDES", TINY)
    out_dir = tmp_path_factory.mktemp("report")
    try:
        out = build_report(_plan(), out_dir, runs_dir=None, progress=False)
        yield out_dir, out
    finally:
        mp.undo()


class _Page(HTMLParser):
    """Images (src), SVG links (href) and tables (rows of cell texts) of the report."""

    def __init__(self):
        super().__init__()
        self.images, self.svgs, self.tables, self.figure_ids = [], [], {}, []
        self._table = None
        self._row = None
        self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src", ""))
        elif tag == "a" and a.get("href", "").startswith("data:image/svg+xml"):
            self.svgs.append(a["href"])
        elif tag == "h2" and a.get("id"):
            self.figure_ids.append(a["id"])
        elif tag == "table":
            self._table = a.get("data-name", f"table {len(self.tables)}")
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = [tag, ""]

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[1] += data

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append(tuple(self._cell))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self.tables[self._table].append(self._row)
            self._row = None
        elif tag == "table":
            self._table = None


def _page(out):
    p = _Page()
    p.feed(open(out["html"], encoding="utf-8").read())
    return p


def _number(text):
    try:
        return float(text)
    except ValueError:
        return None


def test_every_figure_is_embedded_and_decodes(built):
    from PIL import Image

    _, out = built
    page = _page(out)
    assert [k for k in _FIGURE_TITLES if k in page.figure_ids] == QUICK_FIGURES, "a figure section is missing"
    assert len(page.images) == len(QUICK_FIGURES)
    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        img = Image.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1], validate=True)))
        img.load()
        assert img.width > 400 and img.height > 250
        px = np.asarray(img.convert("L"), dtype=float)
        # a drawn figure has ink: many distinct grey levels and a real share of non-white pixels
        assert len(np.unique(px)) > 20 and np.mean(px < 200) > 0.01
    assert len(page.svgs) == len(QUICK_FIGURES)
    for href in page.svgs:
        root = ET.fromstring(base64.b64decode(href.split(",", 1)[1], validate=True))
        assert root.tag.endswith("svg") and len(list(root.iter())) > 50


def test_figure_files_are_written_as_png_and_svg(built):
    _, out = built
    assert set(out["figures"]) == set(QUICK_FIGURES)
    for name, files in out["figures"].items():
        png, svg = open(files["png"], "rb").read(), open(files["svg"], "rb").read()
        assert png[:8] == b"\x89PNG\r\n\x1a\n", name
        assert b"<svg" in svg[:2000], name


def test_tables_carry_numbers(built):
    _, out = built
    page = _page(out)
    for name in ("run statistics", "torque–twist figures", "stability verdicts", "work–precision", "reproducibility"):
        assert name in page.tables, f"table {name!r} missing; have {list(page.tables)}"
    assert any(n.startswith("back-end agreement") for n in page.tables)
    for name, rows in page.tables.items():
        header, body = rows[0], rows[1:]
        assert all(kind == "th" for kind, _ in header) and body, name
        numbers = [_number(text) for row in body for kind, text in row]
        assert any(v is not None and math.isfinite(v) for v in numbers), f"table {name!r} has no numbers"
    stats = page.tables["run statistics"]
    cols = [text for _, text in stats[0]]
    steps = [_number(row[cols.index("steps")][1]) for row in stats[1:]]
    assert all(s is not None and s > 0 for s in steps)
    status = [row[cols.index("status")][1] for row in stats[1:]]
    assert set(status) == {"completed"}, status
    repro = {row[0][1]: row[1][1] for row in page.tables["reproducibility"][1:]}
    assert len(repro["scene hash (lattice of the file)"]) == 16
    assert repro["version numpy"] == np.__version__


def test_the_page_opens_with_the_claims_table(built):
    from macromol.verification.claims import CLAIMS, VERDICTS

    _, out = built
    page = _page(out)
    assert list(page.tables)[0] == "the paper's claims"
    html_text = open(out["html"], encoding="utf-8").read()
    assert html_text.index("id='claims'") < html_text.index("id='hysteresis'")
    rows = page.tables["the paper's claims"]
    cols = [text for _, text in rows[0]]
    body = {int(r[cols.index("#")][1]): r for r in rows[1:]}
    assert sorted(body) == [c.number for c in CLAIMS]
    verdict = {n: r[cols.index("verdict")][1] for n, r in body.items()}
    assert set(verdict.values()) <= set(VERDICTS)
    assert verdict[1] == "confirmed" and verdict[4] == "confirmed"
    # the tiny schedule is elastic: every residual twist is the control resolution
    assert verdict[11] == "not reproduced"
    assert verdict[13] == "not testable here"
    assert all(r[cols.index("measured")][1] for r in body.values())
    recs = json.loads((out_dir_of(out) / "tables.json").read_text())["the paper's claims"]
    assert len(recs) == len(CLAIMS)


def out_dir_of(out):
    from pathlib import Path

    return Path(out["html"]).parent


def test_rebuild_reuses_every_run_and_check(built, tmp_path):
    from macromol.verification import dynamics

    out_dir, first = built
    assert any(r["source"] == "computed" for r in first["runs"])
    bench = tmp_path / "wp.csv"
    pd.DataFrame({"lattice": ["16", "16"], "backend": ["numba-hht", "numba-hht"], "knob": ["tol", "tol"],
                  "value": [1e-3, 1e-5], "error": [3e-3, 2e-5], "wall_s": [0.5, 2.0], "steps": [100, 900]}).to_csv(bench, index=False)
    mp = pytest.MonkeyPatch()
    mp.setattr(dynamics, "SHORT_OVERRIDES", TINY)
    try:
        again = build_report(_plan(), out_dir, runs_dir=None, bench=bench, progress=False)
    finally:
        mp.undo()
    assert {r["source"] for r in again["runs"]} == {"reused"}
    assert {c["source"] for c in again["checks"].values()} == {"reused"}
    assert str(bench) in again["work_precision_source"]
    wp = json.loads((out_dir / "tables.json").read_text())["work–precision"]
    assert [row["error"] for row in wp] == [3e-3, 2e-5]


def test_a_run_with_other_options_is_not_reused(built):
    out_dir, out = built
    folder = next(r["folder"] for r in out["runs"] if r["label"].startswith("window"))
    meta = json.loads(open(f"{folder}/run.json").read())
    wanted = {"scene_hash": meta["metadata"]["scene_hash"], "backend": "numba-hht", "options": meta["metadata"]["options"]}
    from pathlib import Path

    assert _matching_run(Path(folder), wanted) is not None
    assert _matching_run(Path(folder), {**wanted, "options": {**wanted["options"], "dt": 2e-6}}) is None
    assert _matching_run(Path(folder), {**wanted, "scene_hash": "0" * 16}) is None


def test_window_run_samples_densely_and_keeps_the_schedule_shape():
    ov = window_overrides("reversed-torsion", (), WindowSpec(first_angle_deg=0.05, backlash_deg=0.02, sample_s=2e-6, dt=5e-7))
    d = dict(o.split("=", 1) for o in ov)
    assert json.loads(d["load.angles_deg"]) == pytest.approx([0.05, -0.05 * 20 / 30, 0.05 * 10 / 30], rel=1e-5)
    assert float(d["output.sample_angle_deg"]) == pytest.approx(5.0 * 2e-6)  # 5 °/s × 2 µs
    assert float(d["grips.backlash_deg"]) == 0.02


def test_welch_psd_finds_a_known_tone():
    fs, f0 = 200e3, 31e3
    t = np.arange(0, 0.05, 1 / fs)
    s = pd.DataFrame({COL.t: t, COL.corner_ax: 3.0 * np.sin(2 * np.pi * f0 * t), COL.corner_ay: np.zeros_like(t),
                      COL.corner_az: np.zeros_like(t)})
    spec = corner_psd(s)
    assert spec["fs"] == pytest.approx(fs)
    assert spec["f"][np.argmax(spec["psd"])] == pytest.approx(f0, abs=2 * fs / spec["nperseg"])
    # Parseval: the PSD integrates to the variance (amplitude² / 2)
    df = spec["f"][1] - spec["f"][0]
    assert np.sum(spec["psd"]) * df == pytest.approx(4.5, rel=0.05)


def test_observed_order_with_uneven_refinement():
    h = np.array([10.0, 5.0, 10.0 / 3.0])
    assert observed_order_nonuniform(h, 1.0 + 2.0 * h ** 1.5) == pytest.approx(1.5, abs=1e-8)
    assert math.isnan(observed_order_nonuniform(h, np.array([1.0, 2.0, 1.0])))


@pytest.mark.parametrize("bad, key", [("17", "lattices"), ("16,16", "lattices"), ("", "lattices")])
def test_bad_lattices_name_the_key(bad, key):
    with pytest.raises(ValueError, match=key):
        make_plan("reversed-torsion", bad)


def test_bad_window_names_the_key():
    with pytest.raises(ValueError, match="window.dt"):
        WindowSpec(dt=-1.0)
    with pytest.raises(ValueError, match="window.dt"):
        WindowSpec(dt=1e-5, sample_s=1e-6)


def test_cli_report_rejects_a_missing_bench_table(tmp_path, capsys):
    from macromol.cli import main

    code = main(["report", "--quick", "--out", str(tmp_path / "r"), "--bench", str(tmp_path / "nope.csv"), "--no-progress"])
    assert code == 2
    assert "--bench" in capsys.readouterr().err


def test_work_precision_figure_rings_points_whose_ledger_is_broken():
    """The report's work-precision figure marks, as `macromol bench` does, a point whose own
    energy ledger misses by more than 1 %: its curve may be close to the reference by luck."""
    from macromol.plots import work_precision_figure

    table = pd.DataFrame({"backend": ["scipy-dop853", "scipy-dop853", "numba-hht"], "knob": ["rtol", "rtol", "tol"],
                          "value": [1e-3, 1e-7, 1e-5], "error": [5e-4, 7e-7, 3e-5], "wall_s": [438.0, 446.0, 1.25],
                          "energy_residual_rel": [0.998, 9e-8, 6e-4], "status": ["completed"] * 3})
    fig = work_precision_figure(table, "test")
    ax = fig.axes[0]
    rings = [c for c in ax.collections if len(c.get_offsets())]
    assert [tuple(o) for c in rings for o in c.get_offsets()] == [(438.0, 5e-4)]
    assert any("ledger residual > 1%" in t.get_text() for t in fig.legends[0].get_texts())
    # the second panel: each run's own ledger residual, drawn without a reference
    ledger_ax = fig.axes[1]
    assert sorted(tuple(line.get_ydata()) for line in ledger_ax.get_lines() if line.get_marker() not in (None, "None", "")) \
        == [(6e-4,), (0.998, 9e-8)]
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_work_precision_figure_names_the_allowed_time_axes():
    from macromol.plots import work_precision_figure

    table = pd.DataFrame({"backend": ["numba-hht"], "knob": ["tol"], "value": [1e-5], "error": [3e-5], "wall_s": [1.2]})
    with pytest.raises(ValueError, match=r"time_key='wall'.*'wall_s', 'cpu_s'"):
        work_precision_figure(table, time_key="wall")


# ---- issue 21.17: the report opened in a real browser, as a reader would ---------------------------
def _browser():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("macromol_tests_browser", Path(__file__).with_name("browser.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_report_in_headless_chromium(built, tmp_path):
    """Served on localhost and opened in Chromium: every figure decodes to a non-zero natural
    size, the console stays clean, the tables are there, the contents' anchors lead to their
    figures, and an SVG link downloads a drawable SVG."""
    out_dir, out = built
    _open_in_chromium(out_dir, out["html"], len(QUICK_FIGURES), tmp_path)


@pytest.mark.slow
def test_quick_report_in_headless_chromium(tmp_path, capsys):
    """The real `macromol report --quick` (16 and 63; ~10–15 min on a shared two-core machine)."""
    from macromol.cli import main

    _require_browser()
    out_dir = tmp_path / "report"
    assert main(["report", "--quick", "--out", str(out_dir), "--runs", str(tmp_path / "no-runs"), "--no-progress"]) == 0
    _open_in_chromium(out_dir, out_dir / "report.html", len(QUICK_FIGURES), tmp_path)


def _require_browser():
    """The browser module, or a skip naming what to install — a failure where the run says a
    browser must be there (``MACROMOL_REQUIRE_BROWSER=1``, set by ``.ci/run``): in CI a missing
    Chromium is a hole, not a pass."""
    import os

    br = _browser()
    why = br.missing()
    if why:
        if os.environ.get("MACROMOL_REQUIRE_BROWSER") == "1":
            pytest.fail(f"MACROMOL_REQUIRE_BROWSER=1 but {why}")
        pytest.skip(why)
    return br


def _open_in_chromium(out_dir, html_path, n_figures, tmp_path):
    import time
    from pathlib import Path

    br = _require_browser()
    page = Path(html_path).relative_to(out_dir).as_posix()
    downloads = tmp_path / "downloads"
    downloads.mkdir()
    with br.serve(out_dir) as url, br.chromium(tmp_path / "profile", downloads) as driver:
        driver.get(f"{url}/{page}")
        br.wait_loaded(driver)
        images = driver.execute_script(
            "return Array.from(document.images).map(i => [i.alt, i.naturalWidth, i.naturalHeight])")
        assert len(images) == n_figures
        for alt, w, h in images:
            assert w > 400 and h > 250, (alt, w, h)
        assert br.console_errors(driver) == []
        tables = driver.execute_script(
            "return Array.from(document.querySelectorAll('table')).map(t => [t.dataset.name, t.rows.length])")
        assert len(tables) >= 3 and all(rows > 1 for _, rows in tables), tables
        # the contents' links lead to the figure sections
        anchors = driver.execute_script("return Array.from(document.querySelectorAll('ol a')).map(a => a.hash)")
        assert anchors and all(driver.execute_script(f"return !!document.getElementById('{a[1:]}')") for a in anchors)
        # every SVG link's data decodes as an image in the browser ...
        sizes = driver.execute_async_script("""
            const done = arguments[arguments.length - 1];
            Promise.all(Array.from(document.querySelectorAll('a.svg')).map(a => new Promise(res => {
                const im = new Image(); im.onload = () => res([a.download, im.naturalWidth]);
                im.onerror = () => res([a.download, 0]); im.src = a.href; }))).then(done);""")
        assert len(sizes) == n_figures and all(w > 0 for _, w in sizes), sizes
        # ... and clicking one downloads it under its name
        first = driver.find_element("css selector", "a.svg")
        name = first.get_attribute("download")
        first.click()
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and not (downloads / name).exists():
            time.sleep(0.1)
        assert (downloads / name).exists(), f"clicking the SVG link did not download {name}"
        assert b"<svg" in (downloads / name).read_bytes()[:2000]
        assert br.console_errors(driver) == []


@pytest.mark.parametrize("times", [(0.3, 0.35, 0.42, 0.5), (1.55, 1.6, 3.1, 7.9), (0.05, 0.3, 2.0, 9.0), (1e-3, 0.1, 10.0, 300.0)],
                         ids=["under-a-decade", "quick-report", "two-decades", "five-decades"])
def test_work_precision_tick_labels_do_not_overlap(times):
    """The quick report's sweep spans 0.3–0.5 s: matplotlib labelled the minor ticks and drew
    3×10⁻¹ over 4×10⁻¹ (issue 21.17). Every visible tick label's box is apart from the next."""
    from macromol.plots import work_precision_figure

    n = len(times)
    # the quick report's HHT sweep on 16: tol 1e-5 and 1e-6 cost 1.55 and 1.6 s at the same error
    errors = [0.42, 0.087, 0.0329, 0.0328][::-1] if times[0] == 1.55 else [10.0 ** -k for k in range(2, 2 + n)]
    table = pd.DataFrame({"backend": ["numba-hht"] * n, "knob": ["tol"] * n, "value": [10.0 ** -k for k in range(3, 3 + n)],
                          "error": errors, "wall_s": list(times),
                          "energy_residual_rel": [1e-3] * n, "status": ["completed"] * n})
    fig = work_precision_figure(table)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            boxes = sorted((t.get_window_extent(renderer) for t in axis.get_ticklabels(minor=False) + axis.get_ticklabels(minor=True)
                            if t.get_text() and t.get_visible() and lo <= axis.convert_units(t.get_position()[axis is ax.yaxis]) <= hi),
                           key=lambda b: (b.x0, b.y0))
            assert len(boxes) >= 2, "an axis needs at least two labels to be read"
            for a, b in zip(boxes, boxes[1:]):
                assert not a.overlaps(b), (axis.axis_name, a, b)
            # labels at major ticks only: matplotlib's minor labels were the ones that collided
            assert not [t.get_text() for t in axis.get_ticklabels(minor=True) if t.get_text()], axis.axis_name
    # the knob labels of two neighbouring points do not cover each other
    notes = [t.get_window_extent(renderer) for t in fig.axes[0].texts]
    assert not any(a.overlaps(b) for i, a in enumerate(notes) for b in notes[i + 1:])
    import matplotlib.pyplot as plt

    plt.close(fig)
