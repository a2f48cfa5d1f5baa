"""The reference backend: the lattice solid model in plain NumPy/SciPy, the specification in code.

Modules, one concern each: ``space`` (periodic wrapping), ``neighbours`` (cell list, Verlet
table, rebuild criterion), ``bonds`` / ``contacts`` / ``walls`` / ``body`` (the force laws),
``plates`` (driving plates), ``timestep`` (stability bound, adaptive dt), ``engine`` (the step
and the energy ledger).
"""
from .engine import ReferenceEngine

__all__ = ["ReferenceEngine"]
