/* The Cundall-Strack spring friction law, reference/friction.py SpringFriction.
 *
 * Per contact (a, b) with unit normal n (a -> b), relative velocity dv = v_b - v_a, normal force
 * N >= 0 and the stored tangential force f_t on b (global coordinates):
 *
 *   turn into the tangent plane:  f_t <- (f_t - (f_t . n) n) |f_t|_old / |f_t - (f_t . n) n|
 *   trial:   f_trial = f_t - k_t dt du,    du = dv - (dv . n) n
 *   state:   stuck before (or new): slides when |f_trial| >  mu_s N
 *            sliding before:        slides when |f_trial| >  mu_d N
 *   force:   stuck: f_t' = f_trial;  sliding: f_t' = mu_d N f_trial / |f_trial|
 *   heat of a sliding contact: max(0, (|f_t|^2 - |f_t'|^2) / (2 k_t) - f_t . (dt du))
 *
 * Same operations in the same order as the NumPy code.
 */
#ifndef LSM_FRICTION_H
#define LSM_FRICTION_H
#include "core.h"

/* updates ft (force on b) and *sliding in place; returns the heat */
static inline double spring_law(const lsm *s, double ft[DIM], uint8_t *sliding, const double n[DIM],
                                const double dv[DIM], double N, double dt) {
  double old = sqrt(dot(ft, ft));
  double fn = dot(ft, n);
  for (int a = 0; a < DIM; a++) ft[a] = ft[a] - fn * n[a];
  double nw = sqrt(dot(ft, ft));
  double fac = nw > 0 ? old / nw : 0.0;
  for (int a = 0; a < DIM; a++) ft[a] = ft[a] * fac;
  double dvn = dot(dv, n), du[DIM], trial[DIM], sv[DIM];
  for (int a = 0; a < DIM; a++) du[a] = dv[a] - dvn * n[a];
  if (s->still_initial) /* the first evaluation, before any step: no displacement yet */
    for (int a = 0; a < DIM; a++) du[a] = 0.0;
  double ktdt = s->k_t * dt;
  for (int a = 0; a < DIM; a++) trial[a] = ft[a] - ktdt * du[a];
  double tn = sqrt(dot(trial, trial));
  double bound = (*sliding ? s->mu_d : s->mu_s) * N;
  int sl = tn > bound;
  double cap = s->mu_d * N;
  double scale = sl ? cap / (tn > 0 ? tn : 1.0) : 1.0;
  double heat = 0.0;
  if (sl) {
    for (int a = 0; a < DIM; a++) sv[a] = dt * du[a];
    double ts = tn * scale;
    heat = (dot(ft, ft) - ts * ts) / (2.0 * s->k_t) - dot(ft, sv);
    if (heat < 0.0) heat = 0.0;
  }
  for (int a = 0; a < DIM; a++) ft[a] = trial[a] * scale;
  *sliding = (uint8_t)sl;
  return heat;
}
#endif
