"""Per-particle body forces: global viscous damping and gravity.

    damping:  f_i = -gamma m_i v_i      (dissipative; paper and ESyS-Particle's viscous damping)
    gravity:  f_i = m_i g               (external; its work is booked, not a potential, so that
                                         periodic wrapping along g cannot break the balance)
"""
from __future__ import annotations

import numpy as np

from .forces import ForceContext


class DampingTerm:
    name, kind = "damping", "dissipative"

    def __init__(self, gamma: float):
        self.gamma = gamma

    def __call__(self, ctx: ForceContext) -> None:
        ctx.forces[self.kind] -= (self.gamma * ctx.mass)[:, None] * ctx.v


class GravityTerm:
    name, kind = "gravity", "external"

    def __init__(self, g: np.ndarray):
        self.g = np.asarray(g, float)

    def __call__(self, ctx: ForceContext) -> None:
        ctx.forces[self.kind] += ctx.mass[:, None] * self.g
