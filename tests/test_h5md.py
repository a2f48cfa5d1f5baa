"""The H5MD writer (lattice_solid.h5md.H5MDWriter) and reader (read_h5md), on every backend (the
``backend`` fixture, tests/conftest.py): the writer reads the state through the Simulation API."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

import lattice_solid as ls
from lattice_solid import H5MDWriter, Params, Recorder, Simulation, read_h5md


def tension_scene(n=8, v=0.02):
    s = ls.triangular_lattice(n, n, plate_rows=1, params=Params(break_strain=0.05, damping=0.01))
    s.plates[1].value = np.array([0.0, v])
    return s.validate()


def test_layout_groups_attributes_and_shapes(tmp_path, backend):
    path = tmp_path / "run.h5"
    scene = tension_scene()
    sim = Simulation(scene, backend=backend)
    sim.run(250, observers=[H5MDWriter(path, every=100)])
    n, d, b = scene.n, 2, len(scene.bonds)
    with h5py.File(path, "r") as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert "name" in f["h5md/author"].attrs
        assert f["h5md/creator"].attrs["name"] == "lattice-solid"
        assert f["h5md/creator"].attrs["version"] == ls.__version__
        box = f["particles/all/box"]
        assert box.attrs["dimension"] == 2
        assert list(box.attrs["boundary"]) == [b"none", b"none"]
        extent = np.ptp(scene.position, axis=0) + 2 * scene.radius.max()
        np.testing.assert_allclose(box["edges"][()], extent)
        assert f["particles/all/mass"].shape == (n,)
        assert f["particles/all/radius"].shape == (n,)
        for field in ("position", "velocity"):
            g = f[f"particles/all/{field}"]
            assert g["step"].dtype.kind == "i" and g["time"].dtype.kind == "f"
            assert g["value"].shape == (4, n, d)
            assert list(g["step"][()]) == [0, 100, 200, 250]   # every 100 steps plus the final one
            np.testing.assert_allclose(g["time"][()], g["step"][()] * scene.params.dt, rtol=1e-13)  # fixed dt
            assert g["value"].maxshape[0] is None           # resizable
        assert "force" not in f["particles/all"]
        for name in sim.observables():
            g = f[f"observables/{name}"]
            assert list(g["step"][()]) == [0, 100, 200, 250]
        assert f["observables/kinetic/value"].shape == (4,)
        assert f["observables/stress/value"].shape == (4, 2, 2)
        assert isinstance(f["observables/plate_force"], h5py.Group)     # "plate_force/top" nests
        assert f["observables/plate_force/top/value"].shape == (4, 2)
        assert f["connectivity/bonds"].shape == (b, 2)
        np.testing.assert_array_equal(f["connectivity/bonds"][()], scene.bonds)
        assert f[f["connectivity/bonds"].attrs["particles_group"]].name == "/particles/all"
        assert f["connectivity/bonds_intact/value"].shape == (4, b)
        np.testing.assert_array_equal(f["connectivity/bonds_intact/value"][()].sum(axis=1),
                                      f["observables/bonds_intact/value"][()])


def test_periodic_box_and_3d(tmp_path, backend):
    path = tmp_path / "p.h5"
    scene = ls.fcc_lattice(2, 2, 2, periodic=(True, True, False), random_velocity=0.01)
    Simulation(scene, backend=backend).run(
        20, observers=[H5MDWriter(path, every=10, group="rock", fields=("position", "force"))])
    d = read_h5md(path)
    assert d.box.dimension == 3
    assert d.box.boundary == ["periodic", "periodic", "none"]
    np.testing.assert_allclose(d.box.edges[:2], scene.box.lengths[:2])
    assert set(d.particles["rock"]) == {"position", "force"}
    assert d.particles["rock"]["position"].value.shape == (3, scene.n, 3)
    assert d.observables["stress"].value.shape == (3, 3, 3)


def test_reader_round_trip_matches_recorder(tmp_path, backend):
    path = tmp_path / "run.h5"
    sim = Simulation(tension_scene(v=0.05), backend=backend)
    rec = Recorder(every=25, positions=True, velocities=True)
    sim.run(180, observers=[H5MDWriter(path, every=25), rec])
    d = read_h5md(path)
    assert d.version == (1, 1)
    assert d.creator == {"name": "lattice-solid", "version": ls.__version__}
    pos, vel = d.particles["all"]["position"], d.particles["all"]["velocity"]
    np.testing.assert_array_equal(pos.step, rec.series("step"))
    np.testing.assert_array_equal(pos.time, rec.series("time"))
    np.testing.assert_array_equal(pos.value, np.array(rec.x))
    np.testing.assert_array_equal(vel.value, np.array(rec.v))
    assert set(d.observables) == set(rec.rows[0])
    for key in rec.rows[0]:
        np.testing.assert_array_equal(d.observables[key].value, rec.series(key), err_msg=key)
        np.testing.assert_array_equal(d.observables[key].step, rec.series("step"))
    np.testing.assert_array_equal(d.bonds, sim.scene.bonds)
    assert d.bonds_intact.value.dtype == bool
    np.testing.assert_array_equal(d.bonds_intact.value[-1], sim.state.bonds_intact)
    np.testing.assert_array_equal(d.static["all"]["mass"], sim.scene.mass)
    np.testing.assert_array_equal(d.static["all"]["radius"], sim.scene.radius)


def test_no_duplicate_frame_for_the_same_step(tmp_path, backend):
    path = tmp_path / "run.h5"
    sim = Simulation(tension_scene(), backend=backend)
    w = H5MDWriter(path, every=10)
    w.attach(sim)
    w(sim)
    w(sim)
    sim.engine.advance(3)
    w(sim)
    w(sim)
    w.close(sim)
    assert w.frames == 2
    d = read_h5md(path)
    assert list(d.particles["all"]["position"].step) == [0, 3]
    assert list(d.observables["kinetic"].step) == [0, 3]


def test_readable_while_the_writer_is_open(tmp_path, backend):
    path = tmp_path / "live.h5"
    sim = Simulation(tension_scene(), backend=backend)
    w = H5MDWriter(path, every=10)
    w.attach(sim)
    w(sim)
    sim.engine.advance(10)
    w(sim)
    # in this process (HDF5 shares the open file) ...
    assert list(read_h5md(path).particles["all"]["position"].step) == [0, 10]
    # ... and from another process (the writer holds the HDF5 lock: the reader reads without it)
    code = "from lattice_solid import read_h5md; import sys; print(read_h5md(sys.argv[1]).particles['all']['position'].step.tolist())"
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[0, 10]"
    sim.engine.advance(5)
    w(sim)   # the writer still works after the reads
    w.close(sim)
    assert list(read_h5md(path).particles["all"]["position"].step) == [0, 10, 15]


def test_a_killed_run_leaves_a_readable_file(tmp_path, backend):
    path = tmp_path / "killed.h5"
    code = textwrap.dedent(f"""
        import os
        import lattice_solid as ls
        sim = ls.Simulation(ls.triangular_lattice(6, 6, random_velocity=0.01), backend={backend!r})
        def die(sim):
            if sim.step == 60:
                os._exit(0)   # no close, no atexit: as if killed
        sim.run(100, observers=[ls.H5MDWriter({str(path)!r}, every=20), ls.Callback(die, every=20)])
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    d = read_h5md(path)
    assert list(d.particles["all"]["position"].step) == [0, 20, 40, 60]
    assert list(d.observables["total"].step) == [0, 20, 40, 60]


def test_run_again_after_close_appends(tmp_path, backend):
    path = tmp_path / "run.h5"
    sim = Simulation(tension_scene(), backend=backend)
    w = H5MDWriter(path, every=50)
    sim.run(120, observers=[w])
    assert w._file is None   # closed by run
    sim.run(80, observers=[w])
    d = read_h5md(path)
    steps = list(d.particles["all"]["position"].step)
    assert steps == [0, 50, 100, 120, 150, 200]
    assert list(d.observables["stress"].step) == steps
    assert d.particles["all"]["position"].value.shape[0] == len(steps)
    assert d.bonds_intact.value.shape[0] == len(steps)
    with pytest.raises(ValueError, match="another simulation"):
        Simulation(tension_scene(), backend=backend).run(1, observers=[w])


def test_blow_up_keeps_the_last_good_state(tmp_path, backend):
    path = tmp_path / "blow.h5"
    scene = ls.Scene(dim=2, position=[[0.0, 0.0], [1.0, 0.0]], velocity=[[0.0, 0.0], [1e-4, 0.0]],
                     radius=[0.5, 0.5], mass=[1.0, 1.0], bonds=[[0, 1]],
                     params=Params(dt=1.5, check_stability=False)).validate()
    sim = Simulation(scene, backend=backend)
    with pytest.raises(ls.BlowUpError) as err:
        sim.run(100, observers=[H5MDWriter(path, every=4)])
    d = read_h5md(path)
    pos = d.particles["all"]["position"]
    assert pos.step[-1] == err.value.step - 1 == sim.step
    assert pos.step[-1] % 4 != 0      # an extra frame, not one of the regular ones
    np.testing.assert_array_equal(pos.value[-1], sim.state.position)
    assert np.all(np.isfinite(pos.value))


def test_scene_without_bonds(tmp_path, backend):
    path = tmp_path / "gas.h5"
    scene = ls.Scene(dim=2, position=[[0.0, 0.0], [3.0, 0.0]], velocity=[[0.01, 0.0], [0.0, 0.0]],
                     radius=[0.5, 0.5], mass=[1.0, 2.0]).validate()
    Simulation(scene, backend=backend).run(10, observers=[H5MDWriter(path, every=5)])
    d = read_h5md(path)
    assert d.bonds.shape == (0, 2)
    assert d.bonds_intact is None
    assert list(d.observables["bonds_intact"].value) == [0, 0, 0]


@pytest.mark.parametrize("kwargs", [{"every": 0}, {"every": 2.5}, {"group": "a/b"}, {"group": ""},
                                    {"fields": ("position", "spin")}, {"fields": ("position", "position")}])
def test_bad_arguments(tmp_path, kwargs):
    with pytest.raises(ValueError):
        H5MDWriter(tmp_path / "x.h5", **kwargs)
    assert not (tmp_path / "x.h5").exists()


def test_file_is_created_at_attach_not_before(tmp_path, backend):
    path = tmp_path / "late.h5"
    w = H5MDWriter(path)
    assert not path.exists()
    scene = tension_scene()
    sim = Simulation(scene, backend=backend)
    sim.run(0, observers=[w])
    assert w.frames == 1
    d = read_h5md(path)  # the one frame: the initial state (the plates' velocities set)
    assert d.particles["all"]["position"].step.tolist() == [0]
    np.testing.assert_array_equal(d.particles["all"]["position"].value[0], scene.position)
    np.testing.assert_array_equal(d.particles["all"]["velocity"].value[0], sim.state.velocity)


def test_a_frame_cut_short_is_dropped_by_reader_and_on_append(tmp_path, backend):
    path = tmp_path / "cut.h5"
    sim = Simulation(tension_scene(), backend=backend)
    w = H5MDWriter(path, every=10)
    sim.run(20, observers=[w])
    with h5py.File(path, "a") as f:   # as if killed after writing the step of a third frame only
        f["particles/all/position/step"].resize(4, axis=0)
        f["particles/all/position/step"][3] = 30
    assert read_h5md(path).particles["all"]["position"].step.tolist() == [0, 10, 20]
    sim.run(10, observers=[w])
    d = read_h5md(path)
    assert d.particles["all"]["position"].step.tolist() == [0, 10, 20, 30]
    assert d.particles["all"]["position"].value.shape[0] == 4


def test_unwritable_path_raises_and_leaves_the_writer_unattached(tmp_path, backend):
    w = H5MDWriter(tmp_path / "missing" / "x.h5", every=5)
    sim = Simulation(tension_scene(), backend=backend)
    with pytest.raises(OSError):
        sim.run(5, observers=[w])
    assert w._sim is None and not (tmp_path / "missing").exists()


def test_elements_share_one_step_and_time(tmp_path, backend):
    """Every element that holds every frame shares the writer's step and time datasets (hard
    links, one extension a frame); the values still line up frame by frame."""
    path = tmp_path / "shared.h5"
    sim = Simulation(tension_scene(), backend=backend)
    sim.run(30, observers=[H5MDWriter(path, every=10, fields=("position", "velocity"))])
    with h5py.File(path, "r") as f:
        step = f["particles/all/position/step"]
        for name in ("particles/all/velocity", "observables/total", "observables/stress",
                     "observables/plate_force/top", "connectivity/bonds_intact"):
            assert f[name + "/step"] == step and f[name + "/time"] == f["particles/all/position/time"], name
            assert f[name + "/value"].shape[0] == 4
        assert step[()].tolist() == [0, 10, 20, 30]
    d = read_h5md(path)
    assert d.observables["step"].value.tolist() == [0, 10, 20, 30]
    np.testing.assert_allclose(d.observables["time"].value, d.particles["all"]["position"].time)


def test_append_to_a_file_whose_elements_have_their_own_step_and_time(tmp_path, backend):
    """A file whose elements each have their own step and time (as written before they were
    shared, or by another program) is appended frame by frame, each element's own datasets."""
    path = tmp_path / "own.h5"
    sim = Simulation(tension_scene(), backend=backend)
    w = H5MDWriter(path, every=10)
    sim.run(20, observers=[w])
    with h5py.File(path, "a") as f:  # un-share: a copy of step and time in every element
        for g in ls.h5md._series_groups(f):
            for k in ("step", "time"):
                data = g[k][()]
                del g[k]
                g.create_dataset(k, data=data, maxshape=(None,), chunks=(1024,))
    sim.run(20, observers=[w])
    d = read_h5md(path)
    assert d.particles["all"]["position"].step.tolist() == [0, 10, 20, 30, 40]
    assert d.observables["total"].step.tolist() == [0, 10, 20, 30, 40]
    assert d.observables["total"].value.shape[0] == 5
    assert d.bonds_intact.step.tolist() == [0, 10, 20, 30, 40]


def test_reopen_looks_up_the_writers_own_elements_only(tmp_path, monkeypatch, backend):
    """Run after run, the writer reopens the file through the paths of the elements it wrote (a
    search of the whole file cost about five frames on a 100k-particle lattice): no file search,
    and the frames still line up, a frame cut short outside the writer still cut back."""
    path = tmp_path / "again.h5"
    sim = Simulation(tension_scene(), backend=backend)
    w = H5MDWriter(path, every=10)
    sim.run(20, observers=[w])
    searched = []
    real = ls.h5md._series_groups
    monkeypatch.setattr(ls.h5md, "_series_groups", lambda f: searched.append(1) or real(f))
    sim.run(20, observers=[w])
    with h5py.File(path, "a") as f:  # killed after the step of one more frame of the velocity
        f["particles/all/velocity/step"].resize(6, axis=0)  # (shared: every element's step)
        f["particles/all/velocity/step"][5] = 50
    sim.run(10, observers=[w])
    assert searched == []
    d = read_h5md(path)
    steps = [0, 10, 20, 30, 40, 50]
    assert d.particles["all"]["position"].step.tolist() == steps
    assert d.particles["all"]["velocity"].value.shape[0] == 6
    assert d.observables["total"].step.tolist() == steps and d.observables["total"].value.shape[0] == 6
    assert d.bonds_intact.value.shape[0] == 6
    np.testing.assert_array_equal(d.particles["all"]["position"].value[-1], sim.state.position)


def test_reopen_searches_the_file_when_an_element_went_missing(tmp_path, backend):
    """An element of the writer deleted by another program between runs: the writer falls back to
    searching the whole file and writes that element anew (its own step and time)."""
    path = tmp_path / "gone.h5"
    sim = Simulation(tension_scene(), backend=backend)
    w = H5MDWriter(path, every=10)
    sim.run(20, observers=[w])
    with h5py.File(path, "a") as f:
        del f["observables/kinetic"]
    sim.run(20, observers=[w])
    d = read_h5md(path)
    assert d.particles["all"]["position"].step.tolist() == [0, 10, 20, 30, 40]
    assert d.observables["kinetic"].step.tolist() == [30, 40]
    assert d.observables["total"].step.tolist() == [0, 10, 20, 30, 40]
