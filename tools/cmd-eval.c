/* cmd-eval.c — `btf eval`: reconstruction error against acquisition time,
 * leave-one-out over the leather database (issue 3).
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
 *     metric, the best the basis allows (issue 3's "against the projection").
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
#include "tools/btf-tool.h"
#include "tools/plan-k.h"
#include "tools/eval-classes.h"
#include "tools/eval-unknown.h"
#include "tools/plot.h"
#include "config/config.h"

#include <cblas.h>
#include <errno.h>
#include <getopt.h>
#include <jansson.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <stdarg.h>
#include <sys/stat.h>
#include <unistd.h>

#define N_NS 3
static const double ns_ratio[N_NS] = {100.0 * 11 / 1024, 200.0 * 11 / 1024, 400.0 * 11 / 1024};
#define MAX_K 12

/* snprintf for paths: vsnprintf, so the compiler does not guess at
 * truncation; a truncated path is cut, and --out is limited to 2048 chars
 * so none is. */
static void pathf(char *buf, size_t n, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static void pathf(char *buf, size_t n, const char *fmt, ...)
{
  va_list ap;
  va_start(ap, fmt);
  vsnprintf(buf, n, fmt, ap);
  va_end(ap);
}

enum { P_DENSE = 1, P_FULLMUX, P_LOGSPARSE, P_PAPER, P_ONLINE, P_KSWEEP, P_PLAN, P_TURN, P_LOGMUX, P_PROJ,
       P_LOGMUX_K, P_LOGMUX_PLAN, P_LOGMUX_FULL };
static const char *pname[] = {"", "1 dense single-LED", "2 full multiplexing + projection",
                              "3 sparse single-LED, log basis", "4 sparse multiplexed, rel-L2",
                              "5 = 4 + early stop", "K sweep", "planner pick",
                              "4 on fewer rotations", "4L sparse multiplexed, log basis",
                              "projection (the basis's best)", "4L K sweep", "4L planner pick",
                              "2L full multiplexing, log-basis fit"};

typedef struct row {
  int paradigm, fold, K, n_s, steps, frames, pick;
  long retakes;               /* exposures added to the plan after saturation */
  long clamped;               /* paradigm 3: entries clamped to the training range */
  char holdout[BTF_NAME_MAX], code[160]; /* code: the planner's picks over folds too */
  double exposure_sum_s, rig_time_s, compute_s, kappa, est_err;
  double lambda, gamma;       /* paradigm 4L: lambda and the shrink chosen on the training proxy */
  double proxy_err, proxy_log; /* 4L: the proxy's mean relative error and log-RMSE there */
  double planned_s;           /* the schedule's predicted rig time (before any retake) */
  btf_metrics_t m;
} row_t;

typedef struct rows {
  row_t *r;
  int n, cap;
} rows_t;

static row_t *rows_add(rows_t *R)
{
  if (R->n == R->cap) {
    R->cap = R->cap ? 2 * R->cap : 64;
    R->r = realloc(R->r, sizeof(row_t) * R->cap);
  }
  row_t *r = &R->r[R->n++];
  memset(r, 0, sizeof *r);
  r->est_err = r->proxy_err = r->proxy_log = NAN;
  r->pick = -1;
  return r;
}

typedef struct ctx {
  const btf_rig_t *rig;
  btf_plan_t plan;            /* exposure + timing hooks, brightness from the training tables */
  btf_data_t truth;
  int n_lv, n_tx, d;
  float *U, *sigma;           /* relative-L2 basis */
  btf_logbasis_t lb;
  float *xh, *V;              /* n_lv x n_tx, d x n_tx scratch */
  uint64_t seed;
  int noise_free;
  const unsigned char *rot_allowed; /* NULL: every rotation (the turntable budget rows) */
  long retakes;               /* exposures added after saturation, all captures */
  double train_max;           /* the brightest finite training entry (paradigm 3's cap) */
  double prior_n;             /* training columns behind the log basis's sigma */
  const btf_data_t *proxy;    /* a training leather (4L's lambda, as the K planner's) */
  long last_retakes;          /* of the last capture */
  btf_progress_t prog;
  double done;
} ctx_t;

static void step_done(ctx_t *c, double w)
{
  c->done += w;
  btf_progress_update(&c->prog, c->done);
}

static int score(ctx_t *c, row_t *r)
{
  return btf_metrics_compute(c->truth.m, c->xh, (size_t)c->n_lv * c->n_tx, &r->m);
}

/* Captures the whole schedule: Y and mask are allocated here. */
static int capture(ctx_t *c, btf_schedule_t *sch, float **Y, uint8_t **mask,
                   btf_error_t *err)
{
  size_t n = (size_t)sch->n_steps * c->rig->n_cam * c->n_tx;
  *Y = malloc(sizeof(float) * n);
  *mask = malloc(n);
  if (!*Y || !*mask) return btf_error_set(err, BTF_ENOMEM, "eval: out of memory for frames");
  long retakes = 0;
  int rc = btf_plank_capture(&c->plan, &c->truth, sch, c->seed, c->noise_free, *Y, *mask,
                             &retakes, err);
  c->retakes += retakes;
  c->last_retakes = retakes;
  return rc;
}

static void fill_time(ctx_t *c, row_t *r, const btf_plank_time_t *t)
{
  r->retakes = c->last_retakes;
  r->steps = t->steps;
  r->frames = t->frames;
  r->exposure_sum_s = t->exposure_sum_s;
  r->rig_time_s = t->total_s;
}

static int all_samples(const btf_rig_t *rig, const btf_code_t *code, btf_sample_t **s)
{
  int n = rig->n_rot * code->n_pat;
  *s = malloc(sizeof **s * n);
  for (int r = 0; r < rig->n_rot; r++)
    for (int p = 0; p < code->n_pat; p++) (*s)[r * code->n_pat + p] = (btf_sample_t){r, p};
  return n;
}

/* ---- paradigm 1: dense single-LED HDR capture --------------------------- */
static int run_dense(ctx_t *c, row_t *r, const char *sched_path, btf_error_t *err)
{
  btf_code_t code;
  int rc = btf_code_identity(c->rig->n_led, &code, err);
  if (rc) return rc;
  btf_sample_t *s;
  int n = all_samples(c->rig, &code, &s);
  btf_schedule_t sch;
  float *Y = NULL;
  uint8_t *mk = NULL;
  rc = btf_plank_schedule(&c->plan, &code, s, n, &sch, err);
  if (!rc) rc = capture(c, &sch, &Y, &mk, err);
  if (!rc) {
    double t0 = btf_now_s();
    for (int k = 0; k < sch.n_steps; k++)
      for (int cam = 0; cam < c->rig->n_cam; cam++)
        memcpy(c->xh + (size_t)btf_rig_lv(c->rig, sch.steps[k].rot, cam, sch.steps[k].pat) * c->n_tx,
               Y + ((size_t)k * c->rig->n_cam + cam) * c->n_tx, sizeof(float) * c->n_tx);
    r->compute_s = btf_now_s() - t0;
    btf_plank_time_t t;
    rc = btf_plank_time(&c->plan, &sch, sch.n_steps, &t, err);
    fill_time(c, r, &t);
    r->kappa = 1;
    r->n_s = n;
    r->K = 1;
    snprintf(r->code, sizeof r->code, "%s", code.name);
    if (!rc) rc = score(c, r);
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
static int run_fullmux(ctx_t *c, row_t *r, double *demux_mean_rel, const char *sched_path,
                       btf_schedule_t *keep, float **keepY, uint8_t **keepM, btf_error_t *err)
{
  const btf_rig_t *rig = c->rig;
  btf_code_t code;
  int rc = btf_code_smatrix(rig->n_led, &code, err);
  if (rc) return rc;
  btf_sample_t *s;
  int n = all_samples(rig, &code, &s);
  btf_schedule_t sch;
  float *Y = NULL, *Yv = NULL, *X = NULL;
  uint8_t *mk = NULL, *Mv = NULL;
  int *step_of = malloc(sizeof(int) * n);
  rc = btf_plank_schedule(&c->plan, &code, s, n, &sch, err);
  if (!rc) rc = capture(c, &sch, &Y, &mk, err);
  if (!rc) {
    double t0 = btf_now_s();
    long n_clipped = 0, n_sat = 0;
    for (size_t i = 0; i < (size_t)sch.n_steps * rig->n_cam * c->n_tx; i++) n_sat += !mk[i];
    for (int k = 0; k < sch.n_steps; k++) step_of[sch.steps[k].rot * code.n_pat + sch.steps[k].pat] = k;
    Yv = malloc(sizeof(float) * (size_t)code.n_pat * c->n_tx);
    Mv = malloc((size_t)code.n_pat * c->n_tx);
    X = btf_alloc(sizeof(float) * (size_t)c->n_lv * c->n_tx);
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
    fill_time(c, r, &t);
    r->kappa = btf_code_kappa(&code);
    r->n_s = n;
    r->K = code.k_max;
    snprintf(r->code, sizeof r->code, "%s", code.name);
    if (!rc) rc = score(c, r);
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
static int select_samples(ctx_t *c, const float *U, const float *sigma, int d,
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
static int run_logsparse(ctx_t *c, const btf_code_t *ident, int n_s, row_t *r, btf_error_t *err)
{
  const btf_rig_t *rig = c->rig;
  btf_sample_t *s = malloc(sizeof *s * n_s);
  btf_schedule_t sch = {0};
  float *Y = NULL, *A = NULL;
  uint8_t *mk = NULL;
  int rc = select_samples(c, c->lb.U, c->lb.sigma, c->lb.d, ident, n_s, s, &r->kappa, err);
  if (!rc) rc = btf_plank_schedule(&c->plan, ident, s, n_s, &sch, err);
  if (!rc) rc = capture(c, &sch, &Y, &mk, err);
  int m = n_s * rig->n_cam, d = c->lb.d;
  if (!rc) {
    double t0 = btf_now_s();
    A = malloc(sizeof(float) * (size_t)m * d);
    rc = btf_plank_rows(rig, &sch, sch.n_steps, c->lb.U, d, A, err);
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
    fill_time(c, r, &t);
    r->n_s = n_s;
    r->K = 1;
    snprintf(r->code, sizeof r->code, "%s", ident->name);
    if (!rc) rc = score(c, r);
  }
  btf_sched_free(&sch);
  free(Y);
  free(mk);
  free(A);
  free(s);
  return rc;
}

/* ---- paradigms 4 and the K sweep: select, capture, product recon --------- */
static int run_sparse(ctx_t *c, const btf_code_t *code, int n_s, btf_sample_t *s, row_t *r,
                      const char *sched_path, btf_schedule_t *keep, float **keepY,
                      uint8_t **keepM, btf_error_t *err)
{
  btf_schedule_t sch = {0};
  float *Y = NULL;
  uint8_t *mk = NULL;
  int rc = select_samples(c, c->U, c->sigma, c->d, code, n_s, s, &r->kappa, err);
  if (!rc) rc = btf_plank_schedule(&c->plan, code, s, n_s, &sch, err);
  if (!rc) rc = capture(c, &sch, &Y, &mk, err);
  if (!rc) {
    double t0 = btf_now_s();
    rc = btf_plank_recon(c->rig, c->noise_free ? NULL : &c->plan.cam, c->U, c->sigma, c->d, &sch,
                         sch.n_steps, code->k_max > 1, Y, mk, c->V, NULL, err);
    if (!rc) btf_expand(c->U, c->n_lv, c->d, c->V, c->n_tx, c->xh);
    r->compute_s = btf_now_s() - t0;
    btf_plank_time_t t;
    if (!rc) rc = btf_plank_time(&c->plan, &sch, sch.n_steps, &t, err);
    fill_time(c, r, &t);
    r->n_s = n_s;
    r->K = code->k_max;
    snprintf(r->code, sizeof r->code, "%s", code->name);
    if (!rc) rc = score(c, r);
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
static const double logmux_lambdas[] = {0.01, 0.02, 0.05};
#define N_LOGMUX_LAMBDAS 3
static const double logmux_lambdas_k[] = {0.01, 0.02, 0.05, 0.1, 0.2, 0.4};
#define N_LOGMUX_LAMBDAS_K 6
static const double logmux_gammas[] = {0, 0.5, 1, 1.5, 2, 3, 4.5, 6, 9, 12, 18, 27};
#define N_LOGMUX_GAMMAS 12
#define LOGMUX_LAMBDA_FULL 0.02

/* Appends the 4L twin of row R->r[twin], whose schedule sch captured Y, mk:
 * the copy carries its rig time, kappa and n_s, which 4L shares by
 * construction. *lambda < 0: lambda and gamma are picked on the proxy;
 * *gamma < 0 alone: gamma at the given lambda; both set: used as given. */
static int run_logmux(ctx_t *c, rows_t *R, int twin, const btf_schedule_t *sch,
                      const float *Y, const uint8_t *mk,
                      double *lambda, double *gamma, int sweep, btf_error_t *err)
{
  row_t *r = rows_add(R);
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
    rc = score(c, r);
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

/* ---- paradigm 5: online, predict-before-fold, plateau stop ---------------
 * Rule: after at least ceil(d / n_cam) frames (fewer rows than basis
 * columns cannot pin the preview down), let e_k be the median of the last
 * W = 4 predicted residuals; stop at the first k with e_k >= 0.97 e_{k-W}
 * (less than 3% gain over the last W frames), or when the schedule ends.
 * The median damps the jump at the first frame of each new rotation. */
static int run_online(ctx_t *c, const btf_schedule_t *sch, const float *Y, const uint8_t *mk,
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
  rc = btf_plank_rows(rig, sch, ns, c->U, d, A, err);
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
  fill_time(c, r, &t);
  r->n_s = used;
  r->K = 0;
  if (!rc) rc = score(c, r);
  btf_online_free(on);
  free(A);
  free(pred);
  return rc;
}

/* ---- bases, cached per fold ---------------------------------------------- */
static int meta_materials_match(const char *meta, const btf_db_t *train)
{
  json_t *j = meta ? json_loads(meta, 0, NULL) : NULL;
  json_t *mats = j ? json_object_get(j, "materials") : NULL;
  /* a basis cached before the weight model (no "weights") is retrained */
  const char *w = j ? json_string_value(json_object_get(j, "weights")) : NULL;
  int ok = json_is_array(mats) && (int)json_array_size(mats) == train->n && w &&
           !strcmp(w, "auto");
  for (int i = 0; ok && i < train->n; i++) {
    const char *nm = json_string_value(json_object_get(json_array_get(mats, i), "name"));
    ok = nm && !strcmp(nm, train->name[i]);
  }
  json_decref(j);
  return ok;
}

static int get_basis(const char *cache, const btf_db_t *train, const char *hold, int c, int d,
                     btf_factor_t *f, btf_error_t *err)
{
  char path[4096];
  pathf(path, sizeof path, "%s/basis-c%d-d%d-without-%s.exr", cache, c, d, hold);
  if (btf_path_exists(path) && !btf_factor_read(path, f, NULL)) {
    if (f->d == d && meta_materials_match(f->meta_json, train)) return 0;
    btf_factor_free(f);
  }
  btf_train_opts_t to;
  btf_train_opts_product(&to);
  to.wlra.rank = c;
  to.dims = d;
  int rc = btf_train_db(train, &to, f, NULL, err);
  if (!rc) rc = btf_factor_write(path, f, err);
  return rc;
}

static int get_logbasis(const char *cache, const btf_db_t *train, const char *hold, int d,
                        btf_logbasis_t *lb, btf_error_t *err)
{
  char path[4096];
  pathf(path, sizeof path, "%s/logbasis-d%d-without-%s.exr", cache, d, hold);
  btf_factor_t f;
  if (btf_path_exists(path) && !btf_factor_read(path, &f, NULL)) {
    int rc = f.d == d ? btf_logbasis_from_factor(&f, lb, NULL) : 0;
    btf_factor_free(&f);
    if (rc == 1) return 0;
  }
  int rc = btf_train_logbasis_db(train, d, lb, err);
  if (!rc) rc = btf_logbasis_to_factor(lb, train->path[0], &f, err);
  if (!rc) {
    /* the train list goes into meta too, so a stale cache is detected */
    rc = btf_factor_write(path, &f, err);
    btf_factor_free(&f);
  }
  return rc;
}

/* The exposure planner's prediction, as btfd's defaults build it: sim's
 * brightness table of every code the eval runs, over the training BTFs
 * (tables[i] for codes[i]); *vmax the brightest finite training entry. */
static int training_tables(const btf_db_t *train, const btf_rig_t *rig,
                           const btf_code_t *const *codes, int n_codes, double low_frac,
                           btf_expo_table_t *tables, double *vmax, btf_error_t *err)
{
  *vmax = 0;
  int rc = 0;
  for (int i = 0; i < n_codes && !rc; i++)
    rc = btf_expo_table_init(&tables[i], codes[i]->name, rig->n_rot, codes[i]->n_pat, train->n,
                             err);
  for (int m = 0; m < train->n && !rc; m++) {
    btf_data_t b;
    rc = btf_store_load(train->path[m], &b, err);
    if (rc) break;
    if (!btf_rig_equal(&b.rig, rig))
      rc = btf_error_set(err, BTF_EMISMATCH, "%s: not the eval's rig", train->name[m]);
    for (size_t k = 0; !rc && k < (size_t)b.n_lv * b.n_tx; k++)
      if (isfinite(b.m[k]) && b.m[k] > *vmax) *vmax = b.m[k];
    for (int i = 0; i < n_codes && !rc; i++)
      rc = btf_expo_table_fold(&tables[i], rig, codes[i]->P, &b, low_frac, err);
    btf_data_free(&b);
  }
  return rc;
}

/* ---- renderings ----------------------------------------------------------- */
static int render_pairs(const char *out, const btf_rig_t *rig, const float *truth,
                        const float *p4, const float *p4l, const float *p2, const char *hold,
                        int n_s, btf_error_t *err)
{
  int n_tx = btf_rig_n_tx(rig), w = rig->width, h = rig->height;
  int pairs[3][3] = {{0, rig->n_cam / 2, 0},
                     {rig->n_rot / 3, rig->n_cam - 1, rig->n_led / 2},
                     {(2 * rig->n_rot) / 3, 0, rig->n_led - 1}};
  uint8_t *img[4];
  for (int k = 0; k < 4; k++) img[k] = malloc((size_t)w * h * 3);
  int rc = 0;
  int scale = 256 / (w > h ? w : h);
  if (scale < 1) scale = 1;
  for (int q = 0; q < 3 && !rc; q++) {
    int lv = btf_rig_lv(rig, pairs[q][0], pairs[q][1], pairs[q][2]);
    const float *src[4] = {truth + (size_t)lv * n_tx, p4 + (size_t)lv * n_tx,
                           p4l + (size_t)lv * n_tx, p2 + (size_t)lv * n_tx};
    double med = btf_median_f(src[0], n_tx);
    double expo = med > 0 ? 1.0 / (4 * med) : 1.0;
    for (int k = 0; k < 4; k++) btf_tonemap_srgb8(src[k], (size_t)w * h, expo, img[k]);
    char path[4096], cap[256], l4[64], l4l[64];
    pathf(path, sizeof path, "%s/render-%d.png", out, q + 1);
    snprintf(cap, sizeof cap, "%s, rotation %d, camera %d, LED %d", hold, pairs[q][0],
             pairs[q][1], pairs[q][2]);
    snprintf(l4, sizeof l4, "paradigm 4 (n_s %d)", n_s);
    snprintf(l4l, sizeof l4l, "4L, same frames");
    const char *labels[4] = {"truth", l4, l4l, "paradigm 2"};
    rc = btf_plot_image_strip(path, 4, (const uint8_t *const *)img, w, h, scale, labels, cap, err);
  }
  for (int k = 0; k < 4; k++) free(img[k]);
  return rc;
}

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
    row_t *m = rows_add(mean), *w = rows_add(worst);
    *m = *a;
    *w = *a;
    m->fold = w->fold = -1;
    snprintf(m->holdout, sizeof m->holdout, "all");
    snprintf(w->holdout, sizeof w->holdout, "all");
    double cnt = 0;
#define FIELDS(X) X(exposure_sum_s) X(rig_time_s) X(compute_s) X(kappa) X(est_err) \
  X(m.mean_rel) X(m.log_rmse) X(m.rel_rmse) X(m.median_rel) X(lambda) X(gamma) \
  X(proxy_err) X(proxy_log) X(planned_s)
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
  fprintf(f, "%s,%d,%s,%d,\"%s\",%s,%d,%d,%d,%d,%ld,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%d\n",
          stat, r->fold, r->holdout, r->paradigm, pname[r->paradigm], r->code, r->K, r->n_s,
          r->steps, r->frames, r->retakes, r->exposure_sum_s, r->rig_time_s, r->compute_s, r->kappa,
          r->m.mean_rel, r->m.log_rmse, r->m.rel_rmse, r->m.median_rel, r->m.psnr_tm, r->est_err,
          r->pick);
}

static int write_csv(const char *path, const rows_t *R, const rows_t *mean, const rows_t *worst,
                     btf_error_t *err)
{
  char tmp[4200];
  pathf(tmp, sizeof tmp, "%s.tmp", path);
  FILE *f = fopen(tmp, "w");
  if (!f) return btf_error_set(err, -errno, "%s: %s", tmp, strerror(errno));
  fprintf(f, "stat,fold,holdout,paradigm,method,code,K,n_s,steps,frames,retakes,exposure_sum_s,"
             "rig_time_s,compute_s,kappa,mean_rel,log_rmse,rel_rmse,median_rel,psnr_tm,"
             "est_err,planner_pick\n");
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

/* The row of paradigm p at n_s sampled at every rotation (its code names no
 * turntable budget), or NULL. */
static const row_t *find_every_rot(const rows_t *R, int p, int n_s)
{
  for (int i = 0; i < R->n; i++)
    if (R->r[i].paradigm == p && R->r[i].n_s == n_s && !strchr(R->r[i].code, ' '))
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
 * or 4L on every rotation, whose code names no turntable budget). */
static int is_candidate(const row_t *r, int l4)
{
  return l4 ? r->paradigm == P_LOGMUX_K || (r->paradigm == P_LOGMUX && !strchr(r->code, ' '))
            : r->paradigm == P_KSWEEP || r->paradigm == P_PAPER;
}

/* Index of fold's latest K-sweep or paradigm 4 row of code at n_s, -1 if
 * none: the held-out result of the planner's candidate of that name. */
static int candidate_row(const rows_t *R, int fold, int n_s, const char *code)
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
static const char *g_cls = "leather";

static int write_md(const char *path, const char *preset, int n_folds, int n_planned,
                    const char *holds, const rows_t *R,
                    const rows_t *mean, const rows_t *worst, const int *ns, double total_s,
                    int noise_free, btf_error_t *err)
{
  char tmp[4200];
  pathf(tmp, sizeof tmp, "%s.tmp", path);
  FILE *f = fopen(tmp, "w");
  if (!f) return btf_error_set(err, -errno, "%s: %s", tmp, strerror(errno));
  if (strcmp(g_cls, "leather"))
    fprintf(f, "# btf eval --preset %s --class %s\n\n", preset, g_cls);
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
          g_cls, n_folds, holds, noise_free ? "noise-free" : "with photon, dark and read noise", ns[0],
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
            m->paradigm == P_PLAN ? "planner pick" : pname[m->paradigm], m->code, m->K, m->n_s,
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
      if (a->paradigm != P_LOGMUX || a->n_s != ns[N_NS - 1] || !strchr(a->code, ' ')) continue;
      double ta = a->rig_time_s / p2->rig_time_s;
      double ea = a->m.mean_rel / p2->m.mean_rel, la = a->m.log_rmse / p2->m.log_rmse;
      fprintf(f, "  - Turntable budget, paradigm 4L on %s at n_s = %d: rig time 1/%.1f of "
                 "paradigm 2's (**%s**), mean relative %.2fx, log-RMSE %.2fx (**%s**, **%s**).\n",
              strchr(a->code, ' ') + 1, a->n_s, 1 / ta, ta <= 1.0 / 30 ? "met" : "not met", ea,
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
      if (a->paradigm != P_LOGMUX_K && !(a->paradigm == P_LOGMUX && !strchr(a->code, ' ')))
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
                 "(4L planner, candidates the K sweep and the S-matrix on every rotation):\n\n");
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
  fprintf(f, "\nPlots: error-vs-time.svg / .png, and the 4L K sweep in error-vs-time-4l.svg / "
             ".png. Renderings (truth | paradigm 4 | 4L | paradigm 2): "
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
static int in_plot(int l4, int p)
{
  if (p == P_PROJ) return 0;
  if (p == P_DENSE || p == P_FULLMUX || p == P_LOGSPARSE) return 1;
  int is4l = p == P_LOGMUX || p == P_LOGMUX_K || p == P_LOGMUX_PLAN || p == P_LOGMUX_FULL;
  return l4 ? is4l : !is4l || p == P_LOGMUX;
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
    if (r->paradigm == P_PLAN || r->paradigm == P_LOGMUX_PLAN || !in_plot(l4, r->paradigm))
      continue;
    char key[80];
    if (r->paradigm == P_KSWEEP)
      snprintf(key, sizeof key, "K = %d (%.60s)", r->K, r->code);
    else if (r->paradigm == P_LOGMUX_K)
      snprintf(key, sizeof key, "4L, K = %d%s", r->K, strncmp(r->code, "arc", 3) ? "" : " arc");
    else if (r->paradigm == P_TURN)
      snprintf(key, sizeof key, "4 on %.70s", strchr(r->code, ' ') ? strchr(r->code, ' ') + 1 : r->code);
    else if (r->paradigm == P_LOGMUX)
      snprintf(key, sizeof key, "4L%s%.70s", strchr(r->code, ' ') ? " on " : "",
               strchr(r->code, ' ') ? strchr(r->code, ' ') + 1 : "");
    else
      snprintf(key, sizeof key, "%s", pname[r->paradigm]);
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
                      : r->paradigm == P_ONLINE ? BTF_MARK_DIAMOND
                      : r->paradigm == P_LOGSPARSE ? BTF_MARK_TRIANGLE : BTF_MARK_CROSS;
      se[ns].line = r->paradigm != P_ONLINE;
      ns++;
    }
    if (se[k].n < 16) {
      xs[k][se[k].n] = r->rig_time_s;
      y0[k][se[k].n] = r->m.mean_rel;
      y1[k][se[k].n] = r->m.log_rmse;
      se[k].n++;
    }
  }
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
    marks[nm++] = (btf_plot_mark_t){0, r->rig_time_s, r->m.mean_rel, mlab[(nm - 1) / 2]};
    marks[nm++] = (btf_plot_mark_t){1, r->rig_time_s, r->m.log_rmse, mlab[(nm - 2) / 2]};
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
  };
  char svg[4096], png[4096];
  pathf(svg, sizeof svg, "%s/error-vs-time%s.svg", out, l4 ? "-4l" : "");
  pathf(png, sizeof png, "%s/error-vs-time%s.png", out, l4 ? "-4l" : "");
  return btf_plot_write(&p, svg, png, err);
}

/* eval.csv, the plot and eval.md from the rows so far; called after every
 * fold, so a long run that stops keeps the folds it finished (eval.md then
 * says how many). */
static int write_outputs(const char *out, const char *preset, int done, int folds,
                         const char *holds, const rows_t *R, const int *ns, double wall_s,
                         int noise_free, btf_error_t *err)
{
  char path[4200];
  rows_t M = {0}, Wr = {0};
  aggregate(R, &M, &Wr);
  pathf(path, sizeof path, "%s/eval.csv", out);
  int rc = write_csv(path, R, &M, &Wr, err);
  if (!rc) rc = write_plot(out, 0, &M, err);
  if (!rc) rc = write_plot(out, 1, &M, err);
  pathf(path, sizeof path, "%s/eval.md", out);
  if (!rc)
    rc = write_md(path, preset, done, folds, holds, R, &M, &Wr, ns, wall_s, noise_free, err);
  free(M.r);
  free(Wr.r);
  return rc;
}

/* K values of the sweep: 1, 2, 3, 5 as they are, 20 and 50 scaled by
 * n_led / 198, each kept only below the S-matrix's row weight. */
static int k_list(int n_led, int k_smatrix, int *K)
{
  static const int base[] = {1, 2, 3, 5, 20, 50};
  int n = 0;
  for (int i = 0; i < 6; i++) {
    int k = base[i] >= 20 ? (int)lround(base[i] * n_led / 198.0) : base[i];
    if (k < 1 || k >= k_smatrix || k > n_led) continue;
    int dup = 0;
    for (int j = 0; j < n; j++) dup |= K[j] == k;
    if (!dup) K[n++] = k;
  }
  return n;
}

/* btfd's default schedule for the fold: the S-matrix at n_s = ceil(1.5 d /
 * n_cam), selected on the fold's basis (daemon/defaults.c's rule). */
static int default_schedule(ctx_t *c, const btf_code_t *smat, btf_schedule_t *out,
                            btf_error_t *err)
{
  const int n_def = (int)ceil(1.5 * c->d / c->rig->n_cam);
  btf_sample_t *ds = malloc(sizeof *ds * (size_t)n_def);
  double kd;
  int rc = ds ? select_samples(c, c->U, c->sigma, c->d, smat, n_def, ds, &kd, err)
              : btf_error_set(err, BTF_ENOMEM, "eval: out of memory");
  if (!rc) rc = btf_plank_schedule(&c->plan, smat, ds, n_def, out, err);
  free(ds);
  return rc;
}

/* --classes, one fold: the fold's default leather schedule (what a scan
 * starts on), a held-out sample of each class through it, fitted on each
 * class's log basis (leather's is the fold's; fabric's and metal's are
 * trained without their own held-out sample, chosen by the fold rule). */
static int classes_fold(ctx_t *c, const btf_code_t *smat, const char *cache, const char *db_dir,
                        int folds, int f, uint64_t seed, int noise_free, btf_ecl_t *ecl,
                        btf_error_t *err)
{
  btf_schedule_t dsch = {0};
  btf_logbasis_t lbk[BTF_ECL_NCLASS];
  btf_data_t held[BTF_ECL_NCLASS];
  memset(lbk, 0, sizeof lbk);
  memset(held, 0, sizeof held);
  int rc = default_schedule(c, smat, &dsch, err);
  const btf_logbasis_t *lb[BTF_ECL_NCLASS] = {&c->lb, &lbk[1], &lbk[2]};
  for (int k = 1; !rc && k < BTF_ECL_NCLASS; k++) {
    btf_db_t all = {0}, train = {0};
    rc = btf_db_list(db_dir, btf_ecl_class[k], NULL, &all, err);
    if (!rc && all.n < 3)
      rc = btf_error_set(err, BTF_ENOTFOUND, "%s holds %d %s samples: --classes needs 3",
                         db_dir, all.n, btf_ecl_class[k]);
    const char *hold = NULL;
    if (!rc) {
      const int fk = folds < all.n ? folds : all.n;
      hold = all.name[all.n - 1 - (int)((long)(f % fk) * all.n / fk)];
      const char *ex[2] = {hold, NULL};
      rc = btf_db_list(db_dir, btf_ecl_class[k], ex, &train, err);
    }
    if (!rc) rc = get_logbasis(cache, &train, hold, c->d, &lbk[k], err);
    for (int i = 0; !rc && i < all.n; i++)
      if (!strcmp(all.name[i], hold)) rc = btf_store_load(all.path[i], &held[k], err);
    btf_db_free(&train);
    btf_db_free(&all);
  }
  for (int k = 0; !rc && k < BTF_ECL_NCLASS; k++)
    rc = btf_eval_classes_sample(&c->plan, lb, &dsch, k ? &held[k] : &c->truth, k, f,
                                 seed ^ (0xc1a55ULL * (k + 1)), noise_free, ecl, err);
  for (int k = 1; k < BTF_ECL_NCLASS; k++) {
    btf_logbasis_free(&lbk[k]);
    btf_data_free(&held[k]);
  }
  btf_sched_free(&dsch);
  return rc;
}

static void usage(FILE *f)
{
  fprintf(f,
          "usage: btf eval --preset tiny|small [--db DIR] [--out DIR] [--folds N] "
          "[--noise-free] [--seed S] [--holdout NAME,...] [--unknown-only] [--class C]\n"
          "Leave-one-out over a class's database: dense, fully multiplexed, sparse log-basis,\n"
          "sparse multiplexed (the paper) and early-stopped acquisitions, a sweep of LEDs per\n"
          "pattern K and the planner's pick; error against simulated rig time.\n"
          "  --class C    the class: leather (default), fabric or metal; the unknown-sample\n"
          "               sets run beside leather only (cross-class is relative to it)\n"
          "  --db DIR     the class's database (default: OUT/db, synthesised when missing)\n"
          "  --out DIR    results (default eval-PRESET)\n"
          "  --folds N    held-out leathers, evenly spaced from the last (default: all for\n"
          "               tiny; 2 for small, since each fold trains a basis on 11 leathers,\n"
          "               ~5 min per fold on 2 vCPUs)\n"
          "  --noise-free capture without photon and read noise (still quantised)\n"
          "  --holdout A,B  hold out exactly these leathers (overrides --folds)\n"
          "  --seed S     database and noise seed (default 1)\n"
          "  --unknown-only  only btfd's default scan of the unknown samples, its estimate\n"
          "               and early stop (unknown.md; no eval.md, no paradigms)\n"
          "  --classes    only the class choice from the frames: a held-out leather, fabric\n"
          "               and metal per fold, fitted on each class's log basis (classes.md)\n");
}

int cmd_eval(int argc, char **argv)
{
  const char *preset = NULL, *db_dir = NULL, *out = NULL;
  int folds = 0, noise_free = 0, unknown_only = 0, classes = 0;
  uint64_t seed = 1;
  static const struct option opts[] = {
    {"preset", required_argument, 0, 'p'}, {"db", required_argument, 0, 'D'},
    {"out", required_argument, 0, 'o'},    {"folds", required_argument, 0, 'f'},
    {"noise-free", no_argument, 0, 'n'},   {"seed", required_argument, 0, 's'},
    {"holdout", required_argument, 0, 'H'},
    {"unknown-only", no_argument, 0, 'U'}, {"class", required_argument, 0, 'C'},
    {"classes", no_argument, 0, 'K'},
    {"help", no_argument, 0, 'h'},         {0, 0, 0, 0}};
  int ch;
  optind = 1;
  const char *holdout = NULL;
  const char *cls = "leather";
  while ((ch = getopt_long(argc, argv, "p:D:o:f:ns:H:UC:Kh", opts, NULL)) != -1) {
    switch (ch) {
    case 'p': preset = optarg; break;
    case 'D': db_dir = optarg; break;
    case 'o': out = optarg; break;
    case 'f': if (btf_opt_int("--folds", optarg, 1, 1000, &folds)) return 2; break;
    case 'n': noise_free = 1; break;
    case 'H': holdout = optarg; break;
    case 'U': unknown_only = 1; break;
    case 'C': cls = optarg; break;
    case 'K': classes = 1; break;
    case 's': if (btf_opt_u64("--seed", optarg, &seed)) return 2; break;
    case 'h': usage(stdout); return 0;
    default: usage(stderr); return 2;
    }
  }
  if (out && strlen(out) > 2048) {
    fprintf(stderr, "btf eval: --out path longer than 2048 characters\n");
    return 2;
  }
  if (!preset || (strcmp(preset, "tiny") && strcmp(preset, "small"))) {
    fprintf(stderr, "btf eval: --preset tiny|small is required\n");
    return 2;
  }
  if (btf_sim_class_default_count(cls) <= 0) {
    fprintf(stderr, "btf eval: --class %s: expected leather, fabric or metal\n", cls);
    return 2;
  }
  const int leather = !strcmp(cls, "leather");
  if ((unknown_only || classes) && !leather) {
    fprintf(stderr, "btf eval: --unknown-only and --classes run beside leather only\n");
    return 2;
  }
  if (unknown_only && classes) {
    fprintf(stderr, "btf eval: --unknown-only or --classes, not both\n");
    return 2;
  }
  g_cls = cls;
  char outbuf[4096], cache[4096], dbbuf[4096], sdir[4096], path[4096];
  if (!out) {
    pathf(outbuf, sizeof outbuf, "eval-%s", preset);
    out = outbuf;
  }
  btf_error_t err = {0};
  double t_start = btf_now_s();
  pathf(cache, sizeof cache, "%s/cache", out);
  pathf(sdir, sizeof sdir, "%s/schedules", out);
  if (btf_mkdir_p(cache, &err) || btf_mkdir_p(sdir, &err)) {
    fprintf(stderr, "btf eval: %s\n", err.msg);
    return 1;
  }
  btf_rig_t rig = {0};
  char where[4096];
  if (btf_config_rig_load(preset, &rig, where, sizeof where, &err)) {
    fprintf(stderr, "btf eval: %s\n", err.msg);
    return 1;
  }
  btf_cam_model_t cam;
  btf_timing_t tim;
  if (btf_config_rig_phys_load(preset, &cam, &tim, where, sizeof where, &err)) {
    fprintf(stderr, "btf eval: %s\n", err.msg);
    btf_rig_free(&rig);
    return 1;
  }
  int rc = 0;
  btf_db_t all = {0};
  if (!db_dir) {
    pathf(dbbuf, sizeof dbbuf, "%s/db", out);
    db_dir = dbbuf;
    /* the class's database, and with --classes the other classes' beside it */
    for (int k = 0; k < (classes ? BTF_ECL_NCLASS : 1); k++) {
      const char *kc = k ? btf_ecl_class[k] : cls;
      const int want = btf_sim_class_default_count(kc);
      btf_db_t have = {0};
      const int enough = !btf_db_list(db_dir, kc, NULL, &have, NULL) && have.n >= want;
      btf_db_free(&have);
      if (enough) continue;
      fprintf(stderr, "btf eval: synthesising %d %s samples (%s) into %s\n", want, kc, preset,
              db_dir);
      if (btf_sim_synth_db(db_dir, &rig, kc, want, seed, BTF_PIXEL_FLOAT, &err)) {
        fprintf(stderr, "btf eval: %s\n", err.msg);
        btf_rig_free(&rig);
        return 1;
      }
    }
  }
  if (btf_db_list(db_dir, cls, NULL, &all, &err)) {
    fprintf(stderr, "btf eval: %s\n", err.msg);
    btf_rig_free(&rig);
    return 1;
  }
  if (all.n < 3) {
    fprintf(stderr, "btf eval: %s holds %d %s samples; leave-one-out needs at least 3\n",
            db_dir, all.n, cls);
    btf_db_free(&all);
    btf_rig_free(&rig);
    return 1;
  }
  if (!folds) folds = strcmp(preset, "tiny") ? 2 : all.n;
  if (folds > all.n) folds = all.n;
  /* held-out entries: --holdout names them, else folds evenly spaced from the last */
  int hold_idx[1000];
  if (holdout) {
    folds = 0;
    char list[4096];
    snprintf(list, sizeof list, "%s", holdout);
    for (char *sv, *t = strtok_r(list, ",", &sv); t; t = strtok_r(NULL, ",", &sv)) {
      int h;
      for (h = 0; h < all.n && strcmp(all.name[h], t); h++);
      if (h == all.n || folds == 1000) {
        fprintf(stderr, "btf eval: --holdout: no %s sample '%s' in %s\n", cls, t, db_dir);
        btf_db_free(&all);
        btf_rig_free(&rig);
        return 2;
      }
      hold_idx[folds++] = h;
    }
  } else {
    for (int f = 0; f < folds; f++) hold_idx[f] = all.n - 1 - (int)((long)f * all.n / folds);
  }
  int ns[N_NS];
  for (int q = 0; q < N_NS; q++) ns[q] = (int)lround(ns_ratio[q] * rig.dims_d / rig.n_cam);
  btf_code_t smat, ident;
  btf_code_smatrix(rig.n_led, &smat, NULL);
  btf_code_identity(rig.n_led, &ident, NULL);
  int Ks[MAX_K], nK = k_list(rig.n_led, smat.k_max, Ks), nKc = nK;
  btf_code_t kcode[MAX_K];
  for (int i = 0; i < nKc; i++)
    if ((rc = btf_code_klimited(rig.n_led, Ks[i], 7, &kcode[i], &err))) {
      fprintf(stderr, "btf eval: %s\n", err.msg);
      return 1;
    }
  /* the arcs after the circulant codes (patterns.h says why) */
  static const int arc_k[] = {2, 5, 10};
  for (int i = 0; i < 3 && nK < MAX_K; i++) {
    if (arc_k[i] >= smat.k_max || arc_k[i] > rig.n_led) continue;
    Ks[nK] = arc_k[i];
    if ((rc = btf_code_arc(&rig, arc_k[i], &kcode[nK++], &err))) {
      fprintf(stderr, "btf eval: %s\n", err.msg);
      return 1;
    }
  }
  fprintf(stderr, "btf eval: %s rig (%s), %d %s samples in %s, %d fold(s), n_s = %d %d %d, "
                  "K sweep of %d codes (%d circulant, %d arcs) + %s\n",
          preset, where, all.n, cls, db_dir, folds, ns[0], ns[1], ns[2], nK, nKc, nK - nKc,
          smat.name);

  rows_t R = {0};
  btf_unk_t unk = {0};
  btf_ecl_t ecl = {0};
  ctx_t c = {0};
  c.rig = &rig;
  c.seed = seed;
  c.noise_free = noise_free;
  c.n_lv = btf_rig_n_lv(&rig);
  c.n_tx = btf_rig_n_tx(&rig);
  size_t nn = (size_t)c.n_lv * c.n_tx;
  /* the codes the eval plans exposures for, each with its brightness table */
  const btf_code_t *tcodes[MAX_K + 2];
  int n_tcodes = 0;
  tcodes[n_tcodes++] = &ident;
  tcodes[n_tcodes++] = &smat;
  for (int i = 0; i < nK; i++) tcodes[n_tcodes++] = &kcode[i];
  btf_expo_table_t tables[MAX_K + 2];
  memset(tables, 0, sizeof tables);
  c.xh = btf_alloc(sizeof(float) * nn);
  float *keep4 = btf_alloc(sizeof(float) * nn), *keep2 = btf_alloc(sizeof(float) * nn);
  float *keep4l = btf_alloc(sizeof(float) * nn);
  /* work units for the ETA: training dominates */
  double per_fold = unknown_only || classes ? 40 + 2 + 20
                                 : 40 + 2 + 2 + 2 + N_NS * (5 + 2 * nK + 1) + (leather ? 20 : 0);
  btf_progress_begin(&c.prog, "eval", folds * per_fold);
  char holds[1024] = "";
  for (int f = 0; f < folds && !rc; f++) {
    int h = hold_idx[f];
    const char *hold = all.name[h];
    snprintf(holds + strlen(holds), sizeof holds - strlen(holds), "%s%s", f ? ", " : "", hold);
    const char *ex[2] = {hold, NULL};
    btf_db_t train;
    if ((rc = btf_db_list(db_dir, cls, ex, &train, &err))) break;
    btf_factor_t basis;
    rc = get_basis(cache, &train, hold, rig.rank_c, rig.dims_d, &basis, &err);
    step_done(&c, 40);
    if (!rc) rc = get_logbasis(cache, &train, hold, basis.d, &c.lb, &err);
    for (int i = 0; i < n_tcodes; i++) btf_expo_table_free(&tables[i]);
    if (!rc)
      rc = training_tables(&train, &rig, tcodes, n_tcodes, btf_expo_opts_default().low_frac,
                           tables, &c.train_max, &err);
    c.prior_n = (double)train.n * c.n_tx;
    btf_data_t proxy = {0};
    if (!rc) rc = btf_store_load(train.path[0], &proxy, &err);
    if (!rc) rc = btf_store_load(all.path[h], &c.truth, &err);
    if (rc) {
      btf_db_free(&train);
      break;
    }
    if (!btf_rig_equal(&c.truth.rig, &rig)) {
      rc = btf_error_set(&err, BTF_EMISMATCH, "%s: not the %s rig", hold, preset);
      break;
    }
    step_done(&c, 2);
    c.U = basis.U;
    c.sigma = basis.sigma;
    c.d = basis.d;
    c.V = btf_alloc(sizeof(float) * (size_t)c.d * c.n_tx);
    btf_plan_init(&c.plan, &rig, c.U, c.d);
    c.plan.cam = cam;
    c.plan.timing = tim;
    c.proxy = &proxy;
    c.plan.tables = tables;
    c.plan.n_tables = n_tcodes;
    /* can the frames choose the class? (--classes only; eval-classes.h) */
    if (classes) {
      rc = classes_fold(&c, &smat, cache, db_dir, folds, f, seed, noise_free, &ecl, &err);
      step_done(&c, 20);
    }
    /* the paradigms (skipped with --unknown-only and --classes) */
    if (!unknown_only && !classes) {
      row_t *r = rows_add(&R);
      r->paradigm = P_DENSE;
      r->fold = f;
      snprintf(r->holdout, sizeof r->holdout, "%s", hold);
      pathf(path, sizeof path, "%s/fold%d-p1.json", sdir, f);
      rc = run_dense(&c, r, path, &err);
      step_done(&c, 1);
      double demux = NAN;
      if (!rc) {
        r = rows_add(&R);
        r->paradigm = P_FULLMUX;
        r->fold = f;
        snprintf(r->holdout, sizeof r->holdout, "%s", hold);
        pathf(path, sizeof path, "%s/fold%d-p2.json", sdir, f);
        btf_schedule_t sch2;
        float *Y2 = NULL;
        uint8_t *M2 = NULL;
        rc = run_fullmux(&c, r, &demux, path, &sch2, &Y2, &M2, &err);
        if (!rc && f == 0) memcpy(keep2, c.xh, sizeof(float) * nn);
        BTF_INFO("eval", "%s: paradigm 2 demultiplexed (before projection) mean relative %.4f",
                 hold, demux);
        step_done(&c, 1);
        /* 2L: every frame of paradigm 2 fitted in the log basis, the most a
         * multiplexed capture gives it (the floor under 4L's error). As the
         * 4L K sweep but at lambda LOGMUX_LAMBDA_FULL: gamma picked on the proxy (a
         * row in a bright sum is measured but not pinned down, so the shrink
         * still matters; at `tiny` the MAP had 16x the projection's mean
         * relative error). Each fit has every sample's rows: minutes. */
        if (!rc) {
          double l2 = LOGMUX_LAMBDA_FULL, g2 = -1;
          rc = run_logmux(&c, &R, R.n - 1, &sch2, Y2, M2, &l2, &g2, 0, &err);
          if (!rc) R.r[R.n - 1].paradigm = P_LOGMUX_FULL;
          btf_sched_free(&sch2);
          free(Y2);
          free(M2);
          step_done(&c, 2);
        }
      }
      /* the best each basis allows: the held-out BTF projected in the basis's
       * own metric (weighted for rel-L2, log space for the log basis) */
      for (int b = 0; b < 2 && !rc; b++) {
        r = rows_add(&R);
        r->paradigm = P_PROJ;
        r->fold = f;
        snprintf(r->holdout, sizeof r->holdout, "%s", hold);
        snprintf(r->code, sizeof r->code, "%s", b ? "log basis" : "rel-L2 basis");
        double t0 = btf_now_s();
        if (b == 0) {
          rc = btf_project_metrics(&basis, &c.truth, NULL, NULL, &r->m, NULL, NULL, &err);
        } else {
          rc = btf_logbasis_project(&c.lb, c.truth.m, c.n_tx, c.xh, &err);
          if (!rc) rc = score(&c, r);
        }
        r->compute_s = btf_now_s() - t0;
        r->kappa = 1;
      }
      btf_sample_t *cs[MAX_K + 1][N_NS] = {{0}};
      for (int q = 0; q < N_NS && !rc; q++) {
        r = rows_add(&R);
        r->paradigm = P_LOGSPARSE;
        r->fold = f;
        snprintf(r->holdout, sizeof r->holdout, "%s", hold);
        rc = run_logsparse(&c, &ident, ns[q], r, &err);
        step_done(&c, 1);
        if (rc) break;
        r = rows_add(&R);
        r->paradigm = P_PAPER;
        r->fold = f;
        snprintf(r->holdout, sizeof r->holdout, "%s", hold);
        btf_schedule_t sch;
        float *Y;
        uint8_t *mk;
        cs[nK][q] = malloc(sizeof(btf_sample_t) * ns[q]);
        pathf(path, sizeof path, "%s/fold%d-p4-ns%d.json", sdir, f, ns[q]);
        rc = run_sparse(&c, &smat, ns[q], cs[nK][q], r, path, &sch, &Y, &mk, &err);
        if (!rc && f == 0 && q == N_NS - 1) memcpy(keep4, c.xh, sizeof(float) * nn);
        step_done(&c, 1);
        if (rc) break;
        int p4i = R.n - 1;
        double lam4 = -1, gam4 = 0;
        rc = run_logmux(&c, &R, p4i, &sch, Y, mk, &lam4, &gam4, 0, &err);
        if (!rc && f == 0 && q == N_NS - 1) memcpy(keep4l, c.xh, sizeof(float) * nn);
        step_done(&c, 1);
        if (rc) break;
        r = rows_add(&R);
        r->paradigm = P_ONLINE;
        r->fold = f;
        snprintf(r->holdout, sizeof r->holdout, "%s", hold);
        r->kappa = R.r[p4i].kappa; /* paradigm 4's selection */
        rc = run_online(&c, &sch, Y, mk, r, &err);
        /* key for aggregation: the schedule it stopped in */
        pathf(r->code, sizeof r->code, "%s n_s %d", smat.name, ns[q]);
        r->K = ns[q];
        btf_sched_free(&sch);
        free(Y);
        free(mk);
        step_done(&c, 1);
        /* the turntable budget: every other rotation, the first half turn, the
         * first three quarters (the arc whose travel brings the fixed overhead
         * under what a 1/30 rig-time ratio allows at `small`, docs/rig-model.md) */
        for (int v = 0; v < 3 && !rc && rig.n_rot >= 2; v++) {
          unsigned char *ok = calloc((size_t)rig.n_rot, 1);
          btf_sample_t *ts = malloc(sizeof(btf_sample_t) * ns[q]);
          if (!ok || !ts) {
            rc = btf_error_set(&err, BTF_ENOMEM, "eval: out of memory");
          } else {
            int n_ok = 0;
            for (int k = 0; k < rig.n_rot; k++)
              n_ok += ok[k] = v == 0 ? k % 2 == 0 : v == 1 ? 2 * k < rig.n_rot : 4 * k < 3 * rig.n_rot;
            if (n_ok * smat.n_pat >= ns[q]) {
              r = rows_add(&R);
              r->paradigm = P_TURN;
              r->fold = f;
              snprintf(r->holdout, sizeof r->holdout, "%s", hold);
              c.rot_allowed = ok;
              btf_schedule_t tsch;
              float *tY = NULL;
              uint8_t *tmk = NULL;
              rc = run_sparse(&c, &smat, ns[q], ts, r, NULL, &tsch, &tY, &tmk, &err);
              c.rot_allowed = NULL;
              if (v == 0)
                snprintf(r->code, sizeof r->code, "%.24s every 2nd rotation (%d)", smat.name, n_ok);
              else if (v == 1)
                snprintf(r->code, sizeof r->code, "%.24s half turn (%d rotations)", smat.name, n_ok);
              else
                snprintf(r->code, sizeof r->code, "%.24s 3/4 turn (%d rotations)", smat.name, n_ok);
              if (!rc) {
                rc = run_logmux(&c, &R, R.n - 1, &tsch, tY, tmk, &lam4, &gam4, 0, &err);
                btf_sched_free(&tsch);
                free(tY);
                free(tmk);
              }
            }
          }
          free(ok);
          free(ts);
        }
        step_done(&c, 1);
        int l4k0 = R.n; /* the 4L K-sweep rows of this n_s start after the first sweep row */
        for (int i = 0; i < nK && !rc; i++) {
          r = rows_add(&R);
          r->paradigm = P_KSWEEP;
          r->fold = f;
          snprintf(r->holdout, sizeof r->holdout, "%s", hold);
          cs[i][q] = malloc(sizeof(btf_sample_t) * ns[q]);
          btf_schedule_t ksch;
          float *kY = NULL;
          uint8_t *kmk = NULL;
          rc = run_sparse(&c, &kcode[i], ns[q], cs[i][q], r, NULL, &ksch, &kY, &kmk, &err);
          step_done(&c, 1);
          if (rc) break;
          double kl = -1, kg = -1;
          rc = run_logmux(&c, &R, R.n - 1, &ksch, kY, kmk, &kl, &kg, 1, &err);
          if (!rc) R.r[R.n - 1].paradigm = P_LOGMUX_K;
          btf_sched_free(&ksch);
          free(kY);
          free(kmk);
          step_done(&c, 1);
        }
        if (rc) break;
        /* the 4L planner: the K rule (btf_plank_pick) on the proxy log-RMSE
         * of the 4L fits of this n_s (the K sweep's and the S-matrix's, every
         * rotation; plan-k.h says why log-RMSE), time the schedule's
         * prediction */
        {
          const row_t *cand4[MAX_K + 2];
          int nc4 = 0;
          for (int i = l4k0; i < R.n; i++)
            if (R.r[i].paradigm == P_LOGMUX_K && nc4 < MAX_K + 1) cand4[nc4++] = &R.r[i];
          const row_t *s4 = NULL;
          for (int i = R.n - 1; i >= 0; i--) /* this fold's */
            if (R.r[i].paradigm == P_LOGMUX && R.r[i].fold == f && R.r[i].n_s == ns[q] &&
                !strchr(R.r[i].code, ' ')) {
              s4 = &R.r[i];
              break;
            }
          if (s4) cand4[nc4++] = s4;
          double pe[MAX_K + 2], pt[MAX_K + 2];
          for (int i = 0; i < nc4; i++) pe[i] = cand4[i]->proxy_log, pt[i] = cand4[i]->planned_s;
          int pk = btf_plank_pick(pe, pt, nc4, 0);
          if (pk >= 0) {
            row_t copy = *cand4[pk];
            r = rows_add(&R);
            *r = copy;
            r->paradigm = P_LOGMUX_PLAN;
            r->pick = pk;
            BTF_INFO("eval", "%s n_s %d: the 4L planner picks %s (proxy log-RMSE %.4f, mean "
                     "relative %.4f)", hold, ns[q], r->code, r->proxy_log, r->proxy_err);
          }
        }
        /* planner */
        btf_plank_cand_t cand[MAX_K + 1];
        for (int i = 0; i <= nK; i++)
          cand[i] = (btf_plank_cand_t){i < nK ? &kcode[i] : &smat, cs[i][q], ns[q]};
        int pick = -1;
        double t0 = btf_now_s(), pe_k[MAX_K + 1];
        rc = btf_plank_choose(&c.plan, c.U, c.sigma, c.d, &proxy, cand, nK + 1, 0, seed ^ 0x5eed,
                              pe_k, NULL, &pick, &err);
        double t_plan = btf_now_s() - t0;
        step_done(&c, 1);
        if (rc) break;
        /* each candidate's held-out result is its sweep (or paradigm 4) row:
         * the prediction goes beside it, for the report's proxy_agreement,
         * and the pick's is copied as the planner's row */
        int held[MAX_K + 1];
        for (int i = 0; i <= nK; i++) {
          held[i] = candidate_row(&R, f, ns[q], cand[i].code->name);
          if (held[i] >= 0) R.r[held[i]].proxy_log = pe_k[i];
        }
        const btf_code_t *pc = cand[pick].code;
        if (held[pick] >= 0) {
          row_t copy = R.r[held[pick]];
          r = rows_add(&R);
          *r = copy;
          r->paradigm = P_PLAN;
          r->pick = pick;
          r->compute_s = t_plan;
        }
        BTF_INFO("eval", "%s n_s %d: planner picks %s (%.1f s)", hold, ns[q], pc->name, t_plan);
      }
      for (int i = 0; i <= nK; i++)
        for (int q = 0; q < N_NS; q++) free(cs[i][q]);
      if (!rc && f == 0) {
        rc = render_pairs(out, &rig, c.truth.m, keep4, keep4l, keep2, hold, ns[N_NS - 1], &err);
      }
    }
    /* btfd's default scan of samples the database does not hold, beside
     * this fold's held-out leather (tools/eval-unknown.h) */
    if (!rc && leather && !classes) {
      const int n_def = (int)ceil(1.5 * c.d / rig.n_cam);
      btf_schedule_t dsch = {0};
      double kd;
      rc = default_schedule(&c, &smat, &dsch, &err);
      if (!rc)
        rc = btf_eval_unknown_fold(&c.plan, &c.lb, c.U, c.sigma, c.d, &dsch, &c.truth, &proxy,
                                   f, seed, noise_free, &unk, &err);
      /* early stop has room only on a schedule longer than the default
       * (whose d rows come at 2/3 of it): one 3x as long */
      btf_sample_t *ls = rc ? NULL : malloc(sizeof *ls * (size_t)(3 * n_def));
      btf_schedule_t lsch = {0};
      if (!rc && !ls) rc = btf_error_set(&err, BTF_ENOMEM, "eval: out of memory");
      if (!rc) rc = select_samples(&c, c.U, c.sigma, c.d, &smat, 3 * n_def, ls, &kd, &err);
      if (!rc) rc = btf_plank_schedule(&c.plan, &smat, ls, 3 * n_def, &lsch, &err);
      if (!rc)
        rc = btf_eval_unknown_stop(&c.plan, &c.lb, c.U, c.sigma, c.d, &lsch, 1, 1, &c.truth,
                                   &proxy, f, seed, noise_free, &unk, &err);
      /* the same samples in two turntable passes: every prefix past the
       * first pass has seen every rotation (patterns.h passes) */
      btf_schedule_t psch = {0};
      if (!rc) rc = btf_plank_schedule_passes(&c.plan, &smat, ls, 3 * n_def, 2, &psch, &err);
      if (!rc)
        rc = btf_eval_unknown_stop(&c.plan, &c.lb, c.U, c.sigma, c.d, &psch, 2, 0, &c.truth,
                                   &proxy, f, seed, noise_free, &unk, &err);
      btf_sched_free(&psch);
      if (!rc) rc = btf_eval_unknown_write(out, &unk, &err);
      step_done(&c, 20);
      btf_sched_free(&lsch);
      free(ls);
      btf_sched_free(&dsch);
    }
    if (!rc && f + 1 < folds && !unknown_only && !classes)
      rc = write_outputs(out, preset, f + 1, folds, holds, &R, ns, btf_now_s() - t_start,
                         noise_free, &err);
    btf_free(c.V);
    c.V = NULL;
    btf_plan_free(&c.plan);
    btf_logbasis_free(&c.lb);
    btf_factor_free(&basis);
    btf_data_free(&c.truth);
    btf_data_free(&proxy);
    btf_db_free(&train);
  }
  btf_progress_end(&c.prog);
  if (!rc) {
    if (classes)
      rc = btf_eval_classes_write(out, preset, &ecl, &err);
    else if (!unknown_only)
      rc = write_outputs(out, preset, folds, folds, holds, &R, ns, btf_now_s() - t_start,
                         noise_free, &err);
    pathf(path, sizeof path, "%s/%s.md", out,
          classes ? "classes" : unknown_only ? "unknown" : "eval");
    FILE *md = rc ? NULL : fopen(path, "r");
    char buf[4096];
    size_t k;
    while (md && (k = fread(buf, 1, sizeof buf, md)) > 0) fwrite(buf, 1, k, stdout);
    if (md) fclose(md);
  }
  if (rc) fprintf(stderr, "btf eval: %s\n", err.msg[0] ? err.msg : btf_strerror(rc));
  free(R.r);
  btf_eval_unknown_free(&unk);
  btf_eval_classes_free(&ecl);
  for (int i = 0; i < n_tcodes; i++) btf_expo_table_free(&tables[i]);
  btf_free(c.xh);
  btf_free(keep4);
  btf_free(keep4l);
  btf_free(keep2);
  for (int i = 0; i < nK; i++) btf_code_free(&kcode[i]);
  btf_code_free(&smat);
  btf_code_free(&ident);
  btf_db_free(&all);
  btf_rig_free(&rig);
  fprintf(stderr, "btf eval: %.1f s\n", btf_now_s() - t_start);
  return rc ? 1 : 0;
}
