"""Coulomb friction between touching unbonded particles, and between particles and walls.

Particles do not rotate, so the relative tangential velocity of contact c between particle a
and particle b is the tangential part of v_b - v_a (a wall is a particle at rest).  n_c is the
unit normal from a to b (for a wall: the wall normal), T_c the (d, d-1) orthonormal tangent
basis, N_c >= 0 the normal force of this step (repulsion plus dashpot, explicit), and f_c the
tangential force on b in tangent coordinates (-f_c acts on a).  Two laws:

implicit (Place and Mora 1999; the precise formulation is this project's)
------------------------------------------------------------------------
The tangential forces of all contacts are the unknowns of one coupled system solved at every
force evaluation, so that the velocity at the end of the step satisfies Coulomb's law.  The
velocity-Verlet second kick gives end-of-step velocities v' = v_free + (dt/2) M^-1 J^T f, with
v_free the kick with all other forces (and the plates' constraints), so the end-of-step
relative tangential velocities are affine in f:

    u = W f + u_free,    W = (dt/2) J M^-1 J^T,    u_free = J v_free

(J: one (d-1)-row block per contact, +T^T at b and -T^T at a; M^-1 is zero along a plate's
velocity-driven axes and 1/M_plate along its force-driven axes).  At each contact:

    stick:  u_c = 0                          and |f_c| <= mu_c N_c
    slip:   f_c = -mu_dynamic N_c u_c/|u_c|  with u_c != 0

where the stick bound mu_c is mu_static for a contact that was stuck at the previous step (or
is new) and mu_dynamic for one that was sliding: a sliding contact keeps sliding until
mu_dynamic N_c suffices to stop it (its slip velocity would vanish or reverse), then sticks.

The solve is an active-set (semi-smooth) Newton method on the residual

    R_c = u_c                                 (c stuck)
    R_c = f_c + mu_dynamic N_c u_c / |u_c|    (c sliding)

with Jacobian rows W_c (stuck) and e_c + mu_d N_c/|u_c| (I - u^ u^T) W_c (sliding) (exact in 2D,
where the slip direction is a sign).  After each Newton step a stuck contact whose force
exceeds mu_c N_c starts sliding, and a sliding contact whose slip velocity reversed against its
force (f_c . u_c > 0) sticks.  Converged: no state changed and max |R| <= tol (velocities
relative to max |u_free|, forces relative to max mu N).  A tiny compliance eps I (eps = 1e-12
of the mean diagonal of W) is added to the stuck rows so statically indeterminate stuck sets
(more tangential constraints than free directions) still solve; it leaves |u_c| <= eps |f_c|.
At most ``max_iterations`` iterations; an unconverged solve is counted and warned about.
Heat: sliding contacts dissipate mu_d N_c |u_c| dt per step (>= 0; stuck contacts do no work).

spring (Cundall-Strack, as in ESyS-Particle, YADE, LIGGGHTS)
-------------------------------------------------------------
Each contact keeps a tangential force vector f_t (global coordinates) in its history.  Every
step it is first turned into the current tangent plane (projected, its length kept), then

    f_trial = f_t - k_t (u dt)       (u: relative tangential velocity of the drift)

A contact stuck at the previous step (or new) stays stuck while |f_trial| <= mu_static N; a
sliding one stays sliding while |f_trial| > mu_dynamic N.  A sticking contact keeps f_trial; a
sliding one gets f_t' = mu_dynamic N f_trial/|f_trial|.  |f_t|^2 / (2 k_t) is potential energy.
The heat of a sliding contact is the energy the spring held, plus the work done on it over the
drift s = u dt by the force then acting, minus what it holds after the cap:
|f_t|^2/(2 k_t) - f_t . s - |f_t'|^2/(2 k_t) (clipped at 0); in steady sliding that is exactly
mu_dynamic N |s|, and at a stick-to-slip drop from mu_static to mu_dynamic it includes the
spring energy the drop releases.  Sticking contacts make no heat.
The history is dropped when the contact opens.

Heat is kept in total, per contact (while it lasts) and per particle (split evenly between a
contact's two particles; all of it to the particle at a wall).
"""
from __future__ import annotations

import time
import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .forces import ForceContext


# ------------------------------------------------------------------ geometry
def gather_contacts(ctx: ForceContext):
    """All frictional contacts of this evaluation.

    Returns a (C,) first particle (-1: a wall), b (C,) second particle, n (C, d) unit normals
    from a to b, N (C,) normal force >= 0, key (C,) int64 identifying the contact across steps."""
    n_part, d = ctx.x.shape
    parts = []
    if getattr(ctx, "contacts", None) is not None:
        i, j, dx, r, r0, normal_force = ctx.contacts
        parts.append((i, j, dx / r[:, None], normal_force, i * n_part + j))
    for w, (idx, normal, normal_force) in enumerate(getattr(ctx, "wall_contacts", [])):
        parts.append((np.full(len(idx), -1), idx, np.broadcast_to(normal, (len(idx), d)),
                      normal_force, -(1 + w * n_part + idx)))
    if not parts:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros((0, d)), np.zeros(0), e
    a, b, n, N, key = (np.concatenate([p[k] for p in parts]) for k in range(5))
    return a.astype(np.int64), b.astype(np.int64), np.asarray(n, float), np.maximum(N, 0.0), key.astype(np.int64)


def tangent_basis(n: np.ndarray) -> np.ndarray:
    """Orthonormal tangent vectors (C, d, d-1) of unit normals n (C, d)."""
    C, d = n.shape
    if d == 2:
        return np.stack([-n[:, 1], n[:, 0]], axis=1)[:, :, None]
    # 3D: cross with the coordinate axis least aligned with n
    axis = np.zeros_like(n)
    axis[np.arange(C), np.argmin(np.abs(n), axis=1)] = 1.0
    t1 = np.cross(n, axis)
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t2 = np.cross(n, t1)
    return np.stack([t1, t2], axis=2)


def contact_jacobian(a, b, T, n_particles: int) -> sp.csr_matrix:
    """J (C (d-1), N d): u = J v is the stacked relative tangential velocity T^T (v_b - v_a)."""
    C, d, k = T.shape
    rows = np.arange(C * k).reshape(C, k)
    cols_b = b[:, None] * d + np.arange(d)[None, :]
    r_b = np.broadcast_to(rows[:, None, :], (C, d, k))
    c_b = np.broadcast_to(cols_b[:, :, None], (C, d, k))
    data, rr, cc = [T.ravel()], [r_b.ravel()], [c_b.ravel()]
    pair = a >= 0
    if pair.any():
        cols_a = a[pair][:, None] * d + np.arange(d)[None, :]
        data.append(-T[pair].ravel())
        rr.append(np.broadcast_to(rows[pair][:, None, :], (pair.sum(), d, k)).ravel())
        cc.append(np.broadcast_to(cols_a[:, :, None], (pair.sum(), d, k)).ravel())
    return sp.csr_matrix((np.concatenate(data), (np.concatenate(rr), np.concatenate(cc))),
                         shape=(C * k, n_particles * d))


class History:
    """Per-contact state carried from one step to the next, looked up by contact key."""

    def __init__(self):
        self.keys = np.zeros(0, np.int64)
        self.values: dict[str, np.ndarray] = {}

    def lookup(self, keys, name, default):
        """The stored value of ``name`` for each key (``default`` for new contacts)."""
        shape = (len(keys),) + np.shape(default)
        out = np.broadcast_to(np.asarray(default), shape).copy()
        if len(self.keys) and name in self.values:
            pos = np.clip(np.searchsorted(self.keys, keys), 0, len(self.keys) - 1)
            hit = self.keys[pos] == keys
            out[hit] = self.values[name][pos[hit]]
        return out

    def store(self, keys, **values):
        order = np.argsort(keys)
        self.keys = keys[order]
        self.values = {k: v[order] for k, v in values.items()}


# ------------------------------------------------------------- implicit solve
def solve_coulomb(W, u_free, N, mu_stick, mu_dynamic, stuck0, tol=1e-10, max_iterations=50):
    """Active-set Newton solve of the implicit friction conditions (module docstring).

    W (C k, C k) sparse, u_free (C, k), N (C,), mu_stick (C,) the stick bound per contact,
    mu_dynamic scalar, stuck0 (C,) initial states.  Returns f (C, k), stuck (C,), iterations,
    converged."""
    C, k = u_free.shape
    if C == 0:
        return np.zeros((0, k)), np.zeros(0, bool), 0, True
    W = sp.csr_matrix(W)
    eps = 1e-12 * float(W.diagonal().mean()) if W.nnz else 0.0
    slip_bound = mu_dynamic * N
    stuck = stuck0.copy()
    f = np.zeros((C, k))
    # sliding contacts start with the force opposing their free slip
    un = np.linalg.norm(u_free, axis=1)
    f[~stuck] = -(slip_bound[~stuck] / np.maximum(un[~stuck], 1e-300))[:, None] * u_free[~stuck]
    u_scale = max(float(np.abs(u_free).max()), 1e-300)
    f_scale = max(float(slip_bound.max()), float((mu_stick * N).max()), 1e-300)
    tiny = 1e-14 * u_scale
    for it in range(1, max_iterations + 1):
        u = (W @ f.ravel()).reshape(C, k) + u_free
        un = np.linalg.norm(u, axis=1)
        R = np.where(stuck[:, None], u, f + (slip_bound / np.maximum(un, tiny))[:, None] * u)
        # Jacobian = A W + P_D (+ eps on stuck rows); A = P_S + P_D G, G = mu N/|u| (I - u^u^T)
        uh = u / np.maximum(un, tiny)[:, None]
        G = (slip_bound / np.maximum(un, tiny))[:, None, None] * (np.eye(k)[None] - uh[:, :, None] * uh[:, None, :])
        blocks = np.where(stuck[:, None, None], np.eye(k)[None], G)
        A = sp.block_diag(list(blocks), format="csr") if k > 1 else sp.diags(blocks.ravel())
        P_D = sp.diags(np.repeat((~stuck).astype(float), k))
        P_S = sp.diags(np.repeat(stuck.astype(float), k) * eps)
        jac = (A @ W + P_D + P_S).tocsc()
        delta = spla.spsolve(jac, -R.ravel()).reshape(C, k)
        f = f + delta
        u = (W @ f.ravel()).reshape(C, k) + u_free
        fn = np.linalg.norm(f, axis=1)
        # active-set update
        to_slip = stuck & (fn > mu_stick * N * (1.0 + tol) + tol * f_scale)
        to_stick = ~stuck & (np.einsum("ij,ij->i", f, u) > 0.0)
        if to_slip.any() or to_stick.any():
            stuck = (stuck & ~to_slip) | to_stick
            # a contact that starts sliding gets the dynamic force opposing its trial slip
            # (the stick force it needed points against the slip: keep its direction, cap its size)
            s = to_slip
            f[s] *= (slip_bound[s] / np.maximum(fn[s], 1e-300))[:, None]
            continue
        un = np.linalg.norm(u, axis=1)
        R = np.where(stuck[:, None], u / u_scale,
                     (f + (slip_bound / np.maximum(un, tiny))[:, None] * u) / f_scale)
        if float(np.abs(R).max()) <= max(tol, 1e-9 * eps * f_scale / u_scale):
            return f, stuck, it, True
    return f, stuck, max_iterations, False


def solve_pgs(W, u_free, bound, sweeps=20000, tol=1e-13):
    """Projected Gauss-Seidel for |f_c| <= bound_c (a single friction coefficient): the slow,
    robust, independent oracle for ``solve_coulomb`` in tests.  Returns f (C, k), sweeps used."""
    C, k = u_free.shape
    W = sp.csr_matrix(W).toarray()
    f = np.zeros((C, k))
    for sweep in range(1, sweeps + 1):
        change = 0.0
        for c in range(C):
            s = slice(c * k, (c + 1) * k)
            Wcc = W[s, s]
            u = W[s] @ f.ravel() + u_free[c]
            trial = f[c] - np.linalg.solve(Wcc, u)
            norm = np.linalg.norm(trial)
            new = trial if norm <= bound[c] else trial * (bound[c] / norm)
            change = max(change, float(np.abs(new - f[c]).max()))
            f[c] = new
        if change <= tol * max(1.0, float(bound.max())):
            return f, sweep
    return f, sweeps


# ----------------------------------------------------------------- the terms
class _FrictionBase:
    name, kind = "friction", "friction"

    def __init__(self, mu_static, mu_dynamic, n_particles):
        self.mu_s, self.mu_d = mu_static, mu_dynamic
        self.history = History()
        self.heat = 0.0
        self.heat_particle = np.zeros(n_particles)
        self.last = None  # per-contact record of the last evaluation (for observers and tests)

    def _book_heat(self, a, b, heat_c):
        """Add per-contact heat: total, contact history, half to each particle (all at a wall)."""
        self.heat += float(heat_c.sum())
        n = len(self.heat_particle)
        pair = a >= 0
        self.heat_particle += 0.5 * np.bincount(b[pair], heat_c[pair], n) + 0.5 * np.bincount(a[pair], heat_c[pair], n)
        self.heat_particle += np.bincount(b[~pair], heat_c[~pair], n)

    @staticmethod
    def _apply(F, a, b, force):
        n = len(F)
        for ax in range(F.shape[1]):
            F[:, ax] += np.bincount(b, force[:, ax], n)
            pair = a >= 0
            F[:, ax] -= np.bincount(a[pair], force[pair, ax], n)


class ImplicitFriction(_FrictionBase):
    """Force term: the implicit static/dynamic Coulomb solve (module docstring)."""

    def __init__(self, mu_static, mu_dynamic, n_particles, tol=1e-10, max_iterations=50):
        super().__init__(mu_static, mu_dynamic, n_particles)
        self.tol, self.max_iterations = tol, max_iterations
        self.stats = {"solves": 0, "iterations": 0, "max_iterations": 0, "unconverged": 0, "seconds": 0.0}

    def __call__(self, ctx: ForceContext) -> None:
        t0 = time.perf_counter()
        a, b, n, N, key = gather_contacts(ctx)
        T = tangent_basis(n)
        F = ctx.forces
        F0 = sum(F[k] for k in F if k != self.kind)
        half = 0.5 * ctx.dt
        inv_m = np.repeat((1.0 / ctx.mass)[:, None], ctx.x.shape[1], axis=1)
        v_free = ctx.v + half * F0 * inv_m
        if ctx.plates is not None:
            ctx.plates.constrain(v_free, ctx.v, F0, half)
            inv_m = ctx.plates.inverse_mass(inv_m)
        J = contact_jacobian(a, b, T, len(ctx.x))
        W = half * (J @ sp.diags(inv_m.ravel()) @ J.T)
        u_free = (J @ v_free.ravel()).reshape(len(a), -1)
        sliding0 = self.history.lookup(key, "sliding", False)
        mu_stick = np.where(sliding0, self.mu_d, self.mu_s)
        f, stuck, iters, ok = solve_coulomb(W, u_free, N, mu_stick, self.mu_d, ~sliding0, self.tol, self.max_iterations)
        u_end = (W @ f.ravel()).reshape(f.shape) + u_free if len(a) else u_free
        force = np.einsum("cdk,ck->cd", T, f)
        self._apply(F[self.kind], a, b, force)
        heat_c = np.where(stuck, 0.0, self.mu_d * N * np.linalg.norm(u_end, axis=1) * ctx.dt)
        self._book_heat(a, b, heat_c)
        heat_hist = self.history.lookup(key, "heat", 0.0) + heat_c
        self.history.store(key, sliding=~stuck, heat=heat_hist)
        self.last = {"a": a, "b": b, "normal": n, "N": N, "f": f, "force": force, "stuck": stuck,
                     "mu_stick": mu_stick, "u_end": u_end, "heat": heat_hist, "key": key}
        st = self.stats
        st["solves"] += 1
        st["iterations"] += iters
        st["max_iterations"] = max(st["max_iterations"], iters)
        if not ok:
            st["unconverged"] += 1
            warnings.warn(f"implicit friction: Newton solve did not converge in {iters} iterations "
                          f"at step {ctx.step} ({len(a)} contacts)", RuntimeWarning, stacklevel=2)
        st["seconds"] += time.perf_counter() - t0


class SpringFriction(_FrictionBase):
    """Force term: the incremental tangential spring capped by Coulomb (module docstring)."""

    def __init__(self, mu_static, mu_dynamic, k_tangential, n_particles):
        super().__init__(mu_static, mu_dynamic, n_particles)
        self.k_t = k_tangential
        self.potential = 0.0

    def __call__(self, ctx: ForceContext) -> None:
        a, b, n, N, key = gather_contacts(ctx)
        d = ctx.x.shape[1]
        ft = self.history.lookup(key, "ft", np.zeros(d))
        sliding0 = self.history.lookup(key, "sliding", False)
        # turn the stored force into the current tangent plane, keeping its length
        old = np.linalg.norm(ft, axis=1)
        ft = ft - np.einsum("cd,cd->c", ft, n)[:, None] * n
        new = np.linalg.norm(ft, axis=1)
        ft *= np.where(new > 0, old / np.where(new > 0, new, 1.0), 0.0)[:, None]
        vb = ctx.v[b]
        va = np.where((a >= 0)[:, None], ctx.v[np.maximum(a, 0)], 0.0)
        dv = vb - va
        du = dv - np.einsum("cd,cd->c", dv, n)[:, None] * n
        trial = ft - self.k_t * ctx.dt * du
        tn = np.linalg.norm(trial, axis=1)
        bound = np.where(sliding0, self.mu_d, self.mu_s) * N
        sliding = tn > bound
        cap = self.mu_d * N
        scale = np.where(sliding, cap / np.where(tn > 0, tn, 1.0), 1.0)
        ft_new = trial * scale[:, None]
        # heat of a sliding contact: stored energy it loses plus the work put in over the drift
        # (the force in play during the drift was the stored one): U(f_t) - f_t . s - U(f_new)
        s_vec = ctx.dt * du
        heat_c = np.where(sliding, np.maximum(0.0, (np.einsum("cd,cd->c", ft, ft) - (tn * scale) ** 2)
                                              / (2.0 * self.k_t) - np.einsum("cd,cd->c", ft, s_vec)), 0.0)
        self._apply(ctx.forces[self.kind], a, b, ft_new)
        self._book_heat(a, b, heat_c)
        heat_hist = self.history.lookup(key, "heat", 0.0) + heat_c
        self.history.store(key, ft=ft_new, sliding=sliding, heat=heat_hist)
        self.potential = float(np.sum(ft_new * ft_new) / (2.0 * self.k_t))
        ctx.potential[self.name] = self.potential
        self.last = {"a": a, "b": b, "normal": n, "N": N, "force": ft_new, "stuck": ~sliding,
                     "trial": trial, "heat": heat_hist, "key": key}
