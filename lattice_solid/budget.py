"""Where the work done on a fault goes, and the heat it makes against its slip rate, from the energy
ledger's recorded series (H5MD observables; nothing is rerun).

Partition over frames a .. b.  The ledger's total is K + U + R + D + H - G - P (kinetic,
potential, released by broken bonds, dissipated by damping and dashpots, frictional heat, work of
gravity and of the plates) and its residual changes only by the integrator's error, so the work
done on the model, W = dP + dG, is spent as

    W = dH + dR + (dD + dK) + dU - d(residual)

The fractions of W are: ``heat`` dH / W (friction), ``bonds`` dR / W (the elastic energy the
broken bonds held), ``radiated`` (dD + dK) / W (kinetic energy made: what the damping absorbed,
which stands for the waves radiated away, plus what still moves), ``stored`` dU / W (elastic
energy left in the blocks and contacts) and ``residual`` -d(residual) / W; they sum to 1.

Heat flow.  Between consecutive frames k and k + 1 (times t_k): the heat produced per unit fault
size and time q_k = (H_(k+1) - H_k) / (A (t_(k+1) - t_k)), and the slip rate
v_k = (s_(k+1) - s_k) / (t_(k+1) - t_k) of the fault slip s (the caller's series: the mean slip
across the fault).  A is the fault's length in 2D (the box edge along x) and its area in 3D.  In
steady sliding with dynamic friction mu_d under a normal stress sigma_n every contact makes
mu_d N |u| of heat, so q = mu_d sigma_n v: the ratio ``q / v`` over the sliding intervals is
the frictional shear stress that makes the heat, ``heat_stress`` = sum q_k dt_k / sum v_k dt_k
(time-weighted; units k r0 / r0^(d-1)).  Heat in units k r0^2, time sqrt(m/k).
"""
from __future__ import annotations

import numpy as np

FRACTIONS = ("heat", "bonds", "radiated", "stored", "residual")


def _series(obs: dict, name: str, frames: int) -> np.ndarray:
    return np.asarray(obs[name].value, float) if name in obs else np.zeros(frames)


def partition(obs: dict, a: int = 0, b: int = -1) -> dict:
    """The work done between frames ``a`` and ``b`` and its fractions (module docstring).
    ``obs``: the observables of an H5MDData (name -> Series).  Returns {"work", "changes"
    (by ledger entry), "fractions" (by FRACTIONS; None when no work was done)}."""
    frames = len(obs["total"].value)
    d = {k: float(_series(obs, k, frames)[b] - _series(obs, k, frames)[a])
         for k in ("kinetic", "potential", "released", "dissipated", "heat", "gravity_work", "plate_work", "residual")}
    work = d["plate_work"] + d["gravity_work"]
    parts = {"heat": d["heat"], "bonds": d["released"], "radiated": d["dissipated"] + d["kinetic"],
             "stored": d["potential"], "residual": -d["residual"]}
    return {"work": work, "changes": d,
            "fractions": {k: v / work for k, v in parts.items()} if work != 0.0 else None}


def heat_flow(time: np.ndarray, heat: np.ndarray, slip: np.ndarray, size: float) -> dict:
    """Per frame interval: mid time, slip rate v and heat flow q (module docstring), and the
    heat stress sum q dt / sum v dt over the intervals that slip forward (v > 0)."""
    time, heat, slip = (np.asarray(x, float) for x in (time, heat, slip))
    dt = np.diff(time)
    ok = dt > 0
    v = np.diff(slip)[ok] / dt[ok]
    q = np.diff(heat)[ok] / (size * dt[ok])
    mid = 0.5 * (time[1:] + time[:-1])[ok]
    fwd = v > 0
    dts = dt[ok][fwd]
    stress = float(np.sum(q[fwd] * dts) / np.sum(v[fwd] * dts)) if fwd.any() and np.sum(v[fwd] * dts) > 0 \
        else float("nan")
    return {"time": mid, "slip_rate": v, "heat_flow": q, "heat_stress": stress, "size": float(size)}
