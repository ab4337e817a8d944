/* sim.h — the synthetic material BTF database (the one header others include
 * from sim/).
 *
 * Model: a material is a periodic height field (meso-scale relief, lengths in
 * texel widths, tileable over width x height texels) with per-point albedo,
 * normal, tangent, GGX roughness and Fresnel F0. A BTF entry is the radiance
 * a camera pixel (one texel, averaged over ps x ps sub-pixel rays) records
 * under one LED of unit irradiance (measured normal to the light):
 *   L = [f_d + f_s] * max(n.l, 0) * S_light          direct, soft shadow
 *     + rho * rho_mean / pi * (1 - V) * E_nbr * k_ir  one-bounce interreflection
 *     + rho / pi * E_floor                           dome stray light
 * where the pixel ray is cast into the height field (parallax and masking
 * are exact up to the march step), S_light is a soft ray-marched shadow,
 * V the cosine-weighted ambient visibility and E_nbr the direct irradiance
 * averaged over a neighbourhood of about a texel. f_s is anisotropic GGX with
 * height-correlated Smith G2 and Schlick Fresnel, except on a weave's yarns,
 * where it is the fibre R lobe (Marschner's, in Sadeghi's cloth form;
 * btf_sim__fibre_r in sim-private.h) along the yarn's fibres; f_d is Oren-Nayar scaled
 * by (1 - F0). sim/README.md documents the classes and parameter ranges.
 *
 * Invariants: everything is a pure function of (rig, params); params are a
 * pure function of (class, seed) through xoshiro256** (never rand()), so a
 * BTF is bit-identical across runs and thread counts. Every entry is finite
 * and > 0. Shadow tables depend on (rot, led, point) only and are computed
 * once per rotation; the view ray cast depends on (rot, cam) only.
 */
#ifndef BTF_SIM_H
#define BTF_SIM_H

#include "core/core.h"

#include <stdint.h>

/* Classes: "leather", "fabric", "metal" (index order is stable). */
int btf_sim_class_count(void);
const char *btf_sim_class_name(int i);
/* Samples a database holds by default: leather 12, others 8 (enough to hold one out and still span a class); 0 if unknown. */
int btf_sim_class_default_count(const char *cls);
/* Seed of sample k of class cls in a database with seed db_seed. Depends on
 * (cls, db_seed, k) only, so adding classes never changes other samples. */
uint64_t btf_sim_sample_seed(const char *cls, uint64_t db_seed, int k);

enum btf_sim_relief {
  BTF_SIM_RELIEF_FLAT = 0,     /* z = 0 everywhere (tests, references) */
  BTF_SIM_RELIEF_LEATHER = 1,  /* Worley grain cells, wrinkle octave, pores */
  BTF_SIM_RELIEF_WEAVE = 2,    /* woven threads, plain (variant 0) or 2/2 twill (1) */
  BTF_SIM_RELIEF_HAMMERED = 3, /* overlapping spherical dents */
  BTF_SIM_RELIEF_BRUSHED = 4,  /* hammered dents, then streaks along an integer direction */
  BTF_SIM_RELIEF_PIT = 5       /* flat plane, one cylindrical pit centred on texel (W/2, H/2) (tests) */
};

/* Every parameter of a material. Lengths in texels, angles in degrees,
 * colours linear RGB. btf_sim_params_draw fills it from (class, seed);
 * tests may edit a drawn set and build from it. */
typedef struct btf_sim_params {
  char cls[32];
  uint64_t seed;               /* drives the relief's random lattice too */
  int relief, variant;
  double feature_texel;        /* grain cell / thread pitch / dent cell; pit radius */
  double depth_texel;          /* main relief amplitude; pit depth */
  double crease_frac;          /* leather crease width / cell; weave thread width / pitch */
  double fine_depth_texel;     /* wrinkles / fibre striations / brushing streaks */
  double pore_density;         /* pores per texel^2 (leather) */
  double pore_radius_texel, pore_depth_texel;  /* brushed: radius = streak spacing */
  int dir_a, dir_b;            /* brushing direction (integer, keeps the field periodic) */
  double albedo_rgb[3];        /* diffuse albedo (warp colour for weaves) */
  double albedo2_rgb[3];       /* weft colour / tarnish colour */
  double albedo_var;           /* relative low-frequency mottling */
  double cavity_dark;          /* albedo factor at the deepest point, 1 = none */
  double f0_rgb[3];            /* Fresnel reflectance at normal incidence */
  double alpha_u, alpha_v;     /* GGX roughness along / across the tangent */
  double alpha_var;            /* relative spatial variation of alpha */
  double alpha_cavity;         /* alpha factor at the deepest point */
  double spec_weight;          /* 1 normally; 0 disables the specular lobe */
  double on_sigma_deg;         /* Oren-Nayar roughness; 0 = Lambert */
  double penumbra_deg;         /* half-width of the shadow penumbra (LED size, SSS) */
  double interrefl;            /* scale of the one-bounce term, 0..1 */
  double floor_irr;            /* stray-light irradiance (LED = 1) */
} btf_sim_params_t;

int btf_sim_params_draw(const char *cls, uint64_t seed, btf_sim_params_t *p,
                        btf_error_t *err);

typedef struct btf_sim_material btf_sim_material_t;

/* Builds relief and attribute maps for rig (copied). Shadow tables are
 * computed lazily per rotation (all rotations are kept when they fit in
 * 512 MiB, else the least recently used are dropped). *out owned by caller. */
int btf_sim_material_new(const btf_rig_t *rig, const char *cls, uint64_t seed,
                         btf_sim_material_t **out, btf_error_t *err);
int btf_sim_material_new_params(const btf_rig_t *rig, const btf_sim_params_t *p,
                                btf_sim_material_t **out, btf_error_t *err);
const btf_sim_params_t *btf_sim_material_params(const btf_sim_material_t *m);
/* Renders view (rot, cam) into block (n_led x n_tx floats, rows = LED, as
 * btf_data_view). Thread-safe: several threads may render views of one
 * material. Returns 0, BTF_ERANGE or BTF_ENOMEM (block untouched then). */
int btf_sim_render_view(btf_sim_material_t *m, int rot, int cam, float *block);
/* Parameters and sampling settings as a JSON object text; caller frees. */
char *btf_sim_material_json(const btf_sim_material_t *m);
void btf_sim_material_free(btf_sim_material_t *m);

/* Worker threads for the whole-BTF renderers: 0 = automatic (BTF_SIM_THREADS
 * or the number of online CPUs). Results do not depend on it. */
void btf_sim_set_threads(int n);

/* Whole BTF in memory (tiny/small): allocates *out (btf_data_alloc), names it
 * "{cls}-{seed:016x}" and sets provenance_json. */
int btf_sim_render(const btf_rig_t *rig, const char *cls, uint64_t seed,
                   btf_data_t *out, btf_error_t *err);
int btf_sim_render_params(const btf_rig_t *rig, const btf_sim_params_t *p,
                          btf_data_t *out, btf_error_t *err);

/* Writes outdir/{cls}-{NN}.btf.d for every class (cls NULL) or one, count
 * samples each (<= 0: the class default), streaming view by view through
 * btf_store_* (pixel: BTF_PIXEL_HALF or BTF_PIXEL_FLOAT). Progress on stderr. */
int btf_sim_synth_db(const char *outdir, const btf_rig_t *rig, const char *cls,
                     int count, uint64_t seed, int pixel, btf_error_t *err);


/* ==== rig physics: camera noise, exposure planning, timing, frames =========
 * sim/camera.c, sim/timing.c, sim/frame.c; the parameter records and their
 * defaults are in core/physics.h; docs/rig-model.md derives the numbers. */
#include "core/physics.h"

/* Random numbers: xoshiro256** (Blackman & Vigna) seeded through splitmix64.
 * Normal deviates by Box-Muller (both values used in turn); Poisson by
 * sequential inversion for mean < 10 and by Hoermann's PTRS (transformed
 * rejection with squeeze, 1993) above, which is exact, not an approximation.
 * Same seed, same sequence, on every machine. */
typedef struct btf_sim_rng {
  uint64_t s[4];
  double spare;
  int has_spare;
} btf_sim_rng_t;
void btf_sim_rng_seed(btf_sim_rng_t *r, uint64_t seed);
double btf_sim_rng_u01(btf_sim_rng_t *r);       /* [0, 1), 53 bits */
double btf_sim_rng_normal(btf_sim_rng_t *r);
double btf_sim_rng_poisson(btf_sim_rng_t *r, double mean); /* mean >= 0 */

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

/* One exposure of n pixels: radiance[i] is the true radiance (the sum over
 * lit LEDs of drive x BTF entry, so at full drive the BTF's unit). Writes
 * dn[i] and, if sat is non-NULL, sat[i] = 1 where the well clipped or the
 * DN reached btf_cam_sat_dn. rng NULL: noise-free (the mean electrons,
 * clipped and quantised). Negative or non-finite radiance is BTF_EINVAL. */
int btf_cam_expose(const btf_cam_model_t *c, const float *radiance, size_t n,
                   double exposure_s, btf_sim_rng_t *rng, uint16_t *dn, uint8_t *sat,
                   btf_error_t *err);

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

/* Auto exposure (sim/exposure.c; options btf_expo_opts_t in physics.h):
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
 * with the stage motion and the first exposure set (sim/timing.c): per step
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

/* One sample rendered through the camera: view(s) of rotation rot (cam < 0:
 * every camera) under LED drive levels drive[n_led] in [0, 1] (at most
 * 1 = full drive, the BTF's unit irradiance), for each exposure. Noise of
 * camera c comes from seed mixed with c, so one camera rendered alone gives
 * the same frames as in an all-camera call. Arrays are [cam][exp][n_tx]
 * (raw, sat) and [cam][n_tx] (truth, radiance, variance, flags), cameras in
 * index order (n_cam = 1 when one camera was asked for). rig_time_s: the
 * step's duration without turntable move or homing (LED switch and settle,
 * then the frames; tm NULL: 0), frame_start_s its exposures' start times
 * within it. seed 0 is a seed like any other; noise-free when
 * noise_free is set. Free with btf_sim_frame_free. */
typedef struct btf_sim_frame {
  int n_cam, n_exp;
  size_t n_tx;
  double exposure_s[BTF_CAM_MAX_BRACKET];
  uint16_t *raw;
  uint8_t *sat;
  float *truth;
  float *radiance, *variance;
  uint8_t *flags;
  double rig_time_s;
  double frame_start_s[BTF_CAM_MAX_BRACKET]; /* exposure k starts here, from step start */
} btf_sim_frame_t;
int btf_sim_frame(btf_sim_material_t *m, int rot, int cam, const float *drive, int n_exp,
                  const double *exposures_s, const btf_cam_model_t *cm,
                  const btf_timing_t *tm, uint64_t seed, int noise_free,
                  btf_sim_frame_t *out, btf_error_t *err);
/* The same from a stored BTF: views[c] is camera c's block of rotation rot
 * (n_led x n_tx, as btf_store_read_view gives it; only the cameras asked
 * for are read). Same seed and drive: the same frames as btf_sim_frame of
 * a material whose render gives those blocks. */
int btf_sim_frame_views(const btf_rig_t *rig, const float *const *views, int rot, int cam,
                        const float *drive, int n_exp, const double *exposures_s,
                        const btf_cam_model_t *cm, const btf_timing_t *tm, uint64_t seed,
                        int noise_free, btf_sim_frame_t *out, btf_error_t *err);
void btf_sim_frame_free(btf_sim_frame_t *f);

#endif
