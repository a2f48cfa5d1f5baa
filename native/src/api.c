/* The public API (lsm.h): allocation, input checks, and the dispatch to the 2D / 3D kernels. */
#include <omp.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "core.h"

static _Thread_local char errbuf[512];

const char *lsm_error(void) { return errbuf; }
int lsm_version(void) { return 1; }

/* The instruction set this copy of the library was compiled for: 3 for x86-64-v3 (AVX2, built
 * as liblsm_x86_64_v3 beside the baseline), 1 for baseline x86-64 (SSE2) or another CPU family.
 * Both copies compute the same bits: no FMA contraction, and vectorised loops never reorder a sum. */
int lsm_isa(void) {
#if defined(__AVX2__)
  return 3;
#else
  return 1;
#endif
}

/* 1 when this CPU (and the OS) can run the x86-64-v3 copy */
int lsm_cpu_has_v3(void) {
#if (defined(__x86_64__) || defined(__i386__)) && defined(__GNUC__) && (defined(__clang__) || __GNUC__ >= 12)
  __builtin_cpu_init();
  return __builtin_cpu_supports("x86-64-v3") != 0;
#else
  return 0;
#endif
}

int lsm_fail(int code, const char *fmt, ...) {
  va_list ap;
  va_start(ap, fmt);
  vsnprintf(errbuf, sizeof errbuf, fmt, ap);
  va_end(ap);
  return code;
}

void *lsm_alloc(size_t bytes) { return calloc(1, bytes ? bytes : 1); }

#define ALLOC(ptr, count)                                        \
  do {                                                           \
    (ptr) = lsm_alloc(sizeof(*(ptr)) * (size_t)(count));         \
    if (!(ptr)) return lsm_fail(-2, "out of memory");            \
  } while (0)
#define REALLOC(ptr, count)                                                      \
  do {                                                                           \
    void *np_ = realloc((ptr), sizeof(*(ptr)) * (size_t)((count) > 0 ? (count) : 1)); \
    if (!np_) return lsm_fail(-2, "out of memory");                              \
    (ptr) = np_;                                                                 \
  } while (0)

/* the distinct blocks of first[off[i] ..) over the particles i of block b, in order of first
 * appearance, into out (when given); returns their count.  mark: nblk stamps, b + 1 = seen */
static int64_t sources_of(int n, int64_t b, const int32_t *off, const int32_t *first, int32_t *mark, int32_t *out) {
  const int i1 = (int)((b + 1) * LSM_BLK < n ? (b + 1) * LSM_BLK : n);
  int64_t m = 0;
  for (int i = (int)(b * LSM_BLK); i < i1; i++)
    for (int32_t e = off[i]; e < off[i + 1]; e++) {
      const int32_t sb = (int32_t)(first[e] / LSM_BLK);
      if (mark[sb] == b + 1) continue;
      mark[sb] = (int32_t)(b + 1);
      if (out) out[m] = sb;
      m++;
    }
  return m;
}

/* The source blocks of each particle block for the fused force pass (integrate.c lsm_fused_run):
 * for block b, the distinct blocks of first[e] over its particles i and e in [off[i], off[i+1])
 * (the first particles of the pairs whose second particle is i), in order of appearance.  CSR
 * into *src_off (nblk + 1) and *src (grown as needed, capacity *cap); each block on its own, so the
 * same lists for any thread count. */
int lsm_block_sources(int n, const int32_t *off, const int32_t *first, int32_t **src_off, int32_t **src,
                      int64_t *cap, int threads) {
  const int64_t nblk = lsm_nblocks(n);
  if (!*src_off && !(*src_off = lsm_alloc(sizeof(int32_t) * (size_t)(nblk + 1)))) return lsm_fail(-2, "out of memory");
  int32_t *so = *src_off;
  int err = 0;
  so[0] = 0;
  if (threads < 2 || n < LSM_PAR_MIN || nblk < 2) { /* one pass, the lists straight into place */
    int32_t *mark = calloc((size_t)(nblk > 0 ? nblk : 1), sizeof(int32_t));
    if (!mark) return lsm_fail(-2, "out of memory");
    for (int64_t b = 0; b < nblk; b++) {
      if (so[b] + nblk > *cap) { /* (a block has at most nblk sources) */
        int64_t nc = 2 * (so[b] + nblk) + 256;
        int32_t *ns = realloc(*src, sizeof(int32_t) * (size_t)nc);
        if (!ns) { free(mark); return lsm_fail(-2, "out of memory"); }
        *src = ns, *cap = nc;
      }
      so[b + 1] = so[b] + (int32_t)sources_of(n, b, off, first, mark, *src + so[b]);
    }
    free(mark);
    return 0;
  }
  /* in parallel: every block's count, then every block's list from its offset */
#pragma omp parallel num_threads(threads)
  {
    int32_t *mark = calloc((size_t)(nblk > 0 ? nblk : 1), sizeof(int32_t));
    if (!mark) {
#pragma omp atomic write
      err = 1;
    }
#pragma omp for schedule(static)
    for (int64_t b = 0; b < nblk; b++)
      if (mark) so[b + 1] = (int32_t)sources_of(n, b, off, first, mark, NULL);
#pragma omp single
    {
      for (int64_t b = 0; b < nblk; b++) so[b + 1] += so[b];
      if (!err && so[nblk] > *cap) {
        int64_t nc = (int64_t)so[nblk] + so[nblk] / 4 + 256;
        int32_t *ns = realloc(*src, sizeof(int32_t) * (size_t)nc);
        if (ns) *src = ns, *cap = nc;
        else err = 1;
      }
    }
    if (mark && !err) {
      for (int64_t b = 0; b < nblk; b++) mark[b] = 0;
#pragma omp for schedule(static)
      for (int64_t b = 0; b < nblk; b++) sources_of(n, b, off, first, mark, *src + so[b]);
    }
    free(mark);
  }
  return err ? lsm_fail(-2, "out of memory") : 0;
}

/* T per-thread histograms of n + 1 counts (s->chist, grown when more threads ask), or NULL */
int32_t *lsm_histograms(lsm *s, int T) {
  if (s->chist_T < T) {
    free(s->chist);
    s->chist = lsm_alloc(sizeof(int32_t) * (size_t)(s->n + 1) * (size_t)T);
    s->chist_T = s->chist ? T : 0;
  }
  return s->chist;
}

int lsm_grow_pairs(lsm *s, int64_t P) {
  if (P <= s->Pcap) return 0;
  int64_t cap = P + P / 4 + 16;
  REALLOC(s->ti, cap); REALLOC(s->tj, cap); REALLOC(s->tbond, cap); REALLOC(s->tr0, cap);
  REALLOC(s->tflip, cap);
  if (s->has_dashpot) REALLOC(s->tcd, cap);
  if (s->has_friction) {
    for (int a = 0; a < s->dim; a++) REALLOC(s->ft[a], cap);
    REALLOC(s->tsl, cap); REALLOC(s->thad, cap);
    if (s->implicit) {
      for (int a = 0; a < s->dim; a++) REALLOC(s->tsp[a], cap);
      REALLOC(s->tstop, cap);
    }
  }
  s->Pcap = cap;
  return 0;
}

int lsm_grow_cands(lsm *s, int64_t C) {
  if (C <= s->Ccap && s->Ccap > 0) return 0; /* (allocated once even for none: itouch's padding) */
  int64_t cap = C + C / 4 + 16;
  REALLOC(s->cand, cap); REALLOC(s->ctouch, cap); REALLOC(s->c_inc, 2 * cap);
  REALLOC(s->itouch, 2 * cap + 16); REALLOC(s->cpos2, cap); REALLOC(s->nearq, cap);
  { /* the records on 64-byte lines (a 2D record with dashpot and spring friction is one line);
     * not copied: the candidates are renumbered after a growth, and the pair pass rewrites the
     * record of every touching one (no other is read) */
    const size_t bytes = ((sizeof(double) * (size_t)cap * (size_t)s->cs + 63) / 64) * 64;
    free(s->crec);
    s->crec = aligned_alloc(64, bytes);
    if (!s->crec) return lsm_fail(-2, "out of memory");
  }
  if (s->has_friction) REALLOC(s->cN, cap);
  s->Ccap = cap;
  return 0;
}

double *lsm_partials(lsm *s, int64_t nblocks) {
  if (nblocks * LSM_NPART > s->part_cap) {
    int64_t cap = nblocks * LSM_NPART + 64;
    double *p = realloc(s->part, sizeof(double) * (size_t)cap);
    if (!p) return NULL; /* callers size this once at init (lsm_init reserves the largest) */
    s->part = p;
    s->part_cap = cap;
  }
  return s->part;
}

lsm *lsm_new(const double *p, const int64_t *ip) {
  if (!p || !ip) { lsm_fail(-1, "null parameter array"); return NULL; }
  int dim = (int)ip[LSM_I_DIM];
  int64_t n = ip[LSM_I_N];
  if (dim != 2 && dim != 3) { lsm_fail(-1, "dim = %d: must be 2 or 3", dim); return NULL; }
  if (n < 1 || n > 2000000000LL) { lsm_fail(-1, "n = %lld: must be in 1 .. 2e9", (long long)n); return NULL; }
  if (ip[LSM_I_THREADS] < 1 || ip[LSM_I_THREADS] > 4096) {
    lsm_fail(-1, "threads = %lld: must be >= 1", (long long)ip[LSM_I_THREADS]);
    return NULL;
  }
  for (int k = 0; k < LSM_P_COUNT; k++)
    if (!isfinite(p[k]) && k != LSM_P_DT_STABLE && k != LSM_P_DT_MAX) {
      lsm_fail(-1, "parameter %d is not finite", k);
      return NULL;
    }
  lsm *s = calloc(1, sizeof(lsm));
  if (!s) { lsm_fail(-2, "out of memory"); return NULL; }
  s->dim = dim;
  s->n = (int)n;
  s->threads = (int)ip[LSM_I_THREADS];
  s->k_bond = p[LSM_P_K_BOND];
  s->k_contact = p[LSM_P_K_CONTACT];
  s->zeta = p[LSM_P_ZETA];
  s->alpha = p[LSM_P_ALPHA];
  s->gamma = p[LSM_P_DAMPING];
  for (int a = 0; a < 3; a++) {
    s->g[a] = p[LSM_P_GX + a];
    s->lower[a] = p[LSM_P_LOWER_X + a];
    s->length[a] = p[LSM_P_LENGTH_X + a];
    s->half[a] = 0.5 * s->length[a];
    s->periodic[a] = a < dim && ip[LSM_I_PERIODIC_X + a] != 0;
    if (s->periodic[a]) s->any_periodic = 1;
  }
  s->dt = p[LSM_P_DT];
  s->dt_stable = p[LSM_P_DT_STABLE];
  s->dt_min = p[LSM_P_DT_MIN];
  s->dt_max = p[LSM_P_DT_MAX];
  s->max_move = p[LSM_P_MAX_MOVE];
  s->mu_s = p[LSM_P_MU_S];
  s->mu_d = p[LSM_P_MU_D];
  s->k_t = p[LSM_P_K_T];
  s->adaptive = ip[LSM_I_ADAPTIVE] != 0;
  if (ip[LSM_I_FRICTION] < 0 || ip[LSM_I_FRICTION] > 2) {
    lsm_fail(-1, "friction = %lld: must be 0 (none), 1 (spring) or 2 (implicit)", (long long)ip[LSM_I_FRICTION]);
    free(s);
    return NULL;
  }
  if (ip[LSM_I_FRICTION] == 2 && (!(p[LSM_P_FR_TOL] > 0.0) || !(p[LSM_P_FR_BLOCK] >= 0.0) || ip[LSM_I_FR_MAXIT] < 1 ||
                                  ip[LSM_I_FR_MAXIT] > 100000000 || ip[LSM_I_FR_WIDTH] < 0 || ip[LSM_I_FR_WIDTH] > 1000)) {
    lsm_fail(-1, "implicit friction: tolerance %g must be > 0, block edge %g >= 0, iteration cap %lld >= 1, "
             "overlap width %lld in 0..1000", p[LSM_P_FR_TOL], p[LSM_P_FR_BLOCK], (long long)ip[LSM_I_FR_MAXIT],
             (long long)ip[LSM_I_FR_WIDTH]);
    free(s);
    return NULL;
  }
  s->has_friction = ip[LSM_I_FRICTION] >= 1;
  s->implicit = ip[LSM_I_FRICTION] == 2;
  s->fr_tol = p[LSM_P_FR_TOL];
  s->fr_block = p[LSM_P_FR_BLOCK];
  s->fr_maxit = (int)ip[LSM_I_FR_MAXIT];
  s->fr_width = (int)ip[LSM_I_FR_WIDTH];
  s->has_gravity = ip[LSM_I_GRAVITY] != 0;
  s->initial_no_slip = ip[LSM_I_INITIAL_NO_SLIP] != 0;
  s->has_dashpot = s->zeta > 0.0;
  s->has_damping = s->gamma > 0.0;
  s->has_diss = s->has_dashpot || s->has_damping;
  { /* the candidate record: repulsion, dashpot, friction, heat (only what the scene has), kept
     * at an even length so that 2D records are whole 16-byte pairs */
    const int d = s->dim, spring = s->has_friction && !s->implicit;
    s->co_ffr = lsm_rec_ffr(d, s->has_dashpot), s->co_heat = s->co_ffr + d * s->has_friction;
    s->cs = (s->co_heat + spring + 1) & ~1;
  }
  s->dt_lo = INFINITY;
  s->dt_hi = 0.0;
  return s;
}

static int alloc_particles(lsm *s) {
  const int n = s->n;
  for (int b = 0; b < 3; b++)
    for (int a = 0; a < s->dim; a++) {
      ALLOC(s->x[b][a], n); ALLOC(s->v[b][a], n); ALLOC(s->F[b][a], n);
      if (s->has_diss) ALLOC(s->Fd[b][a], n);
    }
  for (int a = 0; a < s->dim; a++) ALLOC(s->disp[a], n);
  ALLOC(s->m, n); ALLOC(s->rad, n); ALLOC(s->scratch, n);
  ALLOC(s->perm, n); ALLOC(s->iperm, n); ALLOC(s->plate, n);
  ALLOC(s->c_off1, n + 1); ALLOC(s->c_ioff, n + 1); ALLOC(s->toff, n + 1);
  if (s->has_friction) { ALLOC(s->heat_p, n); ALLOC(s->heat_n, n); }
  ALLOC(s->bdone, lsm_nblocks(n)); ALLOC(s->bblk_over, lsm_nblocks(n)); ALLOC(s->fpart, 8 * lsm_nblocks(n));
  ALLOC(s->bready, lsm_nblocks(n));
  ALLOC(s->bexport, lsm_nblocks(n)); ALLOC(s->ncount, lsm_nblocks(n));
  for (int64_t b = 0; b < lsm_nblocks(n); b++) atomic_init(&s->bready[b], 0);
  for (int k = 0; k < n; k++) { s->perm[k] = k; s->iperm[k] = k; s->plate[k] = -1; }
  return 0;
}

void lsm_free(lsm *s) {
  if (!s) return;
  for (int b = 0; b < 3; b++)
    for (int a = 0; a < 3; a++) { free(s->x[b][a]); free(s->v[b][a]); free(s->F[b][a]); free(s->Fd[b][a]); }
  for (int a = 0; a < 3; a++) {
    free(s->disp[a]); free(s->wft[a]); free(s->wsp[a]); free(s->tsp[a]); free(s->ft[a]);
  }
  free(s->m); free(s->rad); free(s->heat_p); free(s->heat_n); free(s->perm); free(s->iperm); free(s->plate); free(s->scratch);
  free(s->wsl); free(s->wstop); free(s->wN); free(s->wtouch); free(s->tstop); free(s->pl_off); free(s->pl_mem); free(s->pl_umem); free(s->pl_vel); free(s->pl_val);
  free(s->pl_M); free(s->pl_V); free(s->pl_Vsave); free(s->pl_Vnew);
  free(s->bu_i); free(s->bu_j); free(s->bu_r0); free(s->bu_rb); free(s->alive); free(s->broken_at);
  free(s->fbv); free(s->bsrc_off); free(s->bsrc); free(s->bexport); free(s->bdone); free(s->bblk_over); free((void *)s->bready); free(s->fpart); free(s->nearq); free(s->ncount); free(s->bi); free(s->bj); free(s->bid); free(s->br0); free(s->brb); free(s->ub); free(s->bover);
  free(s->b_off1); free(s->b_off2); free(s->b_idx2);
  free(s->ti); free(s->tj); free(s->tbond); free(s->tr0); free(s->tcd); free(s->tflip); free(s->tsl); free(s->thad);
  free(s->cand); free(s->itouch); free(s->cpos2); free(s->crec); free(s->cN); free(s->ctouch);
  free(s->c_off1); free(s->c_ioff); free(s->toff); free(s->chist); free(s->cnew);
  free(s->sp_bi); free(s->sp_bj); free(s->sp_bid); free(s->sp_br0); free(s->sp_brb); free(s->c_inc); free(s->csrc_off); free(s->csrc);
  free(s->build_steps); free(s->part);
  free(s);
}

int lsm_set_particles(lsm *s, const double *x, const double *v, const double *mass, const double *radius) {
  if (!s || !x || !v || !mass || !radius) return lsm_fail(-1, "null argument");
  if (s->initialised) return lsm_fail(-1, "particles are set before lsm_init");
  if (!s->m && alloc_particles(s) != 0) return -2;
  const int n = s->n, d = s->dim;
  for (int i = 0; i < n; i++) {
    if (!(mass[i] > 0.0) || !isfinite(mass[i])) return lsm_fail(-1, "mass[%d] = %g: must be finite and > 0", i, mass[i]);
    if (!(radius[i] > 0.0) || !isfinite(radius[i])) return lsm_fail(-1, "radius[%d] = %g: must be finite and > 0", i, radius[i]);
    for (int a = 0; a < d; a++) {
      if (!isfinite(x[(int64_t)i * d + a])) return lsm_fail(-1, "position[%d] is not finite", i);
      if (!isfinite(v[(int64_t)i * d + a])) return lsm_fail(-1, "velocity[%d] is not finite", i);
      s->x[0][a][i] = s->x[1][a][i] = s->x[2][a][i] = x[(int64_t)i * d + a];
      s->v[0][a][i] = s->v[1][a][i] = s->v[2][a][i] = v[(int64_t)i * d + a];
    }
    s->m[i] = mass[i];
    s->rad[i] = radius[i];
  }
  return 0;
}

int lsm_set_bonds(lsm *s, int64_t nb, const int64_t *pairs, const double *r0, const double *rb) {
  if (!s || s->initialised) return lsm_fail(-1, "bonds are set before lsm_init");
  if (!s->m) return lsm_fail(-1, "set the particles first");
  if (nb < 0 || nb > 2000000000LL) return lsm_fail(-1, "bond count %lld out of range", (long long)nb);
  if (nb > 0 && (!pairs || !r0 || !rb)) return lsm_fail(-1, "null argument");
  const int n = s->n;
  s->nb = (int)nb;
  s->has_bonds = nb > 0;
  ALLOC(s->bu_i, nb); ALLOC(s->bu_j, nb); ALLOC(s->bu_r0, nb); ALLOC(s->bu_rb, nb);
  ALLOC(s->alive, nb); ALLOC(s->broken_at, nb);
  ALLOC(s->bi, nb); ALLOC(s->bj, nb); ALLOC(s->bid, nb); ALLOC(s->br0, nb); ALLOC(s->brb, nb);
  ALLOC(s->ub, nb); ALLOC(s->bover, nb); ALLOC(s->b_idx2, nb);
  ALLOC(s->b_off1, n + 1); ALLOC(s->b_off2, n + 1);
  ALLOC(s->fbv, nb * s->dim);
  for (int64_t b = 0; b < nb; b++) {
    int64_t i = pairs[2 * b], j = pairs[2 * b + 1];
    if (i < 0 || i >= n || j < 0 || j >= n || i == j)
      return lsm_fail(-1, "bond %lld = (%lld, %lld): indices must be distinct and in 0..%d", (long long)b,
                      (long long)i, (long long)j, n - 1);
    if (!(r0[b] > 0.0) || !isfinite(r0[b])) return lsm_fail(-1, "bond %lld: r0 = %g must be finite and > 0", (long long)b, r0[b]);
    if (rb[b] != rb[b]) return lsm_fail(-1, "bond %lld: r_break is NaN", (long long)b);
    s->bu_i[b] = (int32_t)i;
    s->bu_j[b] = (int32_t)j;
    s->bu_r0[b] = r0[b];
    s->bu_rb[b] = rb[b];
    s->alive[b] = 1;
    s->broken_at[b] = -1;
    if (isfinite(rb[b])) s->breakable = 1;
  }
  s->bonds_uniform = nb > 0;
  for (int64_t b = 0; b < nb; b++)
    if (r0[b] != r0[0] || !(rb[b] == rb[0])) s->bonds_uniform = 0;
  if (nb > 0) {
    s->bonds_r0 = r0[0];
    s->bonds_rb = rb[0];
  }
  return 0;
}

int lsm_set_walls(lsm *s, int64_t nw, const double *points, const double *normals) {
  if (!s || s->initialised) return lsm_fail(-1, "walls are set before lsm_init");
  if (!s->m) return lsm_fail(-1, "set the particles first");
  if (nw < 0 || nw > LSM_MAXW) return lsm_fail(-1, "wall count %lld: at most %d walls", (long long)nw, LSM_MAXW);
  if (nw > 0 && (!points || !normals)) return lsm_fail(-1, "null argument");
  s->nw = (int)nw;
  s->has_walls = nw > 0;
  for (int w = 0; w < nw; w++)
    for (int a = 0; a < s->dim; a++) {
      s->wp[w][a] = points[w * s->dim + a];
      s->wn[w][a] = normals[w * s->dim + a];
      if (!isfinite(s->wp[w][a]) || !isfinite(s->wn[w][a])) return lsm_fail(-1, "wall %d is not finite", w);
    }
  if (s->has_friction && nw > 0) {
    for (int a = 0; a < s->dim; a++) ALLOC(s->wft[a], (int64_t)s->n * nw);
    ALLOC(s->wsl, (int64_t)s->n * nw);
    ALLOC(s->wN, (int64_t)s->n * nw);     /* (both laws: the contact record, lsm_contacts) */
    ALLOC(s->wtouch, (int64_t)s->n * nw);
    if (s->implicit) {
      for (int a = 0; a < s->dim; a++) ALLOC(s->wsp[a], (int64_t)s->n * nw);
      ALLOC(s->wstop, (int64_t)s->n * nw);
    }
  }
  return 0;
}

int lsm_set_plates(lsm *s, int64_t np, const int64_t *off, const int64_t *mem, const int64_t *drive,
                   const double *value, const double *velocity) {
  if (!s || s->initialised) return lsm_fail(-1, "plates are set before lsm_init");
  if (!s->m) return lsm_fail(-1, "set the particles first");
  if (np < 0 || np > 1000000) return lsm_fail(-1, "plate count out of range");
  if (np == 0) return 0;
  if (!off || !mem || !drive || !value || !velocity) return lsm_fail(-1, "null argument");
  const int n = s->n, d = s->dim;
  if (off[0] != 0) return lsm_fail(-1, "plate offsets must start at 0");
  for (int64_t p = 0; p < np; p++)
    if (off[p + 1] <= off[p] || off[p + 1] > n) return lsm_fail(-1, "plate %lld: bad member offsets", (long long)p);
  int64_t total = off[np];
  s->np = (int)np;
  s->has_plates = 1;
  ALLOC(s->pl_off, np + 1); ALLOC(s->pl_mem, total); ALLOC(s->pl_umem, total);
  ALLOC(s->pl_vel, np * 3); ALLOC(s->pl_val, np * 3); ALLOC(s->pl_M, np);
  ALLOC(s->pl_V, np * 3); ALLOC(s->pl_Vsave, np * 3); ALLOC(s->pl_Vnew, np * 3);
  for (int i = 0; i < n; i++) s->plate[i] = -1;
  for (int64_t p = 0; p <= np; p++) s->pl_off[p] = (int32_t)off[p];
  for (int64_t p = 0; p < np; p++) {
    double M = 0.0;
    for (int64_t e = off[p]; e < off[p + 1]; e++) {
      int64_t u = mem[e];
      if (u < 0 || u >= n) return lsm_fail(-1, "plate %lld: member %lld out of range", (long long)p, (long long)u);
      if (s->plate[u] >= 0) return lsm_fail(-1, "particle %lld is in two plates", (long long)u);
      s->plate[u] = (int32_t)p;
      s->pl_umem[e] = (int32_t)u;
      s->pl_mem[e] = (int32_t)u;
      M += s->m[u];
    }
    s->pl_M[p] = M;
    for (int a = 0; a < d; a++) {
      s->pl_vel[p * 3 + a] = drive[p * d + a] != 0;
      s->pl_val[p * 3 + a] = value[p * d + a];
      s->pl_V[p * 3 + a] = velocity[p * d + a];
      if (!s->pl_vel[p * 3 + a]) s->has_force_plates = 1;
      if (!isfinite(value[p * d + a]) || !isfinite(velocity[p * d + a])) return lsm_fail(-1, "plate %lld: not finite", (long long)p);
    }
  }
  return 0;
}

int lsm_init(lsm *s) {
  if (!s || !s->m) return lsm_fail(-1, "set the particles first");
  if (s->initialised) return lsm_fail(-1, "already initialised");
  const int n = s->n;
  s->rmin = INFINITY;
  s->rmax = 0.0;
  for (int i = 0; i < n; i++) {
    if (s->rad[i] < s->rmin) s->rmin = s->rad[i];
    if (s->rad[i] > s->rmax) s->rmax = s->rad[i];
  }
  s->r0_min = 2.0 * s->rmin;
  s->skin = s->alpha * s->r0_min;
  s->near_h = LSM_NEAR * s->skin;
  for (int a = 0; a < s->dim; a++)
    if (s->periodic[a] && !(s->length[a] > 0.0)) return lsm_fail(-1, "periodic axis %d needs a box length > 0", a);
  if (!lsm_partials(s, lsm_nblocks((int64_t)n + 4 * (int64_t)s->nb + 64 * (int64_t)n))) return lsm_fail(-2, "out of memory");
  if (s->has_bonds) {
    int rc = s->dim == 2 ? lsm_rebuild_bonds_d2(s) : lsm_rebuild_bonds_d3(s);
    if (rc) return rc;
  }
  s->cur = 0;
  int rc = s->dim == 2 ? lsm_build_d2(s, 1) : lsm_build_d3(s, 1);
  if (rc) return rc;
  s->still_initial = s->initial_no_slip;
  rc = s->dim == 2 ? lsm_forces_d2(s, s->cur, s->dt, 0, 0, -1) : lsm_forces_d3(s, s->cur, s->dt, 0, 0, -1);
  s->still_initial = 0;
  if (rc) return rc;
  lsm_commit_heat(s);
  s->vmax2 = s->dim == 2 ? lsm_vmax2_d2(s, s->cur) : lsm_vmax2_d3(s, s->cur);
  memset(s->timer, 0, sizeof s->timer);
  s->initialised = 1;
  return 0;
}

int lsm_set_threads(lsm *s, int threads) {
  if (!s) return lsm_fail(-1, "null handle");
  if (threads < 1 || threads > 4096) return lsm_fail(-1, "threads = %d: must be >= 1", threads);
  s->threads = threads;
  return 0;
}

int lsm_advance(lsm *s, int64_t nsteps, int64_t *info, double *value) {
  if (!s || !s->initialised) return lsm_fail(-1, "not initialised");
  if (!info || !value) return lsm_fail(-1, "null argument");
  if (s->failed == 2) return lsm_fail(-1, "this engine ran out of memory in a step; start a new simulation");
  if (s->failed) return lsm_fail(-1, "this engine stopped on a blow-up; start a new simulation");
  if (nsteps < 0) return lsm_fail(-1, "nsteps = %lld: must be >= 0", (long long)nsteps);
  return s->dim == 2 ? lsm_advance_d2(s, nsteps, info, value) : lsm_advance_d3(s, nsteps, info, value);
}

int lsm_get(lsm *s, int field, double *out) {
  if (!s || !s->initialised || !out) return lsm_fail(-1, "not initialised");
  const int n = s->n, d = s->dim, c = s->cur;
  double **arr;
  switch (field) {
    case LSM_F_X: arr = s->x[c]; break;
    case LSM_F_V: arr = s->v[c]; break;
    case LSM_F_F: arr = s->F[c]; break;
    case LSM_F_HEAT:
      for (int k = 0; k < n; k++) out[s->perm[k]] = s->has_friction ? s->heat_p[k] : 0.0;
      return 0;
    default: return lsm_fail(-1, "unknown field %d", field);
  }
#pragma omp parallel for num_threads(s->threads) if(n >= LSM_PAR_MIN) schedule(static)
  for (int k = 0; k < n; k++)
    for (int a = 0; a < d; a++) out[(int64_t)s->perm[k] * d + a] = arr[a][k];
  return 0;
}

int lsm_scalars(lsm *s, double *o) {
  if (!s || !o) return lsm_fail(-1, "null argument");
  o[LSM_S_STEP] = (double)s->step;
  o[LSM_S_TIME] = s->time;
  o[LSM_S_DT] = s->dt;
  o[LSM_S_DT_LO] = s->dt_lo;
  o[LSM_S_DT_HI] = s->dt_hi;
  o[LSM_S_E_BOND] = s->e_bond;
  o[LSM_S_E_CONTACT] = s->e_contact;
  o[LSM_S_E_WALL] = s->e_wall;
  o[LSM_S_E_FRICTION] = s->has_friction ? s->e_fric : 0.0;
  o[LSM_S_RELEASED] = s->released;
  o[LSM_S_HEAT] = s->heat;
  o[LSM_S_DISSIPATED] = s->dissipated;
  o[LSM_S_GRAVITY_WORK] = s->gravity_work;
  o[LSM_S_PLATE_WORK] = s->plate_work;
  o[LSM_S_CONTACTS] = (double)s->contacts;
  o[LSM_S_BUILDS] = (double)s->builds;
  o[LSM_S_FAILED] = s->failed;
  o[LSM_S_PAIRS] = (double)s->P;
  o[LSM_S_BONDS_LIVE] = s->nlive;
  o[LSM_S_SLIDING] = (double)s->sliding;
  o[LSM_S_WALL_SLIDING] = (double)s->wall_sliding;
  o[LSM_S_WALL_CONTACTS] = (double)s->wall_contacts;
  o[LSM_S_FR_SOLVES] = (double)s->fr_solves;
  o[LSM_S_FR_ITERATIONS] = (double)s->fr_iterations;
  o[LSM_S_FR_MAX_ITERATIONS] = (double)s->fr_max_iterations;
  o[LSM_S_FR_UNCONVERGED] = (double)s->fr_unconverged;
  o[LSM_S_FR_LOCAL_UNCONVERGED] = (double)s->fr_local_unconverged;
  o[LSM_S_FR_NEWTON_ITERATIONS] = (double)s->fr_newton_iterations;
  o[LSM_S_FR_PAIRS] = (double)s->fr_pairs;
  o[LSM_S_NEAR_REFRESHES] = (double)s->near_refreshes;
  o[LSM_S_NEAR_USES] = (double)s->near_uses;
  o[LSM_S_FR_LAST_ITERATIONS] = (double)s->fr_last_iterations;
  o[LSM_S_FR_LAST_RESIDUAL] = s->fr_last_residual;
  return 0;
}

int lsm_bonds(lsm *s, uint8_t *alive, int64_t *broken_at) {
  if (!s) return lsm_fail(-1, "null handle");
  if (s->nb && alive) memcpy(alive, s->alive, (size_t)s->nb);
  if (s->nb && broken_at) memcpy(broken_at, s->broken_at, sizeof(int64_t) * (size_t)s->nb);
  return 0;
}

int64_t lsm_build_steps(lsm *s, int64_t *out, int64_t cap) {
  if (!s) return -1;
  int64_t k = s->builds < cap ? s->builds : cap;
  if (out && k > 0) memcpy(out, s->build_steps, sizeof(int64_t) * (size_t)k);
  return s->builds;
}

double lsm_kinetic(lsm *s) {
  if (!s || !s->initialised) return NAN;
  return s->dim == 2 ? lsm_kinetic_d2(s) : lsm_kinetic_d3(s);
}

int lsm_virial(lsm *s, double *out) {
  if (!s || !s->initialised || !out) return lsm_fail(-1, "not initialised");
  return s->dim == 2 ? lsm_virial_d2(s, out) : lsm_virial_d3(s, out);
}

/* test hook: the lists kept up to date after bond breaks against lists made from scratch
 * (neighbours.c lsm_check_lists: 0 the same, else a bit mask of what differs) */
int lsm_check_lists(lsm *s) {
  if (!s || !s->initialised) return lsm_fail(-1, "not initialised");
  return s->dim == 2 ? lsm_check_lists_d2(s) : lsm_check_lists_d3(s);
}

int lsm_timers(lsm *s, double *out) {
  if (!s || !out) return lsm_fail(-1, "null argument");
  memcpy(out, s->timer, sizeof s->timer);
  return 0;
}

int64_t lsm_contacts(lsm *s, int64_t cap, int64_t *a, int64_t *b, double *normal, double *N, double *force,
                     uint8_t *sliding, uint8_t *stopping, double *slip) {
  if (!s || !s->initialised) return lsm_fail(-1, "not initialised");
  if (cap > 0 && (!a || !b || !normal || !N || !force || !sliding || !stopping || !slip))
    return lsm_fail(-1, "null argument");
  return s->dim == 2 ? lsm_contact_record_d2(s, cap, a, b, normal, N, force, sliding, stopping, slip)
                     : lsm_contact_record_d3(s, cap, a, b, normal, N, force, sliding, stopping, slip);
}

int lsm_permutation(lsm *s, int64_t *out) {
  if (!s || !out) return lsm_fail(-1, "null argument");
  for (int k = 0; k < s->n; k++) out[k] = s->perm[k];
  return 0;
}

/* the neighbour table in user indices (i < j by user index) with the user bond id of each pair */
int64_t lsm_table(lsm *s, int64_t *i, int64_t *j, int64_t *bond, int64_t cap) {
  if (!s) return -1;
  int64_t k = s->P < cap ? s->P : cap;
  for (int64_t p = 0; p < k; p++) {
    int64_t u = s->perm[s->ti[p]], w = s->perm[s->tj[p]];
    i[p] = u < w ? u : w;
    j[p] = u < w ? w : u;
    bond[p] = s->tbond[p];
  }
  return s->P;
}
