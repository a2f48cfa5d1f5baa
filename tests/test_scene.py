"""Scene validation: every rule raises SceneError naming the field and the rule; TOML round trip."""
import math

import numpy as np
import pytest

from lattice_solid import Box, Params, Plate, Scene, SceneError, Wall, load_scene, save_scene, triangular_lattice
from lattice_solid.scene_file import scene_from_dict, scene_to_dict


def dimer(**kw):
    args = dict(dim=2, position=[[0.0, 0.0], [1.0, 0.0]], radius=0.5, mass=1.0)
    args.update(kw)
    return Scene(**args)


def particles_table(**extra):
    t = {"position": [[0.0, 0.0], [1.0, 0.0]], "radius": [0.5, 0.5], "mass": [1.0, 1.0]}
    t.update(extra)
    return t


def expect(make, field, *rule_words):
    """make() must raise SceneError for ``field`` whose rule contains every word; the one-line message
    starts with the field and contains the rule."""
    with pytest.raises(SceneError) as info:
        make()
    err = info.value
    assert err.field == field, f"field {err.field!r} != {field!r} ({err})"
    for w in rule_words:
        assert w in err.rule, f"{w!r} not in rule {err.rule!r}"
    text = str(err)
    assert text.startswith(f"{field} = ") and err.rule in text and "\n" not in text
    return err


# ----------------------------------------------------------------------------- the rules asked for
@pytest.mark.parametrize("name", ["k_bond", "k_contact"])
@pytest.mark.parametrize("value", [-1.0, 0.0])
def test_non_positive_stiffness(name, value):
    expect(lambda: dimer(params=Params(**{name: value})).validate(), f"params.{name}", "> 0")


def test_r_break_below_r0():
    err = expect(lambda: dimer(bonds=[[0, 1]], params=Params(r_break=0.9)).validate(), "params.r_break",
                 "must exceed r0")
    assert "1" in err.rule  # names the r0 it must exceed
    expect(lambda: dimer(bonds=[[0, 1]], params=Params(r_break=1.0)).validate(), "params.r_break", "must exceed r0")


def test_overlapping_particles():
    err = expect(lambda: dimer(position=[[0.0, 0.0], [0.5, 0.0]]).validate(), "particles.position[1]",
                 "overlaps particle 0", "overlap_tolerance")
    assert "0.5" in err.rule
    dimer(position=[[0.0, 0.0], [0.96, 0.0]]).validate()  # within the 5 % tolerance
    expect(lambda: dimer(position=[[0.0, 0.0], [0.96, 0.0]], params=Params(overlap_tolerance=0.01)).validate(),
           "particles.position[1]", "overlaps")


def test_overlap_across_a_periodic_boundary():
    box = Box([0.0, 0.0], [10.0, 10.0], [True, False])
    expect(lambda: dimer(position=[[0.1, 5.0], [9.6, 5.0]], box=box).validate(), "particles.position[1]", "overlaps")


@pytest.mark.parametrize("where,field", [
    ("position", "particles.position[1, 1]"),
    ("velocity", "particles.velocity[0, 0]"),
])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_arrays(where, field, bad):
    kw = {}
    if where == "position":
        kw["position"] = [[0.0, 0.0], [1.0, bad]]
    else:
        kw["velocity"] = [[bad, 0.0], [0.0, 0.0]]
    expect(lambda: dimer(**kw).validate(), field, "finite")


@pytest.mark.parametrize("name", ["k_bond", "dt", "alpha", "damping"])
def test_nan_parameters(name):
    expect(lambda: dimer(params=Params(**{name: math.nan})).validate(), f"params.{name}", "finite")


def test_nan_gravity_and_mass():
    expect(lambda: dimer(params=Params(gravity=[0.0, math.nan])).validate(), "params.gravity[1]", "finite")
    expect(lambda: dimer(mass=[1.0, math.nan]).validate(), "particles.mass[1]", "finite")


@pytest.mark.parametrize("data,field", [
    ({"dim": 2, "particles": particles_table(), "params": {"k_bnd": 1.0}}, "params.k_bnd"),
    ({"dim": 2, "particles": particles_table(colour=[1, 2])}, "particles.colour"),
    ({"dim": 2, "particles": particles_table(), "extra": 1}, "extra"),
    ({"dim": 2, "particles": particles_table(), "bonds": {"pairs": [[0, 1]], "kind": "x"}}, "bonds.kind"),
    ({"dim": 2, "particles": particles_table(), "box": {"lower": [0, 0], "size": [1, 1]}}, "box.size"),
    ({"dim": 2, "particles": particles_table(), "walls": [{"point": [0, 0], "normal": [0, 1], "k": 2}]}, "walls[0].k"),
    ({"dim": 2, "particles": particles_table(), "plates": [{"name": "p", "particles": [0], "speed": 1}]}, "plates[0].speed"),
    ({"build": {"kind": "triangular_lattice", "nx": 4, "ny": 4, "nz": 3}}, "build.nz"),
])
def test_unknown_toml_keys(data, field):
    err = expect(lambda: scene_from_dict(data), field, "unknown")
    assert "allowed" in err.rule


@pytest.mark.parametrize("make,field,shape", [
    (lambda: dimer(position=[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), "particles.position", "(N, 2)"),
    (lambda: dimer(position=[0.0, 1.0]), "particles.position", "(N, 2)"),
    (lambda: dimer(velocity=[[0.0, 0.0]]), "particles.velocity", "(2, 2)"),
    (lambda: dimer(radius=[0.5, 0.5, 0.5]), "particles.radius", "(2)"),
    (lambda: dimer(mass=[[1.0, 1.0]]), "particles.mass", "(2)"),
    (lambda: dimer(bonds=[[0, 1, 1]]), "bonds.pairs", "(B, 2)"),
    (lambda: dimer(params=Params(gravity=[0.0, -1.0, 0.0])), "params.gravity", "(2)"),
    (lambda: dimer(walls=[Wall([0.0, 0.0, 0.0], [0.0, 1.0])]), "walls[0].point", "(2)"),
    (lambda: dimer(plates=[Plate("p", [0], "velocity", [0.0, 0.0, 0.0])]), "plates[0].value", "(2)"),
])
def test_wrong_shapes(make, field, shape):
    err = expect(lambda: make().validate(), field, "must have shape", shape)
    assert "shape" in str(err.value)  # the value names the shape that was given


# ----------------------------------------------------------------------------- the other rules
@pytest.mark.parametrize("make,field,words", [
    (lambda: dimer(dim=4), "dim", ("2 or 3",)),
    (lambda: dimer(radius=[0.5, -0.5]), "particles.radius[1]", ("> 0",)),
    (lambda: dimer(mass=[1.0, 0.0]), "particles.mass[1]", ("> 0",)),
    (lambda: dimer(params=Params(restitution=0.0)), "params.restitution", ("(0, 1]",)),
    (lambda: dimer(params=Params(restitution=1.5)), "params.restitution", ("(0, 1]",)),
    (lambda: dimer(params=Params(break_strain=0.1, r_break=1.2)), "params.r_break", ("either", "not both")),
    (lambda: dimer(params=Params(break_strain=-0.1)), "params.break_strain", ("> 0",)),
    (lambda: dimer(params=Params(damping=-0.1)), "params.damping", (">= 0",)),
    (lambda: dimer(params=Params(dt_min=0.5, dt_max=0.1)), "params.dt_min", ("<= params.dt_max",)),
    (lambda: dimer(params=Params(dt=5.0)), "params.dt", ("stability bound", "check_stability")),
    (lambda: dimer(params=Params(friction="glue")), "params.friction", ("must be one of",)),
    (lambda: dimer(bonds=[[0, 5]]), "bonds.pairs[0]", ("0..1",)),
    (lambda: dimer(bonds=[[1, 1]]), "bonds.pairs[0]", ("two different particles",)),
    (lambda: dimer(bonds=[[0, 1], [1, 0]]), "bonds.pairs[1]", ("bonded once",)),
    (lambda: dimer(position=[[0.0, 0.0], [1.5, 0.0]], bonds=[[0, 1]], params=Params(break_strain=0.1)),
     "bonds.pairs[0]", ("already exceeds r_break",)),
    (lambda: dimer(box=Box([0.0, 0.0], [2.0, 2.0], [True, True])), "box.upper[0]", ("twice the neighbour cutoff",)),
    (lambda: dimer(box=Box([0.0, 0.0], [-1.0, 2.0], [False, False])), "box.upper[0]", ("must exceed box.lower[0]",)),
    (lambda: dimer(box=Box([0.0, 0.0], [10.0, 10.0], [True])), "box.periodic", ("2 booleans",)),
    (lambda: dimer(position=[[-1.0, 0.0], [1.0, 0.0]], box=Box([0.0, 0.0], [10.0, 10.0], [True, False])),
     "particles.position[0]", ("inside the periodic box",)),
    (lambda: dimer(walls=[Wall([0.0, 0.0], [0.0, 0.0])]), "walls[0].normal", ("non-zero",)),
    (lambda: dimer(plates=[Plate("a", [0], "velocity", [0, 0]), Plate("b", [0], "velocity", [0, 0])]),
     "plates[1].particles", ("already belongs",)),
    (lambda: dimer(plates=[Plate("a", [0], "velocity", [0, 0]), Plate("a", [1], "velocity", [0, 0])]),
     "plates[1].name", ("unique",)),
    (lambda: dimer(plates=[Plate("a", [7], "velocity", [0, 0])]), "plates[0].particles", ("indices",)),
    (lambda: dimer(plates=[Plate("a", [0], ["velocity", "spin"], [0, 0])]), "plates[0].drive", ("velocity",)),
])
def test_other_rules(make, field, words):
    expect(lambda: make().validate(), field, *words)


def test_missing_required_toml_fields():
    expect(lambda: scene_from_dict({"particles": particles_table()}), "dim", "required")
    t = particles_table()
    del t["mass"]
    expect(lambda: scene_from_dict({"dim": 2, "particles": t}), "particles.mass", "required")
    expect(lambda: scene_from_dict({"build": {"kind": "hexagonal"}}), "build.kind", "must be one of")


def test_builder_table_errors():
    expect(lambda: scene_from_dict({"build": {"kind": "triangular_lattice", "nx": 4, "ny": 3, "periodic": [False, True]}}),
           "build.ny", "even")
    expect(lambda: scene_from_dict({"build": {"kind": "triangular_lattice", "nx": 4, "ny": 4}, "params": {"k_bond": -1.0}}),
           "params.k_bond", "> 0")


def test_file_errors(tmp_path):
    expect(lambda: load_scene(tmp_path / "nope.toml"), "scene file", "does not exist")
    bad = tmp_path / "bad.toml"
    bad.write_text("dim = [")
    expect(lambda: load_scene(bad), "scene file", "not valid TOML")


def test_scene_error_is_a_value_error():
    assert issubclass(SceneError, ValueError)


# ----------------------------------------------------------------------------- valid scenes
def test_valid_scene_normalises_arrays():
    s = dimer(bonds=[[1, 0]]).validate()
    assert s.velocity.shape == (2, 2) and not s.velocity.any()
    assert s.radius.shape == (2,) and s.mass.shape == (2,)
    assert s.bonds.tolist() == [[0, 1]]  # each pair sorted


def test_toml_round_trip(tmp_path):
    s = triangular_lattice(6, 4, periodic=(True, False), plate_rows=1, random_velocity=0.01, seed=2,
                           params=Params(break_strain=0.02, damping=0.01, gravity=[0.0, -0.001]))
    s.walls = [Wall(np.array([0.0, -1.0]), np.array([0.0, 2.0]))]
    s.validate()
    path = tmp_path / "s.toml"
    save_scene(s, path)
    t = load_scene(path)
    for a in ("position", "velocity", "radius", "mass", "bonds"):
        np.testing.assert_array_equal(getattr(s, a), getattr(t, a))
    assert t.params == s.params
    np.testing.assert_array_equal(t.box.periodic, s.box.periodic)
    assert [p.name for p in t.plates] == ["bottom", "top"]
    np.testing.assert_array_equal(t.walls[0].normal, [0.0, 1.0])  # normalised once, kept
    assert scene_to_dict(t) == scene_to_dict(s)


def test_example_bad_scene_names_the_field():
    from pathlib import Path

    path = Path(__file__).resolve().parent / "fixtures" / "bad_scene.toml"
    expect(lambda: load_scene(path), "params.k_bond", "> 0")
