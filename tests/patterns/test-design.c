/* test-design.c — the expected error (patterns.h btf_expected_error) and
 * the Bayesian design (BTF_GREEDY_BAYES) on rig `tiny` (24 LEDs x 3 cams x
 * 4 rots), a random orthonormal basis with decaying sigma.
 *  - The figure against a Monte Carlo of the same linear-Gaussian model,
 *    its rows built here by hand and each draw solved by LAPACK (dposv):
 *    the noise and prior terms apart, matched and mismatched λ, fewer rows
 *    than columns, λ = 0 with spanning rows; λ = 0 without: +Inf.
 *  - The camera's row noise against the hand formula: one exposure, two
 *    (inverse variance), one saturated and left out, all saturated.
 *  - The design: the Bayesian greedy's expected error below that of every
 *    one of 40 random selections of the same size, and at or below the κ
 *    design's (FAST), on the figure it optimises.
 *  - Refusals: a sigma of 0, a negative or NaN noise, a sample outside,
 *    λ < 0; the Bayesian greedy without λ. */
#include "check.h"
#include "sel-util.h"
#include "model/model.h"
#include "solver/solver.h"

enum { D = 12, NS = 3 };

/* the log-model row of (rot, pat, cam), written out again */
static void hand_row(const btf_rig_t *rig, const float *U, int d, const float *g,
                     const btf_code_t *code, btf_sample_t s, int cam, double *row)
{
  double y0 = 0;
  for (int k = 0; k < d; k++) row[k] = 0;
  for (int l = 0; l < rig->n_led; l++) {
    double p = code->P[(size_t)s.pat * rig->n_led + l];
    if (p == 0) continue;
    int lv = btf_rig_lv(rig, s.rot, cam, l);
    for (int k = 0; k < d; k++) row[k] += p * g[lv] * U[(size_t)lv * d + k];
    y0 += p * g[lv];
  }
  for (int k = 0; k < d; k++) row[k] /= y0;
}

/* Monte Carlo of the MAP fit's squared error per entry: z ~ N(0, S²) (or 0
 * without prior), noise ~ N(0, nu²) (or none), z^ by dposv. Returns the
 * mean, *se its standard error. */
static double monte_carlo(const btf_rig_t *rig, const float *U, const float *sigma,
                          double prior_n, const float *g, const btf_code_t *code,
                          const btf_sample_t *s, int n_s, const double *nu, double lam,
                          double gamma, int with_prior, int with_noise, int draws, double *se)
{
  const int nc = rig->n_cam, m = n_s * nc, n_lv = btf_rig_n_lv(rig);
  double *J = malloc(sizeof(double) * m * D), M[D * D], b[D], z[D], y[64];
  for (int i = 0; i < n_s; i++)
    for (int c = 0; c < nc; c++) hand_row(rig, U, D, g, code, s[i], c, J + (i * nc + c) * D);
  double sk[D];
  for (int k = 0; k < D; k++) sk[k] = sigma[k] / sqrt(prior_n);
  /* the shrink's offset of each entry, gamma lam² u M⁻¹ uᵀ, M⁻¹ column by
   * column (dposv against the identity) */
  double *off = calloc(n_lv, sizeof(double)), Mi[D * D];
  if (gamma > 0) {
    for (int a = 0; a < D; a++)
      for (int c = 0; c < D; c++) {
        double v = 0;
        for (int r = 0; r < m; r++) v += J[r * D + a] * J[r * D + c];
        M[a * D + c] = v + (a == c ? lam * lam / (sk[a] * sk[a]) : 0);
        Mi[a * D + c] = a == c;
      }
    if (LAPACKE_dposv(LAPACK_ROW_MAJOR, 'U', D, D, M, D, Mi, D)) {
      free(J), free(off);
      return NAN;
    }
    for (int l = 0; l < n_lv; l++) {
      double v = 0;
      for (int a = 0; a < D; a++)
        for (int c = 0; c < D; c++)
          v += (double)U[(size_t)l * D + a] * Mi[a * D + c] * U[(size_t)l * D + c];
      off[l] = gamma * lam * lam * v;
    }
  }
  double sum = 0, sum2 = 0;
  for (int t = 0; t < draws; t++) {
    for (int k = 0; k < D; k++) z[k] = with_prior ? sk[k] * su_gauss() : 0;
    for (int r = 0; r < m; r++) {
      double v = 0;
      for (int k = 0; k < D; k++) v += J[r * D + k] * z[k];
      y[r] = v + (with_noise ? nu[r] * su_gauss() : 0);
    }
    for (int a = 0; a < D; a++) {
      b[a] = 0;
      for (int r = 0; r < m; r++) b[a] += J[r * D + a] * y[r];
      for (int c = 0; c < D; c++) {
        double v = 0;
        for (int r = 0; r < m; r++) v += J[r * D + a] * J[r * D + c];
        M[a * D + c] = v + (a == c ? lam * lam / (sk[a] * sk[a]) : 0);
      }
    }
    if (LAPACKE_dposv(LAPACK_ROW_MAJOR, 'U', D, 1, M, D, b, 1)) {
      free(J), free(off);
      return NAN;
    }
    double ms = 0;
    for (int l = 0; l < n_lv; l++) {
      double e = 0;
      for (int k = 0; k < D; k++) e += U[(size_t)l * D + k] * (b[k] - z[k]);
      e -= off[l];
      ms += e * e;
    }
    ms /= n_lv;
    sum += ms, sum2 += ms * ms;
  }
  free(J), free(off);
  double mean = sum / draws;
  *se = sqrt(fmax(sum2 / draws - mean * mean, 0) / draws);
  return mean;
}

static void check_mc(const char *what, double fig, double mc, double se)
{
  CHECK_MSG(isfinite(mc) && fabs(fig - mc) <= 4 * se + 1e-12 * fig && fabs(fig / mc - 1) < 0.06,
            "%s: expected %.6g, Monte Carlo %.6g +- %.2g", what, fig, mc, se);
  printf("%s: expected %.5g, Monte Carlo %.5g +- %.2g\n", what, fig, mc, se);
}

int main(void)
{
  btf_error_t e;
  btf_rig_t rig = {0};
  CHECK(btf_rig_preset(&rig, "tiny", &e) == 0);
  const int n_lv = btf_rig_n_lv(&rig), nc = rig.n_cam;
  float *U = malloc(sizeof(float) * n_lv * D), sigma[D];
  su_basis(n_lv, D, U, sigma);
  for (int k = 0; k < D; k++) sigma[k] *= 40; /* spreads 40 .. 0.1 over prior_n 100: 4 .. 0.01 */
  float *g = malloc(sizeof(float) * n_lv);
  for (int l = 0; l < n_lv; l++) g[l] = (float)exp(3 * (su_u01() - 0.5)); /* 0.22 .. 4.5 */
  btf_code_t code;
  CHECK(btf_code_arc(&rig, 3, &code, &e) == 0);
  const double pn = 100;
  btf_sample_t s[NS] = {{0, 1}, {1, 7}, {3, 15}};
  double nu[NS * 3];
  for (int r = 0; r < NS * nc; r++) nu[r] = 0.02 + 0.03 * su_u01();

  /* ---- the figure against Monte Carlo ---- */
  btf_expected_t ex;
  double se = 0, mc;
  const double lam[] = {0.03, 0.15};
  for (int i = 0; i < 2; i++) {
    CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s, NS, nu, 0, lam[i], 0, &ex, &e) == 0);
    CHECK(ex.ms == ex.ms_noise + ex.ms_prior && ex.ms_noise > 0 && ex.ms_prior > 0);
    char what[64];
    snprintf(what, sizeof what, "noise term, m %d < d %d, lambda %.2f", NS * nc, D, lam[i]);
    mc = monte_carlo(&rig, U, sigma, pn, g, &code, s, NS, nu, lam[i], 0, 0, 1, 40000, &se);
    check_mc(what, ex.ms_noise, mc, se);
    snprintf(what, sizeof what, "prior term, lambda %.2f", lam[i]);
    mc = monte_carlo(&rig, U, sigma, pn, g, &code, s, NS, nu, lam[i], 0, 1, 0, 40000, &se);
    check_mc(what, ex.ms_prior, mc, se);
    snprintf(what, sizeof what, "both, lambda %.2f", lam[i]);
    mc = monte_carlo(&rig, U, sigma, pn, g, &code, s, NS, nu, lam[i], 0, 1, 1, 40000, &se);
    check_mc(what, ex.ms, mc, se);
  }
  /* the shrink: γ 3 on top of noise and prior */
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s, NS, nu, 0, 0.15, 3, &ex, &e) == 0);
  CHECK(ex.ms_shrink > 0 && fabs(ex.ms - (ex.ms_noise + ex.ms_prior + ex.ms_shrink)) <= 1e-15);
  mc = monte_carlo(&rig, U, sigma, pn, g, &code, s, NS, nu, 0.15, 3, 1, 1, 40000, &se);
  check_mc("with the shrink, gamma 3, lambda 0.15", ex.ms, mc, se);
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s, NS, nu, 0, 0.15, -1, &ex, &e) ==
        BTF_EINVAL);
  /* one noise for every row (row_sd NULL) equals the array of that value */
  double nu1[NS * 3];
  for (int r = 0; r < NS * nc; r++) nu1[r] = 0.04;
  btf_expected_t ea, eb;
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s, NS, nu1, 0, 0.04, 0, &ea, &e) == 0);
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s, NS, NULL, 0.04, 0.04, 0, &eb, &e) == 0);
  CHECK_NEAR(ea.ms, eb.ms, 1e-12);
  /* λ = 0: with rows spanning z, the noise alone (more rows than
   * columns: 6 samples, 18 rows); without, +Inf */
  btf_sample_t s6[6] = {{0, 1}, {0, 9}, {1, 7}, {2, 3}, {3, 15}, {3, 20}};
  double nu6[18];
  for (int r = 0; r < 18; r++) nu6[r] = 0.03;
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s6, 6, nu6, 0, 0, 0, &ex, &e) == 0);
  CHECK(ex.ms_prior == 0 && isfinite(ex.ms));
  mc = monte_carlo(&rig, U, sigma, pn, g, &code, s6, 6, nu6, 0, 0, 1, 1, 40000, &se);
  check_mc("lambda 0, 18 rows >= d 12", ex.ms, mc, se);
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s, NS, nu, 0, 0, 0, &ex, &e) == 0);
  CHECK_MSG(isinf(ex.ms) && ex.ms > 0, "lambda 0 and 9 rows < d 12: %g, not +Inf", ex.ms);

  /* ---- the camera's row noise by hand ---- */
  btf_cam_model_t cam = btf_cam_model_default();
  btf_code_t id;
  CHECK(btf_code_identity(rig.n_led, &id, &e) == 0);
  btf_schedule_t sch = {0};
  btf_sample_t one = {1, 4};
  btf_sched_opts_t so;
  btf_sched_opts_default(&so);
  CHECK(btf_sched_build(&rig, &id, &one, 1, 0, 1, 0, &so, &sch, &e) == 0);
  float *rad = malloc(sizeof(float) * n_lv);
  for (int l = 0; l < n_lv; l++) rad[l] = 0.01f;
  const int lv0 = btf_rig_lv(&rig, 1, 0, 4);
  rad[lv0] = 0.05f; /* camera 0's reading */
  double rs[3];
  const double L5 = 0.05f, L1 = 0.01f; /* the radiances as the float table holds them */
  /* by hand: var_dn = ((scale L + dark) t + read²) / gain² + 1/12, DN per
   * radiance scale t / gain */
#define HAND_VAR(L, t)                                                                      \
  ((((15000.0 * (L) + 10.0) * (t) + 49.0) / 25.0 + 1.0 / 12) / pow(15000.0 * (t) / 5.0, 2))
  sch.steps[0].n_exp = 1, sch.steps[0].exposures_s[0] = 0.01;
  CHECK(btf_expected_row_sd(&cam, &rig, &sch, 1, rad, rs, &e) == 0);
  CHECK_NEAR(rs[0], sqrt(HAND_VAR(L5, 0.01)) / L5, 1e-12);
  CHECK_NEAR(rs[1], sqrt(HAND_VAR(L1, 0.01)) / L1, 1e-12);
  sch.steps[0].n_exp = 2, sch.steps[0].exposures_s[1] = 0.02;
  CHECK(btf_expected_row_sd(&cam, &rig, &sch, 1, rad, rs, &e) == 0);
  CHECK_NEAR(rs[0], sqrt(1 / (1 / HAND_VAR(L5, 0.01) + 1 / HAND_VAR(L5, 0.02))) / L5, 1e-12);
  /* 0.05 x 15000 x 30 s = 22,500 e- > 19,000 linear: 30 s is left out */
  sch.steps[0].exposures_s[1] = 30;
  CHECK(btf_expected_row_sd(&cam, &rig, &sch, 1, rad, rs, &e) == 0);
  CHECK_NEAR(rs[0], sqrt(HAND_VAR(L5, 0.01)) / L5, 1e-12);
  CHECK_NEAR(rs[1], sqrt(1 / (1 / HAND_VAR(L1, 0.01) + 1 / HAND_VAR(L1, 30))) / L1, 1e-12);
  sch.steps[0].n_exp = 1, sch.steps[0].exposures_s[0] = 30; /* all saturated: that one */
  CHECK(btf_expected_row_sd(&cam, &rig, &sch, 1, rad, rs, &e) == 0);
  CHECK_NEAR(rs[0], sqrt(HAND_VAR(L5, 30)) / L5, 1e-12);
  /* over the sample: one point is the median texel, i.e. btf_expected_error
   * at ref + eps with the camera's row noise there; more points are
   * deterministic for a seed and differ from the median's */
  {
    btf_logbasis_t lb = {n_lv, D, U, sigma, malloc(sizeof(float) * n_lv), 1e-3, pn, 50, 0, 0};
    float *gx = malloc(sizeof(float) * n_lv);
    for (int l = 0; l < n_lv; l++) lb.ref[l] = 0.02f * (1 + (l % 7)), gx[l] = lb.ref[l] + 1e-3f;
    btf_schedule_t s2 = {0};
    btf_sched_opts_default(&so);
    CHECK(btf_sched_build(&rig, &code, s, NS, 0, 1, 0, &so, &s2, &e) == 0);
    for (int i = 0; i < s2.n_steps; i++) s2.steps[i].n_exp = 1, s2.steps[i].exposures_s[0] = 0.05;
    btf_sample_t ord[NS];
    for (int i = 0; i < NS; i++) ord[i].rot = s2.steps[i].rot, ord[i].pat = s2.steps[i].pat;
    double sd2[NS * 3];
    btf_expected_t a1, b1, c1, c2;
    CHECK(btf_expected_row_sd(&cam, &rig, &s2, NS, gx, sd2, &e) == 0);
    CHECK(btf_expected_error(&rig, U, sigma, D, pn, gx, &code, ord, NS, sd2, 0, 0.05, 3, &a1, &e) ==
          0);
    CHECK(btf_expected_error_sample(&rig, &lb, &cam, &code, &s2, 0.05, 3, 1, 9, &b1, &e) == 0);
    CHECK_NEAR(b1.ms, a1.ms, 1e-12);
    CHECK(btf_expected_error_sample(&rig, &lb, &cam, &code, &s2, 0.05, 3, 8, 9, &c1, &e) == 0);
    CHECK(btf_expected_error_sample(&rig, &lb, &cam, &code, &s2, 0.05, 3, 8, 9, &c2, &e) == 0);
    CHECK(c1.ms == c2.ms && c1.ms != b1.ms && isfinite(c1.ms));
    CHECK(btf_expected_error_sample(&rig, &lb, &cam, &code, &s2, 0.05, 3, 0, 9, &c1, &e) ==
          BTF_EINVAL);
    btf_sched_free(&s2);
    free(lb.ref), free(gx);
  }
  rad[lv0] = 0;
  CHECK(btf_expected_row_sd(&cam, &rig, &sch, 1, rad, rs, &e) == BTF_EINVAL);
  btf_sched_free(&sch);

  /* ---- the design: Bayesian greedy against random and against κ ---- */
  const int ns = 8;
  const double noise = 0.03;
  btf_select_opts_t o;
  btf_select_stats_t st = {0};
  btf_select_opts_default(&o);
  o.greedy = BTF_GREEDY_BAYES;
  o.lambda = noise * sqrt(pn);
  o.lv_gain = g;
  o.stats = &st;
  btf_sample_t des[8], kap[8], rnd[8];
  CHECK(btf_select(&rig, U, sigma, D, &code, ns, &o, des, NULL, &e) == 0);
  btf_expected_t e_des, e_kap, e_rnd;
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, des, ns, NULL, noise, noise, 0, &e_des,
                           &e) == 0);
  btf_select_opts_t ok;
  btf_select_opts_default(&ok);
  ok.lv_gain = g;
  ok.max_trials = 2000;
  CHECK(btf_select(&rig, U, sigma, D, &code, ns, &ok, kap, NULL, &e) == 0);
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, kap, ns, NULL, noise, noise, 0, &e_kap,
                           &e) == 0);
  const int n_cand = rig.n_rot * code.n_pat;
  double best_rnd = INFINITY, med[40];
  for (int t = 0; t < 40; t++) {
    int used[4 * 64] = {0};
    for (int i = 0; i < ns; i++) {
      int c;
      do c = (int)(su_u01() * n_cand);
      while (used[c]);
      used[c] = 1;
      rnd[i].rot = c / code.n_pat, rnd[i].pat = c % code.n_pat;
    }
    CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, rnd, ns, NULL, noise, noise, 0, &e_rnd,
                             &e) == 0);
    best_rnd = fmin(best_rnd, e_rnd.ms);
    med[t] = e_rnd.ms;
  }
  for (int i = 1; i < 40; i++) /* sort for the median */
    for (int j = i; j > 0 && med[j - 1] > med[j]; j--) {
      double x = med[j]; med[j] = med[j - 1]; med[j - 1] = x;
    }
  printf("expected log-RMSE, %d samples of arc-3: Bayesian design %.4f, kappa design %.4f, "
         "random best %.4f, median %.4f (of 40)\n", ns, sqrt(e_des.ms), sqrt(e_kap.ms),
         sqrt(best_rnd), sqrt(0.5 * (med[19] + med[20])));
  fflush(stdout);
  CHECK_MSG(e_des.ms < best_rnd, "design %.4g not below the best random %.4g", e_des.ms, best_rnd);
  CHECK_MSG(e_des.ms <= e_kap.ms, "design %.4g above the kappa design's %.4g", e_des.ms, e_kap.ms);

  /* ---- refusals ---- */
  float s0[D];
  memcpy(s0, sigma, sizeof s0);
  s0[3] = 0;
  CHECK(btf_expected_error(&rig, U, s0, D, pn, g, &code, s, NS, nu, 0, 0.1, 0, &ex, &e) == BTF_EINVAL);
  double bad[NS * 3];
  memcpy(bad, nu, sizeof bad);
  bad[2] = -1;
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s, NS, bad, 0, 0.1, 0, &ex, &e) == BTF_EINVAL);
  bad[2] = NAN;
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s, NS, bad, 0, 0.1, 0, &ex, &e) == BTF_EINVAL);
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s, NS, NULL, NAN, 0.1, 0, &ex, &e) == BTF_EINVAL);
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, s, NS, nu, 0, -0.1, 0, &ex, &e) == BTF_EINVAL);
  btf_sample_t out_of[1] = {{4, 0}};
  CHECK(btf_expected_error(&rig, U, sigma, D, pn, g, &code, out_of, 1, NULL, 0.1, 0.1, 0, &ex, &e) ==
        BTF_ERANGE);
  o.lambda = -1;
  CHECK(btf_select(&rig, U, sigma, D, &code, ns, &o, des, NULL, &e) == BTF_EINVAL);
  o.lambda = noise * sqrt(pn), o.method = BTF_SELECT_EXCHANGE;
  CHECK(btf_select(&rig, U, sigma, D, &code, ns, &o, des, NULL, &e) == BTF_EINVAL);

  btf_code_free(&code);
  btf_code_free(&id);
  free(U), free(g), free(rad);
  btf_rig_free(&rig);
  return check_result("test-design");
}
