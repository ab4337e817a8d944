/* camera.c — the camera's noise (sim.h): random numbers and one simulated
 * exposure. The model's deterministic half (expected DN, SNR, brackets) is
 * model/camera.c's.
 *
 * Model (per pixel, per exposure t, radiance L at full LED drive):
 *   e  ~ Poisson((scale L + dark) t), clipped at full_well     photo + dark
 *   e' = e + N(0, read^2)                                        read noise
 *   dn = clamp(round(e' / gain + black), 0, 2^bits - 1)          ADC
 * so, away from the clips, E[dn] = black + (scale L + dark) t / gain and
 * Var[dn] = ((scale L + dark) t + read^2) / gain^2 + 1/12 (uniform
 * quantisation). A pixel is flagged saturated when the well clipped or the
 * DN reached btf_cam_sat_dn (end of the trusted linear range).
 *
 * Random numbers: xoshiro256** seeded by splitmix64; Box-Muller normals;
 * Poisson by inversion (mean < 10) or PTRS (Hoermann 1993, "The transformed
 * rejection method for generating Poisson random variables", the variant
 * numpy uses), exact at every mean. Invariant: output is a pure function of
 * (model, radiance, exposure, rng state); pixels are drawn in index order.
 */
#include "sim/sim.h"
#include "sim/sim-private.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

void btf_sim_rng_seed(btf_sim_rng_t *r, uint64_t seed)
{
  btf_sim__xoshiro_seed(r->s, seed);
  r->has_spare = 0;
  r->spare = 0;
}

double btf_sim_rng_u01(btf_sim_rng_t *r) { return btf_sim__xoshiro_u01(r->s); }

double btf_sim_rng_normal(btf_sim_rng_t *r)
{
  if (r->has_spare) {
    r->has_spare = 0;
    return r->spare;
  }
  double u1 = 1.0 - btf_sim_rng_u01(r); /* (0, 1]: log stays finite */
  double u2 = btf_sim_rng_u01(r);
  double rad = sqrt(-2 * log(u1));
  r->spare = rad * sin(2 * M_PI * u2);
  r->has_spare = 1;
  return rad * cos(2 * M_PI * u2);
}

double btf_sim_rng_poisson(btf_sim_rng_t *r, double mu)
{
  if (!(mu > 0)) return 0;
  if (mu < 10) {
    /* Inversion: walk the CDF from 0; expected mu + 1 steps. */
    double u = btf_sim_rng_u01(r), p = exp(-mu), cdf = p;
    int k = 0;
    while (u > cdf && k < 1000) {
      k++;
      p *= mu / k;
      cdf += p;
    }
    return k;
  }
  const double smu = sqrt(mu), b = 0.931 + 2.53 * smu, a = -0.059 + 0.02483 * b;
  const double inv_alpha = 1.1239 + 1.1328 / (b - 3.4), vr = 0.9277 - 3.6224 / (b - 2);
  const double log_mu = log(mu);
  for (;;) {
    double U = btf_sim_rng_u01(r) - 0.5, V = btf_sim_rng_u01(r);
    double us = 0.5 - fabs(U);
    double k = floor((2 * a / us + b) * U + mu + 0.43);
    if (us >= 0.07 && V <= vr) return k;
    if (k < 0 || (us < 0.013 && V > us)) continue;
    /* lgamma_r: plain lgamma writes the global signgam, a data race once
     * several cameras expose on their own threads (the sim rig does). */
    int sign;
    if (log(V) + log(inv_alpha) - log(a / (us * us) + b) <=
        -mu + k * log_mu - lgamma_r(k + 1, &sign))
      return k;
  }
}

int btf_cam_expose(const btf_cam_model_t *c, const float *radiance, size_t n,
                   double exposure_s, btf_sim_rng_t *rng, uint16_t *dn, uint8_t *sat,
                   btf_error_t *err)
{
  int rc = btf_cam_check(c, err);
  if (rc) return rc;
  if (!(exposure_s > 0) || !isfinite(exposure_s))
    return btf_error_set(err, BTF_EINVAL, "camera: exposure %g s is not > 0", exposure_s);
  const double max_dn = btf_cam_max_dn(c), sat_dn = btf_cam_sat_dn(c);
  for (size_t i = 0; i < n; i++) {
    double L = radiance[i];
    if (!(L >= 0) || !isfinite(L))
      return btf_error_set(err, BTF_EINVAL, "camera: radiance[%zu] = %g is not >= 0", i, L);
    double mean_e = (c->scale_e_per_s * L + c->dark_e_per_s) * exposure_s;
    double e = rng ? btf_sim_rng_poisson(rng, mean_e) : mean_e;
    int clipped = e >= c->full_well_e;
    if (clipped) e = c->full_well_e;
    if (rng) e += c->read_noise_e * btf_sim_rng_normal(rng);
    double v = floor(e / c->gain_e_per_dn + c->black_dn + 0.5);
    v = fmin(fmax(v, 0), max_dn);
    dn[i] = (uint16_t)v;
    if (sat) sat[i] = (uint8_t)(clipped || v >= sat_dn);
  }
  return 0;
}
