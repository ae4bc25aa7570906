"""The back-end interface, the Numba back ends and the run loop, checked against the core.

Runs are short (clamped or one-way torsion by a degree or two, time-scaled) so the whole
file stays fast; every back end is taken from the one registry.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from macromol.core.columns import COL

from macromol.backends import BACKENDS, BackendError, get_backend
from macromol.backends.base import SAMPLE_COLUMNS, Capabilities
from macromol.runfiles import RunResult, RunWriter
from macromol.core import build_model, load_scene

NUMBA_BACKENDS = [name for name in BACKENDS if name.startswith("numba-")]


def small_model(scene="clamped-torsion", lattice="16", angle=1.0, time_scale=20.0, extra=()):
    overrides = [f"load.angles_deg=[{angle}]", f"load.time_scale={time_scale}", *extra]
    return build_model(load_scene(scene, overrides=overrides), lattice)


@pytest.fixture(scope="module")
def clamped16():
    return small_model()


def test_registry_is_the_one_list():
    assert {"numba-hht", "numba-explicit"} <= set(BACKENDS)
    for name, cls in BACKENDS.items():
        assert cls.name == name
        assert isinstance(cls.capabilities, Capabilities)
        assert cls.capabilities.knob in cls.options, f"{name}: its accuracy knob must be an option"


@pytest.mark.parametrize("name", sorted(BACKENDS), ids=str)
def test_unknown_option_is_an_error(name, clamped16):
    with pytest.raises(BackendError, match=r"unknown option 'dtt'.*allowed"):
        get_backend(name)(clamped16, dtt=1e-6)


def test_unknown_backend_suggests():
    with pytest.raises(BackendError, match="did you mean 'numba-hht'"):
        get_backend("numba-hhtt")


@pytest.mark.parametrize("name,option,value", [("numba-hht", "alpha", -0.5), ("numba-hht", "tol", 0.0),
                                               ("numba-explicit", "rho_b", 0.1), ("numba-explicit", "dt", -1.0)],
                         ids=["hht-alpha", "hht-tol", "explicit-rho", "explicit-dt"])
def test_bad_option_value_names_option_value_and_range(name, option, value, clamped16):
    with pytest.raises(BackendError) as err:
        get_backend(name)(clamped16, **{option: value})
    msg = str(err.value)
    assert option in msg and repr(value) in msg and "allowed" in msg


def test_explicit_refuses_dt_above_critical_with_the_critical_value(clamped16):
    b = get_backend("numba-explicit")(clamped16, dt=1e-5)
    with pytest.raises(BackendError) as err:
        b.prepare()
    assert "critical step" in str(err.value) and "--unsafe-dt" in str(err.value)


@pytest.fixture(scope="module")
def hht_run(clamped16):
    return get_backend("numba-hht")(clamped16, dt=2e-5).run()


@pytest.fixture(scope="module")
def explicit_run(clamped16):
    return get_backend("numba-explicit")(clamped16).run()


@pytest.mark.parametrize("which", ["hht", "explicit"])
def test_run_completes_with_every_column(which, hht_run, explicit_run):
    r = hht_run if which == "hht" else explicit_run
    assert r.ok, r.message
    assert list(r.samples.columns) == list(SAMPLE_COLUMNS)
    assert r.modes_seen() == [2, 3]
    assert np.all(np.isfinite(r.samples.drop(columns=[COL.mode]).to_numpy()))
    st = r.statistics
    assert st["steps"] > 0 and st["force_evaluations"] >= st["steps"] and st["wall_s"] > 0


def test_hht_and_explicit_agree_on_the_clamped_curve(hht_run, explicit_run):
    from macromol.core.curves import curve_distance

    assert curve_distance(hht_run.samples, explicit_run.samples) < 5e-3
    peak_h = hht_run.summary()["peak_torque_Nm"]["2"]
    peak_e = explicit_run.summary()["peak_torque_Nm"]["2"]
    assert peak_h == pytest.approx(peak_e, rel=5e-3)


def test_static_stiffness_matches_a_linear_solve(hht_run, clamped16):
    """The clamped curve's initial slope equals the static stiffness from K (quasi-static run)."""
    import scipy.sparse.linalg as spla

    m = clamped16
    K, _ = m.rest_matrices(include_contact=False)
    # prescribed rotation of the right glued layer by θ: the load on the free DOF is
    # -K_fg u_g; solve with the full stiffness by finite differences of the force instead
    theta = math.radians(0.01)
    q0, v0 = m.initial_state()
    Q = m.evaluate(q0, v0, theta, 0.0).force
    u = spla.spsolve(K.tocsc(), Q)
    T = m.evaluate(q0 + u, v0, theta, 0.0).torque
    s = hht_run.samples
    early = s[(s[COL.mode] == 2) & (s[COL.theta_R] > 0) & (s[COL.theta_R] < math.radians(0.2))]
    slope = np.polyfit(early[COL.theta_R], early[COL.torque], 1)[0]
    assert slope == pytest.approx(T / theta, rel=2e-3)


def contact_model():
    """Socket grips, small backlash, 2° of torsion and unloading: contact, friction, spring-back."""
    return small_model(scene="one-way-torsion", angle=2.0, time_scale=50.0,
                       extra=["load.unload=true", "grips.backlash_deg=0.5"])


def test_hht_energy_residual_falls_as_dt_falls():
    """HHT's residual is its own numerical dissipation: it must fall with the step
    (clamped 1°, measured 2.7e-6, 9.8e-7, 1.7e-7 at dt = 4e-5, 2e-5, 1e-5 s)."""
    m = small_model()
    res = []
    for dt in (4e-5, 2e-5, 1e-5):
        r = get_backend("numba-hht")(m, dt=dt).run()
        assert r.ok, r.message
        res.append(r.energy_residual_rel())
    assert res[0] > 2.0 * res[1] > 4.0 * res[2], res


def test_explicit_energy_residual_falls_as_dt_falls():
    """With damping at the lagged midpoint velocity the ledger residual is first order:
    measured 1.2e-5, 5.9e-6, 2.5e-6 of the driven work at dt = 1e-7, 5e-8, 2.5e-8 s. With
    the default extrapolated damping velocity it is 3.2e-8, 4.2e-9, 4.0e-7: at that floor
    it no longer falls steadily (contact onset and stick/slip set it), so the criterion is
    the floor."""
    m = contact_model()
    res = {"lagged": [], "extrapolated": []}
    for rule in res:
        for dt in (1e-7, 5e-8, 2.5e-8):
            r = get_backend("numba-explicit")(m, dt=dt, damping_velocity=rule).run()
            assert r.ok, r.message
            assert r.samples[COL.D_friction].iloc[-1] > 0.01 * r.samples[COL.W_driven].max()
            res[rule].append(r.energy_residual_rel())
    lag = res["lagged"]
    assert lag[0] > 1.5 * lag[1] > 2.25 * lag[2], lag
    assert lag[0] < 1e-4
    assert max(res["extrapolated"]) < 1e-6 < min(lag), res


def test_compiled_and_reference_evaluators_give_the_same_run():
    m = small_model(angle=0.5, time_scale=50.0)
    a = get_backend("numba-hht")(m, dt=5e-5).run()
    b = get_backend("numba-hht")(m, dt=5e-5, evaluator="reference").run()
    np.testing.assert_allclose(a.samples[COL.torque], b.samples[COL.torque], rtol=1e-9, atol=1e-9 * a.samples[COL.torque].abs().max())


def test_unsafe_dt_diverges_with_time_quantity_and_hint(tmp_path):
    m = small_model(angle=1.0, time_scale=50.0)
    b = get_backend("numba-explicit")(m, unsafe_dt=True, dt=3.0 * m.critical_time_step()["critical_dt"])
    writer = RunWriter(tmp_path / "run", b)
    r = b.run(sink=writer)
    assert r.status == "diverged"
    assert "at t = " in r.message and "smaller dt" in r.message
    assert len(r.samples) >= 1  # what was computed is kept
    on_disk = json.loads((tmp_path / "run" / "run.json").read_text())
    assert on_disk["status"] == "diverged"


def test_writer_keeps_finished_work_of_a_stopped_run(tmp_path):
    m = small_model(scene="reversed-torsion", lattice="16", angle=None, time_scale=1.0) if False else \
        build_model(load_scene("reversed-torsion"), "16")
    b = get_backend("numba-hht")(m)
    writer = RunWriter(tmp_path / "r", b)
    r = b.run(sink=writer, max_wall_s=1.5)
    assert r.status == "wall-limit" and "kept" in r.message
    back = RunResult.load(tmp_path / "r")
    assert len(back.samples) == len(r.samples) > 1
    pd.testing.assert_frame_equal(back.samples, r.samples, check_dtype=False)


def test_explicit_friction_matches_hht_in_socket_contact():
    """Socket grips with friction: the explicit back end's implicit-on-slip friction gives the
    curve of the implicit back end (friction is in stick most of the time here)."""
    from macromol.core.curves import curve_distance

    m = contact_model()
    h = get_backend("numba-hht")(m, tol=1e-6).run()
    e = get_backend("numba-explicit")(m).run()
    assert h.ok and e.ok, (h.message, e.message)
    assert h.samples[COL.D_friction].iloc[-1] > 0 and e.samples[COL.D_friction].iloc[-1] > 0
    assert curve_distance(h.samples, e.samples) < 2e-3
    assert e.summary()["residual_twist_deg"]["3"] == pytest.approx(h.summary()["residual_twist_deg"]["3"], abs=2e-3)
    assert e.samples[COL.D_friction].iloc[-1] == pytest.approx(h.samples[COL.D_friction].iloc[-1], rel=0.05)


def test_progress_bar_survives_a_run_longer_than_its_estimate(monkeypatch, capsys):
    """The bar's total is an estimate; a run that outlasts it grows the total (tqdm drops a
    total below n, and the bar format then failed with a TypeError)."""
    from macromol.backends import sinks

    # tqdm drops the total once n ≥ total + 0.5 (in the bar's unit, s): 0.6 s simulated
    monkeypatch.setattr(sinks, "estimated_duration", lambda model: 0.06)
    monkeypatch.setattr(sinks.ProgressBar, "update", _update_every_call(sinks.ProgressBar.update))
    r = get_backend("numba-hht")(small_model(angle=3.0, time_scale=1.0)).run(progress=True)
    assert r.ok, r.message
    assert "sim" in capsys.readouterr().err


def _update_every_call(update):
    def every_call(self, t, mode, steps):
        self._last_ui = -1e9  # no redraw throttling: every update draws
        return update(self, t, mode, steps)

    return every_call


def test_a_restart_closes_its_own_energy_ledger():
    """The first sample of a restart is taken at its own start time: its drive angle sets the
    ledger's reference energies (sampled at t = 0, a restart's residual was ~44× the driven work)."""
    from macromol.backends import get_backend
    from macromol.core.model import build_model
    from macromol.core.scene import load_scene

    m = build_model(load_scene("clamped-torsion", ["load.angles_deg=[0.5]", "load.time_scale=10"]))
    first = get_backend("numba-hht")(m)
    assert first.run().ok
    again = get_backend("numba-hht")(m).run(start=first.snapshots[0])
    assert again.ok, again.message
    assert abs(again.samples["theta_R_rad"].iloc[0] - first.snapshots[0].theta_R) < 1e-12
    assert again.energy_residual_rel() < 1e-3


def test_every_back_end_takes_the_contract_s_run_arguments():
    """A back end that overrides ``run`` (scipy's, for its wall limit between solver steps)
    takes every argument of :meth:`Backend.run`, with its default: the CLI passes them all
    (``resume_every_s`` was once refused by scipy's override)."""
    import inspect

    from macromol.backends import BACKENDS, Backend

    base = inspect.signature(Backend.run).parameters
    for name, cls in BACKENDS.items():
        params = inspect.signature(cls.run).parameters
        for arg, p in base.items():
            assert arg in params, (name, arg)
            assert params[arg].default == p.default, (name, arg)
