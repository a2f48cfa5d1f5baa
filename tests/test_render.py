"""Pictures and films of a run (lattice_solid.viz.render, ``lsm render``): the PNG decodes at its
size and is not blank, a particle's colour follows the field, broken bonds are red, a film has
its frames, and bad input is one error line with exit 2 and no file."""
from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from lattice_solid import Wall, cli
from lattice_solid.viz.frames import load_frames
from lattice_solid.viz.render import BROKEN_COLOR, Renderer, ffmpeg_exe, render_frame, render_movie
from viz_runs import FAST, lattice_2d, run2d, run3d, write_2d  # noqa: F401 (run2d, run3d: fixtures)

SIZE = (400, 300)



def _inside(frames, k, i):
    """A point inside particle i's disc, between its bonds (they run at multiples of 60 degrees
    from its centre in the triangular lattice): 0.6 R at 30 degrees."""
    r = 0.6 * frames.radius[i]
    return frames.position[k][i] + r * np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)])


def _rgb(png, row, col):
    return imread(png)[row, col, :3]


def test_png_has_its_size_and_is_not_blank(run2d, tmp_path):
    out = tmp_path / "f.png"
    assert cli.main(["render", str(run2d), "--frame", "0", "--out", str(out), "--size", "400x300"]) == 0
    img = imread(out)
    assert img.shape[:2] == (300, 400)
    assert img[..., :3].std() > 0.1  # discs, lines and the colour bar on white
    assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 50


def test_the_fast_particle_has_another_colour(run2d, tmp_path):
    frames = load_frames(run2d)
    speed = frames.field("speed", 0)
    assert speed[FAST] > 0.5 and np.all(np.delete(speed, FAST) == 0)
    out = tmp_path / "speed.png"
    lay = render_frame(frames, 0, out, color="speed", size=SIZE)
    fast = _rgb(out, *lay.pixel(_inside(frames, 0, FAST)))
    rest = [_rgb(out, *lay.pixel(_inside(frames, 0, i))) for i in (11, 33, 77)]
    for other in rest:
        assert np.abs(fast - other).sum() > 0.5, (fast, other)  # viridis' top against its bottom
        assert np.allclose(other, rest[0], atol=0.02)  # the resting particles share one colour
    # the same frame coloured by displacement (zero everywhere at frame 0): one colour for all
    out = tmp_path / "disp.png"
    lay = render_frame(frames, 0, out, color="displacement", size=SIZE)
    assert np.allclose(_rgb(out, *lay.pixel(_inside(frames, 0, FAST))),
                       _rgb(out, *lay.pixel(_inside(frames, 0, 11))), atol=0.02)


def test_displacement_colour_grows_with_the_displacement(run2d, tmp_path):
    frames = load_frames(run2d)
    k = frames.count - 1
    d = frames.field("displacement", k)
    assert d[FAST] == d.max() and d[FAST] > 10 * np.median(d)
    out = tmp_path / "disp.png"
    lay = render_frame(frames, k, out, color="displacement", size=SIZE)
    still = int(np.argmin(d))
    at = frames.position[k][FAST]
    assert lay.xlim[0] < at[0] < lay.xlim[1] and lay.ylim[0] < at[1] < lay.ylim[1]
    a = _rgb(out, *lay.pixel(at))
    b = _rgb(out, *lay.pixel(_inside(frames, k, still)))
    assert np.abs(a - b).sum() > 0.5


def test_broken_bonds_are_drawn_red(run2d, tmp_path):
    frames = load_frames(run2d)
    k = frames.count - 1
    broken = np.flatnonzero(~frames.bonds_intact[k])
    assert len(broken) and frames.bonds_intact[0].all()
    out = tmp_path / "b.png"
    lay = render_frame(frames, k, out, size=(800, 600))
    seg = frames.bond_segments(k)
    red = np.array([int(BROKEN_COLOR[i:i + 2], 16) / 255 for i in (1, 3, 5)])
    hits = sum(np.abs(_rgb(out, *lay.pixel(seg[b].mean(axis=0))) - red).sum() < 0.3 for b in broken)
    assert hits >= 0.8 * len(broken), (hits, len(broken))
    # without bonds those pixels are not red
    out2 = tmp_path / "nob.png"
    render_frame(frames, k, out2, size=(800, 600), bonds=False)
    hits = sum(np.abs(_rgb(out2, *lay.pixel(seg[b].mean(axis=0))) - red).sum() < 0.3 for b in broken)
    assert hits == 0


def test_plates_and_walls_from_the_scene(run2d, tmp_path):
    scene = lattice_2d()
    scene.walls = [Wall(np.array([0.0, -0.2]), np.array([0.0, 1.0]))]
    frames = load_frames(run2d)
    out = tmp_path / "p.png"
    lay = render_frame(frames, 0, out, size=(800, 600), scene=scene, bonds=False)
    wall = _rgb(out, *lay.pixel((5.0, -0.2)))
    assert np.allclose(wall, 0.45, atol=0.05)  # the wall's grey line
    i = int(scene.plates[0].particles[0])
    x = frames.position[0][i]
    rim = _rgb(out, *lay.pixel(x + np.array([0.0, frames.radius[i]])))
    assert rim.max() < 0.1  # the plate's black outline
    bare = render_frame(frames, 0, tmp_path / "q.png", size=(800, 600), bonds=False)
    disc = _rgb(tmp_path / "q.png", *bare.pixel(x + np.array([0.0, frames.radius[i]])))
    assert np.abs(disc - rim).sum() > 0.4  # viridis' dark violet, not black


@pytest.mark.parametrize("view", ["section", "projection"])
def test_3d_section_and_projection(run3d, tmp_path, view):
    frames = load_frames(run3d)
    out = tmp_path / f"{view}.png"
    assert cli.main(["render", str(run3d), "--out", str(out), "--size", "320x240", "--view", view]) == 0
    img = imread(out)
    assert img.shape[:2] == (240, 320) and img[..., :3].std() > 0.05
    r = Renderer(frames, view=view, size=(320, 240))
    shown, _ = r._visible(0)
    if view == "section":  # the plane y = middle cuts some spheres only
        h = np.abs(frames.position[0][:, 1] - r.at)
        assert set(shown) == set(np.flatnonzero(h < frames.radius)) and 0 < len(shown) < frames.n
    else:
        assert sorted(shown) == list(range(frames.n))


@pytest.mark.skipif(ffmpeg_exe() is None, reason="no ffmpeg (pip install imageio-ffmpeg, the 'viz' extra)")
@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_movie_has_the_frames(run2d, tmp_path, suffix):
    out = tmp_path / f"film{suffix}"
    frames = load_frames(run2d)
    n = render_movie(frames, out, [1, 2, 3, 4], fps=5, size=(321, 240))
    assert n == 4 and out.exists() and not list(tmp_path.glob(".*part*"))
    if suffix == ".mp4":
        imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
        reader = imageio_ffmpeg.read_frames(str(out))
        meta = next(reader)
        assert tuple(meta["size"]) == (322, 240)  # H.264 wants even sizes
        pictures = list(reader)
    else:
        from PIL import Image, ImageSequence
        with Image.open(out) as im:
            assert im.size == (321, 240)
            pictures = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]
    assert len(pictures) == 4


@pytest.mark.skipif(ffmpeg_exe() is None, reason="no ffmpeg (pip install imageio-ffmpeg, the 'viz' extra)")
def test_movie_from_the_command_line(run2d, tmp_path, capsys):
    out = tmp_path / "m.gif"
    assert cli.main(["render", str(run2d), "--movie", str(out), "--frames", "0:5:2", "--size", "200x150"]) == 0
    assert "3 frames" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["missing.h5", "--out", "{out}"], "error: RUN.h5 = 'missing.h5': no such file"),
    (["{run}", "--frame", "5", "--out", "{out}"], "error: --frame = 5: must be a frame index in 0..4"),
    (["{run}", "--frame", "-1", "--out", "{out}"], "error: --frame = -1: must be a frame index in 0..4"),
    (["{run}", "--color", "pressure", "--out", "{out}"], "error: --color = 'pressure': must be one of speed, heat"),
    (["{run}", "--color", "stress", "--out", "{out}"], "error: --color = 'stress': {run} has no per-particle stress"),
    (["{nh}", "--color", "heat", "--out", "{out}"], "error: --color = 'heat': {nh} has no particles/all/heat"),
    (["{run}", "--size", "10x10", "--out", "{out}"], "error: --size = '10x10': width and height must be in"),
    (["{run}", "--out", "{dir}/frame.jpg"], "error: --out = '{dir}/frame.jpg': must end in .png"),
    (["{run}", "--movie", "{dir}/film.mp4", "--frames", "3:1"], "error: --frames = '3:1': selects no frame"),
    (["{run}", "--movie", "{dir}/film.avi"], "error: --movie = '{dir}/film.avi': must end in .mp4 or .gif"),
    (["{run}", "--view", "side", "--out", "{out}"], "error: --view = 'side': must be one of section, projection"),
])
def test_bad_input_is_one_line_exit_2_and_no_file(run2d, tmp_path, capsys, argv, message):
    nh = write_2d(tmp_path / "noheat.h5", steps=20, fields=("position", "velocity"))
    out = tmp_path / "frame.png"
    names = dict(run=run2d, out=out, nh=nh, dir=tmp_path)
    argv = [a.format(**names) for a in argv]
    before = set(tmp_path.iterdir())
    assert cli.main(["render", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith(message.format(**names)), err
    assert err.count("\n") == 1
    assert set(tmp_path.iterdir()) == before


def test_stress_colour_from_a_per_particle_stress_element(run2d, tmp_path):
    """A file with particles/all/stress (T, N, 2, 2): colour by sqrt(J2), which is tau for a
    pure shear tau and 0 for an isotropic stress."""
    import shutil

    import h5py

    path = tmp_path / "stress.h5"
    shutil.copyfile(run2d, path)
    with h5py.File(path, "a") as f:
        pos = f["particles/all/position"]
        t, n = pos["value"].shape[:2]
        s = np.zeros((t, n, 2, 2))
        s[:, :, 0, 0] = s[:, :, 1, 1] = -3.0  # a pressure: no shear
        s[:, 11, 0, 1] = s[:, 11, 1, 0] = 0.25
        g = f.create_group("particles/all/stress")
        g["step"], g["time"] = pos["step"], pos["time"]
        g["value"] = s
    frames = load_frames(path)
    value = frames.field("stress", 0)
    assert value[11] == pytest.approx(0.25) and np.allclose(np.delete(value, 11), 0.0)
    assert frames.label("stress") == "per-particle shear stress sqrt(J2) [k]"
    out = tmp_path / "s.png"
    assert cli.main(["render", str(path), "--frame", "0", "--color", "stress", "--out", str(out)]) == 0
    lay = Renderer(frames, color="stress", picked=[0])
    lay.figure(0)
    lay = lay.layout()
    sheared = _rgb(out, *lay.pixel(_inside(frames, 0, 11)))
    other = _rgb(out, *lay.pixel(_inside(frames, 0, 33)))
    assert np.abs(sheared - other).sum() > 0.5


def test_plates_from_the_scene_the_file_holds(run2d, tmp_path):
    """Without --scene, lsm render draws the plates of the scene stored in the run's file: the
    same picture as with the scene given."""
    from lattice_solid import save_scene

    given, stored = tmp_path / "given.toml", tmp_path / "stored.png"
    save_scene(lattice_2d(), given)
    assert cli.main(["render", str(run2d), "--frame", "0", "--out", str(stored), "--size", "400x300"]) == 0
    assert cli.main(["render", str(run2d), "--frame", "0", "--out", str(tmp_path / "g.png"), "--size", "400x300",
                     "--scene", str(given)]) == 0
    bare = tmp_path / "bare.png"
    render_frame(load_frames(run2d), 0, bare, size=(400, 300))
    assert np.array_equal(imread(stored), imread(tmp_path / "g.png"))
    assert not np.array_equal(imread(stored), imread(bare))  # the plates' outlines are drawn
