/* recon.c — reconstruction of a BTF's coefficients from sparse multiplexed
 * samples (paper Eq. 6), and its relative-metric variant.
 *
 * Model. Rows a_i (1 x d) of A = S M U and images y_i (1 x n_tx) of Y = S M B.
 * PLAIN (paper Eq. 6):  V = argmin ||A V - Y||_F^2 + ||lambda Sigma^-1 V||_F^2.
 *   With V = Sigma Z this is Tikhonov on K = A Sigma:
 *   Z = Q diag(s / (s^2 + lambda^2)) P^T Y for the thin SVD K = P S Q^T.
 *   Singular values below rcond * s_max (default 1e-12) are dropped, so
 *   lambda -> 0 is the minimum-||Sigma^-1 V|| least-squares solution, also
 *   when m < d or A is rank deficient (zero or duplicated rows included).
 * RELATIVE (the fix, see "Ablation"): per column j,
 *   z_j = argmin sum_i w_ij^2 (k_i z - y_ij)^2 + (lambda / c_j)^2 ||z||^2,
 *   w_ij = 1 / max(y_ij, eps) (the measured value: relative residuals of the
 *   measurements), then irls_iter passes with w_ij = 1 / max(k_i z_j, eps)
 *   (the prediction; robust to noise in y). c_j = RMS_i(y_ij) /
 *   RMS_i ||k_i|| is the column's brightness in z units, so that the prior
 *   weighs every texel alike whatever its brightness (the data term is
 *   dimensionless; without c_j the prior would crush dark texels, with a
 *   absolute-metric Sigma doubly so).
 * robust (the product's, btf_recon_opts_product): the weight model for
 *   measured data (robust.c, docs/data.md). The first pass leaves out a
 *   reading below -20 eps or above e^7 x its column's median; a column
 *   that held one out then gets irls_iter (2) passes that weigh every live
 *   reading by 1 / max(k_i z_j, eps) times Tukey's biweight of asinh(y/eps)
 *   - asinh(max(k_i z_j, 0)/eps), cut 3, with c_j over the readings kept. A
 *   column that held none out is fitted exactly as without the model. A
 *   camera image at 1e8 or with negatives: rejected, under 1% on the other
 *   views (tests/tools/dirty-recon.sh).
 * Masks: mask[i,j] = 0 (saturated, dead, non-finite with mask_nonfinite)
 *   gives w_ij = 0. In PLAIN mode masked columns get their own 0/1-weighted
 *   system; the rest share the SVD.
 *
 * Precision. Inputs and V are float32; K, its SVD, P^T Y, every Gram and
 * every small solve are float64. The per-column Grams (W K)^T (W K) square
 * the condition number, so each is Cholesky-factored with a 1-norm rcond
 * estimate (dpocon); below 1e-12 that column is re-solved by SVD-based least
 * squares (dgelsd) of the stacked [W K; (lambda/c_j) I], i.e. without the
 * squaring (counted in info.n_fallback).
 *
 * lambda. PLAIN, lambda < 0: GCV on the SVD over 61 values lambda = s_max *
 *   10^(-10 .. 0): G(l) = RSS(l) / (m - sum f_i)^2, f_i = s_i^2/(s_i^2+l^2),
 *   RSS from the coefficients of Y on P plus its component outside range(P)
 *   (cost O(r) per grid point once P^T Y is known). Grid points with
 *   m - sum f_i < 1e-6 (interpolation, m <= rank) are skipped.
 *   RELATIVE, lambda < 0: 4-fold cross-validation over samples (groups of
 *   rows_per_sample rows, fold = group mod 4) on the grid 1e-3, 1e-2, 1e-1,
 *   1: each fold is solved without its rows (no non-negativity passes, for
 *   cost) and scored by the RMS relative residual (a_i v - y_i) / max(y_i,
 *   eps) of the rows left out; the lambda with the lowest mean wins. With
 *   fewer than 8 groups BTF_RECON_LAMBDA_REL = 0.01 is used. Override by
 *   passing lambda >= 0.
 *
 * Cost. PLAIN: SVD 4 m d^2 + P^T Y 2 m r n_tx + 2 d r n_tx. RELATIVE: per
 * column and pass m d^2 (dsyrk) + d^3/3, i.e. n_tx m d^2 per pass: fine at
 * `small` (768 x 550 x 128^2 = 7 Gflop), not at `paper` (see bench/recon.c).
 *
 * Non-negativity (RELATIVE, opts.nonneg_U = the basis U): after the solve,
 *   rows l of U Sigma with predicted B^_lj < 0 enter an active set with
 *   target 0 and weight gamma * median_i(w_i ||k_i||) / ||(U Sigma)_l|| (as
 *   heavy as a typical measured row); re-solved, nonneg_iter passes (default
 *   3), union of active sets. Cost per column and pass n_lv d (the
 *   prediction) + n_active d^2. A soft constraint: B^ may keep small
 *   negatives; clamp at 0 when materialising (bench-recon reports both).
 *
 * lambda: multiplexed .01 / gamma 1, single LED .1 / gamma 3
 * (btf_recon_opts_product), fixed by the code: a held-out lambda rule finds
 * .001 for multiplexed frames, whose residual the bright entries dominate
 * and which cannot see the dark rows.
 * Measurements (the ablations behind these options and the dead ends):
 * docs/perf/recon.md; bench/recon.c reproduces them.
 */
#include "solver/recon-private.h"
#include "solver/robust-private.h"

#include <cblas.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define BTF_RECON_LAMBDA_REL 1e-2

void btf_recon_opts_default(btf_recon_opts_t *o)
{
  memset(o, 0, sizeof *o);
  o->weighting = BTF_RECON_RELATIVE;
  o->lambda = -1;
  o->irls_iter = 0;
  o->floor_rel = 1e-3;
  o->rcond = 1e-12;
  o->mask_nonfinite = 0;
  o->nonneg_weights = 1;
}

void btf_recon_opts_product(btf_recon_opts_t *o, const float *U, int n_lv, int d,
                            int multiplexed)
{
  (void)d;
  btf_recon_opts_default(o);
  o->weighting = BTF_RECON_RELATIVE;
  /* the ablation's best rows at n_s = 50 (header): multiplexed lambda .01,
   * gamma 1; single-LED lambda .1, gamma 3. Fixed, not cross-validated: the
   * held-out-sample rule picks too small a lambda for multiplexed rows. The
   * samples matter more than these options: plan them with btf_select on
   * btf_select_relative_basis(U, 0.5) (patterns.h). */
  o->lambda = multiplexed ? BTF_RECON_LAMBDA_REL : 0.1;
  o->nonneg_U = U;
  o->nonneg_n_lv = U ? n_lv : 0;
  o->nonneg_iter = 3;
  o->nonneg_gamma = multiplexed ? 1.0 : 3.0;
  /* the weight model for measured data (docs/data.md): a hot, dead or
   * off-scale reading is rejected, not fitted */
  o->robust = 1;
  o->irls_iter = 2;
}

double btf_recon__eps(const float *Y, size_t n, double floor_rel)
{
  if (!(floor_rel > 0))
    floor_rel = 1e-3;
  double med = btf_median_f(Y, n);
  if (med > 0 && isfinite(med))
    return floor_rel * med;
  double mx = 0;
  for (size_t k = 0; k < n; k++)
    if (isfinite(Y[k]) && fabs(Y[k]) > mx)
      mx = fabs(Y[k]);
  return mx > 0 ? floor_rel * mx : 1.0;
}

/* F (d x d, full symmetric) += lam2 I, then Cholesky with a condition
 * check: on success (rcond >= 1e-12) solves F x = h in place for nrhs
 * right-hand sides and returns 0; returns 1 (F destroyed, h untouched)
 * when the system is too ill-conditioned for normal equations, so the
 * caller falls back to a method that does not square the condition. */
static int chol_ridge_solve(double *F, int d, double lam2, double *h, int nrhs)
{
  double anorm = 0;
  for (int a = 0; a < d; a++) {
    F[(size_t)a * d + a] += lam2;
    double cs = 0;
    for (int b = 0; b < d; b++)
      cs += fabs(F[(size_t)a * d + b]);
    if (cs > anorm)
      anorm = cs;
  }
  double rc = 0;
  int info = LAPACKE_dpotrf(LAPACK_ROW_MAJOR, 'U', d, F, d);
  if (info == 0)
    info = LAPACKE_dpocon(LAPACK_ROW_MAJOR, 'U', d, F, d, anorm, &rc);
  if (info != 0 || rc < 1e-12)
    return 1;
  LAPACKE_dpotrs(LAPACK_ROW_MAJOR, 'U', d, nrhs, F, d, h, nrhs);
  return 0;
}

int btf_recon__sym_solve(double *G, int d, double lam2, double *h, int nrhs,
                         double rcond_eig)
{
  double *F = malloc(sizeof(double) * (size_t)d * d);
  if (!F)
    return BTF_ENOMEM;
  memcpy(F, G, sizeof(double) * (size_t)d * d);
  if (chol_ridge_solve(F, d, lam2, h, nrhs) == 0) {
    free(F);
    return 0;
  }
  /* eigen fallback: G = Q diag(e) Q^T, z = Q diag(1/(e+lam2)) Q^T h */
  double *e = malloc(sizeof(double) * d);
  double *t = malloc(sizeof(double) * (size_t)d * nrhs);
  if (!e || !t) {
    free(F), free(e), free(t);
    return BTF_ENOMEM;
  }
  memcpy(F, G, sizeof(double) * (size_t)d * d);
  if (LAPACKE_dsyevd(LAPACK_ROW_MAJOR, 'V', 'U', d, F, d, e)) {
    free(F), free(e), free(t);
    return BTF_ENUMERIC;
  }
  double emax = e[d - 1] > 0 ? e[d - 1] : 0;
  cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, d, nrhs, d, 1.0, F, d, h, nrhs,
              0.0, t, nrhs);
  for (int a = 0; a < d; a++) {
    double f = (e[a] > rcond_eig * emax && e[a] + lam2 > 0) ? 1.0 / (e[a] + lam2) : 0.0;
    for (int r = 0; r < nrhs; r++)
      t[(size_t)a * nrhs + r] *= f;
  }
  cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, d, nrhs, d, 1.0, F, d, t, nrhs,
              0.0, h, nrhs);
  free(F), free(e), free(t);
  return 1;
}

int btf_recon_prior_relative(const float *Vt, int d, int n, float *sigma_out,
                             btf_error_t *err)
{
  if (!Vt || !sigma_out || d <= 0 || n <= 0)
    return btf_error_set(err, BTF_EINVAL, "recon prior: bad arguments");
  double *acc = calloc(d, sizeof(double));
  if (!acc)
    return btf_error_set(err, BTF_ENOMEM, "recon prior: out of memory");
  long used = 0;
  for (int j = 0; j < n; j++) {
    double nn = 0;
    for (int k = 0; k < d; k++)
      nn += (double)Vt[(size_t)k * n + j] * Vt[(size_t)k * n + j];
    if (!(nn > 0) || !isfinite(nn))
      continue;
    used++;
    for (int k = 0; k < d; k++)
      acc[k] += (double)Vt[(size_t)k * n + j] * Vt[(size_t)k * n + j] / nn;
  }
  if (!used) {
    free(acc);
    return btf_error_set(err, BTF_ENUMERIC, "recon prior: no usable column");
  }
  double mx = 0;
  for (int k = 0; k < d; k++) {
    acc[k] = sqrt(acc[k] / used);
    if (acc[k] > mx)
      mx = acc[k];
  }
  for (int k = 0; k < d; k++)
    sigma_out[k] = (float)(acc[k] > 1e-6 * mx ? acc[k] : 1e-6 * mx);
  free(acc);
  return 0;
}

/* Non-negativity passes for one column (RELATIVE): the rows of KU = U Sigma
 * (n_lv x d) where the prediction KU z < 0 join an active set; each active
 * row adds (wn k)^T (wn k) to the column's Gram with target 0, wn =
 * gamma * median_i(w_i ||k_i||) / ||ku_lv|| (as heavy as a typical measured
 * row). The union of active sets grows over iter passes; solved by
 * btf_recon__sym_solve. G0/h0: the column's assembled system without it. */
static int nonneg_passes(const double *KU, const double *kun, int n_lv, int d, int iter,
                         double wn_scale, const double *G0, const double *h0, uint8_t *act,
                         double *pred, double *G, double *z, double *Wr, int *n_act_out)
{
  int n_act = 0, fb = 0;
  memset(act, 0, n_lv);
  for (int it = 0; it < iter; it++) {
    cblas_dgemv(CblasRowMajor, CblasNoTrans, n_lv, d, 1.0, KU, d, z, 1, 0.0, pred, 1);
    int added = 0;
    for (int l = 0; l < n_lv; l++)
      if (pred[l] < 0 && !act[l] && kun[l] > 0) {
        act[l] = 1;
        added++;
      }
    if (!added)
      break;
    n_act += added;
    int r = 0;
    for (int l = 0; l < n_lv; l++)
      if (act[l]) {
        double wn = wn_scale / kun[l];
        for (int k = 0; k < d; k++)
          Wr[(size_t)r * d + k] = wn * KU[(size_t)l * d + k];
        r++;
      }
    memcpy(G, G0, sizeof(double) * (size_t)d * d);
    cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, r, 1.0, Wr, d, 1.0, G, d);
    for (int a = 0; a < d; a++)
      for (int b = 0; b < a; b++)
        G[(size_t)a * d + b] = G[(size_t)b * d + a];
    memcpy(z, h0, sizeof(double) * d);
    int f = btf_recon__sym_solve(G, d, 0.0, z, 1, 1e-13);
    if (f < 0)
      return f;
    fb += f;
  }
  *n_act_out = n_act;
  return fb;
}

/* One weighted column: z = argmin ||diag(w)(K z - y)||^2 + lam2 ||z||^2.
 * WK (m x d) and G (d x d) are scratch. Returns 1 if the QR/SVD fallback
 * was used, 0 otherwise, negative on failure. */
static int solve_column(const double *K, int m, int d, const double *w, const double *y,
                        double lam2, double rcond, double *WK, double *G, double *z)
{
  int mu = 0;
  for (int i = 0; i < m; i++) {
    if (w[i] == 0)
      continue;
    for (int k = 0; k < d; k++)
      WK[(size_t)mu * d + k] = w[i] * K[(size_t)i * d + k];
    mu++;
  }
  for (int k = 0; k < d; k++)
    z[k] = 0;
  if (mu == 0)
    return 0;
  for (int i = 0, r = 0; i < m; i++)
    if (w[i] != 0) {
      double wy = w[i] * y[i];
      const double *row = WK + (size_t)r * d;
      for (int k = 0; k < d; k++)
        z[k] += row[k] * wy;
      r++;
    }
  memset(G, 0, sizeof(double) * (size_t)d * d);
  cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, mu, 1.0, WK, d, 0.0, G, d);
  for (int a = 0; a < d; a++)
    for (int b = 0; b < a; b++)
      G[(size_t)a * d + b] = G[(size_t)b * d + a];
  if (chol_ridge_solve(G, d, lam2, z, 1) == 0)
    return 0;
  /* fallback: least squares on the stacked [WK; sqrt(lam2) I], no squaring */
  int ms = mu + (lam2 > 0 ? d : 0);
  int ld = ms > d ? ms : d;
  double *S = malloc(sizeof(double) * (size_t)ms * d);
  double *rhs = calloc(ld, sizeof(double));
  double *sv = malloc(sizeof(double) * d);
  if (!S || !rhs || !sv) {
    free(S), free(rhs), free(sv);
    return BTF_ENOMEM;
  }
  memcpy(S, WK, sizeof(double) * (size_t)mu * d);
  if (lam2 > 0) {
    memset(S + (size_t)mu * d, 0, sizeof(double) * (size_t)d * d);
    for (int k = 0; k < d; k++)
      S[(size_t)(mu + k) * d + k] = sqrt(lam2);
  }
  for (int i = 0, r = 0; i < m; i++)
    if (w[i] != 0)
      rhs[r++] = w[i] * y[i];
  lapack_int rank;
  int info = LAPACKE_dgelsd(LAPACK_ROW_MAJOR, ms, d, 1, S, d, rhs, 1, sv, rcond, &rank);
  if (info == 0)
    memcpy(z, rhs, sizeof(double) * d);
  free(S), free(rhs), free(sv);
  return info == 0 ? 1 : BTF_ENUMERIC;
}

/* Held-out-sample choice of lambda for RELATIVE (see the file header). */
static double choose_lambda_cv(const float *A, int m, int d, const float *Y, int n_tx,
                               const uint8_t *mask, const float *sigma,
                               const btf_recon_opts_t *o, double eps, btf_error_t *err)
{
  const int g = o->rows_per_sample > 0 ? o->rows_per_sample : 1;
  const int n_groups = (m + g - 1) / g;
  if (n_groups < 8)
    return BTF_RECON_LAMBDA_REL;
  static const double grid[4] = {1e-3, 1e-2, 1e-1, 1};
  double score[4] = {0};
  float *At = malloc(sizeof(float) * (size_t)m * d), *Yt = malloc(sizeof(float) * (size_t)m * n_tx);
  uint8_t *Mt = malloc((size_t)m * n_tx);
  float *Vf = malloc(sizeof(float) * (size_t)d * n_tx);
  float *Nt = o->row_noise ? malloc(sizeof(float) * (size_t)m) : NULL;
  if (!At || !Yt || !Mt || !Vf || (o->row_noise && !Nt)) {
    free(At), free(Yt), free(Mt), free(Vf), free(Nt);
    return BTF_RECON_LAMBDA_REL;
  }
  btf_recon_opts_t oc = *o;
  oc.nonneg_U = NULL;
  oc.mask_nonfinite = 1;
  oc.row_noise = Nt;
  for (int q = 0; q < 4; q++)
    for (int fold = 0; fold < 4; fold++) {
      int mt = 0;
      for (int i = 0; i < m; i++)
        if ((i / g) % 4 != fold) {
          memcpy(At + (size_t)mt * d, A + (size_t)i * d, sizeof(float) * d);
          memcpy(Yt + (size_t)mt * n_tx, Y + (size_t)i * n_tx, sizeof(float) * n_tx);
          for (int j = 0; j < n_tx; j++)
            Mt[(size_t)mt * n_tx + j] = mask ? mask[(size_t)i * n_tx + j] : 1;
          if (Nt) Nt[mt] = o->row_noise[i];
          mt++;
        }
      oc.lambda = grid[q];
      if (btf_recon_solve(At, mt, d, Yt, n_tx, Mt, sigma, &oc, Vf, NULL, err)) {
        score[q] = INFINITY;
        continue;
      }
      double acc = 0;
      size_t cnt = 0;
      for (int i = 0; i < m; i++) {
        if ((i / g) % 4 != fold)
          continue;
        for (int j = 0; j < n_tx; j++) {
          size_t k = (size_t)i * n_tx + j;
          if ((mask && !mask[k]) || !isfinite(Y[k]))
            continue;
          double p = 0;
          for (int a = 0; a < d; a++)
            p += (double)A[(size_t)i * d + a] * Vf[(size_t)a * n_tx + j];
          double e = (p - Y[k]) / (Y[k] > eps ? Y[k] : eps);
          acc += e * e;
          cnt++;
        }
      }
      score[q] += cnt ? sqrt(acc / cnt) / 4 : INFINITY;
    }
  int best = 1;
  for (int q = 0; q < 4; q++)
    if (score[q] < score[best])
      best = q;
  BTF_DBG("recon", "cv lambda: %g %g %g %g -> %g", score[0], score[1], score[2], score[3],
          grid[best]);
  free(At), free(Yt), free(Mt), free(Vf), free(Nt);
  return grid[best];
}

int btf_recon_solve(const float *A, int m, int d, const float *Y, int n_tx,
                    const uint8_t *mask, const float *sigma, const btf_recon_opts_t *o,
                    float *V, btf_recon_info_t *info, btf_error_t *err)
{
  btf_recon_opts_t od;
  if (!o) {
    btf_recon_opts_default(&od);
    o = &od;
  }
  btf_recon_info_t inf_local, *inf = info ? info : &inf_local;
  memset(inf, 0, sizeof *inf);
  inf->gcv = NAN;
  if (!A || !Y || !V || m <= 0 || d <= 0 || n_tx <= 0)
    return btf_error_set(err, BTF_EINVAL, "recon: bad arguments (m %d, d %d, n_tx %d)",
                         m, d, n_tx);
  if (o->weighting != BTF_RECON_PLAIN && o->weighting != BTF_RECON_RELATIVE)
    return btf_error_set(err, BTF_EINVAL, "recon: unknown weighting %d", o->weighting);
  for (size_t k = 0; k < (size_t)m * d; k++)
    if (!isfinite(A[k]))
      return btf_error_set(err, BTF_ENUMERIC,
                           "recon: operator row %zu has a non-finite entry (a frame's "
                           "pattern or basis is corrupt; drop that sample)",
                           k / d);
  if (sigma)
    for (int k = 0; k < d; k++)
      if (!(sigma[k] > 0) || !isfinite(sigma[k]))
        return btf_error_set(err, BTF_ENUMERIC, "recon: sigma[%d] = %g is not > 0", k,
                             sigma[k]);
  const size_t N = (size_t)m * n_tx;
  uint8_t *M = NULL; /* effective mask, only when something is masked */
  for (size_t k = 0; k < N; k++) {
    int bad = !isfinite(Y[k]);
    if (bad && !o->mask_nonfinite)
      return btf_error_set(err, BTF_ENUMERIC,
                           "recon: image row %zu, column %zu is %g (set mask_nonfinite "
                           "to mask non-finite pixels)",
                           k / n_tx, k % n_tx, Y[k]);
    if (bad || (mask && !mask[k])) {
      if (!M) {
        M = malloc(N);
        if (!M)
          return btf_error_set(err, BTF_ENOMEM, "recon: out of memory");
        memset(M, 1, N);
      }
      M[k] = 0;
      inf->n_masked++;
    }
  }
  const double rcond = o->rcond > 0 ? o->rcond : 1e-12;
  const double eps = btf_recon__eps(Y, N, o->floor_rel);
  const int robust = o->weighting == BTF_RECON_RELATIVE && o->robust;
  int rc = 0;
  const int r = m < d ? m : d;
  double *K = malloc(sizeof(double) * (size_t)m * d);
  double *Ks = malloc(sizeof(double) * (size_t)m * d);
  double *P = malloc(sizeof(double) * (size_t)m * r);
  double *s = malloc(sizeof(double) * r);
  double *Qt = malloc(sizeof(double) * (size_t)r * d);
  double *Z = calloc((size_t)d * n_tx, sizeof(double));
  double *Yd = malloc(sizeof(double) * N);
  if (!K || !Ks || !P || !s || !Qt || !Z || !Yd) {
    rc = btf_error_set(err, BTF_ENOMEM, "recon: out of memory");
    goto out;
  }
  for (int i = 0; i < m; i++)
    for (int k = 0; k < d; k++)
      K[(size_t)i * d + k] = (double)A[(size_t)i * d + k] * (sigma ? sigma[k] : 1.0);
  for (size_t k = 0; k < N; k++)
    Yd[k] = (M && !M[k]) ? 0.0 : Y[k];
  /* SVD of K (float64): kappa, rank, and the PLAIN solve. */
  memcpy(Ks, K, sizeof(double) * (size_t)m * d);
  if (LAPACKE_dgesdd(LAPACK_ROW_MAJOR, 'S', m, d, Ks, d, s, P, r, Qt, d)) {
    rc = btf_error_set(err, BTF_ENUMERIC, "recon: SVD of A Sigma did not converge");
    goto out;
  }
  int rank = 0;
  for (int i = 0; i < r; i++)
    if (s[i] > rcond * s[0])
      rank++;
  inf->rank = rank;
  inf->s_max = s[0];
  inf->s_min = rank ? s[rank - 1] : 0;
  inf->kappa = (rank == d && s[rank - 1] > 0) ? s[0] / s[rank - 1] : INFINITY;

  if (o->weighting == BTF_RECON_PLAIN) {
    double *C = malloc(sizeof(double) * (size_t)r * n_tx);
    if (!C) {
      rc = btf_error_set(err, BTF_ENOMEM, "recon: out of memory");
      goto out;
    }
    cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, r, n_tx, m, 1.0, P, r, Yd, n_tx,
                0.0, C, n_tx);
    double lam = o->lambda;
    if (lam < 0) { /* GCV */
      double ytot = 0, ctot = 0;
      double *cn = calloc(r, sizeof(double));
      for (size_t k = 0; k < N; k++)
        ytot += Yd[k] * Yd[k];
      for (int i = 0; i < r; i++) {
        for (int j = 0; j < n_tx; j++)
          cn[i] += C[(size_t)i * n_tx + j] * C[(size_t)i * n_tx + j];
        ctot += cn[i];
      }
      double best = INFINITY, bl = s[0] * 1e-3;
      for (int g = 0; g <= 60; g++) {
        double l = s[0] * pow(10.0, -10.0 + 10.0 * g / 60.0), l2 = l * l;
        double rss = ytot - ctot, dof = 0;
        if (rss < 0)
          rss = 0;
        for (int i = 0; i < rank; i++) {
          double f = s[i] * s[i] / (s[i] * s[i] + l2);
          dof += f;
          rss += (1 - f) * (1 - f) * cn[i];
        }
        for (int i = rank; i < r; i++)
          rss += cn[i];
        double den = m - dof;
        if (den < 1e-6)
          continue;
        double gcv = rss / (den * den);
        if (gcv < best) {
          best = gcv;
          bl = l;
        }
      }
      free(cn);
      lam = bl;
      inf->gcv = best;
    }
    inf->lambda = lam;
    for (int i = 0; i < r; i++) {
      double f = i < rank ? s[i] / (s[i] * s[i] + lam * lam) : 0.0;
      for (int j = 0; j < n_tx; j++)
        C[(size_t)i * n_tx + j] *= f;
    }
    cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, d, n_tx, r, 1.0, Qt, d, C, n_tx,
                0.0, Z, n_tx);
    free(C);
  } else {
    inf->lambda = o->lambda >= 0 ? o->lambda
                                 : choose_lambda_cv(A, m, d, Y, n_tx, M, sigma, o, eps, NULL);
  }

  /* per-column systems: every column (RELATIVE) or the masked ones (PLAIN) */
  {
    double *WK = malloc(sizeof(double) * (size_t)m * d);
    double *G = malloc(sizeof(double) * (size_t)d * d);
    double *w = malloc(sizeof(double) * m), *y = malloc(sizeof(double) * m);
    double *z = malloc(sizeof(double) * d);
    double *KU = NULL, *kun = NULL, *pred = NULL, *Wr = NULL, *G0 = NULL, *h0 = NULL;
    uint8_t *act = NULL;
    double *sgv = malloc(sizeof(double) * d);
    float *wkf = malloc(sizeof(float) * m); /* w_i ||k_i|| for the nn weight */
    /* each row's floor: the camera's noise where the weight model runs and
     * the frame recorded it (a dark reading then weighs what its noise
     * says, not 1 / eps), else eps */
    double *fl = malloc(sizeof(double) * m);
    if (!WK || !G || !w || !y || !z || !wkf || !sgv || !fl) {
      free(WK), free(G), free(w), free(y), free(z), free(wkf), free(sgv), free(fl);
      rc = btf_error_set(err, BTF_ENOMEM, "recon: out of memory");
      goto out;
    }
    for (int k = 0; k < d; k++)
      sgv[k] = sigma ? sigma[k] : 1.0;
    for (int i = 0; i < m; i++) {
      const double nz = robust && o->row_noise ? (double)o->row_noise[i] : 0;
      fl[i] = nz > eps && isfinite(nz) ? nz : eps;
    }
    if (o->weighting == BTF_RECON_RELATIVE && o->nonneg_U && o->nonneg_n_lv > 0) {
      int nl = o->nonneg_n_lv;
      KU = malloc(sizeof(double) * (size_t)nl * d);
      Wr = malloc(sizeof(double) * (size_t)nl * d);
      kun = malloc(sizeof(double) * nl);
      pred = malloc(sizeof(double) * nl);
      act = malloc(nl);
      G0 = malloc(sizeof(double) * (size_t)d * d);
      h0 = malloc(sizeof(double) * d);
      if (!KU || !Wr || !kun || !pred || !act || !G0 || !h0) {
        free(KU), free(Wr), free(kun), free(pred), free(act), free(G0), free(h0);
        free(WK), free(G), free(w), free(y), free(z), free(wkf), free(sgv), free(fl);
        rc = btf_error_set(err, BTF_ENOMEM, "recon: out of memory (non-negativity)");
        goto out;
      }
      for (int l = 0; l < nl; l++) {
        double nn = 0;
        for (int k = 0; k < d; k++) {
          double v = (double)o->nonneg_U[(size_t)l * d + k] * sgv[k];
          KU[(size_t)l * d + k] = v;
          nn += v * v;
        }
        if (!isfinite(nn)) {
          free(KU), free(Wr), free(kun), free(pred), free(act), free(G0), free(h0);
          free(WK), free(G), free(w), free(y), free(z), free(wkf), free(sgv), free(fl);
          rc = btf_error_set(err, BTF_ENUMERIC,
                             "recon: nonneg_U row %d has a non-finite entry (corrupt basis)", l);
          goto out;
        }
        kun[l] = sqrt(nn);
      }
    }
    double knorm2 = 0;
    for (size_t k = 0; k < (size_t)m * d; k++)
      knorm2 += K[k] * K[k];
    knorm2 /= m;
    for (int j = 0; j < n_tx; j++) {
      int any_masked = 0, n_live = 0;
      double ysq = 0;
      for (int i = 0; i < m; i++) {
        size_t k = (size_t)i * n_tx + j;
        int live = !M || M[k];
        any_masked |= !live;
        y[i] = Yd[k];
        if (live) {
          n_live++;
          ysq += y[i] * y[i];
        }
      }
      if (o->weighting == BTF_RECON_PLAIN && !any_masked)
        continue;
      if (!n_live) {
        inf->n_empty_cols++;
        for (int k = 0; k < d; k++)
          Z[(size_t)k * n_tx + j] = 0;
        continue;
      }
      double lam2 = inf->lambda * inf->lambda, cjv = 0;
      int held = 0; /* readings the weight model's first pass held out */
      if (o->weighting == BTF_RECON_PLAIN) {
        for (int i = 0; i < m; i++)
          w[i] = (!M || M[(size_t)i * n_tx + j]) ? 1.0 : 0.0;
      } else {
        /* the weight model's first pass (robust.c): a reading below -20 eps
         * or more than e^7 above the column's median reading (a camera at
         * a wrong scale, a hot pixel) sits out, and the reweighting passes
         * judge it against the fit (a 0 stays: a clipped dark reading; a
         * dead camera's images are the frame rule's,
         * btf_frame_dead_cameras);
         * the brightness c_j is taken over the readings in use, so one
         * such reading cannot set the prior's scale */
        double ymed = 0;
        if (robust) {
          int nl = 0;
          for (int i = 0; i < m; i++)
            if ((!M || M[(size_t)i * n_tx + j]) && y[i] > 0) wkf[nl++] = (float)y[i];
          ymed = nl ? btf_kth_f(wkf, (size_t)nl, (size_t)nl / 2) : 0;
        }
        double ysq_used = 0;
        int n_used = 0;
        for (int i = 0; i < m; i++) {
          int live = !M || M[(size_t)i * n_tx + j];
          double yy = o->nonneg_weights ? y[i] : 1.0;
          if (robust && live &&
              (!(y[i] > -BTF_ROBUST_NEG_FLOORS * fl[i]) || y[i] > exp(BTF_ROBUST_PRIOR_CUT) * ymed))
            live = 0, held++;
          w[i] = live ? 1.0 / (yy > fl[i] ? yy : fl[i]) : 0.0;
          if (live) ysq_used += y[i] * y[i], n_used++;
        }
        if (robust) ysq = ysq_used, n_live = n_used;
        double cj = n_live ? sqrt(ysq / n_live / knorm2) : 0; /* brightness in z units */
        cjv = cj;
        /* data term sum w^2 (k z - y)^2 is dimensionless; z ~ c_j, so the
         * prior lambda^2 ||z / c_j||^2 = (lambda^2 / c_j^2) ||z||^2 */
        lam2 = cj > 0 ? inf->lambda * inf->lambda / (cj * cj) : lam2;
      }
      /* the reweighting only for a column whose first pass held a reading
       * out: a clean column's fit is the plain one (a sparse single-LED
       * fit loses shadows it misses by more than the cut: tiny, K = 1, n_s
       * 23, log-RMSE 0.166 -> 0.191 with every column reweighted) */
      const int use_robust = robust && held > 0;
      int irls = o->irls_iter > 0 ? o->irls_iter : 0;
      if (robust && !use_robust) irls = 0;
      if (use_robust && irls < 1) irls = 1;
      int npass = o->weighting == BTF_RECON_RELATIVE ? 1 + irls : 1;
      for (int pass = 0; pass < npass; pass++) {
        if (pass > 0 && use_robust) {
          /* prediction-based scale times the biweight of the asinh
           * residual, every live row again (robust-private.h) */
          size_t nrej = 0;
          for (int i = 0; i < m; i++) {
            if (M && !M[(size_t)i * n_tx + j]) {
              w[i] = 0;
              continue;
            }
            double pr = cblas_ddot(d, K + (size_t)i * d, 1, z, 1);
            double b = btf_robust__sqrt_biweight(btf_robust__resid(y[i], pr, 1.0 / fl[i]) /
                                                 BTF_ROBUST_K_MIN);
            w[i] = b / (pr > fl[i] ? pr : fl[i]);
            nrej += !(b > 0);
          }
          /* c_j over the readings kept */
          double yk = 0;
          int nk = 0;
          for (int i = 0; i < m; i++)
            if (w[i] > 0) yk += y[i] * y[i], nk++;
          double cj = nk ? sqrt(yk / nk / knorm2) : 0;
          if (cj > 0) {
            cjv = cj;
            lam2 = inf->lambda * inf->lambda / (cj * cj);
          }
          if (pass == npass - 1) inf->n_rejected += nrej;
        } else if (pass > 0)
          for (int i = 0; i < m; i++) {
            if (w[i] == 0)
              continue;
            double pr = cblas_ddot(d, K + (size_t)i * d, 1, z, 1);
            w[i] = 1.0 / (pr > eps ? pr : eps);
          }
        int f = solve_column(K, m, d, w, y, lam2, rcond, WK, G, z);
        if (f < 0) {
          rc = btf_error_set(err, f, "recon: column %d: solve failed", j);
          break;
        }
        inf->n_fallback += f;
      }
      if (!rc && KU) {
        /* assemble the column's system (weights w, ridge) once more */
        double l2 = inf->lambda * inf->lambda / (cjv > 0 ? cjv * cjv : 1);
        int mu = 0;
        int nw = 0;
        for (int k = 0; k < d; k++)
          h0[k] = 0;
        for (int i = 0; i < m; i++) {
          if (w[i] == 0)
            continue;
          double kn = 0;
          for (int k = 0; k < d; k++) {
            WK[(size_t)mu * d + k] = w[i] * K[(size_t)i * d + k];
            kn += WK[(size_t)mu * d + k] * WK[(size_t)mu * d + k];
            h0[k] += WK[(size_t)mu * d + k] * w[i] * y[i];
          }
          wkf[nw++] = (float)sqrt(kn);
          mu++;
        }
        memset(G0, 0, sizeof(double) * (size_t)d * d);
        for (int k = 0; k < d; k++)
          G0[(size_t)k * d + k] = l2;
        cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, mu, 1.0, WK, d, 1.0, G0, d);
        /* median of w_i ||k_i|| over every live row (O(m) quickselect) */
        double wmed = nw ? btf_kth_f(wkf, (size_t)nw, (size_t)nw / 2) : 1.0;
        double wscale = (o->nonneg_gamma > 0 ? o->nonneg_gamma : 1.0) * wmed;
        int n_act = 0;
        int f = nonneg_passes(KU, kun, o->nonneg_n_lv, d, o->nonneg_iter > 0 ? o->nonneg_iter : 3,
                              wscale, G0, h0, act, pred, G, z, Wr, &n_act);
        if (f < 0)
          rc = btf_error_set(err, f, "recon: column %d: non-negativity pass failed", j);
        else
          inf->n_fallback += f;
      }
      for (int k = 0; k < d; k++)
        Z[(size_t)k * n_tx + j] = z[k];
      if (rc)
        break;
    }
    free(WK), free(G), free(w), free(y), free(z);
    free(KU), free(Wr), free(kun), free(pred), free(act), free(G0), free(h0), free(sgv);
    free(wkf), free(fl);
    if (rc)
      goto out;
  }
  for (int k = 0; k < d; k++) {
    double sk = sigma ? sigma[k] : 1.0;
    for (int j = 0; j < n_tx; j++)
      V[(size_t)k * n_tx + j] = (float)(sk * Z[(size_t)k * n_tx + j]);
  }
out:
  free(M), free(K), free(Ks), free(P), free(s), free(Qt), free(Z), free(Yd);
  return rc;
}
