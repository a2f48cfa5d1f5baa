"""The slip-event detectors of ``lsm events --detect`` and how their findings merge into one
catalogue; each reads one recorded series of an H5MD run (nothing is rerun).

Every detector sees its signal at the file's frames i = 0 .. T-1 (steps s_i, times t_i) and
returns intervals (a, b, complete) of frames, a < b: a is the last frame before the event (its
onset) and b the first frame after it (its end); an event still going at the last frame ends
there with ``complete`` false.  The noise of a signal is robust: sigma = 1.4826 MAD, the
median absolute deviation scaled to the standard deviation of Gaussian noise, so the events
themselves (outliers) do not raise it.  ``sigmas`` (default ``SIGMAS`` = 5) is shared.

- ``stress``: S_i = |F_x| of the plate's force (``plate_force/<plate>``, units k r0), noise
  sigma of its increments S_(i+1) - S_i (the loading increments are alike, slips are outliers),
  hysteresis h = max(sigmas sigma, min_drop), default min_drop = 0 (a noiseless signal needs
  one); an event is a peak -> trough leg of the zigzag with hysteresis h (``zigzag``): a is the
  peak (the last frame before S falls), b the trough (the lowest S before it rises h again).
- ``kinetic``: K_i, the kinetic energy (observable ``kinetic``, units k r0^2), baseline
  K_0 = median(K) and noise sigma = 1.4826 MAD(K) (the run is at rest or steadily driven most
  of the time), threshold h = max(sigmas sigma, min_kinetic), default min_kinetic = 0 (a
  noiseless signal needs one); a burst is a maximal run of frames i .. j with K - K_0 > h:
  a = i - 1 (the last quiet frame; 0 when the run starts at frame 0), b = j + 1 (the first quiet
  frame again).  The baseline is one number for the whole file: the waves of a run's start (the plates
  setting the blocks in motion) and a slow drift of the quiet level exceed it too, and are
  found as bursts (``examples/fault2d_stickslip.toml``: three in its first 3000 steps).
- ``bonds``: n_k, the bonds broken in (s_k, s_(k+1)] (counted in the broken-bond table
  ``connectivity/broken_bonds``, else from the observable ``bonds_broken``), background rate
  r = median(n) + sigmas 1.4826 MAD(n) (0 when most frame intervals break no bond); a burst is
  a maximal run of intervals k .. l with n > r that breaks at least min_bonds bonds in all
  (default 1: one bond breaking in a quiet run counts): a = k, b = l + 1.

Merging (``merge``): the intervals of every detector, ordered by onset, form one event while
they overlap in time: an interval joins the event before it when its onset comes before that
event's end (a < b_event; sharing only the end frame does not join).  The event spans the
smallest onset to the largest end of its members, is complete when its last-ending member is,
and records the detectors that found it ("stress+kinetic").  Two events of one detector never
overlap, so a single detector's events pass unchanged.
"""
from __future__ import annotations

import numpy as np

DETECTORS = ("stress", "kinetic", "bonds")
DEFAULT_DETECT = ("stress",)
SIGMAS = 5.0
MIN_DROP = 0.0
MIN_KINETIC = 0.0
MIN_BONDS = 1


def robust_sigma(x) -> float:
    """1.4826 times the median absolute deviation of ``x`` (0 for no values)."""
    x = np.asarray(x, float)
    if len(x) == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def noise_sigma(s) -> float:
    """The robust sigma of the increments of ``s``."""
    return robust_sigma(np.diff(np.asarray(s, float)))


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


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The (first, last) indices of each maximal run of True in ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(i), int(j) - 1) for i, j in zip(edges[0::2], edges[1::2])]


def kinetic_bursts(k: np.ndarray, h: float) -> list[tuple[int, int, bool]]:
    """The (a, b, complete) intervals of the runs of K - median(K) > h (module docstring)."""
    k = np.asarray(k, float)
    last = len(k) - 1
    return [(max(i - 1, 0), min(j + 1, last), j < last) for i, j in runs(k - np.median(k) > h)]


def bond_bursts(counts: np.ndarray, rate: float, min_bonds: int) -> list[tuple[int, int, bool]]:
    """The (a, b, complete) intervals of the runs of per-interval counts n > rate that break at
    least ``min_bonds`` bonds in all (module docstring); ``counts`` (T-1,) per frame interval."""
    n = np.asarray(counts)
    return [(i, j + 1, True) for i, j in runs(n > rate) if n[i:j + 1].sum() >= min_bonds]


def merge(found: dict) -> list[tuple[int, int, bool, str]]:
    """``found``: detector name -> its (a, b, complete) intervals.  The merged events (a, b,
    complete, "name+name") in time order (module docstring)."""
    order = {name: r for r, name in enumerate(DETECTORS)}
    items = sorted((a, b, c, name) for name, legs in found.items() for a, b, c in legs)
    events: list[list] = []
    for a, b, c, name in items:
        if events and a < events[-1][1]:
            ev = events[-1]
            if b >= ev[1]:
                ev[1], ev[2] = b, c if b > ev[1] else ev[2] and c
            ev[3].add(name)
        else:
            events.append([a, b, c, {name}])
    return [(a, b, c, "+".join(sorted(names, key=order.get))) for a, b, c, names in events]


class EventsError(ValueError):
    """The file lacks what detection needs, or a threshold is 0 (one line for ``lsm events``)."""


def no_plate(obs: dict, plate: str) -> EventsError:
    """The error for a file without the force of the plate ``plate``."""
    have = sorted(k.split("/", 1)[1] for k in obs if k.startswith("plate_force/"))
    return EventsError(f"the file has no observable plate_force/{plate} (plates recorded: {', '.join(have) or 'none'})")


def frame_series(obs: dict, key: str, steps: np.ndarray):
    """The observable ``key`` (a Series) when the file has it, None otherwise; it must have been
    recorded at the frames ``steps``."""
    if key not in obs:
        return None
    s = obs[key]
    if len(s.step) != len(steps) or np.any(np.asarray(s.step) != steps):
        raise EventsError(f"observable {key} has {len(s.step)} frames, not the {len(steps)} of the file's other "
                          "series: detection needs every signal at the same frames")
    return s


def broken_up_to(data, steps: np.ndarray) -> tuple[np.ndarray | None, str]:
    """The number of bonds broken at or before each frame's step (the rows of the broken-bond table
    with step <= s_i, else the ``bonds_broken`` series) and which of the two; (None, "") without
    either."""
    table = data.broken_bonds
    if table is not None:
        return np.searchsorted(np.sort(np.asarray(table.step)), steps, side="right"), "connectivity/broken_bonds"
    series = frame_series(data.observables, "bonds_broken", steps)
    if series is not None:
        return np.asarray(series.value, np.int64), "bonds_broken"
    return None, ""


def _threshold(signal: str, sigma: float, sigmas: float, floor: float, option: str) -> float:
    """max(sigmas sigma, floor), refused when 0 (a noiseless signal without a floor)."""
    h = max(sigmas * sigma, floor)
    if not h > 0:
        raise EventsError(f"{signal}: its noise sigma is {sigma:g}, so the threshold is 0: give {option}")
    return h


def find(data, steps: np.ndarray, plate: str, detect, sigmas: float = SIGMAS, min_drop: float = MIN_DROP,
         min_kinetic: float = MIN_KINETIC, min_bonds: int = MIN_BONDS) -> tuple[dict, dict]:
    """Each chosen detector's intervals on the frames ``steps`` of ``data`` (an H5MDData), and its
    rule with the thresholds it used (module docstring): ({name: [(a, b, complete)]}, {name: rule})."""
    obs = data.observables
    found, rules = {}, {}
    for name in detect:
        if name == "stress":
            key = f"plate_force/{plate}"
            series = frame_series(obs, key, steps)
            if series is None:
                raise no_plate(obs, plate)
            s = np.abs(np.asarray(series.value, float)[:, 0])
            sigma = noise_sigma(s)
            h = _threshold(key, sigma, sigmas, min_drop, "a smallest drop (--min-drop)")
            found[name] = zigzag(s, h)
            rules[name] = {"signal": f"|{key}[x]|", "noise_sigma": sigma, "min_drop": min_drop, "hysteresis": h}
        elif name == "kinetic":
            series = frame_series(obs, "kinetic", steps)
            if series is None:
                raise EventsError("the file has no observable kinetic (the kinetic energy the kinetic detector reads)")
            k = np.asarray(series.value, float)
            sigma = robust_sigma(k)
            h = _threshold("kinetic", sigma, sigmas, min_kinetic, "a smallest burst (--min-kinetic)")
            found[name] = kinetic_bursts(k, h)
            rules[name] = {"signal": "kinetic", "baseline": float(np.median(k)), "noise_sigma": sigma,
                           "min_kinetic": min_kinetic, "threshold": h}
        elif name == "bonds":
            broken, source = broken_up_to(data, steps)
            if broken is None:
                raise EventsError("the file has neither the broken-bond table connectivity/broken_bonds nor the "
                                  "observable bonds_broken (what the bonds detector reads)")
            n = np.diff(broken)
            rate = float(np.median(n) + sigmas * robust_sigma(n))
            found[name] = bond_bursts(n, rate, min_bonds)
            rules[name] = {"signal": source, "background_rate": rate, "min_bonds": min_bonds}
        else:
            raise EventsError(f"--detect = {name!r}: must be among {', '.join(DETECTORS)}")
    return found, rules
