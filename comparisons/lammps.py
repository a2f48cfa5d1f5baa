"""LAMMPS adapter: scene -> a generated LAMMPS deck + data file, run as a subprocess
(``lmp -in lammps.in -echo none -log lammps.log -screen none -nocite``, one MPI rank, one
core; ``lmp`` is the PyPI ``lammps`` package's, ``pip install 'lattice-solid[lammps]'``), results
read back from its dump and log files.

Files written to the run folder (kept; rerun by hand with the command on the deck's first line):
``lammps.in`` (the deck), ``lammps.data`` (atoms and bonds), ``mapping.txt``; outputs
``lammps_dump.txt`` (positions, velocities, masses), ``lammps.log`` (thermo: plate forces, intact
bonds; the ``Loop time`` line), ``lammps_broken.txt`` (BPM: each broken bond, atom IDs and step), ``lammps_bonds.txt``
(harmonic: the bond list after each step that broke one),
``lammps_contacts.txt`` (last frame's contact forces, when asked).

Mapping, law by law (units lj: our non-dimensional numbers pass through; lengths r0, masses m,
time sqrt(m / k)); tests/test_lammps_laws.py holds each to round-off against ours:

- bonds (the default, ``bonds="harmonic"``): ``bond_style harmonic`` with K = k_b / 2 (LAMMPS's
  energy K (r - r0)^2) and r0 = R_i + R_j as a coefficient, so a bond need not start at rest; each
  breakable bond type has its ``fix bond/break 1 T r_break``, which removes a bond after the drift
  where r^2 > r_break^2, before the forces (ours: r > r_break, the same step; they differ only if r
  lies within an ulp of r_break) and in tension only, as ours.  One fix breaks at most one bond
  per atom and step (the longest), so the bonds are coloured (greedy edge colouring: no two bonds
  of a type share an atom) and each colour is its own type and fix: every overstretched bond
  breaks in its step, as ours.  Where every bond breaks at one r_break, ``fix halt`` stops the run
  (an error) if an intact bond is ever longer than it.  Broken bonds: the bond list dumped after
  each step that broke one.
- bonds with ``bonds="bpm"``: ``atom_style bpm/sphere``, ``bond_style bpm/spring smooth no`` (the smoothing factor
  w = 1), ``bond_coeff T k_b eps_c 0`` (no bond damping): F = k_b (r - r0) with r0 the separation
  when the bond is first computed, so a bond must start at its rest length R_i + R_j (refused
  otherwise).  It breaks, force 0 in that evaluation, the first evaluation with
  |r - r0| / r0 > eps_c, eps_c = r_break / r0 - 1 (one bond type per distinct (r0, r_break));
  ours breaks in tension only, so a bond compressed beyond eps_c would break there and not here:
  the deck stops (``fix halt``, checked every step) where the next drift could take a bond there
  (shortest bond - 2 dt U < r0 (1 - eps_c), U the largest half-step speed |v| + dt/2 |F|/m) and the
  run is refused with that reason.  ``special_bonds lj 0 1 1 coul 1 1 1`` and
  ``newton off`` (BPM's requirement): bonded pairs have no contact force, a broken bond's pair
  becomes an ordinary contact candidate (BPM and fix bond/break update the special lists).
- contacts: ``pair_style granular``, ``hooke k_n e`` with ``damping coeff_restitution``:
  eta_n = 2 zeta sqrt(m_eff k_n), zeta = -ln e / sqrt(pi^2 + ln^2 e), our dashpot exactly
  (e = 1: ``hooke k_n 0 damping velocity``, no dashpot); tangential ``linear_history k_t 0 mu``
  (no tangential damping), or ``linear_nohistory 0 0`` without friction.
- walls: one ``fix wall/gran granular`` per wall with the same model, ``xplane lo NULL`` for a
  wall facing +x (``NULL hi`` for one facing -x); m_eff = m there, as ours.
- global viscous damping: ``fix viscous gamma scale T m_T`` (F = -gamma m v, one atom type per
  distinct mass).
- gravity ``fix gravity``; plates: contiguous ID blocks integrated by ``fix nve`` like every
  particle; ``fix store/force`` keeps the model's force on them (the plate force read out), then
  ``fix setforce 0`` on velocity-driven axes (v stays V, x += dt V: ours bit for bit) and
  ``fix aveforce`` on force-driven ones (each atom the mean force plus its share of the drive); periodic axes ``boundary p``, others ``m``; 2D:
  ``dimension 2`` + ``fix enforce2d``.  Masses: one atom type per distinct mass set by
  ``set type T mass m`` (read back from the dump and checked to be ours exactly).
- no rotation: ``fix nve`` never integrates omega, which starts (and stays) 0, so the torques
  the contacts compute move nothing and the tangential relative velocity is v_t alone.

Laws that differ in documented details (comparisons/README.md): the Coulomb cap (LAMMPS
mu |F_n|, ours mu max(F_n, 0): differ only while a damped contact's normal force is attractive),
and the tangential history, which LAMMPS projects onto the new tangent plane only when its normal
part exceeds 1e-10 of the Coulomb limit (ours every step).  Implicit friction is refused until a
LAMMPS plugin fix for it exists.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from .common import (PeerRunError, PeerScene, PeerUnsupported, Record, Result, box_bounds, data_file, dump_blocks,
                     map_scene, mapping_lines, plate_ordering, read_frames, read_thermo, record_steps, run_process)

NAME = "lammps"
EXECUTABLE = "lmp"
INSTALL = "pip install 'lammps[mpi]' (or the project's extra: pip install -e '.[lammps]')"
MAX_MASS_TYPES = 1000
MAX_BOND_TYPES = 1000
REST_TOLERANCE = 1e-12      # |separation - (R_i + R_j)| / (R_i + R_j) a bond may start at
UNBREAKABLE = 1e300         # eps_c of a bond that never breaks


def available() -> bool:
    from .common import find_executable
    return find_executable(EXECUTABLE) is not None


def _bond_geometry(scene, ps: PeerScene):
    """Rest lengths R_i + R_j and the starting separations (minimum image) of every bond."""
    from lattice_solid.geometry.space import Space

    b = ps.bonds
    r0 = ps.radius[b[:, 0]] + ps.radius[b[:, 1]]
    space = Space.of(scene)
    dx = space.displacement(scene.position[b[:, 0]], scene.position[b[:, 1]])
    return r0, np.linalg.norm(dx, axis=1)


BOND_LAWS = ("harmonic", "bpm")


def check(scene, bonds: str = "harmonic") -> PeerScene:
    """Map the scene (raises PeerUnsupported naming what LAMMPS cannot express exactly); ``bonds``
    picks the bond law (module docstring)."""
    if bonds not in BOND_LAWS:
        raise ValueError(f"bonds = {bonds!r}: must be one of {', '.join(BOND_LAWS)}")
    ps = map_scene(scene, NAME, viscous_damping=True)
    if len(np.unique(ps.mass)) > MAX_MASS_TYPES:
        raise PeerUnsupported(NAME, f"{len(np.unique(ps.mass))} distinct particle masses",
                              f"the adapter gives each distinct mass an atom type (masses set exactly), at most "
                              f"{MAX_MASS_TYPES}")
    if len(ps.bonds) and bonds == "bpm":
        r0, r = _bond_geometry(scene, ps)
        worst = int(np.argmax(np.abs(r - r0) / r0))
        if abs(r[worst] - r0[worst]) / r0[worst] > REST_TOLERANCE:
            raise PeerUnsupported(NAME, f"bond {worst} starts at separation {r[worst]:.17g}, not its rest length "
                                  f"R_i + R_j = {r0[worst]:.17g}",
                                  "bond_style bpm/spring takes a bond's rest length from its separation when it is "
                                  "first computed")
    if len(ps.bonds):
        r0 = _bond_geometry(scene, ps)[0]
        kinds = _bond_types(ps, r0, bonds)[0]
        if len(kinds) > MAX_BOND_TYPES:
            raise PeerUnsupported(NAME, f"more than {MAX_BOND_TYPES} distinct (rest length, r_break, colour) bond types",
                                  "one bond type each")
        breakable = kinds[np.isfinite(kinds[:, 1])]
        if bonds == "bpm" and len(np.unique(breakable[:, 0])) > 1:
            raise PeerUnsupported(NAME, "breakable bonds of unequal rest lengths",
                                  "the deck's guard against compressive breaks (bpm/spring breaks at |strain| > eps_c, "
                                  "ours in tension only) watches one rest length")
    return ps


def _bond_types(ps: PeerScene, r0: np.ndarray, bonds: str = "bpm"):
    """Distinct (r0, r_break, colour) rows and each bond's index into them; the colour (harmonic
    law, breakable bonds) is a greedy edge colouring, so no two bonds of one type share an atom."""
    rb = np.where(np.isfinite(ps.r_break), ps.r_break, np.inf)
    colour = np.zeros(len(r0))
    if bonds == "harmonic":
        used = [set() for _ in range(len(ps.x))]
        for k, (i, j) in enumerate(ps.bonds):
            if np.isfinite(rb[k]):
                c = next(c for c in range(len(ps.bonds) + 1) if c not in used[i] and c not in used[j])
                colour[k] = c
                used[i].add(c)
                used[j].add(c)
    kinds, inv = np.unique(np.stack([r0, rb, colour], axis=1), axis=0, return_inverse=True)
    return kinds[:, :2], np.asarray(inv).reshape(-1)


def _special_room(ps: PeerScene) -> int:
    """Room for each atom's special list: fix bond/break rebuilds a broken bond's atoms' lists with
    their 1-2, 1-3 and 1-4 neighbours, whatever the special weights, and does not check the size
    (too small a list overwrites the next atom's, which loses a bonded pair's exclusion): the
    largest count of atoms within three bonds of one atom."""
    from scipy import sparse

    n, b = len(ps.x), ps.bonds
    a = sparse.coo_matrix((np.ones(2 * len(b)), (np.r_[b[:, 0], b[:, 1]], np.r_[b[:, 1], b[:, 0]])), shape=(n, n))
    step = (sparse.identity(n, format="csr") + a.tocsr()).astype(bool).astype(np.int32)
    reach = step @ step @ step
    return int(max(np.diff(reach.indptr).max() - 1, 1))


def _fmt(v: float) -> str:
    return repr(float(v))


def _model(ps: PeerScene) -> str:
    """The granular contact model shared by pairs and walls."""
    if ps.zeta > 0:
        normal = f"hooke {_fmt(ps.kn)} {_fmt(math.exp(-ps.zeta * math.pi / math.sqrt(1 - ps.zeta**2)))}"
        damping = "damping coeff_restitution"
    else:
        normal, damping = f"hooke {_fmt(ps.kn)} 0.0", "damping velocity"
    tangential = (f"tangential linear_history {_fmt(ps.kt)} 0.0 {_fmt(ps.mu)}" if ps.mu > 0
                  else "tangential linear_nohistory 0.0 0.0")
    return f"{normal} {tangential} {damping}"


def write(scene, steps: int, record: Record, out: Path, ranks: int = 1, bonds: str = "harmonic") -> dict:
    ps = check(scene, bonds)
    out.mkdir(parents=True, exist_ok=True)
    n = len(ps.x)
    d = ps.dim
    plate_of, order, ids = plate_ordering(ps)  # ids[i] = LAMMPS ID of our particle i
    masses, ptype = np.unique(ps.mass, return_inverse=True)
    ptype = np.asarray(ptype).reshape(-1)
    n_types = len(masses)
    bonded = len(ps.bonds) > 0
    rmax = float(ps.radius.max())
    # ---- box: periodic axes as ours; open axes shrink-wrapped (m) around a generous start box
    bounds = box_bounds(ps)
    # ---- bonds: one type per distinct (rest length, r_break)
    guard_lines = []
    if bonded:
        r0, _ = _bond_geometry(scene, ps)
        kinds, btype = _bond_types(ps, r0, bonds)
        eps = [(rb / rr - 1.0) if np.isfinite(rb) else UNBREAKABLE for rr, rb in kinds]
    density = ps.mass / ((math.pi * ps.radius**2) if d == 2 else (4.0 / 3.0 * math.pi * ps.radius**3))
    (out / "lammps.data").write_text(
        data_file("LAMMPS data file written by lattice_solid.comparisons.lammps", ps, ids, order, ptype, density, bounds,
                  n_types, "bpm/sphere" if bonded else "sphere", ps.bonds if bonded else None,
                  btype if bonded else None, len(kinds) if bonded else 0))
    # ---- deck
    every = max(1, int(record.every))
    skin = max(0.1 * rmax, 1e-6)
    reach = 2 * rmax
    if bonded:
        finite = ps.r_break[np.isfinite(ps.r_break)]
        reach = max(reach, float(finite.max()) if len(finite) else 4 * rmax)
        if bonds == "harmonic" and len(finite):  # fix bond/break wants each atom's 1-3 partners as ghosts
            reach = 2 * reach
    model = _model(ps)
    launch = "OMP_NUM_THREADS=1 " + (f"mpirun -np {ranks} " if ranks > 1 else "")
    deck = [
        "# Generated by lattice_solid.comparisons.lammps.  Rerun by hand in this folder:",
        "#   " + launch + "lmp -in lammps.in -echo none -log lammps.log -screen none -nocite",
        "units lj", f"dimension {d}", "boundary " + " ".join(b[2] for b in bounds),
        "atom_style " + ("bpm/sphere" if bonded else "sphere"), "atom_modify map array sort 0 0",
        "newton off off" if bonded else "newton off",
        "processors 1 1 1" if ranks == 1 else ("processors * * 1" if d == 2 else "processors * * *"),
    ]
    if bonded:
        deck += ["# BPM: bonded pairs have no pair force (weight 0), all others full weight",
                 "special_bonds lj 0 1 1 coul 1 1 1"]
    deck += ["read_data lammps.data" + (f" extra/special/per/atom {_special_room(ps)}" if bonded else "")]
    harmonic = bonded and bonds == "harmonic"
    if harmonic:
        deck.append("bond_style harmonic")
    elif bonded:
        deck.append("bond_style bpm/spring smooth no store/local brk 1 id1 id2 time")
    for t, m in enumerate(masses):
        deck.append(f"set type {t + 1} mass {_fmt(m)}")
    for t, ((rr, rb), e) in enumerate(zip(kinds, eps) if bonded else ()):
        # harmonic: E = K (r - r0)^2, so K = k_b / 2 (exact) gives F = k_b (r - r0)
        deck.append(f"bond_coeff {t + 1} {_fmt(ps.k_bond / 2)} {_fmt(rr)}" if harmonic
                    else f"bond_coeff {t + 1} {_fmt(ps.k_bond)} {_fmt(e)} 0.0")
        if harmonic and np.isfinite(rb):
            deck.append(f"fix bb{t + 1} all bond/break 1 {t + 1} {_fmt(rb)}")
    deck += [f"neighbor {_fmt(skin)} bin", "neigh_modify delay 0 every 1 check yes",
             f"comm_modify vel yes cutoff {_fmt(reach + 2 * skin)}",
             "# contacts: F_n = k_n delta + dashpot, Cundall-Strack k_t capped at mu |F_n|",
             "pair_style granular", f"pair_coeff * * {model}", f"timestep {_fmt(ps.dt)}"]
    n_free = int(np.sum(plate_of == -1))
    deck.append("fix integr all nve")
    g = ps.gravity
    if np.any(g != 0):
        gm = float(np.linalg.norm(g))
        deck.append(f"fix gravi all gravity {_fmt(gm)} vector {_fmt(g[0] / gm)} {_fmt(g[1] / gm)} {_fmt(g[2] / gm)}")
    if ps.damping > 0:  # F = -gamma_T v with gamma_T = gamma m_T: our -gamma m v
        deck.append(f"fix visc all viscous {_fmt(ps.damping)} " + " ".join(f"scale {t + 1} {_fmt(m)}"
                                                                           for t, m in enumerate(masses)))
    for k, w in enumerate(ps.walls):
        plane = "xyz"[w["axis"]] + "plane"
        where = f"{_fmt(w['position'])} NULL" if w["sign"] > 0 else f"NULL {_fmt(w['position'])}"
        deck.append(f"fix wall{k} all wall/gran granular {model} {plane} {where}")
    thermo = ["step", "atoms"]
    start = n_free + 1
    for k, pl in enumerate(ps.plates):
        # the model's force on the plate is stored before the drive replaces it; velocity axes: force 0,
        # so nve keeps v = V and drifts x += dt V as ours; force axes: each atom the mean plus its share
        cnt = len(pl["index"])
        gname = f"plate{k}"
        fa = pl["force_axes"]
        deck += [f"group {gname} id <> {start} {start + cnt - 1}", f"fix sf{k} {gname} store/force",
                 f"compute fp{k} {gname} reduce sum f_sf{k}[1] f_sf{k}[2] f_sf{k}[3]"]
        if fa.any():
            ave = ["NULL" if not fa[a] else _fmt(pl["force"][a] / cnt) for a in range(3)]
            deck.append(f"fix ave{k} {gname} aveforce {' '.join(ave)}")
        if not fa[:d].all():
            deck.append(f"fix hold{k} {gname} setforce " + " ".join("NULL" if fa[a] else "0.0" for a in range(3)))
        thermo += [f"c_fp{k}[1]", f"c_fp{k}[2]", f"c_fp{k}[3]"]
        start += cnt
    if d == 2:
        deck.append("fix e2d all enforce2d")
    if bonded:
        deck += ["compute nb all nbond/atom", "compute nbsum all reduce sum c_nb", "variable bonds equal c_nbsum/2"]
        thermo.append("v_bonds")
        breakable = [(k, rr, e) for k, ((rr, rb), e) in enumerate(zip(kinds, eps)) if e < UNBREAKABLE]
        if breakable and harmonic:
            # the bond list after each step that broke one (the broken bonds are those it lost)
            fixes = [f"f_bb{k + 1}[1]" for k, _, _ in breakable]
            deck += ["variable quiet equal (" + "+".join(fixes) + ")==0",
                     "compute bpl all property/local batom1 batom2",
                     "dump blist all local 1 lammps_bonds.txt c_bpl[1] c_bpl[2]", "dump_modify blist skip v_quiet"]
            rbs = {float(rb) for rb in kinds[:, 1]}
            if len(rbs) == 1:  # every bond breakable at one r_break: an intact bond beyond it is a missed break
                guard_lines = ["# halt where an intact bond is longer than r_break (a break ours makes and LAMMPS did "
                               "not)", "compute bl all bond/local dist", "compute blmax all reduce max c_bl inputs local",
                               "variable blmax equal c_blmax", f"fix missed all halt 1 v_blmax > {_fmt(rbs.pop())} error hard message yes"]
                deck += guard_lines
        elif breakable:
            # ours breaks in tension only: stop before a compressed bond could reach BPM's |strain| > eps_c
            # ours breaks in tension only.  A bond's length changes in one drift by at most 2 dt U, U the
            # largest half-step speed |v| + dt/2 |F|/m: stop where a bond could reach BPM's compressive break
            rr, e = min(((rr, e) for _, rr, e in breakable), key=lambda t: t[1])
            limit = float(rr) * (1.0 - e)
            guard_lines = ["# halt where the next drift could compress a bond past |strain| = eps_c (ours breaks in "
                           "tension only)", "compute bl all bond/local dist", "compute blmin all reduce min c_bl inputs local",
                           f"variable u atom sqrt(vx*vx+vy*vy+vz*vz)+{_fmt(0.5 * ps.dt)}*sqrt(fx*fx+fy*fy+fz*fz)/mass",
                           "compute umax all reduce max v_u",
                           f"variable reach equal c_blmin-{_fmt(2.0 * ps.dt)}*c_umax",
                           f"fix guard all halt 1 v_reach < {_fmt(limit)} error hard message yes"]
            deck += guard_lines
        if not harmonic:
            deck += ["dump brk all local 1 lammps_broken.txt f_brk[1] f_brk[2] f_brk[3]",
                     "dump_modify brk header no format line \"%.17g %.17g %.17g\""]
    deck += [f"thermo_style custom {' '.join(thermo)}", f"thermo {every}",
             "thermo_modify format float %.17g norm no lost error",
             f"dump d all custom {every} lammps_dump.txt id x y z vx vy vz mass",
             "dump_modify d sort id format line \"%d" + " %.17g" * 7 + "\""]
    if record.contacts:
        deck += ["compute cpl all pair/local fx fy fz cutoff radius", "compute cpp all property/local patom1 patom2 cutoff radius",
                 f"dump dc all local {steps} lammps_contacts.txt c_cpp[1] c_cpp[2] c_cpl[1] c_cpl[2] c_cpl[3]",
                 "dump_modify dc format line \"%.17g %.17g %.17g %.17g %.17g\""]
    deck.append(f"run {steps}")
    if steps % every:
        deck += ["# the last step is not a multiple of the dump period: dump it with a zero-step run",
                 "dump_modify d every 1", "run 0"]
    (out / "lammps.in").write_text("\n".join(deck) + "\n")
    extra = [f"atom types: {n_types} by mass {masses.tolist()} (set type T mass m)",
             f"contact model (pairs and walls): {model}",
             "rotation: fix nve (omega never integrated, starts 0)"]
    if bonded:
        extra += [f"bond types: {len(kinds)}: (rest length, r_break, eps_c) "
                  + str([(float(rr), float(rb), float(e)) for (rr, rb), e in zip(kinds, eps)]),
                  ("bond_style harmonic, K = k_b / 2; fix bond/break 1 T r_break per breakable type (bonds coloured: "
                   "no two of a type share an atom)" if harmonic else "bond_style bpm/spring smooth no (w = 1), gamma 0")
                  + "; special_bonds lj 0 1 1 coul 1 1 1, newton bond off"]
        if guard_lines:
            extra.append(guard_lines[0].lstrip("# "))
    if ps.damping > 0:
        extra.append(f"global viscous damping: fix viscous {ps.damping!r} scaled by each type's mass")
    (out / "mapping.txt").write_text("\n".join(mapping_lines(ps, NAME) + extra
                                               + ["LAMMPS IDs: ours permuted (free particles, then each plate's block)"]) + "\n")
    return {"peer_scene": ps, "ids": ids, "order": order}


def _output_seconds(line: str):
    return float(line.split("|")[2]) if line.startswith("Output  |") else None  # the average over ranks


def launcher(ranks: int) -> list:
    if ranks < 1:
        raise ValueError(f"ranks = {ranks}: must be >= 1")
    if ranks == 1:
        return []
    from .common import PeerUnavailable, find_executable, mpirun_of
    mpirun = mpirun_of(find_executable(EXECUTABLE))
    if mpirun is None:
        raise PeerUnavailable(f"LAMMPS on {ranks} MPI ranks needs mpirun ({INSTALL} brings MPICH's)")
    return [mpirun, "-np", str(ranks)]


def run(scene, steps: int, record: Record, out: Path, timeout: float = 900.0, ranks: int = 1,
        bonds: str = "harmonic") -> Result:
    """Run the scene in LAMMPS for `steps` steps (one MPI rank unless `ranks`; ``bonds``: the bond law)."""
    from .common import PeerUnavailable, find_executable

    exe = find_executable(EXECUTABLE)
    if exe is None:
        raise PeerUnavailable(f"LAMMPS is not installed (no '{EXECUTABLE}' on PATH or beside the interpreter): {INSTALL}")
    if record.contacts and scene.params.friction != "none":
        raise PeerUnsupported(NAME, "contact forces recorded with friction",
                              "compute pair/local gives the central part of pair granular's force only")
    out = Path(out)
    for stale in ("lammps_dump.txt", "lammps_contacts.txt", "lammps_broken.txt", "lammps_bonds.txt", "lammps.log"):
        (out / stale).unlink(missing_ok=True)
    info = write(scene, steps, record, out, ranks=ranks, bonds=bonds)
    ps, ids = info["peer_scene"], info["ids"]
    n = len(ps.x)
    try:
        wall = run_process(launcher(ranks) + [exe, "-in", "lammps.in", "-echo", "none", "-log", "lammps.log",
                                              "-screen", "none", "-nocite"],
                           cwd=out, log=out / "lammps.stdout", timeout=timeout)
    except PeerRunError as exc:
        log = (out / "lammps.log").read_text(errors="replace") if (out / "lammps.log").exists() else ""
        if "Fix halt condition for fix-id guard" in log:
            raise PeerUnsupported(NAME, "a bond compressed towards its breaking strain",
                                  "bond_style bpm/spring breaks bonds at |strain| > eps_c, in compression too, while "
                                  "ours breaks them in tension only (the deck stopped where the next drift could "
                                  f"compress a bond past eps_c; deck in {out})") from None
        if "Fix halt condition for fix-id missed" in log:
            raise PeerRunError(f"LAMMPS left an intact bond longer than r_break after a step's breaks, a break ours "
                               f"makes in that step (deck in {out})") from None
        errors = [ln for ln in log.splitlines() if "ERROR" in ln]
        raise PeerRunError(f"{exc}\n" + "\n".join(errors[-5:])) from None
    log = (out / "lammps.log").read_text(errors="replace")
    if "ERROR" in log or not (out / "lammps_dump.txt").exists():
        tail = [ln for ln in log.splitlines() if "ERROR" in ln][-5:] or log.strip().splitlines()[-15:]
        raise PeerRunError(f"LAMMPS failed (deck in {out}); log tail:\n" + "\n".join(tail))
    want = record_steps(steps, record.every)
    X, V, M = read_frames(out / "lammps_dump.txt", want, ids, "LAMMPS", out)
    if not np.all(M == ps.mass):  # set type T mass m: exactly ours
        raise PeerRunError(f"LAMMPS masses differ from the scene's (largest relative difference "
                           f"{float(np.max(np.abs(M / ps.mass - 1))):.3g}; deck in {out})")
    rows, loop, outp = read_thermo(log, _output_seconds)
    plate_force = {}
    for k, pl in enumerate(ps.plates):
        f = np.array([rows[int(s)][2 + 3 * k: 5 + 3 * k] if int(s) in rows else [np.nan] * 3 for s in want])
        plate_force[pl["name"]] = ps.to_ours(f)  # stored before the drive
    bonds_intact, broken = None, None
    if len(ps.bonds):
        col = 2 + 3 * len(ps.plates)
        bonds_intact = np.array([int(round(rows[int(s)][col])) if int(s) in rows else -1 for s in want])
        inv = {int(v): k for k, v in enumerate(ids)}
        if bonds == "harmonic":
            broken = _broken_from_lists(out / "lammps_bonds.txt", ps, inv)
        else:
            text = (out / "lammps_broken.txt").read_text() if (out / "lammps_broken.txt").exists() else ""
            broken = sorted((int(float(t[2])), *sorted((inv[int(float(t[0]))], inv[int(float(t[1]))])))
                            for t in (ln.split() for ln in text.splitlines()) if len(t) == 3)
    res = Result(code="lammps", steps=want, time=want * ps.dt, position=ps.to_ours(X), velocity=ps.to_ours(V),
                 plate_force=plate_force, bonds_intact=bonds_intact, loop_seconds=loop - outp, wall_seconds=wall,
                 deck=out / "lammps.in", version=_version(log), mapping=mapping_lines(ps, NAME),
                 extra={"loop_seconds_with_output": loop, "output_seconds": outp, "broken": broken})
    if record.contacts:
        res.contacts = _read_contacts(out / "lammps_contacts.txt", ids, ps, steps)
    return res


def _broken_from_lists(path: Path, ps: PeerScene, inv: dict) -> list:
    """(step, i, j) of every broken bond (i < j, our indices), from the bond lists dumped after each
    step that broke one: the bonds missing from a list that the one before held."""
    intact = {tuple(sorted(map(int, b))) for b in ps.bonds}
    broken = []
    for step, rows in sorted(dump_blocks(path).items()):
        now = {tuple(sorted((inv[int(float(a))], inv[int(float(b))]))) for a, b in (ln.split() for ln in rows)}
        broken += [(step, i, j) for i, j in sorted(intact - now)]
        intact = now
    return broken


def _read_contacts(path: Path, ids, ps: PeerScene, step: int) -> dict:
    """Last-frame pair contacts (pairs closer than R_i + R_j), IDs back to our indices; pair/local
    writes the force on the first atom, the adapter reports the force on j."""
    inv = {int(v): k for k, v in enumerate(ids)}
    arr = np.array([[float(t) for t in ln.split()] for ln in dump_blocks(path).get(step, [])]).reshape(-1, 5)
    i = np.array([inv[int(float(a))] for a in arr[:, 0]], dtype=np.int64)
    j = np.array([inv[int(float(b))] for b in arr[:, 1]], dtype=np.int64)
    return {"i": i, "j": j, "force": ps.to_ours(-arr[:, 2:5])}


def _version(log: str) -> str:
    m = re.search(r"LAMMPS \(([^)]*)\)", log)
    return m.group(1) if m else "?"
