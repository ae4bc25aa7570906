"""Unit table for scene files: convert numbers or strings such as ``"3 cm"`` to SI.

A bare number is in the key's own unit (the key's suffix, e.g. ``length_mm``); a string
carries its own unit, which must be of the key's kind. Everything returned is SI.
"""
from __future__ import annotations

import math
import numbers
import re

__all__ = ["SceneError", "UNITS", "to_si", "from_si", "unit_factor", "is_number", "article",
           "format_value", "format_duration"]


class SceneError(ValueError):
    """An invalid scene file, override or value; the message is one line naming the key,
    the value given and what is allowed."""


#: kind -> {unit as written: factor to SI}; spellings as listed are also the allowed text.
UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6},
    "angle": {"rad": 1.0, "deg": math.pi / 180},
    "pressure": {"Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "GPa": 1e9},
    "density": {"kg/m3": 1.0, "g/cm3": 1e3},
    "viscosity": {"Pa*s": 1.0, "Pa s": 1.0, "Pa.s": 1.0, "mPa*s": 1e-3},
    "velocity": {"m/s": 1.0, "mm/s": 1e-3},
    "angular velocity": {"rad/s": 1.0, "deg/s": math.pi / 180},
    "acceleration": {"m/s2": 1.0, "m/s^2": 1.0},
    "torque": {"N*m": 1.0, "N m": 1.0, "N*mm": 1e-3},
    "inertia": {"kg*m2": 1.0, "kg m^2": 1.0},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
}


def _canon(unit: str) -> str:
    """Spelling-insensitive form of a unit: 'kg m^2', 'kg·m²', 'kg*m2' -> 'kg*m2'."""
    u = " ".join(unit.split())
    for a, b in (("·", "*"), ("³", "3"), ("²", "2"), ("µ", "u"), ("μ", "u"), ("^", ""),
                 (" ", "*"), (".", "*")):
        u = u.replace(a, b)
    return u


_LOOKUP: dict[str, tuple[str, float]] = {
    _canon(u): (kind, f) for kind, table in UNITS.items() for u, f in table.items()}
_NUMBER_UNIT = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*(.*?)\s*$")


def article(word: str) -> str:
    """``'an angle'``, ``'a length'``."""
    return ("an " if word[:1] in "aeiou" else "a ") + word


def format_value(value) -> str:
    """Render a value as it would appear in TOML (``true``, ``'8x3x3'``, ``[30, -20]``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {format_value(v)}" for k, v in value.items()) + "}"
    return repr(value)


def format_duration(seconds: float) -> str:
    """Seconds as the user reads them: 45 s, 12 min, 3.2 h, 4.1 days (∞ when not finite)."""
    if not math.isfinite(seconds):
        return "∞"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def is_number(value) -> bool:
    """True for real numbers other than booleans (TOML ``true`` is not a number)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def unit_factor(kind: str, unit: str) -> float:
    """Factor that converts ``unit`` (of ``kind``) to SI; KeyError if it is not of that kind."""
    found = _LOOKUP.get(_canon(unit))
    if found is None or found[0] != kind:
        raise KeyError(f"{unit!r} is not a {kind} unit")
    return found[1]


def to_si(value, kind: str, key_unit: str, key: str) -> float:
    """Convert one scene value to SI.

    Parameters
    ----------
    value : float, int or str
        A number in ``key_unit``, or a string ``"<number> <unit>"`` with a unit of ``kind``.
    kind : str
        A kind in :data:`UNITS`, e.g. ``"length"``.
    key_unit : str
        The unit the key's name implies (``"mm"`` for ``length_mm``).
    key : str
        Dotted key, used in error messages.

    Returns
    -------
    float
        The value in SI units.

    Raises
    ------
    SceneError
        Wrong type (booleans included), unparsable string, unknown unit, unit of another
        kind, or a non-finite number; the message names the key, value and allowed units.
    """
    allowed = ", ".join(UNITS[kind])
    shown = f"{key} = {format_value(value)}"
    wrong_type = SceneError(f"{shown} has the wrong type: expected a number in {key_unit} or a "
                            f"string '<number> <unit>' with {article(kind)} unit ({allowed})")
    if is_number(value):
        number, factor = float(value), unit_factor(kind, key_unit)
    elif isinstance(value, str):
        m = _NUMBER_UNIT.match(value)
        if m is None or not m.group(2):
            raise wrong_type
        number, unit = float(m.group(1)), m.group(2)
        found = _LOOKUP.get(_canon(unit))
        if found is None:
            raise SceneError(f"{shown} has an unknown unit {unit!r}; "
                             f"allowed {kind} units: {allowed}")
        if found[0] != kind:
            raise SceneError(f"{shown} has the wrong unit: {unit!r} is {article(found[0])} unit; "
                             f"allowed {kind} units: {allowed}")
        factor = found[1]
    else:
        raise wrong_type
    if not math.isfinite(number):
        raise SceneError(f"{shown} is not a finite number; expected {article(kind)} in {key_unit}")
    return number * factor


def from_si(value: float, kind: str, key_unit: str) -> float:
    """Inverse of :func:`to_si` for a number: SI -> ``key_unit``, rounded to 12 digits."""
    return float(f"{value / unit_factor(kind, key_unit):.12g}")
