/* design.c — the expected error of a selection (patterns.h "expected
 * error"), and the camera noise of a schedule's rows it takes.
 *
 * The figure is the mean squared error of the linearised MAP fit, bias and
 * variance, written out for the rows a selection gives. Formed as: J (m x
 * d) the rows; M = JᵀJ + λ² S⁻² factored by Cholesky (dpotrf, float64)
 * and inverted (dpotri: X = M⁻¹); G = UᵀU / n_lv by DSYRK over the basis;
 * then T = J X, ms_noise = sum_r ν_r² (T G Tᵀ)_rr, ms_prior = λ⁴ sum_k
 * s_k⁻² (X G X)_kk and ms_shrink = γ² mean_l (λ² (U X Uᵀ)_ll)². Cost
 * per figure about 2 n_lv d² (the shrink's U X) + m d² + d³, and n_lv d²
 * once for G, which btf_expected_error_sample shares over its points: 1
 * Gflop at `small` (d 128, n_lv 26,136), under a second; at `paper` (d
 * 1024) 55 Gflop a point and 27 for G.
 *
 * Why X explicitly: the traces need M⁻¹ from both sides; d is at most a
 * few thousand and M is symmetric positive definite once λ > 0, so the
 * inverse from its factor costs d³ and loses nothing the traces keep
 * (their relative error is ~ κ(M) 1e-16). A failed factorisation (λ = 0
 * and rows that do not span) is the undetermined case: +Inf. */
#include "patterns/patterns.h"
#include "model/model.h"
#include "solver/solver.h"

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

/* Ud: the basis in float64 (n_lv x d), G = UᵀU / n_lv (d x d, both
 * triangles): the same for every selection and linearisation point of a
 * basis, so formed once by the callers (basis_grams). The arguments are
 * btf_expected_error's, checked there. */
static int expected_core(const btf_rig_t *rig, const double *Ud, const double *G,
                         const float *U, const float *sigma, int d, double prior_n,
                         const float *lv_gain, const btf_code_t *code, const btf_sample_t *s,
                         int n_s, const double *row_sd, double noise_sd, double fit_lambda,
                         double shrink_gamma, btf_expected_t *out, btf_error_t *err)
{
  const int nc = rig->n_cam, n_lv = btf_rig_n_lv(rig);
  const int m = n_s * nc;
  const double sc = prior_n > 0 ? 1.0 / sqrt(prior_n) : 1.0;
  double *J = malloc(sizeof(double) * (size_t)m * d);
  double *X = malloc(sizeof(double) * (size_t)d * d);
  double *T = malloc(sizeof(double) * (size_t)m * d);
  double *TG = malloc(sizeof(double) * (size_t)m * d);
  int rc = 0;
  if (!J || !X || !T || !TG) {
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
    out->ms_noise = out->ms_prior = out->ms_shrink = out->ms = INFINITY;
    goto out;
  }
  for (int a = 0; a < d; a++) /* X = M⁻¹, both triangles */
    for (int b = 0; b < a; b++) X[(size_t)a * d + b] = X[(size_t)b * d + a];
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
  /* the shrink's offset: γ v_l with v_l = λ² (U X Uᵀ)_ll, squared and
   * averaged over the rows, UX in row blocks of TG's room */
  double mss = 0;
  if (shrink_gamma > 0 && l2 > 0)
    for (int l0 = 0; l0 < n_lv; l0 += m) {
      const int nb = n_lv - l0 < m ? n_lv - l0 : m;
      cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, nb, d, d, 1.0, Ud + (size_t)l0 * d,
                  d, X, d, 0.0, TG, d);
      for (int r = 0; r < nb; r++) {
        double v = 0;
        for (int k = 0; k < d; k++) v += TG[(size_t)r * d + k] * Ud[(size_t)(l0 + r) * d + k];
        v *= l2;
        mss += v * v;
      }
    }
  out->ms_noise = msn;
  out->ms_prior = l2 * l2 * msp;
  out->ms_shrink = shrink_gamma * shrink_gamma * mss / n_lv;
  out->ms = out->ms_noise + out->ms_prior + out->ms_shrink;
out:
  free(J), free(X), free(T), free(TG);
  return rc;
}

/* *Ud and *G for expected_core (malloc'd; both NULL after a failure) */
static int basis_grams(const float *U, int n_lv, int d, double **Ud, double **G, btf_error_t *err)
{
  *Ud = malloc(sizeof(double) * (size_t)n_lv * d);
  *G = malloc(sizeof(double) * (size_t)d * d);
  if (!*Ud || !*G) {
    free(*Ud), free(*G);
    *Ud = *G = NULL;
    return btf_error_set(err, BTF_ENOMEM, "expected error: %d x %d basis", n_lv, d);
  }
  for (size_t i = 0; i < (size_t)n_lv * d; i++) (*Ud)[i] = U[i];
  cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, n_lv, 1.0 / n_lv, *Ud, d, 0.0, *G, d);
  for (int a = 0; a < d; a++)
    for (int b = 0; b < a; b++) (*G)[(size_t)a * d + b] = (*G)[(size_t)b * d + a];
  return 0;
}

int btf_expected_error(const btf_rig_t *rig, const float *U, const float *sigma, int d,
                       double prior_n, const float *lv_gain, const btf_code_t *code,
                       const btf_sample_t *s, int n_s, const double *row_sd, double noise_sd,
                       double fit_lambda, double shrink_gamma, btf_expected_t *out,
                       btf_error_t *err)
{
  if (!rig || !U || !sigma || !code || !code->P || !s || !out || d < 1 || n_s < 1)
    return btf_error_set(err, BTF_EINVAL, "expected error: NULL input or empty sizes");
  if (code->n_led != rig->n_led)
    return btf_error_set(err, BTF_EMISMATCH, "expected error: code has %d LEDs, rig %d",
                         code->n_led, rig->n_led);
  if (!(fit_lambda >= 0) || !isfinite(fit_lambda))
    return btf_error_set(err, BTF_EINVAL, "expected error: fit lambda %g", fit_lambda);
  if (!(shrink_gamma >= 0) || !isfinite(shrink_gamma))
    return btf_error_set(err, BTF_EINVAL, "expected error: shrink gamma %g", shrink_gamma);
  if (!row_sd && (!(noise_sd >= 0) || !isfinite(noise_sd)))
    return btf_error_set(err, BTF_EINVAL, "expected error: noise sd %g", noise_sd);
  for (int k = 0; k < d; k++)
    if (!(sigma[k] > 0) || !isfinite(sigma[k]))
      return btf_error_set(err, BTF_EINVAL,
                           "expected error: sigma[%d] = %g (the prior needs every spread > 0)",
                           k, (double)sigma[k]);
  const int m = n_s * rig->n_cam;
  for (int i = 0; i < n_s; i++)
    if (s[i].rot < 0 || s[i].rot >= rig->n_rot || s[i].pat < 0 || s[i].pat >= code->n_pat)
      return btf_error_set(err, BTF_ERANGE, "expected error: sample %d (%d, %d) outside the rig "
                           "or code", i, s[i].rot, s[i].pat);
  if (row_sd)
    for (int r = 0; r < m; r++)
      if (!(row_sd[r] >= 0) || !isfinite(row_sd[r]))
        return btf_error_set(err, BTF_EINVAL, "expected error: row %d noise sd %g", r, row_sd[r]);
  double *Ud, *G;
  int rc = basis_grams(U, btf_rig_n_lv(rig), d, &Ud, &G, err);
  if (!rc)
    rc = expected_core(rig, Ud, G, U, sigma, d, prior_n, lv_gain, code, s, n_s, row_sd, noise_sd,
                       fit_lambda, shrink_gamma, out, err);
  free(Ud), free(G);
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

/* xorshift64* and Box-Muller: the draws follow from the seed alone */
static double unit_draw(uint64_t *st)
{
  *st ^= *st >> 12, *st ^= *st << 25, *st ^= *st >> 27;
  return ((double)((*st * 0x2545F4914F6CDD1DULL) >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}

int btf_expected_error_sample(const btf_rig_t *rig, const struct btf_logbasis *lb,
                              const struct btf_cam_model *cam, const btf_code_t *code,
                              const btf_schedule_t *sch, double fit_lambda, double shrink_gamma,
                              int n_pts, uint64_t seed, btf_expected_t *out, btf_error_t *err)
{
  if (!rig || !lb || !lb->U || !lb->ref || !cam || !code || !sch || !out || n_pts < 1)
    return btf_error_set(err, BTF_EINVAL, "expected error: NULL input or no points");
  const int n_lv = btf_rig_n_lv(rig), d = lb->d, n = sch->n_steps;
  if (lb->n_lv != n_lv)
    return btf_error_set(err, BTF_EMISMATCH, "expected error: log basis has %d rows, rig %d",
                         lb->n_lv, n_lv);
  float *x = malloc(sizeof(float) * (size_t)n_lv);
  double *z = malloc(sizeof(double) * (size_t)d);
  double *sd = malloc(sizeof(double) * (size_t)(n > 0 ? n : 1) * rig->n_cam);
  btf_sample_t *s = malloc(sizeof *s * (size_t)(n > 0 ? n : 1));
  int rc = !x || !z || !sd || !s ? btf_error_set(err, BTF_ENOMEM, "expected error: out of memory")
                                 : 0;
  for (int i = 0; !rc && i < n; i++) s[i].rot = sch->steps[i].rot, s[i].pat = sch->steps[i].pat;
  const double sc = lb->n_cols > 0 ? 1.0 / sqrt(lb->n_cols) : 1.0;
  uint64_t st = seed * 0x9E3779B97F4A7C15ULL + 1;
  btf_expected_t sum = {0};
  double *Ud = NULL, *G = NULL;
  for (int k = 0; !rc && k < n_pts; k++) {
    /* the point: the median texel first, then draws from the prior */
    for (int c = 0; c < d; c++) {
      const double g = sqrt(-2 * log(unit_draw(&st))) * cos(2 * M_PI * unit_draw(&st));
      z[c] = k ? g * lb->sigma[c] * sc : 0;
    }
    for (int l = 0; l < n_lv; l++) {
      double u = 0;
      for (int c = 0; c < d; c++) u += (double)lb->U[(size_t)l * d + c] * z[c];
      /* as the fit's clamp, at most the training's brightest (x + eps > 0) */
      const double hi = lb->train_max > 0 ? log((lb->train_max + lb->eps) / (lb->ref[l] + lb->eps))
                                          : INFINITY;
      x[l] = (float)((lb->ref[l] + lb->eps) * exp(fmin(u, hi)));
    }
    btf_expected_t e;
    rc = btf_expected_row_sd(cam, rig, sch, n, x, sd, err);
    /* the first point through the public function, which checks the
     * arguments; the rest share the basis's Grams */
    if (!rc && k == 0)
      rc = btf_expected_error(rig, lb->U, lb->sigma, d, lb->n_cols, x, code, s, n, sd, 0,
                              fit_lambda, shrink_gamma, &e, err);
    if (!rc && k == 0 && n_pts > 1) rc = basis_grams(lb->U, n_lv, d, &Ud, &G, err);
    if (!rc && k > 0)
      rc = expected_core(rig, Ud, G, lb->U, lb->sigma, d, lb->n_cols, x, code, s, n, sd, 0,
                         fit_lambda, shrink_gamma, &e, err);
    if (rc) break;
    sum.ms_noise += e.ms_noise / n_pts, sum.ms_prior += e.ms_prior / n_pts;
    sum.ms_shrink += e.ms_shrink / n_pts, sum.ms += e.ms / n_pts;
  }
  if (!rc) *out = sum;
  free(x), free(z), free(sd), free(s), free(Ud), free(G);
  return rc;
}
