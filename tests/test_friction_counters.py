"""The implicit solve's counters: per-solve iterations and final residuals in the run summary and
the observables, on both backends, and an unconverged solve as a warning naming step and residual."""
from pathlib import Path

import pytest

from lattice_solid import Simulation, load_scene
from lattice_solid.verification.stick_slip_cases import spring_block_scene

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize("backend", ["reference", "native"])
def test_summary_counts_every_solve(backend):
    sim = Simulation(load_scene(EXAMPLES / "gouge2d_shear.toml"), backend=backend)
    fr = sim.engine.friction
    before = fr.stats["iterations"]
    summary = sim.run(60)
    f = summary.friction
    assert f["solves"] == 60 and f["unconverged"] == 0
    assert 1 <= f["iterations_median"] <= f["iterations_max"] <= fr.stats["max_iterations"]
    # every solve makes at least one iteration, and the largest is among them
    assert fr.stats["iterations"] - before >= f["iterations_max"] + 59
    assert 0.0 <= f["worst_residual"] <= sim.scene.params.friction_tolerance
    assert any(line.startswith("friction solves") for line in summary.lines())
    obs = sim.observables()
    assert obs["friction_solve_iterations"] == fr.stats["last_iterations"] >= 1
    assert 0.0 <= obs["friction_residual"] <= sim.scene.params.friction_tolerance


@pytest.mark.parametrize("backend", ["native"])  # (the reference's capped solve finishes by Gauss-Seidel in
def test_unconverged_solve_is_a_warning_with_step_and_residual(backend):  # Python: minutes; same message)
    scene = load_scene(EXAMPLES / "gouge2d_shear.toml")
    scene.params.friction_max_iterations = 1  # too few for any loaded solve
    sim = Simulation(scene, backend=backend)
    with pytest.warns(RuntimeWarning, match=r"did not converge at step \d+ .*final residual"):
        summary = sim.run(20)
    assert summary.friction["unconverged"] >= 1
    assert summary.friction["worst_residual"] > scene.params.friction_tolerance


def test_spring_law_has_no_solve_log():
    sim = Simulation(spring_block_scene(law="spring"), backend="reference")
    assert sim.run(5).friction is None
