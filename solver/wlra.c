/* wlra.c — relative-L2 weighted low-rank approximation (paper Eq. 4-5).
 *
 * Model: minimise ||W o (U V - D)||_F over U (m x c), V (c x n), with
 *   W = 1 / max(D, eps),  eps = floor_rel * median(D)   (floor_rel 1e-3),
 * W = 0 where D is NaN/Inf (only with mask_nonfinite; else BTF_ENUMERIC).
 * The reported objective is RMS over the weighted (finite) entries of
 * W o (UV - D): the mean relative error of DESIGN §1.
 * Floor fallbacks: if median(D) <= 0 (mostly zero/negative data) eps =
 * floor_rel * max|D|; if D is all zero, eps = 1 (nothing to fit, V = 0).
 * Internally D is read in units of eps/floor_rel (wlra-private.h), so every
 * weight is <= 1/floor_rel and float32 cannot overflow whatever D's units.
 *
 * Rank: c > min(m, n) is clamped to min(m, n) (logged; result.c says so),
 * since more columns cannot lower the objective and make every solve
 * singular.
 *
 * REFERENCE (the paper's seed, kept exact): U uniform in (-1/2, 1/2) from a
 * splitmix64 stream of opts.seed (53-bit mantissa, open interval); V = 0 at
 * iteration 0. A sweep = V-step then U-step, each an exact weighted least
 * squares per column / per row in float64, solved by Householder QR (dgels)
 * of diag(w) U, never by normal equations. If QR shows rank deficiency
 * (min |R_kk| < 1e-12 max |R_kk|) that system is re-solved by dgelsy
 * (pivoted QR, rcond 1e-12): the minimum-norm solution. Exactly max_iter
 * sweeps; tol_rel is ignored. Cost per sweep 4 m n c^2 flops in
 * BLAS-2-heavy small QRs.
 *
 * FAST: same alternation, same weights, same exact per-column optimum, but
 *  - Grams batched: G = (W o W)^T KR(U) with KR the row-wise Kronecker
 *    (symmetric half, p = c(c+1)/2), one SGEMM per block: 2 m n p flops per
 *    half-sweep instead of 2 m n c^2 in tiny QRs; RHS (W o W o D)^T U.
 *  - float32 GEMM: each Gram entry is a sum of nonnegative weights times
 *    u_a u_b, so its float32 error is bounded by ~sqrt(K) eps32
 *    sqrt(G_aa G_bb): small relative to the Jacobi-scaled matrix. Each
 *    system is Jacobi-scaled, Cholesky-factored in float64 and its rcond
 *    estimated (Hager, as dpocon), 8 systems side by side (lane-minor
 *    arrays, so the c = 32 loops vectorise across systems). Rule: rcond
 *    < 1e-6 (TAU32) -> that column's Gram and RHS are rebuilt in float64
 *    and solved again (V-step: all such columns of the step at once, one
 *    DGEMM of float64 weights against float64 Khatri-Rao rows per row
 *    block; U-step: a dsyrk of diag(w) V^T per row); a float64
 *    system with rcond < 1e-12 (TAU64) or a failed Cholesky gets a ridge
 *    delta*I on the scaled matrix, delta = 1e-10, x100 until it passes:
 *    the ridge limit of the minimum-norm solution (rank-deficient data).
 *    A coefficient whose weighted column is exactly zero is set to 0.
 *  - rebalancing, which does not change U V: QR of U after each U-step and
 *    LQ of V after each V-step keep the Grams as well conditioned as the
 *    weights allow (fewer float64 rebuilds).
 *  - initialisation: closed-form rank-one weight approximation
 *    W ~ a b^T (two-way additive fit of ln W, exact for rank-one D), for
 *    which the weighted problem is the plain truncated SVD of
 *    diag(a) D diag(b); computed by a randomised range finder (c+8
 *    columns, 2 power iterations, float32 SGEMM streamed over row blocks,
 *    float64 QR/SVD of the thin factors).
 *  - stop when the objective's relative decrease falls below tol_rel.
 * Output for both: U = Q (QR of U), SVD of R V = P S Z^T -> U <- Q P,
 * V <- S Z^T, sigma = S descending: orthonormal U, orthogonal rows of V.
 *
 * Blocks and memory (floats of 4 bytes unless said; D itself not counted):
 *   V-step: KR(U) cached whole if m p <= 2^26 (256 MB) else 1024 x p per
 *     row block; Gram block 512 x p; Q, Q o D blocks 2 x 1024 x 512.
 *   U-step: KR(V^T) cached if n p <= 2^26 else 1024 x p; Gram block 512 x p.
 *   U, V in float64: 8 (m + n) c bytes; float copies 4 (m + n) c.
 *   Rebuilds: V-step float64 KR block (<= 1024 rows) x p, Gram (<= 256
 *     columns) x p, weights 2 x 1024 x 256, each at most 32 MB (127 x p
 *     at c = 256); U-step a float64 2 x n x c scratch per row block.
 * paper (m 26136, n 49152, c 256, p 32896): KR block 135 MB, Gram 67 MB,
 *   U/V 0.23 GB, so ~0.5 GB beside the 5.1 GB of D; 2 m n p = 8.5e13 flop
 *   per half-sweep, 1.7e14 per sweep.
 * DESIGN §7: the V-step is local to a column (texel) block; the U-step's
 * column sums are the reductions (btf_wlra__ustep_accum, then _solve).
 *
 * Measurements (what each choice above was worth, and what was not kept):
 * docs/perf/wlra.md; bench/wlra.c reproduces them.
 */
#include "solver/wlra-private.h"

#include <cblas.h>
#include <lapacke.h>
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define VB_ROWS 1024  /* V-step: rows per GEMM (K dimension) */
#define VB_COLS 512   /* V-step: columns per Gram block */
#define UB_ROWS 512   /* U-step: rows per Gram block */
#define UB_COLS 1024  /* U-step: columns per GEMM (K dimension) */
#define KR_CACHE_FLOATS ((size_t)1 << 26)

/* ---- PRNG: splitmix64 (Steele, Lea, Flood 2014) ------------------------- */
static uint64_t sm64(uint64_t *s)
{
  uint64_t z = (*s += 0x9e3779b97f4a7c15ULL);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}
/* Uniform in the open interval (-1/2, 1/2). */
static double sm64_centred(uint64_t *s)
{
  return ((double)(sm64(s) >> 11) + 0.5) * 0x1.0p-53 - 0.5;
}

void btf_wlra_opts_default(btf_wlra_opts_t *o)
{
  memset(o, 0, sizeof *o);
  o->method = BTF_WLRA_FAST;
  o->rank = 32;
  o->max_iter = 15;
  o->tol_rel = 1e-4;
  o->floor_rel = 1e-3;
  o->seed = 1;
}

void btf_wlra_opts_product(btf_wlra_opts_t *o)
{
  btf_wlra_opts_default(o);
  btf_robust_opts_default(&o->robust);
  o->robust_every = 3;
}

void btf_wlra_result_free(btf_wlra_result_t *r)
{
  if (!r)
    return;
  btf_free(r->U);
  btf_free(r->V);
  btf_free(r->sigma);
  memset(r, 0, sizeof *r);
}

/* ---- median ------------------------------------------------------------- */

double btf_wlra__median(const float *x, size_t n)
{
  size_t stride = 1;
  if (n > ((size_t)1 << 25))
    stride = n >> 24;
  size_t cap = n / stride + 1, k = 0;
  float *buf = malloc(cap * sizeof *buf);
  if (!buf)
    return NAN;
  for (size_t i = 0; i < n; i += stride)
    if (isfinite(x[i]))
      buf[k++] = x[i];
  double med = NAN;
  if (k) {
    float hiv = btf_kth_f(buf, k, k / 2);
    if (k % 2) {
      med = hiv;
    } else {
      float lov = buf[0]; /* max of the lower half */
      for (size_t i = 1; i < k / 2; i++)
        if (buf[i] > lov) lov = buf[i];
      med = 0.5 * ((double)lov + hiv);
    }
  }
  free(buf);
  return med;
}

/* ---- weights of a block ------------------------------------------------- */
/* Q = w^2, QD = w^2 d^ for rows [i0, i0+nr) x cols [j0, j0+nc), nr x nc
 * row-major. float32: w <= 1/floor_hat, w^2 d^ <= 1/floor_hat. */
static void fill_q(const btf_wlra__prob_t *P, int i0, int nr, int j0, int nc,
                   float *Q, float *QD)
{
  const float inv = (float)P->inv_scale, fl = (float)P->floor_hat;
  for (int r = 0; r < nr; r++) {
    const float *d = P->D + (size_t)(i0 + r) * P->ldd + j0;
    const float *sv = P->S ? P->S + (size_t)(i0 + r) * P->ldd + j0 : d;
    float *q = Q + (size_t)r * nc, *qd = QD + (size_t)r * nc;
    /* Branch-free so that it vectorises: NaN and +-Inf (all exponent bits
     * set) get weight 0 through an integer mask (GCC 12 keeps a float
     * select on |x| <= FLT_MAX as a branch and the loop scalar). */
    for (int j = 0; j < nc; j++) {
      float x = d[j], dh = x * inv, sh = sv[j] * inv;
      uint32_t u;
      memcpy(&u, &x, sizeof u);
      const uint32_t keep = (u & 0x7f800000u) != 0x7f800000u ? 0xffffffffu : 0u;
      float w = 1.f / (sh > fl ? sh : fl); /* s = +Inf: w = 0 */
      float a = w * w, b = w * w * dh;
      uint32_t ab, bb;
      memcpy(&ab, &a, sizeof ab);
      memcpy(&bb, &b, sizeof bb);
      ab &= keep;
      bb &= keep;
      memcpy(q + j, &ab, sizeof ab);
      memcpy(qd + j, &bb, sizeof bb);
    }
  }
}

/* w^ and d^ of entry (i, j) in float64; 0 weight for a non-finite d (or an
 * infinite scale). */
static inline void entry_wd(const btf_wlra__prob_t *P, size_t i, size_t j, double *w,
                            double *dh)
{
  const float x = P->D[i * P->ldd + j];
  if (!isfinite(x)) {
    *w = 0;
    *dh = 0;
    return;
  }
  *dh = (double)x * P->inv_scale;
  const double sh = P->S ? (double)P->S[i * P->ldd + j] * P->inv_scale : *dh;
  *w = 1.0 / fmax(sh, P->floor_hat);
}

/* Khatri-Rao rows: kr[r] = upper triangle of f_r f_r^T. */
static void build_kr(const float *F, int nr, int c, float *kr)
{
  size_t p = btf_wlra__p(c);
  for (int r = 0; r < nr; r++) {
    const float *f = F + (size_t)r * c;
    float *o = kr + (size_t)r * p;
    for (int a = 0; a < c; a++) {
      float fa = f[a];
      for (int b = a; b < c; b++)
        *o++ = fa * f[b];
    }
  }
}

/* ---- small SPD solves ---------------------------------------------------- */
typedef struct solve_ws {
  int c;
  double *A, *As, *b, *s, *work;
  int *iwork;
} solve_ws_t;

static int solve_ws_init(solve_ws_t *w, int c)
{
  w->c = c;
  w->A = malloc(sizeof(double) * ((size_t)2 * c * c + 8 * (size_t)c));
  w->iwork = malloc(sizeof(int) * (size_t)c);
  if (!w->A || !w->iwork) {
    free(w->A);
    free(w->iwork);
    w->A = NULL;
    w->iwork = NULL;
    return BTF_ENOMEM;
  }
  w->As = w->A + (size_t)c * c;
  w->b = w->As + (size_t)c * c;
  w->s = w->b + c;
  w->work = w->s + c;
  return 0;
}
static void solve_ws_free(solve_ws_t *w)
{
  free(w->A);
  free(w->iwork);
}

/* In-place lower Cholesky of A (c x c, column-major), left-looking with
 * axpy inner loops (vectorised; LAPACK's unblocked dpotf2 and dpocon pay
 * more in call overhead than in flops at c = 32). Returns 0, or j+1 if
 * the pivot of column j is not positive. */
static int chol_lower(double *A, int c)
{
  for (int j = 0; j < c; j++) {
    double *Aj = A + (size_t)j * c;
    for (int k = 0; k < j; k++) {
      const double *Ak = A + (size_t)k * c;
      const double ljk = Ak[j];
      for (int i = j; i < c; i++)
        Aj[i] -= Ak[i] * ljk;
    }
    double d = Aj[j];
    if (!(d > 0))
      return j + 1;
    d = sqrt(d);
    Aj[j] = d;
    const double inv = 1.0 / d;
    for (int i = j + 1; i < c; i++)
      Aj[i] *= inv;
  }
  return 0;
}

/* x <- (L L^T)^{-1} x. */
static void chol_solve(const double *L, int c, double *x)
{
  for (int j = 0; j < c; j++) {
    const double *Lj = L + (size_t)j * c;
    double xj = x[j] / Lj[j];
    x[j] = xj;
    for (int i = j + 1; i < c; i++)
      x[i] -= Lj[i] * xj;
  }
  for (int j = c - 1; j >= 0; j--) {
    const double *Lj = L + (size_t)j * c;
    /* four partial sums: the compiler will not reorder an FP reduction */
    double s0 = 0, s1 = 0, s2 = 0, s3 = 0;
    int i = j + 1;
    for (; i + 3 < c; i += 4) {
      s0 += Lj[i] * x[i];
      s1 += Lj[i + 1] * x[i + 1];
      s2 += Lj[i + 2] * x[i + 2];
      s3 += Lj[i + 3] * x[i + 3];
    }
    for (; i < c; i++)
      s0 += Lj[i] * x[i];
    x[j] = (x[j] - ((s0 + s1) + (s2 + s3))) / Lj[j];
  }
}

/* Reciprocal 1-norm condition estimate from the Cholesky factor: Hager's
 * estimator of ||A^{-1}||_1 (the algorithm behind LAPACK's dlacn2/dpocon;
 * A symmetric, so A^{-T} = A^{-1}), two iterations: at most three
 * solves, enough for a threshold decided in decades. */
static double chol_rcond(const double *L, int c, double anorm, double *x, double *z)
{
  double est = 0;
  int jprev = 0;
  for (int i = 0; i < c; i++)
    x[i] = 1.0 / c;
  for (int it = 0; it < 2; it++) {
    chol_solve(L, c, x);
    double nrm = 0;
    for (int i = 0; i < c; i++)
      nrm += fabs(x[i]);
    if (it > 0 && nrm <= est)
      break;
    est = nrm;
    for (int i = 0; i < c; i++)
      z[i] = x[i] >= 0 ? 1.0 : -1.0;
    chol_solve(L, c, z);
    int jmax = 0;
    double zx = 0; /* z^T x_current: x was ones/c, then e_jprev */
    for (int i = 0; i < c; i++) {
      if (fabs(z[i]) > fabs(z[jmax])) jmax = i;
      zx += z[i];
    }
    zx = it == 0 ? zx / c : z[jprev];
    if (it > 0 && fabs(z[jmax]) <= zx)
      break;
    jprev = jmax;
    for (int i = 0; i < c; i++)
      x[i] = i == jmax ? 1.0 : 0.0;
  }
  return est > 0 && anorm > 0 ? 1.0 / (anorm * est) : 0.0;
}

/* Solves w->A v = w->b (A: lower triangle, column-major, full c x c
 * storage). Jacobi scaling, float64 Cholesky, rcond check against tau.
 * Returns 1 if the system is not trusted at tau and ridge is 0 (caller
 * rebuilds in float64); with ridge set, regularises instead and returns 0.
 * A coefficient with a zero diagonal is set to 0. */
static int spd_solve(solve_ws_t *w, double *v, double tau, int ridge,
                     btf_wlra__stats_t *st)
{
  const int c = w->c;
  double *A = w->A, *b = w->b, *s = w->s;
  double maxd = 0;
  for (int a = 0; a < c; a++) {
    double d = A[a + (size_t)a * c];
    if (!isfinite(d))
      return ridge ? (memset(v, 0, sizeof(double) * c), 0) : 1;
    if (d > maxd) maxd = d;
  }
  st->n_solve++;
  if (!(maxd > 0)) {
    memset(v, 0, sizeof(double) * c);
    return 0;
  }
  for (int a = 0; a < c; a++) {
    double d = A[a + (size_t)a * c];
    s[a] = d > 0 ? 1.0 / sqrt(d) : 0.0;
  }
  for (int jb = 0; jb < c; jb++)
    for (int ia = jb; ia < c; ia++)
      A[ia + (size_t)jb * c] *= s[ia] * s[jb];
  for (int a = 0; a < c; a++) {
    if (s[a] == 0) { /* unidentifiable coefficient: decouple, v_a = 0 */
      for (int k = 0; k < c; k++) {
        if (k >= a) A[k + (size_t)a * c] = 0;
        else A[a + (size_t)k * c] = 0;
      }
      A[a + (size_t)a * c] = 1;
    }
    b[a] *= s[a];
  }
  /* 1-norm of the symmetric matrix from its lower triangle. */
  double anorm = 0;
  double *cs = w->work;
  for (int j = 0; j < c; j++)
    cs[j] = 0;
  for (int j = 0; j < c; j++)
    for (int i = j; i < c; i++) {
      double x = fabs(A[i + (size_t)j * c]);
      cs[j] += x;
      if (i != j) cs[i] += x;
    }
  for (int j = 0; j < c; j++)
    if (cs[j] > anorm) anorm = cs[j];
  if (ridge)
    memcpy(w->As, A, sizeof(double) * c * c);
  double delta = 0;
  for (;;) {
    int bad = chol_lower(A, c);
    if (!bad && chol_rcond(A, c, anorm + delta, w->work, w->work + c) >= tau)
      break;
    if (!ridge)
      return 1;
    delta = delta == 0 ? 1e-10 : delta * 100;
    if (delta > 1e2) { /* cannot happen for a finite PSD matrix; stay finite */
      memset(v, 0, sizeof(double) * c);
      return 0;
    }
    if (delta == 1e-10) st->n_ridge++;
    memcpy(A, w->As, sizeof(double) * c * c);
    for (int a = 0; a < c; a++)
      A[a + (size_t)a * c] += delta;
  }
  chol_solve(A, c, b);
  for (int a = 0; a < c; a++)
    v[a] = s[a] * b[a];
  return 0;
}

/* ---- batched small SPD solves: SB_L systems side by side --------------- */
/* The same arithmetic as spd_solve (ridge 0), in the same order, on SB_L
 * systems at once, laid out lane-minor (x[k * SB_L + l] is entry k of
 * system l), so every inner loop is a loop over lanes that the compiler
 * vectorises and no lane waits on another; at c = 32 one scalar system
 * spent its time in loop overhead and dependent latencies (measurements
 * in the header). Lanes diverge only in data (pivot failures, the
 * estimator's column), never in control flow. */
#define SB_L 8

/* The batched solves are compiled for AVX-512 and AVX2 (+FMA) beside the
 * baseline ISA and picked at load time (GCC function multiversioning);
 * the build's baseline x86-64 has 2-wide SSE2 vectors only. Fused
 * multiply-adds round once where the scalar solve rounds twice, so the
 * clones differ from spd_solve in the last bits. */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 11 && \
    defined(__linux__) && !defined(BTF_WLRA__NO_CLONES) /* (to test the baseline) */
#define SB_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define SB_CLONES
#endif
#define SB_INLINE static inline __attribute__((always_inline))

typedef struct solve_batch {
  int c;
  double *A;   /* packed lower (column a holds rows b >= a), p x SB_L */
  double *b, *s, *x, *z, *cs; /* c x SB_L each */
} solve_batch_t;

static int solve_batch_init(solve_batch_t *w, int c)
{
  size_t p = btf_wlra__p(c);
  w->c = c;
  w->A = btf_alloc(sizeof(double) * SB_L * (p + 5 * (size_t)c));
  if (!w->A)
    return BTF_ENOMEM;
  w->b = w->A + p * SB_L;
  w->s = w->b + (size_t)c * SB_L;
  w->x = w->s + (size_t)c * SB_L;
  w->z = w->x + (size_t)c * SB_L;
  w->cs = w->z + (size_t)c * SB_L;
  return 0;
}

/* x <- (L L^T)^{-1} x for every lane; L packed lower. Same operation
 * order as chol_solve. */
SB_INLINE void chol_solve_batch(const double *restrict L, int c, double *restrict x)
{
  size_t col = 0; /* offset of column j in packed storage */
  for (int j = 0; j < c; j++) {
    const double *Lj = L + col * SB_L; /* Lj[(i - j) * SB_L + l] = L_ij */
    double *xj = x + (size_t)j * SB_L, t[SB_L]; /* t: no aliasing with x_i */
    for (int l = 0; l < SB_L; l++)
      xj[l] = t[l] = xj[l] / Lj[l];
    for (int i = j + 1; i < c; i++) {
      const double *li = Lj + (size_t)(i - j) * SB_L;
      double *xi = x + (size_t)i * SB_L;
      for (int l = 0; l < SB_L; l++)
        xi[l] -= li[l] * t[l];
    }
    col += (size_t)(c - j);
  }
  for (int j = c - 1; j >= 0; j--) {
    col -= (size_t)(c - j);
    const double *Lj = L + col * SB_L;
    double s0[SB_L] = {0}, s1[SB_L] = {0}, s2[SB_L] = {0}, s3[SB_L] = {0};
    int i = j + 1;
    for (; i + 3 < c; i += 4) {
      const double *l0 = Lj + (size_t)(i - j) * SB_L, *x0 = x + (size_t)i * SB_L;
      for (int l = 0; l < SB_L; l++) {
        s0[l] += l0[l] * x0[l];
        s1[l] += l0[l + SB_L] * x0[l + SB_L];
        s2[l] += l0[l + 2 * SB_L] * x0[l + 2 * SB_L];
        s3[l] += l0[l + 3 * SB_L] * x0[l + 3 * SB_L];
      }
    }
    for (; i < c; i++) {
      const double *l0 = Lj + (size_t)(i - j) * SB_L, *x0 = x + (size_t)i * SB_L;
      for (int l = 0; l < SB_L; l++)
        s0[l] += l0[l] * x0[l];
    }
    double *xj = x + (size_t)j * SB_L;
    for (int l = 0; l < SB_L; l++)
      xj[l] = (xj[l] - ((s0[l] + s1[l]) + (s2[l] + s3[l]))) / Lj[l];
  }
}

/* Lower Cholesky of every lane of the packed A, as chol_lower. bad[l] is
 * set where a pivot is not positive (that lane's factor is then garbage,
 * its diagonal kept at 1 so that no lane produces NaN). */
SB_INLINE void chol_lower_batch(double *restrict A, int c, int *restrict bad)
{
  size_t colj = 0;
  for (int j = 0; j < c; j++) {
    double *Aj = A + colj * SB_L;
    size_t colk = 0;
    for (int k = 0; k < j; k++) {
      /* column k from row j on: Ak[(i - j) * SB_L + l] = A_ik */
      const double *Ak = A + (colk + (size_t)(j - k)) * SB_L;
      double ljk[SB_L];
      for (int l = 0; l < SB_L; l++)
        ljk[l] = Ak[l];
      for (int i = 0; i < c - j; i++)
        for (int l = 0; l < SB_L; l++)
          Aj[(size_t)i * SB_L + l] -= Ak[(size_t)i * SB_L + l] * ljk[l];
      colk += (size_t)(c - k);
    }
    double inv[SB_L];
    for (int l = 0; l < SB_L; l++) {
      double d = Aj[l];
      int ok = d > 0;
      bad[l] |= !ok;
      d = ok ? sqrt(d) : 1.0;
      Aj[l] = d;
      inv[l] = 1.0 / d;
    }
    for (int i = 1; i < c - j; i++)
      for (int l = 0; l < SB_L; l++)
        Aj[(size_t)i * SB_L + l] *= inv[l];
    colj += (size_t)(c - j);
  }
}

/* spd_solve (ridge 0) on nsys systems: packed float Grams G, system-
 * minor (entry k of system l at G[k * ldg + l], p entries), right-hand
 * sides R likewise (R[a * ldr + l]), solutions to v (nsys x c, row l). ok[l] = 1 if system l is trusted at tau (v written), 0 if it
 * must be rebuilt in float64 (v row undefined). Bitwise the numbers of
 * spd_solve in the baseline clone. */
SB_CLONES static void spd_solve_batch(solve_batch_t *w, const float *G, size_t ldg, const float *R,
                            size_t ldr, int nsys, double *v, unsigned char *ok,
                            double tau, btf_wlra__stats_t *st)
{
  const int c = w->c;
  const size_t p = btf_wlra__p(c);
  double *A = w->A, *b = w->b, *s = w->s, *x = w->x, *z = w->z, *cs = w->cs;
  for (int l0 = 0; l0 < nsys; l0 += SB_L) {
    const int nl = nsys - l0 < SB_L ? nsys - l0 : SB_L;
    /* Load (lanes past nsys: identity systems, ignored). The inputs are
     * system-minor already, so this is a contiguous float -> double copy. */
    if (nl == SB_L) {
      for (size_t k = 0; k < p; k++)
        for (int l = 0; l < SB_L; l++)
          A[k * SB_L + l] = G[k * ldg + (size_t)l0 + l];
      for (int a = 0; a < c; a++)
        for (int l = 0; l < SB_L; l++)
          b[(size_t)a * SB_L + l] = R[(size_t)a * ldr + (size_t)l0 + l];
    } else {
      size_t k = 0;
      for (int a = 0; a < c; a++)
        for (int i = a; i < c; i++, k++)
          for (int l = 0; l < SB_L; l++)
            A[k * SB_L + l] = l < nl ? G[k * ldg + (size_t)l0 + l] : (double)(i == a);
      for (int a = 0; a < c; a++)
        for (int l = 0; l < SB_L; l++)
          b[(size_t)a * SB_L + l] = l < nl ? R[(size_t)a * ldr + (size_t)l0 + l] : 0.0;
    }
    /* Diagonal: non-finite -> not trusted; all <= 0 -> v = 0. */
    int fin[SB_L], zero[SB_L], bad[SB_L];
    double maxd[SB_L];
    for (int l = 0; l < SB_L; l++) {
      fin[l] = 1;
      maxd[l] = 0;
      bad[l] = 0;
    }
    {
      size_t k = 0;
      for (int a = 0; a < c; k += (size_t)(c - a), a++)
        for (int l = 0; l < SB_L; l++) {
          double d = A[k * SB_L + l];
          fin[l] &= isfinite(d) != 0;
          maxd[l] = d > maxd[l] ? d : maxd[l];
          s[(size_t)a * SB_L + l] = d > 0 ? 1.0 / sqrt(d) : 0.0;
        }
    }
    for (int l = 0; l < nl; l++)
      st->n_solve += fin[l];
    for (int l = 0; l < SB_L; l++)
      zero[l] = !(maxd[l] > 0);
    /* Jacobi scaling; a coefficient with s = 0 is decoupled (v_a = 0). */
    {
      size_t k = 0;
      for (int a = 0; a < c; a++) {
        const double *sa = s + (size_t)a * SB_L;
        for (int i = a; i < c; i++, k++) {
          const double *si = s + (size_t)i * SB_L;
          double *Ak = A + k * SB_L;
          for (int l = 0; l < SB_L; l++) {
            double y = Ak[l] * (si[l] * sa[l]);
            int dec = si[l] == 0 || sa[l] == 0;
            Ak[l] = dec ? (i == a ? 1.0 : 0.0) : y;
          }
        }
        for (int l = 0; l < SB_L; l++)
          b[(size_t)a * SB_L + l] *= sa[l];
      }
    }
    /* 1-norm of the symmetric matrix, in spd_solve's summation order. */
    for (size_t k = 0; k < (size_t)c * SB_L; k++)
      cs[k] = 0;
    {
      size_t k = 0;
      for (int j = 0; j < c; j++) {
        double *csj = cs + (size_t)j * SB_L;
        for (int l = 0; l < SB_L; l++)
          csj[l] += fabs(A[k * SB_L + l]);
        k++;
        for (int i = j + 1; i < c; i++, k++) {
          double *csi = cs + (size_t)i * SB_L;
          for (int l = 0; l < SB_L; l++) {
            double y = fabs(A[k * SB_L + l]);
            csj[l] += y;
            csi[l] += y;
          }
        }
      }
    }
    double anorm[SB_L];
    for (int l = 0; l < SB_L; l++) {
      anorm[l] = 0;
      for (int j = 0; j < c; j++)
        if (cs[(size_t)j * SB_L + l] > anorm[l]) anorm[l] = cs[(size_t)j * SB_L + l];
    }
    chol_lower_batch(A, c, bad);
    /* Hager's estimate as chol_rcond: solve with ones/c, then with sign(x),
     * then with e_jmax; est = the larger of the two norms. (chol_rcond's
     * second sign solve cannot change its result and is not done.) */
    double est[SB_L];
    for (size_t k = 0; k < (size_t)c * SB_L; k++)
      x[k] = 1.0 / c;
    chol_solve_batch(A, c, x);
    for (int l = 0; l < SB_L; l++)
      est[l] = 0;
    for (int i = 0; i < c; i++)
      for (int l = 0; l < SB_L; l++)
        est[l] += fabs(x[(size_t)i * SB_L + l]);
    for (size_t k = 0; k < (size_t)c * SB_L; k++)
      z[k] = x[k] >= 0 ? 1.0 : -1.0;
    chol_solve_batch(A, c, z);
    double zmax[SB_L], jmax[SB_L]; /* first index of max |z| (a double: vectorises) */
    for (int l = 0; l < SB_L; l++) {
      zmax[l] = fabs(z[l]);
      jmax[l] = 0;
    }
    for (int i = 1; i < c; i++)
      for (int l = 0; l < SB_L; l++) {
        double y = fabs(z[(size_t)i * SB_L + l]);
        int up = y > zmax[l];
        zmax[l] = up ? y : zmax[l];
        jmax[l] = up ? (double)i : jmax[l];
      }
    for (int i = 0; i < c; i++)
      for (int l = 0; l < SB_L; l++)
        x[(size_t)i * SB_L + l] = (double)i == jmax[l] ? 1.0 : 0.0;
    chol_solve_batch(A, c, x);
    double nrm[SB_L];
    for (int l = 0; l < SB_L; l++)
      nrm[l] = 0;
    for (int i = 0; i < c; i++)
      for (int l = 0; l < SB_L; l++)
        nrm[l] += fabs(x[(size_t)i * SB_L + l]);
    chol_solve_batch(A, c, b);
    for (int l = 0; l < nl; l++) {
      double e = nrm[l] <= est[l] ? est[l] : nrm[l];
      double rc = e > 0 && anorm[l] > 0 ? 1.0 / (anorm[l] * e) : 0.0;
      double *vl = v + (size_t)(l0 + l) * c;
      if (!fin[l]) {
        ok[l0 + l] = 0;
      } else if (zero[l]) {
        ok[l0 + l] = 1;
        for (int a = 0; a < c; a++)
          vl[a] = 0;
      } else if (bad[l] || !(rc >= tau)) {
        ok[l0 + l] = 0;
      } else {
        ok[l0 + l] = 1;
        for (int a = 0; a < c; a++)
          vl[a] = s[(size_t)a * SB_L + l] * b[(size_t)a * SB_L + l];
      }
    }
  }
}

static void unpack_f64(solve_ws_t *w, const double *gp, const double *rf)
{
  const int c = w->c;
  size_t k = 0;
  for (int a = 0; a < c; a++)
    for (int b = a; b < c; b++)
      w->A[b + (size_t)a * c] = gp[k++]; /* (row b >= col a): lower */
  for (int a = 0; a < c; a++)
    w->b[a] = rf[a];
}

/* float64 Gram of Z (K x c row-major) = Z^T Z into w->A (lower), rhs Z^T y. */
static void gram64(solve_ws_t *w, const double *Z, const double *y, int K)
{
  const int c = w->c;
  cblas_dsyrk(CblasColMajor, CblasLower, CblasNoTrans, c, K, 1.0, Z, c, 0.0, w->A, c);
  cblas_dgemv(CblasColMajor, CblasNoTrans, c, K, 1.0, Z, c, y, 1, 0.0, w->b, 1);
}

/* Khatri-Rao rows in float64 (for the rebuilds). */
static void build_kr64(const double *F, int nr, int c, double *kr)
{
  size_t p = btf_wlra__p(c);
  for (int r = 0; r < nr; r++) {
    const double *f = F + (size_t)r * c;
    double *o = kr + (size_t)r * p;
    for (int a = 0; a < c; a++) {
      double fa = f[a];
      for (int b = a; b < c; b++)
        *o++ = fa * f[b];
    }
  }
}

/* The float64 rebuild of the V-step's untrusted columns J[0..nj), batched:
 * G64 (k x p) = Q64^T KR64(U) and R64 (k x c) = (Q64 o D^)^T U, one DGEMM
 * pair per row block for up to kmax columns at once, instead of forming
 * diag(w_j) U and its dsyrk column by column (the same sums in float64;
 * measured in the header). Then each system is solved with the ridge. */
static int vstep_rebuild64(const btf_wlra__prob_t *P, int c, const double *U,
                           const int *J, int nj, double *V, solve_ws_t *sw,
                           btf_wlra__stats_t *st)
{
  const int m = P->m, n = P->n;
  const size_t p = btf_wlra__p(c);
  /* Blocks of at most 2^22 doubles (32 MB) each: 1024 rows x 256 columns
   * at c = 32, 127 x 127 at c = 256. */
  size_t lim = ((size_t)1 << 22) / p;
  int kmax = lim > 256 ? 256 : lim < 1 ? 1 : (int)lim;
  int rmax = lim > 1024 ? 1024 : lim < 16 ? 16 : (int)lim;
  if (kmax > nj) kmax = nj;
  if (rmax > m) rmax = m;
  double *G = btf_alloc(sizeof(double) * (size_t)kmax * p);
  double *R = btf_alloc(sizeof(double) * (size_t)kmax * c);
  double *KR = btf_alloc(sizeof(double) * (size_t)rmax * p);
  double *Q = btf_alloc(sizeof(double) * (size_t)rmax * kmax * 2);
  double *v = malloc(sizeof(double) * c);
  int rc = 0;
  if (!G || !R || !KR || !Q || !v) {
    rc = BTF_ENOMEM;
    goto out;
  }
  double *QD = Q + (size_t)rmax * kmax;
  for (int t0 = 0; t0 < nj; t0 += kmax) {
    const int k = nj - t0 < kmax ? nj - t0 : kmax;
    const int *Jt = J + t0;
    memset(G, 0, sizeof(double) * (size_t)k * p);
    memset(R, 0, sizeof(double) * (size_t)k * c);
    for (int ib = 0; ib < m; ib += rmax) {
      const int nr = m - ib < rmax ? m - ib : rmax;
      build_kr64(U + (size_t)ib * c, nr, c, KR);
      for (int r = 0; r < nr; r++) {
        double *q = Q + (size_t)r * k, *qd = QD + (size_t)r * k;
        for (int t = 0; t < k; t++) {
          double w, dh;
          entry_wd(P, (size_t)(ib + r), (size_t)Jt[t], &w, &dh);
          q[t] = w * w;
          qd[t] = w * w * dh;
        }
      }
      cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, k, (int)p, nr, 1.0, Q, k, KR,
                  (int)p, 1.0, G, (int)p);
      cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, k, c, nr, 1.0, QD, k,
                  U + (size_t)ib * c, c, 1.0, R, c);
    }
    for (int t = 0; t < k; t++) {
      unpack_f64(sw, G + (size_t)t * p, R + (size_t)t * c);
      st->n_refine64++;
      spd_solve(sw, v, BTF_WLRA__TAU64, 1, st);
      for (int a = 0; a < c; a++)
        V[(size_t)a * n + Jt[t]] = v[a];
    }
  }
out:
  btf_free(G);
  btf_free(R);
  btf_free(KR);
  btf_free(Q);
  free(v);
  return rc;
}

/* ---- V-step -------------------------------------------------------------- */
int btf_wlra__vstep(const btf_wlra__prob_t *P, int c, const double *U, double *V,
                    int j0, int j1, btf_wlra__stats_t *st)
{
  const int m = P->m, n = P->n;
  const size_t p = btf_wlra__p(c);
  const int cache = (size_t)m * p <= KR_CACHE_FLOATS;
  const int nbmax = j1 - j0 < VB_COLS ? j1 - j0 : VB_COLS;
  const int mbmax = m < VB_ROWS ? m : VB_ROWS;
  int rc = 0;
  solve_ws_t sw = {0};
  float *Uf = btf_alloc(sizeof(float) * (size_t)m * c);
  float *KR = btf_alloc(sizeof(float) * (cache ? (size_t)m : (size_t)mbmax) * p);
  float *G = btf_alloc(sizeof(float) * (size_t)nbmax * p);
  float *R = btf_alloc(sizeof(float) * (size_t)nbmax * c);
  float *Q = btf_alloc(sizeof(float) * (size_t)mbmax * nbmax * 2);
  double *vb = malloc(sizeof(double) * (size_t)(nbmax > 0 ? nbmax : 1) * c);
  unsigned char *okb = malloc((size_t)(nbmax > 0 ? nbmax : 1));
  int *fail = malloc(sizeof(int) * (size_t)(j1 - j0 > 0 ? j1 - j0 : 1)), nfail = 0;
  solve_batch_t sb = {0};
  if (!Uf || !KR || !G || !R || !Q || !vb || !okb || !fail || solve_ws_init(&sw, c) ||
      solve_batch_init(&sb, c)) {
    rc = BTF_ENOMEM;
    goto out;
  }
  float *QD = Q + (size_t)mbmax * nbmax;
  for (size_t k = 0; k < (size_t)m * c; k++)
    Uf[k] = (float)U[k];
  if (cache)
    build_kr(Uf, m, c, KR);
  for (int jb = j0; jb < j1; jb += VB_COLS) {
    int nc = j1 - jb < VB_COLS ? j1 - jb : VB_COLS;
    memset(G, 0, sizeof(float) * nc * p);
    memset(R, 0, sizeof(float) * nc * c);
    for (int ib = 0; ib < m; ib += VB_ROWS) {
      int nr = m - ib < VB_ROWS ? m - ib : VB_ROWS;
      const float *kr = KR + (size_t)ib * p;
      if (!cache) {
        build_kr(Uf + (size_t)ib * c, nr, c, KR);
        kr = KR;
      }
      fill_q(P, ib, nr, jb, nc, Q, QD);
      /* G^T (p x nc) and R^T (c x nc): system-minor, as the solves read. */
      cblas_sgemm(CblasRowMajor, CblasTrans, CblasNoTrans, (int)p, nc, nr, 1.f, kr, (int)p,
                  Q, nc, 1.f, G, nc);
      cblas_sgemm(CblasRowMajor, CblasTrans, CblasNoTrans, c, nc, nr, 1.f,
                  Uf + (size_t)ib * c, c, QD, nc, 1.f, R, nc);
      st->flops += 2.0 * nc * nr * (double)(p + c);
    }
    spd_solve_batch(&sb, G, (size_t)nc, R, (size_t)nc, nc, vb, okb, BTF_WLRA__TAU32, st);
    for (int jj = 0; jj < nc; jj++) {
      if (okb[jj]) {
        for (int a = 0; a < c; a++)
          V[(size_t)a * n + jb + jj] = vb[(size_t)jj * c + a];
      } else { /* ill-conditioned in float32: rebuilt in float64 below */
        fail[nfail++] = jb + jj;
      }
    }
  }
  if (nfail)
    rc = vstep_rebuild64(P, c, U, fail, nfail, V, &sw, st);
out:
  btf_free(Uf);
  btf_free(KR);
  btf_free(G);
  btf_free(R);
  btf_free(Q);
  free(vb);
  free(okb);
  free(fail);
  btf_free(sb.A);
  solve_ws_free(&sw);
  return rc;
}

/* ---- U-step -------------------------------------------------------------- */
void btf_wlra__ustep_accum(const btf_wlra__prob_t *P, int c, const float *Vt,
                           const float *krV, int i0, int i1, int j0, int j1,
                           float *Gf, float *Rf, float *kr_buf, float *q_buf,
                           float *qd_buf, btf_wlra__stats_t *st)
{
  const size_t p = btf_wlra__p(c);
  const int nr = i1 - i0;
  for (int jb = j0; jb < j1; jb += UB_COLS) {
    int nc = j1 - jb < UB_COLS ? j1 - jb : UB_COLS;
    const float *kr;
    if (krV) {
      kr = krV + (size_t)jb * p;
    } else {
      build_kr(Vt + (size_t)jb * c, nc, c, kr_buf);
      kr = kr_buf;
    }
    fill_q(P, i0, nr, jb, nc, q_buf, qd_buf);
    cblas_sgemm(CblasRowMajor, CblasTrans, CblasTrans, (int)p, nr, nc, 1.f, kr, (int)p,
                q_buf, nc, 1.f, Gf, nr);
    cblas_sgemm(CblasRowMajor, CblasTrans, CblasTrans, c, nr, nc, 1.f, Vt + (size_t)jb * c,
                c, qd_buf, nc, 1.f, Rf, nr);
    st->flops += 2.0 * nc * nr * (double)(p + c);
  }
}

int btf_wlra__ustep_solve(const btf_wlra__prob_t *P, int c, const double *V,
                          int i0, int i1, const float *Gf, const float *Rf,
                          double *U, btf_wlra__stats_t *st)
{
  const int n = P->n;
  solve_ws_t sw = {0};
  solve_batch_t sb = {0};
  double *Z = NULL, *y = NULL, *v = malloc(sizeof(double) * c);
  unsigned char *ok = malloc((size_t)(i1 > i0 ? i1 - i0 : 1));
  int rc = 0;
  if (!v || !ok || solve_ws_init(&sw, c) || solve_batch_init(&sb, c)) {
    free(v);
    free(ok);
    solve_ws_free(&sw);
    btf_free(sb.A);
    return BTF_ENOMEM;
  }
  spd_solve_batch(&sb, Gf, (size_t)(i1 - i0), Rf, (size_t)(i1 - i0), i1 - i0,
                  U + (size_t)i0 * c, ok,
                  BTF_WLRA__TAU32, st);
  for (int i = i0; i < i1; i++) {
    if (!ok[i - i0]) {
      /* float64 rebuild; under MPI this row's sums are a further reduction. */
      if (!Z) { /* Z and V^T (n x c, contiguous rows for the fill) */
        Z = malloc(sizeof(double) * (size_t)n * c * 2);
        y = malloc(sizeof(double) * (size_t)n);
        if (!Z || !y) {
          rc = BTF_ENOMEM;
          break;
        }
        for (int a = 0; a < c; a++)
          for (int j = 0; j < n; j++)
            Z[(size_t)n * c + (size_t)j * c + a] = V[(size_t)a * n + j];
      }
      const double *Vt = Z + (size_t)n * c;
      for (int j = 0; j < n; j++) {
        double w, dh;
        entry_wd(P, (size_t)i, (size_t)j, &w, &dh);
        for (int a = 0; a < c; a++)
          Z[(size_t)j * c + a] = w * Vt[(size_t)j * c + a];
        y[j] = w * dh;
      }
      gram64(&sw, Z, y, n);
      st->n_refine64++;
      spd_solve(&sw, v, BTF_WLRA__TAU64, 1, st);
      memcpy(U + (size_t)i * c, v, sizeof(double) * c);
    }
  }
  free(Z);
  free(y);
  free(v);
  free(ok);
  btf_free(sb.A);
  solve_ws_free(&sw);
  return rc;
}

int btf_wlra__ustep(const btf_wlra__prob_t *P, int c, const double *V, double *U,
                    int i0, int i1, btf_wlra__stats_t *st)
{
  const int n = P->n;
  const size_t p = btf_wlra__p(c);
  const int cache = (size_t)n * p <= KR_CACHE_FLOATS;
  const int mbmax = i1 - i0 < UB_ROWS ? i1 - i0 : UB_ROWS;
  const int nbmax = n < UB_COLS ? n : UB_COLS;
  int rc = 0;
  float *Vt = btf_alloc(sizeof(float) * (size_t)n * c);
  float *KR = btf_alloc(sizeof(float) * (cache ? (size_t)n : (size_t)nbmax) * p);
  float *G = btf_alloc(sizeof(float) * (size_t)mbmax * p);
  float *R = btf_alloc(sizeof(float) * (size_t)mbmax * c);
  float *Q = btf_alloc(sizeof(float) * (size_t)mbmax * nbmax * 2);
  if (!Vt || !KR || !G || !R || !Q) {
    rc = BTF_ENOMEM;
    goto out;
  }
  for (int a = 0; a < c; a++)
    for (int j = 0; j < n; j++)
      Vt[(size_t)j * c + a] = (float)V[(size_t)a * n + j];
  if (cache)
    build_kr(Vt, n, c, KR);
  for (int ib = i0; ib < i1 && !rc; ib += UB_ROWS) {
    int nr = i1 - ib < UB_ROWS ? i1 - ib : UB_ROWS;
    memset(G, 0, sizeof(float) * nr * p);
    memset(R, 0, sizeof(float) * nr * c);
    /* One rank holds all columns here; a distributed driver calls accum for
     * its own column blocks and reduces G, R before the solve. */
    btf_wlra__ustep_accum(P, c, Vt, cache ? KR : NULL, ib, ib + nr, 0, n, G, R, KR,
                          Q, Q + (size_t)mbmax * nbmax, st);
    rc = btf_wlra__ustep_solve(P, c, V, ib, ib + nr, G, R, U, st);
  }
out:
  btf_free(Vt);
  btf_free(KR);
  btf_free(G);
  btf_free(R);
  btf_free(Q);
  return rc;
}

/* ---- objective ----------------------------------------------------------- */
/* (w^ (t - d^))^2 of one entry, 0 for a non-finite d (counted in *cnt if
 * finite). Branch-free through an integer mask, as fill_q. */
static inline double obj_term(float x, float sx, double t, double inv, double fl,
                              size_t *cnt)
{
  double dh = (double)x * inv, sh = (double)sx * inv;
  double e = (t - dh) / (sh > fl ? sh : fl), e2 = e * e;
  uint32_t u, us;
  memcpy(&u, &x, sizeof u);
  memcpy(&us, &sx, sizeof us);
  /* a masked entry (s = +Inf) is not counted: the objective is the RMS
   * over the entries the fit weighs */
  const int ok = (u & 0x7f800000u) != 0x7f800000u && (us & 0x7f800000u) != 0x7f800000u;
  uint64_t eb, keep = (uint64_t)0 - (uint64_t)ok;
  memcpy(&eb, &e2, sizeof eb);
  eb &= keep;
  memcpy(&e2, &eb, sizeof e2);
  *cnt += (size_t)ok;
  return e2;
}

int btf_wlra__objective_block(const btf_wlra__prob_t *P, int c, const double *U,
                              const double *V, int i0, int i1, int j0, int j1,
                              double *sum2, size_t *count)
{
  enum { RB = 64 };
  const int n = P->n;
  const int ncmax = j1 - j0 < 4096 ? j1 - j0 : 4096;
  double *T = malloc(sizeof(double) * RB * (size_t)ncmax);
  if (!T)
    return BTF_ENOMEM;
  /* OB_L partial sums, one per lane: the compiler may not reorder one FP
   * sum, and the scalar loop was a tenth of a sweep's non-GEMM time. */
  enum { OB_L = 8 };
  double acc[OB_L] = {0};
  size_t cnt = 0;
  for (int jb = j0; jb < j1; jb += ncmax) {
    int nc = j1 - jb < ncmax ? j1 - jb : ncmax;
    for (int ib = i0; ib < i1; ib += RB) {
      int nr = i1 - ib < RB ? i1 - ib : RB;
      cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, nr, nc, c, 1.0,
                  U + (size_t)ib * c, c, V + jb, n, 0.0, T, nc);
      for (int r = 0; r < nr; r++) {
        const float *d = P->D + (size_t)(ib + r) * P->ldd + jb;
        const float *sv = P->S ? P->S + (size_t)(ib + r) * P->ldd + jb : d;
        const double *t = T + (size_t)r * nc;
        const double inv = P->inv_scale, fl = P->floor_hat;
        for (int j0l = 0; j0l < nc; j0l += OB_L) {
          if (j0l + OB_L <= nc) {
            for (int l = 0; l < OB_L; l++) /* branch-free, as fill_q */
              acc[l] += obj_term(d[j0l + l], sv[j0l + l], t[j0l + l], inv, fl, &cnt);
          } else {
            for (int l = 0; j0l + l < nc; l++)
              acc[l] += obj_term(d[j0l + l], sv[j0l + l], t[j0l + l], inv, fl, &cnt);
          }
        }
      }
    }
  }
  free(T);
  double s = 0;
  for (int l = 0; l < OB_L; l++)
    s += acc[l];
  *sum2 += s;
  *count += cnt;
  return 0;
}

static int objective(const btf_wlra__prob_t *P, int c, const double *U,
                     const double *V, double *obj)
{
  double s = 0;
  size_t cnt = 0;
  int rc = btf_wlra__objective_block(P, c, U, V, 0, P->m, 0, P->n, &s, &cnt);
  *obj = cnt ? sqrt(s / (double)cnt) : 0.0;
  return rc;
}

/* ---- reference steps: per-system Householder QR in float64 -------------- */
typedef struct ref_ws {
  double *A, *b, *work;
  lapack_int lwork;
  int *jpvt;
} ref_ws_t;

/* Solve min ||A x - b|| for A (K x c column-major, overwritten), b (K).
 * x in b[0..c). Falls back to dgelsy (min-norm) on rank deficiency, with
 * the original system rebuilt by refill(). */
static int ref_ls(ref_ws_t *w, int K, int c, double *A, double *b, double *x,
                  void (*refill)(void *), void *ctx, btf_wlra__stats_t *st)
{
  lapack_int info = LAPACKE_dgels_work(LAPACK_COL_MAJOR, 'N', K, c, 1, A, K, b, K,
                                       w->work, w->lwork);
  double rmax = 0, rmin = INFINITY;
  for (int k = 0; k < c; k++) {
    double r = fabs(A[k + (size_t)k * K]);
    if (r > rmax) rmax = r;
    if (r < rmin) rmin = r;
  }
  st->n_solve++;
  if (info != 0 || !(rmin >= 1e-12 * rmax)) {
    st->n_ridge++;
    refill(ctx);
    lapack_int rank = 0;
    for (int k = 0; k < c; k++)
      w->jpvt[k] = 0;
    info = LAPACKE_dgelsy_work(LAPACK_COL_MAJOR, K, c, 1, A, K, b, K, w->jpvt, 1e-12,
                               &rank, w->work, w->lwork);
    if (info != 0)
      return BTF_ENUMERIC;
  }
  memcpy(x, b, sizeof(double) * c);
  return 0;
}

typedef struct ref_ctx {
  const btf_wlra__prob_t *P;
  int c, idx;
  const double *F;  /* U (m x c) for the V-step, V (c x n) for the U-step */
  double *A, *b;
} ref_ctx_t;

static void fill_vcol(void *vctx)
{
  ref_ctx_t *x = vctx;
  const int m = x->P->m, c = x->c, j = x->idx;
  for (int i = 0; i < m; i++) {
    double w, dh;
    entry_wd(x->P, (size_t)i, (size_t)j, &w, &dh);
    for (int k = 0; k < c; k++)
      x->A[i + (size_t)k * m] = w * x->F[(size_t)i * c + k];
    x->b[i] = w * dh;
  }
}

static void fill_urow(void *vctx)
{
  ref_ctx_t *x = vctx;
  const int n = x->P->n, c = x->c, i = x->idx;
  for (int j = 0; j < n; j++) {
    double w, dh;
    entry_wd(x->P, (size_t)i, (size_t)j, &w, &dh);
    x->b[j] = w * dh;
    for (int k = 0; k < c; k++)
      x->A[j + (size_t)k * n] = w * x->F[(size_t)k * n + j];
  }
}

static int ref_ws_init(ref_ws_t *w, int K, int c)
{
  memset(w, 0, sizeof *w);
  double q1 = 0, q2 = 0;
  /* Workspace queries on dummy pointers are allowed (lwork = -1). */
  double dummy = 0;
  LAPACKE_dgels_work(LAPACK_COL_MAJOR, 'N', K, c, 1, &dummy, K, &dummy, K, &q1, -1);
  lapack_int ip = 0, rk = 0;
  LAPACKE_dgelsy_work(LAPACK_COL_MAJOR, K, c, 1, &dummy, K, &dummy, K, &ip, 1e-12, &rk,
                      &q2, -1);
  w->lwork = (lapack_int)fmax(q1, q2) + 1;
  w->A = malloc(sizeof(double) * (size_t)K * c);
  w->b = malloc(sizeof(double) * (size_t)K);
  w->work = malloc(sizeof(double) * (size_t)w->lwork);
  w->jpvt = malloc(sizeof(int) * (size_t)c);
  if (!w->A || !w->b || !w->work || !w->jpvt)
    return BTF_ENOMEM;
  return 0;
}
static void ref_ws_free(ref_ws_t *w)
{
  free(w->A);
  free(w->b);
  free(w->work);
  free(w->jpvt);
}

static int ref_vstep(const btf_wlra__prob_t *P, int c, const double *U, double *V,
                     btf_wlra__stats_t *st)
{
  const int m = P->m, n = P->n;
  ref_ws_t w;
  double x[c > 0 ? c : 1];
  int rc = ref_ws_init(&w, m, c);
  for (int j = 0; j < n && !rc; j++) {
    ref_ctx_t cx = {P, c, j, U, w.A, w.b};
    fill_vcol(&cx);
    rc = ref_ls(&w, m, c, w.A, w.b, x, fill_vcol, &cx, st);
    for (int k = 0; k < c && !rc; k++)
      V[(size_t)k * n + j] = x[k];
  }
  st->flops += 2.0 * n * (double)m * c * c;
  ref_ws_free(&w);
  return rc;
}

static int ref_ustep(const btf_wlra__prob_t *P, int c, const double *V, double *U,
                     btf_wlra__stats_t *st)
{
  const int m = P->m, n = P->n;
  ref_ws_t w;
  int rc = ref_ws_init(&w, n, c);
  for (int i = 0; i < m && !rc; i++) {
    ref_ctx_t cx = {P, c, i, V, w.A, w.b};
    fill_urow(&cx);
    rc = ref_ls(&w, n, c, w.A, w.b, U + (size_t)i * c, fill_urow, &cx, st);
  }
  st->flops += 2.0 * m * (double)n * c * c;
  ref_ws_free(&w);
  return rc;
}

/* ---- rebalancing (fast path): does not change U V ------------------------ */
/* U (m x c) <- Q, V (c x n) <- R V. */
static int rebalance_u(int m, int n, int c, double *U, double *V)
{
  double *A = malloc(sizeof(double) * (size_t)m * c), *tau = malloc(sizeof(double) * c);
  double *Rm = calloc((size_t)c * c, sizeof(double));
  double *T = malloc(sizeof(double) * (size_t)c * n);
  int rc = 0;
  if (!A || !tau || !Rm || !T) {
    rc = BTF_ENOMEM;
    goto out;
  }
  for (int i = 0; i < m; i++)
    for (int k = 0; k < c; k++)
      A[i + (size_t)k * m] = U[(size_t)i * c + k];
  if (LAPACKE_dgeqrf(LAPACK_COL_MAJOR, m, c, A, m, tau)) {
    rc = BTF_ENUMERIC;
    goto out;
  }
  for (int k = 0; k < c; k++)
    for (int i = 0; i <= k; i++)
      Rm[(size_t)i * c + k] = A[i + (size_t)k * m]; /* row-major R */
  if (LAPACKE_dorgqr(LAPACK_COL_MAJOR, m, c, c, A, m, tau)) {
    rc = BTF_ENUMERIC;
    goto out;
  }
  for (int i = 0; i < m; i++)
    for (int k = 0; k < c; k++)
      U[(size_t)i * c + k] = A[i + (size_t)k * m];
  cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, c, n, c, 1.0, Rm, c, V, n, 0.0,
              T, n);
  memcpy(V, T, sizeof(double) * (size_t)c * n);
out:
  free(A);
  free(tau);
  free(Rm);
  free(T);
  return rc;
}

/* V (c x n) <- rows-orthonormal Q~ with V = L Q~ (U would become U L; the
 * U-step overwrites U, so it is left alone). */
static int rebalance_v(int n, int c, double *V)
{
  double *tau = malloc(sizeof(double) * c);
  if (!tau)
    return BTF_ENOMEM;
  /* V row-major c x n is V^T column-major n x c: its QR gives V = R^T Q^T. */
  int rc = 0;
  if (LAPACKE_dgeqrf(LAPACK_COL_MAJOR, n, c, V, n, tau) ||
      LAPACKE_dorgqr(LAPACK_COL_MAJOR, n, c, c, V, n, tau))
    rc = BTF_ENUMERIC;
  free(tau);
  return rc;
}

/* ---- fast initialisation: rank-one weights, truncated SVD ---------------- */
/* Y (m x l) = A X or Z (n x l) = A^T Y with A = diag(a) D^ diag(b)
 * (0 where masked), streamed over row blocks of D; float32 SGEMM. */
static int apply_A(const btf_wlra__prob_t *P, const float *a, const float *b, int l,
                   const float *X, float *Y, int trans)
{
  const int m = P->m, n = P->n;
  int rb = (int)(((size_t)1 << 22) / (size_t)n);
  if (rb < 8) rb = 8;
  if (rb > 256) rb = 256;
  float *B = btf_alloc(sizeof(float) * (size_t)rb * n);
  if (!B)
    return BTF_ENOMEM;
  const float inv = (float)P->inv_scale;
  if (trans)
    memset(Y, 0, sizeof(float) * (size_t)n * l);
  for (int ib = 0; ib < m; ib += rb) {
    int nr = m - ib < rb ? m - ib : rb;
    for (int r = 0; r < nr; r++) {
      const float *d = P->D + (size_t)(ib + r) * P->ldd;
      const float *sv = P->S ? P->S + (size_t)(ib + r) * P->ldd : NULL;
      float *o = B + (size_t)r * n, ar = a[ib + r];
      for (int j = 0; j < n; j++)
        o[j] = isfinite(d[j]) && (!sv || isfinite(sv[j])) ? ar * (d[j] * inv) * b[j] : 0.f;
    }
    if (!trans)
      cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, nr, l, n, 1.f, B, n, X, l,
                  0.f, Y + (size_t)ib * l, l);
    else
      cblas_sgemm(CblasRowMajor, CblasTrans, CblasNoTrans, n, l, nr, 1.f, B, n,
                  X + (size_t)ib * l, l, 1.f, Y, l);
  }
  btf_free(B);
  return 0;
}

/* Orthonormalise the columns of Y (K x l row-major float) in float64. */
static int orth_cols(float *Y, int K, int l)
{
  double *A = malloc(sizeof(double) * (size_t)K * l), *tau = malloc(sizeof(double) * l);
  int rc = 0;
  if (!A || !tau) {
    rc = BTF_ENOMEM;
    goto out;
  }
  for (int i = 0; i < K; i++)
    for (int k = 0; k < l; k++)
      A[i + (size_t)k * K] = Y[(size_t)i * l + k];
  if (LAPACKE_dgeqrf(LAPACK_COL_MAJOR, K, l, A, K, tau) ||
      LAPACKE_dorgqr(LAPACK_COL_MAJOR, K, l, l, A, K, tau)) {
    rc = BTF_ENUMERIC;
    goto out;
  }
  for (int i = 0; i < K; i++)
    for (int k = 0; k < l; k++)
      Y[(size_t)i * l + k] = (float)A[i + (size_t)k * K];
out:
  free(A);
  free(tau);
  return rc;
}

static int fast_init(const btf_wlra__prob_t *P, int c, uint64_t seed, double *U,
                     double *V)
{
  const int m = P->m, n = P->n;
  int l = c + 8;
  if (l > m) l = m;
  if (l > n) l = n;
  int rc = 0;
  double *ra = calloc((size_t)m, sizeof(double)), *cb = calloc((size_t)n, sizeof(double));
  size_t *rn = calloc((size_t)m, sizeof(size_t)), *cn = calloc((size_t)n, sizeof(size_t));
  float *a = malloc(sizeof(float) * m), *b = malloc(sizeof(float) * n);
  float *Y = btf_alloc(sizeof(float) * (size_t)m * l);
  float *Z = btf_alloc(sizeof(float) * (size_t)n * l);
  double *Zd = NULL, *s = NULL, *Pm = NULL, *Rt = NULL;
  if (!ra || !cb || !rn || !cn || !a || !b || !Y || !Z) {
    rc = BTF_ENOMEM;
    goto out;
  }
  /* ln w = alpha_i + beta_j by least squares over the weighted entries. */
  double tot = 0;
  size_t ntot = 0;
  for (int i = 0; i < m; i++) {
    const float *d = P->D + (size_t)i * P->ldd;
    for (int j = 0; j < n; j++) {
      double w, dh;
      if (!isfinite(d[j]))
        continue;
      entry_wd(P, (size_t)i, (size_t)j, &w, &dh);
      if (!(w > 0))
        continue;
      double lw = log(w);
      ra[i] += lw;
      rn[i]++;
      cb[j] += lw;
      cn[j]++;
    }
  }
  for (int i = 0; i < m; i++) {
    tot += ra[i];
    ntot += rn[i];
  }
  double mu = ntot ? tot / (double)ntot : 0;
  for (int i = 0; i < m; i++)
    a[i] = (float)exp(rn[i] ? ra[i] / (double)rn[i] - 0.5 * mu : 0);
  for (int j = 0; j < n; j++)
    b[j] = (float)exp(cn[j] ? cb[j] / (double)cn[j] - 0.5 * mu : 0);
  /* Randomised range finder with two power iterations. */
  uint64_t st = seed ^ 0x5851f42d4c957f2dULL;
  for (size_t k = 0; k < (size_t)n * l; k++)
    Z[k] = (float)sm64_centred(&st);
  if ((rc = apply_A(P, a, b, l, Z, Y, 0)) || (rc = orth_cols(Y, m, l)))
    goto out;
  for (int it = 0; it < 2; it++) {
    if ((rc = apply_A(P, a, b, l, Y, Z, 1)) || (rc = orth_cols(Z, n, l)) ||
        (rc = apply_A(P, a, b, l, Z, Y, 0)) || (rc = orth_cols(Y, m, l)))
      goto out;
  }
  if ((rc = apply_A(P, a, b, l, Y, Z, 1)))
    goto out;
  /* A ~ Y Z^T; SVD Z = Pm diag(s) Rt (float64). */
  Zd = malloc(sizeof(double) * (size_t)n * l);
  s = malloc(sizeof(double) * l);
  Pm = malloc(sizeof(double) * (size_t)n * l);
  Rt = malloc(sizeof(double) * (size_t)l * l);
  if (!Zd || !s || !Pm || !Rt) {
    rc = BTF_ENOMEM;
    goto out;
  }
  for (int j = 0; j < n; j++)
    for (int k = 0; k < l; k++)
      Zd[j + (size_t)k * n] = Z[(size_t)j * l + k];
  if (LAPACKE_dgesdd(LAPACK_COL_MAJOR, 'S', n, l, Zd, n, s, Pm, n, Rt, l)) {
    rc = BTF_ENUMERIC;
    goto out;
  }
  for (int i = 0; i < m; i++)
    for (int k = 0; k < c; k++) {
      double acc = 0;
      for (int t = 0; t < l; t++)
        acc += (double)Y[(size_t)i * l + t] * Rt[k + (size_t)t * l];
      U[(size_t)i * c + k] = acc / a[i];
    }
  for (int k = 0; k < c; k++)
    for (int j = 0; j < n; j++)
      V[(size_t)k * n + j] = s[k] * Pm[j + (size_t)k * n] / b[j];
out:
  free(ra);
  free(cb);
  free(rn);
  free(cn);
  free(a);
  free(b);
  btf_free(Y);
  btf_free(Z);
  free(Zd);
  free(s);
  free(Pm);
  free(Rt);
  return rc;
}

/* ---- output: orthonormal U, orthogonal rows of V, sigma descending ------ */
static int finish(const btf_wlra__prob_t *P, int c, double *U, double *V, double scale,
                  btf_wlra_result_t *out)
{
  const int m = P->m, n = P->n;
  int rc = rebalance_u(m, n, c, U, V); /* U <- Q, V <- R V */
  double *X = NULL, *s = NULL, *Pu = NULL, *Zt = NULL;
  if (rc)
    return rc;
  X = malloc(sizeof(double) * (size_t)c * n);
  s = malloc(sizeof(double) * c);
  Pu = malloc(sizeof(double) * (size_t)c * c);
  Zt = malloc(sizeof(double) * (size_t)c * n);
  out->U = btf_alloc(sizeof(float) * (size_t)m * c);
  out->V = btf_alloc(sizeof(float) * (size_t)c * n);
  out->sigma = btf_alloc(sizeof(float) * c);
  if (!X || !s || !Pu || !Zt || !out->U || !out->V || !out->sigma) {
    rc = BTF_ENOMEM;
    goto out;
  }
  memcpy(X, V, sizeof(double) * (size_t)c * n);
  if (LAPACKE_dgesdd(LAPACK_ROW_MAJOR, 'S', c, n, X, n, s, Pu, c, Zt, n)) {
    rc = BTF_ENUMERIC;
    goto out;
  }
  for (int i = 0; i < m; i++)
    for (int k = 0; k < c; k++) {
      double acc = 0;
      for (int t = 0; t < c; t++)
        acc += U[(size_t)i * c + t] * Pu[(size_t)t * c + k];
      out->U[(size_t)i * c + k] = (float)acc;
    }
  for (int k = 0; k < c; k++) {
    out->sigma[k] = (float)(s[k] * scale);
    for (int j = 0; j < n; j++)
      out->V[(size_t)k * n + j] = (float)(s[k] * Zt[(size_t)k * n + j] * scale);
  }
out:
  free(X);
  free(s);
  free(Pu);
  free(Zt);
  return rc;
}

/* Scans D for non-finite entries; fills eps (absolute floor) per the rule in
 * the header. */
static int prepare(const float *D, int m, int n, const btf_wlra_opts_t *o,
                   size_t *n_masked, double *eps, btf_error_t *err)
{
  size_t N = (size_t)m * n, bad = 0, first = 0;
  double amax = 0;
  for (size_t k = 0; k < N; k++) {
    if (!isfinite(D[k])) {
      if (!bad) first = k;
      bad++;
    } else if (fabs(D[k]) > amax) {
      amax = fabs(D[k]);
    }
  }
  *n_masked = bad;
  if (bad && !o->mask_nonfinite)
    return btf_error_set(err, BTF_ENUMERIC,
                         "wlra: D has %zu NaN/Inf entries (first at row %zu, column "
                         "%zu); set mask_nonfinite to give them weight 0",
                         bad, first / (size_t)n, first % (size_t)n);
  if (bad == N)
    return btf_error_set(err, BTF_ENUMERIC, "wlra: D has no finite entry");
  double fr = o->floor_rel > 0 ? o->floor_rel : 1e-3;
  double med = btf_wlra__median(D, N);
  *eps = fr * med;
  if (!(*eps > 0) || !isfinite(*eps)) {
    *eps = fr * amax;
    if (!(*eps > 0) || !isfinite(*eps))
      *eps = 1.0;
    BTF_WARN("wlra", "median(D) = %g is not positive; floor eps = %g", med, *eps);
  }
  return 0;
}

static int wlra_train(const float *D, int n_lv, int n_tx, const btf_wlra_opts_t *o,
             btf_wlra_result_t *out, btf_error_t *err)
{
  if (!D || !o || !out || n_lv <= 0 || n_tx <= 0)
    return btf_error_set(err, BTF_EINVAL, "wlra: bad arguments");
  if (o->method != BTF_WLRA_REFERENCE && o->method != BTF_WLRA_FAST)
    return btf_error_set(err, BTF_EINVAL, "wlra: unknown method %d", o->method);
  if (o->rank <= 0)
    return btf_error_set(err, BTF_EINVAL, "wlra: rank %d must be positive", o->rank);
  if (o->max_iter < 0)
    return btf_error_set(err, BTF_EINVAL, "wlra: max_iter %d < 0", o->max_iter);
  memset(out, 0, sizeof *out);
  const int m = n_lv, n = n_tx;
  int c = o->rank;
  int cmax = m < n ? m : n;
  if (c > cmax) {
    BTF_WARN("wlra", "rank %d > min(n_lv, n_tx) = %d: clamped to %d", c, cmax, cmax);
    c = cmax;
  }
  const double t0 = btf_now_s();
  double eps = 1.0;
  size_t n_masked = 0;
  int rc = prepare(D, m, n, o, &n_masked, &eps, err);
  if (rc)
    return rc;
  double fr = o->floor_rel > 0 ? o->floor_rel : 1e-3;
  const btf_robust_opts_t *ro = &o->robust;
  const int rounds = ro->rounds > 0 ? ro->rounds : 0;
  const int every = o->robust_every > 0 ? o->robust_every : 3;
  const double phi = ro->noise > eps ? ro->noise : eps;
  double scale = phi / fr; /* D^ = D / scale */
  btf_wlra__prob_t P = {D, m, n, (size_t)n, 1.0 / scale, fr, NULL};
  btf_wlra__stats_t st = {0};
  btf_robust_stats_t rs = {0};
  double *U = calloc((size_t)m * c, sizeof(double));
  double *V = calloc((size_t)c * n, sizeof(double));
  float *S = rounds ? btf_alloc(sizeof(float) * (size_t)m * n) : NULL;
  if (!U || !V || (rounds && !S)) {
    rc = btf_error_set(err, BTF_ENOMEM, "wlra: out of memory (U, V, scales)");
    goto fail;
  }
  if (rounds) {
    btf_robust__init(D, m, n, (size_t)n, phi, ro, S, &rs);
    P.S = S;
  }
  int round = 0, since = 0;
  const int fast = o->method == BTF_WLRA_FAST;
  if (fast) {
    if ((rc = fast_init(&P, c, o->seed, U, V))) {
      btf_error_set(err, rc, "wlra: initialisation failed");
      goto fail;
    }
  } else {
    uint64_t s = o->seed;
    for (size_t k = 0; k < (size_t)m * c; k++)
      U[k] = sm64_centred(&s);
  }
  double obj, prev;
  if ((rc = objective(&P, c, U, V, &obj)))
    goto nomem;
  if (o->trace_csv)
    fprintf(o->trace_csv, "iter,time_s,objective\n0,%.6f,%.9g\n", btf_now_s() - t0, obj);
  btf_progress_t pg;
  if (o->progress)
    btf_progress_begin(&pg, fast ? "wlra fast" : "wlra reference", o->max_iter);
  int it = 0;
  while (it < o->max_iter) {
    prev = obj;
    if (fast) {
      if ((rc = btf_wlra__vstep(&P, c, U, V, 0, n, &st)) || (rc = rebalance_v(n, c, V)) ||
          (rc = btf_wlra__ustep(&P, c, V, U, 0, m, &st)) ||
          (rc = rebalance_u(m, n, c, U, V)))
        goto nomem;
    } else {
      if ((rc = ref_vstep(&P, c, U, V, &st)) || (rc = ref_ustep(&P, c, V, U, &st)))
        goto nomem;
    }
    it++;
    since++;
    /* A reweighting round every `every` sweeps, and at once where the fit
     * has converged under the current weights; the objective is then that
     * of the new weights, so convergence is judged afresh. */
    int reweighted = 0;
    if ((rc = objective(&P, c, U, V, &obj)))
      goto nomem;
    if (round < rounds && it < o->max_iter &&
        (since >= every || (o->tol_rel > 0 && prev - obj < o->tol_rel * prev))) {
      if ((rc = btf_robust__reweight(D, m, n, (size_t)n, U, V, c, scale, phi, ro, S, &rs)) ||
          (rc = objective(&P, c, U, V, &obj)))
        goto nomem;
      round++;
      since = 0;
      reweighted = 1;
    }
    double t = btf_now_s() - t0;
    if (o->trace_csv) {
      fprintf(o->trace_csv, "%d,%.6f,%.9g\n", it, t, obj);
      fflush(o->trace_csv);
    }
    if (o->progress)
      btf_progress_update(&pg, it);
    if (o->time_limit_s > 0 && t >= o->time_limit_s)
      break;
    if (!reweighted && fast && o->tol_rel > 0 && prev - obj < o->tol_rel * prev)
      break;
  }
  if (rounds)
    BTF_DBG("wlra", "weight model: %d rounds, %zu of %zu entries rejected, %zu down-weighted "
            "(cut %.3g)", round, rs.rejected, rs.n, rs.downweighted, rs.cut);
  if (o->progress)
    btf_progress_end(&pg);
  BTF_DBG("wlra", "%s: %d sweeps, %ld solves, %ld rebuilt in float64, %ld regularised",
          fast ? "fast" : "reference", it, st.n_solve, st.n_refine64, st.n_ridge);
  if ((rc = finish(&P, c, U, V, scale, out)))
    goto nomem;
  out->n_lv = m;
  out->n_tx = n;
  out->c = c;
  out->objective = obj;
  out->iters = it;
  out->seconds = btf_now_s() - t0;
  out->n_masked = n_masked;
  out->robust = rs;
  free(U);
  free(V);
  btf_free(S);
  return 0;
nomem:
  if (rc == BTF_ENOMEM)
    btf_error_set(err, rc, "wlra: out of memory");
  else
    btf_error_set(err, rc, "wlra: a factorisation failed (%s)", btf_strerror(rc));
fail:
  free(U);
  free(V);
  btf_free(S);
  btf_wlra_result_free(out);
  return rc;
}

/* Training: its BLAS on one thread (serial.c says why). */
int btf_wlra(const float *D, int n_lv, int n_tx, const btf_wlra_opts_t *o,
             btf_wlra_result_t *out, btf_error_t *err)
{
  btf_blas_serial_enter();
  int rc = wlra_train(D, n_lv, n_tx, o, out, err);
  btf_blas_serial_leave();
  return rc;
}


/* ---- weighted projection ------------------------------------------------- */
/* The fast V-step on B: float32 Khatri-Rao Grams, float64 Cholesky, float64
 * rebuild below rcond 1e-6, ridge (-> minimum-norm in Jacobi-scaled
 * coordinates) for a rank-deficient basis or a column whose weighted basis
 * is singular; a coefficient whose weighted basis column is exactly zero
 * is 0. NaN/Inf entries of B get weight 0. eps <= 0 with median(B) <= 0 is
 * BTF_ENUMERIC (no floor can be derived; pass eps). ro NULL or rounds 0:
 * the plain relative model (weights from B); else robust.c's model, with
 * its counts in *st (may be NULL). */
static int project(const float *U, int n_lv, int d, const float *B, int n_tx, double eps,
                   const btf_robust_opts_t *ro, float *V, btf_robust_stats_t *rst,
                   btf_error_t *err)
{
  if (!U || !B || !V || n_lv <= 0 || d <= 0 || n_tx <= 0)
    return btf_error_set(err, BTF_EINVAL, "project: bad arguments");
  size_t N = (size_t)n_lv * n_tx;
  if (!(eps > 0)) {
    double med = btf_wlra__median(B, N);
    eps = 1e-3 * med;
    if (!(eps > 0) || !isfinite(eps))
      return btf_error_set(err, BTF_ENUMERIC,
                           "project: median(B) = %g gives no positive floor; pass eps",
                           med);
  }
  const int rounds = ro && ro->rounds > 0 ? ro->rounds : 0;
  const double phi = ro && ro->noise > eps ? ro->noise : eps;
  const double fr = 1e-3, scale = phi / fr;
  btf_wlra__prob_t P = {B, n_lv, n_tx, (size_t)n_tx, 1.0 / scale, fr, NULL};
  btf_wlra__stats_t st = {0};
  btf_robust_stats_t rs = {0};
  double *Ud = malloc(sizeof(double) * (size_t)n_lv * d);
  double *Vd = malloc(sizeof(double) * (size_t)d * n_tx);
  float *S = rounds ? btf_alloc(sizeof(float) * N) : NULL;
  int rc = 0;
  if (!Ud || !Vd || (rounds && !S)) {
    rc = btf_error_set(err, BTF_ENOMEM, "project: out of memory");
    goto out;
  }
  for (size_t k = 0; k < (size_t)n_lv * d; k++)
    Ud[k] = U[k];
  if (rounds) {
    btf_robust__init(B, n_lv, n_tx, (size_t)n_tx, phi, ro, S, &rs);
    P.S = S;
  }
  for (int round = 0; round <= rounds; round++) {
    if (round > 0 &&
        (rc = btf_robust__reweight(B, n_lv, n_tx, (size_t)n_tx, Ud, Vd, d, scale, phi, ro, S,
                                   &rs)))
      break;
    if ((rc = btf_wlra__vstep(&P, d, Ud, Vd, 0, n_tx, &st)))
      break;
  }
  if (rc) {
    btf_error_set(err, rc, "project: out of memory");
    goto out;
  }
  for (size_t k = 0; k < (size_t)d * n_tx; k++)
    V[k] = (float)(Vd[k] * scale);
  if (st.n_ridge)
    BTF_DBG("wlra", "project: %ld of %ld columns rank-deficient (ridge)", st.n_ridge,
            st.n_solve);
  if (rounds)
    BTF_DBG("wlra", "project: %zu of %zu entries rejected, %zu down-weighted (cut %.3g)",
            rs.rejected, rs.n, rs.downweighted, rs.cut);
out:
  if (rst)
    *rst = rs;
  free(Ud);
  free(Vd);
  btf_free(S);
  return rc;
}

int btf_project_weighted(const float *U, int n_lv, int d, const float *B, int n_tx,
                         double eps, float *V, btf_error_t *err)
{
  return project(U, n_lv, d, B, n_tx, eps, NULL, V, NULL, err);
}

int btf_project_robust(const float *U, int n_lv, int d, const float *B, int n_tx,
                       const btf_robust_opts_t *o, float *V, btf_robust_stats_t *st,
                       btf_error_t *err)
{
  btf_robust_opts_t def;
  if (!o) {
    btf_robust_opts_default(&def);
    o = &def;
  }
  return project(U, n_lv, d, B, n_tx, o->noise, o, V, st, err);
}
