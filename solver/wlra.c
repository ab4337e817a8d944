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
  if (!Uf || !KR || !G || !R || !Q || !vb || !okb || !fail || btf_wlra__solve_ws_init(&sw, c) ||
      btf_wlra__solve_batch_init(&sb, c)) {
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
    btf_wlra__spd_solve_batch(&sb, G, (size_t)nc, R, (size_t)nc, nc, vb, okb, BTF_WLRA__TAU32, st);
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
    rc = btf_wlra__vstep_rebuild64(P, c, U, fail, nfail, V, &sw, st);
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
  btf_wlra__solve_ws_free(&sw);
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
  if (!v || !ok || btf_wlra__solve_ws_init(&sw, c) || btf_wlra__solve_batch_init(&sb, c)) {
    free(v);
    free(ok);
    btf_wlra__solve_ws_free(&sw);
    btf_free(sb.A);
    return BTF_ENOMEM;
  }
  btf_wlra__spd_solve_batch(&sb, Gf, (size_t)(i1 - i0), Rf, (size_t)(i1 - i0), i1 - i0,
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
      btf_wlra__gram64(&sw, Z, y, n);
      st->n_refine64++;
      btf_wlra__spd_solve(&sw, v, BTF_WLRA__TAU64, 1, st);
      memcpy(U + (size_t)i * c, v, sizeof(double) * c);
    }
  }
  free(Z);
  free(y);
  free(v);
  free(ok);
  btf_free(sb.A);
  btf_wlra__solve_ws_free(&sw);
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

/* ---- one material over processes (solver.h btf_wlra_comm_t) -------------- */
typedef struct {
  const btf_wlra_comm_t *cm;
  int *row_off, *col_off; /* size + 1 each: each process's whole Gram blocks */
  double *Vt;             /* n x c: V's columns as rows, what the gather moves */
} dist_t;

static void dist_free(dist_t *d)
{
  free(d->row_off), free(d->col_off), free(d->Vt);
  memset(d, 0, sizeof *d);
}

static int dist_init(dist_t *d, const btf_wlra_comm_t *cm, int m, int n, int c)
{
  memset(d, 0, sizeof *d);
  d->cm = cm;
  d->row_off = malloc(sizeof(int) * (size_t)(cm->size + 1));
  d->col_off = malloc(sizeof(int) * (size_t)(cm->size + 1));
  d->Vt = malloc(sizeof(double) * (size_t)n * c);
  if (!d->row_off || !d->col_off || !d->Vt) {
    dist_free(d);
    return BTF_ENOMEM;
  }
  /* whole Gram blocks (UB_ROWS rows of the U step, VB_COLS columns of the
   * V step) to each process, as evenly as they go: a block is then the
   * same computation, to the bit, as in one process, so the fit is one
   * process's up to the objective's order of summation. A process may
   * get none (fewer blocks than processes). */
  const long long nbr = (m + UB_ROWS - 1) / UB_ROWS, nbc = (n + VB_COLS - 1) / VB_COLS;
  for (int p = 0; p <= cm->size; p++) {
    const long long r = p * nbr / cm->size * UB_ROWS, q = p * nbc / cm->size * VB_COLS;
    d->row_off[p] = (int)(r < m ? r : m);
    d->col_off[p] = (int)(q < n ? q : n);
  }
  return 0;
}

int btf_wlra_comm_agree(const btf_wlra_comm_t *cm, int rc)
{
  double bad = rc != 0;
  const int rs = cm->sum(cm->user, &bad, 1);
  return rc ? rc : rs ? rs : bad > 0 ? BTF_EIO : 0;
}

/* this process's columns of V (c x n) to every process; rc as the hook's */
static int dist_gather_v(dist_t *d, int n, int c, double *V, int rc)
{
  const int j0 = d->col_off[d->cm->rank], j1 = d->col_off[d->cm->rank + 1];
  for (int j = j0; j < j1 && !rc; j++)
    for (int a = 0; a < c; a++) d->Vt[(size_t)j * c + a] = V[(size_t)a * n + j];
  rc = d->cm->gather(d->cm->user, d->Vt, c, d->col_off, rc);
  for (int j = 0; j < n && !rc; j++)
    for (int a = 0; a < c; a++) V[(size_t)a * n + j] = d->Vt[(size_t)j * c + a];
  return rc;
}

/* The objective over every process (each sums its rows), and the stop that
 * any process asks for (its time limit), agreed by all; rc_local: this
 * process's outcome so far, agreed too (a failed process still takes part,
 * so none waits on it). Without d: objective() and stop = want_stop. */
static int objective_all(const btf_wlra__prob_t *P, int c, const double *U, const double *V,
                         dist_t *d, int rc_local, int want_stop, double *obj, int *stop)
{
  if (!d) {
    *stop = want_stop;
    return rc_local ? rc_local : objective(P, c, U, V, obj);
  }
  double s = 0;
  size_t cnt = 0;
  const int r = d->cm->rank;
  int rc = rc_local || d->row_off[r] == d->row_off[r + 1]
               ? rc_local
               : btf_wlra__objective_block(P, c, U, V, d->row_off[r], d->row_off[r + 1], 0,
                                           P->n, &s, &cnt);
  double x[4] = {s, (double)cnt, rc != 0, want_stop != 0};
  const int rs = d->cm->sum(d->cm->user, x, 4);
  if (rs) return rc ? rc : rs;
  if (x[2] > 0) return rc ? rc : BTF_EIO;
  *obj = x[1] > 0 ? sqrt(x[0] / x[1]) : 0.0;
  *stop = x[3] > 0;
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
  const btf_wlra_comm_t *cm = o->comm && o->comm->size > 1 ? o->comm : NULL;
  if (cm && (o->method != BTF_WLRA_FAST || cm->rank < 0 || cm->rank >= cm->size ||
             !cm->gather || !cm->sum))
    return btf_error_set(err, BTF_EINVAL, "wlra: over processes only the fast method, with "
                         "both hooks and a rank in 0..size-1 (rank %d of %d)", cm->rank,
                         cm->size);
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
  dist_t dd = {0}, *dp = NULL;
  /* the processes' blocks: columns for the V step, rows for the U step */
  int i0 = 0, i1 = m, j0 = 0, j1 = n;
  rc = !U || !V || (rounds && !S) || (cm && dist_init(&dd, cm, m, n, c)) ? BTF_ENOMEM : 0;
  /* over processes every one leaves together, so none waits on this one */
  if (cm) rc = btf_wlra_comm_agree(cm, rc);
  if (rc) {
    btf_error_set(err, rc, rc == BTF_ENOMEM ? "wlra: out of memory (U, V, scales)"
                                            : "wlra: another process failed");
    goto fail;
  }
  if (cm) {
    dp = &dd;
    i0 = dd.row_off[cm->rank], i1 = dd.row_off[cm->rank + 1];
    j0 = dd.col_off[cm->rank], j1 = dd.col_off[cm->rank + 1];
  }
  if (rounds) {
    btf_robust__init(D, m, n, (size_t)n, phi, ro, S, &rs);
    P.S = S;
  }
  int round = 0, since = 0;
  const int fast = o->method == BTF_WLRA_FAST;
  if (fast) {
    rc = btf_wlra__fast_init(&P, c, o->seed, U, V);
    if (cm) rc = btf_wlra_comm_agree(cm, rc);
    if (rc) {
      btf_error_set(err, rc, "wlra: initialisation failed");
      goto fail;
    }
  } else {
    uint64_t s = o->seed;
    for (size_t k = 0; k < (size_t)m * c; k++)
      U[k] = sm64_centred(&s);
  }
  double obj, prev;
  int stop = 0;
  if ((rc = objective_all(&P, c, U, V, dp, 0, 0, &obj, &stop)))
    goto nomem;
  if (o->trace_csv)
    fprintf(o->trace_csv, "iter,time_s,objective\n0,%.6f,%.9g\n", btf_now_s() - t0, obj);
  btf_progress_t pg;
  if (o->progress)
    btf_progress_begin(&pg, fast ? "wlra fast" : "wlra reference", o->max_iter);
  int it = 0;
  while (it < o->max_iter) {
    prev = obj;
    if (fast && dp) {
      /* each half-step on this process's block, then its rows to all; a
       * failure is agreed at the next exchange, so every process leaves
       * together */
      rc = j1 > j0 ? btf_wlra__vstep(&P, c, U, V, j0, j1, &st) : 0;
      if ((rc = dist_gather_v(dp, n, c, V, rc)))
        goto nomem;
      rc = rebalance_v(n, c, V);
      if (!rc && i1 > i0) rc = btf_wlra__ustep(&P, c, V, U, i0, i1, &st);
      if ((rc = cm->gather(cm->user, U, c, dd.row_off, rc)))
        goto nomem;
      rc = rebalance_u(m, n, c, U, V); /* agreed by the objective below */
    } else if (fast) {
      if ((rc = btf_wlra__vstep(&P, c, U, V, 0, n, &st)) || (rc = rebalance_v(n, c, V)) ||
          (rc = btf_wlra__ustep(&P, c, V, U, 0, m, &st)) ||
          (rc = rebalance_u(m, n, c, U, V)))
        goto nomem;
    } else {
      if ((rc = btf_wlra__ref_vstep(&P, c, U, V, &st)) || (rc = btf_wlra__ref_ustep(&P, c, V, U, &st)))
        goto nomem;
    }
    it++;
    since++;
    /* A reweighting round every `every` sweeps, and at once where the fit
     * has converged under the current weights; the objective is then that
     * of the new weights, so convergence is judged afresh. */
    int reweighted = 0;
    /* over processes the time limit is any one's, agreed with the objective */
    const int late = dp && o->time_limit_s > 0 && btf_now_s() - t0 >= o->time_limit_s;
    if ((rc = objective_all(&P, c, U, V, dp, rc, late, &obj, &stop)))
      goto nomem;
    if (round < rounds && it < o->max_iter &&
        (since >= every || (o->tol_rel > 0 && prev - obj < o->tol_rel * prev))) {
      int st2 = 0;
      /* the weight model on the whole material, alike on every process */
      rc = btf_robust__reweight(D, m, n, (size_t)n, U, V, c, scale, phi, ro, S, &rs);
      if ((rc = objective_all(&P, c, U, V, dp, rc, 0, &obj, &st2)))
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
    if (dp ? stop : o->time_limit_s > 0 && t >= o->time_limit_s)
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
  out->solves = st.n_solve;
  free(U);
  free(V);
  btf_free(S);
  dist_free(&dd);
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
  dist_free(&dd);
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
