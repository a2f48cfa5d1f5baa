"""Cross-code comparisons: the same scene run in YADE and LIGGGHTS (subprocesses), compared with ours.

``lattice_solid.comparisons.yade`` / ``.liggghts``: the adapters (``run(scene, steps, record, out)``);
``.common``: the shared mapping, refusals and observables; ``.compare``: ``lsm compare``;
``.cases``: the scenes and measurements of the peer verification cases
(``lattice_solid.verification.peer_cases``).
"""
from .common import INSTALL_HINT, PeerRunError, PeerUnavailable, PeerUnsupported, Record, Result

PEERS = ("yade", "liggghts")


def adapter(name: str):
    """The adapter module of a peer by name."""
    if name == "yade":
        from . import yade
        return yade
    if name == "liggghts":
        from . import liggghts
        return liggghts
    raise ValueError(f"unknown peer {name!r} (known: {', '.join(PEERS)})")


__all__ = ["PEERS", "adapter", "INSTALL_HINT", "PeerRunError", "PeerUnavailable", "PeerUnsupported", "Record", "Result"]
