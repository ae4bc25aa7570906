"""The slider law (core.slider, docs/model.md "A law that yields"): a rate-independent slip per bond.

Checked on the flow rule itself (a hand-computed bond history, the midpoint update and its
tangent, a property test), on the model (the paper's lattice is untouched, the reference and
the compiled kernels agree in both the ODE and the step form, the Jacobians against finite
differences), and on runs: a twist past yield leaves a residual twist that does not move with
a 10× rate change, the ledger closes with the slip's dissipation, and every back end that
runs the law agrees.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from macromol.core.forcelaw import ForceLaw
from macromol.core.model import build_model
from macromol.core.scene import SceneError, load_scene
from macromol.core.slider import SliderLaw, SlipBonds, shear_classes, slip_jacobian, slip_rate, slip_update


def _bond(n=8.0, ey=2e-3, d=np.sqrt(2), eta=0.0):
    return SlipBonds(np.zeros((1, 2), dtype=np.int64), np.array([d]), np.array([ey]), n, eta)


# ---- the law ------------------------------------------------------------------------------------
def test_the_slider_keeps_the_paper_lattice_and_its_elastic_constants():
    law = SliderLaw(spacing=1.0, A0=1.0, yield_shear=5e-6)
    paper = ForceLaw(spacing=1.0, A0=1.0)
    xi = np.linspace(0.8, 2.0, 301)
    np.testing.assert_array_equal(law.phi(xi), paper.phi(xi))
    for key, value in paper.elastic_constants().items():
        assert law.elastic_constants()[key] == pytest.approx(value, rel=1e-14)
    # shear-carrying classes: l√2 and l√3 for R = 2; R = 3 adds √5, √6, √8 (not 2l or 3l: axes only)
    assert [round(d**2) for d, *_ in shear_classes(2)] == [2, 3]
    assert [round(d**2) for d, *_ in shear_classes(3)] == [2, 3, 5, 6, 8]
    # every class yields at the same shear strain γ_y = τ_y / C44 in its favourable plane
    law = SliderLaw(spacing=1.0, A0=1e13, yield_shear=90e6)
    assert law.yield_strain == pytest.approx(90e6 / law.elastic_constants()["C44"], rel=1e-12)
    for d, e_y in law.class_yield_stretch().items():
        c = {2: 1 / np.sqrt(2), 3: 1 / np.sqrt(3)}[round(d**2)]
        assert e_y == pytest.approx(law.yield_strain * c, rel=1e-12)


def test_bonds_are_the_shear_classes_with_an_axial_component():
    m = build_model(load_scene("reversed-torsion-plastic", lattice="63"))
    b = m.bonds
    rest = m.lattice.positions
    dx = np.abs(rest[b.pairs[:, 0], 0] - rest[b.pairs[:, 1], 0])
    assert np.all(dx > 0.5 * m.lattice.spacing)  # no in-layer bond (they hold the section's shape)
    xi = np.linalg.norm(rest[b.pairs[:, 0]] - rest[b.pairs[:, 1]], axis=1) / m.lattice.spacing
    np.testing.assert_allclose(xi, b.distance, rtol=1e-12)
    assert set(np.round(b.distance**2).astype(int)) == {2, 3}
    assert len(b) == 240  # 7x3x3: 144 face diagonals and 96 body diagonals that cross a layer gap


# ---- the flow rule ------------------------------------------------------------------------------
def test_a_bond_history_by_hand_load_yield_unload_reverse():
    """ξ from d up by 3 e_y, back down by 6 e_y, in small steps: elastic to e_y, flow at e_y, elastic unloading."""
    bond = _bond()
    ey, d = bond.yield_stretch[0], bond.distance[0]
    path = np.concatenate([np.linspace(0, 3 * ey, 3001), np.linspace(3 * ey, -3 * ey, 6001)[1:]]) + d
    lam = np.zeros(1)
    e_hist, lam_hist = [], []
    for xi0, xi1 in zip(path[:-1], path[1:]):
        lam, _ = slip_update(np.array([xi0]), lam, np.array([xi1]), bond)
        e_hist.append(xi1 - d - lam[0])
        lam_hist.append(lam[0])
    e, lam_h = np.array(e_hist), np.array(lam_hist)
    up = slice(0, 3000)
    # below half the yield stretch the bond is elastic to (1/2)^8 = 0.4 % of its slope: by hand,
    # dλ/dξ = (e/e_y)^8 with e ≈ ξ − d there, so λ(e_y/2) ≈ e_y (1/2)^9 / 9
    assert lam_h[499] == pytest.approx(ey * 0.5**9 / 9, rel=0.02)
    # flow: the elastic stretch saturates at e_y (perfect plasticity), the slip takes the rest
    assert e[2999] == pytest.approx(ey, rel=1e-3)
    assert lam_h[2999] == pytest.approx(3 * ey - e[2999], rel=1e-9)
    # unloading is elastic: λ stays while e falls from e_y to −e_y/2
    down = (path[1:] < path[:-1]) & (e > -0.5 * ey) & (np.arange(len(e)) >= 3000)
    assert np.ptp(lam_h[down]) < 0.02 * ey
    # reverse flow at −e_y (symmetric: no hardening)
    assert e[-1] == pytest.approx(-ey, rel=1e-3)
    assert np.all(np.diff(lam_h[up]) >= 0) and np.all(np.diff(lam_h[3000:]) <= 0)


def test_the_ledger_of_a_bond_closes_with_the_slip_dissipation():
    law = ForceLaw(spacing=1.0, A0=1.0)
    bond = _bond()
    ey, d = bond.yield_stretch[0], bond.distance[0]
    path = d + ey * np.concatenate([np.linspace(0, 4, 4001), np.linspace(4, -2, 6001)[1:], np.linspace(-2, 1, 3001)[1:]])
    lam = np.zeros(1)
    work = diss = 0.0
    u0 = law.u(np.array([d]))[0]
    for xi0, xi1 in zip(path[:-1], path[1:]):
        lam1, _ = slip_update(np.array([xi0]), lam, np.array([xi1]), bond)
        xe = 0.5 * (xi0 + xi1) - 0.5 * (lam + lam1)[0]
        work += law.phi(np.array([xe]))[0] * (xi1 - xi0)          # F dξ on the bond (midpoint)
        diss += law.phi(np.array([xe]))[0] * (lam1 - lam)[0]       # F dλ in the slider
        lam = lam1
    stored = law.u(np.array([path[-1] - lam[0]]))[0] - u0
    assert diss > 0
    assert abs(work - stored - diss) <= 1e-6 * diss


def test_slip_update_tangent_matches_finite_differences():
    bond = SlipBonds(np.zeros((4, 2), dtype=np.int64), np.full(4, np.sqrt(2)), np.full(4, 2e-3), 8.0, 0.0)
    xi0 = np.sqrt(2) + np.array([1.5e-3, 2.1e-3, -1.9e-3, 0.5e-3])
    lam0 = np.array([0.0, 1e-3, -2e-3, 0.0])
    xi1 = xi0 + np.array([4e-4, 6e-4, -3e-4, -2e-4])  # two flowing, one reverse flowing, one unloading
    lam1, dl = slip_update(xi0, lam0, xi1, bond)
    h = 1e-9
    fd = (slip_update(xi0, lam0, xi1 + h, bond)[0] - slip_update(xi0, lam0, xi1 - h, bond)[0]) / (2 * h)
    np.testing.assert_allclose(dl, fd, rtol=1e-5, atol=1e-8)
    assert dl[3] == 0.0 and lam1[3] == lam0[3]


@settings(max_examples=200, deadline=None)
@given(e0=st.floats(-1.0, 1.0), step=st.floats(-3.0, 3.0), n=st.sampled_from([2.0, 4.0, 8.0, 16.0]))
def test_slip_is_monotone_dissipative_and_never_overshoots(e0, step, n):
    """Any step from any elastic stretch within yield (the states a run reaches): 0 ≤ dλ/dξ ≤ 1, λ moves with the stretch or not at all,
    the slip dissipates (F dλ ≥ 0), and the elastic stretch ends no farther out than it started or
    than e_y, plus half the step (the midpoint rule's own overshoot)."""
    ey, d = 2e-3, np.sqrt(2)
    bond = _bond(n=n, ey=ey)
    law = ForceLaw(spacing=1.0, A0=1.0)
    xi0 = np.array([d + e0 * ey])
    lam0 = np.zeros(1)
    xi1 = xi0 + step * ey
    lam1, dl = slip_update(xi0, lam0, xi1, bond)
    assert -1e-12 <= dl[0] <= 1.0 + 1e-12
    dlam = lam1[0] - lam0[0]
    assert dlam == 0.0 or np.sign(dlam) == np.sign(step)
    xe = 0.5 * (xi0 + xi1 - lam0 - lam1)
    assert law.phi(xe)[0] * dlam >= -1e-18
    # the midpoint stretch never passes e_y (if it did, the slip would exceed the step and pull it
    # back), so the end stretch is out by at most half a step
    e_mid = 0.5 * (xi0 + xi1 - lam0 - lam1)[0] - d
    assert abs(e_mid) <= max(abs(e0) * ey + 0.5 * abs(step) * ey * (abs(e0) < 1), ey) * (1 + 1e-9) + 1e-15
    e1 = xi1[0] - d - lam1[0]
    assert abs(e1) <= max(abs(e0) * ey, ey) * (1 + 1e-9) + 0.5 * abs(step) * ey + 1e-15


def test_the_flow_rule_is_rate_independent_and_unloads_elastically():
    bond = _bond()
    ey, d = bond.yield_stretch[0], bond.distance[0]
    xi = np.array([d + ey])
    for rate in (1e-6, 1.0, 1e3):  # λ̇ / ξ̇ does not depend on the rate
        assert slip_rate(xi, np.array([rate]), np.zeros(1), bond)[0] == pytest.approx(rate)
        assert slip_rate(xi, np.array([-rate]), np.zeros(1), bond)[0] == 0.0  # unloading


# ---- the model: reference, kernels, Jacobians ----------------------------------------------------
@pytest.fixture(scope="module")
def models():
    out = {}
    for name in ("clamped-torsion", "reversed-torsion"):
        m = build_model(load_scene(name, ["material.law=slider"], lattice="16"))
        from macromol.backends.kernels import CompiledModel

        out[name] = (m, CompiledModel(m))
    return out


def _state(m, seed=1):
    rng = np.random.default_rng(seed)
    q, v = m.initial_state()
    return (q + 1e-5 * rng.standard_normal(len(q)), 1e-3 * rng.standard_normal(len(v)),
            3e-4 * rng.standard_normal(len(m.bonds)))


@pytest.mark.parametrize("scene", ["clamped-torsion", "reversed-torsion"])
def test_kernels_agree_with_the_reference_at_given_slip(models, scene):
    m, cm = models[scene]
    q, v, lam = _state(m)
    cm.args.sl_ode[0] = 1
    try:
        cm.args.sl_lam1[:] = lam
        Q, aux = cm.forces(q, v, 0.01, 0.1)
        ev = m.evaluate(q, v, 0.01, 0.1, slip=lam, jacobian=True)
        np.testing.assert_allclose(Q, ev.force, rtol=1e-11, atol=1e-11 * np.max(np.abs(ev.force)))
        assert aux[4] == pytest.approx(ev.energy["pair"], rel=1e-12)
        assert aux[10] == pytest.approx(ev.rates["pair"], rel=1e-11)
        np.testing.assert_allclose(cm.args.sl_rate, ev.slip_rate, atol=1e-12 * np.max(np.abs(ev.slip_rate)))
        K, _ = cm.jacobian(q, v, 0.01, 0.1)
        assert abs(K - ev.stiffness).max() <= 1e-12 * abs(ev.stiffness).max()
    finally:
        cm.args.sl_ode[0] = 0


@pytest.mark.parametrize("scene", ["clamped-torsion", "reversed-torsion"])
def test_the_step_form_slips_as_the_core_update_and_its_jacobian_is_consistent(models, scene):
    m, cm = models[scene]
    q, v, lam = _state(m, seed=2)
    cm.reset_slip(q, 0.01, lam)
    rng = np.random.default_rng(3)
    q1 = q + 2e-5 * rng.standard_normal(len(q))
    cm.forces(q1, v, 0.01, 0.1)
    l1, dl = slip_update(cm.args.sl_xi0, lam, cm.args.sl_xi1, m.bonds)
    assert np.sum(l1 != lam) > 5  # some bonds slip in this step
    np.testing.assert_allclose(cm.args.sl_lam1, l1, atol=1e-15)
    np.testing.assert_allclose(cm.args.sl_dlam, dl, atol=1e-12)
    K = cm.jacobian(q1, v, 0.01, 0.1)[0].toarray()
    h, err = 1e-9, 0.0
    for i in range(0, 3 * m.n_free):
        dq = np.zeros(len(q1))
        dq[i] = h
        fd = (cm.forces(q1 + dq, v, 0.01, 0.1)[0] - cm.forces(q1 - dq, v, 0.01, 0.1)[0]) / (2 * h)
        err = max(err, np.max(np.abs(fd - K[:, i])))
    assert err <= 1e-6 * np.max(np.abs(K))
    # commit: the step's slip becomes the history, and it dissipated
    cm.forces(q1, v, 0.01, 0.1)
    assert cm.commit_slip() > 0
    np.testing.assert_allclose(cm.slip, l1, atol=1e-15)


def test_the_ode_form_jacobian_blocks_match_finite_differences(models):
    m, _ = models["reversed-torsion"]
    q, v, lam = _state(m, seed=4)
    th, om = 0.01, 0.1
    pos, vel = m.positions(q, th), m.velocities(v, th, om)
    dQ, Rq, Rv, Rl = (a.toarray() for a in slip_jacobian(m.law, m.bonds, pos, vel, m.slot, m.ndof, lam))
    base = m.evaluate(q, v, th, om, slip=lam)
    scale_r = np.max(np.abs(Rq)) + np.max(np.abs(Rv)) * 1e3
    for which, J, h in (("q", Rq, 1e-10), ("v", Rv, 1e-7)):
        for i in range(0, 3 * m.n_free, 2):
            dx = np.zeros(m.ndof)
            dx[i] = h
            a = (q + dx, v) if which == "q" else (q, v + dx)
            b = (q - dx, v) if which == "q" else (q, v - dx)
            fd = (m.evaluate(*a, th, om, slip=lam).slip_rate - m.evaluate(*b, th, om, slip=lam).slip_rate) / (2 * h)
            np.testing.assert_allclose(J[:, i], fd, atol=1e-5 * np.max(np.abs(J)) + 1e-12 * scale_r)
    for bnd in range(0, len(lam), 5):
        dl = np.zeros(len(lam))
        dl[bnd] = 1e-10
        fd_Q = (m.evaluate(q, v, th, om, slip=lam + dl).force - m.evaluate(q, v, th, om, slip=lam - dl).force) / 2e-10
        fd_r = (m.evaluate(q, v, th, om, slip=lam + dl).slip_rate - m.evaluate(q, v, th, om, slip=lam - dl).slip_rate) / 2e-10
        np.testing.assert_allclose(dQ[:, bnd], fd_Q, atol=1e-6 * np.max(np.abs(dQ)))
        np.testing.assert_allclose(Rl[:, bnd], fd_r, atol=1e-6 * np.max(np.abs(Rl)) + 1e-12)
    assert base.slip_rate is not None


# ---- scenes and refusals ---------------------------------------------------------------------------
@pytest.mark.parametrize("override,words", [
    ("material.slip_exponent=1", ["material.slip_exponent", "1", "≥ 2"]),
    ("material.hardening=1.5", ["material.hardening", "[0, 1)"]),
])
def test_bad_slider_values_name_key_value_and_allowed(override, words):
    with pytest.raises(SceneError) as info:
        load_scene("reversed-torsion-plastic", [override])
    for w in words:
        assert w in str(info.value)


def test_a_yield_too_large_for_the_slider_is_a_clear_error():
    with pytest.raises(SceneError, match=r"material\.yield_shear_MPa.*too large for the slider.*allowed: yield_shear <"):
        build_model(load_scene("reversed-torsion-plastic", ["material.yield_shear_MPa=5000"]))


def test_the_plastic_scene_is_the_slider():
    m = build_model(load_scene("reversed-torsion-plastic"))
    assert isinstance(m.law, SliderLaw) and m.law.yield_shear == pytest.approx(90e6) and m.bonds is not None
    assert build_model(load_scene("reversed-torsion")).bonds is None


@pytest.mark.parametrize("backend,options,match", [
    ("heyoka", {"__scene": "material.slip_exponent=7"}, "even integer material.slip_exponent only.*allowed"),
    ("numba-hht", {"evaluator": "reference"}, "evaluator = 'reference' cannot run the slider law.*allowed"),
    ("scipy-radau", {"linalg": "reduced"}, "linalg = 'reduced' cannot run the slider law.*allowed"),
])
def test_back_ends_that_cannot_run_the_slider_say_why(backend, options, match):
    from macromol.backends import get_backend
    from macromol.backends.base import BackendError

    extra = [options.pop("__scene")] if "__scene" in options else []
    m = build_model(load_scene("reversed-torsion-plastic", extra))
    with pytest.raises(BackendError, match=match):
        b = get_backend(backend)(m, **options)
        b.prepare()


# ---- runs ---------------------------------------------------------------------------------------
def _clamped(time_scale=1, backend="numba-hht", **options):
    from macromol.backends import get_backend

    ov = ["material.law=slider", "load.angles_deg=[3]", f"load.time_scale={time_scale}"]
    m = build_model(load_scene("clamped-torsion", ov))
    return get_backend(backend)(m, **options).run()


def test_a_twist_past_yield_leaves_a_rate_independent_residual_and_the_ledger_closes():
    from macromol.core.curves import curve_figures

    runs = {ts: _clamped(ts) for ts in (1, 10)}
    figs = {ts: curve_figures(r.samples) for ts, r in runs.items()}
    # the slip dissipates most of the driven work at any rate: not the elastic law's rate warning
    from macromol.cli import rate_warnings

    model = build_model(load_scene("clamped-torsion", ["material.law=slider", "load.angles_deg=[3]"]))
    assert rate_warnings(runs[1], model) == []
    for ts, r in runs.items():
        assert r.ok, r.message
        assert 1.5 < figs[ts]["residual_twist_deg"][3] < 2.9, figs[ts]
        assert r.energy_residual_rel() < 1e-2
        assert r.samples["D_pair_J"].iloc[-1] > 0.5 * r.samples["W_driven_J"].abs().max()  # the slip dissipated it
    r1, r10 = figs[1]["residual_twist_deg"][3], figs[10]["residual_twist_deg"][3]
    assert abs(r10 - r1) <= 0.02 * r1
    p1, p10 = figs[1]["peak_torque_Nm"][2], figs[10]["peak_torque_Nm"][2]
    assert abs(p10 - p1) <= 0.02 * p1


@pytest.mark.parametrize("backend,options", [("numba-explicit", {}), ("scipy-bdf", {"rtol": 1e-7})])
def test_explicit_and_scipy_agree_with_hht_on_the_slider(backend, options):
    from macromol.core.curves import curve_figures

    ref = curve_figures(_clamped(10, "numba-hht", tol=1e-7).samples)
    other = _clamped(10, backend, **options)
    assert other.ok, other.message
    f = curve_figures(other.samples)
    assert f["peak_torque_Nm"][2] == pytest.approx(ref["peak_torque_Nm"][2], rel=1e-2)
    assert f["residual_twist_deg"][3] == pytest.approx(ref["residual_twist_deg"][3], rel=1e-2, abs=0.011)
    assert other.energy_residual_rel() < 1e-3


def test_show_describes_the_slider(capsys):
    from macromol.cli import main

    assert main(["show", "reversed-torsion-plastic", "--lattice", "63"]) == 0
    out = capsys.readouterr().out
    assert "rate-independent slider" in out and "τ_y = 90 MPa" in out
    assert "l·1.414: 144 bonds" in out and "l·1.732: 96 bonds" in out


def test_a_restart_carries_the_slip_and_continues_the_plastic_history(tmp_path):
    import dataclasses

    from macromol.backends import get_backend
    from macromol.snapshots import SLIP_COLUMNS, SLIP_FILE, read_states, write_states
    from macromol.core.curves import curve_figures

    ov = ["material.law=slider", "load.angles_deg=[3]", "load.time_scale=10"]
    m = build_model(load_scene("clamped-torsion", ov))
    first = get_backend("numba-hht")(m)
    whole = first.run()
    assert whole.ok
    snap = first.snapshots[0]  # the end of the torsion mode: the slip is there, the unloading next
    assert snap.slip is not None and len(snap.slip) == len(m.bonds) and np.max(np.abs(snap.slip)) > 1e-4
    # written beside state.parquet and read back with it
    write_states(tmp_path / "state.parquet", first.snapshots, m.lattice.shape, m.bonds)
    back = read_states(tmp_path / "state.parquet")
    np.testing.assert_array_equal(back[0].slip, snap.slip)
    import pandas as pd

    assert list(pd.read_parquet(tmp_path / SLIP_FILE).columns) == list(SLIP_COLUMNS)
    res = {}
    for name in ("numba-hht", "numba-explicit", "scipy-bdf", "heyoka"):
        again = get_backend(name)(m).run(start=back[0])
        assert again.ok, (name, again.message)
        res[name] = again
    ref = curve_figures(whole.samples)["residual_twist_deg"][3]
    for name, again in res.items():
        # the unloading springs back from the plastic state: the residual of the uninterrupted run
        twist_end = np.degrees(again.samples["twist_rad"].iloc[-1])
        assert twist_end == pytest.approx(np.degrees(whole.samples["twist_rad"].iloc[-1]), abs=0.02), name
        assert twist_end > 0.5 * ref
    # without the slip (a snapshot of another law's run, or an old file) the restart is refused
    with pytest.raises(ValueError, match="slip = none is not allowed.*plastic slip of its"):
        dataclasses.replace(snap, slip=None).restart_state(m)


@pytest.mark.parametrize("switches", ["events", "select"])
def test_heyoka_rhs_with_slip_equals_the_kernels(switches):
    """heyoka's first-order Taylor coefficients at a deformed, moving state with slip: Q/M, λ̇ and the rates."""
    from macromol.backends import get_backend
    from macromol.backends.layout import RATE_INDEX

    m = build_model(load_scene("reversed-torsion-plastic", ["contact.stiction_velocity_mm_s=100"]), "16")
    # every contact candidate compiled in (contact_skin 1e9 l): _start keeps this integrator
    # and the comparison covers every candidate
    b = get_backend("heyoka")(m, tol=1e-12, switches=switches, contact_skin=1e9)
    b.prepare()
    S, ta = b.system, b.ta
    rng = np.random.default_rng(5)
    q, v = m.initial_state()
    l = m.lattice.spacing
    q[:-1] += 0.003 * l * rng.standard_normal(len(q) - 1)
    v[:-1] += 0.05 * rng.standard_normal(len(q) - 1)
    lam = 2e-3 * rng.standard_normal(len(m.bonds))
    theta, omega = m.controller.theta_start + 0.002, 0.3
    b.start_slip = lam
    b._start(q, v, 0.0, theta)
    ta.pars[S.par["omega"]] = omega * S.T0
    b._sync_flags(count=False)
    b.cm.args.sl_lam1[:] = lam
    Q, aux = b.cm.forces(q, v, theta, omega)
    rate = b.cm.args.sl_rate.copy()
    assert np.sum(rate != 0) > 5 and np.sum(rate == 0) > 5  # loading and unloading bonds
    ta.step(write_tc=True)
    d1 = ta.tc[:, 1]
    n3 = 3 * S.n_free
    acc = d1[S.n_pos: S.n_pos + n3] * l / S.T0**2 * m.lattice.masses[0]
    np.testing.assert_allclose(acc, Q[:n3], rtol=0, atol=1e-11 * np.max(np.abs(Q[:n3])))
    np.testing.assert_allclose(d1[S.slip_slice] / S.T0, rate, rtol=1e-9, atol=1e-12 * np.max(np.abs(rate)))
    np.testing.assert_allclose(d1[S.work_slice] * S.E0 / S.T0, aux[list(RATE_INDEX)], rtol=1e-9,
                               atol=1e-12 * np.max(np.abs(aux[list(RATE_INDEX)])))


def test_heyoka_runs_the_slider_and_agrees_with_hht():
    """+3° and back on the clamped 16 lattice (no friction: heyoka's practical case): peak, residual, ledger."""
    from macromol.core.curves import curve_figures

    ref = _clamped(10, "numba-hht", tol=1e-7)
    r = _clamped(10, "heyoka")
    assert r.ok, r.message
    f, g = curve_figures(r.samples), curve_figures(ref.samples)
    assert f["peak_torque_Nm"][2] == pytest.approx(g["peak_torque_Nm"][2], rel=1e-6)
    assert f["residual_twist_deg"][3] == pytest.approx(g["residual_twist_deg"][3], abs=1e-6)
    assert r.energy_residual_rel() < 1e-8
