"""Fuzzed scenes: every example scene (examples/*.toml), scaled down, then mutated (keys deleted or
added, values replaced by other types, extreme and non-finite numbers, random strings).

Whatever the mutation, ``lsm scene`` and a short ``lsm run --steps 3`` on each backend end in
one of the documented ways: success (0, and the file written), invalid input (2, one line
``error: ...``, no file), or a blow-up (3, one line, the file holding the good frames) - never a
traceback, a hang or a crash.  The default run tries ~50 scenes; ``-m slow`` a few hundred more."""
from __future__ import annotations

import contextlib
import io
import math
import random
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lattice_solid import cli
from lattice_solid.backends import available

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted(ROOT.glob("examples/*.toml"))
BACKENDS = available()
SECONDS_PER_SCENE = 120   # far above a scene's cost here: past it, a scene counts as a hang

# builder sizes of a few dozen particles and a few settling steps, so one scene costs ~0.1 s
SMALL = {"nx": 6, "ny": 6, "nz": 2, "n": 30, "settle_steps": 20}


def small(table: dict) -> dict:
    build = table.get("build")
    if isinstance(build, dict):
        for key, value in SMALL.items():
            if key in build:
                build[key] = value if build.get("kind") != "fcc_lattice" else min(value, 2)
        fault = build.get("fault")
        if isinstance(fault, dict):  # a fault (and its gouge layer) that fits between the small lattice's plates
            for key, most in (("amplitude", 0.5), ("gouge", 1.0)):
                if key in fault:
                    fault[key] = min(fault[key], most)
    return table


SCENES = {p.stem: small(tomllib.loads(p.read_text())) for p in EXAMPLES}

# values that have broken loaders: other types, the edges of float64 and int64, strings that
# read as numbers or flags, empty and nested containers
SPECIAL = [math.nan, math.inf, -math.inf, 0, -1, 0.0, -0.0, 1e308, -1e308, 5e-324, 1e-300, 1e300, 0.5, 1.5,
           2**31, 2**63 - 1, 2**63, 2**70, 10**12, True, False, "", "no", "yes", "1.5", "nan", "0", [], [[]], {},
           {"a": 1}, [1, 2, 3], [0.5] * 5, [True, False], ["velocity", "force"], [[0, 1]], [[0.0, 0.0, 0.0]],
           "[" * 40 + "]" * 40]
_nested: list = []
for _ in range(40):
    _nested = [_nested]
SPECIAL.append(_nested)
_text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=12)
_scalar = st.one_of(st.integers(-10, 10), st.floats(allow_nan=True, allow_infinity=True), st.booleans(), _text)
VALUES = st.one_of(st.sampled_from(SPECIAL), _scalar, st.lists(_scalar, max_size=4),
                   st.lists(st.lists(st.floats(-5, 5), min_size=1, max_size=4), max_size=3))


def paths(node, prefix=()):
    """Every key and the first items of every array, as paths into the table."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield prefix + (key,)
            yield from paths(value, prefix + (key,))
    elif isinstance(node, list):
        for i, value in enumerate(node[:3]):
            yield prefix + (i,)
            yield from paths(value, prefix + (i,))


def _parent(table, path):
    for part in path[:-1]:
        table = table[part]
    return table


def mutate(table: dict, path: tuple, action: str, value, factor: float) -> dict:
    parent, last = _parent(table, path), path[-1]
    if action == "delete":
        del parent[last]
    elif action == "replace":
        parent[last] = value
    elif action == "scale" and isinstance(parent[last], (int, float)) and not isinstance(parent[last], bool):
        parent[last] = parent[last] * factor
    elif action == "add" and isinstance(parent[last], dict):
        parent[last]["x_" + str(value)[:8]] = value
    return table


@st.composite
def mutated_scenes(draw):
    name = draw(st.sampled_from(sorted(SCENES)))
    table = tomllib.loads(tomli_w.dumps(SCENES[name]))  # a fresh deep copy
    for _ in range(draw(st.integers(1, 3))):
        options = list(paths(table))
        if not options:
            break
        path = draw(st.sampled_from(options))
        action = draw(st.sampled_from(["delete", "replace", "replace", "scale", "add"]))
        factor = draw(st.sampled_from([-1.0, 0.0, 1e-300, 1e300, 1.5, 2]))
        table = mutate(table, path, action, draw(VALUES), factor)
    return name, table


@contextlib.contextmanager
def time_limit(seconds: int):
    def hang(signum, frame):
        raise TimeoutError(f"no result within {seconds} s: a hang")
    old = signal.signal(signal.SIGALRM, hang)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def lsm(argv) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = cli.main(argv)
    return rc, err.getvalue()


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def check_scene(tmp: Path, table: dict) -> None:
    path = tmp / "scene.toml"
    try:
        path.write_text(tomli_w.dumps(table))
    except (TypeError, ValueError):  # not expressible as TOML: nothing to load
        return
    with time_limit(SECONDS_PER_SCENE):
        rc, err = lsm(["scene", str(path)])
        assert rc in (0, 2), (rc, err)
        if rc == 2:
            one_line(err)
            return
        for backend in BACKENDS:
            out = tmp / f"run-{backend}.h5"
            rc, err = lsm(["run", str(path), "--steps", "3", "--every", "1", "--out", str(out), "--backend", backend,
                           "--no-progress", "--quiet"])
            assert rc in (0, 2, 3), (backend, rc, err)
            if rc == 0:
                assert out.exists() and err == "", (backend, err)
            elif rc == 2:
                one_line(err)
                assert not out.exists(), backend
            else:
                assert "blow-up" in one_line(err) and out.exists(), backend
            out.unlink(missing_ok=True)


FUZZ = dict(deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                                                   HealthCheck.function_scoped_fixture])


@settings(max_examples=50, **FUZZ)
@given(mutated_scenes())
def test_fuzzed_examples_end_cleanly(tmp_path_factory, scene):
    check_scene(tmp_path_factory.mktemp("fuzz"), scene[1])


@pytest.mark.slow
@settings(max_examples=400, **FUZZ)
@given(mutated_scenes())
def test_fuzzed_examples_end_cleanly_many(tmp_path_factory, scene):
    check_scene(tmp_path_factory.mktemp("fuzz"), scene[1])


@pytest.mark.parametrize("name", sorted(SCENES))
def test_scaled_examples_run(tmp_path, name):
    """The unmutated scaled-down examples are valid and run: the mutations start from good scenes."""
    path = tmp_path / "scene.toml"
    path.write_text(tomli_w.dumps(SCENES[name]))
    assert lsm(["scene", str(path)])[0] == 0


def test_fuzzed_scenes_through_the_entry_point(tmp_path):
    """A few mutated scenes through ``python -m lattice_solid`` (the real process: warnings on
    stderr, interpreter exit codes and crashes in the native core would show here)."""
    rng = random.Random(7)
    done = 0
    for k in range(12):
        name = rng.choice(sorted(SCENES))
        table = tomllib.loads(tomli_w.dumps(SCENES[name]))
        path_ = rng.choice(list(paths(table)))
        table = mutate(table, path_, rng.choice(["delete", "replace", "scale"]), rng.choice(SPECIAL),
                       rng.choice([-1.0, 0.0, 1e300]))
        scene = tmp_path / f"s{k}.toml"
        try:
            scene.write_text(tomli_w.dumps(table))
        except (TypeError, ValueError):
            continue
        out = tmp_path / f"s{k}.h5"
        for argv in (["scene", str(scene)],
                     ["run", str(scene), "--steps", "3", "--out", str(out), "--no-progress", "--quiet",
                      "--backend", BACKENDS[-1]]):
            run = subprocess.run([sys.executable, "-m", "lattice_solid", *argv], capture_output=True, text=True,
                                 timeout=SECONDS_PER_SCENE)
            assert run.returncode in (0, 2, 3), (argv, run.returncode, run.stderr)
            if run.returncode == 0:
                assert run.stderr == "", (argv, run.stderr)
            else:
                one_line(run.stderr)
                if run.returncode == 2:
                    assert not out.exists()
                    break
            out.unlink(missing_ok=True)
        done += 1
    assert done >= 6
