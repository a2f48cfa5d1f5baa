"""Analytic few-body solutions: the bonded dimer, head-on impacts with the normal dashpot (pair
and wall), and free fall under gravity."""
from __future__ import annotations

import math

import numpy as np

from lattice_solid import Params, Scene, Wall

from ..registry import LAMMPS_BACKENDS, WITH_LAMMPS, check, check_at_most
from ._common import EPS, case, crossings, loglog_slope, record, require, simulation, within


# ============================================================================ dimer
def _dimer_period(dt, m=(1.0, 1.0), k=1.0, stretch=0.01, periods=20):
    mu = m[0] * m[1] / (m[0] + m[1])
    w = math.sqrt(k / mu)
    T = 2 * math.pi / w
    s = Scene(dim=2, position=[[0.0, 0.0], [1.0 + stretch, 0.0]], radius=[0.5, 0.5], mass=list(m), bonds=[[0, 1]],
              params=Params(k_bond=k, dt=dt))
    sim = simulation(s)
    t, y = [], []
    record(sim, int(periods * T / dt) + 2,
           lambda sm: (t.append(sm.engine.time), y.append(np.linalg.norm(sm.engine.x[1] - sm.engine.x[0]) - 1.0)))
    tc = crossings(t, y)
    measured = 2 * (tc[-1] - tc[0]) / (len(tc) - 1)
    t_verlet = math.pi * dt / math.asin(w * dt / 2)  # the exact period of the discrete Verlet map
    return measured, T, t_verlet, w


def _verlet_period_tol(w, dt):
    """(w dt)^2/24 (1 + (w dt)^2/8) + 5e-4 (w dt)^3: the Verlet period error 1 - x/asin(x), x = w dt/2, is
    (w dt)^2/24 + 17 (w dt)^4/5760 + ... <= the first term; the second bounds the linear interpolation of the
    zero crossings (local error ~0.016 w^2 dt^3 at each end of a 20-period span, doubled)."""
    wd = w * dt
    return wd**2 / 24 * (1 + wd**2 / 8) + 5e-4 * wd**3


DIMER_DTS = (0.2, 0.1, 0.05, 0.025)


@case("dimer_period",
      backends=WITH_LAMMPS,
      title="Bonded dimer: oscillation period 2 pi sqrt(mu / k) and Verlet's dt^2 period error",
      quantity="period of r - r0 from its zero crossings over 20 periods, two unit masses, k_b = 1, initial "
               "stretch 0.01, dt = 0.1; plus dt = 0.2 .. 0.025 and masses (1, 3)",
      expected="T = 2 pi sqrt(mu / k_b), mu = m1 m2 / (m1 + m2) (= 4.4429 for unit masses)",
      source="two masses on a linear spring: relative coordinate with reduced mass mu; velocity Verlet's "
             "discrete frequency is (2/dt) asin(w dt / 2) = w (1 + (w dt)^2/24 + ...), so the measured period is "
             "short by (w dt)^2/24",
      tolerance="relative: (w dt)^2/24 (1 + (w dt)^2/8) + 5e-4 (w dt)^3 = Verlet's period error (the bracket "
                "bounds its (w dt)^4 term) plus the zero-crossing interpolation error; 8.4e-4 at w dt = 0.14. "
                "Also required: at every dt the measured period equals the exact discrete Verlet period "
                "pi dt / asin(w dt/2) within the interpolation term alone, the error's log-log slope is 2 +- 0.05 "
                "(pure dt^2 law, higher terms shift it by < 0.01), and the unequal-mass dimer meets the same "
                "tolerance (it fails if the code used m instead of the reduced mass).")
def dimer_period(backend: str):
    measured, T, _, w = _dimer_period(0.1)
    out = check(measured, T, rel=_verlet_period_tol(w, 0.1))
    errs, checks = [], []
    for dt in DIMER_DTS:
        m_, T_, tv, w_ = _dimer_period(dt)
        errs.append(abs(m_ - T_) / T_)
        dev = abs(m_ / tv - 1)
        bound = 5e-4 * (w_ * dt) ** 3 + 1e-9
        checks.append((f"|T_meas / T_verlet - 1| at dt={dt}", dev, f"<= {bound:.3g}", dev <= bound))
    slope = loglog_slope(DIMER_DTS, errs)
    checks.append(("log-log slope of the period error", slope, "2 +- 0.05", within(slope, 1.95, 2.05)))
    m3, T3, _, w3 = _dimer_period(0.1, m=(1.0, 3.0))
    e3, tol3 = abs(m3 - T3) / T3, _verlet_period_tol(w3, 0.1)
    checks.append(("relative period error, masses (1, 3)", e3, f"<= {tol3:.3g}", e3 <= tol3))
    out.series = {"|T - T_exact| / T_exact": (list(DIMER_DTS), errs),
                  "(w dt)^2 / 24": (list(DIMER_DTS), [(math.sqrt(2) * dt) ** 2 / 24 for dt in DIMER_DTS])}
    out.xlabel, out.ylabel, out.loglog = "dt", "relative period error", True
    out.details.update(period_error_by_dt=dict(zip(map(str, DIMER_DTS), errs)), w=w, T_exact=T)
    return require(out, checks)


# ============================================================================ impacts
def _impact(e, dt, masses=(1.0, 1.0), v0=0.1, k=1.0, wall=False, tangential=0.0):
    """Head-on impact of two particles (or one particle on a wall): returns measured restitution,
    contact duration, the analytic duration, zeta, w0 and the final tangential velocity."""
    p = Params(k_contact=k, restitution=e, dt=dt)
    if wall:
        m = masses[0]
        s = Scene(dim=2, position=[[0.8, 0.0]], radius=[0.5], mass=[m], velocity=[[-v0, tangential]], params=p,
                  walls=[Wall(np.array([0.0, 0.0]), np.array([1.0, 0.0]))])
        meff = m
    else:
        m1, m2 = masses
        # centre-of-mass frame: approach speed v0
        s = Scene(dim=2, position=[[0.0, 0.0], [1.3, 0.0]], radius=[0.5, 0.5], mass=[m1, m2],
                  velocity=[[v0 * m2 / (m1 + m2), 0.0], [-v0 * m1 / (m1 + m2), 0.0]], params=p)
        meff = m1 * m2 / (m1 + m2)
    w0 = math.sqrt(k / meff)
    zeta = p.damping_ratio()
    tc = math.pi / (w0 * math.sqrt(1 - zeta**2))
    sim = simulation(s)
    t, gap, vrel = [], [], []

    def obs(sm):
        x, v = sm.engine.x, sm.engine.v
        t.append(sm.engine.time)
        if wall:
            gap.append(x[0, 0] - 0.5)
            vrel.append(v[0, 0])
        else:
            gap.append(x[1, 0] - x[0, 0] - 1.0)
            vrel.append(v[1, 0] - v[0, 0])

    record(sim, int((2 * 0.3 / v0 + 1.5 * tc) / dt), obs)
    cr = crossings(t, gap)
    e_meas = abs(vrel[-1]) / v0
    return dict(e=e_meas, duration=float(cr[1] - cr[0]) if len(cr) >= 2 else math.nan, tc=tc, zeta=zeta, w0=w0,
                vt=float(sim.engine.v[0, 1]), energy=sim.energy(), t=t, gap=gap)


def _e_tol(e, zeta, w0, dt):
    """Restitution error bound.  x = (w0 dt)^2/4.  (i) Entering/leaving the contact between steps changes
    Verlet's invariant p^2 + w0^2 delta^2 (1 - x) by a factor in [1 - x, 1] at each end, so
    e_meas / e in [sqrt(1 - x), 1/sqrt(1 - x)]; (ii) the dashpot force jumps by c v at contact start and
    end, and the step that straddles each jump misplaces an impulse <= c v dt / 2: (1 + e) zeta w0 dt in e;
    (iii) the dashpot acts on the half-step velocity, a lag of dt/2 that adds c dt/2 to the effective
    mass and changes zeta by zeta^2 w0 dt / 2: pi e zeta^2 w0 dt / (2 (1 - zeta^2)^1.5)."""
    x = (w0 * dt) ** 2 / 4
    return (e * (1 / math.sqrt(1 - x) - 1) + (1 + e) * zeta * w0 * dt
            + math.pi * e * zeta**2 * w0 * dt / (2 * (1 - zeta**2) ** 1.5))


def _tau_tol(zeta, w0, dt):
    """Contact-duration bound: the half-step dashpot lag shortens it by (zeta w0 dt / 2)(1 - zeta^2/(1-zeta^2)),
    doubled for the entry/exit impulse errors, plus twice Verlet's phase error (w0 dt)^2/24."""
    return zeta * w0 * dt + (w0 * dt) ** 2 / 12


IMPACT_DT = 0.02


def _ledger_check(r, label, ke0):
    """After the impact the energy residual (dashpot work booked) is the spring's integration error only:
    |residual| <= x/(1-x) KE0, x = (w0 dt)^2/4, the bound on Verlet's invariant change across entry and exit
    (exact for e = 1; with the dashpot the spring holds less energy, so it is a bound)."""
    x = (r["w0"] * IMPACT_DT) ** 2 / 4
    res = abs(r["energy"]["residual"])
    return (f"|energy residual| / KE0 ({label})", res / ke0, f"<= {x / (1 - x):.3g}", res <= x / (1 - x) * ke0)


def _books_dashpot(backend: str, e: float) -> bool:
    """Whether the ledger check applies: LAMMPS books no dashpot work (the ledger is NaN with e < 1)."""
    return e == 1.0 or backend not in LAMMPS_BACKENDS


@case("restitution_dashpot",
      backends=WITH_LAMMPS,
      title="Normal dashpot: coefficient of restitution and contact duration of a head-on impact",
      quantity="outgoing / incoming relative normal speed of two unit masses, restitution e = 0.5, "
               "dt = 0.02, approach speed 0.1; also e = 0.9, 1, unequal masses (1, 2), and contact durations",
      expected="e (the requested restitution); duration pi / (w0 sqrt(1 - zeta^2)), w0 = sqrt(k / m_eff)",
      source="linear spring-dashpot in the relative coordinate: m_eff delta'' + c delta' + k delta = 0 with "
             "c = 2 zeta sqrt(m_eff k); the contact ends when delta returns to 0 at t = pi / w_d with speed "
             "v0 exp(-zeta w0 pi / w_d), so e = exp(-zeta pi / sqrt(1 - zeta^2)) exactly (contacts.py)",
      tolerance="derived discretisation bound (the dashpot is explicit, so restitution converges at first "
                "order): e * (1/sqrt(1 - x) - 1) [entry/exit between steps, x = (w0 dt)^2/4] + (1 + e) zeta w0 dt "
                "[impulse of the dashpot jump misplaced within a step] + pi e zeta^2 w0 dt / (2 (1 - zeta^2)^1.5) "
                "[the half-step velocity lag]; duration: zeta w0 dt + (w0 dt)^2/12. For e = 1 the bound "
                "(w0 dt)^2/8 is Verlet's alone. Also required for every run: |energy residual| <= x/(1-x) KE0 "
                "(the dashpot's work is booked exactly, only the spring's integration error remains; on lammps, which books no "
                "dashpot work, for e = 1 only). Unequal masses test m_eff in c.")
def restitution_dashpot(backend: str):
    runs = {}
    checks = []
    for e, masses in ((0.5, (1.0, 1.0)), (0.9, (1.0, 1.0)), (1.0, (1.0, 1.0)), (0.5, (1.0, 2.0))):
        r = _impact(e, IMPACT_DT, masses=masses)
        runs[(e, masses)] = r
        tol = _e_tol(e, r["zeta"], r["w0"], IMPACT_DT)
        ttol = _tau_tol(r["zeta"], r["w0"], IMPACT_DT)
        terr = abs(r["duration"] / r["tc"] - 1)
        if (e, masses) != (0.5, (1.0, 1.0)):
            checks.append((f"|e_meas - e| (e={e}, masses={masses})", abs(r["e"] - e), f"<= {tol:.3g}", abs(r["e"] - e) <= tol))
        checks.append((f"relative duration error (e={e}, masses={masses})", terr, f"<= {ttol:.3g}", terr <= ttol))
    head = runs[(0.5, (1.0, 1.0))]
    out = check(head["e"], 0.5, abs=_e_tol(0.5, head["zeta"], head["w0"], IMPACT_DT))
    for (e, masses), r in runs.items():
        if _books_dashpot(backend, e):
            checks.append(_ledger_check(r, f"e={e}, masses={masses}", 0.5 * (masses[0] * masses[1] / sum(masses)) * 0.1**2))
    # convergence series for the plot (not asserted: the error depends on where the contact starts within a step)
    dts = [0.1, 0.05, 0.025, 0.0125]
    conv = [abs(_impact(0.5, dt)["e"] - 0.5) for dt in dts]
    bound = [_e_tol(0.5, head["zeta"], head["w0"], dt) for dt in dts]
    out.series = {"|e_meas - e| (e = 0.5)": (dts, conv), "derived bound": (dts, bound)}
    out.xlabel, out.ylabel, out.loglog = "dt", "restitution error", True
    out.details.update({f"e_meas(e={e}, m={m})": r["e"] for (e, m), r in runs.items()})
    out.details.update({f"duration(e={e}, m={m})": (r["duration"], r["tc"]) for (e, m), r in runs.items()})
    return require(out, checks)


@case("wall_restitution",
      backends=WITH_LAMMPS,
      title="Wall contact: restitution, duration pi sqrt(m/k), tangential velocity untouched",
      quantity="outgoing / incoming normal speed of a unit mass hitting a wall at 0.1 with e = 0.5, dt = 0.02; "
               "also e = 1 (and energy), an oblique impact's tangential velocity, and contact durations",
      expected="e; duration pi / (w0 sqrt(1 - zeta^2)) with w0 = sqrt(k / m); tangential velocity unchanged",
      source="walls.py: F = k (R - d) n - c (v.n) n, c = 2 zeta sqrt(m k): the particle-against-a-fixed-wall "
             "spring-dashpot (m_eff = m), same solution as the pair impact; a frictionless wall exerts no "
             "tangential force",
      tolerance="the same derived bounds as restitution_dashpot with w0 = sqrt(k/m) (the energy residual on "
                "lammps for e = 1 only); tangential velocity: exact (no tangential force at all), so 0 change is "
                "required up to 1e-15.")
def wall_restitution(backend: str):
    r = _impact(0.5, IMPACT_DT, wall=True, tangential=0.03)
    out = check(r["e"], 0.5, abs=_e_tol(0.5, r["zeta"], r["w0"], IMPACT_DT))
    checks = []
    for e in (0.5, 1.0):
        q = r if e == 0.5 else _impact(1.0, IMPACT_DT, wall=True, tangential=0.03)
        ttol = _tau_tol(q["zeta"], q["w0"], IMPACT_DT)
        terr = abs(q["duration"] / q["tc"] - 1)
        checks.append((f"relative duration error (e={e})", terr, f"<= {ttol:.3g}", terr <= ttol))
        checks.append((f"tangential velocity change (e={e})", abs(q["vt"] - 0.03), "<= 1e-15", abs(q["vt"] - 0.03) <= 1e-15))
        if e == 1.0:
            tol = _e_tol(1.0, 0.0, q["w0"], IMPACT_DT)
            checks.append(("|e_meas - 1| (e=1)", abs(q["e"] - 1), f"<= {tol:.3g}", abs(q["e"] - 1) <= tol))
        if _books_dashpot(backend, e):
            checks.append(_ledger_check(q, f"e={e}", 0.5 * 0.1**2))
    out.series = {"gap d - R (e = 0.5)": (r["t"], r["gap"])}
    out.xlabel, out.ylabel = "time", "distance to contact"
    out.details.update(duration=r["duration"], duration_expected=r["tc"])
    return require(out, checks)


# ============================================================================ gravity
@case("gravity_free_fall",
      backends=WITH_LAMMPS,
      title="Free fall: Verlet is exact for a constant force; gravity_work = m g . displacement",
      quantity="max over 400 steps (dt = 0.1) of |x_n - (x0 + v0 t + g t^2/2)| for one particle in 2D and 3D, "
               "and |gravity_work - m g.(x_n - x0)|, |energy residual|",
      expected="0 (to round-off)",
      source="velocity Verlet integrates x'' = g exactly: v_{n+1/2} = v_n + g dt/2, x_{n+1} = x_n + dt v_n + g dt^2/2; "
             "the ledger's trapezoid work (dt/4) m g.(v_n + 2 v_{n+1/2} + v_{n+1}) equals m g.(x_{n+1} - x_n) for "
             "a constant acceleration",
      tolerance="round-off of 400 accumulated additions: 4 n eps max|x| for positions, the same scaled by m|g| "
                "for the work and residual; a wrong half-kick (e.g. a first-order Euler step) is off by "
                "g dt t / 2 ~ 0.2 |g| here.")
def gravity_free_fall(backend: str):
    worst, checks, series = 0.0, [], {}
    steps, dt = 400, 0.1
    for dim in (2, 3):
        g = np.array([0.3, -1.0, 0.2][:dim]) * 0.01
        x0 = np.array([1.0, 2.0, -0.5][:dim])
        v0 = np.array([0.05, 0.1, -0.02][:dim])
        s = Scene(dim=dim, position=[x0], radius=[0.5], mass=[2.0], velocity=[v0], params=Params(dt=dt, gravity=list(g)))
        sim = simulation(s)
        errs, t = [], []

        def obs(sm):
            tt = sm.engine.time
            errs.append(float(np.abs(sm.engine.x[0] - (x0 + v0 * tt + 0.5 * g * tt**2)).max()))
            t.append(tt)

        record(sim, steps, obs)
        xmax = float(np.abs(sim.engine.x).max())
        bound = 4 * steps * EPS * xmax
        worst = max(worst, max(errs) / bound)
        en = sim.energy()
        wexp = 2.0 * float(g @ (sim.engine.x[0] - x0))
        wb = 4 * steps * EPS * 2.0 * float(np.abs(g).sum()) * xmax
        checks.append((f"|gravity_work - m g.dx| ({dim}D)", abs(en["gravity_work"] - wexp), f"<= {wb:.3g}",
                       abs(en["gravity_work"] - wexp) <= wb))
        checks.append((f"|energy residual| ({dim}D)", abs(en["residual"]), f"<= {wb:.3g}", abs(en["residual"]) <= wb))
        series[f"position error {dim}D"] = (t, errs)
    out = check_at_most(worst, 1.0, series=series, xlabel="time", ylabel="|x - x_exact|",
                        details={"note": "measured = max position error / (4 n eps max|x|)"})
    return require(out, checks)
