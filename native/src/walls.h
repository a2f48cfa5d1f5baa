/* Rigid planar walls, reference/walls.py: a wall through p with unit normal n (into the domain)
 * pushes a particle of radius R at signed distance d = (x - p) . n < R with
 *
 *     f = (k delta) n,  delta = R - d,  U = k delta^2 / 2      (conservative)
 *     f = -c (v . n) n, c = 2 zeta sqrt(m k)                   (dashpot, dissipative)
 *
 * and the normal force N = f . n (+ the dashpot's) for the friction law (wall: a particle at rest).
 */
#ifndef LSM_WALLS_H
#define LSM_WALLS_H
#include "dim.h"

/* signed distance of x from wall w */
static inline double wall_distance(const lsm *s, int w, const double x[DIM]) {
  double d[DIM];
  for (int a = 0; a < DIM; a++) d[a] = x[a] - s->walls.point[w][a];
  return dot(d, s->walls.normal[w]);
}

/* repulsion on a particle at distance d < R: force fw, returns U */
static inline double wall_force(const lsm *s, int w, double R, double d, double fw[DIM]) {
  double delta = R - d;
  double kd = s->params.k_contact * delta;
  for (int a = 0; a < DIM; a++) fw[a] = kd * s->walls.normal[w][a];
  return 0.5 * s->params.k_contact * delta * delta;
}
#endif
