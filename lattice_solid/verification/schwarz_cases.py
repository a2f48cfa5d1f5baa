"""Verification of the overlapping-subdomain (restricted additive Schwarz) friction solve of
reference/friction_schwarz.py: it converges to the global solution, and its outer iteration count
against the overlap width and the number of blocks, on the contact networks of a sheared gouge
layer.  ``sheared_layer_problems`` captures those networks (also used by the tests).
"""
from __future__ import annotations

import numpy as np

from lattice_solid import Params

from .cases._common import case, require, simulation
from .registry import check_at_most


def sheared_layer_scene(n=120, width=8.0, seed=5, settle_steps=1500, **params):
    """The sheared gouge layer of friction_cases._sheared_layer with the implicit law: the bottom
    plate fixed, the top one sliding at 0.01 and pressed down by 0.1."""
    from lattice_solid import granular_assembly

    scene = granular_assembly(n, width=width, seed=seed, settle_steps=settle_steps)
    scene.params = Params(friction="implicit", mu_static=0.5, mu_dynamic=0.4, dt=0.1, restitution=0.5, **params)
    scene.plates[1].drive = ["velocity", "force"]
    scene.plates[1].value = np.array([0.01, -0.1])
    return scene.validate()


def sheared_layer_problems(steps=150, count=3, **scene_args):
    """The friction problems of ``count`` consecutive steps after ``steps`` steps of shear: dicts
    with W, u_free, bound (the first hysteresis pass's mu_stick N), N, mu_stick, mu_dynamic,
    f0 (the warm start: the previous step's forces), centres (``contact_centres``), lower (the
    box corner the block grid is anchored at)."""
    from lattice_solid.reference import friction
    from lattice_solid.reference.friction_schwarz import contact_centres

    sim = simulation(sheared_layer_scene(**scene_args))
    sim.run(steps)
    captured, solve = [], friction.solve_coulomb

    def capture(W, u_free, N, mu_stick, mu_dynamic, f0=None, *args, **kwargs):
        captured.append({"W": W.copy(), "u_free": u_free.copy(), "N": N.copy(), "mu_stick": mu_stick.copy(),
                         "mu_dynamic": mu_dynamic, "bound": mu_stick * N,
                         "f0": np.zeros_like(u_free) if f0 is None else np.array(f0)})
        return solve(W, u_free, N, mu_stick, mu_dynamic, f0, *args, **kwargs)

    problems = []
    friction.solve_coulomb = capture  # the engine's friction term looks it up at each call
    try:
        for _ in range(count):
            sim.run(1)
            e, last = sim.engine, sim.engine.friction.last
            problems.append(dict(captured[-1], centres=contact_centres(e.x, last["a"], last["b"], e.space),
                                 lower=e.space.lower.copy()))
    finally:
        friction.solve_coulomb = solve
    return problems


def end_slip(W, u_free, f):
    """u = W f + u_free (C, k): the end-of-step slip velocities, the same for every minimiser."""
    return (W @ f.ravel()).reshape(f.shape) + u_free


WIDTHS = (0, 1, 2, 4)
BLOCK_EDGES = (3.0, 4.0, 8.0)
STEP = 290  # a step whose network is statically indeterminate and where the undamped iteration stalls


@case("friction_schwarz_overlap",
      title="Overlapping-subdomain friction solve: converges to the global solution; outer iterations against "
            "overlap width and number of blocks",
      quantity=f"outer iterations of restricted additive Schwarz (reference/friction_schwarz.py, damping 1e-3) to "
               f"the natural residual 1e-10 max(bound), warm-started from the previous step's forces, on the "
               f"contact network (~190 contacts) of a sheared 120-particle gouge layer at step {STEP}, for overlap "
               f"widths 0, 1, 2, 4 contact layers and blocks of edge 3, 4, 8 r0 (15, 8, 2 blocks); "
               f"max |u - u_global| / max |u_free| (u = W f + u_free, the end-of-step slip) against the global "
               f"solve_bounded; also reported: the undamped iteration, and the time share of the local solves",
      expected="converged for every width >= 1 to the global solution; iterations do not increase with the width; "
               "width 0 (block Jacobi) and the undamped iteration are reported, not required to converge",
      source="restricted additive Schwarz (Cai and Sarkis 1999) on the convex problem of reference/friction.py, as "
             "in the founding paper's parallel friction solve (overlapping sub-systems updated between "
             "iterations); the iteration stops only where the global natural residual is below tolerance",
      tolerance="1e-8 on u relative to max |u_free|: the solve stops at a natural residual of 1e-10 max(bound); "
                "f is compared through u because this network is statically indeterminate (W singular, rank 183 "
                "of 192): the Schwarz f keeps the warm start's self-equilibrated component (W z = 0, it moves "
                "nothing) and differs from the global solve's (chosen by its 1e-12 compliance) by ~0.09 max(bound)",
      backends=("reference",),
      only="it runs the reference's Schwarz solver on a recorded contact system directly; the native core's subdomain solve is held to the global solution in tests/test_native_implicit.py")
def friction_schwarz_overlap(backend):
    from lattice_solid.reference.friction_schwarz import partition_contacts, solve_schwarz
    from lattice_solid.reference.friction_solve import natural_residual, solve_bounded

    p = sheared_layer_problems(steps=STEP - 1, count=1)[0]
    W, u_free, bound, f0 = p["W"], p["u_free"], p["bound"], p["f0"]
    f_global, global_iterations, global_ok = solve_bounded(W, u_free, bound, f0)
    u_global = end_slip(W, u_free, f_global)
    u_scale = float(np.abs(u_free).max())
    f_cold = solve_bounded(W, u_free, bound)[0]  # the global solve from a cold start: another f, the same u
    indeterminacy = {"df_cold_vs_warm": float(np.abs(f_cold - f_global).max() / bound.max()),
                     "du_cold_vs_warm": float(np.abs(end_slip(W, u_free, f_cold) - u_global).max() / u_scale)}
    rows, series, checks, worst = [], {}, [], 0.0
    times = {"local": 0.0, "exchange": 0.0}

    def run(blocks, width, damping, stats, max_outer=300):
        f, outer, inner, ok = solve_schwarz(W, u_free, bound, blocks, width, f0=f0, stats=stats, damping=damping,
                                            max_outer=max_outer)
        du = float(np.abs(end_slip(W, u_free, f) - u_global).max()) / u_scale
        return {"blocks": len(blocks), "width": width, "damping": damping, "outer": outer, "inner": inner,
                "converged": ok, "residual": natural_residual(W, u_free, bound, f) / float(bound.max()), "du": du,
                "df": float(np.abs(f - f_global).max() / bound.max())}

    for edge in BLOCK_EDGES:
        blocks = partition_contacts(p["centres"], edge, p["lower"])
        label = f"{len(blocks)} blocks (edge {edge:g} r0)"
        its = []
        for width in WIDTHS:
            r = run(blocks, width, 1e-3, times, 60 if width == 0 else 300)
            rows.append(dict(r, block_edge=edge))
            its.append(r["outer"] if r["converged"] else None)
            if width >= 1:
                worst = max(worst, r["du"])
                checks.append((f"{label}, width {width}: converged", r["converged"], "True", r["converged"]))
        shown = [(w, n) for w, n in zip(WIDTHS, its) if n is not None]
        series[label] = (np.array([w for w, _ in shown], float), np.array([n for _, n in shown], float))
        ok_widths = all(n is not None for n in its[1:])
        increasing = ok_widths and any(b > a for a, b in zip(its[1:], its[2:]))
        checks.append((f"{label}: outer iterations at widths 1, 2, 4", its[1:], "non-increasing",
                       ok_widths and not increasing))
    undamped = [run(partition_contacts(p["centres"], BLOCK_EDGES[0], p["lower"]), w, 0.0, {}, 100) for w in WIDTHS[1:]]
    out = check_at_most(worst, 1e-8, series=series, xlabel="overlap width (contact layers)",
                        ylabel="outer Schwarz iterations")
    rank = int(np.linalg.matrix_rank(W.toarray()))
    out.details.update({"contacts": int(len(bound)), "rank_W": rank, "global_newton_iterations": int(global_iterations),
                        "global_cold_vs_warm": indeterminacy, "runs": rows, "undamped_runs": undamped,
                        "seconds_local_solves": times["local"], "seconds_exchange": times["exchange"],
                        "local_share": times["local"] / max(times["local"] + times["exchange"], 1e-300),
                        "width0_converged": {r["blocks"]: r["converged"] for r in rows if r["width"] == 0}})
    checks.append(("global solve converged", global_ok, "True", global_ok))
    return require(out, checks)
