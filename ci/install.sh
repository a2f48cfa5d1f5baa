#!/usr/bin/env bash
# Install the package and its test dependencies into .venv (fresh Debian 12 / Python 3.11).
set -euo pipefail
cd "$(dirname "$0")/.."

# The peer codes of the cross-code comparisons (tests marked `peer`; lattice_solid.comparisons):
# Debian's YADE and LIGGGHTS packages (~2 minutes).  Best effort: when apt is unavailable, slow or
# fails, CI goes on and the peer tests skip with the reason.
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    if ! command -v yade >/dev/null 2>&1 || ! command -v liggghts >/dev/null 2>&1; then
        export DEBIAN_FRONTEND=noninteractive
        { timeout 300 apt-get update -qq \
          && timeout 900 apt-get install -y -qq --no-install-recommends yade liggghts >/dev/null; } \
          || echo "warning: could not install yade/liggghts with apt; the peer comparisons will be skipped" >&2
    fi
fi

# The viewers of the export tests (tests/test_export.py): Debian's ParaView for pvpython (~2 minutes,
# ~1 GB).  Best effort as above: without it those tests skip with the reason.
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && ! command -v pvpython >/dev/null 2>&1; then
    export DEBIAN_FRONTEND=noninteractive
    { timeout 300 apt-get update -qq \
      && timeout 900 apt-get install -y -qq --no-install-recommends paraview python3-paraview >/dev/null; } \
      || echo "warning: could not install paraview with apt; the ParaView export tests will be skipped" >&2
fi

python3 -m venv .venv
.venv/bin/python -m pip install --upgrade --quiet pip
# the 'viz' extra (imageio-ffmpeg for lsm render --movie, OVITO's module for the export tests) is best
# effort too: without it the film and OVITO tests skip with the reason
.venv/bin/python -m pip install --quiet -e '.[test,viz]' \
    || { echo "warning: could not install the 'viz' extra; the film and OVITO tests will be skipped" >&2
         .venv/bin/python -m pip install --quiet -e '.[test]'; }
# The LAMMPS peer: the requirement of the project's `lammps` extra (pyproject.toml), the PyPI wheel with
# BPM, GRANULAR and MPICH, installed alone so the native core is not built twice.  Best effort like
# the apt peers: without the index CI goes on and its tests skip with the reason.
timeout 600 .venv/bin/python -m pip install --quiet 'lammps[mpi]' \
    || echo "warning: could not install the lammps extra; the LAMMPS comparisons will be skipped" >&2
