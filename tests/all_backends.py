"""The backends a test runs on, as pytest parameters (used by the ``backend`` fixture in
conftest.py, and by tests that need marks of their own per backend).

Every backend of the project is listed; one that cannot run here carries a skip mark naming
why, so a run on a machine without the native library reports it skipped rather than leaving
it out."""
from __future__ import annotations

import functools

import pytest

from lattice_solid.verification.registry import ALL_BACKENDS  # ("reference", "native")


@functools.cache
def unavailable(name: str) -> str | None:
    """None when backend ``name`` can run here, else why not."""
    from lattice_solid.backends import available

    if name in available():
        return None
    from lattice_solid.backends import engine_class
    from lattice_solid.errors import BackendError

    try:  # (the loader says why: e.g. where it looked for the native library, how to install LAMMPS)
        engine_class(name)
    except BackendError as exc:
        return f"backend {name!r} cannot run here: {exc}"
    return None  # an optional backend that is installed (lammps, lammps:N)


def backend_param(name: str, *marks, id: str | None = None, values=None):
    """pytest.param(values or name) with ``marks``, plus a skip mark where ``name`` cannot run."""
    why = unavailable(name)
    marks = list(marks) + ([pytest.mark.skip(reason=why)] if why else [])
    return pytest.param(*(values if values is not None else (name,)), marks=marks, id=id or name)


def backend_params(*marks) -> list:
    """One parameter per backend of the project (ALL_BACKENDS)."""
    return [backend_param(name, *marks) for name in ALL_BACKENDS]
