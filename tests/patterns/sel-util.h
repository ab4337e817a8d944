/* sel-util.h — shared by the selection tests: a random orthonormal basis
 * (Householder QR of a Gaussian matrix, float64 then rounded), decaying
 * sigma, and an independent κ by dgesvd of [A; λI] or [Aᵀ; λI]. */
#ifndef SEL_UTIL_H
#define SEL_UTIL_H
#include "patterns/patterns.h"

#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static uint64_t su_rs = 88172645463325252ULL;
static double su_u01(void)
{
  su_rs ^= su_rs << 13;
  su_rs ^= su_rs >> 7;
  su_rs ^= su_rs << 17;
  return ((su_rs >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}
static double su_gauss(void)
{
  return sqrt(-2 * log(su_u01())) * cos(2 * M_PI * su_u01());
}

/* n x d orthonormal columns (float), sigma[k] = 10^(-3k/d) if sigma. */
static void su_basis(int n, int d, float *U, float *sigma)
{
  double *a = malloc(sizeof(double) * n * d), *tau = malloc(sizeof(double) * d);
  for (int i = 0; i < n * d; i++)
    a[i] = su_gauss();
  LAPACKE_dgeqrf(LAPACK_ROW_MAJOR, n, d, a, d, tau);
  LAPACKE_dorgqr(LAPACK_ROW_MAJOR, n, d, d, a, d, tau);
  for (int i = 0; i < n * d; i++)
    U[i] = (float)a[i];
  if (sigma)
    for (int k = 0; k < d; k++)
      sigma[k] = (float)pow(10.0, -3.0 * k / d);
  free(a), free(tau);
}

/* κ of [A; λI] (m >= d) or [Aᵀ; λI] (m < d) by dgesvd; A is m x d. */
static inline double su_kappa_svd(const double *A, int m, int d, double lambda)
{
  int wide = m < d;
  int r = wide ? m : d;          /* columns of the stacked matrix */
  int rows = (wide ? d : m) + r; /* rows of the stacked matrix */
  double *S = calloc((size_t)rows * r, sizeof(double));
  for (int i = 0; i < m; i++)
    for (int k = 0; k < d; k++) {
      if (wide)
        S[(size_t)k * r + i] = A[(size_t)i * d + k];
      else
        S[(size_t)i * r + k] = A[(size_t)i * d + k];
    }
  int off = wide ? d : m;
  for (int k = 0; k < r; k++)
    S[(size_t)(off + k) * r + k] = lambda;
  double *s = malloc(sizeof(double) * r), *sup = malloc(sizeof(double) * r);
  int info = LAPACKE_dgesvd(LAPACK_ROW_MAJOR, 'N', 'N', rows, r, S, r, s, NULL, 1, NULL, 1, sup);
  double k = info ? NAN : (s[r - 1] > 0 ? s[0] / s[r - 1] : INFINITY);
  free(S), free(s), free(sup);
  return k;
}
#endif
