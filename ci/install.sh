#!/usr/bin/env bash
# Install the package and its test dependencies into .venv (fresh Debian 12 / Python 3.11).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install --upgrade --quiet pip
.venv/bin/python -m pip install --quiet -e '.[test]'
