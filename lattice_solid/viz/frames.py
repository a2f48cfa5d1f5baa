"""A run's recorded frames as the pictures (``render``) and the exports (``export``) read them.

:func:`load_frames` reads an H5MD file written by :class:`lattice_solid.h5md.H5MDWriter` and
checks it holds what a picture needs (positions, radii); :meth:`Frames.field` gives the
per-particle scalar fields a picture is coloured by.  Units are the model's (scene.py): lengths
in r0, masses in m, stiffness in k, so time is in t0 = sqrt(m/k), speed in r0/t0, energy in
k r0^2, and stress in k r0^(2-d) (force per unit length in 2D: k; per unit area in 3D: k/r0).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import _short

# colour fields: name -> (what it is, unit)
COLOR_FIELDS = {
    "speed": ("speed |v|", "r0/t0"),
    "heat": ("frictional heat", "k r0^2"),
    "stress": ("per-particle stress", "k r0^(2-d)"),
    "displacement": ("displacement |x - x(frame 0)|", "r0"),
}
# per-particle stress elements looked for under particles/<group>/, in this order
STRESS_ELEMENTS = ("stress", "virial_stress", "virial")


class InputError(ValueError):
    """A command-line value breaks a rule.  ``str(err)`` is one line: ``field = value: rule``."""

    def __init__(self, field: str, value, rule: str):
        self.field, self.value, self.rule = field, value, rule
        super().__init__(f"{field} = {_short(value)}: {rule}")


@dataclass
class Frames:
    """The frames of one particle group.  T frames, N particles, B bonds, dimension d.

    step, time (T,); position (T, N, d) in r0; velocity (T, N, d) in r0/t0 or None; heat (T, N)
    in k r0^2 or None; stress (T, N) or (T, N, d, d) or None, from the element ``stress_element``;
    radius, mass (N,); bonds (B, 2); bonds_intact (T, B) bool (all True without the element);
    edges (d,) the box lengths in r0, periodic (d,) bool."""

    path: Path
    group: str
    step: np.ndarray
    time: np.ndarray
    position: np.ndarray
    velocity: np.ndarray | None
    heat: np.ndarray | None
    stress: np.ndarray | None
    stress_element: str | None
    radius: np.ndarray
    mass: np.ndarray | None
    bonds: np.ndarray
    bonds_intact: np.ndarray
    edges: np.ndarray | None
    periodic: np.ndarray

    @property
    def count(self) -> int:
        """T, the number of frames"""
        return len(self.step)

    @property
    def n(self) -> int:
        return self.position.shape[1]

    @property
    def dim(self) -> int:
        return self.position.shape[2]

    def check_frame(self, k, field: str = "--frame") -> int:
        """k as a frame index in 0..T-1, else InputError naming ``field``."""
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < self.count:
            raise InputError(field, k, f"must be a frame index in 0..{self.count - 1} ({self.path} holds "
                                       f"{self.count} frames, steps {self.step[0]}..{self.step[-1]})")
        return int(k)

    def check_field(self, name: str, field: str = "--color") -> str:
        """name as a colour field this file can give, else InputError naming ``field``."""
        if name not in COLOR_FIELDS:
            raise InputError(field, name, f"must be one of {', '.join(COLOR_FIELDS)}")
        if name == "speed" and self.velocity is None:
            raise InputError(field, name, f"{self.path} has no particles/{self.group}/velocity "
                                          "(lsm run --fields position,velocity writes it)")
        if name == "heat" and self.heat is None:
            raise InputError(field, name, f"{self.path} has no particles/{self.group}/heat "
                                          "(lsm run --fields position,velocity,heat writes it)")
        if name == "stress" and self.stress is None:
            raise InputError(field, name, f"{self.path} has no per-particle stress (no particles/{self.group}/"
                                          f"{' or '.join(STRESS_ELEMENTS)})")
        return name

    def displacement(self, k: int) -> np.ndarray:
        """(N, d) displacement from frame 0 in r0, minimum image along the periodic axes."""
        dx = self.position[k] - self.position[0]
        if self.edges is not None and self.periodic.any():
            e = np.where(self.periodic, self.edges, np.inf)
            dx = dx - np.where(self.periodic, np.round(dx / e) * self.edges, 0.0)
        return dx

    def field(self, name: str, k: int) -> np.ndarray:
        """(N,) the colour field ``name`` (COLOR_FIELDS) at frame k, in its unit."""
        self.check_field(name)
        if name == "speed":
            return np.linalg.norm(self.velocity[k], axis=1)
        if name == "heat":
            return np.asarray(self.heat[k], float)
        if name == "displacement":
            return np.linalg.norm(self.displacement(k), axis=1)
        return stress_scalar(self.stress[k])

    def label(self, name: str) -> str:
        what, unit = COLOR_FIELDS[name]
        if name == "stress" and self.stress is not None and self.stress.ndim == 4:
            what = "per-particle shear stress sqrt(J2)"
        if name == "stress":
            unit = "k" if self.dim == 2 else "k/r0"
        return f"{what} [{unit}]"

    def bond_segments(self, k: int):
        """(B, 2, d) the bonds' end points at frame k (the second end as the minimum image of
        the first's partner, so a bond across a periodic boundary is as short as it is)."""
        x = self.position[k]
        a = x[self.bonds[:, 0]]
        d = x[self.bonds[:, 1]] - a
        if self.edges is not None and self.periodic.any():
            d = d - np.where(self.periodic, np.round(d / np.where(self.periodic, self.edges, np.inf)) * self.edges, 0.0)
        return np.stack([a, a + d], axis=1)


def stress_scalar(s: np.ndarray) -> np.ndarray:
    """(N,) from a per-particle stress: a scalar as it is; a (d, d) tensor as sqrt(J2), the second
    invariant of its deviator (J2 = s'_ij s'_ij / 2)."""
    s = np.asarray(s, float)
    if s.ndim == 1:
        return s
    d = s.shape[-1]
    dev = s - np.trace(s, axis1=-2, axis2=-1)[:, None, None] * np.eye(d) / d
    return np.sqrt(0.5 * np.einsum("nij,nij->n", dev, dev))


def load_frames(path, group: str = "all", field: str = "RUN.h5") -> Frames:
    """Read ``path`` (an H5MD file) for pictures and exports.  InputError (naming ``field``) when
    the file is missing, is not HDF5, or has no positions or radii for ``group``."""
    import h5py

    from ..h5md import read_h5md

    p = Path(path)
    if not p.exists():
        raise InputError(field, str(path), "no such file")
    if p.is_dir():
        raise InputError(field, str(path), "is a directory, not an H5MD file")
    if not h5py.is_hdf5(p):
        raise InputError(field, str(path), "is not an HDF5 (H5MD) file")
    data = read_h5md(p)
    if group not in data.particles:
        groups = ", ".join(data.particles) or "none"
        raise InputError(field, str(path), f"has no particles/{group} group (groups: {groups})")
    series, static = data.particles[group], data.static[group]
    if "position" not in series or len(series["position"].step) == 0:
        raise InputError(field, str(path), f"has no frames of particles/{group}/position")
    pos = series["position"]
    steps = np.asarray(pos.step, np.int64)
    x = np.asarray(pos.value, float)
    if x.ndim != 3 or x.shape[2] not in (2, 3):
        raise InputError(field, str(path), f"particles/{group}/position has shape {x.shape}, not (T, N, 2 or 3)")
    n = x.shape[1]
    if "radius" not in static or np.shape(static["radius"]) != (n,):
        raise InputError(field, str(path), f"has no particles/{group}/radius of {n} values")

    def at_steps(name):
        s = series.get(name)
        if s is None or s.step is None:
            return None
        where = {int(v): i for i, v in enumerate(s.step)}
        if not all(int(v) in where for v in steps):
            return None  # an element that misses some of the frames is left out
        return np.asarray(s.value)[[where[int(v)] for v in steps]]

    stress_name = next((e for e in STRESS_ELEMENTS if e in series), None)
    b = data.bonds if data.bonds is not None else np.zeros((0, 2), np.int64)
    intact = np.ones((len(steps), len(b)), bool)
    if data.bonds_intact is not None and len(b):
        where = {int(v): i for i, v in enumerate(data.bonds_intact.step)}
        for t, v in enumerate(steps):
            if int(v) in where:
                intact[t] = data.bonds_intact.value[where[int(v)]]
    box = data.boxes.get(group)
    edges = None if box is None or box.edges is None else np.asarray(box.edges, float).reshape(-1)
    if edges is not None and edges.shape != (x.shape[2],):
        edges = None
    periodic = box.periodic if box is not None and len(box.boundary) == x.shape[2] else np.zeros(x.shape[2], bool)
    return Frames(path=p, group=group, step=steps, time=np.asarray(pos.time, float), position=x,
                  velocity=at_steps("velocity"), heat=at_steps("heat"),
                  stress=at_steps(stress_name) if stress_name else None,
                  stress_element=stress_name, radius=np.asarray(static["radius"], float),
                  mass=np.asarray(static["mass"], float) if "mass" in static else None,
                  bonds=np.asarray(b, np.int64), bonds_intact=intact, edges=edges,
                  periodic=np.asarray(periodic, bool))


def parse_frames(text: str, count: int, field: str = "--frames") -> list[int]:
    """``A:B[:S]`` (Python's slice of the frame indices 0..count-1; a bare ``K`` is one frame;
    ``all`` or None every frame) as a non-empty list of indices, else InputError."""
    if text is None or text == "all":
        return list(range(count))
    try:
        parts = [int(p) if p.strip() else None for p in text.split(":")]
    except ValueError:
        raise InputError(field, text, "must be A:B[:S] (frame indices, a slice) or a frame index or all") from None
    if len(parts) == 1:
        k = parts[0]
        if k is None or not 0 <= k < count:
            raise InputError(field, text, f"must be a frame index in 0..{count - 1}")
        return [k]
    if len(parts) > 3 or (len(parts) == 3 and parts[2] is not None and parts[2] <= 0):
        raise InputError(field, text, "must be A:B[:S] with a step S >= 1")
    for v in parts[:2]:
        if v is not None and not 0 <= v <= count:
            raise InputError(field, text, f"bounds must be in 0..{count} (the file holds {count} frames)")
    picked = list(range(count))[slice(*parts)]
    if not picked:
        raise InputError(field, text, "selects no frame")
    return picked
