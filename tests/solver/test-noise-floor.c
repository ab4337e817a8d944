/* test-noise-floor.c — the weight model's floor from the data's own noise
 * (robust.c, dark_floor): known answers on an exact low-rank matrix with
 * Gaussian noise of a known SD added.
 *
 * X = U V with U >= 0 rows scaled over four decades (so the darkest 1% of
 * the entries lie far below the noise) and V >= 0: rank d exactly, so the
 * true basis U explains all of X and the dark residuals are the noise
 * alone. For each SD s (0, and 3e-3, 3e-2, 0.3 x the median):
 *  - the floor the projection reports is eps (1e-3 x the median) for s = 0
 *    and within [0.7 s, 1.5 s] where s is above eps;
 *  - almost no noisy entry is rejected (at most 1e-3 of them: noise is
 *    weighed, never taken for a flaw);
 *  - its log-RMSE against the noise-free X is no worse than the plain
 *    weights' (1 / max(d, eps)^2, the other code path) by more than 2%;
 *  - held at eps (no_dark_floor), the same fit rejects more entries: the
 *    failure the floor mends (a noisy dark entry read as a factor-20 miss).
 */
#include "check.h"
#include "solver/solver.h"

#include <cblas.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static uint64_t rng = 0x9e3779b97f4a7c15ull;
static double urand(void)
{
  rng ^= rng << 13, rng ^= rng >> 7, rng ^= rng << 17;
  return (double)(rng >> 11) / 9007199254740992.0;
}
static double nrand(void)
{
  double u = urand(), v = urand();
  return sqrt(-2 * log(u > 0 ? u : 1e-300)) * cos(2 * M_PI * v);
}

static int cmpf(const void *a, const void *b)
{
  float x = *(const float *)a, y = *(const float *)b;
  return (x > y) - (x < y);
}

static double log_rmse(const float *U, int n_lv, int d, const float *V, int n_tx,
                       const float *X)
{
  const size_t N = (size_t)n_lv * n_tx;
  float *Xh = malloc(sizeof(float) * N);
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_lv, n_tx, d, 1.f, U, d, V, n_tx,
              0.f, Xh, n_tx);
  btf_metrics_t m;
  CHECK(btf_metrics_compute(X, Xh, N, &m) == 0);
  free(Xh);
  return m.log_rmse;
}

int main(void)
{
  enum { N_LV = 3000, N_TX = 200, D = 6 };
  const size_t N = (size_t)N_LV * N_TX;
  float *U = malloc(sizeof(float) * N_LV * D), *V = malloc(sizeof(float) * D * N_TX);
  float *X = malloc(sizeof(float) * N), *B = malloc(sizeof(float) * N);
  float *Vh = malloc(sizeof(float) * D * N_TX), *tmp = malloc(sizeof(float) * N);
  for (int i = 0; i < N_LV; i++) {
    const double a = pow(10, -4 * urand());
    for (int k = 0; k < D; k++) U[i * D + k] = (float)(a * (0.1 + 0.9 * urand()));
  }
  for (int k = 0; k < D * N_TX; k++) V[k] = (float)urand();
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, N_LV, N_TX, D, 1.f, U, D, V, N_TX,
              0.f, X, N_TX);
  memcpy(tmp, X, sizeof(float) * N);
  qsort(tmp, N, sizeof(float), cmpf);
  const double med = tmp[N / 2], eps = 1e-3 * med;

  static const double rel[] = {0, 3e-3, 3e-2, 0.3};
  for (size_t c = 0; c < sizeof rel / sizeof *rel; c++) {
    const double s = rel[c] * med;
    for (size_t k = 0; k < N; k++) B[k] = (float)(X[k] + s * nrand());
    btf_error_t err;
    btf_robust_opts_t o, held, plain;
    btf_robust_opts_default(&o);
    held = o;
    held.no_dark_floor = 1;
    plain = o;
    plain.rounds = 0;
    btf_robust_stats_t st, sth, stp;
    CHECK(btf_project_robust(U, N_LV, D, B, N_TX, &o, Vh, &st, &err) == 0);
    const double e_model = log_rmse(U, N_LV, D, Vh, N_TX, X);
    CHECK(btf_project_robust(U, N_LV, D, B, N_TX, &held, Vh, &sth, &err) == 0);
    const double e_held = log_rmse(U, N_LV, D, Vh, N_TX, X);
    CHECK(btf_project_robust(U, N_LV, D, B, N_TX, &plain, Vh, &stp, &err) == 0);
    const double e_plain = log_rmse(U, N_LV, D, Vh, N_TX, X);
    printf("noise SD %.0e x median: floor %.3g (SD %.3g, eps %.3g); rejected %zu, at eps %zu; "
           "log-RMSE model %.4g, at eps %.4g, plain %.4g\n",
           rel[c], st.phi, s, eps, st.rejected, sth.rejected, e_model, e_held, e_plain);
    if (s == 0) {
      /* an exact fit: the dark residuals are nil, the floor is the metric's eps */
      CHECK_MSG(fabs(st.phi - eps) <= 0.05 * eps, "noise-free floor %g, eps %g", st.phi, eps);
      CHECK_MSG(e_model < 1e-3, "noise-free projection log-RMSE %g", e_model);
      CHECK_EQ(st.rejected, 0);
    } else {
      CHECK_MSG(st.phi >= 0.7 * s && st.phi <= 1.5 * s, "floor %g for noise SD %g", st.phi, s);
      CHECK_MSG(st.rejected <= N / 1000, "%zu of %zu noisy entries rejected", st.rejected, N);
      CHECK_MSG(sth.rejected > st.rejected, "at eps %zu rejected, with the floor %zu",
                sth.rejected, st.rejected);
      CHECK_MSG(e_model <= 1.02 * e_plain, "log-RMSE %g, plain weights %g", e_model, e_plain);
    }
  }
  free(U), free(V), free(X), free(B), free(Vh), free(tmp);
  return check_result("noise-floor");
}
