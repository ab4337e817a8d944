/* timing.c — rig time of a schedule (sim.h, parameters in sim/physics.h).
 *
 * Model: the rig does one thing at a time (the scan executor is sequential:
 * it applies a pattern, waits, triggers, reads out). Homing first; then per
 * step, in order:
 *   turntable move (if the rotation changes): trapezoid + rot_settle_s,
 *   LED pattern (if the pattern id changes): led_switch_s + led_settle_s,
 *   per exposure: exposure_set_s if it differs from the previous frame's,
 *                 trigger_s, exposure_s, readout_s.
 * The move and the LED switch are not overlapped: LEDs settle thermally
 * after being switched, and a settling table shakes the sample, so both
 * must be over before the first trigger; overlapping them is a later
 * optimisation the numbers here make visible. The trapezoid: with
 * d_acc = v^2 / a (distance spent accelerating plus decelerating),
 *   d >= d_acc: t = d / v + v / a;   d < d_acc: t = 2 sqrt(d / a).
 * Invariant: total time is the sum of the listed terms exactly, so a test
 * can redo it by hand.
 */
#include "sim/sim.h"

#include <math.h>

int btf_timing_check(const btf_timing_t *t, btf_error_t *err)
{
  if (!t) return btf_error_set(err, BTF_EINVAL, "timing: no model");
  const double nonneg[] = {t->trigger_s, t->readout_s, t->exposure_set_s, t->led_switch_s,
                           t->led_settle_s, t->rot_settle_s, t->home_s};
  for (size_t i = 0; i < sizeof nonneg / sizeof nonneg[0]; i++)
    if (!(nonneg[i] >= 0) || !isfinite(nonneg[i]))
      return btf_error_set(err, BTF_EINVAL, "timing: a duration is negative or not finite");
  if (!(t->rot_speed_deg_s > 0) || !(t->rot_accel_deg_s2 > 0) || !isfinite(t->rot_speed_deg_s) ||
      !isfinite(t->rot_accel_deg_s2))
    return btf_error_set(err, BTF_EINVAL, "timing: turntable speed and acceleration must be > 0");
  return 0;
}

double btf_timing_move_s(const btf_timing_t *t, double delta_deg)
{
  double d = fabs(delta_deg), v = t->rot_speed_deg_s, a = t->rot_accel_deg_s2;
  if (d == 0) return 0;
  if (d >= v * v / a) return d / v + v / a;
  return 2 * sqrt(d / a);
}

int btf_timing_schedule(const btf_timing_t *t, const double *rot_deg, int n_rot,
                        const btf_timing_step_t *steps, int n_steps, double *frame_start_s,
                        double *total_s, btf_error_t *err)
{
  int rc = btf_timing_check(t, err);
  if (rc) return rc;
  if (n_steps < 0 || (n_steps && (!steps || !rot_deg)) || !total_s)
    return btf_error_set(err, BTF_EINVAL, "timing: missing steps or output");
  double now = t->home_s, angle = 0, prev_exp = -1;
  int have_pattern = 0, pattern = 0;
  size_t f = 0;
  for (int i = 0; i < n_steps; i++) {
    const btf_timing_step_t *s = &steps[i];
    if (s->rotation < 0 || s->rotation >= n_rot)
      return btf_error_set(err, BTF_ERANGE, "timing: step %d rotation %d not in 0..%d", i,
                           s->rotation, n_rot - 1);
    if (s->n_exp < 0 || (s->n_exp && !s->exposures_s))
      return btf_error_set(err, BTF_EINVAL, "timing: step %d has no exposures", i);
    double target = rot_deg[s->rotation];
    double delta = fmod(target - angle, 360.0);
    if (delta > 180) delta -= 360;
    if (delta < -180) delta += 360;
    if (fabs(delta) > 1e-9) now += btf_timing_move_s(t, delta) + t->rot_settle_s;
    angle = target;
    if (!have_pattern || s->pattern != pattern) now += t->led_switch_s + t->led_settle_s;
    have_pattern = 1;
    pattern = s->pattern;
    for (int k = 0; k < s->n_exp; k++) {
      double e = s->exposures_s[k];
      if (!(e > 0) || !isfinite(e))
        return btf_error_set(err, BTF_EINVAL, "timing: step %d exposure %d = %g s", i, k, e);
      if (e != prev_exp) now += t->exposure_set_s;
      prev_exp = e;
      now += t->trigger_s;
      if (frame_start_s) frame_start_s[f] = now;
      f++;
      now += e + t->readout_s;
    }
  }
  *total_s = now;
  return 0;
}
