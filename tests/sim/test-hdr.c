/* test-hdr.c — core's HDR merge: exact on noise-free integral brackets,
 * unbiased with the predicted variance on noisy brackets from the camera
 * model (the z-scores of the merged radiance have mean 0 and rms 1), and
 * all-saturated / all-dark pixels flagged as documented. */
#include "sim/sim.h"
#include "tests/check.h"

#include <stdlib.h>
#include <string.h>

static void test_exact(void)
{
  /* scale 1000 e-/s, gain 5: dn = 64 + 200 L t, integral for L = n/2 and
   * t in {0.01, 0.1, 1}, so every sample's estimate is L exactly. */
  btf_hdr_noise_t nz = {.gain_e_per_dn = 5, .read_noise_e = 7, .black_dn = 64,
                        .dark_e_per_s = 0, .scale_e_per_s = 1000, .sat_dn = 4000,
                        .min_signal_e = 7, .min_snr = 3};
  const double t[3] = {0.01, 0.1, 1};
  enum { NP = 60 };
  uint16_t raw[3 * NP];
  double Ltrue[NP];
  for (int i = 0; i < NP; i++) {
    Ltrue[i] = 0.5 * ((i + 1) * (i + 1));
    for (int k = 0; k < 3; k++) {
      double dn = 64 + 200 * Ltrue[i] * t[k];
      raw[k * NP + i] = (uint16_t)(dn > 65535 ? 65535 : dn);
    }
  }
  float L[NP], v[NP];
  uint8_t f[NP];
  CHECK(btf_hdr_merge(&nz, 3, t, raw, NP, L, v, f, NULL) == 0);
  for (int i = 0; i < NP; i++) {
    /* Large L saturates t = 1 and 0.1 first; t = 0.01 stays below
     * sat_dn = 4000 up to L = 19.68. */
    if (64 + 200 * Ltrue[i] * 0.01 >= 4000) {
      CHECK(f[i] == BTF_HDR_SATURATED && isinf(v[i]) && L[i] <= Ltrue[i]);
      CHECK_NEAR(L[i], (4000 - 64) * 5 / (1000 * 0.01), 1e-6);
    } else {
      CHECK_MSG(f[i] == BTF_HDR_OK, "pixel %d flag %d", i, f[i]);
      CHECK_MSG(fabs(L[i] - Ltrue[i]) <= 1e-6 * Ltrue[i], "%d: %g vs %g", i, L[i], Ltrue[i]);
    }
  }
  /* The variance of a pixel seen in all three: 1 / sum of 1/v_k at L. */
  int i = 0; /* L = 0.5: 5 e- in t=0.01 (near zero, dropped), 50 in 0.1, 500 in 1 */
  double vv = 0;
  for (int k = 1; k < 3; k++) {
    double st = 1000 * t[k];
    vv += st * st / (1000 * 0.5 * t[k] + 49 + 25 / 12.0);
  }
  CHECK_NEAR(v[i], 1 / vv, 1e-5);
  /* Refusals. */
  double tb[2] = {1, 0};
  CHECK(btf_hdr_merge(&nz, 2, tb, raw, NP, L, v, f, NULL) == BTF_EINVAL);
  btf_hdr_noise_t bad = nz;
  bad.gain_e_per_dn = 0;
  CHECK(btf_hdr_merge(&bad, 3, t, raw, NP, L, v, f, NULL) == BTF_EINVAL);
}

static void test_noisy(void)
{
  btf_cam_model_t c = btf_cam_model_default();
  btf_hdr_noise_t nz;
  btf_cam_hdr_noise(&c, &nz);
  btf_cam_bracket_t b;
  CHECK(btf_cam_plan_bracket(&c, 2, 1e-3, 20, 8, &b, NULL) == 0);
  enum { NP = 50000 };
  float *Lt = malloc(NP * sizeof *Lt), *L = malloc(NP * sizeof *L), *v = malloc(NP * sizeof *v);
  uint16_t *raw = malloc((size_t)b.n * NP * sizeof *raw);
  uint8_t *f = malloc(NP);
  btf_sim_rng_t r;
  btf_sim_rng_seed(&r, 2024);
  /* Log-uniform over the planned range [1e-3, 2]. */
  for (int i = 0; i < NP; i++) Lt[i] = (float)(1e-3 * pow(2e3, btf_sim_rng_u01(&r)));
  for (int k = 0; k < b.n; k++)
    CHECK(btf_cam_expose(&c, Lt, NP, b.exposure_s[k], &r, raw + (size_t)k * NP, NULL, NULL) == 0);
  CHECK(btf_hdr_merge(&nz, b.n, b.exposure_s, raw, NP, L, v, f, NULL) == 0);
  double sz = 0, sz2 = 0, worst_rel = 0;
  int nflag = 0;
  for (int i = 0; i < NP; i++) {
    nflag += f[i] != BTF_HDR_OK;
    double z = (L[i] - Lt[i]) / sqrt(v[i]);
    sz += z;
    sz2 += z * z;
    worst_rel = fmax(worst_rel, sqrt(v[i]) / Lt[i]);
  }
  double mz = sz / NP, rz = sqrt(sz2 / NP);
  fprintf(stderr, "noisy bracket (%d exposures): z mean %.4f rms %.4f, worst sd/L %.4f\n", b.n,
          mz, rz, worst_rel);
  CHECK(nflag == 0);
  /* A small negative bias (-0.017 sd measured) is real: samples that
   * noise pushes over sat_dn are dropped, so near the linear limit the kept
   * ones lean low. 0.03 sd bounds it; a wrong weight or offset is >> that. */
  CHECK_MSG(fabs(mz) < 0.03, "z mean %g", mz);
  CHECK_MSG(fabs(rz - 1) < 0.05, "z rms %g", rz);
  /* The plan's promise: SNR >= ~15 everywhere (the capped dark end). */
  CHECK(worst_rel < 1 / 12.0);

  /* Properties of a weighted mean, per pixel: the merged radiance lies
   * between the used samples' estimates, and its variance is no larger than
   * the best single used sample's (evaluated at the same L). */
  int between = 1, no_worse = 1;
  for (int i = 0; i < NP; i++) {
    double lo = INFINITY, hi = -INFINITY, vbest = INFINITY;
    for (int k = 0; k < b.n; k++) {
      double dn = raw[(size_t)k * NP + i], t = b.exposure_s[k];
      if (dn >= nz.sat_dn) continue;
      double sig = fmax(nz.scale_e_per_s * L[i] * t, 0);
      double Lk = ((dn - nz.black_dn) * nz.gain_e_per_dn - nz.dark_e_per_s * t) / (nz.scale_e_per_s * t);
      double vk = (sig + nz.dark_e_per_s * t + nz.read_noise_e * nz.read_noise_e +
                   nz.gain_e_per_dn * nz.gain_e_per_dn / 12) / pow(nz.scale_e_per_s * t, 2);
      lo = fmin(lo, Lk);
      hi = fmax(hi, Lk);
      vbest = fmin(vbest, vk);
    }
    between &= L[i] >= lo - 1e-6 * fabs(lo) - 1e-9 && L[i] <= hi + 1e-6 * fabs(hi) + 1e-9;
    no_worse &= v[i] <= vbest * (1 + 1e-5);
  }
  CHECK(between);
  CHECK(no_worse);

  /* All saturated and all dark. */
  for (int i = 0; i < NP; i++) Lt[i] = i % 2 ? 1e4f : 0.0f;
  for (int k = 0; k < b.n; k++)
    CHECK(btf_cam_expose(&c, Lt, NP, b.exposure_s[k], &r, raw + (size_t)k * NP, NULL, NULL) == 0);
  CHECK(btf_hdr_merge(&nz, b.n, b.exposure_s, raw, NP, L, v, f, NULL) == 0);
  int sat_ok = 1, dark_flagged = 0, nan_any = 0;
  double bound = (btf_cam_sat_dn(&c) - c.black_dn) * c.gain_e_per_dn / (c.scale_e_per_s * b.exposure_s[0]);
  for (int i = 0; i < NP; i++) {
    nan_any |= !isfinite(L[i]);
    if (i % 2)
      sat_ok &= f[i] == BTF_HDR_SATURATED && isinf(v[i]) && L[i] < 1e4f &&
                fabs(L[i] - bound) < 1e-3 * bound;
    else
      dark_flagged += f[i] == BTF_HDR_DARK;
  }
  CHECK(sat_ok);
  CHECK(!nan_any);
  /* min_snr = 3: a zero pixel passes as valid with p = 0.13% (one-sided). */
  CHECK_MSG(dark_flagged >= 0.995 * NP / 2, "dark flagged %d of %d", dark_flagged, NP / 2);
  free(Lt);
  free(L);
  free(v);
  free(raw);
  free(f);
}

/* btf_hdr_zero_sd against the merge itself: the empirical SD of the merged
 * radiance of pixels at zero radiance, exposed through the camera model, is
 * what it predicts (within 3%: 40000 pixels give the SD to 0.4%), for a
 * bracket and for a single exposure; bad arguments give NaN. */
static void test_zero_sd(void)
{
  btf_cam_model_t c = btf_cam_model_default();
  btf_hdr_noise_t nz;
  btf_cam_hdr_noise(&c, &nz);
  enum { NP = 40000 };
  static const double br[2][3] = {{0.002, 0.016, 0.128}, {0.5, 0, 0}};
  static const int nb[2] = {3, 1};
  float *Lt = calloc(NP, sizeof *Lt), *L = malloc(NP * sizeof *L);
  uint16_t *raw = malloc((size_t)3 * NP * sizeof *raw);
  uint8_t *f = malloc(NP);
  btf_sim_rng_t r;
  btf_sim_rng_seed(&r, 77);
  for (int b = 0; b < 2; b++) {
    for (int k = 0; k < nb[b]; k++)
      CHECK(btf_cam_expose(&c, Lt, NP, br[b][k], &r, raw + (size_t)k * NP, NULL, NULL) == 0);
    CHECK(btf_hdr_merge(&nz, nb[b], br[b], raw, NP, L, NULL, f, NULL) == 0);
    double s = 0, s2 = 0;
    for (int i = 0; i < NP; i++) s += L[i], s2 += (double)L[i] * L[i];
    const double mean = s / NP, sd = sqrt(s2 / NP - mean * mean);
    const double pred = btf_hdr_zero_sd(&nz, nb[b], br[b]);
    printf("zero-signal SD, bracket %d: measured %.4g, predicted %.4g (mean %.3g)\n", b, sd, pred,
           mean);
    CHECK_MSG(fabs(sd / pred - 1) < 0.03, "bracket %d: SD %g, predicted %g", b, sd, pred);
  }
  const double t0[1] = {0};
  CHECK(isnan(btf_hdr_zero_sd(&nz, 1, t0)));
  CHECK(isnan(btf_hdr_zero_sd(&nz, 0, br[0])));
  CHECK(isnan(btf_hdr_zero_sd(NULL, 3, br[0])));
  free(Lt), free(L), free(raw), free(f);
}

int main(void)
{
  test_exact();
  test_noisy();
  test_zero_sd();
  return check_result("test-hdr");
}
