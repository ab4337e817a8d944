/* timing.c — rig time of a schedule (model.h, parameters in physics.h).
 *
 * Model: the dome, the turntable and the cameras are separate devices, and
 * the executor overlaps what can overlap (daemon/executor.c: apply latches
 * the pattern, then the stage moves and the cameras take the first
 * exposure while the LEDs settle). Per step, in order:
 *   1. if the pattern id changes (or none is lit yet): led_switch_s; at its
 *      end the pattern is latched (lit, still settling) and led_settle_s
 *      runs in the background;
 *   2. concurrently with that settle, and with each other: the stage motion
 *      (home_s before the first step; a trapezoid + rot_settle_s when the
 *      rotation changes) and the first frame's exposure_set_s (when its
 *      exposure differs from the previous frame's);
 *   3. the first trigger waits for all three:
 *        pre = (changed ? led_switch_s : 0)
 *              + max(changed ? led_settle_s : 0, motion, first exposure set);
 *   4. per frame: trigger_s, exposure_s, readout_s; every later frame of the
 *      bracket first exposure_set_s if its exposure changed (sequential:
 *      the cameras are busy with the previous frame until its readout).
 * The settle must be over before the first trigger (junction heating), and
 * so must the stage's settling (a settling table shakes the sample). The
 * trapezoid: with d_acc = v^2 / a (distance spent accelerating plus
 * decelerating), d >= d_acc: t = d / v + v / a; d < d_acc: t = 2 sqrt(d / a).
 * Zero steps: the total is home_s. frame_start_s[f] is the end of frame f's
 * trigger (where its exposure starts).
 * Invariant: the total is the sum of the listed terms and maxima exactly,
 * so a test can redo it by hand.
 */
#include "model/model.h"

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
  /* Homing is the first step's stage motion (below); with no step it is
   * the whole schedule. */
  double now = n_steps ? 0 : t->home_s, angle = 0, prev_exp = -1;
  int have_pattern = 0, pattern = 0;
  size_t f = 0;
  for (int i = 0; i < n_steps; i++) {
    const btf_timing_step_t *s = &steps[i];
    if (s->rotation < 0 || s->rotation >= n_rot)
      return btf_error_set(err, BTF_ERANGE, "timing: step %d rotation %d not in 0..%d", i,
                           s->rotation, n_rot - 1);
    if (s->n_exp < 0 || (s->n_exp && !s->exposures_s))
      return btf_error_set(err, BTF_EINVAL, "timing: step %d has no exposures", i);
    for (int k = 0; k < s->n_exp; k++)
      if (!(s->exposures_s[k] > 0) || !isfinite(s->exposures_s[k]))
        return btf_error_set(err, BTF_EINVAL, "timing: step %d exposure %d = %g s", i, k,
                             s->exposures_s[k]);
    double target = rot_deg[s->rotation];
    double delta = fmod(target - angle, 360.0);
    if (delta > 180) delta -= 360;
    if (delta < -180) delta += 360;
    double motion = i == 0 ? t->home_s : 0;
    if (fabs(delta) > 1e-9) motion += btf_timing_move_s(t, delta) + t->rot_settle_s;
    angle = target;
    const int changed = !have_pattern || s->pattern != pattern;
    have_pattern = 1;
    pattern = s->pattern;
    double settle = changed ? t->led_settle_s : 0;
    double expset = s->n_exp && s->exposures_s[0] != prev_exp ? t->exposure_set_s : 0;
    if (changed) now += t->led_switch_s;
    now += fmax(settle, fmax(motion, expset));
    for (int k = 0; k < s->n_exp; k++) {
      double e = s->exposures_s[k];
      if (k > 0 && e != prev_exp) now += t->exposure_set_s;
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
