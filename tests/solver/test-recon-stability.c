/* test-recon-stability.c — degenerate inputs to btf_recon_solve and the online
 * accumulator give a finite documented result or a clear error:
 *  - kappa(A Sigma) >= 1e12: finite, rank reported, residual of a consistent
 *    system small (minimum-norm limit);
 *  - fewer rows than d (n_s * 11 < d): lambda 0 interpolates (A V = Y) with
 *    the smallest ||Sigma^-1 V||, GCV finite;
 *  - lambda -> 0: solutions converge to the lambda = 0 one;
 *  - duplicated samples: same answer as without the duplicates (consistent);
 *  - all-dark frames: V = 0 exactly; all-saturated (fully masked) frames add
 *    nothing; a fully masked column gives V = 0 and is counted;
 *  - NaN: in A -> BTF_ENUMERIC; in Y -> BTF_ENUMERIC, or masked on request;
 *  - float32 inputs vs a long-double reference (float64 internals).
 */
#include "check.h"
#include "solver/solver.h"
#include "test-recon-data.h"

#include <cblas.h>
#include <stdio.h>

static btf_recon_opts_t plain(double lam)
{
  btf_recon_opts_t o;
  btf_recon_opts_default(&o);
  o.weighting = BTF_RECON_PLAIN;
  o.lambda = lam;
  return o;
}

static int finite_all(const float *x, size_t n)
{
  for (size_t k = 0; k < n; k++)
    if (!isfinite(x[k]))
      return 0;
  return 1;
}

/* A = P diag(s) Q^T with s from 1 to 1e-13 (m x d, m >= d) */
static void stiff(int m, int d, float *A)
{
  double *X = malloc(sizeof(double) * m * d), *tau = malloc(sizeof(double) * d);
  double *Qd = malloc(sizeof(double) * d * d), *tau2 = malloc(sizeof(double) * d);
  for (int k = 0; k < m * d; k++)
    X[k] = tr_n();
  LAPACKE_dgeqrf(LAPACK_ROW_MAJOR, m, d, X, d, tau);
  LAPACKE_dorgqr(LAPACK_ROW_MAJOR, m, d, d, X, d, tau);
  for (int k = 0; k < d * d; k++)
    Qd[k] = tr_n();
  LAPACKE_dgeqrf(LAPACK_ROW_MAJOR, d, d, Qd, d, tau2);
  LAPACKE_dorgqr(LAPACK_ROW_MAJOR, d, d, d, Qd, d, tau2);
  for (int i = 0; i < m; i++)
    for (int b = 0; b < d; b++) {
      double s = 0;
      for (int k = 0; k < d; k++)
        s += X[(size_t)i * d + k] * pow(10.0, -13.0 * k / (d - 1)) * Qd[(size_t)b * d + k];
      A[(size_t)i * d + b] = (float)s;
    }
  free(X), free(tau), free(Qd), free(tau2);
}

static void test_stiff(void)
{
  const int d = 12, m = 30, n = 5;
  float *A = malloc(sizeof(float) * m * d), *Vt = malloc(sizeof(float) * d * n);
  float *Y = malloc(sizeof(float) * m * n), *V = malloc(sizeof(float) * d * n);
  float *R = malloc(sizeof(float) * m * n);
  tr_seed(11);
  stiff(m, d, A);
  for (int k = 0; k < d * n; k++)
    Vt[k] = (float)tr_n();
  tr_matmul(A, m, d, Vt, n, Y);
  btf_recon_opts_t o = plain(0);
  btf_recon_info_t inf;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, &inf, NULL) == 0);
  fprintf(stderr, "stiff: rank %d kappa %g s_min %g\n", inf.rank, inf.kappa, inf.s_min);
  CHECK(finite_all(V, (size_t)d * n));
  CHECK(inf.kappa >= 1e6 || inf.rank < d); /* float32 rounding of A lifts s_min */
  tr_matmul(A, m, d, V, n, R);
  CHECK_MSG(tr_relerr_ff(R, Y, (size_t)m * n) < 1e-5, "stiff residual %g",
            tr_relerr_ff(R, Y, (size_t)m * n));
  /* kappa >= 1e12 through Sigma: well-conditioned A, sigma spanning 1e-13 */
  float sig[12];
  tr_rows(m, d, A);
  for (int k = 0; k < d; k++)
    sig[k] = (float)pow(10.0, -13.0 * k / (d - 1));
  tr_matmul(A, m, d, Vt, n, Y);
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &o, V, &inf, NULL) == 0);
  CHECK_MSG(inf.kappa >= 1e12, "kappa %g", inf.kappa);
  CHECK(finite_all(V, (size_t)d * n));
  /* default rcond 1e-12 drops the direction below it (documented), so the
   * residual is that component's; with rcond 1e-15 the float64 SVD keeps it
   * and the consistent system is solved */
  fprintf(stderr, "sigma-stiff: rank %d of %d at rcond 1e-12\n", inf.rank, d);
  CHECK(inf.rank < d);
  o.rcond = 1e-15;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &o, V, &inf, NULL) == 0);
  CHECK(inf.rank == d && inf.kappa >= 1e12);
  tr_matmul(A, m, d, V, n, R);
  CHECK_MSG(tr_relerr_ff(R, Y, (size_t)m * n) < 1e-5, "sigma-stiff residual %g",
            tr_relerr_ff(R, Y, (size_t)m * n));
  o.rcond = 0;
  o.weighting = BTF_RECON_RELATIVE;
  for (int k = 0; k < m * n; k++)
    Y[k] = (float)(1 + tr_u());
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &o, V, &inf, NULL) == 0);
  CHECK(finite_all(V, (size_t)d * n));
  /* online with lambda 0 on the same stiff system */
  btf_online_t *s;
  CHECK(btf_online_create(d, n, sig, 0, NULL, &s, NULL) == 0);
  CHECK(btf_online_add_frame(s, A, m, Y, NULL, NULL) == 0);
  CHECK(btf_online_final(s, V, &inf, NULL) == 0);
  CHECK(finite_all(V, (size_t)d * n));
  btf_online_free(s);
  free(A), free(Vt), free(Y), free(V), free(R);
}

static void test_underdetermined(void)
{
  const int d = 32, m = 11, n = 6; /* one sample of 11 cameras, d = 32 */
  float *A = malloc(sizeof(float) * m * d), *Vt = malloc(sizeof(float) * d * n);
  float *Y = malloc(sizeof(float) * m * n), *V = malloc(sizeof(float) * d * n);
  float *V2 = malloc(sizeof(float) * d * n), *R = malloc(sizeof(float) * m * n);
  float sig[32];
  tr_seed(12);
  tr_rows(m, d, A);
  tr_coef(d, n, Vt);
  tr_matmul(A, m, d, Vt, n, Y);
  for (int k = 0; k < d; k++)
    sig[k] = 1.0f / (1 + k);
  btf_recon_opts_t o = plain(0);
  btf_recon_info_t inf;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &o, V, &inf, NULL) == 0);
  CHECK(inf.rank == m && isinf(inf.kappa));
  tr_matmul(A, m, d, V, n, R);
  CHECK_MSG(tr_relerr_ff(R, Y, (size_t)m * n) < 1e-5, "interpolation residual %g",
            tr_relerr_ff(R, Y, (size_t)m * n));
  /* minimum norm: ||Sigma^-1 V|| <= ||Sigma^-1 Vt|| (Vt also interpolates) */
  double nv = 0, nt = 0;
  for (int k = 0; k < d; k++)
    for (int j = 0; j < n; j++) {
      nv += pow(V[k * n + j] / sig[k], 2);
      nt += pow(Vt[k * n + j] / sig[k], 2);
    }
  CHECK(nv <= nt * (1 + 1e-6));
  /* lambda -> 0 converges to the lambda = 0 solution */
  double prev = INFINITY;
  const double lams[] = {1e-1, 1e-3, 1e-5, 1e-7};
  for (int t = 0; t < 4; t++) {
    btf_recon_opts_t ol = plain(lams[t]);
    CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &ol, V2, NULL, NULL) == 0);
    double e = tr_relerr_ff(V2, V, (size_t)d * n);
    CHECK_MSG(e < prev || e < 1e-6, "lambda %g: distance %g not below %g", lams[t], e, prev);
    prev = e;
  }
  CHECK(prev < 1e-4);
  /* GCV with m < d: finite */
  btf_recon_opts_t og = plain(-1);
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &og, V2, &inf, NULL) == 0);
  CHECK(finite_all(V2, (size_t)d * n) && inf.lambda > 0);
  /* relative mode, lambda 0, m < d: finite (QR/eigen fallback) */
  btf_recon_opts_t orl;
  btf_recon_opts_default(&orl);
  orl.lambda = 0;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &orl, V2, &inf, NULL) == 0);
  CHECK(finite_all(V2, (size_t)d * n));
  CHECK(inf.n_fallback == n);
  tr_matmul(A, m, d, V2, n, R);
  CHECK(tr_relerr_ff(R, Y, (size_t)m * n) < 1e-4);
  free(A), free(Vt), free(Y), free(V), free(V2), free(R);
}

static void test_duplicates_dark_masked(void)
{
  const int d = 8, n = 6, m = 20;
  float *A = malloc(sizeof(float) * 2 * m * d), *Vt = malloc(sizeof(float) * d * n);
  float *Y = malloc(sizeof(float) * 2 * m * n), *V = malloc(sizeof(float) * d * n);
  float *V2 = malloc(sizeof(float) * d * n);
  uint8_t *M = malloc((size_t)2 * m * n);
  tr_seed(13);
  tr_rows(m, d, A);
  tr_coef(d, n, Vt);
  tr_matmul(A, m, d, Vt, n, Y);
  memcpy(A + m * d, A, sizeof(float) * m * d); /* every sample twice */
  memcpy(Y + m * n, Y, sizeof(float) * m * n);
  for (int mode = 0; mode < 2; mode++) {
    btf_recon_opts_t o;
    btf_recon_opts_default(&o);
    o.weighting = mode;
    o.lambda = 0;
    CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, NULL) == 0);
    CHECK(btf_recon_solve(A, 2 * m, d, Y, n, NULL, NULL, &o, V2, NULL, NULL) == 0);
    CHECK_MSG(tr_relerr_ff(V2, V, (size_t)d * n) < 1e-5, "duplicates mode %d", mode);
    /* fully masked second copy = no second copy */
    memset(M, 1, (size_t)2 * m * n);
    memset(M + m * n, 0, (size_t)m * n);
    for (int k = m * n; k < 2 * m * n; k++)
      Y[k] = 1e30f; /* saturated garbage under the mask must not matter */
    btf_recon_info_t inf;
    CHECK(btf_recon_solve(A, 2 * m, d, Y, n, M, NULL, &o, V2, &inf, NULL) == 0);
    CHECK(inf.n_masked == (size_t)m * n);
    CHECK_MSG(tr_relerr_ff(V2, V, (size_t)d * n) < 1e-5, "masked copy mode %d: %g", mode,
              tr_relerr_ff(V2, V, (size_t)d * n));
    memcpy(Y + m * n, Y, sizeof(float) * m * n);
  }
  /* a column masked in every row: V = 0 there, counted */
  memset(M, 1, (size_t)m * n);
  for (int i = 0; i < m; i++)
    M[i * n + 2] = 0;
  btf_recon_opts_t o = plain(1e-3);
  btf_recon_info_t inf;
  CHECK(btf_recon_solve(A, m, d, Y, n, M, NULL, &o, V, &inf, NULL) == 0);
  CHECK(inf.n_empty_cols == 1);
  int zero = 1;
  for (int k = 0; k < d; k++)
    zero &= V[k * n + 2] == 0.0f;
  CHECK(zero);
  /* all-dark data: V = 0 exactly in both modes */
  memset(Y, 0, sizeof(float) * m * n);
  for (int mode = 0; mode < 2; mode++) {
    btf_recon_opts_t od;
    btf_recon_opts_default(&od);
    od.weighting = mode;
    CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &od, V, NULL, NULL) == 0);
    int z = 1;
    for (int k = 0; k < d * n; k++)
      z &= V[k] == 0.0f;
    CHECK_MSG(z, "all-dark mode %d not zero", mode);
  }
  /* online: a dark frame is folded (it is data: zero light), a fully
   * saturated (masked) frame adds nothing */
  tr_matmul(A, m, d, Vt, n, Y);
  btf_online_t *s1, *s2;
  CHECK(btf_online_create(d, n, NULL, 1e-3, NULL, &s1, NULL) == 0);
  CHECK(btf_online_create(d, n, NULL, 1e-3, NULL, &s2, NULL) == 0);
  btf_online_add_frame(s1, A, m, Y, NULL, NULL);
  btf_online_add_frame(s2, A, m, Y, NULL, NULL);
  memset(M, 0, (size_t)m * n);
  CHECK(btf_online_add_frame(s2, A, 4, Y, M, NULL) == 0);
  long rows, frames, empty;
  btf_online_counts(s2, &rows, &frames, &empty);
  CHECK(rows == m && frames == 1 && empty == 1);
  CHECK(btf_online_final(s1, V, NULL, NULL) == 0);
  CHECK(btf_online_final(s2, V2, NULL, NULL) == 0);
  CHECK(memcmp(V, V2, sizeof(float) * d * n) == 0);
  float dark[4 * 6] = {0};
  CHECK(btf_online_add_frame(s2, A, 4, dark, NULL, NULL) == 0);
  CHECK(btf_online_final(s2, V2, NULL, NULL) == 0);
  CHECK(finite_all(V2, (size_t)d * n));
  btf_online_free(s1), btf_online_free(s2);
  free(A), free(Vt), free(Y), free(V), free(V2), free(M);
}

static void test_nan(void)
{
  const int d = 8, n = 6, m = 24;
  float *A = malloc(sizeof(float) * m * d), *Vt = malloc(sizeof(float) * d * n);
  float *Y = malloc(sizeof(float) * m * n), *V = malloc(sizeof(float) * d * n);
  float *V2 = malloc(sizeof(float) * d * n);
  uint8_t *M = malloc((size_t)m * n);
  tr_seed(14);
  tr_rows(m, d, A);
  tr_coef(d, n, Vt);
  tr_matmul(A, m, d, Vt, n, Y);
  btf_recon_opts_t o = plain(1e-3);
  btf_error_t err;
  Y[5 * n + 1] = NAN;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, &err) == BTF_ENUMERIC);
  CHECK(strstr(err.msg, "mask_nonfinite") != NULL);
  o.mask_nonfinite = 1;
  btf_recon_info_t inf;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, &inf, &err) == 0);
  CHECK(inf.n_masked == 1 && finite_all(V, (size_t)d * n));
  memset(M, 1, (size_t)m * n);
  M[5 * n + 1] = 0;
  Y[5 * n + 1] = 0;
  o.mask_nonfinite = 0;
  CHECK(btf_recon_solve(A, m, d, Y, n, M, NULL, &o, V2, NULL, NULL) == 0);
  CHECK(memcmp(V, V2, sizeof(float) * d * n) == 0);
  A[3 * d + 2] = NAN;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, &err) == BTF_ENUMERIC);
  /* online: NaN operator row refused, NaN pixel masked */
  btf_online_t *s;
  CHECK(btf_online_create(d, n, NULL, 1e-3, NULL, &s, NULL) == 0);
  CHECK(btf_online_add_frame(s, A, m, Y, NULL, &err) == BTF_ENUMERIC);
  A[3 * d + 2] = 1;
  Y[7] = NAN;
  CHECK(btf_online_add_frame(s, A, m, Y, NULL, &err) == 0);
  CHECK(btf_online_final(s, V, &inf, NULL) == 0);
  CHECK(inf.n_masked == 1 && finite_all(V, (size_t)d * n));
  CHECK(btf_online_final(s, V, &inf, NULL) == 0);
  btf_online_free(s);
  /* bad arguments */
  CHECK(btf_recon_solve(A, 0, d, Y, n, NULL, NULL, &o, V, NULL, NULL) == BTF_EINVAL);
  float bad_sig[8] = {1, 1, 1, 0, 1, 1, 1, 1};
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, bad_sig, &o, V, NULL, NULL) == BTF_ENUMERIC);
  CHECK(btf_online_create(d, n, NULL, -1, NULL, &s, NULL) == BTF_EINVAL);
  free(A), free(Vt), free(Y), free(V), free(V2), free(M);
}

static void test_precision(void)
{
  const int d = 20, m = 60, n = 8;
  float *A = malloc(sizeof(float) * m * d), *Y = malloc(sizeof(float) * m * n);
  float *V = malloc(sizeof(float) * d * n);
  double *R = malloc(sizeof(double) * d * n);
  float sig[20];
  tr_seed(15);
  tr_rows(m, d, A);
  for (int k = 0; k < m * n; k++)
    Y[k] = (float)exp(8 * tr_u()); /* HDR: three decades */
  for (int k = 0; k < d; k++)
    sig[k] = (float)pow(10.0, -4.0 * k / (d - 1));
  btf_recon_opts_t o = plain(1e-4);
  btf_recon_info_t inf;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &o, V, &inf, NULL) == 0);
  tr_ref_solve(A, m, d, Y, n, sig, 1e-4, R);
  double e = tr_relerr_f(V, R, (size_t)d * n);
  fprintf(stderr, "float32 in/out vs long double: %g at kappa %g\n", e, inf.kappa);
  CHECK_MSG(e < 1e-5, "float32 vs float64 reference %g", e);
  free(A), free(Y), free(V), free(R);
}

/* The product's options (relative weights + non-negativity passes over a
 * basis of L rows) on the degenerate inputs above: all-dark data gives V = 0
 * exactly; every entry masked gives V = 0 and every column counted empty;
 * NaN pixels are refused by default and masked on request; m < d and a
 * sigma spanning 1e-13 stay finite; duplicated samples (lambda 0) change
 * nothing. */
static void test_product_degenerate(void)
{
  const int L = 120, d = 8, n = 6, m = 20;
  float *U = malloc(sizeof(float) * L * d), *Vt = malloc(sizeof(float) * d * n);
  float *A = malloc(sizeof(float) * 2 * m * d), *Y = malloc(sizeof(float) * 2 * m * n);
  float *V = malloc(sizeof(float) * d * n), *V2 = malloc(sizeof(float) * d * n);
  uint8_t *M = malloc((size_t)2 * m * n);
  tr_seed(31);
  tr_rows(L, d, U);
  tr_coef(d, n, Vt);
  for (int i = 0; i < m; i++)
    memcpy(A + (size_t)i * d, U + (size_t)(i * 5) * d, sizeof(float) * d);
  btf_recon_opts_t o;
  btf_recon_opts_product(&o, U, L, d, 1);
  btf_recon_info_t inf;
  btf_error_t err;
  /* all dark */
  memset(Y, 0, sizeof(float) * m * n);
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, &inf, &err) == 0);
  int z = 1;
  for (int k = 0; k < d * n; k++)
    z &= V[k] == 0.0f;
  CHECK_MSG(z, "product: all-dark V not zero");
  /* everything masked (saturated frames) */
  tr_matmul(A, m, d, Vt, n, Y);
  memset(M, 0, (size_t)m * n);
  CHECK(btf_recon_solve(A, m, d, Y, n, M, NULL, &o, V, &inf, &err) == 0);
  CHECK(inf.n_empty_cols == n && inf.n_masked == (size_t)m * n);
  z = 1;
  for (int k = 0; k < d * n; k++)
    z &= V[k] == 0.0f;
  CHECK(z);
  /* NaN pixel */
  Y[3 * n + 2] = NAN;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, &err) == BTF_ENUMERIC);
  o.mask_nonfinite = 1;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, &inf, &err) == 0);
  CHECK(inf.n_masked == 1 && finite_all(V, (size_t)d * n));
  o.mask_nonfinite = 0;
  tr_matmul(A, m, d, Vt, n, Y);
  /* m < d: one sample of 5 rows */
  CHECK(btf_recon_solve(A, 5, d, Y, n, NULL, NULL, &o, V, &inf, &err) == 0);
  CHECK(finite_all(V, (size_t)d * n) && inf.rank == 5);
  /* sigma spanning 1e-13 (kappa of A Sigma >= 1e12) */
  float sig[8];
  for (int k = 0; k < d; k++)
    sig[k] = (float)pow(10.0, -13.0 * k / (d - 1));
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &o, V, &inf, &err) == 0);
  CHECK(finite_all(V, (size_t)d * n));
  CHECK(inf.kappa >= 1e12 || inf.rank < d);
  /* a corrupt basis for the non-negativity passes is refused, naming it */
  float keep = U[7 * d + 3];
  U[7 * d + 3] = NAN;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, &err) == BTF_ENUMERIC);
  CHECK(strstr(err.msg, "nonneg_U row 7") != NULL);
  U[7 * d + 3] = keep;
  /* duplicated samples, lambda 0 */
  memcpy(A + m * d, A, sizeof(float) * m * d);
  memcpy(Y + m * n, Y, sizeof(float) * m * n);
  o.lambda = 0;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, &err) == 0);
  CHECK(btf_recon_solve(A, 2 * m, d, Y, n, NULL, NULL, &o, V2, NULL, &err) == 0);
  CHECK_MSG(tr_relerr_ff(V2, V, (size_t)d * n) < 1e-5, "product duplicates %g",
            tr_relerr_ff(V2, V, (size_t)d * n));
  free(U), free(Vt), free(A), free(Y), free(V), free(V2), free(M);
}

int main(void)
{
  test_stiff();
  test_underdetermined();
  test_duplicates_dark_masked();
  test_nan();
  test_precision();
  test_product_degenerate();
  return check_result("recon-stability");
}
