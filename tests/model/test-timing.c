/* test-timing.c — the timing model against hand arithmetic, and the
 * calibration of the shipped defaults: the dense single-LED protocol takes
 * about a day (within 20% of 24 h) and the sparse multiplexed one minutes.
 * The calibration figures are the ones derived by hand in docs/rig-model.md
 * (written out here as numbers), not the code's own output. */
#include "model/model.h"
#include "tests/check.h"

#include <stdlib.h>

static void test_hand(void)
{
  btf_timing_t t = {.trigger_s = 0.01, .readout_s = 0.1, .exposure_set_s = 0.2,
                    .led_switch_s = 0.05, .led_settle_s = 0.5, .rot_speed_deg_s = 10,
                    .rot_accel_deg_s2 = 20, .rot_settle_s = 1, .home_s = 30};
  /* Trapezoid: v^2/a = 5 deg; 30 deg -> 3 + 0.5 s; 2 deg -> 2 sqrt(0.1) s. */
  CHECK_NEAR(btf_timing_move_s(&t, 30), 3.5, 1e-12);
  CHECK_NEAR(btf_timing_move_s(&t, -60), 6.5, 1e-12);
  CHECK_NEAR(btf_timing_move_s(&t, 2), 2 * sqrt(0.1), 1e-12);
  CHECK_NEAR(btf_timing_move_s(&t, 5), 1.0, 1e-12); /* both formulas meet */
  CHECK(btf_timing_move_s(&t, 0) == 0);
  double rot[12];
  for (int i = 0; i < 12; i++) rot[i] = 30 * i;
  const double e0[2] = {0.1, 1}, e1[1] = {1}, e2[1] = {0.5};
  btf_timing_step_t st[4] = {{0, 1, 2, e0}, {0, 1, 1, e1}, {11, 2, 1, e2}, {1, 2, 1, e2}};
  double fr[5], total;
  CHECK(btf_timing_schedule(&t, rot, 12, st, 4, fr, &total, NULL) == 0);
  /* By hand (per step: switch if the pattern changes, then the longest of
   * settle, motion and the first exposure set; then the frames). Step 0:
   * switch 0.05, max(settle 0.5, homing 30, set 0.2) = 30 -> 30.05,
   * trigger -> 30.06, +0.1 +0.1 -> 30.26, set 0.2 + trigger -> 30.47,
   * +1.1 -> 31.57. Step 1: same pattern, rotation and exposure: trigger ->
   * 31.58, +1.1 -> 32.68. Step 2: 330 deg is 30 deg the short way, 3.5 + 1;
   * 0.05 + max(0.5, 4.5, 0.2) -> 37.23, trigger -> 37.24, +0.6 -> 37.84.
   * Step 3: 60 deg, 6.5 + 1, same pattern and exposure: +7.5 -> 45.34,
   * trigger -> 45.35, +0.6 -> 45.95. */
  const double fr_ref[5] = {30.06, 30.47, 31.58, 37.24, 45.35};
  for (int i = 0; i < 5; i++) CHECK_NEAR(fr[i], fr_ref[i], 1e-9);
  CHECK_NEAR(total, 45.95, 1e-9);
  /* The exposure set and the settle each dominating, no move: set 0.7.
   * Step 0: 0.05 + 30 -> 30.05, trigger -> 30.06, +0.2 -> 30.26. Step 1:
   * new pattern and exposure: 0.05 + max(0.5, 0, 0.7) -> 31.01, trigger ->
   * 31.02, +0.3 -> 31.32. Step 2: nothing changes: trigger -> 31.33, +0.3
   * -> 31.63. Step 3: new pattern only: 0.05 + 0.5 -> 32.18, trigger ->
   * 32.19, +0.3 -> 32.49. */
  btf_timing_t t2 = t;
  t2.exposure_set_s = 0.7;
  const double g0[1] = {0.1}, g1[1] = {0.2};
  btf_timing_step_t st2[4] = {{0, 1, 1, g0}, {0, 2, 1, g1}, {0, 2, 1, g1}, {0, 3, 1, g1}};
  CHECK(btf_timing_schedule(&t2, rot, 12, st2, 4, fr, &total, NULL) == 0);
  const double fr2_ref[4] = {30.06, 31.02, 31.33, 32.19};
  for (int i = 0; i < 4; i++) CHECK_NEAR(fr[i], fr2_ref[i], 1e-9);
  CHECK_NEAR(total, 32.49, 1e-9);
  /* No step: homing alone. */
  CHECK(btf_timing_schedule(&t, rot, 12, st, 0, NULL, &total, NULL) == 0);
  CHECK_NEAR(total, 30, 1e-12);
  st[3].rotation = 12;
  CHECK(btf_timing_schedule(&t, rot, 12, st, 4, fr, &total, NULL) == BTF_ERANGE);
  t.rot_speed_deg_s = 0;
  CHECK(btf_timing_schedule(&t, rot, 12, st, 3, fr, &total, NULL) == BTF_EINVAL);
}

/* Schedule of n_steps over 12 rotations, rotation-major, every step a new
 * pattern, each with the given bracket. */
static double schedule_s(int n_steps, const btf_cam_bracket_t *b)
{
  btf_timing_t t = btf_timing_default();
  double rot[12];
  for (int i = 0; i < 12; i++) rot[i] = 30 * i;
  btf_timing_step_t *st = malloc(n_steps * sizeof *st);
  for (int i = 0; i < n_steps; i++) {
    st[i].rotation = (int)((long)i * 12 / n_steps);
    st[i].pattern = i;
    st[i].n_exp = b->n;
    st[i].exposures_s = b->exposure_s;
  }
  double total = -1;
  CHECK(btf_timing_schedule(&t, rot, 12, st, n_steps, NULL, &total, NULL) == 0);
  free(st);
  return total;
}

static void test_calibration(void)
{
  btf_cam_model_t c = btf_cam_model_default();
  btf_cam_bracket_t b;
  /* Dense: 198 x 12 = 2376 single-LED samples, bracket for the reference
   * leather (L_max 0.35, L_low 1e-3, measured): 2.895238, 30 s.
   * docs/rig-model.md: per step LED 0.05 + max(settle 1.5, first exposure
   * set 0.15) = 1.55, frame 1 0.01 + 2.895238 + 0.08, frame 2 0.15 + 0.01
   * + 30 + 0.08: 34.775238 s; the homing step waits 30 instead of 1.5
   * (+28.5) and the 11 steps after a 30-degree move 4 + 1 (+3.5 each):
   * 2376 x 34.775238 + 28.5 + 38.5 = 82692.97 s = 22.97 h. */
  CHECK(btf_cam_plan_bracket(&c, 0.35, 1e-3, 20, 8, &b, NULL) == 0);
  double dense = schedule_s(2376, &b);
  fprintf(stderr, "dense protocol: %.0f s = %.2f h (%d exposures)\n", dense, dense / 3600, b.n);
  CHECK_NEAR(dense, 2376 * (1.55 + 0.09 + 15200 / (15000 * 0.35) + 0.24 + 30) + 28.5 + 38.5,
             2e-5);
  CHECK_NEAR(dense, 82692.97, 2e-5);
  CHECK(fabs(dense - 86400) < 0.2 * 86400);
  /* Sparse multiplexed (S-matrix, 100 LEDs on; L_max 3, L_low 0.6,
   * measured): one exposure of 0.337778 s, the same in every step, so the
   * exposure is set once (0.15 s, under the first settle); per step 0.05 +
   * 1.5 + 0.09 + 0.337778 = 1.977778 s, plus 28.5 for the homing step and
   * 3.5 for each of the 11 move steps (67 s); n_s = 100: 197.78 + 67 =
   * 264.78 s (4.4 min); n_s = 400: 791.11 + 67 = 858.11 s (14.3 min). */
  CHECK(btf_cam_plan_bracket(&c, 3, 0.6, 20, 8, &b, NULL) == 0);
  double s100 = schedule_s(100, &b), s400 = schedule_s(400, &b);
  fprintf(stderr, "sparse multiplexed: n_s=100 %.0f s, n_s=400 %.0f s\n", s100, s400);
  CHECK_NEAR(s100, 100 * (1.55 + 0.09 + 15200.0 / 45000) + 67, 1e-7);
  CHECK_NEAR(s100, 264.778, 1e-5);
  CHECK_NEAR(s400, 858.111, 1e-5);
  CHECK(dense / s400 > 30); /* the point of the method */
}

int main(void)
{
  test_hand();
  test_calibration();
  return check_result("test-timing");
}
