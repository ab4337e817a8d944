/* http.c — the REST server (see http.h for the routes).
 *
 * Request life (libmicrohttpd): the handler is called once with the headers
 * (we allocate a request context and return, so MHD can keep the
 * connection alive), then with each body chunk (appended, up to
 * max_body_bytes; a declared Content-Length above it is answered 413 at
 * once, a chunked body above it is drained and answered 413), then once
 * more with no data, when the request is routed and answered. Queuing on
 * that later call, not the first, keeps HTTP/1.1 keep-alive: about 3x the
 * throughput (docs: ECOSYSTEM.md).
 *
 * Validation is strict and total: bodies must be a JSON object of known
 * fields with the right types and ranges, ids must look like ids, sample
 * names are [A-Za-z0-9._-] starting alphanumeric (no "/", no ".."), so no
 * input reaches a path but ids the store made. Nothing here aborts on bad
 * input: every path answers with a status and {"error": ...}.
 *
 * Events. One ring of the last RING events (seq, scan id, type, JSON).
 * A stream (GET .../events) starts with a "status" event, then sends every
 * ring event of its scan with seq above its cursor; a final "state" event
 * ends it. With nothing to send it suspends its connection and sits in the
 * waiter list; btfd_http_publish and the keep-alive ticker resume waiters.
 * A stream that falls more than RING events behind gets an "overrun" event
 * (the client should re-read the status), never a silent gap.
 *
 * Connection guard (issue 19, item 9). MHD's own timeout restarts on every
 * byte, so a slowloris client sending a byte now and then holds its slot
 * for ever, and enough of them from enough addresses lock everyone out.
 * Every connection is tracked from MHD's connect notification: it waits
 * for headers from its start, and again from the end of each request (a
 * keep-alive connection's next one). The guard thread shuts (shutdown(2),
 * MHD then closes it) a connection that has waited longer than
 * header_timeout_s, and while more than 7/8 of max_connections are open it
 * shuts the oldest waiting ones first, down to that mark, so new clients
 * find a slot. A connection whose headers are in (its request being
 * served, an event stream) is never touched. The list is under guard_mu,
 * which MHD's close notification takes too: a tracked fd is not closed
 * while the guard holds it.
 */
#include "daemon/http-private.h"
#include "btf-version.h"
#include "daemon/defaults.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <jansson.h>
#include <math.h>
#include <microhttpd.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <time.h>
#include <unistd.h>

struct stream {
  btfd_http_t *h;
  struct MHD_Connection *conn;
  char id[40];
  uint64_t cursor;             /* next seq to send */
  uint64_t ka_seen;
  char *buf;                   /* formatted, not yet sent */
  size_t len, off;
  int done;                    /* final event queued: end after buf drains */
  int suspended;
  stream_t *next;              /* waiter list */
  int sent_status;
};

static void conn_mark(btfd_http_t *h, struct MHD_Connection *c, int waiting);


/* ---- errors ---------------------------------------------------------------- */

int btfd_http_status(int code, const char **name)
{
  struct { int code, status; const char *name; } map[] = {
    {BTF_EINVAL, 400, "invalid_argument"}, {BTF_ERANGE, 400, "out_of_range"},
    {BTF_EFORMAT, 400, "bad_format"},      {BTF_ENOTFOUND, 404, "not_found"},
    {BTF_ESTATE, 409, "conflict"},         {BTF_EBUSY, 409, "busy"},
    {BTF_EMISMATCH, 409, "mismatch"},      {BTF_EUNSUPPORTED, 501, "unsupported"},
    {BTF_ENOMEM, 503, "unavailable"},      {BTF_ETIMEDOUT, 504, "device_timeout"},
    {BTF_EDEVICE, 502, "device_error"},    {BTF_ECANCELED, 409, "canceled"},
    {BTF_EIO, 500, "io_error"},            {BTF_ENUMERIC, 500, "numeric_error"},
  };
  for (size_t i = 0; i < sizeof map / sizeof map[0]; i++)
    if (map[i].code == code) {
      if (name) *name = map[i].name;
      return map[i].status;
    }
  if (name) *name = "internal";
  return 500;
}

void http_count(btfd_http_t *h, int status)
{
  atomic_fetch_add(&h->req_total, 1);
  if (status < 300) atomic_fetch_add(&h->req_2xx, 1);
  else if (status < 400) atomic_fetch_add(&h->req_3xx, 1);
  else if (status < 500) atomic_fetch_add(&h->req_4xx, 1);
  else atomic_fetch_add(&h->req_5xx, 1);
}

/* location: the Location header of a 201/202 (what was created), or NULL */
enum MHD_Result http_send_text_at(btfd_http_t *h, struct MHD_Connection *c, int status,
                                    const char *ctype, char *text, size_t len,
                                    const char *location)
{
  struct MHD_Response *r =
      MHD_create_response_from_buffer(len, text, MHD_RESPMEM_MUST_FREE);
  if (!r) {
    free(text);
    return MHD_NO;
  }
  MHD_add_response_header(r, "Content-Type", ctype);
  MHD_add_response_header(r, "Cache-Control", "no-store");
  if (status == 401) MHD_add_response_header(r, "WWW-Authenticate", "Bearer realm=\"btfd\"");
  if (location) MHD_add_response_header(r, "Location", location);
  enum MHD_Result ret = MHD_queue_response(c, status, r);
  MHD_destroy_response(r);
  http_count(h, status);
  return ret;
}

enum MHD_Result http_send_text(btfd_http_t *h, struct MHD_Connection *c, int status,
                                 const char *ctype, char *text, size_t len)
{
  return http_send_text_at(h, c, status, ctype, text, len, NULL);
}

enum MHD_Result http_send_json_at(btfd_http_t *h, struct MHD_Connection *c, int status,
                                    json_t *j, const char *location)
{
  char *s = json_dumps(j, JSON_COMPACT);
  json_decref(j);
  if (!s) return MHD_NO;
  size_t n = strlen(s);
  char *t = realloc(s, n + 2);
  if (t) {
    t[n] = '\n';
    t[n + 1] = 0;
    s = t;
    n++;
  }
  return http_send_text_at(h, c, status, "application/json", s, n, location);
}

enum MHD_Result http_send_json(btfd_http_t *h, struct MHD_Connection *c, int status,
                                 json_t *j)
{
  return http_send_json_at(h, c, status, j, NULL);
}

enum MHD_Result http_send_error(btfd_http_t *h, struct MHD_Connection *c, int status,
                                  const char *code, const char *fmt, ...)
{
  char msg[600];
  va_list ap;
  va_start(ap, fmt);
  vsnprintf(msg, sizeof msg, fmt, ap);
  va_end(ap);
  if (status >= 500) BTF_WARN("http", "%d %s: %s", status, code, msg);
  else BTF_DBG("http", "%d %s: %s", status, code, msg);
  return http_send_json(h, c, status, json_pack("{s:{s:s,s:s}}", "error", "code", code, "message", msg));
}

enum MHD_Result http_send_btf_error(btfd_http_t *h, struct MHD_Connection *c, int rc,
                                      const btf_error_t *err)
{
  const char *name;
  int status = btfd_http_status(rc, &name);
  return http_send_error(h, c, status, name, "%s", err && err->msg[0] ? err->msg : btf_strerror(rc));
}

/* ---- small helpers --------------------------------------------------------- */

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

json_t *http_jnum(double v) { return isfinite(v) ? json_real(v) : json_null(); }

/* Constant time in the token's length: no early exit on the first
 * mismatching byte, and every configured token is compared. */
static int token_ok(const btfd_config_t *cfg, const char *hdr)
{
  if (cfg->n_tokens == 0) return 1;
  /* the scheme is case-insensitive (RFC 9110 11.1), the token is not */
  if (!hdr || strncasecmp(hdr, "Bearer ", 7)) return 0;
  const char *t = hdr + 7;
  size_t n = strlen(t);
  int ok = 0;
  for (int k = 0; k < cfg->n_tokens; k++) {
    const char *want = cfg->tokens[k];
    size_t m = strlen(want);
    volatile unsigned char diff = (unsigned char)(n != m);
    for (size_t i = 0; i < m; i++) diff |= (unsigned char)(want[i] ^ (i < n ? t[i] : 0));
    ok |= diff == 0;
  }
  return ok;
}

int btfd_http_valid_name(const char *s)
{
  size_t n = strlen(s);
  if (n < 1 || n > 63) return 0;
  if (!((s[0] >= 'a' && s[0] <= 'z') || (s[0] >= 'A' && s[0] <= 'Z') ||
        (s[0] >= '0' && s[0] <= '9')))
    return 0;
  for (size_t i = 0; i < n; i++) {
    char ch = s[i];
    if (!((ch >= 'a' && ch <= 'z') || (ch >= 'A' && ch <= 'Z') || (ch >= '0' && ch <= '9') ||
          ch == '.' || ch == '_' || ch == '-'))
      return 0;
  }
  return strstr(s, "..") == NULL;
}

int http_valid_id(const char *s, char prefix)
{
  if (s[0] != prefix) return 0;
  size_t n = strlen(s);
  if (n < 2 || n > 20) return 0;
  for (size_t i = 1; i < n; i++)
    if (s[i] < '0' || s[i] > '9') return 0;
  return 1;
}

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

static json_t *parse_body(btfd_http_t *h, struct MHD_Connection *c, req_t *r, int allow_empty,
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
static const char *unknown_field(json_t *j, const char *const *known, char *msg, size_t n)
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
                                      "log_basis", "final_fit", "class", "budget_s", NULL};
  char um[400];
  if (unknown_field(j, known, um, sizeof um)) {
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
  /* a default scan's n_s against the rig, here rather than when it runs */
  json_t *ns = json_object_get(j, "n_s");
  char nmsg[200];
  if (ns && q && !json_object_get(j, "schedule") &&
      btfd_queue_check_ns(q, (int)json_integer_value(ns), nmsg, sizeof nmsg)) {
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
  if (want_auto)
    json_object_set_new(*opts, "probe_class",
                        json_string(strcmp(h->cfg->cls, "auto") ? h->cfg->cls : "leather"));
  return 0;
}

/* ---- scan JSON -------------------------------------------------------------- */

static json_t *scan_json(btfd_http_t *h, const btfd_scan_rec_t *r)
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

/* ---- events ------------------------------------------------------------------ */

static void resume_waiters(btfd_http_t *h, const char *id)
{
  /* Caller holds ev_mu. */
  stream_t **pp = &h->waiters;
  while (*pp) {
    stream_t *s = *pp;
    if (!id || !strcmp(s->id, id)) {
      *pp = s->next;
      s->next = NULL;
      s->suspended = 0;
      MHD_resume_connection(s->conn);
    } else {
      pp = &s->next;
    }
  }
}

void btfd_http_publish(void *hp, const char *scan_id, const char *type, const char *json)
{
  btfd_http_t *h = hp;
  pthread_mutex_lock(&h->ev_mu);
  ev_t *e = &h->ring[h->next_seq % RING];
  free(e->json);
  e->seq = h->next_seq++;
  snprintf(e->id, sizeof e->id, "%s", scan_id);
  snprintf(e->type, sizeof e->type, "%s", type);
  e->json = strdup(json);
  const uint64_t seq = e->seq;
  resume_waiters(h, scan_id);
  pthread_mutex_unlock(&h->ev_mu);
  btfd_view_log_event(h, scan_id, seq, type, json);
}

static void stream_append(stream_t *s, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void stream_append(stream_t *s, const char *fmt, ...)
{
  va_list ap;
  va_start(ap, fmt);
  char *t = NULL;
  int n = vasprintf(&t, fmt, ap);
  va_end(ap);
  if (n < 0) return;
  if (s->off == s->len) {
    free(s->buf);
    s->buf = t;
    s->len = (size_t)n;
    s->off = 0;
    return;
  }
  char *b = realloc(s->buf, s->len + n);
  if (!b) {
    free(t);
    return;
  }
  memcpy(b + s->len, t, n);
  s->buf = b;
  s->len += n;
  free(t);
}

static int final_state_event(const ev_t *e)
{
  if (strcmp(e->type, "state")) return 0;
  json_t *j = json_loads(e->json, 0, NULL);
  const char *st = j ? json_string_value(json_object_get(j, "state")) : NULL;
  int s = st ? btfd_state_parse(st) : -1;
  json_decref(j);
  return s >= BTFD_COMPLETED;
}

static ssize_t stream_read(void *cls, uint64_t pos, char *buf, size_t max)
{
  stream_t *s = cls;
  btfd_http_t *h = s->h;
  if (s->off < s->len) {
    size_t n = s->len - s->off < max ? s->len - s->off : max;
    memcpy(buf, s->buf + s->off, n);
    s->off += n;
    return (ssize_t)n;
  }
  if (s->done) return MHD_CONTENT_READER_END_OF_STREAM;
  pthread_mutex_lock(&h->ev_mu);
  if (h->quitting) {
    pthread_mutex_unlock(&h->ev_mu);
    return MHD_CONTENT_READER_END_OF_STREAM;
  }
  uint64_t oldest = h->next_seq > RING ? h->next_seq - RING : 0;
  if (s->cursor < oldest) {
    stream_append(s, "event: overrun\ndata: {\"missed\":%llu}\n\n",
                  (unsigned long long)(oldest - s->cursor));
    s->cursor = oldest;
  }
  for (; s->cursor < h->next_seq && !s->done; s->cursor++) {
    const ev_t *e = &h->ring[s->cursor % RING];
    if (strcmp(e->id, s->id)) continue;
    stream_append(s, "id: %llu\nevent: %s\ndata: %s\n\n", (unsigned long long)e->seq, e->type,
                  e->json);
    if (final_state_event(e)) s->done = 1;
  }
  if (s->off == s->len && s->ka_seen != h->ka_gen) {
    stream_append(s, ": keep-alive\n\n");
    s->ka_seen = h->ka_gen;
  }
  if (s->off == s->len) {
    /* Nothing to send: leave MHD's loop until an event resumes us. */
    s->suspended = 1;
    s->next = h->waiters;
    h->waiters = s;
    MHD_suspend_connection(s->conn);
    pthread_mutex_unlock(&h->ev_mu);
    return 0;
  }
  pthread_mutex_unlock(&h->ev_mu);
  return stream_read(cls, pos, buf, max);
}

static void stream_free(void *cls)
{
  stream_t *s = cls;
  btfd_http_t *h = s->h;
  pthread_mutex_lock(&h->ev_mu);
  for (stream_t **pp = &h->waiters; *pp; pp = &(*pp)->next)
    if (*pp == s) {
      *pp = s->next;
      break;
    }
  h->n_streams--;
  pthread_mutex_unlock(&h->ev_mu);
  free(s->buf);
  free(s);
}

static enum MHD_Result route_events(btfd_http_t *h, struct MHD_Connection *c,
                                    const btfd_scan_rec_t *r)
{
  stream_t *s = calloc(1, sizeof *s);
  if (!s) return http_send_error(h, c, 503, "unavailable", "out of memory");
  s->h = h;
  s->conn = c;
  snprintf(s->id, sizeof s->id, "%s", r->id);
  json_t *snap = scan_json(h, r);
  int final = json_string_value(json_object_get(snap, "state")) &&
              btfd_state_parse(json_string_value(json_object_get(snap, "state"))) >= BTFD_COMPLETED;
  char *t = json_dumps(snap, JSON_COMPACT);
  json_decref(snap);
  pthread_mutex_lock(&h->ev_mu);
  s->cursor = h->next_seq;
  s->ka_seen = h->ka_gen;
  h->n_streams++;
  pthread_mutex_unlock(&h->ev_mu);
  stream_append(s, "retry: 2000\nevent: status\ndata: %s\n\n", t ? t : "{}");
  free(t);
  if (final) s->done = 1;
  struct MHD_Response *resp =
      MHD_create_response_from_callback(MHD_SIZE_UNKNOWN, 4096, stream_read, s, stream_free);
  if (!resp) {
    stream_free(s);
    return MHD_NO;
  }
  MHD_add_response_header(resp, "Content-Type", "text/event-stream");
  MHD_add_response_header(resp, "Cache-Control", "no-store");
  enum MHD_Result ret = MHD_queue_response(c, 200, resp);
  MHD_destroy_response(resp);
  http_count(h, 200);
  return ret;
}

static void *ticker(void *arg)
{
  btfd_http_t *h = arg;
  pthread_mutex_lock(&h->ev_mu);
  while (!h->quitting) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    ts.tv_sec += KEEPALIVE_S;
    pthread_cond_timedwait(&h->tick_cv, &h->ev_mu, &ts);
    h->ka_gen++;
    resume_waiters(h, NULL);
  }
  pthread_mutex_unlock(&h->ev_mu);
  return NULL;
}

/* ---- routes ------------------------------------------------------------------- */

enum MHD_Result http_send_file(btfd_http_t *h, struct MHD_Connection *c, const char *path,
                               const char *ctype, const char *disposition)
{
  return http_send_file_with(h, c, path, ctype, disposition, NULL);
}

enum MHD_Result http_send_file_with(btfd_http_t *h, struct MHD_Connection *c, const char *path,
                                    const char *ctype, const char *disposition,
                                    const char *const *headers)
{
  int fd = open(path, O_RDONLY | O_CLOEXEC);
  struct stat st;
  if (fd < 0 || fstat(fd, &st) || !S_ISREG(st.st_mode)) {
    if (fd >= 0) close(fd);
    return http_send_error(h, c, 404, "not_found", "file not available");
  }
  /* The files are replaced by rename (a new inode and time), never
   * rewritten in place: inode, size and mtime name a version. A client
   * that has it gets 304 and no body (a preview polled every second). */
  char etag[96];
  const unsigned long long mtime_ns = (unsigned long long)st.st_mtim.tv_sec * 1000000000ull +
                                      (unsigned long long)st.st_mtim.tv_nsec;
  snprintf(etag, sizeof etag, "\"%llx-%llx-%llx\"", (unsigned long long)st.st_ino,
           (unsigned long long)st.st_size, mtime_ns);
  const char *inm = MHD_lookup_connection_value(c, MHD_HEADER_KIND, "If-None-Match");
  const int same = inm && (!strcmp(inm, "*") || strstr(inm, etag));
  struct MHD_Response *r =
      same ? MHD_create_response_from_buffer(0, (void *)"", MHD_RESPMEM_PERSISTENT)
           : MHD_create_response_from_fd((uint64_t)st.st_size, fd);
  if (same || !r) close(fd);
  if (!r) return MHD_NO;
  MHD_add_response_header(r, "ETag", etag);
  MHD_add_response_header(r, "Cache-Control", "no-cache");
  for (int i = 0; headers && headers[i]; i += 2) MHD_add_response_header(r, headers[i], headers[i + 1]);
  if (!same) {
    MHD_add_response_header(r, "Content-Type", ctype);
    if (disposition) MHD_add_response_header(r, "Content-Disposition", disposition);
  }
  const int status = same ? 304 : 200;
  enum MHD_Result ret = MHD_queue_response(c, status, r);
  MHD_destroy_response(r);
  http_count(h, status);
  return ret;
}

static enum MHD_Result route_submit(btfd_http_t *h, struct MHD_Connection *c, req_t *rq)
{
  enum MHD_Result ret = MHD_NO;
  json_t *j = parse_body(h, c, rq, 0, &ret);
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
  json_t *j = parse_body(h, c, rq, 0, &ret);
  if (!j) return ret;
  static const char *const known[] = {"start_at", "missed", "scans", NULL};
  char um[200];
  if (unknown_field(j, known, um, sizeof um)) {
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

/* What an operator must act on: the dome may be lit after an LEDs-off the
 * controller did not confirm (queue.c keeps retrying). */
static json_t *alarms_json(const btfd_queue_snap_t *s)
{
  json_t *a = json_array();
  if (s->dome_lit) {
    char m[400];
    snprintf(m, sizeof m, "dome may be lit: %.250s (%ld tries to turn it off so far)",
             s->dome_lit_why, s->dome_off_tries);
    json_array_append_new(a, json_string(m));
  }
  return a;
}

static enum MHD_Result route_rig(btfd_http_t *h, struct MHD_Connection *c)
{
  btfd_queue_snap_t s;
  btfd_queue_snapshot(h->q, &s);
  json_t *o = json_object();
  const btf_kv_t *kv = &h->cfg->rig_kv;
  json_t *cfg = json_object();
  for (int i = 0; i < kv->n; i++)
    if (!strchr(kv->key[i], '.')) json_object_set_new(cfg, kv->key[i], json_string(kv->val[i]));
  json_object_set_new(o, "configured", cfg);
  json_object_set_new(o, "preset", json_string(h->cfg->preset));
  json_object_set_new(o, "in_use", json_boolean(s.running));
  json_object_set_new(o, "open_error", s.rig_error[0] ? json_string(s.rig_error) : json_null());
  json_object_set_new(o, "alarms", alarms_json(&s));
  if (s.have_rig) {
    const btf_rigdev_health_t *r = &s.rig;
    json_t *per = json_array();
    for (int i = 0; i < r->cam.n_per; i++)
      json_array_append_new(per, json_pack("{s:i,s:I,s:I,s:I,s:I}", "camera", i, "frames",
                                           (json_int_t)r->cam.per[i].frames, "missing_packets",
                                           (json_int_t)r->cam.per[i].missing_packets, "timeouts",
                                           (json_int_t)r->cam.per[i].timeouts, "reconnects",
                                           (json_int_t)r->cam.per[i].reconnects));
    json_t *ho = json_pack(
        "{s:s,s:s,s:s,s:s,s:b,s:{s:b,s:b,s:b,s:b,s:o,s:I},s:{s:I,s:I,s:I,s:I,s:I},"
        "s:o,s:b,s:s}",
        "light", r->light, "camera", r->camera, "stage", r->stage, "trigger", r->trigger,
        "simulated", r->simulated, "light_status", "ready", r->light_st.ready, "over_temp",
        r->light_st.over_temp, "over_current", r->light_st.over_current, "interlock_open",
        r->light_st.interlock_open, "temperature_c", http_jnum(r->light_st.temperature_c), "seq",
        (json_int_t)r->light_st.seq, "camera_counters", "frames", (json_int_t)r->cam.frames,
        "missing_packets", (json_int_t)r->cam.missing_packets, "underruns",
        (json_int_t)r->cam.underruns, "timeouts", (json_int_t)r->cam.timeouts, "reconnects",
        (json_int_t)r->cam.reconnects, "stage_deg", http_jnum(r->stage_deg), "interlock_open",
        r->interlock_open, "last_error", r->last_error);
    /* camera by camera: which one drops packets */
    if (ho) json_object_set_new(ho, "cameras", per);
    else json_decref(per);
    json_object_set_new(o, "health", ho);
    json_object_set_new(o, "health_live", json_boolean(s.running));
  } else {
    json_object_set_new(o, "health", json_null());
  }
  return http_send_json(h, c, 200, o);
}

/* Prometheus text format: every metric gets its HELP and TYPE lines */
static void mhead(FILE *f, const char *name, const char *type, const char *help)
{
  fprintf(f, "# HELP %s %s\n# TYPE %s %s\n", name, help, name, type);
}

/* a metric of one sample: its head, then "NAME[LABELS] VALUE" (fmt, one value) */
static void metric(FILE *f, const char *name, const char *type, const char *help,
                   const char *labels, const char *fmt, ...) __attribute__((format(printf, 6, 7)));
static void metric(FILE *f, const char *name, const char *type, const char *help,
                   const char *labels, const char *fmt, ...)
{
  mhead(f, name, type, help);
  fprintf(f, "%s%s ", name, labels ? labels : "");
  va_list ap;
  va_start(ap, fmt);
  vfprintf(f, fmt, ap);
  va_end(ap);
  fputc('\n', f);
}

static enum MHD_Result route_metrics(btfd_http_t *h, struct MHD_Connection *c)
{
  btfd_queue_snap_t s;
  btfd_queue_snapshot(h->q, &s);
  long counts[7], frames = 0;
  btf_error_t err = {0};
  int rc = btfd_store_counts(h->store, counts, &frames, &err);
  if (rc) return http_send_btf_error(h, c, rc, &err); /* a scrape must see the store fail */
  char *buf = NULL;
  size_t len = 0;
  FILE *f = open_memstream(&buf, &len);
  if (!f) return http_send_error(h, c, 503, "unavailable", "out of memory");
  mhead(f, "btfd_build_info", "gauge", "Always 1; the labels name this btfd.");
  fprintf(f, "btfd_build_info{version=\"%s\"} 1\n", BTF_VERSION);
  metric(f, "btfd_uptime_seconds", "gauge", "Seconds since btfd started.", NULL, "%.3f",
         btf_now_s() - h->t0);
  metric(f, "btfd_dome_may_be_lit", "gauge",
         "1 while an LEDs-off is unconfirmed (btfd retries it).", NULL, "%d", s.dome_lit);
  metric(f, "btfd_dome_off_tries_total", "counter",
         "LEDs-off retries sent while the dome may be lit.", NULL, "%ld", s.dome_off_tries);
  mhead(f, "btfd_scans", "gauge", "Scans in the store by state.");
  for (int i = 0; i < 7; i++)
    fprintf(f, "btfd_scans{state=\"%s\"} %ld\n", btfd_state_name(i), counts[i]);
  metric(f, "btfd_frames_stored", "gauge", "Merged camera frames recorded in the store.", NULL,
         "%ld", frames);
  metric(f, "btfd_steps_recorded_total", "counter", "Steps recorded since start.", NULL, "%ld",
         s.frames_recorded);
  metric(f, "btfd_scans_started_total", "counter", "Scans the dispatcher started since start.",
         NULL, "%ld", s.scans_run);
  metric(f, "btfd_scans_failed_total", "counter", "Scans that failed since start.", NULL, "%ld",
         s.scans_failed);
  mhead(f, "btfd_http_requests_total", "counter", "Answered requests by status class.");
  fprintf(f, "btfd_http_requests_total{class=\"2xx\"} %ld\n"
             "btfd_http_requests_total{class=\"3xx\"} %ld\n"
             "btfd_http_requests_total{class=\"4xx\"} %ld\n"
             "btfd_http_requests_total{class=\"5xx\"} %ld\n",
          atomic_load(&h->req_2xx), atomic_load(&h->req_3xx), atomic_load(&h->req_4xx),
          atomic_load(&h->req_5xx));
  mhead(f, "btfd_http_connections_shut_total", "counter",
        "Connections the guard shut before their headers came: past header_timeout_s, or "
        "the oldest waiting under pressure.");
  fprintf(f, "btfd_http_connections_shut_total{reason=\"header_timeout\"} %ld\n"
             "btfd_http_connections_shut_total{reason=\"pressure\"} %ld\n",
          atomic_load(&h->shut_deadline), atomic_load(&h->shut_pressure));
  pthread_mutex_lock(&h->ev_mu);
  int ns = h->n_streams;
  pthread_mutex_unlock(&h->ev_mu);
  metric(f, "btfd_event_streams", "gauge", "Open event streams (GET .../events).", NULL, "%d", ns);
  metric(f, "btfd_scan_running", "gauge", "1 while a scan holds the rig.", NULL, "%d", s.running);
  if (s.running) {
    /* the running scan's figures; its id is the label, so a series never
     * carries two scans' numbers */
    const btfd_scan_status_t *t = &s.st;
    char l[80];
    snprintf(l, sizeof l, "{scan=\"%.40s\"}", s.id);
    metric(f, "btfd_scan_steps_done", "gauge", "Steps recorded of the running scan.", l, "%d",
           t->steps_done);
    metric(f, "btfd_scan_steps_total", "gauge", "Steps of the running scan's schedule.", l, "%d",
           t->steps_total);
    metric(f, "btfd_scan_rig_elapsed_seconds", "gauge", "Rig time the running scan has taken.", l,
           "%.3f", t->rig_elapsed_s);
    metric(f, "btfd_scan_rig_remaining_seconds", "gauge",
           "Rig time the running scan's schedule predicts is left.", l, "%.3f", t->rig_remaining_s);
    metric(f, "btfd_scan_solver_queue_depth", "gauge", "Frames waiting for the solver.", l, "%d",
           t->queue_depth);
    metric(f, "btfd_scan_solver_queue_high", "gauge", "The solver queue's high-water mark.", l,
           "%d", t->queue_high);
    metric(f, "btfd_scan_solver_queue_overflows", "gauge",
           "Frames the running scan found the solver queue full for.", l, "%ld",
           t->queue_overflows);
    metric(f, "btfd_scan_device_retries", "gauge",
           "Device operations the running scan retried after a timeout.", l, "%ld", t->retries);
    if (isfinite(t->running_err)) {
      metric(f, "btfd_scan_running_error", "gauge",
             "The running scan's last predicted-frame residual.", l, "%.6g", t->running_err);
    }
  }
  if (s.have_rig) {
    const btf_rigdev_health_t *r = &s.rig;
    metric(f, "btfd_rig_camera_frames_total", "counter", "Frames the cameras delivered.", NULL,
           "%ld", r->cam.frames);
    metric(f, "btfd_rig_camera_missing_packets_total", "counter",
           "GigE packets the cameras' streams missed.", NULL, "%ld", r->cam.missing_packets);
    metric(f, "btfd_rig_camera_underruns_total", "counter", "Camera buffer underruns.", NULL, "%ld",
           r->cam.underruns);
    metric(f, "btfd_rig_camera_timeouts_total", "counter", "Camera frames that timed out.", NULL,
           "%ld", r->cam.timeouts);
    metric(f, "btfd_rig_camera_reconnects_total", "counter", "Camera reconnections.", NULL, "%ld",
           r->cam.reconnects);
    /* camera by camera, where the backend counts them (the totals above sum them) */
    static const struct { const char *name, *help; size_t off; } percam[] = {
        {"btfd_rig_camera_frames_by_camera_total", "Frames each camera delivered.",
         offsetof(btf_cam_counts_t, frames)},
        {"btfd_rig_camera_missing_packets_by_camera_total", "GigE packets each camera's stream missed.",
         offsetof(btf_cam_counts_t, missing_packets)},
        {"btfd_rig_camera_timeouts_by_camera_total", "Frames of each camera that timed out.",
         offsetof(btf_cam_counts_t, timeouts)},
        {"btfd_rig_camera_reconnects_by_camera_total", "Reconnections of each camera.",
         offsetof(btf_cam_counts_t, reconnects)}};
    for (size_t m = 0; r->cam.n_per > 0 && m < sizeof percam / sizeof percam[0]; m++) {
      mhead(f, percam[m].name, "counter", percam[m].help);
      for (int i = 0; i < r->cam.n_per; i++)
        fprintf(f, "%s{camera=\"%d\"} %ld\n", percam[m].name, i,
                *(const long *)((const char *)&r->cam.per[i] + percam[m].off));
    }
    metric(f, "btfd_rig_interlock_open", "gauge", "1 while the dome's interlock is open.", NULL,
           "%d", r->interlock_open);
    metric(f, "btfd_rig_simulated", "gauge", "1 when the rig is the simulator.", NULL, "%d",
           r->simulated);
    if (r->have_bus) {
      /* the Modbus bus of the dome and the turntable (docs/hardware.md) */
      const btf_modbus_counters_t *b = &r->bus;
      metric(f, "btfd_rig_bus_requests_total", "counter", "Modbus transactions started.", NULL,
             "%ld", b->requests);
      metric(f, "btfd_rig_bus_timeouts_total", "counter",
             "Modbus transactions with no answer within modbus.timeout_ms.", NULL, "%ld",
             b->timeouts);
      metric(f, "btfd_rig_bus_reconnects_total", "counter", "Modbus links reopened after a drop.",
             NULL, "%ld", b->reconnects);
      metric(f, "btfd_rig_bus_exceptions_total", "counter", "Modbus exception replies.", NULL,
             "%ld", b->exceptions);
      metric(f, "btfd_rig_bus_bad_replies_total", "counter",
             "Modbus replies with a CRC, framing or content error.", NULL, "%ld", b->bad_replies);
      metric(f, "btfd_rig_bus_busy_total", "counter",
             "Modbus busy (6) or acknowledge (5) replies, sent again.", NULL, "%ld", b->busy);
    }
    if (isfinite(r->light_st.temperature_c)) {
      metric(f, "btfd_rig_light_temperature_celsius", "gauge", "The LED dome's temperature.", NULL,
             "%.1f", r->light_st.temperature_c);
    }
  }
  fclose(f);
  return http_send_text(h, c, 200, "text/plain; version=0.0.4", buf, len);
}

static int cmd_of(const char *s)
{
  if (!strcmp(s, "pause")) return BTFD_CMD_PAUSE;
  if (!strcmp(s, "resume")) return BTFD_CMD_RESUME;
  if (!strcmp(s, "stop")) return BTFD_CMD_STOP;
  if (!strcmp(s, "abort")) return BTFD_CMD_ABORT;
  return -1;
}

enum MHD_Result http_method_not_allowed(btfd_http_t *h, struct MHD_Connection *c,
                                          const char *m, const char *url)
{
  return http_send_error(h, c, 405, "method_not_allowed", "%s is not allowed on %.200s", m, url);
}

static json_t *class_json(btfd_http_t *h, const btfd_class_t *cl, btf_error_t *err, int *rc)
{
  btfd_class_info_t ci;
  *rc = btfd_defaults_class_info(h->cfg, btfd_queue_rig(h->q), cl, &ci, err);
  if (*rc) return NULL;
  char fp[20];
  snprintf(fp, sizeof fp, "%016llx", (unsigned long long)ci.basis_fp);
  json_t *o = json_pack("{s:s,s:s,s:s,s:b,s:i,s:i,s:i,s:b,s:b,s:o}", "name", cl->name, "kind",
                        cl->dir[0] ? "lab" : "built-in", "state", ci.state, "default",
                        !strcmp(cl->name, h->cfg->cls), "train_count", ci.train_count, "rank",
                        ci.rank, "dims", ci.dims, "basis", ci.have_basis, "log_basis",
                        ci.have_log_basis, "basis_fingerprint",
                        ci.have_basis ? json_string(fp) : json_null());
  if (o && cl->dir[0]) json_object_set_new(o, "dir", json_string(cl->dir));
  return o;
}

/* GET /api/v1/classes: the material classes a default scan may name, and
 * the state of each one's defaults (defaults.h). POST registers a lab's
 * class, {"name": N, "dir": "/abs/database"}: 201 with its entry. */
static enum MHD_Result route_classes(btfd_http_t *h, struct MHD_Connection *c, int post,
                                     req_t *rq)
{
  btfd_classes_t *reg = btfd_queue_classes(h->q);
  btf_error_t err = {0};
  int rc = 0;
  if (post) {
    enum MHD_Result ret;
    json_t *j = parse_body(h, c, rq, 0, &ret);
    if (!j) return ret;
    static const char *const known[] = {"name", "dir", NULL};
    char um[200];
    if (unknown_field(j, known, um, sizeof um)) {
      json_decref(j);
      return http_send_error(h, c, 400, "invalid_argument", "%s", um);
    }
    const char *name = json_string_value(json_object_get(j, "name"));
    const char *dir = json_string_value(json_object_get(j, "dir"));
    if (!name || !dir) {
      json_decref(j);
      return http_send_error(h, c, 400, "invalid_argument", "'name' and 'dir' are required strings");
    }
    rc = btfd_classes_add(reg, name, dir, btfd_queue_rig(h->q), &err);
    btfd_class_t cl;
    if (!rc && !btfd_classes_get(reg, name, &cl))
      rc = btf_error_set(&err, BTF_ESTATE, "class %s vanished", name);
    json_decref(j);
    if (rc) return http_send_btf_error(h, c, rc, &err);
    json_t *o = class_json(h, &cl, &err, &rc);
    return rc ? http_send_btf_error(h, c, rc, &err) : http_send_json(h, c, 201, o);
  }
  json_t *a = json_array();
  btfd_class_t cl;
  for (int i = 0; btfd_classes_at(reg, i, &cl); i++) {
    json_t *o = class_json(h, &cl, &err, &rc);
    /* a lab's directory gone or unreadable spoils its class, not the list */
    if (rc)
      o = json_pack("{s:s,s:s,s:s,s:s,s:s}", "name", cl.name, "kind",
                    cl.dir[0] ? "lab" : "built-in", "state", "unavailable", "error", err.msg,
                    "dir", cl.dir);
    json_array_append_new(a, o);
  }
  /* "auto": no class is the default, the frames choose */
  return http_send_json(h, c, 200, json_pack("{s:o,s:s}", "classes", a, "default", h->cfg->cls));
}

static enum MHD_Result route(btfd_http_t *h, struct MHD_Connection *c, const char *url,
                             const char *m, req_t *rq)
{
  int get = !strcmp(m, "GET") || !strcmp(m, "HEAD"), post = !strcmp(m, "POST");
  btf_error_t err = {0};
  enum MHD_Result ret;
  if (btfd_console_route(h, c, url, m, &ret)) return ret;
  if (!strcmp(url, "/health")) {
    if (!get) return http_method_not_allowed(h, c, m, url);
    int st = btfd_store_ping(h->store);
    btfd_queue_snap_t qs;
    btfd_queue_snapshot(h->q, &qs);
    /* a full disk loses frames: say so before a scan finds out */
    struct statvfs fs;
    double free_mb = NAN;
    if (statvfs(h->cfg->state_dir, &fs) == 0)
      free_mb = (double)fs.f_bavail * (double)fs.f_frsize / (1024.0 * 1024.0);
    const int low = (isfinite(free_mb) && free_mb < h->cfg->min_free_mb) || qs.unrecorded;
    char deg[200];
    if (qs.unrecorded)
      snprintf(deg, sizeof deg, "degraded: %d scan end(s) not recorded, the store cannot be "
               "written (%.1f MiB free)", qs.unrecorded, free_mb);
    else
      snprintf(deg, sizeof deg, "degraded: the state directory has %.1f MiB free (min_free_mb "
               "%g)", free_mb, h->cfg->min_free_mb);
    json_t *o = json_pack("{s:s,s:s,s:f}", "status",
                          st ? "store unavailable" : low ? deg : qs.dome_lit ? "alarm" : "ok",
                          "version", BTF_VERSION, "uptime_s", btf_now_s() - h->t0);
    json_object_set_new(o, "free_mb", http_jnum(free_mb));
    json_object_set_new(o, "alarms", alarms_json(&qs));
    return http_send_json(h, c, st || low ? 503 : 200, o);
  }
  if (!token_ok(h->cfg, MHD_lookup_connection_value(c, MHD_HEADER_KIND, "Authorization")))
    return http_send_error(h, c, 401, "unauthorized", "missing or wrong bearer token");
  if (!strcmp(url, "/metrics")) {
    if (!get) return http_method_not_allowed(h, c, m, url);
    return route_metrics(h, c);
  }
  const char *api = "/api/v1/";
  if (strncmp(url, api, strlen(api)))
    return http_send_error(h, c, 404, "not_found", "no route %.200s", url);
  const char *p = url + strlen(api);
  if (!strcmp(p, "rig")) return get ? route_rig(h, c) : http_method_not_allowed(h, c, m, url);
  if (!strcmp(p, "classes"))
    return get || post ? route_classes(h, c, post, rq) : http_method_not_allowed(h, c, m, url);
  if (!strcmp(p, "scans")) {
    if (post) return route_submit(h, c, rq);
    if (!get) return http_method_not_allowed(h, c, m, url);
    const char *sq = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "state");
    const char *lq = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "limit");
    const char *bq = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "before");
    int state = -1, limit = 100;
    if (sq && (state = btfd_state_parse(sq)) < 0)
      return http_send_error(h, c, 400, "invalid_argument", "state '%.40s' is not a scan state", sq);
    if (lq && btf_parse_int(lq, 1, 1000, &limit))
      return http_send_error(h, c, 400, "invalid_argument", "limit must be 1..1000");
    /* the cursor: the last id of the page before; one the store has */
    btfd_scan_rec_t br;
    if (bq && !http_valid_id(bq, 's'))
      return http_send_error(h, c, 400, "invalid_argument", "before '%.30s' is not a scan id", bq);
    int rc = bq ? btfd_store_get_scan(h->store, bq, &br, &err) : 0;
    if (rc) return http_send_btf_error(h, c, rc, &err);
    btfd_scan_rec_t *rs;
    int n;
    rc = btfd_store_list_scans(h->store, state, bq, limit, &rs, &n, &err);
    if (rc) return http_send_btf_error(h, c, rc, &err);
    json_t *a = json_array();
    for (int i = 0; i < n; i++) json_array_append_new(a, scan_json(h, &rs[i]));
    /* a full page may have more behind it: where to read on */
    char next[160] = "";
    if (n == limit && n > 0)
      snprintf(next, sizeof next, "/api/v1/scans?before=%s&limit=%d%s%s", rs[n - 1].id, limit,
               sq ? "&state=" : "", sq ? btfd_state_name(state) : "");
    free(rs);
    return http_send_json(h, c, 200, json_pack("{s:o,s:o}", "scans", a, "next",
                                          next[0] ? json_string(next) : json_null()));
  }
  if (!strncmp(p, "scans/", 6)) {
    char id[24];
    const char *rest = p + 6, *slash = strchr(rest, '/');
    size_t n = slash ? (size_t)(slash - rest) : strlen(rest);
    if (n >= sizeof id) return http_send_error(h, c, 404, "not_found", "no scan with that id");
    memcpy(id, rest, n);
    id[n] = 0;
    if (!http_valid_id(id, 's'))
      return http_send_error(h, c, 404, "not_found", "'%.30s' is not a scan id", id);
    btfd_scan_rec_t r;
    int rc = btfd_store_get_scan(h->store, id, &r, &err);
    if (rc) return http_send_btf_error(h, c, rc, &err);
    const char *sub = slash ? slash + 1 : "";
    if (!*sub) {
      if (!get) return http_method_not_allowed(h, c, m, url);
      return http_send_json(h, c, 200, scan_json(h, &r));
    }
    int cmd = cmd_of(sub);
    if (cmd >= 0) {
      if (!post) return http_method_not_allowed(h, c, m, url);
      enum MHD_Result ret = MHD_NO;
      json_t *j = parse_body(h, c, rq, 1, &ret);
      if (!j) return ret;
      int immediate = 0;
      static const char *const pause_known[] = {"immediate", NULL};
      char um[200];
      if (unknown_field(j, cmd == BTFD_CMD_PAUSE ? pause_known : NULL, um, sizeof um)) {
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
    if (btfd_view_route(h, c, id, sub, m, &ret)) return ret;
    if (!get) return http_method_not_allowed(h, c, m, url);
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
    if (!strcmp(sub, "events")) return route_events(h, c, &r);
    return http_send_error(h, c, 404, "not_found", "no route %.200s", url);
  }
  if (!strcmp(p, "queue")) {
    if (!get) return http_method_not_allowed(h, c, m, url);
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
  if (!strcmp(p, "queue/move") || !strcmp(p, "queue/clear")) {
    if (!post) return http_method_not_allowed(h, c, m, url);
    int clear = !strcmp(p, "queue/clear");
    enum MHD_Result ret = MHD_NO;
    json_t *j = parse_body(h, c, rq, clear, &ret);
    if (!j) return ret;
    static const char *const move_known[] = {"id", "position", NULL};
    char um[200];
    if (unknown_field(j, clear ? NULL : move_known, um, sizeof um)) {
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
  if (!strcmp(p, "batches")) {
    if (post) return route_batch(h, c, rq);
    if (!get) return http_method_not_allowed(h, c, m, url);
    btfd_batch_rec_t *bs;
    int n;
    int rc = btfd_store_list_batches(h->store, &bs, &n, &err);
    if (rc) return http_send_btf_error(h, c, rc, &err);
    json_t *a = json_array();
    for (int i = 0; i < n; i++) json_array_append_new(a, batch_json(&bs[i], NULL));
    free(bs);
    return http_send_json(h, c, 200, json_pack("{s:o}", "batches", a));
  }
  if (!strncmp(p, "batches/", 8)) {
    if (!get) return http_method_not_allowed(h, c, m, url);
    const char *id = p + 8;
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
  return http_send_error(h, c, 404, "not_found", "no route %.200s", url);
}

static enum MHD_Result handler(void *cls, struct MHD_Connection *c, const char *url,
                               const char *method, const char *version,
                               const char *upload_data, size_t *upload_data_size, void **con_cls)
{
  btfd_http_t *h = cls;
  req_t *rq = *con_cls;
  if (!rq) {
    conn_mark(h, c, 0); /* the headers are in: the guard leaves it be */
    rq = calloc(1, sizeof *rq);
    if (!rq) return MHD_NO;
    *con_cls = rq;
    const char *cl = MHD_lookup_connection_value(c, MHD_HEADER_KIND, "Content-Length");
    if (cl) {
      char *e;
      unsigned long long v = strtoull(cl, &e, 10);
      if (*e || v > h->cfg->max_body_bytes) {
        rq->answered_early = 1;
        return http_send_error(h, c, 413, "payload_too_large", "body over the limit of %zu bytes",
                          h->cfg->max_body_bytes);
      }
    }
    return MHD_YES;
  }
  if (*upload_data_size) {
    size_t n = *upload_data_size;
    *upload_data_size = 0;
    if (rq->answered_early || rq->too_large) return MHD_YES;
    if (rq->len + n > h->cfg->max_body_bytes) {
      rq->too_large = 1;
      free(rq->body);
      rq->body = NULL;
      rq->len = rq->cap = 0;
      return MHD_YES;
    }
    if (rq->len + n + 1 > rq->cap) {
      size_t cap = rq->cap ? rq->cap : 1024;
      while (cap < rq->len + n + 1) cap *= 2;
      char *b = realloc(rq->body, cap);
      if (!b) return MHD_NO;
      rq->body = b;
      rq->cap = cap;
    }
    memcpy(rq->body + rq->len, upload_data, n);
    rq->len += n;
    rq->body[rq->len] = 0;
    return MHD_YES;
  }
  if (rq->answered_early) return MHD_YES;
  if (rq->too_large)
    return http_send_error(h, c, 413, "payload_too_large", "body over the limit of %zu bytes",
                      h->cfg->max_body_bytes);
  return route(h, c, url, method, rq);
}

/* ---- the connection guard (top) ------------------------------------------- */

static conn_rec_t *conn_of(struct MHD_Connection *c)
{
  const union MHD_ConnectionInfo *ci =
      MHD_get_connection_info(c, MHD_CONNECTION_INFO_SOCKET_CONTEXT);
  return ci ? ci->socket_context : NULL;
}

/* The request's headers are in (waiting 0) or it has ended (1: waiting for
 * the next one's). */
static void conn_mark(btfd_http_t *h, struct MHD_Connection *c, int waiting)
{
  conn_rec_t *r = conn_of(c);
  if (!r) return;
  pthread_mutex_lock(&h->guard_mu);
  r->waiting = waiting;
  r->since = btf_now_s();
  pthread_mutex_unlock(&h->guard_mu);
}

static void notify_conn(void *cls, struct MHD_Connection *c, void **socket_context,
                        enum MHD_ConnectionNotificationCode toe)
{
  btfd_http_t *h = cls;
  if (toe == MHD_CONNECTION_NOTIFY_STARTED) {
    conn_rec_t *r = calloc(1, sizeof *r);
    const union MHD_ConnectionInfo *ci =
        MHD_get_connection_info(c, MHD_CONNECTION_INFO_CONNECTION_FD);
    *socket_context = r;
    if (!r || !ci) return; /* untracked: MHD's own timeout still bounds it */
    r->fd = ci->connect_fd;
    r->waiting = 1;
    r->since = btf_now_s();
    pthread_mutex_lock(&h->guard_mu);
    r->next = h->conns;
    if (h->conns) h->conns->prev = r;
    h->conns = r;
    pthread_mutex_unlock(&h->guard_mu);
    return;
  }
  conn_rec_t *r = *socket_context;
  if (!r) return;
  pthread_mutex_lock(&h->guard_mu);
  if (r->prev) r->prev->next = r->next;
  else if (h->conns == r) h->conns = r->next;
  if (r->next) r->next->prev = r->prev;
  pthread_mutex_unlock(&h->guard_mu);
  free(r);
  *socket_context = NULL;
}

static void *guard_main(void *arg)
{
  btfd_http_t *h = arg;
  const double limit = h->cfg->header_timeout_s;
  const int mark = h->cfg->max_connections - h->cfg->max_connections / 8;
  int pressed = 0;
  pthread_mutex_lock(&h->guard_mu);
  while (!h->guard_quit) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    /* under pressure every 20 ms: at its limit MHD stops accepting, and a
     * client queues in the kernel's accept queue behind every connection
     * an attacker made before it; each pass frees the slots that drain
     * that queue (measured: /health in 3.5 s at 200 ms, under 1 s here) */
    ts.tv_nsec += (pressed ? 20 : 200) * 1000000L;
    if (ts.tv_nsec >= 1000000000L) ts.tv_sec++, ts.tv_nsec -= 1000000000L;
    pthread_cond_timedwait(&h->guard_cv, &h->guard_mu, &ts);
    if (h->guard_quit) break;
    const double now = btf_now_s();
    int open = 0;
    for (conn_rec_t *r = h->conns; r; r = r->next) open += !r->shut;
    for (conn_rec_t *r = h->conns; r; r = r->next)
      if (r->waiting && !r->shut && limit > 0 && now - r->since > limit) {
        shutdown(r->fd, SHUT_RDWR);
        r->shut = 1, open--;
        h->shut_deadline++;
      }
    /* under pressure: the longest-waiting first */
    while (open > mark) {
      conn_rec_t *old = NULL;
      for (conn_rec_t *r = h->conns; r; r = r->next)
        if (r->waiting && !r->shut && (!old || r->since <= old->since)) old = r;
      if (!old) break;
      shutdown(old->fd, SHUT_RDWR);
      old->shut = 1, open--;
      h->shut_pressure++;
    }
    pressed = open >= mark;
  }
  pthread_mutex_unlock(&h->guard_mu);
  return NULL;
}

static void completed(void *cls, struct MHD_Connection *c, void **con_cls,
                      enum MHD_RequestTerminationCode toe)
{
  conn_mark(cls, c, 1);
  req_t *rq = *con_cls;
  if (rq) {
    free(rq->body);
    free(rq);
    *con_cls = NULL;
  }
}

static void mhd_log(void *cls, const char *fmt, va_list ap)
{
  char b[512];
  vsnprintf(b, sizeof b, fmt, ap);
  size_t n = strlen(b);
  while (n && b[n - 1] == '\n') b[--n] = 0;
  BTF_DBG("http", "microhttpd: %s", b);
}

int btfd_http_new(const btfd_config_t *cfg, btfd_store_t *store, btfd_http_t **out,
                  btf_error_t *err)
{
  btfd_http_t *h = calloc(1, sizeof *h);
  if (!h) return btf_error_set(err, BTF_ENOMEM, "out of memory");
  h->cfg = cfg;
  h->store = store;
  h->t0 = btf_now_s();
  if (btfd_view_new(&h->view)) {
    free(h);
    return btf_error_set(err, BTF_ENOMEM, "out of memory");
  }
  pthread_mutex_init(&h->ev_mu, NULL);
  pthread_cond_init(&h->tick_cv, NULL);
  pthread_mutex_init(&h->guard_mu, NULL);
  pthread_cond_init(&h->guard_cv, NULL);
  *out = h;
  return 0;
}

int btfd_http_start(btfd_http_t *h, btfd_queue_t *q, int *port_out, btf_error_t *err)
{
  h->q = q;
  struct sockaddr_storage ss;
  memset(&ss, 0, sizeof ss);
  unsigned flags = MHD_USE_EPOLL_INTERNAL_THREAD | MHD_ALLOW_SUSPEND_RESUME | MHD_USE_ERROR_LOG;
  struct sockaddr_in *a4 = (struct sockaddr_in *)&ss;
  struct sockaddr_in6 *a6 = (struct sockaddr_in6 *)&ss;
  if (inet_pton(AF_INET, h->cfg->listen_host, &a4->sin_addr) == 1) {
    a4->sin_family = AF_INET;
    a4->sin_port = htons(h->cfg->listen_port);
  } else if (inet_pton(AF_INET6, h->cfg->listen_host, &a6->sin6_addr) == 1) {
    a6->sin6_family = AF_INET6;
    a6->sin6_port = htons(h->cfg->listen_port);
    flags |= MHD_USE_IPv6;
  } else {
    return btf_error_set(err, BTF_EINVAL, "listen: bad address %s", h->cfg->listen_host);
  }
  h->d = MHD_start_daemon(flags, 0, NULL, NULL, handler, h, MHD_OPTION_SOCK_ADDR, &ss,
                          MHD_OPTION_THREAD_POOL_SIZE, (unsigned)h->cfg->http_threads,
                          MHD_OPTION_CONNECTION_LIMIT, (unsigned)h->cfg->max_connections,
                          MHD_OPTION_PER_IP_CONNECTION_LIMIT,
                          (unsigned)h->cfg->max_connections_per_ip,
                          MHD_OPTION_CONNECTION_TIMEOUT, 60u, MHD_OPTION_NOTIFY_COMPLETED,
                          completed, h, MHD_OPTION_NOTIFY_CONNECTION, notify_conn, h,
                          MHD_OPTION_EXTERNAL_LOGGER, mhd_log, h, MHD_OPTION_END);
  if (!h->d)
    return btf_error_set(err, BTF_EIO, "cannot listen on %s:%d: %s", h->cfg->listen_host,
                         h->cfg->listen_port, strerror(errno ? errno : EADDRINUSE));
  const union MHD_DaemonInfo *di = MHD_get_daemon_info(h->d, MHD_DAEMON_INFO_BIND_PORT);
  if (port_out) *port_out = di ? di->port : h->cfg->listen_port;
  /* without the ticker event streams stall, and without the guard a
   * slowloris locks everyone out: neither is a daemon to run */
  if (pthread_create(&h->ticker, NULL, ticker, h) == 0) h->ticker_on = 1;
  if (h->ticker_on && pthread_create(&h->guard, NULL, guard_main, h) == 0) h->guard_on = 1;
  if (!h->guard_on) {
    btfd_http_stop(h);
    return btf_error_set(err, BTF_ENOMEM, "cannot start the HTTP threads (ticker, guard)");
  }
  return 0;
}

void btfd_http_stop(btfd_http_t *h)
{
  if (!h) return;
  pthread_mutex_lock(&h->ev_mu);
  h->quitting = 1;
  resume_waiters(h, NULL);
  pthread_cond_signal(&h->tick_cv);
  pthread_mutex_unlock(&h->ev_mu);
  if (h->ticker_on) pthread_join(h->ticker, NULL);
  h->ticker_on = 0;
  if (h->guard_on) {
    pthread_mutex_lock(&h->guard_mu);
    h->guard_quit = 1;
    pthread_cond_signal(&h->guard_cv);
    pthread_mutex_unlock(&h->guard_mu);
    pthread_join(h->guard, NULL);
    h->guard_on = 0;
  }
  if (h->d) {
    /* Give resumed streams a moment to end before the sockets close. */
    struct timespec ts = {0, 50 * 1000000L};
    nanosleep(&ts, NULL);
    MHD_stop_daemon(h->d);
    h->d = NULL;
  }
}

void btfd_http_free(btfd_http_t *h)
{
  if (!h) return;
  for (int i = 0; i < RING; i++) free(h->ring[i].json);
  btfd_view_free(h->view);
  pthread_mutex_destroy(&h->ev_mu);
  pthread_cond_destroy(&h->tick_cv);
  free(h);
}
