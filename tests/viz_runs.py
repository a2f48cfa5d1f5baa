"""Small runs written to H5MD for the picture and export tests (tests/test_render.py,
tests/test_export.py): a 10 x 10 triangular lattice whose particle FAST starts at speed 0.58
while the others rest, so frame 0 has one fast particle and later frames broken bonds; and a
3 x 3 x 3 FCC block (108 particles) with a random thermal velocity."""
from __future__ import annotations

import numpy as np
import pytest

from lattice_solid import H5MDWriter, Params, Simulation, fcc_lattice, triangular_lattice

FAST = 55
FAST_VELOCITY = (0.5, 0.3)


def lattice_2d():
    scene = triangular_lattice(10, 10, params=Params(break_strain=0.02, dt=0.05), plate_rows=1)
    v = np.zeros((scene.n, 2))
    v[FAST] = FAST_VELOCITY
    scene.velocity = v
    return scene


def write_2d(path, steps: int = 80, every: int = 20, fields=("position", "velocity", "heat")):
    """The 2D lattice run: steps / every + 1 frames."""
    sim = Simulation(lattice_2d())
    with H5MDWriter(path, every=every, fields=fields) as w:
        sim.run(steps, observers=[w])
    return path


def write_3d(path, steps: int = 20, every: int = 10):
    scene = fcc_lattice(3, 3, 3, params=Params(dt=0.05), random_velocity=0.05, seed=3)
    sim = Simulation(scene)
    with H5MDWriter(path, every=every, fields=("position", "velocity")) as w:
        sim.run(steps, observers=[w])
    return path


@pytest.fixture(scope="module")
def run2d(tmp_path_factory):
    """The 2D lattice run's file (5 frames), made once per test module."""
    return write_2d(tmp_path_factory.mktemp("viz2d") / "run.h5")


@pytest.fixture(scope="module")
def run3d(tmp_path_factory):
    """The 3D block run's file (3 frames), made once per test module."""
    return write_3d(tmp_path_factory.mktemp("viz3d") / "run.h5")
