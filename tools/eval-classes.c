/* eval-classes.c — `btf eval --classes` (eval-classes.h). */
#include "tools/eval-classes.h"
#include "tools/btf-tool.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

const char *const btf_ecl_class[BTF_ECL_NCLASS] = {"leather", "fabric", "metal", "broad"};

int btf_eval_classes_sample(const btf_plan_t *plan, const btf_logbasis_t *const *lb,
                            const btf_schedule_t *sched, const btf_data_t *B, int truth,
                            int fold, uint64_t seed, int noise_free, btf_ecl_t *out,
                            btf_error_t *err)
{
  const btf_rig_t *rig = plan->rig;
  const int nc = rig->n_cam, n_tx = btf_rig_n_tx(rig);
  if (out->n == out->cap) {
    int cap = out->cap ? 2 * out->cap : 16;
    btf_ecl_row_t *r = realloc(out->r, sizeof *r * (size_t)cap);
    if (!r) return btf_error_set(err, BTF_ENOMEM, "classes: out of memory");
    out->r = r, out->cap = cap;
  }
  btf_ecl_row_t *row = &out->r[out->n];
  memset(row, 0, sizeof *row);
  row->fold = fold, row->truth = truth;
  snprintf(row->sample, sizeof row->sample, "%s", B->name);
  btf_schedule_t s = *sched;
  const size_t ny = (size_t)s.n_steps * nc * n_tx;
  s.steps = malloc(sizeof *s.steps * (size_t)(s.n_steps ? s.n_steps : 1));
  float *Y = malloc(sizeof(float) * (ny ? ny : 1));
  uint8_t *mk = malloc(ny ? ny : 1);
  int rc = !s.steps || !Y || !mk ? btf_error_set(err, BTF_ENOMEM, "classes: out of memory") : 0;
  if (!rc) {
    /* a copy: the capture writes the exposures it took into the steps */
    memcpy(s.steps, sched->steps, sizeof *s.steps * (size_t)s.n_steps);
    rc = btf_plank_capture(plan, B, &s, seed, noise_free, Y, mk, NULL, err);
  }
  /* the first prefix: btfd's live rule (enough rows for the basis, 5
   * steps), then halfway, then the whole schedule */
  const int d = lb[0]->d, n_full = s.n_steps;
  int k0 = btf_logest_min_steps(d, nc);
  if (k0 > n_full) k0 = n_full;
  const int ks[BTF_ECL_NPREFIX] = {k0, (k0 + n_full + 1) / 2, n_full};
  btf_logfit_opts_t fo;
  btf_logfit_opts_default(&fo);
  for (int p = 0; !rc && p < BTF_ECL_NPREFIX; p++) {
    btf_schedule_t q = s;
    q.n_steps = ks[p];
    row->steps[p] = ks[p];
    btf_plank_time_t t;
    rc = btf_plank_time(plan, &s, ks[p], &t, err);
    row->rig_s[p] = t.total_s;
    for (int k = 0; !rc && k < BTF_ECL_NCLASS; k++) {
      btf_simscan_fit_t fit;
      rc = btf_simscan_logfit(rig, noise_free ? NULL : &plan->cam, lb[k], &fo, &q, Y, mk, B,
                              NULL, &fit, err);
      if (!rc) row->ho[p][k] = fit.ho.frame_log_rmse, row->e[p][k] = fit.m.log_rmse;
    }
  }
  free(s.steps), free(Y), free(mk);
  if (!rc) {
    out->n++;
    char hos[160] = "";
    for (int k = 0; k < BTF_ECL_NCLASS; k++)
      snprintf(hos + strlen(hos), sizeof hos - strlen(hos), "%s%s %.4f", k ? ", " : "",
               btf_ecl_class[k], row->ho[BTF_ECL_NPREFIX - 1][k]);
    BTF_INFO("eval", "fold %d, %s (%s): held-out residual %s", fold, row->sample,
             btf_ecl_class[truth], hos);
  }
  return rc;
}

/* The class the rule picks: the lowest held-out residual (a NaN never wins). */
/* the class of the lowest held-out residual among the first n */
static int pick(const double *ho, int n)
{
  int best = -1;
  for (int k = 0; k < n; k++)
    if (isfinite(ho[k]) && (best < 0 || ho[k] < ho[best])) best = k;
  return best;
}

/* the lowest (hi 0) or highest rig time (steps 0) or step count of prefix
 * p over the rows: each fold has its own schedule */
static double prefix_range(const btf_ecl_t *e, int p, int steps, int hi)
{
  double v = 0;
  for (int i = 0; i < e->n; i++) {
    const double x = steps ? e->r[i].steps[p] : e->r[i].rig_s[p];
    v = !i ? x : hi ? fmax(v, x) : fmin(v, x);
  }
  return v;
}

/* The confusion matrix of the choice among the first n classes on prefix
 * p, over the samples of those classes, and how many it gets right; a wrong
 * choice's cost is its log-RMSE against the right class's, both on the
 * whole schedule's frames. */
static void choice_table(FILE *f, const btf_ecl_t *e, int p, int n_cls)
{
  int conf[BTF_ECL_NCLASS][BTF_ECL_NCLASS] = {{0}}, right = 0, wrong_ok = 0, wrong = 0;
  double worst = 0;
  const int P = BTF_ECL_NPREFIX - 1;
  for (int i = 0; i < e->n; i++) {
    const btf_ecl_row_t *r = &e->r[i];
    const int c = pick(r->ho[p], n_cls);
    if (c < 0 || r->truth >= n_cls) continue;
    conf[r->truth][c]++;
    if (c == r->truth) {
      right++;
      continue;
    }
    const double ratio = r->e[P][c] / r->e[P][r->truth];
    wrong++;
    if (ratio <= 1.2) wrong_ok++;
    if (ratio > worst) worst = ratio;
  }
  const int n = right + wrong;
  fprintf(f, "| sample's class \\ chosen |");
  for (int k = 0; k < n_cls; k++) fprintf(f, " %s |", btf_ecl_class[k]);
  fprintf(f, "\n|---|");
  for (int k = 0; k < n_cls; k++) fprintf(f, "---|");
  fprintf(f, "\n");
  for (int t = 0; t < n_cls; t++) {
    fprintf(f, "| %s |", btf_ecl_class[t]);
    for (int k = 0; k < n_cls; k++) fprintf(f, " %d |", conf[t][k]);
    fprintf(f, "\n");
  }
  fprintf(f, "\n%d of %d right (%.0f%%; target 95%%)", right, n, n ? 100.0 * right / n : 0);
  if (wrong)
    fprintf(f, "; of the %d wrong, %d within 1.2x of the right class's log-RMSE on the whole "
               "schedule (worst %.2fx)", wrong, wrong_ok, worst);
  fprintf(f, ".\n\n");
}

int btf_eval_classes_write(const char *out, const char *preset, const btf_ecl_t *e,
                           btf_error_t *err)
{
  char path[4200];
  snprintf(path, sizeof path, "%s/classes.csv", out);
  FILE *f = fopen(path, "w");
  if (!f) return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  fprintf(f, "fold,sample,class,steps,rig_time_s,chosen,chosen_all");
  for (int k = 0; k < BTF_ECL_NCLASS; k++)
    fprintf(f, ",heldout_%s,log_rmse_%s", btf_ecl_class[k], btf_ecl_class[k]);
  fprintf(f, "\n");
  for (int i = 0; i < e->n; i++)
    for (int p = 0; p < BTF_ECL_NPREFIX; p++) {
      const btf_ecl_row_t *r = &e->r[i];
      const int c = pick(r->ho[p], BTF_ECL_NDEFAULT), ca = pick(r->ho[p], BTF_ECL_NCLASS);
      fprintf(f, "%d,%s,%s,%d,%.1f,%s,%s", r->fold, r->sample, btf_ecl_class[r->truth],
              r->steps[p], r->rig_s[p], c < 0 ? "" : btf_ecl_class[c],
              ca < 0 ? "" : btf_ecl_class[ca]);
      for (int k = 0; k < BTF_ECL_NCLASS; k++) fprintf(f, ",%.6g,%.6g", r->ho[p][k], r->e[p][k]);
      fprintf(f, "\n");
    }
  if (fclose(f)) return btf_error_set(err, BTF_EIO, "cannot write %s", path);

  snprintf(path, sizeof path, "%s/classes.md", out);
  f = fopen(path, "w");
  if (!f) return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  fprintf(f, "# btf eval --preset %s --classes\n\n"
             "Can the frames choose the class? Per fold, a held-out sample of each class goes "
             "through the fold's default leather schedule (the S-matrix at btfd's default n_s, "
             "the schedule a scan starts on) with the executor's auto exposure and camera noise, "
             "and btfd's final log fit is run on each class's log basis (trained without the "
             "held-out samples). The rule picks the class with the lowest held-out frame "
             "residual (btfd's held-out check) among the classes class auto compares by "
             "default: leather, fabric and metal. The last section adds broad to the choice. "
             "%d samples.\n\n", preset, e->n);
  for (int p = BTF_ECL_NPREFIX - 1; p >= 0; p--) {
    const double lo = prefix_range(e, p, 0, 0), hi = prefix_range(e, p, 0, 1);
    if (p == BTF_ECL_NPREFIX - 1)
      fprintf(f, "## On the whole schedule (%.0f steps, rig time %.0f-%.0f s)\n\n",
              prefix_range(e, p, 1, 1), lo, hi);
    else
      fprintf(f, "## On its first %.0f-%.0f steps (rig time %.0f-%.0f s)\n\n",
              prefix_range(e, p, 1, 0), prefix_range(e, p, 1, 1), lo, hi);
    choice_table(f, e, p, BTF_ECL_NDEFAULT);
  }
  fprintf(f, "## With broad in the choice (auto_exclude = none), on the whole schedule\n\n"
             "btfd leaves the broad class out of class auto by default; this is what "
             "comparing it too would choose.\n\n");
  choice_table(f, e, BTF_ECL_NPREFIX - 1, BTF_ECL_NCLASS);
  fprintf(f, "## Per sample, on the whole schedule\n\n| fold | sample | class | chosen |");
  for (int k = 0; k < BTF_ECL_NCLASS; k++)
    fprintf(f, " %s: held-out / log-RMSE |", btf_ecl_class[k]);
  fprintf(f, "\n|---|---|---|---|");
  for (int k = 0; k < BTF_ECL_NCLASS; k++) fprintf(f, "---|");
  fprintf(f, "\n");
  const int P = BTF_ECL_NPREFIX - 1;
  for (int i = 0; i < e->n; i++) {
    const btf_ecl_row_t *r = &e->r[i];
    const int c = pick(r->ho[P], BTF_ECL_NDEFAULT);
    fprintf(f, "| %d | %s | %s | %s |", r->fold, r->sample, btf_ecl_class[r->truth],
            c < 0 ? "-" : btf_ecl_class[c]);
    for (int k = 0; k < BTF_ECL_NCLASS; k++) fprintf(f, " %.4f / %.3f |", r->ho[P][k], r->e[P][k]);
    fprintf(f, "\n");
  }
  if (fclose(f)) return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  return 0;
}

void btf_eval_classes_free(btf_ecl_t *e)
{
  free(e->r);
  memset(e, 0, sizeof *e);
}
