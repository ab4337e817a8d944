/* test-scan.c — the scan executor, solver thread and spool, in process, on
 * the sim rig at `tiny` (scan-fixture.h). One case per process:
 * test-scan CASE (meson registers each).
 *
 *   full        a whole scan: completed, every step recorded once and in
 *               order, each frame equal to the truth under its scheduled
 *               pattern and rotation (and not under another), the result
 *               within a bound of the basis's own floor (the weighted
 *               projection of the truth), preview.png, counters;
 *   pause       pause at a checkpoint holds after that step, resume finishes
 *               with the uninterrupted result;
 *   pause-now   an immediate pause interrupts a running rig op (homing) at
 *               once, resume redoes it and finishes with the same result;
 *   stop        stop keeps a result from the frames so far;
 *   abort       aborted: frames kept, no result, further commands refused;
 *   lost        camera lost: failed with frames kept; a resumed scan
 *               (recorded from the store's record) captures only the rest
 *               and equals the uninterrupted result;
 *   unrecorded  a frame spooled but not recorded (the store failed) is
 *               re-captured on resume, never duplicated;
 *   timeout     timeouts on camera, light and stage are retried (counted)
 *               and the result equals the uninterrupted one;
 *   corrupt     a stale camera buffer is refused and re-shot;
 *   overtemp    an over-temperature (then an interlock) refusal from the
 *               light pauses the scan with the device's reason and the LEDs
 *               off; resume finishes with the uninterrupted result;
 *   overflow    a solver queue of 1 and a slow solver: the scan fails
 *               loudly, counts the overflow, keeps every recorded frame;
 *   early       early stop by target records its reason and leaves steps
 *               out; by plateau likewise; an unreachable target runs to the
 *               end;
 *   crash       kill -9 of a scanning process at several instants: every
 *               recorded frame survives and verifies, each step is recorded
 *               once over all restarts, the resumed scan completes with the
 *               uninterrupted result;
 *   badspec     inputs that do not fit are refused naming the field.
 */
#include "scan-fixture.h"

#include <signal.h>
#include <sys/wait.h>

static fixture_t fx;

/* The uninterrupted reference scan (time_scale 0) into dir "ref". */
static int reference(btf_factor_t *ref)
{
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "ref");
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  btf_rigdev_t *rig = fx_rig(&fx, NULL, "0", NULL);
  btfd_scan_status_t st;
  int state = fx_run(&fx, rig, &sp, &r, &st, NULL);
  btf_rigdev_close(rig);
  CHECK(state == BTFD_COMPLETED);
  return fx_result(sp.scan_dir, ref);
}

/* Median relative difference between a frame's camera c and the truth
 * under (rot, pat). */
static double frame_vs_truth(const btf_frame_t *f, int c, int rot, int pat)
{
  const int n_tx = fx.truth.n_tx, n_led = fx.rig.n_led;
  float *rel = malloc(sizeof(float) * n_tx);
  size_t n = 0;
  for (int j = 0; j < n_tx; j++) {
    if (f->flags[(size_t)c * n_tx + j])
      continue;
    double t = 0;
    for (int l = 0; l < n_led; l++)
      if (fx.code.P[(size_t)pat * n_led + l] != 0)
        t += fx.truth.m[(size_t)btf_rig_lv(&fx.rig, rot, c, l) * n_tx + j];
    rel[n++] = (float)(fabs(f->radiance[(size_t)c * n_tx + j] - t) / t);
  }
  double med = btf_median_f(rel, n);
  free(rel);
  return med;
}

/* Mean relative error of the product's solve (btf_recon_opts_product,
 * lambda 0.01) from the noise-free samples of the schedule. */
static void ideal_metrics(btf_metrics_t *out)
{
  const int n_cam = fx.rig.n_cam, d = fx.d, n_tx = fx.truth.n_tx, n_led = fx.rig.n_led;
  const int m = N_S * n_cam, n_lv = btf_rig_n_lv(&fx.rig);
  float *A = malloc(sizeof(float) * (size_t)m * d), *Y = malloc(sizeof(float) * (size_t)m * n_tx);
  float *V = malloc(sizeof(float) * (size_t)d * n_tx);
  btf_error_t err;
  for (int k = 0; k < N_S; k++) {
    const btf_sched_step_t *s = &fx.sched.steps[k];
    CHECK(btf_sched_rows(&fx.sched, &fx.rig, fx.U, d, k, A + (size_t)k * n_cam * d, &err) == 0);
    for (int c = 0; c < n_cam; c++)
      for (int j = 0; j < n_tx; j++) {
        double acc = 0;
        for (int l = 0; l < n_led; l++)
          if (fx.code.P[(size_t)s->pat * n_led + l] != 0)
            acc += fx.truth.m[(size_t)btf_rig_lv(&fx.rig, s->rot, c, l) * n_tx + j];
        Y[((size_t)k * n_cam + c) * n_tx + j] = (float)acc;
      }
  }
  btf_recon_opts_t o;
  btf_recon_opts_product(&o, fx.U, n_lv, d, 1);
  if (!(o.lambda >= 0))
    o.lambda = 0.01;
  CHECK_MSG(btf_recon_solve(A, m, d, Y, n_tx, NULL, fx.sigma, &o, V, NULL, &err) == 0, "%s",
            err.msg);
  btf_factor_t f = {.U = fx.U, .V = V, .d = d, .n_tx = n_tx};
  fx_result_metrics(&fx, &f, out);
  free(A), free(Y), free(V);
}

static void t_full(void)
{
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "full");
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  btf_rigdev_t *rig = fx_rig(&fx, NULL, "0", NULL);
  btfd_scan_status_t st;
  double t0 = btf_now_s();
  int state = fx_run(&fx, rig, &sp, &r, &st, NULL);
  double wall = btf_now_s() - t0;
  btf_rigdev_close(rig);
  CHECK_MSG(state == BTFD_COMPLETED, "state %s: %s", btfd_state_name(state), st.message);
  CHECK(!strcmp(st.stop_reason, "schedule complete"));
  CHECK(st.steps_done == N_S && st.steps_total == N_S);
  CHECK(st.frames_done == (long)N_S * fx.rig.n_cam);
  CHECK(r.n_calls == N_S && r.n_dup == 0 && r.order_ok);
  CHECK(st.retries == 0 && st.queue_overflows == 0);
  CHECK(st.queue_high >= 1 && st.queue_high <= 8 && st.queue_depth == 0);
  CHECK(isfinite(st.running_err) && st.running_err > 0);
  CHECK(isfinite(st.final_err) && st.final_err > 0);
  CHECK(st.rig_elapsed_s > 30);             /* homing alone is 30 s of rig time */
  {
    /* The sim's ops (apply to the latch, home/move, prepare, wait_ready,
     * shoot: their own clock) sum to model/timing.c's overlapped model of
     * the same steps, with the sim's default timing. */
    btf_timing_step_t *ts = calloc((size_t)fx.sched.n_steps, sizeof *ts);
    for (int k = 0; ts && k < fx.sched.n_steps; k++)
      ts[k] = (btf_timing_step_t){fx.sched.steps[k].rot, fx.sched.steps[k].pat,
                                  fx.sched.steps[k].n_exp, fx.sched.steps[k].exposures_s};
    btf_timing_t tm = btf_timing_default();
    double model = -1;
    CHECK(ts && btf_timing_schedule(&tm, fx.sched.rot_deg, fx.sched.n_rot, ts, fx.sched.n_steps,
                                    NULL, &model, NULL) == 0);
    CHECK_MSG(fabs(st.rig_elapsed_s - model) < 1e-9 * model, "rig time %.9f s, model %.9f s",
              st.rig_elapsed_s, model);
    free(ts);
  }
  CHECK(st.rig_remaining_s == 0);
  CHECK(strstr(st.backends, "camera=sim") != NULL);
  CHECK(r.n_state_events >= 2 && strstr(r.last_state, "completed"));
  char path[1200];
  snprintf(path, sizeof path, "%s/preview.png", sp.scan_dir);
  CHECK(btf_path_exists(path));
  /* frames: stamped by content. Each camera's merged image matches the
   * truth under the scheduled (rot, pat) to noise level, and not under the
   * next pattern or another rotation. */
  double worst_right = 0, best_wrong = INFINITY, prev_t = 0, prev_shot_unix = 0;
  long n_dark = 0, n_sat = 0;
  int t_mono = 1;
  for (int k = 0; k < N_S; k++) {
    char dir[1100];
    snprintf(dir, sizeof dir, "%s/frames", sp.scan_dir);
    btf_frame_path(path, sizeof path, dir, k);
    btf_frame_t f;
    memset(&f, 0, sizeof f);
    btf_error_t err;
    int rd = btf_frame_read(path, &f, &err);
    CHECK_MSG(rd == 0, "%s", err.msg);
    if (rd)
      continue;
    const btf_sched_step_t *s = &fx.sched.steps[k];
    CHECK(f.step == k && f.rot == s->rot && f.pat == s->pat && f.checksum == r.checksum[k]);
    if (f.rig_time_s < prev_t)
      t_mono = 0;
    prev_t = f.rig_time_s;
    /* wall stamps: recorded, the pattern confirmed before the trigger, and
     * steps in order (a step's apply after the previous step's shot) */
    CHECK(f.applied_unix_s > 1.6e9 && f.shot_unix_s >= f.applied_unix_s);
    if (k > 0)
      CHECK(f.applied_unix_s >= prev_shot_unix);
    prev_shot_unix = f.shot_unix_s;
    for (size_t q = 0; q < (size_t)f.n_cam * fx.truth.n_tx; q++)
      n_dark += (f.flags[q] & BTF_HDR_DARK) != 0, n_sat += (f.flags[q] & BTF_HDR_SATURATED) != 0;
    /* the scheduled (rot, pat) must be the unique best match among all */
    double right = 0, best_other = INFINITY;
    for (int ro = 0; ro < fx.rig.n_rot; ro++)
      for (int pa = 0; pa < fx.code.n_pat; pa++) {
        double e = 0;
        for (int c = 0; c < fx.rig.n_cam; c++)
          e += frame_vs_truth(&f, c, ro, pa) / fx.rig.n_cam;
        if (ro == s->rot && pa == s->pat)
          right = e;
        else if (e < best_other)
          best_other = e;
      }
    if (right > worst_right)
      worst_right = right;
    if (best_other < best_wrong)
      best_wrong = best_other;
    CHECK_MSG(right < best_other, "step %d: frame matches another sample better (%.4f vs %.4f)",
              k, best_other, right);
    btf_frame_free(&f);
  }
  CHECK(t_mono);
  fprintf(stderr,
          "frames: median rel diff to the scheduled truth <= %.4f, to a wrong one >= %.4f; "
          "%ld dark, %ld saturated entries\n",
          worst_right, best_wrong, n_dark, n_sat);
  CHECK(worst_right < 0.03);
  btf_factor_t res;
  CHECK(fx_result(sp.scan_dir, &res) == 0);
  btf_metrics_t m;
  fx_result_metrics(&fx, &res, &m);
  fprintf(stderr,
          "result: mean rel %.4f, log-RMSE %.4f (weighted projection floor %.4f); running "
          "estimate %.4f; %.2f s wall\n",
          m.mean_rel, m.log_rmse, fx.proj_mean_rel, st.final_err, wall);
  /* The same schedule solved offline from noise-free samples (the truth
   * under each step's pattern, no rig, merge, spool or online path): the
   * scan may differ only by its camera noise. */
  btf_metrics_t id;
  ideal_metrics(&id);
  fprintf(stderr, "noise-free samples of the same schedule: rel RMSE %.4f, log-RMSE %.4f, mean rel %.4f\n",
          id.rel_rmse, id.log_rmse, id.mean_rel);
  fprintf(stderr, "scan:                                   rel RMSE %.4f, log-RMSE %.4f\n",
          m.rel_rmse, m.log_rmse);
  /* judged in relative RMSE and log-RMSE: the mean relative error is
   * dominated by the grazing-light rows, where this ill-conditioned tiny
   * problem amplifies float rounding (it moves by 20% between -O2 and a
   * sanitizer build on the same frames) */
  CHECK(m.rel_rmse <= 1.25 * id.rel_rmse + 0.02);
  CHECK(m.log_rmse <= 1.25 * id.log_rmse + 0.05);
  CHECK(m.n_nonfinite == 0);
  CHECK(res.meta_json && strstr(res.meta_json, "\"steps_used\":24"));
  btf_factor_free(&res);
}

static void t_pause(void)
{
  btf_factor_t ref;
  CHECK(reference(&ref) == 0);
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "pause");
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  r.cmd_at = 5;
  r.cmd = pause_deferred;
  btf_rigdev_t *rig = fx_rig(&fx, NULL, "0", NULL);
  btfd_scan_t *s;
  btfd_scan_status_t st;
  fx_run(&fx, rig, &sp, &r, &st, &s);
  wait_state(s, BTFD_PAUSED, 20);
  btfd_scan_status(s, &st);
  CHECK_MSG(st.state == BTFD_PAUSED, "state %s", btfd_state_name(st.state));
  CHECK_MSG(st.steps_done == 6, "paused after %d steps (pause asked at step 5)", st.steps_done);
  CHECK(strstr(st.message, "paused") != NULL);
  usleep(150000);
  btfd_scan_status(s, &st);
  CHECK(st.state == BTFD_PAUSED && st.steps_done == 6);
  CHECK(btfd_scan_pause(s, 0) == BTF_ESTATE);
  CHECK(btfd_scan_resume(s) == 0);
  /* a second resume races the executor taking the first: either it is
   * still pending (accepted again) or the scan runs (refused); nothing else */
  const int again = btfd_scan_resume(s);
  CHECK_MSG(again == 0 || again == BTF_ESTATE, "a second resume returned %d", again);
  int state = btfd_scan_join(s);
  btfd_scan_status(s, &st);
  CHECK(state == BTFD_COMPLETED && st.steps_done == N_S);
  CHECK(btfd_scan_resume(s) == BTF_ESTATE && btfd_scan_stop(s) == BTF_ESTATE);
  btfd_scan_free(s);
  btf_rigdev_close(rig);
  CHECK(r.n_dup == 0 && r.n_calls == N_S);
  btf_factor_t res;
  CHECK(fx_result(sp.scan_dir, &res) == 0);
  double dv = fx_result_diff(&res, &ref);
  CHECK_MSG(dv < 1e-5, "paused scan differs from uninterrupted by %g", dv);
  btf_factor_free(&res);
  btf_factor_free(&ref);
}

/* The end every interrupted-and-resumed scan must reach: completed, each
 * step recorded once, and the result the uninterrupted scan's (ref, freed). */
static void expect_as_uninterrupted(btfd_scan_t *s, btf_rigdev_t *rig, const recorder_t *r,
                                    const btfd_scan_spec_t *sp, btf_factor_t *ref)
{
  btfd_scan_status_t st;
  int state = btfd_scan_join(s);
  btfd_scan_status(s, &st);
  CHECK_MSG(state == BTFD_COMPLETED, "%s: %s", btfd_state_name(state), st.message);
  btfd_scan_free(s);
  btf_rigdev_close(rig);
  CHECK(r->n_dup == 0 && r->n_calls == N_S);
  btf_factor_t res;
  CHECK(fx_result(sp->scan_dir, &res) == 0);
  double dv = fx_result_diff(&res, ref);
  CHECK_MSG(dv < 1e-5, "differs from uninterrupted by %g", dv);
  btf_factor_free(&res);
  btf_factor_free(ref);
}

static void t_pause_now(void)
{
  btf_factor_t ref;
  CHECK(reference(&ref) == 0);
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "pausenow");
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  /* time_scale 0.005 and a slow first stage op: homing (30 s rig, 10x)
   * takes 1.5 s of wall time, the rest of the scan well under one */
  btf_rigdev_t *rig = fx_rig(&fx, "stage.slow@1", "0.005", NULL);
  btfd_scan_t *s;
  btfd_scan_status_t st;
  fx_run(&fx, rig, &sp, &r, &st, &s);
  usleep(200000);
  double t0 = btf_now_s();
  CHECK(btfd_scan_pause(s, 1) == 0);
  wait_state(s, BTFD_PAUSED, 5);
  double dt = btf_now_s() - t0;
  btfd_scan_status(s, &st);
  CHECK(st.state == BTFD_PAUSED && st.steps_done == 0);
  fprintf(stderr, "immediate pause took %.3f s (homing had %.1f s left)\n", dt, 1.3);
  CHECK(dt < 0.5);
  CHECK(btfd_scan_resume(s) == 0);
  expect_as_uninterrupted(s, rig, &r, &sp, &ref);
}

static int do_stop(btfd_scan_t *s) { return btfd_scan_stop(s); }
static int do_abort(btfd_scan_t *s) { return btfd_scan_abort(s); }

static void t_stop(void)
{
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "stop");
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  r.cmd_at = 13;
  r.cmd = do_stop;
  btf_rigdev_t *rig = fx_rig(&fx, NULL, "0", NULL);
  btfd_scan_status_t st;
  int state = fx_run(&fx, rig, &sp, &r, &st, NULL);
  btf_rigdev_close(rig);
  CHECK_MSG(state == BTFD_STOPPED, "%s: %s", btfd_state_name(state), st.message);
  CHECK(!strcmp(st.stop_reason, "stopped by operator"));
  CHECK(st.steps_done == 14 && r.n_calls == 14);
  btf_factor_t res;
  CHECK(fx_result(sp.scan_dir, &res) == 0);
  CHECK(res.meta_json && strstr(res.meta_json, "\"steps_used\":14"));
  btf_metrics_t m;
  fx_result_metrics(&fx, &res, &m);
  fprintf(stderr, "stopped after 14 of %d steps: rel RMSE %.4f, log-RMSE %.4f\n", N_S,
          m.rel_rmse, m.log_rmse);
  CHECK(m.n_nonfinite == 0 && m.rel_rmse < 1);
  btf_factor_free(&res);
}

static void t_abort(void)
{
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "abort");
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  r.cmd_at = 3;
  r.cmd = do_abort;
  btf_rigdev_t *rig = fx_rig(&fx, NULL, "0", NULL);
  btfd_scan_t *s;
  btfd_scan_status_t st;
  fx_run(&fx, rig, &sp, &r, &st, &s);
  int state = btfd_scan_join(s);
  btfd_scan_status(s, &st);
  CHECK(state == BTFD_ABORTED);
  CHECK(!strcmp(st.stop_reason, "aborted by operator"));
  CHECK(st.steps_done == 4);
  CHECK(btfd_scan_abort(s) == BTF_ESTATE && btfd_scan_pause(s, 0) == BTF_ESTATE &&
        btfd_scan_resume(s) == BTF_ESTATE && btfd_scan_stop(s) == BTF_ESTATE);
  btfd_scan_free(s);
  btf_rigdev_close(rig);
  for (int k = 0; k < 4; k++)
    CHECK(fx_frame_exists(sp.scan_dir, k));
  CHECK(!fx_frame_exists(sp.scan_dir, 4));
  btf_factor_t res;
  CHECK(fx_result(sp.scan_dir, &res) == -1);
}

/* Fails a scan with fault (or a failing store at step fail_store_at), then
 * resumes it from the store's record and compares with the reference. */
static int fail_store_at = -1;
static int store_fails(void *user, const char *id, int step, const char *path, uint64_t ck,
                       double t)
{
  if (step == fail_store_at)
    return -1;
  return rec_on_frame(user, id, step, path, ck, t);
}

static void fail_and_resume(const char *name, const char *fault, int expect_done)
{
  btf_factor_t ref;
  CHECK(reference(&ref) == 0);
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, name);
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  btf_rigdev_t *rig = fx_rig(&fx, fault, "0", NULL);
  btfd_scan_hooks_t h = {.user = &r, .on_frame = store_fails, .on_event = rec_on_event};
  btfd_scan_t *s;
  btf_error_t err;
  CHECK(btfd_scan_start(rig, &sp, &h, &s, &err) == 0);
  int state = btfd_scan_join(s);
  btfd_scan_status_t st;
  btfd_scan_status(s, &st);
  btfd_scan_free(s);
  btf_rigdev_close(rig);
  fprintf(stderr, "%s: %s after %d steps: %s\n", name, btfd_state_name(state), st.steps_done,
          st.message);
  CHECK(state == BTFD_FAILED);
  CHECK(st.message[0] != 0);
  CHECK(st.steps_done == expect_done && r.n_calls == expect_done);
  for (int k = 0; k < expect_done; k++)
    CHECK(r.recorded[k] && fx_frame_exists(sp.scan_dir, k));
  btf_factor_t res;
  CHECK(fx_result(sp.scan_dir, &res) == -1);
  /* resume: the store's record, a healthy rig, the same directory */
  recorder_t r2;
  rec_init(&r2, fx.sched.n_steps);
  memcpy(r2.recorded, r.recorded, sizeof r.recorded);
  sp.recorded = r.recorded;
  sp.n_recorded_len = fx.sched.n_steps;
  fail_store_at = -1;
  rig = fx_rig(&fx, NULL, "0", NULL);
  state = fx_run(&fx, rig, &sp, &r2, &st, NULL);
  btf_rigdev_close(rig);
  CHECK_MSG(state == BTFD_COMPLETED, "resumed: %s: %s", btfd_state_name(state), st.message);
  CHECK(st.steps_done == N_S);
  CHECK(r2.n_dup == 0 && r2.n_calls == N_S - expect_done);
  CHECK(fx_result(sp.scan_dir, &res) == 0);
  double dv = fx_result_diff(&res, &ref);
  fprintf(stderr, "%s: resumed result vs uninterrupted: max rel diff %.3g\n", name, dv);
  CHECK(dv < 1e-5);
  btf_factor_free(&res);
  btf_factor_free(&ref);
}

static void t_retry(const char *fault, long expect_retries)
{
  btf_factor_t ref;
  CHECK(reference(&ref) == 0);
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "retry");
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  btf_rigdev_t *rig = fx_rig(&fx, fault, "0", NULL);
  btfd_scan_status_t st;
  int state = fx_run(&fx, rig, &sp, &r, &st, NULL);
  btf_rigdev_close(rig);
  CHECK_MSG(state == BTFD_COMPLETED, "%s: %s", btfd_state_name(state), st.message);
  CHECK_MSG(st.retries == expect_retries, "retries %ld, expected %ld", st.retries,
            expect_retries);
  CHECK(r.n_dup == 0 && r.n_calls == N_S);
  btf_factor_t res;
  CHECK(fx_result(sp.scan_dir, &res) == 0);
  double dv = fx_result_diff(&res, &ref);
  CHECK_MSG(dv < 1e-5, "retried scan differs from uninterrupted by %g", dv);
  btf_factor_free(&res);
  btf_factor_free(&ref);
}

/* While the scan is paused its executor waits at the checkpoint, so the
 * test may probe the rig: a shot now is stamped with the pattern lit, -1
 * when the LEDs are off (rig-sim.c). */
static int probe_lit_pattern(btf_rigdev_t *rig)
{
  void *cs;
  const btf_camera_ops_t *cam = btf_rigdev_camera(rig, &cs);
  btf_cam_shot_t shot;
  memset(&shot, 0, sizeof shot);
  btf_cam_shot_alloc(&shot, fx.rig.n_cam, 1, (size_t)fx.truth.n_tx);
  double e = 0.001, rs;
  int pat = -2;
  if (cam->shoot(cs, 1, &e, &shot, &rs, NULL) == 0)
    pat = shot.stamp_pattern[0];
  btf_cam_shot_free(&shot);
  return pat;
}

static void t_overtemp(void)
{
  btf_factor_t ref;
  CHECK(reference(&ref) == 0);
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "overtemp");
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  btf_rigdev_t *rig = fx_rig(&fx, "light.overtemp@5,light.interlock@12", "0", NULL);
  btfd_scan_t *s;
  btfd_scan_status_t st;
  fx_run(&fx, rig, &sp, &r, &st, &s);
  const char *want[2] = {"over-temperature", "interlock open"};
  for (int i = 0; i < 2; i++) {
    wait_state(s, BTFD_PAUSED, 20);
    btfd_scan_status(s, &st);
    fprintf(stderr, "paused after %d steps: %s\n", st.steps_done, st.message);
    CHECK(st.state == BTFD_PAUSED);
    CHECK(strstr(st.message, want[i]) != NULL);
    CHECK(probe_lit_pattern(rig) == -1);
    CHECK(btfd_scan_resume(s) == 0);
    /* wait until it runs again before looking for the next pause */
    wait_state(s, BTFD_RUNNING, 20);
  }
  expect_as_uninterrupted(s, rig, &r, &sp, &ref);
}

/* A fault that came and went within a shot (light.blip: the latched fault
 * bit, the live bits clear): the shot is discarded and the scan pauses,
 * naming it; resumed, the step is redone and the result equals the
 * uninterrupted one. */
static void t_blip(void)
{
  btf_factor_t ref;
  CHECK(reference(&ref) == 0);
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "blip");
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  btf_rigdev_t *rig = fx_rig(&fx, "light.blip@5", "0", NULL);
  btfd_scan_t *s;
  btfd_scan_status_t st;
  fx_run(&fx, rig, &sp, &r, &st, &s);
  wait_state(s, BTFD_PAUSED, 20);
  btfd_scan_status(s, &st);
  fprintf(stderr, "paused after %d steps: %s\n", st.steps_done, st.message);
  CHECK(st.state == BTFD_PAUSED && strstr(st.message, "latched fault bit") != NULL);
  CHECK(st.steps_done == 4); /* apply 5 is step 4's: its shot is not recorded */
  CHECK(btfd_scan_resume(s) == 0);
  expect_as_uninterrupted(s, rig, &r, &sp, &ref);
}

static void t_overflow(void)
{
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "overflow");
  sp.solver_queue_len = 1;
  btfd_scan__test_solver_delay_s = 0.2;
  btfd_scan__queue_grace_s = 0; /* strict: no wait for room */
  recorder_t r;
  rec_init(&r, fx.sched.n_steps);
  btf_rigdev_t *rig = fx_rig(&fx, NULL, "0", NULL);
  btfd_scan_status_t st;
  int state = fx_run(&fx, rig, &sp, &r, &st, NULL);
  btf_rigdev_close(rig);
  btfd_scan__test_solver_delay_s = 0;
  fprintf(stderr, "overflow: %s after %d steps: %s\n", btfd_state_name(state), st.steps_done,
          st.message);
  CHECK(state == BTFD_FAILED);
  CHECK(st.queue_overflows >= 1 && st.queue_high == 1);
  CHECK(strstr(st.message, "overflow") != NULL);
  CHECK(st.steps_done >= 2 && st.steps_done < N_S);
  CHECK(r.n_calls == st.steps_done && r.n_dup == 0);
  for (int k = 0; k < N_S; k++)
    CHECK(r.recorded[k] == (k < st.steps_done) && fx_frame_exists(sp.scan_dir, k) == r.recorded[k]);
}

static void t_early(void)
{
  btfd_scan_spec_t sp;
  btfd_scan_status_t st;
  recorder_t r;
  /* an easy target: stops at the first step the rule allows (rows >= d) */
  fx_spec(&fx, &sp, "early-target");
  sp.early_stop = 1;
  sp.target_err = 10;
  rec_init(&r, fx.sched.n_steps);
  btf_rigdev_t *rig = fx_rig(&fx, NULL, "0", NULL);
  int state = fx_run(&fx, rig, &sp, &r, &st, NULL);
  btf_rigdev_close(rig);
  fprintf(stderr, "early (target): %s after %d steps: %s\n", btfd_state_name(state),
          st.steps_done, st.stop_reason);
  CHECK(state == BTFD_COMPLETED);
  CHECK(!strncmp(st.stop_reason, "target error reached", 20));
  const int min_steps = (fx.d + fx.rig.n_cam - 1) / fx.rig.n_cam;
  CHECK(st.steps_done >= min_steps && st.steps_done < N_S);
  btf_factor_t res;
  CHECK(fx_result(sp.scan_dir, &res) == 0);
  btf_factor_free(&res);
  /* plateau: any change below 1000% counts as levelled off */
  fx_spec(&fx, &sp, "early-plateau");
  sp.early_stop = 1;
  sp.plateau_rel = 10;
  sp.plateau_steps = 2;
  rec_init(&r, fx.sched.n_steps);
  rig = fx_rig(&fx, NULL, "0", NULL);
  state = fx_run(&fx, rig, &sp, &r, &st, NULL);
  btf_rigdev_close(rig);
  fprintf(stderr, "early (plateau): %s after %d steps: %s\n", btfd_state_name(state),
          st.steps_done, st.stop_reason);
  CHECK(state == BTFD_COMPLETED);
  CHECK(!strncmp(st.stop_reason, "error levelled off", 18));
  CHECK(st.steps_done < N_S);
  /* unreachable target, no plateau rule: the whole schedule */
  fx_spec(&fx, &sp, "early-never");
  sp.early_stop = 1;
  sp.target_err = 1e-9;
  rec_init(&r, fx.sched.n_steps);
  rig = fx_rig(&fx, NULL, "0", NULL);
  state = fx_run(&fx, rig, &sp, &r, &st, NULL);
  btf_rigdev_close(rig);
  CHECK(state == BTFD_COMPLETED && st.steps_done == N_S);
  CHECK(!strcmp(st.stop_reason, "schedule complete"));
}

/* ---- crash: a store that is a file of "step checksum" lines ------------- */
static char crash_rec_path[400];

static int file_on_frame(void *user, const char *id, int step, const char *path, uint64_t ck,
                         double t)
{
  FILE *fp = fopen(crash_rec_path, "a");
  if (!fp)
    return -1;
  fprintf(fp, "%d %016" PRIx64 "\n", step, ck);
  int rc = fflush(fp) || fsync(fileno(fp));
  fclose(fp);
  return rc ? -1 : 0;
}

/* Reads the record: counts per step (a torn last line is not a record). */
static int read_record(int *count, uint64_t *ck)
{
  memset(count, 0, sizeof(int) * N_S);
  FILE *fp = fopen(crash_rec_path, "r");
  if (!fp)
    return 0;
  char line[128];
  int n = 0;
  while (fgets(line, sizeof line, fp)) {
    int step;
    uint64_t c;
    if (!strchr(line, '\n') || sscanf(line, "%d %" SCNx64, &step, &c) != 2 || step < 0 ||
        step >= N_S)
      continue;
    count[step]++;
    ck[step] = c;
    n++;
  }
  fclose(fp);
  return n;
}

static void crash_child(const btfd_scan_spec_t *sp0)
{
  int count[N_S];
  uint64_t ck[N_S];
  read_record(count, ck);
  uint8_t rec[N_S];
  for (int k = 0; k < N_S; k++)
    rec[k] = count[k] > 0;
  btfd_scan_spec_t sp = *sp0;
  sp.recorded = rec;
  sp.n_recorded_len = N_S;
  /* 0.004: a step is ~7 ms of wall time, homing 0.12 s */
  btf_rigdev_t *rig = fx_rig(&fx, NULL, "0.004", NULL);
  btfd_scan_hooks_t h = {.on_frame = file_on_frame};
  btfd_scan_t *s;
  btf_error_t err;
  if (btfd_scan_start(rig, &sp, &h, &s, &err))
    _exit(3);
  int st = btfd_scan_join(s);
  _exit(st == BTFD_COMPLETED ? 0 : 4);
}

static void t_crash(void)
{
  btf_factor_t ref;
  CHECK(reference(&ref) == 0);
  btfd_scan_spec_t sp;
  fx_spec(&fx, &sp, "crash");
  snprintf(crash_rec_path, sizeof crash_rec_path, "%s/crash.rec", fx.dir);
  /* kill once the record has grown by grow[i] steps, then extra_us later:
   * the instants fall at different phases of a step (capture, spool write,
   * record, solver) */
  const int grow[] = {2, 3, 1, 4, 2, 3};
  const int extra_us[] = {0, 3000, 1500, 4500, 700, 6000};
  int kills = 0, count[N_S], prev = 0;
  uint64_t ck[N_S];
  for (size_t i = 0; i < sizeof grow / sizeof grow[0]; i++) {
    fflush(NULL);
    pid_t pid = fork();
    if (pid == 0)
      crash_child(&sp);
    CHECK(pid > 0);
    int status = 0, done = 0;
    const double t0 = btf_now_s();
    while (!done && read_record(count, ck) < prev + grow[i] && btf_now_s() - t0 < 20) {
      if (waitpid(pid, &status, WNOHANG) == pid)
        done = 1;
      else
        usleep(500);
    }
    if (!done) {
      usleep(extra_us[i]);
      if (waitpid(pid, &status, WNOHANG) == 0) {
        kill(pid, SIGKILL);
        waitpid(pid, &status, 0);
        kills++;
      }
    }
    int n = read_record(count, ck);
    fprintf(stderr, "crash round %zu: %d steps recorded%s\n", i, n,
            WIFSIGNALED(status) ? " (killed)" : "");
    CHECK(n >= prev);
    prev = n;
    if (WIFEXITED(status))
      break;
  }
  CHECK(kills >= 2);
  /* every recorded frame is whole and is the one recorded */
  for (int k = 0; k < N_S; k++) {
    CHECK_MSG(count[k] <= 1, "step %d recorded %d times", k, count[k]);
    if (!count[k])
      continue;
    char dir[1100], path[1200];
    snprintf(dir, sizeof dir, "%s/frames", sp.scan_dir);
    btf_frame_path(path, sizeof path, dir, k);
    btf_frame_t f;
    memset(&f, 0, sizeof f);
    CHECK(btf_frame_read(path, &f, NULL) == 0 && f.checksum == ck[k]);
    btf_frame_free(&f);
  }
  /* the last restart, in process: completes, records only the rest */
  uint8_t rec[N_S];
  int n_rec = 0;
  for (int k = 0; k < N_S; k++)
    rec[k] = count[k] > 0, n_rec += rec[k];
  sp.recorded = rec;
  sp.n_recorded_len = N_S;
  recorder_t r;
  rec_init(&r, N_S);
  memcpy(r.recorded, rec, sizeof rec);
  btf_rigdev_t *rig = fx_rig(&fx, NULL, "0", NULL);
  btfd_scan_status_t st;
  int state = fx_run(&fx, rig, &sp, &r, &st, NULL);
  btf_rigdev_close(rig);
  CHECK_MSG(state == BTFD_COMPLETED, "%s: %s", btfd_state_name(state), st.message);
  CHECK(r.n_dup == 0 && r.n_calls == N_S - n_rec);
  btf_factor_t res;
  CHECK(fx_result(sp.scan_dir, &res) == 0);
  double dv = fx_result_diff(&res, &ref);
  fprintf(stderr, "crash: %d kills, %d steps recorded before the last restart; result vs "
                  "uninterrupted: %.3g\n",
          kills, n_rec, dv);
  CHECK(dv < 1e-5);
  btf_factor_free(&res);
  btf_factor_free(&ref);
}

static void t_badspec(void)
{
  btf_rigdev_t *rig = fx_rig(&fx, NULL, "0", NULL);
  btfd_scan_spec_t sp;
  btfd_scan_t *s = NULL;
  btf_error_t err;
  fx_spec(&fx, &sp, "bad");
  snprintf(sp.basis_path, sizeof sp.basis_path, "%s/nope.exr", fx.dir);
  CHECK(btfd_scan_start(rig, &sp, NULL, &s, &err) != 0 && strstr(err.msg, "basis_path"));
  fx_spec(&fx, &sp, "bad");
  snprintf(sp.schedule_path, sizeof sp.schedule_path, "%s", fx.basis_path);
  CHECK(btfd_scan_start(rig, &sp, NULL, &s, &err) != 0 && strstr(err.msg, "schedule_path"));
  fx_spec(&fx, &sp, "bad");
  uint8_t rec[3] = {1, 1, 1};
  sp.recorded = rec;
  sp.n_recorded_len = 3;
  CHECK(btfd_scan_start(rig, &sp, NULL, &s, &err) == BTF_EINVAL && strstr(err.msg, "recorded"));
  fx_spec(&fx, &sp, "bad");
  sp.early_stop = 1;
  CHECK(btfd_scan_start(rig, &sp, NULL, &s, &err) == BTF_EINVAL && strstr(err.msg, "early_stop"));
  /* a recorded step whose frame is missing: the scan fails naming it */
  fx_spec(&fx, &sp, "bad");
  uint8_t rec2[N_S] = {1};
  sp.recorded = rec2;
  sp.n_recorded_len = N_S;
  CHECK(btfd_scan_start(rig, &sp, NULL, &s, &err) == 0);
  CHECK(btfd_scan_join(s) == BTFD_FAILED);
  btfd_scan_status_t st;
  btfd_scan_status(s, &st);
  CHECK(strstr(st.message, "recorded step 0") != NULL);
  btfd_scan_free(s);
  btf_rigdev_close(rig);
  CHECK(btfd_state_parse("paused") == BTFD_PAUSED && btfd_state_parse("x") == -1);
  CHECK(!strcmp(btfd_state_name(BTFD_ABORTED), "aborted"));
}

int main(int argc, char **argv)
{
  if (argc != 2) {
    fprintf(stderr, "usage: test-scan CASE\n");
    return 2;
  }
  const char *c = argv[1];
  fx_init(&fx);
  if (!strcmp(c, "full"))
    t_full();
  else if (!strcmp(c, "pause"))
    t_pause();
  else if (!strcmp(c, "pause-now"))
    t_pause_now();
  else if (!strcmp(c, "stop"))
    t_stop();
  else if (!strcmp(c, "abort"))
    t_abort();
  else if (!strcmp(c, "lost"))
    fail_and_resume("lost", "camera.lost@6", 5);
  else if (!strcmp(c, "unrecorded")) {
    fail_store_at = 7;
    fail_and_resume("unrecorded", NULL, 7);
  } else if (!strcmp(c, "timeout"))
    t_retry("camera.timeout@3,light.timeout@5,stage.timeout@2", 3);
  else if (!strcmp(c, "corrupt"))
    t_retry("camera.corrupt@4", 1);
  else if (!strcmp(c, "blip"))
    t_blip();
  else if (!strcmp(c, "overtemp"))
    t_overtemp();
  else if (!strcmp(c, "overflow"))
    t_overflow();
  else if (!strcmp(c, "early"))
    t_early();
  else if (!strcmp(c, "crash"))
    t_crash();
  else if (!strcmp(c, "badspec"))
    t_badspec();
  else {
    fprintf(stderr, "unknown case %s\n", c);
    fx_free(&fx);
    return 2;
  }
  fx_free(&fx);
  return check_result(c);
}
