"""lattice-solid: the lattice solid model of rock and earthquake physics.

Public API::

    from lattice_solid import Scene, Params, Simulation, load_scene, triangular_lattice
    sim = Simulation(triangular_lattice(20, 20), backend="reference")
    summary = sim.run(1000, observers=[H5MDWriter("run.h5", every=100)])
    sim.state, sim.energy()
"""
from .builders import cut_bonds, fcc_lattice, granular_assembly, mark_plates, triangular_lattice
from .errors import BackendError, BlowUpError, OutputBusyError, OutputError, SceneError
from .observers import Callback, Recorder
from .scene import Box, Params, Plate, Scene, Wall
from .scene_file import load_scene, save_scene
from .simulation import RunSummary, Simulation, State

__version__ = "0.1.0"

__all__ = [
    "Scene", "Params", "Box", "Wall", "Plate", "load_scene", "save_scene",
    "triangular_lattice", "fcc_lattice", "granular_assembly", "cut_bonds", "mark_plates",
    "Simulation", "State", "RunSummary", "Recorder", "Callback",
    "SceneError", "BlowUpError", "BackendError", "OutputError", "OutputBusyError",
]


def __getattr__(name):  # the H5MD writer pulls in h5py: import it only when asked for
    if name in ("H5MDWriter", "Checkpointer", "read_h5md"):
        from . import h5md
        return getattr(h5md, name)
    raise AttributeError(name)
