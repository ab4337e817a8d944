/* executor.c — the scan's executor thread, the only user of the rig device
 * while the scan runs (rig.h: one owner).
 *
 * Walk. First the recorded steps (spec.recorded) are read back from the
 * spool, verified and handed to the solver in step order (waiting for queue
 * room: nothing is at risk while replaying). Then the remaining steps run
 * in schedule order; each live step is
 *   apply pattern (returns at the latch: lit, still settling) -> home (the
 *   first live step) / move (when the rotation changes) -> camera prepare
 *   (the first exposure, where the camera has the op) -> light wait_ready
 *   (what is left of the settle, where the light has the op) -> interlock
 *   check -> shoot the bracket on every camera -> check the stamps -> dome
 *   status and
 *   interlock again (a safety cut under the exposures discards the shot:
 *   BTF_ESTATE, pause, redo) -> HDR-merge each camera -> while too much of
 *   the frame is saturated, a retake (one more, shorter exposure on every
 *   camera, checked the same way) and the merge again -> meter -> spool
 *   write (tmp + fsync + rename) -> on_frame (the store's commit) -> solver
 *   queue (a queue still full after a bounded grace wait
 *   fails the scan; solver-thread.c).
 * The settle overlaps the stage motion and the exposure set that way (the
 * dome, the table and the cameras are separate devices; model/timing.c's
 * model). The calls themselves are sequential in this one thread (rig.h:
 * one owner), so on hardware, where rig_s is wall time, the move and the
 * exposure set add up while the settle hides under them; the sim charges
 * the set in parallel with the motion, as the model does.
 * Between steps is the checkpoint: commands are honoured there (pause,
 * stop, abort), and so are the solver's verdicts (failure, early stop).
 *
 * Device errors (rig.h):
 *  - BTF_ETIMEDOUT: the op is retried, at most RETRY_MAX times with
 *    exponential backoff (RETRY_BASE_S, doubling), each counted in
 *    status.retries; then it fails the scan like any other error;
 *  - BTF_EDEVICE: the scan fails (frames kept; resumable);
 *  - BTF_ESTATE from light or trigger (interlock, over-temperature, over-
 *    current): the LEDs are turned off and the scan pauses with the device's
 *    reason; resume redoes the step;
 *  - BTF_ECANCELED: an immediate pause or an abort interrupted the op
 *    (btf_rigdev_cancel); the step is redone after the checkpoint.
 * A step's frame is either recorded whole or redone: the file is written
 * before on_frame, and a file without a record is overwritten on resume.
 *
 * Exposure (sim.h's auto exposure, the plan `btf eval` and `btf simulate`
 * run too): a step's bracket is planned from its predicted brightness
 * scaled by the gains metered on the frames recorded so far (replayed
 * frames meter again on resume, in step order, so a resumed scan plans
 * as the live one did); a step without a prediction keeps the schedule's
 * exposures. Retakes are counted in status.retakes, their exposures in
 * the frame's exposures_s and their time in the rig time. A step cut
 * short anywhere (kill, pause, fault) is redone whole, with the same noise
 * seeds, so its retakes come out the same.
 *
 * Stamps: the camera reports frame ids and the pattern and rotation it saw.
 * A shot whose ids do not increase per camera, or stamped with another
 * pattern or rotation than the step's, is a stale or foreign buffer: it is
 * never folded in under the wrong row of A; it is shot again (counted in
 * status.retries like a timeout, RETRY_MAX times at most), then fails.
 *
 * Rig time: the sum of the ops' rig_s (the device's figure: on hardware
 * the op's wall time, so wait_ready counts only the settle left after the
 * move and the exposure set), from the start of the first run; a resumed
 * scan continues from the last recorded frame's rig_time_s. A frame's
 * applied_unix_s is the latch (when apply returned).
 */
#include "daemon/scan-private.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define RETRY_MAX 4
#define RETRY_BASE_S 0.02

enum { ACT_GO = 0, ACT_STOP, ACT_ABORT, ACT_EARLY, ACT_FAIL, ACT_DONE };

enum op_kind { OP_HOME, OP_MOVE, OP_APPLY, OP_READY, OP_PREPARE, OP_SHOOT, OP_STATUS };

typedef struct exec_ctx {
  btfd_scan_t *s;
  const btf_light_ops_t *light;
  void *light_self;
  const btf_camera_ops_t *cam;
  void *cam_self;
  const btf_stage_ops_t *stage;
  void *stage_self;
  const btf_trigger_ops_t *trig;
  void *trig_self;
  btf_light_status_t light_st; /* OP_STATUS's answer */
  btf_cam_shot_t shot;         /* the last shot (its bracket, or one retake) */
  int shot_exp;
  btf_expo_t expo;             /* auto exposure: metered on every recorded frame */
  uint16_t *raw_all;           /* n_cam x BTF_EXPO_MAX_EXP x n_tx: a step's exposures */
  btf_hdr_noise_t *hdr;        /* n_cam: the bracket's noise records, which retakes share */
  float *drive;
  float *var;                  /* n_tx variance of one camera's merge */
  double rig_time_s;           /* from the scan's start */
  int at_rot;                  /* rotation the stage is known to be at, -1 unknown */
  int homed;
  char fail_msg[256];
  int device_state;            /* 1: the last error was a device BTF_ESTATE */
  uint64_t *last_id;           /* n_cam: highest frame id seen per camera */
} exec_ctx_t;

static void sleep_s(double t)
{
  struct timespec ts = {(time_t)t, (long)((t - (time_t)t) * 1e9)};
  nanosleep(&ts, NULL);
}

/* One rig op with the timeout retry policy. */
static int rig_op(exec_ctx_t *x, int kind, int a, const btf_sched_step_t *st, btf_error_t *err)
{
  btfd_scan_t *s = x->s;
  for (int attempt = 0;; attempt++) {
    double rig_s = 0;
    const double t0 = btf_now_s();
    int rc;
    memset(err, 0, sizeof *err);
    switch (kind) {
    case OP_HOME:
      rc = x->stage->home(x->stage_self, &rig_s, err);
      break;
    case OP_MOVE:
      rc = x->stage->move(x->stage_self, s->sched.rot_deg[a], &rig_s, err);
      break;
    case OP_APPLY:
      rc = x->light->apply(x->light_self, x->drive, s->sched.n_led, a, &rig_s, err);
      break;
    case OP_READY:
      rc = x->light->wait_ready(x->light_self, &rig_s, err);
      break;
    case OP_PREPARE:
      rc = x->cam->prepare(x->cam_self, st->exposures_s[0], &rig_s, err);
      break;
    case OP_STATUS:
      rc = x->light->status(x->light_self, &x->light_st, err);
      break;
    default:
      /* the sim camera's noise for step a: seeded per attempt, so a retried
       * or resumed step draws the same frames (rig.h); hardware ignores it.
       * Retake r of the step (st is then that one exposure) draws from
       * seed ^ step + r * golden, another stream, as reproducible. */
      btf_rigdev_set_noise_seed(s->rig, (s->spec.noise_seed ^ (uint64_t)(a & 0xffffff)) +
                                            0x9e3779b97f4a7c15ULL * (uint64_t)(a >> 24));
      rc = x->cam->shoot(x->cam_self, st->n_exp, st->exposures_s, &x->shot, &rig_s, err);
      break;
    }
    const double wall = btf_now_s() - t0;
    if (rc && !err->msg[0])
      btf_error_set(err, rc, "%s", btf_strerror(rc));
    btf_rigdev_health_update(s->rig, rc ? err->msg : NULL);
    if (isfinite(rig_s) && rig_s > 0)
      x->rig_time_s += rig_s;
    pthread_mutex_lock(&s->mu);
    s->tm.rig_s += wall;
    s->st.rig_elapsed_s = x->rig_time_s;
    if (rc == BTF_ETIMEDOUT && attempt < RETRY_MAX)
      s->st.retries++;
    pthread_mutex_unlock(&s->mu);
    if (rc != BTF_ETIMEDOUT || attempt >= RETRY_MAX)
      return rc;
    BTF_WARN("scan", "%s: %s (retry %d of %d)", s->spec.id, err->msg, attempt + 1, RETRY_MAX);
    sleep_s(RETRY_BASE_S * (double)(1 << attempt));
  }
}

/* An off that the dome did not confirm leaves st.dome_lit set (the
 * dispatcher then keeps trying, queue.c); a confirmed one clears it. */
static void lights_off(exec_ctx_t *x)
{
  btf_error_t e = {0};
  const int rc = x->light->off(x->light_self, &e);
  if (rc) BTF_WARN("scan", "%s: LEDs off failed: %s", x->s->spec.id, e.msg);
  pthread_mutex_lock(&x->s->mu);
  x->s->st.dome_lit = rc != 0;
  if (rc) snprintf(x->s->st.dome_lit_why, sizeof x->s->st.dome_lit_why, "%.200s", e.msg);
  pthread_mutex_unlock(&x->s->mu);
}

/* The checkpoint between steps. Pausing turns the LEDs off (heat, and the
 * operator may open the door) and waits for resume, stop or abort. */
static int checkpoint(exec_ctx_t *x)
{
  btfd_scan_t *s = x->s;
  int act = ACT_GO;
  pthread_mutex_lock(&s->mu);
  for (;;) {
    if (s->abort_req) {
      act = ACT_ABORT;
      break;
    }
    if (s->solver_failed) {
      act = ACT_FAIL;
      snprintf(x->fail_msg, sizeof x->fail_msg, "%.255s", s->solver_msg);
      break;
    }
    if (s->stop_req) {
      act = ACT_STOP;
      break;
    }
    if (s->early_stop_hit) {
      act = ACT_EARLY;
      break;
    }
    if (s->pause_req) {
      btf_rigdev_cancel(s->rig, 0);
      if (s->st.state != BTFD_PAUSED) {
        btfd_scan__set_state_locked(s, BTFD_PAUSED);
        snprintf(s->st.message, sizeof s->st.message, "%s",
                 s->pause_reason[0] ? s->pause_reason : "paused by operator");
        pthread_mutex_unlock(&s->mu);
        lights_off(x);
        btfd_scan__emit_state(s);
        pthread_mutex_lock(&s->mu);
        continue;
      }
      pthread_cond_wait(&s->cv, &s->mu);
      continue;
    }
    break;
  }
  int changed = 0;
  if (act == ACT_GO && s->st.state != BTFD_RUNNING) {
    changed = btfd_scan__set_state_locked(s, BTFD_RUNNING);
    s->st.message[0] = 0;
    s->pause_reason[0] = 0;
  }
  btf_rigdev_cancel(s->rig, 0);
  pthread_mutex_unlock(&s->mu);
  if (changed)
    btfd_scan__emit_state(s);
  return act;
}

static json_t *jnum(double v)
{
  return isfinite(v) ? json_real(v) : json_null();
}

static void emit_progress(btfd_scan_t *s, int step)
{
  pthread_mutex_lock(&s->mu);
  json_t *o = json_pack("{s:i, s:i, s:i, s:I, s:i, s:i, s:I, s:I}", "step", step, "steps_done",
                        s->st.steps_done, "steps_total", s->st.steps_total, "frames_done",
                        (json_int_t)s->st.frames_done, "queue_depth", s->st.queue_depth,
                        "retries", (int)s->st.retries, "retakes", (json_int_t)s->st.retakes,
                        "saturated", (json_int_t)s->st.saturated);
  if (o) {
    json_object_set_new(o, "running_err", jnum(s->st.running_err));
    json_object_set_new(o, "estimated_log_rmse", jnum(s->st.est_log_rmse));
    json_object_set_new(o, "rig_elapsed_s", jnum(s->st.rig_elapsed_s));
    json_object_set_new(o, "rig_remaining_s", jnum(s->st.rig_remaining_s));
  }
  pthread_mutex_unlock(&s->mu);
  char *txt = o ? json_dumps(o, JSON_COMPACT) : NULL;
  json_decref(o);
  if (txt)
    btfd_scan__emit(s, "progress", txt);
  free(txt);
}

/* The remaining rig time from the schedule's prediction, pro rata by steps
 * (the schedule stores only its total). */
static void note_step_done(btfd_scan_t *s, int n_cam)
{
  s->st.steps_done++;
  s->st.frames_done += n_cam;
  const int left = s->st.steps_total - s->st.steps_done;
  s->st.rig_remaining_s =
      s->sched.n_steps ? s->sched.predicted_s * (double)left / s->sched.n_steps : 0;
}

/* The rig-time budget (scan.h budget_s): 1 when step k, at the predicted
 * time of a step, would end past it; the reason is then set. The step time
 * is the mean of this run's steps after its first, whose time holds the
 * homing and the first exposure settings; until there is one, the
 * schedule's own pro-rata prediction. The first step always runs, so a
 * completed scan always has a result. */
static int budget_reached(btfd_scan_t *s, int k)
{
  if (!(s->spec.budget_s > 0)) return 0;
  pthread_mutex_lock(&s->mu);
  const int done = s->st.steps_done;
  const double t = s->st.rig_elapsed_s;
  if (done > 0 && s->budget_n0 < 0) s->budget_n0 = done, s->budget_t0 = t;
  const double per = s->budget_n0 >= 0 && done > s->budget_n0
                         ? (t - s->budget_t0) / (done - s->budget_n0)
                         : s->sched.predicted_s / (s->sched.n_steps > 0 ? s->sched.n_steps : 1);
  const int hit = done > 0 && t + per > s->spec.budget_s;
  if (hit)
    snprintf(s->early_reason, sizeof s->early_reason,
             "rig-time budget %.0f s: %d of %d steps in %.0f s, the next (%.0f s) would pass it",
             s->spec.budget_s, done, s->sched.n_steps, t, per);
  pthread_mutex_unlock(&s->mu);
  return hit;
}

/* Replays the recorded steps into the solver. */
static int replay(exec_ctx_t *x, btf_error_t *err)
{
  btfd_scan_t *s = x->s;
  for (int k = 0; k < s->sched.n_steps; k++) {
    if (!s->recorded || !s->recorded[k])
      continue;
    btfd_item_t *it = calloc(1, sizeof *it);
    if (!it)
      return btf_error_set(err, BTF_ENOMEM, "out of memory");
    int rc = btfd_spool_read(s, k, &it->fr, err);
    if (rc) {
      free(it);
      /* A recorded frame that is gone or damaged is data loss the operator
       * must see; re-capturing it silently would give the store a second
       * record of the step. */
      return btfd_error_wrap(err, rc, "recorded step %d cannot be replayed: ", k);
    }
    it->noise_rel = NAN;
    /* the meter as the live run left it: the same frames in step order;
     * the step's retakes are what it took beyond the bracket the meter
     * planned for it */
    const btf_sched_step_t *st = &s->sched.steps[k];
    double planned[BTF_EXPO_MAX_EXP];
    int n_planned = 0;
    const size_t nfr = (size_t)s->n_cam * s->n_tx;
    if ((rc = btf_expo_bracket(&x->expo, st->pred_max, st->pred_low, st->exposures_s, st->n_exp,
                               planned, &n_planned, err)) ||
        (rc = btf_expo_meter(&x->expo, st->pred_max, st->pred_low, it->fr.radiance, nfr, err))) {
      btfd_item_free(it);
      return btfd_error_wrap(err, rc, "recorded step %d: metering: ", k);
    }
    pthread_mutex_lock(&s->mu);
    if (it->fr.n_exp > n_planned) s->st.retakes += it->fr.n_exp - n_planned;
    s->st.saturated += (long)btf_expo_saturated(it->fr.flags, nfr);
    pthread_mutex_unlock(&s->mu);
    if (it->fr.rig_time_s > x->rig_time_s)
      x->rig_time_s = it->fr.rig_time_s;
    if ((rc = btfd_queue_push(s, it, 1))) {
      btfd_item_free(it);
      return btf_error_set(err, rc, "solver queue refused a replayed frame");
    }
    pthread_mutex_lock(&s->mu);
    note_step_done(s, s->n_cam);
    s->st.rig_elapsed_s = x->rig_time_s;
    pthread_mutex_unlock(&s->mu);
  }
  return 0;
}

/* Relative noise RMS the merge predicts for the valid entries of one frame:
 * sqrt(mean(var / max(y, eps)^2)), eps = 1e-3 median (DESIGN §1's floor).
 * Over the first 4096 entries of each camera (a statistic). */
static void noise_rel_cam(const float *y, const float *var, const uint8_t *fl, size_t n,
                          double *acc, size_t *cnt)
{
  size_t m = n < 4096 ? n : 4096;
  double med = btf_median_f(y, m);
  double eps = med > 0 && isfinite(med) ? 1e-3 * med : 1e-30;
  for (size_t i = 0; i < m; i++) {
    if (fl[i] != BTF_HDR_OK || !isfinite(var[i]))
      continue;
    double den = y[i] > eps ? y[i] : eps;
    *acc += var[i] / (den * den);
    (*cnt)++;
  }
}

/* A shot belongs to this step if every camera's frame ids are new (above
 * the last seen; 0 is never a real id) and its stamps, where the backend
 * gives them, are the step's pattern and rotation. Anything else is a stale
 * or foreign buffer: BTF_EDEVICE naming the camera, never folded in. */
static int check_shot(exec_ctx_t *x, int k, const btf_sched_step_t *st, btf_error_t *err)
{
  for (int c = 0; c < x->s->n_cam; c++) {
    for (int e = 0; x->shot.frame_id && e < x->shot.n_exp; e++) {
      uint64_t id = x->shot.frame_id[(size_t)c * x->shot.n_exp + e];
      if (id == 0 || id <= x->last_id[c])
        return btf_error_set(err, BTF_EDEVICE,
                             "step %d: camera %d returned a stale frame (id %llu, last %llu)",
                             k, c, (unsigned long long)id, (unsigned long long)x->last_id[c]);
    }
    int sp = x->shot.stamp_pattern ? x->shot.stamp_pattern[c] : -1;
    int sr = x->shot.stamp_rot ? x->shot.stamp_rot[c] : -1;
    if ((sp >= 0 && sp != st->pat) || (sr >= 0 && sr != st->rot))
      return btf_error_set(err, BTF_EDEVICE,
                           "step %d: camera %d's frames are stamped pattern %d rotation %d, "
                           "the step is pattern %d rotation %d",
                           k, c, sp, sr, st->pat, st->rot);
  }
  return 0;
}

/* Wall clock for the frame records (btf_frame_t.applied_unix_s): device
 * logs stamp events in CLOCK_REALTIME, so a dry run can be checked against
 * them; btf_now_s is monotonic and not comparable across processes. */
static double unix_now_s(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_REALTIME, &ts);
  return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* The trigger role's door interlock line: *open = 1 when it reads open;
 * 0 without a trigger role (the dome's status bit still covers it). */
static int trigger_door_open(exec_ctx_t *x, int *open, btf_error_t *err)
{
  *open = 0;
  if (!x->trig || !x->trig->interlock_open) return 0;
  return x->trig->interlock_open(x->trig_self, open, err);
}

/* Shoots exposures run->exposures_s[first .. first + n) of step k on every
 * camera (retake r: 0 for the bracket), checks the frames belong to the
 * step and that the dome did not cut the LEDs under them, and copies them
 * into x->raw_all at exposure index first. Same returns as live_step. */
static int shoot_checked(exec_ctx_t *x, int k, int r, const btf_sched_step_t *run, int first,
                         int n, double *shot_unix_s, btf_error_t *err)
{
  btfd_scan_t *s = x->s;
  const int nc = s->n_cam, npx = s->n_tx;
  btf_sched_step_t one = *run;
  one.n_exp = n;
  memcpy(one.exposures_s, run->exposures_s + first, sizeof(double) * n);
  int rc;
  if (x->shot_exp != n) {
    btf_cam_shot_free(&x->shot);
    memset(&x->shot, 0, sizeof x->shot);
    x->shot_exp = 0;
    if ((rc = btf_cam_shot_alloc(&x->shot, nc, n, (size_t)npx)))
      return btf_error_set(err, rc, "camera shot: out of memory");
    x->shot_exp = n;
  }
  for (int attempt = 0;; attempt++) {
    *shot_unix_s = unix_now_s(); /* the accepted attempt's */
    if ((rc = rig_op(x, OP_SHOOT, k | r << 24, &one, err))) {
      x->device_state = rc == BTF_ESTATE;
      return rc;
    }
    if (x->shot.n_cam != nc || x->shot.n_px != (size_t)npx)
      return btf_error_set(err, BTF_EMISMATCH,
                           "camera returned %d cameras x %zu values, the schedule needs %d x %d",
                           x->shot.n_cam, x->shot.n_px, nc, npx);
    if (!(rc = check_shot(x, k, &one, err)))
      break;
    /* a stale buffer is a transport fault like a timeout: shoot again */
    if (attempt >= RETRY_MAX)
      return rc;
    pthread_mutex_lock(&s->mu);
    s->st.retries++;
    pthread_mutex_unlock(&s->mu);
    BTF_WARN("scan", "%s: %s (retry %d of %d)", s->spec.id, err->msg, attempt + 1, RETRY_MAX);
  }
  /* The dome may have cut the LEDs under the exposures (an interlock
   * opening or a thermal trip during the shot). Its status bits say so; the
   * sequence number does not (a safety cut is not an apply). Such a shot
   * is not the step's frame: pause with the reason, and resume redoes the
   * step. The frame ids seen still count, so a redo must bring new ones. */
  const char *cut = NULL;
  if ((rc = rig_op(x, OP_STATUS, 0, run, err))) {
    x->device_state = rc == BTF_ESTATE;
    return rc;
  }
  if (x->light_st.interlock_open)
    cut = "the door interlock opened";
  else if (x->light_st.over_temp)
    cut = "over-temperature";
  else if (x->light_st.over_current)
    cut = "over-current";
  else if (x->light_st.watchdog_cut)
    cut = "the dome controller's watchdog (no heartbeat from btfd within modbus.watchdog_ms)";
  else if (x->light_st.fault_latched)
    cut = "a dome fault that came and went (the controller's latched fault bit)";
  if (!cut) {
    int door_open;
    if ((rc = trigger_door_open(x, &door_open, err))) {
      x->device_state = rc == BTF_ESTATE;
      return rc;
    }
    if (door_open) cut = "the door interlock opened";
  }
  for (int c = 0; c < nc; c++)
    for (int e = 0; e < n; e++) {
      uint64_t id = x->shot.frame_id[(size_t)c * n + e];
      if (id > x->last_id[c]) x->last_id[c] = id;
      memcpy(x->raw_all + ((size_t)c * BTF_EXPO_MAX_EXP + first + e) * npx,
             x->shot.raw + ((size_t)c * n + e) * npx, sizeof(uint16_t) * npx);
    }
  if (cut) {
    x->device_state = 1;
    return btf_error_set(err, BTF_ESTATE,
                         "%s during step %d's exposures: shot discarded, the step is redone on "
                         "resume", cut, k);
  }
  return 0;
}

/* HDR-merges every camera's exposures of x->raw_all into fr; *n_sat the
 * saturated entries, *nacc and *ncnt the relative noise statistic. */
static int merge_all(exec_ctx_t *x, int k, const btf_sched_step_t *run, const btf_hdr_noise_t *hdr,
                     btf_frame_t *fr, size_t *n_sat, double *nacc, size_t *ncnt, btf_error_t *err)
{
  const int nc = x->s->n_cam, npx = x->s->n_tx;
  *n_sat = 0, *nacc = 0, *ncnt = 0;
  for (int c = 0; c < nc; c++) {
    const uint16_t *raw = x->raw_all + (size_t)c * BTF_EXPO_MAX_EXP * npx;
    float *y = fr->radiance + (size_t)c * npx;
    uint8_t *fl = fr->flags + (size_t)c * npx;
    int rc = btf_hdr_merge(&hdr[c], run->n_exp, run->exposures_s, raw, (size_t)npx, y, x->var,
                           fl, err);
    if (rc) return btfd_error_wrap(err, rc, "step %d camera %d: HDR merge: ", k, c);
    noise_rel_cam(y, x->var, fl, (size_t)npx, nacc, ncnt);
    const double sd0 = btf_hdr_zero_sd(&hdr[c], run->n_exp, run->exposures_s);
    fr->noise_sd[c] = isfinite(sd0) ? (float)sd0 : 0.f;
    *n_sat += btf_expo_saturated(fl, (size_t)npx);
  }
  return 0;
}

/* One live step. Returns 0, BTF_ECANCELED (interrupted: redo), a device
 * BTF_ESTATE (x->device_state = 1: pause), BTF_EBUSY (solver queue full),
 * or another error (fail). */
static int live_step(exec_ctx_t *x, int k, btf_error_t *err)
{
  btfd_scan_t *s = x->s;
  const btf_sched_step_t *st = &s->sched.steps[k];
  const int nc = s->n_cam, n = s->n_tx;
  int rc;
  x->device_state = 0;
  /* The step as it runs: its bracket from the metered prediction, grown by
   * the retakes (sim.h's auto exposure). */
  btf_sched_step_t run = *st;
  if ((rc = btf_expo_bracket(&x->expo, st->pred_max, st->pred_low, st->exposures_s, st->n_exp,
                             run.exposures_s, &run.n_exp, err)))
    return btfd_error_wrap(err, rc, "step %d: exposure: ", k);
  /* The pattern first: its settle runs while the stage and the cameras
   * get ready. */
  for (int l = 0; l < s->sched.n_led; l++)
    x->drive[l] = s->sched.P[(size_t)st->pat * s->sched.n_led + l] != 0 ? 1.0f : 0.0f;
  if ((rc = rig_op(x, OP_APPLY, st->pat, st, err))) {
    x->device_state = rc == BTF_ESTATE;
    return rc;
  }
  const double applied_unix_s = unix_now_s(); /* the latch */
  if (!x->homed) {
    if ((rc = rig_op(x, OP_HOME, 0, st, err))) {
      x->device_state = rc == BTF_ESTATE;
      return rc;
    }
    x->homed = 1;
    x->at_rot = -1;
  }
  if (x->at_rot != st->rot) {
    x->at_rot = -1; /* unknown while moving */
    if ((rc = rig_op(x, OP_MOVE, st->rot, st, err))) {
      btf_error_t e2;
      if (rc == BTF_ECANCELED)
        x->stage->stop(x->stage_self, &e2);
      x->device_state = rc == BTF_ESTATE;
      return rc;
    }
    x->at_rot = st->rot;
  }
  if (x->cam->prepare && run.n_exp > 0 && (rc = rig_op(x, OP_PREPARE, 0, &run, err))) {
    x->device_state = rc == BTF_ESTATE;
    return rc;
  }
  /* The first trigger waits for the settle (a fault during it is the
   * dome's BTF_ESTATE: pause with the reason, as from apply). */
  if (x->light->wait_ready && (rc = rig_op(x, OP_READY, 0, st, err))) {
    x->device_state = rc == BTF_ESTATE;
    return rc;
  }
  int door_open;
  if ((rc = trigger_door_open(x, &door_open, err))) {
    x->device_state = rc == BTF_ESTATE;
    return rc;
  }
  if (door_open) {
    x->device_state = 1;
    return btf_error_set(err, BTF_ESTATE, "door interlock open");
  }
  double shot_unix_s = unix_now_s();
  if ((rc = shoot_checked(x, k, 0, &run, 0, run.n_exp, &shot_unix_s, err)))
    return rc;
  btfd_item_t *it = calloc(1, sizeof *it);
  if (!it || btf_frame_alloc(&it->fr, nc, s->geom->width, s->geom->height)) {
    free(it);
    return btf_error_set(err, BTF_ENOMEM, "frame: out of memory");
  }
  const double t_merge = btf_now_s();
  memcpy(x->hdr, x->shot.hdr, sizeof(btf_hdr_noise_t) * nc);
  double nacc;
  size_t ncnt, n_sat;
  long n_retakes = 0; /* counted in the status when the frame is recorded */
  for (int r = 1;; r++) {
    if ((rc = merge_all(x, k, &run, x->hdr, &it->fr, &n_sat, &nacc, &ncnt, err))) {
      btfd_item_free(it);
      return rc;
    }
    int first = run.n_exp;
    if (!btf_expo_retake(&x->expo, n_sat, (size_t)nc * n, run.exposures_s, &run.n_exp))
      break;
    BTF_INFO("scan", "%s: step %d: %zu of %zu entries saturated: retake %d at %.3g ms",
             s->spec.id, k, n_sat, (size_t)nc * n, r, 1e3 * run.exposures_s[first]);
    n_retakes++;
    double retake_unix_s;
    if ((rc = shoot_checked(x, k, r, &run, first, 1, &retake_unix_s, err))) {
      btfd_item_free(it);
      return rc;
    }
  }
  if ((rc = btf_expo_meter(&x->expo, st->pred_max, st->pred_low, it->fr.radiance,
                           (size_t)nc * n, err))) {
    btfd_item_free(it);
    return btfd_error_wrap(err, rc, "step %d: metering: ", k);
  }
  it->noise_rel = ncnt ? sqrt(nacc / ncnt) : NAN;
  it->fr.step = k;
  it->fr.rot = st->rot;
  it->fr.pat = st->pat;
  it->fr.rig_time_s = x->rig_time_s;
  it->fr.n_exp = run.n_exp;
  memcpy(it->fr.exposures_s, run.exposures_s, sizeof(double) * run.n_exp);
  it->fr.schedule_fp = btfd_spool_schedule_fp(s);
  it->fr.applied_unix_s = applied_unix_s;
  it->fr.shot_unix_s = shot_unix_s;
  const double t_spool = btf_now_s();
  char path[1200];
  if ((rc = btfd_spool_write(s, &it->fr, path, sizeof path, err))) {
    btfd_item_free(it);
    return btfd_error_wrap(err, rc, "step %d: spool write: ", k);
  }
  const double t_rec = btf_now_s();
  if (s->hooks.on_frame &&
      (rc = s->hooks.on_frame(s->hooks.user, s->spec.id, k, path, it->fr.checksum,
                              it->fr.rig_time_s))) {
    btfd_item_free(it);
    return btf_error_set(err, rc < 0 ? rc : BTF_EIO,
                         "step %d: the store did not record %s (frame kept, not recorded)", k,
                         path);
  }
  const double t_end = btf_now_s();
  pthread_mutex_lock(&s->mu);
  s->recorded[k] = 1;
  s->st.retakes += n_retakes;
  s->st.saturated += (long)n_sat;
  note_step_done(s, nc);
  s->tm.steps++;
  s->tm.merge_s += t_spool - t_merge;
  s->tm.spool_s += t_rec - t_spool;
  s->tm.record_s += t_end - t_rec;
  pthread_mutex_unlock(&s->mu);
  if ((rc = btfd_queue_push(s, it, 0))) {
    btfd_item_free(it);
    return btf_error_set(err, BTF_EBUSY,
                         "solver queue overflow at step %d (depth %d): the solver fell "
                         "behind; frames through step %d are spooled and recorded, resume "
                         "to continue",
                         k, s->q_cap, k);
  }
  emit_progress(s, k);
  return 0;
}

/* With s->mu held: waits until the solver sets *decided, or until a
 * command or a verdict comes first; returns *decided. */
static int wait_decision_locked(btfd_scan_t *s, const int *decided)
{
  while (!*decided && !s->abort_req && !s->stop_req && !s->pause_req && !s->solver_failed &&
         !s->early_stop_hit)
    pthread_cond_wait(&s->cv, &s->mu);
  return *decided;
}

/* "class": "auto"'s switch (switch.c): at step k >= probe_steps the
 * executor waits for the solver's choice on the first frames, then, where
 * it names another schedule, writes the amendment and walks that
 * schedule's steps not yet taken. Returns 1 when a command or a verdict
 * came first (the checkpoint then answers it, and the wait resumes after
 * it), else 0. A schedule that cannot be read, or an amendment that
 * cannot be written, keeps the probe's schedule (logged): the choice then
 * stays the final fit's, and nothing on disk says otherwise. */
static int await_switch(exec_ctx_t *x, int k)
{
  btfd_scan_t *s = x->s;
  pthread_mutex_lock(&s->mu);
  const int decided = wait_decision_locked(s, &s->cls_decided);
  char path[1024];
  snprintf(path, sizeof path, "%s", s->switch_path);
  pthread_mutex_unlock(&s->mu);
  if (!decided) return 1;
  /* the solver made the choice and will not touch spec's classes again
   * before the end marker: reading them here is safe */
  const char *probe = s->cls_probe, *chosen = s->spec.cls;
  btf_schedule_t alt = {0};
  btf_error_t err = {0};
  int *idx = NULL, n = 0, dropped = 0;
  int rc = path[0] ? btf_sched_read(path, &alt, &err) : 0;
  if (!rc && path[0]) rc = btfd_scan__alt_fits(&s->sched, &alt, &err);
  if (!rc && path[0]) {
    idx = malloc(sizeof(int) * (size_t)(alt.n_steps ? alt.n_steps : 1));
    if (!idx) rc = btf_error_set(&err, BTF_ENOMEM, "out of memory");
    else btfd_scan__amend_plan(&s->sched, k, &alt, s->spec.switch_extend, idx, &n, &dropped);
    if (!rc && k + n > s->n_cap)
      rc = btf_error_set(&err, BTF_ERANGE, "%d steps from step %d: room for %d", n, k, s->n_cap);
  }
  if (!rc)
    rc = btfd_scan__amend_write(s, probe, chosen, path, path[0] ? &alt : NULL, idx, n, k,
                                dropped, &err);
  if (rc) {
    BTF_WARN("scan", "%s: class auto: the %s schedule does not take over (%s): the %s schedule "
             "goes on", s->spec.id, chosen, err.msg, probe);
  } else if (path[0]) {
    btfd_scan__amend_steps(s, &alt, idx, n, k);
    pthread_mutex_lock(&s->mu);
    s->st.switch_at = k, s->st.switch_added = n, s->st.switch_dropped = dropped;
    const int total = s->st.steps_total;
    const double pred = s->sched.predicted_s;
    pthread_mutex_unlock(&s->mu);
    json_t *o = json_pack("{s:s,s:s,s:s,s:i,s:i,s:i,s:i,s:f}", "stage", "switch", "probe",
                          probe, "chosen", chosen, "at_step", k, "steps_added", n,
                          "steps_dropped", dropped, "steps_total", total, "predicted_rig_s",
                          pred);
    char *txt = o ? json_dumps(o, JSON_COMPACT) : NULL;
    json_decref(o);
    if (txt) btfd_scan__emit(s, "class", txt);
    free(txt);
    BTF_INFO("scan", "%s: class auto: the %s schedule takes over at step %d: %d of its steps "
             "not yet taken run instead of the %s schedule's last %d (%d steps in all, "
             "predicted rig time %.0f s)", s->spec.id, chosen, k, n, probe, dropped, total, pred);
  }
  pthread_mutex_lock(&s->mu);
  s->switch_done = 1;
  pthread_mutex_unlock(&s->mu);
  free(idx);
  btf_sched_free(&alt);
  return 0;
}

/* The fallback extension (fallback.c) at step fb_from: waits for the
 * solver's check of the default schedule's frames, then writes the
 * decision and, where it extends, walks the fallback's steps. Returns 1
 * when a command or a verdict came first (as await_switch). A decision
 * that cannot be written keeps the default schedule (logged): no frame of
 * an added step may exist without it. */
static int await_fallback(exec_ctx_t *x, int k)
{
  btfd_scan_t *s = x->s;
  pthread_mutex_lock(&s->mu);
  const int decided = wait_decision_locked(s, &s->fb_decided);
  s->fb_t0 = s->st.rig_elapsed_s;
  pthread_mutex_unlock(&s->mu);
  if (!decided) return 1;
  btf_error_t err = {0};
  if (btfd_scan__fallback_apply(s, &err)) {
    BTF_WARN("scan", "%s: the fallback decision cannot be written (%s): the default schedule "
             "ends the scan", s->spec.id, err.msg);
    pthread_mutex_lock(&s->mu);
    s->fb_extend = 0;
    pthread_mutex_unlock(&s->mu);
  } else if (s->fb_extend) {
    pthread_mutex_lock(&s->mu);
    const int total = s->st.steps_total;
    const double pred = s->sched.predicted_s;
    pthread_mutex_unlock(&s->mu);
    json_t *o = json_pack("{s:s,s:i,s:i,s:i,s:f,s:f}", "stage", "extend", "at_step", k,
                          "steps_added", s->fb_n, "steps_total", total, "predicted_rig_s", pred,
                          "budget_s", s->spec.fallback_budget_s);
    char *txt = o ? json_dumps(o, JSON_COMPACT) : NULL;
    json_decref(o);
    if (txt) btfd_scan__emit(s, "fallback", txt);
    free(txt);
    BTF_INFO("scan", "%s: the fallback's %d steps follow from step %d (rig-time budget %.0f s, "
             "%.0f s so far)", s->spec.id, s->fb_n, k, s->spec.fallback_budget_s,
             s->fb_t0);
  }
  pthread_mutex_lock(&s->mu);
  s->fb_done = 1;
  pthread_mutex_unlock(&s->mu);
  return 0;
}

/* The fallback's budget (scan.h fallback_budget_s): 1 when fallback step
 * k, at the mean time of the fallback steps so far (before the first, the
 * schedule's pro-rata prediction), would end past it; the reason is then
 * set. Both stand on the recorded frames' rig times, so a resumed scan
 * cuts where the live one would have. */
static int fallback_budget_reached(btfd_scan_t *s, int k)
{
  if (!s->fb_extend || k < s->fb_from || !(s->spec.fallback_budget_s > 0)) return 0;
  pthread_mutex_lock(&s->mu);
  const double t = s->st.rig_elapsed_s;
  const int done = k - s->fb_from;
  const double per = done > 0 ? (t - s->fb_t0) / done : s->fb_pred_s / (s->fb_n ? s->fb_n : 1);
  const int hit = t + per > s->spec.fallback_budget_s;
  if (hit)
    snprintf(s->early_reason, sizeof s->early_reason,
             "fallback: rig-time budget %.0f s: %d of its %d steps in %.0f s in all, the next "
             "(%.0f s) would pass it", s->spec.fallback_budget_s, done, s->fb_n, t, per);
  pthread_mutex_unlock(&s->mu);
  return hit;
}

/* The end marker was allocated at start (s->end_item), so ending a scan
 * never depends on an allocation succeeding. */
static void push_end(btfd_scan_t *s, int solve)
{
  btfd_item_t *it = s->end_item;
  s->end_item = NULL;
  it->end = 1;
  it->solve = solve;
  btfd_queue_push(s, it, 1);
}

void *btfd_executor_main(void *arg)
{
  btfd_scan_t *s = arg;
  exec_ctx_t x;
  memset(&x, 0, sizeof x);
  x.s = s;
  x.at_rot = -1;
  x.light = btf_rigdev_light(s->rig, &x.light_self);
  x.cam = btf_rigdev_camera(s->rig, &x.cam_self);
  x.stage = btf_rigdev_stage(s->rig, &x.stage_self);
  x.trig = btf_rigdev_trigger(s->rig, &x.trig_self);
  x.drive = malloc(sizeof(float) * s->sched.n_led);
  x.var = malloc(sizeof(float) * s->n_tx);
  x.last_id = calloc(s->n_cam, sizeof *x.last_id);
  x.raw_all = btf_alloc(sizeof(uint16_t) * (size_t)s->n_cam * BTF_EXPO_MAX_EXP * s->n_tx);
  x.hdr = calloc((size_t)s->n_cam, sizeof *x.hdr);
  btf_error_t err = {0};
  int act = ACT_GO;
  /* checked when the scan was loaded */
  const int expo_rc = btf_expo_init(&x.expo, &s->spec.cam, &s->spec.expo, &err);

  pthread_mutex_lock(&s->mu);
  int ch = btfd_scan__set_state_locked(s, BTFD_RUNNING);
  pthread_mutex_unlock(&s->mu);
  if (ch)
    btfd_scan__emit_state(s);

  if (expo_rc) {
    snprintf(x.fail_msg, sizeof x.fail_msg, "auto exposure: %.230s", err.msg);
    act = ACT_FAIL;
  } else if (!x.drive || !x.var || !x.last_id || !x.raw_all || !x.hdr) {
    btf_error_set(&err, BTF_ENOMEM, "out of memory");
    snprintf(x.fail_msg, sizeof x.fail_msg, "%.255s", err.msg);
    act = ACT_FAIL;
  } else if (replay(&x, &err)) {
    snprintf(x.fail_msg, sizeof x.fail_msg, "%.255s", err.msg);
    act = ACT_FAIL;
  }
  int k = 0;
  while (act == ACT_GO) {
    act = checkpoint(&x);
    if (act != ACT_GO)
      break;
    while (k < s->sched.n_steps && s->recorded[k])
      k++;
    if (!s->switch_done && s->spec.probe_steps > 0 && s->spec.n_alt > 0 &&
        k >= s->spec.probe_steps && k < s->sched.n_steps && await_switch(&x, k))
      continue;
    if (s->fb_from > 0 && !s->fb_done && k == s->fb_from && await_fallback(&x, k))
      continue;
    if (k < s->sched.n_steps && fallback_budget_reached(s, k)) {
      act = ACT_EARLY;
      break;
    }
    if (k == s->sched.n_steps) {
      act = ACT_DONE;
      break;
    }
    if (budget_reached(s, k)) {
      act = ACT_EARLY;
      break;
    }
    int rc = live_step(&x, k, &err);
    if (!rc || rc == BTF_ECANCELED)
      continue;
    if (rc == BTF_ESTATE && x.device_state) {
      lights_off(&x);
      pthread_mutex_lock(&s->mu);
      s->pause_req = 1;
      snprintf(s->pause_reason, sizeof s->pause_reason, "%.255s", err.msg);
      pthread_mutex_unlock(&s->mu);
      BTF_WARN("scan", "%s: paused: %s", s->spec.id, err.msg);
      continue;
    }
    snprintf(x.fail_msg, sizeof x.fail_msg, "%.255s", err.msg);
    act = ACT_FAIL;
  }

  lights_off(&x);
  const char *reason = "";
  int solve = 0, final_state = BTFD_FAILED;
  switch (act) {
  case ACT_DONE:
    reason = "schedule complete", solve = 1, final_state = BTFD_COMPLETED;
    break;
  case ACT_EARLY:
    reason = s->early_reason, solve = 1, final_state = BTFD_COMPLETED;
    break;
  case ACT_STOP:
    reason = "stopped by operator", solve = 1, final_state = BTFD_STOPPED;
    break;
  case ACT_ABORT:
    reason = "aborted by operator", final_state = BTFD_ABORTED;
    break;
  default:
    reason = "failed";
    break;
  }
  pthread_mutex_lock(&s->mu);
  snprintf(s->st.stop_reason, sizeof s->st.stop_reason, "%s", reason);
  if (act == ACT_FAIL)
    snprintf(s->st.message, sizeof s->st.message, "%s", x.fail_msg);
  const int have_frames = s->st.steps_done > 0;
  pthread_mutex_unlock(&s->mu);
  if (act == ACT_FAIL) {
    BTF_ERR("scan", "%s: failed: %s", s->spec.id, x.fail_msg);
    char *txt = NULL;
    json_t *o = json_pack("{s:s}", "message", x.fail_msg);
    if (o)
      txt = json_dumps(o, JSON_COMPACT), json_decref(o);
    if (txt)
      btfd_scan__emit(s, "error", txt);
    free(txt);
  }
  /* A stop before any frame has nothing to solve: STOPPED without result. */
  push_end(s, solve && have_frames);
  pthread_join(s->solver_thr, NULL);
  s->solver_started = 0;

  pthread_mutex_lock(&s->mu);
  if (solve && have_frames && !s->result_written) {
    final_state = BTFD_FAILED;
    snprintf(s->st.message, sizeof s->st.message, "%s",
             s->solver_msg[0] ? s->solver_msg : "no result was written");
  } else if (solve && !have_frames) {
    snprintf(s->st.message, sizeof s->st.message, "no frame captured: no result");
  } else if (solve && (s->st.warning[0] || isfinite(s->st.est_log_rmse))) {
    /* completed, and says so: the result's quality warning is the status
     * message the store keeps, with what the scan did on its way (the
     * fallback's steps, class auto's choice) after it; the warning gets
     * the room the rest leaves */
    char tail[200] = "";
    if (s->result_written && s->st.fallback_at)
      snprintf(tail, sizeof tail, "; fallback from step %d (%d of %d steps)", s->st.fallback_at,
               s->st.steps_done - s->st.fallback_at, s->st.fallback_added);
    const size_t l = strlen(tail);
    if (s->result_written && s->st.cls_chosen[0] && s->st.switch_at)
      snprintf(tail + l, sizeof tail - l, "; class %s (chosen by the frames; the %s schedule "
               "from step %d)", s->st.cls_chosen, s->st.cls_early, s->st.switch_at);
    else if (s->result_written && s->st.cls_chosen[0])
      snprintf(tail + l, sizeof tail - l, "; class %s (chosen by the frames)", s->st.cls_chosen);
    char head[64];
    if (!s->st.warning[0])
      snprintf(head, sizeof head, "quality ok: estimated log-RMSE %.3g", s->st.est_log_rmse);
    else if (isfinite(s->st.est_log_rmse))
      snprintf(head, sizeof head, "quality warning (estimated log-RMSE %.3g): ",
               s->st.est_log_rmse);
    else
      snprintf(head, sizeof head, "quality warning: ");
    const size_t cap = sizeof s->st.message - 1, hl = strlen(head);
    size_t tl = strlen(tail), wl = strlen(s->st.warning);
    if (hl + tl > cap) tl = cap - hl;
    if (hl + wl + tl > cap) wl = cap - hl - tl;
    memcpy(s->st.message, head, hl);
    memcpy(s->st.message + hl, s->st.warning, wl);
    memcpy(s->st.message + hl + wl, tail, tl);
    s->st.message[hl + wl + tl] = 0;
  } else if (solve && s->result_written && s->st.cls_chosen[0]) {
    /* no estimate, no warning: the choice alone */
    snprintf(s->st.message, sizeof s->st.message, "class %s (chosen by the frames)",
             s->st.cls_chosen);
  }
  s->st.queue_depth = s->q_len;
  ch = btfd_scan__set_state_locked(s, final_state);
  pthread_mutex_unlock(&s->mu);
  if (ch)
    btfd_scan__emit_state(s);
  {
    btfd_scan_timing_t t;
    btfd_scan__timing(s, &t);
    if (t.steps)
      BTF_INFO("scan",
               "%s: %s (%s); %ld retakes, %ld entries left saturated; per live step: rig %.1f ms, merge %.2f ms, spool %.2f ms, "
               "record %.2f ms, queue wait %.2f ms; solver %.2f ms per frame; final %s solve "
               "and result.exr %.2f s",
               s->spec.id, btfd_state_name(final_state), reason, s->st.retakes, s->st.saturated,
               1e3 * t.rig_s / t.steps,
               1e3 * t.merge_s / t.steps, 1e3 * t.spool_s / t.steps,
               1e3 * t.record_s / t.steps, 1e3 * t.queue_wait_s / t.steps,
               t.solver_frames ? 1e3 * t.solver_s / t.solver_frames : 0.0,
               s->logb.d ? "log" : "relative", t.final_s);
  }
  btf_cam_shot_free(&x.shot);
  free(x.drive), free(x.var), free(x.last_id);
  btf_free(x.raw_all);
  free(x.hdr);
  btf_expo_free(&x.expo);
  return NULL;
}
