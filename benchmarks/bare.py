"""The bare bond loop (``bare_bonds.c``) as a benchmark configuration: compiled here with the
native core's flags (``harness._native_flags``: -O3, no FMA contraction), loaded with ctypes, run
on a scene's own bonds and positions (user order: the lattice builders' row order, already local
in memory).  Timed beside ``native_1`` in the throughput suite, it gives the lattice's one-thread
speed as a ratio to the least a bond step can cost on the same machine (goal ``lattice_vs_bare_loop``
in goals.toml: 30 M particle-steps/s where the bare loop makes about 40 M, x0.75), which carries
between machines where the absolute figure does not.
"""
from __future__ import annotations

import ctypes
import os
import shlex
import shutil
import subprocess
import sysconfig
import tempfile
import time
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).resolve().parent / "bare_bonds.c"
_lib = None


def compiler() -> str | None:
    """$CC, else Python's configured compiler, else cc (None when none is on PATH)."""
    for cand in (os.environ.get("CC"), (sysconfig.get_config_var("CC") or "").split(" ")[0], "cc", "gcc"):
        if cand and shutil.which(cand):
            return cand
    return None


def load():
    """The compiled loop (ctypes CDLL), built once per process; RuntimeError naming the reason when
    no C compiler is there or the build fails."""
    global _lib
    if _lib is not None:
        return _lib
    from .harness import _native_flags
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler on PATH ($CC, cc, gcc): the bare bond loop is not built")
    flags = [f for f in shlex.split(_native_flags()) if f.startswith(("-O", "-f"))] or ["-O3", "-ffp-contract=off", "-fno-math-errno"]
    out = Path(tempfile.mkdtemp(prefix="lsm-bare-")) / "bare_bonds.so"
    cmd = [cc, *flags, "-std=c11", "-shared", "-fPIC", str(SOURCE), "-o", str(out), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"building the bare bond loop failed ({' '.join(cmd)}): {done.stderr.strip()[-500:]}")
    lib = ctypes.CDLL(str(out))
    P = ctypes.c_void_p
    lib.bare_bond_steps.restype = ctypes.c_double
    lib.bare_bond_steps.argtypes = [ctypes.c_int64, ctypes.c_int64, P, P, P, P, P, P, P, P, P, P, P,
                                    ctypes.c_double, ctypes.c_double, ctypes.c_int64, ctypes.c_int]
    lib.flags = " ".join([cc, *flags])
    _lib = lib
    return lib


class BareBonds:
    """The bare loop on a 2D scene's bonds (k = k_bond, r0 the bonds' rest lengths, dt the scene's).
    ``advance(steps)`` runs it and returns the elapsed seconds."""

    def __init__(self, scene, integrate: bool = False):
        if scene.dim != 2 or scene.bonds is None or not len(scene.bonds):
            raise ValueError("the bare bond loop needs a 2D scene with bonds")
        self.lib = load()
        self.n = scene.n
        b = np.ascontiguousarray(scene.bonds, dtype=np.int64)
        self.bi, self.bj = np.ascontiguousarray(b[:, 0]), np.ascontiguousarray(b[:, 1])
        x = np.asarray(scene.position, dtype=np.float64)
        box = scene.box
        self.L = np.ascontiguousarray(box.upper - box.lower, dtype=np.float64)
        self.per = np.ascontiguousarray(box.periodic, dtype=np.int64)
        self.r0 = np.ascontiguousarray(scene.bond_r0(), dtype=np.float64)
        self.x, self.y = (np.ascontiguousarray(x[:, a]) for a in (0, 1))
        v = np.asarray(scene.velocity, dtype=np.float64)
        self.vx, self.vy = (np.ascontiguousarray(v[:, a]) for a in (0, 1))
        self.fx, self.fy = np.zeros(self.n), np.zeros(self.n)
        self.k, self.dt, self.integrate = float(scene.params.k_bond), float(scene.params.dt), int(integrate)

    def advance(self, steps: int) -> float:
        a = [arr.ctypes.data for arr in (self.bi, self.bj, self.r0, self.x, self.y, self.vx, self.vy, self.fx,
                                         self.fy, self.L, self.per)]
        t0 = time.perf_counter()
        self.check = self.lib.bare_bond_steps(self.n, len(self.bi), *a, self.k, self.dt, int(steps), self.integrate)
        return time.perf_counter() - t0
