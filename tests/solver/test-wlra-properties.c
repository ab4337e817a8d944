/* test-wlra-properties.c — properties of the WLRA and the weighted
 * projection, each against an independent computation:
 *   - the reference objective never increases, sweep to sweep (trace CSV);
 *   - the fast path ends within 1% of the reference objective or below;
 *   - the reported objective equals the mean relative error recomputed
 *     here from U, V and D;
 *   - exactly rank-c positive data is fitted to objective ~ 0 (both);
 *   - V rows are orthogonal with norms sigma;
 *   - projecting B = U C recovers C;
 *   - a weighted LS column equals a long-double normal-equation solve
 *     (Gaussian elimination with partial pivoting) on a tiny case;
 *   - the same on 37 columns (four full batches of 8 systems and a partial
 *     one) over a basis with a nearly collinear pair (Gram condition
 *     ~1e9): only the float64 rebuild can meet 1e-5 there (a float32 Gram
 *     is off by ~1e-7 x 1e9), so a wrong rebuild, a wrong trust decision
 *     or a lane mix-up in the batched solves fails it.
 */
#include "check.h"
#include "solver/solver.h"
#include "wlra-data.h"

#include <string.h>

/* min_v sum_i w_i^2 (U_i v - b_i)^2 with w = 1/max(b, eps), in long
 * double by normal equations and Gaussian elimination with partial
 * pivoting (d <= 8). */
static void ld_wls(const float *U, int m, int d, const float *B, int n, int j, double eps,
                   long double *x)
{
  long double A[8][9] = {{0}};
  for (int i = 0; i < m; i++) {
    long double b = B[i * n + j], w = 1.0L / (b > eps ? b : eps), q = w * w;
    for (int a = 0; a < d; a++) {
      for (int c2 = 0; c2 < d; c2++) A[a][c2] += q * U[i * d + a] * U[i * d + c2];
      A[a][d] += q * U[i * d + a] * b;
    }
  }
  for (int col = 0; col < d; col++) {
    int piv = col;
    for (int r = col + 1; r < d; r++)
      if (fabsl(A[r][col]) > fabsl(A[piv][col])) piv = r;
    for (int k = 0; k <= d; k++) {
      long double t = A[col][k]; A[col][k] = A[piv][k]; A[piv][k] = t;
    }
    for (int r = col + 1; r < d; r++) {
      long double f = A[r][col] / A[col][col];
      for (int k = col; k <= d; k++) A[r][k] -= f * A[col][k];
    }
  }
  for (int r = d - 1; r >= 0; r--) {
    long double s = A[r][d];
    for (int k = r + 1; k < d; k++) s -= A[r][k] * x[k];
    x[r] = s / A[r][r];
  }
}

/* Parses "iter,time_s,objective" rows; returns the count. */
static int read_trace(FILE *f, double *obj, int max)
{
  char line[256];
  int k = 0;
  rewind(f);
  if (!fgets(line, sizeof line, f) || strncmp(line, "iter,time_s,objective", 21))
    return -1;
  while (k < max && fgets(line, sizeof line, f)) {
    int it;
    double t, o;
    if (sscanf(line, "%d,%lf,%lf", &it, &t, &o) != 3 || it != k)
      return -1;
    obj[k++] = o;
  }
  return k;
}

static double median_of(const float *x, size_t n)
{
  float *a = malloc(n * sizeof *a);
  memcpy(a, x, n * sizeof *a);
  /* insertion-free: simple O(n^2) selection is fine for test sizes */
  for (size_t i = 0; i <= n / 2; i++)
    for (size_t j = i + 1; j < n; j++)
      if (a[j] < a[i]) { float t = a[i]; a[i] = a[j]; a[j] = t; }
  double med = n % 2 ? a[n / 2] : 0.5 * ((double)a[n / 2 - 1] + a[n / 2]);
  free(a);
  return med;
}

int main(void)
{
  btf_error_t err;
  /* Monotone reference, fast vs reference, objective recomputed. */
  {
    int m = 90, n = 70, c = 5;
    float *D = td_hdr(m, n, 10, 4.0, 0.02);
    double eps = 1e-3 * median_of(D, (size_t)m * n);
    btf_wlra_opts_t o;
    btf_wlra_opts_default(&o);
    o.rank = c;
    o.seed = 3;
    o.method = BTF_WLRA_REFERENCE;
    o.max_iter = 15;
    o.trace_csv = tmpfile();
    btf_wlra_result_t ref = {0}, fast = {0};
    CHECK(btf_wlra(D, m, n, &o, &ref, &err) == 0);
    double tr[64];
    int k = read_trace(o.trace_csv, tr, 64);
    CHECK(k == 16);
    for (int i = 1; i < k; i++)
      CHECK_MSG(tr[i] <= tr[i - 1] * (1 + 1e-9), "sweep %d: %.9g > %.9g", i, tr[i],
                tr[i - 1]);
    CHECK_NEAR(tr[k - 1], ref.objective, 1e-8); /* CSV has 9 digits */
    CHECK_NEAR(td_mean_rel(D, m, n, ref.U, ref.V, c, eps), ref.objective, 1e-4);
    CHECK(ref.iters == 15);
    fclose(o.trace_csv);

    o.method = BTF_WLRA_FAST;
    o.max_iter = 15;
    o.trace_csv = tmpfile();
    CHECK(btf_wlra(D, m, n, &o, &fast, &err) == 0);
    k = read_trace(o.trace_csv, tr, 64);
    CHECK(k >= 2 && k == fast.iters + 1);
    fclose(o.trace_csv);
    CHECK_MSG(fast.objective <= 1.01 * ref.objective, "fast %.6g vs reference %.6g",
              fast.objective, ref.objective);
    CHECK_NEAR(td_mean_rel(D, m, n, fast.U, fast.V, c, eps), fast.objective, 1e-4);
    /* V rows orthogonal, norms sigma. */
    for (int a = 0; a < c; a++)
      for (int b = 0; b <= a; b++) {
        double s = 0;
        for (int j = 0; j < n; j++) s += (double)fast.V[a * n + j] * fast.V[b * n + j];
        double want = a == b ? (double)fast.sigma[a] * fast.sigma[a] : 0.0;
        CHECK(fabs(s - want) <= 1e-5 * fast.sigma[0] * fast.sigma[0]);
      }
    fprintf(stderr, "reference R15 %.6g, fast %.6g after %d sweeps\n", ref.objective,
            fast.objective, fast.iters);
    btf_wlra_result_free(&ref);
    btf_wlra_result_free(&fast);
    free(D);
  }
  /* Exact recovery of exactly rank-c positive data. */
  {
    int m = 60, n = 50, c = 4;
    float *D = td_hdr(m, n, c, 3.0, 0.0);
    for (int meth = 0; meth < 2; meth++) {
      btf_wlra_opts_t o;
      btf_wlra_opts_default(&o);
      o.method = meth;
      o.rank = c;
      o.max_iter = meth ? 30 : 15;
      o.tol_rel = 1e-9;
      btf_wlra_result_t r = {0};
      CHECK(btf_wlra(D, m, n, &o, &r, &err) == 0);
      CHECK_MSG(r.objective < 1e-4, "method %d exact rank objective %g", meth,
                r.objective);
      CHECK(td_mean_rel(D, m, n, r.U, r.V, c, 1e-30) < 1e-4);
      btf_wlra_result_free(&r);
    }
    free(D);
  }
  /* Projection of B = U C recovers C. */
  {
    int m = 80, n = 30, d = 6;
    float *U = malloc(sizeof(float) * m * d), *C = malloc(sizeof(float) * d * n);
    float *B = malloc(sizeof(float) * m * n), *V = malloc(sizeof(float) * d * n);
    for (int i = 0; i < m * d; i++) U[i] = (float)td_u01();
    for (int i = 0; i < d * n; i++) C[i] = (float)(td_u01() * pow(10, 2 * td_u01()));
    for (int i = 0; i < m; i++)
      for (int j = 0; j < n; j++) {
        double s = 0;
        for (int a = 0; a < d; a++) s += (double)U[i * d + a] * C[a * n + j];
        B[i * n + j] = (float)s;
      }
    CHECK(btf_project_weighted(U, m, d, B, n, 0, V, &err) == 0);
    /* Per column: ||v - c|| / ||c|| (U is positive, so kappa(U) ~ 1e2 and
     * float32 Grams limit the coefficients, not the fit). */
    double e = 0;
    for (int j = 0; j < n; j++) {
      double num = 0, den = 0;
      for (int a = 0; a < d; a++) {
        double x = V[a * n + j] - C[a * n + j];
        num += x * x;
        den += (double)C[a * n + j] * C[a * n + j];
      }
      if (sqrt(num / den) > e) e = sqrt(num / den);
    }
    CHECK_MSG(e < 1e-3, "projection coefficient error %g", e);
    CHECK(td_mean_rel(B, m, n, U, V, d, 1e-30) < 1e-5);
    free(U);
    free(C);
    free(B);
    free(V);
  }
  /* Weighted LS against long-double normal equations on a tiny case. */
  {
    int m = 9, n = 3, d = 3;
    float U[27], B[27], V[9];
    for (int i = 0; i < m * d; i++) U[i] = (float)(td_u01() - 0.3);
    for (int i = 0; i < m * n; i++) B[i] = (float)pow(10, 3 * td_u01());
    B[4] = 0.f; /* below the floor: weight 1/eps */
    double eps = 0.5;
    CHECK(btf_project_weighted(U, m, d, B, n, eps, V, &err) == 0);
    for (int j = 0; j < n; j++) {
      long double A[3][4] = {{0}};
      for (int i = 0; i < m; i++) {
        long double b = B[i * n + j], w = 1.0L / (b > eps ? b : eps), q = w * w;
        for (int a = 0; a < d; a++) {
          for (int c2 = 0; c2 < d; c2++) A[a][c2] += q * U[i * d + a] * U[i * d + c2];
          A[a][3] += q * U[i * d + a] * b;
        }
      }
      for (int col = 0; col < d; col++) { /* elimination, partial pivoting */
        int piv = col;
        for (int r = col + 1; r < d; r++)
          if (fabsl(A[r][col]) > fabsl(A[piv][col])) piv = r;
        for (int k = 0; k < 4; k++) {
          long double t = A[col][k]; A[col][k] = A[piv][k]; A[piv][k] = t;
        }
        for (int r = col + 1; r < d; r++) {
          long double f = A[r][col] / A[col][col];
          for (int k = col; k < 4; k++) A[r][k] -= f * A[col][k];
        }
      }
      long double x[3];
      for (int r = d - 1; r >= 0; r--) {
        long double s = A[r][3];
        for (int k = r + 1; k < d; k++) s -= A[r][k] * x[k];
        x[r] = s / A[r][r];
      }
      for (int a = 0; a < d; a++)
        CHECK_NEAR(V[a * n + j], (double)x[a], 1e-4);
    }
  }
  /* Ill-conditioned weighted LS on 37 columns: the float64 rebuild. */
  {
    enum { M = 200, N = 37, Dd = 6 };
    float *U = malloc(sizeof(float) * M * Dd), *B = malloc(sizeof(float) * M * N);
    float *V = malloc(sizeof(float) * Dd * N);
    for (int i = 0; i < M; i++) {
      for (int a = 0; a < Dd - 1; a++) U[i * Dd + a] = (float)td_u01();
      /* column 5 = column 4 + 1e-4 noise: cond(U) ~ 1e4-1e5 */
      U[i * Dd + 5] = (float)(U[i * Dd + 4] + 1e-4 * (td_u01() - 0.5));
    }
    for (int i = 0; i < M; i++) {
      double row = pow(10, 2 * (td_u01() - 0.5));
      for (int j = 0; j < N; j++) {
        double s = 0;
        for (int a = 0; a < Dd; a++) s += U[i * Dd + a] * (0.5 + td_u01());
        B[i * N + j] = (float)(row * s * (1 + 0.05 * td_normal()));
      }
    }
    double eps = 1e-2;
    CHECK(btf_project_weighted(U, M, Dd, B, N, eps, V, &err) == 0);
    double emax = 0;
    for (int j = 0; j < N; j++) {
      long double x[8];
      ld_wls(U, M, Dd, B, N, j, eps, x);
      double num = 0, den = 0;
      for (int a = 0; a < Dd; a++) {
        double e = V[a * N + j] - (double)x[a];
        num += e * e;
        den += (double)(x[a] * x[a]);
      }
      if (sqrt(num / den) > emax) emax = sqrt(num / den);
    }
    CHECK_MSG(emax < 1e-5, "ill-conditioned projection: coefficient error %g", emax);
    fprintf(stderr, "ill-conditioned projection: max coefficient error %.3g\n", emax);
    free(U);
    free(B);
    free(V);
  }
  return check_result("wlra-properties");
}
