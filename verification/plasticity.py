"""What the paper's force law can do plastically: ``macromol verify plasticity`` (issue 16 §1).

Contract: :func:`plasticity` returns records in the ``verify`` format (:class:`Record`) in
four parts, each ``case["part"]``:

- ``onset``: for one-way torsion with unloading, the smallest scheduled twist whose
  unloading leaves an irreversible twist, by bisection, per lattice and (p, s, R); beside
  it the surface shear strain γ = rθ/L at onset and its ratio to AlMg6's yield strain.
  Verdict ``claim-true`` / ``claim-false`` for the paper's Fig. 11 (a residual twist after
  unloading from the modelled +30°: the onset's bar twist is at most 30°);
- ``mechanism``: in the run just above onset, which bonds left their root's basin (by
  lattice distance class and by layer gap: next to a grip or inside), at the peak and after
  unloading, and the layer-rotation slips;
- ``law``: per stable root of eq. (3), the stretch at the force extremum and at the basin
  edge (the neighbouring unstable root), and the twist a rigid-layer, uniform-twist
  estimate needs to bring the most strained bond of each class there;
- ``viscous``: the Kelvin–Voigt loop a large eta0 opens (residual twist and loop energy
  against eta0 and a 10× rate change).

Runs are cached on disk (``VerifyOptions.cache_dir``/plasticity, one ``macromol run``-style
folder per run with ``samples.parquet``, ``run.json``, ``state.parquet``): a re-run with
the same scene values, back end and options reuses them. The records found so far are
rewritten atomically to ``records.json`` there after every case.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from ..progress import progress_bar
from ..fileio import atomic_write, json_default
from ..runfiles import RunResult
from ..core.columns import COL
from ..core.forcelaw import ForceLaw, lattice_distances
from .records import Record, VerifyOptions, material_overrides
from .runstore import RunStore as _RunStore

__all__ = ["plasticity", "onset_bisection", "irreversibility", "mechanism", "law_figures", "law_curve", "rigid_twist_figures",
           "viscous", "RunStore", "ONSET_OVERRIDES", "GRID", "ALMG6"]

SCENE = "one-way-torsion"
#: one-way torsion with unloading. The control angle is 10× the scene's (0.1°): the runs'
#: cost is about one HHT step per control instant (the step is capped at the control
#: interval), and the residual is read by interpolating the torque's crossings between
#: samples, not at a control instant, so elastic runs still come out at |residual| ≲ 1e-3°
#: against the 0.1° criterion. Samples at every control instant (at 0.25° sampling the
#: contact twist of a short run came out 0.2° off).
#: load.initial_backlash stays false (the scene's): the residual is measured from contact
#: here (:func:`irreversibility`), not from the curve figures, which count the backlash
#: free play of that schedule as twist
ONSET_OVERRIDES = ("load.schedule=one-way", "load.unload=true", "load.initial_backlash=false",
                   "load.control_angle_deg=0.1", "output.sample_angle_deg=0.1")
#: parameter grid of the onset map (issue 16)
GRID = {"p": (0, 2), "s": (0.55, 0.75, 0.95), "range": (2, 3)}
#: the bisection's bracket [deg, scheduled drive angle past the start at contact]: above
#: ~120° the sockets may lose hold of the bar (end layer off the socket bottom)
ONSET_MAX_DEG = 120.0
ONSET_TOL_DEG = 2.0
#: step of the ladder before the bisection (the paper's angle)
LADDER_STEP_DEG = 30.0
#: an unloading leaves an irreversible twist when the residual exceeds this and the control resolution
IRREVERSIBLE_DEG = 0.1
#: the paper's modelled angles (+90/−60/+30° on the specimen, a third on the part)
PAPER_ANGLE_DEG = 30.0
#: AlMg6, annealed: σ0.2 150–170 MPa, E ≈ 71 GPa, ν ≈ 0.34 → G ≈ 26.5 GPa; von Mises shear
#: yield τ_y = σ0.2/√3 (handbook values, issue 16)
ALMG6 = {"sigma02_MPa": (150.0, 170.0), "shear_modulus_GPa": 26.5}
#: viscous route: eta0 values [Pa·s] and rate factors (load.time_scale) on an elastic twist
VISCOUS_ETA0 = (5e3, 1e8, 1e9, 1e10)
VISCOUS_RATES = (1.0, 10.0)
VISCOUS_ANGLE_DEG = 10.0


def almg6_yield_strain() -> tuple[float, float]:
    """(low, high) engineering shear yield strain γ_y = σ0.2 / (√3 G) of AlMg6.

    Returns
    -------
    (float, float)
        From the handbook range of σ0.2 (:data:`ALMG6`).
    """
    G = ALMG6["shear_modulus_GPa"] * 1e3
    lo, hi = ALMG6["sigma02_MPa"]
    return lo / math.sqrt(3) / G, hi / math.sqrt(3) / G


# ---- runs on disk --------------------------------------------------------------------------------
class RunStore(_RunStore):
    """Cached runs of the onset scene (:data:`SCENE`) with numba-hht at its defaults.

    A :class:`macromol.verification.runstore.RunStore` whose cached run counts only when it
    kept its particle states (the mechanism reads them).

    Parameters
    ----------
    folder : path or None
        Where the runs are kept (None: nothing kept).
    max_wall_s : float
        Wall-time cap of one run [s].
    backend : str
    """

    def __init__(self, folder, max_wall_s: float = 600.0, backend: str = "numba-hht"):
        super().__init__(folder, max_wall_s=max_wall_s, scene=SCENE, backend=backend)

    def _load_matching(self, folder, ident):
        result = super()._load_matching(folder, ident)
        return result if result is not None and result.states else None


# ---- one run: irreversible twist, measured from contact ---------------------------------------------
def irreversibility(result: RunResult, model) -> dict:
    """Residual twist of a one-way run with unloading, measured from contact.

    The twist at which the torque first reaches the schedule's zero-torque threshold while
    loading (the bar held by both grips) is the reference; the residual is the twist where
    the unloading brings the torque back to that threshold, minus the reference. The same
    threshold at both ends makes its elastic offset cancel; the backlash free play (the
    rigid turn before the second grip bites) is not counted.

    Returns
    -------
    dict
        ``outcome`` ("elastic", "irreversible" or the run's failure status), ``contact_twist_deg``,
        ``peak_twist_deg`` (largest twist past contact), ``residual_twist_deg``,
        ``threshold_deg`` (max of :data:`IRREVERSIBLE_DEG` and the control angle), ``peak_torque_Nm``.
    """
    s = result.samples
    ctrl = model.controller
    control_deg = math.degrees(ctrl.control_interval * ctrl.rate)
    threshold = max(IRREVERSIBLE_DEG, control_deg)
    load = s[s[COL.mode] == 2]
    out = {"status": result.status, "threshold_deg": threshold, "contact_twist_deg": float("nan"),
           "peak_twist_deg": float("nan"), "residual_twist_deg": float("nan"), "peak_torque_Nm": float("nan")}
    direction = ctrl.segments[0].direction if ctrl.segments else 1
    if len(load) >= 2:
        tw = direction * load[COL.twist].to_numpy()
        T = direction * load[COL.torque].to_numpy()
        above = np.nonzero(T >= ctrl.zero_torque)[0]
        if len(above):
            i = int(above[0])
            if i > 0 and T[i] != T[i - 1]:  # linear between the last sample below and the first above
                c = tw[i - 1] + (ctrl.zero_torque - T[i - 1]) * (tw[i] - tw[i - 1]) / (T[i] - T[i - 1])
            else:
                c = tw[i]
            out["contact_twist_deg"] = math.degrees(c)
            out["peak_twist_deg"] = math.degrees(float(tw.max()) - c)
            out["peak_torque_Nm"] = float(T.max())
    unload = s[s[COL.mode] == 3]
    if result.ok and len(unload) and math.isfinite(out["contact_twist_deg"]):
        tw = direction * unload[COL.twist].to_numpy()
        T = direction * unload[COL.torque].to_numpy()
        end = tw[-1]
        if len(T) >= 2 and T[-2] > ctrl.zero_torque >= T[-1]:
            # the controller stops at the first control instant below the threshold: interpolate
            # back to the crossing, as on loading, so both ends are read at the same torque
            end = tw[-2] + (ctrl.zero_torque - T[-2]) * (tw[-1] - tw[-2]) / (T[-1] - T[-2])
        out["residual_twist_deg"] = math.degrees(end) - out["contact_twist_deg"]
        out["outcome"] = "irreversible" if out["residual_twist_deg"] > threshold else "elastic"
    else:
        out["outcome"] = result.status if not result.ok else "no-contact"
    return out


def onset_bisection(store: RunStore, lattice: str, material, max_deg: float = ONSET_MAX_DEG,
                    tol_deg: float = ONSET_TOL_DEG, max_steps: int = 12) -> dict:
    """Smallest scheduled twist (deg) whose unloading leaves an irreversible twist, by bisection.

    First a ladder — the paper's 30°, 60°, 90°, … in steps of 30°, capped at ``max_deg`` — up
    to the first run that is not elastic (elastic at ``max_deg`` → no onset below it): the
    small angles are cheap (a run's cost grows with its angle), and the paper's angle is
    always one of the runs. Then the bracket is halved
    (a run that fails — diverges, loses the bar, hits the wall cap — counts as "not
    elastic": the bracket's upper end says which) until it is narrower than ``tol_deg`` or
    ``max_steps`` bisection runs were made. Bisection assumes one onset (elastic below, not
    above); every run is reported so that can be checked.

    Returns
    -------
    dict
        ``found``, ``lo_deg``, ``hi_deg`` (scheduled angles), ``runs`` [(angle, irreversibility dict)],
        ``steps`` (bisection runs), ``hi`` (the irreversibility of the run at ``hi_deg``),
        ``hi_result`` and ``hi_model`` (of the last run made when nothing yielded).
    """
    overrides = [*ONSET_OVERRIDES, *material]
    runs = []

    def probe(angle):
        r, m = store.run(lattice, [*overrides, f"load.angles_deg=[{angle:.6g}]"])
        irr = irreversibility(r, m)
        runs.append((angle, irr))
        return irr, r, m

    lo, angle = 0.0, min(PAPER_ANGLE_DEG, max_deg)
    while True:
        irr, r, m = probe(angle)
        if irr["outcome"] != "elastic":
            break
        lo = angle
        if angle >= max_deg:
            return {"found": False, "lo_deg": max_deg, "hi_deg": math.inf, "runs": runs, "steps": 0, "hi": irr,
                    "hi_result": None, "hi_model": m}
        angle = min(angle + LADDER_STEP_DEG, max_deg)
    hi, hi_state = angle, (irr, r, m)
    steps = 0
    while hi - lo > tol_deg and steps < max_steps:
        mid = 0.5 * (lo + hi)
        irr, r, m = probe(mid)
        steps += 1
        if irr["outcome"] == "elastic":
            lo = mid
        else:
            hi, hi_state = mid, (irr, r, m)
    return {"found": True, "lo_deg": lo, "hi_deg": hi, "runs": runs, "steps": steps, "hi": hi_state[0],
            "hi_result": hi_state[1], "hi_model": hi_state[2]}


# ---- mechanism -----------------------------------------------------------------------------------
def _class_name(k2: int) -> str:
    r = math.isqrt(k2)
    return ("l" if k2 == 1 else f"{r}l") if r * r == k2 else f"l*sqrt{k2}"


def _basins(law: ForceLaw):
    """(stable roots, lower edges, upper edges) in units of l: each lattice distance's basin
    runs between its neighbouring unstable roots (0 below l; none above the cutoff root)."""
    d = lattice_distances(law.interaction_range)
    mids = 0.5 * (d[:-1] + d[1:])
    lo = np.concatenate([[0.0], mids])
    hi = np.concatenate([mids, [math.inf]])
    return d, lo, hi


def _layer_rotation(model, pos) -> np.ndarray:
    """Rotation about x of each cross-section layer [rad] against the rest lattice: the angle of
    Σ r0·r e^{i(a − a0)} over the layer's particles off the axis (a rigid-layer fit)."""
    lat = model.lattice
    P0 = lat.positions
    out = []
    for i in range(lat.shape[0]):
        L = lat.layer(i)
        z0 = P0[L, 1] + 1j * P0[L, 2]
        z = pos[L, 1] + 1j * pos[L, 2]
        out.append(float(np.angle(np.sum(np.conj(z0) * z))))
    return np.unwrap(np.array(out))


def mechanism(model, positions) -> dict:
    """Bonds out of their root's basin, by distance class and location, and the layer slips.

    A bond is a pair whose rest distance is a lattice distance inside the cutoff (a stable
    root of eq. 3); it left its basin when its current distance lies beyond a neighbouring
    unstable root. Its location is "grip" when it touches a held end layer
    (``grips.depth_layers`` at each end), else "inside". Pairs farther apart at rest that
    came inside the cutoff are counted as new bonds. Slips: the jumps of the layers'
    rotation about x between neighbouring layers.

    Parameters
    ----------
    model : Model
    positions : numpy.ndarray
        Particle positions (n, 3) of the state to read.

    Returns
    -------
    dict
        Bonds out of their basin by class and location, new bonds, and the layer slips [deg].
    """
    from scipy.spatial.distance import pdist

    lat, law = model.lattice, model.law
    l = lat.spacing
    nx = lat.shape[0]
    depth = model.scene.grips.depth_layers if model.scene is not None else 1
    n = lat.n
    iu, ju = np.triu_indices(n, 1)
    x0 = pdist(lat.positions) / l
    x1 = pdist(positions) / l
    layer = np.arange(n) // (lat.shape[1] * lat.shape[2])
    li, lj = np.minimum(layer[iu], layer[ju]), np.maximum(layer[iu], layer[ju])
    grip = (li < depth) | (lj > nx - 1 - depth)
    d, lo, hi = _basins(law)
    out = {}
    left_any = np.zeros(len(x0), dtype=bool)
    for k, dk in enumerate(d):
        sel = np.abs(x0 - dk) < 1e-9
        left = sel & ((x1 <= lo[k]) | (x1 >= hi[k]))
        left_any |= left
        name = _class_name(round(dk * dk))
        out[f"bonds_{name}"] = int(sel.sum())
        out[f"left_{name}_grip"] = int((left & grip).sum())
        out[f"left_{name}_inside"] = int((left & ~grip).sum())
    out["left_basin_total"] = int(left_any.sum())
    pairs, counts = np.unique(np.stack([li[left_any], lj[left_any]], axis=1), axis=0, return_counts=True) \
        if left_any.any() else (np.zeros((0, 2), dtype=int), np.zeros(0, dtype=int))
    out["left_by_layer_gap"] = ", ".join(f"{a}-{b}: {c}" for (a, b), c in zip(pairs, counts)) or "none"
    new = (x0 > law.interaction_range + 1e-9) & (x1 < law.interaction_range)
    out["new_bonds"] = int(new.sum())
    rot = np.degrees(_layer_rotation(model, positions))
    jumps = np.diff(rot)
    out["layer_rotation_deg"] = [round(float(r), 3) for r in rot]
    if len(jumps):
        order = np.argsort(-np.abs(jumps))
        i0 = int(order[0])
        out["largest_slip_deg"] = float(jumps[i0])
        out["largest_slip_gap"] = f"{i0}-{i0 + 1}" + (" (grip)" if i0 < depth or i0 + 1 > nx - 1 - depth else " (inside)")
        mean = float(np.mean(np.abs(jumps)))
        out["slip_over_mean_jump"] = float(abs(jumps[i0]) / mean) if mean > 0 else float("nan")
    # an end layer lifting off its socket bottom: the grip loses hold of the bar axially
    P0 = lat.positions
    out["left_end_lift_mm"] = float(np.mean(positions[lat.layer(0), 0] - P0[lat.layer(0), 0]) * 1e3)
    out["right_end_lift_mm"] = float(-np.mean(positions[lat.layer(nx - 1), 0] - P0[lat.layer(nx - 1), 0]) * 1e3)
    return out


# ---- the law's own figures -------------------------------------------------------------------------
def law_figures(p: int, s: float, R: int) -> dict:
    """Per stable root of eq. (3) (unit l): stretch (x − d)/d at the force extremum and at the
    basin edge, in tension and compression; the extremum force in units of A0·l².

    The basin edges are the neighbouring unstable roots (eq. 1 midpoints) — geometry only,
    the same for every s, p and A0; the extremum moves a little with s and p. The cutoff root
    (2l for R = 2) has no tension extremum or edge: the force is zero beyond it.

    Parameters
    ----------
    p : int
    s : float
    R : int
        The law's constants (interaction range R).

    Returns
    -------
    dict
        Per root name, the stretches and the extremum force.
    """
    law = ForceLaw(spacing=1.0, A0=1.0, p=p, s=s, interaction_range=R)
    d, lo, hi = _basins(law)
    out = {}
    for k, dk in enumerate(d):
        name = _class_name(round(dk * dk))
        for side, a, b in (("tension", dk, hi[k]), ("compression", max(lo[k], 0.05), dk)):
            if not math.isfinite(b) or dk >= R - 1e-12 and side == "tension":
                out[f"{name}_{side}_extremum_stretch"] = float("nan")
                out[f"{name}_{side}_edge_stretch"] = float("nan")
                out[f"{name}_{side}_extremum_force"] = float("nan")
                continue
            xs = np.linspace(a, b, 4001)[1:-1]
            f = np.abs(law.phi(xs))
            j = int(np.argmax(f))
            if j in (0, len(xs) - 1):  # monotone up to the interval's end: no extremum in the basin
                for what in ("extremum_stretch", "edge_stretch", "extremum_force"):
                    out[f"{name}_{side}_{what}"] = float("nan")
                continue
            # refine where dφ/dξ changes sign next to the sampled maximum
            x_ext = xs[j]
            if 0 < j < len(xs) - 1 and law.dphi(xs[j - 1]) * law.dphi(xs[j + 1]) < 0:
                x_ext = brentq(law.dphi, xs[j - 1], xs[j + 1], xtol=1e-12)
            edge = b if side == "tension" else lo[k]
            out[f"{name}_{side}_extremum_stretch"] = float((x_ext - dk) / dk)
            out[f"{name}_{side}_edge_stretch"] = float((edge - dk) / dk) if side == "tension" or k > 0 else float("nan")
            out[f"{name}_{side}_extremum_force"] = float(law.phi(x_ext))
    return out


def law_curve(p: int, s: float, R: int, points: int = 1500) -> dict:
    """φ(ξ) of eq. (3) on (0.8, R + 0.1) with its stable roots, unstable roots and extrema, for plots.

    Returns
    -------
    dict
        ``xi``, ``phi``, ``stable`` (lattice distances), ``unstable`` (midpoints),
        ``extrema`` [(ξ, φ)] of the basins, ``label``.
    """
    law = ForceLaw(spacing=1.0, A0=1.0, p=p, s=s, interaction_range=R)
    xi = np.linspace(0.8, R + 0.1, points)
    d, lo, hi = _basins(law)
    figs = law_figures(p, s, R)
    extrema = []
    for dk in d:
        name = _class_name(round(dk * dk))
        for side in ("tension", "compression"):
            st = figs[f"{name}_{side}_extremum_stretch"]
            if math.isfinite(st):
                x = dk * (1 + st)
                extrema.append((float(x), float(law.phi(x))))
    return {"xi": xi, "phi": law.phi(xi), "stable": d, "unstable": 0.5 * (d[:-1] + d[1:]), "extrema": extrema,
            "label": f"p = {p}, s = {s}, R = {R}"}


def rigid_twist_figures(model, max_deg: float = 360.0) -> dict:
    """Twist of the part [deg] at which, with rigid layers in uniform twist (layer i turned by
    θ·i/(nx−1)), the most strained bond of each distance class reaches its force extremum
    and its basin edge (the smaller of tension and compression); also the surface shear
    strain γ = hθ/L there. NaN: not reached below ``max_deg``.

    Parameters
    ----------
    model : Model
    max_deg : float

    Returns
    -------
    dict
        Per distance class, the twists [deg] and the surface shear strains.
    """
    lat, law = model.lattice, model.law
    l, nx = lat.spacing, lat.shape[0]
    figs = law_figures(law.p, law.s, law.interaction_range)
    d, lo, hi = _basins(law)
    P0 = lat.positions / l
    n = lat.n
    iu, ju = np.triu_indices(n, 1)
    x0 = np.linalg.norm(P0[iu] - P0[ju], axis=1)
    layer = np.arange(n) // (lat.shape[1] * lat.shape[2])
    thetas = np.radians(np.linspace(0.0, max_deg, int(max_deg * 20) + 1))
    out = {}
    h = lat.width / 2
    for k, dk in enumerate(d):
        name = _class_name(round(dk * dk))
        sel = (np.abs(x0 - dk) < 1e-9) & (layer[iu] != layer[ju])
        if not sel.any():
            continue
        a, b = iu[sel], ju[sel]
        ph_a = np.outer(thetas, layer[a] / (nx - 1))
        ph_b = np.outer(thetas, layer[b] / (nx - 1))

        def rot(P, ph):
            c, s_ = np.cos(ph), np.sin(ph)
            return P[:, 1] * c - P[:, 2] * s_, P[:, 1] * s_ + P[:, 2] * c

        ya, za = rot(P0[a], ph_a)
        yb, zb = rot(P0[b], ph_b)
        dx = P0[a, 0] - P0[b, 0]
        strain = (np.sqrt(dx**2 + (ya - yb) ** 2 + (za - zb) ** 2) - dk) / dk  # (θ, bond)
        smax, smin = strain.max(axis=1), strain.min(axis=1)
        for what in ("extremum", "edge"):
            cands = []
            for side, series, sign in (("tension", smax, 1), ("compression", smin, -1)):
                target = figs.get(f"{name}_{side}_{what}_stretch", float("nan"))
                if not math.isfinite(target):
                    continue
                hit = np.nonzero(sign * series >= sign * target)[0]
                if len(hit):
                    cands.append(float(np.degrees(thetas[hit[0]])))
            theta = min(cands) if cands else float("nan")
            out[f"{name}_twist_to_{what}_deg"] = theta
            out[f"{name}_gamma_at_{what}"] = h * math.radians(theta) / lat.length if math.isfinite(theta) else float("nan")
    return out


# ---- viscous route ---------------------------------------------------------------------------------
def viscous(store: RunStore, lattice: str, material) -> list[Record]:
    """Residual twist and loop energy of an elastic one-way loop against eta0 and a 10× rate.

    A Kelvin–Voigt solid's loop depends on eta0 × rate only: the records give
    ``kv_product`` = eta0·rate factor so that equal products can be compared, and the
    loop energy relative to the elastic energy at the peak, ½ T θ.

    Parameters
    ----------
    store : RunStore
    lattice : str
    material : list of str
        The user's material overrides.

    Returns
    -------
    list of Record
    """
    out = []
    for eta0 in VISCOUS_ETA0:
        for rate in VISCOUS_RATES:
            r, m = store.run(lattice, [*ONSET_OVERRIDES, *material, f"material.eta0_Pa_s={eta0:g}",
                                       f"load.angles_deg=[{VISCOUS_ANGLE_DEG:g}]", f"load.time_scale={rate:g}"])
            irr = irreversibility(r, m)
            nb = r.samples[r.samples[COL.mode].isin((2, 3))]
            tw, T = nb[COL.twist].to_numpy(), nb[COL.torque].to_numpy()
            loop = float(np.sum(0.5 * (T[1:] + T[:-1]) * np.diff(tw))) if len(tw) > 1 else float("nan")
            elastic = 0.5 * irr["peak_torque_Nm"] * math.radians(irr["peak_twist_deg"])
            figs = {"residual_twist_deg": irr["residual_twist_deg"], "loop_energy_J": loop,
                    "loop_over_elastic_energy": loop / elastic if elastic > 0 else float("nan"),
                    "peak_twist_deg": irr["peak_twist_deg"], "peak_torque_Nm": irr["peak_torque_Nm"],
                    "rate_deg_s": math.degrees(m.controller.rate), "kv_product_Pa_s": eta0 * rate,
                    "relaxation_time_s": _relaxation_time(m), "outcome": irr["outcome"], "status": r.status}
            out.append(Record("plasticity", {"part": "viscous", "lattice": lattice, "eta0_Pa_s": eta0, "rate_factor": rate},
                              figs, "info", "Kelvin–Voigt (viscous, rate-dependent) loop, not plasticity: it scales with "
                              "eta0 × rate and the residual creeps back to zero with the relaxation time"))
    return out


def _relaxation_time(model) -> float:
    """Kelvin–Voigt relaxation time η/G of the lattice in shear [s]: the same lattice sums with the
    bond damping f in place of the bond stiffness (C44 ∝ Σ k |d|² n_x² n_y², η44 ∝ Σ f |d|² n_x² n_y²)."""
    law = model.law
    if law.eta0 == 0:
        return 0.0
    el = law.elastic_constants()
    R = law.interaction_range
    rng = np.arange(-R, R + 1)
    v = np.array(np.meshgrid(rng, rng, rng, indexing="ij")).reshape(3, -1).T.astype(float)
    n2 = (v**2).sum(axis=1)
    keep = (n2 > 0) & (n2 < R * R - 1e-9)  # the cutoff distance itself does not interact (x < R l)
    v, dd = v[keep], np.sqrt(n2[keep])
    nn = v / dd[:, None]
    eta44 = float(np.sum(0.5 * law.f * (dd * law.spacing) ** 2 / law.spacing**3 * nn[:, 0] ** 2 * nn[:, 1] ** 2))
    return eta44 / el["C44"]


# ---- the check -----------------------------------------------------------------------------------
def _material(p, s, R, overrides):
    return [*material_overrides(overrides), f"material.p={p}", f"material.s={s}", f"material.range={R}"]


def plasticity(opts: VerifyOptions, grid: dict | None = None, max_deg: float = ONSET_MAX_DEG,
               tol_deg: float = ONSET_TOL_DEG, viscous_route: bool = True, progress: bool = True) -> list[Record]:
    """The onset map, the mechanism at onset, the law's figures and the viscous route (module docstring).

    Lattices: ``opts.lattices`` (default 16, 63), 160 added by ``--full``. Runs: numba-hht on
    the one-way scene with unloading (:data:`ONSET_OVERRIDES`), cached in
    ``opts.cache_dir``/plasticity.

    Parameters
    ----------
    opts : VerifyOptions
    grid : dict, optional
        ``p``, ``s`` and ``range`` values of the onset map (default: the module's grid).
    max_deg, tol_deg : float
        Largest twist and bracket width of the onset bisection [deg].
    viscous_route : bool
        Add the viscous-loop records.
    progress : bool

    Returns
    -------
    list of Record
    """
    grid = grid or GRID
    cache = Path(opts.cache_dir) / "plasticity" if opts.cache_dir else None
    store = RunStore(cache, max_wall_s=opts.run_wall_s)
    gy_lo, gy_hi = almg6_yield_strain()
    gy = 0.5 * (gy_lo + gy_hi)
    out: list[Record] = []

    def save():
        if cache is not None:
            payload = json.dumps([r.as_dict() for r in out], indent=1, default=json_default)
            atomic_write(cache / "records.json", lambda p_: Path(p_).write_text(payload))

    combos = [(p, s, R) for R in grid["range"] for p in grid["p"] for s in grid["s"]]
    for p, s, R in combos:
        out.append(Record("plasticity", {"part": "law", "p": p, "s": s, "range": R}, law_figures(p, s, R), "info",
                          "stretch (x − d)/d of each stable root's bond; edges are the neighbouring unstable roots"))
    lattices = opts.lattice_list()
    bar = progress_bar(progress, null=True, total=len(lattices) * len(combos), desc="plasticity onset", unit="case", disable=None)
    try:
        for lattice in lattices:
            for p, s, R in combos:
                bar.set_postfix_str(f"{lattice} p={p} s={s} R={R}")
                mat = _material(p, s, R, opts.overrides)
                case = {"part": "onset", "lattice": lattice, "p": p, "s": s, "range": R}
                res = onset_bisection(store, lattice, mat, max_deg=max_deg, tol_deg=tol_deg)
                m = res["hi_model"]
                h, L = m.lattice.width / 2, m.lattice.length
                figs = {"onset_found": res["found"], "bracket_lo_deg": res["lo_deg"], "bracket_hi_deg": res["hi_deg"],
                        "outcome_at_hi": res["hi"]["outcome"], "runs": len(res["runs"])}
                if res["found"]:
                    tw = res["hi"]["peak_twist_deg"]
                    gamma = h * math.radians(tw) / L
                    figs.update({"onset_twist_deg": tw, "residual_at_onset_deg": res["hi"]["residual_twist_deg"],
                                 "gamma_onset": gamma, "gamma_over_almg6_yield": gamma / gy,
                                 "onset_over_paper_angle": tw / PAPER_ANGLE_DEG})
                    lo_runs = [irr for a, irr in res["runs"] if a == res["lo_deg"]]
                    figs["elastic_up_to_twist_deg"] = lo_runs[0]["peak_twist_deg"] if lo_runs else 0.0
                    # the paper's +30° is the bar's twist past contact at both grips; the scheduled
                    # angle also counts the left grip's free play taken up first (≈ 3° here)
                    verdict = "claim-true" if tw <= PAPER_ANGLE_DEG else "claim-false"
                    note = (f"irreversible twist from {res['hi_deg']:.4g}° scheduled; elastic at {res['lo_deg']:.4g}°"
                            if res["hi"]["outcome"] == "irreversible" else
                            f"the run at {res['hi_deg']:.4g}° ended {res['hi']['outcome']} (a recorded outcome, not a yield)")
                else:
                    figs.update({"onset_twist_deg": float("nan"), "gamma_onset": float("nan")})
                    verdict = "claim-false"
                    note = f"no onset below {max_deg:g}° (elastic after unloading from {max_deg:g}°)"
                figs["probes"] = "; ".join(f"{a:.4g}°: {irr['outcome']} ({irr['residual_twist_deg']:.3g}°)" for a, irr in res["runs"])
                out.append(Record("plasticity", case, figs, verdict,
                                  note + "; paper Fig. 11: residual twist after unloading from +30°"))
                out.append(Record("plasticity", {"part": "law-twist", "lattice": lattice, "p": p, "s": s, "range": R},
                                  rigid_twist_figures(m), "info",
                                  "rigid layers, uniform twist: the twist at which the most strained bond of each "
                                  "class reaches its force extremum / basin edge"))
                if res["found"] and res["hi_result"] is not None and res["hi_result"].states:
                    states = res["hi_result"].states
                    peak = next((st for st in states if st.kind == "mode_end" and st.mode == 2), None)
                    final = states[-1]
                    for when, st in (("peak", peak), ("unloaded", final)):
                        if st is None or not np.all(np.isfinite(st.positions)):
                            continue
                        mech = mechanism(m, st.positions)
                        out.append(Record("plasticity", {"part": "mechanism", "lattice": lattice, "p": p, "s": s, "range": R,
                                                         "state": when, "scheduled_deg": res["hi_deg"]},
                                          mech, "info", "bonds out of their root's basin; slips = layer-rotation jumps"))
                save()
                bar.update(1)
        if viscous_route:
            bar.set_postfix_str("viscous route")
            out.extend(viscous(store, lattices[0], _material(0, 0.75, 2, opts.overrides)))
            save()
    finally:
        bar.close()
    return out


PLASTICITY_CHECKS = {"plasticity": plasticity}
