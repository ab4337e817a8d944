/* test-recon-properties.c — reconstruction (recon.c) and online accumulator
 * (online.c) against known answers and independent computations:
 *  - an in-span BTF is recovered exactly (1e-5 relative), plain and relative;
 *  - batch PLAIN equals a long-double normal-equations solve (independent);
 *  - the error against the truth falls as n_s grows, on average over seeds;
 *  - online (Gram path) == batch (SVD path), with and without masks;
 *  - the online prediction: residual 1 before any preview (V = 0), ~0 on an
 *    in-span frame after one;
 *  - the camera's noise floor (row_noise): readings over three decades with
 *    additive noise; with the floor no reading is taken for a flaw and the
 *    coefficients come closer to the truth than at eps.
 */
#include "check.h"
#include "solver/solver.h"
#include "test-recon-data.h"

#include <stdio.h>

static void test_exact_in_span(void)
{
  const int d = 16, n = 24, m = 3 * d;
  float *A = malloc(sizeof(float) * m * d), *Vt = malloc(sizeof(float) * d * n);
  float *Y = malloc(sizeof(float) * m * n), *V = malloc(sizeof(float) * d * n);
  float sig[16];
  tr_seed(1);
  tr_rows(m, d, A);
  tr_coef(d, n, Vt);
  tr_matmul(A, m, d, Vt, n, Y);
  for (int k = 0; k < d; k++)
    sig[k] = 1.0f / (1 + k);
  for (int mode = 0; mode < 2; mode++) {
    btf_recon_opts_t o;
    btf_recon_opts_default(&o);
    o.weighting = mode ? BTF_RECON_RELATIVE : BTF_RECON_PLAIN;
    o.lambda = 0;
    btf_recon_info_t inf;
    btf_error_t err;
    CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &o, V, &inf, &err) == 0);
    double e = tr_relerr_ff(V, Vt, (size_t)d * n);
    CHECK_MSG(e < 1e-5, "mode %d: in-span relative error %g", mode, e);
    CHECK(inf.rank == d);
    CHECK(isfinite(inf.kappa));
  }
  free(A), free(Vt), free(Y), free(V);
}

/* Non-negativity passes: an in-span non-negative BTF stays exact (no row is
 * active), and on out-of-span data the number of negative predicted entries
 * over all L rows does not grow. */
static void test_nonneg(void)
{
  const int L = 300, d = 10, n = 12, m = 40;
  float *U = malloc(sizeof(float) * L * d), *Vt = malloc(sizeof(float) * d * n);
  float *B = malloc(sizeof(float) * L * n), *V = malloc(sizeof(float) * d * n);
  float *Bh = malloc(sizeof(float) * L * n);
  float *A = malloc(sizeof(float) * m * d), *Y = malloc(sizeof(float) * m * n);
  tr_seed(21);
  tr_rows(L, d, U);
  tr_coef(d, n, Vt);
  tr_matmul(U, L, d, Vt, n, B);
  int neg_truth = 0;
  for (int k = 0; k < L * n; k++)
    neg_truth += B[k] < 0;
  CHECK(neg_truth == 0);
  for (int i = 0; i < m; i++) {
    memcpy(A + (size_t)i * d, U + (size_t)(i * 7) * d, sizeof(float) * d);
    memcpy(Y + (size_t)i * n, B + (size_t)(i * 7) * n, sizeof(float) * n);
  }
  btf_recon_opts_t o;
  btf_recon_opts_default(&o);
  o.lambda = 0;
  o.nonneg_U = U;
  o.nonneg_n_lv = L;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, NULL) == 0);
  CHECK_MSG(tr_relerr_ff(V, Vt, (size_t)d * n) < 1e-5, "nonneg in-span %g",
            tr_relerr_ff(V, Vt, (size_t)d * n));
  /* out of span: multiplicative noise and dark rows; compare negatives */
  for (int k = 0; k < L * n; k++)
    B[k] = (float)(B[k] * exp(0.5 * tr_n()) - 8);
  for (int i = 0; i < m; i++)
    memcpy(Y + (size_t)i * n, B + (size_t)(i * 7) * n, sizeof(float) * n);
  int neg[2];
  for (int t = 0; t < 2; t++) {
    o.nonneg_U = t ? U : NULL;
    o.lambda = 1e-2;
    CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, NULL) == 0);
    tr_matmul(U, L, d, V, n, Bh);
    neg[t] = 0;
    for (int k = 0; k < L * n; k++)
      neg[t] += Bh[k] < 0;
  }
  fprintf(stderr, "negative entries: %d without, %d with non-negativity\n", neg[0], neg[1]);
  CHECK(neg[1] <= neg[0]);
  CHECK(neg[0] > 0); /* the case exercises the constraint */
  free(U), free(Vt), free(B), free(V), free(Bh), free(A), free(Y);
}

/* Held-out-sample lambda (RELATIVE, lambda < 0): noise-free in-span data
 * pick the smallest grid value (no bias wanted); heavy noise with few rows
 * picks a larger one. */
static void test_cv_lambda(void)
{
  const int d = 12, n = 16, m = 48;
  float *A = malloc(sizeof(float) * m * d), *Vt = malloc(sizeof(float) * d * n);
  float *Y = malloc(sizeof(float) * m * n), *V = malloc(sizeof(float) * d * n);
  float sig[12];
  tr_seed(31);
  tr_rows(m, d, A);
  tr_coef(d, n, Vt);
  tr_matmul(A, m, d, Vt, n, Y);
  for (int k = 0; k < d; k++)
    sig[k] = (float)(10.0 / (1 + k * k));
  btf_recon_opts_t o;
  btf_recon_opts_default(&o);
  o.rows_per_sample = 3;
  btf_recon_info_t inf;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &o, V, &inf, NULL) == 0);
  CHECK_MSG(inf.lambda == 1e-3, "noise-free cv lambda %g", inf.lambda);
  double l0 = inf.lambda;
  for (int k = 0; k < m * n; k++)
    Y[k] *= (float)exp(0.7 * tr_n());
  CHECK(btf_recon_solve(A, 24, d, Y, n, NULL, sig, &o, V, &inf, NULL) == 0); /* 8 groups */
  fprintf(stderr, "cv lambda: noise-free %g, noisy %g\n", l0, inf.lambda);
  CHECK(inf.lambda > l0);
  free(A), free(Vt), free(Y), free(V);
}

static void test_against_reference(void)
{
  const int d = 12, n = 10, m = 40;
  float *A = malloc(sizeof(float) * m * d), *Y = malloc(sizeof(float) * m * n);
  float *V = malloc(sizeof(float) * d * n);
  double *R = malloc(sizeof(double) * d * n);
  float sig[12];
  tr_seed(2);
  tr_rows(m, d, A);
  for (int k = 0; k < m * n; k++)
    Y[k] = (float)(1 + tr_u()); /* not in the span */
  for (int k = 0; k < d; k++)
    sig[k] = (float)pow(0.5, k);
  const double lams[] = {1e-3, 1e-1, 1.0};
  for (int t = 0; t < 3; t++) {
    btf_recon_opts_t o;
    btf_recon_opts_default(&o);
    o.weighting = BTF_RECON_PLAIN;
    o.lambda = lams[t];
    btf_error_t err;
    CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &o, V, NULL, &err) == 0);
    tr_ref_solve(A, m, d, Y, n, sig, lams[t], R);
    double e = tr_relerr_f(V, R, (size_t)d * n);
    CHECK_MSG(e < 1e-5, "lambda %g: batch vs long-double reference %g", lams[t], e);
  }
  /* GCV picks a lambda on its grid and the result is finite */
  btf_recon_opts_t o;
  btf_recon_opts_default(&o);
  o.weighting = BTF_RECON_PLAIN;
  o.lambda = -1;
  btf_recon_info_t inf;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, sig, &o, V, &inf, NULL) == 0);
  CHECK(inf.lambda > 0 && isfinite(inf.gcv));
  free(A), free(Y), free(V), free(R);
}

/* Truth B = U Vt + E over L rows; samples pick rows (n_s), the error over all
 * L rows must fall with n_s on average over seeds. */
static void test_error_falls(void)
{
  const int L = 400, d = 10, n = 16;
  const int ns[3] = {15, 40, 160};
  double err_avg[3] = {0};
  for (int seed = 0; seed < 8; seed++) {
    tr_seed(100 + seed);
    float *U = malloc(sizeof(float) * L * d), *Vt = malloc(sizeof(float) * d * n);
    float *B = malloc(sizeof(float) * L * n), *V = malloc(sizeof(float) * d * n);
    float *Bh = malloc(sizeof(float) * L * n);
    tr_rows(L, d, U);
    tr_coef(d, n, Vt);
    tr_matmul(U, L, d, Vt, n, B);
    for (int k = 0; k < L * n; k++)
      B[k] *= (float)(1 + 0.05 * tr_n());
    for (int q = 0; q < 3; q++) {
      int m = ns[q];
      float *A = malloc(sizeof(float) * m * d), *Y = malloc(sizeof(float) * m * n);
      for (int i = 0; i < m; i++) {
        int r = (int)(tr_u() * L);
        memcpy(A + (size_t)i * d, U + (size_t)r * d, sizeof(float) * d);
        memcpy(Y + (size_t)i * n, B + (size_t)r * n, sizeof(float) * n);
      }
      btf_recon_opts_t o;
      btf_recon_opts_default(&o);
      o.lambda = 1e-3;
      CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, NULL) == 0);
      tr_matmul(U, L, d, V, n, Bh);
      err_avg[q] += tr_relerr_ff(Bh, B, (size_t)L * n) / 8;
      free(A), free(Y);
    }
    free(U), free(Vt), free(B), free(V), free(Bh);
  }
  fprintf(stderr, "error vs n_s: %d %.4f, %d %.4f, %d %.4f\n", ns[0], err_avg[0], ns[1],
          err_avg[1], ns[2], err_avg[2]);
  CHECK(err_avg[1] < err_avg[0]);
  CHECK(err_avg[2] < err_avg[1]);
}

static void test_online_equals_batch(void)
{
  const int d = 16, n = 20, rows = 3, frames = 12, m = rows * frames;
  float *A = malloc(sizeof(float) * m * d), *Y = malloc(sizeof(float) * m * n);
  float *Vb = malloc(sizeof(float) * d * n), *Vo = malloc(sizeof(float) * d * n);
  uint8_t *M = malloc((size_t)m * n);
  float sig[16];
  tr_seed(7);
  tr_rows(m, d, A);
  for (int k = 0; k < m * n; k++)
    Y[k] = (float)(1 + 3 * tr_u());
  for (int k = 0; k < d; k++)
    sig[k] = 1.0f / (1 + k);
  for (int masked = 0; masked < 2; masked++) {
    for (int k = 0; k < m * n; k++)
      M[k] = masked ? (tr_u() > 0.05) : 1;
    for (int mode = 0; mode < 2; mode++) {
      const double lam = 1e-2;
      btf_online_opts_t oo;
      btf_online_opts_default(&oo);
      oo.keep_frames = mode;
      oo.recon.weighting = mode ? BTF_RECON_RELATIVE : BTF_RECON_PLAIN;
      btf_online_t *s;
      btf_error_t err;
      CHECK(btf_online_create(d, n, sig, lam, &oo, &s, &err) == 0);
      for (int f = 0; f < frames; f++)
        CHECK(btf_online_add_frame(s, A + (size_t)f * rows * d, rows, Y + (size_t)f * rows * n,
                                   M + (size_t)f * rows * n, &err) == 0);
      btf_recon_info_t inf;
      CHECK(btf_online_final(s, Vo, &inf, &err) == 0);
      btf_recon_opts_t o = oo.recon;
      o.lambda = lam;
      CHECK(btf_recon_solve(A, m, d, Y, n, M, sig, &o, Vb, NULL, &err) == 0);
      double e = tr_relerr_ff(Vo, Vb, (size_t)d * n);
      CHECK_MSG(e < 1e-5, "masked %d mode %d: online vs batch %g", masked, mode, e);
      btf_online_free(s);
    }
  }
  free(A), free(Y), free(Vb), free(Vo), free(M);
}

static void test_predict(void)
{
  const int d = 8, n = 12, rows = 4, frames = 6;
  float *A = malloc(sizeof(float) * (frames + 1) * rows * d);
  float *Vt = malloc(sizeof(float) * d * n), *Y = malloc(sizeof(float) * (frames + 1) * rows * n);
  tr_seed(9);
  tr_rows((frames + 1) * rows, d, A);
  tr_coef(d, n, Vt);
  tr_matmul(A, (frames + 1) * rows, d, Vt, n, Y);
  btf_online_t *s;
  CHECK(btf_online_create(d, n, NULL, 1e-6, NULL, &s, NULL) == 0);
  double r;
  CHECK(btf_online_predict(s, A, rows, Y, NULL, &r, NULL) == 0);
  CHECK_NEAR(r, 1.0, 1e-12); /* V = 0: every relative residual is -1 */
  for (int f = 0; f < frames; f++)
    btf_online_add_frame(s, A + (size_t)f * rows * d, rows, Y + (size_t)f * rows * n, NULL, NULL);
  CHECK(btf_online_preview(s, NULL, NULL) == 0);
  CHECK(btf_online_predict(s, A + (size_t)frames * rows * d, rows, Y + (size_t)frames * rows * n,
                           NULL, &r, NULL) == 0);
  CHECK_MSG(r < 1e-4, "in-span prediction residual %g", r);
  long nr, nf, ne;
  btf_online_counts(s, &nr, &nf, &ne);
  CHECK(nr == frames * rows && nf == frames && ne == 0);
  btf_online_free(s);
  free(A), free(Vt), free(Y);
}

/* The product options (btf_recon_opts_product): relative weights,
 * non-negativity on the given basis, lambda fixed by the code (.01
 * multiplexed, .1 single, see recon.c). On in-span non-negative data the
 * product's solve stays within the ridge's bias: an independent long-double
 * ridge solve with the same per-column scaling is not available, so the
 * bound is against the truth at 1e-2 (lambda .1 / c_j ridge on a
 * well-conditioned system of 4x more rows than unknowns). */
static void test_product(void)
{
  const int L = 300, d = 10, n = 12, m = 40;
  float *U = malloc(sizeof(float) * L * d), *Vt = malloc(sizeof(float) * d * n);
  float *B = malloc(sizeof(float) * L * n), *V = malloc(sizeof(float) * d * n);
  float *A = malloc(sizeof(float) * m * d), *Y = malloc(sizeof(float) * m * n);
  tr_seed(21);
  tr_rows(L, d, U);
  tr_coef(d, n, Vt);
  tr_matmul(U, L, d, Vt, n, B);
  for (int i = 0; i < m; i++) {
    memcpy(A + (size_t)i * d, U + (size_t)(i * 7) * d, sizeof(float) * d);
    memcpy(Y + (size_t)i * n, B + (size_t)(i * 7) * n, sizeof(float) * n);
  }
  for (int mux = 0; mux < 2; mux++) {
    btf_recon_opts_t o;
    btf_recon_opts_product(&o, U, L, d, mux);
    CHECK(o.weighting == BTF_RECON_RELATIVE && o.nonneg_U == U && o.nonneg_n_lv == L);
    CHECK_NEAR(o.lambda, mux ? 0.01 : 0.1, 0);
    CHECK_NEAR(o.nonneg_gamma, mux ? 1.0 : 3.0, 0);
    btf_error_t err;
    CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, &err) == 0);
    double e = tr_relerr_ff(V, Vt, (size_t)d * n);
    CHECK_MSG(e < 1e-2, "product (multiplexed %d) in-span error %g", mux, e);
    o.lambda = 0; /* without the ridge: exact */
    CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V, NULL, &err) == 0);
    e = tr_relerr_ff(V, Vt, (size_t)d * n);
    CHECK_MSG(e < 1e-5, "product lambda 0 in-span error %g", e);
  }
  btf_recon_opts_t o;
  btf_recon_opts_product(&o, NULL, L, d, 1); /* no basis: no non-negativity */
  CHECK(o.nonneg_U == NULL && o.nonneg_n_lv == 0);
  free(U), free(Vt), free(B), free(V), free(A), free(Y);
}

static void test_row_noise(void)
{
  const int d = 8, n = 40, m = 60;
  float *A = malloc(sizeof(float) * m * d), *Vt = malloc(sizeof(float) * d * n);
  float *Y = malloc(sizeof(float) * m * n), *V0 = malloc(sizeof(float) * d * n);
  float *V1 = malloc(sizeof(float) * d * n), *nz = malloc(sizeof(float) * m);
  float *srt = malloc(sizeof(float) * m * n);
  tr_seed(33);
  for (int i = 0; i < m; i++) {
    const double row = pow(10, -3 * tr_u()); /* rows over three decades */
    for (int k = 0; k < d; k++) A[i * d + k] = (float)(row * (0.05 + tr_u()));
  }
  for (int k = 0; k < d * n; k++) Vt[k] = (float)(0.2 + tr_u());
  tr_matmul(A, m, d, Vt, n, Y);
  memcpy(srt, Y, sizeof(float) * m * n);
  const double med = btf_median_f(srt, (size_t)m * n), sd = 0.02 * med;
  int dark = 0;
  for (int k = 0; k < m * n; k++) {
    dark += Y[k] < 3 * sd;
    Y[k] += (float)(sd * tr_n());
  }
  for (int i = 0; i < m; i++) nz[i] = (float)sd;
  btf_recon_opts_t o;
  btf_recon_opts_product(&o, NULL, 0, d, 1);
  btf_recon_info_t i0, i1;
  btf_error_t err;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V0, &i0, &err) == 0);
  o.row_noise = nz;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V1, &i1, &err) == 0);
  const double e0 = tr_relerr_ff(V0, Vt, (size_t)d * n), e1 = tr_relerr_ff(V1, Vt, (size_t)d * n);
  printf("row noise: %d of %d readings below 3 SD; coefficient error %.4f at eps (%ld rejected), "
         "%.4f with the floor (%ld rejected)\n", dark, m * n, e0, i0.n_rejected, e1,
         i1.n_rejected);
  CHECK_MSG(dark > m * n / 20, "only %d readings near the noise: the test tests little", dark);
  CHECK_MSG(e1 < 0.8 * e0, "with the floor %.4f, at eps %.4f", e1, e0);
  CHECK_MSG(i1.n_rejected <= i0.n_rejected, "rejected %ld with the floor, %ld at eps",
            i1.n_rejected, i0.n_rejected);
  /* without the weight model the floor is not used: the plain relative fit */
  o.robust = 0, o.irls_iter = 0;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V1, NULL, &err) == 0);
  o.row_noise = NULL;
  CHECK(btf_recon_solve(A, m, d, Y, n, NULL, NULL, &o, V0, NULL, &err) == 0);
  CHECK(!memcmp(V0, V1, sizeof(float) * d * n));
  free(A), free(Vt), free(Y), free(V0), free(V1), free(nz), free(srt);
}

int main(void)
{
  test_row_noise();
  test_product();
  test_exact_in_span();
  test_against_reference();
  test_nonneg();
  test_cv_lambda();
  test_error_falls();
  test_online_equals_batch();
  test_predict();
  return check_result("recon-properties");
}
