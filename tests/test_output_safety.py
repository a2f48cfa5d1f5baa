"""Output that survives faults (``lsm run``): an existing file is never replaced without
--overwrite, a file another run is writing is refused before it is touched, a full disk ends
the run with exit 4 and a readable file, and SIGTERM / SIGHUP / SIGINT stop the run at a step
boundary with a final frame and checkpoint (exit 128 + signum)."""
from __future__ import annotations

import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import h5py
import numpy as np
import pytest

from lattice_solid import read_h5md
from lattice_solid.checkpoint import read_checkpoint, scene_to_toml
from lattice_solid.scene_file import load_scene

SCENE = "examples/lattice2d_tension.toml"


def _lsm(*args, **kw):
    return subprocess.run([sys.executable, "-m", "lattice_solid", *map(str, args)], capture_output=True, text=True,
                          timeout=300, **kw)


def _start(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "lattice_solid", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _wait_for_frames(path, frames, proc, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
        try:
            with h5py.File(path, "r", locking=False) as f:
                if len(f["particles/all/position/step"]) >= frames:
                    return
        except Exception:  # not created yet, or in the middle of a frame
            pass
    raise AssertionError("the run wrote no frames in time")


@pytest.fixture
def scene(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(scene_to_toml(load_scene(SCENE)))
    return path


def test_an_existing_file_is_refused_without_overwrite(tmp_path, scene):
    out = tmp_path / "run.h5"
    out.write_bytes(b"precious")
    r = _lsm("run", scene, "--steps", 5, "--out", out, "--no-progress", "-q")
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "--overwrite" in r.stderr
    assert out.read_bytes() == b"precious"
    r = _lsm("run", scene, "--steps", 5, "--out", out, "--overwrite", "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    assert list(read_h5md(out).particles["all"]["position"].step) == [0, 5]


def test_a_file_being_written_is_refused_before_it_is_touched(tmp_path, scene):
    out = tmp_path / "run.h5"
    first = _start("run", scene, "--steps", 10 ** 7, "--every", 10, "--out", out, "--no-progress", "-q")
    try:
        _wait_for_frames(out, 3, first)
        r = _lsm("run", scene, "--steps", 5, "--out", out, "--overwrite", "--no-progress", "-q")
        assert r.returncode == 2
        assert r.stderr.count("\n") == 1 and "being written by another run" in r.stderr
        assert first.poll() is None  # the first run goes on, its file intact
        _wait_for_frames(out, 6, first)
    finally:
        first.send_signal(signal.SIGTERM)
        first.wait(60)
    assert first.returncode == 128 + signal.SIGTERM
    steps = read_h5md(out).particles["all"]["position"].step
    assert len(steps) >= 6 and list(steps[:6]) == [0, 10, 20, 30, 40, 50]


def _elements(path):
    """{element: (len step, len time, len value)} of every time-dependent element, as HDF5 reads the file."""
    found = {}
    with h5py.File(path, "r") as f:  # (a truncated file raises here)
        f.visititems(lambda name, g: found.setdefault(name, tuple(len(g[k]) for k in ("step", "time", "value")))
                     if isinstance(g, h5py.Group) and "value" in g and "step" in g else None)
    return found


def _assert_cut_short(full, cut, stderr):
    """The run that met the full disk left every element holding the same frames, the full run's
    bits, up to the step its message names (the last frame written)."""
    assert stderr.strip().splitlines()[-1].startswith("error: writing") and "failed" in stderr
    last = int(re.search(r"up to step (\d+)", stderr).group(1))
    a, b = read_h5md(full), read_h5md(cut)
    pos_a, pos_b = a.particles["all"]["position"], b.particles["all"]["position"]
    n = len(pos_b.step)
    assert 2 <= n < len(pos_a.step) and pos_b.step[-1] == last
    assert set(_elements(cut).values()) == {(n, n, n)}, _elements(cut)
    assert np.array_equal(pos_b.step, pos_a.step[:n]) and np.array_equal(pos_b.value, pos_a.value[:n])
    assert b.observables.keys() == a.observables.keys()
    for name, series in b.observables.items():
        assert np.array_equal(series.value, a.observables[name].value[:n]), name


def test_a_full_disk_ends_the_run_with_a_readable_file(tmp_path, scene):
    full, cut = tmp_path / "full.h5", tmp_path / "cut.h5"
    r = _lsm("run", scene, "--steps", 400, "--every", 5, "--out", full, "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    limit = full.stat().st_size // 2

    def small_disk():  # writes past `limit` bytes fail with EFBIG, as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    r = _lsm("run", scene, "--steps", 400, "--every", 5, "--out", cut, "--no-progress", "-q", preexec_fn=small_disk)
    assert r.returncode == 4, r.stderr
    _assert_cut_short(full, cut, r.stderr)


def _can_mount_tmpfs():
    if shutil.which("unshare") is None:
        return False
    with tempfile.TemporaryDirectory() as d:
        return subprocess.run(["unshare", "-rm", "sh", "-c", 'mount -t tmpfs -o size=64k tmpfs "$0"', d],
                              capture_output=True).returncode == 0


@pytest.mark.skipif(not _can_mount_tmpfs(), reason="needs a user and mount namespace (unshare -rm) to mount a tmpfs")
def test_a_full_tmpfs_leaves_a_readable_file_that_restarts(tmp_path, scene):
    """A real full disk (ENOSPC on a tmpfs half the run's size), checkpoints on: the file reads as
    above, and --restart from its last checkpoint ends in the uninterrupted run's frames."""
    full, disk, cut = tmp_path / "full.h5", tmp_path / "disk", tmp_path / "cut.h5"
    run = ["run", scene, "--steps", 400, "--every", 5, "--checkpoint-every", 50, "--no-progress", "-q"]
    r = _lsm(*run, "--out", full)
    assert r.returncode == 0, r.stderr
    disk.mkdir()
    script = tmp_path / "inside.sh"
    script.write_text('size=$1 disk=$2 py=$3; shift 3\nmount -t tmpfs -o size=$size tmpfs "$disk" || exit 99\n'
                      '"$py" -m lattice_solid "$@" 2>"$disk.err"; echo $? >"$disk.rc"; cp "$disk/cut.h5" "$disk.h5"\n')
    subprocess.run(["unshare", "-rm", "sh", *map(str, [script, full.stat().st_size // 2, disk, sys.executable, *run,
                                                       "--out", disk / "cut.h5"])], check=True, timeout=300)
    stderr = (tmp_path / "disk.err").read_text()
    assert (tmp_path / "disk.rc").read_text().strip() == "4", stderr
    assert "No space left on device" in stderr
    (tmp_path / "disk.h5").rename(cut)
    _assert_cut_short(full, cut, stderr)
    _, attrs, _ = read_checkpoint(cut)
    at = int(attrs["step"])
    r = _lsm("run", "--restart", cut, "--steps", 400 - at, "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    a, b = read_h5md(full), read_h5md(cut)
    assert np.array_equal(a.particles["all"]["position"].step, b.particles["all"]["position"].step)
    assert np.array_equal(a.particles["all"]["position"].value, b.particles["all"]["position"].value)
    assert np.array_equal(a.observables["total"].value, b.observables["total"].value)


def test_a_full_disk_ends_the_run_with_exit_4_and_one_line(tmp_path, scene):
    out = tmp_path / "cut.h5"

    def small_disk():  # writes past 400 kB fail with EFBIG, as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, 400_000))

    r = _lsm("run", scene, "--steps", 400, "--every", 5, "--out", out, "--no-progress", "-q", preexec_fn=small_disk)
    assert r.returncode == 4, r.stderr  # (no crash: HDF5 closed the failed file without the writer's handles)
    assert r.stderr.strip().splitlines()[-1].startswith("error: writing") and "failed" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_stops_the_run_with_a_final_frame_and_checkpoint(tmp_path, scene, sig):
    out, full = tmp_path / "run.h5", tmp_path / "full.h5"
    proc = _start("run", scene, "--steps", 10 ** 7, "--every", 10, "--checkpoint-every", 1000, "--out", out,
                  "--no-progress", "-q")
    try:
        _wait_for_frames(out, 4, proc)
    finally:
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig
    assert err.count("\n") == 1 and signal.Signals(sig).name in err
    steps = read_h5md(out).particles["all"]["position"].step
    _, attrs, _ = read_checkpoint(out)
    assert int(attrs["step"]) == steps[-1]  # the final frame and the checkpoint: the step it stopped at
    stop = int(steps[-1])
    total = (stop // 10 + 3) * 10
    r = _lsm("run", "--restart", out, "--steps", total - stop, "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    r = _lsm("run", scene, "--steps", total, "--every", 10, "--out", full, "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    a, b = read_h5md(full).particles["all"]["position"], read_h5md(out).particles["all"]["position"]
    keep = np.isin(b.step, a.step)  # the frame at the stop is extra when the stop was not on a multiple of 10
    assert np.array_equal(b.step[keep], a.step) and np.array_equal(b.value[keep], a.value)


def test_restart_argument_errors_are_one_line(tmp_path, scene):
    out = tmp_path / "run.h5"
    r = _lsm("run", scene, "--steps", 20, "--out", out, "--no-progress", "-q")
    assert r.returncode == 0, r.stderr
    for args in (["--restart", out, scene], ["--restart", tmp_path / "none.h5"], ["--restart", out],
                 [scene]):
        r = _lsm("run", *args, "--steps", 5, "--no-progress", "-q")
        assert r.returncode == 2, (args, r.stderr)
        assert r.stderr.count("\n") == 1, (args, r.stderr)
