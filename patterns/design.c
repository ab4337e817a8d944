/* design.c — the expected error of a selection (patterns.h "expected
 * error"), and the camera noise of a schedule's rows it takes.
 *
 * The figure is the mean squared error of the linearised MAP fit, bias and
 * variance, written out for the rows a selection gives. Formed as: J (m x
 * d) the rows; M = JᵀJ + λ² S⁻² factored by Cholesky (dpotrf, float64)
 * and inverted (dpotri: X = M⁻¹); G = UᵀU / n_lv by DSYRK over the basis;
 * then T = J X, ms_noise = sum_r ν_r² (T G Tᵀ)_rr and ms_prior = λ⁴ sum_k
 * s_k⁻² (X G X)_kk. Cost n_lv d² + m d² + d³: 0.5 Gflop at `small` (d 128,
 * n_lv 26,136), under a second; at `paper` (d 1024) the n_lv d² term is 27
 * Gflop, and G could be taken once per basis.
 *
 * Why X explicitly: the traces need M⁻¹ from both sides; d is at most a
 * few thousand and M is symmetric positive definite once λ > 0, so the
 * inverse from its factor costs d³ and loses nothing the traces keep
 * (their relative error is ~ κ(M) 1e-16). A failed factorisation (λ = 0
 * and rows that do not span) is the undetermined case: +Inf. */
#include "patterns/patterns.h"
#include "model/model.h"

#include <cblas.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Row of sample (rot, pat) for camera cam: sum_l P_l g_l u_l / y0. */
static void log_row(const btf_rig_t *rig, const float *U, int d, const float *gain,
                    const btf_code_t *code, int rot, int pat, int cam, double *row)
{
  const float *p = code->P + (size_t)pat * code->n_led;
  double y0 = 0;
  memset(row, 0, sizeof(double) * d);
  for (int l = 0; l < rig->n_led; l++) {
    if (p[l] == 0.0f) continue;
    const size_t lv = (size_t)btf_rig_lv(rig, rot, cam, l);
    const double w = (double)p[l] * (gain ? (double)gain[lv] : 1.0);
    const float *u = U + lv * d;
    for (int k = 0; k < d; k++) row[k] += w * u[k];
    y0 += w;
  }
  if (gain && y0 > 0)
    for (int k = 0; k < d; k++) row[k] /= y0;
}

int btf_expected_error(const btf_rig_t *rig, const float *U, const float *sigma, int d,
                       double prior_n, const float *lv_gain, const btf_code_t *code,
                       const btf_sample_t *s, int n_s, const double *row_sd, double noise_sd,
                       double fit_lambda, btf_expected_t *out, btf_error_t *err)
{
  if (!rig || !U || !sigma || !code || !code->P || !s || !out || d < 1 || n_s < 1)
    return btf_error_set(err, BTF_EINVAL, "expected error: NULL input or empty sizes");
  if (code->n_led != rig->n_led)
    return btf_error_set(err, BTF_EMISMATCH, "expected error: code has %d LEDs, rig %d",
                         code->n_led, rig->n_led);
  if (!(fit_lambda >= 0) || !isfinite(fit_lambda))
    return btf_error_set(err, BTF_EINVAL, "expected error: fit lambda %g", fit_lambda);
  if (!row_sd && (!(noise_sd >= 0) || !isfinite(noise_sd)))
    return btf_error_set(err, BTF_EINVAL, "expected error: noise sd %g", noise_sd);
  for (int k = 0; k < d; k++)
    if (!(sigma[k] > 0) || !isfinite(sigma[k]))
      return btf_error_set(err, BTF_EINVAL,
                           "expected error: sigma[%d] = %g (the prior needs every spread > 0)",
                           k, (double)sigma[k]);
  const int nc = rig->n_cam, n_lv = btf_rig_n_lv(rig);
  const int m = n_s * nc;
  for (int i = 0; i < n_s; i++)
    if (s[i].rot < 0 || s[i].rot >= rig->n_rot || s[i].pat < 0 || s[i].pat >= code->n_pat)
      return btf_error_set(err, BTF_ERANGE, "expected error: sample %d (%d, %d) outside the rig "
                           "or code", i, s[i].rot, s[i].pat);
  if (row_sd)
    for (int r = 0; r < m; r++)
      if (!(row_sd[r] >= 0) || !isfinite(row_sd[r]))
        return btf_error_set(err, BTF_EINVAL, "expected error: row %d noise sd %g", r, row_sd[r]);
  const double sc = prior_n > 0 ? 1.0 / sqrt(prior_n) : 1.0;
  double *J = malloc(sizeof(double) * (size_t)m * d);
  double *X = malloc(sizeof(double) * (size_t)d * d);
  double *G = malloc(sizeof(double) * (size_t)d * d);
  double *T = malloc(sizeof(double) * (size_t)m * d);
  double *TG = malloc(sizeof(double) * (size_t)m * d);
  double *Ud = malloc(sizeof(double) * (size_t)n_lv * d);
  int rc = 0;
  if (!J || !X || !G || !T || !TG || !Ud) {
    rc = btf_error_set(err, BTF_ENOMEM, "expected error: %d x %d rows", m, d);
    goto out;
  }
  for (int i = 0; i < n_s; i++)
    for (int cam = 0; cam < nc; cam++)
      log_row(rig, U, d, lv_gain, code, s[i].rot, s[i].pat, cam, J + ((size_t)i * nc + cam) * d);
  const double l2 = fit_lambda * fit_lambda;
  /* M = JᵀJ + λ² S⁻² (upper triangle) */
  cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, m, 1.0, J, d, 0.0, X, d);
  for (int k = 0; k < d; k++) {
    const double sk = sigma[k] * sc;
    X[(size_t)k * d + k] += l2 / (sk * sk);
  }
  if (LAPACKE_dpotrf(LAPACK_ROW_MAJOR, 'U', d, X, d) ||
      LAPACKE_dpotri(LAPACK_ROW_MAJOR, 'U', d, X, d)) {
    out->ms_noise = out->ms_prior = out->ms = INFINITY;
    goto out;
  }
  for (int a = 0; a < d; a++) /* X = M⁻¹, both triangles */
    for (int b = 0; b < a; b++) X[(size_t)a * d + b] = X[(size_t)b * d + a];
  for (size_t i = 0; i < (size_t)n_lv * d; i++) Ud[i] = U[i];
  cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, n_lv, 1.0 / n_lv, Ud, d, 0.0, G, d);
  for (int a = 0; a < d; a++)
    for (int b = 0; b < a; b++) G[(size_t)a * d + b] = G[(size_t)b * d + a];
  /* the noise: T = J X, sum_r ν_r² (T G Tᵀ)_rr */
  cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, m, d, d, 1.0, J, d, X, d, 0.0, T, d);
  cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, m, d, d, 1.0, T, d, G, d, 0.0, TG, d);
  double msn = 0;
  for (int r = 0; r < m; r++) {
    const double nu = row_sd ? row_sd[r] : noise_sd;
    double q = 0;
    for (int k = 0; k < d; k++) q += T[(size_t)r * d + k] * TG[(size_t)r * d + k];
    msn += nu * nu * q;
  }
  /* the prior's pull: λ⁴ sum_k s_k⁻² (X G X)_kk */
  double msp = 0;
  if (l2 > 0)
    for (int k = 0; k < d; k++) {
      const double sk = sigma[k] * sc;
      const double *xk = X + (size_t)k * d;
      double q = 0;
      for (int a = 0; a < d; a++) {
        double ga = 0;
        for (int b = 0; b < d; b++) ga += G[(size_t)a * d + b] * xk[b];
        q += xk[a] * ga;
      }
      msp += q / (sk * sk);
    }
  out->ms_noise = msn;
  out->ms_prior = l2 * l2 * msp;
  out->ms = out->ms_noise + out->ms_prior;
out:
  free(J), free(X), free(G), free(T), free(TG), free(Ud);
  return rc;
}

int btf_expected_row_sd(const btf_cam_model_t *cam, const btf_rig_t *rig,
                        const btf_schedule_t *s, int n, const float *lv_radiance,
                        double *row_sd, btf_error_t *err)
{
  if (!cam || !rig || !s || !s->P || !lv_radiance || !row_sd || n < 0 || n > s->n_steps)
    return btf_error_set(err, BTF_EINVAL, "row noise: NULL input or %d steps of %d", n,
                         s ? s->n_steps : 0);
  int rc = btf_cam_check(cam, err);
  if (rc) return rc;
  if (s->n_led != rig->n_led)
    return btf_error_set(err, BTF_EMISMATCH, "row noise: schedule has %d LEDs, rig %d",
                         s->n_led, rig->n_led);
  const double sat_e = cam->linear_frac * cam->full_well_e;
  for (int i = 0; i < n; i++) {
    const btf_sched_step_t *st = &s->steps[i];
    if (st->rot < 0 || st->rot >= rig->n_rot || st->pat < 0 || st->pat >= s->n_pat ||
        st->n_exp < 1)
      return btf_error_set(err, BTF_ERANGE, "row noise: step %d outside the rig or code", i);
    const float *p = s->P + (size_t)st->pat * s->n_led;
    for (int c = 0; c < rig->n_cam; c++) {
      double y0 = 0;
      for (int l = 0; l < rig->n_led; l++)
        if (p[l] != 0.0f) y0 += (double)p[l] * lv_radiance[btf_rig_lv(rig, st->rot, c, l)];
      if (!(y0 > 0) || !isfinite(y0))
        return btf_error_set(err, BTF_EINVAL, "row noise: step %d camera %d predicts %g", i, c,
                             y0);
      /* inverse-variance over the exposures that stay linear, in radiance
       * units; none: the shortest (a retake takes at least that) */
      double inv = 0, t_min = INFINITY;
      for (int k = 0; k < st->n_exp; k++) {
        const double t = st->exposures_s[k];
        t_min = fmin(t_min, t);
        if ((cam->scale_e_per_s * y0 + cam->dark_e_per_s) * t >= sat_e) continue;
        const double g = cam->scale_e_per_s * t / cam->gain_e_per_dn; /* DN per radiance */
        inv += g * g / btf_cam_var_dn(cam, y0, t);
      }
      if (!(inv > 0)) {
        const double g = cam->scale_e_per_s * t_min / cam->gain_e_per_dn;
        inv = g * g / btf_cam_var_dn(cam, y0, t_min);
      }
      row_sd[(size_t)i * rig->n_cam + c] = sqrt(1.0 / inv) / y0;
    }
  }
  return 0;
}
