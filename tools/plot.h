/* plot.h — scatter/line plots and labelled image strips, drawn with cairo.
 *
 * A plot is one or more panels sharing the x data of their series; each
 * panel has its own y quantity. Axes may be logarithmic (decades labelled,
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

typedef struct btf_plot_series {
  const char *label;
  int n;
  const double *x;          /* n */
  const double *y[4];       /* n per panel */
  int marker;               /* enum btf_plot_marker */
  double rgb[3];
  int line;                 /* join the points in order */
} btf_plot_series_t;

/* A highlighted point (drawn as a ring with a label) in panel `panel`. */
typedef struct btf_plot_mark {
  int panel;
  double x, y;
  const char *label;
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

/* Side by side: n RGB8 images (w x h each, rows top first), each scaled by an
 * integer factor (nearest neighbour, texels stay visible) under its label,
 * written as one PNG. */
int btf_plot_image_strip(const char *png_path, int n, const uint8_t *const *rgb, int w, int h,
                         int scale, const char *const *labels, const char *caption,
                         btf_error_t *err);

#endif
