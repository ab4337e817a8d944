/* fallback.c — the fallback extension (scan.h spec.fallback_schedule;
 * docs/quality.md): a scan whose default schedule's frames read "sample
 * outside the basis" goes on with another code's steps.
 *
 * Why another code. More steps of the same S-matrix do not rescue such a
 * sample (btf eval's unknown.md: 3x the steps gave 0.64-0.99x the error):
 * a sum of ~100 LEDs is dominated by the high ones, so the grazing light
 * where an unknown sample's shadows and highlights differ from the basis
 * is never seen apart. Arcs of a few LEDs of one ring are (fallback.md).
 *
 * The schedule. defaults.c writes the default schedule with the fallback's
 * steps appended (patterns.h btf_sched_append): its first fb_from steps
 * are the default's, its patterns the default's then the fallback code's.
 * The scan loads the default schedule (its fingerprint is every frame's)
 * and takes the union's patterns and tail from here, so an appended step
 * indexes the LEDs it lights.
 *
 * scan_dir/fallback.json (written atomically before the first added step
 * runs, so no frame of an added step exists without it):
 *   {"extend": true, "at": 16, "n_steps": 64, "schedule": PATH,
 *    "schedule_fp": "%016llx", "rig_time_at_s": 97.5,  the rig time then
 *    "decision": {...}}                                the solver's check
 * A decision to keep the default is written too, so a resumed scan does
 * not decide twice. A resumed scan rebuilds the same steps from the file;
 * a union that changed under it (another fingerprint) fails the resume. */
#include "daemon/scan-private.h"

#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void fb_path(const char *scan_dir, char *out, size_t n)
{
  snprintf(out, n, "%s/fallback.json", scan_dir);
}

typedef struct {
  int have, extend, at, n_steps;
  double t0;
  char schedule[1024];
  unsigned long long fp;
  char *decision;               /* as text, or NULL */
} fb_file_t;

static int fb_read(const char *scan_dir, fb_file_t *f, btf_error_t *err)
{
  char path[1200];
  memset(f, 0, sizeof *f);
  fb_path(scan_dir, path, sizeof path);
  if (!btf_path_exists(path)) return 0;
  json_error_t je;
  json_t *o = json_load_file(path, 0, &je);
  if (!o) return btf_error_set(err, BTF_EFORMAT, "%s: %s (line %d)", path, je.text, je.line);
  json_t *ex = json_object_get(o, "extend"), *at = json_object_get(o, "at"),
         *ns = json_object_get(o, "n_steps");
  const char *sp = json_string_value(json_object_get(o, "schedule"));
  const char *fp = json_string_value(json_object_get(o, "schedule_fp"));
  char *end = NULL;
  int rc = 0;
  if (!json_is_boolean(ex) || !json_is_integer(at) || !json_is_integer(ns) || !sp || !fp ||
      json_integer_value(at) < 1 || json_integer_value(ns) < json_integer_value(at) ||
      json_integer_value(ns) > 1000000 || strlen(sp) >= sizeof f->schedule)
    rc = btf_error_set(err, BTF_EFORMAT, "%s: not a fallback decision btfd wrote (extend, at, "
                       "n_steps, schedule, schedule_fp)", path);
  if (!rc) {
    f->fp = strtoull(fp, &end, 16);
    if (*end || !*fp) rc = btf_error_set(err, BTF_EFORMAT, "%s: schedule_fp is not hex", path);
  }
  if (!rc) {
    f->have = 1;
    f->extend = json_is_true(ex);
    f->at = (int)json_integer_value(at);
    f->n_steps = (int)json_integer_value(ns);
    snprintf(f->schedule, sizeof f->schedule, "%s", sp);
    f->t0 = json_number_value(json_object_get(o, "rig_time_at_s"));
    json_t *d = json_object_get(o, "decision");
    if (json_is_object(d)) f->decision = json_dumps(d, JSON_COMPACT | JSON_REAL_PRECISION(17));
  }
  json_decref(o);
  return rc;
}

int btfd_scan__fallback_steps(const char *scan_dir, int *n_steps, btf_error_t *err)
{
  fb_file_t f;
  *n_steps = 0;
  int rc = fb_read(scan_dir, &f, err);
  if (!rc && f.have && f.extend) *n_steps = f.n_steps;
  free(f.decision);
  return rc;
}

/* u's first n steps and patterns are base's: it was appended to it */
static int extends(const btf_schedule_t *base, const btf_schedule_t *u, btf_error_t *err)
{
  if (u->rig_fp != base->rig_fp || u->basis_fp != base->basis_fp || u->n_led != base->n_led ||
      u->n_rot != base->n_rot)
    return btf_error_set(err, BTF_EMISMATCH, "it is for another rig or basis");
  if (u->n_pat < base->n_pat || u->n_steps <= base->n_steps ||
      memcmp(u->P, base->P, sizeof(float) * (size_t)base->n_pat * base->n_led))
    return btf_error_set(err, BTF_EMISMATCH, "its patterns are not the schedule's and more");
  for (int r = 0; r < u->n_rot; r++)
    if (u->rot_deg[r] != base->rot_deg[r])
      return btf_error_set(err, BTF_EMISMATCH, "its rotations are not the schedule's");
  for (int k = 0; k < base->n_steps; k++) {
    const btf_sched_step_t *a = &base->steps[k], *b = &u->steps[k];
    if (a->rot != b->rot || a->pat != b->pat || a->n_exp != b->n_exp ||
        memcmp(a->exposures_s, b->exposures_s, sizeof(double) * (size_t)a->n_exp))
      return btf_error_set(err, BTF_EMISMATCH, "its step %d is not the schedule's", k);
  }
  return 0;
}

/* the fallback's steps run from step at on */
static void append(btfd_scan_t *s, int at)
{
  for (int i = 0; i < s->fb_n; i++) s->sched.steps[at + i] = s->fb_steps[i];
  pthread_mutex_lock(&s->mu);
  s->sched.n_steps = at + s->fb_n;
  s->sched.predicted_s += s->fb_pred_s;
  s->st.steps_total = at + s->fb_n;
  s->st.fallback_at = at;
  s->st.fallback_added = s->fb_n;
  pthread_mutex_unlock(&s->mu);
}

int btfd_scan__fallback_load(btfd_scan_t *s, btf_error_t *err)
{
  btfd_scan_spec_t *sp = &s->spec;
  /* a decision on record holds, whatever the config says now (another
   * fallback code, or none since): the frames were taken under it */
  fb_file_t f;
  int rc = fb_read(sp->scan_dir, &f, err);
  if (rc) return btfd_error_wrap(err, rc, "%s: ", sp->id);
  const int on_record = f.have && f.extend;
  if (!f.have && !sp->fallback_schedule[0]) return 0;
  if (f.have && strcmp(f.schedule, sp->fallback_schedule)) {
    if (!f.extend) { /* decided against: nothing to rebuild */
      free(f.decision);
      return 0;
    }
    BTF_WARN("scan", "%s: resumes the fallback it took (%s), not the config's now; its "
             "estimate keeps the default schedule's calibration", sp->id, f.schedule);
    snprintf(sp->fallback_schedule, sizeof sp->fallback_schedule, "%s", f.schedule);
    memset(&sp->fallback_est, 0, sizeof sp->fallback_est);
  }
  int switching = 0;
  for (int j = 0; j < sp->n_alt; j++) switching |= sp->probe_steps > 0 && sp->alt_schedule[j][0];
  btf_schedule_t u = {0};
  btf_error_t e = {0};
  rc = switching ? btf_error_set(&e, BTF_EINVAL, "class auto may switch schedules")
                 : btf_sched_read(sp->fallback_schedule, &u, &e);
  if (!rc) rc = extends(&s->sched, &u, &e);
  float *P = NULL;
  btf_sched_step_t *st = NULL, *tail = NULL;
  const int n_fb = rc ? 0 : u.n_steps - s->sched.n_steps;
  if (!rc) {
    P = btf_alloc(sizeof(float) * (size_t)u.n_pat * u.n_led);
    st = realloc(s->sched.steps, sizeof *st * (size_t)(s->n_cap + n_fb));
    if (st) s->sched.steps = st;
    tail = malloc(sizeof *tail * (size_t)n_fb);
    if (!P || !st || !tail) rc = btf_error_set(&e, BTF_ENOMEM, "out of memory");
  }
  if (rc) {
    btf_free(P);
    free(tail);
    btf_sched_free(&u);
    free(f.decision);
    /* its recorded steps need the schedule it was extended with */
    if (on_record)
      return btf_error_set(err, rc, "%s: fallback.json: the scan was extended with %s, which "
                           "cannot be loaded now: %s", sp->id, sp->fallback_schedule, e.msg);
    BTF_WARN("scan", "%s: the fallback %s is off for this scan: %s", sp->id,
             sp->fallback_schedule, e.msg);
    sp->fallback_schedule[0] = 0;
    return 0;
  }
  memcpy(P, u.P, sizeof(float) * (size_t)u.n_pat * u.n_led);
  btf_free(s->sched.P);
  s->sched.P = P;
  s->sched.n_pat = u.n_pat;
  s->fb_from = s->sched.n_steps;
  s->fb_n = n_fb;
  memcpy(tail, u.steps + s->fb_from, sizeof *tail * (size_t)n_fb);
  s->fb_steps = tail;
  s->fb_pred_s = u.predicted_s > s->sched.predicted_s ? u.predicted_s - s->sched.predicted_s : 0;
  s->n_cap += n_fb;
  s->fb_fp = btf_sched_fingerprint(&u);
  const unsigned long long ufp = s->fb_fp;
  btf_sched_free(&u);
  /* a resumed scan: the decision its frames were taken under */
  if (f.have) {
    if (f.fp != ufp || f.at != s->fb_from || (f.extend && f.n_steps != s->fb_from + n_fb))
      rc = btf_error_set(err, BTF_EMISMATCH, "%s: fallback.json: the fallback schedule %s has "
                         "changed since the decision (fingerprint %016llx, the decision's "
                         "%016llx)", sp->id, sp->fallback_schedule, ufp, f.fp);
    if (!rc) {
      if (f.extend) append(s, s->fb_from);
      s->fb_decided = s->fb_done = 1;
      s->fb_extend = f.extend;
      s->fb_t0 = f.t0;
      s->fb_json = f.decision, f.decision = NULL;
      BTF_INFO("scan", "%s: resumes the fallback decision: %s", sp->id,
               f.extend ? "extended" : "the default schedule only");
    }
  }
  free(f.decision);
  return rc;
}

int btfd_scan__fallback_apply(btfd_scan_t *s, btf_error_t *err)
{
  char path[1200], fp[24];
  fb_path(s->spec.scan_dir, path, sizeof path);
  /* the schedule as loaded (btfd_scan__fallback_load): its steps are the ones run */
  snprintf(fp, sizeof fp, "%016llx", (unsigned long long)s->fb_fp);
  pthread_mutex_lock(&s->mu);
  const int extend = s->fb_extend;
  json_t *dec = s->fb_json ? json_loads(s->fb_json, 0, NULL) : NULL;
  pthread_mutex_unlock(&s->mu);
  json_t *o = json_pack("{s:b,s:i,s:i,s:s,s:s,s:f}", "extend", extend, "at", s->fb_from,
                        "n_steps", s->fb_from + (extend ? s->fb_n : 0), "schedule",
                        s->spec.fallback_schedule, "schedule_fp", fp, "rig_time_at_s", s->fb_t0);
  if (o && dec) json_object_set_new(o, "decision", dec);
  else json_decref(dec);
  char *txt = o ? json_dumps(o, JSON_COMPACT | JSON_REAL_PRECISION(17)) : NULL;
  json_decref(o);
  const int rc = txt ? btf_write_text_atomic(path, txt, err)
                     : btf_error_set(err, BTF_ENOMEM, "fallback.json: out of memory");
  free(txt);
  if (!rc && extend) append(s, s->fb_from);
  return rc;
}
