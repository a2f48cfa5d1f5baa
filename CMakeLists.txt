cmake_minimum_required(VERSION 3.18)
project(lattice_solid LANGUAGES C)
# The native core (native/) is added here by its own issue; the Python packages are mapped
# by pyproject.toml's [tool.scikit-build] wheel.packages.
