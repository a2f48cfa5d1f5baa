"""Unbonded contacts: linear repulsion and the optional normal dashpot.

Two unbonded particles (never bonded, or their bond broke) touch while r < r0_ij = R_i + R_j.
With n = (x_j - x_i) / r and overlap delta = r0_ij - r > 0, the force on i is

    f_i = -k delta n                   (repulsion, U = k delta^2 / 2)
        + c_ij ((v_j - v_i) . n) n     (normal dashpot, only when restitution < 1)

with c_ij = 2 zeta sqrt(m_eff k), m_eff = m_i m_j / (m_i + m_j): for an isolated head-on impact
the linear spring-dashpot gives restitution e = exp(-zeta pi / sqrt(1 - zeta^2)) exactly when
the contact ends as the overlap returns to zero.  Friction (a later term) uses the same
contact set.
"""
from __future__ import annotations

import numpy as np

from .forces import ForceContext, add_virial, scatter_pair_forces


def touching_pairs(ctx: ForceContext):
    """Tabled unbonded pairs in contact: indices i, j, axis dx, separation r, r0."""
    t = ctx.table
    unbonded = t.bond < 0
    if ctx.bonds is not None and len(ctx.bonds.alive):
        unbonded |= ~ctx.bonds.alive[np.maximum(t.bond, 0)]
    i, j, r0 = t.i[unbonded], t.j[unbonded], t.r0[unbonded]
    dx = ctx.space.displacement(ctx.x[i], ctx.x[j])
    r = np.sqrt(np.einsum("ij,ij->i", dx, dx))
    c = r < r0
    return i[c], j[c], dx[c], r[c], r0[c]


def repulsion_force(dx, r, r0, k):
    """Force on i (P, d) and energy (P,) of the linear repulsion for overlapping pairs."""
    delta = r0 - r
    return (-k * delta / r)[:, None] * dx, 0.5 * k * delta * delta


def dashpot_force(dx, r, dv, c):
    """Force on i of a normal dashpot c (P,) for relative velocity dv = v_j - v_i (P, d)."""
    vn = np.einsum("ij,ij->i", dv, dx) / r
    return (c * vn / r)[:, None] * dx


class ContactTerm:
    """Force term: repulsion of touching unbonded pairs (conservative), and the dashpot
    (dissipative) when zeta > 0."""

    name, kind = "contact", "conservative"

    def __init__(self, k: float, zeta: float):
        self.k, self.zeta = k, zeta

    def __call__(self, ctx: ForceContext) -> None:
        i, j, dx, r, r0 = touching_pairs(ctx)
        f, u = repulsion_force(dx, r, r0, self.k)
        scatter_pair_forces(ctx.forces["conservative"], i, j, f)
        ctx.potential[self.name] = float(u.sum())
        add_virial(ctx, i, j, dx, -self.k * (r0 - r), r)
        normal = self.k * (r0 - r)  # normal force magnitude (repulsive > 0)
        if self.zeta > 0.0 and len(i):
            m_eff = ctx.mass[i] * ctx.mass[j] / (ctx.mass[i] + ctx.mass[j])
            c = 2.0 * self.zeta * np.sqrt(m_eff * self.k)
            fd = dashpot_force(dx, r, ctx.v[j] - ctx.v[i], c)
            scatter_pair_forces(ctx.forces["dissipative"], i, j, fd)
            normal = normal - np.einsum("ij,ij->i", fd, dx) / r
        ctx.contacts = (i, j, dx, r, r0, normal)  # for observers and the friction term
