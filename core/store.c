/* store.c — the stored-BTF directory (DESIGN §3).
 *
 * Model: NAME.btf.d/
 *   btf.json                {"format":"btfd-stored-btf","version":1,"name":..,
 *                            "pixel":"half"|"float","rig":{..},"provenance":{..}}
 *   views/r{RR}_c{CC}.exr   one single-part scanline EXR per view (rot, cam),
 *                            width x height = rig texels, channels
 *                            L{lll}.R, L{lll}.G, L{lll}.B (lll = LED index)
 * Pixel (x, y), channel ch of LED l in view (rot, cam) is entry
 * [l][(y * width + x) * 3 + ch] of that view's block, i.e. row
 * btf_rig_lv(rot, cam, l) and column btf_rig_col(x, y, ch) of B. Indices are
 * printed with at least 2 (views) and 3 (LEDs) digits; more when counts need.
 *
 * Invariants:
 * - btf.json exists only if every view file was completely written: views are
 *   written to a temporary, fsynced and renamed (exrio.c), and btf.json is
 *   written last the same way plus an fsync of the directory. A directory
 *   without btf.json is an interrupted write and btf_store_open refuses it.
 * - Re-creating a store first removes btf.json and old view files, so a
 *   half-rewritten directory never looks complete.
 * - Only one view is in memory at a time (plus, for HALF, one view of
 *   16-bit scratch): the paper preset (5 GB) streams view by view.
 * - HALF: float -> half rounds to nearest even. A finite value that would
 *   round to Inf (|x| >= 65520; up to that it rounds to 65504) is refused
 *   with BTF_ERANGE instead of being stored as Inf: store such data as FLOAT.
 *   Values below 2^-24 flush to zero, as half rounding dictates. NaN and Inf
 *   are data: they are stored and read back as such (the solver rejects them).
 * - Readers accept HALF or FLOAT per channel and always return float.
 */
#include "exrio-private.h"

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <jansson.h>
#include <limits.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#define BTF_STORE_FORMAT "btfd-stored-btf"
#define BTF_STORE_VERSION 1

struct btf_store {
  char *dir;
  btf_rig_t rig;
  int pixel;
  char name[BTF_NAME_MAX];
  char *provenance;        /* compact JSON object text, or NULL */
  int writing;
  unsigned char *written;  /* [n_view], writers only */
  uint16_t *half;          /* [n_led * n_tx] scratch for HALF writes */
  btf__exr_chan_t *chan;   /* [3 * n_led], rebuilt per call */
};

static void view_rel(char *buf, size_t n, int rot, int cam)
{
  snprintf(buf, n, "views/r%02d_c%02d.exr", rot, cam);
}

static int view_path(const btf_store_t *s, int rot, int cam, char *buf, size_t n,
                     btf_error_t *err)
{
  char rel[64];
  view_rel(rel, sizeof rel, rot, cam);
  if (snprintf(buf, n, "%s/%s", s->dir, rel) >= (int)n)
    return btf_error_set(err, BTF_ERANGE, "path too long: %s/%s", s->dir, rel);
  return 0;
}

/* Channel descriptions for one view block: element (led, col) of a block of
 * `esize`-byte elements at `base`. */
static void fill_chans(const btf_store_t *s, void *base, int esize, int type)
{
  static const char chn[3] = {'R', 'G', 'B'};
  int n_tx = btf_rig_n_tx(&s->rig);
  for (int l = 0; l < s->rig.n_led; l++)
    for (int ch = 0; ch < 3; ch++) {
      btf__exr_chan_t *c = &s->chan[3 * l + ch];
      snprintf(c->name, sizeof c->name, "L%03d.%c", l, chn[ch]);
      c->type = type;
      c->base = (char *)base + ((size_t)l * n_tx + ch) * esize;
      c->pixel_stride = 3 * esize;
      c->line_stride = (int64_t)s->rig.width * 3 * esize;
    }
}

static const char *pixel_name(int pixel) { return pixel == BTF_PIXEL_HALF ? "half" : "float"; }

static void store_free(btf_store_t *s)
{
  if (!s) return;
  free(s->dir);
  btf_rig_free(&s->rig);
  free(s->provenance);
  free(s->written);
  btf_free(s->half);
  free(s->chan);
  free(s);
}

/* Allocation shared by create and open; rig is copied. */
static int store_new(const char *dir, const btf_rig_t *rig, btf_store_t **out, btf_error_t *err)
{
  *out = NULL;
  if (rig->n_led < 1 || rig->n_cam < 1 || rig->n_rot < 1 || rig->width < 1 || rig->height < 1)
    return btf_error_set(err, BTF_EINVAL, "stored BTF %s: rig has empty counts or sizes", dir);
  /* The EXR encoder counts channels in an int16. */
  if (rig->n_led > INT16_MAX / 3)
    return btf_error_set(err, BTF_EUNSUPPORTED,
                         "stored BTF %s: %d LEDs need %d channels per view; OpenEXR allows %d",
                         dir, rig->n_led, 3 * rig->n_led, INT16_MAX);
  btf_store_t *s = calloc(1, sizeof *s);
  if (!s) return btf_error_set(err, BTF_ENOMEM, "out of memory");
  s->dir = strdup(dir);
  s->chan = calloc((size_t)rig->n_led * 3, sizeof *s->chan);
  if (!s->dir || !s->chan || btf_rig_copy(&s->rig, rig)) {
    store_free(s);
    return btf_error_set(err, BTF_ENOMEM, "out of memory");
  }
  /* trailing slashes would double in paths and spoil the default name */
  size_t n = strlen(s->dir);
  while (n > 1 && s->dir[n - 1] == '/') s->dir[--n] = 0;
  *out = s;
  return 0;
}

static void default_name(const char *dir, char *name, size_t n)
{
  const char *b = strrchr(dir, '/');
  b = b ? b + 1 : dir;
  snprintf(name, n, "%s", b);
  size_t len = strlen(name), sl = strlen(".btf.d");
  if (len > sl && !strcmp(name + len - sl, ".btf.d")) name[len - sl] = 0;
}

/* Removes what a previous store left: btf.json first (so the directory is
 * incomplete from now on), then view files and temporaries. */
static int clear_old(const btf_store_t *s, btf_error_t *err)
{
  char p[PATH_MAX];
  snprintf(p, sizeof p, "%s/btf.json", s->dir);
  if (unlink(p) && errno != ENOENT)
    return btf_error_set(err, BTF_EIO, "%s: cannot remove: %s", p, strerror(errno));
  btf_fsync_path(s->dir);
  snprintf(p, sizeof p, "%s/views", s->dir);
  DIR *d = opendir(p);
  if (!d) return btf_error_set(err, BTF_EIO, "%s: %s", p, strerror(errno));
  struct dirent *e;
  while ((e = readdir(d))) {
    int r, c, k = 0;
    if (sscanf(e->d_name, "r%d_c%d.exr%n", &r, &c, &k) == 2 && k > 0 &&
        (e->d_name[k] == 0 || !strcmp(e->d_name + k, ".tmp"))) {
      char f[PATH_MAX];
      if (snprintf(f, sizeof f, "%s/%s", p, e->d_name) < (int)sizeof f) unlink(f);
    }
  }
  closedir(d);
  return 0;
}

int btf_store_create(const char *dir, const btf_rig_t *rig, int pixel, const char *name,
                     const char *provenance_json, btf_store_t **out, btf_error_t *err)
{
  *out = NULL;
  if (!dir || !*dir || !rig)
    return btf_error_set(err, BTF_EINVAL, "stored BTF: no directory or rig given");
  if (pixel != BTF_PIXEL_HALF && pixel != BTF_PIXEL_FLOAT)
    return btf_error_set(err, BTF_EINVAL, "stored BTF %s: pixel type must be half or float", dir);
  json_t *prov = NULL;
  if (provenance_json) {
    json_error_t je;
    prov = json_loads(provenance_json, 0, &je);
    if (!json_is_object(prov)) {
      json_decref(prov);
      return btf_error_set(err, BTF_EINVAL, "stored BTF %s: provenance is not a JSON object (%s)",
                           dir, prov ? "not an object" : je.text);
    }
  }
  btf_store_t *s;
  int rc = store_new(dir, rig, &s, err);
  if (rc) {
    json_decref(prov);
    return rc;
  }
  if (prov) {
    s->provenance = json_dumps(prov, JSON_COMPACT | JSON_REAL_PRECISION(17));
    json_decref(prov);
    if (!s->provenance) {
      store_free(s);
      return btf_error_set(err, BTF_ENOMEM, "out of memory");
    }
  }
  s->pixel = pixel;
  s->writing = 1;
  if (name && *name) snprintf(s->name, sizeof s->name, "%s", name);
  else default_name(s->dir, s->name, sizeof s->name);
  s->written = calloc((size_t)btf_rig_n_view(rig), 1);
  if (pixel == BTF_PIXEL_HALF)
    s->half = btf_alloc((size_t)rig->n_led * btf_rig_n_tx(rig) * sizeof(uint16_t));
  if (!s->written || (pixel == BTF_PIXEL_HALF && !s->half)) {
    store_free(s);
    return btf_error_set(err, BTF_ENOMEM, "stored BTF %s: out of memory", dir);
  }
  char views[PATH_MAX];
  if (snprintf(views, sizeof views, "%s/views", s->dir) >= (int)sizeof views) {
    store_free(s);
    return btf_error_set(err, BTF_ERANGE, "path too long: %s", dir);
  }
  if ((rc = btf_mkdir_p(views, err)) || (rc = clear_old(s, err))) {
    store_free(s);
    return rc;
  }
  *out = s;
  return 0;
}

int btf_store_write_view(btf_store_t *s, int rot, int cam, const float *block, btf_error_t *err)
{
  if (!s || !block) return btf_error_set(err, BTF_EINVAL, "stored BTF: no store or block");
  if (!s->writing)
    return btf_error_set(err, BTF_ESTATE, "stored BTF %s: opened for reading, not writing", s->dir);
  if (rot < 0 || rot >= s->rig.n_rot || cam < 0 || cam >= s->rig.n_cam)
    return btf_error_set(err, BTF_ERANGE, "stored BTF %s: view (rot %d, cam %d) outside %d x %d",
                         s->dir, rot, cam, s->rig.n_rot, s->rig.n_cam);
  char path[PATH_MAX];
  int rc = view_path(s, rot, cam, path, sizeof path, err);
  if (rc) return rc;
  size_t n = (size_t)s->rig.n_led * btf_rig_n_tx(&s->rig);
  if (s->pixel == BTF_PIXEL_HALF) {
    for (size_t i = 0; i < n; i++) {
      uint16_t h = btf__float_to_half(block[i]);
      if ((h & 0x7fffu) == 0x7c00u && isfinite(block[i])) {
        int n_tx = btf_rig_n_tx(&s->rig), led = (int)(i / n_tx), col = (int)(i % n_tx);
        return btf_error_set(err, BTF_ERANGE,
                             "stored BTF %s: view r%02d_c%02d LED %d texel (%d,%d) %c = %g exceeds "
                             "the HALF range (max %g); store this BTF as float",
                             s->dir, rot, cam, led, (col / 3) % s->rig.width,
                             col / 3 / s->rig.width, "RGB"[col % 3], block[i],
                             (double)BTF__HALF_MAX);
      }
      s->half[i] = h;
    }
    fill_chans(s, s->half, 2, BTF__EXR_HALF);
  } else {
    fill_chans(s, (void *)block, 4, BTF__EXR_FLOAT);
  }
  btf__exr_part_desc_t part = {
    .name = NULL, .width = s->rig.width, .height = s->rig.height,
    .compression = 0 /* EXR_COMPRESSION_NONE, see exrio.c */,
    .n_chan = 3 * s->rig.n_led, .chan = s->chan, .n_attr = 0, .attr = NULL};
  rc = btf__exr_write_atomic(path, &part, 1, err);
  if (!rc) s->written[rot * s->rig.n_cam + cam] = 1;
  return rc;
}

int btf_write_text_atomic(const char *path, const char *text, btf_error_t *err)
{
  char tmp[PATH_MAX];
  if (snprintf(tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp)
    return btf_error_set(err, BTF_ERANGE, "path too long: %s", path);
  int fd = open(tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0666);
  if (fd < 0) return btf_error_set(err, BTF_EIO, "%s: %s", tmp, strerror(errno));
  size_t len = strlen(text), off = 0;
  int rc = 0;
  while (off < len) {
    ssize_t w = write(fd, text + off, len - off);
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) {
      rc = btf_error_set(err, BTF_EIO, "%s: write: %s", tmp, strerror(errno));
      break;
    }
    off += (size_t)w;
  }
  if (!rc && fsync(fd)) rc = btf_error_set(err, BTF_EIO, "%s: fsync: %s", tmp, strerror(errno));
  if (close(fd) && !rc) rc = btf_error_set(err, BTF_EIO, "%s: close: %s", tmp, strerror(errno));
  if (!rc && rename(tmp, path))
    rc = btf_error_set(err, BTF_EIO, "rename %s -> %s: %s", tmp, path, strerror(errno));
  if (rc) unlink(tmp);
  return rc;
}

/* dir/btf.json := o (indented, a final newline), through a temporary and a
 * rename, then the directory fsynced: the last step of a complete store,
 * and of amending one. */
static int write_btf_json(const char *dir, const json_t *o, btf_error_t *err)
{
  char path[PATH_MAX];
  if (snprintf(path, sizeof path, "%s/btf.json", dir) >= (int)sizeof path)
    return btf_error_set(err, BTF_ERANGE, "path too long: %s", dir);
  char *text = json_dumps(o, JSON_INDENT(2) | JSON_REAL_PRECISION(17));
  if (!text) return btf_error_set(err, BTF_ENOMEM, "stored BTF %s: cannot build btf.json", dir);
  size_t tl = strlen(text);
  char *nl = malloc(tl + 2);
  if (nl) {
    memcpy(nl, text, tl);
    memcpy(nl + tl, "\n", 2);
  }
  free(text);
  if (!nl) return btf_error_set(err, BTF_ENOMEM, "out of memory");
  int rc = btf_write_text_atomic(path, nl, err);
  free(nl);
  if (!rc) {
    int e = btf_fsync_path(dir);
    if (e) rc = btf_error_set(err, BTF_EIO, "%s: fsync of directory: %s", dir, btf_strerror(e));
  }
  return rc;
}

int btf_store_close(btf_store_t *s, btf_error_t *err)
{
  if (!s) return btf_error_set(err, BTF_EINVAL, "stored BTF: no store");
  int rc = 0;
  if (!s->writing) goto out;
  int n_view = btf_rig_n_view(&s->rig), missing = 0, first = -1;
  for (int v = 0; v < n_view; v++)
    if (!s->written[v]) {
      if (first < 0) first = v;
      missing++;
    }
  if (missing) {
    rc = btf_error_set(err, BTF_ESTATE,
                       "stored BTF %s: %d of %d views not written (first: r%02d_c%02d); "
                       "the directory stays incomplete (no btf.json)",
                       s->dir, missing, n_view, first / s->rig.n_cam, first % s->rig.n_cam);
    goto out;
  }
  char *rig_text = btf_rig_to_json(&s->rig);
  json_t *rig = rig_text ? json_loads(rig_text, 0, NULL) : NULL;
  free(rig_text);
  json_t *prov = s->provenance ? json_loads(s->provenance, 0, NULL) : json_object();
  json_t *o = rig && prov
                  ? json_pack("{s:s,s:i,s:s,s:s,s:o,s:o}", "format", BTF_STORE_FORMAT, "version",
                              BTF_STORE_VERSION, "name", s->name, "pixel", pixel_name(s->pixel),
                              "rig", rig, "provenance", prov)
                  : NULL;
  if (!o) { /* json_pack steals the references even on failure */
    if (!rig || !prov) {
      json_decref(rig);
      json_decref(prov);
    }
    rc = btf_error_set(err, BTF_ENOMEM, "stored BTF %s: cannot build btf.json", s->dir);
    goto out;
  }
  rc = write_btf_json(s->dir, o, err);
  json_decref(o);
out:
  store_free(s);
  return rc;
}

void btf_store_discard(btf_store_t *s) { store_free(s); }

/* Checks one view file against the rig: single scanline part of
 * width x height with exactly the channels L{lll}.{R,G,B}, HALF or FLOAT. */
static int check_view(const btf_store_t *s, btf__exr_in_t *f, const char *rel, btf_error_t *err)
{
  int w, h, rc;
  if (btf__exr_n_parts(f) != 1)
    return btf_error_set(err, BTF_EFORMAT, "stored BTF %s: %s has %d parts, expected 1", s->dir,
                         rel, btf__exr_n_parts(f));
  if ((rc = btf__exr_part_info(f, 0, &w, &h, err))) return rc;
  if (w != s->rig.width || h != s->rig.height)
    return btf_error_set(err, BTF_EMISMATCH, "stored BTF %s: %s is %dx%d, the rig says %dx%d",
                         s->dir, rel, w, h, s->rig.width, s->rig.height);
  int nc = btf__exr_n_chan(f, 0);
  if (nc != 3 * s->rig.n_led)
    return btf_error_set(err, BTF_EMISMATCH,
                         "stored BTF %s: %s has %d channels, expected %d (L%03d..L%03d x R,G,B)",
                         s->dir, rel, nc, 3 * s->rig.n_led, 0, s->rig.n_led - 1);
  for (int i = 0; i < nc; i++) {
    int type = -1, l = -1, k = 0;
    char c = 0;
    const char *name = btf__exr_chan_name(f, 0, i, &type);
    char want[BTF__EXR_NAME_MAX];
    if (!name || sscanf(name, "L%d.%c%n", &l, &c, &k) != 2 || name[k] || l < 0 ||
        l >= s->rig.n_led || !strchr("RGB", c) ||
        (snprintf(want, sizeof want, "L%03d.%c", l, c), strcmp(want, name)))
      return btf_error_set(err, BTF_EMISMATCH,
                           "stored BTF %s: %s has channel '%s', expected only L%03d..L%03d .R/.G/.B",
                           s->dir, rel, name ? name : "?", 0, s->rig.n_led - 1);
    if (type != BTF__EXR_HALF && type != BTF__EXR_FLOAT)
      return btf_error_set(err, BTF_EFORMAT, "stored BTF %s: %s channel %s is not HALF or FLOAT",
                           s->dir, rel, name);
  }
  /* nc distinct valid names (EXR channel names are unique) = the full set */
  return 0;
}

static int open_view(const btf_store_t *s, int rot, int cam, btf__exr_in_t **f, btf_error_t *err)
{
  char path[PATH_MAX], rel[64];
  int rc = view_path(s, rot, cam, path, sizeof path, err);
  if (rc) return rc;
  view_rel(rel, sizeof rel, rot, cam);
  if (!btf_path_exists(path))
    return btf_error_set(err, BTF_EFORMAT, "stored BTF %s: view file %s is missing", s->dir, rel);
  if ((rc = btf__exr_open(path, f, err))) return rc;
  if ((rc = check_view(s, *f, rel, err))) {
    btf__exr_close(*f);
    *f = NULL;
  }
  return rc;
}

static int parse_btf_json(btf_store_t **out, const char *dir, btf_error_t *err)
{
  char path[PATH_MAX];
  if (snprintf(path, sizeof path, "%s/btf.json", dir) >= (int)sizeof path)
    return btf_error_set(err, BTF_ERANGE, "path too long: %s", dir);
  struct stat st;
  if (stat(dir, &st) || !S_ISDIR(st.st_mode))
    return btf_error_set(err, BTF_ENOTFOUND, "stored BTF %s: no such directory", dir);
  if (!btf_path_exists(path))
    return btf_error_set(err, BTF_EFORMAT,
                         "stored BTF %s is incomplete: btf.json is missing (the writer did not "
                         "finish, or this is not a stored BTF)", dir);
  json_error_t je;
  json_t *o = json_load_file(path, 0, &je);
  if (!o)
    return btf_error_set(err, BTF_EFORMAT, "%s: %s (line %d)", path, je.text, je.line);
  const char *format = NULL, *name = NULL, *pixel = NULL;
  int version = 0, rc;
  json_t *rig = NULL, *prov = NULL;
  if (json_unpack_ex(o, &je, 0, "{s:s,s:i,s?s,s:s,s:o,s?o}", "format", &format, "version",
                     &version, "name", &name, "pixel", &pixel, "rig", &rig, "provenance",
                     &prov)) {
    rc = btf_error_set(err, BTF_EFORMAT, "%s: %s", path, je.text);
    goto out;
  }
  if (strcmp(format, BTF_STORE_FORMAT)) {
    rc = btf_error_set(err, BTF_EFORMAT, "%s: format is '%s', expected '%s'", path, format,
                       BTF_STORE_FORMAT);
    goto out;
  }
  if (version != BTF_STORE_VERSION) {
    rc = btf_error_set(err, BTF_EUNSUPPORTED, "%s: version %d, this build reads version %d",
                       path, version, BTF_STORE_VERSION);
    goto out;
  }
  int px = !strcmp(pixel, "half") ? BTF_PIXEL_HALF : !strcmp(pixel, "float") ? BTF_PIXEL_FLOAT : 0;
  if (!px) {
    rc = btf_error_set(err, BTF_EFORMAT, "%s: pixel is '%s', expected half or float", path, pixel);
    goto out;
  }
  if (prov && !json_is_object(prov) && !json_is_null(prov)) {
    rc = btf_error_set(err, BTF_EFORMAT, "%s: provenance must be an object", path);
    goto out;
  }
  char *rig_text = json_dumps(rig, JSON_COMPACT | JSON_REAL_PRECISION(17));
  btf_rig_t r;
  btf_error_t rerr = {0};
  rc = rig_text ? btf_rig_from_json(&r, rig_text, &rerr) : BTF_ENOMEM;
  free(rig_text);
  if (rc) {
    rc = btf_error_set(err, rc, "%s: %s", path, rerr.msg);
    goto out;
  }
  btf_store_t *s;
  rc = store_new(dir, &r, &s, err);
  btf_rig_free(&r);
  if (rc) goto out;
  s->pixel = px;
  if (name) snprintf(s->name, sizeof s->name, "%s", name);
  else default_name(s->dir, s->name, sizeof s->name);
  if (json_is_object(prov) &&
      !(s->provenance = json_dumps(prov, JSON_COMPACT | JSON_REAL_PRECISION(17)))) {
    store_free(s);
    rc = btf_error_set(err, BTF_ENOMEM, "out of memory");
    goto out;
  }
  *out = s;
out:
  json_decref(o);
  return rc;
}

int btf_store_open(const char *dir, btf_store_t **out, btf_error_t *err)
{
  *out = NULL;
  if (!dir || !*dir) return btf_error_set(err, BTF_EINVAL, "stored BTF: no directory given");
  btf_store_t *s = NULL;
  int rc = parse_btf_json(&s, dir, err);
  if (rc) return rc;
  /* Headers only (a few kB each): catches a missing or mismatched view now,
   * not an hour into a training run. */
  for (int r = 0; r < s->rig.n_rot; r++)
    for (int c = 0; c < s->rig.n_cam; c++) {
      btf__exr_in_t *f;
      if ((rc = open_view(s, r, c, &f, err))) {
        store_free(s);
        return rc;
      }
      btf__exr_close(f);
    }
  *out = s;
  return 0;
}

const btf_rig_t *btf_store_rig(const btf_store_t *s) { return &s->rig; }
const char *btf_store_name(const btf_store_t *s) { return s->name; }
const char *btf_store_provenance(const btf_store_t *s) { return s->provenance; }
int btf_store_pixel(const btf_store_t *s) { return s->pixel; }

int btf_store_read_view(btf_store_t *s, int rot, int cam, float *block, btf_error_t *err)
{
  if (!s || !block) return btf_error_set(err, BTF_EINVAL, "stored BTF: no store or block");
  if (rot < 0 || rot >= s->rig.n_rot || cam < 0 || cam >= s->rig.n_cam)
    return btf_error_set(err, BTF_ERANGE, "stored BTF %s: view (rot %d, cam %d) outside %d x %d",
                         s->dir, rot, cam, s->rig.n_rot, s->rig.n_cam);
  btf__exr_in_t *f;
  int rc = open_view(s, rot, cam, &f, err);
  if (rc) return rc;
  fill_chans(s, block, 4, BTF__EXR_FLOAT);
  rc = btf__exr_read_part(f, 0, s->chan, 3 * s->rig.n_led, err);
  btf__exr_close(f);
  return rc;
}

int btf_store_load(const char *dir, btf_data_t *out, btf_error_t *err)
{
  memset(out, 0, sizeof *out);
  btf_store_t *s;
  int rc = btf_store_open(dir, &s, err);
  if (rc) return rc;
  if ((rc = btf_data_alloc(out, &s->rig, s->name))) {
    btf_error_set(err, rc, "stored BTF %s: cannot hold %d x %d floats in memory", dir,
                  btf_rig_n_lv(&s->rig), btf_rig_n_tx(&s->rig));
    goto fail;
  }
  if (s->provenance && !(out->provenance_json = strdup(s->provenance))) {
    rc = btf_error_set(err, BTF_ENOMEM, "out of memory");
    goto fail;
  }
  for (int r = 0; r < s->rig.n_rot; r++)
    for (int c = 0; c < s->rig.n_cam; c++)
      if ((rc = btf_store_read_view(s, r, c, btf_data_view(out, r, c), err))) goto fail;
  store_free(s);
  return 0;
fail:
  store_free(s);
  btf_data_free(out);
  return rc;
}

int btf_store_save(const char *dir, const btf_data_t *b, int pixel, btf_error_t *err)
{
  if (!b || !b->m) return btf_error_set(err, BTF_EINVAL, "stored BTF %s: no data", dir);
  if (b->n_lv != btf_rig_n_lv(&b->rig) || b->n_tx != btf_rig_n_tx(&b->rig))
    return btf_error_set(err, BTF_EMISMATCH, "stored BTF %s: data is %d x %d, its rig says %d x %d",
                         dir, b->n_lv, b->n_tx, btf_rig_n_lv(&b->rig), btf_rig_n_tx(&b->rig));
  btf_store_t *s;
  int rc = btf_store_create(dir, &b->rig, pixel, b->name[0] ? b->name : NULL, b->provenance_json,
                            &s, err);
  if (rc) return rc;
  for (int r = 0; r < b->rig.n_rot; r++)
    for (int c = 0; c < b->rig.n_cam; c++) {
      const float *blk = b->m + (size_t)btf_rig_lv(&b->rig, r, c, 0) * b->n_tx;
      if ((rc = btf_store_write_view(s, r, c, blk, err))) {
        btf_store_discard(s);
        return rc;
      }
    }
  return btf_store_close(s, err);
}

int btf_store_amend_provenance(const char *dir, const char *key, const char *json_text,
                               btf_error_t *err)
{
  char path[PATH_MAX];
  if (snprintf(path, sizeof path, "%s/btf.json", dir) >= (int)sizeof path)
    return btf_error_set(err, BTF_ERANGE, "path too long: %s", dir);
  /* only a complete, readable store is amended */
  btf_store_t *s;
  int rc = btf_store_open(dir, &s, err);
  if (rc) return rc;
  btf_store_discard(s);
  json_error_t je;
  /* a scalar is a JSON value too (a noise floor) */
  json_t *o = json_load_file(path, 0, &je),
         *v = json_loads(json_text ? json_text : "", JSON_DECODE_ANY, NULL);
  json_t *prov = json_object_get(o, "provenance");
  if (!o || !v || !json_is_object(prov)) {
    json_decref(o), json_decref(v);
    return btf_error_set(err, BTF_EINVAL, "%s: cannot amend its provenance with '%s'", path, key);
  }
  json_object_set_new(prov, key, v);
  rc = write_btf_json(dir, o, err);
  json_decref(o);
  return rc;
}

/* ---- a database: a directory of stored BTFs (core.h) ---------------------- */

static int cmp_str(const void *a, const void *b)
{
  return strcmp(*(char *const *)a, *(char *const *)b);
}

void btf_db_class_of(const char *name, char *buf, size_t n)
{
  snprintf(buf, n, "%s", name);
  char *dash = strrchr(buf, '-');
  if (dash) *dash = 0;
}

int btf_db_list(const char *dir, const char *cls, const char *const *exclude, btf_db_t *db,
                btf_error_t *err)
{
  memset(db, 0, sizeof *db);
  DIR *d = opendir(dir);
  if (!d) return btf_error_set(err, -errno, "database %s: %s", dir, strerror(errno));
  char **names = NULL;
  int n = 0, cap = 0;
  struct dirent *e;
  while ((e = readdir(d))) {
    size_t len = strlen(e->d_name);
    if (len <= 6 || strcmp(e->d_name + len - 6, ".btf.d")) continue;
    char name[256], klass[256], json[4096];
    snprintf(name, sizeof name, "%.*s", (int)(len - 6), e->d_name);
    btf_db_class_of(name, klass, sizeof klass);
    if (cls && strcmp(cls, klass)) continue;
    int skip = 0;
    for (int i = 0; exclude && exclude[i]; i++)
      if (!strcmp(exclude[i], name)) skip = 1;
    snprintf(json, sizeof json, "%s/%s/btf.json", dir, e->d_name);
    if (skip) continue;
    if (!btf_path_exists(json)) {
      BTF_WARN("db", "%s/%s is incomplete (no btf.json): skipped", dir, e->d_name);
      continue;
    }
    if (n == cap) {
      cap = cap ? 2 * cap : 16;
      names = realloc(names, cap * sizeof *names);
    }
    names[n++] = strdup(name);
  }
  closedir(d);
  if (!n) {
    free(names);
    return btf_error_set(err, BTF_ENOTFOUND, "database %s: no %s entries", dir,
                         cls ? cls : "complete");
  }
  qsort(names, n, sizeof *names, cmp_str);
  db->n = n;
  db->name = names;
  db->path = calloc(n, sizeof *db->path);
  for (int i = 0; i < n; i++) {
    size_t l = strlen(dir) + strlen(names[i]) + 16;
    db->path[i] = malloc(l);
    snprintf(db->path[i], l, "%s/%s.btf.d", dir, names[i]);
  }
  return 0;
}

void btf_db_free(btf_db_t *db)
{
  for (int i = 0; i < db->n; i++) {
    free(db->name[i]);
    free(db->path[i]);
  }
  free(db->name);
  free(db->path);
  memset(db, 0, sizeof *db);
}
