/* Unbonded contacts, reference/contacts.py: for r < r0 = R_i + R_j, n = dx / r, dx = x_j - x_i,
 *
 *     repulsion  f_i = (-k delta / r) dx,   delta = r0 - r,   U = k delta^2 / 2
 *     dashpot    f_i = (c vn / r) dx,       vn = (dv . dx) / r,  dv = v_j - v_i,
 *                c = 2 zeta sqrt(m_eff k),  m_eff = m_i m_j / (m_i + m_j)
 *
 * and the normal force the friction law sees, N = k delta - (f_dashpot . dx) / r.
 */
#ifndef LSM_CONTACTS_H
#define LSM_CONTACTS_H
#include "dim.h"

static inline double repulsion_force(const double dx[DIM], double r, double r0, double k, double f[DIM]) {
  double delta = r0 - r;
  double s = -k * delta / r;
  for (int a = 0; a < DIM; a++) f[a] = s * dx[a];
  return 0.5 * k * delta * delta;
}

static inline void dashpot_force(const double dx[DIM], double r, const double dv[DIM], double c, double f[DIM]) {
  double vn = dot(dv, dx) / r;
  double s = c * vn / r;
  for (int a = 0; a < DIM; a++) f[a] = s * dx[a];
}
#endif
