/* online.c — the online accumulator behind a running scan (DESIGN §1
 * "Online"). Frames arrive one sample at a time; each is folded into
 *   G = sum_f K_f^T K_f            (d x d, float64, K_f = A_f Sigma)
 *   H = sum_f K_f^T (M_f o Y_f)     (d x n_tx, float64)
 * so that at any time the plain Eq. 6 solution is Z = (G + lambda^2 I)^-1 H,
 * V = Sigma Z. Invariants: G, H always equal the sums over the frames added
 * (a refused or fully masked frame changes nothing); the rows K_f are kept
 * (float64, n_rows x d per frame: 36 MB for 400 samples at d = 1024) so a
 * masked entry (row r, column j) can be removed from column j's Gram at solve
 * time: G_j = G - sum_{masked r} k_r^T k_r (a per-column system, cost
 * d^2 per masked entry plus d^3/3 per masked column). H never holds a masked
 * entry (zeroed before the GEMM).
 *
 * Precision. Accumulation in float64 (a float32 sum over thousands of rows
 * would lose the small singular values that the dark texels need); the
 * solve factors G + lambda^2 I by Cholesky with an rcond estimate and falls
 * back to its eigendecomposition (float64), dropping eigenvalues below
 * 1e-13 e_max, when rcond < 1e-12 (lambda -> 0 with fewer rows than d, or
 * duplicated samples). Since G squares kappa(A Sigma), the minimum-norm limit
 * here truncates at s < ~3e-7 s_max, where the batch SVD (recon.c) keeps
 * down to rcond * s_max: the two agree to float tolerance whenever lambda^2
 * dominates that level (tests/solver/test-recon-properties.c).
 * The downdate G - k k^T cancels when most of a column's rows are masked;
 * the eigen fallback then keeps the result finite (rank-deficient column).
 *
 * Cost per frame (n_rows = n_cam = 11): H update 2 d n_rows n_tx flops
 * (1.1 Gflop at `paper`), G update d^2 n_rows, the prediction A_f V_preview
 * 2 d n_rows n_tx / predict_stride (SGEMM). A DGEMM with k = 11 is bound by
 * streaming H (2 x 403 MB at `paper`: ~29 ms, 39 GFLOP/s here), so rows are
 * buffered (flush_rows, default 88 = 8 frames) and folded by one DGEMM per
 * flush (~170 ms, 52 GFLOP/s: 21.5 ms per frame amortised);
 * preview and final flush first. Preview: d^3/3 + 2 d^2 n_tx (Cholesky
 * solve) or 4 d^2 n_tx (eigen path). Measured in bench/recon.c.
 *
 * RELATIVE weighting needs the images (per-column weights from y): with
 * keep_frames the rows a (float32) and images are kept and the final solve
 * is btf_recon_solve on them; previews stay plain (the running estimate).
 */
#include "solver/recon-private.h"

#include <cblas.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

struct btf_online {
  int d, n_tx;
  double *sig;          /* d */
  double lambda;
  btf_online_opts_t o;
  double *G, *H;        /* d x d, d x n_tx */
  double *K;            /* kept rows K (cap_rows x d) */
  long n_rows, cap_rows, n_frames, n_empty;
  uint32_t (*mk)[2];    /* masked entries (row, col) */
  size_t n_mk, cap_mk;
  float *Araw, *Yk;     /* keep_frames: rows (float32) and images */
  uint8_t *Mk;
  float *Vp;            /* preview d x n_tx (float32), zero until the first */
  float *Vs;            /* preview columns j = 0, stride, 2 stride, ... (d x ns) */
  int stride, ns;
  double eps;           /* relative floor for predict, from the first frame */
  double *yd;           /* pending images (flush_rows x n_tx), masked zeroed */
  int yd_rows;          /* capacity of yd in rows */
  long pend0, n_pend;   /* pending rows: K rows [pend0, pend0 + n_pend) */
};

/* Touches one byte per page so that the kernel maps (and zeroes) them now,
 * at create, before the scan's first frame: calloc hands back untouched
 * zero pages, and the first flush would fault in all of H (403 MB at
 * `paper`) in the middle of the scan. bench/recon.c measured that flush at
 * 1008 ms against 163 ms for a warm one. */
static void prefault(void *p, size_t bytes)
{
  volatile unsigned char *c = p;
  long pg = sysconf(_SC_PAGESIZE);
  if (pg <= 0)
    pg = 4096;
  for (size_t i = 0; i < bytes; i += (size_t)pg)
    c[i] = 0;
}

/* Folds the pending rows into G and H: one DSYRK and one DGEMM with
 * k = n_pend, so H (d x n_tx float64, 400 MB at `paper`) is streamed once
 * per flush instead of once per frame: the update is memory-bound
 * (2 x 8 d n_tx bytes per pass) below k ~ 50. */
static void flush(btf_online_t *s)
{
  if (!s->n_pend)
    return;
  const double *Kp = s->K + (size_t)s->pend0 * s->d;
  cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, s->d, (int)s->n_pend, 1.0, Kp, s->d,
              1.0, s->G, s->d);
  cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, s->d, s->n_tx, (int)s->n_pend, 1.0,
              Kp, s->d, s->yd, s->n_tx, 1.0, s->H, s->n_tx);
  s->pend0 += s->n_pend;
  s->n_pend = 0;
}

void btf_online_opts_default(btf_online_opts_t *o)
{
  memset(o, 0, sizeof *o);
  btf_recon_opts_default(&o->recon);
  o->recon.weighting = BTF_RECON_PLAIN;
}

int btf_online_create(int d, int n_tx, const float *sigma, double lambda,
                      const btf_online_opts_t *o, btf_online_t **out, btf_error_t *err)
{
  if (!out || d <= 0 || n_tx <= 0 || !(lambda >= 0) || !isfinite(lambda))
    return btf_error_set(err, BTF_EINVAL, "online: bad arguments (d %d, n_tx %d, lambda %g)",
                         d, n_tx, lambda);
  btf_online_t *s = calloc(1, sizeof *s);
  if (!s)
    return btf_error_set(err, BTF_ENOMEM, "online: out of memory");
  s->d = d, s->n_tx = n_tx, s->lambda = lambda;
  if (o)
    s->o = *o;
  else
    btf_online_opts_default(&s->o);
  s->sig = malloc(sizeof(double) * d);
  s->G = calloc((size_t)d * d, sizeof(double));
  s->H = calloc((size_t)d * n_tx, sizeof(double));
  s->Vp = calloc((size_t)d * n_tx, sizeof(float));
  if (!s->sig || !s->G || !s->H || !s->Vp) {
    btf_online_free(s);
    return btf_error_set(err, BTF_ENOMEM, "online: out of memory (%d x %d)", d, n_tx);
  }
  s->stride = s->o.predict_stride > 1 ? s->o.predict_stride : 1;
  s->ns = (n_tx + s->stride - 1) / s->stride;
  s->Vs = calloc((size_t)d * s->ns, sizeof(float));
  s->yd_rows = s->o.flush_rows > 0 ? s->o.flush_rows : 88;
  s->yd = malloc(sizeof(double) * (size_t)s->yd_rows * n_tx);
  if (!s->yd || !s->Vs) {
    btf_online_free(s);
    return btf_error_set(err, BTF_ENOMEM, "online: out of memory");
  }
  prefault(s->G, sizeof(double) * (size_t)d * d);
  prefault(s->H, sizeof(double) * (size_t)d * n_tx);
  prefault(s->yd, sizeof(double) * (size_t)s->yd_rows * n_tx);
  for (int k = 0; k < d; k++) {
    if (sigma && (!(sigma[k] > 0) || !isfinite(sigma[k]))) {
      btf_online_free(s);
      return btf_error_set(err, BTF_ENUMERIC, "online: sigma[%d] = %g is not > 0", k,
                           sigma[k]);
    }
    s->sig[k] = sigma ? sigma[k] : 1.0;
  }
  *out = s;
  return 0;
}

void btf_online_free(btf_online_t *s)
{
  if (!s)
    return;
  free(s->sig), free(s->G), free(s->H), free(s->K), free(s->mk);
  free(s->Araw), free(s->Yk), free(s->Mk), free(s->Vp), free(s->Vs), free(s->yd);
  free(s);
}

void btf_online_counts(const btf_online_t *s, long *rows, long *frames, long *empty)
{
  if (rows)
    *rows = s->n_rows;
  if (frames)
    *frames = s->n_frames;
  if (empty)
    *empty = s->n_empty;
}

static int grow(void **p, size_t elem, long need, long *cap)
{
  if (need <= *cap)
    return 0;
  long nc = *cap ? *cap : 64;
  while (nc < need)
    nc *= 2;
  void *q = realloc(*p, elem * (size_t)nc);
  if (!q)
    return BTF_ENOMEM;
  *p = q;
  *cap = nc;
  return 0;
}

int btf_online_add_frame(btf_online_t *s, const float *a, int n_rows, const float *y,
                         const uint8_t *mask, btf_error_t *err)
{
  if (!s || !a || !y || n_rows <= 0)
    return btf_error_set(err, BTF_EINVAL, "online: bad frame");
  const int d = s->d, n = s->n_tx;
  for (size_t k = 0; k < (size_t)n_rows * d; k++)
    if (!isfinite(a[k]))
      return btf_error_set(err, BTF_ENUMERIC,
                           "online: frame's operator row %zu is not finite; frame refused",
                           k / d);
  const size_t N = (size_t)n_rows * n;
  size_t live = 0, n_mask = 0;
  for (size_t k = 0; k < N; k++) {
    int ok = isfinite(y[k]) && (!mask || mask[k]);
    live += ok;
  }
  if (!live) {
    s->n_empty++;
    return 0;
  }
  n_mask = N - live;
  if (s->n_pend + n_rows > s->yd_rows)
    flush(s);
  if (n_rows > s->yd_rows) {
    double *q = realloc(s->yd, sizeof(double) * N);
    if (!q)
      return btf_error_set(err, BTF_ENOMEM, "online: out of memory");
    s->yd = q;
    s->yd_rows = n_rows;
  }
  long r0 = s->n_rows;
  long capK = s->cap_rows;
  if (grow((void **)&s->K, sizeof(double) * d, r0 + n_rows, &capK))
    return btf_error_set(err, BTF_ENOMEM, "online: out of memory");
  if (s->o.keep_frames) {
    long c1 = s->cap_rows, c2 = s->cap_rows, c3 = s->cap_rows;
    if (grow((void **)&s->Araw, sizeof(float) * d, r0 + n_rows, &c1) ||
        grow((void **)&s->Yk, sizeof(float) * n, r0 + n_rows, &c2) ||
        grow((void **)&s->Mk, n, r0 + n_rows, &c3))
      return btf_error_set(err, BTF_ENOMEM, "online: out of memory keeping frames");
  }
  if (n_mask) {
    long cap = (long)s->cap_mk;
    if (grow((void **)&s->mk, sizeof s->mk[0], (long)(s->n_mk + n_mask), &cap))
      return btf_error_set(err, BTF_ENOMEM, "online: out of memory");
    s->cap_mk = cap;
  }
  s->cap_rows = capK;
  double *Kf = s->K + (size_t)r0 * d;
  for (int i = 0; i < n_rows; i++)
    for (int k = 0; k < d; k++)
      Kf[(size_t)i * d + k] = (double)a[(size_t)i * d + k] * s->sig[k];
  double *yp = s->yd + (size_t)s->n_pend * n;
  for (size_t k = 0; k < N; k++) {
    int ok = isfinite(y[k]) && (!mask || mask[k]);
    yp[k] = ok ? y[k] : 0.0;
    if (!ok) {
      s->mk[s->n_mk][0] = (uint32_t)(r0 + k / n);
      s->mk[s->n_mk][1] = (uint32_t)(k % n);
      s->n_mk++;
    }
  }
  if (s->o.keep_frames) {
    memcpy(s->Araw + (size_t)r0 * d, a, sizeof(float) * (size_t)n_rows * d);
    for (size_t k = 0; k < N; k++) {
      int ok = isfinite(y[k]) && (!mask || mask[k]);
      s->Yk[(size_t)r0 * n + k] = ok ? y[k] : 0.0f;
      s->Mk[(size_t)r0 * n + k] = (uint8_t)ok;
    }
  }
  if (!s->n_pend)
    s->pend0 = r0;
  s->n_pend += n_rows;
  if (!(s->eps > 0)) {
    double med = btf_median_f(y, N);
    if (med > 0 && isfinite(med))
      s->eps = (s->o.recon.floor_rel > 0 ? s->o.recon.floor_rel : 1e-3) * med;
  }
  s->n_rows += n_rows;
  s->n_frames++;
  return 0;
}

int btf_online_predict(btf_online_t *s, const float *a, int n_rows, const float *y,
                       const uint8_t *mask, double *rel_rms, btf_error_t *err)
{
  if (!s || !a || !y || n_rows <= 0 || !rel_rms)
    return btf_error_set(err, BTF_EINVAL, "online: bad predict arguments");
  const int n = s->n_tx, ns = s->ns, st = s->stride;
  float *yh = malloc(sizeof(float) * (size_t)n_rows * ns);
  if (!yh)
    return btf_error_set(err, BTF_ENOMEM, "online: out of memory");
  /* predict_stride > 1 scores every stride-th column only: the residual is
   * a statistic, and the SGEMM with n_rows = 11 rows runs at ~20 GFLOP/s
   * here (bench/recon.c), so the full product costs ~50 ms at `paper` */
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_rows, ns, s->d, 1.0f, a, s->d,
              s->Vs, ns, 0.0f, yh, ns);
  double eps = s->eps;
  if (!(eps > 0))
    eps = btf_recon__eps(y, (size_t)n_rows * n, s->o.recon.floor_rel);
  double acc = 0;
  size_t cnt = 0;
  for (int i = 0; i < n_rows; i++)
    for (int c = 0; c < ns; c++) {
      size_t k = (size_t)i * n + (size_t)c * st;
      if (!isfinite(y[k]) || (mask && !mask[k]))
        continue;
      double e = ((double)yh[(size_t)i * ns + c] - y[k]) / (y[k] > eps ? y[k] : eps);
      acc += e * e;
      cnt++;
    }
  free(yh);
  *rel_rms = cnt ? sqrt(acc / cnt) : NAN;
  return 0;
}

static int cmp_mk(const void *x, const void *y)
{
  const uint32_t *a = x, *b = y;
  return a[1] != b[1] ? (a[1] < b[1] ? -1 : 1) : (a[0] < b[0] ? -1 : a[0] > b[0]);
}

/* Plain solve from G, H into V (float32 d x n_tx). */
static int solve_plain(btf_online_t *s, float *V, btf_recon_info_t *inf, btf_error_t *err)
{
  flush(s);
  const int d = s->d, n = s->n_tx;
  const double lam2 = s->lambda * s->lambda;
  double *G = malloc(sizeof(double) * (size_t)d * d);
  double *Z = malloc(sizeof(double) * (size_t)d * n);
  if (!G || !Z) {
    free(G), free(Z);
    return btf_error_set(err, BTF_ENOMEM, "online: out of memory");
  }
  for (int a = 0; a < d; a++)
    for (int b = a; b < d; b++)
      G[(size_t)a * d + b] = G[(size_t)b * d + a] = s->G[(size_t)a * d + b];
  memcpy(Z, s->H, sizeof(double) * (size_t)d * n);
  int rc = btf_recon__sym_solve(G, d, lam2, Z, n, 1e-13);
  if (rc < 0) {
    free(G), free(Z);
    return btf_error_set(err, rc, "online: solve failed");
  }
  if (inf)
    inf->n_fallback += rc;
  /* masked columns: own system G_j = G - sum k k^T */
  if (s->n_mk) {
    qsort(s->mk, s->n_mk, sizeof s->mk[0], cmp_mk);
    double *h = malloc(sizeof(double) * d);
    for (size_t p = 0; p < s->n_mk;) {
      uint32_t j = s->mk[p][1];
      for (int a = 0; a < d; a++)
        for (int b = a; b < d; b++)
          G[(size_t)a * d + b] = s->G[(size_t)a * d + b];
      size_t q = p;
      for (; q < s->n_mk && s->mk[q][1] == j; q++) {
        const double *k = s->K + (size_t)s->mk[q][0] * d;
        for (int a = 0; a < d; a++)
          for (int b = a; b < d; b++)
            G[(size_t)a * d + b] -= k[a] * k[b];
      }
      for (int a = 0; a < d; a++)
        for (int b = 0; b < a; b++)
          G[(size_t)a * d + b] = G[(size_t)b * d + a];
      for (int a = 0; a < d; a++)
        h[a] = s->H[(size_t)a * n + j];
      int f = btf_recon__sym_solve(G, d, lam2, h, 1, 1e-13);
      if (f < 0) {
        free(h), free(G), free(Z);
        return btf_error_set(err, f, "online: column %u solve failed", j);
      }
      if (inf)
        inf->n_fallback += f;
      if ((long)(q - p) >= s->n_rows && inf)
        inf->n_empty_cols++;
      for (int a = 0; a < d; a++)
        Z[(size_t)a * n + j] = h[a];
      p = q;
    }
    free(h);
  }
  for (int a = 0; a < d; a++)
    for (int j = 0; j < n; j++)
      V[(size_t)a * n + j] = (float)(s->sig[a] * Z[(size_t)a * n + j]);
  free(G), free(Z);
  return 0;
}

int btf_online_preview(btf_online_t *s, float *V_out, btf_error_t *err)
{
  if (!s)
    return btf_error_set(err, BTF_EINVAL, "online: NULL");
  int rc = solve_plain(s, s->Vp, NULL, err);
  if (!rc)
    for (int k = 0; k < s->d; k++)
      for (int c = 0; c < s->ns; c++)
        s->Vs[(size_t)k * s->ns + c] = s->Vp[(size_t)k * s->n_tx + (size_t)c * s->stride];
  if (!rc && V_out)
    memcpy(V_out, s->Vp, sizeof(float) * (size_t)s->d * s->n_tx);
  return rc;
}

int btf_online_final(btf_online_t *s, float *V, btf_recon_info_t *info, btf_error_t *err)
{
  if (!s || !V)
    return btf_error_set(err, BTF_EINVAL, "online: bad final arguments");
  btf_recon_info_t loc;
  if (!info)
    info = &loc;
  memset(info, 0, sizeof *info);
  info->gcv = NAN;
  info->lambda = s->lambda;
  info->n_masked = s->n_mk;
  if (s->n_rows == 0)
    return btf_error_set(err, BTF_ESTATE, "online: no frame added");
  if (s->o.recon.weighting == BTF_RECON_RELATIVE) {
    if (!s->o.keep_frames)
      return btf_error_set(err, BTF_ESTATE,
                           "online: RELATIVE final solve needs keep_frames");
    float *sg = malloc(sizeof(float) * s->d);
    if (!sg)
      return btf_error_set(err, BTF_ENOMEM, "online: out of memory");
    for (int k = 0; k < s->d; k++)
      sg[k] = (float)s->sig[k];
    btf_recon_opts_t ro = s->o.recon;
    ro.lambda = s->lambda;
    ro.mask_nonfinite = 1;
    int rc = btf_recon_solve(s->Araw, (int)s->n_rows, s->d, s->Yk, s->n_tx, s->Mk, sg, &ro,
                             V, info, err);
    free(sg);
    return rc;
  }
  return solve_plain(s, V, info, err);
}
