/* select.c — choosing n_s samples (rotation, pattern) for a small κ(SMUΣ).
 *
 * Candidates: c = rot * n_pat + pat, n_cand = n_rot * n_pat. Candidate c owns
 * the n_cam rows C[c*n_cam + cam, :] = (P[pat,:] U_view(rot,cam)) ∘ sigma,
 * built once in float64 (one DGEMM per view, n_view * n_pat * n_led * d * 2
 * flops: 1.3 GFLOP at `small`). Float64 because the figure optimised is a
 * condition number: float32 rows would put a relative floor of 6e-8 under
 * every eigenvalue of the Gram and blur κ above ~1e3.
 *
 * Objective (patterns.h): κ_λ = sqrt((μ_1 + λ²)/(μ_r + λ²)), r = min(m, d).
 * It is evaluated from the eigenvalues (LAPACKE_dsyev, values only) of the
 * smaller Gram: AᵀA (d x d) when m >= d, AAᵀ (m x m) otherwise, both formed
 * by DSYRK in float64. The Gram rather than an SVD of A because the exchange
 * evaluates it thousands of times: an exchange updates AᵀA by two rank-n_cam
 * DSYRKs (2 n_cam d² flops) instead of re-factoring m x d. The price of
 * squaring: eigenvalues of the Gram carry absolute errors ~1e-16 μ_1, so κ_λ
 * has relative error ~1e-16 κ_λ², negligible below κ_λ ~ 1e6; and λ > 0
 * bounds κ_λ by about σ_1/λ. The unit test checks κ_λ against dgesvd of
 * [A; λI] (or [Aᵀ; λI]).
 *
 * Default λ (opts.lambda < 0): λ = lambda_rel * sqrt(n_s ‖C‖_F² / (n_cand d)),
 * lambda_rel = 1e-3, i.e. 1e-3 of the RMS singular value n_s average
 * candidates would give. It depends on the candidates and n_s only, never on
 * the selection, so the objective is one fixed function for both methods and
 * κ_λ equals κ(A) to ~1e-6 relative for any well-conditioned selection,
 * while duplicated or dependent rows (κ(A) = ∞) still get a finite, ordered
 * figure. Give the reconstruction's λ explicitly to optimise for that solve.
 *
 * EXCHANGE (paper §3, the reference): a uniformly random start; each trial
 * swaps a uniformly random selected sample for a uniformly random unselected
 * one and keeps the swap if κ_λ strictly decreases. Stops at the time limit,
 * after max_trials, or after max_stall rejections in a row ("converged").
 *
 * FAST: block greedy design, one sample (n_cam rows) at a time, with
 * ridge λ_g = λ (or the automatic λ if λ = 0), M = λ_g²I + AᵀA the
 * information matrix. Criterion A-optimal by default (add the candidate
 * that most lowers trace M⁻¹), D-optimal on request (most raises log det M).
 * D-optimality is blind to Σ as λ -> 0 (det AᵀA = det(Σ)² det(UᵀMᵀSᵀSMU)),
 * while κ is decided by the weak, small-σ directions that A-optimality
 * weighs; measured at `small` (d 128, n_s 50): greedy κ 1161 (D) vs 1017 (A).
 * For every candidate it keeps K_c = C_c M⁻¹ C_cᵀ (n_cam x n_cam) and, for
 * A, Z_c = C_c M⁻¹ (n_cam x d); the gains are log det(I + K_c) and
 * ‖L_c⁻¹ Z_c‖_F² with L_c L_cᵀ = I + K_c. Adding block B updates them by
 * Woodbury, M'⁻¹ = M⁻¹ - W S⁻¹ Wᵀ with W = M⁻¹Bᵀ (a Cholesky solve of M,
 * never an inverse), S = I + B W = R Rᵀ:
 *   K_c -= Y_c Y_cᵀ,  Z -= Y (R⁻¹ Wᵀ),  Y = (C W) R⁻ᵀ.
 * Per step: DGEMMs of (n_cand n_cam) x d x n_cam (74 MFLOP each at
 * `small`), d³/3 for the Cholesky, n_cand n_cam² d for the A gains. Every 16
 * steps Z and K are recomputed exactly (two triangular solves with M's
 * factor) so Woodbury's cancellation (entries fall from 1/λ² to 1/μ) cannot
 * accumulate. All float64. Then the exchange runs from the greedy result
 * for the rest of the time, every other trial a guided pair (see
 * guide_refresh). A duplicated candidate has K_c ≈ 0 once its twin is in,
 * so it is never picked while an independent one remains.
 *
 * FAST ends close to the paper's exchange at equal time on `small` and
 * lower on `tiny` (docs/perf/patterns.md, "select"; bench-select).
 */
#include "patterns/patterns.h"

#include <cblas.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

void btf_select_opts_default(btf_select_opts_t *o)
{
  memset(o, 0, sizeof *o);
  o->method = BTF_SELECT_FAST;
  o->seed = 1;
  o->time_limit_s = 0;
  o->lambda = -1;
  o->lambda_rel = 1e-3;
  o->max_trials = 0;
  o->max_stall = 0;
}

typedef struct sel {
  int n_cam, n_pat, n_rot, d, n_cand;
  int n_free;       /* candidates at allowed rotations (opts.rot_allowed) */
  double *C;        /* n_cand * n_cam x d */
  double frob2;     /* ‖C‖_F² */
  double *A;        /* work: up to n_s * n_cam x d */
  double *G;        /* work: max(d, m)² */
  double *T;        /* work: max(d, m)² */
  double *ev;       /* work: max(d, m) */
} sel_t;

static void sel_free(sel_t *s)
{
  btf_free(s->C);
  btf_free(s->A);
  btf_free(s->G);
  btf_free(s->T);
  btf_free(s->ev);
  memset(s, 0, sizeof *s);
}

static int check_args(const btf_rig_t *rig, const float *U, const float *sigma, int d,
                      const btf_code_t *code, int n_s, btf_error_t *err)
{
  if (!rig || !U || !code || !code->P)
    return btf_error_set(err, BTF_EINVAL, "select: NULL rig, basis or code");
  if (d < 1)
    return btf_error_set(err, BTF_EINVAL, "select: basis has %d columns", d);
  if (code->n_led != rig->n_led)
    return btf_error_set(err, BTF_EMISMATCH, "select: code has %d LEDs, rig %d",
                         code->n_led, rig->n_led);
  if (rig->n_cam < 1 || rig->n_rot < 1 || code->n_pat < 1)
    return btf_error_set(err, BTF_EINVAL, "select: empty rig or code");
  long n_cand = (long)rig->n_rot * code->n_pat;
  if (n_s < 1 || n_s > n_cand)
    return btf_error_set(err, BTF_ERANGE, "select: n_s %d not in 1..%ld (rotations x patterns)",
                         n_s, n_cand);
  size_t n = (size_t)btf_rig_n_lv(rig) * d;
  for (size_t i = 0; i < n; i++)
    if (!isfinite(U[i]))
      return btf_error_set(err, BTF_ENUMERIC, "select: basis entry %zu (row %zu) is not finite",
                           i, i / d);
  if (sigma)
    for (int k = 0; k < d; k++)
      if (!isfinite(sigma[k]) || sigma[k] < 0)
        return btf_error_set(err, BTF_ENUMERIC, "select: sigma[%d] = %g is not finite and >= 0",
                             k, sigma[k]);
  return 0;
}

static int sel_build(sel_t *s, const btf_rig_t *rig, const float *U, const float *sigma,
                     int d, const btf_code_t *code, int m_max, const float *gain,
                     btf_error_t *err)
{
  memset(s, 0, sizeof *s);
  s->n_cam = rig->n_cam;
  s->n_pat = code->n_pat;
  s->n_rot = rig->n_rot;
  s->d = d;
  s->n_cand = rig->n_rot * code->n_pat;
  int L = rig->n_led, np = code->n_pat;
  int g = m_max > d ? m_max : d;
  size_t nrow = (size_t)s->n_cand * s->n_cam;
  s->C = btf_alloc(sizeof(double) * nrow * d);
  s->A = btf_alloc(sizeof(double) * (size_t)m_max * d);
  s->G = btf_alloc(sizeof(double) * (size_t)g * g);
  s->T = btf_alloc(sizeof(double) * (size_t)g * g);
  s->ev = btf_alloc(sizeof(double) * (size_t)g);
  double *Pd = malloc(sizeof(double) * (size_t)np * L);
  double *Uv = malloc(sizeof(double) * (size_t)L * d);
  double *Y = malloc(sizeof(double) * (size_t)np * d);
  if (!s->C || !s->A || !s->G || !s->T || !s->ev || !Pd || !Uv || !Y) {
    free(Pd), free(Uv), free(Y);
    sel_free(s);
    return btf_error_set(err, BTF_ENOMEM, "select: candidate rows (%zu x %d doubles)", nrow, d);
  }
  for (size_t i = 0; i < (size_t)np * L; i++)
    Pd[i] = code->P[i];
  for (int r = 0; r < rig->n_rot; r++)
    for (int cam = 0; cam < rig->n_cam; cam++) {
      size_t lv0 = (size_t)btf_rig_lv(rig, r, cam, 0);
      const float *Ub = U + lv0 * d;
      for (size_t i = 0; i < (size_t)L * d; i++)
        Uv[i] = Ub[i] * (gain ? (double)gain[lv0 + i / d] : 1.0);
      cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, np, d, L, 1.0, Pd, L, Uv, d,
                  0.0, Y, d);
      for (int p = 0; p < np; p++) {
        double *row = s->C + ((size_t)(r * np + p) * s->n_cam + cam) * d;
        double den = 1.0; /* with gains: the row's predicted total, sum_l P g_l */
        if (gain) {
          den = 0;
          for (int l = 0; l < L; l++) den += Pd[(size_t)p * L + l] * gain[lv0 + l];
          den = den > 0 ? 1.0 / den : 0.0;
        }
        for (int k = 0; k < d; k++)
          row[k] = Y[(size_t)p * d + k] * den * (sigma ? (double)sigma[k] : 1.0);
      }
    }
  free(Pd), free(Uv), free(Y);
  double f = 0;
  for (size_t i = 0; i < nrow * d; i++)
    f += s->C[i] * s->C[i];
  s->frob2 = f;
  return 0;
}

static double auto_lambda(const sel_t *s, int n_s, double rel)
{
  return rel * sqrt((double)n_s * s->frob2 / ((double)s->n_cand * s->d));
}

/* κ_λ from the eigenvalues of the symmetric n x n matrix in G (upper
 * triangle, destroyed). Returns NaN if dsyev fails. */
static double kappa_eig(double *G, int n, double *ev, double lambda, double *plain)
{
  lapack_int info = LAPACKE_dsyev(LAPACK_ROW_MAJOR, 'N', 'U', n, G, n, ev);
  if (info) {
    if (plain)
      *plain = NAN;
    return NAN;
  }
  double mx = ev[n - 1] > 0 ? ev[n - 1] : 0, mn = ev[0] > 0 ? ev[0] : 0;
  double l2 = lambda * lambda;
  if (plain)
    *plain = mn > 0 ? sqrt(mx / mn) : INFINITY;
  if (mx + l2 == 0)
    return INFINITY; /* A = 0 and λ = 0 */
  return mn + l2 > 0 ? sqrt((mx + l2) / (mn + l2)) : INFINITY;
}

static void gather(const sel_t *s, const int *idx, int n_s)
{
  size_t blk = (size_t)s->n_cam * s->d;
  for (int i = 0; i < n_s; i++)
    memcpy(s->A + i * blk, s->C + (size_t)idx[i] * blk, sizeof(double) * blk);
}

/* Gram of the selection into s->G: AᵀA (d x d) if m >= d else AAᵀ (m x m).
 * Returns its order. Upper triangle only. */
static int gram(const sel_t *s, const int *idx, int n_s)
{
  int m = n_s * s->n_cam, d = s->d;
  gather(s, idx, n_s);
  if (m >= d) {
    cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, m, 1.0, s->A, d, 0.0, s->G, d);
    return d;
  }
  cblas_dsyrk(CblasRowMajor, CblasUpper, CblasNoTrans, m, d, 1.0, s->A, d, 0.0, s->G, m);
  return m;
}

static double kappa_sel(const sel_t *s, const int *idx, int n_s, double lambda, double *plain)
{
  int n = gram(s, idx, n_s);
  return kappa_eig(s->G, n, s->ev, lambda, plain);
}

static uint64_t rng_next(uint64_t *st)
{
  /* splitmix64 */
  uint64_t z = (*st += 0x9e3779b97f4a7c15ULL);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}
static int rng_below(uint64_t *st, int n) { return (int)(rng_next(st) % (uint64_t)n); }

/* Guided proposals (FAST only). With v_min, v_max the right singular
 * vectors of A for μ_r and μ_1 (eigenvectors of AᵀA, or Aᵀw/‖Aᵀw‖ from
 * those of AAᵀ when m < d), moving block B in or out changes
 * log κ_λ² to first order by ±(‖B v_max‖²/(μ_1+λ²) - ‖B v_min‖²/(μ_r+λ²)).
 * gain() is the decrease; the best T unselected candidates (largest gain to
 * add) and the T selected samples cheapest to drop are proposed first. */
#define GUIDE_T 8
typedef struct guide {
  int in[GUIDE_T], out[GUIDE_T]; /* candidate ids, positions in idx */
  int n_in, n_out;
  char tried[GUIDE_T][GUIDE_T];
  int left;                      /* untried pairs */
  double *vmin, *vmax, *pmin, *pmax; /* d, d, n_rows, n_rows */
} guide_t;

static double block_gain(const sel_t *s, const guide_t *g, int c, double lmin, double lmax)
{
  double a = 0, b = 0;
  for (int r = 0; r < s->n_cam; r++) {
    double x = g->pmin[(size_t)c * s->n_cam + r], y = g->pmax[(size_t)c * s->n_cam + r];
    a += x * x;
    b += y * y;
  }
  return a / lmin - b / lmax;
}

static int guide_refresh(sel_t *s, guide_t *g, const int *idx, const char *used, int n_s,
                         double lambda)
{
  int d = s->d, m = n_s * s->n_cam;
  int n = gram(s, idx, n_s);
  memcpy(s->T, s->G, sizeof(double) * n * n);
  if (LAPACKE_dsyevd(LAPACK_ROW_MAJOR, 'V', 'U', n, s->T, n, s->ev))
    return -1;
  double l2 = lambda * lambda;
  double lmin = (s->ev[0] > 0 ? s->ev[0] : 0) + l2, lmax = (s->ev[n - 1] > 0 ? s->ev[n - 1] : 0) + l2;
  if (!(lmin > 0))
    lmin = 1e-300;
  if (m >= d) {
    for (int k = 0; k < d; k++) {
      g->vmin[k] = s->T[(size_t)k * n];
      g->vmax[k] = s->T[(size_t)k * n + n - 1];
    }
  } else {
    /* v = Aᵀ w / ‖Aᵀ w‖ (s->A holds the selection's rows after gram) */
    double *w = malloc(sizeof(double) * 2 * m);
    if (!w)
      return -1;
    for (int i = 0; i < m; i++) {
      w[i] = s->T[(size_t)i * n];
      w[m + i] = s->T[(size_t)i * n + n - 1];
    }
    cblas_dgemv(CblasRowMajor, CblasTrans, m, d, 1.0, s->A, d, w, 1, 0.0, g->vmin, 1);
    cblas_dgemv(CblasRowMajor, CblasTrans, m, d, 1.0, s->A, d, w + m, 1, 0.0, g->vmax, 1);
    free(w);
    double a = cblas_dnrm2(d, g->vmin, 1), b = cblas_dnrm2(d, g->vmax, 1);
    if (a > 0)
      cblas_dscal(d, 1 / a, g->vmin, 1);
    if (b > 0)
      cblas_dscal(d, 1 / b, g->vmax, 1);
  }
  int nrow = s->n_cand * s->n_cam;
  cblas_dgemv(CblasRowMajor, CblasNoTrans, nrow, d, 1.0, s->C, d, g->vmin, 1, 0.0, g->pmin, 1);
  cblas_dgemv(CblasRowMajor, CblasNoTrans, nrow, d, 1.0, s->C, d, g->vmax, 1, 0.0, g->pmax, 1);
  double gin[GUIDE_T], gout[GUIDE_T];
  g->n_in = g->n_out = 0;
  for (int c = 0; c < s->n_cand; c++) {
    if (used[c])
      continue;
    double v = block_gain(s, g, c, lmin, lmax);
    /* a full list drops v unless it beats the last; filling the last free
     * slot must not compare against it (it was read unset, and a skip left
     * g->in[GUIDE_T - 1] unset for the exchange to use) */
    if (g->n_in == GUIDE_T && v <= gin[GUIDE_T - 1])
      continue;
    int k = g->n_in < GUIDE_T ? g->n_in++ : GUIDE_T - 1;
    while (k > 0 && gin[k - 1] < v) {
      gin[k] = gin[k - 1];
      g->in[k] = g->in[k - 1];
      k--;
    }
    gin[k] = v;
    g->in[k] = c;
  }
  for (int i = 0; i < n_s; i++) {
    double v = block_gain(s, g, idx[i], lmin, lmax); /* loss when dropped */
    if (g->n_out == GUIDE_T && v >= gout[GUIDE_T - 1])
      continue;
    int k = g->n_out < GUIDE_T ? g->n_out++ : GUIDE_T - 1;
    while (k > 0 && gout[k - 1] > v) {
      gout[k] = gout[k - 1];
      g->out[k] = g->out[k - 1];
      k--;
    }
    gout[k] = v;
    g->out[k] = i;
  }
  memset(g->tried, 0, sizeof g->tried);
  g->left = g->n_in * g->n_out;
  return 0;
}

/* The exchange from idx (n_s distinct candidates, used[] marks them). kap:
 * κ_λ of idx on entry, of the result on return. guided (FAST): every other
 * trial is an untried guided pair while any is left; the others are the
 * paper's uniform random pairs, so the search can still leave a state the
 * first-order guide misjudges. */
static void exchange(sel_t *s, int *idx, char *used, int n_s, double lambda, double t_end,
                     long max_trials, long max_stall, uint64_t *rng, double *kap,
                     btf_select_stats_t *st, int guided)
{
  int m = n_s * s->n_cam, d = s->d;
  if (s->n_free == n_s) {
    st->converged = 1;
    return;
  }
  size_t blk = (size_t)s->n_cam * d;
  int full = m >= d;
  guide_t g = {0};
  if (guided) {
    size_t nrow = (size_t)s->n_cand * s->n_cam;
    g.vmin = malloc(sizeof(double) * d);
    g.vmax = malloc(sizeof(double) * d);
    g.pmin = malloc(sizeof(double) * nrow);
    g.pmax = malloc(sizeof(double) * nrow);
    if (!g.vmin || !g.vmax || !g.pmin || !g.pmax || guide_refresh(s, &g, idx, used, n_s, lambda))
      guided = 0;
  }
  if (full)
    gram(s, idx, n_s); /* G holds the current AᵀA */
  long stall = 0;
  while (1) {
    if (t_end > 0 && btf_now_s() >= t_end) {
      st->timed_out = 1;
      break;
    }
    if (max_trials > 0 && st->trials >= max_trials)
      break;
    if (stall >= max_stall) {
      st->converged = 1;
      break;
    }
    int i, j;
    if (guided && g.left > 0 && (st->trials & 1) == 0) {
      int a, b;
      do {
        a = rng_below(rng, g.n_out);
        b = rng_below(rng, g.n_in);
      } while (g.tried[a][b]);
      g.tried[a][b] = 1;
      g.left--;
      i = g.out[a];
      j = g.in[b];
    } else {
      i = rng_below(rng, n_s);
      do
        j = rng_below(rng, s->n_cand);
      while (used[j]);
    }
    int old = idx[i];
    double k2;
    st->trials++;
    if (full) {
      memcpy(s->T, s->G, sizeof(double) * d * d);
      cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, s->n_cam, -1.0,
                  s->C + (size_t)old * blk, d, 1.0, s->T, d);
      cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, s->n_cam, 1.0,
                  s->C + (size_t)j * blk, d, 1.0, s->T, d);
      k2 = kappa_eig(s->T, d, s->ev, lambda, NULL);
    } else {
      idx[i] = j;
      k2 = kappa_sel(s, idx, n_s, lambda, NULL);
      idx[i] = old;
    }
    if (k2 < *kap) {
      idx[i] = j;
      used[old] = 0;
      used[j] = 1;
      *kap = k2;
      st->accepted++;
      stall = 0;
      if (guided && guide_refresh(s, &g, idx, used, n_s, lambda))
        guided = 0;
      if (full)
        gram(s, idx, n_s); /* rebuild rather than accumulate rounding */
    } else {
      stall++;
    }
  }
  free(g.vmin), free(g.vmax), free(g.pmin), free(g.pmax);
}

/* Small dense Cholesky (lower, in place, row-major n x n); 0 if PD. */
static int chol_small(double *a, int n)
{
  for (int j = 0; j < n; j++) {
    double s = a[j * n + j];
    for (int k = 0; k < j; k++)
      s -= a[j * n + k] * a[j * n + k];
    if (!(s > 0))
      return -1;
    double l = sqrt(s);
    a[j * n + j] = l;
    for (int i = j + 1; i < n; i++) {
      double t = a[i * n + j];
      for (int k = 0; k < j; k++)
        t -= a[i * n + k] * a[j * n + k];
      a[i * n + j] = t / l;
    }
  }
  return 0;
}

/* colw (d, NULL: ones): the A gain weighs column k of M⁻¹ by colw_k², i.e.
 * the criterion is trace(diag(colw²) M⁻¹) (BTF_GREEDY_BAYES: colw = sigma) */
static int greedy(sel_t *s, int *idx, char *used, int n_s, double lam_g, int aopt,
                  const float *colw, btf_error_t *err)
{
  int nc = s->n_cam, d = s->d, N = s->n_cand;
  size_t nrow = (size_t)N * nc, blk = (size_t)nc * d;
  double *K = btf_alloc(sizeof(double) * (size_t)N * nc * nc);
  double *X = btf_alloc(sizeof(double) * nrow * nc);
  double *M = btf_alloc(sizeof(double) * (size_t)d * d);
  double *Mf = btf_alloc(sizeof(double) * (size_t)d * d);
  double *W = btf_alloc(sizeof(double) * (size_t)d * nc);
  double *Sb = malloc(sizeof(double) * nc * nc), *tmp = malloc(sizeof(double) * nc * nc);
  double *Z = aopt ? btf_alloc(sizeof(double) * nrow * d) : NULL; /* C M⁻¹ */
  double *Q = malloc(sizeof(double) * blk);
  int rc = 0;
  if (!K || !X || !M || !Mf || !W || !Sb || !tmp || !Q || (aopt && !Z)) {
    rc = btf_error_set(err, BTF_ENOMEM, "select: greedy work (%zu x %d)", nrow, nc);
    goto out;
  }
  double l2 = lam_g * lam_g;
  /* K_c = C_c C_cᵀ / λ² (M = λ² I) */
  for (int c = 0; c < N; c++)
    cblas_dsyrk(CblasRowMajor, CblasUpper, CblasNoTrans, nc, d, 1.0 / l2,
                s->C + (size_t)c * blk, d, 0.0, K + (size_t)c * nc * nc, nc);
  for (int c = 0; c < N; c++) /* fill the lower triangle */
    for (int a = 0; a < nc; a++)
      for (int b = 0; b < a; b++)
        K[(size_t)c * nc * nc + a * nc + b] = K[(size_t)c * nc * nc + b * nc + a];
  memset(M, 0, sizeof(double) * d * d);
  for (int k = 0; k < d; k++)
    M[k * d + k] = l2;
  if (aopt)
    for (size_t i = 0; i < nrow * d; i++)
      Z[i] = s->C[i] / l2;
  for (int t = 0; t < n_s; t++) {
    if (aopt && t > 0 && t % 16 == 0) {
      /* exact refresh of Z = C M⁻¹ and K_c = C_c Z_cᵀ against Woodbury drift:
       * M = RᵀR (upper), Z = C R⁻¹ R⁻ᵀ by two triangular solves */
      memcpy(Mf, M, sizeof(double) * d * d);
      if (LAPACKE_dpotrf(LAPACK_ROW_MAJOR, 'U', d, Mf, d)) {
        rc = btf_error_set(err, BTF_ENUMERIC, "select: information matrix lost definiteness at step %d", t);
        goto out;
      }
      memcpy(Z, s->C, sizeof(double) * nrow * d);
      cblas_dtrsm(CblasRowMajor, CblasRight, CblasUpper, CblasNoTrans, CblasNonUnit, (int)nrow, d,
                  1.0, Mf, d, Z, d);
      cblas_dtrsm(CblasRowMajor, CblasRight, CblasUpper, CblasTrans, CblasNonUnit, (int)nrow, d,
                  1.0, Mf, d, Z, d);
      for (int c = 0; c < N; c++)
        if (!used[c])
          cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasTrans, nc, nc, d, 1.0, s->C + (size_t)c * blk,
                      d, Z + (size_t)c * blk, d, 0.0, K + (size_t)c * nc * nc, nc);
    }
    int best = -1;
    double bs = -INFINITY;
    for (int c = 0; c < N; c++) {
      if (used[c])
        continue;
      memcpy(tmp, K + (size_t)c * nc * nc, sizeof(double) * nc * nc);
      for (int a = 0; a < nc; a++)
        tmp[a * nc + a] += 1.0;
      double sc = 0;
      if (chol_small(tmp, nc)) {
        sc = -INFINITY; /* rounding made I + K_c indefinite: no gain */
      } else if (!aopt) {
        for (int a = 0; a < nc; a++)
          sc += 2 * log(tmp[a * nc + a]);
      } else {
        /* trace(M⁻¹) - trace(M'⁻¹) = ‖L_c⁻¹ Z_c‖_F², L_c L_cᵀ = I + K_c */
        memcpy(Q, Z + (size_t)c * blk, sizeof(double) * blk);
        for (int a = 0; a < nc; a++) {
          double *qa = Q + (size_t)a * d;
          for (int b = 0; b < a; b++) {
            double l = tmp[a * nc + b];
            const double *qb = Q + (size_t)b * d;
            for (int k = 0; k < d; k++)
              qa[k] -= l * qb[k];
          }
          double inv = 1.0 / tmp[a * nc + a], ss = 0;
          for (int k = 0; k < d; k++) {
            qa[k] *= inv;
            const double w = colw ? (double)colw[k] : 1.0;
            ss += qa[k] * qa[k] * w * w;
          }
          sc += ss;
        }
      }
      if (sc > bs || best < 0) {
        bs = sc;
        best = c;
      }
    }
    idx[t] = best;
    used[best] = 1;
    if (t == n_s - 1)
      break;
    const double *B = s->C + (size_t)best * blk;
    /* W = M⁻¹ Bᵀ by Cholesky of M */
    memcpy(Mf, M, sizeof(double) * d * d);
    if (LAPACKE_dpotrf(LAPACK_ROW_MAJOR, 'U', d, Mf, d)) {
      rc = btf_error_set(err, BTF_ENUMERIC, "select: information matrix lost definiteness at step %d", t);
      goto out;
    }
    for (int k = 0; k < d; k++)
      for (int a = 0; a < nc; a++)
        W[k * nc + a] = B[(size_t)a * d + k];
    LAPACKE_dpotrs(LAPACK_ROW_MAJOR, 'U', d, nc, Mf, d, W, nc);
    /* X = C W : rows of every candidate against B */
    cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, (int)nrow, nc, d, 1.0, s->C, d, W, nc,
                0.0, X, nc);
    /* S_B = I + B W = R Rᵀ; Y = X R⁻ᵀ */
    for (int a = 0; a < nc; a++)
      for (int b = 0; b < nc; b++)
        Sb[a * nc + b] = X[((size_t)best * nc + a) * nc + b] + (a == b);
    for (int a = 0; a < nc; a++) /* symmetrise against rounding */
      for (int b = 0; b < a; b++)
        Sb[a * nc + b] = Sb[b * nc + a] = 0.5 * (Sb[a * nc + b] + Sb[b * nc + a]);
    if (chol_small(Sb, nc)) {
      rc = btf_error_set(err, BTF_ENUMERIC, "select: I + B M⁻¹Bᵀ not definite at step %d", t);
      goto out;
    }
    for (int a = 0; a < nc; a++)
      for (int b = a + 1; b < nc; b++)
        Sb[a * nc + b] = 0;
    cblas_dtrsm(CblasRowMajor, CblasRight, CblasLower, CblasTrans, CblasNonUnit, (int)nrow, nc,
                1.0, Sb, nc, X, nc);
    if (aopt) {
      /* Z -= Y (R⁻¹ Wᵀ): M'⁻¹ = M⁻¹ - W S⁻¹ Wᵀ */
      for (int a = 0; a < nc; a++)
        for (int k = 0; k < d; k++)
          Q[(size_t)a * d + k] = W[k * nc + a];
      cblas_dtrsm(CblasRowMajor, CblasLeft, CblasLower, CblasNoTrans, CblasNonUnit, nc, d, 1.0, Sb,
                  nc, Q, d);
      cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, (int)nrow, d, nc, -1.0, X, nc, Q, d,
                  1.0, Z, d);
    }
    for (int c = 0; c < N; c++) {
      if (used[c])
        continue;
      const double *Yc = X + (size_t)c * nc * nc;
      double *Kc = K + (size_t)c * nc * nc;
      cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasTrans, nc, nc, nc, -1.0, Yc, nc, Yc, nc, 1.0,
                  Kc, nc);
    }
    cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, nc, 1.0, B, d, 1.0, M, d);
    for (int a = 0; a < d; a++) /* dpotrf reads the upper triangle only */
      for (int b = 0; b < a; b++)
        M[a * d + b] = 0;
  }
out:
  btf_free(K), btf_free(X), btf_free(M), btf_free(Mf), btf_free(W), btf_free(Z);
  free(Sb), free(tmp), free(Q);
  return rc;
}

static int cmp_int(const void *a, const void *b)
{
  int x = *(const int *)a, y = *(const int *)b;
  return (x > y) - (x < y);
}

int btf_select(const btf_rig_t *rig, const float *U, const float *sigma, int d,
               const btf_code_t *code, int n_s, const btf_select_opts_t *o,
               btf_sample_t *out, double *kappa_out, btf_error_t *err)
{
  double t0 = btf_now_s();
  btf_select_opts_t def;
  if (!o) {
    btf_select_opts_default(&def);
    o = &def;
  }
  if (!out)
    return btf_error_set(err, BTF_EINVAL, "select: NULL output");
  int rc = check_args(rig, U, sigma, d, code, n_s, err);
  if (rc)
    return rc;
  if (o->method != BTF_SELECT_EXCHANGE && o->method != BTF_SELECT_FAST)
    return btf_error_set(err, BTF_EINVAL, "select: unknown method %d", o->method);
  if (!isfinite(o->lambda) || (o->lambda < 0 && !(o->lambda_rel > 0)))
    return btf_error_set(err, BTF_EINVAL, "select: lambda %g / lambda_rel %g invalid",
                         o->lambda, o->lambda_rel);
  if (o->greedy != BTF_GREEDY_A && o->greedy != BTF_GREEDY_D && o->greedy != BTF_GREEDY_BAYES)
    return btf_error_set(err, BTF_EINVAL, "select: unknown greedy criterion %d", o->greedy);
  if (o->greedy == BTF_GREEDY_BAYES && o->method != BTF_SELECT_FAST)
    return btf_error_set(err, BTF_EINVAL, "select: the Bayesian design is the fast method's "
                         "greedy (the exchange optimises kappa)");
  if (o->greedy == BTF_GREEDY_BAYES && !(o->lambda > 0))
    return btf_error_set(err, BTF_EINVAL, "select: the Bayesian design needs lambda = noise x "
                         "sqrt(prior_n) > 0, not %g", o->lambda);
  if (o->lv_gain)
    for (int i = 0; i < btf_rig_n_lv(rig); i++)
      if (!(o->lv_gain[i] > 0) || !isfinite(o->lv_gain[i]))
        return btf_error_set(err, BTF_EINVAL, "select: lv_gain[%d] = %g must be > 0 and finite",
                             i, (double)o->lv_gain[i]);
  sel_t s;
  rc = sel_build(&s, rig, U, sigma, d, code, n_s * rig->n_cam, o->lv_gain, err);
  if (rc)
    return rc;
  double t_end = o->time_limit_s > 0 ? t0 + o->time_limit_s : 0;
  double lam_auto = auto_lambda(&s, n_s, o->lambda_rel > 0 ? o->lambda_rel : 1e-3);
  double lambda = o->lambda >= 0 ? o->lambda : lam_auto;
  btf_select_stats_t st = {0};
  st.lambda = lambda;
  int *idx = malloc(sizeof(int) * n_s);
  char *used = calloc(s.n_cand, 1);
  if (!idx || !used) {
    rc = btf_error_set(err, BTF_ENOMEM, "select: %d candidates", s.n_cand);
    goto out;
  }
  /* Excluded rotations: their candidates are marked used from the start
   * and never enter idx, so no phase (greedy, random start, exchange)
   * picks them. */
  s.n_free = s.n_cand;
  if (o->rot_allowed) {
    s.n_free = 0;
    for (int c = 0; c < s.n_cand; c++) {
      used[c] = !o->rot_allowed[c / s.n_pat];
      s.n_free += !used[c];
    }
    if (s.n_free < n_s) {
      rc = btf_error_set(err, s.n_free ? BTF_ERANGE : BTF_EINVAL,
                         "select: %d samples asked, %d candidates at the allowed rotations",
                         n_s, s.n_free);
      goto out;
    }
  }
  if (s.frob2 == 0) {
    rc = btf_error_set(err, BTF_ENUMERIC, "select: every candidate row is zero (basis or sigma all zero)");
    goto out;
  }
  uint64_t rng = o->seed ^ 0x5851f42d4c957f2dULL;
  if (o->method == BTF_SELECT_FAST) {
    rc = greedy(&s, idx, used, n_s, lambda > 0 ? lambda : lam_auto, o->greedy != BTF_GREEDY_D,
                o->greedy == BTF_GREEDY_BAYES ? sigma : NULL, err);
    if (rc)
      goto out;
  } else {
    int *perm = malloc(sizeof(int) * s.n_cand);
    if (!perm) {
      rc = btf_error_set(err, BTF_ENOMEM, "select: %d candidates", s.n_cand);
      goto out;
    }
    int nf = 0;
    for (int c = 0; c < s.n_cand; c++)
      if (!used[c]) perm[nf++] = c;
    for (int i = 0; i < n_s; i++) {
      int j = i + rng_below(&rng, nf - i);
      int tmp = perm[i];
      perm[i] = perm[j];
      perm[j] = tmp;
      idx[i] = perm[i];
      used[perm[i]] = 1;
    }
    free(perm);
  }
  st.time_greedy_s = btf_now_s() - t0;
  double kap = kappa_sel(&s, idx, n_s, lambda, NULL);
  st.kappa_greedy = kap;
  long swaps = (long)n_s * (s.n_free - n_s);
  long max_stall = o->max_stall > 0 ? o->max_stall : (swaps < 5000 ? swaps : 5000);
  if (o->method != BTF_SELECT_FAST || o->greedy != BTF_GREEDY_BAYES)
    exchange(&s, idx, used, n_s, lambda, t_end, o->max_trials, max_stall, &rng, &kap, &st,
             o->method == BTF_SELECT_FAST);
  qsort(idx, n_s, sizeof(int), cmp_int);
  kap = kappa_sel(&s, idx, n_s, lambda, &st.kappa_plain);
  if (!isfinite(kap) && !(kap > 0)) {
    rc = btf_error_set(err, BTF_ENUMERIC, "select: eigenvalue solver failed");
    goto out;
  }
  for (int i = 0; i < n_s; i++) {
    out[i].rot = idx[i] / s.n_pat;
    out[i].pat = idx[i] % s.n_pat;
  }
  st.kappa = kap;
  st.time_s = btf_now_s() - t0;
  if (kappa_out)
    *kappa_out = kap;
  if (o->stats)
    *o->stats = st;
out:
  free(idx);
  free(used);
  sel_free(&s);
  return rc;
}

static int samples_idx(const btf_rig_t *rig, const btf_code_t *code, const btf_sample_t *smp,
                       int n_s, int *idx, btf_error_t *err)
{
  for (int i = 0; i < n_s; i++) {
    if (smp[i].rot < 0 || smp[i].rot >= rig->n_rot || smp[i].pat < 0 || smp[i].pat >= code->n_pat)
      return btf_error_set(err, BTF_ERANGE, "select: sample %d (rot %d, pattern %d) out of range",
                           i, smp[i].rot, smp[i].pat);
    idx[i] = smp[i].rot * code->n_pat + smp[i].pat;
  }
  return 0;
}

int btf_select_kappa(const btf_rig_t *rig, const float *U, const float *sigma, int d,
                     const btf_code_t *code, const btf_sample_t *smp, int n_s,
                     double lambda, double *kappa, double *kappa_plain, btf_error_t *err)
{
  if (!smp || !kappa)
    return btf_error_set(err, BTF_EINVAL, "select kappa: NULL samples or output");
  int rc = check_args(rig, U, sigma, d, code, 1, err);
  if (rc)
    return rc;
  if (n_s < 1)
    return btf_error_set(err, BTF_ERANGE, "select kappa: n_s %d < 1", n_s);
  if (!isfinite(lambda))
    return btf_error_set(err, BTF_EINVAL, "select kappa: lambda %g", lambda);
  int *idx = malloc(sizeof(int) * n_s);
  if (!idx)
    return btf_error_set(err, BTF_ENOMEM, "select kappa: %d samples", n_s);
  rc = samples_idx(rig, code, smp, n_s, idx, err);
  if (rc) {
    free(idx);
    return rc;
  }
  sel_t s;
  rc = sel_build(&s, rig, U, sigma, d, code, n_s * rig->n_cam, NULL, err);
  if (rc) {
    free(idx);
    return rc;
  }
  if (lambda < 0)
    lambda = auto_lambda(&s, n_s, 1e-3);
  double pl;
  *kappa = kappa_sel(&s, idx, n_s, lambda, &pl);
  if (kappa_plain)
    *kappa_plain = pl;
  if (isnan(*kappa))
    rc = btf_error_set(err, BTF_ENUMERIC, "select kappa: eigenvalue solver failed");
  free(idx);
  sel_free(&s);
  return rc;
}

int btf_select_rows(const btf_rig_t *rig, const float *U, const float *sigma, int d,
                    const btf_code_t *code, const btf_sample_t *smp, int n_s,
                    double *A, btf_error_t *err)
{
  if (!smp || !A)
    return btf_error_set(err, BTF_EINVAL, "select rows: NULL samples or output");
  int rc = check_args(rig, U, sigma, d, code, 1, err);
  if (rc)
    return rc;
  for (int i = 0; i < n_s; i++) {
    if (smp[i].rot < 0 || smp[i].rot >= rig->n_rot || smp[i].pat < 0 || smp[i].pat >= code->n_pat)
      return btf_error_set(err, BTF_ERANGE, "select rows: sample %d out of range", i);
    const float *p = code->P + (size_t)smp[i].pat * code->n_led;
    for (int cam = 0; cam < rig->n_cam; cam++) {
      double *row = A + ((size_t)i * rig->n_cam + cam) * d;
      memset(row, 0, sizeof(double) * d);
      for (int l = 0; l < rig->n_led; l++) {
        if (p[l] == 0.0f)
          continue;
        const float *u = U + (size_t)btf_rig_lv(rig, smp[i].rot, cam, l) * d;
        for (int k = 0; k < d; k++)
          row[k] += (double)p[l] * u[k];
      }
      if (sigma)
        for (int k = 0; k < d; k++)
          row[k] *= sigma[k];
    }
  }
  return 0;
}

/* Relative-metric selection (see patterns.h). The brightness predictor is
 * the basis's first column: in the relative metric the leading singular
 * vector is the class's mean shape (at `small` leather, log |U[:,0]| against
 * the log mean training row: correlation 0.987), so no training data is
 * needed at planning time. Rows are scaled by b_l^-power with b_l floored at
 * 1e-3 of its median, so no row is blown up by more than 1e3^power. */
int btf_select_relative_basis(const float *U, int n_lv, int d, double power, float *U_out,
                              btf_error_t *err)
{
  if (!U || !U_out || n_lv <= 0 || d <= 0 || !(power >= 0) || !(power <= 4))
    return btf_error_set(err, BTF_EINVAL,
                         "select relative basis: bad arguments (n_lv %d, d %d, power %g)",
                         n_lv, d, power);
  float *b = malloc(sizeof(float) * n_lv);
  if (!b)
    return btf_error_set(err, BTF_ENOMEM, "select relative basis: out of memory");
  for (int l = 0; l < n_lv; l++) {
    float v = U[(size_t)l * d];
    if (!isfinite(v)) {
      free(b);
      return btf_error_set(err, BTF_ENUMERIC, "select relative basis: U[%d][0] = %g", l, v);
    }
    b[l] = fabsf(v);
  }
  double med = btf_median_inplace_f(b, (size_t)n_lv);
  double fl = 1e-3 * med;
  if (!(fl > 0)) {
    free(b);
    return btf_error_set(err, BTF_ENUMERIC,
                         "select relative basis: the basis's first column is zero on at "
                         "least half of the rows (no brightness to scale by)");
  }
  for (int l = 0; l < n_lv; l++) {
    double v = fabs((double)U[(size_t)l * d]);
    double s = pow(v > fl ? v : fl, -power);
    for (int k = 0; k < d; k++)
      U_out[(size_t)l * d + k] = (float)(s * U[(size_t)l * d + k]);
  }
  free(b);
  return 0;
}
