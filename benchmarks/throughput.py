"""Reference throughput: particle-steps per second for a 2D bonded triangular lattice.

    python benchmarks/throughput.py [--n 10000] [--steps 200] [--repeats 5] [--out bench-out/throughput.json]

Median of repeats with the spread, JSON out with machine facts; never asserted by a test.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np
import scipy

from lattice_solid import Params, Simulation, triangular_lattice


def machine_facts() -> dict:
    cpu = ""
    try:
        cpu = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=False,
                                cwd=Path(__file__).resolve().parent).stdout.strip()  # (the checkout's, from any cwd)
    except OSError:
        commit = ""
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "commit": commit, "date": time.strftime("%Y-%m-%dT%H:%M:%S")}


def lattice_scene(n: int):
    side = int(round(np.sqrt(n)))
    return triangular_lattice(side, side, periodic=(True, True), random_velocity=0.01, seed=1,
                              params=Params(break_strain=0.1, dt=0.05))


def measure(backend: str, n: int, steps: int, repeats: int) -> dict:
    scene = lattice_scene(n)
    sim = Simulation(scene, backend=backend)
    sim.run(10)  # warm-up: first neighbour build, caches
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.run(steps)
        rates.append(steps * scene.n / (time.perf_counter() - t0))
    return {"backend": backend, "scene": "2D bonded triangular lattice, periodic", "particles": scene.n,
            "bonds": int(len(scene.bonds)), "steps_per_repeat": steps, "repeats": repeats,
            "particle_steps_per_second_median": statistics.median(rates),
            "spread_min_max": [min(rates), max(rates)],
            "ns_per_particle_step": 1e9 / statistics.median(rates)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="bench-out/throughput.json")
    args = ap.parse_args(argv)
    result = {"machine": machine_facts(), "results": [measure("reference", args.n, args.steps, args.repeats)]}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    for r in result["results"]:
        print(f"{r['backend']:10s} N={r['particles']:7d}  {r['particle_steps_per_second_median']:.3e} particle-steps/s "
              f"(min {r['spread_min_max'][0]:.3e}, max {r['spread_min_max'][1]:.3e})")


if __name__ == "__main__":
    main()
