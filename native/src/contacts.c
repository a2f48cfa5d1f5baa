/* The pair pass over the candidate pairs (tabled, not joined by an intact bond):
 * repulsion (conservative) and the normal dashpot (dissipative) of the touching ones
 * (reference/contacts.py ContactTerm).  Forces are stored per candidate, acting on the pair's
 * internal first particle; the gather (integrate.c) sums them per particle. */
#include <omp.h>

#include "contacts.h"

void FN(lsm_pair_pass)(lsm *s, int t) {
  const int64_t C = s->C, nblk = lsm_nblocks(C);
  const double k = s->k_contact;
  const int dashpot = s->has_dashpot, fric = s->has_friction;
  const double c2z = 2.0 * s->zeta;
  double *part = lsm_partials(s, nblk);
#pragma omp parallel for num_threads(s->threads) if(nblk >= 2) schedule(static)
  for (int64_t blk = 0; blk < nblk; blk++) {
    double e = 0.0, cnt = 0.0;
    const int64_t k1 = (blk + 1) * LSM_BLK < C ? (blk + 1) * LSM_BLK : C;
    for (int64_t q = blk * LSM_BLK; q < k1; q++) {
      const int32_t p = s->cand[q], i = s->ti[p], j = s->tj[p];
      double dx[DIM], f[DIM];
      for (int a = 0; a < DIM; a++) dx[a] = s->x[t][a][j] - s->x[t][a][i];
      min_image(s, dx);
      double r = sqrt(dot(dx, dx)), r0 = s->tr0[p];
      if (!(r < r0)) { /* not touching: the gather skips it (its force arrays are left stale) */
        s->ctouch[q] = 0;
        continue;
      }
      s->ctouch[q] = 1;
      cnt += 1.0;
      e += repulsion_force(dx, r, r0, k, f);
      for (int a = 0; a < DIM; a++) s->fc[a][q] = f[a];
      double normal = k * (r0 - r);
      if (dashpot) {
        double mi = s->m[i], mj = s->m[j];
        double m_eff = mi * mj / (mi + mj);
        double c = c2z * sqrt(m_eff * k);
        double dv[DIM], fd[DIM];
        for (int a = 0; a < DIM; a++) dv[a] = s->v[t][a][j] - s->v[t][a][i];
        dashpot_force(dx, r, dv, c, fd);
        for (int a = 0; a < DIM; a++) s->fdp[a][q] = fd[a];
        normal = normal - dot(fd, dx) / r;
      }
      if (fric) s->cN[q] = normal;
    }
    part[blk * LSM_NPART] = e;
    part[blk * LSM_NPART + 1] = cnt;
  }
  double e = 0.0, cnt = 0.0;
  for (int64_t blk = 0; blk < nblk; blk++) {
    e += part[blk * LSM_NPART];
    cnt += part[blk * LSM_NPART + 1];
  }
  s->e_contact = e;
  s->contacts = (int64_t)cnt;
}
