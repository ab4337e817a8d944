/* factor.c — the factorised BTF file (DESIGN §3): one multi-part OpenEXR.
 *
 * Model: B^ = U V, U (n_lv x d), V (d x n_tx), Sigma (d).
 *   part "basis"        width d, height n_lv, one FLOAT channel "U":
 *                       pixel (k, lv) = U[lv][k]. Attributes:
 *                         sigma        float vector, length d
 *                         geometry     string, btf_rig_to_json of the rig
 *                         meta         string, JSON object (if set)
 *                         btfd_format  string "btfd-factorised-btf"
 *                         btfd_version int 1
 *   part "coefficients" (only when V != NULL) width x height texels, FLOAT
 *                       channels c{kkkk}.R/G/B: pixel (x, y) of c{k}.{ch}
 *                       = V[k][(y * width + x) * 3 + ch].
 * Everything is stored as float32, uncompressed (see exrio.c), so a round
 * trip is bit-exact. The file is written to PATH.tmp, fsynced and renamed,
 * so PATH is never a half-written file.
 *
 * The reader trusts nothing: part names, sizes, channel set, sigma length,
 * geometry (must parse, and its n_lv must equal the basis height) and the
 * format version are checked before any pixel is read. HALF channels are
 * accepted on read (widened exactly) though we never write them.
 * U is n_lv x d floats: 26136 x 1024 x 4 B = 107 MB at the paper preset.
 */
#include "exrio-private.h"

#include <jansson.h>
#include <stdlib.h>
#include <string.h>

#define BTF_FACTOR_FORMAT "btfd-factorised-btf"
#define BTF_FACTOR_VERSION 1

int btf_factor_alloc(btf_factor_t *f, const btf_rig_t *rig, int d, int with_coef)
{
  memset(f, 0, sizeof *f);
  if (d < 1 || !rig) return BTF_EINVAL;
  if (btf_rig_copy(&f->rig, rig)) return BTF_ENOMEM;
  f->n_lv = btf_rig_n_lv(rig);
  f->n_tx = btf_rig_n_tx(rig);
  f->d = d;
  f->U = btf_calloc((size_t)f->n_lv * d, sizeof(float));
  f->sigma = btf_calloc((size_t)d, sizeof(float));
  if (with_coef) f->V = btf_calloc((size_t)d * f->n_tx, sizeof(float));
  if (!f->U || !f->sigma || (with_coef && !f->V)) {
    btf_factor_free(f);
    return BTF_ENOMEM;
  }
  return 0;
}

void btf_factor_free(btf_factor_t *f)
{
  if (!f) return;
  btf_rig_free(&f->rig);
  btf_free(f->U);
  btf_free(f->sigma);
  btf_free(f->V);
  free(f->meta_json);
  memset(f, 0, sizeof *f);
}

static void coef_chans(btf__exr_chan_t *ch, float *V, int d, int n_tx, int width)
{
  for (int k = 0; k < d; k++)
    for (int c = 0; c < 3; c++) {
      btf__exr_chan_t *e = &ch[3 * k + c];
      snprintf(e->name, sizeof e->name, "c%04d.%c", k, "RGB"[c]);
      e->type = BTF__EXR_FLOAT;
      e->base = V + (size_t)k * n_tx + c;
      e->pixel_stride = 3 * sizeof(float);
      e->line_stride = (int64_t)width * 3 * sizeof(float);
    }
}

int btf_factor_write(const char *path, const btf_factor_t *f, btf_error_t *err)
{
  if (!path || !f || !f->U || !f->sigma)
    return btf_error_set(err, BTF_EINVAL, "factorised BTF: nothing to write");
  if (f->d < 1 || f->n_lv != btf_rig_n_lv(&f->rig) || (f->V && f->n_tx != btf_rig_n_tx(&f->rig)))
    return btf_error_set(err, BTF_EMISMATCH,
                         "factorised BTF %s: sizes (n_lv %d, n_tx %d, d %d) disagree with the rig",
                         path, f->n_lv, f->n_tx, f->d);
  if (f->V && f->d > INT16_MAX / 3)
    return btf_error_set(err, BTF_EUNSUPPORTED,
                         "factorised BTF %s: d = %d needs %d coefficient channels; OpenEXR allows %d",
                         path, f->d, 3 * f->d, INT16_MAX);
  if (f->meta_json) {
    json_error_t je;
    json_t *m = json_loads(f->meta_json, 0, &je);
    int ok = json_is_object(m);
    json_decref(m);
    if (!ok)
      return btf_error_set(err, BTF_EINVAL, "factorised BTF %s: meta is not a JSON object", path);
  }
  char *geom = btf_rig_to_json(&f->rig);
  if (!geom) return btf_error_set(err, BTF_ENOMEM, "factorised BTF %s: cannot encode rig", path);

  btf__exr_chan_t u = {"U", BTF__EXR_FLOAT, f->U, sizeof(float), (int64_t)f->d * sizeof(float)};
  btf__exr_attr_t at[5] = {
    {.name = "btfd_format", .kind = BTF__EXR_ATTR_STRING, .s = BTF_FACTOR_FORMAT},
    {.name = "btfd_version", .kind = BTF__EXR_ATTR_INT, .i = BTF_FACTOR_VERSION},
    {.name = "sigma", .kind = BTF__EXR_ATTR_FLOATV, .fv = f->sigma, .n = f->d},
    {.name = "geometry", .kind = BTF__EXR_ATTR_STRING, .s = geom},
    {.name = "meta", .kind = BTF__EXR_ATTR_STRING, .s = f->meta_json},
  };
  btf__exr_chan_t *cc = NULL;
  btf__exr_part_desc_t parts[2] = {
    {.name = "basis", .width = f->d, .height = f->n_lv, .compression = 0, .n_chan = 1,
     .chan = &u, .n_attr = f->meta_json ? 5 : 4, .attr = at},
  };
  if (f->V) {
    cc = calloc((size_t)3 * f->d, sizeof *cc);
    if (!cc) {
      free(geom);
      return btf_error_set(err, BTF_ENOMEM, "out of memory");
    }
    coef_chans(cc, f->V, f->d, f->n_tx, f->rig.width);
    parts[1] = (btf__exr_part_desc_t){.name = "coefficients", .width = f->rig.width,
                                      .height = f->rig.height, .compression = 0,
                                      .n_chan = 3 * f->d, .chan = cc};
  }
  int rc = btf__exr_write_atomic(path, parts, f->V ? 2 : 1, err);
  free(cc);
  free(geom);
  return rc;
}

static int read_basis_header(btf__exr_in_t *in, int bp, btf_factor_t *f, const char *path,
                             btf_error_t *err)
{
  const char *fmt = NULL, *geom = NULL, *meta = NULL;
  int32_t ver = 0;
  int rc = btf__exr_attr_string(in, bp, "btfd_format", &fmt);
  if (rc || strcmp(fmt, BTF_FACTOR_FORMAT))
    return btf_error_set(err, BTF_EFORMAT,
                         "factorised BTF %s: part 'basis' lacks btfd_format \"%s\" (not a btfd file?)",
                         path, BTF_FACTOR_FORMAT);
  if (btf__exr_attr_int(in, bp, "btfd_version", &ver))
    return btf_error_set(err, BTF_EFORMAT, "factorised BTF %s: btfd_version attribute missing", path);
  if (ver != BTF_FACTOR_VERSION)
    return btf_error_set(err, BTF_EUNSUPPORTED,
                         "factorised BTF %s: version %d, this build reads version %d", path, ver,
                         BTF_FACTOR_VERSION);
  if (btf__exr_attr_string(in, bp, "geometry", &geom))
    return btf_error_set(err, BTF_EFORMAT, "factorised BTF %s: string attribute 'geometry' missing",
                         path);
  btf_error_t rerr = {0};
  if ((rc = btf_rig_from_json(&f->rig, geom, &rerr)))
    return btf_error_set(err, BTF_EFORMAT, "factorised BTF %s: geometry: %s", path, rerr.msg);
  rc = btf__exr_attr_string(in, bp, "meta", &meta);
  if (rc == BTF_EFORMAT)
    return btf_error_set(err, BTF_EFORMAT, "factorised BTF %s: 'meta' is not a string", path);
  if (!rc) {
    json_t *m = json_loads(meta, 0, NULL);
    int ok = json_is_object(m);
    json_decref(m);
    if (!ok)
      return btf_error_set(err, BTF_EFORMAT, "factorised BTF %s: 'meta' is not a JSON object", path);
    if (!(f->meta_json = strdup(meta))) return btf_error_set(err, BTF_ENOMEM, "out of memory");
  }
  return 0;
}

int btf_factor_read(const char *path, btf_factor_t *f, btf_error_t *err)
{
  memset(f, 0, sizeof *f);
  if (!path) return btf_error_set(err, BTF_EINVAL, "factorised BTF: no path");
  btf__exr_in_t *in;
  int rc = btf__exr_open(path, &in, err);
  if (rc) return rc;
  btf__exr_chan_t *cc = NULL;
  int np = btf__exr_n_parts(in), bp = -1, cp = -1;
  for (int i = 0; i < np; i++) {
    const char *n = btf__exr_part_name(in, i);
    int *slot = n && !strcmp(n, "basis") ? &bp : n && !strcmp(n, "coefficients") ? &cp : NULL;
    if (!slot || *slot >= 0) {
      rc = btf_error_set(err, BTF_EFORMAT,
                         "factorised BTF %s: unexpected part '%s' (expected 'basis' and "
                         "optionally 'coefficients', once each)", path, n ? n : "(unnamed)");
      goto fail;
    }
    *slot = i;
  }
  if (bp < 0) {
    rc = btf_error_set(err, BTF_EFORMAT, "factorised BTF %s: no part 'basis'", path);
    goto fail;
  }
  if ((rc = read_basis_header(in, bp, f, path, err))) goto fail;
  int w, h;
  if ((rc = btf__exr_part_info(in, bp, &w, &h, err))) goto fail;
  f->n_lv = btf_rig_n_lv(&f->rig);
  f->n_tx = btf_rig_n_tx(&f->rig);
  f->d = w;
  if (h != f->n_lv) {
    rc = btf_error_set(err, BTF_EMISMATCH,
                       "factorised BTF %s: basis has %d rows, its geometry has n_lv = %d", path, h,
                       f->n_lv);
    goto fail;
  }
  int type = -1;
  const char *cn = btf__exr_chan_name(in, bp, 0, &type);
  if (btf__exr_n_chan(in, bp) != 1 || !cn || strcmp(cn, "U") ||
      (type != BTF__EXR_FLOAT && type != BTF__EXR_HALF)) {
    rc = btf_error_set(err, BTF_EFORMAT,
                       "factorised BTF %s: part 'basis' must hold exactly one FLOAT channel 'U'",
                       path);
    goto fail;
  }
  const float *sig;
  int32_t ns;
  rc = btf__exr_attr_floatv(in, bp, "sigma", &sig, &ns);
  if (rc) {
    rc = btf_error_set(err, BTF_EFORMAT, "factorised BTF %s: float-vector attribute 'sigma' missing",
                       path);
    goto fail;
  }
  if (ns != f->d) {
    rc = btf_error_set(err, BTF_EFORMAT,
                       "factorised BTF %s: sigma has %d values, the basis has d = %d columns", path,
                       ns, f->d);
    goto fail;
  }
  if (cp >= 0) {
    int cw, ch;
    if ((rc = btf__exr_part_info(in, cp, &cw, &ch, err))) goto fail;
    if (cw != f->rig.width || ch != f->rig.height) {
      rc = btf_error_set(err, BTF_EMISMATCH,
                         "factorised BTF %s: coefficients are %dx%d, the geometry says %dx%d", path,
                         cw, ch, f->rig.width, f->rig.height);
      goto fail;
    }
    int nc = btf__exr_n_chan(in, cp);
    if ((long)nc != 3L * f->d) {
      rc = btf_error_set(err, BTF_EMISMATCH,
                         "factorised BTF %s: coefficients have %d channels, expected 3 x d = %d",
                         path, nc, 3 * f->d);
      goto fail;
    }
  }
  /* Header checked: now allocate, sized by validated numbers only. */
  f->U = btf_alloc((size_t)f->n_lv * f->d * sizeof(float));
  f->sigma = btf_alloc((size_t)f->d * sizeof(float));
  if (cp >= 0) {
    f->V = btf_alloc((size_t)f->d * f->n_tx * sizeof(float));
    cc = calloc((size_t)3 * f->d, sizeof *cc);
  }
  if (!f->U || !f->sigma || (cp >= 0 && (!f->V || !cc))) {
    rc = btf_error_set(err, BTF_ENOMEM, "factorised BTF %s: out of memory (d = %d)", path, f->d);
    goto fail;
  }
  memcpy(f->sigma, sig, (size_t)f->d * sizeof(float));
  btf__exr_chan_t u = {"U", BTF__EXR_FLOAT, f->U, sizeof(float), (int64_t)f->d * sizeof(float)};
  if ((rc = btf__exr_read_part(in, bp, &u, 1, err))) goto fail;
  if (cp >= 0) {
    coef_chans(cc, f->V, f->d, f->n_tx, f->rig.width);
    /* every expected name must exist; with the count equal, the set is exact */
    if ((rc = btf__exr_read_part(in, cp, cc, 3 * f->d, err))) goto fail;
  }
  free(cc);
  btf__exr_close(in);
  return 0;
fail:
  free(cc);
  btf__exr_close(in);
  btf_factor_free(f);
  return rc;
}
