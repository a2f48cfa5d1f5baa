"""Shared fixtures of the test suite.

Slow tests.  The long validation runs are marked ``slow``; the default run
(``python -m pytest``) leaves them out through ``addopts = ... -m "not slow"`` in
pyproject.toml's [tool.pytest.ini_options].  The full suite, the one CI runs (ci/test.sh),
selects every test by giving the marker expression again, which overrides the default:

    python -m pytest -m "slow or not slow"      # everything (CI)
    python -m pytest -m slow                    # the slow tests only
    python -m pytest                            # the default: everything but the slow tests

A test named by node id is still deselected when it is slow: add ``-m slow`` to run it.

Backends.  ``backend`` is the one fixture that runs a test on every backend the project has
(``reference``, ``native``).  A backend that cannot run here (native without its built library)
is skipped with the reason, never dropped from the parametrization.  Tests that need their
own marks per backend build their parameters with ``backend_params()`` (tests/all_backends.py),
the same list this fixture uses.
"""
from __future__ import annotations

import pytest

from all_backends import backend_params


@pytest.fixture(params=backend_params())
def backend(request) -> str:
    """The name of a backend ("reference", "native"): the test runs once for each."""
    return request.param
