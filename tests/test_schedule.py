"""The nine-mode load schedule and its controller (core/schedule.py, DESIGN §2 "Load schedule"),
driven on a toy bar with backlash and plastic yield whose transmitted torque is known exactly.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from macromol.core.columns import COL

from macromol.core import build_model, load_scene
from macromol.core.schedule import LoadController, ScheduleError, build_segments

DEG = np.pi / 180
ANGLES = (30 * DEG, -20 * DEG, 10 * DEG)


@dataclass
class ToyBar:
    """Rigid-plastic bar in a socket with backlash b: drive angle θ, bar angle β.

    T = K(θ - β - b) for θ - β > b, K(θ - β + b) for θ - β < -b, else 0; the bar yields so that
    |T| ≤ T_yield (β follows the drive once the torque reaches the yield torque).
    ``one_sided`` makes the socket transmit positive torque only (a missing second face).
    """

    backlash: float
    K: float = 1000.0
    T_yield: float = 1000.0 * 2 * DEG
    one_sided: bool = False
    beta: float = 0.0

    def torque(self, theta: float) -> float:
        rel = theta - self.beta
        b = self.backlash
        T = self.K * (rel - b) if rel > b else (self.K * (rel + b) if rel < -b and not self.one_sided else 0.0)
        if T > self.T_yield:
            self.beta = theta - b - self.T_yield / self.K
            T = self.T_yield
        elif T < -self.T_yield:
            self.beta = theta + b + self.T_yield / self.K
            T = -self.T_yield
        return T


@dataclass
class Run:
    modes: list = field(default_factory=list)  # visited modes, in order
    segments: list = field(default_factory=list)  # (mode, t0, t1, theta0, theta1, T at end)
    steps: int = 0
    state: object = None


def drive(controller: LoadController, bar: ToyBar, max_steps: int = 200_000) -> Run:
    """Advance control instant by control instant, as a back end does."""
    run = Run()
    state = controller.initial_state()
    t = 0.0
    run.modes.append(controller.mode(state))
    bar.torque(controller.drive(state, t)[0])
    while not state.finished:
        t = controller.next_control_time(state, t)
        theta, _ = controller.drive(state, t)
        T = bar.torque(theta)
        new = controller.update(state, t, T, T)
        if new.index != state.index:
            run.segments.append((controller.mode(state), state.t0, t, state.theta0, new.theta0, T))
            if not new.finished:
                run.modes.append(controller.mode(new))
        state = new
        run.steps += 1
        assert run.steps < max_steps, "controller never finished"
    run.state = state
    return run


def make_controller(segments, theta_start=0.0, rate=5 * DEG, control_angle=0.01 * DEG, threshold=1e-3):
    return LoadController(segments=segments, rate=rate, control_interval=control_angle / rate,
                          contact_torque=threshold, zero_torque=threshold, theta_start=theta_start)


# ------------------------------------------------------------------ the reversed schedule
@pytest.fixture(scope="module")
def reversed_run():
    b = 3 * DEG
    ctl = make_controller(build_segments("reversed", ANGLES, initial_backlash=True))
    bar = ToyBar(backlash=b)
    return ctl, bar, drive(ctl, bar)


def test_reversed_schedule_visits_modes_1_to_9_in_order(reversed_run):
    ctl, bar, run = reversed_run
    assert run.modes == [1, 2, 3, 4, 5, 6, 7, 8, 9]
    assert [s[0] for s in run.segments] == [1, 2, 3, 4, 5, 6, 7, 8, 9]
    assert run.state.finished
    # finished: the drive holds still
    assert ctl.drive(run.state, run.state.t0 + 1.0) == (run.state.theta0, 0.0)


@pytest.mark.parametrize("mode,angle", [(2, 30.0), (5, -20.0), (8, 10.0)], ids=["mode2", "mode5", "mode8"])
def test_torsion_modes_turn_exactly_their_angle_past_contact(reversed_run, mode, angle):
    ctl, bar, run = reversed_run
    seg = {s[0]: s for s in run.segments}
    m, t0, t1, th0, th1, T_end = seg[mode]
    assert th1 - th0 == pytest.approx(angle * DEG, rel=1e-13, abs=1e-15)
    assert t1 - t0 == pytest.approx(abs(angle) * DEG / ctl.rate, rel=1e-12)
    # the segment started at contact: the previous mode ended with the grip biting
    prev = seg[mode - 1]
    assert np.sign(angle) * prev[5] >= ctl.contact_torque


def test_contact_detected_within_one_control_interval(reversed_run):
    ctl, bar, run = reversed_run
    seg = {s[0]: s for s in run.segments}
    step = ctl.rate * ctl.control_interval
    b, K = bar.backlash, bar.K
    # mode 1 from the centred position: the geometric contact is at θ = b (+ threshold/K)
    th1 = seg[1][4]
    onset = b + ctl.contact_torque / K
    assert onset - 1e-12 <= th1 < onset + step + 1e-12


def test_unloading_ends_when_torque_returns_to_zero(reversed_run):
    ctl, bar, run = reversed_run
    seg = {s[0]: s for s in run.segments}
    step = ctl.rate * ctl.control_interval
    for mode, direction in ((3, -1), (6, +1), (9, -1)):
        m, t0, t1, th0, th1, T_end = seg[mode]
        # the curve torque has fallen to the zero threshold: -direction·T ≤ threshold
        assert -direction * T_end <= ctl.zero_torque
        # and within one control step of it: the elastic unloading is T_yield/K of drive
        assert abs(th1 - th0) == pytest.approx(bar.T_yield / bar.K, abs=step + 1e-12)


def test_backlash_mode_waits_for_contact_in_its_own_direction():
    # A zero-torque threshold above the contact threshold ends the unloading while the grip
    # still pushes the old way (T > contact threshold). The backlash mode that follows must
    # not take that for contact: it drives on through the whole free play to the other face.
    b, K = 3 * DEG, 1000.0
    zero, contact = K * 0.1 * DEG, 1e-3
    segs = build_segments("reversed", ANGLES, initial_backlash=True)
    ctl = LoadController(segments=segs, rate=5 * DEG, control_interval=0.01 * DEG / (5 * DEG),
                         contact_torque=contact, zero_torque=zero)
    run = drive(ctl, ToyBar(backlash=b, K=K))
    assert run.modes == [1, 2, 3, 4, 5, 6, 7, 8, 9]
    seg = {s[0]: s for s in run.segments}
    step = ctl.rate * ctl.control_interval
    assert seg[3][5] > contact  # unloading ended with the old contact still loaded
    for mode in (4, 7):
        turned = abs(seg[mode][4] - seg[mode][3])
        # remaining elastic unload (≤ zero/K) + the free play 2b + the contact threshold
        assert 2 * b < turned <= 2 * b + (zero + contact) / K + 2 * step, (mode, np.degrees(turned))
        assert np.sign(seg[mode + 1][4] - seg[mode + 1][3]) * seg[mode][5] >= contact


# ------------------------------------------------------------------ other schedules
def test_one_way_instron_is_mode_2_only():
    segs = build_segments("one-way", (30 * DEG,), initial_backlash=False, unload=False)
    b = 3 * DEG
    ctl = make_controller(segs, theta_start=b)  # starts at contact onset (the toy's free play is ±b)
    run = drive(ctl, ToyBar(backlash=b))
    assert run.modes == [2]
    assert run.segments[0][4] - run.segments[0][3] == pytest.approx(30 * DEG, rel=1e-13)
    assert run.state.finished


def test_one_way_with_backlash_and_unloading_is_modes_1_2_3():
    segs = build_segments("one-way", (30 * DEG,), initial_backlash=True, unload=True)
    run = drive(make_controller(segs), ToyBar(backlash=3 * DEG))
    assert run.modes == [1, 2, 3]
    assert run.state.finished


def test_glued_reversed_schedule_skips_backlash_modes():
    segs = build_segments("reversed", ANGLES, initial_backlash=True, glued=True)
    run = drive(make_controller(segs), ToyBar(backlash=0.0))
    assert run.modes == [2, 3, 5, 6, 8, 9]
    seg = {s[0]: s for s in run.segments}
    for mode, angle in ((2, 30), (5, -20), (8, 10)):
        assert seg[mode][4] - seg[mode][3] == pytest.approx(angle * DEG, rel=1e-13)


@pytest.mark.parametrize("scene,modes", [
    ("reversed-torsion", [1, 2, 3, 4, 5, 6, 7, 8, 9]),
    ("one-way-torsion", [2]),
    ("clamped-torsion", [2, 3]),
], ids=["reversed", "one-way", "clamped"])
def test_bundled_scene_schedules(scene, modes):
    m = build_model(load_scene(scene), "16")
    assert [s.mode for s in m.controller.segments] == modes
    if scene == "one-way-torsion":
        # no initial backlash: bar and drive start in contact (free play 2·backlash, the bar
        # turned by one backlash in each socket)
        assert m.controller.theta_start == pytest.approx(2 * m.backlash, rel=1e-15)
        assert m.initial_rotation == pytest.approx(m.backlash, rel=1e-15)


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize("case", ["mode1-no-socket", "mode4-one-sided-socket"])
def test_contact_never_reached_raises_schedule_error(case):
    segs = build_segments("reversed", ANGLES, initial_backlash=True)
    ctl = make_controller(segs, control_angle=0.1 * DEG)
    if case == "mode1-no-socket":
        bar, mode = ToyBar(backlash=400 * DEG), 1  # never touches within half a turn
    else:
        bar, mode = ToyBar(backlash=3 * DEG, one_sided=True), 4  # no face on the reverse side
    with pytest.raises(ScheduleError) as info:
        drive(ctl, bar)
    msg = str(info.value)
    assert f"mode {mode} " in msg
    assert "contact" in msg
    assert "grips.backlash_deg" in msg and "load.contact_torque_Nm" in msg  # the hint: what to check


def test_schedule_error_is_raised_just_past_the_limit():
    segs = build_segments("reversed", ANGLES, initial_backlash=True)
    ctl = make_controller(segs, control_angle=0.1 * DEG)
    state = ctl.initial_state()
    t_limit = ctl.max_segment_angle / ctl.rate
    # at the limit: still waiting, no error
    assert ctl.update(state, t_limit, 0.0, 0.0) == state
    with pytest.raises(ScheduleError, match="mode 1"):
        ctl.update(state, t_limit * (1 + 1e-9), 0.0, 0.0)


# ------------------------------------------------------------------ issue 16: start in contact
def test_contact_is_the_torque_through_the_bar_not_the_drive_torque():
    """A backlash mode ends when torque reaches the fixed grip through the bar. The drive
    torque alone (pushing the free bar's inertia across the free play) is not contact: with
    A0 = 266 GPa it crossed the threshold 0.17° early and left a spurious residual twist."""
    segs = build_segments("one-way", (30 * DEG,), initial_backlash=True, unload=True)
    ctl = make_controller(segs, threshold=1.0)
    state = ctl.initial_state()
    t = ctl.control_interval
    assert ctl.update(state, t, torque=0.0, drive_torque=10.0) == state  # drive pushes, bar free
    assert ctl.update(state, t, torque=-10.0, drive_torque=10.0) == state  # wrong direction
    assert ctl.update(state, t, torque=1.0, drive_torque=0.0).index == 1  # torque reached the left grip


def _side_penetrations(m, q, theta_R):
    """Largest penetration δ of the side-face rows of each grip at (q, θ_R), in units of l."""
    from macromol.core.contact import face_normals

    pos = m.positions(q, theta_R)
    c = m.contacts
    from macromol.core.grips import SIDE_FACES

    side = np.isin(c.face, SIDE_FACES)
    th = np.where(c.grip == 0, m.left_angle(q), theta_R)
    e, _ = face_normals(c.local_normal, th)
    delta = np.einsum("ij,ij->i", e, pos[c.particle]) + m.contact.radius - c.offset
    return [float(delta[side & (c.grip == g)].max()) / m.lattice.spacing for g in (0, 1)]


@pytest.mark.parametrize("sign", [1, -1], ids=["positive", "negative"])
def test_no_initial_backlash_starts_in_contact_with_both_grips(sign):
    m = build_model(load_scene("one-way-torsion", overrides=[f"load.angles_deg=[{30 * sign}]"]), "16")
    q, v = m.initial_state()
    left, right = _side_penetrations(m, q, m.controller.theta_start)
    # both sockets touch the bar's corners exactly (δ = 0 to round-off), none penetrates
    assert abs(left) < 1e-12 and abs(right) < 1e-12
    # and the start is still an equilibrium: a rigid rotation changes no pair distance
    ev = m.evaluate(q, v, m.controller.theta_start, 0.0)
    assert np.max(np.abs(ev.force)) <= 1e-13 * m.law.force_scale
    # a further 0.001° of drive meets the bar at once: no free play left at the drive
    ev = m.evaluate(q, v, m.controller.theta_start + sign * 1e-3 * DEG, 0.0)
    assert sign * ev.contact_torque[1] < 0.0  # the bar resists the drive


def test_curve_twist_counts_from_contact_when_the_run_starts_in_contact():
    import pandas as pd

    from macromol.core.curves import curve_figures, remove_backlash

    b2 = 6 * DEG  # the free play at t = 0: twist starts there, in contact
    tw = b2 + np.array([0.0, 10.0, 20.0, 30.0, 15.0, 0.5]) * DEG
    df = pd.DataFrame({COL.t: np.arange(6.0), COL.theta_R: tw, COL.theta_L: 0.0, COL.twist: tw,
                       COL.torque: [0.0, 1.0, 2.0, 3.0, 1.0, 0.0], COL.mode: [2, 2, 2, 2, 3, 3]})
    nb = remove_backlash(df)
    np.testing.assert_allclose(np.degrees(nb[COL.twist_nb]), [0.0, 10.0, 20.0, 30.0, 15.0, 0.5], atol=1e-12)
    assert curve_figures(df)["residual_twist_deg"][3] == pytest.approx(0.5, abs=1e-12)


@pytest.fixture(scope="module")
def one_way_runs():
    """One-way +30° and back on 16 (elastic): started in contact, and with the initial backlash."""
    from macromol.backends import get_backend

    out = {}
    for name, extra in (("contact", ()), ("soft-backlash", ("material.A0_GPa=266", "load.initial_backlash=true"))):
        m = build_model(load_scene("one-way-torsion", overrides=["load.unload=true", *extra]), "16")
        res = get_backend("numba-hht")(m).run()
        assert res.ok, res.message
        out[name] = res.summary()
    return out


def test_one_way_started_in_contact_turns_30_degrees_past_contact(one_way_runs):
    s = one_way_runs["contact"]
    # elastic: back to zero torque at the contact point (old code: 6.00°, the free play)
    assert abs(s["residual_twist_deg"]["3"]) < 0.005
    # the same 30° past contact as mode 2 of the reversed scene (2 997.2 N·m; old: 2 679)
    assert s["peak_torque_Nm"]["2"] == pytest.approx(2997.2, rel=2e-3)


def test_soft_material_leaves_no_residual_from_early_contact(one_way_runs):
    # A0 = 266 GPa, 60× softer than the default: the old drive-torque contact fired 0.17°
    # early; now the residual is the control resolution (0.01°) at most
    assert abs(one_way_runs["soft-backlash"]["residual_twist_deg"]["3"]) < 0.015
