"""A blow-up puts the whole state back to the last good step: positions, velocities, the bonds
broken and the heat made during the failed step, and what observers wrote last; on every
backend (the ``backend`` fixture, tests/conftest.py).

The failure is made through the public API alone, so that it works on every backend: a free
particle of mass 1e-318 rests just beside a fracturing lattice; nothing acts on it until a
lattice particle first touches it, and that contact's finite force gives it an infinite
velocity (or, through the implicit solve, non-finite forces) in that step, the failed step.
The step is predicted by a twin scene in which the particle has mass 1 (the same trajectory
up to that contact), which also shows that bonds break in the failed step itself."""
import numpy as np
import pytest

from lattice_solid import BlowUpError, Params, Recorder, Simulation, triangular_lattice

FEATHER = 1e-318


def lattice_and_particle(friction, row, mass):
    """An 8 x 8 lattice breaking bonds (random velocities 0.15, break strain 0.02) and one free
    particle of ``mass`` at rest, a gap of 0.002 to the right of the ``row``-th particle of the
    lattice's right edge."""
    s = triangular_lattice(8, 8, random_velocity=0.15, seed=3,
                           params=Params(dt=0.05, break_strain=0.02, friction=friction, check_stability=False))
    x = s.position
    right = np.flatnonzero(np.isclose(x[:, 0], x[:, 0].max()))
    i = right[row]
    return s.replace(position=np.vstack([x, x[i] + [2 * s.radius[i] + 0.002, 0.0]]),
                     velocity=np.vstack([s.velocity, np.zeros(2)]), radius=np.append(s.radius, s.radius[i]),
                     mass=np.append(s.mass, mass)).validate()


def first_touch(friction, row, backend):
    """(step at which the free particle first feels a force, bonds broken by then, bonds broken
    the step before, frictional heat by then, heat the step before) in the twin scene, or None
    when it is not touched in 300 steps."""
    twin = Simulation(lattice_and_particle(friction, row, 1.0), backend=backend).engine
    for step in range(1, 301):
        before, heat = int((~twin.bonds_alive()).sum()), twin.energy()["heat"]
        twin.advance(1)
        if np.any(twin.F[-1] != 0.0):
            return step, int((~twin.bonds_alive()).sum()), before, twin.energy()["heat"], heat
    return None


@pytest.mark.parametrize("friction", ["none", "spring", "implicit"])
def test_failed_step_is_undone(friction, backend):
    for row in range(4):  # the first placement that is touched after step 5, in a step that breaks bonds
        touch = first_touch(friction, row, backend)
        if touch and touch[0] > 5 and touch[1] > touch[2]:
            break
    else:
        pytest.fail("no placement of the free particle is touched in a step that breaks bonds")
    fail, broken_in_failed_step, broken_before, heat_in_failed_step, heat_before = touch
    assert friction == "none" or heat_in_failed_step > heat_before  # the failed step makes heat
    with np.errstate(all="ignore"):  # (1 / 1e-318 overflows, on purpose)
        scene = lattice_and_particle(friction, row, FEATHER)
        sim = Simulation(scene, backend=backend)
        rec = Recorder(every=1)
        with pytest.raises(BlowUpError) as info:
            sim.run(fail + 5, observers=[rec])
        assert info.value.step == fail and info.value.quantity in ("force", "velocity")
        if friction != "implicit":  # (the implicit solve makes every force non-finite at once)
            assert info.value.particle == scene.n - 1
        good = Simulation(scene, backend=backend)
        good.run(fail - 1)
        e = sim.engine
        assert e.step == fail - 1
        np.testing.assert_array_equal(e.x, good.engine.x)
        np.testing.assert_array_equal(e.v, good.engine.v)
        np.testing.assert_array_equal(e.bonds_alive(), good.engine.bonds_alive())
        assert int((~e.bonds_alive()).sum()) == broken_before < broken_in_failed_step  # the failed step's breaks undone
        assert e.energy()["released"] == good.engine.energy()["released"]
        assert e.energy()["heat"] == good.engine.energy()["heat"] == heat_before
        assert rec.rows[-1]["step"] == fail - 1  # the observers' last frame is the last good state
        assert rec.rows[-1]["bonds_broken"] == broken_before
