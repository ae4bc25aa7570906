"""Memory a model and a back end will need, estimated from the lattice before anything is built.

Contract: :func:`estimate_memory` returns bytes (and the figures they come from) for a
scene's lattice: the particles, the pair candidates within the cutoff plus skin, the rest
matrices of the stability limit, and the back end's state (an implicit back end's sparse
LU factor, banded along the bar). :func:`check_memory` refuses, with one line naming the
lattice, the estimate and the memory available, a case that would not fit; the environment
variable :data:`ALLOW_LARGE_ENV` = 1 lets it through (issue 21: ``show --lattice
301x101x101`` ended in a ``MemoryError`` traceback after 36 s).

The coefficients are measured peak resident memory on this code (numpy 2, scipy SuperLU,
see docs/outputs.md), rounded up: the estimate is meant to refuse what cannot run, not to
predict the last megabyte.
"""
from __future__ import annotations

import math
import os

from .units import SceneError

__all__ = ["ALLOW_LARGE_ENV", "MATRIX_FREE_ABOVE", "STABILITY_BOUND_ABOVE", "estimate_memory", "available_memory", "check_memory"]

#: set to 1 to run a case whose estimate exceeds the available memory
ALLOW_LARGE_ENV = "MACROMOL_ALLOW_LARGE"

#: bytes per particle of the model and the figures ``show`` computes (positions, masses,
#: the KD-tree and its pair query, the sparse rest matrices K and C and the ARPACK vectors
#: of the stability limit): measured 57 kB per particle on 61x21x21 (1.5 GB peak) ...
_PER_PARTICLE = 64_000
#: above this many particles Model.critical_time_step applies the rest matrices matrix-free:
#: assembled they would take ~57 kB per particle (2.9 GB here)
MATRIX_FREE_ABOVE = 50_000
#: above this many particles Model.critical_time_step takes the Gershgorin bound instead of
#: Lanczos (621 products and 94 s of CPU on 105 633 particles, more products as the spectrum's
#: top crowds; the bound: one pass over the pairs, a step 0.94–0.99× the eigenvalue's)
STABILITY_BOUND_ABOVE = 200_000
#: ... and above MATRIX_FREE_ABOVE particles, where the limit's Lanczos applies
#: the rest matrices matrix-free (Model.rest_operators): 6.3 kB per particle on 97x33x33
#: (662 MB peak, interpreter included)
_PER_PARTICLE_MATRIX_FREE = 8_000
#: bytes per pair candidate kept by a back end (compiled neighbour list, pair state)
_PER_PAIR = 200
#: implicit back ends factor a sparse matrix whose fill lies in a band of the bar's
#: cross-section: bytes per (DOF × band) entry of L + U, with SuperLU's working storage
_PER_FILL = 24.0
#: back ends that factor an iteration matrix (dense below ~300 DOF, where it is small anyway)
_IMPLICIT = {"numba-hht": 1.0, "scipy-radau": 3.0, "scipy-bdf": 1.0, "scipy-lsoda": 1.0}


def _neighbours_per_particle(reach: float) -> int:
    """Lattice points within ``reach`` spacings of a node, the node excluded."""
    r = int(math.floor(reach))
    return sum(1 for i in range(-r, r + 1) for j in range(-r, r + 1) for k in range(-r, r + 1)
               if 0 < i * i + j * j + k * k <= reach * reach + 1e-9)


def estimate_memory(scene, backend: str | None = None) -> dict:
    """Estimated peak memory of building ``scene``'s model and running it with ``backend``.

    Parameters
    ----------
    scene : macromol.core.scene.Scene
    backend : str, optional
        Registered back-end name; None: the model alone (``macromol show``).

    Returns
    -------
    dict
        ``bytes`` (the estimate), ``particles``, ``pairs`` (pair candidates), ``dof`` and
        ``fill`` (entries of the LU factor; 0 for back ends that factor nothing).
    """
    nx, ny, nz = scene.lattice
    n = nx * ny * nz
    reach = scene.material.interaction_range * (1.0 + scene.numerics.pair_skin)
    pairs = n * _neighbours_per_particle(reach) // 2
    dof = 3 * n
    fill = 0
    total = (_PER_PARTICLE_MATRIX_FREE if n > MATRIX_FREE_ABOVE else _PER_PARTICLE) * n
    if backend is not None:
        total += _PER_PAIR * pairs
        if backend in _IMPLICIT:
            band = 3 * ny * nz * int(math.ceil(reach))  # DOF coupled across one interaction range of layers
            fill = dof * min(band, dof)
            total += _IMPLICIT[backend] * _PER_FILL * fill
    return {"bytes": float(total), "particles": n, "pairs": pairs, "dof": dof, "fill": fill}


def available_memory() -> float | None:
    """Bytes of memory available to a new allocation (psutil, else /proc/meminfo), or None."""
    try:
        import psutil

        return float(psutil.virtual_memory().available)
    except Exception:  # psutil absent or unsupported here
        pass
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB" if b >= 2**30 else f"{b / 2**20:.3g} MiB"


def check_memory(scene, backend: str | None = None) -> dict:
    """Refuse a lattice whose estimated memory exceeds what is available.

    Parameters
    ----------
    scene : macromol.core.scene.Scene
    backend : str, optional
        Back end that will run it (None: the model alone).

    Returns
    -------
    dict
        :func:`estimate_memory`, with ``available`` (bytes or None).

    Raises
    ------
    SceneError
        One line: the lattice, the estimate, the memory available and the override.
    """
    est = estimate_memory(scene, backend)
    avail = available_memory()
    est["available"] = avail
    if avail is None or est["bytes"] <= avail or os.environ.get(ALLOW_LARGE_ENV, "") not in ("", "0"):
        return est
    shape = "x".join(map(str, scene.lattice))
    what = f" and the {backend} back end" if backend else ""
    fill = f", an LU factor of {est['fill']:.3g} entries" if est["fill"] else ""
    raise SceneError(f"lattice.size = {shape} needs an estimated {_gib(est['bytes'])} for the model{what} "
                     f"({est['particles']:.3g} particles, {est['pairs']:.3g} pair candidates{fill}) but "
                     f"{_gib(avail)} of memory is available; allowed: a smaller lattice, or set {ALLOW_LARGE_ENV}=1 "
                     f"to try anyway")
