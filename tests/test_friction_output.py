"""Frictional heat and macroscopic friction reach the H5MD file of the gouge shear example, on every
backend."""
import numpy as np

from lattice_solid import H5MDWriter, Params, Simulation, granular_assembly, read_h5md


def test_heat_per_particle_and_macroscopic_friction(tmp_path, backend):
    scene = granular_assembly(80, width=6.0, seed=4, settle_steps=600)
    scene.params = Params(friction="implicit", mu_static=0.5, mu_dynamic=0.4, dt=0.1, restitution=0.5)
    scene.plates[1].drive = ["velocity", "force"]
    scene.plates[1].value = np.array([0.01, -0.3])
    sim = Simulation(scene.validate(), backend=backend)
    path = tmp_path / "gouge.h5"
    sim.run(200, observers=[H5MDWriter(path, every=50, fields=("position", "heat"))])
    data = read_h5md(path)
    heat = data.particles["all"]["heat"].value
    total = data.observables["heat"].value
    assert heat.shape == (5, scene.n)
    assert np.all(heat >= 0.0)
    np.testing.assert_allclose(heat.sum(axis=1), total, rtol=1e-12, atol=1e-18)
    assert total[-1] > 0.0  # the layer slid
    assert total[-1] == sim.engine.energy()["heat"]  # the energy ledger's frictional heat
    mu = data.observables["macroscopic_friction"].value
    top = data.observables["plate_force/top"].value
    np.testing.assert_allclose(mu[1:], np.abs(top[1:, 0]) / np.abs(top[1:, 1]))


def test_macroscopic_friction_is_nan_below_the_normal_force_floor(backend):
    """At step 0 the fault lattice's plate forces are round-off (~1e-14): the ratio is NaN, not
    1e11; once the top plate is loaded it is |F_x| / |F_y|."""
    from lattice_solid import load_scene
    from lattice_solid.simulation import normal_force_floor
    from pathlib import Path
    scene = load_scene(Path(__file__).resolve().parents[1] / "examples" / "lattice2d_fault_shear.toml")
    sim = Simulation(scene, backend=backend)
    f = sim.engine.plate_forces()["top"]
    assert abs(f[1]) <= normal_force_floor(scene) == 1e-9
    assert np.isnan(sim.observables()["macroscopic_friction"])
    sim.run(400)
    f = sim.engine.plate_forces()["top"]
    assert abs(f[1]) > 1e-3
    assert sim.observables()["macroscopic_friction"] == abs(f[0]) / abs(f[1])
