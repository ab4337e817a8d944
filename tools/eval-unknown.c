/* eval-unknown.c — btfd's default scan of samples the database does not
 * hold (model in eval-unknown.h). Memory: one sample (n_lv x n_tx floats),
 * its frames and the two expansions at a time. Cost per sample: one
 * capture, btfd's final log fit with its posterior, the held-out fit and
 * one Eq. 6 solve (at `small`, about 20 s). */
#include "tools/eval-unknown.h"
#include "sim/outside.h"
#include "sim/sim.h"
#include "simscan/simscan.h"
#include "tools/btf-tool.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

enum { S_PROXY, S_HOLD, S_BRIGHT, S_DARK, S_FABRIC, S_METAL, S_OUT_A, S_OUT_B, S_OUT_BRIGHT,
       N_SAMPLES };

/* Sample k of the sets into *B (allocated). */
static int make_sample(int k, const btf_rig_t *rig, const btf_data_t *hold,
                       const btf_data_t *proxy, btf_data_t *B, char *name, size_t nn,
                       const char **set, btf_error_t *err)
{
  static const char *const out_cls[] = {"outside-a", "outside-b", "outside-bright"};
  if (k == S_PROXY) hold = proxy;
  if (k <= S_DARK) {
    const double scale = k <= S_HOLD ? 1 : k == S_BRIGHT ? 100 : 0.01;
    snprintf(name, nn, k <= S_HOLD ? "%s" : k == S_BRIGHT ? "%s x100" : "%s /100", hold->name);
    *set = k == S_PROXY ? "training" : k == S_HOLD ? "in-class" : "out-of-range";
    int rc = btf_data_alloc(B, rig, name);
    if (rc) return btf_error_set(err, rc, "unknown samples: out of memory");
    for (size_t i = 0; i < (size_t)B->n_lv * B->n_tx; i++) B->m[i] = (float)(hold->m[i] * scale);
    return 0;
  }
  if (k == S_FABRIC || k == S_METAL) {
    const char *cls = k == S_FABRIC ? "fabric" : "metal";
    snprintf(name, nn, "%s-00", cls);
    *set = "cross-class";
    return btf_sim_render(rig, cls, btf_sim_sample_seed(cls, 1, 0), B, err);
  }
  const char *cls = out_cls[k - S_OUT_A];
  snprintf(name, nn, "%s-00", cls);
  *set = "out-of-range";
  btf_outside_params_t p;
  int rc = btf_outside_params_class(cls, btf_outside_sample_seed(cls, 1, 0), &p, err);
  return rc ? rc : btf_outside_render(rig, &p, B, err);
}

static int add_row(btf_unk_t *u, btf_unk_row_t **r)
{
  if (u->n == u->cap) {
    int cap = u->cap ? 2 * u->cap : 16;
    btf_unk_row_t *p = realloc(u->r, sizeof *p * (size_t)cap);
    if (!p) return BTF_ENOMEM;
    u->r = p, u->cap = cap;
  }
  *r = &u->r[u->n++];
  memset(*r, 0, sizeof **r);
  return 0;
}

/* One sample through the product's path into row r. */
static int scan_one(const btf_plan_t *plan, const btf_logbasis_t *lb, const float *U,
                    const float *sigma, int d, const btf_schedule_t *sched, const btf_data_t *B,
                    uint64_t seed, int noise_free, const btf_logest_t *est,
                    const btf_logest_t *def_est, int n_min, double budget_s, btf_unk_row_t *r,
                    btf_error_t *err)
{
  const btf_rig_t *rig = plan->rig;
  const int n_lv = btf_rig_n_lv(rig), n_tx = btf_rig_n_tx(rig), nc = rig->n_cam;
  btf_schedule_t s = *sched;
  const size_t ny = (size_t)s.n_steps * nc * n_tx, nx = (size_t)n_lv * n_tx;
  s.steps = malloc(sizeof *s.steps * (size_t)s.n_steps);
  float *Y = malloc(sizeof(float) * ny), *xh = btf_alloc(sizeof(float) * nx);
  float *V = malloc(sizeof(float) * (size_t)d * n_tx);
  uint8_t *mk = malloc(ny);
  int rc = 0;
  if (!s.steps || !Y || !xh || !V || !mk) {
    rc = btf_error_set(err, BTF_ENOMEM, "unknown samples: out of memory");
    goto out;
  }
  /* a copy: the capture writes the exposures it took into the steps */
  memcpy(s.steps, sched->steps, sizeof *s.steps * (size_t)s.n_steps);
  if ((rc = btf_plank_capture(plan, B, &s, seed, noise_free, Y, mk, &r->retakes, err))) goto out;
  /* a rig-time budget (the fallback extension): the longest prefix of at
   * least n_min steps whose rig time, as captured, fits it, as btfd's
   * executor stops adding steps (frames past it are never taken) */
  btf_plank_time_t t;
  const btf_simscan_cut_t cut = {.timing = plan->timing, .budget_s = budget_s, .n_min = n_min};
  if (budget_s > 0 && (rc = btf_simscan_cut_steps(&cut, &s, &s.n_steps, err))) goto out;
  size_t sat = 0;
  const size_t ny_run = (size_t)s.n_steps * nc * n_tx;
  for (size_t e = 0; e < ny_run; e++) sat += !mk[e];
  r->sat_frac = (double)sat / (double)ny_run;
  if ((rc = btf_plank_time(plan, &s, s.n_steps, &t, err))) goto out;
  r->rig_time_s = t.total_s;
  r->steps = s.n_steps;
  /* btfd's final solve, its held-out check, its estimate and its flags */
  btf_logfit_opts_t fo;
  btf_logfit_opts_default(&fo);
  btf_simscan_fit_t fit;
  if ((rc = btf_simscan_logfit(rig, noise_free ? NULL : &plan->cam, lb, &fo, &s, Y, mk, B, NULL,
                               &fit, err)))
    goto out;
  r->m4l = fit.m;
  r->level = fit.info.level;
  r->heldout = fit.ho.frame_log_rmse;
  /* a scan the budget cut: the calibration btfd reads it with
   * (btf_logest_pick: the default's when no added step ran), at that many
   * steps */
  if (budget_s > 0 && def_est && def_est->e0 > 0)
    est = btf_logest_pick(def_est, est, s.n_steps, n_min);
  const btf_logest_t at = btf_logest_at(est, s.n_steps);
  if (s.n_steps < sched->n_steps && at.e0 > 0) est = &at;
  r->estimate = btf_logest_apply(est, r->heldout);
  r->clamped = fit.info.n_clamped;
  r->unconverged = fit.info.n_unconverged;
  json_t *w = json_array();
  r->n_warn = btf_logfit_flags(&fit.info, &fit.ho, est, r->sat_frac, r->retakes, n_lv, n_tx, w);
  for (size_t i = 0; i < json_array_size(w); i++) {
    size_t l = strlen(r->warnings);
    snprintf(r->warnings + l, sizeof r->warnings - l, "%s%s", i ? "; " : "",
             json_string_value(json_array_get(w, i)));
  }
  json_decref(w);
  /* Eq. 6 on the same frames */
  rc = btf_plank_recon(rig, noise_free ? NULL : &plan->cam, U, sigma, d, &s, s.n_steps, 1, Y, mk,
                       V, NULL, err);
  if (!rc) btf_expand(U, n_lv, d, V, n_tx, xh);
  if (!rc) rc = btf_metrics_compute(B->m, xh, nx, &r->m6);
out:
  free(s.steps), free(Y), free(V), free(mk);
  btf_free(xh);
  return rc;
}

/* Early stop on the estimate, offline: the held-out leather captured once
 * through the schedule, then for every prefix of k steps (from the first
 * that gives d rows, as btfd's rule) the final fit of those k steps, its
 * estimate and its true log-RMSE, and the rig time of the k steps. The
 * daemon checks on a texel subset while it runs; this checks all of them.
 * The full schedule's point is full, the same leather's row scanned through
 * sched (scan_one: the same capture, seed and fit), not fitted again. */
static int stop_curve(const btf_plan_t *plan, const btf_logbasis_t *lb, int d,
                      const btf_schedule_t *sched, int passes, const btf_data_t *B, uint64_t seed,
                      int noise_free, const btf_logest_t *est, const btf_unk_row_t *full,
                      int fold, btf_unk_t *out, btf_error_t *err)
{
  const btf_rig_t *rig = plan->rig;
  const int nc = rig->n_cam, n_tx = btf_rig_n_tx(rig);
  btf_schedule_t s = *sched;
  const size_t ny = (size_t)s.n_steps * nc * n_tx;
  s.steps = malloc(sizeof *s.steps * (size_t)s.n_steps);
  float *Y = malloc(sizeof(float) * ny);
  uint8_t *mk = malloc(ny);
  int rc = !s.steps || !Y || !mk ? btf_error_set(err, BTF_ENOMEM, "early stop: out of memory") : 0;
  if (!rc) {
    memcpy(s.steps, sched->steps, sizeof *s.steps * (size_t)s.n_steps);
    rc = btf_plank_capture(plan, B, &s, seed, noise_free, Y, mk, NULL, err);
  }
  btf_logfit_opts_t fo;
  btf_logfit_opts_default(&fo);
  const int k0 = btf_logest_min_steps(d, nc), n_full = s.n_steps;
  /* about 16 prefixes (each a final fit: 15 s at `small`), the last always */
  const int stride = n_full - k0 > 16 ? (n_full - k0 + 15) / 16 : 1;
  for (int k = k0; !rc && k < n_full && out->n_stop < BTF_UNK_MAX_STOP; k += stride) {
    btf_schedule_t p = s;
    p.n_steps = k;
    btf_simscan_fit_t fit;
    btf_plank_time_t t;
    rc = btf_simscan_logfit(rig, noise_free ? NULL : &plan->cam, lb, &fo, &p, Y, mk, B, NULL,
                            &fit, err);
    if (!rc) rc = btf_plank_time(plan, &s, k, &t, err);
    if (rc) break;
    btf_unk_stop_t *q = &out->stop[out->n_stop++];
    q->fold = fold, q->steps = k, q->n_s = n_full, q->passes = passes;
    q->rig_time_s = t.total_s;
    q->log_rmse = fit.m.log_rmse;
    const btf_logest_t at = btf_logest_at(est, k);
    q->estimate = btf_logest_apply(&at, fit.ho.frame_log_rmse);
    q->final = btf_logest_final(est, k, fit.ho.frame_log_rmse);
    q->e0 = est->e0;
  }
  if (!rc && k0 <= n_full && out->n_stop < BTF_UNK_MAX_STOP) {
    btf_unk_stop_t *q = &out->stop[out->n_stop++];
    q->fold = fold, q->steps = n_full, q->n_s = n_full, q->passes = passes;
    q->rig_time_s = full->rig_time_s;
    q->log_rmse = full->m4l.log_rmse;
    q->estimate = full->estimate;
    q->final = full->estimate;
    q->e0 = est->e0;
  }
  free(s.steps), free(Y), free(mk);
  return rc;
}

/* The estimate's calibration of sched, as btfd's defaults make it for
 * their schedule: the proxy as the reference, sim/'s fabric, metal and
 * dark calibration samples (never this set's samples); cut: a fallback
 * union's budget (NULL: none). */
static int calibrate(const btf_plan_t *plan, const btf_logbasis_t *lb,
                     const btf_schedule_t *sched, const btf_simscan_cut_t *cut,
                     const btf_data_t *proxy, uint64_t seed, int noise_free, int fold,
                     btf_logest_t *est, btf_simscan_point_t *pts, btf_error_t *err)
{
  btf_logfit_opts_t fo;
  btf_logfit_opts_default(&fo);
  int rc = btf_simscan_calibrate(plan->rig, &plan->cam, &plan->expo, lb, &fo, sched, cut, proxy,
                                 NULL, 1, seed ^ 0xca1ULL, noise_free, est, pts, err);
  if (!rc)
    BTF_INFO("eval", "fold %d, n_s %d: estimate calibrated on %d samples: e0 %.3f, r0 %.4f, c "
             "%.3g, %d reference prefixes", fold, sched->n_steps, est->n_cal, est->e0, est->r0,
             est->c, est->n_k);
  return rc;
}

/* Sample k of the sets through sched, estimated with est, into row r. */
static int scan_sample(int k, const btf_plan_t *plan, const btf_logbasis_t *lb, const float *U,
                       const float *sigma, int d, const btf_schedule_t *sched,
                       const btf_data_t *holdout, const btf_data_t *proxy, int fold,
                       uint64_t seed, int noise_free, const btf_logest_t *est,
                       const btf_logest_t *def_est, int n_min, double budget_s,
                       btf_unk_row_t *r, btf_error_t *err)
{
  btf_data_t B = {0};
  const char *set;
  char name[64];
  memset(r, 0, sizeof *r);
  int rc = make_sample(k, plan->rig, holdout, proxy, &B, name, sizeof name, &set, err);
  r->fold = fold;
  r->n_s = sched->n_steps;
  snprintf(r->sample, sizeof r->sample, "%s", name);
  snprintf(r->set, sizeof r->set, "%s", rc ? "" : set);
  snprintf(r->holdout, sizeof r->holdout, "%s", holdout->name);
  if (!rc)
    rc = scan_one(plan, lb, U, sigma, d, sched, &B, seed, noise_free, est, def_est, n_min,
                  budget_s, r,
                  err);
  if (!rc)
    BTF_INFO("eval", "fold %d, %s (%s) at n_s %d: log-RMSE %.3f (Eq. 6 %.3f), rig %.0f s, %ld "
             "retakes, level %.3g, held-out %.3f, estimate %.3f, %s", fold, name, set, r->n_s,
             r->m4l.log_rmse, r->m6.log_rmse, r->rig_time_s, r->retakes, r->level, r->heldout,
             r->estimate, r->n_warn ? r->warnings : "ok");
  btf_data_free(&B);
  return rc;
}

int btf_eval_unknown_stop(const btf_plan_t *plan, const btf_logbasis_t *lb, const float *U,
                          const float *sigma, int d, const btf_schedule_t *sched, int passes,
                          int ext, const btf_data_t *holdout, const btf_data_t *proxy, int fold,
                          uint64_t seed, int noise_free, btf_unk_t *out, btf_error_t *err)
{
  btf_logest_t est;
  btf_unk_row_t own;
  int rc = calibrate(plan, lb, sched, NULL, proxy, seed, noise_free, fold, &est, NULL, err);
  /* what extending the scan would buy: every sample through the long
   * schedule, as through the default one; without ext the held-out leather
   * alone, for the full schedule's point */
  const btf_unk_row_t *hold_row = NULL;
  for (int k = 0; k < N_SAMPLES && !rc; k++) {
    if (!ext && k != S_HOLD) continue;
    if (ext && out->n_ext >= BTF_UNK_MAX_EXT) break;
    btf_unk_row_t *r = ext ? &out->ext[out->n_ext++] : &own;
    rc = scan_sample(k, plan, lb, U, sigma, d, sched, holdout, proxy, fold, seed, noise_free,
                     &est, NULL, 0, 0, r, err);
    if (k == S_HOLD) hold_row = r;
  }
  if (!rc && hold_row)
    rc = stop_curve(plan, lb, d, sched, passes, holdout, seed, noise_free, &est, hold_row, fold,
                    out, err);
  return rc;
}

int btf_eval_unknown_fallback(const btf_plan_t *plan, const btf_logbasis_t *lb, const float *U,
                              const float *sigma, int d, const btf_schedule_t *sched,
                              const btf_data_t *holdout, const btf_data_t *proxy, int fold,
                              int n_min, double budget_s, uint64_t seed, int noise_free,
                              btf_unk_t *out, btf_error_t *err)
{
  btf_logest_t est;
  const btf_simscan_cut_t cut = {.timing = plan->timing, .budget_s = budget_s, .n_min = n_min};
  int rc = calibrate(plan, lb, sched, budget_s > 0 ? &cut : NULL, proxy, seed, noise_free, fold,
                     &est, NULL, err);
  snprintf(out->fb_code, sizeof out->fb_code, "%s", sched->code_name);
  /* the fold's default-schedule calibration (btf_eval_unknown_fold) */
  const btf_logest_t *def = fold < BTF_UNK_MAX_FOLDS && out->est[fold].e0 > 0 ? &out->est[fold]
                                                                            : NULL;
  for (int k = 0; k < N_SAMPLES && !rc && out->n_fb < BTF_UNK_MAX_EXT; k++)
    rc = scan_sample(k, plan, lb, U, sigma, d, sched, holdout, proxy, fold, seed, noise_free,
                     &est, def, n_min, budget_s, &out->fb[out->n_fb++], err);
  return rc;
}

int btf_eval_unknown_fold(const btf_plan_t *plan, const btf_logbasis_t *lb, const float *U,
                          const float *sigma, int d, const btf_schedule_t *sched,
                          const btf_data_t *holdout, const btf_data_t *proxy, int fold,
                          uint64_t seed, int noise_free, btf_unk_t *out, btf_error_t *err)
{
  btf_logest_t est;
  btf_simscan_point_t pts[BTF_SIMSCAN_NCAL + 1];
  int rc = calibrate(plan, lb, sched, NULL, proxy, seed, noise_free, fold, &est, pts, err);
  if (rc) return rc;
  if (out->n_cal + BTF_SIMSCAN_NCAL + 1 <= BTF_UNK_MAX_CAL)
    for (int k = 0; k <= BTF_SIMSCAN_NCAL; k++) {
      out->cal[out->n_cal] = pts[k];
      out->cal_fold[out->n_cal++] = fold;
    }
  if (fold < BTF_UNK_MAX_FOLDS) out->est[fold] = est;
  for (int k = 0; k < N_SAMPLES && !rc; k++) {
    btf_unk_row_t *r;
    if ((rc = add_row(out, &r))) return btf_error_set(err, rc, "unknown samples: out of memory");
    rc = scan_sample(k, plan, lb, U, sigma, d, sched, holdout, proxy, fold, seed, noise_free,
                     &est, NULL, 0, 0, r, err);
    if (!rc && k == S_HOLD)
      rc = stop_curve(plan, lb, d, sched, 1, holdout, seed, noise_free, &est, r, fold, out, err);
  }
  return rc;
}

void btf_eval_unknown_free(btf_unk_t *u)
{
  free(u->r);
  memset(u, 0, sizeof *u);
}

/* The fold's row of a set ("in-class", "training"), or NULL. */
static const btf_unk_row_t *set_row(const btf_unk_t *u, int fold, const char *set)
{
  for (int k = 0; k < u->n; k++)
    if (u->r[k].fold == fold && !strcmp(u->r[k].set, set)) return &u->r[k];
  return NULL;
}

static int dbl_cmp(const void *a, const void *b)
{
  const double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

/* One CSV row of a scan (unknown.csv, fallback.csv); n_s: the steps it
 * stands for (the schedule's, or those a budget left). */
#define CSV_HEAD "fold,holdout,sample,set,n_s,rig_time_s,retakes,saturated_frac,log_rmse," \
                 "mean_rel,eq6_log_rmse,eq6_mean_rel,level,heldout_residual,estimate," \
                 "clamped,unconverged,verdict,warnings"
static void csv_row(FILE *f, const btf_unk_row_t *r, int n_s)
{
  fprintf(f, "%d,%s,%s,%s,%d,%.2f,%ld,%.3g,%.5g,%.5g,%.5g,%.5g,%.4g,%.4g,%.4g,%ld,%ld,%s,\"%s\"\n",
          r->fold, r->holdout, r->sample, r->set, n_s, r->rig_time_s, r->retakes, r->sat_frac,
          r->m4l.log_rmse, r->m4l.mean_rel, r->m6.log_rmse, r->m6.mean_rel, r->level,
          r->heldout, r->estimate, r->clamped, r->unconverged, r->n_warn ? "warning" : "ok",
          r->warnings);
}

/* OUT/fallback.csv and OUT/fallback.md: the fallback extension's rows
 * beside the default scan's. */
static int write_fallback(const char *out_dir, const btf_unk_t *u, btf_error_t *err)
{
  char path[4200];
  snprintf(path, sizeof path, "%s/fallback.csv", out_dir);
  FILE *f = fopen(path, "w");
  if (!f) return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  fprintf(f, "schedule,%s\n", CSV_HEAD);
  for (int i = 0; i < u->n_fb; i++) {
    fprintf(f, "%s,", u->fb_code);
    csv_row(f, &u->fb[i], u->fb[i].steps);
  }
  int bad = fclose(f) != 0;
  snprintf(path, sizeof path, "%s/fallback.md", out_dir);
  f = bad ? NULL : fopen(path, "w");
  if (!f) return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  /* extending with another code: the default, then the fallback's steps */
    fprintf(f, "# Extending the scan with the fallback code (%s)\n\n"
               "The default schedule, then %s steps selected on the fold's basis, as many as "
               "fit %.0fx the default's predicted rig time (patterns.h btf_plan_fallback), "
               "captured and fitted as above, calibrated as btfd calibrates the union: at the "
               "budget's cut, a scan left at the default's steps read with the default's "
               "calibration. "
               "\"Extends\": btfd's rule, the default scan's verdict reads \"sample outside "
               "the basis\"; \"adaptive\" is then the extended scan's result, else the "
               "default's. \"Meets\" is issue 18's target: log-RMSE at most 2x the in-class "
               "default scan's, rig time at most 3x its.\n\n"
               "| fold | sample | set | default log-RMSE | extended log-RMSE | ÷ | Eq. 6 | "
               "extended rig time ÷ in-class default | estimate | extends | adaptive "
               "log-RMSE | meets |\n"
               "|---|---|---|---|---|---|---|---|---|---|---|---|\n",
            u->fb_code, BTF_EVAL_FALLBACK_CODE, BTF_EVAL_FALLBACK_BUDGET);
    int n_o = 0, n_m = 0, n_m0 = 0, n_x = 0, n_xi = 0, n_i = 0;
    for (int i = 0; i < u->n_fb; i++) {
      const btf_unk_row_t *x = &u->fb[i], *d0 = NULL, *h = set_row(u, x->fold, "in-class");
      for (int k = 0; k < u->n; k++)
        if (u->r[k].fold == x->fold && !strcmp(u->r[k].sample, x->sample)) d0 = &u->r[k];
      if (!d0 || !h) continue;
      const int ext = strstr(d0->warnings, "outside the basis") != NULL;
      const btf_unk_row_t *a = ext ? x : d0;
      const int meets = a->m4l.log_rmse <= 2 * h->m4l.log_rmse &&
                        a->rig_time_s <= 3 * h->rig_time_s;
      const int meets0 = d0->m4l.log_rmse <= 2 * h->m4l.log_rmse &&
                         d0->rig_time_s <= 3 * h->rig_time_s;
      if (strcmp(x->set, "training") && strcmp(x->set, "in-class"))
        n_o++, n_m += meets, n_m0 += meets0, n_x += ext;
      else
        n_i++, n_xi += ext;
      fprintf(f, "| %d | %s | %s | %.3f | %.3f | %.2f | %.3f | %.2f | %.3f | %s | %.3f | %s |\n",
              x->fold, x->sample, x->set, d0->m4l.log_rmse, x->m4l.log_rmse,
              x->m4l.log_rmse / d0->m4l.log_rmse, x->m6.log_rmse, x->rig_time_s / h->rig_time_s,
              x->estimate, ext ? "yes" : "no", a->m4l.log_rmse, meets ? "yes" : "no");
    }
    fprintf(f, "\nOf %d cross-class and out-of-range samples, btfd's rule extends %d, and %d "
               "meet the target with it, against %d through the default scan alone. It extends "
               "%d of %d training and in-class scans.\n", n_o, n_x, n_m, n_m0, n_xi, n_i);
    /* the estimate on the extended frames, as the result reports it */
    int n_e = 0, n_in = 0;
    double q[BTF_UNK_MAX_EXT];
    for (int i = 0; i < u->n_fb; i++) {
      const btf_unk_row_t *x = &u->fb[i];
      if (!(isfinite(x->estimate) && x->m4l.log_rmse > 0)) continue;
      q[n_e] = x->estimate / x->m4l.log_rmse;
      n_in += q[n_e] >= 0.5 && q[n_e] <= 2;
      n_e++;
    }
    if (n_e) {
      qsort(q, (size_t)n_e, sizeof *q, dbl_cmp);
      fprintf(f, "The estimate (the extended schedule's calibration, at the steps taken) lands "
                 "within 2x of the true log-RMSE in %d of %d scans (estimate ÷ true: %.2f, "
                 "median %.2f, %.2f).\n", n_in, n_e, q[0], q[n_e / 2], q[n_e - 1]);
    }
    if (fclose(f)) return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  return 0;
}

int btf_eval_unknown_write(const char *out_dir, const btf_unk_t *u, btf_error_t *err)
{
  char path[4200];
  snprintf(path, sizeof path, "%s/unknown.csv", out_dir);
  FILE *f = fopen(path, "w");
  if (!f) return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  fprintf(f, "%s\n", CSV_HEAD);
  for (int i = 0; i < u->n; i++) csv_row(f, &u->r[i], u->r[i].n_s);
  int bad = fclose(f) != 0;
  snprintf(path, sizeof path, "%s/unknown.md", out_dir);
  f = bad ? NULL : fopen(path, "w");
  if (!f) return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  fprintf(f, "# btfd's default scan of samples the database does not hold\n\n"
             "Each fold's bases, and btfd's default schedule on them (the S-matrix at n_s = "
             "ceil(1.5 d / n_cam)), captured with the executor's auto exposure and fitted by "
             "btfd's final log fit (tools/eval-unknown.h). \"× in-class\" is the sample's "
             "log-RMSE over the held-out leather's, on the same fold; the rig time ratio "
             "likewise. Eq. 6 is the paper's solve of the same frames. Verdict: btfd's "
             "quality flags (docs/quality.md). \"× training's\" is the held-out frame residual "
             "over that of a training leather (the fold's proxy, in the basis) scanned the "
             "same way. \"Estimate\" is btfd's calibrated estimate of the log-RMSE "
             "(solver.h btf_logest_t), calibrated per fold as btfd's defaults calibrate "
             "their schedule (simscan/simscan.h: the proxy and sim/'s fabric, metal and dark "
             "samples, none of them in this table).\n\n"
             "| fold | sample | set | rig time | × in-class | retakes | saturated | log-RMSE "
             "| × in-class | Eq. 6 log-RMSE | level | held-out | × training's | estimate "
             "| ÷ true | verdict |\n"
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  for (int i = 0; i < u->n; i++) {
    const btf_unk_row_t *r = &u->r[i], *h = set_row(u, r->fold, "in-class"),
                        *tr = set_row(u, r->fold, "training");
    fprintf(f, "| %d | %s | %s | %.0f s | %.2f | %ld | %.2g%% | %.3f | %.2f | %.3f | %.3g | %.3f "
               "| %.2f | %.3f | %.2f | %s%s |\n",
            r->fold, r->sample, r->set, r->rig_time_s, h ? r->rig_time_s / h->rig_time_s : NAN,
            r->retakes, 100 * r->sat_frac, r->m4l.log_rmse,
            h ? r->m4l.log_rmse / h->m4l.log_rmse : NAN, r->m6.log_rmse, r->level, r->heldout,
            tr ? r->heldout / tr->heldout : NAN, r->estimate, r->estimate / r->m4l.log_rmse,
            r->n_warn ? "warning: " : "ok", r->n_warn ? r->warnings : "");
  }
  int n_bad = 0, n_silent = 0, n_target = 0, n_oor = 0, n_worse6 = 0;
  for (int i = 0; i < u->n; i++) {
    const btf_unk_row_t *r = &u->r[i], *h = set_row(u, r->fold, "in-class");
    if (!h || r == h || !strcmp(r->set, "training")) continue;
    n_oor++;
    const int meets = r->m4l.log_rmse <= 2 * h->m4l.log_rmse &&
                      r->rig_time_s <= 3 * h->rig_time_s;
    n_target += meets;
    n_bad += !meets;
    n_silent += !meets && !r->n_warn;
    n_worse6 += r->m4l.log_rmse > r->m6.log_rmse;
  }
  fprintf(f, "\nOf %d cross-class and out-of-range scans, %d meet the target (log-RMSE at most "
             "2x the in-class result, rig time at most 3x); of the %d that miss it, %d ended "
             "without a warning. btfd's log fit was worse than Eq. 6 on the same frames in %d.\n",
          n_oor, n_target, n_bad, n_silent, n_worse6);
  /* the estimate's calibration: within 2x of the true log-RMSE, per set */
  static const char *const sets[] = {"training", "in-class", "cross-class", "out-of-range"};
  fprintf(f, "\n## The estimate against the true log-RMSE\n\n"
             "| set | scans | estimate within 2x | estimate ÷ true (min, median, max) |\n"
             "|---|---|---|---|\n");
  int all_n = 0, all_in = 0;
  for (int k = 0; k < 4; k++) {
    double q[256];
    int n = 0, in = 0;
    for (int i = 0; i < u->n && n < 256; i++) {
      const btf_unk_row_t *r = &u->r[i];
      if (strcmp(r->set, sets[k])) continue;
      q[n] = r->estimate / r->m4l.log_rmse;
      in += q[n] >= 0.5 && q[n] <= 2;
      n++;
    }
    if (!n) continue;
    for (int i = 1; i < n; i++)  /* insertion sort: a few dozen rows */
      for (int j = i; j > 0 && !(q[j - 1] <= q[j]); j--) {
        double t = q[j];
        q[j] = q[j - 1], q[j - 1] = t;
      }
    fprintf(f, "| %s | %d | %d (%.0f%%) | %.2f, %.2f, %.2f |\n", sets[k], n, in, 100.0 * in / n,
            q[0], n % 2 ? q[n / 2] : 0.5 * (q[n / 2 - 1] + q[n / 2]), q[n - 1]);
    all_n += n, all_in += in;
  }
  fprintf(f, "| all | %d | %d (%.0f%%) | |\n", all_n, all_in,
          all_n ? 100.0 * all_in / all_n : NAN);
  fprintf(f, "\nThe calibration of each fold (est(r) = sqrt(e0^2 + c^2 (r^2b - r0^2b)), b = "
             "%.2f; solver.h): its samples' held-out residual r and true log-RMSE e.\n\n"
             "| fold | sample | r | e | retakes |\n|---|---|---|---|---|\n", BTF_LOGEST_B);
  for (int i = 0; i < u->n_cal; i++)
    fprintf(f, "| %d | %s | %.4f | %.3f | %ld |\n", u->cal_fold[i], u->cal[i].name, u->cal[i].r,
            u->cal[i].e, u->cal[i].retakes);
  fprintf(f, "\n| fold | e0 | r0 | c | samples that set c |\n|---|---|---|---|---|\n");
  for (int k = 0; k < BTF_UNK_MAX_FOLDS; k++)
    if (u->est[k].e0 > 0)
      fprintf(f, "| %d | %.3f | %.4f | %.3f | %d |\n", k, u->est[k].e0, u->est[k].r0,
              u->est[k].c, u->est[k].n_cal);
  /* early stop on the estimate (the target: in class, >= 30% less
   * rig time at <= 10% more log-RMSE than the full schedule) */
  fprintf(f, "\n## Early stop on the estimate (held-out leather)\n\n"
             "Prefixes of the schedule, from the first with d rows (about 16 of them, the "
             "full schedule last): the final fit of those steps, btfd's estimate for that "
             "many steps (btf_logest_at: anchored at the reference's error on the same "
             "prefix) and the true log-RMSE. Two schedules per fold: btfd's default and one "
             "3x as long, each calibrated as btfd calibrates a schedule. The rule stops at "
             "the first prefix whose estimate is at most the target; targets are given as "
             "multiples of the schedule's e0 (the training leather's log-RMSE through the "
             "full schedule, which the calibration file records).\n\n"
             "| fold | steps | rig time | estimate | true log-RMSE |\n|---|---|---|---|---|\n");
  for (int i = 0; i < u->n_stop; i++) {
    const btf_unk_stop_t *q = &u->stop[i];
    fprintf(f, "| %d | %d of %d | %.0f s | %.3f | %.3f |\n", q->fold, q->steps, q->n_s,
            q->rig_time_s, q->estimate, q->log_rmse);
  }
  /* one curve per (fold, n_s, passes), in the order they were run */
  int curve[BTF_UNK_MAX_STOP], n_curve = 0;
  for (int i = 0; i < u->n_stop; i++) {
    const btf_unk_stop_t *q = &u->stop[i];
    int seen = 0;
    for (int c = 0; c < n_curve && !seen; c++) {
      const btf_unk_stop_t *p = &u->stop[curve[c]];
      seen = p->fold == q->fold && p->n_s == q->n_s && p->passes == q->passes;
    }
    if (!seen) curve[n_curve++] = i;
  }
  fprintf(f, "\nWhere each rule stops. \"÷ full\" is against the same schedule run to its end; "
             "\"÷ 1-pass\" against the same samples in one turntable pass, the scan a lab "
             "runs without early stop. \"Meets\" is the issue's in-class target: at most 0.7 "
             "of the 1-pass rig time at at most 1.1x its log-RMSE.\n\n"
             "| target | fold | schedule | stops at | rig time ÷ full | rig time ÷ 1-pass | "
             "log-RMSE ÷ 1-pass | meets |\n|---|---|---|---|---|---|---|---|\n");
  /* btfd's two rules: an absolute target (here a multiple of e0), and the
   * predicted gain (btf_logest_gain_reached, as the solver thread) */
  static const struct { int gain; double x; } rules[] = {
    {0, 1.05}, {0, 1.1}, {0, 1.2}, {0, 1.3}, {0, 1.5}, {1, 0.05}, {1, 0.1}, {1, 0.2}};
  for (size_t m = 0; m < sizeof rules / sizeof rules[0]; m++)
    for (int c = 0; c < n_curve; c++) {
      const int conv = rules[m].gain;
      const double x = rules[m].x;
      const btf_unk_stop_t *c0 = &u->stop[curve[c]], *hit = NULL, *full = NULL, *one = NULL;
      for (int i = 0; i < u->n_stop; i++) {
        const btf_unk_stop_t *q = &u->stop[i];
        if (q->fold != c0->fold || q->n_s != c0->n_s) continue;
        if (q->passes == 1 && q->steps == q->n_s) one = q;
        if (q->passes != c0->passes) continue;
        if (!hit && (conv ? btf_logest_gain_reached(q->estimate, q->final, x)
                          : q->estimate <= x * q->e0))
          hit = q;
        if (q->steps == q->n_s) full = q;
      }
      if (!full || !one) continue;
      if (!hit) hit = full;
      const double t1 = hit->rig_time_s / one->rig_time_s, e1 = hit->log_rmse / one->log_rmse;
      char rule[32];
      if (conv) snprintf(rule, sizeof rule, "gain < %.0f%%", 100 * x);
      else snprintf(rule, sizeof rule, "%.2f e0", x);
      fprintf(f, "| %s | %d | %d steps, %d pass%s | %d | %.2f | %.2f | %.2f | %s |\n",
              rule, c0->fold, c0->n_s, c0->passes, c0->passes > 1 ? "es" : "", hit->steps,
              hit->rig_time_s / full->rig_time_s, t1, e1,
              t1 <= 0.7 && e1 <= 1.1 ? "yes" : "no");
    }
  /* extending: the same samples through the 3x schedule */
  if (u->n_ext) {
    fprintf(f, "\n## Extending the scan: the same samples through a schedule 3x as long\n\n"
               "What the estimate could buy by extending a scan it flags: each sample through "
               "the fold's 3x schedule (calibrated as btfd calibrates it), against the default "
               "scan. \"Meets\" is issue 18's target: log-RMSE at most 2x the in-class "
               "default scan's, rig time at most 3x its.\n\n"
               "| fold | sample | set | default log-RMSE | 3x log-RMSE | ÷ | 3x rig time ÷ "
               "in-class default | 3x estimate | meets |\n"
               "|---|---|---|---|---|---|---|---|---|\n");
    int n_m = 0, n_m0 = 0, n_o = 0;
    for (int i = 0; i < u->n_ext; i++) {
      const btf_unk_row_t *x = &u->ext[i], *d0 = NULL, *h = set_row(u, x->fold, "in-class");
      for (int k = 0; k < u->n; k++)
        if (u->r[k].fold == x->fold && !strcmp(u->r[k].sample, x->sample)) d0 = &u->r[k];
      if (!d0 || !h) continue;
      const int meets = x->m4l.log_rmse <= 2 * h->m4l.log_rmse &&
                        x->rig_time_s <= 3 * h->rig_time_s;
      const int meets0 = d0->m4l.log_rmse <= 2 * h->m4l.log_rmse &&
                         d0->rig_time_s <= 3 * h->rig_time_s;
      if (strcmp(x->set, "training") && strcmp(x->set, "in-class"))
        n_o++, n_m += meets, n_m0 += meets0;
      fprintf(f, "| %d | %s | %s | %.3f | %.3f | %.2f | %.2f | %.3f | %s |\n", x->fold, x->sample,
              x->set, d0->m4l.log_rmse, x->m4l.log_rmse, x->m4l.log_rmse / d0->m4l.log_rmse,
              x->rig_time_s / h->rig_time_s, x->estimate, meets ? "yes" : "no");
    }
    fprintf(f, "\nOf %d cross-class and out-of-range samples, %d meet the target through the "
               "3x schedule, against %d through the default one.\n", n_o, n_m, n_m0);
  }
  if (fclose(f)) return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  return u->n_fb ? write_fallback(out_dir, u, err) : 0;
}
