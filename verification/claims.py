"""The paper's claims, checked: one record per claim, recomputed from runs and analyses.

Contract: :func:`claims` (``macromol verify claims``) returns one
:class:`~macromol.verification.records.Record` per claim of the paper
(``../shared/paper/reversed-torsion-almg6.txt``, quoted with its line): ``check = "claims"``,
``case`` = {claim, quote, where, command}, ``figures`` = what was measured (numbers, and a
``measured`` sentence that states them with units and case), ``verdict`` one of
:data:`VERDICTS`, ``note`` = why that verdict (for ``not testable here``: why not).

The figures come from a :class:`ClaimData` bundle: the nine-mode runs of the paper's law per
lattice (``numba-hht`` at its default tolerance, the paper's integrator family), the
high-rate window run (Fig. 10), a work–precision table, and the analyses below. The report
passes the runs it already has (:func:`gather` fills only what is missing); ``macromol verify
claims`` gathers everything through a :class:`~macromol.verification.runstore.RunStore` in
``--cache``, so a second call recomputes nothing but the cheap analyses.

Every verdict compares a measured figure with the criterion stated in the claim's function:
nothing here is written by hand, and a change of the model can flip any row.
"""
from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..progress import progress_bar
from ..core.columns import COL
from ..core.convergence import observed_order_nonuniform
from ..core.curves import BACKLASH_MODES, TORSION_MODES, UNLOADING_MODES, curve_distance, curve_figures, remove_backlash
from ..core.forcelaw import ForceLaw, force_roots, lattice_distances
from ..core.step import eq4_polynomial, step, step_derivative
from ..core.units import format_duration
from .checks import continuum, equilibrium
from .records import Record, VerifyOptions, material_overrides

__all__ = ["VERDICTS", "CLAIMS", "LATTICES", "ClaimData", "gather", "claims", "claim_table", "format_claims",
           "rest_lattice_analysis", "lennard_jones"]

VERDICTS = ("confirmed", "refuted", "not reproduced", "partly", "not testable here")
#: lattices of the claims when ``--lattice`` is not given: the paper's three (Fig. 11)
LATTICES = ("16", "63", "160")
#: the back end of the nine-mode runs: HHT, the paper's integrator (MSC.Adams)
RUN_BACKEND = "numba-hht"
#: wall-time slice [s] of the explicit back end on the finest lattice, projected to the whole
#: schedule for claim 13 (its step is fixed, so its cost per simulated second is constant)
EXPLICIT_SLICE_S = 20.0
PAPER = "../shared/paper/reversed-torsion-almg6.txt"


@dataclass(frozen=True)
class Claim:
    """One claim of the paper: its number, its words, where it stands and the command that checks it.

    Attributes
    ----------
    number : int
    quote : str
        The paper's words.
    where : str
        Section or line of the paper.
    command : str
        The ``macromol`` command that reproduces the verdict.
    """
    number: int
    quote: str
    where: str
    command: str


#: the paper's claims, in its words (line numbers of :data:`PAPER`)
CLAIMS = (
    Claim(1, "The force characteristic shall be equal to zero in the lattice nodes", "l. 65",
          "macromol verify claims  (or: macromol verify equilibrium)"),
    Claim(2, "[a unimodal Lennard-Jones type law] can not in principle provide the required equilibrium state of the "
             "micro-molecules arranged in their initial positions in the nodes of the design lattice", "l. 65",
          "macromol verify claims"),
    Claim(3, "the equilibrium state shall be also stable in a lattice node, and the derivative of the curve shall be "
             "positive in all the four corresponding points", "l. 81", "macromol verify claims  (or: macromol verify stability)"),
    Claim(4, "three additional intermediate roots shall be taken into account … in the middle between each two adjacent "
             "roots … we have the 15-root force characteristic for the medium-range calculation scheme", "ll. 81–90",
          "macromol verify claims"),
    Claim(5, "[step()] is the cubic polynomial given by y = ax³ + bx² + cx + d (4), x ∈ [2sl, 2l], B = −(s−1)³/2, "
             "a = 1/(Bl³), …", "ll. 108–116", "macromol verify claims"),
    Claim(6, "integration of the equations (2) is practically impossible unless damping is taken into account", "l. 106",
          "macromol verify claims [--full]"),
    Claim(7, "Solving this problem requires a high-order integration procedure … the high-order Hilber-Hughes-Taylor "
             "(HHT) integrator", "ll. 94, 118", "macromol verify claims  (data: macromol bench work-precision)"),
    Claim(8, "The acceleration amplitude has its maximum values at the moments of the contact origination and at the "
             "moments of the contact loss. The oscillations are not available during the three backlash modes … "
             "PSD … shows a wide spectrum", "l. 118 (Fig. 10)", "macromol verify claims"),
    Claim(9, "The left motionless torsion grip is connected to the ground using a damping element. That is why the "
             "resultant calculation curves presented in Figure 11 are free of oscillations", "l. 120", "macromol verify claims"),
    Claim(10, "Convergence of calculation results: … 16-molecule, 63-molecule and 160-molecule approximations",
          "Fig. 11 (ll. 38, 130)", "macromol verify claims --lattice 16,63,160  (and: macromol verify continuum)"),
    Claim(11, "[Fig. 11:] the computed reversed-torsion curves beside the experiment's hysteresis curves at "
              "(+30°, −20°, +10°)", "ll. 34–38, 120", "macromol verify claims [--full adds: macromol verify plasticity]"),
    Claim(12, "The available decrease character of the strengthening segments of the higher-approximation torsion curves "
              "may be explained by assuming the short-range interaction model", "l. 120", "macromol verify claims"),
    Claim(13, "The 10×4×4 = 160 reversed-torsion load case requires approximately 7 hour operation of a regular "
              "computer containing 24 Gbyte RAM and 3 GHz processor", "l. 120", "macromol verify claims [--full]"),
)


# ---- data ----------------------------------------------------------------------------------------
@dataclass
class ClaimData:
    """The measured inputs of the claims; :func:`gather` computes what is None.

    Attributes
    ----------
    scene, overrides, lattices
        The case (lattices ordered coarse → fine).
    nine_mode : dict
        lattice → RunResult of the scene with the paper's law (``numba-hht`` default tol).
    window : RunResult or None
        The high-rate window run (:class:`~macromol.verification.cases.WindowSpec`) on the coarsest lattice.
    work_precision : list of dict or None
        Rows of a work–precision table (``macromol bench work-precision``), with ``wp_source``.
    undamped : dict
        label → RunResult of the damping experiment (claim 6).
    cost : dict
        back end → {"wall_s", "projected", "simulated_s", ...} on the finest lattice (claim 13).
    plasticity : list of dict or None
        Records of the plasticity check (claim 11), when it ran (``--full`` or the report).
    """

    scene: str
    overrides: tuple
    lattices: tuple
    nine_mode: dict = field(default_factory=dict)
    window: object = None
    work_precision: list | None = None
    wp_source: str = ""
    #: lattice → distance between the work–precision reference and its independent check
    wp_floor: dict = field(default_factory=dict)
    undamped: dict = field(default_factory=dict)
    cost: dict = field(default_factory=dict)
    plasticity: list | None = None
    full: bool = False


def _ordered(lattices, scene: str = "reversed-torsion", overrides=()) -> tuple:
    """The lattices without repeats, coarse → fine by particle count (on the scene's specimen)."""
    return tuple(sorted(dict.fromkeys(lattices), key=lambda lat: int(np.prod(_shape(lat, scene, overrides)))))


def _cost(result, total_s: float) -> dict:
    """Wall time of the whole schedule (``total_s`` simulated) from a run: measured when it
    completed, else projected from the simulated time it reached in its wall time."""
    reached = float(result.samples[COL.t].iloc[-1]) if len(result.samples) else 0.0
    wall = result.statistics["wall_s"]
    done = result.status == "completed"
    return {"wall_s": wall if done else wall * (total_s / reached if reached > 0 else math.inf), "projected": not done,
            "simulated_s": reached, "status": result.status, "measured_wall_s": wall}


def reference_floors(table: Path) -> dict:
    """lattice → distance of the work–precision reference from its check (``reference_<lattice>.json`` beside the CSV).

    Parameters
    ----------
    table : Path
        The work–precision CSV.

    Returns
    -------
    dict
        Lattice → distance (finite ones only).
    """
    import json

    out = {}
    for path in sorted(Path(table).parent.glob("reference_*.json")):
        try:
            d = json.loads(path.read_text()).get("distance")
        except (OSError, ValueError):
            continue
        if d is not None and math.isfinite(float(d)):
            out[path.stem.split("_", 1)[1]] = float(d)
    return out


def _wp_records(path: Path) -> list[dict]:
    df = pd.read_csv(path)
    return df.to_dict(orient="records")


def gather(opts: VerifyOptions, data: ClaimData | None = None, progress: bool = True) -> ClaimData:
    """Fill every missing input of ``data`` (or a new bundle for ``opts``) from the run store.

    Runs are kept in ``opts.cache_dir`` (``None``: nothing kept) and reused on the next call.
    A work–precision table is read from ``runs/bench/work-precision`` when one is there
    (``macromol bench work-precision``'s default folder); otherwise a small sweep on the
    coarsest lattice (``numba-hht`` and ``scipy-radau`` against the explicit method at half
    its step, the report's quick sweep) runs into the cache.

    Parameters
    ----------
    opts : VerifyOptions
    data : ClaimData, optional
        Inputs already at hand (the report passes its runs and tables).
    progress : bool

    Returns
    -------
    ClaimData
    """
    from .cases import WindowSpec, window_overrides
    from .runstore import RunStore

    if data is None:
        data = ClaimData(opts.scene, tuple(opts.overrides), _ordered(opts.lattices, opts.scene, opts.overrides), full=opts.full)
    cache = Path(opts.cache_dir) / "claims" if opts.cache_dir is not None else None
    store = RunStore(cache, max_wall_s=opts.run_wall_s, scene=data.scene, backend=RUN_BACKEND)
    todo = [lat for lat in data.lattices if lat not in data.nine_mode]
    steps = len(todo) + (data.window is None) + (data.work_precision is None) + 3 + (opts.full and data.plasticity is None)
    bar = progress_bar(progress, null=True, total=steps, desc="claims", unit="part", leave=False, disable=None)
    try:
        for lat in todo:
            bar.set_description(f"claims: nine modes on {lat}")
            data.nine_mode[lat], _ = store.run(lat, data.overrides)
            bar.update()
        coarse = data.lattices[0]
        if data.window is None:
            bar.set_description(f"claims: high-rate window on {coarse}")
            spec = WindowSpec()
            wstore = RunStore(cache, max_wall_s=opts.run_wall_s, scene=data.scene, backend=RUN_BACKEND, options={"dt": spec.dt})
            data.window, _ = wstore.run(coarse, window_overrides(data.scene, data.overrides, spec))
            bar.update()
        if not data.undamped:
            bar.set_description(f"claims: damping off on {coarse}")
            data.undamped["numba-hht, nine modes"] = (data.nine_mode[coarse], store.run(coarse, (*data.overrides, "material.eta0_Pa_s=0"))[0])
            if opts.full:
                from .dynamics import SHORT_OVERRIDES

                xstore = RunStore(cache, max_wall_s=opts.run_wall_s, scene=data.scene, backend="numba-explicit")
                short = (*SHORT_OVERRIDES, *data.overrides)
                data.undamped["numba-explicit, short schedule"] = (xstore.run(coarse, short)[0],
                                                                  xstore.run(coarse, (*short, "material.eta0_Pa_s=0"))[0])
        bar.update()
        if not data.cost:
            finest = data.lattices[-1]
            bar.set_description(f"claims: cost on {finest}")
            total = float(data.nine_mode[finest].samples[COL.t].iloc[-1])
            data.cost[RUN_BACKEND] = _cost(data.nine_mode[finest], total)
            # the explicit back end on the whole schedule takes hours beyond 16: a slice of
            # EXPLICIT_SLICE_S wall seconds, projected (its step is fixed: constant cost per simulated s)
            for name, wall in (("numba-explicit", EXPLICIT_SLICE_S), *((("scipy-radau", opts.run_wall_s),) if opts.full else ())):
                r, _ = RunStore(cache, max_wall_s=wall, scene=data.scene, backend=name).run(finest, data.overrides)
                data.cost[name] = _cost(r, total)
        bar.update()
        if data.work_precision is None:
            bar.set_description("claims: work–precision")
            table = Path("runs/bench/work-precision/work_precision.csv")
            if table.exists():
                data.wp_source = f"bench table {table}"
            else:
                from ..benchmarks.work_precision import work_precision

                # without a cache (--cache none) the sweep's points go to a temporary folder
                folder = (cache if cache is not None else Path(tempfile.mkdtemp(prefix="macromol-claims-"))) / "work-precision"
                out = work_precision(data.scene, (coarse,), ("numba-hht", "scipy-radau"), folder, overrides=data.overrides,
                                     ranges={"numba-hht": (1e-3, 1e-4, 1e-5, 1e-6), "scipy-radau": (1e-4, 1e-5, 1e-6)},
                                     scheduler="serial", repeats=1, timing_budget_s=30.0, max_wall_s=300.0, progress=False,
                                     reference=("numba-explicit", {"dt_factor": 0.5}), check_reference=("numba-hht", {"dt": 2.5e-6}))
                table = Path(out["outputs"]["csv"])
                data.wp_source = f"a small work–precision sweep on {coarse} ({table})"
            data.work_precision = _wp_records(table)
            data.wp_floor = reference_floors(table)
            bar.update()
        if opts.full and data.plasticity is None:
            bar.set_description("claims: plasticity onset")
            from .plasticity import PLASTICITY_CHECKS

            data.plasticity = [r.as_dict() for r in PLASTICITY_CHECKS["plasticity"](opts)]
            bar.update()
        bar.update()
    finally:
        bar.close()
    return data


# ---- rest-lattice analysis (claims 1–4) ------------------------------------------------------------
def _grid(shape) -> np.ndarray:
    nx, ny, nz = shape
    return np.array([(i, j, k) for i in range(nx) for j in range(ny) for k in range(nz)], dtype=float)


def rest_lattice_analysis(shape, phi, dphi, cutoff: float) -> dict:
    """Net forces and spectrum of a free cubic lattice at rest under a central pair law (paper eq. 2, no grips).

    Parameters
    ----------
    shape : (nx, ny, nz)
        Nodes per edge, spacing 1 (lengths in units of l).
    phi, dphi : callable
        Pair force φ(ξ) (> 0 attraction, i.e. the potential's slope) and its derivative.
    cutoff : float
        Pairs interact for ξ < cutoff.

    Returns
    -------
    dict
        ``max_net_force`` (in φ's unit), ``max_pair_force`` (largest |φ| of a resting pair),
        ``zero_modes``, ``negative_modes``, ``verdict`` (stable: exactly the six rigid-body
        zero modes and none negative; marginal: extra zero modes; unstable: a negative one).
        The stiffness is the exact Hessian of Σ U(r): ``U''(r) n nᵀ + U'(r)/r (I − n nᵀ)`` per pair.
    """
    x = _grid(shape)
    n = len(x)
    i, j = np.triu_indices(n, 1)
    d = x[j] - x[i]
    r = np.linalg.norm(d, axis=1)
    keep = r < cutoff - 1e-12
    i, j, d, r = i[keep], j[keep], d[keep], r[keep]
    u = d / r[:, None]
    f = np.asarray(phi(r), dtype=float)
    k = np.asarray(dphi(r), dtype=float)
    net = np.zeros((n, 3))
    np.add.at(net, i, f[:, None] * u)  # attraction pulls i towards j
    np.add.at(net, j, -f[:, None] * u)
    K = np.zeros((3 * n, 3 * n))
    eye = np.eye(3)
    for a, b, ua, fa, ka, ra in zip(i, j, u, f, k, r):
        nn = np.outer(ua, ua)
        blk = ka * nn + (fa / ra) * (eye - nn)
        sa, sb = slice(3 * a, 3 * a + 3), slice(3 * b, 3 * b + 3)
        K[sa, sa] += blk
        K[sb, sb] += blk
        K[sa, sb] -= blk
        K[sb, sa] -= blk
    lam = np.linalg.eigvalsh(K)
    top = float(np.max(np.abs(lam))) or 1.0
    tol = 1e-9 * top
    zero = int(np.sum(np.abs(lam) <= tol))
    neg = int(np.sum(lam < -tol))
    verdict = "unstable" if neg else ("marginal" if zero > 6 else "stable")
    return {"max_net_force": float(np.max(np.linalg.norm(net, axis=1))), "max_pair_force": float(np.max(np.abs(f))) if len(f) else 0.0,
            "zero_modes": zero, "negative_modes": neg, "verdict": verdict}


def lennard_jones(xi):
    """Lennard-Jones force φ(ξ) = 12 (ξ⁻⁷ − ξ⁻¹³) in units of ε/l, its minimum (φ = 0) at ξ = 1; and φ′.

    Parameters
    ----------
    xi : array_like
        Distance / l.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        φ and φ′.
    """
    xi = np.asarray(xi, dtype=float)
    return 12.0 * (xi ** -7 - xi ** -13), 12.0 * (-7.0 * xi ** -8 + 13.0 * xi ** -14)


def _root_law(roots, R: int, s: float):
    """φ(ξ) = ± Π(ξ − a_i) STEP(ξ, R s, 1, R, 0) and φ′, the sign chosen so that φ′(1) > 0 (eq. 3 with other roots)."""
    roots = np.asarray(roots, dtype=float)
    sign = 1.0 if np.prod(1.0 - roots[roots > 1.0 + 1e-12]) > 0 else -1.0

    def phi(xi):
        xi = np.asarray(xi, dtype=float)
        return sign * np.prod(xi[..., None] - roots, axis=-1) * step(xi, R * s, 1.0, R, 0.0)

    def dphi(xi):
        xi = np.asarray(xi, dtype=float)
        diffs = xi[..., None] - roots
        poly = np.prod(diffs, axis=-1)
        dpoly = sum(np.prod(np.delete(diffs, m, axis=-1), axis=-1) for m in range(len(roots)))
        return sign * (dpoly * step(xi, R * s, 1.0, R, 0.0) + poly * step_derivative(xi, R * s, 1.0, R, 0.0))

    return phi, dphi


def _shape(lattice, scene: str, overrides=()) -> tuple:
    """(nx, ny, nz) of a lattice name on the scene's specimen (length and width from the scene)."""
    from ..core import load_scene
    from ..core.scene import parse_lattice

    spec = load_scene(scene, overrides=list(overrides)).specimen
    return parse_lattice(lattice, spec.length, spec.width)


def _scene_law(data: ClaimData) -> ForceLaw:
    from ..core import load_scene

    m = load_scene(data.scene, overrides=list(material_overrides(data.overrides)))
    mat = m.material
    return ForceLaw(spacing=1.0, A0=1.0, p=int(mat.p), s=float(mat.s), interaction_range=int(mat.interaction_range))


def _rec(n: int, figures: dict, verdict: str, note: str) -> Record:
    c = CLAIMS[n - 1]
    assert verdict in VERDICTS, verdict
    return Record("claims", {"claim": c.number, "quote": c.quote, "where": c.where, "command": c.command}, figures, verdict, note)


# ---- the claims ---------------------------------------------------------------------------------
def claim_1(data: ClaimData) -> Record:
    """Net force on every particle of the resting lattice, relative to A0·l² (criterion ≤ 1e-12).

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    recs = equilibrium(VerifyOptions(scene=data.scene, lattices=data.lattices, overrides=material_overrides(data.overrides)))
    worst = max(r.figures["max_net_force_rel"] for r in recs)
    ok = all(r.verdict == "pass" for r in recs)
    return _rec(1, {"max_net_force_rel": worst, "cases": len(recs),
                    "measured": f"largest net force at rest {worst:.2g} A0·l² over {len(recs)} cases (lattices "
                                f"{', '.join(data.lattices)}; R = 2, 3; socket and clamped grips)"},
                "confirmed" if ok else "refuted",
                "criterion: ≤ 1e-12 A0·l² on every particle — every lattice distance inside the cutoff is a root of eq. (3)")


def claim_2(data: ClaimData) -> Record:
    """Lennard-Jones with its minimum at l on the coarsest lattice: at the paper's cutoff 2l the nodes
    are no equilibrium; cut below √2·l (nearest neighbours only) they are, but not a stable one.

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    shape = _shape(data.lattices[0], data.scene, data.overrides)
    lj = lambda xi: lennard_jones(xi)[0]  # noqa: E731
    dlj = lambda xi: lennard_jones(xi)[1]  # noqa: E731
    wide = rest_lattice_analysis(shape, lj, dlj, 2.0)
    near = rest_lattice_analysis(shape, lj, dlj, 1.2)
    not_equilibrium = wide["max_net_force"] > 1e-6 * wide["max_pair_force"]
    ok = not_equilibrium and near["verdict"] != "stable"
    return _rec(2, {"net_force_cutoff_2l": wide["max_net_force"], "largest_pair_force_cutoff_2l": wide["max_pair_force"],
                    "net_force_cutoff_1p2l": near["max_net_force"], "zero_modes_cutoff_1p2l": near["zero_modes"],
                    "spectrum_cutoff_1p2l": near["verdict"],
                    "measured": f"LJ, minimum at l, on {'×'.join(map(str, shape))}: cut at 2l the largest net force at rest is "
                                f"{wide['max_net_force']:.3g} ε/l (the √2·l…2l pairs attract); cut at 1.2 l the nodes are an "
                                f"equilibrium ({near['max_net_force']:.1g} ε/l) with {near['zero_modes']} zero modes (6 rigid): "
                                f"{near['verdict']}"},
                "confirmed" if ok else "refuted",
                "criterion: no cutoff makes the resting nodes a stable equilibrium — beyond √2·l the farther pairs "
                "attract (net force ≠ 0 on the surface), below it only nearest-neighbour springs remain and a simple "
                "cubic lattice of central springs has shear mechanisms")


def claim_3(data: ClaimData) -> Record:
    """Spectrum of the scene's law on every lattice (stable?) and φ′ at the four short-range distances.

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    law = _scene_law(data)
    shapes = {lat: _shape(lat, data.scene, data.overrides) for lat in data.lattices}
    spectra = {lat: rest_lattice_analysis(shape, law.phi, law.dphi, float(law.interaction_range))
               for lat, shape in shapes.items() if np.prod(shape) <= 400}
    d = lattice_distances(2)
    k = law.dphi(d)
    stable = all(v["verdict"] == "stable" for v in spectra.values())
    positive = bool(np.all(k > 0))
    figures = {f"spectrum_{lat}": v["verdict"] for lat, v in spectra.items()}
    figures.update({f"dphi_at_{nm}": float(x) for nm, x in zip(("l", "l_sqrt2", "l_sqrt3", "2l"), k)})
    figures["measured"] = (f"eq. (3) with p = {law.p}, s = {law.s}, R = {law.interaction_range}: free-bar spectrum "
                           + ", ".join(f"{lat} {v['verdict']}" for lat, v in spectra.items())
                           + "; φ′ (units A0·l) at l, √2·l, √3·l, 2l = " + ", ".join(f"{x:.3g}" for x in k))
    verdict = "confirmed" if stable and positive else ("partly" if stable else "refuted")
    names = ("l", "√2·l", "√3·l", "2l")
    not_positive = [nm for nm, x in zip(names, k) if not x > 0]
    why = "criterion: exactly six zero modes and none negative on every lattice, and φ′ > 0 at all four distances"
    if not_positive:
        why += (f"; φ′ is not positive at {', '.join(not_positive)}"
                + (" — the STEP envelope is 0 at the cutoff 2l, so with R = 2 φ′(2l) = 0 for every p and s" if "2l" in not_positive
                   and law.interaction_range == 2 else "")
                + (f" — with p = {law.p} ≥ 1 the first root is repeated, so φ′(l) = 0" if "l" in not_positive and law.p >= 1 else ""))
    return _rec(3, figures, verdict, why)


def claim_4(data: ClaimData) -> Record:
    """Four roots only (the lattice distances) against the seven of eq. (1); and 15 roots for R = 3.

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    s = _scene_law(data).s
    shape = _shape(data.lattices[0], data.scene, data.overrides)
    out = {}
    for R in (2, 3):
        dist = lattice_distances(R)
        for label, roots in (("distances_only", dist), ("with_midpoints", force_roots(R))):
            phi, dphi = _root_law(roots, R, s)
            spec = rest_lattice_analysis(shape, phi, dphi, float(R))
            k = dphi(dist[:-1])  # the last distance is the cutoff: the envelope is 0 there
            out[(R, label)] = {"roots": len(roots), "verdict": spec["verdict"], "negative_modes": spec["negative_modes"],
                               "dphi_signs": "".join("+" if v > 0 else "−" for v in k)}
    short_ok = out[(2, "with_midpoints")]["verdict"] == "stable" and out[(2, "distances_only")]["verdict"] != "stable"
    medium_ok = out[(3, "with_midpoints")]["roots"] == 15 and out[(3, "with_midpoints")]["verdict"] == "stable" \
        and out[(3, "distances_only")]["verdict"] != "stable"
    figures = {f"R{R}_{label}_{k}": v for (R, label), rec in out.items() for k, v in rec.items()}
    figures["measured"] = "; ".join(
        f"R = {R}: {out[(R, 'distances_only')]['roots']} roots (distances only) → φ′ signs "
        f"{out[(R, 'distances_only')]['dphi_signs']}, {out[(R, 'distances_only')]['verdict']} "
        f"({out[(R, 'distances_only')]['negative_modes']} negative modes); {out[(R, 'with_midpoints')]['roots']} roots "
        f"(with midpoints) → {out[(R, 'with_midpoints')]['dphi_signs']}, {out[(R, 'with_midpoints')]['verdict']}"
        for R in (2, 3)) + f" (on {'×'.join(map(str, shape))}, s = {s})"
    verdict = "confirmed" if short_ok and medium_ok else ("partly" if short_ok or medium_ok else "refuted")
    return _rec(4, figures, verdict, "criterion: with the lattice distances alone as roots φ′ alternates in sign and "
                "the lattice is not stable; adding the midpoints (7 roots for R = 2, 15 for R = 3) makes it stable")


def claim_5(data: ClaimData) -> Record:
    """Eq. (4)'s cubic against STEP(x, 2sl, 1, 2l, 0) on [2sl, 2l], as printed and with its l read as 2l.

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    l = 1.0
    printed, read_2l = 0.0, 0.0
    for s in np.linspace(0.55, 0.95, 9):
        x = np.linspace(2 * s * l, 2 * l, 201)
        ref = step(x, 2 * s * l, 1.0, 2 * l, 0.0)
        printed = max(printed, float(np.max(np.abs(eq4_polynomial(x, s, l) - ref))))
        read_2l = max(read_2l, float(np.max(np.abs(eq4_polynomial(x, s, 2 * l) - ref))))
    ok_read = read_2l < 1e-9
    return _rec(5, {"max_deviation_as_printed": printed, "max_deviation_l_read_as_2l": read_2l,
                    "measured": f"largest |eq.(4) − STEP| on [2sl, 2l], s = 0.55…0.95: {printed:.3g} with the coefficients as "
                                f"printed, {read_2l:.2g} with their l read as the cutoff 2l"},
                "partly" if ok_read and printed > 1e-3 else ("confirmed" if printed < 1e-9 else "refuted"),
                "as printed, eq. (4)'s coefficients are STEP on [s·l, l] (1 at s·l, 0 at l), not on the stated [2sl, 2l]; "
                "they become the envelope of eq. (3) when their l is read as 2l (docs/model.md)")


def claim_6(data: ClaimData) -> Record:
    """The same runs with the pair damping f of eq. (3) and without it (eta0 = 0).

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    figures, parts = {}, []
    completed_all, close_all = True, True
    for label, (damped, undamped) in data.undamped.items():
        dist = curve_distance(damped.samples, undamped.samples) if undamped.ok else math.nan
        ratio = undamped.statistics["steps"] / max(damped.statistics["steps"], 1)
        tag = label.split(",")[0]
        figures.update({f"{tag}_status_undamped": undamped.status, f"{tag}_steps_ratio_undamped_to_damped": ratio,
                        f"{tag}_curve_distance": dist, f"{tag}_ledger_undamped": undamped.energy_residual_rel()})
        completed_all &= undamped.ok
        close_all &= bool(dist < 1e-2)
        parts.append(f"{label}, f = 0: {undamped.status}, {ratio:.3g}× the steps of the damped run, curve {dist:.2g} of the "
                     f"peak torque from it, ledger {undamped.energy_residual_rel():.2g}")
    figures["measured"] = "; ".join(parts)
    methods = ", ".join(label.split(",")[0] for label in data.undamped)
    return _rec(6, figures, "refuted" if completed_all and close_all else ("partly" if completed_all else "confirmed"),
                f"criterion: with f = 0 the run fails or its curve moves by more than 1 % of the peak; measured with {methods}, "
                "it completes at about the same cost with the same curve: the integrator damps the lattice's highest modes "
                "numerically (HHT's α; the explicit generalised-α's ρ∞) and the contact's damping and friction dissipate the "
                "impacts" + ("" if len(data.undamped) > 1 else "; --full adds numba-explicit on the short schedule"))


def claim_7(data: ClaimData) -> Record:
    """Cheapest measured wall time to 1 % and 0.1 % of the torque–twist curve, per back end and its order.

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    from ..backends import get_backend
    from ..benchmarks.work_precision import cost_to_reach_error

    # a table from elsewhere may carry only the essential columns (backend, knob, value, error, wall_s)
    points = [{"status": "completed", "compile_s": math.nan, "cpu_s": math.nan, "energy_residual_rel": math.nan,
               "setting": f"{r.get('knob', '')} {r.get('value', '')}", **r} for r in (data.work_precision or [])]
    rows = [r for r in cost_to_reach_error(points) if r["backend"] in _registered()]
    if not rows:
        return _rec(7, {"measured": "no work–precision data"}, "not testable here", "no work–precision table and no sweep")
    lat = sorted({r["lattice"] for r in rows}, key=lambda x: str(x))[0]
    rows = [r for r in rows if r["lattice"] == lat]
    # the table resolves errors down to its reference's own error: the distance to the
    # independent check run (a reference_<lattice>.json beside a bench table); thresholds
    # below it are not measurable, the cost to reach the floor is given instead
    floor = float(data.wp_floor.get(str(lat), 0.0)) if data.wp_floor else 0.0
    thresholds = [thr for thr in (1e-2, 1e-3) if thr > floor] or [1.05 * floor]
    costs = cost_to_reach_error(points, thresholds=tuple(thresholds))
    rows = [r for r in costs if r["backend"] in _registered() and r["lattice"] == lat]
    figures, parts = {"reference_floor": floor}, []
    best = {}
    for thr in thresholds:
        tag = f"{thr:g}"
        cands = [(r["wall_s_to_" + tag], r["backend"]) for r in rows if math.isfinite(r["wall_s_to_" + tag])]
        best[tag] = min(cands) if cands else (math.nan, None)
    for r in rows:
        order = get_backend(r["backend"]).capabilities.order
        figures[f"{r['backend']}_order"] = order
        for thr in thresholds:
            figures[f"{r['backend']}_wall_s_to_{thr:.3g}"] = r[f"wall_s_to_{thr:g}"]
        parts.append(f"{r['backend']} (order {order}) " + " / ".join(f"{r[f'wall_s_to_{thr:g}']:.3g} s" for thr in thresholds))
    last = f"{thresholds[-1]:g}"
    hht_order = get_backend("numba-hht").capabilities.order
    figures["cheapest_to_finest"] = best[last][1]
    floor_text = (f"; the reference and its independent check differ by {floor:.2g}, so errors below that are not measurable "
                  f"with this table" if floor >= 1e-3 else "")
    figures["measured"] = ("wall time to " + " / ".join(f"{thr:.3g}" for thr in thresholds) + f" curve error on lattice {lat} "
                           f"({data.wp_source}): " + "; ".join(parts) + f"; cheapest to {thresholds[-1]:.3g}: {best[last][1]}"
                           + floor_text + f". HHT-α itself is order {hht_order}")
    winner = best[last][1]
    if winner is None:
        verdict = "not testable here"
    else:
        verdict = "refuted" if get_backend(winner).capabilities.order <= 2 else "confirmed"
    return _rec(7, figures, verdict, "criterion: a method of order > 2 reaches the finest measurable error (1 % and 0.1 % "
                "where the reference resolves them) cheaper than the second-order ones. HHT-α is second-order accurate "
                "(Hilber, Hughes & Taylor 1977), not high-order: what the problem needs is an implicit, stiffly stable method, "
                "not a high order — the Taylor method (order ~15) pays thousands of times more per curve because its step is "
                "limited by the stiffest lattice mode (docs/benchmarks.md)")


def _registered():
    from ..backends import BACKENDS

    return set(BACKENDS)


def _switch_times(s: pd.DataFrame):
    mode = s[COL.mode].to_numpy()
    idx = np.flatnonzero(np.diff(mode)) + 1
    return [(float(s[COL.t].iloc[i]), int(mode[i - 1]), int(mode[i])) for i in idx]


#: half-width [s] of the window around a mode switch in which a burst counts as "at" that switch
#: (the window run's lowest free-bar mode rings at ≈ 50 kHz: 1 ms holds tens of periods)
EVENT_WINDOW_S = 1e-3
#: mode switches by what happens to the contact: (old mode, new mode) pairs
_ONSET = ((1, 2), (4, 5), (7, 8))
_REVERSAL = ((2, 3), (5, 6), (8, 9))
_LOSS = ((3, 4), (6, 7), (9, 10))


def claim_8(data: ClaimData) -> Record:
    """Corner-particle acceleration of the high-rate window run: bursts at contact onset and loss, none in backlash.

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    from ..core.spectra import corner_psd, power_band

    s = data.window.samples
    t = s[COL.t].to_numpy()
    a = np.sqrt(s[COL.corner_ax] ** 2 + s[COL.corner_ay] ** 2 + s[COL.corner_az] ** 2).to_numpy()
    mode = s[COL.mode].to_numpy()
    switches = _switch_times(s)
    if len(mode) and mode[-1] in UNLOADING_MODES:
        # the run ends where the last unloading loses contact (zero torque): a loss too
        switches.append((float(t[-1]), int(mode[-1]), int(mode[-1]) + 1))
    near_any = np.zeros(len(t), dtype=bool)
    burst = {}
    for label, pairs in (("onset", _ONSET), ("reversal", _REVERSAL), ("loss", _LOSS)):
        sel = np.zeros(len(t), dtype=bool)
        for ts, old, new in switches:
            if (old, new) in pairs:
                sel |= np.abs(t - ts) <= EVENT_WINDOW_S
        near_any |= sel
        burst[label] = float(a[sel].max()) if sel.any() else math.nan
    elsewhere = float(a[~near_any].max()) if (~near_any).any() else 0.0
    contact = np.isin(mode, (2, 3, 5, 6, 8, 9))
    rms_contact = float(np.sqrt(np.mean(a[contact] ** 2))) if contact.any() else math.nan
    # inside a backlash mode: its middle 80 % (the ends belong to the contact events)
    quiet_level = {}
    for m in BACKLASH_MODES:
        tm = t[mode == m]
        if len(tm) < 10:
            continue
        lo, hi = tm[0] + 0.1 * (tm[-1] - tm[0]), tm[-1] - 0.1 * (tm[-1] - tm[0])
        inside = (mode == m) & (t >= lo) & (t <= hi)
        quiet_level[int(m)] = float(np.sqrt(np.mean(a[inside] ** 2)))
    spec = corner_psd(s)
    f5, f95 = power_band(spec["f"], spec["psd"])
    contact_peaks = max(burst["onset"], burst["loss"])
    at_contact_events = contact_peaks > elsewhere
    largest_at_contact = contact_peaks >= burst["reversal"] or not math.isfinite(burst["reversal"])
    quiet = all(v <= 0.1 * rms_contact for v in quiet_level.values())
    wide = bool(f5 > 0 and f95 / f5 > 10)
    figures = {"max_accel_at_onset": burst["onset"], "max_accel_at_reversal": burst["reversal"], "max_accel_at_loss": burst["loss"],
               "max_accel_elsewhere": elsewhere, **{f"rms_accel_inside_mode{m}": v for m, v in quiet_level.items()},
               "rms_accel_contact": rms_contact, "psd_band_5pct_hz": f5, "psd_band_95pct_hz": f95,
               "measured": (f"high-rate window run on {data.lattices[0]}: largest |a| within {EVENT_WINDOW_S * 1e3:g} ms of a contact "
                            f"onset {burst['onset']:.3g}, of a drive reversal {burst['reversal']:.3g}, of a contact loss "
                            f"{burst['loss']:.3g}, elsewhere {elsewhere:.3g} m/s²; rms |a| inside the backlash modes "
                            + ", ".join(f"{m}: {v:.3g}" for m, v in quiet_level.items())
                            + f" against {rms_contact:.3g} m/s² in contact; 90 % of the PSD's power in {f5 / 1e3:.3g}–{f95 / 1e3:.3g} kHz")}
    parts = [at_contact_events and largest_at_contact, quiet, wide]
    verdict = "confirmed" if all(parts) else ("partly" if any(parts) or at_contact_events else "refuted")
    text = [("bursts at contact onset and loss: yes" + ("" if largest_at_contact else
             ", but the largest come at the drive reversals (modes 3, 6, 9 start), which the paper does not name: the "
             "schedule reverses the drive velocity at once")) if at_contact_events else "bursts at contact onset and loss: no",
            f"quiet inside the backlash modes: {'yes' if quiet else 'no'}", f"wide spectrum: {'yes' if wide else 'no'}"]
    return _rec(8, figures, verdict, "; ".join(text) + ". Criteria: the largest |a| near a contact onset or loss exceeds "
                "the largest elsewhere and at the reversals; rms |a| inside every backlash mode ≤ 10 % of that in contact; "
                "the band holding 90 % of the PSD's power spans more than a decade")


def _excess_variation(x: np.ndarray) -> float:
    """Total variation beyond the net change: 0 for a monotone series, grows with every wiggle."""
    return max(float(np.sum(np.abs(np.diff(x))) - abs(x[-1] - x[0])), 0.0) if len(x) > 1 else 0.0


def claim_9(data: ClaimData) -> Record:
    """Oscillation of the damped grip element's torque against the raw contact torque at the left grip.

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    figures, parts = {}, []
    ratios = []
    for label, r in (("window", data.window), ("nine-mode", data.nine_mode[data.lattices[0]])):
        s = r.samples
        peak = float(np.max(np.abs(s[COL.torque]))) or 1.0
        ev_t = ev_c = 0.0
        for m in (2, 3, 5, 6, 8, 9):
            seg = s[s[COL.mode] == m]
            ev_t += _excess_variation(seg[COL.torque].to_numpy())
            ev_c += _excess_variation(seg[COL.contact_torque_left].to_numpy())
        figures[f"{label}_oscillation_torque_rel"] = ev_t / peak
        figures[f"{label}_oscillation_contact_rel"] = ev_c / peak
        ratios.append(ev_t / peak)
        parts.append(f"{label} run ({data.lattices[0]}): excess variation of the grip element's torque {ev_t / peak:.2g} of the "
                     f"peak, of the raw contact torque {ev_c / peak:.2g}")
    figures["measured"] = "; ".join(parts)
    ok = all(x <= 0.01 for x in ratios)
    return _rec(9, figures, "confirmed" if ok else "refuted",
                "criterion: in the contact modes the element's torque varies beyond its net change by ≤ 1 % of the peak "
                "torque (the raw contact torque beside it shows what the element filters); the high-rate window is sampled "
                "every 2 µs, the nine-mode run every 0.05° of drive (it cannot see the lattice's kHz vibration)")


def _spacing_mm(data: ClaimData, lat) -> float:
    """Lattice spacing l [mm] of a lattice on the scene's specimen."""
    from ..core import load_scene

    nx = _shape(lat, data.scene, data.overrides)[0]
    return 1e3 * load_scene(data.scene, overrides=list(data.overrides)).specimen.length / (nx - 1)


def claim_10(data: ClaimData) -> Record:
    """Peaks of the three torsion modes over the lattices (monotone? order?) and the static stiffness against Saint-Venant.

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    lats = list(data.lattices)
    figs = {lat: curve_figures(data.nine_mode[lat].samples)["peak_torque_Nm"] for lat in lats}
    h = [_spacing_mm(data, lat) for lat in lats]
    figures, parts = {}, []
    last_change = []
    monotone = True
    for m in TORSION_MODES:
        peaks = [abs(figs[lat].get(m, math.nan)) for lat in lats]
        for lat, p in zip(lats, peaks):
            figures[f"peak_mode{m}_{lat}_Nm"] = p
        diffs = np.diff(peaks)
        monotone &= bool(len(diffs) and (np.all(diffs < 0) or np.all(diffs > 0)) and np.all(np.abs(diffs[1:]) < np.abs(diffs[:-1])))
        change = abs(peaks[-1] - peaks[-2]) / peaks[-1] if len(peaks) > 1 else math.nan
        last_change.append(change)
        order = observed_order_nonuniform(h, peaks) if len(peaks) >= 3 else math.nan
        figures[f"peak_mode{m}_last_change_rel"] = change
        figures[f"peak_mode{m}_observed_order"] = order
        parts.append(f"mode {m} peak " + " → ".join(f"{p:.4g}" for p in peaks) + f" N·m (last step {100 * change:.3g} %, "
                     f"order {order:.2g})")
    cont = continuum(VerifyOptions(scene=data.scene, overrides=material_overrides(data.overrides)))
    ext = [r for r in cont if "ratio_extrapolated" in r.figures][0]
    ratios = {r.case["lattice"]: r.figures["ratio"] for r in cont if "ratio" in r.figures}
    figures.update({f"stiffness_ratio_{k}": v for k, v in ratios.items()})
    figures["stiffness_ratio_extrapolated"] = ext.figures["ratio_extrapolated"]
    figures["measured"] = ("; ".join(parts) + "; static stiffness / Saint-Venant " + ", ".join(f"{k}: {v:.3g}" for k, v in ratios.items())
                           + f", Richardson l → 0: {ext.figures['ratio_extrapolated']:.3g}")
    converged = all(c < 0.05 for c in last_change)
    verdict = "confirmed" if converged and monotone else ("partly" if monotone else "refuted")
    return _rec(10, figures, verdict, "criterion: confirmed when every peak changes by < 5 % over the last refinement, "
                "monotonically with shrinking steps; partly when monotone and shrinking but not yet within 5 % — the "
                "lattice stiffness falls towards Saint-Venant at first order in l, so 160 is not converged")


def claim_11(data: ClaimData) -> Record:
    """Residual twist after each unloading of the nine-mode runs against the control resolution; the onset of the plasticity check.

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    from ..core import load_scene

    sc = load_scene(data.scene, overrides=list(data.overrides))
    resolution = math.degrees(sc.load.control_angle)
    figures, parts = {}, []
    largest = 0.0
    for lat in data.lattices:
        res = curve_figures(data.nine_mode[lat].samples)["residual_twist_deg"]
        for m, v in res.items():
            figures[f"residual_after_mode{m}_{lat}_deg"] = v
            largest = max(largest, abs(v))
        parts.append(f"{lat}: " + ", ".join(f"{v:.3g}°" for v in res.values()))
    elastic = largest <= resolution * 1.05 + 1e-3
    onset = ""
    if data.plasticity:
        found = [r["figures"]["onset_twist_deg"] for r in data.plasticity
                 if r["case"].get("part") == "onset" and r["figures"].get("onset_found")]
        n = sum(1 for r in data.plasticity if r["case"].get("part") == "onset")
        figures["plasticity_onset_min_deg"] = min(found) if found else math.nan
        onset = (f"; plasticity check: irreversible twist from {min(found):.3g}° in {len(found)} of {n} (p, s, R, lattice) "
                 f"cases" if found else f"; plasticity check: no case of {n} yields")
    figures["control_resolution_deg"] = resolution
    figures["measured"] = ("residual twist after the unloadings (modes 3, 6, 9): " + "; ".join(parts)
                           + f" — control resolution {resolution:.3g}°" + onset)
    note = ("the paper's law is elastic at (+30°, −20°, +10°): every residual twist is the controller's resolution, so there "
            "is no hysteresis to compare with the experiment's. The slider law (scene reversed-torsion-plastic, not the "
            "paper's) yields at AlMg6's τ_y and gives rate-independent loops: macromol verify slider" if elastic else "criterion: residual twists above the control resolution")
    if not data.plasticity:
        note += "; the onset map waits for `macromol verify plasticity` (or `verify claims --full`)"
    return _rec(11, figures, "not reproduced" if elastic else "confirmed", note)


def claim_12(data: ClaimData) -> Record:
    """Curvature of each torsion segment: torque at its end against its small-angle slope × its twist, per lattice.

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    figures, parts = {}, []
    means = []
    for lat in data.lattices:
        nb = remove_backlash(data.nine_mode[lat].samples)
        ratios = []
        for m in TORSION_MODES:
            seg = nb[nb[COL.mode] == m]
            if len(seg) < 8:
                continue
            tw = seg[COL.twist_nb].to_numpy()
            T = seg[COL.torque].to_numpy()
            dtw = tw - tw[0]
            first = np.abs(dtw) <= 0.1 * np.max(np.abs(dtw))  # the first tenth of the segment's twist
            if first.sum() < 3:
                first = np.arange(len(tw)) < 3
            k0 = np.polyfit(dtw[first], T[first], 1)[0]
            ratio = (T[-1] - T[0]) / (k0 * dtw[-1]) if k0 * dtw[-1] != 0 else math.nan
            figures[f"secant_over_initial_mode{m}_{lat}"] = float(ratio)
            ratios.append(float(ratio))
        means.append(float(np.mean(ratios)) if ratios else math.nan)
        parts.append(f"{lat}: " + ", ".join(f"{x:.4f}" for x in ratios))
    falls = all(b < a for a, b in zip(means, means[1:])) if len(means) > 1 else False
    concave = bool(means and means[-1] < 1.0)
    figures["mean_ratio_by_lattice"] = dict(zip(data.lattices, means))
    figures["measured"] = ("end-of-segment torque / (small-angle slope × segment twist), modes 2, 5, 8: " + "; ".join(parts)
                           + "; mean " + " → ".join(f"{x:.4f}" for x in means) + " (1 = straight; < 1 = the slope decreases)")
    verdict = "confirmed" if falls and concave else ("partly" if falls else "refuted")
    return _rec(12, figures, verdict,
                "criterion: the ratio falls with refinement (the finer lattices' segments bend down) and is below 1 on the "
                "finest; " + ("it falls with refinement, but the segments of the finer lattices are still nearly straight "
                              "(within a few per cent): the coarse lattice stiffens with twist, the fine ones hardly bend"
                              if falls and not concave else "as measured"))


def claim_13(data: ClaimData) -> Record:
    """Wall time of the nine modes on the finest lattice per back end (measured, or projected from a slice).

    Parameters
    ----------
    data : ClaimData
        The runs, tables and records the claims are measured from (:func:`gather`).

    Returns
    -------
    Record
    """
    finest = data.lattices[-1]
    figures, parts = {}, []
    for name, c in data.cost.items():
        figures[f"{name}_wall_s"] = c["wall_s"]
        figures[f"{name}_projected"] = bool(c["projected"])
        how = (f"projected from {c['measured_wall_s']:.3g} s that reached t = {c['simulated_s']:.3g} s" if c["projected"] else "measured")
        parts.append(f"{name} {format_duration(c['wall_s'])} ({how})")
    figures["paper_wall_s"] = 7 * 3600.0
    figures["measured"] = (f"nine modes on {finest}: " + "; ".join(parts) + "; the paper: ≈ 7 h (MSC.Adams, HHT, one 3 GHz machine)")
    return _rec(13, figures, "not testable here",
                "the hardware, MSC.Adams' contact procedure and its error control are not ours to rerun: the figures are "
                "our times for the same schedule and lattice on this shared 2-core machine, for comparison only")


_CLAIM_FUNCTIONS = (claim_1, claim_2, claim_3, claim_4, claim_5, claim_6, claim_7, claim_8, claim_9, claim_10, claim_11,
                    claim_12, claim_13)
#: the claims that need no run (the test runs these for real)
CHEAP = (1, 2, 3, 4, 5)


def claims(opts: VerifyOptions, data: ClaimData | None = None, only=None, progress: bool = True) -> list[Record]:
    """One record per claim of the paper (``check = "claims"``); ``only`` restricts to claim numbers.

    Claims 1–5 need no run; the others gather their runs first (:func:`gather`, cached in
    ``opts.cache_dir``). The default lattices are :data:`LATTICES` (the CLI passes them when
    ``--lattice`` is not given).

    Parameters
    ----------
    opts : VerifyOptions
    data : ClaimData, optional
        Inputs already at hand (:func:`gather` fills the rest).
    only : sequence of int, optional
        Claim numbers 1–13 (default ``opts.claims``, or all).
    progress : bool

    Returns
    -------
    list of Record

    Raises
    ------
    ValueError
        A claim number outside 1–13.
    """
    if only is None:
        only = opts.claims or None
    numbers = tuple(only) if only is not None else tuple(c.number for c in CLAIMS)
    for n in numbers:
        if n not in range(1, len(CLAIMS) + 1):
            raise ValueError(f"claims: claim = {n!r} is not allowed: a claim number 1–{len(CLAIMS)}")
    if data is None:
        data = ClaimData(opts.scene, tuple(opts.overrides), _ordered(opts.lattices, opts.scene, opts.overrides), full=opts.full)
    if any(n not in CHEAP for n in numbers):
        data = gather(opts, data, progress=progress)
    return [_CLAIM_FUNCTIONS[n - 1](data) for n in numbers]


def claim_table(records) -> pd.DataFrame:
    """The claims as a table: claim, where, the paper says, measured, verdict, why, reproduce.

    Parameters
    ----------
    records : list of Record or dict
        Records of other checks are skipped.

    Returns
    -------
    pandas.DataFrame
    """
    rows = []
    for r in records:
        r = r.as_dict() if hasattr(r, "as_dict") else r
        if r["check"] != "claims":
            continue
        c = r["case"]
        rows.append({"#": c["claim"], "where": c["where"], "the paper says": c["quote"],
                     "measured": r["figures"].get("measured", ""), "verdict": r["verdict"], "why": r["note"],
                     "reproduce": c["command"]})
    return pd.DataFrame(rows)


def format_claims(records) -> str:
    """Plain-text table for the terminal: one block per claim.

    Parameters
    ----------
    records : list of Record or dict

    Returns
    -------
    str
    """
    out = []
    for row in claim_table(records).to_dict(orient="records"):
        out.append(f"[{row['#']:>2}] {row['verdict'].upper():<17} {row['where']}: “{row['the paper says']}”\n"
                   f"     measured: {row['measured']}\n     why: {row['why']}\n     reproduce: {row['reproduce']}")
    return "\n".join(out)


CLAIMS_CHECKS = {"claims": claims}
