"""What every check returns (:class:`Record`) and takes (:class:`VerifyOptions`)."""
from __future__ import annotations

from dataclasses import asdict, dataclass

from ..core import build_model, load_scene

__all__ = ["Record", "VerifyOptions", "material_overrides", "case_model"]


@dataclass
class Record:
    """One measured case of a check: what was measured, the figures and the verdict.

    Attributes
    ----------
    check : str
        The check's name (a check may return records of several names, e.g. root-stiffness).
    case : dict
        The case's parameters.
    figures : dict
        Named numbers (and a few flags or strings) measured.
    verdict : str
        "pass"/"fail" against a stated criterion, "stable"/"marginal"/"unstable" (spectrum),
        "claim-true"/"claim-false", "unfinished" (wall-time cap) or "info" (no criterion).
    note : str
        What the verdict compares, or why a case did not run.
    """
    check: str
    case: dict
    figures: dict
    verdict: str
    note: str = ""

    def as_dict(self) -> dict:
        """The record as a plain dict (JSON, the report's cache)."""
        return asdict(self)


@dataclass
class VerifyOptions:
    """What to verify: scene, lattices, back ends, and ``full`` for the larger cases.

    Attributes
    ----------
    scene : str
    lattices : tuple of str
    backends : tuple of str
        Back ends of the run checks (empty: the default pair; "all": every registered one).
    full : bool
    overrides : tuple of str
    run_wall_s : float
    cache_dir : str or None
    claims : tuple of int
    """

    scene: str = "reversed-torsion"
    lattices: tuple = ("16", "63")
    backends: tuple = ()
    full: bool = False
    overrides: tuple = ()
    #: wall-time cap of one verification run [s]; a run that reaches it is "unfinished"
    run_wall_s: float = 600.0
    #: where checks that keep their runs on disk (plasticity) cache them; None: no cache
    cache_dir: str | None = "runs/verify-cache"
    #: claim numbers the claims check evaluates (empty: all of them)
    claims: tuple = ()

    def lattice_list(self, extra_full=("160",)):
        """The lattices of a check: ``lattices``, and with ``full`` also ``extra_full``.

        Parameters
        ----------
        extra_full : sequence of str

        Returns
        -------
        list of str
        """
        lats = list(self.lattices)
        if self.full:
            lats += [l for l in extra_full if l not in lats]
        return lats


#: scene sections that say what is loaded and how, not what the material is: a check that
#: builds its own case on another scene (clamped static stiffness, free vibration, the
#: extremes' one-way case) keeps the user's material/contact/numerics overrides only
CASE_SECTIONS = ("load.", "grips.", "output.", "scene.", "lattice.")


def material_overrides(overrides) -> list:
    """The overrides that carry over to a check's own case (not load/grips/output).

    Parameters
    ----------
    overrides : sequence of str
        ``key=value`` scene overrides.

    Returns
    -------
    list of str
        Those whose key does not start with one of :data:`CASE_SECTIONS`.
    """
    return [o for o in overrides if not o.strip().startswith(CASE_SECTIONS)]


def case_model(scene, lattice, overrides=()):
    """The model of a check's case: ``scene`` with ``overrides`` on ``lattice``.

    Parameters
    ----------
    scene : str
        Bundled scene name or TOML path.
    lattice : str
        16, 63, 160 or NXxNYxNZ.
    overrides : sequence of str
        ``key=value`` scene overrides.

    Returns
    -------
    Model
    """
    return build_model(load_scene(scene, overrides=list(overrides)), lattice)
