"""The scipy back ends (Radau, BDF, LSODA, DOP853): Jacobian, linear algebra, events, ledger, failures.

Default tests use small, fast cases (the clamped 16 lattice, a degree of torsion, time-scaled:
well under a second a run); the nine-mode scene and the agreement with numba-hht on the full
schedule are marked slow.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.integrate as si
import pytest

from macromol.core.columns import COL
import scipy.linalg as sla

from macromol.backends import BACKENDS, BackendError, get_backend
from macromol.backends import scipy_ivp, scipy_newton
from macromol.backends.base import SAMPLE_COLUMNS
from macromol.backends.layout import AUX
from macromol.core import build_model, load_scene
from macromol.core.curves import curve_distance

SCIPY = ("scipy-radau", "scipy-bdf", "scipy-lsoda", "scipy-dop853")
RADAU = "scipy-radau"


def clamped16(angle=1.0, time_scale=20):
    return build_model(load_scene("clamped-torsion", overrides=[f"load.angles_deg=[{angle}]", f"load.time_scale={time_scale}"]), "16")


def socket16():
    return build_model(load_scene("one-way-torsion", overrides=["load.angles_deg=[1.0]", "grips.backlash_deg=0.5"]), "16")


@pytest.fixture(scope="module")
def clamped():
    return clamped16()


#: the tight reference on the clamped case
TIGHT = 1e-8


@pytest.fixture(scope="module")
def radau8(clamped):
    return get_backend(RADAU)(clamped, rtol=TIGHT).run()


def run(model, name=RADAU, **opts):
    b = get_backend(name)(model, **opts)
    return b, b.run()


# ---- the interface ------------------------------------------------------------------------------
def test_registered_with_rtol_as_the_knob():
    for name in SCIPY:
        cls = BACKENDS[name]
        assert cls.capabilities.knob == "rtol" and "rtol" in cls.options
        assert cls.capabilities.native_events
    assert BACKENDS["scipy-dop853"].capabilities.kind == "explicit"
    assert not BACKENDS["scipy-dop853"].capabilities.uses_jacobian


@pytest.mark.parametrize("name,option,value", [(RADAU, "rtol", 0.0), (RADAU, "linalg", "lu"), ("scipy-bdf", "max_order", 6),
                                               ("scipy-lsoda", "jacobian", "sparse"), ("scipy-lsoda", "max_order", 0),
                                               (RADAU, "restart", "never")],
                         ids=["rtol", "linalg", "max_order", "lsoda-jacobian", "lsoda-max_order", "restart"])
def test_bad_option_value_names_option_value_and_allowed(name, option, value, clamped):
    with pytest.raises(BackendError) as err:
        get_backend(name)(clamped, **{option: value})
    msg = str(err.value)
    assert option in msg and repr(value) in msg and "allowed" in msg


def test_reduced_linalg_needs_the_analytic_jacobian(clamped):
    b = get_backend(RADAU)(clamped, linalg="reduced", jacobian="fd")
    with pytest.raises(BackendError, match="linalg = 'reduced' needs jacobian = 'analytic'"):
        b.prepare()


def test_cli_tol_sets_rtol(capsys, tmp_path):
    import json

    from macromol.cli import main

    code = main(["run", "clamped-torsion", "--lattice", "16", "--backend", RADAU, "--tol", "1e-5", "--json",
                 "--set", "load.angles_deg=[0.5]", "--set", "load.time_scale=50", "--out", str(tmp_path / "r")])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["status"] == "completed"
    assert json.loads((tmp_path / "r" / "run.json").read_text())["metadata"]["options"]["rtol"] == 1e-5


# ---- the first-order system ---------------------------------------------------------------------
def contact_state(model):
    """A perturbed, moving state with the right grip pressed into the bar (contact, friction, rotor)."""
    rng = np.random.default_rng(3)
    q, v = model.initial_state()
    q = q.copy()
    q[: 3 * model.n_free] += 1e-4 * model.lattice.spacing * rng.standard_normal(3 * model.n_free)
    v = 1e-3 * rng.standard_normal(len(v))
    return q, v, model.controller.theta_start + math.radians(0.05), model.controller.rate


def test_rhs_is_the_kernel_force_over_mass_with_the_work_rates():
    m = socket16()
    b = get_backend(RADAU)(m)
    b.prepare()
    q, v, th, om = contact_state(m)
    b._start(q, v, 0.0, th)
    b._new_solver(0.0, b.y, th, om, math.inf)
    f = b._rhs(0.0, b.y)
    Q, aux = b.cm.forces(q, v, th, om)
    n = m.ndof
    np.testing.assert_array_equal(f[:n], v)
    np.testing.assert_allclose(f[n:2 * n], Q / m.mass_vector, rtol=1e-12, atol=1e-12 * np.abs(Q / m.mass_vector).max())
    np.testing.assert_allclose(f[2 * n:], aux[list(scipy_ivp.RATE_INDEX)], rtol=1e-12)
    assert aux[AUX["D_friction_rate"]] > 0 and aux[AUX["contact_torque_right"]] != 0  # the state means something


def test_first_order_jacobian_matches_finite_differences_in_contact():
    m = socket16()
    b = get_backend(RADAU)(m)
    b.prepare()
    q, v, th, om = contact_state(m)
    b._start(q, v, 0.0, th)
    b._new_solver(0.0, b.y, th, om, math.inf)
    y = b.y
    J = b._jac(0.0, y)
    J = J.toarray() if hasattr(J, "toarray") else J
    n = m.ndof
    scale = np.concatenate([np.full(n, 1e-9 * m.lattice.spacing), np.full(n, 1e-9)])
    scale[m.rotor_dof] = scale[n + m.rotor_dof] = 1e-10
    fd = np.empty((2 * n, 2 * n))
    for j in range(2 * n):
        e = np.zeros_like(y)
        e[j] = scale[j]
        fd[:, j] = (b._rhs(0.0, y + e)[: 2 * n] - b._rhs(0.0, y - e)[: 2 * n]) / (2 * scale[j])
    err = np.abs(J[: 2 * n, : 2 * n] - fd)
    assert err.max() <= 1e-5 * np.abs(fd).max(), err.max() / np.abs(fd).max()
    assert np.all(J[2 * n:] == 0) and np.all(J[:, 2 * n:] == 0)  # work rows and columns left out
    sparse = scipy_ivp.first_order_jacobian(*b._KC[:2], b.inv_mass, dense=False)
    np.testing.assert_array_equal(sparse.toarray(), J)


@pytest.mark.parametrize("dense_limit", [10**6, 0], ids=["lapack", "superlu"])
def test_reduced_solve_is_the_first_order_solve(dense_limit, monkeypatch):
    """(α I − β J) x = b through the n×n reduction, for Radau's real and complex shifts and BDF's form."""
    monkeypatch.setattr(scipy_ivp, "REDUCED_DENSE_LIMIT", dense_limit)
    m = socket16()
    b = get_backend(RADAU)(m)
    b.prepare()
    q, v, th, om = contact_state(m)
    K, C = b.cm.jacobian(q, v, th, om)
    J = scipy_ivp.first_order_jacobian(K, C, b.inv_mass, dense=True)

    class Counter:
        nlu = 0

    lu, solve = scipy_ivp.reduced_linear_algebra(Counter, m.ndof, np.asarray(m.mass_vector), lambda: (K, C, 1))
    rng = np.random.default_rng(4)
    h = 1e-5
    for alpha, beta in ((3.64 / h, 1.0), ((2.68 + 3.05j) / h, 1.0), (1.0, h / 1.5)):
        A = alpha * np.eye(len(J)) - beta * J
        r = rng.standard_normal(len(J))
        x = solve(lu(A), r)
        ref = sla.solve(A, r)
        np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
    assert Counter.nlu == 3


def test_linear_algebra_variants_give_the_same_curve(clamped, radau8):
    for la in ("dense", "sparse"):
        r = get_backend(RADAU)(clamped, rtol=TIGHT, linalg=la).run()
        assert r.ok, r.message
        assert curve_distance(r.samples, radau8.samples) < 1e-7


# ---- runs -------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SCIPY)
def test_every_method_completes_and_agrees_with_radau(name, clamped, radau8):
    b, r = run(clamped, name, rtol=1e-6)
    assert r.ok, r.message
    assert list(r.samples.columns) == list(SAMPLE_COLUMNS)
    assert r.modes_seen() == [2, 3]
    st = r.statistics
    assert st["steps"] > 0 and st["force_evaluations"] > st["steps"]
    if b.capabilities.uses_jacobian:
        assert st["jacobian_evaluations"] >= 1 and st["factorizations"] >= 1
    else:
        assert st["jacobian_evaluations"] == 0
    assert curve_distance(r.samples, radau8.samples) < 1e-5
    assert b.n_solvers == 2  # one per drive line: loading, then the reversed unloading


def test_radau_agrees_with_hht_within_a_percent(radau8, clamped):
    hht = get_backend("numba-hht")(clamped, dt=1e-5).run()
    assert hht.ok, hht.message
    assert curve_distance(radau8.samples, hht.samples) < 1e-2
    assert radau8.summary()["peak_torque_Nm"]["2"] == pytest.approx(hht.summary()["peak_torque_Nm"]["2"], rel=1e-3)


def test_energy_residual_falls_as_rtol_falls(clamped):
    """The work integrals are solver components: the ledger closes to the solver's accuracy."""
    res = []
    for rtol in (1e-4, 1e-6, 1e-8):
        r = get_backend(RADAU)(clamped, rtol=rtol).run()
        assert r.ok, r.message
        res.append(abs(r.energy_residual_rel()))
    assert res[0] > 10 * res[2] and res[1] > res[2], res
    assert res[2] < 1e-8, res


def test_zero_torque_is_located_between_control_instants(clamped, radau8):
    """With events the unloading ends where the torque crosses the threshold, not at the next control instant."""
    ctrl = clamped.controller
    s = radau8.samples
    t_end, torque_end = float(s[COL.t].iloc[-1]), float(s[COL.torque].iloc[-1])
    assert torque_end == pytest.approx(ctrl.zero_torque, rel=1e-6)
    t_angle = ctrl.segments[0].angle / ctrl.rate
    phase = ((t_end - t_angle) / ctrl.control_interval) % 1.0
    assert 1e-6 < phase < 1 - 1e-6  # off the control grid
    sampled = get_backend(RADAU)(clamped, rtol=TIGHT, events=False).run()
    ts, torque_s = float(sampled.samples[COL.t].iloc[-1]), float(sampled.samples[COL.torque].iloc[-1])
    assert ts > t_end and ts - t_end < ctrl.control_interval * (1 + 1e-9)
    assert torque_s < ctrl.zero_torque * (1 - 1e-3)  # sampled at a control instant, past the threshold
    assert ((ts - t_angle) / ctrl.control_interval) % 1.0 == pytest.approx(0.0, abs=1e-6) or \
        ((ts - t_angle) / ctrl.control_interval) % 1.0 == pytest.approx(1.0, abs=1e-6)


def test_restart_at_every_control_instant_is_the_same_curve_at_a_higher_cost(clamped):
    kept, r1 = run(clamped, rtol=1e-6)
    naive, r2 = run(clamped, rtol=1e-6, restart="control")
    assert r1.ok and r2.ok
    intervals = int(round(float(r1.samples[COL.t].iloc[-1]) / clamped.controller.control_interval))
    assert kept.n_solvers == 2 and naive.n_solvers >= intervals - 2
    assert curve_distance(r1.samples, r2.samples) < 1e-5
    assert r2.statistics["jacobian_evaluations"] > 10 * r1.statistics["jacobian_evaluations"]


def test_bdf_order_cap_holds():
    """The cap patches a scipy internal (bdf.MAX_ORDER) per step: check it holds, and is undone."""
    from scipy.integrate._ivp import bdf

    lam = np.array([-1.0, -30.0])
    seen = {}
    for cap in (2, 5):
        s = scipy_newton.CappedBDF(lambda t, y: lam * y + np.sin(t), 0.0, np.ones(2), 5.0, rtol=1e-8, atol=1e-11)
        s.max_order = cap
        orders = []
        while s.status == "running":
            s.step()
            orders.append(int(s.order))
        seen[cap] = max(orders)
    assert seen[2] == 2 and seen[5] > 2
    assert bdf.MAX_ORDER == 5


def test_lsoda_stiff_order_cap_holds():
    """The cap writes LSODA's MXORDS (IWORK(9)) before the first step: check that its stiff
    (BDF) steps keep to it, and that the uncapped solver does go past it on the same problem."""
    import types

    lam = np.array([-1.0, -1e4])
    seen = {}
    for cap in (2, 5):
        s = si.LSODA(lambda t, y: lam * y + np.sin(t), 0.0, np.ones(2), 20.0, rtol=1e-8, atol=1e-11,
                     jac=lambda t, y: np.diag(lam))
        scipy_ivp.ScipyLSODA._configure(types.SimpleNamespace(opts={"max_order": cap}, nx=0), s)
        it = s._lsoda_solver._integrator
        stiff = []
        while s.status == "running":
            s.step()
            if it.iwork[18] == 2:  # MUSED: the step was a BDF one
                stiff.append(int(it.iwork[13]))  # NQU: its order
        assert len(stiff) > 20, cap  # LSODA did switch to BDF on this problem
        seen[cap] = max(stiff)
    assert seen[2] == 2 and seen[5] > 2


# ---- failures -------------------------------------------------------------------------------------
def test_step_size_collapse_ends_step_too_small_with_a_hint(clamped, monkeypatch):
    b = get_backend(RADAU)(clamped)
    b.prepare()
    rhs = b._rhs

    def poisoned(t, y):  # the force becomes non-finite past a time: no step size makes progress
        out = rhs(t, y)
        if t > 0.004:
            out[:] = np.nan
        return out

    monkeypatch.setattr(b, "_rhs", poisoned)
    r = b.run()
    assert r.status == "step-too-small"
    assert "at t = 0.004" in r.message and "scipy: Required step size" in r.message and "looser tol" in r.message
    assert len(r.samples) > 1


def test_min_step_stops_the_run(clamped):
    r = get_backend(RADAU)(clamped, min_step=1.0).run()
    assert r.status == "step-too-small" and "min_step" in r.message


def test_singular_iteration_matrix_ends_newton_failed(clamped, monkeypatch):
    def singular(*args, **kwargs):
        raise RuntimeError("Factor is exactly singular")

    monkeypatch.setattr(scipy_ivp, "REDUCED_DENSE_LIMIT", 0)  # the SuperLU path
    import scipy.sparse.linalg as spla

    monkeypatch.setattr(spla, "splu", singular)
    r = get_backend(RADAU)(clamped).run()
    assert r.status == "newton-failed"
    assert "singular" in r.message and "tighter tol" in r.message


# ---- the full schedule (slow) -------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", ["scipy-radau", "scipy-bdf"])
def test_nine_modes_on_16(name):
    """``macromol run reversed-torsion --lattice 16 --backend NAME`` completes the nine modes."""
    m = build_model(load_scene("reversed-torsion"), "16")
    r = get_backend(name)(m).run()
    assert r.ok, r.message
    assert r.modes_seen() == list(range(1, 10))
    s = r.samples
    ctrl = m.controller
    for mode in (1, 4, 7):  # contact located on the dense output: the switch sample sits on the threshold
        last = s[s[COL.mode] == mode].iloc[-1]  # of the torque through the bar (core/schedule.py)
        assert abs(last[COL.torque]) == pytest.approx(ctrl.contact_torque, rel=1e-4)
    for mode in (3, 6, 9):
        last = s[s[COL.mode] == mode].iloc[-1]
        assert abs(last[COL.torque]) == pytest.approx(ctrl.zero_torque, rel=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("lattice,dt", [("16", 2e-5), ("63", 2e-5)])
def test_radau_1e8_agrees_with_hht_on_the_nine_modes(lattice, dt):
    """Issue 4: torque–twist curves of scipy-radau at rtol 1e-8 and numba-hht at a small fixed step, within 1 %.

    dt = 2e-5 s, not 1e-4: at 1e-4 numba-hht takes a drive-torque spike while the right grip
    pushes the free bar through the backlash for contact, enters mode 2 0.1 s early and its
    curve is 1.7 % off (measured on 16; at 2e-5 it agrees to 2.5e-4)."""
    m = build_model(load_scene("reversed-torsion"), lattice)
    radau = get_backend(RADAU)(m, rtol=1e-8).run()
    hht = get_backend("numba-hht")(m, dt=dt).run()
    assert radau.ok and hht.ok, (radau.message, hht.message)
    assert curve_distance(radau.samples, hht.samples) < 1e-2


def test_the_63_lattice_leaves_rest_in_a_few_steps():
    """The 63 lattice at rest, where the damping switch at the cutoff makes the RHS non-smooth at
    round-off level: scipy's own Newton test stalled there (steps of 1e-12 s at t ≈ 2 µs, with the
    earlier rim-speed velocity scale); the noise-floor acceptance and the velocity scale l/t_c
    each remove the stall."""
    m = build_model(load_scene("reversed-torsion"), "63")
    ctrl = m.controller
    b = get_backend(RADAU)(m, min_step=1e-10)
    b.prepare()
    q, v = m.initial_state()
    b._start(q, v, 0.0, ctrl.theta_start)
    b._advance(2e-5, ctrl.theta_start, ctrl.rate)
    assert b.t == 2e-5 and b.stats.steps < 100, b.stats


@pytest.mark.parametrize("name", [RADAU, "scipy-bdf"])
def test_the_smooth_damping_weight_needs_no_newton_patch(name):
    """With ``material.damping_envelope = "step"`` nothing switches at the cutoff (issue 17): the
    solvers run scipy's own Newton test (no noise-floor acceptance) and the 63 lattice leaves
    rest at a tight rtol in a few steps, like the patched literal weight."""
    m = build_model(load_scene("reversed-torsion", overrides=["material.damping_envelope=step"]), "63")
    ctrl = m.controller
    b = get_backend(name)(m, rtol=1e-8, min_step=1e-10)
    b.prepare()
    q, v = m.initial_state()
    b._start(q, v, 0.0, ctrl.theta_start)
    b._advance(2e-5, ctrl.theta_start, ctrl.rate)
    assert b.solver.noise_tolerant is False
    assert b.t == 2e-5 and b.stats.steps < 100, b.stats
    lit = get_backend(name)(build_model(load_scene("reversed-torsion"), "63"), rtol=1e-8)
    lit.prepare()
    lit._start(q, v, 0.0, ctrl.theta_start)
    lit._advance(1e-6, ctrl.theta_start, ctrl.rate)
    assert lit.solver.noise_tolerant is True


def test_dop853_past_its_stability_limit_rejects_overflowing_trial_stages_quietly():
    """DOP853 at rtol 1e-3 on a contact case takes trial steps far past its stability limit:
    some stages overflow (states ~1e200, the force NaN), scipy sees a NaN error norm and rejects
    the step. That is a rejection, not a result: no RuntimeWarning reaches the user, the
    evaluations are counted, every accepted sample is finite — and the energy ledger shows
    what the torque curve hides (the run pumps energy into the stiffest modes)."""
    import warnings

    model = build_model(load_scene("one-way-torsion", overrides=[
        "load.angles_deg=[0.1]", "grips.backlash_deg=0.02", "contact.stiction_velocity_mm_s=100",
        "output.sample_angle_deg=0.01"]), "16")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        b, r = run(model, "scipy-dop853", rtol=1e-3, events=False)
    assert r.ok, r.message
    assert r.statistics["nonfinite_trial_evaluations"] > 0
    assert np.isfinite(r.samples.drop(columns=[COL.mode]).to_numpy(float)).all()
    assert r.energy_residual_rel() > 0.1
