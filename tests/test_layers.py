"""The layer contracts of pyproject.toml ([tool.importlinter]), run by import-linter on the package
laid out as the wheel lays it out (pyproject's wheel.packages mapping: reference/, comparisons/
and benchmarks/ become lattice_solid.reference, .comparisons, .benchmarks).  An upward import or
a cycle between layers fails here."""
from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "pyproject.toml"


def _package_view(dest: Path) -> Path:
    """Copy the Python sources to dest/ as the wheel maps them (lattice_solid/... only)."""
    mapping = tomllib.loads(CONFIG.read_text())["tool"]["scikit-build"]["wheel"]["packages"]
    for target, source in mapping.items():
        for f in (ROOT / source).rglob("*.py"):
            out = dest / target / f.relative_to(ROOT / source)
            out.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, out)
    return dest


# runs in a fresh interpreter: the editable install's import hook is taken out first and the copy
# put first on sys.path, so that `lattice_solid` is the copied tree and not the checkout
_LINT = textwrap.dedent("""
    import sys
    sys.meta_path[:] = [f for f in sys.meta_path if "ScikitBuild" not in type(f).__name__]
    sys.path.insert(0, sys.argv[1])
    from importlinter.cli import lint_imports
    sys.exit(lint_imports(config_filename=sys.argv[2], no_cache=True))
""")


def _lint(view: Path, config: Path) -> subprocess.CompletedProcess:
    # (cwd: import-linter puts the working directory first on sys.path)
    return subprocess.run([sys.executable, "-c", _LINT, str(view), str(config)], capture_output=True, text=True,
                          timeout=300, cwd=view)


@pytest.fixture(scope="module")
def view(tmp_path_factory):
    pytest.importorskip("importlinter")
    return _package_view(tmp_path_factory.mktemp("wheel") / "site")


def test_layers_hold(view):
    run = _lint(view, CONFIG)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "0 broken" in run.stdout and "2 kept" in run.stdout, run.stdout


def test_an_upward_import_is_caught(view, tmp_path):
    """The contracts can fail: the scene importing the simulation API breaks the first one."""
    bad = tmp_path / "site"
    shutil.copytree(view, bad)
    scene = bad / "lattice_solid" / "scene.py"
    scene.write_text(scene.read_text() + "\nfrom .simulation import Simulation  # noqa: E402\n")
    run = _lint(bad, CONFIG)
    assert run.returncode != 0 and "lattice_solid.scene -> lattice_solid.simulation" in run.stdout, run.stdout


def test_each_module_has_one_import_name():
    """No source imports the top-level folders by their own names, nor edits sys.path."""
    bare = ("reference", "comparisons", "benchmarks")
    offenders = []
    for f in list(ROOT.glob("lattice_solid/**/*.py")) + [p for d in bare for p in (ROOT / d).rglob("*.py")] \
            + list(ROOT.glob("tests/*.py")):
        for n, line in enumerate(f.read_text().splitlines(), 1):
            s = line.strip()
            if any(s.startswith((f"import {b}", f"from {b} ", f"from {b}.")) for b in bare) or "sys.path.insert" in s \
                    or "sys.path.append" in s:
                offenders.append(f"{f.relative_to(ROOT)}:{n}: {s}")
    offenders = [o for o in offenders if not o.startswith("tests/test_layers.py")]
    assert not offenders, "\n".join(offenders)
