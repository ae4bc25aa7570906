"""The fitted parameters: which ones a scene's law has, their report keys, bounds and the yield limit.

Contract: :func:`parameters_for` names what :func:`~macromol.calibrate.calibrate` fits
((A0, eta0) for the paper's law, τ_y added for a law that yields); :func:`parse_bounds`
turns given bounds into SI box bounds, refusing what the law cannot run;
:func:`with_material` puts a parameter point into a scene.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

__all__ = ["PARAMETERS", "YIELDING_LAWS", "YIELD_PARAMETERS", "ALL_PARAMETERS", "BOUNDS_OPTION", "LIMIT_MARGIN",
           "parameters_for", "report_key", "yield_limit_ratio", "with_material", "parse_bounds"]


#: the fitted parameters of the paper's law (lattice-independent: A0 [Pa], eta0 [Pa·s])
PARAMETERS = ("A0", "eta0")
#: the pair laws that yield (``material.law``): their yield stress τ_y is fitted beside A0, eta0
YIELDING_LAWS = ("slider", "staircase")
#: the fitted parameters of a law that yields: τ_y = ``material.yield_shear`` [Pa] added
YIELD_PARAMETERS = ("A0", "eta0", "yield_shear")
#: every parameter name any law may fit (what ``--fix`` accepts before the scene is known)
ALL_PARAMETERS = YIELD_PARAMETERS
#: SI unit suffix of each parameter's report key (``A0_Pa``, ``eta0_Pa_s``, ``yield_shear_Pa``)
_UNIT = {"A0": "Pa", "eta0": "Pa_s", "yield_shear": "Pa"}
#: default bounds: start ×/÷ this factor. A0: the elastic pre-calibration is good to ~20 %, so
#: 100 is generous; eta0: its start may be orders of magnitude off (it hardly shows in the
#: curve); yield_shear: the pre-calibration reads it off the measured peak torque through the
#: lattice's own plastic torque (within 1 % of the truth on the slider and staircase twins, 16
#: lattice), so 10 covers a scene value that is far off
_BOUND_FACTOR = {"A0": 100.0, "eta0": 1e4, "yield_shear": 10.0}
#: the command-line option that sets each parameter's bounds (for the error messages)
BOUNDS_OPTION = {"A0": "--A0-bounds", "eta0": "--eta0-bounds", "yield_shear": "--yield-shear-bounds"}
#: a τ_y the fit may take stays this fraction below the law's refusal limit κ·A0
LIMIT_MARGIN = 1e-3


def parameters_for(scene) -> tuple:
    """The parameters :func:`calibrate` fits for a scene's pair law.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    tuple of str
        ``("A0", "eta0")`` for the paper's law (``material.law = "paper"``);
        ``("A0", "eta0", "yield_shear")`` for a law that yields (``"slider"``, ``"staircase"``).
    """
    return YIELD_PARAMETERS if scene.material.law in YIELDING_LAWS else PARAMETERS


def report_key(name: str) -> str:
    """Report/log key of a parameter with its SI unit: ``A0_Pa``, ``eta0_Pa_s``, ``yield_shear_Pa``.

    Parameters
    ----------
    name : str
        One of :data:`ALL_PARAMETERS`.

    Returns
    -------
    str
    """
    return f"{name}_{_UNIT[name]}"


def yield_limit_ratio(scene) -> float | None:
    """κ = the largest yield stress the scene's law accepts, per unit A0 (None for the paper's law).

    The slider refuses a τ_y whose bond yield stretch would reach a quarter of its basin, the
    staircase one that leaves fewer than two teeth in a basin (:mod:`macromol.core.slider`,
    :class:`macromol.core.forcelaw.StaircaseLaw`). Both depend on τ_y only through the yield
    strain γ_y = τ_y / C44 with C44 ∝ A0, so the limit is exactly κ·A0 with κ fixed by (p, s, R)
    and the law's other constants. κ is found by bisection on the law's own constructor, so
    the refusal rule is stated once (in the law), not copied here.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    float or None
        κ [dimensionless: Pa of τ_y per Pa of A0], to a relative 1e-9.
    """
    if scene.material.law not in YIELDING_LAWS:
        return None
    from ..core.model import force_law
    from ..core.units import SceneError

    def accepted(ratio: float) -> bool:
        try:
            force_law(dataclasses.replace(scene.material, yield_shear=ratio), 1.0, 1.0)
            return True
        except SceneError:
            return False

    lo, hi = 1e-12, 10.0  # γ_y of 1e-12 is accepted by any law; a τ_y of 10 A0 by none
    if not accepted(lo) or accepted(hi):
        raise ValueError(f"material.law = {scene.material.law!r}: no yield-stress limit found between "
                         f"{lo:g} and {hi:g} × A0 (the law's refusal rule changed?)")
    while hi / lo > 1.0 + 1e-9:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if accepted(mid) else (lo, mid)
    return lo


def with_material(scene, A0: float, eta0: float, yield_shear: float | None = None):
    """The scene with the lattice-independent pair constants replaced (validated again).

    Parameters
    ----------
    scene : Scene
    A0 : float
        [Pa]
    eta0 : float
        [Pa·s]
    yield_shear : float, optional
        [Pa]; replaces ``material.yield_shear`` when given (laws that yield).

    Returns
    -------
    Scene
    """
    changes = {"A0": float(A0), "eta0": float(eta0)}
    if yield_shear is not None:
        changes["yield_shear"] = float(yield_shear)
    return scene.replace(material=dataclasses.replace(scene.material, **changes))


def parse_bounds(bounds, start: dict, names: Sequence[str] = PARAMETERS, law: str = "paper",
                  kappa: float | None = None, fixed: Sequence[str] = ()) -> dict:
    """Bounds {name: (lo, hi)} in SI for every parameter in ``names``.

    Default: start ×/÷ 100 (A0), ×/÷ 1e4 (eta0), ×/÷ 10 (yield_shear). A law that yields
    refuses τ_y > κ·A0 (:func:`yield_limit_ratio`): the upper bound of yield_shear is at most
    that limit at the largest A0 the fit may take (A0's upper bound, or A0 itself when fixed);
    below that A0 the limit moves with A0 and the fit projects τ_y onto it (see
    :func:`calibrate`). A given upper bound above it is refused, the default is cut to it.
    With yield_shear held (``fixed``) and A0 free, the lower bound of A0 is at least
    τ_y / κ in the same way.

    Raises
    ------
    ValueError
        An unknown parameter or one the law does not have, bounds that are not
        0 < low < high finite, that do not contain the start, or a yield_shear bound the law
        refuses: one line naming the parameter, the value and what is allowed.
    """
    out = {n: (start[n] / _BOUND_FACTOR[n], start[n] * _BOUND_FACTOR[n]) for n in names}
    given = {}
    for name, value in (bounds or {}).items():
        if name not in names:
            what = (f"{name} is not a parameter of material.law = {law!r}" if name in ALL_PARAMETERS
                    else f"unknown parameter {name!r}")
            raise ValueError(f"bounds: {what}; allowed: {', '.join(names)}")
        unit = _UNIT[name].replace("_", "·")
        try:
            lo, hi = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"bounds of {name} = {value!r} are not allowed: (low, high), two numbers in {unit}") from None
        if not (0 < lo < hi and math.isfinite(hi)):
            raise ValueError(f"bounds of {name} = ({lo!r}, {hi!r}) {unit} are not allowed: 0 < low < high, finite")
        if not lo <= start[name] <= hi:
            raise ValueError(f"bounds of {name} = ({lo:g}, {hi:g}) {unit} do not contain the start {start[name]:g} {unit}; "
                             f"allowed: low ≤ start ≤ high")
        given[name] = out[name] = (lo, hi)
    if "yield_shear" in names and kappa is not None:
        A0_max = start["A0"] if "A0" in fixed else out["A0"][1]
        limit = kappa * A0_max * (1.0 - LIMIT_MARGIN)
        lo, hi = out["yield_shear"]
        if hi > limit:
            if "yield_shear" in given:
                raise ValueError(
                    f"bounds of yield_shear = ({lo:g}, {hi:g}) Pa are not allowed for material.law = {law!r}: the law "
                    f"refuses τ_y above {kappa:.4g} × A0 (the bonds' yield stretch would leave their basins), i.e. above "
                    f"{kappa * A0_max:.4g} Pa at A0 = {A0_max:.4g} Pa (A0's {'value' if 'A0' in fixed else 'upper bound'}); "
                    f"allowed: high ≤ {limit:.4g} Pa ({limit / 1e6:.4g} MPa)")
            out["yield_shear"] = (lo, limit)
        if "yield_shear" in fixed and "A0" not in fixed:
            # a held τ_y needs A0 ≥ τ_y / κ: the lower bound of A0 is cut up to it
            A0_min = start["yield_shear"] / (kappa * (1.0 - LIMIT_MARGIN))
            lo, hi = out["A0"]
            if lo < A0_min:
                if "A0" in given:
                    raise ValueError(
                        f"bounds of A0 = ({lo:g}, {hi:g}) Pa are not allowed with yield_shear held at "
                        f"{start['yield_shear']:.4g} Pa: material.law = {law!r} refuses τ_y above {kappa:.4g} × A0; "
                        f"allowed: low ≥ {A0_min:.4g} Pa ({A0_min / 1e9:.4g} GPa)")
                out["A0"] = (A0_min, hi)
    return out
