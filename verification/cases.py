"""Cases the report and the checks share: the high-rate window run behind the spectrum (paper Fig. 10)."""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["WindowSpec", "window_overrides"]


@dataclass(frozen=True)
class WindowSpec:
    """The high-rate window run behind the spectrum (paper Fig. 10).

    The nine-mode run is sampled every ``output.sample_angle`` of drive (0.05° = 10 ms at
    5 °/s, i.e. 100 Hz), while the free bar's lowest natural frequency is ≈ 52 kHz: a
    spectrum of those samples is all aliasing. The window run is the same scene with its
    schedule shrunk so that all nine modes fit in a few tens of milliseconds, at the same
    drive rate (so the same impact speed at contact), a fixed HHT step small enough that
    the method's numerical damping is weak below a few hundred kHz, and a sample at every
    ``sample_s``.

    Attributes
    ----------
    first_angle_deg : float
        Magnitude of the first torsion angle; the scene's other angles keep their ratios.
    backlash_deg : float
        Backlash of the window scene (free rotation each way), when the scene has one.
    sample_s : float
        Sample (and control) interval [s].
    dt : float
        Fixed HHT step [s].
    """

    first_angle_deg: float = 0.05
    backlash_deg: float = 0.02
    sample_s: float = 2e-6
    dt: float = 5e-7

    def __post_init__(self):
        for key in ("first_angle_deg", "sample_s", "dt"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"window.{key} = {v!r} is not allowed: a number > 0")
        if not (math.isfinite(self.backlash_deg) and self.backlash_deg >= 0):
            raise ValueError(f"window.backlash_deg = {self.backlash_deg!r} is not allowed: a number ≥ 0")
        if self.dt > self.sample_s:
            raise ValueError(f"window.dt = {self.dt!r} is not allowed: at most window.sample_s = {self.sample_s!r}")


def window_overrides(scene: str, overrides, spec: WindowSpec) -> tuple:
    """Scene overrides of the high-rate window run (see :class:`WindowSpec`).

    Parameters
    ----------
    scene : str
    overrides : sequence of str
        The report's own overrides (kept).
    spec : WindowSpec

    Returns
    -------
    tuple of str
    """
    from ..core import load_scene

    sc = load_scene(scene, overrides=list(overrides))
    angles = [math.degrees(a) for a in sc.load.angles]
    k = spec.first_angle_deg / abs(angles[0])
    rate = sc.load.rate * sc.load.time_scale  # the drive rate the controller uses [rad/s]
    step_deg = math.degrees(rate * spec.sample_s)
    out = [*overrides, "load.angles_deg=[" + ",".join(f"{a * k:.6g}" for a in angles) + "]",
           f"load.control_angle_deg={step_deg:.6g}", f"output.sample_angle_deg={step_deg:.6g}"]
    if sc.grips.backlash > 0:
        out.append(f"grips.backlash_deg={min(spec.backlash_deg, math.degrees(sc.grips.backlash)):.6g}")
    return tuple(out)
