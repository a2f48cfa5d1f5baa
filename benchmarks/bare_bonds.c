/* The bare bond loop: the yardstick of the lattice throughput goal ("a bare C loop of the bond
 * force alone, with none of the model's bookkeeping").  Compiled by benchmarks/bare.py with the
 * native core's flags and timed beside it on the same lattice, so the goal can be read on any
 * machine as a ratio (benchmarks/goals.toml, lattice_vs_bare_loop: 30 M against a bare 40 M, 0.75).
 *
 * One call runs `steps` evaluations of every bond's linear spring, f = k (r - r0) / r dx (dx =
 * x_j - x_i, minimum image on periodic axes), scattered into F (SoA, F zeroed first).  With
 * integrate = 1 each evaluation is followed by a leapfrog step with unit masses (one kick, one
 * drift: the least a complete step needs).  Nothing else: no breaking, no repulsion, no neighbour
 * table, no energies, no determinism machinery, one thread.
 */
#include <math.h>
#include <stdint.h>

static inline double wrap(double d, double L, double half, int periodic) {
  if (periodic) {
    if (d > half) d -= L;
    else if (d < -half) d += L;
  }
  return d;
}

double bare_bond_steps(int64_t n, int64_t nb, const int64_t *bi, const int64_t *bj, const double *r0,
                       double *x, double *y, double *vx, double *vy, double *fx, double *fy, const double *box,
                       const int64_t *periodic, double k, double dt, int64_t steps, int integrate) {
  const double Lx = box[0], Ly = box[1], hx = 0.5 * Lx, hy = 0.5 * Ly;
  const int px = (int)periodic[0], py = (int)periodic[1];
  double check = 0.0;
  for (int64_t s = 0; s < steps; s++) {
    for (int64_t i = 0; i < n; i++) fx[i] = 0.0, fy[i] = 0.0;
    for (int64_t q = 0; q < nb; q++) {
      const int64_t i = bi[q], j = bj[q];
      const double dx = wrap(x[j] - x[i], Lx, hx, px), dy = wrap(y[j] - y[i], Ly, hy, py);
      const double r = sqrt(dx * dx + dy * dy);
      const double w = k * (r - r0[q]) / r;
      fx[i] += w * dx, fy[i] += w * dy;
      fx[j] -= w * dx, fy[j] -= w * dy;
    }
    if (integrate)
      for (int64_t i = 0; i < n; i++) {
        vx[i] += dt * fx[i], vy[i] += dt * fy[i];
        x[i] += dt * vx[i], y[i] += dt * vy[i];
      }
  }
  for (int64_t i = 0; i < n; i++) check += fx[i] * fx[i] + fy[i] * fy[i];
  return check; /* (so the loop cannot be optimised away; also a sanity value for the caller) */
}
