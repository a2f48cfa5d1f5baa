"""Bonds: the breaking rule (per-step, order independent, irreversible), first failure under uniaxial
tension, and the lattice's elastic response to the same loading."""
from __future__ import annotations

import math

import numpy as np

from lattice_solid import Callback, Params, Plate, Scene, triangular_lattice
from lattice_solid.geometry.space import Space

from ..registry import check, check_at_most, NO_LAMMPS_LEDGER, WITH_LAMMPS
from ._common import case, hypothesis_settings, record, require, run_property, simulation


# ============================================================================ breaking rule
def _history(scene, steps):
    sim = simulation(scene)
    xs, alive = [], []
    record(sim, steps, lambda s: (xs.append(s.engine.x.copy()), alive.append(s.engine.bonds_alive())))
    return sim, np.array(xs), np.array(alive)


def _separations(scene, xs):
    sp = Space.of(scene)
    b = scene.bonds
    return np.linalg.norm(sp.displacement(xs[:, b[:, 0]], xs[:, b[:, 1]]), axis=2)


def _first_false(alive):
    broken = ~alive
    first = np.where(broken.any(axis=0), broken.argmax(axis=0), -1)
    return first


@case("bond_breaking_rule",
      backends=WITH_LAMMPS,
      title="Bond breaking: a bond breaks at the first step its separation exceeds r_break, never reforms, "
            "and the broken set does not depend on particle order",
      quantity="violations over 20 hypothesis-drawn small lattices (3..5 x 3..5, open or x-periodic, random "
               "masses, velocities 0.05..0.3, break_strain 0.02..0.1 or an absolute r_break), 120 steps each, "
               "checked at every step, rerun with the particles permuted",
      expected="0 violations",
      source="bonds.py: a bond breaks for good the first step r > r_break_ij, decided from the positions after "
             "the drift and before forces, hence independent of particle or bond order",
      tolerance="exact (0 violations): the rule is a comparison of recorded separations with r_break. The "
                "permuted run sums forces in another order, so trajectories differ by round-off (~1e-14); a "
                "difference in the broken set is accepted only when, at the first step the two runs decide "
                "differently, the separation is within 1e-9 r_break of the threshold (a true tie), which the "
                "report counts. Also required: >= 10 examples broke bonds, >= 50 bonds broke in all.")
def bond_breaking_rule(backend: str):
    from hypothesis import given, strategies as st

    stats = {"violations": 0, "examples": 0, "examples_with_breaks": 0, "bonds_broken": 0, "ties": 0,
             "max_permuted_deviation": 0.0}

    def fail(msg):
        stats["violations"] += 1
        raise AssertionError(msg)

    @hypothesis_settings(20)
    @given(st.data())
    def prop(data):
        nx, ny = data.draw(st.integers(3, 5)), data.draw(st.integers(3, 5))
        periodic = (data.draw(st.booleans()), False)
        rv = data.draw(st.floats(0.05, 0.3))
        seed = data.draw(st.integers(0, 2**31 - 1))
        if data.draw(st.booleans()):
            params = Params(break_strain=data.draw(st.floats(0.02, 0.1)), dt=0.05)
        else:
            params = Params(r_break=1.0 + data.draw(st.floats(0.02, 0.1)), dt=0.05)
        scene = triangular_lattice(nx, ny, periodic=periodic, random_velocity=rv, seed=seed, params=params)
        rng = np.random.default_rng(seed)
        scene.mass = rng.uniform(0.7, 1.5, scene.n)
        scene.validate()
        sim, xs, alive = _history(scene, 120)
        r = _separations(scene, xs)
        rb = scene.bond_r_break()
        stats["examples"] += 1
        if np.any(alive[1:] & ~alive[:-1]):
            fail("a broken bond reformed")
        first = _first_false(alive)
        for b in range(len(rb)):
            s = first[b]
            if s == -1:
                if np.any(r[:, b] > rb[b]):
                    fail(f"bond {b} exceeded r_break at step {int(np.argmax(r[:, b] > rb[b]))} and did not break")
            else:
                if not r[s, b] > rb[b]:
                    fail(f"bond {b} broke at step {s} with r = {r[s, b]!r} <= r_break = {rb[b]!r}")
                if np.any(r[:s, b] > rb[b]):
                    fail(f"bond {b} exceeded r_break at step {int(np.argmax(r[:s, b] > rb[b]))} but broke only at {s}")
        if not np.array_equal(sim.engine.bonds_broken_at(), first):
            fail("the engine's bonds_broken_at disagrees with the recorded steps")
        nb = int((first >= 0).sum())
        stats["bonds_broken"] += nb
        stats["examples_with_breaks"] += int(nb > 0)
        # the same scene with the particles permuted
        perm = np.array(data.draw(st.permutations(list(range(scene.n)))))
        inv = np.empty_like(perm)
        inv[perm] = np.arange(len(perm))
        ps = Scene(dim=2, position=scene.position[perm], radius=scene.radius[perm], mass=scene.mass[perm],
                   velocity=scene.velocity[perm], bonds=inv[scene.bonds], params=params, box=scene.box).validate()
        _, pxs, palive = _history(ps, 120)
        pfirst = _first_false(palive)
        if not np.array_equal(pfirst, first):
            t0 = int(min(np.where(pfirst != first, np.where(pfirst < 0, 10**9, pfirst), 10**9).min(),
                         np.where(pfirst != first, np.where(first < 0, 10**9, first), 10**9).min()))
            pr = _separations(ps, pxs)
            differ = np.flatnonzero((pfirst == t0) != (first == t0))
            margin = min(np.abs(r[t0, differ] - rb[differ]).min(), np.abs(pr[t0, differ] - rb[differ]).min()) / rb[differ].max()
            if margin > 1e-9:
                fail(f"permuted run breaks differently at step {t0} (bonds {differ.tolist()}, margin {margin:.3g})")
            stats["ties"] += 1
            upto = t0
        else:
            upto = len(xs)
        dev = np.abs(Space.of(scene).displacement(xs[:upto], pxs[:upto][:, inv])).max()
        stats["max_permuted_deviation"] = max(stats["max_permuted_deviation"], float(dev))

    out = run_property(prop, stats, measured_key="violations", bound=0.0, expected_text="0 violations")
    if out.passed:
        require(out, [("examples with breaks", stats["examples_with_breaks"], ">= 10", stats["examples_with_breaks"] >= 10),
                      ("bonds broken (all examples)", stats["bonds_broken"], ">= 50", stats["bonds_broken"] >= 50),
                      ("max deviation of the permuted trajectory", stats["max_permuted_deviation"], "<= 1e-9",
                       stats["max_permuted_deviation"] <= 1e-9)])
    return out


# ============================================================================ uniaxial tension
NX, NY = 8, 10
SIN2 = 0.75  # sin^2(60 deg)


def failure_strain(bs: float) -> float:
    """Macroscopic strain eps_yy at which a bond at 60 deg reaches r0 (1 + bs) under uniaxial strain
    (x fixed): its length is r0 sqrt(cos^2 60 + (1 + eps)^2 sin^2 60)."""
    return math.sqrt(((1 + bs) ** 2 - (1 - SIN2)) / SIN2) - 1


def affine_plate_force(eps: float, nx: int = NX, k: float = 1.0) -> float:
    """y-force of the lattice on the top plate (one row) under uniform uniaxial strain eps: 2 nx bonds at
    60 deg, each of length l = sqrt(1/4 + 3/4 (1+eps)^2), tension k (l - 1), y-direction cosine
    (sqrt(3)/2)(1 + eps)/l, pulling the plate down."""
    l = math.sqrt(0.25 + 0.75 * (1 + eps) ** 2)
    return -2 * nx * k * (l - 1) * (math.sqrt(3) / 2) * (1 + eps) / l


def _tension(bs, steps_to_failure, affine=True, damping=0.0, dt=0.05, every_force=0):
    p = Params(break_strain=bs, dt=dt, damping=damping)
    s = triangular_lattice(NX, NY, periodic=(True, False), params=p, plate_rows=1)
    y = s.position[:, 1]
    yb, yt = y.min(), y.max()
    H = yt - yb
    ef = failure_strain(bs)
    V = ef * H / (steps_to_failure * dt)
    bottom, top = s.plates
    top.value = np.array([0.0, V])
    if affine:  # the exact quasi-static solution: uniform strain rate, every particle at v_y = V (y - yb) / H
        v = np.zeros_like(s.position)
        v[:, 1] = V * (y - yb) / H
        s.velocity = v
    s.validate()
    sim = simulation(s)
    e = sim.engine
    res = {"strain": [], "force": []}

    def strain():
        return (e.x[top.particles, 1].mean() - e.x[bottom.particles, 1].mean() - H) / H

    def obs(sm):
        if "first" not in res and not e.bonds_alive().all():
            res["first"] = e.step
            res["eps"] = strain()
            res["broken"] = np.flatnonzero(~e.bonds_alive())
        if every_force and e.step % every_force == 0 and e.bonds_alive().all():
            res["strain"].append(strain())
            res["force"].append(float(e.plate_forces()["top"][1]))

    chunk = max(1, int(0.05 * steps_to_failure))
    cb = Callback(obs, every=1)  # one observer across the chunks, so no step is recorded twice
    while "first" not in res and e.step < 1.3 * steps_to_failure:
        sim.run(chunk, observers=[cb])
    res.update(V=V, H=H, eps_f=ef, de=V * dt / H, scene=s)
    return res


@case("tension_first_failure",
      backends=WITH_LAMMPS,
      title="Uniaxial tension of a triangular lattice: macroscopic strain at first bond failure",
      quantity="plate strain (separation change / initial, H = 7.79) at the first bond failure, 8x10 lattice "
               "periodic along x, bottom row fixed, top row pulled at V, break_strain 0.01, started on the "
               "uniform-strain-rate solution; also break_strain 0.02, and a start from rest with damping",
      expected="eps_f = sqrt(((1 + bs)^2 - 1/4) / (3/4)) - 1 = 0.013311 for bs = 0.01 (4 bs / 3 to first order)",
      source="periodic x holds eps_xx = 0 (uniaxial strain, no Poisson contraction); under a uniform strain the "
             "bond at angle theta has length r0 sqrt(cos^2 theta + (1 + eps)^2 sin^2 theta) (stretch "
             "eps sin^2 theta to first order), the largest at theta = +-60 deg (horizontal bonds are unstretched); "
             "it breaks when that reaches r0 (1 + bs). A Bravais lattice under affine strain is in equilibrium "
             "(every particle's neighbours are inversion-symmetric), so with the initial velocities of the "
             "uniform strain rate the motion stays exactly affine: quasi-static with no waves",
      tolerance="affine runs: breaking is tested once per step, so the strain at the detecting step lies in "
                "[eps_f, eps_f + V dt / H] (V chosen so failure falls mid-step): |error| <= V dt/H = 1.3e-5 "
                "(1e-3 relative), with the sign required. Also required: the first bonds to break are all "
                "inclined (none horizontal); the failure strains of bs = 0.02 and 0.01 have the exact "
                "finite-strain ratio (1.99679) within the interval the two one-sided quantisation errors allow, "
                "[1.99479, 1.99879], which excludes the linear-theory ratio 2; from rest "
                "(damping 0.05, V/c_L = 6.5e-4) the first failure lies within V/c_L + gamma V H / (2 c_L^2) of "
                "eps_f: the strain fluctuation carried by the loading wave (c_L = sqrt(9/8) r0 sqrt(k/m), the "
                "longitudinal speed of the lattice) plus the static gradient the damping force imposes.")
def tension_first_failure(backend: str):
    r1 = _tension(0.01, 1000.37)
    r2 = _tension(0.02, 1000.37)
    checks = []
    for r, bs in ((r1, 0.01), (r2, 0.02)):
        if "first" not in r:
            raise AssertionError(f"no bond broke up to 1.3 x the expected failure time (bs = {bs})")
    out = check(r1["eps"], r1["eps_f"], abs=r1["de"])
    for r, bs in ((r1, 0.01), (r2, 0.02)):
        d = r["eps"] - r["eps_f"]
        checks.append((f"eps_first - eps_f (bs={bs})", d, f"in [0, {r['de']:.3g}]", 0.0 <= d <= r["de"]))
        b = r["scene"].bonds[r["broken"]]
        dy = np.abs(r["scene"].position[b[:, 1], 1] - r["scene"].position[b[:, 0], 1])
        checks.append((f"horizontal bonds among the first broken (bs={bs})", int((dy < 0.1).sum()), "0", (dy >= 0.1).all()))
    ratio = r2["eps"] / r1["eps"]
    lo = r2["eps_f"] / (r1["eps_f"] + r1["de"])   # each detection lies in [eps_f, eps_f + de]
    hi = (r2["eps_f"] + r2["de"]) / r1["eps_f"]
    checks.append(("eps_first(0.02) / eps_first(0.01)", ratio, f"in [{lo:.5f}, {hi:.5f}] (exact ratio "
                   f"{r2['eps_f'] / r1['eps_f']:.5f}; linear theory 2 is outside)", lo <= ratio <= hi))
    # dynamic loading from rest with damping
    gamma = 0.05
    rd = _tension(0.01, 3000.37, affine=False, damping=gamma)
    c = math.sqrt(9.0 / 8.0)
    dyn_tol = rd["V"] / c + gamma * rd["V"] * rd["H"] / (2 * c * c)
    dev = rd["eps"] - rd["eps_f"] if "first" in rd else math.inf
    checks.append(("from rest: |eps_first - eps_f|", abs(dev), f"<= {dyn_tol:.3g} (V/c_L + gamma V H/(2 c_L^2))",
                   abs(dev) <= dyn_tol))
    out.details.update(eps_first_bs001=r1["eps"], eps_first_bs002=r2["eps"], eps_f_bs001=r1["eps_f"],
                       eps_f_bs002=r2["eps_f"], linear_theory_bs001=4 * 0.01 / 3, first_broken_count=len(r1["broken"]),
                       from_rest_eps_first=rd.get("eps"), plate_velocity=r1["V"])
    bss = [0.005, 0.01, 0.02, 0.04]
    out.series = {"exact finite-strain eps_f": (bss, [failure_strain(b) for b in bss]),
                  "linear 4 bs / 3": (bss, [4 * b / 3 for b in bss]),
                  "measured": ([0.01, 0.02], [r1["eps"], r2["eps"]])}
    out.xlabel, out.ylabel = "break_strain", "macroscopic strain at first failure"
    return require(out, checks)


@case("triangular_uniaxial_modulus",
      backends=WITH_LAMMPS,
      title="Elastic response: plate force under uniaxial strain and the lattice modulus C11 = 3 sqrt(3) k / 4",
      quantity="max relative deviation of the top plate's force from the exact affine finite-strain force along "
               "the tension_first_failure loading (every 20 steps until the first break), and C11 from its slope",
      expected="F_y = -2 nx k (l - 1)(sqrt(3)/2)(1 + eps)/l, l = sqrt(1/4 + 3/4 (1 + eps)^2); "
               "sigma_yy / eps_yy -> C11 = lambda + 2 mu = 3 sqrt(3) k / 4 = 1.29904",
      source="nearest-neighbour springs on a triangular lattice: lambda = mu = sqrt(3) k / 4 in 2D (independent "
             "of the spacing; e.g. Ostoja-Starzewski, Appl. Mech. Rev. 55 (2002)); the plate row is held by the "
             "2 nx inclined bonds to the row below, exact for the affine state",
      tolerance="headline: 1e-9 relative, round-off only, because the affine state is an exact solution. "
                "Also required: sigma/eps at the smallest sampled strain (~2.7e-4) equals C11 within its "
                "finite-strain correction 0.375 eps (from expanding the exact force) plus 1e-6.")
def triangular_uniaxial_modulus(backend: str):
    r = _tension(0.01, 1000.37, every_force=20)
    strain = np.array(r["strain"][1:])
    force = np.array(r["force"][1:])
    expect = np.array([affine_plate_force(e) for e in strain])
    dev = float(np.max(np.abs(force - expect) / np.abs(expect)))
    out = check(dev, 0.0, abs=1e-9)
    out.expected = "0 (exact affine force)"
    c11 = 3 * math.sqrt(3) / 4
    sigma = -force / NX  # force per unit periodic length (Lx = nx r0)
    modulus = float(sigma[0] / strain[0])
    mtol = 0.375 * strain[0] * c11 * 1.1 + 1e-6
    out.details.update(C11_measured=modulus, C11_expected=c11, smallest_strain=float(strain[0]))
    out.series = {"sigma_yy measured": (strain.tolist(), sigma.tolist()),
                  "C11 eps (linear)": (strain.tolist(), (c11 * strain).tolist())}
    out.xlabel, out.ylabel = "strain eps_yy", "sigma_yy (force per length)"
    return require(out, [("sigma/eps at the smallest strain", modulus, f"{c11:.5f} +- {mtol:.2g}", abs(modulus - c11) <= mtol)])


@case("bond_release_exact",
      only=NO_LAMMPS_LEDGER,
      title="Released energy is booked exactly when bonds break, including bonds held by driven plates",
      quantity="|jump of the energy residual at the breaking step| / released energy: bonded dimers flying "
               "apart (dt = 0.1, break_strain 0.05) with both particles free, with one a velocity-driven plate and "
               "with one a force-driven plate; and the affine uniaxial tension of tension_first_failure, where all "
               "144 inclined bonds break in one step, 32 of them attached to the plates",
      expected="0 (<= 1e-9)",
      source="bonds.py books U_n - W on breaking, W the bond's work in the step's first half kick, which makes "
             "the broken bond's contribution to the residual vanish identically; in these scenes the bond is the "
             "only force (dimers) or every free particle is force-free (affine lattice), so the residual's jump at "
             "the break step is exactly the booking error",
      tolerance="1e-9 of the released energy: the identity holds to round-off (~1e-13). The first half kick of "
                "a plate particle is the plate's (velocity axes: none; force axes: (sum F + f)/M), not F/m; "
                "booking it as F/m errs by (dt^2/8) f_bond.(F/m - a_plate) per plate end, 1e-4..1e-3 of the "
                "released energy here. Also required: a break happened in every scene.")
def bond_release_exact(backend: str):
    dt = 0.1
    rows = {}

    def dimer(kind):
        p = Params(break_strain=0.05, dt=dt)
        plates = []
        if kind == "velocity plate":
            plates = [Plate("p", [1], ["velocity", "velocity"], [0.15, 0.0])]
        elif kind == "force plate":
            plates = [Plate("p", [1], ["force", "velocity"], [0.02, 0.0])]
        return Scene(dim=2, position=[[0.0, 0.0], [1.0, 0.0]], radius=[0.5, 0.5], mass=[1.0, 2.0],
                     velocity=[[-0.05, 0.0], [0.15, 0.0]], bonds=[[0, 1]], params=p, plates=plates).validate()

    def lattice():
        p = Params(break_strain=0.01, dt=dt)
        s = triangular_lattice(NX, NY, periodic=(True, False), params=p, plate_rows=1)
        y = s.position[:, 1]
        H = y.max() - y.min()
        V = failure_strain(0.01) * H / (300.37 * dt)
        s.plates[1].value = np.array([0.0, V])
        v = np.zeros_like(s.position)
        v[:, 1] = V * (y - y.min()) / H
        s.velocity = v
        return s.validate()

    for label, scene in (("free dimer", dimer("free")), ("dimer on a velocity-driven plate", dimer("velocity plate")),
                         ("dimer on a force-driven plate", dimer("force plate")), ("affine lattice", lattice())):
        sim = simulation(scene)
        res, broken = [], []
        record(sim, 330, lambda sm: (res.append(sm.energy()["residual"]), broken.append(int((~sm.engine.bonds_alive()).sum()))))
        res, broken = np.array(res), np.array(broken)
        if not broken.any():
            rows[label] = dict(jump=math.inf, broken=0)
            continue
        k = int(np.argmax(broken > 0))
        released = sim.energy()["released"]
        rows[label] = dict(jump=abs(res[k] - res[k - 1]) / released, broken=int(broken[k]), step=k, released=released)
    worst = max(r["jump"] for r in rows.values())
    out = check_at_most(worst, 1e-9, details={f"{lab}: {q}": v for lab, r in rows.items() for q, v in r.items()})
    out.expected = "0 (<= 1e-9)"
    checks = [(f"residual jump / released ({lab})", r["jump"], "<= 1e-9", r["jump"] <= 1e-9) for lab, r in rows.items()]
    return require(out, checks)
