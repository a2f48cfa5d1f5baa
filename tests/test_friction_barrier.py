"""The implicit law's interior-point fallback (reference/friction_solve.py solve_barrier; native
friction_local.c barrier_solve): it solves the convex Coulomb problem to the tolerance on its own,
agrees with the projected Gauss-Seidel oracle, and rescues the projected Newton method on a 3D
gouge problem where it used to stall (tests/fixtures/gouge3d_contact_problem.npz: 197 contacts
of the block solve at step 397 of examples/gouge3d_shear.toml, proximal term included; the
Gauss-Seidel fallback that the barrier replaced ended there unconverged after 2171 iterations)."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from lattice_solid import Simulation, load_scene
from lattice_solid.reference.friction_solve import natural_residual, solve_barrier, solve_bounded, solve_pgs

HERE = Path(__file__).resolve().parent


def _gouge_problem():
    z = np.load(HERE / "fixtures" / "gouge3d_contact_problem.npz")
    W = sp.csr_matrix((z["data"], z["indices"], z["indptr"]), shape=tuple(z["shape"]))
    return W, z["u_free"], z["bound"], z["f0"], float(z["tol"])


def _random_problem(seed, C, k):
    """A random contact network: W = J M^-1 J^T of C contacts among C/2 particles (SPD with the
    compliance), u_free large enough that about half the contacts slide."""
    rng = np.random.default_rng(seed)
    n = max(C // 2, 2)
    J = sp.lil_matrix((C * k, n * (k + 1)))
    for c in range(C):
        a, b = rng.choice(n, 2, replace=False)
        T = np.linalg.qr(rng.normal(size=(k + 1, k)))[0]
        J[c * k:(c + 1) * k, a * (k + 1):(a + 1) * (k + 1)] = -T.T
        J[c * k:(c + 1) * k, b * (k + 1):(b + 1) * (k + 1)] = T.T
    J = J.tocsr()
    W = (J @ J.T + 1e-3 * sp.eye(C * k)).tocsr()
    return W, rng.normal(0.0, 1.0, (C, k)), rng.uniform(0.2, 1.0, C)


@pytest.mark.parametrize("k", [1, 2])
@pytest.mark.parametrize("seed", range(4))
def test_barrier_alone_meets_the_optimality_conditions(seed, k):
    W, u_free, bound = _random_problem(seed, 40, k)
    f, its, ok = solve_barrier(W, u_free, bound, tol=1e-10)
    assert ok and natural_residual(W, u_free, bound, f) <= 1e-10 * bound.max()
    assert np.all(np.linalg.norm(f, axis=1) <= bound * (1 + 1e-12))
    g, _ = solve_pgs(W, u_free, bound, sweeps=20000, tol=1e-14)
    u_f, u_g = ((W @ x.ravel()).reshape(x.shape) + u_free for x in (f, g))  # u is unique
    np.testing.assert_allclose(u_f, u_g, atol=1e-7 * np.abs(u_free).max())
    sliding = np.linalg.norm(u_g, axis=1) > 1e-6
    assert 0 < sliding.sum() < len(bound)  # the case has both stuck and sliding contacts


def test_barrier_rescues_a_stalled_3d_gouge_solve():
    W, u_free, bound, f0, tol = _gouge_problem()
    f, its, ok = solve_bounded(W, u_free, bound, f0, tol, 500)
    assert ok, its
    assert natural_residual(W, u_free, bound, f) <= tol * bound.max()
    assert its <= 150  # 20 projected Newton + about 60 barrier + a few Newton iterations
    g, _, ok_b = solve_barrier(W, u_free, bound, f0, tol, 500)
    assert ok_b
    np.testing.assert_allclose((W @ f.ravel()), (W @ g.ravel()), atol=1e-8 * np.abs(u_free).max())


@pytest.mark.parametrize("backend", ["reference", "native"])
def test_every_3d_gouge_solve_converges(backend):
    """examples/gouge3d_shear.toml through the steps where the projected Newton method stalls
    (380-420): no solve is unconverged on either backend (an unconverged solve warns)."""
    from lattice_solid.backends import available
    if backend not in available():
        pytest.skip(f"backend {backend!r} is not built")
    sim = Simulation(load_scene(HERE.parent / "examples" / "gouge3d_shear.toml"), backend=backend)
    sim.run(380)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        summary = sim.run(40 if backend == "reference" else 220)
    assert summary.friction["unconverged"] == 0 and summary.friction["solves"] == summary.steps


def test_native_barrier_moves_every_stuck_contact():
    """Native steps 421-445 of examples/gouge3d_shear.toml, where the barrier solve takes over:
    each solve needs at most 100 iterations.  The barrier Hessian's diagonal spans many decades
    (contacts near their circles), and a pivot threshold taken from its largest entry made the
    dofs of stuck contacts inert: their slips stayed at ~1e-6, the barrier ran mu down to 1e-22
    without reaching its crossover, and these steps took 410-535 iterations."""
    log = _native_gouge3d_solves(420, 25)
    assert log.iterations.max() <= 100, dict(zip(log.step.tolist(), log.iterations.tolist()))


def test_native_turns_leave_contacts_without_slip_alone():
    """Native steps 641-720 of examples/gouge3d_shear.toml: each solve needs at most 250
    iterations.  A sliding contact whose slip is within the tolerance has no direction to turn
    to; given a turning dof anyway (bound/|u| of its linearised direction ~1e10), the Newton turns
    stagnated near a residual of 1e-6 and these steps took up to 1647 iterations."""
    log = _native_gouge3d_solves(640, 80)
    assert log.iterations.max() <= 250, dict(zip(log.step.tolist(), log.iterations.tolist()))


def _native_gouge3d_solves(start: int, steps: int):
    """The native solves of steps start + 1 .. start + steps of examples/gouge3d_shear.toml, each
    converged."""
    from lattice_solid.backends import available
    if "native" not in available():
        pytest.skip("backend 'native' is not built")
    sim = Simulation(load_scene(HERE.parent / "examples" / "gouge3d_shear.toml"), backend="native")
    sim.engine.advance(start)
    sim.engine.take_solve_log()
    sim.engine.advance(steps)
    log = sim.engine.take_solve_log()
    assert log.converged.all() and log.step.tolist() == list(range(start + 1, start + steps + 1))
    return log
