/* logbasis.c — prior art: the log-mapped SVD basis of Nielsen, Jensen and
 * Ramamoorthi (2015), kept as the baseline our relative-L2 basis must beat.
 *
 * Model. Training data D_1..D_M (each n_lv x n_tx, float32, row-major) are
 * clamped at 0 (negative radiance is sensor noise and has no logarithm) and
 * mapped entrywise to
 *     y = ln((max(x, 0) + eps) / (ref_i + eps))
 * with
 *   eps   = 1e-3 * median of all training entries of all materials (raw
 *           values, exact median; the same 1e-3 floor as the metrics), and
 *   ref_i = max(0, median of row i over every training column of every
 *           material) — a per-row reference that removes the huge
 *           light/view dependent dynamic range before the SVD.
 * The basis U (n_lv x d) is the top-d left singular vectors of the mapped
 * matrix Y = [Y_1 ... Y_M] (n_lv x N, N = M * n_tx), sigma its singular
 * values. Projection is plain least squares in log space:
 *     Bh = exp(U U^T y(B)) (ref + eps) - eps.
 *
 * Invariants: U has orthonormal columns (to float32 rounding), sigma is
 * descending and > 0, lb->d <= the d asked for (clamped to the numerical
 * rank, see below), eps > 0.
 *
 * How the SVD is computed, and in which precision. Y is never stored (883 MB
 * in float32 at `small`). With m = min(n_lv, N) we accumulate the m x m Gram
 * of the narrow side in float64 by streaming blocks of Y through dsyrk:
 *   N <= n_lv (the `small` preset: N = 8448 < n_lv = 26136): G = Y^T Y over
 *       row blocks; its top eigenvectors W give U = Y W Sigma^-1 in a second
 *       streaming pass, re-orthonormalised by a Householder QR (below);
 *   n_lv < N (the `paper` preset): C = Y Y^T over column blocks; its top
 *       eigenvectors are U directly.
 * Why float64: a Gram squares the condition number. Its entries carry a
 * relative rounding error ~ n u, so sigma_i is resolved only down to
 * ~ sigma_1 sqrt((n_lv + N) u). In float64 (u = 1.1e-16) that is ~3e-6 sigma_1
 * at `small`; in float32 it would be ~0.04 sigma_1, useless. The float32 input
 * already perturbs Y by ~6e-8 |Y| entrywise, so float64 costs us nothing the
 * data could have given. Eigenpairs come from LAPACKE_dsyevr (range "I": only
 * the top k are computed).
 * Numerical rank: eigenvalues with lambda_i <= lambda_1 (n_lv + N) DBL_EPSILON
 * are below what the float64 Gram can resolve and are dropped; if fewer than
 * d remain, lb->d is clamped to that rank (logged at INFO). Sign: each column
 * of U is flipped so that its entry of largest magnitude is positive, so the
 * basis is deterministic.
 * Re-orthonormalisation (N <= n_lv only): U = Y W Sigma^-1 loses
 * orthogonality like u sigma_1^2 / (sigma_i sigma_j) — up to 1e-5 at the rank
 * cut — so a QR (dgeqrf + dorgqr) restores it; the QR keeps the span of every
 * leading set of columns, the diagonal of R is ~1, and we keep Q's column
 * signs aligned with U's.
 *
 * Cost (flops): Gram n_lv N m; eigensolver O(m^3) (tridiagonal reduction
 * ~4/3 m^3); second pass 2 n_lv N k; QR ~4 n_lv k^2; medians O(n_lv N)
 * expected. Memory: m^2 doubles (0.57 GB at `small`; 5.5 GB at `paper`, where
 * a randomised range finder would be the next step) plus ~32 MB blocks.
 * Data are read 6 times (validation, 4 radix-select passes for the exact
 * global median, per-row medians) plus once or twice for the Gram and U.
 *
 * Projection runs in float64 (mapping, U^T y and U v through dgemm) on
 * column blocks, so its error is rounding of the float32 result only; Bh may
 * alias B.
 */
#include "solver.h"

#include <cblas.h>
#include <float.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define SUB "logbasis"
#define BLOCK_BYTES ((size_t)32 << 20)

/* ---- exact median of all training entries by a two-pass radix select ------
 * A float's bits, with the sign bit flipped for positives and all bits for
 * negatives, sort like the float. Pass 1 counts the high 16 key bits, pass 2
 * the low 16 bits of entries in the chosen high bucket: exact, O(1) memory.
 */
static inline uint32_t fkey(float f)
{
  uint32_t b;
  memcpy(&b, &f, sizeof b);
  return (b & 0x80000000u) ? ~b : (b | 0x80000000u);
}

static inline float fkey_inv(uint32_t k)
{
  uint32_t b = (k & 0x80000000u) ? (k & 0x7fffffffu) : ~k;
  float f;
  memcpy(&f, &b, sizeof f);
  return f;
}

static float radix_kth(int n_mat, const float *const *D, size_t n_each, uint64_t k,
                       uint64_t *cnt /* 65536 */)
{
  memset(cnt, 0, 65536 * sizeof *cnt);
  for (int m = 0; m < n_mat; m++)
    for (size_t i = 0; i < n_each; i++) cnt[fkey(D[m][i]) >> 16]++;
  uint32_t hi = 0;
  for (uint64_t cum = 0;; hi++) {
    if (cum + cnt[hi] > k) {
      k -= cum;
      break;
    }
    cum += cnt[hi];
  }
  memset(cnt, 0, 65536 * sizeof *cnt);
  for (int m = 0; m < n_mat; m++)
    for (size_t i = 0; i < n_each; i++) {
      uint32_t key = fkey(D[m][i]);
      if ((key >> 16) == hi) cnt[key & 0xffffu]++;
    }
  uint32_t lo = 0;
  for (uint64_t cum = 0;; lo++) {
    if (cum + cnt[lo] > k) break;
    cum += cnt[lo];
  }
  return fkey_inv(hi << 16 | lo);
}


static inline double logmap(float x, double eps, double lref)
{
  return log((x > 0 ? (double)x : 0.0) + eps) - lref;
}

/* Rows i0..i0+rb of the mapped training matrix [y(D_0) ... y(D_{n-1})]
 * (each n_mat * n_tx wide) into blk, float64. */
static void map_rows(const float *const *D, int n_mat, int n_tx, int i0, int rb, double eps,
                     const double *lref, double *blk)
{
  size_t N = (size_t)n_mat * n_tx;
  for (int i = 0; i < rb; i++)
    for (int m = 0; m < n_mat; m++) {
      const float *src = D[m] + (size_t)(i0 + i) * n_tx;
      double *dst = blk + (size_t)i * N + (size_t)m * n_tx;
      for (int j = 0; j < n_tx; j++) dst[j] = logmap(src[j], eps, lref[i0 + i]);
    }
}

/* Makes the entry of largest magnitude of each column of U (n x k, row-major,
 * leading dimension k) positive. */
static void fix_signs(double *U, int n, int k)
{
  for (int c = 0; c < k; c++) {
    double best = 0;
    for (int i = 0; i < n; i++)
      if (fabs(U[(size_t)i * k + c]) > fabs(best)) best = U[(size_t)i * k + c];
    if (best < 0)
      for (int i = 0; i < n; i++) U[(size_t)i * k + c] = -U[(size_t)i * k + c];
  }
}

void btf_logbasis_free(btf_logbasis_t *lb)
{
  if (!lb) return;
  btf_free(lb->U);
  btf_free(lb->sigma);
  btf_free(lb->ref);
  memset(lb, 0, sizeof *lb);
}

/* Leave-one-material-out residual from the tall Gram G = YᵀY (N x N, upper
 * triangle): for each of up to LOO_MAX held-out materials (material k n_mat
 * / n_loo), the top-k eigenpairs of the others' principal block give their
 * basis U' = Y' W Λ^-1/2, and the held-out columns' residual outside it is
 * tr(G_mm) - |Λ^-1/2 Wᵀ G_m'm|²: no pass over the data. The mapping (eps,
 * ref) stays the full training's. *loo_ms: the mean residual per entry
 * (over n_lv n_tx), 0 if n_mat < 3. */
#define LOO_MAX 6
/* The held-out residual costs LOO_MAX eigensolvers of the Gram's order:
 * under a second at `tiny` (288), 2-3 min at `small` (a 2,560-column Gram
 * per held-out material, 11 leathers), where it doubled the training. Above
 * this order it is not computed and the training's residual stands in: at
 * `small` the two read alike (0.0487 against a held-out leather's 0.050,
 * docs/design.md). */
#define LOO_GRAM_MAX 2048
static int loo_residual(const double *G, int N, int n_mat, int n_tx, int n_lv, int d,
                        double *loo_ms)
{
  *loo_ms = 0;
  if (n_mat < 3) return 0;
  const int n_loo = n_mat < LOO_MAX ? n_mat : LOO_MAX, No = N - n_tx;
  const int k = d < No ? d : No;
  double *Gs = malloc(sizeof(double) * (size_t)No * No);
  double *B = malloc(sizeof(double) * (size_t)No * n_tx);
  double *Wc = malloc(sizeof(double) * (size_t)No * k), *w = malloc(sizeof(double) * No);
  double *P = malloc(sizeof(double) * (size_t)k * n_tx);
  int *idx = malloc(sizeof(int) * No);
  lapack_int *sup = malloc(sizeof(lapack_int) * 2 * (size_t)k);
  int rc = !Gs || !B || !Wc || !w || !P || !idx || !sup ? BTF_ENOMEM : 0;
#define GSYM(i, j) ((i) <= (j) ? G[(size_t)(i) * N + (j)] : G[(size_t)(j) * N + (i)])
  double sum = 0;
  for (int t = 0; !rc && t < n_loo; t++) {
    const int m = (int)((long)t * n_mat / n_loo), c0 = m * n_tx;
    for (int j = 0, o = 0; j < N; j++)
      if (j < c0 || j >= c0 + n_tx) idx[o++] = j;
    for (int a = 0; a < No; a++)
      for (int b = a; b < No; b++) Gs[(size_t)a * No + b] = GSYM(idx[a], idx[b]);
    for (int a = 0; a < No; a++)
      for (int c = 0; c < n_tx; c++) B[(size_t)a * n_tx + c] = GSYM(idx[a], c0 + c);
    double tr = 0;
    for (int c = 0; c < n_tx; c++) tr += GSYM(c0 + c, c0 + c);
    lapack_int found = 0;
    /* row-major upper = column-major lower, as the basis's own solve */
    if (LAPACKE_dsyevr(LAPACK_COL_MAJOR, 'V', 'I', 'L', No, Gs, No, 0, 0, No - k + 1, No, 0.0,
                       &found, w, Wc, No, sup) ||
        found != k) {
      rc = BTF_ENUMERIC;
      break;
    }
    /* P = Wᵀ B (k x n_tx); Wc's column c is row c of Wc in column-major */
    cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, k, n_tx, No, 1.0, Wc, No, B, n_tx,
                0.0, P, n_tx);
    const double tol = w[k - 1] * (double)(n_lv + No) * DBL_EPSILON;
    double kept = 0;
    for (int c = 0; c < k; c++) {
      if (!(w[c] > tol)) continue;
      double q = 0;
      for (int j = 0; j < n_tx; j++) q += P[(size_t)c * n_tx + j] * P[(size_t)c * n_tx + j];
      kept += q / w[c];
    }
    sum += fmax(tr - kept, 0) / ((double)n_lv * n_tx);
  }
#undef GSYM
  if (!rc) *loo_ms = sum / n_loo;
  free(Gs), free(B), free(Wc), free(w), free(P), free(idx), free(sup);
  return rc;
}

/* The same from the wide Gram G = YYᵀ (n_lv x n_lv, upper triangle): the
 * others' Gram is G - Y_m Y_mᵀ (the held-out material mapped again, n_lv x
 * n_tx), its top-k eigenvectors are their basis, and the held-out residual
 * is |Y_m|² - |U'ᵀ Y_m|². */
static int loo_residual_wide(const double *G, const float *const *D, int n_mat, int n_tx,
                             int n_lv, int d, double eps, const double *lref, double *loo_ms)
{
  *loo_ms = 0;
  if (n_mat < 3) return 0;
  const int n_loo = n_mat < LOO_MAX ? n_mat : LOO_MAX, k = d < n_lv ? d : n_lv;
  double *Gm = malloc(sizeof(double) * (size_t)n_lv * n_lv);
  double *Ym = malloc(sizeof(double) * (size_t)n_lv * n_tx);
  double *Wc = malloc(sizeof(double) * (size_t)n_lv * k), *w = malloc(sizeof(double) * n_lv);
  double *P = malloc(sizeof(double) * (size_t)k * n_tx);
  lapack_int *sup = malloc(sizeof(lapack_int) * 2 * (size_t)k);
  int rc = !Gm || !Ym || !Wc || !w || !P || !sup ? BTF_ENOMEM : 0;
  double sum = 0;
  for (int t = 0; !rc && t < n_loo; t++) {
    const int m = (int)((long)t * n_mat / n_loo);
    double tot = 0;
    for (int i = 0; i < n_lv; i++)
      for (int j = 0; j < n_tx; j++) {
        const double y = logmap(D[m][(size_t)i * n_tx + j], eps, lref[i]);
        Ym[(size_t)i * n_tx + j] = y;
        tot += y * y;
      }
    memcpy(Gm, G, sizeof(double) * (size_t)n_lv * n_lv);
    cblas_dsyrk(CblasRowMajor, CblasUpper, CblasNoTrans, n_lv, n_tx, -1.0, Ym, n_tx, 1.0, Gm,
                n_lv);
    lapack_int found = 0;
    if (LAPACKE_dsyevr(LAPACK_COL_MAJOR, 'V', 'I', 'L', n_lv, Gm, n_lv, 0, 0, n_lv - k + 1, n_lv,
                       0.0, &found, w, Wc, n_lv, sup) ||
        found != k) {
      rc = BTF_ENUMERIC;
      break;
    }
    /* P = U'ᵀ Y_m, U' the eigenvectors (rows of Wc in row-major terms) */
    cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, k, n_tx, n_lv, 1.0, Wc, n_lv, Ym, n_tx,
                0.0, P, n_tx);
    const double tol = w[k - 1] * (double)(n_lv + (n_mat - 1) * n_tx) * DBL_EPSILON;
    double kept = 0;
    for (int c = 0; c < k; c++) {
      if (!(w[c] > tol)) continue;
      for (int j = 0; j < n_tx; j++) kept += P[(size_t)c * n_tx + j] * P[(size_t)c * n_tx + j];
    }
    sum += fmax(tot - kept, 0) / ((double)n_lv * n_tx);
  }
  if (!rc) *loo_ms = sum / n_loo;
  free(Gm), free(Ym), free(Wc), free(w), free(P), free(sup);
  return rc;
}

static int logbasis_train(int n_mat, const float *const *D, int n_lv, int n_tx, int d,
                       btf_logbasis_t *out, btf_error_t *err)
{
  if (!out) return btf_error_set(err, BTF_EINVAL, "logbasis: no output");
  memset(out, 0, sizeof *out);
  if (n_mat <= 0 || !D || n_lv <= 0 || n_tx <= 0 || d <= 0)
    return btf_error_set(err, BTF_EINVAL,
                         "logbasis: bad sizes (n_mat %d, n_lv %d, n_tx %d, d %d)",
                         n_mat, n_lv, n_tx, d);
  if ((size_t)n_mat * n_tx > INT32_MAX)
    return btf_error_set(err, BTF_ERANGE, "logbasis: %d x %d columns exceed int",
                         n_mat, n_tx);
  const size_t n_each = (size_t)n_lv * n_tx;
  const int N = n_mat * n_tx;
  double x_max = 0;
  for (int m = 0; m < n_mat; m++) {
    if (!D[m]) return btf_error_set(err, BTF_EINVAL, "logbasis: material %d is NULL", m);
    for (size_t i = 0; i < n_each; i++) {
      if (!isfinite(D[m][i]))
        return btf_error_set(err, BTF_ENUMERIC,
                             "logbasis: material %d entry (row %zu, col %zu) is %g; "
                             "training data must be finite",
                             m, i / n_tx, i % n_tx, (double)D[m][i]);
      if (D[m][i] > x_max) x_max = D[m][i];
    }
  }

  const double t_start = btf_now_s();
  int rc = 0;
  double *G = NULL, *W = NULL, *w = NULL, *Ud = NULL, *blk = NULL, *lref = NULL;
  float *row = NULL;
  uint64_t *cnt = NULL;
  lapack_int *isuppz = NULL;

  /* eps from the exact median of everything. */
  const uint64_t total = (uint64_t)n_mat * n_each;
  cnt = malloc(65536 * sizeof *cnt);
  if (!cnt) { rc = BTF_ENOMEM; goto fail; }
  double med = radix_kth(n_mat, D, n_each, (total - 1) / 2, cnt);
  if (total % 2 == 0) med = 0.5 * (med + radix_kth(n_mat, D, n_each, total / 2, cnt));
  if (!(med > 0)) {
    rc = btf_error_set(err, BTF_EINVAL,
                       "logbasis: median of the training data is %g; eps = 1e-3 median "
                       "must be > 0", med);
    goto fail;
  }
  const double eps = 1e-3 * med;

  /* Per-row references; ln(ref + eps) is what the map subtracts. */
  out->ref = btf_alloc((size_t)n_lv * sizeof(float));
  lref = malloc((size_t)n_lv * sizeof *lref);
  row = malloc((size_t)N * sizeof *row);
  if (!out->ref || !lref || !row) { rc = BTF_ENOMEM; goto fail; }
  for (int i = 0; i < n_lv; i++) {
    for (int m = 0; m < n_mat; m++)
      memcpy(row + (size_t)m * n_tx, D[m] + (size_t)i * n_tx, (size_t)n_tx * sizeof *row);
    double r = btf_median_inplace_f(row, (size_t)N);
    out->ref[i] = r > 0 ? (float)r : 0.0f;
    lref[i] = log((double)out->ref[i] + eps);
  }
  free(row);
  row = NULL;

  /* Gram of the narrow side, float64, streamed. */
  const int tall = N <= n_lv; /* Y is tall: Gram Y^T Y (N x N) */
  const int msz = tall ? N : n_lv;
  G = calloc((size_t)msz * msz, sizeof *G);
  if (!G) {
    rc = btf_error_set(err, BTF_ENOMEM, "logbasis: Gram of %d x %d doubles", msz, msz);
    goto fail;
  }
  /* A block is rb full rows (tall) or cb full-height columns (wide). */
  size_t per = (size_t)(tall ? N : n_lv) * sizeof(double);
  int bl = (int)(BLOCK_BYTES / per);
  if (bl < 16) bl = 16;
  if (bl > (tall ? n_lv : n_tx)) bl = tall ? n_lv : n_tx;
  blk = malloc((size_t)bl * per);
  if (!blk) { rc = BTF_ENOMEM; goto fail; }
  if (tall) {
    for (int i0 = 0; i0 < n_lv; i0 += bl) {
      int rb = n_lv - i0 < bl ? n_lv - i0 : bl;
      map_rows(D, n_mat, n_tx, i0, rb, eps, lref, blk);
      cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, N, rb, 1.0, blk, N, 1.0, G, N);
    }
  } else {
    for (int m = 0; m < n_mat; m++)
      for (int j0 = 0; j0 < n_tx; j0 += bl) {
        int cb = n_tx - j0 < bl ? n_tx - j0 : bl;
        for (int i = 0; i < n_lv; i++) {
          const float *src = D[m] + (size_t)i * n_tx + j0;
          double *dst = blk + (size_t)i * cb;
          for (int j = 0; j < cb; j++) dst[j] = logmap(src[j], eps, lref[i]);
        }
        cblas_dsyrk(CblasRowMajor, CblasUpper, CblasNoTrans, n_lv, cb, 1.0, blk, cb, 1.0,
                    G, n_lv);
      }
  }

  const double t_gram = btf_now_s();
  /* Top k eigenpairs. G holds the upper triangle of a row-major matrix,
   * i.e. the lower triangle of the same column-major one: calling LAPACKE in
   * column-major order spares it a transposed copy of G. Eigenvalues come
   * ascending; W is filled row-major (msz x k) in descending order. */
  int k = d < msz ? d : msz;
  w = malloc((size_t)msz * sizeof *w);
  W = malloc((size_t)msz * k * sizeof *W);
  double *Wc = malloc((size_t)msz * k * sizeof *Wc);
  isuppz = malloc(2 * (size_t)k * sizeof *isuppz);
  if (!w || !W || !Wc || !isuppz) { free(Wc); rc = BTF_ENOMEM; goto fail; }
  /* the energy outside the top k, for the basis's own error (tail_ms):
   * trace of the Gram = |Y|_F², before the eigensolver overwrites it; and
   * the held-out materials' (loo_ms) */
  double trace = 0, loo_ms = 0;
  for (int i = 0; i < msz; i++) trace += G[(size_t)i * msz + i];
  /* six eigensolvers of the Gram's size: only where that is cheap (LOO_GRAM_MAX) */
  if (msz <= LOO_GRAM_MAX &&
      (rc = tall ? loo_residual(G, N, n_mat, n_tx, n_lv, d, &loo_ms)
                 : loo_residual_wide(G, D, n_mat, n_tx, n_lv, d, eps, lref, &loo_ms))) {
    if (rc == BTF_ENUMERIC)
      rc = btf_error_set(err, BTF_ENUMERIC, "logbasis: held-out eigensolver failed");
    goto fail;
  }
  lapack_int found = 0;
  lapack_int info = LAPACKE_dsyevr(LAPACK_COL_MAJOR, 'V', 'I', 'L', msz, G, msz, 0, 0,
                                   msz - k + 1, msz, 0.0, &found, w, Wc, msz, isuppz);
  free(G);
  G = NULL;
  if (info != 0 || found != k) {
    free(Wc);
    rc = btf_error_set(err, BTF_ENUMERIC, "logbasis: dsyevr failed (info %d, %d of %d)",
                       (int)info, (int)found, k);
    goto fail;
  }
  BTF_DBG(SUB, "Gram %d x %d: %.2f s to here, eigensolver %.2f s", msz, msz,
          t_gram - t_start, btf_now_s() - t_gram);
  for (int a = 0, b = k - 1; a < b; a++, b--) {
    double t = w[a]; w[a] = w[b]; w[b] = t;
  }
  for (int a = 0; a < k; a++)
    for (int i = 0; i < msz; i++) W[(size_t)i * k + a] = Wc[(size_t)(k - 1 - a) * msz + i];
  free(Wc);
  const double tol = w[0] * (double)(n_lv + N) * DBL_EPSILON;
  int rank = 0;
  while (rank < k && w[rank] > tol) rank++;
  if (rank == 0) {
    /* Y == 0: every training column equals the reference; one direction is
     * as good as any, but a basis of nothing is the honest answer. */
    rc = btf_error_set(err, BTF_ENUMERIC,
                       "logbasis: mapped training matrix is zero (all rows constant)");
    goto fail;
  }
  if (rank < d)
    BTF_INFO(SUB, "d = %d clamped to the numerical rank %d of the %d x %d mapped data",
             d, rank, n_lv, N);

  Ud = malloc((size_t)n_lv * rank * sizeof *Ud);
  if (!Ud) { rc = BTF_ENOMEM; goto fail; }
  if (!tall) {
    for (int i = 0; i < n_lv; i++)
      memcpy(Ud + (size_t)i * rank, W + (size_t)i * k, (size_t)rank * sizeof *Ud);
  } else {
    /* U = Y W Sigma^-1, second streaming pass over row blocks. */
    for (int c = 0; c < rank; c++) {
      double s = 1 / sqrt(w[c]);
      for (int j = 0; j < N; j++) W[(size_t)j * k + c] *= s;
    }
    for (int i0 = 0; i0 < n_lv; i0 += bl) {
      int rb = n_lv - i0 < bl ? n_lv - i0 : bl;
      map_rows(D, n_mat, n_tx, i0, rb, eps, lref, blk);
      cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, rb, rank, N, 1.0, blk, N, W,
                  k, 0.0, Ud + (size_t)i0 * rank, rank);
    }
    /* Householder QR; Q's column c = sign(R_cc) * (orthonormalised U_c). */
    double *tau = malloc((size_t)rank * sizeof *tau);
    double *Rd = malloc((size_t)rank * sizeof *Rd);
    if (!tau || !Rd) { free(tau); free(Rd); rc = BTF_ENOMEM; goto fail; }
    info = LAPACKE_dgeqrf(LAPACK_ROW_MAJOR, n_lv, rank, Ud, rank, tau);
    for (int c = 0; c < rank; c++) Rd[c] = Ud[(size_t)c * rank + c];
    if (!info) info = LAPACKE_dorgqr(LAPACK_ROW_MAJOR, n_lv, rank, rank, Ud, rank, tau);
    if (!info)
      for (int c = 0; c < rank; c++)
        if (Rd[c] < 0)
          for (int i = 0; i < n_lv; i++) Ud[(size_t)i * rank + c] = -Ud[(size_t)i * rank + c];
    free(tau);
    free(Rd);
    if (info) {
      rc = btf_error_set(err, BTF_ENUMERIC, "logbasis: QR failed (info %d)", (int)info);
      goto fail;
    }
  }
  fix_signs(Ud, n_lv, rank);

  out->n_cols = N;
  out->train_max = x_max;
  double kept = 0;
  for (int c = 0; c < rank; c++) kept += w[c];
  out->tail_ms = fmax(trace - kept, 0) / ((double)n_lv * N);
  out->loo_ms = loo_ms;
  out->U = btf_alloc((size_t)n_lv * rank * sizeof(float));
  out->sigma = btf_alloc((size_t)rank * sizeof(float));
  if (!out->U || !out->sigma) { rc = BTF_ENOMEM; goto fail; }
  for (size_t i = 0; i < (size_t)n_lv * rank; i++) out->U[i] = (float)Ud[i];
  for (int c = 0; c < rank; c++) out->sigma[c] = (float)sqrt(w[c]);
  out->n_lv = n_lv;
  out->d = rank;
  out->eps = eps;
  BTF_DBG(SUB, "trained d=%d on %d x %d in %.2f s, eps %.3g, sigma %.4g..%.4g", rank, n_lv,
          N, btf_now_s() - t_start, eps, sqrt(w[0]), sqrt(w[rank - 1]));
  goto done;

fail:
  if (rc == BTF_ENOMEM) btf_error_set(err, BTF_ENOMEM, "logbasis: out of memory");
  btf_logbasis_free(out);
done:
  free(cnt);
  free(lref);
  free(row);
  free(G);
  free(blk);
  free(w);
  free(W);
  free(Ud);
  free(isuppz);
  return rc;
}

/* Training: its BLAS on one thread (serial.c says why). */
int btf_logbasis_train(int n_mat, const float *const *D, int n_lv, int n_tx, int d,
                       btf_logbasis_t *out, btf_error_t *err)
{
  btf_blas_serial_enter();
  int rc = logbasis_train(n_mat, D, n_lv, n_tx, d, out, err);
  btf_blas_serial_leave();
  return rc;
}


int btf_logbasis_project(const btf_logbasis_t *lb, const float *B, int n_tx, float *Bh,
                         btf_error_t *err)
{
  if (!lb || !lb->U || !lb->ref || lb->n_lv <= 0 || lb->d <= 0 || !(lb->eps > 0))
    return btf_error_set(err, BTF_EINVAL, "logbasis: basis not trained");
  if (!B || !Bh || n_tx <= 0)
    return btf_error_set(err, BTF_EINVAL, "logbasis: bad projection arguments");
  const int n_lv = lb->n_lv, d = lb->d;
  const double eps = lb->eps;
  for (size_t i = 0; i < (size_t)n_lv * n_tx; i++)
    if (!isfinite(B[i]))
      return btf_error_set(err, BTF_ENUMERIC,
                           "logbasis: input entry (row %zu, col %zu) is %g; must be finite",
                           i / n_tx, i % n_tx, (double)B[i]);
  int cb = (int)(BLOCK_BYTES / ((size_t)n_lv * sizeof(double)));
  if (cb < 8) cb = 8;
  if (cb > n_tx) cb = n_tx;
  double *Ud = malloc((size_t)n_lv * d * sizeof *Ud);
  double *lref = malloc((size_t)n_lv * sizeof *lref);
  double *Y = malloc((size_t)n_lv * cb * sizeof *Y);
  double *V = malloc((size_t)d * cb * sizeof *V);
  int rc = 0;
  if (!Ud || !lref || !Y || !V) {
    rc = btf_error_set(err, BTF_ENOMEM, "logbasis: out of memory");
    goto done;
  }
  for (size_t i = 0; i < (size_t)n_lv * d; i++) Ud[i] = lb->U[i];
  for (int i = 0; i < n_lv; i++) lref[i] = log((double)lb->ref[i] + eps);
  for (int j0 = 0; j0 < n_tx && !rc; j0 += cb) {
    int nb = n_tx - j0 < cb ? n_tx - j0 : cb;
    for (int i = 0; i < n_lv; i++) {
      const float *src = B + (size_t)i * n_tx + j0;
      for (int j = 0; j < nb; j++) Y[(size_t)i * nb + j] = logmap(src[j], eps, lref[i]);
    }
    /* V = U^T Y is the least-squares fit because U is orthonormal. */
    cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, d, nb, n_lv, 1.0, Ud, d, Y, nb,
                0.0, V, nb);
    cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_lv, nb, d, 1.0, Ud, d, V, nb,
                0.0, Y, nb);
    for (int i = 0; i < n_lv && !rc; i++) {
      float *dst = Bh + (size_t)i * n_tx + j0;
      double s = (double)lb->ref[i] + eps;
      for (int j = 0; j < nb; j++) {
        float v = (float)(exp(Y[(size_t)i * nb + j]) * s - eps);
        if (!isfinite(v)) {
          rc = btf_error_set(err, BTF_ENUMERIC,
                             "logbasis: reconstruction overflows float at (row %d, col %d)",
                             i, j0 + j);
          break;
        }
        dst[j] = v;
      }
    }
  }
done:
  free(Ud);
  free(lref);
  free(Y);
  free(V);
  return rc;
}
