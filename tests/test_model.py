"""Model assembly and the reference right-hand side (core/model.py), and the energy ledger
(core/energy.py): equilibrium at rest, momentum conservation, analytic Jacobian, power balance,
counts, explicit stability limit, grip layout, and the ledger's O(h²) residual.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings, strategies as st
from scipy.spatial.distance import pdist

from macromol.core import EnergyLedger, build_model, load_scene
from macromol.core.contact import contact_forces
from macromol.core.model import DISSIPATION_TERMS, ENERGY_TERMS

EPS = np.finfo(float).eps
DEG = np.pi / 180


@lru_cache(maxsize=None)
def model(scene: str, lattice: str = "16", overrides: tuple = ()):
    return build_model(load_scene(scene, overrides=list(overrides)), lattice)


def rotate_x(p, angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([p[:, 0], c * p[:, 1] - s * p[:, 2], s * p[:, 1] + c * p[:, 2]], axis=1)


def contact_details(m, q, v, theta_R, omega_R):
    """The per-candidate contact quantities of a state (penetration, slip speed, raw normal force)."""
    pos = m.positions(q, theta_R)
    vel = m.velocities(v, theta_R, omega_R)
    cp, grip = m.contacts.particle, m.contacts.grip
    th = np.where(grip == 0, m.left_angle(q), theta_R)
    om = np.where(grip == 0, v[m.rotor_dof] if m.rotor is not None else 0.0, omega_R)
    out = contact_forces(pos[cp], vel[cp], th, om, m.contacts.local_normal, m.contacts.offset, m.contact)
    c, s_ = np.cos(th), np.sin(th)
    ln = m.contacts.local_normal
    e = np.stack([ln[:, 0], c * ln[:, 1] - s_ * ln[:, 2], s_ * ln[:, 1] + c * ln[:, 2]], axis=1)
    p = pos[cp]
    g = np.stack([np.zeros(len(p)), -p[:, 2], p[:, 1]], axis=1)
    vrel = vel[cp] - om[:, None] * g
    vn = np.einsum("ij,ij->i", e, vrel)
    slip = np.linalg.norm(vrel - vn[:, None] * e, axis=1)
    pc = m.contact
    delta = out["penetration"]
    pen = np.maximum(delta, 0)
    ceff = np.where(pen >= pc.damping_depth, pc.damping,
                    pc.damping * (pen / pc.damping_depth) ** 2 * (3 - 2 * pen / pc.damping_depth))
    raw = pc.stiffness * pen**pc.exponent + ceff * vn
    return dict(delta=delta, slip=slip, raw=raw, grip=grip, vn=vn)


def twisted_state(m, seed, vscale=1.0):
    """Particles twisted a little about x, plus random jitter and velocities. Socket scenes: the
    right grip at backlash + 1°, the left rotor at -(backlash + 0.5°), so both grips bite."""
    rng = np.random.default_rng(seed)
    q, v = m.initial_state()
    n3 = 3 * m.n_free
    rest = m.lattice.positions[m.free]
    if m.rotor is not None:
        theta_R = m.backlash + 1.0 * DEG
        twist = 0.2 * DEG
        q[-1] = -(m.backlash + 0.5 * DEG)
    else:
        theta_R = 2.0 * DEG
        twist = theta_R
    pos = rotate_x(rest, twist * rest[:, 0] / m.lattice.length)
    pos += rng.normal(size=pos.shape) * 1e-6
    # particles that cannot touch a grip get a 1 % of l jitter: their pairs then carry forces
    # F ~ k·0.01 l, so that the geometric stiffness F (I - u uᵀ)/x is ~1 % of the Jacobian
    # (a 1e-3 error in it shows at 1e-5, above the 1e-6 tolerance)
    inner = ~np.isin(m.free, m.contacts.particle)
    pos[inner] += rng.normal(size=pos[inner].shape) * 1e-2 * m.lattice.spacing
    q[:n3] = pos.ravel()
    v[:n3] = rng.normal(size=n3) * 3e-3 * vscale
    if m.rotor is not None:
        v[-1] = rng.normal() * 1e-2 * vscale
    # glued: a brisk drive, so that the driven power (≈ 160 W) stands well above the rounding
    # of the stored energy (eps·|U_pair|, |U_pair| ≈ 4e4 J) in the power-balance check
    omega_R = (0.05 if m.rotor is not None else 1.0) * (1 if seed % 2 else -1)
    return q, v, theta_R, omega_R


def good_twisted_state(m, first_seed=0, vscale=1.0):
    """The first seed whose contact state keeps clear of the law's C¹ kinks (so that central
    differences converge), with active contacts on both grips."""
    for seed in range(first_seed, first_seed + 200):
        q, v, thR, omR = twisted_state(m, seed, vscale)
        if m.rotor is None:
            return q, v, thR, omR
        c = contact_details(m, q, v, thR, omR)
        on = c["delta"] > 0
        d, vs = m.contact.damping_depth, m.contact.stiction_velocity
        if not (np.any(on & (c["grip"] == 0)) and np.any(on & (c["grip"] == 1))):
            continue
        if np.any(on & (np.abs(c["delta"] - d) < 0.05 * d)) or np.any(on & (np.abs(c["slip"] - vs) < 0.05 * vs)):
            continue
        if np.any(on & (c["raw"] <= 0)) or np.any(np.abs(c["delta"]) < 0.05 * d):
            continue
        return q, v, thR, omR
    raise AssertionError("no twisted state clear of the contact kinks")  # pragma: no cover


# ------------------------------------------------------------------ equilibrium at rest
@pytest.mark.parametrize("R", [2, 3], ids=["R2", "R3"])
@pytest.mark.parametrize("lattice", ["16", "63", "160"])
@pytest.mark.parametrize("scene", ["reversed-torsion", "clamped-torsion"], ids=["socket", "glued"])
def test_undeformed_lattice_is_in_equilibrium(scene, lattice, R):
    m = model(scene, lattice, (f"material.range={R}",))
    q, v = m.initial_state()
    ev = m.evaluate(q, v, m.controller.theta_start, 0.0)
    # every rest distance is a root of eq. (1): each pair force is eps-level, so is their sum
    assert np.max(np.abs(ev.force[: 3 * m.n_free])) <= 1e-13 * m.law.force_scale
    assert ev.contact_torque == (0.0, 0.0) or scene == "clamped-torsion"
    assert ev.energy["contact"] == 0.0
    if m.rotor is not None:
        assert ev.force[m.rotor_dof] == 0.0


# ------------------------------------------------------------------ momentum conservation
@settings(max_examples=10)
@given(st.integers(0, 2**32 - 1))
def test_internal_forces_conserve_linear_and_angular_momentum(seed):
    m = model("reversed-torsion", "16")
    rng = np.random.default_rng(seed)
    q, v = m.initial_state()
    n3 = 3 * m.n_free
    l = m.lattice.spacing
    q[:n3] += rng.uniform(-1e-3, 1e-3, n3) * l  # 0.01 mm ≪ the 0.25 mm socket clearance
    v[:n3] = rng.normal(size=n3) * 0.1
    ev = m.evaluate(q, v, 0.0, 0.0)
    assert ev.contact_torque == (0.0, 0.0)  # no contact: only pair forces act
    assert ev.energy["contact"] == 0.0
    f = ev.force[:n3].reshape(-1, 3)
    pos = ev.positions[m.free]
    scale = np.sum(np.linalg.norm(f, axis=1))
    assert scale > 1e-6 * m.law.force_scale  # the displacements really load the pairs
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-13 * scale)
    moment = np.cross(pos, f).sum(axis=0)
    mscale = np.sum(np.linalg.norm(pos, axis=1) * np.linalg.norm(f, axis=1))
    np.testing.assert_allclose(moment, 0.0, atol=1e-13 * mscale)
    assert ev.force[m.rotor_dof] == 0.0


# ------------------------------------------------------------------ analytic Jacobian
def fd_jacobian(m, q, v, thR, omR, wrt, steps):
    n = m.ndof
    J = np.zeros((n, n))
    floor = np.zeros(n)
    base = m.evaluate(q, v, thR, omR).force
    for j in range(n):
        xp, xm = (q.copy(), q.copy()) if wrt == "q" else (v.copy(), v.copy())
        xp[j] += steps[j]
        xm[j] -= steps[j]
        dx = xp[j] - xm[j]
        fp = m.evaluate(xp, v, thR, omR).force if wrt == "q" else m.evaluate(q, xp, thR, omR).force
        fm = m.evaluate(xm, v, thR, omR).force if wrt == "q" else m.evaluate(q, xm, thR, omR).force
        J[:, j] = (fp - fm) / dx
        floor[j] = 32 * EPS / abs(dx)
    return J, np.abs(base)[:, None] * floor[None, :]


def assert_blocks_close(m, exact, approx, floor, what):
    """Blockwise (particles / rotor rows and columns) max-norm relative error ≤ 1e-6."""
    n3 = 3 * m.n_free
    parts = [slice(0, n3)] + ([slice(n3, n3 + 1)] if m.rotor is not None else [])
    for rs in parts:
        for cs in parts:
            E, A = exact[rs, cs], approx[rs, cs]
            scale = max(np.max(np.abs(E)), np.max(np.abs(A)))
            err = np.abs(E - A)
            rowfloor = np.max(np.abs(floor[rs, cs])) if floor is not None else 0.0
            assert np.max(err) <= 1e-6 * scale + rowfloor + 1e-300, (what, rs, cs, np.max(err), scale)


@pytest.mark.parametrize("scene", ["reversed-torsion", "clamped-torsion"], ids=["socket", "glued"])
def test_analytic_jacobian_matches_finite_differences(scene):
    m = model(scene, "16")
    q, v, thR, omR = good_twisted_state(m)
    ev = m.evaluate(q, v, thR, omR, jacobian=True)
    n3 = 3 * m.n_free
    if m.rotor is not None:
        assert ev.contact_torque[0] != 0.0 and ev.contact_torque[1] != 0.0  # both grips bite
        c = contact_details(m, q, v, thR, omR)
        dmin = np.min(c["delta"][c["delta"] > 0])
        kink = np.min(np.abs(c["delta"][c["delta"] > 0] - m.contact.damping_depth))
        slip = c["slip"][c["delta"] > 0]
        vs = m.contact.stiction_velocity
        hq = 1e-4 * min(dmin, kink)
        hv = 1e-4 * min(vs, np.min(np.abs(slip - vs)), np.min(slip))
    else:
        # no contact: the pair law is smooth on the scale l and exactly linear in v
        hq, hv = 1e-6 * m.lattice.spacing, 1e-3
    r = m.lattice.width / np.sqrt(2)  # corner radius: angle steps move corners by hq
    sq = np.full(m.ndof, hq)
    sv = np.full(m.ndof, hv)
    if m.rotor is not None:
        sq[-1], sv[-1] = hq / r, hv / r
    K_fd, fK = fd_jacobian(m, q, v, thR, omR, "q", sq)
    C_fd, fC = fd_jacobian(m, q, v, thR, omR, "v", sv)
    assert ev.stiffness.shape == (m.ndof, m.ndof) and ev.damping.shape == (m.ndof, m.ndof)
    assert_blocks_close(m, ev.stiffness.toarray(), K_fd, fK, "stiffness")
    assert_blocks_close(m, ev.damping.toarray(), C_fd, fC, "damping")
    assert n3 == ev.stiffness.shape[0] - (1 if m.rotor is not None else 0)


# ------------------------------------------------------------------ power balance
def stored_energy(ev):
    return sum(ev.energy[k] for k in ENERGY_TERMS)  # kinetic, pair, contact, spring, gravity


POWER_CASES = {
    # friction dominates the dissipation here
    "socket": ("reversed-torsion", (), 1.0),
    # without friction and with 30× the velocities, pair, contact and grip damping each take
    # a visible share of the budget, so an error in any rate shows well above the tolerance
    "socket-frictionless-fast": ("reversed-torsion", ("contact.friction=0",), 30.0),
    "glued": ("clamped-torsion", (), 1.0),
    "glued-fast": ("clamped-torsion", (), 30.0),
}


@pytest.mark.parametrize("case", list(POWER_CASES))
def test_power_balance_at_one_instant(case):
    scene, overrides, vscale = POWER_CASES[case]
    m = model(scene, "16", overrides)
    q, v, thR, omR = good_twisted_state(m, vscale=vscale)
    ev = m.evaluate(q, v, thR, omR)
    a = ev.acceleration
    if m.rotor is not None:
        assert ev.energy["contact"] > 0 and ev.contact_torque[0] != 0 and ev.contact_torque[1] != 0
        c = contact_details(m, q, v, thR, omR)
        length = np.min(c["delta"][c["delta"] > 0])  # the shortest length scale of the law here
    else:
        # pairs at 2l at rest cross the cutoff under the twist, where U is only C³: keep the
        # motion small against l too
        length = 1e-3 * m.lattice.spacing
    vmax = np.max(np.abs(v[: 3 * m.n_free]))
    # The stored energy is quadratic in v (central differences exact), so only the motion h v
    # must be small against the law's length scale; Richardson removes the O(h²) term.
    # With h|v| = 1e-2 of it, the rounding eps |U_pair| / h stays ≤ 1e-7 of the power budget
    # (|U_pair| ≈ 4e4 J at rest); measured errors 1e-10 .. 6e-7.
    h = 1e-2 * length / vmax

    def E(hh):
        return stored_energy(m.evaluate(q + hh * v, v + hh * a, thR + hh * omR, omR))

    d1 = (E(h) - E(-h)) / (2 * h)
    d2 = (E(h / 2) - E(-h / 2)) / h
    dEdt = (4 * d2 - d1) / 3
    diss = sum(ev.rates[k] for k in DISSIPATION_TERMS)
    expected = ev.rates["driven_power"] - diss
    scale = abs(ev.rates["driven_power"]) + diss
    assert diss > 0 and abs(ev.rates["driven_power"]) > 0
    assert all(ev.rates[k] >= 0 for k in DISSIPATION_TERMS)
    assert abs(dEdt - expected) <= 1e-5 * scale, (dEdt, expected, ev.rates)


# ------------------------------------------------------------------ counts and layout
@pytest.mark.parametrize("lattice,count", [("16", 72), ("63", 434), ("160", 1320)])
def test_pairs_closer_than_2l_at_rest(lattice, count):
    m = model("reversed-torsion", lattice)
    assert m.interacting_pairs_at_rest() == count
    d = pdist(m.lattice.positions)
    assert int(np.sum(d < 2 * m.lattice.spacing * (1 - 1e-9))) == count
    # the candidate list holds every pair closer than cutoff + skin
    assert len(m.pairs) == int(np.sum(d < m.law.cutoff + m.skin))


def test_critical_time_step_equals_dense_eigen_solve():
    m = model("reversed-torsion", "16")
    K, _ = m.rest_matrices()
    M = m.mass_vector
    lam = scipy.linalg.eigh(K.toarray(), np.diag(M), eigvals_only=True)
    dt = 2.0 / np.sqrt(lam.max())
    got = m.critical_time_step()
    assert got["critical_dt"] == pytest.approx(dt, rel=1e-10)
    assert got["omega_max"] == pytest.approx(np.sqrt(lam.max()), rel=1e-10)
    assert got["critical_dt_damped"] <= got["critical_dt"]


@pytest.mark.parametrize("scene,lattice,extra", [
    ("reversed-torsion", "16", ()), ("clamped-torsion", "63", ()), ("reversed-torsion-stick", "63", ()),
    ("reversed-torsion-plastic", "63", ()), ("reversed-torsion", "63", ("material.damping_envelope=step",))])
def test_the_pair_operator_applies_the_assembled_pair_blocks(scene, lattice, extra):
    """``evaluate(pair_jacobian=False)``: the Jacobian without the pair blocks plus
    :class:`PairOperator` applied to a vector equals the assembled Jacobian times it, at a
    deformed, moving state (the velocity term of the blocks included) and at rest
    (``rest_operators`` against ``rest_matrices``)."""
    m = build_model(load_scene(scene, overrides=list(extra)), lattice)
    rng = np.random.default_rng(5)
    q, v = m.initial_state()
    l = m.lattice.spacing
    n3 = 3 * m.n_free
    q[:n3] += 0.01 * l * rng.standard_normal(n3)
    v[:n3] += 0.1 * rng.standard_normal(n3)
    theta = m.controller.theta_start + 0.001
    full = m.evaluate(q, v, theta, 0.2, jacobian=True)
    part = m.evaluate(q, v, theta, 0.2, jacobian=True, pair_jacobian=False)
    assert part.pair_terms is not None and part.pair_terms.fw is not None
    K_rest, C_rest = m.rest_matrices()
    K_op, C_op = m.rest_operators()
    for _ in range(3):
        y = rng.standard_normal(m.ndof)
        K_y, C_y = -(full.stiffness @ y), -(full.damping @ y)
        np.testing.assert_allclose(-(part.stiffness @ y) + part.pair_terms.stiffness(y), K_y, rtol=0, atol=1e-13 * np.max(np.abs(K_y)))
        np.testing.assert_allclose(-(part.damping @ y) + part.pair_terms.damping(y), C_y, rtol=0, atol=1e-13 * np.max(np.abs(C_y)))
        np.testing.assert_allclose(K_op @ y, K_rest @ y, rtol=0, atol=1e-13 * np.max(np.abs(K_rest @ y)))
        np.testing.assert_allclose(C_op @ y, C_rest @ y, rtol=0, atol=1e-13 * np.max(np.abs(C_rest @ y)))


def test_critical_time_step_of_a_large_model_is_the_assembled_eigenvalue():
    """Lanczos on the matrix-free operator (``rest_operators``; the path above 50 000
    particles): the same ω_max and ζ as ARPACK on the assembled M^-1/2 K M^-1/2."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigsh

    m = model("reversed-torsion", "19x7x7")
    assert m.ndof > 2500
    got = m.critical_time_step(matrix_free=True)
    K, C = m.rest_matrices()
    s = sp.diags(1.0 / np.sqrt(m.mass_vector))
    lam, vec = eigsh(s @ K @ s, k=1, which="LA")
    omega = np.sqrt(lam[0])
    x = vec[:, 0]
    assert got["omega_max"] == pytest.approx(omega, rel=1e-10)
    assert got["zeta_max"] == pytest.approx(x @ (s @ C @ s @ x) / (2 * omega), rel=1e-6)


@pytest.mark.parametrize("scene,lattice,extra", [
    ("clamped-torsion", "63", ()), ("reversed-torsion", "16", ()), ("reversed-torsion-stick", "63", ()),
    ("reversed-torsion-plastic", "63", ()), ("reversed-torsion", "63", ("material.damping_envelope=step",))])
def test_gershgorin_rows_of_the_pair_operator_equal_the_assembled_matrices(scene, lattice, extra):
    """``Model.stability_bounds`` (pairs never assembled) gives the row sums of |S K S| and
    |S C S| of the assembled rest matrices, and they bound the spectra: max R ≥ λ_max, and
    every mode's (ω², c) lies under the rows' (the combination α K + β C at three weights)."""
    import scipy.sparse as sp

    m = build_model(load_scene(scene, overrides=list(extra)), lattice)
    r_k, r_c = m.stability_bounds()
    K, C = m.rest_matrices()
    S = sp.diags(1.0 / np.sqrt(m.mass_vector))
    Kt, Ct = (S @ K @ S).toarray(), (S @ C @ S).toarray()
    np.testing.assert_allclose(r_k, np.abs(Kt).sum(axis=1), rtol=1e-12, atol=1e-12 * r_k.max())
    np.testing.assert_allclose(r_c, np.abs(Ct).sum(axis=1), rtol=1e-12, atol=1e-12 * r_c.max())
    lam_k = np.linalg.eigvalsh(Kt).max()
    assert lam_k <= r_k.max() <= 1.2 * lam_k  # a bound, and a useful one (1.01–1.15× measured)
    for alpha, beta in ((1.0, 0.0), (0.0, 1.0), (1.0, 1e7)):
        assert np.linalg.eigvalsh(alpha * Kt + beta * Ct).max() <= (alpha * r_k + beta * r_c).max() * (1 + 1e-12)


@pytest.mark.parametrize("scene,lattice", [("clamped-torsion", "63"), ("reversed-torsion", "160"), ("reversed-torsion-stick", "63")])
def test_the_bound_step_is_stable_wherever_the_eigenvalue_step_is(scene, lattice):
    """``method="bound"``: a step no larger than the eigenvalue's, undamped and damped (the
    dense path's damped limit is the smallest over all modes), and not needlessly small."""
    m = model(scene, lattice)
    exact = m.critical_time_step(method="eigen")
    bound = m.critical_time_step(method="bound")
    assert exact["method"] == "dense" and bound["method"] == "gershgorin"
    assert 0.85 * exact["critical_dt"] <= bound["critical_dt"] <= exact["critical_dt"]
    assert 0.5 * exact["critical_dt_damped"] <= bound["critical_dt_damped"] <= exact["critical_dt_damped"]


def test_explicit_schemes_stable_sets_are_convex_so_the_rows_bound_holds():
    """The bound path's damped limit takes the smallest over the Gershgorin rows, which is safe
    for a scheme whose stable (ω², c) set at a fixed step is convex: for the explicit back end's
    schemes (Ω_s(ζ) of each ρ_b and damping velocity) its boundary (Ω_s², 2ζΩ_s) is a straight
    line — h²ω²/4 + h c/2 ≤ 1 (lagged) and h²ω²/4 + h c ≤ 1 (extrapolated) at ρ_b = 1."""
    from macromol.backends.numba_explicit import damped_stability_limit

    z = np.concatenate([[0.0], np.geomspace(1e-3, 5.0, 12)])
    for rho in (0.5, 0.8, 1.0):
        for extrapolate in (True, False):
            omega = np.array([damped_stability_limit(rho, zz, extrapolate) for zz in z])
            X, Y = omega**2, 2 * z * omega
            slope = np.diff(X) / np.diff(Y)
            assert np.all(np.diff(Y) > 0) and np.all(slope < 0)
            # straight to the limit finder's resolution (ρ_b = 1: ~1e-3)
            np.testing.assert_allclose(slope, slope.mean(), rtol=2e-3)


def test_auto_takes_the_bound_above_its_threshold(monkeypatch):
    import macromol.core.model as model_module

    m = model("reversed-torsion", "63")
    assert m.critical_time_step()["method"] == "dense"
    monkeypatch.setattr(model_module, "STABILITY_BOUND_ABOVE", m.lattice.n - 1)
    assert m.critical_time_step()["method"] == "gershgorin"
    with pytest.raises(ValueError, match="method = 'gersh' is not known; allowed: 'auto', 'eigen', 'bound'"):
        m.critical_time_step(method="gersh")


@pytest.mark.parametrize("lattice", ["16", "63", "160"])
def test_critical_time_step_range(lattice):
    dt = model("reversed-torsion", lattice).critical_time_step()["critical_dt"]
    assert 1e-7 < dt < 1e-6


def test_glued_scene_has_no_contacts_and_no_rotor():
    m = model("clamped-torsion", "16")
    assert len(m.contacts.particle) == 0
    assert m.rotor is None and m.rotor_dof is None
    assert m.ndof == 3 * m.n_free
    np.testing.assert_array_equal(np.sort(m.glued_left), m.lattice.layer(0))
    np.testing.assert_array_equal(np.sort(m.glued_right), m.lattice.layer(3))


def test_socket_contact_candidates_are_the_end_particles():
    m = model("reversed-torsion", "16")
    c = m.contacts
    assert c.count(0) == 4 and c.count(1) == 4
    np.testing.assert_array_equal(np.unique(c.particle[c.grip == 0]), m.lattice.layer(0))
    np.testing.assert_array_equal(np.unique(c.particle[c.grip == 1]), m.lattice.layer(3))
    # each end particle can reach every face of its socket (issue 16: not only those it
    # faces at rest); at rest it faces two side faces and the bottom
    for pid in np.unique(c.particle):
        faces = sorted(c.face[c.particle == pid])
        assert faces == sorted(["+y", "-y", "+z", "-z", "bottom", "clamp"])
        assert sorted(c.face[(c.particle == pid) & c.facing]) in (["+y", "+z", "bottom"], ["+y", "-z", "bottom"],
                                                                   ["+z", "-y", "bottom"], ["-y", "-z", "bottom"])
    assert m.rotor is not None and m.ndof == 3 * m.lattice.n + 1


@pytest.mark.parametrize("lattice,depth", [("160", 1), ("160", 2), ("63", 2)])
def test_every_held_particle_is_a_candidate_of_every_side_face(lattice, depth):
    """Inner particles of the held layers too: a rearranged layer can bring any of them to a face."""
    m = model("reversed-torsion", lattice, (f"grips.depth_layers={depth}",))
    c, lat = m.contacts, m.lattice
    nx = lat.shape[0]
    for grip, layers in ((0, range(depth)), (1, range(nx - depth, nx))):
        held = np.concatenate([lat.layer(i) for i in layers])
        for face in ("+y", "-y", "+z", "-z", "bottom"):
            rows = (c.grip == grip) & (c.face == face)
            np.testing.assert_array_equal(np.sort(c.particle[rows]), np.sort(held))
        end = lat.layer(0 if grip == 0 else nx - 1)
        np.testing.assert_array_equal(np.sort(c.particle[(c.grip == grip) & (c.face == "clamp")]), np.sort(end))
        # at rest only the end layer faces the bottom
        np.testing.assert_array_equal(np.sort(c.particle[(c.grip == grip) & (c.face == "bottom") & c.facing]), np.sort(end))


def test_end_layer_is_held_axially_with_the_free_play_each_way():
    """The bottom stops the end layer going out, the clamp stops it being pulled in (issue
    16: the end layer lifted off the bottom at large twist); between them it moves freely by
    ±axial_gap. Measured on the contact energy, which only the grips store."""
    m = model("reversed-torsion", "16")
    q0, v0 = m.initial_state()
    gap = m.contacts.offset[m.contacts.face == "clamp"][0] - m.contact.radius
    assert gap > 0
    lat = m.lattice
    for grip, layer, inward in ((0, lat.layer(0), 1.0), (1, lat.layer(3), -1.0)):
        for factor, stored in ((0.5, False), (-0.5, False), (2.0, True), (-2.0, True)):
            q = q0.copy()
            q[3 * layer] += inward * factor * gap  # factor > 0: pulled into the bar
            ev = m.evaluate(q, v0, 0.0, 0.0)
            assert (ev.energy["contact"] > 0.0) == stored, (grip, factor)
            if stored:
                # pushed back into the free play: the grip's axial force on the layer opposes the shift
                c = m.contacts
                pos = m.positions(q, 0.0)
                ct = contact_forces(pos[c.particle], np.zeros((len(c.particle), 3)), np.zeros(len(c.particle)),
                                    np.zeros(len(c.particle)), c.local_normal, c.offset, m.contact)
                Fx = ct["force"][np.isin(c.particle, layer), 0].sum()
                assert np.sign(Fx) == -np.sign(inward * factor), (grip, factor, Fx)



# ------------------------------------------------------------------ energy ledger
class ForcedOscillator:
    """m x'' + c x' + k x = F0 cos(Ω t), exact solution; x(0) = x0, x'(0) = v0."""

    def __init__(self, m=1.0, k=(2 * np.pi) ** 2, c=0.4, F0=1.5, W=3.0, x0=0.2, v0=-0.3):
        self.m, self.k, self.c, self.F0, self.W = m, k, c, F0, W
        # steady state X cos(Ωt) + Y sin(Ωt)
        A = np.array([[k - m * W**2, c * W], [-c * W, k - m * W**2]])
        self.X, self.Y = np.linalg.solve(A, [F0, 0.0])
        self.wn = np.sqrt(k / m)
        self.z = c / (2 * np.sqrt(k * m))
        self.wd = self.wn * np.sqrt(1 - self.z**2)
        self.a = x0 - self.X
        self.b = (v0 - self.Y * W + self.z * self.wn * self.a) / self.wd

    def x(self, t):
        s = self.z * self.wn
        return (np.exp(-s * t) * (self.a * np.cos(self.wd * t) + self.b * np.sin(self.wd * t))
                + self.X * np.cos(self.W * t) + self.Y * np.sin(self.W * t))

    def v(self, t):
        s, wd = self.z * self.wn, self.wd
        ex = np.exp(-s * t)
        return (ex * ((-s * self.a + wd * self.b) * np.cos(wd * t) + (-s * self.b - wd * self.a) * np.sin(wd * t))
                + self.W * (-self.X * np.sin(self.W * t) + self.Y * np.cos(self.W * t)))

    def force(self, t):
        return self.F0 * np.cos(self.W * t)

    def acc(self, t):
        return (self.force(t) - self.c * self.v(t) - self.k * self.x(t)) / self.m

    def report(self, t):
        x, v = self.x(t), self.v(t)
        energy = {k: 0.0 for k in ENERGY_TERMS}
        energy["kinetic"] = 0.5 * self.m * v * v
        energy["spring"] = 0.5 * self.k * x * x
        rates = {"driven_power": self.force(t) * v, **{k: 0.0 for k in DISSIPATION_TERMS}}
        rates["grip"] = self.c * v * v
        return energy, rates

    def g_prime(self, t):
        """d/dt (driven power - dissipation rate)."""
        v, a = self.v(t), self.acc(t)
        dF = -self.F0 * self.W * np.sin(self.W * t)
        return dF * v + self.force(t) * a - 2 * self.c * v * a


def ledger_residual(osc, T, n):
    led = EnergyLedger()
    for t in np.linspace(0.0, T, n + 1):
        e, r = osc.report(t)
        led.add(float(t), e, r)
    return led.row()


def test_oscillator_solution_is_exact():
    osc = ForcedOscillator()
    t = np.linspace(0, 2, 11)
    h = 1e-5
    np.testing.assert_allclose((osc.x(t + h) - osc.x(t - h)) / (2 * h), osc.v(t), rtol=0, atol=1e-8)
    np.testing.assert_allclose((osc.v(t + h) - osc.v(t - h)) / (2 * h), osc.acc(t), rtol=0, atol=1e-6)
    assert osc.x(0.0) == pytest.approx(0.2, abs=1e-14) and osc.v(0.0) == pytest.approx(-0.3, abs=1e-14)


def test_energy_ledger_residual_is_second_order_in_sampling_step():
    osc = ForcedOscillator()
    T = 2.0
    ns = [100, 200, 400, 800]
    res = [ledger_residual(osc, T, n)["residual"] for n in ns]
    W = ledger_residual(osc, T, 800)["W_driven"]
    assert abs(W) > 0.1
    orders = [np.log2(res[i] / res[i + 1]) for i in range(len(ns) - 1)]
    assert all(1.97 < o < 2.03 for o in orders), orders
    # trapezoidal rule: residual = (h²/12)(g'(T) - g'(0)) + O(h⁴), g = driven power - dissipation
    for n, r in zip(ns[1:], res[1:]):
        h = T / n
        lead = h**2 / 12 * (osc.g_prime(T) - osc.g_prime(0.0))
        assert r == pytest.approx(lead, rel=2e-3), (n, r, lead)
    row = ledger_residual(osc, T, 800)
    # the stored energies are state functions: the ledger's terms are the exact ones
    e_end, _ = osc.report(T)
    assert row["KE"] == pytest.approx(e_end["kinetic"], rel=1e-14)
    assert row["U_spring"] == pytest.approx(e_end["spring"], rel=1e-14)
