/* test-select-unit.c — rows of A against a hand sum, κ_λ against dgesvd in
 * both regimes (m >= d and m < d), λ = 0, duplicated samples, output
 * invariants, the rotation mask, argument errors. Rig `tiny` (24 LEDs x 3 cams x 4 rots),
 * d = 32, the QR-31 code with 7 columns dropped: 124 candidates. */
#include "check.h"
#include "sel-util.h"

/* method meth, 300 exchange trials, seed 5, stats into st */
static void method_opts(btf_select_opts_t *o, int meth, btf_select_stats_t *st)
{
  btf_select_opts_default(o);
  o->method = meth;
  o->max_trials = 300;
  o->seed = 5;
  o->stats = st;
}

int main(void)
{
  btf_error_t e;
  btf_rig_t rig = {0};
  CHECK(btf_rig_preset(&rig, "tiny", &e) == 0);
  int d = 32, n_lv = btf_rig_n_lv(&rig), nc = rig.n_cam;
  float *U = malloc(sizeof(float) * n_lv * d), sigma[32];
  su_basis(n_lv, d, U, sigma);
  btf_code_t code;
  CHECK(btf_code_smatrix(rig.n_led, &code, &e) == 0);
  int n_cand = rig.n_rot * code.n_pat;
  CHECK(n_cand == 124);

  /* rows: one sample by hand */
  btf_sample_t one = {2, 5};
  double row[3 * 32];
  CHECK(btf_select_rows(&rig, U, sigma, d, &code, &one, 1, row, &e) == 0);
  double maxdiff = 0;
  for (int cam = 0; cam < nc; cam++)
    for (int k = 0; k < d; k++) {
      double h = 0;
      for (int l = 0; l < rig.n_led; l++)
        if (code.P[5 * rig.n_led + l] == 1.0f)
          h += U[(size_t)((2 * nc + cam) * rig.n_led + l) * d + k];
      h *= sigma[k];
      maxdiff = fmax(maxdiff, fabs(h - row[cam * d + k]));
    }
  CHECK_MSG(maxdiff < 1e-12, "row diff %g", maxdiff);

  /* κ_λ against dgesvd, m >= d (n_s 20: 60 rows) and m < d (n_s 5: 15 rows) */
  int ns_list[] = {20, 5, 11};
  for (int t = 0; t < 3; t++) {
    int ns = ns_list[t];
    btf_sample_t s[20];
    for (int i = 0; i < ns; i++) {
      s[i].rot = (i * 7) % rig.n_rot;
      s[i].pat = (i * 13 + 3) % code.n_pat;
    }
    double *A = malloc(sizeof(double) * ns * nc * d);
    CHECK(btf_select_rows(&rig, U, sigma, d, &code, s, ns, A, &e) == 0);
    double lams[] = {0.0, 1e-3, 0.05};
    for (int li = 0; li < 3; li++) {
      double k, kp;
      CHECK(btf_select_kappa(&rig, U, sigma, d, &code, s, ns, lams[li], &k, &kp, &e) == 0);
      double ref = su_kappa_svd(A, ns * nc, d, lams[li]);
      CHECK_MSG(fabs(k - ref) <= 1e-7 * ref, "n_s %d λ %g: κ %.12g vs dgesvd %.12g", ns,
                lams[li], k, ref);
      double ref0 = su_kappa_svd(A, ns * nc, d, 0.0);
      CHECK_MSG(fabs(kp - ref0) <= 1e-7 * ref0, "plain κ %.12g vs %.12g", kp, ref0);
    }
    free(A);
  }

  /* duplicated sample: plain κ is Inf when m >= d... no: when the rows are
   * dependent. m = 12 < d, 2 of 4 samples equal -> AAᵀ singular. */
  {
    btf_sample_t s[4] = {{0, 1}, {1, 2}, {0, 1}, {3, 4}};
    double k, kp;
    CHECK(btf_select_kappa(&rig, U, sigma, d, &code, s, 4, 1e-3, &k, &kp, &e) == 0);
    CHECK(isfinite(k) && k > 1);
    CHECK_MSG(!isfinite(kp) || kp > 1e6, "plain κ with a duplicate: %g", kp);
    double A[12 * 32];
    CHECK(btf_select_rows(&rig, U, sigma, d, &code, s, 4, A, &e) == 0);
    double ref = su_kappa_svd(A, 12, d, 1e-3);
    CHECK_MSG(fabs(k - ref) <= 1e-6 * ref, "dup κ %.12g vs %.12g", k, ref);
  }

  /* btf_select output invariants and reported κ, both methods */
  for (int meth = 0; meth < 2; meth++) {
    btf_select_opts_t o;
    btf_select_stats_t st;
    method_opts(&o, meth, &st);
    btf_sample_t out[16];
    double kap;
    CHECK(btf_select(&rig, U, sigma, d, &code, 16, &o, out, &kap, &e) == 0);
    int ok = 1;
    for (int i = 0; i < 16; i++) {
      ok &= out[i].rot >= 0 && out[i].rot < rig.n_rot && out[i].pat >= 0 && out[i].pat < code.n_pat;
      if (i)
        ok &= out[i - 1].rot < out[i].rot || (out[i - 1].rot == out[i].rot && out[i - 1].pat < out[i].pat);
    }
    CHECK_MSG(ok, "method %d: samples out of range, unsorted or repeated", meth);
    double k2;
    CHECK(btf_select_kappa(&rig, U, sigma, d, &code, out, 16, st.lambda, &k2, NULL, &e) == 0);
    CHECK_NEAR(kap, k2, 1e-9);
    CHECK(st.kappa == kap && st.trials <= 300 && st.lambda > 0);
    CHECK(kap <= st.kappa_greedy * (1 + 1e-12)); /* exchange never worsens */
    /* the default λ is 1e-3 of the RMS singular value: recompute it */
    {
      double f = 0;
      btf_sample_t all;
      double r3[3 * 32];
      for (all.rot = 0; all.rot < rig.n_rot; all.rot++)
        for (all.pat = 0; all.pat < code.n_pat; all.pat++) {
          btf_select_rows(&rig, U, sigma, d, &code, &all, 1, r3, NULL);
          for (int i = 0; i < 3 * 32; i++)
            f += r3[i] * r3[i];
        }
      CHECK_NEAR(st.lambda, 1e-3 * sqrt(16.0 * f / (n_cand * d)), 1e-9);
    }
  }
  /* n_s = every candidate */
  {
    btf_select_opts_t o;
    btf_select_opts_default(&o);
    btf_sample_t *out = malloc(sizeof(btf_sample_t) * n_cand);
    double kap;
    CHECK(btf_select(&rig, U, sigma, d, &code, n_cand, &o, out, &kap, &e) == 0);
    CHECK(isfinite(kap) && out[n_cand - 1].rot == rig.n_rot - 1 && out[n_cand - 1].pat == code.n_pat - 1);
    free(out);
  }

  /* rotation mask: only allowed rotations are picked, by both methods,
   * with κ as recomputed; an all-allowed mask is the unmasked run exactly;
   * n_s = every allowed candidate takes them all, one more is BTF_ERANGE,
   * none allowed BTF_EINVAL. */
  for (int meth = 0; meth < 2; meth++) {
    btf_select_opts_t o;
    btf_select_stats_t st;
    method_opts(&o, meth, &st);
    unsigned char allow[4] = {0, 1, 0, 1}, every[4] = {1, 1, 1, 1};
    o.rot_allowed = allow;
    btf_sample_t out[16], ref[16], a2[16];
    double kap, kref, k2;
    CHECK(btf_select(&rig, U, sigma, d, &code, 16, &o, out, &kap, &e) == 0);
    int ok = 1;
    for (int i = 0; i < 16; i++) ok &= out[i].rot == 1 || out[i].rot == 3;
    CHECK_MSG(ok, "method %d: a sample at an excluded rotation", meth);
    CHECK(btf_select_kappa(&rig, U, sigma, d, &code, out, 16, st.lambda, &k2, NULL, &e) == 0);
    CHECK_NEAR(kap, k2, 1e-9);
    o.rot_allowed = NULL;
    CHECK(btf_select(&rig, U, sigma, d, &code, 16, &o, ref, &kref, &e) == 0);
    o.rot_allowed = every;
    CHECK(btf_select(&rig, U, sigma, d, &code, 16, &o, a2, &k2, &e) == 0);
    CHECK_MSG(k2 == kref && !memcmp(a2, ref, sizeof ref), "method %d: all-allowed mask differs", meth);
    /* exactly the allowed candidates: all of them, no exchange possible */
    int n_ok = 2 * code.n_pat;
    btf_sample_t *all = malloc(sizeof(btf_sample_t) * n_ok);
    o.rot_allowed = allow;
    CHECK(btf_select(&rig, U, sigma, d, &code, n_ok, &o, all, &kap, &e) == 0);
    CHECK(all[0].rot == 1 && all[0].pat == 0 && all[n_ok - 1].rot == 3 &&
          all[n_ok - 1].pat == code.n_pat - 1 && isfinite(kap));
    CHECK(btf_select(&rig, U, sigma, d, &code, n_ok + 1, &o, all, &kap, &e) == BTF_ERANGE);
    CHECK_MSG(strstr(e.msg, "allowed rotations") != NULL, "%s", e.msg);
    free(all);
    unsigned char none[4] = {0};
    o.rot_allowed = none;
    CHECK(btf_select(&rig, U, sigma, d, &code, 4, &o, out, &kap, &e) == BTF_EINVAL);
  }

  /* errors */
  {
    btf_select_opts_t o;
    btf_select_opts_default(&o);
    btf_sample_t out[4];
    double kap;
    CHECK(btf_select(&rig, U, sigma, d, &code, 0, &o, out, &kap, &e) == BTF_ERANGE);
    CHECK(strstr(e.msg, "n_s 0") != NULL);
    CHECK(btf_select(&rig, U, sigma, d, &code, n_cand + 1, &o, out, &kap, &e) == BTF_ERANGE);
    CHECK(btf_select(&rig, NULL, sigma, d, &code, 4, &o, out, &kap, &e) == BTF_EINVAL);
    CHECK(btf_select(&rig, U, sigma, 0, &code, 4, &o, out, &kap, &e) == BTF_EINVAL);
    btf_code_t c2;
    CHECK(btf_code_identity(20, &c2, &e) == 0);
    CHECK(btf_select(&rig, U, sigma, d, &c2, 4, &o, out, &kap, &e) == BTF_EMISMATCH);
    CHECK(strstr(e.msg, "20 LEDs") != NULL);
    btf_code_free(&c2);
    float keep = U[77];
    U[77] = NAN;
    CHECK(btf_select(&rig, U, sigma, d, &code, 4, &o, out, &kap, &e) == BTF_ENUMERIC);
    U[77] = keep;
    float sk = sigma[3];
    sigma[3] = -1;
    CHECK(btf_select(&rig, U, sigma, d, &code, 4, &o, out, &kap, &e) == BTF_ENUMERIC);
    sigma[3] = sk;
    o.method = 7;
    CHECK(btf_select(&rig, U, sigma, d, &code, 4, &o, out, &kap, &e) == BTF_EINVAL);
    btf_select_opts_default(&o);
    o.lambda = NAN;
    CHECK(btf_select(&rig, U, sigma, d, &code, 4, &o, out, &kap, &e) == BTF_EINVAL);
    btf_sample_t bad = {4, 0};
    CHECK(btf_select_kappa(&rig, U, sigma, d, &code, &bad, 1, 0, &kap, NULL, &e) == BTF_ERANGE);
    /* all-zero basis */
    float *Z = calloc((size_t)n_lv * d, sizeof(float));
    btf_select_opts_default(&o);
    CHECK(btf_select(&rig, Z, sigma, d, &code, 4, &o, out, &kap, &e) == BTF_ENUMERIC);
    free(Z);
  }
  /* lv_gain (the log model's rows): κ of the selection it returns against
   * dgesvd of rows built here, sum_l P_l g_l u_l / sum_l P_l g_l, gains
   * spanning 1e4; a gain <= 0 or NaN is refused */
  {
    float *g = malloc(sizeof(float) * n_lv);
    for (int l = 0; l < n_lv; l++) g[l] = (float)pow(10.0, 4.0 * su_u01());
    btf_select_opts_t o;
    btf_select_stats_t st;
    method_opts(&o, BTF_SELECT_FAST, &st);
    o.lv_gain = g;
    btf_sample_t s[20];
    double k;
    CHECK_MSG(btf_select(&rig, U, sigma, d, &code, 20, &o, s, &k, &e) == 0, "%s", e.msg);
    double *A = calloc((size_t)20 * nc * d, sizeof(double));
    for (int i = 0; i < 20; i++)
      for (int cam = 0; cam < nc; cam++) {
        double den = 0, *row = A + ((size_t)i * nc + cam) * d;
        for (int l = 0; l < rig.n_led; l++) {
          double p = code.P[(size_t)s[i].pat * rig.n_led + l];
          int lv = btf_rig_lv(&rig, s[i].rot, cam, l);
          den += p * g[lv];
          for (int q = 0; q < d; q++) row[q] += p * g[lv] * U[(size_t)lv * d + q];
        }
        for (int q = 0; q < d; q++) row[q] *= sigma[q] / den;
      }
    double ref = su_kappa_svd(A, 20 * nc, d, st.lambda);
    CHECK_MSG(fabs(k - ref) <= 1e-7 * ref, "lv_gain: κ %.12g vs dgesvd %.12g of the gained rows",
              k, ref);
    g[7] = 0;
    CHECK(btf_select(&rig, U, sigma, d, &code, 20, &o, s, &k, &e) == BTF_EINVAL);
    g[7] = NAN;
    CHECK(btf_select(&rig, U, sigma, d, &code, 20, &o, s, &k, &e) == BTF_EINVAL);
    free(A);
    free(g);
  }
  btf_code_free(&code);
  free(U);
  btf_rig_free(&rig);
  return check_result("select-unit");
}
