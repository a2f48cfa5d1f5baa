"""Where a slip event happened, read off an H5MD run (``lsm events``; nothing is rerun).

The points of an event that starts at frame a (step s_a) and ends at frame b (step s_b):

- the midpoint of each bond that broke in s_a < step <= s_b (the file's broken-bond table,
  ``lattice_solid.breaks``);
- each particle whose frictional heat grew from frame a to frame b (the ``heat`` field, written
  with ``lsm run --fields ...,heat``): heat is made only at sliding contacts, so these are the
  particles of the contacts that slipped in the event, at their positions at frame b.

Its location is the centroid of those points, each counted once, along an open axis their mean
and along a periodic axis of length L their circular mean (L / 2 pi times the angle of the mean
of exp(2 pi i x / L)) in [0, L) (the box's own range for the builders' boxes, which start at 0;
another box's up to a multiple of L); NaN when the event has no point (a file without the table
and the heat field has none).
"""
from __future__ import annotations

import numpy as np


def centroid(points: np.ndarray, periodic: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The centroid (d,) of points (P, d): the mean along open axes, the circular mean along
    periodic ones (module docstring); NaN for no point."""
    points = np.asarray(points, float)
    d = points.shape[1]
    if len(points) == 0:
        return np.full(d, np.nan)
    out = points.mean(axis=0)
    for a in np.flatnonzero(periodic):
        L = float(lengths[a])
        phase = 2.0 * np.pi * points[:, a] / L
        c = L / (2.0 * np.pi) * np.arctan2(np.sin(phase).mean(), np.cos(phase).mean())
        out[a] = c % L
    return out


def event_points(data, a: int, b: int, steps: np.ndarray) -> np.ndarray:
    """The points (P, d) of the event from frame a to frame b (module docstring); ``steps`` are
    the frames' steps."""
    parts = []
    table = data.broken_bonds
    if table is not None and len(table.step):
        inside = (table.step > steps[a]) & (table.step <= steps[b])
        parts.append(np.asarray(table.position, float)[inside])
    group = next(iter(data.particles.values()), {})
    heat, pos = group.get("heat"), group.get("position")
    if heat is not None and pos is not None:
        frame = {int(s): k for k, s in enumerate(heat.step)}
        at = {int(s): k for k, s in enumerate(pos.step)}
        ka, kb = frame.get(int(steps[a])), frame.get(int(steps[b]))
        if ka is not None and kb is not None and int(steps[b]) in at:
            hot = np.asarray(heat.value[kb], float) > np.asarray(heat.value[ka], float)
            parts.append(np.asarray(pos.value[at[int(steps[b])]], float)[hot])
    if not parts:
        return np.zeros((0, data.box.dimension if data.box is not None else 2))
    return np.concatenate(parts)


def locate(data, a: int, b: int, steps: np.ndarray) -> tuple[np.ndarray, int]:
    """(location (d,), number of points) of the event from frame a to frame b."""
    pts = event_points(data, a, b, steps)
    box = data.box
    d = pts.shape[1]
    periodic = box.periodic if box is not None and len(box.periodic) == d else np.zeros(d, bool)
    lengths = np.asarray(box.edges, float).reshape(-1)[:d] if box is not None and box.edges is not None \
        else np.ones(d)
    return centroid(pts, periodic, lengths), len(pts)
