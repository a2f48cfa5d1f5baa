"""Scene builders: coordination of the triangular and FCC lattices, and the fault cut."""
from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.spatial import cKDTree

from lattice_solid import fcc_lattice, triangular_lattice
from lattice_solid.geometry.space import Space

from ..registry import check, WITH_LAMMPS
from ._common import case, require


def _degrees(scene):
    return np.bincount(scene.bonds.ravel(), minlength=scene.n)


def _bond_lengths(scene):
    sp = Space.of(scene)
    b = scene.bonds
    return np.linalg.norm(sp.displacement(scene.position[b[:, 0]], scene.position[b[:, 1]]), axis=1)


def _lattice_vectors(dim, R):
    if dim == 2:
        return np.array([[2 * R * math.cos(k * math.pi / 3), 2 * R * math.sin(k * math.pi / 3)] for k in range(6)])
    a = 2 * math.sqrt(2) * R
    vecs = [np.array(v) * a / 2 for v in itertools.product((-1, 0, 1), repeat=3) if sorted(map(abs, v)) == [0, 1, 1]]
    return np.array(vecs)


def _interior(scene, R):
    """Particles all of whose nearest-neighbour lattice sites are occupied (KD-tree lookup, open boxes)."""
    tree = cKDTree(scene.position)
    vecs = _lattice_vectors(scene.dim, R)
    full = np.ones(scene.n, bool)
    for d in vecs:
        dist, _ = tree.query(scene.position + d)
        full &= dist < 1e-6 * R
    return full


def _oracle_nn_pairs(scene, R):
    """All pairs at separation 2R (to 1e-9), by brute force over all pairs (minimum image)."""
    sp = Space.of(scene)
    i, j = np.triu_indices(scene.n, 1)
    r = np.linalg.norm(sp.displacement(scene.position[i], scene.position[j]), axis=1)
    keep = np.abs(r - 2 * R) < 1e-9
    return set(zip(i[keep].tolist(), j[keep].tolist()))


@case("triangular_coordination",
      backends=WITH_LAMMPS,
      title="Triangular lattice builder: 6 bonds per interior particle, bond count and lengths",
      quantity="degree of every interior particle of an open 10x8 lattice (all 6 neighbour sites occupied); "
               "total bonds of open 10x8 and x,y-periodic 10x8 lattices",
      expected="6; open: 3 nx ny - 2 nx - 2 ny + 1 = 205 bonds and (nx - 2)(ny - 2) = 48 interior particles; "
               "periodic: 3 N = 240 bonds, every particle degree 6",
      source="close-packed 2D lattice: 6 nearest neighbours at 2R; counting, per row nx - 1 horizontal bonds and "
             "between adjacent rows 2 nx - 1 (2 nx when x is periodic)",
      tolerance="exact integer counts; bond lengths equal to 2R within 1e-12 (the builder's positions are "
                "products of exact spacings); the bond set must equal a brute-force search for pairs at 2R.")
def triangular_coordination(backend: str):
    nx, ny, R = 10, 8, 0.5
    s = triangular_lattice(nx, ny)
    deg = _degrees(s)
    inner = _interior(s, R)
    out = check(float(np.min(deg[inner])), 6.0, abs=0.0)
    sp = triangular_lattice(nx, ny, periodic=(True, True))
    dp = _degrees(sp)
    checks = [("max interior degree", int(deg[inner].max()), "6", deg[inner].max() == 6),
              ("interior particles", int(inner.sum()), f"{(nx - 2) * (ny - 2)}", inner.sum() == (nx - 2) * (ny - 2)),
              ("bonds (open)", len(s.bonds), f"{3 * nx * ny - 2 * nx - 2 * ny + 1}", len(s.bonds) == 3 * nx * ny - 2 * nx - 2 * ny + 1),
              ("bonds (periodic)", len(sp.bonds), f"{3 * sp.n}", len(sp.bonds) == 3 * sp.n),
              ("degree range (periodic)", (int(dp.min()), int(dp.max())), "(6, 6)", dp.min() == dp.max() == 6),
              ("max |bond length - 2R|", float(max(np.abs(_bond_lengths(s) - 2 * R).max(), np.abs(_bond_lengths(sp) - 2 * R).max())),
               "<= 1e-12", max(np.abs(_bond_lengths(s) - 2 * R).max(), np.abs(_bond_lengths(sp) - 2 * R).max()) <= 1e-12)]
    for name, sc in (("open", s), ("periodic", sp)):
        same = set(map(tuple, sc.bonds.tolist())) == _oracle_nn_pairs(sc, R)
        checks.append((f"bond set == brute-force pairs at 2R ({name})", same, "True", same))
    out.details.update(degree_histogram_open=np.bincount(deg).tolist())
    return require(out, checks)


@case("fcc_coordination",
      backends=WITH_LAMMPS,
      title="FCC lattice builder: 12 bonds per interior particle, bond count and lengths",
      quantity="degree of every interior particle of an open 3x3x3-cell FCC block (all 12 neighbour sites "
               "occupied); bonds of the fully periodic block",
      expected="12, for (2nx-2)(2ny-2)(2nz-2)/2 = 32 interior particles (sites of the a/2 grid with even "
               "coordinate sum strictly inside); periodic: 6 N = 648 bonds, every particle degree 12",
      source="face-centred cubic: 12 nearest neighbours at a / sqrt(2) = 2R (cell edge a = 2 sqrt(2) R)",
      tolerance="exact integer counts; bond lengths 2R within 1e-12; bond set equal to a brute-force search "
                "for pairs at 2R (open and periodic).")
def fcc_coordination(backend: str):
    R = 0.5
    s = fcc_lattice(3, 3, 3)
    deg = _degrees(s)
    inner = _interior(s, R)
    out = check(float(np.min(deg[inner])), 12.0, abs=0.0)
    sp = fcc_lattice(3, 3, 3, periodic=(True, True, True))
    dp = _degrees(sp)
    L = max(np.abs(_bond_lengths(s) - 2 * R).max(), np.abs(_bond_lengths(sp) - 2 * R).max())
    checks = [("max interior degree", int(deg[inner].max()), "12", deg[inner].max() == 12),
              ("interior particles", int(inner.sum()), "(2nx-2)(2ny-2)(2nz-2)/2 = 32", inner.sum() == 32),
              ("bonds (periodic)", len(sp.bonds), f"{6 * sp.n}", len(sp.bonds) == 6 * sp.n),
              ("degree range (periodic)", (int(dp.min()), int(dp.max())), "(12, 12)", dp.min() == dp.max() == 12),
              ("max |bond length - 2R|", float(L), "<= 1e-12", L <= 1e-12)]
    for name, sc in (("open", s), ("periodic", sp)):
        same = set(map(tuple, sc.bonds.tolist())) == _oracle_nn_pairs(sc, R)
        checks.append((f"bond set == brute-force pairs at 2R ({name})", same, "True", same))
    out.details.update(interior=int(inner.sum()), degree_histogram_open=np.bincount(deg).tolist())
    return require(out, checks)


def _crossing(scene, axis):
    """Bonds whose ends lie on opposite sides of the mid-plane along ``axis`` (minimum image)."""
    sp = Space.of(scene)
    b = scene.bonds
    mid = 0.5 * (scene.position[:, axis].min() + scene.position[:, axis].max())
    xi = scene.position[b[:, 0]]
    xj = xi + sp.displacement(xi, scene.position[b[:, 1]])
    return (xi[:, axis] - mid) * (xj[:, axis] - mid) < 0


@case("fault_cut",
      backends=WITH_LAMMPS,
      title="Fault: the cut removes exactly the bonds crossing the mid-plane",
      quantity="bonds removed by fault=True: triangular 10x8 periodic in x, and a 3x3x4-cell FCC block periodic "
               "in x and y (cut normal to z)",
      expected="2 nx = 20 (each particle of the row below the plane has 2 bonds up); FCC 4 per particle of a "
               "(001) layer x 2 nx ny particles = 8 nx ny = 72",
      source="lattice geometry; the removed set must equal the bonds whose end points lie on opposite sides of "
             "the plane, computed independently",
      tolerance="exact: integer counts and set equality (no other bond removed, none crossing left).")
def fault_cut(backend: str):
    nx, ny = 10, 8
    full = triangular_lattice(nx, ny, periodic=(True, False))
    cut = triangular_lattice(nx, ny, periodic=(True, False), fault=True)
    removed = len(full.bonds) - len(cut.bonds)
    out = check(float(removed), float(2 * nx), abs=0.0)
    checks = []
    for name, f, c, axis, expect in (("triangular", full, cut, 1, 2 * nx),
                                     ("fcc", fcc_lattice(3, 3, 4, periodic=(True, True, False)),
                                      fcc_lattice(3, 3, 4, periodic=(True, True, False), fault=True), 2, 8 * 3 * 3)):
        cross = _crossing(f, axis)
        keep = set(map(tuple, f.bonds[~cross].tolist()))
        got = set(map(tuple, c.bonds.tolist()))
        checks.append((f"removed ({name})", len(f.bonds) - len(c.bonds), str(expect), len(f.bonds) - len(c.bonds) == expect))
        checks.append((f"remaining == non-crossing bonds ({name})", got == keep, "True", got == keep))
    open_full = triangular_lattice(nx, ny)
    open_cut = triangular_lattice(nx, ny, fault=True)
    checks.append(("removed (triangular, open)", len(open_full.bonds) - len(open_cut.bonds), str(2 * nx - 1),
                   len(open_full.bonds) - len(open_cut.bonds) == 2 * nx - 1))
    return require(out, checks)
