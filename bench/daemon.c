/* bench/daemon.c — btfd as operators run it: a real daemon process, real
 * HTTP, scans on the simulated rig.
 *
 *   bench-daemon BTFD_EXE [PRESET [STATE_DIR [N_SCANS [N_POLLERS]]]]
 *     (defaults: small, a temporary directory, 3 scans, 8 pollers)
 *
 * Starts BTFD_EXE on a free loopback port with the sim rig's clock at
 * time_scale 0 (the rig costs only its rendering, so the daemon is the
 * limit), queues N_SCANS scans, and while they run N_POLLERS threads poll
 * GET /api/v1/scans/{id} back to back on kept-alive connections. Reports:
 *   - status requests per second during the scans (median over 1 s windows)
 *     and the median / 99th percentile latency;
 *   - end-to-end frame ingest: merged frames per wall second from a scan's
 *     first recorded step to its completion (executor, HDR merge, spool,
 *     store, solver, final solve), against the frames per second the rig
 *     model says a real rig produces for the same schedule (frames /
 *     rig_elapsed_s): the ratio is the head-room.
 * Pass a STATE_DIR to keep the first-use defaults (basis, schedule)
 * between runs; the first run builds them (minutes at small), which is
 * not timed. The daemon is stopped by its PID at the end.
 * Built by default, never run by meson test. Paper-size per-step costs
 * (128 x 128 texels) are bench-scan's, in-process.
 */
#include <curl/curl.h>
#include <jansson.h>
#include <math.h>
#include <pthread.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

static double now_s(void)
{
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

typedef struct {
  char *b;
  size_t n;
} buf_t;

static size_t sink(char *p, size_t s, size_t n, void *u)
{
  buf_t *b = u;
  char *nb = realloc(b->b, b->n + s * n + 1);
  if (!nb)
    return 0;
  memcpy(nb + b->n, p, s * n);
  b->b = nb;
  b->n += s * n;
  b->b[b->n] = 0;
  return s * n;
}

static char g_base[128];

/* One request on handle h (reused: keep-alive). Returns HTTP status, 0 on
 * transport failure; *out (may be NULL) gets the parsed JSON reply. */
static long http(CURL *h, const char *method, const char *path, const char *body, json_t **out)
{
  char url[512];
  snprintf(url, sizeof url, "%s/api/v1%s", g_base, path);
  buf_t b = {0};
  curl_easy_setopt(h, CURLOPT_URL, url);
  curl_easy_setopt(h, CURLOPT_CUSTOMREQUEST, method);
  curl_easy_setopt(h, CURLOPT_POSTFIELDS, body);
  curl_easy_setopt(h, CURLOPT_WRITEFUNCTION, sink);
  curl_easy_setopt(h, CURLOPT_WRITEDATA, &b);
  curl_easy_setopt(h, CURLOPT_NOSIGNAL, 1L);
  curl_easy_setopt(h, CURLOPT_TIMEOUT, 30L);
  struct curl_slist *hdr = body ? curl_slist_append(NULL, "Content-Type: application/json") : NULL;
  curl_easy_setopt(h, CURLOPT_HTTPHEADER, hdr);
  long st = 0;
  if (curl_easy_perform(h) == CURLE_OK)
    curl_easy_getinfo(h, CURLINFO_RESPONSE_CODE, &st);
  curl_easy_setopt(h, CURLOPT_HTTPHEADER, NULL);
  curl_slist_free_all(hdr);
  if (out)
    *out = b.b ? json_loads(b.b, 0, NULL) : NULL;
  free(b.b);
  return st;
}

#define MAX_SCANS 16
#define MAX_LAT 2000000
static char g_ids[MAX_SCANS][40];
static int g_n_scans;
static volatile int g_stop;
static long g_req_total, g_req_bad;
static float *g_lat_ms;
static long g_n_lat;
static pthread_mutex_t g_mu = PTHREAD_MUTEX_INITIALIZER;

static void *poller(void *arg)
{
  long k = (long)arg;
  CURL *h = curl_easy_init();
  char path[128];
  while (!g_stop) {
    snprintf(path, sizeof path, "/scans/%s", g_ids[k++ % g_n_scans]);
    double t0 = now_s();
    long st = http(h, "GET", path, NULL, NULL);
    float ms = (float)((now_s() - t0) * 1e3);
    pthread_mutex_lock(&g_mu);
    g_req_total++;
    if (st != 200)
      g_req_bad++;
    if (g_n_lat < MAX_LAT)
      g_lat_ms[g_n_lat++] = ms;
    pthread_mutex_unlock(&g_mu);
  }
  curl_easy_cleanup(h);
  return NULL;
}

static int cmp_f(const void *a, const void *b)
{
  float x = *(const float *)a, y = *(const float *)b;
  return (x > y) - (x < y);
}

static int cmp_d(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

static double jnum(json_t *o, const char *k)
{
  json_t *v = json_object_get(o, k);
  return json_is_number(v) ? json_number_value(v) : NAN;
}

int main(int argc, char **argv)
{
  if (argc < 2) {
    fprintf(stderr, "usage: bench-daemon BTFD_EXE [PRESET [STATE_DIR [N_SCANS [N_POLLERS]]]]\n");
    return 2;
  }
  const char *exe = argv[1], *preset = argc > 2 ? argv[2] : "small";
  char tmpl[] = "/tmp/bench-daemon-XXXXXX";
  const char *state = argc > 3 ? argv[3] : NULL;
  int own_state = !state;
  if (own_state && !(state = mkdtemp(tmpl))) {
    perror("mkdtemp");
    return 1;
  }
  g_n_scans = argc > 4 ? atoi(argv[4]) : 3;
  int n_poll = argc > 5 ? atoi(argv[5]) : 8;
  if (g_n_scans < 1 || g_n_scans > MAX_SCANS || n_poll < 1 || n_poll > 256) {
    fprintf(stderr, "bench-daemon: N_SCANS 1..%d, N_POLLERS 1..256\n", MAX_SCANS);
    return 2;
  }
  char conf[1100], logp[1100];
  snprintf(conf, sizeof conf, "%s/bench.conf", state);
  snprintf(logp, sizeof logp, "%s/btfd.log", state);
  FILE *f = fopen(conf, "w");
  if (!f) {
    perror(conf);
    return 1;
  }
  fprintf(f, "[daemon]\nlisten = 127.0.0.1:0\nlog_level = warn\nlog_level.main = info\n"
             "[rig]\nsim.time_scale = 0\n[defaults]\npreset = %s\n", preset);
  fclose(f);
  unlink(logp);
  pid_t pid = fork();
  if (pid == 0) {
    FILE *lf = freopen(logp, "w", stderr);
    (void)lf;
    execl(exe, exe, "--config", conf, "--state-dir", state, (char *)NULL);
    _exit(127);
  }
  /* The port: btfd logs "listening on 127.0.0.1:PORT". */
  int port = 0;
  for (int i = 0; i < 600 && !port; i++) {
    usleep(100000);
    FILE *lf = fopen(logp, "r");
    char line[1024];
    while (lf && fgets(line, sizeof line, lf)) {
      char *p = strstr(line, "listening on 127.0.0.1:");
      if (p)
        port = atoi(p + strlen("listening on 127.0.0.1:"));
    }
    if (lf)
      fclose(lf);
    if (waitpid(pid, NULL, WNOHANG) == pid) {
      fprintf(stderr, "bench-daemon: btfd exited; see %s\n", logp);
      return 1;
    }
  }
  int rc = 1;
  if (!port) {
    fprintf(stderr, "bench-daemon: btfd did not listen; see %s\n", logp);
    goto out;
  }
  snprintf(g_base, sizeof g_base, "http://127.0.0.1:%d", port);
  curl_global_init(CURL_GLOBAL_DEFAULT);
  CURL *h = curl_easy_init();
  for (int i = 0; i < g_n_scans; i++) {
    char body[128];
    snprintf(body, sizeof body, "{\"sample\":\"bench-%02d\"}", i);
    json_t *r = NULL;
    long st = http(h, "POST", "/scans", body, &r);
    const char *id = r ? json_string_value(json_object_get(r, "id")) : NULL;
    if (st != 202 || !id) {
      fprintf(stderr, "bench-daemon: submit: HTTP %ld\n", st);
      json_decref(r);
      goto out;
    }
    snprintf(g_ids[i], sizeof g_ids[i], "%s", id);
    json_decref(r);
  }
  /* First-use defaults are not timed: wait for the first recorded step. */
  fprintf(stderr, "bench-daemon: waiting for the first scan's first frame (first use builds "
                  "the defaults; see %s)\n", logp);
  for (;;) {
    json_t *r = NULL;
    char path[128];
    snprintf(path, sizeof path, "/scans/%s", g_ids[0]);
    long st = http(h, "GET", path, NULL, &r);
    double done = r ? jnum(r, "steps_done") : NAN;
    const char *s = r ? json_string_value(json_object_get(r, "state")) : NULL;
    int failed = s && (!strcmp(s, "failed") || !strcmp(s, "aborted"));
    json_decref(r);
    if (st != 200 || failed) {
      fprintf(stderr, "bench-daemon: scan %s: HTTP %ld %s\n", g_ids[0], st, s ? s : "");
      goto out;
    }
    if (done >= 1)
      break;
    usleep(20000);
  }
  g_lat_ms = malloc(sizeof(float) * MAX_LAT);
  pthread_t th[256];
  double t_start = now_s();
  for (long i = 0; i < n_poll; i++)
    pthread_create(&th[i], NULL, poller, (void *)i);
  /* Watch the scans: frames and times of each, req/s per second. */
  double t_first[MAX_SCANS], t_end[MAX_SCANS], rig_s[MAX_SCANS];
  long f_first[MAX_SCANS], f_end[MAX_SCANS];
  int ended[MAX_SCANS] = {0}, n_ended = 0, n_win = 0;
  double win[4096];
  long req_prev = 0;
  double t_win = now_s();
  for (int i = 0; i < g_n_scans; i++)
    t_first[i] = -1;
  while (n_ended < g_n_scans && now_s() - t_start < 1800) {
    for (int i = 0; i < g_n_scans; i++) {
      if (ended[i])
        continue;
      json_t *r = NULL;
      char path[128];
      snprintf(path, sizeof path, "/scans/%s", g_ids[i]);
      http(h, "GET", path, NULL, &r);
      if (!r)
        continue;
      const char *s = json_string_value(json_object_get(r, "state"));
      double fr = jnum(r, "frames_done"), done = jnum(r, "steps_done");
      if (t_first[i] < 0 && done >= 1) {
        t_first[i] = now_s();
        f_first[i] = (long)fr;
      }
      if (s && (!strcmp(s, "completed") || !strcmp(s, "failed") || !strcmp(s, "aborted") ||
                !strcmp(s, "stopped"))) {
        ended[i] = 1;
        n_ended++;
        t_end[i] = now_s();
        f_end[i] = (long)fr;
        rig_s[i] = jnum(r, "rig_elapsed_s");
        if (strcmp(s, "completed"))
          fprintf(stderr, "bench-daemon: scan %s ended %s\n", g_ids[i], s);
      }
      json_decref(r);
    }
    usleep(50000);
    double t = now_s();
    if (t - t_win >= 1.0 && n_win < 4096) {
      pthread_mutex_lock(&g_mu);
      long rq = g_req_total;
      pthread_mutex_unlock(&g_mu);
      win[n_win++] = (rq - req_prev) / (t - t_win);
      req_prev = rq;
      t_win = t;
    }
  }
  g_stop = 1;
  for (int i = 0; i < n_poll; i++)
    pthread_join(th[i], NULL);
  double t_all = now_s() - t_start;
  printf("bench-daemon: preset %s, %d scans, %d pollers, sim time_scale 0, %.1f s\n", preset,
         g_n_scans, n_poll, t_all);
  if (n_win) {
    qsort(win, n_win, sizeof(double), cmp_d);
    printf("status requests: %ld (%ld not 200), median %.0f req/s over %d one-second windows "
           "(min %.0f, max %.0f)\n",
           g_req_total, g_req_bad, win[n_win / 2], n_win, win[0], win[n_win - 1]);
  } else {
    printf("status requests: %ld (%ld not 200) in %.2f s: %.0f req/s (scans shorter than 1 s)\n",
           g_req_total, g_req_bad, t_all, g_req_total / t_all);
  }
  if (g_n_lat) {
    qsort(g_lat_ms, g_n_lat, sizeof(float), cmp_f);
    printf("latency: median %.2f ms, p99 %.2f ms\n", g_lat_ms[g_n_lat / 2],
           g_lat_ms[(long)(0.99 * (g_n_lat - 1))]);
  }
  double rates[MAX_SCANS];
  int n_r = 0;
  for (int i = 0; i < g_n_scans; i++) {
    if (!ended[i] || t_first[i] < 0)
      continue;
    double wall = t_end[i] - t_first[i];
    long frames = f_end[i] - f_first[i];
    double ingest = wall > 0 ? frames / wall : NAN;
    double rig_rate = rig_s[i] > 0 ? f_end[i] / rig_s[i] : NAN;
    printf("scan %s: %ld frames in %.2f s wall: ingest %.1f frames/s; the rig model: %ld frames "
           "in %.1f s rig time = %.2f frames/s; head-room %.0fx\n",
           g_ids[i], frames, wall, ingest, f_end[i], rig_s[i], rig_rate, ingest / rig_rate);
    rates[n_r++] = ingest / rig_rate;
  }
  if (n_r) {
    qsort(rates, n_r, sizeof(double), cmp_d);
    printf("median head-room (ingest rate / real rig rate): %.0fx\n", rates[n_r / 2]);
  }
  rc = g_req_bad ? 1 : 0;
out:
  kill(pid, SIGTERM);
  for (int i = 0; i < 100 && waitpid(pid, NULL, WNOHANG) == 0; i++)
    usleep(100000);
  if (waitpid(pid, NULL, WNOHANG) == 0) {
    kill(pid, SIGKILL);
    waitpid(pid, NULL, 0);
  }
  if (own_state) {
    char cmd[1200];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", state);
    if (system(cmd)) {
    }
  }
  return rc;
}
