"""Native-core throughput: particle-steps per second, native at 1 and 2 threads vs the reference,
measured in the same run (repeats alternate between the configurations), JSON out.

    python benchmarks/native_throughput.py [--quick] [--out bench-out/native_throughput.json]

Scenes: a 2D bonded triangular lattice of 100,000 particles (periodic); a 2D frictional
(spring) granular assembly (dense, polydisperse, periodic, restitution 0.5); a 3D FCC block.
Also: peak RSS per particle (measured in a fresh subprocess, VmHWM reset after the scene is
built), throughput against N from 1e3 to 1e6 particles, and the parallel fraction per phase
(neighbour rebuild, forces, friction, integration; timed inside C with omp_get_wtime) from 1 vs
2 threads: speedup S = t1 / t2, Amdahl's parallel fraction f = (1 - 1/S) / (1 - 1/p) and the
Karp-Flatt serial fraction e = (1/S - 1/p) / (1 - 1/p), p = 2 (so f = 1 - e).
Never asserted by a test.  The machine may be shared: the load average is recorded.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from throughput import machine_facts  # noqa: E402

from lattice_solid import Params, Scene, Simulation, fcc_lattice, triangular_lattice  # noqa: E402
from lattice_solid.scene import Box  # noqa: E402


def lattice2d(n: int):
    side = max(2, int(round(np.sqrt(n))))
    side += side % 2
    return triangular_lattice(side, side, periodic=(True, True), random_velocity=0.01, seed=1,
                              params=Params(break_strain=0.1, dt=0.05))


def granular2d(n: int, friction: str = "spring"):
    """Dense polydisperse frictional assembly: triangular sites, radii 0.42..0.5, random
    velocities, periodic in x and y, restitution 0.5, spring friction mu_s 0.6, mu_d 0.5."""
    side = max(4, int(round(np.sqrt(n))))
    side += side % 2
    base = triangular_lattice(side, side, periodic=(True, True))
    rng = np.random.default_rng(3)
    r = rng.uniform(0.42, 0.5, base.n)
    p = Params(k_contact=1.0, restitution=0.5, friction=friction, mu_static=0.6, mu_dynamic=0.5, dt=0.05)
    v = rng.normal(0.0, 0.05, (base.n, 2))
    return Scene(dim=2, position=base.position, radius=r, mass=np.pi * r ** 2, velocity=v - v.mean(0),
                 params=p, box=base.box).validate()


def fcc3d(n: int):
    c = max(2, int(round((n / 4) ** (1 / 3))))
    return fcc_lattice(c, c, c, periodic=(True, True, True), random_velocity=0.01, seed=1,
                       params=Params(break_strain=0.1, dt=0.05))


SCENES = {"lattice2d_bonded": (lattice2d, "2D bonded triangular lattice, periodic, break_strain 0.1"),
          "granular2d_spring": (granular2d, "2D dense polydisperse granular assembly, spring friction, periodic"),
          "fcc3d_bonded": (fcc3d, "3D FCC bonded block, periodic, break_strain 0.1")}


def _rate(sim, steps):
    """(wall-clock rate, rate per CPU second of the calling thread).  On one thread the second
    is immune to other processes sharing the machine (the thread is only charged while it runs)."""
    t0, c0 = time.perf_counter(), time.thread_time()
    sim.engine.advance(steps)
    work = steps * sim.engine.x.shape[0]
    return work / (time.perf_counter() - t0), work / max(time.thread_time() - c0, 1e-12)


def _summary(rates):
    return {"median": statistics.median(rates), "min": min(rates), "max": max(rates), "repeats": len(rates)}


def measure_scene(key, n, steps, ref_steps, repeats, with_reference=True):
    build, text = SCENES[key]
    scene = build(n)
    configs = {"native_1": Simulation(scene, backend="native", threads=1),
               "native_2": Simulation(scene, backend="native", threads=2)}
    if with_reference:
        configs["reference"] = Simulation(scene, backend="reference")
    for name, sim in configs.items():  # warm-up
        sim.engine.advance(2 if name == "reference" else 20)
    t_phase = {name: sim.engine.timers() for name, sim in configs.items() if name != "reference"}
    rates = {name: [] for name in configs}
    cpu_rates = {name: [] for name in configs}
    for _ in range(repeats):  # alternate
        for name, sim in configs.items():
            w, c = _rate(sim, ref_steps if name == "reference" else steps)
            rates[name].append(w)
            cpu_rates[name].append(c)
    out = {"scene": text, "particles": scene.n, "bonds": int(len(scene.bonds)),
           "steps_per_repeat": {"native": steps, "reference": ref_steps},
           "particle_steps_per_second": {name: _summary(r) for name, r in rates.items()},
           "particle_steps_per_cpu_second_of_the_calling_thread": {
               name: _summary(r) for name, r in cpu_rates.items() if name != "native_2"},
           "neighbour_rebuilds_native_1": configs["native_1"].engine.table.builds,
           "contacts": configs["native_1"].engine.contact_count()}
    if with_reference:
        out["speedup_vs_reference"] = {k: out["particle_steps_per_second"][k]["median"] /
                                       out["particle_steps_per_second"]["reference"]["median"]
                                       for k in ("native_1", "native_2")}
    # parallel fraction per phase (timers accumulated over the timed repeats)
    phases = {}
    t1 = {k: v - t_phase["native_1"][k] for k, v in configs["native_1"].engine.timers().items()}
    t2 = {k: v - t_phase["native_2"][k] for k, v in configs["native_2"].engine.timers().items()}
    for ph in ("neighbours", "forces", "friction", "integration", "total"):
        if t1[ph] <= 1e-4 or t2[ph] <= 0:
            continue
        S = t1[ph] / t2[ph]
        p = 2
        phases[ph] = {"seconds_1_thread": t1[ph], "seconds_2_threads": t2[ph], "speedup": S,
                      "amdahl_parallel_fraction": (1 - 1 / S) / (1 - 1 / p),
                      "karp_flatt_serial_fraction": (1 / S - 1 / p) / (1 - 1 / p),
                      "share_of_1_thread_time": t1[ph] / t1["total"]}
    out["phases"] = phases
    return out


RSS_SNIPPET = r"""
import sys, json, gc
sys.path.insert(0, {bench!r})
from native_throughput import SCENES
from lattice_solid import Simulation
def status():
    d = {{}}
    for line in open("/proc/self/status"):
        k, v = line.split(":", 1)
        if k in ("VmRSS", "VmHWM"):
            d[k] = int(v.split()[0]) * 1024
    return d
scene = SCENES[{key!r}][0]({n})
gc.collect()
before = status()["VmRSS"]
open("/proc/self/clear_refs", "w").write("5")
sim = Simulation(scene, backend={backend!r})
sim.engine.advance({steps})
after = status()
print(json.dumps({{"particles": scene.n, "rss_before": before, "peak_rss": after["VmHWM"],
                  "bytes_per_particle": (after["VmHWM"] - before) / scene.n}}))
"""


def peak_rss(key, n, backend, steps):
    code = RSS_SNIPPET.format(bench=str(Path(__file__).resolve().parent), key=key, n=n, backend=backend, steps=steps)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    if res.returncode != 0:
        return {"error": res.stderr[-500:]}
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes and few repeats (a smoke run)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="bench-out/native_throughput.json")
    args = ap.parse_args(argv)
    q = args.quick
    reps = 2 if q else args.repeats
    result = {"machine": machine_facts(), "load_average_start": os.getloadavg(), "results": {}}
    from lattice_solid.native_engine import load_library
    result["machine"]["native_library"] = load_library()._name
    sizes = {"lattice2d_bonded": 10_000 if q else 100_000, "granular2d_spring": 10_000 if q else 50_000,
             "fcc3d_bonded": 4_000 if q else 32_000}
    for key, n in sizes.items():
        print(f"scene {key} n={n} ...", flush=True)
        r = measure_scene(key, n, steps=50 if q else 200, ref_steps=3 if q else 10, repeats=reps)
        result["results"][key] = r
        ps = r["particle_steps_per_second"]
        print(f"  native 1 thread {ps['native_1']['median']:.3e}, 2 threads {ps['native_2']['median']:.3e}, "
              f"reference {ps['reference']['median']:.3e} particle-steps/s", flush=True)
    scaling = []
    for n in ([1_000, 10_000] if q else [1_000, 10_000, 100_000, 1_000_000]):
        steps = max(20, min(2000, int(2e7 / n))) if not q else 50
        r = measure_scene("lattice2d_bonded", n, steps=steps, ref_steps=1, repeats=reps if n < 1_000_000 else 3,
                          with_reference=False)
        scaling.append({"particles": r["particles"], "steps": steps,
                        "native_1": r["particle_steps_per_second"]["native_1"],
                        "native_2": r["particle_steps_per_second"]["native_2"]})
        print(f"  N={r['particles']:8d}: {scaling[-1]['native_1']['median']:.3e} / {scaling[-1]['native_2']['median']:.3e}",
              flush=True)
    result["scaling_lattice2d"] = scaling
    result["peak_rss"] = {key: {b: peak_rss(key, n, b, 5) for b in ("native", "reference")}
                          for key, n in sizes.items()}
    goal = result["results"]["lattice2d_bonded"]["particle_steps_per_second"]["native_1"]["median"]
    goal_cpu = result["results"]["lattice2d_bonded"]["particle_steps_per_cpu_second_of_the_calling_thread"]["native_1"]["median"]
    result["goals"] = {
        "lattice2d_100k_1_thread_>=_3e7": {"measured": goal, "measured_per_cpu_second": goal_cpu,
                                           "met": goal >= 3e7},
        "parallel_fraction_overall_>=_0.95": {
            "measured": result["results"]["lattice2d_bonded"]["phases"].get("total", {}).get("amdahl_parallel_fraction"),
        },
        "liggghts_comparison": "not measured: LIGGGHTS is not installed on this machine",
    }
    f = result["goals"]["parallel_fraction_overall_>=_0.95"]
    f["met"] = f["measured"] is not None and f["measured"] >= 0.95
    result["load_average_end"] = os.getloadavg()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
