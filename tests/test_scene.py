"""Scene files: parsing, units, validation messages, overrides, round trip and hash."""
from __future__ import annotations

import dataclasses
import math
import os
import sys

import pytest
from hypothesis import given, strategies as st

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from macromol.core import units
from macromol.core.scene import (
    FIELDS, LATTICE_PRESETS, Scene, SceneError, bundled_scenes, load_scene, parse_lattice)
from macromol.core.units import to_si

DEG = math.pi / 180


@pytest.fixture
def write(tmp_path):
    """Write TOML text to a file and return its path."""
    def _write(text: str, name: str = "case.toml"):
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path
    return _write


# ------------------------------------------------------------------ bad inputs
# (id, TOML text, substrings the message must contain: key, value, allowed text)
BAD = [
    ("unknown-key", "[material]\nshear_modulus_Gpa = 26.5",
     ["'material.shear_modulus_Gpa'", "did you mean 'material.shear_modulus_GPa'?"]),
    ("unknown-section", "[materials]\ns = 0.7", ["'materials.s'", "did you mean 'material.s'?"]),
    ("unknown-empty-section", "[materail]", ["'materail'", "did you mean 'material'?"]),
    ("key-in-wrong-section", "[material]\nlength_mm = 30",
     ["'material.length_mm'", "did you mean 'specimen.length_mm'?"]),
    ("unknown-key-no-match", "[material]\nzzzzzz = 1",
     ["'material.zzzzzz'", "allowed keys in [material]", "eta0_Pa_s"]),
    ("string-for-float", '[material]\ns = "abc"',
     ["material.s = 'abc'", "wrong type", "open interval (0.5, 1)"]),
    ("float-for-int-p", "[material]\np = 1.5",
     ["material.p = 1.5", "wrong type", "expected an integer ≥ 0"]),
    ("bool-for-float", "[contact]\nfriction = true",
     ["contact.friction = true", "wrong type", "[0, 2]"]),
    ("bool-for-length", "[specimen]\nlength_mm = true",
     ["specimen.length_mm = true", "wrong type", "m, cm, mm, um"]),
    ("list-for-angle", "[grips]\nbacklash_deg = [3]",
     ["grips.backlash_deg = [3]", "wrong type", "rad, deg"]),
    ("number-string-without-unit", '[specimen]\nlength_mm = "30"',
     ["specimen.length_mm = '30'", "wrong type", "m, cm, mm, um"]),
    ("angle-unit-for-length", '[specimen]\nlength_mm = "30 deg"',
     ["specimen.length_mm = '30 deg'", "wrong unit", "angle", "m, cm, mm, um"]),
    ("unknown-unit", '[specimen]\nlength_mm = "3 furlong"',
     ["specimen.length_mm = '3 furlong'", "unknown unit 'furlong'", "m, cm, mm, um"]),
    ("length-unit-in-angles", '[load]\nangles_deg = [30, "20 mm", 10]',
     ["load.angles_deg[1] = '20 mm'", "wrong unit", "rad, deg"]),
    ("non-cubic-lattice", '[lattice]\nsize = "8x3x3"',
     ["lattice.size = '8x3x3' is not cubic: spacings 4.286, 5, 5 mm",
      "16, 63, 160 or NXxNYxNZ with (NX-1)/(NY-1) = 3 for this 30×10×10 mm part",
      "13x5x5, 19x7x7"]),
    ("non-square-lattice", '[lattice]\nsize = "13x5x4"',
     ["lattice.size = '13x5x4' is not cubic", "2.5, 2.5, 3.333 mm", "NXxNYxNZ"]),
    ("preset-on-other-part", '[lattice]\nsize = "16"\n[specimen]\nlength_mm = 40',
     ["lattice.size = '16' (4x2x2) is not cubic", "(NX-1)/(NY-1) = 4", "40×10×10 mm"]),
    ("lattice-garbage", '[lattice]\nsize = "big"', ["lattice.size = 'big'", "16, 63, 160"]),
    ("lattice-not-preset", "[lattice]\nsize = 17", ["lattice.size = 17", "16, 63, 160"]),
    ("lattice-too-small", '[lattice]\nsize = "1x1x1"',
     ["lattice.size = '1x1x1'", "at least 2", "NXxNYxNZ"]),
    ("s-0.5", "[material]\ns = 0.5",
     ["material.s = 0.5 is outside the allowed range: open interval (0.5, 1)"]),
    ("s-1.0", "[material]\ns = 1.0",
     ["material.s = 1.0 is outside the allowed range: open interval (0.5, 1)"]),
    ("s-1.2", "[material]\ns = 1.2",
     ["material.s = 1.2 is outside the allowed range: open interval (0.5, 1)"]),
    ("A0-zero", "[material]\nA0_GPa = 0", ["material.A0_GPa = 0", "allowed range: > 0"]),
    ("A0-negative", "[material]\nA0_GPa = -5.0",
     ["material.A0_GPa = -5.0", "allowed range: > 0"]),
    ("A0-negative-with-unit", '[material]\nA0_GPa = "-5 MPa"',
     ["material.A0_GPa = '-5 MPa'", "allowed range: > 0"]),
    ("eta0-negative", "[material]\neta0_Pa_s = -1.0",
     ["material.eta0_Pa_s = -1.0", "allowed range: ≥ 0"]),
    ("p-negative", "[material]\np = -1", ["material.p = -1", "allowed range: ≥ 0"]),
    ("p-non-integer", '[material]\np = "two"', ["material.p = 'two'", "an integer ≥ 0"]),
    ("range-4", "[material]\nrange = 4", ["material.range = 4", "2 or 3"]),
    ("backlash-negative", "[grips]\nbacklash_deg = -1.0",
     ["grips.backlash_deg = -1.0", "allowed range: 0 ≤ backlash < 45 deg"]),
    ("friction-negative", "[contact]\nfriction = -0.1",
     ["contact.friction = -0.1", "allowed range: [0, 2]"]),
    ("friction-2.5", "[contact]\nfriction = 2.5",
     ["contact.friction = 2.5", "allowed range: [0, 2]"]),
    ("penetration-0", "[contact]\nreference_penetration = 0",
     ["contact.reference_penetration = 0", "(0, 0.5]"]),
    ("time-scale-below-1", "[load]\ntime_scale = 0.5", ["load.time_scale = 0.5", "≥ 1"]),
    ("nan", "[numerics]\npair_skin = nan", ["numerics.pair_skin = nan", "[0, 1]"]),
    ("grip-kind", '[grips]\nkind = "clamped"', ["grips.kind = 'clamped'", "'socket' or 'glued'"]),
    ("schedule", '[load]\nschedule = "twice"', ["load.schedule = 'twice'", "'one-way'"]),
    ("empty-name", '[scene]\nname = ""', ["scene.name = ''", "non-empty"]),
    ("section-not-table", "material = 3", ["material = 3", "expected a table [material]"]),
    ("both-G-and-A0", "[material]\nshear_modulus_GPa = 26.5\nA0_GPa = 40",
     ["material.A0_GPa = 40", "material.shear_modulus_GPa = 26.5", "give one"]),
    ("reversed-same-sign", "[load]\nangles_deg = [30, 20, 10]",
     ["load.angles_deg = [30, 20, 10]", "'reversed'",
      "3 non-zero values alternating in sign"]),
    ("reversed-two-angles", "[load]\nangles_deg = [30, -20]",
     ["load.angles_deg = [30, -20]", "3 non-zero values alternating in sign"]),
    ("reversed-zero-angle", "[load]\nangles_deg = [30, 0, 10]",
     ["load.angles_deg = [30, 0, 10]", "3 non-zero values alternating in sign"]),
    ("one-way-default-angles", '[load]\nschedule = "one-way"',
     ["load.angles_deg = [30, -20, 10] (the default)", "'one-way'", "1 non-zero value"]),
    ("one-way-zero", '[load]\nschedule = "one-way"\nangles_deg = [0]',
     ["load.angles_deg = [0]", "1 non-zero value"]),
    ("glued-initial-backlash", '[grips]\nkind = "glued"\n[load]\ninitial_backlash = true',
     ["load.initial_backlash = true", "grips.kind = 'glued'",
      "set load.initial_backlash = false"]),
    ("glued-default-initial-backlash", '[grips]\nkind = "glued"',
     ["load.initial_backlash = true (the default)", "set load.initial_backlash = false"]),
    ("depth-layers", "[grips]\ndepth_layers = 3",
     ["grips.depth_layers = 3", "1 ≤ n ≤ nx/2 = 2 for lattice 4x2x2"]),
    ("depth-layers-zero", "[grips]\ndepth_layers = 0", ["grips.depth_layers = 0", "≥ 1"]),
]


@pytest.mark.parametrize("text, expected", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_input(write, text, expected):
    with pytest.raises(SceneError) as info:
        load_scene(write(text))
    message = str(info.value)
    assert "\n" not in message
    for part in expected:
        assert part in message


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(SceneError, match="cannot read scene file") as info:
        load_scene(path)
    assert str(path) in str(info.value) and "No such file" in str(info.value)


def test_directory_is_unreadable(tmp_path):
    with pytest.raises(SceneError, match="cannot read scene file") as info:
        load_scene(tmp_path)
    assert str(tmp_path) in str(info.value) and "directory" in str(info.value)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root can read a chmod 000 file")
def test_file_without_permission(write):
    path = write("[scene]\nname = 'x'\n")
    path.chmod(0)
    try:
        with pytest.raises(SceneError, match="Permission denied"):
            load_scene(path)
    finally:
        path.chmod(0o644)


def test_malformed_toml_names_file_and_line(write):
    path = write("[scene]\nname = 'x'\n[material\ns = 0.7\n")
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert str(path) in str(info.value) and "line 3" in str(info.value)


def test_unknown_bundled_name_suggests():
    with pytest.raises(SceneError, match="did you mean 'reversed-torsion'") as info:
        load_scene("reversed-torsoin")
    assert "clamped-torsion, one-way-torsion, reversed-torsion" in str(info.value)


# ------------------------------------------------------------------ good inputs
def test_bundled_scenes_listed_sorted():
    scenes = bundled_scenes()
    assert list(scenes) == ["clamped-torsion", "one-way-torsion", "reversed-torsion-plastic", "reversed-torsion-stick",
                            "reversed-torsion"]
    assert all(p.is_file() and p.suffix == ".toml" for p in scenes.values())


@pytest.mark.parametrize("name", sorted(bundled_scenes()))
def test_bundled_scene_loads(name):
    scene = load_scene(name)
    assert scene.name == name and scene.lattice == (4, 2, 2)
    assert scene.source == str(bundled_scenes()[name].resolve())
    assert "#" in bundled_scenes()[name].read_text()  # the values are commented


def test_bundled_values():
    rev, one, clamp = (load_scene(n) for n in
                       ("reversed-torsion", "one-way-torsion", "clamped-torsion"))
    assert rev.load.schedule == "reversed" and rev.grips.kind == "socket"
    assert rev.load.angles == pytest.approx((30 * DEG, -20 * DEG, 10 * DEG))
    assert rev.load.rate == pytest.approx(5 * DEG) and rev.load.initial_backlash
    assert rev.grips.backlash == pytest.approx(3 * DEG)
    assert one.load.schedule == "one-way" and one.load.angles == pytest.approx((30 * DEG,))
    assert not one.load.unload and not one.load.initial_backlash
    assert clamp.grips.kind == "glued" and clamp.grips.backlash == 0.0
    assert clamp.load.angles == pytest.approx((10 * DEG,)) and clamp.load.unload


def test_defaults_match_schema():
    s = Scene.from_dict({})
    assert s == Scene(name="scene")
    assert s.specimen.length == pytest.approx(0.030) and s.specimen.width == pytest.approx(0.010)
    assert s.specimen.density == pytest.approx(2640.0)
    assert s.material.shear_modulus == pytest.approx(26.5e9) and s.material.A0 is None
    assert (s.material.p, s.material.s, s.material.interaction_range) == (0, 0.75, 2)
    assert s.contact.radius == pytest.approx(0.5e-3) and s.contact.friction == 0.61
    assert s.contact.stiction_velocity == pytest.approx(1e-3)
    assert s.grips.axial_gap is None and s.grips.left_inertia == 1e-4
    assert s.load.contact_torque is None and s.load.zero_torque is None
    assert s.load.control_angle == pytest.approx(0.01 * DEG)
    assert s.output.sample_angle == pytest.approx(0.05 * DEG)
    assert s.environment.gravity == 0.0 and s.numerics.pair_skin == 0.2


def test_table_matches_dataclasses():
    scene = Scene(name="x")
    expected = {"name", "description", "lattice"} | {
        f"{top.name}.{attr.name}" for top in dataclasses.fields(Scene)
        if dataclasses.is_dataclass(getattr(scene, top.name))
        for attr in dataclasses.fields(getattr(scene, top.name))}
    assert {f.path for f in FIELDS} == expected


def test_scene_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        load_scene("clamped-torsion").material.s = 0.8


@pytest.mark.parametrize("value, kind, key_unit, si", [
    ("3 cm", "length", "mm", 0.03), (30, "length", "mm", 0.03), ("250 um", "length", "mm", 2.5e-4),
    (5, "angular velocity", "deg/s", 5 * DEG), ("0.1 rad/s", "angular velocity", "deg/s", 0.1),
    (2.64, "density", "g/cm3", 2640.0), ("2640 kg/m3", "density", "g/cm3", 2640.0),
    ("2.64 g/cm³", "density", "g/cm3", 2640.0), ("26.5 GPa", "pressure", "GPa", 26.5e9),
    ("36 kPa", "pressure", "GPa", 3.6e4), ("1 mPa*s", "viscosity", "Pa*s", 1e-3),
    ("2 Pa s", "viscosity", "Pa*s", 2.0), ("2 Pa.s", "viscosity", "Pa*s", 2.0),
    ("9.81 m/s^2", "acceleration", "m/s2", 9.81), ("3 mm/s", "velocity", "mm/s", 3e-3),
    ("5 N*mm", "torque", "N*m", 5e-3), ("2 N m", "torque", "N*m", 2.0),
    ("1e-4 kg m^2", "inertia", "kg*m2", 1e-4), ("3 ms", "time", "s", 3e-3),
    ("-90 deg", "angle", "deg", -math.pi / 2), ("1.5rad", "angle", "deg", 1.5),
], ids=lambda v: str(v))
def test_units_convert(value, kind, key_unit, si):
    assert to_si(value, kind, key_unit, "k") == pytest.approx(si, rel=1e-12)


def test_unit_strings_in_a_scene(write):
    s = load_scene(write('[specimen]\nlength_mm = "3 cm"\nwidth_mm = "1 cm"\n'
                         'density_g_cm3 = "2640 kg/m3"\n[load]\nrate_deg_s = "5 deg/s"\n'
                         'angles_deg = ["30 deg", -20, "0.17453292519943295 rad"]'))
    assert s.specimen.length == pytest.approx(0.03) and s.specimen.density == pytest.approx(2640)
    assert s.load.rate == pytest.approx(5 * DEG)
    assert s.load.angles == pytest.approx((30 * DEG, -20 * DEG, 10 * DEG))
    assert s.hash() == Scene.from_dict({}, name="case").hash()  # same physics, same hash


@pytest.mark.parametrize("bad", [True, None, [1], "mm", "3 deg"], ids=repr)
def test_to_si_rejects(bad):
    with pytest.raises(SceneError, match=r"^k = .*(m, cm, mm, um)"):
        to_si(bad, "length", "mm", "k")


@given(st.floats(allow_nan=False, allow_infinity=False, width=64),
       st.sampled_from(sorted(units.UNITS["length"])))
def test_to_si_string_is_number_times_factor(x, unit):
    assert to_si(f"{x!r} {unit}", "length", "mm", "k") == x * units.UNITS["length"][unit]


@pytest.mark.parametrize("text, n", [
    ("16", (4, 2, 2)), ("63", (7, 3, 3)), ("160", (10, 4, 4)), (16, (4, 2, 2)),
    ("13x5x5", (13, 5, 5)), ("19x7x7", (19, 7, 7)), ("13X5X5", (13, 5, 5)),
    ("19×7×7", (19, 7, 7)), (" 4 x 2 x 2 ", (4, 2, 2))])
def test_parse_lattice(text, n):
    assert parse_lattice(text, 0.030, 0.010) == n


def test_presets_are_cubic_for_the_default_part():
    for n in LATTICE_PRESETS.values():
        assert parse_lattice("x".join(map(str, n)), 0.030, 0.010) == n


def test_lattice_from_file_and_argument(write):
    assert load_scene(write("[lattice]\nsize = 63")).lattice == (7, 3, 3)
    assert load_scene("reversed-torsion", lattice="13x5x5").lattice == (13, 5, 5)
    assert load_scene("reversed-torsion", lattice="160").spacing == pytest.approx(0.01 / 3)
    with pytest.raises(SceneError, match="lattice.size = '8x3x3' is not cubic"):
        load_scene("reversed-torsion", lattice="8x3x3")


# ------------------------------------------------------------------ overrides
def test_overrides_apply():
    s = load_scene("reversed-torsion", overrides=[
        "grips.kind=glued", "load.initial_backlash=false", "load.angles_deg=[40,-20,10]",
        "material.s = 0.8", "specimen.density_g_cm3=2700 kg/m3", "lattice.size=63",
        "scene.description=a test"])
    assert s.grips.kind == "glued" and not s.load.initial_backlash and s.lattice == (7, 3, 3)
    assert s.load.angles == pytest.approx((40 * DEG, -20 * DEG, 10 * DEG))
    assert s.material.s == 0.8 and s.specimen.density == pytest.approx(2700)
    assert s.description == "a test"


def test_override_A0_on_bundled_scene():
    s = load_scene("reversed-torsion", overrides=["material.A0_GPa=40"])
    assert s.material.A0 == pytest.approx(40e9)


@pytest.mark.parametrize("override, expected", [
    ("material.s", ["--set 'material.s'", "key=value"]),
    ("=3", ["--set '=3'", "key=value"]),
    ("materal.s=0.7", ["'materal.s'", "did you mean 'material.s'?"]),
    ("material.s=1.2", ["material.s = 1.2", "open interval (0.5, 1)"]),
    ("material.p=1.5", ["material.p = 1.5", "an integer ≥ 0"]),
    ("specimen.length_mm=30 deg", ["specimen.length_mm = '30 deg'", "m, cm, mm, um"]),
    ("grips.kind=glued", ["load.initial_backlash = true", "set load.initial_backlash = false"]),
    ("load.angles_deg=[30,20,10]", ["load.angles_deg = [30, 20, 10]", "alternating in sign"]),
], ids=["no-equals", "no-key", "unknown-key", "out-of-range", "wrong-type", "wrong-unit",
        "glued", "angles"])
def test_bad_override(override, expected):
    with pytest.raises(SceneError) as info:
        load_scene("reversed-torsion", overrides=[override])
    for part in expected:
        assert part in str(info.value)


# ------------------------------------------------------------------ round trip and hash
@pytest.mark.parametrize("name", sorted(bundled_scenes()))
def test_to_dict_round_trip(name):
    s = load_scene(name, overrides=["specimen.length_mm=3 cm", "load.rate_deg_s=0.1 rad/s"])
    d = s.to_dict()
    assert d["lattice"]["size"] == "4x2x2" and d["specimen"]["length_mm"] == 30
    again = Scene.from_dict(d, source=s.source)
    assert again.to_dict() == d and again.hash() == s.hash()
    assert again.load.rate == pytest.approx(s.load.rate, rel=1e-12)


@pytest.mark.parametrize("name", sorted(bundled_scenes()))
def test_toml_round_trip(name, write):
    tomli_w = pytest.importorskip("tomli_w")
    s = load_scene(name, overrides=["material.A0_GPa=40", "grips.axial_gap_mm=0.2"])
    loaded = load_scene(write(tomli_w.dumps(s.to_dict()), name="dumped.toml"))
    assert loaded.to_dict() == s.to_dict() and loaded.hash() == s.hash()
    assert loaded.name == name and loaded.material.A0 == pytest.approx(40e9)
    assert "shear_modulus_GPa" not in s.to_dict()["material"]


def test_hash_stable_and_sensitive():
    a, b = load_scene("reversed-torsion"), load_scene("reversed-torsion")
    assert a.hash() == b.hash() and len(a.hash()) == 16
    int(a.hash(), 16)
    assert load_scene("reversed-torsion", overrides=["material.s=0.8"]).hash() != a.hash()
    assert load_scene("reversed-torsion", lattice="63").hash() != a.hash()
    assert load_scene("reversed-torsion", overrides=["material.s=0.75"]).hash() == a.hash()


def test_replace_validates():
    s = load_scene("clamped-torsion")
    t = s.replace(material=dataclasses.replace(s.material, s=0.8))
    assert t.material.s == 0.8 and t.hash() != s.hash()
    with pytest.raises(SceneError, match="material.s = 1.5 is outside"):
        s.replace(material=dataclasses.replace(s.material, s=1.5))
    with pytest.raises(SceneError, match="set load.initial_backlash = false"):
        s.replace(load=dataclasses.replace(s.load, initial_backlash=True))


def test_from_dict_accepts_tomllib_output():
    text = "[material]\ns = 0.6\n[load]\nschedule = 'one-way'\nangles_deg = [-15]\n"
    s = Scene.from_dict(tomllib.loads(text), name="t")
    assert s.name == "t" and s.material.s == 0.6 and s.load.angles == pytest.approx((-15 * DEG,))
