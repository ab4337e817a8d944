/* test-timing.c — the timing model against hand arithmetic, and the
 * calibration of the shipped defaults: the dense single-LED protocol takes
 * about a day (within 20% of 24 h) and the sparse multiplexed one minutes.
 * The calibration figures are the ones derived by hand in docs/rig-model.md
 * (written out here as numbers), not the code's own output. */
#include "sim/sim.h"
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
  /* By hand: home 30; step 0: LED 0.55, set 0.2 + trigger 0.01 -> 30.76,
   * +0.1 +0.1, set 0.2 + 0.01 -> 31.17, +1.1 -> 32.27. Step 1: same pattern
   * and exposure: trigger -> 32.28, +1.1 -> 33.38. Step 2: 330 deg is 30 deg
   * the short way: 3.5 + 1 -> 37.88, LED 0.55 -> 38.43, set + trigger ->
   * 38.64, +0.6 -> 39.24. Step 3: 60 deg: 6.5 + 1 -> 46.74, same pattern and
   * exposure: trigger -> 46.75, +0.6 -> 47.35. */
  const double fr_ref[5] = {30.76, 31.17, 32.28, 38.64, 46.75};
  for (int i = 0; i < 5; i++) CHECK_NEAR(fr[i], fr_ref[i], 1e-9);
  CHECK_NEAR(total, 47.35, 1e-9);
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
   * docs/rig-model.md: per step 1.55 (LED) + 2 x 0.24 (set, trigger,
   * readout) + 32.895238 = 34.925238 s; total 30 (homing) + 11 x 5 (moves)
   * + 2376 x 34.925238 = 83067.4 s = 23.07 h. */
  CHECK(btf_cam_plan_bracket(&c, 0.35, 1e-3, 20, 8, &b, NULL) == 0);
  double dense = schedule_s(2376, &b);
  fprintf(stderr, "dense protocol: %.0f s = %.2f h (%d exposures)\n", dense, dense / 3600, b.n);
  CHECK_NEAR(dense, 83067.4, 2e-5);
  CHECK(fabs(dense - 86400) < 0.2 * 86400);
  /* Sparse multiplexed (S-matrix, 100 LEDs on; L_max 3, L_low 0.6,
   * measured): one exposure of 0.337778 s, the same in every step, so the
   * exposure is set once (0.15 s); per step 1.55 + 0.09 + 0.337778 =
   * 1.977778 s; n_s = 100: 85.15 + 197.78 = 282.93 s (4.7 min); n_s = 400:
   * 85.15 + 791.11 = 876.26 s (14.6 min). */
  CHECK(btf_cam_plan_bracket(&c, 3, 0.6, 20, 8, &b, NULL) == 0);
  double s100 = schedule_s(100, &b), s400 = schedule_s(400, &b);
  fprintf(stderr, "sparse multiplexed: n_s=100 %.0f s, n_s=400 %.0f s\n", s100, s400);
  CHECK_NEAR(s100, 282.928, 1e-5);
  CHECK_NEAR(s400, 876.261, 1e-5);
  CHECK(dense / s400 > 30); /* the point of the method */
}

int main(void)
{
  test_hand();
  test_calibration();
  return check_result("test-timing");
}
