"""Coulomb friction between touching unbonded particles, and between particles and walls.

Particles do not rotate, so the relative tangential velocity of contact c between particle a
and particle b is the tangential part of v_b - v_a (a wall is a particle at rest).  n_c is the
unit normal from a to b (for a wall: the wall normal), T_c the (d, d-1) orthonormal tangent
basis, N_c >= 0 the normal force of this step (repulsion plus dashpot, explicit), and f_c the
tangential force on b in tangent coordinates (-f_c acts on a).  Two laws:

implicit (Place and Mora 1999; the precise formulation is this project's)
------------------------------------------------------------------------
The tangential forces of all contacts are the unknowns of one coupled system solved at every
force evaluation.  Velocity Verlet has two velocities per step: the half-step v(n+1/2), which
drifts the positions, and the reported v(n+1).  The force F(n+1) of an evaluation enters the
second kick of its step and the first kick of the next, so v(n+3/2) = v(n+1/2) + h M^-1 F(n+1)
with h = dt: the friction force is the impulse h f that takes the half-step velocity of the drift
just made to the half-step velocity of the next drift, and Coulomb's law is imposed on the slips
of that next drift (h = dt/2 at the initial evaluation, whose force enters one half kick only).
A stuck contact's positions then do not move at all, and its force is the static force
equilibrium needs, the same on every step (imposing stick on v(n+1) instead makes v(n+1/2)
change sign every step: a period-2 oscillation that never decays and puts a parity into every
force observable).  With v_free = v(n+1/2) + h M^-1 F0 (all other forces; the plates'
constraints applied over h) the slips of the next drift are affine in f:

    u = W f + u_free,    W = h J M^-1 J^T,    u_free = J v_free

(J: one (d-1)-row block per contact, +T^T at b and -T^T at a; M^-1 is zero along a plate's
velocity-driven axes and 1/M_plate along its force-driven axes; contacts between two plate
particles are left out: the plates are rigid and driven, so such forces would do nothing).  At each contact:

    stick:  u_c = 0                          and |f_c| <= mu_c N_c
    slip:   f_c = -mu_dynamic N_c u_c/|u_c|  with u_c != 0

where the stick bound mu_c is mu_static for a contact that was stuck at the previous step (or
is new) and mu_dynamic for one that was sliding: a sliding contact keeps sliding until
mu_dynamic N_c suffices to stop it, and when its slip would reverse it has stopped, so it is
tested for sticking against mu_static again (see ``solve_coulomb``).

With the stick bounds fixed these are the optimality conditions of a strictly convex problem,
minimise f.W f/2 + u_free.f over |f_c| <= mu_c N_c (W is positive definite when every contact
can move), solved by proximal point iterations (``solve_proximal``), each a projected Newton
method (``solve_bounded``): the sliding set is the working set, the stuck block is solved exactly
each iteration (one sparse LU solve), a projected search on the objective adds every contact the
step takes to its Coulomb circle, contacts whose slip velocity no longer opposes their force
(negative multipliers) are released, and in 3D a joint Newton step with the derivative of u/|u|
turns the slip directions.  Converged when no contact changes state or direction (tolerance
``tol`` on velocities relative to max |u_free|); on a stall or at the iteration cap, projected
Gauss-Seidel finishes from the last iterate.
A tiny compliance eps I (eps = 1e-12 of the mean diagonal of W) keeps statically
indeterminate stuck sets solvable.  Each solve is warm-started from the previous step's forces
and states.  The hysteresis is an outer loop (``solve_coulomb``): a contact bounded by
mu_static that ends up sliding gets mu_dynamic; a sliding contact whose slip would reverse has
stopped and is re-tested against mu_static ("stopping" while a reversed slip that mu_static cannot stop in one step
dies out); each bound changes at most twice, so the loop ends.  An unconverged solve is
counted (observable ``friction_unconverged``); ``Simulation.run`` warns of each with its step and
final residual.
Heat: minus the work of the impulse on the kinetic energy, -(h/2) f_c . (u_c^before + u_c^after),
the trapezoid of the two kicks it enters (u^before: the slip of the drift just made, u^after the
slip of the next one), so the energy ledger closes exactly for a fixed dt; in steady sliding it
is mu_d N_c |u_c| dt.  A contact stuck at both ends makes none, and a stop inside the step whose
discrete work comes out negative is clipped at 0 (``impulse_heat``).  If an adaptive dt changes
between the two kicks, the stick of a contact stopping in that step is off by the change (a
contact that stays stuck is exact: its u^before is already zero).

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
def project_discs(f: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """Radial projection of each contact force f_c (C, k) onto |f_c| <= bound_c."""
    norm = np.linalg.norm(f, axis=1)
    scale = np.where(norm > bound, bound / np.where(norm > 0, norm, 1.0), 1.0)
    return f * scale[:, None]


STALL = 5  # iterations without a decrease of q beyond round-off before solve_bounded hands over to PGS


def solve_bounded(W, u_free, bound, f0=None, tol=1e-10, max_iterations=500, sliding0=None):
    """Projected Newton method for the convex Coulomb problem with fixed bounds:
    minimise q(f) = f.W f/2 + u_free.f subject to |f_c| <= bound_c, whose optimality
    conditions are exactly: stick (u_c = (W f + u_free)_c = 0, |f_c| <= bound_c) or slip at the
    bound (f_c = bound_c e_c with u_c = -lambda_c e_c, lambda_c >= 0).

    The working set S holds the contacts taken to slide, each with its force fixed at
    bound_c e_c.  One iteration solves the stuck block exactly (Newton on the quadratic is one
    linear solve):  (W_FF + eps I) t_F = -(u_free_F + W_FS f_S),  then searches along the
    projected path f(alpha) = P(f + alpha (t - f)) (P: each free contact radially onto its disc)
    for the first alpha in 1, 1/2, 1/4, .. with the sufficient decrease
    q(f(alpha)) <= q(f) + 1e-4 u.(f(alpha) - f) (Armijo; Bertsekas' projected Newton), so every
    contact the path takes to its circle joins S at once (sliding along its force), and q falls at
    every step: no working set can come back.  Then every sliding contact whose u_c no longer
    opposes e_c (lambda_c < 0) leaves S, all at once; in 3D a sliding contact's direction e_c turns
    to -u_c/|u_c| by a Newton step on the circles when they differ by more than the tolerance,
    kept as far as q falls, and where no step of it lowers q, by moving each such contact in turn
    to its best point on its circle (``turn_on_circles``).
    Converged after a full step (alpha = 1) that changes nothing: then the free block satisfies
    u = 0 (up to eps) and every sliding contact has u opposite to its force.  (Replaced: the
    ratio-test active set, which stopped each step at the first circle it met and moved the whole
    overshoot into S at once: on shear events of examples/gouge2d_shear.toml it cycled and then
    took 25-2500 iterations a solve where this takes 4-25.)  When q stops falling by more than
    its round-off for ``STALL`` iterations (seen on 3D gouge, where the rest of the error lies
    along directions q cannot resolve), or at the cap, projected Gauss-Seidel finishes.
    The warm start's contacts on their circle with a non-negative multiplier start in S.
    ``sliding0`` is accepted for the interface of the inner solves and not used.
    Returns f, iterations, converged."""
    C, k = u_free.shape
    W = sp.csr_matrix(W)
    diag = W.diagonal()
    eps = 1e-12 * float(diag.mean()) if C else 0.0
    f = project_discs(np.zeros((C, k)) if f0 is None else np.array(f0, float), bound)
    zero_bound = bound <= 0.0  # no normal force: the contact carries no friction
    f[zero_bound] = 0.0
    fn = np.linalg.norm(f, axis=1)
    e = f / np.where(fn > 0, fn, 1.0)[:, None]
    u = (W @ f.ravel()).reshape(C, k) + u_free
    sliding = (fn >= bound * (1.0 - 1e-12)) & (fn > 0) & ~zero_bound & (np.einsum("ck,ck->c", u, e) <= 0.0)
    u_scale = max(float(np.abs(u_free).max()), 1e-300)
    b_max = max(float(bound.max(initial=0.0)), 1e-300)

    def q(ff):
        return 0.5 * float(ff.ravel() @ (W @ ff.ravel())) + float(u_free.ravel() @ ff.ravel())

    q_best, stalled = np.inf, 0
    for it in range(1, max_iterations + 1):
        # a stall: q no longer falls by more than its round-off (the rest of the error lies along
        # directions where q is flat to 1e-14, e.g. damped self-stress): projected Gauss-Seidel,
        # which needs no merit function, finishes (below)
        q_now = q(f)
        stalled = stalled + 1 if q_now > q_best - 1e-14 * abs(q_best) else 0
        q_best = min(q_best, q_now)
        if stalled > STALL:
            break
        fixed = sliding | zero_bound
        free = np.repeat(~fixed, k)
        changed = False
        if free.any():
            rhs = -(u_free.ravel() + W @ np.where(free, 0.0, f.ravel()))[free]
            Wff = (W[free][:, free] + eps * sp.eye(int(free.sum()))).tocsc()
            target = f.copy()
            target.reshape(-1)[free] = spla.spsolve(Wff, rhs)
            d = target - f
            g = u.ravel()  # the gradient of q at f
            q0, alpha = q_now, 1.0
            if not (np.isfinite(q0) and np.isfinite(d).all()):  # a blow-up under way: the engine's
                return target, it, False  # finiteness check reports it
            # at the free minimiser, or along a self-stress direction (W d ~ 0): the decrease is in
            # q's round-off, so the full step is taken as it is
            small = float(np.abs(d).max()) <= tol * b_max or abs(float(g @ d.ravel())) <= 1e-13 * abs(q0)
            while True:  # the projected search
                trial = f + alpha * d
                trial[~fixed] = project_discs(trial[~fixed], bound[~fixed])
                if small or q(trial) <= q0 + 1e-4 * float(g @ (trial - f).ravel()) or alpha < 1e-12:
                    break
                alpha *= 0.5
            f = trial
            changed = alpha < 1.0  # a partial step: not yet at the free block's minimiser
            tn = np.linalg.norm(f, axis=1)
            hit = ~fixed & ~zero_bound & (tn >= bound * (1.0 - 1e-12)) & (tn > 0)
            if hit.any():
                e[hit] = f[hit] / tn[hit, None]
                sliding |= hit
                changed = True
        u = (W @ f.ravel()).reshape(C, k) + u_free
        lam = -np.einsum("ck,ck->c", u, e)
        release = sliding & (lam < -tol * u_scale)
        if release.any():
            sliding[release] = False
            continue
        if changed:
            continue
        # 3D: turn slip directions to oppose the slip velocity, unless the natural residual says
        # it is done (a contact sliding at a slip near the tolerance has a direction that round-off
        # sets, which no turn can improve)
        if k > 1 and natural_residual(W, u_free, bound, f) > tol * b_max:
            un = np.linalg.norm(u, axis=1)
            want = -u / np.where(un > 0, un, 1.0)[:, None]
            turn = sliding & (un > tol * u_scale) & (np.linalg.norm(want - e, axis=1) > 10.0 * tol)
            if turn.any():
                # the Newton turn, kept only as far as q still falls (a turn alone can raise q, and
                # the working sets could then come back): searched along f + alpha (f_turn - f),
                # free contacts projected onto their discs, sliding ones onto their circles; where
                # no step lowers q, each contact to turn moves to its best point on its circle
                delta = _newton_directions(W, u_free, f, u, sliding & (un > 0), zero_bound, bound, eps) - f
                g, q0, alpha = u.ravel(), q(f), 1.0
                # (near the solution a turn changes q by less than its round-off: then the Newton
                # turn is taken as it is, where it converges quadratically)
                small = abs(float(g @ delta.ravel())) <= 1e-13 * abs(q0)
                while alpha >= 1e-12:
                    trial = f + alpha * delta
                    trial[~sliding] = project_discs(trial[~sliding], bound[~sliding])
                    ts = np.linalg.norm(trial[sliding], axis=1)
                    trial[sliding] *= (bound[sliding] / np.where(ts > 0, ts, 1.0))[:, None]
                    if small or q(trial) <= q0 + 1e-4 * float(g @ (trial - f).ravel()):
                        break
                    alpha *= 0.5
                if alpha >= 1e-12:
                    f = trial
                else:  # each contact to turn, one after the other, to its best point on its circle
                    f = turn_on_circles(W, u_free, f, np.flatnonzero(turn), bound)
                fs = np.linalg.norm(f, axis=1)
                e[sliding] = f[sliding] / np.where(fs[sliding] > 0, fs[sliding], 1.0)[:, None]
                u = (W @ f.ravel()).reshape(C, k) + u_free
                continue
        return f, it, True
    # a stall or the cap: finish with projected Gauss-Seidel from here (slow but convergent for
    # this convex problem), judged by the same natural residual
    f, sweeps = solve_pgs(W, u_free, bound, sweeps=2000, tol=tol, f0=f)
    return f, it + sweeps, natural_residual(W, u_free, bound, f) <= tol * b_max


def circle_minimiser(A, r, b):
    """argmin g.A g/2 + r.g over |g| = b for a symmetric positive definite 2x2 block A: the
    trust-region boundary solution g = -(A + mu I)^-1 r with mu the root of
    sum_i rho_i^2 / (a_i + mu)^2 = b^2 above -min(a) (A = Q diag(a) Q^T, rho = Q^T r), found by
    bisection (|g(mu)| falls monotonically in mu), 200 halvings at most."""
    a, Q = np.linalg.eigh(A)
    rho = Q.T @ r
    if not np.any(rho) or b <= 0.0:
        return np.zeros(2)
    lo, hi = -a[0], float(np.linalg.norm(r)) / b + abs(a[0])  # |g(hi)| <= |r| / (a_min + hi) <= b
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        g_norm = np.linalg.norm(rho / np.maximum(a + mid, 1e-300))
        lo, hi = (mid, hi) if g_norm > b else (lo, mid)
    g = Q @ (-rho / np.maximum(a + hi, 1e-300))
    return g * (b / np.linalg.norm(g))


def turn_on_circles(W, u_free, f, contacts, bound):
    """Block coordinate descent on the circles (3D): each contact c in turn, the others fixed, moves
    to the minimiser of q over |f_c| = bound_c (``circle_minimiser`` with A = W_cc and r = u_c -
    W_cc f_c, its slip without its own force), so q falls at every contact and u_c ends opposite
    to f_c."""
    f = f.copy()
    k = f.shape[1]
    W = sp.csr_matrix(W)
    for c in contacts:
        s = slice(c * k, (c + 1) * k)
        A = W[s, s].toarray()
        r = (W[s] @ f.ravel()) + u_free[c] - A @ f[c]
        f[c] = circle_minimiser(A, r, bound[c])
    return f


def _newton_directions(W, u_free, f, u, S, zero, bound, eps):
    """One Newton step (3D) on the stick rows u_F = 0 and the slip rows f_S + bound_S u_S/|u_S| = 0
    jointly: Jacobian rows W_F and e_S + G_S W_S with G = bound/|u| (I - u^ u^T).  Turns the
    slip directions with the derivative instead of a fixed-point update."""
    C, k = f.shape
    un = np.linalg.norm(u, axis=1)
    uh = u / np.where(un > 0, un, 1.0)[:, None]
    G = np.zeros((C, k, k))
    G[S] = (bound[S] / un[S])[:, None, None] * (np.eye(k)[None] - uh[S][:, :, None] * uh[S][:, None, :])
    rows_s = np.repeat(S, k).astype(float)
    rows_z = np.repeat(zero, k).astype(float)
    rows_f = 1.0 - rows_s - rows_z
    Gm = sp.block_diag(list(G), format="csr")
    jac = sp.diags(rows_f) @ W + sp.diags(rows_s) @ (sp.eye(C * k) + Gm @ W) + sp.diags(rows_z + eps * rows_f)
    def residual(ff):
        uu = (W @ ff.ravel()).reshape(C, k) + u_free
        nn = np.linalg.norm(uu, axis=1)
        hh = uu / np.where(nn > 0, nn, 1.0)[:, None]
        return np.where(S[:, None], ff + bound[:, None] * hh, np.where(zero[:, None], ff, uu))

    def on_circles(ff):
        fs = np.linalg.norm(ff[S], axis=1)
        ff[S] *= (bound[S] / np.where(fs > 0, fs, 1.0))[:, None]  # sliding contacts stay on their circle
        return ff

    R = np.where(S[:, None], f + bound[:, None] * uh, np.where(zero[:, None], f, u))
    step = spla.spsolve(jac.tocsc(), -R.ravel()).reshape(C, k)
    r0 = float(np.linalg.norm(R))
    alpha = 1.0
    while alpha > 1e-3:  # damped: accept the first step that lowers the residual
        trial = on_circles(f + alpha * step)
        if float(np.linalg.norm(residual(trial))) < r0:
            return trial
        alpha *= 0.5
    return on_circles(f + alpha * step)


PROXIMAL = 1e-6  # sigma of the proximal point iteration (solve_proximal)


def solve_proximal(W, u_free, bound, f0=None, tol=1e-10, max_iterations=500, sliding0=None, sigma=PROXIMAL):
    """The convex problem of ``solve_bounded`` by proximal point iterations: from f^0 = f0,

        f^(n+1) = argmin q(f) + (f - f^n).D (f - f^n)/2  over |f_c| <= bound_c,   D = sigma diag(W),

    each solved by ``solve_bounded`` warm-started from f^n, until the natural residual of the
    undamped problem is <= tol max(bound) (at least one iteration; at most ``max_iterations``).
    Why: a jammed packing's stuck network is statically indeterminate (W singular on it), and an
    undamped solve, whose stuck block then has only its 1e-12 compliance, amplifies round-off into
    self-stress forces that push contacts out of their discs (with the earlier ratio-test active
    set: 2500 iterations, unconverged, on a step of examples/gouge2d_shear.toml).  The damped problems are well conditioned (sigma = 1e-6: each
    a few Newton iterations), self-stress modes stay at the warm start's, and the other modes
    converge by a factor sigma / (lambda + sigma) per iteration: 1-3 iterations a step.  The fixed
    point is the undamped solution.  It is the one-block, no-overlap case of
    ``friction_schwarz.solve_schwarz`` (sigma there 1e-3, for the block iteration's sake); the
    native one-block solve is this iteration too.  Returns f, Newton iterations, converged."""
    from .friction_schwarz import solve_schwarz
    C = len(u_free)
    f, _, newton, ok = solve_schwarz(W, u_free, bound, [np.arange(C)], 0, tol, max_iterations, f0, 1, max_iterations,
                                     sigma)
    return f, newton, ok


def solve_coulomb(W, u_free, N, mu_stick, mu_dynamic, f0=None, tol=1e-10, max_iterations=500, sliding0=None,
                  mu_static=None, slip0=None, stopping0=None, inner=None):
    """The implicit static/dynamic friction conditions of the module docstring.

    Outer loop over the hysteresis: solve the convex problem with bounds mu_c N_c (``mu_stick``:
    mu_static for contacts stuck at the previous step, mu_dynamic for sliding ones) by
    ``solve_bounded``; then
      - a contact bounded by mu_static that ends up sliding now slides: its bound drops to
        mu_dynamic;
      - a contact that was sliding (``sliding0``) whose slip would now reverse against its
        previous slip ``slip0`` (C, k) has stopped, so it is tested for sticking against
        mu_static: its bound rises to mu_static (once, and it never drops again this step);
    and the problem is solved again from the last forces.  Each contact's bound rises at most
    once and drops at most once, so this ends after at most 2 C + 1 passes (in practice one or
    two).  A contact is stuck when its slip |u_c| <= tol * max(max|u_free|, max_c mu_s N_c W_cc) (else
    sliding, at mu_dynamic N_c).  A stopped contact that mu_static N_c cannot bring to rest in
    this step (possible where coupled contacts push it on) is "stopping": it
    carries exactly mu_static N_c against its small reversed slip and stays stopping (bound
    mu_static) over the next steps while that slip keeps shrinking, until it is at rest (it does
    not start sliding backwards at mu_dynamic: in continuous time it stopped within the step, and
    from rest only mu_static can be overcome).  ``stopping0`` marks the contacts stopping at the
    previous step; one whose slip grows again breaks free and slides at mu_dynamic.

    Returns f (C, k), stuck (C,) (stopping contacts included), Newton iterations (all passes),
    converged, stopping (C,).

    f0 (C, k), sliding0 (C,): a warm start (the previous step's forces and sliding states).
    inner: the convex solve of each pass, called like ``solve_bounded`` (the default) and
    returning (f, iterations, converged); e.g. ``friction_schwarz.solve_schwarz``'s."""
    C, k = u_free.shape
    if C == 0:
        return np.zeros((0, k)), np.zeros(0, bool), 0, True, np.zeros(0, bool)
    W = sp.csr_matrix(W)
    mu = np.asarray(mu_stick, float).copy()
    mu_s = float(mu.max()) if mu_static is None else float(mu_static)
    prev = np.zeros(C, bool) if sliding0 is None else np.asarray(sliding0, bool)
    was_stopping = np.zeros(C, bool) if stopping0 is None else np.asarray(stopping0, bool)
    raised = was_stopping.copy()
    mu[raised] = mu_s
    slip0_norm = np.zeros(C) if slip0 is None else np.linalg.norm(slip0, axis=1)
    # the slip scale: max |u_free|, or the slip the largest Coulomb force makes in one impulse
    # (mu_s N_c W_cc) if larger: a scene at rest has u_free ~ 0, where u_free alone would call
    # round-off sliding
    w_diag = W.diagonal().reshape(C, k)
    u_tol = tol * max(float(np.abs(u_free).max()), float((mu_s * N[:, None] * w_diag).max()), 1e-300)
    f, total, ok, start = f0, 0, True, sliding0
    solve = solve_bounded if inner is None else inner
    for _ in range(2 * C + 1):
        f, its, ok_pass = solve(W, u_free, mu * N, f, tol, max_iterations, start)
        start = None
        total += its
        ok = ok and ok_pass
        u = (W @ f.ravel()).reshape(C, k) + u_free
        sliding = np.linalg.norm(u, axis=1) > u_tol
        # stopping contacts keep mu_static while their slip shrinks (new ones: this step's first)
        protected = raised & ~(was_stopping & (np.linalg.norm(u, axis=1) >= slip0_norm))
        drop = sliding & (mu > mu_dynamic) & ~protected
        rise = np.zeros(C, bool)
        if slip0 is not None and mu_s > mu_dynamic:
            rise = prev & ~raised & ~was_stopping & sliding & (np.einsum("ck,ck->c", u, slip0) < 0.0)
        if not (drop.any() or rise.any()):
            break
        mu[drop] = mu_dynamic
        mu[rise] = mu_s
        raised = (raised & ~drop) | rise
        was_stopping &= ~drop
        f[drop] = project_discs(f[drop], mu[drop] * N[drop])
    stopping = raised & sliding
    return f, ~sliding | stopping, total, ok, stopping


def solve_pgs(W, u_free, bound, sweeps=20000, tol=1e-13, f0=None):
    """Projected Gauss-Seidel for |f_c| <= bound_c (a single friction coefficient): the slow,
    robust, independent oracle for ``solve_coulomb`` in tests, and the fallback when the Newton
    method hits its iteration cap.  Returns f (C, k), sweeps used."""
    C, k = u_free.shape
    W = sp.csr_matrix(W).toarray()
    f = np.zeros((C, k)) if f0 is None else np.array(f0, float)
    for sweep in range(1, sweeps + 1):
        change = 0.0
        for c in range(C):
            s = slice(c * k, (c + 1) * k)
            Wcc = W[s, s]
            if not np.any(Wcc):
                continue
            u = W[s] @ f.ravel() + u_free[c]
            trial = f[c] - np.linalg.lstsq(Wcc, u, rcond=None)[0]
            norm = np.linalg.norm(trial)
            new = trial if norm <= bound[c] else trial * (bound[c] / norm)
            change = max(change, float(np.abs(new - f[c]).max()))
            f[c] = new
        if change <= tol * max(1.0, float(bound.max())):
            return f, sweep
    return f, sweeps


def natural_residual(W, u_free, bound, f) -> float:
    """max_c |f_c - P_c(f_c - rho_c u_c)|, rho_c = 1 / max(diag W_cc), P_c the radial projection
    onto |f_c| <= bound_c: zero exactly at the optimality conditions (friction_schwarz.py, its
    convergence criterion)."""
    C, k = u_free.shape
    if C == 0:
        return 0.0
    u = (W @ f.ravel()).reshape(C, k) + u_free
    diag = W.diagonal()
    rho = 1.0 / np.where(diag > 0, diag, 1.0).reshape(C, k).max(axis=1)
    return float(np.abs(f - project_discs(f - rho[:, None] * u, bound)).max())


def impulse_heat(f, u_before, u_after, h, moving, moving0):
    """Heat (C,) of the friction impulse h f: minus its work on the kinetic energy,

        heat_c = -(h/2) f_c . (u_before_c + u_after_c),

    the trapezoid the two kicks it enters book exactly (u_before: the slip of the drift just made,
    u_after: the slip of the drift it acts on).  Zero for a contact stuck at both ends (no slip),
    and clipped at 0 where a contact stops inside the step and its discrete work comes out
    negative (then the O(dt^2) remainder stays in the energy residual)."""
    work = -0.5 * h * np.einsum("ck,ck->c", f, u_before + u_after)
    return np.where(moving | moving0, np.maximum(work, 0.0), 0.0)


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
        """Add per-contact heat: total, contact history, half to each particle (all at a wall).
        (A new per-particle array each time, so a snapshot of the old one stays valid.)"""
        self.heat += float(heat_c.sum())
        n = len(self.heat_particle)
        pair = a >= 0
        self.heat_particle = (self.heat_particle + 0.5 * np.bincount(b[pair], heat_c[pair], n)
                              + 0.5 * np.bincount(a[pair], heat_c[pair], n) + np.bincount(b[~pair], heat_c[~pair], n))

    def snapshot(self):
        """The state a failed step must put back (history.store and _book_heat replace arrays)."""
        h = self.history
        return h.keys, h.values, self.heat, self.heat_particle, self.last, getattr(self, "potential", None)

    def restore(self, snap) -> None:
        self.history.keys, self.history.values, self.heat, self.heat_particle, self.last, pot = snap
        if pot is not None:
            self.potential = pot

    @staticmethod
    def _apply(F, a, b, force):
        n = len(F)
        for ax in range(F.shape[1]):
            F[:, ax] += np.bincount(b, force[:, ax], n)
            pair = a >= 0
            F[:, ax] -= np.bincount(a[pair], force[pair, ax], n)


class ImplicitFriction(_FrictionBase):
    """Force term: the implicit static/dynamic Coulomb solve (module docstring).  ``subdomains``:
    None solves the coupled system at once; a block edge length (r0 units) solves it by
    overlapping spatial sub-systems instead (``friction_schwarz``, ``overlap_width`` layers)."""

    def __init__(self, mu_static, mu_dynamic, n_particles, tol=1e-10, max_iterations=500, subdomains=None,
                 overlap_width=2):
        super().__init__(mu_static, mu_dynamic, n_particles)
        self.tol, self.max_iterations = tol, max_iterations
        self.subdomains, self.overlap_width = subdomains, overlap_width
        self.stats = {"solves": 0, "iterations": 0, "max_iterations": 0, "unconverged": 0, "seconds": 0.0,
                      "last_iterations": 0, "last_residual": 0.0}

    def __call__(self, ctx: ForceContext) -> None:
        t0 = time.perf_counter()
        a, b, n, N, key = gather_contacts(ctx)
        if ctx.plates is not None:  # contacts inside the rigid plates transmit nothing: drop them
            inner = ctx.plates.mask[b] & np.where(a >= 0, ctx.plates.mask[np.maximum(a, 0)], False)
            a, b, n, N, key = a[~inner], b[~inner], n[~inner], N[~inner], key[~inner]
        T = tangent_basis(n)
        F = ctx.forces
        F0 = sum(F[k] for k in F if k != self.kind)
        # the impulse interval: this force enters the second kick of this step and the first of
        # the next (dt in all); at the initial evaluation only the first kick (dt/2)
        h = ctx.dt if ctx.drifted else 0.5 * ctx.dt
        inv_m = np.repeat((1.0 / ctx.mass)[:, None], ctx.x.shape[1], axis=1)
        v_free = ctx.v + h * F0 * inv_m
        if ctx.plates is not None:
            ctx.plates.constrain(v_free, ctx.v, F0, h)
            inv_m = ctx.plates.inverse_mass(inv_m)
        J = contact_jacobian(a, b, T, len(ctx.x))
        W = h * (J @ sp.diags(inv_m.ravel()) @ J.T)
        u_free = (J @ v_free.ravel()).reshape(len(a), ctx.x.shape[1] - 1)
        sliding0 = self.history.lookup(key, "sliding", False)
        mu_stick = np.where(sliding0, self.mu_d, self.mu_s)
        f0 = np.einsum("cdk,cd->ck", T, self.history.lookup(key, "force", np.zeros(ctx.x.shape[1])))
        slip0 = np.einsum("cdk,cd->ck", T, self.history.lookup(key, "slip", np.zeros(ctx.x.shape[1])))
        stopping0 = self.history.lookup(key, "stopping", False)
        if self.subdomains is None:  # the coupled system at once, by proximal point iterations
            f, stuck, iters, ok, stopping = solve_coulomb(W, u_free, N, mu_stick, self.mu_d, f0, self.tol,
                                                          self.max_iterations, sliding0, self.mu_s, slip0, stopping0,
                                                          inner=solve_proximal)
        else:  # the same problem, solved by overlapping spatial sub-systems (iterations: outer ones)
            from .friction_schwarz import contact_centres, partition_contacts, solve_coulomb_schwarz
            blocks = partition_contacts(contact_centres(ctx.x, a, b, ctx.space), self.subdomains, ctx.space.lower)
            f, stuck, iters, ok, stopping = solve_coulomb_schwarz(
                W, u_free, N, mu_stick, self.mu_d, blocks, self.overlap_width, f0, self.tol, self.max_iterations,
                sliding0, self.mu_s, slip0, stopping0, max_outer=self.max_iterations)
        u_end = (W @ f.ravel()).reshape(f.shape) + u_free if len(a) else u_free
        force = np.einsum("cdk,ck->cd", T, f)
        self._apply(F[self.kind], a, b, force)
        u_drift = (J @ ctx.v.ravel()).reshape(f.shape) if len(a) else u_free
        heat_c = impulse_heat(f, u_drift, u_end, h, moving=~stuck | stopping, moving0=sliding0 | stopping0)
        self._book_heat(a, b, heat_c)
        heat_hist = self.history.lookup(key, "heat", 0.0) + heat_c
        self.history.store(key, sliding=~stuck, stopping=stopping, heat=heat_hist, force=force,
                           slip=np.einsum("cdk,ck->cd", T, u_end))
        self.last = {"a": a, "b": b, "normal": n, "N": N, "f": f, "force": force, "stuck": stuck,
                     "mu_stick": mu_stick, "u_end": u_end, "heat": heat_hist, "key": key, "stopping": stopping}
        st = self.stats
        st["solves"] += 1
        st["iterations"] += iters
        st["max_iterations"] = max(st["max_iterations"], iters)
        st["last_iterations"] = iters
        # the final natural residual against the final states' bounds (mu_d N sliding, mu_s N
        # stuck or stopping), over the largest (Simulation warns when a solve did not converge)
        final_bound = np.where(~stuck & ~stopping, self.mu_d, self.mu_s) * N
        scale = max(float(final_bound.max(initial=0.0)), 1e-300)
        st["last_residual"] = natural_residual(W, u_free, final_bound, f) / scale
        st["unconverged"] += not ok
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
        if not ctx.drifted:  # the first evaluation, before any step: no displacement yet
            du = np.zeros_like(du)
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
