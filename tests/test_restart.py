"""Checkpoint and restart: a run split at a step into run + restart gives the uninterrupted run's
trajectory and observables bit for bit (np.array_equal), on every backend, on the examples
(scaled down) and on variants of them that add what no example has (spring friction, walls,
gravity, an adaptive dt); through Python (``Engine.checkpoint`` / ``restore``,
``Simulation.from_checkpoint``) and through ``lsm run --checkpoint-every`` / ``--restart``,
also after the writing process was killed with SIGKILL."""
from __future__ import annotations

import copy
import functools
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


def same_bits(a, b) -> bool:
    """The same array bit for bit (shape, dtype and bytes): NaN where the other has the same NaN
    (the macroscopic friction is NaN without a normal load), which np.array_equal calls different."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()

from lattice_solid import H5MDWriter, Recorder, Simulation, read_h5md
from lattice_solid.checkpoint import read_checkpoint, scene_from_toml, scene_to_toml
from lattice_solid.h5md import Checkpointer
from lattice_solid.scene_file import scene_from_dict

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _example(name, build=None, params=None, plates=None, walls=None):
    data = tomllib.loads((EXAMPLES / f"{name}.toml").read_text())
    data = copy.deepcopy(data)
    data.get("build", {}).update(build or {})
    data.setdefault("params", {}).update(params or {})
    if plates is not None:
        data["plates"] = plates
    if walls is not None:
        data["walls"] = walls
    return data


# (table, steps): scaled-down examples and variants; each covers a feature of the checkpoint
CASES = {
    "tension2d": (_example("lattice2d_tension", build={"nx": 8, "ny": 8}, plates=[
        {"name": "top", "drive": ["velocity", "velocity"], "value": [0.0, 0.05]}]), 160),  # bonds break
    "fault2d": (_example("lattice2d_fault_shear", build={"nx": 10, "ny": 8},
                         params={"friction": "spring"}), 150),  # periodic, fault contacts, force plate
    "fcc3d": (_example("lattice3d_fcc", params={"adaptive_dt": True, "dt_min": 0.01, "dt_max": 0.08,
                                                "max_move": 0.002}), 120),  # 3D, adaptive dt
    "gouge2d_implicit": (_example("gouge2d_shear", build={"n": 40, "width": 6.0, "settle_steps": 150}), 120),
    "gouge2d_spring": (_example("gouge2d_shear", build={"n": 40, "width": 6.0, "settle_steps": 150},
                                params={"friction": "spring", "gravity": [0.0, -0.002]}), 120),
    "gouge3d_implicit": (_example("gouge3d_shear", build={"n": 60, "width": 4.0, "depth": 4.0,
                                                          "settle_steps": 100}), 60),
    "dimer_walls": (_example("dimer", params={"friction": "spring", "gravity": [0.0, -0.01],
                                              "adaptive_dt": True, "dt_max": 0.1}),
                    200),
}
CASES["dimer_walls"][0]["walls"] = [{"point": [0.0, -0.6], "normal": [0.0, 1.0]},
                                    {"point": [2.0, 0.0], "normal": [-1.0, 0.0]}]


@functools.lru_cache(maxsize=None)
def _scene_text(case):
    return scene_to_toml(scene_from_dict(copy.deepcopy(CASES[case][0])))


def scene_of(case):
    return scene_from_toml(_scene_text(case))


def _options(backend, threads):
    return {"threads": threads} if backend == "native" else {}


def _record(sim, steps):
    rec = Recorder(every=1, positions=True, velocities=True)
    sim.run(steps, observers=[rec])
    return rec


@functools.lru_cache(maxsize=None)
def _uninterrupted(case, backend):
    scene = scene_of(case)
    return scene, _record(Simulation(scene, backend=backend, **_options(backend, 1)), CASES[case][1])


def assert_same_run(full, rest, split):
    """``rest`` (recorded from ``split`` on) equals ``full`` from ``split`` on, bit for bit."""
    assert len(rest.rows) == len(full.rows) - split
    for k, (xa, xb) in enumerate(zip(full.x[split:], rest.x)):
        assert np.array_equal(xa, xb), f"positions differ at step {split + k}"
    for k, (va, vb) in enumerate(zip(full.v[split:], rest.v)):
        assert np.array_equal(va, vb), f"velocities differ at step {split + k}"
    for key in full.rows[0]:
        a = np.array([r[key] for r in full.rows[split:]])
        b = np.array([r[key] for r in rest.rows])
        assert same_bits(a, b), f"observable {key} differs"


def split_run(tmp_path, case, backend, split, threads=(1, 1)):
    scene, full = _uninterrupted(case, backend)
    steps = CASES[case][1]
    first = Simulation(scene, backend=backend, **_options(backend, threads[0]))
    first.run(split)
    path = tmp_path / f"{case}-{backend}-{split}.h5"
    w = H5MDWriter(path, every=10 ** 6, fields=())
    first.run(0, observers=[w, Checkpointer(w, every=10 ** 6)])
    second = Simulation.from_checkpoint(path, backend=backend, **_options(backend, threads[1]))
    assert second.step == split
    assert_same_run(full, _record(second, steps - split), split)


@pytest.mark.parametrize("case", list(CASES))
def test_split_run_equals_the_uninterrupted_run(tmp_path, case, backend):
    split_run(tmp_path, case, backend, CASES[case][1] * 3 // 7)


@pytest.mark.parametrize("case", ["gouge2d_implicit", "gouge3d_implicit", "fault2d"])
@pytest.mark.parametrize("threads", [(1, 2), (2, 1)])
def test_native_split_across_thread_counts(tmp_path, case, threads):
    pytest.importorskip("lattice_solid.native_engine")
    from lattice_solid.native_engine import available
    if not available():
        pytest.skip("the native library is not built")
    split_run(tmp_path, case, "native", CASES[case][1] // 2, threads)


@settings(max_examples=3, deadline=None, suppress_health_check=list(HealthCheck))
@given(case=st.sampled_from(sorted(CASES)), fraction=st.floats(0.0, 1.0))
def test_split_anywhere(tmp_path_factory, case, fraction, backend):
    split_run(tmp_path_factory.mktemp("h"), case, backend, int(round(fraction * CASES[case][1])))


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
@given(case=st.sampled_from(sorted(CASES)), fraction=st.floats(0.0, 1.0))
def test_split_anywhere_many(tmp_path_factory, case, fraction, backend):
    split_run(tmp_path_factory.mktemp("h"), case, backend, int(round(fraction * CASES[case][1])))


def test_scene_text_round_trip_is_exact():
    for case in CASES:
        a = scene_of(case)
        b = scene_from_toml(scene_to_toml(a))
        for name in ("position", "velocity", "radius", "mass", "bonds"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (case, name)
        assert a.params == b.params


def test_checkpoint_is_atomic_and_restores_from_the_new_group(tmp_path, backend):
    path = tmp_path / "c.h5"
    sim = Simulation(scene_of("tension2d"), backend=backend)
    w = H5MDWriter(path, every=5)
    sim.run(20, observers=[w, Checkpointer(w, every=5)])
    with h5py.File(path, "a") as f:  # as if killed between the removal of the old group and the rename
        f.move("checkpoint", "checkpoint.new")
    assert Simulation.from_checkpoint(path, backend=backend).step == 20
    with h5py.File(path, "a") as f:  # a new group cut short (not marked complete) is not taken
        del f["checkpoint.new"].attrs["complete"]
    with pytest.raises(Exception, match="no complete checkpoint"):
        read_checkpoint(path)


def test_restart_on_another_backend_is_refused(tmp_path):
    from lattice_solid import BackendError
    path = tmp_path / "c.h5"
    sim = Simulation(scene_of("dimer_walls"))
    w = H5MDWriter(path, every=5)
    sim.run(5, observers=[w, Checkpointer(w, every=5)])
    with pytest.raises(BackendError, match="reference backend"):
        Simulation.from_checkpoint(path, backend="native")


# ----------------------------------------------------------------- the command line
def _lsm(*args, **kw):
    return subprocess.run([sys.executable, "-m", "lattice_solid", *map(str, args)], capture_output=True,
                          text=True, timeout=kw.pop("timeout", 300), **kw)


def _frames(path):
    d = read_h5md(path)
    return d.particles["all"], d.observables


def assert_same_files(a, b):
    pa, oa = _frames(a)
    pb, ob = _frames(b)
    for name in pa:
        assert np.array_equal(pa[name].step, pb[name].step), name
        assert np.array_equal(pa[name].time, pb[name].time), name
        assert same_bits(pa[name].value, pb[name].value), name
    assert set(oa) == set(ob)
    for name in oa:
        assert np.array_equal(oa[name].step, ob[name].step), name
        assert same_bits(oa[name].value, ob[name].value), name


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(_scene_text("gouge2d_spring"))
    return path


def test_cli_restart_continues_the_file(tmp_path, scene_file, backend):
    full, split = tmp_path / "full.h5", tmp_path / "split.h5"
    r = _lsm("run", scene_file, "--steps", 120, "--every", 10, "--out", full, "--backend", backend, "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    r = _lsm("run", scene_file, "--steps", 50, "--every", 10, "--checkpoint-every", 25, "--out", split,
             "--backend", backend, "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    r = _lsm("run", "--restart", split, "--steps", 70, "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    assert_same_files(full, split)
    assert list(_frames(split)[0]["position"].step) == list(range(0, 121, 10))


def test_cli_restart_after_kill_9(tmp_path, scene_file, backend):
    full, killed = tmp_path / "full.h5", tmp_path / "killed.h5"
    proc = subprocess.Popen([sys.executable, "-m", "lattice_solid", "run", str(scene_file), "--steps", "1000000",
                             "--every", "10", "--checkpoint-every", "30", "--out", str(killed), "--backend", backend,
                             "--no-progress", "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:  # until a checkpoint after step 60 and a frame after it exist
            time.sleep(0.05)
            try:
                with h5py.File(killed, "r", locking=False) as f:
                    if f["checkpoint"].attrs["step"] >= 60 and f["particles/all/position/step"][-1] % 30:
                        break
            except Exception:  # the writer is in the middle of a frame
                pass
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    state, attrs, _ = read_checkpoint(killed)
    at = int(attrs["step"])
    assert at >= 60 and at % 30 == 0
    total = at + 70
    r = _lsm("run", scene_file, "--steps", total, "--every", 10, "--out", full, "--backend", backend, "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    r = _lsm("run", "--restart", killed, "--steps", total - at, "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    assert_same_files(full, killed)
