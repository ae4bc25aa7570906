"""Two square torsion grips with backlash (paper Figs. 2, 5, 6).

Contract: each grip is a rigid square socket around one end of the bar — four inner side
faces and a bottom face that stops the bar sliding out axially. The inner half-width
follows from the backlash angle: the centred bar turns freely by ±backlash before its
corner spheres touch. Which particles can touch which face is decided once, from the
rest geometry (the outer particles of the held end layers). The left grip is a 1-DOF rotor
on a stiff, heavily damped torsional element to ground; the right grip is driven.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lattice import Lattice

__all__ = ["socket_half_width", "GripContacts", "contact_candidates", "glued_layers", "saint_venant_stiffness", "SAINT_VENANT_BETA"]

SAINT_VENANT_BETA = 0.1406  # square section: T/θ = β G a⁴ / L


def socket_half_width(half_width: float, backlash: float, radius: float) -> float:
    """Inner half-width w of the socket: ``h (sin φb + cos φb) + r`` (paper Fig. 6).

    A rigid square of particle centres at ±h, turned by φ, reaches ``h (sin φ + cos φ)``
    with its corners; with sphere radius r, contact starts exactly at φ = φb.
    """
    return half_width * (np.sin(backlash) + np.cos(backlash)) + radius


def saint_venant_stiffness(shear_modulus: float, width: float, length: float) -> float:
    """Continuum torsional stiffness T/θ = β G a⁴ / L of a square a×a bar (β ≈ 0.1406)."""
    return SAINT_VENANT_BETA * shear_modulus * width**4 / length


@dataclass(frozen=True)
class GripContacts:
    """Contact candidates, one row per (particle, face).

    ``particle`` (M,) indices; ``grip`` (M,) 0 = left, 1 = right; ``local_normal`` (M, 3)
    outward face normal in the grip frame; ``offset`` (M,) plane offset w (``e·p = w``);
    ``face`` (M,) face labels ('+y', '-y', '+z', '-z', 'bottom').
    """

    particle: np.ndarray
    grip: np.ndarray
    local_normal: np.ndarray
    offset: np.ndarray
    face: np.ndarray

    def count(self, grip: int) -> int:
        """Number of distinct particles that can touch grip 0 (left) or 1 (right)."""
        return int(len(np.unique(self.particle[self.grip == grip])))


_SIDES = {"+y": (0, 1.0, 0), "-y": (0, -1.0, 0), "+z": (0, 0, 1.0), "-z": (0, 0, -1.0)}


def contact_candidates(lattice: Lattice, depth_layers: int, backlash: float, radius: float, axial_gap: float) -> GripContacts:
    """(particle, face) pairs that can touch, from the rest geometry, for both grips."""
    nx = lattice.shape[0]
    h = lattice.width / 2.0
    w_side = socket_half_width(h, backlash, radius)
    tol = 1e-9 * lattice.spacing
    rows = []
    for grip, layers, bottom_normal, bottom_x in (
        (0, range(depth_layers), (-1.0, 0.0, 0.0), 0.0),
        (1, range(nx - depth_layers, nx), (1.0, 0.0, 0.0), lattice.length),
    ):
        for i in layers:
            for pid in lattice.layer(i):
                y, z = lattice.positions[pid, 1], lattice.positions[pid, 2]
                for name, n in _SIDES.items():
                    coord = y if n[1] else z
                    sign = n[1] or n[2]
                    if abs(coord - sign * h) < tol:
                        rows.append((pid, grip, n, w_side, name))
                end_layer = 0 if grip == 0 else nx - 1
                if i == end_layer:
                    # plane e·p = w at distance r + gap beyond the end layer
                    w_bottom = (-bottom_x if grip == 0 else bottom_x) + radius + axial_gap
                    rows.append((pid, grip, bottom_normal, w_bottom, "bottom"))
    particle = np.array([r[0] for r in rows], dtype=np.int64)
    return GripContacts(
        particle=particle,
        grip=np.array([r[1] for r in rows], dtype=np.int64),
        local_normal=np.array([r[2] for r in rows], dtype=float).reshape(-1, 3),
        offset=np.array([r[3] for r in rows], dtype=float),
        face=np.array([r[4] for r in rows]),
    )


def glued_layers(lattice: Lattice, depth_layers: int):
    """Particle indices glued to the left and the right grip (the clamped scene)."""
    nx = lattice.shape[0]
    left = np.concatenate([lattice.layer(i) for i in range(depth_layers)])
    right = np.concatenate([lattice.layer(i) for i in range(nx - depth_layers, nx)])
    return left, right
