"""Verification cases of repeated stick-slip under the implicit friction law: a block on a Coulomb
floor pulled through a spring by a plate at constant velocity, over many events, with every event
held to the exact spring-block solution and every stuck step held to rest.

The scene: a unit block (radius 0.5, mass m) resting on the wall y = 0 at its static overlap under
gravity g (normal force N = m g, exactly and at every step), bonded by one unbreakable bond of
stiffness k to a small driver particle at the same height; the driver is a plate moving at V
along x.  The bond stays horizontal, so the spring force on the block is k e, e the bond's
extension.  No damping.
"""
from __future__ import annotations

import math

import numpy as np

from lattice_solid import Params, Plate, Scene, Wall

from .cases._common import case, require, simulation
from .registry import check, NO_LAMMPS_IMPLICIT

BLOCK = dict(m=1.0, g=0.01, k=0.1, V=2e-3, mu_s=0.6, mu_d=0.4, dt=0.05)


def spring_block_scene(m=1.0, g=0.01, k=0.1, V=2e-3, mu_s=0.6, mu_d=0.4, dt=0.05, law="implicit") -> Scene:
    """The spring-driven block of the module docstring (the driver starts at the bond's rest length)."""
    y = 0.5 - m * g  # static overlap m g / k_contact with k_contact = 1
    return Scene(dim=2, position=[[0.0, y], [0.6, y]], velocity=[[0.0, 0.0], [V, 0.0]], radius=[0.5, 0.1],
                 mass=[m, m], bonds=np.array([[0, 1]]), walls=[Wall(np.zeros(2), np.array([0.0, 1.0]))],
                 plates=[Plate("driver", np.array([1]), ["velocity", "velocity"], np.array([V, 0.0]))],
                 params=Params(k_bond=k, gravity=[0.0, -g], friction=law, mu_static=mu_s, mu_dynamic=mu_d,
                               dt=dt)).validate()


def spring_block_theory(m, g, k, V, mu_s, mu_d, **_) -> dict:
    """One stick-slip cycle of the spring-block slider (Coulomb friction, mu_s > mu_d), exactly.

    With N = m g and the spring's extension e (pulling the block forward), the block starts to slip
    when k e reaches mu_s N, from rest.  While it slips, m x'' = k e - mu_d N and e' = V - x', so

        e(t) = e_d + A cos(w t) + (V / w) sin(w t),   w = sqrt(k/m), e_d = mu_d N / k, A = (mu_s - mu_d) N / k,

    and the block's velocity x' = V - e' = V + w A sin(w t) - V cos(w t) returns to zero at
    w t* = 2 (pi - phi), tan(phi) = w A / V (phi in (0, pi/2)): the slip duration t*.  Then

        stress drop  = k (e(0) - e(t*)),   slip = V t* + e(0) - e(t*),   stick time = (e(0) - e(t*)) / V

    (the next event starts when the plate has restored the extension).  For V -> 0 this gives the
    textbook t* = pi / w, slip = stress drop / k = 2 A."""
    N = m * g
    w = math.sqrt(k / m)
    e0, ed, A = mu_s * N / k, mu_d * N / k, (mu_s - mu_d) * N / k
    phi = math.atan2(w * A, V)
    t_star = 2.0 * (math.pi - phi) / w
    e_end = ed + A * math.cos(w * t_star) + (V / w) * math.sin(w * t_star)
    drop = e0 - e_end
    return {"onset_force": mu_s * N, "duration": t_star, "stress_drop": k * drop, "slip": V * t_star + drop,
            "stick_time": drop / V}


def stick_slip_events(x, spring_force, dt, moving_tol):
    """Slip events of a block from its positions x (steps 0..S) and the spring force (same steps):
    an event is a maximal run of steps whose drift moved the block by more than ``moving_tol``.
    Returns a list of dicts: first and last moving step, onset force (the force at the last stuck
    step before it), slip, duration (moving steps times dt), stress drop (force before minus force
    at the first stuck step after)."""
    dx = np.diff(x)
    moving = np.abs(dx) > moving_tol
    events, s = [], 0
    while s < len(moving):
        if not moving[s]:
            s += 1
            continue
        e = s
        while e + 1 < len(moving) and moving[e + 1]:
            e += 1
        if e + 1 < len(moving):  # an event that ended inside the record (drift s .. e, steps s+1 .. e+1)
            events.append({"first": s + 1, "last": e + 1, "onset_force": float(spring_force[s]),
                           "slip": float(x[e + 1] - x[s]), "duration": (e - s + 1) * dt,
                           "stress_drop": float(spring_force[s] - spring_force[e + 1])})
        s = e + 1
    return events


def run_spring_block(cycles=10, law="implicit", **overrides):
    """Runs the spring block through the loading and ``cycles`` events (plus a margin); returns the
    per-step records (step 0 .. S): x, v of the block, spring force, the block's total force."""
    p = dict(BLOCK, **overrides)
    theory = spring_block_theory(**p)
    period = theory["stick_time"] + theory["duration"]
    steps = int(math.ceil((theory["onset_force"] / (p["k"] * p["V"]) + (cycles + 0.6) * period) / p["dt"]))
    sim = simulation(spring_block_scene(law=law, **p))
    e = sim.engine
    rec = {"x": [], "v": [], "spring": [], "force": []}

    def take():
        rec["x"].append(float(e.x[0, 0]))
        rec["v"].append(np.array(e.v[0], float))
        rec["spring"].append(p["k"] * (float(e.x[1, 0] - e.x[0, 0]) - 0.6))
        rec["force"].append(np.array(e.F[0], float))

    take()
    for _ in range(steps):
        sim.run(1)
        take()
    return {k: np.array(v) for k, v in rec.items()}, theory, p, sim


@case("stick_slip_spring_block",
      only=NO_LAMMPS_IMPLICIT,
      title="Repeated stick-slip of a spring-driven block (implicit law): every event matches the spring-block solution",
      quantity="each of 10 events' onset force, slip distance, slip duration and stress drop, against the exact "
               "solution of stick_slip_cases.spring_block_theory; over every stuck interval, the block's speed and "
               "total force; m = 1, N = m g = 0.01, k = 0.1, V = 2e-3, mu_s = 0.6, mu_d = 0.4, dt = 0.05",
      expected="onset k e = mu_s N; slip duration t* = 2 (pi - atan(w A / V)) / w, w = sqrt(k / m), "
               "A = (mu_s - mu_d) N / k; stress drop k (e0 - e(t*)); slip V t* + e0 - e(t*); zero speed and "
               "zero net force while stuck",
      source="the spring-block slider with static and dynamic Coulomb friction (Burridge-Knopoff's single block; "
             "e.g. Scholz, The Mechanics of Earthquakes and Faulting, ch. 2): harmonic slip about mu_d N / k "
             "from rest at mu_s N until the velocity returns to zero",
      tolerance="2 % on every event's onset force, slip, duration and stress drop (the onset is resolved to one "
                "step, k V dt = 1e-5 of mu_s N = 6e-3, and the duration to dt = 0.05 of t* ~ 9); stuck steps: "
                "|v| <= 1e-9 V and |F| <= 1e-9 mu_s N (the solver tolerance is 1e-10)")
def stick_slip_spring_block(backend):
    rec, th, p, _ = run_spring_block(10)
    N = p["m"] * p["g"]
    events = stick_slip_events(rec["x"], rec["spring"], p["dt"], moving_tol=1e-9 * p["V"] * p["dt"])
    worst = {q: 0.0 for q in ("onset_force", "slip", "duration", "stress_drop")}
    for ev in events:
        for q in worst:
            worst[q] = max(worst[q], abs(ev[q] / th[q] - 1.0))
    # stuck intervals: every step between two events (and before the first), away from the
    # event's own first and last step (where the drift before or after moves)
    stuck = np.ones(len(rec["x"]), bool)
    for ev in events:
        stuck[ev["first"] - 1:ev["last"] + 2] = False
    stuck[0] = False
    if events:  # after the last completed event the record may end inside a slip
        stuck[events[-1]["last"] + 2:] = False
    v_stuck = float(np.abs(rec["v"][stuck]).max()) if stuck.any() else math.inf
    f_stuck = float(np.abs(rec["force"][stuck]).max()) if stuck.any() else math.inf
    n = len(events)
    head = max(worst.values())
    t = np.arange(len(rec["x"])) * p["dt"]
    out = check(head, 0.0, abs=0.02, series={"spring force / mu_s N": (t, rec["spring"] / (p["mu_s"] * N))},
                xlabel="time", ylabel="spring force / mu_s N")
    out.details.update({"events": events, "theory": th, "worst_relative": worst})
    return require(out, [("events completed", n, ">= 10", n >= 10),
                         *[(f"worst relative error of {q}", v, "<= 0.02", v <= 0.02) for q, v in worst.items()],
                         ("stuck steps checked", int(stuck.sum()), ">= 4000", stuck.sum() >= 4000),
                         ("max |v| of the block while stuck / V", v_stuck / p["V"], "<= 1e-9", v_stuck <= 1e-9 * p["V"]),
                         ("max |F| on the block while stuck / (mu_s N)", f_stuck / (p["mu_s"] * N), "<= 1e-9",
                          f_stuck <= 1e-9 * p["mu_s"] * N)])


@case("friction_no_parity",
      only=NO_LAMMPS_IMPLICIT,
      title="Sheared gouge under the implicit law: the plate-force ratio has no even/odd-step parity",
      quantity="mean |F_x| / |F_y| of the top plate over even steps minus over odd steps, steps 101-700 of shear of "
               "a 120-grain 2D layer (mu_s = 0.5, mu_d = 0.4), against the spread of that difference over 10 "
               "windows of 60 steps",
      expected="0 within the run-to-run spread (the old end-of-step formulation split it into about 0.47 and 0.77)",
      source="a stuck contact whose drift velocity is exactly zero has the same force on every step, so no "
             "observable can depend on the step's parity",
      tolerance="|mean difference| <= 3 standard errors of the window differences + 1e-3 (round-off in a "
                "stationary ratio); successive steps may not differ more than steps two apart (lag-1 over lag-2 "
                "mean change <= 1: 1 for noise, 0.5 for a smooth signal, > 1 for a period-2 oscillation); the "
                "mean friction must be > 0.05 (the layer is sheared)")
def friction_no_parity(backend):
    from .friction_cases import _sheared_layer
    _, rows = _sheared_layer("implicit", 700)
    rows = rows[-600:]  # the plate has settled onto the layer
    ratio = np.array([abs(r["plate_force/top"][0]) / max(abs(r["plate_force/top"][1]), 1e-300) for r in rows])
    steps = np.array([r["step"] for r in rows])
    even, odd = ratio[steps % 2 == 0], ratio[steps % 2 == 1]
    windows = np.array([w[0::2].mean() - w[1::2].mean() for w in np.split(ratio, 10)])
    diff = float(even.mean() - odd.mean())
    bound = 3.0 * float(windows.std(ddof=1)) / math.sqrt(len(windows)) + 1e-3
    out = check(diff, 0.0, abs=bound, series={"plate force ratio": (steps.astype(float), ratio)},
                xlabel="step", ylabel="|F_x| / |F_y| (top plate)")
    # a period-2 oscillation makes successive steps differ more than steps two apart
    lag = float(np.abs(np.diff(ratio)).mean() / np.abs(ratio[2:] - ratio[:-2]).mean())
    out.details.update({"even_mean": float(even.mean()), "odd_mean": float(odd.mean()), "window_differences": windows,
                        "lag1_over_lag2": lag})
    return require(out, [("mean plate-force ratio", float(ratio.mean()), "> 0.05", ratio.mean() > 0.05),
                         ("mean |r(n+1) - r(n)| / mean |r(n+2) - r(n)|", lag, "<= 1", lag <= 1.0)])
