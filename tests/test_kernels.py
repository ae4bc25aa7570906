"""The compiled kernels (backends/kernels.py) against the pure-numpy reference Model.evaluate.

Everything is compared to round-off: forces relative to the force scale A0 l², torques,
energies and rates relative to their own size (or to a physical floor where the reference
value is zero by construction). Models are module-scoped: numba compiles (or loads from its
cache) once per session.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numba import njit
from scipy.spatial import cKDTree

from macromol.core import build_model, load_scene
from macromol.core.contact import contact_forces, face_normals
from macromol.core.lattice import build_lattice
from macromol.backends import kernels as K
from macromol.benchmarks.kernel_speed import ns_per_pair_entry

RTOL = 1e-12
DEG = math.pi / 180.0


# ---- models and states ----------------------------------------------------------------------
def _model(scene, size, *overrides):
    return build_model(load_scene(scene, list(overrides)), size)


@pytest.fixture(scope="module")
def models():
    return {
        "sock16": _model("reversed-torsion", "16", "environment.gravity_m_s2=9.81"),
        "sock63": _model("reversed-torsion", "63"),
        "sock63_p2_R3": _model("reversed-torsion", "63", "material.p=2", "material.range=3"),
        "clamp16": _model("clamped-torsion", "16", "environment.gravity_m_s2=9.81"),
        "clamp63": _model("clamped-torsion", "63"),
        # the staircase law (core.forcelaw.StaircaseLaw): bonds in random teeth of every basin
        "stair16": _model("clamped-torsion", "16", "material.law=staircase"),
        "stair63_R3": _model("reversed-torsion", "63", "material.law=staircase", "material.range=3"),
        # the smooth damping weight (issue 17): f·S(ξ); a soft, strongly damped law so that the
        # damping's position-dependence (dc/dx ẋ) is a visible share of the stiffness
        "sock16_step": _model("reversed-torsion", "16", "material.damping_envelope=step"),
        "clamp16_step": _model("clamped-torsion", "16", "material.damping_envelope=step", "material.A0_GPa=0.01",
                               "material.eta0_Pa_s=1e6"),
        "clamp16_literal": _model("clamped-torsion", "16", "material.A0_GPa=0.01", "material.eta0_Pa_s=1e6"),
    }


@pytest.fixture(scope="module")
def compiled(models):
    return {name: K.CompiledModel(m) for name, m in models.items()}


def _twist(model, positions, angle_of_x):
    """Rotate each particle about the x axis by angle_of_x(x)."""
    p = positions.copy()
    a = angle_of_x(p[:, 0])
    c, s = np.cos(a), np.sin(a)
    y, z = p[:, 1].copy(), p[:, 2].copy()
    p[:, 1] = c * y - s * z
    p[:, 2] = s * y + c * z
    return p


def _q_from_positions(model, pos, theta_L=0.0):
    q = pos[model.free].ravel().copy()
    if model.rotor is not None:
        q = np.append(q, theta_L)
    return q


def contact_state(model, seed=0):
    """Both grips biting: right grip turned backlash + 1°, left rotor at -(backlash + 0.5°),
    the bar only slightly twisted (0.2° end to end), shifted axially into the left bottom face
    by 0.3 of the full-damping depth, random velocities around the stiction velocity, and one
    left-bottom particle leaving so fast that the IMPACT force is clipped to zero."""
    rng = np.random.default_rng(seed)
    lat = model.lattice
    L, l = lat.length, lat.spacing
    pos = _twist(model, lat.positions, lambda x: 0.2 * DEG * x / L)
    pos += 1e-4 * l * rng.standard_normal(pos.shape)
    bottom_left = (model.contacts.grip == 0) & (model.contacts.local_normal[:, 0] < -0.5)
    gap = model.contacts.offset[bottom_left][0] - model.contact.radius
    pos[:, 0] -= gap + 0.3 * model.contact.damping_depth
    theta_R = model.backlash + 1.0 * DEG
    theta_L = -(model.backlash + 0.5 * DEG)
    q = _q_from_positions(model, pos, theta_L)
    v = model.contact.stiction_velocity * rng.standard_normal(len(q))
    v[-1] = -0.02  # ω_L
    # the first left-bottom candidate leaves its face at 100 m/s: raw IMPACT force < 0 → Fn = 0
    fast = model.contacts.particle[bottom_left][0]
    v[3 * model.slot[fast]] = 100.0
    return q, v, theta_R, 0.05


def clamped_state(model, theta_R=2.0 * DEG, seed=1):
    rng = np.random.default_rng(seed)
    lat = model.lattice
    pos = _twist(model, lat.positions, lambda x: theta_R * x / lat.length)
    pos += 1e-3 * lat.spacing * rng.standard_normal(pos.shape)
    q = _q_from_positions(model, pos)
    v = 1e-3 * rng.standard_normal(len(q))
    return q, v, theta_R, 0.1


def rest_state(model):
    q, v = model.initial_state()
    return q, v, float(model.controller.theta_start), 0.0


# ---- comparison -------------------------------------------------------------------------------
def _dict_aux(d):
    """The aux layout of a compiled evaluate() dict (so its keys are checked one by one)."""
    aux = np.zeros(K.N_AUX)
    aux[K.AUX_TORQUE], aux[K.AUX_DRIVE_TORQUE] = d["torque"], d["drive_torque"]
    aux[K.AUX_CONTACT_TORQUE_LEFT], aux[K.AUX_CONTACT_TORQUE_RIGHT] = d["contact_torque"]
    e, r = d["energy"], d["rates"]
    aux[K.AUX_U_PAIR], aux[K.AUX_U_CONTACT], aux[K.AUX_U_SPRING] = e["pair"], e["contact"], e["spring"]
    aux[K.AUX_U_GRAVITY], aux[K.AUX_KE] = e["gravity"], e["kinetic"]
    aux[K.AUX_DRIVEN_POWER], aux[K.AUX_D_PAIR], aux[K.AUX_D_CONTACT] = r["driven_power"], r["pair"], r["contact"]
    aux[K.AUX_D_FRICTION], aux[K.AUX_D_GRIP] = r["friction"], r["grip"]
    return aux


def aux_scales(model, ref):
    """Per-entry scale of the round-off test: the reference value itself, or a physical floor
    where the value is a cancelling sum (glued reactions, U_pair, U_gravity) or may be zero."""
    law, lat = model.law, model.lattice
    scale = np.maximum(np.abs(ref), 1e-300)
    torques = [K.AUX_TORQUE, K.AUX_DRIVE_TORQUE, K.AUX_CONTACT_TORQUE_LEFT, K.AUX_CONTACT_TORQUE_RIGHT]
    if model.rotor is None:  # reactions of many pair forces: round-off of A0 l² × width
        scale[torques] = law.force_scale * lat.width
    else:  # contact torques and the rotor element: their own size
        scale[torques] = max(np.max(np.abs(ref[torques])), 1e-300)
    omega_R = abs(ref[K.AUX_DRIVEN_POWER] / ref[K.AUX_DRIVE_TORQUE]) if ref[K.AUX_DRIVE_TORQUE] else 0.0
    scale[K.AUX_DRIVEN_POWER] = max(scale[K.AUX_DRIVEN_POWER], scale[K.AUX_DRIVE_TORQUE] * omega_R)
    scale[K.AUX_U_PAIR] = max(scale[K.AUX_U_PAIR], law.A0 * law.spacing**3)
    scale[K.AUX_U_GRAVITY] = max(scale[K.AUX_U_GRAVITY], lat.masses.sum() * abs(model.gravity) * lat.width)
    return scale


def compare(model, ev, Q, aux):
    """Compiled (Q, aux) against the reference Evaluation ev, to round-off."""
    from macromol.backends.reference import aux_vector

    n3 = 3 * model.n_free
    err = np.max(np.abs(Q[:n3] - ev.force[:n3])) / model.law.force_scale
    assert err <= RTOL, f"particle forces differ by {err:.3g} × A0 l²"
    ref = aux_vector(ev)
    scale = aux_scales(model, ref)
    if model.rotor is not None:
        assert abs(Q[-1] - ev.force[-1]) <= RTOL * scale[K.AUX_TORQUE], "rotor generalised force"
    bad = np.abs(aux - ref) > RTOL * scale
    assert not np.any(bad), {K.AUX_NAMES[i]: (aux[i], ref[i]) for i in np.flatnonzero(bad)}


CASES = [
    ("sock16", "rest"), ("sock63", "rest"), ("clamp16", "rest"), ("clamp63", "rest"),
    ("sock16", "contact"), ("sock63", "contact"), ("sock63_p2_R3", "contact"),
    ("clamp16", "clamped"), ("clamp63", "clamped"),
    ("stair16", "rest"), ("stair16", "clamped"), ("stair63_R3", "contact"), ("stair63_R3", "rest"),
    ("sock16_step", "rest"), ("sock16_step", "contact"), ("clamp16_step", "clamped"),
]


def _state(model, kind):
    return {"rest": rest_state, "contact": contact_state, "clamped": clamped_state}[kind](model)


@pytest.mark.parametrize("name,kind", CASES)
def test_evaluate_matches_reference(models, compiled, name, kind):
    model, cm = models[name], compiled[name]
    q, v, th, om = _state(model, kind)
    ev = model.evaluate(q, v, th, om)
    Q, aux = cm.forces(q, v, th, om)
    compare(model, ev, Q, aux)
    d = cm.evaluate(q, v, th, om)  # the reference-shaped dict, key by key
    compare(model, ev, d["force"], _dict_aux(d))
    np.testing.assert_allclose(d["acceleration"], Q / model.mass_vector, rtol=1e-15)
    np.testing.assert_array_equal(d["positions"], model.positions(q, th))


def test_rest_lattice_has_no_net_force(models, compiled):
    for name in ("sock63", "clamp63"):
        model = models[name]
        Q, _ = compiled[name].forces(*rest_state(model))
        assert np.max(np.abs(Q[: 3 * model.n_free])) <= 1e-12 * model.law.force_scale


def test_contact_state_exercises_every_branch(models):
    """The contact state really has both grips, partial damping, clipped IMPACT and both friction regimes."""
    model = models["sock63"]
    q, v, th, om = contact_state(model)
    pos = model.positions(q, th)
    vel = model.velocities(v, th, om)
    c = model.contacts
    theta = np.where(c.grip == 0, model.left_angle(q), th)
    omega = np.where(c.grip == 0, v[-1], om)
    ct = contact_forces(pos[c.particle], vel[c.particle], theta, omega, c.local_normal, c.offset, model.contact)
    pen = ct["penetration"]
    active = pen > 0
    assert np.any(active & (c.grip == 0)) and np.any(active & (c.grip == 1))
    assert np.any(active & (pen < model.contact.damping_depth)) and np.any(pen > model.contact.damping_depth)
    assert np.any(active & (ct["normal_force"] == 0.0))  # clipped: never attractive
    e, _ = face_normals(c.local_normal, theta)
    g = np.stack([np.zeros(len(c.particle)), -pos[c.particle, 2], pos[c.particle, 1]], axis=1)
    v_rel = vel[c.particle] - omega[:, None] * g
    v_t = v_rel - np.einsum("ij,ij->i", e, v_rel)[:, None] * e
    slip = np.linalg.norm(v_t, axis=1)
    vs = model.contact.stiction_velocity
    assert np.any(active & (slip < vs)) and np.any(active & (slip > vs))  # both friction regimes
    ev = model.evaluate(q, v, th, om)
    assert ev.energy["contact"] > 0 and ev.rates["friction"] > 0 and ev.contact_torque[0] != 0 and ev.contact_torque[1] != 0


def test_with_energy_false_same_forces(models, compiled):
    model, cm = models["sock63"], compiled["sock63"]
    q, v, th, om = contact_state(model)
    Q1, a1 = cm.forces(q, v, th, om)
    Q2, a2 = cm.forces(q, v, th, om, with_energy=False)
    np.testing.assert_array_equal(Q1, Q2)
    energy = [K.AUX_U_PAIR, K.AUX_U_CONTACT, K.AUX_U_SPRING, K.AUX_U_GRAVITY, K.AUX_KE]
    assert np.all(a2[energy] == 0.0)
    rest = [i for i in range(K.N_AUX) if i not in energy]
    np.testing.assert_array_equal(a1[rest], a2[rest])


def test_aux_layout_matches_backends():
    from macromol.backends.layout import AUX_NAMES

    assert K.AUX_NAMES == AUX_NAMES
    assert K.N_AUX == len(AUX_NAMES)
    for name, i in [("torque", K.AUX_TORQUE), ("U_pair", K.AUX_U_PAIR), ("KE", K.AUX_KE),
                    ("driven_power", K.AUX_DRIVEN_POWER), ("D_grip_rate", K.AUX_D_GRIP)]:
        assert K.AUX_NAMES[i] == name


def test_non_finite_state_gives_nan(models, compiled):
    model, cm = models["sock16"], compiled["sock16"]
    q, v, th, om = rest_state(model)
    q = q.copy()
    q[4] = np.nan
    Q, aux = cm.forces(q, v, th, om)
    assert np.all(np.isnan(Q)) and np.all(np.isnan(aux))
    Q, _ = cm.forces(*rest_state(model))  # and it recovers
    assert np.all(np.isfinite(Q))


# ---- Jacobian ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name,kind", [("sock16", "contact"), ("sock63", "contact"), ("sock63_p2_R3", "contact"),
                                       ("clamp63", "clamped"), ("stair16", "clamped"), ("stair63_R3", "contact"),
                                       ("sock16_step", "contact"), ("clamp16_step", "clamped")])
def test_jacobian_matches_reference(models, compiled, name, kind):
    model, cm = models[name], compiled[name]
    q, v, th, om = _state(model, kind)
    ev = model.evaluate(q, v, th, om, jacobian=True)
    Kc, Cc = cm.jacobian(q, v, th, om)
    assert Kc.shape == Cc.shape == (model.ndof, model.ndof)
    for A, B, what in ((Kc, ev.stiffness, "K"), (Cc, ev.damping, "C")):
        diff = abs(A - B).max() / abs(B).max()
        assert diff <= 1e-10, f"{what}: max|Δ|/max = {diff:.3g}"
    if model.rotor is not None:  # the rotor row and column hold only contact terms: check them on their own scale
        rd = model.rotor_dof
        for A, B in ((Kc, ev.stiffness), (Cc, ev.damping)):
            for a, b in ((A[[rd], :], B[[rd], :]), (A[:, [rd]], B[:, [rd]])):
                assert abs(a - b).max() <= 1e-11 * abs(b).max()
        # the contact blocks are small next to the pair blocks on the same diagonal: check the
        # diagonal blocks of the contact particles against the size of the contact stiffness
        c = model.contacts
        theta = np.where(c.grip == 0, model.left_angle(q), th)
        omega = np.where(c.grip == 0, v[-1], om)
        pos, vel = model.positions(q, th), model.velocities(v, th, om)
        ct = contact_forces(pos[c.particle], vel[c.particle], theta, omega, c.local_normal, c.offset,
                            model.contact, jacobian=True)
        idx = (3 * model.slot[np.unique(c.particle)][:, None] + np.arange(3)).ravel()
        for A, B, blocks in ((Kc, ev.stiffness, ct["dF_dp"]), (Cc, ev.damping, ct["dF_dv"])):
            diff = abs((A - B)[idx][:, idx]).max()
            assert diff <= 1e-10 * np.abs(blocks).max()


@pytest.mark.parametrize("name,kind", [("sock16", "contact"), ("clamp16", "clamped"), ("clamp16_step", "clamped")])
def test_jacobian_finite_differences(models, compiled, name, kind):
    model, cm = models[name], compiled[name]
    q, v, th, om = _state(model, kind)
    Kc, Cc = cm.jacobian(q, v, th, om)
    rng = np.random.default_rng(7)
    l = model.lattice.spacing
    for _ in range(3):
        dq = rng.standard_normal(model.ndof)
        if model.rotor is not None:
            dq[-1] /= model.lattice.width  # an angle: displacement ~ width × angle
        hq = 1e-7 * l / np.max(np.abs(dq[: 3 * model.n_free]))
        fd = (cm.forces(q + hq * dq, v, th, om)[0] - cm.forces(q - hq * dq, v, th, om)[0]) / (2 * hq)
        an = Kc @ dq
        assert np.max(np.abs(fd - an)) <= 1e-5 * np.max(np.abs(an))
        dv = rng.standard_normal(model.ndof)
        # friction φ(|v_t|) v_t has a third derivative ~ 1/|v_t| (slow slips are near-singular): a tiny
        # step; the pair damping is linear in v, so the clamped case can take a large one
        hv = 1e-5 * model.contact.stiction_velocity if model.rotor is not None else 0.1
        fd = (cm.forces(q, v + hv * dv, th, om)[0] - cm.forces(q, v - hv * dv, th, om)[0]) / (2 * hv)
        an = Cc @ dv
        assert np.max(np.abs(fd - an)) <= 1e-5 * np.max(np.abs(an))


def test_smooth_damping_weight_differs_from_literal_only_in_the_envelope(models, compiled):
    # the same state under both weights: forces differ (pairs between R s l and R l are
    # damped less), and the damping's share of K (dc/dx ẋ) is what the FD test above checks
    step, lit = models["clamp16_step"], models["clamp16_literal"]
    q, v, th, om = clamped_state(step)
    v = 10 * v  # damping forces well above the positional ones of this soft law
    Qs, _ = compiled["clamp16_step"].forces(q, v, th, om)
    Ql, _ = compiled["clamp16_literal"].forces(q, v, th, om)
    assert np.max(np.abs(Qs - Ql)) > 1e-3 * np.max(np.abs(Ql))
    Ks, _ = compiled["clamp16_step"].jacobian(q, v, th, om)
    Kl, _ = compiled["clamp16_literal"].jacobian(q, v, th, om)
    assert abs(Ks - Kl).max() > 1e-3 * abs(Kl).max()
    # at rest (ẋ = 0) the weights give the same forces: the equilibrium is untouched
    r = rest_state(step)
    np.testing.assert_allclose(compiled["clamp16_step"].forces(*r)[0], compiled["clamp16_literal"].forces(*r)[0], atol=1e-12)


def test_jacobian_pattern_is_cached(models, compiled):
    model, cm = models["sock63"], compiled["sock63"]
    q, v, th, om = contact_state(model)
    K1, _ = cm.jacobian(q, v, th, om)
    pattern = cm._pattern
    q2 = q.copy()
    q2[: 3 * model.n_free] += 1e-3 * model.lattice.spacing
    K2, _ = cm.jacobian(q2, v, th, om)
    assert cm._pattern is pattern  # same list → only the data array was refilled
    assert abs(K1 - K2).max() > 0
    np.testing.assert_array_equal(K1.indptr, K2.indptr)


# ---- neighbour list ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def model160():
    return _model("reversed-torsion", "160")


def test_no_missed_pair_on_strongly_twisted_lattice(model160):
    model = model160
    lat = model.lattice
    rng = np.random.default_rng(3)
    twist = 40.0 * DEG
    pos = _twist(model, lat.positions, lambda x: twist * x / lat.length)
    pos += 0.15 * lat.spacing * rng.standard_normal(pos.shape)  # enough to bring skin pairs inside
    q = _q_from_positions(model, pos)
    v = 1e-3 * rng.standard_normal(len(q))
    th, om = twist, 0.0  # the right grip turned with the bar
    n = lat.n
    j, k = np.triu_indices(n, 1)
    all_pairs = np.stack([j, k], axis=1).astype(np.int64)
    reference = dataclasses.replace(model, pairs=all_pairs)
    ev = reference.evaluate(q, v, th, om)
    cm = K.CompiledModel(model)
    Q, aux = cm.forces(q, v, th, om)
    assert cm.n_rebuilds == 1
    compare(reference, ev, Q, aux)
    # the rest-state candidate list really misses interacting pairs here (the test is meaningful)
    stale = model.evaluate(q, v, th, om)
    assert np.max(np.abs(stale.force - ev.force)) > 1e-6 * model.law.force_scale
    # and the list holds every pair within the cutoff of the current positions
    inside = {tuple(p) for p in cKDTree(pos).query_pairs(model.law.cutoff, output_type="ndarray")}
    listed = {tuple(p) for p in cm.neighbours}
    assert inside <= listed
    assert inside - {tuple(p) for p in model.pairs}  # pairs the rest list lacks
    assert np.all(cm.neighbours[:, 0] < cm.neighbours[:, 1])


def test_rebuild_after_half_skin_not_before(models):
    model = models["sock16"]
    cm = K.CompiledModel(model)
    q, v, th, om = rest_state(model)
    half = 0.5 * model.skin
    cm.forces(q, v, th, om)
    assert cm.n_rebuilds == 0
    q1 = q.copy()
    q1[3 * 5 + 1] += 0.99 * half
    cm.forces(q1, v, th, om)
    assert cm.n_rebuilds == 0
    q2 = q.copy()
    q2[3 * 5 + 1] += 1.01 * half
    cm.forces(q2, v, th, om)
    assert cm.n_rebuilds == 1
    cm.forces(q2, v, th, om)
    assert cm.n_rebuilds == 1  # measured from the new build
    cm.forces(q, v, th, om)  # back by 1.01 half-skins: again stale
    assert cm.n_rebuilds == 2


def test_rebuild_follows_glued_grip(models):
    """Glued particles move with θ_R: their displacement counts too (corner at radius h√2)."""
    model = models["clamp16"]
    cm = K.CompiledModel(model)
    q, v, _, _ = rest_state(model)
    r = np.max(np.hypot(model.lattice.positions[:, 1], model.lattice.positions[:, 2]))
    limit = 2 * math.asin(0.5 * model.skin / (2 * r))  # chord 2 r sin(θ/2) = skin/2
    cm.forces(q, v, 0.98 * limit, 0.0)
    assert cm.n_rebuilds == 0
    cm.forces(q, v, 1.02 * limit, 0.0)
    assert cm.n_rebuilds == 1


def _kdtree_pairs(pos, radius):
    p = cKDTree(pos).query_pairs(radius, output_type="ndarray").astype(np.int64)
    p.sort(axis=1)
    return p[np.lexsort((p[:, 1], p[:, 0]))]


def test_cell_list_matches_kdtree_2800():
    model = _model("reversed-torsion", "28x10x10")
    assert model.lattice.n == 2800
    cm = K.CompiledModel(model, warmup=False)
    radius = model.law.cutoff + model.skin
    pos = model.lattice.positions
    np.testing.assert_array_equal(cm.neighbours, _kdtree_pairs(pos, radius))
    assert len(cm.neighbours) == len(cKDTree(pos).query_pairs(radius))
    noisy = pos + 0.1 * model.lattice.spacing * np.random.default_rng(5).standard_normal(pos.shape)
    np.testing.assert_array_equal(K.build_neighbours(noisy, radius), _kdtree_pairs(noisy, radius))


def test_cell_list_scales_and_survives_spread_out_particles():
    lat = build_lattice((100, 34, 34))  # 115 600 particles
    pos = lat.positions
    radius = 2.3 * lat.spacing
    pairs = K.build_neighbours(pos, radius)
    assert len(pairs) == len(cKDTree(pos).query_pairs(radius))
    # a cloud spread over a huge box (the cell grid must be coarsened, not allocated) plus a cluster
    rng = np.random.default_rng(11)
    cloud = np.concatenate([rng.uniform(-1e6, 1e6, (300, 3)), rng.uniform(0.0, 3.0, (300, 3))])
    np.testing.assert_array_equal(K.build_neighbours(cloud, 1.0), _kdtree_pairs(cloud, 1.0))
    with pytest.raises(ValueError):
        K.build_neighbours(np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]), 1.0)


# ---- the low-level kernels from compiled code --------------------------------------------------
@njit(cache=False)
def _time_loop(q, v, theta_R, omega_R, m, pairs, pos_build, n):
    """A toy compiled loop as an integrator writes it: Verlet check, force, a drift of the positions."""
    Q = np.empty(q.shape[0])
    aux = np.empty(K.N_AUX)
    rebuilds = 0
    for _ in range(n):
        pairs, status = K.refresh_neighbours(q, theta_R, m, pairs, pos_build)
        rebuilds += status == 1
        K.generalized_force(q, v, theta_R, omega_R, m, pairs, Q, aux, False)
        q[: 3 * m.n_free] += 0.01 * m.skin
    return Q, pairs, rebuilds


def test_kernels_callable_from_njit(models, compiled):
    model, cm = models["clamp16"], compiled["clamp16"]
    q, v, th, om = clamped_state(model)
    m = cm.private_args()
    pos_build = cm._pos_build.copy()
    Q, pairs, rebuilds = _time_loop(q.copy(), v, th, om, m, cm.neighbours, pos_build, 60)
    assert rebuilds >= 1  # the drift is 0.6 skin in all: one rebuild at least
    q_last = q.copy()
    for _ in range(59):  # Q was evaluated before the last drift
        q_last[: 3 * model.n_free] += 0.01 * model.skin
    ref = model.evaluate(q_last, v, th, om)
    assert np.max(np.abs(Q - ref.force)) <= RTOL * model.law.force_scale


def test_time_pair_force_and_counters(models, compiled):
    ns = ns_per_pair_entry(compiled["sock63"], repeats=3, min_seconds=0.005)
    assert math.isfinite(ns) and ns > 0
    cm = compiled["sock63"]
    before = cm.pair_evaluations
    cm.forces(*rest_state(models["sock63"]))
    assert cm.pair_evaluations == before + len(cm.neighbours)
    assert cm.compile_seconds is not None and cm.compile_seconds >= 0
