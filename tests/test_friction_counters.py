"""The implicit solve's counters: per-solve iterations and final residuals in the run summary and
the observables, on both backends, and an unconverged solve as a warning naming step and residual."""
from pathlib import Path

import numpy as np
import pytest

from all_backends import backend_param
from lattice_solid import Callback, Simulation, load_scene
from lattice_solid.verification.stick_slip_cases import spring_block_scene

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def test_summary_counts_every_solve(backend):
    sim = Simulation(load_scene(EXAMPLES / "gouge2d_shear.toml"), backend=backend)
    before = sim.engine.friction_summary().iterations
    per_step = {}  # each step's solve, as the observables report it

    def log(sim):
        o = sim.observables()
        per_step[sim.step] = (o["friction_solve_iterations"], o["friction_residual"])

    summary = sim.run(60, observers=[Callback(log, every=1)])
    f, fr = summary.friction, sim.engine.friction_summary()
    its = np.array([per_step[k][0] for k in range(1, 61)])
    residuals = np.array([per_step[k][1] for k in range(1, 61)])
    assert f["solves"] == 60 and f["unconverged"] == 0
    # the summary is made of the 60 solves' counts: median, max, total (the cumulative counter)
    assert f["iterations_median"] == float(np.median(its)) and f["iterations_max"] == int(its.max())
    assert fr.iterations - before == its.sum()
    assert 1 <= its.min() and its.max() <= fr.max_iterations
    assert f["worst_residual"] == residuals.max() <= sim.scene.params.friction_tolerance
    assert any(line.startswith("friction solves") for line in summary.lines())
    obs = sim.observables()
    assert obs["friction_solve_iterations"] == fr.last_iterations >= 1
    assert 0.0 <= obs["friction_residual"] <= sim.scene.params.friction_tolerance


def test_solve_log_holds_every_solve_of_a_many_step_call(backend):
    """One engine call of many steps logs each step's solve, in step order, with the counters the
    summary totals and the same values as a run made one step a call; the log is taken once."""
    scene = load_scene(EXAMPLES / "gouge2d_shear.toml")
    one, many = Simulation(scene, backend=backend), Simulation(scene, backend=backend)
    first = many.engine.take_solve_log()
    assert first.step.tolist() == [0] and bool(first.converged[0])  # the evaluation at construction
    before = many.engine.friction_summary()
    many.engine.advance(40)
    log, after = many.engine.take_solve_log(), many.engine.friction_summary()
    assert log.step.tolist() == list(range(1, 41))
    assert int(log.iterations.sum()) == after.iterations - before.iterations
    assert int((~log.converged).sum()) == after.unconverged - before.unconverged == 0
    assert log.iterations[-1] == after.last_iterations and log.residual[-1] == after.last_residual
    assert len(many.engine.take_solve_log().step) == 0
    one.engine.take_solve_log()
    steps = []
    for _ in range(40):
        one.engine.advance(1)
        steps.append(one.engine.take_solve_log())
    assert [int(s.iterations[0]) for s in steps] == log.iterations.tolist()
    assert [float(s.residual[0]) for s in steps] == log.residual.tolist()


@pytest.mark.parametrize("backend", [backend_param("native")])  # (the reference's capped solve finishes by Gauss-Seidel in
def test_unconverged_solve_is_a_warning_with_step_and_residual(backend):  # Python: minutes; same message)
    scene = load_scene(EXAMPLES / "gouge2d_shear.toml")
    scene.params.friction_max_iterations = 1  # too few for any loaded solve
    sim = Simulation(scene, backend=backend)
    with pytest.warns(RuntimeWarning, match=r"did not converge at step \d+ .*final residual") as caught:
        summary = sim.run(20)
    assert summary.friction["unconverged"] >= 1
    named = [int(str(w.message).split("at step ")[1].split()[0]) for w in caught
             if "did not converge" in str(w.message)]
    assert len(named) == len(set(named)) == summary.friction["unconverged"] and set(named) <= set(range(1, 21))
    assert summary.friction["worst_residual"] > scene.params.friction_tolerance


def test_spring_law_has_no_solve_log():
    sim = Simulation(spring_block_scene(law="spring"), backend="reference")
    assert sim.run(5).friction is None


def test_circle_minimiser_is_the_best_point_on_the_circle():
    """The 3D turn's per-contact step: on |g| = b, below every sampled point of the circle, with
    u = A g + r parallel to g, and opposite to it (the slip condition) when the free minimiser
    -A^-1 r lies outside the circle, for random SPD blocks, loads and bounds."""
    import numpy as np

    from lattice_solid.reference.friction_solve import circle_minimiser
    rng = np.random.default_rng(4)
    angles = np.linspace(0.0, 2.0 * np.pi, 20001)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    for _ in range(200):
        L = rng.normal(size=(2, 2))
        A = L @ L.T + rng.uniform(1e-3, 1.0) * np.eye(2)
        r, b = rng.normal(size=2), rng.uniform(0.01, 2.0)
        g = circle_minimiser(A, r, b)
        assert abs(np.linalg.norm(g) - b) <= 1e-12 * b
        q = lambda x: 0.5 * np.einsum("ck,kl,cl->c", x, A, x) + x @ r  # noqa: E731
        assert q(g[None])[0] <= q(b * ring).min() + 1e-12 * (1.0 + abs(q(g[None])[0]))
        u = A @ g + r
        assert abs(u[0] * g[1] - u[1] * g[0]) <= 1e-9 * np.linalg.norm(u) * b  # parallel ...
        if np.linalg.norm(np.linalg.solve(A, r)) >= b:  # ... and opposite: it slides
            assert u @ g <= 1e-12 * np.linalg.norm(u) * b


@pytest.mark.parametrize("backend", [backend_param("native")])  # (3000 reference steps: minutes)
def test_a_converged_solve_reports_a_residual_within_its_tolerance(backend):
    """Over 3000 steps of the 2D gouge every solve converges and reports a final residual within
    the tolerance: the residual is judged against the last hysteresis pass's bounds, the problem
    the convergence test judged.  (Against the final states' bounds, mu_s N for a contact that came
    to rest at its mu_d N bound, a contact resting within the stick test's slip tolerance showed
    1.5e-10 of max bound at a tolerance of 1e-10.)"""
    scene = load_scene(EXAMPLES / "gouge2d_shear.toml")
    sim = Simulation(scene, backend=backend)
    sim.engine.take_solve_log()
    sim.engine.advance(3000)
    log = sim.engine.take_solve_log()
    assert log.converged.all() and len(log.step) == 3000
    assert log.residual.max() <= scene.params.friction_tolerance, float(log.residual.max())
