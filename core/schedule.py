"""The nine-mode reversed-torsion load schedule and its controller (paper, mode list).

Contract: a schedule is a tuple of :class:`Segment` s — constant drive rate, one end
condition each ("contact", "angle" past the segment start, "zero_torque"). "Contact" and
"zero torque" are state conditions, not known times, so :class:`LoadController` samples
them at fixed control instants, like a real machine's controller; an "angle" end is a known
time and is hit exactly. Back ends advance the state from one control instant to the next.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MODE_NAMES", "Segment", "build_segments", "ControllerState", "LoadController", "ScheduleError"]

MODE_NAMES = {
    1: "original backlash",
    2: "torsion",
    3: "unloading",
    4: "backlash",
    5: "reverse torsion",
    6: "unloading",
    7: "backlash",
    8: "re-torsion",
    9: "unloading",
}


class ScheduleError(RuntimeError):
    """A segment could not reach its end condition (it would turn the grip forever)."""


@dataclass(frozen=True)
class Segment:
    """One mode of the load schedule: drive ``direction`` (±1) until ``end`` is met.

    ``end`` is "contact" (the curve torque, the torque that reaches the fixed grip through
    the bar, reaches the contact threshold in the drive direction),
    "angle" (the drive has turned ``angle`` [rad] since the segment started) or
    "zero_torque" (the curve torque has fallen to the zero threshold).
    """

    mode: int
    direction: int
    end: str
    angle: float = 0.0

    @property
    def name(self) -> str:
        return MODE_NAMES[self.mode]


def build_segments(schedule: str, angles, initial_backlash: bool, unload: bool = True, glued: bool = False):
    """The segments of the "reversed" (nine modes) or "one-way" (INSTRON: mode 2) schedule.

    Reversed, paper: 1 backlash (optional) → 2 torsion → 3 unloading → 4 backlash →
    5 opposite torsion → 6 unloading → 7 backlash → 8 torsion → 9 unloading. Torsion
    angles count from the moment of contact. With glued grips there is no backlash: modes
    1, 4 and 7 are left out and each torsion counts from the end of the unloading before it.
    """
    angles = [float(a) for a in angles]
    segs = []
    if schedule == "reversed":
        if len(angles) != 3:
            raise ValueError(f"load.angles = {angles!r}: the reversed schedule needs 3 angles")
        a1, a2, a3 = angles
        d1, d2, d3 = (int(np.sign(a)) for a in angles)
        if initial_backlash and not glued:
            segs.append(Segment(1, d1, "contact"))
        segs.append(Segment(2, d1, "angle", abs(a1)))
        segs.append(Segment(3, -d1, "zero_torque"))
        if not glued:
            segs.append(Segment(4, -d1, "contact"))
        segs.append(Segment(5, d2, "angle", abs(a2)))
        segs.append(Segment(6, -d2, "zero_torque"))
        if not glued:
            segs.append(Segment(7, -d2, "contact"))
        segs.append(Segment(8, d3, "angle", abs(a3)))
        segs.append(Segment(9, -d3, "zero_torque"))
    elif schedule == "one-way":
        if len(angles) != 1:
            raise ValueError(f"load.angles = {angles!r}: the one-way schedule needs 1 angle")
        d1 = int(np.sign(angles[0]))
        if initial_backlash and not glued:
            segs.append(Segment(1, d1, "contact"))
        segs.append(Segment(2, d1, "angle", abs(angles[0])))
        if unload:
            segs.append(Segment(3, -d1, "zero_torque"))
    else:
        raise ValueError(f"load.schedule = {schedule!r}; allowed: 'reversed', 'one-way'")
    for sg in segs:
        if sg.direction == 0:
            raise ValueError(f"load.angles = {angles!r}: every angle must be non-zero")
    return tuple(segs)


@dataclass(frozen=True)
class ControllerState:
    """Where the schedule is: segment ``index``, its start time and drive angle, finished flag."""

    index: int
    t0: float
    theta0: float
    finished: bool = False


@dataclass(frozen=True)
class LoadController:
    """Samples the end conditions at fixed control instants and drives the right grip.

    Parameters
    ----------
    segments : tuple of Segment
    rate : float
        Drive rate [rad/s] (already multiplied by any time scale).
    control_interval : float
        Time between control instants [s].
    contact_torque, zero_torque : float
        Thresholds [N·m] of the "contact" and "zero_torque" conditions.
    theta_start : float
        Drive angle at t = 0 [rad].
    max_segment_angle : float
        A "contact" or "zero_torque" segment that turns further than this raises
        :class:`ScheduleError` instead of turning forever.
    """

    segments: tuple
    rate: float
    control_interval: float
    contact_torque: float
    zero_torque: float
    theta_start: float = 0.0
    max_segment_angle: float = np.pi

    def initial_state(self) -> ControllerState:
        return ControllerState(0, 0.0, self.theta_start, finished=not self.segments)

    def segment(self, state: ControllerState) -> Segment:
        return self.segments[min(state.index, len(self.segments) - 1)]

    def mode(self, state: ControllerState) -> int:
        return self.segment(state).mode

    def drive(self, state: ControllerState, t: float):
        """Drive angle and rate (θ_R, ω_R) at time t inside the current segment."""
        if state.finished:
            return state.theta0, 0.0
        omega = self.segment(state).direction * self.rate
        return state.theta0 + omega * (t - state.t0), omega

    def angle_end_time(self, state: ControllerState) -> float:
        """The time the current segment reaches its angle (its end, for an "angle" segment).

        Parameters
        ----------
        state : ControllerState
            The controller's position in the schedule.

        Returns
        -------
        float
            Segment start time + its angle / the drive rate [s].
        """
        seg = self.segment(state)
        return state.t0 + seg.angle / self.rate

    def next_control_time(self, state: ControllerState, t: float) -> float:
        """The next control instant after t (an "angle" end is hit exactly)."""
        t_next = t + self.control_interval
        if not state.finished and self.segment(state).end == "angle":
            t_next = min(t_next, self.angle_end_time(state))
        return t_next

    def update(self, state: ControllerState, t: float, torque: float, drive_torque: float) -> ControllerState:
        """Apply the current segment's end condition at control instant t.

        ``torque`` is the curve torque (left element), ``drive_torque`` the torque the drive
        applies to the right grip; both positive for positive twist.
        """
        if state.finished:
            return state
        seg = self.segment(state)
        theta, _ = self.drive(state, t)
        turned = abs(theta - state.theta0)
        if seg.end == "angle":
            done = t >= self.angle_end_time(state) - 1e-12 * max(1.0, abs(t))
            if done:  # land exactly on the target angle
                theta = state.theta0 + seg.direction * seg.angle
        elif seg.end == "contact":
            # the free play is taken up when torque reaches the fixed grip through the bar, as
            # a machine's load cell sees it; the drive torque also carries the inertia of the
            # free bar pushed across the backlash, which does not scale with the material's
            # stiffness: with A0 = 266 GPa it crossed the (stiffness-scaled) threshold 0.17°
            # before the bar touched the left socket (issue 16)
            done = seg.direction * torque >= self.contact_torque
        elif seg.end == "zero_torque":
            done = -seg.direction * torque <= self.zero_torque
        else:  # pragma: no cover - build_segments only makes the three kinds
            raise ValueError(f"segment end = {seg.end!r}")
        if not done:
            if seg.end != "angle" and turned > self.max_segment_angle:
                cond = "contact" if seg.end == "contact" else "zero torque"
                raise ScheduleError(
                    f"mode {seg.mode} ({seg.name}) turned the drive {np.degrees(turned):.1f}° at t = {t:.6g} s "
                    f"without reaching {cond} (torque {torque:.4g} N·m, drive torque {drive_torque:.4g} N·m); "
                    f"check load.contact_torque_Nm / load.zero_torque_Nm and grips.backlash_deg"
                )
            return state
        nxt = state.index + 1
        return ControllerState(nxt, t, theta, finished=nxt >= len(self.segments))
