/* physics.h — parameter records of the rig physics: the camera and the
 * timing model (types and built-in defaults only, no code to link).
 *
 * In model/, below every module but core, because the rig's model is read by
 * config/ (the [camera] and [timing] sections of a rig file), planned with by
 * patterns/ and sim/, and run by the drivers and the daemon; the code that
 * uses these records (brackets, timing) is model.h's, the noise sim/'s. The built-in defaults here
 * are what the shipped config/rigs/NAME.ini files state; tests/tools/test-config.c
 * holds the files to them. docs/rig-model.md says where every number comes
 * from and shows the arithmetic of the one-day dense protocol.
 *
 * Units are in the names: _e electrons, _dn digital numbers, _s seconds,
 * _deg degrees. Radiance is the BTF's unit (radiance per unit LED irradiance,
 * sim.h), at full LED drive.
 */
#ifndef BTF_MODEL_PHYSICS_H
#define BTF_MODEL_PHYSICS_H

/* Camera (one of the 11; all are alike). A pixel collects
 *   mean_e = (scale_e_per_s * radiance + dark_e_per_s) * exposure_s
 * photo-electrons (Poisson), clipped at full_well_e, plus Gaussian read noise
 * read_noise_e; DN = round(e / gain_e_per_dn + black_dn) clamped to
 * [0, 2^bit_depth - 1]. linear_frac is the fraction of the full well that is
 * trusted as linear: the HDR merge treats DN at or above
 * black + linear_frac * full_well / gain as saturated. */
typedef struct btf_cam_model {
  double full_well_e;
  double read_noise_e;        /* rms */
  double gain_e_per_dn;
  int bit_depth;
  double black_dn;            /* offset, so read noise is not clipped at 0 */
  double dark_e_per_s;
  double scale_e_per_s;       /* QE x optics x LED: e-/s per unit radiance, full drive */
  double linear_frac;
  double min_exposure_s, max_exposure_s;
} btf_cam_model_t;

/* Rig timing. One frame (all cameras expose together, one trigger):
 *   trigger_s + exposure_s + readout_s,  plus exposure_set_s when the
 * exposure differs from the previous frame's (GenICam writes to every
 * camera). One step: LED pattern apply (led_switch_s) and settling
 * (led_settle_s), a turntable move when the rotation changes (trapezoidal
 * profile with rot_speed_deg_s, rot_accel_deg_s2, then rot_settle_s), then
 * its frames. A schedule starts with homing (home_s), which leaves the
 * table at 0 deg. */
typedef struct btf_timing {
  double trigger_s;
  double readout_s;
  double exposure_set_s;
  double led_switch_s;
  double led_settle_s;
  double rot_speed_deg_s;
  double rot_accel_deg_s2;
  double rot_settle_s;
  double home_s;
} btf_timing_t;

/* Built-in defaults (docs/rig-model.md). */
static inline btf_cam_model_t btf_cam_model_default(void)
{
  btf_cam_model_t c = {
    .full_well_e = 20000, .read_noise_e = 7, .gain_e_per_dn = 5, .bit_depth = 12,
    .black_dn = 64, .dark_e_per_s = 10, .scale_e_per_s = 15000, .linear_frac = 0.95,
    .min_exposure_s = 50e-6, .max_exposure_s = 30,
  };
  return c;
}

static inline btf_timing_t btf_timing_default(void)
{
  btf_timing_t t = {
    .trigger_s = 0.010, .readout_s = 0.080, .exposure_set_s = 0.150,
    .led_switch_s = 0.050, .led_settle_s = 1.5,
    .rot_speed_deg_s = 10, .rot_accel_deg_s2 = 10, .rot_settle_s = 1.0, .home_s = 30,
  };
  return t;
}

/* Auto exposure (model/exposure.c, model.h's btf_expo_*): how a step's bracket
 * is planned from the predicted brightness and the metered gains, and when
 * a saturated step is retaken. One record for btfd's executor, `btf
 * simulate`, `btf plan` and `btf eval`, so they plan alike. */
typedef struct btf_expo_opts {
  double snr_target;          /* SNR of the low quantile in the longest exposure */
  double low_frac;            /* the low quantile (of a step's images) */
  int max_bracket;            /* planned exposures per step, 1..8 */
  int meter;                  /* 1: scale predictions by gains metered on the frames taken */
  double sat_tol;             /* fraction of a step's entries that may stay saturated */
  double retake_factor;       /* a retake's exposure: the shortest so far / this */
  int max_exp;                /* exposures a step may reach with retakes, 1..16 */
} btf_expo_opts_t;

static inline btf_expo_opts_t btf_expo_opts_default(void)
{
  btf_expo_opts_t o = {
    .snr_target = 20, .low_frac = 0.01, .max_bracket = 8, .meter = 1,
    .sat_tol = 1e-4, .retake_factor = 8, .max_exp = 16,
  };
  return o;
}

#endif
