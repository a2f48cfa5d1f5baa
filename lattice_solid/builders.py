"""Scene builders: the 2D triangular lattice, the 3D face-centred cubic lattice, faults and plates.

Particles have radius R (default 0.5, so r0 = 1) and mass m (default 1); every pair of nearest
neighbours (separation 2R) is bonded: 6 bonds per interior particle in 2D, 12 in 3D.
"""
from __future__ import annotations

import inspect

import numpy as np

from .errors import SceneError
from .scene import Box, Params, Plate, Scene


def _bond_nearest(x, radius, box_space):
    from .reference.neighbours import build_pairs
    i, j, r = build_pairs(x, radius, 1e-3, box_space)
    near = np.abs(r - (radius[i] + radius[j])) < 1e-6 * (radius[i] + radius[j])
    return np.stack([i[near], j[near]], axis=1)


def _finish(dim, x, radius, mass, lengths, periodic, params, plate_rows, fault, random_velocity, seed):
    from .reference.space import Space
    n = len(x)
    radius_arr = np.full(n, float(radius))
    periodic = np.array(periodic, bool)
    box = Box(np.zeros(dim), np.array(lengths, float), periodic) if periodic.any() else None
    space = Space(np.zeros(dim), np.array(lengths, float), periodic)
    scene = Scene(dim=dim, position=x, radius=radius_arr, mass=np.full(n, float(mass)),
                  bonds=_bond_nearest(x, radius_arr, space), params=params or Params(), box=box)
    if random_velocity > 0:
        rng = np.random.default_rng(seed)
        v = rng.normal(0.0, random_velocity, size=x.shape)
        scene.velocity = v - v.mean(axis=0)  # zero total momentum (equal masses)
    up = dim - 1
    if fault:
        mid = 0.5 * (x[:, up].min() + x[:, up].max())
        normal = np.zeros(dim)
        normal[up] = 1.0
        point = np.zeros(dim)
        point[up] = mid
        scene = cut_bonds(scene, point, normal)
    if plate_rows:
        scene = mark_plates(scene, plate_rows, axis=up)
    return scene.validate()


def triangular_lattice(nx: int, ny: int, radius: float = 0.5, mass: float = 1.0, periodic=(False, False),
                       params: Params | None = None, plate_rows: int = 0, fault: bool = False,
                       random_velocity: float = 0.0, seed: int = 0) -> Scene:
    """nx particles per row, ny rows; rows 2R apart along x, sqrt(3) R apart along y, odd rows
    shifted by R.  ``periodic`` per axis (y periodic needs an even ny).  ``fault`` cuts the bonds
    crossing the horizontal mid-plane; ``plate_rows`` marks that many bottom and top rows as the
    plates "bottom" and "top" (held fixed until a scene drives them)."""
    if nx < 1 or ny < 1:
        raise SceneError("build.nx" if nx < 1 else "build.ny", nx if nx < 1 else ny, "must be >= 1")
    if periodic[1] and ny % 2:
        raise SceneError("build.ny", ny, "must be even for a lattice periodic along y")
    dx, dy = 2.0 * radius, np.sqrt(3.0) * radius
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny))
    x = np.stack([(ix + 0.5 * (iy % 2)) * dx + 0.5 * radius, iy * dy + 0.5 * radius], axis=-1).reshape(-1, 2)
    return _finish(2, x, radius, mass, (nx * dx, ny * dy), periodic, params, plate_rows, fault, random_velocity, seed)


def fcc_lattice(nx: int, ny: int, nz: int, radius: float = 0.5, mass: float = 1.0, periodic=(False, False, False),
                params: Params | None = None, plate_rows: int = 0, fault: bool = False,
                random_velocity: float = 0.0, seed: int = 0) -> Scene:
    """nx * ny * nz cubic cells of edge a = 2 sqrt(2) R, four particles each (12 neighbours at 2R).
    ``fault`` and ``plate_rows`` act along z, as ``triangular_lattice`` does along y."""
    if min(nx, ny, nz) < 1:
        raise SceneError("build.nx", (nx, ny, nz), "cell counts must be >= 1")
    a = 2.0 * np.sqrt(2.0) * radius
    basis = np.array([[0, 0, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [0.5, 0.5, 0]])
    cells = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 1, 3)
    x = ((cells + basis[None]) * a).reshape(-1, 3) + 0.25 * a
    return _finish(3, x, radius, mass, (nx * a, ny * a, nz * a), periodic, params, plate_rows, fault, random_velocity, seed)


def cut_bonds(scene: Scene, point, normal) -> Scene:
    """Remove the bonds crossing the plane through ``point`` with ``normal`` (a fault)."""
    from .reference.space import Space
    b = scene.bonds
    if len(b) == 0:
        return scene
    point, normal = np.asarray(point, float), np.asarray(normal, float)
    xi = scene.position[b[:, 0]]
    xj = xi + Space.of(scene).displacement(xi, scene.position[b[:, 1]])
    si, sj = (xi - point) @ normal, (xj - point) @ normal
    return scene.replace(bonds=b[np.sign(si) == np.sign(sj)])


def mark_plates(scene: Scene, rows: int, axis: int) -> Scene:
    """Make the ``rows`` lowest and highest layers along ``axis`` the plates "bottom" and "top"."""
    levels = np.unique(np.round(scene.position[:, axis], 9))
    if 2 * rows > len(levels):
        raise SceneError("build.plate_rows", rows, f"needs at least {2 * rows} layers, the lattice has {len(levels)}")
    h = np.round(scene.position[:, axis], 9)
    bottom = np.flatnonzero(h <= levels[rows - 1])
    top = np.flatnonzero(h >= levels[-rows])
    zero = np.zeros(scene.dim)
    plates = [Plate("bottom", bottom, ["velocity"] * scene.dim, zero.copy()),
              Plate("top", top, ["velocity"] * scene.dim, zero.copy())]
    return scene.replace(plates=plates)


BUILDERS = {"triangular_lattice": triangular_lattice, "fcc_lattice": fcc_lattice}


def build_from_table(table: dict, params_table: dict) -> Scene:
    """The [build] table of a TOML scene: ``kind`` names a builder, the other keys are its arguments."""
    if not isinstance(table, dict) or "kind" not in table:
        raise SceneError("build.kind", None, f"required: one of {', '.join(BUILDERS)}")
    kind = table["kind"]
    if kind not in BUILDERS:
        raise SceneError("build.kind", kind, f"must be one of {', '.join(BUILDERS)}")
    fn = BUILDERS[kind]
    allowed = set(inspect.signature(fn).parameters) - {"params"}
    args = {k: v for k, v in table.items() if k != "kind"}
    for k in args:
        if k not in allowed:
            raise SceneError(f"build.{k}", args[k], f"unknown argument of {kind} (allowed: {', '.join(sorted(allowed))})")
    try:
        return fn(params=Params(**params_table), **args)
    except TypeError as exc:
        raise SceneError(f"build ({kind})", args, str(exc)) from None
