"""Backends by name.  Each is an engine class with the same interface as
``lattice_solid.reference.ReferenceEngine`` (advance, energy, stress, plate_forces, ...)."""
from __future__ import annotations

from .errors import BackendError


def engine_class(name: str):
    if name == "reference":
        from .reference import ReferenceEngine
        return ReferenceEngine
    if name == "native":
        from .native_engine import NativeEngine, load_library
        load_library()  # raises BackendError naming where it looked when liblsm was not built
        return NativeEngine
    if name == "lammps":
        from .lammps_engine import LammpsEngine, launch_command
        launch_command(1)  # raises BackendError saying how to install LAMMPS when it is missing
        return LammpsEngine
    raise BackendError(f"backend = {name!r}: unknown (available: {', '.join(available() + optional())})")


def available() -> list[str]:
    """The model's own backends that can run here (native only when its library was built); the
    lammps backend, which runs what LAMMPS maps exactly, is named by ``optional()``."""
    from .native_engine import available as native_built
    return ["reference"] + (["native"] if native_built() else [])


def optional() -> list[str]:
    """The peer-code backends installed here (lammps: ``pip install 'lammps[mpi]'``)."""
    from .lammps_engine import available as lammps_installed
    return ["lammps"] if lammps_installed() else []
