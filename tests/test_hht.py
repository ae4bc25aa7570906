"""The implicit HHT-α back end: its two tangent paths, its order in dt and its error control.

Small models only (lattice 16, a degree of torsion, time-scaled): the file runs in seconds.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from macromol.core.columns import COL
import scipy.linalg as sla

from macromol.backends import get_backend
from macromol.backends import numba_hht
from macromol.backends.layout import AUX
from macromol.core import build_model, load_scene

HHT = get_backend("numba-hht")


def clamped16():
    return build_model(load_scene("clamped-torsion", overrides=["load.angles_deg=[1.0]", "load.time_scale=20"]), "16")


def socket16(time_scale=50):
    """Socket grips: contact, friction and the left rotor (a non-symmetric tangent)."""
    return build_model(load_scene("one-way-torsion", overrides=[
        "load.angles_deg=[1.0]", f"load.time_scale={time_scale}", "load.unload=true", "grips.backlash_deg=0.5"]), "16")


def end_of_mode_2(result):
    s = result.samples
    return float(s[s[COL.mode] == 2][COL.torque].iloc[-1])


def test_dense_and_sparse_tangents_give_the_same_run(monkeypatch):
    m = clamped16()
    dense = HHT(m).run()
    monkeypatch.setattr(numba_hht, "DENSE_LIMIT", 0)  # every model takes the SuperLU path
    sparse = HHT(m).run()
    assert dense.ok and sparse.ok, (dense.message, sparse.message)
    assert dense.statistics["steps"] == sparse.statistics["steps"]
    a, b = dense.samples[COL.torque].to_numpy(), sparse.samples[COL.torque].to_numpy()
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9 * np.abs(a).max())


def test_dense_and_sparse_tangents_agree_in_socket_contact(monkeypatch):
    """With contact and friction the two LUs' round-off moves Newton's last iterate within its
    tolerance, and stick/slip decisions then branch (different step counts): the curves must
    still agree far inside the accuracy of the run."""
    from macromol.core.curves import curve_distance

    m = socket16(time_scale=10)
    dense = HHT(m).run()
    monkeypatch.setattr(numba_hht, "DENSE_LIMIT", 0)
    sparse = HHT(m).run()
    assert dense.ok and sparse.ok, (dense.message, sparse.message)
    assert curve_distance(dense.samples, sparse.samples) < 1e-4


def test_sparse_tangent_solves_the_iteration_matrix_not_its_transpose():
    """CSR arrays read as CSC are Jᵀ: solving with trans='T' must give J x = r."""
    m = socket16()
    b = HHT(m)
    b.prepare()
    q, v = m.initial_state()
    q = q.copy()
    q[: 3 * m.n_free] += 1e-4 * m.lattice.spacing * np.random.default_rng(1).standard_normal(3 * m.n_free)
    th, om, h = m.controller.theta_start + 0.02, 0.1, 1e-4
    K, C = b.ev.jacobian(q, v, th, om)
    J = (np.diag(b.M) - (1 + b.alpha) * (b.beta * h * h * K.toarray() + b.gamma * h * C.toarray()))
    assert np.abs(J - J.T).max() > 1e-6 * np.abs(J).max()  # the test means something
    r = np.random.default_rng(2).standard_normal(m.ndof)
    for limit in (10**6, 0):
        numba_hht.DENSE_LIMIT, saved = limit, numba_hht.DENSE_LIMIT
        try:
            b._factor(q, v, th, om, h)
        finally:
            numba_hht.DENSE_LIMIT = saved
        np.testing.assert_allclose(b.lu(r), sla.solve(J, r), rtol=1e-8, atol=1e-12 * np.abs(sla.solve(J, r)).max())


def test_fixed_step_converges_second_order_in_dt():
    """A smooth motion of the clamped model: free vibration from its lowest mode shape.

    (The torque at the end of mode 2 of the clamped run is no test of the order: the ramp
    response of the damped lattice is integrated exactly by a Newmark method once the
    start-up transient has died out, and what is left there is Newton-tolerance noise,
    ~1e-8 of the torque at every dt. A quarter period of free vibration is dt-limited.)
    """
    m = clamped16()
    K, _ = m.rest_matrices(include_contact=False)
    Kd = K.toarray()
    Kd = -Kd if Kd.diagonal().min() < 0 else Kd
    w2, V = sla.eigh(Kd, np.diag(m.mass_vector))
    shape = V[:, 0] / np.abs(V[:, 0]).max()
    t_end = 0.25 * 2 * math.pi / math.sqrt(w2[0])
    q0, v0 = m.initial_state()

    def torque(dt):
        b = HHT(m, dt=dt)
        b.prepare()
        b._start(q0 + 1e-3 * m.lattice.spacing * shape, v0, 0.0, 0.0)
        b._advance(t_end, 0.0, 0.0)
        assert b.stats.rejected_steps == 0
        return b._measure(0.0, 0.0)[1][AUX["torque"]]

    ref = torque(t_end / 1024)
    errors = [abs(torque(t_end / k) - ref) for k in (16, 32, 64)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert all(abs(p - 2.0) < 0.3 for p in orders), (errors, orders)


def test_adaptive_error_falls_as_tol_falls():
    m = clamped16()
    ref = end_of_mode_2(HHT(m, dt=1.25e-6).run())
    errors = []
    for tol in (1e-2, 1e-3, 1e-4, 1e-5):
        r = HHT(m, tol=tol).run()
        assert r.ok, r.message
        errors.append(abs(end_of_mode_2(r) - ref) / abs(ref))
    assert all(e1 < e0 for e0, e1 in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-2 * errors[0], errors


def test_secant_friction_tangent_gives_the_exact_tangents_curve():
    """The secant is a Newton tangent only: it changes the iterates, not the solution."""
    from macromol.core.curves import curve_distance

    m = socket16(time_scale=10)
    # tol 1e-5: the case starts in contact (issue 16), and at the default tol the two runs'
    # different step sequences differ by their own integration error through the start-up
    # transient (3.2e-4); at 1e-5 that error is 1.8e-6, so what is left is the tangent's effect
    secant = HHT(m, tol=1e-5).run()
    exact = HHT(m, tol=1e-5, friction_tangent="exact").run()
    assert secant.ok and exact.ok, (secant.message, exact.message)
    assert secant.samples[COL.D_friction].iloc[-1] > 0  # friction did work: the case means something
    assert curve_distance(secant.samples, exact.samples) < 1e-4


@pytest.mark.slow  # the exact tangent takes ~10 s here: that is the point of the test
def test_secant_friction_tangent_keeps_the_step_through_fast_sliding():
    """At 50× the rate the grips slide; the exact (zero) slope along the slip made Newton
    cycle across the stick zone and the adaptive step collapse."""
    m = socket16(time_scale=50)
    secant = HHT(m).run()
    exact = HHT(m, friction_tangent="exact").run(max_wall_s=120)
    assert secant.ok, secant.message
    assert secant.statistics["steps"] < 0.3 * exact.statistics["steps"], (secant.statistics, exact.statistics)
