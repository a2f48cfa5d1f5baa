cmake_minimum_required(VERSION 3.18)
project(lattice_solid LANGUAGES C)
# The native core (native/): a C11 + OpenMP shared library loaded by lattice_solid/native_engine.py
# through ctypes.  The Python packages are mapped by pyproject.toml's [tool.scikit-build] wheel.packages.
add_subdirectory(native)
