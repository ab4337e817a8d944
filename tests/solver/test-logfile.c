/* test-logfile.c — the log models in the factorised file (solver/logfile.c).
 *
 * On the `tiny` rig, with U, V and the meta written here:
 *  - a log-model result expands by its documented rule, recomputed here in
 *    double entry by entry: clamp(U_l z_j) to [lo_l, hi_l], plus the shrink
 *    term only where it is negative, exp, times (ref + eps), minus eps,
 *    floored at 0; the test data put entries on both clamps and both
 *    signs of the shrink;
 *  - malformed meta is refused with BTF_EFORMAT, not read as something:
 *    a result without log_cap, with log_d outside 1..d, with a non-number
 *    in log_ref; a log basis with a non-number in log_ref;
 *  - a log basis written before log_columns / log_train_max / log_tail_ms reads them as
 *    0 (unknown), which btf reconstruct refuses;
 *  - a factor of another kind is neither (0);
 *  - btf_logmux_result (logresult.c): a noise-free single-LED capture of
 *    every row of a BTF in the log model's span, fitted without prior or
 *    shrink, comes back exact (1e-4), with the caller's meta kept; the
 *    shrink adds its r columns; a shrink of rank 0, all-dark, all-NaN and
 *    all-masked frames and a basis without its training record are
 *    refused with BTF_EINVAL and nothing allocated.
 */
#include "check.h"
#include "solver/solver.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static uint64_t rng = 0x9b05688c2b3e6c1full;
#include "rng.h"

static char *meta_with(const btf_factor_t *f, const char *kind, int d_model, double cap,
                       int bad_ref)
{
  json_t *ref = json_array();
  for (int l = 0; l < f->n_lv; l++)
    json_array_append_new(ref, bad_ref && l == 3 ? json_string("x") : json_real(0.01 + 0.001 * l));
  json_t *m = json_pack("{s:s,s:f,s:o}", "kind", kind, "log_eps", 1e-3, "log_ref", ref);
  if (cap > 0) json_object_set_new(m, "log_cap", json_real(cap));
  if (d_model) json_object_set_new(m, "log_d", json_integer(d_model));
  char *s = json_dumps(m, JSON_COMPACT);
  json_decref(m);
  return s;
}

int main(void)
{
  btf_rig_t rig;
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&rig, "tiny", &err) == 0);
  btf_factor_t f;
  const int D = 5, dm = 3;
  CHECK(btf_factor_alloc(&f, &rig, D, 1) == 0);
  const int n_lv = f.n_lv, n_tx = f.n_tx;
  for (int e = 0; e < n_lv * D; e++) f.U[e] = (float)(2 * nrand());
  for (int e = 0; e < D * n_tx; e++) f.V[e] = (float)(2 * nrand());
  const double cap = 0.05, eps = 1e-3;
  f.meta_json = meta_with(&f, "log-svd result", dm, cap, 0);

  btf_logresult_t lr;
  CHECK(btf_logresult_from_factor(&f, &lr, &err) == 1);
  float *out = malloc(sizeof(float) * (size_t)n_lv * n_tx);
  CHECK(btf_logresult_rows(&f, &lr, 0, n_lv, out, &err) == 0);
  double worst = 0;
  long n_lo = 0, n_hi = 0, n_neg = 0, n_pos = 0;
  for (int l = 0; l < n_lv; l++) {
    double rf = 0.01 + 0.001 * l + eps, lo = log(eps / rf), hi = log((cap + eps) / rf);
    for (int j = 0; j < n_tx; j++) {
      double s1 = 0, s2 = 0;
      for (int k = 0; k < D; k++)
        *(k < dm ? &s1 : &s2) += (double)f.U[(size_t)l * D + k] * f.V[(size_t)k * n_tx + j];
      n_lo += s1 < lo, n_hi += s1 > hi, n_neg += s2 < 0, n_pos += s2 > 0;
      double v = s1 < lo ? lo : s1 > hi ? hi : s1;
      double x = exp(v + (s2 < 0 ? s2 : 0)) * rf - eps;
      x = x > 0 ? x : 0;
      worst = fmax(worst, fabs(out[(size_t)l * n_tx + j] - x) / fmax(x, eps));
    }
  }
  CHECK_MSG(worst < 1e-4, "expansion off the rule by %.3g (relative)", worst);
  CHECK_MSG(n_lo > 0 && n_hi > 0 && n_neg > 0 && n_pos > 0,
            "test data miss a case: %ld below, %ld above the clamp, %ld / %ld shrink signs", n_lo,
            n_hi, n_neg, n_pos);
  fprintf(stderr, "log result: expansion within %.2g of the rule (%ld / %ld clamped low / high, "
          "%ld / %ld shrink terms negative / positive)\n", worst, n_lo, n_hi, n_neg, n_pos);
  btf_logresult_free(&lr);

  /* malformed meta: refused */
  const struct { int d_model; double cap; int bad_ref; const char *what; } bad[] = {
      {dm, 0, 0, "no log_cap"}, {0, cap, 0, "no log_d"}, {D + 1, cap, 0, "log_d > d"},
      {dm, cap, 1, "a non-number in log_ref"}};
  for (int b = 0; b < 4; b++) {
    free(f.meta_json);
    f.meta_json = meta_with(&f, "log-svd result", bad[b].d_model, bad[b].cap, bad[b].bad_ref);
    CHECK_MSG(btf_logresult_from_factor(&f, &lr, &err) == BTF_EFORMAT, "result with %s not "
              "refused", bad[b].what);
    CHECK(lr.ref == NULL);
  }
  /* a log basis: the reference must be numbers; an old one reads 0 / 0 */
  btf_logbasis_t lb;
  free(f.meta_json);
  f.meta_json = meta_with(&f, "log-svd", 0, 0, 1);
  CHECK(btf_logbasis_from_factor(&f, &lb, &err) == BTF_EFORMAT);
  CHECK(lb.U == NULL && lb.ref == NULL);
  free(f.meta_json);
  f.meta_json = meta_with(&f, "log-svd", 0, 0, 0);
  CHECK(btf_logbasis_from_factor(&f, &lb, &err) == 1);
  CHECK(lb.n_cols == 0 && lb.train_max == 0 && lb.eps == 1e-3 && lb.d == D);
  CHECK(lb.tail_ms == 0);
  /* the basis's own error goes through the file */
  lb.n_cols = 40, lb.train_max = 2.5, lb.tail_ms = 0.00123;
  btf_factor_t f2;
  btf_logbasis_t lb2;
  CHECK(btf_logbasis_to_factor_rig(&lb, &rig, &f2, &err) == 0);
  CHECK(btf_logbasis_from_factor(&f2, &lb2, &err) == 1);
  CHECK_NEAR(lb2.tail_ms, 0.00123, 1e-12);
  CHECK(lb2.n_cols == 40 && lb2.train_max == 2.5);
  btf_logbasis_free(&lb2);
  btf_factor_free(&f2);
  btf_logbasis_free(&lb);
  /* another kind is neither */
  free(f.meta_json);
  f.meta_json = meta_with(&f, "reconstruction", dm, cap, 0);
  CHECK(btf_logresult_from_factor(&f, &lr, &err) == 0);
  CHECK(btf_logbasis_from_factor(&f, &lb, &err) == 0);
  free(out);
  btf_factor_free(&f);

  /* btf_logmux_result: a noise-free capture of a BTF in the log model's
   * span, one LED per row, every row of the BTF measured, fitted without
   * prior or shrink, comes back exact; what cannot be fitted is refused */
  {
    const int d = 3, m = n_lv;
    btf_logbasis_t L = {n_lv, d, malloc(sizeof(float) * n_lv * d), malloc(sizeof(float) * d),
                        malloc(sizeof(float) * n_lv), 1e-3, 100, 10, 0, 0};
    for (int e = 0; e < n_lv * d; e++) L.U[e] = (float)(0.1 * nrand());
    for (int k = 0; k < d; k++) L.sigma[k] = (float)(1.0 / (k + 1));
    for (int l = 0; l < n_lv; l++) L.ref[l] = (float)(0.01 + 0.001 * l);
    int *ptr = malloc(sizeof(int) * (m + 1)), *lvi = malloc(sizeof(int) * m);
    float *w = malloc(sizeof(float) * m), *Y = malloc(sizeof(float) * (size_t)m * n_tx);
    float *Bh = malloc(sizeof(float) * (size_t)n_lv * n_tx);
    uint8_t *mask = malloc((size_t)m * n_tx);
    for (int i = 0; i <= m; i++) ptr[i] = i;
    for (int i = 0; i < m; i++) lvi[i] = i, w[i] = 1;
    for (int j = 0; j < n_tx; j++) {
      double z[3] = {nrand(), nrand(), nrand()};
      for (int l = 0; l < n_lv; l++) {
        double y = 0;
        for (int k = 0; k < d; k++) y += (double)L.U[(size_t)l * d + k] * z[k];
        Y[(size_t)l * n_tx + j] = (float)((L.ref[l] + L.eps) * exp(y) - L.eps);
      }
    }
    memset(mask, 1, (size_t)m * n_tx);
    btf_logmux_rows_t rows = {m, ptr, lvi, w, NULL};
    /* level off: the basis as trained, whose span the capture is in */
    btf_logfit_opts_t fo = {0, 0, 0, 0, 2};
    btf_factor_t F;
    CHECK(btf_logmux_result(&L, &rig, &rows, Y, mask, &fo, "{\"scan\":\"t\"}", &F, NULL, &err)
          == 0);
    CHECK(F.d == d && F.meta_json && strstr(F.meta_json, "\"scan\":\"t\"") &&
          strstr(F.meta_json, "log-svd result"));
    CHECK(btf_logresult_from_factor(&F, &lr, &err) == 1);
    CHECK(btf_logresult_rows(&F, &lr, 0, n_lv, Bh, &err) == 0);
    double wr = 0;
    for (size_t e = 0; e < (size_t)n_lv * n_tx; e++)
      wr = fmax(wr, fabs(Bh[e] - Y[e]) / fmax(Y[e], 1e-3));
    CHECK_MSG(wr < 1e-4, "in-span noise-free fit off by %.3g (relative)", wr);
    fprintf(stderr, "log fit result: in-span noise-free capture recovered within %.2g\n", wr);
    btf_logresult_free(&lr);
    btf_factor_free(&F);
    /* The same BTF 100x brighter (entries up to ~9x the cap of 10): with
     * the basis as trained its bright rows clamp at the cap; at the frames'
     * level it is 100 (x) the in-span BTF, recovered to the eps-offset
     * mismatch of a level that is the median ratio, not exactly 100 */
    {
      float *Y100 = malloc(sizeof(float) * (size_t)m * n_tx), ymax = 0;
      for (size_t e = 0; e < (size_t)m * n_tx; e++)
        Y100[e] = 100 * Y[e], ymax = fmaxf(ymax, Y100[e]);
      CHECK(ymax > 2 * L.train_max);
      double w_off = 0, w_lev = 0;
      for (int lev = 0; lev < 2; lev++) {
        fo = (btf_logfit_opts_t){0, 0, 0, lev, 2};
        CHECK(btf_logmux_result(&L, &rig, &rows, Y100, mask, &fo, NULL, &F, NULL, &err) == 0);
        CHECK(btf_logresult_from_factor(&F, &lr, &err) == 1);
        CHECK(btf_logresult_rows(&F, &lr, 0, n_lv, Bh, &err) == 0);
        double wq = 0;
        for (size_t e = 0; e < (size_t)n_lv * n_tx; e++)
          wq = fmax(wq, fabs(Bh[e] - Y100[e]) / fmax(Y100[e], 1e-3));
        if (lev) {
          w_lev = wq;
          CHECK(strstr(F.meta_json, "\"level\":"));
          CHECK_MSG(lr.cap > 50 * L.train_max, "leveled cap %g", lr.cap);
        } else {
          w_off = wq;
        }
        btf_logresult_free(&lr);
        btf_factor_free(&F);
      }
      fprintf(stderr, "100x brighter: worst relative error %.3g as trained, %.3g at its level\n",
              w_off, w_lev);
      CHECK_MSG(w_off > 0.5, "as trained, the clamp at the cap should cost: %g", w_off);
      CHECK_MSG(w_lev < 0.02, "at its level: %g", w_lev);
      free(Y100);
    }
    /* The same BTF 100x darker: most entries now sit below the trained
     * eps (1e-3), where ln(y + eps) hides their structure, and the fit's own
     * residual level stays within 1.5 as trained. The frames' ratio to the
     * training median (~0.01, beyond the in-class spread) starts the fit at
     * that level, where eps scales with it: recovered as the bright one. */
    {
      float *Yd = malloc(sizeof(float) * (size_t)m * n_tx);
      for (size_t e = 0; e < (size_t)m * n_tx; e++) Yd[e] = 0.01f * Y[e];
      double w_dark = 0;
      fo = (btf_logfit_opts_t){0, 0, 0, 1, 2};
      CHECK(btf_logmux_result(&L, &rig, &rows, Yd, mask, &fo, NULL, &F, NULL, &err) == 0);
      CHECK(btf_logresult_from_factor(&F, &lr, &err) == 1);
      CHECK(btf_logresult_rows(&F, &lr, 0, n_lv, Bh, &err) == 0);
      for (size_t e = 0; e < (size_t)n_lv * n_tx; e++)
        w_dark = fmax(w_dark, fabs(Bh[e] - Yd[e]) / fmax(Yd[e], 1e-5));
      const char *lvp = strstr(F.meta_json, "\"level\":");
      const double lev = lvp ? atof(lvp + 8) : NAN;
      fprintf(stderr, "100x darker: fitted at level %.3g, worst relative error %.3g\n", lev,
              w_dark);
      CHECK_MSG(lev > 0.005 && lev < 0.02, "dark level %g", lev);
      CHECK_MSG(w_dark < 0.02, "at its level: %g", w_dark);
      btf_logresult_free(&lr);
      btf_factor_free(&F);
      free(Yd);
    }
    /* with the shrink: d + r columns */
    fo = (btf_logfit_opts_t){-1, 3, 2, 1, 2};
    CHECK(btf_logmux_result(&L, &rig, &rows, Y, mask, &fo, NULL, &F, NULL, &err) == 0);
    CHECK(F.d == d + 2);
    btf_factor_free(&F);
    fo = (btf_logfit_opts_t){-1, 3, 0, 1, 2};
    CHECK(btf_logmux_result(&L, &rig, &rows, Y, mask, &fo, NULL, &F, NULL, &err) == BTF_EINVAL);
    CHECK(F.U == NULL);
    fo = (btf_logfit_opts_t){-1, 0, 0, 1, 2};
    /* all dark, all NaN, all masked: nothing to fit */
    for (int c = 0; c < 3; c++) {
      for (size_t e = 0; e < (size_t)m * n_tx; e++) {
        if (c == 0) Y[e] = 0;
        if (c == 1) Y[e] = NAN;
        mask[e] = c != 2;
      }
      if (c == 2) Y[0] = 1;
      CHECK_MSG(btf_logmux_result(&L, &rig, &rows, Y, mask, &fo, NULL, &F, NULL, &err) ==
                BTF_EINVAL, "case %d not refused", c);
      CHECK(F.U == NULL);
    }
    /* a basis without its training record */
    L.n_cols = 0;
    Y[0] = 1, mask[0] = 1;
    CHECK(btf_logmux_result(&L, &rig, &rows, Y, mask, &fo, NULL, &F, NULL, &err) == BTF_EINVAL);
    CHECK(strstr(err.msg, "training") != NULL);
    btf_logbasis_free(&L);
    free(ptr), free(lvi), free(w), free(Y), free(Bh), free(mask);
  }
  btf_rig_free(&rig);
  /* the default lambda by pattern: one LED per row; sums of LEDs of one
   * ring (0.2 / sqrt(K), K the median LEDs per row); sums across rings; no
   * rows. A hand-laid dome: LEDs 0-3 at 30 degrees, 4-5 at 60. */
  {
    const int ptr1[] = {0, 1, 2, 3}, ptr2[] = {0, 1, 3, 4}, lv[] = {0, 1, 2, 3};
    const float w[] = {1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1};
    double dirs[6 * 3];
    for (int i = 0; i < 6; i++) {
      double t = (i < 4 ? 30 : 60) * M_PI / 180, a = (i < 4 ? 90 * i : 180 * (i - 4)) * M_PI / 180;
      dirs[3 * i] = sin(t) * cos(a), dirs[3 * i + 1] = sin(t) * sin(a), dirs[3 * i + 2] = cos(t);
    }
    btf_rig_t dome;
    memset(&dome, 0, sizeof dome);
    dome.n_led = 6;
    dome.n_cam = 1;
    dome.led_dir = dirs;
    btf_logmux_rows_t single = {3, ptr1, lv, w, NULL}, mixed = {3, ptr2, lv, w, NULL}, none = {0, ptr1, lv, w, NULL};
    CHECK(btf_logfit_lambda_auto(&dome, &single) == 0.2);
    /* one sum of LEDs 1 and 2 (one ring) beside two single rows: median K 1 */
    CHECK(btf_logfit_lambda_auto(&dome, &mixed) == 0.2);
    /* arcs of 3 on ring A at rotation 1 (lv = n_led + led), median K 3 */
    const int ptr3[] = {0, 3, 6}, lv3[] = {6, 7, 8, 7, 8, 9};
    btf_logmux_rows_t arc3 = {2, ptr3, lv3, w, NULL};
    CHECK_NEAR(btf_logfit_lambda_auto(&dome, &arc3), 0.2 / sqrt(3.0), 1e-15);
    /* one of the two sums crosses rings (LED 3 with LED 4): not arcs */
    const int lv4[] = {0, 1, 2, 3, 4, 5};
    btf_logmux_rows_t cross = {2, ptr3, lv4, w, NULL};
    CHECK(btf_logfit_lambda_auto(&dome, &cross) == 0.02);
    CHECK(btf_logfit_lambda_auto(&dome, &none) == 0.02);
  }
  return check_result("logfile");
}
