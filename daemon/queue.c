/* queue.c — the dispatcher thread (see queue.h for the model).
 *
 * Lock order: q->mu, then whatever btfd_scan_status takes inside the scan.
 * Scan hooks run on the scan's threads and never take q->mu while the
 * dispatcher waits in join holding nothing, so there is no cycle: the
 * dispatcher holds q->mu only to publish or clear q->scan. */
#include "daemon/queue.h"
#include "daemon/defaults.h"
#include "config/config.h"
#include "patterns/patterns.h"

#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define UNREC_MAX 16
#define DOME_RETRY_FIRST_S 0.5
#define DOME_RETRY_MAX_S 10.0

struct btfd_queue {
  const btfd_config_t *cfg;
  btfd_store_t *store;
  btfd_publish_fn pub;
  void *pub_user;
  btf_rig_t rig;
  btf_kv_t kv;
  btfd_classes_t *classes;     /* the classes a default scan may name (classes.h) */
  pthread_t thread;
  pthread_mutex_t mu;
  pthread_cond_t cv;
  int quit, kicked;
  /* under mu */
  btfd_scan_t *scan;
  btf_rigdev_t *dev;
  char cur_id[40];
  char phase[32];
  char preparing[200];         /* what a preparing scan waits for (snapshot) */
  int abort_prep;              /* an abort arrived while the scan prepared its defaults */
  int have_rig;
  btf_rigdev_health_t health;
  char rig_error[256];
  long scans_run, scans_failed, frames_recorded;
  int max_ns, n_pat;           /* the default code's candidates: n_rot x n_pat (start) */
  btf_cam_model_t sim_cam;     /* the simulated devices' physics (btfd_queue_sim_physics) */
  btf_timing_t sim_tim;
  /* A scan ended with its LEDs-off unconfirmed: the dome may be lit. Until
   * an off is confirmed the dispatcher retries it and starts no scan. */
  int dome_lit;
  char dome_lit_why[256];
  double dome_retry_at, dome_retry_s;
  long dome_off_tries;
  /* Final states the store refused (a full disk): held here, shown by the
   * REST layer over the store's "running", and written once it can be. */
  int n_unrec;
  struct unrec {
    char id[40], msg[256], reason[128];
    int state;
    double final_err;
    long retries;
  } unrec[UNREC_MAX];
};

static void publish(btfd_queue_t *q, const char *id, const char *type, json_t *j)
{
  char *s = json_dumps(j, JSON_COMPACT);
  json_decref(j);
  if (s && q->pub) q->pub(q->pub_user, id, type, s);
  free(s);
}

static void publish_state(btfd_queue_t *q, const char *id, int state, const char *msg)
{
  publish(q, id, "state", json_pack("{s:s,s:s,s:s}", "id", id, "state", btfd_state_name(state),
                                    "message", msg ? msg : ""));
}

/* ---- scan hooks ------------------------------------------------------------ */

static int on_frame(void *user, const char *id, int step, const char *path, uint64_t checksum,
                    double rig_time_s)
{
  btfd_queue_t *q = user;
  btf_error_t err = {0};
  int rc = btfd_store_record_frame(q->store, id, step, path, checksum, rig_time_s,
                                   q->rig.n_cam, &err);
  if (rc) {
    BTF_ERR("queue", "scan %s: step %d not recorded: %s", id, step, err.msg);
    return rc;
  }
  pthread_mutex_lock(&q->mu);
  q->frames_recorded++;
  pthread_mutex_unlock(&q->mu);
  publish(q, id, "frame", json_pack("{s:s,s:i,s:f}", "id", id, "step", step, "rig_time_s",
                                    rig_time_s));
  return 0;
}

static void on_event(void *user, const char *id, const char *type, const char *json)
{
  btfd_queue_t *q = user;
  if (!strcmp(type, "state")) {
    /* Paused and running are mirrored into the store as they happen; final
     * states are written after join, with the history. */
    json_t *j = json_loads(json, 0, NULL);
    const char *st = j ? json_string_value(json_object_get(j, "state")) : NULL;
    int s = st ? btfd_state_parse(st) : -1;
    if (s == BTFD_PAUSED || s == BTFD_RUNNING) {
      const char *m = json_string_value(json_object_get(j, "message"));
      btfd_store_set_state(q->store, id, s, m ? m : "", NULL);
    }
    json_decref(j);
  }
  if (!strcmp(type, "class") || !strcmp(type, "fallback")) {
    /* a switch of schedule, or the fallback's steps: the history's step
     * count follows it */
    json_t *j = json_loads(json, 0, NULL);
    json_t *n = json_object_get(j, "steps_total");
    btf_error_t err = {0};
    if (json_is_integer(n) &&
        btfd_store_set_steps_total(q->store, id, (int)json_integer_value(n), &err))
      BTF_WARN("queue", "scan %s: steps_total not stored: %s", id, err.msg);
    json_decref(j);
  }
  if (q->pub) q->pub(q->pub_user, id, type, json);
}

/* ---- one scan ---------------------------------------------------------------- */

static int opt_int(json_t *o, const char *k, int dflt)
{
  json_t *v = json_object_get(o, k);
  return json_is_integer(v) ? (int)json_integer_value(v) : dflt;
}
static double opt_real(json_t *o, const char *k, double dflt)
{
  json_t *v = json_object_get(o, k);
  return json_is_number(v) ? json_number_value(v) : dflt;
}

static int resolve_library(const btfd_config_t *cfg, const char *kind, const char *name,
                           char *out, size_t n, btf_error_t *err)
{
  if (snprintf(out, n, "%s/library/%s", cfg->state_dir, name) >= (int)n)
    return btf_error_set(err, BTF_ERANGE, "%s '%s': its path in the state directory is longer "
                         "than %zu bytes", kind, name, n - 1);
  if (!btf_path_exists(out))
    return btf_error_set(err, BTF_ENOTFOUND, "%s '%s' is not in the state directory's "
                         "library/", kind, name);
  return 0;
}

static void finish(btfd_queue_t *q, const char *id, int state, const char *msg,
                   const char *reason, double final_err, long retries)
{
  btf_error_t err = {0};
  if (btfd_store_finish(q->store, id, state, msg, reason, final_err, retries, &err)) {
    BTF_ERR("queue", "scan %s: final state not stored (%s): held until the store can be "
            "written", id, err.msg);
    pthread_mutex_lock(&q->mu);
    if (q->n_unrec < UNREC_MAX) {
      struct unrec *u = &q->unrec[q->n_unrec++];
      snprintf(u->id, sizeof u->id, "%s", id);
      snprintf(u->msg, sizeof u->msg, "%.255s", msg ? msg : "");
      snprintf(u->reason, sizeof u->reason, "%.127s", reason ? reason : "");
      u->state = state, u->final_err = final_err, u->retries = retries;
    }
    pthread_mutex_unlock(&q->mu);
  }
  publish_state(q, id, state, msg);
  BTF_INFO("queue", "scan %s %s%s%s", id, btfd_state_name(state), msg && *msg ? ": " : "",
           msg ? msg : "");
}

/* What a scan waits for before its first step (a class's first build takes
 * minutes): the snapshot's preparing line, a state event and the log. */
static void say_preparing(btfd_queue_t *q, const char *id, const char *why)
{
  pthread_mutex_lock(&q->mu);
  snprintf(q->preparing, sizeof q->preparing, "%s", why);
  pthread_mutex_unlock(&q->mu);
  publish_state(q, id, BTFD_RUNNING, why);
  BTF_INFO("queue", "scan %s: %s", id, why);
}

/* "class": "auto": every other class's log basis, and its calibration on
 * the probe's schedule, into spec (built on first use; the choice needs
 * nothing else of theirs, so with auto_switch off no basis or schedule of
 * theirs is built; with it on, their whole defaults and schedules). A
 * lab's class that cannot be built (its directory gone) is left out of the
 * choice with a warning; a built-in one that fails fails the scan. */
static int auto_classes(btfd_queue_t *q, const btfd_config_t *cfg, btfd_scan_spec_t *spec,
                        int n_s, btf_error_t *err)
{
  btfd_class_t k;
  spec->n_alt = 0;
  for (int i = 0; btfd_classes_at(q->classes, i, &k); i++) {
    if (!strcmp(k.name, spec->cls) || btfd_config_auto_excluded(cfg, k.name)) continue;
    if (spec->n_alt == BTFD_ALT_MAX) {
      BTF_WARN("queue", "scan %s: class auto: only %d classes besides %s are compared; %s and "
               "after are left out", spec->id, BTFD_ALT_MAX, spec->cls, k.name);
      break;
    }
    const int a = spec->n_alt;
    btf_error_t e = {0};
    /* a class built now takes minutes: the scan says which, as it does for
     * its own class (run_scan) */
    btfd_class_info_t ci;
    if (!btfd_defaults_class_info(cfg, &q->rig, &k, &ci, &e) &&
        (cfg->auto_switch ? strcmp(ci.state, "ready") != 0 : !ci.have_log_basis)) {
      char why[200];
      snprintf(why, sizeof why, "preparing: class auto: building the %s class's %s, on its "
               "first use", k.name, cfg->auto_switch ? "defaults" : "log basis");
      say_preparing(q, spec->id, why);
    }
    memset(&e, 0, sizeof e);
    /* the switch needs the class's schedule, so its whole defaults (basis,
     * schedule, log basis, calibration); the choice alone, its log basis */
    char basis[1024];
    int rc = cfg->auto_switch
                 ? btfd_defaults_get(cfg, &q->rig, &k, n_s, basis, sizeof basis,
                                     spec->alt_schedule[a], sizeof spec->alt_schedule[a],
                                     spec->alt_log_basis[a], sizeof spec->alt_log_basis[a], NULL,
                                     &spec->alt_sched_est[a], &e)
                 : btfd_defaults_log_basis(cfg, &q->rig, &k, spec->alt_log_basis[a],
                                           sizeof spec->alt_log_basis[a], &e);
    if (!rc)
      rc = btfd_defaults_cross_cal(cfg, &q->rig, &k, spec->schedule_path, spec->alt_log_basis[a],
                                   &spec->alt_est[a], &e);
    if (rc == BTF_ECANCELED) return btf_error_set(err, rc, "%s", e.msg);
    if (rc && k.dir[0]) {
      BTF_WARN("queue", "scan %s: class auto: %s left out of the choice: %s", spec->id, k.name,
               e.msg);
      continue;
    }
    if (rc) return btf_error_set(err, rc, "class auto: %s: %s", k.name, e.msg);
    snprintf(spec->alt_cls[a], sizeof spec->alt_cls[a], "%s", k.name);
    spec->n_alt++;
  }
  BTF_INFO("queue", "scan %s: class auto: the %s schedule, %d other classes to choose from",
           spec->id, spec->cls, spec->n_alt);
  return 0;
}

static void run_scan(btfd_queue_t *q, btfd_scan_rec_t *rec)
{
  const btfd_config_t *cfg = q->cfg;
  btfd_config_t *own_cfg = NULL; /* a scan's own code (below) */
  btf_error_t err = {0};
  btfd_scan_spec_t spec;
  memset(&spec, 0, sizeof spec);
  uint8_t *recorded = NULL;
  btf_rigdev_t *dev = NULL;
  btfd_scan_t *scan = NULL;
  json_t *opt = json_loads(rec->options, 0, NULL);
  int rc = 0;

  pthread_mutex_lock(&q->mu);
  snprintf(q->cur_id, sizeof q->cur_id, "%s", rec->id);
  snprintf(q->phase, sizeof q->phase, "preparing");
  q->scans_run++;
  pthread_mutex_unlock(&q->mu);
  btfd_store_set_running(q->store, rec->id, rec->steps_total, "", NULL);
  publish_state(q, rec->id, BTFD_RUNNING, rec->resumes ? "resuming" : "preparing");
  BTF_INFO("queue", "scan %s (sample %s) starting%s", rec->id, rec->sample,
           rec->resumes ? ", resuming from its recorded frames" : "");

  snprintf(spec.id, sizeof spec.id, "%s", rec->id);
  snprintf(spec.sample, sizeof spec.sample, "%s", rec->sample);
  if (snprintf(spec.scan_dir, sizeof spec.scan_dir, "%s/scans/%s", cfg->state_dir, rec->id) >=
      (int)sizeof spec.scan_dir)
    rc = btf_error_set(&err, BTF_ERANGE, "the scan directory (state directory %s) is longer "
                       "than %zu bytes", cfg->state_dir, sizeof spec.scan_dir - 1);
  const char *bname = json_string_value(json_object_get(opt, "basis"));
  const char *sname = json_string_value(json_object_get(opt, "schedule"));
  const char *lname = json_string_value(json_object_get(opt, "log_basis"));
  const char *ff = json_string_value(json_object_get(opt, "final_fit"));
  /* The final fit (http.c checked the combination): a named log basis, or
   * the defaults' own for a default scan when final_fit is log; a library
   * basis without a log basis gets the relative solve. */
  const int want_log = lname || (ff ? !strcmp(ff, "log") : (cfg->final_log && !bname));
  if (!rc && lname)
    rc = resolve_library(cfg, "log_basis", lname, spec.log_basis_path,
                         sizeof spec.log_basis_path, &err);
  if (!rc && bname && sname) {
    rc = resolve_library(cfg, "basis", bname, spec.basis_path, sizeof spec.basis_path, &err);
    if (!rc)
      rc = resolve_library(cfg, "schedule", sname, spec.schedule_path,
                           sizeof spec.schedule_path, &err);
  } else if (!rc) {
    const int own_log = want_log && !lname;
    /* http.c stored the class at submit; a scan queued before the classes
     * has none and was a leather's */
    const char *cls = json_string_value(json_object_get(opt, "class"));
    /* auto: the scan runs its probe class's schedule, and the final fit
     * chooses between every class's log basis (solver-thread.c) */
    const int is_auto = cls && !strcmp(cls, "auto");
    const char *probe = json_string_value(json_object_get(opt, "probe_class"));
    if (is_auto) cls = probe ? probe : "leather";
    snprintf(spec.cls, sizeof spec.cls, "%s", cls ? cls : "leather");
    btfd_class_t klass;
    if (!btfd_classes_get(q->classes, spec.cls, &klass))
      rc = btf_error_set(&err, BTF_ENOTFOUND, "class '%s' is no longer known", spec.cls);
    /* a class's first scan builds its defaults (minutes): the scan says so */
    btfd_class_info_t ci;
    btf_error_t ie = {0};
    if (!rc && !btfd_defaults_class_info(cfg, &q->rig, &klass, &ci, &ie) &&
        strcmp(ci.state, "ready")) {
      char why[200];
      snprintf(why, sizeof why, "preparing: waiting for the %s class's defaults (%s), built on "
               "its first scan%s", spec.cls, !strcmp(ci.state, "building") ? "another scan is "
               "building them" : cfg->fallback[0] ? "basis, schedule, estimate and fallback"
                                                  : "basis, schedule and estimate",
               is_auto ? (cfg->auto_switch ? "; class auto: every class's defaults too"
                                           : "; class auto: every class's log basis too")
                       : "");
      say_preparing(q, rec->id, why);
    }
    /* the code fixed at submit (http.c), where it is not btfd's own now, and
     * the scan's rotations: the defaults of a config naming them, built
     * beside the others' */
    const char *code = json_string_value(json_object_get(opt, "code"));
    json_t *rots = json_object_get(opt, "rotations");
    if (!rc && ((code && strcmp(code, cfg->code)) || json_array_size(rots) > 0)) {
      if (strlen(code) >= sizeof cfg->code || !(own_cfg = malloc(sizeof *own_cfg))) {
        rc = btf_error_set(&err, BTF_ENOMEM, "code '%.40s': out of memory", code);
      } else {
        *own_cfg = *cfg; /* shallow: read only, never freed but the struct */
        if (code) snprintf(own_cfg->code, sizeof own_cfg->code, "%s", code);
        /* http.c checked the rotations at submit: distinct, on the rig */
        size_t i;
        json_t *v;
        json_array_foreach(rots, i, v) own_cfg->rot_mask |= 1ull << json_integer_value(v);
        cfg = own_cfg;
      }
    }
    if (!rc)
      rc = btfd_defaults_get(cfg, &q->rig, &klass, opt_int(opt, "n_s", 0), spec.basis_path,
                           sizeof spec.basis_path, spec.schedule_path,
                           sizeof spec.schedule_path, own_log ? spec.log_basis_path : NULL,
                           sizeof spec.log_basis_path, NULL, own_log ? &spec.est : NULL, &err);
    if (!rc && is_auto && !own_log)
      rc = btf_error_set(&err, BTF_EINVAL, "class auto chooses between the classes' log bases, "
                         "and this scan's final fit is the relative one (final_fit changed "
                         "since it was submitted?)");
    if (!rc && is_auto) rc = auto_classes(q, cfg, &spec, opt_int(opt, "n_s", 0), &err);
    if (!rc && is_auto && cfg->auto_switch)
      spec.probe_steps = cfg->auto_probe_steps ? cfg->auto_probe_steps : BTFD_PROBE_LIVE;
    spec.switch_extend = cfg->auto_switch_extend;
    /* the fallback extension (scan.h): its union schedule and calibration
     * beside the class's defaults; a fallback that cannot be built leaves
     * the scan on its default schedule, with a warning */
    if (!rc && cfg->fallback[0] && own_log && !spec.probe_steps && spec.est.e0 > 0) {
      btf_error_t fe = {0};
      double default_s = 0;
      int frc = btfd_defaults_fallback(cfg, &q->rig, &klass, spec.schedule_path,
                                       spec.log_basis_path, spec.fallback_schedule,
                                       sizeof spec.fallback_schedule, &spec.fallback_est,
                                       &default_s, &fe);
      if (!frc && !(spec.fallback_est.e0 > 0))
        frc = btf_error_set(&fe, BTF_EINVAL, "the extended schedule has no estimate calibration");
      if (!frc) spec.fallback_budget_s = cfg->fallback_budget * default_s;
      if (frc == BTF_ECANCELED) {
        /* an abort, or btfd stopping, while it was built: as for the
         * defaults themselves */
        rc = btf_error_set(&err, frc, "%s", fe.msg);
      } else if (frc) {
        BTF_WARN("queue", "scan %s: fallback %s: %s: the scan runs its default schedule only",
                 rec->id, cfg->fallback, fe.msg);
        spec.fallback_schedule[0] = 0;
      }
    }
  }
  pthread_mutex_lock(&q->mu);
  q->preparing[0] = 0;
  pthread_mutex_unlock(&q->mu);
  spec.log_gamma = cfg->log_gamma;
  spec.log_rank = cfg->log_rank;
  int n_steps = 0;
  if (!rc) rc = btfd_scan_steps(&spec, &n_steps, &err);
  int n_rec = 0;
  if (!rc && n_steps > 0) {
    recorded = calloc(n_steps, 1);
    if (!recorded) rc = btf_error_set(&err, BTF_ENOMEM, "out of memory");
    else rc = btfd_store_recorded(q->store, rec->id, recorded, n_steps, &n_rec, &err);
  }
  spec.recorded = recorded;
  spec.n_recorded_len = n_steps;
  json_t *es = json_object_get(opt, "early_stop");
  spec.early_stop = json_is_boolean(es) ? json_is_true(es) : cfg->early_stop;
  spec.target_err = opt_real(opt, "target_err", cfg->target_err);
  spec.target_log_rmse = opt_real(opt, "target_log_rmse", cfg->target_log_rmse);
  spec.stop_gain = opt_real(opt, "stop_gain", cfg->stop_gain);
  spec.plateau_rel = opt_real(opt, "plateau_rel", cfg->plateau_rel);
  spec.plateau_steps = opt_int(opt, "plateau_steps", cfg->plateau_steps);
  spec.budget_s = opt_real(opt, "budget_s", 0);
  json_t *ns = json_object_get(opt, "noise_seed");
  spec.noise_seed = json_is_integer(ns) ? (uint64_t)json_integer_value(ns) : cfg->noise_seed;
  spec.solver_queue_len = cfg->solver_queue_len;
  spec.expo = cfg->expo;
  if (!rc) {
    btf_timing_t tim;
    rc = btf_config_rig_phys_load(cfg->preset, &spec.cam, &tim, NULL, 0, &err);
  }

  pthread_mutex_lock(&q->mu);
  int quit_early = q->quit, aborted = q->abort_prep; /* the operator's abort wins over a resume */
  q->abort_prep = 0;
  pthread_mutex_unlock(&q->mu);
  if (aborted || quit_early) {
    if (aborted) {
      /* the operator's abort stopped the defaults build at its next check
       * (between materials, before the selection): nothing was taken; a
       * piece already written whole (the basis) stays, and the next scan
       * builds the rest */
      btfd_defaults_cancel(0);
      BTF_INFO("queue", "scan %s aborted while preparing%s%s", rec->id, rc ? ": " : "",
               rc ? err.msg : "");
    } else {
      /* Shutdown arrived while the defaults were built: leave the scan
       * "running" so the next start resumes it, and start nothing. */
      btfd_store_set_state(q->store, rec->id, BTFD_RUNNING,
                           "daemon stopped before the scan started: resumes on restart", NULL);
    }
    pthread_mutex_lock(&q->mu);
    q->cur_id[0] = 0;
    snprintf(q->phase, sizeof q->phase, "idle");
    pthread_mutex_unlock(&q->mu);
    if (aborted) finish(q, rec->id, BTFD_ABORTED, "aborted while preparing its defaults", "", NAN, 0);
    free(recorded);
    free(own_cfg);
    json_decref(opt);
    return;
  }
  if (!rc) {
    btf_rigdev_cfg_t rc_cfg = {.rig = &q->rig, .kv = &q->kv, .state_dir = cfg->state_dir,
                               .sim_cam = &q->sim_cam, .sim_tim = &q->sim_tim};
    rc = btf_rigdev_open(&rc_cfg, &dev, &err);
    pthread_mutex_lock(&q->mu);
    if (rc) {
      /* a shorter message is still the message: cut to the field */
      snprintf(q->rig_error, sizeof q->rig_error, "%.*s", (int)sizeof q->rig_error - 1, err.msg);
    } else {
      q->dev = dev;
      q->rig_error[0] = 0;
    }
    pthread_mutex_unlock(&q->mu);
  }
  if (!rc) {
    btfd_scan_hooks_t hooks = {q, on_frame, on_event};
    rc = btfd_scan_start(dev, &spec, &hooks, &scan, &err);
  }
  if (rc) {
    char msg[600];
    snprintf(msg, sizeof msg, "%s", err.msg[0] ? err.msg : btf_strerror(rc));
    pthread_mutex_lock(&q->mu);
    q->scans_failed++;
    if (dev) {
      btf_rigdev_health(dev, &q->health);
      q->have_rig = 1;
      q->dev = NULL;
    }
    q->cur_id[0] = 0;
    snprintf(q->phase, sizeof q->phase, "idle");
    pthread_mutex_unlock(&q->mu);
    if (dev) btf_rigdev_close(dev);
    finish(q, rec->id, BTFD_FAILED, msg, "", NAN, 0);
    free(recorded);
    free(own_cfg);
    json_decref(opt);
    return;
  }
  btfd_scan_status_t st;
  btfd_scan_status(scan, &st);
  btfd_store_set_running(q->store, rec->id, st.steps_total, st.backends, NULL);
  pthread_mutex_lock(&q->mu);
  q->scan = scan;
  snprintf(q->phase, sizeof q->phase, "scanning");
  if (q->quit) btfd_scan_abort(scan); /* stop arrived between the check and here */
  if (q->abort_prep) {
    /* an abort that came after the check above: the scan ends at once */
    q->abort_prep = 0;
    btfd_defaults_cancel(0);
    btfd_scan_abort(scan);
  }
  pthread_mutex_unlock(&q->mu);
  BTF_INFO("queue", "scan %s: %d steps (%d already recorded), %s", rec->id, st.steps_total,
           n_rec, st.backends);

  int final = btfd_scan_join(scan);
  btfd_scan_status(scan, &st);
  pthread_mutex_lock(&q->mu);
  int quitting = q->quit;
  pthread_mutex_unlock(&q->mu);
  /* History first, while the live snapshot still answers GETs, so no reader
   * sees the store's "running" after the scan ended. */
  if (quitting && final == BTFD_ABORTED) {
    /* Our own shutdown interrupted it: keep it "running" so the next start
     * resumes it, exactly as after a crash. */
    btfd_store_set_state(q->store, rec->id, BTFD_RUNNING,
                         "daemon stopped during the scan: resumes on restart", NULL);
    BTF_INFO("queue", "scan %s interrupted by shutdown; resumes on restart", rec->id);
  } else {
    finish(q, rec->id, final, st.message, st.stop_reason, st.final_err, st.retries);
  }
  pthread_mutex_lock(&q->mu);
  q->scan = NULL;
  q->dev = NULL;
  btf_rigdev_health(dev, &q->health);
  q->have_rig = 1;
  q->cur_id[0] = 0;
  snprintf(q->phase, sizeof q->phase, "idle");
  if (final == BTFD_FAILED) q->scans_failed++;
  if (st.dome_lit) {
    q->dome_lit = 1;
    snprintf(q->dome_lit_why, sizeof q->dome_lit_why, "scan %.30s: LEDs off not confirmed: %.180s",
             rec->id, st.dome_lit_why);
    q->dome_retry_s = DOME_RETRY_FIRST_S;
    q->dome_retry_at = btfd_wall_s() + q->dome_retry_s;
  }
  pthread_mutex_unlock(&q->mu);
  if (st.dome_lit)
    BTF_ERR("queue", "ALARM: the dome may be lit (%s): btfd keeps turning it off, and starts "
            "no scan until the dome confirms", q->dome_lit_why);
  btfd_scan_free(scan);
  btf_rigdev_close(dev);
  free(recorded);
  free(own_cfg);
  json_decref(opt);
}

/* Writes the held final states; 1 while any is still held. */
static int flush_unrecorded(btfd_queue_t *q)
{
  pthread_mutex_lock(&q->mu);
  int n = q->n_unrec;
  struct unrec u[UNREC_MAX];
  memcpy(u, q->unrec, sizeof(struct unrec) * (size_t)n);
  pthread_mutex_unlock(&q->mu);
  int left = 0;
  for (int i = 0; i < n; i++) {
    btf_error_t err = {0};
    if (btfd_store_finish(q->store, u[i].id, u[i].state, u[i].msg, u[i].reason, u[i].final_err,
                          u[i].retries, &err)) {
      u[left++] = u[i];
    } else {
      BTF_INFO("queue", "scan %s: its final state (%s) is stored now", u[i].id,
               btfd_state_name(u[i].state));
    }
  }
  pthread_mutex_lock(&q->mu);
  /* finish() may have added more meanwhile (only the dispatcher calls it,
   * and it is here): keep what is left */
  memcpy(q->unrec, u, sizeof(struct unrec) * (size_t)left);
  q->n_unrec = left;
  pthread_mutex_unlock(&q->mu);
  return left > 0;
}

int btfd_queue_unrecorded(btfd_queue_t *q, const char *id, int *state, char *msg, size_t len)
{
  int found = 0;
  pthread_mutex_lock(&q->mu);
  for (int i = 0; i < q->n_unrec && !found; i++)
    if (!strcmp(q->unrec[i].id, id)) {
      found = 1;
      *state = q->unrec[i].state;
      snprintf(msg, len, "%s (not recorded yet: the store could not be written)",
               q->unrec[i].msg);
    }
  pthread_mutex_unlock(&q->mu);
  return found;
}

/* ---- the dome alarm ---------------------------------------------------------- */

/* One try at turning off a dome that may be lit: open the rig (the scan's
 * is closed), send an all-off apply, and clear the alarm once the dome
 * confirms it; else back off (0.5 s doubling to 10 s). Dispatcher thread. */
static void dome_off_try(btfd_queue_t *q)
{
  btf_rigdev_cfg_t rc_cfg = {.rig = &q->rig, .kv = &q->kv, .state_dir = q->cfg->state_dir,
                             .sim_cam = &q->sim_cam, .sim_tim = &q->sim_tim};
  btf_rigdev_t *dev = NULL;
  btf_error_t err = {0};
  int rc = btf_rigdev_open(&rc_cfg, &dev, &err);
  if (!rc) {
    void *ls;
    const btf_light_ops_t *l = btf_rigdev_light(dev, &ls);
    rc = l && l->off ? l->off(ls, &err) : btf_error_set(&err, BTF_EUNSUPPORTED, "no light");
  }
  if (dev) btf_rigdev_close(dev);
  pthread_mutex_lock(&q->mu);
  q->dome_off_tries++;
  const long n = q->dome_off_tries;
  if (!rc) {
    q->dome_lit = 0;
  } else {
    q->dome_retry_s = fmin(2 * q->dome_retry_s, DOME_RETRY_MAX_S);
    q->dome_retry_at = btfd_wall_s() + q->dome_retry_s;
  }
  pthread_mutex_unlock(&q->mu);
  if (!rc) BTF_INFO("queue", "the dome confirmed its LEDs off (try %ld): alarm cleared", n);
  else BTF_WARN("queue", "LEDs off, try %ld: %s (again in %.1f s)", n, err.msg, q->dome_retry_s);
}

/* ---- the thread ------------------------------------------------------------ */

static void *dispatcher(void *arg)
{
  btfd_queue_t *q = arg;
  for (;;) {
    pthread_mutex_lock(&q->mu);
    if (q->quit) {
      pthread_mutex_unlock(&q->mu);
      break;
    }
    const int lit = q->dome_lit;
    const double retry_at = q->dome_retry_at;
    pthread_mutex_unlock(&q->mu);
    btfd_scan_rec_t rec;
    btf_error_t err = {0};
    double next = 0, now = btfd_wall_s();
    if (lit && now >= retry_at) {
      dome_off_try(q);
      continue;
    }
    /* a final state the store refused goes first; no scan meanwhile (its
     * frames would meet the same full disk) */
    const int held = flush_unrecorded(q);
    /* no scan while the dome may be lit: its patterns would go the same way */
    int rc = lit || held ? BTF_ENOTFOUND
                         : btfd_store_next(q->store, now, q->cfg->batch_grace_s, &rec, &next, &err);
    if (lit) next = retry_at;
    if (rc == 0) {
      run_scan(q, &rec);
      continue;
    }
    if (rc != BTF_ENOTFOUND) BTF_ERR("queue", "store: %s", err.msg);
    /* Sleep until kicked, the next batch start, or 1 s (a clock change or a
     * missed kick costs at most that). */
    double wait_s = 1.0;
    if (next > now && next - now < wait_s) wait_s = next - now;
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    long ns = ts.tv_nsec + (long)(wait_s * 1e9);
    ts.tv_sec += ns / 1000000000L;
    ts.tv_nsec = ns % 1000000000L;
    pthread_mutex_lock(&q->mu);
    while (!q->quit && !q->kicked)
      if (pthread_cond_timedwait(&q->cv, &q->mu, &ts) == ETIMEDOUT) break;
    q->kicked = 0;
    pthread_mutex_unlock(&q->mu);
  }
  return NULL;
}

int btfd_queue_start(const btfd_config_t *cfg, btfd_store_t *store, btfd_publish_fn pub,
                     void *pub_user, btfd_queue_t **out, btf_error_t *err)
{
  *out = NULL;
  btfd_queue_t *q = calloc(1, sizeof *q);
  if (!q) return btf_error_set(err, BTF_ENOMEM, "out of memory");
  q->cfg = cfg;
  q->store = store;
  q->pub = pub;
  q->pub_user = pub_user;
  snprintf(q->phase, sizeof q->phase, "idle");
  int rc = btf_config_rig_load(cfg->preset, &q->rig, NULL, 0, err);
  if (rc) {
    free(q);
    return rc;
  }
  for (int i = 0; i < cfg->rig_kv.n; i++) btf_kv_set(&q->kv, cfg->rig_kv.key[i], cfg->rig_kv.val[i]);
  /* The simulated devices' physics follow sim.rig's [camera]/[timing], else
   * the preset's, the same records the exposure planner used; read here,
   * handed to the drivers (drivers/ does not read config). */
  if ((rc = btfd_queue_sim_physics(cfg, &q->sim_cam, &q->sim_tim, err))) {
    btf_rig_free(&q->rig);
    btf_kv_free(&q->kv);
    free(q);
    return rc;
  }
  /* what a default scan's n_s can be, known before any scan is queued */
  btf_code_t code = {0};
  if ((rc = btf_code_from_spec(cfg->code, &q->rig, &code, err))) {
    btf_rig_free(&q->rig);
    btf_kv_free(&q->kv);
    free(q);
    return rc;
  }
  q->n_pat = code.n_pat;
  q->max_ns = q->rig.n_rot * code.n_pat;
  btf_code_free(&code);
  if ((rc = btfd_classes_open(cfg->state_dir, &q->classes, err))) {
    btf_rig_free(&q->rig);
    btf_kv_free(&q->kv);
    free(q);
    return rc;
  }
  pthread_mutex_init(&q->mu, NULL);
  pthread_cond_init(&q->cv, NULL);
  if (pthread_create(&q->thread, NULL, dispatcher, q)) {
    btfd_classes_free(q->classes);
    btf_rig_free(&q->rig);
    btf_kv_free(&q->kv);
    free(q);
    return btf_error_set(err, BTF_ENOMEM, "cannot start the dispatcher thread");
  }
  *out = q;
  return 0;
}

const btf_rig_t *btfd_queue_rig(const btfd_queue_t *q) { return &q->rig; }

btfd_classes_t *btfd_queue_classes(const btfd_queue_t *q) { return q->classes; }

int btfd_queue_sim_physics(const btfd_config_t *cfg, btf_cam_model_t *cam, btf_timing_t *tim,
                           btf_error_t *err)
{
  const char *spec = btf_kv_get(&cfg->rig_kv, "sim.rig");
  *cam = btf_cam_model_default();
  *tim = btf_timing_default();
  btf_error_t e2 = {0};
  int rc = btf_config_rig_phys_load(spec ? spec : cfg->preset, cam, tim, NULL, 0, &e2);
  if (rc && spec) return btf_error_set(err, rc, "[rig] sim.rig = '%s': %s", spec, e2.msg);
  if (rc) return btf_error_set(err, rc, "[defaults] preset = '%s': %s", cfg->preset, e2.msg);
  return 0;
}

int btfd_queue_check_ns(const btfd_queue_t *q, const char *code, int n_rot, int n_s, char *msg,
                        size_t len)
{
  if (n_rot <= 0) n_rot = q->rig.n_rot;
  int n_pat = q->n_pat;
  if (code) {
    btf_code_t c = {0};
    btf_error_t e = {0};
    if (btf_code_from_spec(code, &q->rig, &c, &e)) {
      snprintf(msg, len, "'code' = '%.40s': %.200s", code, e.msg);
      return -1;
    }
    n_pat = c.n_pat;
    btf_code_free(&c);
  }
  const int max_ns = n_rot * n_pat;
  if (n_s == 0 || (n_s >= 1 && n_s <= max_ns)) return 0;
  snprintf(msg, len, "n_s = %d: a default scan takes 1..%d samples (%d rotations x %d patterns "
           "of %s)", n_s, max_ns, n_rot, n_pat, code ? code : q->cfg->code);
  return -1;
}

void btfd_queue_kick(btfd_queue_t *q)
{
  pthread_mutex_lock(&q->mu);
  q->kicked = 1;
  pthread_cond_signal(&q->cv);
  pthread_mutex_unlock(&q->mu);
}

int btfd_queue_stop(btfd_queue_t *q, double wait_s)
{
  if (!q) return 0;
  pthread_mutex_lock(&q->mu);
  q->quit = 1;
  if (q->scan) btfd_scan_abort(q->scan);
  pthread_cond_signal(&q->cv);
  pthread_mutex_unlock(&q->mu);
  btfd_defaults_cancel(1);
  struct timespec ts;
  clock_gettime(CLOCK_REALTIME, &ts);
  long ns = ts.tv_nsec + (long)((wait_s - floor(wait_s)) * 1e9);
  ts.tv_sec += (time_t)wait_s + ns / 1000000000L;
  ts.tv_nsec = ns % 1000000000L;
  /* A running scan ends promptly once aborted: wait for it without limit;
   * only a defaults build can outlast wait_s. */
  for (;;) {
    int r = pthread_timedjoin_np(q->thread, NULL, &ts);
    if (r == 0) break;
    pthread_mutex_lock(&q->mu);
    int preparing = !q->scan && !strcmp(q->phase, "preparing");
    pthread_mutex_unlock(&q->mu);
    if (preparing) {
      BTF_WARN("queue", "stopping while the defaults are built: the build is abandoned and "
               "restarts on the next start");
      return 1;
    }
    clock_gettime(CLOCK_REALTIME, &ts);
    ts.tv_sec += 1;
  }
  btfd_defaults_cancel(0);
  pthread_mutex_destroy(&q->mu);
  pthread_cond_destroy(&q->cv);
  btfd_classes_free(q->classes);
  btf_rig_free(&q->rig);
  btf_kv_free(&q->kv);
  free(q);
  return 0;
}

int btfd_queue_command(btfd_queue_t *q, const char *id, int cmd, int immediate,
                       btf_error_t *err)
{
  static const char *const names[] = {"pause", "resume", "stop", "abort"};
  pthread_mutex_lock(&q->mu);
  if (q->scan && !strcmp(q->cur_id, id)) {
    int rc = cmd == BTFD_CMD_PAUSE    ? btfd_scan_pause(q->scan, immediate)
             : cmd == BTFD_CMD_RESUME ? btfd_scan_resume(q->scan)
             : cmd == BTFD_CMD_STOP   ? btfd_scan_stop(q->scan)
                                      : btfd_scan_abort(q->scan);
    btfd_scan_status_t st;
    if (rc) btfd_scan_status(q->scan, &st);
    pthread_mutex_unlock(&q->mu);
    if (rc == BTF_ESTATE)
      return btf_error_set(err, rc, "cannot %s scan %s: it is %s", names[cmd], id,
                           btfd_state_name(st.state));
    if (rc) return btf_error_set(err, rc, "%s scan %s: %s", names[cmd], id, btf_strerror(rc));
    return 0;
  }
  int preparing = id[0] && !strcmp(q->cur_id, id);
  if (preparing && cmd == BTFD_CMD_ABORT) {
    /* the build checks the cancel between materials and before the
     * selection; the dispatcher then ends the scan aborted */
    q->abort_prep = 1;
    btfd_defaults_cancel(1);
    pthread_mutex_unlock(&q->mu);
    BTF_INFO("queue", "scan %s: abort while preparing: the defaults build stops at its next "
             "check", id);
    return 0;
  }
  pthread_mutex_unlock(&q->mu);
  if (preparing)
    return btf_error_set(err, BTF_EBUSY, "scan %s is preparing its basis and schedule, and "
                         "has taken nothing to %s yet: abort it, or try again once it runs",
                         id, names[cmd]);
  btfd_scan_rec_t r;
  int rc = btfd_store_get_scan(q->store, id, &r, err);
  if (rc) return rc;
  if (r.state == BTFD_QUEUED && cmd == BTFD_CMD_ABORT) {
    rc = btfd_store_cancel_queued(q->store, id, "aborted while queued", err);
    if (!rc) publish_state(q, id, BTFD_ABORTED, "aborted while queued");
    return rc;
  }
  return btf_error_set(err, BTF_ESTATE, "cannot %s scan %s: it is %s", names[cmd], id,
                       btfd_state_name(r.state));
}

void btfd_queue_snapshot(btfd_queue_t *q, btfd_queue_snap_t *out)
{
  memset(out, 0, sizeof *out);
  pthread_mutex_lock(&q->mu);
  snprintf(out->id, sizeof out->id, "%s", q->cur_id);
  snprintf(out->phase, sizeof out->phase, "%s", q->phase);
  snprintf(out->preparing, sizeof out->preparing, "%s", q->preparing);
  if (q->scan) {
    out->running = 1;
    btfd_scan_status(q->scan, &out->st);
  }
  if (q->dev) {
    btf_rigdev_health(q->dev, &out->rig);
    out->have_rig = 1;
  } else if (q->have_rig) {
    out->rig = q->health;
    out->have_rig = 1;
  }
  snprintf(out->rig_error, sizeof out->rig_error, "%s", q->rig_error);
  out->dome_lit = q->dome_lit;
  snprintf(out->dome_lit_why, sizeof out->dome_lit_why, "%s", q->dome_lit_why);
  out->dome_off_tries = q->dome_off_tries;
  out->unrecorded = q->n_unrec;
  out->scans_run = q->scans_run;
  out->scans_failed = q->scans_failed;
  out->frames_recorded = q->frames_recorded;
  pthread_mutex_unlock(&q->mu);
}
