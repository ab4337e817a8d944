/* camera.c — the camera model's deterministic half (model.h): the checks,
 * the saturation level, expected DN, variance and SNR, and exposure bracket
 * planning. The random half (btf_cam_expose: photon, dark and read noise) is
 * sim/camera.c's.
 *
 * Model (per pixel, per exposure t, radiance L at full LED drive):
 *   e  ~ Poisson((scale L + dark) t), clipped at full_well     photo + dark
 *   e' = e + N(0, read^2)                                        read noise
 *   dn = clamp(round(e' / gain + black), 0, 2^bits - 1)          ADC
 * so, away from the clips, E[dn] = black + (scale L + dark) t / gain and
 * Var[dn] = ((scale L + dark) t + read^2) / gain^2 + 1/12 (uniform
 * quantisation). docs/rig-model.md derives the numbers.
 */
#include "model/model.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

int btf_cam_check(const btf_cam_model_t *c, btf_error_t *err)
{
  if (!c) return btf_error_set(err, BTF_EINVAL, "camera: no model");
#define NEED(cond, what)                                                                \
  if (!(cond)) return btf_error_set(err, BTF_EINVAL, "camera: %s", what)
  NEED(c->bit_depth >= 8 && c->bit_depth <= 16, "bit_depth must be 8..16");
  NEED(c->full_well_e > 0 && isfinite(c->full_well_e), "full_well_e must be > 0");
  NEED(c->read_noise_e >= 0 && isfinite(c->read_noise_e), "read_noise_e must be >= 0");
  NEED(c->gain_e_per_dn > 0 && isfinite(c->gain_e_per_dn), "gain_e_per_dn must be > 0");
  NEED(c->black_dn >= 0 && c->black_dn < btf_cam_max_dn(c) / 2.0, "black_dn out of range");
  NEED(c->dark_e_per_s >= 0 && isfinite(c->dark_e_per_s), "dark_e_per_s must be >= 0");
  NEED(c->scale_e_per_s > 0 && isfinite(c->scale_e_per_s), "scale_e_per_s must be > 0");
  NEED(c->linear_frac > 0 && c->linear_frac <= 1, "linear_frac must be in (0, 1]");
  NEED(c->min_exposure_s > 0 && c->max_exposure_s >= c->min_exposure_s &&
           isfinite(c->max_exposure_s),
       "need 0 < min_exposure_s <= max_exposure_s");
#undef NEED
  return 0;
}

double btf_cam_sat_dn(const btf_cam_model_t *c)
{
  double lin = c->black_dn + c->linear_frac * c->full_well_e / c->gain_e_per_dn;
  return fmin(lin, btf_cam_max_dn(c));
}

void btf_cam_hdr_noise(const btf_cam_model_t *c, btf_hdr_noise_t *o)
{
  o->gain_e_per_dn = c->gain_e_per_dn;
  o->read_noise_e = c->read_noise_e;
  o->black_dn = c->black_dn;
  o->dark_e_per_s = c->dark_e_per_s;
  o->scale_e_per_s = c->scale_e_per_s;
  o->sat_dn = btf_cam_sat_dn(c);
  /* A sample predicted below one read-noise sigma adds almost no weight
   * and only brings the clipped-at-zero tail in. */
  o->min_signal_e = c->read_noise_e;
  o->min_snr = 3; /* a zero pixel passes as valid with p = 0.13% */
}

double btf_cam_mean_dn(const btf_cam_model_t *c, double L, double t)
{
  return c->black_dn + (c->scale_e_per_s * L + c->dark_e_per_s) * t / c->gain_e_per_dn;
}

double btf_cam_var_dn(const btf_cam_model_t *c, double L, double t)
{
  double g = c->gain_e_per_dn;
  return ((c->scale_e_per_s * L + c->dark_e_per_s) * t + c->read_noise_e * c->read_noise_e) /
             (g * g) +
         1.0 / 12;
}

double btf_cam_snr(const btf_cam_model_t *c, double L, double t)
{
  double g = c->gain_e_per_dn, sig = c->scale_e_per_s * L * t;
  double var = sig + c->dark_e_per_s * t + c->read_noise_e * c->read_noise_e + g * g / 12;
  return sig / sqrt(var);
}

/* Exposure at which radiance L reaches single-exposure SNR snr: the
 * positive root of (sL t)^2 = snr^2 ((sL + d) t + r^2 + g^2/12). */
static double t_for_snr(const btf_cam_model_t *c, double L, double snr)
{
  double g = c->gain_e_per_dn, sl = c->scale_e_per_s * L;
  double A = sl * sl, B = snr * snr * (sl + c->dark_e_per_s);
  double C = snr * snr * (c->read_noise_e * c->read_noise_e + g * g / 12);
  return (B + sqrt(B * B + 4 * A * C)) / (2 * A);
}

int btf_cam_plan_bracket(const btf_cam_model_t *c, double radiance_max, double radiance_low,
                         double snr_target, int max_n, btf_cam_bracket_t *out,
                         btf_error_t *err)
{
  int rc = btf_cam_check(c, err);
  if (rc) return rc;
  if (!out) return btf_error_set(err, BTF_EINVAL, "bracket: no output");
  if (!(radiance_max > 0) || !(radiance_low > 0) || radiance_low > radiance_max ||
      !isfinite(radiance_max))
    return btf_error_set(err, BTF_EINVAL,
                         "bracket: need 0 < radiance_low (%g) <= radiance_max (%g)",
                         radiance_low, radiance_max);
  if (!(snr_target > 0) || !isfinite(snr_target))
    return btf_error_set(err, BTF_EINVAL, "bracket: snr_target %g is not > 0", snr_target);
  if (max_n < 1 || max_n > BTF_CAM_MAX_BRACKET)
    return btf_error_set(err, BTF_EINVAL, "bracket: max_n %d not in 1..%d", max_n,
                         BTF_CAM_MAX_BRACKET);
  memset(out, 0, sizeof *out);
  const double usable_e = 0.8 * c->linear_frac * c->full_well_e;
  double t1 = usable_e / (c->scale_e_per_s * radiance_max);
  t1 = fmin(fmax(t1, c->min_exposure_s), c->max_exposure_s);
  double t_low = t_for_snr(c, radiance_low, snr_target);
  if (t_low > c->max_exposure_s) {
    t_low = c->max_exposure_s;
    out->capped = 1;
  }
  int n = 1;
  double ratio = 1;
  if (t_low > t1 * (1 + 1e-12)) {
    /* Continuity: the radiance that fills usable_e in exposure k+1 must
     * reach snr_target in exposure k; read-noise-limited electron count. */
    double g = c->gain_e_per_dn, s2 = snr_target * snr_target;
    double e_need =
        (s2 + sqrt(s2 * s2 + 4 * s2 * (c->read_noise_e * c->read_noise_e + g * g / 12))) / 2;
    double r_max = usable_e / e_need;
    if (r_max <= 1) r_max = 1 + 1e-9; /* target beyond the well: no overlap possible */
    n = 1 + (int)ceil(log(t_low / t1) / log(r_max) - 1e-9);
    if (n > max_n) {
      n = max_n;
      out->gap = 1;
    }
    /* max_n = 1 with a range to cover keeps t1: no saturation beats SNR. */
    ratio = n > 1 ? pow(t_low / t1, 1.0 / (n - 1)) : 1;
  }
  out->n = n;
  for (int k = 0; k < n; k++) out->exposure_s[k] = t1 * pow(ratio, k);
  if (n > 1) out->exposure_s[n - 1] = t_low; /* exact end, not pow's rounding */
  out->snr_low = btf_cam_snr(c, radiance_low, out->exposure_s[n - 1]);
  return 0;
}

int btf_cam_brightness(const float *v, size_t n, double low_frac, double *max_out,
                       double *low_out, btf_error_t *err)
{
  if (!v || n == 0 || !max_out || !low_out)
    return btf_error_set(err, BTF_EINVAL, "brightness: no values");
  if (!(low_frac >= 0 && low_frac <= 1))
    return btf_error_set(err, BTF_EINVAL, "brightness: low_frac %g not in [0, 1]", low_frac);
  float *a = malloc(n * sizeof *a);
  if (!a) return btf_error_set(err, BTF_ENOMEM, "brightness: out of memory");
  double mx = -INFINITY;
  for (size_t i = 0; i < n; i++) {
    float x = v[i];
    if (!isfinite(x)) {
      free(a);
      return btf_error_set(err, BTF_EINVAL, "brightness: value %zu is not finite", i);
    }
    a[i] = x;
    mx = fmax(mx, x);
  }
  size_t k = (size_t)floor(low_frac * (double)(n - 1));
  double lo = btf_kth_f(a, n, k);
  free(a);
  if (!(mx > 0)) return btf_error_set(err, BTF_EINVAL, "brightness: no positive value");
  *max_out = mx;
  *low_out = fmax(lo, mx * 1e-6);
  return 0;
}
