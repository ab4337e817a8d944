/* frames.c — merged sample frames: one EXR file per schedule step.
 *
 * Model (core.h "merged sample frames"): a frame is the HDR-merged images of
 * all n_cam cameras for one sample (rotation, pattern). In memory radiance
 * and flags are n_cam * n_tx, camera-major, n_tx = width * height * 3 with
 * col = (y * width + x) * 3 + ch, exactly one row of S M B per camera.
 *
 * File: one unnamed scanline part, width x height, uncompressed FLOAT
 * channels c{CC}.R/G/B (radiance) and c{CC}.F per camera CC = 00..n_cam-1.
 * Flags are per colour sample in memory (the HDR merge runs per sample, so
 * red may saturate where blue does not) but one channel per pixel in the
 * file: F = fR + 4 fG + 16 fB with each f a btf_hdr_flag in 0..3, lossless,
 * and 0 still means "all three valid". String attribute
 * "frame" is a JSON object {"step", "rot", "pat", "n_cam", "rig_time_s",
 * "exposures_s": [...], "schedule_fp": "16 hex", "checksum": "16 hex"}, plus
 * "applied_unix_s" and "shot_unix_s" when recorded (> 0; not covered by
 * the checksum, which covers pixels only), and "noise_sd": [n_cam numbers
 * >= 0] when recorded (any > 0).
 *
 * Invariants:
 *  - checksum = FNV-1a 64 over the radiance bytes (native float32, n_cam *
 *    n_tx * 4 bytes, little-endian on every machine we build for) and then
 *    the n_cam * n_tx flag bytes. It covers what the reconstruction uses,
 *    not the metadata: a metadata change is caught by the JSON checks.
 *  - the writer goes through btf__exr_write_atomic (PATH.tmp, fsync,
 *    rename, directory fsync): a file under its final name is whole.
 *  - the reader trusts nothing: the part count, size, channel set (exactly
 *    4 * n_cam channels, n_cam from the JSON), the JSON keys and their
 *    ranges, flag values (integers 0..63) and the checksum are checked; any failure is
 *    BTF_EFORMAT (or BTF_EIO for a read error) naming the file, and f is
 *    left zeroed. A truncated file fails in the pixel decode, never later.
 */
#include "exrio-private.h"

#include <inttypes.h>
#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define FRAME_CAM_MAX BTF_FRAME_CAM_MAX

int btf_frame_alloc(btf_frame_t *f, int n_cam, int width, int height)
{
  memset(f, 0, sizeof *f);
  if (n_cam < 1 || n_cam > FRAME_CAM_MAX || width < 1 || height < 1 ||
      (size_t)width * height > SIZE_MAX / 16 / (size_t)n_cam)
    return BTF_EINVAL;
  size_t n = (size_t)n_cam * width * height * 3;
  f->radiance = btf_calloc(n, sizeof(float));
  f->flags = btf_calloc(n, 1);
  if (!f->radiance || !f->flags) {
    btf_frame_free(f);
    return BTF_ENOMEM;
  }
  f->n_cam = n_cam;
  f->width = width;
  f->height = height;
  return 0;
}

void btf_frame_free(btf_frame_t *f)
{
  if (!f) return;
  btf_free(f->radiance);
  btf_free(f->flags);
  memset(f, 0, sizeof *f);
}

static uint64_t fnv(uint64_t h, const void *p, size_t n) { return btf_fnv1a(h, p, n); }

uint64_t btf_frame_checksum(const btf_frame_t *f)
{
  size_t n = (size_t)f->n_cam * f->width * f->height * 3;
  uint64_t h = 0xcbf29ce484222325ULL;
  h = fnv(h, f->radiance, n * sizeof(float));
  return fnv(h, f->flags, n);
}

void btf_frame_path(char *buf, size_t n, const char *dir, int step)
{
  snprintf(buf, n, "%s/s%05d.exr", dir, step);
}

/* Channel table: 4 per camera, radiance into f->radiance, F into fl
 * (n_cam * width * height floats, camera-major). */
static void frame_chans(btf__exr_chan_t *ch, float *rad, float *fl, int n_cam, int w, int h)
{
  size_t n_tx = (size_t)w * h * 3;
  for (int c = 0; c < n_cam; c++) {
    for (int k = 0; k < 3; k++) {
      btf__exr_chan_t *e = &ch[4 * c + k];
      snprintf(e->name, sizeof e->name, "c%02d.%c", c, "RGB"[k]);
      e->type = BTF__EXR_FLOAT;
      e->base = rad + c * n_tx + k;
      e->pixel_stride = 3 * sizeof(float);
      e->line_stride = (int64_t)w * 3 * sizeof(float);
    }
    btf__exr_chan_t *e = &ch[4 * c + 3];
    snprintf(e->name, sizeof e->name, "c%02d.F", c);
    e->type = BTF__EXR_FLOAT;
    e->base = fl + (size_t)c * w * h;
    e->pixel_stride = sizeof(float);
    e->line_stride = (int64_t)w * sizeof(float);
  }
}

static void hex16(char *buf, uint64_t v) { snprintf(buf, 17, "%016" PRIx64, v); }

static int parse_hex16(const char *s, uint64_t *v)
{
  if (!s || strlen(s) != 16) return -1;
  uint64_t x = 0;
  for (int i = 0; i < 16; i++) {
    int c = s[i], d = c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : -1;
    if (d < 0) return -1;
    x = x << 4 | (uint64_t)d;
  }
  *v = x;
  return 0;
}

int btf_frame_write(const char *path, btf_frame_t *f, btf_error_t *err)
{
  if (!path || !f || !f->radiance || !f->flags)
    return btf_error_set(err, BTF_EINVAL, "frame: nothing to write");
  if (f->n_cam < 1 || f->n_cam > FRAME_CAM_MAX || f->width < 1 || f->height < 1)
    return btf_error_set(err, BTF_EINVAL, "frame %s: bad size %d cameras x %dx%d", path, f->n_cam,
                         f->width, f->height);
  if (f->step < 0 || f->rot < 0 || f->pat < 0)
    return btf_error_set(err, BTF_EINVAL, "frame %s: negative step/rot/pat (%d, %d, %d)", path,
                         f->step, f->rot, f->pat);
  if (f->n_exp < 0 || f->n_exp > 16)
    return btf_error_set(err, BTF_EINVAL, "frame %s: n_exp %d outside 0..16", path, f->n_exp);
  if (!isfinite(f->rig_time_s))
    return btf_error_set(err, BTF_EINVAL, "frame %s: rig_time_s is not finite", path);
  for (int k = 0; k < f->n_exp; k++)
    if (!isfinite(f->exposures_s[k]) || f->exposures_s[k] <= 0)
      return btf_error_set(err, BTF_EINVAL, "frame %s: exposures_s[%d] = %g is not > 0", path, k,
                           f->exposures_s[k]);
  size_t n_px = (size_t)f->width * f->height, n_tx = n_px * 3;
  float *fl = malloc(sizeof(float) * n_px * f->n_cam);
  btf__exr_chan_t *ch = calloc((size_t)4 * f->n_cam, sizeof *ch);
  if (!fl || !ch) {
    free(fl), free(ch);
    return btf_error_set(err, BTF_ENOMEM, "frame %s: out of memory", path);
  }
  for (int c = 0; c < f->n_cam; c++)
    for (size_t p = 0; p < n_px; p++) {
      const uint8_t *q = f->flags + c * n_tx + 3 * p;
      if (q[0] > 3 || q[1] > 3 || q[2] > 3) {
        free(fl), free(ch);
        return btf_error_set(err, BTF_EINVAL,
                             "frame %s: camera %d pixel %zu has flags %u/%u/%u, each must be a "
                             "btf_hdr_flag in 0..3", path, c, p, q[0], q[1], q[2]);
      }
      fl[c * n_px + p] = (float)(q[0] + 4 * q[1] + 16 * q[2]);
    }
  f->checksum = btf_frame_checksum(f);
  char fp[17], cs[17];
  hex16(fp, f->schedule_fp);
  hex16(cs, f->checksum);
  json_t *ex = json_array();
  for (int k = 0; k < f->n_exp; k++) json_array_append_new(ex, json_real(f->exposures_s[k]));
  json_t *o = json_pack("{s:i, s:i, s:i, s:i, s:f, s:o, s:s, s:s}", "step", f->step, "rot",
                        f->rot, "pat", f->pat, "n_cam", f->n_cam, "rig_time_s", f->rig_time_s,
                        "exposures_s", ex, "schedule_fp", fp, "checksum", cs);
  if (o && f->applied_unix_s > 0 && isfinite(f->applied_unix_s))
    json_object_set_new(o, "applied_unix_s", json_real(f->applied_unix_s));
  if (o && f->shot_unix_s > 0 && isfinite(f->shot_unix_s))
    json_object_set_new(o, "shot_unix_s", json_real(f->shot_unix_s));
  int any_nz = 0;
  for (int c = 0; c < f->n_cam; c++) {
    if (!(f->noise_sd[c] >= 0) || !isfinite(f->noise_sd[c])) {
      json_decref(o);
      free(fl), free(ch);
      return btf_error_set(err, BTF_EINVAL, "frame %s: noise_sd[%d] = %g is not >= 0", path, c,
                           (double)f->noise_sd[c]);
    }
    any_nz |= f->noise_sd[c] > 0;
  }
  if (o && any_nz) {
    json_t *nz = json_array();
    for (int c = 0; c < f->n_cam; c++) json_array_append_new(nz, json_real(f->noise_sd[c]));
    json_object_set_new(o, "noise_sd", nz);
  }
  char *js = o ? json_dumps(o, JSON_COMPACT | JSON_REAL_PRECISION(17)) : NULL;
  json_decref(o);
  if (!js) {
    free(fl), free(ch);
    return btf_error_set(err, BTF_ENOMEM, "frame %s: cannot encode metadata", path);
  }
  frame_chans(ch, f->radiance, fl, f->n_cam, f->width, f->height);
  btf__exr_attr_t at = {.name = "frame", .kind = BTF__EXR_ATTR_STRING, .s = js};
  btf__exr_part_desc_t part = {.name = NULL, .width = f->width, .height = f->height,
                               .compression = 0, .n_chan = 4 * f->n_cam, .chan = ch,
                               .n_attr = 1, .attr = &at};
  int rc = btf__exr_write_atomic(path, &part, 1, err);
  free(js), free(fl), free(ch);
  return rc;
}

static int jint(json_t *o, const char *k, int lo, int hi, int *v, const char *path,
                btf_error_t *err)
{
  json_t *x = json_object_get(o, k);
  if (!json_is_integer(x) || json_integer_value(x) < lo || json_integer_value(x) > hi)
    return btf_error_set(err, BTF_EFORMAT, "frame %s: field '%s' missing or not an integer in %d..%d",
                         path, k, lo, hi);
  *v = (int)json_integer_value(x);
  return 0;
}

static int parse_meta(const char *js, btf_frame_t *f, uint64_t *cs, const char *path,
                      btf_error_t *err)
{
  json_error_t je;
  json_t *o = json_loads(js, 0, &je);
  int rc = 0;
  if (!json_is_object(o)) {
    rc = btf_error_set(err, BTF_EFORMAT, "frame %s: attribute 'frame' is not a JSON object", path);
    goto out;
  }
  static const char *keys[] = {"step", "rot", "pat", "n_cam", "rig_time_s",
                               "exposures_s", "schedule_fp", "checksum", "applied_unix_s",
                               "shot_unix_s", "noise_sd"};
  const char *key;
  json_t *val;
  json_object_foreach(o, key, val) {
    int known = 0;
    for (size_t i = 0; i < sizeof keys / sizeof *keys; i++) known |= !strcmp(key, keys[i]);
    if (!known) {
      rc = btf_error_set(err, BTF_EFORMAT, "frame %s: unknown field '%s'", path, key);
      goto out;
    }
  }
  if ((rc = jint(o, "step", 0, INT32_MAX, &f->step, path, err)) ||
      (rc = jint(o, "rot", 0, INT32_MAX, &f->rot, path, err)) ||
      (rc = jint(o, "pat", 0, INT32_MAX, &f->pat, path, err)) ||
      (rc = jint(o, "n_cam", 1, FRAME_CAM_MAX, &f->n_cam, path, err)))
    goto out;
  json_t *t = json_object_get(o, "rig_time_s");
  if (!json_is_number(t) || !isfinite(json_number_value(t))) {
    rc = btf_error_set(err, BTF_EFORMAT, "frame %s: field 'rig_time_s' missing or not finite", path);
    goto out;
  }
  f->rig_time_s = json_number_value(t);
  json_t *ex = json_object_get(o, "exposures_s");
  if (!json_is_array(ex) || json_array_size(ex) > 16) {
    rc = btf_error_set(err, BTF_EFORMAT, "frame %s: field 'exposures_s' missing or longer than 16",
                       path);
    goto out;
  }
  f->n_exp = (int)json_array_size(ex);
  for (int k = 0; k < f->n_exp; k++) {
    json_t *e = json_array_get(ex, k);
    double v = json_is_number(e) ? json_number_value(e) : NAN;
    if (!(isfinite(v) && v > 0)) {
      rc = btf_error_set(err, BTF_EFORMAT, "frame %s: exposures_s[%d] is not a number > 0", path, k);
      goto out;
    }
    f->exposures_s[k] = v;
  }
  static const char *wall[] = {"applied_unix_s", "shot_unix_s"};
  double *wall_dst[] = {&f->applied_unix_s, &f->shot_unix_s};
  for (int i = 0; i < 2; i++) {
    json_t *w = json_object_get(o, wall[i]);
    *wall_dst[i] = 0;
    if (!w) continue;
    if (!json_is_number(w) || !(json_number_value(w) > 0) || !isfinite(json_number_value(w))) {
      rc = btf_error_set(err, BTF_EFORMAT, "frame %s: field '%s' is not a time > 0", path, wall[i]);
      goto out;
    }
    *wall_dst[i] = json_number_value(w);
  }
  json_t *nz = json_object_get(o, "noise_sd");
  if (nz) {
    if (!json_is_array(nz) || (int)json_array_size(nz) != f->n_cam) {
      rc = btf_error_set(err, BTF_EFORMAT, "frame %s: field 'noise_sd' is not %d numbers", path,
                         f->n_cam);
      goto out;
    }
    for (int c = 0; c < f->n_cam; c++) {
      json_t *e = json_array_get(nz, c);
      const double v = json_is_number(e) ? json_number_value(e) : NAN;
      if (!(v >= 0) || !isfinite(v) || v > 3e38) {
        rc = btf_error_set(err, BTF_EFORMAT, "frame %s: noise_sd[%d] is not a number >= 0", path,
                           c);
        goto out;
      }
      f->noise_sd[c] = (float)v;
    }
  }
  if (parse_hex16(json_string_value(json_object_get(o, "schedule_fp")), &f->schedule_fp)) {
    rc = btf_error_set(err, BTF_EFORMAT, "frame %s: field 'schedule_fp' is not 16 hex digits", path);
    goto out;
  }
  if (parse_hex16(json_string_value(json_object_get(o, "checksum")), cs)) {
    rc = btf_error_set(err, BTF_EFORMAT, "frame %s: field 'checksum' is not 16 hex digits", path);
    goto out;
  }
out:
  json_decref(o);
  return rc;
}

int btf_frame_read(const char *path, btf_frame_t *f, btf_error_t *err)
{
  memset(f, 0, sizeof *f);
  if (!path) return btf_error_set(err, BTF_EINVAL, "frame: no path");
  btf__exr_in_t *in;
  int rc = btf__exr_open(path, &in, err);
  if (rc) return rc;
  btf_frame_t m = {0};
  float *fl = NULL;
  btf__exr_chan_t *ch = NULL;
  const char *js = NULL;
  uint64_t cs = 0;
  int w, h;
  if (btf__exr_n_parts(in) != 1) {
    rc = btf_error_set(err, BTF_EFORMAT, "frame %s: %d parts, a frame has one", path,
                       btf__exr_n_parts(in));
    goto fail;
  }
  if (btf__exr_attr_string(in, 0, "frame", &js)) {
    rc = btf_error_set(err, BTF_EFORMAT, "frame %s: string attribute 'frame' missing", path);
    goto fail;
  }
  if ((rc = parse_meta(js, &m, &cs, path, err))) goto fail;
  if ((rc = btf__exr_part_info(in, 0, &w, &h, err))) goto fail;
  if (btf__exr_n_chan(in, 0) != 4 * m.n_cam) {
    rc = btf_error_set(err, BTF_EFORMAT,
                       "frame %s: %d channels, expected 4 per camera for %d cameras", path,
                       btf__exr_n_chan(in, 0), m.n_cam);
    goto fail;
  }
  if ((rc = btf_frame_alloc(f, m.n_cam, w, h))) {
    rc = btf_error_set(err, rc, "frame %s: cannot allocate %d cameras x %dx%d", path, m.n_cam, w, h);
    goto fail;
  }
  size_t n_px = (size_t)w * h, n_tx = 3 * n_px;
  fl = malloc(sizeof(float) * n_px * m.n_cam);
  ch = calloc((size_t)4 * m.n_cam, sizeof *ch);
  if (!fl || !ch) {
    rc = btf_error_set(err, BTF_ENOMEM, "frame %s: out of memory", path);
    goto fail;
  }
  frame_chans(ch, f->radiance, fl, m.n_cam, w, h);
  for (int i = 0; i < 4 * m.n_cam; i++)
    if (btf__exr_find_chan(in, 0, ch[i].name) < 0) {
      rc = btf_error_set(err, BTF_EFORMAT, "frame %s: channel '%s' missing", path, ch[i].name);
      goto fail;
    }
  if ((rc = btf__exr_read_part(in, 0, ch, 4 * m.n_cam, err))) {
    if (rc != BTF_EIO) rc = BTF_EFORMAT;
    goto fail;
  }
  for (int c = 0; c < m.n_cam; c++)
    for (size_t p = 0; p < n_px; p++) {
      float v = fl[c * n_px + p];
      if (!(v >= 0 && v <= 63 && v == floorf(v))) {
        rc = btf_error_set(err, BTF_EFORMAT,
                           "frame %s: camera %d pixel %zu: flag %g is not an integer in 0..63",
                           path, c, p, v);
        goto fail;
      }
      int iv = (int)v;
      uint8_t *q = f->flags + c * n_tx + 3 * p;
      q[0] = iv & 3, q[1] = (iv >> 2) & 3, q[2] = (iv >> 4) & 3;
    }
  f->step = m.step, f->rot = m.rot, f->pat = m.pat;
  f->rig_time_s = m.rig_time_s;
  f->n_exp = m.n_exp;
  memcpy(f->exposures_s, m.exposures_s, sizeof f->exposures_s);
  f->schedule_fp = m.schedule_fp;
  f->applied_unix_s = m.applied_unix_s, f->shot_unix_s = m.shot_unix_s;
  memcpy(f->noise_sd, m.noise_sd, sizeof f->noise_sd);
  f->checksum = btf_frame_checksum(f);
  if (f->checksum != cs) {
    rc = btf_error_set(err, BTF_EFORMAT,
                       "frame %s: checksum %016" PRIx64 " of the pixels, the file says %016" PRIx64
                       " (corrupt)", path, f->checksum, cs);
    goto fail;
  }
  free(fl), free(ch);
  btf__exr_close(in);
  return 0;
fail:
  free(fl), free(ch);
  btf__exr_close(in);
  btf_frame_free(f);
  return rc;
}

int btf_frame_dead_cameras(const btf_frame_t *f, unsigned char *dead, float *frac_out,
                           float *others_out)
{
  const int nc = f->n_cam;
  const size_t n = (size_t)f->width * f->height * 3;
  memset(dead, 0, (size_t)(nc > 0 ? nc : 0));
  if (nc < 2 || !f->flags) return 0;
  float *frac = malloc(sizeof(float) * nc * 2);
  if (!frac) return 0;
  float *o = frac + nc;
  for (int cam = 0; cam < nc; cam++) {
    size_t dk = 0;
    for (size_t j = 0; j < n; j++) dk += (f->flags[(size_t)cam * n + j] & BTF_HDR_DARK) != 0;
    frac[cam] = n ? (float)dk / n : 0;
    if (frac_out) frac_out[cam] = frac[cam];
  }
  int k = 0;
  for (int cam = 0; cam < nc; cam++) {
    if (frac[cam] < BTF_FRAME_DEAD_DARK) continue;
    size_t q = 0;
    for (int c = 0; c < nc; c++)
      if (c != cam) o[q++] = frac[c];
    const float med = (float)btf_median_inplace_f(o, q); /* the others' */
    if (others_out) others_out[cam] = med;
    if (med > BTF_FRAME_LIVE_DARK) continue;
    dead[cam] = 1;
    k++;
  }
  free(frac);
  return k;
}
