/* eval-private.h — what btf eval's files share: cmd-eval.c (the driver),
 * eval-paradigms.c (the acquisitions and their reconstructions) and
 * eval-report.c (the CSV, the Markdown report and the plots).
 */
#ifndef BTF_TOOLS_EVAL_PRIVATE_H
#define BTF_TOOLS_EVAL_PRIVATE_H

#include "tools/btf-tool.h"
#include "tools/plan-k.h"
#include "sim/sim.h"

#define N_NS 3

enum { P_DENSE = 1, P_FULLMUX, P_LOGSPARSE, P_PAPER, P_ONLINE, P_KSWEEP, P_PLAN, P_TURN, P_LOGMUX, P_PROJ,
       P_LOGMUX_K, P_LOGMUX_PLAN, P_LOGMUX_FULL, P_DESIGN };
extern const char *const eval_pname[];

/* 4L's grids (eval-paradigms.c, whose paradigm-4L comment says why):
 * lambda for the S-matrix and for the K sweep, and the posterior shrink
 * gamma; 2L and the turntable rows keep LOGMUX_LAMBDA_FULL. */
#define N_LOGMUX_LAMBDAS 3
#define N_LOGMUX_LAMBDAS_K 6
#define N_LOGMUX_GAMMAS 12
#define LOGMUX_LAMBDA_FULL 0.02
extern const double logmux_lambdas[N_LOGMUX_LAMBDAS];
extern const double logmux_lambdas_k[N_LOGMUX_LAMBDAS_K];
extern const double logmux_gammas[N_LOGMUX_GAMMAS];

/* The class evaluated (--class; leather by default): set once by the
 * driver before any report is written (eval-report.c). */
extern const char *eval_class;

/* One reconstruction scored: a paradigm at one n_s (and K) on one fold, or
 * the mean or worst over folds. */
typedef struct row {
  int paradigm, fold, K, n_s, steps, frames, pick;
  long retakes;               /* exposures added to the plan after saturation */
  long clamped;               /* paradigm 3: entries clamped to the training range */
  char holdout[BTF_NAME_MAX], code[160]; /* code: the planner's picks over folds too */
  /* the turntable budget's rotations ("every 2nd rotation (6)"), "" for a
   * schedule over every rotation; code then ends with " " and it, the label
   * the reports print */
  char turn[64];
  double exposure_sum_s, rig_time_s, compute_s, kappa, est_err;
  double lambda, gamma;       /* paradigm 4L: lambda and the shrink chosen on the training proxy */
  double proxy_err, proxy_log; /* 4L: the proxy's mean relative error and log-RMSE there */
  double planned_s;           /* the schedule's predicted rig time (before any retake) */
  double design_s;            /* 4D: the design's compute time (the selection) */
  double expected;            /* 4L and 4D: the expected log-RMSE of the fit on this
                                 schedule (tools/plan-k.h btf_plank_expected), NaN elsewhere */
  btf_metrics_t m;
} row_t;

typedef struct rows {
  row_t *r;
  int n, cap;
} rows_t;

/* One fold's state: the held-out truth, the bases, the capture model. */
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

/* snprintf for paths: vsnprintf, so the compiler does not guess at
 * truncation; a truncated path is cut, and --out is limited to 2048 chars
 * so none is. */
void eval_pathf(char *buf, size_t n, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
/* A new zeroed row (NaN estimates, no pick); out of memory ends btf eval
 * with a message. */
row_t *eval_rows_add(rows_t *R);
/* The row's metrics: c->xh against the held-out truth. */
int eval_score(ctx_t *c, row_t *r);
/* Captures the whole schedule: Y and mask are allocated here. */
int eval_capture(ctx_t *c, btf_schedule_t *sch, float **Y, uint8_t **mask, btf_error_t *err);
void eval_fill_time(ctx_t *c, row_t *r, const btf_plank_time_t *t);
/* Every (rotation, pattern) of code on rig into *s (allocated); their count,
 * or -1 when out of memory. */
int eval_all_samples(const btf_rig_t *rig, const btf_code_t *code, btf_sample_t **s);

/* The paradigms (eval-paradigms.c; its header says what each measures). */
int eval_run_dense(ctx_t *c, row_t *r, const char *sched_path, btf_error_t *err);
int eval_run_fullmux(ctx_t *c, row_t *r, double *demux_mean_rel, const char *sched_path,
                       btf_schedule_t *keep, float **keepY, uint8_t **keepM, btf_error_t *err);
int eval_select_samples(ctx_t *c, const float *U, const float *sigma, int d,
                          const btf_code_t *code, int n_s, btf_sample_t *s, double *kappa,
                          btf_error_t *err);
int eval_run_logsparse(ctx_t *c, const btf_code_t *ident, int n_s, row_t *r, btf_error_t *err);
int eval_run_sparse(ctx_t *c, const btf_code_t *code, int n_s, btf_sample_t *s, row_t *r,
                      const char *sched_path, btf_schedule_t *keep, float **keepY,
                      uint8_t **keepM, btf_error_t *err);
int eval_run_logmux(ctx_t *c, rows_t *R, int twin, const btf_schedule_t *sch,
                      const float *Y, const uint8_t *mk,
                      double *lambda, double *gamma, int sweep, btf_error_t *err);
/* 4D: n_s samples of code designed on the fold's log basis for its expected
 * error (btf_plank_design_opts), captured and fitted as the 4L K sweep is;
 * one row appended. */
int eval_run_design(ctx_t *c, rows_t *R, const btf_code_t *code, int n_s, btf_error_t *err);
/* r->expected for a 4L fit (its lambda and gamma) of code on sch. */
int eval_expected(ctx_t *c, const btf_code_t *code, const btf_schedule_t *sch, row_t *r,
                  btf_error_t *err);
int eval_run_online(ctx_t *c, const btf_schedule_t *sch, const float *Y, const uint8_t *mk,
                      row_t *r, btf_error_t *err);

/* The report (eval-report.c). */
int eval_candidate_row(const rows_t *R, int fold, int n_s, const char *code);
int eval_write_outputs(const char *out, const char *preset, int done, int folds,
                         const char *holds, const rows_t *R, const int *ns, double wall_s,
                         int noise_free, btf_error_t *err);

#endif
