/* eval-paradigms.c — `btf eval`'s acquisitions: reconstruction error
 * against acquisition time,
 * leave-one-out over the class's database.
 *
 * Per fold one leather is held out; the relative-L2 basis (btf_train_db) and
 * the log-SVD basis (btf_train_logbasis_db) are trained on the others and
 * cached in OUT/cache. Every paradigm then "measures" the held-out stored BTF
 * through the rig model of tools/plan-k.h: per sample the LEDs of a pattern
 * are lit, each camera's image is the sum of their BTF rows, exposures are
 * btfd's executor's (sim.h's auto exposure: brackets from the training
 * leathers' brightness table, as btfd's defaults build it, metered on the
 * sample's own frames, saturated steps retaken), every exposure goes
 * through the camera's noise (btf_cam_expose) and the bracket through the
 * HDR merge; rig time is btf_timing_schedule of the ordered schedule with
 * the exposures the capture took.
 *   1 dense single-LED: every (rotation, LED); the merged frames *are* the
 *     estimate (its error is the capture noise).
 *   2 full multiplexing: every (rotation, pattern) of the S-matrix;
 *     demultiplexed per view by least squares (LAPACK QR, dgels; a column
 *     with saturated rows is re-solved without them), then the weighted
 *     projection onto the basis (btf_project_robust, paper Eq. 2).
 *   3 sparse single-LED, log basis (prior art): n_s (rotation, LED) samples
 *     selected on the log basis (btf_select), fitted in log space (plain Eq.
 *     6 with GCV, btf_recon_solve), mapped back. The fitted log ratio is
 *     clamped to the physical range before the exp: x >= 0 below, the
 *     brightest training entry above. Unclamped, a near-square fit (n_s 13:
 *     143 rows for d = 128) with GCV's small lambda on noise-free frames
 *     reached e^84 in unobserved rows (mean relative error 5.7e36); the
 *     report counts the clamped entries.
 *   4 sparse multiplexed, relative-L2 basis (the paper): S-matrix, btf_select,
 *     btf_recon_opts_product.
 *   4L paradigm 4's frames (and those of the turntable-budget rows) fitted
 *     in the log basis instead (solver/logmux.c): the same acquisition,
 *     another reconstruction, lambda and the posterior shrink gamma picked
 *     on a training leather.
 *   projection: the held-out BTF projected onto each basis in its own
 *     metric, the best the basis allows (the reference every sparse result is judged against).
 *   5 as 4 in schedule order through the online accumulator: each frame is
 *     predicted before it is folded in; stop when the running estimate stops
 *     falling (plateau rule below), report the frames used.
 * K sweep: circulant K-limited codes (btf_code_klimited) for K = 1, 2, 3, 5,
 * 20, 50 (scaled by n_led / 198 for K >= 20 on smaller rigs) beside the
 * S-matrix, each selected and reconstructed as paradigm 4, and arc codes
 * (btf_code_arc: K azimuthal neighbours on one LED ring) for K = 2, 5, 10,
 * the same way. The planner rule
 * (btf_plank_choose) picks K per n_s from a training proxy; the report says
 * whether its pick is on the (rig time, error) front of the held-out results.
 * 4L K sweep: each K's frames fitted in the log basis as 4L is; the 4L
 * planner applies the same rule to those fits' proxy errors (candidates:
 * the sweep and 4L on the S-matrix), reported against the 4L front.
 * Turntable budget: paradigm 4 with samples only at every other rotation
 * (half the stops, the same travel), only at the first half turn (half
 * the travel) and at the first three quarters, btf_select's rot_allowed: what the homing-plus-travel
 * overhead costs in error (rig time is mostly that overhead at small n_s).
 *
 * Sample counts keep the paper's rows-to-columns ratio n_s n_cam / d of
 * 100, 200, 400 at d = 1024 with 11 cameras: 1.07, 2.15, 4.30.
 * Unknown samples (tools/eval-unknown.h): per fold, btfd's default scan of
 * cross-class and out-of-range samples beside the held-out leather, in
 * unknown.csv and unknown.md.
 * Outputs (OUT): eval.csv, eval.md, error-vs-time.svg/.png (and -4l, the
 * log-basis fits by K), render-*.png,
 * schedules/ (fold 0's paradigm 2 and 4 schedules, for checking rig time by
 * hand), cache/ (bases), db/ (the database when none was given).
 */
#include "tools/eval-private.h"
#include "simscan/simscan.h"

#include <cblas.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* ---- paradigm 1: dense single-LED HDR capture --------------------------- */
int eval_run_dense(ctx_t *c, row_t *r, const char *sched_path, btf_error_t *err)
{
  btf_code_t code;
  int rc = btf_code_identity(c->rig->n_led, &code, err);
  if (rc) return rc;
  btf_sample_t *s;
  int n = eval_all_samples(c->rig, &code, &s);
  if (n < 0) {
    btf_code_free(&code);
    return btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
  }
  btf_schedule_t sch = {0};
  float *Y = NULL;
  uint8_t *mk = NULL;
  rc = btf_plank_schedule(&c->plan, &code, s, n, &sch, err);
  if (!rc) rc = eval_capture(c, &sch, &Y, &mk, err);
  if (!rc) {
    double t0 = btf_now_s();
    for (int k = 0; k < sch.n_steps; k++)
      for (int cam = 0; cam < c->rig->n_cam; cam++)
        memcpy(c->xh + (size_t)btf_rig_lv(c->rig, sch.steps[k].rot, cam, sch.steps[k].pat) * c->n_tx,
               Y + ((size_t)k * c->rig->n_cam + cam) * c->n_tx, sizeof(float) * c->n_tx);
    r->compute_s = btf_now_s() - t0;
    btf_plank_time_t t;
    rc = btf_plank_time(&c->plan, &sch, sch.n_steps, &t, err);
    eval_fill_time(c, r, &t);
    r->kappa = 1;
    r->n_s = n;
    r->K = 1;
    snprintf(r->code, sizeof r->code, "%s", code.name);
    if (!rc) rc = eval_score(c, r);
    if (!rc && sched_path) rc = btf_sched_write(sched_path, &sch, err);
    btf_sched_free(&sch);
  }
  free(Y);
  free(mk);
  free(s);
  btf_code_free(&code);
  return rc;
}

/* Least-squares demultiplexing of one view: Yv (n_pat x n_tx) = P X, X is
 * n_led x n_tx. LAPACK dgels (Householder QR, float64) on every column that
 * has no masked row; a column with masked rows is solved alone without them
 * while n_pat - masked >= n_led keeps it full column rank; below that the
 * saturated rows stay in at their lower bound (counted in *n_clipped). */
static int demux_view(const btf_code_t *code, const float *Yv, const uint8_t *Mv, int n_tx,
                      float *X, long *n_clipped, btf_error_t *err)
{
  int np = code->n_pat, nl = code->n_led;
  double *A = malloc(sizeof(double) * np * nl), *B = malloc(sizeof(double) * (size_t)np * n_tx);
  int *full = malloc(sizeof(int) * n_tx), nf = 0, rc = 0;
  if (!A || !B || !full) {
    free(A), free(B), free(full);
    return btf_error_set(err, BTF_ENOMEM, "eval: out of memory (demultiplexing)");
  }
  for (int j = 0; j < n_tx; j++) {
    int ok = 1;
    for (int i = 0; i < np && ok; i++) ok = Mv[(size_t)i * n_tx + j] != 0;
    if (ok) full[nf++] = j;
  }
  for (size_t i = 0; i < (size_t)np * nl; i++) A[i] = code->P[i];
  for (int i = 0; i < np; i++)
    for (int q = 0; q < nf; q++) B[(size_t)i * nf + q] = Yv[(size_t)i * n_tx + full[q]];
  if (nf) {
    int info = LAPACKE_dgels(LAPACK_ROW_MAJOR, 'N', np, nl, nf, A, nl, B, nf);
    if (info) rc = btf_error_set(err, BTF_ENUMERIC, "demultiplex: dgels info %d", info);
    for (int l = 0; l < nl && !rc; l++)
      for (int q = 0; q < nf; q++) X[(size_t)l * n_tx + full[q]] = (float)B[(size_t)l * nf + q];
  }
  for (int j = 0, q = 0; j < n_tx && !rc; j++) {
    if (q < nf && full[q] == j) {
      q++;
      continue;
    }
    int m = 0;
    for (int i = 0; i < np; i++) {
      if (!Mv[(size_t)i * n_tx + j]) continue;
      for (int l = 0; l < nl; l++) A[(size_t)m * nl + l] = code->P[(size_t)i * nl + l];
      B[m] = Yv[(size_t)i * n_tx + j];
      m++;
    }
    if (m < nl) {
      /* Too few unsaturated patterns to pin every LED down: keep the
       * saturated ones at their lower bound (what the merge returns) rather
       * than a minimum-norm guess; counted and reported. */
      m = np;
      for (int i = 0; i < np; i++) {
        for (int l = 0; l < nl; l++) A[(size_t)i * nl + l] = code->P[(size_t)i * nl + l];
        B[i] = Yv[(size_t)i * n_tx + j];
      }
      (*n_clipped)++;
    }
    int info = LAPACKE_dgels(LAPACK_ROW_MAJOR, 'N', m, nl, 1, A, nl, B, 1);
    if (info) rc = btf_error_set(err, BTF_ENUMERIC, "demultiplex: dgels info %d", info);
    for (int l = 0; l < nl && !rc; l++) X[(size_t)l * n_tx + j] = (float)B[l];
  }
  free(A);
  free(B);
  free(full);
  return rc;
}

/* ---- paradigm 2: every S-matrix pattern, demultiplexed, projected -------- */
/* keep (may be NULL): receives the schedule and, in *keepY / *keepM, the
 * frames (the caller frees them), for 2L. */
int eval_run_fullmux(ctx_t *c, row_t *r, double *demux_mean_rel, const char *sched_path,
                       btf_schedule_t *keep, float **keepY, uint8_t **keepM, btf_error_t *err)
{
  const btf_rig_t *rig = c->rig;
  btf_code_t code;
  int rc = btf_code_smatrix(rig->n_led, &code, err);
  if (rc) return rc;
  btf_sample_t *s;
  int n = eval_all_samples(rig, &code, &s);
  if (n < 0) {
    btf_code_free(&code);
    return btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
  }
  btf_schedule_t sch = {0};
  float *Y = NULL, *Yv = NULL, *X = NULL;
  uint8_t *mk = NULL, *Mv = NULL;
  int *step_of = malloc(sizeof(int) * n);
  rc = step_of ? btf_plank_schedule(&c->plan, &code, s, n, &sch, err)
               : btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
  if (!rc) rc = eval_capture(c, &sch, &Y, &mk, err);
  if (!rc) {
    double t0 = btf_now_s();
    long n_clipped = 0, n_sat = 0;
    for (size_t i = 0; i < (size_t)sch.n_steps * rig->n_cam * c->n_tx; i++) n_sat += !mk[i];
    for (int k = 0; k < sch.n_steps; k++) step_of[sch.steps[k].rot * code.n_pat + sch.steps[k].pat] = k;
    Yv = malloc(sizeof(float) * (size_t)code.n_pat * c->n_tx);
    Mv = malloc((size_t)code.n_pat * c->n_tx);
    X = btf_alloc(sizeof(float) * (size_t)c->n_lv * c->n_tx);
    if (!Yv || !Mv || !X) rc = btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
    for (int rot = 0; rot < rig->n_rot && !rc; rot++)
      for (int cam = 0; cam < rig->n_cam && !rc; cam++) {
        for (int p = 0; p < code.n_pat; p++) {
          size_t src = ((size_t)step_of[rot * code.n_pat + p] * rig->n_cam + cam) * c->n_tx;
          memcpy(Yv + (size_t)p * c->n_tx, Y + src, sizeof(float) * c->n_tx);
          memcpy(Mv + (size_t)p * c->n_tx, mk + src, c->n_tx);
        }
        rc = demux_view(&code, Yv, Mv, c->n_tx,
                        X + (size_t)btf_rig_lv(rig, rot, cam, 0) * c->n_tx, &n_clipped, err);
      }
    if (!rc) {
      btf_metrics_t dm;
      btf_metrics_compute(c->truth.m, X, (size_t)c->n_lv * c->n_tx, &dm);
      *demux_mean_rel = dm.mean_rel;
      BTF_INFO("eval", "paradigm 2: %ld of %zu frame entries saturated; %ld texel columns "
               "demultiplexed with saturated lower bounds", n_sat,
               (size_t)sch.n_steps * rig->n_cam * c->n_tx, n_clipped);
      /* The relative weights 1/max(x, eps) must not trust entries below the
       * demultiplexing noise: its error is absolute and the same for every
       * LED of a pixel, so the dark entries come out as +-sigma noise and
       * eps = 1e-3 median would weight that noise 1000x (measured at
       * `small`: log-RMSE 4.6 after projection). sigma is estimated from
       * the negative values (noise around true values near 0, symmetric):
       * eps = max(1e-3 median, 3 sigma). */
      double s2 = 0, med = btf_median_f(X, (size_t)c->n_lv * c->n_tx);
      size_t n_neg = 0;
      for (size_t i = 0; i < (size_t)c->n_lv * c->n_tx; i++)
        if (X[i] < 0) {
          s2 += (double)X[i] * X[i];
          n_neg++;
        }
      double eps = fmax(1e-3 * med, n_neg ? 3 * sqrt(s2 / n_neg) : 0);
      BTF_INFO("eval", "paradigm 2: projection floor eps %.3g (1e-3 median %.3g, %zu negative "
               "entries)", eps, 1e-3 * med, n_neg);
      btf_robust_opts_t ro;
      btf_robust_opts_default(&ro);
      ro.noise = eps;
      rc = btf_project_robust(c->U, c->n_lv, c->d, X, c->n_tx, &ro, c->V, NULL, err);
    }
    if (!rc) btf_expand(c->U, c->n_lv, c->d, c->V, c->n_tx, c->xh);
    r->compute_s = btf_now_s() - t0;
    btf_plank_time_t t;
    if (!rc) rc = btf_plank_time(&c->plan, &sch, sch.n_steps, &t, err);
    eval_fill_time(c, r, &t);
    r->kappa = btf_code_kappa(&code);
    r->n_s = n;
    r->K = code.k_max;
    snprintf(r->code, sizeof r->code, "%s", code.name);
    if (!rc) rc = eval_score(c, r);
    if (!rc && sched_path) rc = btf_sched_write(sched_path, &sch, err);
    if (!rc && keep) {
      *keep = sch;
      *keepY = Y;
      *keepM = mk;
      Y = NULL;
      mk = NULL;
    } else {
      btf_sched_free(&sch);
    }
  }
  free(Y);
  free(mk);
  free(Yv);
  free(Mv);
  btf_free(X);
  free(step_of);
  free(s);
  btf_code_free(&code);
  return rc;
}

#define EVAL_SELECT_TRIALS 2000
int eval_select_samples(ctx_t *c, const float *U, const float *sigma, int d,
                          const btf_code_t *code, int n_s, btf_sample_t *s, double *kappa,
                          btf_error_t *err)
{
  btf_select_opts_t so;
  btf_select_opts_default(&so);
  so.method = BTF_SELECT_FAST;
  so.seed = c->seed;
  /* A trial cap, as the daemon's default schedule has, so the eval gives
   * the same selection on every machine and at any load (a wall-time limit
   * made paradigm 4's error move by 7% between two runs); the time limit is
   * only a safety stop, and the log says when it ended a selection. */
  so.max_trials = EVAL_SELECT_TRIALS;
  so.time_limit_s = 120;
  so.rot_allowed = c->rot_allowed;
  btf_select_stats_t st;
  so.stats = &st;
  int rc = btf_select(c->rig, U, sigma, d, code, n_s, &so, s, kappa, err);
  if (!rc && st.timed_out)
    BTF_WARN("eval", "%s n_s %d: selection stopped by its %.0f s safety limit after %ld of %ld "
             "trials; this row is not reproducible", code->name, n_s, so.time_limit_s, st.trials,
             so.max_trials);
  else if (!rc)
    BTF_INFO("eval", "%s n_s %d: selection %ld trials in %.1f s, kappa %.3g", code->name, n_s,
             st.trials, st.time_s, st.kappa);
  return rc;
}

/* ---- paradigm 3: sparse single-LED, log basis ---------------------------- */
int eval_run_logsparse(ctx_t *c, const btf_code_t *ident, int n_s, row_t *r, btf_error_t *err)
{
  const btf_rig_t *rig = c->rig;
  btf_sample_t *s = malloc(sizeof *s * n_s);
  btf_schedule_t sch = {0};
  float *Y = NULL, *A = NULL;
  uint8_t *mk = NULL;
  int rc = !s ? btf_error_set(err, BTF_ENOMEM, "eval: out of memory") : eval_select_samples(c, c->lb.U, c->lb.sigma, c->lb.d, ident, n_s, s, &r->kappa, err);
  if (!rc) rc = btf_plank_schedule(&c->plan, ident, s, n_s, &sch, err);
  if (!rc) rc = eval_capture(c, &sch, &Y, &mk, err);
  int m = n_s * rig->n_cam, d = c->lb.d;
  if (!rc) {
    double t0 = btf_now_s();
    A = malloc(sizeof(float) * (size_t)m * d);
    rc = A ? btf_plank_rows(rig, &sch, sch.n_steps, c->lb.U, d, A, err)
           : btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
    /* the log map of the basis: y = ln((x + eps) / (ref + eps)); a merged
     * value <= 0 (noise around a dark entry) maps as 0 does */
    for (int k = 0; k < sch.n_steps && !rc; k++)
      for (int cam = 0; cam < rig->n_cam; cam++) {
        int lv = btf_rig_lv(rig, sch.steps[k].rot, cam, sch.steps[k].pat);
        double lref = log(c->lb.ref[lv] + c->lb.eps);
        float *y = Y + ((size_t)k * rig->n_cam + cam) * c->n_tx;
        for (int j = 0; j < c->n_tx; j++)
          y[j] = (float)(log(fmax(y[j], 0.0) + c->lb.eps) - lref);
      }
    btf_recon_opts_t o;
    btf_recon_opts_default(&o);
    o.weighting = BTF_RECON_PLAIN;
    o.lambda = -1;
    o.mask_nonfinite = 1;
    btf_recon_info_t info;
    if (!rc) rc = btf_recon_solve(A, m, d, Y, c->n_tx, mk, c->lb.sigma, &o, c->V, &info, err);
    if (!rc) {
      btf_expand(c->lb.U, c->n_lv, d, c->V, c->n_tx, c->xh);
      long clamped = 0;
      for (int i = 0; i < c->n_lv; i++) {
        double rf = c->lb.ref[i] + c->lb.eps;
        double lo = log(c->lb.eps / rf), hi = log((c->train_max + c->lb.eps) / rf);
        float *x = c->xh + (size_t)i * c->n_tx;
        for (int j = 0; j < c->n_tx; j++) {
          double y = x[j];
          if (!(y >= lo)) y = lo, clamped++; /* NaN too: then x = 0, and it is counted */
          else if (y > hi) y = hi, clamped++;
          x[j] = (float)(exp(y) * rf - c->lb.eps);
        }
      }
      r->clamped = clamped;
      if (clamped)
        BTF_INFO("eval", "paradigm 3 n_s %d: %ld of %zu entries clamped to [0, %.3g]", n_s,
                 clamped, (size_t)c->n_lv * c->n_tx, c->train_max);
    }
    r->compute_s = btf_now_s() - t0;
    btf_plank_time_t t;
    if (!rc) rc = btf_plank_time(&c->plan, &sch, sch.n_steps, &t, err);
    eval_fill_time(c, r, &t);
    r->n_s = n_s;
    r->K = 1;
    snprintf(r->code, sizeof r->code, "%s", ident->name);
    if (!rc) rc = eval_score(c, r);
  }
  btf_sched_free(&sch);
  free(Y);
  free(mk);
  free(A);
  free(s);
  return rc;
}

/* ---- paradigms 4 and the K sweep: select, capture, product recon --------- */
int eval_run_sparse(ctx_t *c, const btf_code_t *code, int n_s, btf_sample_t *s, row_t *r,
                      const char *sched_path, btf_schedule_t *keep, float **keepY,
                      uint8_t **keepM, btf_error_t *err)
{
  btf_schedule_t sch = {0};
  float *Y = NULL;
  uint8_t *mk = NULL;
  int rc = eval_select_samples(c, c->U, c->sigma, c->d, code, n_s, s, &r->kappa, err);
  if (!rc) rc = btf_plank_schedule(&c->plan, code, s, n_s, &sch, err);
  if (!rc) rc = eval_capture(c, &sch, &Y, &mk, err);
  if (!rc) {
    double t0 = btf_now_s();
    rc = btf_plank_recon(c->rig, c->noise_free ? NULL : &c->plan.cam, c->U, c->sigma, c->d, &sch,
                         sch.n_steps, code->k_max > 1, Y, mk, c->V, NULL, err);
    if (!rc) btf_expand(c->U, c->n_lv, c->d, c->V, c->n_tx, c->xh);
    r->compute_s = btf_now_s() - t0;
    btf_plank_time_t t;
    if (!rc) rc = btf_plank_time(&c->plan, &sch, sch.n_steps, &t, err);
    eval_fill_time(c, r, &t);
    r->n_s = n_s;
    r->K = code->k_max;
    snprintf(r->code, sizeof r->code, "%s", code->name);
    if (!rc) rc = eval_score(c, r);
    if (!rc && sched_path) rc = btf_sched_write(sched_path, &sch, err);
  }
  if (!rc && keep) {
    *keep = sch;
    *keepY = Y;
    *keepM = mk;
    return 0;
  }
  btf_sched_free(&sch);
  free(Y);
  free(mk);
  return rc;
}

/* ---- paradigm 4L: paradigm 4's frames, fitted in the log basis ------------
 * The same schedule and the same captured frames as the paradigm 4 (or
 * turntable budget) row it follows, so the same rig time; only the
 * reconstruction differs: btf_logbasis_fit_mux (solver/logmux.c), capped at
 * the brightest training entry. lambda (the expected relative residual of a
 * row) is chosen per fold and schedule on a training leather, never the
 * held-out one, as the K planner does: that leather is captured through the
 * same schedule and camera model, fitted at each of logmux_lambdas, and the
 * lowest mean relative error wins. The same proxy fits pick gamma, the
 * posterior shrink exp(-gamma var ln x) (btf_logmux_shrink; 0 is the MAP
 * fit, 1.5 the minimiser of the expected squared relative error if the
 * Laplace variance were calibrated; a larger pick says by how much it is
 * too small). A gamma > 0 competes only if its proxy log-RMSE is no worse
 * than the MAP fit's at that lambda: the shrink must not buy mean relative
 * error (squared, so ruled by overshoots) with log-RMSE. The
 * turntable-budget rows reuse the lambda and gamma of the paradigm 4
 * schedule with their n_s. The 4L K sweep picks lambda from a wider grid,
 * because sparse patterns want a stronger prior than the S-matrix (at
 * `small`, fold leather-11, n_s 50, single LEDs: lambda 0.02 gave mean
 * relative error 3.2 and log-RMSE 0.200, 0.15 gave 0.35 / 0.123, 0.3 0.24 /
 * 0.125, and 1.0 0.22 / 0.183, so the grid stops at 0.4, where the mean
 * relative error stops paying for log-RMSE), but by the MAP fits alone,
 * and by their log-RMSE: the MAP is the log-space estimate, and the shrink
 * below is what trades for mean relative error (with log residuals, same
 * fold: lambda 0.1 / 0.2 / 0.5 gave log-RMSE 0.105 / 0.099 / 0.112 and mean
 * relative 0.32 / 0.28 / 0.30, so both metrics agree on single LEDs; K = 2
 * had its lowest of both at 0.02; docs/eval-small: 0.2 for single LEDs at
 * every n_s of both folds); then gamma is picked at that lambda and at
 * LOGMUX_LAMBDA_FULL, the better pair winning. A posterior costs about as
 * much as the fit at any n_s (every row of the BTF), so six per schedule
 * would have doubled the `small` eval; and gamma at the MAP's lambda alone
 * lost to the fixed 0.02 for K >= 2 (at `tiny`, n_s 46: K = 3 mean
 * relative 1.33 against 0.83, K = 5 1.48 against 0.90: the shrink, not the
 * prior, tames the MAP's overshoots there), while for single LEDs it gave
 * 0.19 against 1.7. Its proxy errors are the 4L planner's predictions (the
 * K rule of plan-k.h applied to these fits). 2L keeps LOGMUX_LAMBDA_FULL:
 * each of its fits has every sample's rows (minutes). */
const double logmux_lambdas[N_LOGMUX_LAMBDAS] = {0.01, 0.02, 0.05};
const double logmux_lambdas_k[N_LOGMUX_LAMBDAS_K] = {0.01, 0.02, 0.05, 0.1, 0.2, 0.4};
const double logmux_gammas[N_LOGMUX_GAMMAS] = {0, 0.5, 1, 1.5, 2, 3, 4.5, 6, 9, 12, 18, 27};

/* Appends the 4L twin of row R->r[twin], whose schedule sch captured Y, mk:
 * the copy carries its rig time, kappa and n_s, which 4L shares by
 * construction. *lambda < 0: lambda and gamma are picked on the proxy;
 * *gamma < 0 alone: gamma at the given lambda; both set: used as given. */
int eval_run_logmux(ctx_t *c, rows_t *R, int twin, const btf_schedule_t *sch,
                      const float *Y, const uint8_t *mk,
                      double *lambda, double *gamma, int sweep, btf_error_t *err)
{
  row_t *r = eval_rows_add(R);
  *r = R->r[twin];
  r->paradigm = P_LOGMUX;
  btf_logmux_rows_t rows;
  int rc = btf_sched_logmux_rows(sch, c->rig, NULL, sch->n_steps, &rows, err);
  if (rc) return rc;
  btf_logmux_opts_t o;
  btf_logmux_opts_product(&o);
  o.cap = c->train_max;
  o.prior_n = c->prior_n;
  btf_logmux_info_t info;
  const size_t nx = (size_t)c->n_lv * c->n_tx;
  float *lv = malloc(sizeof(float) * nx), *lref = malloc(sizeof(float) * c->n_lv);
  if (!lv || !lref) rc = btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
  o.logvar = lv;
  double t0 = btf_now_s();
  r->proxy_err = r->proxy_log = NAN;
  r->planned_s = sch->predicted_s;
  if (!rc && (!(*lambda >= 0) || !(*gamma >= 0))) {
    const int pick_lambda = !(*lambda >= 0);
    const double fixed_lambda = *lambda;
    size_t nf = (size_t)rows.m * c->n_tx;
    float *Yp = malloc(sizeof(float) * nf), *xs = malloc(sizeof(float) * nx);
    uint8_t *mp = malloc(nf);
    /* a copy of the steps: a retake on the proxy must not change the
     * held-out capture's schedule (btf_plank_capture appends exposures) */
    btf_schedule_t ps = *sch;
    ps.steps = malloc(sizeof *ps.steps * (sch->n_steps ? sch->n_steps : 1));
    if (!Yp || !xs || !mp || !ps.steps)
      rc = btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
    else memcpy(ps.steps, sch->steps, sizeof *ps.steps * sch->n_steps);
    if (!rc)
      rc = btf_plank_capture(&c->plan, c->proxy, &ps, c->seed ^ 0x10a, c->noise_free, Yp, mp,
                             NULL, err);
    /* the proxy's frames' noise floors, as btfd's frames carry them */
    float *nzp = !rc && !c->noise_free ? btf_simscan_noise(&c->plan.cam, &ps, c->rig->n_cam)
                                       : NULL;
    if (!rc && !c->noise_free && !nzp) rc = btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
    rows.noise = nzp;
    free(ps.steps);
    /* each fit at the frames' level, as the product fits (solver.h) */
    btf_logbasis_t lbp = c->lb;
    double lev_p, cap_p;
    double best = INFINITY, best_log = NAN;
    int joint = pick_lambda;
    double lam = fixed_lambda, lams[2];
    int n_lam = 1;
    if (pick_lambda && sweep) {
      /* the K sweep: the lambda of the MAP fit with the lowest log-RMSE,
       * and LOGMUX_LAMBDA_FULL, each with gamma (see above) */
      double bm = INFINITY;
      o.logvar = NULL;
      for (int k = 0; k < N_LOGMUX_LAMBDAS_K && !rc; k++) {
        btf_metrics_t pm;
        o.lambda = logmux_lambdas_k[k];
        rc = btf_logbasis_fit_mux_leveled(&c->lb, &rows, Yp, mp, c->n_tx, &o, lref, &lbp,
                                          &lev_p, &cap_p, c->xh, NULL, err);
        if (!rc) rc = btf_metrics_compute(c->proxy->m, c->xh, nx, &pm);
        if (rc) break;
        BTF_INFO("eval", "paradigm 4L n_s %d: lambda %g (MAP) on the training proxy: mean "
                 "relative %.4f, log-RMSE %.4f", sch->n_steps, o.lambda, pm.mean_rel,
                 pm.log_rmse);
        if (pm.log_rmse < bm) bm = pm.log_rmse, lam = o.lambda;
      }
      o.logvar = lv;
      joint = 0;
      lams[1] = LOGMUX_LAMBDA_FULL;
      n_lam = lam == LOGMUX_LAMBDA_FULL ? 1 : 2;
    }
    lams[0] = lam;
    for (int k = 0; k < (joint ? N_LOGMUX_LAMBDAS : n_lam) && !rc; k++) {
      o.lambda = joint ? logmux_lambdas[k] : lams[k];
      rc = btf_logbasis_fit_mux_leveled(&c->lb, &rows, Yp, mp, c->n_tx, &o, lref, &lbp, &lev_p,
                                        &cap_p, c->xh, NULL, err);
      double log0 = INFINITY;
      for (int g = 0; g < N_LOGMUX_GAMMAS && !rc; g++) {
        btf_metrics_t pm;
        btf_logmux_shrink(&lbp, c->xh, lv, nx, logmux_gammas[g], xs);
        rc = btf_metrics_compute(c->proxy->m, xs, nx, &pm);
        if (g == 0) log0 = pm.log_rmse;
        int ok = g == 0 || pm.log_rmse <= log0;
        BTF_INFO("eval", "paradigm 4L n_s %d: lambda %g, gamma %g on the training proxy: mean "
                 "relative %.4f, log-RMSE %.4f%s", sch->n_steps, o.lambda, logmux_gammas[g],
                 pm.mean_rel, pm.log_rmse, ok ? "" : " (log-RMSE above the MAP's: out)");
        if (!rc && ok && pm.mean_rel < best)
          best = pm.mean_rel, best_log = pm.log_rmse, *lambda = o.lambda,
          *gamma = logmux_gammas[g];
      }
    }
    r->proxy_err = best;
    r->proxy_log = best_log;
    rows.noise = NULL;
    free(nzp);
    free(Yp);
    free(xs);
    free(mp);
  }
  o.lambda = *lambda;
  o.logvar = *gamma > 0 ? lv : NULL; /* gamma 0 keeps the MAP: no posterior needed */
  float *nz = !rc && !c->noise_free ? btf_simscan_noise(&c->plan.cam, sch, c->rig->n_cam) : NULL;
  if (!rc && !c->noise_free && !nz) rc = btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
  rows.noise = nz;
  double t1 = btf_now_s();
  btf_logbasis_t lbh = c->lb;
  double lev = 1, cap_h;
  if (!rc)
    rc = btf_logbasis_fit_mux_leveled(&c->lb, &rows, Y, mk, c->n_tx, &o, lref, &lbh, &lev,
                                      &cap_h, c->xh, &info, err);
  if (!rc && o.logvar) btf_logmux_shrink(&lbh, c->xh, lv, nx, *gamma, c->xh);
  r->compute_s = btf_now_s() - t1;
  if (!rc) {
    r->clamped = info.n_clamped;
    r->lambda = o.lambda;
    r->gamma = *gamma;
    BTF_INFO("eval", "paradigm 4L n_s %d (lambda %g, gamma %g, chosen in %.1f s): %.1f s, "
             "iterations mean %.1f max %d, %ld unconverged, %ld clamped", sch->n_steps,
             o.lambda, *gamma, t1 - t0, r->compute_s, info.iters_mean, info.iters_max,
             info.n_unconverged, info.n_clamped);
    rc = eval_score(c, r);
  }
  /* the product's held-out check of this fit (what btfd reports): the
   * log residual of frames the fit did not see, in est_err */
  if (!rc) {
    btf_logmux_heldout_t ho;
    rc = btf_logmux_heldout(&c->lb, c->rig, &rows, c->rig->n_cam, Y, mk, c->n_tx, o.lambda, 5,
                            &ho, err);
    r->est_err = ho.frame_log_rmse;
  }
  free(lv);
  free(lref);
  free(nz);
  btf_sched_logmux_rows_free(&rows);
  return rc;
}

int eval_expected(ctx_t *c, const btf_code_t *code, const btf_schedule_t *sch, row_t *r,
                  btf_error_t *err)
{
  return btf_plank_expected(c->rig, &c->lb, &c->plan.cam, code, sch, r->lambda, r->gamma,
                            &r->expected, NULL, err);
}

/* ---- paradigm 4D: designed for the basis ---------------------------------
 * The samples chosen on the expected error of the log fit (patterns.h
 * BTF_GREEDY_BAYES on the fold's log basis, tools/plan-k.h), then captured,
 * timed and fitted exactly as a 4L K-sweep row (lambda and gamma on the
 * training proxy), so it sits on the same front as the κ selections of the
 * same code and n_s. Its expected log-RMSE, and the 4L rows', are the
 * figure `btf plan` prints, at the lambda and gamma the fit used. */
int eval_run_design(ctx_t *c, rows_t *R, const btf_code_t *code, int n_s, btf_error_t *err)
{
  btf_schedule_t sch = {0};
  float *Y = NULL, *gain = malloc(sizeof(float) * (size_t)c->n_lv);
  uint8_t *mk = NULL;
  btf_sample_t *s = malloc(sizeof *s * (size_t)n_s);
  btf_select_opts_t so;
  btf_select_stats_t st = {0};
  double kappa = NAN;
  int rc = !gain || !s ? btf_error_set(err, BTF_ENOMEM, "eval: out of memory") : 0;
  if (!rc) rc = btf_plank_design_opts(c->rig, &c->lb, code, gain, &so, err);
  so.rot_allowed = c->rot_allowed;
  so.stats = &st;
  double t0 = btf_now_s();
  if (!rc) rc = btf_select(c->rig, c->lb.U, c->lb.sigma, c->lb.d, code, n_s, &so, s, &kappa, err);
  const double t_design = btf_now_s() - t0;
  if (!rc) rc = btf_plank_schedule(&c->plan, code, s, n_s, &sch, err);
  if (!rc) rc = eval_capture(c, &sch, &Y, &mk, err);
  btf_plank_time_t t;
  if (!rc) rc = btf_plank_time(&c->plan, &sch, sch.n_steps, &t, err);
  if (!rc) {
    /* the twin the 4L fit copies (timing, n_s, code), dropped after it */
    const int twin = R->n;
    row_t *r = eval_rows_add(R);
    eval_fill_time(c, r, &t);
    r->n_s = n_s;
    r->K = code->k_max;
    r->kappa = kappa;
    snprintf(r->code, sizeof r->code, "%s", code->name);
    double l = -1, g = -1;
    rc = eval_run_logmux(c, R, twin, &sch, Y, mk, &l, &g, 1, err);
    if (!rc) {
      R->r[twin] = R->r[R->n - 1];
      R->n--;
      r = &R->r[twin];
      r->paradigm = P_DESIGN;
      r->design_s = t_design;
      rc = eval_expected(c, code, &sch, r, err);
      BTF_INFO("eval", "paradigm 4D %s n_s %d: designed in %.2f s, log-RMSE %.4f, expected "
               "%.4f, rig %.0f s", code->name, n_s, t_design, r->m.log_rmse, r->expected,
               r->rig_time_s);
    }
  }
  btf_sched_free(&sch);
  free(Y), free(mk), free(s), free(gain);
  return rc;
}

/* ---- paradigm 5: online, predict-before-fold, plateau stop ---------------
 * Rule: after at least ceil(d / n_cam) frames (fewer rows than basis
 * columns cannot pin the preview down), let e_k be the median of the last
 * W = 4 predicted residuals; stop at the first k with e_k >= 0.97 e_{k-W}
 * (less than 3% gain over the last W frames), or when the schedule ends.
 * The median damps the jump at the first frame of each new rotation. */
int eval_run_online(ctx_t *c, const btf_schedule_t *sch, const float *Y, const uint8_t *mk,
                      row_t *r, btf_error_t *err)
{
  const btf_rig_t *rig = c->rig;
  int n_cam = rig->n_cam, d = c->d, n_tx = c->n_tx, ns = sch->n_steps;
  btf_online_opts_t oo;
  btf_online_opts_default(&oo);
  btf_plank_recon_opts(&oo.recon, c->U, c->n_lv, d, 1);
  oo.keep_frames = 1;
  btf_online_t *on;
  int rc = btf_online_create(d, n_tx, c->sigma, oo.recon.lambda, &oo, &on, err);
  if (rc) return rc;
  float *A = malloc(sizeof(float) * (size_t)ns * n_cam * d);
  double *pred = calloc(ns, sizeof *pred);
  rc = A && pred ? btf_plank_rows(rig, sch, ns, c->U, d, A, err)
                 : btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
  int k_min = (d + n_cam - 1) / n_cam, W = 4, used = ns;
  double t0 = btf_now_s(), est = NAN;
  for (int k = 0; k < ns && !rc; k++) {
    const float *a = A + (size_t)k * n_cam * d;
    const float *y = Y + (size_t)k * n_cam * n_tx;
    const uint8_t *m = mk + (size_t)k * n_cam * n_tx;
    if (k > 0) {
      rc = btf_online_preview(on, NULL, err);
      if (!rc) rc = btf_online_predict(on, a, n_cam, y, m, &pred[k], err);
    } else {
      pred[k] = 1;
    }
    if (!rc) rc = btf_online_add_frame(on, a, n_cam, y, m, err);
    if (rc || k + 1 < k_min + W || k + 1 >= ns) continue;
    double w1[4], w0[4];
    for (int q = 0; q < W; q++) {
      w1[q] = pred[k - q];
      w0[q] = pred[k - W - q > 0 ? k - W - q : 1];
    }
    /* median of 4 by sorting */
    for (int i = 0; i < W; i++)
      for (int j = i + 1; j < W; j++) {
        if (w1[j] < w1[i]) { double t = w1[i]; w1[i] = w1[j]; w1[j] = t; }
        if (w0[j] < w0[i]) { double t = w0[i]; w0[i] = w0[j]; w0[j] = t; }
      }
    double e1 = 0.5 * (w1[1] + w1[2]), e0 = 0.5 * (w0[1] + w0[2]);
    est = e1;
    if (e1 >= 0.97 * e0) {
      used = k + 1;
      break;
    }
  }
  if (!rc) rc = btf_online_final(on, c->V, NULL, err);
  if (!rc) btf_expand(c->U, c->n_lv, d, c->V, n_tx, c->xh);
  r->compute_s = btf_now_s() - t0;
  if (isnan(est) && used >= 2) est = pred[used - 1];
  r->est_err = est;
  btf_plank_time_t t;
  if (!rc) rc = btf_plank_time(&c->plan, sch, used, &t, err);
  eval_fill_time(c, r, &t);
  r->n_s = used;
  r->K = 0;
  if (!rc) rc = eval_score(c, r);
  btf_online_free(on);
  free(A);
  free(pred);
  return rc;
}
