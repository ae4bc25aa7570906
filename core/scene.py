"""Scene files (TOML, docs/scene-schema.md) -> frozen, validated dataclasses in SI units.

One table, :data:`FIELDS`, drives parsing, defaults, range checks and :meth:`Scene.to_dict`;
every bad input raises :class:`SceneError` with a one-line message naming the key, the value
given and what is allowed. Cross-field rules (schedule/angles, grips, lattice) follow it.
"""
from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib  # type: ignore[no-redef]

from .grips import MAX_BACKLASH
from .units import SceneError, UNITS, format_value, from_si, is_number, to_si

__all__ = ["SceneError", "Scene", "SpecimenSpec", "MaterialSpec", "ContactSpec", "GripSpec",
           "LoadSpec", "NumericsSpec", "OutputSpec", "EnvironmentSpec", "FIELDS",
           "LATTICE_PRESETS", "parse_lattice", "load_scene", "bundled_scenes"]


# ---------------------------------------------------------------------------- checks
class _Check(NamedTuple):
    text: str                       # the "allowed" text of the schema
    ok: Callable[[Any], bool]
    phrase: str = "{t} {text}"      # wrong-type message: "expected " + phrase
    fail: str = "is outside the allowed range"


def _bound(op: str, lo: float) -> _Check:
    test = {">": lambda v: v > lo, "≥": lambda v: v >= lo}[op]
    return _Check(f"{op} {lo:g}", test)


def _interval(lo: float, hi: float, brackets: str) -> _Check:
    left_open, right_open = brackets[0] == "(", brackets[1] == ")"
    text = f"{brackets[0]}{lo:g}, {hi:g}{brackets[1]}"
    if left_open and right_open:
        text = "open interval " + text
    return _Check(text, lambda v: (v > lo if left_open else v >= lo)
                  and (v < hi if right_open else v <= hi), "{t} in the {text}"
                  if left_open and right_open else "{t} in {text}")


def _one_of(*values) -> _Check:
    text = ", ".join(format_value(v) for v in values[:-1]) + f" or {format_value(values[-1])}"
    return _Check(text, lambda v: v in values, "{t}: {text}", "is not one of the allowed values")


_ANY = _Check("", lambda v: True, "{t}")
_NONEMPTY = _Check("non-empty", lambda v: bool(v.strip()), "a non-empty string",
                   "is empty; allowed")
# the name becomes a folder name under runs/ (issue 21: "../../escape" wrote outside it)
_NAME_RE = re.compile(r"^[A-Za-z0-9_+=,@-][A-Za-z0-9_.+=,@ -]*$")
_NAME = _Check("a non-empty name of letters, digits, spaces and _ . + = , @ - (no '/', '\\' or leading '.')",
               lambda v: bool(_NAME_RE.match(v)) and len(v) <= 100, "a string: {text}", "is not allowed")
# the bound of a square socket's free play (core.grips.MAX_BACKLASH): angle values reach
# the check in SI (rad), the text names the key's unit
_BACKLASH = _Check(f"0 ≤ backlash < {math.degrees(MAX_BACKLASH):g} deg (a square bar in a square socket turns at most "
                   f"{math.degrees(MAX_BACKLASH):g}° before its corners point at the faces; core/grips.py)",
                   lambda v: 0.0 <= v < MAX_BACKLASH)
_LATTICE = _Check("16, 63, 160 or NXxNYxNZ", lambda v: True, "{t}: {text}")


# ---------------------------------------------------------------------------- the table
class Field(NamedTuple):
    """One scene key: TOML key, dataclass path, kind, key unit, default (file units), check."""
    key: str
    path: str
    kind: str        # str | bool | int | float | lattice | angles | a kind of units.UNITS
    unit: str | None
    default: Any     # in the key's unit; None = absent/derived
    check: _Check


_F = Field
FIELDS: tuple[Field, ...] = (
    _F("scene.name", "name", "str", None, None, _NAME),  # default: the file stem
    _F("scene.description", "description", "str", None, "", _ANY),
    _F("lattice.size", "lattice", "lattice", None, "16", _LATTICE),
    _F("specimen.length_mm", "specimen.length", "length", "mm", 30.0, _bound(">", 0)),
    _F("specimen.width_mm", "specimen.width", "length", "mm", 10.0, _bound(">", 0)),
    _F("specimen.density_g_cm3", "specimen.density", "density", "g/cm3", 2.64, _bound(">", 0)),
    _F("material.shear_modulus_GPa", "material.shear_modulus", "pressure", "GPa", 26.5,
       _bound(">", 0)),
    _F("material.A0_GPa", "material.A0", "pressure", "GPa", None, _bound(">", 0)),
    _F("material.eta0_Pa_s", "material.eta0", "viscosity", "Pa*s", 5.0e3, _bound("≥", 0)),
    _F("material.p", "material.p", "int", None, 0, _bound("≥", 0)),
    _F("material.s", "material.s", "float", None, 0.75, _interval(0.5, 1, "()")),
    _F("material.range", "material.interaction_range", "int", None, 2, _one_of(2, 3)),
    _F("material.law", "material.law", "str", None, "paper", _one_of("paper", "staircase", "slider")),
    _F("material.damping_envelope", "material.damping_envelope", "str", None, "literal", _one_of("literal", "step")),
    _F("material.yield_shear_MPa", "material.yield_shear", "pressure", "MPa", 90.0, _bound(">", 0)),
    _F("material.tooth_drop", "material.tooth_drop", "float", None, 0.1, _interval(0, 0.5, "(]")),
    _F("material.hardening", "material.hardening", "float", None, 0.0, _interval(0, 1, "[)")),
    _F("material.slip_exponent", "material.slip_exponent", "float", None, 8.0, _bound("≥", 2)),
    _F("contact.radius_mm", "contact.radius", "length", "mm", 0.5, _bound("≥", 0)),
    _F("contact.exponent", "contact.exponent", "float", None, 1.5, _bound("≥", 1)),
    _F("contact.stiffness_ratio", "contact.stiffness_ratio", "float", None, 1.0,
       _bound(">", 0)),
    _F("contact.reference_penetration", "contact.reference_penetration", "float", None, 0.01,
       _interval(0, 0.5, "(]")),
    _F("contact.damping_ratio", "contact.damping_ratio", "float", None, 1.0, _bound("≥", 0)),
    _F("contact.friction", "contact.friction", "float", None, 0.61, _interval(0, 2, "[]")),
    _F("contact.stiction_velocity_mm_s", "contact.stiction_velocity", "velocity", "mm/s", 1.0,
       _bound(">", 0)),
    _F("contact.friction_law", "contact.friction_law", "str", None, "regularised", _one_of("regularised", "elastic-stick")),
    _F("contact.tangential_stiffness_ratio", "contact.tangential_stiffness_ratio", "float", None, 0.8, _bound(">", 0)),
    _F("contact.stick_exponent", "contact.stick_exponent", "float", None, 8.0, _bound("≥", 2)),
    _F("grips.kind", "grips.kind", "str", None, "socket", _one_of("socket", "glued")),
    _F("grips.backlash_deg", "grips.backlash", "angle", "deg", 3.0, _BACKLASH),
    _F("grips.depth_layers", "grips.depth_layers", "int", None, 1, _bound("≥", 1)),
    _F("grips.axial_gap_mm", "grips.axial_gap", "length", "mm", None, _bound("≥", 0)),
    _F("grips.left_stiffness_ratio", "grips.left_stiffness_ratio", "float", None, 100.0,
       _bound(">", 0)),
    _F("grips.left_damping_ratio", "grips.left_damping_ratio", "float", None, 20.0,
       _bound(">", 0)),
    _F("grips.left_inertia_kg_m2", "grips.left_inertia", "inertia", "kg*m2", 1e-4,
       _bound(">", 0)),
    _F("load.schedule", "load.schedule", "str", None, "reversed", _one_of("reversed", "one-way")),
    _F("load.angles_deg", "load.angles", "angles", "deg", (30, -20, 10), _ANY),
    _F("load.rate_deg_s", "load.rate", "angular velocity", "deg/s", 5.0, _bound(">", 0)),
    _F("load.time_scale", "load.time_scale", "float", None, 1.0, _bound("≥", 1)),
    _F("load.initial_backlash", "load.initial_backlash", "bool", None, True, _ANY),
    _F("load.unload", "load.unload", "bool", None, True, _ANY),
    _F("load.control_angle_deg", "load.control_angle", "angle", "deg", 0.01, _bound(">", 0)),
    _F("load.contact_torque_Nm", "load.contact_torque", "torque", "N*m", None, _bound(">", 0)),
    _F("load.zero_torque_Nm", "load.zero_torque", "torque", "N*m", None, _bound(">", 0)),
    _F("numerics.pair_skin", "numerics.pair_skin", "float", None, 0.2, _interval(0, 1, "[]")),
    _F("output.sample_angle_deg", "output.sample_angle", "angle", "deg", 0.05, _bound(">", 0)),
    _F("environment.gravity_m_s2", "environment.gravity", "acceleration", "m/s2", 0.0, _ANY),
)
_BY_KEY = {f.key: f for f in FIELDS}
_SECTIONS = tuple(dict.fromkeys(f.key.split(".")[0] for f in FIELDS))
_TYPE = {"str": "a string", "bool": "true or false", "int": "an integer", "float": "a number",
         "lattice": "a string or an integer"}

LATTICE_PRESETS: dict[str, tuple[int, int, int]] = {
    "16": (4, 2, 2), "63": (7, 3, 3), "160": (10, 4, 4)}
_LATTICE_RE = re.compile(r"^\s*(\d+)\s*[xX×]\s*(\d+)\s*[xX×]\s*(\d+)\s*$")


def _convert(f: Field, value: Any) -> Any:
    """Type-check one value and convert it to SI (lattice stays text until the part is known)."""
    if f.kind in UNITS:
        return to_si(value, f.kind, f.unit, f.key)
    if f.kind == "angles":
        if not isinstance(value, (list, tuple)):
            raise SceneError(f"{f.key} = {format_value(value)} has the wrong type: expected a "
                             f"list of angles (numbers in deg or strings such as '30 deg')")
        return tuple(to_si(v, "angle", f.unit, f"{f.key}[{i}]") for i, v in enumerate(value))
    good = {"str": isinstance(value, str), "bool": isinstance(value, bool),
            "int": isinstance(value, int) and not isinstance(value, bool),
            "float": is_number(value) and math.isfinite(value),
            "lattice": isinstance(value, str) or (isinstance(value, int)
                                                  and not isinstance(value, bool))}[f.kind]
    if not good:
        expected = f.check.phrase.format(t=_TYPE[f.kind], text=f.check.text).strip()
        raise SceneError(f"{f.key} = {format_value(value)} has the wrong type: "
                         f"expected {expected}")
    return float(value) if f.kind == "float" else value


def _si_default(f: Field) -> Any:
    return None if f.default is None else _convert(f, f.default)


_DEFAULTS = {f.path: _si_default(f) for f in FIELDS if f.kind != "lattice"}
_DEFAULTS["lattice"] = LATTICE_PRESETS["16"]


# ---------------------------------------------------------------------------- dataclasses
def _d(path: str) -> Any:
    return dataclasses.field(default=_DEFAULTS[path])


@dataclass(frozen=True)
class SpecimenSpec:
    """The modelled part: length along x, square cross-section, density (SI)."""
    length: float = _d("specimen.length")
    width: float = _d("specimen.width")
    density: float = _d("specimen.density")


@dataclass(frozen=True)
class MaterialSpec:
    """Pair-force law parameters (SI); ``A0`` None means derived from ``shear_modulus``."""
    shear_modulus: float = _d("material.shear_modulus")
    A0: float | None = _d("material.A0")
    eta0: float = _d("material.eta0")
    p: int = _d("material.p")
    s: float = _d("material.s")
    interaction_range: int = _d("material.interaction_range")
    law: str = _d("material.law")
    damping_envelope: str = _d("material.damping_envelope")
    yield_shear: float = _d("material.yield_shear")
    tooth_drop: float = _d("material.tooth_drop")
    hardening: float = _d("material.hardening")
    slip_exponent: float = _d("material.slip_exponent")


@dataclass(frozen=True)
class ContactSpec:
    """Grip-particle contact (SI)."""
    radius: float = _d("contact.radius")
    exponent: float = _d("contact.exponent")
    stiffness_ratio: float = _d("contact.stiffness_ratio")
    reference_penetration: float = _d("contact.reference_penetration")
    damping_ratio: float = _d("contact.damping_ratio")
    friction: float = _d("contact.friction")
    stiction_velocity: float = _d("contact.stiction_velocity")
    friction_law: str = _d("contact.friction_law")
    tangential_stiffness_ratio: float = _d("contact.tangential_stiffness_ratio")
    stick_exponent: float = _d("contact.stick_exponent")


@dataclass(frozen=True)
class GripSpec:
    """Grips (SI); ``axial_gap`` None means equal to the side clearance."""
    kind: str = _d("grips.kind")
    backlash: float = _d("grips.backlash")
    depth_layers: int = _d("grips.depth_layers")
    axial_gap: float | None = _d("grips.axial_gap")
    left_stiffness_ratio: float = _d("grips.left_stiffness_ratio")
    left_damping_ratio: float = _d("grips.left_damping_ratio")
    left_inertia: float = _d("grips.left_inertia")


@dataclass(frozen=True)
class LoadSpec:
    """Loading schedule (SI, angles in rad); torques None means derived."""
    schedule: str = _d("load.schedule")
    angles: tuple[float, ...] = _d("load.angles")
    rate: float = _d("load.rate")
    time_scale: float = _d("load.time_scale")
    initial_backlash: bool = _d("load.initial_backlash")
    unload: bool = _d("load.unload")
    control_angle: float = _d("load.control_angle")
    contact_torque: float | None = _d("load.contact_torque")
    zero_torque: float | None = _d("load.zero_torque")


@dataclass(frozen=True)
class NumericsSpec:
    """Numerical parameters."""
    pair_skin: float = _d("numerics.pair_skin")


@dataclass(frozen=True)
class OutputSpec:
    """Output sampling (rad)."""
    sample_angle: float = _d("output.sample_angle")


@dataclass(frozen=True)
class EnvironmentSpec:
    """Environment (m/s², along −z)."""
    gravity: float = _d("environment.gravity")


_SPECS = {"specimen": SpecimenSpec, "material": MaterialSpec, "contact": ContactSpec,
          "grips": GripSpec, "load": LoadSpec, "numerics": NumericsSpec, "output": OutputSpec,
          "environment": EnvironmentSpec}


@dataclass(frozen=True)
class Scene:
    """A validated scene; every value SI. Build with :func:`load_scene` or :meth:`from_dict`."""
    name: str
    description: str = ""
    lattice: tuple[int, int, int] = _DEFAULTS["lattice"]
    specimen: SpecimenSpec = dataclasses.field(default_factory=SpecimenSpec)
    material: MaterialSpec = dataclasses.field(default_factory=MaterialSpec)
    contact: ContactSpec = dataclasses.field(default_factory=ContactSpec)
    grips: GripSpec = dataclasses.field(default_factory=GripSpec)
    load: LoadSpec = dataclasses.field(default_factory=LoadSpec)
    numerics: NumericsSpec = dataclasses.field(default_factory=NumericsSpec)
    output: OutputSpec = dataclasses.field(default_factory=OutputSpec)
    environment: EnvironmentSpec = dataclasses.field(default_factory=EnvironmentSpec)
    source: str | None = None

    @property
    def spacing(self) -> float:
        """Lattice spacing l [m] (cubic by construction)."""
        return self.specimen.length / (self.lattice[0] - 1)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, name: str = "scene",
                  source: str | None = None) -> "Scene":
        """Validate a nested dict shaped like a scene file.

        Parameters
        ----------
        data : mapping
            ``{section: {key: value}}`` in the file's units and key names.
        name : str
            Name used when ``scene.name`` is absent.
        source : str, optional
            Where the data came from (stored in :attr:`source`).

        Returns
        -------
        Scene

        Raises
        ------
        SceneError
            On any invalid key or value.
        """
        return _build(data, name, source)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Nested dict in the file's units and key names (what one would write as TOML).

        Absent optional values are omitted; so is ``material.shear_modulus_GPa`` when
        ``A0`` is given (the file may give only one). Unit values are rounded to 12
        significant digits so that a dump/load round trip reproduces the dict exactly.

        Returns
        -------
        dict
        """
        out: dict[str, dict[str, Any]] = {}
        for f in FIELDS:
            v = _get(self, f.path)
            if v is None or (f.key == "material.shear_modulus_GPa"
                             and self.material.A0 is not None):
                continue
            if f.kind in UNITS:
                v = from_si(v, f.kind, f.unit)
            elif f.kind == "angles":
                v = [from_si(a, "angle", f.unit) for a in v]
            elif f.kind == "lattice":
                v = "x".join(str(n) for n in v)
            section, key = f.key.split(".")
            out.setdefault(section, {})[key] = v
        return out

    def hash(self) -> str:
        """First 16 hex digits of the sha256 of the canonical JSON of :meth:`to_dict`.

        Returns
        -------
        str
        """
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"),
                          ensure_ascii=False)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def replace(self, **changes: Any) -> "Scene":
        """:func:`dataclasses.replace`, then validate the result like a loaded file.

        Parameters
        ----------
        **changes
            Top-level fields, e.g. ``load=dataclasses.replace(scene.load, rate=0.1)``.

        Returns
        -------
        Scene

        Raises
        ------
        SceneError
            If the changed scene is invalid.
        """
        new = dataclasses.replace(self, **changes)
        _build(new.to_dict(), new.name, new.source)
        return new


def _get(scene: Scene, path: str) -> Any:
    obj = scene
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


# ---------------------------------------------------------------------------- lattice
def _lattice_allowed(length: float, width: float) -> str:
    ratio, examples = length / width, []
    for k in range(2, 202, 2):  # odd NY: a particle row on the axis, as in the 63 preset
        m = k * ratio
        if abs(m - round(m)) <= 1e-9 * max(1.0, m) and round(m) >= 1:
            size = (round(m) + 1, k + 1, k + 1)
            if size not in LATTICE_PRESETS.values():
                examples.append("x".join(map(str, size)))
        if len(examples) == 2:
            break
    eg = f", e.g. {', '.join(examples)}" if examples else " (none exists up to NY = 201)"
    part = f"{length * 1e3:g}×{width * 1e3:g}×{width * 1e3:g} mm"
    return (f"16, 63, 160 or NXxNYxNZ with (NX-1)/(NY-1) = {ratio:.4g} "
            f"for this {part} part{eg}")


def parse_lattice(text: str | int, length: float, width: float,
                  key: str = "lattice.size") -> tuple[int, int, int]:
    """Parse a lattice size and check it spans the part with a cubic spacing.

    Parameters
    ----------
    text : str or int
        A preset ``"16"``, ``"63"``, ``"160"`` (or the integer) or ``"NXxNYxNZ"``
        (``x``, ``X`` or ``×``).
    length, width : float
        Part length and (square) cross-section width [m].
    key : str
        Key named in error messages.

    Returns
    -------
    tuple of int
        ``(nx, ny, nz)`` with ``length/(nx-1) == width/(ny-1) == width/(nz-1)``.

    Raises
    ------
    SceneError
        Unknown format, a count below 2, or a non-cubic spacing.
    """
    shown = f"{key} = {format_value(text)}"
    if isinstance(text, bool) or not isinstance(text, (str, int)):
        raise SceneError(f"{shown} has the wrong type: expected a string: "
                         f"{_lattice_allowed(length, width)}")
    s = str(text).strip()
    m = _LATTICE_RE.match(s)
    if s in LATTICE_PRESETS:
        n = LATTICE_PRESETS[s]
        shown += f" ({'x'.join(map(str, n))})"
    elif m:
        n = tuple(int(g) for g in m.groups())
    else:
        raise SceneError(f"{shown} is not a lattice size; allowed: "
                         f"{_lattice_allowed(length, width)}")
    if min(n) < 2:
        raise SceneError(f"{shown} needs at least 2 particles along each axis; allowed: "
                         f"{_lattice_allowed(length, width)}")
    h = (length / (n[0] - 1), width / (n[1] - 1), width / (n[2] - 1))
    if max(h) - min(h) > 1e-9 * max(h):
        spacings = ", ".join(f"{x * 1e3:.4g}" for x in h)
        raise SceneError(f"{shown} is not cubic: spacings {spacings} mm; allowed: "
                         f"{_lattice_allowed(length, width)}")
    return n  # type: ignore[return-value]


# ---------------------------------------------------------------------------- validation
def _unknown(dotted: str, where: str = "") -> SceneError:
    keys, section, leaf = list(_BY_KEY), dotted.split(".")[0], dotted.rsplit(".", 1)[-1]
    by_lower = {k.lower(): k for k in keys + list(_SECTIONS)}
    leaves = {k.split(".")[1]: k for k in keys}
    own = [k.split(".")[1] for k in keys if k.startswith(section + ".")]
    match = ([by_lower[dotted.lower()]] if dotted.lower() in by_lower else
             [leaves[leaf]] if leaf in leaves else  # right key, wrong section
             [f"{section}.{m}" for m in difflib.get_close_matches(leaf, own, n=1)] if own else
             difflib.get_close_matches(dotted, keys + list(_SECTIONS), n=1))
    match = match or [leaves[m] for m in difflib.get_close_matches(leaf, list(leaves), n=1)]
    hint = (f"did you mean {match[0]!r}?" if match else
            f"allowed keys in [{section}]: "
            + ", ".join(k.split('.')[1] for k in keys if k.startswith(section + "."))
            if section in _SECTIONS else "allowed sections: " + ", ".join(_SECTIONS))
    return SceneError(f"unknown key {dotted!r}{where}; {hint}")


def _build(data: Mapping[str, Any], default_name: str, source: str | None) -> Scene:
    for section, table in data.items():
        if section not in _SECTIONS:
            first = next(iter(table), None) if isinstance(table, Mapping) else None
            raise _unknown(f"{section}.{first}" if first is not None else section)
        if not isinstance(table, Mapping):
            raise SceneError(f"{section} = {format_value(table)} has the wrong type: "
                             f"expected a table [{section}]")
        for key in table:
            if f"{section}.{key}" not in _BY_KEY:
                raise _unknown(f"{section}.{key}")

    given: dict[str, Any] = {}
    values: dict[str, Any] = {}
    for f in FIELDS:
        section, key = f.key.split(".")
        if key in data.get(section, {}):
            given[f.key] = raw = data[section][key]
            values[f.path] = v = _convert(f, raw)
            if f.kind not in ("angles", "lattice") and not f.check.ok(v):
                raise SceneError(f"{f.key} = {format_value(raw)} {f.check.fail}: "
                                 f"{f.check.text}")
        else:
            values[f.path] = f.default if f.kind == "lattice" else _DEFAULTS[f.path]
    values["name"] = values["name"] if "scene.name" in given else default_name

    def shown(key: str) -> str:
        f = _BY_KEY[key]
        v = given.get(key, list(f.default) if isinstance(f.default, tuple) else f.default)
        return f"{key} = {format_value(v)}" + ("" if key in given else " (the default)")

    if "material.shear_modulus_GPa" in given and "material.A0_GPa" in given:
        raise SceneError(f"{shown('material.A0_GPa')} and {shown('material.shear_modulus_GPa')}"
                         f" are both given; allowed: give one (A0 is derived from the shear "
                         f"modulus when absent)")
    values["lattice"] = n = parse_lattice(
        values["lattice"], values["specimen.length"], values["specimen.width"])
    if values["grips.depth_layers"] > n[0] // 2:
        raise SceneError(f"{shown('grips.depth_layers')} is outside the allowed range: "
                         f"1 ≤ n ≤ nx/2 = {n[0] // 2} for lattice {'x'.join(map(str, n))}")
    angles, schedule = values["load.angles"], values["load.schedule"]
    count, rule = {"reversed": (3, "3 non-zero values alternating in sign, e.g. [30, -20, 10]"),
                   "one-way": (1, "1 non-zero value, e.g. [30]")}[schedule]
    if (len(angles) != count or 0.0 in angles
            or any(a * b > 0 for a, b in zip(angles, angles[1:]))):
        raise SceneError(f"{shown('load.angles_deg')} is not allowed with "
                         f"{shown('load.schedule')}; allowed: {rule}")
    if values["grips.kind"] == "glued" and values["load.initial_backlash"]:
        raise SceneError(f"{shown('load.initial_backlash')} is not allowed with "
                         f"{shown('grips.kind')}: glued grips have no backlash; allowed: "
                         f"false (set load.initial_backlash = false)")

    kwargs: dict[str, dict[str, Any]] = {s: {} for s in _SPECS}
    for path, v in values.items():
        if "." in path:
            section, attr = path.split(".")
            kwargs[section][attr] = v
    return Scene(name=values["name"], description=values["description"], lattice=n,
                 **{s: cls(**kwargs[s]) for s, cls in _SPECS.items()}, source=source)


# ---------------------------------------------------------------------------- loading
def bundled_scenes() -> dict[str, Path]:
    """The scenes shipped in ``macromol.scenes``.

    Returns
    -------
    dict of str to pathlib.Path
        File stem -> path, sorted by name.
    """
    try:
        from importlib.resources import files
        folder = Path(str(files(__name__.rsplit(".", 2)[0] + ".scenes")))
    except (ImportError, TypeError, ValueError):  # not imported as part of the package
        folder = Path(__file__).resolve().parent.parent / "scenes"
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def _resolve(name_or_path: str | os.PathLike) -> Path:
    if isinstance(name_or_path, str) and not re.search(r"[/\\]|\.toml$", name_or_path):
        scenes = bundled_scenes()
        if name_or_path in scenes:
            return scenes[name_or_path]
        if not Path(name_or_path).exists():
            close = difflib.get_close_matches(name_or_path, list(scenes), n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise SceneError(f"scene {name_or_path!r} is neither a bundled scene nor a file; "
                             f"{hint}allowed: {', '.join(scenes)} or a path to a .toml file")
    return Path(name_or_path)


def _parse_override(item: str) -> tuple[str, Any]:
    key, eq, text = item.partition("=")
    key, text = key.strip(), text.strip()
    if not eq or not key:
        raise SceneError(f"--set {item!r} is malformed: expected key=value, "
                         f"e.g. --set material.s=0.8")
    if key not in _BY_KEY:
        raise _unknown(key, f" (in --set {item!r})")
    try:
        return key, tomllib.loads("v = " + text)["v"]
    except (tomllib.TOMLDecodeError, KeyError):
        return key, text


def load_scene(name_or_path: str | os.PathLike, overrides: Sequence[str] = (),
               lattice: str | None = None) -> Scene:
    """Load, override and validate a scene.

    Parameters
    ----------
    name_or_path : str or os.PathLike
        A bundled scene name (see :func:`bundled_scenes`) or a path to a TOML file.
    overrides : sequence of str
        ``key=value`` strings (CLI ``--set``); the value is read as a TOML value, or as a
        plain string if that fails, and validated like a file value.
    lattice : str, optional
        Replaces ``lattice.size``.

    Returns
    -------
    Scene

    Raises
    ------
    SceneError
        Unknown scene, unreadable file, malformed TOML, or any invalid key or value.
    """
    path = _resolve(name_or_path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as e:
        raise SceneError(f"cannot read scene file '{path}': {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"malformed TOML in '{path}': {e}") from None
    except UnicodeDecodeError as e:
        raise SceneError(f"scene file '{path}' is not UTF-8 text: {e}") from None
    items = [_parse_override(o) for o in overrides]
    if lattice is not None:
        items.append(("lattice.size", lattice))
    for key, value in items:
        section, leaf = key.split(".")
        table = data.setdefault(section, {})
        if not isinstance(table, dict):
            raise SceneError(f"{section} = {format_value(table)} has the wrong type: "
                             f"expected a table [{section}]")
        table[leaf] = value
    return _build(data, path.stem, str(path.resolve()))
