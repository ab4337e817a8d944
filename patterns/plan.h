/* plan.h — the rig model wired into schedules: exposure brackets predicted
 * from the basis or from brightness tables, and step times from the timing
 * model (model/model.h).
 *
 * The hooks btf_sched_build calls (btf_sched_brightness_fn,
 * btf_sched_exposure_fn, btf_sched_time_fn) for every schedule btfd and the
 * CLI plan: btfd's defaults (tables of the class's training materials),
 * `btf plan`, `btf simulate` and `btf eval`.
 *
 * Brightness prediction. A sample (rot, pat) gives camera cam the image
 *   y[cam][col] = sum_led P[pat,led] B[lv(rot,cam,led)][col] = a_cam . v_col
 * with a_cam the step's row of S M U (btf_sched_rows) and v_col the texel's
 * coefficients. The planner does not know the sample, so it takes a prior
 * coefficient matrix Vp (d x n_p): either
 *  - btf_plan_prior_btf: the least-squares coefficients of a reference
 *    stored BTF (a database entry of the class, never the sample), one
 *    column per texel and channel (n_p = n_tx). Plain, not relative, least
 *    squares on purpose: the bracket is set by the brightest values, which
 *    the plain fit gets right, and the low quantile is floored anyway; or
 *  - btf_plan_prior_basis: the basis's first component alone, scaled so
 *    that the median over all n_lv rows of U[:,0] s equals median_radiance
 *    (n_p = 1). It needs no data, but predicts no texture: every texel of a
 *    camera is alike, so the bracket spans only the spread over cameras.
 * The predicted images Y = A Vp (n_cam x n_p) give btf_cam_brightness's
 * brightest value and low_frac quantile. Or, with p->tables, the brightness
 * comes from model.h's tables of the training materials' exact images (the
 * prediction btfd's defaults use). Each step of a schedule stores that
 * prediction, and its bracket is model.h's btf_expo_bracket of it before any
 * frame is metered (first exposure puts the brightest at 80% of the linear
 * range, last gives the low quantile snr_target): the plan btfd's executor
 * starts from and then meters. A prediction with no positive value (a
 * basis that predicts the whole sample dark) is BTF_EINVAL, not a made-up
 * exposure.
 *
 * Timing. btf_plan_step_time(prev, step) is the rig time the timing model
 * (btf_timing_schedule) adds for `step` after `prev`: the schedule [prev,
 * step] minus [prev] (for prev NULL: [step], homing included). The model
 * is Markov in the previous step (angle, pattern, last exposure), so the
 * per-step times sum exactly to btf_timing_schedule of the whole schedule,
 * and a schedule's predicted_s is the rig model's figure.
 */
#ifndef BTF_PATTERNS_PLAN_H
#define BTF_PATTERNS_PLAN_H

#include "core/core.h"
#include "patterns/patterns.h"
#include "model/model.h"

typedef struct btf_plan {
  const btf_rig_t *rig;   /* not owned */
  const float *U;         /* n_lv x d basis (not owned, unscaled by sigma) */
  int d;
  float *prior;           /* d x n_prior, owned (btf_free) */
  int n_prior;
  btf_cam_model_t cam;
  btf_timing_t timing;
  btf_expo_opts_t expo;   /* auto exposure (model.h): btf_expo_opts_default() */
  /* When set (not owned), the brightness comes from these tables of
   * candidates (model.h btf_expo_table_t: the training materials' exact
   * images, what btfd's defaults use), the one named like the schedule's
   * code, instead of the prior; a code without one is BTF_EMISMATCH. */
  const btf_expo_table_t *tables;
  int n_tables;
  long n_calls;           /* exposure hook calls (for reports) */
  btf_error_t last_err;   /* detail of the hook's last failure */
} btf_plan_t;

/* Defaults above; camera and timing from physics.h's built-ins (pass a rig
 * file's records over them after the call). No prior yet. */
void btf_plan_init(btf_plan_t *p, const btf_rig_t *rig, const float *U, int d);
void btf_plan_free(btf_plan_t *p);
/* Prior from the basis alone (see above). median_radiance > 0, finite. */
int btf_plan_prior_basis(btf_plan_t *p, double median_radiance, btf_error_t *err);
/* Prior from a reference BTF of p->rig's geometry (float64 normal
 * equations of U, Cholesky; BTF_ENUMERIC if U is rank-deficient). */
int btf_plan_prior_btf(btf_plan_t *p, const btf_data_t *ref, btf_error_t *err);

/* Predicted images of sample (rot, pat): out is n_cam x n_prior. */
int btf_plan_predict(const btf_plan_t *p, const btf_code_t *code, int rot, int pat, float *out,
                     btf_error_t *err);
/* The predicted brightest value and low quantile of sample (rot, pat):
 * the table's entry, or btf_cam_brightness of the prior's images. */
int btf_plan_brightness(const btf_plan_t *p, const btf_code_t *code, int rot, int pat,
                        double *pred_max, double *pred_low, btf_error_t *err);
/* The bracket for sample (rot, pat): model.h's btf_expo_bracket of that
 * brightness before any frame is metered (what the executor's first
 * bracket of an in-class sample is). */
int btf_plan_bracket(const btf_plan_t *p, const btf_code_t *code, int rot, int pat,
                     btf_cam_bracket_t *out, btf_error_t *err);

/* btf_sched_brightness_fn: user is a btf_plan_t *. */
int btf_plan_brightness_hook(void *user, const btf_rig_t *rig, const btf_code_t *code, int rot,
                             int pat, double *pred_max, double *pred_low);
/* btf_sched_exposure_fn: user is a btf_plan_t *. */
int btf_plan_exposure(void *user, const btf_rig_t *rig, const btf_code_t *code, int rot, int pat,
                      double *exposures_s, int *n_exp);
/* btf_sched_time_fn: user is a btf_plan_t * (only its timing is used);
 * NaN if the timing model refuses the step (btf_sched_build then fails on
 * a NaN predicted time: the caller checks). */
double btf_plan_step_time(void *user, const btf_rig_t *rig, const btf_sched_step_t *prev,
                          const btf_sched_step_t *step);
/* Sets o's brightness, exposure and step_time hooks to p (o otherwise
 * default). */
void btf_plan_sched_opts(btf_plan_t *p, btf_sched_opts_t *o);

/* Rig time of schedule s by the timing model: end_s[k] (may be NULL, room
 * for s->n_steps) the rig time at the end of step k from the start of
 * homing, *total_s the whole. */
int btf_plan_schedule_time(const btf_timing_t *t, const btf_schedule_t *s, double *end_s,
                           double *total_s, btf_error_t *err);

/* ---- the fallback extension's plan (plan-fallback.c) ---------------------
 * One plan for btfd's defaults and `btf eval` (docs/quality.md): n samples
 * of a second code, chosen by the caller's selection (select, FAST in both
 * callers, with their own seed and trial cap), in `passes` turntable
 * passes, appended to the default schedule def.
 *
 * Planned long, not to the budget. btfd's executor runs an appended step
 * only while the scan stays within fallback_budget x the default's
 * predicted rig time, so the sample's own brightness sets how many run: a
 * bright one takes short exposures and more steps. A schedule sized to fit
 * the budget at the class's predicted brightness (tried: the most samples
 * whose union fits, by bisection over selections) took 10-14 arcs at
 * `tiny` where the long one's cut took 8-48, and read 1.1-1.6x worse on
 * outside-a, the metal and outside-bright (btf eval --preset tiny --folds 3
 * --unknown-only). The passes make a cut prefix see every rotation, and
 * the estimate is calibrated at the cut (simscan.h btf_simscan_cut_t).
 *
 * fb: the fallback's steps alone (basis fingerprint the default's), un:
 * def then them (btf_sched_append), un->predicted_s the timing model's. */
typedef int (*btf_plan_select_fn)(void *user, int n_s, btf_sample_t *out, double *lambda,
                                  double *kappa, btf_error_t *err);
int btf_plan_fallback(btf_plan_t *p, const btf_code_t *code, const btf_schedule_t *def, int n,
                      int passes, btf_plan_select_fn select, void *user, btf_schedule_t *fb,
                      btf_schedule_t *un, btf_error_t *err);

#endif
