/* The spring-friction pass over the candidate pairs (reference/friction.py SpringFriction):
 * history per tabled pair (force on b in the reference's orientation a < b by user index, so the
 * history is independent of the internal order), dropped when the contact opens.  The force on
 * the pair's internal first particle is stored per candidate for the gather. */
#include <omp.h>

#include "friction.h"

void FN(lsm_friction_pass)(lsm *s, int t, double dt) {
  const int64_t C = s->C, nblk = lsm_nblocks(C);
  double *part = lsm_partials(s, nblk);
#pragma omp parallel for num_threads(s->threads) if(nblk >= 2) schedule(static)
  for (int64_t blk = 0; blk < nblk; blk++) {
    double heat = 0.0, pot = 0.0, nsl = 0.0;
    const int64_t k1 = (blk + 1) * LSM_BLK < C ? (blk + 1) * LSM_BLK : C;
    for (int64_t q = blk * LSM_BLK; q < k1; q++) {
      const int32_t p = s->cand[q];
      if (!s->ctouch[q]) { /* open: its history is dropped (a pair never in contact holds none) */
        if (s->thad[p]) {
          for (int a = 0; a < DIM; a++) s->ft[a][p] = 0.0;
          s->tsl[p] = 0;
          s->thad[p] = 0;
        }
        continue;
      }
      const int flip = s->tflip[p];
      const int32_t ia = flip ? s->tj[p] : s->ti[p], ib = flip ? s->ti[p] : s->tj[p];
      double dx[DIM], n[DIM], dv[DIM], ft[DIM];
      for (int a = 0; a < DIM; a++) dx[a] = s->x[t][a][ib] - s->x[t][a][ia];
      min_image(s, dx);
      double r = sqrt(dot(dx, dx));
      for (int a = 0; a < DIM; a++) {
        n[a] = dx[a] / r;
        dv[a] = s->v[t][a][ib] - s->v[t][a][ia];
        ft[a] = s->ft[a][p];
      }
      double N = s->cN[q] > 0.0 ? s->cN[q] : 0.0;
      uint8_t sl = s->tsl[p];
      double h = spring_law(s, ft, &sl, n, dv, N, dt);
      for (int a = 0; a < DIM; a++) {
        s->ft[a][p] = ft[a];
        s->ffr[a][q] = flip ? ft[a] : -ft[a]; /* on the internal first particle */
      }
      s->tsl[p] = sl;
      nsl += sl;
      s->thad[p] = 1;
      s->cheat[q] = h;
      heat += h;
      pot += dot(ft, ft);
    }
    part[blk * LSM_NPART] = heat;
    part[blk * LSM_NPART + 1] = pot;
    part[blk * LSM_NPART + 2] = nsl;
  }
  double heat = 0.0, pot = 0.0, nsl = 0.0;
  for (int64_t blk = 0; blk < nblk; blk++) {
    heat += part[blk * LSM_NPART];
    pot += part[blk * LSM_NPART + 1];
    nsl += part[blk * LSM_NPART + 2];
  }
  s->sliding = (int64_t)nsl;
  s->heat += heat;
  s->e_fric = pot; /* sum |f_t|^2 of the pairs; the walls' are added by the gather, then / (2 k_t) */
}
