"""The checks that need no run (equilibrium, stability, continuum), and the checks' contract.

Contract: a check is a function ``check(options) -> list[Record]``; a :class:`Record` holds
the check name, the case (its parameters), named figures and a verdict ("pass"/"fail" for
checks with a criterion, "stable"/"marginal"/"unstable" for the spectrum). The same
functions serve the tests, ``macromol verify`` and the report. Nothing here passes by
construction: every verdict compares a measured number with a stated criterion.
"""
from __future__ import annotations

import math

import numpy as np

from ..core.forcelaw import ForceLaw, lattice_distances
from ..core.spectra import free_bar_spectrum
from ..core.statics import static_torsional_stiffness
from .records import Record, VerifyOptions, case_model, material_overrides

__all__ = ["STATIC_CHECKS", "equilibrium", "stability", "continuum"]


# ---- 1. equilibrium ------------------------------------------------------------------------------
def equilibrium(opts: VerifyOptions) -> list[Record]:
    """Net force on every particle of the undeformed lattice, relative to the force scale A0·l².

    Criterion: ≤ 1e-12 (every lattice distance inside the cutoff is a root of eq. 3).

    Parameters
    ----------
    opts : VerifyOptions
        Scene, lattices, overrides, back ends, ``full`` and the wall-time cap.

    Returns
    -------
    list of Record
    """
    out = []
    for lattice in opts.lattice_list():
        for R in (2, 3):
            for scene in ("reversed-torsion", "clamped-torsion"):
                m = case_model(scene, lattice, [*opts.overrides, f"material.range={R}"])
                q, v = m.initial_state()
                ev = m.evaluate(q, v, m.controller.theta_start, 0.0)
                n3 = 3 * m.n_free
                fmax = float(np.max(np.abs(ev.force[:n3]))) / m.law.force_scale
                out.append(Record("equilibrium", {"lattice": lattice, "range": R, "scene": scene},
                                  {"max_net_force_rel": fmax, "particles": m.lattice.n, "pairs_interacting": m.interacting_pairs_at_rest()},
                                  "pass" if fmax <= 1e-12 else "fail"))
    return out


# ---- 2. stability ---------------------------------------------------------------------------------
def stability(opts: VerifyOptions) -> list[Record]:
    """Spectrum of the free lattice at rest over p ∈ {0,1,2,3}, s ∈ (0.5, 1), R ∈ {2, 3};
    and the bond stiffness F′ at each lattice distance against the paper's claim (positive at all four).

    Parameters
    ----------
    opts : VerifyOptions
        Scene, lattices, overrides, back ends, ``full`` and the wall-time cap.

    Returns
    -------
    list of Record
    """
    out = []
    s_values = (0.55, 0.65, 0.75, 0.85, 0.95)
    for lattice in opts.lattice_list():
        for R in (2, 3):
            for p in (0, 1, 2, 3):
                for s in s_values:
                    m = case_model("reversed-torsion", lattice, [*opts.overrides, f"material.range={R}", f"material.p={p}", f"material.s={s}"])
                    spec = free_bar_spectrum(m)
                    verdict = spec.pop("verdict")
                    out.append(Record("stability", {"lattice": lattice, "range": R, "p": p, "s": s}, spec, verdict))
    # stiffness at the roots (lattice-independent: l = 1, A0 = 1)
    for R in (2, 3):
        for p in (0, 1, 2, 3):
            for s in s_values:
                law = ForceLaw(spacing=1.0, A0=1.0, p=p, s=s, interaction_range=R)
                d = lattice_distances(R)
                k = law.stiffness(d)
                figures = {f"dphi_at_{_dname(x)}": float(v) for x, v in zip(d, k)}
                short = k[:4]  # l, l√2, l√3, 2l: the paper's four short-range distances
                claim = bool(np.all(short > 0))
                figures["positive_at_all_four"] = claim
                out.append(Record("root-stiffness", {"range": R, "p": p, "s": s}, figures,
                                  "claim-true" if claim else "claim-false",
                                  "paper: 'the derivative of the curve shall be positive in all the four points'; "
                                  "with R = 2 it is zero at 2l (S(2l) = 0 and 2l is a root), for p ≥ 1 also at l"))
    return out


def _dname(x):
    k = round(x * x)
    return "l" if k == 1 else f"l_sqrt{k}"


# ---- 6. continuum ---------------------------------------------------------------------------------
def continuum(opts: VerifyOptions) -> list[Record]:
    """Lattice torsional stiffness (static solve, grips clamped) against Saint-Venant with the
    lattice's own C44, as the lattice refines; Richardson extrapolation of the ratio in l.

    Criterion: the ratio falls monotonically towards 1 and the extrapolated ratio is within
    10 % of 1.

    Parameters
    ----------
    opts : VerifyOptions
        Scene, lattices, overrides, back ends, ``full`` and the wall-time cap.

    Returns
    -------
    list of Record
    """
    lattices = ["16", "63", "160", "13x5x5"] + (["19x7x7", "25x9x9"] if opts.full else [])
    rows = []
    for lat in lattices:
        m = case_model("clamped-torsion", lat, material_overrides(opts.overrides))
        k = static_torsional_stiffness(m)
        rows.append((lat, m.lattice.spacing, k, m.saint_venant))
    out = []
    ratios = [k / sv for _, _, k, sv in rows]
    for (lat, l, k, sv), r in zip(rows, ratios):
        out.append(Record("continuum", {"lattice": lat, "spacing_mm": l * 1e3},
                          {"stiffness_Nm_per_rad": k, "saint_venant_Nm_per_rad": sv, "ratio": r}, "info"))
    # Richardson: ratio ≈ r0 + c·l (first order, the observed behaviour) from the two finest
    (_, l1, _, _), (_, l2, _, _) = rows[-2], rows[-1]
    r1, r2 = ratios[-2], ratios[-1]
    slope = (r1 - r2) / (l1 - l2)
    r0 = r2 - slope * l2
    # observed order from the three finest
    order = float("nan")
    if len(rows) >= 3:
        (_, la, _, _), (_, lb, _, _), (_, lc, _, _) = rows[-3:]
        ra, rb, rc = ratios[-3:]
        if (rb - rc) != 0 and (ra - rb) / (rb - rc) > 0:
            order = math.log((ra - rb) / (rb - rc)) / math.log(la / lb) if abs(la / lb - lb / lc) < 1e-9 else float("nan")
    monotone = all(a > b for a, b in zip(ratios, ratios[1:]))
    ok = monotone and abs(r0 - 1.0) <= 0.10
    out.append(Record("continuum", {"lattice": "extrapolated l → 0"},
                      {"ratio_extrapolated": r0, "slope_per_mm": slope * 1e-3, "monotone": monotone, "observed_order": order},
                      "pass" if ok else "fail", "Richardson on the two finest lattices, first order in l"))
    return out


#: the checks of this module (the registry of all of them: :mod:`.registry`)
STATIC_CHECKS = {"equilibrium": equilibrium, "stability": stability, "continuum": continuum}
