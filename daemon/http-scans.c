/* http-scans.c — btfd's routes of scans, the queue and batches (http.h
 * lists them), and the validation of their bodies.
 *
 * Validation is strict and total: bodies must be a JSON object of known
 * fields with the right types and ranges, ids must look like ids, sample
 * names are [A-Za-z0-9._-] starting alphanumeric (no "/", no ".."), so no
 * input reaches a path but ids the store made. Nothing here aborts on bad
 * input: every path answers with a status and {"error": ...}.
 */
#include "daemon/http-private.h"
#include "daemon/defaults.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <time.h>

/* ---- body validation ------------------------------------------------------- */

/* "application/json", in any case, alone or before parameters
 * ("; charset=utf-8"): the media type is case-insensitive and exact (RFC
 * 9110 8.3.1), so "application/jsonx" is not it */
static int media_is_json(const char *ct)
{
  static const char want[] = "application/json";
  while (*ct == ' ' || *ct == '\t') ct++;
  if (strncasecmp(ct, want, sizeof want - 1)) return 0;
  ct += sizeof want - 1;
  while (*ct == ' ' || *ct == '\t') ct++;
  return *ct == 0 || *ct == ';';
}

json_t *http_parse_body(btfd_http_t *h, struct MHD_Connection *c, req_t *r, int allow_empty,
                          enum MHD_Result *ret)
{
  if (r->len == 0 && allow_empty) return json_object();
  const char *ct = MHD_lookup_connection_value(c, MHD_HEADER_KIND, "Content-Type");
  if (ct && !media_is_json(ct)) {
    *ret = http_send_error(h, c, 415, "unsupported_media_type",
                      "Content-Type must be application/json, not '%.100s' (with curl: -H "
                      "'Content-Type: application/json')", ct);
    return NULL;
  }
  json_error_t je;
  json_t *j = json_loadb(r->body ? r->body : "", r->len, JSON_REJECT_DUPLICATES, &je);
  if (!j) {
    *ret = http_send_error(h, c, 400, "invalid_json", "body is not JSON: %s (line %d, column %d)",
                      je.text, je.line, je.column);
    return NULL;
  }
  if (!json_is_object(j)) {
    json_decref(j);
    *ret = http_send_error(h, c, 400, "invalid_json", "body must be a JSON object");
    return NULL;
  }
  return j;
}

/* The first field of j that known (NULL-terminated; NULL: none allowed)
 * does not list, with "unknown field 'K' (known: a, b)" or "(no fields)"
 * in msg; NULL when every field is known. */
const char *http_unknown_field(json_t *j, const char *const *known, char *msg, size_t n)
{
  const char *k;
  json_t *v;
  json_object_foreach(j, k, v)
  {
    int ok = 0;
    for (int i = 0; known && known[i] && !ok; i++) ok = !strcmp(k, known[i]);
    if (ok) continue;
    size_t at = (size_t)snprintf(msg, n, "unknown field '%.60s' (%s", k,
                                 known && known[0] ? "known: " : "no fields");
    for (int i = 0; known && known[i] && at < n; i++)
      at += (size_t)snprintf(msg + at, n - at, "%s%s", i ? ", " : "", known[i]);
    if (at < n) snprintf(msg + at, n - at, ")");
    return k;
  }
  return NULL;
}

/* Checks one scan description; on success *opts is the stored options
 * object (without sample). Returns 0 or writes msg. */
static int check_scan(const btfd_http_t *h, json_t *j, const char *where, const char **sample,
                      json_t **opts, char *msg, size_t n)
{
  const btfd_queue_t *q = h->q;
  *opts = NULL;
  json_t *v;
  static const char *const known[] = {"sample", "n_s", "early_stop", "target_err",
                                      "target_log_rmse", "stop_gain", "plateau_rel",
                                      "plateau_steps", "noise_seed", "basis", "schedule",
                                      "log_basis", "final_fit", "class", "budget_s", "code",
                                      "rotations", NULL};
  char um[400];
  if (http_unknown_field(j, known, um, sizeof um)) {
    snprintf(msg, n, "%s%s", where, um);
    return -1;
  }
  json_t *s = json_object_get(j, "sample");
  if (!s) {
    snprintf(msg, n, "%sfield 'sample' is required", where);
    return -1;
  }
  if (!json_is_string(s)) {
    snprintf(msg, n, "%sfield 'sample' must be a string", where);
    return -1;
  }
  if (!btfd_http_valid_name(json_string_value(s))) {
    snprintf(msg, n, "%sfield 'sample': 1..63 characters of A-Z a-z 0-9 . _ -, starting with "
             "a letter or digit, no '..'", where);
    return -1;
  }
  *sample = json_string_value(s);
  struct { const char *k; int kind; double lo, hi; } rules[] = {
    {"n_s", 'i', 1, 100000},         {"plateau_steps", 'i', 1, 100000},
    {"noise_seed", 'i', 0, 9.0e18},  {"target_err", 'd', 1e-9, 10},
    {"plateau_rel", 'd', 0, 1},      {"early_stop", 'b', 0, 0},
    {"target_log_rmse", 'd', 1e-6, 100}, {"stop_gain", 'd', 1e-6, 0.99},
    {"budget_s", 'd', 1, 1e7},
    {"basis", 's', 0, 0},            {"schedule", 's', 0, 0},
    {"log_basis", 's', 0, 0},
  };
  for (size_t i = 0; i < sizeof rules / sizeof rules[0]; i++) {
    v = json_object_get(j, rules[i].k);
    if (!v) continue;
    const char *bad = NULL;
    if (rules[i].kind == 'i') {
      if (!json_is_integer(v)) bad = "an integer";
      else if (json_integer_value(v) < rules[i].lo || json_integer_value(v) > rules[i].hi)
        bad = "in range";
    } else if (rules[i].kind == 'd') {
      if (!json_is_number(v)) bad = "a number";
      else if (!(json_number_value(v) >= rules[i].lo && json_number_value(v) <= rules[i].hi))
        bad = "in range";
    } else if (rules[i].kind == 'b') {
      if (!json_is_boolean(v)) bad = "true or false";
    } else if (!json_is_string(v) || !btfd_http_valid_name(json_string_value(v))) {
      bad = "a file name in the library (A-Z a-z 0-9 . _ -)";
    }
    if (bad) {
      if (!strcmp(bad, "in range"))
        snprintf(msg, n, "%sfield '%s' must be in [%g, %g]", where, rules[i].k, rules[i].lo,
                 rules[i].hi);
      else
        snprintf(msg, n, "%sfield '%s' must be %s", where, rules[i].k, bad);
      return -1;
    }
  }
  /* a stop rule without the early stop would be kept and never applied */
  json_t *es = json_object_get(j, "early_stop");
  if (!(json_is_boolean(es) ? json_is_true(es) : h->cfg->early_stop)) {
    static const char *const rules[] = {"target_err", "target_log_rmse", "stop_gain",
                                        "plateau_rel", "plateau_steps", NULL};
    for (int i = 0; rules[i]; i++)
      if (json_object_get(j, rules[i])) {
        snprintf(msg, n, "%sfield '%s' is a rule of the early stop, which is off for this "
                 "scan: add \"early_stop\": true", where, rules[i]);
        return -1;
      }
  }
  if (!json_object_get(j, "basis") != !json_object_get(j, "schedule")) {
    snprintf(msg, n, "%s'basis' and 'schedule' go together (a schedule is built for one "
             "basis)", where);
    return -1;
  }
  /* a default scan's code and n_s against the rig, here rather than when
   * it runs */
  json_t *ns = json_object_get(j, "n_s"), *code = json_object_get(j, "code");
  if (code && (!json_is_string(code) || json_string_length(code) == 0 ||
               json_string_length(code) >= sizeof h->cfg->code)) {
    snprintf(msg, n, "%sfield 'code' must be a code name such as smatrix, arc:5, klimit:8 or "
             "identity", where);
    return -1;
  }
  if (code && json_object_get(j, "schedule")) {
    snprintf(msg, n, "%s'code' applies to the default schedule only, not with 'schedule'", where);
    return -1;
  }
  /* the rotations a default schedule may visit: distinct indices of the rig's */
  json_t *rots = json_object_get(j, "rotations");
  int n_rot = 0;
  if (rots) {
    const int rig_rot = q ? btfd_queue_rig(q)->n_rot : 64;
    uint64_t seen = 0;
    size_t i;
    json_t *v;
    int bad = !json_is_array(rots) || json_array_size(rots) == 0;
    json_array_foreach(rots, i, v)
    {
      json_int_t r = json_is_integer(v) ? json_integer_value(v) : -1;
      if (r < 0 || r >= rig_rot || r >= 64 || ((seen >> r) & 1)) bad = 1;
      else seen |= 1ull << r, n_rot++;
    }
    if (bad) {
      snprintf(msg, n, "%sfield 'rotations' must be a non-empty array of distinct rotation "
               "indices 0..%d", where, rig_rot - 1);
      return -1;
    }
    if (json_object_get(j, "schedule")) {
      snprintf(msg, n, "%s'rotations' applies to the default schedule only, not with "
               "'schedule'", where);
      return -1;
    }
  }
  char nmsg[300];
  if ((ns || code || rots) && q && !json_object_get(j, "schedule") &&
      btfd_queue_check_ns(q, json_string_value(code), n_rot,
                          ns ? (int)json_integer_value(ns) : 0, nmsg, sizeof nmsg)) {
    snprintf(msg, n, "%sfield %s", where, nmsg);
    return -1;
  }
  json_t *ff = json_object_get(j, "final_fit");
  if (ff && (!json_is_string(ff) || (strcmp(json_string_value(ff), "log") &&
                                     strcmp(json_string_value(ff), "relative")))) {
    snprintf(msg, n, "%sfield 'final_fit' must be \"log\" or \"relative\"", where);
    return -1;
  }
  if (ff && !strcmp(json_string_value(ff), "relative") && json_object_get(j, "log_basis")) {
    snprintf(msg, n, "%s'log_basis' is the final log fit's basis: not with final_fit "
             "\"relative\"", where);
    return -1;
  }
  if (ff && !strcmp(json_string_value(ff), "log") && json_object_get(j, "basis") &&
      !json_object_get(j, "log_basis")) {
    snprintf(msg, n, "%sfinal_fit \"log\" with a library 'basis' needs a 'log_basis' (btfd "
             "trains its own only for its default basis)", where);
    return -1;
  }
  if (json_object_get(j, "basis") && json_object_get(j, "n_s")) {
    snprintf(msg, n, "%s'n_s' applies to the default schedule only, not with 'schedule'",
             where);
    return -1;
  }
  json_t *cl = json_object_get(j, "class");
  const int is_auto = json_is_string(cl) && !strcmp(json_string_value(cl), "auto");
  if (cl && !is_auto &&
      (!json_is_string(cl) || !q ||
       !btfd_classes_get(btfd_queue_classes(q), json_string_value(cl), NULL))) {
    char names[600] = BTFD_BUILTIN_CLASSES;
    if (q) btfd_classes_names(btfd_queue_classes(q), names, sizeof names);
    snprintf(msg, n, "%sfield 'class' must be auto or one of %.300s%s%.40s%s", where, names,
             json_is_string(cl) ? ", not '" : "", json_is_string(cl) ? json_string_value(cl) : "",
             json_is_string(cl) ? "'" : "");
    return -1;
  }
  if (cl && json_object_get(j, "basis")) {
    snprintf(msg, n, "%s'class' chooses the default basis: not with a library 'basis'", where);
    return -1;
  }
  /* auto chooses between the classes' log bases: the log fit, theirs */
  const int want_auto =
      is_auto || (!cl && !json_object_get(j, "basis") && !strcmp(h->cfg->cls, "auto"));
  if (want_auto) {
    const char *f = json_string_value(json_object_get(j, "final_fit"));
    if (f ? !strcmp(f, "relative") : !h->cfg->final_log) {
      snprintf(msg, n, "%sclass auto chooses between the classes' log bases: it needs "
               "final_fit \"log\"", where);
      return -1;
    }
    if (json_object_get(j, "log_basis")) {
      snprintf(msg, n, "%sclass auto uses each class's own log basis: not with a library "
               "'log_basis'", where);
      return -1;
    }
  }
  *opts = json_deep_copy(j);
  if (!*opts) {
    snprintf(msg, n, "%sout of memory", where);
    return -1;
  }
  json_object_del(*opts, "sample");
  /* the class is fixed at submit: a scan resumed after a config change
   * keeps the basis its frames were taken for */
  if (!cl && !json_object_get(j, "basis"))
    json_object_set_new(*opts, "class", json_string(h->cfg->cls));
  /* the class whose schedule an auto scan runs, fixed with it */
  /* and the code, for the same reason */
  if (!code && !json_object_get(j, "schedule"))
    json_object_set_new(*opts, "code", json_string(h->cfg->code));
  if (want_auto)
    json_object_set_new(*opts, "probe_class",
                        json_string(strcmp(h->cfg->cls, "auto") ? h->cfg->cls : "leather"));
  return 0;
}


static json_t *jtime(double t)
{
  if (!(t > 0)) return json_null();
  time_t s = (time_t)t;
  struct tm tm;
  gmtime_r(&s, &tm);
  char b[40];
  strftime(b, sizeof b, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return json_string(b);
}

/* ---- scan JSON -------------------------------------------------------------- */

json_t *http_scan_json(btfd_http_t *h, const btfd_scan_rec_t *r)
{
  btfd_queue_snap_t snap;
  btfd_queue_snapshot(h->q, &snap);
  int live = !strcmp(snap.id, r->id);
  int steps_done = r->steps_done, steps_total = r->steps_total;
  long frames = r->frames_done;
  double elapsed = r->rig_time_s, remaining = NAN, running_err = NAN, final_err = r->final_err;
  int state = r->state;
  json_t *o = json_object();
  json_object_set_new(o, "id", json_string(r->id));
  json_object_set_new(o, "sample", json_string(r->sample));
  if (live && snap.running) {
    const btfd_scan_status_t *s = &snap.st;
    state = s->state;
    if (s->steps_done > steps_done) steps_done = s->steps_done;
    if (s->steps_total > 0) steps_total = s->steps_total;
    if (s->frames_done > frames) frames = s->frames_done;
    elapsed = s->rig_elapsed_s;
    remaining = s->rig_remaining_s;
    running_err = s->running_err;
    json_object_set_new(o, "retries", json_integer(r->retries + s->retries));
    json_object_set_new(o, "exposure", json_pack("{s:I,s:I,s:I}", "retakes", (json_int_t)s->retakes,
                                                 "saturated", (json_int_t)s->saturated,
                                                 "dead_images", (json_int_t)s->dead_images));
    if (s->verdict[0])
      json_object_set_new(o, "quality", json_pack("{s:s,s:s}", "verdict", s->verdict,
                                                  "warning", s->warning));
    json_t *est = json_pack("{s:i,s:b}", "steps", s->est_steps, "final", s->est_final);
    if (est) json_object_set_new(est, "log_rmse", http_jnum(s->est_log_rmse));
    if (est) json_object_set_new(est, "predicted_full_log_rmse", http_jnum(s->est_full_log_rmse));
    json_object_set_new(o, "estimate", est ? est : json_null());
    json_object_set_new(o, "solver_queue",
                        json_pack("{s:i,s:i,s:I}", "depth", s->queue_depth, "high",
                                  s->queue_high, "overflows", (json_int_t)s->queue_overflows));
    if (s->message[0]) json_object_set_new(o, "message", json_string(s->message));
    if (s->cls_chosen[0]) json_object_set_new(o, "class_chosen", json_string(s->cls_chosen));
    if (s->cls_early[0])
      json_object_set_new(o, "class_switch",
                          json_pack("{s:s,s:b,s:i,s:i,s:i}", "first_frames", s->cls_early,
                                    "switched", s->switch_at > 0, "at_step", s->switch_at,
                                    "steps_added", s->switch_added, "steps_dropped",
                                    s->switch_dropped));
    if (s->fallback_at)
      json_object_set_new(o, "fallback", json_pack("{s:i,s:i}", "at_step", s->fallback_at,
                                                   "steps_added", s->fallback_added));
  }
  char held_msg[400];
  int held_state;
  const int held = !(live && snap.running) &&
                   btfd_queue_unrecorded(h->q, r->id, &held_state, held_msg, sizeof held_msg);
  if (held) {
    state = held_state;
    json_object_set_new(o, "message", json_string(held_msg));
  }
  if (live && !snap.running && snap.preparing[0] && !json_object_get(o, "message"))
    json_object_set_new(o, "message", json_string(snap.preparing));
  json_object_set_new(o, "state", json_string(btfd_state_name(state)));
  json_object_set_new(o, "phase", json_string(live ? snap.phase : state == BTFD_QUEUED ? "queued" : "done"));
  if (!json_object_get(o, "message")) json_object_set_new(o, "message", json_string(r->message));
  json_object_set_new(o, "progress",
                      steps_total > 0 ? json_real((double)steps_done / steps_total) : json_real(0));
  json_object_set_new(o, "steps_done", json_integer(steps_done));
  json_object_set_new(o, "steps_total", json_integer(steps_total));
  json_object_set_new(o, "frames_done", json_integer(frames));
  json_object_set_new(o, "rig_elapsed_s", json_real(elapsed));
  json_object_set_new(o, "rig_remaining_s", http_jnum(remaining));
  json_object_set_new(o, "running_err", http_jnum(running_err));
  json_object_set_new(o, "final_err", http_jnum(final_err));
  json_object_set_new(o, "stop_reason", json_string(r->stop_reason));
  json_object_set_new(o, "backends", json_string(r->backends));
  json_object_set_new(o, "batch", r->batch_id[0] ? json_string(r->batch_id) : json_null());
  json_object_set_new(o, "created_at", jtime(r->created_s));
  json_object_set_new(o, "started_at", jtime(r->started_s));
  json_object_set_new(o, "stopped_at", jtime(r->stopped_s));
  json_object_set_new(o, "resumes", json_integer(r->resumes));
  if (!json_object_get(o, "retries")) json_object_set_new(o, "retries", json_integer(r->retries));
  json_t *opts = json_loads(r->options, 0, NULL);
  json_t *cls = json_object_get(opts, "class");
  json_object_set_new(o, "class", json_is_string(cls) ? json_copy(cls) : json_null());
  json_object_set_new(o, "options", opts ? opts : json_object());
  char p[1200];
  snprintf(p, sizeof p, "%s/scans/%s/result.exr", h->cfg->state_dir, r->id);
  json_object_set_new(o, "has_result", json_boolean(btf_path_exists(p)));
  snprintf(p, sizeof p, "%s/scans/%s/preview.png", h->cfg->state_dir, r->id);
  json_object_set_new(o, "has_preview", json_boolean(btf_path_exists(p)));
  return o;
}


static enum MHD_Result route_submit(btfd_http_t *h, struct MHD_Connection *c, req_t *rq)
{
  enum MHD_Result ret = MHD_NO;
  json_t *j = http_parse_body(h, c, rq, 0, &ret);
  if (!j) return ret;
  const char *sample;
  json_t *opts;
  char msg[400];
  if (check_scan(h, j, "", &sample, &opts, msg, sizeof msg)) {
    json_decref(j);
    return http_send_error(h, c, 400, "invalid_argument", "%s", msg);
  }
  char *os = json_dumps(opts, JSON_COMPACT | JSON_SORT_KEYS);
  json_decref(opts);
  char id[40];
  btf_error_t err = {0};
  int rc = btfd_store_add_scan(h->store, sample, os, NULL, id, &err);
  free(os);
  if (!rc) BTF_INFO("http", "scan %s queued (sample %s)", id, sample);
  json_decref(j);
  if (rc) return http_send_btf_error(h, c, rc, &err);
  btfd_queue_kick(h->q);
  char href[80];
  snprintf(href, sizeof href, "/api/v1/scans/%s", id);
  return http_send_json_at(h, c, 202, json_pack("{s:s,s:s,s:s}", "id", id, "state", "queued",
                                           "href", href), href);
}

static int parse_time(json_t *v, double *out)
{
  if (json_is_number(v)) {
    *out = json_number_value(v);
    return *out >= 0 && *out < 1e11 ? 0 : -1;
  }
  if (!json_is_string(v)) return -1;
  struct tm tm;
  memset(&tm, 0, sizeof tm);
  const char *e = strptime(json_string_value(v), "%Y-%m-%dT%H:%M:%S", &tm);
  if (!e) return -1;
  if (*e == '.') {
    e++;
    while (*e >= '0' && *e <= '9') e++;
  }
  if (strcmp(e, "Z") && strcmp(e, "+00:00")) return -1; /* UTC only: no silent zone guess */
  *out = (double)timegm(&tm);
  return 0;
}

static enum MHD_Result route_batch(btfd_http_t *h, struct MHD_Connection *c, req_t *rq)
{
  enum MHD_Result ret = MHD_NO;
  json_t *j = http_parse_body(h, c, rq, 0, &ret);
  if (!j) return ret;
  static const char *const known[] = {"start_at", "missed", "scans", NULL};
  char um[200];
  if (http_unknown_field(j, known, um, sizeof um)) {
    json_decref(j);
    return http_send_error(h, c, 400, "invalid_argument", "%s", um);
  }
  double start;
  if (parse_time(json_object_get(j, "start_at"), &start)) {
    json_decref(j);
    return http_send_error(h, c, 400, "invalid_argument",
                      "field 'start_at' is required: Unix seconds or \"YYYY-MM-DDTHH:MM:SSZ\"");
  }
  json_t *m = json_object_get(j, "missed");
  const char *missed = m ? json_string_value(m) : "run";
  if (!missed || (strcmp(missed, "run") && strcmp(missed, "skip"))) {
    json_decref(j);
    return http_send_error(h, c, 400, "invalid_argument", "field 'missed' must be \"run\" or \"skip\"");
  }
  json_t *sc = json_object_get(j, "scans");
  size_t n = json_is_array(sc) ? json_array_size(sc) : 0;
  if (n < 1 || n > 100) {
    json_decref(j);
    return http_send_error(h, c, 400, "invalid_argument",
                      "field 'scans' must be an array of 1..100 scan objects");
  }
  const char **samples = calloc(n, sizeof *samples);
  char **opts = calloc(n, sizeof *opts);
  char (*ids)[40] = calloc(n, 40);
  char msg[400];
  int bad = !samples || !opts || !ids;
  for (size_t i = 0; i < n && !bad; i++) {
    json_t *o, *e = json_array_get(sc, i);
    char where[32];
    snprintf(where, sizeof where, "scans[%zu]: ", i);
    if (!json_is_object(e)) {
      snprintf(msg, sizeof msg, "%smust be an object", where);
      bad = 1;
    } else if (check_scan(h, e, where, &samples[i], &o, msg, sizeof msg)) {
      bad = 1;
    } else {
      opts[i] = json_dumps(o, JSON_COMPACT | JSON_SORT_KEYS);
      json_decref(o);
    }
  }
  char bid[40];
  btf_error_t err = {0};
  int rc = bad ? 0
               : btfd_store_add_batch(h->store, start, missed, (int)n, samples,
                                      (const char *const *)opts, bid, ids, &err);
  if (!bad && !rc) {
    json_t *arr = json_array();
    for (size_t i = 0; i < n; i++) json_array_append_new(arr, json_string(ids[i]));
    char loc[80];
    snprintf(loc, sizeof loc, "/api/v1/batches/%s", bid);
    ret = http_send_json_at(h, c, 202, json_pack("{s:s,s:o,s:o,s:s}", "id", bid, "start_at",
                                            jtime(start), "scans", arr, "missed", missed),
                       loc);
    BTF_INFO("http", "batch %s of %zu scans queued, start %.0f", bid, n, start);
    btfd_queue_kick(h->q);
  } else if (bad) {
    ret = http_send_error(h, c, 400, "invalid_argument", "%s", msg);
  } else {
    ret = http_send_btf_error(h, c, rc, &err);
  }
  for (size_t i = 0; i < n && opts; i++) free(opts[i]);
  free(opts);
  free(samples);
  free(ids);
  json_decref(j);
  return ret;
}

static json_t *batch_json(const btfd_batch_rec_t *b, char (*ids)[40])
{
  json_t *o = json_pack("{s:s,s:o,s:s,s:s,s:o,s:i}", "id", b->id, "start_at",
                        jtime(b->start_at_s), "missed", b->missed, "state", b->state,
                        "created_at", jtime(b->created_s), "n_scans", b->n_scans);
  if (ids) {
    json_t *a = json_array();
    for (int i = 0; i < b->n_scans; i++) json_array_append_new(a, json_string(ids[i]));
    json_object_set_new(o, "scans", a);
  }
  return o;
}

const http_sub_t http_scan_subs[] = {
    {"", HTTP_GET, -1},
    {"pause", HTTP_POST, BTFD_CMD_PAUSE},
    {"resume", HTTP_POST, BTFD_CMD_RESUME},
    {"stop", HTTP_POST, BTFD_CMD_STOP},
    {"abort", HTTP_POST, BTFD_CMD_ABORT},
    {"result", HTTP_GET, -1},
    {"preview.png", HTTP_GET, -1},
    {"events", HTTP_GET, -1},
    {"view", HTTP_GET, -1},
    {"render", HTTP_GET, -1},
    {"score", HTTP_GET, -1},
    {"log", HTTP_GET, -1},
    {NULL, 0, -1}};

/* A list's page: ?limit=N (1..1000, default 100) and ?before=ID, the last
 * id of the page before, an id of kind prefix (NULL: the first page). 0, or
 * -1 with the 400 queued in *ret. Whether the store has that id is the
 * caller's to ask. */
static int page_query(btfd_http_t *h, struct MHD_Connection *c, char prefix, const char *what,
                      int *limit, const char **before, enum MHD_Result *ret)
{
  const char *lq = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "limit");
  *before = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "before");
  *limit = 100;
  if (lq && btf_parse_int(lq, 1, 1000, limit)) {
    *ret = http_send_error(h, c, 400, "invalid_argument", "limit must be 1..1000");
    return -1;
  }
  if (*before && !http_valid_id(*before, prefix)) {
    *ret = http_send_error(h, c, 400, "invalid_argument", "before '%.30s' is not a %s id",
                           *before, what);
    return -1;
  }
  return 0;
}

enum MHD_Result http_route_scans(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k)
{
  btf_error_t err = {0};
  if (k->post) return route_submit(h, c, k->rq);
  if (!k->get) return http_method_not_allowed(h, c, k->method, k->url);
  const char *sq = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "state");
  int state = -1, limit;
  const char *bq;
  enum MHD_Result ret;
  if (sq && (state = btfd_state_parse(sq)) < 0)
    return http_send_error(h, c, 400, "invalid_argument", "state '%.40s' is not a scan state", sq);
  if (page_query(h, c, 's', "scan", &limit, &bq, &ret)) return ret;
  /* the cursor: one the store has */
  btfd_scan_rec_t br;
  int rc = bq ? btfd_store_get_scan(h->store, bq, &br, &err) : 0;
  if (rc) return http_send_btf_error(h, c, rc, &err);
  btfd_scan_rec_t *rs;
  int n;
  rc = btfd_store_list_scans(h->store, state, bq, limit, &rs, &n, &err);
  if (rc) return http_send_btf_error(h, c, rc, &err);
  json_t *a = json_array();
  for (int i = 0; i < n; i++) json_array_append_new(a, http_scan_json(h, &rs[i]));
  /* a full page may have more behind it: where to read on */
  char next[160] = "";
  if (n == limit && n > 0)
    snprintf(next, sizeof next, "/api/v1/scans?before=%s&limit=%d%s%s", rs[n - 1].id, limit,
             sq ? "&state=" : "", sq ? btfd_state_name(state) : "");
  free(rs);
  return http_send_json(h, c, 200, json_pack("{s:o,s:o}", "scans", a, "next",
                                        next[0] ? json_string(next) : json_null()));
}

enum MHD_Result http_route_scan(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k)
{
  btf_error_t err = {0};
  enum MHD_Result ret;
  const int get = k->get, post = k->post;
  req_t *rq = k->rq;
  char id[24];
  const char *rest = k->rest, *slash = strchr(rest, '/');
  size_t n = slash ? (size_t)(slash - rest) : strlen(rest);
  const http_sub_t *s = http_scan_subs;
  while (s->name && strcmp(s->name, slash ? slash + 1 : "")) s++;
  if (!s->name) return http_send_error(h, c, 404, "not_found", "no route %.200s", k->url);
  if (!((get && (s->methods & HTTP_GET)) || (post && (s->methods & HTTP_POST))))
    return http_method_not_allowed(h, c, k->method, k->url);
  if (n >= sizeof id) return http_send_error(h, c, 404, "not_found", "no scan with that id");
  memcpy(id, rest, n);
  id[n] = 0;
  if (!http_valid_id(id, 's'))
    return http_send_error(h, c, 404, "not_found", "'%.30s' is not a scan id", id);
  btfd_scan_rec_t r;
  int rc = btfd_store_get_scan(h->store, id, &r, &err);
  if (rc) return http_send_btf_error(h, c, rc, &err);
  const char *sub = slash ? slash + 1 : "";
  if (!*sub) return http_send_json(h, c, 200, http_scan_json(h, &r));
  const int cmd = s->cmd;
  if (cmd >= 0) {
    ret = MHD_NO;
    json_t *j = http_parse_body(h, c, rq, 1, &ret);
    if (!j) return ret;
    int immediate = 0;
    static const char *const pause_known[] = {"immediate", NULL};
    char um[200];
    if (http_unknown_field(j, cmd == BTFD_CMD_PAUSE ? pause_known : NULL, um, sizeof um)) {
      json_decref(j);
      return http_send_error(h, c, 400, "invalid_argument", "%s", um);
    }
    const char *k;
    json_t *v;
    json_object_foreach(j, k, v)
    {
      if (!json_is_boolean(v)) {
        json_decref(j);
        return http_send_error(h, c, 400, "invalid_argument", "field 'immediate' must be true or false");
      }
      immediate = json_is_true(v);
    }
    json_decref(j);
    rc = btfd_queue_command(h->q, id, cmd, immediate, &err);
    if (rc) return http_send_btf_error(h, c, rc, &err);
    BTF_INFO("http", "scan %s: %s requested", id, sub);
    btfd_queue_kick(h->q);
    return http_send_json(h, c, 202, json_pack("{s:s,s:s}", "id", id, "requested", sub));
  }
  if (btfd_view_route(h, c, id, sub, k->method, &ret)) return ret;
  char path[1200];
  if (!strcmp(sub, "result")) {
    snprintf(path, sizeof path, "%s/scans/%s/result.exr", h->cfg->state_dir, id);
    if (!btf_path_exists(path))
      return http_send_error(h, c, 409, "no_result", "scan %s has no result (state %s)", id,
                        btfd_state_name(r.state));
    char disp[200];
    snprintf(disp, sizeof disp, "attachment; filename=\"%s-%s.exr\"", r.sample, id);
    return http_send_file(h, c, path, "application/octet-stream", disp);
  }
  if (!strcmp(sub, "preview.png")) {
    snprintf(path, sizeof path, "%s/scans/%s/preview.png", h->cfg->state_dir, id);
    if (!btf_path_exists(path))
      return http_send_error(h, c, 409, "no_preview", "scan %s has no preview yet", id);
    return http_send_file(h, c, path, "image/png", NULL);
  }
  if (!strcmp(sub, "events")) return http_route_events(h, c, &r);
  return http_send_error(h, c, 404, "not_found", "no route %.200s", k->url);
}

enum MHD_Result http_route_queue(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k)
{
  btf_error_t err = {0};
  if (!k->get) return http_method_not_allowed(h, c, k->method, k->url);
  char (*ids)[40];
  int n;
  int rc = btfd_store_queue(h->store, &ids, &n, &err);
  if (rc) return http_send_btf_error(h, c, rc, &err);
  json_t *a = json_array();
  for (int i = 0; i < n; i++) json_array_append_new(a, json_string(ids[i]));
  free(ids);
  btfd_queue_snap_t snap;
  btfd_queue_snapshot(h->q, &snap);
  return http_send_json(h, c, 200, json_pack("{s:o,s:o}", "order", a, "running",
                                        snap.id[0] ? json_string(snap.id) : json_null()));
}

enum MHD_Result http_route_queue_edit(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k)
{
  btf_error_t err = {0};
  req_t *rq = k->rq;
  if (!k->post) return http_method_not_allowed(h, c, k->method, k->url);
  int clear = !strcmp(k->url, "/api/v1/queue/clear");
  enum MHD_Result ret = MHD_NO;
  json_t *j = http_parse_body(h, c, rq, clear, &ret);
  if (!j) return ret;
  static const char *const move_known[] = {"id", "position", NULL};
  char um[200];
  if (http_unknown_field(j, clear ? NULL : move_known, um, sizeof um)) {
    json_decref(j);
    return http_send_error(h, c, 400, "invalid_argument", "%s", um);
  }
  int rc;
  if (clear) {
    int nr = 0;
    rc = btfd_store_queue_clear(h->store, &nr, &err);
    json_decref(j);
    if (rc) return http_send_btf_error(h, c, rc, &err);
    return http_send_json(h, c, 200, json_pack("{s:i}", "removed", nr));
  }
  json_t *jid = json_object_get(j, "id"), *jp = json_object_get(j, "position");
  if (!json_is_string(jid) || !json_is_integer(jp) || json_integer_value(jp) < 0 ||
      json_integer_value(jp) > 1000000) {
    json_decref(j);
    return http_send_error(h, c, 400, "invalid_argument",
                      "fields 'id' (a scan id) and 'position' (integer >= 0) are required");
  }
  char id[40];
  snprintf(id, sizeof id, "%s", json_string_value(jid));
  int pos = (int)json_integer_value(jp);
  json_decref(j);
  if (!http_valid_id(id, 's'))
    return http_send_error(h, c, 404, "not_found", "'%.30s' is not a scan id", id);
  rc = btfd_store_queue_move(h->store, id, pos, &err);
  if (rc) return http_send_btf_error(h, c, rc, &err);
  char (*ids)[40];
  int n;
  if ((rc = btfd_store_queue(h->store, &ids, &n, &err))) return http_send_btf_error(h, c, rc, &err);
  json_t *a = json_array();
  for (int i = 0; i < n; i++) json_array_append_new(a, json_string(ids[i]));
  free(ids);
  return http_send_json(h, c, 200, json_pack("{s:o}", "order", a));
}

enum MHD_Result http_route_batches(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k)
{
  btf_error_t err = {0};
  if (k->post) return route_batch(h, c, k->rq);
  if (!k->get) return http_method_not_allowed(h, c, k->method, k->url);
  /* pages as the scans' do: ?before=ID&limit=N, "next" the following one */
  int limit;
  const char *bq;
  enum MHD_Result ret;
  if (page_query(h, c, 'b', "batch", &limit, &bq, &ret)) return ret;
  btfd_batch_rec_t b0;
  char (*ids0)[40] = NULL;
  int rc = bq ? btfd_store_get_batch(h->store, bq, &b0, &ids0, &err) : 0;
  free(ids0);
  if (rc) return http_send_btf_error(h, c, rc, &err);
  btfd_batch_rec_t *bs;
  int n;
  rc = btfd_store_list_batches(h->store, bq, limit, &bs, &n, &err);
  if (rc) return http_send_btf_error(h, c, rc, &err);
  json_t *a = json_array();
  for (int i = 0; i < n; i++) json_array_append_new(a, batch_json(&bs[i], NULL));
  char next[120] = "";
  if (n == limit && n > 0)
    snprintf(next, sizeof next, "/api/v1/batches?before=%s&limit=%d", bs[n - 1].id, limit);
  free(bs);
  return http_send_json(h, c, 200, json_pack("{s:o,s:o}", "batches", a, "next",
                                             next[0] ? json_string(next) : json_null()));
}

enum MHD_Result http_route_batch(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k)
{
  btf_error_t err = {0};
  if (!k->get) return http_method_not_allowed(h, c, k->method, k->url);
  const char *id = k->rest;
  if (!http_valid_id(id, 'b'))
    return http_send_error(h, c, 404, "not_found", "'%.30s' is not a batch id", id);
  btfd_batch_rec_t b;
  char (*ids)[40];
  int rc = btfd_store_get_batch(h->store, id, &b, &ids, &err);
  if (rc) return http_send_btf_error(h, c, rc, &err);
  json_t *o = batch_json(&b, ids);
  free(ids);
  return http_send_json(h, c, 200, o);
}
