/* test-modbus.c — the Modbus dome and turntable backends (rig-modbus.c)
 * against btf-emu over real libmodbus: TCP on loopback and RTU through a
 * socat pty pair. Every check of what reached the device reads the
 * emulator's own event log (patterns, levels, sequence numbers, moves,
 * stops), never the backend's report of itself.
 *
 * usage: test-modbus GROUP BTF_EMU [SOCAT]
 *   keys       bad settings -> BTF_EINVAL naming the key (no emulator)
 *   tcp        patterns, levels, seq, off, timing, stage moves the shorter
 *              way, home, stop mid-move, the composer (camera = sim)
 *   rtu        the same core over RTU, light and stage on one shared line
 *   fault      interlock, over-temperature, over-current, no reply and
 *              recovery, kill + restart (reconnect), stage fault, slow
 *              move, exceptions and bad requests (TCP)
 *   fault-rtu  no reply and recovery, interlock, line noise and wrong
 *              replies (bad CRC, another slave, wrong count) over RTU
 * Exit 77 (skip) when socat is missing for the RTU groups. */
#include "check.h"
#include "drivers/modbus-hooks.h"
#include "emu-util.h"

#include <math.h>
#include <modbus.h>
#include <pthread.h>
#include <sys/socket.h>
#include <netinet/in.h>
#include <arpa/inet.h>

static const char *g_emu, *g_socat;
static char *g_dir;

static uint64_t g_rng = 12345;

/* A random pattern: ~40% dark, ~10% full, the rest anywhere in (0, 1],
 * plus the extremes 1/65535 and just under 1 at fixed LEDs. */
static void rand_drive(float *d, int n)
{
  for (int i = 0; i < n; i++) {
    double u = du_u01(&g_rng);
    d[i] = u < 0.4 ? 0.0f : u < 0.5 ? 1.0f : (float)du_u01(&g_rng);
    if (d[i] == 0 && u >= 0.4) d[i] = 0.5f;
  }
  if (n > 3) {
    d[1] = 1.0f / 65535.0f;
    d[2] = 0.99999f;
  }
}

/* The log's last apply equals drive (coil on iff drive > 0, level =
 * round(drive * 65535) computed here). */
static int apply_matches(const mu_apply_t *a, const float *d, int n)
{
  int lit = 0;
  for (int i = 0; i < n; i++) {
    int want = d[i] > 0 ? (int)lrint((double)d[i] * 65535.0) : -1;
    if (a->level[i] != want) {
      fprintf(stderr, "LED %d: emulator has %d, asked %d (drive %.7g)\n", i, a->level[i], want,
              d[i]);
      return 0;
    }
    lit += want >= 0;
  }
  for (int i = n; i < MU_MAX_LED; i++)
    if (a->level[i] != -1) return 0;
  return a->n == lit;
}

static mu_apply_t g_ap[4096];

static int open_light(const btf_rig_t *rig, const char *const *pairs, void **self,
                      btf_error_t *err)
{
  btf_kv_t kv;
  du_kv(&kv, pairs);
  btf_rigdev_cfg_t cfg = {.rig = rig, .kv = &kv};
  int rc = btf__modbus_light_ops.open(self, &cfg, err);
  btf_kv_free(&kv);
  return rc;
}

static int open_stage(const btf_rig_t *rig, const char *const *pairs, void **self,
                      btf_error_t *err)
{
  btf_kv_t kv;
  du_kv(&kv, pairs);
  btf_rigdev_cfg_t cfg = {.rig = rig, .kv = &kv};
  int rc = btf__modbus_stage_ops.open(self, &cfg, err);
  btf_kv_free(&kv);
  return rc;
}

#define LOPS btf__modbus_light_ops
#define SOPS btf__modbus_stage_ops

/* ---- keys ------------------------------------------------------------------- */

static void expect_einval(const btf_rig_t *rig, int stage, const char *const *pairs,
                          const char *needle)
{
  void *self = NULL;
  btf_error_t err = {0};
  int rc = stage ? open_stage(rig, pairs, &self, &err) : open_light(rig, pairs, &self, &err);
  CHECK_MSG(rc == BTF_EINVAL && strstr(err.msg, needle), "%s: rc %d, '%s'", needle, rc,
            err.msg);
  if (!rc) (stage ? SOPS.close : LOPS.close)(self);
}

static void group_keys(void)
{
  btf_rig_t rig = {0};
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&rig, "tiny", &err) == 0);
  const char *unknown[] = {"modbus.uri=tcp://127.0.0.1:1", "modbus.bogus=1", NULL};
  expect_einval(&rig, 0, unknown, "modbus.bogus");
  expect_einval(&rig, 1, unknown, "modbus.bogus");
  const char *none[] = {"light=modbus", NULL};
  expect_einval(&rig, 0, none, "modbus.uri");
  expect_einval(&rig, 1, none, "modbus.uri");
  const char *uris[][2] = {
      {"modbus.uri=http://127.0.0.1:502", "modbus.uri"},
      {"modbus.uri=tcp://127.0.0.1", "modbus.uri"},
      {"modbus.uri=tcp://127.0.0.1:70000", "modbus.uri"},
      {"modbus.uri=tcp://127.0.0.1:0", "modbus.uri"},
      {"modbus.uri=tcp://:502", "modbus.uri"},
      {"modbus.uri=tcp://[::1502", "modbus.uri"},
      {"modbus.uri=rtu:", "modbus.uri"},
      {"modbus.uri=rtu:/dev/null?baud=fast", "baud=fast"},
      {"modbus.uri=rtu:/dev/null?speed=9600", "speed"},
      {"modbus.uri=rtu:/dev/null?parity=X", "parity=X"},
      {"modbus.uri=rtu:/dev/null?data=9", "data=9"},
      {"modbus.uri=rtu:/dev/null?stop=3", "stop=3"},
      {"modbus.uri=rtu:/dev/null?baud", "baud"},
  };
  for (size_t i = 0; i < sizeof uris / sizeof uris[0]; i++) {
    const char *p[] = {uris[i][0], NULL};
    expect_einval(&rig, 0, p, uris[i][1]);
  }
  const char *vals[][2] = {
      {"modbus.timeout_ms=abc", "modbus.timeout_ms"}, {"modbus.timeout_ms=0", "modbus.timeout_ms"},
      {"modbus.light_unit=0", "modbus.light_unit"}, {"modbus.light_unit=248", "modbus.light_unit"},
      {"modbus.light_unit=1.5", "modbus.light_unit"}, {"modbus.stage_unit=x", "modbus.stage_unit"},
      {"modbus.poll_ms=-1", "modbus.poll_ms"}, {"modbus.apply_timeout_s=nan", "modbus.apply_timeout_s"},
      {"modbus.move_timeout_s=0", "modbus.move_timeout_s"},
      {"modbus.home_timeout_s=1e9", "modbus.home_timeout_s"},
  };
  for (size_t i = 0; i < sizeof vals / sizeof vals[0]; i++) {
    const char *p[] = {"modbus.uri=tcp://127.0.0.1:1", vals[i][0], NULL};
    expect_einval(&rig, 0, p, vals[i][1]);
  }
  /* The stage reads its own URI key and names it. */
  const char *su[] = {"modbus.uri=tcp://127.0.0.1:1", "modbus.stage_uri=udp://x:1", NULL};
  expect_einval(&rig, 1, su, "modbus.stage_uri");
  /* Through the composer: the key reaches the user. */
  btf_rigdev_t *r = NULL;
  const char *comp[] = {"light=modbus", "camera=sim", "stage=sim", "modbus.uri=tcp://127.0.0.1:1",
                        "modbus.timeout=5", NULL};
  int rc = du_open(&rig, comp, &r, &err);
  CHECK_MSG(rc == BTF_EINVAL && strstr(err.msg, "modbus.timeout"), "%d %s", rc, err.msg);
  btf_rigdev_close(r);
  /* Nothing listens on port 1: open fails at once as a device error. */
  void *self = NULL;
  const char *refused[] = {"modbus.uri=tcp://127.0.0.1:1", NULL};
  rc = open_light(&rig, refused, &self, &err);
  CHECK_MSG(rc == BTF_EDEVICE && strstr(err.msg, "127.0.0.1:1"), "%d %s", rc, err.msg);
  /* More LEDs than the dome map holds. */
  btf_rig_params_t p;
  btf_rig_t big = {0};
  CHECK(btf_rig_params_preset(&p, "tiny", &err) == 0);
  p.n_led = 199;
  CHECK(btf_rig_build(&big, &p, &err) == 0);
  rc = open_light(&big, refused, &self, &err);
  CHECK_MSG(rc == BTF_ERANGE && strstr(err.msg, "199"), "%d %s", rc, err.msg);
  btf_rig_free(&big);
  btf_rig_free(&rig);
}

/* ---- patterns (both transports) -------------------------------------------------- */

static void check_patterns(const mu_emu_t *m, void *light, int n_led, int n_pat)
{
  btf_error_t err = {0};
  float d[MU_MAX_LED];
  int before = mu_applies(m, g_ap, 4096);
  unsigned seq0 = before ? g_ap[before - 1].seq : 0;
  for (int k = 0; k < n_pat; k++) {
    rand_drive(d, n_led);
    double rig_s = -1;
    int rc = LOPS.apply(light, d, n_led, k, &rig_s, &err);
    CHECK_MSG(rc == 0, "apply %d: %s", k, err.msg);
    CHECK(rig_s >= 0 && rig_s < 1);
    int n = mu_applies(m, g_ap, 4096);
    CHECK_MSG(n == before + k + 1, "%d applies logged, want %d", n, before + k + 1);
    if (n < 1) return;
    CHECK(apply_matches(&g_ap[n - 1], d, n_led));
    CHECK_MSG(g_ap[n - 1].seq == seq0 + (unsigned)k + 1, "seq %u want %u", g_ap[n - 1].seq,
              seq0 + k + 1);
  }
  btf_light_status_t st;
  CHECK(LOPS.status(light, &st, &err) == 0);
  int n = mu_applies(m, g_ap, 4096);
  CHECK(n > 0 && st.seq == g_ap[n - 1].seq);
  CHECK(st.ready == 1 && !st.interlock_open && !st.over_temp && !st.over_current);
  CHECK(st.temperature_c > 24.9 && st.temperature_c < 45.1);
  /* Off: all coils off, applied (the log shows the empty pattern). */
  CHECK(LOPS.off(light, &err) == 0);
  n = mu_applies(m, g_ap, 4096);
  CHECK(n > 0 && g_ap[n - 1].n == 0);
  /* Bad drive values never reach the device. */
  d[0] = NAN;
  CHECK(LOPS.apply(light, d, n_led, 0, NULL, &err) == BTF_EINVAL && strstr(err.msg, "drive[0]"));
  d[0] = 1.5f;
  CHECK(LOPS.apply(light, d, n_led, 0, NULL, &err) == BTF_EINVAL);
  d[0] = 0;
  CHECK(LOPS.apply(light, d, n_led - 1, 0, NULL, &err) == BTF_EINVAL);
  CHECK(mu_applies(m, g_ap, 4096) == n);
}

/* Moves that check the shorter way round against the emulator's log of
 * the targets (axis millidegrees): after home at 0, 90 -> +90000, 330 ->
 * -30000 (back 120), 30 -> +30000 (forward 60 through 0), 200 -> 200000,
 * 20 -> 380000 (a half turn goes forward). */
static void check_moves(const mu_emu_t *m, void *stage)
{
  btf_error_t err = {0};
  double rs, pos;
  CHECK(SOPS.move(stage, 10, &rs, &err) == BTF_ESTATE); /* not homed */
  CHECK_MSG(SOPS.home(stage, &rs, &err) == 0, "%s", err.msg);
  CHECK(mu_log_count(m, " home-done ") >= 1);
  CHECK(SOPS.position(stage, &pos, &err) == 0 && fabs(pos) < 1e-9);
  const double to[] = {90, 330, 30, 200, 20, -45};
  const double axis[] = {90000, -30000, 30000, 200000, 380000, 315000};
  for (int i = 0; i < 6; i++) {
    int rc = SOPS.move(stage, to[i], &rs, &err);
    CHECK_MSG(rc == 0, "move %g: %s", to[i], err.msg);
    CHECK_NEAR(mu_last_value(m, " move ", "to="), axis[i], 0);
    CHECK_NEAR(mu_last_value(m, " move-done ", "at="), axis[i], 0);
    CHECK(SOPS.position(stage, &pos, &err) == 0);
    double want = fmod(to[i] + 360, 360);
    CHECK_MSG(fabs(pos - want) <= 0.01, "at %g want %g", pos, want);
  }
  /* Already there: no move command is sent. */
  int moves = mu_log_count(m, " move ");
  CHECK(SOPS.move(stage, 315, &rs, &err) == 0);
  CHECK(mu_log_count(m, " move ") == moves);
}

/* ---- tcp ----------------------------------------------------------------------
 * Timed checks bound from below by the model (the op waited for the
 * device) and from above by the model plus 0.5 s of slack for a loaded
 * machine (the wait is bounded, not open-ended). */

typedef struct canceller {
  btf_rigdev_t *r;
  double after_s;
} canceller_t;

static void *cancel_main(void *p)
{
  canceller_t *c = p;
  mu_sleep(c->after_s);
  btf_rigdev_cancel(c->r, 1);
  return NULL;
}

static void group_tcp(void)
{
  btf_rig_t small = {0}, tiny = {0};
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&small, "small", &err) == 0);
  CHECK(btf_rig_preset(&tiny, "tiny", &err) == 0);
  mu_emu_t m;
  const char *fast[] = {"--time-scale", "0", NULL};
  if (mu_emu_start(&m, g_emu, g_dir, "tcp", 0, NULL, fast)) {
    CHECK(0);
    return;
  }
  char uri[128];
  snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
  const char *kv[] = {uri, "modbus.timeout_ms=300", NULL};
  void *light = NULL, *stage = NULL;
  CHECK_MSG(open_light(&small, kv, &light, &err) == 0, "%s", err.msg);
  if (light) {
    check_patterns(&m, light, 198, 25);
    LOPS.close(light);
  }
  CHECK_MSG(open_stage(&small, kv, &stage, &err) == 0, "%s", err.msg);
  if (stage) {
    check_moves(&m, stage);
    SOPS.close(stage);
  }
  mu_stop(m.pid);

  /* Timing from the rig spec at time scale 0.02: an apply returns at the
   * latch, led_switch_s = 0.05 s rig -> 1 ms; the ready bit comes back
   * led_settle_s = 1.5 s rig -> 30 ms after it; a 90-degree move 9 + 1 s
   * trapezoid + 1 s settle = 11 s -> 220 ms; homing 30 s -> 0.6 s. */
  const char *timed[] = {"--time-scale", "0.02", "--rig", "small", NULL};
  if (mu_emu_start(&m, g_emu, g_dir, "tcp-timed", 0, NULL, timed)) {
    CHECK(0);
    return;
  }
  snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
  btf_rigdev_t *r = NULL;
  const char *comp[] = {"light=modbus", "stage=modbus", "camera=sim", uri, "sim.time_scale=0",
                        "modbus.poll_ms=1", NULL};
  int rc = du_open(&tiny, comp, &r, &err);
  CHECK_MSG(rc == 0, "composer: %s", err.msg);
  if (r) {
    void *ls, *ss;
    const btf_light_ops_t *lo = btf_rigdev_light(r, &ls);
    const btf_stage_ops_t *so = btf_rigdev_stage(r, &ss);
    CHECK(lo == &LOPS && so == &SOPS);
    float d[24];
    rand_drive(d, 24);
    double rs = 0, rw = 0;
    double t_ap = btf_now_s();
    CHECK_MSG(lo->apply(ls, d, 24, 0, &rs, &err) == 0, "%s", err.msg);
    CHECK_MSG(rs >= 0.001 && rs < 0.001 + 0.5, "apply rig_s %g", rs);
    /* Latched (sequence advanced) but settling: not ready, unless this
     * process was descheduled past the 30 ms settle. */
    btf_light_status_t lst;
    CHECK(lo->status(ls, &lst, &err) == 0 && lst.seq == 1);
    CHECK_MSG(!lst.ready || btf_now_s() - t_ap > 0.030, "ready %g s after the apply",
              btf_now_s() - t_ap);
    CHECK(lo->wait_ready(ls, &rw, &err) == 0);
    CHECK_MSG(rs + rw >= 0.030 && rw < 0.030 + 0.5, "apply %g s + wait_ready %g s", rs, rw);
    CHECK(mu_wait_log(&m, " settled seq=1", 1, 1.0) == 0);
    CHECK_NEAR(mu_last_value(&m, " settled ", "seq="), 1, 0);
    int n = mu_applies(&m, g_ap, 4096);
    CHECK(n == 1 && apply_matches(&g_ap[0], d, 24));
    /* The settle runs on while the stage homes: after the 0.6 s home
     * there is nothing left to wait for. */
    rand_drive(d, 24);
    CHECK_MSG(lo->apply(ls, d, 24, 1, &rs, &err) == 0, "%s", err.msg);
    CHECK_MSG(so->home(ss, &rs, &err) == 0, "%s", err.msg);
    CHECK_MSG(rs >= 0.6 && rs < 0.6 + 0.5, "home rig_s %g", rs);
    CHECK(lo->wait_ready(ls, &rw, &err) == 0);
    CHECK_MSG(rw < 0.020, "wait_ready after the home %g s (the settle was 30 ms)", rw);
    CHECK_MSG(so->move(ss, 90, &rs, &err) == 0, "%s", err.msg);
    CHECK_MSG(rs >= 0.22 && rs < 0.22 + 0.5, "move rig_s %g", rs);
    /* One bus for both roles (same URI): the counters are one. */
    btf_modbus_counters_t a, b;
    CHECK(btf__modbus_counters(ls, &a) == 0 && btf__modbus_counters(ss, &b) == 0);
    CHECK(a.requests == b.requests && a.requests > 5);
    CHECK(mu_log_count(&m, " connect ") == 1);
    /* Stop mid-move, as the executor does: cancel, then stop. 90 -> 270
     * is 180 degrees: 18 + 1 + 1 s = 20 s rig -> 0.4 s. */
    canceller_t c = {r, 0.1};
    pthread_t th;
    pthread_create(&th, NULL, cancel_main, &c);
    rc = so->move(ss, 270, &rs, &err);
    pthread_join(th, NULL);
    CHECK_MSG(rc == BTF_ECANCELED, "%d %s", rc, err.msg);
    CHECK_MSG(so->stop(ss, &err) == 0, "stop while cancelled: %s", err.msg);
    btf_rigdev_cancel(r, 0);
    double pos;
    CHECK(so->position(ss, &pos, &err) == 0);
    CHECK_MSG(pos > 90.5 && pos < 269.5, "stopped at %g", pos);
    CHECK_NEAR(mu_last_value(&m, " stop ", "at="), pos * 1000, 1.5e-3 / pos);
    mu_sleep(0.05);
    double pos2;
    CHECK(so->position(ss, &pos2, &err) == 0 && pos2 == pos);
    /* While cancelled, an apply's wait gives up (BTF_ECANCELED), but
     * turning the LEDs off always finishes: the executor calls off after
     * a cancel. */
    btf_rigdev_cancel(r, 1);
    rand_drive(d, 24);
    CHECK(lo->apply(ls, d, 24, 2, &rs, &err) == BTF_ECANCELED);
    mu_sleep(0.1); /* that apply still lights (1 ms): the dome does not know */
    int na = mu_applies(&m, g_ap, 4096);
    CHECK(lo->off(ls, &err) == 0);
    CHECK(mu_applies(&m, g_ap, 4096) == na + 1 && g_ap[na].n == 0);
    btf_rigdev_cancel(r, 0);
    /* From where it stopped, on to 270. */
    CHECK_MSG(so->move(ss, 270, &rs, &err) == 0, "%s", err.msg);
    CHECK_NEAR(mu_last_value(&m, " move-done ", "at="), 270000, 0);
    btf_rigdev_close(r);
  }
  mu_stop(m.pid);
  btf_rig_free(&small);
  btf_rig_free(&tiny);
}

/* ---- rtu ----------------------------------------------------------------------- */

static void group_rtu(void)
{
  btf_rig_t small = {0};
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&small, "small", &err) == 0);
  char a[600], b[600];
  pid_t sp = mu_socat(g_socat, g_dir, a, b, sizeof a);
  CHECK(sp > 0);
  if (sp <= 0) return;
  mu_emu_t m;
  const char *extra[] = {"--time-scale", "0", "--baud", "115200", "--parity", "N", NULL};
  if (mu_emu_start(&m, g_emu, g_dir, "rtu", -1, b, extra)) {
    CHECK(0);
    mu_stop(sp);
    return;
  }
  char uri[800];
  snprintf(uri, sizeof uri, "modbus.uri=rtu:%s?baud=115200&parity=N&data=8&stop=1", a);
  btf_rigdev_t *r = NULL;
  const char *comp[] = {"light=modbus", "stage=modbus", "camera=sim", uri, "sim.time_scale=0",
                        "modbus.timeout_ms=300", NULL};
  int rc = du_open(&small, comp, &r, &err);
  CHECK_MSG(rc == 0, "composer over RTU: %s", err.msg);
  if (r) {
    void *ls, *ss;
    btf_rigdev_light(r, &ls);
    btf_rigdev_stage(r, &ss);
    check_patterns(&m, ls, 198, 15);
    check_moves(&m, ss);
    btf_modbus_counters_t ca, cb;
    CHECK(btf__modbus_counters(ls, &ca) == 0 && btf__modbus_counters(ss, &cb) == 0);
    CHECK(ca.requests == cb.requests && ca.timeouts == 0 && ca.bad_replies == 0);
    btf_rigdev_close(r);
  }
  /* A unit that is not on the line: silence, so a timeout at open. */
  const char *wrong[] = {uri, "modbus.light_unit=9", "modbus.timeout_ms=100", NULL};
  void *self = NULL;
  rc = open_light(&small, wrong, &self, &err);
  CHECK_MSG(rc == BTF_ETIMEDOUT && strstr(err.msg, "unit 9"), "%d %s", rc, err.msg);
  mu_stop(m.pid);
  mu_stop(sp);
  btf_rig_free(&small);
}

/* ---- faults --------------------------------------------------------------------- */

static void fault_estate(const char *uri, const mu_emu_t *m, const btf_rig_t *rig,
                         const char *reason, const char *clear, const char *clear_log)
{
  const char *kv[] = {uri, "modbus.timeout_ms=300", NULL};
  void *light = NULL;
  btf_error_t err = {0};
  CHECK_MSG(open_light(rig, kv, &light, &err) == 0, "%s", err.msg);
  if (!light) return;
  float d[24];
  for (int k = 0; k < 2; k++) {
    rand_drive(d, 24);
    CHECK_MSG(LOPS.apply(light, d, 24, k, NULL, &err) == 0, "%s", err.msg);
  }
  int n = mu_applies(m, g_ap, 4096);
  CHECK(n == 2 && g_ap[1].n > 0);
  /* Apply 3 meets the fault. */
  rand_drive(d, 24);
  int rc = LOPS.apply(light, d, 24, 2, NULL, &err);
  CHECK_MSG(rc == BTF_ESTATE && strstr(err.msg, reason) && strstr(err.msg, "LEDs turned off"),
            "%d %s", rc, err.msg);
  n = mu_applies(m, g_ap, 4096);
  CHECK_MSG(n == 3 && g_ap[2].n == 0, "%d applies, last n %d", n, n ? g_ap[n - 1].n : -1);
  CHECK(mu_log_count(m, " refuse apply=3 ") == 1);
  btf_light_status_t st;
  CHECK(LOPS.status(light, &st, &err) == 0 && !st.ready);
  if (strstr(reason, "interlock")) CHECK(st.interlock_open);
  if (strstr(reason, "temperature")) CHECK(st.over_temp && fabs(st.temperature_c - 85) < 1e-9);
  /* Still faulted: refused again before anything is staged. */
  rc = LOPS.apply(light, d, 24, 3, NULL, &err);
  CHECK(rc == BTF_ESTATE && strstr(err.msg, reason));
  CHECK(mu_applies(m, g_ap, 4096) == 4 && g_ap[3].n == 0);
  CHECK(mu_ctl(m, clear, clear_log) == 0);
  rc = LOPS.apply(light, d, 24, 4, NULL, &err);
  CHECK_MSG(rc == 0, "after clearing: %s", err.msg);
  n = mu_applies(m, g_ap, 4096);
  CHECK(n == 5 && apply_matches(&g_ap[4], d, 24));
  LOPS.close(light);
}

static void fault_mute(const char *uri, const mu_emu_t *m, const btf_rig_t *rig, int via_signal)
{
  const char *kv[] = {uri, "modbus.timeout_ms=200", NULL};
  void *light = NULL;
  btf_error_t err = {0};
  CHECK_MSG(open_light(rig, kv, &light, &err) == 0, "%s", err.msg);
  if (!light) return;
  float d[24];
  rand_drive(d, 24);
  CHECK_MSG(LOPS.apply(light, d, 24, 0, NULL, &err) == 0, "%s", err.msg);
  /* The emulator goes silent at apply 2 (the command itself). */
  for (int k = 0; k < 2; k++) {
    double t0 = btf_now_s();
    int rc = LOPS.apply(light, d, 24, 1, NULL, &err);
    double el = btf_now_s() - t0;
    CHECK_MSG(rc == BTF_ETIMEDOUT && strstr(err.msg, "no answer"), "%d %s", rc, err.msg);
    CHECK_MSG(el >= 0.19 && el < 0.2 + 0.5, "timed out after %g s (bound 0.2 s)", el);
  }
  CHECK(mu_log_count(m, " mute ") == 1);
  btf_modbus_counters_t c;
  CHECK(btf__modbus_counters(light, &c) == 0 && c.timeouts == 2);
  if (via_signal) {
    int before = mu_log_count(m, " unmute ");
    kill(m->pid, SIGUSR2);
    CHECK(mu_wait_log(m, " unmute ", before + 1, 3) == 0);
  } else {
    CHECK(mu_ctl(m, "reply on", " unmute ") == 0);
  }
  rand_drive(d, 24);
  int rc = LOPS.apply(light, d, 24, 2, NULL, &err);
  CHECK_MSG(rc == 0, "after the emulator answers again: %s", err.msg);
  int n = mu_applies(m, g_ap, 4096);
  CHECK(n == 2 && apply_matches(&g_ap[1], d, 24));
  LOPS.close(light);
}

static int raw_connect(int port)
{
  int s = socket(AF_INET, SOCK_STREAM, 0);
  struct sockaddr_in sa = {0};
  sa.sin_family = AF_INET;
  sa.sin_port = htons((uint16_t)port);
  inet_pton(AF_INET, "127.0.0.1", &sa.sin_addr);
  if (connect(s, (struct sockaddr *)&sa, sizeof sa)) {
    close(s);
    return -1;
  }
  return s;
}

static void group_fault(void)
{
  btf_rig_t tiny = {0};
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&tiny, "tiny", &err) == 0);
  mu_emu_t m;
  char uri[128];
  float d[24];

  /* Interlock opening at apply 3; cleared through the FIFO. */
  const char *ilk[] = {"--time-scale", "0", "--interlock-at-apply", "3", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "ilk", 0, NULL, ilk)) {
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    fault_estate(uri, &m, &tiny, "interlock open", "interlock closed", " interlock closed");
    /* SIGUSR1 toggles it at run time; the controller cuts lit LEDs itself. */
    kill(m.pid, SIGUSR1);
    CHECK(mu_wait_log(&m, " interlock open", 2, 3) == 0);
    CHECK(mu_log_count(&m, " safety-off ") == 2); /* apply 3 cut the lit LEDs too */
    const char *kv[] = {uri, NULL};
    void *light = NULL;
    CHECK(open_light(&tiny, kv, &light, &err) == 0);
    if (light) {
      rand_drive(d, 24);
      CHECK(LOPS.apply(light, d, 24, 0, NULL, &err) == BTF_ESTATE &&
            strstr(err.msg, "interlock open"));
      kill(m.pid, SIGUSR1);
      CHECK(mu_wait_log(&m, " interlock closed", 2, 3) == 0);
      CHECK(LOPS.apply(light, d, 24, 0, NULL, &err) == 0);
      LOPS.close(light);
    }
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }

  /* Over-temperature at apply 3. */
  const char *hot[] = {"--time-scale", "0", "--overtemp-at-apply", "3", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "hot", 0, NULL, hot)) {
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    fault_estate(uri, &m, &tiny, "over-temperature (85.0 degC)", "overtemp off", " overtemp off");
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }

  /* Over-current at apply 3. */
  const char *amp[] = {"--time-scale", "0", "--overcurrent-at-apply", "3", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "amp", 0, NULL, amp)) {
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    fault_estate(uri, &m, &tiny, "over-current", "overcurrent off", " overcurrent off");
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }

  /* The interlock opens while a latched pattern settles (small rig at
   * time scale 0.2: a 0.3 s settle): wait_ready sees the fault, turns the
   * LEDs off and says why; the pattern never settles. Closed again, an
   * apply and its wait go through. */
  const char *slow[] = {"--time-scale", "0.2", "--rig", "small", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "settle", 0, NULL, slow)) {
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    const char *kv[] = {uri, "modbus.poll_ms=2", NULL};
    void *light = NULL;
    btf_rig_t small = {0};
    CHECK(btf_rig_preset(&small, "small", &err) == 0);
    CHECK_MSG(open_light(&small, kv, &light, &err) == 0, "%s", err.msg);
    if (light) {
      float ds[198];
      rand_drive(ds, 198);
      double rs = 0, rw = 0;
      CHECK_MSG(LOPS.apply(light, ds, 198, 0, &rs, &err) == 0, "%s", err.msg);
      CHECK(mu_ctl(&m, "interlock open", " interlock open") == 0);
      int rc = LOPS.wait_ready(light, &rw, &err);
      CHECK_MSG(rc == BTF_ESTATE && strstr(err.msg, "interlock open") &&
                    strstr(err.msg, "LEDs turned off"),
                "%d %s", rc, err.msg);
      CHECK(mu_log_count(&m, " settled seq=1\n") == 0);
      CHECK(mu_log_count(&m, " safety-off reason=interlock") == 1);
      CHECK(mu_ctl(&m, "interlock closed", " interlock closed") == 0);
      CHECK_MSG(LOPS.apply(light, ds, 198, 1, &rs, &err) == 0, "%s", err.msg);
      CHECK_MSG(LOPS.wait_ready(light, &rw, &err) == 0, "%s", err.msg);
      CHECK_MSG(rs + rw >= 0.30 && rs + rw < 0.30 + 0.5, "apply %g + wait_ready %g s", rs, rw);
      /* The off pattern in between latched as seq 2. */
      int na = mu_applies(&m, g_ap, 4096);
      CHECK(na == 3 && g_ap[1].n == 0 && apply_matches(&g_ap[2], ds, 198));
      CHECK(na == 3 && mu_last_value(&m, " settled ", "seq=") == g_ap[2].seq);
      CHECK(mu_log_count(&m, " settled seq=1\n") == 0);
      LOPS.close(light);
    }
    btf_rig_free(&small);
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }

  /* No reply from apply 2 on: BTF_ETIMEDOUT within the bound, recovery
   * once it answers again (SIGUSR2). */
  const char *mute[] = {"--time-scale", "0", "--mute-at-apply", "2", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "mute", 0, NULL, mute)) {
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    fault_mute(uri, &m, &tiny, 1);
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }

  /* Killed and restarted on the same port: the link drops (BTF_ETIMEDOUT),
   * reconnecting fails while it is down, then one reconnect. */
  const char *fast[] = {"--time-scale", "0", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "crash", 0, NULL, fast)) {
    int port = m.port;
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", port);
    const char *kv[] = {uri, "modbus.timeout_ms=300", NULL};
    void *light = NULL;
    CHECK(open_light(&tiny, kv, &light, &err) == 0);
    if (light) {
      rand_drive(d, 24);
      CHECK(LOPS.apply(light, d, 24, 0, NULL, &err) == 0);
      mu_kill(m.pid);
      int rc = LOPS.apply(light, d, 24, 1, NULL, &err);
      CHECK_MSG(rc == BTF_ETIMEDOUT && strstr(err.msg, "link lost"), "%d %s", rc, err.msg);
      rc = LOPS.apply(light, d, 24, 1, NULL, &err);
      CHECK_MSG(rc == BTF_ETIMEDOUT && strstr(err.msg, "reconnect failed"), "%d %s", rc,
                err.msg);
      if (!mu_emu_start(&m, g_emu, g_dir, "crash2", port, NULL, fast)) {
        rand_drive(d, 24);
        rc = LOPS.apply(light, d, 24, 2, NULL, &err);
        CHECK_MSG(rc == 0, "after the restart: %s", err.msg);
        int n = mu_applies(&m, g_ap, 4096);
        CHECK(n == 1 && apply_matches(&g_ap[0], d, 24));
        btf_modbus_counters_t c;
        CHECK(btf__modbus_counters(light, &c) == 0 && c.reconnects == 1);
        mu_stop(m.pid);
      } else {
        CHECK(0);
      }
      LOPS.close(light);
    }
  } else {
    CHECK(0);
  }

  /* Turntable: fault half way through move 2; slow move 4 past the move
   * timeout (the backend stops the table); homing clears the fault. */
  const char *tf[] = {"--time-scale", "0.01", "--stage-fault-at-move", "2", "--slow-move-at",
                      "4", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "table", 0, NULL, tf)) {
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    const char *kv[] = {uri, "modbus.move_timeout_s=0.3", "modbus.poll_ms=1", NULL};
    void *stage = NULL;
    CHECK(open_stage(&tiny, kv, &stage, &err) == 0);
    if (stage) {
      double rs;
      CHECK(SOPS.home(stage, &rs, &err) == 0);
      CHECK(SOPS.move(stage, 90, &rs, &err) == 0);
      int rc = SOPS.move(stage, 180, &rs, &err);
      CHECK_MSG(rc == BTF_EDEVICE && strstr(err.msg, "fault"), "%d %s", rc, err.msg);
      CHECK(mu_log_count(&m, " stage-fault at=") == 1);
      rc = SOPS.move(stage, 180, &rs, &err);
      CHECK_MSG(rc == BTF_EDEVICE && strstr(err.msg, "fault"), "%d %s", rc, err.msg);
      CHECK(SOPS.home(stage, &rs, &err) == 0);
      CHECK(SOPS.move(stage, 90, &rs, &err) == 0);   /* move 3 */
      double t0 = btf_now_s();
      rc = SOPS.move(stage, 0, &rs, &err);           /* move 4: 10x 0.11 s */
      double el = btf_now_s() - t0;
      CHECK_MSG(rc == BTF_ETIMEDOUT && el >= 0.3 && el < 0.3 + 0.5, "%d after %g s: %s", rc, el, err.msg);
      CHECK(mu_log_count(&m, " stop at=") == 1);
      CHECK_MSG(SOPS.move(stage, 0, &rs, &err) == 0, "%s", err.msg);
      CHECK_NEAR(mu_last_value(&m, " move-done ", "at="), 0, 0);
      SOPS.close(stage);
    }
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }

  /* Exceptions and bad requests: the emulator answers and survives. */
  const char *few[] = {"--time-scale", "0", "--leds", "16", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "bad", 0, NULL, few)) {
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    const char *kv[] = {uri, NULL};
    void *self = NULL;
    int rc = open_light(&tiny, kv, &self, &err); /* 24 LEDs on a 16-LED dome */
    CHECK_MSG(rc == BTF_EDEVICE && strstr(err.msg, "exception 2"), "%d %s", rc, err.msg);
    const char *unit[] = {uri, "modbus.stage_unit=7", NULL};
    rc = open_stage(&tiny, unit, &self, &err);
    CHECK_MSG(rc == BTF_EDEVICE && strstr(err.msg, "exception 11"), "%d %s", rc, err.msg);
    modbus_t *ctx = modbus_new_tcp("127.0.0.1", m.port);
    CHECK(ctx && modbus_connect(ctx) == 0);
    if (ctx) {
      uint16_t r[8];
      uint8_t bits[8];
      modbus_set_slave(ctx, 1);
      CHECK(modbus_read_registers(ctx, 500, 1, r) == -1 && errno == EMBXILADD);
      CHECK(modbus_read_registers(ctx, 15, 2, r) == -1 && errno == EMBXILADD);
      CHECK(modbus_write_register(ctx, 1000, 2) == -1 && errno == EMBXILVAL);
      CHECK(modbus_read_input_bits(ctx, 0, 1, bits) == -1 && errno == EMBXILFUN);
      CHECK(modbus_read_input_registers(ctx, 1000, 4, r) == -1 && errno == EMBXILADD);
      CHECK(modbus_read_input_registers(ctx, 1001, 3, r) == 3 && (r[1] & 1));
      modbus_set_slave(ctx, 2);
      CHECK(modbus_write_register(ctx, 2, 7) == -1 && errno == EMBXILVAL);
      CHECK(modbus_read_bits(ctx, 0, 1, bits) == -1 && errno == EMBXILFUN);
      CHECK(modbus_write_register(ctx, 2, 2) == 1); /* home: instant at scale 0 */
      modbus_close(ctx);
      modbus_free(ctx);
    }
    /* Random well-framed requests (any function, address, count, byte
     * count, unit): every one is answered, normally or with an exception,
     * never with silence, and the emulator lives. */
    modbus_t *fz = modbus_new_tcp("127.0.0.1", m.port);
    CHECK(fz && modbus_connect(fz) == 0);
    if (fz) {
      modbus_set_response_timeout(fz, 1, 0);
      static const int fcs[] = {1, 2, 3, 4, 5, 6, 7, 8, 11, 15, 16, 17, 22, 23, 43, 0, 99, 127};
      static const int addrs[] = {0, 1, 2, 3, 15, 16, 197, 198, 999, 1000, 1001, 1003, 1004,
                                  65535};
      int silent = 0, answered = 0;
      for (int k = 0; k < 600; k++) {
        uint8_t q[300];
        int n = 0;
        uint64_t x = du_lcg(&g_rng);
        int fc = fcs[x % 18];
        q[n++] = (uint8_t)(x >> 8) % 4; /* units 0..3 */
        q[n++] = (uint8_t)fc;
        int addr = addrs[(x >> 16) % 14], nb = (int)((x >> 24) % 300);
        if (fc <= 6) {
          q[n++] = (uint8_t)(addr >> 8), q[n++] = (uint8_t)addr;
          q[n++] = (uint8_t)(nb >> 8), q[n++] = (uint8_t)nb;
        } else if (fc == 15 || fc == 16 || fc == 23) {
          int extra = fc == 23 ? 4 : 0;
          q[n++] = (uint8_t)(addr >> 8), q[n++] = (uint8_t)addr;
          q[n++] = (uint8_t)(nb >> 8), q[n++] = (uint8_t)nb;
          for (int i = 0; i < extra; i++) q[n++] = (uint8_t)du_lcg(&g_rng);
          int bc = (int)((x >> 40) % 200);
          q[n++] = (uint8_t)bc;
          for (int i = 0; i < bc; i++) q[n++] = (uint8_t)du_lcg(&g_rng);
        } else if (fc == 22) {
          for (int i = 0; i < 6; i++) q[n++] = (uint8_t)du_lcg(&g_rng);
        }
        uint8_t rsp[MODBUS_TCP_MAX_ADU_LENGTH];
        if (modbus_send_raw_request(fz, q, n) < 0) {
          silent++;
          break;
        }
        int rc = modbus_receive_confirmation(fz, rsp);
        if (rc < 0 && errno == ETIMEDOUT) silent++;
        else answered++;
      }
      CHECK_MSG(silent == 0 && answered == 600, "%d answered, %d silent", answered, silent);
      modbus_close(fz);
      modbus_free(fz);
    }
    CHECK(kill(m.pid, 0) == 0);
    /* Garbage on a raw socket: that client is dropped, others carry on. */
    int s = raw_connect(m.port);
    CHECK(s >= 0);
    if (s >= 0) {
      uint8_t junk[64];
      for (int i = 0; i < 64; i++) junk[i] = (uint8_t)(i * 37 + 11);
      junk[7] = 0x10; /* FC16 with a byte count past the frame */
      CHECK(write(s, junk, sizeof junk) == (ssize_t)sizeof junk);
      mu_sleep(0.3);
      close(s);
    }
    CHECK(kill(m.pid, 0) == 0);
    const char *kv16[] = {uri, NULL};
    btf_rig_params_t p;
    btf_rig_t r16 = {0};
    CHECK(btf_rig_params_preset(&p, "tiny", &err) == 0);
    p.n_led = 16;
    CHECK(btf_rig_build(&r16, &p, &err) == 0);
    CHECK_MSG(open_light(&r16, kv16, &self, &err) == 0, "%s", err.msg);
    if (self) {
      float d16[16];
      rand_drive(d16, 16);
      CHECK(LOPS.apply(self, d16, 16, 0, NULL, &err) == 0);
      int n = mu_applies(&m, g_ap, 4096);
      CHECK(n == 1 && apply_matches(&g_ap[0], d16, 16));
      LOPS.close(self);
    }
    btf_rig_free(&r16);
    mu_stop(m.pid);
    CHECK(mu_log_count(&m, " exit") == 1);
  } else {
    CHECK(0);
  }
  btf_rig_free(&tiny);
}

/* A wrong peer on the RTU line (no emulator): it answers the open's first
 * request (FC1, coils 0..23 of unit 1) with a reply that is wrong in one
 * way. CRC-16 computed here, independently of libmodbus. */
typedef struct liar {
  const char *path;
  int mode;                    /* 0 bad CRC, 1 another slave, 2 wrong byte count */
} liar_t;

static uint16_t t_crc16(const uint8_t *p, int n)
{
  uint16_t c = 0xFFFF;
  for (int i = 0; i < n; i++) {
    c ^= p[i];
    for (int b = 0; b < 8; b++) c = (c & 1) ? (uint16_t)((c >> 1) ^ 0xA001) : (uint16_t)(c >> 1);
  }
  return c;
}

static void *liar_main(void *p)
{
  liar_t *l = p;
  int fd = open(l->path, O_RDWR | O_NOCTTY);
  if (fd < 0) return NULL;
  uint8_t q[8];
  int got = 0;
  double t0 = btf_now_s();
  while (got < 8 && btf_now_s() - t0 < 3) {
    ssize_t k = read(fd, q + got, (size_t)(8 - got));
    if (k > 0) got += (int)k;
  }
  if (got == 8) {
    uint8_t r[8] = {l->mode == 1 ? 5 : 1, 1, l->mode == 2 ? 1 : 3, 0, 0, 0};
    int n = l->mode == 2 ? 4 : 6;
    uint16_t c = t_crc16(r, n);
    if (l->mode == 0) c ^= 0x5a5a;
    r[n] = (uint8_t)(c & 0xff);
    r[n + 1] = (uint8_t)(c >> 8);
    if (write(fd, r, (size_t)n + 2) < 0) {
    }
  }
  mu_sleep(0.2);
  close(fd);
  return NULL;
}

static void group_fault_rtu(void)
{
  btf_rig_t tiny = {0};
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&tiny, "tiny", &err) == 0);
  char a[600], b[600];
  pid_t sp = mu_socat(g_socat, g_dir, a, b, sizeof a);
  CHECK(sp > 0);
  if (sp <= 0) return;
  /* Wrong replies are device errors naming the fault, never a hang. */
  for (int mode = 0; mode < 3; mode++) {
    liar_t l = {b, mode};
    pthread_t th;
    pthread_create(&th, NULL, liar_main, &l);
    mu_sleep(0.05);
    char uri[800];
    snprintf(uri, sizeof uri, "modbus.uri=rtu:%s", a);
    const char *kv[] = {uri, "modbus.timeout_ms=300", NULL};
    void *self = NULL;
    btf_error_t e2 = {0};
    int rc = open_light(&tiny, kv, &self, &e2);
    CHECK_MSG(rc == BTF_EDEVICE && strstr(e2.msg, "bad reply"), "mode %d: %d %s", mode, rc,
              e2.msg);
    if (!rc) LOPS.close(self);
    pthread_join(th, NULL);
  }
  mu_emu_t m;
  const char *extra[] = {"--time-scale", "0", "--mute-at-apply", "2", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "rtu-mute", -1, b, extra)) {
    char uri[800];
    snprintf(uri, sizeof uri, "modbus.uri=rtu:%s", a);
    fault_mute(uri, &m, &tiny, 0);
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }
  /* Interlock over RTU too: the reason travels the same. */
  const char *ilk[] = {"--time-scale", "0", "--interlock-at-apply", "3", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "rtu-ilk", -1, b, ilk)) {
    char uri[800];
    snprintf(uri, sizeof uri, "modbus.uri=rtu:%s", a);
    fault_estate(uri, &m, &tiny, "interlock open", "interlock closed", " interlock closed");
    /* Line noise: junk frames (bad CRC, a byte count past the end) are
     * dropped without a reply; the emulator lives and answers the next
     * request once the line is quiet. */
    int fd = open(a, O_WRONLY | O_NOCTTY);
    CHECK(fd >= 0);
    if (fd >= 0) {
      uint8_t junk[40];
      for (int i = 0; i < 40; i++) junk[i] = (uint8_t)(i * 53 + 7);
      junk[0] = 1;
      junk[1] = 0x10;
      CHECK(write(fd, junk, sizeof junk) == (ssize_t)sizeof junk);
      close(fd);
    }
    mu_sleep(0.3);
    CHECK(kill(m.pid, 0) == 0);
    const char *kv[] = {uri, "modbus.timeout_ms=300", NULL};
    void *light = NULL;
    CHECK_MSG(open_light(&tiny, kv, &light, &err) == 0, "after line noise: %s", err.msg);
    if (light) {
      float d[24];
      rand_drive(d, 24);
      int n0 = mu_applies(&m, g_ap, 4096);
      CHECK(LOPS.apply(light, d, 24, 9, NULL, &err) == 0);
      int n = mu_applies(&m, g_ap, 4096);
      CHECK(n == n0 + 1 && apply_matches(&g_ap[n - 1], d, 24));
      LOPS.close(light);
    }
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }
  mu_stop(sp);
  btf_rig_free(&tiny);
}

/* Exceptions 6 (busy) and 5 (acknowledge) are temporary: the request is
 * sent again, with backoff, within modbus.busy_s; the emulator's log
 * counts what it refused, independently of the driver's counter. Past
 * the budget the op is a timeout (the executor retries it), never the
 * fatal device error other exceptions are. */
static void group_busy(void)
{
  btf_rig_t tiny = {0};
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&tiny, "tiny", &err) == 0);
  float d[24];
  for (int code = 6; code >= 5; code--) {
    mu_emu_t m;
    char uri[128], cs[8];
    snprintf(cs, sizeof cs, "%d", code);
    /* request 7: past open's probe, inside the first apply */
    const char *busy[] = {"--time-scale", "0", "--busy-at-request", "7", "--busy-count", "3",
                          "--busy-code", cs, NULL};
    if (mu_emu_start(&m, g_emu, g_dir, code == 6 ? "busy" : "ack", 0, NULL, busy)) {
      CHECK(0);
      continue;
    }
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    const char *kv[] = {uri, NULL};
    void *light = NULL;
    CHECK_MSG(open_light(&tiny, kv, &light, &err) == 0, "%s", err.msg);
    if (light) {
      rand_drive(d, 24);
      CHECK_MSG(LOPS.apply(light, d, 24, 0, NULL, &err) == 0, "exception %d: %s", code, err.msg);
      btf_modbus_counters_t c;
      CHECK(btf__modbus_counters(light, &c) == 0 && c.busy == 3 && c.exceptions == 0);
      CHECK(mu_log_count(&m, " busy request=") == 3);
      CHECK(mu_log_count(&m, " apply seq=") == 1); /* latched once, after the retries */
      LOPS.close(light);
    }
    mu_stop(m.pid);
  }
  /* busy for good: a timeout after modbus.busy_s, naming what it answered */
  mu_emu_t m;
  const char *stuck[] = {"--time-scale", "0", "--busy-at-request", "7", "--busy-count",
                         "100000", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "stuck", 0, NULL, stuck)) {
    char uri[128];
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    const char *kv[] = {uri, "modbus.busy_s=0.3", NULL};
    void *light = NULL;
    CHECK_MSG(open_light(&tiny, kv, &light, &err) == 0, "%s", err.msg);
    if (light) {
      rand_drive(d, 24);
      const double t0 = btf_now_s();
      CHECK(LOPS.apply(light, d, 24, 0, NULL, &err) == BTF_ETIMEDOUT);
      const double dt = btf_now_s() - t0;
      CHECK_MSG(dt >= 0.3 && dt < 2, "gave up after %.2f s (busy_s 0.3)", dt);
      CHECK_MSG(strstr(err.msg, "answered busy (exception 6)"), "%s", err.msg);
      LOPS.close(light);
    }
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }
  /* An apply carried out whose reply is lost (--lose-reply-at-apply 2):
   * the op times out; the executor's retry of the same pattern finds the
   * sequence moved on by one and does not latch it again. A different
   * pattern after that is applied as always. */
  const char *lose[] = {"--time-scale", "0", "--lose-reply-at-apply", "2", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "lose", 0, NULL, lose)) {
    char uri[128];
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    const char *kv[] = {uri, "modbus.timeout_ms=100", NULL};
    void *light = NULL;
    CHECK_MSG(open_light(&tiny, kv, &light, &err) == 0, "%s", err.msg);
    if (light) {
      float a[24], b[24];
      rand_drive(a, 24);
      for (int i = 0; i < 24; i++) b[i] = 1 - a[i];
      CHECK(LOPS.apply(light, a, 24, 0, NULL, &err) == 0);
      CHECK(LOPS.apply(light, b, 24, 1, NULL, &err) == BTF_ETIMEDOUT);
      CHECK(mu_wait_log(&m, " reply-lost apply=2", 1, 2) == 0);
      CHECK_MSG(LOPS.apply(light, b, 24, 1, NULL, &err) == 0, "%s", err.msg); /* the retry */
      btf_light_status_t ls;
      CHECK(LOPS.status(light, &ls, &err) == 0);
      CHECK_MSG(ls.seq == 2, "sequence %u after 2 patterns: latched twice?", ls.seq);
      CHECK(mu_log_count(&m, " apply seq=") == 2);
      CHECK(LOPS.apply(light, a, 24, 2, NULL, &err) == 0);
      CHECK(LOPS.status(light, &ls, &err) == 0 && ls.seq == 3);
      LOPS.close(light);
    }
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }
  btf_rig_free(&tiny);
}

/* A table that keeps 0..360 deg (btf-emu --axis wrapped): with
 * modbus.axis = wrapped every move of check_moves' list lands, and its
 * position reads right; the continuous axis's negative target (330 deg
 * from 90 is -30000 mdeg) is refused there, so the unwrapped default fails
 * at the first move across 0, naming the exception. */
static void group_axis(void)
{
  btf_rig_t tiny = {0};
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&tiny, "tiny", &err) == 0);
  for (int wrapped = 1; wrapped >= 0; wrapped--) {
    mu_emu_t m;
    const char *args[] = {"--time-scale", "0", "--axis", "wrapped", NULL};
    if (mu_emu_start(&m, g_emu, g_dir, wrapped ? "axis-w" : "axis-u", 0, NULL, args)) {
      CHECK(0);
      continue;
    }
    char uri[128];
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    const char *kv[] = {uri, wrapped ? "modbus.axis=wrapped" : "modbus.axis=unwrapped", NULL};
    void *stage = NULL;
    CHECK_MSG(open_stage(&tiny, kv, &stage, &err) == 0, "%s", err.msg);
    if (stage) {
      double rs, pos;
      CHECK(SOPS.home(stage, &rs, &err) == 0);
      const double to[] = {90, 330, 30, 200, 20, -45, 359.9995};
      int failed_at = -1;
      for (int i = 0; i < 7 && failed_at < 0; i++) {
        if (SOPS.move(stage, to[i], &rs, &err)) {
          failed_at = i;
          break;
        }
        CHECK(SOPS.position(stage, &pos, &err) == 0);
        double want = fmod(to[i] + 360, 360), dd = fabs(pos - want);
        CHECK_MSG(fmin(dd, 360 - dd) <= 0.01, "at %g want %g", pos, want);
        /* a wrapped controller's report stays in 0..360 deg */
        const double at = mu_last_value(&m, " move-done ", "at=");
        double dm = fabs(at - fmod(to[i] + 360, 360) * 1000);
        dm = fmin(dm, 360000 - dm);
        CHECK_MSG(at >= 0 && at < 360000 && dm <= 1, "the table reports %g mdeg for %g deg", at,
                  to[i]);
      }
      if (wrapped) {
        CHECK_MSG(failed_at < 0, "move %d failed: %s", failed_at, err.msg);
        /* at 359.9995, 0.0004 is 0.0009 deg away across 0: no move sent */
        const int moves = mu_log_count(&m, " move ");
        CHECK(moves == 7);
        CHECK(SOPS.move(stage, 0.0004, &rs, &err) == 0 && mu_log_count(&m, " move ") == moves);
      } else {
        CHECK_MSG(failed_at == 1 && strstr(err.msg, "exception 3"),
                  "the unwrapped default against a wrapped table: move %d, %s", failed_at,
                  err.msg);
      }
      SOPS.close(stage);
    }
    mu_stop(m.pid);
  }
  /* The latched fault bit: a door opened and shut between two status
   * reads is still seen, until the next apply goes through. */
  {
    mu_emu_t m;
    const char *args[] = {"--time-scale", "0", NULL};
    if (!mu_emu_start(&m, g_emu, g_dir, "latch", 0, NULL, args)) {
      char uri[128];
      snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
      const char *kv[] = {uri, NULL};
      void *light = NULL;
      float d[24];
      CHECK_MSG(open_light(&tiny, kv, &light, &err) == 0, "%s", err.msg);
      if (light) {
        btf_light_status_t ls;
        rand_drive(d, 24);
        CHECK(LOPS.apply(light, d, 24, 0, NULL, &err) == 0);
        CHECK(LOPS.status(light, &ls, &err) == 0 && !ls.fault_latched && !ls.interlock_open);
        kill(m.pid, SIGUSR1);
        CHECK(mu_wait_log(&m, " interlock open", 1, 3) == 0);
        kill(m.pid, SIGUSR1);
        CHECK(mu_wait_log(&m, " interlock closed", 1, 3) == 0);
        CHECK(LOPS.status(light, &ls, &err) == 0);
        CHECK_MSG(!ls.interlock_open && ls.fault_latched,
                  "after the door opened and shut: open %d, latched %d", ls.interlock_open,
                  ls.fault_latched);
        CHECK(LOPS.apply(light, d, 24, 1, NULL, &err) == 0);
        CHECK(LOPS.status(light, &ls, &err) == 0 && !ls.fault_latched);
        LOPS.close(light);
      }
      mu_stop(m.pid);
    } else {
      CHECK(0);
    }
  }
  btf_error_t e2 = {0};
  const char *bad[] = {"modbus.uri=tcp://127.0.0.1:1", "modbus.axis=circular", NULL};
  void *st = NULL;
  CHECK(open_stage(&tiny, bad, &st, &e2) == BTF_EINVAL && strstr(e2.msg, "modbus.axis"));
  btf_rig_free(&tiny);
}

/* ---- the controller's watchdog (docs/hardware.md, issue 19 item 1) ------
 * Against btf-emu's watchdog (holding 1001 the timeout, 1002 the
 * heartbeat): the driver arms it at open, its heartbeat keeps a lit dome
 * lit through a silence of 4x the timeout, a host that stops (SIGSTOP of
 * a child process that holds the open dome) has its LEDs cut by the
 * controller within the timeout, the next open reads why (watchdog_cut and
 * the latched bit) and an apply clears it, close disarms it, and a
 * controller without the registers fails the open naming the key. */
static void group_watchdog(void)
{
  btf_rig_t tiny = {0};
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&tiny, "tiny", &err) == 0);
  float d[24];
  mu_emu_t m;
  const char *wd[] = {"--time-scale", "0", NULL};
  if (mu_emu_start(&m, g_emu, g_dir, "wd", 0, NULL, wd)) {
    CHECK(0);
    return;
  }
  char uri[128];
  snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
  const char *kv[] = {uri, "modbus.watchdog_ms=200", NULL};
  void *light = NULL;
  CHECK_MSG(open_light(&tiny, kv, &light, &err) == 0, "%s", err.msg);
  if (light) {
    CHECK(mu_wait_log(&m, " watchdog timeout_ms=200", 1, 3) == 0);
    rand_drive(d, 24);
    d[0] = 1; /* lit for sure */
    CHECK_MSG(LOPS.apply(light, d, 24, 0, NULL, &err) == 0, "%s", err.msg);
    mu_sleep(0.8); /* no op of ours for 4 timeouts: only the heartbeat */
    btf_light_status_t st;
    CHECK(LOPS.status(light, &st, &err) == 0);
    CHECK_MSG(mu_log_count(&m, " watchdog-off") == 0 && !st.watchdog_cut && !st.fault_latched,
              "the dome was cut while the heartbeat ran (%d watchdog-off lines)",
              mu_log_count(&m, " watchdog-off"));
    LOPS.close(light);
    CHECK(mu_wait_log(&m, " watchdog timeout_ms=0", 1, 3) == 0); /* close disarmed it */
  }
  /* a host that stops: the dome open and lit in a child, which is then
   * stopped; the controller cuts the LEDs without a word from anyone */
  int pfd[2];
  CHECK(pipe(pfd) == 0);
  pid_t child = fork();
  if (child == 0) {
    close(pfd[0]);
    btf_error_t e2 = {0};
    void *l2 = NULL;
    float d2[24] = {1, 1, 1};
    if (open_light(&tiny, kv, &l2, &e2) || LOPS.apply(l2, d2, 24, 1, NULL, &e2)) _exit(3);
    if (write(pfd[1], "k", 1) != 1) _exit(4);
    for (;;) pause();
  }
  close(pfd[1]);
  char ok = 0;
  CHECK(read(pfd[0], &ok, 1) == 1 && ok == 'k');
  close(pfd[0]);
  const double t0 = btf_now_s();
  kill(child, SIGSTOP);
  CHECK(mu_wait_log(&m, " watchdog-off", 1, 3) == 0);
  const double dt = btf_now_s() - t0;
  CHECK_MSG(dt < 0.2 + 0.5, "the LEDs were cut %.2f s after the host stopped (timeout 0.2 s)", dt);
  CHECK(mu_log_count(&m, "lit=1") == 1);
  mu_kill(child);
  light = NULL;
  const char *plain[] = {uri, NULL};
  CHECK_MSG(open_light(&tiny, plain, &light, &err) == 0, "%s", err.msg);
  if (light) {
    btf_light_status_t st;
    CHECK(LOPS.status(light, &st, &err) == 0);
    CHECK(st.watchdog_cut && st.fault_latched && !st.over_temp && !st.interlock_open);
    rand_drive(d, 24);
    CHECK_MSG(LOPS.apply(light, d, 24, 2, NULL, &err) == 0, "%s", err.msg);
    CHECK(LOPS.status(light, &st, &err) == 0);
    CHECK(!st.watchdog_cut && !st.fault_latched); /* the apply cleared both */
    LOPS.close(light);
  }
  mu_stop(m.pid);
  /* a controller without the registers: the open fails, naming the key */
  const char *nowd[] = {"--time-scale", "0", "--no-watchdog", NULL};
  if (!mu_emu_start(&m, g_emu, g_dir, "nowd", 0, NULL, nowd)) {
    snprintf(uri, sizeof uri, "modbus.uri=tcp://127.0.0.1:%d", m.port);
    light = NULL;
    CHECK(open_light(&tiny, kv, &light, &err) == BTF_EDEVICE && !light);
    CHECK_MSG(strstr(err.msg, "modbus.watchdog_ms = 0") && strstr(err.msg, "exception 2"), "%s",
              err.msg);
    CHECK_MSG(open_light(&tiny, plain, &light, &err) == 0, "%s", err.msg); /* off: as before */
    if (light) LOPS.close(light);
    mu_stop(m.pid);
  } else {
    CHECK(0);
  }
  /* out of range: refused before any device is touched */
  const char *bad[] = {uri, "modbus.watchdog_ms=20", NULL};
  light = NULL;
  CHECK(open_light(&tiny, bad, &light, &err) == BTF_ERANGE && strstr(err.msg, "watchdog_ms"));
  btf_rig_free(&tiny);
}

int main(int argc, char **argv)
{
  if (argc < 3) {
    fprintf(stderr, "usage: test-modbus GROUP BTF_EMU [SOCAT]\n");
    return 2;
  }
  btf_log_set_level("rig", BTF_LOG_WARN);
  g_emu = argv[2];
  g_socat = argc > 3 && argv[3][0] ? argv[3] : NULL;
  const char *g = argv[1];
  if ((!strcmp(g, "rtu") || !strcmp(g, "fault-rtu")) && !g_socat) {
    fprintf(stderr, "test-modbus %s: skipped: socat not found\n", g);
    return 77;
  }
  g_dir = tu_tmpdir("modbus");
  if (!strcmp(g, "keys")) group_keys();
  else if (!strcmp(g, "tcp")) group_tcp();
  else if (!strcmp(g, "rtu")) group_rtu();
  else if (!strcmp(g, "fault")) group_fault();
  else if (!strcmp(g, "fault-rtu")) group_fault_rtu();
  else if (!strcmp(g, "busy")) group_busy();
  else if (!strcmp(g, "axis")) group_axis();
  else if (!strcmp(g, "watchdog")) group_watchdog();
  else {
    fprintf(stderr, "unknown group %s\n", g);
    return 2;
  }
  if (!getenv("MU_KEEP")) tu_rm_rf(g_dir);
  char name[64];
  snprintf(name, sizeof name, "test-modbus %s", g);
  return check_result(name);
}
