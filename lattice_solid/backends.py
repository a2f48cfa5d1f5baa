"""Backends by name.  Each is an engine class with the same interface as
``lattice_solid.reference.ReferenceEngine`` (advance, energy, stress, plate_forces, ...)."""
from __future__ import annotations

from .errors import BackendError


def engine_class(name: str):
    if name == "reference":
        from .reference import ReferenceEngine
        return ReferenceEngine
    if name == "native":
        raise BackendError("backend 'native' is not built yet (see native/README.md); use backend='reference'")
    raise BackendError(f"backend = {name!r}: unknown (available: reference)")


def available() -> list[str]:
    return ["reference"]
