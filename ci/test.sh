#!/usr/bin/env bash
# The full test suite, slow tests included, inside the CI virtual environment.  (The README's
# `python -m pytest` is the default run, which leaves out the tests marked slow: the -m here
# overrides that default; see tests/conftest.py.)
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH"
python -m pytest -q -m "slow or not slow"
