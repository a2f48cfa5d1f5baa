/* A spin-then-yield barrier for a loop that synchronises many times a step (the implicit friction
 * solve's outer iterations: two or three barriers each, dozens of iterations a step).
 *
 * Why not OpenMP's barrier: lattice_solid runs libgomp with OMP_WAIT_POLICY=PASSIVE by default (a
 * spinning thread steals the core a competing process needs), and under that policy every barrier
 * puts the waiting threads to sleep and wakes them through the kernel, a system call and a reschedule
 * each time, which a loop of short phases cannot amortise.  Here a waiting thread spins briefly, then
 * keeps calling sched_yield(): on an idle core it stays responsive, on a contended one it hands the
 * core to whoever else is runnable.  The barrier orders nothing numerically: results do not depend on
 * it. */
#ifndef LSM_BARRIER_H
#define LSM_BARRIER_H
#include <sched.h>
#include <stdatomic.h>
#if defined(__SSE2__)
#include <emmintrin.h>
#define LSM_PAUSE() _mm_pause()
#else
#define LSM_PAUSE() ((void)0)
#endif

#ifndef LSM_SPINS
#define LSM_SPINS 2000 /* pauses before the first yield */
#endif

typedef struct {
  atomic_int count, sense;
  int n;
} lsm_barrier;

static inline void lsm_barrier_init(lsm_barrier *b, int n) {
  atomic_store(&b->count, 0);
  atomic_store(&b->sense, 0);
  b->n = n;
}

/* the k-th turn of a wait loop: spin briefly, then give the core away */
static inline void lsm_backoff(long k) {
  if (k < LSM_SPINS)
    LSM_PAUSE();
  else
    sched_yield();
}

/* sense-reversing barrier; *local: the thread's own sense, 0 before the first call */
static inline void lsm_barrier_wait(lsm_barrier *b, int *local) {
  const int s = !*local;
  *local = s;
  if (atomic_fetch_add(&b->count, 1) == b->n - 1) {
    atomic_store(&b->count, 0);
    atomic_store(&b->sense, s); /* releases the others (seq_cst: every write before is visible) */
    return;
  }
  for (long k = 0; atomic_load(&b->sense) != s; k++) lsm_backoff(k);
}
#endif
