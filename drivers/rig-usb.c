/* rig-usb.c — the stage backend "usb": a rotation stage on USB bulk
 * endpoints (libusb-1.0), standing in for the Modbus turntable (DESIGN §4).
 *
 * Protocol. One request frame on the bulk OUT endpoint, one reply frame on
 * the bulk IN endpoint, strictly alternating; both 12 bytes, little-endian:
 *
 *   request (host -> stage)            reply (stage -> host)
 *   off size field                     off size field
 *   0   2    magic 0x5442 ("BT")       0   2    magic 0x5442
 *   2   1    cmd                       2   1    cmd | 0x80 (echo)
 *   3   1    seq                       3   1    seq (echo)
 *   4   4    arg, int32                4   4    angle, int32 millidegrees,
 *   8   1    dir, int8                          0..359999
 *   9   1    0 (reserved)              8   1    state
 *   10  2    crc16 of bytes 0..9       9   1    flags
 *                                      10  2    crc16 of bytes 0..9
 *
 *   cmd  name    arg                         dir              the stage
 *   1    MOVE    target, millideg 0..359999  +1 / -1 (0xFF)   starts moving
 *   2    HOME    0                           0                starts homing
 *   3    STOP    0                           0                stops (decelerates)
 *   4    STATUS  0                           0                only replies
 *
 *   state: 0 idle, 1 moving, 2 homing, 3 fault (the Modbus turntable's).
 *   flags: bit 0 homed (since power-on), bit 1 rejected (the command was
 *   not accepted: a move before homing, a target out of range, a move
 *   while in fault); bits 2-7 zero.
 *   crc16: CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected,
 *   no final xor; "123456789" -> 0x29B1), stored little-endian.
 *   seq: 1 for the first request after open, +1 per request, mod 256.
 *   dir: the way round for MOVE, +1 = increasing angle; the host chooses
 *   the shorter way (exactly 180 deg goes +1).
 *
 * Every reply is checked: 12 bytes, magic, crc, the command echo, the
 * sequence echo, state 0..3, angle in range, no unknown flag bits; any
 * mismatch is BTF_EDEVICE naming what was wrong (a reply is never used in
 * part). A reply with another seq is an error too, with one exception:
 * after a reply timed out, that reply may still arrive, ahead of the next
 * request's. So while one may be late, a well-formed reply whose seq is one
 * of the last 16 requests' is dropped (logged) and the next read taken;
 * the right seq ends the wait for it.
 *
 * Ops. move = STATUS (where it is; not homed -> BTF_ESTATE; already within
 * 0.01 deg -> done) -> MOVE -> STATUS every poll interval until idle; idle
 * more than 0.01 deg from the target, fault or rejected = BTF_EDEVICE; no
 * idle within usb.move_timeout_s = BTF_ETIMEDOUT (the stage is left going
 * to the target; a retried move sends the target again). home = HOME ->
 * STATUS polls until idle and homed, then the angle must be 0 (to 0.01
 * deg), within usb.home_timeout_s. stop = STOP, acknowledged. position =
 * STATUS. *rig_s is the measured wall time of the op. Waits poll the
 * owner's cancel flag (BTF_ECANCELED; the executor then stops the stage).
 *
 * Transfers. Each transfer waits at most usb.timeout_ms: no answer in that
 * time is BTF_ETIMEDOUT (retryable); a device gone, a stall, a short OUT or
 * any other libusb error is BTF_EDEVICE.
 *
 * Keys (any other "usb.*" key is BTF_EINVAL naming it):
 *   usb.vid, usb.pid     required: hexadecimal ids, "1209" or "0x1209"
 *   usb.serial           optional: the device's serial number string; read
 *                        from sysfs (the kernel's copy, no control
 *                        transfer), else from the string descriptor
 *   usb.timeout_ms       per transfer, 1..60000, default 500
 *   usb.move_timeout_s   bound on a move, 0.01..3600, default 30
 *   usb.home_timeout_s   bound on homing, 0.01..3600, default 60
 *   usb.poll_ms          status poll interval, 1..10000, default 20
 * Several devices with the ids and no usb.serial is BTF_EINVAL (ambiguous);
 * none is BTF_ENOTFOUND listing what was found. The device must have
 * interface 0 with one bulk OUT and one bulk IN endpoint; open claims it
 * (detaching a kernel driver where libusb can) and sends one STATUS, so a
 * device that does not speak the protocol fails at open.
 *
 * Invariants. One libusb context per backend; the handle, the claimed
 * interface and the sequence counter belong to the owner thread.
 */
#include "drivers/rig.h"
#include "drivers/rig-private.h"

#include <errno.h>
#include <libusb.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#define USB_MAGIC 0x5442u
#define USB_FRAME 12
#define MDEG_FULL 360000
#define MDEG_TOL 10              /* 0.01 deg, rig.h */

enum { CMD_MOVE = 1, CMD_HOME = 2, CMD_STOP = 3, CMD_STATUS = 4 };
enum { ST_IDLE = 0, ST_MOVING = 1, ST_HOMING = 2, ST_FAULT = 3 };
#define FLAG_HOMED 0x01u
#define FLAG_REJECTED 0x02u

static const char *const usb_keys[] = {"usb.vid",        "usb.pid",          "usb.serial",
                                       "usb.timeout_ms", "usb.move_timeout_s",
                                       "usb.home_timeout_s", "usb.poll_ms"};
#define N_USB_KEYS (sizeof usb_keys / sizeof usb_keys[0])

typedef struct usb_stage {
  btf_rigdev_t *owner;
  libusb_context *ctx;
  libusb_device_handle *h;
  int claimed;
  unsigned char ep_out, ep_in;
  uint16_t vid, pid;
  char serial[128];
  unsigned timeout_ms;
  double move_timeout_s, home_timeout_s, poll_s;
  uint8_t seq;                 /* of the last request sent */
  int late;                    /* a reply timed out and may still come */
} usb_stage_t;

typedef struct reply {
  int32_t angle_mdeg;
  int state;
  unsigned flags;
} reply_t;

static const char *const state_names[4] = {"idle", "moving", "homing", "fault"};

/* ---- frames ------------------------------------------------------------- */

static uint16_t crc16_ccitt(const unsigned char *p, size_t n)
{
  uint16_t crc = 0xFFFF;
  for (size_t i = 0; i < n; i++) {
    crc ^= (uint16_t)p[i] << 8;
    for (int b = 0; b < 8; b++) crc = crc & 0x8000 ? (uint16_t)(crc << 1) ^ 0x1021 : crc << 1;
  }
  return crc;
}

static void put_le32(unsigned char *p, uint32_t v)
{
  p[0] = (unsigned char)v, p[1] = (unsigned char)(v >> 8), p[2] = (unsigned char)(v >> 16),
  p[3] = (unsigned char)(v >> 24);
}

static uint32_t get_le32(const unsigned char *p)
{
  return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static void build_request(unsigned char f[USB_FRAME], int cmd, uint8_t seq, int32_t arg, int dir)
{
  f[0] = USB_MAGIC & 0xFF;
  f[1] = USB_MAGIC >> 8;
  f[2] = (unsigned char)cmd;
  f[3] = seq;
  put_le32(f + 4, (uint32_t)arg);
  f[8] = (unsigned char)(int8_t)dir;
  f[9] = 0;
  uint16_t c = crc16_ccitt(f, 10);
  f[10] = c & 0xFF;
  f[11] = c >> 8;
}

static const char *cmd_name(int cmd)
{
  return cmd == CMD_MOVE ? "MOVE" : cmd == CMD_HOME ? "HOME" : cmd == CMD_STOP ? "STOP" : "STATUS";
}

static int parse_reply(const unsigned char *f, int n, int cmd, uint8_t seq, reply_t *r,
                       btf_error_t *err)
{
  const char *c = cmd_name(cmd);
  if (n != USB_FRAME)
    return btf_error_set(err, BTF_EDEVICE, "usb stage: %s reply is %d bytes (want %d)", c, n,
                         USB_FRAME);
  unsigned magic = f[0] | (unsigned)f[1] << 8;
  if (magic != USB_MAGIC)
    return btf_error_set(err, BTF_EDEVICE, "usb stage: %s reply has bad magic 0x%04x (want 0x%04x)",
                         c, magic, USB_MAGIC);
  uint16_t want = crc16_ccitt(f, 10), got = (uint16_t)(f[10] | f[11] << 8);
  if (want != got)
    return btf_error_set(err, BTF_EDEVICE,
                         "usb stage: %s reply has a bad checksum 0x%04x (computed 0x%04x)", c,
                         got, want);
  if (f[2] != (0x80 | cmd))
    return btf_error_set(err, BTF_EDEVICE,
                         "usb stage: %s reply echoes command 0x%02x (want 0x%02x)", c, f[2],
                         0x80 | cmd);
  if (f[3] != seq)
    return btf_error_set(err, BTF_EDEVICE,
                         "usb stage: %s reply has sequence %u, the request had %u (stale or "
                         "foreign reply)",
                         c, f[3], seq);
  int32_t a = (int32_t)get_le32(f + 4);
  if (f[8] > ST_FAULT)
    return btf_error_set(err, BTF_EDEVICE, "usb stage: %s reply has unknown state %u", c, f[8]);
  if (a < 0 || a >= MDEG_FULL)
    return btf_error_set(err, BTF_EDEVICE,
                         "usb stage: %s reply has angle %ld mdeg outside 0..359999", c, (long)a);
  if (f[9] & ~(FLAG_HOMED | FLAG_REJECTED))
    return btf_error_set(err, BTF_EDEVICE, "usb stage: %s reply has unknown flag bits 0x%02x", c,
                         f[9] & ~(FLAG_HOMED | FLAG_REJECTED));
  r->angle_mdeg = a;
  r->state = f[8];
  r->flags = f[9];
  return 0;
}

/* ---- transfers ---------------------------------------------------------- */

static int usb_error(int lrc, const char *what, btf_error_t *err)
{
  if (lrc == LIBUSB_ERROR_TIMEOUT)
    return btf_error_set(err, BTF_ETIMEDOUT, "usb stage: %s: no answer in the transfer timeout",
                         what);
  if (lrc == LIBUSB_ERROR_NO_DEVICE)
    return btf_error_set(err, BTF_EDEVICE, "usb stage: %s: the device is gone", what);
  return btf_error_set(err, BTF_EDEVICE, "usb stage: %s: %s", what, libusb_error_name(lrc));
}

int btf__usb_xfer_libusb(void *h, unsigned char ep, unsigned char *data, int len, int *done,
                         unsigned timeout_ms)
{
  return libusb_bulk_transfer(h, ep, data, len, done, timeout_ms);
}
btf__usb_xfer_fn btf__usb_xfer = btf__usb_xfer_libusb;

/* One request and its reply. */
static int transact(usb_stage_t *s, int cmd, int32_t arg, int dir, reply_t *r, btf_error_t *err)
{
  /* in zeroed: under umockdev the IN buffer is sent to its server too. */
  unsigned char out[USB_FRAME], in[64] = {0};
  uint8_t seq = (uint8_t)(s->seq + 1);
  s->seq = seq;
  build_request(out, cmd, seq, arg, dir);
  char what[48];
  snprintf(what, sizeof what, "%s (seq %u) send", cmd_name(cmd), seq);
  int n = 0;
  int lrc = btf__usb_xfer(s->h, s->ep_out, out, USB_FRAME, &n, s->timeout_ms);
  if (lrc) return usb_error(lrc, what, err);
  if (n != USB_FRAME)
    return btf_error_set(err, BTF_EDEVICE, "usb stage: %s: %d of %d bytes went out", what, n,
                         USB_FRAME);
  snprintf(what, sizeof what, "%s (seq %u) reply", cmd_name(cmd), seq);
  for (int tries = 0;; tries++) {
    n = 0;
    memset(in, 0, sizeof in);
    lrc = btf__usb_xfer(s->h, s->ep_in, in, (int)sizeof in, &n, s->timeout_ms);
    if (lrc == LIBUSB_ERROR_TIMEOUT) s->late = 1;
    if (lrc) return usb_error(lrc, what, err);
    /* an earlier request's late reply, well formed: not this one's */
    const uint8_t rs = n == USB_FRAME ? in[3] : seq;
    if (s->late && rs != seq && (uint8_t)(seq - rs) <= 16 && tries < 16) {
      reply_t old;
      btf_error_t e2 = {0};
      if (!parse_reply(in, n, in[2] & 0x7f, rs, &old, &e2)) {
        BTF_INFO("rig", "usb stage: dropped a late reply (seq %u) before seq %u's", rs, seq);
        continue;
      }
    }
    const int rc = parse_reply(in, n, cmd, seq, r, err);
    if (!rc) s->late = 0;
    return rc;
  }
}

/* ---- settings ----------------------------------------------------------- */

static int parse_id(const btf_kv_t *kv, const char *key, uint16_t *out, btf_error_t *err)
{
  const char *v = btf_kv_get(kv, key);
  if (!v || !*v)
    return btf_error_set(err, BTF_EINVAL, "usb: key '%s' missing (hexadecimal, e.g. 1209)", key);
  const char *p = strncasecmp(v, "0x", 2) == 0 ? v + 2 : v;
  size_t len = strlen(p);
  int ok = len >= 1 && len <= 4;
  for (size_t i = 0; ok && i < len; i++)
    ok = (p[i] >= '0' && p[i] <= '9') || (p[i] >= 'a' && p[i] <= 'f') ||
         (p[i] >= 'A' && p[i] <= 'F');
  if (!ok)
    return btf_error_set(err, BTF_EINVAL, "usb: %s = '%s' is not a hexadecimal id 0..ffff", key,
                         v);
  *out = (uint16_t)strtoul(p, NULL, 16);
  return 0;
}

static int parse_num(const btf_kv_t *kv, const char *key, double def, double lo, double hi,
                     int whole, double *out, btf_error_t *err)
{
  return btf__kv_num(kv, "usb", key, def, lo, hi, whole, out, err);
}

static int parse_settings(usb_stage_t *s, const btf_kv_t *kv, btf_error_t *err)
{
  int rc0 = btf__kv_check_known(kv, "usb", usb_keys, (int)N_USB_KEYS, err);
  if (rc0) return rc0;
  int rc;
  double t_ms, poll_ms;
  if ((rc = parse_id(kv, "usb.vid", &s->vid, err)) ||
      (rc = parse_id(kv, "usb.pid", &s->pid, err)) ||
      (rc = parse_num(kv, "usb.timeout_ms", 500, 1, 60000, 1, &t_ms, err)) ||
      (rc = parse_num(kv, "usb.move_timeout_s", 30, 0.01, 3600, 0, &s->move_timeout_s, err)) ||
      (rc = parse_num(kv, "usb.home_timeout_s", 60, 0.01, 3600, 0, &s->home_timeout_s, err)) ||
      (rc = parse_num(kv, "usb.poll_ms", 20, 1, 10000, 1, &poll_ms, err)))
    return rc;
  s->timeout_ms = (unsigned)t_ms;
  s->poll_s = poll_ms * 1e-3;
  const char *ser = btf_kv_get(kv, "usb.serial");
  if (ser) {
    if (!*ser || strlen(ser) >= sizeof s->serial)
      return btf_error_set(err, BTF_EINVAL, "usb: usb.serial is not 1..%zu characters",
                           sizeof s->serial - 1);
    snprintf(s->serial, sizeof s->serial, "%s", ser);
  }
  return 0;
}

int btf__usb_check(const btf_kv_t *kv, btf_error_t *err)
{
  usb_stage_t s;
  memset(&s, 0, sizeof s);
  return parse_settings(&s, kv, err);
}

/* ---- finding the device ------------------------------------------------- */

/* The device's serial string: sysfs first (/sys/bus/usb/devices/B-P.P.P/
 * serial, the kernel's copy read at enumeration, no transfer), else the
 * string descriptor through a temporary handle. 0 and buf filled, or -1. */
static int device_serial(libusb_device *d, const struct libusb_device_descriptor *dd, char *buf,
                         size_t n)
{
  uint8_t ports[8];
  int np = libusb_get_port_numbers(d, ports, (int)sizeof ports);
  if (np > 0) {
    char path[128];
    size_t at = (size_t)snprintf(path, sizeof path, "/sys/bus/usb/devices/%u-",
                                 libusb_get_bus_number(d));
    for (int i = 0; i < np && at < sizeof path; i++)
      at += (size_t)snprintf(path + at, sizeof path - at, "%s%u", i ? "." : "", ports[i]);
    if (at < sizeof path) snprintf(path + at, sizeof path - at, "/serial");
    FILE *f = fopen(path, "r");
    if (f) {
      int ok = fgets(buf, (int)n, f) != NULL;
      fclose(f);
      if (ok) {
        buf[strcspn(buf, "\r\n")] = 0;
        return 0;
      }
    }
  }
  if (!dd->iSerialNumber) return -1;
  libusb_device_handle *h;
  if (libusb_open(d, &h)) return -1;
  int r = libusb_get_string_descriptor_ascii(h, dd->iSerialNumber, (unsigned char *)buf, (int)n);
  libusb_close(h);
  return r > 0 ? 0 : -1;
}

static int find_device(usb_stage_t *s, libusb_device **out, btf_error_t *err)
{
  *out = NULL;
  libusb_device **list;
  ssize_t n = libusb_get_device_list(s->ctx, &list);
  if (n < 0) return usb_error((int)n, "listing devices", err);
  char seen[256] = "";
  size_t at = 0;
  int matches = 0, id_matches = 0;
  for (ssize_t i = 0; i < n; i++) {
    struct libusb_device_descriptor dd;
    if (libusb_get_device_descriptor(list[i], &dd)) continue;
    if (at < sizeof seen)
      at += (size_t)snprintf(seen + at, sizeof seen - at, "%s%04x:%04x", at ? " " : "",
                             dd.idVendor, dd.idProduct);
    if (dd.idVendor != s->vid || dd.idProduct != s->pid) continue;
    id_matches++;
    if (s->serial[0]) {
      char ser[128];
      if (device_serial(list[i], &dd, ser, sizeof ser) || strcmp(ser, s->serial) != 0) continue;
    }
    if (matches++ == 0) *out = libusb_ref_device(list[i]);
  }
  libusb_free_device_list(list, 1);
  if (matches == 1) return 0;
  if (*out) libusb_unref_device(*out);
  *out = NULL;
  if (matches > 1)
    return btf_error_set(err, BTF_EINVAL,
                         "usb: %d devices %04x:%04x are connected; set usb.serial to pick one",
                         matches, s->vid, s->pid);
  if (s->serial[0] && id_matches)
    return btf_error_set(err, BTF_ENOTFOUND,
                         "usb: %d device(s) %04x:%04x, none with usb.serial = '%s'", id_matches,
                         s->vid, s->pid, s->serial);
  return btf_error_set(err, BTF_ENOTFOUND,
                       "usb: no USB device %04x:%04x (usb.vid, usb.pid); found: %s", s->vid,
                       s->pid, seen[0] ? seen : "none");
}

/* Interface 0's first bulk OUT and bulk IN endpoints. */
static int find_endpoints(usb_stage_t *s, libusb_device *d, btf_error_t *err)
{
  struct libusb_config_descriptor *cd;
  int lrc = libusb_get_active_config_descriptor(d, &cd);
  if (lrc) return usb_error(lrc, "reading the configuration descriptor", err);
  s->ep_out = s->ep_in = 0;
  if (cd->bNumInterfaces >= 1 && cd->interface[0].num_altsetting >= 1) {
    const struct libusb_interface_descriptor *id = &cd->interface[0].altsetting[0];
    for (int e = 0; e < id->bNumEndpoints; e++) {
      const struct libusb_endpoint_descriptor *ep = &id->endpoint[e];
      if ((ep->bmAttributes & LIBUSB_TRANSFER_TYPE_MASK) != LIBUSB_TRANSFER_TYPE_BULK) continue;
      if (ep->bEndpointAddress & LIBUSB_ENDPOINT_IN) {
        if (!s->ep_in) s->ep_in = ep->bEndpointAddress;
      } else if (!s->ep_out) {
        s->ep_out = ep->bEndpointAddress;
      }
    }
  }
  libusb_free_config_descriptor(cd);
  if (!s->ep_out || !s->ep_in)
    return btf_error_set(err, BTF_EDEVICE,
                         "usb: device %04x:%04x has no bulk OUT and bulk IN endpoint on "
                         "interface 0 (not a rotation stage?)",
                         s->vid, s->pid);
  return 0;
}

/* ---- ops ---------------------------------------------------------------- */

static void usb_close(void *self)
{
  usb_stage_t *s = self;
  if (!s) return;
  if (s->h) {
    if (s->claimed) libusb_release_interface(s->h, 0);
    libusb_close(s->h);
  }
  if (s->ctx) libusb_exit(s->ctx);
  free(s);
}

static int usb_open(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  *self = NULL;
  if (!cfg || !cfg->kv) return btf_error_set(err, BTF_EINVAL, "usb: missing settings");
  usb_stage_t *s = calloc(1, sizeof *s);
  if (!s) return btf_error_set(err, BTF_ENOMEM, "usb: out of memory");
  s->owner = cfg->owner;
  libusb_device *d = NULL;
  int rc = parse_settings(s, cfg->kv, err), lrc;
  if (rc) goto fail;
  if ((lrc = libusb_init(&s->ctx))) {
    s->ctx = NULL;
    rc = usb_error(lrc, "libusb init", err);
    goto fail;
  }
  if ((rc = find_device(s, &d, err))) goto fail;
  if ((rc = find_endpoints(s, d, err))) goto fail;
  if ((lrc = libusb_open(d, &s->h))) {
    s->h = NULL;
    rc = lrc == LIBUSB_ERROR_ACCESS
             ? btf_error_set(err, BTF_EDEVICE,
                             "usb: no permission to open %04x:%04x (a udev rule granting the "
                             "btfd user access is needed)",
                             s->vid, s->pid)
             : usb_error(lrc, "open", err);
    goto fail;
  }
  /* A kernel driver bound to the interface is detached (only when one
   * says it is active: libusb's auto-detach claims through an ioctl that
   * not every usbfs, nor umockdev, has). Claiming then says if it worked. */
  if (libusb_kernel_driver_active(s->h, 0) == 1 && (lrc = libusb_detach_kernel_driver(s->h, 0)))
    BTF_WARN("rig", "usb: cannot detach the kernel driver of %04x:%04x: %s", s->vid, s->pid,
             libusb_error_name(lrc));
  if ((lrc = libusb_claim_interface(s->h, 0))) {
    rc = lrc == LIBUSB_ERROR_BUSY
             ? btf_error_set(err, BTF_EBUSY, "usb: interface 0 of %04x:%04x is claimed by "
                                             "another program", s->vid, s->pid)
             : usb_error(lrc, "claiming interface 0", err);
    goto fail;
  }
  s->claimed = 1;
  libusb_unref_device(d);
  d = NULL;
  reply_t r;
  if ((rc = transact(s, CMD_STATUS, 0, 0, &r, err))) goto fail;
  BTF_INFO("rig", "usb stage %04x:%04x%s%s: %s at %.3f deg, %shomed", s->vid, s->pid,
           s->serial[0] ? " serial " : "", s->serial, state_names[r.state], r.angle_mdeg * 1e-3,
           r.flags & FLAG_HOMED ? "" : "not ");
  *self = s;
  return 0;
fail:
  if (d) libusb_unref_device(d);
  usb_close(s);
  return rc;
}

/* Shortest signed way from a to b in millidegrees, in (-180000, 180000]. */
static int32_t mdeg_delta(int32_t from, int32_t to)
{
  int32_t d = (to - from) % MDEG_FULL;
  if (d > MDEG_FULL / 2) d -= MDEG_FULL;
  if (d <= -MDEG_FULL / 2) d += MDEG_FULL;
  return d;
}

/* Polls STATUS until the stage leaves `busy_state`, bounded by limit_s
 * from t0. 0 with *r the first non-busy reply, or an error. */
static int wait_idle(usb_stage_t *s, int busy_state, double t0, double limit_s, const char *what,
                     reply_t *r, btf_error_t *err)
{
  for (;;) {
    if (r->state == ST_FAULT)
      return btf_error_set(err, BTF_EDEVICE, "usb stage: fault during %s (at %.3f deg)", what,
                           r->angle_mdeg * 1e-3);
    if (r->state != busy_state) return 0;
    if (btf_now_s() - t0 >= limit_s)
      return btf_error_set(err, BTF_ETIMEDOUT,
                           "usb stage: %s not done after %g s (still %s at %.3f deg)", what,
                           limit_s, state_names[r->state], r->angle_mdeg * 1e-3);
    int rc = btf__rig_sleep(s->owner, s->poll_s);
    if (rc) return btf_error_set(err, rc, "usb stage: %s cancelled at %.3f deg", what,
                                 r->angle_mdeg * 1e-3);
    if ((rc = transact(s, CMD_STATUS, 0, 0, r, err))) return rc;
  }
}

static int usb_home(void *self, double *rig_s, btf_error_t *err)
{
  usb_stage_t *s = self;
  double t0 = btf_now_s();
  if (rig_s) *rig_s = 0;
  reply_t r;
  int rc = transact(s, CMD_HOME, 0, 0, &r, err);
  if (!rc && (r.flags & FLAG_REJECTED))
    rc = btf_error_set(err, BTF_EDEVICE, "usb stage: HOME rejected (%s at %.3f deg)",
                       state_names[r.state], r.angle_mdeg * 1e-3);
  if (!rc) rc = wait_idle(s, ST_HOMING, t0, s->home_timeout_s, "homing", &r, err);
  if (!rc && r.state != ST_IDLE)
    rc = btf_error_set(err, BTF_EDEVICE, "usb stage: homing ended %s", state_names[r.state]);
  if (!rc && !(r.flags & FLAG_HOMED))
    rc = btf_error_set(err, BTF_EDEVICE, "usb stage: homing ended idle but not homed");
  if (!rc && abs(mdeg_delta(r.angle_mdeg, 0)) > MDEG_TOL)
    rc = btf_error_set(err, BTF_EDEVICE, "usb stage: homed at %.3f deg, not 0",
                       r.angle_mdeg * 1e-3);
  if (rig_s) *rig_s = btf_now_s() - t0;
  return rc;
}

static int usb_move(void *self, double angle_deg, double *rig_s, btf_error_t *err)
{
  usb_stage_t *s = self;
  double t0 = btf_now_s();
  if (rig_s) *rig_s = 0;
  if (!isfinite(angle_deg))
    return btf_error_set(err, BTF_EINVAL, "usb stage: target %g deg", angle_deg);
  double a = fmod(angle_deg, 360.0);
  if (a < 0) a += 360.0;
  int32_t target = (int32_t)lround(a * 1000.0) % MDEG_FULL;
  reply_t r;
  int rc = transact(s, CMD_STATUS, 0, 0, &r, err);
  if (rc) goto done;
  if (r.state == ST_FAULT) {
    rc = btf_error_set(err, BTF_EDEVICE, "usb stage: in fault at %.3f deg", r.angle_mdeg * 1e-3);
    goto done;
  }
  if (!(r.flags & FLAG_HOMED)) {
    rc = btf_error_set(err, BTF_ESTATE, "usb stage: not homed (home first)");
    goto done;
  }
  if (r.state == ST_IDLE && abs(mdeg_delta(r.angle_mdeg, target)) <= MDEG_TOL) goto done;
  /* The shorter way from where it is now; a stage still moving is
   * redirected from its present angle. */
  int32_t d = mdeg_delta(r.angle_mdeg, target);
  if ((rc = transact(s, CMD_MOVE, target, d >= 0 ? 1 : -1, &r, err))) goto done;
  char what[64];
  snprintf(what, sizeof what, "move to %.3f deg", target * 1e-3);
  if (r.flags & FLAG_REJECTED) {
    rc = btf_error_set(err, BTF_EDEVICE, "usb stage: %s rejected (%s at %.3f deg)", what,
                       state_names[r.state], r.angle_mdeg * 1e-3);
    goto done;
  }
  if ((rc = wait_idle(s, ST_MOVING, t0, s->move_timeout_s, what, &r, err))) goto done;
  if (r.state != ST_IDLE)
    rc = btf_error_set(err, BTF_EDEVICE, "usb stage: %s ended %s", what, state_names[r.state]);
  else if (abs(mdeg_delta(r.angle_mdeg, target)) > MDEG_TOL)
    rc = btf_error_set(err, BTF_EDEVICE, "usb stage: %s stopped at %.3f deg", what,
                       r.angle_mdeg * 1e-3);
done:
  if (rig_s) *rig_s = btf_now_s() - t0;
  return rc;
}

static int usb_stop(void *self, btf_error_t *err)
{
  usb_stage_t *s = self;
  reply_t r;
  int rc = transact(s, CMD_STOP, 0, 0, &r, err);
  if (rc) return rc;
  if (r.flags & FLAG_REJECTED)
    return btf_error_set(err, BTF_EDEVICE, "usb stage: STOP rejected (%s at %.3f deg)",
                         state_names[r.state], r.angle_mdeg * 1e-3);
  return 0;
}

static int usb_position(void *self, double *angle_deg, btf_error_t *err)
{
  usb_stage_t *s = self;
  reply_t r;
  int rc = transact(s, CMD_STATUS, 0, 0, &r, err);
  if (rc) return rc;
  *angle_deg = r.angle_mdeg * 1e-3;
  return 0;
}

const btf_stage_ops_t btf__usb_stage_ops = {
  .name = "usb", .open = usb_open, .home = usb_home, .move = usb_move, .stop = usb_stop,
  .position = usb_position, .close = usb_close,
};
