/* wlra-spd.c — the small SPD solves of the WLRA steps (wlra.c): one c x c
 * system by Cholesky with a condition estimate and a ridge fallback, SB_L
 * systems at once in lanes (compiled for AVX-512 and AVX2 beside the
 * baseline), and the V-step's float64 rebuild of the systems the float32
 * batch refused. Their measurements are in docs/perf/wlra.md.
 */
#include "solver/wlra-private.h"

#include <cblas.h>
#include <float.h>
#include <lapacke.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* ---- small SPD solves ---------------------------------------------------- */

int btf_wlra__solve_ws_init(solve_ws_t *w, int c)
{
  w->c = c;
  w->A = malloc(sizeof(double) * ((size_t)2 * c * c + 8 * (size_t)c));
  w->iwork = malloc(sizeof(int) * (size_t)c);
  if (!w->A || !w->iwork) {
    free(w->A);
    free(w->iwork);
    w->A = NULL;
    w->iwork = NULL;
    return BTF_ENOMEM;
  }
  w->As = w->A + (size_t)c * c;
  w->b = w->As + (size_t)c * c;
  w->s = w->b + c;
  w->work = w->s + c;
  return 0;
}
void btf_wlra__solve_ws_free(solve_ws_t *w)
{
  free(w->A);
  free(w->iwork);
}

/* In-place lower Cholesky of A (c x c, column-major), left-looking with
 * axpy inner loops (vectorised; LAPACK's unblocked dpotf2 and dpocon pay
 * more in call overhead than in flops at c = 32). Returns 0, or j+1 if
 * the pivot of column j is not positive. */
static int chol_lower(double *A, int c)
{
  for (int j = 0; j < c; j++) {
    double *Aj = A + (size_t)j * c;
    for (int k = 0; k < j; k++) {
      const double *Ak = A + (size_t)k * c;
      const double ljk = Ak[j];
      for (int i = j; i < c; i++)
        Aj[i] -= Ak[i] * ljk;
    }
    double d = Aj[j];
    if (!(d > 0))
      return j + 1;
    d = sqrt(d);
    Aj[j] = d;
    const double inv = 1.0 / d;
    for (int i = j + 1; i < c; i++)
      Aj[i] *= inv;
  }
  return 0;
}

/* x <- (L L^T)^{-1} x. */
static void chol_solve(const double *L, int c, double *x)
{
  for (int j = 0; j < c; j++) {
    const double *Lj = L + (size_t)j * c;
    double xj = x[j] / Lj[j];
    x[j] = xj;
    for (int i = j + 1; i < c; i++)
      x[i] -= Lj[i] * xj;
  }
  for (int j = c - 1; j >= 0; j--) {
    const double *Lj = L + (size_t)j * c;
    /* four partial sums: the compiler will not reorder an FP reduction */
    double s0 = 0, s1 = 0, s2 = 0, s3 = 0;
    int i = j + 1;
    for (; i + 3 < c; i += 4) {
      s0 += Lj[i] * x[i];
      s1 += Lj[i + 1] * x[i + 1];
      s2 += Lj[i + 2] * x[i + 2];
      s3 += Lj[i + 3] * x[i + 3];
    }
    for (; i < c; i++)
      s0 += Lj[i] * x[i];
    x[j] = (x[j] - ((s0 + s1) + (s2 + s3))) / Lj[j];
  }
}

/* Reciprocal 1-norm condition estimate from the Cholesky factor: Hager's
 * estimator of ||A^{-1}||_1 (the algorithm behind LAPACK's dlacn2/dpocon;
 * A symmetric, so A^{-T} = A^{-1}), two iterations: at most three
 * solves, enough for a threshold decided in decades. */
static double chol_rcond(const double *L, int c, double anorm, double *x, double *z)
{
  double est = 0;
  int jprev = 0;
  for (int i = 0; i < c; i++)
    x[i] = 1.0 / c;
  for (int it = 0; it < 2; it++) {
    chol_solve(L, c, x);
    double nrm = 0;
    for (int i = 0; i < c; i++)
      nrm += fabs(x[i]);
    if (it > 0 && nrm <= est)
      break;
    est = nrm;
    for (int i = 0; i < c; i++)
      z[i] = x[i] >= 0 ? 1.0 : -1.0;
    chol_solve(L, c, z);
    int jmax = 0;
    double zx = 0; /* z^T x_current: x was ones/c, then e_jprev */
    for (int i = 0; i < c; i++) {
      if (fabs(z[i]) > fabs(z[jmax])) jmax = i;
      zx += z[i];
    }
    zx = it == 0 ? zx / c : z[jprev];
    if (it > 0 && fabs(z[jmax]) <= zx)
      break;
    jprev = jmax;
    for (int i = 0; i < c; i++)
      x[i] = i == jmax ? 1.0 : 0.0;
  }
  return est > 0 && anorm > 0 ? 1.0 / (anorm * est) : 0.0;
}

/* Solves w->A v = w->b (A: lower triangle, column-major, full c x c
 * storage). Jacobi scaling, float64 Cholesky, rcond check against tau.
 * Returns 1 if the system is not trusted at tau and ridge is 0 (caller
 * rebuilds in float64); with ridge set, regularises instead and returns 0.
 * A coefficient with a zero diagonal is set to 0. */
int btf_wlra__spd_solve(solve_ws_t *w, double *v, double tau, int ridge,
                     btf_wlra__stats_t *st)
{
  const int c = w->c;
  double *A = w->A, *b = w->b, *s = w->s;
  double maxd = 0;
  for (int a = 0; a < c; a++) {
    double d = A[a + (size_t)a * c];
    if (!isfinite(d))
      return ridge ? (memset(v, 0, sizeof(double) * c), 0) : 1;
    if (d > maxd) maxd = d;
  }
  st->n_solve++;
  if (!(maxd > 0)) {
    memset(v, 0, sizeof(double) * c);
    return 0;
  }
  for (int a = 0; a < c; a++) {
    double d = A[a + (size_t)a * c];
    s[a] = d > 0 ? 1.0 / sqrt(d) : 0.0;
  }
  for (int jb = 0; jb < c; jb++)
    for (int ia = jb; ia < c; ia++)
      A[ia + (size_t)jb * c] *= s[ia] * s[jb];
  for (int a = 0; a < c; a++) {
    if (s[a] == 0) { /* unidentifiable coefficient: decouple, v_a = 0 */
      for (int k = 0; k < c; k++) {
        if (k >= a) A[k + (size_t)a * c] = 0;
        else A[a + (size_t)k * c] = 0;
      }
      A[a + (size_t)a * c] = 1;
    }
    b[a] *= s[a];
  }
  /* 1-norm of the symmetric matrix from its lower triangle. */
  double anorm = 0;
  double *cs = w->work;
  for (int j = 0; j < c; j++)
    cs[j] = 0;
  for (int j = 0; j < c; j++)
    for (int i = j; i < c; i++) {
      double x = fabs(A[i + (size_t)j * c]);
      cs[j] += x;
      if (i != j) cs[i] += x;
    }
  for (int j = 0; j < c; j++)
    if (cs[j] > anorm) anorm = cs[j];
  if (ridge)
    memcpy(w->As, A, sizeof(double) * c * c);
  double delta = 0;
  for (;;) {
    int bad = chol_lower(A, c);
    if (!bad && chol_rcond(A, c, anorm + delta, w->work, w->work + c) >= tau)
      break;
    if (!ridge)
      return 1;
    delta = delta == 0 ? 1e-10 : delta * 100;
    if (delta > 1e2) { /* cannot happen for a finite PSD matrix; stay finite */
      memset(v, 0, sizeof(double) * c);
      return 0;
    }
    if (delta == 1e-10) st->n_ridge++;
    memcpy(A, w->As, sizeof(double) * c * c);
    for (int a = 0; a < c; a++)
      A[a + (size_t)a * c] += delta;
  }
  chol_solve(A, c, b);
  for (int a = 0; a < c; a++)
    v[a] = s[a] * b[a];
  return 0;
}

/* ---- batched small SPD solves: SB_L systems side by side --------------- */
/* The same arithmetic as btf_wlra__spd_solve (ridge 0), in the same order, on SB_L
 * systems at once, laid out lane-minor (x[k * SB_L + l] is entry k of
 * system l), so every inner loop is a loop over lanes that the compiler
 * vectorises and no lane waits on another; at c = 32 one scalar system
 * spent its time in loop overhead and dependent latencies (measurements
 * in the header). Lanes diverge only in data (pivot failures, the
 * estimator's column), never in control flow. */

/* The batched solves are compiled for AVX-512 and AVX2 (+FMA) beside the
 * baseline ISA and picked at load time (GCC function multiversioning);
 * the build's baseline x86-64 has 2-wide SSE2 vectors only. Fused
 * multiply-adds round once where the scalar solve rounds twice, so the
 * clones differ from spd_solve in the last bits. */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 11 && \
    defined(__linux__) && !defined(BTF_WLRA__NO_CLONES) /* (to test the baseline) */
#define SB_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define SB_CLONES
#endif
#define SB_INLINE static inline __attribute__((always_inline))


int btf_wlra__solve_batch_init(solve_batch_t *w, int c)
{
  size_t p = btf_wlra__p(c);
  w->c = c;
  w->A = btf_alloc(sizeof(double) * SB_L * (p + 5 * (size_t)c));
  if (!w->A)
    return BTF_ENOMEM;
  w->b = w->A + p * SB_L;
  w->s = w->b + (size_t)c * SB_L;
  w->x = w->s + (size_t)c * SB_L;
  w->z = w->x + (size_t)c * SB_L;
  w->cs = w->z + (size_t)c * SB_L;
  return 0;
}

/* x <- (L L^T)^{-1} x for every lane; L packed lower. Same operation
 * order as chol_solve. */
SB_INLINE void chol_solve_batch(const double *restrict L, int c, double *restrict x)
{
  size_t col = 0; /* offset of column j in packed storage */
  for (int j = 0; j < c; j++) {
    const double *Lj = L + col * SB_L; /* Lj[(i - j) * SB_L + l] = L_ij */
    double *xj = x + (size_t)j * SB_L, t[SB_L]; /* t: no aliasing with x_i */
    for (int l = 0; l < SB_L; l++)
      xj[l] = t[l] = xj[l] / Lj[l];
    for (int i = j + 1; i < c; i++) {
      const double *li = Lj + (size_t)(i - j) * SB_L;
      double *xi = x + (size_t)i * SB_L;
      for (int l = 0; l < SB_L; l++)
        xi[l] -= li[l] * t[l];
    }
    col += (size_t)(c - j);
  }
  for (int j = c - 1; j >= 0; j--) {
    col -= (size_t)(c - j);
    const double *Lj = L + col * SB_L;
    double s0[SB_L] = {0}, s1[SB_L] = {0}, s2[SB_L] = {0}, s3[SB_L] = {0};
    int i = j + 1;
    for (; i + 3 < c; i += 4) {
      const double *l0 = Lj + (size_t)(i - j) * SB_L, *x0 = x + (size_t)i * SB_L;
      for (int l = 0; l < SB_L; l++) {
        s0[l] += l0[l] * x0[l];
        s1[l] += l0[l + SB_L] * x0[l + SB_L];
        s2[l] += l0[l + 2 * SB_L] * x0[l + 2 * SB_L];
        s3[l] += l0[l + 3 * SB_L] * x0[l + 3 * SB_L];
      }
    }
    for (; i < c; i++) {
      const double *l0 = Lj + (size_t)(i - j) * SB_L, *x0 = x + (size_t)i * SB_L;
      for (int l = 0; l < SB_L; l++)
        s0[l] += l0[l] * x0[l];
    }
    double *xj = x + (size_t)j * SB_L;
    for (int l = 0; l < SB_L; l++)
      xj[l] = (xj[l] - ((s0[l] + s1[l]) + (s2[l] + s3[l]))) / Lj[l];
  }
}

/* Lower Cholesky of every lane of the packed A, as chol_lower. bad[l] is
 * set where a pivot is not positive (that lane's factor is then garbage,
 * its diagonal kept at 1 so that no lane produces NaN). */
SB_INLINE void chol_lower_batch(double *restrict A, int c, int *restrict bad)
{
  size_t colj = 0;
  for (int j = 0; j < c; j++) {
    double *Aj = A + colj * SB_L;
    size_t colk = 0;
    for (int k = 0; k < j; k++) {
      /* column k from row j on: Ak[(i - j) * SB_L + l] = A_ik */
      const double *Ak = A + (colk + (size_t)(j - k)) * SB_L;
      double ljk[SB_L];
      for (int l = 0; l < SB_L; l++)
        ljk[l] = Ak[l];
      for (int i = 0; i < c - j; i++)
        for (int l = 0; l < SB_L; l++)
          Aj[(size_t)i * SB_L + l] -= Ak[(size_t)i * SB_L + l] * ljk[l];
      colk += (size_t)(c - k);
    }
    double inv[SB_L];
    for (int l = 0; l < SB_L; l++) {
      double d = Aj[l];
      int ok = d > 0;
      bad[l] |= !ok;
      d = ok ? sqrt(d) : 1.0;
      Aj[l] = d;
      inv[l] = 1.0 / d;
    }
    for (int i = 1; i < c - j; i++)
      for (int l = 0; l < SB_L; l++)
        Aj[(size_t)i * SB_L + l] *= inv[l];
    colj += (size_t)(c - j);
  }
}

/* btf_wlra__spd_solve (ridge 0) on nsys systems: packed float Grams G, system-
 * minor (entry k of system l at G[k * ldg + l], p entries), right-hand
 * sides R likewise (R[a * ldr + l]), solutions to v (nsys x c, row l). ok[l] = 1 if system l is trusted at tau (v written), 0 if it
 * must be rebuilt in float64 (v row undefined). Bitwise the numbers of
 * spd_solve in the baseline clone. */
SB_CLONES void btf_wlra__spd_solve_batch(solve_batch_t *w, const float *G, size_t ldg, const float *R,
                            size_t ldr, int nsys, double *v, unsigned char *ok,
                            double tau, btf_wlra__stats_t *st)
{
  const int c = w->c;
  const size_t p = btf_wlra__p(c);
  double *A = w->A, *b = w->b, *s = w->s, *x = w->x, *z = w->z, *cs = w->cs;
  for (int l0 = 0; l0 < nsys; l0 += SB_L) {
    const int nl = nsys - l0 < SB_L ? nsys - l0 : SB_L;
    /* Load (lanes past nsys: identity systems, ignored). The inputs are
     * system-minor already, so this is a contiguous float -> double copy. */
    if (nl == SB_L) {
      for (size_t k = 0; k < p; k++)
        for (int l = 0; l < SB_L; l++)
          A[k * SB_L + l] = G[k * ldg + (size_t)l0 + l];
      for (int a = 0; a < c; a++)
        for (int l = 0; l < SB_L; l++)
          b[(size_t)a * SB_L + l] = R[(size_t)a * ldr + (size_t)l0 + l];
    } else {
      size_t k = 0;
      for (int a = 0; a < c; a++)
        for (int i = a; i < c; i++, k++)
          for (int l = 0; l < SB_L; l++)
            A[k * SB_L + l] = l < nl ? G[k * ldg + (size_t)l0 + l] : (double)(i == a);
      for (int a = 0; a < c; a++)
        for (int l = 0; l < SB_L; l++)
          b[(size_t)a * SB_L + l] = l < nl ? R[(size_t)a * ldr + (size_t)l0 + l] : 0.0;
    }
    /* Diagonal: non-finite -> not trusted; all <= 0 -> v = 0. */
    int fin[SB_L], zero[SB_L], bad[SB_L];
    double maxd[SB_L];
    for (int l = 0; l < SB_L; l++) {
      fin[l] = 1;
      maxd[l] = 0;
      bad[l] = 0;
    }
    {
      size_t k = 0;
      for (int a = 0; a < c; k += (size_t)(c - a), a++)
        for (int l = 0; l < SB_L; l++) {
          double d = A[k * SB_L + l];
          fin[l] &= isfinite(d) != 0;
          maxd[l] = d > maxd[l] ? d : maxd[l];
          s[(size_t)a * SB_L + l] = d > 0 ? 1.0 / sqrt(d) : 0.0;
        }
    }
    for (int l = 0; l < nl; l++)
      st->n_solve += fin[l];
    for (int l = 0; l < SB_L; l++)
      zero[l] = !(maxd[l] > 0);
    /* Jacobi scaling; a coefficient with s = 0 is decoupled (v_a = 0). */
    {
      size_t k = 0;
      for (int a = 0; a < c; a++) {
        const double *sa = s + (size_t)a * SB_L;
        for (int i = a; i < c; i++, k++) {
          const double *si = s + (size_t)i * SB_L;
          double *Ak = A + k * SB_L;
          for (int l = 0; l < SB_L; l++) {
            double y = Ak[l] * (si[l] * sa[l]);
            int dec = si[l] == 0 || sa[l] == 0;
            Ak[l] = dec ? (i == a ? 1.0 : 0.0) : y;
          }
        }
        for (int l = 0; l < SB_L; l++)
          b[(size_t)a * SB_L + l] *= sa[l];
      }
    }
    /* 1-norm of the symmetric matrix, in spd_solve's summation order. */
    for (size_t k = 0; k < (size_t)c * SB_L; k++)
      cs[k] = 0;
    {
      size_t k = 0;
      for (int j = 0; j < c; j++) {
        double *csj = cs + (size_t)j * SB_L;
        for (int l = 0; l < SB_L; l++)
          csj[l] += fabs(A[k * SB_L + l]);
        k++;
        for (int i = j + 1; i < c; i++, k++) {
          double *csi = cs + (size_t)i * SB_L;
          for (int l = 0; l < SB_L; l++) {
            double y = fabs(A[k * SB_L + l]);
            csj[l] += y;
            csi[l] += y;
          }
        }
      }
    }
    double anorm[SB_L];
    for (int l = 0; l < SB_L; l++) {
      anorm[l] = 0;
      for (int j = 0; j < c; j++)
        if (cs[(size_t)j * SB_L + l] > anorm[l]) anorm[l] = cs[(size_t)j * SB_L + l];
    }
    chol_lower_batch(A, c, bad);
    /* Hager's estimate as chol_rcond: solve with ones/c, then with sign(x),
     * then with e_jmax; est = the larger of the two norms. (chol_rcond's
     * second sign solve cannot change its result and is not done.) */
    double est[SB_L];
    for (size_t k = 0; k < (size_t)c * SB_L; k++)
      x[k] = 1.0 / c;
    chol_solve_batch(A, c, x);
    for (int l = 0; l < SB_L; l++)
      est[l] = 0;
    for (int i = 0; i < c; i++)
      for (int l = 0; l < SB_L; l++)
        est[l] += fabs(x[(size_t)i * SB_L + l]);
    for (size_t k = 0; k < (size_t)c * SB_L; k++)
      z[k] = x[k] >= 0 ? 1.0 : -1.0;
    chol_solve_batch(A, c, z);
    double zmax[SB_L], jmax[SB_L]; /* first index of max |z| (a double: vectorises) */
    for (int l = 0; l < SB_L; l++) {
      zmax[l] = fabs(z[l]);
      jmax[l] = 0;
    }
    for (int i = 1; i < c; i++)
      for (int l = 0; l < SB_L; l++) {
        double y = fabs(z[(size_t)i * SB_L + l]);
        int up = y > zmax[l];
        zmax[l] = up ? y : zmax[l];
        jmax[l] = up ? (double)i : jmax[l];
      }
    for (int i = 0; i < c; i++)
      for (int l = 0; l < SB_L; l++)
        x[(size_t)i * SB_L + l] = (double)i == jmax[l] ? 1.0 : 0.0;
    chol_solve_batch(A, c, x);
    double nrm[SB_L];
    for (int l = 0; l < SB_L; l++)
      nrm[l] = 0;
    for (int i = 0; i < c; i++)
      for (int l = 0; l < SB_L; l++)
        nrm[l] += fabs(x[(size_t)i * SB_L + l]);
    chol_solve_batch(A, c, b);
    for (int l = 0; l < nl; l++) {
      double e = nrm[l] <= est[l] ? est[l] : nrm[l];
      double rc = e > 0 && anorm[l] > 0 ? 1.0 / (anorm[l] * e) : 0.0;
      double *vl = v + (size_t)(l0 + l) * c;
      if (!fin[l]) {
        ok[l0 + l] = 0;
      } else if (zero[l]) {
        ok[l0 + l] = 1;
        for (int a = 0; a < c; a++)
          vl[a] = 0;
      } else if (bad[l] || !(rc >= tau)) {
        ok[l0 + l] = 0;
      } else {
        ok[l0 + l] = 1;
        for (int a = 0; a < c; a++)
          vl[a] = s[(size_t)a * SB_L + l] * b[(size_t)a * SB_L + l];
      }
    }
  }
}

static void unpack_f64(solve_ws_t *w, const double *gp, const double *rf)
{
  const int c = w->c;
  size_t k = 0;
  for (int a = 0; a < c; a++)
    for (int b = a; b < c; b++)
      w->A[b + (size_t)a * c] = gp[k++]; /* (row b >= col a): lower */
  for (int a = 0; a < c; a++)
    w->b[a] = rf[a];
}

/* float64 Gram of Z (K x c row-major) = Z^T Z into w->A (lower), rhs Z^T y. */
void btf_wlra__gram64(solve_ws_t *w, const double *Z, const double *y, int K)
{
  const int c = w->c;
  cblas_dsyrk(CblasColMajor, CblasLower, CblasNoTrans, c, K, 1.0, Z, c, 0.0, w->A, c);
  cblas_dgemv(CblasColMajor, CblasNoTrans, c, K, 1.0, Z, c, y, 1, 0.0, w->b, 1);
}

/* Khatri-Rao rows in float64 (for the rebuilds). */
static void build_kr64(const double *F, int nr, int c, double *kr)
{
  size_t p = btf_wlra__p(c);
  for (int r = 0; r < nr; r++) {
    const double *f = F + (size_t)r * c;
    double *o = kr + (size_t)r * p;
    for (int a = 0; a < c; a++) {
      double fa = f[a];
      for (int b = a; b < c; b++)
        *o++ = fa * f[b];
    }
  }
}

/* The float64 rebuild of the V-step's untrusted columns J[0..nj), batched:
 * G64 (k x p) = Q64^T KR64(U) and R64 (k x c) = (Q64 o D^)^T U, one DGEMM
 * pair per row block for up to kmax columns at once, instead of forming
 * diag(w_j) U and its dsyrk column by column (the same sums in float64;
 * measured in the header). Then each system is solved with the ridge. */
int btf_wlra__vstep_rebuild64(const btf_wlra__prob_t *P, int c, const double *U,
                           const int *J, int nj, double *V, solve_ws_t *sw,
                           btf_wlra__stats_t *st)
{
  const int m = P->m, n = P->n;
  const size_t p = btf_wlra__p(c);
  /* Blocks of at most 2^22 doubles (32 MB) each: 1024 rows x 256 columns
   * at c = 32, 127 x 127 at c = 256. */
  size_t lim = ((size_t)1 << 22) / p;
  int kmax = lim > 256 ? 256 : lim < 1 ? 1 : (int)lim;
  int rmax = lim > 1024 ? 1024 : lim < 16 ? 16 : (int)lim;
  if (kmax > nj) kmax = nj;
  if (rmax > m) rmax = m;
  double *G = btf_alloc(sizeof(double) * (size_t)kmax * p);
  double *R = btf_alloc(sizeof(double) * (size_t)kmax * c);
  double *KR = btf_alloc(sizeof(double) * (size_t)rmax * p);
  double *Q = btf_alloc(sizeof(double) * (size_t)rmax * kmax * 2);
  double *v = malloc(sizeof(double) * c);
  int rc = 0;
  if (!G || !R || !KR || !Q || !v) {
    rc = BTF_ENOMEM;
    goto out;
  }
  double *QD = Q + (size_t)rmax * kmax;
  for (int t0 = 0; t0 < nj; t0 += kmax) {
    const int k = nj - t0 < kmax ? nj - t0 : kmax;
    const int *Jt = J + t0;
    memset(G, 0, sizeof(double) * (size_t)k * p);
    memset(R, 0, sizeof(double) * (size_t)k * c);
    for (int ib = 0; ib < m; ib += rmax) {
      const int nr = m - ib < rmax ? m - ib : rmax;
      build_kr64(U + (size_t)ib * c, nr, c, KR);
      for (int r = 0; r < nr; r++) {
        double *q = Q + (size_t)r * k, *qd = QD + (size_t)r * k;
        for (int t = 0; t < k; t++) {
          double w, dh;
          entry_wd(P, (size_t)(ib + r), (size_t)Jt[t], &w, &dh);
          q[t] = w * w;
          qd[t] = w * w * dh;
        }
      }
      cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, k, (int)p, nr, 1.0, Q, k, KR,
                  (int)p, 1.0, G, (int)p);
      cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, k, c, nr, 1.0, QD, k,
                  U + (size_t)ib * c, c, 1.0, R, c);
    }
    for (int t = 0; t < k; t++) {
      unpack_f64(sw, G + (size_t)t * p, R + (size_t)t * c);
      st->n_refine64++;
      btf_wlra__spd_solve(sw, v, BTF_WLRA__TAU64, 1, st);
      for (int a = 0; a < c; a++)
        V[(size_t)a * n + Jt[t]] = v[a];
    }
  }
out:
  btf_free(G);
  btf_free(R);
  btf_free(KR);
  btf_free(Q);
  free(v);
  return rc;
}
