/* plan-k.h — the rig model as the evaluation and the planner use it:
 * exposure brackets from a brightness prediction, rig time of a schedule,
 * simulated captures of a stored BTF through the camera model, the product
 * reconstruction of a schedule's frames, and the rule that picks the
 * pattern density K (LEDs per pattern) from all of that.
 *
 * Model. A sample (rot, pat) lights the LEDs of row pat of a code at full
 * drive; camera cam then sees truth[col] = sum_led P[pat,led] B[lv(rot,cam,
 * led)][col]. Its exposure bracket is planned (btf_cam_plan_bracket, SNR 20)
 * by patterns/plan.h's hooks from the same sum over a *prediction* of B (the
 * evaluation gives it the training database's mean BTF, never the sample
 * being measured). Each exposure goes through
 * btf_cam_expose (Poisson shot, read noise, 12-bit ADC, clipping) and the
 * bracket through core's btf_hdr_merge. Noise of (code, rot, pat, cam) is
 * seeded from (seed, code name, rot, pat, cam) only, so two paradigms that
 * take the same sample see the same frame, as they would on a rig. Rig time
 * is the timing model (btf_plan_schedule_time) over the schedule's steps (homing, turntable
 * walk, LED switch + settle, exposure sets, trigger, exposure, readout).
 *
 * K rule (btf_plank_choose): for every candidate (a code and its selected
 * samples) simulate the capture of a *proxy* material (a training material of
 * the class, never the held-out one) through the same camera and timing
 * model, reconstruct it with the product options and score the log-RMSE
 * against the proxy's truth. The pick is the candidate with the lowest
 * predicted error among those whose rig time fits the budget; a candidate
 * within 2% of that error and faster wins (the error prediction is not
 * finer than that). Cost: one capture + reconstruction per candidate.
 * Why log-RMSE: the proxy must rank the candidates as the held-out sample
 * would. In docs/eval-small (2 folds, 10 candidates per n_s, 4L fits) the
 * proxy's log-RMSE ordered 93-100% of the candidate pairs as the held-out
 * log-RMSE did at n_s 25 and 50, its mean relative error 80-93%: that
 * metric is a squared ratio ruled by a few overshooting entries, which
 * differ between materials. Scored on the mean relative error, the 4L
 * planner picked arc-2 on one fold and arc-5 on the other at n_s 25, and the
 * pair was dominated by arc-5 alone. At the smallest n_s (rows ~1.1 d)
 * neither metric ranks better than 56-78%: there the pick is a guess.
 *
 * Exposures and timing are patterns/plan.h's (btf_plan_t, the caller's, with
 * its prior set); the reconstruction is btf_recon_opts_product's (solver.h).
 */
#ifndef BTF_PLAN_K_H
#define BTF_PLAN_K_H

#include "core/core.h"
#include "patterns/patterns.h"
#include "model/model.h"
#include "solver/solver.h"
#include "patterns/plan.h"

/* What the rig time is made of (counted over the steps, for reports). */
typedef struct btf_plank_time {
  double total_s;         /* btf_timing_schedule */
  int steps, frames;      /* samples; exposures */
  double exposure_sum_s;
} btf_plank_time_t;

/* Schedule (ordered steps with planned brackets) of n_s samples of code. */
int btf_plank_schedule(const btf_plan_t *m, const btf_code_t *code,
                       const btf_sample_t *s, int n_s, btf_schedule_t *out, btf_error_t *err);
/* The same in `passes` turntable passes (patterns.h btf_sched_opts_t). */
int btf_plank_schedule_passes(const btf_plan_t *m, const btf_code_t *code, const btf_sample_t *s,
                              int n_s, int passes, btf_schedule_t *out, btf_error_t *err);
/* Rig time of the first n_steps steps of a schedule (n_steps <= s->n_steps). */
int btf_plank_time(const btf_plan_t *m, const btf_schedule_t *s, int n_steps,
                   btf_plank_time_t *t, btf_error_t *err);

/* Simulated capture of truth's steps of schedule sch through m's camera
 * model and auto exposure: simscan/simscan.h btf_simscan_capture (the model,
 * the retakes and the seeding are documented there), which btfd's
 * defaults also use to calibrate their estimate. */
int btf_plank_capture(const btf_plan_t *m, const btf_data_t *truth, btf_schedule_t *sch,
                      uint64_t seed, int noise_free, float *Y, uint8_t *mask, long *n_retakes,
                      btf_error_t *err);

/* Rows of A = S M U for the steps of sch (n_steps*n_cam x d, float32,
 * row step*n_cam + cam), unscaled by sigma (btf_sched_rows per step). */
int btf_plank_rows(const btf_rig_t *rig, const btf_schedule_t *sch, int n_steps,
                   const float *U, int d, float *A, btf_error_t *err);

/* btf_recon_opts_product, with non-finite frame entries masked. */
void btf_plank_recon_opts(btf_recon_opts_t *o, const float *U, int n_lv, int d,
                          int multiplexed);

/* Reconstructs V (d x n_tx) from the first n_steps steps of sch and their
 * frames Y/mask (as btf_plank_capture writes them). cam: the camera they
 * were captured with, whose noise floors the weight model takes as
 * btfd's relative solve takes the frames' (NULL: none, noise-free). */
int btf_plank_recon(const btf_rig_t *rig, const btf_cam_model_t *cam, const float *U,
                    const float *sigma, int d, const btf_schedule_t *sch, int n_steps,
                    int multiplexed, const float *Y, const uint8_t *mask, float *V,
                    btf_recon_info_t *info, btf_error_t *err);

typedef struct btf_plank_cand {
  const btf_code_t *code;
  const btf_sample_t *s;
  int n_s;
} btf_plank_cand_t;

/* The rule alone, on predictions made elsewhere (btf eval's 4L planner):
 * the index of the lowest finite pred_err among the candidates whose
 * time_s fits budget_s (<= 0: no limit), or of a faster one within 2% of
 * it; -1 if none fits. */
int btf_plank_pick(const double *pred_err, const double *time_s, int n, double budget_s);

/* The K rule above. pred_err[i], pred_time_s[i] (may be NULL) receive each
 * candidate's predicted log-RMSE and rig time; *pick its index.
 * budget_s <= 0: no time limit. BTF_ERANGE if no candidate fits the budget. */
int btf_plank_choose(const btf_plan_t *m, const float *U, const float *sigma, int d,
                     const btf_data_t *proxy, const btf_plank_cand_t *cand, int n_cand,
                     double budget_s, uint64_t seed, double *pred_err, double *pred_time_s,
                     int *pick, btf_error_t *err);

/* ---- the expected-error design (issue 25; patterns.h "expected error") ---
 * One implementation for `btf plan --design bayes` and `btf eval`'s
 * designed rows. */
/* The log fit's lambda for code's patterns (btf_logfit_lambda_auto over one
 * step of each pattern); 0 where out of memory. */
double btf_plank_fit_lambda(const btf_rig_t *rig, const btf_code_t *code);
/* The selection options of the expected-error design on a log basis:
 * BTF_GREEDY_BAYES at the median texel (so->lv_gain = gain, filled here
 * with ref + eps, n_lv floats the caller owns), its noise the one the log
 * fit's lambda for code assumes, in the prior's units. so is reset first;
 * the caller may then set rot_allowed and stats and call btf_select with
 * lb's U and sigma. BTF_ENOMEM. */
int btf_plank_design_opts(const btf_rig_t *rig, const btf_logbasis_t *lb, const btf_code_t *code,
                          float *gain, btf_select_opts_t *so, btf_error_t *err);
/* The basis's own error in ln units² that the expected error adds: the
 * residual of materials held out of its training (lb->loo_ms), else the
 * training's own (lb->tail_ms, a floor), 0 if it records neither. */
double btf_plank_basis_own(const btf_logbasis_t *lb);
/* The expected log-RMSE of the log fit (lambda, shrink gamma) on sch's
 * steps, over PLANK_EXPECT_PTS texels of the prior, the camera's noise at
 * the steps' brackets, plus the basis's own error (btf_plank_basis_own;
 * NAN in *total where the basis records none). ex (may be NULL) receives
 * the fit's parts. */
#define PLANK_EXPECT_PTS 16
int btf_plank_expected(const btf_rig_t *rig, const btf_logbasis_t *lb,
                       const btf_cam_model_t *cam, const btf_code_t *code,
                       const btf_schedule_t *sch, double lambda, double gamma, double *total,
                       btf_expected_t *ex, btf_error_t *err);

#endif
