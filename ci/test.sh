#!/usr/bin/env bash
# The README's test command, inside the CI virtual environment.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH"
python -m pytest -q
