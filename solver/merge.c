/* merge.c — merge per-material bases into one basis of d columns
 * (paper §3 last sentence, "similar to [dBSHK14]").
 *
 * Model: with U_m (n_lv x c_m, orthonormal) and sigma_m its values, form
 *   M = [U_1 S_1, ..., U_n S_n],  S_m = diag(sigma_m)^pow / ||sigma_m^pow||_2,
 * and return the top d left singular vectors of M with their singular values.
 * Normalising each material to unit Frobenius energy keeps a bright
 * material (absolute sigma in radiance units) from claiming the merged
 * basis: the WLRA already measured each material in the relative metric,
 * so every material gets an equal vote. Within a material the components
 * still count by their sigma, sharpened or flattened by pow (default 1;
 * 0 gives every column of every material equal weight).
 * sigma_out is rescaled by the mean of ||sigma_m^pow||_2 so that a single
 * material with pow = 1 gets exactly its own sigma back.
 *
 * Row normalisation (BTF_MERGE_ROWNORM, the default of btf_basis_merge):
 * the absolute SVD of M favours bright light/view rows, while the
 * projection that uses the basis weighs rows by 1/D. So M's rows are
 * scaled to unit norm first, the top-d left vectors P of diag(1/r) M are
 * mapped back (diag(r) P), re-orthonormalised (QR), and ordered with their
 * sigma by the SVD of Q^T M.
 *
 * The row normalisation was the best of the weightings tried, and the
 * merge is not what limits the held-out error (docs/perf/solver.md,
 * "merge: weighting"; bench-merge).
 *
 * Precision: M and its thin SVD (dgesdd) in float64; the output is float32,
 * orthonormal to ~1e-7. Cost 4 n_lv T^2 + O(T^3), T = sum c_m (paper:
 * 11 x 256 = 2816 columns, 26136 rows: ~1e12 flop, 0.6 GB for M and its
 * left vectors). d > T or d > n_lv is an error (BTF_ERANGE): the merged
 * basis cannot have more directions than its inputs span.
 */
#include "solver/solver.h"

#include <cblas.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Row-normalised variant: SVD of diag(1/r) M, r_i = ||M_i,:|| (floored at
 * 1e-6 max r), left vectors P mapped back as diag(r) P, orthonormalised by
 * QR to Q; then the SVD of Q^T M orders Q's directions and gives sigma. */
static int rownorm_basis(int n_lv, long T, int d, double *M, double *Uo, double *s,
                         btf_error_t *err)
{
  double *r = malloc(sizeof(double) * n_lv), *Mc = malloc(sizeof(double) * (size_t)n_lv * T);
  double *B = malloc(sizeof(double) * (size_t)d * T), *X = malloc(sizeof(double) * (size_t)d * d);
  double *tau = malloc(sizeof(double) * d), *superb = malloc(sizeof(double) * (T + d + 2));
  double *Q = malloc(sizeof(double) * (size_t)n_lv * d), vt = 0;
  int rc = 0;
  if (!r || !Mc || !B || !X || !tau || !superb || !Q) {
    rc = btf_error_set(err, BTF_ENOMEM, "merge: out of memory");
    goto out;
  }
  double rmax = 0;
  for (int i = 0; i < n_lv; i++) {
    double a = 0;
    for (long k = 0; k < T; k++) a += M[i + (size_t)k * n_lv] * M[i + (size_t)k * n_lv];
    r[i] = sqrt(a);
    if (r[i] > rmax) rmax = r[i];
  }
  for (int i = 0; i < n_lv; i++)
    if (!(r[i] > 1e-6 * rmax)) r[i] = 1e-6 * rmax > 0 ? 1e-6 * rmax : 1;
  for (long k = 0; k < T; k++)
    for (int i = 0; i < n_lv; i++) Mc[i + (size_t)k * n_lv] = M[i + (size_t)k * n_lv] / r[i];
  if (LAPACKE_dgesvd(LAPACK_COL_MAJOR, 'S', 'N', n_lv, (int)T, Mc, n_lv, s, Uo, n_lv, &vt, 1,
                     superb)) {
    rc = btf_error_set(err, BTF_ENUMERIC, "merge: SVD did not converge");
    goto out;
  }
  for (int a = 0; a < d; a++)
    for (int i = 0; i < n_lv; i++) Q[i + (size_t)a * n_lv] = Uo[i + (size_t)a * n_lv] * r[i];
  if (LAPACKE_dgeqrf(LAPACK_COL_MAJOR, n_lv, d, Q, n_lv, tau) ||
      LAPACKE_dorgqr(LAPACK_COL_MAJOR, n_lv, d, d, Q, n_lv, tau)) {
    rc = btf_error_set(err, BTF_ENUMERIC, "merge: QR failed");
    goto out;
  }
  /* B = Q^T M (d x T), column-major */
  for (long k = 0; k < T; k++)
    for (int a = 0; a < d; a++) {
      double acc = 0;
      for (int i = 0; i < n_lv; i++) acc += Q[i + (size_t)a * n_lv] * M[i + (size_t)k * n_lv];
      B[a + (size_t)k * d] = acc;
    }
  if (LAPACKE_dgesvd(LAPACK_COL_MAJOR, 'S', 'N', d, (int)T, B, d, s, X, d, &vt, 1, superb)) {
    rc = btf_error_set(err, BTF_ENUMERIC, "merge: SVD did not converge");
    goto out;
  }
  for (int a = 0; a < d; a++)
    for (int i = 0; i < n_lv; i++) {
      double acc = 0;
      for (int t = 0; t < d; t++) acc += Q[i + (size_t)t * n_lv] * X[t + (size_t)a * d];
      Uo[i + (size_t)a * n_lv] = acc;
    }
out:
  free(r);
  free(Mc);
  free(B);
  free(X);
  free(tau);
  free(superb);
  free(Q);
  return rc;
}

int btf_basis_merge_pow(int n_mat, const float *const *U, const float *const *sigma,
                        const int *c, int n_lv, int d, double pow_sigma, float *U_out,
                        float *sigma_out, btf_error_t *err)
{
  return btf_basis_merge_rows(n_mat, U, sigma, c, n_lv, d, pow_sigma, 0, U_out, sigma_out,
                              err);
}

static int merge_rows_train(int n_mat, const float *const *U, const float *const *sigma,
                         const int *c, int n_lv, int d, double pow_sigma, int flags,
                         float *U_out, float *sigma_out, btf_error_t *err)
{
  if (n_mat <= 0 || !U || !sigma || !c || n_lv <= 0 || d <= 0 || !U_out || !sigma_out)
    return btf_error_set(err, BTF_EINVAL, "merge: bad arguments");
  if (!(pow_sigma >= 0) || !isfinite(pow_sigma))
    return btf_error_set(err, BTF_EINVAL, "merge: sigma power %g must be >= 0", pow_sigma);
  long T = 0;
  for (int k = 0; k < n_mat; k++) {
    if (c[k] <= 0 || !U[k] || !sigma[k])
      return btf_error_set(err, BTF_EINVAL, "merge: material %d has no basis", k);
    T += c[k];
  }
  if (d > T || d > n_lv)
    return btf_error_set(err, BTF_ERANGE,
                         "merge: d = %d exceeds the %ld input columns or n_lv = %d", d, T,
                         n_lv);
  double *M = malloc(sizeof(double) * (size_t)n_lv * T);
  double *s = malloc(sizeof(double) * T);
  double *Uo = malloc(sizeof(double) * (size_t)n_lv * T);
  double *vt = malloc(sizeof(double) * 1);
  int rc = 0;
  if (!M || !s || !Uo || !vt) {
    rc = btf_error_set(err, BTF_ENOMEM, "merge: out of memory (%ld columns)", T);
    goto out;
  }
  double norm_sum = 0;
  long col = 0;
  for (int k = 0; k < n_mat; k++) {
    double fn = 0;
    for (int a = 0; a < c[k]; a++) {
      double sg = sigma[k][a];
      if (!isfinite(sg) || sg < 0) {
        rc = btf_error_set(err, BTF_ENUMERIC, "merge: material %d sigma[%d] = %g", k, a,
                           sg);
        goto out;
      }
      double w = pow_sigma == 0 ? 1.0 : pow(sg, pow_sigma);
      fn += w * w;
    }
    fn = sqrt(fn);
    if (!(fn > 0)) {
      rc = btf_error_set(err, BTF_ENUMERIC, "merge: material %d has all-zero sigma", k);
      goto out;
    }
    norm_sum += fn;
    for (int a = 0; a < c[k]; a++, col++) {
      double w = (pow_sigma == 0 ? 1.0 : pow(sigma[k][a], pow_sigma)) / fn;
      double *dst = M + (size_t)col * n_lv; /* column-major */
      for (int i = 0; i < n_lv; i++) {
        float x = U[k][(size_t)i * c[k] + a];
        if (!isfinite(x)) {
          rc = btf_error_set(err, BTF_ENUMERIC, "merge: material %d U[%d][%d] = %g", k,
                             i, a, (double)x);
          goto out;
        }
        dst[i] = w * x;
      }
    }
  }
  if (flags & BTF_MERGE_ROWNORM) {
    if ((rc = rownorm_basis(n_lv, T, d, M, Uo, s, err)))
      goto out;
    goto write;
  }
  /* Only left vectors are needed; dgesdd has no such mode, dgesvd does. */
  double *superb = malloc(sizeof(double) * (T > 1 ? T : 2));
  if (!superb) {
    rc = btf_error_set(err, BTF_ENOMEM, "merge: out of memory");
    goto out;
  }
  lapack_int info = LAPACKE_dgesvd(LAPACK_COL_MAJOR, 'S', 'N', n_lv, (int)T, M, n_lv, s,
                                   Uo, n_lv, vt, 1, superb);
  free(superb);
  if (info != 0) {
    rc = btf_error_set(err, BTF_ENUMERIC, "merge: SVD did not converge (info %d)",
                       (int)info);
    goto out;
  }
write:;
  double gscale = norm_sum / n_mat;
  for (int i = 0; i < n_lv; i++)
    for (int a = 0; a < d; a++)
      U_out[(size_t)i * d + a] = (float)Uo[i + (size_t)a * n_lv];
  for (int a = 0; a < d; a++)
    sigma_out[a] = (float)(s[a] * gscale);
out:
  free(M);
  free(s);
  free(Uo);
  free(vt);
  return rc;
}

/* Training: its BLAS on one thread (serial.c says why). */
int btf_basis_merge_rows(int n_mat, const float *const *U, const float *const *sigma,
                         const int *c, int n_lv, int d, double pow_sigma, int flags,
                         float *U_out, float *sigma_out, btf_error_t *err)
{
  btf_blas_serial_enter();
  int rc = merge_rows_train(n_mat, U, sigma, c, n_lv, d, pow_sigma, flags, U_out, sigma_out, err);
  btf_blas_serial_leave();
  return rc;
}


int btf_basis_merge(int n_mat, const float *const *U, const float *const *sigma,
                    const int *c, int n_lv, int d, float *U_out, float *sigma_out,
                    btf_error_t *err)
{
  return btf_basis_merge_rows(n_mat, U, sigma, c, n_lv, d, 1.0, BTF_MERGE_ROWNORM, U_out,
                              sigma_out, err);
}

/* Rows a material's fit never saw (a view its inspection left out) come
 * out of the WLRA as zeros: the U-step's ridge gives an unobserved row the
 * minimum-norm answer. Merged as they are, those zeros say "this material
 * is black there" and pull the merged basis. So they are filled first,
 * from the other materials: with O = [U_j S_j] (j != k, S_j as the merge
 * weighs it, rows unmasked in j) and K material k's known rows,
 * W = argmin ||O[K] W - U_k[K]||^2 + ridge, and U_k[masked] = O[masked] W.
 * One solve per material on the normal equations (Cholesky, ridge 1e-8 x
 * the mean diagonal: O's columns are near-collinear across similar
 * materials). A row masked in every material stays zero: nothing knows it.
 * This fill beat zeros and an EM fill from the merged basis on dead views
 * (docs/perf/solver.md, "merge: filling masked rows"). Cost per masked
 * material: 2 n_lv T^2 flop (dsyrk), T = sum c_m; memory n_lv T doubles
 * twice (paper: 11 x 256 columns, 0.6 GB each, ~1.6 Tflop in all). */
int btf_basis_merge_masked(int n_mat, const float *const *U, const float *const *sigma,
                           const int *c, int n_lv, int d, const unsigned char *const *row_mask,
                           float *U_out, float *sigma_out, btf_error_t *err)
{
  int any = 0;
  for (int k = 0; row_mask && k < n_mat; k++)
    for (int i = 0; row_mask[k] && i < n_lv && !any; i++)
      any = row_mask[k][i] != 0;
  if (!any)
    return btf_basis_merge(n_mat, U, sigma, c, n_lv, d, U_out, sigma_out, err);
  long T = 0;
  for (int k = 0; k < n_mat; k++)
    T += c[k] > 0 ? c[k] : 0;
  const float **Uf = calloc(n_mat, sizeof *Uf);
  float **own = calloc(n_mat, sizeof *own);
  double *O = malloc(sizeof(double) * (size_t)n_lv * T); /* row-major n_lv x T */
  double *G = malloc(sizeof(double) * (size_t)T * T), *R = malloc(sizeof(double) * (size_t)T * T);
  int rc = 0;
  if (!Uf || !own || !O || !G || !R) {
    rc = btf_error_set(err, BTF_ENOMEM, "merge: out of memory");
    goto out;
  }
  /* O: every material's columns as the merge weighs them; a masked row 0 */
  long col = 0;
  for (int k = 0; k < n_mat; k++) {
    double fn = 0;
    for (int a = 0; a < c[k]; a++) fn += (double)sigma[k][a] * sigma[k][a];
    fn = fn > 0 ? sqrt(fn) : 1;
    for (int a = 0; a < c[k]; a++, col++)
      for (int i = 0; i < n_lv; i++)
        O[(size_t)i * T + col] = row_mask[k] && row_mask[k][i]
                                     ? 0
                                     : U[k][(size_t)i * c[k] + a] * (double)sigma[k][a] / fn;
  }
  col = 0;
  for (int k = 0; k < n_mat; col += c[k], k++) {
    Uf[k] = U[k];
    if (!row_mask[k] || c[k] <= 0) continue;
    const int ck = c[k];
    const long p = T - ck; /* the others' columns: [0, col) and [col + ck, T) */
    if (!(own[k] = malloc(sizeof(float) * (size_t)n_lv * ck))) {
      rc = btf_error_set(err, BTF_ENOMEM, "merge: out of memory");
      goto out;
    }
    memcpy(own[k], U[k], sizeof(float) * (size_t)n_lv * ck);
    Uf[k] = own[k];
    if (p <= 0) continue;
    /* the known rows of O (less material k's columns) and of U_k, packed */
    int nk = 0;
    for (int i = 0; i < n_lv; i++) nk += !row_mask[k][i];
    double *Ok = malloc(sizeof(double) * ((size_t)nk + 1) * p);
    double *Uk = malloc(sizeof(double) * ((size_t)nk + 1) * ck);
    double *o = malloc(sizeof(double) * (size_t)p);
    if (!Ok || !Uk || !o) {
      free(Ok);
      free(Uk);
      free(o);
      rc = btf_error_set(err, BTF_ENOMEM, "merge: out of memory");
      goto out;
    }
    for (int i = 0, r = 0; i < n_lv; i++) {
      if (row_mask[k][i]) continue;
      for (long a = 0, q = 0; a < T; a++)
        if (a < col || a >= col + ck) Ok[(size_t)r * p + q++] = O[(size_t)i * T + a];
      for (int b = 0; b < ck; b++) Uk[(size_t)r * ck + b] = U[k][(size_t)i * ck + b];
      r++;
    }
    cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, (int)p, nk, 1.0, Ok, (int)p, 0.0, G,
                (int)p);
    cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, (int)p, ck, nk, 1.0, Ok, (int)p, Uk,
                ck, 0.0, R, ck);
    free(Ok);
    free(Uk);
    double tr = 0;
    for (long a = 0; a < p; a++) tr += G[(size_t)a * p + a];
    for (long a = 0; a < p; a++) G[(size_t)a * p + a] += 1e-8 * (tr > 0 ? tr / p : 1);
    if (LAPACKE_dposv(LAPACK_ROW_MAJOR, 'U', (int)p, ck, G, (int)p, R, ck) != 0) {
      BTF_WARN("merge", "material %d: its masked rows could not be filled; left at zero", k);
      free(o);
      continue;
    }
    long filled = 0;
    for (int i = 0; i < n_lv; i++) {
      if (!row_mask[k][i]) continue;
      for (long a = 0, q = 0; a < T; a++)
        if (a < col || a >= col + ck) o[q++] = O[(size_t)i * T + a];
      for (int b = 0; b < ck; b++) {
        double v = 0;
        for (long a = 0; a < p; a++) v += o[a] * R[(size_t)a * ck + b];
        own[k][(size_t)i * ck + b] = (float)v;
      }
      filled++;
    }
    free(o);
    BTF_DBG("merge", "material %d: %ld masked rows filled from the other materials", k, filled);
  }
  rc = btf_basis_merge(n_mat, Uf, sigma, c, n_lv, d, U_out, sigma_out, err);
out:
  for (int k = 0; own && k < n_mat; k++) free(own[k]);
  free(own);
  free(Uf);
  free(O);
  free(G);
  free(R);
  return rc;
}
