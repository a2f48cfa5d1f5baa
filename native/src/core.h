/* Internal state of the native core and the per-dimension kernel declarations.
 *
 * Layout.  Particles live in INTERNAL order (sorted by neighbour-grid cell at every table
 * build); perm[k] is the user index of internal particle k.  Per-particle vectors are structure
 * of arrays, x[buf][axis][k]; three buffers rotate so that a failed step can be put back without
 * copying: at the start of a step buffer `cur` holds (x, v, F) of step n, the step writes buffer
 * lsm_next(cur), and `cur` moves on only when the step succeeded.  The third buffer takes the
 * first kick and drift of step n + 1, done in the gather of step n while each block's forces and
 * velocities are still in cache (fixed dt, no plates: see lsm_advance).
 *
 * Determinism.  Pair forces (bonds, contacts, friction) are computed once per pair into per-pair
 * arrays, then GATHERED per particle over its CSR incidence lists in a fixed order; reductions
 * (energies, the ledger, the rebuild test) are per fixed-size block (LSM_BLK particles or pairs)
 * summed serially in block order.  No atomics, nothing depends on the thread count.
 */
#ifndef LSM_CORE_H
#define LSM_CORE_H
#include <math.h>
#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>
#include "lsm.h"

#ifndef LSM_BLK /* items per fixed block (overridable: the results depend on it only through the
                   order in which block sums are added; x, v, F not at all).  Small enough that a
                   scene of ten thousand particles has enough blocks to share between threads,
                   large enough that a block's serial bookkeeping stays negligible */
#define LSM_BLK 1024
#endif
#ifndef LSM_NEAR /* the near list's margin near_h as a fraction of the skin (0: no near list) */
#define LSM_NEAR 0.1
#endif
#define LSM_PAR_MIN 4096 /* loops over fewer items run on one thread (the results do not depend on it) */
#define LSM_MAXW 32
/* the hot loops' functions start on a 64-byte boundary: their loops then sit at the same offsets
 * in the instruction fetch lines whatever code comes before them, so a kernel's speed does not
 * depend on the code around it */
#define LSM_HOT __attribute__((aligned(64)))
#define LSM_NPART 24 /* partial sums per block */

struct lsm {
  int dim, n, threads, initialised, failed;
  int initial_no_slip; /* friction sees no displacement at the initial evaluation (reference ForceContext.drifted) */
  int still_initial;   /* set during the initial evaluation when initial_no_slip */
  /* features present (a pass runs only when its feature is) */
  int has_bonds, breakable, has_dashpot, has_damping, has_gravity, has_walls, has_plates,
      has_force_plates, has_friction, has_diss, any_periodic, adaptive;
  int implicit; /* friction = implicit (has_friction is set too: the history arrays are shared) */
  /* parameters */
  double k_bond, k_contact, zeta, alpha, gamma, g[3];
  double lower[3], length[3], half[3]; /* half: length / 2 */
  int periodic[3];
  double skin, r0_min, rmin, rmax;
  double dt, dt_stable, dt_min, dt_max, max_move;
  double mu_s, mu_d, k_t;
  double fr_tol, fr_block; /* implicit solve: tolerance; block edge of the subdomains (0: one block) */
  int fr_maxit, fr_width;  /* implicit solve: iteration cap; overlap layers */
  /* particles, internal order */
  int cur;
  int pend;   /* 1: the last gather already did the next step's first kick and drift */
  double pend_tot[8]; /* ... their ledger partials, non-finite flag, two largest squared displacements */
  double *x[3][3], *v[3][3], *F[3][3], *Fd[3][3];
  double *disp[3];
  double *m, *rad, *heat_p;
  double *heat_n; /* friction: per-particle heat written by the evaluation under way (heat_p plus its
                     heat); swapped with heat_p when the step succeeds, so a failed step leaves heat_p */
  int32_t *perm;   /* internal -> user */
  int32_t *iperm;  /* user -> internal */
  int32_t *plate;  /* plate id or -1 */
  double *scratch; /* n doubles, for permutations */
  /* walls */
  int nw;
  double wp[LSM_MAXW][3], wn[LSM_MAXW][3];
  double *wft[3];   /* (n * nw): tangential spring force of wall contact (i, w), on the particle */
  uint8_t *wsl;     /* (n * nw): sliding flag */
  double *wsp[3];   /* implicit: (n * nw) end-of-step slip velocity of the last evaluation */
  uint8_t *wstop;   /* implicit: (n * nw) stopping flag */
  double *wN;       /* friction: (n * nw) normal force of this evaluation (gather; the implicit solve's, and
                       the contact record's, lsm_contacts) */
  uint8_t *wtouch;  /* friction: (n * nw) 1 when touching at this evaluation */
  /* plates */
  int np;
  int32_t *pl_off, *pl_mem, *pl_umem; /* members (internal / user index), CSR by plate */
  int *pl_vel;                  /* (np * 3) 1 = velocity drive */
  double *pl_val, *pl_M, *pl_V, *pl_Vsave, *pl_Vnew; /* (np*3), (np), (np*3) ... */
  /* bonds: user data (by user bond id) */
  int nb;
  int32_t *bu_i, *bu_j;
  double *bu_r0, *bu_rb;
  uint8_t *alive;
  int64_t *broken_at;
  /* live bond slots, sorted by internal first index bi < bj */
  int nlive;
  int bonds_uniform; /* every bond has r0 = bonds_r0 and r_break = bonds_rb */
  int skip_energy;   /* 1: no one reads this evaluation's bond energy (lsm_advance, all steps of a
                      * call but the last): the bond pass leaves it out (e_bond is then stale;
                      * lsm_bond_energy makes it again for a failed step's state) */
  double bonds_r0, bonds_rb;
  int32_t *bi, *bj, *bid;
  double *br0, *brb, *ub;
  int32_t *sp_bi, *sp_bj, *sp_bid; /* spare slot arrays (nb each, made at the first parallel */
  double *sp_br0, *sp_brb;         /* compaction): the compacted slots go there, then swap */
  double *fbv; /* (nlive * dim) force of slot q on bi, interleaved: fbv[q * dim + a] (one cache line per
                 bond for the gather's scattered second side) */
  uint8_t *bover;
  int32_t *bsrc_off, *bsrc; /* per particle block, CSR: the blocks holding the first particle of a bond
                                ending in it (bonds.c bond_blocks; lsm_block_sources) */
  int64_t bsrc_cap;
  uint8_t *bdone, *bblk_over; /* fused pass: per particle block, gathered in the first phase; had a bond over r_break */
  double *fpart;      /* fused pass: per particle block, 8 partials (bond energy; the pair pass's 5) */
  _Atomic int64_t *bready; /* fused pass: per particle block, the evaluation (fepoch) whose forces it holds */
  int64_t fepoch;
  int64_t *bexport;   /* fused pass: = fepoch when another thread's block reads this block's forces */
  int bonds_apart;    /* every bond's r_break >= R_i + R_j (a breaking bond's particles do not touch) */
  int32_t *b_off1, *b_off2, *b_idx2; /* incidence: slots [b_off1[i], b_off1[i+1]) have bi = i;
                                        b_idx2[b_off2[i] .. b_off2[i+1]) list slots with bj = i */
  /* neighbour table: pairs i < j (internal), sorted by (i, j) */
  int64_t P, Pcap;
  int64_t *toff;            /* row offsets: pairs [toff[i], toff[i+1]) have ti = i */
  int32_t *ti, *tj, *tbond; /* tbond: user bond id of the pair, or -1 */
  double *tr0;
  double *tcd;              /* dashpot: the pair's damping coefficient c = 2 zeta sqrt(m_eff k) (masses are fixed) */
  uint8_t *tflip;           /* 1 when perm[i] > perm[j]: the reference's (a, b) is (j, i) */
  double *ft[3];            /* friction history per pair: tangential force on b (reference orientation) */
  uint8_t *tsl, *thad;      /* sliding flag; 1 when the pair was a contact at the last evaluation */
  double *tsp[3];           /* implicit: end-of-step slip velocity (global, reference orientation) */
  uint8_t *tstop;           /* implicit: stopping flag */
  /* candidates: table pairs not joined by an intact bond (compact, sorted by pair index) */
  int64_t C, Ccap;
  int32_t *cand;
  /* each candidate's forces in one record of cs doubles (the pair pass writes them, the gather
   * reads them: one 64-byte-aligned line a pair in 2D with dashpot and spring friction, instead
   * of one an array): [0, DIM) repulsion on the internal first particle, [DIM, 2 DIM) its dashpot
   * (has_dashpot), [co_ffr, +DIM) its friction (has_friction; co_ffr = lsm_rec_ffr), [co_heat =
   * co_ffr + DIM] the pair's heat (spring friction); stale while open */
  double *crec;
  int cs, co_ffr, co_heat;
  double *cN;       /* friction: each touching candidate's normal force of the last pair pass (the implicit
                       solve's, and the contact record's, lsm_contacts) */
  uint8_t *ctouch;  /* 1: touching at the last pair pass */
  uint8_t *itouch;  /* per incidence (c_inc slot), ctouch of its candidate: the gather reads a
                       particle's touching pairs from it 16 slots at a time (16 bytes of padding) */
  int32_t *cpos2;   /* per candidate, its second particle's c_inc slot */
  int32_t *c_off1, *c_ioff, *c_inc; /* candidates [c_off1[i], c_off1[i+1]) have ti = i; incidence as
                                       b_inc: c_inc[c_ioff[i] .. c_ioff[i+1]) = (q << 1) | (i == tj) */
  int cand_dirty;            /* 1: make the list from the table; 2: merge the pairs freed by breaks */
  int bonds_dirty;           /* broken bonds still hold slots (a break inside the thread team: the
                                slots are compacted after it, before the next evaluation) */
  int32_t *cnew;             /* the table pairs whose bond broke since the list was made */
  int64_t ncnew, cnew_cap;
  int32_t *csrc_off, *csrc; /* per particle block, CSR: the blocks holding the first particle of a
                                candidate ending in it (lsm_candidates) */
  /* near list (fused pass only): the candidates with r < r0 + near_h at the last refresh, per
   * particle block from the block's first candidate (nearq[c_off1[i0] ..], ncount[blk] of them, in
   * increasing order).  Between refreshes the pair pass walks only them: a candidate outside it
   * cannot touch while no two particles have moved near_h together since the refresh, which
   * 2 near_B < near_h guarantees (near_B: the sum over the steps since the refresh of the step's
   * largest drift |dt v|).  Skipped candidates are open: at the refresh the full pass cleared
   * their touching flags and friction history, so the forces and sums are the full pass's bits */
  int32_t *nearq, *ncount;
  int near_ok;    /* 1: nearq holds the candidates near at the last refresh (the list unchanged since) */
  double near_h, near_B;
  int64_t near_refreshes, near_uses; /* fused evaluations that refreshed / walked the near list */
  int64_t csrc_cap;
  int32_t *chist;           /* per-thread histograms of second particles (the candidates' and the
                               bond slots' incidence): n + 1 counts each, chist_T threads' worth */
  int chist_T;
  /* scalars */
  int64_t step;
  double time, dt_lo, dt_hi, vmax2;
  double e_bond, e_contact, e_wall, e_fric, released, heat, dissipated, gravity_work, plate_work;
  int64_t contacts, sliding, wall_sliding, wall_contacts; /* friction: sliding pair / wall contacts */
  int64_t builds, nbs_cap;
  int64_t fr_solves, fr_iterations, fr_max_iterations, fr_unconverged, fr_local_unconverged,
          fr_newton_iterations, fr_pairs;
  int64_t fr_last_iterations; /* of the last solve */
  double fr_last_residual;    /* the last solve's final natural residual over max bound */
  int64_t *build_steps;
  double timer[LSM_T_COUNT];
  /* block partial sums */
  int64_t part_cap;
  double *part;
};

/* internal errors */
int lsm_fail(int code, const char *fmt, ...);
void *lsm_alloc(size_t bytes);
int lsm_grow_pairs(lsm *s, int64_t P);
int lsm_grow_cands(lsm *s, int64_t C);
double *lsm_partials(lsm *s, int64_t nblocks);
int lsm_block_sources(int n, const int32_t *off, const int32_t *first, int32_t **src_off, int32_t **src,
                      int64_t *cap, int threads);
int32_t *lsm_histograms(lsm *s, int T);

/* the per-thread histograms h (nth of them, n + 1 counts each) of one particle j: their total;
 * then their counts turned into each thread's first place in j's list, which starts at `at`
 * (threads in order) */
static inline int32_t lsm_hist_total(const int32_t *h, int n, int nth, int j) {
  int32_t c = 0;
  for (int t = 0; t < nth; t++) c += h[(size_t)(n + 1) * t + j];
  return c;
}
static inline void lsm_hist_places(int32_t *h, int n, int nth, int j, int32_t at) {
  for (int t = 0; t < nth; t++) {
    int32_t *ht = h + (size_t)(n + 1) * t + j, c = *ht;
    *ht = at;
    at += c;
  }
}

/* the buffer after b (three rotate) */
static inline int lsm_next(int b) { return b == 2 ? 0 : b + 1; }
/* a force evaluation succeeded: its per-particle heat (heat_n) becomes the state's */
static inline void lsm_commit_heat(lsm *s) {
  if (!s->has_friction) return;
  double *h = s->heat_p;
  s->heat_p = s->heat_n;
  s->heat_n = h;
}

/* fixed-size blocks */
/* where a candidate record's friction force starts (after the repulsion and, with a dashpot, its
 * force): the one place the layout is derived, by lsm_new and by the gather's compiled variants */
static inline int lsm_rec_ffr(int dim, int dashpot) { return dim * (1 + dashpot); }
static inline int64_t lsm_nblocks(int64_t n) { return (n + LSM_BLK - 1) / LSM_BLK; }

/* the rebuild criterion's quick part (the two largest displacements since the build, top1 >=
 * top2, squared): 0 when no two particles can have closed the skin, so no per-particle test is
 * needed (neighbours.c lsm_needs_rebuild) */
static inline int lsm_rebuild_possible(const lsm *s, double top1, double top2) {
  return s->n >= 2 && !(sqrt(top2) + sqrt(top1) < s->alpha * 2.0 * s->rmin);
}

/* round half to even for |y| < 2^51 without libm (SSE2 has no roundsd): equals rint / np.round */
static inline double lsm_rint(double y) {
  const double big = 6755399441055744.0; /* 1.5 * 2^52 */
  if (fabs(y) < 2251799813685248.0) {
    double t = y + big; /* not folded: no -fassociative-math */
    return t - big;
  }
  return y;
}

/* The kernels api.c calls, one copy per dimension (the kernel sources call them by their plain
 * names, lsm_build etc.; dim.h maps each name to its symbol) */
int lsm_rebuild_bonds_d2(lsm *s);
int lsm_rebuild_bonds_d3(lsm *s);
int lsm_build_d2(lsm *s, int initial);
int lsm_build_d3(lsm *s, int initial);
int lsm_forces_d2(lsm *s, int t, double dt, int with_prev, int fuse, int drift_to);
int lsm_forces_d3(lsm *s, int t, double dt, int with_prev, int fuse, int drift_to);
double lsm_vmax2_d2(lsm *s, int t);
double lsm_vmax2_d3(lsm *s, int t);
int lsm_advance_d2(lsm *s, int64_t nsteps, int64_t *info, double *value);
int lsm_advance_d3(lsm *s, int64_t nsteps, int64_t *info, double *value);
double lsm_kinetic_d2(lsm *s);
double lsm_kinetic_d3(lsm *s);
int lsm_virial_d2(lsm *s, double *out);
int lsm_virial_d3(lsm *s, double *out);
int lsm_check_lists_d2(lsm *s);
int lsm_check_lists_d3(lsm *s);
int64_t lsm_contact_record_d2(lsm *s, int64_t cap, int64_t *A, int64_t *B, double *nrm, double *N, double *force,
                              uint8_t *sliding, uint8_t *stopping, double *slip);
int64_t lsm_contact_record_d3(lsm *s, int64_t cap, int64_t *A, int64_t *B, double *nrm, double *N, double *force,
                              uint8_t *sliding, uint8_t *stopping, double *slip);

/* the interval h of the friction impulse h f (reference/friction.py ImplicitFriction): the force of
 * an evaluation enters kick 2 of its step and kick 1 of the next, dt in all, so that the solve
 * imposes Coulomb's law on the half-step velocity the next drift uses; the initial evaluation
 * (lsm_init, before any drift) enters kick 1 only: dt/2 */
static inline double lsm_impulse_interval(const lsm *s, double dt) { return s->initialised ? dt : 0.5 * dt; }

#endif
