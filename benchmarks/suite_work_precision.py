"""Suite 3, work-precision: run time against error, for the reference and native backends, across
fixed dt and the adaptive-dt rule (max_move swept), on cases with a known answer:

- ``dimer``: a bonded dimer released from a stretch A: s(t) = A cos(w t), w = sqrt(k / mu) (analytic
  trajectory); error = max over the run of |s - s_exact| / A (10 periods), plus the period error;
- ``impact``: two particles meeting head-on with a normal dashpot (restitution e = 0.5): contact
  time pi / (w0 sqrt(1 - zeta^2)) and outgoing speed e v0 (analytic); errors relative;
- ``stick_slip``: a block (one particle) resting on a frictional wall under gravity (N = m g),
  pulled by a spring (a bond, stiffness k) whose far end (a plate particle) moves at V; mu_s > mu_d.
  From slip onset (spring force mu_s N) the block obeys m u'' = k (A + V t - u) with A = (mu_s -
  mu_d) N / k, so u = A (1 - cos w t) + V t - (V / w) sin w t (w = sqrt(k / m)) until u' = 0 again at
  w t = 2 pi - 2 atan(A w / V): slip distance u(t_end) (2A as V -> 0), duration t_end.  Measured
  between the block's crossings of a speed threshold v_th (both in the simulation and in the
  closed form), for friction = "implicit" (both backends) and
  "spring" (Cundall-Strack, k_t = 10: its elastic flex adds a model error of order k / k_t);
- ``chaotic``: a dense 2D soft-disc gas (64 polydisperse discs, periodic, elastic contacts), error =
  RMS position difference (minimum image, in r0) at t = T against a converged run (native, dt =
  dt_min / 8; its own error is reported as the floor).

The impact case also runs the peers (YADE, LIGGGHTS; fixed dt only) through the comparisons
adapters: errors from a run recorded every step, seconds from the peer's loop timer.

Seconds are the median over repeats of ``engine.advance(steps)`` on a fresh engine without
observers (the steps of the recorded run, which gives the error; runs are deterministic, so both
follow the same trajectory).  Repeats alternate over the configurations of a case.
"""
from __future__ import annotations

import math

import numpy as np

from . import harness as H

NAME = "work-precision"
PEER_NAMES = ("yade", "liggghts")  # lattice_solid.comparisons.PEERS (the impact case runs them where they can)
TITLE = "work-precision: run time against error across fixed and adaptive dt (dimer, impact, stick-slip, chaotic)"


# ============================================================================ running
def _sim(scene, backend):
    from lattice_solid import Simulation
    return Simulation(scene, backend=backend)


def record(scene, backend, t_end, sample, fixed_steps=None):
    """Run to t_end (fixed dt: exactly ``fixed_steps`` steps), calling sample(engine) at every step.
    Returns (times, samples, steps)."""
    e = _sim(scene, backend).engine
    ts, ss = [e.time], [sample(e)]
    n = 0
    while (n < fixed_steps) if fixed_steps is not None else (e.time < t_end * (1 - 1e-12)):
        e.advance(1)
        n += 1
        ts.append(e.time)
        ss.append(sample(e))
    return np.array(ts), ss, n


def timing_runner(scene, backend, steps):
    """A callable timing advance(steps) on a fresh engine (construction not timed); for a peer
    (YADE, LIGGGHTS) the peer's own loop timer of a run of ``steps`` (start-up not timed), None
    when that run fails."""
    if backend in PEER_NAMES:
        def peer():
            bench, _ = H.peer_bench()
            r = bench.loop_seconds(scene, backend, steps)
            return r if isinstance(r, float) else None
        return peer

    def go():
        e = _sim(scene, backend).engine
        w, _, _ = H.timed(lambda: e.advance(steps))
        return w
    return go


def crossings(t, y, level=0.0, direction=0):
    """Times where y crosses ``level`` (linear interpolation); direction +1 upward, -1 downward, 0 both."""
    t, y = np.asarray(t, float), np.asarray(y, float) - level
    up = (y[:-1] < 0) & (y[1:] >= 0)
    down = (y[:-1] > 0) & (y[1:] <= 0)
    k = np.flatnonzero(up if direction > 0 else down if direction < 0 else (up | down))
    return t[k] - y[k] * (t[k + 1] - t[k]) / (y[k + 1] - y[k])


def _settings(ctx, fixed, adaptive):
    """[(label, kind, value)]: fixed dts then adaptive max_move values."""
    return [(f"dt={dt:g}", "fixed", dt) for dt in fixed] + [(f"max_move={m:g}", "adaptive", m) for m in adaptive]


def _params(base, kind, value, dt_adaptive_start=0.01):
    import dataclasses
    if kind == "fixed":
        return dataclasses.replace(base, dt=value, adaptive_dt=False, check_stability=False)
    return dataclasses.replace(base, dt=dt_adaptive_start, adaptive_dt=True, max_move=value, dt_min=1e-4, dt_max=1.0)


def _sweep(ctx, case, backends, settings, make_scene, t_end, measure, log_errors):
    """For each backend and setting: record (error metrics), then time the same steps (alternating)."""
    rows = []
    configs = {}
    for backend in backends:
        for label, kind, value in settings:
            scene = make_scene(backend, kind, value)
            if scene is None:
                continue
            fixed_steps = int(round(t_end / value)) if kind == "fixed" else None
            errs, extra = measure(scene, backend, t_end, fixed_steps)
            rows.append({"case": case, "backend": backend, "setting": label, "kind": kind, "value": value,
                         "steps": extra["steps"], "errors": errs, **{k: v for k, v in extra.items() if k != "steps"}})
            configs[(backend, label)] = timing_runner(scene, backend, extra["steps"])
    reps = ctx.reps(1, 3)
    rounds = H.alternate({f"{b}|{s}": fn for (b, s), fn in configs.items()}, reps)
    for r in rows:
        r["seconds"] = H.summarize(rounds[f"{r['backend']}|{r['setting']}"])
    for r in rows:
        ctx.log(f"  {case:10s} {r['backend']:9s} {r['setting']:15s} steps {r['steps']:6d}  "
                f"{H.fmt(H.med(r['seconds']))} s  " + "  ".join(f"{k} {H.fmt(r['errors'][k])}" for k in log_errors))
    return rows


# ============================================================================ dimer
def dimer(ctx, backends):
    from lattice_solid import Params, Scene
    A, k = 0.01, 1.0
    mu = 0.5
    w = math.sqrt(k / mu)
    periods = 3 if ctx.quick else 10
    t_end = periods * 2 * math.pi / w
    fixed = (0.2, 0.1, 0.05) if ctx.quick else (0.4, 0.2, 0.1, 0.05, 0.025, 0.0125)
    adaptive = (0.001, 0.0005) if ctx.quick else (0.002, 0.001, 0.0005, 0.00025)

    def make(backend, kind, value):
        return Scene(dim=2, position=[[0.0, 0.0], [1.0 + A, 0.0]], radius=[0.5, 0.5], mass=[1.0, 1.0],
                     bonds=[[0, 1]], params=_params(Params(k_bond=k), kind, value)).validate()

    def measure(scene, backend, t_end, fixed_steps):
        t, s, n = record(scene, backend, t_end, lambda e: float(np.linalg.norm(e.x[1] - e.x[0]) - 1.0), fixed_steps)
        s = np.array(s)
        traj = float(np.max(np.abs(s - A * np.cos(w * t)))) / A
        tc = crossings(t, s)
        period = 2 * (tc[-1] - tc[0]) / (len(tc) - 1) if len(tc) > 1 else math.nan
        return ({"trajectory": traj, "period": abs(period / (2 * math.pi / w) - 1)},
                {"steps": n, "dt_range": [float(np.min(np.diff(t))), float(np.max(np.diff(t)))]})

    rows = _sweep(ctx, "dimer", backends, _settings(ctx, fixed, adaptive), make, t_end, measure,
                  ("trajectory", "period"))
    return {"case": "dimer", "answer": {"omega": w, "period": 2 * math.pi / w, "amplitude": A, "t_end": t_end,
                                        "source": "s(t) = A cos(w t), w = sqrt(k / mu), mu = m1 m2 / (m1 + m2)"},
            "errors": {"trajectory": "max |s - A cos(w t)| / A over the run",
                       "period": "|T_measured / T - 1| from the zero crossings"}, "rows": rows}


# ============================================================================ impact
def impact(ctx, backends):
    from lattice_solid import Params, Scene
    e_req, v0, k = 0.5, 0.1, 1.0
    meff = 0.5
    p0 = Params(k_contact=k, restitution=e_req)
    zeta = p0.damping_ratio()
    w0 = math.sqrt(k / meff)
    tc = math.pi / (w0 * math.sqrt(1 - zeta ** 2))
    gap = 0.3
    t_end = 2 * gap / v0 + 1.5 * tc
    fixed = (0.1, 0.05, 0.025) if ctx.quick else (0.2, 0.1, 0.05, 0.025, 0.0125, 0.00625)
    adaptive = (0.004, 0.002) if ctx.quick else (0.008, 0.004, 0.002, 0.001)

    def make(backend, kind, value):
        if backend in PEER_NAMES and kind != "fixed":
            return None  # the peers run a fixed dt only
        return Scene(dim=2, position=[[0.0, 0.0], [1.0 + gap, 0.0]], radius=[0.5, 0.5], mass=[1.0, 1.0],
                     velocity=[[v0 / 2, 0.0], [-v0 / 2, 0.0]], params=_params(p0, kind, value)).validate()

    peers, peer_status = _peers_for(make("reference", "fixed", fixed[0]))

    def measure(scene, backend, t_end, fixed_steps):
        if backend in PEER_NAMES:  # every step recorded by the peer (comparisons' mapping of the scene)
            from lattice_solid.comparisons import Record
            bench, _ = H.peer_bench()
            res, why = bench.attempt(scene, backend, fixed_steps, Record(every=1),
                                     bench.deck_folder(None, "work_precision", backend))
            if why is not None:
                return {"restitution": math.nan, "contact_time": math.nan}, {"steps": fixed_steps,
                                                                            "note": why["skipped"]}
            t, n = res.time, fixed_steps
            g, vr = res.position[:, 1, 0] - res.position[:, 0, 0] - 1.0, res.velocity[:, 1, 0] - res.velocity[:, 0, 0]
        else:
            t, s, n = record(scene, backend, t_end, lambda e: (float(e.x[1, 0] - e.x[0, 0] - 1.0),
                                                               float(e.v[1, 0] - e.v[0, 0])), fixed_steps)
            g = np.array([a for a, _ in s])
            vr = np.array([b for _, b in s])
        cr = crossings(t, g)
        dur = float(cr[1] - cr[0]) if len(cr) >= 2 else math.nan
        return ({"restitution": abs(abs(vr[-1]) / v0 - e_req) / e_req, "contact_time": abs(dur / tc - 1)},
                {"steps": n})

    rows = _sweep(ctx, "impact", list(backends) + peers, _settings(ctx, fixed, adaptive), make, t_end, measure,
                  ("restitution", "contact_time"))
    return {"case": "impact", "answer": {"restitution": e_req, "contact_time": tc, "zeta": zeta, "w0": w0,
                                         "source": "m_eff d'' + c d' + k d = 0: e = exp(-zeta pi / sqrt(1 - zeta^2)), "
                                                   "t_c = pi / (w0 sqrt(1 - zeta^2))"},
            "errors": {"restitution": "|e_measured / e - 1|", "contact_time": "|t_c measured / t_c - 1|"},
            "rows": rows, "peers": peer_status}


def _peers_for(scene):
    """(the peers that can run the scene here, {peer: "runs" or its skipped reason})."""
    bench, why = H.peer_bench()
    if bench is None:
        return [], {p: why for p in PEER_NAMES}
    status = {}
    for p in PEER_NAMES:
        r = bench.refusal(scene, p)
        status[p] = "runs (fixed dt only; seconds: the peer's loop timer)" if r is None else r["skipped"]
    return [p for p in PEER_NAMES if status[p].startswith("runs")], status


# ============================================================================ stick-slip
SS = {"m": 1.0, "k": 0.1, "g": 0.01, "mu_s": 0.6, "mu_d": 0.3, "k_t": 10.0}


def stick_slip_answer(V, v_th):
    """Closed-form first slip of the spring-block: onset time, and between the block's crossings of
    v_th (up, then down): duration and distance; also the whole slip (v_th -> 0)."""
    m, k, g, mu_s, mu_d = SS["m"], SS["k"], SS["g"], SS["mu_s"], SS["mu_d"]
    N = m * g
    A = (mu_s - mu_d) * N / k
    w = math.sqrt(k / m)
    th_end = 2 * math.pi - 2 * math.atan(A * w / V)
    u = lambda th: A * (1 - math.cos(th)) + V * th / w - V / w * math.sin(th)  # noqa: E731
    du = lambda th: A * w * math.sin(th) + V * (1 - math.cos(th))  # noqa: E731

    def solve(lo, hi):  # du(th) = v_th on a monotone stretch
        flo = du(lo) - v_th
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if (du(mid) - v_th) * flo > 0:
                lo, flo = mid, du(mid) - v_th
            else:
                hi = mid
        return 0.5 * (lo + hi)

    # du rises from 0 to its maximum then falls to 0 at th_end; its maximum: tan(th) = -A w / V
    th_max = math.pi - math.atan(A * w / V)
    th1, th2 = solve(0.0, th_max), solve(th_end, th_max)
    return {"A": A, "omega": w, "N": N, "onset_time": mu_s * N / k / V, "slip_duration_full": th_end / w,
            "slip_distance_full": u(th_end), "duration": (th2 - th1) / w, "distance": u(th2) - u(th1),
            "peak_speed": du(th_max), "v_th": v_th}


def stick_slip(ctx, backends):
    from lattice_solid import Params, Plate, Scene, Wall
    V = 0.01 if ctx.quick else 0.003
    m, k, g = SS["m"], SS["k"], SS["g"]
    A = (SS["mu_s"] - SS["mu_d"]) * m * g / k
    v_th = 0.3 * A * math.sqrt(k / m)
    ans = stick_slip_answer(V, v_th)
    t_end = ans["onset_time"] + ans["slip_duration_full"] * 1.1 + 2.0
    fixed = (0.2, 0.1) if ctx.quick else (0.2, 0.1, 0.05, 0.025, 0.0125)
    fixed_implicit = fixed[:2] if ctx.quick else fixed[:4]  # the reference implicit solve is ~3 ms a step
    adaptive = (0.002,) if ctx.quick else (0.004, 0.002, 0.001, 0.0005)
    settings = {}
    for law in ("implicit", "spring"):
        settings[law] = _settings(ctx, fixed_implicit if law == "implicit" else fixed, adaptive)

    def scene_for(law):
        def make(backend, kind, value):
            p = Params(k_bond=k, k_contact=1.0, gravity=[0.0, -g], friction=law, mu_static=SS["mu_s"],
                       mu_dynamic=SS["mu_d"], k_tangential=SS["k_t"], restitution=0.3)
            y = 0.5 - m * g / 1.0  # static overlap: N = m g from the first step
            return Scene(dim=2, position=[[0.0, y], [0.9, y]], radius=[0.5, 0.4], mass=[m, 1.0], bonds=[[0, 1]],
                         walls=[Wall(np.zeros(2), np.array([0.0, 1.0]))],
                         plates=[Plate("driver", [1], ["velocity", "velocity"], [V, 0.0])],
                         params=_params(p, kind, value, dt_adaptive_start=0.2)).validate()
        return make

    def measure(scene, backend, t_end, fixed_steps):
        t, s, n = record(scene, backend, t_end, lambda e: (float(e.x[0, 0]), float(e.v[0, 0])), fixed_steps)
        x = np.array([a for a, _ in s])
        v = np.array([b for _, b in s])
        up = crossings(t, v, v_th, +1)
        if len(up) == 0:
            return {"distance": math.nan, "duration": math.nan}, {"steps": n, "note": "no slip within the run"}
        down = crossings(t, v, v_th, -1)
        down = down[down > up[0]]
        if len(down) == 0:
            return {"distance": math.nan, "duration": math.nan}, {"steps": n, "note": "slip did not end within the run"}
        t1, t2 = float(up[0]), float(down[0])
        d = float(np.interp(t2, t, x) - np.interp(t1, t, x))
        return ({"distance": abs(d / ans["distance"] - 1), "duration": abs((t2 - t1) / ans["duration"] - 1)},
                {"steps": n, "onset_time": t1})

    rows = []
    for law in ("implicit", "spring"):
        rs = _sweep(ctx, f"stick_slip/{law}", backends, settings[law], scene_for(law), t_end, measure,
                    ("distance", "duration"))
        for r in rs:
            r["friction"] = law
        rows += rs
    return {"case": "stick_slip", "answer": {**ans, "V": V, **SS, "t_end": t_end,
                                             "source": "spring-block with Coulomb friction mu_s > mu_d, closed form "
                                                       "of the first slip (module docstring)"},
            "errors": {"distance": "|slip distance / analytic - 1| between the v_th crossings",
                       "duration": "|slip duration / analytic - 1| between the v_th crossings"}, "rows": rows}


# ============================================================================ chaotic
def gas_scene(n_side=8, seed=5):
    """64 polydisperse soft discs (radii 0.42..0.48) on triangular sites, periodic, velocities 0.1."""
    from lattice_solid import Params, Scene, triangular_lattice
    base = triangular_lattice(n_side, n_side, periodic=(True, True))
    rng = np.random.default_rng(seed)
    v = rng.normal(0.0, 0.1, (base.n, 2))
    v -= v.mean(0)
    r = rng.uniform(0.42, 0.48, base.n)
    return Scene(dim=2, position=base.position, radius=r, mass=r ** 2 / 0.25, velocity=v, box=base.box,
                 params=Params(restitution=1.0, dt=0.05)).validate()


def chaotic(ctx, backends):
    import dataclasses
    T = 10.0 if ctx.quick else 20.0
    fixed = (0.1, 0.05, 0.025) if ctx.quick else (0.2, 0.1, 0.05, 0.025, 0.0125, 0.00625)
    adaptive = (0.01,) if ctx.quick else (0.02, 0.01, 0.005, 0.0025)
    base = gas_scene()
    L = base.box.lengths
    dt_ref = min(fixed) / 8
    conv_backend = "native" if "native" in backends else "reference"

    def converged(dt):
        sc = base.replace(params=dataclasses.replace(base.params, dt=dt))
        steps = int(round(T * 1.05 / dt))
        _, s, _ = record(sc, conv_backend, None, lambda e: (e.time, e.x.copy(), e.v.copy()), steps)
        return s

    ref = converged(dt_ref)
    ref_t = np.array([a for a, _, _ in ref])

    def at(traj_t, traj, t):
        """Position of a trajectory at time t (nearest step, then drifted with its velocity)."""
        i = int(np.argmin(np.abs(traj_t - t)))
        _, x, v = traj[i]
        return x + v * (t - traj_t[i])

    def rms(x, y):
        d = x - y
        d -= np.round(d / L) * L
        return float(np.sqrt((d * d).sum(axis=1).mean()))

    half = converged(2 * dt_ref)
    floor = rms(at(np.array([a for a, _, _ in half]), half, T), at(ref_t, ref, T))

    def make(backend, kind, value):
        return base.replace(params=_params(base.params, kind, value))

    def measure(scene, backend, t_end, fixed_steps):
        e = _sim(scene, backend).engine
        if fixed_steps is not None:
            e.advance(fixed_steps)
            n = fixed_steps
        else:
            n = 0
            while e.time < T * (1 - 1e-12):
                e.advance(1)
                n += 1
        return {"positions": rms(e.x, at(ref_t, ref, e.time))}, {"steps": n, "t_final": e.time}

    rows = _sweep(ctx, "chaotic", backends, _settings(ctx, fixed, adaptive), make, T, measure, ("positions",))
    return {"case": "chaotic", "answer": {"converged_dt": dt_ref, "converged_backend": conv_backend, "T": T,
                                          "floor_error_of_2_dt_ref": floor, "particles": base.n,
                                          "source": "a converged small-dt run (dt_min / 8); floor: the same run at "
                                                    "2 dt_ref against it (its error is about a third of that, dt^2)"},
            "errors": {"positions": "RMS |x - x_converged| (minimum image) at t = T, in r0"}, "rows": rows}


CASES = (dimer, impact, stick_slip, chaotic)


def run(ctx) -> dict:
    backends = ["reference"] + (["native"] if H.native_available() else [])
    cases = [fn(ctx, backends) for fn in CASES]
    notes = ["seconds: median of advance(steps) on a fresh engine without observers (rounds alternate over the "
             "configurations of a case); errors from a recorded run of the same steps",
             "friction = 'implicit' on both backends (the native core: one subdomain holding both contacts)"]
    for c in cases:
        for peer, st in c.get("peers", {}).items():
            notes.append(f"peers ({c['case']}): {peer} {st}" if st.startswith("runs") else
                         f"peers ({c['case']}): {peer} skipped: {st}")
    notes.append("peers on the impact case only (the head-on two-particle impact of comparisons case 1, mapped by the "
                 "same adapters); YADE's dashpot carries ScGeom's alpha factor, so its restitution error does not "
                 "converge: 1.5-1.8% at dt <= 0.0125 (comparisons/README.md: 0.4928 for e = 0.5)")
    cols = ["case", "backend", "setting", "steps", "seconds", "spread", "error", "error 2"]
    trows = []
    for c in cases:
        keys = list(c["errors"])
        for r in c["rows"]:
            trows.append([c["case"] + (f"/{r['friction']}" if "friction" in r else ""), r["backend"], r["setting"],
                          r["steps"], H.med(r["seconds"]),
                          f"{r['seconds']['spread']:.0%}" if r["seconds"].get("spread") is not None else "-",
                          f"{keys[0]} {H.fmt(r['errors'][keys[0]])}",
                          f"{keys[1]} {H.fmt(r['errors'][keys[1]])}" if len(keys) > 1 else "-"])
    panels = []
    for c in cases:
        groups = {}
        for r in c["rows"]:
            case = c["case"] + (f"/{r['friction']}" if "friction" in r else "")
            groups.setdefault(case, []).append(r)
        for case, rs in groups.items():
            series = {}
            for key in c["errors"]:
                for backend in list(backends) + [p for p in PEER_NAMES if any(r["backend"] == p for r in rs)]:
                    for kind, style in (("fixed", "o-" if backend in backends else "^:"), ("adaptive", "s--")):
                        pts = [r for r in rs if r["backend"] == backend and r["kind"] == kind]
                        if pts:
                            series[f"{key}: {backend}, {kind} dt"] = {
                                "x": [H.med(r["seconds"]) for r in pts], "y": [r["errors"][key] for r in pts],
                                "style": style}
            panel = {"title": f"{case}", "xlabel": "seconds (median)", "ylabel": "error", "series": series,
                     "logx": True, "logy": True}
            if c["case"] == "chaotic":
                panel["hlines"] = {"floor (2 dt_ref vs dt_ref)": c["answer"]["floor_error_of_2_dt_ref"]}
            panels.append(panel)
    plots = [H.plot_series(ctx.out / f"work_precision_{panel['title'].replace('/', '_')}.png", [panel],
                           title="work-precision: " + panel["title"]) for panel in panels]
    return {"results": {"cases": cases}, "table": {"columns": cols, "rows": trows}, "plots": plots, "notes": notes}
