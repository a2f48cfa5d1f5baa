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
    raise BackendError(f"backend = {name!r}: unknown (available: {', '.join(available())})")


def available() -> list[str]:
    """The backends that can run here (native only when its library was built)."""
    from .native_engine import available as native_built
    return ["reference"] + (["native"] if native_built() else [])
