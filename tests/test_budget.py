"""The energy budget and heat flow of a run (lattice_solid.budget, reported by lsm events): the
fractions of the work tie to the ledger, and the heat flow of steady sliding is mu_d sigma_n v."""
from __future__ import annotations

import numpy as np
import pytest

from all_backends import backend_params
from lattice_solid import Simulation
from lattice_solid.events import catalogue, summary
from lattice_solid.h5md import H5MDWriter, read_h5md
from lattice_solid.scene import Box, Params, Plate, Scene, Wall
from test_observables import fault_block


@pytest.mark.parametrize("backend", backend_params())
def test_work_fractions_tie_to_the_ledger(tmp_path, backend):
    """On a sheared rough fault (plate work, friction heat, broken bonds, damping): W = dP + dG,
    each fraction is its ledger entry's change over W, they sum to 1, and the part the ledger
    cannot account for (its residual) is small beside the work."""
    path = tmp_path / "run.h5"
    Simulation(fault_block(vx=0.05), backend=backend).run(600, observers=[H5MDWriter(path, every=50)])
    out = catalogue(path, min_drop=1e-3)
    obs = read_h5md(path).observables
    d = {k: obs[k].value[-1] - obs[k].value[0] for k in ("heat", "released", "dissipated", "kinetic", "potential",
                                                        "plate_work", "gravity_work", "residual")}
    bud = out["budget"]
    work = d["plate_work"] + d["gravity_work"]
    assert bud["work"] == pytest.approx(work, rel=1e-14) and work > 0
    f = bud["fractions"]
    assert f["heat"] * work == pytest.approx(d["heat"], rel=1e-12) and d["heat"] > 0
    assert f["bonds"] * work == pytest.approx(d["released"], rel=1e-12) and d["released"] > 0
    assert f["radiated"] * work == pytest.approx(d["dissipated"] + d["kinetic"], rel=1e-12) and d["dissipated"] > 0
    assert f["stored"] * work == pytest.approx(d["potential"], rel=1e-12)
    assert sum(f.values()) == pytest.approx(1.0, abs=1e-12)
    assert abs(f["residual"]) < 1e-2
    assert any(line.startswith("work done") for line in summary(out))


def slider(n=16, vx=0.01, load=2.0, mu_d=0.3):
    """A row of n particles, one rigid plate "top" driven at vx along the periodic x and pressed
    with the force load onto a frictional wall at y = 0."""
    x = np.stack([np.arange(n) + 0.5, np.full(n, 0.49)], axis=1)
    return Scene(dim=2, position=x, radius=np.full(n, 0.5), mass=np.ones(n),
                 params=Params(k_contact=1.0, friction="spring", mu_static=0.6, mu_dynamic=mu_d, restitution=0.5,
                               dt=0.1),
                 box=Box([0.0, 0.0], [float(n), 4.0], [True, False]), walls=[Wall([0.0, 0.0], [0.0, 1.0])],
                 plates=[Plate("top", np.arange(n), ["velocity", "force"], np.array([vx, -load]))])


@pytest.mark.parametrize("backend", backend_params())
def test_heat_flow_of_steady_sliding_is_mu_d_sigma_n_v(tmp_path, backend):
    """Once sliding is steady, every wall contact makes mu_d N |v| dt of heat a step and the
    normal forces carry the load, so the heat flow per unit length q = mu_d (load / L) v; the
    integrals of q and v over the intervals are the heat made and the slip."""
    n, vx, load, mu_d = 16, 0.01, 2.0, 0.3
    path = tmp_path / "slide.h5"
    Simulation(slider(n, vx, load, mu_d), backend=backend).run(4000, observers=[H5MDWriter(path, every=100)])
    flow = catalogue(path, min_drop=1.0)["heat_flow"]
    assert flow["slip_of"] == "plate top" and flow["size"] == n
    late = slice(len(flow["time"]) // 2, None)
    np.testing.assert_allclose(flow["slip_rate"][late], vx, rtol=1e-12)
    assert np.sum(flow["heat_flow"][late]) / np.sum(flow["slip_rate"][late]) == pytest.approx(mu_d * load / n, rel=1e-9)
    obs = read_h5md(path).observables
    dt = np.diff(obs["heat"].time)
    assert np.sum(flow["heat_flow"] * n * dt) == pytest.approx(obs["heat"].value[-1] - obs["heat"].value[0], rel=1e-12)
    u = obs["plate_displacement/top"].value[:, 0]
    assert np.sum(flow["slip_rate"] * dt) == pytest.approx(u[-1] - u[0], rel=1e-12)
