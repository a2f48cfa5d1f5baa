"""The cell list against the O(N^2) oracle, the rebuild criterion's guarantee, and the table's bond ids."""
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from all_backends import unavailable
from lattice_solid import Simulation, triangular_lattice
from lattice_solid.geometry.pairs import brute_force_pairs, build_pairs
from lattice_solid.reference.neighbours import NeighbourTable, rebuild_required
from lattice_solid.geometry.space import Space

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck))


def assert_same_pairs(x, radius, alpha, space):
    i, j, r = build_pairs(x, radius, alpha, space)
    bi, bj, br = brute_force_pairs(x, radius, alpha, space)
    assert np.all(i < j)
    order = np.lexsort((j, i))
    assert np.array_equal(order, np.arange(len(i))), "build_pairs must return pairs sorted by (i, j)"
    assert np.array_equal(i, bi) and np.array_equal(j, bj), (
        f"cell list found {len(i)} pairs, brute force {len(bi)}; missing "
        f"{sorted(set(zip(bi.tolist(), bj.tolist())) - set(zip(i.tolist(), j.tolist())))[:5]}, extra "
        f"{sorted(set(zip(i.tolist(), j.tolist())) - set(zip(bi.tolist(), bj.tolist())))[:5]}")
    np.testing.assert_allclose(r, br, rtol=0, atol=1e-12)
    return len(i)


@st.composite
def clouds(draw):
    """Random polydisperse clouds: 2D/3D, periodic axes (box from just over twice the cutoff, where
    two neighbour offsets reach the same cell, to many cells), dense or sparse, clustered or not."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    dim = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(1, 120 if dim == 2 else 80))
    r_min = draw(st.floats(0.1, 0.5))
    ratio = draw(st.floats(1.0, 3.0))
    alpha = draw(st.sampled_from([0.0, 0.1, 0.3, 0.6]))
    radius = rng.uniform(r_min, r_min * ratio, n)
    cutoff = (1 + alpha) * 2 * radius.max()
    periodic = np.array([draw(st.booleans()) for _ in range(dim)])
    L = cutoff * draw(st.sampled_from([2.05, 2.5, 3.0, 3.5, 7.3, 20.0]))
    x = rng.uniform(0, L, (n, dim))
    if draw(st.booleans()):  # clusters: several particles piled near a few centres
        centres = rng.uniform(0, L, (max(1, n // 10), dim))
        x = centres[rng.integers(0, len(centres), n)] + rng.normal(0, 0.5 * cutoff, (n, dim))
    space = Space(np.zeros(dim), np.full(dim, L), periodic)
    space.wrap_positions(x)
    return x, radius, alpha, space


@SETTINGS
@given(clouds())
def test_cell_list_matches_brute_force(cloud):
    assert_same_pairs(*cloud)


def test_cell_list_periodic_two_cells_per_axis():
    """L just over twice the cutoff: each axis has two cells, offsets -1 and +1 reach the same cell."""
    rng = np.random.default_rng(1)
    radius = np.full(40, 0.5)
    L = 2.05 * 2 * 0.5 * 1.3
    x = rng.uniform(0, L, (40, 2))
    space = Space(np.zeros(2), np.full(2, L), np.array([True, True]))
    assert_same_pairs(x, radius, 0.3, space)
    i, j, r = build_pairs(x, radius, 0.3, space)
    direct = np.linalg.norm(x[i] - x[j], axis=1)
    assert np.all(r <= 1.3) and np.any(direct > 1.3)  # some pairs are neighbours only through the boundary


def test_cell_list_sparse_cloud_coarsening():
    """A sparse cloud spanning far more cells than particles triggers the coarsening loop."""
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.uniform(0, 1000, (30, 3)), [[500.0, 500.0, 500.0], [500.9, 500.0, 500.0]]])
    radius = np.full(len(x), 0.5)
    space = Space(np.zeros(3), np.ones(3), np.zeros(3, bool))
    assert assert_same_pairs(x, radius, 0.3, space) == 1
    i, j, r = build_pairs(x, radius, 0.3, space)  # the one close pair (0.9 apart; cutoff 1.3)
    assert (i.tolist(), j.tolist()) == ([30], [31]) and r[0] == pytest.approx(0.9, rel=1e-12)


def test_cell_list_polydisperse_pair_cutoffs():
    """Each pair uses its own cutoff (1 + alpha)(R_i + R_j), not the largest."""
    x = np.array([[0.0, 0.0], [0.75, 0.0], [5.0, 0.0], [6.35, 0.0]])
    radius = np.array([0.25, 0.25, 0.5, 1.0])
    i, j, r = build_pairs(x, radius, 0.3, Space(np.zeros(2), np.ones(2), np.zeros(2, bool)))
    # 0-1: r = 0.75 > 1.3 * 0.5 = 0.65 -> out; 2-3: r = 1.35 < 1.3 * 1.5 = 1.95 -> in
    assert list(zip(i.tolist(), j.tolist())) == [(2, 3)]


def test_periodic_pairs_use_the_minimum_image():
    space = Space(np.zeros(2), np.array([10.0, 10.0]), np.array([True, False]))
    x = np.array([[0.2, 5.0], [9.7, 5.0], [5.0, 0.2], [5.0, 9.7]])
    i, j, r = build_pairs(x, np.full(4, 0.5), 0.3, space)
    assert list(zip(i.tolist(), j.tolist())) == [(0, 1)]  # across x (periodic), not across y (open)
    np.testing.assert_allclose(r, [0.5])


# ----------------------------------------------------------------------------- the rebuild criterion
def test_rebuild_criterion_clauses():
    radius = np.array([0.5, 0.5, 0.5, 1.0])
    alpha = 0.2  # alpha r0_min = 0.2; alpha R = 0.1, 0.1, 0.1, 0.2
    d = np.zeros((4, 2))
    assert not rebuild_required(d, radius, alpha)
    d[0, 0], d[1, 0] = 0.099, 0.099  # d1 + d2 = 0.198 < 0.2
    assert not rebuild_required(d, radius, alpha)
    d[3, 0] = 0.15  # d1 + d2 = 0.249 >= 0.2, but every d_i < alpha R_i (0.099 < 0.1, 0.15 < 0.2)
    assert not rebuild_required(d, radius, alpha)
    d[0, 0] = 0.101  # particle 0 exceeds alpha R_0 and the pair sum exceeds alpha r0_min
    assert rebuild_required(d, radius, alpha)
    assert not rebuild_required(np.array([[5.0, 0.0]]), np.array([0.5]), alpha)  # one particle: no pairs


@SETTINGS
@given(clouds(), st.integers(0, 2**32 - 1), st.floats(0.5, 2.0), st.booleans())
def test_no_rebuild_means_table_still_complete(cloud, seed, scale, two_movers):
    """The guarantee itself, against adversarial motion: untabled pairs just outside the cutoff move
    straight at each other, by up to twice what the criterion allows; whenever rebuild_required stays
    False every touching pair must still be in the table built before the motion.  (A criterion laxer
    than the rigorous one lets such a pair touch untabled, and fails here.)"""
    x, radius, alpha, space = cloud
    if alpha == 0.0 or len(x) < 2:
        return
    i0, j0, _ = build_pairs(x, radius, alpha, space)
    tabled = set(zip(i0.tolist(), j0.tolist()))
    rng = np.random.default_rng(seed)
    ci, cj, cr = brute_force_pairs(x, radius, 2.0 * alpha, space)
    near = [(a, b) for a, b in zip(ci.tolist(), cj.tolist()) if (a, b) not in tabled]
    rng.shuffle(near)
    disp = rng.normal(0, 1e-3 * alpha * radius.min(), x.shape)  # everyone jitters a little
    moved = set()
    for a, b in near:
        if a in moved or b in moved:
            continue
        u = space.displacement(x[a], x[b])
        u /= np.linalg.norm(u)
        if two_movers:  # the pair-sum clause: only this pair moves, d1 + d2 = scale alpha r0_min
            disp[:] = 0.0
            disp[a], disp[b] = 0.5 * scale * alpha * 2 * radius.min() * u, -0.5 * scale * alpha * 2 * radius.min() * u
            moved = {a, b}
            break
        disp[a], disp[b] = scale * alpha * radius[a] * u, -scale * alpha * radius[b] * u  # per-particle clause
        moved |= {a, b}
    if rebuild_required(disp, radius, alpha):
        return
    y = x + disp
    space.wrap_positions(y)
    ti, tj, _ = brute_force_pairs(y, radius, 0.0, space)
    missing = [p for p in zip(ti.tolist(), tj.tolist()) if p not in tabled]
    assert not missing, f"touching pairs missing from the table without a rebuild: {missing[:5]}"


def test_criterion_is_not_vacuous():
    """Two particles moving straight at each other by more than the skin do come into contact
    untabled, and the criterion demands the rebuild."""
    radius = np.full(2, 0.5)
    alpha = 0.3
    space = Space(np.zeros(2), np.ones(2), np.zeros(2, bool))
    x = np.array([[0.0, 0.0], [1.31, 0.0]])
    assert len(build_pairs(x, radius, alpha, space)[0]) == 0
    disp = np.array([[0.16, 0.0], [-0.16, 0.0]])  # closes the gap by 0.32 > alpha r0 = 0.3
    assert len(brute_force_pairs(x + disp, radius, 0.0, space)[0]) == 1
    assert rebuild_required(disp, radius, alpha)


# ----------------------------------------------------------------------------- the table object
def test_table_bond_ids():
    s = triangular_lattice(5, 4, periodic=(True, False))
    t = NeighbourTable(s.radius, 0.3, Space.of(s), s.bonds)
    t.build(s.position, 0)
    key = {tuple(b): k for k, b in enumerate(s.bonds.tolist())}
    for i, j, b in zip(t.i.tolist(), t.j.tolist(), t.bond.tolist()):
        assert b == key.get((i, j), -1)
    assert (t.bond >= 0).sum() == len(s.bonds)  # every bond is a tabled pair at r0
    assert t.builds == 1 and t.build_steps == [0] and not t.disp.any()
    np.testing.assert_array_equal(t.r0, s.radius[t.i] + s.radius[t.j])


def test_engine_table_counts_rebuilds():
    s = triangular_lattice(6, 6, periodic=(True, True), random_velocity=0.2, seed=1)
    sim = Simulation(s)
    sim.run(100)
    e = sim.engine
    steps = e.neighbour_build_steps()
    assert e.neighbour_builds() == len(steps) >= 2
    assert steps == sorted(steps) and steps[0] == 0


@pytest.mark.parametrize("dim", [2, 3])
def test_bonded_lattice_pairs_cover_all_bonds(dim):
    from lattice_solid import fcc_lattice

    s = triangular_lattice(6, 6) if dim == 2 else fcc_lattice(2, 2, 2)
    i, j, _ = build_pairs(s.position, s.radius, 0.3, Space.of(s))
    pairs = set(zip(i.tolist(), j.tolist()))
    assert all(tuple(b) in pairs for b in s.bonds.tolist())


# ----------------------------------------------------------------------------- the native table
@SETTINGS
@given(clouds())
def test_native_table_matches_brute_force(cloud):
    """The native core's cell list (native/src/neighbours.c: one neighbour stencil per cell, cells
    before the particle's skipped, far pairs decided on r^2) finds exactly the O(N^2) oracle's
    pairs, in (i, j) order, on the same clouds as the reference's cell list."""
    native = pytest.importorskip("lattice_solid.native_engine")
    if unavailable("native"):  # pragma: no cover - CI builds it
        pytest.skip(unavailable("native"))
    from lattice_solid import Box, Params, Scene

    x, radius, alpha, space = cloud
    assume(alpha > 0)  # the scene API requires a skin
    dim = x.shape[1]
    box = Box(space.lower, space.lower + space.lengths, space.periodic) if space.any_periodic else None
    scene = Scene(dim=dim, position=x, radius=radius, mass=radius ** dim, velocity=np.zeros_like(x),
                  params=Params(alpha=alpha, overlap_tolerance=1.0, check_stability=False), box=box)
    ti, tj = native.NativeEngine(scene).neighbour_pairs()
    bi, bj, _ = brute_force_pairs(x, radius, alpha, space)
    assert np.array_equal(ti, bi) and np.array_equal(tj, bj), (
        f"native table {len(ti)} pairs, brute force {len(bi)}")
