"""The scenes the benchmark suites (and the tests that reuse them) are measured on.

``SCENES`` maps a key to ``(build(n) -> Scene, description)``: the three scenes of the
throughput suite, which the parallel suite measures too, with the implicit-friction assembly
(``granular2d_implicit``) beside them in ``PARALLEL_SCENES``.  The skip, stability and
work-precision suites build their own scenes on :func:`granular2d` or from scratch.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from lattice_solid import Params, Scene, fcc_lattice, triangular_lattice

IMPLICIT_BLOCK = 8.0  # edge (r0 units) of the implicit friction solve's subdomains in granular2d_implicit


def lattice2d(n: int):
    """2D bonded triangular lattice of about n particles (an even side), periodic, random velocities
    0.01, break_strain 0.1 (no bond breaks in the benchmarks' runs), dt 0.05."""
    side = max(2, int(round(np.sqrt(n))))
    side += side % 2
    return triangular_lattice(side, side, periodic=(True, True), random_velocity=0.01, seed=1,
                              params=Params(break_strain=0.1, dt=0.05))


def granular2d(n: int, friction: str = "spring"):
    """Dense polydisperse frictional assembly: triangular sites, radii 0.42..0.5, random
    velocities, periodic in x and y, restitution 0.5, spring friction mu_s 0.6, mu_d 0.5."""
    side = max(4, int(round(np.sqrt(n))))
    side += side % 2
    base = triangular_lattice(side, side, periodic=(True, True))
    rng = np.random.default_rng(3)
    r = rng.uniform(0.42, 0.5, base.n)
    p = Params(k_contact=1.0, restitution=0.5, friction=friction, mu_static=0.6, mu_dynamic=0.5, dt=0.05)
    v = rng.normal(0.0, 0.05, (base.n, 2))
    return Scene(dim=2, position=base.position, radius=r, mass=np.pi * r ** 2, velocity=v - v.mean(0),
                 params=p, box=base.box).validate()


def granular2d_implicit(n: int):
    """:func:`granular2d` with the implicit (Place-Mora) friction solve by overlapping subdomains:
    blocks of edge IMPLICIT_BLOCK, 2 layers of overlap."""
    scene = granular2d(n, friction="implicit")
    return scene.replace(params=dataclasses.replace(scene.params, friction_subdomains=IMPLICIT_BLOCK))


def fcc3d(n: int):
    """3D FCC bonded block of about n particles, periodic, random velocities 0.01, break_strain 0.1."""
    c = max(2, int(round((n / 4) ** (1 / 3))))
    return fcc_lattice(c, c, c, periodic=(True, True, True), random_velocity=0.01, seed=1,
                       params=Params(break_strain=0.1, dt=0.05))


SCENES = {"lattice2d_bonded": (lattice2d, "2D bonded triangular lattice, periodic, break_strain 0.1"),
          "granular2d_spring": (granular2d, "2D dense polydisperse granular assembly, spring friction, periodic"),
          "fcc3d_bonded": (fcc3d, "3D FCC bonded block, periodic, break_strain 0.1")}

PARALLEL_SCENES = {**SCENES, "granular2d_implicit": (
    granular2d_implicit, f"2D dense polydisperse granular assembly, implicit friction by overlapping subdomains "
                         f"(edge {IMPLICIT_BLOCK:g} r0, 2 layers), periodic")}
