/* test-camera.c — the camera noise model against its analytic moments, the
 * random number generators against known distributions, saturation, the
 * determinism of a seed, and the bracket planner against hand arithmetic.
 * Tolerances are confidence bounds (5 standard errors) on N draws, so a
 * wrong factor in mean or variance (a missing 1/gain, a dropped read-noise
 * term) fails while a correct model passes with overwhelming probability. */
#include "sim/sim.h"
#include "tests/check.h"

#include <stdlib.h>
#include <string.h>

enum { N = 200000 };

static void moments(const uint16_t *dn, size_t n, double *mean, double *var)
{
  double s = 0, s2 = 0;
  for (size_t i = 0; i < n; i++) s += dn[i];
  *mean = s / n;
  for (size_t i = 0; i < n; i++) s2 += (dn[i] - *mean) * (dn[i] - *mean);
  *var = s2 / (n - 1);
}

static void test_rng(void)
{
  btf_sim_rng_t r;
  btf_sim_rng_seed(&r, 42);
  /* Poisson at a small mean (inversion) and large means (PTRS). */
  const double mus[] = {0.3, 3.7, 9.9, 10.0, 55.5, 12345.0};
  for (size_t m = 0; m < sizeof mus / sizeof mus[0]; m++) {
    double mu = mus[m], s = 0, s2 = 0;
    int zeros = 0;
    for (int i = 0; i < N; i++) {
      double k = btf_sim_rng_poisson(&r, mu);
      CHECK(k >= 0 && k == floor(k));
      s += k;
      s2 += k * k;
      zeros += k == 0;
    }
    double mean = s / N, var = s2 / N - mean * mean;
    CHECK_MSG(fabs(mean - mu) < 5 * sqrt(mu / N), "poisson(%g) mean %g", mu, mean);
    /* Var of the sample variance of a Poisson: (mu + 2 mu^2) / N. */
    CHECK_MSG(fabs(var - mu) < 5 * sqrt((mu + 2 * mu * mu) / N), "poisson(%g) var %g", mu, var);
    double p0 = exp(-mu);
    CHECK_MSG(fabs((double)zeros / N - p0) < 5 * sqrt(p0 * (1 - p0) / N) + 1e-12,
              "poisson(%g) P(0) %g vs %g", mu, (double)zeros / N, p0);
  }
  double s = 0, s2 = 0, s4 = 0;
  for (int i = 0; i < N; i++) {
    double z = btf_sim_rng_normal(&r);
    s += z;
    s2 += z * z;
    s4 += z * z * z * z;
  }
  CHECK(fabs(s / N) < 5 / sqrt(N));
  CHECK(fabs(s2 / N - 1) < 5 * sqrt(2.0 / N));
  CHECK(fabs(s4 / N - 3) < 5 * sqrt(96.0 / N));
  /* The documented generator: xoshiro256** from splitmix64(0) states. The
   * first output for seed 0, computed independently from the reference C. */
  btf_sim_rng_seed(&r, 0);
  uint64_t s1 = r.s[1];
  uint64_t x = s1 * 5;
  x = ((x << 7) | (x >> 57)) * 9;
  CHECK(btf_sim_rng_u01(&r) == (x >> 11) * 0x1.0p-53);
  CHECK(s1 == 0x6e789e6aa1b965f4ULL); /* splitmix64's second output from state 0 */
}

static void test_moments(void)
{
  btf_cam_model_t c = btf_cam_model_default();
  CHECK(btf_cam_check(&c, NULL) == 0);
  float *L = malloc(N * sizeof *L);
  uint16_t *dn = malloc(N * sizeof *dn);
  uint8_t *sat = malloc(N);
  btf_sim_rng_t r;
  btf_sim_rng_seed(&r, 7);
  /* From read-noise-limited to near the linear limit. */
  const double rad[] = {0, 1e-3, 0.05, 0.5};
  const double t_s = 2.0;
  for (size_t j = 0; j < sizeof rad / sizeof rad[0]; j++) {
    for (int i = 0; i < N; i++) L[i] = (float)rad[j];
    CHECK(btf_cam_expose(&c, L, N, t_s, &r, dn, sat, NULL) == 0);
    double mean, var;
    moments(dn, N, &mean, &var);
    double g = c.gain_e_per_dn, e = (c.scale_e_per_s * (float)rad[j] + c.dark_e_per_s) * t_s;
    double m_ref = c.black_dn + e / g;
    double v_ref = (e + c.read_noise_e * c.read_noise_e) / (g * g) + 1.0 / 12;
    CHECK_NEAR(btf_cam_mean_dn(&c, (float)rad[j], t_s), m_ref, 1e-12);
    CHECK_NEAR(btf_cam_var_dn(&c, (float)rad[j], t_s), v_ref, 1e-12);
    CHECK_MSG(fabs(mean - m_ref) < 5 * sqrt(v_ref / N), "L=%g mean %g vs %g", rad[j], mean, m_ref);
    CHECK_MSG(fabs(var - v_ref) < 5 * v_ref * sqrt(2.0 / N), "L=%g var %g vs %g", rad[j], var,
              v_ref);
    int nsat = 0;
    for (int i = 0; i < N; i++) nsat += sat[i];
    CHECK(nsat == 0);
  }
  /* Saturation: far above the well every pixel clips, is flagged, and no DN
   * exceeds the ADC range; with a gain that maps the well beyond the ADC,
   * the ADC clips at 2^bits - 1. */
  for (int i = 0; i < N; i++) L[i] = 1e3f;
  CHECK(btf_cam_expose(&c, L, N, 1.0, &r, dn, sat, NULL) == 0);
  int all = 1;
  for (int i = 0; i < N; i++)
    all &= sat[i] == 1 && dn[i] <= 4095 && fabs(dn[i] - (64 + 20000 / 5.0)) < 8 * 7 / 5.0;
  CHECK(all);
  btf_cam_model_t c2 = c;
  c2.gain_e_per_dn = 2;
  CHECK(btf_cam_expose(&c2, L, 1000, 1.0, &r, dn, sat, NULL) == 0);
  all = 1;
  for (int i = 0; i < 1000; i++) all &= dn[i] == 4095 && sat[i];
  CHECK(all);
  /* The linear-range threshold flags without the well clipping. */
  CHECK_NEAR(btf_cam_sat_dn(&c), 64 + 0.95 * 20000 / 5, 1e-12);
  /* Noise-free: the mean, quantised. */
  L[0] = 0.1f;
  CHECK(btf_cam_expose(&c, L, 1, 1.0, NULL, dn, sat, NULL) == 0);
  CHECK(dn[0] == (uint16_t)floor(64 + (15000 * 0.1f + 10) / 5 + 0.5));
  /* Determinism: a seed gives the same frame; another seed another one. */
  for (int i = 0; i < 1000; i++) L[i] = 0.01f * (i % 17);
  uint16_t a[1000], b[1000];
  btf_sim_rng_seed(&r, 99);
  btf_cam_expose(&c, L, 1000, 1.0, &r, a, NULL, NULL);
  btf_sim_rng_seed(&r, 99);
  btf_cam_expose(&c, L, 1000, 1.0, &r, b, NULL, NULL);
  CHECK(!memcmp(a, b, sizeof a));
  btf_sim_rng_seed(&r, 100);
  btf_cam_expose(&c, L, 1000, 1.0, &r, b, NULL, NULL);
  CHECK(memcmp(a, b, sizeof a));
  /* Refusals. */
  L[0] = -1;
  CHECK(btf_cam_expose(&c, L, 1, 1.0, &r, dn, sat, NULL) == BTF_EINVAL);
  L[0] = NAN;
  CHECK(btf_cam_expose(&c, L, 1, 1.0, &r, dn, sat, NULL) == BTF_EINVAL);
  CHECK(btf_cam_expose(&c, L, 0, 0.0, &r, dn, sat, NULL) == BTF_EINVAL);
  c2 = c;
  c2.bit_depth = 20;
  btf_error_t err = {0};
  CHECK(btf_cam_check(&c2, &err) == BTF_EINVAL && strstr(err.msg, "bit_depth"));
  free(L);
  free(dn);
  free(sat);
}

static void test_planner(void)
{
  btf_cam_model_t c = btf_cam_model_default();
  btf_cam_bracket_t b;
  /* A wide single-LED range, L_max = 2, L_low = 1e-3, SNR 20. By hand: t1 = 0.8*0.95*20000/(15000*2)
   * = 0.506667 s; the dark end needs 46.4 s, capped at 30 s; e_need =
   * (400 + sqrt(400^2 + 4*400*51.0833))/2 = 445.83 e-, r_max = 15200/445.83
   * = 34.09, n = 1 + ceil(ln(59.21)/ln(34.09)) = 3, ratio sqrt(59.21). */
  CHECK(btf_cam_plan_bracket(&c, 2, 1e-3, 20, 8, &b, NULL) == 0);
  CHECK(b.n == 3 && b.capped == 1 && b.gap == 0);
  CHECK_NEAR(b.exposure_s[0], 0.5066667, 1e-6);
  CHECK_NEAR(b.exposure_s[1], sqrt(0.5066667 * 30), 1e-6);
  CHECK_NEAR(b.exposure_s[2], 30, 1e-12);
  CHECK(b.snr_low < 20 && b.snr_low > 10);
  /* A narrow bright range, L_max = 10, L_low = 0.1: t1 = 0.101333 s,
   * t_low = (604000 + sqrt(604000^2 + 4*2.25e6*20433.3))/4.5e6 = 0.298834 s. */
  CHECK(btf_cam_plan_bracket(&c, 10, 0.1, 20, 8, &b, NULL) == 0);
  CHECK(b.n == 2 && !b.capped && !b.gap);
  CHECK_NEAR(b.exposure_s[0], 0.1013333, 1e-6);
  CHECK_NEAR(b.exposure_s[1], 0.298834, 1e-5);
  CHECK_NEAR(b.snr_low, 20, 1e-9);
  /* Properties on a sweep: increasing, the bright end unsaturated, the
   * covered range without holes, the dark end at the target unless capped. */
  for (double lmax = 0.01; lmax < 1e3; lmax *= 3.7)
    for (double dr = 1; dr < 1e6; dr *= 11) {
      double lmin = lmax / dr;
      if (btf_cam_plan_bracket(&c, lmax, lmin, 20, 8, &b, NULL)) {
        CHECK(0);
        continue;
      }
      double e_top = c.scale_e_per_s * lmax * b.exposure_s[0];
      CHECK(e_top <= 0.95 * 20000 || b.exposure_s[0] == c.min_exposure_s);
      for (int k = 1; k < b.n; k++) {
        CHECK(b.exposure_s[k] > b.exposure_s[k - 1]);
        /* a radiance that just fills the linear range in k has SNR >= 20 in k-1 */
        double L_edge = 0.8 * 0.95 * 20000 / (c.scale_e_per_s * b.exposure_s[k]);
        CHECK(b.gap || btf_cam_snr(&c, L_edge, b.exposure_s[k - 1]) >= 20 * (1 - 1e-9));
      }
      CHECK(b.capped || b.snr_low >= 20 * (1 - 1e-9));
      CHECK(b.exposure_s[b.n - 1] <= c.max_exposure_s);
    }
  /* docs/rig-model.md's references (measured on the sim leathers at
   * `small`): single LED L_max 0.35, L_low 1e-3 -> t1 = 15200/5250 =
   * 2.895238 s, capped dark end 30 s, ratio 10.36 < r_max: {2.895238, 30};
   * S-matrix pattern L_max 3, L_low 0.6 -> t1 = 0.337778 s already gives
   * SNR > 20 at 0.6 (needs 0.0496 s): one exposure. */
  CHECK(btf_cam_plan_bracket(&c, 0.35, 1e-3, 20, 8, &b, NULL) == 0);
  CHECK(b.n == 2 && b.capped && fabs(b.exposure_s[0] - 2.895238) < 1e-6 && b.exposure_s[1] == 30);
  CHECK(btf_cam_plan_bracket(&c, 3, 0.6, 20, 8, &b, NULL) == 0);
  CHECK(b.n == 1 && !b.capped && fabs(b.exposure_s[0] - 0.3377778) < 1e-6 && b.snr_low > 20);
  /* max_n too small for the range: gap flagged, bright end kept. */
  CHECK(btf_cam_plan_bracket(&c, 2, 1e-3, 20, 1, &b, NULL) == 0);
  CHECK(b.n == 1 && b.gap && fabs(b.exposure_s[0] - 0.5066667) < 1e-6);
  CHECK(btf_cam_plan_bracket(&c, 1, 2, 20, 8, &b, NULL) == BTF_EINVAL);
  CHECK(btf_cam_plan_bracket(&c, 1, 0, 20, 8, &b, NULL) == BTF_EINVAL);
}

static int cmpf(const void *a, const void *b)
{
  float x = *(const float *)a, y = *(const float *)b;
  return x < y ? -1 : x > y;
}

static void test_brightness(void)
{
  enum { NB = 10007 };
  float *v = malloc(NB * sizeof *v), *s = malloc(NB * sizeof *s);
  btf_sim_rng_t r;
  btf_sim_rng_seed(&r, 5);
  for (int i = 0; i < NB; i++) v[i] = (float)(btf_sim_rng_u01(&r) * 3 - 0.1);
  v[17] = v[18] = v[19]; /* ties */
  memcpy(s, v, NB * sizeof *v);
  qsort(s, NB, sizeof *s, cmpf); /* the independent reference */
  const double fr[] = {0, 0.01, 0.5, 0.999, 1};
  for (size_t j = 0; j < sizeof fr / sizeof fr[0]; j++) {
    double mx, lo;
    CHECK(btf_cam_brightness(v, NB, fr[j], &mx, &lo, NULL) == 0);
    CHECK(mx == s[NB - 1]);
    double ref = s[(size_t)floor(fr[j] * (NB - 1))];
    CHECK_MSG(lo == fmax(ref, mx * 1e-6), "frac %g: %g vs %g", fr[j], lo, ref);
  }
  double mx, lo;
  v[3] = NAN;
  CHECK(btf_cam_brightness(v, NB, 0.01, &mx, &lo, NULL) == BTF_EINVAL);
  for (int i = 0; i < 10; i++) v[i] = -1;
  CHECK(btf_cam_brightness(v, 10, 0.01, &mx, &lo, NULL) == BTF_EINVAL);
  free(v);
  free(s);
}

int main(void)
{
  test_brightness();
  test_rng();
  test_moments();
  test_planner();
  return check_result("test-camera");
}
