/* main.c — btfd: configuration, the state directory, the store, the
 * dispatcher and the REST server, and the systemd protocol.
 *
 *   btfd [--config FILE] [--state-dir DIR] [--listen HOST:PORT] [--archive-spool]
 *   btfd --check-config FILE
 *   btfd --routes          (the REST routes, as the OpenAPI test reads them)
 *
 * Threads: signals (TERM, INT, HUP) are blocked before any thread starts
 * and taken by this thread alone with sigtimedwait, so no handler runs in
 * a library's thread. The same loop sends systemd WATCHDOG=1 (at least at
 * half the manager's interval, once the dispatcher's lock and the store
 * have answered) and STATUS= with the running scan's progress once a
 * second. SIGHUP is logged and ignored (settings need a restart). sd_notify is a no-op without NOTIFY_SOCKET, so the same binary
 * runs under systemd and by hand.
 *
 * Stop (SIGTERM/SIGINT): STOPPING=1, the dispatcher interrupts a running
 * scan and leaves it to be resumed by the next start, the server stops,
 * the store closes. The state directory is locked (flock on btfd.lock)
 * for the life of the process, so two daemons never share one store.
 */
#include "config/config.h"
#include "btf-version.h"
#include "daemon/config.h"
#include "daemon/http.h"
#include "daemon/queue.h"
#include "daemon/store.h"
#include "patterns/patterns.h"

#include <ctype.h>
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <systemd/sd-daemon.h>
#include <time.h>
#include <unistd.h>

static void usage(FILE *f)
{
  fprintf(f, "usage: btfd [--config FILE] [--state-dir DIR] [--listen HOST:PORT]\n"
             "            [--archive-spool]\n"
             "       btfd --check-config FILE\n"
             "       btfd --routes\n"
             "  --config FILE        settings (INI; every key is documented in the shipped\n"
             "                       btfd.conf); without it the built-in defaults: the\n"
             "                       simulated rig, preset small, 127.0.0.1:8470\n"
             "  --state-dir DIR      the store, spool and cached defaults [$STATE_DIRECTORY,\n"
             "                       else ~/.local/state/btfd, /var/lib/btfd for root]\n"
             "  --listen HOST:PORT   numeric address; port 0 picks a free one (logged)\n"
             "  --check-config FILE  validate FILE and exit (0 valid, 1 not)\n"
             "  --routes             print the REST routes, a method and path each, and exit\n"
             "  --archive-spool      the store knows no scan but the spool holds some (a\n"
             "                       lost or replaced btfd.db): move them to\n"
             "                       scans-archive-TIME and go on, ids after theirs\n");
}

/* Scan ids must never repeat for a state directory: a new scan would
 * otherwise serve, and overwrite, an old scan's result. The spool's scan
 * directories raise the store's id floor; a store that knows no scan
 * beside a spool that holds some (btfd.db deleted or replaced) is refused,
 * unless archive moves them aside first. */
static int spool_check(const char *state_dir, btfd_store_t *store, int archive, btf_error_t *err)
{
  char dir[1100];
  snprintf(dir, sizeof dir, "%s/scans", state_dir);
  DIR *d = opendir(dir);
  if (!d) return btf_error_set(err, BTF_EIO, "%s: %s", dir, strerror(errno));
  long n_dirs = 0, max_seq = 0;
  struct dirent *e;
  while ((e = readdir(d))) {
    char *end;
    if (e->d_name[0] != 's' || !isdigit((unsigned char)e->d_name[1])) continue;
    errno = 0;
    const long v = strtol(e->d_name + 1, &end, 10);
    if (errno || *end || v <= 0) continue;
    n_dirs++;
    if (v > max_seq) max_seq = v;
  }
  closedir(d);
  long n_rows = 0;
  int rc = btfd_store_n_scans(store, &n_rows, err);
  if (rc) return rc;
  if (n_dirs && !n_rows) {
    if (!archive)
      return btf_error_set(err, BTF_ESTATE,
                           "%s holds %ld scans (up to s%06ld) that btfd.db does not know: a "
                           "new database would issue their ids again and overwrite their "
                           "results. Restore btfd.db, or start once with --archive-spool to "
                           "move them aside", dir, n_dirs, max_seq);
    char to[1200], stamp[32];
    const time_t now = time(NULL);
    struct tm tm;
    gmtime_r(&now, &tm);
    strftime(stamp, sizeof stamp, "%Y%m%dT%H%M%SZ", &tm);
    snprintf(to, sizeof to, "%s/scans-archive-%s", state_dir, stamp);
    if (rename(dir, to) || btf_mkdir_p(dir, err))
      return btf_error_set(err, BTF_EIO, "archiving %s to %s: %s", dir, to, strerror(errno));
    BTF_WARN("main", "%ld scans the store did not know moved to %s; new ids start after s%06ld",
             n_dirs, to, max_seq);
  }
  return max_seq ? btfd_store_raise_id_floor(store, max_seq, err) : 0;
}

/* Everything that can be checked without starting: the file, the rig
 * geometry, the code against its LEDs and the backend names. */
static int check_all(btfd_config_t *cfg, btf_error_t *err)
{
  btf_rig_t rig = {0};
  int rc = btf_config_rig_load(cfg->preset, &rig, NULL, 0, err);
  if (rc) {
    /* a copy: formatting err->msg into itself is undefined behaviour */
    char m[sizeof err->msg];
    snprintf(m, sizeof m, "%s", err->msg);
    return btf_error_set(err, rc, "[defaults] preset: %.450s", m);
  }
  /* config.c checked the code's name; its K must also fit this rig */
  rc = btf_code_spec_check(cfg->code, rig.n_led, err);
  if (rc) {
    char m[sizeof err->msg];
    snprintf(m, sizeof m, "%s", err->msg);
    btf_rig_free(&rig);
    return btf_error_set(err, rc, "[defaults] %.450s", m);
  }
  const char *roles[4] = {"light", "camera", "stage", "trigger"};
  for (int i = 0; i < 4 && !rc; i++) {
    const char *v = btf_kv_get(&cfg->rig_kv, roles[i]);
    int known = !v ? 0
                : i == 0 ? btf_light_backend(v) != NULL
                : i == 1 ? btf_camera_backend(v) != NULL
                : i == 2 ? btf_stage_backend(v) != NULL
                         : (!strcmp(v, "none") || btf_trigger_backend(v) != NULL);
    if (!known)
      rc = btf_error_set(err, BTF_EINVAL, "[rig] %s = '%s': no such backend in this build",
                         roles[i], v ? v : "");
  }
  /* each backend's own keys, as its open would read them */
  if (!rc && (rc = btf_rigdev_check_keys(&rig, &cfg->rig_kv, err))) {
    char m[sizeof err->msg];
    snprintf(m, sizeof m, "%s", err->msg);
    btf_error_set(err, rc, "[rig] %.450s", m);
  }
  /* the simulated devices' physics, as the queue reads them at start */
  btf_cam_model_t cam;
  btf_timing_t tim;
  if (!rc) rc = btfd_queue_sim_physics(cfg, &cam, &tim, err);
  btf_rig_free(&rig);
  return rc;
}

int main(int argc, char **argv)
{
  const char *config = NULL, *state_dir = NULL, *listen = NULL, *check = NULL;
  int archive = 0;
  static const struct option opts[] = {
    {"config", required_argument, 0, 'c'},  {"state-dir", required_argument, 0, 's'},
    {"listen", required_argument, 0, 'l'},  {"check-config", required_argument, 0, 'k'},
    {"help", no_argument, 0, 'h'},          {"version", no_argument, 0, 'V'},
    {"archive-spool", no_argument, 0, 'A'}, {"routes", no_argument, 0, 'R'},
    {0, 0, 0, 0}};
  int ch;
  while ((ch = getopt_long(argc, argv, "c:s:l:k:hVAR", opts, NULL)) != -1) {
    switch (ch) {
    case 'c': config = optarg; break;
    case 's': state_dir = optarg; break;
    case 'l': listen = optarg; break;
    case 'k': check = optarg; break;
    case 'A': archive = 1; break;
    case 'h': usage(stdout); return 0;
    case 'V': printf("btfd %s\n", BTF_VERSION); return 0;
    case 'R': btfd_http_print_routes(stdout); return 0;
    default: usage(stderr); return 2;
    }
  }
  if (optind < argc) {
    fprintf(stderr, "btfd: unexpected argument '%s'\n", argv[optind]);
    usage(stderr);
    return 2;
  }
  btfd_config_t cfg;
  btfd_config_default(&cfg);
  btf_error_t err = {0};
  if (check) {
    int rc = btfd_config_load(&cfg, check, &err);
    if (!rc && !cfg.state_dir[0]) snprintf(cfg.state_dir, sizeof cfg.state_dir, "/nonexistent");
    if (!rc) rc = btfd_config_finish(&cfg, &err);
    if (!rc) rc = check_all(&cfg, &err);
    if (rc) fprintf(stderr, "btfd: %s\n", err.msg);
    else printf("%s: OK\n", check);
    btfd_config_free(&cfg);
    return rc ? 1 : 0;
  }
  int rc = config ? btfd_config_load(&cfg, config, &err) : 0;
  if (!rc && state_dir) {
    if (!*state_dir || strlen(state_dir) >= sizeof cfg.state_dir)
      rc = btf_error_set(&err, BTF_EINVAL, "--state-dir: bad path");
    else
      snprintf(cfg.state_dir, sizeof cfg.state_dir, "%s", state_dir);
  }
  if (!rc && listen) rc = btfd_config_set_listen(&cfg, listen, &err);
  if (!rc) rc = btfd_config_finish(&cfg, &err);
  if (!rc) rc = check_all(&cfg, &err);
  if (rc) {
    fprintf(stderr, "btfd: %s\n", err.msg);
    btfd_config_free(&cfg);
    return 1;
  }

  char path[1200];
  snprintf(path, sizeof path, "%s/scans", cfg.state_dir);
  if ((rc = btf_mkdir_p(path, &err))) {
    BTF_ERR("main", "state directory %s: %s", cfg.state_dir, err.msg);
    btfd_config_free(&cfg);
    return 1;
  }
  snprintf(path, sizeof path, "%s/btfd.lock", cfg.state_dir);
  int lock_fd = open(path, O_RDWR | O_CREAT | O_CLOEXEC, 0600);
  if (lock_fd < 0) {
    /* a read-only or foreign directory is not "in use": say what it is */
    BTF_ERR("main", "state directory %s: cannot open %s for writing (%s)", cfg.state_dir, path,
            strerror(errno));
    btfd_config_free(&cfg);
    return 1;
  }
  if (flock(lock_fd, LOCK_EX | LOCK_NB)) {
    const int e = errno;
    if (e == EWOULDBLOCK)
      BTF_ERR("main", "state directory %s is in use by another btfd (%s is locked)",
              cfg.state_dir, path);
    else
      BTF_ERR("main", "state directory %s: cannot lock %s (%s)", cfg.state_dir, path,
              strerror(e));
    close(lock_fd);
    btfd_config_free(&cfg);
    return 1;
  }

  sigset_t sigs;
  sigemptyset(&sigs);
  sigaddset(&sigs, SIGTERM);
  sigaddset(&sigs, SIGINT);
  sigaddset(&sigs, SIGHUP);
  pthread_sigmask(SIG_BLOCK, &sigs, NULL);
  signal(SIGPIPE, SIG_IGN);

  btfd_store_t *store = NULL;
  btfd_http_t *http = NULL;
  btfd_queue_t *queue = NULL;
  snprintf(path, sizeof path, "%s/btfd.db", cfg.state_dir);
  rc = btfd_store_open(path, &store, &err);
  int n_req = 0;
  if (!rc) rc = spool_check(cfg.state_dir, store, archive, &err);
  if (!rc) rc = btfd_store_recover(store, &n_req, &err);
  if (!rc && n_req) BTF_INFO("main", "%d interrupted scan(s) re-queued for resume", n_req);
  if (!rc) rc = btfd_http_new(&cfg, store, &http, &err);
  if (!rc) rc = btfd_queue_start(&cfg, store, btfd_http_publish, http, &queue, &err);
  int port = 0;
  if (!rc) rc = btfd_http_start(http, queue, &port, &err);
  if (rc) {
    BTF_ERR("main", "%s", err.msg);
    sd_notifyf(0, "STATUS=failed: %s", err.msg);
    if (queue && btfd_queue_stop(queue, 5.0)) _exit(1);
    btfd_http_free(http);
    btfd_store_close(store);
    btfd_config_free(&cfg);
    return 1;
  }
  int v6 = strchr(cfg.listen_host, ':') != NULL;
  BTF_INFO("main", "listening on %s%s%s:%d (state %s, rig %s/%s/%s, preset %s, %s)",
           v6 ? "[" : "", cfg.listen_host, v6 ? "]" : "", port, cfg.state_dir, btf_kv_get(&cfg.rig_kv, "light"),
           btf_kv_get(&cfg.rig_kv, "camera"), btf_kv_get(&cfg.rig_kv, "stage"), cfg.preset,
           cfg.n_tokens ? "bearer tokens required" : "no authentication, loopback only");
  sd_notifyf(0, "READY=1\nSTATUS=idle, listening on %s:%d", cfg.listen_host, port);

  uint64_t wd_usec = 0;
  int wd = cfg.watchdog && sd_watchdog_enabled(0, &wd_usec) > 0 && wd_usec > 0;
  double tick_s = wd ? fmin(1.0, wd_usec / 2e6) : 1.0;
  char last_status[256] = "";
  for (;;) {
    struct timespec ts = {(time_t)tick_s, (long)((tick_s - floor(tick_s)) * 1e9)};
    int sig = sigtimedwait(&sigs, NULL, &ts);
    if (sig == SIGTERM || sig == SIGINT) {
      BTF_INFO("main", "%s: stopping", sig == SIGTERM ? "SIGTERM" : "SIGINT");
      break;
    }
    if (sig == SIGHUP) BTF_INFO("main", "SIGHUP ignored: restart btfd to change settings");
    /* The ping is sent only after the dispatcher's lock and the store
     * answered, so a deadlock in either lets the watchdog fire. */
    btfd_queue_snap_t s;
    btfd_queue_snapshot(queue, &s);
    if (wd && btfd_store_ping(store) == 0) sd_notify(0, "WATCHDOG=1");
    char st[256];
    if (s.running)
      snprintf(st, sizeof st, "scan %s %s: step %d/%d, rig time %.0f s, %.0f s left", s.id,
               btfd_state_name(s.st.state), s.st.steps_done, s.st.steps_total,
               s.st.rig_elapsed_s, s.st.rig_remaining_s);
    else if (s.id[0])
      snprintf(st, sizeof st, "scan %s: %s", s.id, s.phase);
    else
      snprintf(st, sizeof st, "idle");
    if (strcmp(st, last_status)) {
      sd_notifyf(0, "STATUS=%s", st);
      snprintf(last_status, sizeof last_status, "%s", st);
    }
  }
  sd_notify(0, "STOPPING=1\nSTATUS=stopping");
  if (btfd_queue_stop(queue, 5.0)) {
    /* The dispatcher is inside a defaults build that cannot stop sooner:
     * everything acknowledged is in the store already, so leave now. */
    btfd_http_stop(http);
    BTF_INFO("main", "stopped (defaults build abandoned)");
    _exit(0);
  }
  btfd_http_stop(http);
  btfd_http_free(http);
  btfd_store_close(store);
  btfd_config_free(&cfg);
  close(lock_fd);
  BTF_INFO("main", "stopped");
  return 0;
}
