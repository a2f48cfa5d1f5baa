"""Observers: called by ``Simulation.run`` every ``every`` steps (and at the start and end).

An observer has ``every`` (int), ``attach(sim)``, ``__call__(sim)`` and ``close(sim)``; the
H5MD writer (``lattice_solid.h5md.H5MDWriter``) is one.  Users compose them, they don't subclass.
"""
from __future__ import annotations

import numpy as np


class Recorder:
    """Keeps observables (and optionally positions/velocities) in memory, for scripts and tests."""

    def __init__(self, every: int = 1, positions: bool = False, velocities: bool = False):
        self.every, self.positions, self.velocities = every, positions, velocities
        self.rows: list[dict] = []
        self.x: list[np.ndarray] = []
        self.v: list[np.ndarray] = []

    def attach(self, sim) -> None:
        pass

    def __call__(self, sim) -> None:
        self.rows.append(sim.observables())
        if self.positions:
            self.x.append(sim.engine.x.copy())
        if self.velocities:
            self.v.append(sim.engine.v.copy())

    def close(self, sim) -> None:
        pass

    def series(self, key: str) -> np.ndarray:
        """One observable over the recorded steps, e.g. series("kinetic") or series("time")."""
        return np.array([r[key] for r in self.rows])


class Callback:
    """Calls fn(sim) every ``every`` steps."""

    def __init__(self, fn, every: int = 1):
        self.fn, self.every = fn, every

    def attach(self, sim) -> None:
        pass

    def __call__(self, sim) -> None:
        self.fn(sim)

    def close(self, sim) -> None:
        pass
