"""The LAMMPS back end: loading without system packages, its pair table against the core's law,
the clamped scene against numba-explicit (curve and ledger), one rank against two, the socket
scene (its contact force against the core's, its ledger, the short case against numba-hht),
refusals and option errors.

``lammps`` and ``mpich`` are in the ``test`` extra: under CI (``CI`` set) a missing package is a
failure, not a skip; elsewhere the module skips and says what to install. Runs are the clamped
scene time-scaled ×100 (a 16-particle run of 2° is 30 000 steps, a few seconds).
"""
from __future__ import annotations

import os

import numpy as np
import pytest

if os.environ.get("CI"):
    import lammps  # noqa: F401  (a test dependency: CI must have it)
else:
    pytest.importorskip("lammps", reason='the lammps extra is not installed: pip install -e ".[lammps]" (also in ".[test]")')

from macromol.backends import BACKENDS, OPTIONAL_BACKENDS, BackendError, get_backend  # noqa: E402
from macromol.backends import lammps as L  # noqa: E402
from macromol.core import build_model, load_scene  # noqa: E402
from macromol.backends.layout import AUX  # noqa: E402
from macromol.core.columns import COL  # noqa: E402
from macromol.core.curves import curve_distance  # noqa: E402


def clamped(angle=2.0, time_scale=100.0, lattice="16", extra=()):
    return build_model(load_scene("clamped-torsion", overrides=[f"load.angles_deg=[{angle}]", f"load.time_scale={time_scale}", *extra]),
                       lattice)


@pytest.fixture(scope="module")
def runs16():
    """The clamped scene on 16, 2° and back, by lammps and by numba-explicit's matching scheme at the same dt."""
    m = clamped()
    lmp = get_backend("lammps")(m)
    r_l = lmp.run()
    ne = get_backend("numba-explicit")(m, rho_b=1.0, damping_velocity="lagged", dt=lmp.dt)
    r_n = ne.run()
    return lmp, r_l, ne, r_n


def test_registered_as_an_optional_backend():
    assert "lammps" in BACKENDS and OPTIONAL_BACKENDS["lammps"] == "lammps"
    assert get_backend("lammps") is L.LammpsBackend


def test_loads_the_mpi_library_of_the_mpich_wheel():
    """The wheel links libmpi.so.12; the mpich wheel's copy is loaded first, no system MPI needed."""
    path = L.mpi_library()
    assert path is not None and path.endswith("libmpi.so.12") and os.path.exists(path)
    mod = L.load_lammps()
    lmp = mod.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    try:
        # the styles the back end uses come with the wheel
        for kind, style in (("pair", "table"), ("pair", "gran/hooke"), ("pair", "hybrid/overlay"), ("fix", "move"),
                            ("compute", "force/tally"), ("fix", "ave/time"), ("fix", "external"), ("fix", "property/atom")):
            assert lmp.has_style(kind, style), f"{kind} {style}"
    finally:
        lmp.close()


def test_pair_table_reproduces_the_core_law(tmp_path):
    """LAMMPS' spline between the table's nodes, read back with pair_write, against eq. (3) and its potential."""
    law = clamped().law
    table = tmp_path / "law.table"
    L.write_pair_table(law, table)
    lmp = L.load_lammps().lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    out = tmp_path / "written.txt"
    rc = float(law.cutoff)
    try:
        lmp.commands_string("\n".join([
            "units si", "atom_style atomic", "region b block 0 1 0 1 0 1", "create_box 1 b", "mass 1 1.0",
            f"pair_style table spline {L.TABLE_POINTS}", f"pair_coeff * * {table} MM_LAW {rc!r}",
            # off the nodes: 100 003 points from 0.5 l to just below the cutoff
            f"pair_write 1 1 100003 r {0.5 * law.spacing!r} {rc * (1 - 1e-9)!r} {out} LAW"]))
    finally:
        lmp.close()
    d = np.loadtxt(out, skiprows=5)
    r, e, f = d[:, 1], d[:, 2], d[:, 3]
    force_err = np.max(np.abs(f + law.positional_force(r))) / law.force_scale
    energy_err = np.max(np.abs(e - law.potential(r))) / (law.A0 * law.spacing**3)
    assert force_err < 1e-12, force_err   # measured 1.0e-14
    assert energy_err < 1e-13, energy_err  # measured 4.8e-16
    # and a table of the wrong law is seen: the check can fail
    assert np.max(np.abs(f + 1.001 * law.positional_force(r))) / law.force_scale > 1e-6


def test_clamped16_agrees_with_numba_explicit_at_the_same_dt(runs16):
    lmp, r_l, ne, r_n = runs16
    assert r_l.ok and r_n.ok, (r_l.message, r_n.message)
    assert lmp.stats.steps == ne.stats.steps  # the same steps: uniform h landing on each control instant
    a, b = r_l.samples, r_n.samples
    assert len(a) == len(b) and np.array_equal(a[COL.mode], b[COL.mode])
    peak = float(np.max(np.abs(b[COL.torque])))
    dist = curve_distance(a, b)
    assert dist <= 1e-6, dist  # measured 2.4e-9 (16, 2°, ×100)
    # sample by sample, in time
    assert np.sqrt(np.mean((a[COL.torque].values - b[COL.torque].values) ** 2)) / peak <= 1e-6
    # the ledger: driven work and pair dissipation as numba-explicit integrates them
    w = float(np.max(np.abs(b[COL.W_driven])))
    assert np.max(np.abs(a[COL.W_driven].values - b[COL.W_driven].values)) <= 1e-6 * w
    d_end = float(b[COL.D_pair].iloc[-1])
    assert d_end > 0 and abs(float(a[COL.D_pair].iloc[-1]) - d_end) <= 1e-3 * d_end
    # it closes to the same order as numba-explicit's (both ~1e-9 of the driven work)
    res_l, res_n = (float(np.max(np.abs(s[COL.residual]))) for s in (a, b))
    assert res_l <= max(10 * res_n, 1e-8 * w), (res_l, res_n)


def test_default_dt_follows_the_critical_step_rule(runs16):
    lmp, _, ne, _ = runs16
    # central difference with the lagged damping velocity: numba-explicit's rule for that scheme
    ref = get_backend("numba-explicit")(lmp.model, rho_b=1.0, damping_velocity="lagged")
    ref.prepare()
    assert lmp.dt == pytest.approx(ref.dt, rel=1e-12)
    assert lmp.dt_critical_damped == pytest.approx(ref.dt_critical_damped, rel=1e-12)


def test_two_ranks_give_the_curve_of_one():
    m = clamped(angle=0.5)
    one = get_backend("lammps")(m).run()
    b2 = get_backend("lammps")(m, ranks=2)
    two = b2.run()
    b2._close_engine()
    assert one.ok and two.ok, (one.message, two.message)
    peak = float(np.max(np.abs(one.samples[COL.torque])))
    diff = np.max(np.abs(one.samples[COL.torque].values - two.samples[COL.torque].values))
    # round-off only: the sums over atoms run in another order on two ranks (measured 2e-14)
    assert diff <= 1e-10 * peak, diff / peak
    w = float(np.max(np.abs(one.samples[COL.W_driven])))
    assert np.max(np.abs(one.samples[COL.W_driven].values - two.samples[COL.W_driven].values)) <= 1e-10 * w


@pytest.mark.parametrize("scene,overrides,words", [
    ("reversed-torsion", ("contact.friction_law=elastic-stick",), "contact.friction_law = 'elastic-stick'"),
    ("reversed-torsion", ("material.damping_envelope=step",), "material.damping_envelope = 'step'"),
    ("clamped-torsion", ("material.law=staircase",), "material.law = 'staircase'"),
    ("clamped-torsion", ("material.damping_envelope=step",), "material.damping_envelope = 'step'"),
    ("clamped-torsion", ("environment.gravity_m_s2=9.81",), "environment.gravity_m_s2 = 9.81"),
], ids=["elastic-stick", "socket-step-damping", "staircase", "step-damping", "gravity"])
def test_refuses_what_it_cannot_express_at_prepare(scene, overrides, words):
    m = build_model(load_scene(scene, overrides=list(overrides)), "16")
    b = get_backend("lammps")(m)  # options are fine: the refusal is prepare()'s
    with pytest.raises(BackendError) as err:
        b.prepare()
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("lammps cannot run this scene: ") and words in msg and "allowed" in msg


@pytest.mark.parametrize("option,value,allowed", [("ranks", 0, "an integer ≥ 1"), ("ranks", 1.5, "an integer ≥ 1"),
                                                  ("ranks", "two", "an integer ≥ 1"), ("dt", -1e-7, "a step > 0 s"),
                                                  ("safety", 2.0, "(0, 1]")])
def test_bad_option_names_key_value_and_allowed(option, value, allowed):
    with pytest.raises(BackendError) as err:
        get_backend("lammps")(clamped(), **{option: value})
    msg = str(err.value)
    assert f"option {option} = {value!r}" in msg and allowed in msg and "\n" not in msg


def test_dt_above_the_critical_step_is_refused_with_the_limit():
    b = get_backend("lammps")(clamped(), dt=1e-5)
    with pytest.raises(BackendError, match=r"lammps option dt = 1e-05 s is above the critical step .* allowed: dt ≤"):
        b.prepare()


def test_work_precision_names_the_refusal_and_leaves_lammps_out_of_the_default(tmp_path):
    from macromol.benchmarks.work_precision import _refusal, work_precision

    stick = ("contact.friction_law=elastic-stick",)
    with pytest.raises(ValueError, match=r"^--backends lammps: lammps cannot run this scene: contact.friction_law = 'elastic-stick'"):
        work_precision("reversed-torsion", lattices=("16",), backends=["lammps"], folder=tmp_path / "wp", progress=False,
                       overrides=stick)
    assert _refusal("lammps", "reversed-torsion", ("16",), stick) is not None  # what keeps it out of "every registered one"
    # the socket scene is a full member now (issue 19), and the clamped one
    assert _refusal("lammps", "reversed-torsion", ("16",), ()) is None
    assert _refusal("lammps", "clamped-torsion", ("16",), ()) is None
    assert _refusal("numba-explicit", "reversed-torsion", ("16",), ()) is None


def test_bench_scaling_rows_for_lammps_on_one_and_two_ranks(tmp_path):
    from macromol.benchmarks.scaling import scaling

    out = scaling(["16"], steps=20, repeats=1, folder=tmp_path, progress=False, backends=("lammps",), ranks=(1, 2))
    rows = out["rows"]
    assert [(r["backend"], r["ranks"], r["status"]) for r in rows] == [("lammps", 1, "completed"), ("lammps", 2, "completed")]
    assert all(r["step_us"] > 0 and r["particles"] == 16 for r in rows)
    assert rows[0]["clock"] == "thread CPU" and rows[1]["clock"] == "wall"
    # two ranks: the driver and both MPI processes count in the peak
    assert rows[1]["peak_rss_bytes"] > rows[0]["peak_rss_bytes"]
    assert set(out["fits"]) == {"lammps@1", "lammps@2"}


def test_cli_run_on_two_ranks_writes_its_files(capsys, tmp_path):
    """``macromol run … --backend lammps --option ranks=2 --json``: the user's path, outputs and all."""
    import json

    from macromol.cli import main

    out = tmp_path / "r"
    code = main(["run", "clamped-torsion", "--lattice", "16", "--backend", "lammps", "--option", "ranks=2",
                 "--set", "load.angles_deg=[0.5]", "--time-scale", "100", "--out", str(out), "--json", "--no-progress"])
    stdout, err = capsys.readouterr()
    assert code == 0, err
    summary = json.loads(stdout)
    assert summary["status"] == "completed" and summary["backend"] == "lammps"
    assert abs(summary["energy_residual_rel"]) < 1e-6
    run = json.loads((out / "run.json").read_text())
    assert run["metadata"]["options"]["ranks"] == 2
    assert (out / "samples.parquet").exists() and (out / "state.parquet").exists()


def test_cli_bad_ranks_is_one_line(capsys, tmp_path):
    from macromol.cli import main

    code = main(["run", "clamped-torsion", "--lattice", "16", "--backend", "lammps", "--option", "ranks=-2",
                 "--out", str(tmp_path / "r"), "--no-progress"])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "lammps option ranks = -2 is not allowed: an integer ≥ 1" in err


def test_restart_from_a_mode_end_continues_the_curve():
    """A run restarted from its mode-2 snapshot ends where the uninterrupted one ends."""
    m = clamped(angle=0.5)
    whole = get_backend("lammps")(m).run()
    snap = next(s for s in whole.states if s.kind == "mode_end" and s.mode == 2)
    rest = get_backend("lammps")(m).run(start=snap)
    assert whole.ok and rest.ok, (whole.message, rest.message)
    a = whole.samples[whole.samples[COL.t] >= snap.t - 1e-15]
    b = rest.samples
    peak = float(np.max(np.abs(whole.samples[COL.torque])))
    assert abs(float(a[COL.t].iloc[-1]) - float(b[COL.t].iloc[-1])) < 1e-9
    # the restart state's velocities of the driven layers are set anew at the switch (the
    # core's rule): the curve continues to within the first step's difference
    assert abs(float(a[COL.torque].iloc[-1]) - float(b[COL.torque].iloc[-1])) <= 1e-6 * peak


# ---- the socket scene (grips.kind = 'socket'): contact callback, left rotor -----------------------
def socket(lattice="16", extra=()):
    return build_model(load_scene("reversed-torsion", overrides=list(extra)), lattice)


def _bitten_state(m, speed=0.01, seed=1):
    """A hand-made state: the bar twisted by ±1.3 backlash along its length (its end corners
    penetrate both sockets' faces), jittered, with random velocities of ``speed`` m/s and a moving rotor."""
    rng = np.random.default_rng(seed)
    q, v = m.initial_state()
    n = m.n_free
    pos = q[: 3 * n].reshape(-1, 3).copy()
    ang = m.backlash * 1.3 * (2.0 * pos[:, 0] / m.lattice.length - 1.0)
    y, z = pos[:, 1].copy(), pos[:, 2].copy()
    pos[:, 1], pos[:, 2] = np.cos(ang) * y - np.sin(ang) * z, np.sin(ang) * y + np.cos(ang) * z
    q[: 3 * n] = pos.ravel() + 1e-7 * rng.standard_normal(3 * n)
    v[: 3 * n] = speed * rng.standard_normal(3 * n)
    q[m.rotor_dof], v[m.rotor_dof] = 0.1 * m.backlash, 0.02
    return q, v


def _core_contact(m, q, v, theta_R, omega_R):
    """The core's contact force per particle (N, 3) and its left/right grip torques (Model.evaluate's terms)."""
    from macromol.core.contact import contact_forces

    pos, vel = m.positions(q, theta_R), m.velocities(v, theta_R, omega_R)
    cp, g = m.contacts.particle, m.contacts.grip
    th = np.where(g == 0, q[m.rotor_dof], theta_R)
    om = np.where(g == 0, v[m.rotor_dof], omega_R)
    ct = contact_forces(pos[cp], vel[cp], th, om, m.contacts.local_normal, m.contacts.offset, m.contact)
    F = np.zeros((m.lattice.n, 3))
    np.add.at(F, cp, ct["force"])
    return F, ct


def _lammps_at(m, q, v, theta_R, omega_R, **opts):
    b = get_backend("lammps")(m, **opts)
    b.prepare()
    b._start(q, v, 0.0, theta_R)
    Q, aux = b._measure(theta_R, omega_R)
    return b, Q, aux


def test_socket_scene_builds_with_the_explicit_rule_step():
    m = socket()
    b = get_backend("lammps")(m)
    b.prepare()
    assert b.socket and b.engine.natoms() == m.lattice.n and m.rotor is not None
    # central difference with the lagged damping velocity, contact and rotor modes included
    ref = get_backend("numba-explicit")(m, rho_b=1.0, damping_velocity="lagged")
    ref.prepare()
    assert b.dt == pytest.approx(ref.dt, rel=1e-12)
    # every particle is integrated; no particle is driven (the grips are the callback's faces)
    assert b.engine.compute_scalar("mm_tl") == 0.0 and b.engine.compute_scalar("mm_tr") == 0.0


def test_socket_normal_contact_force_equals_the_core_at_a_hand_made_state():
    """Frictionless: the callback's contact force, torques, energy and Q are Model.evaluate's to round-off."""
    m = socket(extra=("contact.friction=0",))
    q, v = _bitten_state(m)
    theta_R, omega_R = 0.2 * m.backlash, 0.05
    b, Q, aux = _lammps_at(m, q, v, theta_R, omega_R)
    F_ref, ct = _core_contact(m, q, v, theta_R, omega_R)
    g = m.contacts.grip
    assert np.sum(ct["normal_force"] > 0) >= 4  # both sockets bite (8 contacts measured)
    scale = float(np.max(np.abs(F_ref)))
    assert np.max(np.abs(b.contact_forces() - F_ref)) <= 1e-12 * scale  # measured 0
    assert aux[AUX["contact_torque_left"]] == pytest.approx(ct["torque"][g == 0].sum(), rel=1e-12)
    assert aux[AUX["contact_torque_right"]] == pytest.approx(ct["torque"][g == 1].sum(), rel=1e-12)
    assert aux[AUX["U_contact"]] == pytest.approx(ct["energy"].sum(), rel=1e-12)
    ev = m.evaluate(q, v, theta_R, omega_R)
    # the whole generalised force (pair table + damping + contact + rotor): measured 4e-14
    assert np.max(np.abs(Q - ev.force)) <= 1e-10 * float(np.max(np.abs(ev.force)))
    assert aux[AUX["torque"]] == pytest.approx(ev.torque, rel=1e-12)
    assert aux[AUX["U_spring"]] == pytest.approx(ev.energy["spring"], rel=1e-12)
    assert aux[AUX["D_contact_rate"]] == pytest.approx(ev.rates["contact"], rel=1e-9)


def test_socket_friction_is_implicit_on_the_slip_and_tends_to_the_core_law():
    """With friction the callback takes the law at the next midpoint velocity's slip (backward Euler,
    as numba-explicit): at a hand-made state it differs from the core's explicit law by O(h F/m);
    at dt → 0 the difference falls as dt (measured 7.4e-4 at 1e-12 s, 7.4e-5 at 1e-13 s)."""
    m = socket()
    q, v = _bitten_state(m, speed=0.1)
    theta_R, omega_R = 0.2 * m.backlash, 0.05
    F_ref, ct = _core_contact(m, q, v, theta_R, omega_R)
    scale = float(np.max(np.abs(F_ref)))
    errs = []
    for dt in (1e-12, 1e-13):
        b, Q, aux = _lammps_at(m, q, v, theta_R, omega_R, dt=dt, unsafe_dt=True)
        errs.append(float(np.max(np.abs(b.contact_forces() - F_ref))) / scale)
    assert errs[0] < 2e-3 and errs[1] < 2e-4, errs
    assert 5.0 < errs[0] / errs[1] < 20.0, errs  # first order in dt
    # and at the run's own step the implicit slip matters at this (unbalanced) state: the check can fail
    b, Q, aux = _lammps_at(m, q, v, theta_R, omega_R)
    assert float(np.max(np.abs(b.contact_forces() - F_ref))) / scale > 1e-2


def _tiny_socket(extra=()):
    # all nine modes in 5 ms simulated (×10 rate): ~30 000 steps, ~2 s per back end
    return socket(extra=("load.angles_deg=[0.02,-0.015,0.01]", "grips.backlash_deg=0.01", "load.time_scale=10", *extra))


@pytest.mark.parametrize("friction,bound", [("0", 1e-4), ("0.61", 1e-3)], ids=["frictionless", "friction"])
def test_short_socket_run_ledger_closes_like_numba_explicit(friction, bound):
    """Nine modes on 16 (×10, 0.02° after 0.01° backlash): the ledger closes, and the curve is
    numba-explicit's (the same central-difference scheme at the same dt) to its friction's difference."""
    m = _tiny_socket((f"contact.friction={friction}",))
    lmp = get_backend("lammps")(m)
    r_l = lmp.run()
    r_n = get_backend("numba-explicit")(m, rho_b=1.0, damping_velocity="lagged", dt=lmp.dt).run()
    assert r_l.ok and r_n.ok, (r_l.message, r_n.message)
    a, b = r_l.samples, r_n.samples
    assert set(a[COL.mode]) == set(range(1, 10))
    w = float(np.max(np.abs(a[COL.W_driven])))
    res = float(np.max(np.abs(a[COL.residual]))) / w
    # measured: frictionless 1.2e-5 (numba-explicit 1.5e-5), with friction 3.3e-4 (1.6e-4): the
    # friction's power is taken on the present slip while the force is set for the next one
    assert res < bound, res
    res_n = float(np.max(np.abs(b[COL.residual]))) / float(np.max(np.abs(b[COL.W_driven])))
    assert res <= 5.0 * res_n, (res, res_n)  # the same order as the same rule in numba-explicit
    assert float(a[COL.D_grip].iloc[-1]) > 0 and float(a[COL.D_contact].iloc[-1]) > 0
    if friction != "0":
        # friction is most of what the drive put in by the end (measured 92 %)
        assert float(a[COL.D_friction].iloc[-1]) > 0.5 * float(a[COL.W_driven].iloc[-1])
    pl, pn = r_l.summary()["peak_torque_Nm"], r_n.summary()["peak_torque_Nm"]
    assert set(pl) == set(pn) == {"2", "5", "8"}
    for k in pn:  # measured ≤ 2.0e-3 (mode 8 with friction): the two codes' implicit-slip velocities differ
        assert abs(pl[k] - pn[k]) <= 5e-3 * abs(pn[k]), (k, pl[k], pn[k])


def test_socket_refuses_more_than_one_rank():
    b = get_backend("lammps")(socket(), ranks=2)
    with pytest.raises(BackendError, match=r"^lammps option ranks = 2 is not allowed with grips.kind = 'socket' .*: ranks = 1$"):
        b.prepare()


@pytest.mark.slow
def test_socket_short_case_on_16_within_one_percent_of_numba_hht():
    """Issue 19: ``macromol verify``'s short reversed case, lammps at its default dt against numba-hht
    at the agreement check's setting (dt = 1e-5 s): peak torques within 1 % (several minutes)."""
    from macromol.verification.dynamics import SHORT_OVERRIDES, _agreement_setting

    m = socket(extra=SHORT_OVERRIDES)
    r_l = get_backend("lammps")(m).run()
    r_h = get_backend("numba-hht")(m, **_agreement_setting("numba-hht")).run()
    assert r_l.ok and r_h.ok, (r_l.message, r_h.message)
    pl, ph = r_l.summary()["peak_torque_Nm"], r_h.summary()["peak_torque_Nm"]
    assert set(pl) == set(ph) == {"2", "5", "8"}
    rel = {k: abs(pl[k] - ph[k]) / abs(ph[k]) for k in ph}
    dist = curve_distance(r_l.samples, r_h.samples)
    res = {name: float(np.max(np.abs(r.samples[COL.residual]))) / float(np.max(np.abs(r.samples[COL.W_driven])))
           for name, r in (("lammps", r_l), ("numba-hht", r_h))}
    print(f"\nshort case, 16: peaks lammps {pl}, numba-hht {ph}, relative {rel}; curve distance {dist:.3g}; "
          f"ledger residual / max W_driven {res}; wall lammps {r_l.summary()['wall_s']:.1f} s "
          f"({r_l.summary()['steps']} steps), numba-hht {r_h.summary()['wall_s']:.1f} s")
    # measured (verify agreement, 16): peaks within 1.2e-8, 4.5e-8, 5.5e-9; curve distance 8.5e-8
    assert max(rel.values()) <= 1e-2, rel
    assert dist < 1e-2, dist
    assert res["lammps"] < 2e-3, res
