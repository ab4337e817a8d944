/* test-merge.c — btf_basis_merge: orthonormal output to 1e-6, the span of
 * a common subspace is kept, the per-material normalisation gives a dim
 * but distinct material the same vote as a bright one, and bad input is
 * refused. */
#include "check.h"
#include "solver/solver.h"
#include "wlra-data.h"

/* Random orthonormal basis (Gram-Schmidt, twice). */
static void rand_orth(float *U, int m, int c)
{
  double *A = malloc(sizeof(double) * m * c);
  for (int i = 0; i < m * c; i++) A[i] = td_normal();
  for (int pass = 0; pass < 2; pass++)
    for (int a = 0; a < c; a++) {
      for (int b = 0; b < a; b++) {
        double s = 0;
        for (int i = 0; i < m; i++) s += A[i * c + a] * A[i * c + b];
        for (int i = 0; i < m; i++) A[i * c + a] -= s * A[i * c + b];
      }
      double s = 0;
      for (int i = 0; i < m; i++) s += A[i * c + a] * A[i * c + a];
      for (int i = 0; i < m; i++) A[i * c + a] /= sqrt(s);
    }
  for (int i = 0; i < m * c; i++) U[i] = (float)A[i];
  free(A);
}

/* Fraction of u's norm inside span(Uo). */
static double in_span(const float *Uo, int m, int d, const float *u, int ldu)
{
  double tot = 0, nn = 0;
  for (int a = 0; a < d; a++) {
    double s = 0;
    for (int i = 0; i < m; i++) s += (double)Uo[i * d + a] * u[i * ldu];
    tot += s * s;
  }
  for (int i = 0; i < m; i++) nn += (double)u[i * ldu] * u[i * ldu];
  return tot / nn;
}

int main(void)
{
  btf_error_t err;
  int m = 120, nm = 3, c = 8, d = 12;
  float *U[3], *S[3];
  int cs[3] = {c, c, c};
  for (int k = 0; k < nm; k++) {
    U[k] = malloc(sizeof(float) * m * c);
    S[k] = malloc(sizeof(float) * c);
    rand_orth(U[k], m, c);
    /* material 0 is 1e6 times brighter than the others */
    for (int a = 0; a < c; a++) S[k][a] = (float)((k == 0 ? 1e6 : 1.0) * pow(0.5, a));
  }
  float *Uo = malloc(sizeof(float) * m * d), so[24];
  CHECK(btf_basis_merge(nm, (const float *const *)U, (const float *const *)S, cs, m, d,
                        Uo, so, &err) == 0);
  CHECK(td_orth_err(Uo, m, d) < 1e-6);
  for (int a = 1; a < d; a++) CHECK(so[a] <= so[a - 1]);
  /* Leading directions of every material survive despite the 1e6 brightness. */
  for (int k = 0; k < nm; k++)
    CHECK_MSG(in_span(Uo, m, d, U[k], c) > 0.95, "material %d first column in span: %g",
              k, in_span(Uo, m, d, U[k], c));
  /* Full merge keeps everything: d = sum c spans all inputs. */
  float *Uf = malloc(sizeof(float) * m * 24), sf[24];
  CHECK(btf_basis_merge(nm, (const float *const *)U, (const float *const *)S, cs, m, 24,
                        Uf, sf, &err) == 0);
  CHECK(td_orth_err(Uf, m, 24) < 1e-6);
  for (int k = 0; k < nm; k++)
    for (int a = 0; a < c; a++) CHECK(in_span(Uf, m, 24, U[k] + a, c) > 1 - 1e-5);
  /* pow 0: every column counts the same. */
  CHECK(btf_basis_merge_pow(nm, (const float *const *)U, (const float *const *)S, cs, m,
                            d, 0.0, Uo, so, &err) == 0);
  CHECK(td_orth_err(Uo, m, d) < 1e-6);
  /* Row-normalised merge: orthonormal, sigma descending, full d keeps all. */
  CHECK(btf_basis_merge_rows(nm, (const float *const *)U, (const float *const *)S, cs, m, d,
                             1.0, BTF_MERGE_ROWNORM, Uo, so, &err) == 0);
  CHECK(td_orth_err(Uo, m, d) < 1e-6);
  for (int a = 1; a < d; a++) CHECK(so[a] <= so[a - 1]);
  CHECK(btf_basis_merge_rows(nm, (const float *const *)U, (const float *const *)S, cs, m, 24,
                             1.0, BTF_MERGE_ROWNORM, Uf, sf, &err) == 0);
  for (int k = 0; k < nm; k++)
    for (int a = 0; a < c; a++) CHECK(in_span(Uf, m, 24, U[k] + a, c) > 1 - 1e-5);
  /* Bad input. */
  CHECK(btf_basis_merge(nm, (const float *const *)U, (const float *const *)S, cs, m, 25,
                        Uf, sf, &err) == BTF_ERANGE);
  S[1][2] = NAN;
  CHECK(btf_basis_merge(nm, (const float *const *)U, (const float *const *)S, cs, m, d,
                        Uo, so, &err) == BTF_ENUMERIC);
  for (int k = 0; k < nm; k++) {
    free(U[k]);
    free(S[k]);
  }
  free(Uo);
  free(Uf);
  return check_result("merge");
}
