"""Cubic lattice of point masses spanning the modelled 30×10×10 mm part (paper Fig. 4).

Contract: nodes ``x ∈ [0, L]`` along the bar axis, ``y, z ∈ [-w/2, w/2]`` centred on it, one
spacing l in all three directions; the total mass ρ·V is shared equally (paper: "Total mass
of the model is distributed uniformly between the particles").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["PRESETS", "Lattice", "build_lattice", "pair_candidates", "cubic_spacing"]

PRESETS = {"16": (4, 2, 2), "63": (7, 3, 3), "160": (10, 4, 4)}


def cubic_spacing(shape, length: float, width: float) -> float:
    """Spacing l for ``shape = (nx, ny, nz)``; ValueError naming the shape unless it is cubic."""
    nx, ny, nz = (int(n) for n in shape)
    if min(nx, ny, nz) < 2:
        raise ValueError(f"lattice = {nx}x{ny}x{nz}: every direction needs at least 2 nodes")
    sx, sy, sz = length / (nx - 1), width / (ny - 1), width / (nz - 1)
    if not (np.isclose(sx, sy, rtol=1e-9) and np.isclose(sy, sz, rtol=1e-9)):
        ratio = length / width
        raise ValueError(
            f"lattice = {nx}x{ny}x{nz} is not cubic: spacings {sx*1e3:.4g}, {sy*1e3:.4g}, {sz*1e3:.4g} mm; "
            f"allowed: NY = NZ and (NX-1) = {ratio:g}·(NY-1), e.g. 4x2x2, 7x3x3, 10x4x4, 13x5x5"
        )
    return sx


@dataclass(frozen=True)
class Lattice:
    """Nodes of the design lattice.

    Attributes
    ----------
    shape : tuple of int
        (nx, ny, nz).
    spacing : float
        l [m].
    positions : ndarray, shape (N, 3)
        Rest positions [m]; particle ``i*ny*nz + j*nz + k`` sits at node (i, j, k).
    masses : ndarray, shape (N,)
        Particle masses [kg], all equal to ρ·V/N.
    length, width : float
        Size of the part [m].
    """

    shape: tuple
    spacing: float
    positions: np.ndarray
    masses: np.ndarray
    length: float
    width: float

    @property
    def n(self) -> int:
        return len(self.masses)

    def index(self, i: int, j: int, k: int) -> int:
        nx, ny, nz = self.shape
        return (i * ny + j) * nz + k

    def layer(self, i: int) -> np.ndarray:
        """Indices of the particles of cross-section layer i (x = i·l)."""
        nx, ny, nz = self.shape
        return np.arange(i * ny * nz, (i + 1) * ny * nz)


def build_lattice(shape, length: float = 0.030, width: float = 0.010, density: float = 2640.0) -> Lattice:
    """Build the nx×ny×nz lattice of the part (paper: 4×2×2, 7×3×3, 10×4×4 and finer)."""
    l = cubic_spacing(shape, length, width)
    nx, ny, nz = (int(n) for n in shape)
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    pos = np.stack([i.ravel() * l, j.ravel() * l - width / 2, k.ravel() * l - width / 2], axis=1)
    n = nx * ny * nz
    mass = density * length * width * width / n
    return Lattice((nx, ny, nz), l, pos, np.full(n, mass), length, width)


def pair_candidates(positions: np.ndarray, radius: float) -> np.ndarray:
    """All pairs (j, k), j < k, closer than ``radius``, as a sorted int64 array of shape (P, 2)."""
    pairs = cKDTree(positions).query_pairs(radius, output_type="ndarray").astype(np.int64)
    pairs.sort(axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order]
