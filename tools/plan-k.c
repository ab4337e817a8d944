/* plan-k.c — rig model for the evaluation and the K rule (plan-k.h has the
 * model). Precision: the per-camera truth sums are float64, images float32
 * as everywhere; the reconstruction is solver/recon.c's. Cost per sample:
 * n_lit * n_cam * n_tx multiply-adds for the truth (100 LEDs at `small`:
 * 0.85 Mflop), plus one Poisson and one normal deviate per exposure and
 * pixel. */
#include "tools/plan-k.h"
#include "tools/btf-tool.h"
#include "simscan/simscan.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

int btf_plank_schedule(const btf_plan_t *m, const btf_code_t *code, const btf_sample_t *s,
                       int n_s, btf_schedule_t *out, btf_error_t *err)
{
  return btf_plank_schedule_passes(m, code, s, n_s, 1, out, err);
}

int btf_plank_schedule_passes(const btf_plan_t *m, const btf_code_t *code, const btf_sample_t *s,
                              int n_s, int passes, btf_schedule_t *out, btf_error_t *err)
{
  btf_sched_opts_t so;
  btf_plan_sched_opts((btf_plan_t *)m, &so);
  so.passes = passes;
  int rc = btf_sched_build(m->rig, code, s, n_s, 0, 0, 0, &so, out, err);
  if (rc) {
    if (m->last_err.msg[0])
      return btf_error_set(err, rc, "%s (%s)", err ? err->msg : "schedule", m->last_err.msg);
    return rc;
  }
  if (!isfinite(out->predicted_s)) {
    btf_sched_free(out);
    return btf_error_set(err, BTF_ENUMERIC, "schedule: the timing model refused a step");
  }
  return 0;
}

int btf_plank_time(const btf_plan_t *m, const btf_schedule_t *s, int n_steps,
                   btf_plank_time_t *t, btf_error_t *err)
{
  if (n_steps < 1 || n_steps > s->n_steps)
    return btf_error_set(err, BTF_ERANGE, "plan: %d steps of %d", n_steps, s->n_steps);
  memset(t, 0, sizeof *t);
  double *end_s = malloc(sizeof(double) * s->n_steps), total;
  if (!end_s) return btf_error_set(err, BTF_ENOMEM, "plan: out of memory");
  int rc = btf_plan_schedule_time(&m->timing, s, end_s, &total, err);
  if (!rc) t->total_s = end_s[n_steps - 1];
  free(end_s);
  for (int k = 0; k < n_steps; k++) {
    t->frames += s->steps[k].n_exp;
    for (int e = 0; e < s->steps[k].n_exp; e++) t->exposure_sum_s += s->steps[k].exposures_s[e];
  }
  t->steps = n_steps;
  return rc;
}

int btf_plank_capture(const btf_plan_t *m, const btf_data_t *truth, btf_schedule_t *sch,
                      uint64_t seed, int noise_free, float *Y, uint8_t *mask, long *n_retakes,
                      btf_error_t *err)
{
  return btf_simscan_capture(m->rig, &m->cam, &m->expo, truth, sch, seed, noise_free, Y, mask,
                             n_retakes, err);
}

int btf_plank_rows(const btf_rig_t *rig, const btf_schedule_t *sch, int n_steps,
                   const float *U, int d, float *A, btf_error_t *err)
{
  if (n_steps < 0 || n_steps > sch->n_steps)
    return btf_error_set(err, BTF_ERANGE, "rows: %d steps of %d", n_steps, sch->n_steps);
  for (int k = 0; k < n_steps; k++) {
    int rc = btf_sched_rows(sch, rig, U, d, k, A + (size_t)k * rig->n_cam * d, err);
    if (rc) return rc;
  }
  return 0;
}

void btf_plank_recon_opts(btf_recon_opts_t *o, const float *U, int n_lv, int d, int multiplexed)
{
  btf_recon_opts_product(o, U, n_lv, d, multiplexed);
  /* A frame's non-finite entries never reach here (the merge gives finite
   * radiance); masking them instead of failing keeps one bad pixel from
   * losing the scan. */
  o->mask_nonfinite = 1;
}

int btf_plank_recon(const btf_rig_t *rig, const btf_cam_model_t *cam, const float *U,
                    const float *sigma, int d, const btf_schedule_t *sch, int n_steps,
                    int multiplexed, const float *Y, const uint8_t *mask, float *V,
                    btf_recon_info_t *info, btf_error_t *err)
{
  int m = n_steps * rig->n_cam;
  float *A = malloc(sizeof(float) * (size_t)m * d);
  float *nz = cam ? btf_simscan_noise(cam, sch, rig->n_cam) : NULL;
  if (!A || (cam && !nz)) {
    free(A), free(nz);
    return btf_error_set(err, BTF_ENOMEM, "recon: out of memory");
  }
  int rc = btf_plank_rows(rig, sch, n_steps, U, d, A, err);
  btf_recon_opts_t o;
  btf_plank_recon_opts(&o, U, btf_rig_n_lv(rig), d, multiplexed);
  o.row_noise = nz;
  if (!rc)
    rc = btf_recon_solve(A, m, d, Y, btf_rig_n_tx(rig), mask, sigma, &o, V, info, err);
  free(A), free(nz);
  return rc;
}

int btf_plank_pick(const double *pred_err, const double *time_s, int n, double budget_s)
{
  int best = -1;
  for (int i = 0; i < n; i++)
    if ((budget_s <= 0 || time_s[i] <= budget_s) && isfinite(pred_err[i]) &&
        (best < 0 || pred_err[i] < pred_err[best]))
      best = i;
  if (best < 0) return -1;
  int fast = best;
  for (int i = 0; i < n; i++)
    if ((budget_s <= 0 || time_s[i] <= budget_s) && pred_err[i] <= 1.02 * pred_err[best] &&
        time_s[i] < time_s[fast])
      fast = i;
  return fast;
}

int btf_plank_choose(const btf_plan_t *m, const float *U, const float *sigma, int d,
                     const btf_data_t *proxy, const btf_plank_cand_t *cand, int n_cand,
                     double budget_s, uint64_t seed, double *pred_err, double *pred_time_s,
                     int *pick, btf_error_t *err)
{
  const btf_rig_t *rig = m->rig;
  int n_tx = btf_rig_n_tx(rig), n_lv = btf_rig_n_lv(rig);
  double *pe = calloc(n_cand, sizeof *pe), *pt = calloc(n_cand, sizeof *pt);
  float *V = malloc(sizeof(float) * (size_t)d * n_tx);
  float *xh = btf_alloc(sizeof(float) * (size_t)n_lv * n_tx);
  int rc = 0;
  if (!pe || !pt || !V || !xh) {
    rc = btf_error_set(err, BTF_ENOMEM, "plan K: out of memory");
    goto out;
  }
  for (int i = 0; i < n_cand && !rc; i++) {
    btf_schedule_t sch;
    rc = btf_plank_schedule(m, cand[i].code, cand[i].s, cand[i].n_s, &sch, err);
    if (rc) break;
    pt[i] = sch.predicted_s;
    size_t rows = (size_t)sch.n_steps * rig->n_cam;
    float *Y = malloc(sizeof(float) * rows * n_tx);
    uint8_t *mk = malloc(rows * n_tx);
    if (!Y || !mk) rc = btf_error_set(err, BTF_ENOMEM, "plan K: out of memory");
    if (!rc) rc = btf_plank_capture(m, proxy, &sch, seed, 0, Y, mk, NULL, err);
    if (!rc)
      rc = btf_plank_recon(rig, &m->cam, U, sigma, d, &sch, sch.n_steps,
                           cand[i].code->k_max > 1, Y, mk, V, NULL, err);
    if (!rc) {
      btf_expand(U, n_lv, d, V, n_tx, xh);
      btf_metrics_t mt;
      rc = btf_metrics_compute(proxy->m, xh, (size_t)n_lv * n_tx, &mt);
      pe[i] = mt.log_rmse; /* plan-k.h: the metric the proxy ranks best by */
    }
    free(Y);
    free(mk);
    btf_sched_free(&sch);
  }
  if (rc) goto out;
  *pick = btf_plank_pick(pe, pt, n_cand, budget_s);
  if (*pick < 0) {
    rc = btf_error_set(err, BTF_ERANGE, "plan K: no candidate fits %.0f s", budget_s);
    goto out;
  }
  if (pred_err) memcpy(pred_err, pe, sizeof(double) * n_cand);
  if (pred_time_s) memcpy(pred_time_s, pt, sizeof(double) * n_cand);
out:
  free(pe);
  free(pt);
  free(V);
  btf_free(xh);
  return rc;
}

double btf_plank_fit_lambda(const btf_rig_t *rig, const btf_code_t *code)
{
  btf_schedule_t s = {0};
  s.n_led = code->n_led, s.n_rot = rig->n_rot, s.n_pat = code->n_pat, s.P = code->P;
  s.n_steps = code->n_pat;
  s.steps = calloc((size_t)code->n_pat, sizeof *s.steps);
  btf_logmux_rows_t rows = {0};
  double lam = 0;
  if (s.steps) {
    for (int p = 0; p < code->n_pat; p++) s.steps[p].pat = p;
    if (!btf_sched_logmux_rows(&s, rig, NULL, s.n_steps, &rows, NULL)) {
      lam = btf_logfit_lambda_auto(rig, &rows);
      btf_sched_logmux_rows_free(&rows);
    }
  }
  free(s.steps);
  return lam;
}

int btf_plank_design_opts(const btf_rig_t *rig, const btf_logbasis_t *lb, const btf_code_t *code,
                          float *gain, btf_select_opts_t *so, btf_error_t *err)
{
  const double lam = btf_plank_fit_lambda(rig, code);
  if (!(lam > 0)) return btf_error_set(err, BTF_ENOMEM, "design: out of memory");
  for (int l = 0; l < lb->n_lv; l++) gain[l] = (float)(lb->ref[l] + lb->eps);
  btf_select_opts_default(so);
  so->greedy = BTF_GREEDY_BAYES;
  so->lambda = lam * sqrt(lb->n_cols > 0 ? lb->n_cols : 1);
  so->lv_gain = gain;
  return 0;
}

double btf_plank_basis_own(const btf_logbasis_t *lb)
{
  return lb->loo_ms > 0 ? lb->loo_ms : lb->tail_ms;
}

int btf_plank_expected(const btf_rig_t *rig, const btf_logbasis_t *lb,
                       const btf_cam_model_t *cam, const btf_code_t *code,
                       const btf_schedule_t *sch, double lambda, double gamma, double *total,
                       btf_expected_t *ex, btf_error_t *err)
{
  btf_expected_t e;
  int rc = btf_expected_error_sample(rig, lb, cam, code, sch, lambda, gamma, PLANK_EXPECT_PTS, 1,
                                     &e, err);
  if (rc) return rc;
  if (ex) *ex = e;
  const double own = btf_plank_basis_own(lb);
  *total = own > 0 ? sqrt(e.ms + own) : NAN;
  return 0;
}
