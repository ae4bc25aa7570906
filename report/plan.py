"""What a report contains: :class:`ReportPlan` and :func:`make_plan` (scene, lattices, window, checks, work–precision).

Contract: :func:`make_plan` refuses a bad lattice, scene or override before any run and
orders the lattices coarse → fine, so "finest" is the last one.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..verification.cases import WindowSpec

__all__ = ["DEFAULT_OUT", "REPORT_FILES", "DEFAULT_BENCH", "RUN_BACKEND", "PLASTIC_SCENE", "FULL_LATTICES",
           "QUICK_LATTICES", "ReportPlan", "make_plan"]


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
    from ..core.scene import parse_lattice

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
    from ..core import load_scene
    from ..verification.records import VerifyOptions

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
    from ..core.scene import parse_lattice

    nx, ny, nz = parse_lattice(lattice, 0.030, 0.010)
    return nx * ny * nz
