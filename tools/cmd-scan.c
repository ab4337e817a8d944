/* cmd-scan.c — `btf scan ...`: the operator's client for btfd's REST API
 * (DESIGN §5), over libcurl.
 *
 *   btf scan submit NAME [--n-s N] [--early-stop] [--target-error E] [--target-log-rmse L]
 *                        [--stop-gain G] [--budget S] [--final-fit log|relative] [--class C]
 *                        [--wait]
 *   btf scan submit --batch FILE.json      (a batch: {"start_at", "missed", "scans"})
 *   btf scan list | status ID | wait ID | pause ID [--immediate] | resume ID
 *   btf scan stop ID | abort ID | result ID --out FILE.exr
 *
 * The daemon is found at --url, else $BTFD_URL, else the default listen
 * address; the bearer token comes from --token or $BTFD_TOKEN (never from
 * the command line in scripts: it shows in ps). Exit status: 0 on success,
 * 1 on an error reply or transport failure (the daemon's error message is
 * printed), 2 on bad usage; `wait` exits 0 only if the scan completed (or
 * stopped cleanly with a result), 3 if it ended failed or aborted.
 *
 * `wait` polls GET /scans/{id} twice a second and draws one line on a
 * terminal: steps done, rig time elapsed and remaining (the daemon's figure
 * from the schedule's timing, so the ETA is in rig time, which is what an
 * operator plans by), and the running error estimate.
 */
#include "tools/btf-tool.h"

#include <curl/curl.h>
#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define SCAN_DEFAULT_URL "http://127.0.0.1:8470"

typedef struct {
  char *buf;
  size_t len;
} membuf_t;

typedef struct {
  const char *url;
  const char *token;
} client_t;

static size_t on_body(char *p, size_t sz, size_t n, void *user)
{
  membuf_t *m = user;
  size_t k = sz * n;
  char *nb = realloc(m->buf, m->len + k + 1);
  if (!nb)
    return 0;
  memcpy(nb + m->len, p, k);
  m->buf = nb;
  m->len += k;
  m->buf[m->len] = 0;
  return k;
}

/* One request. body NULL: GET (or POST with an empty body when post is
 * set). On return *status is the HTTP status (0 if the transport failed),
 * out holds the reply. out_file: stream the reply there instead. */
static int request(const client_t *c, const char *method, const char *path, const char *body,
                   long *status, membuf_t *out, FILE *out_file)
{
  CURL *h = curl_easy_init();
  if (!h)
    return -1;
  char url[2048];
  snprintf(url, sizeof url, "%s/api/v1%s", c->url, path);
  struct curl_slist *hdr = NULL;
  char auth[600];
  if (c->token && *c->token) {
    snprintf(auth, sizeof auth, "Authorization: Bearer %s", c->token);
    hdr = curl_slist_append(hdr, auth);
  }
  if (body)
    hdr = curl_slist_append(hdr, "Content-Type: application/json");
  curl_easy_setopt(h, CURLOPT_URL, url);
  curl_easy_setopt(h, CURLOPT_HTTPHEADER, hdr);
  curl_easy_setopt(h, CURLOPT_CUSTOMREQUEST, method);
  curl_easy_setopt(h, CURLOPT_CONNECTTIMEOUT, 5L);
  curl_easy_setopt(h, CURLOPT_TIMEOUT, out_file ? 600L : 30L);
  curl_easy_setopt(h, CURLOPT_NOSIGNAL, 1L);
  if (body) {
    curl_easy_setopt(h, CURLOPT_POSTFIELDS, body);
  } else if (!strcmp(method, "POST")) {
    curl_easy_setopt(h, CURLOPT_POSTFIELDS, "");
  }
  if (out_file) {
    curl_easy_setopt(h, CURLOPT_WRITEDATA, out_file);
  } else {
    curl_easy_setopt(h, CURLOPT_WRITEFUNCTION, on_body);
    curl_easy_setopt(h, CURLOPT_WRITEDATA, out);
  }
  CURLcode rc = curl_easy_perform(h);
  *status = 0;
  if (rc == CURLE_OK)
    curl_easy_getinfo(h, CURLINFO_RESPONSE_CODE, status);
  else
    fprintf(stderr, "btf scan: %s: %s\n", url, curl_easy_strerror(rc));
  curl_slist_free_all(hdr);
  curl_easy_cleanup(h);
  return rc == CURLE_OK ? 0 : -1;
}

/* Prints the daemon's {"error":{"code","message"}} (or the raw reply). */
static void print_error(long status, const membuf_t *m)
{
  json_t *j = m->buf ? json_loads(m->buf, 0, NULL) : NULL;
  json_t *e = j ? json_object_get(j, "error") : NULL;
  const char *code = e ? json_string_value(json_object_get(e, "code")) : NULL;
  const char *msg = e ? json_string_value(json_object_get(e, "message")) : NULL;
  if (msg)
    fprintf(stderr, "btf scan: HTTP %ld: %s: %s\n", status, code ? code : "error", msg);
  else
    fprintf(stderr, "btf scan: HTTP %ld: %s\n", status, m->buf ? m->buf : "(empty reply)");
  json_decref(j);
}

/* Request expecting a 2xx JSON reply; prints it (pretty) when print is set.
 * Returns the parsed reply (caller decrefs) or NULL after printing why. */
static json_t *call_json(const client_t *c, const char *method, const char *path,
                         const char *body, int print)
{
  membuf_t m = {0};
  long st;
  if (request(c, method, path, body, &st, &m, NULL)) {
    free(m.buf);
    return NULL;
  }
  if (st < 200 || st >= 300) {
    print_error(st, &m);
    free(m.buf);
    return NULL;
  }
  json_error_t je;
  json_t *j = json_loads(m.buf ? m.buf : "", 0, &je);
  if (!j) {
    fprintf(stderr, "btf scan: reply is not JSON (%s): %.200s\n", je.text, m.buf ? m.buf : "");
    free(m.buf);
    return NULL;
  }
  if (print) {
    char *s = json_dumps(j, JSON_INDENT(2) | JSON_SORT_KEYS);
    printf("%s\n", s);
    free(s);
  }
  free(m.buf);
  return j;
}

static double jnum(json_t *o, const char *k)
{
  json_t *v = json_object_get(o, k);
  return json_is_number(v) ? json_number_value(v) : NAN;
}

static const char *jstr(json_t *o, const char *k)
{
  const char *s = json_string_value(json_object_get(o, k));
  return s ? s : "";
}

static int state_terminal(const char *s)
{
  return !strcmp(s, "completed") || !strcmp(s, "stopped") || !strcmp(s, "aborted") ||
         !strcmp(s, "failed");
}


/* Polls until the scan ends. Returns 0 completed/stopped, 3 failed/aborted,
 * 1 on a transport or reply error. */
static int do_wait(const client_t *c, const char *id)
{
  char path[256];
  snprintf(path, sizeof path, "/scans/%s", id);
  int tty = isatty(2), drawn = 0, errors = 0;
  char last_state[32] = "", last_msg[300] = "";
  for (;;) {
    json_t *j = call_json(c, "GET", path, NULL, 0);
    if (!j) {
      /* A daemon restart (it resumes the scan) is a few seconds of refused
       * connections: keep waiting through short gaps. */
      if (++errors > 20)
        return 1;
      sleep(1);
      continue;
    }
    errors = 0;
    const char *state = jstr(j, "state");
    double done = jnum(j, "steps_done"), total = jnum(j, "steps_total");
    double el = jnum(j, "rig_elapsed_s"), rem = jnum(j, "rig_remaining_s");
    double e = jnum(j, "running_err");
    char be[32], br[32];
    btf_fmt_clock(be, sizeof be, el);
    btf_fmt_clock(br, sizeof br, rem);
    int width = 30, fill = total > 0 ? (int)lround(width * done / total) : 0;
    char bar[64];
    for (int i = 0; i < width; i++)
      bar[i] = i < fill ? '#' : '.';
    bar[width] = 0;
    /* the calibrated estimate of the result's log-RMSE, once the frames
     * give one (btfd's status "estimate") */
    json_t *ej = json_object_get(j, "estimate");
    double est = jnum(ej, "log_rmse"), full = jnum(ej, "predicted_full_log_rmse");
    char line[256];
    snprintf(line, sizeof line, "%-9s [%s] %3.0f/%-3.0f rig %s  ETA %s  running error %s", state,
             bar, isfinite(done) ? done : 0, isfinite(total) ? total : 0, be, br, "");
    char errs[120];
    int o = isfinite(e) ? snprintf(errs, sizeof errs, "%.4f", e) : snprintf(errs, sizeof errs, "-");
    if (isfinite(est) && isfinite(full) && !json_is_true(json_object_get(ej, "final")))
      snprintf(errs + o, sizeof errs - o, "  est. log-RMSE %.3f (all steps: %.3f)", est, full);
    else if (isfinite(est))
      snprintf(errs + o, sizeof errs - o, "  est. log-RMSE %.3f", est);
    else
      snprintf(errs + o, sizeof errs - o, "  est. log-RMSE -");
    /* before the first step the message is what the scan waits for (a
     * class's first build takes minutes): shown instead of the numbers */
    const char *pmsg = jstr(j, "message");
    const int preparing = !(total > 0) && *pmsg && !state_terminal(state);
    if (tty && preparing) {
      fprintf(stderr, "\r%-9s %.150s\033[K", state, pmsg);
      drawn = 1;
    } else if (tty) {
      fprintf(stderr, "\r%s%s\033[K", line, errs);
      drawn = 1;
    } else if (preparing && strcmp(pmsg, last_msg)) {
      fprintf(stderr, "%-9s %s\n", state, pmsg);
    } else if (strcmp(state, last_state)) {
      fprintf(stderr, "%s%s\n", line, errs);
    }
    snprintf(last_state, sizeof last_state, "%s", state);
    snprintf(last_msg, sizeof last_msg, "%s", preparing ? pmsg : "");
    if (state_terminal(state)) {
      if (drawn)
        fputc('\n', stderr);
      const char *why = jstr(j, "stop_reason"), *msg = jstr(j, "message");
      printf("scan %s %s", id, state);
      if (*why)
        printf(" (%s)", why);
      if (*msg)
        printf(": %s", msg);
      printf("\n");
      double fe = jnum(j, "final_err");
      if (isfinite(fe))
        printf("final running error estimate %.4f\n", fe);
      if (isfinite(est))
        printf("estimated log-RMSE %.3f (%s, %.0f steps)\n", est,
               json_is_true(json_object_get(ej, "final")) ? "the result's" : "live",
               jnum(ej, "steps"));
      if (isfinite(el))
        printf("rig time %.1f s\n", el);
      int rc = (!strcmp(state, "completed") || !strcmp(state, "stopped")) ? 0 : 3;
      json_decref(j);
      return rc;
    }
    json_decref(j);
    usleep(500000);
  }
}

/* `btf scan list` and `classes` for people: one row per scan (newest
 * first, as btfd lists them) or class; --json prints btfd's reply */
static void print_table(json_t *r, int scans)
{
  json_t *a = json_object_get(r, scans ? "scans" : "classes"), *e;
  size_t k;
  if (scans) {
    printf("%-10s %-10s %9s %8s %-10s %-20s %s\n", "ID", "STATE", "STEPS", "RIG", "CLASS",
           "CREATED", "SAMPLE");
    json_array_foreach(a, k, e) {
      char steps[32], rig[32];
      snprintf(steps, sizeof steps, "%.0f/%.0f", jnum(e, "steps_done"), jnum(e, "steps_total"));
      btf_fmt_clock(rig, sizeof rig, jnum(e, "rig_elapsed_s"));
      printf("%-10s %-10s %9s %8s %-10s %-20s %s\n", jstr(e, "id"), jstr(e, "state"), steps,
             rig, *jstr(e, "class") ? jstr(e, "class") : "-", jstr(e, "created_at"),
             jstr(e, "sample"));
    }
    return;
  }
  printf("%-16s %-9s %-12s %6s %5s %5s  %s\n", "NAME", "KIND", "STATE", "TRAIN", "RANK", "DIMS",
         "BASIS");
  json_array_foreach(a, k, e) {
    printf("%-16s %-9s %-12s %6.0f %5.0f %5.0f  %s%s\n", jstr(e, "name"), jstr(e, "kind"),
           jstr(e, "state"), jnum(e, "train_count"), jnum(e, "rank"), jnum(e, "dims"),
           *jstr(e, "basis_fingerprint") ? jstr(e, "basis_fingerprint") : "-",
           json_is_true(json_object_get(e, "default")) ? "  (default)" : "");
  }
  printf("a scan that names no class: %s\n", jstr(r, "default"));
}

static int usage_to(FILE *f)
{
  fprintf(f,
          "usage: btf scan [--url URL] [--token T] COMMAND ...\n"
          "  submit NAME [--n-s N] [--early-stop] [--target-error E] [--target-log-rmse L]\n"
          "         [--stop-gain G] [--budget S] [--final-fit log|relative] [--class C] [--wait]\n"
          "         (--budget: a rig-time budget in seconds; the scan ends, solved, before a\n"
          "         step that would pass it)\n"
          "  submit --batch FILE.json\n"
          "  classes [--json] (the material classes and their defaults' state)\n"
          "  class-add NAME DIR (a lab's class: DIR a database of stored BTFs, absolute)\n"
          "  list [--json] | status ID | wait ID | pause ID [--immediate] | resume ID\n"
          "  stop ID | abort ID | result ID --out FILE.exr\n"
          "URL defaults to $BTFD_URL or " SCAN_DEFAULT_URL "; the token to $BTFD_TOKEN.\n");
  return 2;
}
static int usage(void) { return usage_to(stderr); }

static char *read_text(const char *path)
{
  FILE *f = fopen(path, "rb");
  if (!f)
    return NULL;
  size_t cap = 4096, n = 0;
  char *b = malloc(cap);
  size_t k;
  while (b && (k = fread(b + n, 1, cap - n - 1, f)) > 0) {
    n += k;
    if (n + 1 == cap) {
      char *nb = realloc(b, cap *= 2);
      if (!nb) {
        free(b);
        b = NULL;
      } else
        b = nb;
    }
  }
  fclose(f);
  if (b)
    b[n] = 0;
  return b;
}

int cmd_scan(int argc, char **argv)
{
  client_t c = {getenv("BTFD_URL"), getenv("BTFD_TOKEN")};
  if (!c.url || !*c.url)
    c.url = SCAN_DEFAULT_URL;
  /* --help anywhere, on any verb, is the help: never a request (it once
   * went out as GET /api/v1/scans/--help) */
  for (int j = 1; j < argc; j++)
    if (!strcmp(argv[j], "--help") || !strcmp(argv[j], "-h")) {
      usage_to(stdout);
      return 0;
    }
  int i = 1;
  for (; i < argc && argv[i][0] == '-'; i++) {
    if (!strcmp(argv[i], "--url") && i + 1 < argc)
      c.url = argv[++i];
    else if (!strcmp(argv[i], "--token") && i + 1 < argc)
      c.token = argv[++i];
    else
      return usage();
  }
  if (i >= argc)
    return usage();
  const char *cmd = argv[i++];
  curl_global_init(CURL_GLOBAL_DEFAULT);
  int rc = 1;
  char path[512];

  if (!strcmp(cmd, "submit")) {
    const char *name = NULL, *batch = NULL, *final_fit = NULL, *cls = NULL;
    int wait = 0, early = 0, n_s = 0;
    double target = -1, target_log = -1, gain = -1, budget = -1;
    for (; i < argc; i++) {
      if (!strcmp(argv[i], "--batch") && i + 1 < argc)
        batch = argv[++i];
      else if (!strcmp(argv[i], "--wait"))
        wait = 1;
      else if (!strcmp(argv[i], "--early-stop"))
        early = 1;
      else if (!strcmp(argv[i], "--n-s") && i + 1 < argc) {
        if (btf_opt_int("--n-s", argv[++i], 1, 100000, &n_s))
          goto out_usage;
      } else if (!strcmp(argv[i], "--target-error") && i + 1 < argc) {
        if (btf_opt_double("--target-error", argv[++i], 1e-9, 1e9, &target))
          goto out_usage;
        early = 1;
      } else if (!strcmp(argv[i], "--target-log-rmse") && i + 1 < argc) {
        if (btf_opt_double("--target-log-rmse", argv[++i], 1e-6, 100, &target_log))
          goto out_usage;
        early = 1;
      } else if (!strcmp(argv[i], "--stop-gain") && i + 1 < argc) {
        if (btf_opt_double("--stop-gain", argv[++i], 1e-6, 0.99, &gain))
          goto out_usage;
        early = 1;
      } else if (!strcmp(argv[i], "--budget") && i + 1 < argc) {
        if (btf_opt_double("--budget", argv[++i], 1, 1e7, &budget))
          goto out_usage;
      } else if (!strcmp(argv[i], "--final-fit") && i + 1 < argc) {
        int is_log;
        final_fit = argv[++i];
        if (btf_opt_choice("--final-fit", final_fit, "log", "relative", &is_log))
          goto out_usage;
      } else if (!strcmp(argv[i], "--class") && i + 1 < argc) {
        cls = argv[++i]; /* btfd knows its classes: it answers 400 for another */
      } else if (argv[i][0] != '-' && !name)
        name = argv[i];
      else
        goto out_usage;
    }
    if (batch) {
      if (name || wait)
        goto out_usage;
      char *text = read_text(batch);
      if (!text) {
        fprintf(stderr, "btf scan: cannot read %s\n", batch);
        goto out;
      }
      json_error_t je;
      json_t *b = json_loads(text, 0, &je);
      free(text);
      if (!b) {
        fprintf(stderr, "btf scan: %s:%d: %s\n", batch, je.line, je.text);
        goto out;
      }
      char *body = json_dumps(b, JSON_COMPACT);
      json_decref(b);
      json_t *r = call_json(&c, "POST", "/batches", body, 1);
      free(body);
      rc = r ? 0 : 1;
      json_decref(r);
      goto out;
    }
    if (!name)
      goto out_usage;
    json_t *o = json_pack("{s:s}", "sample", name);
    if (n_s > 0)
      json_object_set_new(o, "n_s", json_integer(n_s));
    if (early)
      json_object_set_new(o, "early_stop", json_true());
    if (target > 0)
      json_object_set_new(o, "target_err", json_real(target));
    if (target_log > 0)
      json_object_set_new(o, "target_log_rmse", json_real(target_log));
    if (gain > 0)
      json_object_set_new(o, "stop_gain", json_real(gain));
    if (budget > 0)
      json_object_set_new(o, "budget_s", json_real(budget));
    if (final_fit)
      json_object_set_new(o, "final_fit", json_string(final_fit));
    if (cls)
      json_object_set_new(o, "class", json_string(cls));
    char *body = json_dumps(o, JSON_COMPACT);
    json_decref(o);
    json_t *r = call_json(&c, "POST", "/scans", body, !wait);
    free(body);
    if (!r)
      goto out;
    const char *id = jstr(r, "id");
    if (wait && *id) {
      fprintf(stderr, "submitted scan %s\n", id);
      char idc[64];
      snprintf(idc, sizeof idc, "%s", id);
      json_decref(r);
      rc = do_wait(&c, idc);
      goto out;
    }
    rc = 0;
    json_decref(r);
    goto out;
  }
  if (!strcmp(cmd, "class-add")) {
    if (i + 2 != argc)
      goto out_usage;
    char *abs = realpath(argv[i + 1], NULL); /* btfd needs an absolute path */
    json_t *o = json_pack("{s:s,s:s}", "name", argv[i], "dir", abs ? abs : argv[i + 1]);
    free(abs);
    char *body = o ? json_dumps(o, JSON_COMPACT) : NULL;
    json_decref(o);
    json_t *r = body ? call_json(&c, "POST", "/classes", body, 1) : NULL;
    free(body);
    rc = r ? 0 : 1;
    json_decref(r);
    goto out;
  }
  if (!strcmp(cmd, "list") || !strcmp(cmd, "classes")) {
    int as_json = 0;
    for (; i < argc; i++) {
      if (!strcmp(argv[i], "--json")) as_json = 1;
      else goto out_usage;
    }
    const int list = !strcmp(cmd, "list");
    json_t *r = call_json(&c, "GET", list ? "/scans" : "/classes", NULL, as_json);
    if (r && !as_json) print_table(r, list);
    rc = r ? 0 : 1;
    json_decref(r);
    goto out;
  }
  if (i >= argc)
    goto out_usage;
  const char *id = argv[i++];
  if (id[0] == '-' || strchr(id, '/') || strchr(id, '?') || strlen(id) > 64) {
    fprintf(stderr, "btf scan: bad scan id '%s'\n", id);
    goto out;
  }
  if (!strcmp(cmd, "status") || !strcmp(cmd, "wait")) {
    if (i != argc)
      goto out_usage;
    if (!strcmp(cmd, "wait")) {
      rc = do_wait(&c, id);
      goto out;
    }
    snprintf(path, sizeof path, "/scans/%s", id);
    json_t *r = call_json(&c, "GET", path, NULL, 1);
    rc = r ? 0 : 1;
    json_decref(r);
    goto out;
  }
  if (!strcmp(cmd, "pause") || !strcmp(cmd, "resume") || !strcmp(cmd, "stop") ||
      !strcmp(cmd, "abort")) {
    int immediate = 0;
    for (; i < argc; i++) {
      if (!strcmp(cmd, "pause") && !strcmp(argv[i], "--immediate"))
        immediate = 1;
      else
        goto out_usage;
    }
    snprintf(path, sizeof path, "/scans/%s/%s", id, cmd);
    json_t *r = call_json(&c, "POST", path, immediate ? "{\"immediate\":true}" : NULL, 1);
    rc = r ? 0 : 1;
    json_decref(r);
    goto out;
  }
  if (!strcmp(cmd, "result")) {
    const char *outp = NULL;
    for (; i < argc; i++) {
      if (!strcmp(argv[i], "--out") && i + 1 < argc)
        outp = argv[++i];
      else
        goto out_usage;
    }
    if (!outp)
      goto out_usage;
    /* Downloaded to a temporary name and renamed only when the transfer is
     * whole and the daemon said 200: a partial result never looks complete. */
    char tmp[1100];
    snprintf(tmp, sizeof tmp, "%s.part", outp);
    FILE *f = fopen(tmp, "wb");
    if (!f) {
      fprintf(stderr, "btf scan: cannot write %s\n", tmp);
      goto out;
    }
    snprintf(path, sizeof path, "/scans/%s/result", id);
    long st;
    membuf_t m = {0};
    int trc = request(&c, "GET", path, NULL, &st, &m, f);
    int cerr = fclose(f);
    if (trc || st != 200 || cerr) {
      if (!trc && st != 200) {
        /* the error body went to the file: show it */
        m.buf = read_text(tmp);
        m.len = m.buf ? strlen(m.buf) : 0;
        print_error(st, &m);
      }
      free(m.buf);
      unlink(tmp);
      goto out;
    }
    if (rename(tmp, outp)) {
      perror("btf scan: rename");
      unlink(tmp);
      goto out;
    }
    printf("wrote %s\n", outp);
    rc = 0;
    goto out;
  }
out_usage:
  rc = usage();
out:
  curl_global_cleanup();
  return rc;
}
