/* plot.c — plots and image strips with cairo (plot.h has the model).
 *
 * Layout: panels side by side, each W x H points; axis ranges are the data's
 * (over every series) padded by 5% (log axes: in log10 units, widened to a
 * whole decade at least). Ticks: every decade on a log axis (with 2 and 5
 * between when the axis spans fewer than 3 decades), "nice" 1/2/5 steps on a
 * linear one. The legend sits under the panels, one entry per series.
 * Non-finite values, and values <= 0 on a log axis, are not drawn.
 */
#include "tools/plot.h"

#include <cairo-svg.h>
#include <cairo.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define PANEL_W 460.0
#define PANEL_H 340.0
#define MARGIN_L 70.0
#define MARGIN_R 20.0
#define MARGIN_T 40.0
#define MARGIN_B 50.0
#define LEGEND_ROW 18.0
#define MARK_RING 9.0   /* radius of a highlighted point's ring */
#define MAX_MARKS 32     /* highlighted points per panel (more are not drawn) */

void btf_plot_color(int i, double rgb[3])
{
  /* Okabe-Ito plus a few: distinguishable, colour-blind safe first. */
  static const double pal[][3] = {
    {0.000, 0.447, 0.698}, {0.835, 0.369, 0.000}, {0.000, 0.620, 0.451},
    {0.800, 0.475, 0.655}, {0.902, 0.624, 0.000}, {0.337, 0.706, 0.914},
    {0.941, 0.894, 0.259}, {0.000, 0.000, 0.000}, {0.600, 0.600, 0.600},
    {0.550, 0.340, 0.160}, {0.500, 0.000, 0.500}, {0.200, 0.400, 0.200}};
  int n = sizeof pal / sizeof pal[0];
  memcpy(rgb, pal[((i % n) + n) % n], sizeof(double) * 3);
}

static int same_look(const btf_plot_series_t *a, const btf_plot_series_t *b)
{
  return a->marker == b->marker && !memcmp(a->rgb, b->rgb, sizeof a->rgb);
}

int btf_plot_distinct(btf_plot_series_t *se, int n)
{
  int changed = 0;
  for (int j = 1; j < n; j++) {
    int clash = 0;
    for (int i = 0; i < j && !clash; i++) clash = same_look(&se[i], &se[j]);
    for (int step = 1; clash && step < BTF_MARK_COUNT; step++) {
      btf_plot_series_t t = se[j];
      t.marker = (se[j].marker + step) % BTF_MARK_COUNT;
      int c2 = 0;
      for (int i = 0; i < j && !c2; i++) c2 = same_look(&se[i], &t);
      if (!c2) se[j].marker = t.marker, clash = 0, changed++;
    }
  }
  return changed;
}

typedef struct axis {
  double lo, hi;  /* in plotted units (log10 when log) */
  int log;
} axis_t;

static int usable(double v, int log) { return isfinite(v) && (!log || v > 0); }
static double tr(double v, int log) { return log ? log10(v) : v; }

static void axis_fit(axis_t *a, double lo, double hi, int log)
{
  a->log = log;
  if (!(hi >= lo)) lo = hi = log ? 0 : 0;
  double span = hi - lo;
  if (log && span < 1) {
    double c = 0.5 * (lo + hi);
    lo = c - 0.5;
    hi = c + 0.5;
    span = 1;
  }
  if (span <= 0) span = fabs(lo) > 0 ? fabs(lo) : 1;
  a->lo = lo - 0.05 * span;
  a->hi = hi + 0.05 * span;
}

static double nice_step(double span)
{
  double raw = span / 6, p = pow(10, floor(log10(raw))), f = raw / p;
  return (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * p;
}

int btf_plot_ticks(double lo, double hi, int log, double *v, int *major, int max)
{
  int n = 0;
  if (!(hi > lo) || !isfinite(lo) || !isfinite(hi)) return 0;
  double step = log ? 1 : nice_step(hi - lo);
  /* log: start at the decade below lo, so that its 2 and 5 sub-ticks above
   * lo are drawn too (a range from 0.15 to 50 must show 0.2 and 0.5) */
  double t = log ? floor(lo) : ceil(lo / step - 1e-9) * step;
  const double subs[3] = {0, log10(2), log10(5)};
  int nsub = (log && hi - lo < 3) ? 3 : 1;
  for (; t <= hi + 1e-9 && n < max; t += step)
    for (int q = 0; q < nsub && n < max; q++) {
      double x = t + subs[q];
      if (x < lo - 1e-9 || x > hi + 1e-9) continue;
      v[n] = x;
      major[n] = q == 0;
      n++;
    }
  return n;
}

static void fmt_tick(char *buf, size_t n, double v, int log)
{
  if (log) {
    double x = pow(10, v);
    if (x >= 1e-3 && x < 1e5)
      snprintf(buf, n, "%g", x);
    else
      snprintf(buf, n, "%.0e", x);
  } else {
    snprintf(buf, n, "%g", fabs(v) < 1e-12 ? 0 : v);
  }
}

static void draw_marker(cairo_t *cr, int m, double x, double y, double r)
{
  switch (m) {
  case BTF_MARK_SQUARE: cairo_rectangle(cr, x - r, y - r, 2 * r, 2 * r); break;
  case BTF_MARK_TRIANGLE:
    cairo_move_to(cr, x, y - 1.2 * r);
    cairo_line_to(cr, x + 1.1 * r, y + 0.8 * r);
    cairo_line_to(cr, x - 1.1 * r, y + 0.8 * r);
    cairo_close_path(cr);
    break;
  case BTF_MARK_DIAMOND:
    cairo_move_to(cr, x, y - 1.3 * r);
    cairo_line_to(cr, x + 1.3 * r, y);
    cairo_line_to(cr, x, y + 1.3 * r);
    cairo_line_to(cr, x - 1.3 * r, y);
    cairo_close_path(cr);
    break;
  case BTF_MARK_CROSS:
    cairo_move_to(cr, x - r, y - r);
    cairo_line_to(cr, x + r, y + r);
    cairo_move_to(cr, x + r, y - r);
    cairo_line_to(cr, x - r, y + r);
    cairo_set_line_width(cr, 2);
    cairo_stroke(cr);
    return;
  default: cairo_arc(cr, x, y, r, 0, 2 * M_PI); break;
  }
  cairo_fill(cr);
}

static void text_at(cairo_t *cr, double x, double y, const char *s, double ax, double ay)
{
  cairo_text_extents_t e;
  cairo_text_extents(cr, s, &e);
  cairo_move_to(cr, x - ax * e.width - e.x_bearing, y - ay * e.height - e.y_bearing);
  cairo_show_text(cr, s);
}

/* Area of the intersection of boxes [a0, a1] x [b0, b1] and [c0, c1] x [d0, d1]. */
static double box_overlap(double a0, double b0, double a1, double b1, double c0, double d0,
                          double c1, double d1)
{
  double dx = fmin(a1, c1) - fmax(a0, c0), dy = fmin(b1, d1) - fmax(b0, d0);
  return dx > 0 && dy > 0 ? dx * dy : 0;
}

void btf_plot_place_labels(int n, const double *ax, const double *ay, const double *w,
                           const double *h, double ring, double x0, double y0, double x1,
                           double y1, double *lx, double *ly)
{
  const double gap = 2;
  for (int i = 0; i < n; i++) {
    double best = INFINITY, bx = ax[i] + ring, by = ay[i] - ring - h[i];
    for (int c = 0; c < 8 && best > 0; c++) {
      int left = c & 2, below = c & 1, far = c >= 4;
      double x = left ? ax[i] - ring - w[i] : ax[i] + ring;
      double y = below ? ay[i] + ring : ay[i] - ring - h[i];
      if (far) y += below ? h[i] + gap : -(h[i] + gap);
      double xe = x + w[i], ye = y + h[i];
      /* what the box leaves of the panel, and what it covers of others */
      double bad = w[i] * h[i] - box_overlap(x, y, xe, ye, x0, y0, x1, y1);
      for (int j = 0; j < n; j++) {
        bad += box_overlap(x, y, xe, ye, ax[j] - ring, ay[j] - ring, ax[j] + ring, ay[j] + ring);
        if (j < i) bad += box_overlap(x, y, xe, ye, lx[j], ly[j], lx[j] + w[j], ly[j] + h[j]);
      }
      if (bad < best) {
        best = bad;
        bx = x;
        by = y;
      }
    }
    lx[i] = bx;
    ly[i] = by;
  }
}

static int legend_rows(const btf_plot_t *p, double width)
{
  int per_row = (int)(width / 210.0);
  if (per_row < 1) per_row = 1;
  return (p->n_series + per_row - 1) / per_row;
}

static void draw(cairo_t *cr, const btf_plot_t *p, double W, double Hp)
{
  cairo_set_source_rgb(cr, 1, 1, 1);
  cairo_paint(cr);
  cairo_select_font_face(cr, "sans-serif", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
  /* x range over everything drawn */
  double xlo = INFINITY, xhi = -INFINITY;
  for (int s = 0; s < p->n_series; s++)
    for (int i = 0; i < p->series[s].n; i++) {
      double x = p->series[s].x[i];
      if (!usable(x, p->logx)) continue;
      xlo = fmin(xlo, tr(x, p->logx));
      xhi = fmax(xhi, tr(x, p->logx));
    }
  axis_t ax;
  axis_fit(&ax, xlo, xhi, p->logx);
  if (p->title) {
    cairo_set_font_size(cr, 15);
    cairo_set_source_rgb(cr, 0, 0, 0);
    text_at(cr, W / 2, 16, p->title, 0.5, 0.5);
  }
  for (int k = 0; k < p->n_panels; k++) {
    double ylo = INFINITY, yhi = -INFINITY;
    for (int s = 0; s < p->n_series; s++)
      for (int i = 0; i < p->series[s].n; i++) {
        double x = p->series[s].x[i], y = p->series[s].y[k][i];
        if (!usable(x, p->logx) || !usable(y, p->logy)) continue;
        ylo = fmin(ylo, tr(y, p->logy));
        yhi = fmax(yhi, tr(y, p->logy));
      }
    axis_t ay;
    axis_fit(&ay, ylo, yhi, p->logy);
    double x0 = k * PANEL_W + MARGIN_L, x1 = (k + 1) * PANEL_W - MARGIN_R;
    double y0 = MARGIN_T, y1 = Hp - MARGIN_B;
#define PX(v) (x0 + ((v) - ax.lo) / (ax.hi - ax.lo) * (x1 - x0))
#define PY(v) (y1 - ((v) - ay.lo) / (ay.hi - ay.lo) * (y1 - y0))
    /* grid and ticks */
    cairo_set_font_size(cr, 11);
    for (int dim = 0; dim < 2; dim++) {
      axis_t *a = dim ? &ay : &ax;
      double tv[64];
      int major[64];
      int nt = btf_plot_ticks(a->lo, a->hi, a->log, tv, major, 64);
      for (int q = 0; q < nt; q++) {
        double v = tv[q], g = major[q] ? 0.85 : 0.93;
        cairo_set_source_rgb(cr, g, g, g);
        cairo_set_line_width(cr, 1);
        if (dim) {
          cairo_move_to(cr, x0, PY(v));
          cairo_line_to(cr, x1, PY(v));
        } else {
          cairo_move_to(cr, PX(v), y0);
          cairo_line_to(cr, PX(v), y1);
        }
        cairo_stroke(cr);
        char buf[32];
        fmt_tick(buf, sizeof buf, v, a->log);
        cairo_set_source_rgb(cr, 0.2, 0.2, 0.2);
        if (dim)
          text_at(cr, x0 - 5, PY(v), buf, 1, 0.5);
        else
          text_at(cr, PX(v), y1 + 6, buf, 0.5, 0);
      }
    }
    cairo_set_source_rgb(cr, 0, 0, 0);
    cairo_set_line_width(cr, 1.2);
    cairo_rectangle(cr, x0, y0, x1 - x0, y1 - y0);
    cairo_stroke(cr);
    cairo_set_font_size(cr, 12);
    if (p->xlabel) text_at(cr, 0.5 * (x0 + x1), y1 + 24, p->xlabel, 0.5, 0);
    if (p->ylabel[k]) {
      cairo_save(cr);
      cairo_translate(cr, x0 - 52, 0.5 * (y0 + y1));
      cairo_rotate(cr, -M_PI / 2);
      text_at(cr, 0, 0, p->ylabel[k], 0.5, 0.5);
      cairo_restore(cr);
    }
    /* data */
    cairo_save(cr);
    cairo_rectangle(cr, x0, y0, x1 - x0, y1 - y0);
    cairo_clip(cr);
    for (int s = 0; s < p->n_series; s++) {
      const btf_plot_series_t *se = &p->series[s];
      cairo_set_source_rgb(cr, se->rgb[0], se->rgb[1], se->rgb[2]);
      if (se->line) {
        int started = 0;
        cairo_set_line_width(cr, 1.3);
        for (int i = 0; i < se->n; i++) {
          double x = se->x[i], y = se->y[k][i];
          if (!usable(x, p->logx) || !usable(y, p->logy)) continue;
          if (started)
            cairo_line_to(cr, PX(tr(x, p->logx)), PY(tr(y, p->logy)));
          else
            cairo_move_to(cr, PX(tr(x, p->logx)), PY(tr(y, p->logy)));
          started = 1;
        }
        cairo_stroke(cr);
      }
      for (int i = 0; i < se->n; i++) {
        double x = se->x[i], y = se->y[k][i];
        if (!usable(x, p->logx) || !usable(y, p->logy)) continue;
        draw_marker(cr, se->marker, PX(tr(x, p->logx)), PY(tr(y, p->logy)), 4);
      }
    }
    /* Rings first, then the labels placed so that none covers another
     * label or a ring (several marks often sit close together). */
    double mx[MAX_MARKS], my[MAX_MARKS], mw[MAX_MARKS], mh[MAX_MARKS], lx[MAX_MARKS],
        ly[MAX_MARKS];
    const char *mlab[MAX_MARKS];
    int nm = 0;
    cairo_set_font_size(cr, 11);
    for (int m = 0; m < p->n_marks && nm < MAX_MARKS; m++) {
      const btf_plot_mark_t *mk = &p->marks[m];
      if (mk->panel != k || !usable(mk->x, p->logx) || !usable(mk->y, p->logy)) continue;
      double px = PX(tr(mk->x, p->logx)), py = PY(tr(mk->y, p->logy));
      cairo_set_source_rgb(cr, 0.85, 0, 0);
      cairo_set_line_width(cr, 2);
      cairo_new_sub_path(cr);
      cairo_arc(cr, px, py, MARK_RING, 0, 2 * M_PI);
      cairo_stroke(cr);
      cairo_text_extents_t e;
      cairo_text_extents(cr, mk->label ? mk->label : "", &e);
      mx[nm] = px;
      my[nm] = py;
      mw[nm] = e.width;
      mh[nm] = e.height;
      mlab[nm++] = mk->label;
    }
    btf_plot_place_labels(nm, mx, my, mw, mh, MARK_RING + 2, x0, y0, x1, y1, lx, ly);
    for (int m = 0; m < nm; m++)
      if (mlab[m] && mlab[m][0]) text_at(cr, lx[m], ly[m], mlab[m], 0, 0);
    cairo_restore(cr);
#undef PX
#undef PY
  }
  /* legend */
  int per_row = (int)(W / 210.0);
  if (per_row < 1) per_row = 1;
  cairo_set_font_size(cr, 11);
  for (int s = 0; s < p->n_series; s++) {
    double lx = 20 + (s % per_row) * 210.0, ly = Hp + 10 + (s / per_row) * LEGEND_ROW;
    const btf_plot_series_t *se = &p->series[s];
    cairo_set_source_rgb(cr, se->rgb[0], se->rgb[1], se->rgb[2]);
    draw_marker(cr, se->marker, lx + 6, ly + 6, 4);
    cairo_set_source_rgb(cr, 0, 0, 0);
    text_at(cr, lx + 16, ly + 6, se->label ? se->label : "", 0, 0.5);
  }
}

static int finish_file(const char *tmp, const char *path, btf_error_t *err)
{
  if (btf_fsync_path(tmp) || rename(tmp, path)) {
    remove(tmp);
    return btf_error_set(err, BTF_EIO, "plot: cannot write %s", path);
  }
  return 0;
}

int btf_plot_write(const btf_plot_t *p, const char *svg_path, const char *png_path,
                   btf_error_t *err)
{
  if (!p || p->n_panels < 1 || p->n_panels > 4 || p->n_series < 1)
    return btf_error_set(err, BTF_EINVAL, "plot: no panels or series");
  int any = 0;
  for (int s = 0; s < p->n_series; s++)
    for (int i = 0; i < p->series[s].n; i++)
      if (usable(p->series[s].x[i], p->logx) && usable(p->series[s].y[0][i], p->logy)) any = 1;
  if (!any) return btf_error_set(err, BTF_EINVAL, "plot: no finite point to draw");
  double W = p->n_panels * PANEL_W, Hp = PANEL_H;
  double H = Hp + 20 + legend_rows(p, W) * LEGEND_ROW;
  char tmp[4200];
  if (svg_path) {
    snprintf(tmp, sizeof tmp, "%s.tmp", svg_path);
    cairo_surface_t *sf = cairo_svg_surface_create(tmp, W, H);
    cairo_t *cr = cairo_create(sf);
    draw(cr, p, W, Hp);
    cairo_destroy(cr);
    cairo_surface_finish(sf);
    int st = cairo_surface_status(sf);
    cairo_surface_destroy(sf);
    if (st != CAIRO_STATUS_SUCCESS) {
      remove(tmp);
      return btf_error_set(err, BTF_EIO, "plot: %s: %s", svg_path,
                           cairo_status_to_string(st));
    }
    int rc = finish_file(tmp, svg_path, err);
    if (rc) return rc;
  }
  if (png_path) {
    snprintf(tmp, sizeof tmp, "%s.tmp", png_path);
    cairo_surface_t *sf = cairo_image_surface_create(CAIRO_FORMAT_RGB24, (int)W, (int)H);
    cairo_t *cr = cairo_create(sf);
    draw(cr, p, W, Hp);
    cairo_destroy(cr);
    int st = cairo_surface_write_to_png(sf, tmp);
    cairo_surface_destroy(sf);
    if (st != CAIRO_STATUS_SUCCESS) {
      remove(tmp);
      return btf_error_set(err, BTF_EIO, "plot: %s: %s", png_path, cairo_status_to_string(st));
    }
    return finish_file(tmp, png_path, err);
  }
  return 0;
}

int btf_plot_image_strip(const char *png_path, int n, const uint8_t *const *rgb, int w, int h,
                         int scale, const char *const *labels, const char *caption,
                         btf_error_t *err)
{
  if (n < 1 || w < 1 || h < 1 || scale < 1)
    return btf_error_set(err, BTF_EINVAL, "image strip: %d images of %d x %d", n, w, h);
  int gap = 10, top = caption ? 40 : 22, iw = w * scale, ih = h * scale;
  int W = n * iw + (n + 1) * gap, H = ih + top + gap;
  cairo_surface_t *sf = cairo_image_surface_create(CAIRO_FORMAT_RGB24, W, H);
  cairo_t *cr = cairo_create(sf);
  cairo_set_source_rgb(cr, 1, 1, 1);
  cairo_paint(cr);
  cairo_surface_flush(sf);
  unsigned char *data = cairo_image_surface_get_data(sf);
  int stride = cairo_image_surface_get_stride(sf);
  for (int k = 0; k < n; k++) {
    int ox = gap + k * (iw + gap);
    for (int y = 0; y < ih; y++) {
      uint32_t *row = (uint32_t *)(data + (size_t)(top + y) * stride) + ox;
      const uint8_t *src = rgb[k] + (size_t)(y / scale) * w * 3;
      for (int x = 0; x < iw; x++) {
        const uint8_t *px = src + (x / scale) * 3;
        row[x] = (uint32_t)px[0] << 16 | (uint32_t)px[1] << 8 | px[2];
      }
    }
  }
  cairo_surface_mark_dirty(sf);
  cairo_select_font_face(cr, "sans-serif", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
  cairo_set_source_rgb(cr, 0, 0, 0);
  if (caption) {
    cairo_set_font_size(cr, 12);
    text_at(cr, W / 2.0, 10, caption, 0.5, 0.5);
  }
  cairo_set_font_size(cr, 12);
  for (int k = 0; k < n; k++)
    if (labels && labels[k]) text_at(cr, gap + k * (iw + gap) + iw / 2.0, top - 10, labels[k], 0.5, 0.5);
  cairo_destroy(cr);
  char tmp[4200];
  snprintf(tmp, sizeof tmp, "%s.tmp", png_path);
  int st = cairo_surface_write_to_png(sf, tmp);
  cairo_surface_destroy(sf);
  if (st != CAIRO_STATUS_SUCCESS) {
    remove(tmp);
    return btf_error_set(err, BTF_EIO, "image strip: %s: %s", png_path,
                         cairo_status_to_string(st));
  }
  return finish_file(tmp, png_path, err);
}
