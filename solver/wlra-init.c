/* wlra-init.c — the fast path's initialisation of WLRA (wlra.c): the
 * weights approximated by a rank-one matrix, and the truncated SVD of the
 * data so weighted by randomised subspace iteration.
 */
#include "solver/wlra-private.h"

#include <cblas.h>
#include <float.h>
#include <lapacke.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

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

int btf_wlra__fast_init(const btf_wlra__prob_t *P, int c, uint64_t seed, double *U,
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
