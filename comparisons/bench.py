"""What ``lsm bench`` asks of the peers: throughput, dt stability probes and timed runs of YADE and
LIGGGHTS on our scenes, through the adapters (``yade.run`` / ``liggghts.run``), one core each
(LIGGGHTS also on several MPI ranks when a column asks for it: ``liggghts_2``).

Every function answers per peer; a peer that cannot run the scene comes back as
``{"skipped": reason, "status": ...}`` instead of raising:

- ``status = "unsupported"``: the adapter refuses the scene (``PeerUnsupported``: bonds in LIGGGHTS,
  implicit friction, mu_dynamic != mu_static, global damping, ...); the reason names the feature;
- ``status = "unavailable"``: the peer's executable is not installed here (the install hint);
- ``status = "failed"``: the peer ran and failed (``PeerRunError``: its log tail).

Timing: only the time stepping is timed, by the peer itself (method ``"peer loop timer"``):
YADE's generated script reads ``time.perf_counter`` inside its recorder, from the end of
iteration 0 (the force evaluation at ``O.dt = 0`` that aligns its leapfrog with velocity Verlet,
with the first collider build) to the force loop of iteration ``steps``: exactly ``steps`` steps,
the recorder's own time subtracted (timing ``O.run`` from outside would add ``O.wait``'s 40 ms
polling granularity); LIGGGHTS reports "Loop time of" for ``run steps`` (its setup, the first
neighbour build, is outside that timer) and the output time is subtracted.  Start-up (Python/YADE import,
reading the data file, creating the bodies) is excluded; the whole subprocess's wall time is
reported next to it as ``process_seconds``.  Runs record only the first and last frame.
"""
from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np

from . import BENCH_PEERS, PEERS, adapter
from .common import PeerRunError, PeerUnavailable, PeerUnsupported, Record, derived_series

METHOD = ("peer loop timer: the time stepping alone, timed inside the peer (YADE: perf_counter in its recorder from "
          "iteration 0 to iteration `steps`, the recorder's time subtracted; LIGGGHTS: 'Loop time of' minus the output "
          "time); start-up, input, setup and the first neighbour build excluded")


def deck_folder(out, label: str, peer: str) -> Path:
    """Where a run's deck goes: ``out/label/peer``, by default under ``$LSM_PEER_OUT/bench``."""
    if out is not None:
        return Path(out) / label / peer
    from .cases import output_root
    return output_root() / "bench" / label / peer


def refusal(scene, peer: str) -> dict | None:
    """``{"skipped", "status"}`` when the peer cannot run the scene here (refused or not installed), else None."""
    mod = adapter(peer)
    try:
        mod.check(scene)
    except PeerUnsupported as exc:
        return {"skipped": str(exc), "status": "unsupported", "feature": exc.feature}
    if not mod.available():
        from .common import INSTALL_HINT
        return {"skipped": f"{peer} is not installed (no '{mod.EXECUTABLE}' on PATH): {INSTALL_HINT}",
                "status": "unavailable"}
    return None


# peers that run on several cores when asked: LIGGGHTS on MPI ranks (YADE's OpenMP is not used here)
RANKED = ("liggghts",)


def parse_peer(name: str) -> tuple[str, int]:
    """A peer column's name: ``"liggghts"`` (one core) or ``"liggghts_2"`` (2 MPI ranks, one core each)."""
    base, _, k = name.rpartition("_")
    if base in RANKED and k.isdigit() and int(k) >= 1:
        return base, int(k)
    if name not in PEERS:
        raise ValueError(f"peer {name!r}: must be one of {', '.join(PEERS)}, or <peer>_<ranks> for {', '.join(RANKED)}")
    return name, 1


def attempt(scene, peer: str, steps: int, record: Record, out: Path, timeout: float = 900.0, ranks: int = 1):
    """Run one peer (on ``ranks`` MPI ranks: LIGGGHTS only): ``(Result, None)``, or ``(None,
    {"skipped", "status", ...})`` when it is refused, not installed, or fails (the failure's message
    kept: at a dt over the limit it is the behaviour)."""
    why = refusal(scene, peer)
    if why is not None:
        return None, why
    if ranks != 1 and peer not in RANKED:
        return None, {"skipped": f"{peer} runs on one core here (ranks = {ranks}: only {', '.join(RANKED)} runs on MPI "
                                 "ranks)", "status": "unsupported", "feature": "ranks"}
    out = Path(out)
    if out.exists():
        shutil.rmtree(out)
    try:
        if ranks != 1:
            return adapter(peer).run(scene, steps, record, out, timeout=timeout, ranks=ranks), None
        return adapter(peer).run(scene, steps, record, out, timeout=timeout), None
    except PeerUnsupported as exc:  # a refusal found only while writing the deck
        return None, {"skipped": str(exc), "status": "unsupported", "feature": exc.feature}
    except PeerUnavailable as exc:
        return None, {"skipped": str(exc), "status": "unavailable"}
    except PeerRunError as exc:
        return None, {"skipped": f"{peer} failed: {exc}", "status": "failed", "message": str(exc), "deck": str(out)}


def _iterations(res, steps: int) -> int:
    """Time steps covered by the peer's loop timer (YADE: steps + 1, see the module docstring)."""
    if res.code == "yade" and res.deck is not None:
        try:
            z = np.load(Path(res.deck).parent / "yade_output.npz", allow_pickle=False)
            meta = json.loads(str(z["meta"]))
            return int(meta.get("timed_steps", meta["iterations"]))
        except (OSError, KeyError, ValueError):
            return steps + 1
    return steps


def throughput(scene, steps: int, peers=None, out=None, timeout: float = 900.0) -> dict:
    """Particle-steps per second of each peer on ``scene`` for ``steps`` steps, one core each
    (``"liggghts_2"`` in ``peers``: LIGGGHTS on 2 MPI ranks, spatial decomposition, one core a rank).

    Returns ``{peer: {"particle_steps_per_second", "loop_seconds", "process_seconds", "particles",
    "steps", "iterations_timed", "method", "version", "deck"}}``, or ``{peer: {"skipped": reason,
    "status": ...}}`` for a peer that cannot run it (see the module docstring); never raises for a
    peer's sake.  One call is one measurement (one run per peer); callers alternate calls with their
    own measurements and take medians."""
    steps = int(max(1, steps))
    res_all = {}
    for peer in (BENCH_PEERS if peers is None else peers):
        base, ranks = parse_peer(peer)
        res, why = attempt(scene, base, steps, Record(every=steps), deck_folder(out, "throughput", peer), timeout,
                           ranks=ranks)
        if why is not None:
            res_all[peer] = why
            continue
        its = _iterations(res, steps)
        rate = its * res.n / res.loop_seconds if res.loop_seconds > 0 else float("nan")
        res_all[peer] = {"particle_steps_per_second": rate, "loop_seconds": res.loop_seconds, "ranks": ranks,
                         "process_seconds": res.wall_seconds, "particles": res.n, "steps": steps,
                         "iterations_timed": its, "method": METHOD, "version": res.version, "deck": str(res.deck)}
    return res_all


def mappable_variant(scene):
    """The nearest scene both peers can express, and the list of what was changed (empty: none).

    - spring friction with ``mu_dynamic != mu_static``: ``mu_dynamic = mu_static`` (the peers'
      Cundall-Strack spring has one coefficient);
    - a normal dashpot with more distinct masses than LIGGGHTS's per-type-pair dashpot table allows:
      each mass replaced by the mean of its bin, ``liggghts.MAX_MASS_TYPES`` equal-width bins (the
      change of each mass is reported).
    The cost of a step is the same for the variant (same particles, contacts and laws)."""
    from .liggghts import MAX_MASS_TYPES

    p, changes = scene.params, []
    if p.friction == "spring" and p.mu_d() != p.mu_static:
        changes.append(f"mu_dynamic {p.mu_d()} -> mu_static {p.mu_static} (one friction coefficient in the peers)")
        p = dataclasses.replace(p, mu_dynamic=p.mu_static)
    mass = scene.mass
    if p.damping_ratio() > 0 and len(np.unique(mass)) > MAX_MASS_TYPES:
        lo, hi = float(mass.min()), float(mass.max())
        k = np.minimum(((mass - lo) / (hi - lo) * MAX_MASS_TYPES).astype(int), MAX_MASS_TYPES - 1)
        levels = np.array([mass[k == i].mean() if np.any(k == i) else 0.0 for i in range(MAX_MASS_TYPES)])
        new = levels[k]
        changes.append(f"{len(np.unique(mass))} distinct masses binned into {len(np.unique(new))} levels (LIGGGHTS: "
                       f"a dashpot coefficient per type pair), max |dm| / m = {float(np.max(np.abs(new - mass) / mass)):.3g}")
        mass = new
    if not changes:
        return scene, []
    return scene.replace(params=p, mass=mass).validate(), changes


# ============================================================================ stability
def mechanical_energy(scene, res) -> np.ndarray:
    """Kinetic + elastic overlap energy per recorded frame (the same function for every code; the
    tangential springs' energy is not in it: no code writes it out here).  Once the particles have
    flown apart (a frame spreads over more than 1e6 x the first frame's extent) the overlap energy
    is not searched for: those frames carry their kinetic energy alone (a lower bound)."""
    with np.errstate(over="ignore", invalid="ignore"):  # a blown-up run's energy may overflow to inf
        ke = 0.5 * np.sum(scene.mass[None, :, None] * res.velocity ** 2, axis=(1, 2))
        extent = np.ptp(res.position, axis=1).max(axis=1)
    sane = np.flatnonzero(~(extent <= 1e6 * max(float(extent[0]), 1.0)))
    k = int(sane[0]) if len(sane) else len(ke)
    pe = np.zeros_like(ke)
    if k:
        sub = dataclasses.replace(res, position=res.position[:k], velocity=res.velocity[:k], steps=res.steps[:k])
        pe[:k] = derived_series(scene, sub)["overlap_energy"]
    return ke + pe


def stability_probe(scene, code: str, dt: float, t_run: float, growth: float, out=None, frames: int = 50,
                    timeout: float = 300.0, backend_options=None) -> dict:
    """Run ``code`` (a peer name, or ``"ours:<backend>"``) at a fixed ``dt`` to ``t_run`` and judge it
    by one criterion for every code: bounded when it completes, every recorded value is finite, no
    particle is lost and the mechanical energy (:func:`mechanical_energy`) stays within ``growth``
    times its initial value.  Returns dt, bounded, reason, steps, max energy ratio, the first step
    that exceeded it, the first non-finite step and, for a failed run, the peer's message; a peer
    still running after ``timeout`` seconds is killed and reported as such (outcome "timed out")."""
    import time

    t0 = time.perf_counter()
    r = _probe(scene, code, dt, t_run, growth, out, frames, timeout, backend_options)
    r["seconds"] = time.perf_counter() - t0
    return r


def _probe(scene, code, dt, t_run, growth, out, frames, timeout, backend_options):
    from lattice_solid import BlowUpError

    steps = int(math.ceil(t_run / dt))
    record = Record(every=max(1, steps // frames))
    sc = scene.replace(params=dataclasses.replace(scene.params, dt=dt, adaptive_dt=False, check_stability=False))
    r = {"code": code, "dt": dt, "steps": steps, "bounded": True, "reason": "energy bounded to the end"}
    if code.startswith("ours"):
        from .common import run_ours
        backend = code.split(":", 1)[1] if ":" in code else "native"
        try:
            res = run_ours(sc, steps, record, backend, **(backend_options or {}))
        except BlowUpError as exc:
            r.update(bounded=False, reason="BlowUpError", outcome="stopped: BlowUpError", message=str(exc),
                     blow_up={"step": exc.step, "particle": exc.particle, "quantity": exc.quantity})
            return r
    else:
        folder = deck_folder(out, "stability", code) / f"dt_{dt:.6g}"
        res, why = attempt(sc, code, steps, record, folder, timeout)
        if why is not None:
            if why["status"] != "failed":
                return {**r, "bounded": None, **why}
            msg = why["message"]
            if "timed out after" in msg:
                r.update(bounded=False, reason=f"still running after {timeout:.0f} s (killed; no error raised)",
                         outcome="timed out", message=_short(msg), particles_lost=None)
                return r
            lost = "Lost atoms" in msg or "lost atoms" in msg
            r.update(bounded=False, reason="the peer stopped with an error", outcome="error", message=_short(msg),
                     particles_lost=lost)
            return r
    finite = np.isfinite(res.position).all(axis=(1, 2)) & np.isfinite(res.velocity).all(axis=(1, 2))
    r["outcome"] = "completed"
    r["particles_lost"] = False
    if not finite.all():
        k = int(np.argmin(finite))
        r.update(bounded=False, reason=f"non-finite positions/velocities (first at recorded step {int(res.steps[k])})",
                 first_nonfinite_step=int(res.steps[k]), outcome="completed with NaN/inf (no error raised)")
        keep = slice(0, k)
    else:
        keep = slice(None)
    sub = dataclasses.replace(res, position=res.position[keep], velocity=res.velocity[keep], steps=res.steps[keep])
    if len(sub.steps):
        e = mechanical_energy(sc, sub)
        ratio = e / e[0] if e[0] > 0 else e
        r["max_energy_ratio"] = float(np.max(ratio))
        over = np.flatnonzero(ratio > growth)
        if len(over):
            r["first_step_over_growth"] = int(sub.steps[over[0]])
            if r["bounded"]:
                r.update(bounded=False, reason=f"mechanical energy > {growth:g} x its initial value at step "
                                               f"{int(sub.steps[over[0]])}")
    return r


def _short(msg: str, lines: int = 6) -> str:
    keep = [ln for ln in msg.splitlines() if ln.strip()]
    err = [ln for ln in keep if "ERROR" in ln or "Error" in ln or "error" in ln]
    return "\n".join((keep[:1] + err[-lines:]) if err else keep[:lines])


# ============================================================================ timed runs
def loop_seconds(scene, peer: str, steps: int, out=None, timeout: float = 300.0):
    """The peer's time-stepping seconds for ``steps`` steps (loop timer, see the module docstring),
    or the ``{"skipped"}`` dict."""
    res, why = attempt(scene, peer, steps, Record(every=max(1, steps)), deck_folder(out, "timed", peer), timeout)
    return why if why is not None else res.loop_seconds
