/* exposure.c — auto exposure: the one plan of brackets, metering and retakes
 * that btfd's executor, `btf simulate`, `btf plan` and `btf eval` share
 * (model.h's btf_expo_*; options in physics.h).
 *
 * Precision: gains and brightness in float64; the quantile of a merged
 * frame is a quickselect on a float32 copy (btf_cam_brightness). Cost per
 * metered frame: O(n) in its entries, a copy of n floats. The brightness
 * table costs one n_pat x n_led x n_tx SGEMM per view and material.
 */
#include "model/model.h"

#include <cblas.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int btf_expo_check(const btf_expo_opts_t *o, btf_error_t *err)
{
  if (!o) return btf_error_set(err, BTF_EINVAL, "exposure: no options");
  if (!(o->snr_target > 0) || !isfinite(o->snr_target))
    return btf_error_set(err, BTF_EINVAL, "exposure: snr_target %g is not > 0", o->snr_target);
  if (!(o->low_frac >= 0 && o->low_frac <= 0.5))
    return btf_error_set(err, BTF_EINVAL, "exposure: low quantile %g not in [0, 0.5]",
                         o->low_frac);
  if (o->max_bracket < 1 || o->max_bracket > BTF_CAM_MAX_BRACKET)
    return btf_error_set(err, BTF_EINVAL, "exposure: max_bracket %d not in 1..%d",
                         o->max_bracket, BTF_CAM_MAX_BRACKET);
  if (o->max_exp < o->max_bracket || o->max_exp > BTF_EXPO_MAX_EXP)
    return btf_error_set(err, BTF_EINVAL, "exposure: max_exp %d not in max_bracket..%d",
                         o->max_exp, BTF_EXPO_MAX_EXP);
  if (!(o->sat_tol >= 0 && o->sat_tol < 1))
    return btf_error_set(err, BTF_EINVAL, "exposure: sat_tol %g not in [0, 1)", o->sat_tol);
  if (!(o->retake_factor > 1) || !isfinite(o->retake_factor))
    return btf_error_set(err, BTF_EINVAL, "exposure: retake_factor %g is not > 1",
                         o->retake_factor);
  return 0;
}

int btf_expo_init(btf_expo_t *e, const btf_cam_model_t *cam, const btf_expo_opts_t *o,
                  btf_error_t *err)
{
  memset(e, 0, sizeof *e);
  int rc = btf_cam_check(cam, err);
  if (!rc) rc = btf_expo_check(o, err);
  if (rc) return rc;
  e->cam = *cam;
  e->o = *o;
  e->g_hi = e->g_lo = 1;
  return 0;
}

void btf_expo_free(btf_expo_t *e)
{
  if (!e) return;
  free(e->lo_ratio);
  e->lo_ratio = NULL;
  e->n_lo = e->cap_lo = 0;
}

int btf_expo_bracket(const btf_expo_t *e, double pred_max, double pred_low,
                     const double *planned_s, int n_planned, double *exposures_s, int *n_exp,
                     btf_error_t *err)
{
  int have_pred = pred_max > 0 && pred_low > 0 && isfinite(pred_max) && isfinite(pred_low);
  if (!have_pred) {
    if (n_planned < 1 || n_planned > e->o.max_exp || !planned_s)
      return btf_error_set(err, BTF_EINVAL,
                           "exposure: a step without a brightness prediction needs 1..%d "
                           "planned exposures (has %d)", e->o.max_exp, n_planned);
    memcpy(exposures_s, planned_s, sizeof(double) * n_planned);
    *n_exp = n_planned;
    return 0;
  }
  double hi = pred_max * (e->o.meter ? e->g_hi : 1);
  double lo = pred_low * (e->o.meter ? e->g_lo : 1);
  if (lo > hi) lo = hi; /* metered apart: the bracket still spans [lo, hi] */
  btf_cam_bracket_t b;
  int rc = btf_cam_plan_bracket(&e->cam, hi, lo, e->o.snr_target, e->o.max_bracket, &b, err);
  if (rc) return rc;
  memcpy(exposures_s, b.exposure_s, sizeof(double) * b.n);
  *n_exp = b.n;
  return 0;
}

size_t btf_expo_saturated(const uint8_t *flags, size_t n)
{
  size_t k = 0;
  for (size_t i = 0; i < n; i++) k += flags[i] == BTF_HDR_SATURATED;
  return k;
}

int btf_expo_retake(const btf_expo_t *e, size_t n_sat, size_t n, double *exposures_s,
                    int *n_exp)
{
  if (n == 0 || (double)n_sat <= e->o.sat_tol * (double)n) return 0;
  if (*n_exp < 1 || *n_exp >= e->o.max_exp) return 0;
  double t_min = exposures_s[0];
  for (int k = 1; k < *n_exp; k++) t_min = fmin(t_min, exposures_s[k]);
  /* At the camera's shortest exposure nothing shorter can be taken: what
   * stays saturated is reported by the flags, never retaken forever. */
  if (t_min <= e->cam.min_exposure_s * (1 + 1e-9)) return 0;
  exposures_s[(*n_exp)++] = fmax(t_min / e->o.retake_factor, e->cam.min_exposure_s);
  return 1;
}

/* Keeps every low-quantile ratio for the median; an allocation failure
 * only stops metering the low end (the bracket then keeps the last gain). */
static void push_lo(btf_expo_t *e, double r)
{
  if (e->n_lo == e->cap_lo) {
    int cap = e->cap_lo ? 2 * e->cap_lo : 64;
    double *p = realloc(e->lo_ratio, sizeof(double) * (size_t)cap);
    if (!p) return;
    e->lo_ratio = p;
    e->cap_lo = cap;
  }
  e->lo_ratio[e->n_lo++] = r;
}

static int cmp_d(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

int btf_expo_meter(btf_expo_t *e, double pred_max, double pred_low, const float *radiance,
                   size_t n, btf_error_t *err)
{
  if (!(pred_max > 0 && pred_low > 0 && isfinite(pred_max) && isfinite(pred_low)))
    return 0; /* nothing to compare with: the step was planned by hand */
  double mx, lo;
  int rc = btf_cam_brightness(radiance, n, e->o.low_frac, &mx, &lo, err);
  if (rc == BTF_EINVAL) {
    /* A frame with no positive or a non-finite value meters nothing: the
     * merge gives finite radiance, and an all-dark frame (a dead LED) says
     * nothing about the sample's brightness. */
    memset(err, 0, sizeof *err);
    return 0;
  }
  if (rc) return rc;
  e->n_metered++;
  double r_hi = mx / pred_max;
  if (e->n_metered == 1 || r_hi > e->g_hi) e->g_hi = r_hi;
  push_lo(e, lo / pred_low);
  if (e->n_lo > 0) {
    double *tmp = malloc(sizeof(double) * (size_t)e->n_lo);
    if (tmp) {
      memcpy(tmp, e->lo_ratio, sizeof(double) * (size_t)e->n_lo);
      qsort(tmp, (size_t)e->n_lo, sizeof *tmp, cmp_d);
      int m = e->n_lo;
      e->g_lo = m % 2 ? tmp[m / 2] : 0.5 * (tmp[m / 2 - 1] + tmp[m / 2]);
      free(tmp);
    }
  }
  return 0;
}

/* ---- brightness table ------------------------------------------------------ */

int btf_expo_table_init(btf_expo_table_t *t, const char *code, int n_rot, int n_pat,
                        int n_mat, btf_error_t *err)
{
  memset(t, 0, sizeof *t);
  snprintf(t->code, sizeof t->code, "%s", code ? code : "");
  if (n_rot < 1 || n_pat < 1 || n_mat < 1)
    return btf_error_set(err, BTF_EINVAL, "brightness table: %d rotations x %d patterns, %d "
                         "materials", n_rot, n_pat, n_mat);
  size_t nc = (size_t)n_rot * n_pat;
  t->max = malloc(nc * sizeof(double));
  t->low = malloc(nc * sizeof(double));
  t->lows = malloc(nc * (size_t)n_mat * sizeof(double));
  if (!t->max || !t->low || !t->lows) {
    btf_expo_table_free(t);
    return btf_error_set(err, BTF_ENOMEM, "brightness table: out of memory");
  }
  t->n_rot = n_rot, t->n_pat = n_pat, t->cap = n_mat;
  for (size_t k = 0; k < nc; k++) t->max[k] = t->low[k] = NAN;
  return 0;
}

void btf_expo_table_free(btf_expo_table_t *t)
{
  if (!t) return;
  free(t->max), free(t->low), free(t->lows);
  memset(t, 0, sizeof *t);
}

int btf_expo_table_fold(btf_expo_table_t *t, const btf_rig_t *rig, const float *P,
                        const btf_data_t *B, double low_frac, btf_error_t *err)
{
  if (t->n_mat >= t->cap)
    return btf_error_set(err, BTF_ERANGE, "brightness table: room for %d materials", t->cap);
  if (rig->n_rot != t->n_rot || B->n_lv != btf_rig_n_lv(rig) || B->n_tx != btf_rig_n_tx(rig))
    return btf_error_set(err, BTF_EMISMATCH, "brightness table: '%s' does not fit the rig",
                         B->name);
  int n_pat = t->n_pat, n_cam = rig->n_cam, n_led = rig->n_led, n_tx = B->n_tx;
  size_t per = (size_t)n_cam * n_tx, nc = (size_t)t->n_rot * n_pat;
  float *Y = btf_alloc((size_t)n_pat * per * sizeof(float));
  float *tmp = btf_alloc((size_t)n_pat * n_tx * sizeof(float));
  if (!Y || !tmp) {
    btf_free(Y), btf_free(tmp);
    return btf_error_set(err, BTF_ENOMEM, "brightness table: out of memory");
  }
  int rc = 0;
  double *lows = t->lows + (size_t)t->n_mat * nc;
  for (int r = 0; r < t->n_rot && !rc; r++) {
    /* Every candidate's exact images at once: Y = P B_view per view (one
     * SGEMM; a sum of positive terms, so float32 keeps the brightest value
     * and the quantile to rounding). */
    for (int c = 0; c < n_cam; c++) {
      const float *view = B->m + (size_t)btf_rig_lv(rig, r, c, 0) * n_tx;
      cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_pat, n_tx, n_led, 1.0f, P,
                  n_led, view, n_tx, 0.0f, tmp, n_tx);
      for (int p = 0; p < n_pat; p++)
        memcpy(Y + (size_t)p * per + (size_t)c * n_tx, tmp + (size_t)p * n_tx,
               n_tx * sizeof(float));
    }
    for (int p = 0; p < n_pat && !rc; p++) {
      double mx, lo;
      rc = btf_cam_brightness(Y + (size_t)p * per, per, low_frac, &mx, &lo, err);
      size_t k = (size_t)r * n_pat + p;
      if (!rc && !(t->max[k] >= mx)) t->max[k] = mx;
      if (!rc) lows[k] = lo;
    }
  }
  btf_free(Y), btf_free(tmp);
  if (rc) return rc;
  t->n_mat++;
  size_t m = (size_t)t->n_mat;
  double *col = malloc(m * sizeof(double));
  if (!col) return btf_error_set(err, BTF_ENOMEM, "brightness table: out of memory");
  for (size_t k = 0; k < nc; k++) {
    for (size_t i = 0; i < m; i++) col[i] = t->lows[i * nc + k];
    qsort(col, m, sizeof *col, cmp_d);
    t->low[k] = m % 2 ? col[m / 2] : 0.5 * (col[m / 2 - 1] + col[m / 2]);
  }
  free(col);
  return 0;
}
