"""Time step: the adaptive rule (the stability bound is lattice_solid.geometry.stability).

Adaptive rule (the paper lets dt range over 0.04 .. 0.2 with the maximum particle velocity):

    dt = clip(max_move * r0_min / v_max, dt_min, min(dt_max, dt_stable))

so the fastest particle moves at most ``max_move`` equilibrium separations per step during fast
events, and dt grows to dt_max in quiescence, but never beyond the stability bound.
"""
from __future__ import annotations

import math

import numpy as np


def adaptive_dt(v: np.ndarray, r0_min: float, p, dt_stable: float) -> float:
    """The adaptive rule of the module docstring, for velocities v (N, d)."""
    vmax = math.sqrt(float(np.max(np.einsum("ij,ij->i", v, v)))) if len(v) else 0.0
    upper = min(p.dt_max, dt_stable)
    if vmax == 0.0:
        return upper
    return min(max(p.max_move * r0_min / vmax, p.dt_min), upper)
