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

import numpy as np

from lattice_solid.geometry.pairs import build_pairs
from lattice_solid.geometry.space import Space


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
