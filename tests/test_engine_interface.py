"""The engine interface (lattice_solid.engine.Engine): every backend provides each member with the
declared signature and types, and the two backends' answers agree on the same scene."""
from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

from lattice_solid import Params, Plate, Wall, granular_assembly, triangular_lattice
from lattice_solid.backends import available, engine_class
from lattice_solid.engine import LEDGER, Engine, FrictionSummary

BACKENDS = [b for b in ("reference", "native") if b in available()]
METHODS = [n for n, m in vars(Engine).items() if inspect.isfunction(m) and not n.startswith("_")]
ATTRIBUTES = [n for n in Engine.__annotations__]


def _lattice():
    """Bonds that break, plates, gravity: every bookkeeping path but friction."""
    sc = triangular_lattice(12, 8, params=Params(break_strain=0.01, dt=0.05, gravity=[0.0, -1e-4]), plate_rows=1)
    sc.plates[1].value = np.array([0.0, 0.02])
    return sc.validate()


def _granular(law):
    """Unbonded grains under gravity, pressed and sheared by the top plate, one touching a side
    wall: friction at work on pairs and at the wall, stuck and sliding."""
    sc = granular_assembly(60, width=8.0, seed=2, settle_steps=300)
    sc.params = Params(friction=law, mu_static=0.5, mu_dynamic=0.4, dt=0.05, restitution=0.6, gravity=[0.0, -0.01])
    sc.plates[1].drive = ["velocity", "force"]
    sc.plates[1].value = np.array([0.02, -0.5])
    sc.walls = [Wall(np.array([sc.position[:, 0].min() - 0.3, 0.0]), np.array([1.0, 0.0]))]
    return sc.validate()


STEPS = 150
SCENES = {"lattice": _lattice, "spring": lambda: _granular("spring"), "implicit": lambda: _granular("implicit")}


@pytest.fixture(scope="module")
def engines():
    out = {}
    for name, make in SCENES.items():
        scene = make()
        for backend in BACKENDS:
            e = engine_class(backend)(scene)
            e.advance(STEPS)
            out[name, backend] = e
    return out


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_member_with_its_signature(backend):
    cls = engine_class(backend)
    for name in METHODS:
        want = inspect.signature(getattr(Engine, name))
        got = inspect.signature(getattr(cls, name))
        assert list(got.parameters) == list(want.parameters), f"{backend}.{name}{got} != {want}"
    e = cls(_lattice())
    assert isinstance(e, Engine)
    for name in ATTRIBUTES:
        assert hasattr(e, name), f"{backend} engine lacks {name}"


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("scene", list(SCENES))
def test_answers_have_the_declared_types(engines, backend, scene):
    e = engines[scene, backend]
    n, d = e.x.shape
    assert e.v.shape == e.F.shape == (n, d) and e.m.shape == e.radius.shape == (n,)
    assert e.step == STEPS and e.time == pytest.approx(STEPS * 0.05) and e.dt_used[0] <= e.dt <= e.dt_used[1]
    assert list(e.energy()) == list(LEDGER)
    assert e.stress().shape == (d, d)
    assert set(e.plate_forces()) == set(e.plate_displacements()) == {"bottom", "top"}
    assert all(u.shape == (d,) for u in e.plate_displacements().values())
    assert e.particle_virial().shape == (n, d, d)
    nb = len(e.scene.bonds)
    assert e.bonds_alive().shape == e.bonds_broken_at().shape == (nb,)
    assert e.bond_break_positions().shape == (nb, d)
    assert np.array_equal(np.isnan(e.bond_break_positions()).all(axis=1), e.bonds_alive())
    assert e.particle_heat().shape == (n,)
    assert e.neighbour_build_steps()[0] == 0 and len(e.neighbour_build_steps()) == e.neighbour_builds()
    fr = e.friction_summary()
    if scene == "lattice":
        assert fr is None and e.friction_contacts() is None
    else:
        assert isinstance(fr, FrictionSummary) and fr.law == scene
        c = e.friction_contacts()
        assert len(c["a"]) == fr.contacts and int((~c["stuck"]).sum()) == fr.sliding


@pytest.mark.skipif(len(BACKENDS) < 2, reason="needs both backends (native not built)")
@pytest.mark.parametrize("scene", list(SCENES))
def test_backends_answer_alike(engines, scene):
    ref, nat = engines[scene, "reference"], engines[scene, "native"]
    np.testing.assert_allclose(nat.x, ref.x, rtol=0, atol=1e-9)
    for k, v in ref.energy().items():
        assert nat.energy()[k] == pytest.approx(v, rel=1e-8, abs=1e-12), k
    assert nat.energy_at_start == pytest.approx(ref.energy_at_start, rel=1e-13)
    for a, b in zip(ref.neighbour_pairs(), nat.neighbour_pairs()):
        assert np.array_equal(a, b)
    assert nat.neighbour_build_steps() == ref.neighbour_build_steps()
    assert np.array_equal(nat.bonds_broken_at(), ref.bonds_broken_at())
    if scene == "lattice":
        assert (ref.bonds_broken_at() >= 0).sum() > 0  # bonds broke: the record is exercised
    np.testing.assert_allclose(nat.particle_heat(), ref.particle_heat(), rtol=1e-8, atol=1e-14)
    for k, v in ref.plate_forces().items():
        np.testing.assert_allclose(nat.plate_forces()[k], v, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(nat.plate_displacements()[k], ref.plate_displacements()[k], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(nat.particle_virial(), ref.particle_virial(), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(nat.bond_break_positions(), ref.bond_break_positions(), rtol=0, atol=1e-9)
    fr, fn = ref.friction_summary(), nat.friction_summary()
    if fr is not None:
        counts = ("law", "pair_contacts", "pair_sliding", "wall_contacts", "wall_sliding", "solves")
        assert {k: getattr(fn, k) for k in counts} == {k: getattr(fr, k) for k in counts}
        assert fr.contacts > 0 and fr.wall_contacts > 0 and fr.sliding > 0  # friction is at work on both kinds
        assert ref.particle_heat().sum() > 0
        assert dataclasses.asdict(fn).keys() == dataclasses.asdict(fr).keys()
