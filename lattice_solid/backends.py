"""Backends by name.  Each is an engine class with the same interface as
``lattice_solid.reference.ReferenceEngine`` (advance, energy, stress, plate_forces, ...).
``lammps:N`` names the lammps backend on N MPI ranks (``lammps`` is ``lammps:1``)."""
from __future__ import annotations

import functools

from .errors import BackendError


def engine_class(name: str):
    if name == "reference":
        from .reference import ReferenceEngine
        return ReferenceEngine
    if name == "native":
        from .native_engine import NativeEngine, load_library
        load_library()  # raises BackendError naming where it looked when liblsm was not built
        return NativeEngine
    ranks = lammps_ranks(name)
    if ranks is not None:
        from .lammps_engine import LammpsEngine, launch_command
        launch_command(ranks)  # raises BackendError saying how to install LAMMPS when it is missing
        return LammpsEngine if ranks == 1 else _on_ranks(ranks)
    raise BackendError(f"backend = {name!r}: unknown (available: {', '.join(available() + optional())}; "
                       "lammps:N runs lammps on N ranks)")


def lammps_ranks(name: str) -> int | None:
    """The ranks a lammps backend name asks for (``lammps`` 1, ``lammps:N`` N >= 1), else None."""
    if name == "lammps":
        return 1
    head, _, n = str(name).partition(":")
    return int(n) if head == "lammps" and n.isdigit() and n == str(int(n)) and int(n) >= 1 else None


@functools.cache
def _on_ranks(ranks: int):
    from .lammps_engine import LammpsEngine

    class LammpsOnRanks(LammpsEngine):
        __doc__ = f"The lammps backend on {ranks} MPI ranks (backend name 'lammps:{ranks}')."

        def __init__(self, scene, ranks: int = ranks, processors: str | None = None):
            super().__init__(scene, ranks=ranks, processors=processors)

    LammpsOnRanks.__name__ = LammpsOnRanks.__qualname__ = f"LammpsOnRanks{ranks}"
    return LammpsOnRanks


def available() -> list[str]:
    """The model's own backends that can run here (native only when its library was built); the
    lammps backend, which runs what LAMMPS maps exactly, is named by ``optional()``."""
    from .native_engine import available as native_built
    return ["reference"] + (["native"] if native_built() else [])


def optional() -> list[str]:
    """The peer-code backends installed here (lammps: ``pip install 'lammps[mpi]'``; ``lammps:N``
    on N ranks)."""
    from .lammps_engine import available as lammps_installed
    return ["lammps"] if lammps_installed() else []
