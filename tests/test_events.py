"""The slip-event catalogue (lattice_solid/events.py, ``lsm events``): planted stress drops in a
synthetic series are found exactly, and no other; Aki's b-value recovers a known b within its
stated error; a short run of the stick-slip example has events; bad input is one line, exit 2,
no file."""
import csv
import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from lattice_solid.cli import main
from lattice_solid.detectors import zigzag
from lattice_solid.events import b_value, detect
from lattice_solid.h5md import H5MDData, Series

ROOT = Path(__file__).resolve().parents[1]


def _planted(seed=0, frames=2000):
    """A sawtooth: loading by 1 per frame with uniform noise of +-0.2 (so loading rises every
    frame), and drops of planted sizes (3 .. 60) over 1 to 4 frames at planted frames."""
    rng = np.random.default_rng(seed)
    starts = np.sort(rng.choice(np.arange(20, frames - 20, 12), 60, replace=False))
    lengths = rng.integers(1, 5, len(starts))
    sizes = 3.0 + rng.exponential(10.0, len(starts))
    slope = np.ones(frames - 1)
    for a, m, d in zip(starts, lengths, sizes):
        slope[a:a + m] = -d / m                    # the drop: frames a+1 .. a+m go down
    s = 100.0 + np.concatenate([[0.0], np.cumsum(slope)]) + rng.uniform(-0.2, 0.2, frames)
    return s, starts, starts + lengths


def _data(s, extra=None):
    n = len(s)
    step = np.arange(n) * 10
    time = step * 0.1

    def ser(v):
        return Series(step, time, np.asarray(v))

    obs = {"plate_force/top": ser(np.stack([-s, np.full(n, 2.0)], axis=1)),
           "potential": ser(0.01 * s**2), "kinetic": ser(np.zeros(n)), "heat": ser(np.arange(n) * 1e-3),
           "dissipated": ser(np.zeros(n)), "plate_work": ser(np.zeros(n)), "bonds_broken": ser(np.zeros(n, int))}
    obs.update(extra or {})
    return H5MDData(observables=obs)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planted_drops_are_found_exactly(seed):
    s, starts, ends = _planted(seed)
    out = detect(_data(s))
    ev = out["events"]
    assert [e.start_step for e in ev] == list(starts * 10)
    assert [e.end_step for e in ev] == list(ends * 10)
    np.testing.assert_allclose([e.shear_drop for e in ev], s[starts] - s[ends], rtol=0, atol=1e-12)
    np.testing.assert_allclose([e.elastic_release for e in ev], 0.01 * (s[starts]**2 - s[ends]**2), rtol=1e-12)
    np.testing.assert_allclose([e.duration for e in ev], (ends - starts) * 1.0, rtol=1e-12)
    assert all(e.complete for e in ev)


def test_without_positions_the_slip_is_the_plates():
    """No positions (or no fault particles): each event's slip is the change of the top plate's
    displacement along x over the event, and the rule says so."""
    s, starts, ends = _planted(4)
    n = len(s)
    u = np.cumsum(np.random.default_rng(5).uniform(0.0, 0.3, n))
    data = _data(s, {"plate_displacement/top": Series(np.arange(n) * 10, np.arange(n) * 1.0,
                                                      np.stack([u, np.zeros(n)], axis=1))})
    out = detect(data)
    assert out["rule"]["slip"] == "plate top" and out["heat_flow"]["slip_of"] == "plate top"
    np.testing.assert_allclose([e.slip for e in out["events"]], u[ends] - u[starts], rtol=1e-12)
    assert detect(_data(s))["rule"]["slip"] == "none"


def test_location_is_the_centroid_of_the_breaks_and_the_heated_particles():
    """An event from frame 100 to frame 104 (steps 1000 .. 1040): the bonds that broke at steps
    1010 and 1040 count, those at 1000 and 1050 do not; particles 1 and 3 got warmer over it.
    Along the periodic x (L = 10) points at 9.5 and 0.5 meet at 0, not at 5."""
    from lattice_solid.breaks import BrokenBonds
    from lattice_solid.h5md import BoxInfo
    from lattice_solid.locations import centroid, locate
    n_frames, steps = 200, np.arange(200) * 10
    time = steps * 0.1
    pos = np.zeros((n_frames, 4, 2))
    pos[:, :, 0], pos[:, :, 1] = [0.5, 9.5, 2.0, 9.0], [1.0, 2.0, 3.0, 4.0]
    heat = np.zeros((n_frames, 4))
    heat[104:, 1], heat[104:, 3] = 0.2, 0.1
    table = BrokenBonds(np.array([1000, 1010, 1040, 1050]), np.arange(4), np.zeros((4, 2), int),
                        np.array([[5.0, 5.0], [9.7, 3.0], [0.3, 5.0], [5.0, 5.0]]))
    data = _data(np.zeros(n_frames))
    data.broken_bonds = table
    data.particles = {"all": {"position": Series(steps, time, pos), "heat": Series(steps, time, heat)}}
    data.boxes = {"all": BoxInfo(2, ["periodic", "none"], np.array([10.0, 6.0]))}
    where, count = locate(data, 100, 104, steps)
    pts = np.array([[9.7, 3.0], [0.3, 5.0], [9.5, 2.0], [9.0, 4.0]])
    assert count == 4
    shifted = np.where(pts[:, 0] > 5, pts[:, 0] - 10, pts[:, 0]).mean() % 10  # (unwrapped about 0)
    np.testing.assert_allclose(where[1], pts[:, 1].mean(), rtol=1e-14)
    phase = np.angle(np.exp(2j * np.pi * pts[:, 0] / 10).mean()) * 10 / (2 * np.pi) % 10
    np.testing.assert_allclose(where[0], phase, rtol=1e-12)
    assert abs(where[0] - shifted) < 0.2  # near the unwrapped mean, 9.55, not the plain mean 7.1
    np.testing.assert_allclose(centroid(np.array([[9.5, 1.0], [0.5, 3.0]]), np.array([True, False]),
                                        np.array([10.0, 6.0])) % 10, [0.0, 2.0], atol=1e-12)
    assert np.isnan(centroid(np.zeros((0, 2)), np.array([True, False]), np.ones(2))).all()


def test_events_plots(tmp_path, capsys):
    s, _, _ = _planted(0)
    _write_h5(tmp_path / "run.h5", s)
    folder = tmp_path / "plots"
    assert main(["events", str(tmp_path / "run.h5"), "--plots", str(folder)]) == 0
    for name in ("stress_time.png", "frequency_size.png", "locations.png"):
        assert (folder / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    capsys.readouterr()
    assert main(["events", str(tmp_path / "run.h5"), "--plots", str(folder)]) == 2
    assert "--plots" in capsys.readouterr().err
    assert main(["events", str(tmp_path / "run.h5"), "--plots", str(folder), "--overwrite"]) == 0


def test_noise_alone_is_no_event():
    rng = np.random.default_rng(7)
    s = 10.0 + 0.5 * np.arange(3000) + rng.normal(0, 0.3, 3000)   # loading with gaussian noise, no drop
    assert detect(_data(s))["events"] == []


def test_zigzag_open_last_leg():
    assert zigzag(np.array([0, 1, 2, 3, 0.5, 0.2]), 1.0) == [(3, 5, False)]


def test_b_value_recovers_a_known_b():
    """M - Mc is exponential with rate b ln 10: the estimate is within 3 standard errors for one
    catalogue, and over 400 catalogues its 1-sigma interval covers the true b 68% of the time
    (within +-7%: the binomial spread of 400 draws is 2.3%)."""
    b, mc, n = 1.0, 0.5, 300
    rng = np.random.default_rng(3)
    fits = [b_value(mc + rng.exponential(1.0 / (b * math.log(10)), n), mc) for _ in range(400)]
    assert abs(fits[0]["b"] - b) < 3 * fits[0]["error"]
    covered = np.mean([abs(f["b"] - b) < f["error"] for f in fits])
    assert abs(covered - 0.683) < 0.07
    assert b_value([1.0, 2.0, 3.0])["b"] is None  # too few events


def _write_h5(path, s):
    n = len(s)
    with h5py.File(path, "w") as f:
        g = f.create_group("observables/plate_force/top")
        g["step"], g["time"], g["value"] = np.arange(n) * 10, np.arange(n) * 1.0, np.stack([-s, np.ones(n)], 1)


def test_cli_writes_csv_and_json(tmp_path, capsys):
    s, starts, _ = _planted(0)
    run = tmp_path / "run.h5"
    _write_h5(run, s)
    assert main(["events", str(run), "--out", str(tmp_path / "e.csv")]) == 0
    rows = list(csv.DictReader(open(tmp_path / "e.csv")))
    assert [int(r["start_step"]) for r in rows] == list(starts * 10)
    assert main(["events", str(run), "--out", str(tmp_path / "e.json")]) == 0
    doc = json.loads((tmp_path / "e.json").read_text())
    assert len(doc["events"]) == len(starts) and doc["rule"]["sigmas"] == 5.0
    assert "60 events" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--out", "e.txt"], "must end in .csv or .json"),
    (["--plate", "left"], "no observable plate_force/left"),
    (["--sigmas", "-1"], "must be >= 0"),
])
def test_cli_bad_input(tmp_path, capsys, args, message):
    s, _, _ = _planted(0)
    run = tmp_path / "run.h5"
    _write_h5(run, s)
    args = [a if a != "e.txt" else str(tmp_path / a) for a in args]
    assert main(["events", str(run)] + args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]


def test_cli_missing_file_and_existing_out(tmp_path, capsys):
    assert main(["events", str(tmp_path / "none.h5")]) == 2
    out = tmp_path / "e.csv"
    out.write_text("keep")
    s, _, _ = _planted(0)
    _write_h5(tmp_path / "run.h5", s)
    assert main(["events", str(tmp_path / "run.h5"), "--out", str(out)]) == 2
    assert out.read_text() == "keep"


def test_the_stick_slip_example_has_events(tmp_path):
    """examples/fault2d_stickslip.toml run for 14000 steps (its first large event is at step
    11000): the catalogue has it, with slip of the fault and broken asperity bonds."""
    from lattice_solid import H5MDWriter, Simulation, load_scene
    from lattice_solid.events import catalogue
    from all_backends import unavailable
    if unavailable("native"):
        pytest.skip(unavailable("native"))
    scene = load_scene(ROOT / "examples" / "fault2d_stickslip.toml")
    path = tmp_path / "stickslip.h5"
    Simulation(scene, backend="native").run(14000, observers=[H5MDWriter(path, every=50, fields=("position", "heat"))])
    ev = catalogue(path)["events"]
    assert len(ev) >= 1
    big = max(ev, key=lambda e: e.shear_drop)
    assert big.start_step == 11000 and big.shear_drop > 1.0
    assert big.slip > 0.3 and big.bonds_broken > 0 and big.heat > 0 and big.elastic_release > 0
    # located on the fault: within its roughness (3 RMS heights) and a diameter of the mid-height
    y = scene.position[:, 1]
    assert big.location_points > big.bonds_broken
    assert abs(big.location_y - 0.5 * (y.min() + y.max())) < 3 * 0.5 + 1.0


def test_spring_block_events_match_its_stick_slip():
    """The spring-driven block (verification case events_spring_block) run to an H5MD file on the
    native backend (the reference where it is not built; fewer cycles there): the catalogue read
    off the file has one row per stick-slip event of the block, each found by the stress and
    kinetic detectors, its onset, end, slip and stress drop within the case's stated bounds."""
    from all_backends import unavailable
    from lattice_solid.verification.event_cases import compare
    backend = "reference" if unavailable("native") else "native"
    outcome = compare(backend, 5 if backend == "native" else 2)
    assert outcome.passed, outcome.message
    assert outcome.measured >= 3 and len(outcome.details["events"]) == outcome.measured
