/* plan.c — the exposure and timing hooks of schedules (plan.h).
 *
 * Precision: rows of S M U and the prior's normal equations in float64,
 * predicted images rounded to float32 for btf_cam_brightness. Cost per
 * sample: k_lit * n_cam * d for the rows, n_cam * d * n_prior for the
 * images (100 LEDs, d 128, n_tx 768 at `small`: 1.2 Mflop), so planning a
 * 50-sample schedule is well under a second; the prior from a reference
 * BTF is one n_lv x d x n_tx product (2.6 Gflop at `small`).
 */
#include "patterns/plan.h"

#include <cblas.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

void btf_plan_init(btf_plan_t *p, const btf_rig_t *rig, const float *U, int d)
{
  memset(p, 0, sizeof *p);
  p->rig = rig;
  p->U = U;
  p->d = d;
  p->cam = btf_cam_model_default();
  p->timing = btf_timing_default();
  p->expo = btf_expo_opts_default();
}

void btf_plan_free(btf_plan_t *p)
{
  if (!p) return;
  btf_free(p->prior);
  p->prior = NULL;
  p->n_prior = 0;
}

int btf_plan_prior_basis(btf_plan_t *p, double median_radiance, btf_error_t *err)
{
  if (!p->U || p->d < 1 || !p->rig) return btf_error_set(err, BTF_EINVAL, "plan: no basis");
  if (!(median_radiance > 0) || !isfinite(median_radiance))
    return btf_error_set(err, BTF_EINVAL, "plan: median radiance %g must be > 0",
                         median_radiance);
  int n_lv = btf_rig_n_lv(p->rig);
  float *col = malloc(sizeof(float) * n_lv);
  if (!col) return btf_error_set(err, BTF_ENOMEM, "plan: out of memory");
  for (int i = 0; i < n_lv; i++) col[i] = p->U[(size_t)i * p->d];
  double med = btf_median_inplace_f(col, n_lv);
  free(col);
  /* the component's sign is arbitrary: make the typical row positive */
  if (!(fabs(med) > 0) || !isfinite(med))
    return btf_error_set(err, BTF_ENUMERIC,
                         "plan: the basis's first column has median %g; it predicts no brightness",
                         med);
  float *v = btf_calloc((size_t)p->d, sizeof(float));
  if (!v) return btf_error_set(err, BTF_ENOMEM, "plan: out of memory");
  v[0] = (float)(median_radiance / med);
  btf_free(p->prior);
  p->prior = v;
  p->n_prior = 1;
  return 0;
}

int btf_plan_prior_btf(btf_plan_t *p, const btf_data_t *ref, btf_error_t *err)
{
  if (!p->U || p->d < 1 || !p->rig || !ref || !ref->m)
    return btf_error_set(err, BTF_EINVAL, "plan: no basis or reference");
  if (!btf_rig_equal(&ref->rig, p->rig))
    return btf_error_set(err, BTF_EMISMATCH, "plan: reference BTF '%s' has another geometry",
                         ref->name);
  int n_lv = ref->n_lv, n_tx = ref->n_tx, d = p->d;
  double *G = calloc((size_t)d * d, sizeof(double));
  float *H = btf_alloc(sizeof(float) * (size_t)d * n_tx);
  double *Hd = malloc(sizeof(double) * (size_t)d * n_tx);
  if (!G || !H || !Hd) {
    free(G), btf_free(H), free(Hd);
    return btf_error_set(err, BTF_ENOMEM, "plan: out of memory (d %d)", d);
  }
  /* G = U^T U in float64 (d x d, small), H = U^T B in float32 GEMM (the
   * large product), then G X = H solved in float64 */
  for (int i = 0; i < n_lv; i++) {
    const float *u = p->U + (size_t)i * d;
    for (int a = 0; a < d; a++)
      for (int b = 0; b <= a; b++) G[a * d + b] += (double)u[a] * u[b];
  }
  cblas_sgemm(CblasRowMajor, CblasTrans, CblasNoTrans, d, n_tx, n_lv, 1.0f, p->U, d, ref->m,
              n_tx, 0.0f, H, n_tx);
  for (size_t i = 0; i < (size_t)d * n_tx; i++) Hd[i] = H[i];
  int info = LAPACKE_dposv(LAPACK_ROW_MAJOR, 'L', d, n_tx, G, d, Hd, n_tx);
  int rc = 0;
  if (info != 0) {
    rc = btf_error_set(err, BTF_ENUMERIC, "plan: basis U^T U is not positive definite (%d)", info);
  } else {
    for (size_t i = 0; i < (size_t)d * n_tx; i++) {
      if (!isfinite(Hd[i])) {
        rc = btf_error_set(err, BTF_ENUMERIC, "plan: non-finite prior coefficient");
        break;
      }
      H[i] = (float)Hd[i];
    }
  }
  free(G), free(Hd);
  if (rc) {
    btf_free(H);
    return rc;
  }
  btf_free(p->prior);
  p->prior = H;
  p->n_prior = n_tx;
  return 0;
}

int btf_plan_predict(const btf_plan_t *p, const btf_code_t *code, int rot, int pat, float *out,
                     btf_error_t *err)
{
  const btf_rig_t *rig = p->rig;
  if (!p->prior) return btf_error_set(err, BTF_EINVAL, "plan: no prior coefficients");
  if (!code || code->n_led != rig->n_led)
    return btf_error_set(err, BTF_EMISMATCH, "plan: code and rig LED counts differ");
  if (rot < 0 || rot >= rig->n_rot || pat < 0 || pat >= code->n_pat)
    return btf_error_set(err, BTF_ERANGE, "plan: sample (rot %d, pattern %d) out of range", rot,
                         pat);
  int d = p->d, nc = rig->n_cam;
  double *acc = malloc(sizeof(double) * d);
  float *a = malloc(sizeof(float) * (size_t)nc * d);
  if (!acc || !a) {
    free(acc), free(a);
    return btf_error_set(err, BTF_ENOMEM, "plan: out of memory");
  }
  const float *P = code->P + (size_t)pat * code->n_led;
  for (int cam = 0; cam < nc; cam++) {
    for (int k = 0; k < d; k++) acc[k] = 0;
    for (int led = 0; led < rig->n_led; led++) {
      if (P[led] == 0) continue;
      const float *u = p->U + (size_t)btf_rig_lv(rig, rot, cam, led) * d;
      for (int k = 0; k < d; k++) acc[k] += (double)P[led] * u[k];
    }
    for (int k = 0; k < d; k++) a[cam * d + k] = (float)acc[k];
  }
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, nc, p->n_prior, d, 1.0f, a, d, p->prior,
              p->n_prior, 0.0f, out, p->n_prior);
  free(acc), free(a);
  return 0;
}

int btf_plan_brightness(const btf_plan_t *p, const btf_code_t *code, int rot, int pat,
                        double *pred_max, double *pred_low, btf_error_t *err)
{
  if (p->n_tables) {
    const btf_expo_table_t *t = NULL;
    for (int i = 0; i < p->n_tables && !t; i++)
      if (!strcmp(p->tables[i].code, code->name)) t = &p->tables[i];
    if (!t)
      return btf_error_set(err, BTF_EMISMATCH, "plan: no brightness table for code %s",
                           code->name);
    if (t->n_pat != code->n_pat || t->n_rot != p->rig->n_rot || rot < 0 || rot >= t->n_rot ||
        pat < 0 || pat >= t->n_pat)
      return btf_error_set(err, BTF_EMISMATCH,
                           "plan: the brightness table (%d x %d) is not code %s's (%d x %d)",
                           t->n_rot, t->n_pat, code->name, p->rig->n_rot, code->n_pat);
    size_t k = (size_t)rot * t->n_pat + pat;
    *pred_max = t->max[k];
    *pred_low = t->low[k];
    if (!(*pred_max > 0 && *pred_low > 0 && isfinite(*pred_max)))
      return btf_error_set(err, BTF_EINVAL, "plan: no brightness for (rot %d, pattern %d)", rot,
                           pat);
    return 0;
  }
  size_t n = (size_t)p->rig->n_cam * p->n_prior;
  float *y = malloc(sizeof(float) * (n ? n : 1));
  if (!y) return btf_error_set(err, BTF_ENOMEM, "plan: out of memory");
  int rc = btf_plan_predict(p, code, rot, pat, y, err);
  if (!rc) rc = btf_cam_brightness(y, n, p->expo.low_frac, pred_max, pred_low, err);
  free(y);
  return rc;
}

int btf_plan_bracket(const btf_plan_t *p, const btf_code_t *code, int rot, int pat,
                     btf_cam_bracket_t *out, btf_error_t *err)
{
  double mx, lo;
  int rc = btf_plan_brightness(p, code, rot, pat, &mx, &lo, err);
  btf_expo_t e;
  if (!rc) rc = btf_expo_init(&e, &p->cam, &p->expo, err);
  if (rc) return rc;
  memset(out, 0, sizeof *out);
  rc = btf_expo_bracket(&e, mx, lo, NULL, 0, out->exposure_s, &out->n, err);
  btf_expo_free(&e);
  return rc;
}

int btf_plan_brightness_hook(void *user, const btf_rig_t *rig, const btf_code_t *code, int rot,
                             int pat, double *pred_max, double *pred_low)
{
  btf_plan_t *p = user;
  return btf_plan_brightness(p, code, rot, pat, pred_max, pred_low, &p->last_err);
}

int btf_plan_exposure(void *user, const btf_rig_t *rig, const btf_code_t *code, int rot, int pat,
                      double *exposures_s, int *n_exp)
{
  btf_plan_t *p = user;
  btf_cam_bracket_t b;
  p->n_calls++;
  int rc = btf_plan_bracket(p, code, rot, pat, &b, &p->last_err);
  if (rc) return rc;
  if (b.n < 1 || b.n > BTF_SCHED_MAX_EXP)
    return btf_error_set(&p->last_err, BTF_ERANGE, "plan: bracket of %d exposures", b.n);
  memcpy(exposures_s, b.exposure_s, sizeof(double) * b.n);
  *n_exp = b.n;
  return 0;
}

static void to_timing(const btf_sched_step_t *s, btf_timing_step_t *t)
{
  t->rotation = s->rot;
  t->pattern = s->pat;
  t->n_exp = s->n_exp;
  t->exposures_s = s->exposures_s;
}

double btf_plan_step_time(void *user, const btf_rig_t *rig, const btf_sched_step_t *prev,
                          const btf_sched_step_t *step)
{
  btf_plan_t *p = user;
  btf_timing_step_t ts[2];
  double t1 = 0, t2;
  int n = 0;
  if (prev) to_timing(prev, &ts[n++]);
  to_timing(step, &ts[n++]);
  if (prev && btf_timing_schedule(&p->timing, rig->rot_deg, rig->n_rot, ts, 1, NULL, &t1,
                                  &p->last_err))
    return NAN;
  if (btf_timing_schedule(&p->timing, rig->rot_deg, rig->n_rot, ts, n, NULL, &t2, &p->last_err))
    return NAN;
  return t2 - t1;
}

void btf_plan_sched_opts(btf_plan_t *p, btf_sched_opts_t *o)
{
  btf_sched_opts_default(o);
  o->brightness = btf_plan_brightness_hook;
  o->brightness_user = p;
  o->exposure = btf_plan_exposure;
  o->exposure_user = p;
  o->step_time = btf_plan_step_time;
  o->step_time_user = p;
}

int btf_plan_schedule_time(const btf_timing_t *t, const btf_schedule_t *s, double *end_s,
                           double *total_s, btf_error_t *err)
{
  if (!t || !s || !total_s) return btf_error_set(err, BTF_EINVAL, "plan: no schedule");
  btf_timing_step_t *ts = malloc(sizeof *ts * (s->n_steps ? s->n_steps : 1));
  if (!ts) return btf_error_set(err, BTF_ENOMEM, "plan: out of memory");
  for (int i = 0; i < s->n_steps; i++) to_timing(&s->steps[i], &ts[i]);
  int rc = 0;
  /* end of step k = total of the prefix 0..k (the model is sequential) */
  for (int k = 0; end_s && k < s->n_steps && !rc; k++)
    rc = btf_timing_schedule(t, s->rot_deg, s->n_rot, ts, k + 1, NULL, &end_s[k], err);
  if (!rc) rc = btf_timing_schedule(t, s->rot_deg, s->n_rot, ts, s->n_steps, NULL, total_s, err);
  free(ts);
  return rc;
}
