/* rig-modbus.c — the LED dome (light) and the turntable (stage) on Modbus
 * TCP or RTU, backends named "modbus" (DESIGN §4 register maps).
 *
 * Dome, unit modbus.light_unit (default 1):
 *   coils 0..n-1 on/off and holding 0..n-1 drive level 0..65535, staged;
 *   holding 1000 := 1 applies the staged pattern atomically; input 1001 is
 *   the applied-pattern sequence number (16 bit, wraps), input 1002 the
 *   status bits (0 ready, 1 over-temperature, 2 over-current, 3 interlock
 *   open), input 1003 the temperature in 0.1 degC (signed).
 * Turntable, unit modbus.stage_unit (default 2):
 *   holding 0..1 target, holding 2 command (1 move, 2 home, 3 stop), input
 *   0..1 current angle, input 2 state (0 idle, 1 moving, 2 homing, 3 fault).
 *
 * Apply (drive[i] in [0, 1]; coil i = drive > 0, level = round(drive *
 * 65535)): read 1001..1003 (sequence, status, temperature); a fault bit
 * there turns the LEDs off and returns BTF_ESTATE; else all coils in one
 * FC15 request, the levels in FC16 writes of at most 123 registers, wait
 * (bounded) for the ready bit if an earlier apply is still settling, write
 * 1 to holding 1000, then poll 1001..1003 every modbus.poll_ms until the
 * sequence number differs from the one read before the command (bounded by
 * modbus.apply_timeout_s: BTF_ETIMEDOUT): the pattern is latched. The
 * dome keeps the ready bit clear until the latched pattern has settled;
 * wait_ready polls for it (same bound, cancellable), so the executor can
 * move the stage and set the exposure during the settle. A fault bit seen
 * while waiting or with the new sequence number is the same BTF_ESTATE:
 * "interlock open", "over-temperature (T degC)", "over-current", each
 * followed by "(LEDs turned off)" once the off pattern was applied and
 * confirmed. Turning off
 * writes all coils 0 and applies (levels are left as staged: an LED is lit
 * only when its coil is on). Off and the safety off never poll the cancel
 * flag: they must finish even while the executor cancels.
 *
 * Stage. The table's axis is continuous: input 0..1 is the axis position
 * in millidegrees, signed 32-bit, high word first, and may lie outside
 * [0, 360000) after moves past 0; homing sets it to 0. A move to A degrees
 * reads the position p, takes d = A - p (mod 360000 mdeg) in (-180000,
 * 180000] (the shorter way round; 180 deg goes forward) and writes the
 * absolute axis target p + d with command 1 in one FC16 request (holding
 * 0..2), so the direction is explicit in the target and no controller-side
 * modulo rule is assumed. Then it polls 0..2 until the state is idle with
 * the position at the target to 10 mdeg (0.01 deg), bounded by
 * modbus.move_timeout_s (then a stop is sent and BTF_ETIMEDOUT returned);
 * state 3 is BTF_EDEVICE; idle elsewhere than the target is BTF_EDEVICE
 * once 0.25 s have passed (a controller may take a moment to leave idle).
 * Homing is command 2, waited like a move for position 0 within
 * modbus.home_timeout_s; a move before the first home is BTF_ESTATE (as
 * the sim). Stop is command 3 and waits (at most 5 s) until the table is no
 * longer moving. position returns the axis position modulo 360 in [0, 360).
 * With modbus.axis = wrapped the controller keeps its position in
 * [0, 360000) and takes targets only there: the target is the angle mod
 * 360 deg, the controller picks the way round, and positions are compared
 * on the circle (359.995 deg is at 0).
 * rig_s is the measured wall time of the op, for every op.
 *
 * Bus. One libmodbus context per URI, shared through the composer's
 * "modbus" family slot by the light and the stage when their URIs are
 * equal (an RTU line can be opened only once); each request sets the unit
 * id first. The context is not thread-safe: the scan executor's thread owns
 * the rig and is the only caller (rig.h), so one context per thread holds.
 * Response and byte timeouts are modbus.timeout_ms; error recovery stays
 * MODBUS_ERROR_RECOVERY_NONE (LINK recovery retries until it succeeds,
 * which blocks). Errors: no answer in the timeout -> BTF_ETIMEDOUT (the
 * next request flushes first, so a late reply is never taken for the next
 * one's); exceptions 5 (acknowledge) and 6 (busy) are temporary: the
 * request is sent again after 10 ms, doubling to 0.2 s, for at most
 * modbus.busy_s, then BTF_ETIMEDOUT (the executor's retry budget takes
 * over; counted as busy); any other exception reply -> BTF_EDEVICE naming
 * the exception, at once; a reply
 * that is wrong (CRC, framing, slave, content) -> BTF_EDEVICE; a dropped
 * link (reset, broken pipe, closed by the peer) -> the context is closed
 * and BTF_ETIMEDOUT returned, and the next op reconnects once (counted):
 * the executor's retry loop is the backoff, under the daemon's control. A
 * failed reconnect is BTF_ETIMEDOUT too. Open probes the device (the
 * dome: coils 0..n-1 and 1001..1003; the table: 0..2), so a wrong unit, a
 * dome with fewer LEDs than the rig or a dead line fail at open.
 *
 * Keys (btfd.conf; any other "modbus.*" key, or a value that does not
 * parse, is BTF_EINVAL naming the key):
 *   modbus.uri          tcp://HOST:PORT (HOST a name, IPv4 or [IPv6]) or
 *                       rtu:DEVICE[?baud=B&parity=N|E|O&data=5..8&stop=1|2]
 *                       (defaults 19200, E, 8, 1: the Modbus serial line
 *                       default); required by whichever role uses it
 *   modbus.stage_uri    the turntable's URI (default modbus.uri)
 *   modbus.light_unit   dome unit id, 1..247 (default 1)
 *   modbus.stage_unit   turntable unit id, 1..247 (default 2)
 *   modbus.timeout_ms   response and byte timeout, 1..60000 (default 500)
 *   modbus.apply_timeout_s  bounded wait for the sequence number (default 5)
 *   modbus.move_timeout_s   bounded wait for a move (default 60)
 *   modbus.home_timeout_s   bounded wait for homing (default 120)
 *   modbus.poll_ms      poll interval while waiting, 0..1000 (default 5)
 *   modbus.axis         unwrapped (default: a continuous axis, the target
 *                       gives the direction) or wrapped (0..360 deg)
 *   modbus.busy_s       how long a device may answer busy (exception 6) or
 *                       acknowledge (5) before the op gives up, 0..60
 *                       (default 2)
 *   modbus.watchdog_ms  the dome controller's watchdog (docs/hardware.md):
 *                       0 (default) leaves it off; T in 50..60000 arms it at
 *                       open (holding 1001 := T; a controller that refuses
 *                       fails the open, naming the key) and a heartbeat
 *                       thread writes holding 1002 every T/4, so the
 *                       controller cuts the LEDs itself once this host has
 *                       been silent for T (stopped, hung, dead, its link
 *                       cut). Close disarms it (1001 := 0), and so does an
 *                       open with 0, for an armed one a crashed host left
 *                       (a controller without it refuses: ignored).
 * The rig geometry gives the number of LEDs (1..198).
 *
 * Threads. The heartbeat thread shares the bus with the ops, so every
 * request holds the bus's mutex (a request, not an op: the heartbeat gets
 * in between an op's requests and during its waits).
 */
#include "drivers/rig.h"
#include "drivers/rig-private.h"
#include "drivers/modbus-hooks.h"

#include <errno.h>
#include <math.h>
#include <modbus.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define MB_MAX_LED 198
#define MB_REG_APPLY 1000
#define MB_IN_SEQ 1001
#define MB_ST_READY 0x1
#define MB_ST_OVERTEMP 0x2
#define MB_ST_OVERCURRENT 0x4
#define MB_ST_INTERLOCK 0x8
#define MB_ST_FAULTS (MB_ST_OVERTEMP | MB_ST_OVERCURRENT | MB_ST_INTERLOCK)
#define MB_ST_LATCHED 0x10  /* a fault since the last apply (docs/hardware.md) */
#define MB_ST_WATCHDOG 0x20 /* the controller's watchdog cut the LEDs since the last apply */
#define MB_REG_WD_MS 1001
#define MB_REG_WD_BEAT 1002
#define MB_TOL_MDEG 10
#define MB_START_GRACE_S 0.25
#define MB_STOP_WAIT_S 5.0
#define MB_MAGIC 0x6d6f6462u

typedef struct mb_cfg {
  const char *uri, *stage_uri; /* into the caller's kv, during open only */
  int light_unit, stage_unit;
  double timeout_ms, apply_timeout_s, move_timeout_s, home_timeout_s, poll_ms, busy_s;
  double watchdog_ms;
  int wrapped;
} mb_cfg_t;

typedef struct mb_bus {
  struct mb_bus *next;
  int users;
  char uri[512];
  modbus_t *ctx;
  int connected;               /* 0 after a dropped link: reconnect next op */
  int dirty;                   /* a reply may still be in flight: flush first */
  double timeout_ms;
  btf_modbus_counters_t n;
  pthread_mutex_t mu;          /* held for each request (the heartbeat shares the bus) */
} mb_bus_t;

/* What the "modbus" slot holds: the open buses of one composed rig. */
typedef struct mb_family {
  int users;
  mb_bus_t *buses;
  void **slot;
} mb_family_t;

typedef struct mb_dev {
  unsigned magic;
  int is_stage;
  mb_family_t *fam;            /* NULL: private bus (opened alone) */
  mb_bus_t *bus;
  btf_rigdev_t *owner;
  int unit;
  double apply_timeout_s, move_timeout_s, home_timeout_s, poll_s, busy_s;
  int wrapped;                 /* modbus.axis = wrapped */
  int n_led;
  uint8_t coils[MB_MAX_LED];
  uint16_t levels[MB_MAX_LED];
  int homed;
  /* An apply command sent but not confirmed (its reply or its sequence
   * read failed): the pattern and the sequence before it. The next apply
   * of the same pattern checks whether it latched before sending again. */
  int pend;
  uint16_t pend_seq0;
  uint8_t pend_coils[MB_MAX_LED];
  uint16_t pend_levels[MB_MAX_LED];
  /* the dome's watchdog heartbeat (modbus.watchdog_ms > 0) */
  int wd_ms, wd_thread;
  pthread_t wd_thr;
  pthread_mutex_t wd_mu;
  pthread_cond_t wd_cv;
  int wd_stop;
} mb_dev_t;

static const char *const mb_keys[] = {
  "modbus.uri", "modbus.stage_uri", "modbus.light_unit", "modbus.stage_unit",
  "modbus.timeout_ms", "modbus.apply_timeout_s", "modbus.move_timeout_s",
  "modbus.home_timeout_s", "modbus.poll_ms", "modbus.busy_s", "modbus.axis",
  "modbus.watchdog_ms"};

/* ---- settings ------------------------------------------------------------ */

static int parse_num(const btf_kv_t *kv, const char *key, double def, double lo, double hi,
                     int whole, double *out, btf_error_t *err)
{
  return btf__kv_num(kv, "modbus", key, def, lo, hi, whole, out, err);
}

static int cfg_read(const btf_kv_t *kv, mb_cfg_t *c, btf_error_t *err)
{
  memset(c, 0, sizeof *c);
  int rc0 = btf__kv_check_known(kv, "modbus", mb_keys, (int)(sizeof mb_keys / sizeof *mb_keys), err);
  if (rc0) return rc0;
  double lu, su;
  int rc;
  if ((rc = parse_num(kv, "modbus.light_unit", 1, 1, 247, 1, &lu, err)) ||
      (rc = parse_num(kv, "modbus.stage_unit", 2, 1, 247, 1, &su, err)) ||
      (rc = parse_num(kv, "modbus.timeout_ms", 500, 1, 60000, 0, &c->timeout_ms, err)) ||
      (rc = parse_num(kv, "modbus.apply_timeout_s", 5, 0.001, 3600, 0, &c->apply_timeout_s,
                      err)) ||
      (rc = parse_num(kv, "modbus.move_timeout_s", 60, 0.001, 3600, 0, &c->move_timeout_s,
                      err)) ||
      (rc = parse_num(kv, "modbus.home_timeout_s", 120, 0.001, 3600, 0, &c->home_timeout_s,
                      err)) ||
      (rc = parse_num(kv, "modbus.poll_ms", 5, 0, 1000, 0, &c->poll_ms, err)) ||
      (rc = parse_num(kv, "modbus.busy_s", 2, 0, 60, 0, &c->busy_s, err)) ||
      (rc = parse_num(kv, "modbus.watchdog_ms", 0, 0, 60000, 1, &c->watchdog_ms, err)))
    return rc;
  if (c->watchdog_ms > 0 && c->watchdog_ms < 50)
    return btf_error_set(err, BTF_ERANGE, "modbus.watchdog_ms = %g: 0 (off) or 50..60000",
                         c->watchdog_ms);
  const char *ax = btf_kv_get(kv, "modbus.axis");
  if (ax && strcmp(ax, "wrapped") && strcmp(ax, "unwrapped"))
    return btf_error_set(err, BTF_EINVAL, "modbus.axis = '%s': expected wrapped or unwrapped", ax);
  c->wrapped = ax && !strcmp(ax, "wrapped");
  c->light_unit = (int)lu;
  c->stage_unit = (int)su;
  c->uri = btf_kv_get(kv, "modbus.uri");
  c->stage_uri = btf_kv_get(kv, "modbus.stage_uri");
  if (!c->stage_uri) c->stage_uri = c->uri;
  return 0;
}

int btf__modbus_check(const btf_kv_t *kv, btf_error_t *err)
{
  mb_cfg_t c;
  return cfg_read(kv, &c, err);
}

static int parse_int_in(const char *s, size_t n, long lo, long hi, long *out)
{
  char buf[32];
  if (n == 0 || n >= sizeof buf) return -1;
  memcpy(buf, s, n);
  buf[n] = 0;
  /* digits only: a sign or a space is not part of a unit number or a baud rate */
  if (buf[0] < '0' || buf[0] > '9') return -1;
  return btf_parse_long(buf, lo, hi, out);
}

/* Makes the libmodbus context a URI names (not connected yet). */
static int uri_context(const char *key, const char *uri, modbus_t **out, btf_error_t *err)
{
  *out = NULL;
  if (!uri || !*uri)
    return btf_error_set(err, BTF_EINVAL, "modbus: %s missing (tcp://HOST:PORT or rtu:DEVICE)",
                         key);
  if (strlen(uri) >= 500) return btf_error_set(err, BTF_EINVAL, "modbus: %s is too long", key);
  modbus_t *ctx = NULL;
  if (strncmp(uri, "tcp://", 6) == 0) {
    const char *h = uri + 6, *colon;
    char host[300], port[16];
    if (*h == '[') {
      const char *rb = strchr(h, ']');
      if (!rb || rb[1] != ':')
        return btf_error_set(err, BTF_EINVAL, "modbus: %s = '%s': [IPv6] needs ]:PORT", key, uri);
      snprintf(host, sizeof host, "%.*s", (int)(rb - h - 1), h + 1);
      colon = rb + 1;
    } else {
      colon = strrchr(h, ':');
      if (!colon || colon == h)
        return btf_error_set(err, BTF_EINVAL, "modbus: %s = '%s' is not tcp://HOST:PORT", key,
                             uri);
      snprintf(host, sizeof host, "%.*s", (int)(colon - h), h);
    }
    long p;
    if (!*host || parse_int_in(colon + 1, strlen(colon + 1), 1, 65535, &p))
      return btf_error_set(err, BTF_EINVAL, "modbus: %s = '%s': the port is not 1..65535", key,
                           uri);
    snprintf(port, sizeof port, "%ld", p);
    ctx = modbus_new_tcp_pi(host, port);
  } else if (strncmp(uri, "rtu:", 4) == 0) {
    const char *dev = uri + 4, *q = strchr(dev, '?');
    char path[512];
    size_t dn = q ? (size_t)(q - dev) : strlen(dev);
    if (dn == 0 || dn >= sizeof path)
      return btf_error_set(err, BTF_EINVAL, "modbus: %s = '%s' names no device", key, uri);
    memcpy(path, dev, dn);
    path[dn] = 0;
    long baud = 19200, data = 8, stop = 1;
    char parity = 'E';
    for (const char *p = q ? q + 1 : NULL; p && *p;) {
      const char *amp = strchr(p, '&'), *eq = strchr(p, '=');
      size_t n = amp ? (size_t)(amp - p) : strlen(p);
      if (!eq || eq > p + n)
        return btf_error_set(err, BTF_EINVAL, "modbus: %s = '%s': '%.*s' is not NAME=VALUE", key,
                             uri, (int)n, p);
      size_t kn = (size_t)(eq - p), vn = n - kn - 1;
      const char *v = eq + 1;
      int bad = 0;
      if (kn == 4 && !strncmp(p, "baud", 4))
        bad = parse_int_in(v, vn, 50, 4000000, &baud);
      else if (kn == 4 && !strncmp(p, "data", 4))
        bad = parse_int_in(v, vn, 5, 8, &data);
      else if (kn == 4 && !strncmp(p, "stop", 4))
        bad = parse_int_in(v, vn, 1, 2, &stop);
      else if (kn == 6 && !strncmp(p, "parity", 6)) {
        bad = vn != 1 || !strchr("NEO", v[0]);
        if (!bad) parity = v[0];
      } else
        return btf_error_set(err, BTF_EINVAL,
                             "modbus: %s = '%s': unknown parameter '%.*s' (baud, parity, data, "
                             "stop)",
                             key, uri, (int)kn, p);
      if (bad)
        return btf_error_set(err, BTF_EINVAL, "modbus: %s = '%s': bad value in '%.*s'", key, uri,
                             (int)n, p);
      p = amp ? amp + 1 : NULL;
    }
    ctx = modbus_new_rtu(path, (int)baud, parity, (int)data, (int)stop);
  } else {
    return btf_error_set(err, BTF_EINVAL,
                         "modbus: %s = '%s' is neither tcp://HOST:PORT nor rtu:DEVICE?...", key,
                         uri);
  }
  if (!ctx)
    return btf_error_set(err, BTF_EINVAL, "modbus: %s = '%s': %s", key, uri,
                         modbus_strerror(errno));
  *out = ctx;
  return 0;
}

/* ---- the bus ------------------------------------------------------------- */

static void bus_free(mb_bus_t *b)
{
  if (!b) return;
  if (b->ctx) {
    modbus_close(b->ctx);
    modbus_free(b->ctx);
  }
  pthread_mutex_destroy(&b->mu);
  free(b);
}

static int bus_open(const char *key, const char *uri, double timeout_ms, mb_bus_t **out,
                    btf_error_t *err)
{
  *out = NULL;
  mb_bus_t *b = calloc(1, sizeof *b);
  if (!b) return btf_error_set(err, BTF_ENOMEM, "modbus: out of memory");
  pthread_mutex_init(&b->mu, NULL);
  int rc = uri_context(key, uri, &b->ctx, err);
  if (rc) {
    pthread_mutex_destroy(&b->mu);
    free(b);
    return rc;
  }
  snprintf(b->uri, sizeof b->uri, "%s", uri);
  b->timeout_ms = timeout_ms;
  uint32_t us = (uint32_t)llround(timeout_ms * 1000);
  modbus_set_response_timeout(b->ctx, us / 1000000, us % 1000000);
  modbus_set_byte_timeout(b->ctx, us / 1000000, us % 1000000);
  modbus_set_error_recovery(b->ctx, MODBUS_ERROR_RECOVERY_NONE);
  if (modbus_connect(b->ctx) == -1) {
    int e = errno;
    bus_free(b);
    return btf_error_set(err, BTF_EDEVICE, "modbus: cannot open %s: %s", uri, modbus_strerror(e));
  }
  b->connected = 1;
  b->users = 1;
  *out = b;
  return 0;
}

/* The bus for uri: the family's when it has one open for it, else a new
 * one (entered into the family). */
static int bus_get(mb_dev_t *d, const char *key, const char *uri, double timeout_ms,
                   btf_error_t *err)
{
  if (d->fam)
    for (mb_bus_t *b = d->fam->buses; b; b = b->next)
      if (strcmp(b->uri, uri) == 0) {
        if (b->timeout_ms != timeout_ms)
          return btf_error_set(err, BTF_EINVAL, "modbus: two timeouts for one bus %s", uri);
        b->users++;
        d->bus = b;
        return 0;
      }
  int rc = bus_open(key, uri, timeout_ms, &d->bus, err);
  if (rc) return rc;
  if (d->fam) {
    d->bus->next = d->fam->buses;
    d->fam->buses = d->bus;
  }
  return 0;
}

static void bus_put(mb_dev_t *d)
{
  mb_bus_t *b = d->bus;
  d->bus = NULL;
  if (!b || --b->users > 0) return;
  if (d->fam)
    for (mb_bus_t **p = &d->fam->buses; *p; p = &(*p)->next)
      if (*p == b) {
        *p = b->next;
        break;
      }
  bus_free(b);
}

/* Before each request: reconnect after a drop (once; counted), flush what
 * a timed-out request may still deliver, select the unit. */
static int bus_begin(mb_dev_t *d, btf_error_t *err)
{
  mb_bus_t *b = d->bus;
  if (!b->connected) {
    if (modbus_connect(b->ctx) == -1) {
      int e = errno;
      modbus_close(b->ctx);
      return btf_error_set(err, BTF_ETIMEDOUT, "modbus %s: reconnect failed: %s", b->uri,
                           modbus_strerror(e));
    }
    b->connected = 1;
    b->dirty = 0;
    b->n.reconnects++;
    BTF_INFO("rig", "modbus %s: reconnected (%ld so far)", b->uri, b->n.reconnects);
  }
  if (b->dirty) {
    modbus_flush(b->ctx);
    b->dirty = 0;
  }
  modbus_set_slave(b->ctx, d->unit);
  b->n.requests++;
  return 0;
}

/* Maps the errno of a failed libmodbus call to our codes (see the top). */
static int bus_fail(mb_dev_t *d, const char *what, btf_error_t *err)
{
  int e = errno;
  mb_bus_t *b = d->bus;
  const char *dev = d->is_stage ? "turntable" : "dome";
  if (e == ETIMEDOUT) {
    b->n.timeouts++;
    b->dirty = 1;
    return btf_error_set(err, BTF_ETIMEDOUT, "modbus %s: %s unit %d: no answer to %s in %g ms",
                         b->uri, dev, d->unit, what, b->timeout_ms);
  }
  if (e > MODBUS_ENOBASE && e <= EMBXGTAR) {
    b->n.exceptions++;
    return btf_error_set(err, BTF_EDEVICE, "modbus %s: %s unit %d rejected %s: exception %d (%s)",
                         b->uri, dev, d->unit, what, e - MODBUS_ENOBASE, modbus_strerror(e));
  }
  if (e >= EMBBADCRC && e <= EMBBADSLAVE) {
    b->n.bad_replies++;
    b->dirty = 1;
    return btf_error_set(err, BTF_EDEVICE, "modbus %s: %s unit %d: bad reply to %s (%s)", b->uri,
                         dev, d->unit, what, modbus_strerror(e));
  }
  modbus_close(b->ctx);
  b->connected = 0;
  return btf_error_set(err, BTF_ETIMEDOUT,
                       "modbus %s: %s unit %d: link lost during %s (%s); reconnecting on the "
                       "next op",
                       b->uri, dev, d->unit, what, modbus_strerror(e));
}

enum { OP_RD_IN, OP_WR_REG, OP_WR_REGS, OP_WR_BITS };

/* One request, sent again while the device answers that it is busy (6)
 * or has acknowledged a long command (5), for at most busy_s (top). */
static int call(mb_dev_t *d, int op, int addr, int nb, void *p, uint16_t v, const char *what,
                btf_error_t *err)
{
  double wait = 0.01, spent = 0;
  for (;;) {
    pthread_mutex_lock(&d->bus->mu);
    int rc = bus_begin(d, err);
    if (rc) {
      pthread_mutex_unlock(&d->bus->mu);
      return rc;
    }
    modbus_t *ctx = d->bus->ctx;
    const int got = op == OP_RD_IN   ? modbus_read_input_registers(ctx, addr, nb, p)
                    : op == OP_WR_REG ? modbus_write_register(ctx, addr, v)
                    : op == OP_WR_REGS ? modbus_write_registers(ctx, addr, nb, p)
                                       : modbus_write_bits(ctx, addr, nb, p);
    if (got == (op == OP_WR_REG ? 1 : nb)) {
      pthread_mutex_unlock(&d->bus->mu);
      return 0;
    }
    const int e = errno;
    if (e != EMBXSBUSY && e != EMBXACK) {
      rc = bus_fail(d, what, err);
      pthread_mutex_unlock(&d->bus->mu);
      return rc;
    }
    d->bus->n.busy++;
    pthread_mutex_unlock(&d->bus->mu);
    if (spent >= d->busy_s)
      return btf_error_set(err, BTF_ETIMEDOUT,
                           "modbus %s: %s unit %d answered %s (exception %d) to %s for %.2g s",
                           d->bus->uri, d->is_stage ? "turntable" : "dome", d->unit,
                           e == EMBXSBUSY ? "busy" : "acknowledge", e - MODBUS_ENOBASE, what,
                           spent);
    const double t = fmin(wait, d->busy_s - spent);
    struct timespec ts = {(time_t)t, (long)((t - (time_t)t) * 1e9)};
    nanosleep(&ts, NULL);
    spent += t;
    wait = fmin(2 * wait, 0.2);
  }
}

static int rd_in(mb_dev_t *d, int addr, int nb, uint16_t *dst, const char *what, btf_error_t *err)
{
  return call(d, OP_RD_IN, addr, nb, dst, 0, what, err);
}

static int wr_reg(mb_dev_t *d, int addr, uint16_t v, const char *what, btf_error_t *err)
{
  return call(d, OP_WR_REG, addr, 1, NULL, v, what, err);
}

static int wr_regs(mb_dev_t *d, int addr, int nb, const uint16_t *v, const char *what,
                   btf_error_t *err)
{
  return call(d, OP_WR_REGS, addr, nb, (void *)v, 0, what, err);
}

static int wr_bits(mb_dev_t *d, int addr, int nb, const uint8_t *v, const char *what,
                   btf_error_t *err)
{
  return call(d, OP_WR_BITS, addr, nb, (void *)v, 0, what, err);
}

/* Waits poll_s; cancellable waits return BTF_ECANCELED when the owner's
 * cancel flag is set, the others always sleep (safety actions). */
static int nap(mb_dev_t *d, int cancellable)
{
  if (cancellable) return btf__rig_sleep(d->owner, d->poll_s);
  if (d->poll_s > 0) {
    struct timespec ts = {(time_t)d->poll_s, (long)((d->poll_s - (time_t)d->poll_s) * 1e9)};
    nanosleep(&ts, NULL);
  }
  return 0;
}

/* ---- dome ----------------------------------------------------------------- */

static void fault_reason(uint16_t status, uint16_t temp, char *buf, size_t n)
{
  size_t at = 0;
  buf[0] = 0;
  if (status & MB_ST_INTERLOCK) at += (size_t)snprintf(buf + at, n - at, "interlock open");
  if ((status & MB_ST_OVERTEMP) && at < n)
    at += (size_t)snprintf(buf + at, n - at, "%sover-temperature (%.1f degC)", at ? ", " : "",
                           (int16_t)temp / 10.0);
  if ((status & MB_ST_OVERCURRENT) && at < n)
    snprintf(buf + at, n - at, "%sover-current", at ? ", " : "");
}

/* Reads 1001..1003 until the sequence number differs from seq0. With
 * stop_on_fault, returns 1 as soon as a fault bit shows (st holds the
 * read). Bounded by timeout_s. */
static int wait_seq(mb_dev_t *d, uint16_t seq0, double timeout_s, int stop_on_fault,
                    int cancellable, uint16_t st[3], btf_error_t *err)
{
  const double t0 = btf_now_s();
  for (;;) {
    int rc = rd_in(d, MB_IN_SEQ, 3, st, "the sequence read", err);
    if (rc) return rc;
    if (stop_on_fault && (st[1] & MB_ST_FAULTS)) return 1;
    if (st[0] != seq0) return 0;
    if (btf_now_s() - t0 > timeout_s)
      return btf_error_set(err, BTF_ETIMEDOUT,
                           "modbus %s: dome unit %d did not confirm the apply within %g s "
                           "(sequence still %u)",
                           d->bus->uri, d->unit, timeout_s, seq0);
    if ((rc = nap(d, cancellable))) return btf_error_set(err, rc, "modbus: dome wait cancelled");
  }
}

/* Waits while the dome is busy (ready bit clear, no fault): an earlier
 * apply still settling. st is refreshed. */
static int wait_ready(mb_dev_t *d, int cancellable, uint16_t st[3], btf_error_t *err)
{
  const double t0 = btf_now_s();
  while (!(st[1] & MB_ST_READY) && !(st[1] & MB_ST_FAULTS)) {
    if (btf_now_s() - t0 > d->apply_timeout_s)
      return btf_error_set(err, BTF_ETIMEDOUT, "modbus %s: dome unit %d not ready within %g s",
                           d->bus->uri, d->unit, d->apply_timeout_s);
    int rc = nap(d, cancellable);
    if (rc) return btf_error_set(err, rc, "modbus: dome wait cancelled");
    if ((rc = rd_in(d, MB_IN_SEQ, 3, st, "the status read", err))) return rc;
  }
  return 0;
}

/* All coils off, applied and confirmed; never cancelled. */
static int dome_off(mb_dev_t *d, btf_error_t *err)
{
  uint8_t zero[MB_MAX_LED] = {0};
  uint16_t st[3];
  int rc;
  d->pend = 0; /* an off moves the sequence too: an earlier apply can no longer be told */
  if ((rc = wr_bits(d, 0, d->n_led, zero, "the coil write (off)", err)) ||
      (rc = rd_in(d, MB_IN_SEQ, 3, st, "the status read", err)) ||
      (rc = wait_ready(d, 0, st, err)) ||
      (rc = wr_reg(d, MB_REG_APPLY, 1, "the apply command (off)", err)) ||
      (rc = wait_seq(d, st[0], d->apply_timeout_s, 0, 0, st, err)))
    return rc;
  memset(d->coils, 0, sizeof d->coils);
  return 0;
}

/* A fault bit is set: LEDs off, then BTF_ESTATE with the reason. */
static int dome_fault(mb_dev_t *d, const uint16_t st[3], btf_error_t *err)
{
  char reason[160];
  fault_reason(st[1], st[2], reason, sizeof reason);
  btf_error_t e2 = {0};
  int rc = dome_off(d, &e2);
  if (rc)
    return btf_error_set(err, BTF_ESTATE, "dome: %s (turning the LEDs off failed: %s)", reason,
                         e2.msg);
  return btf_error_set(err, BTF_ESTATE, "dome: %s (LEDs turned off)", reason);
}

static int light_apply(void *self, const float *drive, int n_led, int pattern_id, double *rig_s,
                       btf_error_t *err)
{
  mb_dev_t *d = self;
  const double t0 = btf_now_s();
  if (rig_s) *rig_s = 0;
  if (!drive || n_led != d->n_led)
    return btf_error_set(err, BTF_EINVAL, "modbus light: %d drive levels for %d LEDs", n_led,
                         d->n_led);
  for (int l = 0; l < n_led; l++)
    if (!(drive[l] >= 0 && drive[l] <= 1))
      return btf_error_set(err, BTF_EINVAL, "modbus light: drive[%d] = %g not in [0, 1]", l,
                           drive[l]);
  uint16_t st[3];
  int rc = rd_in(d, MB_IN_SEQ, 3, st, "the status read", err);
  if (!rc && (st[1] & MB_ST_FAULTS)) rc = dome_fault(d, st, err);
  if (rc) goto out;
  for (int l = 0; l < n_led; l++) {
    d->coils[l] = drive[l] > 0;
    d->levels[l] = (uint16_t)lrint((double)drive[l] * 65535.0);
  }
  /* a retry of an apply whose confirmation was lost: if the sequence moved
   * on by one since, the controller latched it, and sending it again
   * would latch it twice (the settle restarts, and the sequence skips) */
  if (d->pend) {
    const int same = !memcmp(d->pend_coils, d->coils, (size_t)n_led) &&
                     !memcmp(d->pend_levels, d->levels, sizeof(uint16_t) * (size_t)n_led);
    d->pend = 0;
    if (same && st[0] == (uint16_t)(d->pend_seq0 + 1)) {
      BTF_INFO("rig", "modbus %s: dome unit %d had latched the unconfirmed apply (sequence %u): "
               "not applied again", d->bus->uri, d->unit, st[0]);
      goto out;
    }
  }
  if ((rc = wr_bits(d, 0, n_led, d->coils, "the coil write", err))) goto out;
  for (int a = 0; a < n_led; a += MODBUS_MAX_WRITE_REGISTERS) {
    int nb = n_led - a < MODBUS_MAX_WRITE_REGISTERS ? n_led - a : MODBUS_MAX_WRITE_REGISTERS;
    if ((rc = wr_regs(d, a, nb, d->levels + a, "the drive level write", err))) goto out;
  }
  if (!(st[1] & MB_ST_READY) && (rc = wait_ready(d, 1, st, err))) goto out;
  if (st[1] & MB_ST_FAULTS) {
    rc = dome_fault(d, st, err);
    goto out;
  }
  d->pend = 1;
  d->pend_seq0 = st[0];
  memcpy(d->pend_coils, d->coils, (size_t)n_led);
  memcpy(d->pend_levels, d->levels, sizeof(uint16_t) * (size_t)n_led);
  if ((rc = wr_reg(d, MB_REG_APPLY, 1, "the apply command", err))) goto out;
  rc = wait_seq(d, st[0], d->apply_timeout_s, 1, 1, st, err);
  /* confirmed one way or the other: the sequence moved, or a fault holds */
  if (rc != BTF_ETIMEDOUT && rc != BTF_ECANCELED) d->pend = 0;
  if (rc == 1 || (!rc && (st[1] & MB_ST_FAULTS))) rc = dome_fault(d, st, err);
out:
  if (rig_s) *rig_s = btf_now_s() - t0;
  return rc;
}

static int light_off(void *self, btf_error_t *err) { return dome_off(self, err); }

/* The dome clears the ready bit from the latch until the LEDs have
 * settled (and while a fault holds); the executor moves the stage and sets
 * the first exposure meanwhile, then waits here. */
static int light_wait_ready(void *self, double *rig_s, btf_error_t *err)
{
  mb_dev_t *d = self;
  const double t0 = btf_now_s();
  uint16_t st[3];
  int rc = rd_in(d, MB_IN_SEQ, 3, st, "the status read", err);
  if (!rc) rc = wait_ready(d, 1, st, err);
  if (!rc && (st[1] & MB_ST_FAULTS)) rc = dome_fault(d, st, err);
  if (rig_s) *rig_s = btf_now_s() - t0;
  return rc;
}

static int light_status(void *self, btf_light_status_t *s, btf_error_t *err)
{
  mb_dev_t *d = self;
  uint16_t st[3];
  int rc = rd_in(d, MB_IN_SEQ, 3, st, "the status read", err);
  if (rc) return rc;
  memset(s, 0, sizeof *s);
  s->seq = st[0];
  s->ready = !!(st[1] & MB_ST_READY);
  s->over_temp = !!(st[1] & MB_ST_OVERTEMP);
  s->over_current = !!(st[1] & MB_ST_OVERCURRENT);
  s->fault_latched = !!(st[1] & MB_ST_LATCHED);
  s->watchdog_cut = !!(st[1] & MB_ST_WATCHDOG);
  s->interlock_open = !!(st[1] & MB_ST_INTERLOCK);
  s->temperature_c = (int16_t)st[2] / 10.0;
  return 0;
}

/* ---- open / close (both roles) ------------------------------------------- */

/* Every wd_ms / 4: one write of holding 1002 (a counter). A failed one is
 * logged once per run of failures; the ops see the bus's state for
 * themselves. */
static void *wd_main(void *p)
{
  mb_dev_t *d = p;
  const double period = d->wd_ms / 4000.0;
  uint16_t beat = 0;
  int failing = 0;
  pthread_mutex_lock(&d->wd_mu);
  while (!d->wd_stop) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    const double t = ts.tv_sec + ts.tv_nsec * 1e-9 + period;
    ts.tv_sec = (time_t)t;
    ts.tv_nsec = (long)((t - (double)ts.tv_sec) * 1e9);
    pthread_cond_timedwait(&d->wd_cv, &d->wd_mu, &ts);
    if (d->wd_stop) break;
    pthread_mutex_unlock(&d->wd_mu);
    btf_error_t e = {0};
    const int rc = wr_reg(d, MB_REG_WD_BEAT, beat++, "the watchdog heartbeat", &e);
    if (rc && !failing)
      BTF_WARN("rig", "%s (the controller's watchdog cuts the LEDs after %d ms without one)",
               e.msg, d->wd_ms);
    else if (!rc && failing)
      BTF_INFO("rig", "modbus %s: dome unit %d: heartbeats go through again", d->bus->uri,
               d->unit);
    failing = rc != 0;
    pthread_mutex_lock(&d->wd_mu);
  }
  pthread_mutex_unlock(&d->wd_mu);
  return NULL;
}

static void dev_close(void *self)
{
  mb_dev_t *d = self;
  if (!d) return;
  if (d->wd_thread) {
    pthread_mutex_lock(&d->wd_mu);
    d->wd_stop = 1;
    pthread_cond_signal(&d->wd_cv);
    pthread_mutex_unlock(&d->wd_mu);
    pthread_join(d->wd_thr, NULL);
    /* disarmed, so a closed rig is not a silent host (best effort: a
     * controller that does not answer now cuts the LEDs on its own) */
    btf_error_t e = {0};
    if (wr_reg(d, MB_REG_WD_MS, 0, "the watchdog disarm", &e))
      BTF_WARN("rig", "%s", e.msg);
  }
  if (d->wd_ms) {
    pthread_cond_destroy(&d->wd_cv);
    pthread_mutex_destroy(&d->wd_mu);
  }
  bus_put(d);
  if (d->fam && --d->fam->users == 0) {
    if (d->fam->slot) *d->fam->slot = NULL;
    free(d->fam);
  }
  free(d);
}

static int dev_open(void **self, const btf_rigdev_cfg_t *cfg, int is_stage, btf_error_t *err)
{
  *self = NULL;
  if (!cfg || !cfg->rig || !cfg->kv)
    return btf_error_set(err, BTF_EINVAL, "modbus: missing geometry or settings");
  mb_cfg_t c;
  int rc = cfg_read(cfg->kv, &c, err);
  if (rc) return rc;
  if (!is_stage && (cfg->rig->n_led < 1 || cfg->rig->n_led > MB_MAX_LED))
    return btf_error_set(err, BTF_ERANGE, "modbus: the rig has %d LEDs; the dome map holds 1..%d",
                         cfg->rig->n_led, MB_MAX_LED);
  mb_dev_t *d = calloc(1, sizeof *d);
  if (!d) return btf_error_set(err, BTF_ENOMEM, "modbus: out of memory");
  d->magic = MB_MAGIC;
  d->is_stage = is_stage;
  d->owner = cfg->owner;
  d->unit = is_stage ? c.stage_unit : c.light_unit;
  d->apply_timeout_s = c.apply_timeout_s;
  d->busy_s = c.busy_s;
  d->wrapped = c.wrapped;
  d->move_timeout_s = c.move_timeout_s;
  d->home_timeout_s = c.home_timeout_s;
  d->poll_s = c.poll_ms / 1000.0;
  d->n_led = cfg->rig->n_led;
  void **slot = btf__rigdev_slot(cfg->owner, "modbus");
  if (slot) {
    if (!*slot) {
      mb_family_t *f = calloc(1, sizeof *f);
      if (!f) {
        free(d);
        return btf_error_set(err, BTF_ENOMEM, "modbus: out of memory");
      }
      f->slot = slot;
      *slot = f;
    }
    d->fam = *slot;
    d->fam->users++;
  }
  const char *key = is_stage && btf_kv_get(cfg->kv, "modbus.stage_uri") ? "modbus.stage_uri"
                                                                         : "modbus.uri";
  const char *uri = is_stage ? c.stage_uri : c.uri;
  if ((rc = bus_get(d, key, uri ? uri : "", c.timeout_ms, err))) goto fail;
  /* Probe: the unit answers, and (the dome) has the rig's LEDs. */
  uint16_t st[3];
  if (is_stage) {
    rc = rd_in(d, 0, 3, st, "the probe read", err);
  } else {
    pthread_mutex_lock(&d->bus->mu);
    rc = bus_begin(d, err);
    if (!rc && modbus_read_bits(d->bus->ctx, 0, d->n_led, d->coils) != d->n_led)
      rc = bus_fail(d, "the probe read of the coils", err);
    pthread_mutex_unlock(&d->bus->mu);
    if (!rc) rc = rd_in(d, MB_IN_SEQ, 3, st, "the probe read", err);
  }
  if (rc) goto fail;
  if (!is_stage && c.watchdog_ms == 0) {
    /* off: disarm one a crashed host may have left armed, which would
     * otherwise cut every pattern this host applies; a controller without
     * the watchdog refuses the write (exception 2), which is as good */
    btf_error_t e2 = {0};
    if (wr_reg(d, MB_REG_WD_MS, 0, "the watchdog disarm", &e2) && !strstr(e2.msg, "exception 2"))
      BTF_INFO("rig", "%s", e2.msg);
  }
  if (!is_stage && c.watchdog_ms > 0) {
    d->wd_ms = (int)c.watchdog_ms;
    pthread_mutex_init(&d->wd_mu, NULL);
    pthread_cond_init(&d->wd_cv, NULL);
    if ((rc = wr_reg(d, MB_REG_WD_MS, (uint16_t)d->wd_ms, "the watchdog timeout", err))) {
      char why[sizeof err->msg];
      snprintf(why, sizeof why, "%s", err->msg);
      btf_error_set(err, rc, "%s: a dome controller without the watchdog (holding 1001, "
                    "docs/hardware.md) needs modbus.watchdog_ms = 0", why);
      goto fail;
    }
    if (pthread_create(&d->wd_thr, NULL, wd_main, d)) {
      rc = btf_error_set(err, BTF_ENOMEM, "modbus: cannot start the watchdog heartbeat");
      goto fail;
    }
    d->wd_thread = 1;
  }
  BTF_INFO("rig", "modbus: %s unit %d on %s", is_stage ? "turntable" : "dome", d->unit,
           d->bus->uri);
  *self = d;
  return 0;
fail:
  dev_close(d);
  return rc;
}

static int light_open(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  return dev_open(self, cfg, 0, err);
}

const btf_light_ops_t btf__modbus_light_ops = {
  .name = "modbus", .open = light_open, .apply = light_apply, .off = light_off,
  .wait_ready = light_wait_ready,
  .status = light_status, .close = dev_close,
};

/* ---- turntable -------------------------------------------------------------- */

static int rd_stage(mb_dev_t *d, int32_t *pos_mdeg, int *state, btf_error_t *err)
{
  uint16_t r[3];
  int rc = rd_in(d, 0, 3, r, "the position read", err);
  if (rc) return rc;
  *pos_mdeg = (int32_t)(((uint32_t)r[0] << 16) | r[1]);
  *state = r[2];
  if (*state > 3)
    return btf_error_set(err, BTF_EDEVICE, "modbus %s: turntable unit %d reports state %d (0..3)",
                         d->bus->uri, d->unit, *state);
  return 0;
}

/* x mdeg the shorter way round, in (-180000, 180000] */
static int64_t circ_mdeg(int64_t x)
{
  x = ((x % 360000) + 360000) % 360000;
  return x > 180000 ? x - 360000 : x;
}

/* pos - target in mdeg: plain on a continuous axis, the shorter way round
 * on a wrapped one */
static int64_t off_target(const mb_dev_t *d, int64_t pos, int64_t target)
{
  return d->wrapped ? circ_mdeg(pos - target) : pos - target;
}

/* Polls until idle at target (to MB_TOL_MDEG). */
static int wait_at(mb_dev_t *d, int64_t target, double timeout_s, const char *what,
                   btf_error_t *err)
{
  const double t0 = btf_now_s();
  int seen_busy = 0;
  for (;;) {
    int32_t pos;
    int state, rc = rd_stage(d, &pos, &state, err);
    if (rc) return rc;
    double el = btf_now_s() - t0;
    if (state == 3)
      return btf_error_set(err, BTF_EDEVICE, "modbus %s: turntable unit %d in fault during %s "
                           "(at %.3f deg)",
                           d->bus->uri, d->unit, what, pos / 1000.0);
    if (state == 0) {
      if (llabs(off_target(d, pos, target)) <= MB_TOL_MDEG) return 0;
      if (seen_busy || el > MB_START_GRACE_S)
        return btf_error_set(err, BTF_EDEVICE,
                             "modbus %s: turntable unit %d stopped at %.3f deg during %s (target "
                             "%.3f deg)",
                             d->bus->uri, d->unit, pos / 1000.0, what, target / 1000.0);
    } else {
      seen_busy = 1;
    }
    if (el > timeout_s) {
      btf_error_t e2;
      wr_reg(d, 2, 3, "the stop command", &e2);
      return btf_error_set(err, BTF_ETIMEDOUT,
                           "modbus %s: turntable unit %d: %s not done within %g s (at %.3f deg; "
                           "stopped)",
                           d->bus->uri, d->unit, what, timeout_s, pos / 1000.0);
    }
    if ((rc = nap(d, 1))) return btf_error_set(err, rc, "modbus: turntable %s cancelled", what);
  }
}

static int stage_home(void *self, double *rig_s, btf_error_t *err)
{
  mb_dev_t *d = self;
  const double t0 = btf_now_s();
  int rc = wr_reg(d, 2, 2, "the home command", err);
  if (!rc) rc = wait_at(d, 0, d->home_timeout_s, "homing", err);
  if (!rc) d->homed = 1;
  if (rig_s) *rig_s = btf_now_s() - t0;
  return rc;
}

static int stage_move(void *self, double angle_deg, double *rig_s, btf_error_t *err)
{
  mb_dev_t *d = self;
  const double t0 = btf_now_s();
  if (rig_s) *rig_s = 0;
  if (!isfinite(angle_deg) || fabs(angle_deg) > 1e6)
    return btf_error_set(err, BTF_EINVAL, "modbus stage: target %g deg", angle_deg);
  if (!d->homed) return btf_error_set(err, BTF_ESTATE, "modbus stage: not homed (home first)");
  int32_t pos;
  int state, rc = rd_stage(d, &pos, &state, err);
  if (rc) goto out;
  if (state == 3) {
    rc = btf_error_set(err, BTF_EDEVICE, "modbus %s: turntable unit %d in fault (at %.3f deg)",
                       d->bus->uri, d->unit, pos / 1000.0);
    goto out;
  }
  int64_t want = llround(fmod(angle_deg, 360.0) * 1000.0);
  const int64_t delta = circ_mdeg(want - (int64_t)pos);
  /* continuous: the absolute target says the way; wrapped: the angle itself */
  int64_t target = d->wrapped ? ((want % 360000) + 360000) % 360000 : (int64_t)pos + delta;
  if (target > INT32_MAX || target < INT32_MIN) {
    rc = btf_error_set(err, BTF_ERANGE, "modbus stage: axis position %d mdeg too far out; home",
                       pos);
    goto out;
  }
  if (state == 0 && llabs(delta) <= MB_TOL_MDEG) goto out;
  uint32_t u = (uint32_t)(int32_t)target;
  uint16_t w[3] = {(uint16_t)(u >> 16), (uint16_t)(u & 0xffff), 1};
  if ((rc = wr_regs(d, 0, 3, w, "the move command", err))) goto out;
  rc = wait_at(d, target, d->move_timeout_s, "the move", err);
out:
  if (rig_s) *rig_s = btf_now_s() - t0;
  return rc;
}

static int stage_stop(void *self, btf_error_t *err)
{
  mb_dev_t *d = self;
  int rc = wr_reg(d, 2, 3, "the stop command", err);
  const double t0 = btf_now_s();
  while (!rc) {
    int32_t pos;
    int state;
    if ((rc = rd_stage(d, &pos, &state, err))) break;
    if (state != 1 && state != 2) break;
    if (btf_now_s() - t0 > MB_STOP_WAIT_S)
      return btf_error_set(err, BTF_ETIMEDOUT, "modbus %s: turntable unit %d still moving %g s "
                           "after stop",
                           d->bus->uri, d->unit, MB_STOP_WAIT_S);
    nap(d, 0);
  }
  return rc;
}

static int stage_position(void *self, double *angle_deg, btf_error_t *err)
{
  mb_dev_t *d = self;
  int32_t pos;
  int state, rc = rd_stage(d, &pos, &state, err);
  if (rc) return rc;
  int64_t m = (((int64_t)pos % 360000) + 360000) % 360000;
  *angle_deg = m / 1000.0;
  return 0;
}

static int stage_open(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  return dev_open(self, cfg, 1, err);
}

const btf_stage_ops_t btf__modbus_stage_ops = {
  .name = "modbus", .open = stage_open, .home = stage_home, .move = stage_move,
  .stop = stage_stop, .position = stage_position, .close = dev_close,
};

int btf__modbus_counters(const void *self, btf_modbus_counters_t *out)
{
  const mb_dev_t *d = self;
  if (!d || !out || d->magic != MB_MAGIC || !d->bus) return BTF_EINVAL;
  *out = d->bus->n;
  return 0;
}
