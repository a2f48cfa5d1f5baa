"""Slip events read off an H5MD run's recorded series (``lsm events``); nothing is rerun.

The detection rule (peak-to-trough segmentation with hysteresis, a "zigzag"):

- the shear signal S_i = |F_x| of the plate ``plate`` (default "top"; the observable
  ``plate_force/<plate>``, component 0, the shear direction) at each recorded frame i;
- its noise sigma = 1.4826 MAD(dS), the robust standard deviation of the frame-to-frame
  increments dS_i = S_{i+1} - S_i (loading increments are alike, slips are outliers);
- the hysteresis h = max(sigmas * sigma, min_drop), defaults sigmas = 5 and min_drop = 0 (a
  force: the smallest drop that counts; a noiseless signal, sigma = 0, needs one);
- a peak is the highest S since the last trough, confirmed once S has fallen h below it; the
  trough that follows is the lowest S before S rises h above it again.  Each peak -> trough
  leg is one event: it starts at the peak's frame (the last frame before the shear force drops)
  and ends at the trough's (where the slip stops and reloading starts).  A leg still falling
  at the end of the file ends at its lowest frame so far (``complete`` false).

Per event: start and end step and time, duration, shear force drop S_peak - S_trough, stress
drop (force drop per unit fault length in 2D, per unit fault area in 3D: the box edges across
the shear plane), slip (the mean fault slip, below), the ledger's changes over the event:
elastic energy released (potential at the peak minus at the trough), heat made (frictional
heat plus viscous dissipation), work of the plates, the kinetic energy's peak above its value
at onset, bonds broken, the location (the centroid of the bonds broken and the particles heated by
sliding in it, ``lattice_solid.locations``); the seismic moment proxy M0 = A * slip (rigidity 1 in model units, A
the fault length or area) and the magnitude M = (2/3) log10 M0.

Mean fault slip: the particles of the two largest bonded clusters at the first frame (the
blocks either side of the fault) that have a particle of the other block within 1.5 r0 (r0 the
mean particle diameter); the slip is the change, over the event, of the mean x of the upper
block's fault particles minus that of the lower block's, positions unwrapped across periodic
axes frame by frame.  It needs the positions (``--fields position``, the default) and bonds;
without them, or when no particle of one block is that near the other (a gouge layer between
them), the slip is that of the plate ``plate`` along x (``plate_displacement``); ``rule["slip"]``
says which.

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

from .budget import heat_flow, partition
from .locations import locate

SIGMAS = 5.0
MIN_DROP = 0.0
B_MIN_EVENTS = 10
SLIP_REACH = 1.5      # fault particles: a particle of the other block within SLIP_REACH r0


class EventsError(ValueError):
    """The file lacks what detection needs (one line for ``lsm events``)."""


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


def noise_sigma(s: np.ndarray) -> float:
    """1.4826 times the median absolute deviation of the increments of ``s``."""
    d = np.diff(np.asarray(s, float))
    if len(d) == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(d - np.median(d))))


def zigzag(s: np.ndarray, h: float) -> list[tuple[int, int, bool]]:
    """The (peak, trough, complete) frame indices of each drop of ``s`` by at least ``h`` (> 0)."""
    s = np.asarray(s, float)
    legs, hi, lo, falling = [], 0, 0, False
    for i in range(1, len(s)):
        if not falling:
            if s[i] > s[hi]:
                hi = i
            elif s[hi] - s[i] >= h:
                falling, lo = True, i
        else:
            if s[i] < s[lo]:
                lo = i
            elif s[i] - s[lo] >= h:
                legs.append((hi, lo, True))
                falling, hi = False, i
    if falling:
        legs.append((hi, lo, False))
    return legs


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


def _fault_slip(data) -> np.ndarray | None:
    """The mean fault slip at each frame (module docstring), or None without positions or blocks."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from .geometry.pairs import build_pairs
    from .geometry.space import Space
    group = data.particles.get("all") or next(iter(data.particles.values()), {})
    pos = group.get("position") if group else None
    if pos is None or data.bonds is None or len(data.bonds) == 0:
        return None
    x = np.asarray(pos.value, float)
    n, dim = x.shape[1], x.shape[2]
    alive = data.bonds_intact.value[0] if data.bonds_intact is not None else np.ones(len(data.bonds), bool)
    b = data.bonds[alive]
    graph = coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n, n))
    count, label = connected_components(graph, directed=False)
    if count < 2:
        return None
    big = np.argsort(np.bincount(label))[::-1][:2]
    up = dim - 1
    box = data.box
    periodic = box.periodic if box is not None and len(box.periodic) == dim else np.zeros(dim, bool)
    edges = np.asarray(box.edges, float).reshape(-1)[:dim] if box is not None and box.edges is not None \
        else np.ones(dim)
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
        return None
    upper, lower = sorted(blocks, key=lambda p: -x[0, p, up].mean())
    # unwrap x along a periodic axis: the minimum-image step of each particle between frames
    steps = np.diff(x[:, :, 0], axis=0)
    if periodic[0]:
        steps -= edges[0] * np.round(steps / edges[0])
    ux = x[0, :, 0] + np.concatenate([np.zeros((1, n)), np.cumsum(steps, axis=0)])
    return ux[:, upper].mean(axis=1) - ux[:, lower].mean(axis=1)


def detect(data, plate: str = "top", sigmas: float = SIGMAS, min_drop: float = MIN_DROP) -> dict:
    """The catalogue of ``data`` (an H5MDData): {"rule", "events", "b_value"}."""
    obs = data.observables
    key = f"plate_force/{plate}"
    if key not in obs:
        have = sorted(k.split("/", 1)[1] for k in obs if k.startswith("plate_force/"))
        raise EventsError(f"the file has no observable {key} (plates recorded: {', '.join(have) or 'none'})")
    series = obs[key]
    s = np.abs(np.asarray(series.value, float)[:, 0])
    step, time = np.asarray(series.step), np.asarray(series.time, float)
    if len(s) < 3:
        raise EventsError(f"{key} has {len(s)} frames: at least 3 are needed")
    sigma = noise_sigma(s)
    h = max(sigmas * sigma, min_drop)
    if not h > 0:
        raise EventsError(f"{key}: its noise sigma is {sigma:g}, so the threshold is 0: give a smallest drop (--min-drop)")
    rule = {"signal": f"|{key}[x]|", "noise_sigma": sigma, "sigmas": sigmas, "min_drop": min_drop,
            "hysteresis": h, "frames": len(s)}
    events = []
    dim = series.value.shape[1]
    box = data.box
    edges = np.asarray(box.edges, float).reshape(-1)[:dim] if box is not None and box.edges is not None else None
    area = float(np.prod(edges[:-1])) if edges is not None else float("nan")
    slip_series, slip_of = _fault_slip(data), "fault"
    if slip_series is None and f"plate_displacement/{plate}" in obs:  # (no fault particles: a gouge layer)
        slip_series, slip_of = np.asarray(obs[f"plate_displacement/{plate}"].value, float)[:, 0], f"plate {plate}"
    if slip_series is None:
        slip_series, slip_of = np.full(len(s), np.nan), "none"

    def ledger(name):
        return np.asarray(obs[name].value, float) if name in obs else np.full(len(s), np.nan)

    pot, kin = ledger("potential"), ledger("kinetic")
    heat = ledger("heat") + (ledger("dissipated") if "dissipated" in obs else 0.0)
    work, broken = ledger("plate_work"), ledger("bonds_broken")
    for k, (a, b, complete) in enumerate(zigzag(s, h)):
        slip = abs(float(slip_series[b] - slip_series[a]))
        moment = area * slip
        where, points = locate(data, a, b, step)
        where = [float(c) for c in where] + [float("nan")] * (3 - len(where))
        events.append(Event(
            k, int(step[a]), int(step[b]), float(time[a]), float(time[b]), float(time[b] - time[a]),
            float(s[a] - s[b]), float((s[a] - s[b]) / area), slip, float(pot[a] - pot[b]),
            float(heat[b] - heat[a]), float(work[b] - work[a]), float(np.max(kin[a:b + 1]) - kin[a]),
            int(broken[b] - broken[a]) if np.isfinite(broken[b] - broken[a]) else 0, moment,
            float(2.0 / 3.0 * math.log10(moment)) if moment > 0 else float("nan"), complete, *where, points))
    rule["slip"] = slip_of
    flow = heat_flow(time, ledger("heat"), slip_series, area)
    flow["slip_of"] = slip_of
    return {"rule": rule, "events": events, "budget": partition(obs) if "total" in obs else None, "heat_flow": flow}


def catalogue(path, plate: str = "top", sigmas: float = SIGMAS, min_drop: float = MIN_DROP,
              mc: float | None = None) -> dict:
    """``detect`` on the H5MD file at ``path``, plus the Gutenberg-Richter fit."""
    from .h5md import read_h5md
    try:
        data = read_h5md(path)
    except OSError as exc:
        raise EventsError(f"{path}: not a readable HDF5 file ({exc})") from None
    out = detect(data, plate, sigmas, min_drop)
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
    lines = [f"{len(ev)} events in {r['frames']} frames ({r['signal']}: noise sigma {r['noise_sigma']:.3g}, "
             f"hysteresis {r['hysteresis']:.3g})"]
    if ev:
        drops = [e.shear_drop for e in ev]
        lines.append(f"shear force drop {min(drops):.3g} .. {max(drops):.3g}")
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
