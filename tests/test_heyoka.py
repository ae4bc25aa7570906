"""The heyoka Taylor back end: its symbolic model against the kernels, its switches, its
pair-list guard, its JIT cache, and its curve against numba-hht.

heyoka is a test dependency (the `test` extra), so nothing here skips. The default tests use the 16-particle lattice and
runs of a few milliseconds (time-scaled); compile is a few seconds the first time and
comes from heyoka's JIT caches afterwards. Long agreement runs are marked slow.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from macromol.core.columns import COL

import heyoka as hy  # a test dependency (the `test` extra): no skip, CI runs it

from macromol.backends import BACKENDS, get_backend  # noqa: E402
from macromol.backends.base import SAMPLE_COLUMNS, Divergence  # noqa: E402
from macromol.backends.heyoka_model import build_system, parameter_values, time_unit  # noqa: E402
from macromol.backends.heyoka_taylor import HeyokaTaylor, taylor_order  # noqa: E402
from macromol.backends.layout import RATE_INDEX  # noqa: E402
from macromol.core import build_model, load_scene  # noqa: E402
from macromol.core.curves import curve_distance  # noqa: E402


def clamped(angle=0.5, time_scale=50.0, lattice="16"):
    return build_model(load_scene("clamped-torsion", overrides=[f"load.angles_deg=[{angle}]", f"load.time_scale={time_scale}"]), lattice)


def socket(angle=0.5, backlash=0.25, time_scale=50.0, lattice="16", stiction_mm_s=None):
    """One-way torsion in the sockets: backlash on both grips, contact, friction, unloading.

    ``stiction_mm_s`` raises the friction's stiction-transition velocity: with the default
    1 mm/s the regularised friction in sticking contact is ~200× stiffer than the lattice,
    and an explicit Taylor step shrinks to ~1e-8 s (see docs/heyoka.md).
    """
    extra = [] if stiction_mm_s is None else [f"contact.stiction_velocity_mm_s={stiction_mm_s}"]
    return build_model(load_scene("one-way-torsion", overrides=[
        f"load.angles_deg=[{angle}]", f"load.time_scale={time_scale}", "load.unload=true",
        f"grips.backlash_deg={backlash}", *extra]), lattice)


@pytest.fixture(scope="module")
def socket16():
    return socket(stiction_mm_s=100.0)


@pytest.fixture(scope="module")
def clamped16():
    return clamped()


def test_registered_with_tol_as_knob():
    cls = get_backend("heyoka")
    assert cls is BACKENDS["heyoka"] is HeyokaTaylor
    assert cls.capabilities.knob == "tol" and cls.capabilities.native_events
    assert [taylor_order(t) for t in (1e-6, 1e-9, 1e-12, 1e-15)] == [8, 12, 15, 19]


@pytest.mark.parametrize("switches", ["events", "select"])
def test_rhs_equals_the_compiled_kernels(switches, socket16):
    """The Taylor integrator's first-order coefficients at a deformed, moving state with
    grips in contact are the kernels' Q / M and driven-power and dissipation rates."""
    _rhs_matches_kernels(socket16, switches)


@pytest.mark.parametrize("switches", ["events", "select"])
def test_rhs_with_the_smooth_damping_weight_equals_the_kernels(switches):
    """The same with ``material.damping_envelope = "step"`` (issue 17): f·S(ξ) in both codes."""
    m = build_model(load_scene("one-way-torsion", overrides=[
        "load.angles_deg=[0.5]", "load.time_scale=50", "load.unload=true", "grips.backlash_deg=0.25",
        "contact.stiction_velocity_mm_s=100", "material.damping_envelope=step", "material.eta0_Pa_s=5e6"]), "16")
    lit = build_model(load_scene("one-way-torsion", overrides=[
        "load.angles_deg=[0.5]", "load.time_scale=50", "load.unload=true", "grips.backlash_deg=0.25",
        "contact.stiction_velocity_mm_s=100", "material.eta0_Pa_s=5e6"]), "16")
    Q = _rhs_matches_kernels(m, switches)
    Ql = _rhs_matches_kernels(lit, switches)
    assert np.max(np.abs(Q - Ql)) > 1e-3 * np.max(np.abs(Ql)), "the weight should change the forces"


def _rhs_matches_kernels(m, switches):
    # every contact candidate compiled in (contact_skin 1e9 l): _start keeps this integrator
    # and the comparison covers every candidate
    b = get_backend("heyoka")(m, tol=1e-12, switches=switches, contact_skin=1e9)
    b.prepare()
    S, ta = b.system, b.ta
    rng = np.random.default_rng(3)
    q, v = m.initial_state()
    l = m.lattice.spacing
    q[:-1] += 0.003 * l * rng.standard_normal(len(q) - 1)
    v[:-1] += 0.05 * rng.standard_normal(len(q) - 1)
    q[-1], v[-1] = 1e-4, 0.2
    theta, omega = m.controller.theta_start + 0.002, 0.3
    b._start(q, v, 0.0, theta)
    ta.pars[S.par["omega"]] = omega * S.T0
    b._sync_flags(count=False)
    sv = S.switch_values(ta.state, ta.pars, ta.time)
    assert np.sum(sv["pen"] > 0) >= 2, "the state should press particles into the faces"
    Q, aux = b.cm.forces(q, v, theta, omega)
    ta.step(write_tc=True)
    d1 = ta.tc[:, 1]
    n3 = 3 * S.n_free
    mass = m.lattice.masses[0]
    acc = d1[S.n_pos: S.n_pos + n3] * l / S.T0**2 * mass
    np.testing.assert_allclose(acc, Q[:n3], rtol=0, atol=1e-12 * np.max(np.abs(Q[:n3])))
    assert d1[S.n_pos + n3] / S.T0**2 * m.rotor.inertia == pytest.approx(Q[n3], rel=1e-12)
    np.testing.assert_allclose(d1[S.work_slice] * S.E0 / S.T0, aux[list(RATE_INDEX)], rtol=1e-11)
    return Q


def test_parameters_come_from_the_core_objects(socket16):
    """Material and contact values are runtime pars computed from the core's objects, and
    the compiled structure does not depend on them (same expressions for a new material)."""
    m = socket16
    S = build_system(m)
    p = parameter_values(m, S)
    T0, l, mass = time_unit(m), m.lattice.spacing, m.lattice.masses[0]
    assert p[S.par["c_phi"]] == pytest.approx(m.law.A0 * l * T0**2 / mass)
    assert p[S.par["c_f"]] == pytest.approx(m.law.f * T0 / mass)
    assert p[S.par["mu"]] == m.contact.friction
    stiffer = build_model(load_scene("one-way-torsion", overrides=[
        "load.angles_deg=[0.5]", "load.time_scale=50", "load.unload=true", "grips.backlash_deg=0.25",
        "material.eta0_Pa_s=8000", "contact.friction=0.3"]), "16")
    S2 = build_system(stiffer)
    assert [str(r) for _, r in S2.sys] == [str(r) for _, r in S.sys]
    p2 = parameter_values(stiffer, S2)
    assert p2[S.par["mu"]] == 0.3 and p2[S.par["c_f"]] != p[S.par["c_f"]]


def test_second_build_hits_the_jit_cache(clamped16):
    """Same model twice in one process: the second integrator comes from heyoka's
    in-memory cache (nothing new compiled; the on-disk cache serves later processes)."""
    a = get_backend("heyoka")(clamped16, tol=1e-9)
    a.prepare()
    size = hy.llvm_state.get_memcache_size()
    b = get_backend("heyoka")(clamped16, tol=1e-9)
    b.prepare()
    assert hy.llvm_state.get_memcache_size() == size
    assert b.stats.jit_s < max(0.5 * a.stats.jit_s, 1.0)


@pytest.fixture(scope="module")
def clamped_runs(clamped16):
    out = {}
    for key, opts in {"events": dict(tol=1e-12), "select": dict(tol=1e-12, switches="select")}.items():
        out[key] = get_backend("heyoka")(clamped16, **opts).run()
    out["hht"] = get_backend("numba-hht")(clamped16, dt=5e-6).run()
    return out


def test_clamped_run_completes_with_every_column_and_a_closed_ledger(clamped_runs):
    r = clamped_runs["events"]
    assert r.ok, r.message
    assert list(r.samples.columns) == list(SAMPLE_COLUMNS)
    assert r.modes_seen() == [2, 3]
    st = r.statistics
    assert st["steps"] > 0 and st["taylor_order"] == 15 and st["missed_switches"] == 0
    # work integrals are ODE components: the ledger closes to the tolerance
    assert r.energy_residual_rel() < 1e-8


def test_clamped_curve_agrees_with_hht(clamped_runs):
    d = curve_distance(clamped_runs["events"].samples, clamped_runs["hht"].samples)
    assert d < 1e-2
    assert curve_distance(clamped_runs["events"].samples, clamped_runs["select"].samples) < 1e-3


@pytest.fixture(scope="module")
def socket_run(socket16):
    return get_backend("heyoka")(socket16, tol=1e-12).run()


def test_socket_run_locates_contact_switches(socket_run):
    """Contact onset, friction transitions, cutoff crossings: all by events, none missed,
    and the ledger (friction, contact damping, rotor damper) closes."""
    r = socket_run
    assert r.ok, r.message
    st = r.statistics
    assert st["events"] > 0 and st["missed_switches"] == 0
    s = r.samples
    assert s[COL.D_friction].iloc[-1] > 0 and s[COL.D_contact].iloc[-1] > 0 and s[COL.D_grip].iloc[-1] > 0
    assert abs(r.summary()["peak_torque_Nm"]["2"]) > 0
    assert r.energy_residual_rel() < 1e-6


def test_pair_outside_the_list_stops_or_rebuilds(clamped16):
    """A pair left out of the compiled list: inside the cutoff → stop (it interacted
    unseen); within cutoff + skin/2 → stop with new_pairs="stop", rebuild by default."""
    m = clamped16
    pos = m.lattice.positions
    x = np.linalg.norm(pos[m.pairs[:, 0]] - pos[m.pairs[:, 1]], axis=1) / m.lattice.spacing
    free = np.isin(m.pairs, m.free).all(axis=1)
    near = np.nonzero(free & (np.abs(x - 1.0) < 1e-9))[0][0]   # a bond: inside the cutoff
    edge = np.nonzero(free & (np.abs(x - 2.0) < 1e-9))[0]      # on the cutoff at rest
    without = lambda i: dataclasses.replace(m, pairs=np.delete(m.pairs, i, axis=0))
    r = get_backend("heyoka")(without(near), tol=1e-9).run()
    assert r.status == "diverged" and "not in the compiled list" in r.message and "pair_skin" in r.message
    if len(edge):
        r = get_backend("heyoka")(without(edge[0]), tol=1e-9, new_pairs="stop").run()
        assert r.status == "diverged" and "new_pairs=rebuild" in r.message
        b = get_backend("heyoka")(without(edge[0]), tol=1e-9)
        r = b.run()
        assert r.ok, r.message
        assert r.statistics["neighbour_rebuilds"] == 1


def test_failures_raise_divergence_with_an_actionable_message(clamped16):
    b = get_backend("heyoka")(clamped16, tol=1e-9, max_steps=3)
    r = b.run()
    assert r.status == "step-too-small" and "max_steps" in r.message
    b = get_backend("heyoka")(clamped16, tol=1e-9)
    b.prepare()
    q, v = clamped16.initial_state()
    b._start(q, v, 0.0, 0.0)
    b.ta.state[0] = math.nan
    with pytest.raises(Divergence, match="non-finite"):
        b._advance(1e-5, 0.0, 0.1)


def test_select_misses_a_switch_inside_a_step_and_events_do_not():
    """The DESIGN's example (x' = 1, y' = STEP-like S(x), x from 1 to 3): select() takes one
    step on the branch of its start, the flag-and-event form gets the exact 0.75."""
    x, y = hy.make_vars("x", "y")
    D = (x - 1.5) / 0.5
    cubic = 1.0 - D * D * (3.0 - 2.0 * D)
    S = hy.select(hy.lt(x, 1.5), hy.expression(1.0), hy.select(hy.gt(x, 2.0), hy.expression(0.0), cubic))
    ta = hy.taylor_adaptive([(x, hy.expression(1.0)), (y, S)], [1.0, 0.0], tol=1e-15)
    ta.propagate_until(3.0)
    assert abs(ta.state[1] - 0.75) > 0.1

    def toggle(i):
        def cb(ta, d):
            ta.pars[i] = 1.0 - ta.pars[i]
            return True
        return cb

    f0, f1 = hy.par[0], hy.par[1]
    S2 = f1 * (1.0 - f0 * (D * D * (3.0 - 2.0 * D)))
    down = hy.event_direction.negative
    evs = [hy.t_event((2.0 * f0 - 1.0) * (x - 1.5) + 1e-13, callback=toggle(0), direction=down, cooldown=1e-8),
           hy.t_event((2.0 * f1 - 1.0) * (2.0 - x) + 1e-13, callback=toggle(1), direction=down, cooldown=1e-8)]
    ta = hy.taylor_adaptive([(x, hy.expression(1.0)), (y, S2)], [1.0, 0.0], pars=[0.0, 1.0], tol=1e-15, t_events=evs)
    ta.propagate_until(3.0)
    assert ta.state[1] == pytest.approx(0.75, abs=1e-12)


@pytest.mark.slow
def test_socket_curve_agrees_with_hht_16_default_friction():
    """The default (stiff) friction on 16, 0.5° in sockets with 0.25° backlash: tol 1e-12
    against numba-hht at a small fixed step (measured 2e-4). ~2 min CPU: heyoka's step is
    ~1e-8 s in contact."""
    m = socket(angle=0.5, backlash=0.25)
    h = get_backend("heyoka")(m, tol=1e-12).run()
    n = get_backend("numba-hht")(m, dt=1e-6).run()
    assert h.ok and n.ok, (h.message, n.message)
    assert h.statistics["missed_switches"] == 0
    assert curve_distance(h.samples, n.samples) < 1e-2


@pytest.mark.slow
def test_reversed_curve_agrees_with_hht_16():
    """The nine modes on 16, time-scaled ×20, stiction velocity 100 mm/s (the default
    friction makes the run take days, docs/heyoka.md): tol 1e-12 against numba-hht
    (measured 5.7e-4)."""
    m = build_model(load_scene("reversed-torsion", overrides=["load.time_scale=20", "contact.stiction_velocity_mm_s=100"]), "16")
    h = get_backend("heyoka")(m, tol=1e-12).run()  # ~25 min CPU
    n = get_backend("numba-hht")(m, dt=1e-6).run()  # dt = 2e-6 is still 2.6 % away from dt = 1e-6 here
    assert h.ok and n.ok, (h.message, n.message)
    assert h.modes_seen() == list(range(1, 10))
    assert curve_distance(h.samples, n.samples) < 1e-2


@pytest.mark.slow
def test_socket_curve_agrees_with_hht_63():
    """Socket grips on 63, 1° with 0.25° backlash, ×50, stiction velocity 100 mm/s: tol 1e-12
    against numba-hht (measured 8e-5 at dt = 1e-6; ~45 s CPU)."""
    m = socket(angle=1.0, backlash=0.25, lattice="63", stiction_mm_s=100.0)
    h = get_backend("heyoka")(m, tol=1e-12).run()
    n = get_backend("numba-hht")(m, dt=1e-6).run()
    assert h.ok and n.ok, (h.message, n.message)
    assert h.statistics["missed_switches"] == 0
    assert curve_distance(h.samples, n.samples) < 1e-2


@pytest.mark.slow
def test_reversed_curve_agrees_with_hht_63():
    """The reversed schedule on 63, clamped (glued grips: modes 2, 3, 5, 6, 8, 9), ±3/2/1°,
    time-scaled ×50: tol 1e-12 against numba-hht at a small fixed step (measured 7e-7;
    ~2 min CPU)."""
    m = build_model(load_scene("clamped-torsion", overrides=[
        "load.schedule=reversed", "load.angles_deg=[3.0, -2.0, 1.0]", "load.time_scale=50"]), "63")
    h = get_backend("heyoka")(m, tol=1e-12).run()
    n = get_backend("numba-hht")(m, dt=1e-6).run()
    assert h.ok and n.ok, (h.message, n.message)
    assert h.modes_seen() == [2, 3, 5, 6, 8, 9]
    assert curve_distance(h.samples, n.samples) < 1e-2
