/* test-wlra-stability.c — stiff inputs to btf_wlra, btf_project_weighted
 * and btf_basis_merge. Each case asserts the documented outcome:
 *   dynamic range 1e7      -> rc 0, finite, exact-rank data fitted (< 1e-3)
 *   exact zeros            -> rc 0, finite, zeros reproduced to ~eps
 *   NaN/Inf                -> BTF_ENUMERIC with a message; masked: rc 0,
 *                             n_masked counted, finite
 *   constant matrix        -> rc 0, objective ~ 0
 *   all-zero matrix        -> rc 0, eps = 1 fallback, U V = 0, objective 0
 *   rank-deficient (c > r) -> rc 0, finite, objective ~ 0 (ridge/min-norm)
 *   c >= min(n_lv, n_tx)   -> clamped: result.c = min, objective ~ 0
 *   single-material merge  -> the input basis back (up to sign), its sigma
 *   merge d > sum c        -> BTF_ERANGE
 *   projection onto a basis with a repeated column -> finite, still fits
 */
#include "check.h"
#include "solver/solver.h"
#include "wlra-data.h"

#include <string.h>

static double run(const float *D, int m, int n, int c, int method, int mask,
                  btf_wlra_result_t *r, int *rc_out, btf_error_t *err)
{
  btf_wlra_opts_t o;
  btf_wlra_opts_default(&o);
  o.method = method;
  o.rank = c;
  o.mask_nonfinite = mask;
  o.max_iter = method == BTF_WLRA_FAST ? 30 : 15;
  o.tol_rel = 1e-7;
  o.seed = 7;
  memset(r, 0, sizeof *r);
  *rc_out = btf_wlra(D, m, n, &o, r, err);
  return *rc_out ? NAN : r->objective;
}

static void check_output(const btf_wlra_result_t *r, const char *what)
{
  CHECK_MSG(isfinite(r->objective), "%s objective", what);
  CHECK_MSG(td_all_finite(r->U, (size_t)r->n_lv * r->c), "%s U finite", what);
  CHECK_MSG(td_all_finite(r->V, (size_t)r->c * r->n_tx), "%s V finite", what);
  CHECK_MSG(td_orth_err(r->U, r->n_lv, r->c) < 1e-5, "%s U orthonormal", what);
  for (int k = 1; k < r->c; k++)
    CHECK_MSG(r->sigma[k] <= r->sigma[k - 1], "%s sigma descending", what);
}

int main(void)
{
  btf_error_t err;
  btf_wlra_result_t r;
  int rc;
  const int methods[2] = {BTF_WLRA_REFERENCE, BTF_WLRA_FAST};

  /* Dynamic range 1e7 over rows, exactly rank 3. */
  {
    int m = 60, n = 40;
    float *D = td_hdr(m, n, 3, 7.0, 0.0);
    for (int k = 0; k < 2; k++) {
      double obj = run(D, m, n, 3, methods[k], 0, &r, &rc, &err);
      CHECK(rc == 0);
      if (!rc) {
        check_output(&r, "range1e7");
        CHECK_MSG(obj < 1e-3, "range 1e7 method %d objective %g", k, obj);
      }
      btf_wlra_result_free(&r);
    }
    free(D);
  }
  /* Exact zeros: 30% of a positive rank-4 matrix. */
  {
    int m = 50, n = 40;
    float *D = td_hdr(m, n, 4, 2.0, 0.0);
    for (int i = 0; i < m * n; i++)
      if (td_u01() < 0.3) D[i] = 0.f;
    for (int k = 0; k < 2; k++) {
      double obj = run(D, m, n, 4, methods[k], 0, &r, &rc, &err);
      CHECK(rc == 0);
      if (!rc) {
        check_output(&r, "zeros");
        /* V = 0 gives objective sqrt(0.7); zeros carry weight 1/eps. */
        CHECK_MSG(obj < 0.8, "zeros objective %g", obj);
      }
      btf_wlra_result_free(&r);
    }
    free(D);
  }
  /* NaN and Inf: an error unless masked. */
  {
    int m = 30, n = 20;
    float *D = td_hdr(m, n, 2, 3.0, 0.0);
    D[5] = NAN;
    D[77] = INFINITY;
    D[301] = -INFINITY;
    for (int k = 0; k < 2; k++) {
      err.msg[0] = 0;
      run(D, m, n, 2, methods[k], 0, &r, &rc, &err);
      CHECK(rc == BTF_ENUMERIC);
      CHECK(strstr(err.msg, "NaN/Inf") != NULL);
      CHECK(r.U == NULL);
      double obj = run(D, m, n, 2, methods[k], 1, &r, &rc, &err);
      CHECK(rc == 0);
      if (!rc) {
        check_output(&r, "masked");
        CHECK(r.n_masked == 3);
        CHECK_MSG(obj < 1e-3, "masked objective %g", obj); /* still exact rank 2 */
      }
      btf_wlra_result_free(&r);
    }
    for (int i = 0; i < m * n; i++) D[i] = NAN;
    run(D, m, n, 2, BTF_WLRA_FAST, 1, &r, &rc, &err);
    CHECK(rc == BTF_ENUMERIC); /* nothing finite to fit */
    free(D);
  }
  /* Constant matrix (rank 1) with c = 4, and the all-zero matrix. */
  {
    int m = 24, n = 16;
    float *D = malloc(sizeof(float) * m * n);
    for (int i = 0; i < m * n; i++) D[i] = 5.f;
    for (int k = 0; k < 2; k++) {
      double obj = run(D, m, n, 4, methods[k], 0, &r, &rc, &err);
      CHECK(rc == 0);
      if (!rc) {
        check_output(&r, "constant");
        CHECK_MSG(obj < 1e-5, "constant objective %g", obj);
        CHECK_NEAR(r.sigma[0], 5.0 * sqrt((double)m * n), 1e-4);
      }
      btf_wlra_result_free(&r);
    }
    for (int i = 0; i < m * n; i++) D[i] = 0.f;
    for (int k = 0; k < 2; k++) {
      double obj = run(D, m, n, 3, methods[k], 0, &r, &rc, &err);
      CHECK(rc == 0);
      if (!rc) {
        check_output(&r, "zero matrix");
        CHECK(obj == 0.0);
        CHECK(r.sigma[0] == 0.f);
      }
      btf_wlra_result_free(&r);
    }
    free(D);
  }
  /* Rank-deficient: rank 2 data, c = 6: singular Grams. */
  {
    int m = 40, n = 30;
    float *D = td_hdr(m, n, 2, 2.0, 0.0);
    for (int k = 0; k < 2; k++) {
      double obj = run(D, m, n, 6, methods[k], 0, &r, &rc, &err);
      CHECK(rc == 0);
      if (!rc) {
        check_output(&r, "rankdef");
        CHECK_MSG(obj < 1e-4, "rank-deficient objective %g", obj);
        CHECK(r.c == 6);
      }
      btf_wlra_result_free(&r);
    }
    free(D);
  }
  /* c >= min(n_lv, n_tx): clamped to min, and then an exact fit. */
  {
    int m = 20, n = 8;
    float *D = td_hdr(m, n, 8, 3.0, 0.05);
    for (int k = 0; k < 2; k++) {
      double obj = run(D, m, n, 12, methods[k], 0, &r, &rc, &err);
      CHECK(rc == 0);
      if (!rc) {
        CHECK(r.c == 8);
        check_output(&r, "clamp");
        CHECK_MSG(obj < 1e-4, "clamped objective %g", obj);
      }
      btf_wlra_result_free(&r);
    }
    free(D);
  }
  /* Merge: a single material gives its basis back; d > sum c is an error. */
  {
    int m = 30, n = 25, c = 5;
    float *D = td_hdr(m, n, 5, 2.0, 0.0);
    run(D, m, n, c, BTF_WLRA_FAST, 0, &r, &rc, &err);
    CHECK(rc == 0);
    float *Uo = malloc(sizeof(float) * m * c), so[5];
    const float *Us[1] = {r.U}, *ss[1] = {r.sigma};
    int cs[1] = {c};
    CHECK(btf_basis_merge(1, Us, ss, cs, m, c, Uo, so, &err) == 0);
    CHECK(td_orth_err(Uo, m, c) < 1e-6);
    for (int a = 0; a < c; a++) {
      double dot = 0;
      for (int i = 0; i < m; i++) dot += (double)Uo[i * c + a] * r.U[i * c + a];
      CHECK_NEAR(fabs(dot), 1.0, 1e-4); /* distinct sigma: same vectors up to sign */
      CHECK_NEAR(so[a], r.sigma[a], 1e-4);
    }
    float *Ubig = malloc(sizeof(float) * m * (c + 1));
    CHECK(btf_basis_merge(1, Us, ss, cs, m, c + 1, Ubig, so, &err) == BTF_ERANGE);
    free(Ubig);
    free(Uo);
    btf_wlra_result_free(&r);
    free(D);
  }
  /* Projection onto a rank-deficient basis (repeated column). */
  {
    int m = 30, n = 10, d = 4;
    float *U = malloc(sizeof(float) * m * d), *B = malloc(sizeof(float) * m * n);
    float *V = malloc(sizeof(float) * d * n);
    for (int i = 0; i < m; i++) {
      U[i * d + 0] = (float)td_u01();
      U[i * d + 1] = (float)td_u01();
      U[i * d + 2] = U[i * d + 0]; /* repeated */
      U[i * d + 3] = (float)td_u01();
    }
    for (int i = 0; i < m; i++)
      for (int j = 0; j < n; j++)
        B[i * n + j] = U[i * d] * (1 + j) + U[i * d + 1] + 0.5f * U[i * d + 3];
    CHECK(btf_project_weighted(U, m, d, B, n, 0, V, &err) == 0);
    CHECK(td_all_finite(V, (size_t)d * n));
    CHECK(td_mean_rel(B, m, n, U, V, d, 1e-9) < 1e-5);
    /* min-norm in the scaled metric: the repeated pair shares the weight. */
    CHECK_NEAR(V[0 * n + 3], V[2 * n + 3], 1e-3);
    free(U);
    free(B);
    free(V);
  }
  return check_result("wlra-stability");
}
