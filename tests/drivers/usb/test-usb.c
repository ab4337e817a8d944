/* test-usb.c — the "usb" stage backend (rig-usb.c) against a device that
 * libusb enumerates for real: umockdev-run builds the sysfs and /dev of
 * stage.umockdev (a full-speed device 1209:0001, serial ST0001, interface
 * 0 with bulk OUT 0x01 and bulk IN 0x81) and replays one *.ioctl script of
 * bulk URBs per scenario:
 *   umockdev-run -d stage.umockdev -i /dev/bus/usb/001/005=S.ioctl -- test-usb S
 *
 * Known answers. The scripts were written from the protocol table at the
 * top of rig-usb.c with a separate encoder (not this code): every request
 * the backend sends must equal the script's OUT bytes exactly, or umockdev
 * fails the transfer (LIBUSB_ERROR_IO -> BTF_EDEVICE). So the frames, the
 * sequence numbers, the way round a move goes (the dir byte) and which
 * commands are sent at all are checked against the script, and the replies
 * carry the angles and states the test then expects to read back.
 * Scenarios:
 *   basic     open, position, move before homing (BTF_ESTATE), home with
 *             polls, a move the short way down (350 from 0: dir -1), one
 *             already there, one the short way up across 0, exactly 180
 *             degrees (+1), stop, a stage that stops short, a rejected
 *             move, a fault during a move (all BTF_EDEVICE);
 *   badreply  checksum, magic, sequence, length (short, long), command
 *             echo, angle, state and flag bits each => BTF_EDEVICE naming
 *             it, then a good reply still works; then a stalled endpoint
 *             and a device gone (URB status -EPIPE, -ENODEV) => BTF_EDEVICE;
 *   timeout   a stage that never arrives => BTF_ETIMEDOUT within bounds;
 *   open      serial matching (sysfs), wrong serial, wrong vid/pid;
 *   wrap      300 requests: the sequence byte wraps and stays paired;
 *   late      wrap's script, one reply held back past the timeout: the
 *             late reply is dropped by its seq ahead of the next one's;
 *   compose   btf_rigdev_open with stage = usb, trigger = gpio (an
 *             injected line), light and camera sim; home, the trigger
 *             pulse, health, a cancelled move and the stop after it;
 *   keys      bad usb.* settings (no device needed).
 * Without umockdev (UMOCKDEV_DIR unset) the device scenarios exit 77.
 */
#include "check.h"
#include "../rig-util.h"
#include "drivers/gpio-line.h"
#include "drivers/rig-private.h"
#include "drivers/rig.h"

#include <libusb.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define KV(...) ((const char *const[]){__VA_ARGS__, NULL})
#define DEV_KV "usb.vid=1209", "usb.pid=0x0001"

static int open_usb(const char *const *pairs, void **self, btf_error_t *err)
{
  return du_open_role(btf__usb_stage_ops.open, NULL, pairs, self, err);
}

static const btf_stage_ops_t *ops = &btf__usb_stage_ops;

/* A timed op: rig_s must be the measured wall time (within the caller's
 * own measurement around the call). */
static int timed_move(void *s, double deg, double *rig_s, btf_error_t *err)
{
  double t0 = btf_now_s();
  int rc = ops->move(s, deg, rig_s, err);
  double wall = btf_now_s() - t0;
  CHECK_MSG(*rig_s >= 0 && *rig_s <= wall + 1e-6, "rig_s %.6f, wall %.6f", *rig_s, wall);
  return rc;
}

static void scenario_basic(void)
{
  void *s = NULL;
  btf_error_t err = {0};
  CHECK_MSG(open_usb(KV(DEV_KV, "usb.poll_ms=5"), &s, &err) == 0, "%s", err.msg);
  if (!s) return;
  double deg = -1, rig_s = -1;
  CHECK_MSG(ops->position(s, &deg, &err) == 0, "%s", err.msg);
  CHECK_NEAR(deg, 123.456, 1e-9);
  /* Not homed: refused before any MOVE goes out. */
  CHECK(timed_move(s, 10, &rig_s, &err) == BTF_ESTATE);
  CHECK_MSG(strstr(err.msg, "not homed"), "%s", err.msg);
  /* Home: HOME, then polls (homing, then idle at 0 and homed). */
  double t0 = btf_now_s();
  CHECK_MSG(ops->home(s, &rig_s, &err) == 0, "%s", err.msg);
  double wall = btf_now_s() - t0;
  CHECK_MSG(rig_s >= 2 * 0.005 && rig_s <= wall + 1e-6, "home rig_s %.6f wall %.6f", rig_s, wall);
  /* 350 from 0: the short way is down (-10 deg); two polls of 5 ms. */
  CHECK_MSG(timed_move(s, 350, &rig_s, &err) == 0, "%s", err.msg);
  CHECK_MSG(rig_s >= 2 * 0.005, "rig_s %.6f", rig_s);
  /* -10 is 350: already there (4 mdeg off): no MOVE frame. */
  CHECK_MSG(timed_move(s, -10, &rig_s, &err) == 0, "%s", err.msg);
  /* 380.5 = 20.5: up across 0 (+30.5). */
  CHECK_MSG(timed_move(s, 380.5, &rig_s, &err) == 0, "%s", err.msg);
  CHECK_MSG(ops->stop(s, &err) == 0, "%s", err.msg);
  /* 200.5 from 20.5 is exactly 180: +1; the stage stops at 45 instead. */
  CHECK(timed_move(s, 200.5, &rig_s, &err) == BTF_EDEVICE);
  CHECK_MSG(strstr(err.msg, "stopped at 45.000"), "%s", err.msg);
  /* A move the stage rejects. */
  CHECK(timed_move(s, 100, &rig_s, &err) == BTF_EDEVICE);
  CHECK_MSG(strstr(err.msg, "rejected"), "%s", err.msg);
  /* A fault on the way. */
  CHECK(timed_move(s, 100, &rig_s, &err) == BTF_EDEVICE);
  CHECK_MSG(strstr(err.msg, "fault") && strstr(err.msg, "60.000"), "%s", err.msg);
  CHECK(ops->position(s, &deg, &err) == 0);
  CHECK_NEAR(deg, 60.0, 1e-9);
  CHECK(timed_move(s, NAN, &rig_s, &err) == BTF_EINVAL); /* nothing sent */
  /* The script is used up: a further request matches nothing. */
  CHECK(ops->position(s, &deg, &err) == BTF_EDEVICE);
  ops->close(s);
}

static void scenario_badreply(void)
{
  void *s = NULL;
  btf_error_t err = {0};
  CHECK_MSG(open_usb(KV(DEV_KV), &s, &err) == 0, "%s", err.msg);
  if (!s) return;
  const char *must[] = {"checksum", "magic 0x5443", "sequence 9", "8 bytes", "command 0x82",
                        "angle 360000", "state 7", "flag bits 0x10", "13 bytes"};
  for (int i = 0; i < (int)(sizeof must / sizeof must[0]); i++) {
    double deg = -1;
    memset(&err, 0, sizeof err);
    int rc = ops->position(s, &deg, &err);
    CHECK_MSG(rc == BTF_EDEVICE && strstr(err.msg, must[i]), "case %d: rc %d: %s", i, rc,
              err.msg);
    CHECK_MSG(deg == -1, "case %d: a bad reply was used", i);
  }
  double deg = -1;
  CHECK_MSG(ops->position(s, &deg, &err) == 0, "%s", err.msg);
  CHECK_NEAR(deg, 1.0, 1e-9);
  /* The transfer itself fails: a stalled IN endpoint, then a device that
   * is gone (the URB status the kernel would give: -EPIPE, -ENODEV). */
  CHECK(ops->position(s, &deg, &err) == BTF_EDEVICE);
  CHECK_MSG(strstr(err.msg, "STATUS (seq 12) reply") && strstr(err.msg, "PIPE"), "%s", err.msg);
  CHECK(ops->position(s, &deg, &err) == BTF_EDEVICE);
  CHECK_MSG(strstr(err.msg, "gone"), "%s", err.msg);
  ops->close(s);
}

static void scenario_timeout(void)
{
  void *s = NULL;
  btf_error_t err = {0};
  CHECK_MSG(open_usb(KV(DEV_KV, "usb.poll_ms=10", "usb.move_timeout_s=0.15"), &s, &err) == 0,
            "%s", err.msg);
  if (!s) return;
  double rig_s = -1;
  CHECK(timed_move(s, 90, &rig_s, &err) == BTF_ETIMEDOUT);
  CHECK_MSG(strstr(err.msg, "still moving at 1.000"), "%s", err.msg);
  /* Bounded: at least the 0.15 s, and not much more than one poll over. */
  CHECK_MSG(rig_s >= 0.15 && rig_s < 0.6, "timed out after %.4f s", rig_s);
  ops->close(s);
}

/* 300 requests: the sequence byte wraps 255 -> 0 and the replies (angle
 * k degrees for request k) still pair with their requests. */
static void scenario_wrap(void)
{
  void *s = NULL;
  btf_error_t err = {0};
  CHECK_MSG(open_usb(KV(DEV_KV), &s, &err) == 0, "%s", err.msg);
  if (!s) return;
  int bad = 0;
  for (int k = 2; k <= 300; k++) {
    double deg = -1;
    int rc = ops->position(s, &deg, &err);
    if (rc || fabs(deg - fmod(k, 360)) > 1e-9) {
      bad++;
      CHECK_MSG(0, "request %d: rc %d deg %g: %s", k, rc, deg, err.msg);
      if (bad > 3) break;
    }
  }
  CHECK(bad == 0);
  ops->close(s);
}

/* A reply that comes late (an injected transport over umockdev's wrap
 * script, seq k's reply at k degrees): the reply to request 2 is held back
 * and the read times out; it then arrives ahead of request 3's, which the
 * backend must drop by its seq, so request 3 reads 3 degrees, not 2. */
static int late_n, late_have, late_len;
static unsigned char late_buf[64];
static int late_xfer(void *h, unsigned char ep, unsigned char *data, int len, int *done,
                     unsigned timeout_ms)
{
  if (!(ep & 0x80)) return btf__usb_xfer_libusb(h, ep, data, len, done, timeout_ms);
  if (late_have) { /* the late one first */
    memcpy(data, late_buf, (size_t)late_len);
    *done = late_len;
    late_have = 0;
    return 0;
  }
  int rc = btf__usb_xfer_libusb(h, ep, data, len, done, timeout_ms);
  if (++late_n == 2 && !rc) { /* request 2's reply: held back */
    memcpy(late_buf, data, (size_t)*done);
    late_len = *done;
    late_have = 1;
    *done = 0;
    return LIBUSB_ERROR_TIMEOUT;
  }
  return rc;
}

static void scenario_late(void)
{
  void *s = NULL;
  btf_error_t err = {0};
  btf__usb_xfer = late_xfer;
  CHECK_MSG(open_usb(KV(DEV_KV), &s, &err) == 0, "%s", err.msg); /* request 1 */
  if (!s) return;
  double deg = -1;
  CHECK(ops->position(s, &deg, &err) == BTF_ETIMEDOUT); /* request 2: no answer in time */
  deg = -1;
  CHECK_MSG(ops->position(s, &deg, &err) == 0, "request 3: %s", err.msg);
  CHECK_NEAR(deg, 3.0, 1e-9);
  CHECK(ops->position(s, &deg, &err) == 0);
  CHECK_NEAR(deg, 4.0, 1e-9);
  ops->close(s);
  btf__usb_xfer = btf__usb_xfer_libusb;
}

static void scenario_open(void)
{
  void *s = NULL;
  btf_error_t err = {0};
  /* The serial comes from sysfs (no control transfer is scripted). */
  CHECK_MSG(open_usb(KV(DEV_KV, "usb.serial=ST0001"), &s, &err) == 0, "%s", err.msg);
  if (s) ops->close(s);
  s = (void *)1;
  CHECK(open_usb(KV(DEV_KV, "usb.serial=ST0002"), &s, &err) == BTF_ENOTFOUND && s == NULL);
  CHECK_MSG(strstr(err.msg, "ST0002") && strstr(err.msg, "1209:0001"), "%s", err.msg);
  s = (void *)1;
  CHECK(open_usb(KV("usb.vid=1209", "usb.pid=00ff"), &s, &err) == BTF_ENOTFOUND && s == NULL);
  CHECK_MSG(strstr(err.msg, "no USB device 1209:00ff") && strstr(err.msg, "found: ") &&
                strstr(err.msg, "1209:0001"),
            "%s", err.msg);
  s = (void *)1;
  CHECK(open_usb(KV("usb.vid=dead", "usb.pid=beef"), &s, &err) == BTF_ENOTFOUND && s == NULL);
  CHECK_MSG(strstr(err.msg, "dead:beef"), "%s", err.msg);
}

/* ---- a minimal injected GPIO line for the composed rig ---------------- */
struct btf_gpio_line {
  int offset;
};
static int g_level[8], g_sets;

static int fk_req(const char *chip, unsigned off, btf_gpio_line_t **out, btf_error_t *err)
{
  if (strcmp(chip, "fakechip") || off >= 8)
    return btf_error_set(err, BTF_ENOTFOUND, "fake: no line %s/%u", chip, off);
  *out = malloc(sizeof **out);
  (*out)->offset = (int)off;
  return 0;
}
static int fk_out(const char *chip, unsigned off, const char *c, int v, btf_gpio_line_t **out,
                  btf_error_t *err)
{
  (void)c;
  int rc = fk_req(chip, off, out, err);
  if (!rc) g_level[off] = v;
  return rc;
}
static int fk_in(const char *chip, unsigned off, const char *c, btf_gpio_bias_t b,
                 btf_gpio_line_t **out, btf_error_t *err)
{
  (void)c, (void)b;
  return fk_req(chip, off, out, err);
}
static int fk_set(btf_gpio_line_t *l, int v, btf_error_t *err)
{
  (void)err;
  g_level[l->offset] = v;
  g_sets++;
  return 0;
}
static int fk_get(btf_gpio_line_t *l, int *v, btf_error_t *err)
{
  (void)err;
  *v = g_level[l->offset];
  return 0;
}
static void fk_release(btf_gpio_line_t *l) { free(l); }
static const btf_gpio_line_impl_t fake_gpio = {"fake", fk_out, fk_in, fk_set, fk_get, fk_release};

static void scenario_compose(void)
{
  btf__gpio_set_line_impl(&fake_gpio);
  btf_rig_t rig = {0};
  CHECK(btf_rig_preset(&rig, "tiny", NULL) == 0);
  btf_kv_t kv;
  du_kv(&kv, KV("light=sim", "camera=sim", "stage=usb", "trigger=gpio", "sim.time_scale=0",
                  DEV_KV, "usb.poll_ms=2", "gpio.chip=fakechip", "gpio.trigger_line=2",
                  "gpio.interlock_line=3"));
  g_level[3] = 1; /* high = open with the default active low */
  btf_rigdev_cfg_t cfg = {.rig = &rig, .kv = &kv};
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  CHECK_MSG(btf_rigdev_open(&cfg, &r, &err) == 0, "%s", err.msg);
  if (r) {
    btf_rigdev_health_t h;
    btf_rigdev_health(r, &h);
    CHECK(strcmp(h.stage, "usb") == 0 && strcmp(h.trigger, "gpio") == 0 &&
          strcmp(h.light, "sim") == 0);
    void *ss;
    const btf_stage_ops_t *st = btf_rigdev_stage(r, &ss);
    CHECK(st == &btf__usb_stage_ops);
    double rig_s;
    CHECK_MSG(st->home(ss, &rig_s, &err) == 0, "%s", err.msg);
    CHECK(btf__rigdev_trigger_pulse(r, &err) == 0 && g_sets == 2 && g_level[2] == 0);
    btf_rigdev_health_update(r, "");
    btf_rigdev_health(r, &h);
    CHECK_NEAR(h.stage_deg, 0.0, 1e-12);
    CHECK(h.interlock_open == 1);
    CHECK_MSG(h.last_error[0] == 0, "%s", h.last_error);
    /* Cancelled while moving: the wait gives up at its first poll with
     * BTF_ECANCELED; the executor then stops the stage (STOP frame). */
    btf_rigdev_cancel(r, 1);
    CHECK(st->move(ss, 90, &rig_s, &err) == BTF_ECANCELED);
    CHECK_MSG(strstr(err.msg, "cancelled"), "%s", err.msg);
    btf_rigdev_cancel(r, 0);
    CHECK_MSG(st->stop(ss, &err) == 0, "%s", err.msg);
    double deg = -1;
    CHECK(st->position(ss, &deg, &err) == 0);
    CHECK_NEAR(deg, 2.5, 1e-9);
    btf_rigdev_close(r);
  }
  btf_kv_free(&kv);
  btf_rig_free(&rig);
  btf__gpio_set_line_impl(NULL);
}

static void scenario_keys(void)
{
  struct {
    const char *const *kv;
    const char *key;
  } bad[] = {
    {KV("usb.pid=0001"), "usb.vid"},
    {KV("usb.vid=1209"), "usb.pid"},
    {KV("usb.vid=", "usb.pid=1"), "usb.vid"},
    {KV("usb.vid=12345", "usb.pid=1"), "usb.vid"},
    {KV("usb.vid=0x", "usb.pid=1"), "usb.vid"},
    {KV("usb.vid=12g9", "usb.pid=1"), "usb.vid"},
    {KV("usb.vid=1209", "usb.pid=-1"), "usb.pid"},
    {KV(DEV_KV, "usb.speed=12"), "usb.speed"},
    {KV(DEV_KV, "usb.timeout_ms=0"), "usb.timeout_ms"},
    {KV(DEV_KV, "usb.timeout_ms=2.5"), "usb.timeout_ms"},
    {KV(DEV_KV, "usb.timeout_ms=fast"), "usb.timeout_ms"},
    {KV(DEV_KV, "usb.move_timeout_s=0"), "usb.move_timeout_s"},
    {KV(DEV_KV, "usb.move_timeout_s=inf"), "usb.move_timeout_s"},
    {KV(DEV_KV, "usb.home_timeout_s=1e9"), "usb.home_timeout_s"},
    {KV(DEV_KV, "usb.poll_ms=0"), "usb.poll_ms"},
    {KV(DEV_KV, "usb.poll_ms=10 "), "usb.poll_ms"},
    {KV(DEV_KV, "usb.serial="), "usb.serial"},
  };
  for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
    void *s = (void *)1;
    btf_error_t err = {0};
    int rc = open_usb(bad[i].kv, &s, &err);
    CHECK_MSG(rc == BTF_EINVAL && s == NULL, "case %zu: rc %d", i, rc);
    CHECK_MSG(strstr(err.msg, bad[i].key), "case %zu: '%s' does not name %s", i, err.msg,
              bad[i].key);
  }
  /* Through the composer, a bad usb key fails the rig. */
  btf_rig_t rig = {0};
  CHECK(btf_rig_preset(&rig, "tiny", NULL) == 0);
  btf_kv_t kv;
  du_kv(&kv, KV("light=sim", "camera=sim", "stage=usb", "sim.time_scale=0", DEV_KV,
                  "usb.interface=1"));
  btf_rigdev_cfg_t cfg = {.rig = &rig, .kv = &kv};
  btf_rigdev_t *r = (btf_rigdev_t *)1;
  btf_error_t err = {0};
  CHECK(btf_rigdev_open(&cfg, &r, &err) == BTF_EINVAL && r == NULL);
  CHECK_MSG(strstr(err.msg, "usb.interface"), "%s", err.msg);
  btf_kv_free(&kv);
  btf_rig_free(&rig);
  CHECK(btf_stage_backend("usb") == &btf__usb_stage_ops);
}

int main(int argc, char **argv)
{
  const char *sc = argc > 1 ? argv[1] : "keys";
  if (argc > 2 && strcmp(argv[2], "no-umockdev") == 0) {
    printf("skip: umockdev-run is not installed (the usb scenarios need it)\n");
    return 77;
  }
  if (strcmp(sc, "keys") != 0 && !getenv("UMOCKDEV_DIR")) {
    printf("skip: scenario '%s' needs umockdev-run (UMOCKDEV_DIR unset)\n", sc);
    return 77;
  }
  if (strcmp(sc, "basic") == 0) scenario_basic();
  else if (strcmp(sc, "badreply") == 0) scenario_badreply();
  else if (strcmp(sc, "timeout") == 0) scenario_timeout();
  else if (strcmp(sc, "open") == 0) scenario_open();
  else if (strcmp(sc, "wrap") == 0) scenario_wrap();
  else if (strcmp(sc, "late") == 0) scenario_late();
  else if (strcmp(sc, "compose") == 0) scenario_compose();
  else if (strcmp(sc, "keys") == 0) scenario_keys();
  else {
    fprintf(stderr, "unknown scenario %s\n", sc);
    return 2;
  }
  char name[64];
  snprintf(name, sizeof name, "test-usb %s", sc);
  return check_result(name);
}
