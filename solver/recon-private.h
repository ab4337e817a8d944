/* recon-private.h — kernels shared by recon.c and online.c. Not for other
 * modules. All float64. */
#ifndef BTF_RECON_PRIVATE_H
#define BTF_RECON_PRIVATE_H

#include "solver/solver.h"

/* Solve (G + lam2 I) z = h for nrhs right-hand sides (h: d x nrhs, row-major,
 * overwritten by z) with G symmetric PSD (d x d, row-major, destroyed).
 * Cholesky with a 1-norm rcond estimate; if rcond < 1e-12 or the factor fails,
 * the eigendecomposition of G is used instead and eigenvalues below
 * rcond_eig * e_max are dropped (the minimum-norm limit). Returns 1 when the
 * eigen fallback was taken, 0 otherwise, or a negative code. */
int btf_recon__sym_solve(double *G, int d, double lam2, double *h, int nrhs,
                         double rcond_eig);

/* eps = floor_rel * median(Y) (non-finite ignored); fallbacks floor_rel *
 * max|Y|, then 1. */
double btf_recon__eps(const float *Y, size_t n, double floor_rel);

#endif
