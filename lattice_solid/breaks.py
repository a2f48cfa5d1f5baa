"""The broken-bond table of an H5MD file: one row per broken bond, appended as bonds break.

Layout (``H5MDWriter`` makes it beside ``connectivity/bonds`` when the scene has bonds)::

    connectivity/broken_bonds/
        step       (K,)   int64    the step the bond broke at
        bond       (K,)   int64    its row in connectivity/bonds
        particles  (K, 2) int64    its two particles i, j
        position   (K, d) float64  where it broke: the midpoint x_i + (x_j - x_i) / 2 of the pair
                                   (minimum image) at that step, wrapped into the box (lengths r0)

The rows are ordered by step, then bond.  A frame at step s appends the bonds that broke after
the previous frame's step and at or before s, so the table always holds exactly the bonds broken
up to the last frame: its length is the ``bonds_broken`` observable of that frame.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

GROUP = "broken_bonds"
COLUMNS = ("step", "bond", "particles", "position")


class BrokenBonds(NamedTuple):
    """The table as read: step (K,), bond (K,), particles (K, 2), position (K, d)."""

    step: np.ndarray
    bond: np.ndarray
    particles: np.ndarray
    position: np.ndarray


def create(conn, dim: int):
    """The empty table in the connectivity group ``conn``."""
    g = conn.create_group(GROUP)
    for name, tail, dtype in (("step", (), np.int64), ("bond", (), np.int64), ("particles", (2,), np.int64),
                              ("position", (dim,), np.float64)):
        g.create_dataset(name, shape=(0,) + tail, maxshape=(None,) + tail, dtype=dtype, chunks=(1024,) + tail)
    g.attrs["description"] = "bonds in the order they broke: step, bond row, particles i j, midpoint of the pair"
    return g


def rows(g) -> int:
    """Rows in the table (the shortest column: a killed write may have extended only some)."""
    return min(int(g[c].shape[0]) for c in COLUMNS)


def append(g, bonds: np.ndarray, broken_at: np.ndarray, position: np.ndarray, after: int) -> int:
    """Append the bonds with ``after < broken_at`` (every one broken so far that the table lacks),
    ordered by step then bond; returns the rows the table has then."""
    new = np.flatnonzero(broken_at > after)
    new = new[np.lexsort((new, broken_at[new]))]
    n, k = rows(g), len(new)
    if k:
        for name, val in (("step", broken_at[new]), ("bond", new), ("particles", bonds[new]),
                          ("position", position[new])):
            d = g[name]
            d.resize(n + k, axis=0)
            d[n:] = val
    return n + k


def cut(g, step: int) -> None:
    """Keep the rows of bonds broken at or before ``step`` (a restart from its checkpoint), every
    column cut to the same length."""
    n = rows(g)
    steps = g["step"][:n]
    keep = int(np.searchsorted(steps, step, side="right"))
    for c in COLUMNS:
        if g[c].shape[0] != keep:
            g[c].resize(keep, axis=0)


def read(g) -> BrokenBonds:
    n = rows(g)
    return BrokenBonds(*(g[c][:n] for c in COLUMNS))
