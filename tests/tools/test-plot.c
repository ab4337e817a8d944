/* test-plot.c — the axis ticks of tools/plot.c against hand-listed answers:
 * a log axis labels its 2x and 5x sub-ticks below its first full decade
 * (the eval plot once showed nothing under 1 on an axis from 0.15 to 50),
 * long log axes get decades only, linear axes steps of 1, 2 or 5 x 10^k,
 * and empty or non-finite ranges give no ticks. Label placement (the eval
 * plot's planner labels once lay on top of each other) against spots worked
 * out by hand: 50 x 10 boxes, rings of radius 11, a 400 x 300 panel. The
 * Pareto front against a hand-worked set and against the O(n^2) definition
 * on random points with ties, NaN and non-positive values on a log axis;
 * a grouped plot refuses a series outside its groups and draws otherwise. */
#include "check.h"
#include "tools/plot.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static uint64_t rng = 0x2545f4914f6cdd1dULL;
#include "rng.h"

/* the definition: i is on the front iff usable and no usable j has
 * x_j <= x_i, y_j <= y_i with one strict, nor is an identical earlier point */
static int on_front(int n, const double *x, const double *y, int logx, int logy, int i)
{
#define OK(v, lg) (isfinite(v) && (!(lg) || (v) > 0))
  if (!OK(x[i], logx) || !OK(y[i], logy)) return 0;
  for (int j = 0; j < n; j++) {
    if (j == i || !OK(x[j], logx) || !OK(y[j], logy)) continue;
    if (x[j] <= x[i] && y[j] <= y[i] && (x[j] < x[i] || y[j] < y[i])) return 0;
    if (x[j] == x[i] && y[j] == y[i] && j < i) return 0;
  }
  return 1;
#undef OK
}

static void test_pareto(void)
{
  /* by hand: (1,5) (2,3) (2,4) (3,3) (4,1) (5,2) (1,5) again, NaN */
  const double x[] = {1, 2, 2, 3, 4, 5, 1, NAN, 0.5};
  const double y[] = {5, 3, 4, 3, 1, 2, 5, 0.1, -1};
  int idx[9];
  int n = btf_plot_pareto(8, x, y, 0, 0, idx);
  CHECK(n == 3 && idx[0] == 0 && idx[1] == 1 && idx[2] == 4);
  /* on a linear axis (0.5, -1) beats all; on a log y axis it takes no part */
  n = btf_plot_pareto(9, x, y, 0, 0, idx);
  CHECK(n == 1 && idx[0] == 8);
  n = btf_plot_pareto(9, x, y, 0, 1, idx);
  CHECK(n == 3 && idx[0] == 0);
  CHECK(btf_plot_pareto(0, x, y, 0, 0, idx) == 0);
  for (int trial = 0; trial < 200; trial++) {
    double rx[40], ry[40];
    int m = 1 + (int)(urand() * 40), ri[40];
    for (int i = 0; i < m; i++) {
      /* coarse values make ties common */
      rx[i] = floor(urand() * 8) - 1;
      ry[i] = floor(urand() * 8) - 1;
      if (urand() < 0.05) rx[i] = NAN;
      if (urand() < 0.05) ry[i] = INFINITY;
    }
    int lx = trial & 1, ly = (trial >> 1) & 1;
    int k = btf_plot_pareto(m, rx, ry, lx, ly, ri), want = 0;
    for (int i = 0; i < m; i++) want += on_front(m, rx, ry, lx, ly, i);
    CHECK(k == want);
    for (int q = 0; q < k; q++) {
      CHECK(on_front(m, rx, ry, lx, ly, ri[q]));
      if (q) CHECK(rx[ri[q]] > rx[ri[q - 1]] && ry[ri[q]] < ry[ri[q - 1]]);
    }
  }
}

static void test_groups(void)
{
  const double x[] = {10, 100, 1000}, y0[] = {1, 0.5, 0.2}, y1[] = {0.3, 0.2, 0.1};
  btf_plot_series_t se[2] = {
      {.label = "a", .n = 3, .x = x, .y = {y0, y1}, .group = 0},
      {.label = "ref", .n = 3, .x = x, .y = {y1, y0}, .group = BTF_PLOT_EVERY_GROUP},
  };
  btf_plot_t p = {.n_panels = 2, .ylabel = {"e", "f"}, .logx = 1, .logy = 1, .series = se,
                  .n_series = 2, .n_groups = 2, .group_title = {"one", "two"}, .pareto = 1};
  char dir[] = "/tmp/test-plot.XXXXXX", path[64];
  CHECK(mkdtemp(dir) != NULL);
  snprintf(path, sizeof path, "%s/g.png", dir);
  btf_error_t err = {0};
  CHECK(btf_plot_write(&p, NULL, path, &err) == 0);
  CHECK(access(path, F_OK) == 0);
  se[0].group = 2; /* only groups 0 and 1 exist */
  CHECK(btf_plot_write(&p, NULL, path, &err) == BTF_EINVAL && strstr(err.msg, "group 2"));
  p.n_groups = 5;
  se[0].group = 0;
  CHECK(btf_plot_write(&p, NULL, path, &err) == BTF_EINVAL);
  remove(path);
  rmdir(dir);
}

static int placed(int n, const double *ax, const double *ay, double x0, double y0, double x1,
                  double y1, const double *want_x, const double *want_y)
{
  double w[8], h[8], lx[8], ly[8];
  for (int i = 0; i < n; i++) w[i] = 50, h[i] = 10;
  btf_plot_place_labels(n, ax, ay, w, h, 11, x0, y0, x1, y1, lx, ly);
  for (int i = 0; i < n; i++)
    if (lx[i] != want_x[i] || ly[i] != want_y[i]) {
      fprintf(stderr, "label %d at (%g, %g), want (%g, %g)\n", i, lx[i], ly[i], want_x[i],
              want_y[i]);
      return 0;
    }
  return 1;
}

static int same_ticks(double lo, double hi, int log, const double *want, const int *want_major,
                      int n_want)
{
  double v[64];
  int major[64];
  int n = btf_plot_ticks(lo, hi, log, v, major, 64);
  if (n != n_want) {
    fprintf(stderr, "range [%g, %g] log %d: %d ticks, want %d\n", lo, hi, log, n, n_want);
    return 0;
  }
  for (int i = 0; i < n; i++) {
    double x = log ? pow(10, v[i]) : v[i];
    if (fabs(x - want[i]) > 1e-9 * fmax(1, fabs(want[i])) || major[i] != want_major[i]) {
      fprintf(stderr, "tick %d: %g (major %d), want %g (major %d)\n", i, x, major[i], want[i],
              want_major[i]);
      return 0;
    }
  }
  return 1;
}

/* 30 series of the eval's kinds: colours cycle every 12, markers by
 * kind. After btf_plot_distinct no two look alike, and the first of each
 * look is as it was. */
static void test_distinct(void)
{
  btf_plot_series_t se[30];
  int kind[30];
  memset(se, 0, sizeof se);
  for (int i = 0; i < 30; i++) {
    btf_plot_color(i, se[i].rgb);
    kind[i] = i < 20 ? BTF_MARK_CIRCLE : BTF_MARK_TRIANGLE;
    se[i].marker = kind[i];
  }
  int before = 0;
  for (int i = 0; i < 30; i++)
    for (int j = i + 1; j < 30; j++)
      before += se[i].marker == se[j].marker && !memcmp(se[i].rgb, se[j].rgb, sizeof se[i].rgb);
  CHECK(before > 0); /* the case exists */
  int changed = btf_plot_distinct(se, 30);
  CHECK(changed == before);
  for (int i = 0; i < 30; i++)
    for (int j = i + 1; j < 30; j++)
      CHECK_MSG(se[i].marker != se[j].marker || memcmp(se[i].rgb, se[j].rgb, sizeof se[i].rgb),
                "series %d and %d look alike", i, j);
  for (int i = 0; i < BTF_PLOT_COLORS; i++) CHECK(se[i].marker == kind[i]);
  for (int i = 0; i < 30; i++) CHECK(se[i].marker >= 0 && se[i].marker < BTF_MARK_COUNT);
}

int main(void)
{
  test_distinct();
  test_pareto();
  test_groups();
  {
    const double w[] = {0.2, 0.5, 1, 2, 5, 10, 20, 50};
    const int m[] = {0, 0, 1, 0, 0, 1, 0, 0};
    CHECK(same_ticks(log10(0.15), log10(50), 1, w, m, 8));
  }
  {
    const double w[] = {100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000};
    const int m[] = {1, 0, 0, 1, 0, 0, 1, 0, 0};
    CHECK(same_ticks(log10(80), log10(60000), 1, w, m, 9));
  }
  {
    const double w[] = {1e-3, 1e-2, 1e-1, 1, 10, 100};
    const int m[] = {1, 1, 1, 1, 1, 1};
    CHECK(same_ticks(log10(8e-4), log10(150), 1, w, m, 6));
  }
  {
    const double w[] = {0, 0.2, 0.4, 0.6, 0.8, 1.0};
    const int m[] = {1, 1, 1, 1, 1, 1};
    CHECK(same_ticks(0, 1, 0, w, m, 6));
  }
  {
    /* span 70 / 6 = 11.7 rounds to a step of 10 */
    const double w[] = {-20, -10, 0, 10, 20, 30, 40};
    const int m[] = {1, 1, 1, 1, 1, 1, 1};
    CHECK(same_ticks(-25, 45, 0, w, m, 7));
  }
  double v[4];
  int major[4];
  CHECK(btf_plot_ticks(1, 1, 0, v, major, 4) == 0);
  CHECK(btf_plot_ticks(NAN, 1, 1, v, major, 4) == 0);
  CHECK(btf_plot_ticks(0, INFINITY, 0, v, major, 4) == 0);
  CHECK(btf_plot_ticks(0, 1, 0, v, major, 4) == 4); /* never more than max */
  {
    /* one label: upper right of its ring */
    const double ax[] = {100}, ay[] = {100}, wx[] = {111}, wy[] = {79};
    CHECK(placed(1, ax, ay, 0, 0, 400, 300, wx, wy));
  }
  {
    /* three marks on one point: upper right, lower right, upper left */
    const double ax[] = {100, 100, 100}, ay[] = {100, 100, 100};
    const double wx[] = {111, 111, 39}, wy[] = {79, 111, 79};
    CHECK(placed(3, ax, ay, 0, 0, 400, 300, wx, wy));
  }
  {
    /* near the right edge: to the left */
    const double ax[] = {390}, ay[] = {100}, wx[] = {329}, wy[] = {79};
    CHECK(placed(1, ax, ay, 0, 0, 400, 300, wx, wy));
  }
  {
    /* mark B's ring covers A's first spot (22 x 10): A goes below; B keeps its own */
    const double ax[] = {100, 130}, ay[] = {100, 85}, wx[] = {111, 141}, wy[] = {111, 64};
    CHECK(placed(2, ax, ay, 0, 0, 400, 300, wx, wy));
  }
  {
    /* a panel too small for any spot: the first of the equally bad ones */
    const double ax[] = {100}, ay[] = {100}, wx[] = {111}, wy[] = {79};
    CHECK(placed(1, ax, ay, 95, 95, 105, 105, wx, wy));
  }
  return check_result("plot");
}
