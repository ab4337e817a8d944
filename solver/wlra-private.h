/* wlra-private.h — kernels of the relative-L2 WLRA, shared by wlra.c and
 * (later) an MPI driver. Not for other modules.
 *
 * Problem: D (m x n, float32, row-major, leading dimension ldd) is seen in
 * scaled units d^ = d * inv_scale, with weight w^ = 1 / max(d^, floor_hat)
 * and w^ = 0 where d is NaN/Inf. Scaling by a reference level (eps/floor)
 * keeps w^ <= 1/floor_hat and w^2 d^ <= 1/floor_hat in float32 whatever
 * units D comes in; it changes neither the minimiser U nor the objective,
 * and V^ = V * inv_scale.
 *
 * Kernels work on blocks so that a distributed driver can own texel
 * (column) blocks:
 *   V-step (per column j, sums over rows i): local to a column block.
 *   U-step (per row i, sums over columns j): every column block adds its
 *     part to G_R, R_R of a row block; those sums are the reductions
 *     (MPI_Allreduce) before btf_wlra__ustep_solve.
 * Packed Grams: system o's Gram is the upper triangle of
 * sum_k q_ko f_k f_k^T, index (a<=b) -> a*c - a*(a-1)/2 + (b-a), p =
 * c(c+1)/2 entries, stored system-minor: entry t of system o at
 * G[t * n_sys + o] (p x n_sys), right-hand sides likewise (c x n_sys), so
 * that the batched solves read 8 systems' entry t contiguously.
 */
#ifndef BTF_WLRA_PRIVATE_H
#define BTF_WLRA_PRIVATE_H

#include "solver/solver.h"

#include <math.h>
#include <stdint.h>

typedef struct btf_wlra__prob {
  const float *D;
  int m, n;
  size_t ldd;
  double inv_scale;  /* d^ = d * inv_scale */
  double floor_hat;  /* w^ = 1 / max(d^, floor_hat) */
  /* Optional: the scale each entry's weight is taken from, in D's units and
   * layout (leading dimension ldd): w^ = 1 / max(s * inv_scale, floor_hat)
   * instead of from d itself, so that a noisy or negative d is weighed by
   * what it should be (the weight model, robust.c). s = +Inf gives weight 0
   * (the entry is masked). NULL: weights come from D. */
  const float *S;
} btf_wlra__prob_t;

/* Counters a solve pass fills (summed over calls). */
typedef struct btf_wlra__stats {
  long n_solve;      /* small systems solved */
  long n_refine64;   /* ... whose Gram was recomputed in float64 */
  long n_ridge;      /* ... that needed the ridge (singular/rank-deficient) */
  double flops;      /* GEMM flops spent (for GFLOP/s reports) */
} btf_wlra__stats_t;

/* Rcond (1-norm, Jacobi-scaled Gram) below which a float32 Gram is not
 * trusted and the system is rebuilt in float64; and below which a float64
 * Gram gets the ridge. See wlra.c. */
#ifndef BTF_WLRA__TAU32
#define BTF_WLRA__TAU32 1e-6
/* ---- what wlra.c's files share ------------------------------------------ */
/* Workspaces of the small SPD solves (wlra-spd.c): one system, and SB_L
 * systems side by side (lane-minor: x[k * SB_L + l] is entry k of system l). */
typedef struct solve_ws {
  int c;
  double *A, *As, *b, *s, *work;
  int *iwork;
} solve_ws_t;

#define SB_L 8
typedef struct solve_batch {
  int c;
  double *A;   /* packed lower (column a holds rows b >= a), p x SB_L */
  double *b, *s, *x, *z, *cs; /* c x SB_L each */
} solve_batch_t;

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

/* The PRNG of the initialisation (splitmix64, Steele, Lea, Flood 2014). */
static inline uint64_t sm64(uint64_t *s)
{
  uint64_t z = (*s += 0x9e3779b97f4a7c15ULL);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}
/* Uniform in the open interval (-1/2, 1/2). */
static inline double sm64_centred(uint64_t *s)
{
  return ((double)(sm64(s) >> 11) + 0.5) * 0x1.0p-53 - 0.5;
}

/* wlra-spd.c: the small SPD solves, single and batched, and the V-step's
 * float64 rebuild of the systems the float32 solve refused. */
int btf_wlra__solve_ws_init(solve_ws_t *w, int c);
void btf_wlra__solve_ws_free(solve_ws_t *w);
int btf_wlra__spd_solve(solve_ws_t *w, double *v, double tau, int ridge,
                     btf_wlra__stats_t *st);
int btf_wlra__solve_batch_init(solve_batch_t *w, int c);
void btf_wlra__spd_solve_batch(solve_batch_t *w, const float *G, size_t ldg, const float *R,
                            size_t ldr, int nsys, double *v, unsigned char *ok,
                            double tau, btf_wlra__stats_t *st);
void btf_wlra__gram64(solve_ws_t *w, const double *Z, const double *y, int K);
int btf_wlra__vstep_rebuild64(const btf_wlra__prob_t *P, int c, const double *U,
                           const int *J, int nj, double *V, solve_ws_t *sw,
                           btf_wlra__stats_t *st);
/* wlra-ref.c: the reference steps, per-system Householder QR in float64. */
int btf_wlra__ref_vstep(const btf_wlra__prob_t *P, int c, const double *U, double *V,
                     btf_wlra__stats_t *st);
int btf_wlra__ref_ustep(const btf_wlra__prob_t *P, int c, const double *V, double *U,
                     btf_wlra__stats_t *st);
/* wlra-init.c: the fast initialisation (rank-one weights, truncated SVD). */
int btf_wlra__fast_init(const btf_wlra__prob_t *P, int c, uint64_t seed, double *U,
                     double *V);

#endif
#define BTF_WLRA__TAU64 1e-12

static inline size_t btf_wlra__p(int c) { return (size_t)c * (c + 1) / 2; }

/* Weighted least-squares step for V over columns [j0, j1): for each column
 * V[:, j] = argmin || diag(w^_j) (U v - d^_j) ||. U is m x c float64
 * row-major; V is c x n float64 row-major (only columns j0..j1 written).
 * Float32 SGEMM Grams (Khatri-Rao), float64 Cholesky, float64 rebuild of
 * ill-conditioned columns, ridge for singular ones. Returns 0 or
 * BTF_ENOMEM. */
int btf_wlra__vstep(const btf_wlra__prob_t *P, int c, const double *U, double *V,
                    int j0, int j1, btf_wlra__stats_t *st);

/* U-step, row block [i0, i1): accumulate every column block's part
 * (the reduction), then solve. Same precision rules as the V-step.
 * V is c x n float64; U m x c float64 (rows i0..i1 written). */
int btf_wlra__ustep(const btf_wlra__prob_t *P, int c, const double *V, double *U,
                    int i0, int i1, btf_wlra__stats_t *st);

/* Building blocks of the U-step for a distributed driver:
 * accumulate Gf (p x nr) and Rf (c x nr), float32, nr = i1 - i0,
 * system-minor (above), for rows [i0,i1) over
 * columns [j0,j1) (Vt is n x c float32 = V^T); then solve rows from the
 * reduced sums. */
/* krV: Khatri-Rao rows of all of Vt (n x p) if the caller built them
 * once, else NULL (then they are built into kr_buf, (j1-j0) x p).
 * q_buf, qd_buf: (i1-i0) x (j1-j0) floats each. */
void btf_wlra__ustep_accum(const btf_wlra__prob_t *P, int c, const float *Vt,
                           const float *krV, int i0, int i1, int j0, int j1,
                           float *Gf, float *Rf, float *kr_buf, float *q_buf,
                           float *qd_buf, btf_wlra__stats_t *st);
int btf_wlra__ustep_solve(const btf_wlra__prob_t *P, int c, const double *V,
                          int i0, int i1, const float *Gf, const float *Rf,
                          double *U, btf_wlra__stats_t *st);

/* Objective pieces over rows [i0,i1) x columns [j0,j1): sum of
 * (w^ (U V^ - d^))^2 and the count of weighted (finite) entries, float64.
 * Reduction over blocks is a plain sum. */
int btf_wlra__objective_block(const btf_wlra__prob_t *P, int c, const double *U,
                              const double *V, int i0, int i1, int j0, int j1,
                              double *sum2, size_t *count);

/* Median of the finite entries of x (quickselect on a copy; above 2^25
 * entries a fixed stride subsample of about 2^24 is used). NaN if none. */
double btf_wlra__median(const float *x, size_t n);

/* The weight model (robust.c). init: S for the first fit (max(d, phi) for
 * finite -phi < d <= hot_at on live rows, +Inf otherwise), counts into st
 * (reset). reweight: S from the prediction pred_scale * U V (U m x c, V
 * c x n, float64 row-major) and the biweight of the asinh residual; sets
 * st->cut, st->rejected and st->downweighted. BTF_ENOMEM or 0. */
void btf_robust__init(const float *D, int m, int n, size_t ldd, double phi,
                      const btf_robust_opts_t *o, float *S, btf_robust_stats_t *st);
int btf_robust__reweight(const float *D, int m, int n, size_t ldd, const double *U,
                         const double *V, int c, double pred_scale, double phi,
                         const btf_robust_opts_t *o, float *S, btf_robust_stats_t *st);

#endif
