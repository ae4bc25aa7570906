"""The scipy back ends with the elastic-stick friction (issue 17 §1): ξ in the state vector.

The right-hand side against the numpy reference (``Model.evaluate(..., stick=ξ)``), the
assembled analytic Jacobian against finite differences of that right-hand side (every block,
the rotor's row and column included), the start, ``stick_state`` and the restart, the
refusal of the reduced linear algebra, and runs of the short reversed case against
numba-hht (slow).

Run with ``OPENBLAS_NUM_THREADS=1`` on a shared machine (the CLI sets it; pytest does not):
the first-order iteration matrices are dense 199×199 on 16, and a multithreaded OpenBLAS
factorised them 140× slower on a loaded 2-core machine (188 ms against 1.35 ms).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from macromol.backends import BackendError, get_backend
from macromol.backends import scipy_ivp
from macromol.backends.layout import AUX, RATE_INDEX
from macromol.core import build_model, load_scene
from macromol.core.columns import COL
from macromol.core.contact import face_normals
from macromol.verification.dynamics import SHORT_OVERRIDES

STICK = "contact.friction_law=elastic-stick"
RADAU = "scipy-radau"
N_WORK = len(RATE_INDEX)


@pytest.fixture(scope="module")
def model():
    return build_model(load_scene("reversed-torsion", overrides=[STICK]), "16")


def pressed_state(m, seed=0, depth=(0.5e-5, 2e-5), speed=1e-3):
    """A moving state with side-face particles of both grips pushed 5–20 µm into their faces.

    The bar is perturbed and moving (v ~ ``speed``, 1 mm/s), the drive turned 0.004 rad past
    its start; every facing side-face candidate's particle is moved along its face normal to a
    penetration in ``depth`` (the reference penetration is 100 µm on 16), so the stick
    stiffness, the flow rule and the rotor coupling are all live. ξ is random inside the cap
    (|ξ_i| ≤ y/2 per component) where δ > δ_ε, and 0 where the contact is open.
    """
    rng = np.random.default_rng(seed)
    q, v = m.initial_state()
    th = m.controller.theta_start + 0.004
    om = 0.1
    q = q + 2e-6 * rng.standard_normal(len(q))
    v = speed * rng.standard_normal(len(v))
    M = len(m.contacts.particle)
    d = m.evaluate(q, v, th, om, stick=np.zeros((M, 2))).stick_terms["delta"]
    thc = np.where(m.contacts.grip == 0, m.left_angle(q), th)
    E, _ = face_normals(m.contacts.local_normal, thc)
    side = m.contacts.facing & np.isin(m.contacts.face, ["+y", "-y", "+z", "-z"])
    for c in np.flatnonzero(side):
        s = m.slot[m.contacts.particle[c]]
        if s >= 0:
            q[3 * s:3 * s + 3] += E[c] * (-d[c] + rng.uniform(*depth))
    d = m.evaluate(q, v, th, om, stick=np.zeros((M, 2))).stick_terms["delta"]
    floor, _ = scipy_ivp.stick_window(m, 1e-6)
    y_cap = m.contact.stick().yield_ratio * np.maximum(d, 0.0)
    xi = np.where((d > floor)[:, None], rng.uniform(-0.5, 0.5, (M, 2)) * y_cap[:, None], 0.0)
    return q, v, th, om, xi, d


def backend_at(m, q, v, th, om, xi, **opts):
    b = get_backend(RADAU)(m, **opts)
    b.prepare()
    b.start_stick = xi
    b._start(q, v, 0.0, th)
    b._set_line(th, 0.0, om)
    return b


def test_the_state_carries_xi_after_the_work_integrals(model):
    q, v, th, om, xi, d = pressed_state(model)
    b = backend_at(model, q, v, th, om, xi)
    n, M = model.ndof, len(model.contacts.particle)
    assert b.N == 2 * n + N_WORK + 2 * M and len(b.y) == b.N
    np.testing.assert_array_equal(b.y[2 * n + N_WORK:].reshape(M, 2), xi)
    np.testing.assert_array_equal(b.stick_state(), xi)
    assert b.slip_state() is None
    b.start_stick = None  # a fresh run: ξ starts at zero
    b._start(q, v, 0.0, th)
    assert np.all(b.stick_state() == 0) and b.stick_state().shape == (M, 2)


def test_rhs_matches_the_reference_with_stick(model):
    q, v, th, om, xi, d = pressed_state(model)
    assert np.sum(d > 0) >= 8 and set(model.contacts.grip[d > 0]) == {0, 1}  # both grips press
    b = backend_at(model, q, v, th, om, xi)
    f = b._rhs(0.0, b.y)
    ev = model.evaluate(q, v, th, om, stick=xi)
    n, M = model.ndof, len(model.contacts.particle)
    acc = ev.acceleration
    np.testing.assert_array_equal(f[:n], v)
    np.testing.assert_allclose(f[n:2 * n], acc, rtol=0, atol=1e-12 * np.abs(acc).max())
    rate = f[2 * n + N_WORK:].reshape(M, 2)
    assert np.abs(ev.stick_rate).max() > 1e-4  # the flow rule is doing something
    np.testing.assert_allclose(rate, ev.stick_rate, rtol=0, atol=1e-12 * np.abs(ev.stick_rate).max())
    ref_rates = [ev.rates[k] for k in ("driven_power", "pair", "contact", "friction", "grip")]
    assert [AUX[k] for k in ("driven_power", "D_pair_rate", "D_contact_rate", "D_friction_rate", "D_grip_rate")] \
        == list(RATE_INDEX)
    np.testing.assert_allclose(f[2 * n:2 * n + N_WORK], ref_rates, rtol=1e-10, atol=1e-14)
    # the stick's energy is in U_contact of the measurement (the run loop's ledger)
    _, aux = b._measure(th, om)
    assert aux[AUX["U_contact"]] == pytest.approx(ev.energy["contact"], rel=1e-10)
    assert ev.rates["friction"] > 0


def test_an_open_contacts_xi_decays_at_the_window_rate(model):
    """Inside δ ≤ δ_ε the state's ξ̇ is −ρ ξ (stick_window), not the reference's 0."""
    q, v, th, om, xi, d = pressed_state(model)
    floor, rho = scipy_ivp.stick_window(model, 1e-6)
    open_ = np.flatnonzero(d <= floor)
    assert len(open_) > 0
    xi = xi.copy()
    xi[open_] = 1e-12
    b = backend_at(model, q, v, th, om, xi)
    n, M = model.ndof, len(model.contacts.particle)
    rate = b._rhs(0.0, b.y)[2 * n + N_WORK:].reshape(M, 2)
    np.testing.assert_allclose(rate[open_], -rho * 1e-12, rtol=1e-14)
    shut = np.flatnonzero(d > floor)
    np.testing.assert_allclose(rate[shut], model.evaluate(q, v, th, om, stick=xi).stick_rate[shut], rtol=1e-12,
                               atol=1e-12)
    assert 1e8 < rho < 1e11 and floor == pytest.approx(1e-4 * model.contact.damping_depth)


@pytest.mark.parametrize("dense", [True, False], ids=["dense", "sparse"])
def test_analytic_jacobian_matches_finite_differences_of_the_rhs(model, dense):
    """Every block of the assembled J: (q, v), ∂a/∂ξ (rotor row included), ∂ξ̇/∂(q, v) (rotor
    columns included) and ∂ξ̇/∂ξ, against central differences of the back end's own RHS."""
    q, v, th, om, xi, d = pressed_state(model)
    b = backend_at(model, q, v, th, om, xi, linalg="dense" if dense else "sparse")
    y = b.y
    J = b._jac(0.0, y)
    assert isinstance(J, np.ndarray) == dense
    J = J if dense else J.toarray()
    n, M, N = model.ndof, len(model.contacts.particle), len(y)
    rd = model.rotor_dof
    h = np.concatenate([np.full(n, 1e-9 * model.lattice.spacing), np.full(n, 1e-9), np.ones(N_WORK),
                        np.full(2 * M, 1e-13)])
    h[rd] = h[n + rd] = 1e-10
    fd = np.empty((N, N))
    for j in range(N):
        e = np.zeros(N)
        e[j] = h[j]
        fd[:, j] = (b._rhs(0.0, y + e) - b._rhs(0.0, y - e)) / (2 * h[j])
    z = slice(2 * n + N_WORK, N)
    qv = slice(0, 2 * n)
    blocks = {"(q,v)": (qv, qv), "a_xi": (slice(n, 2 * n), z), "xi_q": (z, slice(0, n)), "xi_v": (z, slice(n, 2 * n)),
              "xi_xi": (z, z), "rotor_row_xi": (n + rd, z), "xi_rotor_angle": (z, rd), "xi_rotor_rate": (z, n + rd)}
    for name, (r, c) in blocks.items():
        A, B = J[r, c], fd[r, c]
        assert np.abs(B).max() > 0, name  # the block is live in this state
        assert np.abs(A - B).max() <= 1e-5 * np.abs(B).max(), (name, np.abs(A - B).max() / np.abs(B).max())
    # the work rows and columns are left out (module docstring)
    assert np.all(J[2 * n:2 * n + N_WORK] == 0) and np.all(J[:, 2 * n:2 * n + N_WORK] == 0)


def windowed_state(m, seed=0):
    """:func:`pressed_state` with one left-grip side contact and one right-grip one moved to
    δ = δ_ε/2 (inside the window, still touching: δ > 0) and their ξ set to 3× the cap there,
    as scipy-bdf's predictor carries it past the cap when a sliding contact opens (the state
    that stopped BDF at t = 1.147 s of the nine modes on 16)."""
    q, v, th, om, xi, d = pressed_state(m, seed)
    floor, _ = scipy_ivp.stick_window(m, 1e-6)
    thc = np.where(m.contacts.grip == 0, m.left_angle(q), th)
    E, _ = face_normals(m.contacts.local_normal, thc)
    picked = []
    for grip in (0, 1):
        c = next(c for c in np.flatnonzero((d > floor) & (m.contacts.grip == grip)) if m.slot[m.contacts.particle[c]] >= 0)
        s = m.slot[m.contacts.particle[c]]
        q[3 * s:3 * s + 3] += E[c] * (0.5 * floor - d[c])
        picked.append(c)
    M = len(m.contacts.particle)
    d = m.evaluate(q, v, th, om, stick=np.zeros((M, 2))).stick_terms["delta"]
    y_cap = m.contact.stick().yield_ratio * np.maximum(d, 0.0)
    xi = np.where((d > floor)[:, None], xi, 0.0)
    for c in picked:
        assert 0 < d[c] < floor
        xi[c] = 3.0 * y_cap[c] * np.array([0.6, 0.8])
    return q, v, th, om, xi, d, np.array(picked)


def test_jacobian_inside_the_stick_window_is_the_decay_only(model):
    """Inside δ ≤ δ_ε the state's ξ̇ = −ρ ξ depends on ξ alone (stick_window): the assembled
    J's rows of such a contact are −ρ I on its own ξ and zero elsewhere, against central
    differences of the RHS. The flow rule's ∂ξ̇/∂(q, v, θ_L, ω_L) used to stay in those rows
    (zeroed after assembly): ∂ξ̇/∂q ~ 1.6e10 1/s in this state against a true 0, 5.5e19 1/s in
    the predictor (|ξ| = 25 y, δ = 8e-10 m) where scipy-bdf's Newton then diverged at every
    step size down to 3e-15 s across a contact opening."""
    q, v, th, om, xi, d, picked = windowed_state(model)
    floor, rho = scipy_ivp.stick_window(model, 1e-6)
    b = backend_at(model, q, v, th, om, xi, linalg="dense")
    y = b.y
    J = b._jac(0.0, y)
    n, M, N = model.ndof, len(model.contacts.particle), len(y)
    rd = model.rotor_dof
    h = np.concatenate([np.full(n, 1e-12 * model.lattice.spacing), np.full(n, 1e-9), np.ones(N_WORK),
                        np.full(2 * M, 1e-13)])
    h[rd] = h[n + rd] = 1e-12
    rows = (2 * n + N_WORK + 2 * picked[:, None] + np.arange(2)).ravel()
    fd = np.empty((len(rows), N))
    for j in range(N):
        e = np.zeros(N)
        e[j] = h[j]
        fd[:, j] = (b._rhs(0.0, y + e)[rows] - b._rhs(0.0, y - e)[rows]) / (2 * h[j])
    expect = np.zeros((len(rows), N))
    expect[np.arange(len(rows)), rows] = -rho
    np.testing.assert_allclose(fd, expect, rtol=1e-6, atol=1e-6 * rho)  # the RHS is the decay there
    np.testing.assert_array_equal(J[rows], expect)
    # and the contacts outside the window keep their flow-rule rows (the first Jacobian test)
    live = np.flatnonzero(d > floor)
    assert np.abs(J[2 * n + N_WORK + 2 * live[0], :2 * n]).max() > 0


def test_stick_blocks_rotor_row_is_minus_g_dot_dF_dxi(model):
    """The left grip's torque T = −F·g: ∂T/∂ξ = −gᵀ ∂F/∂ξ, only for grip 0's candidates."""
    from macromol.core.stick import stick_jacobian

    q, v, th, om, xi, d = pressed_state(model)
    dQ, *_ = scipy_ivp.stick_blocks(model, q, v, th, om, xi, scipy_ivp.stick_window(model, 1e-6))
    cp, grip = model.contacts.particle, model.contacts.grip
    pos = model.positions(q, th)
    vel = model.velocities(v, th, om)
    thc = np.where(grip == 0, model.left_angle(q), th)
    omc = np.where(grip == 0, v[model.rotor_dof], om)
    J = stick_jacobian(pos[cp], vel[cp], thc, omc, model.contacts.local_normal, model.contacts.offset,
                       model.contact.radius, xi, model.contact.stick(), basis=model.stick_basis)
    g = np.stack([np.zeros(len(cp)), -pos[cp, 2], pos[cp, 1]], axis=1)
    expect = np.where((grip == 0)[:, None], -np.einsum("mi,mia->ma", g, J["dF_dxi"]), 0.0).ravel()
    row = dQ.toarray()[model.rotor_dof]
    np.testing.assert_allclose(row, expect, rtol=1e-14, atol=0)
    assert np.abs(row).max() > 0


@pytest.mark.parametrize("name", [RADAU, "scipy-bdf"])
def test_reduced_linear_algebra_is_refused_with_the_reason(model, name):
    b = get_backend(name)(model, linalg="reduced")
    with pytest.raises(BackendError) as err:
        b.prepare()
    msg = str(err.value)
    assert "linalg = 'reduced'" in msg and "elastic-stick" in msg and "allowed: 'auto', 'dense', 'sparse'" in msg


def test_auto_linear_algebra_takes_the_first_order_matrix(model):
    """'auto' (the default) must not install the reduced solve with ξ in the state."""
    b = get_backend(RADAU)(model)
    b.prepare()
    q, v = model.initial_state()
    b._start(q, v, 0.0, model.controller.theta_start)
    b._new_solver(0.0, b.y, model.controller.theta_start, model.controller.rate, math.inf)
    assert "reduced_linear_algebra" not in b.solver.lu.__qualname__
    plain = get_backend(RADAU)(build_model(load_scene("reversed-torsion"), "16"))  # the regularised law: reduced
    plain.prepare()
    plain._start(q, v, 0.0, model.controller.theta_start)
    plain._new_solver(0.0, plain.y, model.controller.theta_start, model.controller.rate, math.inf)
    assert "reduced_linear_algebra" in plain.solver.lu.__qualname__


def short_model(*extra):
    return build_model(load_scene("reversed-torsion", overrides=[*SHORT_OVERRIDES, STICK, *extra]), "16")


@pytest.fixture(scope="module")
def hht_short_run():
    """numba-hht on the short reversed case with the stick law: the run and its snapshots."""
    m = short_model()
    hht = get_backend("numba-hht")(m)
    r = hht.run()
    assert r.ok, r.message
    return m, hht, r


def test_finite_difference_jacobian_steps_like_the_analytic_one(hht_short_run):
    """jacobian='fd' runs the stick state too (scipy's dense differences of the same RHS): from
    the end of mode 2 (stick loaded, contacts pressed), 20 µs of the unloading drive agree with
    the analytic Jacobian's run to the solver's accuracy."""
    m, hht, _ = hht_short_run
    snap = next(s for s in hht.snapshots if s.mode == 2)
    cs, q0, v0, t0 = snap.restart_state(m)
    omega = -m.controller.rate
    out = {}
    for jac in ("analytic", "fd"):
        b = get_backend(RADAU)(m, jacobian=jac)
        b.prepare()
        b.start_stick = snap.stick
        b._start(q0, v0, t0, snap.theta_R)
        b._advance(t0 + 2e-5, snap.theta_R, omega)
        assert b.t == t0 + 2e-5
        out[jac] = b.y.copy()
    n = m.ndof
    z = slice(2 * n + N_WORK, None)
    np.testing.assert_allclose(out["fd"][:n], out["analytic"][:n], rtol=0, atol=1e-6 * m.lattice.spacing)
    np.testing.assert_allclose(out["fd"][z], out["analytic"][z], rtol=0, atol=1e-3 * np.abs(out["analytic"][z]).max())
    assert np.abs(out["analytic"][z] - snap.stick.ravel()).max() > 0  # ξ moved


def test_restart_takes_xi_from_the_snapshot(hht_short_run):
    """A restart from a numba-hht snapshot (end of mode 2, stick loaded) starts scipy from its ξ:
    the first sample's torque is the snapshot's, which it is not with ξ zeroed."""
    m, hht, r = hht_short_run
    snap = next(s for s in hht.snapshots if s.mode == 2)
    assert snap.stick is not None and np.abs(snap.stick).max() > 1e-8
    b = get_backend(RADAU)(m)
    b.prepare()
    torques = {}
    for label, s in (("with", snap), ("zeroed", dataclasses.replace(snap, stick=np.zeros_like(snap.stick)))):
        b.start_stick = s.stick
        cs, q0, v0, t0 = s.restart_state(m)
        b._start(q0, v0, t0, cs.theta0)
        np.testing.assert_array_equal(b.stick_state(), s.stick)
        Q, aux = b._measure(s.theta_R, s.omega_R)
        torques[label] = aux[AUX["contact_torque_left"]]
    # the reference's contact torque on the left grip at the snapshot, with its ξ
    cs, q0, v0, t0 = snap.restart_state(m)
    ev = m.evaluate(q0, v0, snap.theta_R, snap.omega_R, stick=snap.stick)
    assert torques["with"] == pytest.approx(ev.contact_torque[0], rel=1e-9)
    assert torques["with"] != pytest.approx(torques["zeroed"], rel=1e-3)


#: the nine-mode scene's backlash transit and first grip contact on 16, then 0.05° of torsion:
#: the stretch where scipy-bdf stopped with the flow rule's rows in the window's Jacobian
FIRST_CONTACT = ("load.schedule=one-way", "load.angles_deg=[0.05]", "load.unload=false")


def test_bdf_passes_the_first_grip_contact_of_the_nine_modes():
    """scipy-bdf from rest through the 3° backlash and the first grip contact with the stick
    law (~1.2 s simulated): a side contact that touches and opens again while sliding at its
    cap stopped it with step-too-small at t = 1.147 s (the stick window's Jacobian rows,
    :func:`test_jacobian_inside_the_stick_window_is_the_decay_only`)."""
    m = build_model(load_scene("reversed-torsion-stick", overrides=list(FIRST_CONTACT)), "16")
    r = get_backend("scipy-bdf")(m).run()
    assert r.ok, r.message
    assert r.modes_seen() == [1, 2]
    assert float(r.samples[COL.t].iloc[-1]) > 1.2


# ---- runs of the short reversed case (slow: ~1–2 min each on a quiet 2-core machine) --------------------
@pytest.fixture(scope="module")
def hht_short(hht_short_run):
    return hht_short_run[2]


@pytest.mark.slow
@pytest.mark.parametrize("name", [RADAU, "scipy-bdf"])
def test_short_reversed_case_agrees_with_hht_and_closes_its_ledger(name, hht_short):
    m = short_model()
    r = get_backend(name)(m).run()
    assert r.ok, r.message
    assert r.modes_seen() == list(range(1, 10))
    s, ref = r.summary(), hht_short.summary()
    for mode in ("2", "5", "8"):
        assert s["peak_torque_Nm"][mode] == pytest.approx(ref["peak_torque_Nm"][mode], rel=1e-2), mode
    for mode in ("3", "6", "9"):
        assert abs(s["residual_twist_deg"][mode] - ref["residual_twist_deg"][mode]) < 0.01, mode
    assert abs(r.energy_residual_rel()) < 1e-4
    assert r.statistics["jacobian_evaluations"] > 0


@pytest.mark.slow
def test_a_restart_continues_the_stick_history():
    """Restart scipy-radau from its own snapshot at the end of mode 2: the rest of the schedule
    ends where the uninterrupted run ends (ξ carried), within 0.01° of twist. (The restarted
    run's curve has no backlash mode before it, so its residuals count from another origin:
    the raw twist at the end is compared, as the slider's restart test does.)"""
    m = short_model()
    first = get_backend(RADAU)(m)
    whole = first.run()
    assert whole.ok, whole.message
    snap = next(s for s in first.snapshots if s.mode == 2)
    assert np.abs(snap.stick).max() > 1e-8
    again = get_backend(RADAU)(m).run(start=snap)
    assert again.ok, again.message
    end = lambda r: math.degrees(float(r.samples[COL.twist].iloc[-1]))
    assert end(again) == pytest.approx(end(whole), abs=0.01)


@pytest.fixture(scope="module")
def nine_modes_hht():
    """numba-hht on the nine modes of ``reversed-torsion-stick`` on 16 (~10 s)."""
    m = build_model(load_scene("reversed-torsion-stick"), "16")
    r = get_backend("numba-hht")(m).run()
    assert r.ok, r.message
    return m, r


@pytest.mark.slow
@pytest.mark.parametrize("name", ["scipy-bdf", "scipy-lsoda"])
def test_nine_modes_complete_with_the_stick_law_and_agree_with_hht(name, nine_modes_hht):
    """The nine modes of ``reversed-torsion-stick`` on 16 (BDF ~30 s, LSODA ~1 min): BDF stopped
    at t = 1.147 s (the stick window's Jacobian rows), LSODA ground at 4.9 % and, with the rows
    right, in its order-4 BDF at the fifth mode (``max_order``). Peaks within 1 % of numba-hht,
    residual twists within 0.1°, and the ledger closed."""
    m, ref = nine_modes_hht
    r = get_backend(name)(m).run()
    assert r.ok, r.message
    assert r.modes_seen() == list(range(1, 10))
    s, h = r.summary(), ref.summary()
    for mode in ("2", "5", "8"):
        assert s["peak_torque_Nm"][mode] == pytest.approx(h["peak_torque_Nm"][mode], rel=1e-2), mode
    for mode in ("3", "6", "9"):
        assert abs(s["residual_twist_deg"][mode] - h["residual_twist_deg"][mode]) < 0.1, mode
    assert abs(r.energy_residual_rel()) < 1e-4
