/* Bonds: the per-bond pass (breaking, then the force of the intact bonds) and the bond slots
 * (reference/bonds.py BondSet, BondTerm).
 *
 * A bond breaks for good the first evaluation with r > r_break; breaking is decided for every
 * bond before any force, so it is independent of order.  The released energy is booked as in
 * BondSet._released_exact: the bond last acted at x_n = x - dt v_half, where it held U_n, and did
 * the work W = (dt/2) f_i . (v_avg_i - v_avg_j), v_avg = v_half - (dt/4) F_prev / m, in the first
 * half kick; U_n - W is booked, which keeps the energy ledger exact across the break.
 */
#include <omp.h>
#include <stdlib.h>
#include <string.h>

#include "bonds.h"
#include "integrate.h"

/* What the fused force pass (integrate.c lsm_fused_run) needs of the slots: each particle block's
 * source blocks (those holding the first particle of a bond whose second is in the block), and
 * bonds_apart: every bond's r_break >= R_i + R_j, so that a bond breaking leaves its two
 * particles apart (r > r_break: not touching), i.e. a break never adds a contact force to the
 * evaluation in which it happens. */
static int bond_blocks(lsm *s, int sources) {
  if (sources) {
    int32_t *first = lsm_alloc(sizeof(int32_t) * (size_t)(s->nlive > 0 ? s->nlive : 1));
    if (!first) return lsm_fail(-2, "out of memory (bond blocks)");
    for (int e = 0; e < s->nlive; e++) first[e] = s->bi[s->b_idx2[e]];
    int rc = lsm_block_sources(s->n, s->b_off2, first, &s->bsrc_off, &s->bsrc, &s->bsrc_cap, s->threads);
    free(first);
    if (rc) return rc;
  }
  if (!sources && s->bonds_apart) return 0; /* (removing bonds cannot undo it) */
  int apart = 1;
  for (int q = 0; q < s->nlive && apart; q++)
    if (s->breakable && !(s->brb[q] >= s->rad[s->bi[q]] + s->rad[s->bj[q]])) apart = 0;
  s->bonds_apart = apart;
  return 0;
}

/* the incidence of slots [0, nlive) (sorted by bi): b_off1, b_off2, b_idx2; then the blocks (with
 * sources = 0 the source blocks are kept: after breaks they are a superset, which only makes a
 * block of the fused pass wait for, or check the breaks of, a block it no longer reads: the same
 * forces, bit for bit).  In parallel, each thread a contiguous range of slots: b_off1 from the
 * places where bi changes; the slots of each second particle counted in per-thread histograms,
 * whose prefix sums give every thread its first place in each particle's b_idx2 list (threads in
 * slot order, so each list is ascending): the same lists for any thread count. */
static int slot_incidence(lsm *s, int sources) {
  const int n = s->n, nl = s->nlive;
  const int T = nl >= LSM_PAR_MIN && s->threads > 1 ? s->threads : 1;
  if (!lsm_histograms(s, T)) return lsm_fail(-2, "out of memory (bonds)");
#pragma omp parallel num_threads(T) if(T > 1)
  {
    const int th = omp_get_thread_num(), nth = omp_get_num_threads();
    const int q0 = (int)((int64_t)nl * th / nth), q1 = (int)((int64_t)nl * (th + 1) / nth);
    int32_t *h = s->chist + (size_t)(n + 1) * th;
    memset(h, 0, sizeof(int32_t) * (size_t)(n + 1));
    for (int q = q0; q < q1; q++) { /* b_off1[i] = the first slot with bi >= i */
      for (int i = q == 0 ? 0 : s->bi[q - 1] + 1; i <= s->bi[q]; i++) s->b_off1[i] = q;
      h[s->bj[q]]++;
    }
    if (th == nth - 1)
      for (int i = nl == 0 ? 0 : s->bi[nl - 1] + 1; i <= n; i++) s->b_off1[i] = nl;
#pragma omp barrier
#pragma omp for schedule(static)
    for (int j = 0; j < n; j++) s->b_off2[j + 1] = lsm_hist_total(s->chist, n, nth, j);
#pragma omp single
    {
      s->b_off2[0] = 0;
      for (int j = 0; j < n; j++) s->b_off2[j + 1] += s->b_off2[j];
    }
#pragma omp for schedule(static)
    for (int j = 0; j < n; j++) lsm_hist_places(s->chist, n, nth, j, s->b_off2[j]);
    for (int q = q0; q < q1; q++) s->b_idx2[h[s->bj[q]]++] = q;
  }
  return bond_blocks(s, sources);
}

/* live bonds as slots sorted by internal first index (ties by user id), with their incidence */
int lsm_rebuild_bonds(lsm *s) {
  const int n = s->n;
  s->bonds_dirty = 0;
  int32_t *fill = lsm_alloc(sizeof(int32_t) * (size_t)(n + 1)); /* slots before first index i */
  if (!fill) return lsm_fail(-2, "out of memory (bonds)");
  int nl = 0;
  for (int b = 0; b < s->nb; b++) {
    if (!s->alive[b]) continue;
    int32_t i = s->iperm[s->bu_i[b]], j = s->iperm[s->bu_j[b]];
    fill[(i < j ? i : j) + 1]++;
    nl++;
  }
  s->nlive = nl;
  for (int i = 0; i < n; i++) fill[i + 1] += fill[i];
  for (int b = 0; b < s->nb; b++) {
    if (!s->alive[b]) continue;
    int32_t i = s->iperm[s->bu_i[b]], j = s->iperm[s->bu_j[b]];
    int32_t lo = i < j ? i : j, hi = i < j ? j : i;
    int32_t q = fill[lo]++;
    s->bi[q] = lo;
    s->bj[q] = hi;
    s->bid[q] = b;
    s->br0[q] = s->bu_r0[b];
    s->brb[q] = s->bu_rb[b];
  }
  free(fill);
  return slot_incidence(s, 1);
}

/* after breaks: the slots of the surviving bonds, in order, which is the very slot list
 * lsm_rebuild_bonds makes from them, without its passes over every user bond.  One thread: moved
 * down in place; more: each thread its range of slots, counted, then copied into the spare slot
 * arrays from its offset (the sum of the counts before it), which then swap with the slots */
int lsm_compact_bonds(lsm *s) {
  s->bonds_dirty = 0;
  const int nl0 = s->nlive;
  const int T = nl0 >= LSM_PAR_MIN && s->threads > 1 ? s->threads : 1;
  if (T > 1) { /* (each made when missing: an earlier call may have run out of memory half way) */
    const size_t nb = (size_t)(s->nb > 0 ? s->nb : 1);
    if (!s->sp_bi) s->sp_bi = lsm_alloc(sizeof(int32_t) * nb);
    if (!s->sp_bj) s->sp_bj = lsm_alloc(sizeof(int32_t) * nb);
    if (!s->sp_bid) s->sp_bid = lsm_alloc(sizeof(int32_t) * nb);
    if (!s->sp_br0) s->sp_br0 = lsm_alloc(sizeof(double) * nb);
    if (!s->sp_brb) s->sp_brb = lsm_alloc(sizeof(double) * nb);
    if (!s->sp_bi || !s->sp_bj || !s->sp_bid || !s->sp_br0 || !s->sp_brb) return lsm_fail(-2, "out of memory (bonds)");
  }
  if (T == 1) {
    int nl = 0;
    for (int q = 0; q < nl0; q++) {
      if (!s->alive[s->bid[q]]) continue;
      if (nl != q) {
        s->bi[nl] = s->bi[q];
        s->bj[nl] = s->bj[q];
        s->bid[nl] = s->bid[q];
        s->br0[nl] = s->br0[q];
        s->brb[nl] = s->brb[q];
      }
      nl++;
    }
    s->nlive = nl;
    return slot_incidence(s, 0);
  }
  int *cnt = malloc(sizeof(int) * (size_t)T), total = 0;
  if (!cnt) return lsm_fail(-2, "out of memory (bonds)");
#pragma omp parallel num_threads(T)
  {
    const int th = omp_get_thread_num(), nth = omp_get_num_threads();
    const int q0 = (int)((int64_t)nl0 * th / nth), q1 = (int)((int64_t)nl0 * (th + 1) / nth);
    int c = 0;
    for (int q = q0; q < q1; q++) c += s->alive[s->bid[q]] != 0;
    cnt[th] = c;
#pragma omp barrier
    int w = 0;
    for (int t = 0; t < th; t++) w += cnt[t];
    if (th == nth - 1) total = w + c;
    for (int q = q0; q < q1; q++) {
      if (!s->alive[s->bid[q]]) continue;
      s->sp_bi[w] = s->bi[q], s->sp_bj[w] = s->bj[q], s->sp_bid[w] = s->bid[q];
      s->sp_br0[w] = s->br0[q], s->sp_brb[w] = s->brb[q];
      w++;
    }
  }
  int32_t *ti;
  double *td;
  ti = s->bi, s->bi = s->sp_bi, s->sp_bi = ti;
  ti = s->bj, s->bj = s->sp_bj, s->sp_bj = ti;
  ti = s->bid, s->bid = s->sp_bid, s->sp_bid = ti;
  td = s->br0, s->br0 = s->sp_br0, s->sp_br0 = td;
  td = s->brb, s->brb = s->sp_brb, s->sp_brb = td;
  free(cnt);
  s->nlive = total;
  return slot_incidence(s, 0);
}

/* acceleration of particle k's first half kick along a: 0 on a velocity-driven plate axis,
 * (sum_plate F_prev + value) / M on a force-driven one, else F/m (given) */
static double plate_accel(const lsm *s, int c, int k, int a, double free_accel) {
  const int p = s->plate[k];
  if (p < 0) return free_accel;
  if (s->pl_vel[p * 3 + a]) return 0.0;
  double S = 0.0;
  for (int e = s->pl_off[p]; e < s->pl_off[p + 1]; e++) S += s->F[c][a][s->pl_mem[e]];
  return (S + s->pl_val[p * 3 + a]) / s->pl_M[p];
}

/* energy of a bond broken this evaluation (BondSet._released_exact, or U at r without a
 * previous step); t: buffer of this evaluation, s->cur: the previous one (F_prev) */
static double released_energy(lsm *s, int q, int t, double dt, int with_prev) {
  const int i = s->bi[q], j = s->bj[q];
  double dx[DIM], f[DIM];
  if (!with_prev || dt == 0.0) {
    for (int a = 0; a < DIM; a++) dx[a] = s->x[t][a][j] - s->x[t][a][i];
    min_image(s, dx);
    double r = sqrt(dot(dx, dx));
    double st = r - s->br0[q];
    return 0.5 * s->k_bond * st * st;
  }
  const int c = s->cur;
  for (int a = 0; a < DIM; a++) {
    double xpi = s->x[t][a][i] - dt * s->v[t][a][i];
    double xpj = s->x[t][a][j] - dt * s->v[t][a][j];
    dx[a] = xpj - xpi;
  }
  min_image(s, dx);
  double r = sqrt(dot(dx, dx));
  double u = bond_force(dx, r, s->br0[q], s->k_bond, f);
  double dvv[DIM];
  for (int a = 0; a < DIM; a++) {
    double ai = s->F[c][a][i] / s->m[i], aj = s->F[c][a][j] / s->m[j];
    if (s->has_plates) { /* a plate particle got the plate's half kick (PlateSet.constrain), not F/m */
      ai = plate_accel(s, c, i, a, ai);
      aj = plate_accel(s, c, j, a, aj);
    }
    double vai = s->v[t][a][i] - 0.25 * dt * ai, vaj = s->v[t][a][j] - 0.25 * dt * aj;
    dvv[a] = vai - vaj;
  }
  double work = 0.5 * dt * dot(f, dvv);
  return u - work;
}

/* one bond (scalar): force into fb, returns U (0 and marks bover when overstretched; 0 unless en) */
static inline __attribute__((always_inline)) double bond_slot(lsm *s, int t, int64_t q, int *any, const int uni,
                                                              const int en) {
  const int i = s->bi[q], j = s->bj[q];
  double dx[DIM], f[DIM];
  for (int a = 0; a < DIM; a++) dx[a] = s->x[t][a][j] - s->x[t][a][i];
  min_image(s, dx);
  double r = sqrt(dot(dx, dx));
  if (s->breakable && r > (uni ? s->bonds_rb : s->brb[q])) {
    s->bover[q] = 1;
    *any = 1;
    for (int a = 0; a < DIM; a++) s->fbv[q * DIM + a] = 0.0;
    return 0.0;
  }
  double u = bond_force(dx, r, uni ? s->bonds_r0 : s->br0[q], s->k_bond, f);
  for (int a = 0; a < DIM; a++) s->fbv[q * DIM + a] = f[a];
  return en ? u : 0.0;
}

#if defined(__SSE2__)
#include <emmintrin.h>
/* two bonds at once with SSE2 (baseline x86-64): the very operations of bond_slot / bond_force,
 * lane by lane, so the results are bit-identical to the scalar code.  Returns 0 when done (the
 * energies added to *e in slot order), 1 when the pair needs the scalar code (a bond crossing a
 * periodic boundary or overstretched); nothing is written then. */
static inline __attribute__((always_inline)) int bond_pair_sse2(lsm *s, int t, int64_t q, double *e, const int uni,
                                                                const int en) {
  const int i0 = s->bi[q], j0 = s->bj[q], i1 = s->bi[q + 1], j1 = s->bj[q + 1];
  __m128d dx[DIM];
  int wrap = 0;
  const __m128d sign = _mm_set1_pd(-0.0);
  for (int a = 0; a < DIM; a++) {
    const double *xa = s->x[t][a];
    dx[a] = _mm_sub_pd(_mm_set_pd(xa[j1], xa[j0]), _mm_set_pd(xa[i1], xa[i0]));
    if (s->periodic[a]) /* needs the minimum image unless |dx| < L/2 (see min_image) */
      wrap |= _mm_movemask_pd(_mm_cmpnlt_pd(_mm_andnot_pd(sign, dx[a]), _mm_set1_pd(s->half[a])));
  }
  if (wrap) return 1;
  __m128d r2 = _mm_mul_pd(dx[0], dx[0]);
  for (int a = 1; a < DIM; a++) r2 = _mm_add_pd(r2, _mm_mul_pd(dx[a], dx[a]));
  __m128d r = _mm_sqrt_pd(r2);
  if (s->breakable && _mm_movemask_pd(_mm_cmpgt_pd(r, uni ? _mm_set1_pd(s->bonds_rb) : _mm_loadu_pd(s->brb + q))))
    return 1;
  const __m128d k = _mm_set1_pd(s->k_bond);
  __m128d stretch = _mm_sub_pd(r, uni ? _mm_set1_pd(s->bonds_r0) : _mm_loadu_pd(s->br0 + q));
  __m128d sc = _mm_div_pd(_mm_mul_pd(k, stretch), r); /* k stretch / r */
  __m128d f[DIM];
  for (int a = 0; a < DIM; a++) f[a] = _mm_mul_pd(sc, dx[a]); /* lane 0: slot q, lane 1: slot q + 1 */
#if DIM == 2
  _mm_storeu_pd(s->fbv + q * 2, _mm_unpacklo_pd(f[0], f[1]));
  _mm_storeu_pd(s->fbv + q * 2 + 2, _mm_unpackhi_pd(f[0], f[1]));
#else
  for (int a = 0; a < DIM; a++) {
    _mm_storel_pd(s->fbv + q * DIM + a, f[a]);
    _mm_storeh_pd(s->fbv + (q + 1) * DIM + a, f[a]);
  }
#endif
  if (en) {
    __m128d u = _mm_mul_pd(_mm_mul_pd(_mm_mul_pd(_mm_set1_pd(0.5), k), stretch), stretch); /* 0.5 k st st */
    double uu[2];
    _mm_storeu_pd(uu, u);
    *e += uu[0];
    *e += uu[1];
  }
  return 0;
}
#endif

/* slots [q0, q1): forces into fb, returns their energy (in slot order; 0 unless en); uni: every
 * bond has r0 = bonds_r0 and r_break = bonds_rb (two loads per bond less: the pass is memory bound) */
static inline __attribute__((always_inline)) double bond_block(lsm *s, int t, int64_t q0, int64_t q1, int *over,
                                                               const int uni, const int en) {
  double e = 0.0;
  int64_t q = q0;
#if defined(__SSE2__)
  for (; q + 1 < q1; q += 2)
    if (bond_pair_sse2(s, t, q, &e, uni, en)) {
      e += bond_slot(s, t, q, over, uni, en);
      e += bond_slot(s, t, q + 1, over, uni, en);
    }
#endif
  for (; q < q1; q++) e += bond_slot(s, t, q, over, uni, en);
  return e;
}

/* forces (fbv) and energy of the intact bonds in slots [q0, q1), in slot order; *over is set
 * when one of them is overstretched (marked in bover, its force 0) */
LSM_HOT double lsm_bond_range(lsm *s, int t, int64_t q0, int64_t q1, int *over) {
  if (s->skip_energy) /* (the energy's products and its serial sum are a visible part of a lattice step) */
    return s->bonds_uniform ? bond_block(s, t, q0, q1, over, 1, 0) : bond_block(s, t, q0, q1, over, 0, 0);
  return s->bonds_uniform ? bond_block(s, t, q0, q1, over, 1, 1) : bond_block(s, t, q0, q1, over, 0, 1);
}

/* force fbv (on bi) and energy of every intact bond; marks (bover) the overstretched ones */
static int bond_forces(lsm *s, int t) {
  const int64_t nl = s->nlive, nblk = lsm_nblocks(nl);
  double *part = lsm_partials(s, nblk);
  int any = 0;
#pragma omp parallel for num_threads(s->threads) if(nblk >= 2) reduction(| : any) schedule(static)
  for (int64_t blk = 0; blk < nblk; blk++) {
    int over = 0;
    const int64_t q0 = blk * LSM_BLK, q1 = (blk + 1) * LSM_BLK < nl ? (blk + 1) * LSM_BLK : nl;
    double e = lsm_bond_range(s, t, q0, q1, &over);
    any |= over;
    part[blk * LSM_NPART] = e;
  }
  double e = 0.0;
  for (int64_t blk = 0; blk < nblk; blk++) e += part[blk * LSM_NPART];
  s->e_bond = e;
  return any;
}

/* e_bond of buffer cur made again by the pass that made it (lsm_bond_range over particle blocks
 * in the fused pass, bond_forces' blocks of slots otherwise), so the same bits: for a failed
 * step's state, whose evaluation may have skipped it.  (Its forces are written again too, which
 * nothing reads after a failure; no bond of that state is over r_break: it would have broken.) */
void lsm_bond_energy(lsm *s) {
  if (!lsm_bonds_fusable(s)) {
    bond_forces(s, s->cur);
    return;
  }
  const int n = s->n;
  double e = 0.0;
  int over = 0;
  for (int64_t blk = 0; blk < lsm_nblocks(n); blk++) {
    const int i0 = (int)(blk * LSM_BLK), i1 = (int)((blk + 1) * LSM_BLK < n ? (blk + 1) * LSM_BLK : n);
    e += lsm_bond_range(s, s->cur, s->b_off1[i0], s->b_off1[i1], &over);
  }
  s->e_bond = e;
}

/* slot q's bond breaks: its table pair (if tabled: row bi, column bj, joined by this very bond)
 * becomes a candidate, noted in s->cnew for lsm_candidates; out of memory: the whole list is
 * remade instead */
static void freed_pair(lsm *s, int64_t q) {
  const int32_t i = s->bi[q], j = s->bj[q], b = s->bid[q];
  for (int64_t p = s->toff[i]; p < s->toff[i + 1]; p++) {
    if (s->tj[p] != j || s->tbond[p] != b) continue;
    if (s->ncnew == s->cnew_cap) {
      const int64_t cap = s->cnew_cap ? 2 * s->cnew_cap : 256;
      int32_t *nc = realloc(s->cnew, sizeof(int32_t) * (size_t)cap);
      if (!nc) {
        s->cand_dirty = 1;
        return;
      }
      s->cnew = nc, s->cnew_cap = cap;
    }
    s->cnew[s->ncnew++] = (int32_t)p;
    return;
  }
}

/* Break the bonds marked overstretched: each is booked as released and retired (alive, broken_at),
 * the table pair it frees noted for the candidates; the slots are not renumbered (the caller
 * compacts them, lsm_compact_bonds).  Returns the number broken. */
int lsm_break_marked(lsm *s, int t, int with_prev) {
  double rel = 0.0;
  int m = 0;
  const int64_t freed0 = s->ncnew;
  for (int64_t q = 0; q < s->nlive; q++)
    if (s->bover[q]) {
      s->bover[q] = 0;
      rel += released_energy(s, (int)q, t, s->dt, with_prev);
      s->alive[s->bid[q]] = 0;
      s->broken_at[s->bid[q]] = s->step;
      freed_pair(s, q);
      m++;
    }
  s->released += rel;
  if (s->ncnew > freed0 && s->cand_dirty != 1) s->cand_dirty = 2; /* (the candidates take in the freed pairs) */
  return m;
}

/* Break overstretched bonds (booking their energy as released), then the forces of the intact
 * ones.  Returns the number of bonds broken, or < 0 on error. */
int lsm_bond_pass(lsm *s, int t, int with_prev) {
  if (!bond_forces(s, t)) return 0;
  int m = lsm_break_marked(s, t, with_prev);
  if (lsm_compact_bonds(s) != 0) return -1;
  bond_forces(s, t); /* the survivors, in the new slots (none is over r_break) */
  return m;
}
