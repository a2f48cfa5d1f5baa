"""The overlapping-subdomain friction solve (reference/friction_schwarz.py) against the global one.

On real contact networks (a sheared gouge layer) and on hypothesis-drawn random networks the
restricted additive Schwarz solution equals the global ``solve_bounded`` solution: always in
u = W f + u_free (unique for every minimiser), and in f itself where the minimiser is unique (W on
the sticking contacts positive definite; a statically indeterminate network has many f with the
same u, see the module docstring).  The
result is the same bits for 1 and 2 workers, and a whole simulation with
``Params.friction_subdomains`` follows the global solve's trajectory.
"""
import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, assume, given, settings, strategies as st

from lattice_solid import Params, Simulation
from lattice_solid.errors import SceneError
from lattice_solid.reference.friction import contact_jacobian, tangent_basis
from lattice_solid.reference.friction_schwarz import (contact_graph, overlap, partition_contacts, solve_coulomb_schwarz,
                                                      solve_schwarz)
from lattice_solid.reference.friction_solve import natural_residual, solve_bounded, solve_coulomb
from lattice_solid.verification.schwarz_cases import end_slip, sheared_layer_problems, sheared_layer_scene

TOL = 1e-10  # the Schwarz runs stop at a natural residual of 1e-10 max(bound), the default (the global
# solve itself only reaches ~1e-12..1e-11: its stuck blocks carry a compliance of 1e-12 of the mean diagonal)


@pytest.fixture(scope="module")
def layer():
    """Three consecutive friction problems of a sheared 120-particle layer (step 151..153)."""
    return sheared_layer_problems(steps=150, count=3)


# ------------------------------------------------------------------ the partition
def test_partition_is_fixed_by_positions_and_covers_each_contact_once():
    rng = np.random.default_rng(0)
    centres = rng.uniform(0.0, 10.0, (200, 2))
    blocks = partition_contacts(centres, 2.5)
    assert sorted(np.concatenate(blocks).tolist()) == list(range(200))
    for owned in blocks:
        cells = np.floor(centres[owned] / 2.5)
        assert np.all(cells == cells[0]) and np.all(np.diff(owned) > 0)
    perm = rng.permutation(200)  # reordering the contacts relabels them, nothing else
    again = partition_contacts(centres[perm], 2.5)
    assert [sorted(perm[o].tolist()) for o in again] == [o.tolist() for o in blocks]
    shifted = partition_contacts(centres - 1.0, 2.5, origin=np.array([-1.0, -1.0]))
    assert [o.tolist() for o in shifted] == [o.tolist() for o in blocks]


def test_overlap_adds_layers_of_the_contact_graph(layer):
    W, p = layer[0]["W"], layer[0]
    blocks = partition_contacts(p["centres"], 4.0, p["lower"])
    G = contact_graph(W, 1).toarray() > 0
    ext = {w: overlap(blocks, W, w) for w in range(4)}
    for b, owned in enumerate(blocks):
        assert ext[0][b].tolist() == owned.tolist()
        for w in range(3):
            inner = np.zeros(len(G), bool)
            inner[ext[w][b]] = True
            expect = np.flatnonzero(inner | G[inner].any(axis=0))  # one more layer of neighbours
            assert ext[w + 1][b].tolist() == expect.tolist()


# ------------------------------------------------------------------ real networks
def unique_forces(W, u_free, f) -> bool:
    """Whether the minimiser f is unique (and well conditioned): a sliding contact's force is fixed
    by its slip, so f is unique when W restricted to the contacts that stick (u_c = 0, whose forces
    could move inside their discs) is positive definite; "well conditioned": condition number < 1e4."""
    C, k = u_free.shape
    stick = np.repeat(np.linalg.norm(end_slip(W, u_free, f), axis=1) <= 1e-9 * np.abs(u_free).max(), k)
    if not stick.any():
        return True
    eig = np.linalg.eigvalsh(W.toarray()[np.ix_(stick, stick)])
    return bool(eig[0] > 1e-4 * eig[-1])


def assert_same_solution(W, u_free, bound, f, f_global, what=""):
    """u always (unique for every minimiser); f too where the minimiser is unique."""
    du = np.abs(end_slip(W, u_free, f) - end_slip(W, u_free, f_global)).max() / max(np.abs(u_free).max(), 1e-300)
    assert du <= 1e-8, f"{what}: |u - u_global| / max|u_free| = {du:.3g}"
    if unique_forces(W, u_free, f_global):
        df = np.abs(f - f_global).max() / bound.max()
        assert df <= 1e-8, f"{what}: |f - f_global| / max(bound) = {df:.3g}"
        return True
    return False


@pytest.mark.parametrize("edge, width", [(4.0, 1), (4.0, 2), (3.0, 2), (8.0, 4)])
def test_schwarz_equals_global_on_sheared_layer(layer, edge, width):
    compared_f = 0
    for p in layer:
        W, u_free, bound, f0 = p["W"], p["u_free"], p["bound"], p["f0"]
        f_global, _, ok_global = solve_bounded(W, u_free, bound, f0)
        blocks = partition_contacts(p["centres"], edge, p["lower"])
        assert len(blocks) > 1
        f, outer, inner, ok = solve_schwarz(W, u_free, bound, blocks, width, tol=TOL, f0=f0, max_outer=400)
        assert ok_global and ok and outer > 0 and inner >= outer
        assert natural_residual(W, u_free, bound, f) <= TOL * bound.max()
        assert np.all(np.linalg.norm(f, axis=1) <= bound * (1 + 1e-12))
        compared_f += assert_same_solution(W, u_free, bound, f, f_global, f"edge {edge}, width {width}")
    assert compared_f > 0  # these networks' forces are unique: f itself was compared


def test_statically_indeterminate_contacts_agree_in_u():
    """A particle held by three walls: W (3 x 3, rank 2) is singular, so sticking forces are not
    unique (the global solve itself returns different f from different starts); split into two
    blocks the Schwarz solve reaches another of them with the same u."""
    normals = np.array([[0.0, 1.0], [np.sqrt(0.5), np.sqrt(0.5)], [-np.sqrt(0.6), np.sqrt(0.4)]])
    a, b = np.full(3, -1), np.zeros(3, int)
    J = contact_jacobian(a, b, tangent_basis(normals), 1)
    W = sp.csr_matrix(0.05 * (J @ J.T))
    u_free = (J @ np.array([0.002, -0.001])).reshape(3, 1)
    bound = np.full(3, 0.1)  # large enough that all three stick
    f_cold, _, _ = solve_bounded(W, u_free, bound)
    null = np.linalg.svd(W.toarray())[2][-1].reshape(3, 1)
    f_moved, _, _ = solve_bounded(W, u_free, bound, f_cold + 0.01 * null)
    assert np.abs(end_slip(W, u_free, f_cold)).max() <= 1e-12 and not unique_forces(W, u_free, f_cold)
    f, _, _, ok = solve_schwarz(W, u_free, bound, [np.array([0]), np.array([1, 2])], 1, tol=TOL,
                                f0=f_cold + 0.01 * null, max_outer=400)
    assert ok and np.abs(f - f_cold).max() > 1e-3 * bound.max()  # another minimiser ...
    assert not assert_same_solution(W, u_free, bound, f, f_cold)  # ... with the same u
    assert np.abs(end_slip(W, u_free, f_moved)).max() <= 1e-12


def test_workers_do_not_change_the_bits(layer):
    p = layer[1]
    blocks = partition_contacts(p["centres"], 3.0, p["lower"])
    runs = [solve_schwarz(p["W"], p["u_free"], p["bound"], blocks, 2, f0=p["f0"], workers=w) for w in (1, 2)]
    assert np.array_equal(runs[0][0], runs[1][0])
    assert runs[0][1:] == runs[1][1:]


def test_coulomb_schwarz_matches_coulomb(layer):
    """The hysteresis loop with the Schwarz inner solve gives the global stick/slip states and u."""
    p = layer[2]
    W, u_free, N = p["W"], p["u_free"], p["N"]
    args = (W, u_free, N, p["mu_stick"], p["mu_dynamic"])
    f_g, stuck_g, _, ok_g, stop_g = solve_coulomb(*args, p["f0"], 1e-10, 500, None, 0.5)
    blocks = partition_contacts(p["centres"], 4.0, p["lower"])
    f_s, stuck_s, _, ok_s, stop_s = solve_coulomb_schwarz(*args, blocks, 2, p["f0"], 1e-10, 500, None, 0.5)
    assert ok_g and ok_s
    assert np.array_equal(stuck_g, stuck_s) and np.array_equal(stop_g, stop_s)
    assert np.abs(end_slip(W, u_free, f_s) - end_slip(W, u_free, f_g)).max() <= 1e-8 * np.abs(u_free).max()


# ------------------------------------------------------------------ random networks (hypothesis)
def _random_local_network(rng, n, dim, load=1.0):
    """n particles at random in a box with contacts between near pairs (so the network is
    spatially local, as in a packing) and a floor wall under the lowest ones; random masses,
    free velocities and normal forces (times ``load``: the larger, the more contacts stick).
    Returns W, u_free, bound, centres."""
    L = (n / 0.8) ** (1.0 / dim)
    x = rng.uniform(0.0, L, (n, dim))
    i, j = np.triu_indices(n, 1)
    near = np.linalg.norm(x[i] - x[j], axis=1) < 1.2
    a, b = i[near], j[near]
    floor = np.flatnonzero(x[:, -1] < 0.6)
    a = np.concatenate([a, np.full(len(floor), -1)])
    b = np.concatenate([b, floor])
    if len(a) == 0:
        a, b = np.array([-1]), np.array([0])
    normal = np.where((a >= 0)[:, None], x[b] - x[np.maximum(a, 0)], np.eye(dim)[-1])
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    J = contact_jacobian(a, b, tangent_basis(normal), n)
    W = sp.csr_matrix(0.05 * (J @ sp.diags(np.repeat(1.0 / rng.uniform(0.5, 2.0, n), dim)) @ J.T))
    u_free = (J @ rng.normal(0.0, 0.01, n * dim)).reshape(len(a), dim - 1)
    bound = 0.5 * load * rng.uniform(0.001, 0.02, len(a))
    centres = np.where((a >= 0)[:, None], 0.5 * (x[b] + x[np.maximum(a, 0)]), x[b])
    return W, u_free, bound, centres


@settings(max_examples=20, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 10**6), dim=st.sampled_from([2, 3]), n=st.integers(6, 20),
       load=st.sampled_from([1.0, 10.0, 100.0]), edge=st.sampled_from([1.0, 1.5, 2.0]), width=st.integers(2, 3))
def test_schwarz_equals_global_on_random_networks(seed, dim, n, load, edge, width):
    """Widths 2 and 3 (width 1 is tested on the layer above): on a nearly all-stuck indeterminate
    random network width 1 can contract by only ~0.985 per outer iteration (thousands of them)."""
    rng = np.random.default_rng(seed)
    if dim == 3:  # stuck 3D local problems can make solve_bounded cycle to its cap and finish by slow
        load = 1.0  # projected Gauss-Seidel (seconds to minutes; the note in reference/friction_schwarz.py)
    W, u_free, bound, centres = _random_local_network(rng, n, dim, load)
    f_global, _, ok_global = solve_bounded(W, u_free, bound)
    assume(ok_global)  # the oracle itself can cycle on rare 3D networks (e.g. seed 691, n 20, load 10)
    blocks = partition_contacts(centres, edge)
    f, _, _, ok = solve_schwarz(W, u_free, bound, blocks, width, tol=TOL, max_outer=2000)
    assert ok
    assert natural_residual(W, u_free, bound, f) <= TOL * bound.max()
    assert_same_solution(W, u_free, bound, f, f_global)
    two = solve_schwarz(W, u_free, bound, blocks, width, tol=TOL, max_outer=2000, workers=2)
    assert np.array_equal(two[0], f)


# ------------------------------------------------------------------ the whole simulation
def test_simulation_with_subdomains_follows_the_global_trajectory():
    scene = sheared_layer_scene()
    sim = Simulation(scene)
    sim.run(150)  # load the layer with the global solve, then restart both from this state
    start = scene.replace(position=sim.engine.x.copy(), velocity=sim.engine.v.copy())
    runs = {}
    for sub in (None, 8.0):
        s = Simulation(start.replace(params=dataclasses.replace(scene.params, friction_subdomains=sub)).validate())
        assert s.engine.friction.subdomains == sub
        xs, stuck = [], []
        for _ in range(50):
            s.run(1)
            xs.append(s.engine.x.copy())
            stuck.append(s.engine.friction.last["stuck"].copy())
        runs[sub] = (np.array(xs), stuck, s.engine.friction.stats)
    assert runs[8.0][2]["unconverged"] == 0
    last = runs[8.0][1][-1]
    assert last.sum() > 0 and (~last).sum() > 0  # both sticking and sliding contacts
    dx = np.abs(runs[None][0] - runs[8.0][0]).max()
    assert dx <= 1e-9, f"trajectories differ by {dx:.3g} over 50 steps"
    assert all(np.array_equal(g, s) for g, s in zip(runs[None][1], runs[8.0][1]))  # the same stick/slip states


def test_friction_subdomains_validation():
    scene = sheared_layer_scene(settle_steps=0)
    for bad in (0.0, -2.0, float("nan"), "4", True):
        with pytest.raises(SceneError, match="friction_subdomains"):
            scene.replace(params=Params(friction="implicit", friction_subdomains=bad)).validate()
    scene.replace(params=Params(friction="implicit", friction_subdomains=4)).validate()
    scene.replace(params=Params(friction="implicit", friction_subdomains=None)).validate()


def test_proximal_sigma_falls_on_a_nearly_singular_network():
    """One block, every contact stuck, W with one eigenvalue 1e-8 of the others: the proximal
    point iteration at the fixed sigma = 1e-6 contracts that mode by sigma/(lambda + sigma) =
    0.99 an iteration and needs dozens; with sigma divided by ten after each iteration that does
    not halve the residual (down to 1e-9: 0.09 an iteration) a few do, to the same solution."""
    from lattice_solid.reference.friction_schwarz import PROXIMAL, solve_schwarz
    rng = np.random.default_rng(3)
    C = 30
    Q = np.linalg.qr(rng.normal(size=(C, C)))[0]
    W = sp.csr_matrix(Q @ np.diag(np.concatenate([[1e-8], rng.uniform(0.5, 1.5, C - 1)])) @ Q.T)
    f_true = rng.uniform(-0.5, 0.5, (C, 1))
    u_free = -(W @ f_true.ravel()).reshape(C, 1)
    bound = np.full(C, 2.0)
    outers, us = {}, {}
    for adapt in (False, True):
        f, outers[adapt], _, ok = solve_schwarz(W, u_free, bound, [np.arange(C)], 0, 1e-10, 5000, None, 1, 500,
                                                PROXIMAL, adapt=adapt)
        assert ok and natural_residual(W, u_free, bound, f) <= 1e-10 * bound.max()
        us[adapt] = (W @ f.ravel()) + u_free.ravel()
    assert outers[False] > 40 and outers[True] <= 8, outers
    np.testing.assert_allclose(us[True], us[False], atol=1e-9)
