/* The elastic-brittle bond law, reference/bonds.py bond_force:
 *
 *     r = |dx|,  stretch = r - r0,   f_i = (k_b stretch / r) dx,   U = k_b stretch^2 / 2
 *
 * dx = x_j - x_i (minimum image); f_i is the force on i (f_j = -f_i): attractive when stretched,
 * repulsive when compressed.  Same operations in the same order as the NumPy code.
 */
#ifndef LSM_BONDS_H
#define LSM_BONDS_H
#include "dim.h"

static inline double bond_force(const double dx[DIM], double r, double r0, double k, double f[DIM]) {
  double stretch = r - r0;
  double s = k * stretch / r;
  for (int a = 0; a < DIM; a++) f[a] = s * dx[a];
  return 0.5 * k * stretch * stretch;
}
#endif
