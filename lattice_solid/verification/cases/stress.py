"""The pair (virial) stress tensor against the exact stress of homogeneously strained lattices."""
from __future__ import annotations

import math

import numpy as np

from lattice_solid import Box, fcc_lattice, triangular_lattice

from ..registry import check, WITH_LAMMPS
from ._common import case, require, simulation


def _strained(scene, stretch):
    """The periodic scene with positions and box scaled by ``stretch`` (per axis): a homogeneous strain."""
    stretch = np.asarray(stretch, float)
    box = Box(scene.box.lower * stretch, scene.box.upper * stretch, scene.box.periodic.copy())
    return scene.replace(position=scene.position * stretch, box=box, velocity=None).validate()


def tri_uniaxial(eps, k=1.0):
    """Exact stress of the triangular lattice (r0 = 1) stretched by (1, 1 + eps): horizontal bonds are
    unstrained, the 2 N inclined bonds have length l = sqrt(1/4 + 3/4 (1+eps)^2), tension k (l - 1) and
    direction (1/2, sqrt(3)/2 (1+eps)) / l; the area per particle is sqrt(3)/2 (1 + eps)."""
    l = math.sqrt(0.25 + 0.75 * (1 + eps) ** 2)
    t = k * (l - 1)
    area = math.sqrt(3) / 2 * (1 + eps)
    nx, ny = 0.5 / l, math.sqrt(3) / 2 * (1 + eps) / l
    return np.array([[2 * l * t * nx * nx, 0.0], [0.0, 2 * l * t * ny * ny]]) / area


def iso(dim, s, k=1.0):
    """Exact stress under the isotropic stretch s: every bond has length s, tension k (s - 1); the bond
    directions of one particle sum to sum n n^T = (z/2)/dim I over its z/2 bonds (z = 6 in 2D, 12 in 3D);
    volume per particle sqrt(3)/2 s^2 (2D) or a^3/4 s^3 = s^3/sqrt(2) (3D, a = sqrt(2))."""
    z = 6 if dim == 2 else 12
    vol = (math.sqrt(3) / 2 * s**2) if dim == 2 else (s**3 / math.sqrt(2))
    return np.eye(dim) * (z / 2) / dim * s * k * (s - 1) / vol


@case("virial_stress",
      backends=WITH_LAMMPS,
      title="Pair stress tensor equals the exact stress of homogeneously strained periodic lattices",
      quantity="max over the cases of |sigma(engine.stress()) - sigma_exact|_max / |sigma_exact|_max: periodic "
               "12x12 triangular lattice stretched 1 % along y, compressed isotropically 1 %, and a periodic "
               "3x3x3 FCC block stretched isotropically 0.5 %; and sigma_yy / eps -> C11, sigma_xx / eps -> C12",
      expected="0 (exact); small-strain limits C11 = 3 sqrt(3) k / 4, C12 = lambda = sqrt(3) k / 4",
      source="virial stress sigma = (1/V) sum_bonds r t n n^T (tension positive, engine.stress docstring), "
             "evaluated by hand for the homogeneous lattice: every bond of a direction has the same length and "
             "tension; lambda = mu = sqrt(3) k / 4 for nearest-neighbour springs on a triangular lattice",
      tolerance="1e-10 relative: the same sums, only rounding (~1e-14 for ~400 terms) differs; a wrong sign "
                "convention, volume or factor 2 in the pair sum is O(1). Sub-checks: sigma_yy/eps and "
                "sigma_xx/eps of the 1 % stretch equal C11 and C12 within their finite-strain corrections, "
                "which are computed from the exact expressions (0.37 eps and 1.6 eps relative) plus 1e-9.")
def virial_stress(backend: str):
    eps = 0.01
    tri = triangular_lattice(12, 12, periodic=(True, True))
    runs = {
        "triangular, uniaxial +1 %": (_strained(tri, [1.0, 1 + eps]), tri_uniaxial(eps)),
        "triangular, isotropic -1 %": (_strained(tri, [0.99, 0.99]), iso(2, 0.99)),
        "fcc, isotropic +0.5 %": (_strained(fcc_lattice(3, 3, 3, periodic=(True, True, True)), [1.005] * 3), iso(3, 1.005)),
    }
    errs, measured = {}, {}
    for label, (scene, exact) in runs.items():
        sig = simulation(scene).engine.stress()
        measured[label] = sig
        errs[label] = float(np.abs(sig - exact).max() / np.abs(exact).max())
    worst = max(errs.values())
    out = check(worst, 0.0, abs=1e-10)
    out.expected = "0 (exact)"
    sig = measured["triangular, uniaxial +1 %"]
    c11, c12 = 3 * math.sqrt(3) / 4, math.sqrt(3) / 4
    ex = tri_uniaxial(eps)
    corr11, corr12 = abs(ex[1, 1] / (c11 * eps) - 1), abs(ex[0, 0] / (c12 * eps) - 1)
    out.details.update({f"relative error ({k})": v for k, v in errs.items()})
    out.details.update(sigma_uniaxial=sig.tolist(), C11_over_eps=sig[1, 1] / eps, C12_over_eps=sig[0, 0] / eps)
    return require(out, [
        ("sigma_yy / eps vs C11", sig[1, 1] / eps, f"{c11:.5f} within {corr11:.2g} (finite strain) + 1e-9",
         abs(sig[1, 1] / (eps * c11) - 1) <= corr11 + 1e-9),
        ("sigma_xx / eps vs C12", sig[0, 0] / eps, f"{c12:.5f} within {corr12:.2g} (finite strain) + 1e-9",
         abs(sig[0, 0] / (eps * c12) - 1) <= corr12 + 1e-9),
        ("sigma_xy (uniaxial)", float(abs(sig[0, 1])), "<= 1e-12 |sigma_yy|", abs(sig[0, 1]) <= 1e-12 * abs(sig[1, 1])),
    ])
