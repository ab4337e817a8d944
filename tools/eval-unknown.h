/* eval-unknown.h — `btf eval`'s unknown samples: btfd's default scan of
 * samples its database does not hold, side by side with the held-out
 * leather: in-class, cross-class and out-of-range.
 *
 * Per fold, every sample goes through the product's path exactly: the
 * fold's default schedule (btfd's: the S-matrix at n_s = ceil(1.5 d /
 * n_cam), selected on the fold's basis), the executor's auto exposure
 * (tools/plan-k.h btf_plank_capture: metered brackets, retakes), btfd's
 * final log fit (solver.h btf_logmux_result: leveled, gamma 3, rank 8),
 * its held-out check, its calibrated estimate and quality flags
 * (simscan/simscan.h: btfd's calibration of the fold's schedule, on sim/'s
 * calibration samples, none of them in these sets). Beside it the paper's Eq. 6 on the same frames
 * (btf_plank_recon), for "never worse than Eq. 6".
 * The sets:
 *   training      a training leather (the fold's proxy, in the basis): the
 *                 held-out check's reference for this schedule;
 *   in-class      the fold's held-out leather;
 *   cross-class   a fabric and a metal of sim/ (seed 1, sample 0);
 *   out-of-range  the held-out leather x100 and /100, and the outside
 *                 generator's outside-a, outside-b and outside-bright
 *                 (sim/outside.h, seed 1, sample 0).
 */
#ifndef BTF_TOOLS_EVAL_UNKNOWN_H
#define BTF_TOOLS_EVAL_UNKNOWN_H

#include "simscan/simscan.h"
#include "tools/plan-k.h"

typedef struct btf_unk_row {
  int fold;
  char sample[64], set[16], holdout[64];
  int n_s, steps;
  double rig_time_s;
  long retakes;
  double sat_frac;             /* saturated entries / all captured entries */
  btf_metrics_t m4l, m6;       /* btfd's log fit; Eq. 6 on the same frames */
  double level, heldout;
  double estimate;             /* btfd's calibrated estimate of the log-RMSE */
  long clamped, unconverged;
  int n_warn;
  char warnings[512];          /* "; "-joined */
} btf_unk_row_t;

/* One prefix of the held-out leather's scan (early stop on the estimate). */
typedef struct btf_unk_stop {
  int fold, steps, n_s;
  int passes;                  /* the schedule's turntable passes (patterns.h) */
  double rig_time_s, log_rmse, estimate, e0;
  double final;                /* btf_logest_final: the full schedule's predicted error */
} btf_unk_stop_t;
#define BTF_UNK_MAX_STOP 1024
#define BTF_UNK_MAX_FOLDS 16
#define BTF_UNK_MAX_EXT 144
#define BTF_UNK_MAX_CAL 80
typedef struct btf_unk {
  btf_unk_row_t *r;
  int n, cap;
  btf_logest_t est[BTF_UNK_MAX_FOLDS];       /* each fold's calibration */
  btf_simscan_point_t cal[BTF_UNK_MAX_CAL];  /* its points, reference first */
  int cal_fold[BTF_UNK_MAX_CAL], n_cal;
  btf_unk_stop_t stop[BTF_UNK_MAX_STOP];
  int n_stop;
  btf_unk_row_t ext[BTF_UNK_MAX_EXT];         /* the samples through the long schedule */
  int n_ext;
  btf_unk_row_t fb[BTF_UNK_MAX_EXT];          /* ... through the default and the fallback */
  int n_fb;
  char fb_code[64];
} btf_unk_t;

/* Runs every sample of the sets above for one fold and appends its rows.
 * plan: the fold's exposure plan (tables for sched's code); lb the fold's
 * log basis; U, sigma, d its relative-L2 basis; holdout the held-out
 * leather, proxy a training leather. */
int btf_eval_unknown_fold(const btf_plan_t *plan, const btf_logbasis_t *lb, const float *U,
                          const float *sigma, int d, const btf_schedule_t *sched,
                          const btf_data_t *holdout, const btf_data_t *proxy, int fold,
                          uint64_t seed, int noise_free, btf_unk_t *out, btf_error_t *err);
/* Early stop on the estimate for a schedule sched of the fold (btf eval
 * gives it one 3x btfd's default length, in one turntable pass and in
 * passes): calibrated as btfd's defaults calibrate a schedule, then the
 * held-out leather's final fit on about 16 prefixes, with the estimate for
 * each, appended to out->stop (passes tags them); with ext, every sample of
 * the sets through it as well (out->ext: what extending a scan buys). */
int btf_eval_unknown_stop(const btf_plan_t *plan, const btf_logbasis_t *lb, const float *U,
                          const float *sigma, int d, const btf_schedule_t *sched, int passes,
                          int ext, const btf_data_t *holdout, const btf_data_t *proxy, int fold,
                          uint64_t seed, int noise_free, btf_unk_t *out, btf_error_t *err);
/* The fallback extension (docs/quality.md): every sample through sched,
 * btfd's default schedule with the fallback code's steps appended
 * (patterns.h btf_sched_append), calibrated as btfd calibrates it; rows
 * into out->fb. */
#define BTF_EVAL_FALLBACK_CODE "arc:5"
#define BTF_EVAL_FALLBACK_PASSES 3
#define BTF_EVAL_FALLBACK_BUDGET 3.0  /* the extended scan's rig time over the default's, at most */
int btf_eval_unknown_fallback(const btf_plan_t *plan, const btf_logbasis_t *lb, const float *U,
                              const float *sigma, int d, const btf_schedule_t *sched,
                              const btf_data_t *holdout, const btf_data_t *proxy, int fold,
                              int n_min, double budget_s, uint64_t seed, int noise_free,
                              btf_unk_t *out, btf_error_t *err);
/* OUT/unknown.csv (one row per fold and sample) and OUT/unknown.md (the
 * table, means over the folds per sample, and the verdicts). */
int btf_eval_unknown_write(const char *out_dir, const btf_unk_t *u, btf_error_t *err);
void btf_eval_unknown_free(btf_unk_t *u);

#endif
