/* exrio.c — scanline EXR parts with named channels, over the OpenEXR C core.
 *
 * Model: a file is a list of scanline parts; a part is width x height pixels
 * of named channels, each HALF or FLOAT, stored sorted by name. We never rely
 * on channel order: encoder and decoder channels are matched to the caller's
 * descriptions by name, once per part.
 *
 * Compression: core/ writes EXR_COMPRESSION_NONE. A view of the paper preset
 * is 19 MB in HALF; ZIP manages ~30 MB/s on the target machines, which would
 * make a 5 GB BTF a three-minute write, and the data (HDR radiance, noisy
 * coefficients) barely compresses. The reader decodes every compression the
 * C core knows, so imported or hand-made files may use any. Do not turn on
 * ZIP or ZIPS here with Debian 12's OpenEXR 3.1: its C-core encoder writes
 * a corrupt chunk when zlib's output is exactly the raw size (upstream
 * issue 2306, fixed in 3.4; tests/tools/utia-gen.c met it on 12 of 403 small
 * images). Neither the C++ library, which labs' files come from, nor the
 * C core's decoder is affected.
 *
 * Errors: the C core reports details through a callback; we keep the last
 * message in a thread-local buffer and prefix it with the file name, so the
 * operator reads "views/r00_c03.exr: reading chunk at y=5: ..." rather than a
 * code. The callback never prints (the library default writes to stderr).
 *
 * The C core is single-threaded per context; one context lives inside one
 * btf__exr_in_t or one write call.
 */
#include "exrio-private.h"

#include <errno.h>
#include <limits.h>
#include <openexr.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

/* ---- half floats --------------------------------------------------------- */

static inline uint32_t f2u(float f)
{
  uint32_t u;
  memcpy(&u, &f, 4);
  return u;
}

static inline float u2f(uint32_t u)
{
  float f;
  memcpy(&f, &u, 4);
  return f;
}

uint16_t btf__float_to_half(float f)
{
  uint32_t u = f2u(f);
  uint16_t sign = (uint16_t)((u >> 16) & 0x8000u);
  u &= 0x7fffffffu;
  if (u >= 0x7f800000u) /* Inf stays Inf; NaN becomes a quiet NaN */
    return sign | (u > 0x7f800000u ? 0x7e00u : 0x7c00u);
  if (u >= 0x477ff000u) /* >= 65520: rounds past 65504 */
    return sign | 0x7c00u;
  if (u >= 0x38800000u) { /* normal half: >= 2^-14 */
    uint32_t h = ((((u >> 23) - 127 + 15) << 10) | ((u & 0x7fffffu) >> 13));
    uint32_t rem = u & 0x1fffu;
    if (rem > 0x1000u || (rem == 0x1000u && (h & 1))) h++; /* carry may bump the exponent: correct */
    return sign | (uint16_t)h;
  }
  if (u <= 0x33000000u) /* <= 2^-25: ties to the even zero */
    return sign;
  /* subnormal half: units of 2^-24 */
  uint32_t e = u >> 23, m = (u & 0x7fffffu) | 0x800000u;
  uint32_t shift = 126 - e; /* 14..24 */
  uint32_t h = m >> shift, rem = m & ((1u << shift) - 1), half = 1u << (shift - 1);
  if (rem > half || (rem == half && (h & 1))) h++;
  return sign | (uint16_t)h;
}

float btf__half_to_float(uint16_t h)
{
  uint32_t sign = (uint32_t)(h & 0x8000u) << 16;
  uint32_t e = (h >> 10) & 0x1f, m = h & 0x3ffu;
  if (e == 0) {
    float v = (float)m * 0x1p-24f; /* exact: m < 2^10 */
    return sign ? -v : v;
  }
  if (e == 31) return u2f(sign | 0x7f800000u | (m << 13));
  return u2f(sign | ((e - 15 + 127) << 23) | (m << 13));
}

/* ---- errors -------------------------------------------------------------- */

static _Thread_local char exr_last[320];

static void on_exr_error(exr_const_context_t ctxt, exr_result_t code, const char *msg)
{
  (void)ctxt;
  snprintf(exr_last, sizeof exr_last, "%s",
           msg && *msg ? msg : exr_get_default_error_message(code));
}

static int map_rv(exr_result_t rv, int reading)
{
  switch (rv) {
  case EXR_ERR_OUT_OF_MEMORY: return BTF_ENOMEM;
  case EXR_ERR_FILE_ACCESS:
  case EXR_ERR_WRITE_IO: return BTF_EIO;
  case EXR_ERR_READ_IO: return reading ? BTF_EFORMAT : BTF_EIO; /* short read = truncated */
  case EXR_ERR_FEATURE_NOT_IMPLEMENTED: return BTF_EUNSUPPORTED;
  default: return reading ? BTF_EFORMAT : BTF_EINVAL;
  }
}

static int exr_fail(btf_error_t *err, exr_result_t rv, int reading, const char *path,
                    const char *what)
{
  const char *detail = exr_last[0] ? exr_last : exr_get_default_error_message(rv);
  int code = map_rv(rv, reading);
  if (reading && rv == EXR_ERR_READ_IO)
    return btf_error_set(err, code, "%s: %s: %s (file truncated?)", path, what, detail);
  return btf_error_set(err, code, "%s: %s: %s", path, what, detail);
}

static void init_ctx(exr_context_initializer_t *init)
{
  exr_context_initializer_t d = EXR_DEFAULT_CONTEXT_INITIALIZER;
  *init = d;
  init->error_handler_fn = on_exr_error;
  exr_last[0] = 0;
}

static int elem_bytes(int type) { return type == BTF__EXR_HALF ? 2 : 4; }

/* ---- writing ------------------------------------------------------------- */

static int check_desc(const char *path, const btf__exr_part_desc_t *p, btf_error_t *err)
{
  if (p->width < 1 || p->height < 1 || p->n_chan < 1 || p->n_chan > INT16_MAX)
    return btf_error_set(err, BTF_EINVAL, "%s: part %s: %dx%d pixels, %d channels is not writable",
                         path, p->name ? p->name : "(single)", p->width, p->height, p->n_chan);
  for (int c = 0; c < p->n_chan; c++) {
    const btf__exr_chan_t *ch = &p->chan[c];
    if ((ch->type != BTF__EXR_HALF && ch->type != BTF__EXR_FLOAT) || !ch->base ||
        ch->pixel_stride <= 0 || ch->pixel_stride > INT32_MAX || ch->line_stride <= 0 ||
        ch->line_stride > INT32_MAX || !ch->name[0])
      return btf_error_set(err, BTF_EINVAL, "%s: channel '%s': bad type or layout", path, ch->name);
  }
  return 0;
}

/* Encoder channel i (file order) -> caller channel; -1 if unmatched. */
static int *match_channels(const exr_coding_channel_info_t *ec, int n_ec,
                           const btf__exr_chan_t *chan, int n_chan)
{
  int *perm = malloc(sizeof(int) * (n_ec > 0 ? n_ec : 1));
  if (!perm) return NULL;
  for (int i = 0; i < n_ec; i++) {
    perm[i] = -1;
    for (int c = 0; c < n_chan; c++)
      if (!strcmp(ec[i].channel_name, chan[c].name)) {
        perm[i] = c;
        break;
      }
  }
  return perm;
}

static int write_part_pixels(exr_context_t ctx, int idx, const char *path,
                             const btf__exr_part_desc_t *p, btf_error_t *err)
{
  int32_t spc = 1;
  exr_result_t rv = exr_get_scanlines_per_chunk(ctx, idx, &spc);
  if (rv) return exr_fail(err, rv, 0, path, "scanlines per chunk");
  exr_encode_pipeline_t enc = EXR_ENCODE_PIPELINE_INITIALIZER;
  int started = 0, rc = 0, *perm = NULL;
  for (int y = 0; y < p->height; y += spc) {
    exr_chunk_info_t ci;
    rv = exr_write_scanline_chunk_info(ctx, idx, y, &ci);
    if (!rv) rv = started ? exr_encoding_update(ctx, idx, &ci, &enc)
                          : exr_encoding_initialize(ctx, idx, &ci, &enc);
    if (rv) {
      rc = exr_fail(err, rv, 0, path, "preparing chunk");
      break;
    }
    if (!perm) {
      perm = match_channels(enc.channels, enc.channel_count, p->chan, p->n_chan);
      if (!perm) {
        rc = btf_error_set(err, BTF_ENOMEM, "%s: out of memory", path);
        break;
      }
    }
    for (int i = 0; i < enc.channel_count; i++) {
      exr_coding_channel_info_t *e = &enc.channels[i];
      const btf__exr_chan_t *c = &p->chan[perm[i]]; /* every channel was added by us */
      e->user_data_type = (uint16_t)c->type;
      e->user_bytes_per_element = (int16_t)elem_bytes(c->type);
      e->user_pixel_stride = (int32_t)c->pixel_stride;
      e->user_line_stride = (int32_t)c->line_stride;
      e->encode_from_ptr = (const uint8_t *)c->base + (int64_t)ci.start_y * c->line_stride;
    }
    if (!started) {
      rv = exr_encoding_choose_default_routines(ctx, idx, &enc);
      if (rv) {
        rc = exr_fail(err, rv, 0, path, "choosing encoder");
        break;
      }
      started = 1;
    }
    rv = exr_encoding_run(ctx, idx, &enc);
    if (rv) {
      rc = exr_fail(err, rv, 0, path, "writing pixels");
      break;
    }
  }
  if (started || enc.channels) exr_encoding_destroy(ctx, &enc);
  free(perm);
  return rc;
}

static int fsync_parent(const char *path)
{
  char dir[PATH_MAX];
  snprintf(dir, sizeof dir, "%s", path);
  char *slash = strrchr(dir, '/');
  if (!slash) return btf_fsync_path(".");
  if (slash == dir) slash[1] = 0;
  else *slash = 0;
  return btf_fsync_path(dir);
}

int btf__exr_write_atomic(const char *path, const btf__exr_part_desc_t *parts, int n_parts,
                          btf_error_t *err)
{
  char tmp[PATH_MAX];
  if (snprintf(tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp)
    return btf_error_set(err, BTF_ERANGE, "path too long: %s", path);
  if (n_parts < 1 || (n_parts > 1 && !parts[0].name))
    return btf_error_set(err, BTF_EINVAL, "%s: multi-part files need part names", path);
  for (int i = 0; i < n_parts; i++) {
    int rc = check_desc(path, &parts[i], err);
    if (rc) return rc;
  }
  exr_context_initializer_t init;
  init_ctx(&init);
  exr_context_t ctx = NULL;
  unlink(tmp); /* a stale temporary from a crash */
  exr_result_t rv = exr_start_write(&ctx, tmp, EXR_WRITE_FILE_DIRECTLY, &init);
  if (rv) return exr_fail(err, rv, 0, tmp, "creating file");
  /* Multi-part readers (the C++ library, exrheader) insist that parts share
   * displayWindow: make it the bounding box of all data windows. */
  exr_attr_box2i_t disp;
  memset(&disp, 0, sizeof disp);
  for (int pi = 0; pi < n_parts; pi++) {
    if (parts[pi].width - 1 > disp.max.x) disp.max.x = parts[pi].width - 1;
    if (parts[pi].height - 1 > disp.max.y) disp.max.y = parts[pi].height - 1;
  }
  int rc = 0;
  for (int pi = 0; pi < n_parts && !rc; pi++) {
    const btf__exr_part_desc_t *p = &parts[pi];
    int idx = -1;
    rv = exr_add_part(ctx, p->name, EXR_STORAGE_SCANLINE, &idx);
    if (!rv)
      rv = exr_initialize_required_attr_simple(ctx, idx, p->width, p->height,
                                               (exr_compression_t)p->compression);
    if (!rv) rv = exr_set_display_window(ctx, idx, &disp);
    for (int c = 0; !rv && c < p->n_chan; c++)
      rv = exr_add_channel(ctx, idx, p->chan[c].name, (exr_pixel_type_t)p->chan[c].type,
                           EXR_PERCEPTUALLY_LINEAR, 1, 1);
    for (int a = 0; !rv && a < p->n_attr; a++) {
      const btf__exr_attr_t *at = &p->attr[a];
      switch (at->kind) {
      case BTF__EXR_ATTR_STRING: rv = exr_attr_set_string(ctx, idx, at->name, at->s); break;
      case BTF__EXR_ATTR_INT: rv = exr_attr_set_int(ctx, idx, at->name, at->i); break;
      case BTF__EXR_ATTR_FLOATV:
        rv = exr_attr_set_float_vector(ctx, idx, at->name, at->n, at->fv);
        break;
      default: rv = EXR_ERR_INVALID_ARGUMENT;
      }
    }
    if (rv) rc = exr_fail(err, rv, 0, tmp, "building header");
  }
  if (!rc && (rv = exr_write_header(ctx))) rc = exr_fail(err, rv, 0, tmp, "writing header");
  for (int pi = 0; pi < n_parts && !rc; pi++)
    rc = write_part_pixels(ctx, pi, tmp, &parts[pi], err);
  rv = exr_finish(&ctx);
  if (!rc && rv) rc = exr_fail(err, rv, 0, tmp, "finishing file");
  if (!rc) {
    int e = btf_fsync_path(tmp);
    if (e) rc = btf_error_set(err, BTF_EIO, "%s: fsync: %s", tmp, btf_strerror(e));
  }
  if (!rc && rename(tmp, path))
    rc = btf_error_set(err, BTF_EIO, "rename %s -> %s: %s", tmp, path, strerror(errno));
  if (!rc) {
    int e = fsync_parent(path);
    if (e) rc = btf_error_set(err, BTF_EIO, "%s: fsync of directory: %s", path, btf_strerror(e));
  }
  if (rc) unlink(tmp);
  return rc;
}

/* ---- reading ------------------------------------------------------------- */

struct btf__exr_in {
  exr_context_t ctx;
  int n_parts;
  char *path;
};

int btf__exr_open(const char *path, btf__exr_in_t **out, btf_error_t *err)
{
  *out = NULL;
  struct stat st;
  if (stat(path, &st))
    return btf_error_set(err, errno == ENOENT ? BTF_ENOTFOUND : BTF_EIO, "%s: %s", path,
                         strerror(errno));
  if (!S_ISREG(st.st_mode))
    return btf_error_set(err, BTF_EFORMAT, "%s: not a regular file", path);
  btf__exr_in_t *f = calloc(1, sizeof *f);
  if (!f || !(f->path = strdup(path))) {
    free(f);
    return btf_error_set(err, BTF_ENOMEM, "%s: out of memory", path);
  }
  exr_context_initializer_t init;
  init_ctx(&init);
  exr_result_t rv = exr_start_read(&f->ctx, path, &init);
  if (!rv) rv = exr_get_count(f->ctx, &f->n_parts);
  if (rv) {
    int rc = exr_fail(err, rv, 1, path, "not a readable OpenEXR file");
    btf__exr_close(f);
    return rc;
  }
  *out = f;
  return 0;
}

void btf__exr_close(btf__exr_in_t *f)
{
  if (!f) return;
  if (f->ctx) exr_finish(&f->ctx);
  free(f->path);
  free(f);
}

const char *btf__exr_path(const btf__exr_in_t *f) { return f->path; }
int btf__exr_n_parts(const btf__exr_in_t *f) { return f->n_parts; }

const char *btf__exr_part_name(const btf__exr_in_t *f, int part)
{
  const char *name = NULL;
  if (exr_get_name(f->ctx, part, &name)) return NULL;
  return name;
}

int btf__exr_find_part(const btf__exr_in_t *f, const char *name)
{
  for (int i = 0; i < f->n_parts; i++) {
    const char *n = btf__exr_part_name(f, i);
    if (n && !strcmp(n, name)) return i;
  }
  return -1;
}

int btf__exr_part_info(const btf__exr_in_t *f, int part, int *width, int *height,
                       btf_error_t *err)
{
  exr_storage_t st;
  exr_attr_box2i_t dw;
  const exr_attr_chlist_t *cl = NULL;
  exr_last[0] = 0;
  exr_result_t rv = exr_get_storage(f->ctx, part, &st);
  if (rv) return exr_fail(err, rv, 1, f->path, "part storage");
  if (st != EXR_STORAGE_SCANLINE)
    return btf_error_set(err, BTF_EUNSUPPORTED, "%s: part %d is %s, only scanline images are supported",
                         f->path, part, st == EXR_STORAGE_TILED ? "tiled" : "deep");
  if ((rv = exr_get_data_window(f->ctx, part, &dw)) || (rv = exr_get_channels(f->ctx, part, &cl)))
    return exr_fail(err, rv, 1, f->path, "part header");
  int64_t w = (int64_t)dw.max.x - dw.min.x + 1, h = (int64_t)dw.max.y - dw.min.y + 1;
  if (w < 1 || h < 1 || w > INT32_MAX || h > INT32_MAX)
    return btf_error_set(err, BTF_EFORMAT, "%s: bad data window", f->path);
  for (int i = 0; i < cl->num_channels; i++)
    if (cl->entries[i].x_sampling != 1 || cl->entries[i].y_sampling != 1)
      return btf_error_set(err, BTF_EUNSUPPORTED, "%s: channel %s is subsampled", f->path,
                           cl->entries[i].name.str);
  *width = (int)w;
  *height = (int)h;
  return 0;
}

int btf__exr_n_chan(const btf__exr_in_t *f, int part)
{
  const exr_attr_chlist_t *cl = NULL;
  if (exr_get_channels(f->ctx, part, &cl) || !cl) return 0;
  return cl->num_channels;
}

const char *btf__exr_chan_name(const btf__exr_in_t *f, int part, int i, int *type)
{
  const exr_attr_chlist_t *cl = NULL;
  if (exr_get_channels(f->ctx, part, &cl) || !cl || i < 0 || i >= cl->num_channels) return NULL;
  if (type) *type = (int)cl->entries[i].pixel_type;
  return cl->entries[i].name.str;
}

int btf__exr_find_chan(const btf__exr_in_t *f, int part, const char *name)
{
  const exr_attr_chlist_t *cl = NULL;
  if (exr_get_channels(f->ctx, part, &cl) || !cl) return -1;
  /* sorted by name: binary search */
  int lo = 0, hi = cl->num_channels - 1;
  while (lo <= hi) {
    int mid = (lo + hi) / 2, c = strcmp(cl->entries[mid].name.str, name);
    if (!c) return mid;
    if (c < 0) lo = mid + 1;
    else hi = mid - 1;
  }
  for (int i = 0; i < cl->num_channels; i++) /* in case a writer did not sort */
    if (!strcmp(cl->entries[i].name.str, name)) return i;
  return -1;
}

static int attr_of(const btf__exr_in_t *f, int part, const char *name, exr_attribute_type_t t,
                   const exr_attribute_t **a)
{
  if (exr_get_attribute_by_name(f->ctx, part, name, a) || !*a) return BTF_ENOTFOUND;
  return (*a)->type == t ? 0 : BTF_EFORMAT;
}

int btf__exr_attr_string(const btf__exr_in_t *f, int part, const char *name, const char **s)
{
  const exr_attribute_t *a;
  int rc = attr_of(f, part, name, EXR_ATTR_STRING, &a);
  if (rc) return rc;
  if (!a->string || !a->string->str) return BTF_EFORMAT;
  /* The stored string is not guaranteed to be NUL-free; a JSON parser would
   * stop at an embedded NUL, which then fails to parse: acceptable. */
  *s = a->string->str;
  return 0;
}

int btf__exr_attr_int(const btf__exr_in_t *f, int part, const char *name, int32_t *v)
{
  const exr_attribute_t *a;
  int rc = attr_of(f, part, name, EXR_ATTR_INT, &a);
  if (rc) return rc;
  *v = a->i;
  return 0;
}

int btf__exr_attr_floatv(const btf__exr_in_t *f, int part, const char *name, const float **v,
                         int32_t *n)
{
  const exr_attribute_t *a;
  int rc = attr_of(f, part, name, EXR_ATTR_FLOAT_VECTOR, &a);
  if (rc) return rc;
  if (!a->floatvector || (a->floatvector->length > 0 && !a->floatvector->arr)) return BTF_EFORMAT;
  *v = a->floatvector->arr;
  *n = a->floatvector->length;
  return 0;
}

int btf__exr_read_part(btf__exr_in_t *f, int part, const btf__exr_chan_t *chan, int n_chan,
                       btf_error_t *err)
{
  int w, h, rc = btf__exr_part_info(f, part, &w, &h, err);
  if (rc) return rc;
  for (int c = 0; c < n_chan; c++) {
    int i = btf__exr_find_chan(f, part, chan[c].name), type = -1;
    if (i < 0)
      return btf_error_set(err, BTF_EFORMAT, "%s: channel %s is missing", f->path, chan[c].name);
    btf__exr_chan_name(f, part, i, &type);
    if (type != BTF__EXR_HALF && type != BTF__EXR_FLOAT)
      return btf_error_set(err, BTF_EFORMAT, "%s: channel %s is not HALF or FLOAT", f->path,
                           chan[c].name);
    if (chan[c].pixel_stride < 4 || chan[c].pixel_stride > INT32_MAX ||
        chan[c].line_stride < 4 || chan[c].line_stride > INT32_MAX || !chan[c].base)
      return btf_error_set(err, BTF_EINVAL, "%s: channel %s: bad memory layout", f->path,
                           chan[c].name);
  }
  exr_attr_box2i_t dw;
  int32_t spc = 1;
  exr_last[0] = 0;
  exr_result_t rv = exr_get_data_window(f->ctx, part, &dw);
  if (!rv) rv = exr_get_scanlines_per_chunk(f->ctx, part, &spc);
  if (rv) return exr_fail(err, rv, 1, f->path, "part header");
  if (spc < 1) return btf_error_set(err, BTF_EFORMAT, "%s: bad scanlines per chunk", f->path);

  exr_decode_pipeline_t dec = EXR_DECODE_PIPELINE_INITIALIZER;
  int started = 0, *perm = NULL;
  for (int64_t y = dw.min.y; y <= dw.max.y; y += spc) {
    exr_chunk_info_t ci;
    rv = exr_read_scanline_chunk_info(f->ctx, part, (int)y, &ci);
    if (!rv) rv = started ? exr_decoding_update(f->ctx, part, &ci, &dec)
                          : exr_decoding_initialize(f->ctx, part, &ci, &dec);
    if (rv) {
      char what[64];
      snprintf(what, sizeof what, "reading chunk at y=%lld", (long long)y);
      rc = exr_fail(err, rv, 1, f->path, what);
      break;
    }
    if (!perm) {
      perm = match_channels(dec.channels, dec.channel_count, chan, n_chan);
      if (!perm) {
        rc = btf_error_set(err, BTF_ENOMEM, "%s: out of memory", f->path);
        break;
      }
    }
    int64_t row = (int64_t)ci.start_y - dw.min.y;
    if (row < 0 || row + ci.height > h) {
      rc = btf_error_set(err, BTF_EFORMAT, "%s: chunk at y=%lld outside the image", f->path,
                         (long long)y);
      break;
    }
    for (int i = 0; i < dec.channel_count; i++) {
      exr_coding_channel_info_t *d = &dec.channels[i];
      if (perm[i] < 0) {
        d->decode_to_ptr = NULL;
        continue;
      }
      const btf__exr_chan_t *c = &chan[perm[i]];
      d->user_data_type = EXR_PIXEL_FLOAT;
      d->user_bytes_per_element = 4;
      d->user_pixel_stride = (int32_t)c->pixel_stride;
      d->user_line_stride = (int32_t)c->line_stride;
      d->decode_to_ptr = (uint8_t *)c->base + row * c->line_stride;
    }
    if (!started) {
      rv = exr_decoding_choose_default_routines(f->ctx, part, &dec);
      if (rv) {
        rc = exr_fail(err, rv, 1, f->path, "choosing decoder");
        break;
      }
      started = 1;
    }
    rv = exr_decoding_run(f->ctx, part, &dec);
    if (rv) {
      char what[64];
      snprintf(what, sizeof what, "decoding chunk at y=%lld", (long long)y);
      rc = exr_fail(err, rv, 1, f->path, what);
      break;
    }
  }
  if (started || dec.channels) exr_decoding_destroy(f->ctx, &dec);
  free(perm);
  return rc;
}
