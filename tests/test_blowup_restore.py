"""A blow-up puts the whole state back to the last good step: positions, velocities, the bonds
broken and the heat made during the failed step, and what observers wrote last."""
import numpy as np
import pytest

from lattice_solid import BlowUpError, Params, Recorder, Simulation, triangular_lattice


class _PoisonAt:
    """A force term that writes NaN into one particle's force at a chosen step (white-box)."""

    name, kind = "poison", "conservative"

    def __init__(self, step):
        self.step = step

    def __call__(self, ctx):
        if ctx.step == self.step:
            ctx.forces["conservative"][0, 0] = np.nan


@pytest.mark.parametrize("friction", ["none", "spring", "implicit"])
def test_failed_step_is_undone(friction):
    scene = triangular_lattice(8, 8, random_velocity=0.15, seed=3,
                               params=Params(dt=0.05, break_strain=0.02, friction=friction))
    probe = Simulation(scene)
    broken = []
    for _ in range(200):  # find a step at which bonds break
        before = int((~probe.engine.bonds_alive()).sum())
        probe.run(1)
        if int((~probe.engine.bonds_alive()).sum()) > before and probe.step > 5:
            broken.append(probe.step)
            break
    assert broken, "no bond broke in 200 steps"
    fail = broken[0]
    sim = Simulation(scene)
    sim.engine.terms.insert(0, _PoisonAt(fail))
    rec = Recorder(every=1)
    with pytest.raises(BlowUpError) as info:
        sim.run(fail + 5, observers=[rec])
    assert info.value.step == fail and info.value.quantity == "force"
    good = Simulation(scene)
    good.run(fail - 1)
    e = sim.engine
    assert e.step == fail - 1
    np.testing.assert_array_equal(e.x, good.engine.x)
    np.testing.assert_array_equal(e.bonds_alive(), good.engine.bonds_alive())
    assert e.energy()["released"] == good.engine.energy()["released"]
    assert e.energy()["heat"] == good.engine.energy()["heat"]
    assert rec.rows[-1]["step"] == fail - 1  # the observers' last frame is the last good state
    assert rec.rows[-1]["bonds_broken"] == int((~good.engine.bonds_alive()).sum())
