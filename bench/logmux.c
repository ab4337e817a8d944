/* bench/logmux.c — the log-basis fit of multiplexed frames (solver/logmux.c)
 * at `small` size: the code before the batching (opts reference_path: the
 * per-texel Jacobian loop, and the posterior's float64 triangular solve)
 * against the texel-batched DGEMM Jacobian and the float32 posterior, in
 * the same process on the same data, with and without the posterior.
 *
 *   bench-logmux [reps] [n_s] [code K]
 *   BENCH_LOGMUX_ONLY=0|1: run only the baseline or the batched fit (for perf)
 *
 * Synthetic and self-contained: a random log basis (n_lv = 198 LEDs x 11
 * cameras x 12 rotations = 26136 rows, d 128, sigma_k = 2 * 0.96^k, row
 * references log-uniform over 1e-3 .. 1e-1), 768 texels with coefficients
 * drawn from the prior, n_s samples (default 50) of the S-matrix code (100
 * LEDs per pattern; K > 0: btf_code_klimited) at random rotations, each
 * giving 11 rows, and 1% relative noise on the sums. Prints the median
 * time of each variant, the ratio, and how far the two results differ
 * (the same iteration with another summation order; the variance also by
 * its float32 product). */
#include "patterns/patterns.h"
#include "solver/solver.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static uint64_t rs = 0x9e3779b97f4a7c15ull;
static double urand(void)
{
  rs ^= rs << 13, rs ^= rs >> 7, rs ^= rs << 17;
  return (rs >> 11) * (1.0 / 9007199254740992.0);
}
static double nrand(void)
{
  double u = urand(), v = urand();
  return sqrt(-2 * log(u > 0 ? u : 1e-300)) * cos(6.283185307179586 * v);
}
static int cmpd(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return x < y ? -1 : x > y;
}

int main(int argc, char **argv)
{
  const int reps = argc > 1 ? atoi(argv[1]) : 3, n_s = argc > 2 ? atoi(argv[2]) : 50;
  const int K = argc > 3 ? atoi(argv[3]) : 0;
  const int n_led = 198, n_cam = 11, n_rot = 12, d = 128, n_tx = 768;
  const int n_lv = n_led * n_cam * n_rot;
  if (reps < 1 || n_s < 1) {
    fprintf(stderr, "usage: bench-logmux [reps >= 1] [n_s >= 1] [K]\n");
    return 2;
  }
  btf_error_t err = {0};
  btf_code_t code;
  if ((K > 0 ? btf_code_klimited(n_led, K, 7, &code, &err) : btf_code_smatrix(n_led, &code, &err))) {
    fprintf(stderr, "bench-logmux: %s\n", err.msg);
    return 1;
  }
  btf_logbasis_t lb = {n_lv, d, malloc(sizeof(float) * (size_t)n_lv * d),
                       malloc(sizeof(float) * d), malloc(sizeof(float) * n_lv), 1e-4, 0, 0, 0, 0};
  for (size_t e = 0; e < (size_t)n_lv * d; e++) lb.U[e] = (float)(nrand() / sqrt(n_lv) * 8);
  for (int k = 0; k < d; k++) lb.sigma[k] = (float)(2 * pow(0.96, k));
  for (int l = 0; l < n_lv; l++) lb.ref[l] = (float)pow(10, -3 + 2 * urand());

  /* rows: n_s samples x n_cam cameras, each the code's pattern summed */
  const int m = n_s * n_cam;
  int *ptr = malloc(sizeof(int) * (m + 1)), *lv = malloc(sizeof(int) * (size_t)m * n_led);
  float *w = malloc(sizeof(float) * (size_t)m * n_led);
  int q = 0;
  for (int s = 0; s < n_s; s++) {
    int rot = (int)(urand() * n_rot), pat = (int)(urand() * code.n_pat);
    for (int cam = 0; cam < n_cam; cam++) {
      ptr[s * n_cam + cam] = q;
      for (int l = 0; l < n_led; l++)
        if (code.P[(size_t)pat * n_led + l] != 0) {
          lv[q] = (rot * n_cam + cam) * n_led + l;
          w[q++] = code.P[(size_t)pat * n_led + l];
        }
    }
  }
  ptr[m] = q;
  btf_logmux_rows_t rows = {m, ptr, lv, w, NULL};

  /* the truth and its measurements */
  float *Y = malloc(sizeof(float) * (size_t)m * n_tx);
  double *z = malloc(sizeof(double) * d), cap = 0;
  float *X = malloc(sizeof(float) * (size_t)n_lv);
  for (int j = 0; j < n_tx; j++) {
    for (int k = 0; k < d; k++) z[k] = lb.sigma[k] * nrand() * 0.5;
    for (int l = 0; l < n_lv; l++) {
      double v = 0;
      for (int k = 0; k < d; k++) v += lb.U[(size_t)l * d + k] * z[k];
      X[l] = (float)((lb.ref[l] + lb.eps) * exp(v) - lb.eps);
      if (X[l] > cap) cap = X[l];
    }
    for (int i = 0; i < m; i++) {
      double y = 0;
      for (int p = ptr[i]; p < ptr[i + 1]; p++) y += w[p] * X[lv[p]];
      Y[(size_t)i * n_tx + j] = (float)(y * (1 + 0.01 * nrand()));
    }
  }

  const size_t nx = (size_t)n_lv * n_tx;
  float *B[2] = {malloc(sizeof(float) * nx), malloc(sizeof(float) * nx)};
  float *V[2] = {malloc(sizeof(float) * nx), malloc(sizeof(float) * nx)};
  printf("bench-logmux: n_lv %d, d %d, %d texels, n_s %d (m %d rows, %d terms, %s)\n", n_lv, d,
         n_tx, n_s, m, q, code.name);
  for (int post = 0; post < 2; post++) {
    double med[2];
    btf_logmux_info_t info[2];
    const char *only = getenv("BENCH_LOGMUX_ONLY");
    for (int v = 0; v < 2; v++) {
      double t[16];
      if (only && atoi(only) != v) {
        memset(&info[v], 0, sizeof info[v]);
        med[v] = NAN;
        continue;
      }
      int nr = reps < 16 ? reps : 16;
      for (int r = 0; r < nr; r++) {
        btf_logmux_opts_t o;
        btf_logmux_opts_default(&o);
        o.cap = 2 * cap;
        o.reference_path = v == 0;
        o.logvar = post ? V[v] : NULL;
        double t0 = btf_now_s();
        if (btf_logbasis_fit_mux(&lb, &rows, Y, NULL, n_tx, &o, B[v], &info[v], &err)) {
          fprintf(stderr, "bench-logmux: %s\n", err.msg);
          return 1;
        }
        t[r] = btf_now_s() - t0;
      }
      qsort(t, nr, sizeof t[0], cmpd);
      med[v] = t[nr / 2];
    }
    double db = 0, dv = 0;
    for (size_t e = 0; e < nx && !only; e++) {
      double a = B[0][e], b = B[1][e];
      double r = fabs(a - b) / fmax(fabs(a), 1e-30);
      if (r > db) db = r;
      if (post) {
        double s = fabs(V[0][e] - V[1][e]) / fmax(fabs(V[0][e]), 1e-30);
        if (s > dv) dv = s;
      }
    }
    printf("%-22s reference %7.2f s, batched %7.2f s: %.2fx (median of %d); "
           "iterations %.1f / %.1f; max relative difference %.1e%s",
           post ? "fit + posterior" : "fit", med[0], med[1], med[0] / med[1], reps,
           info[0].iters_mean, info[1].iters_mean, db, post ? "" : "\n");
    if (post) printf(", variance %.1e\n", dv);
  }
  return 0;
}
