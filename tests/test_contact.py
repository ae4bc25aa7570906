"""Sphere-on-face grip contact (core/contact.py, DESIGN §2 "Grips and contact"):
IMPACT normal force never attractive, friction never a source of energy and bounded by μ Fn,
energy rates consistent with the forces, analytic derivatives equal to finite differences.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, strategies as st

from macromol.core.contact import (
    ContactParameters, contact_forces, face_normals, friction_coefficient, impact_normal_force)
from macromol.core.step import step

EPS = np.finfo(float).eps

LOCAL_NORMALS = {
    "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0), "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
    "bottom-left": (-1.0, 0.0, 0.0), "bottom-right": (1.0, 0.0, 0.0),
}


def log_uniform(lo, hi):
    return st.floats(np.log10(lo), np.log10(hi)).map(lambda e: 10.0**e)


# ---------------------------------------------------------------------- IMPACT normal force
@given(st.floats(-1e-3, 1e-3), st.floats(-1e3, 1e3), log_uniform(1e3, 1e13), st.floats(1.0, 3.0),
       st.floats(0.0, 1e5), log_uniform(1e-7, 1e-3))
def test_impact_normal_force_never_attractive(delta, delta_dot, k, e, c, d):
    Fn = float(impact_normal_force(delta, delta_dot, k, e, c, d))
    assert Fn >= 0.0
    if delta <= 0.0:
        assert Fn == 0.0
    else:
        raw = k * delta**e + float(step(delta, 0.0, 0.0, d, c)) * delta_dot
        assert Fn == pytest.approx(max(raw, 0.0), rel=1e-14, abs=1e-300)


@given(st.floats(-1e-3, 0.0), st.floats(-1e3, 1e3))
def test_impact_normal_force_zero_without_penetration(delta, delta_dot):
    assert float(impact_normal_force(delta, delta_dot, 1e10, 1.5, 1e3, 1e-4)) == 0.0


@given(st.floats(0.0, 1.0), log_uniform(1e-6, 1.0), st.floats(0.0, 2.0))
def test_friction_coefficient_bounded_and_regularised(speed, vs, mu):
    m = float(friction_coefficient(speed, mu, vs))
    assert 0.0 <= m <= mu
    if speed >= vs:
        assert m == mu
    assert float(friction_coefficient(-speed, mu, vs)) == m


# ---------------------------------------------------------------------- random contact states
@st.composite
def contact_states(draw, M=None, active=True, clipped=False):
    """A batch of (particle, face) contacts: geometry placed so that the penetration is drawn."""
    M = draw(st.integers(1, 6)) if M is None else M
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    d = draw(log_uniform(1e-5, 1e-3))
    vs = draw(log_uniform(1e-4, 1e-1))
    params = ContactParameters(
        stiffness=draw(log_uniform(1e8, 1e13)), exponent=draw(st.floats(1.0, 2.5)),
        damping=draw(log_uniform(1.0, 1e5)), damping_depth=d, friction=draw(st.floats(0.0, 1.5)),
        stiction_velocity=vs, radius=draw(st.floats(0.0, 1e-3)))
    names = list(LOCAL_NORMALS)
    local = np.array([LOCAL_NORMALS[names[i]] for i in rng.integers(0, len(names), M)])
    theta = rng.uniform(-0.3, 0.3, M)
    omega = rng.uniform(-2.0, 2.0, M)
    p = rng.uniform(-6e-3, 6e-3, (M, 3)) + np.array([1.5e-2, 0, 0])
    v = rng.normal(size=(M, 3)) * vs * rng.uniform(0.05, 5.0, (M, 1))
    if active:
        delta = d * rng.uniform(0.05, 3.0, M)
    else:
        delta = d * rng.uniform(-3.0, 3.0, M)
    e, _ = face_normals(local, theta)
    offsets = np.einsum("ij,ij->i", e, p) + params.radius - delta
    if clipped:
        # fast separation: δ̇ so negative that k δ^e + c_eff δ̇ < 0
        g = np.stack([np.zeros(M), -p[:, 2], p[:, 1]], axis=1)
        vrel_n = np.einsum("ij,ij->i", e, v - omega[:, None] * g)
        pen = np.maximum(delta, 0)
        ceff = step(pen, 0.0, 0.0, d, params.damping)
        need = -(params.stiffness * pen**params.exponent) / np.maximum(ceff, 1e-300) * 2.0 - vs
        v = v + ((need - vrel_n) * (need < vrel_n))[:, None] * e
    return dict(p=p, v=v, theta=theta, omega=omega, local_normals=local, offsets=offsets, params=params)


def relative_kinematics(st_):
    """Independent recomputation of the face normal and the relative velocity of the contact point."""
    e, _ = face_normals(st_["local_normals"], st_["theta"])
    p = st_["p"]
    g = np.stack([np.zeros(len(p)), -p[:, 2], p[:, 1]], axis=1)
    v_rel = st_["v"] - st_["omega"][:, None] * g
    vn = np.einsum("ij,ij->i", e, v_rel)
    vt = v_rel - vn[:, None] * e
    return e, g, v_rel, vn, vt


def call(st_, jacobian=False):
    return contact_forces(st_["p"], st_["v"], st_["theta"], st_["omega"], st_["local_normals"], st_["offsets"],
                          st_["params"], jacobian=jacobian)


@given(contact_states(active=False))
def test_normal_force_never_attractive_and_zero_when_apart(st_):
    out = call(st_)
    e, g, v_rel, vn, vt = relative_kinematics(st_)
    Fn = out["normal_force"]
    assert np.all(Fn >= 0.0)
    assert np.all(Fn[out["penetration"] <= 0.0] == 0.0)
    # no force at all without penetration
    apart = out["penetration"] <= 0.0
    assert np.all(out["force"][apart] == 0.0)
    assert np.all(out["torque"][apart] == 0.0)
    assert np.all(out["energy"][apart] == 0.0)
    # normal part of the force is -Fn e: pushes the particle out of the face
    Fnorm = np.einsum("ij,ij->i", out["force"], e)
    np.testing.assert_allclose(Fnorm, -Fn, rtol=1e-12, atol=1e-12 * (Fn.max() + 1e-300))


@given(contact_states(active=False))
def test_friction_never_adds_energy_and_is_bounded_by_coulomb(st_):
    out = call(st_)
    e, g, v_rel, vn, vt = relative_kinematics(st_)
    F = out["force"]
    Ft = F - np.einsum("ij,ij->i", F, e)[:, None] * e
    Fn = out["normal_force"]
    mu = st_["params"].friction
    scale = Fn * np.linalg.norm(v_rel, axis=1) + 1e-300
    power = np.einsum("ij,ij->i", Ft, vt)
    assert np.all(power <= 1e-12 * scale), power
    assert np.all(out["dissipation_friction"] >= 0.0)
    # the friction dissipation rate is exactly minus the friction power
    np.testing.assert_allclose(out["dissipation_friction"], -power, rtol=1e-10, atol=1e-12 * scale.max())
    # (the normal part is removed again here: rounding 8 eps Fn)
    assert np.all(np.linalg.norm(Ft, axis=1) <= mu * Fn * (1 + 1e-12) + 8 * EPS * Fn + 1e-300)
    # and opposes the slip: antiparallel to v_t
    slip = np.linalg.norm(vt, axis=1)
    moving = (slip > 0) & (Fn > 0) & (mu > 0)
    cross = np.linalg.norm(np.cross(Ft[moving], vt[moving]), axis=1)
    assert np.all(cross <= (1e-10 * np.linalg.norm(Ft[moving], axis=1) + 8 * EPS * Fn[moving]) * slip[moving] + 1e-300)


@given(contact_states(active=True, clipped=True))
def test_normal_dissipation_nonnegative_when_clipped(st_):
    out = call(st_)
    e, g, v_rel, vn, vt = relative_kinematics(st_)
    assert np.all(out["penetration"] > 0)
    assert np.all(out["normal_force"] == 0.0)  # the damping pull is clipped away
    assert np.all(out["dissipation_normal"] >= 0.0)
    # clipped: the stored contact energy leaves at -k δ^e δ̇ and nothing does work: all dissipated
    p = st_["params"]
    elastic = p.stiffness * out["penetration"] ** p.exponent
    np.testing.assert_allclose(out["dissipation_normal"], -elastic * vn, rtol=1e-10)


@given(contact_states(active=False))
def test_normal_dissipation_nonnegative_and_equals_damping_power(st_):
    out = call(st_)
    e, g, v_rel, vn, vt = relative_kinematics(st_)
    p = st_["params"]
    assert np.all(out["dissipation_normal"] >= 0.0)
    pen = np.maximum(out["penetration"], 0.0)
    elastic = p.stiffness * pen**p.exponent
    on = out["penetration"] > 0
    # Fn = elastic + c_eff δ̇ (not clipped) → rate c_eff δ̇²; clipped → -elastic δ̇
    expected = np.where(on, (out["normal_force"] - elastic) * vn, 0.0)
    np.testing.assert_allclose(out["dissipation_normal"], expected, rtol=1e-10,
                               atol=1e-12 * (np.abs(elastic * vn).max() + 1e-300))
    # energy U = k δ^(e+1)/(e+1) for δ > 0 (its δ-derivative is the elastic force)
    np.testing.assert_allclose(out["energy"], np.where(on, p.stiffness * pen ** (p.exponent + 1) / (p.exponent + 1), 0.0),
                               rtol=1e-12)


@given(contact_states(active=False))
def test_power_balance_of_one_contact(st_):
    # power into particle + power into grip = -(dU/dt) - dissipation: the contact is passive
    out = call(st_)
    e, g, v_rel, vn, vt = relative_kinematics(st_)
    p = st_["params"]
    P_particle = np.einsum("ij,ij->i", out["force"], st_["v"])
    P_grip = out["torque"] * st_["omega"]
    pen = np.maximum(out["penetration"], 0.0)
    dUdt = np.where(out["penetration"] > 0, p.stiffness * pen**p.exponent * vn, 0.0)
    lhs = P_particle + P_grip
    rhs = -dUdt - out["dissipation_normal"] - out["dissipation_friction"]
    scale = np.abs(P_particle) + np.abs(P_grip) + np.abs(dUdt) + 1e-300
    np.testing.assert_array_less(np.abs(lhs - rhs), 1e-10 * scale + 1e-300)


# ---------------------------------------------------------------------- analytic derivatives
@given(contact_states(M=1, active=True))
def test_jacobian_matches_central_differences(st_):
    params = st_["params"]
    out = call(st_, jacobian=True)
    e, g, v_rel, vn, vt = relative_kinematics(st_)
    delta = float(out["penetration"][0])
    d = params.damping_depth
    vs = params.stiction_velocity
    slip = float(np.linalg.norm(vt[0]))
    # stay away from the kinks (C¹ only) of the law: δ = d (STEP), |v_t| = v_s (regularised
    # Coulomb), and the clipping of a pulling normal force
    assume(abs(delta - d) > 0.02 * d)
    assume(abs(slip - vs) > 0.02 * vs)
    raw = params.stiffness * delta**params.exponent + float(step(delta, 0, 0, d, params.damping)) * vn[0]
    assume(raw > 0.05 * params.stiffness * delta**params.exponent)
    # steps: 1e-4 of the nearest length/velocity scale of the law → truncation ~1e-8 relative
    hp = 1e-4 * min(delta, abs(delta - d), d)
    hv = 1e-4 * min(vs, abs(slip - vs), max(slip, 1e-3 * vs))
    r = float(np.linalg.norm(st_["p"][0, 1:])) + 1e-3
    cases = []
    for i in range(3):
        cases.append(("p", i, hp))
        cases.append(("v", i, hv))
    cases.append(("theta", None, hp / r))
    cases.append(("omega", None, hv / r))
    fd, floor = {}, {}
    for var, i, h in cases:
        res, xs = [], []
        for sgn in (+1, -1):
            s2 = dict(st_)
            s2[var] = st_[var].copy()
            flat = s2[var].reshape(-1)
            j = 0 if i is None else i
            flat[j] = st_[var].reshape(-1)[j] + sgn * h
            xs.append(flat[j])
            res.append(call(s2))
        dx = xs[0] - xs[1]  # the step actually taken
        dF = (res[0]["force"][0] - res[1]["force"][0]) / dx
        dT = (res[0]["torque"][0] - res[1]["torque"][0]) / dx
        # rounding of a central difference: ~ eps |f| / h (|f| the force/torque magnitude)
        rF = 32 * EPS * np.max(np.abs(out["force"][0])) / abs(dx)
        rT = 32 * EPS * abs(out["torque"][0]) / abs(dx)
        for key, val, r in ((f"dF_d{var}", dF, rF), (f"dT_d{var}", dT, rT)):
            if var in ("p", "v"):
                fd.setdefault(key, [None] * 3)[i] = val
                floor.setdefault(key, [0.0] * 3)[i] = r
            else:
                fd[key], floor[key] = val, r
    for key, approx in fd.items():
        approx = np.array(approx, dtype=float)
        if key in ("dF_dp", "dF_dv"):
            approx = approx.T  # columns were stored as rows
        exact = np.asarray(out[key][0], dtype=float)
        scale = max(np.max(np.abs(exact)), np.max(np.abs(approx)))
        err = np.max(np.abs(exact - approx))
        assert err <= 1e-6 * scale + np.max(floor[key]) + 1e-300, (key, exact, approx, floor[key])


# ---------------------------------------------------------------------- sockets (issue 16)
def _socket_model(*overrides, lattice="16"):
    from macromol.core import build_model, load_scene

    return build_model(load_scene("reversed-torsion", overrides=list(overrides)), lattice)


def test_guard_is_silent_on_the_rest_state_and_on_a_rigidly_turned_bar():
    m = _socket_model()
    q, _ = m.initial_state()
    assert m.guard.breach(q, 0.0, 0.0) is None
    # the bar turned 2° inside both sockets: held corners press side planes, inside the socket
    c, s = np.cos(np.radians(2.0)), np.sin(np.radians(2.0))
    p = q[:-1].reshape(-1, 3).copy()
    p[:, 1], p[:, 2] = c * p[:, 1] - s * p[:, 2], s * p[:, 1] + c * p[:, 2]
    assert m.guard.breach(np.append(p.ravel(), 0.0), -3.0 * np.pi / 180, -3.0 * np.pi / 180) is None


def test_guard_finds_an_unheld_particle_touching_a_socket_face():
    m = _socket_model()
    q, _ = m.initial_state()
    lat = m.lattice
    pid = int(lat.layer(1)[0])  # a layer-1 particle: no candidate of the left socket
    w = m.guard.half_width
    q = q.copy()
    q[3 * pid] = 0.3 * lat.spacing  # inside the left socket (mouth at l/2)
    q[3 * pid + 1] = np.sign(q[3 * pid + 1]) * (w - m.contact.radius - 1e-4)  # not yet touching
    assert m.guard.breach(q, 0.0, 0.0) is None
    q[3 * pid + 1] = np.sign(q[3 * pid + 1]) * (w - m.contact.radius + 1e-4)  # 0.1 mm into a side face
    msg = m.guard.breach(q, 0.0, 0.0)
    assert msg is not None and f"particle {pid} (layer 1)" in msg and "left socket" in msg
    assert "no contact candidate" in msg and "grips.depth_layers = 1" in msg and "0.1 mm" in msg
    # the same place outside the socket (beyond its mouth) is no contact: no wall there
    q[3 * pid] = 0.6 * lat.spacing
    assert m.guard.breach(q, 0.0, 0.0) is None


def test_guard_finds_a_held_particle_pressing_a_side_plane_beyond_the_mouth():
    m = _socket_model()
    q, _ = m.initial_state()
    lat = m.lattice
    pid = int(lat.layer(3)[0])  # right end layer
    q = q.copy()
    q[3 * pid] = lat.length - 0.6 * lat.spacing  # pulled out past the right socket's mouth
    assert m.guard.breach(q, 0.0, 0.0) is None  # not touching anything: nothing missed
    q[3 * pid + 2] = np.sign(q[3 * pid + 2]) * (m.guard.half_width - m.contact.radius + 2e-4)
    msg = m.guard.breach(q, 0.0, 0.0)
    assert msg is not None and f"particle {pid} (layer 3)" in msg and "right socket" in msg and "beyond its mouth" in msg


def test_a_run_that_breaches_a_socket_stops_with_grip_breach():
    """The run loop asks the guard at every control instant: a socket made (artificially)
    zero deep has every held corner beyond its mouth as soon as the grips bite."""
    import dataclasses

    from macromol.backends import get_backend
    from macromol.core import build_model, load_scene

    m = build_model(load_scene("one-way-torsion", overrides=["load.angles_deg=[0.5]", "load.time_scale=10"]), "16")
    shallow = dataclasses.replace(m.guard, mouth=np.array([-1e-3, -1e-3]), half_range=np.zeros(m.lattice.n))
    r = get_backend("numba-hht")(dataclasses.replace(m, guard=shallow)).run()
    assert r.status == "grip-breach", r.message
    assert "beyond its mouth" in r.message and "docs/model.md" in r.message
    assert get_backend("numba-hht")(m).run().ok  # the real socket holds the same run


def test_bar_twisted_far_stays_in_its_sockets():
    """+90/−60/+30° on 16 (three times the paper's angles on the part): the bar rearranges.
    Old code: the end layer lifted 3.8 mm off the left bottom, the bar shortened to 25.2 mm
    and the later peaks grew (5 477, −12 218, 24 624 N·m). Held axially, the end layers stay
    within the free play plus the clamp's penetration, and the run completes unbreached."""
    from macromol.backends import get_backend

    m = _socket_model("load.angles_deg=[90,-60,30]")
    b = get_backend("numba-hht")(m)
    lat = m.lattice
    left, right = lat.layer(0), lat.layer(lat.shape[0] - 1)
    shift = [0.0]
    measure = b._measure

    def watch(theta, omega):
        p = b.q[:-1].reshape(-1, 3)
        shift[0] = max(shift[0], p[left, 0].max(), lat.length - p[right, 0].min())  # pulled into the bar
        return measure(theta, omega)

    b._measure = watch
    r = b.run()
    assert r.ok, r.message
    from macromol.core.grips import socket_half_width

    h = lat.width / 2
    gap = socket_half_width(h, m.backlash, m.contact.radius) - h - m.contact.radius  # axial gap = side clearance
    # free play + at most a few reference penetrations of the clamp (0.1 mm each on 16)
    assert shift[0] < gap + 3 * m.contact.damping_depth, shift[0]
    peaks = r.summary()["peak_torque_Nm"]
    assert abs(peaks["8"]) < abs(peaks["2"])  # re-torsion by 30° needs less than the first 90°
