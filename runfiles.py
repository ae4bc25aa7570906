"""Run results and their files: one :class:`RunResult` for every back end, written as it goes.

Contract: samples are a pandas DataFrame with :data:`~macromol.core.columns.SAMPLE_COLUMNS`
(unit-suffixed names, :data:`~macromol.core.columns.COL`; units in the Parquet schema);
:class:`RunWriter` keeps ``samples.parquet`` and ``run.json`` in an output folder up to date
during the run, each replaced atomically, so an interrupted run keeps what it finished.

It sits below the back ends (``backends/base.py`` imports it, never the reverse) and beside
the readers of run folders (the CLI, plots, the report, calibration, verification), which
import it without loading any back end; the particle-state file is :mod:`macromol.snapshots`,
atomic writes and JSON are :mod:`macromol.fileio`.
"""
from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .core.curves import curve_figures
from .core.columns import COL, SAMPLE_COLUMNS, STORED_COLUMNS, WORK_COLUMNS, read_samples, write_samples
from .fileio import atomic_write, iso_time, json_default, versions
from .outputs import FolderLock
from .snapshots import STATE_FILE, read_states, write_states

__all__ = ["RunResult", "RunWriter", "Statistics", "make_metadata", "LEDGER_TRUST", "RUN_FILES", "RATE_DISSIPATION_WARNING"]

#: the files of one run's result (what ``macromol run --overwrite`` replaces)
RUN_FILES = ("samples.parquet", "run.json", "state.parquet")

#: largest energy-ledger residual (:meth:`RunResult.energy_residual_rel`) of a run whose
#: integration is trusted: above it ``macromol run`` warns, the work–precision diagrams ring
#: the point and the cost table looks for a "trusted" setting. A torque curve can be close
#: while the ledger is not (scipy-dop853 at rtol 1e-3: curve within 1e-4 of the reference,
#: residual ~100 %, docs/benchmarks.md); the ledger needs no reference.
LEDGER_TRUST = 1e-2

#: largest share of the driven work a run of the paper's (elastic) law may dissipate by
#: damping and friction before ``macromol run`` says it is not quasi-static. An elastic law
#: has no hysteresis of its own: its loop is the work of the rate-dependent forces (pair and
#: contact damping, the grip damper, and friction regularised below its stiction velocity,
#: where it acts like a damper). Measured on the default scene, 16 particles (docs/outputs.md):
#: ×1 0.095 %, ×10 1.8 % (loop energy 77× that of ×1), ×100 7.9 % (mode-8 peak gone).
RATE_DISSIPATION_WARNING = 1e-2


@dataclass
class Statistics:
    """Counters every back end fills (zero where a counter does not apply).

    What ``run.json`` stores as ``statistics``; a back end may subclass it with figures of
    its own (heyoka's smallest step), which a resumed run does not add up
    (:meth:`RunWriter.combined`).
    """

    steps: int = 0
    rejected_steps: int = 0
    force_evaluations: int = 0
    jacobian_evaluations: int = 0
    factorizations: int = 0
    newton_iterations: int = 0
    neighbour_rebuilds: int = 0
    #: force evaluations that came out NaN or infinite at a trial state the integrator then
    #: rejected (scipy's explicit RK methods past their stability limit); accepted states are
    #: always finite, or the run stops as diverged
    nonfinite_trial_evaluations: int = 0
    compile_s: float = 0.0
    wall_s: float = 0.0

    def as_dict(self) -> dict:
        """The counters as a plain dict (what ``run.json`` stores)."""
        return dataclasses.asdict(self)


def make_metadata(backend) -> dict:
    """What ``run.json`` says of a run besides its figures: the scene (name, hash, values), the
    lattice, the back end with its capabilities and options, versions, platform and time.

    Parameters
    ----------
    backend : macromol.backends.base.Backend
        The back end of the run (its model, name, capabilities and validated options).
    """
    model = backend.model
    scene = model.scene
    return {
        "scene": scene.name if scene is not None else None,
        "scene_hash": scene.hash() if scene is not None else None,
        "scene_values": scene.to_dict() if scene is not None else None,
        "lattice": list(model.lattice.shape),
        "particles": int(model.lattice.n),
        "backend": backend.name,
        "capabilities": {k: getattr(backend.capabilities, k) for k in backend.capabilities.__dataclass_fields__},
        "options": {k: v for k, v in backend.opts.items()},
        "versions": versions(),
        "platform": platform.platform(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        # run --start-from: the run and mode end this one started from (None: the lattice at rest)
        "started_from": getattr(backend, "started_from", None),
    }


@dataclass
class RunResult:
    """Everything a run produced.

    Attributes
    ----------
    samples : pandas.DataFrame
        The sampled time series (t, angles, twist, torques, mode 1–9, energy terms, corner acceleration).
    statistics : dict
        steps, rejected_steps, force_evaluations, jacobian_evaluations, factorizations,
        newton_iterations, neighbour_rebuilds, nonfinite_trial_evaluations, compile_s, wall_s.
    status : str
        "completed" or the failure kind; ``message`` says what happened and what to do.
    metadata : dict
        Scene (name, hash, values), back end, options, versions.
    max_kinetic_ratio : float
        Largest kinetic/internal energy ratio seen in the torsion modes (quasi-static check).
    states : list of macromol.snapshots.Snapshot or None
        The particles' state at the end of every mode and at the end of the run
        (``state.parquet`` beside ``samples.parquet``); None for a result loaded from a
        folder without that file.
    stop_signal : str or None
        "SIGINT" or "SIGTERM" when a signal stopped the run (status ``interrupted``).
    """

    samples: pd.DataFrame
    statistics: dict
    status: str
    message: str
    metadata: dict
    max_kinetic_ratio: float = 0.0
    states: list | None = None
    #: name of the signal that stopped the run ("SIGINT", "SIGTERM"), else None
    stop_signal: str | None = None

    @classmethod
    def from_rows(cls, rows, backend, status, message, max_ke_ratio=0.0) -> "RunResult":
        df = pd.DataFrame(rows, columns=list(SAMPLE_COLUMNS))
        df[COL.mode] = df[COL.mode].astype("int8")
        return cls(df, backend.stats.as_dict(), status.value, message, make_metadata(backend), float(max_ke_ratio))

    @property
    def ok(self) -> bool:
        return self.status == "completed"

    def modes_seen(self) -> list[int]:
        return sorted(int(m) for m in self.samples[COL.mode].unique())

    def energy_residual_rel(self) -> float:
        """|ledger residual| at the end relative to the largest driven work of the run.

        The driven work of a reversed schedule falls again as the bar gives energy back, so
        the scale is its largest value (plus the total dissipation), not its final one.
        """
        s = self.samples
        last = s.iloc[-1]
        dissipated = sum(float(last[k]) for k in (COL.D_pair, COL.D_contact, COL.D_friction, COL.D_grip))
        scale = max(float(np.max(np.abs(s[COL.W_driven].to_numpy()))), dissipated, 1e-300)
        return float(abs(last[COL.residual]) / scale)

    def dissipation_rel(self) -> float:
        """Energy dissipated by damping and friction (pair, contact, friction, grip) at the end,
        relative to the largest driven work of the run (the scale of :meth:`energy_residual_rel`)."""
        s = self.samples
        last = s.iloc[-1]
        dissipated = sum(float(last[k]) for k in (COL.D_pair, COL.D_contact, COL.D_friction, COL.D_grip))
        return float(dissipated / max(float(np.max(np.abs(s[COL.W_driven].to_numpy()))), 1e-300))

    def summary(self) -> dict:
        """The figures ``macromol run --json`` prints."""
        # a run started inside the schedule (run --start-from) measures its twist from the origin's
        origin = self.metadata.get("started_from") or {}
        figs = curve_figures(self.samples, origin.get("twist_nb_rad", 0.0))
        st = self.statistics
        return {
            "backend": self.metadata["backend"],
            "scene": self.metadata["scene"],
            "lattice": self.metadata["lattice"],
            "status": self.status,
            "message": self.message,
            "wall_s": st["wall_s"],
            "compile_s": st["compile_s"],
            "steps": st["steps"],
            "statistics": st,
            "simulated_s": float(self.samples[COL.t].iloc[-1]),
            "modes_seen": self.modes_seen(),
            "peak_torque_Nm": {str(k): v for k, v in figs["peak_torque_Nm"].items()},
            "residual_twist_deg": {str(k): v for k, v in figs["residual_twist_deg"].items()},
            "loop_energy_J": figs["loop_energy_J"],
            "energy_residual_rel": self.energy_residual_rel(),
            "dissipation_rel": self.dissipation_rel(),
            "max_kinetic_ratio": self.max_kinetic_ratio,
        }

    @classmethod
    def load(cls, folder) -> "RunResult":
        folder = Path(folder)
        meta = json.loads((folder / "run.json").read_text())
        df = read_samples(folder / "samples.parquet")  # files from before the unit suffixes too
        states = read_states(folder / STATE_FILE) if (folder / STATE_FILE).exists() else None
        return cls(df, meta["statistics"], meta["status"], meta["message"], meta["metadata"], meta.get("max_kinetic_ratio", 0.0),
                   states, meta.get("signal"))


class RunWriter:
    """Sink for :meth:`Backend.run`: keeps ``samples.parquet``, ``run.json`` and
    ``state.parquet`` (the particles at every mode end and at the end) current in ``folder``.

    Each checkpoint rewrites the files through a temporary file and ``os.replace``, so the
    folder always holds a complete, readable result of the work finished so far.

    ``prior`` (a :class:`RunResult` loaded from ``folder``) and ``start`` (its state snapshot the
    back end restarts from): the run continues that one in its folder (``macromol run
    --resume``). Its samples up to ``start.t`` are kept and the new ones follow them, their work
    integrals, stored energies and ledger residual offset by the values at ``start.t`` (the
    back end counts them from the restart), so the columns run on as one run's; the mode-end
    snapshots before ``start`` are kept; each run's statistics go to ``metadata["segments"]``
    and the counters of :class:`~macromol.backends.base.Statistics` are summed.
    """

    def __init__(self, folder, backend, prior: "RunResult | None" = None, start=None):
        self.folder = Path(folder)
        self.backend = backend
        self.rows: list[dict] = []
        self.folder.mkdir(parents=True, exist_ok=True)
        # one writer per folder at a time (issue 21: two runs into one folder left only the
        # last); re-entrant, so a folder the CLI claimed already is simply kept
        self.lock = FolderLock(self.folder).acquire()
        self.started = time.time()
        self.prior = prior
        self.prior_states: list = []
        self.offsets: dict = {}
        if prior is not None:
            self._continue(prior, start)
        else:
            # a new run in this folder: the files of the one before it must not pass for its own
            # (the callers decided that the folder may be reused: --overwrite, or a cache rerun)
            for name in ("samples.parquet", STATE_FILE):
                try:
                    (self.folder / name).unlink()
                except FileNotFoundError:
                    pass
        self._write_json({"status": "running", "message": "running", "metadata": make_metadata(backend),
                          "statistics": backend.stats.as_dict()})

    @property
    def outputs(self) -> dict:
        return {"samples": str(self.folder / "samples.parquet"), "run": str(self.folder / "run.json"),
                "state": str(self.folder / STATE_FILE)}

    def _continue(self, prior: "RunResult", start) -> None:
        """Keep ``prior``'s samples up to ``start.t`` and take the offsets of the new ones there."""
        s = prior.samples
        t = s[COL.t].to_numpy()
        at = np.nonzero(np.abs(t - start.t) <= 1e-12 * max(1.0, abs(start.t)))[0]
        if not len(at):
            raise ValueError(f"resume: the run in '{self.folder}' has no sample at its last state snapshot (t = "
                             f"{start.t:.9g} s; samples end at {t[-1]:.9g} s): its ledger cannot be continued; "
                             f"allowed: a run stopped by a signal, --max-wall or at a mode end")
        kept = s.iloc[: at[-1] + 1]
        self.rows = kept.to_dict("records")
        last = self.rows[-1]
        self.offsets = {c: float(last[c]) for c in (*WORK_COLUMNS, *STORED_COLUMNS, COL.residual)}
        self.prior_states = [x for x in (prior.states or []) if x.kind == "mode_end" and x.t <= start.t]
        self.resume_t = float(start.t)

    def state(self, snapshots) -> None:
        """Rewrite ``state.parquet`` with every snapshot so far (called at each mode end and at the end)."""
        model = self.backend.model
        write_states(self.folder / STATE_FILE, [*self.prior_states, *snapshots], model.lattice.shape,
                     getattr(model, "bonds", None), model.contacts if model.contact.has_stick else None)

    def combined(self, result: "RunResult") -> "RunResult":
        """The whole run so far: ``result`` (this writer's run) after the runs it continues."""
        if self.prior is None:
            return result
        df = pd.DataFrame(self.rows, columns=list(SAMPLE_COLUMNS))
        df[COL.mode] = df[COL.mode].astype("int8")
        prior_segments = self.prior.metadata.get("segments") or [_segment(self.prior, None)]
        segments = [*prior_segments, _segment(result, self.resume_t)]
        # Statistics' own counters add up over the runs; a back end's other figures (heyoka's
        # smallest step, its mean contact set, …) are the last run's, each run's in segments.
        stats = dict(result.statistics)
        for name in Statistics.__dataclass_fields__:
            stats[name] = sum(seg["statistics"].get(name, 0) for seg in segments)
        meta = {**result.metadata, "segments": segments}
        return RunResult(df, stats, result.status, result.message, meta,
                         max(float(self.prior.max_kinetic_ratio), float(result.max_kinetic_ratio)),
                         [*self.prior_states, *(result.states or [])], result.stop_signal)

    def _write_json(self, payload):
        # who writes and when it last did (issue 21): a reader tells a run killed with SIGKILL,
        # whose status stays "running", from a live one (macromol.outputs.run_is_alive)
        now = time.time()
        payload = {**payload, "pid": os.getpid(), "host": platform.node(),
                   "started": iso_time(self.started), "heartbeat": iso_time(now), "heartbeat_unix": now}
        atomic_write(self.folder / "run.json", lambda p: Path(p).write_text(json.dumps(payload, indent=2, default=json_default)))

    def close(self) -> None:
        """Release the folder's lock (done by the final call; idempotent)."""
        self.lock.release()

    def __call__(self, rows, final=False, result: RunResult | None = None):
        if self.offsets:
            # a continued run: its first sample is the prior's last (the same state), and its
            # integrals and stored energies count from the restart
            rows = [{**r, **{c: r[c] + v for c, v in self.offsets.items()}} for r in rows
                    if r[COL.t] > self.resume_t + 1e-12 * max(1.0, abs(self.resume_t))]
        self.rows.extend(rows)
        df = pd.DataFrame(self.rows, columns=list(SAMPLE_COLUMNS))
        atomic_write(self.folder / "samples.parquet", lambda p: write_samples(df, p))
        if result is not None:
            result = self.combined(result)
            payload = {"status": result.status, "message": result.message, "metadata": result.metadata,
                       "statistics": result.statistics, "max_kinetic_ratio": result.max_kinetic_ratio,
                       "summary": result.summary()}
            if result.stop_signal is not None:
                payload["signal"] = result.stop_signal
        else:
            payload = {"status": "running", "message": f"running: t = {self.rows[-1][COL.t]:.6g} s",
                       "metadata": make_metadata(self.backend), "statistics": self.backend.stats.as_dict()}
        self._write_json(payload)
        if final:
            self.close()


def _segment(result: "RunResult", t_start) -> dict:
    """One run of a resumed chain, for ``metadata["segments"]``."""
    s = result.samples
    t0 = float(s[COL.t].iloc[0]) if t_start is None and len(s) else t_start
    return {"t_start_s": t0, "t_end_s": float(s[COL.t].iloc[-1]) if len(s) else t0, "status": result.status,
            "message": result.message, "statistics": dict(result.statistics),
            "created": result.metadata.get("created")}
