"""Verification case of the event catalogue (``lsm events``) on a scene whose events are known: the
spring-driven block of ``stick_slip_cases`` run to an H5MD file, its catalogue read off the file
alone, and each catalogue event held to one stick-slip event of the block's own per-step motion
and of the spring-block solution.

Both detectors are needed there: the spring force k e keeps rising after the block starts to slip
(e' = V - x' > 0 until the block's speed reaches V) and has its least value before the block
stops, so the force's peak and trough, the stress detector's onset and end, lie inside the slip
(about 1 time unit, 19 steps, from either end for ``BLOCK``); the kinetic burst spans the whole
slip, and the merged row spans both.
"""
from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from ..events import catalogue
from ..observers import Callback
from .cases._common import case, require
from .registry import check, NO_LAMMPS_IMPLICIT
from .stick_slip_cases import BLOCK, spring_block_scene, spring_block_theory, stick_slip_events

EVERY = 5            # steps between the file's frames
MIN_KINETIC = 1e-12  # k r0^2: above the stuck block's round-off kinetic energy (|v| <= 1e-9 V: 1e-24)


def spring_block_catalogue(backend: str, cycles: int = 5) -> dict:
    """Runs the spring block (``stick_slip_cases.BLOCK``) on ``backend`` through its loading
    and ``cycles`` + 0.5 stick-slip periods, writing an H5MD frame every ``EVERY`` steps and keeping
    the block's x at every step; then the catalogue of the file with the stress and kinetic
    detectors (the driver's force drops by at least a quarter of the theory's stress drop; the
    kinetic energy above the driver's own by more than ``MIN_KINETIC``).  Returns the catalogue,
    the block's events found from its per-step motion (``stick_slip_events``), the theory and the
    parameters."""
    from .. import Simulation
    from ..h5md import H5MDWriter

    p = dict(BLOCK)
    theory = spring_block_theory(**p)
    period = theory["stick_time"] + theory["duration"]
    steps = int(math.ceil((theory["onset_force"] / (p["k"] * p["V"]) + (cycles + 0.5) * period) / p["dt"]))
    sim = Simulation(spring_block_scene(**p), backend=backend)
    x = [np.array(sim.engine.x[:, 0], float)]
    keep = Callback(lambda s: x.append(np.array(s.engine.x[:, 0], float)), every=1)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "spring_block.h5"
        sim.run(steps, observers=[H5MDWriter(path, every=EVERY, fields=("position",)), keep])
        out = catalogue(path, plate="driver", detect=("stress", "kinetic"), min_drop=theory["stress_drop"] / 4,
                        min_kinetic=MIN_KINETIC)
    x = np.array(x[-(steps + 1):])                      # steps 0 .. S
    spring = p["k"] * (x[:, 1] - x[:, 0] - 0.6)
    direct = stick_slip_events(x[:, 0], spring, p["dt"], moving_tol=1e-9 * p["V"] * p["dt"])
    return {"catalogue": out, "direct": direct, "theory": theory, "params": p, "steps": steps, "spring": spring}


def compare(backend: str, cycles: int = 5):
    """The outcome of the case for ``cycles`` periods on ``backend`` (its tolerance text)."""
    run = spring_block_catalogue(backend, cycles)
    ev, direct, th, p = run["catalogue"]["events"], run["direct"], run["theory"], run["params"]
    frame, dt = EVERY * p["dt"], p["dt"]
    rate = p["k"] * p["V"]                 # the spring force's rate of change while the block is stuck
    accel = (p["mu_s"] - p["mu_d"]) * p["g"]  # the block's acceleration at onset (and deceleration at the stop)
    period = th["stick_time"] + th["duration"]
    expected = sum(th["onset_force"] / rate + n * period + th["duration"] < run["steps"] * dt for n in range(cycles + 2))
    pairs = list(zip(ev, direct))
    # in frames: how long before the block's last stuck step the event starts, after its first stuck step it ends
    early = np.array([((d["first"] - 1) * dt - e.start_time) / frame for e, d in pairs])
    late = np.array([(e.end_time - d["last"] * dt) / frame for e, d in pairs])
    slip = np.array([abs(e.slip - d["slip"]) for e, d in pairs])
    drop = np.array([abs(e.shear_drop - d["stress_drop"]) for e, d in pairs])
    vs = {q: np.array([abs(getattr(e, q if q != "stress_drop" else "shear_drop") / th[q] - 1) for e in ev])
          for q in ("slip", "stress_drop", "duration")}
    bound = {"slip": 0.02, "stress_drop": 0.02 + 2 * rate * (frame + dt) / th["stress_drop"],
             "duration": 0.02 + 2 * (frame + dt) / th["duration"]}
    step = 1.0 / EVERY
    slip_bound = 2 * MIN_KINETIC / (p["m"] * accel)
    t = np.arange(len(run["spring"])) * dt
    out = check(len(ev), expected, abs=0, series={"spring force / mu_s N": (t, run["spring"] / th["onset_force"])},
                xlabel="time", ylabel="spring force / mu_s N")
    out.details.update({"events": [vars(e) for e in ev], "direct": direct, "theory": th,
                        "early_frames": early, "late_frames": late, "slip_error": slip, "drop_error": drop,
                        "relative_to_theory": vs})

    def span(v):
        return (float(v.min()), float(v.max())) if len(v) else (math.nan, math.nan)

    return require(out, [
        ("catalogue rows found by both detectors, complete", [e.detectors for e in ev], "each 'stress+kinetic'",
         all(e.detectors == "stress+kinetic" and e.complete for e in ev)),
        ("stick-slip events of the block's per-step motion", len(direct), f"== {expected}", len(direct) == expected),
        ("onset before the block's last stuck step (frames)", span(early), f"in [-{step:g}, {1 + step:g}]",
         len(early) and early.min() >= -step and early.max() <= 1 + step),
        ("end after the block's first stuck step (frames)", span(late), f"in [-{step:g}, {1 + step:g}]",
         len(late) and late.min() >= -step and late.max() <= 1 + step),
        ("slip error against the block's motion", float(slip.max(initial=0)), f"<= {slip_bound:.3g}",
         slip.max(initial=0) <= slip_bound),
        ("stress drop error against the block's motion", float(drop.max(initial=0)),
         f"<= {2 * rate * (frame + dt):.3g}", drop.max(initial=0) <= 2 * rate * (frame + dt)),
        *[(f"relative {q} error against the theory", float(v.max(initial=0)), f"<= {bound[q]:.3g}",
           v.max(initial=0) <= bound[q]) for q, v in vs.items()]])


@case("events_spring_block",
      only=NO_LAMMPS_IMPLICIT,
      title="The event catalogue of a spring-driven block's file: one row per stick-slip event, with its onset, "
            "slip and stress drop",
      quantity="lsm events (stress and kinetic detectors, plate driver) on the H5MD file (a frame every 5 steps) of "
               "5 stick-slip cycles of stick_slip_cases.spring_block_scene: the number of events, each row's onset, "
               "end, slip and shear force drop against the block's own events (its per-step motion, "
               "stick_slip_events) and against spring_block_theory",
      expected="one row per event of the block, found by both detectors; onset at the block's last stuck step and "
               "end at its first stuck step after the slip, to a frame; slip and stress drop as the block's; "
               "slip V t* + e0 - e(t*), stress drop k (e0 - e(t*)), duration t* as the theory",
      source="the spring-block slider solution (stick_slip_cases.spring_block_theory) and the block's positions at "
             "every step of the same run",
      tolerance="onset and end within one frame interval (5 steps) plus one step: the catalogue sees frames only, "
                "and the block's kinetic energy crosses the threshold 1e-12 within a step of the first and last "
                "moving step; slip within 2 h / (m a) = 1e-9 (h = 1e-12 the kinetic threshold, a = (mu_s - mu_d) g "
                "the block's acceleration at onset and stop: the slip left once its kinetic energy is below h); "
                "stress drop within 2 k V (frame interval + dt) = 1.2e-4 (each end a frame interval and a step "
                "away from the stuck step, where the spring force grows at k V); against the theory 2 % (the "
                "stick-slip case's tolerance) plus those bounds over the stress drop and duration")
def events_spring_block(backend):
    return compare(backend, 5)
