/* serial.c — basis training's BLAS and LAPACK on one thread (solver.h,
 * btf_blas_serial_enter).
 *
 * Why. OpenBLAS 0.3.21's results depend on its thread count, SGEMM
 * included: under 1 and 2 threads the FAST V-step product at `tiny` differs
 * in 41% of its entries (the threaded driver splits the tiles, and a
 * tile's edge columns are summed in another order than its interior),
 * dgeqrf of 26136 x 32 in 15%, dsyevr of 1536 x 1536 in nearly every
 * eigenvector entry; the fit carries that from sweep to sweep, and btfd's
 * default basis trained under OPENBLAS_NUM_THREADS=2 had fingerprint
 * 2450dee443e2e3d5 against 87c0f447da4531d0 under 1, after which every
 * default scan planned on the other failed its basis check. No call
 * pattern makes those kernels thread-invariant, so training runs them on
 * one thread: the same bits under any setting (test-train-threads). It
 * costs nothing on this project's machines, where the two vCPUs share one
 * core's vector units (training at `small` took 128 s with 2 threads, 101 s
 * with 1).
 *
 * Invariant and its price: the thread count is OpenBLAS's process-global
 * setting, so nothing else may run BLAS concurrently with training. btfd
 * builds its defaults in the queue's thread before a scan starts, never
 * during one; the CLI trains in its own process. Nested scopes keep the
 * outermost caller's saved count.
 */
#include "solver.h"

#include <cblas.h>
#include <pthread.h>

static pthread_mutex_t mu = PTHREAD_MUTEX_INITIALIZER;
static int depth, saved;

void btf_blas_serial_enter(void)
{
  pthread_mutex_lock(&mu);
  if (depth++ == 0) {
    saved = openblas_get_num_threads();
    openblas_set_num_threads(1);
  }
  pthread_mutex_unlock(&mu);
}

void btf_blas_serial_leave(void)
{
  pthread_mutex_lock(&mu);
  if (depth > 0 && --depth == 0) openblas_set_num_threads(saved);
  pthread_mutex_unlock(&mu);
}
