/* test-select-properties.c — selection properties on rig `tiny` (24 LEDs
 * x 3 cams x 4 rots, QR-31 code with 7 columns dropped, 124 candidates),
 * d = 32, a random orthonormal basis:
 *  - FAST reaches κ <= 1.25 x the paper's exchange given the same wall time
 *    (median over seeds, at n_s*n_cam/d ≈ 1.07, 2.15, 4.3; the factor is
 *    the documented tolerance, bench-select has the `small` figures);
 *  - both beat the median random selection;
 *  - duplicated candidates (code [I; I]) are never both taken by FAST
 *    while m < d (they would make AAᵀ singular); κ stays finite;
 *  - a rank-deficient basis gives plain κ = Inf and a finite κ_λ equal to
 *    dgesvd of [A; λI];
 *  - n_s*n_cam < d: finite κ_λ equal to dgesvd of [Aᵀ; λI];
 *  - the time limit holds (loosely); same seed and trial cap, same result. */
#include "check.h"
#include "sel-util.h"

static btf_rig_t rig;
static int d = 32;

static double run(const float *U, const float *sg, const btf_code_t *c, int ns, int meth,
                  double t, uint64_t seed, btf_sample_t *out, btf_select_stats_t *st)
{
  btf_select_opts_t o;
  btf_error_t e;
  btf_select_opts_default(&o);
  o.method = meth;
  o.time_limit_s = t;
  o.seed = seed;
  o.stats = st;
  double k = NAN;
  int rc = btf_select(&rig, U, sg, d, c, ns, &o, out, &k, &e);
  CHECK_MSG(rc == 0, "%s", e.msg);
  return k;
}

static int cmpd(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

int main(void)
{
  btf_error_t e;
  CHECK(btf_rig_preset(&rig, "tiny", &e) == 0);
  int n_lv = btf_rig_n_lv(&rig), nc = rig.n_cam;
  float *U = malloc(sizeof(float) * n_lv * d), sigma[32];
  su_basis(n_lv, d, U, sigma);
  btf_code_t code;
  CHECK(btf_code_smatrix(rig.n_led, &code, &e) == 0);
  btf_sample_t out[124], out2[124];
  btf_select_stats_t st;

  /* fast vs exchange, same time, with and without sigma */
  int ratios_ns[] = {11, 23, 46};
  for (int sg = 0; sg < 2; sg++)
    for (int r = 0; r < 3; r++) {
      int ns = ratios_ns[r];
      double rat[3];
      for (int s = 0; s < 3; s++) {
        double ke = run(U, sg ? sigma : NULL, &code, ns, BTF_SELECT_EXCHANGE, 0.4, 10 + s, out, &st);
        double kf = run(U, sg ? sigma : NULL, &code, ns, BTF_SELECT_FAST, 0.4, 10 + s, out, &st);
        CHECK(isfinite(ke) && isfinite(kf));
        rat[s] = kf / ke;
      }
      qsort(rat, 3, sizeof(double), cmpd);
      fprintf(stderr, "n_s %d sigma %d: median κ_fast/κ_exchange %.3f\n", ns, sg, rat[1]);
      CHECK_MSG(rat[1] <= 1.25, "n_s %d: fast/exchange %.3f", ns, rat[1]);
    }

  /* both beat the median of random selections (n_s 23) */
  {
    int ns = 23;
    double kr[21];
    for (int t = 0; t < 21; t++) {
      /* a random selection is the exchange's start: max_trials 1 is
       * not a pure start, so draw one here */
      char used[124] = {0};
      btf_sample_t s[23];
      for (int i = 0; i < ns; i++) {
        int c;
        do
          c = (int)(su_u01() * 124);
        while (used[c]);
        used[c] = 1;
        s[i].rot = c / code.n_pat;
        s[i].pat = c % code.n_pat;
      }
      CHECK(btf_select_kappa(&rig, U, sigma, d, &code, s, ns, -1, &kr[t], NULL, &e) == 0);
    }
    qsort(kr, 21, sizeof(double), cmpd);
    double ke = run(U, sigma, &code, ns, BTF_SELECT_EXCHANGE, 0.4, 3, out, &st);
    CHECK(ke <= st.kappa_greedy); /* exchange never worsens its start */
    double kf = run(U, sigma, &code, ns, BTF_SELECT_FAST, 0.4, 3, out, &st);
    fprintf(stderr, "random median κ %.4g, exchange %.4g, fast %.4g (greedy %.4g)\n", kr[10], ke,
            kf, st.kappa_greedy);
    CHECK(ke < kr[10] && kf < kr[10]);
  }

  /* duplicated candidates: code [I; I] */
  {
    btf_code_t dup = {0};
    dup.kind = BTF_CODE_IDENTITY;
    dup.n_pat = 48;
    dup.n_led = 24;
    dup.order = 24;
    dup.k_max = 1;
    dup.P = btf_calloc(48 * 24, sizeof(float));
    for (int i = 0; i < 48; i++)
      dup.P[i * 24 + i % 24] = 1;
    int nss[] = {8, 30};
    for (int t = 0; t < 2; t++) {
      int ns = nss[t];
      double kf = run(U, sigma, &dup, ns, BTF_SELECT_FAST, 0.3, 1, out, &st);
      int twins = 0;
      for (int i = 0; i < ns; i++)
        for (int j = i + 1; j < ns; j++)
          twins += out[i].rot == out[j].rot && out[i].pat % 24 == out[j].pat % 24;
      /* m < d: a twin makes AAᵀ singular, never taken. m >= d: a repeated
       * measurement can lower κ_λ legitimately; only finiteness is owed. */
      if (ns * nc < d)
        CHECK_MSG(twins == 0, "n_s %d: %d duplicated samples taken", ns, twins);
      CHECK(isfinite(kf) && isfinite(st.kappa_plain));
      double ke = run(U, sigma, &dup, ns, BTF_SELECT_EXCHANGE, 0.3, 1, out, &st);
      CHECK(isfinite(ke));
    }
    btf_code_free(&dup);
  }

  /* rank-deficient basis: last column = first */
  {
    float *Ur = malloc(sizeof(float) * n_lv * d);
    memcpy(Ur, U, sizeof(float) * n_lv * d);
    for (int i = 0; i < n_lv; i++)
      Ur[i * d + d - 1] = Ur[i * d];
    for (int meth = 0; meth < 2; meth++) {
      double k = run(Ur, NULL, &code, 23, meth, 0.2, 2, out, &st);
      CHECK(isfinite(k) && k > 1e2);
      CHECK_MSG(!isfinite(st.kappa_plain) || st.kappa_plain > 1e7, "plain κ %g", st.kappa_plain);
      double *A = malloc(sizeof(double) * 23 * nc * d);
      CHECK(btf_select_rows(&rig, Ur, NULL, d, &code, out, 23, A, &e) == 0);
      double ref = su_kappa_svd(A, 23 * nc, d, st.lambda);
      CHECK_MSG(fabs(k - ref) <= 1e-6 * ref, "rank-deficient κ %.10g vs %.10g", k, ref);
      free(A);
    }
    free(Ur);
  }

  /* fewer rows than columns: n_s 5 -> 15 rows < 32 */
  for (int meth = 0; meth < 2; meth++) {
    double k = run(U, sigma, &code, 5, meth, 0.2, 4, out, &st);
    CHECK(isfinite(k) && isfinite(st.kappa_plain));
    double A[15 * 32];
    CHECK(btf_select_rows(&rig, U, sigma, d, &code, out, 5, A, &e) == 0);
    double ref = su_kappa_svd(A, 15, d, st.lambda);
    CHECK_MSG(fabs(k - ref) <= 1e-7 * ref, "n_s*n_cam < d: κ %.10g vs %.10g", k, ref);
  }

  /* time limit, loosely: an exchange that would not converge stops near it */
  for (int meth = 0; meth < 2; meth++) {
    btf_select_opts_t o;
    btf_select_opts_default(&o);
    o.method = meth;
    o.time_limit_s = 0.3;
    o.max_stall = 1L << 40;
    o.stats = &st;
    double k;
    double t0 = btf_now_s();
    CHECK(btf_select(&rig, U, sigma, d, &code, 23, &o, out, &k, &e) == 0);
    double t = btf_now_s() - t0;
    CHECK_MSG(t >= 0.29 && t < 1.3, "method %d: %.3f s for a 0.3 s limit", meth, t);
    CHECK(!st.converged && st.trials > 0);
    CHECK(st.timed_out);
  }

  /* determinism: trial cap, no time limit */
  for (int meth = 0; meth < 2; meth++) {
    btf_select_opts_t o;
    btf_select_opts_default(&o);
    o.method = meth;
    o.max_trials = 200;
    o.seed = 77;
    o.stats = &st;
    double k1, k2;
    CHECK(btf_select(&rig, U, sigma, d, &code, 23, &o, out, &k1, &e) == 0);
    CHECK(!st.timed_out); /* the trial cap ended it */
    CHECK(btf_select(&rig, U, sigma, d, &code, 23, &o, out2, &k2, &e) == 0);
    CHECK(k1 == k2 && memcmp(out, out2, sizeof(btf_sample_t) * 23) == 0);
  }

  btf_code_free(&code);
  free(U);
  btf_rig_free(&rig);
  return check_result("select-properties");
}
