/* preview.c — preview.png as a labelled grid (preview.h).
 *
 * Layout: a 44 px band for the title and subtitle, then the cells side by
 * side, each under an 18 px label band, GAP px apart and around. The image
 * pixels are copied into cairo's surface (nearest neighbour), the text is
 * cairo's, and the result goes back to RGB8 for core's PNG writer.
 */
#include "daemon/preview.h"

#include <cairo.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define GAP 8
#define HEAD 44
#define LABEL 18
#define RING_TOL (BTF_RIG_RING_TOL_DEG * M_PI / 180)

int btfd_preview_leds(const btf_rig_t *g, int *leds, int max)
{
  if (max > BTFD_PREVIEW_MAX) max = BTFD_PREVIEW_MAX;
  if (!g || g->n_led < 1 || max < 1) return 0;
  double lo = INFINITY, hi = -INFINITY;
  for (int l = 0; l < g->n_led; l++) {
    double z = btf_rig_led_incl(g, l);
    lo = fmin(lo, z), hi = fmax(hi, z);
  }
  int n = 0;
  for (int q = 0; q < max; q++) {
    double want = max > 1 ? lo + (hi - lo) * q / (max - 1) : lo;
    int best = -1;
    double bd = INFINITY;
    for (int l = 0; l < g->n_led; l++) {
      const double z = btf_rig_led_incl(g, l);
      int used = 0;
      for (int k = 0; k < n; k++) used |= fabs(btf_rig_led_incl(g, leds[k]) - z) <= RING_TOL;
      double dz = fabs(z - want);
      if (!used && dz < bd) bd = dz, best = l;
    }
    if (best >= 0) leds[n++] = best;
  }
  /* top to grazing, left to right */
  for (int a = 1; a < n; a++)
    for (int b = a; b > 0 && btf_rig_led_incl(g, leds[b]) < btf_rig_led_incl(g, leds[b - 1]); b--) {
      int t = leds[b];
      leds[b] = leds[b - 1], leds[b - 1] = t;
    }
  return n;
}

void btfd_preview_size(int w, int h, int n, int *scale, int *width, int *height)
{
  int f = 1;
  while (f * (w > h ? w : h) < BTFD_PREVIEW_CELL_PX) f++;
  *scale = f;
  *width = n * w * f + (n + 1) * GAP;
  *height = HEAD + LABEL + h * f + GAP;
}

static void text_at(cairo_t *cr, double x, double y, const char *s, double ax)
{
  cairo_text_extents_t e;
  cairo_text_extents(cr, s, &e);
  cairo_move_to(cr, x - ax * e.width - e.x_bearing, y);
  cairo_show_text(cr, s);
}

/* The width the title and subtitle need, if wider than the cells: a long
 * line is not cut off at a narrow grid's edge. */
static int text_room(int W, const char *title, const char *subtitle)
{
  cairo_surface_t *sf = cairo_image_surface_create(CAIRO_FORMAT_RGB24, 1, 1);
  cairo_t *cr = cairo_create(sf);
  cairo_select_font_face(cr, "sans-serif", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
  const char *s[2] = {title, subtitle};
  const double size[2] = {13, 12};
  for (int k = 0; k < 2; k++) {
    if (!s[k]) continue;
    cairo_text_extents_t e;
    cairo_set_font_size(cr, size[k]);
    cairo_text_extents(cr, s[k], &e);
    int need = (int)ceil(e.x_advance) + 2 * GAP;
    if (need > W && need < 4096) W = need;
  }
  cairo_destroy(cr);
  cairo_surface_destroy(sf);
  return W;
}

int btfd_preview_write(const char *path, int w, int h, int n, const float *const *img,
                       const char *const *label, const char *title, const char *subtitle,
                       btf_error_t *err)
{
  if (w < 1 || h < 1 || n < 1 || n > BTFD_PREVIEW_MAX)
    return btf_error_set(err, BTF_EINVAL, "preview: %d cells of %d x %d", n, w, h);
  int f, W, H;
  btfd_preview_size(w, h, n, &f, &W, &H);
  W = text_room(W, title, subtitle);
  const size_t n_px = (size_t)w * h;
  uint8_t *px8 = malloc(n_px * 3), *out = malloc((size_t)W * H * 3);
  cairo_surface_t *sf = cairo_image_surface_create(CAIRO_FORMAT_RGB24, W, H);
  int rc = 0;
  if (!px8 || !out || cairo_surface_status(sf) != CAIRO_STATUS_SUCCESS) {
    rc = btf_error_set(err, BTF_ENOMEM, "preview: out of memory");
    goto done;
  }
  cairo_t *cr = cairo_create(sf);
  cairo_set_source_rgb(cr, 1, 1, 1);
  cairo_paint(cr);
  cairo_surface_flush(sf);
  unsigned char *data = cairo_image_surface_get_data(sf);
  const int stride = cairo_image_surface_get_stride(sf);
  for (int k = 0; k < n; k++) {
    /* btf_median_f works on its own copy */
    double med = btf_median_f(img[k], n_px * 3);
    btf_tonemap_srgb8(img[k], n_px, med > 0 && isfinite(med) ? 1.0 / (4 * med) : 1.0, px8);
    const int ox = GAP + k * (w * f + GAP), oy = HEAD + LABEL;
    for (int y = 0; y < h * f; y++) {
      uint32_t *row = (uint32_t *)(data + (size_t)(oy + y) * stride) + ox;
      for (int x = 0; x < w * f; x++) {
        const uint8_t *p = px8 + ((size_t)(y / f) * w + x / f) * 3;
        row[x] = (uint32_t)p[0] << 16 | (uint32_t)p[1] << 8 | p[2];
      }
    }
  }
  cairo_surface_mark_dirty(sf);
  cairo_select_font_face(cr, "sans-serif", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
  cairo_set_source_rgb(cr, 0, 0, 0);
  cairo_set_font_size(cr, 13);
  if (title) text_at(cr, GAP, 17, title, 0);
  cairo_set_font_size(cr, 12);
  cairo_set_source_rgb(cr, 0.2, 0.2, 0.2);
  if (subtitle) text_at(cr, GAP, 36, subtitle, 0);
  cairo_set_font_size(cr, 11);
  for (int k = 0; k < n; k++)
    if (label && label[k])
      text_at(cr, GAP + k * (w * f + GAP) + w * f / 2.0, HEAD + LABEL - 5, label[k], 0.5);
  cairo_destroy(cr);
  cairo_surface_flush(sf);
  for (int y = 0; y < H; y++) {
    const uint32_t *row = (const uint32_t *)(data + (size_t)y * stride);
    for (int x = 0; x < W; x++) {
      uint8_t *o = out + ((size_t)y * W + x) * 3;
      o[0] = row[x] >> 16 & 0xff, o[1] = row[x] >> 8 & 0xff, o[2] = row[x] & 0xff;
    }
  }
  rc = btf_png_write_rgb8(path, out, W, H, err);
done:
  cairo_surface_destroy(sf);
  free(px8), free(out);
  return rc;
}
