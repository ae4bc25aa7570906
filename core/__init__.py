"""Reference core: the physics of the paper stated once (lattice, force law, contact, grips,
load schedule, energy, scenes) and assembled into a :class:`Model` every back end consumes."""
from .forcelaw import ForceLaw, force_roots, lattice_distances
from .lattice import PRESETS, Lattice, build_lattice
from .step import step, eq4_polynomial
from .contact import ContactParameters, contact_forces, impact_normal_force, friction_coefficient
from .schedule import LoadController, Segment, build_segments, MODE_NAMES, ScheduleError
from .model import Model, Evaluation, build_model
from .energy import EnergyLedger
from .scene import SceneError, bundled_scenes, load_scene

__all__ = [
    "ForceLaw", "force_roots", "lattice_distances", "PRESETS", "Lattice", "build_lattice", "step",
    "eq4_polynomial", "ContactParameters", "contact_forces", "impact_normal_force", "friction_coefficient",
    "LoadController", "Segment", "build_segments", "MODE_NAMES", "ScheduleError", "Model", "Evaluation",
    "build_model", "EnergyLedger", "load_scene", "bundled_scenes", "SceneError",
]

