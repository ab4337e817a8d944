/* test-metrics.c — the DESIGN §1 metrics against hand-computed answers, the
 * eps floor at zeros, the non-finite rules of solver/metrics.c, and the
 * streaming accumulator against the whole-array path. */
#include "check.h"
#include "solver/solver.h"

#include <stdlib.h>
#include <string.h>

static int cmp_float(const void *a, const void *b)
{
  float x = *(const float *)a, y = *(const float *)b;
  return (x > y) - (x < y);
}

/* Reference median by sorting: independent of the quickselect. */
static double median_sorted(const float *x, size_t n)
{
  float *a = malloc(n * sizeof *a);
  memcpy(a, x, n * sizeof *a);
  qsort(a, n, sizeof *a, cmp_float);
  double m = n % 2 ? a[n / 2] : 0.5 * ((double)a[n / 2 - 1] + a[n / 2]);
  free(a);
  return m;
}

static uint64_t rng = 88172645463325252ull;
#include "rng.h"

static void test_median(void)
{
  float a[] = {5, 1, 4, 2, 3};
  CHECK(btf_median_f(a, 5) == 3);
  CHECK(a[0] == 5 && a[4] == 3); /* input untouched */
  float b[] = {4, 1, 3, 2};
  CHECK(btf_median_f(b, 4) == 2.5);
  float c[] = {NAN, 7, INFINITY, 1, -INFINITY, 3};
  CHECK(btf_median_f(c, 6) == 3); /* median of {7, 1, 3} */
  float e[] = {NAN, INFINITY};
  CHECK(isnan(btf_median_f(e, 2)));
  CHECK(isnan(btf_median_f(a, 0)));
  float one = -2;
  CHECK(btf_median_f(&one, 1) == -2);
  /* Many ties (dark rows) and random data, against sorting. */
  enum { N = 10001 };
  float *r = malloc(N * sizeof *r);
  for (int trial = 0; trial < 6; trial++) {
    size_t n = N - trial; /* odd and even */
    for (size_t i = 0; i < n; i++)
      r[i] = trial % 2 ? (float)(int)(urand() * 4) : (float)exp(3 * nrand());
    CHECK(btf_median_f(r, n) == median_sorted(r, n));
  }
  for (size_t i = 0; i < N; i++) r[i] = (float)i; /* sorted input */
  CHECK(btf_median_f(r, N) == (N - 1) / 2);
  free(r);
}

static void test_known_answer(void)
{
  /* x = [1, 2, 4], xh = [1.1, 2, 2]; median(x) = 2, eps = 0.002 (no floor
   * active). Relative errors r = [0.1, 0, -0.5]:
   *   mean_rel   = sqrt((0.01 + 0 + 0.25) / 3)              = 0.294392029
   *   log_rmse   = sqrt((ln(1.1)^2 + 0 + ln(0.5)^2) / 3)
   *              = sqrt((0.0090840 + 0.4804530) / 3)        = 0.403954224
   *   rel_rmse   = sqrt(0.01 + 0 + 4) / sqrt(1 + 4 + 16)    = 0.436980985
   *   median_rel = median(0.1, 0, 0.5)                      = 0.1
   * Tone map, scale 4 * median = 8, t(v) = (y/(1+y))^(1/2.2), y = v/8:
   *   t(1)   = (1/9)^(1/2.2)           = 0.368343834
   *   t(1.1) = (0.1375/1.1375)^(1/2.2) = 0.382725105
   *   t(2)   = (1/5)^(1/2.2)           = 0.481156505
   *   t(4)   = (1/3)^(1/2.2)           = 0.606913367
   *   MSE  = (0.0143813^2 + 0 + 0.1257569^2) / 3 = 0.00534053639
   *   PSNR = -10 log10(MSE)                       = 22.7241512 dB */
  const float x[] = {1, 2, 4}, xh[] = {1.1f, 2, 2};
  btf_metrics_t m;
  CHECK(btf_metrics_compute(x, xh, 3, &m) == 0);
  /* tolerances: 1.1f is 1.1 to 2.4e-8 relative */
  CHECK_NEAR(m.median_x, 2, 0);
  CHECK_NEAR(m.eps, 0.002, 1e-15);
  CHECK_NEAR(m.mean_rel, 0.294392029, 1e-7);
  CHECK_NEAR(m.log_rmse, 0.403954224, 1e-7);
  CHECK_NEAR(m.rel_rmse, 0.436980985, 1e-7);
  CHECK_NEAR(m.median_rel, 0.1, 1e-7);
  CHECK_NEAR(m.psnr_tm, 22.7241512, 1e-6);
  CHECK(m.n == 3 && m.n_nonfinite == 0);
}

static void test_eps_floor(void)
{
  /* x = [0, 1, 1, 1, 2]: median 1, eps = 1e-3.
   * xh = [0.01, 1, 1, 1, 2]: the only error is at the zero, divided by eps:
   *   r = 0.01 / 1e-3 = 10        -> mean_rel = sqrt(100 / 5) = 4.472135955
   *   ln(0.01 / 1e-3) = ln 10     -> log_rmse = 2.302585093 / sqrt(5) = 1.029747943
   *   rel_rmse = 0.01 / sqrt(7)   = 0.003779645
   *   median_rel = 0 */
  const float x[] = {0, 1, 1, 1, 2};
  float xh[] = {0.01f, 1, 1, 1, 2};
  btf_metrics_t m;
  CHECK(btf_metrics_compute(x, xh, 5, &m) == 0);
  CHECK_NEAR(m.eps, 1e-3, 1e-15);
  CHECK_NEAR(m.mean_rel, 4.472135955, 1e-6);
  CHECK_NEAR(m.log_rmse, 1.029747943, 1e-6);
  CHECK_NEAR(m.rel_rmse, 0.003779645, 1e-6);
  CHECK(m.median_rel == 0);
  /* An estimate below eps (here: negative, 0, or tiny) is floored at eps in
   * the log term: ln max(xh, eps) - ln max(0, eps) = 0 for all three. */
  const float xz[] = {0, 0, 0, 1, 1, 1, 1};
  const float hz[] = {-5, 0, 1e-6f, 1, 1, 1, 1};
  CHECK(btf_metrics_compute(xz, hz, 7, &m) == 0);
  CHECK(m.log_rmse == 0);
  /* but the linear relative error sees them: r = [-5000, 0, 0.001] */
  CHECK_NEAR(m.mean_rel, sqrt((25e6 + 0 + 1e-6) / 7), 1e-6);
  /* Median <= 0: eps undefined -> EINVAL, NaN metrics. */
  const float x0[] = {0, 0, 0, 1};
  CHECK(btf_metrics_compute(x0, x0, 3, &m) == BTF_EINVAL);
  CHECK(isnan(m.mean_rel) && isnan(m.psnr_tm));
  CHECK(btf_metrics_acc_new(0) == NULL);
  CHECK(btf_metrics_acc_new(NAN) == NULL);
  CHECK(btf_metrics_acc_new(-1) == NULL);
}

static void test_edge_cases(void)
{
  btf_metrics_t m;
  const float x[] = {1, 2, 4, 8};
  /* identical arrays: zero error, PSNR +Inf (documented, no cap) */
  CHECK(btf_metrics_compute(x, x, 4, &m) == 0);
  CHECK(m.mean_rel == 0 && m.log_rmse == 0 && m.rel_rmse == 0 && m.median_rel == 0);
  CHECK(isinf(m.psnr_tm) && m.psnr_tm > 0);
  /* n = 0 and NULL */
  CHECK(btf_metrics_compute(x, x, 0, &m) == BTF_EINVAL);
  CHECK(m.n == 0 && isnan(m.rel_rmse));
  CHECK(btf_metrics_compute(NULL, x, 4, &m) == BTF_EINVAL);
  CHECK(btf_metrics_compute(x, x, 4, NULL) == BTF_EINVAL);

  /* Non-finite estimate: counted, every error +Inf, PSNR -Inf. */
  float xh[] = {1, NAN, 4, INFINITY};
  CHECK(btf_metrics_compute(x, xh, 4, &m) == 0);
  CHECK(m.n == 4 && m.n_nonfinite == 2);
  CHECK(isinf(m.mean_rel) && m.mean_rel > 0);
  CHECK(isinf(m.log_rmse) && isinf(m.rel_rmse) && isinf(m.median_rel));
  CHECK(isinf(m.psnr_tm) && m.psnr_tm < 0);

  /* Non-finite truth: skipped (not in the median, not in the sums) and
   * visible as (given - m.n). Same answer as the array without them. */
  const float xt[] = {1, NAN, 2, INFINITY, 4};
  const float ht[] = {1.1f, 123, 2, NAN, 2};
  CHECK(btf_metrics_compute(xt, ht, 5, &m) == 0);
  CHECK(m.n == 3 && m.n_nonfinite == 0); /* NaN estimate at a skipped entry */
  CHECK_NEAR(m.median_x, 2, 0);
  CHECK_NEAR(m.mean_rel, 0.294392029, 1e-7);
  CHECK_NEAR(m.psnr_tm, 22.7241512, 1e-6);
  /* no finite truth at all */
  const float xn[] = {NAN, NAN};
  CHECK(btf_metrics_compute(xn, xn, 2, &m) == BTF_EINVAL);

  /* streaming follows the same rules */
  btf_metrics_acc_t *a = btf_metrics_acc_new(2);
  btf_metrics_acc_add(a, xt, ht, 5);
  btf_metrics_acc_finish(a, &m);
  CHECK(m.n == 3 && m.n_nonfinite == 0);
  CHECK_NEAR(m.mean_rel, 0.294392029, 1e-7);
  a = btf_metrics_acc_new(2);
  btf_metrics_acc_add(a, x, xh, 4);
  btf_metrics_acc_finish(a, &m);
  CHECK(m.n_nonfinite == 2 && isinf(m.rel_rmse) && m.psnr_tm < 0 && isinf(m.psnr_tm));
  a = btf_metrics_acc_new(2); /* nothing added */
  btf_metrics_acc_finish(a, &m);
  CHECK(m.n == 0 && isnan(m.mean_rel));
}

/* HDR-like data over 8 decades, estimate with lognormal relative error;
 * the stream is cut into ragged blocks. */
static void test_streaming(void)
{
  enum { N = 200003 };
  float *x = malloc(N * sizeof *x), *xh = malloc(N * sizeof *xh);
  for (int trial = 0; trial < 3; trial++) {
    double spread = trial == 0 ? 0.02 : trial == 1 ? 0.3 : 2.0;
    for (int i = 0; i < N; i++) {
      x[i] = (float)exp(4 * nrand());
      if (i % 97 == 0) x[i] = 0; /* some zeros: eps floor */
      xh[i] = (float)(x[i] * exp(spread * nrand()) + (i % 13 == 0 ? 1e-4 * urand() : 0));
    }
    btf_metrics_t w, s;
    CHECK(btf_metrics_compute(x, xh, N, &w) == 0);
    btf_metrics_acc_t *a = btf_metrics_acc_new(btf_median_f(x, N));
    CHECK(a != NULL);
    for (size_t i0 = 0; i0 < N;) {
      size_t nb = 1 + (size_t)(urand() * 5000);
      if (nb > N - i0) nb = N - i0;
      btf_metrics_acc_add(a, x + i0, xh + i0, nb);
      i0 += nb;
    }
    btf_metrics_acc_finish(a, &s);
    CHECK(s.n == w.n && s.n_nonfinite == 0);
    CHECK(s.eps == w.eps && s.median_x == w.median_x);
    /* same float64 sums in a different grouping: agree to rounding */
    CHECK_NEAR(s.mean_rel, w.mean_rel, 1e-12);
    CHECK_NEAR(s.log_rmse, w.log_rmse, 1e-12);
    CHECK_NEAR(s.rel_rmse, w.rel_rmse, 1e-12);
    CHECK_NEAR(s.psnr_tm, w.psnr_tm, 1e-12);
    /* histogram median within the 0.5% bin width of the exact one */
    CHECK_MSG(fabs(s.median_rel / w.median_rel - 1) <= 0.005, "%.9g vs %.9g",
              s.median_rel, w.median_rel);
    /* and the exact one really is the median of |xh - x| / max(x, eps) */
    float *r = malloc(N * sizeof *r);
    for (int i = 0; i < N; i++)
      r[i] = (float)(fabs((double)xh[i] - x[i]) / fmax(x[i], w.eps));
    CHECK_NEAR(w.median_rel, median_sorted(r, N), 1e-7);
    free(r);
  }
  free(x);
  free(xh);
}

int main(void)
{
  test_median();
  test_known_answer();
  test_eps_floor();
  test_edge_cases();
  test_streaming();
  return check_result("test-metrics");
}
