"""Memory of the native core: its allocation table (lsm_memory) per scene kind, held below stated
bounds, each array present only for a feature the scene uses, and agreeing with the peak resident
memory of a fresh process (memory is a property of the build, not of the machine's load)."""
import pytest

from lattice_solid import native_engine
from lattice_solid.benchmarks.scenes import SCENES
from lattice_solid.benchmarks.suite_throughput import peak_rss

pytestmark = pytest.mark.skipif(not native_engine.available(), reason="native backend not built")

N = 100_000
# bytes a particle of the allocation table at N (native/README.md, "Where each byte goes"; measured 376,
# 680, 672): lattice: 3 rotating x, v, F buffers (144), the bond slots and their forces (3 bonds a particle,
#   104), the bond set (30), the table (3 pairs a particle, 50), no candidate: held to the 400 B it was cut for;
# granular: 64-byte candidate records (3 candidates a particle, 204), the candidates' other arrays (133), the
#   table with its friction history (94), 4 rotating buffers with F_diss (192): 720;
# FCC: 6 bonds and 6 pairs a particle, 3 x 3 axes of rotating buffers (216): 720
BOUND = {"lattice2d_bonded": 400, "granular2d_spring": 720, "fcc3d_bonded": 720}
# what a peak RSS holds beyond the table: the engine's m and radius (16 B), the scene validation's and the
# table build's temporaries, the heap's freed pages
RSS_ABOVE = 200
# what it may hold less: pages allocated and never written, which are the candidate records of open
# candidates (the pair pass writes a record only while its pair touches), and 50 B of slack
RSS_BELOW = 50


def _table(key):
    engine = native_engine.NativeEngine(SCENES[key][0](N))
    engine.advance(5)
    return engine, engine.memory()


@pytest.mark.parametrize("key", list(SCENES))
def test_allocation_table_below_its_bound(key):
    engine, rows = _table(key)
    total = sum(r["bytes_per_particle"] for r in rows)
    assert total <= BOUND[key], f"{key}: {total:.0f} bytes a particle > {BOUND[key]}: " + ", ".join(
        f"{r['array']} {r['bytes_per_particle']:.0f}" for r in rows[:8])


def test_unused_features_hold_no_arrays():
    _, lattice = _table("lattice2d_bonded")
    names = {r["array"] for r in lattice}
    # no friction, dashpot, plates; uniform bonds keep no lengths; intact bonds no fates; no work array
    # of one call kept between calls
    for absent in ("table.history.force", "particles.heat", "cand.normal_force", "table.dashpot_c",
                   "particles.F_diss", "bonds.r0", "slots.r0", "bonds.broken_at", "bonds.break_x", "particles.plate",
                   "work.histograms"):
        assert absent not in names, absent
    cand = next(r for r in lattice if r["array"] == "cand.pair")
    assert cand["elements"] < 100, "an intact lattice has no candidates: its list holds no room for the table"
    _, granular = _table("granular2d_spring")
    names = {r["array"] for r in granular}
    for absent in ("table.bond", "slots.force", "bonds.alive", "table.history.slip"):
        assert absent not in names, absent


def test_bond_fates_are_made_at_the_first_break():
    from lattice_solid import Params, triangular_lattice
    scene = triangular_lattice(12, 12, random_velocity=0.2, seed=2, params=Params(break_strain=0.01, dt=0.05))
    engine = native_engine.NativeEngine(scene)
    assert "bonds.broken_at" not in {r["array"] for r in engine.memory()}
    engine.advance(50)
    broken = engine.bonds_broken_at()
    assert (broken >= 0).any(), "the shaken lattice must break"
    assert "bonds.broken_at" in {r["array"] for r in engine.memory()}
    assert ((broken >= 0) == ~engine.bonds_alive()).all()


@pytest.mark.parametrize("key", list(SCENES))
def test_allocation_table_agrees_with_peak_rss(key):
    r = peak_rss(key, N, "native", 5)
    assert "error" not in r, r.get("error")
    table = r["accounted_bytes_per_particle"]
    unwritten = sum(a["bytes_per_particle"] for a in r["arrays"] if a["array"] == "cand.record")
    assert table - unwritten - RSS_BELOW <= r["bytes_per_particle"] <= table + RSS_ABOVE, (
        f"{key}: peak RSS {r['bytes_per_particle']:.0f} against the table's {table:.0f} bytes a particle "
        f"({unwritten:.0f} of candidate records)")
