/* robust.c — the weight model for measured data: the scale an
 * entry's relative weight is taken from, for training (wlra.c) and the
 * weighted projection.
 *
 * The plain relative model weighs entry d by 1 / max(d, eps)^2. On measured
 * data that fails two ways. A small negative after black-level subtraction
 * (or a zero of a dead camera) gets the floor's weight, a million times a
 * typical entry's, with a target near zero: 0.04% of the data as small
 * negatives wrecked a whole projection. And a gross flaw (a view at a wrong
 * exposure scale, a hot pixel) is fitted like any entry.
 *
 * The model here:
 *  1. The first fit leaves out every d below -20 phi (no noise reads so
 *     far below 0: a flaw, fitted at the floor's weight it would drag the
 *     fit too far for its residual to show; the frames' fits use the same
 *     20, recon.c) and the rows masked by the caller
 *     (the views an inspection flagged), and weighs the rest by
 *     1 / max(d, phi): for clean data this is exactly the plain relative
 *     fit. A 0 stays in: a clipped dark reading is a measurement, and held
 *     out, a shadow the first fit overshoots would be rejected for good (a
 *     dead view is the inspection's, a dead camera the frame rule's).
 *  2. Each round then takes every entry's scale from the prediction t of
 *     the fit so far, s = max(t, phi), never from the sign of a noisy d, and
 *     multiplies the weight by Tukey's biweight of the residual
 *       r = asinh(d / phi) - asinh(t / phi).
 *     asinh is linear within the noise floor phi and logarithmic above it,
 *     so r is the relative (log) error for entries well above the floor and
 *     the error in units of the floor for entries near or below it: a noisy
 *     negative on a dark truth (t ~ phi) has |r| ~ 1 and is kept; a negative
 *     or zero where the fit predicts a typical value (t = 1000 phi) has
 *     |r| > 7 and is rejected, as is a view 1e8 too bright (|r| ~ 18) or a
 *     hot pixel. t is taken at 0 where it is negative (a BTF is not): else
 *     a negative prediction makes a negative d look consistent, and keeps
 *     it at the floor's weight. Tukey's cut is
 *     k = max(4.685 * 1.4826 * MAD(r), k_min): the 95%-efficiency constant
 *     on a robust spread, never below k_min (default 3, a factor 20), so
 *     that a near-perfect fit does not start rejecting the basis's ordinary
 *     misses. On clean data the MAD is far below it and the cut is k_min.
 *
 * k_min 3 keeps the clean fit as good as the plain one and the dirty fit
 * as good as the clean one; the clamp of t at 0 and weights from the
 * prediction each matter (docs/perf/solver.md, "robust: the weight
 * model"; tests/solver/test-dirty.c holds the dirty case).
 * phi is the noise floor: by default the metric's eps (1e-3 x the median),
 * which keeps the clean fit relative down to where the metric stops
 * looking; a caller that knows the camera's noise passes it.
 *
 * When to apply it is the caller's: the model is not free on clean data (a
 * basis trained under it loses the hardest entries a sparse reconstruction
 * needs), so btf train and btf project apply it where the inspection finds
 * the data flawed (docs/data.md has the numbers).
 *
 * Scales are stored as floats in D's layout: s = +Inf is weight 0. */
#include "solver/robust-private.h"
#include "solver/wlra-private.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include <cblas.h>

void btf_robust_opts_default(btf_robust_opts_t *o)
{
  memset(o, 0, sizeof *o);
  o->rounds = 2;
  o->k_min = BTF_ROBUST_K_MIN;
}

static int row_live(const unsigned char *mask, int i) { return !mask || !mask[i]; }

int btf_robust_from_inspection(btf_robust_opts_t *ro, const btf_inspect_t *in,
                               const btf_rig_t *rig, unsigned char *mask)
{
  if (in->hot && in->hot_at > 0 && isfinite(in->hot_at))
    ro->hot_at = in->hot_at;
  if (!in->n_flagged)
    return 0;
  int k = btf_inspect_row_mask(in, rig, mask);
  ro->row_mask = mask;
  return k;
}

void btf_robust__init(const float *D, int m, int n, size_t ldd, double phi,
                      const btf_robust_opts_t *o, float *S, btf_robust_stats_t *st)
{
  memset(st, 0, sizeof *st);
  st->n = (size_t)m * n;
  st->phi = phi;
  const float fphi = (float)phi;
  const float hot = o->hot_at > 0 ? (float)o->hot_at : INFINITY;
  const unsigned char *row_mask = o->row_mask;
  for (int i = 0; i < m; i++) {
    const float *d = D + (size_t)i * ldd;
    float *s = S + (size_t)i * ldd;
    if (!row_live(row_mask, i)) {
      for (int j = 0; j < n; j++) {
        s[j] = INFINITY;
        st->masked_rows++;
      }
      continue;
    }
    for (int j = 0; j < n; j++) {
      if (!isfinite(d[j])) {
        s[j] = INFINITY;
        st->nonfinite++;
      } else if (!(d[j] > -BTF_ROBUST_NEG_FLOORS * fphi)) {
        s[j] = INFINITY;
        st->nonpositive++;
      } else if (d[j] > hot) {
        s[j] = INFINITY;
        st->hot++;
      } else {
        s[j] = d[j] > fphi ? d[j] : fphi;
      }
    }
  }
  st->rejected = st->nonpositive + st->hot;
}

/* The floor the data's own noise sets (see the header): among the darkest
 * DARK_Q of the sampled entries by their prediction t, where the fit's
 * error (relative, so small in absolute terms) falls below the additive
 * noise, the entries that read below their prediction: 1.4826 x their
 * median t - d. Noise is symmetric; a fit's miss at a dark prediction is
 * mostly one way, the data brighter (a basis row that no training BTF
 * showed predicts 0 where the data is typical: counted both ways it read as
 * a floor at the data's median), so only that side would mislead. */
#define DARK_Q 0.01
#define DARK_MIN 50
static double dark_floor(float *tq, float *res, size_t ns)
{
  const size_t want = (size_t)(DARK_Q * (double)ns);
  if (want < DARK_MIN) return 0;
  float *cp = malloc(sizeof(float) * ns);
  if (!cp) return 0;
  memcpy(cp, tq, sizeof(float) * ns);
  const float q = btf_kth_f(cp, ns, want);
  size_t k = 0;
  for (size_t i = 0; i < ns; i++)
    if (tq[i] <= q && res[i] < 0) cp[k++] = -res[i];
  const double f = k >= DARK_MIN / 2 ? BTF_ROBUST_MAD_SIGMA * btf_median_inplace_f(cp, k) : 0;
  free(cp);
  return f;
}

int btf_robust__reweight(const float *D, int m, int n, size_t ldd, const double *U,
                         const double *V, int c, double pred_scale, double phi,
                         const btf_robust_opts_t *o, float *S, btf_robust_stats_t *st)
{
  const double k_min = o->k_min > 0 ? o->k_min : BTF_ROBUST_K_MIN;
  const float hot = o->hot_at > 0 ? (float)o->hot_at : INFINITY;
  const unsigned char *row_mask = o->row_mask;
  enum { RB = 64 };
  double *T = malloc(sizeof(double) * RB * (size_t)n);
  /* a strided sample of |r| for the spread, and of (t, |d - t|) for the
   * dark floor: at most ~1e6 entries */
  size_t stride = (size_t)m * n / 1000000 + 1, ns = 0;
  const size_t cap = (size_t)m * n / stride + 2;
  float *samp = malloc(sizeof(float) * cap), *tq = malloc(sizeof(float) * cap);
  float *ad = malloc(sizeof(float) * cap);
  if (!T || !samp || !tq || !ad) {
    free(T), free(samp), free(tq), free(ad);
    return BTF_ENOMEM;
  }
  size_t idx = 0;
  /* pass 1: d - t into S (finite, live entries), the dark sample */
  for (int ib = 0; ib < m; ib += RB) {
    const int nr = m - ib < RB ? m - ib : RB;
    cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, nr, n, c, pred_scale,
                U + (size_t)ib * c, c, V, n, 0.0, T, n);
    for (int r = 0; r < nr; r++) {
      const int i = ib + r;
      const float *d = D + (size_t)i * ldd;
      float *s = S + (size_t)i * ldd;
      const double *t = T + (size_t)r * n;
      const int live = row_live(row_mask, i);
      for (int j = 0; j < n; j++, idx++) {
        if (!live || !isfinite(d[j]) || d[j] > hot) {
          s[j] = INFINITY;
          continue;
        }
        s[j] = (float)(d[j] - t[j]);
        if (idx % stride == 0) {
          tq[ns] = (float)t[j];
          ad[ns++] = s[j];
        }
      }
    }
  }
  /* the given floor, or the one the dark entries show if that is higher:
   * below it, the asinh residual must stay linear, so noise is weighed
   * and never rejected as a factor-20 error (a floor at 0.2 x the read
   * noise rejected one dark reading of a noisy leather and cost 13%) */
  const double dark = o->no_dark_floor ? 0 : dark_floor(tq, ad, ns);
  if (dark > phi) phi = dark;
  st->phi = phi;
  const double inv_phi = 1.0 / phi;
  ns = idx = 0;
  for (int i = 0; i < m; i++) {
    const float *d = D + (size_t)i * ldd;
    float *s = S + (size_t)i * ldd;
    for (int j = 0; j < n; j++, idx++) {
      if (isinf(s[j])) continue;
      const double res = btf_robust__resid(d[j], (double)d[j] - s[j], inv_phi);
      s[j] = (float)res;
      if (idx % stride == 0) samp[ns++] = (float)fabs(res);
    }
  }
  free(tq), free(ad);
  double mad = ns ? btf_median_inplace_f(samp, ns) : 0;
  double k = BTF_ROBUST_TUKEY_C * BTF_ROBUST_MAD_SIGMA * mad;
  if (!(k >= k_min))
    k = k_min;
  st->cut = k;
  st->rejected = st->hot;
  st->downweighted = 0;
  /* pass 2: S = max(t, phi) / sqrt(biweight(r / k)) */
  const double inv_k = 1.0 / k;
  for (int ib = 0; ib < m; ib += RB) {
    const int nr = m - ib < RB ? m - ib : RB;
    cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, nr, n, c, pred_scale,
                U + (size_t)ib * c, c, V, n, 0.0, T, n);
    for (int r = 0; r < nr; r++) {
      float *s = S + (size_t)(ib + r) * ldd;
      const double *t = T + (size_t)r * n;
      for (int j = 0; j < n; j++) {
        if (isinf(s[j]))
          continue;
        const double b = btf_robust__sqrt_biweight(s[j] * inv_k);
        if (!(b > 0)) {
          s[j] = INFINITY;
          st->rejected++;
          continue;
        }
        if (b * b < 0.5)
          st->downweighted++;
        const double base = t[j] > phi ? t[j] : phi;
        s[j] = (float)(base / b);
      }
    }
  }
  free(T);
  free(samp);
  return 0;
}
