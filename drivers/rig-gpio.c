/* rig-gpio.c — the trigger backend "gpio": a camera trigger pulse on an
 * output line and the door interlock on an input line (libgpiod v1, through
 * the line interface of gpio-line.h).
 *
 * Keys (btfd.conf; any other "gpio.*" key is BTF_EINVAL naming it):
 *   gpio.chip               required: /dev/gpiochipN, gpiochipN, a chip
 *                           label or a number (gpiod_chip_open_lookup)
 *   gpio.trigger_line       offset of the trigger output on that chip
 *   gpio.trigger_active_low on/off, default off: the pulse drives the pin
 *                           high (an opto-isolated camera trigger input)
 *   gpio.pulse_us           pulse width, 1..1000000 us, default 100
 *   gpio.verify             on/off, default on: read the trigger line back
 *                           after each edge; a line that does not follow
 *                           is stuck (BTF_EDEVICE)
 *   gpio.interlock_line     offset of the door interlock input
 *   gpio.interlock_active_low on/off, default on (see Wiring)
 *   gpio.interlock_bias     as-is | pull-up | pull-down | disable, default
 *                           as-is
 *   gpio.debounce_ms        0..1000, default 0: 0 reads the line once;
 *                           > 0 reads it three times, at 0, d/2 and d
 *   gpio.consumer           request label shown by gpioinfo, default "btfd"
 *                           (1..31 characters)
 * At least one of gpio.trigger_line and gpio.interlock_line must be set,
 * and they must differ. Offsets are decimal, 0..4095.
 *
 * Wiring (what the defaults assume).
 *  - Trigger: the output idles inactive from the request on and is set
 *    inactive again at close. pulse = inactive -> active for pulse_us ->
 *    inactive. The width is measured from the return of the rising set to
 *    the falling set (CLOCK_MONOTONIC, absolute sleep), so it is at least
 *    pulse_us; scheduling can only lengthen it.
 *  - Interlock: "active" means the door is shut (the interlock is made).
 *    The default expects a switch that closes to ground when the door shuts
 *    and a pull-up on the line (active low): a broken wire or an unplugged
 *    switch then reads inactive = open, so the rig fails safe. With
 *    debouncing, the door counts as shut only if all three samples read
 *    shut; any open sample makes it open (bounce is never read as shut).
 *  - No interlock line: interlock_open reports shut (0): the interlock is
 *    then the dome controller's status bit (DESIGN §4). No trigger line:
 *    pulse is BTF_EUNSUPPORTED.
 *
 * Errors. Open: no chip or offset past the chip = BTF_ENOTFOUND, a line
 * held by another consumer = BTF_EBUSY (both name the key), bad keys =
 * BTF_EINVAL. Ops: a failed set or get, or a trigger line that reads back
 * other than what was set (stuck), is BTF_EDEVICE naming the line and the
 * level; after a stuck or failed rising edge the backend still tries to
 * drive the line inactive. A cancelled debounce wait is BTF_ECANCELED.
 *
 * Threads: the owner's (rig.h). The line implementation is chosen at open
 * (btf__gpio_set_line_impl, for tests) and kept until close.
 */
#include "drivers/rig.h"
#include "drivers/rig-private.h"
#include "drivers/gpio-line.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static const btf_gpio_line_impl_t *line_impl = &btf__gpiod_line_impl;

void btf__gpio_set_line_impl(const btf_gpio_line_impl_t *impl)
{
  line_impl = impl ? impl : &btf__gpiod_line_impl;
}

static const char *const gpio_keys[] = {
    "gpio.chip",          "gpio.trigger_line",     "gpio.trigger_active_low",
    "gpio.pulse_us",      "gpio.verify",           "gpio.interlock_line",
    "gpio.interlock_active_low", "gpio.interlock_bias", "gpio.debounce_ms",
    "gpio.consumer"};
#define N_GPIO_KEYS (sizeof gpio_keys / sizeof gpio_keys[0])

typedef struct gpio_trig {
  const btf_gpio_line_impl_t *impl;
  btf_rigdev_t *owner;
  char chip[256], consumer[32];
  btf_gpio_line_t *trig, *lock;  /* NULL when not configured */
  long trig_off, lock_off;       /* -1 when not configured */
  int trig_active_low, lock_active_low, verify;
  long pulse_us, debounce_ms;
  long pulses;
} gpio_trig_t;

/* Decimal integer in [lo, hi]; absent keeps *out. */
static int parse_long(const btf_kv_t *kv, const char *key, long lo, long hi, long *out,
                      btf_error_t *err)
{
  const char *v = btf_kv_get(kv, key);
  if (!v) return 0;
  char *end;
  errno = 0;
  long x = strtol(v, &end, 10);
  if (end == v || *end || errno || x < lo || x > hi)
    return btf_error_set(err, BTF_EINVAL, "gpio: %s = '%s' is not a whole number in [%ld, %ld]",
                         key, v, lo, hi);
  *out = x;
  return 0;
}

static int parse_flag(const btf_kv_t *kv, const char *key, int *out, btf_error_t *err)
{
  const char *v = btf_kv_get(kv, key);
  if (!v) return 0;
  int b = btf__parse_bool(v);
  if (b < 0) return btf_error_set(err, BTF_EINVAL, "gpio: %s = '%s' is not on/off", key, v);
  *out = b;
  return 0;
}

static int parse_settings(gpio_trig_t *g, const btf_kv_t *kv, btf_gpio_bias_t *bias,
                          btf_error_t *err)
{
  int rc0 = btf__kv_check_known(kv, "gpio", gpio_keys, (int)N_GPIO_KEYS, err);
  if (rc0) return rc0;
  const char *chip = btf_kv_get(kv, "gpio.chip");
  if (!chip || !*chip)
    return btf_error_set(err, BTF_EINVAL, "gpio: key 'gpio.chip' missing (e.g. gpiochip0)");
  if (strlen(chip) >= sizeof g->chip)
    return btf_error_set(err, BTF_EINVAL, "gpio: gpio.chip is longer than %zu characters",
                         sizeof g->chip - 1);
  snprintf(g->chip, sizeof g->chip, "%s", chip);
  const char *cons = btf_kv_get(kv, "gpio.consumer");
  if (!cons) cons = "btfd";
  if (!*cons || strlen(cons) >= sizeof g->consumer)
    return btf_error_set(err, BTF_EINVAL, "gpio: gpio.consumer = '%s' is not 1..%zu characters",
                         cons, sizeof g->consumer - 1);
  snprintf(g->consumer, sizeof g->consumer, "%s", cons);
  g->trig_off = g->lock_off = -1;
  g->trig_active_low = 0;
  g->lock_active_low = 1;
  g->verify = 1;
  g->pulse_us = 100;
  g->debounce_ms = 0;
  int rc;
  if ((rc = parse_long(kv, "gpio.trigger_line", 0, 4095, &g->trig_off, err)) ||
      (rc = parse_long(kv, "gpio.interlock_line", 0, 4095, &g->lock_off, err)) ||
      (rc = parse_long(kv, "gpio.pulse_us", 1, 1000000, &g->pulse_us, err)) ||
      (rc = parse_long(kv, "gpio.debounce_ms", 0, 1000, &g->debounce_ms, err)) ||
      (rc = parse_flag(kv, "gpio.trigger_active_low", &g->trig_active_low, err)) ||
      (rc = parse_flag(kv, "gpio.interlock_active_low", &g->lock_active_low, err)) ||
      (rc = parse_flag(kv, "gpio.verify", &g->verify, err)))
    return rc;
  *bias = BTF_GPIO_BIAS_AS_IS;
  const char *b = btf_kv_get(kv, "gpio.interlock_bias");
  if (b) {
    static const char *const names[] = {"as-is", "disable", "pull-up", "pull-down"};
    int found = -1;
    for (int i = 0; i < 4; i++)
      if (strcmp(b, names[i]) == 0) found = i;
    if (found < 0)
      return btf_error_set(err, BTF_EINVAL,
                           "gpio: gpio.interlock_bias = '%s' is not as-is, pull-up, pull-down "
                           "or disable",
                           b);
    *bias = (btf_gpio_bias_t)found;
  }
  if (g->trig_off < 0 && g->lock_off < 0)
    return btf_error_set(err, BTF_EINVAL,
                         "gpio: set gpio.trigger_line, gpio.interlock_line or both");
  if (g->trig_off >= 0 && g->trig_off == g->lock_off)
    return btf_error_set(err, BTF_EINVAL,
                         "gpio: gpio.trigger_line and gpio.interlock_line are both %ld",
                         g->trig_off);
  return 0;
}

int btf__gpio_check(const btf_kv_t *kv, btf_error_t *err)
{
  gpio_trig_t g;
  btf_gpio_bias_t bias;
  memset(&g, 0, sizeof g);
  return parse_settings(&g, kv, &bias, err);
}

static void gpio_close(void *self)
{
  gpio_trig_t *g = self;
  if (!g) return;
  if (g->trig) {
    btf_error_t e = {0};
    g->impl->set(g->trig, g->trig_active_low ? 1 : 0, &e); /* leave it inactive */
    g->impl->release(g->trig);
  }
  if (g->lock) g->impl->release(g->lock);
  free(g);
}

/* Re-sets err with code and a prefix before the message already there
 * (copied first: formatting a buffer into itself is undefined). */
static int rewrap(btf_error_t *err, int code, const char *prefix)
{
  char msg[sizeof err->msg];
  snprintf(msg, sizeof msg, "%s", err && err->msg[0] ? err->msg : "failed");
  return btf_error_set(err, code, "%s: %s", prefix, msg);
}

/* Prefixes the impl's message with the key the line came from. */
static int line_error(int rc, const char *key, long off, btf_error_t *err)
{
  char prefix[96];
  snprintf(prefix, sizeof prefix, "gpio: %s = %ld", key, off);
  return rewrap(err, rc, prefix);
}

static int gpio_open(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  *self = NULL;
  if (!cfg || !cfg->kv) return btf_error_set(err, BTF_EINVAL, "gpio: missing settings");
  gpio_trig_t *g = calloc(1, sizeof *g);
  if (!g) return btf_error_set(err, BTF_ENOMEM, "gpio: out of memory");
  g->impl = line_impl;
  g->owner = cfg->owner;
  btf_gpio_bias_t bias = BTF_GPIO_BIAS_AS_IS;
  int rc = parse_settings(g, cfg->kv, &bias, err);
  if (rc) goto fail;
  if (g->trig_off >= 0 &&
      (rc = g->impl->request_output(g->chip, (unsigned)g->trig_off, g->consumer,
                                    g->trig_active_low ? 1 : 0, &g->trig, err))) {
    g->trig = NULL;
    rc = line_error(rc, "gpio.trigger_line", g->trig_off, err);
    goto fail;
  }
  if (g->lock_off >= 0 &&
      (rc = g->impl->request_input(g->chip, (unsigned)g->lock_off, g->consumer, bias, &g->lock,
                                   err))) {
    g->lock = NULL;
    rc = line_error(rc, "gpio.interlock_line", g->lock_off, err);
    goto fail;
  }
  BTF_INFO("rig", "gpio: chip %s, trigger %ld (%s, %ld us), interlock %ld (shut = %s)", g->chip,
           g->trig_off, g->trig_active_low ? "active low" : "active high", g->pulse_us,
           g->lock_off, g->lock_active_low ? "low" : "high");
  *self = g;
  return 0;
fail:
  gpio_close(g);
  return rc;
}

/* Sets the trigger to logical level `active` and, with verify, checks that
 * the chip reads it back. */
static int trig_set(gpio_trig_t *g, int active, btf_error_t *err)
{
  int phys = active ^ g->trig_active_low;
  char prefix[64];
  int rc = g->impl->set(g->trig, phys, err);
  if (rc) {
    snprintf(prefix, sizeof prefix, "gpio: trigger line %ld: set %d", g->trig_off, phys);
    return rewrap(err, BTF_EDEVICE, prefix);
  }
  if (!g->verify) return 0;
  int got = -1;
  if ((rc = g->impl->get(g->trig, &got, err))) {
    snprintf(prefix, sizeof prefix, "gpio: trigger line %ld: read back", g->trig_off);
    return rewrap(err, BTF_EDEVICE, prefix);
  }
  if (got != phys)
    return btf_error_set(err, BTF_EDEVICE,
                         "gpio: trigger line %ld stuck: set %s (level %d), reads level %d",
                         g->trig_off, active ? "active" : "inactive", phys, got);
  return 0;
}

static void add_ns(struct timespec *t, long ns)
{
  t->tv_nsec += ns % 1000000000L;
  t->tv_sec += ns / 1000000000L;
  if (t->tv_nsec >= 1000000000L) {
    t->tv_nsec -= 1000000000L;
    t->tv_sec++;
  }
}

static int gpio_pulse(void *self, btf_error_t *err)
{
  gpio_trig_t *g = self;
  if (!g->trig)
    return btf_error_set(err, BTF_EUNSUPPORTED, "gpio: no trigger line (gpio.trigger_line unset)");
  int rc = trig_set(g, 1, err);
  if (rc) {
    btf_error_t e2 = {0};
    trig_set(g, 0, &e2); /* best effort: never leave the camera triggered */
    return rc;
  }
  struct timespec until;
  clock_gettime(CLOCK_MONOTONIC, &until);
  add_ns(&until, g->pulse_us * 1000L);
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &until, NULL) == EINTR) {
  }
  if ((rc = trig_set(g, 0, err))) return rc;
  g->pulses++;
  return 0;
}

/* One sample: 1 if the door reads shut. */
static int lock_sample(gpio_trig_t *g, int *shut, btf_error_t *err)
{
  int phys = -1;
  int rc = g->impl->get(g->lock, &phys, err);
  if (rc) {
    char prefix[64];
    snprintf(prefix, sizeof prefix, "gpio: interlock line %ld", g->lock_off);
    return rewrap(err, BTF_EDEVICE, prefix);
  }
  if (phys != 0 && phys != 1)
    return btf_error_set(err, BTF_EDEVICE, "gpio: interlock line %ld read level %d",
                         g->lock_off, phys);
  *shut = phys ^ g->lock_active_low;
  return 0;
}

static int gpio_interlock(void *self, int *is_open, btf_error_t *err)
{
  gpio_trig_t *g = self;
  *is_open = 0;
  if (!g->lock) return 0;
  int n = g->debounce_ms > 0 ? 3 : 1, all_shut = 1;
  for (int i = 0; i < n; i++) {
    if (i) {
      int rc = btf__rig_sleep(g->owner, g->debounce_ms * 1e-3 / 2);
      if (rc) return btf_error_set(err, rc, "gpio: interlock debounce cancelled");
    }
    int shut = 0, rc = lock_sample(g, &shut, err);
    if (rc) return rc;
    all_shut &= shut;
  }
  *is_open = !all_shut;
  return 0;
}

const btf_trigger_ops_t btf__gpio_trigger_ops = {
  .name = "gpio", .open = gpio_open, .pulse = gpio_pulse, .interlock_open = gpio_interlock,
  .close = gpio_close,
};
