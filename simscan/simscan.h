/* simscan.h — a simulated sample through a schedule, as btfd's executor
 * exposes it and its final fit solves it, and the calibration of the
 * estimate built on that (solver.h btf_logest_t).
 *
 * btfd's defaults (daemon/defaults.c) and `btf eval` (tools/eval-unknown.c)
 * both call these, so the estimate a scan reports and the one the eval
 * scores are calibrated the same way.
 *
 * Capture model. Step k lights row pat of the schedule's pattern matrix at
 * its drive; camera cam sees truth[col] = sum_led P[pat,led] B[lv(rot,cam,
 * led)][col] (float64 sum). Exposures are the executor's auto exposure
 * (sim.h btf_expo_*): each step's bracket planned from its stored
 * brightness and the gains metered on the frames before it; a step with
 * too much saturated is retaken with one more, shorter exposure. Each
 * exposure goes through btf_cam_expose (shot, read noise, ADC, clipping),
 * the bracket through core's btf_hdr_merge. The noise of (code, rot, pat,
 * cam) is seeded from (seed, code name, rot, pat, cam) only, so two
 * paradigms that take the same sample see the same frame, as on a rig.
 */
#ifndef BTF_SIMSCAN_H
#define BTF_SIMSCAN_H

#include "core/core.h"
#include "patterns/patterns.h"
#include "model/model.h"
#include "solver/solver.h"

/* Y (n_steps*n_cam x n_tx, row step*n_cam + cam): merged radiance; mask
 * (same shape): 0 where every exposure saturated (a lower bound only).
 * The exposures taken are written into sch's steps, so its rig time
 * computed afterwards is the run's; *n_retakes (may be NULL) counts the
 * retakes. noise_free: mean electrons, still quantised and clipped. */
int btf_simscan_capture(const btf_rig_t *rig, const btf_cam_model_t *cam,
                        const btf_expo_opts_t *eo, const btf_data_t *truth, btf_schedule_t *sch,
                        uint64_t seed, int noise_free, float *Y, uint8_t *mask,
                        long *n_retakes, btf_error_t *err);

/* Each row's noise floor, as btfd's frames record it (btf_frame_t
 * noise_sd): the merge's SD at zero signal for the exposures the capture
 * wrote into sch's steps, row step * n_cam + cam. A malloc'd array of
 * n_steps * n_cam, or NULL (out of memory). */
float *btf_simscan_noise(const btf_cam_model_t *cam, const btf_schedule_t *sch, int n_cam);

/* btfd's final log fit of captured frames (btf_logmux_result with fo), its
 * held-out check (btf_logmux_heldout, every 5th step) and the result
 * against the truth. F (may be NULL) receives the result. cam: the camera
 * the frames were captured with, whose noise floors the fit takes as btfd
 * takes the frames' (NULL: none, for noise-free frames). */
typedef struct btf_simscan_fit {
  btf_metrics_t m;
  btf_logmux_info_t info;
  btf_logmux_heldout_t ho;
} btf_simscan_fit_t;
int btf_simscan_logfit(const btf_rig_t *rig, const btf_cam_model_t *cam,
                       const btf_logbasis_t *lb, const btf_logfit_opts_t *fo,
                       const btf_schedule_t *sch, const float *Y, const uint8_t *mask,
                       const btf_data_t *truth, btf_factor_t *F, btf_simscan_fit_t *out,
                       btf_error_t *err);

/* The fallback's rig-time budget, as btfd's executor applies it
 * (docs/quality.md): an appended step runs only while the scan stays within
 * budget_s, so a scan's result stands on the longest prefix of at least
 * n_min steps (the default schedule's, always run) whose rig time, by the
 * timing model over the exposures the capture took, fits. A bright sample
 * takes short exposures and more steps, a dark one fewer. */
typedef struct btf_simscan_cut {
  btf_timing_t timing;
  double budget_s;
  int n_min;
} btf_simscan_cut_t;
/* *n_steps: that prefix of captured (a schedule whose steps hold the
 * exposures a capture took), at least min(n_min, its steps). */
int btf_simscan_cut_steps(const btf_simscan_cut_t *cut, const btf_schedule_t *captured,
                          int *n_steps, btf_error_t *err);

/* The estimate's calibration for a schedule: the reference ref (a training
 * sample of class ref_class, NULL: leather) and BTF_SIMSCAN_NCAL samples
 * of other classes, each captured and fitted as above, their true log-RMSE
 * and held-out residual into btf_logest_fit. The calibration samples are
 * sim/'s own generator only (never sim/outside.h, which stays an
 * independent test set): the first two of sim's classes leather, fabric,
 * metal that are not ref_class (for a leather: a fabric and a metal),
 * sample 1 of class_seed (btf eval's cross-class set is sample 0), and ref
 * at 1/100 of its brightness (a dark finish). pts (may
 * be NULL) receives the BTF_SIMSCAN_NCAL + 1 points, the reference first.
 * The reference is also fitted on up to BTF_SIMSCAN_PREFIXES prefixes of
 * the schedule (from the first with lb->d rows and 5 steps), recorded in
 * est's k, e0k, r0k with the full schedule last (btf_logest_at).
 *
 * With cut (NULL: none), every sample's scan is cut as the executor cuts it
 * (btf_simscan_cut_steps) and fitted on the steps it kept; each
 * calibration sample's c is then against the reference at its own step
 * count (btf_logest_fit_anchored), and the reference's prefixes include
 * cut->n_min and its own cut. A sample the budget left at n_min steps
 * carries no slope (btfd reads such a scan with the default schedule's
 * calibration), unless every sample was left there. Why: a fallback union runs only as far as
 * its budget, 26-38 of 72 steps at `small`; calibrated on the whole union,
 * the estimate of a cut scan read 0.29-0.74x its true log-RMSE
 * (docs/eval-small-fallback). */
#define BTF_SIMSCAN_NCAL 3
#define BTF_SIMSCAN_PREFIXES 4
typedef struct btf_simscan_point {
  char name[64];
  double r, e;          /* held-out frame residual, true log-RMSE */
  long retakes;
  int steps;            /* the steps it was fitted on (the schedule's, or the cut's) */
} btf_simscan_point_t;
int btf_simscan_calibrate(const btf_rig_t *rig, const btf_cam_model_t *cam,
                          const btf_expo_opts_t *eo, const btf_logbasis_t *lb,
                          const btf_logfit_opts_t *fo, const btf_schedule_t *sched,
                          const btf_simscan_cut_t *cut, const btf_data_t *ref,
                          const char *ref_class, uint64_t class_seed, uint64_t noise_seed,
                          int noise_free, btf_logest_t *est, btf_simscan_point_t *pts,
                          btf_error_t *err);

#endif
