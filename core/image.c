/* image.c — pictures for people: tone mapping and 8-bit PNG files.
 *
 * Model (core.h "pictures"): one curve for every picture, the one the PSNR
 * metric uses (solver/metrics.c), so a picture and a PSNR figure describe
 * the same thing: y = max(v, 0) * exposure, t = (y / (1 + y))^(1/2.2),
 * byte = floor(255 t + 0.5). t < 1 for every finite y, so 255 is reached
 * only where 255 t rounds up (y > ~1.4e2 at exposure 1). Non-finite samples
 * (NaN, +-Inf) are drawn as 0: a picture must not hide a NaN as white. An
 * exposure that is not finite and > 0 draws everything black.
 *
 * PNG: 8-bit RGB, no interlace, rows top first, written with libpng to
 * PATH.tmp, fsynced, renamed onto PATH and the directory fsynced, so PATH is
 * either absent, the old picture or the whole new one.
 */
#include "core.h"

#include <errno.h>
#include <math.h>
#include <png.h>
#include <setjmp.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

void btf_heat_rgb8(double rel, uint8_t px[3])
{
  static const double stops[5][3] = {
      {0, 0, 0}, {40, 60, 200}, {210, 40, 40}, {250, 210, 40}, {255, 255, 255}};
  double t = !isfinite(rel) ? 1 : rel <= 1e-3 ? 0 : rel >= 1 ? 1 : (log10(rel) + 3) / 3;
  double p = t * 4;
  int i = p >= 4 ? 3 : (int)p;
  double f = p - i;
  for (int k = 0; k < 3; k++)
    px[k] = (uint8_t)lround(stops[i][k] + f * (stops[i + 1][k] - stops[i][k]));
}

void btf_relerr_heat_rgb8(const float *truth, const float *est, size_t n_px, uint8_t *out)
{
  double med = btf_median_f(truth, 3 * n_px), eps = 1e-3 * (med > 0 && isfinite(med) ? med : 1);
  for (size_t p = 0; p < n_px; p++) {
    double s = 0;
    for (int k = 0; k < 3; k++) {
      double x = truth[3 * p + k], xh = est[3 * p + k];
      s += fabs(xh - x) / fmax(x, eps);
    }
    btf_heat_rgb8(s / 3, out + 3 * p);
  }
}

void btf_tonemap_srgb8(const float *rgb, size_t n_px, double exposure, uint8_t *out)
{
  int ok = isfinite(exposure) && exposure > 0;
  for (size_t i = 0; i < 3 * n_px; i++) {
    double v = rgb[i];
    if (!ok || !isfinite(v) || v <= 0) {
      out[i] = 0;
      continue;
    }
    double y = v * exposure;
    /* y/(1+y) loses nothing at large y: it rounds to 1, byte 255 */
    double t = isfinite(y) ? pow(y / (1 + y), 1 / 2.2) : 1;
    double b = floor(255 * t + 0.5);
    out[i] = (uint8_t)(b > 255 ? 255 : b);
  }
}

typedef struct png_ctx {
  jmp_buf jb;
  char msg[256];
} png_ctx_t;

static void png_err(png_structp p, png_const_charp m)
{
  png_ctx_t *c = png_get_error_ptr(p);
  snprintf(c->msg, sizeof c->msg, "%s", m);
  longjmp(c->jb, 1);
}
static void png_warn(png_structp p, png_const_charp m) { (void)p, (void)m; }

/* Separate function so no local of the caller is live across setjmp. */
static int png_encode(FILE *fp, const uint8_t *rgb, int width, int height, png_ctx_t *ctx)
{
  png_structp p = png_create_write_struct(PNG_LIBPNG_VER_STRING, ctx, png_err, png_warn);
  if (!p) {
    snprintf(ctx->msg, sizeof ctx->msg, "libpng: out of memory");
    return BTF_ENOMEM;
  }
  png_infop info = png_create_info_struct(p);
  if (!info || setjmp(ctx->jb)) {
    png_destroy_write_struct(&p, info ? &info : NULL);
    if (!ctx->msg[0]) snprintf(ctx->msg, sizeof ctx->msg, "libpng: out of memory");
    return BTF_EIO;
  }
  png_init_io(p, fp);
  png_set_IHDR(p, info, (png_uint_32)width, (png_uint_32)height, 8, PNG_COLOR_TYPE_RGB,
               PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_write_info(p, info);
  for (int y = 0; y < height; y++) png_write_row(p, rgb + (size_t)y * width * 3);
  png_write_end(p, NULL);
  png_destroy_write_struct(&p, &info);
  return 0;
}

int btf_png_write_rgb8(const char *path, const uint8_t *rgb, int width, int height,
                       btf_error_t *err)
{
  if (!path || !rgb || width < 1 || height < 1 || width > (1 << 20) || height > (1 << 20))
    return btf_error_set(err, BTF_EINVAL, "png %s: bad arguments (%dx%d)", path ? path : "(null)",
                         width, height);
  size_t n = strlen(path);
  char *tmp = malloc(n + 5);
  if (!tmp) return btf_error_set(err, BTF_ENOMEM, "out of memory");
  memcpy(tmp, path, n);
  memcpy(tmp + n, ".tmp", 5);
  FILE *fp = fopen(tmp, "wb");
  if (!fp) {
    int e = -errno;
    btf_error_set(err, e, "png %s: cannot create: %s", tmp, btf_strerror(e));
    free(tmp);
    return e;
  }
  png_ctx_t ctx = {.msg = ""};
  int rc = png_encode(fp, rgb, width, height, &ctx);
  if (!rc && (fflush(fp) || fsync(fileno(fp)))) {
    rc = -errno;
    snprintf(ctx.msg, sizeof ctx.msg, "%s", btf_strerror(rc));
  }
  if (fclose(fp) && !rc) {
    rc = BTF_EIO;
    snprintf(ctx.msg, sizeof ctx.msg, "close failed");
  }
  if (!rc && rename(tmp, path)) {
    rc = -errno;
    snprintf(ctx.msg, sizeof ctx.msg, "rename: %s", btf_strerror(rc));
  }
  if (rc) {
    unlink(tmp);
    btf_error_set(err, rc, "png %s: %s", path, ctx.msg);
    free(tmp);
    return rc;
  }
  /* the rename is durable only once the directory is */
  char *slash = strrchr(tmp, '/');
  if (slash) {
    *slash = 0;
    btf_fsync_path(slash == tmp ? "/" : tmp);
  } else {
    btf_fsync_path(".");
  }
  free(tmp);
  return 0;
}

int btf_png_encode_rgb8(const uint8_t *rgb, int width, int height, uint8_t **out, size_t *len,
                        btf_error_t *err)
{
  *out = NULL;
  *len = 0;
  if (!rgb || width < 1 || height < 1 || width > (1 << 20) || height > (1 << 20))
    return btf_error_set(err, BTF_EINVAL, "png: bad arguments (%dx%d)", width, height);
  char *buf = NULL;
  size_t n = 0;
  FILE *fp = open_memstream(&buf, &n);
  if (!fp) return btf_error_set(err, BTF_ENOMEM, "png: out of memory");
  png_ctx_t ctx = {.msg = ""};
  int rc = png_encode(fp, rgb, width, height, &ctx);
  if (fclose(fp) && !rc) {
    rc = BTF_ENOMEM;
    snprintf(ctx.msg, sizeof ctx.msg, "out of memory");
  }
  if (rc) {
    free(buf);
    return btf_error_set(err, rc, "png: %s", ctx.msg);
  }
  *out = (uint8_t *)buf;
  *len = n;
  return 0;
}
