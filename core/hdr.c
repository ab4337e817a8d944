/* hdr.c — inverse-variance merge of an exposure bracket (core.h).
 *
 * Model: sample k of a pixel holds dn_k = round(e_k / g + black) with
 * e_k ~ Poisson((s L + d) t_k) + N(0, r^2), s = scale_e_per_s, d = dark.
 * Its unbiased radiance estimate is L_k = ((dn_k - black) g - d t_k) / (s t_k)
 * and its variance, in radiance^2,
 *   v_k(L) = (s L t_k + d t_k + r^2 + g^2 / 12) / (s t_k)^2.
 * The weights 1 / v_k are evaluated at the pooled L, never at L_k: weights
 * from a sample's own value favour samples that came out low and bias the
 * mean down. Two passes (start from the longest unsaturated sample, which
 * has the most electrons) are enough: the weights depend on L only through
 * the shot term, so a second refinement changes the estimate by far less
 * than its standard deviation.
 *
 * Invariants: noise-free integral input (e_k / g integer) gives L exactly
 * (every L_k is L, so any weights do); the result is finite for every pixel;
 * a pixel that carries no information is flagged, never silently returned
 * as a plausible number. Computation in double, output float.
 */
#include "core/core.h"

#include <math.h>

int btf_hdr_merge(const btf_hdr_noise_t *nz, int n_exp, const double *exposure_s,
                  const uint16_t *raw, size_t n_px, float *radiance, float *variance,
                  uint8_t *flags, btf_error_t *err)
{
  if (!nz || !exposure_s || !raw || !radiance || n_exp < 1)
    return btf_error_set(err, BTF_EINVAL, "hdr merge: missing argument or empty bracket");
  if (!(nz->gain_e_per_dn > 0) || !(nz->scale_e_per_s > 0) || !(nz->read_noise_e >= 0) ||
      !(nz->dark_e_per_s >= 0) || !isfinite(nz->black_dn) || !(nz->sat_dn > nz->black_dn) ||
      !(nz->min_signal_e >= 0) || !(nz->min_snr >= 0))
    return btf_error_set(err, BTF_EINVAL, "hdr merge: bad noise parameters");
  int k_min = 0;
  for (int k = 0; k < n_exp; k++) {
    if (!(exposure_s[k] > 0) || !isfinite(exposure_s[k]))
      return btf_error_set(err, BTF_EINVAL, "hdr merge: exposure %d = %g s is not > 0", k,
                           exposure_s[k]);
    if (exposure_s[k] < exposure_s[k_min]) k_min = k;
  }
  const double g = nz->gain_e_per_dn, s = nz->scale_e_per_s, d = nz->dark_e_per_s;
  const double floor_var_e = nz->read_noise_e * nz->read_noise_e + g * g / 12.0;
  for (size_t i = 0; i < n_px; i++) {
    /* The longest unsaturated sample seeds the estimate and is never
     * dropped as near-zero. */
    int best = -1;
    for (int k = 0; k < n_exp; k++) {
      if (raw[(size_t)k * n_px + i] >= nz->sat_dn) continue;
      if (best < 0 || exposure_s[k] > exposure_s[best]) best = k;
    }
    if (best < 0) {
      double t = exposure_s[k_min];
      radiance[i] = (float)(((nz->sat_dn - nz->black_dn) * g - d * t) / (s * t));
      if (variance) variance[i] = INFINITY;
      if (flags) flags[i] = BTF_HDR_SATURATED;
      continue;
    }
    double tb = exposure_s[best];
    double L = ((raw[(size_t)best * n_px + i] - nz->black_dn) * g - d * tb) / (s * tb);
    double wsum = 0;
    for (int pass = 0; pass < 2; pass++) {
      double num = 0;
      wsum = 0;
      for (int k = 0; k < n_exp; k++) {
        double dn = raw[(size_t)k * n_px + i];
        if (dn >= nz->sat_dn) continue;
        double t = exposure_s[k];
        double sig_e = fmax(s * L * t, 0);
        if (k != best && sig_e < nz->min_signal_e) continue;
        double v = (sig_e + d * t + floor_var_e) / (s * t * s * t);
        double Lk = ((dn - nz->black_dn) * g - d * t) / (s * t);
        num += Lk / v;
        wsum += 1 / v;
      }
      L = num / wsum;
    }
    double var = 1 / wsum;
    radiance[i] = (float)L;
    if (variance) variance[i] = (float)var;
    if (flags) flags[i] = L < nz->min_snr * sqrt(var) ? BTF_HDR_DARK : BTF_HDR_OK;
  }
  return 0;
}

double btf_hdr_zero_sd(const btf_hdr_noise_t *nz, int n_exp, const double *exposure_s)
{
  if (!nz || !exposure_s || n_exp < 1 || !(nz->scale_e_per_s > 0)) return NAN;
  double t = 0;
  for (int k = 0; k < n_exp; k++)
    if (exposure_s[k] > t) t = exposure_s[k];
  if (!(t > 0) || !isfinite(t)) return NAN;
  const double g = nz->gain_e_per_dn;
  const double v = nz->dark_e_per_s * t + nz->read_noise_e * nz->read_noise_e + g * g / 12.0;
  return sqrt(v) / (nz->scale_e_per_s * t);
}
