/* test-frame.c — btf_sim_frame on the tiny rig: the true image is the
 * drive-weighted sum of the rendered BTF rows (checked against
 * btf_sim_render_view), the noise-free merge returns it to within the ADC's
 * quantisation, a camera rendered alone equals its slice of an all-camera
 * call, and the step's rig time is the hand sum of its terms. */
#include "sim/sim.h"
#include "tests/check.h"

#include <stdlib.h>
#include <string.h>

int main(void)
{
  btf_rig_t rig;
  CHECK(btf_rig_preset(&rig, "tiny", NULL) == 0);
  btf_sim_material_t *m = NULL;
  btf_error_t err = {0};
  CHECK_MSG(btf_sim_material_new(&rig, "leather", 5, &m, &err) == 0, "%s", err.msg);
  if (!m) return check_result("test-frame");
  const int n_led = rig.n_led, n_tx = btf_rig_n_tx(&rig);
  float *block = btf_alloc((size_t)n_led * n_tx * sizeof(float));
  CHECK(btf_sim_render_view(m, 1, 2, block) == 0);
  float drive[64] = {0};
  drive[3] = 1;
  drive[7] = 0.5f;
  btf_cam_model_t cm = btf_cam_model_default();
  btf_timing_t tm = btf_timing_default();
  /* Bracket for this image's own range. */
  double lmax = 0, lmin = 1e30;
  for (int j = 0; j < n_tx; j++) {
    double v = block[3 * n_tx + j] + 0.5 * block[7 * n_tx + j];
    lmax = fmax(lmax, v);
    lmin = fmin(lmin, v);
  }
  btf_cam_bracket_t b;
  CHECK(btf_cam_plan_bracket(&cm, lmax, lmin, 20, 8, &b, NULL) == 0);
  btf_sim_frame_t f;
  CHECK_MSG(btf_sim_frame(m, 1, -1, drive, b.n, b.exposure_s, &cm, &tm, 11, 1, &f, &err) == 0,
            "%s", err.msg);
  CHECK(f.n_cam == rig.n_cam && f.n_exp == b.n && f.n_tx == (size_t)n_tx);
  const float *truth = f.truth + 2 * n_tx, *rad = f.radiance + 2 * n_tx;
  int ok_truth = 1, ok_rad = 1;
  for (int j = 0; j < n_tx; j++) {
    double ref = (double)block[3 * n_tx + j] + 0.5 * (double)block[7 * n_tx + j];
    ok_truth &= fabs(truth[j] - ref) <= 1e-6 * ref;
    /* Noise-free: the error is the ADC rounding, at most 0.5 DN = gain/2
     * electrons per sample; bounded here by its size in the shortest
     * exposure, which is the largest in radiance. */
    double tol = 0.5 * cm.gain_e_per_dn / (cm.scale_e_per_s * b.exposure_s[0]) + 1e-6 * ref;
    ok_rad &= f.flags[2 * n_tx + j] == BTF_HDR_OK && fabs(rad[j] - ref) <= tol;
  }
  CHECK(ok_truth);
  CHECK(ok_rad);
  /* Rig time (model/timing.c): LED switch 0.05, then max(settle 1.5, the
   * first exposure set 0.15) = 1.55 before the first trigger; per exposure
   * 0.01 + t + 0.08, every one after the first with its own set 0.15. */
  double t_ref = 1.55;
  for (int k = 0; k < b.n; k++) t_ref += (k ? 0.15 : 0) + 0.09 + b.exposure_s[k];
  CHECK_NEAR(f.rig_time_s, t_ref, 1e-12);
  /* Exposure k starts at its trigger's end: 1.55 + 0.01 for the first,
   * then per earlier frame t + 0.08, plus its own set and trigger. */
  double start = 1.55 + 0.01;
  for (int k = 0; k < b.n; k++) {
    CHECK_NEAR(f.frame_start_s[k], start, 1e-12);
    start += b.exposure_s[k] + 0.08 + 0.15 + 0.01;
  }
  btf_sim_frame_free(&f);

  /* Noisy: one camera alone equals its slice of the all-camera call. */
  btf_sim_frame_t all, one;
  CHECK(btf_sim_frame(m, 1, -1, drive, b.n, b.exposure_s, &cm, NULL, 77, 0, &all, NULL) == 0);
  CHECK(btf_sim_frame(m, 1, 2, drive, b.n, b.exposure_s, &cm, NULL, 77, 0, &one, NULL) == 0);
  size_t per = (size_t)b.n * n_tx;
  CHECK(one.n_cam == 1 && !memcmp(one.raw, all.raw + 2 * per, per * sizeof(uint16_t)));
  CHECK(!memcmp(one.radiance, all.radiance + 2 * n_tx, n_tx * sizeof(float)));
  CHECK(memcmp(all.raw, all.raw + per, per * sizeof(uint16_t))); /* cameras differ */
  /* Noisy merge within 5 predicted sd of the truth. */
  int ok = 1;
  for (int j = 0; j < n_tx; j++)
    ok &= fabs(one.radiance[j] - one.truth[j]) < 5 * sqrt(one.variance[j]);
  CHECK(ok);
  btf_sim_frame_free(&all);
  btf_sim_frame_free(&one);

  /* Refusals. */
  drive[0] = 2;
  CHECK(btf_sim_frame(m, 1, 0, drive, b.n, b.exposure_s, &cm, NULL, 1, 0, &f, NULL) ==
        BTF_EINVAL);
  drive[0] = 0;
  CHECK(btf_sim_frame(m, 9, 0, drive, b.n, b.exposure_s, &cm, NULL, 1, 0, &f, NULL) ==
        BTF_ERANGE);
  btf_free(block);
  btf_sim_material_free(m);
  btf_rig_free(&rig);
  return check_result("test-frame");
}
