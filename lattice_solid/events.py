"""Slip events read off an H5MD run's recorded series (``lsm events``); nothing is rerun.

Detection (``lattice_solid.detectors`` states each rule, its thresholds and their defaults):
shear-force drops of the plate ``plate`` (default "top"; ``stress``), kinetic-energy bursts
(``kinetic``) and bond-breaking bursts (``bonds``), chosen by ``detect`` (default: stress
alone, the slip events the b-value is fitted to); the events the chosen detectors find are
merged into one catalogue entry where they overlap in time, and each entry names the
detectors that found it.  An event starts at its onset frame a (the last frame before it) and
ends at frame b (the first frame after it; ``complete`` false when it is still going at the
last frame).

Per event, each a change from frame a to frame b: start and end step and time, duration, shear
force drop S_a - S_b of the plate's |F_x| (peak minus trough for a stress event alone; NaN
without the plate's force), stress drop (force drop per unit fault length in 2D, per unit fault
area in 3D: the box edges across the shear plane), slip (below), the ledger's changes: elastic
energy released (potential at a minus at b), heat made (frictional heat plus viscous
dissipation), work of the plates, the kinetic energy's peak over a .. b above its value at a,
bonds broken (in the broken-bond table, else by the ``bonds_broken`` series), the location (the
centroid of the bonds broken and the particles heated by sliding in it,
``lattice_solid.locations``); the seismic moment proxy M0 = A * slip (rigidity 1 in model
units, A the fault length or area) and the magnitude M = (2/3) log10 M0; the detectors.

Slip.  Fault slip: the particles of the two largest bonded clusters at the first frame (the
blocks either side of the fault) that have a particle of the other block within 1.5 r0 (r0 the
mean particle diameter); the slip is the change, over the event, of the mean x of the upper
block's fault particles minus that of the lower block's, positions unwrapped across periodic
axes frame by frame.  Block slip: a file whose bonds join every particle into one cluster and
whose scene has walls (a block sliding on a fixed wall, pulled through a plate) has as slip the
change of the mean x of the block's particles that belong to no plate.  Both need the
positions (``--fields position``, the default) and bonds; without them, or when no particle of
one block is that near the other (a gouge layer between them), the slip is that of the plate
``plate`` along x (``plate_displacement``); ``rule["slip"]`` says which ("fault", "block",
"plate NAME" or "none").

The run's energy budget and heat flow (``lattice_solid.budget``): the fractions of the work done
on the model that went into heat, broken bonds, radiated kinetic energy and stored elastic
energy over the whole file, and the heat produced per unit fault length (area in 3D) and time
against the slip rate between frames, with the heat stress q / v, for the same slip.

Gutenberg-Richter: b = log10(e) / (mean(M) - Mc) over the events with M >= Mc (Aki 1965, the
maximum-likelihood estimator for continuous magnitudes), its standard error b / sqrt(n); Mc,
the completeness magnitude, defaults to the smallest magnitude; at least ``B_MIN_EVENTS``
events are needed.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from . import detectors as dt
from .budget import heat_flow, partition
from .detectors import DEFAULT_DETECT, MIN_BONDS, MIN_DROP, MIN_KINETIC, SIGMAS, EventsError
from .locations import locate

B_MIN_EVENTS = 10
SLIP_REACH = 1.5      # fault particles: a particle of the other block within SLIP_REACH r0


@dataclass
class Event:
    index: int
    start_step: int
    end_step: int
    start_time: float
    end_time: float
    duration: float
    shear_drop: float
    stress_drop: float
    slip: float
    elastic_release: float
    heat: float
    plate_work: float
    kinetic_peak: float
    bonds_broken: int
    moment: float
    magnitude: float
    complete: bool
    location_x: float
    location_y: float
    location_z: float      # NaN in 2D
    location_points: int   # broken bonds and heated particles it is the centroid of
    detectors: str         # those that found it, "+"-joined (lattice_solid.detectors)


def b_value(magnitudes, mc: float | None = None) -> dict:
    """Aki's maximum-likelihood b over the magnitudes >= mc (default: the smallest)."""
    m = np.asarray([x for x in magnitudes if np.isfinite(x)], float)
    if len(m) == 0:
        return {"b": None, "error": None, "n": 0, "mc": mc, "note": "no finite magnitudes"}
    mc = float(m.min()) if mc is None else float(mc)
    m = m[m >= mc]
    n = len(m)
    if n < B_MIN_EVENTS or not m.mean() > mc:
        return {"b": None, "error": None, "n": n, "mc": mc,
                "note": f"needs at least {B_MIN_EVENTS} events above Mc (has {n})"}
    b = math.log10(math.e) / (float(m.mean()) - mc)
    return {"b": b, "error": b / math.sqrt(n), "n": n, "mc": mc, "note": "Aki (1965) maximum likelihood"}


def _unwrapped_x(x: np.ndarray, periodic, edges) -> np.ndarray:
    """x (T, N) of positions (T, N, d), unwrapped along a periodic x: the minimum-image step of
    each particle between frames."""
    steps = np.diff(x[:, :, 0], axis=0)
    if periodic[0]:
        steps -= edges[0] * np.round(steps / edges[0])
    return x[0, :, 0] + np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(steps, axis=0)])


def _fault_slip(data, scene=None) -> tuple[np.ndarray | None, str]:
    """The fault's or the block's slip at each frame and which (module docstring), or (None, "none")
    without positions or blocks; ``scene``: the file's scene (plates, walls), or None."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from .geometry.pairs import build_pairs
    from .geometry.space import Space
    group = data.particles.get("all") or next(iter(data.particles.values()), {})
    pos = group.get("position") if group else None
    if pos is None or data.bonds is None or len(data.bonds) == 0:
        return None, "none"
    x = np.asarray(pos.value, float)
    n, dim = x.shape[1], x.shape[2]
    alive = data.bonds_intact.value[0] if data.bonds_intact is not None else np.ones(len(data.bonds), bool)
    b = data.bonds[alive]
    graph = coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n, n))
    count, label = connected_components(graph, directed=False)
    box = data.box
    periodic = box.periodic if box is not None and len(box.periodic) == dim else np.zeros(dim, bool)
    edges = np.asarray(box.edges, float).reshape(-1)[:dim] if box is not None and box.edges is not None \
        else np.ones(dim)
    if count == 1 and scene is not None and scene.walls:  # one block on a fixed wall
        free = np.ones(n, bool)
        for pl in scene.plates:
            free[np.asarray(pl.particles)] = False
        return (_unwrapped_x(x, periodic, edges)[:, free].mean(axis=1), "block") if free.any() else (None, "none")
    if count < 2:
        return None, "none"
    big = np.argsort(np.bincount(label))[::-1][:2]
    up = dim - 1
    space = Space(np.zeros(dim), np.where(periodic, edges, np.maximum(edges, 1.0)), periodic)
    radius = data.static.get("all", {}).get("radius")
    radius = np.full(n, 0.5) if radius is None else np.asarray(radius, float)
    r0 = 2.0 * float(radius.mean())
    i, j, _ = build_pairs(x[0], np.full(n, 0.5 * SLIP_REACH * r0), 0.0, space)
    cross = (label[i] != label[j]) & np.isin(label[i], big) & np.isin(label[j], big)
    near = np.zeros(n, bool)
    near[i[cross]] = near[j[cross]] = True
    blocks = [np.flatnonzero(near & (label == c)) for c in big]
    if any(len(p) == 0 for p in blocks):
        return None, "none"
    upper, lower = sorted(blocks, key=lambda p: -x[0, p, up].mean())
    ux = _unwrapped_x(x, periodic, edges)
    return ux[:, upper].mean(axis=1) - ux[:, lower].mean(axis=1), "fault"


def detect(data, plate: str = "top", detect=DEFAULT_DETECT, sigmas: float = SIGMAS, min_drop: float = MIN_DROP,
           min_kinetic: float = MIN_KINETIC, min_bonds: int = MIN_BONDS, scene=None) -> dict:
    """The catalogue of ``data`` (an H5MDData): {"rule", "events", "budget", "heat_flow"}.
    ``detect``: the detectors (``lattice_solid.detectors``), their thresholds as named there;
    ``scene``: the file's scene, for a block's slip (module docstring), or None."""
    obs = data.observables
    if "stress" in detect and f"plate_force/{plate}" not in obs:
        raise dt.no_plate(obs, plate)
    key = next((k for k in (f"plate_force/{plate}", "kinetic", "bonds_broken") if k in obs), None)
    if key is None:
        raise EventsError(f"the file has none of the observables plate_force/{plate}, kinetic, bonds_broken")
    step, time = np.asarray(obs[key].step), np.asarray(obs[key].time, float)
    if len(step) < 3:
        raise EventsError(f"{key} has {len(step)} frames: at least 3 are needed")
    found, rules = dt.find(data, step, plate, detect, sigmas, min_drop, min_kinetic, min_bonds)
    force = dt.frame_series(obs, f"plate_force/{plate}", step)
    s = np.abs(np.asarray(force.value, float)[:, 0]) if force is not None else np.full(len(step), np.nan)
    rule = {"detect": list(detect), "sigmas": sigmas, "frames": len(step), **rules,
            "merge": "events of the detectors that overlap in time (a < b of the one before) are one"}
    box = data.box
    edges = np.asarray(box.edges, float).reshape(-1)[:box.dimension] if box is not None and box.edges is not None \
        else None
    area = float(np.prod(edges[:-1])) if edges is not None else float("nan")
    slip_series, slip_of = _fault_slip(data, scene)
    if slip_series is None and f"plate_displacement/{plate}" in obs:  # (no fault particles: a gouge layer)
        slip_series, slip_of = np.asarray(obs[f"plate_displacement/{plate}"].value, float)[:, 0], f"plate {plate}"
    if slip_series is None:
        slip_series, slip_of = np.full(len(step), np.nan), "none"

    def ledger(name):
        return np.asarray(obs[name].value, float) if name in obs else np.full(len(step), np.nan)

    pot, kin = ledger("potential"), ledger("kinetic")
    heat = ledger("heat") + (ledger("dissipated") if "dissipated" in obs else 0.0)
    work = ledger("plate_work")
    broken, _ = dt.broken_up_to(data, step)
    events = []
    for k, (a, b, complete, by) in enumerate(dt.merge(found)):
        slip = abs(float(slip_series[b] - slip_series[a]))
        moment = area * slip
        where, points = locate(data, a, b, step)
        where = [float(c) for c in where] + [float("nan")] * (3 - len(where))
        events.append(Event(
            k, int(step[a]), int(step[b]), float(time[a]), float(time[b]), float(time[b] - time[a]),
            float(s[a] - s[b]), float((s[a] - s[b]) / area), slip, float(pot[a] - pot[b]),
            float(heat[b] - heat[a]), float(work[b] - work[a]), float(np.max(kin[a:b + 1]) - kin[a]),
            int(broken[b] - broken[a]) if broken is not None else 0, moment,
            float(2.0 / 3.0 * math.log10(moment)) if moment > 0 else float("nan"), complete, *where, points, by))
    rule["slip"] = slip_of
    flow = heat_flow(time, ledger("heat"), slip_series, area)
    flow["slip_of"] = slip_of
    return {"rule": rule, "events": events, "budget": partition(obs) if "total" in obs else None, "heat_flow": flow}


def catalogue(path, plate: str = "top", mc: float | None = None, **options) -> dict:
    """``detect`` on the H5MD file at ``path`` (``options``: its keywords), with the scene the file
    holds, plus the Gutenberg-Richter fit."""
    import h5py

    from .checkpoint import stored_scene
    from .h5md import read_h5md
    try:
        data = read_h5md(path)
        with h5py.File(path, "r", locking=False) as f:
            scene = stored_scene(f)
    except OSError as exc:
        raise EventsError(f"{path}: not a readable HDF5 file ({exc})") from None
    out = detect(data, plate, scene=scene, **options)
    out["b_value"] = b_value([e.magnitude for e in out["events"]], mc)
    return out


COLUMNS = [f.name for f in fields(Event)]


def write(out: dict, path) -> None:
    """The catalogue as CSV (the events, one row each) or JSON (rule, events, b_value), by suffix."""
    path = str(path)
    if path.endswith(".json"):
        flow = {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in out["heat_flow"].items()}
        doc = {"rule": out["rule"], "b_value": out["b_value"], "budget": out["budget"], "heat_flow": flow,
               "events": [asdict(e) for e in out["events"]]}
        with open(path, "w") as f:
            json.dump(doc, f, indent=1, allow_nan=True)
            f.write("\n")
        return
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for e in out["events"]:
            w.writerow([repr(v) if isinstance(v, float) else v for v in asdict(e).values()])


def summary(out: dict) -> list[str]:
    ev = out["events"]
    r = out["rule"]
    lines = [f"{len(ev)} events in {r['frames']} frames"]
    for name in r["detect"]:
        d, n = r[name], sum(name in e.detectors.split("+") for e in ev)
        limit = f"noise sigma {d['noise_sigma']:.3g}, hysteresis {d['hysteresis']:.3g}" if name == "stress" else \
            f"baseline {d['baseline']:.3g}, threshold {d['threshold']:.3g}" if name == "kinetic" else \
            f"background {d['background_rate']:.3g} per frame, at least {d['min_bonds']} bonds"
        lines.append(f"{name:<8} in {n:>4}: {d['signal']} ({limit})")
    drops = [e.shear_drop for e in ev if np.isfinite(e.shear_drop)]
    if drops:
        lines.append(f"shear force drop {min(drops):.3g} .. {max(drops):.3g}")
    if ev:
        slips = [e.slip for e in ev if np.isfinite(e.slip)]
        if slips:
            lines.append(f"slip ({r.get('slip', 'fault')})".ljust(17) + f"{min(slips):.3g} .. {max(slips):.3g}")
    bud = out.get("budget")
    if bud is not None and bud["fractions"] is not None:
        f = bud["fractions"]
        lines.append(f"work done        {bud['work']:.4g}: heat {f['heat']:.1%}, broken bonds {f['bonds']:.1%}, "
                     f"radiated {f['radiated']:.1%}, stored {f['stored']:.1%} (residual {f['residual']:.1e})")
    flow = out.get("heat_flow")
    if flow is not None and np.isfinite(flow["heat_stress"]):
        lines.append(f"heat flow        {np.mean(flow['heat_flow']):.3g} per unit fault size and time at mean slip "
                     f"rate {np.mean(flow['slip_rate']):.3g} ({flow['slip_of']} slip); heat stress q/v "
                     f"{flow['heat_stress']:.3g}")
    b = out["b_value"]
    lines.append(f"b-value          {b['b']:.3g} +- {b['error']:.2g} (n = {b['n']}, Mc = {b['mc']:.3g})"
                 if b["b"] is not None else f"b-value          none: {b['note']}")
    return lines
