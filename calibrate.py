"""Calibration of the material pair (A, f) — and a yielding law's τ_y — against measured reversed-torsion curves.

The paper selects the force factor A and the damping factor f of eq. (3) "under condition
that the experiment curves and the calculation curves are as close as possible" (Fig. 11).
This module makes that a procedure:

1. :func:`read_experiment` reads a CSV of measured curves (twist in degrees, torque in N·m,
   optional specimen id and paper mode number), validates it row by row, removes the
   backlash modes as the paper's Fig. 11 does and splits each specimen's curve into its
   monotone *branches* (the stretches between two reversals of the drive).
2. :func:`precalibrate` gives the elastic start: A0 from the initial slope of the measured
   curve through Saint-Venant torsion (corrected by the lattice's own static stiffness),
   eta0 from a damping ratio of the highest lattice mode.
3. :func:`calibrate` minimises the L2 distance between computed and measured torque over
   twist (the paper's criterion) on a common twist grid with
   :func:`scipy.optimize.least_squares` over ln A0 and ln eta0 within bounds; the
   finite-difference Jacobian columns are model runs submitted together to the Dask sweep
   runner (:func:`macromol.sweeps.run_tasks`) when it is installed, serially otherwise.
   It reports the fitted values (lattice-independent A0, eta0 and the raw per-lattice A, f),
   the residual, a Gauss–Newton uncertainty with the correlation and the sensitivities
   d(curve)/d(ln A0), d(curve)/d(ln eta0), the evaluations used and the wall time, and writes
   an evaluation log, the report and an overlay plot as it goes.

A scene whose pair law yields (``material.law = "slider"`` or ``"staircase"``, issue 16 §3) adds
its yield stress τ_y (``material.yield_shear``, Pa) to the fitted set (:func:`parameters_for`),
fitted in ln like the others, started by :func:`precalibrate_yield` (the measured peak torque
through one probe run of the lattice), bounded by start ×/÷ 10 and by the largest τ_y the law
accepts, κ·A0 (:func:`yield_limit_ratio`). The paper's law fits (A0, eta0) exactly as before.

Parameters are fitted in the lattice-independent form of DESIGN §2 (force = A0·l²·φ(x/l),
f = eta0·l), so a value fitted on one lattice means the same material on another; the raw
A = A0·l^-(p+5) and f = eta0·l of eq. (3) are reported beside them.

Identifiability: f acts only through velocities. At the quasi-static physical rate the curve
hardly depends on it (measured on the 16 lattice, short reversed schedule: d(curve)/d(ln f)
is ~1e-5 of d(curve)/d(ln A)), and the report says so through the standard deviation of
ln eta0 and the ``identifiable`` flags; see ``docs/calibration.md``.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from .core.columns import COL

__all__ = ["CSV_REQUIRED", "CSV_OPTIONAL", "Branch", "Experiment", "read_experiment", "check_units",
           "branch_of_mode", "model_branches", "Objective", "precalibrate", "evaluate", "calibrate",
           "plot_overlay", "synthesize_experiment", "PARAMETERS", "YIELD_PARAMETERS", "YIELDING_LAWS",
           "parameters_for", "yield_limit_ratio", "precalibrate_yield"]

CSV_REQUIRED = ("twist_deg", "torque_Nm")
CSV_OPTIONAL = ("specimen", "mode", "time_s")
#: headers that carry a unit other than the one required, with what to do about it
_WRONG_UNIT_HEADERS = {
    "torque_nmm": "torque in N·mm: divide by 1000 and name the column torque_Nm",
    "torque_n_mm": "torque in N·mm: divide by 1000 and name the column torque_Nm",
    "torque_knm": "torque in kN·m: multiply by 1000 and name the column torque_Nm",
    "torque_kgfm": "torque in kgf·m: multiply by 9.80665 and name the column torque_Nm",
    "torque_ncm": "torque in N·cm: divide by 100 and name the column torque_Nm",
    "twist_rad": "twist in radians: convert to degrees and name the column twist_deg",
    "twist_mrad": "twist in milliradians: convert to degrees and name the column twist_deg",
}
#: the fitted parameters of the paper's law (lattice-independent: A0 [Pa], eta0 [Pa·s])
PARAMETERS = ("A0", "eta0")
#: the pair laws that yield (``material.law``): their yield stress τ_y is fitted beside A0, eta0
YIELDING_LAWS = ("slider", "staircase")
#: the fitted parameters of a law that yields: τ_y = ``material.yield_shear`` [Pa] added
YIELD_PARAMETERS = ("A0", "eta0", "yield_shear")
#: every parameter name any law may fit (what ``--fix`` accepts before the scene is known)
ALL_PARAMETERS = YIELD_PARAMETERS
#: SI unit suffix of each parameter's report key (``A0_Pa``, ``eta0_Pa_s``, ``yield_shear_Pa``)
_UNIT = {"A0": "Pa", "eta0": "Pa_s", "yield_shear": "Pa"}
#: default bounds: start ×/÷ this factor. A0: the elastic pre-calibration is good to ~20 %, so
#: 100 is generous; eta0: its start may be orders of magnitude off (it hardly shows in the
#: curve); yield_shear: the pre-calibration reads it off the measured peak torque through the
#: lattice's own plastic torque (within 1 % of the truth on the slider and staircase twins, 16
#: lattice), so 10 covers a scene value that is far off
_BOUND_FACTOR = {"A0": 100.0, "eta0": 1e4, "yield_shear": 10.0}
#: the command-line option that sets each parameter's bounds (for the error messages)
_BOUNDS_OPTION = {"A0": "--A0-bounds", "eta0": "--eta0-bounds", "yield_shear": "--yield-shear-bounds"}
#: a τ_y the fit may take stays this fraction below the law's refusal limit κ·A0
_LIMIT_MARGIN = 1e-3
#: mode → branch: the stretches of monotone twist between two reversals of the drive
#: (1, 2 | 3, 4, 5 | 6, 7, 8 | 9 for the nine-mode schedule; 1, 2 | 3 for one-way)
_BRANCH = {1: 0, 2: 0, 3: 1, 4: 1, 5: 1, 6: 2, 7: 2, 8: 2, 9: 3}
_BACKLASH_MODES = (1, 4, 7)
#: hysteresis of the reversal detector when the file has no mode column (fraction of the
#: specimen's twist span): smaller wiggles of measured twist are noise, not a reversal
_REVERSAL_FRACTION = 0.02
#: |torque| below this fraction of the specimen's peak counts as zero torque (backlash)
_ZERO_FRACTION = 0.01
#: the profile check moves one parameter by this factor each way from the fit
PROFILE_FACTOR = 10.0
#: default scheduler: a LocalCluster is started only when one model run takes at least this long [s]
CLUSTER_MIN_RUN_S = 2.0
#: the unit check accepts an initial slope within this factor of the part's Saint-Venant stiffness
_UNIT_WINDOW = 30.0


def parameters_for(scene) -> tuple:
    """The parameters :func:`calibrate` fits for a scene's pair law.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    tuple of str
        ``("A0", "eta0")`` for the paper's law (``material.law = "paper"``);
        ``("A0", "eta0", "yield_shear")`` for a law that yields (``"slider"``, ``"staircase"``).
    """
    return YIELD_PARAMETERS if scene.material.law in YIELDING_LAWS else PARAMETERS


def _report_key(name: str) -> str:
    """Report/log key of a parameter with its SI unit: ``A0_Pa``, ``eta0_Pa_s``, ``yield_shear_Pa``."""
    return f"{name}_{_UNIT[name]}"


def yield_limit_ratio(scene) -> float | None:
    """κ = the largest yield stress the scene's law accepts, per unit A0 (None for the paper's law).

    The slider refuses a τ_y whose bond yield stretch would reach a quarter of its basin, the
    staircase one that leaves fewer than two teeth in a basin (:mod:`macromol.core.slider`,
    :class:`macromol.core.forcelaw.StaircaseLaw`). Both depend on τ_y only through the yield
    strain γ_y = τ_y / C44 with C44 ∝ A0, so the limit is exactly κ·A0 with κ fixed by (p, s, R)
    and the law's other constants. κ is found by bisection on the law's own constructor, so
    the refusal rule is stated once (in the law), not copied here.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    float or None
        κ [dimensionless: Pa of τ_y per Pa of A0], to a relative 1e-9.
    """
    if scene.material.law not in YIELDING_LAWS:
        return None
    from .core.model import force_law
    from .core.units import SceneError

    def accepted(ratio: float) -> bool:
        try:
            force_law(dataclasses.replace(scene.material, yield_shear=ratio), 1.0, 1.0)
            return True
        except SceneError:
            return False

    lo, hi = 1e-12, 10.0  # γ_y of 1e-12 is accepted by any law; a τ_y of 10 A0 by none
    if not accepted(lo) or accepted(hi):
        raise ValueError(f"material.law = {scene.material.law!r}: no yield-stress limit found between "
                         f"{lo:g} and {hi:g} × A0 (the law's refusal rule changed?)")
    while hi / lo > 1.0 + 1e-9:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if accepted(mid) else (lo, mid)
    return lo


def branch_of_mode(mode: int) -> int:
    """Branch index (0 = first loading, 1 = first reversal, ...) of a paper mode 1–9."""
    return _BRANCH[int(mode)]


# ======================================================================== experiment data
@dataclass
class Branch:
    """One monotone stretch of a measured curve (backlash removed).

    Attributes
    ----------
    specimen : str
    index : int
        Branch number: 0 first loading, 1 after the first reversal, ...
    twist : ndarray
        Twist with the backlash travel removed [deg] (paper Fig. 11 axis).
    torque : ndarray
        Torque [N·m].
    rows : ndarray
        File line numbers of the points (for messages).
    """

    specimen: str
    index: int
    twist: np.ndarray
    torque: np.ndarray
    rows: np.ndarray

    @property
    def span(self) -> float:
        return float(np.ptp(self.twist)) if len(self.twist) else 0.0


@dataclass
class Experiment:
    """Measured curves of one or more specimens, split into branches, backlash removed.

    Attributes
    ----------
    path : str
    branches : list of Branch
    specimens : list of str
        In the order of first appearance in the file.
    modes_given : bool
        The file had a ``mode`` column (else branches were found from the twist reversals).
    backlash_removed_deg : dict
        Backlash travel removed per specimen [deg].
    points : dict
        Data rows per specimen (after backlash removal).
    """

    path: str
    branches: list
    specimens: list
    modes_given: bool
    backlash_removed_deg: dict
    points: dict

    @property
    def peak_torque(self) -> float:
        """Largest |torque| of all specimens [N·m]: the scale of the relative distance."""
        return float(max(np.max(np.abs(b.torque)) for b in self.branches))

    def of(self, specimen: str) -> list:
        return [b for b in self.branches if b.specimen == specimen]

    def summary(self) -> dict:
        return {"path": self.path, "specimens": {
            s: {"points": self.points[s], "branches": [b.index for b in self.of(s)],
                "twist_range_deg": [float(min(b.twist.min() for b in self.of(s))),
                                    float(max(b.twist.max() for b in self.of(s)))],
                "peak_torque_Nm": float(max(np.max(np.abs(b.torque)) for b in self.of(s))),
                "backlash_removed_deg": self.backlash_removed_deg[s]} for s in self.specimens},
            "modes_given": self.modes_given, "peak_torque_Nm": self.peak_torque}


def _number(text: str, path: str, line: int, column: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{path} row {line}, column {column}: {text!r} is not a number; "
                         f"allowed: a decimal number such as 12.5") from None
    if not math.isfinite(v):
        raise ValueError(f"{path} row {line}, column {column}: {text!r} is not finite; allowed: a finite number")
    return v


def read_experiment(path, backlash: bool = False, twist_factor: float = 1.0) -> Experiment:
    """Read and validate a CSV of measured torque–twist curves (format: README "Calibration data").

    Parameters
    ----------
    path : str or os.PathLike
        CSV with a header row. Required columns ``twist_deg`` (twist of the modelled part,
        degrees) and ``torque_Nm`` (N·m); optional ``specimen`` (any text; one curve per
        specimen, rows in test order), ``mode`` (the paper's modes 1–9; 1, 4, 7 are backlash
        and are removed) and ``time_s`` (ignored). Lines starting with ``#`` are comments.
    backlash : bool
        Without a ``mode`` column: the data still contains the backlash stretches (zero
        torque while the drive turns freely); they are found and removed. With a ``mode``
        column the backlash modes are removed whatever this says.
    twist_factor : float
        Multiplies the twist (e.g. 1/3 for full-specimen angles reduced to the modelled
        central third, as the paper does for Fig. 11).

    Returns
    -------
    Experiment

    Raises
    ------
    ValueError
        Empty file, missing or unknown column, a header with the wrong unit, a non-numeric
        or non-finite value, a mode outside 1–9 or going backwards, twist reversing inside
        a mode, a specimen without a loaded branch. The message names the row or column.
    """
    path = str(path)
    if not (twist_factor > 0 and math.isfinite(twist_factor)):
        raise ValueError(f"twist_factor = {twist_factor!r} is not allowed: a finite number > 0")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            lines = [(i + 1, row) for i, row in enumerate(csv.reader(fh))]
    except OSError as e:
        raise ValueError(f"cannot read experiment file '{path}': {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"experiment file '{path}' is not UTF-8 text: {e}") from None
    except csv.Error as e:
        raise ValueError(f"experiment file '{path}' is not valid CSV: {e}") from None
    lines = [(n, r) for n, r in lines if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"{path} is empty: expected a header row with columns "
                         f"{', '.join(CSV_REQUIRED)} (optional: {', '.join(CSV_OPTIONAL)}) and data rows")
    header_line, header = lines[0]
    names = [h.strip() for h in header]
    lower = [h.lower() for h in names]
    for h, low in zip(names, lower):
        if low in _WRONG_UNIT_HEADERS:
            raise ValueError(f"{path} column {h!r}: {_WRONG_UNIT_HEADERS[low]}; allowed units: twist_deg in degrees, torque_Nm in N·m")
    known = {c.lower(): c for c in CSV_REQUIRED + CSV_OPTIONAL}
    for h, low in zip(names, lower):
        if low not in known:
            raise ValueError(f"{path} column {h!r} (header, row {header_line}) is not known; allowed columns: "
                             f"{', '.join(CSV_REQUIRED)} (required), {', '.join(CSV_OPTIONAL)} (optional)")
        if lower.count(low) > 1:
            raise ValueError(f"{path} column {h!r} appears twice in the header (row {header_line})")
    for c in CSV_REQUIRED:
        if c.lower() not in lower:
            raise ValueError(f"{path} has no column {c!r} (header: {', '.join(names) or 'empty'}); "
                             f"required: {', '.join(CSV_REQUIRED)}; optional: {', '.join(CSV_OPTIONAL)}")
    col = {known[low]: i for i, low in enumerate(lower)}
    data = lines[1:]
    if not data:
        raise ValueError(f"{path} has a header but no data rows")

    rows: dict[str, list] = {}
    for line, r in data:
        if len(r) != len(names):
            raise ValueError(f"{path} row {line}: {len(r)} fields, the header has {len(names)} ({', '.join(names)})")
        tw = _number(r[col["twist_deg"]].strip(), path, line, "twist_deg") * twist_factor
        T = _number(r[col["torque_Nm"]].strip(), path, line, "torque_Nm")
        spec = r[col["specimen"]].strip() if "specimen" in col else "1"
        if not spec:
            raise ValueError(f"{path} row {line}, column specimen: empty; allowed: any non-empty label")
        mode = 0
        if "mode" in col:
            text = r[col["mode"]].strip()
            try:
                mode = int(text)
            except ValueError:
                mode = -1
            if mode not in _BRANCH:
                raise ValueError(f"{path} row {line}, column mode: {text!r} is not allowed: an integer 1–9 (the paper's modes; 1, 4, 7 are backlash)")
        rows.setdefault(spec, []).append((line, tw, T, mode))

    branches, removed, points = [], {}, {}
    for spec, rs in rows.items():
        line = np.array([x[0] for x in rs])
        tw = np.array([x[1] for x in rs], dtype=float)
        T = np.array([x[2] for x in rs], dtype=float)
        if "mode" in col:
            mode = np.array([x[3] for x in rs])
            bs, rem = _split_by_modes(path, spec, line, tw, T, mode)
        else:
            bs, rem = _split_by_reversals(spec, line, tw, T, backlash)
        if not bs or bs[0].index != 0 or len(bs[0].twist) < 2:
            raise ValueError(f"{path} specimen {spec!r}: no first loading branch with at least 2 points "
                             f"(mode 2, or the stretch before the first reversal of twist)")
        branches += bs
        removed[spec] = rem
        points[spec] = int(sum(len(b.twist) for b in bs))
    return Experiment(path, branches, list(rows), "mode" in col, removed, points)


def _remove_travel(tw, in_backlash, interior: bool = False):
    """Twist less the travel accumulated in backlash stretches.

    ``interior=False`` counts the increments whose end sample is in backlash, as
    :func:`core.curves.remove_backlash` does with mode labels. ``interior=True`` counts only
    increments between two backlash samples: a stretch found by its zero torque begins at
    the last point of the unloading, whose increment is elastic.
    """
    d = np.diff(tw, prepend=tw[:1])
    counted = in_backlash.copy()
    if interior:
        counted[1:] &= in_backlash[:-1]
        counted[0] = False
    travel = np.where(counted, d, 0.0)
    return tw - np.cumsum(travel), float(np.sum(np.abs(travel)))


def _split_by_modes(path, spec, line, tw, T, mode):
    """Branches of one specimen from its mode column; checks order and monotone twist."""
    for i in range(1, len(mode)):
        if mode[i] < mode[i - 1]:
            raise ValueError(f"{path} row {line[i]} (specimen {spec!r}): mode {mode[i]} after mode {mode[i - 1]}; "
                             f"modes must not go backwards within a specimen (rows in test order)")
    span = float(np.ptp(tw)) or 1.0
    tol = 1e-6 * span  # twist may repeat within a mode, not reverse
    for m in np.unique(mode):
        idx = np.flatnonzero(mode == m)
        d = np.diff(tw[idx])
        if len(d) == 0:
            continue
        direction = np.sign(tw[idx[-1]] - tw[idx[0]]) or 1.0
        bad = np.flatnonzero(direction * d < -tol)
        if len(bad):
            j = idx[bad[0] + 1]
            raise ValueError(f"{path} row {line[j]} (specimen {spec!r}, mode {m}): twist {tw[j]:.6g}° after "
                             f"{tw[j - 1]:.6g}°; twist must be monotonic within a mode (this mode runs "
                             f"{'up' if direction > 0 else 'down'})")
    in_bl = np.isin(mode, _BACKLASH_MODES)
    tw_nb, travel = _remove_travel(tw, in_bl)
    out = []
    for b in sorted({_BRANCH[int(m)] for m in mode[~in_bl]}):
        sel = (~in_bl) & (np.array([_BRANCH[int(m)] for m in mode]) == b)
        out.append(Branch(spec, b, tw_nb[sel], T[sel], line[sel]))
    return out, travel


def _split_by_reversals(spec, line, tw, T, backlash):
    """Branches of one specimen without a mode column: split where the twist reverses by more
    than 2 % of its span (hysteresis: noise below that is not a reversal); with ``backlash``
    drop the zero-torque stretch around each change of torque sign and remove its travel."""
    span = float(np.ptp(tw))
    tol = _REVERSAL_FRACTION * span
    cuts, direction, ext = [], 0.0, 0
    for i in range(1, len(tw)):
        if direction == 0.0:
            if abs(tw[i] - tw[0]) > tol:
                direction = math.copysign(1.0, tw[i] - tw[0])
                ext = i
            continue
        if direction * (tw[i] - tw[ext]) > 0:
            ext = i
        elif direction * (tw[i] - tw[ext]) < -tol:
            cuts.append(ext + 1)  # the extreme point ends the old branch
            direction, ext = -direction, i
    label = np.zeros(len(tw), dtype=int)
    for c in cuts:
        label[c:] += 1
    in_bl = np.zeros(len(tw), dtype=bool)
    if backlash:
        zero = np.abs(T) <= _ZERO_FRACTION * float(np.max(np.abs(T)))
        for b in range(label.max() + 1):
            idx = np.flatnonzero(label == b)
            if b == 0:  # initial backlash: the zero-torque run at the start
                k = 0
                while k < len(idx) and zero[idx[k]]:
                    k += 1
                in_bl[idx[:k]] = True
                continue
            # the zero-torque run that contains the sign change of the torque in this branch
            s = np.sign(T[idx])
            change = np.flatnonzero((s[1:] * s[:-1] < 0) | zero[idx[1:]])
            if not len(change):
                continue
            j = change[0] + 1
            lo = j
            while lo > 0 and zero[idx[lo - 1]]:
                lo -= 1
            hi = j
            while hi < len(idx) and zero[idx[hi]]:
                hi += 1
            in_bl[idx[lo:hi]] = True
    tw_nb, travel = _remove_travel(tw, in_bl, interior=True)
    out = []
    for b in range(label.max() + 1):
        sel = (label == b) & ~in_bl
        if sel.sum() >= 2:
            out.append(Branch(spec, b, tw_nb[sel], T[sel], line[sel]))
    return out, travel


def _initial_slope(b: Branch) -> float:
    """Initial slope dT/dθ of a loading branch [N·m/deg]: a line through its lower 30 % of torque.

    Real AlMg6 curves yield early; the low-torque part is the elastic one.
    """
    T, tw = b.torque, b.twist
    peak = float(np.max(np.abs(T)))
    sel = np.abs(T) <= 0.3 * peak
    if sel.sum() < 3:
        sel = np.zeros(len(T), dtype=bool)
        sel[: max(3, len(T) // 10)] = True
    if np.ptp(tw[sel]) == 0:
        return float("nan")
    return float(np.polyfit(tw[sel], T[sel], 1)[0])


def check_units(exp: Experiment, scene) -> dict:
    """Check that the data looks like twist in degrees and torque in N·m for this part.

    The initial slope of each specimen's first loading is compared with the Saint-Venant
    stiffness T/θ = β G a⁴/L of the scene's part with the scene's shear modulus
    (``material.shear_modulus_GPa``, AlMg6 26.5 GPa): torque in N·mm is 1000× too steep,
    twist in radians 57×. A slope within a factor 30 of it passes.

    Returns
    -------
    dict
        ``{specimen: slope / Saint-Venant}``.

    Raises
    ------
    ValueError
        A slope outside the window, naming the specimen, the ratio and the likely unit slip.
    """
    from .core.grips import saint_venant_stiffness

    spec = scene.specimen
    k_sv = saint_venant_stiffness(scene.material.shear_modulus, spec.width, spec.length) * math.pi / 180.0  # N·m/deg
    out = {}
    for s in exp.specimens:
        b = exp.of(s)[0]
        ratio = abs(_initial_slope(b)) / k_sv
        out[s] = ratio
        if not (1.0 / _UNIT_WINDOW <= ratio <= _UNIT_WINDOW):
            guess = ("torque in N·mm? (divide by 1000)" if ratio > 300 else
                     "twist in radians? (convert to degrees)" if ratio > _UNIT_WINDOW else
                     "torque in kN·m, twist in arc-minutes, or a full-specimen twist not reduced? (see --twist-factor)")
            raise ValueError(f"{exp.path} specimen {s!r}: the initial slope of the first loading is {ratio:.3g}× the "
                             f"Saint-Venant stiffness of the {spec.length * 1e3:g}×{spec.width * 1e3:g}×{spec.width * 1e3:g} mm "
                             f"part (G = {scene.material.shear_modulus / 1e9:g} GPa, {k_sv:.4g} N·m/deg); {guess} "
                             f"allowed: within a factor {_UNIT_WINDOW:g} (twist_deg in degrees, torque_Nm in N·m; "
                             f"--skip-unit-check to accept the data as it is)")
    return out


# ======================================================================== model curves
def model_branches(samples) -> dict:
    """Computed curve in the paper's Fig. 11 form, split into branches.

    Parameters
    ----------
    samples : pandas.DataFrame
        A run's samples.

    Returns
    -------
    dict
        ``{branch: (twist_deg, torque_Nm)}``, backlash removed (:func:`core.curves.remove_backlash`).
    """
    from .core.curves import remove_backlash

    nb = remove_backlash(samples)
    out = {}
    branch = nb[COL.mode].map(_BRANCH).to_numpy()
    tw = np.degrees(nb[COL.twist_nb].to_numpy())
    T = nb[COL.torque].to_numpy()
    for b in np.unique(branch):
        sel = branch == b
        if sel.sum() >= 2:
            out[int(b)] = (tw[sel], T[sel])
    return out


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
        """Relative errors (T_model − T_exp)/T_peak at every grid point (a missing branch: T_model = 0)."""
        out = []
        for _, b, grid, T_exp, _ in self.grids:
            if b in branches:
                tw, T = branches[b]
                out.append(_interp(tw, T, grid) - T_exp)
            else:
                out.append(-T_exp)
        return np.concatenate(out) / self.scale

    def residual(self, branches: dict) -> np.ndarray:
        return self.errors(branches) / math.sqrt(self.n)

    def per_specimen(self, branches: dict) -> dict:
        """RMS relative distance of the computed curve to each specimen."""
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


# ======================================================================== model evaluations
def _with_material(scene, A0: float, eta0: float, yield_shear: float | None = None):
    """The scene with the lattice-independent pair constants replaced (validated again).

    ``yield_shear`` [Pa] replaces ``material.yield_shear`` when given (laws that yield).
    """
    changes = {"A0": float(A0), "eta0": float(eta0)}
    if yield_shear is not None:
        changes["yield_shear"] = float(yield_shear)
    return scene.replace(material=dataclasses.replace(scene.material, **changes))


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
    from .backends import get_backend
    from .core.model import build_model

    t0 = time.perf_counter()
    model = build_model(_with_material(task["scene"], task["A0"], task["eta0"], task.get("yield_shear")))
    result = get_backend(task["backend"])(model, **task["options"]).run(max_wall_s=task.get("max_wall_s"))
    out = {"status": result.status, "message": result.message, "wall_s": time.perf_counter() - t0,
           "steps": int(result.statistics["steps"]), "branches": model_branches(result.samples),
           "A0": task["A0"], "eta0": task["eta0"]}
    if task.get("yield_shear") is not None:
        out["yield_shear"] = task["yield_shear"]
    return out


# ======================================================================== pre-calibration
def _top_mode_damping_ratio(model) -> float:
    """Damping ratio ζ = φᵀCφ/(2ω) of the highest mode of the free lattice at rest (pairs only)."""
    K, C = model.rest_matrices(include_contact=False)
    n3 = 3 * model.n_free
    m = model.mass_vector[:n3]
    s = 1.0 / np.sqrt(m)
    Kt = (K[:n3, :n3].toarray() * s[:, None] * s[None, :])
    Ct = (C[:n3, :n3].toarray() * s[:, None] * s[None, :])
    lam, vec = np.linalg.eigh(0.5 * (Kt + Kt.T))
    phi = vec[:, -1]
    return float(phi @ Ct @ phi / (2.0 * math.sqrt(max(lam[-1], 1e-300))))


def precalibrate(exp: Experiment, scene, damping_ratio: float = 0.1) -> dict:
    """Elastic start values: A0 from the measured initial slope, eta0 from a damping ratio.

    A0: the initial slope k of each specimen's first loading (median over specimens) gives
    the apparent shear modulus by Saint-Venant torsion of the square part,
    G = k L / (β a⁴), β = 0.1406 (DESIGN §2); A0_SV = G / (C44/A0) makes the infinite
    lattice's C44 equal to it; the finite lattice of the scene is stiffer or softer than the
    continuum (``verification.checks.continuum``), so A0 is scaled by
    k / k_lattice(A0_SV), with k_lattice the static small-angle stiffness of the part with
    clamped ends (:func:`verification.checks.static_torsional_stiffness`). The socket grips'
    contact compliance is not in that static figure (it softens the 16 and 63 lattices by
    ≈ 18 %): the start is a start.

    eta0: the pair damping of eq. (3) is f = eta0·l; eta0 is chosen so that the highest mode
    of the lattice at rest has damping ratio ``damping_ratio`` (the measure docs/model.md
    uses for the default eta0; ζ is proportional to eta0).

    Parameters
    ----------
    exp : Experiment
    scene : Scene
        With the lattice set.
    damping_ratio : float
        ζ of the highest lattice mode, > 0.

    Returns
    -------
    dict
        ``A0``, ``eta0``, ``slope_Nm_per_deg``, ``shear_modulus_apparent_Pa``, ``A0_saint_venant``,
        ``lattice_to_saint_venant``, ``damping_ratio``.
    """
    from .core.forcelaw import shear_stiffness_factor
    from .core.grips import SAINT_VENANT_BETA
    from .core.model import build_model
    from .verification.checks import static_torsional_stiffness

    if not (damping_ratio > 0 and math.isfinite(damping_ratio)):
        raise ValueError(f"damping_ratio = {damping_ratio!r} is not allowed: a number > 0")
    slopes = [_initial_slope(exp.of(s)[0]) for s in exp.specimens]
    k_deg = float(np.median(np.abs(slopes)))
    if not (k_deg > 0 and math.isfinite(k_deg)):
        raise ValueError(f"{exp.path}: the first loading has no measurable initial slope (slopes {slopes}); "
                         f"give the start with --start-A0")
    k = k_deg * 180.0 / math.pi  # N·m/rad
    spec, mat = scene.specimen, scene.material
    G = k * spec.length / (SAINT_VENANT_BETA * spec.width**4)
    A0_sv = G / shear_stiffness_factor(mat.interaction_range, mat.p, mat.s)
    glued = scene.replace(grips=dataclasses.replace(scene.grips, kind="glued", backlash=0.0),
                          load=dataclasses.replace(scene.load, initial_backlash=False))
    kappa = yield_limit_ratio(scene)

    def at_rest(sc, A0_probe, eta0_probe):
        # the figures taken here are of the lattice at rest, which does not depend on τ_y; a
        # law that yields refuses τ_y > κ·A0, and the probe's A0 may be far below the scene's
        # (the staircase's sawtooth curve on 16 gives an A0 start 70× below the truth, which
        # refused the scene's 90 MPa), so the probe takes at most half that limit
        y = None if kappa is None else min(sc.material.yield_shear, 0.5 * kappa * A0_probe)
        return build_model(_with_material(sc, A0_probe, eta0_probe, y))

    k_lat = static_torsional_stiffness(at_rest(glued, A0_sv, mat.eta0))
    A0 = A0_sv * k / k_lat
    probe_eta = mat.eta0 if mat.eta0 > 0 else 1.0
    zeta = _top_mode_damping_ratio(at_rest(scene, A0, probe_eta))
    eta0 = probe_eta * damping_ratio / zeta
    return {"A0": float(A0), "eta0": float(eta0), "slope_Nm_per_deg": k_deg, "shear_modulus_apparent_Pa": float(G),
            "A0_saint_venant": float(A0_sv), "lattice_to_saint_venant": float(k_lat / k), "damping_ratio": float(damping_ratio)}


def precalibrate_yield(exp: Experiment, scene, A0: float, eta0: float, run=None, *, backend: str = "numba-hht",
                       backend_options: dict | None = None) -> dict:
    """Start value of the yield stress τ_y: the measured peak torque through the lattice's plastic torque.

    The continuum's relations are the wrong scale on a coarse lattice: a fully plastic square
    a×a bar carries T_p = τ_y a³/3 (sand-heap analogy), and it first yields at
    T_y = α τ_y a³ (α = 0.208, :func:`macromol.core.grips.first_yield_twist`); but on the 16
    lattice (2×2 particles in the section) the slider's first-loading peak at +3° is 4.1 ×
    τ_y a³/3 (96.7 N·m at τ_y = 70 MPa), so either relation would start τ_y ~4× too high.
    What does hold on the lattice is proportionality: every slider bond's yield force is
    k_d e_y ∝ A0 γ_y = τ_y / (C44/A0), independent of A0, so past yield the torque scales with
    τ_y (measured on 16: peaks 96.68 / 124.30 N·m at 70 / 90 MPa, ratio 0.7778 = 70/90).
    One probe run at the start A0, eta0 and the scene's τ_y therefore gives

        τ_y,start = τ_probe × T_peak,measured / T_peak,probe

    with T_peak the largest |torque| of the first loading (median over specimens). The peak is
    used rather than the point where the first loading departs from its initial slope: with
    0.5 % torque noise the peak moves by 0.5 %, a departure threshold by far more. This is
    the same device as the A0 start (Saint-Venant corrected by the lattice's own stiffness);
    ``plastic_torque_factor`` = T_peak,probe / (τ_probe a³/3) is the lattice's correction to
    the continuum. Data that never yields gives a start that is too low (a lower bound): the
    fit, or its profile check, says so.

    Parameters
    ----------
    exp : Experiment
    scene : Scene
        With the lattice set and a law that yields.
    A0, eta0 : float
        Start values of the other parameters [Pa, Pa·s].
    run : callable, optional
        ``run(A0, eta0, yield_shear) -> dict`` as :func:`evaluate` returns (the fit passes its
        logged runner); None runs :func:`evaluate` here.
    backend : str
    backend_options : dict, optional

    Returns
    -------
    dict
        ``yield_shear`` [Pa], ``probe_yield_shear_Pa``, ``peak_measured_Nm``, ``peak_probe_Nm``,
        ``plastic_torque_factor``, ``probe_status`` and ``note`` (None, or why the probe's
        τ_y was kept).
    """
    if scene.material.law not in YIELDING_LAWS:
        raise ValueError(f"material.law = {scene.material.law!r} has no yield stress to pre-calibrate; "
                         f"allowed: one of {', '.join(YIELDING_LAWS)}")
    kappa = yield_limit_ratio(scene)
    # the scene's τ_y, or half the law's limit at this A0 when the scene's is refused there
    probe = min(scene.material.yield_shear, 0.5 * kappa * A0)
    if run is None:
        task = {"scene": scene, "backend": backend, "options": dict(backend_options or {}), "A0": A0, "eta0": eta0,
                "yield_shear": probe}
        r = evaluate(task)
    else:
        r = run(A0, eta0, probe)
    measured = float(np.median([np.max(np.abs(exp.of(s)[0].torque)) for s in exp.specimens]))
    a = scene.specimen.width
    out = {"yield_shear": probe, "probe_yield_shear_Pa": probe, "peak_measured_Nm": measured, "peak_probe_Nm": None,
           "plastic_torque_factor": None, "probe_status": r["status"], "note": None}
    if r["status"] != "completed" or 0 not in r["branches"]:
        out["note"] = f"the probe run did not complete ({r['message']}): τ_y starts at the probe's {probe / 1e6:.4g} MPa"
        return out
    peak = float(np.max(np.abs(r["branches"][0][1])))
    out.update(peak_probe_Nm=peak, plastic_torque_factor=peak / (probe * a**3 / 3.0))
    if not (peak > 0 and measured > 0):
        out["note"] = f"no first-loading peak to compare: τ_y starts at the probe's {probe / 1e6:.4g} MPa"
        return out
    out["yield_shear"] = probe * measured / peak
    return out


# ======================================================================== the fit
class _Log:
    """The evaluation log in the output folder, rewritten atomically after every evaluation."""

    def __init__(self, folder: Path | None):
        self.folder = folder
        self.rows: list[dict] = []
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)

    def add(self, row: dict):
        self.rows.append(row)
        if self.folder is not None:
            from .fileio import atomic_write as _atomic_write_bytes

            text = "".join(json.dumps(r, default=_jsonable) + "\n" for r in self.rows)
            _atomic_write_bytes(self.folder / "evaluations.jsonl", lambda p: Path(p).write_text(text))

    def write_json(self, name: str, payload: dict):
        if self.folder is not None:
            from .fileio import atomic_write as _atomic_write_bytes

            text = json.dumps(payload, indent=2, default=_jsonable)
            _atomic_write_bytes(self.folder / name, lambda p: Path(p).write_text(text))


def _jsonable(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


class _Runner:
    """Model evaluations through the Dask sweep runner (or serially), cached by parameters."""

    def __init__(self, base: dict, objective: Objective, log: _Log, scheduler, progress: bool,
                 names: Sequence[str] = PARAMETERS):
        self.base, self.obj, self.log = base, objective, log
        self.names = tuple(names)  # the order of the parameter tuples given to run()
        self.cache: dict[tuple, dict] = {}
        self.count = {"point": 0, "jacobian": 0, "profile": 0}
        if "yield_shear" in self.names:
            self.count["precalibration"] = 0  # the probe run of precalibrate_yield
        self.wall = 0.0
        self.scheduler = scheduler
        self._cluster = None
        self._address = None
        self.used_dask = False
        if scheduler is not None and not isinstance(scheduler, str):
            raise ValueError(f"scheduler = {scheduler!r} is not allowed: None, 'local', 'serial' or a scheduler address")
        try:
            from .sweeps import run_tasks  # noqa: F401 (the Dask sweep runner)
            import dask.distributed  # noqa: F401
            self.dask = scheduler != "serial"
        except ImportError:
            # no sweep runner or no Dask: serial, unless the user asked for a cluster by name
            if scheduler not in (None, "serial"):
                raise ValueError(f"scheduler = {scheduler!r} needs dask.distributed and macromol.sweeps; "
                                 f"pip install 'macromol[bench]' or use --scheduler serial") from None
            self.dask = False
        self.bar = None
        if progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(desc="calibrate", unit="run", bar_format="{desc}: {n} runs [{elapsed}{postfix}]")

    def _worth_a_cluster(self) -> bool:
        """Default scheduler: start the LocalCluster only for runs longer than its start-up.

        Starting two worker processes (and loading the numba cache in each) takes a few
        seconds; with runs of a fraction of a second (the 16 and 63 twins) the cluster made
        the fit slower (5.7 → 8.1 s on 16) on this two-core machine.
        """
        if self._address is not None:
            return True
        walls = [r["wall_s"] for r in self.cache.values()]
        return bool(walls) and float(np.median(walls)) >= CLUSTER_MIN_RUN_S

    def _address_for_dask(self):
        if self.scheduler not in (None, "local"):
            return self.scheduler
        if self._address is None:
            # one LocalCluster for the whole fit: a cluster per Jacobian would pay the worker
            # start-up (and the numba cache load) every iteration
            from .sweeps import DEFAULT_WORKERS, start_local_cluster

            with warnings.catch_warnings():
                # "Port 8787 is already in use": another cluster on the machine; a free port is taken
                warnings.simplefilter("ignore", UserWarning)
                self._cluster = start_local_cluster(DEFAULT_WORKERS, dashboard_address=None)
            self._address = self._cluster.scheduler_address
        return self._address

    def close(self):
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None
        if self.bar is not None:
            self.bar.close()

    def run(self, params: Sequence[tuple], kind: str) -> list[dict]:
        """Evaluate [(A0, eta0[, yield_shear]), ...] (the order of ``names``); returns the
        evaluation dicts with ``residual`` added."""
        # 12 significant digits: the same point reached by two routes (x and a profile step
        # back, say) is one run, and ulp differences of exp(ln p) do not make a new one
        key = lambda p: tuple(float(f"{v:.12e}") for v in p)
        todo = [p for p in dict.fromkeys(key(p) for p in params) if p not in self.cache]
        if todo:
            tasks = [{**self.base, **dict(zip(self.names, p))} for p in todo]
            t0 = time.perf_counter()
            if self.dask and (self.scheduler is not None or (len(tasks) > 1 and self._worth_a_cluster())):
                from .sweeps import run_tasks

                results = run_tasks(evaluate, tasks, scheduler=self._address_for_dask(), progress=False,
                                    description="calibrate")
                self.used_dask = True
            else:
                results = [evaluate(t) for t in tasks]
            self.wall += time.perf_counter() - t0
            for p, r in zip(todo, results):
                r["residual"] = self.obj.residual(r["branches"])
                r["rms_rel"] = float(np.linalg.norm(r["residual"]))
                self.cache[p] = r
                self.count[kind] += 1
                self.log.add({"index": sum(self.count.values()), "kind": kind,
                              **{_report_key(n): v for n, v in zip(self.names, p)},
                              "rms_rel": r["rms_rel"], "status": r["status"], "wall_s": r["wall_s"], "steps": r["steps"]})
                if self.bar is not None:
                    self.bar.update(1)
                    shown = {"A0": f"A0 = {p[0]:.4g} Pa", "eta0": f"eta0 = {p[1]:.4g} Pa·s"}
                    if len(p) > 2:
                        shown["yield_shear"] = f"τ_y = {p[2] / 1e6:.4g} MPa"
                    self.bar.set_postfix_str(", ".join(shown.values()) + f", distance {r['rms_rel']:.3g}")
        return [self.cache[key(p)] for p in params]


def _parse_bounds(bounds, start: dict, names: Sequence[str] = PARAMETERS, law: str = "paper",
                  kappa: float | None = None, fixed: Sequence[str] = ()) -> dict:
    """Bounds {name: (lo, hi)} in SI for every parameter in ``names``.

    Default: start ×/÷ 100 (A0), ×/÷ 1e4 (eta0), ×/÷ 10 (yield_shear). A law that yields
    refuses τ_y > κ·A0 (:func:`yield_limit_ratio`): the upper bound of yield_shear is at most
    that limit at the largest A0 the fit may take (A0's upper bound, or A0 itself when fixed);
    below that A0 the limit moves with A0 and the fit projects τ_y onto it (see
    :func:`calibrate`). A given upper bound above it is refused, the default is cut to it.
    With yield_shear held (``fixed``) and A0 free, the lower bound of A0 is at least
    τ_y / κ in the same way.

    Raises
    ------
    ValueError
        An unknown parameter or one the law does not have, bounds that are not
        0 < low < high finite, that do not contain the start, or a yield_shear bound the law
        refuses: one line naming the parameter, the value and what is allowed.
    """
    out = {n: (start[n] / _BOUND_FACTOR[n], start[n] * _BOUND_FACTOR[n]) for n in names}
    given = {}
    for name, value in (bounds or {}).items():
        if name not in names:
            what = (f"{name} is not a parameter of material.law = {law!r}" if name in ALL_PARAMETERS
                    else f"unknown parameter {name!r}")
            raise ValueError(f"bounds: {what}; allowed: {', '.join(names)}")
        unit = _UNIT[name].replace("_", "·")
        try:
            lo, hi = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"bounds of {name} = {value!r} are not allowed: (low, high), two numbers in {unit}") from None
        if not (0 < lo < hi and math.isfinite(hi)):
            raise ValueError(f"bounds of {name} = ({lo!r}, {hi!r}) {unit} are not allowed: 0 < low < high, finite")
        if not lo <= start[name] <= hi:
            raise ValueError(f"bounds of {name} = ({lo:g}, {hi:g}) {unit} do not contain the start {start[name]:g} {unit}; "
                             f"allowed: low ≤ start ≤ high")
        given[name] = out[name] = (lo, hi)
    if "yield_shear" in names and kappa is not None:
        A0_max = start["A0"] if "A0" in fixed else out["A0"][1]
        limit = kappa * A0_max * (1.0 - _LIMIT_MARGIN)
        lo, hi = out["yield_shear"]
        if hi > limit:
            if "yield_shear" in given:
                raise ValueError(
                    f"bounds of yield_shear = ({lo:g}, {hi:g}) Pa are not allowed for material.law = {law!r}: the law "
                    f"refuses τ_y above {kappa:.4g} × A0 (the bonds' yield stretch would leave their basins), i.e. above "
                    f"{kappa * A0_max:.4g} Pa at A0 = {A0_max:.4g} Pa (A0's {'value' if 'A0' in fixed else 'upper bound'}); "
                    f"allowed: high ≤ {limit:.4g} Pa ({limit / 1e6:.4g} MPa)")
            out["yield_shear"] = (lo, limit)
        if "yield_shear" in fixed and "A0" not in fixed:
            # a held τ_y needs A0 ≥ τ_y / κ: the lower bound of A0 is cut up to it
            A0_min = start["yield_shear"] / (kappa * (1.0 - _LIMIT_MARGIN))
            lo, hi = out["A0"]
            if lo < A0_min:
                if "A0" in given:
                    raise ValueError(
                        f"bounds of A0 = ({lo:g}, {hi:g}) Pa are not allowed with yield_shear held at "
                        f"{start['yield_shear']:.4g} Pa: material.law = {law!r} refuses τ_y above {kappa:.4g} × A0; "
                        f"allowed: low ≥ {A0_min:.4g} Pa ({A0_min / 1e9:.4g} GPa)")
                out["A0"] = (A0_min, hi)
    return out


def calibrate(scene, experiment: Experiment, *, lattice=None, backend: str = "numba-hht",
              backend_options: dict | None = None, start: dict | None = None, fix: Sequence[str] = (),
              bounds: dict | None = None, damping_ratio: float = 0.1, points: int = 400, max_evals: int = 30,
              fd_step: float = 0.03, scheduler: str | None = None, out=None, progress: bool = True,
              plot: bool = True, unit_check: bool = True, max_wall_s: float | None = None) -> dict:
    """Fit (A0, eta0) — and τ_y for a law that yields — so that the computed curve matches the measured ones.

    Minimises ‖(T_model − T_exp)/T_peak‖ over the common twist grid of :class:`Objective`
    (the paper's "as close as possible", Fig. 11) with :func:`scipy.optimize.least_squares`
    (trust-region reflective, bounds) in x = ln(p / p_start). The Jacobian is forward
    differences of step ``fd_step`` in x, its columns run together on the Dask sweep runner.

    The parameters are :func:`parameters_for` the scene: (A0, eta0) for the paper's law,
    (A0, eta0, yield_shear) when ``material.law`` is "slider" or "staircase". Such a law
    refuses τ_y > κ·A0 (:func:`yield_limit_ratio`); the box bounds keep τ_y below the limit at
    the largest A0, and a point below that A0 whose τ_y would pass the limit is run with τ_y
    on the limit (1e-3 below it): the distance is flat past it, so the limit acts as a bound
    that moves with A0, and the report says when the fit ends there.

    Parameters
    ----------
    scene : Scene
        The scene whose schedule matches the test (angles, rate, backlash).
    experiment : Experiment
        From :func:`read_experiment`.
    lattice : str, optional
        Replaces the scene's lattice.
    backend : str
        Back-end name.
    backend_options : dict, optional
        Back-end options (e.g. ``{"tol": 1e-5}``).
    start : dict, optional
        ``{"A0": Pa, "eta0": Pa·s, "yield_shear": Pa}``; missing entries come from
        :func:`precalibrate` (A0, eta0) and :func:`precalibrate_yield` (yield_shear, one probe run).
    fix : sequence of str
        Parameters held at their start values (names from :func:`parameters_for`).
    bounds : dict, optional
        ``{name: (lo, hi)}`` in SI; default start ×/÷ 100 (A0), ×/÷ 1e4 (eta0) and ×/÷ 10
        (yield_shear, its upper end cut to the law's limit).
    damping_ratio : float
        ζ for the eta0 pre-calibration.
    points : int
        Grid points per specimen.
    max_evals : int
        Largest number of objective evaluations of the optimiser (Jacobian runs come on top).
    fd_step : float
        Finite-difference step in ln p (0.03 = 3 %): well above the integrator's noise in the
        curve (tol 1e-4), small against the curvature of the objective.
    scheduler : str, optional
        None: a LocalCluster for the fit's duration when one run takes ≥ CLUSTER_MIN_RUN_S (2 s),
        else this process; "local": that LocalCluster always; "serial": this process; an
        address (or a scheduler-file path ending in .json): that cluster.
    out : str or Path, optional
        Folder for ``evaluations.jsonl``, ``calibration.json``, ``overlay.png``, ``fitted_curve.csv``.
    progress : bool
        tqdm bar over the evaluations.
    plot : bool
        Write the overlay plot.
    unit_check : bool
        Run :func:`check_units` first.
    max_wall_s : float, optional
        Wall-time cap per model run (a run that reaches it counts as failed).

    Returns
    -------
    dict
        The report (also written to ``calibration.json``): fitted values lattice-independent
        and raw, start and pre-calibration, residual at start and end, per-specimen distances,
        specimen scatter, uncertainty (std of ln p, relative std, correlation, sensitivities,
        identifiable flags), evaluations, wall time, optimiser status, warnings, outputs.
    """
    from scipy.optimize import least_squares

    from .core.model import build_model

    t_start = time.perf_counter()
    if lattice is not None:
        from .core.scene import parse_lattice

        shape = tuple(lattice) if not isinstance(lattice, str) else parse_lattice(lattice, scene.specimen.length, scene.specimen.width, "--lattice")
        scene = scene.replace(lattice=shape)
    law_name = scene.material.law
    names = parameters_for(scene)
    kappa = yield_limit_ratio(scene)
    fix = list(fix)
    for name in fix:
        if name not in names:
            why = f" for material.law = {law_name!r}" if name in ALL_PARAMETERS else ""
            raise ValueError(f"fix = {name!r} is not allowed{why}: one of {', '.join(names)}")
    free = [p for p in names if p not in fix]
    if not free:
        raise ValueError(f"fix: all of {', '.join(names)} are fixed; nothing to calibrate")
    if isinstance(max_evals, bool) or not isinstance(max_evals, int) or max_evals < 1:
        raise ValueError(f"max_evals = {max_evals!r} is not allowed: an integer ≥ 1")
    if not (0 < fd_step < 1):
        raise ValueError(f"fd_step = {fd_step!r} is not allowed: a number in (0, 1)")
    for p in (bounds or {}):  # names only here, before any run; the values once the start is known
        if p not in names:
            what = (f"{p} is not a parameter of material.law = {law_name!r}" if p in ALL_PARAMETERS
                    else f"unknown parameter {p!r}")
            raise ValueError(f"bounds: {what}; allowed: {', '.join(names)}")
    start = dict(start or {})
    for p in start:
        if p not in names:
            why = f" for material.law = {law_name!r}" if p in ALL_PARAMETERS else ""
            raise ValueError(f"start {p} is not allowed{why}: start values of {', '.join(names)}")
    warnings = []
    unit_ratio = check_units(experiment, scene) if unit_check else None
    first_angle = math.degrees(scene.load.angles[0])
    for s in experiment.specimens:
        b0 = experiment.of(s)[0]
        reach = float(b0.twist[np.argmax(np.abs(b0.twist))])
        if reach * first_angle < 0:
            raise ValueError(f"{experiment.path} specimen {s!r}: the first loading twists to {reach:.4g}°, the scene's "
                             f"load.angles_deg starts with {first_angle:g}°; allowed: the same sign (flip the data's "
                             f"signs or set load.angles_deg)")
        if abs(abs(reach) - abs(first_angle)) > 0.1 * abs(first_angle):
            warnings.append(f"specimen {s!r}: the first loading reaches {reach:.4g}°, the scene's first torsion angle is "
                            f"{first_angle:g}° (set load.angles_deg to the test's schedule)")
    folder = Path(out) if out is not None else None
    log = _Log(folder)

    pre = None
    source = {p: "given" for p in start}
    if any(p not in start for p in PARAMETERS):
        pre = precalibrate(experiment, scene, damping_ratio)
        for p in PARAMETERS:
            if p not in start:
                start[p] = pre[p]
                source[p] = "pre-calibration"
    for p in start:
        if not (start[p] > 0 and math.isfinite(start[p])):
            raise ValueError(f"start {p} = {start[p]!r} is not allowed: a finite number > 0")
    if "yield_shear" in start:
        limit0 = kappa * start["A0"] * (1.0 - _LIMIT_MARGIN)
        if start["yield_shear"] > limit0:
            raise ValueError(f"start yield_shear = {start['yield_shear']:.4g} Pa is not allowed for material.law = "
                             f"{law_name!r} at the start A0 = {start['A0']:.4g} Pa: the law refuses τ_y above "
                             f"{kappa:.4g} × A0; allowed: below {limit0:.4g} Pa ({limit0 / 1e6:.4g} MPa)")
    objective = Objective(experiment, points)
    base = {"scene": scene, "backend": backend, "options": dict(backend_options or {}), "max_wall_s": max_wall_s}
    # validate the back end and its options here, not in a worker
    from .backends import get_backend

    get_backend(backend).validate_options(base["options"])
    runner = _Runner(base, objective, log, scheduler, progress, names)
    pre_yield = None
    try:
        if "yield_shear" in names and "yield_shear" not in start:
            pre_yield = precalibrate_yield(experiment, scene, start["A0"], start["eta0"],
                                           run=lambda a, e, y: runner.run([(a, e, y)], "precalibration")[0])
            if pre_yield["note"]:
                warnings.append(f"yield_shear pre-calibration: {pre_yield['note']}")
            cap = 0.9 * kappa * start["A0"]
            if pre_yield["yield_shear"] > cap:
                # the data is stronger than the law can be at this A0: start inside the limit
                warnings.append(f"yield_shear pre-calibration: {pre_yield['yield_shear'] / 1e6:.4g} MPa is above 0.9 × the "
                                f"law's limit at the start A0 ({kappa * start['A0'] / 1e6:.4g} MPa); starting at {cap / 1e6:.4g} MPa")
            start["yield_shear"] = min(pre_yield["yield_shear"], cap)
            source["yield_shear"] = "pre-calibration"
        bnd = _parse_bounds(bounds, start, names, law_name, kappa, fix)
    except BaseException:
        runner.close()
        raise
    i_A0 = names.index("A0")
    i_y = names.index("yield_shear") if "yield_shear" in names else None
    lo = np.array([math.log(bnd[n][0] / start[n]) for n in free])
    hi = np.array([math.log(bnd[n][1] / start[n]) for n in free])

    def raw_params(x) -> dict:
        v = dict(start)
        for name, xi in zip(free, x):
            v[name] = start[name] * math.exp(float(xi))
        return v

    def x_limit(x) -> float:
        """The largest x of yield_shear the law accepts at this point's A0 (+inf: none)."""
        if i_y is None or "yield_shear" not in free:
            return math.inf
        return math.log(kappa * raw_params(x)["A0"] * (1.0 - _LIMIT_MARGIN) / start["yield_shear"])

    def project(x):
        # a τ_y past the law's limit at this A0 (reachable only when A0 is below its upper
        # bound) is run on the limit: the refusal acts as a bound that moves with A0
        x = np.array(x, dtype=float)
        if i_y is not None and "yield_shear" in free:
            j = free.index("yield_shear")
            x[j] = min(x[j], x_limit(x))
        return x

    def params(x) -> tuple:
        v = raw_params(project(x))
        return tuple(v[n] for n in names)

    def steps(x):
        # forward step, backward where the forward one would leave the bounds (or, for
        # yield_shear, pass the law's limit, where the distance is flat)
        top = hi.copy()
        if i_y is not None and "yield_shear" in free:
            j = free.index("yield_shear")
            top[j] = min(top[j], x_limit(x))
        return np.array([fd_step if x[i] + fd_step <= top[i] else -fd_step for i in range(len(x))])

    def fun(x):
        return runner.run([params(x)], "point")[0]["residual"]

    def jac(x):
        x = project(x)
        h = steps(x)
        pts = [params(x)]
        for i in range(len(x)):
            xi = np.array(x, dtype=float)
            xi[i] += h[i]
            pts.append(params(xi))
        rs = runner.run(pts, "jacobian")
        r0 = rs[0]["residual"]
        return np.column_stack([(rs[i + 1]["residual"] - r0) / h[i] for i in range(len(x))])

    status_payload = {"status": "running", "scene": scene.name, "lattice": list(scene.lattice), "start": start}
    log.write_json("calibration.json", status_payload)
    x0 = np.zeros(len(free))

    def profile_points(x):
        pts, keys = [], []
        for i, name in enumerate(free):
            for sign in (-1.0, 1.0):
                xi = np.array(x, dtype=float)
                xi[i] = min(max(xi[i] + sign * math.log(PROFILE_FACTOR), lo[i]), hi[i])
                xi = project(xi)
                pts.append(xi)
                keys.append((name, sign, float(math.exp(xi[i] - x[i]))))
        return pts, keys

    restarts, nfev, njev, x_from = [], 0, 0, x0
    try:
        while True:
            res = least_squares(fun, x_from, jac=jac, bounds=(lo, hi), method="trf", x_scale=1.0,
                                ftol=1e-6, xtol=1e-4, gtol=1e-8, max_nfev=max_evals - nfev)
            nfev += int(res.nfev)
            njev += int(res.njev or 0)
            x_fit = project(res.x)  # the point actually run (τ_y on the law's limit if past it)
            J = jac(x_fit)  # at the solution (cached runs when res.jac was taken there)
            best = runner.run([params(x_fit)], "point")[0]
            # profile check, robust where the finite-difference Jacobian only sees integrator
            # noise: the distance with one parameter ×/÷ PROFILE_FACTOR (the others at the fit)
            prof_x, prof_keys = profile_points(x_fit)
            prof_runs = runner.run([params(x) for x in prof_x], "profile")
            # a profile point clearly better than the fit: the optimiser stopped on a plateau
            # (d(curve)/d(ln eta0) → 0 as eta0 → 0, so a start far below the damping that
            # shows in the curve sees no slope): start again from there, twice at most
            s2_here = float(best["residual"] @ best["residual"]) / max(len(best["residual"]) - len(free), 1) * objective.inflation
            gains = [float(best["residual"] @ best["residual"] - pr["residual"] @ pr["residual"]) / max(s2_here, 1e-300)
                     for pr in prof_runs]
            j = int(np.argmax(gains))
            if gains[j] > 4.0 and len(restarts) < 2 and max_evals - nfev >= 3:
                restarts.append({"from_x": x_fit.tolist(), "to_x": prof_x[j].tolist(), "delta_chi2_gain": gains[j],
                                 **{_report_key(n): v for n, v in zip(names, params(prof_x[j]))}})
                x_from = prof_x[j]
                continue
            break
        fit = dict(zip(names, params(x_fit)))
        first = runner.run([params(x0)], "point")[0]
    finally:
        runner.close()
    A0_fit, eta0_fit = fit["A0"], fit["eta0"]
    r = best["residual"]
    n, k = len(r), len(free)
    # Gauss–Newton covariance of x = ln p: s² (JᵀJ)⁻¹, s² = Σr²/(N − k), inflated where the
    # grid is denser than the data (interpolated points are not independent errors)
    s2 = float(r @ r) / max(n - k, 1) * objective.inflation
    JTJ = J.T @ J
    sens = {name: float(np.linalg.norm(J[:, i])) for i, name in enumerate(free)}  # RMS d(e)/d(ln p)
    try:
        cov = s2 * np.linalg.inv(JTJ)
        if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) < 0):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.inf)
    std = {name: float(math.sqrt(cov[i, i])) if math.isfinite(cov[i, i]) else float("inf") for i, name in enumerate(free)}
    corr_matrix = None
    if k >= 2 and np.all(np.isfinite(np.diag(cov))) and np.all(np.diag(cov) > 0):
        d = np.sqrt(np.diag(cov))
        corr_matrix = {a: {b: float(cov[i, j] / (d[i] * d[j])) for j, b in enumerate(free)} for i, a in enumerate(free)}
    # the one correlation of a two-parameter fit (the report's key since issue 9)
    corr = corr_matrix[free[0]][free[1]] if (k == 2 and corr_matrix is not None) else None
    # Δχ² < 4: the data cannot tell the parameter apart over a factor PROFILE_FACTOR (2σ)
    rb2 = float(r @ r)
    profile = {}
    for (name, sign, factor), pr in zip(prof_keys, prof_runs):
        dchi2 = (float(pr["residual"] @ pr["residual"]) - rb2) / max(s2, 1e-300)
        entry = profile.setdefault(name, {})
        entry["low" if sign < 0 else "high"] = {"factor": factor, "rms_rel": pr["rms_rel"], "delta_chi2": dchi2,
                                                "status": pr["status"]}
    identifiable = {name: bool(std[name] < 0.5 and min(profile[name]["low"]["delta_chi2"],
                                                       profile[name]["high"]["delta_chi2"]) > 4.0) for name in free}
    on_limit = (i_y is not None and "yield_shear" in free
                and fit["yield_shear"] >= kappa * A0_fit * (1.0 - 2 * _LIMIT_MARGIN))
    for name in free:
        if not identifiable[name]:
            other = [o for o in free if o != name]
            ratio = f"; d(curve)/d(ln {name}) is {sens[name] / sens[other[0]]:.2g}× d(curve)/d(ln {other[0]})" if other and sens[other[0]] > 0 else ""
            why = {"eta0": " — the pair damping acts only through velocities: at a quasi-static rate the curve hardly depends "
                           "on it; fix it (--fix eta0) or fit data taken at a rate where the damping shows",
                   "yield_shear": (" — it ended on the law's limit, where the distance is flat by construction (next warning)"
                                   if on_limit else
                                   " — the yield stress shows only where the curve yields: the test must twist past the "
                                   "point where the first loading leaves its initial slope; otherwise fix it (--fix yield_shear)"),
                   }.get(name, "")
            dch = min(profile[name]["low"]["delta_chi2"], profile[name]["high"]["delta_chi2"])
            warnings.append(f"{name} is not identifiable from these curves: std of ln {name} = {std[name]:.3g}, "
                            f"Δχ² = {dch:.3g} for {name} ×/÷ {PROFILE_FACTOR:g}{ratio}{why}")
    for name in free:
        for side in ("low", "high"):
            e = profile[name][side]
            if e["delta_chi2"] < -4.0:
                warnings.append(f"the fit is not at a minimum: {name} × {e['factor']:.3g} lowers the distance to "
                                f"{e['rms_rel']:.4g} (Δχ² = {e['delta_chi2']:.3g}); start {name} nearer that value "
                                f"or allow more evaluations")
    yield_limit = None
    if i_y is not None:
        at_fit = kappa * A0_fit
        yield_limit = {"ratio_to_A0": kappa, "at_fitted_A0_Pa": at_fit, "reached": bool(on_limit),
                       "note": "the law refuses yield_shear above ratio_to_A0 × A0 (material.law = "
                               f"{law_name!r}: the bonds' yield stretch would leave their basins)"}
        if on_limit:
            warnings.append(f"yield_shear ended on the law's limit ({at_fit / 1e6:.4g} MPa = {kappa:.4g} × A0): the data asks "
                            f"for a larger yield stress than material.law = {law_name!r} can carry at this A0")
    if best["status"] != "completed":
        warnings.append(f"the run at the fitted values did not complete: {best['message']}")
    if res.status == 0 or nfev >= max_evals:
        warnings.append(f"the optimiser stopped at the evaluation budget (max_evals = {max_evals}) before converging")

    fitted_model = build_model(_with_material(scene, A0_fit, eta0_fit, fit.get("yield_shear")))
    law = fitted_model.law
    fitted = {"A0_Pa": A0_fit, "A0_GPa": A0_fit / 1e9, "eta0_Pa_s": eta0_fit,
              "raw": {"A": law.A, "A_unit": f"N/m^{7 + law.p}", "f_N_s_per_m": law.f, "p": law.p},
              "shear_modulus_C44_Pa": law.elastic_constants()["C44"]}
    start_report = {"A0_Pa": start["A0"], "eta0_Pa_s": start["eta0"], "source": source, "precalibration": pre}
    bounds_report = {"A0_Pa": list(bnd["A0"]), "eta0_Pa_s": list(bnd["eta0"])}
    if i_y is not None:
        fitted.update(yield_shear_Pa=fit["yield_shear"], yield_shear_MPa=fit["yield_shear"] / 1e6,
                      yield_strain=fit["yield_shear"] / fitted["shear_modulus_C44_Pa"])
        start_report.update(yield_shear_Pa=start["yield_shear"], precalibration_yield=pre_yield)
        bounds_report["yield_shear_Pa"] = list(bnd["yield_shear"])
    report = {
        "status": "completed" if res.success else "stopped",
        "fitted_run_status": best["status"],
        "scene": scene.name, "lattice": list(scene.lattice), "spacing_mm": law.spacing * 1e3,
        "backend": backend, "backend_options": base["options"],
        "experiment": experiment.summary(),
        "unit_check_slope_to_saint_venant": unit_ratio,
        "law": law_name, "parameters": list(names),
        "fitted_parameters": free, "fixed_parameters": list(fix),
        "start": start_report,
        "bounds": bounds_report,
        "fitted": fitted,
        "yield_limit": yield_limit,
        "residual": {"rms_rel": float(np.linalg.norm(r)), "rms_Nm": float(np.linalg.norm(r)) * objective.scale,
                     "start_rms_rel": first["rms_rel"], "grid_points": n, "per_specimen": objective.per_specimen(best["branches"])},
        "scatter": objective.scatter(),
        "uncertainty": {"method": "Gauss–Newton: s²(JᵀJ)⁻¹ from the finite-difference Jacobian at the solution, "
                                  "s² = residual variance × grid/data inflation; assumes independent errors",
                        "std_ln": std, "rel_std_pct": {n_: 100.0 * (math.exp(v) - 1.0) if math.isfinite(v) and v < 50 else float("inf")
                                                       for n_, v in std.items()},
                        "correlation": corr, "correlation_matrix": corr_matrix,
                        "sensitivity_rms_rel_per_ln": sens, "identifiable": identifiable,
                        "inflation": objective.inflation, "profile": profile,
                        "profile_note": f"distance with one parameter ×/÷ {PROFILE_FACTOR:g} (others at the fit); "
                                        "Δχ² = change of the residual sum of squares / s²; identifiable: std of ln p < 0.5 "
                                        "and Δχ² > 4 both ways"},
        "evaluations": {"total": sum(runner.count.values()), **runner.count, "optimizer_nfev": nfev,
                        "optimizer_njev": njev},
        "wall_s": time.perf_counter() - t_start, "model_wall_s": runner.wall,
        "optimizer": {"status": int(res.status), "message": res.message, "x_ln_ratio": res.x.tolist(),
                      "restarts": restarts},
        "parallel": ("dask " + (scheduler if scheduler not in (None, "local") else "LocalCluster")) if runner.used_dask else
                    "serial" + (f" (runs shorter than {CLUSTER_MIN_RUN_S:g} s: no LocalCluster)" if runner.dask else ""),
        "warnings": warnings,
    }
    outputs = {}
    if folder is not None:
        outputs["evaluations"] = str(folder / "evaluations.jsonl")
        outputs["report"] = str(folder / "calibration.json")
        _write_curve(folder / "fitted_curve.csv", best["branches"])
        outputs["fitted_curve"] = str(folder / "fitted_curve.csv")
        if plot:
            tau = f", τ_y = {fit['yield_shear'] / 1e6:.4g} MPa" if i_y is not None else ""
            plot_overlay(experiment, best["branches"], folder / "overlay.png", start_branches=first["branches"],
                         title=f"{scene.name} [{'x'.join(map(str, scene.lattice))}]: A0 = {A0_fit / 1e9:.4g} GPa, "
                               f"eta0 = {eta0_fit:.3g} Pa·s{tau}, distance {np.linalg.norm(r):.3g}")
            outputs["overlay"] = str(folder / "overlay.png")
    report["outputs"] = outputs
    report["wall_s"] = time.perf_counter() - t_start
    report = _finite(report)  # strict JSON: an undetermined std is null, not Infinity
    log.write_json("calibration.json", report)
    return report


def _finite(o):
    """Non-finite floats → None, recursively (``json`` would write Infinity/NaN)."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, (float, np.floating)) and not math.isfinite(o):
        return None
    return o


def _write_curve(path: Path, branches: dict):
    from .fileio import atomic_write as _atomic_write_bytes

    lines = ["branch,twist_deg,torque_Nm"]
    for b, (tw, T) in sorted(branches.items()):
        lines += [f"{b},{a:.9g},{t:.9g}" for a, t in zip(tw, T)]
    text = "\n".join(lines) + "\n"
    _atomic_write_bytes(path, lambda p: Path(p).write_text(text))


def plot_overlay(exp: Experiment, branches: dict, path, start_branches: dict | None = None, title: str = ""):
    """Overlay of measured (markers, one colour per specimen) and fitted (line) curves, Fig. 11 form."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .fileio import atomic_write as _atomic_write_bytes

    fig, ax = plt.subplots(figsize=(7, 4.5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, s in enumerate(exp.specimens):
        for j, b in enumerate(exp.of(s)):
            ax.plot(b.twist, b.torque, ".", ms=2.5, color=colours[i % len(colours)], alpha=0.6,
                    label=f"measured, specimen {s}" if j == 0 else None)
    if start_branches:
        for j, (_, (tw, T)) in enumerate(sorted(start_branches.items())):
            ax.plot(tw, T, ":", color="grey", lw=1.2, label="start" if j == 0 else None)
    for j, (_, (tw, T)) in enumerate(sorted(branches.items())):
        ax.plot(tw, T, "-", color="black", lw=1.5, label="fitted" if j == 0 else None)
    ax.set_xlabel("twist, backlash removed [deg]")
    ax.set_ylabel("torque [N·m]")
    ax.axhline(0, color="0.8", lw=0.8)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    _atomic_write_bytes(Path(path), lambda p: fig.savefig(p, dpi=120, format="png"))
    plt.close(fig)


# ======================================================================== twin experiments
def synthesize_experiment(scene, A0: float, eta0: float, path, *, noise_rel: float = 0.0, seed: int = 0,
                          specimen: str = "twin", backend: str = "numba-hht", backend_options: dict | None = None,
                          yield_shear: float | None = None) -> dict:
    """Write a CSV of a computed curve at known (A0, eta0[, yield_shear]), optionally with torque noise.

    The twin experiment of the tests: the model plays the testing machine. All samples are
    written with their paper mode (backlash modes included, so the reader removes them);
    Gaussian noise of standard deviation ``noise_rel`` × peak |torque| is added to the torque.
    ``yield_shear`` [Pa] replaces the scene's τ_y (a law that yields; None: the scene's).

    Returns
    -------
    dict
        ``path``, ``rows``, ``peak_torque_Nm``, ``noise_Nm``, ``status``, ``wall_s``.
    """
    t0 = time.perf_counter()
    from .backends import get_backend
    from .core.model import build_model

    model = build_model(_with_material(scene, A0, eta0, yield_shear))
    res = get_backend(backend)(model, **(backend_options or {})).run()
    s = res.samples.sort_values(COL.t, kind="stable")
    T = s[COL.torque].to_numpy()
    peak = float(np.max(np.abs(T)))
    rng = np.random.default_rng(seed)
    Tn = T + rng.normal(0.0, noise_rel * peak, size=len(T)) if noise_rel > 0 else T
    tw = np.degrees(s[COL.twist].to_numpy())
    lines = ["specimen,mode,twist_deg,torque_Nm"]
    lines += [f"{specimen},{int(m)},{a:.10g},{t:.10g}" for m, a, t in zip(s[COL.mode].to_numpy(), tw, Tn)]
    Path(path).write_text("\n".join(lines) + "\n")
    return {"path": str(path), "rows": len(T), "peak_torque_Nm": peak, "noise_Nm": noise_rel * peak,
            "status": res.status, "wall_s": time.perf_counter() - t0}


# ======================================================================== command line
def add_arguments(p) -> None:
    """The options of ``macromol calibrate`` (the scene arguments come from the CLI)."""
    p.add_argument("--experiment", required=True, metavar="FILE.csv",
                   help="measured curves: columns twist_deg, torque_Nm [, specimen, mode, time_s] (README 'Calibration data')")
    p.add_argument("--backlash", action="store_true",
                   help="the data (without a mode column) still contains the backlash stretches: find and remove them")
    p.add_argument("--twist-factor", type=float, default=1.0,
                   help="multiply the measured twist, e.g. 0.3333 for full-specimen angles on the modelled third (default 1)")
    p.add_argument("--backend", default="numba-hht", help="back end name (default: %(default)s)")
    p.add_argument("--tol", type=float, help="the back end's tolerance knob")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="other back-end option (repeatable)")
    p.add_argument("--time-scale", type=float, help="run the schedule K times faster (sets load.time_scale)")
    p.add_argument("--start-A0", type=float, metavar="GPA", help="start A0 [GPa] (default: elastic pre-calibration)")
    p.add_argument("--start-eta0", type=float, metavar="PA_S", help="start eta0 [Pa·s] (default: from --damping-ratio)")
    p.add_argument("--damping-ratio", type=float, default=0.1,
                   help="damping ratio of the highest lattice mode for the eta0 start (default %(default)s)")
    p.add_argument("--start-yield-shear", type=float, metavar="MPA",
                   help="start yield stress τ_y [MPa] (laws that yield, material.law = slider or staircase; default: "
                        "pre-calibrated from the measured peak torque with one probe run at the scene's value)")
    p.add_argument("--fix", action="append", default=[], choices=list(ALL_PARAMETERS),
                   help="hold a parameter at its start (repeatable); the fitted set is A0, eta0 for the paper's law "
                        "and A0, eta0, yield_shear for a law that yields")
    p.add_argument("--A0-bounds", metavar="LO,HI", help="bounds of A0 [GPa] (default: start ×/÷ 100)")
    p.add_argument("--eta0-bounds", metavar="LO,HI", help="bounds of eta0 [Pa·s] (default: start ×/÷ 1e4)")
    p.add_argument("--yield-shear-bounds", metavar="LO,HI",
                   help="bounds of yield_shear [MPa] (laws that yield; default: start ×/÷ 10, the upper end cut to the "
                        "largest τ_y the law accepts, which is proportional to A0)")
    p.add_argument("--points", type=int, default=400, help="twist-grid points per specimen (default %(default)s)")
    p.add_argument("--max-evals", type=int, default=30, help="objective evaluations of the optimiser (default %(default)s)")
    p.add_argument("--fd-step", type=float, default=0.03, help="finite-difference step in ln p of every fitted parameter (default %(default)s)")
    p.add_argument("--scheduler", help="Dask scheduler address, 'local' (a LocalCluster), or 'serial' "
                                       "(default: a LocalCluster when one run takes 2 s or more, else serial)")
    p.add_argument("--max-wall", type=float, help="wall-time cap of one model run [s]")
    p.add_argument("--skip-unit-check", action="store_true", help="accept data whose initial slope looks like the wrong units")
    p.add_argument("--out", help="output folder (default: runs/calibrate-SCENE-LATTICE-KEY, KEY a hash of the scene, "
                                 "the data and the options)")
    p.add_argument("--overwrite", action="store_true", help="replace the calibration in an occupied output folder")
    p.add_argument("--no-plot", action="store_true", help="no overlay plot")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the fit (parameters, uncertainty, residual) as JSON on stdout")


def _bounds_arg(text: str | None, name: str, unit_factor: float):
    """``LO,HI`` of a ``--NAME-bounds`` option in its command-line unit → (lo, hi) in SI (None: not given)."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        lo, hi = (float(x) * unit_factor for x in parts)
    except ValueError:
        raise ValueError(f"{_BOUNDS_OPTION[name]} {text!r} is not allowed: LO,HI (two numbers)") from None
    return lo, hi


def run_command(args, print_json) -> int:
    """``macromol calibrate``: read, fit, report; exit 0 converged, 1 stopped or failed."""
    from .core import load_scene

    overrides = list(args.overrides)
    if args.time_scale is not None:
        overrides.append(f"load.time_scale={args.time_scale}")
    scene = load_scene(args.scene, overrides=overrides, lattice=args.lattice)
    exp = read_experiment(args.experiment, backlash=args.backlash, twist_factor=args.twist_factor)
    from .backends.base import parse_key_values

    options = parse_key_values(args.option)
    if args.tol is not None:
        from .backends import get_backend

        options[get_backend(args.backend).tolerance_option()] = args.tol
    start = {}
    if args.start_A0 is not None:
        start["A0"] = args.start_A0 * 1e9
    if args.start_eta0 is not None:
        start["eta0"] = args.start_eta0
    if args.start_yield_shear is not None:
        start["yield_shear"] = args.start_yield_shear * 1e6
    bounds = {}
    for name, text, factor in (("A0", args.A0_bounds, 1e9), ("eta0", args.eta0_bounds, 1.0),
                               ("yield_shear", args.yield_shear_bounds, 1e6)):
        b = _bounds_arg(text, name, factor)
        if b is not None:
            bounds[name] = b
    out = args.out if args.out is not None else Path("runs") / _default_folder_name(scene, args, options)
    from .outputs import claim_folder

    # before any model run: a bad or occupied folder, or one another process writes (issue 21)
    lock = claim_folder(out, overwrite=args.overwrite, results=CALIBRATION_FILES)
    out = Path(out)
    try:
        return _calibrate_into(args, scene, exp, options, start, bounds, out, print_json)
    finally:
        lock.release()


#: the files of one calibration (what ``--overwrite`` replaces)
CALIBRATION_FILES = ("evaluations.jsonl", "calibration.json", "fitted_curve.csv", "overlay.png")


def _default_folder_name(scene, args, options) -> str:
    """``calibrate-SCENE-LATTICE-KEY``, KEY a short hash of what the fit depends on."""
    import hashlib

    try:
        data = hashlib.sha256(Path(args.experiment).read_bytes()).hexdigest()
    except OSError:
        data = str(args.experiment)
    ident = {"scene_hash": scene.hash(), "experiment": data, "backend": args.backend, "options": options,
             **{k: getattr(args, k, None) for k in ("backlash", "twist_factor", "start_A0", "start_eta0", "damping_ratio",
                                                     "fix", "A0_bounds", "eta0_bounds", "points", "max_evals", "fd_step")}}
    # the yield parameter's options only when given: the paper's law keeps its folder names
    ident.update({k: getattr(args, k) for k in ("start_yield_shear", "yield_shear_bounds")
                  if getattr(args, k, None) is not None})
    key = hashlib.sha256(json.dumps(ident, sort_keys=True, default=_jsonable).encode()).hexdigest()[:12]
    return f"calibrate-{scene.name}-{'x'.join(map(str, scene.lattice))}-{key}"


def _calibrate_into(args, scene, exp, options, start, bounds, out, print_json) -> int:
    import sys

    rep = calibrate(scene, exp, backend=args.backend, backend_options=options, start=start, fix=args.fix, bounds=bounds,
                    damping_ratio=args.damping_ratio, points=args.points, max_evals=args.max_evals, fd_step=args.fd_step,
                    scheduler=args.scheduler, out=out, progress=not (args.json or args.no_progress), plot=not args.no_plot,
                    unit_check=not args.skip_unit_check, max_wall_s=args.max_wall)
    if args.json:
        print_json(rep)
    else:
        _print_report(rep)
    for w in rep["warnings"]:
        print(f"macromol: warning: {w}", file=sys.stderr)
    return 0 if rep["status"] == "completed" and rep["fitted_run_status"] == "completed" else 1


def _print_report(rep: dict) -> None:
    f, st, u, res, ev = rep["fitted"], rep["start"], rep["uncertainty"], rep["residual"], rep["evaluations"]
    lat = "x".join(map(str, rep["lattice"]))
    print(f"calibrate {rep['scene']} [{lat}] with {rep['backend']} against {rep['experiment']['path']} "
          f"({len(rep['experiment']['specimens'])} specimen(s)): {rep['status']} — {rep['optimizer']['message']}")
    tau_st = (f", τ_y = {st['yield_shear_Pa'] / 1e6:.6g} MPa ({st['source']['yield_shear']})"
              if "yield_shear_Pa" in st else "")
    tau_fit = f", τ_y = {f['yield_shear_MPa']:.6g} MPa" if "yield_shear_MPa" in f else ""
    print(f"  start : A0 = {st['A0_Pa'] / 1e9:.6g} GPa ({st['source']['A0']}), eta0 = {st['eta0_Pa_s']:.6g} Pa·s "
          f"({st['source']['eta0']}){tau_st}")
    print(f"  fitted: A0 = {f['A0_GPa']:.6g} GPa, eta0 = {f['eta0_Pa_s']:.6g} Pa·s{tau_fit}   (lattice-independent)")
    print(f"          A = {f['raw']['A']:.6g} {f['raw']['A_unit']}, f = {f['raw']['f_N_s_per_m']:.6g} N·s/m   "
          f"(raw eq. 3, l = {rep['spacing_mm']:.4g} mm); lattice C44 = {f['shear_modulus_C44_Pa'] / 1e9:.4g} GPa")
    g = lambda v, fmt=".3g": "undetermined" if v is None else format(v, fmt)
    for name in rep["fitted_parameters"]:
        prof = u["profile"][name]
        print(f"  {name:<5}: std of ln = {g(u['std_ln'][name])} (±{g(u['rel_std_pct'][name])} %), sensitivity "
              f"{u['sensitivity_rms_rel_per_ln'][name]:.3g} per ln, Δχ² ×/÷{PROFILE_FACTOR:g} = "
              f"{g(prof['low']['delta_chi2'])} / {g(prof['high']['delta_chi2'])}, "
              f"{'identifiable' if u['identifiable'][name] else 'NOT identifiable'}")
    cm, names = u.get("correlation_matrix"), rep["fitted_parameters"]
    if cm is not None:
        pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
        print("  correlation of " + "; ".join(f"ln {a}, ln {b}: {cm[a][b]:.3f}" for a, b in pairs))
    if rep.get("yield_limit"):
        yl = rep["yield_limit"]
        print(f"  yield_shear limit of the law at the fitted A0: {yl['at_fitted_A0_Pa'] / 1e6:.4g} MPa "
              f"({yl['ratio_to_A0']:.4g} × A0){' — reached' if yl['reached'] else ''}")
    print(f"  distance (RMS / peak torque): {res['rms_rel']:.4g} ({res['rms_Nm']:.4g} N·m), start {res['start_rms_rel']:.4g}; "
          + ", ".join(f"specimen {s}: {v:.4g}" for s, v in res["per_specimen"].items()))
    sc = rep["scatter"]
    if sc.get("rms_rel") is not None:
        print(f"  specimen scatter: {sc['rms_rel']:.4g} of the peak torque ({sc['rms_Nm']:.4g} N·m) on branches {sc['branches']}")
    pre_runs = f", {ev['precalibration']} pre-calibration" if "precalibration" in ev else ""
    print(f"  {ev['total']} model runs ({ev['point']} points, {ev['jacobian']} Jacobian, {ev['profile']} profile{pre_runs}), "
          f"{rep['wall_s']:.3g} s wall ({rep['parallel']})")
    for k, v in rep["outputs"].items():
        print(f"  {k}: {v}")
