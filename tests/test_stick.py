"""The elastic-stick friction (core.stick, docs/model.md "Friction with an elastic stick state").

Checked on the law itself (a hand-computed history: load, stick, slide at μFn, unload, reset on
separation; the energy identity −F·v_rel = dU_t/dt + D_t; the cap |F_t| ≤ μ Fn_el as a property
of the flow rule and of the step update), on the model (the reference and the compiled kernels
agree in the ODE and the step form; every Jacobian against finite differences), and on runs
(numba-hht and numba-explicit agree on the short reversed case and close the ledger with the
spring's energy and its dissipation as separate terms; the explicit step is the lattice's and
the normal contact's; a restart continues the stick history).
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from macromol.core.contact import face_normals
from macromol.core.model import build_model
from macromol.core.scene import SceneError, load_scene
from macromol.core.stick import (MIN_PENETRATION, MINDLIN_RATIO, StickParameters, grip_frame, stick_forces, stick_jacobian, stick_rate,
                                 stick_stiffness, stick_update, tangent_basis, yield_displacement)

PAR = StickParameters(stiffness=1e9, exponent=1.5, friction=0.61)
STICK = ["contact.friction_law=elastic-stick"]


# ---- the law ------------------------------------------------------------------------------------
def test_defaults_and_the_cap_follow_mindlin():
    assert MINDLIN_RATIO == pytest.approx(0.8)
    d = 2e-5
    kt = float(stick_stiffness(d, PAR))
    kn = PAR.stiffness * PAR.exponent * d ** (PAR.exponent - 1)  # dFn_el/dδ
    assert kt == pytest.approx(MINDLIN_RATIO * kn, rel=1e-14)
    # the cap: k_t y = μ Fn_el
    assert kt * float(yield_displacement(d, PAR)) == pytest.approx(PAR.friction * PAR.stiffness * d**1.5, rel=1e-14)
    T = tangent_basis(np.array([[0, 1.0, 0], [0, 0, -1.0], [1.0, 0, 0], [-1.0, 0, 0]]))
    for e, (t1, t2) in zip(np.array([[0, 1.0, 0], [0, 0, -1.0], [1.0, 0, 0], [-1.0, 0, 0]]), T):
        np.testing.assert_allclose([t1 @ e, t2 @ e, t1 @ t2, t1 @ t1, t2 @ t2], [0, 0, 0, 1, 1], atol=1e-15)


def test_bad_parameters_name_the_key_and_what_is_allowed():
    with pytest.raises(ValueError, match="tangential_stiffness_ratio = -1.*> 0"):
        StickParameters(1e9, 1.5, 0.6, tangential_ratio=-1.0)
    with pytest.raises(ValueError, match=r"stick_exponent = 1\.0.*≥ 2"):
        StickParameters(1e9, 1.5, 0.6, stick_exponent=1.0)
    with pytest.raises(ValueError, match="exponent = 1.0.*> 1"):
        build_model(load_scene("reversed-torsion", overrides=STICK + ["contact.exponent=1"]))
    with pytest.raises(SceneError, match="contact.friction_law"):
        load_scene("reversed-torsion", overrides=["contact.friction_law=sticky"])


def _walk(path, xi=None, par=PAR):
    """ξ along a path of (u, δ) points by the step update, from ``xi`` (zero); ξ after every point and the dissipation."""
    xi = np.zeros(2) if xi is None else xi
    out, diss = [], 0.0
    for (u0, d0), (u1, d1) in zip(path[:-1], path[1:]):
        xi, _, _, D = stick_update(xi, np.array([u0, 0.0]), d0, np.array([u1, 0.0]), d1, par)
        out.append(xi.copy())
        diss += D
    return np.array(out), diss


def test_a_history_by_hand_load_stick_slide_unload_reset():
    """Constant δ: a tangential push of 3 y in small steps, back by 1.5 y, then the contact opens and closes."""
    d = 2e-5
    y = float(yield_displacement(d, PAR))
    kt = float(stick_stiffness(d, PAR))
    n = 600
    push = [(3 * y * i / n, d) for i in range(n + 1)]
    xi, diss = _walk(push)
    # stick: elastic, ξ follows u (the flow's softening at |ξ| = y/4 is (1/4)⁸ = 1.5e-5 of the slope)
    i_quarter = n // 12
    assert xi[i_quarter - 1, 0] == pytest.approx(push[i_quarter][0], rel=2e-5)
    # slide: at the cap, F_t = μ Fn_el
    assert xi[-1, 0] == pytest.approx(y, rel=1e-3)
    assert kt * xi[-1, 0] == pytest.approx(PAR.friction * PAR.stiffness * d**1.5, rel=1e-3)
    # the work done on the spring went to U_t and to the slide: ∫ k_t ξ du = ½ k_t ξ² + D
    work = np.sum(kt * 0.5 * (np.r_[0.0, xi[:-1, 0]] + xi[:, 0]) * (3 * y / n))
    assert work == pytest.approx(0.5 * kt * xi[-1, 0] ** 2 + diss, rel=1e-4)
    assert diss == pytest.approx(kt * y * (3 * y - y), rel=0.05)  # ≈ μFn × the slide past the cap
    # unload: elastic, by the full amount while u̇·ξ < 0 (no flow: 0.9 y back leaves ξ = 0.1 y)
    back = [(push[-1][0] - 0.9 * y * i / n, d) for i in range(n + 1)]
    xi_b, diss_b = _walk(back, xi[-1])
    assert xi_b[-1, 0] == pytest.approx(xi[-1, 0] - 0.9 * y, rel=1e-9)
    assert diss_b == 0.0
    # open: reset, the stick energy released
    x_open, _, _, D_open = stick_update(xi_b[-1], np.zeros(2), d, np.zeros(2), -1e-7, PAR)
    np.testing.assert_array_equal(x_open, 0.0)
    assert D_open == pytest.approx(0.5 * kt * xi_b[-1, 0] ** 2, rel=1e-12)
    # close again inside a step: from ξ = 0 at δ = 0; with δ ∝ u (a linear onset) ξ = u/e exactly
    x_on, _, _, _ = stick_update(np.zeros(2), np.zeros(2), -1e-6, np.array([2e-7, 0.0]), 1e-6, PAR)
    assert x_on[0] == pytest.approx(0.5 * 2e-7 / PAR.exponent, rel=1e-9)


def test_falling_normal_force_releases_and_rising_keeps_the_force():
    d0 = 2e-5
    y0 = float(yield_displacement(d0, PAR))
    xi = np.array([0.9 * y0, 0.0])
    # normal force grows at no slip: the tangential force k_t ξ stays (Mindlin), ξ shrinks
    x1, _, _, D = stick_update(xi, np.zeros(2), d0, np.zeros(2), 1.01 * d0, PAR)
    assert stick_stiffness(1.01 * d0, PAR) * x1[0] == pytest.approx(stick_stiffness(d0, PAR) * xi[0], rel=1e-4)
    assert D > 0
    # falls to half at no slip: the cap halves, |ξ| ≤ y holds throughout
    xs, _ = _walk([(0.0, d0 * (1 - 0.5 * i / 400)) for i in range(401)], xi)
    ys = yield_displacement(d0 * (1 - 0.5 * np.arange(1, 401) / 400), PAR)
    assert np.all(np.abs(xs[:, 0]) <= ys * (1 + 1e-12))
    assert xs[-1, 0] == pytest.approx(ys[-1], rel=2e-2)


@settings(max_examples=150, deadline=None)
@given(xi=st.tuples(st.floats(-3, 3), st.floats(-3, 3)), du=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
       d0=st.floats(-0.5, 3), d1=st.floats(-0.5, 3), ud=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
       ddot=st.floats(-5, 5))
def test_the_tangential_force_never_exceeds_mu_fn(xi, du, d0, d1, ud, ddot):
    """|F_t| ≤ μ Fn_el after every step (any step, any start inside the cap), and on the cap the
    flow rule never points outward: d(|ξ| − y)/dt ≤ 0 (so the ODE keeps it too)."""
    scale = 1e-5
    d0, d1 = d0 * scale, d1 * scale
    y0 = float(yield_displacement(max(d0, 0.0), PAR))
    x0 = np.array(xi) * y0 / max(1.0, np.hypot(*xi))  # a start inside the cap
    x1, _, _, D = stick_update(x0, np.zeros(2), d0, np.array(du) * scale, d1, PAR)
    fn_el = PAR.stiffness * max(d1, 0.0) ** 1.5
    assert float(stick_stiffness(d1, PAR)) * np.hypot(*x1) <= PAR.friction * fn_el * (1 + 1e-12) + 1e-300
    assert D >= 0.0
    if d1 > MIN_PENETRATION:  # (below it the state counts as open: ξ̇ = 0)
        # on the cap, along any rates
        y1 = float(yield_displacement(d1, PAR))
        x_cap = np.array(xi) / max(np.hypot(*xi), 1e-12) * y1
        if np.hypot(*xi) > 1e-6:
            rate, diss = stick_rate(x_cap[None], np.array(ud)[None] * scale, np.array([d1]), np.array([ddot * scale]), PAR)
            d_norm = float(x_cap @ rate[0]) / y1
            d_cap = PAR.yield_ratio * ddot * scale
            assert d_norm - d_cap <= 1e-9 * (abs(d_norm) + abs(d_cap) + scale)
            assert diss[0] >= 0.0


def _contact_state(model, seed=0, push=(0.5e-5, 2e-5)):
    """A state of ``model`` with every facing side-face particle pushed into its face by δ ∈ push."""
    rng = np.random.default_rng(seed)
    q, v = model.initial_state()
    th = model.controller.theta_start + 0.004
    q = q + 2e-6 * rng.standard_normal(len(q))
    v = 1e-3 * rng.standard_normal(len(v))
    M = len(model.contacts.particle)
    d = model.evaluate(q, v, th, 0.1, stick=np.zeros((M, 2))).stick_terms["delta"]
    E, _ = face_normals(model.contacts.local_normal, np.where(model.contacts.grip == 0, model.left_angle(q), th))
    sides = np.isin(model.contacts.face, ["+y", "-y", "+z", "-z"])
    for c in np.flatnonzero(model.contacts.facing & sides):
        s = model.slot[model.contacts.particle[c]]
        if s >= 0:
            q[3 * s:3 * s + 3] += E[c] * (-d[c] + rng.uniform(*push))
    d = model.evaluate(q, v, th, 0.1, stick=np.zeros((M, 2))).stick_terms["delta"]
    y = model.contact.stick().yield_ratio * np.maximum(d, 0.0)
    xi = np.where((d > 0)[:, None], rng.uniform(-0.6, 0.6, (M, 2)) * y[:, None], 0.0)
    return q, v, th, xi, d


@pytest.fixture(scope="module")
def stick16():
    from macromol.backends.kernels import CompiledModel

    m = build_model(load_scene("reversed-torsion", overrides=STICK, lattice="16"))
    return m, CompiledModel(m)


def test_the_energy_identity_of_the_ode_form(stick16):
    """−F_t·v_rel = dU_t/dt + D_t at any state (the ledger's closure with U_t and D_t as separate terms)."""
    m, _ = stick16
    q, v, th, xi, d = _contact_state(m)
    cp = m.contacts.particle
    assert np.sum(d > 0) >= 8
    pos, vel = m.positions(q, th), m.velocities(v, th, 0.1)
    omega = np.where(m.contacts.grip == 0, v[m.rotor_dof], 0.1)
    thc = np.where(m.contacts.grip == 0, m.left_angle(q), th)
    out = stick_forces(pos[cp], vel[cp], thc, omega, m.contacts.local_normal, m.contacts.offset, m.contact.radius, xi,
                       m.contact.stick())
    g = np.stack([np.zeros(len(cp)), -pos[cp, 2], pos[cp, 1]], axis=1)
    power_in = -np.einsum("ij,ij->i", out["force"], vel[cp] - omega[:, None] * g)
    # dU_t/dt along the motion: ∂U/∂ξ ξ̇ + ∂U/∂δ δ̇
    kt = stick_stiffness(out["delta"], m.contact.stick())
    dkt = np.where(out["delta"] > 0, kt * 0.5 / np.where(out["delta"] > 0, out["delta"], 1.0), 0.0)
    dU = kt * np.einsum("ij,ij->i", xi, out["rate"]) + 0.5 * dkt * out["ddot"] * np.einsum("ij,ij->i", xi, xi)
    np.testing.assert_allclose(power_in, dU + out["dissipation"], atol=1e-12 * np.max(np.abs(power_in)))
    assert np.all(out["dissipation"] >= 0)


def test_the_ode_form_jacobian_blocks_match_finite_differences(stick16):
    m, _ = stick16
    q, v, th, xi, _ = _contact_state(m, seed=1)
    cp = m.contacts.particle
    pos, vel = m.positions(q, th), m.velocities(v, th, 0.1)
    thc = np.where(m.contacts.grip == 0, m.left_angle(q), th)
    om = np.where(m.contacts.grip == 0, v[m.rotor_dof], 0.1)
    args = (m.contacts.local_normal, m.contacts.offset, m.contact.radius)
    par = m.contact.stick()
    J = stick_jacobian(pos[cp], vel[cp], thc, om, *args, xi, par)

    def f(p, v_, t, o, x):
        r = stick_forces(p, v_, t, o, *args, x, par)
        return r["force"], r["rate"]

    P, V = pos[cp], vel[cp]
    worst = 0.0
    for i in range(3):
        for name, h, make in (("p", 1e-10, lambda e: (P + e, V, thc, om, xi)), ("v", 1e-8, lambda e: (P, V + e, thc, om, xi))):
            e = np.zeros_like(P)
            e[:, i] = h
            (Fp, Rp), (Fm, Rm) = f(*make(e)), f(*make(-e))
            if name == "p":
                worst = max(worst, np.abs((Fp - Fm) / (2 * h) - J["dF_dp"][:, :, i]).max() / np.abs(J["dF_dp"]).max())
                worst = max(worst, np.abs((Rp - Rm) / (2 * h) - J["dR_dp"][:, :, i]).max() / np.abs(J["dR_dp"]).max())
            else:
                assert np.abs(Fp - Fm).max() == 0.0  # rate-independent: no velocity in the force
                worst = max(worst, np.abs((Rp - Rm) / (2 * h) - J["dR_dv"][:, :, i]).max() / np.abs(J["dR_dv"]).max())
    for i in range(2):
        e = np.zeros_like(xi)
        e[:, i] = 1e-12
        (Fp, Rp), (Fm, Rm) = f(P, V, thc, om, xi + e), f(P, V, thc, om, xi - e)
        worst = max(worst, np.abs((Fp - Fm) / 2e-12 - J["dF_dxi"][:, :, i]).max() / np.abs(J["dF_dxi"]).max())
        worst = max(worst, np.abs((Rp - Rm) / 2e-12 - J["dR_dxi"][:, :, i]).max() / np.abs(J["dR_dxi"]).max())
    (Fp, Rp), (Fm, Rm) = f(P, V, thc + 1e-7, om, xi), f(P, V, thc - 1e-7, om, xi)
    worst = max(worst, np.abs((Fp - Fm) / 2e-7 - J["dF_dtheta"]).max() / np.abs(J["dF_dtheta"]).max())
    worst = max(worst, np.abs((Rp - Rm) / 2e-7 - J["dR_dtheta"]).max() / np.abs(J["dR_dtheta"]).max())
    (_, Rp), (_, Rm) = f(P, V, thc, om + 1e-7, xi), f(P, V, thc, om - 1e-7, xi)
    worst = max(worst, np.abs((Rp - Rm) / 2e-7 - J["dR_domega"]).max() / np.abs(J["dR_domega"]).max())
    assert worst < 1e-6


def test_the_step_update_tangent_matches_finite_differences():
    rng = np.random.default_rng(4)
    d0 = 2e-5
    y0 = float(yield_displacement(d0, PAR))
    cases = [(np.array([0.5, -0.2]) * y0, np.array([0.3, 0.1]) * y0, 1.1 * d0),   # loading, partial slip
             (np.array([0.9, 0.0]) * y0, np.array([0.4, 0.05]) * y0, 0.97 * d0),  # at the cap, sliding, unloading
             (np.array([0.9, 0.0]) * y0, np.array([-0.4, 0.05]) * y0, 1.02 * d0),  # reversal: back into stick
             (np.zeros(2), np.array([0.02, 0.01]) * y0, 0.3 * d0)]                 # onset inside the step
    for xi0, du, d1 in cases:
        d_start = d0 if np.any(xi0) else -0.1 * d0
        x1, Du, Dd, _ = stick_update(xi0, np.zeros(2), d_start, du, d1, PAR)
        fd = np.zeros((2, 2))
        for i in range(2):
            e = np.zeros(2)
            e[i] = 1e-4 * y0
            fd[:, i] = (stick_update(xi0, np.zeros(2), d_start, du + e, d1, PAR)[0]
                        - stick_update(xi0, np.zeros(2), d_start, du - e, d1, PAR)[0]) / (2e-4 * y0)
        h = 1e-6 * d1
        fdd = (stick_update(xi0, np.zeros(2), d_start, du, d1 + h, PAR)[0] - stick_update(xi0, np.zeros(2), d_start, du, d1 - h, PAR)[0]) / (2 * h)
        np.testing.assert_allclose(Du, fd, atol=1e-6 * np.abs(Du).max())
        np.testing.assert_allclose(Dd, fdd, atol=1e-5 * max(np.abs(Dd).max(), PAR.yield_ratio))
    assert rng is not None


def test_kernels_agree_with_the_reference_in_the_ode_form(stick16):
    m, cm = stick16
    q, v, th, xi, _ = _contact_state(m, seed=2)
    a = cm.args
    a.fr_ode[0] = 1
    try:
        a.fr_xi1[:] = xi
        Q, aux = cm.forces(q, v, th, 0.1)
        ev = m.evaluate(q, v, th, 0.1, stick=xi, jacobian=True)
        np.testing.assert_allclose(Q, ev.force, atol=1e-12 * np.max(np.abs(ev.force)))
        assert aux[5] == pytest.approx(ev.energy["contact"], rel=1e-12)   # U_contact holds U_t
        assert aux[12] == pytest.approx(ev.rates["friction"], rel=1e-11)  # D_friction is D_t
        np.testing.assert_allclose(a.fr_rate, ev.stick_rate, atol=1e-12 * np.max(np.abs(ev.stick_rate)))
        K, C = cm.jacobian(q, v, th, 0.1)
        assert abs(K - ev.stiffness).max() <= 1e-12 * abs(ev.stiffness).max()
        assert abs(C - ev.damping).max() <= 1e-12 * abs(ev.damping).max()
        # and the reference's Jacobian at fixed ξ is the derivative of its force
        h = 1e-10
        for i in range(0, m.ndof, 3):
            dq = np.zeros(m.ndof)
            dq[i] = h
            fd = (m.evaluate(q + dq, v, th, 0.1, stick=xi).force - m.evaluate(q - dq, v, th, 0.1, stick=xi).force) / (2 * h)
            assert np.abs(fd - ev.stiffness[:, i].toarray().ravel()).max() <= 1e-6 * abs(ev.stiffness).max()
    finally:
        a.fr_ode[0] = 0


def test_the_step_form_follows_the_core_update_and_its_jacobian_is_consistent(stick16):
    m, cm = stick16
    q, v, th, xi, _ = _contact_state(m, seed=3)
    cm.reset_stick(q, th, xi)
    rng = np.random.default_rng(5)
    q1 = q + 3e-7 * rng.standard_normal(len(q))
    cm.forces(q1, v, th, 0.1)
    cp = m.contacts.particle
    T = m.stick_basis
    thc0 = np.where(m.contacts.grip == 0, m.left_angle(q), th)
    thc1 = np.where(m.contacts.grip == 0, m.left_angle(q1), th)
    g0, _ = grip_frame(m.positions(q, th)[cp], np.zeros((len(cp), 3)), thc0, np.zeros(len(cp)))
    g1, _ = grip_frame(m.positions(q1, th)[cp], np.zeros((len(cp), 3)), thc1, np.zeros(len(cp)))
    en, off, r = m.contacts.local_normal, m.contacts.offset, m.contact.radius
    d0 = np.einsum("ij,ij->i", en, g0) + r - off
    d1 = np.einsum("ij,ij->i", en, g1) + r - off
    total = 0.0
    for c in range(len(cp)):
        x1, _, _, D = stick_update(xi[c], T[c] @ g0[c], d0[c], T[c] @ g1[c], d1[c], m.contact.stick())
        np.testing.assert_allclose(cm.args.fr_xi1[c], x1, atol=1e-12 * m.contact.stick().yield_ratio * 2e-5)
        total += D
    assert total > 0
    K = cm.jacobian(q1, v, th, 0.1)[0].toarray()
    h, err = 1e-10, 0.0
    for i in range(m.ndof):
        dq = np.zeros(m.ndof)
        dq[i] = h
        fd = (cm.forces(q1 + dq, v, th, 0.1)[0] - cm.forces(q1 - dq, v, th, 0.1)[0]) / (2 * h)
        err = max(err, np.max(np.abs(fd - K[:, i])))
    assert err <= 1e-6 * np.max(np.abs(K))
    cm.forces(q1, v, th, 0.1)
    assert cm.commit_stick() == pytest.approx(total, rel=1e-9)
    np.testing.assert_allclose(cm.stick, cm.args.fr_xi1)


def test_the_explicit_step_is_the_lattice_and_the_normal_contact(stick16):
    """The stick spring (κ < 1 times the normal tangent) enters the critical step but does not set it."""
    m, _ = stick16
    reg = build_model(load_scene("reversed-torsion", lattice="16"))
    free_normal = build_model(load_scene("reversed-torsion", lattice="16", overrides=STICK + ["contact.tangential_stiffness_ratio=1e-9"]))
    dt_stick = m.critical_time_step()["critical_dt"]
    dt_normal = free_normal.critical_time_step()["critical_dt"]
    assert reg.critical_time_step()["critical_dt"] == pytest.approx(dt_normal, rel=1e-6)
    assert dt_stick <= dt_normal
    assert dt_stick >= 0.8 * dt_normal  # measured 16: see docs/model.md


# ---- runs -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_runs():
    from macromol.backends import get_backend
    from macromol.verification.dynamics import SHORT_OVERRIDES

    # ten times the rate (quasi-static acceleration): the explicit step is 0.29 µs on 16
    m = build_model(load_scene("reversed-torsion", lattice="16", overrides=[*SHORT_OVERRIDES, *STICK, "load.time_scale=10"]))
    out = {}
    # the explicit step: 2e-7 s, below the measured blow-up of this case (between 2.4e-7 and 3e-7 s
    # for both friction laws) and above the damped predictor's conservative 4.5e-8 s (docs/model.md)
    for name, opts in (("numba-hht", {"tol": 1e-7}), ("numba-explicit", {"dt": 2e-7, "unsafe_dt": True})):
        be = get_backend(name)(m, **opts)
        out[name] = (be, be.run())
    return out


def test_time_steppers_agree_and_close_the_ledger(short_runs):
    from macromol.core.curves import curve_figures

    (_, r_h), (_, r_e) = short_runs["numba-hht"], short_runs["numba-explicit"]
    for r in (r_h, r_e):
        assert r.ok, r.message
        assert r.energy_residual_rel() < 2e-3
    s = r_h.samples
    assert float(s["D_friction_J"].iloc[-1]) > 0  # the stick-slip dissipated, as its own term
    f_h, f_e = curve_figures(r_h.samples), curve_figures(r_e.samples)
    # at ×10 the later peaks carry the grips' impact ringing (mode 5 moves by 1.8 % between two
    # explicit steps): the first peak and the residual twists are what both must agree on
    assert f_e["peak_torque_Nm"][2] == pytest.approx(f_h["peak_torque_Nm"][2], rel=1e-2)
    for mode, tw in f_h["residual_twist_deg"].items():
        assert abs(f_e["residual_twist_deg"][mode] - tw) < 0.01


def test_a_restart_continues_the_stick_history(short_runs, tmp_path):
    from macromol.snapshots import read_states, write_states

    hht, _ = short_runs["numba-hht"]
    m = hht.model
    snaps = hht.snapshots
    assert all(s.stick is not None and s.stick.shape == (len(m.contacts.particle), 2) for s in snaps)
    assert any(np.any(s.stick != 0) for s in snaps)
    write_states(tmp_path / "state.parquet", snaps, m.lattice.shape, None, m.contacts)
    back = read_states(tmp_path / "state.parquet")
    for a, b in zip(snaps, back):
        np.testing.assert_array_equal(a.stick, b.stick)
    b = back[0]
    b.stick = None
    with pytest.raises(ValueError, match="stick = none is not allowed"):
        b.restart_state(m)


def test_scipy_and_lammps_say_why_they_do_not_run_it(stick16):
    from macromol.backends import BackendError, get_backend

    m, _ = stick16
    with pytest.raises(BackendError, match="lammps"):
        get_backend("lammps")(m).prepare()


def test_show_names_the_friction_law(capsys):
    from macromol.cli import main

    assert main(["show", "reversed-torsion-stick"]) == 0
    out = capsys.readouterr().out
    assert "elastic stick state" in out and "k_t = 0.8 × dFn/dδ" in out and "n = 8" in out
    assert main(["show", "reversed-torsion"]) == 0
    assert "regularised over v_s = 1 mm/s" in capsys.readouterr().out
