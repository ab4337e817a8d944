/* wlra-data.h — synthetic test matrices for the WLRA tests: positive
 * low-rank factors with HDR row scaling, plus an independent random
 * stream (xorshift64*, not the solver's splitmix64). */
#ifndef BTF_TEST_WLRA_DATA_H
#define BTF_TEST_WLRA_DATA_H
#include "core/core.h"
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

static uint64_t td_state = 0x2545f4914f6cdd1dULL;
static inline double td_u01(void) /* (0, 1) */
{
  td_state ^= td_state >> 12;
  td_state ^= td_state << 25;
  td_state ^= td_state >> 27;
  return ((double)((td_state * 0x2545f4914f6cdd1dULL) >> 11) + 0.5) * 0x1.0p-53;
}
static inline double td_normal(void)
{
  return sqrt(-2 * log(td_u01())) * cos(6.283185307179586 * td_u01());
}

/* D (m x n) = diag(10^(decades * (u - 1/2))) * P Q with P, Q >= 0 of rank r,
 * times (1 + noise * N(0,1)) (clamped positive). Caller frees. */
static inline float *td_hdr(int m, int n, int r, double decades, double noise)
{
  double *P = malloc(sizeof(double) * m * r), *Q = malloc(sizeof(double) * r * n);
  float *D = malloc(sizeof(float) * (size_t)m * n);
  for (int i = 0; i < m * r; i++) P[i] = td_u01();
  for (int i = 0; i < r * n; i++) Q[i] = td_u01() * td_u01();
  for (int i = 0; i < m; i++) {
    double s = pow(10.0, decades * (td_u01() - 0.5));
    for (int j = 0; j < n; j++) {
      double acc = 0;
      for (int k = 0; k < r; k++) acc += P[i * r + k] * Q[k * n + j];
      double e = 1 + noise * td_normal();
      if (e < 0.1) e = 0.1;
      D[(size_t)i * n + j] = (float)(s * acc * e);
    }
  }
  free(P);
  free(Q);
  return D;
}

/* max |U^T U - I| for U (m x c) row-major. */
static inline double td_orth_err(const float *U, int m, int c)
{
  double e = 0;
  for (int a = 0; a < c; a++)
    for (int b = 0; b < c; b++) {
      double s = 0;
      for (int i = 0; i < m; i++) s += (double)U[(size_t)i * c + a] * U[(size_t)i * c + b];
      s -= a == b;
      if (fabs(s) > e) e = fabs(s);
    }
  return e;
}

static inline int td_all_finite(const float *x, size_t n)
{
  for (size_t i = 0; i < n; i++)
    if (!isfinite(x[i])) return 0;
  return 1;
}

/* Mean relative error of U V against D recomputed here (independent of the
 * solver): RMS over finite entries of (UV - D)/max(D, eps). */
static inline double td_mean_rel(const float *D, int m, int n, const float *U,
                                 const float *V, int c, double eps)
{
  double s = 0;
  size_t k = 0;
  for (int i = 0; i < m; i++)
    for (int j = 0; j < n; j++) {
      float d = D[(size_t)i * n + j];
      if (!isfinite(d)) continue;
      double x = 0;
      for (int a = 0; a < c; a++) x += (double)U[(size_t)i * c + a] * V[(size_t)a * n + j];
      double e = (x - d) / fmax(d, eps);
      s += e * e;
      k++;
    }
  return sqrt(s / (double)k);
}
#endif
