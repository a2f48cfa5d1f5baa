"""Cross-code verification cases: the same scene in ours, YADE, LIGGGHTS and LAMMPS (lattice_solid.comparisons).

Every case is tagged ``peer``.  It runs our backend and each peer that can express the scene; a
peer that cannot (LIGGGHTS and breakable bonds; YADE and LIGGGHTS and global damping, so the two
lattices taken to failure are LAMMPS's alone) is listed under ``details["refused"]`` with the
reason; a peer that could but is not installed makes the outcome *skipped*:
``details["skipped"]`` says which, ``passed`` is False (never a pass without the comparison), and
tests/test_peers.py turns that into a pytest skip.

Tolerances are of three kinds, named in each case: (a) against theory, the discretisation bound;
(b) peer against ours where the laws are the same map (velocity Verlet, same force expressions):
round-off only, 1e-8 or tighter; (c) where a peer's law differs in a documented detail, or the
system is chaotic, a bound justified by that detail or by the spread of our own runs under
1e-6 perturbations of the initial positions (comparisons/README.md lists the law details):

- Coulomb cap: both peers cap the tangential force at mu |F_n| with F_n including the dashpot
  (it can be negative as a damped contact opens); ours at mu max(F_n, 0).
- LIGGGHTS: the tangential spring history is incremented and then projected onto the new
  tangent plane without rescaling; ours turns the stored force (keeping its length) first.
- YADE: the FrictVisco dashpot uses the relative velocity times alpha = (R1 + R2) / (R1 + R2 -
  delta) (ScGeom's granular-ratcheting correction, always on in that law); the shear force is
  turned by the small-angle update f -= f x (n_old x n_new).
"""
from __future__ import annotations

import math

import numpy as np

from .registry import NO_LAMMPS_PEER, Outcome, check
from .cases._common import case as _case
from .cases._common import require

TAGS = ("peer",)


def case(name: str, **fields):
    """A peer case: on the model's own backends only (``NO_LAMMPS_PEER``)."""
    return _case(name, only=NO_LAMMPS_PEER, **fields)


# ============================================================================ shared
class Table:
    """Deviation rows (peer, quantity, value, reference, deviation, tolerance) -> sub-checks."""

    def __init__(self):
        self.rows = []

    def add(self, peer, quantity, value, reference, deviation, tolerance, kind="rel"):
        dev = float(deviation)
        ok = math.isfinite(dev) and dev <= tolerance
        self.rows.append({"peer": peer, "quantity": quantity, "value": _num(value), "reference": _num(reference),
                          "deviation": dev, "tolerance": float(tolerance), "kind": kind, "passed": bool(ok)})
        return ok

    def checks(self):
        return [(f"{r['peer']}: {r['quantity']} ({r['kind']} deviation)", r["deviation"], f"<= {r['tolerance']:.3g}",
                 r["passed"]) for r in self.rows]

    def worst(self):
        """The row with the largest deviation / tolerance."""
        def ratio(r):
            if r["tolerance"] > 0:
                return r["deviation"] / r["tolerance"]
            return 0.0 if r["deviation"] == 0 else math.inf
        return max(self.rows, key=ratio)


def _num(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def _skipped(expected: str, reason: str, refused=None) -> Outcome:
    return Outcome(measured="skipped", expected=expected, error=math.nan, tolerance=math.nan, passed=False,
                   details={"skipped": reason, "refused": refused or {}},
                   message=f"skipped: {reason} (install: apt-get install -y --no-install-recommends yade liggghts)")


def _missing(scene) -> tuple[str | None, dict]:
    """Which expressible peers are not installed (a reason string or None), and the refusals."""
    from lattice_solid.comparisons import PEERS, PeerUnsupported, adapter

    missing, refused = [], {}
    for name in PEERS:
        mod = adapter(name)
        try:
            mod.check(scene)
        except PeerUnsupported as exc:
            refused[name] = str(exc)
            continue
        if not mod.available():
            missing.append(f"{name} not installed")
    return ("; ".join(missing) or None), refused


def _finish(table: Table, details: dict, series: dict, xlabel: str, ylabel: str) -> Outcome:
    w = table.worst()
    out = check(w["deviation"], 0.0, abs=w["tolerance"])
    out.expected = f"{w['peer']}: {w['quantity']} within {w['tolerance']:.3g}"
    out.details.update(details)
    out.details["deviations"] = table.rows
    out.details["worst"] = f"{w['peer']}: {w['quantity']}"
    out.series, out.xlabel, out.ylabel = series, xlabel, ylabel
    return require(out, table.checks())


def _runs(label, scene, steps, record, backend, **kw):
    from lattice_solid.comparisons.cases import run_all_codes

    return run_all_codes(label, scene, steps, record, backend=backend, **kw)


def _decks(runs, store):
    for name, folder in runs.folders.items():
        store.setdefault("decks", {})[name] = folder
    for name, why in runs.refused.items():
        store.setdefault("refused", {})[name] = why


# ============================================================================ 1 head-on impact
@case("peer_head_on_impact",
      title="Peers: two-particle head-on impact, contact time and restitution (e = 1 and e = 0.5)",
      quantity="contact duration and restitution of two unit masses approaching at 0.1 (k = 1, dt = 0.01), "
               "measured from each code's positions and velocities every step, e = 1 and e = 0.5",
      expected="duration pi / (w0 sqrt(1 - zeta^2)), w0 = sqrt(k / m_eff); e as requested; every code the same",
      source="linear spring-dashpot in the relative coordinate (see restitution_dashpot); the dashpot mapping is "
             "YADE FrictViscoMat betan = zeta (cn = betan 2 sqrt(m_eff kn)) and LIGGGHTS hooke/stiffness "
             "gamman = 2 zeta sqrt(k / m_eff) (F = gamman m_eff v_n)",
      tolerance="against theory: duration zeta w0 dt + (w0 dt)^2/12, restitution (1 + e) zeta w0 dt + (w0 dt)^2/8 "
                "(the bounds of restitution_dashpot: explicit dashpot and Verlet phase error). Peer against ours: "
                "1e-8 relative where the law is the same map (LIGGGHTS at both e, YADE at e = 1: only summation "
                "order differs). YADE at e = 0.5: its dashpot velocity is scaled by alpha = r0 / (r0 - delta), "
                "up to 1.07 at the peak overlap, which lowers e by ~1.5 %: tolerance 3 % on e and 1 % on the "
                "duration against ours, and 1e-8 against a 1D emulation of exactly that law (which shows alpha is "
                "the whole difference).",
      tags=TAGS)
def peer_head_on_impact(backend: str):
    from lattice_solid.comparisons import Record
    from lattice_solid.comparisons.cases import (IMPACT_STEPS, impact_measure, impact_scene, impact_theory,
                                                 yade_dashpot_emulation)

    skip, refused = _missing(impact_scene(1.0))
    if skip:
        return _skipped("every code on the analytic contact time", skip, refused)
    table, details, series = Table(), {}, {}
    for e in (1.0, 0.5):
        scene = impact_scene(e)
        th = impact_theory(scene)
        dt = scene.params.dt
        wdt = th["w0"] * dt
        tol_d = th["zeta"] * wdt + wdt**2 / 12
        tol_e = (1 + e) * th["zeta"] * wdt + wdt**2 / 8
        runs = _runs(f"head_on_e{e}", scene, IMPACT_STEPS, Record(every=1), backend)
        _decks(runs, details)
        ours = impact_measure(runs.ours)
        details[f"e={e}"] = {"theory": {"duration": th["duration"], "e": e},
                             "ours": {k: ours[k] for k in ("duration", "e")}}
        table.add("ours", f"duration vs theory (e={e})", ours["duration"], th["duration"],
                  abs(ours["duration"] / th["duration"] - 1), tol_d)
        table.add("ours", f"restitution vs theory (e={e})", ours["e"], e, abs(ours["e"] - e), tol_e, "abs")
        series[f"ours gap (e={e})"] = (ours["t"].tolist(), ours["gap"].tolist())
        for name, res in runs.peers.items():
            m = impact_measure(res)
            details[f"e={e}"][name] = {k: m[k] for k in ("duration", "e")}
            series[f"{name} gap (e={e})"] = (m["t"].tolist(), m["gap"].tolist())
            table.add(name, f"duration vs theory (e={e})", m["duration"], th["duration"],
                      abs(m["duration"] / th["duration"] - 1), tol_d if not (name == "yade" and e < 1) else 0.02)
            same_map = not (name == "yade" and e < 1)
            table.add(name, f"duration vs ours (e={e})", m["duration"], ours["duration"],
                      abs(m["duration"] / ours["duration"] - 1), 1e-8 if same_map else 0.01)
            table.add(name, f"restitution vs ours (e={e})", m["e"], ours["e"], abs(m["e"] / ours["e"] - 1),
                      1e-8 if same_map else 0.03)
            if not same_map:
                em = yade_dashpot_emulation(scene, IMPACT_STEPS)
                details[f"e={e}"]["yade law emulated"] = em
                table.add(name, f"restitution vs emulated YADE dashpot (e={e})", m["e"], em["e"],
                          abs(m["e"] / em["e"] - 1), 1e-8)
                table.add(name, f"duration vs emulated YADE dashpot (e={e})", m["duration"], em["duration"],
                          abs(m["duration"] / em["duration"] - 1), 1e-8)
    return _finish(table, details, series, "time", "gap r - r0")


# ============================================================================ 2 sliding on a wall
@case("peer_wall_sliding",
      title="Peers: a particle sliding on a frictional wall, deceleration mu g and stopping distance",
      quantity="one unit mass resting at its static overlap on a floor (g = 1e-3, mu = 0.3, k_t = 0.5, dt = 0.05), "
               "launched along it at v0 = 0.02: the deceleration (slope of v(t) while sliding) and the distance "
               "to the stop",
      expected="deceleration mu g; stopping distance v0^2 / (2 mu g) = 0.6667; every code the same trajectory",
      source="Coulomb sliding: the spring saturates at mu N with N = m g (no bounce: it starts at the static "
             "overlap); after the stop the tangential spring holds it",
      tolerance="deceleration against theory 1e-4 relative (the sliding force is exactly mu N; the fit only sees "
                "round-off and the first steps' spring build-up, excluded); stopping distance (mu m g / k_t + "
                "v0 dt) / s relative (the stick-phase spring stretch plus one step of slip); peers against ours: "
                "max position difference over the run / s <= 1e-8 (same map).",
      tags=TAGS)
def peer_wall_sliding(backend: str):
    from lattice_solid.comparisons import Record
    from lattice_solid.comparisons.cases import (SLIDE_DT, SLIDE_G, SLIDE_KT, SLIDE_MU, along_slope,
                                                 position_deviation, wall_particle_scene)

    v0, steps = 0.02, 1800
    scene = wall_particle_scene(0.0, v0)
    skip, refused = _missing(scene)
    if skip:
        return _skipped("mu g and v0^2 / (2 mu g)", skip, refused)
    runs = _runs("wall_sliding", scene, steps, Record(every=5), backend)
    s_theory = v0**2 / (2 * SLIDE_MU * SLIDE_G)
    tol_s = (SLIDE_MU * SLIDE_G / SLIDE_KT + v0 * SLIDE_DT) / s_theory
    table, details, series = Table(), {}, {}
    _decks(runs, details)
    for name, res in [("ours", runs.ours)] + list(runs.peers.items()):
        s, vs = along_slope(res, 0.0)
        sliding = vs > 0.1 * v0
        sel = np.flatnonzero(sliding)[3:-3]
        decel = -float(np.polyfit(res.time[sel], vs[sel], 1)[0])
        stop = float(np.mean(s[-20:]))
        details[name] = {"deceleration": decel, "stopping_distance": stop}
        table.add(name, "deceleration vs mu g", decel, SLIDE_MU * SLIDE_G, abs(decel / (SLIDE_MU * SLIDE_G) - 1), 1e-4)
        table.add(name, "stopping distance vs v0^2/(2 mu g)", stop, s_theory, abs(stop / s_theory - 1), tol_s)
        series[f"{name} v(t)"] = (res.time.tolist(), vs.tolist())
        if name != "ours":
            dev = float(position_deviation(scene, res, runs.ours).max())
            table.add(name, "trajectory vs ours (max |dx| / s)", dev, 0.0, dev / s_theory, 1e-8, "abs")
    series["theory v0 - mu g t"] = ([0.0, v0 / (SLIDE_MU * SLIDE_G)], [v0, 0.0])
    return _finish(table, details, series, "time", "velocity along the wall")


# ============================================================================ 3 incline
STICK_DEG, SLIDE_DEG = 10.0, 25.0


@case("peer_incline_stick_slide",
      title="Peers: a particle on an inclined frictional wall sticks below tan(theta) = mu and slides above",
      quantity="one unit mass released at rest at its static overlap on a wall tilted by 10 deg (tan = 0.18 < "
               "mu = 0.3) and by 25 deg (tan = 0.47 > mu): the largest down-slope displacement (stick) and the "
               "acceleration (slide); the tilted wall reaches the peers by one rigid rotation of the scene",
      expected="stick: displacement below the tangential spring's stretch; slide: a = g (sin theta - mu cos theta)",
      source="Coulomb: static equilibrium needs m g sin theta <= mu m g cos theta; otherwise the spring saturates "
             "and the particle slides with the net down-slope force m g (sin - mu cos)",
      tolerance="stick: |displacement| <= 2 mu m g cos theta / k_t for the whole run (the spring force never "
                "exceeds mu N, so a stuck particle oscillates within twice the largest stretch; released from rest "
                "it overshoots to 2 m g sin theta / k_t, slips a little where that passes mu N, and stops; a "
                "sliding particle leaves the bound within a few steps); slide: the fitted acceleration within 1e-4 of theory (exact "
                "Coulomb force); peers against ours: max position difference <= 1e-10 absolute (stick, "
                "displacements ~1e-4) and <= 1e-8 of the slide distance (same map, rotated frame).",
      tags=TAGS)
def peer_incline_stick_slide(backend: str):
    from lattice_solid.comparisons import Record
    from lattice_solid.comparisons.cases import SLIDE_G, SLIDE_KT, SLIDE_MU, along_slope, position_deviation, wall_particle_scene

    steps = 1200
    probe = wall_particle_scene(SLIDE_DEG, 0.0)
    skip, refused = _missing(probe)
    if skip:
        return _skipped("stick below tan(theta) = mu, slide above", skip, refused)
    table, details, series = Table(), {}, {}
    for deg in (STICK_DEG, SLIDE_DEG):
        th = math.radians(deg)
        scene = wall_particle_scene(deg, 0.0)
        runs = _runs(f"incline_{deg:g}", scene, steps, Record(every=5), backend)
        _decks(runs, details)
        for name, res in [("ours", runs.ours)] + list(runs.peers.items()):
            s, vs = along_slope(res, deg)
            series[f"{name} s(t) ({deg:g} deg)"] = (res.time.tolist(), s.tolist())
            if deg == STICK_DEG:
                bound = 2 * SLIDE_MU * SLIDE_G * math.cos(th) / SLIDE_KT
                worst = float(np.max(np.abs(s)))
                details[f"{name} stick max |s|"] = worst
                table.add(name, f"stick displacement / bound ({deg:g} deg)", worst, bound, worst / bound, 1.0, "ratio")
            else:
                a_th = SLIDE_G * (math.sin(th) - SLIDE_MU * math.cos(th))
                k = len(s) // 4
                a = -2.0 * float(np.polyfit(res.time[k:], s[k:], 2)[0])  # s decreases: down-slope
                details[f"{name} slide acceleration"] = a
                table.add(name, f"slide acceleration vs g (sin - mu cos) ({deg:g} deg)", a, a_th, abs(a / a_th - 1), 1e-4)
            if name != "ours":
                dev = float(position_deviation(scene, res, runs.ours).max())
                if deg == STICK_DEG:
                    table.add(name, f"trajectory vs ours ({deg:g} deg, max |dx|)", dev, 0.0, dev, 1e-10, "abs")
                else:
                    span = float(np.max(np.abs(along_slope(runs.ours, deg)[0])))
                    table.add(name, f"trajectory vs ours ({deg:g} deg, max |dx| / distance)", dev, 0.0, dev / span, 1e-8, "abs")
    return _finish(table, details, series, "time", "displacement along the slope (up-slope > 0)")


# ============================================================================ 4 / 7 settling
def _settling(label, scene, steps, every, backend, tol, throughput_run=False):
    from lattice_solid.comparisons import Record
    from lattice_solid.comparisons.cases import settling_statistics, throughput

    skip, refused = _missing(scene)
    if skip:
        return _skipped("the same settled statistics in every code", skip, refused)
    runs = _runs(label, scene, steps, Record(every=every), backend)
    table, details, series = Table(), {}, {}
    _decks(runs, details)
    stats = {name: settling_statistics(scene, res) for name, res in [("ours", runs.ours)] + list(runs.peers.items())}
    ref = stats["ours"]
    for name, st in stats.items():
        details[name] = {k: v for k, v in st.items() if k != "series"}
        series[f"{name} kinetic energy"] = (
            (runs.ours if name == "ours" else runs.peers[name]).time.tolist(), st["series"]["kinetic"].tolist())
        if name == "ours":
            continue
        table.add(name, "mean height of the centres", st["mean_height"], ref["mean_height"],
                  rel_(st["mean_height"], ref["mean_height"]), tol["mean_height"])
        table.add(name, "packing height (max of x_up + R)", st["packing_height"], ref["packing_height"],
                  rel_(st["packing_height"], ref["packing_height"]), tol["packing_height"])
        table.add(name, "contact count", st["contacts"], ref["contacts"], rel_(st["contacts"], ref["contacts"]),
                  tol["contacts"])
        table.add(name, "floor force / weight", st["floor_force"], ref["floor_force"],
                  abs(st["floor_force"] - ref["floor_force"]), tol["floor_force"], "abs")
        ke, ke_ref = st["series"]["kinetic"], ref["series"]["kinetic"]
        table.add(name, "kinetic energy history (max |dKE| / KE peak)", float(np.max(np.abs(ke - ke_ref))), 0.0,
                  float(np.max(np.abs(ke - ke_ref))) / ref["kinetic_peak"], tol["kinetic_history"], "abs")
        table.add(name, "final kinetic energy", st["kinetic_final"], ref["kinetic_final"],
                  rel_(st["kinetic_final"], ref["kinetic_final"]), tol["kinetic_final"])
    tp = {f"ours ({backend})": throughput(runs.ours)}
    tp.update({name: throughput(res) for name, res in runs.peers.items()})
    if throughput_run:
        from lattice_solid.backends import available
        from lattice_solid.comparisons.common import run_ours

        other = "native" if backend == "reference" else "reference"
        if other in available():
            opts = {"threads": 1} if other == "native" else {}
            tp[f"ours ({other})"] = throughput(run_ours(scene, steps, Record(every=every), other, **opts))
    details["throughput"] = tp
    return _finish(table, details, series, "time", "kinetic energy")


def rel_(a, b):
    return abs(float(a) - float(b)) / max(abs(float(b)), 1e-300)


SETTLING_TOL = {"mean_height": 2e-3, "packing_height": 3e-3, "contacts": 0.02, "floor_force": 0.01,
                "kinetic_history": 0.03, "kinetic_final": 0.10}
SETTLING_TOL_TEXT = (
    "statistics of a chaotic system, not trajectories. Our own runs under 1e-3 r0 perturbations of the initial "
    "positions spread by 2e-5 (mean height), 3e-4 (packing height), 4e-4 (contacts), 5e-4 (floor force / "
    "weight) and 2e-3 (final kinetic energy); the peers differ from ours in the documented law details (Coulomb "
    "cap on |F_n|, LIGGGHTS's unrescaled history projection, YADE's alpha-scaled dashpot), which moved these "
    "statistics by 5e-4, 2e-4, 1.2e-3, 1.4e-3 and 1 % when measured. Tolerances, about 4x the largest of those: "
    "mean height 2e-3, packing height 3e-3, contact count 2 %, floor force / weight 0.01 absolute, kinetic "
    "energy history max |dKE| <= 3 % of its peak, final kinetic energy 10 % (a small residual rattle).")


@case("peer_settling_2d",
      title="Peers: quasi-2D granular assembly settling under gravity between walls (2000 particles)",
      quantity="2000 polydisperse discs (R 0.4 .. 0.6, unit masses) dropped from a jittered grid into a box "
               "(floor, two side walls), g = 1e-3, spring + dashpot (e = 0.3) + Cundall-Strack (mu = 0.5), "
               "dt = 0.1, 4000 steps: statistics over the last 5 frames and the kinetic energy history; plus "
               "each code's throughput (particle-steps/s, one core) measured in the same run",
      expected="the same statistics from every code (ours as the reference)",
      source="same scene, same linear spring-dashpot-Coulomb law in all three codes (comparisons/common.py maps "
             "every parameter); in 2D YADE runs plane-constrained 3D (blocked z) and LIGGGHTS dimension 2",
      tolerance=SETTLING_TOL_TEXT,
      tags=TAGS)
def peer_settling_2d(backend: str):
    from lattice_solid.comparisons.cases import settling_scene

    return _settling("settling_2d", settling_scene(2000, 2, 100.0), 4000, 200, backend, SETTLING_TOL,
                     throughput_run=True)


@case("peer_settling_3d",
      title="Peers: a 3D granular column settling in a box (500 spheres)",
      quantity="500 polydisperse spheres (R 0.4 .. 0.6, unit masses) dropped from a jittered grid into a box "
               "(floor and four side walls), g = 1e-3, spring + dashpot (e = 0.3) + Cundall-Strack (mu = 0.5), "
               "dt = 0.1, 4000 steps: the same statistics as peer_settling_2d",
      expected="the same statistics from every code (ours as the reference)",
      source="as peer_settling_2d, fully 3D (YADE rotations blocked; LIGGGHTS fix nve)",
      tolerance="the tolerances of peer_settling_2d (measured 3D deviations were smaller: <= 3e-4 on heights, "
                "0 on the contact count, 1.5e-4 on floor force / weight).",
      tags=TAGS)
def peer_settling_3d(backend: str):
    from lattice_solid.comparisons.cases import settling_scene

    return _settling("settling_3d", settling_scene(500, 3, 7.6), 4000, 200, backend, SETTLING_TOL)


# ============================================================================ 5 sheared layer
@case("peer_sheared_layer",
      title="Peers: macroscopic friction of a sheared frictional granular layer between driving plates",
      quantity="400 polydisperse discs between rough plates, periodic in x; bottom plate fixed, top plate at "
               "v_x = 0.01 under a constant normal load 0.004 L (force-driven along y); spring + dashpot (e = 0.5) "
               "+ Cundall-Strack (mu = 0.5); after our preparation (press, then pre-shear to the sheared "
               "state), 4000 steps (shear strain 0.2): |F_x| / |F_y| on the top plate, averaged over each half",
      expected="the same macroscopic friction from every code; the plate carries the load",
      source="shear over normal force on the driving plate (Simulation.observables' macroscopic_friction); "
             "force-driven plate axes map to LIGGGHTS fix move (NULL) + fix aveforce and to a YADE driver "
             "that gives each plate particle the plate's mean force plus its share of the load",
      tolerance="second-half mean friction <|F_x|> / <|F_y|>: 8 % relative against ours (our own runs under "
                "1e-6 perturbations of the positions spread by +-2.2 % (std 1.4 %) around 0.83; the law "
                "details add a few %); first-half mean (the start-up from unstretched springs, reproducible to "
                "0.3 % in our runs): 5 %; mean normal force against the load 0.004 L: 2 % for every code (the "
                "force drive is exact, only the plate's inertial fluctuation remains).",
      tags=TAGS)
def peer_sheared_layer(backend: str):
    from lattice_solid.comparisons import Record
    from lattice_solid.comparisons.cases import (impact_scene, macroscopic_friction, prep_backend,
                                                 sheared_layer_scene, throughput)

    skip, refused = _missing(impact_scene(0.5))  # the layer itself is expressible by both peers
    if skip:
        return _skipped("the same macroscopic friction in every code", skip, refused)
    stress = 0.004
    scene = sheared_layer_scene(stress=stress, backend=prep_backend())
    load = stress * float(scene.box.lengths[0])
    runs = _runs("sheared_layer", scene, 4000, Record(every=50), backend)
    table, details, series = Table(), {}, {}
    _decks(runs, details)
    means = {}
    for name, res in [("ours", runs.ours)] + list(runs.peers.items()):
        m = macroscopic_friction(scene, res)
        f = res.plate_force["top"]
        h = len(f) // 2
        first = float(np.mean(np.abs(f[2:h, 0])) / np.mean(np.abs(f[2:h, 1])))
        second = float(np.mean(np.abs(f[h:, 0])) / np.mean(np.abs(f[h:, 1])))
        normal = float(np.mean(np.abs(f[2:, 1])))
        means[name] = (first, second)
        details[name] = {"friction_first_half": first, "friction_second_half": second, "mean_normal_force": normal,
                         "load": load, "throughput": throughput(res)}
        table.add(name, "mean normal force vs the load", normal, load, rel_(normal, load), 0.02)
        series[f"{name} |F_x| / |F_y|"] = (m["strain"].tolist(), np.nan_to_num(m["mu"]).tolist())
        if name != "ours":
            table.add(name, "friction, second half", second, means["ours"][1], rel_(second, means["ours"][1]), 0.08)
            table.add(name, "friction, first half", first, means["ours"][0], rel_(first, means["ours"][0]), 0.05)
    return _finish(table, details, series, "shear strain", "macroscopic friction |F_x| / |F_y|")


# ============================================================================ 6 bonds
@case("peer_bonded_fracture",
      title="Peers: bonded pull and 2D lattice tension against YADE's cohesive law and LAMMPS's harmonic bonds",
      quantity="(a) two bonded unit masses, one held, one pulled at 1e-3 (k_b = 1, r_break = 1.05, dt = 0.05): "
               "force-displacement and the separation at the break; (b) an 8 x 12 bonded triangular lattice "
               "(r_break = 1.02) pulled by its top row at 2e-3 (dt = 0.1, 1500 steps): plate force history, the "
               "step of the first break, bonds left",
      expected="F = k_b (r - r0) up to r_break, then 0; YADE and LAMMPS identical to ours (LIGGGHTS refuses: no "
               "breakable bonds)",
      source="YADE CohFrictMat + Law2_ScGeom6D_CohFrictPhys_CohesionMoment: normalAdhesion = normalCohesion min(R)^2 "
             "with normalCohesion = k_b (r_break - (R1 + R2)) / min(R)^2, so the bond breaks the first step "
             "k_b (r - r0) exceeds it, i.e. r > r_break, as ours (bonds.py); bonds are created per pair of our "
             "bond list with kn = k_b, ks = 0 (central); LAMMPS bond_style harmonic (K = k_b / 2) with fix bond/break "
             "at r_break, one per bond colour (comparisons/lammps.py)",
      tolerance="(a) force against k_b (r - r0): 1e-12 (exact); the break separation: r_break < r <= r_break + v dt "
                "(it breaks the first step beyond); YADE and LAMMPS against ours: force curve 1e-8 of the peak, the "
                "same break step. (b) YADE and LAMMPS against ours: plate force history 1e-6 of the peak force, first break at "
                "the same recorded step, bonds left within 2 % (after the first break the fracture can branch "
                "chaotically; measured: identical).",
      tags=TAGS)
def peer_bonded_fracture(backend: str):
    from lattice_solid.comparisons import Record
    from lattice_solid.comparisons.cases import (PULL_DT, PULL_RBREAK, PULL_V, bonded_pull_scene, first_break,
                                                 lattice_tension_scene)

    pull = bonded_pull_scene()
    skip, refused = _missing(pull)
    if skip:
        return _skipped("YADE identical to ours", skip, refused)
    table, details, series = Table(), {}, {}
    runs = _runs("bonded_pull", pull, 1200, Record(every=1), backend)
    _decks(runs, details)
    for name, res in [("ours", runs.ours)] + list(runs.peers.items()):
        r = res.position[:, 1, 0] - res.position[:, 0, 0]
        f = res.plate_force["pull"][:, 0]
        k = first_break(res)
        intact = slice(0, k)
        exact = -(r[intact] - 1.0)  # the bond pulls the pulled particle back: F_x = -k_b (r - r0)
        table.add(name, "pull force vs -k_b (r - r0) while intact", float(np.max(np.abs(f[intact] - exact))), 0.0,
                  float(np.max(np.abs(f[intact] - exact))), 1e-12, "abs")
        rb = float(r[k]) if k is not None else math.nan
        details[f"{name} break"] = {"step": int(res.steps[k]) if k is not None else None, "separation": rb}
        table.add(name, "break separation - r_break (in units of v dt)", rb, PULL_RBREAK,
                  (rb - PULL_RBREAK) / (PULL_V * PULL_DT) if rb > PULL_RBREAK else math.inf, 1.0, "ratio")
        series[f"{name} pull force"] = ((r - 1.0).tolist(), (-f).tolist())
        if name != "ours":
            fo = runs.ours.plate_force["pull"][:, 0]
            table.add(name, "pull force curve vs ours", float(np.max(np.abs(f - fo))), 0.0,
                      float(np.max(np.abs(f - fo))) / float(np.max(np.abs(fo))), 1e-8, "abs")
            ko = first_break(runs.ours)
            table.add(name, "break step vs ours", int(res.steps[k]), int(runs.ours.steps[ko]),
                      abs(int(res.steps[k]) - int(runs.ours.steps[ko])), 0, "steps")
    lat = lattice_tension_scene()
    runs = _runs("lattice_tension", lat, 1500, Record(every=5), backend)
    _decks(runs, details)
    fo = runs.ours.plate_force["top"][:, 1]
    ko = first_break(runs.ours)
    details["lattice ours"] = {"first_break_step": int(runs.ours.steps[ko]) if ko is not None else None,
                               "bonds_left": int(runs.ours.bonds_intact[-1]), "bonds": len(lat.bonds),
                               "peak_force": float(np.max(np.abs(fo)))}
    disp = runs.ours.time * float(lat.plates[1].value[1])
    series["ours lattice: tension on the top plate"] = (disp.tolist(), (-fo).tolist())
    for name, res in runs.peers.items():
        f = res.plate_force["top"][:, 1]
        k = first_break(res)
        details[f"lattice {name}"] = {"first_break_step": int(res.steps[k]) if k is not None else None,
                                      "bonds_left": int(res.bonds_intact[-1]), "peak_force": float(np.max(np.abs(f)))}
        series[f"{name} lattice: tension on the top plate"] = (disp.tolist(), (-f).tolist())
        table.add(name, "lattice plate force history vs ours", float(np.max(np.abs(f - fo))), 0.0,
                  float(np.max(np.abs(f - fo))) / float(np.max(np.abs(fo))), 1e-6, "abs")
        table.add(name, "lattice first break (recorded frame) vs ours", k, ko,
                  abs(k - ko) if (k is not None and ko is not None) else math.inf, 0, "frames")
        table.add(name, "lattice bonds left vs ours", int(res.bonds_intact[-1]), int(runs.ours.bonds_intact[-1]),
                  rel_(res.bonds_intact[-1], max(runs.ours.bonds_intact[-1], 1)), 0.02)
    return _finish(table, details, series, "displacement (r - r0, or top-plate displacement)", "force")


# ============================================================================ 8 / 9 bonded lattices to failure
FAILURE_FORCE_TOL = 1e-11


def _failure(label, scene, axis, backend, count_tol, peak_tol):
    from lattice_solid.comparisons import Record
    from lattice_solid.comparisons.cases import FAILURE_EVERY, FAILURE_STEPS, failure_measure

    skip, refused = _missing(scene)
    if skip:
        return _skipped("LAMMPS identical to ours up to the first break", skip, refused)
    runs = _runs(label, scene, FAILURE_STEPS, Record(every=FAILURE_EVERY), backend)
    table, details, series = Table(), {}, {}
    _decks(runs, details)
    ours = failure_measure(runs.ours, axis)
    t = runs.ours.time
    details["ours"] = {"first_break_step": ours["first_step"], "first_bonds": sorted(ours["first_bonds"]),
                       "bonds_broken": int(ours["broken_count"][-1]), "bonds": len(scene.bonds), "peak_force": ours["peak"]}
    scale = (ours["peak"], max(int(ours["broken_count"][-1]), 1))  # both curves on [0, 1]
    series["ours: plate force / peak"] = (t.tolist(), (ours["force"] / scale[0]).tolist())
    series["ours: bonds broken / final count"] = (t.tolist(), (ours["broken_count"] / scale[1]).tolist())
    for name, res in runs.peers.items():
        m = failure_measure(res, axis)
        series[f"{name}: plate force / peak"] = (t.tolist(), (m["force"] / scale[0]).tolist())
        series[f"{name}: bonds broken / final count"] = (t.tolist(), (m["broken_count"] / scale[1]).tolist())
        before = runs.ours.steps < ours["first_step"]
        dev = float(np.max(np.abs(m["force"][before] - ours["force"][before]))) / ours["peak"]
        details[name] = {"first_break_step": m["first_step"], "first_bonds": sorted(m["first_bonds"]),
                         "bonds_broken": int(m["broken_count"][-1]), "peak_force": m["peak"],
                         "broken_bonds_identical": m["broken"] == ours["broken"],
                         "force_history_deviation_whole_run": float(np.max(np.abs(m["force"] - ours["force"]))) / ours["peak"]}
        table.add(name, "plate force before the first break (max |dF| / peak)", dev, 0.0, dev, FAILURE_FORCE_TOL, "abs")
        table.add(name, "step of the first break", m["first_step"], ours["first_step"],
                  abs(m["first_step"] - ours["first_step"]) if m["first_step"] is not None else math.inf, 0, "steps")
        table.add(name, "bonds broken in the first break (symmetric difference)", len(m["first_bonds"]),
                  len(ours["first_bonds"]), len(m["first_bonds"] ^ ours["first_bonds"]), 0, "bonds")
        dn = float(np.max(np.abs(m["broken_count"] - ours["broken_count"]))) / ours["broken_count"][-1]
        table.add(name, "bonds broken over time (max |dn| / final count)", dn, 0.0, dn, count_tol, "abs")
        table.add(name, "peak plate force", m["peak"], ours["peak"], rel_(m["peak"], ours["peak"]), peak_tol)
    return _finish(table, details, series, "time", "plate force / peak; bonds broken / final count (ours')")


FAILURE_TOL_TEXT = (
    "before the first break: max |F_LAMMPS - F_ours| <= 1e-11 of the peak force over the recorded frames (the "
    "same map: velocity Verlet, F = k_b (r - r0) as bond_style harmonic with K = k_b / 2, fix viscous scaled by "
    "mass; only the order of each particle's force sum differs, a few ulp a step accumulated over ~450 steps; "
    "measured {pre}); the first break: the same step and the same bonds (exact: fix bond/break removes bonds "
    "with r > r_break after the drift, before the forces, as ours, one fix per bond colour so every overstretched "
    "bond goes in its step). After it, statistics: {after}")


_FAILURE_FIELDS = {  # field: (peer_lattice_failure_2d, peer_fcc_compression_3d)
    "title": ("Peers: a 2D bonded lattice pulled to failure (LAMMPS; YADE and LIGGGHTS refuse it)",
              "Peers: a 3D FCC block compressed until its bonds break (LAMMPS; YADE and LIGGGHTS refuse it)"),
    "quantity": (
        "a 12 x 16 triangular lattice (521 bonds, k_b = 1, r_break = 1.02, global damping 0.01, dt = 0.1) pulled by "
        "its top row at v_y = 5e-3 off its held bottom row, 3000 steps (it comes apart), recorded every 10: the top "
        "plate's force, the first break (step and bonds), bonds broken over time, the peak force",
        "a 3 x 3 x 5-cell FCC block (180 particles, 790 bonds, k_b = 1, r_break = 1.02, global damping 0.01, "
        "dt = 0.1) pressed by its top layer at v_z = -5e-3 onto its held bottom layer, 3000 steps (bonds break in "
        "tension as it bulges, then it crushes), recorded every 10: as peer_lattice_failure_2d"),
    "expected": tuple(f"LAMMPS identical to ours up to the first break, the same first break, the same {w} statistics"
                      for w in ("fracture", "crushing")),
    "source": (
        "the bond law as bond_style harmonic + fix bond/break per bond colour, global damping as fix viscous "
        "(comparisons/lammps.py); YADE refuses global viscous damping, LIGGGHTS breakable bonds",
        "as peer_lattice_failure_2d, in 3D; an exact map because fix bond/break breaks in tension only "
        "(bond_style bpm/spring would break the compressed bonds too: |strain| > eps_c) and the adapter gives each "
        "atom's special list room for its 1-2, 1-3 and 1-4 neighbours (fix bond/break rebuilds them; 115 in FCC, "
        "without which a list overflows into the next atom's)"),
    "tolerance": (
        FAILURE_TOL_TEXT.format(pre="2e-13", after=(
            "our own runs under 1e-6 perturbations of the positions break the same bonds in the same recorded "
            "frames (spread 0) and spread the peak force by 1.7e-5: bonds broken over time within 0.02 of the final "
            "count at every frame (one or two bonds), peak force 1e-4 relative (about 6x its spread).")),
        FAILURE_TOL_TEXT.format(pre="5e-14 to 1.1e-13", after=(
            "the crushing is chaotic: our own runs under 1e-12 perturbations of the positions (the two codes' "
            "round-off scale) break the same bonds in the same frames, under 1e-6 perturbations the broken count "
            "over time spreads by up to 0.15 of the final count and the peak force by 1.9e-5: bonds broken over "
            "time within 0.2 of the final count, peak force 1e-4 relative."))),
}


def _failure_case(k: int, name: str, builder: str, axis: int, count_tol: float):
    def run(backend: str):
        from lattice_solid.comparisons import cases

        return _failure(name[len("peer_"):], getattr(cases, builder)(), axis, backend, count_tol, 1e-4)

    run.__name__ = run.__qualname__ = name
    return case(name, tags=TAGS, **{f: v[k] for f, v in _FAILURE_FIELDS.items()})(run)


peer_lattice_failure_2d = _failure_case(0, "peer_lattice_failure_2d", "lattice_failure_2d_scene", 1, 0.02)
peer_fcc_compression_3d = _failure_case(1, "peer_fcc_compression_3d", "fcc_compression_scene", 2, 0.2)
