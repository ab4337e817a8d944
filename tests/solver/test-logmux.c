/* test-logmux.c — the log-basis fit to multiplexed sums (solver/logmux.c).
 *
 * A hand-made log basis: n_lv = N_VIEW x N_LED rows, U orthonormal (a
 * Householder QR of a random matrix), ref per row. Truth x = (ref + eps)
 * exp(U z) - eps for known z, measurements y_i = sum of K LEDs of one view,
 * all computed here in double. Checks:
 *  - noise-free, lambda ~ 0: every row (measured or not, the model is exact
 *    in span) is recovered to 1e-4 relative, also with ref spanning 1e7;
 *  - with noise and lambda > 0: the result is a minimum of the objective as
 *    written in logmux.c, evaluated independently here (z from the output
 *    by the log map, every +-h coordinate step is no lower);
 *  - the posterior variance (opts.logvar): against the Laplace covariance
 *    lambda^2 (J^T J + lambda^2 S^-2)^-1 built here from a central-difference
 *    Jacobian of the residuals at the fit, row by row; measured rows below
 *    unmeasured ones on average; 0 everywhere at lambda 0;
 *  - the texel-batched Jacobian and float32 posterior product (the default)
 *    against the reference path (opts.reference_path: per-texel loop,
 *    float64 triangular solve): the same fit and variance to 1e-5, with
 *    texels that stop at different passes;
 *  - btf_logmux_var_lowrank: an exactly rank-3 matrix is recovered at r 3
 *    to 1e-4 of its largest entry, r 2 leaves the third singular value's
 *    share (checked against the SVD computed here by LAPACK), and bad
 *    ranks and a NaN are refused;
 *  - btf_logmux_shrink at gamma 1.5 against the minimiser of the mean
 *    squared relative error over log-normal samples (sum 1/x / sum 1/x^2),
 *    and its edge cases (gamma 0, v 0, v huge -> 0, in place);
 *  - the camera's noise floor (rows.noise): the fit is a minimum of the
 *    objective with that floor, and beats the fit at eps W against the
 *    truth (0.059 against 0.085);
 *  - stability: every row masked (the prior: x = ref), a NaN measurement
 *    (weight 0: the same result as masking it), fewer rows than d at lambda
 *    0 (finite, fits the rows), all-zero measurements (finite, >= 0), the
 *    cap (entries above it clamped, counted), and bad arguments.
 */
#include "check.h"
#include "solver/solver.h"

#include <lapacke.h>
#include <stdlib.h>
#include <string.h>

#define N_VIEW 6
#define N_LED 12
#define N_LV (N_VIEW * N_LED)
#define D 5
#define N_TX 4
#define K 4

static uint64_t rng = 0x2545f4914f6cdd1dull;
#include "rng.h"

typedef struct {
  btf_logbasis_t lb;
  double z[D * N_TX]; /* d x n_tx */
  double x[N_LV * N_TX];
  int m, ptr[400], lv[400 * K];
  float w[400 * K];
} prob_t;

static void make_basis(prob_t *p, double ref_lo, double ref_hi)
{
  double A[N_LV * D], tau[D];
  for (int i = 0; i < N_LV * D; i++) A[i] = nrand();
  LAPACKE_dgeqrf(LAPACK_ROW_MAJOR, N_LV, D, A, D, tau);
  LAPACKE_dorgqr(LAPACK_ROW_MAJOR, N_LV, D, D, A, D, tau);
  p->lb.n_lv = N_LV;
  p->lb.d = D;
  p->lb.U = malloc(sizeof(float) * N_LV * D);
  p->lb.sigma = malloc(sizeof(float) * D);
  p->lb.ref = malloc(sizeof(float) * N_LV);
  for (int i = 0; i < N_LV * D; i++) p->lb.U[i] = (float)A[i];
  for (int k = 0; k < D; k++) p->lb.sigma[k] = (float)(8.0 / (k + 1));
  for (int l = 0; l < N_LV; l++) p->lb.ref[l] = (float)(ref_lo * pow(ref_hi / ref_lo, urand()));
  p->lb.eps = 1e-3 * ref_lo;
}

/* truth from z (scale s per coefficient), in double from the float basis */
static void make_truth(prob_t *p, double s)
{
  for (int i = 0; i < D * N_TX; i++) p->z[i] = s * nrand();
  for (int l = 0; l < N_LV; l++)
    for (int j = 0; j < N_TX; j++) {
      double v = 0;
      for (int k = 0; k < D; k++) v += (double)p->lb.U[l * D + k] * p->z[k * N_TX + j];
      p->x[l * N_TX + j] = ((double)p->lb.ref[l] + p->lb.eps) * exp(v) - p->lb.eps;
    }
}

/* m rows, each K distinct LEDs of a random view */
static void make_rows(prob_t *p, int m)
{
  p->m = m;
  int q = 0;
  for (int i = 0; i < m; i++) {
    p->ptr[i] = q;
    int v = (int)(urand() * N_VIEW), used[N_LED] = {0};
    for (int k = 0; k < K; k++) {
      int led;
      do led = (int)(urand() * N_LED); while (used[led]);
      used[led] = 1;
      p->lv[q] = v * N_LED + led;
      p->w[q++] = 1;
    }
  }
  p->ptr[m] = q;
}

static void measure(const prob_t *p, double noise, float *Y)
{
  for (int i = 0; i < p->m; i++)
    for (int j = 0; j < N_TX; j++) {
      double y = 0;
      for (int q = p->ptr[i]; q < p->ptr[i + 1]; q++) y += p->w[q] * p->x[p->lv[q] * N_TX + j];
      Y[i * N_TX + j] = (float)(y * (1 + noise * nrand()));
    }
}

static btf_logmux_rows_t rows_of(const prob_t *p)
{
  return (btf_logmux_rows_t){p->m, p->ptr, p->lv, p->w, NULL};
}

static double max_rel(const prob_t *p, const float *Bh)
{
  double e = 0;
  for (int i = 0; i < N_LV * N_TX; i++)
    e = fmax(e, fabs(Bh[i] - p->x[i]) / fmax(p->x[i], p->lb.eps));
  return e;
}

static void free_prob(prob_t *p)
{
  btf_logbasis_free(&p->lb);
}

/* which residual the fits below use (opts.log_resid) */
static int g_log;
/* the rows' noise floors (btf_logmux_rows_t.noise; NULL: none) */
static const float *g_noise;

/* residuals of texel j, written out: r_i(z) = (y_i - yh_i(z)) / max(y_i,
 * ey), or with g_log ln(max(y_i, 0) + eps W_i) - ln(yh_i(z) + eps W_i), W_i
 * the row's weight sum */
static void residuals(const prob_t *p, const float *Y, const double *z, int j, double ey,
                      double *r)
{
  for (int i = 0; i < p->m; i++) {
    double yh = 0, W = 0;
    for (int q = p->ptr[i]; q < p->ptr[i + 1]; q++) {
      W += p->w[q];
      int l = p->lv[q];
      double v = 0;
      for (int k = 0; k < D; k++) v += (double)p->lb.U[l * D + k] * z[k];
      yh += p->w[q] * (((double)p->lb.ref[l] + p->lb.eps) * exp(v) - p->lb.eps);
    }
    double y = Y[i * N_TX + j];
    const double fl = g_noise && g_noise[i] > p->lb.eps * W ? g_noise[i] : p->lb.eps * W;
    r[i] = g_log ? log(fmax(y, 0) + fl) - log(yh - p->lb.eps * W + fl) : (y - yh) / fmax(y, ey);
  }
}

/* the objective of logmux.c at z (d x n_tx), written out independently */
static double objective(const prob_t *p, const float *Y, const btf_logmux_opts_t *o,
                        const double *z, int j, double ey)
{
  double f = 0, sn = o->prior_n > 0 ? sqrt(o->prior_n) : 1, r[400];
  for (int k = 0; k < D; k++) {
    double s = p->lb.sigma[k] / sn;
    f += o->lambda * o->lambda * z[k] * z[k] / (s * s);
  }
  residuals(p, Y, z, j, ey, r);
  for (int i = 0; i < p->m; i++) f += r[i] * r[i];
  return f;
}

static void test_exact(double ref_lo, double ref_hi, const char *what)
{
  prob_t p = {0};
  make_basis(&p, ref_lo, ref_hi);
  make_truth(&p, 0.6);
  make_rows(&p, 60);
  float Y[60 * N_TX], Bh[N_LV * N_TX];
  measure(&p, 0, Y);
  btf_logmux_opts_t o;
  btf_logmux_opts_default(&o);
  o.log_resid = g_log;
  o.lambda = 1e-7;
  o.cap = 1e9;
  o.tol = 1e-14;
  o.max_iter = 200;
  btf_logmux_rows_t r = rows_of(&p);
  btf_logmux_info_t info;
  btf_error_t err = {0};
  int rc = btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &o, Bh, &info, &err);
  CHECK_MSG(rc == 0, "%s: %s", what, err.msg);
  double e = max_rel(&p, Bh);
  CHECK_MSG(e < 1e-4, "%s: in-span recovery, max relative error %.3g (every row, unmeasured "
            "ones too)", what, e);
  CHECK(info.n_clamped == 0);
  fprintf(stderr, "%s: exact recovery max rel %.3g, iterations mean %.1f max %d\n", what, e,
          info.iters_mean, info.iters_max);
  free_prob(&p);
}

/* The noisy problem of test_minimum and test_posterior: 40 rows, 3% noise,
 * lambda 0.05 over 16 training columns, fitted to convergence into Bh. */
#define NOISY_M 40
static void noisy_fit(prob_t *p, float *Y, float *Bh, btf_logmux_opts_t *o, float *logvar)
{
  make_basis(p, 0.05, 50);
  make_truth(p, 0.5);
  make_rows(p, NOISY_M);
  measure(p, 0.03, Y);
  btf_logmux_opts_default(o);
  o->log_resid = g_log;
  o->lambda = 0.05;
  o->prior_n = 16;
  o->cap = 1e9;
  o->tol = 1e-13;
  o->max_iter = 300;
  o->logvar = logvar;
  btf_logmux_rows_t r = rows_of(p);
  btf_error_t err = {0};
  CHECK(btf_logbasis_fit_mux(&p->lb, &r, Y, NULL, N_TX, o, Bh, NULL, &err) == 0);
}

/* z of texel j from the output, by the log map (U is orthonormal) */
static void z_of(const prob_t *p, const float *Bh, int j, double *z)
{
  for (int k = 0; k < D; k++) {
    double s = 0;
    for (int l = 0; l < N_LV; l++)
      s += (double)p->lb.U[l * D + k] *
           log(((double)Bh[l * N_TX + j] + p->lb.eps) / ((double)p->lb.ref[l] + p->lb.eps));
    z[k] = s;
  }
}

static void test_minimum(void)
{
  prob_t p = {0};
  float Y[NOISY_M * N_TX], Bh[N_LV * N_TX];
  btf_logmux_opts_t o;
  noisy_fit(&p, Y, Bh, &o, NULL);
  /* ey as logmux.c: floor_rel * median of the measurements */
  float tmp[NOISY_M * N_TX];
  memcpy(tmp, Y, sizeof tmp);
  double ey = o.floor_rel * btf_median_f(tmp, NOISY_M * N_TX);
  for (int j = 0; j < N_TX; j++) {
    double z[D];
    z_of(&p, Bh, j, z);
    double f0 = objective(&p, Y, &o, z, j, ey), worst = INFINITY;
    for (int k = 0; k < D; k++)
      for (int sg = -1; sg <= 1; sg += 2) {
        double zz[D];
        memcpy(zz, z, sizeof zz);
        zz[k] += sg * 1e-3;
        worst = fmin(worst, objective(&p, Y, &o, zz, j, ey) - f0);
      }
    /* float32 output perturbs z by ~1e-7; a 1e-3 step off a minimum
     * raises f by ~1e-6 f'' */
    CHECK_MSG(worst > -1e-7 * fmax(f0, 1), "texel %d: a coordinate step lowers f by %.3g "
              "(f %.6g): not a minimum", j, -worst, f0);
    double zerr = 0;
    for (int k = 0; k < D; k++) zerr = fmax(zerr, fabs(z[k] - p.z[k * N_TX + j]));
    CHECK_MSG(zerr < 0.3, "texel %d: 3%% noise moved z by %.3g", j, zerr);
  }
  free_prob(&p);
}

/* The camera's noise floor (rows.noise, the log residual's floor max(eps W,
 * noise)): ref over four decades, readings with additive noise of SD s =
 * 0.01, the darkest sums' own size (measured: 8 of 160 below 3 s). The fit with the floor is a minimum of the objective
 * written out here with that floor, and it recovers the truth better than
 * the fit at eps W, where a dark reading's noise costs ln(s / eps W). */
static void test_noise_floor(void)
{
  prob_t p = {0};
  make_basis(&p, 1e-3, 10);
  make_truth(&p, 0.5);
  make_rows(&p, NOISY_M);
  float Y[NOISY_M * N_TX], Bh[N_LV * N_TX], B0[N_LV * N_TX], nz[NOISY_M];
  const double s = 0.01;
  measure(&p, 0, Y);
  int dark = 0;
  for (int i = 0; i < NOISY_M * N_TX; i++) {
    dark += Y[i] < 3 * s;
    Y[i] += (float)(s * nrand());
  }
  for (int i = 0; i < NOISY_M; i++) nz[i] = (float)s;
  btf_logmux_opts_t o;
  btf_logmux_opts_default(&o);
  o.log_resid = 1;
  o.lambda = 0.05;
  o.prior_n = 16;
  o.cap = 1e9;
  o.tol = 1e-13;
  o.max_iter = 300;
  btf_logmux_rows_t r = rows_of(&p);
  btf_error_t err = {0};
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &o, B0, NULL, &err) == 0);
  r.noise = nz;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &o, Bh, NULL, &err) == 0);
  const int was_log = g_log;
  g_log = 1, g_noise = nz;
  for (int j = 0; j < N_TX; j++) {
    double z[D];
    z_of(&p, Bh, j, z);
    double f0 = objective(&p, Y, &o, z, j, 0), worst = INFINITY;
    for (int k = 0; k < D; k++)
      for (int sg = -1; sg <= 1; sg += 2) {
        double zz[D];
        memcpy(zz, z, sizeof zz);
        zz[k] += sg * 1e-3;
        worst = fmin(worst, objective(&p, Y, &o, zz, j, 0) - f0);
      }
    CHECK_MSG(worst > -1e-7 * fmax(f0, 1), "noise floor, texel %d: a coordinate step lowers f "
              "by %.3g (f %.6g): not a minimum", j, -worst, f0);
  }
  g_log = was_log, g_noise = NULL;
  double e0 = 0, e1 = 0;
  for (int i = 0; i < N_LV * N_TX; i++) {
    const double t = log(p.x[i] + p.lb.eps);
    e0 += pow(log(B0[i] + p.lb.eps) - t, 2);
    e1 += pow(log(Bh[i] + p.lb.eps) - t, 2);
  }
  e0 = sqrt(e0 / (N_LV * N_TX)), e1 = sqrt(e1 / (N_LV * N_TX));
  fprintf(stderr, "noise floor: %d of %d readings below 3 SD; log error over every row %.4f "
          "at eps W, %.4f with the floor\n", dark, NOISY_M * N_TX, e0, e1);
  CHECK_MSG(dark > 0, "no reading near the noise: the test tests nothing");
  CHECK_MSG(e1 < 0.9 * e0, "with the floor %.4f, at eps W %.4f", e1, e0);
  free_prob(&p);
}

static void test_stability(void)
{
  prob_t p = {0};
  make_basis(&p, 0.1, 10);
  make_truth(&p, 0.5);
  make_rows(&p, 30);
  float Y[30 * N_TX], Bh[N_LV * N_TX], Bh2[N_LV * N_TX];
  uint8_t mask[30 * N_TX];
  measure(&p, 0, Y);
  btf_logmux_opts_t o;
  btf_logmux_opts_default(&o);
  o.cap = 1e6;
  btf_logmux_rows_t r = rows_of(&p);
  btf_logmux_info_t info;
  btf_error_t err = {0};

  /* every measurement masked: the prior's answer, x = ref */
  memset(mask, 0, sizeof mask);
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, mask, N_TX, &o, Bh, &info, &err) == 0);
  double e = 0;
  for (int l = 0; l < N_LV; l++)
    for (int j = 0; j < N_TX; j++)
      e = fmax(e, fabs(Bh[l * N_TX + j] - p.lb.ref[l]) / p.lb.ref[l]);
  CHECK_MSG(e < 1e-6, "all masked: %.3g from the per-row reference", e);

  /* a NaN measurement weighs 0: the same as masking it */
  memset(mask, 1, sizeof mask);
  float Yn[30 * N_TX];
  memcpy(Yn, Y, sizeof Y);
  Yn[7 * N_TX + 2] = NAN;
  mask[7 * N_TX + 2] = 0;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, mask, N_TX, &o, Bh, NULL, &err) == 0);
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Yn, NULL, N_TX, &o, Bh2, NULL, &err) == 0);
  CHECK(memcmp(Bh, Bh2, sizeof Bh) == 0);

  /* fewer rows than d, lambda 0: finite, and the rows are fitted */
  prob_t q = {0};
  make_basis(&q, 0.1, 10);
  make_truth(&q, 0.5);
  make_rows(&q, 2);
  float Yq[2 * N_TX], Bq[N_LV * N_TX];
  measure(&q, 0, Yq);
  btf_logmux_rows_t rq = rows_of(&q);
  btf_logmux_opts_t o0 = o;
  o0.lambda = 0;
  o0.tol = 1e-14;
  o0.max_iter = 200;
  CHECK(btf_logbasis_fit_mux(&q.lb, &rq, Yq, NULL, N_TX, &o0, Bq, &info, &err) == 0);
  int fin = 1;
  for (int i = 0; i < N_LV * N_TX; i++) fin &= isfinite(Bq[i]) && Bq[i] >= 0;
  CHECK(fin);
  double fit = 0;
  for (int i = 0; i < 2; i++)
    for (int j = 0; j < N_TX; j++) {
      double yh = 0;
      for (int t = q.ptr[i]; t < q.ptr[i + 1]; t++) yh += Bq[q.lv[t] * N_TX + j];
      fit = fmax(fit, fabs(yh - Yq[i * N_TX + j]) / Yq[i * N_TX + j]);
    }
  CHECK_MSG(fit < 1e-3, "m 2 < d %d at lambda 0: rows fitted to %.3g", D, fit);
  free_prob(&q);

  /* all-dark measurements: finite, non-negative (pushed to the lower clamp) */
  float Z[30 * N_TX] = {0};
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Z, NULL, N_TX, &o, Bh, &info, &err) == 0);
  fin = 1;
  for (int i = 0; i < N_LV * N_TX; i++) fin &= isfinite(Bh[i]) && Bh[i] >= 0;
  CHECK(fin);

  /* the cap: truth far above it is clamped and counted */
  btf_logmux_opts_t oc = o;
  oc.cap = 0.5;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &oc, Bh, &info, &err) == 0);
  float mx = 0;
  for (int i = 0; i < N_LV * N_TX; i++) mx = fmaxf(mx, Bh[i]);
  CHECK_MSG(mx <= 0.5f * (1 + 1e-6f), "cap 0.5, max %g", mx);
  CHECK(info.n_clamped > 0);

  /* bad arguments */
  oc.cap = 0;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &oc, Bh, NULL, &err) == BTF_EINVAL);
  oc = o;
  oc.lambda = -1;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &oc, Bh, NULL, &err) == BTF_EINVAL);
  int save = p.lv[3];
  p.lv[3] = N_LV;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &o, Bh, NULL, &err) == BTF_EINVAL);
  p.lv[3] = save;
  int sp = p.ptr[5];
  p.ptr[5] = p.ptr[4] - 1;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &o, Bh, NULL, &err) == BTF_EINVAL);
  p.ptr[5] = sp;
  p.lb.sigma[2] = 0;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &o, Bh, NULL, &err) == BTF_ENUMERIC);
  free_prob(&p);
}

static void test_posterior(void)
{
  enum { M = NOISY_M };
  prob_t p = {0};
  float Y[M * N_TX], Bh[N_LV * N_TX], lv[N_LV * N_TX];
  btf_logmux_opts_t o;
  noisy_fit(&p, Y, Bh, &o, lv);
  btf_logmux_rows_t r = rows_of(&p);
  btf_error_t err = {0};
  float tmp[M * N_TX];
  memcpy(tmp, Y, sizeof tmp);
  double ey = o.floor_rel * btf_median_f(tmp, M * N_TX), worst = 0;
  int measured[N_LV] = {0};
  for (int q = 0; q < p.ptr[M]; q++) measured[p.lv[q]] = 1;
  double sum_meas = 0, sum_un = 0;
  int n_meas = 0, n_un = 0;
  for (int j = 0; j < N_TX; j++) {
    double z[D], J[M * D], r0[M], r1[M], H[D * D] = {0};
    z_of(&p, Bh, j, z);
    for (int k = 0; k < D; k++) {
      double zp[D], zm[D], h = 1e-6;
      memcpy(zp, z, sizeof zp);
      memcpy(zm, z, sizeof zm);
      zp[k] += h;
      zm[k] -= h;
      residuals(&p, Y, zp, j, ey, r0);
      residuals(&p, Y, zm, j, ey, r1);
      for (int i = 0; i < M; i++) J[i * D + k] = (r0[i] - r1[i]) / (2 * h);
    }
    for (int a = 0; a < D; a++)
      for (int b = 0; b < D; b++)
        for (int i = 0; i < M; i++) H[a * D + b] += J[i * D + a] * J[i * D + b];
    for (int k = 0; k < D; k++) {
      double s = p.lb.sigma[k] / sqrt(o.prior_n);
      H[k * D + k] += o.lambda * o.lambda / (s * s);
    }
    CHECK(LAPACKE_dpotrf(LAPACK_ROW_MAJOR, 'L', D, H, D) == 0);
    CHECK(LAPACKE_dpotri(LAPACK_ROW_MAJOR, 'L', D, H, D) == 0);
    for (int a = 0; a < D; a++)
      for (int b = a + 1; b < D; b++) H[a * D + b] = H[b * D + a];
    for (int l = 0; l < N_LV; l++) {
      double v = 0;
      for (int a = 0; a < D; a++)
        for (int b = 0; b < D; b++)
          v += (double)p.lb.U[l * D + a] * H[a * D + b] * p.lb.U[l * D + b];
      v *= o.lambda * o.lambda;
      double got = lv[l * N_TX + j];
      worst = fmax(worst, fabs(got - v) / v);
      if (measured[l]) sum_meas += got, n_meas++;
      else sum_un += got, n_un++;
    }
  }
  CHECK_MSG(worst < 1e-3, "posterior variance off the Laplace covariance by %.3g (relative)",
            worst);
  CHECK_MSG(n_meas > 0 && n_un > 0 && sum_meas / n_meas < sum_un / n_un,
            "measured rows' mean variance %.4g not below the unmeasured rows' %.4g",
            sum_meas / n_meas, sum_un / n_un);
  fprintf(stderr, "posterior: variance within %.2g of the Laplace covariance; mean %.4g on "
          "measured rows, %.4g on unmeasured ones\n", worst, sum_meas / n_meas, sum_un / n_un);
  /* lambda 0: no noise model, no posterior spread */
  o.lambda = 0;
  for (int e = 0; e < N_LV * N_TX; e++) lv[e] = -1;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &o, Bh, NULL, &err) == 0);
  int zero = 1;
  for (int e = 0; e < N_LV * N_TX; e++) zero &= lv[e] == 0;
  CHECK_MSG(zero, "lambda 0: logvar not all 0");
  free_prob(&p);
}

static void test_batched(void)
{
  enum { M = NOISY_M };
  prob_t p = {0};
  float Y[M * N_TX], B1[N_LV * N_TX], B2[N_LV * N_TX], v1[N_LV * N_TX], v2[N_LV * N_TX];
  btf_logmux_opts_t o;
  noisy_fit(&p, Y, B1, &o, v1);
  btf_logmux_rows_t r = rows_of(&p);
  btf_error_t err = {0};
  btf_logmux_info_t i1, i2;
  /* texel 0 pinned to its prior (all its rows masked): it stops passes
   * before the others, so batches shrink as they go */
  uint8_t mask[M * N_TX];
  for (int e = 0; e < M * N_TX; e++) mask[e] = e % N_TX != 0;
  o.logvar = v1;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, mask, N_TX, &o, B1, &i1, &err) == 0);
  o.logvar = v2;
  o.reference_path = 1;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, mask, N_TX, &o, B2, &i2, &err) == 0);
  double db = 0, dv = 0;
  for (int e = 0; e < N_LV * N_TX; e++) {
    db = fmax(db, fabs(B1[e] - B2[e]) / fmax(fabs(B2[e]), 1e-30));
    dv = fmax(dv, fabs(v1[e] - v2[e]) / fmax(fabs(v2[e]), 1e-30));
  }
  CHECK_MSG(db < 1e-5 && dv < 1e-5, "batched against the reference path: fit %.3g, variance "
            "%.3g apart (relative)", db, dv);
  /* at tol 1e-13 the last digits decide when a texel stops: a pass or
   * two apart (log residuals measured 7 against 9; the fits above agree) */
  CHECK_MSG(abs(i1.iters_max - i2.iters_max) <= 2, "iterations max %d (batched) against %d",
            i1.iters_max, i2.iters_max);
  CHECK_MSG(i1.iters_max > 4, "iterations: max %d, mean %.1f: the texels should stop at "
            "different passes", i1.iters_max, i1.iters_mean);
  fprintf(stderr, "batched path: fit within %.2g, variance within %.2g of the reference "
          "path (iterations mean %.1f, max %d)\n", db, dv, i1.iters_mean, i1.iters_max);
  free_prob(&p);
}

static void test_lowrank(void)
{
  enum { NL = 60, NT = 40 };
  static float V[NL * NT], A[NL * 3], B[3 * NT], W[NL * NT];
  double F[3][NL + NT];
  for (int k = 0; k < 3; k++)
    for (int i = 0; i < NL + NT; i++) F[k][i] = urand() * (k == 0 ? 1 : k == 1 ? 0.3 : 0.05);
  for (int l = 0; l < NL; l++)
    for (int j = 0; j < NT; j++) {
      double v = 0;
      for (int k = 0; k < 3; k++) v += F[k][l] * F[k][NL + j];
      V[l * NT + j] = (float)v;
    }
  btf_error_t err = {0};
  float vmax = 0;
  for (int e = 0; e < NL * NT; e++) vmax = fmaxf(vmax, V[e]);
  CHECK(btf_logmux_var_lowrank(V, NL, NT, 3, A, B, &err) == 0);
  double worst = 0;
  for (int l = 0; l < NL; l++)
    for (int j = 0; j < NT; j++) {
      double v = 0;
      for (int k = 0; k < 3; k++) v += (double)A[l * 3 + k] * B[k * NT + j];
      worst = fmax(worst, fabs(v - V[l * NT + j]));
    }
  CHECK_MSG(worst < 1e-4 * vmax, "rank 3 of a rank-3 matrix: off by %.3g (max entry %g)", worst,
            vmax);
  /* rank 2: the Frobenius residual is the third singular value (Eckart-Young) */
  CHECK(btf_logmux_var_lowrank(V, NL, NT, 2, A, B, &err) == 0);
  double res2 = 0;
  for (int l = 0; l < NL; l++)
    for (int j = 0; j < NT; j++) {
      double v = 0;
      for (int k = 0; k < 2; k++) v += (double)A[l * 2 + k] * B[k * NT + j];
      res2 += (v - V[l * NT + j]) * (v - V[l * NT + j]);
    }
  static float S[NT], Us[NL * NT], VTs[NT * NT];
  memcpy(W, V, sizeof W);
  CHECK(LAPACKE_sgesdd(LAPACK_ROW_MAJOR, 'S', NL, NT, W, NT, S, Us, NT, VTs, NT) == 0);
  CHECK_MSG(fabs(sqrt(res2) - S[2]) < 1e-3 * S[0] + 1e-2 * S[2], "rank 2: residual %.6g, third "
            "singular value %.6g", sqrt(res2), (double)S[2]);
  fprintf(stderr, "low-rank variance: rank 3 within %.2g, rank-2 residual %.5g against sigma_3 "
          "%.5g\n", worst, sqrt(res2), (double)S[2]);
  CHECK(btf_logmux_var_lowrank(V, NL, NT, 0, A, B, &err) == BTF_EINVAL);
  CHECK(btf_logmux_var_lowrank(V, NL, NT, NT + 1, A, B, &err) == BTF_EINVAL);
  V[7] = NAN;
  CHECK(btf_logmux_var_lowrank(V, NL, NT, 2, A, B, &err) == BTF_EINVAL);
}

static void test_shrink(void)
{
  /* x + eps log-normal with mean mu and variance v of its log: the minimiser
   * of sum ((xh - x) / x)^2 over samples is sum(1/x) / sum(1/x^2). */
  btf_logbasis_t lb = {0};
  lb.eps = 1e-9; /* x itself log-normal (the metric's floor is not modelled here) */
  const double mu = log(0.2), vs[] = {0.01, 0.1, 0.5, 1.0};
  for (int t = 0; t < 4; t++) {
    double s1 = 0, s2 = 0;
    const int n = 400000;
    for (int i = 0; i < n; i++) {
      double x = exp(mu + sqrt(vs[t]) * nrand()) - lb.eps;
      x = fmax(x, 1e-12);
      s1 += 1 / x;
      s2 += 1 / (x * x);
    }
    double want = s1 / s2;
    float bh = (float)(exp(mu) - lb.eps), v = (float)vs[t], got;
    btf_logmux_shrink(&lb, &bh, &v, 1, 1.5, &got);
    /* Monte Carlo: the ratio's spread grows as exp(2v); 400k samples */
    CHECK_MSG(fabs(got / want - 1) < 0.02 + 0.03 * vs[t], "v %g: shrink %.5g, sample minimiser "
              "%.5g", vs[t], (double)got, want);
    fprintf(stderr, "shrink v %g: %.5g against the sample minimiser %.5g (MAP %.5g)\n", vs[t],
            (double)got, want, (double)bh);
  }
  float b[4] = {0.5f, 0.5f, 0.5f, 0.f}, v[4] = {0.2f, 0.f, 1e4f, 0.3f}, x[4];
  btf_logmux_shrink(&lb, b, v, 4, 0, x);
  CHECK(memcmp(b, x, sizeof x) == 0); /* gamma 0: the MAP */
  btf_logmux_shrink(&lb, b, v, 4, 1.5, b); /* in place */
  CHECK(b[0] < 0.5f && b[0] > 0);
  CHECK(b[1] == 0.5f); /* v 0: unchanged */
  CHECK(b[2] == 0.f);  /* v huge: down to 0, never below */
  CHECK(b[3] == 0.f);  /* 0 stays 0 */
  /* a NaN never turns into a number: a NaN entry stays NaN, a NaN variance
   * leaves the entry as it is */
  float bn[2] = {NAN, 0.3f}, vn[2] = {0.5f, NAN}, xn[2];
  btf_logmux_shrink(&lb, bn, vn, 2, 1.5, xn);
  CHECK(isnan(xn[0]));
  CHECK(xn[1] == 0.3f);
}

/* Single LEDs with log residuals: every row is ln t_i = ln(ref_l + eps) +
 * u_l z, linear in z, so the fit must equal the regularised least squares
 * (U_s^T U_s + lambda^2 S^-2) z = U_s^T (ln t - ln(ref + eps)), solved here
 * by LAPACK in double: paradigm 3's log-space fit. Noisy data, a reading
 * below 0 (read as the floor eps), rows with weight 2 (W = 2). */
static void test_single_led(void)
{
  enum { M = 30 };
  prob_t p = {0};
  make_basis(&p, 0.05, 50);
  make_truth(&p, 0.4);
  p.m = M;
  for (int i = 0; i < M; i++) {
    p.ptr[i] = i;
    p.lv[i] = (i * 7) % N_LV;
    p.w[i] = i % 3 == 0 ? 2.f : 1.f;
  }
  p.ptr[M] = M;
  float Y[M * N_TX], Bh[N_LV * N_TX];
  measure(&p, 0.05, Y);
  Y[4 * N_TX + 1] = -0.01f;
  btf_logmux_opts_t o;
  btf_logmux_opts_default(&o);
  CHECK_MSG(o.log_resid == 1, "log residuals are the default");
  o.lambda = 0.1;
  o.prior_n = 9;
  o.cap = 1e9;
  o.tol = 1e-14;
  o.max_iter = 100;
  float coef[D * N_TX];
  o.coef = coef;
  btf_logmux_rows_t r = rows_of(&p);
  btf_error_t err = {0};
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &o, Bh, NULL, &err) == 0);
  double worst = 0;
  for (int j = 0; j < N_TX; j++) {
    double G[D * D] = {0}, h[D] = {0};
    for (int i = 0; i < M; i++) {
      int l = p.lv[i];
      double W = p.w[i], t = log(fmax(Y[i * N_TX + j], 0) + p.lb.eps * W);
      double b = t - log(W * ((double)p.lb.ref[l] + p.lb.eps));
      for (int a = 0; a < D; a++) {
        h[a] += p.lb.U[l * D + a] * b;
        for (int c = 0; c < D; c++) G[a * D + c] += p.lb.U[l * D + a] * p.lb.U[l * D + c];
      }
    }
    for (int k = 0; k < D; k++) {
      double s = p.lb.sigma[k] / 3.0;
      G[k * D + k] += o.lambda * o.lambda / (s * s);
    }
    CHECK(LAPACKE_dposv(LAPACK_ROW_MAJOR, 'U', D, 1, G, D, h, 1) == 0);
    for (int k = 0; k < D; k++) {
      worst = fmax(worst, fabs(coef[k * N_TX + j] - h[k]) / fmax(fabs(h[k]), 1e-3));
    }
  }
  CHECK_MSG(worst < 1e-5, "single LEDs, log residuals: z off the log-space least squares by "
            "%.3g", worst);
  fprintf(stderr, "single LEDs: log residual fit = log-space least squares within %.2g\n",
          worst);
  /* negative weights have no log residual */
  p.w[3] = -1;
  CHECK(btf_logbasis_fit_mux(&p.lb, &r, Y, NULL, N_TX, &o, Bh, NULL, &err) == BTF_EINVAL);
  free_prob(&p);
}

int main(void)
{
  test_single_led();
  for (g_log = 0; g_log <= 1; g_log++) {
    fprintf(stderr, "-- %s residuals\n", g_log ? "log" : "relative");
    test_exact(0.1, 10, "ref 1e2");
    test_exact(1e-4, 1e3, "ref 1e7");
    test_minimum();
    test_posterior();
    test_batched();
  }
  test_lowrank();
  test_shrink();
  test_stability();
  test_noise_floor();
  return check_result("logmux");
}
