"""Measured curves: the CSV read and validated, backlash removed, each specimen split into branches.

Contract: :func:`read_experiment` returns an :class:`Experiment` or raises one ``ValueError``
naming the file, the row, the column, the value and what is allowed; :func:`check_units`
compares the initial slope with Saint-Venant's stiffness; :func:`model_branches` splits a
run's samples the same way, so model and measurement are compared branch by branch.
:func:`synthesize_experiment` writes the twin experiment of the tests.
"""
from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.columns import COL
from .parameters import with_material

__all__ = ["CSV_REQUIRED", "CSV_OPTIONAL", "Branch", "Experiment", "read_experiment", "initial_slope", "check_units",
           "branch_of_mode", "model_branches", "synthesize_experiment"]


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
#: mode → branch: the stretches of monotone twist between two reversals of the drive
#: (1, 2 | 3, 4, 5 | 6, 7, 8 | 9 for the nine-mode schedule; 1, 2 | 3 for one-way)
_BRANCH = {1: 0, 2: 0, 3: 1, 4: 1, 5: 1, 6: 2, 7: 2, 8: 2, 9: 3}
_BACKLASH_MODES = (1, 4, 7)
#: hysteresis of the reversal detector when the file has no mode column (fraction of the
#: specimen's twist span): smaller wiggles of measured twist are noise, not a reversal
_REVERSAL_FRACTION = 0.02
#: |torque| below this fraction of the specimen's peak counts as zero torque (backlash)
_ZERO_FRACTION = 0.01
#: the unit check accepts an initial slope within this factor of the part's Saint-Venant stiffness
_UNIT_WINDOW = 30.0


def branch_of_mode(mode: int) -> int:
    """Branch index (0 = first loading, 1 = first reversal, ...) of a paper mode 1–9.

    Parameters
    ----------
    mode : int

    Returns
    -------
    int
    """
    return _BRANCH[int(mode)]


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
        """Twist range of the branch [deg] (0 for an empty one)."""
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
        """The branches of one specimen, in file order.

        Parameters
        ----------
        specimen : str

        Returns
        -------
        list of Branch
        """
        return [b for b in self.branches if b.specimen == specimen]

    def summary(self) -> dict:
        """What the report says about the data: per specimen its points, branches, twist range,
        peak torque and backlash removed; whether modes were given; the peak torque.

        Returns
        -------
        dict
        """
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


def initial_slope(b: Branch) -> float:
    """Initial slope dT/dθ of a loading branch [N·m/deg]: a line through its lower 30 % of torque.

    Real AlMg6 curves yield early; the low-torque part is the elastic one (with fewer than
    three points there, the first tenth of the branch).

    Parameters
    ----------
    b : Branch

    Returns
    -------
    float
        NaN where the points have no twist range.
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
    from ..core.grips import saint_venant_stiffness

    spec = scene.specimen
    k_sv = saint_venant_stiffness(scene.material.shear_modulus, spec.width, spec.length) * math.pi / 180.0  # N·m/deg
    out = {}
    for s in exp.specimens:
        b = exp.of(s)[0]
        ratio = abs(initial_slope(b)) / k_sv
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
    from ..core.curves import remove_backlash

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
    from ..backends import get_backend
    from ..core.model import build_model

    model = build_model(with_material(scene, A0, eta0, yield_shear))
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
