"""heyoka with the elastic-stick friction law (core.stick, issue 17 §1).

Its right-hand side (the integrator's first Taylor coefficients) against the numpy reference
``Model.evaluate(..., stick=ξ)`` — forces, grip torques, ξ̇, work rates — at socket states
with contacts pressed in, sliding and sticking, loading and unloading normally; the refusals
(odd exponent, zero friction, a restart without ξ); and short runs that close their ledger.
"""
from __future__ import annotations

import numpy as np
import pytest

from macromol.backends import get_backend
from macromol.backends.base import BackendError
from macromol.backends.layout import RATE_INDEX
from macromol.backends.reference import aux_vector
from macromol.core import build_model, load_scene
from macromol.core.stick import stick_forces

STICK = "contact.friction_law=elastic-stick"


def socket(*extra, angle=0.5, time_scale=50.0):
    return build_model(load_scene("one-way-torsion", overrides=[
        f"load.angles_deg=[{angle}]", f"load.time_scale={time_scale}", "load.unload=true",
        "grips.backlash_deg=0.25", STICK, *extra]), "16")


@pytest.fixture(scope="module")
def stick16():
    return socket()


@pytest.fixture(scope="module", params=["events", "select"])
def prepared(request, stick16):
    # every contact candidate compiled in (contact_skin 1e9 l): the comparisons cover them all
    b = get_backend("heyoka")(stick16, tol=1e-12, switches=request.param, contact_skin=1e9)
    b.prepare()
    return b


def _state(m, seed=3):
    """A deformed, moving state with the right grip turned into its particles (as test_heyoka)."""
    rng = np.random.default_rng(seed)
    q, v = m.initial_state()
    l = m.lattice.spacing
    q[:-1] += 0.003 * l * rng.standard_normal(len(q) - 1)
    v[:-1] += 0.05 * rng.standard_normal(len(q) - 1)
    q[-1], v[-1] = 1e-4, 0.2
    return q, v, m.controller.theta_start + 0.002, 0.3


def _kinematics(m, q, v, theta, omega):
    """δ, δ̇, u̇ (grip frame) of every contact candidate, from core.stick."""
    ct = m.contacts
    pos, vel = m.positions(q, theta), m.velocities(v, theta, omega)
    thL, omL = m.left_angle(q), float(v[m.rotor_dof])
    th = np.where(ct.grip == 0, thL, theta)
    om = np.where(ct.grip == 0, omL, omega)
    out = stick_forces(pos[ct.particle], vel[ct.particle], th, om, ct.local_normal, ct.offset, m.contact.radius,
                       np.zeros((len(ct.particle), 2)), m.contact.stick(), basis=m.stick_basis)
    return out["delta"], out["ddot"], out["udot"]


def _stick_displacement(m, delta, udot, fraction, along):
    """ξ (M, 2) [m] at ``fraction`` of the cap y = μδ/(κe): along u̇ (``along`` = +1: the slip
    loads it), against it (−1: unloading), where δ > 0; zero off the face."""
    y = m.contact.stick().yield_ratio * np.maximum(delta, 0.0)
    d = udot / np.linalg.norm(udot, axis=1)[:, None]
    return along * fraction * y[:, None] * d


def _compare(b, q, v, theta, omega, xi):
    """heyoka's first Taylor coefficients against Model.evaluate at (q, v, θ, ω, ξ)."""
    m, S, ta = b.model, b.system, b.ta
    b.start_stick = xi
    b._start(q, v, 0.0, theta)
    ta.pars[S.par["omega"]] = omega * S.T0
    b._sync_flags(count=False, reset=False)
    ev = m.evaluate(q, v, theta, omega, stick=xi)
    aux = aux_vector(ev)
    # the state carries ζ = ξ / y (y = c δ): ξ̇ = c (δ̇ ζ + δ ζ̇)
    sv = S.switch_values(ta.state, ta.pars, ta.time)
    c = m.contact.stick().yield_ratio
    zeta = np.array(ta.state[S.stick_slice]).reshape(-1, 2)
    np.testing.assert_allclose(S.stick_from_state(ta.state, ta.pars, ta.time), xi, rtol=1e-13, atol=0)
    ta.step(write_tc=True)
    d1 = ta.tc[:, 1]
    l, T0, n3 = S.l, S.T0, 3 * S.n_free
    mass = m.lattice.masses[0]
    Q = ev.force
    np.testing.assert_allclose(d1[S.n_pos: S.n_pos + n3] * l / T0**2 * mass, Q[:n3], rtol=0, atol=1e-12 * np.max(np.abs(Q[:n3])))
    # the left grip's rotor: contact torque (normal + stick) minus its element
    assert d1[S.n_pos + n3] / T0**2 * m.rotor.inertia == pytest.approx(Q[n3], rel=1e-11)
    # W_driven (the right grip's contact torque), D_pair, D_contact, D_friction (= Σ D_t), D_grip
    np.testing.assert_allclose(d1[S.work_slice] * S.E0 / T0, aux[list(RATE_INDEX)], rtol=1e-11, atol=1e-14 * abs(aux[RATE_INDEX[0]]))
    on = sv["pen"] > 0
    rate = np.where(on[:, None], c * (sv["delta_dot"][:, None] * zeta + sv["pen"][:, None] * d1[S.stick_slice].reshape(-1, 2)),
                    0.0) * l / T0
    np.testing.assert_allclose(rate, ev.stick_rate, rtol=0, atol=1e-11 * np.max(np.abs(ev.stick_rate)))
    return ev, rate


def test_rhs_equals_the_reference_sliding_and_sticking(prepared):
    """ξ at 0.97 y along the slip (sliding: the slip term near its full value), at 0.3 y
    against it (sticking, unloading), with δ̇ of both signs among the pressed contacts: every
    branch of the flow rule, and the stick force in the particles, the rotor and the drive."""
    b = prepared
    m = b.model
    q, v, theta, omega = _state(m)
    delta, ddot, udot = _kinematics(m, q, v, theta, omega)
    on = delta > 0
    assert np.sum(on) >= 4, "the state should press particles into the faces"
    assert np.any(on & (ddot > 0)) and np.any(on & (ddot < 0)), "δ̇ of both signs among the pressed contacts"
    half = np.arange(len(delta)) % 2 == 0
    xi = np.where(half[:, None], _stick_displacement(m, delta, udot, 0.97, +1.0),
                  _stick_displacement(m, delta, udot, 0.3, -1.0))
    ev, rate = _compare(b, q, v, theta, omega, xi)
    terms = ev.stick_terms
    assert ev.rates["friction"] > 0 and np.max(np.abs(terms["force"])) > 0
    # the sliding ones: the slip term takes away most of u̇ along ξ (ξ̇·ξ̂ ≪ |u̇|, ≥ 0.97⁸ of it gone)
    slide = on & half
    along = np.einsum("ma,ma->m", rate[slide], xi[slide]) / np.linalg.norm(xi[slide], axis=1)
    stretch = np.einsum("ma,ma->m", udot[slide], xi[slide]) / np.linalg.norm(xi[slide], axis=1)
    growing = ddot[slide] <= 0  # where δ̇ > 0 the stiffening term acts too
    assert np.all(np.abs(along[growing]) < 0.3 * np.abs(stretch[growing]) + 1e-30)
    # off the face nothing moves
    assert np.all(rate[~on] == 0.0)


def test_rhs_at_zero_stick_is_the_slip(prepared):
    """ξ = 0 (a run's start, an onset): ξ̇ = u̇ on the face, no tangential force, D_t = 0."""
    b = prepared
    m = b.model
    q, v, theta, omega = _state(m, seed=5)
    xi = np.zeros((len(m.contacts.particle), 2))
    ev, rate = _compare(b, q, v, theta, omega, xi)
    delta, _, udot = _kinematics(m, q, v, theta, omega)
    np.testing.assert_allclose(rate[delta > 0], udot[delta > 0], rtol=1e-12)
    assert ev.rates["friction"] == 0.0


def test_energy_rate_of_the_stick_spring_closes(prepared):
    """With heyoka's ξ̇ and D_t: −F_t·v_rel = d(½ k_t |ξ|²)/dt + D_t per contact sum (core.stick's
    energy statement), the identity the ledger rests on."""
    b = prepared
    m = b.model
    q, v, theta, omega = _state(m, seed=7)
    delta, ddot, udot = _kinematics(m, q, v, theta, omega)
    xi = _stick_displacement(m, delta, udot, 0.8, +1.0)
    ev, rate = _compare(b, q, v, theta, omega, xi)
    S = b.system
    d_fric = b.ta.tc[S.work_slice.start + 3, 1] * S.E0 / S.T0
    c = m.contact
    on = delta > 0
    kt = c.tangential_ratio * c.stiffness * c.exponent * np.where(on, delta, 0.0) ** (c.exponent - 1.0)
    dkt = np.where(on, kt * (c.exponent - 1.0) / np.where(on, delta, 1.0), 0.0)
    s2 = np.einsum("ma,ma->m", xi, xi)
    dU = np.sum(0.5 * dkt * ddot * s2 + kt * np.einsum("ma,ma->m", xi, rate))
    # −F_t·v_rel = k_t ξ·u̇ (the force is in the face plane: only the tangential slip works on it)
    power = np.sum(kt * np.einsum("ma,ma->m", xi, udot))
    assert d_fric > 0
    assert dU + d_fric == pytest.approx(power, rel=1e-10)


def test_odd_exponent_and_zero_friction_are_refused():
    with pytest.raises(BackendError, match=r"even integer contact.stick_exponent.*now 3.*allowed: 2, 4, 6"):
        get_backend("heyoka")(socket("contact.stick_exponent=3"))
    with pytest.raises(BackendError, match=r"contact.friction = 0.*elastic-stick.*allowed: > 0"):
        get_backend("heyoka")(socket("contact.friction=0"))


@pytest.fixture(scope="module")
def short_run(stick16):
    b = get_backend("heyoka")(stick16, tol=1e-9)
    r = b.run()
    return b, r


def test_short_socket_run_closes_its_ledger(short_run):
    """One-way 0.5° in the sockets at ×50: backlash, onsets, stick and slip, unloading and
    losses, all with events (none missed), ξ reset where contacts open; the ledger (stick
    energy in U_contact, D_t in D_friction) closes."""
    b, r = short_run
    assert r.ok, r.message
    st = r.statistics
    assert st["events"] > 0 and st["missed_switches"] == 0
    s = r.samples
    from macromol.core.columns import COL

    assert s[COL.D_friction].iloc[-1] > 0
    assert abs(r.summary()["peak_torque_Nm"]["2"]) > 0
    assert r.energy_residual_rel() < 1e-6
    xi = b.stick_state()
    assert xi.shape == (len(b.model.contacts.particle), 2)


def test_restart_from_a_mode_end_continues_the_run(short_run):
    """A restart from the snapshot at the end of the loading mode (its ξ from stick_state, as
    stick.parquet holds it) continues the curve: the unloading mode's torques agree with the
    uninterrupted run's (the integrator restarts, so to the tolerance, not bit for bit)."""
    from macromol.core.columns import COL

    b, r = short_run
    snap = next(s for s in b.snapshots if s.kind == "mode_end" and s.mode == 2)
    assert snap.stick is not None and np.max(np.abs(snap.stick)) > 0, "the loaded contacts hold a stick displacement"
    r2 = get_backend("heyoka")(b.model, tol=1e-9).run(start=snap)
    assert r2.ok, r2.message
    a = r.samples[r.samples[COL.t] > snap.t + 1e-12]
    c = r2.samples[r2.samples[COL.t] > snap.t + 1e-12]
    assert len(c) >= 8
    peak = np.max(np.abs(r.samples[COL.torque]))
    # the run's end: same instant in both (the schedule's), same state to the tolerance
    for col in (COL.t, COL.twist, COL.torque, COL.theta_L):
        assert c[col].iloc[-1] == pytest.approx(a[col].iloc[-1], rel=1e-7, abs=1e-7 * (peak if col == COL.torque else 1e-3))
    # along the way (the samples fall at other instants: against the interpolated curve)
    ta_, tc_ = a[COL.t].to_numpy(), c[COL.t].to_numpy()
    inside = (tc_ >= ta_[0]) & (tc_ <= ta_[-1])
    ref = np.interp(tc_[inside], ta_, a[COL.torque].to_numpy())
    assert np.max(np.abs(c[COL.torque].to_numpy()[inside] - ref)) < 2e-2 * peak
    # and without ξ the restart is refused (it would drop the stored tangential forces)
    import dataclasses

    with pytest.raises(ValueError, match=r"stick = none is not allowed.*elastic-stick"):
        get_backend("heyoka")(b.model, tol=1e-9).run(start=dataclasses.replace(snap, stick=None))


def test_samples_come_from_the_kernels_at_the_integrators_stick(prepared):
    """``_measure`` (the samples: torque, energies, rates) is the compiled kernels' ODE form at
    heyoka's ξ = y ζ, equal to the numpy reference at that ξ."""
    b = prepared
    m = b.model
    q, v, theta, omega = _state(m, seed=11)
    delta, _, udot = _kinematics(m, q, v, theta, omega)
    xi = _stick_displacement(m, delta, udot, 0.6, +1.0)
    b.start_stick = xi
    b._start(q, v, 0.0, theta)
    np.testing.assert_allclose(b.stick_state(), xi, rtol=1e-13, atol=0)
    Q, aux = b._measure(theta, omega)
    ev = m.evaluate(q, v, theta, omega, stick=xi)
    ref = aux_vector(ev)
    assert ev.energy["contact"] > 0 and ev.rates["friction"] > 0
    np.testing.assert_allclose(Q, ev.force, rtol=0, atol=1e-10 * np.max(np.abs(ev.force)))
    np.testing.assert_allclose(aux, ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(ref)))


@pytest.mark.slow
def test_socket_at_the_scene_rate_agrees_with_hht():
    """One-way 0.5° in the sockets at the scene's own 5 °/s (quasi-static: the case where the
    regularised friction held heyoka to 1e-7–8e-9 s steps): the stick law lets it step at the
    lattice's ~1e-6 s, and its peak and residual twist are numba-hht's (a few minutes)."""
    m = socket(time_scale=1.0)
    r = get_backend("heyoka")(m, tol=1e-12).run()
    h = get_backend("numba-hht")(m, tol=1e-6).run()
    assert r.ok and h.ok, (r.message, h.message)
    st = r.statistics
    assert st["missed_switches"] == 0
    assert r.energy_residual_rel() < 1e-8
    mean_step = r.samples["t_s"].iloc[-1] / st["steps"]
    assert mean_step > 3e-7, f"mean step {mean_step:.3g} s: not lattice-limited"
    a, b = r.summary(), h.summary()
    assert a["peak_torque_Nm"]["2"] == pytest.approx(b["peak_torque_Nm"]["2"], rel=1e-4)
    assert abs(a["residual_twist_deg"]["3"] - b["residual_twist_deg"]["3"]) < 1e-3


def test_only_the_contacts_near_their_faces_are_compiled(stick16):
    """``contact_skin``: the candidates within skin·l of their faces are compiled in; at a control
    instant one that comes within skin/2 is added, one beyond 2·skin dropped (the state carried
    over: ξ per candidate, flags from the geometry), and one left out that reaches its face
    stops the run naming the option — never a contact acting unseen."""
    from macromol.backends.base import Divergence

    m = stick16
    l = m.lattice.spacing
    skin = 1e-3
    b = get_backend("heyoka")(m, tol=1e-9, contact_skin=skin)
    b.prepare()
    q, v = m.initial_state()
    theta = m.controller.theta_start  # this scene starts with the grips at contact
    b._start(q, v, 0.0, theta)
    delta = b._contact_penetrations(q, theta)
    assert np.array_equal(b.system.contact_index, np.nonzero(delta > -skin * l)[0])
    assert 0 < len(b.system.contact_index) < len(m.contacts.particle)
    # centred grips (the scene with its initial backlash): every face ≥ 0.002 l away, none
    # compiled in (and so no stick constant in par[])
    m = socket("load.initial_backlash=true")
    b = get_backend("heyoka")(m, tol=1e-9, contact_skin=skin)
    b.prepare()
    q, v = m.initial_state()
    theta = m.controller.theta_start
    b._start(q, v, 0.0, theta)
    delta = b._contact_penetrations(q, theta)
    assert len(b.system.contact_index) == 0 and np.all(delta < -2 * skin * l)
    # a candidate left out moved to 0.4 skin from its face: added at the next control instant
    out = int(np.nonzero(m.contacts.grip == 0)[0][0])
    slot, e = int(m.slot[m.contacts.particle[out]]), m.contacts.local_normal[out]  # grip frame = world at θ_L = 0 (left grip)
    assert m.contacts.grip[out] == 0
    q2 = q.copy()
    q2[3 * slot: 3 * slot + 3] += (-delta[out] - 0.4 * skin * l) * e
    b.q, b.t = q2, 0.0
    b.ta.state[:] = b.system.to_state(q2, v, np.zeros(5))
    b._check_contacts(theta)
    assert out in b.system.contact_index and b.stats.contact_rebuilds == 1
    # the new system's constants, not the old one's (it had no contact, so no stick constant)
    S = b.system
    np.testing.assert_array_equal(np.asarray(b.ta.pars)[3:S.par["pair_flags"]], b.pars0[3:S.par["pair_flags"]])
    assert b.ta.pars[S.par["inv_stick_c"]] == pytest.approx(1.0 / m.contact.stick().yield_ratio)
    np.testing.assert_allclose(b.system.from_state(np.asarray(b.ta.state))[0], q2, rtol=0, atol=1e-15)
    # moved back beyond 2 skin: dropped again
    b.q = q.copy()
    b.ta.state[:] = b.system.to_state(q, v, np.zeros(5))
    b._check_contacts(theta)
    assert out not in b.system.contact_index and b.stats.contact_rebuilds == 2
    # pushed onto its face while left out (faster than the control instants can see): stops
    q3 = q.copy()
    q3[3 * slot: 3 * slot + 3] += (-delta[out] + 1e-6 * l) * e
    b.q = q3
    with pytest.raises(Divergence, match=r"not compiled in.*contact_skin"):
        b._check_contacts(theta)


def test_the_compiled_contact_set_does_not_change_the_run():
    """The short socket run from centred grips (backlash first), with the candidates compiled
    in as they come within contact_skin of their faces (rebuilds at control instants), gives
    the curve of the run with every candidate compiled in: those left out are off their faces,
    so the equations are the same (to the tolerance: the step sequences differ)."""
    from macromol.core.columns import COL

    m = socket("load.initial_backlash=true")
    near = get_backend("heyoka")(m, tol=1e-9, contact_skin=1e-3)
    r = near.run()
    assert r.ok, r.message
    st = r.statistics
    assert st["contact_rebuilds"] >= 1 and st["max_contacts_compiled"] < st["contact_candidates"]
    assert st["missed_switches"] == 0
    full = get_backend("heyoka")(m, tol=1e-9, contact_skin=1e9).run()
    assert full.ok and full.statistics["mean_contacts_compiled"] == len(m.contacts.particle)
    peak = np.max(np.abs(full.samples[COL.torque]))
    assert len(full.samples) == len(r.samples)
    np.testing.assert_allclose(r.samples[COL.torque], full.samples[COL.torque], rtol=0, atol=1e-7 * peak)
    np.testing.assert_allclose(r.samples[COL.D_friction], full.samples[COL.D_friction], rtol=1e-5, atol=1e-12)
    assert r.energy_residual_rel() < 1e-6


@pytest.mark.parametrize("friction", ["elastic-stick", "regularised"])
def test_compiled_catch_up_equals_the_switch_functions(friction):
    """The event callback's compiled catch-up (``_CatchUp``: every event function in one heyoka
    cfunc) sets the same flags as the numpy switch functions with half the band
    (``_flags_from_values``), for every event firing at deformed, moving states with contacts
    pressed in (both friction laws: the stick law's touch/tload/ngrow, the contacts'
    pen/push/full/slip, the pairs' inside/envelope), wherever the flags enter the equations."""
    from macromol.backends.heyoka_taylor import _flags_from_values, _live_mask

    m = socket() if friction == "elastic-stick" else socket(f"contact.friction_law={friction}")
    b = get_backend("heyoka")(m, tol=1e-12, contact_skin=1e9)
    b.prepare()
    S = b.system
    lo = S.par["pair_flags"]
    rng = np.random.default_rng(11)
    checked = 0
    for seed in (3, 5, 8):
        q, v, theta, omega = _state(m, seed=seed)
        xi = None
        if S.n_stick:
            delta, ddot, udot = _kinematics(m, q, v, theta, omega)
            xi = _stick_displacement(m, delta, udot, 0.9, +1.0) * np.where(np.arange(len(delta)) % 2 == 0, 1.0, -0.4)[:, None]
        b.start_stick = xi
        b._start(q, v, 0.0, theta)
        ta = b.ta
        ta.pars[S.par["omega"]] = omega * S.T0
        b._sync_flags(count=False, reset=False)
        # scramble some flags, so that many switch functions sit on the wrong side
        pars = np.array(ta.pars)
        flip = rng.random(len(pars) - lo) < 0.2
        pars[lo:][flip] = 1.0 - pars[lo:][flip]
        for index in range(lo, len(pars)):
            new = b._catch_up(ta.state, pars, ta.time, index)
            flags = np.array(pars)
            flags[index] = 1.0 - flags[index]
            old = _flags_from_values(S, S.switch_values(ta.state, flags, ta.time), flags, use_slope=False, band=0.5)
            old[index] = flags[index]
            live = _live_mask(S, old[lo:])
            np.testing.assert_array_equal(new[lo:][live], old[lo:][live], err_msg=f"event of flag {index - lo}")
            checked += 1
    assert checked > 100


def test_restart_inside_a_mode_continues_the_run(short_run):
    """A restart from a checkpoint inside the loading mode (ξ ≠ 0, the drive past its segment's
    start angle) continues the uninterrupted run: the same torques to 1e-6 of the peak and a
    ledger that stays closed. The driver once started the back end at the segment's start
    angle θ0: the right grip's faces put back there moved every δ, and the stick law's ζ and
    touch flags came out wrong (on the nine modes, 2 J of stick energy lost, torques 1.4 % off)."""
    from macromol.core.columns import COL

    b, r = short_run

    class Checkpoints:
        snaps: list = []

        def __call__(self, rows, final=False, result=None):
            pass

        def state(self, snapshots):
            s = snapshots[-1]
            if s.kind == "checkpoint" and s.mode == 2:
                self.snaps.append(s)

    keep = Checkpoints()
    again = get_backend("heyoka")(b.model, tol=1e-9)
    r1 = again.run(sink=keep, resume_every_s=0.0)
    assert r1.ok, r1.message
    loaded = [s for s in keep.snaps if s.stick is not None and np.max(np.abs(s.stick)) > 0]
    assert loaded, "checkpoints inside mode 2 with the contacts' stick displacement"
    snap = loaded[len(loaded) // 2]
    assert abs(snap.theta_R - snap.segment_theta0) > 1e-4, "past the segment's start angle"
    r2 = get_backend("heyoka")(b.model, tol=1e-9).run(start=snap)
    assert r2.ok, r2.message
    a = r1.samples[r1.samples[COL.t] >= snap.t - 1e-12]
    c = r2.samples
    peak = np.max(np.abs(r1.samples[COL.torque]))
    ref = np.interp(c[COL.t].to_numpy(), a[COL.t].to_numpy(), a[COL.torque].to_numpy())
    assert np.max(np.abs(c[COL.torque].to_numpy() - ref)) < 1e-6 * peak
    w = max(float(np.max(np.abs(r2.samples[COL.W_driven]))), 1e-30)
    assert np.max(np.abs(r2.samples[COL.residual])) < 1e-6 * max(w, float(np.max(np.abs(r1.samples[COL.W_driven]))))
