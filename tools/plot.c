/* plot.c — plots and image strips with cairo (plot.h has the model).
 *
 * Layout: panels side by side, each W x H points, or with groups a grid of
 * them (a row per quantity, a column per group); axis ranges are the data's
 * (over every series, so the cells of a row compare at a glance) padded by 5% (log axes: in log10 units, widened to a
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

typedef struct pt {
  double x, y;
  int i;
} pt_t;

static int pt_cmp(const void *a, const void *b)
{
  const pt_t *p = a, *q = b;
  if (p->x != q->x) return p->x < q->x ? -1 : 1;
  if (p->y != q->y) return p->y < q->y ? -1 : 1;
  return p->i - q->i;
}

int btf_plot_pareto(int n, const double *x, const double *y, int logx, int logy, int *idx)
{
  pt_t *a = malloc(sizeof *a * (n > 0 ? n : 1));
  if (!a) return 0;
  int m = 0;
  for (int i = 0; i < n; i++)
    if (usable(x[i], logx) && usable(y[i], logy)) a[m++] = (pt_t){x[i], y[i], i};
  qsort(a, m, sizeof *a, pt_cmp);
  /* sweep in increasing x (ties: lowest y first): a point is on the front
   * when its y is below every y seen so far */
  int k = 0;
  double best = INFINITY;
  for (int j = 0; j < m; j++)
    if (a[j].y < best) {
      best = a[j].y;
      idx[k++] = a[j].i;
    }
  free(a);
  return k;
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

/* Width of a legend entry: 210 points, or more for the longest label (at
 * 11 points a character of sans-serif is about 6.3 wide), so that no label
 * runs into its neighbour. */
static double legend_col(const btf_plot_t *p)
{
  size_t n = 0;
  for (int s = 0; s < p->n_series; s++) {
    size_t l = p->series[s].label ? strlen(p->series[s].label) : 0;
    if (p->n_groups > 1 && p->series[s].group == BTF_PLOT_EVERY_GROUP) l += 19;
    if (l > n) n = l;
  }
  double w = 6.3 * n + 36;
  return w > 210 ? w : 210;
}

static int legend_rows(const btf_plot_t *p, double width)
{
  int per_row = (int)(width / legend_col(p));
  if (per_row < 1) per_row = 1;
  int n = p->n_series + (p->pareto ? 1 : 0);
  return (n + per_row - 1) / per_row;
}

static int n_cols(const btf_plot_t *p) { return p->n_groups > 1 ? p->n_groups : p->n_panels; }
static int n_rows(const btf_plot_t *p) { return p->n_groups > 1 ? p->n_panels : 1; }
/* drawn in the cell of column g (grouped plots; ungrouped: every panel) */
static int in_col(const btf_plot_t *p, const btf_plot_series_t *se, int g)
{
  return p->n_groups <= 1 || se->group == BTF_PLOT_EVERY_GROUP || se->group == g;
}

static void set_dash(cairo_t *cr, int on)
{
  static const double dash[2] = {5, 3};
  cairo_set_dash(cr, dash, on ? 2 : 0, 0);
}

/* One cell: quantity k, column g, at (x0, y0)-(x1, y1). */
static void draw_cell(cairo_t *cr, const btf_plot_t *p, int k, int g, const axis_t *axp,
                      const axis_t *ayp, double x0, double y0, double x1, double y1)
{
  const axis_t ax = *axp, ay = *ayp;
#define PX(v) (x0 + ((v) - ax.lo) / (ax.hi - ax.lo) * (x1 - x0))
#define PY(v) (y1 - ((v) - ay.lo) / (ay.hi - ay.lo) * (y1 - y0))
  /* grid and ticks */
  cairo_set_font_size(cr, 11);
  for (int dim = 0; dim < 2; dim++) {
    const axis_t *a = dim ? &ay : &ax;
    double tv[64];
    int major[64];
    int nt = btf_plot_ticks(a->lo, a->hi, a->log, tv, major, 64);
    for (int q = 0; q < nt; q++) {
      double v = tv[q], gr = major[q] ? 0.85 : 0.93;
      cairo_set_source_rgb(cr, gr, gr, gr);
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
  if (p->n_groups > 1 && k == 0 && p->group_title[g]) {
    cairo_set_font_size(cr, 13);
    text_at(cr, 0.5 * (x0 + x1), y0 - 10, p->group_title[g], 0.5, 0.5);
  }
  cairo_save(cr);
  cairo_rectangle(cr, x0, y0, x1 - x0, y1 - y0);
  cairo_clip(cr);
  /* the Pareto front under the data: a staircase, each step holding the
   * best y reached so far until the next point improves on it */
  if (p->pareto) {
    int n = 0;
    for (int s = 0; s < p->n_series; s++)
      if (in_col(p, &p->series[s], g)) n += p->series[s].n;
    double *px = malloc(sizeof(double) * (n ? n : 1)), *py = malloc(sizeof(double) * (n ? n : 1));
    int *idx = malloc(sizeof(int) * (n ? n : 1));
    if (px && py && idx) {
      int m = 0;
      for (int s = 0; s < p->n_series; s++) {
        const btf_plot_series_t *se = &p->series[s];
        if (!in_col(p, se, g)) continue;
        for (int i = 0; i < se->n; i++) px[m] = se->x[i], py[m++] = se->y[k][i];
      }
      int nf = btf_plot_pareto(m, px, py, p->logx, p->logy, idx);
      cairo_set_source_rgb(cr, 0.25, 0.25, 0.25);
      cairo_set_line_width(cr, 2.2);
      set_dash(cr, 1);
      for (int q = 0; q < nf; q++) {
        double X = PX(tr(px[idx[q]], p->logx)), Y = PY(tr(py[idx[q]], p->logy));
        if (q == 0) {
          cairo_move_to(cr, X, Y);
        } else {
          double Yp = PY(tr(py[idx[q - 1]], p->logy));
          cairo_line_to(cr, X, Yp);
          cairo_line_to(cr, X, Y);
        }
      }
      if (nf) {
        /* the last point's level holds to the right edge: nothing slower
         * does better */
        cairo_line_to(cr, x1, PY(tr(py[idx[nf - 1]], p->logy)));
        cairo_stroke(cr);
      }
      set_dash(cr, 0);
    }
    free(px), free(py), free(idx);
  }
  for (int s = 0; s < p->n_series; s++) {
    const btf_plot_series_t *se = &p->series[s];
    if (!in_col(p, se, g)) continue;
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
    if (p->n_groups > 1 && mk->group != BTF_PLOT_EVERY_GROUP && mk->group != g) continue;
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
  const double top = p->n_groups > 1 ? 22 : 0; /* room for the column titles */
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
    for (int g = 0; g < (p->n_groups > 1 ? p->n_groups : 1); g++) {
      const int col = p->n_groups > 1 ? g : k, row = p->n_groups > 1 ? k : 0;
      double x0 = col * PANEL_W + MARGIN_L, x1 = (col + 1) * PANEL_W - MARGIN_R;
      double y0 = top + row * PANEL_H + MARGIN_T, y1 = top + (row + 1) * PANEL_H - MARGIN_B;
      draw_cell(cr, p, k, g, &ax, &ay, x0, y0, x1, y1);
    }
  }
  /* legend */
  const double colw = legend_col(p);
  int per_row = (int)(W / colw);
  if (per_row < 1) per_row = 1;
  cairo_set_font_size(cr, 11);
  for (int s = 0; s < p->n_series; s++) {
    double lx = 20 + (s % per_row) * colw, ly = Hp + 10 + (s / per_row) * LEGEND_ROW;
    const btf_plot_series_t *se = &p->series[s];
    cairo_set_source_rgb(cr, se->rgb[0], se->rgb[1], se->rgb[2]);
    draw_marker(cr, se->marker, lx + 6, ly + 6, 4);
    cairo_set_source_rgb(cr, 0, 0, 0);
    char lab[160];
    snprintf(lab, sizeof lab, "%s%s", se->label ? se->label : "",
             p->n_groups > 1 && se->group == BTF_PLOT_EVERY_GROUP ? " (in every column)" : "");
    text_at(cr, lx + 16, ly + 6, lab, 0, 0.5);
  }
  if (p->pareto) {
    int s = p->n_series;
    double lx = 20 + (s % per_row) * colw, ly = Hp + 10 + (s / per_row) * LEGEND_ROW;
    cairo_set_source_rgb(cr, 0.25, 0.25, 0.25);
    cairo_set_line_width(cr, 2.2);
    set_dash(cr, 1);
    cairo_move_to(cr, lx, ly + 6);
    cairo_line_to(cr, lx + 13, ly + 6);
    cairo_stroke(cr);
    set_dash(cr, 0);
    cairo_set_source_rgb(cr, 0, 0, 0);
    text_at(cr, lx + 16, ly + 6, "Pareto front (nothing faster is better)", 0, 0.5);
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
  if (p->n_groups < 0 || p->n_groups > 4)
    return btf_error_set(err, BTF_EINVAL, "plot: %d groups (at most 4)", p->n_groups);
  for (int s = 0; s < p->n_series && p->n_groups > 1; s++)
    if (p->series[s].group != BTF_PLOT_EVERY_GROUP &&
        (p->series[s].group < 0 || p->series[s].group >= p->n_groups))
      return btf_error_set(err, BTF_EINVAL, "plot: series %d is in group %d of %d", s,
                           p->series[s].group, p->n_groups);
  double W = n_cols(p) * PANEL_W, Hp = (p->n_groups > 1 ? 22 : 0) + n_rows(p) * PANEL_H;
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

int btf_plot_image_grid(const char *png_path, int n_rows, int n_cols, const uint8_t *const *rgb,
                        int w, int h, int scale, const char *const *labels, const char *caption,
                        const char *heat_legend, btf_error_t *err)
{
  if (n_rows < 1 || n_cols < 1 || w < 1 || h < 1 || scale < 1)
    return btf_error_set(err, BTF_EINVAL, "image grid: %d x %d images of %d x %d", n_rows,
                         n_cols, w, h);
  const int gap = 10, head = caption ? 40 : 22, lab = 20, iw = w * scale, ih = h * scale;
  const int bar_h = heat_legend ? 56 : 0;
  int W = n_cols * iw + (n_cols + 1) * gap;
  int H = head - lab + n_rows * (ih + lab) + gap + bar_h;
  if (W < 420 && heat_legend) W = 420;
  cairo_surface_t *sf = cairo_image_surface_create(CAIRO_FORMAT_RGB24, W, H);
  cairo_t *cr = cairo_create(sf);
  cairo_set_source_rgb(cr, 1, 1, 1);
  cairo_paint(cr);
  cairo_surface_flush(sf);
  unsigned char *data = cairo_image_surface_get_data(sf);
  int stride = cairo_image_surface_get_stride(sf);
  for (int r = 0; r < n_rows; r++)
    for (int c = 0; c < n_cols; c++) {
      const uint8_t *img = rgb[r * n_cols + c];
      if (!img) continue;
      int ox = gap + c * (iw + gap), oy = head + r * (ih + lab);
      for (int y = 0; y < ih; y++) {
        uint32_t *row = (uint32_t *)(data + (size_t)(oy + y) * stride) + ox;
        const uint8_t *src = img + (size_t)(y / scale) * w * 3;
        for (int x = 0; x < iw; x++) {
          const uint8_t *px = src + (x / scale) * 3;
          row[x] = (uint32_t)px[0] << 16 | (uint32_t)px[1] << 8 | px[2];
        }
      }
    }
  /* the colour bar: btf_heat_rgb8 over log10(rel) in [-3, 0] */
  const int bx = gap + 40, bw = W - 2 * gap - 80, by = H - bar_h + 22, bh = 12;
  if (heat_legend) {
    for (int x = 0; x < bw; x++) {
      uint8_t px[3];
      btf_heat_rgb8(pow(10, -3 + 3.0 * (x + 0.5) / bw), px);
      for (int y = 0; y < bh; y++)
        ((uint32_t *)(data + (size_t)(by + y) * stride))[bx + x] =
            (uint32_t)px[0] << 16 | (uint32_t)px[1] << 8 | px[2];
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
  for (int r = 0; r < n_rows; r++)
    for (int c = 0; c < n_cols; c++) {
      const char *l = labels ? labels[r * n_cols + c] : NULL;
      if (l) text_at(cr, gap + c * (iw + gap) + iw / 2.0, head + r * (ih + lab) - 10, l, 0.5, 0.5);
    }
  if (heat_legend) {
    cairo_set_line_width(cr, 1);
    cairo_rectangle(cr, bx - 0.5, by - 0.5, bw + 1, bh + 1);
    cairo_stroke(cr);
    text_at(cr, W / 2.0, by - 10, heat_legend, 0.5, 0.5);
    cairo_set_font_size(cr, 11);
    const char *tk[4] = {"0.001", "0.01", "0.1", "1 or more"};
    for (int q = 0; q < 4; q++) text_at(cr, bx + bw * q / 3.0, by + bh + 4, tk[q], 0.5, 0);
  }
  cairo_destroy(cr);
  char tmp[4200];
  snprintf(tmp, sizeof tmp, "%s.tmp", png_path);
  int st = cairo_surface_write_to_png(sf, tmp);
  cairo_surface_destroy(sf);
  if (st != CAIRO_STATUS_SUCCESS) {
    remove(tmp);
    return btf_error_set(err, BTF_EIO, "image grid: %s: %s", png_path,
                         cairo_status_to_string(st));
  }
  return finish_file(tmp, png_path, err);
}

int btf_plot_image_strip(const char *png_path, int n, const uint8_t *const *rgb, int w, int h,
                         int scale, const char *const *labels, const char *caption,
                         btf_error_t *err)
{
  if (n < 1) return btf_error_set(err, BTF_EINVAL, "image strip: %d images", n);
  return btf_plot_image_grid(png_path, 1, n, rgb, w, h, scale, labels, caption, NULL, err);
}
