/* bench-modbus — round trips of the Modbus backends (drivers/rig-modbus.c)
 * against btf-emu: a pattern apply of the rig's 198 LEDs and a stage move,
 * on loopback TCP and on an RTU pty pair (socat), medians and p99.
 *
 * usage: bench-modbus [BTF_EMU] [N]   (default: ../tools/emu/btf-emu next to
 *        this program; N = 1000 applies per transport)
 *
 * What is timed. The emulator runs at --time-scale 0, so the device itself
 * takes no time: an apply is the protocol alone (status read, FC15 coils,
 * two FC16 level writes of 123 + 75 registers, the apply command, one
 * sequence poll = 6 transactions), a move is the position read, the FC16
 * target + command and one poll (3 transactions). One single-register read
 * on its own gives the bare transaction time, and the ratio apply / read
 * says how many bare transactions an apply costs. A pty does not emulate
 * the baud rate, so RTU here measures the software path only (on a real
 * 115200 baud line the 198 levels alone take about 35 ms). Last, a timed
 * emulator (--time-scale 0.01) checks that a move's measured rig_s follows
 * the timing model: measured / model ratio.
 */
#include "drivers/modbus-hooks.h"
#include "drivers/rig-private.h"
#include "drivers/rig.h"
#include "model/model.h"

#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <math.h>
#include <modbus.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

static void nap(double s)
{
  struct timespec ts = {(time_t)s, (long)((s - (time_t)s) * 1e9)};
  nanosleep(&ts, NULL);
}

static pid_t spawn(char *const argv[], int quiet)
{
  pid_t pid = fork();
  if (pid == 0) {
    int fd = open("/dev/null", O_WRONLY);
    if (fd >= 0) {
      dup2(fd, 1);
      if (quiet) dup2(fd, 2);
    }
    execv(argv[0], argv);
    _exit(127);
  }
  return pid;
}

static void stop(pid_t pid)
{
  if (pid <= 0) return;
  kill(pid, SIGTERM);
  for (int i = 0; i < 300; i++) {
    if (waitpid(pid, NULL, WNOHANG) == pid) return;
    nap(0.01);
  }
  kill(pid, SIGKILL);
  waitpid(pid, NULL, 0);
}

static int wait_file(const char *p, double s)
{
  for (double t = 0; t < s; t += 0.01) {
    struct stat st;
    if (stat(p, &st) == 0 && st.st_size > 0) return 0;
    nap(0.01);
  }
  return -1;
}

static int cmp_d(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return x < y ? -1 : x > y;
}

typedef struct stats {
  double med_us, p99_us;
} stats_t;

static stats_t summarise(double *t, int n)
{
  qsort(t, (size_t)n, sizeof *t, cmp_d);
  stats_t s = {t[n / 2] * 1e6, t[(int)(0.99 * (n - 1))] * 1e6};
  return s;
}

static char g_dir[256];
static const char *g_emu;

/* Starts btf-emu on tcp (port file) or rtu; returns its pid. */
static pid_t emu_start(const char *tag, const char *rtu, const char *scale, int *port)
{
  char log[400], pf[400];
  snprintf(log, sizeof log, "%s/%s.log", g_dir, tag);
  snprintf(pf, sizeof pf, "%s/%s.port", g_dir, tag);
  char *argv[16];
  int n = 0;
  argv[n++] = (char *)g_emu;
  argv[n++] = "--time-scale";
  argv[n++] = (char *)scale;
  argv[n++] = "--log";
  argv[n++] = log;
  if (rtu) {
    argv[n++] = "--rtu";
    argv[n++] = (char *)rtu;
  } else {
    argv[n++] = "--tcp";
    argv[n++] = "127.0.0.1:0";
    argv[n++] = "--port-file";
    argv[n++] = pf;
  }
  argv[n] = NULL;
  pid_t pid = spawn(argv, 0);
  if (wait_file(rtu ? log : pf, 5)) {
    stop(pid);
    return -1;
  }
  if (!rtu) {
    FILE *f = fopen(pf, "r");
    if (!f || fscanf(f, "%d", port) != 1) {
      if (f) fclose(f);
      stop(pid);
      return -1;
    }
    fclose(f);
  }
  return pid;
}

static int open_role(int stage, const btf_rig_t *rig, const char *uri, void **self)
{
  btf_kv_t kv = {0};
  btf_kv_set(&kv, "modbus.uri", uri);
  btf_kv_set(&kv, "modbus.poll_ms", "1");
  btf_rigdev_cfg_t cfg = {.rig = rig, .kv = &kv};
  btf_error_t err = {0};
  int rc = stage ? btf__modbus_stage_ops.open(self, &cfg, &err)
                 : btf__modbus_light_ops.open(self, &cfg, &err);
  btf_kv_free(&kv);
  if (rc) fprintf(stderr, "bench-modbus: open %s: %s\n", uri, err.msg);
  return rc;
}

/* One transport: applies, bare reads, moves. */
static int run(const char *name, const char *uri, modbus_t *raw, const btf_rig_t *rig, int n)
{
  void *light = NULL, *stage = NULL;
  if (open_role(0, rig, uri, &light) || open_role(1, rig, uri, &stage)) return 1;
  btf_error_t err = {0};
  double *t = malloc((size_t)n * sizeof *t);
  float pat[2][198];
  uint64_t s = 7;
  for (int k = 0; k < 2; k++)
    for (int i = 0; i < 198; i++) {
      s = s * 6364136223846793005ULL + 1442695040888963407ULL;
      pat[k][i] = (s >> 40) % 2 ? (float)((s >> 20) % 65536) / 65535.0f : 0.0f;
    }
  for (int k = 0; k < 20; k++) btf__modbus_light_ops.apply(light, pat[k & 1], 198, k, NULL, &err);
  btf_modbus_counters_t c0, c1;
  btf__modbus_counters(light, &c0);
  for (int k = 0; k < n; k++) {
    double t0 = btf_now_s();
    if (btf__modbus_light_ops.apply(light, pat[k & 1], 198, k, NULL, &err)) {
      fprintf(stderr, "bench-modbus: apply: %s\n", err.msg);
      return 1;
    }
    t[k] = btf_now_s() - t0;
  }
  btf__modbus_counters(light, &c1);
  stats_t ap = summarise(t, n);
  double per = (double)(c1.requests - c0.requests) / n;
  uint16_t r[3];
  modbus_set_slave(raw, 1);
  for (int k = 0; k < n; k++) {
    double t0 = btf_now_s();
    if (modbus_read_input_registers(raw, 1001, 1, r) != 1) {
      fprintf(stderr, "bench-modbus: raw read: %s\n", modbus_strerror(errno));
      return 1;
    }
    t[k] = btf_now_s() - t0;
  }
  stats_t rd = summarise(t, n);
  double rs;
  btf__modbus_stage_ops.home(stage, &rs, &err);
  int nm = n / 5 < 20 ? 20 : n / 5;
  for (int k = 0; k < nm; k++) {
    double t0 = btf_now_s();
    if (btf__modbus_stage_ops.move(stage, k & 1 ? 30 : 0, &rs, &err)) {
      fprintf(stderr, "bench-modbus: move: %s\n", err.msg);
      return 1;
    }
    t[k] = btf_now_s() - t0;
  }
  stats_t mv = summarise(t, nm);
  printf("%-4s  apply (198 LEDs): median %8.1f us  p99 %8.1f us  (%.1f transactions)\n", name,
         ap.med_us, ap.p99_us, per);
  printf("%-4s  bare read:        median %8.1f us  p99 %8.1f us  apply/read %.2f\n", name,
         rd.med_us, rd.p99_us, ap.med_us / rd.med_us);
  printf("%-4s  move 30 deg:      median %8.1f us  p99 %8.1f us  (%d moves)\n", name, mv.med_us,
         mv.p99_us, nm);
  btf__modbus_light_ops.close(light);
  btf__modbus_stage_ops.close(stage);
  free(t);
  return 0;
}

int main(int argc, char **argv)
{
  char self[PATH_MAX], emu[PATH_MAX + 32];
  ssize_t k = readlink("/proc/self/exe", self, sizeof self - 1);
  self[k > 0 ? k : 0] = 0;
  char *slash = strrchr(self, '/');
  if (slash) *slash = 0;
  snprintf(emu, sizeof emu, "%s/../tools/emu/btf-emu", self);
  g_emu = argc > 1 ? argv[1] : getenv("BTF_EMU") ? getenv("BTF_EMU") : emu;
  int n = argc > 2 ? atoi(argv[2]) : 1000;
  if (n < 20) n = 20;
  if (access(g_emu, X_OK)) {
    fprintf(stderr, "bench-modbus: no btf-emu at %s (give its path)\n", g_emu);
    return 2;
  }
  btf_log_set_level("rig", BTF_LOG_WARN);
  const char *tmp = getenv("TMPDIR") ? getenv("TMPDIR") : "/tmp";
  snprintf(g_dir, sizeof g_dir, "%s/bench-modbus-XXXXXX", tmp);
  if (!mkdtemp(g_dir)) return 1;
  btf_rig_t rig = {0};
  btf_error_t err = {0};
  if (btf_rig_preset(&rig, "small", &err)) return 1;
  int rc = 0, port = 0;
  char uri[600];

  pid_t pe = emu_start("tcp", NULL, "0", &port);
  if (pe < 0) return 1;
  snprintf(uri, sizeof uri, "tcp://127.0.0.1:%d", port);
  modbus_t *raw = modbus_new_tcp("127.0.0.1", port);
  modbus_connect(raw);
  printf("bench-modbus: %d applies per transport, btf-emu at time scale 0\n", n);
  rc |= run("tcp", uri, raw, &rig, n);
  modbus_close(raw);
  modbus_free(raw);

  /* Move rig time vs the model: 30 degrees at the built-in timing. */
  stop(pe);
  pe = emu_start("tcp-timed", NULL, "0.01", &port);
  if (pe > 0) {
    snprintf(uri, sizeof uri, "tcp://127.0.0.1:%d", port);
    void *stage = NULL;
    if (!open_role(1, &rig, uri, &stage)) {
      btf_timing_t tim = btf_timing_default();
      double model = (btf_timing_move_s(&tim, 30) + tim.rot_settle_s) * 0.01, rs, ts[10];
      btf__modbus_stage_ops.home(stage, &rs, &err);
      for (int i = 0; i < 10; i++) {
        btf__modbus_stage_ops.move(stage, i & 1 ? 0 : 30, &rs, &err);
        ts[i] = rs;
      }
      qsort(ts, 10, sizeof *ts, cmp_d);
      printf("tcp   timed move 30 deg at scale 0.01: median %.2f ms, model %.2f ms, ratio %.3f\n",
             ts[5] * 1e3, model * 1e3, ts[5] / model);
      btf__modbus_stage_ops.close(stage);
    }
    stop(pe);
  }

  /* RTU over a pty pair. */
  char a[400], b[400], la[500], lb[500];
  snprintf(a, sizeof a, "%s/ttyA", g_dir);
  snprintf(b, sizeof b, "%s/ttyB", g_dir);
  snprintf(la, sizeof la, "pty,raw,echo=0,link=%s", a);
  snprintf(lb, sizeof lb, "pty,raw,echo=0,link=%s", b);
  const char *socat = access("/usr/bin/socat", X_OK) == 0 ? "/usr/bin/socat" : NULL;
  if (!socat) {
    printf("rtu   skipped: socat not found\n");
  } else {
    char *sargv[] = {(char *)socat, "-d", "-d", la, lb, NULL};
    pid_t ps = spawn(sargv, 1);
    int ok = 0;
    for (int i = 0; i < 500 && !ok; i++) {
      ok = access(a, F_OK) == 0 && access(b, F_OK) == 0;
      if (!ok) nap(0.01);
    }
    pe = ok ? emu_start("rtu", b, "0", &port) : -1;
    if (pe > 0) {
      nap(0.05);
      snprintf(uri, sizeof uri, "rtu:%s?baud=115200&parity=N", a);
      /* the bare reads go through the same line, after the backend closed */
      modbus_t *rraw = modbus_new_rtu(a, 115200, 'N', 8, 1);
      if (rraw && modbus_connect(rraw) == 0) {
        rc |= run("rtu", uri, rraw, &rig, n);
        modbus_close(rraw);
      }
      if (rraw) modbus_free(rraw);
      stop(pe);
    }
    stop(ps);
  }
  const char *made[] = {"tcp.log", "tcp.port", "tcp-timed.log", "tcp-timed.port", "rtu.log",
                        "ttyA", "ttyB"};
  for (size_t i = 0; i < sizeof made / sizeof made[0]; i++) {
    char p[600];
    snprintf(p, sizeof p, "%s/%s", g_dir, made[i]);
    unlink(p);
  }
  rmdir(g_dir);
  btf_rig_free(&rig);
  return rc;
}
