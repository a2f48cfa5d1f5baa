/* The implicit static/dynamic Coulomb friction solve (reference/friction.py ImplicitFriction and
 * reference/friction_schwarz.py), in C.
 *
 * The problem (the reference's module docstrings state it in full).  Every frictional contact c
 * (a, b) with unit normal n_c (a -> b), tangent basis T_c (DIM x K, K = DIM - 1) and normal force
 * N_c >= 0 carries a tangential force f_c (tangent coordinates, on b; -f_c on a).  The second kick
 * gives end-of-step slip velocities affine in f:
 *
 *     u = W f + u_free,   W = (dt/2) J M^-1 J^T,   u_free = J v_free,
 *     v_free = v_half + (dt/2) F0 / m   (F0: every other force; plates constrain v_free),
 *
 * M^-1 zero along a plate's velocity-driven axes and 1/M_plate along its force-driven ones.  With
 * the stick bounds mu_c N_c fixed, f is the minimiser of q(f) = f.W f/2 + u_free.f over
 * |f_c| <= mu_c N_c; the static/dynamic hysteresis is an outer loop over the bounds
 * (coulomb_loop: the reference's solve_coulomb, the same rules).
 *
 * The convex solve is the paper's parallel one: the contacts are split into fixed spatial blocks
 * (cubes of edge `fr_block` by contact centre, a grid anchored at the box's lower corner; one
 * block holding every contact when fr_block = 0), each extended by `fr_width` layers of coupled
 * contacts; one outer iteration solves every extended block with the outside frozen at the
 * current iterate (plus the proximal damping sigma diag(W_EE), sigma = 1e-3, when there is more
 * than one block), in parallel, and each contact takes its owner's value (restricted additive
 * Schwarz).  Every block reads the same iterate and writes only its own contacts: the result is
 * the same bits for any thread count.  Converged when the natural residual
 * max_c |f_c - P_c(f_c - rho_c u_c)| <= tol max_c bound_c (rho_c = 1/max diag W_cc).
 *
 * The local solve (local_bounded) is a primal active-set Newton method, as the reference's
 * solve_bounded: the working set S slides at its bound, the free block is solved exactly
 * (an envelope LDL^T factorisation in reverse Cuthill-McKee order), a ratio test adds contacts that
 * leave their disc (all at once until a working set repeats, then one at a time), negative
 * multipliers release contacts, and in 3D the slip directions are turned by a Newton step on the
 * circles (symmetric: the reduced Hessian Z^T (W + diag(mu_c)) Z, mu_c = -u_c.e_c / bound_c, with
 * Z the tangent of each sliding contact's circle; the reference uses the unsymmetric Jacobian of
 * the same conditions: same fixed point).  At the iteration cap projected Gauss-Seidel finishes.
 *
 * The solution u (hence every velocity) is unique; f is unique where the stuck network is not
 * statically indeterminate.  The contacts are ordered differently from the reference's, so the
 * two backends agree to the solver tolerance, not to round-off. */
#include <omp.h>
#include <stdlib.h>
#include <string.h>

#include "barrier.h"
#include "core.h"

#define K (DIM - 1)
#define KK (K * K)
#define LOCAL_TOL 0.1 /* the local solves' tolerance relative to the outer one (friction_schwarz.py) */
#define DAMPING 1e-3 /* sigma of the proximal term with more than one block (friction_schwarz.py) */
/* contact loops of at least this many run in parallel (a contact costs far more than a particle
 * does in the force passes; the results do not depend on it) */
#define FR_PAR_MIN 512

enum { ST_FREE = 0, ST_SLIDE = 1, ST_ZERO = 2 };

/* -------------------------------------------------------------------------- the local problem */
/* m contacts; row c of W: entries off[c] .. off[c] + len[c] (column col[e], block val[e*KK..],
 * row-major); u0 (m*K); bound (m) */
typedef struct {
  int m;
  int64_t *off, *dia; /* dia[c]: the entry of c's own block in its row (-1: none), NULL: search */
  int32_t *len, *col;
  double *val, *u0, *bound;
} lprob_t;

static double vnorm(const double *a) {
  if (K == 1) return fabs(a[0]); /* = sqrt(a^2) exactly in binary floating point, unless a^2 underflows */
  double r = a[0] * a[0];
  for (int k = 1; k < K; k++) r = r + a[k] * a[k];
  return sqrt(r);
}

/* row c of u = W f + u0 */
static inline void matvec_row(const lprob_t *P, int c, const double *f, double *u) {
  for (int k = 0; k < K; k++) {
    double acc = P->u0[c * K + k];
    for (int64_t e = P->off[c]; e < P->off[c] + P->len[c]; e++) {
      const double *B = P->val + e * KK + k * K;
      const double *fc = f + (int64_t)P->col[e] * K;
      for (int k2 = 0; k2 < K; k2++) acc = acc + B[k2] * fc[k2];
    }
    u[c * K + k] = acc;
  }
}

/* u = W f + u0 */
static void matvec(const lprob_t *P, const double *f, double *u) {
  for (int c = 0; c < P->m; c++) matvec_row(P, c, f, u);
}

static const double *diag_block(const lprob_t *P, int c) {
  if (P->dia) return P->dia[c] >= 0 ? P->val + P->dia[c] * KK : NULL;
  for (int64_t e = P->off[c]; e < P->off[c] + P->len[c]; e++)
    if (P->col[e] == c) return P->val + e * KK;
  return NULL;
}

/* reverse Cuthill-McKee order of the contact graph (rank -> contact); mark, queue: m + 1 ints */
static void rcm(const lprob_t *P, int *order, int *mark, int *queue) {
  const int m = P->m;
  /* the contacts by degree, ties by index (a stable counting sort, in `order`, which is written
   * only at the end): each component starts at the first unvisited contact of this list, the one
   * a scan for the least degree would pick, but in O(m) for all components together (a sparse
   * contact graph has hundreds of components in a block) */
  int *byd = order;
  for (int d = 0; d <= m; d++) mark[d] = 0;
  for (int c = 0; c < m; c++) mark[P->len[c] < m ? P->len[c] : m]++;
  for (int d = 0, acc = 0; d <= m; d++) {
    const int k = mark[d];
    mark[d] = acc;
    acc += k;
  }
  for (int c = 0; c < m; c++) byd[mark[P->len[c] < m ? P->len[c] : m]++] = c;
  for (int c = 0; c < m; c++) mark[c] = 0;
  int head = 0, tail = 0, next = 0;
  while (tail < m) {
    while (mark[byd[next]]) next++;
    const int start = byd[next]; /* an unvisited contact of least degree */
    mark[start] = 1;
    queue[tail++] = start;
    while (head < tail) {
      const int c = queue[head++];
      const int first = tail;
      for (int64_t e = P->off[c]; e < P->off[c] + P->len[c]; e++) {
        const int c2 = P->col[e];
        if (!mark[c2]) { mark[c2] = 1; queue[tail++] = c2; }
      }
      for (int i = first + 1; i < tail; i++) { /* the new ones by degree (stable) */
        int v = queue[i], j = i - 1;
        while (j >= first && P->len[queue[j]] > P->len[v]) { queue[j + 1] = queue[j]; j--; }
        queue[j + 1] = v;
      }
    }
  }
  for (int r = 0; r < m; r++) order[r] = queue[m - 1 - r];
}

/* ------------------------------------------------------------ envelope LDL^T of the reduced system */
typedef struct {
  int n;               /* dofs */
  int *first;          /* first column of each row */
  int64_t *row;        /* row r holds columns first[r] .. r at val[row[r] ..] */
  double *val, *D;
  int64_t cap;
} sky_t;

/* a block's factorised free block, kept for the step: the block's matrix is the same in every
 * Coulomb pass and outer iteration, so while its free set is too the factors are (reused as they
 * are: the same bits as refactorising) */
typedef struct {
  int valid, m;
  uint8_t *nd; /* the free set the factors belong to (dofs per contact) */
  sky_t S;
} fcache_t;

static void fcache_free(fcache_t *c) {
  free(c->nd); free(c->S.first); free(c->S.row); free(c->S.D); free(c->S.val);
}

/* column k of Z_c: a free contact (nd = K) has the unit vectors, a turning one (3D, nd = 1) its
 * circle's tangent tdir */
static const double unit_z[2] = {1.0, 0.0}; /* (unused stand-in when no contact turns) */

static void basis_vector(int nd, int k, const double *tdir, double z[K]) {
  for (int a = 0; a < K; a++) z[a] = nd == K ? (double)(a == k) : tdir[a];
}

/* Build the reduced Hessian H = Z^T (W + diag) Z over the contacts with nd[c] > 0 dofs: ST_FREE
 * contacts K dofs (the tangent coordinates), 3D turning contacts 1 dof along tdir[c].  Dofs are
 * numbered in RCM order (start[c]).  addF / addS: diagonal added to free dofs / per-contact to
 * turning dofs. */
static int sky_build(sky_t *S, const lprob_t *P, const int *order, const int *nd, const int *start,
                     const double *tdir, double addF, const double *addS) {
  const int m = P->m;
  int n = 0;
  for (int r = 0; r < m; r++) n += nd[order[r]];
  S->n = n;
  int64_t total = 0;
  for (int r = 0; r < m; r++) {
    const int c = order[r];
    if (!nd[c]) continue;
    int fc = start[c];
    for (int64_t e = P->off[c]; e < P->off[c] + P->len[c]; e++) {
      const int c2 = P->col[e];
      if (nd[c2] && start[c2] < fc) fc = start[c2];
    }
    for (int k = 0; k < nd[c]; k++) {
      const int R = start[c] + k;
      S->first[R] = fc;
      S->row[R] = total;
      total += R - fc + 1;
    }
  }
  if (total > S->cap) {
    double *nv = realloc(S->val, sizeof(double) * (size_t)total);
    if (!nv) return -1;
    S->val = nv;
    S->cap = total;
  }
  memset(S->val, 0, sizeof(double) * (size_t)total);
  for (int c = 0; c < m; c++) {
    if (!nd[c]) continue;
    for (int k = 0; k < nd[c]; k++) {
      const int R = start[c] + k;
      double z1[K];
      basis_vector(nd[c], k, tdir ? tdir + c * K : unit_z, z1);
      for (int64_t e = P->off[c]; e < P->off[c] + P->len[c]; e++) {
        const int c2 = P->col[e];
        if (!nd[c2]) continue;
        const double *B = P->val + e * KK;
        for (int k2 = 0; k2 < nd[c2]; k2++) {
          const int Cc = start[c2] + k2;
          if (Cc > R) continue;
          double z2[K];
          basis_vector(nd[c2], k2, tdir ? tdir + c2 * K : unit_z, z2);
          double v = 0.0;
          for (int a = 0; a < K; a++) {
            double w = 0.0;
            for (int b = 0; b < K; b++) w = w + B[a * K + b] * z2[b];
            v = v + z1[a] * w;
          }
          S->val[S->row[R] + (Cc - S->first[R])] += v;
        }
      }
      S->val[S->row[R] + (R - S->first[R])] += nd[c] == K ? addF : addS[c];
    }
  }
  return 0;
}

/* in place: L (unit lower, strictly below the diagonal) and D; a pivot <= pivmin makes its dof
 * inert (D = inf: it solves to 0) */
static void sky_factor(sky_t *S, double pivmin) {
  for (int R = 0; R < S->n; R++) {
    const int fR = S->first[R];
    double *LR = S->val + S->row[R] - fR; /* LR[j] = entry (R, j) */
    for (int j = fR; j < R; j++) {
      const int fj = S->first[j];
      const double *Lj = S->val + S->row[j] - fj;
      double t = LR[j];
      for (int k = fR > fj ? fR : fj; k < j; k++) t = t - LR[k] * S->D[k] * Lj[k];
      LR[j] = isinf(S->D[j]) ? 0.0 : t / S->D[j];
    }
    double d = LR[R];
    for (int k = fR; k < R; k++) d = d - LR[k] * LR[k] * S->D[k];
    S->D[R] = d > pivmin ? d : INFINITY;
  }
}

static void sky_solve(const sky_t *S, double *x) {
  for (int R = 0; R < S->n; R++) {
    const double *LR = S->val + S->row[R] - S->first[R];
    double t = x[R];
    for (int k = S->first[R]; k < R; k++) t = t - LR[k] * x[k];
    x[R] = t;
  }
  for (int R = 0; R < S->n; R++) x[R] = x[R] / S->D[R];
  for (int R = S->n - 1; R >= 0; R--) {
    const double *LR = S->val + S->row[R] - S->first[R];
    const double xr = x[R];
    for (int k = S->first[R]; k < R; k++) x[k] = x[k] - LR[k] * xr;
  }
}

/* ---------------------------------------------------------------- the local convex solve */
typedef struct {
  int *order, *mark, *queue, *nd, *start, *st;
  double *e, *u, *tgt, *d, *rhs, *tdir, *addS, *ftrial, *res;
  uint64_t *seen;
  sky_t S;
} lws_t;

static int lws_alloc(lws_t *w, int m, int maxit) {
  memset(w, 0, sizeof *w);
  const size_t mi = (size_t)(m + 1), mk = (size_t)(m + 1) * K;
  w->order = malloc(sizeof(int) * mi); w->mark = malloc(sizeof(int) * mi); w->queue = malloc(sizeof(int) * mi);
  w->nd = malloc(sizeof(int) * mi); w->start = malloc(sizeof(int) * mi); w->st = malloc(sizeof(int) * mi);
  w->e = malloc(sizeof(double) * mk); w->u = malloc(sizeof(double) * mk); w->tgt = malloc(sizeof(double) * mk);
  w->d = malloc(sizeof(double) * mk); w->rhs = malloc(sizeof(double) * mk); w->tdir = malloc(sizeof(double) * mk);
  w->addS = malloc(sizeof(double) * mi); w->ftrial = malloc(sizeof(double) * mk); w->res = malloc(sizeof(double) * mk);
  w->seen = malloc(sizeof(uint64_t) * (size_t)(maxit + 1));
  w->S.first = malloc(sizeof(int) * mk); w->S.row = malloc(sizeof(int64_t) * mk); w->S.D = malloc(sizeof(double) * mk);
  return (w->order && w->mark && w->queue && w->nd && w->start && w->st && w->e && w->u && w->tgt && w->d &&
          w->rhs && w->tdir && w->addS && w->ftrial && w->res && w->seen && w->S.first && w->S.row && w->S.D) ? 0 : -1;
}

static void lws_free(lws_t *w) {
  free(w->order); free(w->mark); free(w->queue); free(w->nd); free(w->start); free(w->st);
  free(w->e); free(w->u); free(w->tgt); free(w->d); free(w->rhs); free(w->tdir); free(w->addS);
  free(w->ftrial); free(w->res); free(w->seen); free(w->S.first); free(w->S.row); free(w->S.D); free(w->S.val);
}

static void project(double *fc, double b) {
  double fn = vnorm(fc);
  if (fn > b) {
    double sc = b / (fn > 0 ? fn : 1.0);
    for (int k = 0; k < K; k++) fc[k] = fc[k] * sc;
  }
}

/* number the dofs of the contacts with nd > 0 in RCM order */
static void number_dofs(const lprob_t *P, lws_t *w) {
  int next = 0;
  for (int r = 0; r < P->m; r++) {
    const int c = w->order[r];
    w->start[c] = next;
    next += w->nd[c];
  }
}

/* the reference's residual of the direction Newton step: slide (|u| > 0): f + b u/|u|; zero: f;
 * otherwise u; returns its 2-norm */
static double turn_residual(const lprob_t *P, const double *f, lws_t *w, double *u) {
  matvec(P, f, u);
  double r2 = 0.0;
  for (int c = 0; c < P->m; c++) {
    const double *uc = u + c * K, *fc = f + c * K;
    double un = vnorm(uc);
    for (int k = 0; k < K; k++) {
      double v;
      if (w->st[c] == ST_SLIDE && w->nd[c] == 1) v = fc[k] + P->bound[c] * uc[k] / (un > 0 ? un : 1.0);
      else if (w->st[c] == ST_ZERO) v = fc[k];
      else v = uc[k];
      r2 += v * v;
    }
  }
  return sqrt(r2);
}

/* 3D: one damped Newton step turning the slip directions (and re-solving the free block) */
static int turn_directions(const lprob_t *P, double *f, lws_t *w, double eps) {
  const int m = P->m;
  matvec(P, f, w->u);
  for (int c = 0; c < m; c++) {
    w->nd[c] = 0;
    if (w->st[c] == ST_FREE) w->nd[c] = K;
    if (w->st[c] == ST_SLIDE) {
      const double *uc = w->u + c * K, *fc = f + c * K;
      double un = vnorm(uc);
      if (un > 0.0) {
        double fn = vnorm(fc);
        w->nd[c] = 1;
        w->tdir[c * K] = -fc[1] / fn;
        w->tdir[c * K + 1] = fc[0] / fn;
        double lam = -(uc[0] * fc[0] + uc[1] * fc[1]) / fn;
        w->addS[c] = (lam > 0.0 ? lam : 0.0) / P->bound[c] + eps;
      }
    }
  }
  number_dofs(P, w);
  if (sky_build(&w->S, P, w->order, w->nd, w->start, w->tdir, eps, w->addS) != 0) return -1;
  double maxd = 0.0;
  for (int R = 0; R < w->S.n; R++) {
    double v = w->S.val[w->S.row[R] + (R - w->S.first[R])];
    if (v > maxd) maxd = v;
  }
  sky_factor(&w->S, 1e-15 * maxd);
  for (int c = 0; c < m; c++) {
    const double *uc = w->u + c * K;
    if (w->nd[c] == K)
      for (int k = 0; k < K; k++) w->rhs[w->start[c] + k] = -uc[k];
    else if (w->nd[c] == 1)
      w->rhs[w->start[c]] = -(w->tdir[c * K] * uc[0] + w->tdir[c * K + 1] * uc[1]);
  }
  sky_solve(&w->S, w->rhs);
  const double r0 = turn_residual(P, f, w, w->res);
  double alpha = 1.0;
  for (;;) {
    for (int c = 0; c < m; c++) {
      double *ft = w->ftrial + c * K;
      const double *fc = f + c * K;
      for (int k = 0; k < K; k++) ft[k] = fc[k];
      if (w->nd[c] == K) {
        for (int k = 0; k < K; k++) ft[k] = fc[k] + alpha * w->rhs[w->start[c] + k];
      } else if (w->nd[c] == 1) {
        const double dl = alpha * w->rhs[w->start[c]];
        for (int k = 0; k < K; k++) ft[k] = fc[k] + dl * w->tdir[c * K + k];
        double fn = vnorm(ft);
        for (int k = 0; k < K; k++) ft[k] = ft[k] * (P->bound[c] / (fn > 0 ? fn : 1.0));
      }
    }
    if (!(alpha > 1e-3) || turn_residual(P, w->ftrial, w, w->res) < r0) break;
    alpha *= 0.5;
  }
  memcpy(f, w->ftrial, sizeof(double) * (size_t)m * K);
  return 0;
}

/* the residual of one contact (u_c given) */
static double contact_residual(const lprob_t *P, int c, const double *f, const double *u);

static double natural_residual(const lprob_t *P, const double *f, double *u) {
  matvec(P, f, u);
  double r = 0.0;
  for (int c = 0; c < P->m; c++) {
    double v = contact_residual(P, c, f, u);
    if (v > r) r = v;
  }
  return r;
}

/* u_c = (W f + u0)_c and the natural residual of contact c */
static double row_residual(const lprob_t *P, int c, const double *f, double *u) {
  matvec_row(P, c, f, u);
  return contact_residual(P, c, f, u);
}

static double contact_residual(const lprob_t *P, int c, const double *f, const double *u) {
  double r = 0.0;
  {
    const double *B = diag_block(P, c);
    double dm = 0.0;
    for (int k = 0; k < K; k++) {
      double v = B ? B[k * K + k] : 0.0;
      v = v > 0.0 ? v : 1.0;
      if (v > dm) dm = v;
    }
    const double rho = 1.0 / dm;
    double t[K];
    for (int k = 0; k < K; k++) t[k] = f[c * K + k] - rho * u[c * K + k];
    project(t, P->bound[c]);
    for (int k = 0; k < K; k++) {
      double v = fabs(f[c * K + k] - t[k]);
      if (v > r) r = v;
    }
  }
  return r;
}

/* projected Gauss-Seidel (the fallback at the iteration cap); returns sweeps */
static int pgs(const lprob_t *P, double *f, double tol, int sweeps) {
  double bmax = 1.0;
  for (int c = 0; c < P->m; c++) if (P->bound[c] > bmax) bmax = P->bound[c];
  for (int sw = 1; sw <= sweeps; sw++) {
    double change = 0.0;
    for (int c = 0; c < P->m; c++) {
      const double *B = diag_block(P, c);
      if (!B) continue;
      double u[K];
      for (int k = 0; k < K; k++) {
        double acc = P->u0[c * K + k];
        for (int64_t e = P->off[c]; e < P->off[c] + P->len[c]; e++)
          for (int k2 = 0; k2 < K; k2++) acc = acc + P->val[e * KK + k * K + k2] * f[(int64_t)P->col[e] * K + k2];
        u[k] = acc;
      }
      double trial[K];
      if (K == 1) {
        if (!(B[0] != 0.0)) continue;
        trial[0] = f[c * K] - u[0] / B[0];
      } else {
        double det = B[0] * B[3] - B[1] * B[2];
        if (!(det != 0.0)) continue;
        trial[0] = f[c * K] - (B[3] * u[0] - B[1] * u[1]) / det;
        trial[K - 1] = f[c * K + K - 1] - (-B[2] * u[0] + B[0] * u[1]) / det;
      }
      project(trial, P->bound[c]);
      for (int k = 0; k < K; k++) {
        double ch = fabs(trial[k] - f[c * K + k]);
        if (ch > change) change = ch;
        f[c * K + k] = trial[k];
      }
    }
    if (change <= tol * bmax) return sw;
  }
  return sweeps;
}

static uint64_t hash_set(const int *st, int m) {
  uint64_t h = 1469598103934665603ULL;
  for (int c = 0; c < m; c++) {
    h ^= (uint64_t)(st[c] == ST_SLIDE) + 1ULL + ((uint64_t)c << 2);
    h *= 1099511628211ULL;
  }
  return h;
}

/* minimise f.W f/2 + u0.f over |f_c| <= bound_c from the warm start f (m*K, in/out).
 * Returns 1 converged, 0 not (after the PGS fallback), -1 out of memory; *iters: iterations. */
static int local_bounded(const lprob_t *P, double *f, double tol, int maxit, int *iters, lws_t *w,
                         int32_t *order_cache, uint8_t *order_known, fcache_t *fc) {
  const int m = P->m;
  *iters = 0;
  if (m == 0) return 1;
  double dsum = 0.0, u_scale = 0.0;
  for (int c = 0; c < m; c++) {
    const double *B = diag_block(P, c);
    for (int k = 0; k < K; k++) dsum += B ? B[k * K + k] : 0.0;
    for (int k = 0; k < K; k++) if (fabs(P->u0[c * K + k]) > u_scale) u_scale = fabs(P->u0[c * K + k]);
  }
  const double eps = 1e-12 * dsum / (double)(m * K);
  if (!(u_scale > 1e-300)) u_scale = 1e-300;
  /* the elimination order depends on the block's graph only, the same in every outer iteration
   * of a solve: computed once per block (order_cache, when given), then copied */
  if (order_cache && *order_known) {
    for (int r = 0; r < m; r++) w->order[r] = order_cache[r];
  } else {
    rcm(P, w->order, w->mark, w->queue);
    if (order_cache) {
      for (int r = 0; r < m; r++) order_cache[r] = w->order[r];
      *order_known = 1;
    }
  }
  for (int c = 0; c < m; c++) {
    double *fc = f + c * K;
    const double b = P->bound[c];
    project(fc, b);
    const double fn = vnorm(fc);
    w->st[c] = b <= 0.0 ? ST_ZERO : (fn >= b * (1.0 - 1e-9) ? ST_SLIDE : ST_FREE);
    for (int k = 0; k < K; k++) w->e[c * K + k] = fn > 0 ? fc[k] / fn : 0.0;
  }
  int aggressive = maxit, nseen = 0;
  for (int it = 1; it <= maxit; it++) {
    *iters = it;
    const uint64_t h = hash_set(w->st, m);
    for (int q = 0; q < nseen; q++)
      if (w->seen[q] == h && aggressive >= it) aggressive = it - 1; /* a cycle: one change at a time */
    w->seen[nseen++] = h;
    int nfree = 0;
    for (int c = 0; c < m; c++) {
      if (w->st[c] != ST_FREE)
        for (int k = 0; k < K; k++) f[c * K + k] = P->bound[c] > 0.0 ? P->bound[c] * w->e[c * K + k] : 0.0;
      w->nd[c] = w->st[c] == ST_FREE ? K : 0;
      nfree += w->st[c] == ST_FREE;
    }
    if (nfree) { /* the free block, exactly (with the compliance eps) */
      matvec(P, f, w->u);
      number_dofs(P, w);
      sky_t *S = &w->S;
      int known = 0;
      if (fc) { /* this block's factors, kept while its free set stays */
        S = &fc->S;
        known = fc->valid && fc->m == m;
        for (int c = 0; known && c < m; c++) known = fc->nd[c] == w->nd[c];
        if (!known && !fc->nd) {
          const size_t mk = (size_t)(m + 1) * K;
          fc->nd = malloc((size_t)m + 1);
          S->first = malloc(sizeof(int) * mk); S->row = malloc(sizeof(int64_t) * mk); S->D = malloc(sizeof(double) * mk);
          if (!fc->nd || !S->first || !S->row || !S->D) return -1;
        }
      }
      if (!known) {
        if (sky_build(S, P, w->order, w->nd, w->start, NULL, eps, NULL) != 0) return -1;
        double maxd = 0.0;
        for (int R = 0; R < S->n; R++) {
          double v = S->val[S->row[R] + (R - S->first[R])];
          if (v > maxd) maxd = v;
        }
        sky_factor(S, 1e-15 * maxd);
        if (fc) {
          fc->m = m;
          for (int c = 0; c < m; c++) fc->nd[c] = (uint8_t)w->nd[c];
          fc->valid = 1;
        }
      }
      for (int c = 0; c < m; c++)
        if (w->nd[c]) /* the step d of f_F: (W_FF + eps) (f_F + d) = -(u0_F + W_FS f_S), the reference's
                       * equation for the forces themselves (the compliance acts on f, not on the
                       * step: a step form, (W_FF + eps) d = -u_F, leaves a slip of eps / W times the
                       * warm start's, which can exceed the stick test's tol max|u_free| when a
                       * sliding contact stops) */
          for (int k = 0; k < K; k++) w->rhs[w->start[c] + k] = -w->u[c * K + k] - eps * f[c * K + k];
      sky_solve(S, w->rhs);
      double alpha = 1.0, best = INFINITY;
      int blocking = -1, nout = 0;
      for (int c = 0; c < m; c++) {
        if (w->st[c] != ST_FREE) continue;
        double *tc = w->tgt + c * K, *dc = w->d + c * K;
        const double *fc = f + c * K;
        for (int k = 0; k < K; k++) {
          dc[k] = w->rhs[w->start[c] + k];
          tc[k] = fc[k] + dc[k];
        }
        const double b = P->bound[c];
        if (vnorm(tc) > b * (1.0 + 1e-12)) { /* ratio test: where the step meets the circle */
          nout++;
          double A = 0, Bq = 0, Cq = -b * b;
          for (int k = 0; k < K; k++) { A += dc[k] * dc[k]; Bq += fc[k] * dc[k]; Cq += fc[k] * fc[k]; }
          double disc = Bq * Bq - A * Cq;
          double root = (-Bq + sqrt(disc > 0 ? disc : 0.0)) / (A > 0 ? A : 1.0);
          if (root < best) { best = root; blocking = c; }
        }
      }
      if (blocking >= 0) alpha = best < 0.0 ? 0.0 : (best > 1.0 ? 1.0 : best);
      if (blocking >= 0 && it <= aggressive) { /* every contact the step pushes out starts sliding */
        for (int c = 0; c < m; c++) {
          if (w->st[c] != ST_FREE) continue;
          double *tc = w->tgt + c * K;
          double tn = vnorm(tc);
          if (tn > P->bound[c] * (1.0 + 1e-12)) {
            for (int k = 0; k < K; k++) w->e[c * K + k] = tc[k] / tn;
            w->st[c] = ST_SLIDE;
          }
          for (int k = 0; k < K; k++) f[c * K + k] = tc[k];
        }
        continue;
      }
      for (int c = 0; c < m; c++)
        if (w->st[c] == ST_FREE)
          for (int k = 0; k < K; k++) f[c * K + k] = f[c * K + k] + alpha * w->d[c * K + k];
      if (blocking >= 0) {
        double *fb = f + blocking * K;
        double nb = vnorm(fb);
        for (int k = 0; k < K; k++) w->e[blocking * K + k] = nb > 0 ? fb[k] / nb : 0.0;
        if (!(nb > 0)) {
          double un = vnorm(P->u0 + blocking * K);
          for (int k = 0; k < K; k++) w->e[blocking * K + k] = -P->u0[blocking * K + k] / (un > 1e-300 ? un : 1e-300);
        }
        w->st[blocking] = ST_SLIDE;
        continue;
      }
    }
    matvec(P, f, w->u);
    int nrel = 0, worst = -1;
    double lw = INFINITY;
    for (int c = 0; c < m; c++) {
      if (w->st[c] != ST_SLIDE) continue;
      double lam = 0.0;
      for (int k = 0; k < K; k++) lam -= w->u[c * K + k] * w->e[c * K + k];
      if (lam < -tol * u_scale) {
        nrel++;
        if (lam < lw) { lw = lam; worst = c; }
      }
    }
    if (nrel) {
      if (it <= aggressive) {
        for (int c = 0; c < m; c++) {
          if (w->st[c] != ST_SLIDE) continue;
          double lam = 0.0;
          for (int k = 0; k < K; k++) lam -= w->u[c * K + k] * w->e[c * K + k];
          if (lam < -tol * u_scale) w->st[c] = ST_FREE;
        }
      } else {
        w->st[worst] = ST_FREE;
      }
      continue;
    }
    if (K > 1) { /* 3D: turn the slip directions to oppose the slip velocity */
      int turn = 0;
      for (int c = 0; c < m && !turn; c++) {
        if (w->st[c] != ST_SLIDE) continue;
        const double *uc = w->u + c * K;
        double un = vnorm(uc);
        if (!(un > tol * u_scale)) continue;
        double dd = 0.0;
        for (int k = 0; k < K; k++) { double t = -uc[k] / un - w->e[c * K + k]; dd += t * t; }
        if (sqrt(dd) > 10.0 * tol) turn = 1;
      }
      if (turn) {
        if (turn_directions(P, f, w, eps) != 0) return -1;
        for (int c = 0; c < m; c++)
          if (w->st[c] == ST_SLIDE) {
            double fn = vnorm(f + c * K);
            for (int k = 0; k < K; k++) w->e[c * K + k] = f[c * K + k] / (fn > 0 ? fn : 1.0);
          }
        continue;
      }
    }
    return 1;
  }
  int sweeps = pgs(P, f, tol, 2000);
  *iters = maxit + sweeps;
  double bmax = 1e-300;
  for (int c = 0; c < m; c++) if (P->bound[c] > bmax) bmax = P->bound[c];
  return natural_residual(P, f, w->u) <= tol * bmax;
}

/* ------------------------------------------------------------------ the global system */
typedef struct {
  int64_t C;
  int32_t *a, *b;    /* internal particles; a = -1: a wall */
  int64_t *hist;     /* >= 0: table pair; < 0: -(1 + wall contact index i * nw + w) */
  int32_t *q;        /* candidate index of a pair contact, -1 for a wall contact */
  double *T;         /* C * DIM * K: T[c][d][k] */
  double *N, *ufree, *udrift, *f, *mu, *slip0, *bound, *u;
  uint8_t *sl0, *stop0;
  lprob_t W;         /* the whole system (m = C) */
  int64_t *ioff;     /* particle incidence (CSR over internal particles) */
  int32_t *ic;
  double *centre;    /* C * DIM */
} sys_t;

static void tangent_basis(const double n[DIM], double *T) {
  if (DIM == 2) {
    T[0] = -n[1];
    T[1] = n[0];
    return;
  }
  int ax = 0; /* the coordinate axis least aligned with n (the first on ties, as np.argmin) */
  for (int d = 1; d < DIM; d++)
    if (fabs(n[d]) < fabs(n[ax])) ax = d;
  double e[3] = {0, 0, 0}, t1[3], t2[3];
  e[ax] = 1.0;
  t1[0] = n[1] * e[2] - n[2] * e[1];
  t1[1] = n[2] * e[0] - n[0] * e[2];
  t1[2] = n[0] * e[1] - n[1] * e[0];
  double ln = sqrt(t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2]);
  for (int d = 0; d < 3; d++) t1[d] = t1[d] / ln;
  t2[0] = n[1] * t1[2] - n[2] * t1[1];
  t2[1] = n[2] * t1[0] - n[0] * t1[2];
  t2[2] = n[0] * t1[1] - n[1] * t1[0];
  for (int d = 0; d < 3; d++) {
    T[d * K] = t1[d];
    T[d * K + 1] = t2[d];
  }
}

static void sys_free(sys_t *y) {
  free(y->a); free(y->b); free(y->hist); free(y->q); free(y->T); free(y->N); free(y->ufree); free(y->udrift);
  free(y->f); free(y->mu); free(y->slip0); free(y->bound); free(y->u); free(y->sl0); free(y->stop0);
  free(y->W.off); free(y->W.dia); free(y->W.len); free(y->W.col); free(y->W.val); free(y->ioff); free(y->ic); free(y->centre);
}

/* ------------------------------------------------------------------ the Schwarz iteration */
typedef struct {
  int nblk, mmax;  /* blocks; contacts of the largest extended block (the size of each thread's workspace) */
  int64_t *ooff, *eoff; /* owned / extended contacts of block k: own[ooff[k] ..), ext[eoff[k] ..) */
  int32_t *own, *ext;
} blocks_t;

typedef struct { int64_t cell[3]; int32_t c; } cellkey_t;

static int cmp_cellkey(const void *x, const void *y) {
  const cellkey_t *p = x, *q = y;
  for (int d = 0; d < DIM; d++)
    if (p->cell[d] != q->cell[d]) return p->cell[d] < q->cell[d] ? -1 : 1;
  return (p->c > q->c) - (p->c < q->c);
}

static int cmp_int32(const void *x, const void *y) {
  const int32_t a = *(const int32_t *)x, b = *(const int32_t *)y;
  return (a > b) - (a < b);
}

static int same_cell(const cellkey_t *p, const cellkey_t *q) {
  for (int d = 0; d < DIM; d++)
    if (p->cell[d] != q->cell[d]) return 0;
  return 1;
}

/* the fixed partition (by contact centre) and its extension by `width` layers of the graph of W */
/* contact c's block: the cell of edge fr_block holding its centre (every contact in cell 0 when
 * fr_block = 0) */
static void block_key(const lsm *s, const sys_t *y, int64_t c, cellkey_t *key) {
  for (int d = 0; d < 3; d++) key->cell[d] = 0;
  if (s->fr_block > 0.0)
    for (int d = 0; d < DIM; d++) key->cell[d] = (int64_t)floor((y->centre[c * DIM + d] - s->lower[d]) / s->fr_block);
  key->c = (int32_t)c;
}

/* the blocks from each contact's key (block_key; keys: C entries, reordered here) */
static int make_blocks(const lsm *s, const sys_t *y, cellkey_t *keys, blocks_t *B) {
  const int64_t C = y->C;
  memset(B, 0, sizeof *B);
  /* sort by (cell, contact): a counting sort over the occupied range of cells (stable, so the
   * contacts stay ascending within a cell) when that range is small, else qsort */
  int64_t lo[3] = {0, 0, 0}, hi[3] = {0, 0, 0}, span = 1;
  for (int64_t c = 0; c < C; c++)
    for (int d = 0; d < DIM; d++) {
      if (c == 0 || keys[c].cell[d] < lo[d]) lo[d] = keys[c].cell[d];
      if (c == 0 || keys[c].cell[d] > hi[d]) hi[d] = keys[c].cell[d];
    }
  for (int d = 0; d < DIM && span <= 4 * C + 1024; d++) span *= hi[d] - lo[d] + 1;
  int64_t *cnt = span <= 4 * C + 1024 ? calloc((size_t)span + 1, sizeof(int64_t)) : NULL;
  cellkey_t *sorted = cnt ? malloc(sizeof(cellkey_t) * (size_t)(C + 1)) : NULL;
  if (cnt && sorted) {
    for (int64_t c = 0; c < C; c++) {
      int64_t lin = 0;
      for (int d = 0; d < DIM; d++) lin = lin * (hi[d] - lo[d] + 1) + (keys[c].cell[d] - lo[d]);
      keys[c].c = (int32_t)c;
      cnt[lin + 1]++;
    }
    for (int64_t q = 0; q < span; q++) cnt[q + 1] += cnt[q];
    for (int64_t c = 0; c < C; c++) {
      int64_t lin = 0;
      for (int d = 0; d < DIM; d++) lin = lin * (hi[d] - lo[d] + 1) + (keys[c].cell[d] - lo[d]);
      sorted[cnt[lin]++] = keys[c];
    }
    memcpy(keys, sorted, sizeof(cellkey_t) * (size_t)C);
  } else {
    qsort(keys, (size_t)C, sizeof(cellkey_t), cmp_cellkey);
  }
  free(cnt);
  free(sorted);
  int nblk = 0;
  for (int64_t r = 0; r < C; r++) nblk += !(r > 0 && same_cell(&keys[r], &keys[r - 1]));
  B->nblk = nblk;
  B->ooff = malloc(sizeof(int64_t) * (size_t)(nblk + 1));
  B->own = malloc(sizeof(int32_t) * (size_t)(C + 1));
  if (!B->ooff || !B->own) return -1;
  int k = -1;
  for (int64_t r = 0; r < C; r++) {
    if (!(r > 0 && same_cell(&keys[r], &keys[r - 1]))) B->ooff[++k] = r;
    B->own[r] = keys[r].c;
  }
  B->ooff[nblk] = C;
  /* extension: breadth-first over `width` layers, each block on its own (in parallel: every block's
   * list depends on the graph only), then sorted ascending and concatenated in block order */
  int32_t **lists = calloc((size_t)nblk + 1, sizeof(int32_t *));
  int64_t *counts = calloc((size_t)nblk + 1, sizeof(int64_t));
  B->eoff = malloc(sizeof(int64_t) * (size_t)(nblk + 1));
  if (!lists || !counts || !B->eoff) { free(lists); free(counts); return -1; }
  int fail = 0;
#pragma omp parallel num_threads(s->threads) if(nblk >= 2) reduction(+ : fail)
  {
    uint8_t *member = calloc((size_t)(C + 1), 1);
    int32_t *list = malloc(sizeof(int32_t) * (size_t)(C + 1));
    if (!member || !list) fail += 1;
#pragma omp for schedule(dynamic, 4)
    for (int b = 0; b < nblk; b++) {
      if (!member || !list) continue;
      int64_t cnt = 0;
      for (int64_t r = B->ooff[b]; r < B->ooff[b + 1]; r++) { member[B->own[r]] = 1; list[cnt++] = B->own[r]; }
      int64_t lo = 0;
      for (int l = 0; l < s->fr_width; l++) {
        const int64_t hi = cnt;
        for (int64_t r = lo; r < hi; r++) {
          const int32_t c = list[r];
          for (int64_t e = y->W.off[c]; e < y->W.off[c] + y->W.len[c]; e++) {
            const int32_t c2 = y->W.col[e];
            if (!member[c2]) { member[c2] = 1; list[cnt++] = c2; }
          }
        }
        lo = hi;
      }
      for (int64_t r = 0; r < cnt; r++) member[list[r]] = 0;
      qsort(list, (size_t)cnt, sizeof(int32_t), cmp_int32);
      lists[b] = malloc(sizeof(int32_t) * (size_t)(cnt + 1));
      if (!lists[b]) { fail += 1; continue; }
      memcpy(lists[b], list, sizeof(int32_t) * (size_t)cnt);
      counts[b] = cnt;
    }
    free(member);
    free(list);
  }
  int64_t used = 0;
  for (int b = 0; b < nblk; b++) {
    B->eoff[b] = used;
    used += counts[b];
    if (counts[b] > B->mmax) B->mmax = (int)counts[b];
  }
  B->eoff[nblk] = used;
  B->ext = malloc(sizeof(int32_t) * (size_t)(used + 1));
  if (!B->ext) fail += 1;
  for (int b = 0; b < nblk; b++) {
    if (!fail) memcpy(B->ext + B->eoff[b], lists[b], sizeof(int32_t) * (size_t)counts[b]);
    free(lists[b]);
  }
  free(lists);
  free(counts);
  return fail ? -1 : 0;
}

static void blocks_free(blocks_t *B) { free(B->ooff); free(B->eoff); free(B->own); free(B->ext); }

/* The local problem of extended block E: W restricted to the block, the own blocks damped by
 * sigma (the proximal term), and u0 = u_free + the outside held at the iterate f - the damping
 * times f.  Its matrix part is the same in every Coulomb pass and outer iteration of a step, so it
 * is built once (lcache_build); only u0 and the bounds are made every time (lcache_u0).  ue/ucol
 * list, row by row in W's order, the entries that move u0: the outside ones and, with damping,
 * the own block. */
typedef struct {
  int valid;
  lprob_t P;     /* off, dia, len, col, val (u0, bound: the thread's) */
  int64_t *uoff, *ue;
  int32_t *ucol;
} lcache_t;

static void lcache_free(lcache_t *L) {
  free(L->P.off); free(L->P.dia); free(L->P.len); free(L->P.col); free(L->P.val);
  free(L->uoff); free(L->ue); free(L->ucol);
}

/* the matrix part of block E's local problem into L (once a step); loc: a (C) map filled with -1,
 * left so */
static int lcache_build(const sys_t *y, const int32_t *E, int m, double sigma, int32_t *loc, lcache_t *L) {
  const lprob_t *W = &y->W;
  int64_t nnz = 0;
  for (int r = 0; r < m; r++) nnz += W->len[E[r]];
  L->P.off = malloc(sizeof(int64_t) * (size_t)(m + 1));
  L->P.dia = malloc(sizeof(int64_t) * (size_t)(m + 1));
  L->P.len = malloc(sizeof(int32_t) * (size_t)(m + 1));
  L->P.col = malloc(sizeof(int32_t) * (size_t)(nnz + 1));
  L->P.val = malloc(sizeof(double) * (size_t)(nnz + 1) * KK);
  L->uoff = malloc(sizeof(int64_t) * (size_t)(m + 1));
  L->ue = malloc(sizeof(int64_t) * (size_t)(nnz + 1));
  L->ucol = malloc(sizeof(int32_t) * (size_t)(nnz + 1));
  if (!L->P.off || !L->P.dia || !L->P.len || !L->P.col || !L->P.val || !L->uoff || !L->ue || !L->ucol) return -1;
  for (int r = 0; r < m; r++) loc[E[r]] = r;
  L->P.m = m;
  int64_t at = 0, nu = 0;
  for (int r = 0; r < m; r++) {
    const int32_t c = E[r];
    L->P.off[r] = at;
    L->P.dia[r] = -1;
    L->uoff[r] = nu;
    for (int64_t e = W->off[c]; e < W->off[c] + W->len[c]; e++) {
      const int32_t c2 = W->col[e];
      const double *Bv = W->val + e * KK;
      if (loc[c2] >= 0) {
        if (c2 == c) L->P.dia[r] = at;
        L->P.col[at] = loc[c2];
        memcpy(L->P.val + at * KK, Bv, sizeof(double) * KK);
        if (c2 == c && sigma > 0.0) {
          for (int k = 0; k < K; k++) L->P.val[at * KK + k * K + k] = Bv[k * K + k] + sigma * Bv[k * K + k];
          L->ue[nu] = e, L->ucol[nu] = c2, nu++;
        }
        at++;
      } else {
        L->ue[nu] = e, L->ucol[nu] = c2, nu++;
      }
    }
    L->P.len[r] = (int32_t)(at - L->P.off[r]);
  }
  L->uoff[m] = nu;
  for (int r = 0; r < m; r++) loc[E[r]] = -1;
  L->valid = 1;
  return 0;
}

/* u0 and the bounds of block E, the updates in W's row order */
static void lcache_u0(const sys_t *y, const int32_t *E, int m, const double *f, double sigma, const lcache_t *L,
                      double *u0, double *bound) {
  const lprob_t *W = &y->W;
  for (int r = 0; r < m; r++) {
    const int32_t c = E[r];
    bound[r] = y->bound[c];
    double uc[K];
    for (int k = 0; k < K; k++) uc[k] = y->ufree[c * K + k];
    for (int64_t q = L->uoff[r]; q < L->uoff[r + 1]; q++) {
      const int32_t c2 = L->ucol[q];
      const double *Bv = W->val + L->ue[q] * KK;
      if (c2 == c) {
        for (int k = 0; k < K; k++) {
          const double D = sigma * Bv[k * K + k];
          uc[k] = uc[k] - D * f[c * K + k];
        }
      } else {
        for (int k = 0; k < K; k++)
          for (int k2 = 0; k2 < K; k2++) uc[k] = uc[k] + Bv[k * K + k2] * f[(int64_t)c2 * K + k2];
      }
    }
    for (int k = 0; k < K; k++) u0[r * K + k] = uc[k];
  }
}


/* ------------------------------------------------------------------ the solve's thread team */
/* The hysteresis passes and, inside each, the Schwarz outer iterations run in ONE parallel region:
 * with the library's passive OpenMP wait policy every parallel region (and every OpenMP barrier)
 * wakes the sleeping threads through the kernel, ~70 us each on the VMs measured, and a step of
 * the solve had ~27 of them: 1.9 ms a step of 10,000 grains at 2 threads, that did not shrink with
 * threads.  Phases are separated by the spin-then-yield barrier (barrier.h).  Contact loops work on
 * static slices (every contact's result depends on it alone); the reductions are maxima and ORs
 * (exact in any order); every thread takes the same decisions from the same shared values. */
typedef struct {
  lsm *s;
  sys_t *y;
  const blocks_t *B;
  uint8_t *raised, *was, *drop, *rise, *sliding, *stuck, *stopping; /* the hysteresis state per contact */
  double *s0n;                                                      /* |slip of the last step| */
  /* per block, for the step: elimination order, factorised free block, local matrix */
  int32_t *ocache;
  uint8_t *oknown;
  fcache_t *fcache;
  lcache_t *lcache;
  /* per thread: local-solver workspace, the block's iterate / u0 / bounds, contact -> local index */
  lws_t *ws;
  double **gs, **u0s, **bds;
  int32_t *locs;
  double *part;       /* per thread, 8 slots a cache line apart: 0 umax, 1 bmax, 2 residual, 3 any */
  atomic_int *rnext;  /* per run of blocks (one run per thread), the next block to hand out, 16 apart;
                       * two sets, for even and odd outer iterations */
  double *fn;         /* the iterate being built (thread 0 swaps it with y->f) */
  lsm_barrier bar;
  atomic_int failed;  /* out of memory in a local solve */
  int ok;            /* the last convex solve converged (written by thread 0) */
} team_t;

/* One hysteresis pass's convex solve: restricted additive Schwarz on the bounds y->bound from the
 * warm start y->f, run by every thread of the team (th of T).  Returns the outer iterations (the
 * same on every thread); leaves y->u = W y->f + u_free when it made at least one; tm->ok:
 * converged. */
static __attribute__((noinline)) int team_schwarz(team_t *tm, int th, int T, int *sense, int *gen, double threshold,
                                                  int64_t *unconv, int64_t *nits) {
  lsm *s = tm->s;
  sys_t *y = tm->y;
  const blocks_t *B = tm->B;
  const int64_t C = y->C, c0 = C * th / T, c1 = C * (th + 1) / T;
  const double sigma = B->nblk > 1 ? DAMPING : 0.0;
  int32_t *loc = tm->locs + (int64_t)th * (C + 1);
  lws_t *const wp = &tm->ws[th];
  double *const g = tm->gs[th];
  int outer = 0;
  double *f = y->f, *fn = tm->fn; /* this iterate, the next (every thread swaps its copies alike) */
  /* at least one outer iteration, even from a warm start within the tolerance: a stuck contact's
   * slip must be driven to zero at every step, or the residual slips the tolerance leaves
   * accumulate in the velocities step after step until the contact counts as sliding */
  for (;;) {
    /* iteration number *gen (over the whole solve) uses the counters of parity *gen & 1 */
    atomic_int *rnext = tm->rnext + 16 * T * (*gen & 1), *rlater = tm->rnext + 16 * T * (~*gen & 1);
    /* (1) the blocks: thread th first solves its own run (the same every iteration, so their
     * matrices and factors stay in its caches: handing every block out dynamically made the block
     * solves 11 % slower at 2 threads), then what is left of the others' runs; a ticket counter per
     * run hands each block out once.  Each block reads y->f and writes only its own contacts of fn. */
    for (int rr = 0; rr < T; rr++) {
      const int run = (th + rr) % T, rb1 = (int)((int64_t)B->nblk * (run + 1) / T);
      for (int b; (b = atomic_fetch_add(&rnext[run * 16], 1)) < rb1;) {
        const int32_t *E = B->ext + B->eoff[b];
        const int m = (int)(B->eoff[b + 1] - B->eoff[b]);
        /* the block's matrix part once a step (lcache), u0 and the bounds every time */
        lcache_t *L = tm->lcache + b;
        if (!L->valid && lcache_build(y, E, m, sigma, loc, L) != 0) {
          atomic_store(&tm->failed, 1); /* out of memory: the solve stops after this iteration */
          continue;
        }
        lprob_t Pv = L->P;
        Pv.u0 = tm->u0s[th];
        Pv.bound = tm->bds[th];
        lcache_u0(y, E, m, f, sigma, L, Pv.u0, Pv.bound);
        for (int r = 0; r < m; r++)
          for (int k = 0; k < K; k++) g[r * K + k] = f[(int64_t)E[r] * K + k];
        int its, conv = local_bounded(&Pv, g, LOCAL_TOL * s->fr_tol, s->fr_maxit, &its, wp, tm->ocache + B->eoff[b],
                                      tm->oknown + b, tm->fcache + b);
        if (conv < 0) atomic_store(&tm->failed, 1);
        *unconv += conv == 0;
        *nits += its;
        /* the owners' values (owned and extended lists are both ascending) */
        int r = 0;
        for (int64_t o = B->ooff[b]; o < B->ooff[b + 1]; o++) {
          const int32_t c = B->own[o];
          while (E[r] != c) r++;
          for (int k = 0; k < K; k++) fn[(int64_t)c * K + k] = g[r * K + k];
        }
      }
    }
    lsm_barrier_wait(&tm->bar, sense); /* fn is complete */
    if (th == 0) /* the next iteration's counters (their last use ended before the barrier above) */
      for (int k = 0; k < T; k++) atomic_store(&rlater[k * 16], (int)((int64_t)B->nblk * k / T));
    /* (2) u = W fn + u_free and the natural residual, on this thread's slice */
    double res = 0.0;
    for (int64_t c = c0; c < c1; c++) {
      double v = row_residual(&y->W, (int)c, fn, y->u);
      if (v > res) res = v;
    }
    tm->part[8 * th + 2] = res;
    lsm_barrier_wait(&tm->bar, sense); /* every slice's residual is in */
    /* (3) every thread takes the new iterate and the same decision from the same values (no third
     * barrier: a partial is rewritten only after the next iteration's first barrier) */
    outer++;
    *gen += 1;
    double rmax = 0.0;
    for (int k = 0; k < T; k++)
      if (tm->part[8 * k + 2] > rmax) rmax = tm->part[8 * k + 2];
    { double *tmp = f; f = fn; fn = tmp; } /* the new iterate (no copy) */
    const int ok = rmax <= threshold;
    if (atomic_load(&tm->failed) || ok || outer >= s->fr_maxit) {
      if (th == 0) { /* (read by the others only after the caller's next barrier) */
        y->f = f;
        tm->fn = fn;
        tm->ok = ok;
      }
      return outer;
    }
  }
}

/* the static/dynamic hysteresis loop (reference solve_coulomb), every thread of the team; returns
 * the outer iterations summed over the passes; leaves y->u = W y->f + u_free */
static int64_t team_coulomb(team_t *tm, int th, int T, int *ok_all, int64_t *unconv, int64_t *nits) {
  lsm *s = tm->s;
  sys_t *y = tm->y;
  const int64_t C = y->C, c0 = C * th / T, c1 = C * (th + 1) / T;
  const double mu_s = s->mu_s, mu_d = s->mu_d;
  int sense = 0, gen = 0;
  double um = 0.0;
  for (int64_t c = c0; c < c1; c++) {
    tm->was[c] = y->stop0[c];
    tm->raised[c] = tm->was[c];
    if (tm->raised[c]) y->mu[c] = mu_s;
    tm->s0n[c] = vnorm(y->slip0 + c * K);
    for (int k = 0; k < K; k++) if (fabs(y->ufree[c * K + k]) > um) um = fabs(y->ufree[c * K + k]);
  }
  tm->part[8 * th] = um;
  if (th == 0) /* the first outer iteration's block counters */
    for (int k = 0; k < T; k++) atomic_store(&tm->rnext[k * 16], (int)((int64_t)tm->B->nblk * k / T));
  lsm_barrier_wait(&tm->bar, &sense);
  double umax = 0.0;
  for (int k = 0; k < T; k++) if (tm->part[8 * k] > umax) umax = tm->part[8 * k];
  const double u_tol = s->fr_tol * (umax > 1e-300 ? umax : 1e-300);
  int64_t total = 0;
  *ok_all = 1;
  int u_current = 0; /* y->u = W y->f + u_free */
  for (int64_t pass = 0; pass < 2 * C + 1; pass++) {
    double bm = 1e-300;
    for (int64_t c = c0; c < c1; c++) {
      y->bound[c] = y->mu[c] * y->N[c];
      project(y->f + c * K, y->bound[c]);
      if (y->bound[c] > bm) bm = y->bound[c];
    }
    tm->part[8 * th + 1] = bm;
    lsm_barrier_wait(&tm->bar, &sense); /* the bounds and the projected warm start are in */
    double bmax = 1e-300;
    for (int k = 0; k < T; k++) if (tm->part[8 * k + 1] > bmax) bmax = tm->part[8 * k + 1];
    int its = 0;
    if (th == 0) tm->ok = 0; /* (thread 0 alone writes and reads ok) */
    if (s->fr_maxit > 0) its = team_schwarz(tm, th, T, &sense, &gen, s->fr_tol * bmax, unconv, nits);
    if (atomic_load(&tm->failed)) { total = -1; break; } /* (every thread sees it after the last barrier) */
    total += its;
    if (th == 0) *ok_all = *ok_all && tm->ok;
    if (its == 0) { /* no iteration made u: u = W f + u_free */
      for (int64_t c = c0; c < c1; c++) matvec_row(&y->W, (int)c, y->f, y->u);
      lsm_barrier_wait(&tm->bar, &sense);
    }
    u_current = 1;
    int any = 0;
    for (int64_t c = c0; c < c1; c++) {
      const double *uc = y->u + c * K;
      const double un = vnorm(uc);
      tm->sliding[c] = un > u_tol;
      const int protect = tm->raised[c] && !(tm->was[c] && un >= tm->s0n[c]);
      tm->drop[c] = tm->sliding[c] && y->mu[c] > mu_d && !protect;
      double us = 0.0;
      for (int k = 0; k < K; k++) us += uc[k] * y->slip0[c * K + k];
      tm->rise[c] = mu_s > mu_d && y->sl0[c] && !tm->raised[c] && !tm->was[c] && tm->sliding[c] && us < 0.0;
      any |= tm->drop[c] | tm->rise[c];
    }
    tm->part[8 * th + 3] = any;
    lsm_barrier_wait(&tm->bar, &sense); /* every slice's verdict is in */
    for (int k = 0; k < T; k++) any |= tm->part[8 * k + 3] != 0.0;
    if (!any) break;
    for (int64_t c = c0; c < c1; c++) { /* (the next pass's barrier orders these before any read) */
      if (tm->drop[c]) y->mu[c] = mu_d;
      if (tm->rise[c]) y->mu[c] = mu_s;
      tm->raised[c] = (tm->raised[c] && !tm->drop[c]) || tm->rise[c];
      if (tm->drop[c]) {
        tm->was[c] = 0;
        project(y->f + c * K, y->mu[c] * y->N[c]);
      }
    }
    u_current = 0;
  }
  if (total >= 0 && !u_current) { /* the pass cap ended the loop after an update */
    lsm_barrier_wait(&tm->bar, &sense);
    for (int64_t c = c0; c < c1; c++) matvec_row(&y->W, (int)c, y->f, y->u);
  }
  for (int64_t c = c0; total >= 0 && c < c1; c++) {
    tm->stopping[c] = tm->raised[c] && tm->sliding[c];
    tm->stuck[c] = !tm->sliding[c] || tm->stopping[c];
  }
  /* the blocks' caches of the step, freed by the thread that (mostly) made them: its own run */
  for (int b = (int)((int64_t)tm->B->nblk * th / T); b < (int)((int64_t)tm->B->nblk * (th + 1) / T); b++) {
    fcache_free(&tm->fcache[b]);
    lcache_free(&tm->lcache[b]);
  }
  return total;
}

/* The solve: allocates the team's state, runs team_coulomb on s->threads threads, frees.  Returns
 * the outer iterations (-1: out of memory); y->u = W y->f + u_free on return. */
static int64_t coulomb_loop(lsm *s, sys_t *y, const blocks_t *B, uint8_t *stuck, uint8_t *stopping, int *ok_all,
                            int64_t *local_unconv, int64_t *newton) {
  const int64_t C = y->C;
  const int nth = s->threads, mmax = B->mmax;
  team_t tm;
  memset(&tm, 0, sizeof tm);
  tm.s = s, tm.y = y, tm.B = B, tm.stuck = stuck, tm.stopping = stopping;
  tm.raised = malloc((size_t)C + 1), tm.was = malloc((size_t)C + 1), tm.drop = malloc((size_t)C + 1);
  tm.rise = malloc((size_t)C + 1), tm.sliding = malloc((size_t)C + 1);
  tm.s0n = malloc(sizeof(double) * (size_t)(C + 1));
  tm.ocache = malloc(sizeof(int32_t) * (size_t)(B->eoff[B->nblk] + 1));
  tm.oknown = calloc((size_t)B->nblk + 1, 1);
  tm.fcache = calloc((size_t)B->nblk + 1, sizeof(fcache_t));
  tm.lcache = calloc((size_t)B->nblk + 1, sizeof(lcache_t));
  tm.fn = malloc(sizeof(double) * (size_t)(C + 1) * K);
  tm.locs = malloc(sizeof(int32_t) * (size_t)(C + 1) * (size_t)nth);
  tm.ws = calloc((size_t)nth, sizeof(lws_t));
  tm.gs = calloc((size_t)nth, sizeof(double *)), tm.u0s = calloc((size_t)nth, sizeof(double *));
  tm.bds = calloc((size_t)nth, sizeof(double *));
  tm.part = calloc((size_t)nth * 8, sizeof(double));
  tm.rnext = malloc(sizeof(atomic_int) * 32 * (size_t)nth); /* two sets: even and odd iterations */
  int ready = tm.raised && tm.was && tm.drop && tm.rise && tm.sliding && tm.s0n && tm.ocache && tm.oknown &&
              tm.fcache && tm.lcache && tm.fn && tm.locs && tm.ws && tm.gs && tm.u0s && tm.bds && tm.part && tm.rnext;
  for (int th = 0; ready && th < nth; th++) {
    tm.gs[th] = malloc(sizeof(double) * (size_t)(mmax + 1) * K);
    tm.u0s[th] = malloc(sizeof(double) * (size_t)(mmax + 1) * K);
    tm.bds[th] = malloc(sizeof(double) * (size_t)(mmax + 1));
    ready = tm.gs[th] && tm.u0s[th] && tm.bds[th] && lws_alloc(&tm.ws[th], mmax, s->fr_maxit) == 0;
  }
  int64_t total = -1, ran = 0;
  if (ready) {
    memset(tm.locs, 0xff, sizeof(int32_t) * (size_t)(C + 1) * (size_t)nth); /* -1 */
    for (int k = 0; k < 2 * nth; k++) atomic_init(&tm.rnext[k * 16], 0); /* (set by team_coulomb) */
    atomic_init(&tm.failed, 0);
    y->W.u0 = y->ufree;
    y->W.bound = y->bound;
    int64_t unconv = 0, nits = 0, tot = 0;
    int ok = 1;
    const int par = B->nblk >= 2 || C >= FR_PAR_MIN;
#pragma omp parallel num_threads(nth) if(par) reduction(+ : unconv, nits)
    {
      const int th = omp_get_thread_num(), T = omp_get_num_threads();
#pragma omp single
      lsm_barrier_init(&tm.bar, T); /* (the implicit barrier after single) */
      int okt;
      int64_t t = team_coulomb(&tm, th, T, &okt, &unconv, &nits);
      if (th == 0) tot = t, ok = okt;
    }
    *local_unconv += unconv;
    *newton += nits;
    *ok_all = ok;
    total = tot;
    ran = 1; /* (team_coulomb freed the blocks' caches) */
  }
  for (int th = 0; th < nth; th++) {
    if (tm.ws) lws_free(&tm.ws[th]);
    if (tm.gs) free(tm.gs[th]);
    if (tm.u0s) free(tm.u0s[th]);
    if (tm.bds) free(tm.bds[th]);
  }
  free(tm.ws); free(tm.gs); free(tm.u0s); free(tm.bds); free(tm.part); free(tm.rnext); free(tm.fn); free(tm.locs);
  free(tm.raised); free(tm.was); free(tm.drop); free(tm.rise); free(tm.sliding); free(tm.s0n);
  free(tm.ocache); free(tm.oknown);
  for (int b = 0; !ran && tm.fcache && tm.lcache && b < B->nblk; b++) { fcache_free(&tm.fcache[b]); lcache_free(&tm.lcache[b]); }
  free(tm.fcache);
  free(tm.lcache);
  return total;
}

/* ------------------------------------------------------------------ the pass's set-up, per item */
/* the contacts of candidate block blk (touching pairs, not both in plates), from offset c */
static void fill_pairs(const lsm *s, sys_t *y, int64_t blk, int64_t c) {
  const int64_t q1 = (blk + 1) * LSM_BLK < s->C ? (blk + 1) * LSM_BLK : s->C;
  for (int64_t q = blk * LSM_BLK; q < q1; q++) {
    const int32_t p = s->cand[q];
    if (!s->ctouch[q] || (s->has_plates && s->plate[s->ti[p]] >= 0 && s->plate[s->tj[p]] >= 0)) continue;
    const int flip = s->tflip[p];
    y->a[c] = flip ? s->tj[p] : s->ti[p];
    y->b[c] = flip ? s->ti[p] : s->tj[p];
    y->hist[c] = p;
    y->q[c] = (int32_t)q;
    y->N[c] = s->cN[q] > 0.0 ? s->cN[q] : 0.0;
    c++;
  }
}

/* the touching walls, particle by particle, from offset c */
static void fill_walls(const lsm *s, sys_t *y, int64_t c) {
  const int n = s->n, nw = s->nw;
  for (int i = 0; i < n && nw; i++)
    for (int w = 0; w < nw; w++) {
      const int64_t hw = (int64_t)i * nw + w;
      if (!s->wtouch[hw]) continue;
      y->a[c] = -1;
      y->b[c] = i;
      y->hist[c] = -(1 + hw);
      y->q[c] = -1;
      y->N[c] = s->wN[hw] > 0.0 ? s->wN[hw] : 0.0;
      c++;
    }
}

/* particle i's free velocity and the solve's inverse mass (plates: 0 on driven axes, 1/M on forced) */
static void free_velocity(const lsm *s, int t, double h, int i, double *vfree, double *im) {
  const int pl = s->has_plates ? s->plate[i] : -1;
  for (int a = 0; a < DIM; a++) {
    vfree[(int64_t)i * DIM + a] = pl >= 0 ? s->pl_Vnew[pl * 3 + a] : s->v[t][a][i] + h * s->F[t][a][i] / s->m[i];
    im[(int64_t)i * DIM + a] = pl >= 0 ? (s->pl_vel[pl * 3 + a] ? 0.0 : 1.0 / s->pl_M[pl]) : 1.0 / s->m[i];
  }
}

/* contact c's geometry (normal, tangent basis, centre), warm start, last slip, free and drift slips */
static void contact_geometry(const lsm *s, sys_t *y, int t, const double *vfree, int64_t c) {
  const int nw = s->nw;
  const int32_t ia = y->a[c], ib = y->b[c];
  double nrm[DIM], g[DIM], sl[DIM];
  if (ia >= 0) {
    double dx[DIM];
    for (int a = 0; a < DIM; a++) dx[a] = s->x[t][a][ib] - s->x[t][a][ia];
    min_image(s, dx);
    double r = sqrt(dot(dx, dx));
    for (int a = 0; a < DIM; a++) {
      nrm[a] = dx[a] / r;
      double cen = s->x[t][a][ia] + 0.5 * dx[a];
      if (s->periodic[a]) cen = s->lower[a] + fmod(fmod(cen - s->lower[a], s->length[a]) + s->length[a], s->length[a]);
      y->centre[c * DIM + a] = cen;
    }
    const int32_t p = (int32_t)y->hist[c];
    for (int a = 0; a < DIM; a++) { g[a] = s->ft[a][p]; sl[a] = s->tsp[a][p]; }
    y->sl0[c] = s->tsl[p];
    y->stop0[c] = s->tstop[p];
  } else {
    const int64_t hw = -y->hist[c] - 1;
    const int w = (int)(hw % nw);
    for (int a = 0; a < DIM; a++) {
      nrm[a] = s->wn[w][a];
      y->centre[c * DIM + a] = s->x[t][a][ib];
      g[a] = s->wft[a][hw];
      sl[a] = s->wsp[a][hw];
    }
    y->sl0[c] = s->wsl[hw];
    y->stop0[c] = s->wstop[hw];
  }
  double *T = y->T + c * DIM * K;
  tangent_basis(nrm, T);
  for (int k = 0; k < K; k++) {
    double f0 = 0.0, s0 = 0.0, uf = 0.0, ud = 0.0;
    for (int a = 0; a < DIM; a++) {
      f0 += T[a * K + k] * g[a];
      s0 += T[a * K + k] * sl[a];
      double vb = vfree[(int64_t)ib * DIM + a], va = ia >= 0 ? vfree[(int64_t)ia * DIM + a] : 0.0;
      uf += T[a * K + k] * (vb - va);
      double wb = s->v[t][a][ib], wa = ia >= 0 ? s->v[t][a][ia] : 0.0;
      ud += T[a * K + k] * (wb - wa);
    }
    y->f[c * K + k] = f0;
    y->slip0[c * K + k] = s0;
    y->ufree[c * K + k] = uf;
    y->udrift[c * K + k] = ud;
  }
  y->mu[c] = y->sl0[c] ? s->mu_d : s->mu_s;
}

/* particle incidence (CSR, each particle's contacts ascending) and W's row offsets and storage */
static int incidence(sys_t *y, int n) {
  const int64_t C = y->C;
  for (int64_t c = 0; c < C; c++) {
    if (y->a[c] >= 0) y->ioff[y->a[c] + 1]++;
    y->ioff[y->b[c] + 1]++;
  }
  for (int i = 0; i < n; i++) y->ioff[i + 1] += y->ioff[i];
  int64_t *fill = malloc(sizeof(int64_t) * (size_t)(n + 1));
  if (!fill) return -1;
  memcpy(fill, y->ioff, sizeof(int64_t) * (size_t)(n + 1));
  for (int64_t c = 0; c < C; c++) {
    if (y->a[c] >= 0) y->ic[fill[y->a[c]]++] = (int32_t)c;
    y->ic[fill[y->b[c]]++] = (int32_t)c;
  }
  free(fill);
  int64_t tot = 0;
  for (int64_t c = 0; c < C; c++) {
    y->W.off[c] = tot;
    tot += (y->a[c] >= 0 ? y->ioff[y->a[c] + 1] - y->ioff[y->a[c]] : 0) + y->ioff[y->b[c] + 1] - y->ioff[y->b[c]];
  }
  y->W.col = malloc(sizeof(int32_t) * (size_t)(tot + 1));
  y->W.val = malloc(sizeof(double) * (size_t)(tot + 1) * KK);
  return y->W.col && y->W.val ? 0 : -1;
}

/* row c of W = (dt/2) J M^-1 J^T: h = dt/2, im the solve's inverse masses */
static void w_row(sys_t *y, const double *im, double h, int64_t c) {
  /* neighbours: the contacts at a_c, then at b_c (each list ascending); merge, summing c itself */
  int64_t at = y->W.off[c];
  const double *Tc = y->T + c * DIM * K;
  for (int side = 0; side < 2; side++) {
    const int32_t p = side ? y->b[c] : y->a[c];
    if (p < 0) continue;
    const double sp = side ? 1.0 : -1.0;
    for (int64_t e = y->ioff[p]; e < y->ioff[p + 1]; e++) {
      const int32_t c2 = y->ic[e];
      const double sq = (y->b[c2] == p) ? 1.0 : -1.0;
      const double *T2 = y->T + (int64_t)c2 * DIM * K;
      double blk[KK];
      int nz = 0;
      for (int k = 0; k < K; k++)
        for (int k2 = 0; k2 < K; k2++) {
          double v = 0.0;
          for (int a = 0; a < DIM; a++) v = v + Tc[a * K + k] * im[(int64_t)p * DIM + a] * T2[a * K + k2];
          blk[k * K + k2] = h * (sp * sq) * v;
          nz |= blk[k * K + k2] != 0.0;
        }
      if (!nz && c2 != c) continue; /* no coupling through a velocity-driven plate particle */
      int64_t pos = -1;
      for (int64_t e2 = y->W.off[c]; e2 < at; e2++)
        if (y->W.col[e2] == c2) pos = e2;
      if (pos < 0) {
        pos = at++;
        y->W.col[pos] = c2;
        for (int k = 0; k < KK; k++) y->W.val[pos * KK + k] = blk[k];
      } else {
        for (int k = 0; k < KK; k++) y->W.val[pos * KK + k] = y->W.val[pos * KK + k] + blk[k];
      }
    }
  }
  y->W.len[c] = (int32_t)(at - y->W.off[c]);
  /* ascending columns (insertion sort of a short row) */
  for (int64_t e = y->W.off[c] + 1; e < at; e++) {
    int32_t cv = y->W.col[e];
    double bv[KK];
    memcpy(bv, y->W.val + e * KK, sizeof bv);
    int64_t j = e - 1;
    while (j >= y->W.off[c] && y->W.col[j] > cv) {
      y->W.col[j + 1] = y->W.col[j];
      memcpy(y->W.val + (j + 1) * KK, y->W.val + j * KK, sizeof bv);
      j--;
    }
    y->W.col[j + 1] = cv;
    memcpy(y->W.val + (j + 1) * KK, bv, sizeof bv);
  }
  y->W.dia[c] = -1;
  for (int64_t e = y->W.off[c]; e < at; e++)
    if (y->W.col[e] == c) y->W.dia[c] = e;
}

/* contact block blk's forces (global frame, on b), heat and history; its sums into pp:
 * heat, sliding pairs, sliding wall contacts, wall contacts */
static void write_back(lsm *s, const sys_t *y, const uint8_t *stuck, const uint8_t *stopping, double dt, double *force,
                       double *heat_c, int64_t blk, double *pp) {
  const int64_t C = y->C;
  const int64_t c1 = (blk + 1) * LSM_BLK < C ? (blk + 1) * LSM_BLK : C;
  double heat = 0.0, nsl = 0.0, wsl = 0.0, wcn = 0.0;
  for (int64_t c = blk * LSM_BLK; c < c1; c++) {
    const double *T = y->T + c * DIM * K;
    double fg[DIM], sg[DIM];
    for (int a = 0; a < DIM; a++) {
      double v = 0.0, w = 0.0;
      for (int k = 0; k < K; k++) { v += T[a * K + k] * y->f[c * K + k]; w += T[a * K + k] * y->u[c * K + k]; }
      fg[a] = v;
      sg[a] = w;
      force[c * DIM + a] = v;
    }
    double hc = 0.0;
    if (!s->still_initial && (!stuck[c] || stopping[c]))
      hc = (stopping[c] ? s->mu_s : s->mu_d) * y->N[c] * vnorm(y->udrift + c * K) * dt;
    heat_c[c] = hc;
    heat += hc;
    if (y->a[c] >= 0) {
      const int32_t p = (int32_t)y->hist[c], q = y->q[c];
      for (int a = 0; a < DIM; a++) {
        s->ft[a][p] = fg[a];
        s->tsp[a][p] = sg[a];
        s->ffr[a][q] = s->ti[p] == y->b[c] ? fg[a] : -fg[a]; /* on the internal first particle */
      }
      s->tsl[p] = !stuck[c];
      s->tstop[p] = stopping[c];
      s->thad[p] = 1;
      nsl += !stuck[c];
    } else {
      const int64_t hw = -y->hist[c] - 1;
      for (int a = 0; a < DIM; a++) { s->wft[a][hw] = fg[a]; s->wsp[a][hw] = sg[a]; }
      s->wsl[hw] = !stuck[c];
      s->wstop[hw] = stopping[c];
      wsl += !stuck[c];
      wcn++;
    }
  }
  pp[0] = heat, pp[1] = nsl, pp[2] = wsl, pp[3] = wcn;
}

/* particle i: F += sum over its contacts as b of the force - as a; its share of the heat */
static void apply_friction(lsm *s, const sys_t *y, int t, const double *force, const double *heat_c, int i) {
  double A[DIM] = {0}, Bs[DIM] = {0}, hp = 0.0;
  for (int64_t e = y->ioff[i]; e < y->ioff[i + 1]; e++) {
    const int32_t c = y->ic[e];
    if (y->b[c] == i) for (int a = 0; a < DIM; a++) A[a] += force[c * DIM + a];
    else for (int a = 0; a < DIM; a++) Bs[a] += force[c * DIM + a];
    hp += y->a[c] >= 0 ? 0.5 * heat_c[c] : heat_c[c];
  }
  for (int a = 0; a < DIM; a++) s->F[t][a][i] = s->F[t][a][i] + (A[a] - Bs[a]);
  s->heat_n[i] = s->heat_p[i] + hp;
}

/* ------------------------------------------------------------------------------ the pass */
static void reset_pair_history(lsm *s, int32_t p) {
  for (int a = 0; a < DIM; a++) { s->ft[a][p] = 0.0; s->tsp[a][p] = 0.0; }
  s->tsl[p] = 0;
  s->tstop[p] = 0;
  s->thad[p] = 0;
}

#define TRY(expr) do { if (!(expr)) { rc = lsm_fail(-2, "out of memory (implicit friction)"); goto done; } } while (0)

/* F[t] holds every force but friction (and pl_Vnew the plates' free velocities); adds the
 * friction forces to F[t], books heat, stores the contact history */
int FN(lsm_implicit_pass)(lsm *s, int t, double dt) {
  const int n = s->n, nw = s->nw;
  const double h = 0.5 * dt;
  int rc = 0;
  sys_t y;
  memset(&y, 0, sizeof y);
  blocks_t B;
  memset(&B, 0, sizeof B);
  double *vfree = NULL, *im = NULL, *heat_c = NULL, *force = NULL;
  int64_t *qoff = NULL;
  uint8_t *stuck = NULL, *stopping = NULL;
  cellkey_t *keys = NULL;
  /* 1. the contacts: touching pairs (not both in plates) in candidate order, then touching walls;
   * counted per fixed block of candidates, then filled from each block's offset (in parallel) */
  const int64_t nqb = lsm_nblocks(s->C);
  TRY(qoff = calloc((size_t)nqb + 1, sizeof(int64_t)));
#pragma omp parallel for num_threads(s->threads) if(s->C >= FR_PAR_MIN) schedule(static)
  for (int64_t blk = 0; blk < nqb; blk++) {
    const int64_t q1 = (blk + 1) * LSM_BLK < s->C ? (blk + 1) * LSM_BLK : s->C;
    int64_t cnt = 0;
    for (int64_t q = blk * LSM_BLK; q < q1; q++) {
      const int32_t p = s->cand[q];
      for (int a = 0; a < DIM; a++) s->ffr[a][q] = 0.0;
      if (!s->ctouch[q] || (s->has_plates && s->plate[s->ti[p]] >= 0 && s->plate[s->tj[p]] >= 0)) {
        if (s->thad[p]) reset_pair_history(s, p);
        continue;
      }
      cnt++;
    }
    qoff[blk + 1] = cnt;
  }
  for (int64_t blk = 0; blk < nqb; blk++) qoff[blk + 1] += qoff[blk];
  int64_t C = qoff[nqb];
  if (nw)
    for (int64_t hw = 0; hw < (int64_t)n * nw; hw++) C += s->wtouch[hw];
  y.C = C;
  TRY(y.a = malloc(sizeof(int32_t) * (size_t)(C + 1)));
  TRY(y.b = malloc(sizeof(int32_t) * (size_t)(C + 1)));
  TRY(y.hist = malloc(sizeof(int64_t) * (size_t)(C + 1)));
  TRY(y.q = malloc(sizeof(int32_t) * (size_t)(C + 1)));
  TRY(y.T = malloc(sizeof(double) * (size_t)(C + 1) * DIM * K));
  TRY(y.centre = malloc(sizeof(double) * (size_t)(C + 1) * DIM));
  TRY(y.N = malloc(sizeof(double) * (size_t)(C + 1)));
  TRY(y.mu = malloc(sizeof(double) * (size_t)(C + 1)));
  TRY(y.bound = malloc(sizeof(double) * (size_t)(C + 1)));
  TRY(y.sl0 = malloc((size_t)(C + 1)));
  TRY(y.stop0 = malloc((size_t)(C + 1)));
  TRY(y.ufree = malloc(sizeof(double) * (size_t)(C + 1) * K));
  TRY(y.udrift = malloc(sizeof(double) * (size_t)(C + 1) * K));
  TRY(y.f = malloc(sizeof(double) * (size_t)(C + 1) * K));
  TRY(y.slip0 = malloc(sizeof(double) * (size_t)(C + 1) * K));
  TRY(y.u = malloc(sizeof(double) * (size_t)(C + 1) * K));
  TRY(vfree = malloc(sizeof(double) * (size_t)n * DIM));
  TRY(im = malloc(sizeof(double) * (size_t)n * DIM));
  TRY(y.ioff = calloc((size_t)n + 1, sizeof(int64_t)));
  TRY(y.ic = malloc(sizeof(int32_t) * (size_t)(2 * C + 1)));
  TRY(y.W.off = malloc(sizeof(int64_t) * (size_t)(C + 1)));
  TRY(y.W.len = malloc(sizeof(int32_t) * (size_t)(C + 1)));
  TRY(y.W.dia = malloc(sizeof(int64_t) * (size_t)(C + 1)));
  TRY(keys = malloc(sizeof(cellkey_t) * (size_t)(C + 1)));
  y.W.m = (int)C;
  /* 2.-4. one parallel region, phases between spin barriers (see the thread team's comment):
   * the contacts (pairs from each candidate block's offset; walls) and free velocities; each
   * contact's geometry, warm start and history; (thread 0) the particle incidence and W's row
   * offsets; W's block rows */
  int wfail = 0;
  {
    lsm_barrier bar;
#pragma omp parallel num_threads(s->threads) if(s->C >= FR_PAR_MIN || n >= LSM_PAR_MIN)
    {
      const int th = omp_get_thread_num(), T = omp_get_num_threads();
#pragma omp single
      lsm_barrier_init(&bar, T); /* (the implicit barrier after single) */
      int sense = 0;
      for (int64_t blk = nqb * th / T; blk < nqb * (th + 1) / T; blk++) fill_pairs(s, &y, blk, qoff[blk]);
      if (th == T - 1 && nw) fill_walls(s, &y, qoff[nqb]);
      for (int i = (int)((int64_t)n * th / T); i < (int)((int64_t)n * (th + 1) / T); i++) free_velocity(s, t, h, i, vfree, im);
      lsm_barrier_wait(&bar, &sense);
      for (int64_t c = C * th / T; c < C * (th + 1) / T; c++) {
        contact_geometry(s, &y, t, vfree, c);
        block_key(s, &y, c, &keys[c]);
      }
      if (th == 0) wfail = incidence(&y, n); /* (needs the contacts only) */
      lsm_barrier_wait(&bar, &sense);
      if (!wfail)
        for (int64_t c = C * th / T; c < C * (th + 1) / T; c++) w_row(&y, im, h, c);
    }
  }
  TRY(!wfail);
  /* 5. the solve */
  TRY(stuck = malloc((size_t)C + 1));
  TRY(stopping = malloc((size_t)C + 1));
  int ok = 1;
  int64_t iters = 0, lu = 0, newton = 0;
  if (C > 0) {
    if (make_blocks(s, &y, keys, &B) != 0) { rc = lsm_fail(-2, "out of memory (implicit friction blocks)"); goto done; }
    iters = coulomb_loop(s, &y, &B, stuck, stopping, &ok, &lu, &newton);
    if (iters < 0) { rc = lsm_fail(-2, "out of memory (implicit friction solve)"); goto done; }
    if (B.nblk <= 1) iters = newton; /* one block: count Newton iterations, as the reference's global solve */
    /* (coulomb_loop leaves y.u = W f + u_free: the end-of-step slips) */
  }
  /* 6. forces, heat, history */
  TRY(heat_c = malloc(sizeof(double) * (size_t)(C + 1)));
  TRY(force = malloc(sizeof(double) * (size_t)(C + 1) * DIM));
  /* per fixed block of contacts, the block sums added in block order; then per particle; one
   * parallel region */
  const int64_t ncb = lsm_nblocks(C);
  double *part = lsm_partials(s, ncb);
  {
    lsm_barrier bar;
#pragma omp parallel num_threads(s->threads) if(C >= FR_PAR_MIN || n >= LSM_PAR_MIN)
    {
      const int th = omp_get_thread_num(), T = omp_get_num_threads();
#pragma omp single
      lsm_barrier_init(&bar, T); /* (the implicit barrier after single) */
      int sense = 0;
      for (int64_t blk = ncb * th / T; blk < ncb * (th + 1) / T; blk++)
        write_back(s, &y, stuck, stopping, dt, force, heat_c, blk, part + blk * LSM_NPART);
      lsm_barrier_wait(&bar, &sense); /* every force is in */
      for (int i = (int)((int64_t)n * th / T); i < (int)((int64_t)n * (th + 1) / T); i++)
        apply_friction(s, &y, t, force, heat_c, i);
    }
  }
  double heat = 0.0;
  int64_t nsl = 0, wsl = 0, wcn = 0;
  for (int64_t blk = 0; blk < ncb; blk++) {
    const double *pp = part + blk * LSM_NPART;
    heat += pp[0], nsl += (int64_t)pp[1], wsl += (int64_t)pp[2], wcn += (int64_t)pp[3];
  }
  s->heat += heat;
  s->sliding = nsl;
  s->fr_pairs = C - wcn;
  s->wall_sliding = wsl;
  s->wall_contacts = wcn;
  s->e_fric = 0.0;
  s->fr_solves += 1;
  s->fr_iterations += iters;
  if (iters > s->fr_max_iterations) s->fr_max_iterations = iters;
  s->fr_unconverged += !ok;
  s->fr_local_unconverged += lu;
  s->fr_newton_iterations += newton;
done:
  sys_free(&y);
  blocks_free(&B);
  free(vfree); free(im); free(heat_c); free(force); free(stuck); free(stopping); free(qoff); free(keys);
  return rc;
}
