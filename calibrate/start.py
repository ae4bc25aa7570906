"""Pre-calibration: the start of the fit from the data and the lattice, before any fitted run.

Contract: :func:`precalibrate` gives A0 (initial slope through Saint-Venant, corrected by the
lattice's own static stiffness) and eta0 (a damping ratio of the highest lattice mode);
:func:`precalibrate_yield` gives τ_y of a law that yields from one probe run.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .data import Experiment, initial_slope
from .objective import evaluate
from .parameters import YIELDING_LAWS, with_material, yield_limit_ratio

__all__ = ["top_mode_damping_ratio", "precalibrate", "precalibrate_yield"]


def top_mode_damping_ratio(model) -> float:
    """Damping ratio ζ = φᵀCφ/(2ω) of the highest mode of the free lattice at rest (pairs only).

    Parameters
    ----------
    model : Model

    Returns
    -------
    float
    """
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
    clamped ends (:func:`core.statics.static_torsional_stiffness`). The socket grips'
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
    from ..core.forcelaw import shear_stiffness_factor
    from ..core.grips import SAINT_VENANT_BETA
    from ..core.model import build_model
    from ..core.statics import static_torsional_stiffness

    if not (damping_ratio > 0 and math.isfinite(damping_ratio)):
        raise ValueError(f"damping_ratio = {damping_ratio!r} is not allowed: a number > 0")
    slopes = [initial_slope(exp.of(s)[0]) for s in exp.specimens]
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
        return build_model(with_material(sc, A0_probe, eta0_probe, y))

    k_lat = static_torsional_stiffness(at_rest(glued, A0_sv, mat.eta0))
    A0 = A0_sv * k / k_lat
    probe_eta = mat.eta0 if mat.eta0 > 0 else 1.0
    zeta = top_mode_damping_ratio(at_rest(scene, A0, probe_eta))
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
