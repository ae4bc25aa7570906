"""Calibration of the material pair (A, f) — and a yielding law's τ_y — against measured reversed-torsion curves.

The paper selects the force factor A and the damping factor f of eq. (3) "under condition
that the experiment curves and the calculation curves are as close as possible" (Fig. 11).
This package makes that a procedure:

1. :func:`read_experiment` (:mod:`.data`) reads a CSV of measured curves (twist in degrees, torque in N·m,
   optional specimen id and paper mode number), validates it row by row, removes the
   backlash modes as the paper's Fig. 11 does and splits each specimen's curve into its
   monotone *branches* (the stretches between two reversals of the drive).
2. :func:`precalibrate` (:mod:`.start`) gives the elastic start: A0 from the initial slope of the measured
   curve through Saint-Venant torsion (corrected by the lattice's own static stiffness),
   eta0 from a damping ratio of the highest lattice mode.
3. :func:`calibrate` (:mod:`.fit`; the objective in :mod:`.objective`) minimises the L2 distance between computed and measured torque over
   twist (the paper's criterion) on a common twist grid with
   :func:`scipy.optimize.least_squares` over ln A0 and ln eta0 within bounds; the
   finite-difference Jacobian columns are model runs submitted together to the Dask sweep
   runner (:func:`macromol.sweeps.run_tasks`) when it is installed, serially otherwise.
   It reports the fitted values (lattice-independent A0, eta0 and the raw per-lattice A, f),
   the residual, a Gauss–Newton uncertainty with the correlation and the sensitivities
   d(curve)/d(ln A0), d(curve)/d(ln eta0), the evaluations used and the wall time, and writes
   an evaluation log, the report and an overlay plot (:mod:`macromol.plots`) as it goes.

A scene whose pair law yields (``material.law = "slider"`` or ``"staircase"``, issue 16 §3) adds
its yield stress τ_y (``material.yield_shear``, Pa) to the fitted set (:func:`parameters_for`,
:mod:`.parameters`),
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

The command ``macromol calibrate`` is :func:`run_command` (:mod:`.command`); its arguments
are declared in :mod:`macromol.cli`.
"""
from .command import CALIBRATION_FILES, run_command
from .data import CSV_OPTIONAL, CSV_REQUIRED, Branch, Experiment, branch_of_mode, check_units, model_branches, \
    read_experiment, synthesize_experiment
from .fit import CLUSTER_MIN_RUN_S, PROFILE_FACTOR, calibrate
from .objective import Objective, evaluate
from .parameters import ALL_PARAMETERS, PARAMETERS, YIELD_PARAMETERS, YIELDING_LAWS, parameters_for, with_material, \
    yield_limit_ratio
from .start import precalibrate, precalibrate_yield, top_mode_damping_ratio

__all__ = ["CSV_REQUIRED", "CSV_OPTIONAL", "Branch", "Experiment", "read_experiment", "check_units",
           "branch_of_mode", "model_branches", "Objective", "precalibrate", "evaluate", "calibrate",
           "synthesize_experiment", "PARAMETERS", "YIELD_PARAMETERS", "YIELDING_LAWS", "ALL_PARAMETERS",
           "parameters_for", "yield_limit_ratio", "precalibrate_yield", "with_material", "top_mode_damping_ratio",
           "PROFILE_FACTOR", "CLUSTER_MIN_RUN_S", "run_command", "CALIBRATION_FILES"]
