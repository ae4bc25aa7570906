"""What a run shows while it goes, apart from its files: the progress bar and the long-run notices.

The run loop (``driver.py``) calls them at every control instant; the file sink, which keeps
the run's files current, is :class:`macromol.runfiles.RunWriter`.
"""
from __future__ import annotations

import math
import threading
import time

from ..core.schedule import MODE_NAMES
from ..core.units import format_duration as _duration
from ..progress import progress_bar

__all__ = ["ProgressBar", "ProjectionNotices", "estimated_duration", "PROJECT_AT_S", "LONG_RUN_NOTICE_S"]

#: the projected wall time of a run is measured at these wall times, and said when it exceeds
#: LONG_RUN_NOTICE_S (issue 21: load.rate_deg_s = 1e-6 ran for a projected 25 h silently); said
#: again when it has more than doubled since (the first steps are cheap: at 1e-6 °/s the
#: projection at 3 s was 32 min, the run's true pace 23 h)
PROJECT_AT_S = (3.0, 30.0, 300.0)
LONG_RUN_NOTICE_S = 600.0


class ProgressBar:
    """tqdm bar over simulated time with the current mode and steps/s; silent when disabled.

    Parameters
    ----------
    enabled : bool
        Draw it (``Backend.run(progress=True)``).
    model : macromol.core.Model
        Its schedule sets the bar's total (:func:`estimated_duration`, grown when short).
    backend : macromol.backends.base.Backend
        Its name is the bar's label.
    """

    def __init__(self, enabled: bool, model, backend):
        self.bar = None
        self._t0 = time.perf_counter()
        self._last_ui = 0.0
        if not enabled:
            return
        self.total = estimated_duration(model)
        self.bar = progress_bar(True, total=self.total, unit="s", unit_scale=False, desc=f"{backend.name}",
                                bar_format="{desc}: {percentage:3.0f}%|{bar}| t={n:.4g}/{total:.4g} s sim [{elapsed}<{remaining}{postfix}]")
        self._last = 0.0

    def update(self, t, mode, steps):
        """Move the bar to simulated time ``t`` (at most five redraws a second)."""
        if self.bar is None:
            return
        now = time.perf_counter()
        if now - self._last_ui < 0.2:  # redraw at most five times a second
            return
        self._last_ui = now
        if t > self.bar.total:  # the estimate was short: grow it (tqdm drops a total below n)
            self.bar.total = 1.1 * t
        self.bar.n = t
        rate = steps / max(now - self._t0, 1e-9)
        self.bar.set_postfix_str(f"mode {mode} ({MODE_NAMES[mode]}), {rate:,.0f} steps/s", refresh=False)
        self.bar.refresh()

    def close(self, done: bool = False, t: float | None = None):
        """Close the bar; a finished run (``done``) stands at 100 % of its time ``t``."""
        if self.bar is not None:
            if done and t is not None:
                # the total was an estimate that grew as the run went: a finished run is at 100 %
                self.bar.total = self.bar.n = t
                self.bar.refresh()
            self.bar.close()


class ProjectionNotices:
    """Says a run will be long: the projected wall time at :data:`PROJECT_AT_S`, when above
    :data:`LONG_RUN_NOTICE_S`, and again when it has more than doubled.

    Measured at each of :data:`PROJECT_AT_S` by a timer (a control interval can last minutes:
    at load.rate_deg_s = 1e-6 the first took 131 s) or at the first control instant after it
    (:meth:`poll`), whichever comes first.

    Parameters
    ----------
    backend : macromol.backends.base.Backend
        The running back end (its time ``t`` and model).
    notify : callable or None
        ``notify(line)``; None: nothing is measured or said.
    wall0 : float
        ``time.perf_counter()`` at the start of the run.
    t_start : float
        Simulated time the run started from [s].
    max_wall_s : float or None
        The run's wall-time cap, named in the notice.
    """

    def __init__(self, backend, notify, wall0: float, t_start: float, max_wall_s):
        self.backend, self.notify, self.wall0, self.t_start, self.max_wall_s = backend, notify, wall0, t_start, max_wall_s
        self.lock = threading.Lock()
        self.next, self.last = 0, None
        self.timers = [threading.Timer(at, self.project, args=(i,)) for i, at in enumerate(PROJECT_AT_S)]
        for timer in self.timers if notify is not None else ():
            timer.daemon = True
            timer.start()

    def project(self, i: int) -> None:
        """Measure and maybe say the projection due at ``PROJECT_AT_S[i]`` (once)."""
        with self.lock:
            if self.notify is None or self.next > i:
                return
            self.next = i + 1
            self.last = self._say(time.perf_counter() - self.wall0, self.last)

    def poll(self) -> None:
        """At a control instant: the projection whose time has come, if its timer has not fired."""
        if self.next < len(PROJECT_AT_S) and time.perf_counter() - self.wall0 >= PROJECT_AT_S[self.next]:
            self.project(self.next)

    def cancel(self) -> None:
        """Stop the timers (the run ended)."""
        for timer in self.timers:
            timer.cancel()

    def _say(self, elapsed, last=None):
        """Tell the user a run will be long, from the step rate measured so far; returns the
        projection said (or ``last`` when nothing was said: short, or not twice ``last``)."""
        backend, notify, t_start, max_wall_s = self.backend, self.notify, self.t_start, self.max_wall_s
        ctrl = backend.model.controller
        total = estimated_duration(backend.model)
        t = backend.t  # a back end stepping in Python moves it step by step; a compiled loop per chunk
        if t > t_start:
            wall_left, bound = elapsed * max(total - t, 0.0) / (t - t_start), "~"
        else:  # not one step reported yet: at least this long per control interval still to come
            wall_left, bound = elapsed * max(total - t_start, 0.0) / ctrl.control_interval, "more than "
        if wall_left <= LONG_RUN_NOTICE_S or (last is not None and wall_left <= 2 * last):
            return last
        cap = (f"--max-wall stops it after {_duration(max_wall_s)}" if max_wall_s is not None
               else "cap it with --max-wall, or raise load.rate_deg_s / --time-scale")
        notify(f"projected wall time {'now ' if last is not None else ''}{bound}{_duration(wall_left)} (about {total:.4g} s "
               f"simulated at {math.degrees(ctrl.rate):.3g} °/s, {(t - t_start) / elapsed:.3g} s simulated per wall second "
               f"so far); {cap}")
        return wall_left


def estimated_duration(model) -> float:
    """Rough simulated duration of the schedule: torsion angles + backlash travel + spring-back
    (an unloading returns at most the angle of the torsion before it: the elastic bound).

    Parameters
    ----------
    model : macromol.core.Model
        Its controller (segments, rate) and grip backlash.

    Returns
    -------
    float
        Simulated seconds (1.0 for a schedule at rate 0); the progress bars' total.
    """
    ctrl = model.controller
    total = 0.0
    last_angle = 0.0
    for seg in ctrl.segments:
        if seg.end == "angle":
            total += seg.angle
            last_angle = seg.angle
        elif seg.end == "contact":
            total += (1.0 if seg.mode == 1 else 2.0) * model.backlash
        else:
            total += last_angle
    return total / ctrl.rate if ctrl.rate > 0 else 1.0
