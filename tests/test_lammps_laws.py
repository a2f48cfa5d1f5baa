"""LAMMPS against ours law by law: one bond and one contact, forces to round-off.

Every particle here is a velocity-driven plate, so both codes evaluate their forces at the same
positions bit for bit (LAMMPS's plates drift x += dt V with force 0 under fix nve, as ours) and the
plate force is the law's force alone, read from LAMMPS's thermo at %.17g.  Deviations are
relative to the largest force of the run; round-off is a few 1e-16, the bound is 1e-14.

Skipped with the reason when LAMMPS is not installed (``pip install 'lammps[mpi]'``)."""
from __future__ import annotations

import numpy as np
import pytest

from lattice_solid import Params, Plate, Scene, Wall
from lattice_solid.comparisons import PeerUnsupported, Record, lammps
from lattice_solid.comparisons.common import run_ours

pytestmark = [pytest.mark.peer,
              pytest.mark.skipif(not lammps.available(), reason=f"LAMMPS not installed: {lammps.INSTALL}")]

ROUND_OFF = 1e-14


def _driven(position, velocity, radius, mass, **params) -> Scene:
    plates = [Plate(f"p{k}", [k], ["velocity"] * 2, list(v)) for k, v in enumerate(velocity)]
    return Scene(dim=2, position=position, radius=radius, mass=mass, params=Params(**params), plates=plates,
                 walls=params.pop("walls", [])).validate()


def _both(scene, steps, tmp_path, bonds="harmonic"):
    theirs = lammps.run(scene, steps, Record(every=1), tmp_path / "lammps", bonds=bonds)
    ours = run_ours(scene, steps, Record(every=1))
    assert np.array_equal(theirs.position, ours.position)  # the same positions, so the same law inputs
    return theirs, ours


def _deviation(theirs, ours, name, upto=None):
    f, fo = theirs.plate_force[name][:upto], ours.plate_force[name][:upto]
    peak = float(np.abs(ours.plate_force[name]).max())
    assert peak > 0
    return float(np.abs(f - fo).max()) / peak


@pytest.mark.parametrize("bonds", lammps.BOND_LAWS)
def test_one_bond_in_tension_and_compression_and_its_break(tmp_path, bonds):
    """A bond (k_b = 2, r0 = 1) held at one end, the other end moved along a tilted line: pulled
    from r0 to r_break = 1.05, where both break it in the same step; and pushed into
    compression (an unbreakable bond).  F = -k_b (r - r0) n on the moved particle; both bond
    laws (harmonic + fix bond/break, and BPM's bpm/spring)."""
    v = 0.1 * np.array([np.cos(0.3), np.sin(0.3)])
    x1 = [float(np.cos(0.3)), float(np.sin(0.3))]
    pull = Scene(dim=2, position=[[0.0, 0.0], x1], radius=[0.5, 0.5], mass=[1.0, 3.0], bonds=[[0, 1]],
                 params=Params(dt=0.01, k_bond=2.0, r_break=1.05),
                 plates=[Plate("held", [0], ["velocity"] * 2, [0.0, 0.0]),
                         Plate("moved", [1], ["velocity"] * 2, v.tolist())]).validate()
    theirs, ours = _both(pull, 120, tmp_path / "pull", bonds)
    r = np.linalg.norm(ours.position[:, 1] - ours.position[:, 0], axis=1)
    k = int(np.flatnonzero(ours.bonds_intact == 0)[0])
    assert r[k - 1] <= 1.05 < r[k]
    assert np.array_equal(theirs.bonds_intact, ours.bonds_intact)  # broken in the same step
    assert theirs.extra["broken"] == [(k, 0, 1)]
    assert _deviation(theirs, ours, "moved") <= ROUND_OFF
    exact = -2.0 * (r[:k] - 1.0)[:, None] * (ours.position[:k, 1] - ours.position[:k, 0]) / r[:k, None]
    assert np.abs(theirs.plate_force["moved"][:k] - exact).max() <= ROUND_OFF * np.abs(exact).max()
    assert not np.any(theirs.plate_force["moved"][k:])  # and nothing after it: the pair is apart
    push = pull.replace(params=Params(dt=0.01, k_bond=2.0),
                        plates=[pull.plates[0], Plate("moved", [1], ["velocity"] * 2, (-v).tolist())]).validate()
    theirs, ours = _both(push, 150, tmp_path / "push", bonds)
    r = np.linalg.norm(ours.position[:, 1] - ours.position[:, 0], axis=1)
    assert r.min() < 0.9 and theirs.bonds_intact[-1] == 1
    assert _deviation(theirs, ours, "moved") <= ROUND_OFF


def test_a_bond_starting_stretched_bpm_refuses_harmonic_follows(tmp_path):
    """bpm/spring takes its rest length from the first separation, so a bond starting stretched is
    refused there; bond_style harmonic has r0 = R_i + R_j as a coefficient: the released dimer
    oscillates as ours."""
    s = Scene(dim=2, position=[[0.0, 0.0], [1.05, 0.0]], radius=[0.5, 0.5], mass=[1.0, 1.0], bonds=[[0, 1]],
              params=Params(dt=0.01)).validate()
    with pytest.raises(PeerUnsupported, match="rest length"):
        lammps.check(s, bonds="bpm")
    theirs, ours = lammps.run(s, 1000, Record(every=10), tmp_path / "h"), run_ours(s, 1000, Record(every=10))
    assert np.ptp(ours.position[:, 1, 0]) > 0.045  # it oscillates (each end by 0.025 each way)
    assert np.abs(theirs.position - ours.position).max() <= 1e-13


def test_a_compressive_break_bpm_refuses_harmonic_does_not_break(tmp_path):
    """bpm/spring breaks at |strain| > eps_c; ours in tension only: pushing a breakable bond
    towards eps_c in compression stops the BPM run with that reason before LAMMPS could break it;
    fix bond/break breaks in tension only, so the harmonic bond holds and follows ours."""
    s = Scene(dim=2, position=[[0.0, 0.0], [1.0, 0.0]], radius=[0.5, 0.5], mass=[1.0, 1.0], bonds=[[0, 1]],
              params=Params(dt=0.01, break_strain=0.05),
              plates=[Plate("held", [0], ["velocity"] * 2, [0.0, 0.0]),
                      Plate("moved", [1], ["velocity"] * 2, [-0.1, 0.0])]).validate()
    with pytest.raises(PeerUnsupported, match="in compression too"):
        lammps.run(s, 100, Record(every=10), tmp_path / "c", bonds="bpm")
    theirs, ours = _both(s, 100, tmp_path / "h")
    assert ours.bonds_intact[-1] == theirs.bonds_intact[-1] == 1
    assert _deviation(theirs, ours, "moved") <= ROUND_OFF


@pytest.mark.parametrize("e", [1.0, 0.5])
def test_one_contact_repulsion_and_dashpot(tmp_path, e):
    """Unequal masses (m_eff = 2/3) passing obliquely through an overlap of up to 0.1: repulsion
    k delta and the dashpot 2 zeta sqrt(m_eff k) v_n (LAMMPS damping coeff_restitution)."""
    s = _driven([[0.0, 0.0], [1.1, 0.05]], [[0.0, 0.0], [-0.3, 0.02]], [0.5, 0.5], [1.0, 2.0], dt=0.01,
                restitution=e)
    theirs, ours = _both(s, 400, tmp_path)
    assert np.count_nonzero(np.abs(ours.plate_force["p1"]).sum(axis=1)) > 100
    assert _deviation(theirs, ours, "p1") <= ROUND_OFF
    assert _deviation(theirs, ours, "p0") <= ROUND_OFF


def test_one_contact_with_spring_friction_sticks_and_slips(tmp_path):
    """A particle sliding past another (normal and tangential relative motion, the normal turning
    through the contact): the Cundall-Strack spring (k_t = 0.5) builds up, saturates at mu N
    (mu = 0.3) and follows the turning tangent plane; no dashpot, so N >= 0 and the two Coulomb
    caps agree."""
    s = _driven([[0.0, 0.0], [0.95, 0.6]], [[0.0, 0.0], [0.0, -0.3]], [0.5, 0.5], [1.0, 2.0], dt=0.01,
                friction="spring", mu_static=0.3, k_tangential=0.5)
    theirs, ours = _both(s, 400, tmp_path)
    f = ours.plate_force["p1"]
    assert np.count_nonzero(np.abs(f).sum(axis=1)) > 100
    assert _deviation(theirs, ours, "p1") <= ROUND_OFF


def test_the_coulomb_caps_differ_only_while_a_damped_contact_pulls(tmp_path):
    """With a dashpot the normal force turns attractive as the contact opens; LAMMPS then caps the
    friction at mu |F_n|, ours at mu max(F_n, 0) (a documented law detail): identical to
    round-off until then."""
    s = _driven([[0.0, 0.0], [0.95, 0.6]], [[0.0, 0.0], [0.0, -0.3]], [0.5, 0.5], [1.0, 2.0], dt=0.01,
                friction="spring", mu_static=0.3, k_tangential=0.5, restitution=0.5)
    theirs, ours = _both(s, 400, tmp_path)
    x = ours.position
    dx = x[:, 1] - x[:, 0]
    r = np.linalg.norm(dx, axis=1)
    n = dx / r[:, None]
    f = ours.plate_force["p1"]
    normal = np.einsum("td,td->t", f, n)
    touching = r < 1.0
    pulling = np.flatnonzero(touching & (normal < 0))
    assert len(pulling)
    assert _deviation(theirs, ours, "p1", upto=int(pulling[0])) <= ROUND_OFF
    assert _deviation(theirs, ours, "p1") > 1e-3  # the cap detail shows after it


@pytest.mark.parametrize("params", [dict(friction="spring", mu_static=0.3, k_tangential=0.5),
                                    dict(restitution=0.5)], ids=["friction", "dashpot"])
def test_one_wall_contact(tmp_path, params):
    """A particle driven into a floor (fix wall/gran) and along it: wall repulsion, dashpot with
    m_eff = m, spring friction against the wall."""
    s = Scene(dim=2, position=[[0.0, 0.55]], radius=[0.5], mass=[2.0], walls=[Wall([0.0, 0.0], [0.0, 1.0])],
              params=Params(dt=0.01, **params),
              plates=[Plate("p", [0], ["velocity"] * 2, [0.2, -0.03])]).validate()
    theirs, ours = _both(s, 400, tmp_path)
    assert _deviation(theirs, ours, "p") <= ROUND_OFF


def test_free_particles_integrate_as_ours(tmp_path):
    """Velocity Verlet with LAMMPS's setup force evaluation as our step 0: a free bonded dimer
    vibrating with gravity and global viscous damping (fix viscous scaled by mass) follows ours
    to round-off."""
    s = Scene(dim=2, position=[[0.0, 0.0], [1.0, 0.0]], velocity=[[0.0, 0.01], [0.02, -0.005]], radius=[0.5, 0.5],
              mass=[1.0, 2.0], bonds=[[0, 1]], params=Params(dt=0.05, gravity=[0.0, -1e-3], damping=0.01)).validate()
    theirs = lammps.run(s, 2000, Record(every=10), tmp_path / "l")
    ours = run_ours(s, 2000, Record(every=10))
    assert np.abs(theirs.position - ours.position).max() <= 1e-12
    assert np.abs(theirs.velocity - ours.velocity).max() <= 1e-13


@pytest.mark.parametrize("name,steps,bound", [("lattice3d_fcc", 400, 1e-12), ("lattice2d_tension", 2500, 1e-11)])
def test_compare_runs_a_shipped_example(tmp_path, name, steps, bound):
    """``lsm compare examples/NAME.toml --with lammps``: the vibrating bonded FCC block (108
    particles, 450 unbreakable bonds) and the damped 2D lattice pulled until it fractures follow
    ours to round-off, bonds broken included (the fracture amplifies round-off: measured 1e-12 of the
    trajectory there, 1e-14 in the block); the deck and its mapping are kept in the output folder."""
    import json
    from pathlib import Path

    from lattice_solid import cli
    from lattice_solid.scene_file import load_scene

    example = Path(__file__).resolve().parents[1] / "examples" / f"{name}.toml"
    out = tmp_path / "cmp"
    assert cli.main(["compare", str(example), "--with", "lammps", "--out", str(out), "--steps", str(steps),
                     "--backend", "native"]) == 0
    table = json.loads((out / "compare.json").read_text())
    rows = {r["observable"]: r for r in table["rows"] if r["peer"] == "lammps"}
    assert rows["kinetic"]["max_deviation"] < bound and rows["bonds_intact"]["max_deviation"] == 0
    assert rows["trajectory (max displacement difference / 2 R_min, informative)"]["max_deviation"] < bound
    fractured = rows["bonds_intact"]["ours_final"] < len(load_scene(example).bonds)
    assert fractured == (name == "lattice2d_tension")
    deck = (out / "lammps" / "lammps.in").read_text()
    assert "bond_style harmonic" in deck and "special_bonds lj 0 1 1 coul 1 1 1" in deck
    assert (out / "lammps" / "mapping.txt").read_text().startswith("# how the scene was mapped to lammps")
