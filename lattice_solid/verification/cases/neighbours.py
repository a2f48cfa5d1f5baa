"""The Verlet neighbour table at run time: complete at every step, rebuilt exactly when the
rigorous displacement criterion demands, and equal to the brute-force pair list at each build."""
from __future__ import annotations

import numpy as np

from lattice_solid import Box, Params, Scene, triangular_lattice
from lattice_solid.geometry.pairs import brute_force_pairs
from lattice_solid.reference.neighbours import rebuild_required
from lattice_solid.geometry.space import Space

from ..registry import NO_LAMMPS_TABLE
from ._common import case, hypothesis_settings, random_packing, record, require, run_property, simulation


def _margin(disp, radius, alpha):
    """Distance of the rebuild decision from its threshold (both clauses), in length units."""
    dist = np.sqrt(np.einsum("ij,ij->i", disp, disp))
    two = np.sort(dist)[-2:].sum()
    return min(abs(two - alpha * 2.0 * radius.min()), float(np.min(np.abs(dist - alpha * radius))))


def _gas(seed, dim, n, periodic, spread, alpha, speed, restitution):
    rng = np.random.default_rng(seed)
    rmin, rmax = 0.5 * (1 - spread), 0.5 * (1 + spread)
    L = max(2 * 2 * rmax * (1 + alpha) + 0.1, (n * (2 * rmax) ** dim / 0.5) ** (1 / dim))
    x, radius = random_packing(rng, n, dim, (rmin, rmax), L, periodic, 0.0)
    v = rng.normal(0.0, speed, x.shape)
    skin = alpha * 2 * radius.min()
    dt = min(0.05, 0.2 * skin / np.linalg.norm(v, axis=1).max())
    p = Params(dt=dt, alpha=alpha, restitution=restitution)
    box = Box(np.zeros(dim), np.full(dim, L), np.asarray(periodic, bool)) if any(periodic) else None
    return Scene(dim=dim, position=x, radius=radius, mass=(2 * radius) ** dim, velocity=v, params=p, box=box).validate()


@case("neighbour_table_validity",
      only=NO_LAMMPS_TABLE,
      title="Neighbour table: complete at every step, rebuilt exactly when the displacement criterion first "
            "demands it, equal to the brute-force list at every build",
      quantity="violations over 12 hypothesis-drawn runs of 80 steps (polydisperse 2D/3D gases, radius ratio "
               "up to 2, and breaking triangular lattices; periodic axes drawn; skin alpha 0.1..0.5): a touching "
               "pair (r < R_i + R_j, brute force) missing from the table, a rebuild the criterion did not demand "
               "or a demanded one not done, or a built table differing from brute_force_pairs(alpha)",
      expected="0 violations",
      source="neighbours.py: the table holds the pairs with r < (1 + alpha) r0_ij at its build; a pair's "
             "separation changes by at most |d_i| + |d_j| since, so it stays complete while d_(1) + d_(2) < "
             "alpha r0_min or every d_i < alpha R_i, and is rebuilt the first step both fail",
      tolerance="exact: 0 violations. The displacements since the last build are recomputed independently from "
                "the recorded positions (minimum image per step on periodic axes); they differ from the "
                "engine's accumulated dt v by ~1e-16, so a disagreement is accepted only as a tie, when the "
                "criterion is within 1e-12 of its threshold (counted in the details). Also required: >= 50 "
                "rebuilds in all, so the criterion was exercised.")
def neighbour_table_validity(backend: str):
    from hypothesis import given, strategies as st

    stats = {"violations": 0, "examples": 0, "steps": 0, "rebuilds": 0, "ties": 0, "contacts_checked": 0}

    def fail(msg):
        stats["violations"] += 1
        raise AssertionError(msg)

    @hypothesis_settings(12)
    @given(st.data())
    def prop(data):
        kind = data.draw(st.sampled_from(["gas2d", "gas3d", "lattice"]))
        seed = data.draw(st.integers(0, 2**31 - 1))
        alpha = data.draw(st.floats(0.1, 0.5))
        if kind == "lattice":
            per = (data.draw(st.booleans()), data.draw(st.booleans()))
            scene = triangular_lattice(8, 8, periodic=per, random_velocity=data.draw(st.floats(0.05, 0.2)), seed=seed,
                                       params=Params(alpha=alpha, break_strain=0.03, dt=0.05, restitution=0.7))
        else:
            dim = 2 if kind == "gas2d" else 3
            per = [data.draw(st.booleans()) for _ in range(dim)]
            scene = _gas(seed, dim, data.draw(st.integers(20, 50 if dim == 2 else 35)), per,
                         data.draw(st.floats(0.0, 1.0 / 3.0)), alpha, data.draw(st.floats(0.05, 0.5)),
                         data.draw(st.sampled_from([1.0, 0.6])))
        sim = simulation(scene)
        e = sim.engine
        space = Space.of(scene)
        R = scene.radius
        n = scene.n
        rec = {"x": [], "keys": [], "builds": []}

        def obs(s):
            rec["x"].append(e.x.copy())
            i, j = e.neighbour_pairs()
            rec["keys"].append(i * n + j)
            rec["builds"].append(e.neighbour_builds())

        record(sim, 80, obs)
        stats["examples"] += 1
        xs = rec["x"]
        built = [0] + [t for t in range(1, len(xs)) if rec["builds"][t] != rec["builds"][t - 1]]
        if built != e.neighbour_build_steps():
            fail(f"recorded build steps {built} != engine build_steps {e.neighbour_build_steps()}")
        disp = np.zeros_like(xs[0])
        for t in range(len(xs)):
            if t > 0:
                disp += space.displacement(xs[t - 1], xs[t])
                want = rebuild_required(disp, R, alpha)
                got = t in built
                if want != got:
                    if _margin(disp, R, alpha) <= 1e-12:
                        stats["ties"] += 1
                    else:
                        fail(f"step {t}: criterion says rebuild={want}, engine rebuilt={got}")
                if got:
                    disp = np.zeros_like(disp)
            if t in built:
                bi, bj, _ = brute_force_pairs(xs[t], R, alpha, space)
                if not np.array_equal(np.sort(bi * n + bj), np.sort(rec["keys"][t])):
                    fail(f"step {t}: the built table differs from brute_force_pairs")
            ci, cj, _ = brute_force_pairs(xs[t], R, 0.0, space)
            missing = ~np.isin(ci * n + cj, rec["keys"][t])
            stats["contacts_checked"] += len(ci)
            if missing.any():
                k = int(np.argmax(missing))
                fail(f"step {t}: touching pair ({ci[k]}, {cj[k]}) is not in the table")
        stats["steps"] += len(xs) - 1
        stats["rebuilds"] += len(built) - 1

    out = run_property(prop, stats, measured_key="violations", bound=0.0, expected_text="0 violations")
    if out.passed:
        out.details["steps_per_rebuild"] = stats["steps"] / max(stats["rebuilds"], 1)
        require(out, [("rebuilds (all examples)", stats["rebuilds"], ">= 50", stats["rebuilds"] >= 50),
                      ("touching pairs checked", stats["contacts_checked"], ">= 1000", stats["contacts_checked"] >= 1000)])
    return out
