/* switch.c — "class": "auto"'s switch of schedule (scan.h spec.probe_steps):
 * the amendment a scan's schedule takes once its first frames have chosen
 * the class, its file, and its replay on resume.
 *
 * The amendment. At step `at` (the first step not taken when the executor
 * applies the choice, never before probe_steps) the rest of the probe's
 * schedule is left out, and the chosen class's schedule steps whose
 * (rotation, pattern) no step 0..at-1 took run instead, in that schedule's
 * order: as many as were left out (the scan's planned length), rotation
 * by rotation (amend_plan), or all of them (spec.switch_extend). The frames
 * already taken stay: every one is a measurement of the sample whatever
 * basis reads it, and those that the chosen schedule has too are not taken
 * twice. Both schedules use the same code (btfd's
 * [defaults] code), which is checked: a pattern index then means the same
 * LEDs in both.
 *
 * scan_dir/amend.json (written atomically before the first added step
 * runs, so no frame of an added step exists without it):
 *   {"probe": "leather", "chosen": "metal", "at": 11, "n_steps": 18,
 *    "dropped": 5, "schedule": PATH, "schedule_fp": "%016llx",
 *    "steps": [i, ...],           the chosen schedule's step indices
 *    "first_frames": {...}}       the choice as the "class" event told it
 * A choice that keeps the probe is written too ("chosen" the probe, no
 * "steps"), so a resumed scan does not choose twice. A resumed scan
 * rebuilds the same steps from the file; a schedule that changed under it
 * (another fingerprint) fails the resume rather than misread its frames.
 */
#include "daemon/scan-private.h"

#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void amend_path(const char *scan_dir, char *out, size_t n)
{
  snprintf(out, n, "%s/amend.json", scan_dir);
}

/* alt can take over from s's schedule: the same rig and the same code */
int btfd_scan__alt_fits(const btf_schedule_t *base, const btf_schedule_t *alt, btf_error_t *err)
{
  if (alt->rig_fp != base->rig_fp || alt->n_led != base->n_led || alt->n_rot != base->n_rot)
    return btf_error_set(err, BTF_EMISMATCH, "it is for another rig");
  if (alt->n_pat != base->n_pat ||
      memcmp(alt->P, base->P, sizeof(float) * (size_t)alt->n_pat * alt->n_led))
    return btf_error_set(err, BTF_EMISMATCH, "its code (%s) is not the probe's (%s)",
                         alt->code_name, base->code_name);
  for (int r = 0; r < alt->n_rot; r++)
    if (alt->rot_deg[r] != base->rot_deg[r])
      return btf_error_set(err, BTF_EMISMATCH, "its rotations are not the probe's");
  return 0;
}

void btfd_scan__amend_plan(const btf_schedule_t *base, int at, const btf_schedule_t *alt,
                           int extend, int *idx, int *n, int *dropped)
{
  int m = 0;
  for (int i = 0; i < alt->n_steps; i++) {
    int taken = 0;
    for (int k = 0; k < at && !taken; k++)
      taken = base->steps[k].rot == alt->steps[i].rot && base->steps[k].pat == alt->steps[i].pat;
    if (!taken) idx[m++] = i;
  }
  *dropped = base->n_steps - at;
  *n = m;
  if (extend || m <= *dropped) return;
  /* The scan's length as planned: as many as the probe's steps left out,
   * rotation by rotation. Schedules go by rotation, so the steps left out
   * are the views the scan has not seen yet: each rotation gets as many of
   * the chosen schedule's steps as it loses (the first in that schedule's
   * order), and what a rotation cannot fill goes to the first steps not
   * picked. An even spread through the chosen schedule instead gave the
   * rotations already walked steps the unseen ones needed: at `tiny` the
   * held-out residual of a metal went from 0.09 to 0.23. */
  const int nr = base->n_rot;
  int left = *dropped;
  int *want = calloc((size_t)(nr > 0 ? nr : 1), sizeof *want);
  unsigned char *pick = calloc((size_t)m, 1);
  if (!want || !pick) {
    /* no memory for the balance: the first ones, still the planned length */
    free(want), free(pick);
    *n = *dropped;
    return;
  }
  for (int k = at; k < base->n_steps; k++)
    if (base->steps[k].rot >= 0 && base->steps[k].rot < nr) want[base->steps[k].rot]++;
  for (int i = 0; i < m && left; i++) {
    const int r = alt->steps[idx[i]].rot;
    if (r >= 0 && r < nr && want[r] > 0) want[r]--, pick[i] = 1, left--;
  }
  for (int i = 0; i < m && left; i++)
    if (!pick[i]) pick[i] = 1, left--;
  int w = 0;
  for (int i = 0; i < m; i++)
    if (pick[i]) idx[w++] = idx[i];
  free(want), free(pick);
  *n = w;
}

void btfd_scan__amend_steps(btfd_scan_t *s, const btf_schedule_t *alt, const int *idx, int n,
                            int at)
{
  const int base_n = s->sched.n_steps;
  for (int i = 0; i < n; i++) s->sched.steps[at + i] = alt->steps[idx[i]];
  /* schedules store only their total: pro rata by steps, as the remaining
   * time is (executor.c) */
  const double pred = (base_n ? s->sched.predicted_s * at / base_n : 0) +
                      (alt->n_steps ? alt->predicted_s * n / alt->n_steps : 0);
  pthread_mutex_lock(&s->mu);
  s->sched.n_steps = at + n;
  s->sched.predicted_s = pred;
  s->st.steps_total = at + n;
  pthread_mutex_unlock(&s->mu);
}

int btfd_scan__amend_write(btfd_scan_t *s, const char *probe, const char *chosen,
                           const char *alt_path, const btf_schedule_t *alt, const int *idx,
                           int n, int at, int dropped, btf_error_t *err)
{
  char path[1200], fp[24];
  amend_path(s->spec.scan_dir, path, sizeof path);
  json_t *o = json_pack("{s:s,s:s,s:i,s:i,s:i}", "probe", probe, "chosen", chosen, "at", at,
                        "n_steps", alt ? at + n : s->sched.n_steps, "dropped", alt ? dropped : 0);
  if (o && alt) {
    snprintf(fp, sizeof fp, "%016llx", (unsigned long long)btf_sched_fingerprint(alt));
    json_t *a = json_array();
    for (int i = 0; a && i < n; i++) json_array_append_new(a, json_integer(idx[i]));
    json_object_set_new(o, "schedule", json_string(alt_path));
    json_object_set_new(o, "schedule_fp", json_string(fp));
    json_object_set_new(o, "steps", a ? a : json_null());
  }
  pthread_mutex_lock(&s->mu);
  json_t *ff = s->early_json ? json_loads(s->early_json, 0, NULL) : NULL;
  pthread_mutex_unlock(&s->mu);
  if (o && ff) json_object_set_new(o, "first_frames", ff);
  else json_decref(ff);
  char *txt = o ? json_dumps(o, JSON_COMPACT | JSON_REAL_PRECISION(17)) : NULL;
  json_decref(o);
  int rc = txt ? btf_write_text_atomic(path, txt, err)
               : btf_error_set(err, BTF_ENOMEM, "amend.json: out of memory");
  free(txt);
  return rc;
}

/* The amendment on disk: 0 and *have 0 when there is none. */
typedef struct amend {
  int have, at, n_steps, n, dropped;
  char probe[32], chosen[32], schedule[1024];
  unsigned long long fp;
  int *idx;
  char *first;                 /* first_frames as text, or NULL */
} amend_t;

static int amend_read(const char *scan_dir, amend_t *a, btf_error_t *err)
{
  char path[1200];
  memset(a, 0, sizeof *a);
  amend_path(scan_dir, path, sizeof path);
  if (!btf_path_exists(path)) return 0;
  json_error_t je;
  json_t *o = json_load_file(path, 0, &je);
  if (!o) return btf_error_set(err, BTF_EFORMAT, "%s: %s (line %d)", path, je.text, je.line);
  const char *p = json_string_value(json_object_get(o, "probe"));
  const char *c = json_string_value(json_object_get(o, "chosen"));
  json_t *at = json_object_get(o, "at"), *ns = json_object_get(o, "n_steps");
  json_t *st = json_object_get(o, "steps");
  const char *sp = json_string_value(json_object_get(o, "schedule"));
  const char *fp = json_string_value(json_object_get(o, "schedule_fp"));
  int rc = 0;
  if (!p || !c || !json_is_integer(at) || !json_is_integer(ns) || json_integer_value(at) < 0 ||
      json_integer_value(ns) < 1 || (st && (!json_is_array(st) || !sp || !fp)))
    rc = btf_error_set(err, BTF_EFORMAT, "%s: not an amendment btfd wrote (probe, chosen, at, "
                       "n_steps; schedule, schedule_fp and steps together)", path);
  if (!rc) {
    a->have = 1;
    a->at = (int)json_integer_value(at);
    a->n_steps = (int)json_integer_value(ns);
    json_t *dr = json_object_get(o, "dropped");
    a->dropped = json_is_integer(dr) ? (int)json_integer_value(dr) : 0;
    snprintf(a->probe, sizeof a->probe, "%s", p);
    snprintf(a->chosen, sizeof a->chosen, "%s", c);
    json_t *ff = json_object_get(o, "first_frames");
    if (json_is_object(ff)) a->first = json_dumps(ff, JSON_COMPACT | JSON_REAL_PRECISION(17));
  }
  if (!rc && st) {
    snprintf(a->schedule, sizeof a->schedule, "%s", sp);
    char *end;
    a->fp = strtoull(fp, &end, 16);
    a->n = (int)json_array_size(st);
    a->idx = malloc(sizeof(int) * (size_t)(a->n ? a->n : 1));
    if (!a->idx) rc = btf_error_set(err, BTF_ENOMEM, "amend.json: out of memory");
    for (int i = 0; !rc && i < a->n; i++) {
      json_t *v = json_array_get(st, i);
      if (!json_is_integer(v) || json_integer_value(v) < 0)
        rc = btf_error_set(err, BTF_EFORMAT, "%s: steps[%d] is not a step index", path, i);
      else a->idx[i] = (int)json_integer_value(v);
    }
    if (!rc && (*end || a->at + a->n != a->n_steps))
      rc = btf_error_set(err, BTF_EFORMAT, "%s: at %d + %d steps is not n_steps %d, or a "
                         "fingerprint that is not hex", path, a->at, a->n, a->n_steps);
  }
  json_decref(o);
  if (rc) free(a->idx), free(a->first), a->idx = NULL, a->first = NULL, a->have = 0;
  return rc;
}

int btfd_scan_steps(const btfd_scan_spec_t *spec, int *n_steps, btf_error_t *err)
{
  btf_schedule_t sc;
  int rc = btf_sched_read(spec->schedule_path, &sc, err);
  if (rc) return rc;
  *n_steps = sc.n_steps;
  btf_sched_free(&sc);
  amend_t a;
  if ((rc = amend_read(spec->scan_dir, &a, err))) return rc;
  if (a.have && a.idx) *n_steps = a.n_steps;
  free(a.idx), free(a.first);
  int fb = 0;
  if ((rc = btfd_scan__fallback_steps(spec->scan_dir, &fb, err))) return rc;
  if (fb > *n_steps) *n_steps = fb;
  return 0;
}

void btfd_scan__swap_class(btfd_scan_t *s, int j, int own_schedule)
{
  btfd_scan_spec_t *sp = &s->spec;
  btf_logbasis_t t = s->logb;
  s->logb = s->alt_logb[j];
  s->alt_logb[j] = t;
  char buf[1024];
  snprintf(buf, sizeof buf, "%s", sp->alt_log_basis[j]);
  snprintf(sp->alt_log_basis[j], sizeof sp->alt_log_basis[j], "%s", sp->log_basis_path);
  snprintf(sp->log_basis_path, sizeof sp->log_basis_path, "%s", buf);
  char c[32];
  snprintf(c, sizeof c, "%s", sp->alt_cls[j]);
  snprintf(sp->alt_cls[j], sizeof sp->alt_cls[j], "%s", sp->cls);
  snprintf(sp->cls, sizeof sp->cls, "%s", c);
  const btf_logest_t e = sp->est;
  if (own_schedule) {
    /* the scan goes on with the chosen class's schedule: its calibration
     * there; the probe's own is the nearest it has for this mix */
    sp->est = sp->alt_sched_est[j];
    sp->alt_est[j] = e;
    sp->alt_sched_est[j] = e;
    sp->alt_schedule[j][0] = 0; /* no switch back */
  } else {
    sp->est = sp->alt_est[j];
    sp->alt_est[j] = e;
  }
}

int btfd_scan__amend_load(btfd_scan_t *s, btf_error_t *err)
{
  amend_t a;
  int rc = amend_read(s->spec.scan_dir, &a, err);
  if (rc || !a.have) return rc;
  int j = -1;
  for (int k = 0; k < s->spec.n_alt; k++)
    if (!strcmp(s->spec.alt_cls[k], a.chosen)) j = k;
  btf_schedule_t alt = {0};
  if (strcmp(a.chosen, s->spec.cls) && j < 0)
    rc = btf_error_set(err, BTF_ENOTFOUND, "amend.json: the class %s chose is not one this "
                       "scan compares", a.chosen);
  if (!rc && a.idx) {
    rc = btf_sched_read(a.schedule, &alt, err);
    if (!rc && btf_sched_fingerprint(&alt) != a.fp)
      rc = btf_error_set(err, BTF_EMISMATCH, "amend.json: %s has changed since the switch "
                         "(fingerprint %016llx, the switch's %016llx)", a.schedule,
                         (unsigned long long)btf_sched_fingerprint(&alt), a.fp);
    if (!rc) rc = btfd_scan__alt_fits(&s->sched, &alt, err);
    for (int i = 0; !rc && i < a.n; i++)
      if (a.idx[i] >= alt.n_steps)
        rc = btf_error_set(err, BTF_EFORMAT, "amend.json: step %d is not in %s", a.idx[i],
                           a.schedule);
    if (!rc && a.at > s->sched.n_steps)
      rc = btf_error_set(err, BTF_EFORMAT, "amend.json: a switch at step %d of a %d-step "
                         "schedule", a.at, s->sched.n_steps);
    /* the switch's room, whatever the config says now (auto_switch turned
     * off since, or another extend): the threads have not started */
    if (!rc && a.n_steps > s->n_cap) {
      btf_sched_step_t *st = realloc(s->sched.steps, sizeof *st * (size_t)a.n_steps);
      if (!st) rc = btf_error_set(err, BTF_ENOMEM, "out of memory");
      else s->sched.steps = st, s->n_cap = a.n_steps;
    }
    if (!rc) btfd_scan__amend_steps(s, &alt, a.idx, a.n, a.at);
  }
  if (!rc) {
    if (j >= 0) btfd_scan__swap_class(s, j, a.idx != NULL);
    s->cls_decided = s->switch_done = 1;
    snprintf(s->cls_probe, sizeof s->cls_probe, "%s", a.probe);
    s->early_json = a.first, a.first = NULL;
    snprintf(s->st.cls_early, sizeof s->st.cls_early, "%s", a.chosen);
    s->st.switch_at = a.idx ? a.at : 0;
    s->st.switch_added = a.idx ? a.n : 0;
    s->st.switch_dropped = a.idx ? a.dropped : 0;
    BTF_INFO("scan", "%s: resumes the switch: class %s from step %d (%d steps)", s->spec.id,
             a.chosen, a.at, s->sched.n_steps);
  }
  if (rc) btfd_error_wrap(err, rc, "%s: ", s->spec.id);
  btf_sched_free(&alt);
  free(a.idx), free(a.first);
  return rc;
}
