"""Energy: the order of velocity Verlet's energy error, its shadow-Hamiltonian bound, the
stability limit, and the closure of the energy ledger with every term active."""
from __future__ import annotations

import math

import numpy as np

from lattice_solid import Params, Wall, fcc_lattice, triangular_lattice
from lattice_solid.geometry.stability import stable_dt

from ..registry import check, check_at_most, NO_LAMMPS_LEDGER, WITH_LAMMPS
from ._common import case, loglog_slope, omega_max, record, require, shadow_bound, simulation, within


def _residual_history(scene, steps, every=1):
    sim = simulation(scene)
    t, res, emech = [], [], []

    def obs(s):
        en = s.energy()
        t.append(s.engine.time)
        res.append(en["residual"])
        emech.append(en["kinetic"] + en["potential"])

    record(sim, steps, obs, every)
    return sim, np.array(t), np.array(res), np.array(emech)


# ---------------------------------------------------------------------------- drift order
DRIFT_DTS = (0.1, 0.05, 0.025, 0.0125)
DRIFT_T = 20.0


def _lattice_2d(dt):
    return triangular_lattice(12, 12, periodic=(True, True), random_velocity=0.02, seed=3, params=Params(dt=dt))


@case("energy_drift_order",
      backends=WITH_LAMMPS,
      title="Velocity Verlet: energy error is second order in dt and does not drift",
      quantity="log-log slope of max |E_n - E_0| / E_0 against dt (undamped periodic 12x12 triangular lattice, "
               "thermal velocities 0.02, same physical time T = 20 at dt = 0.1, 0.05, 0.025, 0.0125)",
      expected="2",
      source="velocity Verlet is symplectic and second order: it exactly conserves a shadow Hamiltonian "
             "H + O(dt^2), so |E_n - E_0| = O(dt^2) uniformly in time (Hairer, Lubich & Wanner, Geometric "
             "Numerical Integration, IX.3); per normal mode the invariant is p^2 + w^2 q^2 (1 - (w dt)^2/4)",
      tolerance="slope 2 +- 0.2: the fit spans a factor 8 in dt, so a first- or third-order error would give "
                "1 or 3; higher-order terms move a pure dt^2 slope by < 0.05 here. Also required: at every "
                "dt, max|E_n - E_0|/E_0 <= x/(1-x), x = (w_max dt)^2/4 with w_max from the lattice's "
                "dynamical matrix (the per-mode invariant summed over modes, exact for the linearised "
                "lattice; strains ~0.02 keep nonlinear corrections at the percent level of that bound); "
                "and no secular drift at the smallest dt: |mean residual over the last quarter - over the "
                "first quarter| <= 0.1 max|residual| (a drift comparable to the oscillation would exceed it).")
def energy_drift_order(backend: str):
    w = omega_max(_lattice_2d(DRIFT_DTS[0]))
    errs, bounds, drifts, series = [], [], [], {}
    for dt in DRIFT_DTS:
        scene = _lattice_2d(dt)
        sim, t, res, _ = _residual_history(scene, int(round(DRIFT_T / dt)))
        e0 = sim.engine.energy_at_start
        errs.append(float(np.abs(res).max() / e0))
        bounds.append(shadow_bound(w, dt))
        q = len(res) // 4
        drifts.append(float(abs(res[-q:].mean() - res[:q].mean()) / np.abs(res).max()))
    slope = loglog_slope(DRIFT_DTS, errs)
    ref = errs[-1] * (np.array(DRIFT_DTS) / DRIFT_DTS[-1]) ** 2
    series = {"max |E_n - E_0| / E_0": (list(DRIFT_DTS), errs),
              "shadow bound x/(1-x)": (list(DRIFT_DTS), bounds),
              "C dt^2": (list(DRIFT_DTS), ref.tolist())}
    out = check(slope, 2.0, abs=0.2, series=series, xlabel="dt", ylabel="max relative energy error", loglog=True,
                details={"dt": list(DRIFT_DTS), "max_rel_error": errs, "shadow_bound": bounds,
                         "w_max": w, "drift_over_amplitude_smallest_dt": drifts[-1]})
    checks = [(f"max|dE|/E0 at dt={dt}", e, f"<= {b:.4g} (shadow bound)", e <= b)
              for dt, e, b in zip(DRIFT_DTS, errs, bounds)]
    checks.append(("secular drift / amplitude at dt=0.0125", drifts[-1], "<= 0.1", drifts[-1] <= 0.1))
    return require(out, checks)


# ---------------------------------------------------------------------------- 3D bound
@case("energy_bound_3d",
      backends=WITH_LAMMPS,
      title="3D FCC lattice: energy fluctuation within the Verlet shadow bound, momentum at round-off",
      quantity="max |E_n - E_0| / E_0 over 600 steps of an undamped open 3x3x3 FCC block (108 particles, "
               "thermal velocities 0.03, dt = 0.05)",
      expected="<= x/(1-x), x = (w_max dt)^2 / 4",
      source="velocity Verlet's exact per-mode invariant p^2 + w^2 q^2 (1 - (w dt)^2/4) (linear "
             "stability analysis of the Stoermer-Verlet map), summed over the normal modes of the lattice; "
             "w_max from the eigenvalues of its dynamical matrix",
      tolerance="the bound itself: it is rigorous for the linearised lattice and the strains here are ~0.03, "
                "so nonlinear corrections are a few percent of it; a first-order integrator or a force "
                "inconsistent with the potential gives an O(w dt) or O(1) error, far above it. The measured "
                "to bound ratio is typically 0.3-0.6 because the energy is spread over all modes.")
def energy_bound_3d(backend: str):
    dt = 0.05
    scene = fcc_lattice(3, 3, 3, random_velocity=0.03, seed=4, params=Params(dt=dt))
    w = omega_max(scene)
    sim, t, res, _ = _residual_history(scene, 600)
    rel = float(np.abs(res).max() / sim.engine.energy_at_start)
    bound = shadow_bound(w, dt)
    return check_at_most(rel, bound, series={"(E_n - E_0) / E_0": (t.tolist(), (res / sim.engine.energy_at_start).tolist())},
                         xlabel="time", ylabel="relative energy residual",
                         details={"w_max": w, "dt": dt, "particles": scene.n, "bonds": len(scene.bonds)})


# ---------------------------------------------------------------------------- stability
@case("stability_bound",
      backends=WITH_LAMMPS,
      title="Time-step stability: Verlet is stable below 2/w_max and unstable above; stable_dt is a true bound",
      quantity="max relative energy error over 1500 steps at dt = 0.95 * 2/w_max (periodic 12x12 triangular "
               "lattice, thermal velocities 0.002, w_max from its dynamical matrix); growth at 1.05 * 2/w_max; "
               "stable_dt(scene) * w_max / 2 for the lattice and for 20 hypothesis-drawn polydisperse scenes with "
               "bonds, overlapping contacts (up to 30 %) and walls",
      expected="bounded by the shadow bound x/(1-x) at 0.95; exponential growth at 1.05; stable_dt <= 2/w_max",
      source="the Verlet map of a mode of frequency w has eigenvalues of modulus 1 iff w dt <= 2, and a "
             "growing eigenvalue |lambda| = (w dt)^2/2 - 1 + sqrt(((w dt)^2/2 - 1)^2 - 1) above; "
             "geometry.stability.stable_dt claims a Gershgorin (Rayleigh quotient) bound on w_max",
      tolerance="stable side: max|dE|/E0 <= x/(1-x) with x = (0.95)^2 (the per-mode invariant, "
                "rigorous for the linear lattice; the velocities are small, 0.002, because so close to the "
                "limit the top mode's amplitude is inflated by 1/sqrt(1-x) ~ 3 and at strains ~0.02 the "
                "bonds' geometric stiffness pushes w dt past 2: a nonlinear, physical instability); unstable side: the energy must grow by > 1e6 (or blow up) "
                "within 600 steps, the predicted growth |lambda|^(2*600) is ~1e94 from round-off-level seeds "
                "of the top mode, so anything bounded means the step is not Verlet; stable_dt * w_max / 2 <= 1 "
                "exactly (it is claimed as a proven bound; w_max of the random scenes from the stiffness "
                "matrix of their bonds, touching pairs and walls as axial springs).")
def stability_bound(backend: str):
    from lattice_solid.errors import BlowUpError

    base = _lattice_2d(0.05)
    w = omega_max(base)
    dt_lim = 2.0 / w
    # stable side
    dt = 0.95 * dt_lim
    scene = triangular_lattice(12, 12, periodic=(True, True), random_velocity=0.002, seed=3,
                               params=Params(dt=dt, check_stability=False, alpha=0.6))
    sim, t, res, _ = _residual_history(scene, 1500, every=5)
    rel_stable = float(np.abs(res).max() / sim.engine.energy_at_start)
    x = (w * dt) ** 2 / 4
    bound = x / (1 - x)
    # unstable side
    dt_u = 1.05 * dt_lim
    scene_u = triangular_lattice(12, 12, periodic=(True, True), random_velocity=0.002, seed=3,
                                 params=Params(dt=dt_u, check_stability=False, alpha=0.6))
    sim_u = simulation(scene_u)
    e0 = sim_u.engine.energy_at_start
    blew = False
    try:
        sim_u.run(600)
    except BlowUpError:
        blew = True
    growth = math.inf if blew else abs(sim_u.energy()["total"]) / e0
    ratio = stable_dt(base) * w / 2.0
    worst_random = _stable_dt_over_random_scenes()
    out = check_at_most(rel_stable, bound, series={"(E_n - E_0)/E_0 at 0.95 * 2/w_max": (t.tolist(), (res / sim.engine.energy_at_start).tolist())},
                        xlabel="time", ylabel="relative energy residual",
                        details={"w_max": w, "2/w_max": dt_lim, "stable_dt": stable_dt(base),
                                 "growth_at_1.05": growth if math.isfinite(growth) else "blow-up"})
    return require(out, [("energy growth at dt = 1.05 * 2/w_max", growth if math.isfinite(growth) else "blow-up",
                          "> 1e6 or BlowUpError", blew or growth > 1e6),
                         ("stable_dt * w_max / 2 (lattice)", ratio, "<= 1", ratio <= 1.0),
                         ("max stable_dt * w_max / 2 over 20 random scenes (bonds, contacts, walls)", worst_random,
                          "<= 1", worst_random <= 1.0)])


def _stiffness_w_max(scene) -> float:
    """w_max of the scene's springs as they act now: intact bonds (k_bond), touching unbonded pairs
    (k_contact) and walls (k_contact, on the diagonal), all as axial linear springs."""
    from lattice_solid.geometry.pairs import brute_force_pairs
    from lattice_solid.geometry.space import Space

    n, d = scene.position.shape
    sp = Space.of(scene)
    K = np.zeros((n * d, n * d))

    def spring(i, j, k, dx):
        u = dx / np.linalg.norm(dx)
        blk = k * np.outer(u, u)
        si, sj = slice(i * d, i * d + d), slice(j * d, j * d + d)
        K[si, si] += blk
        K[sj, sj] += blk
        K[si, sj] -= blk
        K[sj, si] -= blk

    bonded = set(map(tuple, scene.bonds.tolist()))
    for i, j in bonded:
        spring(i, j, scene.params.k_bond, sp.displacement(scene.position[i], scene.position[j]))
    ci, cj, _ = brute_force_pairs(scene.position, scene.radius, 0.0, sp)
    for i, j in zip(ci.tolist(), cj.tolist()):
        if (i, j) not in bonded:
            spring(i, j, scene.params.k_contact, sp.displacement(scene.position[i], scene.position[j]))
    for w in scene.walls:
        for i in np.flatnonzero((scene.position - w.point) @ w.normal < scene.radius):
            K[i * d:i * d + d, i * d:i * d + d] += scene.params.k_contact * np.outer(w.normal, w.normal)
    minv = 1.0 / np.sqrt(np.repeat(scene.mass, d))
    return float(math.sqrt(max(np.linalg.eigvalsh(K * np.outer(minv, minv)).max(), 0.0)))


def _stable_dt_over_random_scenes() -> float:
    """max of stable_dt * w_max / 2 over hypothesis-drawn polydisperse scenes with bonds, overlaps and walls."""
    from hypothesis import given, strategies as st

    from .conservation import _draw_scene, _scene_strategy
    from ._common import hypothesis_settings

    worst = [0.0]

    @hypothesis_settings(20)
    @given(_scene_strategy(), st.booleans(), st.floats(0.2, 5.0), st.floats(0.2, 5.0))
    def prop(d, walls, kb, kc):
        scene = _draw_scene(d, walls=walls)
        scene.params.k_bond, scene.params.k_contact = kb, kc
        r = stable_dt(scene) * _stiffness_w_max(scene) / 2.0
        worst[0] = max(worst[0], r)
        assert r <= 1.0, f"stable_dt exceeds 2/w_max by {r:.4g}"

    try:
        prop()
    except AssertionError:
        pass  # the worst ratio (> 1) is reported by the caller's sub-check
    return worst[0]


# ---------------------------------------------------------------------------- ledger closure
LEDGER = ("dissipated", "released", "plate_work", "gravity_work")


def _ledger_scene(dt):
    p = Params(break_strain=0.015, dt=dt, damping=0.02, gravity=[0.0, -0.002], restitution=0.7)
    s = triangular_lattice(14, 12, params=p, plate_rows=1, random_velocity=0.01, seed=5)
    bottom, top = s.plates
    top.value = np.array([0.002, 0.006])                     # shear and pull: velocity drive
    bottom.drive, bottom.value = ["force", "velocity"], np.array([0.01, 0.0])  # pushed along x by a force
    xmin = s.position[:, 0].min()
    s.walls = [Wall(np.array([xmin - 0.5 + 0.03, 0.0]), np.array([1.0, 0.0]))]  # pressed into the left side
    return s.validate()


@case("energy_balance_closes",
      only=NO_LAMMPS_LEDGER,
      title="Energy ledger closes with damping, dashpots, gravity, plates (velocity and force driven), a wall and fracture",
      quantity="max |residual| / max(kinetic + potential) over T = 120 (14x12 lattice, dt = 0.05), with "
               "dissipated, released, plate_work and gravity_work all non-trivial",
      expected="<= x/(1-x), x = (w_max dt)^2/4 (the undamped elastic bound), and O(dt^2)",
      source="engine.py books dissipative, external and plate work with the same trapezoid as the kicks, so "
             "the kinetic-energy ledger is exact and the residual is the conservative integration error "
             "alone, bounded like the undamped case (energy_drift_order); bonds book U_n minus their "
             "first-half-kick work when they break (bonds.py), contacts switch on with zero force",
      tolerance="headline bound: the shadow bound of the intact lattice applied to the mechanical energy "
                "actually present, the size of the undamped residual; the measured ratio is ~0.05-0.2. "
                "Also required: the residual shrinks like dt^2: ratio max|res|(dt=0.1)/max|res|(dt=0.05) in "
                "[2.5, 6.5] (4 expected; the two runs fracture differently so the prefactor is a different "
                "sample; first order would give ~2); every ledger term >= 10 max|residual| and bonds broke, "
                "contacts and the wall were active.")
def energy_balance_closes(backend: str):
    T = 120.0
    out_runs = {}
    for dt in (0.1, 0.05):
        scene = _ledger_scene(dt)
        sim = simulation(scene)
        t, res, emech, wall, contacts = [], [], [], [], []

        def obs(s):
            en = s.energy()
            t.append(s.engine.time)
            res.append(en["residual"])
            emech.append(en["kinetic"] + en["potential"])
            wall.append(en["wall"])
            contacts.append(s.engine.contact_count())

        record(sim, int(round(T / dt)), obs, every=1)
        out_runs[dt] = dict(sim=sim, t=np.array(t), res=np.array(res), emech=np.array(emech),
                            wall=max(wall), contacts=max(contacts), en=sim.energy(),
                            broken=int((~sim.engine.bonds_alive()).sum()))
    r = out_runs[0.05]
    w = omega_max(_ledger_scene(0.05))
    bound = shadow_bound(w, 0.05)
    resmax = float(np.abs(r["res"]).max())
    measured = resmax / float(r["emech"].max())
    order_ratio = float(np.abs(out_runs[0.1]["res"]).max()) / resmax
    en = r["en"]
    details = {k: en[k] for k in ("kinetic", "potential") + LEDGER}
    details.update(max_residual=resmax, bonds_broken=r["broken"], max_contacts=r["contacts"],
                   max_wall_energy=r["wall"], order_ratio=order_ratio, w_max=w)
    out = check_at_most(measured, bound, details=details, xlabel="time", ylabel="energy",
                        series={"residual (dt=0.05)": (r["t"].tolist(), r["res"].tolist()),
                                "residual (dt=0.1) / 4 (collapses on dt=0.05 if O(dt^2))":
                                    (out_runs[0.1]["t"].tolist(), (out_runs[0.1]["res"] / 4).tolist())})
    checks = [("max|res|(0.1) / max|res|(0.05)", order_ratio, "in [2.5, 6.5]", within(order_ratio, 2.5, 6.5))]
    for k in LEDGER:
        checks.append((f"|{k}| / max|residual|", abs(en[k]) / resmax, ">= 10", abs(en[k]) >= 10 * resmax))
    checks += [("bonds broken", r["broken"], ">= 1", r["broken"] >= 1),
               ("max unbonded contacts", r["contacts"], ">= 1", r["contacts"] >= 1),
               ("max wall energy", r["wall"], "> 0", r["wall"] > 0)]
    return require(out, checks)


# ---------------------------------------------------------------------------- plate and gravity work
@case("plate_work_integral",
      only=NO_LAMMPS_LEDGER,
      title="plate_work is the work of the drives, gravity_work is m g . displacement",
      quantity="|plate_work - W_drive| / |plate_work| after 600 steps (dt = 0.05) of a damped 10x8 lattice under "
               "gravity, top plate velocity-driven (0.003, 0.004), bottom plate force-driven along x (0.02) and "
               "held along y; W_drive computed independently from the recorded plate forces and positions",
      expected="0 (to round-off)",
      source="a velocity-driven axis is held by a constraint force equal and opposite to the model's force F_p "
             "on the plate, whose work per step is -(dt/2)(F_p,n + F_p,n+1) . V (the trapezoid of the two "
             "half kicks); a force-driven axis receives the applied force f, whose work is f (x_N - x_0) plus "
             "the trapezoid-vs-midpoint term (dt^2/8) f (A_N - A_0), A = (F_p + f)/M (the telescoped half kicks); "
             "likewise gravity_work = sum m g.(x_N - x_0) + (dt^2/8) sum m g.(a_N - a_0) over free particles "
             "and force-driven plate axes",
      tolerance="1e-10 relative: both sides are sums of the same ~1e3 terms in different orders (rounding ~1e-14); "
                "an unbooked drive, a missing plate or a sign error is O(1), and booking the model's force "
                "instead of the constraint's flips the sign. Also required for gravity_work, same tolerance; "
                "both works non-trivial.")
def plate_work_integral(backend: str):
    dt, steps = 0.05, 600
    p = Params(dt=dt, damping=0.02, gravity=[0.0, -0.003])
    s = triangular_lattice(10, 8, params=p, plate_rows=1, random_velocity=0.005, seed=8)
    bottom, top = s.plates
    top.value = np.array([0.003, 0.004])
    bottom.drive, bottom.value = ["force", "velocity"], np.array([0.02, 0.0])
    s.validate()
    sim = simulation(s)
    e = sim.engine
    g = np.array(p.gravity)
    rec = {"Ft": [], "Fb": [], "xb": [], "x": [], "F": []}

    def obs(sm):
        f = e.plate_forces()
        rec["Ft"].append(f["top"].copy())
        rec["Fb"].append(f["bottom"].copy())
        rec["xb"].append(e.x[bottom.particles[0]].copy())
        rec["x"].append(e.x.copy())
        rec["F"].append(e.F.copy())

    record(sim, steps, obs)
    Ft = np.array(rec["Ft"])
    Vt = top.value
    w_top = -float(np.sum(0.5 * dt * (Ft[:-1] + Ft[1:]) @ Vt))
    Mb = float(s.mass[bottom.particles].sum())
    f = bottom.value[0]
    A0 = (rec["Fb"][0][0] + f) / Mb
    AN = (rec["Fb"][-1][0] + f) / Mb
    w_bottom = f * float(rec["xb"][-1][0] - rec["xb"][0][0]) + dt**2 / 8 * f * (AN - A0)
    w_drive = w_top + w_bottom
    en = sim.energy()
    out = check(en["plate_work"], w_drive, rel=1e-10)
    out.expected = w_drive
    # gravity work: m g . displacement plus the telescoped trapezoid term
    free = ~np.isin(np.arange(s.n), np.concatenate([bottom.particles, top.particles]))
    dx = rec["x"][-1] - rec["x"][0]  # open box: no wrapping
    wg = float(np.sum(s.mass[:, None] * dx * g))
    a0, aN = rec["F"][0] / s.mass[:, None], rec["F"][-1] / s.mass[:, None]
    corr = dt**2 / 8 * float(np.sum(s.mass[free, None] * (aN[free] - a0[free]) * g))
    corr += dt**2 / 8 * Mb * g[0] * (AN - A0)  # bottom plate x axis is force-driven (g_x = 0 here)
    wg_exp = wg + corr
    gerr = abs(en["gravity_work"] - wg_exp) / abs(wg_exp)
    out.details.update(plate_work=en["plate_work"], w_top=w_top, w_bottom=w_bottom, gravity_work=en["gravity_work"],
                       m_g_dx=wg, trapezoid_correction=corr, residual=en["residual"])
    t = np.arange(len(Ft)) * dt
    out.series = {"top plate force x": (t.tolist(), Ft[:, 0].tolist()), "top plate force y": (t.tolist(), Ft[:, 1].tolist())}
    out.xlabel, out.ylabel = "time", "force of the lattice on the top plate"
    return require(out, [("|gravity_work - (m g.dx + trapezoid term)| / |.|", gerr, "<= 1e-10", gerr <= 1e-10),
                         ("|w_top|, |w_bottom|", (abs(w_top), abs(w_bottom)), "> 1e-4 each", min(abs(w_top), abs(w_bottom)) > 1e-4),
                         ("|gravity_work|", abs(en["gravity_work"]), "> 1e-4", abs(en["gravity_work"]) > 1e-4)])
