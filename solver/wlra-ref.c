/* wlra-ref.c — the reference ALS steps of WLRA (wlra.c): every system
 * solved alone by Householder QR in float64, the paper's algorithm as
 * written, against which the fast path is tested.
 */
#include "solver/wlra-private.h"

#include <cblas.h>
#include <float.h>
#include <lapacke.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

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

int btf_wlra__ref_vstep(const btf_wlra__prob_t *P, int c, const double *U, double *V,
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

int btf_wlra__ref_ustep(const btf_wlra__prob_t *P, int c, const double *V, double *U,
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
