"""Pair search: every pair i < j closer than (1 + alpha)(R_i + R_j), by a cell list in O(N)
(``build_pairs``) and by the O(N^2) definition (``brute_force_pairs``, its oracle).

The scene's validation, the builders, the reference's Verlet table (reference/neighbours.py) and
the peer adapters all find pairs here; the native core has its own cell list (native/src/neighbours.c).
"""
from __future__ import annotations

import itertools

import numpy as np

from .space import Space


def brute_force_pairs(x, radius, alpha, space: Space):
    """All pairs i < j with r_ij < (1 + alpha)(R_i + R_j), by the O(N^2) definition (test oracle)."""
    i, j = np.triu_indices(len(x), k=1)
    r = np.linalg.norm(space.displacement(x[i], x[j]), axis=1)
    keep = r < (1.0 + alpha) * (radius[i] + radius[j])
    return i[keep], j[keep], r[keep]


def _grid(x, cutoff, space: Space):
    """Cell origin, cell size and cell count per axis; cells are at least `cutoff` wide."""
    d = x.shape[1]
    lo, size, count = np.empty(d), np.empty(d), np.empty(d, dtype=np.int64)
    for a in range(d):
        if space.periodic[a]:
            lo[a] = space.lower[a]
            count[a] = max(1, int(space.lengths[a] // cutoff))
            size[a] = space.lengths[a] / count[a]
        else:
            lo[a] = x[:, a].min()
            span = x[:, a].max() - lo[a]
            count[a] = int(span // cutoff) + 1
            size[a] = cutoff
    # A sparse cloud would make most cells empty: coarsen until cells are not wildly more than particles.
    while np.prod(count) > max(8 * len(x), 64):
        for a in range(d):
            if count[a] > 1:
                if space.periodic[a]:
                    count[a] = max(1, count[a] // 2)
                    size[a] = space.lengths[a] / count[a]
                else:
                    size[a] *= 2.0
                    count[a] = int((x[:, a].max() - lo[a]) // size[a]) + 1
    return lo, size, count


def build_pairs(x, radius, alpha, space: Space):
    """Pairs i < j with r_ij < (1 + alpha)(R_i + R_j), found in O(N) with a cell list.

    Particles are binned into cells at least as wide as the largest cutoff, so every pair lies
    in the same or an adjacent cell (3^d cells).  Cell contents are padded into a dense
    (cells, max occupancy) table so each neighbour offset is one vectorised block, whose pairs are
    cut to those within the cutoff before the next block is made (the memory held is that of the
    pairs kept and of one block's candidates, not of every candidate at once).
    Returns (i, j, r), sorted by (i, j)."""
    n, d = x.shape
    cutoff = (1.0 + alpha) * 2.0 * float(radius.max())
    lo, size, count = _grid(x, cutoff, space)
    coords = np.clip(((x - lo) // size).astype(np.int64), 0, count - 1)
    cell = np.ravel_multi_index(coords.T, count)
    order = np.argsort(cell, kind="stable")
    occupancy = np.bincount(cell, minlength=int(np.prod(count)))
    start = np.concatenate(([0], np.cumsum(occupancy)[:-1]))
    sorted_cell = cell[order]
    table = np.full((len(occupancy), int(occupancy.max())), -1, dtype=np.int64)
    table[sorted_cell, np.arange(n) - start[sorted_cell]] = order

    occupied = np.flatnonzero(occupancy)
    occ_coords = np.stack(np.unravel_index(occupied, count), axis=1)
    pi, pj, pr = [], [], []
    for offset in itertools.product((-1, 0, 1), repeat=d):
        nc = occ_coords + np.array(offset)
        valid = np.ones(len(nc), bool)
        for a in range(d):
            if space.periodic[a]:
                nc[:, a] %= count[a]
            else:
                valid &= (nc[:, a] >= 0) & (nc[:, a] < count[a])
        if not valid.any():
            continue
        a_cells = table[occupied[valid]]
        b_cells = table[np.ravel_multi_index(nc[valid].T, count)]
        ci = np.broadcast_to(a_cells[:, :, None], (len(a_cells), a_cells.shape[1], b_cells.shape[1]))
        cj = np.broadcast_to(b_cells[:, None, :], ci.shape)
        mask = (ci >= 0) & (cj >= 0) & (ci < cj)
        bi, bj = ci[mask], cj[mask]
        br = np.linalg.norm(space.displacement(x[bi], x[bj]), axis=1)
        keep = br < (1.0 + alpha) * (radius[bi] + radius[bj])
        pi.append(bi[keep])
        pj.append(bj[keep])
        pr.append(br[keep])
    i = np.concatenate(pi) if pi else np.zeros(0, np.int64)
    j = np.concatenate(pj) if pj else np.zeros(0, np.int64)
    r = np.concatenate(pr) if pr else np.zeros(0)
    if np.any(space.periodic & (count < 3)):  # two offsets can reach the same cell: drop repeats
        _, first = np.unique(i * n + j, return_index=True)  # (r depends on the pair only)
        i, j, r = i[first], j[first], r[first]
    o = np.lexsort((j, i))
    return i[o], j[o], r[o]
