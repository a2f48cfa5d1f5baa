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
