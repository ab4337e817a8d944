/* eval-report.c — `btf eval`'s outputs: eval.csv (every row, the means and
 * the worst over folds), eval.md (the tables, the fronts, the planner's
 * picks) and the error-against-rig-time plots.
 */
#include "tools/eval-private.h"
#include "tools/plot.h"

#include <cblas.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

const char *const eval_pname[] = {"", "1 dense single-LED", "2 full multiplexing + projection",
                              "3 sparse single-LED, log basis", "4 sparse multiplexed, rel-L2",
                              "5 = 4 + early stop", "K sweep", "planner pick",
                              "4 on fewer rotations", "4L sparse multiplexed, log basis",
                              "projection (the basis's best)", "4L K sweep", "4L planner pick",
                              "2L full multiplexing, log-basis fit",
                              "4D designed for the basis, log-basis fit"};

/* ---- reports ---------------------------------------------------------------- */
/* Rows of one (paradigm, code, n_s) across folds are aggregated together;
 * paradigm 5 by the schedule it ran in (K holds that n_s), the planner by
 * n_s alone (its pick may differ per fold). */
static int same_key(const row_t *a, const row_t *b)
{
  if (a->paradigm != b->paradigm) return 0;
  if (a->paradigm == P_PLAN || a->paradigm == P_LOGMUX_PLAN) return a->n_s == b->n_s;
  if (a->paradigm == P_ONLINE) return a->K == b->K;
  return !strcmp(a->code, b->code) && a->n_s == b->n_s;
}

/* Mean and worst over folds of rows with the same key. worst: max of the
 * errors and times, min of the PSNR. */
static void aggregate(const rows_t *R, rows_t *mean, rows_t *worst)
{
  for (int i = 0; i < R->n; i++) {
    const row_t *a = &R->r[i];
    int seen = 0;
    for (int k = 0; k < mean->n && !seen; k++) seen = same_key(&mean->r[k], a);
    if (seen) continue;
    row_t *m = eval_rows_add(mean), *w = eval_rows_add(worst);
    *m = *a;
    *w = *a;
    m->fold = w->fold = -1;
    snprintf(m->holdout, sizeof m->holdout, "all");
    snprintf(w->holdout, sizeof w->holdout, "all");
    double cnt = 0;
#define FIELDS(X) X(exposure_sum_s) X(rig_time_s) X(compute_s) X(kappa) X(est_err) \
  X(m.mean_rel) X(m.log_rmse) X(m.rel_rmse) X(m.median_rel) X(lambda) X(gamma) \
  X(proxy_err) X(proxy_log) X(planned_s) X(expected) X(design_s)
#define ZERO(f) m->f = 0;
    FIELDS(ZERO) m->m.psnr_tm = 0;
    double steps = 0, frames = 0, ns = 0, rt = 0, cl = 0;
    char picks[64][sizeof a->code];
    int npick[64], n_picks = 0;
    for (int j = i; j < R->n; j++) {
      const row_t *b = &R->r[j];
      if (!same_key(a, b)) continue;
      cnt++;
#define ADD(f) m->f += b->f; if (b->f > w->f) w->f = b->f;
      FIELDS(ADD)
      m->m.psnr_tm += b->m.psnr_tm;
      if (b->m.psnr_tm < w->m.psnr_tm) w->m.psnr_tm = b->m.psnr_tm;
      steps += b->steps;
      rt += b->retakes;
      if (b->retakes > w->retakes) w->retakes = b->retakes;
      cl += b->clamped;
      if (b->clamped > w->clamped) w->clamped = b->clamped;
      if (a->paradigm == P_PLAN || a->paradigm == P_LOGMUX_PLAN) {
        int q;
        for (q = 0; q < n_picks && strcmp(picks[q], b->code); q++);
        if (q == n_picks && n_picks < 64) {
          snprintf(picks[n_picks], sizeof picks[0], "%s", b->code);
          npick[n_picks++] = 0;
        }
        if (q < 64) npick[q]++;
      }
      frames += b->frames;
      ns += b->n_s;
      if (b->n_s > w->n_s) w->n_s = b->n_s;
    }
#define DIV(f) m->f /= cnt;
    FIELDS(DIV)
    m->m.psnr_tm /= cnt;
    m->steps = (int)lround(steps / cnt);
    m->frames = (int)lround(frames / cnt);
    m->n_s = (int)lround(ns / cnt);
    m->retakes = lround(rt / cnt);
    m->clamped = lround(cl / cnt);
    if ((a->paradigm == P_PLAN || a->paradigm == P_LOGMUX_PLAN) && n_picks > 1) {
      /* the planner's picks over the folds, "code xN" each */
      m->code[0] = 0;
      for (int q = 0; q < n_picks; q++)
        snprintf(m->code + strlen(m->code), sizeof m->code - strlen(m->code), "%s%s x%d",
                 q ? " " : "", picks[q], npick[q]);
      snprintf(w->code, sizeof w->code, "%s", m->code);
      m->K = w->K = -1;
    }
  }
}

static void csv_row(FILE *f, const char *stat, const row_t *r)
{
  fprintf(f, "%s,%d,%s,%d,\"%s\",%s,%d,%d,%d,%d,%ld,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%d,%.6g\n",
          stat, r->fold, r->holdout, r->paradigm, eval_pname[r->paradigm], r->code, r->K, r->n_s,
          r->steps, r->frames, r->retakes, r->exposure_sum_s, r->rig_time_s, r->compute_s, r->kappa,
          r->m.mean_rel, r->m.log_rmse, r->m.rel_rmse, r->m.median_rel, r->m.psnr_tm, r->est_err,
          r->pick, r->expected);
}

static int write_csv(const char *path, const rows_t *R, const rows_t *mean, const rows_t *worst,
                     btf_error_t *err)
{
  char tmp[4200];
  eval_pathf(tmp, sizeof tmp, "%s.tmp", path);
  FILE *f = fopen(tmp, "w");
  if (!f) return btf_error_set(err, -errno, "%s: %s", tmp, strerror(errno));
  fprintf(f, "stat,fold,holdout,paradigm,method,code,K,n_s,steps,frames,retakes,exposure_sum_s,"
             "rig_time_s,compute_s,kappa,mean_rel,log_rmse,rel_rmse,median_rel,psnr_tm,"
             "est_err,planner_pick,expected\n");
  for (int i = 0; i < R->n; i++) csv_row(f, "fold", &R->r[i]);
  for (int i = 0; i < mean->n; i++) csv_row(f, "mean", &mean->r[i]);
  for (int i = 0; i < worst->n; i++) csv_row(f, "worst", &worst->r[i]);
  int bad = ferror(f);
  bad |= fflush(f) || fsync(fileno(f));
  bad |= fclose(f);
  if (bad || rename(tmp, path)) {
    remove(tmp);
    return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  }
  return 0;
}

static void fmt_time(char *b, size_t n, double s)
{
  if (s >= 3600) snprintf(b, n, "%.1f h", s / 3600);
  else if (s >= 120) snprintf(b, n, "%.1f min", s / 60);
  else snprintf(b, n, "%.0f s", s);
}

/* Error of paradigm `p` interpolated at rig time t (log-log, between its
 * points over n_s); NAN outside its range. */
static double interp_at(const rows_t *mean, int p, double t, double *tmin, double *tmax)
{
  double xs[8], ys[8];
  int n = 0;
  for (int i = 0; i < mean->n && n < 8; i++)
    if (mean->r[i].paradigm == p) {
      xs[n] = mean->r[i].rig_time_s;
      ys[n++] = mean->r[i].m.mean_rel;
    }
  for (int i = 0; i < n; i++)
    for (int j = i + 1; j < n; j++)
      if (xs[j] < xs[i]) {
        double a = xs[i]; xs[i] = xs[j]; xs[j] = a;
        a = ys[i]; ys[i] = ys[j]; ys[j] = a;
      }
  *tmin = n ? xs[0] : NAN;
  *tmax = n ? xs[n - 1] : NAN;
  for (int i = 0; i + 1 < n; i++)
    if (t >= xs[i] && t <= xs[i + 1]) {
      double u = (log(t) - log(xs[i])) / (log(xs[i + 1]) - log(xs[i]));
      return exp((1 - u) * log(ys[i]) + u * log(ys[i + 1]));
    }
  return NAN;
}

/* The row of paradigm p at n_s sampled at every rotation (no turntable
 * budget), or NULL. */
static const row_t *find_every_rot(const rows_t *R, int p, int n_s)
{
  for (int i = 0; i < R->n; i++)
    if (R->r[i].paradigm == p && R->r[i].n_s == n_s && !R->r[i].turn[0])
      return &R->r[i];
  return NULL;
}

static const row_t *find(const rows_t *R, int p, int n_s)
{
  const row_t *best = NULL;
  for (int i = 0; i < R->n; i++)
    if (R->r[i].paradigm == p && (n_s < 0 || R->r[i].n_s == n_s)) {
      if (n_s >= 0 || !best || R->r[i].n_s > best->n_s) best = &R->r[i];
    }
  return best;
}

/* A planner's candidate: a K-sweep row or paradigm 4 (l4: a 4L K-sweep row
 * or 4L on every rotation, with no turntable budget). */
static int is_candidate(const row_t *r, int l4)
{
  return l4 ? r->paradigm == P_LOGMUX_K || (r->paradigm == P_LOGMUX && !r->turn[0])
            : r->paradigm == P_KSWEEP || r->paradigm == P_PAPER;
}

/* Index of fold's latest K-sweep or paradigm 4 row of code at n_s, -1 if
 * none: the held-out result of the planner's candidate of that name. */
int eval_candidate_row(const rows_t *R, int fold, int n_s, const char *code)
{
  for (int i = R->n - 1; i >= 0; i--) {
    const row_t *s = &R->r[i];
    if (s->fold == fold && s->n_s == n_s && !strcmp(s->code, code) && is_candidate(s, 0))
      return i;
  }
  return -1;
}

/* 1 if no point of the K sweep or paradigm 4 (l4: of the 4L K sweep or 4L
 * on every rotation) at n_s, or any n_s when n_s < 0, has both less rig
 * time and less error than (t, e); log: judge by log-RMSE instead of mean
 * relative error. */
static int on_front(const rows_t *mean, int l4, int n_s, int log, double t, double e)
{
  for (int i = 0; i < mean->n; i++) {
    const row_t *r = &mean->r[i];
    if (!is_candidate(r, l4)) continue;
    if (n_s >= 0 && r->n_s != n_s) continue;
    double er = log ? r->m.log_rmse : r->m.mean_rel;
    if (r->rig_time_s < t * (1 - 1e-9) && er < e * (1 - 1e-9)) return 0;
  }
  return 1;
}

/* The planner's evidence: over the folds, the share of candidate pairs (of
 * one fold and n_s; l4: the 4L K sweep and 4L on every rotation, else the K
 * sweep and paradigm 4) that the training proxy orders as the held-out
 * sample does, by log-RMSE (log) or by mean relative error. NAN if no pair
 * has both predictions. */
static double proxy_agreement(const rows_t *R, int l4, int n_s, int log)
{
  long agree = 0, pairs = 0;
  for (int i = 0; i < R->n; i++)
    for (int j = i + 1; j < R->n; j++) {
      const row_t *a = &R->r[i], *b = &R->r[j];
      if (a->fold != b->fold || a->n_s != n_s || b->n_s != n_s || !is_candidate(a, l4) ||
          !is_candidate(b, l4))
        continue;
      double pa = log ? a->proxy_log : a->proxy_err, pb = log ? b->proxy_log : b->proxy_err;
      double ha = log ? a->m.log_rmse : a->m.mean_rel, hb = log ? b->m.log_rmse : b->m.mean_rel;
      if (!isfinite(pa) || !isfinite(pb) || pa == pb || ha == hb) continue;
      pairs++;
      agree += (pa < pb) == (ha < hb);
    }
  return pairs ? (double)agree / pairs : NAN;
}

/* The class the leave-one-out runs over (--class): the report's words. */
const char *eval_class = "leather";

/* The κ selection's 4L row of (code, n_s) among the mean rows: a 4L
 * candidate (is_candidate: the S-matrix on every rotation, or the code's 4L
 * K-sweep row). */
static const row_t *kappa_twin(const rows_t *mean, const char *code, int n_s)
{
  for (int i = 0; i < mean->n; i++) {
    const row_t *a = &mean->r[i];
    if (a->n_s == n_s && !strcmp(a->code, code) && is_candidate(a, 1)) return a;
  }
  return NULL;
}

static int dbl_cmp(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

/* 4D against the κ selections, and the expected error against the true */
static void write_design(FILE *f, const rows_t *R, const rows_t *mean)
{
  int any = 0;
  for (int i = 0; i < mean->n && !any; i++) any = mean->r[i].paradigm == P_DESIGN;
  if (!any) return;
  fprintf(f, "\n## Designed for the basis (4D)\n\nThe samples chosen on the expected error of "
             "the log fit under the basis prior and the camera's noise (Bayesian A-optimal: "
             "patterns.h BTF_GREEDY_BAYES, `btf plan --design bayes`) against the κ selection "
             "of the same code and n_s (the 4L rows: the S-matrix, and the 4L K sweep's arcs); "
             "both captured, timed and fitted alike. Expected: the log-RMSE `btf plan` "
             "predicts for the schedule (tools/plan-k.h btf_plank_expected: the linearised "
             "fit over 16 texels of the prior, with the basis's own error and the fit's "
             "lambda and shrink), before any frame is taken. Means over folds.\n\n");
  fprintf(f, "| code | n_s | κ log-RMSE | κ rig time | κ expected | 4D log-RMSE | 4D rig time | "
             "4D expected | log-RMSE ÷ κ's | rig time ÷ κ's | design s |\n"
             "|---|---|---|---|---|---|---|---|---|---|---|\n");
  for (int i = 0; i < mean->n; i++) {
    const row_t *d = &mean->r[i];
    if (d->paradigm != P_DESIGN) continue;
    const row_t *k = kappa_twin(mean, d->code, d->n_s);
    char td[32], tk[32];
    fmt_time(td, sizeof td, d->rig_time_s);
    fmt_time(tk, sizeof tk, k ? k->rig_time_s : NAN);
    fprintf(f, "| %s | %d | %.4f | %s | %.4f | %.4f | %s | %.4f | %.3f | %.3f | %.2f |\n", d->code,
            d->n_s, k ? k->m.log_rmse : NAN, tk, k ? k->expected : NAN, d->m.log_rmse, td,
            d->expected, k ? d->m.log_rmse / k->m.log_rmse : NAN,
            k ? d->rig_time_s / k->rig_time_s : NAN, d->design_s);
  }
  /* per fold: how often the design wins, and the expected error's aim */
  int n_d = 0, n_win = 0, n_ex = 0, n_in = 0;
  double *q = malloc(sizeof(double) * (size_t)(R->n ? R->n : 1));
  for (int i = 0; q && i < R->n; i++) {
    const row_t *a = &R->r[i];
    if (a->paradigm == P_DESIGN) {
      for (int j = 0; j < R->n; j++) {
        const row_t *b = &R->r[j];
        if (b->fold == a->fold && b->n_s == a->n_s && !strcmp(b->code, a->code) &&
            is_candidate(b, 1)) {
          n_d++;
          n_win += a->m.log_rmse <= b->m.log_rmse;
          break;
        }
      }
    }
    if (isfinite(a->expected) && a->expected > 0 &&
        (a->paradigm == P_DESIGN || is_candidate(a, 1))) {
      const double t = a->m.log_rmse / a->expected;
      q[n_ex++] = t;
      n_in += t <= 1.5 && t >= 1 / 1.5;
    }
  }
  fprintf(f, "\nPer fold, the design's log-RMSE is at or below the κ selection's in %d of %d "
             "(code, n_s) pairs.", n_win, n_d);
  if (n_ex) {
    qsort(q, n_ex, sizeof *q, dbl_cmp);
    fprintf(f, " The expected log-RMSE lands within 1.5x of the true one in %d of %d fits (4L "
               "and 4D); true ÷ expected %.2f, median %.2f, %.2f.", n_in, n_ex, q[0],
            n_ex % 2 ? q[n_ex / 2] : 0.5 * (q[n_ex / 2 - 1] + q[n_ex / 2]), q[n_ex - 1]);
  }
  fprintf(f, "\n");
  free(q);
}

static int write_md(const char *path, const char *preset, int n_folds, int n_planned,
                    const char *holds, const rows_t *R,
                    const rows_t *mean, const rows_t *worst, const int *ns, double total_s,
                    int noise_free, btf_error_t *err)
{
  char tmp[4200];
  eval_pathf(tmp, sizeof tmp, "%s.tmp", path);
  FILE *f = fopen(tmp, "w");
  if (!f) return btf_error_set(err, -errno, "%s: %s", tmp, strerror(errno));
  if (strcmp(eval_class, "leather"))
    fprintf(f, "# btf eval --preset %s --class %s\n\n", preset, eval_class);
  else
    fprintf(f, "# btf eval --preset %s\n\n", preset);
  if (n_folds < n_planned)
    fprintf(f, "**Partial: %d of %d folds done so far.**\n\n", n_folds, n_planned);
  fprintf(f, "Leave-one-out over the %s database: %d fold(s), held out: %s. Each cell is "
             "the mean over folds, the worst in brackets. Capture %s through the camera model "
             "(docs/rig-model.md); rig time from the timing model; n_s from the paper's ratio "
             "n_s n_cam / d = 1.07, 2.15, 4.30 (n_s = %d, %d, %d). Compute time is the "
             "reconstruction after the frames are in (%d BLAS thread%s; for 4L without the lambda "
             "pick on the training sample). Eval wall time %.0f s.\n\n",
          eval_class, n_folds, holds, noise_free ? "noise-free" : "with photon, dark and read noise", ns[0],
          ns[1], ns[2], openblas_get_num_threads(), openblas_get_num_threads() == 1 ? "" : "s",
          total_s);
  fprintf(f, "| paradigm | code | K | n_s | rig time | compute s | κ | mean rel | log-RMSE | "
             "rel RMSE | median rel | PSNR dB |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  /* table order: paradigm, then K (sweep), then n_s */
  int *idx = malloc(sizeof(int) * (mean->n ? mean->n : 1));
  for (int i = 0; i < mean->n; i++) {
    int j = i;
    const row_t *a = &mean->r[i];
    for (; j > 0; j--) {
      const row_t *b = &mean->r[idx[j - 1]];
      int ka = a->paradigm == P_ONLINE ? a->K : a->n_s, kb = b->paradigm == P_ONLINE ? b->K : b->n_s;
      int before = a->paradigm != b->paradigm ? a->paradigm < b->paradigm
                   : (a->paradigm == P_KSWEEP || a->paradigm == P_LOGMUX_K) &&
                           (a->K != b->K || strcmp(a->code, b->code))
                       ? a->K != b->K ? a->K < b->K : strcmp(a->code, b->code) > 0
                   : (a->paradigm == P_TURN || a->paradigm == P_LOGMUX || a->paradigm == P_PROJ) &&
                           strcmp(a->code, b->code)
                       ? strcmp(a->code, b->code) < 0
                       : ka < kb;
      if (!before) break;
      idx[j] = idx[j - 1];
    }
    idx[j] = i;
  }
  for (int ii = 0; ii < mean->n; ii++) {
    int i = idx[ii];
    const row_t *m = &mean->r[i], *w = &worst->r[i];
    char tm[32], tw[32];
    fmt_time(tm, sizeof tm, m->rig_time_s);
    fmt_time(tw, sizeof tw, w->rig_time_s);
    if (m->paradigm == P_PROJ) snprintf(tm, sizeof tm, "-"), snprintf(tw, sizeof tw, "-");
    fprintf(f, "| %s | %s | %d | %d | %s (%s) | %.2f | %.3g | %.4f (%.4f) | %.4f (%.4f) | "
               "%.4f (%.4f) | %.4f (%.4f) | %.2f (%.2f) |\n",
            m->paradigm == P_PLAN ? "planner pick" : eval_pname[m->paradigm], m->code, m->K, m->n_s,
            tm, tw, m->compute_s, m->kappa, m->m.mean_rel, w->m.mean_rel, m->m.log_rmse,
            w->m.log_rmse, m->m.rel_rmse, w->m.rel_rmse, m->m.median_rel, w->m.median_rel,
            m->m.psnr_tm, w->m.psnr_tm);
  }
  free(idx);
  fprintf(f, "\nκ: for the sparse selections κ_λ of A = S M U Σ (patterns.h, what btf_select "
             "minimises); for paradigms 1 and 2 κ(P) of the code; 1 for the projections. Exposures are btfd's "
             "executor's auto exposure (sim.h): each step's bracket from the training samples' "
             "brightness table scaled by the gains metered on the frames before it, and a step "
             "with more than %g%% of its entries saturated retaken with one more, %gx shorter "
             "exposure, charged in its rig time. Retakes, mean per fold:",
          100 * btf_expo_opts_default().sat_tol, btf_expo_opts_default().retake_factor);
  for (int i = 0; i < mean->n; i++)
    /* planner, paradigm 5 and 4L rows share their twin's capture */
    if (mean->r[i].retakes && mean->r[i].paradigm != P_PLAN && mean->r[i].paradigm != P_ONLINE &&
        mean->r[i].paradigm != P_LOGMUX)
      fprintf(f, " %s%s n_s %d: %ld;",
              mean->r[i].paradigm == P_KSWEEP ? "K sweep " : mean->r[i].paradigm == P_TURN ? "p4 on " : "p",
              mean->r[i].paradigm == P_KSWEEP || mean->r[i].paradigm == P_TURN
                  ? mean->r[i].code : (char[2]){(char)('0' + mean->r[i].paradigm), 0},
              mean->r[i].n_s, mean->r[i].retakes);
  fprintf(f, "\n");
  fprintf(f, "\nParadigm 3's fitted log ratios are clamped to the physical range before the "
             "exp (x >= 0, and at most the brightest training entry); entries clamped, mean "
             "per fold:");
  for (int i = 0; i < mean->n; i++)
    if (mean->r[i].paradigm == P_LOGSPARSE)
      fprintf(f, " n_s %d: %ld;", mean->r[i].n_s, mean->r[i].clamped);
  fprintf(f, "\n");
  fprintf(f, "\nParadigm 4L reconstructs paradigm 4's frames (the same schedule, so the same "
             "rig time and kappa) in the log basis instead: a Gauss-Newton fit of the log model "
             "to the multiplexed sums with log residuals, ln(y + eps W) - ln(yh + eps W), and a "
             "Gaussian prior of the training coefficients (solver/logmux.c), capped at the "
             "brightest training entry. Its lambda (the expected residual of a row) is picked "
             "per fold and "
             "schedule from");
  for (int k = 0; k < N_LOGMUX_LAMBDAS; k++)
    fprintf(f, "%s %g", k ? (k + 1 == N_LOGMUX_LAMBDAS ? " and" : ",") : "", logmux_lambdas[k]);
  fprintf(f, " on a training sample captured through the same schedule (never the held-out "
             "one), and with it gamma from");
  for (int k = 0; k < N_LOGMUX_GAMMAS; k++)
    fprintf(f, "%s %g", k ? (k + 1 == N_LOGMUX_GAMMAS ? " and" : ",") : "", logmux_gammas[k]);
  fprintf(f, ": each entry is lowered by exp(-gamma v), v the Laplace posterior variance of its "
             "log (large for rows no frame sees, small for measured ones); gamma 0 is the MAP "
             "fit and 1.5 minimises the expected squared relative error under a log-normal "
             "posterior. Mean over folds, and entries clamped, per fold:");
  for (int i = 0; i < mean->n; i++)
    if (mean->r[i].paradigm == P_LOGMUX || mean->r[i].paradigm == P_LOGMUX_K)
      fprintf(f, " %s n_s %d: lambda %.3g, gamma %.3g, %ld clamped;", mean->r[i].code,
              mean->r[i].n_s, mean->r[i].lambda, mean->r[i].gamma, mean->r[i].clamped);
  fprintf(f, "\n");
  fprintf(f, "\nParadigm 5's n_s is the frames it used before its stop rule fired (mean over "
             "folds), of the paradigm 4 schedule with the n_s in its code column; its running "
             "estimate (predict-before-fold residual) is the est_err column of eval.csv. For the "
             "4L rows est_err is btfd's held-out check (btf_logmux_heldout): the log residual "
             "of every 5th step's frames predicted by a fit of the others. It flags a basis "
             "that cannot explain the frames; btfd's calibrated estimate of the log-RMSE of "
             "every entry, built on it, is scored in unknown.md.\n\n");
  /* targets */
  const row_t *p2 = find(mean, P_FULLMUX, -1), *p4 = find(mean, P_PAPER, ns[N_NS - 1]);
  fprintf(f, "## Targets\n\n");
  if (p2 && p4) {
    double tr = p4->rig_time_s / p2->rig_time_s;
    double er = p4->m.mean_rel / p2->m.mean_rel, lr = p4->m.log_rmse / p2->m.log_rmse;
    fprintf(f, "- Rig time, paradigm 4 at n_s = %d over paradigm 2: %.4f = 1/%.1f (target <= "
               "1/30): **%s**.\n",
            ns[N_NS - 1], tr, 1 / tr, tr <= 1.0 / 30 ? "met" : "not met");
    fprintf(f, "- Error, paradigm 4 at n_s = %d over paradigm 2: mean relative %.2fx, log-RMSE "
               "%.2fx (target <= 1.5x): **%s** (mean relative), **%s** (log-RMSE).\n",
            ns[N_NS - 1], er, lr, er <= 1.5 ? "met" : "not met", lr <= 1.5 ? "met" : "not met");
    for (int i = 0; i < mean->n; i++) {
      const row_t *a = &mean->r[i];
      if (a->paradigm != P_TURN || a->n_s != ns[N_NS - 1]) continue;
      double ta = a->rig_time_s / p2->rig_time_s;
      double ea = a->m.mean_rel / p2->m.mean_rel, la = a->m.log_rmse / p2->m.log_rmse;
      fprintf(f, "  - Turntable budget, paradigm 4 on %s at n_s = %d: rig time 1/%.1f of "
                 "paradigm 2's (**%s**), mean relative %.2fx, log-RMSE %.2fx (**%s**, **%s**); "
                 "against paradigm 4 on every rotation: %+.0f s, mean relative %.2fx, "
                 "log-RMSE %.2fx.\n",
              a->code, a->n_s, 1 / ta, ta <= 1.0 / 30 ? "met" : "not met", ea, la,
              ea <= 1.5 ? "met" : "not met", la <= 1.5 ? "met" : "not met",
              a->rig_time_s - p4->rig_time_s, a->m.mean_rel / p4->m.mean_rel,
              a->m.log_rmse / p4->m.log_rmse);
    }
  }
  const row_t *p4l = find_every_rot(mean, P_LOGMUX, ns[N_NS - 1]);
  if (p2 && p4l) {
    double er = p4l->m.mean_rel / p2->m.mean_rel, lr = p4l->m.log_rmse / p2->m.log_rmse;
    fprintf(f, "- Error, paradigm 4L (paradigm 4's frames, log-basis fit) at n_s = %d over "
               "paradigm 2: mean relative %.2fx, log-RMSE %.2fx (target <= 1.5x): **%s**, "
               "**%s**; rig time as paradigm 4's, 1/%.1f.\n",
            ns[N_NS - 1], er, lr, er <= 1.5 ? "met" : "not met", lr <= 1.5 ? "met" : "not met",
            p2->rig_time_s / p4l->rig_time_s);
    for (int i = 0; i < mean->n; i++) {
      const row_t *a = &mean->r[i];
      if (a->paradigm != P_LOGMUX || a->n_s != ns[N_NS - 1] || !a->turn[0]) continue;
      double ta = a->rig_time_s / p2->rig_time_s;
      double ea = a->m.mean_rel / p2->m.mean_rel, la = a->m.log_rmse / p2->m.log_rmse;
      fprintf(f, "  - Turntable budget, paradigm 4L on %s at n_s = %d: rig time 1/%.1f of "
                 "paradigm 2's (**%s**), mean relative %.2fx, log-RMSE %.2fx (**%s**, **%s**).\n",
              a->turn, a->n_s, 1 / ta, ta <= 1.0 / 30 ? "met" : "not met", ea,
              la, ea <= 1.5 ? "met" : "not met", la <= 1.5 ? "met" : "not met");
    }
  }
  const row_t *pr = NULL, *pl = NULL;
  for (int i = 0; i < mean->n; i++)
    if (mean->r[i].paradigm == P_PROJ) *(strstr(mean->r[i].code, "log") ? &pl : &pr) = &mean->r[i];
  if (pr && p4)
    fprintf(f, "- Against the weighted projection onto the same basis (the best it allows; "
               "targets: log-RMSE <= 2x, mean relative <= 10x), paradigm 4 at n_s = %d: mean "
               "relative %.1fx, log-RMSE %.2fx (**%s**, **%s**).\n",
            ns[N_NS - 1], p4->m.mean_rel / pr->m.mean_rel, p4->m.log_rmse / pr->m.log_rmse,
            p4->m.mean_rel <= 10 * pr->m.mean_rel ? "met" : "not met",
            p4->m.log_rmse <= 2 * pr->m.log_rmse ? "met" : "not met");
  if (pl && pr && p4l)
    fprintf(f, "  - Paradigm 4L against the log basis's own projection: mean relative %.1fx, "
               "log-RMSE %.2fx (**%s**, **%s**); against the rel-L2 basis's weighted "
               "projection: %.1fx, %.2fx.\n",
            p4l->m.mean_rel / pl->m.mean_rel, p4l->m.log_rmse / pl->m.log_rmse,
            p4l->m.mean_rel <= 10 * pl->m.mean_rel ? "met" : "not met",
            p4l->m.log_rmse <= 2 * pl->m.log_rmse ? "met" : "not met",
            p4l->m.mean_rel / pr->m.mean_rel, p4l->m.log_rmse / pr->m.log_rmse);
  if (pr && p2)
    fprintf(f, "  - Paradigm 2 (every pattern at every rotation, the most a multiplexed capture "
               "measures) against the rel-L2 basis's projection: mean relative %.1fx, log-RMSE "
               "%.2fx.\n",
            p2->m.mean_rel / pr->m.mean_rel, p2->m.log_rmse / pr->m.log_rmse);
  const row_t *p2l = find(mean, P_LOGMUX_FULL, -1);
  char t2l[32];
  if (p2l) fmt_time(t2l, sizeof t2l, p2l->rig_time_s);
  if (pl && p2l)
    fprintf(f, "  - Paradigm 2's frames fitted in the log basis (2L, every sample at every rotation, "
               "%s) against the log basis's projection: mean relative %.1fx, log-RMSE %.2fx "
               "(**%s**, **%s**): every frame of the capture%s, fitted as 4L is (lambda %g, "
               "gamma picked on the proxy).\n",
            t2l, p2l->m.mean_rel / pl->m.mean_rel,
            p2l->m.log_rmse / pl->m.log_rmse,
            p2l->m.mean_rel <= 10 * pl->m.mean_rel ? "met" : "not met",
            p2l->m.log_rmse <= 2 * pl->m.log_rmse ? "met" : "not met",
            noise_free ? " without capture noise" : " with the camera's noise", LOGMUX_LAMBDA_FULL);
  /* the 4L K sweep against both targets: per K at the largest n_s, and the
   * best point inside the rig-time budget */
  if (pl && p2) {
    const row_t *bb = NULL;
    for (int i = 0; i < mean->n; i++) {
      const row_t *a = &mean->r[i];
      if (a->paradigm != P_LOGMUX_K && !(a->paradigm == P_LOGMUX && !a->turn[0]))
        continue;
      if (a->n_s == ns[N_NS - 1])
        fprintf(f, "  - 4L on %s at n_s = %d (%.0f s, %.3g of paradigm 2's rig time): against "
                   "the log basis's projection mean relative %.1fx, log-RMSE %.2fx (**%s**, "
                   "**%s**); against paradigm 2 %.2fx, %.2fx.\n",
                a->code, a->n_s, a->rig_time_s, a->rig_time_s / p2->rig_time_s,
                a->m.mean_rel / pl->m.mean_rel, a->m.log_rmse / pl->m.log_rmse,
                a->m.mean_rel <= 10 * pl->m.mean_rel ? "met" : "not met",
                a->m.log_rmse <= 2 * pl->m.log_rmse ? "met" : "not met",
                a->m.mean_rel / p2->m.mean_rel, a->m.log_rmse / p2->m.log_rmse);
      if (a->rig_time_s <= p2->rig_time_s / 30 && (!bb || a->m.log_rmse < bb->m.log_rmse)) bb = a;
    }
    if (bb)
      fprintf(f, "- Within 1/30 of paradigm 2's rig time, the 4L point (K sweep or S-matrix, "
                 "every rotation) of lowest log-RMSE: %s at n_s = %d, 1/%.1f, mean relative "
                 "%.2fx and log-RMSE %.2fx of paradigm 2's (**%s**, **%s**).\n",
              bb->code, bb->n_s, p2->rig_time_s / bb->rig_time_s, bb->m.mean_rel / p2->m.mean_rel,
              bb->m.log_rmse / p2->m.log_rmse, bb->m.mean_rel <= 1.5 * p2->m.mean_rel ? "met" : "not met",
              bb->m.log_rmse <= 1.5 * p2->m.log_rmse ? "met" : "not met");
  }
  /* paradigm 4 and 4L (every rotation) against paradigm 3 at equal rig time */
  for (int pp = 0; pp < 2; pp++) {
    const char *nm = pp ? "4L" : "4";
    fprintf(f, "- Paradigm %s against paradigm 3 at equal rig time (3's mean relative error "
               "interpolated log-log between its n_s points at %s's rig time; log-RMSE in "
               "brackets):\n", nm, nm);
    for (int q = 0; q < N_NS; q++) {
      const row_t *a = find_every_rot(mean, pp ? P_LOGMUX : P_PAPER, ns[q]);
      if (!a) continue;
      double t0, t1, e3 = interp_at(mean, P_LOGSPARSE, a->rig_time_s, &t0, &t1);
      char ta[32], tb[32];
      fmt_time(ta, sizeof ta, a->rig_time_s);
      fmt_time(tb, sizeof tb, t0);
      if (isfinite(e3)) {
        fprintf(f, "  - n_s %d (%s): paradigm %s %.4f, paradigm 3 %.4f: %s better.\n", ns[q], ta,
                nm, a->m.mean_rel, e3, a->m.mean_rel < e3 ? nm : "3");
      } else {
        const row_t *b = find(mean, P_LOGSPARSE, ns[0]);
        fprintf(f, "  - n_s %d (%s): paradigm 3 has no point this fast (its fewest samples, n_s "
                   "%d, take %s, error %.4f (%.4f)); paradigm %s error %.4f (%.4f): %s.\n",
                ns[q], ta, ns[0], tb, b ? b->m.mean_rel : NAN, b ? b->m.log_rmse : NAN, nm,
                a->m.mean_rel, a->m.log_rmse,
                t0 > a->rig_time_s && b && a->m.mean_rel <= b->m.mean_rel
                    ? "better and faster"
                    : b && a->m.mean_rel > b->m.mean_rel ? "3 more accurate but slower"
                                                         : "not comparable");
      }
    }
  }
  fprintf(f, "\n## Pattern density K\n\nPlanner (tools/plan-k.c): for each n_s it simulates every "
             "code's capture of a training sample (never the held-out one) through the same "
             "camera and timing model, reconstructs it, and takes the lowest predicted "
             "log-RMSE (a faster code within 2%% wins). Log-RMSE because the proxy ranks the "
             "codes by it as the held-out sample does far more often than by mean relative "
             "error, a squared ratio ruled by a few overshoots (the agreement is measured "
             "below).\n\n");
  for (int l4 = 0; l4 < 2; l4++) {
    if (l4)
      fprintf(f, "\nThe same sweep fitted in the log basis (4L K sweep: each K's frames, lambda "
                 "that of the training proxy's MAP fits from 0.01 to 0.4 with the lowest "
                 "log-RMSE, or 0.02, with gamma "
                 "picked at each) "
                 "and the same rule on those proxy fits "
                 "(4L planner, candidates the K sweep, the codes designed for the basis (4D) "
                 "and the S-matrix on every rotation):\n\n");
    for (int i = 0; i < mean->n; i++) {
      const row_t *r = &mean->r[i];
      if (r->paradigm != (l4 ? P_LOGMUX_PLAN : P_PLAN)) continue;
      fprintf(f, "- n_s %d: %spick %s, held-out mean relative %.4f, log-RMSE %.4f at %.0f s. "
                 "Front of the %s at this n_s: %s by mean relative, %s by log-RMSE; over every "
                 "n_s: %s / %s.\n",
              r->n_s, l4 ? "4L " : "", r->code, r->m.mean_rel, r->m.log_rmse, r->rig_time_s,
              l4 ? "4L K sweep (and 4L on the S-matrix)" : "K sweep (and paradigm 4)",
              on_front(mean, l4, r->n_s, 0, r->rig_time_s, r->m.mean_rel) ? "on" : "NOT on",
              on_front(mean, l4, r->n_s, 1, r->rig_time_s, r->m.log_rmse) ? "on" : "NOT on",
              on_front(mean, l4, -1, 0, r->rig_time_s, r->m.mean_rel) ? "on" : "NOT on",
              on_front(mean, l4, -1, 1, r->rig_time_s, r->m.log_rmse) ? "on" : "NOT on");
    }
    fprintf(f, "\n%s's evidence: the share of candidate pairs (per fold and n_s) that the "
               "training proxy orders as the held-out sample does, by log-RMSE%s:",
            l4 ? "The 4L planner" : "The planner", l4 ? " (and by mean relative error)" : "");
    for (int q = 0; q < N_NS; q++) {
      double al = proxy_agreement(R, l4, ns[q], 1), am = proxy_agreement(R, l4, ns[q], 0);
      fprintf(f, "%s n_s %d: %.0f%%", q ? ";" : "", ns[q], 100 * al);
      if (l4) fprintf(f, " (%.0f%%)", 100 * am);
    }
    fprintf(f, ".\n");
  }
  write_design(f, R, mean);
  fprintf(f, "\nPlots: error-vs-time.svg / .png, and the 4L K sweep in error-vs-time-4l.svg / "
             ".png. Renderings (truth | paradigm 4 | 4L | paradigm 2, each with its relative-error heat map below): "
             "render-1.png, render-2.png, render-3.png.\n");
  int bad = ferror(f);
  bad |= fclose(f);
  if (bad || rename(tmp, path)) {
    remove(tmp);
    return btf_error_set(err, BTF_EIO, "cannot write %s", path);
  }
  return 0;
}

/* l4 0: error-vs-time, every paradigm but the 4L K sweep and its planner;
 * l4 1: error-vs-time-4l, the log-basis fits of multiplexed frames (4L,
 * its K sweep and planner) beside paradigms 1 to 3, so that neither plot
 * runs out of distinguishable colours. */
static int in_plot(int l4, const row_t *r)
{
  const int p = r->paradigm;
  if (p == P_PROJ) return 0;
  if (p == P_DENSE || p == P_FULLMUX || p == P_LOGSPARSE) return 1;
  int is4l = p == P_LOGMUX || p == P_LOGMUX_K || p == P_LOGMUX_PLAN || p == P_LOGMUX_FULL ||
             p == P_DESIGN;
  /* 4L on fewer rotations is read against 4 on them, in the first plot */
  if (l4 && p == P_LOGMUX && r->turn[0]) return 0;
  return l4 ? is4l : !is4l || p == P_LOGMUX;
}

/* The small multiples: which column a row's series is drawn in. The
 * product's paradigms (4 and 4L on every rotation) sit in every column of
 * the first plot, the references (1 to 3, 2L and 4L) in every column of
 * the second, so each family reads against them on the same axes. */
static const char *plot_cols[2][3] = {
    {"the paradigms", "LEDs per pattern K (paradigm 4)", "fewer rotations"},
    {"4L by K: circulant codes", "4L by K: arcs", NULL}};
static int arc_code(const char *code) { return !strncmp(code, "arc", 3); }
static int plot_group(int l4, const row_t *r)
{
  const int p = r->paradigm;
  if (!l4) {
    if ((p == P_PAPER || p == P_LOGMUX) && !r->turn[0]) return BTF_PLOT_EVERY_GROUP;
    if (p == P_KSWEEP || p == P_PLAN) return 1;
    if (p == P_TURN || p == P_LOGMUX) return 2;
    return 0;
  }
  if (p == P_LOGMUX_K || p == P_LOGMUX_PLAN || p == P_DESIGN) return arc_code(r->code) ? 1 : 0;
  return BTF_PLOT_EVERY_GROUP;
}

static int write_plot(const char *out, int l4, const rows_t *mean, btf_error_t *err)
{
  btf_plot_series_t se[32];
  double xs[32][16], y0[32][16], y1[32][16];
  int ns = 0;
  /* one series per paradigm, one per K of the sweep */
  char keys[32][80];
  for (int i = 0; i < mean->n; i++) {
    const row_t *r = &mean->r[i];
    if (r->paradigm == P_PLAN || r->paradigm == P_LOGMUX_PLAN || !in_plot(l4, r))
      continue;
    char key[80];
    if (r->paradigm == P_KSWEEP)
      snprintf(key, sizeof key, "K = %d (%.60s)", r->K, r->code);
    else if (r->paradigm == P_LOGMUX_K)
      snprintf(key, sizeof key, "4L, K = %d%s", r->K, strncmp(r->code, "arc", 3) ? "" : " arc");
    else if (r->paradigm == P_DESIGN)
      snprintf(key, sizeof key, "4D designed, %.40s", strncmp(r->code, "arc", 3) ? "S-matrix" : r->code);
    else if (r->paradigm == P_TURN)
      snprintf(key, sizeof key, "4 on %.70s", r->turn[0] ? r->turn : r->code);
    else if (r->paradigm == P_LOGMUX)
      snprintf(key, sizeof key, "4L%s%.70s", r->turn[0] ? " on " : "", r->turn);
    else
      snprintf(key, sizeof key, "%s", eval_pname[r->paradigm]);
    int k;
    for (k = 0; k < ns && strcmp(keys[k], key); k++);
    if (k == ns) {
      if (ns == 32) continue;
      snprintf(keys[ns], sizeof keys[ns], "%s", key);
      memset(&se[ns], 0, sizeof se[ns]);
      se[ns].label = keys[ns];
      se[ns].x = xs[ns];
      se[ns].y[0] = y0[ns];
      se[ns].y[1] = y1[ns];
      btf_plot_color(ns, se[ns].rgb);
      se[ns].marker = r->paradigm == P_KSWEEP ? BTF_MARK_CIRCLE
                      : r->paradigm == P_PAPER || r->paradigm == P_TURN ? BTF_MARK_SQUARE
                      : r->paradigm == P_LOGMUX || r->paradigm == P_LOGMUX_K ? BTF_MARK_TRIANGLE
                      : r->paradigm == P_ONLINE || r->paradigm == P_DESIGN ? BTF_MARK_DIAMOND
                      : r->paradigm == P_LOGSPARSE ? BTF_MARK_TRIANGLE : BTF_MARK_CROSS;
      se[ns].line = r->paradigm != P_ONLINE;
      se[ns].group = plot_group(l4, r);
      ns++;
    }
    if (se[k].n < 16) {
      xs[k][se[k].n] = r->rig_time_s;
      y0[k][se[k].n] = r->m.mean_rel;
      y1[k][se[k].n] = r->m.log_rmse;
      se[k].n++;
    }
  }
  /* more series than colours: no two may look alike */
  btf_plot_distinct(se, ns);
  /* sort each series by time so lines run left to right */
  for (int k = 0; k < ns; k++)
    for (int i = 0; i < se[k].n; i++)
      for (int j = i + 1; j < se[k].n; j++)
        if (xs[k][j] < xs[k][i]) {
          double t = xs[k][i]; xs[k][i] = xs[k][j]; xs[k][j] = t;
          t = y0[k][i]; y0[k][i] = y0[k][j]; y0[k][j] = t;
          t = y1[k][i]; y1[k][i] = y1[k][j]; y1[k][j] = t;
        }
  btf_plot_mark_t marks[4 * N_NS];
  char mlab[2 * N_NS][48];
  int nm = 0;
  for (int i = 0; i < mean->n && nm < 4 * N_NS; i++) {
    const row_t *r = &mean->r[i];
    if ((r->paradigm != P_PLAN && r->paradigm != P_LOGMUX_PLAN) || (r->paradigm == P_PLAN) == l4)
      continue;
    const char *who = r->paradigm == P_PLAN ? "planner" : "4L planner";
    if (r->K > 0)
      snprintf(mlab[nm / 2], sizeof mlab[0], "%s n_s %d: K=%d", who, r->n_s, r->K);
    else
      snprintf(mlab[nm / 2], sizeof mlab[0], "%s n_s %d (mixed K)", who, r->n_s);
    const int g = plot_group(l4, r);
    const char *lab = mlab[nm / 2];
    marks[nm++] = (btf_plot_mark_t){0, r->rig_time_s, r->m.mean_rel, lab, g};
    marks[nm++] = (btf_plot_mark_t){1, r->rig_time_s, r->m.log_rmse, lab, g};
  }
  btf_plot_t p = {
    .title = l4 ? "Log-basis fits of multiplexed frames (4L) by K: error against rig time"
                : "Reconstruction error against simulated rig time (mean over folds)",
    .xlabel = "rig time [s] (log)",
    .n_panels = 2,
    .ylabel = {"mean relative error (log)", "log-RMSE (log)"},
    .logx = 1,
    .logy = 1,
    .series = se,
    .n_series = ns,
    .marks = marks,
    .n_marks = nm,
    .n_groups = l4 ? 2 : 3,
    .group_title = {plot_cols[l4][0], plot_cols[l4][1], plot_cols[l4][2]},
    .pareto = 1,
  };
  char svg[4096], png[4096];
  eval_pathf(svg, sizeof svg, "%s/error-vs-time%s.svg", out, l4 ? "-4l" : "");
  eval_pathf(png, sizeof png, "%s/error-vs-time%s.png", out, l4 ? "-4l" : "");
  return btf_plot_write(&p, svg, png, err);
}

/* eval.csv, the plot and eval.md from the rows so far; called after every
 * fold, so a long run that stops keeps the folds it finished (eval.md then
 * says how many). */
int eval_write_outputs(const char *out, const char *preset, int done, int folds,
                         const char *holds, const rows_t *R, const int *ns, double wall_s,
                         int noise_free, btf_error_t *err)
{
  char path[4200];
  rows_t M = {0}, Wr = {0};
  aggregate(R, &M, &Wr);
  eval_pathf(path, sizeof path, "%s/eval.csv", out);
  int rc = write_csv(path, R, &M, &Wr, err);
  if (!rc) rc = write_plot(out, 0, &M, err);
  if (!rc) rc = write_plot(out, 1, &M, err);
  eval_pathf(path, sizeof path, "%s/eval.md", out);
  if (!rc)
    rc = write_md(path, preset, done, folds, holds, R, &M, &Wr, ns, wall_s, noise_free, err);
  free(M.r);
  free(Wr.r);
  return rc;
}

/* K values of the sweep: 1, 2, 3, 5 as they are, 20 and 50 scaled by
 * n_led / 198, each kept only below the S-matrix's row weight. */
