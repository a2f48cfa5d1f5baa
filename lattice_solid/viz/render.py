"""Pictures and films of a run from its H5MD file (``lsm render``), drawn with matplotlib.

A frame shows each particle as a disc of its radius coloured by one field (frames.COLOR_FIELDS:
speed, heat, stress, displacement), the intact bonds as thin dark lines over the discs, the bonds
broken by that frame as thicker red lines, and, when the scene is given, the plates' particles
outlined in black and the walls as thick grey lines.  Axes are in r0; the colour bar names the
field and its unit.

3D runs are drawn as a **section** by default: the particles whose sphere the plane ``axis = at``
cuts (default: the middle of the particles along ``axis``, default axis y), each as the disc the
plane cuts from it (radius sqrt(R^2 - h^2) at a distance h < R), with the bonds between two cut
particles.  ``view =
"projection"`` draws every particle projected along ``axis``, the farther first so the near ones
cover them (seen from the side the plane's normal points to: -y for axis y, +x, +z), with the
broken bonds only (the intact ones of every depth would cover the picture).  The plane shown holds the two other axes in order (x-z for axis y).

A film (:func:`render_movie`) draws a range of frames with one colour scale and one view box
(both over the whole range) and pipes them to ffmpeg (imageio-ffmpeg's binary, else an
``ffmpeg`` on PATH): H.264 in .mp4, a palette GIF in .gif.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .frames import Frames, InputError

VIEWS = ("section", "projection")
AXES = "xyz"
MOVIE_SUFFIXES = (".mp4", ".gif")
DEFAULT_SIZE = (800, 600)
BROKEN_COLOR = "#e41a1c"


@dataclass
class Layout:
    """Where the data lies in the picture: the plane's two axes, the data box shown and the
    axes' box in pixels (x from the left, y from the top), so a test can find a particle."""

    axes: tuple
    xlim: tuple
    ylim: tuple
    box_px: tuple  # (left, top, right, bottom) of the plotting area in pixels
    size: tuple    # (width, height) in pixels

    def pixel(self, point) -> tuple[int, int]:
        """(row, column) of a point (its two plane coordinates, in r0) in the picture."""
        u, v = float(point[0]), float(point[1])
        left, top, right, bottom = self.box_px
        col = left + (u - self.xlim[0]) / (self.xlim[1] - self.xlim[0]) * (right - left)
        row = bottom - (v - self.ylim[0]) / (self.ylim[1] - self.ylim[0]) * (bottom - top)
        return int(round(row)), int(round(col))


class Renderer:
    """Draws frames of ``frames`` coloured by ``color``.  ``size`` (width, height) in pixels;
    ``scene`` (a Scene, optional) gives the plates and walls; ``view``, ``axis``, ``at`` choose
    the 3D section or projection (module docstring).  ``picked``: the frame indices the colour
    scale and the view box are taken over (default: every frame)."""

    def __init__(self, frames: Frames, color: str = "speed", size=DEFAULT_SIZE, scene=None,
                 view: str = "section", axis: str = "y", at: float | None = None, picked=None,
                 bonds: bool = True, cmap: str = "viridis"):
        self.frames = frames
        self.color = frames.check_field(color)
        if view not in VIEWS:
            raise InputError("--view", view, f"must be one of {', '.join(VIEWS)}")
        if axis not in AXES[:frames.dim]:
            raise InputError("--axis", axis, f"must be one of {', '.join(AXES[:frames.dim])}")
        w, h = size
        if not (64 <= w <= 8192 and 64 <= h <= 8192):
            raise InputError("--size", f"{w}x{h}", "width and height must be in 64..8192 pixels")
        if scene is not None and scene.n != frames.n:
            raise InputError("--scene", "scene", f"has {scene.n} particles, {frames.path} {frames.n}")
        self.size = (int(w), int(h))
        self.scene = scene
        self.view, self.cmap, self.draw_bonds = view, cmap, bonds
        self.picked = list(range(frames.count)) if picked is None else list(picked)
        d = frames.dim
        if d == 2:
            self.plane, self.normal = (0, 1), None
        else:
            self.normal = AXES.index(axis)
            self.plane = tuple(a for a in range(3) if a != self.normal)
        x = frames.position[self.picked]
        if d == 3 and at is None:
            at = 0.5 * (x[..., self.normal].min() + x[..., self.normal].max())
        self.at = at
        values = np.concatenate([frames.field(self.color, k) for k in self.picked])
        lo, hi = float(np.min(values)), float(np.max(values))
        if hi <= lo:
            hi = lo + (abs(lo) * 1e-9 or 1.0)
        self.vmin, self.vmax = lo, hi
        pad = 2.0 * float(frames.radius.max())
        u, v = x[..., self.plane[0]], x[..., self.plane[1]]
        self.xlim = (float(u.min()) - pad, float(u.max()) + pad)
        self.ylim = (float(v.min()) - pad, float(v.max()) + pad)
        self._fig = None

    # ------------------------------------------------------------------ drawing
    def _visible(self, k: int):
        """(indices, disc radii, depth order) of the particles drawn at frame k."""
        f = self.frames
        r = f.radius
        if f.dim == 2:
            return np.arange(f.n), r
        depth = f.position[k][:, self.normal]
        if self.view == "projection":
            order = np.argsort(-depth if self.normal == 1 else depth)  # the viewer on the -y side (or +x/+z)
            return order, r[order]
        h = depth - self.at
        keep = np.flatnonzero(np.abs(h) < r)
        return keep, np.sqrt(np.maximum(r[keep] ** 2 - h[keep] ** 2, 0.0))

    def figure(self, k: int):
        """The matplotlib Figure of frame k (made once, redrawn for each frame)."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import EllipseCollection
        from matplotlib.colors import Normalize
        from matplotlib.figure import Figure

        f = self.frames
        k = f.check_frame(k)
        w, h = self.size
        dpi = 100
        if self._fig is None:
            self._fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
            FigureCanvasAgg(self._fig)
        fig = self._fig
        fig.clear()
        ax = fig.add_axes((0.08, 0.1, 0.74, 0.82))
        cax = fig.add_axes((0.86, 0.1, 0.03, 0.82))
        a, b = self.plane
        idx, disc = self._visible(k)
        x = f.position[k]
        norm = Normalize(self.vmin, self.vmax)
        values = f.field(self.color, k)[idx]
        discs = EllipseCollection(2 * disc, 2 * disc, np.zeros(len(idx)), units="xy",
                                  offsets=np.column_stack([x[idx, a], x[idx, b]]), offset_transform=ax.transData,
                                  cmap=self.cmap, norm=norm, linewidths=0.0, zorder=1)
        discs.set_array(values)
        ax.add_collection(discs)
        if self.scene is not None:
            self._draw_plates(ax, k, idx, disc)
        if self.draw_bonds and len(f.bonds):
            self._draw_bonds(ax, k, idx)
        if self.scene is not None:
            self._draw_walls(ax)
        ax.set_xlim(*self.xlim)
        ax.set_ylim(*self.ylim)
        ax.set_aspect("equal", adjustable="box", anchor="C")
        ax.set_xlabel(f"{AXES[a]} [r0]")
        ax.set_ylabel(f"{AXES[b]} [r0]")
        broken = int((~f.bonds_intact[k]).sum()) if len(f.bonds) else 0
        where = ""
        if f.dim == 3:
            where = (f"; section {AXES[self.normal]} = {self.at:.4g}" if self.view == "section"
                     else f"; projection along {AXES[self.normal]}")
        ax.set_title(f"frame {k}: step {int(f.step[k])}, t = {f.time[k]:.4g} t0; {broken} bonds broken{where}",
                     fontsize=9)
        bar = fig.colorbar(discs, cax=cax)
        bar.set_label(f.label(self.color))
        fig.canvas.draw()
        return fig

    def _draw_bonds(self, ax, k, idx):
        from matplotlib.collections import LineCollection

        f = self.frames
        a, b = self.plane
        seg = f.bond_segments(k)[:, :, [a, b]]
        shown = np.ones(len(f.bonds), bool)
        if f.dim == 3 and self.view == "section":
            inside = np.zeros(f.n, bool)
            inside[idx] = True
            shown = inside[f.bonds[:, 0]] & inside[f.bonds[:, 1]]
        intact = f.bonds_intact[k]
        if f.dim == 3 and self.view == "projection":
            shown = ~intact  # the broken bonds only
        scale = min(1.0, 40.0 / max(1.0, np.sqrt(f.n)))
        ax.add_collection(LineCollection(seg[shown & intact], colors="0.15", linewidths=0.6 * scale + 0.2, zorder=2))
        ax.add_collection(LineCollection(seg[shown & ~intact], colors=BROKEN_COLOR, linewidths=1.6 * scale + 0.6,
                                         zorder=3))

    def _draw_plates(self, ax, k, idx, disc):
        from matplotlib.collections import EllipseCollection

        f = self.frames
        a, b = self.plane
        pos = {int(i): j for j, i in enumerate(idx)}
        for plate in self.scene.plates:
            mine = [pos[int(i)] for i in plate.particles if int(i) in pos]
            if not mine:
                continue
            x = f.position[k][idx[mine]]
            ax.add_collection(EllipseCollection(2 * disc[mine], 2 * disc[mine], np.zeros(len(mine)), units="xy",
                                                offsets=np.column_stack([x[:, a], x[:, b]]),
                                                offset_transform=ax.transData, facecolors="none",
                                                edgecolors="black", linewidths=1.5, zorder=1.5))

    def _draw_walls(self, ax):
        """Each wall's line in the plane shown: where its plane meets the section plane (3D
        section), or its trace when it is seen edge on (2D, or a projection along the wall)."""
        a, b = self.plane
        (u0, u1), (v0, v1) = self.xlim, self.ylim
        for wall in self.scene.walls:
            p, n = np.asarray(wall.point, float), np.asarray(wall.normal, float)
            c = 0.0
            if self.frames.dim == 3:
                if self.view == "projection" and abs(n[self.normal]) > 1e-9:
                    continue  # not edge on: it covers the view
                c = n[self.normal] * (self.at - p[self.normal]) if self.view == "section" else 0.0
            na, nb = n[a], n[b]
            if abs(na) < 1e-12 and abs(nb) < 1e-12:
                continue  # parallel to the section
            # na (u - pa) + nb (v - pb) + c = 0
            if abs(nb) >= abs(na):
                us = np.array([u0, u1])
                vs = p[b] - (na * (us - p[a]) + c) / nb
            else:
                vs = np.array([v0, v1])
                us = p[a] - (nb * (vs - p[b]) + c) / na
            ax.plot(us, vs, color="0.45", linewidth=3.0, solid_capstyle="butt", zorder=4)

    def layout(self) -> Layout:
        """Where the last drawn frame's data lies in pixels."""
        fig = self._fig
        ax = fig.axes[0]
        w, h = self.size
        bb = ax.get_window_extent()  # pixels from the bottom left
        return Layout(self.plane, tuple(ax.get_xlim()), tuple(ax.get_ylim()),
                      (bb.x0, h - bb.y1, bb.x1, h - bb.y0), (w, h))

    def rgb(self, k: int) -> np.ndarray:
        """(height, width, 3) uint8 picture of frame k."""
        fig = self.figure(k)
        return np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()


# ---------------------------------------------------------------------- output
def render_frame(frames: Frames, k: int, out, **options) -> Layout:
    """Write frame k as a PNG to ``out``; ``options`` as for :class:`Renderer`.  The file appears
    only once it is complete."""
    out = _check_out(out, (".png",), "--out")
    k = frames.check_frame(k)
    r = Renderer(frames, picked=[k], **options)
    fig = r.figure(k)
    tmp = out.with_name(f".{out.name}.part.png")
    try:
        fig.savefig(tmp, dpi=fig.dpi, format="png")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return r.layout()


def ffmpeg_exe() -> str | None:
    """The ffmpeg binary: imageio-ffmpeg's, else one on PATH, else None."""
    try:
        import imageio_ffmpeg
        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception:  # not installed, or its binary is missing
        return shutil.which("ffmpeg")


def render_movie(frames: Frames, out, picked, fps: float = 10.0, **options) -> int:
    """Write the frames ``picked`` (indices) as a film to ``out`` (.mp4: H.264; .gif); returns
    the number of frames written.  Nothing is left at ``out`` when it fails."""
    out = _check_out(out, MOVIE_SUFFIXES, "--movie")
    exe = ffmpeg_exe()
    if exe is None:
        raise InputError("--movie", str(out), "needs ffmpeg: pip install 'lattice-solid[viz]' (imageio-ffmpeg) "
                                              "or apt-get install ffmpeg")
    picked = [frames.check_frame(k, "--frames") for k in picked]
    w, h = options.pop("size", DEFAULT_SIZE)
    if out.suffix == ".mp4":  # H.264 in yuv420p wants even sizes
        w, h = w + w % 2, h + h % 2
    r = Renderer(frames, picked=picked, size=(w, h), **options)
    tmp = out.with_name(f".{out.stem}.part{out.suffix}")
    if out.suffix == ".mp4":
        codec = ["-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "20"]
    else:
        codec = ["-vf", "split[a][b];[a]palettegen[p];[b][p]paletteuse"]
    cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", f"{fps:g}", "-i", "-", *codec, "-r", f"{fps:g}", str(tmp)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    ok = False
    try:
        for k in picked:
            proc.stdin.write(r.rgb(k).tobytes())
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace")
        if proc.wait() != 0:
            raise OSError(f"ffmpeg failed writing {out}: {' '.join(err.split())[:300]}")
        os.replace(tmp, out)
        ok = True
    finally:
        if not ok:
            proc.kill()
            proc.wait()
        tmp.unlink(missing_ok=True)
    return len(picked)


def _check_out(out, suffixes, field: str) -> Path:
    out = Path(out)
    if out.suffix.lower() not in suffixes:
        raise InputError(field, str(out), f"must end in {' or '.join(suffixes)}")
    if out.is_dir():
        raise InputError(field, str(out), "is a directory")
    if not out.parent.is_dir():
        raise InputError(field, str(out), f"directory {str(out.parent)!r} does not exist")
    return out


def parse_size(text: str) -> tuple[int, int]:
    """``WxH`` in pixels, each in 64..8192, else InputError naming --size."""
    try:
        w, h = (int(t) for t in text.lower().split("x"))
    except ValueError:
        raise InputError("--size", text, "must be WIDTHxHEIGHT in pixels, e.g. 800x600") from None
    if not (64 <= w <= 8192 and 64 <= h <= 8192):
        raise InputError("--size", text, "width and height must be in 64..8192 pixels")
    return w, h
