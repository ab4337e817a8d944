/* test-recon-data.h — synthetic operators and an independent long-double
 * reference for the reconstruction tests. */
#ifndef TEST_RECON_DATA_H
#define TEST_RECON_DATA_H
#include <lapacke.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

static uint64_t tr_state = 0x9e3779b97f4a7c15ull;
static inline void tr_seed(uint64_t s) { tr_state = s * 0x9e3779b97f4a7c15ull + 1; }
static inline double tr_u(void)
{
  uint64_t z = (tr_state += 0x9e3779b97f4a7c15ull);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  z ^= z >> 31;
  return (z >> 11) * (1.0 / 9007199254740992.0);
}
static inline double tr_n(void)
{
  double u = tr_u() + 1e-300, v = tr_u();
  return sqrt(-2 * log(u)) * cos(2 * M_PI * v);
}

/* Z = Sigma^-1 V reference: minimises ||K z - y||^2 + lam^2 ||z||^2 per
 * column with K = A diag(sig), by long-double normal equations and Gaussian
 * elimination with partial pivoting (independent of recon.c's SVD). */
static void tr_ref_solve(const float *A, int m, int d, const float *Y, int n,
                         const float *sig, double lam, double *V)
{
  long double *G = calloc((size_t)d * d, sizeof(long double));
  long double *h = calloc((size_t)d * n, sizeof(long double));
  for (int i = 0; i < m; i++)
    for (int a = 0; a < d; a++) {
      long double ka = (long double)A[(size_t)i * d + a] * (sig ? sig[a] : 1);
      for (int b = 0; b < d; b++)
        G[(size_t)a * d + b] += ka * ((long double)A[(size_t)i * d + b] * (sig ? sig[b] : 1));
      for (int j = 0; j < n; j++)
        h[(size_t)a * n + j] += ka * Y[(size_t)i * n + j];
    }
  for (int a = 0; a < d; a++)
    G[(size_t)a * d + a] += (long double)lam * lam;
  for (int c = 0; c < d; c++) {
    int p = c;
    for (int r = c + 1; r < d; r++)
      if (fabsl(G[(size_t)r * d + c]) > fabsl(G[(size_t)p * d + c]))
        p = r;
    if (p != c) {
      for (int k = 0; k < d; k++) {
        long double t = G[(size_t)c * d + k];
        G[(size_t)c * d + k] = G[(size_t)p * d + k], G[(size_t)p * d + k] = t;
      }
      for (int j = 0; j < n; j++) {
        long double t = h[(size_t)c * n + j];
        h[(size_t)c * n + j] = h[(size_t)p * n + j], h[(size_t)p * n + j] = t;
      }
    }
    for (int r = c + 1; r < d; r++) {
      long double f = G[(size_t)r * d + c] / G[(size_t)c * d + c];
      for (int k = c; k < d; k++)
        G[(size_t)r * d + k] -= f * G[(size_t)c * d + k];
      for (int j = 0; j < n; j++)
        h[(size_t)r * n + j] -= f * h[(size_t)c * n + j];
    }
  }
  for (int c = d - 1; c >= 0; c--)
    for (int j = 0; j < n; j++) {
      long double s = h[(size_t)c * n + j];
      for (int k = c + 1; k < d; k++)
        s -= G[(size_t)c * d + k] * h[(size_t)k * n + j];
      h[(size_t)c * n + j] = s / G[(size_t)c * d + c];
    }
  for (int a = 0; a < d; a++)
    for (int j = 0; j < n; j++)
      V[(size_t)a * n + j] = (double)(h[(size_t)a * n + j] * (sig ? sig[a] : 1));
  free(G), free(h);
}

/* Positive "multiplexed" rows: each row the sum of a random half of L rows of
 * a random basis Ub (L x d, entries in (0,1) plus a sign-mixed part). */
static void tr_rows(int m, int d, float *A)
{
  for (int i = 0; i < m; i++)
    for (int k = 0; k < d; k++)
      A[(size_t)i * d + k] = (float)(k == 0 ? 5 + tr_u() : tr_n());
}

/* V_true (d x n) with a dominant positive first row so that A V > 0. */
static void tr_coef(int d, int n, float *V)
{
  for (int k = 0; k < d; k++)
    for (int j = 0; j < n; j++)
      V[(size_t)k * n + j] = (float)(k == 0 ? 10 * (1 + tr_u()) : 0.2 * tr_n() / (1 + k));
}

static void tr_matmul(const float *A, int m, int d, const float *V, int n, float *Y)
{
  for (int i = 0; i < m; i++)
    for (int j = 0; j < n; j++) {
      double s = 0;
      for (int k = 0; k < d; k++)
        s += (double)A[(size_t)i * d + k] * V[(size_t)k * n + j];
      Y[(size_t)i * n + j] = (float)s;
    }
}

/* ||X - R||_F / ||R||_F */
static double tr_relerr_f(const float *X, const double *R, size_t n)
{
  double a = 0, b = 0;
  for (size_t k = 0; k < n; k++) {
    a += ((double)X[k] - R[k]) * ((double)X[k] - R[k]);
    b += R[k] * R[k];
  }
  return sqrt(a / (b > 0 ? b : 1));
}
static double tr_relerr_ff(const float *X, const float *R, size_t n)
{
  double a = 0, b = 0;
  for (size_t k = 0; k < n; k++) {
    a += ((double)X[k] - R[k]) * ((double)X[k] - R[k]);
    b += (double)R[k] * R[k];
  }
  return sqrt(a / (b > 0 ? b : 1));
}
#endif
