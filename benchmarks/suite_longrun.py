"""Suite 6, long runs: a bonded fault for 2e6 steps and a frictional gouge for 1e6 steps, native,
each written to H5MD as it goes.  Along each run the resident memory (RSS) is sampled; from the
file afterwards the energy ledger's residual is read against the step and against the energy that
flowed through the model.

Scenes (the examples' tables, built in code): ``fault``, examples/lattice2d_fault_shear.toml
(24 x 16 triangular lattice, bonds cut across the mid-plane, plates sheared at +-0.005 with a
normal force on the top one, damping 0.05, dt 0.05); ``gouge``, examples/gouge2d_shear.toml with
the spring friction law (300 grains, rough plates, top plate at 0.005 under a normal force,
dt 0.1).  Quick sizes: 2e4 steps each.

Figures per run:

- ``rss``: RSS at each sample; ``rss_growth_bytes``: the growth that a line fitted through the
  samples after the first tenth of the run makes over that part (``flat``: below
  FLAT_BYTES, which a run keeping 4 kB per frame exceeds);
- ``residual``: the ledger's ``residual`` (total minus its value at step 0), kept at 201 frames; its
  growth rate per step (least-squares slope against the step, over the whole run and over each
  half) and per unit of energy flow (slope against the flow); the energy flow at a frame is the
  sum of |change| of the plates' and gravity's work over the frames before it: the energy the
  drive has put in or taken out (the fits use every frame);
- the frames the file holds, the file's size and particle-steps/s (one run: the residual is
  deterministic, and memory is sampled along the run).
Native at 1 thread (the bits, and so the residual, are the same at any thread count).
"""
from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from . import harness as H

NAME = "longrun"
TITLE = "long runs: memory along 2e6 steps of a bonded fault and 1e6 of a gouge; the energy residual's growth"

FLAT_BYTES = 2 << 20  # largest RSS growth after the first tenth of a run that counts as flat
FRAMES, SAMPLES = 1000, 200  # H5MD frames and RSS samples per run

FAULT = {"build": {"kind": "triangular_lattice", "nx": 24, "ny": 16, "periodic": [True, False], "fault": True,
                   "plate_rows": 1},
         "params": {"k_bond": 1.0, "k_contact": 1.0, "break_strain": 0.05, "damping": 0.05, "restitution": 0.8,
                    "dt": 0.05},
         "plates": [{"name": "bottom", "drive": ["velocity", "velocity"], "value": [-0.005, 0.0]},
                    {"name": "top", "drive": ["velocity", "force"], "value": [0.005, -0.5]}]}
GOUGE = {"build": {"kind": "granular_assembly", "n": 300, "dim": 2, "r_min": 0.4, "r_max": 0.6, "width": 15.0,
                   "seed": 7, "settle_steps": 2000},
         "params": {"k_contact": 1.0, "restitution": 0.5, "friction": "spring", "mu_static": 0.6,
                    "mu_dynamic": 0.5, "dt": 0.1},
         "plates": [{"name": "bottom", "drive": ["velocity", "velocity"], "value": [0.0, 0.0]},
                    {"name": "top", "drive": ["velocity", "force"], "value": [0.005, -0.15]}]}
RUNS = {"fault": (FAULT, 2_000_000), "gouge": (GOUGE, 1_000_000)}


def rss_bytes() -> int:
    """This process's resident memory now (Linux: /proc/self/statm), else its peak (getrusage)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        import resource
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class RssSampler:
    """Observer: (step, RSS) every ``every`` steps."""

    def __init__(self, every: int):
        self.every, self.steps, self.rss = every, [], []

    def attach(self, sim):
        pass

    def __call__(self, sim):
        self.steps.append(int(sim.engine.step))
        self.rss.append(rss_bytes())

    def close(self, sim):
        pass


def rss_growth(steps, rss) -> float:
    """Bytes a least-squares line through the samples after the first tenth of the run grows over them."""
    steps, rss = np.asarray(steps, float), np.asarray(rss, float)
    keep = steps >= steps[0] + 0.1 * (steps[-1] - steps[0])
    s, r = steps[keep], rss[keep]
    return float(np.polyfit(s, r, 1)[0] * (s[-1] - s[0])) if len(s) > 2 else 0.0


def _slope(x, y) -> float | None:
    x, y = np.asarray(x, float), np.asarray(y, float)
    return float(np.polyfit(x, y, 1)[0]) if len(x) > 2 and np.ptp(x) > 0 else None


def energy_flow(obs) -> np.ndarray:
    """Per frame: the sum of |change| of the plates' and gravity's work over the frames before it."""
    flow = 0.0
    for key in ("plate_work", "gravity_work"):
        if key in obs:
            flow = flow + np.concatenate([[0.0], np.cumsum(np.abs(np.diff(obs[key].value)))])
    return np.asarray(flow, float)


def long_run(table: dict, steps: int, out: Path, threads: int = 1, observers=()) -> dict:
    """Run the scene of ``table`` natively for ``steps``, H5MD every steps / FRAMES, RSS every
    steps / SAMPLES; the figures of the module docstring."""
    from lattice_solid import H5MDWriter, Simulation, read_h5md
    from lattice_solid.scene_file import scene_from_dict

    scene = scene_from_dict(table)
    sim = Simulation(scene, backend="native", threads=threads)
    every = max(1, steps // FRAMES)
    sampler = RssSampler(max(1, steps // SAMPLES))
    writer = H5MDWriter(out, every=every)
    t0 = time.perf_counter()
    sim.run(steps, observers=[writer, sampler, *observers])
    wall = time.perf_counter() - t0
    data = read_h5md(out)
    obs = data.observables
    step, residual, flow = obs["residual"].step, obs["residual"].value, energy_flow(obs)
    half = len(step) // 2
    pick = np.unique(np.linspace(0, len(step) - 1, SAMPLES + 1).astype(int))  # the series kept: 201 frames
    growth = rss_growth(sampler.steps, sampler.rss)
    return {"particles": scene.n, "steps": steps, "every": every, "frames": len(step),
            "frames_expected": steps // every + 1, "file_bytes": out.stat().st_size,
            "particle_steps_per_second": H.summarize([scene.n * steps / wall]), "wall_seconds": wall,
            "rss": {"steps": sampler.steps, "bytes": sampler.rss}, "rss_growth_bytes": growth,
            "rss_first": sampler.rss[0], "rss_max": max(sampler.rss), "flat": abs(growth) < FLAT_BYTES,
            "residual": {k: v[pick].tolist() for k, v in (("steps", step), ("value", residual), ("flow", flow))},
            "residual_end": float(residual[-1]), "residual_max_abs": float(np.abs(residual).max()),
            "energy_flow_end": float(flow[-1]), "heat_end": float(obs["heat"].value[-1]),
            "residual_per_step": _slope(step, residual),
            "residual_per_step_halves": [_slope(step[:half], residual[:half]), _slope(step[half:], residual[half:])],
            "residual_per_flow": _slope(flow, residual)}


def run(ctx) -> dict:
    if not H.native_available():
        return {"results": {"runs": {}, "skipped": "the native core is not built"},
                "table": {"columns": ["run"], "rows": [["skipped: no native core"]]}, "notes": []}
    tmp = Path(tempfile.mkdtemp(prefix="lsm-bench-longrun-"))
    runs = {}
    try:
        for name, (table, steps) in RUNS.items():
            steps = 20_000 if ctx.quick else steps
            r = runs[name] = long_run(table, steps, tmp / f"{name}.h5")
            ctx.log(f"  {name}: {steps} steps, N={r['particles']}, {r['wall_seconds']:.0f} s, RSS growth "
                    f"{r['rss_growth_bytes'] / 2**20:.2f} MiB, residual {r['residual_end']:.3e}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    cols = ["run", "N", "steps", "frames", "RSS first MiB", "RSS max MiB", "RSS growth MiB", "flat",
            "residual end", "residual / step", "residual / flow", "energy flow", "particle-steps/s"]
    rows = [[k, r["particles"], r["steps"], r["frames"], r["rss_first"] / 2**20, r["rss_max"] / 2**20,
             r["rss_growth_bytes"] / 2**20, r["flat"], r["residual_end"], r["residual_per_step"],
             r["residual_per_flow"], r["energy_flow_end"], H.med(r["particle_steps_per_second"])]
            for k, r in runs.items()]
    panels = [{"title": "resident memory", "xlabel": "step", "ylabel": "RSS (MiB)",
               "series": {k: (r["rss"]["steps"], [b / 2**20 for b in r["rss"]["bytes"]], "-") for k, r in runs.items()}},
              {"title": "energy residual", "xlabel": "step", "ylabel": "residual (total - total(0))",
               "series": {k: (r["residual"]["steps"], r["residual"]["value"], "-") for k, r in runs.items()}},
              {"title": "residual against energy flow", "xlabel": "energy flow (sum |d plate work|)",
               "ylabel": "residual", "series": {k: (r["residual"]["flow"], r["residual"]["value"], "-")
                                                for k, r in runs.items()}}]
    plot = H.plot_series(ctx.out / "longrun.png", panels, title=TITLE, ncols=3)
    notes = [f"flat: the RSS growth of a line fitted after the first tenth of the run is below {FLAT_BYTES >> 20} MiB",
             "residual / step and / flow: least-squares slopes of the ledger's residual against the step and against "
             "the energy flow (sum of |change| of the plates' and gravity's work); one run each, native at 1 thread"]
    return {"results": {"runs": runs}, "table": {"columns": cols, "rows": rows}, "plots": [plot], "notes": notes}
