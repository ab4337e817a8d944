/* logmux.c — reconstruction of a BTF in the log basis from multiplexed
 * (summed) measurements, by damped Gauss-Newton.
 *
 * Why. The log basis (logbasis.c) models an entry as
 *     x_l(z) = (ref_l + eps) exp(u_l z) - eps,
 * so a texel's shadows and highlights are multiplicative: one coefficient
 * vector z darkens a whole family of rows at once. Fitted to single-LED
 * samples (paradigm 3) that extrapolates to unobserved rows far better in the
 * relative metric than the linear relative-L2 basis does (eval: n_s 50 mean
 * relative 0.39 against 12.2 on the same kind of samples). A multiplexed
 * measurement is a sum in linear space, y_i = sum_k w_ik x_{l_ik}, so the
 * log-linear model is no longer linear in z; this fits it anyway:
 *
 *   z = argmin sum_i r_i(z)^2 + lambda^2 sum_k (z_k / s_k)^2
 *
 *   r_i = ln(max(y_i, 0) + eps W_i) - ln(yh_i(z) + eps W_i)   (log_resid 1,
 *     the default), W_i = sum_k w_ik. Every term of the model is x + eps
 *     >= eps, so yh + eps W = sum_k w_ik (x_l + eps) > 0 and the residual is
 *     the log-basis map of the sum. For a single LED it is exactly the
 *     log-space residual paradigm 3 fits linearly, so the fit is that least
 *     squares (test-logmux checks it against LAPACK), and a reading at or
 *     below 0 counts as the floor instead of a huge relative miss. A
 *     masked (saturated, dead) or non-finite y_i, or a row with W_i <= 0,
 *     weighs 0; negative weights are refused (no log of them).
 *   r_i = omega_i (y_i - yh_i(z)), omega_i = 1 / max(y_i, eps_y)
 *     (log_resid 0, the fit before): relative residuals, eps_y = floor_rel
 *     * median of the unmasked y. They agree with the log residual to first
 *     order, but cap an undershoot at 1 while an overshoot grows without
 *     bound, and give a dark, noisy reading the weight 1 / eps_y.
 *     The log residual won or tied at every point measured
 *     (docs/perf/solver.md, "logmux: the residual").
 *   Either way a sum is as bright as its brightest term (an absolute fit
 *   would let highlights decide); the Jacobian row is omega_i sum_k w_ik
 *   (x_l + eps) u_l with omega_i = 1 / (yh_i + eps W_i) for the log
 *   residual, recomputed at every evaluated point.
 *   s_k = sigma_k / sqrt(prior_n): the spread of the training coefficients
 *     (U^T y over prior_n training columns), i.e. a Gaussian prior around the
 *     per-row median; lambda is then the expected relative residual of a row
 *     (the MAP estimate for that noise). prior_n 0 takes s_k = sigma_k.
 *
 * Iteration, per texel, batched over texel blocks for the GEMMs: start at
 * z = 0 (every row at its training median); forward L = U z (dgemm over the
 * needed rows only), the clamp below, yh, f; if f rose, halve the step back
 * towards the last accepted z and raise the damping mu (x4); else accept,
 * lower mu (/3), build J_i = omega_i sum_k w_ik (x_l + eps) u_l (clamped
 * entries have zero derivative), and solve (J^T J + lambda^2 S^-2 + mu
 * diag(J^T J)) delta = J^T r - lambda^2 S^-2 z by Cholesky (float64; the
 * prior makes it positive definite for lambda > 0; at lambda = 0 a
 * rank-deficient J^T J is kept definite by mu and by a 1e-12 relative
 * ridge). Stop when an accepted step lowers f by less than tol * f, or after
 * max_iter evaluations (counted in info.n_unconverged).
 *
 * Clamp (as paradigm 3's): u_l z is kept in [ln(eps / (ref_l + eps)),
 * ln((cap + eps) / (ref_l + eps))], i.e. 0 <= x_l <= cap, before the exp. A
 * fit that runs away in unobserved rows cannot overflow or go negative; the
 * final expansion counts the clamped entries (info.n_clamped).
 *
 * Posterior and the relative-error estimate. F / lambda^2 is the negative
 * log posterior (x2) of z for a relative noise lambda per row and the
 * prior above, so at the fit its Laplace covariance is
 *   C = lambda^2 (J^T J + lambda^2 S^-2)^-1
 * (J at the final z, clamped entries without derivative), and ln(x_l +
 * eps) has variance v_l = u_l C u_l^T: small for rows the frames pin down,
 * up to the prior's spread for rows no frame sees. opts.logvar receives
 * it (one d x d Cholesky per texel and a triangular solve with all n_lv
 * rows, n_lv d^2 flops: ~0.4 Gflop per texel at `small`). If x + eps is
 * log-normal (mean mu, variance v), the estimate minimising the expected
 * squared relative error E[((xh - x) / x)^2], the metric's mean relative
 * error, is E[1/x] / E[1/x^2] = exp(mu - 3 v / 2): below the MAP exp(mu)
 * by exp(-1.5 v), a lot for unseen rows, nothing for measured ones. It
 * trades a bias of 1.5 v in ln x (log-RMSE) for the overshoots that
 * dominate a mean of squared relative errors. btf_logmux_shrink applies
 * exp(-gamma v); `btf eval` picks gamma with lambda on a training leather.
 * The proxy picks gamma 3 to 6 (n_s 13 to 50), so the Laplace variance
 * reads 2-4x smaller than the errors it should describe. On the held-out
 * leathers the shrink lowers the mean relative error about 3x at an
 * unchanged log-RMSE (docs/perf/solver.md, "logmux: the shrink").
 *
 * Cost per texel and iteration: forward 2 n_need d, J m nnz_row d, Gram m d^2,
 * solve d^3 / 3. At `small` (m 550, d 128, QR199 100 LEDs per row) ~16 Mflop,
 * ~5-8 evaluations per texel. The Jacobian is one DGEMM per measurement
 * over the block's texels (jacobian_batch), and the posterior's product
 * with all n_lv rows a float32 triangular multiply (bench-logmux;
 * docs/perf/solver.md, "logmux: batching").
 * At `paper` (m 4400 at n_s 400, d 1024, 16384 texels) the Gram alone is
 * m d^2 = 4.6 Gflop per texel and evaluation, ~6e14 flop for 8: hours, not
 * the seconds of the linear solve. It is an offline reconstruction there,
 * unless the log basis is kept at d ~ 128 (the Gram then 0.07 Gflop).
 */
#include "robust-private.h"
#include "solver.h"

#include <cblas.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define SUB "logmux"
#define BLOCK 32

void btf_logmux_opts_default(btf_logmux_opts_t *o)
{
  memset(o, 0, sizeof *o);
  o->lambda = 0.02; /* what btf eval's training-leather rule picked at every n_s of `small` */
  o->max_iter = 40;
  o->tol = 1e-5;
  o->floor_rel = 1e-3;
  o->prior_n = 0;
  o->cap = 0;
  o->log_resid = 1;
}

void btf_logmux_opts_product(btf_logmux_opts_t *o)
{
  btf_logmux_opts_default(o);
  o->robust = 2; /* the weight model for measured data (docs/data.md) */
}

typedef struct tex {
  double f_prev, mu, *z, *z_prev;
  int iters, done, round;
  int cap;           /* evaluations allowed: max_iter per round it will run */
  int stopped;       /* at the cap before the tolerance (unconverged) */
} tex_t;

/* Cholesky solve of the d x d system G (row-major, overwritten) for h. */
static int spd_solve(double *G, int d, double *h)
{
  int info = LAPACKE_dpotrf(LAPACK_ROW_MAJOR, 'U', d, G, d);
  if (info) return info;
  return LAPACKE_dpotrs(LAPACK_ROW_MAJOR, 'U', d, 1, G, d, h, 1);
}

/* J (m x d) of texel j: J_i = omega_i sum_k w_ik (x_l + eps) u_l over the
 * terms of row i, with E = x + eps of the needed rows (<= 0: clamped, no
 * derivative). */
static void jacobian(const btf_logmux_rows_t *rows, const double *om, int n_tx, int j,
                     const double *E, const int *qloc, const double *Us, int d, double *J)
{
  for (int i = 0; i < rows->m; i++) {
    double *Ji = J + (size_t)i * d;
    memset(Ji, 0, sizeof(double) * d);
    double w = om[(size_t)i * n_tx + j];
    if (w == 0) continue;
    for (int q = rows->ptr[i]; q < rows->ptr[i + 1]; q++) {
      double e = E[qloc[q]];
      if (e <= 0) continue;
      double c = w * rows->w[q] * e;
      const double *u = Us + (size_t)qloc[q] * d;
      for (int k = 0; k < d; k++) Ji[k] += c * u[k];
    }
  }
}

/* J of several texels of a block at once, J_t = J + t m d (m x d,
 * row-major) for the block's texels tb[0..na): per measurement i one DGEMM
 * C U_i, with C[t][k] = omega_{i,j} w_ik E_t[l_ik] (E_t = E + tb[t] ldE, x +
 * eps of the needed rows, <= 0: clamped, no derivative) and U_i the basis
 * rows of the terms of i gathered into Ui. The per-texel loop does the
 * same sum as na x nnz axpys; a DGEMM runs them at BLAS speed (the gather
 * is nnz_i d copies per measurement, paid once for all na texels). C holds
 * na x (most terms of a row), Ui (most terms) x d. */
static void jacobian_batch(const btf_logmux_rows_t *rows, const double *om, int n_tx, int j0,
                           const int *tb, int na, const double *E, size_t ldE, const int *qloc,
                           const double *Us, int d, double *C, double *Ui, double *J)
{
  const int m = rows->m;
  const size_t ldj = (size_t)m * d;
  for (int i = 0; i < m; i++) {
    const int p0 = rows->ptr[i], nq = rows->ptr[i + 1] - p0;
    if (!nq) {
      for (int t = 0; t < na; t++) memset(J + t * ldj + (size_t)i * d, 0, sizeof(double) * d);
      continue;
    }
    for (int k = 0; k < nq; k++)
      memcpy(Ui + (size_t)k * d, Us + (size_t)qloc[p0 + k] * d, sizeof(double) * d);
    for (int t = 0; t < na; t++) {
      const double w = om[(size_t)i * n_tx + j0 + tb[t]], *Et = E + tb[t] * ldE;
      double *Ct = C + (size_t)t * nq;
      for (int k = 0; k < nq; k++) {
        double e = Et[qloc[p0 + k]];
        Ct[k] = w != 0 && e > 0 ? w * rows->w[p0 + k] * e : 0.0;
      }
    }
    cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, na, d, nq, 1.0, C, nq, Ui, d, 0.0,
                J + (size_t)i * d, (int)ldj);
  }
}

/* Scratch of the Jacobians: nbj texels' J (m x d each) at a time, the
 * chunk capped so that J stays under ~256 MB at any size. */
typedef struct jac_scratch {
  int nbj, rowwise;
  double *J, *C, *Ui;
} jac_scratch_t;

/* The Jacobians of the block's texels tb[0..na) (na <= js->nbj) into
 * js->J, batched or (rowwise, or a single texel) one texel at a time. */
static void jacobians(const btf_logmux_rows_t *rows, const double *om, int n_tx, int j0,
                      const int *tb, int na, const double *E, size_t ldE, const int *qloc,
                      const double *Us, int d, jac_scratch_t *js)
{
  if (js->rowwise || na == 1) {
    for (int t = 0; t < na; t++)
      jacobian(rows, om, n_tx, j0 + tb[t], E + tb[t] * ldE, qloc, Us, d,
               js->J + (size_t)t * rows->m * d);
    return;
  }
  jacobian_batch(rows, om, n_tx, j0, tb, na, E, ldE, qloc, Us, d, js->C, js->Ui, js->J);
}

/* opts.logvar for the texels j0..j0+nb of a block, whose ln(x + eps) - ln
 * ref for every row are in Lf (n_lv x nb): J at that point, C = lambda^2
 * (J^T J + diag(prec))^-1 by Cholesky R^T R, then v_l = lambda^2 |u_l
 * R^-1|^2 for every row l. R and its inverse are float64; the product with
 * all n_lv rows (n_lv d^2 flops, most of the posterior's cost) is one
 * float32 triangular multiply (STRMM) of the float32 basis with R^-1
 * rounded to float32, twice the speed of the float64 solve: the variance feeds a
 * shrink factor exp(-gamma v), which a relative error of ~1e-6 d kappa(R)
 * in v does not move (test-logmux holds it to the float64 Laplace
 * covariance within 1e-3). Eb (nb x n_need), js and G are the fit's
 * scratch; *Xv (n_lv x d) and *Rv (d x d) floats, or on the reference path
 * *Xd (n_lv x d doubles, the solve on a copy of Ud), are allocated here. */
static int posterior_logvar(const btf_logbasis_t *lb, const btf_logmux_rows_t *rows,
                            int log_resid, double *om, const float *rw, int n_tx, int j0, int nb,
                            const double *Lf, const int *need, int n_need, const int *qloc,
                            const double *lo, const double *hi, const double *lref, const double *Us,
                            const double *prec, double lambda, double *Eb,
                            const int *tb, jac_scratch_t *js, double *G, float **Xv,
                            float **Rv, const double *Ud, double **Xd, float *logvar,
                            btf_error_t *err)
{
  const int n_lv = lb->n_lv, d = lb->d, m = rows->m, ref = js->rowwise;
  if (!ref && !*Xv) *Xv = malloc(sizeof(float) * (size_t)n_lv * d);
  if (!ref && !*Rv) *Rv = malloc(sizeof(float) * (size_t)d * d);
  if (ref && !*Xd) *Xd = malloc(sizeof(double) * (size_t)n_lv * d);
  if (ref ? !*Xd : !*Xv || !*Rv)
    return btf_error_set(err, BTF_ENOMEM, "logmux: out of memory (posterior)");
  float *X = *Xv, *Ri = *Rv;
  for (int b = 0; b < nb; b++) {
    double *Et = Eb + (size_t)b * n_need;
    for (int a = 0; a < n_need; a++) {
      double v = Lf[(size_t)need[a] * nb + b];
      Et[a] = v < lo[a] ? -exp(lo[a] + lref[a]) : v > hi[a] ? -exp(hi[a] + lref[a])
                                                             : exp(v + lref[a]);
    }
    /* the log residual's weights 1 / s at the final point (the fit's last
     * evaluation may have been a rejected step) */
    for (int i = 0; log_resid && i < m; i++) {
      double *w = om + (size_t)i * n_tx + j0 + b, sh = 0;
      if (*w == 0) continue;
      for (int q = rows->ptr[i]; q < rows->ptr[i + 1]; q++) sh += rows->w[q] * fabs(Et[qloc[q]]);
      *w = (rw ? rw[(size_t)i * n_tx + j0 + b] : 1.0) / sh;
    }
  }
  for (int c0 = 0; c0 < nb; c0 += js->nbj) {
    const int nc = nb - c0 < js->nbj ? nb - c0 : js->nbj;
    jacobians(rows, om, n_tx, j0, tb + c0, nc, Eb, (size_t)n_need, qloc, Us, d, js);
    for (int t = 0; t < nc; t++) {
      const int j = j0 + c0 + t;
      const double *J = js->J + (size_t)t * m * d;
      cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, m, 1.0, J, d, 0.0, G, d);
      double tr = 0;
      for (int k = 0; k < d; k++) tr += G[(size_t)k * d + k] + prec[k];
      for (int k = 0; k < d; k++) G[(size_t)k * d + k] += prec[k] + 1e-12 * tr / d;
      if (LAPACKE_dpotrf(LAPACK_ROW_MAJOR, 'U', d, G, d))
        return btf_error_set(err, BTF_ENUMERIC, "logmux: posterior of texel %d not definite", j);
      if (ref) { /* the reference: float64 u_l R^-1 by a triangular solve */
        double *Y = *Xd;
        memcpy(Y, Ud, sizeof(double) * (size_t)n_lv * d);
        cblas_dtrsm(CblasRowMajor, CblasRight, CblasUpper, CblasNoTrans, CblasNonUnit, n_lv, d,
                    1.0, G, d, Y, d);
        for (int l = 0; l < n_lv; l++) {
          const double *x = Y + (size_t)l * d;
          double s = 0;
          for (int k = 0; k < d; k++) s += x[k] * x[k];
          logvar[(size_t)l * n_tx + j] = (float)(lambda * lambda * s);
        }
        continue;
      }
      if (LAPACKE_dtrtri(LAPACK_ROW_MAJOR, 'U', 'N', d, G, d))
        return btf_error_set(err, BTF_ENUMERIC, "logmux: posterior of texel %d not definite", j);
      for (int r = 0; r < d; r++)
        for (int k = 0; k < d; k++) Ri[(size_t)r * d + k] = k < r ? 0.f : (float)G[(size_t)r * d + k];
      memcpy(X, lb->U, sizeof(float) * (size_t)n_lv * d);
      cblas_strmm(CblasRowMajor, CblasRight, CblasUpper, CblasNoTrans, CblasNonUnit, n_lv, d,
                  1.f, Ri, d, X, d);
      for (int l = 0; l < n_lv; l++) {
        const float *x = X + (size_t)l * d;
        double s = 0;
        for (int k = 0; k < d; k++) s += x[k] * x[k];
        logvar[(size_t)l * n_tx + j] = (float)(lambda * lambda * s);
      }
    }
  }
  return 0;
}

int btf_logbasis_fit_mux(const btf_logbasis_t *lb, const btf_logmux_rows_t *rows,
                         const float *Y, const uint8_t *mask, int n_tx,
                         const btf_logmux_opts_t *opts, float *Bh, btf_logmux_info_t *info,
                         btf_error_t *err)
{
  btf_logmux_opts_t o;
  if (info) memset(info, 0, sizeof *info);
  if (opts) o = *opts;
  else btf_logmux_opts_default(&o);
  if (!lb || !lb->U || !lb->ref || !lb->sigma || lb->n_lv <= 0 || lb->d <= 0 || !(lb->eps > 0))
    return btf_error_set(err, BTF_EINVAL, "logmux: basis not trained");
  if (!rows || rows->m <= 0 || !rows->ptr || !rows->lv || !rows->w || !Y || !Bh || n_tx <= 0)
    return btf_error_set(err, BTF_EINVAL, "logmux: bad arguments");
  if (!(o.lambda >= 0) || !isfinite(o.lambda) || o.max_iter < 1 || !(o.tol >= 0) ||
      !(o.cap > 0) || !isfinite(o.cap))
    return btf_error_set(err, BTF_EINVAL,
                         "logmux: lambda %g must be >= 0, max_iter %d >= 1, tol %g >= 0 and "
                         "cap %g > 0 (the brightest plausible entry)",
                         o.lambda, o.max_iter, o.tol, o.cap);
  const int n_lv = lb->n_lv, d = lb->d, m = rows->m;
  const double eps = lb->eps;
  if (rows->ptr[0] != 0)
    return btf_error_set(err, BTF_EINVAL, "logmux: row pointer must start at 0");
  for (int i = 0; i < m; i++) {
    if (rows->ptr[i + 1] < rows->ptr[i])
      return btf_error_set(err, BTF_EINVAL, "logmux: row pointer decreases at row %d", i);
    for (int q = rows->ptr[i]; q < rows->ptr[i + 1]; q++) {
      if (rows->lv[q] < 0 || rows->lv[q] >= n_lv || !isfinite(rows->w[q]))
        return btf_error_set(err, BTF_EINVAL, "logmux: row %d term %d: lv %d outside 0..%d or "
                             "weight %g not finite", i, q, rows->lv[q], n_lv - 1,
                             (double)rows->w[q]);
      if (o.log_resid && rows->w[q] < 0)
        return btf_error_set(err, BTF_EINVAL, "logmux: row %d term %d: weight %g < 0 has no "
                             "log residual (a sum of light is positive)", i, q,
                             (double)rows->w[q]);
    }
  }
  for (int k = 0; k < d; k++)
    if (!(lb->sigma[k] > 0) || !isfinite(lb->sigma[k]))
      return btf_error_set(err, BTF_ENUMERIC, "logmux: sigma[%d] = %g must be > 0", k,
                           (double)lb->sigma[k]);

  const int nnz = rows->ptr[m];
  int *loc = malloc(sizeof(int) * n_lv), *need = malloc(sizeof(int) * n_lv);
  int *qloc = malloc(sizeof(int) * (nnz ? nnz : 1));
  double *om = malloc(sizeof(double) * (size_t)m * n_tx);
  double *res = malloc(sizeof(double) * (size_t)m * BLOCK);
  double *prec = malloc(sizeof(double) * d);
  int rc = 0;
  double *Us = NULL, *lref = NULL, *lo = NULL, *hi = NULL, *L = NULL, *Zb = NULL, *G = NULL,
         *g = NULL, *Ud = NULL, *E = NULL;
  float *Xv = NULL, *Rv = NULL;
  double *Xd = NULL, *lt = NULL, *ex = NULL; /* ex: each row's floor above eps W */
  float *rw = NULL; /* the robust rounds' factor on each reading's weight */
  const int rounds = o.log_resid && o.robust > 0 ? o.robust : 0;
  long n_rej = 0;
  tex_t *tx = NULL;
  jac_scratch_t js = {0};
  int tb[BLOCK], tall[BLOCK];
  if (!loc || !need || !qloc || !om || !res || !prec) goto oom;
  int n_need = 0;
  for (int l = 0; l < n_lv; l++) loc[l] = -1;
  for (int q = 0; q < nnz; q++) {
    int l = rows->lv[q];
    if (loc[l] < 0) {
      loc[l] = n_need;
      need[n_need++] = l;
    }
    qloc[q] = loc[l];
  }
  Us = malloc(sizeof(double) * (size_t)(n_need ? n_need : 1) * d);
  lref = malloc(sizeof(double) * (n_need ? n_need : 1));
  lo = malloc(sizeof(double) * (n_need ? n_need : 1));
  hi = malloc(sizeof(double) * (n_need ? n_need : 1));
  L = malloc(sizeof(double) * (size_t)(n_need ? n_need : 1) * BLOCK);
  E = malloc(sizeof(double) * (size_t)(n_need ? n_need : 1) * BLOCK);
  Zb = malloc(sizeof(double) * (size_t)d * BLOCK);
  G = malloc(sizeof(double) * (size_t)d * d);
  g = malloc(sizeof(double) * d);
  tx = calloc(BLOCK, sizeof *tx);
  {
    int row_max = 1;
    for (int i = 0; i < m; i++)
      if (rows->ptr[i + 1] - rows->ptr[i] > row_max) row_max = rows->ptr[i + 1] - rows->ptr[i];
    size_t per = sizeof(double) * (size_t)m * d;
    js.rowwise = o.reference_path;
    js.nbj = js.rowwise ? 1 : (int)((256u << 20) / per);
    js.nbj = js.nbj < 1 ? 1 : js.nbj > BLOCK ? BLOCK : js.nbj;
    js.J = malloc(per * js.nbj);
    js.C = malloc(sizeof(double) * (size_t)row_max * js.nbj);
    js.Ui = malloc(sizeof(double) * (size_t)row_max * d);
  }
  if (!Us || !lref || !lo || !hi || !L || !E || !Zb || !G || !g || !tx || !js.J || !js.C ||
      !js.Ui)
    goto oom;
  for (int b = 0; b < BLOCK; b++) tall[b] = b;
  for (int b = 0; b < BLOCK; b++) {
    tx[b].z = malloc(sizeof(double) * d);
    tx[b].z_prev = malloc(sizeof(double) * d);
    if (!tx[b].z || !tx[b].z_prev) goto oom;
  }
  for (int a = 0; a < n_need; a++) {
    int l = need[a];
    for (int k = 0; k < d; k++) Us[(size_t)a * d + k] = lb->U[(size_t)l * d + k];
    double rf = (double)lb->ref[l] + eps;
    lref[a] = log(rf);
    lo[a] = log(eps / rf);
    hi[a] = log((o.cap + eps) / rf);
  }
  double sn = o.prior_n > 0 ? sqrt(o.prior_n) : 1.0;
  for (int k = 0; k < d; k++) {
    double s = lb->sigma[k] / sn;
    prec[k] = o.lambda * o.lambda / (s * s);
  }
  /* measurement weights: om = 0 drops a masked (saturated, dead) or
   * non-finite reading; otherwise the relative residual's fixed 1 / max(y,
   * ey), or for the log residual a placeholder 1 that every evaluation
   * replaces by 1 / (yh + eps W) */
  if (o.log_resid) {
    /* ln t = ln(max(y, 0) + eps W): each term of the model is x + eps >= eps,
     * so a sum of W's worth of terms is at least eps W, and a reading below
     * that (noise around dark entries) is read as that floor */
    lt = malloc(sizeof(double) * (size_t)m * n_tx);
    ex = malloc(sizeof(double) * (size_t)m);
    if (!lt || !ex) goto oom;
    for (int i = 0; i < m; i++) {
      double W = 0;
      for (int q = rows->ptr[i]; q < rows->ptr[i + 1]; q++) W += rows->w[q];
      /* the camera's noise, where it is above eps W, is the floor: a dark
       * reading's noise then costs what it is, not ln(noise / eps W) */
      ex[i] = btf_logmux_row_floor(rows, i, eps * W) - eps * W;
      for (int j = 0; j < n_tx; j++) {
        size_t e = (size_t)i * n_tx + j;
        /* a row with no light (W 0) says nothing */
        om[e] = W > 0 && isfinite(Y[e]) && (!mask || mask[e]) ? 1.0 : 0.0;
        if (om[e] != 0) lt[e] = log(fmax(Y[e], 0.0) + eps * W + ex[i]);
      }
    }
    if (rounds) {
      /* a reading below -20 eps W sits out the first fit (-1), as in
       * recon.c: noise does not read so far below 0; the first reweighting
       * judges it (a 0 stays in: a clipped dark reading; a dead camera's
       * images are the frame rule's, btf_frame_dead_cameras) */
      if (!(rw = malloc(sizeof(float) * (size_t)m * n_tx))) goto oom;
      /* So does one more than a factor e^7 (1100) above what the prior
       * predicts (z = 0: every entry at the basis's reference, already at
       * the sample's level in the leveled fit): a camera at a wrong scale,
       * a hot pixel. A clean reading of a texel is within a few units of
       * it; fitted from the start, the gross one pulls the first fit
       * enough to hide. */
      for (int i = 0; i < m; i++) {
        double W = 0, s0 = 0;
        for (int q = rows->ptr[i]; q < rows->ptr[i + 1]; q++) {
          W += rows->w[q];
          s0 += rows->w[q] * ((double)lb->ref[rows->lv[q]] + eps);
        }
        const double l0 = s0 > 0 ? log(s0 + ex[i]) : 0;
        for (int j = 0; j < n_tx; j++) {
          size_t e = (size_t)i * n_tx + j;
          rw[e] = 1.f;
          if (om[e] != 0 &&
              (!(Y[e] > -BTF_ROBUST_NEG_FLOORS * (eps * W + ex[i])) ||
               lt[e] - l0 > BTF_ROBUST_PRIOR_CUT))
            rw[e] = -1.f, om[e] = 0;
        }
      }
    }
  } else {
    size_t n_ok = 0;
    float *tmp = malloc(sizeof(float) * (size_t)m * n_tx);
    if (!tmp) goto oom;
    for (size_t e = 0; e < (size_t)m * n_tx; e++)
      if (isfinite(Y[e]) && (!mask || mask[e])) tmp[n_ok++] = Y[e];
    double med = n_ok ? btf_median_inplace_f(tmp, n_ok) : NAN; /* tmp is a scratch copy */
    free(tmp);
    double ey = med > 0 && isfinite(med) ? o.floor_rel * med : 0;
    if (!(ey > 0)) ey = o.floor_rel * o.cap;
    for (size_t e = 0; e < (size_t)m * n_tx; e++)
      om[e] = isfinite(Y[e]) && (!mask || mask[e]) ? 1.0 / fmax(Y[e], ey) : 0.0;
  }

  long n_unconv = 0, iter_sum = 0;
  int iter_max = 0;
  for (int j0 = 0; j0 < n_tx && !rc; j0 += BLOCK) {
    int nb = n_tx - j0 < BLOCK ? n_tx - j0 : BLOCK;
    for (int b = 0; b < nb; b++) {
      memset(tx[b].z, 0, sizeof(double) * d);
      memset(tx[b].z_prev, 0, sizeof(double) * d);
      tx[b].f_prev = INFINITY;
      tx[b].mu = 1e-3;
      tx[b].iters = 0;
      tx[b].done = 0;
      /* the reweighting rounds only for a texel whose first fit held a
       * reading out: a clean texel's fit is the plain one (as recon.c) */
      int held = 0;
      for (int i = 0; rw && i < m && !held; i++) held = rw[(size_t)i * n_tx + j0 + b] < 0;
      tx[b].round = held ? 0 : rounds;
      tx[b].cap = o.max_iter * (1 + (held ? rounds : 0));
      tx[b].stopped = 0;
    }
    for (int pass = 0; pass < o.max_iter * (1 + rounds); pass++) {
      int live = 0;
      for (int b = 0; b < nb; b++) {
        if (!tx[b].done && tx[b].iters >= tx[b].cap) tx[b].done = tx[b].stopped = 1;
        live += !tx[b].done;
        for (int k = 0; k < d; k++) Zb[(size_t)k * nb + b] = tx[b].z[k];
      }
      if (!live) break;
      if (n_need)
        cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_need, nb, d, 1.0, Us, d, Zb, nb,
                    0.0, L, nb);
      /* evaluate every live texel; those whose step was accepted and
       * still move get a Gauss-Newton step below, their Jacobians batched */
      int na = 0;
      for (int b = 0; b < nb && !rc; b++) {
        tex_t *t = &tx[b];
        if (t->done) continue;
        int j = j0 + b;
        double *Et = E + (size_t)b * n_need, *rb = res + (size_t)b * m;
        t->iters++;
        /* E = x + eps at the clamped log value; a clamped entry flags its
         * derivative off by a negative sign */
        for (int a = 0; a < n_need; a++) {
          double v = L[(size_t)a * nb + b];
          if (v < lo[a]) Et[a] = -exp(lo[a] + lref[a]);
          else if (v > hi[a]) Et[a] = -exp(hi[a] + lref[a]);
          else Et[a] = exp(v + lref[a]);
        }
        double f = 0;
        for (int k = 0; k < d; k++) f += prec[k] * t->z[k] * t->z[k];
        for (int i = 0; i < m; i++) {
          double w = om[(size_t)i * n_tx + j];
          rb[i] = 0;
          if (w == 0) continue;
          if (o.log_resid) {
            /* s = yh + eps W > 0; the row's weight is 1 / s at this point,
             * which the Jacobian below (and the posterior) read */
            double sh = ex[i];
            for (int q = rows->ptr[i]; q < rows->ptr[i + 1]; q++)
              sh += rows->w[q] * fabs(Et[qloc[q]]);
            const double rwi = rw ? rw[(size_t)i * n_tx + j] : 1.0;
            om[(size_t)i * n_tx + j] = rwi / sh;
            rb[i] = rwi * (lt[(size_t)i * n_tx + j] - log(sh));
          } else {
            double yh = 0;
            for (int q = rows->ptr[i]; q < rows->ptr[i + 1]; q++)
              yh += rows->w[q] * (fabs(Et[qloc[q]]) - eps);
            rb[i] = w * (Y[(size_t)i * n_tx + j] - yh);
          }
          f += rb[i] * rb[i];
        }
        if (!isfinite(f)) {
          rc = btf_error_set(err, BTF_ENUMERIC, "logmux: objective not finite at texel %d", j);
          break;
        }
        if (f > t->f_prev) {
          /* backtrack halfway to the last accepted point, damp harder */
          for (int k = 0; k < d; k++) t->z[k] = 0.5 * (t->z[k] + t->z_prev[k]);
          t->mu *= 4;
          if (t->mu > 1e8) { /* no descent left at this point: keep the accepted one */
            t->done = 1;
            memcpy(t->z, t->z_prev, sizeof(double) * d);
          }
          continue;
        }
        int small = t->f_prev - f <= o.tol * f;
        t->f_prev = f;
        t->mu = fmax(t->mu / 3, 1e-9);
        if (small && t->round < rounds) {
          /* converged under these weights: reweigh every reading by the
           * biweight of its own log residual at this point, and go on from
           * here (the objective is a new one: judged afresh) */
          for (int i = 0; i < m; i++) {
            const size_t e = (size_t)i * n_tx + j;
            if (!(rw[e] < 0) && (om[e] == 0 || !(rw[e] > 0))) continue; /* masked, rejected */
            double sh = ex[i];
            for (int q = rows->ptr[i]; q < rows->ptr[i + 1]; q++)
              sh += rows->w[q] * fabs(Et[qloc[q]]);
            const double b = btf_robust__sqrt_biweight((lt[e] - log(sh)) / BTF_ROBUST_K_LOG);
            rw[e] = (float)b;
            om[e] = b > 0 ? b / sh : 0;
          }
          t->round++;
          t->f_prev = INFINITY;
          t->mu = 1e-3;
          continue;
        }
        if (small) {
          t->done = 1;
          continue;
        }
        tb[na++] = b;
      }
      /* J and the gradient at the point f (and res) was just evaluated */
      for (int c0 = 0; c0 < na && !rc; c0 += js.nbj) {
        const int nc = na - c0 < js.nbj ? na - c0 : js.nbj;
        jacobians(rows, om, n_tx, j0, tb + c0, nc, E, (size_t)n_need, qloc, Us, d, &js);
        for (int c = 0; c < nc; c++) {
          tex_t *t = &tx[tb[c0 + c]];
          const double *J = js.J + (size_t)c * m * d;
          cblas_dgemv(CblasRowMajor, CblasTrans, m, d, 1.0, J, d, res + (size_t)tb[c0 + c] * m,
                      1, 0.0, g, 1);
          cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, m, 1.0, J, d, 0.0, G, d);
          double tr = 0;
          for (int k = 0; k < d; k++) tr += G[(size_t)k * d + k];
          for (int k = 0; k < d; k++) {
            double gk = G[(size_t)k * d + k];
            G[(size_t)k * d + k] = gk + prec[k] + t->mu * gk + 1e-12 * tr / d;
            g[k] -= prec[k] * t->z[k];
          }
          memcpy(t->z_prev, t->z, sizeof(double) * d);
          if (spd_solve(G, d, g)) {
            /* not definite even with the ridge: damp and retry from here */
            t->mu *= 10;
            t->f_prev = INFINITY;
            continue;
          }
          for (int k = 0; k < d; k++) t->z[k] += g[k];
        }
      }
    }
    for (int b = 0; b < nb; b++) {
      for (int i = 0; rw && i < m; i++) n_rej += !(rw[(size_t)i * n_tx + j0 + b] > 0);
      if (!tx[b].done || tx[b].stopped) {
        n_unconv++;
        /* the last evaluated point may be a rejected one: keep the accepted */
        if (isfinite(tx[b].f_prev)) memcpy(tx[b].z, tx[b].z_prev, sizeof(double) * d);
      }
      if (o.coef)
        for (int k = 0; k < d; k++) o.coef[(size_t)k * n_tx + j0 + b] = (float)tx[b].z[k];
      iter_sum += tx[b].iters;
      if (tx[b].iters > iter_max) iter_max = tx[b].iters;
      for (int k = 0; k < d; k++) Zb[(size_t)k * nb + b] = tx[b].z[k];
    }
    /* expand every row of this block: Bh = clamp-exp(U z) */
    if (!Ud) {
      Ud = malloc(sizeof(double) * (size_t)n_lv * d);
      if (!Ud) goto oom;
      for (size_t e = 0; e < (size_t)n_lv * d; e++) Ud[e] = lb->U[e];
    }
    double *Lf = malloc(sizeof(double) * (size_t)n_lv * nb);
    if (!Lf) goto oom;
    cblas_dgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_lv, nb, d, 1.0, Ud, d, Zb, nb, 0.0,
                Lf, nb);
    for (int l = 0; l < n_lv; l++) {
      double rf = (double)lb->ref[l] + eps, vlo = log(eps / rf);
      double vhi = log((o.cap + eps) / rf);
      for (int b = 0; b < nb; b++) {
        double v = Lf[(size_t)l * nb + b];
        if (!(v >= vlo)) v = vlo, info ? info->n_clamped++ : 0;
        else if (v > vhi) v = vhi, info ? info->n_clamped++ : 0;
        Bh[(size_t)l * n_tx + j0 + b] = (float)(exp(v) * rf - eps);
      }
    }
    if (o.logvar && o.lambda > 0) {
      rc = posterior_logvar(lb, rows, o.log_resid, om, rw, n_tx, j0, nb, Lf, need, n_need, qloc,
                            lo, hi, lref, Us, prec, o.lambda, E, tall, &js, G, &Xv, &Rv, Ud,
                            &Xd, o.logvar, err);
    } else if (o.logvar) { /* lambda 0: no prior, no noise model; the MAP stands */
      for (int l = 0; l < n_lv; l++)
        for (int b = 0; b < nb; b++) o.logvar[(size_t)l * n_tx + j0 + b] = 0;
    }
    free(Lf);
  }
  if (info && !rc) {
    info->n_unconverged = n_unconv;
    info->n_rejected = n_rej;
    info->iters_mean = (double)iter_sum / n_tx;
    info->iters_max = iter_max;
    info->level = 1;
    info->cap = o.cap;
  }
  if (!rc && n_unconv)
    BTF_INFO(SUB, "%ld of %d texels stopped at max_iter %d before the tolerance", n_unconv, n_tx,
             o.max_iter);
  goto done;
oom:
  rc = btf_error_set(err, BTF_ENOMEM, "logmux: out of memory");
done:
  if (tx)
    for (int b = 0; b < BLOCK; b++) {
      free(tx[b].z);
      free(tx[b].z_prev);
    }
  free(tx);
  free(loc);
  free(need);
  free(qloc);
  free(om);
  free(rw);
  free(lt);
  free(ex);
  free(res);
  free(prec);
  free(Us);
  free(lref);
  free(lo);
  free(hi);
  free(L);
  free(E);
  free(Zb);
  free(js.J);
  free(js.C);
  free(js.Ui);
  free(G);
  free(g);
  free(Ud);
  free(Xv);
  free(Rv);
  free(Xd);
  return rc;
}

void btf_logmux_shrink(const btf_logbasis_t *lb, const float *Bh, const float *logvar,
                       size_t n, double gamma, float *Xo)
{
  const double eps = lb->eps;
  for (size_t e = 0; e < n; e++) {
    double v = logvar[e], x = Bh[e];
    if (!(gamma > 0) || !(v > 0) || !isfinite(x)) {
      Xo[e] = (float)x;
      continue;
    }
    double y = (x + eps) * exp(-gamma * v) - eps;
    Xo[e] = (float)(y > 0 ? y : 0);
  }
}

/* Orthonormalises the k columns of Y (n x k, row-major) in place by a
 * Householder QR. */
static int orth(float *Y, int n, int k, float *tau)
{
  if (LAPACKE_sgeqrf(LAPACK_ROW_MAJOR, n, k, Y, k, tau)) return 1;
  return LAPACKE_sorgqr(LAPACK_ROW_MAJOR, n, k, k, Y, k, tau) != 0;
}

int btf_logmux_var_lowrank(const float *logvar, int n_lv, int n_tx, int r, float *A, float *B,
                           btf_error_t *err)
{
  const int mn = n_lv < n_tx ? n_lv : n_tx;
  if (!logvar || !A || !B || r < 1 || r > mn)
    return btf_error_set(err, BTF_EINVAL, "logmux: rank %d outside 1..%d", r, mn);
  for (size_t e = 0; e < (size_t)n_lv * n_tx; e++)
    if (!isfinite(logvar[e]))
      return btf_error_set(err, BTF_EINVAL, "logmux: variance %zu is %g", e, (double)logvar[e]);
  /* range finder of k = r + 10 columns (Halko, Martinsson and Tropp 2011),
   * two power iterations: the variance field's spectrum falls fast (the
   * rows no frame sees share the prior's spread), so this is ample */
  int k = r + 10 < mn ? r + 10 : mn, rc = 0;
  float *Om = malloc(sizeof(float) * (size_t)n_tx * k), *Y = malloc(sizeof(float) * (size_t)n_lv * k);
  float *Z = malloc(sizeof(float) * (size_t)n_tx * k), *Bk = malloc(sizeof(float) * (size_t)k * n_tx);
  float *tau = malloc(sizeof(float) * k), *S = malloc(sizeof(float) * k);
  float *Ub = malloc(sizeof(float) * (size_t)k * k), *Vt = malloc(sizeof(float) * (size_t)k * n_tx);
  if (!Om || !Y || !Z || !Bk || !tau || !S || !Ub || !Vt) {
    rc = btf_error_set(err, BTF_ENOMEM, "logmux: out of memory (low-rank variance)");
    goto out;
  }
  uint64_t s = 0x853c49e6748fea9bull;
  for (size_t e = 0; e < (size_t)n_tx * k; e++) {
    s ^= s << 13, s ^= s >> 7, s ^= s << 17;
    Om[e] = (float)((double)(s >> 11) * (1.0 / 9007199254740992.0) - 0.5);
  }
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_lv, k, n_tx, 1.f, logvar, n_tx, Om, k,
              0.f, Y, k);
  if (orth(Y, n_lv, k, tau)) goto lapack;
  for (int q = 0; q < 2; q++) {
    cblas_sgemm(CblasRowMajor, CblasTrans, CblasNoTrans, n_tx, k, n_lv, 1.f, logvar, n_tx, Y, k,
                0.f, Z, k);
    if (orth(Z, n_tx, k, tau)) goto lapack;
    cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_lv, k, n_tx, 1.f, logvar, n_tx, Z, k,
                0.f, Y, k);
    if (orth(Y, n_lv, k, tau)) goto lapack;
  }
  /* B_k = Y^T V (k x n_tx) = Ub S Vt; V ~ (Y Ub_r S_r) Vt_r */
  cblas_sgemm(CblasRowMajor, CblasTrans, CblasNoTrans, k, n_tx, n_lv, 1.f, Y, k, logvar, n_tx,
              0.f, Bk, n_tx);
  if (LAPACKE_sgesdd(LAPACK_ROW_MAJOR, 'S', k, n_tx, Bk, n_tx, S, Ub, k, Vt, n_tx)) goto lapack;
  for (int l = 0; l < n_lv; l++)
    for (int c = 0; c < r; c++) {
      double acc = 0;
      for (int t = 0; t < k; t++) acc += (double)Y[(size_t)l * k + t] * Ub[(size_t)t * k + c];
      A[(size_t)l * r + c] = (float)(acc * S[c]);
    }
  memcpy(B, Vt, sizeof(float) * (size_t)r * n_tx);
  goto out;
lapack:
  rc = btf_error_set(err, BTF_ENUMERIC, "logmux: LAPACK failed in the low-rank variance");
out:
  free(Om), free(Y), free(Z), free(Bk), free(tau), free(S), free(Ub), free(Vt);
  return rc;
}

static int cmp_dbl(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

/* exp of the median over the readings (subsampled to ~1e6) of ln(max(y,
 * 0) + eps W) - ln(yh + eps W), yh = sum_k w_k x_k with x the fit Bh, or
 * (Bh NULL) the training median ref: the frames' level against the fit,
 * or against the basis at z = 0. 1 when nothing is measured. */
static double level_of(const btf_logbasis_t *lb, const btf_logmux_rows_t *rows, const float *Y,
                       const uint8_t *mask, int n_tx, const float *Bh)
{
  if (!lb || !lb->ref || !rows || rows->m <= 0 || !Y || n_tx <= 0) return 1;
  const double eps = lb->eps;
  const size_t n_all = (size_t)rows->m * n_tx;
  /* the median of a million is exact to far below the level's own spread,
   * and paper-size frames stay cheap */
  const size_t stride = n_all > 1000000 ? n_all / 1000000 + 1 : 1;
  double *v = malloc(sizeof(double) * (n_all / stride + 1));
  if (!v) return 1;
  size_t n = 0;
  for (int i = 0; i < rows->m; i++) {
    double W = 0;
    for (int q = rows->ptr[i]; q < rows->ptr[i + 1]; q++) W += rows->w[q];
    if (!(W > 0)) continue;
    for (int j = 0; j < n_tx; j++) {
      size_t e = (size_t)i * n_tx + j;
      if (e % stride || !isfinite(Y[e]) || (mask && !mask[e])) continue;
      double yh = 0;
      for (int q = rows->ptr[i]; q < rows->ptr[i + 1]; q++)
        yh += rows->w[q] * (double)(Bh ? Bh[(size_t)rows->lv[q] * n_tx + j] : lb->ref[rows->lv[q]]);
      const double fl = btf_logmux_row_floor(rows, i, eps * W);
      double r = log(fmax(Y[e], 0.0) + fl) - log(fmax(yh, 0.0) + fl);
      if (isfinite(r)) v[n++] = r;
    }
  }
  double g = 1;
  if (n) {
    qsort(v, n, sizeof *v, cmp_dbl);
    g = exp(n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]));
  }
  free(v);
  /* the range a float32 basis and its cap can carry */
  return isfinite(g) && g > 1e-20 && g < 1e20 ? g : 1;
}

double btf_logmux_resid_level(const btf_logbasis_t *lb, const btf_logmux_rows_t *rows,
                              const float *Y, const uint8_t *mask, int n_tx, const float *Bh)
{
  return Bh ? level_of(lb, rows, Y, mask, n_tx, Bh) : 1;
}

#define LEVEL_TOL 1.5 /* a fit whose level is within this factor stands */
#define LEVEL_FITS 4
#define LEVEL_FAR 10.0 /* beyond in-class spread of the z = 0 ratio (0.85-5.6) */
/* Why the first fit is always as trained, and the ratio to the training
 * median's prediction (z = 0) only a second guess: held-out leathers read
 * from 0.85 to 5.6 that way (btf eval --preset tiny, 3 folds; leather-03 is
 * a pale one), and fitting a pale leather at 5.6 doubled its log-RMSE
 * (0.27 -> 0.65 on the S-matrix at n_s 46) although the basis spans it. Its
 * own fit's residual level stays within 1.5 there. A sample 100x brighter
 * leaves a residual level of only ~2.5 after the first fit (the prior and
 * the cap absorb the rest), so the second fit starts at the z = 0 ratio
 * (~100) when that is further from 1, then refines on residuals. */

int btf_logbasis_fit_mux_leveled(const btf_logbasis_t *lb, const btf_logmux_rows_t *rows,
                                 const float *Y, const uint8_t *mask, int n_tx,
                                 const btf_logmux_opts_t *opts, float *ref, btf_logbasis_t *lbl,
                                 double *level, double *cap_used, float *Bh,
                                 btf_logmux_info_t *info, btf_error_t *err)
{
  btf_logmux_opts_t o;
  if (opts) o = *opts;
  else btf_logmux_opts_default(&o);
  const double cap0 = o.cap;
  double g = 1;
  *lbl = *lb;
  int rc = 0;
  /* frames far from the training median's prediction start at that ratio */
  const double g0 = level_of(lb, rows, Y, mask, n_tx, NULL);
  if (g0 > LEVEL_FAR || g0 < 1 / LEVEL_FAR) g = g0;
  for (int fit = 0; fit < LEVEL_FITS; fit++) {
    if (g != 1) btf_logbasis_at_level(lb, g, ref, lbl);
    o.cap = cap0 * g;
    if ((rc = btf_logbasis_fit_mux(lbl, rows, Y, mask, n_tx, &o, Bh, info, err))) break;
    double r = btf_logmux_resid_level(lbl, rows, Y, mask, n_tx, Bh);
    if (r <= LEVEL_TOL && r >= 1 / LEVEL_TOL) break;
    double gn = g * r;
    if (fit == 0 && g == 1 && fabs(log(g0)) > fabs(log(gn))) gn = g0;
    if (!(gn > 1e-20 && gn < 1e20) || fit == LEVEL_FITS - 1) break;
    BTF_INFO(SUB, "fit %d: the frames are %.3g x the fit at level %.3g; fitting at %.3g", fit + 1,
             r, g, gn);
    g = gn;
  }
  *level = g;
  *cap_used = o.cap;
  if (info) info->level = g, info->cap = o.cap;
  return rc;
}

void btf_logbasis_at_level(const btf_logbasis_t *lb, double g, float *ref, btf_logbasis_t *out)
{
  *out = *lb;
  for (int l = 0; l < lb->n_lv; l++) ref[l] = (float)(g * lb->ref[l]);
  out->ref = ref;
  out->eps = g * lb->eps;
  out->train_max = g * lb->train_max;
}

double btf_logmux_row_floor(const btf_logmux_rows_t *rows, int i, double eps_w)
{
  const double n = rows && rows->noise ? (double)rows->noise[i] : 0;
  return n > eps_w && isfinite(n) ? n : eps_w;
}
