"""How a run ends: :class:`Status` and its messages, the errors of the back-end contract, :class:`RunInterrupted`.

The lowest module of ``backends/``: the contract (``base.py``), the run loop (``driver.py``) and
every back end import it, it imports none of them.
"""
from __future__ import annotations

import enum
import signal

__all__ = ["BackendError", "Divergence", "Status", "RunInterrupted", "signal_name"]


class BackendError(ValueError):
    """Bad back-end name or option; the message names the option, the value and what is allowed."""


class Divergence(RuntimeError):
    """Raised by a back end's stepping when the solution cannot be continued.

    Parameters
    ----------
    status : Status
    t : float
        Simulated time reached.
    quantity : str
        What diverged or failed (e.g. "Newton residual", "kinetic energy").
    detail : str
    """

    def __init__(self, status: "Status", t: float, quantity: str, detail: str = ""):
        self.status, self.t, self.quantity, self.detail = status, t, quantity, detail
        super().__init__(status.message(t, quantity, detail))


class Status(enum.Enum):
    """How a run ended; :meth:`message` tells the user what to do."""

    COMPLETED = "completed"
    DIVERGED = "diverged"
    NEWTON_FAILED = "newton-failed"
    STEP_TOO_SMALL = "step-too-small"
    SCHEDULE_FAILED = "schedule-failed"
    INTERRUPTED = "interrupted"
    WALL_LIMIT = "wall-limit"
    GRIP_BREACH = "grip-breach"

    def message(self, t: float = 0.0, quantity: str = "", detail: str = "", hint: str | None = None) -> str:
        hints = {
            Status.COMPLETED: "all modes of the schedule completed",
            Status.DIVERGED: "try a smaller dt (explicit: stay below the critical step), a tighter tol, "
                             "or more damping (material.eta0_Pa_s, contact.damping_ratio)",
            Status.NEWTON_FAILED: "try a smaller dt or a tighter tol, or more damping (material.eta0_Pa_s)",
            Status.STEP_TOO_SMALL: "try a looser tol, a larger min_dt, or more damping (material.eta0_Pa_s)",
            Status.SCHEDULE_FAILED: "check load.contact_torque_Nm, load.zero_torque_Nm and grips.backlash_deg",
            Status.INTERRUPTED: "the run was interrupted; the samples up to that time are kept",
            Status.WALL_LIMIT: "the wall-time limit was reached; raise max_wall_s or use --time-scale; samples so far are kept",
            Status.GRIP_BREACH: "the bar rearranged beyond what the sockets hold (docs/model.md, Grips); the samples "
                                "up to that time are kept",
        }
        if self is Status.COMPLETED:
            return hints[self]
        what = f"{quantity} " if quantity else ""
        extra = f" ({detail})" if detail else ""
        advice = hints[self] if hint is None else hint
        return f"{self.value} at t = {t:.6g} s: {what}{extra}; {advice}".replace("  ", " ").replace(" ;", ";")


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by SIGINT or SIGTERM, raised after its files are final.

    :meth:`Backend.run` turns the signal into a flag polled at each control instant (never
    an exception inside compiled code), ends the run with status ``interrupted``, writes
    the result, restores the handlers it found, and raises this when those were the
    defaults, so that a caller looping over runs (``verify``, ``report``, ``calibrate``)
    stops too. ``result`` is the interrupted run's result; ``signum`` the signal.
    """

    def __init__(self, signum: int, result=None):
        self.signum, self.result = signum, result
        super().__init__(f"interrupted by {signal_name(signum)}")

    @property
    def exit_code(self) -> int:
        """The shell's convention: 128 + the signal number (130 SIGINT, 143 SIGTERM)."""
        return 128 + int(self.signum)


def signal_name(signum: int) -> str:
    """The name of a signal ("SIGINT"), or "signal N" for a number without one.

    Parameters
    ----------
    signum : int
        The signal number.
    """
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"
