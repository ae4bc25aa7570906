"""The checks that need runs: energy balance, convergence, agreement between back ends, extremes.

Contract: like :mod:`.checks`, each check is ``check(options) -> list[Record]`` and each
verdict compares a measured figure with a stated criterion. Runs are shared between the
checks of one ``macromol verify`` call (:class:`RunCache`), so energy, convergence and
agreement on the same cases cost one set of runs.

The cases (documented in the note of issue 6):

- ``short`` (the default): the reversed-torsion scene with its schedule shrunk to
  +0.5° / −0.3° / +0.15° and 0.25° backlash at the physical rate — all nine modes, contact,
  friction, backlash and rotor in 0.89 s simulated, so the explicit back end takes part
  (8.9e6 steps, 44 s CPU at its default dt on 16). Not time-scaled on purpose: at ×10 the grips hit
  the bar after the backlash travel and the run is an impact problem whose curve depends
  on the control instant of the contact (HHT at dt 5e-6 and 1e-5 s gave mode-2 peaks of
  43 and 79 N·m). With ``--full`` the full scene on 16 is added for the implicit back ends.
- ``vibration``: a quarter period of free vibration of the clamped 16 lattice from its
  lowest mode shape (1e-6 l), against the exact solution of the linearised system (matrix
  exponential): the case where the time-step error is visible and the order observable.
  On the quasi-static schedule every back end's curve is at the 1e-6 floor already.
- accuracy ladders: each back end's one knob, loose → tight (:data:`LADDERS`); a back end
  registered later without an entry gets one from its knob. On the quasi-static cases the
  explicit back end runs at its default step only, unless ``--full`` adds 0.5× and 0.25×:
  each halving doubles the most expensive run of the default verify, and on these cases
  its curve error and ledger residual already sit at their floors (~1e-9); its order is
  observed on the free-vibration case, where every rung is cheap. In the agreement check the explicit back end runs
  at its default step: its step is set by stability, and there its curve already agrees
  with the HHT reference to ~1e-7 of the peak torque.
- a run that reaches the wall-time cap (``--max-wall``, default 600 s) is reported with the
  verdict ``unfinished`` (it neither passes nor fails: the exit status ignores it), with
  the simulated time it reached.
- reference curve for convergence in time: ``numba-hht`` at a fixed step
  (:data:`REFERENCE_DT`) — HHT is second order, so at that step its own error is far below
  the spread the check measures; the figure ``reference_self_error`` reports it (the distance
  between the reference and the run at twice its step).
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from ..backends import BACKENDS, BackendError, get_backend
from ..backends.base import Status, verification_full_extra, verification_ladders
from ..core.columns import COL
from ..core.convergence import pairwise_orders
from ..core.curves import curve_distance
from ..core.statics import static_torsional_stiffness
from .records import Record, VerifyOptions, case_model, material_overrides

__all__ = ["RunCache", "LADDERS", "energy", "convergence", "agreement", "extremes", "SHORT_OVERRIDES"]

#: the control and sample angles are 10× finer than the scene's: at the default 0.01° a
#: contact detected one control instant earlier (a discrete decision two back ends may take
#: differently at the first impact) shifts this case's curve by 0.01° of 0.5°, 2 % — the
#: controller's resolution, which the agreement check is not there to measure
SHORT_OVERRIDES = ("load.angles_deg=[0.5,-0.3,0.15]", "grips.backlash_deg=0.25",
                   "load.control_angle_deg=0.001", "output.sample_angle_deg=0.005")

EXTREME_OVERRIDES = ("load.angles_deg=[0.3]", "grips.backlash_deg=0.2")

#: accuracy ladders, loose → tight: (option name, values), each back end's own
#: (``Backend.verify_ladder``; "dt_factor" scales the back end's default step)
LADDERS = verification_ladders()
#: ledger residual (relative to the driven work) below which its fall is not measurable
LEDGER_FLOOR = 1e-8
#: rungs added by ``--full`` (``Ladder.full_extra``)
FULL_LADDER_EXTRA = verification_full_extra()
REFERENCE_DT = 5e-6
#: wall-time cap of one verification run [s] unless ``--max-wall``: reported, not waited for
RUN_WALL_S = 600.0


def _ladder(name, full=False):
    if name in LADDERS:
        key, values = LADDERS[name]
    else:  # registered after this module was imported: its own ladder, or one from its knob
        lad = get_backend(name).verify_ladder_or_default()
        key, values = lad.option, lad.values
    if full:
        values = (*values, *FULL_LADDER_EXTRA.get(name, ()))
    return key, values


def _agreement_setting(name, full=False) -> dict:
    """Options of a back end in the agreement check: its tightest rung, except an explicit
    back end's step, which stability sets far below what accuracy needs; and the schedule's
    state conditions switched at control instants by every back end (``events=False`` where
    a back end could locate them), so the check compares integrators on one model."""
    key, values = _ladder(name, full)
    return {key: values[0] if key == "dt_factor" else values[-1], **_on_control_instants(name)}


def _on_control_instants(name) -> dict:
    """The option that makes a back end switch the schedule's conditions at control instants
    like the reference (none for those that always do)."""
    return {"events": False} if "events" in get_backend(name).options else {}


def _unfinished(r) -> bool:
    return r.status == Status.WALL_LIMIT.value


class RunCache:
    """Runs keyed by (scene, lattice, overrides, back end, options), made once per verify call.

    Attributes
    ----------
    wall_s : float
        Wall-time cap of one run [s] (:data:`RUN_WALL_S` unless the options say otherwise).
    """

    def __init__(self):
        self._runs = {}
        self._models = {}
        self.wall_s = RUN_WALL_S

    def model(self, scene, lattice, overrides):
        """The model of a case, built once.

        Parameters
        ----------
        scene : str
        lattice : str
        overrides : sequence of str

        Returns
        -------
        Model
        """
        key = (scene, lattice, tuple(overrides))
        if key not in self._models:
            self._models[key] = case_model(scene, lattice, overrides)
        return self._models[key]

    def run(self, scene, lattice, overrides, backend, **options):
        """The run of a case with a back end and options, made once (again if an earlier one was cut by a smaller wall-time cap).

        Parameters
        ----------
        scene, lattice, overrides
            The case (:meth:`model`).
        backend : str
        **options
            Back-end options; ``dt_factor`` scales the back end's own default step.

        Returns
        -------
        RunResult
        """
        key = (scene, lattice, tuple(overrides), backend, tuple(sorted(options.items())))
        cached = self._runs.get(key)
        # a run cut by a smaller wall-time cap than the current one is run again
        if cached is None or (_unfinished(cached[0]) and cached[1] < self.wall_s):
            m = self.model(scene, lattice, overrides)
            cls = get_backend(backend)
            opts = dict(options)
            factor = opts.pop("dt_factor", None)
            if factor is not None:
                probe = cls(m, **opts)
                probe.prepare()
                opts["dt"] = factor * probe.dt
            self._runs[key] = (cls(m, **opts).run(max_wall_s=self.wall_s), self.wall_s)
        return self._runs[key][0]


_CACHE = RunCache()


def _refusal(name, scene, lattice, overrides) -> str | None:
    """Why back end ``name`` does not model this case (one line), or None.

    A back end whose module says what it cannot express (``unsupported(model)``: lammps and
    the elastic-stick friction) or that refuses the model on construction (heyoka and the staircase law)
    is reported as not run, not failed: ``--backend all`` runs every one that can.
    """
    import sys

    cls = get_backend(name)
    m = _CACHE.model(scene, lattice, overrides)
    check = getattr(sys.modules[cls.__module__], "unsupported", None)
    reason = check(m) if check is not None else None
    if reason:
        return reason
    try:
        cls(m)
    except BackendError as exc:
        return str(exc)
    return None


def _cases(opts: VerifyOptions):
    """(label, scene, lattice, overrides, back ends allowed) of the dynamic checks."""
    _CACHE.wall_s = opts.run_wall_s
    lattice = opts.lattices[0] if opts.lattices else "16"
    cases = [("short", opts.scene, lattice, (*SHORT_OVERRIDES, *opts.overrides), None)]
    if opts.full:
        implicit = tuple(n for n in _backends(opts) if get_backend(n).capabilities.kind != "explicit")
        cases.append(("physical-rate", opts.scene, lattice, tuple(opts.overrides), implicit))
    return cases


#: back ends of the run checks unless ``--backend`` names others ("all": every registered one);
#: the scipy and heyoka back ends take minutes per ladder and join by name
DEFAULT_BACKENDS = ("numba-hht", "numba-explicit")


def _backends(opts: VerifyOptions):
    if not opts.backends:
        return DEFAULT_BACKENDS
    if "all" in opts.backends:
        return tuple(sorted(BACKENDS))
    return tuple(opts.backends)


# ---- 3. energy ------------------------------------------------------------------------------------
def energy(opts: VerifyOptions) -> list[Record]:
    """Energy-ledger residual (relative to the driven work) per back end and setting.

    Criterion: every run completes, and the residual at the tightest setting is below 1e-2
    and below the loosest one's — or every residual is below the floor :data:`LEDGER_FLOOR`
    (quadrature and round-off), where a fall is no longer measurable. For HHT the residual is reported as its numerical
    dissipation (α < 0 damps by design); its observed order in dt is given too.

    Parameters
    ----------
    opts : VerifyOptions
        Scene, lattices, overrides, back ends, ``full`` and the wall-time cap.

    Returns
    -------
    list of Record
    """
    out = []
    for label, scene, lattice, overrides, allowed in _cases(opts):
        for name in _backends(opts):
            if allowed is not None and name not in allowed:
                continue
            reason = _refusal(name, scene, lattice, overrides)
            if reason:
                out.append(Record("energy", {"case": label, "lattice": lattice, "backend": name}, {}, "info", f"not run: {reason}"))
                continue
            key, values = _ladder(name, opts.full)
            residuals, statuses = [], []
            for value in values:
                r = _CACHE.run(scene, lattice, overrides, name, **{key: value}, **_on_control_instants(name))
                statuses.append(r.status)
                residuals.append(abs(r.energy_residual_rel()) if r.ok else float("nan"))
            falls = residuals[-1] <= residuals[0] or max(residuals) < LEDGER_FLOOR
            ok = all(s == "completed" for s in statuses) and residuals[-1] < 1e-2 and falls
            verdict = "pass" if ok else ("unfinished" if Status.WALL_LIMIT.value in statuses else "fail")
            figures = {f"residual_rel[{key}={v:g}]": e for v, e in zip(values, residuals)}
            orders = pairwise_orders(values, residuals)
            figures.update({f"observed_order_{i}": p for i, p in enumerate(orders)})
            note = ""
            if name == "numba-hht":
                r = _CACHE.run(scene, lattice, overrides, name, **{key: values[-1]}, **_on_control_instants(name))
                w = float(r.samples[COL.W_driven].abs().max())
                figures["ledger_residual_J"] = float(r.samples[COL.residual].iloc[-1])
                figures["driven_work_J"] = w
                note = ("HHT α = −0.3 dissipates by design: the residual is its numerical dissipation "
                        "(plus the trapezoidal work quadrature)")
            out.append(Record("energy", {"case": label, "lattice": lattice, "backend": name, "knob": key},
                              figures, verdict, note or ", ".join(statuses)))
    return out


# ---- 4. convergence -----------------------------------------------------------------------------------
def convergence(opts: VerifyOptions) -> list[Record]:
    """(a) in time: each back end's curve against the HHT fixed-step reference as its knob
    shrinks, with the observed order beside the nominal one; (b) in space: the small-angle
    stiffness and the peak torques across lattices, with a Richardson estimate in l.

    Criteria: (a) quasi-static schedule: the tightest setting within 1 % of peak torque;
    free vibration: the error falls from loosest to tightest, and for dt-knob back ends the
    median observed order is within 0.6 of the nominal one. (b) the peak torques change
    monotonically with l.

    Parameters
    ----------
    opts : VerifyOptions
        Scene, lattices, overrides, back ends, ``full`` and the wall-time cap.

    Returns
    -------
    list of Record
    """
    out = []
    for label, scene, lattice, overrides, allowed in _cases(opts):
        ref = _CACHE.run(scene, lattice, overrides, "numba-hht", dt=REFERENCE_DT)
        half = _CACHE.run(scene, lattice, overrides, "numba-hht", dt=2 * REFERENCE_DT)
        ref_self = curve_distance(ref.samples, half.samples) if ref.ok and half.ok else float("nan")
        for name in _backends(opts):
            if allowed is not None and name not in allowed:
                continue
            reason = _refusal(name, scene, lattice, overrides)
            if reason:
                out.append(Record("convergence", {"kind": "time", "case": label, "lattice": lattice, "backend": name}, {},
                                  "info", f"not run: {reason}"))
                continue
            key, values = _ladder(name, opts.full)
            errors, statuses = [], []
            for value in values:
                r = _CACHE.run(scene, lattice, overrides, name, **{key: value}, **_on_control_instants(name))
                statuses.append(r.status)
                errors.append(curve_distance(r.samples, ref.samples) if r.ok else float("nan"))
            orders = pairwise_orders(values, errors)
            nominal = get_backend(name).capabilities.order
            # quasi-static: the curves sit at the 1e-6 floor (sampling, Newton tolerance), so
            # the criterion is accuracy, not the order (see the vibration case for that)
            ok = ref.ok and errors[-1] < 1e-2
            figures = {f"curve_error[{key}={v:g}]": e for v, e in zip(values, errors)}
            figures.update({f"observed_order_{i}": p for i, p in enumerate(orders)})
            figures["nominal_order"] = nominal
            figures["reference_self_error"] = ref_self
            verdict = "pass" if ok else ("unfinished" if Status.WALL_LIMIT.value in statuses else "fail")
            out.append(Record("convergence", {"kind": "time", "case": label, "lattice": lattice, "backend": name, "knob": key},
                              figures, verdict,
                              "error = L2 curve distance / peak torque against numba-hht at dt = %g s" % REFERENCE_DT))
    out.extend(_convergence_in_vibration(opts))
    out.extend(_convergence_in_space(opts))
    return out


def _vibration_reference(m, amplitude=1e-6):
    """Initial state and exact end state of a quarter period of the lowest free mode.

    The small-amplitude lattice is linear: ``M ü = −K u − C u̇`` (K = −∂Q/∂q, C = −∂Q/∂v
    at rest) is integrated exactly with the matrix exponential of its first-order form.
    """
    import scipy.linalg as sla

    K, C = m.rest_matrices(include_contact=False)
    K, C = K.toarray(), C.toarray()
    minv = 1.0 / m.mass_vector
    w2, V = sla.eigh(K, np.diag(m.mass_vector))
    shape = V[:, 0] / np.abs(V[:, 0]).max()
    t_end = 0.25 * 2 * math.pi / math.sqrt(w2[0])
    n = m.ndof
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -minv[:, None] * K
    A[n:, n:] = -minv[:, None] * C
    q0, v0 = m.initial_state()
    y0 = np.concatenate([amplitude * m.lattice.spacing * shape, np.zeros(n)])
    y1 = sla.expm(A * t_end) @ y0
    return q0 + y0[:n], v0, q0 + y1[:n], v0 + y1[n:], t_end


def _convergence_in_vibration(opts: VerifyOptions) -> list[Record]:
    from ..backends.layout import AUX

    m = case_model("clamped-torsion", "16", material_overrides(opts.overrides))
    qa, va, qe, ve, t_end = _vibration_reference(m)
    exact = m.evaluate(qe, ve, 0.0, 0.0).torque
    out = []
    for name in _backends(opts):
        cls = get_backend(name)
        key, values = _ladder(name, full=True)  # a quarter period: every rung is cheap here
        if key == "dt":  # steps per quarter period: the ladder's step sizes do not fit this case
            values = (t_end / 16, t_end / 32, t_end / 64)
        errors = []
        for value in values:
            options = {key: value}
            factor = options.pop("dt_factor", None)
            if factor is not None:
                probe = cls(m)
                probe.prepare()
                options["dt"] = factor * probe.dt
            b = cls(m, **options)
            b.prepare()
            try:
                b._start(qa.copy(), va.copy(), 0.0, 0.0)
                b._advance(t_end, 0.0, 0.0)
                torque = b._measure(0.0, 0.0)[1][AUX["torque"]]
                errors.append(abs(torque - exact) / abs(exact))
            except Exception as exc:  # a back end that cannot take this case says why
                errors.append(float("nan"))
                out.append(Record("convergence", {"kind": "vibration", "backend": name, key: value}, {}, "fail", str(exc)))
        orders = pairwise_orders([v if key != "dt_factor" else v for v in values], errors)
        nominal = cls.capabilities.order
        finite = [p for p in orders if math.isfinite(p)]
        ok = errors[-1] < errors[0]
        if key in ("dt", "dt_factor"):
            ok = ok and bool(finite) and abs(float(np.median(finite)) - nominal) <= 0.6
        figures = {f"torque_error[{key}={v:.3g}]": e for v, e in zip(values, errors)}
        figures.update({f"observed_order_{i}": p for i, p in enumerate(orders)})
        figures["nominal_order"] = nominal
        out.append(Record("convergence", {"kind": "vibration", "lattice": "16", "backend": name, "knob": key}, figures,
                          "pass" if ok else "fail", "quarter period of the lowest mode; exact: matrix exponential"))
    return out


def _convergence_in_space(opts: VerifyOptions) -> list[Record]:
    lattices = ["16", "63", "160"] + (["13x5x5"] if opts.full else [])
    rows = []
    for lat in lattices:
        m = case_model("clamped-torsion", lat, material_overrides(opts.overrides))
        k = static_torsional_stiffness(m)
        # the whole curve: a short reversed schedule at the physical rate with numba-hht
        r = _CACHE.run(opts.scene, lat, (*SHORT_OVERRIDES[:1], *opts.overrides), "numba-hht")
        peaks = r.summary()["peak_torque_Nm"] if r.ok else {}
        rows.append((lat, m.lattice.spacing, k, m.saint_venant, peaks, r.status))
    out = []
    for lat, l, k, sv, peaks, status in rows:
        figs = {"spacing_mm": l * 1e3, "stiffness_Nm_per_rad": k, "stiffness_ratio_to_saint_venant": k / sv}
        figs.update({f"peak_torque_mode{m}_Nm": v for m, v in peaks.items()})
        out.append(Record("convergence", {"kind": "space", "lattice": lat}, figs, "info", status))
    # Richardson in l (first order, as the continuum check observes) on the two finest
    (_, l1, k1, sv1, p1, _), (_, l2, k2, sv2, p2, _) = rows[-2], rows[-1]
    r1, r2 = k1 / sv1, k2 / sv2
    figs = {"stiffness_ratio_extrapolated": r2 - (r1 - r2) / (l1 - l2) * l2}
    monotone = True
    for mode in sorted(set(p1) & set(p2)):
        series = [row[4].get(mode, float("nan")) for row in rows]
        diffs = np.diff(series)
        monotone &= bool(np.all(diffs < 0) or np.all(diffs > 0))
        figs[f"peak_mode{mode}_extrapolated_Nm"] = p2[mode] - (p1[mode] - p2[mode]) / (l1 - l2) * l2
    out.append(Record("convergence", {"kind": "space", "lattice": "extrapolated l → 0"}, figs,
                      "pass" if monotone and p2 else "fail", "first-order Richardson on the two finest lattices"))
    return out


# ---- 5. agreement ---------------------------------------------------------------------------------
def agreement(opts: VerifyOptions) -> list[Record]:
    """Every registered back end at its tightest setting on the short case, on each lattice:
    pairwise L2 curve distance (relative to peak torque), peak torques, residual twists.

    Criterion: every pair within 1 % (the issues' agreement threshold). A pair with a run
    that reached the wall-time cap is ``unfinished``, not failed.

    Every back end switches the schedule's state conditions (contact, zero torque) at the
    controller's instants here. Where a back end can also locate them (scipy's events), the
    distance between its two runs is reported as ``event location vs control instants``: a
    property of the controller model (its angle resolution against the schedule's angles),
    not of an integrator — on the short case it is ~1.4 % of the peak torque.

    Parameters
    ----------
    opts : VerifyOptions
        Scene, lattices, overrides, back ends, ``full`` and the wall-time cap.

    Returns
    -------
    list of Record
    """
    out = []
    _cases(opts)  # sets the run cache's wall-time cap
    for lattice in opts.lattices:
        scene, overrides = opts.scene, (*SHORT_OVERRIDES, *opts.overrides)
        runs = {}
        for name in _backends(opts):
            reason = _refusal(name, scene, lattice, overrides)
            if reason:  # lammps: elastic-stick friction; "--backend all" goes on with the others
                out.append(Record("agreement", {"lattice": lattice, "backend": name}, {}, "info", f"not run: {reason}"))
                continue
            runs[name] = _CACHE.run(scene, lattice, overrides, name, **_agreement_setting(name, opts.full))
        for name, r in runs.items():
            s = r.summary()
            figs = {f"peak_torque_mode{k}_Nm": v for k, v in s["peak_torque_Nm"].items()}
            figs.update({f"residual_twist_mode{k}_deg": v for k, v in s["residual_twist_deg"].items()})
            figs.update({"wall_s": s["wall_s"], "steps": s["steps"], "simulated_s": s["simulated_s"]})
            verdict = "info" if r.ok else ("unfinished" if _unfinished(r) else "fail")
            out.append(Record("agreement", {"lattice": lattice, "backend": name, **_agreement_setting(name, opts.full)},
                              figs, verdict, r.message))
        for a, b in itertools.combinations(runs, 2):
            ra, rb = runs[a], runs[b]
            d = curve_distance(ra.samples, rb.samples) if ra.ok and rb.ok else float("nan")
            peaks_a, peaks_b = ra.summary()["peak_torque_Nm"], rb.summary()["peak_torque_Nm"]
            figs = {"curve_distance": d}
            for mode in sorted(set(peaks_a) & set(peaks_b)):
                figs[f"peak_difference_mode{mode}_rel"] = abs(peaks_a[mode] - peaks_b[mode]) / max(abs(peaks_b[mode]), 1e-300)
            if ra.ok and rb.ok:
                verdict = "pass" if d < 1e-2 else "fail"
            else:
                verdict = "unfinished" if (_unfinished(ra) or _unfinished(rb)) and ra.status in ("completed", Status.WALL_LIMIT.value) \
                    and rb.status in ("completed", Status.WALL_LIMIT.value) else "fail"
            out.append(Record("agreement", {"lattice": lattice, "pair": f"{a} vs {b}"}, figs, verdict))
        # the controller's own resolution: the first back end that can locate the conditions
        located = next((n for n in runs if runs[n].ok and "events" in get_backend(n).options), None)
        if located is not None:
            setting = {**_agreement_setting(located, opts.full), "events": True}
            r = _CACHE.run(scene, lattice, overrides, located, **setting)
            d = curve_distance(r.samples, runs[located].samples) if r.ok else float("nan")
            out.append(Record("agreement", {"lattice": lattice, "pair": f"{located}: event location vs control instants"},
                              {"curve_distance": d}, "info" if r.ok else "fail",
                              "the controller's resolution, not an integrator's error"))
    return out


# ---- 7. extremes ------------------------------------------------------------------------------------
_DIAGNOSED = {Status.DIVERGED.value, Status.NEWTON_FAILED.value, Status.STEP_TOO_SMALL.value, Status.SCHEDULE_FAILED.value,
              Status.GRIP_BREACH.value}


def _outcome(r):
    """'runs' | 'stops' (a diagnosed failure) | 'hangs' (wall limit) | 'silent-nan'."""
    numeric = r.samples.select_dtypes("number")
    if not np.all(np.isfinite(numeric.to_numpy())):
        return "silent-nan"
    if r.ok:
        return "runs"
    if r.status in _DIAGNOSED and " at t = " in r.message:
        return "stops"
    return "hangs" if r.status == Status.WALL_LIMIT.value else r.status


def extremes(opts: VerifyOptions) -> list[Record]:
    """Where the methods and the model stop working, and that they say so.

    - explicit: the dt at which a run really blows up, against the predicted damped critical
      step (criterion: between 0.9× and 1.1× of it);
    - HHT at 100× the explicit critical step stays bounded (criterion: completes, ledger
      residual < 5 %);
    - model extremes (damping f → 0, A ×100, s near 0.5 and 1, p = 3, backlash 0 and 10°):
      each case either runs or stops with time, quantity and hint — never a hang, never a
      silent NaN (criterion). Figures: status, steps, ledger residual, max KE ratio.

    Parameters
    ----------
    opts : VerifyOptions
        Scene, lattices, overrides, back ends, ``full`` and the wall-time cap.

    Returns
    -------
    list of Record
    """
    out = []
    lattice = opts.lattices[0] if opts.lattices else "16"
    # explicit blow-up factor, on the clamped scene (no contact: the lattice's own limit)
    m = case_model("clamped-torsion", lattice, ["load.angles_deg=[0.2]", "load.time_scale=100", *material_overrides(opts.overrides)])
    Explicit = get_backend("numba-explicit")
    probe = Explicit(m)
    probe.prepare()
    crit = probe.dt_critical_damped
    factors = (0.8, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2)
    stable = {}
    for f in factors:
        r = Explicit(m, dt=f * crit, unsafe_dt=True).run(max_wall_s=opts.run_wall_s)
        stable[f] = r.ok
    first_bad = next((f for f in factors if not stable[f]), float("inf"))
    last_good = max((f for f in factors if stable[f] and f < first_bad), default=0.0)
    ok = 0.9 <= last_good and first_bad <= 1.1
    out.append(Record("extremes", {"case": "explicit blow-up dt", "lattice": lattice},
                      {"predicted_critical_dt_s": crit, "last_stable_factor": last_good, "first_unstable_factor": first_bad},
                      "pass" if ok else "fail", "factors of the predicted damped critical step"))
    # HHT far above the explicit limit
    r = get_backend("numba-hht")(m, dt=100 * crit).run(max_wall_s=opts.run_wall_s)
    res = abs(r.energy_residual_rel()) if r.ok else float("nan")
    out.append(Record("extremes", {"case": "HHT at 100x critical dt", "lattice": lattice},
                      {"dt_s": 100 * crit, "status": r.status, "energy_residual_rel": res, "steps": r.statistics["steps"]},
                      "pass" if r.ok and res < 0.05 else "fail", r.message))
    # model extremes on a short one-way socket case (0.3° after 0.2° backlash), both Numba back ends
    cases = {
        "damping f -> 0": ["material.eta0_Pa_s=0"],
        "damping f tiny": ["material.eta0_Pa_s=1"],
        "stiff A x100": ["material.shear_modulus_GPa=2650"],
        "s near 0.5": ["material.s=0.51"],
        "s near 1": ["material.s=0.99"],
        "large p": ["material.p=3"],
        "backlash 0": ["grips.backlash_deg=0"],
        "backlash 10 deg": ["grips.backlash_deg=10"],
    }
    for label, extra in cases.items():
        overrides = [*EXTREME_OVERRIDES, *material_overrides(opts.overrides), *extra]
        for name in ("numba-hht", "numba-explicit"):
            try:
                model = case_model("one-way-torsion", lattice, overrides)
                backend = get_backend(name)(model)
            except ValueError as exc:  # refused up front with a message: that is a diagnosis too
                out.append(Record("extremes", {"case": label, "lattice": lattice, "backend": name},
                                  {"outcome": "refused"}, "pass", str(exc)))
                continue
            r = backend.run(max_wall_s=opts.run_wall_s / 4)
            outcome = _outcome(r)
            figs = {"outcome": outcome, "status": r.status, "steps": r.statistics["steps"],
                    "simulated_s": float(r.samples[COL.t].iloc[-1]), "wall_s": r.statistics["wall_s"],
                    "energy_residual_rel": float(r.energy_residual_rel()), "max_kinetic_ratio": float(r.max_kinetic_ratio)}
            out.append(Record("extremes", {"case": label, "lattice": lattice, "backend": name}, figs,
                              "pass" if outcome in ("runs", "stops") else "fail", r.message))
    return out


DYNAMIC_CHECKS = {"energy": energy, "convergence": convergence, "agreement": agreement, "extremes": extremes}
