"""The Verlet neighbour list on a cell list: build, validity check and the refresh of a compiled loop.

Every pair closer than ``cutoff + skin`` at the positions of the last build, int64 (P, 2),
j < k, sorted; rebuilt when a particle moved more than ``skin/2`` since that build
(:func:`refresh_neighbours`, :meth:`~macromol.backends.kernels.CompiledModel.update_neighbours`).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .arrays import KERNEL
from .forces import fill_positions

__all__ = ['neighbour_status', 'build_neighbours', 'refresh_neighbours']


# =============================================================================================
# Verlet neighbour list on a cell list
# =============================================================================================
@njit(**KERNEL)
def neighbour_status(q, theta_R, m, pos_build, limit2):
    """0: list valid; 1: some particle moved more than √limit2 since the build (rebuild);
    2: a non-finite position (no list can be built). Fills ``m.state[:, 0:3]`` as a side effect."""
    fill_positions(q, theta_R, m)
    pos = m.state
    status = 0
    for i in range(pos.shape[0]):
        dx = pos[i, 0] - pos_build[i, 0]
        dy = pos[i, 1] - pos_build[i, 1]
        dz = pos[i, 2] - pos_build[i, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if not d2 <= limit2:
            if not (math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1]) and math.isfinite(pos[i, 2])):
                return 2
            status = 1
    return status


@njit(**KERNEL)
def build_neighbours(pos, radius):
    """All pairs (j, k), j < k, with ``|r_j - r_k| ≤ radius``: int64 (P, 2) sorted by (j, k).

    ``pos`` is (N, ≥3): columns 0-2 are the positions (``m.state`` can be passed directly).

    Cell list with cells of side ≥ radius (27-cell stencil, scanned as 9 contiguous z rows
    of a cell-ordered copy of the positions), O(N) for bounded density; the grid is
    coarsened if the particles spread out, so the cell count stays O(N). Raises ValueError
    on a non-finite position.
    """
    n = pos.shape[0]
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    lo = np.empty(3)
    hi = np.empty(3)
    for a in range(3):
        lo[a] = pos[0, a]
        hi[a] = pos[0, a]
    for i in range(n):
        for a in range(3):
            x = pos[i, a]
            if not math.isfinite(x):
                raise ValueError("non-finite particle position: no neighbour list")
            if x < lo[a]:
                lo[a] = x
            if x > hi[a]:
                hi[a] = x
    cell = radius if radius > 0.0 else 1.0
    max_cells = 2 * n + 64
    nc = np.empty(3, dtype=np.int64)
    while True:  # in floating point first: a runaway particle must not overflow the ints
        total_f = 1.0
        for a in range(3):
            total_f *= math.floor((hi[a] - lo[a]) / cell) + 1.0
        if total_f <= max_cells:
            break
        cell *= 2.0
    total = 1
    for a in range(3):
        nc[a] = int((hi[a] - lo[a]) / cell) + 1
        total *= nc[a]
    inv = 1.0 / cell
    # counting sort of the particles by cell (stable: ascending index within a cell)
    ci = np.empty((n, 3), dtype=np.int64)
    cid = np.empty(n, dtype=np.int64)
    start = np.zeros(total + 1, dtype=np.int64)
    for i in range(n):
        for a in range(3):
            c = int((pos[i, a] - lo[a]) * inv)
            if c >= nc[a]:
                c = nc[a] - 1
            ci[i, a] = c
        cid[i] = (ci[i, 0] * nc[1] + ci[i, 1]) * nc[2] + ci[i, 2]
        start[cid[i] + 1] += 1
    for c in range(total):
        start[c + 1] += start[c]
    order = np.empty(n, dtype=np.int64)
    fill = start[:-1].copy()
    for i in range(n):
        order[fill[cid[i]]] = i
        fill[cid[i]] += 1
    # positions in cell order: the candidates of a cell row are read contiguously
    ps = np.empty((n, 3))
    for idx in range(n):
        i = order[idx]
        ps[idx, 0] = pos[i, 0]
        ps[idx, 1] = pos[i, 1]
        ps[idx, 2] = pos[i, 2]
    r2max = radius * radius
    cap = 16 * n + 64
    out = np.empty((cap, 2), dtype=np.int64)
    npairs = 0
    for j in range(n):  # in index order: the output comes grouped by j
        first = npairs
        cx = ci[j, 0]
        cy = ci[j, 1]
        cz = ci[j, 2]
        pjx = pos[j, 0]
        pjy = pos[j, 1]
        pjz = pos[j, 2]
        z0 = max(cz - 1, 0)
        z1 = min(cz + 1, nc[2] - 1)
        for ax in range(max(cx - 1, 0), min(cx + 2, nc[0])):
            for ay in range(max(cy - 1, 0), min(cy + 2, nc[1])):
                # the (up to) three cells of a z row are consecutive in the cell order
                row = (ax * nc[1] + ay) * nc[2]
                lo_i = start[row + z0]
                hi_i = start[row + z1 + 1]
                if npairs + (hi_i - lo_i) > cap:  # grow (amortised doubling; builds are rare)
                    cap = 2 * cap + (hi_i - lo_i)
                    bigger = np.empty((cap, 2), dtype=np.int64)
                    bigger[:npairs] = out[:npairs]
                    out = bigger
                for idx in range(lo_i, hi_i):
                    k = order[idx]
                    dx = pjx - ps[idx, 0]
                    dy = pjy - ps[idx, 1]
                    dz = pjz - ps[idx, 2]
                    out[npairs, 0] = j
                    out[npairs, 1] = k
                    # branch-free accept (the test is unpredictable: ~15 % of candidates pass)
                    npairs += 1 if (k > j and dx * dx + dy * dy + dz * dz <= r2max) else 0
        # insertion sort of this j's partners (nearly sorted already: cells follow x)
        for a in range(first + 1, npairs):
            key = out[a, 1]
            b = a - 1
            while b >= first and out[b, 1] > key:
                out[b + 1, 1] = out[b, 1]
                b -= 1
            out[b + 1, 1] = key
    return out[:npairs].copy()


@njit(**KERNEL)
def refresh_neighbours(q, theta_R, m, pairs, pos_build):
    """Verlet check for compiled time loops: ``(pairs, status)``.

    status 0: ``pairs`` still valid; 1: rebuilt (new array returned, ``pos_build`` updated
    in place); 2: non-finite positions, list left as is (the force will not be finite).
    """
    half = 0.5 * m.skin
    status = neighbour_status(q, theta_R, m, pos_build, half * half)
    if status == 1:
        pairs = build_neighbours(m.state, m.cutoff + m.skin)
        pos_build[:, :] = m.state[:, 0:3]
    return pairs, status
