"""The staircase law (core.forcelaw.StaircaseLaw, docs/model.md "A law that yields").

Checked on the law itself (roots, elastic constants, yield stretch, hardening, exact
potential, continuity), through the scene (keys and their errors), on the back ends that must
run it or refuse it, and on a real short run: a twist past yield leaves a residual twist, the
energy ledger closes with the snaps' dissipation in the pair damping, and the residual does not
move when the rate changes 10× (rate-independence) where the paper's law with a large eta0 does.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from macromol.core import build_model, load_scene
from macromol.core.forcelaw import ForceLaw, StaircaseLaw, force_roots, lattice_distances, sawtooth, shear_stiffness_factor
from macromol.core.scene import SceneError


def _law(R=2, **kw):
    A0 = 26.5e9 / shear_stiffness_factor(R, 0, 0.75)
    return StaircaseLaw(spacing=1.0, A0=A0, interaction_range=R, **kw)


@pytest.mark.parametrize("R", [2, 3])
@pytest.mark.parametrize("hardening", [0.0, 0.05])
def test_same_lattice_same_elastic_constants(R, hardening):
    law, paper = _law(R, hardening=hardening), ForceLaw(spacing=1.0, A0=_law(R).A0, interaction_range=R)
    d = lattice_distances(R)
    np.testing.assert_allclose(law.phi(d), 0.0, atol=1e-15)  # every node is still an equilibrium
    np.testing.assert_allclose(law.dphi(d), paper.dphi(d), rtol=1e-12, atol=1e-18)
    for key, value in paper.elastic_constants().items():
        assert law.elastic_constants()[key] == pytest.approx(value, rel=1e-12)
    # the nearest bond and the bonds along the axes keep the paper's law; the others are staircases
    shear = {round(c.distance**2) for c in law.plastic_classes}
    assert shear == ({2, 3} if R == 2 else {2, 3, 5, 6, 8})
    xi = np.linspace(0.8, 1.2, 1001)
    np.testing.assert_array_equal(law.phi(xi), paper.phi(xi))


@pytest.mark.parametrize("R", [2, 3])
def test_potential_is_the_exact_antiderivative(R):
    law = _law(R, hardening=0.03)
    xi = np.linspace(0.85, R + 0.05, 600_001)
    f, u = law.phi(xi), law.u(xi)
    h = xi[1] - xi[0]
    # the midpoint rule of the force over each grid step against the potential's increment
    du = np.diff(u)
    mid = law.phi(0.5 * (xi[1:] + xi[:-1])) * h
    assert np.max(np.abs(du - mid)) <= 1e-6 * np.max(np.abs(f)) * h
    assert u[-1] == 0.0 and law.u(R - 1e-12) == pytest.approx(0.0, abs=1e-12)
    # continuous everywhere (no jump at a basin edge or a tooth edge)
    assert np.max(np.abs(np.diff(f))) <= 1e-3 * np.max(np.abs(f))
    assert np.max(np.abs(du)) <= 2 * np.max(np.abs(f)) * h


def test_teeth_yield_at_the_chosen_shear_strain():
    law = _law(yield_shear=90e6)
    gamma = law.yield_strain
    assert gamma == pytest.approx(90e6 / 26.5e9, rel=1e-12)
    for c in law.plastic_classes:
        # a bond at the rise's end: stretch a·ω = γ_y · c (its stretch under shear γ_y, best plane)
        e_y = law.rise_half_width * c.period
        assert e_y == pytest.approx(gamma * c.shear_factor, rel=1e-12)
        e = np.linspace(0, 3 * c.period, 30_001)
        f = law.phi(c.distance + e)
        assert np.max(f) == pytest.approx(c.slope * e_y, rel=2e-2)  # the yield force k_d a ω
        assert e[np.argmax(f)] == pytest.approx(e_y, rel=0.15)
        # past yield the force drops to the next well: a new equilibrium one period further
        assert law.phi(c.distance + c.period) == pytest.approx(0.0, abs=1e-15)
        assert law.dphi(c.distance + c.period) == pytest.approx(c.slope)
        assert np.min(law.dphi(c.distance + e)) < -5 * c.slope  # the snap: strongly unstable


def test_hardening_raises_the_yield_force_by_eta_k_per_stretch():
    soft, hard = _law(hardening=0.0), _law(hardening=0.1)
    c = hard.plastic_classes[0]
    n = 5
    # n wells further, the hardening spring carries η k_d n ω
    assert hard.phi(c.distance + n * c.period) == pytest.approx(0.1 * c.slope * n * c.period, rel=1e-12)
    assert soft.phi(c.distance + n * c.period) == pytest.approx(0.0, abs=1e-15)


def test_sawtooth_is_c1():
    a, eps = 0.45, 0.1
    z = np.linspace(-3, 3, 600_001)
    S, dS = sawtooth(z, a, eps)
    assert np.max(np.abs(np.diff(S))) < 1e-3
    np.testing.assert_allclose(np.gradient(S, z)[1:-1], dS[1:-1], atol=2e-3 * np.max(np.abs(dS)))
    assert np.max(np.abs(np.diff(dS))) < 1e-2 * np.max(np.abs(dS))
    np.testing.assert_allclose(sawtooth(np.arange(-3, 4), a, eps)[0], 0.0, atol=1e-15)


@pytest.mark.parametrize("override,words", [
    ("material.law=plastic", ["material.law", "plastic", "paper", "staircase", "slider"]),
    ("material.tooth_drop=0.7", ["material.tooth_drop", "0.7", "(0, 0.5]"]),
    ("material.hardening=1", ["material.hardening", "[0, 1)"]),
    ("material.yield_shear_MPa=-5", ["material.yield_shear_MPa", "-5", "> 0"]),
])
def test_bad_scene_values_name_key_value_and_allowed(override, words):
    with pytest.raises(SceneError) as info:
        load_scene("reversed-torsion-plastic", [override])
    for w in words:
        assert w in str(info.value)


def _staircase_scene(*extra):
    from macromol.verification.staircase import LAW_OVERRIDES

    return load_scene("reversed-torsion-plastic", [*LAW_OVERRIDES["staircase"], *extra])


def test_yield_too_large_for_the_basin_is_a_clear_error():
    scene = _staircase_scene("material.yield_shear_MPa=20000")
    with pytest.raises(SceneError, match=r"material\.yield_shear_MPa.*too large.*allowed: yield_shear <"):
        build_model(scene)


def test_staircase_law_is_an_option_of_the_plastic_scene_and_default_stays_the_paper():
    m = build_model(_staircase_scene())
    assert isinstance(m.law, StaircaseLaw) and m.law.yield_shear == pytest.approx(90e6)
    assert type(build_model(load_scene("reversed-torsion")).law) is ForceLaw


def test_heyoka_refuses_the_staircase_with_the_reason():
    from macromol.backends import get_backend
    from macromol.backends.base import BackendError

    m = build_model(_staircase_scene())
    with pytest.raises(BackendError, match="heyoka does not run material.law = 'staircase'.*allowed"):
        get_backend("heyoka")(m)


def _clamped_run(law, time_scale, backend="numba-hht", **options):
    from macromol.backends import get_backend

    ov = [f"material.law={law}", "material.eta0_Pa_s=5e5", "material.hardening=0.01", "load.angles_deg=[3]",
          f"load.time_scale={time_scale}"]
    m = build_model(load_scene("clamped-torsion", ov))
    return get_backend(backend)(m, **options).run()


def test_a_twist_past_yield_leaves_a_residual_twist_rate_independently():
    from macromol.core.curves import curve_figures

    # +3° and back on the clamped 16 lattice: the paper's law springs back to zero, the staircase
    # keeps most of the twist (first yield near 0.9°), at 5 °/s and at 50 °/s alike
    runs = {ts: _clamped_run("staircase", ts) for ts in (1, 10)}
    paper = _clamped_run("paper", 10)
    figs = {ts: curve_figures(r.samples) for ts, r in runs.items()}
    assert all(r.ok for r in runs.values()) and paper.ok
    assert abs(curve_figures(paper.samples)["residual_twist_deg"][3]) <= 0.011  # one control step
    for ts, f in figs.items():
        assert 1.5 < f["residual_twist_deg"][3] < 3.0, (ts, f)
        assert runs[ts].energy_residual_rel() < 1e-2
    r1, r10 = figs[1]["residual_twist_deg"][3], figs[10]["residual_twist_deg"][3]
    assert abs(r10 - r1) <= 0.05 * r1
    p1, p10 = figs[1]["peak_torque_Nm"][2], figs[10]["peak_torque_Nm"][2]
    assert abs(p10 - p1) <= 0.05 * p1
    # the paper's law at the same twist carries more torque: the staircase yielded
    assert curve_figures(paper.samples)["peak_torque_Nm"][2] > 2 * p10


def test_scipy_and_explicit_run_the_staircase_through_the_kernels():
    from macromol.core.curves import curve_figures

    hht = curve_figures(_clamped_run("staircase", 10).samples)
    radau = curve_figures(_clamped_run("staircase", 10, "scipy-radau", rtol=1e-6).samples)
    assert radau["residual_twist_deg"][3] == pytest.approx(hht["residual_twist_deg"][3], rel=1e-2)
    assert radau["peak_torque_Nm"][2] == pytest.approx(hht["peak_torque_Nm"][2], rel=1e-2)


def test_convergence_record_order_and_richardson_of_a_known_sequence():
    from macromol.verification.staircase import _convergence_record

    # values v(h) = 40 + 30 h² on h = 10, 5, 10/3 mm: order 2, Richardson limit 40
    h = [10e-3, 5e-3, 10e-3 / 3]
    loops = {lat: {"flow_torque_Nm": {2: 40 + 30 * (x * 1e2) ** 2}, "residual_twist_deg": {3: 29 - (x * 1e2) ** 2},
                   "peak_torque_Nm": {2: 50.0 + i}} for i, (lat, x) in enumerate(zip(("16", "63", "160"), h))}
    rec = _convergence_record(["16", "63", "160"], loops, h, "staircase")
    assert rec.verdict == "pass"
    assert rec.figures["flow_torque_Nm[2]_observed_order"] == pytest.approx(2.0, rel=1e-9)
    assert rec.figures["flow_torque_Nm[2]_richardson"] == pytest.approx(40.0, rel=1e-9)
    assert rec.figures["residual_twist_deg[3]_richardson"] == pytest.approx(29.0, rel=1e-9)
    # a non-monotone residual fails the check
    loops["63"]["residual_twist_deg"][3] = 30.0
    assert _convergence_record(["16", "63", "160"], loops, h, "staircase").verdict == "fail"


def test_loop_figures_of_a_real_short_run():
    from macromol.verification.staircase import loop_figures

    r = _clamped_run("staircase", 10)
    f = loop_figures(r.samples)
    # first yield: the continuum's estimate is 0.86°; the 16 lattice departs from its slope near it
    assert 0.3 < f["first_yield_twist_deg"] < 2.0
    assert f["spring_back_deg"][3] == pytest.approx(3.0 - f["residual_twist_deg"][3], abs=0.02)
    assert f["flow_torque_Nm"][2] <= f["peak_torque_Nm"][2]


def test_verify_staircase_is_registered_opt_in():
    from macromol.verification.registry import CHECKS, OPT_IN

    assert "staircase" in CHECKS and "staircase" in OPT_IN
