/* rig-aravis.c — the camera array as GigE Vision cameras through Aravis
 * 0.8: camera backend "aravis" (rig.h).
 *
 * Model. Camera c of the rig is the device aravis.cameras lists c-th. Each
 * is opened once (by IPv4 address directly; by serial after one discovery
 * pass, which takes Aravis's fixed 1 s), configured (pixel format, ROI,
 * gain, trigger), and streams continuously in triggered mode into a pool
 * of aravis.buffers buffers this backend allocates and owns (pushed to the
 * stream, popped with a timeout, pushed back). A shot of n_exp exposures
 * is, for each exposure k in turn: write the exposure on every camera that
 * does not already have it and read it back; drop any buffer already
 * waiting (a late frame of an earlier shot: counted as stale); trigger all
 * cameras (software: TriggerSoftware on each; hardware: one pulse of the
 * rig's trigger role, btf__rigdev_trigger_pulse, with every camera's
 * TriggerSource on aravis.trigger_line); then take one buffer from each
 * camera, waiting at most exposure + aravis.timeout_s. A buffer whose
 * host receive time is before the trigger is stale and skipped; a camera
 * that an earlier shot triggered but whose frame it never took (the shot
 * ended early) first gets aravis.timeout_s for that late frame, so it
 * cannot pass for the new trigger's (none coming: the trigger was lost).
 * Each buffer is resampled onto the rig's texel grid straight into
 * out->raw[c][k] by btf_rect_sample (rectify.h), which unpacks and
 * demosaicks only the pixels the texels read: O(texels) per frame. The
 * exposure read back must be the one asked to 0.5% + 1 us (the fake camera
 * keeps whole microseconds), else BTF_EDEVICE; one the camera refuses
 * (out of its range) is BTF_EINVAL.
 *
 * Errors. A camera with no good buffer in time: BTF_ETIMEDOUT naming it
 * (the executor retries); a buffer whose status is not success (missing
 * packets, aborted, size mismatch): BTF_ETIMEDOUT naming it and the status;
 * a buffer of another size or pixel format than configured: BTF_EDEVICE.
 * A camera whose control is lost (ArvGvDevice "control-lost", or a
 * register write that fails) is reconnected by address, retrying every
 * 0.1 s for at most aravis.reconnect_s, and every setting is applied again;
 * a loss found during a shot fails that shot BTF_ETIMEDOUT saying so (the
 * retry shoots again on the new connection); a loss found before a shot
 * (the flag set since the last one) is repaired and the shot goes on; past
 * the window it is BTF_EDEVICE naming the camera, and the next shot tries
 * again. Reconnects are counted. Detection costs Aravis's GVCP retries
 * (about 2.5 s for a write to a dead camera), on top of the window.
 *
 * Frame ids. GigE Vision 1.x block ids are 16 bit, 1..65535 (0 is never a
 * real id), and wrap to 1. Each camera's ids are unwrapped into a uint64
 * that increases by the number of ids the camera advanced (mod 65535); the
 * first frame, and the first after a reconnect (the camera restarted its
 * count), continues at last + 1. So ids only ever increase per camera, and
 * a repeated id (a duplicate buffer) is skipped as stale. stamp_pattern and
 * stamp_rot are -1: a camera does not know what the dome lit.
 *
 * Counters. frames: frames of completed shots (n_cam per exposure);
 * timeouts: shots failed for a missing, late or broken frame; reconnects;
 * missing_packets and underruns: Aravis's GigE stream statistics (packets
 * never received after resend requests; frames dropped for want of a free
 * buffer), summed over cameras and over the connections a camera had.
 *
 * Output. out->raw is [cam][exp][tex_w * tex_h * 3] uint16 DN in texel
 * space (mono replicated to R, G, B), saturated texels at the format's
 * maximum DN (rectify.h). out->hdr[c] is the noise record below.
 *
 * Keys (all optional except aravis.cameras; an unknown aravis.* key or a
 * value that does not parse is BTF_EINVAL naming the key):
 *   aravis.cameras      comma list, one entry per rig camera in rig order:
 *                       an IPv4 address (opened directly) or a serial
 *                       number (found by discovery); count = the rig's
 *   aravis.trigger      software (default) | hardware
 *   aravis.trigger_line TriggerSource for hardware trigger (default Line0)
 *   aravis.pixel_format Mono8 (default), Mono12, Mono12Packed, Mono16, RGB8,
 *                       BayerRG8/GR8/GB8/BG8, BayerRG16/GR16/GB16/BG16
 *   aravis.roi          X,Y,W,H in sensor pixels (default: as the camera is)
 *   aravis.gain         camera gain in the camera's units (Gain, or GainRaw
 *                       rounded when the camera has only that; default:
 *                       left as is)
 *   aravis.timeout_s    wait for a frame beyond its exposure (default 2)
 *   aravis.reconnect_s  window to get a lost camera back (default 5)
 *   aravis.buffers      buffer pool per camera, 2..64 (default 4)
 *   aravis.packet_socket on (default: Aravis receives through a packet
 *                       socket when it may, i.e. with CAP_NET_RAW) or off
 *                       (UDP sockets always; on loopback the packet socket
 *                       left one of 11 cameras without frames in 3 of 24
 *                       e2e runs, UDP in none: docs/hardware.md)
 *   aravis.calibration  homography file (rectify.c); default: the ROI
 *                       mapped evenly onto the texel grid
 *                       (btf_rect_default_h)
 *   Noise record (btf_hdr_noise_t for the HDR merge; defaults are the
 *   simulator's camera, docs/rig-model.md, except where noted):
 *   aravis.full_well_e  (20000)     aravis.read_noise_e (7)
 *   aravis.gain_e_per_dn (full_well_e / max DN of the pixel format)
 *   aravis.black_dn     (0)         aravis.dark_e_per_s (10)
 *   aravis.scale_e_per_s (15000, e-/s per unit radiance at full drive)
 *   aravis.linear_frac  (0.95: sat_dn = min(black + linear_frac *
 *                        full_well / gain, max DN))
 *   The bit depth is the pixel format's (8, 12 or 16).
 *
 * Feature names. Exposure is ExposureTime (SFNC) or, on older GigE
 * cameras such as Aravis's fake one, ExposureTimeAbs; gain is Gain or
 * GainRaw. The name is chosen per camera when it is opened. Range checks
 * are on, so a value the camera refuses is an error, not a silent clamp.
 *
 * Threads. Every op runs on the owner's thread. Aravis's stream and
 * heartbeat threads touch only the buffers they are given and the per-
 * camera atomic "lost" flag (set by the control-lost handler).
 */
#include "drivers/rig.h"
#include "drivers/rig-private.h"
#include "drivers/rectify.h"
#include "model/model.h"

#include <arv.h>
#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define ARV_MAX_CAM 64

typedef struct acam {
  int index;
  char spec[128];              /* as configured */
  char address[128];           /* resolved IPv4 address */
  char serial[64];             /* as the device reports it */
  ArvCamera *cam;
  ArvStream *stream;
  ArvBuffer **pool;            /* owned; n_buffers */
  gulong lost_handler;
  atomic_int lost;
  char exp_feature[32];        /* ExposureTime or ExposureTimeAbs */
  char gain_feature[32];       /* Gain or GainRaw ("" none) */
  int gain_is_int;
  ArvPixelFormat pixel_format; /* as the camera reports it once set */
  int img_w, img_h;
  size_t payload;
  btf_rect_map_t map;
  uint64_t last_id;            /* unwrapped, 0 before the first frame */
  uint64_t last_raw;           /* the device's id of that frame */
  int resync;                  /* next frame continues at last_id + 1 */
  int pending;                 /* triggered, frame not taken (a shot ended early) */
  double exposure_us;          /* last written and read back, -1 unknown */
  guint64 base_missing, base_underruns, base_resent; /* of closed streams */
  long stale;
  btf_cam_counts_t counts;     /* this camera's frames, timeouts, reconnects */
} acam_t;

typedef struct aravis {
  btf_rigdev_t *owner;
  int n_cam, tex_w, tex_h;
  acam_t *cams;
  btf_pixfmt_t fmt;
  int hw_trigger;
  char line[32];
  int have_roi, roi[4];
  int have_gain;
  double gain;
  double timeout_s, reconnect_s;
  int n_buffers;
  int packet_socket;           /* aravis.packet_socket: 0 = UDP sockets only */
  double *h;                   /* n_cam * 9 from the calibration, or NULL */
  btf_hdr_noise_t nz;
  int sat_dn, max_dn;
  btf_cam_counters_t counters; /* frames, timeouts, reconnects (ours) */
} aravis_t;

static const char *const arv_keys[] = {
    "aravis.cameras",      "aravis.trigger",      "aravis.trigger_line", "aravis.pixel_format",
    "aravis.roi",          "aravis.gain",         "aravis.timeout_s",    "aravis.reconnect_s",
    "aravis.buffers",      "aravis.calibration",  "aravis.full_well_e",  "aravis.read_noise_e",
    "aravis.gain_e_per_dn", "aravis.black_dn",    "aravis.dark_e_per_s", "aravis.scale_e_per_s",
    "aravis.linear_frac", "aravis.packet_socket"};

/* ---- settings ---------------------------------------------------------- */

static int parse_num(const btf_kv_t *kv, const char *key, double def, double lo, double hi,
                     double *out, btf_error_t *err)
{
  return btf__kv_num(kv, "aravis", key, def, lo, hi, 0, out, err);
}

static char *trim(char *s)
{
  while (*s == ' ' || *s == '\t') s++;
  size_t n = strlen(s);
  while (n && (s[n - 1] == ' ' || s[n - 1] == '\t')) s[--n] = 0;
  return s;
}

static int is_ipv4(const char *s)
{
  struct in_addr a;
  return inet_pton(AF_INET, s, &a) == 1;
}

static int parse_roi(const char *v, int roi[4])
{
  char *end;
  const char *p = v;
  for (int i = 0; i < 4; i++) {
    errno = 0;
    long x = strtol(p, &end, 10);
    if (end == p || errno || x < 0 || x > 1 << 20 || (i >= 2 && x < 1)) return -1;
    roi[i] = (int)x;
    p = end;
    while (*p == ' ') p++;
    if (i < 3) {
      if (*p != ',') return -1;
      p++;
    }
  }
  return *p ? -1 : 0;
}

/* read_files 0: the keys only (btfd --check-config on a config written for
 * another machine names a calibration file that is not here) */
static int parse_settings(aravis_t *a, const btf_rigdev_cfg_t *cfg, int read_files,
                          btf_error_t *err)
{
  const btf_kv_t *kv = cfg->kv;
  int rc0 = btf__kv_check_known(kv, "aravis", arv_keys, (int)(sizeof arv_keys / sizeof *arv_keys), err);
  if (rc0) return rc0;
  const char *v = btf_kv_get(kv, "aravis.cameras");
  if (!v || !*v)
    return btf_error_set(err, BTF_EINVAL,
                         "aravis: aravis.cameras missing (comma list of %d serials or addresses)",
                         a->n_cam);
  char list[4096];
  if (strlen(v) >= sizeof list)
    return btf_error_set(err, BTF_EINVAL, "aravis: aravis.cameras is too long");
  snprintf(list, sizeof list, "%s", v);
  int n = 0;
  char *save = NULL;
  for (char *tok = strtok_r(list, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
    char *t = trim(tok);
    if (!*t || strlen(t) >= sizeof a->cams[0].spec)
      return btf_error_set(err, BTF_EINVAL, "aravis: aravis.cameras entry %d is empty or too long",
                           n);
    if (n < a->n_cam) snprintf(a->cams[n].spec, sizeof a->cams[n].spec, "%s", t);
    n++;
  }
  /* strtok skips empty fields: count the commas too */
  int commas = 0;
  for (const char *p = v; *p; p++) commas += *p == ',';
  if (n != commas + 1)
    return btf_error_set(err, BTF_EINVAL, "aravis: aravis.cameras = '%s' has an empty entry", v);
  if (n != a->n_cam)
    return btf_error_set(err, BTF_EINVAL, "aravis: aravis.cameras lists %d camera(s), the rig has %d",
                         n, a->n_cam);
  for (int i = 0; i < n; i++)
    for (int j = 0; j < i; j++)
      if (strcmp(a->cams[i].spec, a->cams[j].spec) == 0)
        return btf_error_set(err, BTF_EINVAL, "aravis: aravis.cameras names '%s' twice",
                             a->cams[i].spec);

  v = btf_kv_get(kv, "aravis.trigger");
  if (v && strcmp(v, "software") && strcmp(v, "hardware"))
    return btf_error_set(err, BTF_EINVAL, "aravis: aravis.trigger = '%s' is not software|hardware",
                         v);
  a->hw_trigger = v && strcmp(v, "hardware") == 0;
  v = btf_kv_get(kv, "aravis.trigger_line");
  if (v && (!*v || strlen(v) >= sizeof a->line))
    return btf_error_set(err, BTF_EINVAL, "aravis: aravis.trigger_line = '%s' is not a line name",
                         v);
  snprintf(a->line, sizeof a->line, "%s", v ? v : "Line0");

  v = btf_kv_get(kv, "aravis.pixel_format");
  if (btf_pixfmt_parse(v ? v : "Mono8", &a->fmt))
    return btf_error_set(err, BTF_EINVAL,
                         "aravis: aravis.pixel_format = '%s' is not one of Mono8, Mono12, "
                         "Mono12Packed, Mono16, RGB8, BayerRG8, BayerGR8, BayerGB8, BayerBG8, "
                         "BayerRG16, BayerGR16, BayerGB16, BayerBG16",
                         v);
  v = btf_kv_get(kv, "aravis.roi");
  if (v) {
    if (parse_roi(v, a->roi))
      return btf_error_set(err, BTF_EINVAL, "aravis: aravis.roi = '%s' is not X,Y,W,H (W, H >= 1)",
                           v);
    a->have_roi = 1;
  }
  int rc;
  double nb;
  a->have_gain = btf_kv_get(kv, "aravis.gain") != NULL;
  if ((rc = parse_num(kv, "aravis.gain", 0, -1e6, 1e6, &a->gain, err)) ||
      (rc = parse_num(kv, "aravis.timeout_s", 2, 1e-3, 3600, &a->timeout_s, err)) ||
      (rc = parse_num(kv, "aravis.reconnect_s", 5, 0, 3600, &a->reconnect_s, err)) ||
      (rc = btf__kv_num(kv, "aravis", "aravis.buffers", 4, 2, 64, 1, &nb, err)))
    return rc;
  a->n_buffers = (int)nb;
  const char *ps = btf_kv_get(kv, "aravis.packet_socket");
  a->packet_socket = ps ? btf__parse_bool(ps) : 1;
  if (a->packet_socket < 0)
    return btf_error_set(err, BTF_EINVAL, "aravis: aravis.packet_socket = '%.60s' is not on/off",
                         ps);

  /* noise record */
  btf_cam_model_t m = btf_cam_model_default();
  m.bit_depth = a->fmt.bits;
  a->max_dn = btf_pixfmt_max_dn(&a->fmt);
  if ((rc = parse_num(kv, "aravis.full_well_e", m.full_well_e, 1, 1e9, &m.full_well_e, err)) ||
      (rc = parse_num(kv, "aravis.read_noise_e", m.read_noise_e, 0, 1e6, &m.read_noise_e, err)) ||
      (rc = parse_num(kv, "aravis.gain_e_per_dn", m.full_well_e / a->max_dn, 1e-6, 1e9,
                      &m.gain_e_per_dn, err)) ||
      (rc = parse_num(kv, "aravis.black_dn", 0, 0, a->max_dn - 1, &m.black_dn, err)) ||
      (rc = parse_num(kv, "aravis.dark_e_per_s", m.dark_e_per_s, 0, 1e12, &m.dark_e_per_s,
                      err)) ||
      (rc = parse_num(kv, "aravis.scale_e_per_s", m.scale_e_per_s, 1e-12, 1e15, &m.scale_e_per_s,
                      err)) ||
      (rc = parse_num(kv, "aravis.linear_frac", m.linear_frac, 0.01, 1, &m.linear_frac, err)))
    return rc;
  btf_error_t e2 = {0};
  if ((rc = btf_cam_check(&m, &e2)))
    return btf_error_set(err, BTF_EINVAL, "aravis: noise keys: %s", e2.msg);
  btf_cam_hdr_noise(&m, &a->nz);
  a->sat_dn = (int)ceil(a->nz.sat_dn);
  if (a->sat_dn > a->max_dn) a->sat_dn = a->max_dn;
  if (a->sat_dn <= m.black_dn)
    return btf_error_set(err, BTF_EINVAL,
                         "aravis: the noise keys put saturation (%g DN) at or below black (%g DN)",
                         a->nz.sat_dn, m.black_dn);

  v = btf_kv_get(kv, "aravis.calibration");
  if (v && !*v) return btf_error_set(err, BTF_EINVAL, "aravis: aravis.calibration is empty");
  if (v && read_files) {
    a->h = malloc((size_t)a->n_cam * 9 * sizeof *a->h);
    if (!a->h) return btf_error_set(err, BTF_ENOMEM, "aravis: out of memory");
    btf_error_t e3 = {0};
    if ((rc = btf_rect_calib_read(v, a->n_cam, a->h, &e3)))
      return btf_error_set(err, BTF_EINVAL, "aravis: aravis.calibration: %s", e3.msg);
  }
  return 0;
}

int btf__aravis_check(const btf_rig_t *rig, const btf_kv_t *kv, btf_error_t *err)
{
  aravis_t a;
  memset(&a, 0, sizeof a);
  a.n_cam = rig->n_cam;
  a.cams = calloc((size_t)(a.n_cam > 0 ? a.n_cam : 1), sizeof *a.cams);
  if (!a.cams) return btf_error_set(err, BTF_ENOMEM, "aravis: out of memory");
  btf_rigdev_cfg_t cfg = {.rig = rig, .kv = kv};
  int rc = parse_settings(&a, &cfg, 0, err);
  free(a.cams);
  free(a.h);
  return rc;
}

/* ---- one camera ---------------------------------------------------------- */

static int cam_err(btf_error_t *err, int code, const acam_t *c, const char *what, GError *ge)
{
  int rc = btf_error_set(err, code, "aravis camera %d (%s%s%s): %s%s%s", c->index,
                         c->address[0] ? c->address : c->spec, c->serial[0] ? ", serial " : "",
                         c->serial, what, ge ? ": " : "", ge ? ge->message : "");
  if (ge) g_error_free(ge);
  return rc;
}

static void on_control_lost(ArvGvDevice *dev, gpointer data)
{
  (void)dev;
  atomic_store(&((acam_t *)data)->lost, 1);
}

static void acc_stats(acam_t *c, guint64 *missing, guint64 *underruns, guint64 *resent)
{
  *missing = c->base_missing;
  *underruns = c->base_underruns;
  *resent = c->base_resent;
  if (!c->stream) return;
  guint64 done = 0, fail = 0, under = 0, res = 0, miss = 0;
  arv_stream_get_statistics(c->stream, &done, &fail, &under);
  if (ARV_IS_GV_STREAM(c->stream)) arv_gv_stream_get_statistics(ARV_GV_STREAM(c->stream), &res, &miss);
  *missing += miss;
  *underruns += under;
  *resent += res;
}

/* Closes the connection (stream, buffers, device), keeping the counts. */
static void cam_disconnect(acam_t *c)
{
  acc_stats(c, &c->base_missing, &c->base_underruns, &c->base_resent);
  if (c->cam) {
    ArvDevice *dev = arv_camera_get_device(c->cam);
    if (c->lost_handler && dev) g_signal_handler_disconnect(dev, c->lost_handler);
    c->lost_handler = 0;
    if (!atomic_load(&c->lost)) {
      GError *ge = NULL;
      arv_camera_stop_acquisition(c->cam, &ge);
      g_clear_error(&ge);
    }
  }
  /* the stream's thread stops in its dispose, and with it the last use of
   * the buffers, which it unrefs; the pool then holds the last refs */
  if (c->stream) g_object_unref(c->stream);
  c->stream = NULL;
  if (c->pool) {
    for (int i = 0; i < 64 && c->pool[i]; i++) g_object_unref(c->pool[i]);
    free(c->pool);
    c->pool = NULL;
  }
  if (c->cam) g_object_unref(c->cam);
  c->cam = NULL;
  btf_rect_map_free(&c->map);
}

static int set_enum(acam_t *c, ArvDevice *dev, const char *feat, const char *val,
                    btf_error_t *err)
{
  GError *ge = NULL;
  arv_device_set_string_feature_value(dev, feat, val, &ge);
  char what[160];
  if (ge) {
    snprintf(what, sizeof what, "cannot set %s = %s", feat, val);
    return cam_err(err, BTF_EDEVICE, c, what, ge);
  }
  const char *back = arv_device_get_string_feature_value(dev, feat, &ge);
  if (ge || !back || strcmp(back, val) != 0) {
    snprintf(what, sizeof what, "%s = %s reads back as %s", feat, val, back ? back : "nothing");
    return cam_err(err, BTF_EDEVICE, c, what, ge);
  }
  return 0;
}

/* Opens camera c at its address and applies every setting. On failure the
 * camera is left disconnected. */
static int cam_connect(aravis_t *a, acam_t *c, btf_error_t *err)
{
  GError *ge = NULL;
  char what[256];
  c->cam = arv_camera_new(c->address, &ge);
  if (!c->cam) return cam_err(err, BTF_EDEVICE, c, "cannot open", ge);
  ArvDevice *dev = arv_camera_get_device(c->cam);
  atomic_store(&c->lost, 0);
  int rc = 0;
  const char *serial = arv_camera_get_device_serial_number(c->cam, &ge);
  if (ge) {
    rc = cam_err(err, BTF_EDEVICE, c, "cannot read the serial number", ge);
    goto fail;
  }
  if (c->serial[0] && serial && strcmp(serial, c->serial) != 0) {
    /* someone else answers at the address now */
    snprintf(what, sizeof what, "the device at the address now has serial %s", serial);
    rc = cam_err(err, BTF_EDEVICE, c, what, NULL);
    goto fail;
  }
  snprintf(c->serial, sizeof c->serial, "%s", serial ? serial : "");
  arv_camera_set_range_check_policy(c->cam, ARV_RANGE_CHECK_POLICY_ENABLE);
  arv_camera_stop_acquisition(c->cam, &ge);
  g_clear_error(&ge);

  /* feature names: SFNC first, the GigE Vision 1.x names after */
  snprintf(c->exp_feature, sizeof c->exp_feature, "%s",
           arv_device_get_feature(dev, "ExposureTime") ? "ExposureTime"
           : arv_device_get_feature(dev, "ExposureTimeAbs") ? "ExposureTimeAbs"
                                                            : "");
  if (!c->exp_feature[0]) {
    rc = cam_err(err, BTF_EDEVICE, c, "has neither ExposureTime nor ExposureTimeAbs", NULL);
    goto fail;
  }
  c->gain_is_int = 0;
  if (arv_device_get_feature(dev, "Gain"))
    snprintf(c->gain_feature, sizeof c->gain_feature, "Gain");
  else if (arv_device_get_feature(dev, "GainRaw")) {
    snprintf(c->gain_feature, sizeof c->gain_feature, "GainRaw");
    c->gain_is_int = 1;
  } else
    c->gain_feature[0] = 0;

  if ((rc = set_enum(c, dev, "PixelFormat", a->fmt.name, err))) goto fail;
  c->pixel_format = arv_camera_get_pixel_format(c->cam, &ge);
  if (ge) {
    rc = cam_err(err, BTF_EDEVICE, c, "cannot read PixelFormat back", ge);
    goto fail;
  }
  if (a->have_roi) {
    /* offsets to 0 first, so a size the current offset forbids can be set */
    if (arv_device_get_feature(dev, "OffsetX")) {
      arv_camera_set_region(c->cam, 0, 0, a->roi[2], a->roi[3], &ge);
      g_clear_error(&ge);
    }
    arv_camera_set_region(c->cam, a->roi[0], a->roi[1], a->roi[2], a->roi[3], &ge);
    if (ge) {
      snprintf(what, sizeof what, "cannot set the ROI %d,%d,%d,%d (aravis.roi)", a->roi[0],
               a->roi[1], a->roi[2], a->roi[3]);
      rc = cam_err(err, BTF_EDEVICE, c, what, ge);
      goto fail;
    }
  }
  int x = 0, y = 0, w = 0, h = 0;
  arv_camera_get_region(c->cam, &x, &y, &w, &h, &ge);
  if (ge || w < 1 || h < 1) {
    rc = cam_err(err, BTF_EDEVICE, c, "cannot read the ROI", ge);
    goto fail;
  }
  if (a->have_roi && (x != a->roi[0] || y != a->roi[1] || w != a->roi[2] || h != a->roi[3])) {
    snprintf(what, sizeof what, "ROI %d,%d,%d,%d reads back as %d,%d,%d,%d", a->roi[0],
             a->roi[1], a->roi[2], a->roi[3], x, y, w, h);
    rc = cam_err(err, BTF_EDEVICE, c, what, NULL);
    goto fail;
  }
  if (a->fmt.kind == BTF_PIX_BAYER && (w < 2 || h < 2)) {
    rc = cam_err(err, BTF_EINVAL, c, "a Bayer ROI must be at least 2x2 (aravis.roi)", NULL);
    goto fail;
  }
  c->img_w = w;
  c->img_h = h;
  if (a->have_gain) {
    if (!c->gain_feature[0]) {
      rc = cam_err(err, BTF_EDEVICE, c, "has no Gain or GainRaw (aravis.gain)", NULL);
      goto fail;
    }
    if (c->gain_is_int)
      arv_device_set_integer_feature_value(dev, "GainRaw", (gint64)llround(a->gain), &ge);
    else
      arv_device_set_float_feature_value(dev, "Gain", a->gain, &ge);
    if (ge) {
      snprintf(what, sizeof what, "cannot set %s = %g (aravis.gain)", c->gain_feature, a->gain);
      rc = cam_err(err, BTF_EDEVICE, c, what, ge);
      goto fail;
    }
    double back = c->gain_is_int
                      ? (double)arv_device_get_integer_feature_value(dev, "GainRaw", &ge)
                      : arv_device_get_float_feature_value(dev, "Gain", &ge);
    double want = c->gain_is_int ? (double)llround(a->gain) : a->gain;
    if (ge || !(fabs(back - want) <= 1e-3 * fabs(want) + 1e-6)) {
      snprintf(what, sizeof what, "%s = %g reads back as %g (aravis.gain)", c->gain_feature, want,
               back);
      rc = cam_err(err, BTF_EDEVICE, c, what, ge);
      goto fail;
    }
  }
  /* triggered frames, continuous acquisition */
  if (arv_device_get_feature(dev, "AcquisitionMode") &&
      (rc = set_enum(c, dev, "AcquisitionMode", "Continuous", err)))
    goto fail;
  arv_camera_set_trigger(c->cam, a->hw_trigger ? a->line : "Software", &ge);
  if (ge) {
    snprintf(what, sizeof what, "cannot set the trigger to %s%s", a->hw_trigger ? a->line : "Software",
             a->hw_trigger ? " (aravis.trigger_line)" : "");
    rc = cam_err(err, BTF_EDEVICE, c, what, ge);
    goto fail;
  }
  const char *src = arv_camera_get_trigger_source(c->cam, &ge);
  if (ge || !src || strcmp(src, a->hw_trigger ? a->line : "Software") != 0) {
    snprintf(what, sizeof what, "TriggerSource reads back as %s", src ? src : "nothing");
    rc = cam_err(err, BTF_EDEVICE, c, what, ge);
    goto fail;
  }
  c->exposure_us = -1;

  /* the texel map of this view */
  double hd[9];
  const double *hm = a->h ? a->h + 9 * c->index : hd;
  if (!a->h) btf_rect_default_h(a->tex_w, a->tex_h, w, h, hd);
  btf_error_t e2 = {0};
  if ((rc = btf_rect_map_build(&c->map, hm, a->tex_w, a->tex_h, w, h, &e2))) {
    snprintf(what, sizeof what, "%s%.200s", a->h ? "aravis.calibration: " : "", e2.msg);
    rc = cam_err(err, rc, c, what, NULL);
    goto fail;
  }
  /* the stream and its pool */
  c->payload = (size_t)arv_camera_get_payload(c->cam, &ge);
  if (ge || c->payload < btf_pixfmt_bytes(&a->fmt, w, h)) {
    snprintf(what, sizeof what, "payload %zu bytes is less than a %dx%d %s image", c->payload, w,
             h, a->fmt.name);
    rc = cam_err(err, BTF_EDEVICE, c, what, ge);
    goto fail;
  }
  if (!a->packet_socket)
    arv_camera_gv_set_stream_options(c->cam, ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED);
  c->stream = arv_camera_create_stream(c->cam, NULL, NULL, &ge);
  if (!c->stream) {
    rc = cam_err(err, BTF_EDEVICE, c, "cannot create the stream", ge);
    goto fail;
  }
  c->pool = calloc(65, sizeof *c->pool);
  if (!c->pool) {
    rc = btf_error_set(err, BTF_ENOMEM, "aravis: out of memory");
    goto fail;
  }
  for (int i = 0; i < a->n_buffers; i++) {
    c->pool[i] = arv_buffer_new_allocate(c->payload);
    /* the stream takes its own reference and hands it back on pop */
    g_object_ref(c->pool[i]);
    arv_stream_push_buffer(c->stream, c->pool[i]);
  }
  c->lost_handler = g_signal_connect(dev, "control-lost", G_CALLBACK(on_control_lost), c);
  arv_camera_start_acquisition(c->cam, &ge);
  if (ge) {
    rc = cam_err(err, BTF_EDEVICE, c, "cannot start acquisition", ge);
    goto fail;
  }
  c->resync = 1;
  c->pending = 0;
  return 0;
fail:
  cam_disconnect(c);
  return rc;
}

/* Resolves serials to addresses by one discovery pass. */
static int resolve(aravis_t *a, btf_error_t *err)
{
  int need = 0;
  for (int i = 0; i < a->n_cam; i++) {
    acam_t *c = &a->cams[i];
    if (is_ipv4(c->spec))
      snprintf(c->address, sizeof c->address, "%s", c->spec);
    else
      need = 1;
  }
  if (!need) return 0;
  arv_update_device_list();
  unsigned n = arv_get_n_devices();
  for (int i = 0; i < a->n_cam; i++) {
    acam_t *c = &a->cams[i];
    if (c->address[0]) continue;
    for (unsigned d = 0; d < n; d++) {
      const char *s = arv_get_device_serial_nbr(d), *ad = arv_get_device_address(d);
      if (s && ad && strcmp(s, c->spec) == 0 && strcmp(arv_get_device_protocol(d), "GigEVision") == 0) {
        snprintf(c->address, sizeof c->address, "%s", ad);
        snprintf(c->serial, sizeof c->serial, "%s", s);
      }
    }
    if (!c->address[0]) {
      char found[512] = "";
      size_t at = 0;
      for (unsigned d = 0; d < n && at < sizeof found; d++)
        at += (size_t)snprintf(found + at, sizeof found - at, "%s%s", d ? ", " : "",
                               arv_get_device_serial_nbr(d) ? arv_get_device_serial_nbr(d) : "?");
      return btf_error_set(err, BTF_EDEVICE,
                           "aravis camera %d: no GigE Vision device with serial '%s' answered "
                           "discovery (found: %s)",
                           i, c->spec, n ? found : "none");
    }
  }
  return 0;
}

/* Gets a lost camera back within the window: BTF_ETIMEDOUT (reconnected:
 * the shot in progress is lost, the retry shoots again), BTF_EDEVICE (not
 * back in time), BTF_ECANCELED. */
static int cam_reconnect(aravis_t *a, acam_t *c, const char *why, btf_error_t *err)
{
  const double t0 = btf_now_s();
  BTF_WARN("rig", "aravis camera %d (%s): %s; reconnecting for up to %g s", c->index, c->address,
           why, a->reconnect_s);
  /* no AcquisitionStop to a device that does not answer (2.5 s of GVCP
   * retries); dropping the connection still says goodbye once */
  atomic_store(&c->lost, 1);
  cam_disconnect(c);
  btf_error_t last = {0};
  for (int attempt = 0;; attempt++) {
    memset(&last, 0, sizeof last);
    if (cam_connect(a, c, &last) == 0) {
      a->counters.reconnects++;
      c->counts.reconnects++;
      return btf_error_set(err, BTF_ETIMEDOUT,
                           "aravis camera %d (%s, serial %s): %s; reconnected after %.2f s, the "
                           "shot is lost",
                           c->index, c->address, c->serial, why, btf_now_s() - t0);
    }
    if (btf_now_s() - t0 >= a->reconnect_s)
      return btf_error_set(err, BTF_EDEVICE,
                           "aravis camera %d (%s, serial %s): %s, and not back within "
                           "aravis.reconnect_s = %g s (%d attempts; last: %.300s)",
                           c->index, c->address, c->serial, why, a->reconnect_s, attempt + 1,
                           last.msg);
    if (btf__rig_sleep(a->owner, 0.1))
      return btf_error_set(err, BTF_ECANCELED, "aravis: reconnect of camera %d cancelled",
                           c->index);
  }
}

static const char *status_name(ArvBufferStatus s)
{
  switch (s) {
  case ARV_BUFFER_STATUS_SUCCESS: return "success";
  case ARV_BUFFER_STATUS_CLEARED: return "cleared";
  case ARV_BUFFER_STATUS_TIMEOUT: return "timeout";
  case ARV_BUFFER_STATUS_MISSING_PACKETS: return "missing packets";
  case ARV_BUFFER_STATUS_WRONG_PACKET_ID: return "wrong packet id";
  case ARV_BUFFER_STATUS_SIZE_MISMATCH: return "size mismatch";
  case ARV_BUFFER_STATUS_FILLING: return "filling";
  case ARV_BUFFER_STATUS_ABORTED: return "aborted";
  default: return "unknown";
  }
}

/* ---- ops ------------------------------------------------------------------ */

static void arv_close(void *self)
{
  aravis_t *a = self;
  if (!a) return;
  for (int i = 0; a->cams && i < a->n_cam; i++) {
    if (a->cams[i].stale)
      BTF_INFO("rig", "aravis camera %d: %ld stale buffer(s) dropped", i, a->cams[i].stale);
    cam_disconnect(&a->cams[i]);
  }
  free(a->cams);
  free(a->h);
  free(a);
}

static int arv_open(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  *self = NULL;
  if (!cfg || !cfg->rig || !cfg->kv)
    return btf_error_set(err, BTF_EINVAL, "aravis: missing geometry or settings");
  if (cfg->rig->n_cam < 1 || cfg->rig->n_cam > ARV_MAX_CAM)
    return btf_error_set(err, BTF_ERANGE, "aravis: %d cameras (1..%d)", cfg->rig->n_cam,
                         ARV_MAX_CAM);
  aravis_t *a = calloc(1, sizeof *a);
  if (!a) return btf_error_set(err, BTF_ENOMEM, "aravis: out of memory");
  a->owner = cfg->owner;
  a->n_cam = cfg->rig->n_cam;
  a->tex_w = cfg->rig->width;
  a->tex_h = cfg->rig->height;
  a->cams = calloc((size_t)a->n_cam, sizeof *a->cams);
  if (!a->cams) {
    free(a);
    return btf_error_set(err, BTF_ENOMEM, "aravis: out of memory");
  }
  for (int i = 0; i < a->n_cam; i++) {
    a->cams[i].index = i;
    atomic_init(&a->cams[i].lost, 0);
  }
  int rc;
  if ((rc = parse_settings(a, cfg, 1, err)) || (rc = resolve(a, err))) goto fail;
  for (int i = 0; i < a->n_cam; i++)
    if ((rc = cam_connect(a, &a->cams[i], err))) goto fail;
  BTF_INFO("rig", "aravis: %d camera(s), %s, %s trigger, %dx%d texels", a->n_cam, a->fmt.name,
           a->hw_trigger ? a->line : "software", a->tex_w, a->tex_h);
  *self = a;
  return 0;
fail:
  arv_close(a);
  return rc;
}

static int arv_n_cam(void *self) { return ((aravis_t *)self)->n_cam; }

/* Writes the exposure to camera c and reads it back (to 0.5% + 1 us: the
 * fake camera keeps whole microseconds). */
static int set_exposure(aravis_t *a, acam_t *c, double us, btf_error_t *err)
{
  if (c->exposure_us == us) return 0;
  ArvDevice *dev = arv_camera_get_device(c->cam);
  GError *ge = NULL;
  char what[160];
  arv_device_set_float_feature_value(dev, c->exp_feature, us, &ge);
  if (ge) {
    /* a GenICam error is the camera refusing the value (range checks are
     * on); anything else is the transport */
    int refused = ge->domain == ARV_GC_ERROR;
    if (!refused) atomic_store(&c->lost, 1);
    snprintf(what, sizeof what, "cannot set %s = %g us", c->exp_feature, us);
    return cam_err(err, refused ? BTF_EINVAL : BTF_ETIMEDOUT, c, what, ge);
  }
  double back = arv_device_get_float_feature_value(dev, c->exp_feature, &ge);
  if (ge) {
    atomic_store(&c->lost, 1);
    return cam_err(err, BTF_ETIMEDOUT, c, "cannot read the exposure back", ge);
  }
  if (!(fabs(back - us) <= 0.005 * us + 1)) {
    snprintf(what, sizeof what, "%s = %g us reads back as %g us", c->exp_feature, us, back);
    return cam_err(err, BTF_EDEVICE, c, what, NULL);
  }
  c->exposure_us = us;
  return 0;
}

/* Hands a lost camera to cam_reconnect and returns its verdict. */
static int lost_camera(aravis_t *a, acam_t *c, const char *why, btf_error_t *err)
{
  return cam_reconnect(a, c, why, err);
}

static int arv_shoot(void *self, int n_exp, const double *exposure_s, btf_cam_shot_t *out,
                     double *rig_s, btf_error_t *err)
{
  aravis_t *a = self;
  const double t0 = btf_now_s();
  if (rig_s) *rig_s = 0;
  const size_t n_px = (size_t)a->tex_w * a->tex_h * 3;
  if (!out || !exposure_s || n_exp < 1 || n_exp > 16)
    return btf_error_set(err, BTF_EINVAL, "aravis: %d exposures (1..16)", n_exp);
  if (out->n_cam != a->n_cam || out->n_exp != n_exp || out->n_px != n_px)
    return btf_error_set(err, BTF_EINVAL,
                         "aravis: shot allocated for %d cameras x %d exposures x %zu px, the "
                         "rig gives %d x %d x %zu",
                         out->n_cam, out->n_exp, out->n_px, a->n_cam, n_exp, n_px);
  for (int k = 0; k < n_exp; k++)
    if (!(exposure_s[k] > 0) || !isfinite(exposure_s[k]) || exposure_s[k] > 3600)
      return btf_error_set(err, BTF_EINVAL, "aravis: exposure %d = %g s", k, exposure_s[k]);
  int rc;
  /* cameras lost since the last shot come back first */
  for (int i = 0; i < a->n_cam; i++) {
    acam_t *c = &a->cams[i];
    if (!c->cam || atomic_load(&c->lost)) {
      rc = lost_camera(a, c, c->cam ? "control lost" : "not connected", err);
      if (rc != BTF_ETIMEDOUT) return rc;
      /* reconnected: this shot can go on */
      memset(err, 0, sizeof *err);
    }
  }
  for (int k = 0; k < n_exp; k++) {
    const double us = exposure_s[k] * 1e6;
    for (int i = 0; i < a->n_cam; i++) {
      acam_t *c = &a->cams[i];
      if ((rc = set_exposure(a, c, us, err))) {
        if (atomic_load(&c->lost)) return lost_camera(a, c, "a register write failed", err);
        return rc;
      }
    }
    for (int i = 0; i < a->n_cam; i++) {
      ArvBuffer *b;
      acam_t *c = &a->cams[i];
      if (c->pending) {
        /* an earlier shot triggered this camera and ended before taking
         * its frame: wait for that frame (up to aravis.timeout_s) so it
         * cannot pass for this trigger's; none coming means the trigger
         * was lost */
        const double until = btf_now_s() + a->timeout_s;
        while (!(b = arv_stream_timeout_pop_buffer(c->stream, 10000)) &&
               btf_now_s() < until && !atomic_load(&c->lost))
          if (btf__rig_sleep(a->owner, 0))
            return btf_error_set(err, BTF_ECANCELED, "aravis: shot cancelled");
        if (b) {
          c->stale++;
          arv_stream_push_buffer(c->stream, b);
        }
        c->pending = 0;
      }
      while ((b = arv_stream_try_pop_buffer(a->cams[i].stream))) {
        a->cams[i].stale++;
        arv_stream_push_buffer(a->cams[i].stream, b);
      }
    }
    const guint64 t_trig_ns = (guint64)g_get_real_time() * 1000;
    for (int i = 0; i < a->n_cam; i++) a->cams[i].pending = 1;
    if (a->hw_trigger) {
      if ((rc = btf__rigdev_trigger_pulse(a->owner, err))) return rc;
    } else
      for (int i = 0; i < a->n_cam; i++) {
        acam_t *c = &a->cams[i];
        GError *ge = NULL;
        arv_camera_software_trigger(c->cam, &ge);
        if (ge) {
          char why[300];
          snprintf(why, sizeof why, "software trigger failed: %.250s", ge->message);
          g_error_free(ge);
          return lost_camera(a, c, why, err);
        }
      }
    const double deadline = btf_now_s() + exposure_s[k] + a->timeout_s;
    for (int i = 0; i < a->n_cam; i++) {
      acam_t *c = &a->cams[i];
      ArvBuffer *b = NULL;
      uint64_t id = 0;
      for (;;) {
        if (btf__rig_sleep(a->owner, 0))
          return btf_error_set(err, BTF_ECANCELED, "aravis: shot cancelled");
        double left = deadline - btf_now_s();
        if (left <= 0) break;
        if (atomic_load(&c->lost)) return lost_camera(a, c, "control lost during the shot", err);
        b = arv_stream_timeout_pop_buffer(c->stream, (guint64)(fmin(left, 0.01) * 1e6) + 1);
        if (!b) continue;
        ArvBufferStatus st = arv_buffer_get_status(b);
        if (st != ARV_BUFFER_STATUS_SUCCESS && arv_buffer_get_system_timestamp(b) >= t_trig_ns) {
          /* this trigger's frame, broken */
          c->pending = 0;
          arv_stream_push_buffer(c->stream, b);
          a->counters.timeouts++;
          c->counts.timeouts++;
          char what[160];
          snprintf(what, sizeof what, "exposure %d of %d: the frame arrived with status '%s'",
                   k + 1, n_exp, status_name(st));
          return cam_err(err, BTF_ETIMEDOUT, c, what, NULL);
        }
        id = btf_frame_id_unwrap(c->last_id, c->last_raw, c->resync, arv_buffer_get_frame_id(b));
        if (arv_buffer_get_system_timestamp(b) < t_trig_ns || id == 0 ||
            st != ARV_BUFFER_STATUS_SUCCESS) {
          c->stale++;
          arv_stream_push_buffer(c->stream, b);
          b = NULL;
          continue;
        }
        break;
      }
      if (!b) {
        a->counters.timeouts++;
        c->counts.timeouts++;
        char what[200];
        snprintf(what, sizeof what,
                 "no frame within %.3f s of the trigger (exposure %d of %d, %g s; "
                 "aravis.timeout_s = %g)",
                 exposure_s[k] + a->timeout_s, k + 1, n_exp, exposure_s[k], a->timeout_s);
        return cam_err(err, BTF_ETIMEDOUT, c, what, NULL);
      }
      int w = arv_buffer_get_image_width(b), h = arv_buffer_get_image_height(b);
      ArvPixelFormat pf = arv_buffer_get_image_pixel_format(b);
      size_t size = 0;
      const void *data = arv_buffer_get_image_data(b, &size);
      if (w != c->img_w || h != c->img_h || pf != c->pixel_format || !data) {
        arv_stream_push_buffer(c->stream, b);
        char what[200];
        snprintf(what, sizeof what,
                 "frame is %dx%d pixel format 0x%08x, configured %dx%d 0x%08x (%s)", w, h,
                 (unsigned)pf, c->img_w, c->img_h, (unsigned)c->pixel_format, a->fmt.name);
        return cam_err(err, BTF_EDEVICE, c, what, NULL);
      }
      c->pending = 0;
      btf_error_t e2 = {0};
      /* straight from the buffer at the footprint pixels (rectify.h) */
      rc = btf_rect_sample(&a->fmt, data, size, &c->map, a->sat_dn,
                           out->raw + ((size_t)i * n_exp + k) * n_px, &e2);
      const uint64_t raw_id = arv_buffer_get_frame_id(b);
      arv_stream_push_buffer(c->stream, b);
      if (rc) return cam_err(err, BTF_EDEVICE, c, e2.msg, NULL);
      c->last_id = id;
      c->last_raw = raw_id;
      c->resync = 0;
      out->frame_id[(size_t)i * n_exp + k] = id;
    }
  }
  for (int i = 0; i < a->n_cam; i++) {
    out->stamp_pattern[i] = -1;
    out->stamp_rot[i] = -1;
    out->hdr[i] = a->nz;
  }
  for (int k = 0; k < n_exp; k++) out->exposure_s[k] = exposure_s[k];
  a->counters.frames += (long)a->n_cam * n_exp;
  for (int i = 0; i < a->n_cam; i++) a->cams[i].counts.frames += n_exp;
  if (rig_s) *rig_s = btf_now_s() - t0;
  return 0;
}

static void arv_counters(void *self, btf_cam_counters_t *out)
{
  aravis_t *a = self;
  *out = a->counters;
  long miss = 0, under = 0;
  out->n_per = a->n_cam < BTF_CAM_COUNTED ? a->n_cam : BTF_CAM_COUNTED;
  for (int i = 0; i < a->n_cam; i++) {
    guint64 m, u, r;
    acc_stats(&a->cams[i], &m, &u, &r);
    miss += (long)m;
    under += (long)u;
    if (i < out->n_per) {
      out->per[i] = a->cams[i].counts;
      out->per[i].missing_packets = (long)m;
    }
  }
  out->missing_packets = miss;
  out->underruns = under;
}

const btf_camera_ops_t btf__aravis_camera_ops = {
  .name = "aravis", .open = arv_open, .n_cam = arv_n_cam, .shoot = arv_shoot,
  .counters = arv_counters, .close = arv_close, .set_noise_seed = NULL,
};
