"""The run's observables beyond the ledger: each plate's displacement (slip), the kinetic energy's
rate of change, the per-particle virial, and where and when each bond broke; each checked
against what it must equal, on every backend, and the backends against each other."""
from __future__ import annotations

import numpy as np
import pytest

from all_backends import backend_params
from lattice_solid import Recorder, Simulation
from lattice_solid.geometry.space import Space
from lattice_solid.h5md import H5MDWriter, read_h5md
from lattice_solid.observers import Callback
from lattice_solid.scene_file import scene_from_dict


def fault_block(nx=12, ny=8, vx=0.02, normal=-1.0, friction="spring", break_strain=0.1, profile=None):
    """A small rough fault between two bonded blocks, periodic along x: the bottom plate held, the
    top one driven along x at vx and pressed by a normal force (free along y)."""
    build = {"kind": "triangular_lattice", "nx": nx, "ny": ny, "periodic": [True, False], "plate_rows": 1,
             "fault": profile or {"profile": "self-affine", "amplitude": 0.4, "hurst": 0.7, "seed": 3}}
    params = {"k_bond": 1.0, "k_contact": 1.0, "damping": 0.02, "restitution": 0.5, "friction": friction,
              "mu_static": 0.6, "mu_dynamic": 0.3, "dt": 0.1}
    if break_strain is not None:
        params["break_strain"] = break_strain
    return scene_from_dict({"build": build, "params": params, "plates": [
        {"name": "bottom", "drive": ["velocity", "velocity"], "value": [0.0, 0.0]},
        {"name": "top", "drive": ["velocity", "force"], "value": [vx, normal]}]})


def every_step(scene, backend, steps):
    sim = Simulation(scene, backend=backend)
    rec = Recorder(every=1, positions=True, velocities=True)
    forces = []
    sim.run(steps, observers=[rec, Callback(lambda s: forces.append(s.engine.F.copy()), every=1)])
    return sim, rec, np.array(forces)


@pytest.mark.parametrize("backend", backend_params())
def test_plate_displacement_is_the_integral_of_the_plate_velocity(backend):
    """Along x (driven at vx, periodic: the plate wraps past the box edge) u = vx t; along y (force
    driven) u is the exact integral of the drifts' half-step velocities, which for velocity
    Verlet is the trapezoid of the recorded velocities plus dt^2/4 (A_0 - A_n), A = (sum F + f)/M;
    and the held plate does not move."""
    scene = fault_block(nx=8, ny=6, vx=0.5, break_strain=None, friction="none")
    L = scene.box.upper[0] - scene.box.lower[0]
    sim, rec, F = every_step(scene, backend, 200)
    top = next(p for p in scene.plates if p.name == "top")
    idx, M, dt = np.asarray(top.particles), scene.mass[top.particles].sum(), scene.params.dt
    u = rec.series("plate_displacement/top")
    t = rec.series("time")
    assert u[-1, 0] > L  # it went round the periodic box
    np.testing.assert_allclose(u[:, 0], 0.5 * t, rtol=1e-13, atol=1e-15)
    vy = np.array([v[idx[0], 1] for v in rec.v])
    A = (F[:, idx, 1].sum(axis=1) + top.value[1]) / M
    trapezoid = np.concatenate([[0.0], np.cumsum(0.5 * dt * (vy[1:] + vy[:-1]))])
    want = trapezoid + 0.25 * dt * dt * (A[0] - A)
    assert np.ptp(u[:, 1]) > 1e-3  # it moved
    np.testing.assert_allclose(u[:, 1], want, rtol=0, atol=1e-12 * np.abs(u[:, 1]).max())
    # on the open axis it is the particles' own displacement
    y = np.array([x[idx, 1] for x in rec.x])
    np.testing.assert_allclose(np.broadcast_to(u[:, 1, None], y.shape), y - y[0], rtol=0, atol=1e-12)
    assert np.all(rec.series("plate_displacement/bottom") == 0.0)


@pytest.mark.parametrize("backend", backend_params())
def test_kinetic_rate_is_the_change_of_the_half_step_kinetic_energy(backend):
    """kinetic_rate at step n equals (K(v_(n+1/2)) - K(v_(n-1/2))) / dt, with the half-step
    velocities measured independently as the drifts (x_(n+1) - x_n) / dt of the recorded
    positions (minimum image across the periodic axis)."""
    scene = fault_block()
    sim, rec, _ = every_step(scene, backend, 120)
    dt, m = scene.params.dt, scene.mass
    x = np.array(rec.x)
    space = Space.of(scene)
    half = np.array([space.displacement(x[k], x[k + 1]) / dt for k in range(len(x) - 1)])
    k_half = 0.5 * np.einsum("i,tia,tia->t", m, half, half)
    rate = rec.series("kinetic_rate")[1:-1]
    want = np.diff(k_half) / dt
    assert np.abs(want).max() > 1e-4  # the kinetic energy changes
    # (round-off: x ~ 10 known to 2e-15, over dt = 0.1, times the momenta)
    np.testing.assert_allclose(rate, want, rtol=0, atol=1e-9 * np.abs(want).max())


def test_particle_virial_of_a_stretched_bond_and_a_compressed_contact():
    """Three particles on a line: 0-1 bonded and stretched by s, 1-2 unbonded and overlapping by
    d.  A pair with tension T at separation r along n has the virial term T r n (x) n, half to
    each particle: W_0 = k s r01 / 2, W_2 = -k d r12 / 2, W_1 = their sum (xx component only)."""
    from lattice_solid.scene import Params, Scene
    s, d = 0.05, 0.02
    x = np.array([[0.0, 0.0], [1.0 + s, 0.0], [2.0 + s - d, 0.0]])
    scene = Scene(dim=2, position=x, radius=np.full(3, 0.5), mass=np.ones(3), bonds=np.array([[0, 1]]),
                  params=Params(k_bond=2.0, k_contact=3.0, dt=0.01))
    for backend in ("reference", "native"):
        try:
            W = Simulation(scene, backend=backend).engine.particle_virial()
        except Exception as exc:  # pragma: no cover - the native library missing
            pytest.skip(f"{backend}: {exc}")
        want = np.zeros((3, 2, 2))
        want[0, 0, 0] = 2.0 * s * (1.0 + s) / 2
        want[2, 0, 0] = -3.0 * d * (1.0 - d) / 2
        want[1, 0, 0] = want[0, 0, 0] + want[2, 0, 0]
        np.testing.assert_allclose(W, want, rtol=1e-14, atol=1e-16, err_msg=backend)


def test_particle_virial_sums_to_the_stress_and_the_backends_agree():
    """On a sheared rough fault (bonds, contacts, spring friction, broken bonds) the particles'
    virials sum to the pair stress times its volume, and native's equal the reference's."""
    pytest.importorskip("lattice_solid.native_engine").load_library()
    scene = fault_block(vx=0.05)
    sims = {b: Simulation(scene, backend=b) for b in ("reference", "native")}
    for sim in sims.values():
        sim.run(400)
    ref, nat = (sims[b].engine for b in ("reference", "native"))
    assert (~ref.bonds_alive()).sum() > 0 and ref.friction_summary().pair_contacts > 0
    volume = float(np.prod(Space.of(scene).extent(ref.x, ref.radius)))
    for e in (ref, nat):
        W = e.particle_virial()
        np.testing.assert_allclose(W.sum(axis=0), e.stress() * volume, rtol=1e-12, atol=1e-12, err_msg=e.name)
    np.testing.assert_allclose(nat.particle_virial(), ref.particle_virial(), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("backend", backend_params())
def test_broken_bond_table(tmp_path, backend):
    """The file's broken-bond table: at the last frame as many rows as bonds broken, each bond
    once, at the step the engine says it broke, at the midpoint of its pair at that step (from
    the positions recorded every step), and ordered by step."""
    scene = fault_block(vx=0.05)
    path = tmp_path / "run.h5"
    sim = Simulation(scene, backend=backend)
    rec = Recorder(every=1, positions=True)
    sim.run(400, observers=[H5MDWriter(path, every=37), rec])
    data = read_h5md(path)
    table = data.broken_bonds
    broken_at = sim.engine.bonds_broken_at()
    assert len(table.step) == data.observables["bonds_broken"].value[-1] == (broken_at >= 0).sum() > 3
    assert sorted(table.bond) == sorted(np.flatnonzero(broken_at >= 0))
    assert np.all(np.diff(table.step) >= 0)
    np.testing.assert_array_equal(table.step, broken_at[table.bond])
    np.testing.assert_array_equal(table.particles, scene.bonds[table.bond])
    space = Space.of(scene)
    steps = rec.series("step")
    for row in range(len(table.step)):
        x = rec.x[int(np.searchsorted(steps, table.step[row]))]
        i, j = table.particles[row]
        mid = x[i] + 0.5 * space.displacement(x[i][None], x[j][None])[0]
        space.wrap_positions(mid[None])
        np.testing.assert_allclose(table.position[row], mid, rtol=0, atol=1e-12)


def test_heat_field_on_every_backend(tmp_path):
    """--fields heat: the per-particle heat in the file sums to the ledger's heat, and native's
    equals the reference's."""
    pytest.importorskip("lattice_solid.native_engine").load_library()
    scene = fault_block(vx=0.05)
    got = {}
    for backend in ("reference", "native"):
        path = tmp_path / f"{backend}.h5"
        Simulation(scene, backend=backend).run(300, observers=[H5MDWriter(path, every=100, fields=("heat",))])
        data = read_h5md(path)
        heat = data.particles["all"]["heat"].value
        np.testing.assert_allclose(heat.sum(axis=1), data.observables["heat"].value, rtol=1e-12, atol=1e-15)
        got[backend] = heat
    assert got["reference"][-1].sum() > 0
    np.testing.assert_allclose(got["native"], got["reference"], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("backend", backend_params())
def test_broken_bond_table_and_slip_continue_across_a_restart(tmp_path, backend):
    """A restart from the checkpoint at step 250 of a file whose run went on to step 350 drops
    the rows of bonds broken after 250 and goes on: the table, and the plates' displacements,
    equal those of the uninterrupted run."""
    from lattice_solid.h5md import Checkpointer
    scene = fault_block(vx=0.05)
    full, split = tmp_path / "full.h5", tmp_path / "split.h5"
    Simulation(scene, backend=backend).run(500, observers=[H5MDWriter(full, every=25)])
    sim = Simulation(scene, backend=backend)
    w = H5MDWriter(split, every=25)
    sim.run(250, observers=[w, Checkpointer(w, every=250)])
    sim.run(100, observers=[w])  # frames after the checkpoint, as a run killed later leaves them
    again = Simulation.from_checkpoint(split)
    w = H5MDWriter(split, every=25, restart=True)
    a = read_h5md(full).broken_bonds
    assert (a.step > 350).any() and (a.step <= 250).any() and ((a.step > 250) & (a.step <= 300)).any()
    for steps, upto in ((50, 300), (200, 500)):
        again.run(steps, observers=[w])
        b = read_h5md(split).broken_bonds
        for col in a._fields:
            np.testing.assert_array_equal(getattr(b, col), getattr(a, col)[a.step <= upto], err_msg=f"{col} at {upto}")
    a, b = read_h5md(full), read_h5md(split)
    for k in ("plate_displacement/top", "plate_displacement/bottom"):
        np.testing.assert_array_equal(b.observables[k].step, a.observables[k].step)
        np.testing.assert_array_equal(b.observables[k].value, a.observables[k].value)


def test_native_observables_are_the_same_bits_for_any_thread_count():
    """Per-particle virial, plate displacements and break positions on 1 and 2 threads (a scene
    above the 4096 items that parallel loops need)."""
    pytest.importorskip("lattice_solid.native_engine").load_library()
    scene = fault_block(nx=96, ny=48, vx=0.05)
    got = []
    for threads in (1, 2):
        sim = Simulation(scene, backend="native", threads=threads)
        sim.run(1500)
        e = sim.engine
        got.append([e.particle_virial(), *e.plate_displacements().values(), e.bond_break_positions()])
    assert np.isfinite(got[0][-1]).any()  # bonds broke
    for a, b in zip(*got):
        assert a.tobytes() == b.tobytes()


def test_virial_stress_field(tmp_path):
    """--fields virial_stress: sigma_i V_i (V_i = pi R_i^2) summed over the particles is the
    stress observable times the stress's volume at every frame; lsm render colours by it."""
    from lattice_solid.cli import main
    from lattice_solid.h5md import particle_volume
    scene = fault_block(vx=0.05)
    path = tmp_path / "run.h5"
    sim = Simulation(scene, backend="reference")
    volumes = []
    sim.run(200, observers=[H5MDWriter(path, every=50, fields=("position", "virial_stress")),
                            Callback(lambda s: volumes.append(np.prod(Space.of(scene).extent(s.engine.x, s.engine.radius))),
                                     every=50)])
    data = read_h5md(path)
    sigma = data.particles["all"]["virial_stress"].value
    total = np.einsum("tnab,n->tab", sigma, particle_volume(scene.radius, 2))
    want = data.observables["stress"].value * np.array(volumes)[:, None, None]
    np.testing.assert_allclose(total, want, rtol=1e-12, atol=1e-12)
    assert main(["render", str(path), "--frame", "4", "--color", "stress", "--out", str(tmp_path / "s.png")]) == 0
