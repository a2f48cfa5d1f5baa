"""The pictures of a slip-event catalogue (``lsm events --plots DIR``), drawn with matplotlib:

- ``stress_time.png``: the plate's shear stress |F_x| / A against time (A the fault length in
  2D, its area in 3D), each event's onset (peak) and end (trough) marked;
- ``frequency_size.png``: the number of events of magnitude >= M against M (log scale), with
  the Gutenberg-Richter line log10 N = a - b (M - Mc) of Aki's b above the completeness Mc;
- ``locations.png``: the map of event locations (x against y: the fault's plane in 3D, the
  section in 2D), sized by magnitude and coloured by onset time, over the midpoints of every
  broken bond (grey).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

NAMES = ("stress_time.png", "frequency_size.png", "locations.png")


def _figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(7, 4.5))
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def _legend(ax) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)


def stress_time(data, out: dict, plate: str, path) -> None:
    series = data.observables[f"plate_force/{plate}"]
    dim = series.value.shape[1]
    edges = np.asarray(data.box.edges, float).reshape(-1)[:dim] if data.box is not None and data.box.edges is not None \
        else np.ones(dim)
    area = float(np.prod(edges[:-1]))
    fig, ax = _figure()
    ax.plot(series.time, np.abs(series.value[:, 0]) / area, lw=0.8, color="k")
    ev = out["events"]
    if ev:
        on = np.searchsorted(series.time, [e.start_time for e in ev])
        end = np.searchsorted(series.time, [e.end_time for e in ev])
        y = np.abs(series.value[:, 0]) / area
        ax.plot(series.time[on], y[on], "v", color="tab:red", ms=5, label="onset")
        ax.plot(series.time[end], y[end], "^", color="tab:blue", ms=5, label="end")
        _legend(ax)
    ax.set_xlabel("time [sqrt(m/k)]")
    ax.set_ylabel(f"shear stress |F_x| / A [k r0 / r0^{dim - 1}]")
    ax.set_title(f"plate {plate}: {len(ev)} events")
    fig.savefig(path, dpi=110)


def frequency_size(out: dict, path) -> None:
    m = np.sort([e.magnitude for e in out["events"] if np.isfinite(e.magnitude)])
    fig, ax = _figure()
    if len(m):
        ax.semilogy(m, np.arange(len(m), 0, -1), "o", ms=4, color="k", label="events")
    b = out["b_value"]
    if b["b"] is not None:
        mm = np.linspace(b["mc"], m.max(), 20)
        ax.semilogy(mm, b["n"] * 10.0 ** (-b["b"] * (mm - b["mc"])), color="tab:red",
                    label=f"b = {b['b']:.2f} +- {b['error']:.2f} (Mc = {b['mc']:.2f})")
    ax.set_xlabel("magnitude M = (2/3) log10 M0")
    ax.set_ylabel("number of events >= M")
    _legend(ax)
    fig.savefig(path, dpi=110)


def locations(data, out: dict, path) -> None:
    fig, ax = _figure()
    if data.broken_bonds is not None and len(data.broken_bonds.step):
        p = data.broken_bonds.position
        ax.plot(p[:, 0], p[:, 1], ".", ms=2, color="0.7", label="broken bonds")
    ev = [e for e in out["events"] if np.isfinite(e.location_x)]
    if ev:
        mag = np.array([e.magnitude for e in ev])
        size = 20.0 + 60.0 * (mag - np.nanmin(mag)) / max(np.nanmax(mag) - np.nanmin(mag), 1e-12) \
            if np.isfinite(mag).any() else np.full(len(ev), 30.0)
        sc = ax.scatter([e.location_x for e in ev], [e.location_y for e in ev], s=np.nan_to_num(size, nan=20.0),
                        c=[e.start_time for e in ev], cmap="viridis", edgecolors="k", label="events")
        fig.colorbar(sc, ax=ax, label="onset time [sqrt(m/k)]")
    ax.set_xlabel("x [r0]")
    ax.set_ylabel("y [r0]")
    ax.set_aspect("equal", adjustable="datalim")
    _legend(ax)
    ax.set_title(f"{len(ev)} event locations")
    fig.savefig(path, dpi=110)


def write_plots(path, out: dict, plate: str, folder) -> list[Path]:
    """The three pictures of ``out`` (events.catalogue of the file at ``path``) into ``folder``."""
    from ..h5md import read_h5md
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data = read_h5md(path)
    files = [folder / name for name in NAMES]
    stress_time(data, out, plate, files[0])
    frequency_size(out, files[1])
    locations(data, out, files[2])
    return files
