"""Cross-code comparisons: the same scene run in YADE, LIGGGHTS and LAMMPS (subprocesses), compared with ours.

``lattice_solid.comparisons.yade`` / ``.liggghts`` / ``.lammps``: the adapters (``run(scene, steps, record, out)``);
``.common``: the shared mapping, refusals and observables; ``.compare``: ``lsm compare``;
``.cases``: the scenes and measurements of the peer verification cases
(``lattice_solid.verification.peer_cases``); ``.bench``: what ``lsm bench`` runs in the peers
(``throughput(scene, steps)``, the dt stability sweep, timed runs).
"""
from .common import INSTALL_HINT, PeerRunError, PeerUnavailable, PeerUnsupported, Record, Result

PEERS = ("yade", "liggghts", "lammps")
# the peers the benchmark suites time (LAMMPS joins them with its own rows, lammps_1 and lammps_T)
BENCH_PEERS = ("yade", "liggghts")


def adapter(name: str):
    """The adapter module of a peer by name."""
    if name == "yade":
        from . import yade
        return yade
    if name == "liggghts":
        from . import liggghts
        return liggghts
    if name == "lammps":
        from . import lammps
        return lammps
    raise ValueError(f"unknown peer {name!r} (known: {', '.join(PEERS)})")


def throughput(scene, steps: int, peers=None, out=None, timeout: float = 900.0) -> dict:
    """Particle-steps/s of each peer on the scene (``bench.throughput``; the hook of ``lsm bench``)."""
    from .bench import throughput as run
    return run(scene, steps, peers=peers, out=out, timeout=timeout)


__all__ = ["PEERS", "BENCH_PEERS", "adapter", "throughput", "INSTALL_HINT", "PeerRunError", "PeerUnavailable", "PeerUnsupported", "Record", "Result"]
