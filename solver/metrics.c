/* metrics.c — the error metrics every report uses (DESIGN §1, solver.h).
 *
 * Model. With x the truth, xh the estimate, med = median(x) over the finite
 * entries of x and eps = 1e-3 * med:
 *   mean_rel   = sqrt(mean(((xh - x) / max(x, eps))^2))
 *   log_rmse   = sqrt(mean((ln max(xh, eps) - ln max(x, eps))^2))
 *   rel_rmse   = ||xh - x||_F / ||x||_F
 *   median_rel = median(|xh - x| / max(x, eps))
 *   psnr_tm    = -10 log10(mean((t(xh) - t(x))^2)),
 *                t(v) = (y / (1 + y))^(1/2.2), y = max(v, 0) / (4 med)
 * The tone map of *both* arrays uses the truth's median, so t is one fixed
 * function per comparison and PSNR compares like with like.
 *
 * Decisions (each is tested in tests/solver/test-metrics.c):
 *  - Non-finite truth x (NaN/Inf): the entry is skipped — it is neither in
 *    the median nor in any sum. m->n is the number of entries *scored*, so
 *    the caller sees how many were skipped as (entries given) - m->n. A
 *    broken truth pixel says nothing about the estimate, and one bad pixel
 *    must not void a whole evaluation.
 *  - Non-finite estimate xh where x is finite: counted in m->n_nonfinite and
 *    every *error* metric becomes +Inf. psnr_tm, being a quality score
 *    (higher is better), becomes -Inf: a +Inf PSNR would read as "perfect",
 *    exactly the silent wrong number the contract forbids.
 *  - Identical arrays: psnr_tm = +Inf (MSE 0), no cap; the other metrics 0.
 *  - n == 0, NULL arrays, no finite truth, or med <= 0 (eps would be <= 0
 *    and the relative metric undefined): btf_metrics_compute returns
 *    BTF_EINVAL and fills every metric with NaN. btf_metrics_acc_new returns
 *    NULL for a median_x that is not finite and > 0. An accumulator that saw
 *    no scored entry finishes with n = 0 and NaN metrics.
 *
 * Precision. Every per-entry quantity is formed in float64 from the float32
 * inputs and summed in float64 by plain left-to-right addition (no Kahan, no
 * pairwise): the worst-case relative rounding error of a sum of n positive
 * terms is n * 2^-53, i.e. 2e-9 for the 2e7 entries of a `small` BTF — far
 * below the float32 resolution (6e-8) of the data themselves.
 *
 * Medians. btf_median_f copies and quickselects (O(n) expected, O(n) extra
 * memory), the mean of the two middle values for even counts.
 * btf_metrics_compute gives the *exact* median_rel the same way; the
 * streaming accumulator bins r = |xh - x| / max(x, eps) in a log-spaced
 * histogram with bins 0.5% wide on [1e-10, 1e10) (plus an underflow bin for
 * r < 1e-10, reported as 0, and an overflow bin) and reports the geometric
 * centre of the bins holding the middle ranks, so it is within a quarter of
 * a bin (0.25%, relative) of the exact value whenever that lies in range.
 */
#include "solver.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* ---- selection ----------------------------------------------------------- */

/* ---- per-entry kernel shared by the whole-array and streaming paths -------- */

#define HIST_LO 1e-10
#define HIST_DECADES 20
#define HIST_STEP 1.005 /* bin ratio: "0.5% wide" */

struct sums {
  double eps, tm_scale;  /* tm_scale = 1 / (4 median) */
  double s_rel2, s_log2, s_d2, s_x2, s_tm2;
  size_t n, n_nonfinite;
};

static inline double tonemap(double v, double scale)
{
  double y = (v > 0 ? v : 0) * scale;
  return pow(y / (1 + y), 1 / 2.2);
}

/* Adds n entries to s. Relative errors r of scored entries with finite xh
 * go to rel[] (if non-NULL; the caller sized it) and/or to hist. */
static void accumulate(struct sums *s, const float *x, const float *xh, size_t n,
                       float *rel, size_t *n_rel, uint64_t *hist, int n_bins,
                       double inv_log_step)
{
  const double eps = s->eps;
  for (size_t i = 0; i < n; i++) {
    double xv = x[i], hv = xh[i];
    if (!isfinite(xv)) continue; /* truth broken: skipped (see top) */
    s->n++;
    if (!isfinite(hv)) {
      s->n_nonfinite++;
      continue;
    }
    double den = xv > eps ? xv : eps;
    double d = hv - xv;
    double r = d / den;
    double l = log((hv > eps ? hv : eps) / den);
    double t = tonemap(hv, s->tm_scale) - tonemap(xv, s->tm_scale);
    s->s_rel2 += r * r;
    s->s_log2 += l * l;
    s->s_d2 += d * d;
    s->s_x2 += xv * xv;
    s->s_tm2 += t * t;
    r = fabs(r);
    if (rel) rel[(*n_rel)++] = (float)r;
    if (hist) {
      int b;
      if (r < HIST_LO) b = 0;
      else {
        double f = log(r / HIST_LO) * inv_log_step;
        b = f >= n_bins - 2 ? n_bins - 1 : 1 + (int)f;
      }
      hist[b]++;
    }
  }
}

static void metrics_nan(btf_metrics_t *m)
{
  m->mean_rel = m->log_rmse = m->rel_rmse = m->median_rel = m->psnr_tm = NAN;
  m->eps = m->median_x = NAN;
  m->n = m->n_nonfinite = 0;
}

/* Fills m from the sums; median_rel is the caller's. */
static void finish_sums(const struct sums *s, double median_x, double median_rel,
                        btf_metrics_t *m)
{
  m->eps = s->eps;
  m->median_x = median_x;
  m->n = s->n;
  m->n_nonfinite = s->n_nonfinite;
  if (s->n == 0) {
    m->mean_rel = m->log_rmse = m->rel_rmse = m->median_rel = m->psnr_tm = NAN;
    return;
  }
  if (s->n_nonfinite) {
    m->mean_rel = m->log_rmse = m->rel_rmse = m->median_rel = INFINITY;
    m->psnr_tm = -INFINITY;
    return;
  }
  double n = (double)s->n;
  m->mean_rel = sqrt(s->s_rel2 / n);
  m->log_rmse = sqrt(s->s_log2 / n);
  /* ||x|| = 0 can only happen in a stream whose blocks are all dark. */
  m->rel_rmse = s->s_x2 > 0 ? sqrt(s->s_d2 / s->s_x2) : (s->s_d2 > 0 ? INFINITY : 0);
  m->median_rel = median_rel;
  double mse = s->s_tm2 / n;
  m->psnr_tm = mse > 0 ? -10 * log10(mse) : INFINITY;
}

int btf_metrics_compute(const float *x, const float *xh, size_t n, btf_metrics_t *m)
{
  if (!m) return BTF_EINVAL;
  metrics_nan(m);
  if (!x || !xh || n == 0) return BTF_EINVAL;
  /* One buffer of n floats serves twice: the median of x, then the
   * relative errors for the exact median_rel. */
  float *buf = malloc(n * sizeof *buf);
  if (!buf) return BTF_ENOMEM;
  size_t nf = 0;
  for (size_t i = 0; i < n; i++)
    if (isfinite(x[i])) buf[nf++] = x[i];
  double med = btf_median_inplace_f(buf, nf);
  if (!(med > 0) || !isfinite(med)) {
    free(buf);
    return BTF_EINVAL;
  }
  struct sums s = {.eps = 1e-3 * med, .tm_scale = 1 / (4 * med)};
  size_t n_rel = 0;
  accumulate(&s, x, xh, n, buf, &n_rel, NULL, 0, 0);
  double mr = btf_median_inplace_f(buf, n_rel);
  free(buf);
  finish_sums(&s, med, mr, m);
  return 0;
}

/* ---- streaming ------------------------------------------------------------ */

struct btf_metrics_acc {
  struct sums s;
  double median_x, inv_log_step;
  int n_bins;         /* [0] underflow, [1..n_bins-2] log bins, [n_bins-1] overflow */
  uint64_t hist[];
};

btf_metrics_acc_t *btf_metrics_acc_new(double median_x)
{
  if (!(median_x > 0) || !isfinite(median_x)) return NULL;
  int n_log = (int)ceil(HIST_DECADES * log(10.0) / log(HIST_STEP));
  int n_bins = n_log + 2;
  btf_metrics_acc_t *a = calloc(1, sizeof *a + (size_t)n_bins * sizeof a->hist[0]);
  if (!a) return NULL;
  a->s.eps = 1e-3 * median_x;
  a->s.tm_scale = 1 / (4 * median_x);
  a->median_x = median_x;
  a->inv_log_step = 1 / log(HIST_STEP);
  a->n_bins = n_bins;
  return a;
}

void btf_metrics_acc_add(btf_metrics_acc_t *a, const float *x, const float *xh, size_t n)
{
  if (!a || !x || !xh) return;
  accumulate(&a->s, x, xh, n, NULL, NULL, a->hist, a->n_bins, a->inv_log_step);
}

/* Value the histogram assigns to rank k (0-based) among the binned entries. */
static double hist_rank(const btf_metrics_acc_t *a, uint64_t k)
{
  uint64_t cum = 0;
  for (int b = 0; b < a->n_bins; b++) {
    cum += a->hist[b];
    if (cum > k) {
      if (b == 0) return 0;
      if (b == a->n_bins - 1) return INFINITY; /* r >= 1e10: off the scale */
      /* bin b covers [LO step^(b-1), LO step^b): its geometric centre */
      return HIST_LO * exp((b - 0.5) / a->inv_log_step);
    }
  }
  return NAN;
}

void btf_metrics_acc_finish(btf_metrics_acc_t *a, btf_metrics_t *m)
{
  if (!a) {
    if (m) metrics_nan(m);
    return;
  }
  if (m) {
    uint64_t nb = a->s.n - a->s.n_nonfinite; /* entries in the histogram */
    double mr = NAN;
    if (nb) mr = 0.5 * (hist_rank(a, (nb - 1) / 2) + hist_rank(a, nb / 2));
    finish_sums(&a->s, a->median_x, mr, m);
  }
  free(a);
}
