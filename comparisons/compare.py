"""``lsm compare``: one scene in ours and the peers, side by side.

``compare(scene, peers, out, steps, every, backend, rtol)`` runs our backend and each requested peer
(decks and logs in ``out/<peer>/``), measures every code with the same observables
(comparisons.common.derived_series, plate forces, bonds intact), and writes

- ``compare.json``: per code (version, deck, throughput), per (peer, observable) the final values,
  the largest deviation from ours over the time series relative to max |ours|, the tolerance and
  the verdict; the skipped (not installed), refused (cannot express the scene) and failed peers;
- ``compare.md``: the same as a Markdown table;
- ``<observable>.png``: the time series of every code overlaid (matplotlib, Agg).

Deviations are relative to the largest magnitude of either series, at least an absolute floor of
1e-9 (comparisons.common.relative_deviation: signals that are zero up to round-off in both codes
agree), judged against ``rtol`` (default 0.05) for every observable; trajectories of chaotic
scenes diverge, so compare statistics there.  ``lsm compare`` exits 1 when it compared nothing
(every peer skipped, refused or failed).  The trajectory
deviation (max |x_peer - x_ours| / (2 R_min)) is reported for information, not judged.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from . import PEERS, adapter
from .common import (INSTALL_HINT, PeerRunError, PeerUnsupported, Record, derived_series, relative_deviation,
                     run_ours)


def _series(scene, res) -> dict:
    out = {k: np.asarray(v, float) for k, v in derived_series(scene, res).items()}
    for name, f in res.plate_force.items():
        for a in range(f.shape[1]):
            out[f"plate_force/{name}/{'xyz'[a]}"] = np.asarray(f[:, a], float)
    if res.bonds_intact is not None:
        out["bonds_intact"] = np.asarray(res.bonds_intact, float)
    return out


def _trajectory_deviation(scene, a, b) -> float:
    from lattice_solid.geometry.space import Space

    space = Space.of(scene)
    worst = 0.0
    for xa, xb in zip(a.position, b.position):
        worst = max(worst, float(np.max(np.linalg.norm(space.displacement(xb, xa), axis=1))))
    return worst / (2.0 * float(scene.radius.min()))


def _note(text: str) -> None:
    print(" ".join(str(text).split()), file=sys.stderr)


def compare(scene, peers, out: Path, steps: int, every: int, backend: str = "reference", rtol: float = 0.05,
            plots: bool = True) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record = Record(every=every)
    codes, results = {}, {}
    ours = run_ours(scene, steps, record, backend)
    label = f"ours ({backend})"
    results[label] = ours
    codes[label] = {"version": ours.version, "loop_seconds": ours.loop_seconds,
                    "particle_steps_per_second": ours.particle_steps_per_second()}
    skipped, refused, failed = {}, {}, {}
    for name in peers:
        mod = adapter(name)
        try:
            mod.check(scene)
        except PeerUnsupported as exc:
            refused[name] = str(exc)
            _note(f"{name}: refused: {exc}")
            continue
        if not mod.available():
            skipped[name] = f"{name} is not installed; {INSTALL_HINT}"
            _note(f"{name} is not installed, its column is skipped; {INSTALL_HINT}")
            continue
        try:
            res = mod.run(scene, steps, record, out / name)
        except PeerRunError as exc:
            failed[name] = str(exc)
            _note(f"{name} failed: {exc}")
            continue
        results[name] = res
        codes[name] = {"version": res.version, "deck": str(res.deck), "loop_seconds": res.loop_seconds,
                       "particle_steps_per_second": res.particle_steps_per_second(), "mapping": res.mapping}
    series = {k: _series(scene, r) for k, r in results.items()}
    rows = []
    ref = series[label]
    for name in results:
        if name == label:
            continue
        s = series[name]
        for key, y_ref in ref.items():
            if key not in s:
                continue
            y = s[key]
            dev = relative_deviation(y, y_ref) if y.shape == y_ref.shape else math.nan
            rows.append({"peer": name, "observable": key, "ours_final": float(y_ref[-1]), "peer_final": float(y[-1]),
                         "max_deviation": dev, "tolerance": rtol, "passed": bool(math.isfinite(dev) and dev <= rtol)})
        rows.append({"peer": name, "observable": "trajectory (max displacement difference / 2 R_min, informative)",
                     "ours_final": None, "peer_final": None,
                     "max_deviation": _trajectory_deviation(scene, results[name], results[label]),
                     "tolerance": None, "passed": None})
    pngs = _plots(series, results, out) if plots else []
    table = {"scene": scene_summary(scene), "steps": steps, "every": every, "backend": backend, "rtol": rtol,
             "codes": codes, "rows": rows, "skipped": skipped, "refused": refused, "failed": failed, "plots": pngs}
    (out / "compare.json").write_text(json.dumps(table, indent=2, default=_plain) + "\n")
    (out / "compare.md").write_text(_markdown(table))
    return table


def _plain(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def scene_summary(scene) -> dict:
    p = scene.params
    return {"dim": scene.dim, "particles": scene.n, "bonds": len(scene.bonds), "walls": len(scene.walls),
            "plates": [pl.name for pl in scene.plates], "dt": p.dt, "friction": p.friction,
            "restitution": p.restitution}


def _plots(series, results, out: Path) -> list:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    names = []
    keys = list(next(iter(series.values())).keys())
    for key in keys:
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        for code, s in series.items():
            if key in s:
                ax.plot(results[code].time, s[key], "-" if code.startswith("ours") else "--", lw=1.3, label=code)
        ax.set_xlabel("time")
        ax.set_ylabel(key)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fname = key.replace("/", "_") + ".png"
        fig.savefig(out / fname, dpi=90)
        plt.close(fig)
        names.append(fname)
    return names


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "**NO**"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _markdown(t: dict) -> str:
    lines = ["# lsm compare", "", f"scene: {json.dumps(t['scene'])}; {t['steps']} steps, recorded every {t['every']}; "
             f"tolerance: max |deviation| / max |ours| <= {t['rtol']}", "",
             "| code | version | particle-steps/s | deck |", "|---|---|---|---|"]
    for name, c in t["codes"].items():
        lines.append(f"| {name} | {c.get('version', '')} | {c['particle_steps_per_second']:.3g} | {c.get('deck', '')} |")
    for kind in ("skipped", "refused", "failed"):
        for name, why in t[kind].items():
            lines.append(f"| {name} | {kind}: {' '.join(str(why).split())} | | |")
    lines += ["", "| peer | observable | ours (final) | peer (final) | max deviation | tolerance | within |",
              "|---|---|---|---|---|---|---|"]
    for r in t["rows"]:
        lines.append(f"| {r['peer']} | {r['observable']} | {_fmt(r['ours_final'])} | {_fmt(r['peer_final'])} | "
                     f"{_fmt(r['max_deviation'])} | {_fmt(r['tolerance'])} | {_fmt(r['passed'])} |")
    lines += [""] + [f"![{p}]({p})" for p in t["plots"]]
    return "\n".join(lines) + "\n"


def main_args(args) -> int:
    """The body of ``lsm compare`` (lattice_solid.cli parses the options)."""
    from lattice_solid.errors import BackendError, BlowUpError, SceneError
    from lattice_solid.scene_file import load_scene

    peers = [p.strip() for p in args.peers.split(",") if p.strip()]
    unknown = [p for p in peers if p not in PEERS]
    if unknown or not peers:
        print(f"error: --with = {args.peers!r}: name peers from {', '.join(PEERS)}", file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"error: --out = {str(out)!r}: exists and is not a directory", file=sys.stderr)
        return 2
    if not out.parent.is_dir():
        print(f"error: --out = {str(out)!r}: directory {str(out.parent)!r} does not exist", file=sys.stderr)
        return 2
    try:
        scene = load_scene(args.scene)
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    every = args.every or max(1, args.steps // 200)
    try:
        table = compare(scene, peers, out, args.steps, every, backend=args.backend, rtol=args.rtol)
    except BackendError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except BlowUpError as exc:
        print(f"error: ours: {exc}", file=sys.stderr)
        return 3
    judged = [r for r in table["rows"] if r["passed"] is not None]
    bad = [r for r in judged if not r["passed"]]
    print(f"wrote {out / 'compare.md'} ({len(table['codes'])} codes, {len(judged)} comparisons, "
          f"{len(bad)} outside tolerance)")
    if not judged:
        why = "; ".join(f"{name} {kind}" for kind in ("skipped", "refused", "failed") for name in table[kind])
        print(f"error: compared nothing: no peer ran ({why or 'no peer'})", file=sys.stderr)
        return 1
    return 1 if (bad or table["failed"]) else 0
