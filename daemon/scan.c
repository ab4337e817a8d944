/* scan.c — one scan's lifetime: start (load and check basis and schedule
 * against the rig, start the threads), the commands, the status snapshot
 * and join. The walk itself is executor.c, the solving solver-thread.c.
 *
 * State machine (DESIGN §5). Only the executor thread changes s->st.state
 * (QUEUED -> RUNNING at its start, RUNNING <-> PAUSED at checkpoints, one
 * terminal state at its end); commands only set request flags under s->mu
 * and wake it, so there is one owner of the state. A command is valid in:
 *   pause:  queued, running (not already pausing)   immediate also cancels
 *                                                    the rig's current wait
 *   resume: paused, or running with a pause requested and not yet reached
 *   stop:   queued, running, paused
 *   abort:  queued, running, paused                  cancels the rig's wait
 * anything else is BTF_ESTATE. A terminal state never changes again.
 */
#include "daemon/scan-private.h"

#include <jansson.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char *const state_names[] = {"queued",  "running", "paused", "completed",
                                          "stopped", "aborted", "failed"};

const char *btfd_state_name(int state)
{
  if (state < 0 || state > BTFD_FAILED)
    return "unknown";
  return state_names[state];
}

int btfd_state_parse(const char *s)
{
  for (int i = 0; s && i <= BTFD_FAILED; i++)
    if (!strcmp(s, state_names[i]))
      return i;
  return -1;
}

int btfd_error_wrap(btf_error_t *err, int code, const char *fmt, ...)
{
  if (!err)
    return code;
  char inner[sizeof err->msg], pre[sizeof err->msg];
  snprintf(inner, sizeof inner, "%s", err->msg[0] ? err->msg : btf_strerror(code));
  va_list ap;
  va_start(ap, fmt);
  vsnprintf(pre, sizeof pre, fmt, ap);
  va_end(ap);
  err->code = code;
  snprintf(err->msg, sizeof err->msg, "%.*s%.*s", (int)(sizeof pre / 2), pre,
           (int)(sizeof inner / 2 - 1), inner);
  return code;
}

static int terminal(int st)
{
  return st >= BTFD_COMPLETED;
}

int btfd_scan__set_state_locked(btfd_scan_t *s, int state)
{
  if (s->st.state == state || terminal(s->st.state))
    return 0;
  s->st.state = state;
  pthread_cond_broadcast(&s->cv);
  return 1;
}

void btfd_scan__emit(btfd_scan_t *s, const char *type, const char *json)
{
  if (s->hooks.on_event)
    s->hooks.on_event(s->hooks.user, s->spec.id, type, json);
}

void btfd_scan__emit_state(btfd_scan_t *s)
{
  pthread_mutex_lock(&s->mu);
  json_t *o = json_pack("{s:s, s:s, s:s}", "state", btfd_state_name(s->st.state), "message",
                        s->st.message, "stop_reason", s->st.stop_reason);
  pthread_mutex_unlock(&s->mu);
  char *txt = o ? json_dumps(o, JSON_COMPACT) : NULL;
  json_decref(o);
  if (txt)
    btfd_scan__emit(s, "state", txt);
  free(txt);
}

void btfd_scan__timing(btfd_scan_t *s, btfd_scan_timing_t *out)
{
  pthread_mutex_lock(&s->mu);
  *out = s->tm;
  pthread_mutex_unlock(&s->mu);
}

static void scan_free_parts(btfd_scan_t *s)
{
  btf_sched_free(&s->sched);
  btf_factor_free(&s->basis);
  btf_logbasis_free(&s->logb);
  for (int k = 0; k < BTFD_ALT_MAX; k++) btf_logbasis_free(&s->alt_logb[k]);
  free(s->recorded);
  free(s->early_json);
  free(s->fb_json);
  free(s->fb_steps);
  btfd_item_free(s->end_item);
  if (s->q) {
    for (int i = 0; i < s->q_len; i++)
      btfd_item_free(s->q[(s->q_head + i) % s->q_cap]);
    free(s->q);
  }
  pthread_mutex_destroy(&s->mu);
  pthread_cond_destroy(&s->cv);
  free(s);
}

/* The final log fit's basis: a log-SVD basis of this rig that records its
 * training (the prior's spread and the cap), checked before the first
 * frame rather than when the rig time is spent. */
static int load_log_basis(btfd_scan_t *s, const btfd_scan_spec_t *spec, btf_error_t *err)
{
  int rc = btf_logbasis_load(spec->log_basis_path, s->geom, &s->logb, err);
  if (rc) return btfd_error_wrap(err, rc, "scan spec \"log_basis_path\": ");
  if (spec->n_alt < 0 || spec->n_alt > BTFD_ALT_MAX) {
    btf_logbasis_free(&s->logb);
    return btf_error_set(err, BTF_EINVAL, "scan spec: \"n_alt\" %d: 0..%d", spec->n_alt,
                         BTFD_ALT_MAX);
  }
  /* the other classes' log bases: checked (and held) from the start */
  for (int k = 0; k < spec->n_alt; k++) {
    rc = btf_logbasis_load(spec->alt_log_basis[k], s->geom, &s->alt_logb[k], err);
    if (rc) {
      for (int j = 0; j <= k; j++) btf_logbasis_free(&s->alt_logb[j]);
      btf_logbasis_free(&s->logb);
      return btfd_error_wrap(err, rc, "scan spec: class %s's log basis: ", spec->alt_cls[k]);
    }
  }
  if (!(spec->log_gamma >= 0) || !isfinite(spec->log_gamma) ||
      (spec->log_gamma > 0 && spec->log_rank < 1)) {
    btf_logbasis_free(&s->logb);
    return btf_error_set(err, BTF_EINVAL, "scan spec: \"log_gamma\" %g must be >= 0, and "
                         "\"log_rank\" %d >= 1 with it", spec->log_gamma, spec->log_rank);
  }
  return 0;
}

/* Room in the schedule for a switch (switch.c): with probe_steps > 0, a
 * class whose schedule can take over (the same code and rig) can add all
 * of its steps, so steps gets room for the longest once, here, and never
 * moves while the threads run. A schedule that cannot take over is left
 * out of the switch with a warning; its class still takes part in the
 * choice. */
static int switch_room(btfd_scan_t *s, btf_error_t *err)
{
  btfd_scan_spec_t *sp = &s->spec;
  int most = 0;
  if (sp->probe_steps == BTFD_PROBE_LIVE) {
    sp->probe_steps = btf_logest_min_steps(s->d, s->n_cam);
  }
  if (sp->probe_steps < 0 || sp->probe_steps > 100000)
    return btf_error_set(err, BTF_EINVAL, "scan spec: \"probe_steps\" %d: 0..100000, or "
                         "BTFD_PROBE_LIVE", sp->probe_steps);
  for (int j = 0; j < sp->n_alt; j++) {
    if (sp->probe_steps <= 0) sp->alt_schedule[j][0] = 0;
    if (!sp->alt_schedule[j][0]) continue;
    btf_schedule_t alt;
    btf_error_t e = {0};
    int rc = btf_sched_read(sp->alt_schedule[j], &alt, &e);
    if (!rc) {
      rc = btfd_scan__alt_fits(&s->sched, &alt, &e);
      if (!rc && alt.n_steps > most) most = alt.n_steps;
      btf_sched_free(&alt);
    }
    if (rc) {
      BTF_WARN("scan", "%s: class auto: the %s schedule cannot take over (%s): that class is "
               "chosen on the frames, with no switch", sp->id, sp->alt_cls[j], e.msg);
      sp->alt_schedule[j][0] = 0;
    }
  }
  s->n_cap = s->sched.n_steps + most;
  if (most) {
    btf_sched_step_t *st = realloc(s->sched.steps, sizeof *st * (size_t)s->n_cap);
    if (!st) return btf_error_set(err, BTF_ENOMEM, "out of memory");
    s->sched.steps = st;
  }
  return 0;
}

/* Checks what start is given against the rig; errors name the field. */
static int load(btfd_scan_t *s, const btfd_scan_spec_t *spec, btf_error_t *err)
{
  int rc;
  if (!spec->id[0] || memchr(spec->id, 0, sizeof spec->id) == NULL)
    return btf_error_set(err, BTF_EINVAL, "scan spec: \"id\" is empty or not terminated");
  if (!spec->scan_dir[0])
    return btf_error_set(err, BTF_EINVAL, "scan spec: \"scan_dir\" is empty");
  if (spec->early_stop && !(spec->target_err > 0) && !(spec->target_log_rmse > 0) &&
      !(spec->stop_gain > 0) && !(spec->plateau_steps > 0 && spec->plateau_rel > 0))
    return btf_error_set(err, BTF_EINVAL,
                         "scan spec: \"early_stop\" needs target_err > 0, target_log_rmse > 0, "
                         "stop_gain > 0 or plateau_rel > 0 with plateau_steps > 0");
  if (spec->target_log_rmse < 0 || !isfinite(spec->target_log_rmse))
    return btf_error_set(err, BTF_EINVAL, "scan spec: \"target_log_rmse\" must be finite and "
                         ">= 0");
  if (!(spec->budget_s >= 0) || !isfinite(spec->budget_s))
    return btf_error_set(err, BTF_EINVAL, "scan spec: \"budget_s\" must be finite and >= 0");
  if (!(spec->stop_gain >= 0 && spec->stop_gain < 1))
    return btf_error_set(err, BTF_EINVAL, "scan spec: \"stop_gain\" must be in [0, 1)");
  if (spec->early_stop && (spec->target_log_rmse > 0 || spec->stop_gain > 0) &&
      !(spec->est.e0 > 0))
    return btf_error_set(err, BTF_EINVAL,
                         "scan spec: \"%s\" needs the calibrated estimate, which only a "
                         "default schedule with the log fit has",
                         spec->target_log_rmse > 0 ? "target_log_rmse" : "stop_gain");
  if (spec->target_err < 0 || !isfinite(spec->target_err) || spec->plateau_rel < 0 ||
      !isfinite(spec->plateau_rel) || spec->plateau_steps < 0)
    return btf_error_set(err, BTF_EINVAL,
                         "scan spec: \"target_err\", \"plateau_rel\", \"plateau_steps\" must "
                         "be finite and >= 0");
  if (spec->solver_queue_len < 0 || spec->solver_queue_len > 4096)
    return btf_error_set(err, BTF_EINVAL, "scan spec: \"solver_queue_len\" %d not in 0..4096",
                         spec->solver_queue_len);
  s->geom = btf_rigdev_geometry(s->rig);
  if (!s->geom)
    return btf_error_set(err, BTF_EINVAL, "scan: the rig device has no geometry");
  if ((rc = btf_factor_read(spec->basis_path, &s->basis, err)))
    return btfd_error_wrap(err, rc, "scan spec \"basis_path\": ");
  if (!btf_rig_equal(&s->basis.rig, s->geom))
    return btf_error_set(err, BTF_EMISMATCH,
                         "scan spec \"basis_path\": the basis is for rig \"%s\", not this "
                         "rig (\"%s\")",
                         s->basis.rig.name, s->geom->name);
  if ((rc = btf_sched_read(spec->schedule_path, &s->sched, err)))
    return btfd_error_wrap(err, rc, "scan spec \"schedule_path\": ");
  if (spec->log_basis_path[0] && (rc = load_log_basis(s, spec, err)))
    return rc;
  s->d = s->basis.d;
  s->n_lv = btf_rig_n_lv(s->geom);
  s->n_cam = s->geom->n_cam;
  s->n_tx = btf_rig_n_tx(s->geom);
  if (s->sched.rig_fp != btf_rig_fingerprint(s->geom))
    return btf_error_set(err, BTF_EMISMATCH,
                         "schedule: rig_fingerprint %016llx is not this rig's (%016llx)",
                         (unsigned long long)s->sched.rig_fp,
                         (unsigned long long)btf_rig_fingerprint(s->geom));
  uint64_t bfp = btf_sched_basis_fingerprint(s->basis.U, s->n_lv, s->d, s->basis.sigma);
  if (s->sched.basis_fp != bfp)
    return btf_error_set(err, BTF_EMISMATCH,
                         "schedule: basis_fingerprint %016llx is not the basis's (%016llx)",
                         (unsigned long long)s->sched.basis_fp, (unsigned long long)bfp);
  if (s->sched.n_led != s->geom->n_led || s->sched.n_rot != s->geom->n_rot)
    return btf_error_set(err, BTF_EMISMATCH, "schedule: %d LEDs x %d rotations, rig has %d x %d",
                         s->sched.n_led, s->sched.n_rot, s->geom->n_led, s->geom->n_rot);
  if (s->sched.n_steps <= 0)
    return btf_error_set(err, BTF_EINVAL, "schedule: no steps");
  s->spool_fp = btf_sched_fingerprint(&s->sched);
  void *cself;
  const btf_camera_ops_t *cam = btf_rigdev_camera(s->rig, &cself);
  if (cam->n_cam && cam->n_cam(cself) != s->n_cam)
    return btf_error_set(err, BTF_EMISMATCH, "camera array has %d cameras, the rig %d",
                         cam->n_cam(cself), s->n_cam);
  s->spec = *spec;
  /* a resumed class auto scan's switch: its schedule and class as its
   * frames were taken */
  if ((rc = switch_room(s, err)) || (rc = btfd_scan__amend_load(s, err)) ||
      (rc = btfd_scan__fallback_load(s, err)))
    return rc;
  if (spec->recorded && spec->n_recorded_len != s->sched.n_steps)
    return btf_error_set(err, BTF_EINVAL,
                         "scan spec: \"recorded\" has %d flags, the schedule %d steps",
                         spec->n_recorded_len, s->sched.n_steps);
  s->recorded = calloc(s->n_cap, 1);
  if (!s->recorded)
    return btf_error_set(err, BTF_ENOMEM, "out of memory");
  for (int k = 0; spec->recorded && k < s->sched.n_steps; k++)
    s->recorded[k] = spec->recorded[k] != 0;
  if (s->spec.cam.full_well_e == 0) s->spec.cam = btf_cam_model_default();
  if (s->spec.expo.max_bracket == 0) s->spec.expo = btf_expo_opts_default();
  if ((rc = btf_cam_check(&s->spec.cam, err)) || (rc = btf_expo_check(&s->spec.expo, err)))
    return btfd_error_wrap(err, rc, "scan spec: ");
  s->spec.recorded = s->recorded;
  s->spec.n_recorded_len = s->sched.n_steps;
  snprintf(s->frames_dir, sizeof s->frames_dir, "%s/frames", spec->scan_dir);
  if ((rc = btf_mkdir_p(s->frames_dir, err)))
    return btfd_error_wrap(err, rc, "scan spec \"scan_dir\": ");
  s->q_cap = spec->solver_queue_len > 0 ? spec->solver_queue_len : 8;
  s->q = calloc(s->q_cap, sizeof *s->q);
  s->end_item = calloc(1, sizeof *s->end_item);
  if (!s->q || !s->end_item)
    return btf_error_set(err, BTF_ENOMEM, "out of memory");
  return 0;
}

int btfd_scan_start(btf_rigdev_t *rig, const btfd_scan_spec_t *spec,
                    const btfd_scan_hooks_t *hooks, btfd_scan_t **out, btf_error_t *err)
{
  if (!rig || !spec || !out)
    return btf_error_set(err, BTF_EINVAL, "scan: NULL argument");
  *out = NULL;
  btfd_scan_t *s = calloc(1, sizeof *s);
  if (!s)
    return btf_error_set(err, BTF_ENOMEM, "out of memory");
  s->budget_n0 = -1;
  pthread_mutex_init(&s->mu, NULL);
  pthread_cond_init(&s->cv, NULL);
  s->rig = rig;
  if (hooks)
    s->hooks = *hooks;
  int rc = load(s, spec, err);
  if (rc) {
    scan_free_parts(s);
    return rc;
  }
  /* a simulated rig knows the truth: the console draws and scores the
   * result against it (scan_dir/truth, the stored BTF's directory) */
  char truth[1100];
  if (btf_rigdev_sim_truth(rig, truth, sizeof truth) == 0) {
    char tp[1200];
    btf_error_t te = {0};
    snprintf(tp, sizeof tp, "%s/truth", spec->scan_dir);
    if (btf_write_text_atomic(tp, truth, &te))
      BTF_WARN("scan", "%s: %s (the console will not show the truth)", spec->id, te.msg);
  }
  btf_rigdev_health_t h;
  btf_rigdev_health(rig, &h);
  s->st.state = BTFD_QUEUED;
  s->st.steps_total = s->sched.n_steps;
  s->st.rig_remaining_s = s->sched.predicted_s;
  s->st.running_err = NAN;
  s->st.final_err = NAN;
  s->st.est_log_rmse = NAN;
  s->st.est_full_log_rmse = NAN;
  snprintf(s->st.backends, sizeof s->st.backends, "light=%.24s camera=%.24s stage=%.24s trigger=%.24s",
           h.light, h.camera, h.stage, h.trigger[0] ? h.trigger : "none");
  btf_rigdev_cancel(rig, 0);
  /* counted before the executor starts: it writes recorded[] (under mu) */
  int n_rec = 0;
  for (int k = 0; k < s->sched.n_steps; k++)
    n_rec += s->recorded[k];
  if (pthread_create(&s->solver_thr, NULL, btfd_solver_main, s)) {
    scan_free_parts(s);
    return btf_error_set(err, BTF_ENOMEM, "scan: cannot start the solver thread");
  }
  s->solver_started = 1;
  if (pthread_create(&s->exec_thr, NULL, btfd_executor_main, s)) {
    btfd_item_t *it = s->end_item;
    s->end_item = NULL;
    it->end = 1;
    btfd_queue_push(s, it, 1);
    pthread_join(s->solver_thr, NULL);
    scan_free_parts(s);
    return btf_error_set(err, BTF_ENOMEM, "scan: cannot start the executor thread");
  }
  s->exec_started = 1;
  BTF_INFO("scan", "%s: started (%d steps, %d recorded, %s)", s->spec.id, s->sched.n_steps,
           n_rec, s->st.backends);
  *out = s;
  return 0;
}

/* Commands: see the table in the file comment. */
int btfd_scan_pause(btfd_scan_t *s, int immediate)
{
  int rc = 0;
  pthread_mutex_lock(&s->mu);
  int st = s->st.state;
  if ((st != BTFD_QUEUED && st != BTFD_RUNNING) || s->pause_req || s->stop_req ||
      s->abort_req) {
    rc = BTF_ESTATE;
  } else {
    s->pause_req = 1;
    s->pause_immediate = immediate != 0;
    s->pause_reason[0] = 0;
    if (immediate)
      btf_rigdev_cancel(s->rig, 1);
    pthread_cond_broadcast(&s->cv);
  }
  pthread_mutex_unlock(&s->mu);
  return rc;
}

int btfd_scan_resume(btfd_scan_t *s)
{
  int rc = 0;
  pthread_mutex_lock(&s->mu);
  if (!s->pause_req || terminal(s->st.state) || s->stop_req || s->abort_req) {
    rc = BTF_ESTATE;
  } else {
    s->pause_req = 0;
    s->pause_immediate = 0;
    pthread_cond_broadcast(&s->cv);
  }
  pthread_mutex_unlock(&s->mu);
  return rc;
}

int btfd_scan_stop(btfd_scan_t *s)
{
  int rc = 0;
  pthread_mutex_lock(&s->mu);
  if (terminal(s->st.state) || s->stop_req || s->abort_req) {
    rc = BTF_ESTATE;
  } else {
    s->stop_req = 1;
    pthread_cond_broadcast(&s->cv);
  }
  pthread_mutex_unlock(&s->mu);
  return rc;
}

int btfd_scan_abort(btfd_scan_t *s)
{
  int rc = 0;
  pthread_mutex_lock(&s->mu);
  if (terminal(s->st.state) || s->abort_req) {
    rc = BTF_ESTATE;
  } else {
    s->abort_req = 1;
    btf_rigdev_cancel(s->rig, 1);
    pthread_cond_broadcast(&s->cv);
  }
  pthread_mutex_unlock(&s->mu);
  return rc;
}

void btfd_scan_status(btfd_scan_t *s, btfd_scan_status_t *out)
{
  pthread_mutex_lock(&s->mu);
  *out = s->st;
  pthread_mutex_unlock(&s->mu);
}

int btfd_scan_join(btfd_scan_t *s)
{
  if (s->exec_started && !s->joined) {
    pthread_join(s->exec_thr, NULL);
    s->joined = 1;
  }
  pthread_mutex_lock(&s->mu);
  int st = s->st.state;
  pthread_mutex_unlock(&s->mu);
  return st;
}

void btfd_scan_free(btfd_scan_t *s)
{
  if (!s)
    return;
  if (s->exec_started && !s->joined) {
    btfd_scan_abort(s);
    btfd_scan_join(s);
  }
  scan_free_parts(s);
}
