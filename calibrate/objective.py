"""The objective: the relative L2 distance between computed and measured torque over twist.

Contract: :class:`Objective` puts the measured branches on a common twist grid once;
:func:`evaluate` is one model run at a parameter point (a module-level function of one
picklable argument, for the Dask workers of :func:`macromol.sweeps.run_tasks`).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .data import Experiment, model_branches
from .parameters import with_material

__all__ = ["Objective", "evaluate"]


def _interp(twist, torque, grid):
    order = np.argsort(twist, kind="stable")
    return np.interp(grid, twist[order], torque[order])


class Objective:
    """The paper's criterion on a common twist grid: relative torque error of every branch.

    Each specimen gets ``points`` grid points, shared among its branches in proportion to
    their twist span (one grid spacing per specimen: an L2 norm over twist, not over
    branches) with at least 8 per branch; the measured torque is interpolated on the grid.
    The residual of a computed curve is ``(T_model − T_exp) / T_peak / sqrt(N)`` at the grid
    points, so its norm is the RMS distance relative to the peak measured torque (the
    figure of :func:`core.curves.curve_distance`) and specimens weigh alike.

    Parameters
    ----------
    exp : Experiment
    points : int
        Grid points per specimen.
    """

    def __init__(self, exp: Experiment, points: int = 400):
        if points < 8:
            raise ValueError(f"points = {points} is not allowed: an integer ≥ 8")
        self.exp = exp
        self.scale = exp.peak_torque
        self.grids = []  # (specimen, branch index, grid, measured torque on grid, data points)
        for s in exp.specimens:
            bs = exp.of(s)
            spans = np.array([max(b.span, 1e-12) for b in bs])
            counts = np.maximum(8, np.round(points * spans / spans.sum()).astype(int))
            for b, n in zip(bs, counts):
                grid = np.linspace(b.twist.min(), b.twist.max(), int(n))
                self.grids.append((s, b.index, grid, _interp(b.twist, b.torque, grid), len(b.twist)))
        self.n = int(sum(len(g[2]) for g in self.grids))
        # grid points interpolated from fewer data points are not independent errors:
        # the Gauss–Newton covariance is inflated by N_grid / N_data where the grid is denser
        n_data = sum(min(len(g[2]), g[4]) for g in self.grids)
        self.inflation = max(1.0, self.n / max(n_data, 1))

    def errors(self, branches: dict) -> np.ndarray:
        """Relative errors (T_model − T_exp)/T_peak at every grid point (a missing branch: T_model = 0).

        Parameters
        ----------
        branches : dict
            Branch → (twist [deg], torque [N·m]) of a computed curve (:func:`~macromol.calibrate.data.model_branches`).

        Returns
        -------
        numpy.ndarray
        """
        out = []
        for _, b, grid, T_exp, _ in self.grids:
            if b in branches:
                tw, T = branches[b]
                out.append(_interp(tw, T, grid) - T_exp)
            else:
                out.append(-T_exp)
        return np.concatenate(out) / self.scale

    def residual(self, branches: dict) -> np.ndarray:
        """The least-squares residual: :meth:`errors` / sqrt(N), its norm the RMS relative distance.

        Parameters
        ----------
        branches : dict
            Branch → (twist [deg], torque [N·m]) of a computed curve (:func:`~macromol.calibrate.data.model_branches`).

        Returns
        -------
        numpy.ndarray
        """
        return self.errors(branches) / math.sqrt(self.n)

    def per_specimen(self, branches: dict) -> dict:
        """RMS relative distance of the computed curve to each specimen.

        Parameters
        ----------
        branches : dict
            Branch → (twist [deg], torque [N·m]) of a computed curve (:func:`~macromol.calibrate.data.model_branches`).

        Returns
        -------
        dict
            Specimen → distance (relative to the peak measured torque).
        """
        e = self.errors(branches)
        out, k = {}, 0
        acc: dict[str, list] = {}
        for s, _, grid, _, _ in self.grids:
            acc.setdefault(s, []).append(e[k:k + len(grid)])
            k += len(grid)
        for s, parts in acc.items():
            v = np.concatenate(parts)
            out[s] = float(np.sqrt(np.mean(v**2)))
        return out

    def scatter(self) -> dict:
        """Scatter of the specimens: RMS deviation from their mean curve on shared branches.

        For each branch measured on two or more specimens, the curves are compared on their
        common twist range; ``rms_rel`` is relative to the peak torque.

        Returns
        -------
        dict
            ``specimens``, ``branches`` used, ``rms_rel`` and ``rms_Nm``; with fewer than two
            specimens or no shared branch ``rms_rel`` is None and a ``note`` says why.
        """
        specs = self.exp.specimens
        if len(specs) < 2:
            return {"specimens": len(specs), "rms_rel": None, "note": "one specimen: no scatter"}
        dev, branches_used = [], []
        for b in sorted({br.index for br in self.exp.branches}):
            bs = [br for br in self.exp.branches if br.index == b]
            if len(bs) < 2:
                continue
            lo, hi = max(br.twist.min() for br in bs), min(br.twist.max() for br in bs)
            if hi <= lo:
                continue
            grid = np.linspace(lo, hi, 100)
            curves = np.array([_interp(br.twist, br.torque, grid) for br in bs])
            dev.append((curves - curves.mean(axis=0)).ravel())
            branches_used.append(b)
        if not dev:
            return {"specimens": len(specs), "rms_rel": None, "note": "no branch shared by two specimens over a common twist range"}
        d = np.concatenate(dev)
        return {"specimens": len(specs), "branches": branches_used, "rms_rel": float(np.sqrt(np.mean(d**2)) / self.scale),
                "rms_Nm": float(np.sqrt(np.mean(d**2)))}


def evaluate(task: dict) -> dict:
    """One model run at (A0, eta0[, yield_shear]): the computed curve's branches and the run's figures.

    A module-level function of one picklable argument, so the Dask workers of
    :func:`macromol.sweeps.run_tasks` can run it.

    Parameters
    ----------
    task : dict
        ``scene`` (a Scene with the lattice set), ``backend`` (name), ``options`` (back-end
        options), ``A0`` [Pa], ``eta0`` [Pa·s], optional ``yield_shear`` [Pa] (laws that yield;
        absent: the scene's), ``max_wall_s`` (None or a cap per run).

    Returns
    -------
    dict
        ``status``, ``message``, ``wall_s``, ``steps``, ``branches`` {b: (twist_deg, torque)},
        and the parameters run.
    """
    from ..backends import get_backend
    from ..core.model import build_model

    t0 = time.perf_counter()
    model = build_model(with_material(task["scene"], task["A0"], task["eta0"], task.get("yield_shear")))
    result = get_backend(task["backend"])(model, **task["options"]).run(max_wall_s=task.get("max_wall_s"))
    out = {"status": result.status, "message": result.message, "wall_s": time.perf_counter() - t0,
           "steps": int(result.statistics["steps"]), "branches": model_branches(result.samples),
           "A0": task["A0"], "eta0": task["eta0"]}
    if task.get("yield_shear") is not None:
        out["yield_shear"] = task["yield_shear"]
    return out
