/* model.h — the rig's physical model, with no randomness: the camera's
 * response (expected DN, variance, SNR, saturation), exposure brackets,
 * brightness, auto exposure (metering and retakes) and the timing of a
 * schedule. The parameter records and their defaults are physics.h's.
 *
 * It sits below patterns/, sim/, drivers/ and config/: the planner
 * (patterns/plan.h) predicts brackets and rig time with it, the simulator
 * samples noise around it (sim/), the camera drivers take their HDR noise
 * record and checks from it, and btfd's executor meters with it. Files:
 * model/camera.c, model/exposure.c, model/timing.c; docs/rig-model.md
 * derives the numbers. */
#ifndef BTF_MODEL_MODEL_H
#define BTF_MODEL_MODEL_H

#include "core/core.h"
#include "model/physics.h"

#include <stddef.h>
#include <stdint.h>

/* 0 if the model is usable, else BTF_EINVAL naming the field. */
int btf_cam_check(const btf_cam_model_t *c, btf_error_t *err);
static inline int btf_cam_max_dn(const btf_cam_model_t *c) { return (1 << c->bit_depth) - 1; }
/* DN at or above which a sample is saturated (end of the linear range). */
double btf_cam_sat_dn(const btf_cam_model_t *c);
/* The noise record core's HDR merge takes (min_signal_e = read noise,
 * min_snr = 3). */
void btf_cam_hdr_noise(const btf_cam_model_t *c, btf_hdr_noise_t *out);
/* Expected DN and its variance (shot + dark + read + quantisation, DN^2)
 * for radiance L and exposure t, ignoring clipping. */
double btf_cam_mean_dn(const btf_cam_model_t *c, double radiance, double exposure_s);
double btf_cam_var_dn(const btf_cam_model_t *c, double radiance, double exposure_s);
/* Single-exposure SNR of radiance (signal electrons / total noise). */
double btf_cam_snr(const btf_cam_model_t *c, double radiance, double exposure_s);

/* Exposure bracket planning. Given the predicted brightest radiance of a
 * sample's images and a low percentile (over texels and cameras), returns
 * exposures in increasing order:
 *  - the first puts radiance_max at 80% of the linear range (headroom for
 *    the prediction's error);
 *  - the last gives radiance_low a single-exposure SNR >= snr_target,
 *    capped at max_exposure_s (capped = 1 then);
 *  - between them a geometric series with the fewest steps such that the
 *    brightest radiance still unsaturated in one exposure has SNR >=
 *    snr_target in the one before (no hole in the covered range), at most
 *    max_n exposures (gap = 1 if that needed more).
 * snr_low is radiance_low's SNR in the last exposure. */
#define BTF_CAM_MAX_BRACKET 8
typedef struct btf_cam_bracket {
  int n;
  double exposure_s[BTF_CAM_MAX_BRACKET];
  double snr_low;
  int capped, gap;
} btf_cam_bracket_t;
int btf_cam_plan_bracket(const btf_cam_model_t *c, double radiance_max, double radiance_low,
                         double snr_target, int max_n, btf_cam_bracket_t *out,
                         btf_error_t *err);

/* The planner's inputs from predicted values v[n] of a sample's images
 * (every texel of every camera): *max_out = the largest, *low_out = the
 * low_frac quantile (element floor(low_frac (n-1)) in sorted order), floored
 * at 1e-6 * max, since predictions from a basis can be <= 0 and a range
 * beyond 10^6:1 is capped by max_exposure_s anyway. O(n) (quickselect on a
 * copy). BTF_EINVAL for non-finite values or no positive one. */
int btf_cam_brightness(const float *v, size_t n, double low_frac, double *max_out,
                       double *low_out, btf_error_t *err);

/* Auto exposure (model/exposure.c; options btf_expo_opts_t in physics.h):
 * the one plan of a step's exposures, shared by btfd's executor, `btf
 * simulate`, `btf plan` and `btf eval`'s captures.
 *  - Prediction: a step carries the brightest value and the low quantile
 *    its images are predicted to have (pred_max, pred_low: the brightness
 *    table below, from the training materials of the class).
 *  - Metering: the frames taken so far give two gains, measured over
 *    predicted: g_hi = the largest ratio of a frame's brightest value
 *    (over every camera and entry; a lower bound where it stayed
 *    saturated) to its pred_max, g_lo = the median ratio of the frames' low
 *    quantiles to pred_low; both 1 before the first metered frame. A step's
 *    bracket is btf_cam_plan_bracket(g_hi pred_max, g_lo pred_low,
 *    snr_target, max_bracket). The largest ratio, not a typical one, sets
 *    the short end because a saturated entry is lost data while a short
 *    exposure only costs a little SNR at the top; the median sets the long
 *    end, which costs rig time. A sample 100x brighter than the database
 *    is thus exposed 100x shorter from its second step on.
 *  - Retake: after the merge, while more than sat_tol of the step's
 *    entries are saturated, one more exposure retake_factor x shorter than
 *    the shortest so far (never below min_exposure_s) is shot and the whole
 *    bracket merged again, up to max_exp exposures. The exposures are the
 *    step's and its rig time counts them like any other.
 * Metering is a pure function of the recorded frames in step order, so a
 * resumed scan replays it to the state it had. A step without a
 * prediction (a hand-made schedule) keeps its planned exposures and is
 * still retaken. */
#define BTF_EXPO_MAX_EXP 16
int btf_expo_check(const btf_expo_opts_t *o, btf_error_t *err);

typedef struct btf_expo {
  btf_cam_model_t cam;
  btf_expo_opts_t o;
  double g_hi, g_lo;           /* the gains above */
  int n_metered;               /* frames that metered */
  double *lo_ratio;            /* their low-quantile ratios (for the median); owned */
  int n_lo, cap_lo;
} btf_expo_t;

/* BTF_EINVAL naming the field for a bad camera or options. */
int btf_expo_init(btf_expo_t *e, const btf_cam_model_t *cam, const btf_expo_opts_t *o,
                  btf_error_t *err);
void btf_expo_free(btf_expo_t *e);
/* The bracket of a step (increasing exposures, at most max_bracket): from
 * its prediction and the gains, or its planned exposures when pred_max or
 * pred_low is not a finite value > 0. */
int btf_expo_bracket(const btf_expo_t *e, double pred_max, double pred_low,
                     const double *planned_s, int n_planned, double *exposures_s, int *n_exp,
                     btf_error_t *err);
/* Entries of a merged frame flagged BTF_HDR_SATURATED. */
size_t btf_expo_saturated(const uint8_t *flags, size_t n);
/* 1 and one exposure appended to exposures_s (room for max_exp) when
 * n_sat of the step's n entries call for a retake (see above); 0 when the
 * step stands as it is. */
int btf_expo_retake(const btf_expo_t *e, size_t n_sat, size_t n, double *exposures_s,
                    int *n_exp);
/* Folds a step's final merged frame (every camera: n entries) into the
 * gains. A step without a prediction, or a frame with no positive value,
 * meters nothing. */
int btf_expo_meter(btf_expo_t *e, double pred_max, double pred_low, const float *radiance,
                   size_t n, btf_error_t *err);

/* Brightness table: per candidate sample (rot, pat) of a code (P: n_pat x
 * n_led drive levels), the predictions above from a set of materials: the
 * largest of their images' brightest values (saturation-safe) and the
 * median of their low quantiles (typical SNR). Each material's images are
 * formed exactly (sum over the lit LEDs of its BTF rows, float64). Index
 * k = rot * n_pat + pat. */
typedef struct btf_expo_table {
  char code[64];               /* the code's name (patterns.h btf_code_t.name) */
  int n_rot, n_pat, n_mat, cap;
  double *max, *low;           /* n_rot * n_pat; NaN before any material */
  double *lows;                /* cap x n_rot * n_pat: each material's low quantiles */
} btf_expo_table_t;
int btf_expo_table_init(btf_expo_table_t *t, const char *code, int n_rot, int n_pat,
                        int n_mat, btf_error_t *err);
int btf_expo_table_fold(btf_expo_table_t *t, const btf_rig_t *rig, const float *P,
                        const btf_data_t *B, double low_frac, btf_error_t *err);
void btf_expo_table_free(btf_expo_table_t *t);

/* Timing. A step is one sample: a rotation index (into rot_deg), a pattern
 * id (only compared: equal consecutive ids skip the LED switch and
 * settling) and its exposures. */
typedef struct btf_timing_step {
  int rotation;
  int pattern;
  int n_exp;
  const double *exposures_s;
} btf_timing_step_t;
int btf_timing_check(const btf_timing_t *t, btf_error_t *err);
/* Trapezoidal move of |delta_deg| (triangular when too short to reach full
 * speed), settling excluded; 0 for no move. */
double btf_timing_move_s(const btf_timing_t *t, double delta_deg);
/* Rig time of a schedule: the steps in order, the LED settle overlapped
 * with the stage motion and the first exposure set (model/timing.c): per step
 * (led_switch_s if the pattern changes) + max(led_settle_s if it changes,
 * motion, the first frame's exposure_set_s if its exposure changes), then
 * per frame trigger, exposure, readout, each later frame after its
 * exposure_set_s if changed. Motion: homing (home_s) in the first step, a
 * trapezoid + rot_settle_s when the rotation changes; the table moves the
 * shorter way round (a continuous-rotation stage). No step: home_s.
 * frame_start_s, if non-NULL, receives the start of each frame's exposure
 * (the end of its trigger; sum of n_exp over the steps entries, in order),
 * seconds from the start of the first step. */
int btf_timing_schedule(const btf_timing_t *t, const double *rot_deg, int n_rot,
                        const btf_timing_step_t *steps, int n_steps, double *frame_start_s,
                        double *total_s, btf_error_t *err);

#endif
