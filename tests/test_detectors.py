"""The detectors of the event catalogue (lattice_solid/detectors.py, ``lsm events --detect``) on
synthetic series with planted events: kinetic-energy bursts, bond-breaking bursts and a mix with
stress drops.  Each planted event is found, with its onset, end and size, and nothing else; events
that overlap in time are one catalogue row naming every detector that found it."""
import csv

import h5py
import numpy as np
import pytest

from lattice_solid.breaks import BrokenBonds
from lattice_solid.cli import main
from lattice_solid.detectors import EventsError, merge
from lattice_solid.events import detect
from lattice_solid.h5md import H5MDData, Series

EVERY = 10  # steps per frame; time = 0.1 step


def _data(frames, shear=None, kinetic=None, breaks=None, series=False):
    """An H5MDData with frames at steps 0, 10, ...: the top plate's force (-shear, 2), the kinetic
    energy, and the bonds that broke at the steps ``breaks``: in the broken-bond table, or only as
    the ``bonds_broken`` series (``series``)."""
    step = np.arange(frames) * EVERY
    obs = {}

    def put(name, value):
        obs[name] = Series(step, step * 0.1, np.asarray(value))

    if shear is not None:
        put("plate_force/top", np.stack([-shear, np.full(frames, 2.0)], axis=1))
    if kinetic is not None:
        put("kinetic", kinetic)
    data = H5MDData(observables=obs)
    if breaks is not None:
        breaks = np.sort(np.asarray(breaks, np.int64))
        put("bonds_broken", np.searchsorted(breaks, step, side="right"))
        if not series:
            k = len(breaks)
            data.broken_bonds = BrokenBonds(breaks, np.arange(k), np.zeros((k, 2), np.int64), np.zeros((k, 2)))
    return data


def _tent(n):
    """n weights rising to 1 at the middle frame and falling, none below 1 / (n // 2 + 1)."""
    c = n // 2
    return 1.0 - np.abs(np.arange(n) - c) / (c + 1.0)


def _kinetic_bursts(seed, frames=3000):
    """A kinetic energy 1 +- 0.01 (uniform noise: robust sigma 0.0074, threshold 5 sigma = 0.037)
    with 40 planted bursts on frames i .. i + L - 1 (L = 1 .. 7) of peak A = 0.8 .. 5 above it
    (every burst frame at least A / 4 = 0.2 above): onset i - 1, end i + L."""
    rng = np.random.default_rng(seed)
    first = np.sort(rng.choice(np.arange(20, frames - 20, 15), 40, replace=False))
    length = rng.integers(1, 8, len(first))
    peak = rng.uniform(0.8, 5.0, len(first))
    k = 1.0 + rng.uniform(-0.01, 0.01, frames)
    for i, n, a in zip(first, length, peak):
        k[i:i + n] += a * _tent(n)
    return k, first - 1, first + length, peak


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planted_kinetic_bursts(seed):
    k, onset, end, peak = _kinetic_bursts(seed)
    out = detect(_data(len(k), kinetic=k), detect=("kinetic",))
    ev = out["events"]
    assert [e.start_step for e in ev] == list(onset * EVERY)
    assert [e.end_step for e in ev] == list(end * EVERY)
    assert all(e.detectors == "kinetic" and e.complete for e in ev)
    # the size: the peak above the onset frame, the planted peak within the noise at both frames
    np.testing.assert_allclose([e.kinetic_peak for e in ev], peak, rtol=0, atol=0.02)
    np.testing.assert_allclose([e.duration for e in ev], (end - onset) * EVERY * 0.1, rtol=1e-12)
    assert abs(out["rule"]["kinetic"]["threshold"] - 5 * 1.4826 * 0.005) < 0.004


def test_kinetic_noise_alone_and_an_open_burst():
    rng = np.random.default_rng(9)
    k = 0.5 + rng.normal(0, 0.01, 2000)
    assert detect(_data(2000, kinetic=k), detect=("kinetic",))["events"] == []
    k[1990:] += 1.0                          # still going at the last frame
    ev = detect(_data(2000, kinetic=k), detect=("kinetic",))["events"]
    assert [(e.start_step, e.end_step, e.complete) for e in ev] == [(1989 * EVERY, 1999 * EVERY, False)]
    with pytest.raises(EventsError, match="kinetic: its noise sigma is 0.*--min-kinetic"):
        detect(_data(50, kinetic=np.ones(50)), detect=("kinetic",))


def _bond_bursts(seed, frames=2000):
    """30 planted bursts over L = 1 .. 4 frame intervals k .. k + L - 1, each interval breaking
    1 .. 5 bonds (at least 2 in all), and 40 lone breaks at least 3 intervals from any other
    break: with min_bonds 2 only the bursts count (onset k, end k + L, their bonds)."""
    rng = np.random.default_rng(seed)
    first = np.sort(rng.choice(np.arange(20, frames - 20, 25), 30, replace=False))
    length = rng.integers(1, 5, len(first))
    steps, sizes, busy = [], [], np.zeros(frames, bool)
    for k, n in zip(first, length):
        counts = rng.integers(1, 6, n)
        counts[0] += counts.sum() < 2
        for m, c in enumerate(counts):
            steps += list((k + m) * EVERY + rng.integers(1, EVERY + 1, c))   # in (s_k, s_(k+1)]
        sizes.append(int(counts.sum()))
        busy[k - 3:k + n + 3] = True
    free = rng.permutation(np.flatnonzero(~busy[10:frames - 10]) + 10)
    lone = []
    for k in free:
        if len(lone) == 40:
            break
        if all(abs(k - j) > 3 for j in lone):
            lone.append(k)
    steps += [k * EVERY + 5 for k in lone]
    return np.array(steps), first, first + length, np.array(sizes), np.sort(lone)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("series", [False, True])
def test_planted_bond_bursts(seed, series):
    """From the broken-bond table, or from the bonds_broken series alone: the same events."""
    breaks, onset, end, sizes, lone = _bond_bursts(seed)
    data = _data(2000, breaks=breaks, series=series)
    ev = detect(data, detect=("bonds",), min_bonds=2)["events"]
    assert [(e.start_step, e.end_step) for e in ev] == [(a * EVERY, b * EVERY) for a, b in zip(onset, end)]
    assert [e.bonds_broken for e in ev] == list(sizes)
    assert all(e.detectors == "bonds" for e in ev)
    # min_bonds 1 (the default): every lone break is an event of one bond too
    every = detect(data, detect=("bonds",))["events"]
    singles = sorted(e.start_step // EVERY for e in every if e.bonds_broken == 1 and e.start_step // EVERY in lone)
    assert len(every) == len(onset) + len(lone) and singles == list(lone)


def _mix(seed=0, frames=400):
    """Loading S by 1 per frame (noise +-0.2) with drops of 10 over the given frames; kinetic
    energy 1 +- 0.01 with bursts of 2 on the given frames; bonds broken in given intervals."""
    rng = np.random.default_rng(seed)
    slope = np.ones(frames - 1)
    for a, n in ((50, 2), (200, 3), (250, 1), (253, 2), (300, 2)):
        slope[a:a + n] = -10.0 / n                 # frames a+1 .. a+n go down
    s = 100.0 + np.concatenate([[0.0], np.cumsum(slope)]) + rng.uniform(-0.2, 0.2, frames)
    k = 1.0 + rng.uniform(-0.01, 0.01, frames)
    for first, last in ((51, 52), (101, 103), (251, 253)):
        k[first:last + 1] += 2.0
    breaks = [50 * EVERY + 3] * 3 + [150 * EVERY + 1] * 2 + [151 * EVERY + 9] * 2 + [299 * EVERY + 10] * 4
    return s, k, breaks


# (onset, end, detectors) of the mix: a drop with a burst and breaks at its onset; a kinetic
# burst alone; a bond burst alone; a drop alone; two drops joined by one kinetic burst that
# overlaps both; a bond burst that ends at the frame where a drop starts (no overlap: two rows)
MIX = [(50, 53, "stress+kinetic+bonds"), (100, 104, "kinetic"), (150, 152, "bonds"), (200, 203, "stress"),
       (250, 255, "stress+kinetic"), (299, 300, "bonds"), (300, 302, "stress")]


def test_mixed_detectors_merge_overlapping_events():
    s, k, breaks = _mix()
    out = detect(_data(len(s), shear=s, kinetic=k, breaks=breaks), detect=("stress", "kinetic", "bonds"))
    ev = out["events"]
    assert [(e.start_step // EVERY, e.end_step // EVERY, e.detectors) for e in ev] == MIX
    a, b = np.array([m[0] for m in MIX]), np.array([m[1] for m in MIX])
    np.testing.assert_allclose([e.shear_drop for e in ev], s[a] - s[b], rtol=0, atol=1e-12)
    assert [e.bonds_broken for e in ev] == [3, 0, 4, 0, 0, 4, 0]
    np.testing.assert_allclose([e.kinetic_peak for e in ev], [2, 2, 0, 0, 2, 0, 0], rtol=0, atol=0.02)
    # each detector alone finds its own parts, unmerged
    alone = {d: [(e.start_step // EVERY, e.end_step // EVERY) for e in
                 detect(_data(len(s), shear=s, kinetic=k, breaks=breaks), detect=(d,))["events"]]
             for d in ("stress", "kinetic", "bonds")}
    assert alone == {"stress": [(50, 52), (200, 203), (250, 251), (253, 255), (300, 302)],
                     "kinetic": [(50, 53), (100, 104), (250, 254)], "bonds": [(50, 51), (150, 152), (299, 300)]}


def test_merge_rule():
    assert merge({"stress": [(0, 4, True)], "bonds": [(4, 6, True)]}) == [(0, 4, True, "stress"), (4, 6, True, "bonds")]
    assert merge({"kinetic": [(2, 9, False)], "stress": [(1, 3, True), (5, 9, True)]}) == \
        [(1, 9, False, "stress+kinetic")]
    assert merge({"bonds": [(3, 4, True)], "kinetic": [(0, 8, True)]}) == [(0, 8, True, "kinetic+bonds")]


def _write_h5(path, s, k, breaks):
    n = len(s)
    with h5py.File(path, "w") as f:
        for name, value in (("plate_force/top", np.stack([-s, np.ones(n)], 1)), ("kinetic", k)):
            g = f.create_group(f"observables/{name}")
            g["step"], g["time"], g["value"] = np.arange(n) * EVERY, np.arange(n) * 1.0, value
        g = f.create_group("connectivity/broken_bonds")
        g["step"] = np.asarray(breaks, np.int64)
        g["bond"] = np.arange(len(breaks))
        g["particles"], g["position"] = np.zeros((len(breaks), 2), np.int64), np.zeros((len(breaks), 2))


def test_cli_detect(tmp_path, capsys):
    s, k, breaks = _mix()
    run = tmp_path / "run.h5"
    _write_h5(run, s, k, breaks)
    assert main(["events", str(run), "--detect", "stress,kinetic,bonds", "--out", str(tmp_path / "e.csv")]) == 0
    rows = list(csv.DictReader(open(tmp_path / "e.csv")))
    assert [(int(r["start_step"]) // EVERY, int(r["end_step"]) // EVERY, r["detectors"]) for r in rows] == MIX
    text = capsys.readouterr().out
    assert "7 events" in text and "kinetic  in    3" in text and "bonds    in    3" in text
    assert main(["events", str(run)]) == 0                      # the default: stress alone
    assert "5 events" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--detect", "stress,heat"], "--detect"),
    (["--detect", "kinetic,kinetic"], "must be distinct names among stress,kinetic,bonds"),
    (["--min-bonds", "0"], "must be >= 1"),
    (["--min-kinetic", "-1"], "must be >= 0"),
])
def test_cli_detect_bad_input(tmp_path, capsys, args, message):
    s, k, breaks = _mix()
    run = tmp_path / "run.h5"
    _write_h5(run, s, k, breaks)
    assert main(["events", str(run), "--out", str(tmp_path / "e.csv")] + args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]
