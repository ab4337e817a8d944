/* test-logbasis.c — properties of the log-mapped SVD baseline.
 *
 * Data exactly low-rank in log space: z_ij = ref0_i exp((U_true a)_ij), and
 * x = z - eps0 with eps0 chosen so that the trainer's eps = 1e-3 median(x)
 * equals eps0 (median(x) = median(z) - eps0, so eps0 = 1e-3 median(z) /
 * 1.001). Then x + eps = z, and the trainer's map is
 *   y = ln(z / (ref + eps)) = U_true a + c 1^T,  c_i = ln(ref0_i / (ref_i + eps)),
 * so the mapped matrix has rank r + 1 (the per-row median shift adds one
 * direction): r + 1 basis vectors reconstruct it, and asking for more is
 * clamped to r + 1. Both Gram sides are exercised: N = n_mat n_tx below and
 * above n_lv. The basis is also checked against an independent dgesvd of the
 * mapped matrix built here from sort-based medians.
 */
#include "check.h"
#include "solver/solver.h"

#include <lapacke.h>
#include <stdlib.h>
#include <string.h>

static uint64_t rng = 0x9e3779b97f4a7c15ull;
#include "rng.h"

static int cmp_double(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}
static double median_sorted(double *a, size_t n)
{
  qsort(a, n, sizeof *a, cmp_double);
  return n % 2 ? a[n / 2] : 0.5 * (a[n / 2 - 1] + a[n / 2]);
}

typedef struct {
  int n_mat, n_lv, n_tx, r;
  double *Ut, *ref0, eps0;
  float **D;
} lowrank_t;

/* z for one material with fresh coefficients a (r x n_tx), in double. */
static void gen_z(const lowrank_t *L, double *z)
{
  double *a = malloc((size_t)L->r * L->n_tx * sizeof *a);
  for (int i = 0; i < L->r * L->n_tx; i++) a[i] = nrand();
  for (int i = 0; i < L->n_lv; i++)
    for (int j = 0; j < L->n_tx; j++) {
      double s = 0;
      for (int k = 0; k < L->r; k++) s += L->Ut[i * L->r + k] * a[k * L->n_tx + j];
      z[(size_t)i * L->n_tx + j] = L->ref0[i] * exp(s);
    }
  free(a);
}

static void lowrank_make(lowrank_t *L, int n_mat, int n_lv, int n_tx, int r)
{
  L->n_mat = n_mat, L->n_lv = n_lv, L->n_tx = n_tx, L->r = r;
  L->Ut = malloc((size_t)n_lv * r * sizeof *L->Ut);
  L->ref0 = malloc((size_t)n_lv * sizeof *L->ref0);
  /* |U a| stays O(1): entries 0.5/sqrt(r) N(0,1). Rows span 4 decades. */
  for (int i = 0; i < n_lv * r; i++) L->Ut[i] = 0.5 / sqrt(r) * nrand();
  for (int i = 0; i < n_lv; i++) L->ref0[i] = exp(4.6 * (urand() - 0.5) * 2);
  size_t ne = (size_t)n_lv * n_tx, tot = ne * n_mat;
  double *z = malloc(tot * sizeof *z);
  for (int m = 0; m < n_mat; m++) gen_z(L, z + m * ne);
  double *s = malloc(tot * sizeof *s);
  memcpy(s, z, tot * sizeof *s);
  L->eps0 = 1e-3 * median_sorted(s, tot) / 1.001;
  free(s);
  L->D = malloc(n_mat * sizeof *L->D);
  for (int m = 0; m < n_mat; m++) {
    L->D[m] = malloc(ne * sizeof(float));
    for (size_t i = 0; i < ne; i++) L->D[m][i] = (float)(z[m * ne + i] - L->eps0);
  }
  free(z);
}

static void lowrank_free(lowrank_t *L)
{
  for (int m = 0; m < L->n_mat; m++) free(L->D[m]);
  free(L->D);
  free(L->Ut);
  free(L->ref0);
}

static double max_rel_err(const float *x, const float *xh, size_t n, double eps)
{
  double e = 0;
  for (size_t i = 0; i < n; i++) e = fmax(e, fabs((double)xh[i] - x[i]) / fmax(x[i], eps));
  return e;
}

static double orth_err(const float *U, int n, int d)
{
  double e = 0;
  for (int a = 0; a < d; a++)
    for (int b = 0; b < d; b++) {
      double s = 0;
      for (int i = 0; i < n; i++) s += (double)U[i * d + a] * U[i * d + b];
      e = fmax(e, fabs(s - (a == b)));
    }
  return e;
}

/* Independent reference: medians by sorting, Y built here, full dgesvd. */
static void check_against_svd(const lowrank_t *L, const btf_logbasis_t *lb)
{
  int n_lv = L->n_lv, n_tx = L->n_tx, N = L->n_mat * n_tx;
  size_t ne = (size_t)n_lv * n_tx;
  double *all = malloc(ne * L->n_mat * sizeof *all);
  for (int m = 0; m < L->n_mat; m++)
    for (size_t i = 0; i < ne; i++) all[m * ne + i] = L->D[m][i];
  double eps = 1e-3 * median_sorted(all, ne * L->n_mat);
  CHECK_NEAR(lb->eps, eps, 1e-12);
  CHECK_NEAR(lb->eps, L->eps0, 1e-6); /* the construction did its job */
  double *Y = malloc((size_t)n_lv * N * sizeof *Y), *row = malloc(N * sizeof *row);
  int ref_ok = 1;
  for (int i = 0; i < n_lv; i++) {
    for (int m = 0; m < L->n_mat; m++)
      for (int j = 0; j < n_tx; j++) row[m * n_tx + j] = L->D[m][(size_t)i * n_tx + j];
    double ref = fmax(0, median_sorted(row, N));
    if (fabs(lb->ref[i] - ref) > 1e-7 * ref) ref_ok = 0;
    for (int m = 0; m < L->n_mat; m++)
      for (int j = 0; j < n_tx; j++)
        Y[(size_t)i * N + m * n_tx + j] =
            log((fmax(L->D[m][(size_t)i * n_tx + j], 0) + eps) / (ref + eps));
  }
  CHECK(ref_ok);
  int mn = n_lv < N ? n_lv : N;
  double *s = malloc(mn * sizeof *s), *Us = malloc((size_t)n_lv * mn * sizeof *Us);
  double *sup = malloc(mn * sizeof *sup);
  CHECK(LAPACKE_dgesvd(LAPACK_ROW_MAJOR, 'S', 'N', n_lv, N, Y, N, s, Us, mn, NULL, 1,
                       sup) == 0);
  for (int k = 0; k < lb->d; k++) CHECK_NEAR(lb->sigma[k] / s[0], s[k] / s[0], 1e-6);
  /* s[d] is the float32 noise floor, far below s[d-1]: the span is sharp. */
  CHECK(lb->d == mn || s[lb->d] < 1e-5 * s[lb->d - 1]);
  /* Each reference singular vector lies in span(U): |U^T u_k| = 1. */
  for (int k = 0; k < lb->d; k++) {
    double nrm = 0;
    for (int c = 0; c < lb->d; c++) {
      double p = 0;
      for (int i = 0; i < n_lv; i++) p += (double)lb->U[i * lb->d + c] * Us[i * mn + k];
      nrm += p * p;
    }
    CHECK_NEAR(nrm, 1, 1e-6);
  }
  free(all), free(Y), free(row), free(s), free(Us), free(sup);
}

static void test_lowrank(int n_mat, int n_lv, int n_tx, int r)
{
  lowrank_t L;
  lowrank_make(&L, n_mat, n_lv, n_tx, r);
  btf_logbasis_t lb;
  btf_error_t err = {0};
  /* ask for more than the rank r + 1: clamped */
  int rc = btf_logbasis_train(n_mat, (const float *const *)L.D, n_lv, n_tx, r + 6, &lb, &err);
  CHECK_MSG(rc == 0, "%s", err.msg);
  if (rc) return;
  CHECK_MSG(lb.d == r + 1, "d = %d, rank r + 1 = %d", lb.d, r + 1);
  CHECK(lb.n_lv == n_lv);
  CHECK(orth_err(lb.U, n_lv, lb.d) < 1e-6);
  int desc = 1;
  for (int k = 1; k < lb.d; k++) desc &= lb.sigma[k] <= lb.sigma[k - 1] && lb.sigma[k] > 0;
  CHECK(desc);
  check_against_svd(&L, &lb);

  /* training material and a held-out one from the same model */
  size_t ne = (size_t)n_lv * n_tx;
  float *Bh = malloc(ne * sizeof *Bh), *H = malloc(ne * sizeof *H);
  double *z = malloc(ne * sizeof *z);
  gen_z(&L, z);
  for (size_t i = 0; i < ne; i++) H[i] = (float)(z[i] - L.eps0);
  btf_metrics_t m;
  for (int t = 0; t < 2; t++) {
    const float *B = t ? H : L.D[0];
    CHECK(btf_logbasis_project(&lb, B, n_tx, Bh, &err) == 0);
    CHECK(btf_metrics_compute(B, Bh, ne, &m) == 0);
    CHECK_MSG(m.rel_rmse < 1e-4 && m.mean_rel < 1e-4, "rel_rmse %g mean_rel %g",
              m.rel_rmse, m.mean_rel);
    double e = max_rel_err(B, Bh, ne, lb.eps);
    CHECK_MSG(e < 1e-4, "max relative error %g", e);
  }
  /* in place (Bh == B) gives the same answer */
  float *Hc = malloc(ne * sizeof *Hc);
  memcpy(Hc, H, ne * sizeof *Hc);
  CHECK(btf_logbasis_project(&lb, Hc, n_tx, Hc, &err) == 0);
  CHECK(memcmp(Hc, Bh, ne * sizeof *Hc) == 0);

  /* One vector fewer misses the median-shift direction (or a true one): the
   * test above could fail. */
  btf_logbasis_t lb2;
  CHECK(btf_logbasis_train(n_mat, (const float *const *)L.D, n_lv, n_tx, r, &lb2, &err) == 0);
  CHECK(lb2.d == r);
  CHECK(btf_logbasis_project(&lb2, H, n_tx, Bh, &err) == 0);
  CHECK(max_rel_err(H, Bh, ne, lb2.eps) > 1e-2);
  /* the basis's own error (tail_ms): the mapped training's residual
   * outside U, by hand; about none for the full-rank basis */
  for (int t = 0; t < 2; t++) {
    const btf_logbasis_t *b = t ? &lb2 : &lb;
    const int N = n_mat * n_tx, dd = b->d;
    double res = 0, tot = 0, *y = malloc(N * sizeof *y), *c = malloc(dd * N * sizeof *c);
    for (int k = 0; k < dd * N; k++) c[k] = 0;
    for (int pass = 0; pass < 2; pass++) /* c = Uᵀ Y, then |Y - U c|² */
      for (int i = 0; i < n_lv; i++) {
        for (int m = 0; m < n_mat; m++)
          for (int j = 0; j < n_tx; j++)
            y[m * n_tx + j] = log((L.D[m][(size_t)i * n_tx + j] + b->eps) / (b->ref[i] + b->eps));
        for (int j = 0; j < N; j++) {
          double v = y[j];
          for (int k = 0; k < dd; k++) {
            if (!pass) c[k * N + j] += (double)b->U[i * dd + k] * y[j];
            else v -= (double)b->U[i * dd + k] * c[k * N + j];
          }
          if (pass) res += v * v, tot += y[j] * y[j];
        }
      }
    res /= (double)n_lv * N, tot /= (double)n_lv * N;
    if (t) CHECK_MSG(fabs(b->tail_ms - res) <= 1e-4 * res && res > 1e-3 * tot,
                     "tail_ms %.6g, by hand %.6g (of %.6g)", b->tail_ms, res, tot);
    else CHECK_MSG(b->tail_ms <= 1e-9 * tot, "full rank: tail_ms %.3g of %.3g", b->tail_ms, tot);
    free(y), free(c);
  }
  /* the held-out materials' residual (loo_ms), by hand where there are 3
   * materials or more (both Grams: YᵀY and YYᵀ): each held out in turn,
   * the others' mapped columns' top d left singular vectors by dgesvd, the
   * held-out columns' residual outside them; else 0 */
  {
    const int N = n_mat * n_tx;
    (void)N;
    if (n_mat < 3) {
      CHECK(lb2.loo_ms == 0);
    } else {
      const int n_loo = n_mat < 6 ? n_mat : 6, No = N - n_tx, dd = lb2.d;
      double sum = 0;
      double *Yo = malloc(sizeof(double) * n_lv * No), *Ym = malloc(sizeof(double) * n_lv * n_tx);
      double *sv = malloc(sizeof(double) * No), *Us = malloc(sizeof(double) * n_lv * n_lv);
      double *sup = malloc(sizeof(double) * No);
      for (int t = 0; t < n_loo; t++) {
        const int m0 = t * n_mat / n_loo;
        for (int i = 0; i < n_lv; i++)
          for (int m = 0, o = 0; m < n_mat; m++)
            for (int j = 0; j < n_tx; j++) {
              const double y = log((L.D[m][(size_t)i * n_tx + j] + lb2.eps) / (lb2.ref[i] + lb2.eps));
              if (m == m0) Ym[i * n_tx + j] = y;
              else Yo[(size_t)i * No + o++] = y;
            }
        CHECK(LAPACKE_dgesvd(LAPACK_ROW_MAJOR, 'A', 'N', n_lv, No, Yo, No, sv, Us, n_lv, NULL, 1,
                             sup) == 0);
        double res = 0;
        for (int j = 0; j < n_tx; j++) {
          double tot = 0, kept = 0;
          for (int i = 0; i < n_lv; i++) tot += Ym[i * n_tx + j] * Ym[i * n_tx + j];
          for (int k = 0; k < dd; k++) {
            double c = 0;
            for (int i = 0; i < n_lv; i++) c += Us[(size_t)i * n_lv + k] * Ym[i * n_tx + j];
            kept += c * c;
          }
          res += tot - kept;
        }
        sum += res / ((double)n_lv * n_tx);
      }
      const double loo = sum / n_loo;
      CHECK_MSG(fabs(lb2.loo_ms - loo) <= 1e-6 * loo && loo > lb2.tail_ms,
                "loo_ms %.8g, by hand %.8g (in-sample %.6g)", lb2.loo_ms, loo, lb2.tail_ms);
      fprintf(stderr, "held-out residual %.6g against the training's %.6g\n", loo, lb2.tail_ms);
      free(Yo), free(Ym), free(sv), free(Us), free(sup);
    }
  }
  btf_logbasis_free(&lb2);
  CHECK(lb2.U == NULL && lb2.d == 0);

  /* Non-finite input to projection: refused with the position. */
  Hc[7] = NAN;
  CHECK(btf_logbasis_project(&lb, Hc, n_tx, Bh, &err) == BTF_ENUMERIC);
  CHECK(strstr(err.msg, "row 0, col 7") != NULL);
  free(Bh), free(H), free(Hc), free(z);
  btf_logbasis_free(&lb);
  lowrank_free(&L);
}

static void test_rejects(void)
{
  enum { NLV = 20, NTX = 10 };
  float *a = malloc(NLV * NTX * sizeof *a), *b = malloc(NLV * NTX * sizeof *b);
  for (int i = 0; i < NLV * NTX; i++) a[i] = b[i] = (float)(1 + urand());
  const float *D[2] = {a, b};
  btf_logbasis_t lb;
  btf_error_t err = {0};
  b[3 * NTX + 4] = NAN;
  CHECK(btf_logbasis_train(2, D, NLV, NTX, 4, &lb, &err) == BTF_ENUMERIC);
  CHECK(strstr(err.msg, "material 1") && strstr(err.msg, "row 3, col 4"));
  CHECK(lb.U == NULL && lb.ref == NULL);
  b[3 * NTX + 4] = -INFINITY;
  CHECK(btf_logbasis_train(2, D, NLV, NTX, 4, &lb, &err) == BTF_ENUMERIC);
  b[3 * NTX + 4] = 1;
  CHECK(btf_logbasis_train(2, D, NLV, NTX, 0, &lb, &err) == BTF_EINVAL);
  CHECK(btf_logbasis_train(0, D, NLV, NTX, 4, &lb, &err) == BTF_EINVAL);
  CHECK(btf_logbasis_project(&lb, a, NTX, b, &err) == BTF_EINVAL); /* untrained */
  /* mostly zero data: median 0, eps undefined */
  memset(a, 0, NLV * NTX * sizeof *a);
  memset(b, 0, NLV * NTX * sizeof *b);
  a[0] = 1;
  CHECK(btf_logbasis_train(2, D, NLV, NTX, 4, &lb, &err) == BTF_EINVAL);
  /* every row constant across columns: mapped matrix is 0 */
  for (int i = 0; i < NLV * NTX; i++) a[i] = b[i] = (float)(1 + i / NTX);
  CHECK(btf_logbasis_train(2, D, NLV, NTX, 4, &lb, &err) == BTF_ENUMERIC);
  /* negative entries are clamped at 0, not an error */
  for (int i = 0; i < NLV * NTX; i++) a[i] = b[i] = (float)(1 + 2 * urand());
  a[5] = -0.5f;
  CHECK(btf_logbasis_train(2, D, NLV, NTX, 4, &lb, &err) == 0);
  CHECK(lb.d == 4 && orth_err(lb.U, NLV, 4) < 1e-6);
  btf_logbasis_free(&lb);
  free(a), free(b);
}

int main(void)
{
  test_lowrank(3, 300, 40, 5); /* N = 120 <= n_lv: Gram Y^T Y, U = Y W / sigma + QR */
  test_lowrank(2, 60, 100, 4); /* N = 200 > n_lv: Gram Y Y^T */
  test_lowrank(4, 50, 30, 4);  /* N = 120 > n_lv: Y Y^T, with materials held out */
  test_rejects();
  return check_result("test-logbasis");
}
