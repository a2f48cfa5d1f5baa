"""Verlet neighbour table built with a cell list, and the rigorous rebuild criterion.

A pair (i, j) is tabled when r_ij < (1 + alpha) r0_ij with r0_ij = R_i + R_j.  A pair can
only interact (r_ij < r0_ij) after its separation has shrunk by at least alpha r0_ij, and the
separation of a pair changes by at most |d_i| + |d_j|, the displacements since the last build.
So the table stays complete while

    d_(1) + d_(2) < alpha r0_min        (two largest displacements; r0_min = 2 R_min)
 or d_i < alpha R_i for every particle   (tighter for polydisperse packings)

and it is rebuilt the first step both fail (the paper's "moved alpha/2 r0" rule is the
monodisperse form of the first test with d_(1) = d_(2)).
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
    (cells, max occupancy) table so each neighbour offset is one vectorised block.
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
    pi, pj = [], []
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
        pi.append(ci[mask])
        pj.append(cj[mask])
    i = np.concatenate(pi) if pi else np.zeros(0, np.int64)
    j = np.concatenate(pj) if pj else np.zeros(0, np.int64)
    if np.any(space.periodic & (count < 3)):  # two offsets can reach the same cell: drop repeats
        key = np.unique(i * n + j)
        i, j = key // n, key % n
    r = np.linalg.norm(space.displacement(x[i], x[j]), axis=1)
    keep = r < (1.0 + alpha) * (radius[i] + radius[j])
    i, j, r = i[keep], j[keep], r[keep]
    o = np.lexsort((j, i))
    return i[o], j[o], r[o]


class NeighbourTable:
    """The tabled pairs, their bond ids, and the displacement accumulated since the last build.

    Attributes: i, j (P,) int pair indices with i < j; r0 (P,) equilibrium separations;
    bond (P,) index of the bond joining the pair or -1; builds: number of builds so far;
    build_steps: the steps at which they happened."""

    def __init__(self, radius, alpha, space: Space, bond_pairs: np.ndarray):
        self.radius, self.alpha, self.space = radius, alpha, space
        n = len(radius)
        self._n = n
        self._bond_keys = bond_pairs[:, 0] * n + bond_pairs[:, 1]
        self._bond_order = np.argsort(self._bond_keys)
        self.builds = 0
        self.build_steps: list[int] = []

    def build(self, x, step: int) -> None:
        self.i, self.j, _ = build_pairs(x, self.radius, self.alpha, self.space)
        self.r0 = self.radius[self.i] + self.radius[self.j]
        self.bond = self._bond_ids(self.i * self._n + self.j)
        self.disp = np.zeros_like(x)
        self.builds += 1
        self.build_steps.append(step)

    def _bond_ids(self, keys):
        if len(self._bond_keys) == 0:
            return np.full(len(keys), -1, dtype=np.int64)
        sk = self._bond_keys[self._bond_order]
        pos = np.clip(np.searchsorted(sk, keys), 0, len(sk) - 1)
        return np.where(sk[pos] == keys, self._bond_order[pos], -1)

    def needs_rebuild(self) -> bool:
        """True when an untabled pair could now be in contact (see module docstring)."""
        return rebuild_required(self.disp, self.radius, self.alpha)


def rebuild_required(disp, radius, alpha) -> bool:
    """The rigorous criterion on displacements since the last build (module docstring)."""
    dist = np.sqrt(np.einsum("ij,ij->i", disp, disp))
    if len(dist) < 2:
        return False
    two = np.partition(dist, len(dist) - 2)[-2:]
    if two.sum() < alpha * 2.0 * radius.min():
        return False
    return not bool(np.all(dist < alpha * radius))
