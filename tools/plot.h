/* plot.h — scatter/line plots and labelled image strips, drawn with cairo.
 *
 * A plot is one or more panels sharing the x data of their series; each
 * panel has its own y quantity. With groups (small multiples) the panels
 * become a grid: one row per y quantity, one column per group, every cell
 * on the same axes as the others in its row; a series is drawn in its own
 * group's column, or in every column (group BTF_PLOT_EVERY_GROUP: the
 * references the others are read against). Optionally each cell draws its
 * Pareto front: the staircase through the points no other point beats in
 * both x and y. Axes may be logarithmic (decades labelled,
 * non-positive values dropped from a log axis and counted in the return of
 * btf_plot_write as a warning in err->msg, never drawn at a wrong place).
 * Files are written to PATH.tmp and renamed, so a file under its final name
 * is whole. SVG and PNG come from the same drawing code.
 */
#ifndef BTF_PLOT_H
#define BTF_PLOT_H

#include "core/core.h"

enum btf_plot_marker {
  BTF_MARK_CIRCLE = 0, BTF_MARK_SQUARE, BTF_MARK_TRIANGLE, BTF_MARK_DIAMOND, BTF_MARK_CROSS,
  BTF_MARK_COUNT
};

#define BTF_PLOT_EVERY_GROUP (-1)

typedef struct btf_plot_series {
  const char *label;
  int n;
  const double *x;          /* n */
  const double *y[4];       /* n per panel */
  int marker;               /* enum btf_plot_marker */
  double rgb[3];
  int line;                 /* join the points in order */
  int group;                /* column of a grouped plot, or BTF_PLOT_EVERY_GROUP */
} btf_plot_series_t;

/* A highlighted point (drawn as a ring with a label) in panel `panel` (a
 * grouped plot: the row), in column `group` of a grouped plot (or
 * BTF_PLOT_EVERY_GROUP). */
typedef struct btf_plot_mark {
  int panel;
  double x, y;
  const char *label;
  int group;
} btf_plot_mark_t;

typedef struct btf_plot {
  const char *title;
  const char *xlabel;
  int n_panels;              /* 1..4 */
  const char *ylabel[4];
  int logx, logy;
  const btf_plot_series_t *series;
  int n_series;
  const btf_plot_mark_t *marks;
  int n_marks;
  int n_groups;              /* 0 or 1: panels side by side; 2..4: the grid above */
  const char *group_title[4];
  int pareto;                /* draw each cell's Pareto front (lower x and y are better) */
} btf_plot_t;

/* Distinct colour i of a fixed qualitative palette (BTF_PLOT_COLORS of
 * them, then again). */
#define BTF_PLOT_COLORS 12
void btf_plot_color(int i, double rgb[3]);
/* Gives series that share a colour and a marker another marker, the next
 * free one after theirs, so no two series look alike while there are at
 * most BTF_PLOT_COLORS * BTF_MARK_COUNT of them; the first of each look
 * keeps its marker. Returns how many were changed. */
int btf_plot_distinct(btf_plot_series_t *se, int n);

/* The Pareto front of n points (lower is better in both x and y): the
 * indices of the points that no other point matches or beats in both and
 * beats in one, in increasing x (so decreasing y); of identical points the
 * first. Non-finite points, and points <= 0 on a log axis (logx, logy), take
 * no part. idx needs room for n. Returns the count. O(n log n). */
int btf_plot_pareto(int n, const double *x, const double *y, int logx, int logy, int *idx);

/* The ticks drawn on an axis spanning [lo, hi] in axis units (log10 of the
 * value on a log axis): at most max positions v[] in increasing order,
 * major[] = 1 for decades (log) or steps of 1, 2 or 5 x 10^k (linear);
 * a log axis of less than 3 decades also gets 2x and 5x sub-ticks. */
int btf_plot_ticks(double lo, double hi, int log, double *v, int *major, int max);

/* Places n label boxes (w[i] x h[i], device units, y down) beside their
 * marks at (ax[i], ay[i]), each mark drawn as a ring of radius ring.
 * Label i takes the first of 8 candidate spots (beside the ring to the
 * upper right, lower right, upper left, lower left, then the same one line
 * further out) whose box overlaps no earlier label, no ring and does not
 * leave the panel [x0, x1] x [y0, y1]; if every spot collides, the one
 * with the least overlapping area (ties: the earlier spot). Greedy in
 * index order, so the first label keeps the plain upper-right spot. Out:
 * each box's top-left corner (lx[i], ly[i]). */
void btf_plot_place_labels(int n, const double *ax, const double *ay, const double *w,
                           const double *h, double ring, double x0, double y0, double x1,
                           double y1, double *lx, double *ly);

/* Writes the plot as SVG (svg_path) and/or PNG (png_path; NULL skips).
 * Returns 0, BTF_EINVAL (no finite point to draw), BTF_EIO. */
int btf_plot_write(const btf_plot_t *p, const char *svg_path, const char *png_path,
                   btf_error_t *err);

/* A grid of n_rows x n_cols RGB8 images (w x h each, rows top first; image
 * r * n_cols + c, NULL leaves the cell empty), each scaled by an integer
 * factor (nearest neighbour) under its label (labels[r * n_cols + c], may be
 * NULL), the caption on top and, when heat_legend is given, a colour bar of
 * core's btf_heat_rgb8 from 0.001 to 1 under the grid, titled heat_legend.
 * One PNG. */
int btf_plot_image_grid(const char *png_path, int n_rows, int n_cols, const uint8_t *const *rgb,
                        int w, int h, int scale, const char *const *labels, const char *caption,
                        const char *heat_legend, btf_error_t *err);
/* Side by side: n RGB8 images (w x h each, rows top first), each scaled by an
 * integer factor (nearest neighbour, texels stay visible) under its label,
 * written as one PNG. */
int btf_plot_image_strip(const char *png_path, int n, const uint8_t *const *rgb, int w, int h,
                         int scale, const char *const *labels, const char *caption,
                         btf_error_t *err);

#endif
