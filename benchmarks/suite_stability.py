"""Suite 4, stability limits: for each stress case, integrator (velocity Verlet at a fixed dt; the
adaptive rule) and friction mode (none, spring, implicit), sweep dt upward to the largest dt at
which energy stays bounded over a long run, compare it with the theory, check that the adaptive
rule never exceeds it, and record what the code does when it blows up.

Cases (full sizes; quick ones are smaller and shorter):

- ``lattice``: a periodic bonded triangular lattice with small random velocities: a linear system,
  whose limit is exactly 2 / omega_max of its stiffness matrix (the calibration of the method);
- ``impact``: a disc hitting a bonded block at 0.5 (half the lattice wave speed), frictionless, with
  a skin alpha = 1 (with the default 0.3 the displacement check, v dt < alpha r0 / 2, stops any
  dt > 0.3 before the stiffness matters: that limit is reported as ``displacement_limit``);
- ``compression``: an unbreakable bonded lattice squeezed between plates to 15% strain (with
  breakable bonds it pulverises, and a numerically unstable mode just breaks bonds, whose energy
  the ledger books as released: the energy stays bounded while the physics is wrong);
- ``shatter``: a lattice (break strain 0.01) with random velocities 0.05: it breaks into fragments
  that collide;
- ``gouge_spring``: a dense polydisperse frictional assembly (Cundall-Strack spring, native);
- ``gouge_implicit``: the same, smaller, with the implicit Coulomb solve (native core, coupled solve).

Bounded: the run reaches its end (the same physical time for every dt: ``steps_at_limit`` steps
at the code's bound ``stable_dt``) without BlowUpError and with |energy residual| <= 10 x the
energy scale (the sum of the magnitudes of the ledger's terms, kinetic, potential, plate and
gravity work, dissipated, released, heat).  Unstable Verlet grows exponentially, so the limit
hardly depends on the factor 10.  Sweep: dt = 0.5 stable_dt x 1.25^k until unbounded, then
bisection (5 halvings: < 1% of dt).  Theory: ``stable_dt`` (timestep.py: the conservative
2 / omega_max bound the code enforces), and for bonded cases the linearised 2 / omega_max of the
initial state (eigenvalues of the bond stiffness, ``verification.cases._common.omega_max``).

Adaptive: dt_max = 10 x the measured limit and max_move = 1 (so only the stability cap binds), and
the default max_move; the largest dt used must not exceed the measured limit.  At blow-up: the run
at the first unbounded dt is continued (no energy stop) and the BlowUpError message (step,
particle, quantity), or the absence of one, is recorded, with whether the kept state is finite.

Peers (:func:`peer_stability`, ``PEER_CASES``): the gouge (and, full size, the impact) swept in
YADE and LIGGGHTS and in ours with one criterion for all (``comparisons.bench.stability_probe``),
and what each does at its first unbounded dt.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import harness as H

NAME = "stability"
TITLE = "stability: largest bounded dt per case, integrator and friction mode, vs 2/omega_max; blow-up behaviour"

GROWTH_FACTOR = 10.0  # |residual| above this many times the energy scale: unbounded


class _Unbounded(Exception):
    pass


# ============================================================================ scenes
def lattice_case(quick):
    from lattice_solid import Params, triangular_lattice
    n = 8 if quick else 16
    return triangular_lattice(n, n, periodic=(True, True), random_velocity=0.01, seed=2, params=Params())


def impact_case(quick):
    from lattice_solid import Params, Scene, triangular_lattice
    nx, ny = (8, 6) if quick else (16, 12)
    block = triangular_lattice(nx, ny, params=Params())
    y_mid = float(np.median(block.position[:, 1]))
    x_left = float(block.position[:, 0].min())
    pos = np.vstack([block.position, [[x_left - 1.5, y_mid]]])
    vel = np.vstack([np.zeros_like(block.position), [[0.5, 0.0]]])
    return Scene(dim=2, position=pos, radius=np.full(len(pos), 0.5), mass=np.ones(len(pos)), velocity=vel,
                 bonds=block.bonds, params=Params(alpha=1.0)).validate()


def compression_case(quick):
    from lattice_solid import Params, triangular_lattice
    n = 8 if quick else 16
    return triangular_lattice(n, n, plate_rows=1, random_velocity=0.001, seed=3, params=Params())


def shatter_case(quick):
    from lattice_solid import Params, triangular_lattice
    n = 8 if quick else 20
    return triangular_lattice(n, n, random_velocity=0.05, seed=4, params=Params(break_strain=0.01))


def gouge_case(quick, friction):
    from .scenes import granular2d
    n = (36 if quick else 400) if friction == "spring" else (16 if quick else 100)
    return granular2d(n, friction=friction)


def _compression_drive(scene, t_run):
    """Top plate moves down to 15% strain over the run (bottom fixed)."""
    h = float(np.ptp(scene.position[:, 1]))
    for pl in scene.plates:
        if pl.name == "top":
            pl.value = np.array([0.0, -0.15 * h / t_run])
    return scene


CASES = {
    "lattice": {"build": lattice_case, "backend": "native", "friction": "none", "bonded": True},
    "impact": {"build": impact_case, "backend": "native", "friction": "none", "bonded": True},
    "compression": {"build": compression_case, "backend": "native", "friction": "none", "bonded": True,
                    "drive": _compression_drive},
    "shatter": {"build": shatter_case, "backend": "native", "friction": "none", "bonded": True},
    "gouge_spring": {"build": lambda q: gouge_case(q, "spring"), "backend": "native", "friction": "spring"},
    "gouge_implicit": {"build": lambda q: gouge_case(q, "implicit"), "backend": "native", "friction": "implicit"},
}


# ============================================================================ probing
def _scale(en):
    return sum(abs(en[k]) for k in ("kinetic", "potential", "plate_work", "gravity_work", "dissipated", "released",
                                    "heat"))


def probe(scene, backend, t_run, dt=None, adaptive=None, stop_on_growth=True):
    """Run to t_run at a fixed dt (or the adaptive rule with the given Params overrides).
    Returns a dict: bounded, reason, steps, max relative residual, dt range, blow-up details."""
    from lattice_solid import BlowUpError, Callback, Simulation
    if adaptive is None:
        p = dataclasses.replace(scene.params, dt=dt, adaptive_dt=False, check_stability=False)
    else:
        p = dataclasses.replace(scene.params, adaptive_dt=True, **adaptive)
    sc = scene.replace(params=p, plates=[dataclasses.replace(pl) for pl in scene.plates])
    sim = Simulation(sc, backend=backend)
    e = sim.engine
    state = {"scale": _scale(e.energy()), "worst": 0.0}

    def check(s):
        en = e.energy()
        state["scale"] = max(state["scale"], _scale(en))
        r = abs(en["residual"]) / state["scale"] if state["scale"] > 0 else 0.0
        if not math.isfinite(r):
            r = math.inf
        state["worst"] = max(state["worst"], r)
        if stop_on_growth and r > GROWTH_FACTOR:
            raise _Unbounded()

    out = {"dt": dt, "bounded": True, "reason": "energy bounded to the end"}
    steps = int(math.ceil(t_run / dt)) if dt else None
    try:
        if steps is not None:
            sim.run(steps, observers=[Callback(check, every=max(1, steps // 100))])
        else:  # adaptive: chunks until the physical time is reached
            while e.time < t_run:
                sim.run(50, observers=[Callback(check, every=10)])
    except _Unbounded:
        out.update(bounded=False, reason=f"|energy residual| > {GROWTH_FACTOR:g} x the energy scale at step {e.step}")
    except BlowUpError as exc:
        out.update(bounded=False, reason="BlowUpError", blow_up={
            "message": str(exc), "step": exc.step, "particle": exc.particle, "quantity": exc.quantity,
            "state_kept_finite": bool(np.isfinite(e.x).all() and np.isfinite(e.v).all()),
            "state_step": int(e.step)})
    out["steps"] = int(e.step)
    out["max_relative_residual"] = state["worst"]
    lo, hi = e.dt_used
    out["dt_used"] = [lo, hi] if e.step > 0 else [None, None]  # no step completed: no dt was used
    return out


def sweep(scene, backend, t_run, dt0, halvings, log):
    """Largest bounded fixed dt: grow from dt0 by 1.25 until unbounded, then bisect."""
    return sweep_dt(lambda dt: probe(scene, backend, t_run, dt=dt), dt0, halvings)


def sweep_dt(run_at, dt0, halvings, grow=1.25):
    """The sweep rule for any code: ``run_at(dt)`` -> a probe dict with ``bounded``; dt0 x grow^k
    until unbounded (or down from dt0 when it is unbounded already), then ``halvings`` geometric
    bisections.  Returns (largest bounded dt, smallest unbounded dt, probes, non-monotone)."""
    probes = []
    dt, good, bad = dt0, None, None
    for _ in range(16):
        r = run_at(dt)
        probes.append(r)
        if r["bounded"]:
            good, dt = dt, dt * grow
        else:
            bad = dt
            break
    if good is None:  # unbounded already at dt0: go down
        while bad is not None and len(probes) < 30:
            dt = (good or bad) / grow
            r = run_at(dt)
            probes.append(r)
            if r["bounded"]:
                good = dt
                break
            bad = dt
    if good is not None and bad is not None:
        for _ in range(halvings):
            mid = math.sqrt(good * bad)
            r = run_at(mid)
            probes.append(r)
            if r["bounded"]:
                good = mid
            else:
                bad = mid
    nonmono = any(p["bounded"] and good is not None and p["dt"] > good for p in probes)
    return good, bad, probes, nonmono


def _eig_limit(scene, bonded):
    """2 / omega_max of the initial bond network linearised (axial springs k_bond), with the plate
    particles' degrees of freedom removed (a velocity-driven plate is a Dirichlet boundary), times
    the dashpot factor sqrt(1 + zeta^2) - zeta: the exact Verlet limit of the linear system."""
    if not bonded or len(scene.bonds) == 0 or scene.n * scene.dim > 2500:
        return None
    from lattice_solid.verification.cases._common import bond_stiffness
    n, d = scene.position.shape
    K = bond_stiffness(scene)
    free = np.ones(n, bool)
    for pl in scene.plates:
        free[np.asarray(pl.particles)] = False
    keep = np.repeat(free, d)
    minv = 1.0 / np.sqrt(np.repeat(scene.mass, d))[keep]
    w2 = np.linalg.eigvalsh(K[np.ix_(keep, keep)] * np.outer(minv, minv))
    w = math.sqrt(max(float(w2.max()), 0.0))
    zeta = scene.params.damping_ratio()
    return 2.0 / w * (math.sqrt(1 + zeta * zeta) - zeta) if w > 0 else None


def _displacement_limit(scene):
    """The dt above which the initial fastest particle moves more than half the skin in one step
    (the BlowUpError displacement check), at the scene's skin and at the default alpha = 0.3."""
    v = float(np.sqrt((scene.velocity ** 2).sum(axis=1)).max())
    r0 = 2 * float(scene.radius.min())
    if v == 0:
        return None
    return {"this_skin": 0.5 * scene.params.alpha * r0 / v, "default_skin_alpha_0.3": 0.5 * 0.3 * r0 / v}


def _limited_by(probes, bad):
    """What made the smallest unbounded dt unbounded: the energy growth or a BlowUpError (quantity)."""
    if bad is None:
        return None
    p = min((p for p in probes if not p["bounded"]), key=lambda p: p["dt"])
    if not p.get("blow_up"):
        return "energy growth"
    if p["blow_up"]["quantity"] == "displacement in one step" and p["blow_up"]["step"] <= 2:
        return "a fast particle: dt v > skin / 2 at once"
    return f"unstable growth (BlowUpError at step {p['blow_up']['step']})"


# ============================================================================ peers
PEER_CASES = {"gouge_spring": True, "impact": False}  # case -> also at the quick size


def peer_stability(ctx, name, scene, backend, t_run, bound, halvings):
    """The same dt sweep for each peer (YADE, LIGGGHTS) and, for an apples-to-apples limit, for ours,
    all judged by one criterion (``comparisons.bench.stability_probe``: the run completes, stays
    finite, loses no particle and keeps kinetic + elastic overlap energy within GROWTH_FACTOR x its
    initial value) on the scene made peer-mappable (``mappable_variant``; changes listed); then what
    each does at its first unbounded dt over a 3 x longer run (an error message, NaN, particles lost,
    energy growth, or our BlowUpError naming step and particle)."""
    bench, why = H.peer_bench()
    if bench is None:
        return {"skipped": why}
    from lattice_solid.comparisons import BENCH_PEERS as PEERS
    variant, changes = bench.mappable_variant(scene)
    # quick: from stable_dt in steps of 1.5, one halving, no longer rerun (the first unbounded probe tells)
    sweep = ({"dt0": bound, "grow": 1.5, "halvings": 1, "longer": 0.0, "min_timeout": 10.0} if ctx.quick else
             {"dt0": 0.5 * bound, "grow": 1.25, "halvings": halvings, "longer": 3.0, "min_timeout": 20.0})
    out = {"scene_changes": changes, "sweep": sweep,
           "criterion": f"completes, finite, no particle lost, kinetic + overlap energy <= {GROWTH_FACTOR:g} x initial",
           "codes": {}}
    for code in [f"ours:{backend}", *PEERS]:
        r = _peer_sweep(bench, variant, code, t_run, sweep)
        if "skipped" not in r:
            r["measured_over_stable_dt"] = r["measured_limit"] / bound if r["measured_limit"] else None
            b = r["at_blow_up"] or {}
            r["behaviour_over_limit"] = _peer_behaviour(b)
        out["codes"][code] = r
        ctx.log(f"  {name:15s} {code:12s} " + (f"skipped: {r['skipped'].splitlines()[0][:100]}" if "skipped" in r else
                f"limit {H.fmt(r['measured_limit'])} (x{H.fmt(r['measured_over_stable_dt'])} stable_dt)  over it: "
                f"{r['behaviour_over_limit']}"))
    return out


def _peer_sweep(bench, scene, code, t_run, sweep):
    """:func:`sweep_dt` of one code by ``bench.stability_probe``, then its first unbounded dt rerun
    ``sweep["longer"]`` x longer (0: the sweep's own probe tells).  A run over the limit can slow
    down without end (YADE's periodic collider once particles fly off), so each probe is killed
    after max(min_timeout, 5 x the slowest bounded probe) seconds (x the run length).  ``{"skipped"}`` when the code
    cannot run the scene."""
    if not code.startswith("ours"):
        why = bench.refusal(scene, code)
        if why is not None:
            return {"code": code, **why}
    slowest = [0.0]

    def run_at(dt, t=t_run):
        p = bench.stability_probe(scene, code, dt, t, GROWTH_FACTOR,
                                  timeout=max(sweep["min_timeout"], 5 * slowest[0]) * t / t_run)
        if p["bounded"] is None:  # refused or gone while sweeping: unbounded is not the word for it
            p["bounded"] = False
        if p["bounded"]:
            slowest[0] = max(slowest[0], p["seconds"])
        return p

    good, bad, probes, nonmono = sweep_dt(run_at, sweep["dt0"], sweep["halvings"], sweep["grow"])
    first_bad = min((p for p in probes if not p["bounded"]), key=lambda p: p["dt"]) if bad else None
    over = run_at(bad, sweep["longer"] * t_run) if bad and sweep["longer"] else first_bad
    return {"code": code, "measured_limit": good, "first_unbounded_dt": bad, "probes": probes, "non_monotone": nonmono,
            "at_blow_up": over, "at_blow_up_run_length": (sweep["longer"] or 1.0) if bad else None,
            "limited_by": first_bad["reason"] if first_bad else None}


def _peer_behaviour(b) -> str:
    """One line: what a code did at its first unbounded dt (the 3 x longer run)."""
    if not b:
        return "-"
    if b.get("outcome") == "stopped: BlowUpError":
        return b["message"]
    if b.get("outcome") == "error":
        return "error: " + " | ".join(b["message"].splitlines()[-2:])
    if b.get("outcome") == "timed out":
        return b["reason"]
    what = [b.get("outcome", "?")]
    if b.get("first_nonfinite_step") is not None:
        what.append(f"first NaN/inf at recorded step {b['first_nonfinite_step']}")
    if b.get("max_energy_ratio") is not None:
        what.append(f"energy x{b['max_energy_ratio']:.3g} of initial" +
                    (f" (> {GROWTH_FACTOR:g} x from step {b['first_step_over_growth']})"
                     if b.get("first_step_over_growth") is not None else ""))
    return "; ".join(what)


def run(ctx) -> dict:
    from lattice_solid.geometry.stability import stable_dt
    steps_at_limit = 150 if ctx.quick else 2000
    halvings = 2 if ctx.quick else 5
    native = H.native_available()
    results, notes = [], []
    for name, spec in CASES.items():
        backend = spec["backend"] if (native or spec["backend"] == "reference") else "reference"
        scene = spec["build"](ctx.quick)
        bound = stable_dt(scene)
        t_run = steps_at_limit * spec.get("steps_factor", 1.0) * bound
        if "drive" in spec:
            scene = spec["drive"](scene, t_run)
        eig = _eig_limit(scene, spec.get("bonded", False))
        good, bad, probes, nonmono = sweep(scene, backend, t_run, 0.5 * bound, halvings, ctx.log)
        # what the code does beyond the limit: rerun the first unbounded dt without the energy stop
        at_blowup = probe(scene, backend, t_run * 3, dt=bad, stop_on_growth=False) if bad else None
        adaptive = {}
        aggressive = 0.4 * scene.params.alpha  # the largest max_move that keeps a step under half the skin
        for label, over in (("aggressive", {"dt": bound, "dt_max": 10 * (good or bound), "dt_min": 1e-6,
                                            "max_move": aggressive}),
                            ("default_max_move", {"dt": bound, "dt_max": 10 * (good or bound), "dt_min": 1e-6})):
            r = probe(scene, backend, t_run, adaptive=over)
            r["largest_dt_used"] = r["dt_used"][1]
            r["max_move"] = over.get("max_move", scene.params.max_move)
            r["within_measured_limit"] = bool(good is not None and (r["largest_dt_used"] is None
                                                                    or r["largest_dt_used"] <= good))
            adaptive[label] = r
        res = {"case": name, "backend": backend, "friction": spec["friction"], "particles": scene.n,
               "bonds": int(len(scene.bonds)), "run_time": t_run, "steps_at_stable_dt": int(round(t_run / bound)),
               "stable_dt": bound, "eigen_limit_2_over_omega_max": eig,
               "measured_limit": good, "first_unbounded_dt": bad,
               "measured_over_stable_dt": good / bound if good else None,
               "measured_over_eigen_limit": good / eig if good and eig else None,
               "limited_by": _limited_by(probes, bad),
               "displacement_limit": _displacement_limit(scene),
               "probes": probes, "non_monotone": nonmono, "at_blow_up": at_blowup, "adaptive": adaptive,
               "adaptive_within_limit": all(a["within_measured_limit"] for a in adaptive.values())}
        if name in PEER_CASES and (PEER_CASES[name] or not ctx.quick):
            res["peers"] = peer_stability(ctx, name, scene, backend, t_run, bound, halvings)
        results.append(res)
        what = at_blowup["blow_up"]["message"] if at_blowup and at_blowup.get("blow_up") else (
            at_blowup["reason"] if at_blowup else "-")
        ctx.log(f"  {name:15s} {backend:9s} stable_dt {bound:.4g}  eig {H.fmt(eig)}  measured {H.fmt(good)} "
                f"(x{H.fmt(res['measured_over_stable_dt'])})  adaptive max dt "
                f"{H.fmt(adaptive['aggressive']['largest_dt_used'])}  at blow-up: {what}")
        if nonmono:
            notes.append(f"{name}: a dt above the reported limit was bounded (stability is not monotone in dt here)")
        if not res["adaptive_within_limit"]:
            notes.append(f"{name}: the adaptive rule used a dt above the measured limit")
    notes.append(f"bounded = no BlowUpError and |energy residual| <= {GROWTH_FACTOR:g} x the energy scale over the "
                 "same physical time for every dt; the limit is bracketed to < 1% (full) by bisection")
    notes.append("a limit holds for the run length (the same physical time for every dt): just below 2/omega_max a "
                 "weak (nonlinear) instability can need more than a thousand steps to grow")
    for r in results:
        pe = r.get("peers")
        if not pe:
            continue
        if "skipped" in pe:
            notes.append(f"peers ({r['case']}): {pe['skipped']}")
            continue
        changed = f" on the peer-mappable scene ({'; '.join(pe['scene_changes'])})" if pe["scene_changes"] else ""
        notes.append(f"peers ({r['case']}){changed}, criterion: {pe['criterion']}:")
        for code, c in pe["codes"].items():
            notes.append(f"  {r['case']} {code}: " + (f"skipped: {c['skipped'].splitlines()[0]}" if "skipped" in c else
                         f"limit dt {H.fmt(c['measured_limit'])} (x{H.fmt(c['measured_over_stable_dt'])} stable_dt); "
                         f"first unbounded dt {H.fmt(c['first_unbounded_dt'])}: {c['limited_by']}; "
                         f"{H.fmt(c['at_blow_up_run_length'])} x the run there: "
                         f"{c['behaviour_over_limit']}"))
    cols = ["case", "backend", "friction", "N", "stable_dt", "2/w_max (eig)", "measured", "meas/stable", "meas/eig",
            "limited by", "adaptive max dt", "adaptive <= limit", "at blow-up"]
    trows = []
    for r in results:
        b = r["at_blow_up"]
        what = "-" if b is None else (f"BlowUpError step {b['blow_up']['step']} particle {b['blow_up']['particle']} "
                                      f"({b['blow_up']['quantity'].split(' in ')[0]})" if b.get("blow_up") else b["reason"])
        trows.append([r["case"], r["backend"], r["friction"], r["particles"], r["stable_dt"],
                      r["eigen_limit_2_over_omega_max"], r["measured_limit"], r["measured_over_stable_dt"],
                      r["measured_over_eigen_limit"], r["limited_by"], r["adaptive"]["aggressive"]["largest_dt_used"],
                      r["adaptive_within_limit"], what])
        for code, c in (r.get("peers") or {}).get("codes", {}).items():
            if "skipped" in c:
                continue
            trows.append([r["case"], code, r["friction"], r["particles"], r["stable_dt"], None, c["measured_limit"],
                          c["measured_over_stable_dt"], None, c["limited_by"], None, None, c["behaviour_over_limit"]])
    panels = []
    for r in results:
        ps = sorted(r["probes"], key=lambda p: p["dt"])
        ok = [p for p in ps if p["bounded"]]
        no = [p for p in ps if not p["bounded"]]
        series = {"bounded": {"x": [p["dt"] for p in ok], "y": [max(p["max_relative_residual"], 1e-16) for p in ok],
                              "style": "go"},
                  "unbounded": {"x": [p["dt"] for p in no],
                                "y": [min(max(p["max_relative_residual"], 1e-16), 1e6) for p in no], "style": "rx"}}
        vl = {}
        for code, c in (r.get("peers") or {}).get("codes", {}).items():
            if "skipped" in c:
                continue
            pp = sorted(c["probes"], key=lambda p: p["dt"])
            series[f"{code}: max energy / initial"] = {
                "x": [p["dt"] for p in pp], "y": [min(max(p.get("max_energy_ratio") or 1e6, 1e-16), 1e6) for p in pp],
                "style": "^:"}
            vl[f"{code} limit"] = c["measured_limit"]
        panels.append({"title": f"{r['case']} ({r['backend']}, friction {r['friction']}, N={r['particles']})",
                       "xlabel": "dt", "ylabel": "max |energy residual| / energy scale", "series": series,
                       "logy": True, "hlines": {f"unbounded above {GROWTH_FACTOR:g}": GROWTH_FACTOR},
                       "vlines": {"stable_dt": r["stable_dt"], "2/w_max eig": r["eigen_limit_2_over_omega_max"],
                                  "measured": r["measured_limit"],
                                  "adaptive max": r["adaptive"]["aggressive"]["largest_dt_used"], **vl}})
    plot = H.plot_series(ctx.out / "stability.png", panels, title=TITLE, ncols=3)
    headline = {r["case"]: {"measured_limit": r["measured_limit"], "stable_dt": r["stable_dt"],
                            "eigen_limit": r["eigen_limit_2_over_omega_max"],
                            "measured_over_stable_dt": r["measured_over_stable_dt"], "limited_by": r["limited_by"],
                            "adaptive_within_limit": r["adaptive_within_limit"]} for r in results}
    peers = {r["case"]: ({"skipped": r["peers"]["skipped"]} if "skipped" in r["peers"] else
                         {code: ({"skipped": c["skipped"]} if "skipped" in c else
                                 {"measured_limit": c["measured_limit"], "first_unbounded_dt": c["first_unbounded_dt"],
                                  "measured_over_stable_dt": c["measured_over_stable_dt"],
                                  "behaviour_over_limit": c["behaviour_over_limit"]})
                          for code, c in r["peers"]["codes"].items()})
             for r in results if r.get("peers")}
    return {"results": {"cases": results, "limits": headline, "growth_factor": GROWTH_FACTOR, "peers": peers},
            "table": {"columns": cols, "rows": trows}, "plots": [plot], "notes": notes}
