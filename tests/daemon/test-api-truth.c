/* test-api-truth.c — the daemon tests' independent judge of a scan result
 * (the shell tests drive btfd over HTTP; this reads what it wrote).
 *
 *   test-api-truth truth RESULT.exr PRESET CLASS SEED MAX_REL_RMSE
 *     Expands B^ (U V, or a log-model result's own rule) from the result file and compares it with the
 *     material rendered afresh by sim/ (btf_sim_render, the same class and
 *     seed as the simulated rig's sim.material), in the DESIGN §1 metrics.
 *     Passes if the relative RMSE is below MAX_REL_RMSE and both relative
 *     metrics are far below the same metrics against a *different* leather
 *     (seed + 1): log-RMSE under half, mean relative error under a quarter.
 *     So a result that is merely "leather-like" fails. (The mean relative
 *     error itself is not bounded absolutely: it is dominated by the few
 *     entries in deep shadow, which depend on the rig's lowest LED ring
 *     more than on the daemon; the solver's own tests bound it.)
 *   test-api-truth truth RESULT.exr PRESET CLASS SEED MAX_REL_RMSE SCALE
 *     The same against the material with every entry times SCALE.
 *   test-api-truth metrics RESULT.exr PRESET CLASS SEED
 *     The same numbers printed, without the pass rule (it is for in-class
 *     results; a cross-class scan's test reads the metrics only). Fails
 *     only on a non-finite entry.
 *   test-api-truth scaled PRESET CLASS SEED SCALE OUT.btf.d
 *     Writes that material, every entry times SCALE, as a stored BTF (a
 *     sample brighter or darker than the database, for sim.btf).
 *   test-api-truth row RESULT.exr PRESET CLASS SEED ROT CAM LED
 *     Prints one light-view row as JSON, {"result": [...], "truth": [...]}
 *     (n_tx values each, texel by texel, R G B): the result's B^ by this
 *     file's own expansion and the material rendered afresh. The console's
 *     test decodes btfd's pictures and checks them against these.
 *   test-api-truth compare A.exr B.exr TOL
 *     Passes if the two results' B^ agree to TOL relative RMS (a resumed
 *     scan against an uninterrupted one).
 * Exit 0 pass, 1 fail, 2 usage or unreadable input. */
#include "check.h"
#include "core/core.h"
#include "sim/sim.h"
#include "solver/solver.h"

#include <cblas.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* B^ of a result: U V, or for a log-model result (btfd's final log fit)
 * solver.h's expansion rule, written out here again in float64 rather than
 * through btf_logresult_rows, so the judge does not share the product's
 * code for it (only its meta parser). */
static float *expand(const btf_factor_t *f)
{
  float *x = btf_alloc((size_t)f->n_lv * f->n_tx * sizeof(float));
  if (!x) return NULL;
  btf_logresult_t lr;
  btf_error_t err = {0};
  int is_log = btf_logresult_from_factor(f, &lr, &err);
  if (is_log < 0) {
    fprintf(stderr, "%s\n", err.msg);
    btf_free(x);
    return NULL;
  }
  if (!is_log) {
    cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, f->n_lv, f->n_tx, f->d, 1.0f, f->U,
                f->d, f->V, f->n_tx, 0.0f, x, f->n_tx);
    return x;
  }
  const int D = f->d, dm = lr.d_model;
  for (int l = 0; l < f->n_lv; l++) {
    const double r = (double)lr.ref[l] + lr.eps;
    const double lo = log(lr.eps / r), hi = log((lr.cap + lr.eps) / r);
    for (int j = 0; j < f->n_tx; j++) {
      double y = 0, sh = 0;
      for (int k = 0; k < D; k++) {
        double t = (double)f->U[(size_t)l * D + k] * f->V[(size_t)k * f->n_tx + j];
        if (k < dm) y += t;
        else sh += t;
      }
      y = y < lo ? lo : y > hi ? hi : y;
      double v = r * exp(y + (sh < 0 ? sh : 0)) - lr.eps;
      x[(size_t)l * f->n_tx + j] = (float)(v > 0 ? v : 0);
    }
  }
  btf_logresult_free(&lr);
  return x;
}

static int load(const char *path, btf_factor_t *f)
{
  btf_error_t err = {0};
  if (btf_factor_read(path, f, &err)) {
    fprintf(stderr, "%s: %s\n", path, err.msg);
    return -1;
  }
  if (!f->V) {
    fprintf(stderr, "%s: a bare basis, not a result (no coefficients)\n", path);
    return -1;
  }
  return 0;
}

int main(int argc, char **argv)
{
  if (argc == 7 && !strcmp(argv[1], "scaled")) {
    btf_rig_t rig;
    btf_error_t err = {0};
    btf_data_t t;
    double scale = atof(argv[5]);
    if (btf_rig_preset(&rig, argv[2], &err) ||
        btf_sim_render(&rig, argv[3], strtoull(argv[4], NULL, 0), &t, &err)) {
      fprintf(stderr, "%s\n", err.msg);
      return 2;
    }
    for (size_t i = 0; i < (size_t)t.n_lv * t.n_tx; i++) t.m[i] = (float)(t.m[i] * scale);
    int rc = btf_store_save(argv[6], &t, BTF_PIXEL_FLOAT, &err);
    if (rc) fprintf(stderr, "%s\n", err.msg);
    btf_data_free(&t);
    btf_rig_free(&rig);
    return rc ? 2 : 0;
  }
  const int metrics_only = argc == 6 && !strcmp(argv[1], "metrics");
  if (((argc == 7 || argc == 8) && !strcmp(argv[1], "truth")) || metrics_only) {
    btf_factor_t f;
    if (load(argv[2], &f)) return 2;
    btf_rig_t rig;
    btf_error_t err = {0};
    if (btf_rig_preset(&rig, argv[3], &err)) {
      fprintf(stderr, "%s\n", err.msg);
      return 2;
    }
    CHECK(btf_rig_equal(&rig, &f.rig));
    uint64_t seed = strtoull(argv[5], NULL, 0);
    double max_rmse = metrics_only ? INFINITY : atof(argv[6]);
    btf_data_t t0, t1;
    if (btf_sim_render(&rig, argv[4], seed, &t0, &err) ||
        btf_sim_render(&rig, argv[4], seed + 1, &t1, &err)) {
      fprintf(stderr, "%s\n", err.msg);
      return 2;
    }
    const double scale = argc == 8 ? atof(argv[7]) : 1;
    for (size_t i = 0; i < (size_t)t0.n_lv * t0.n_tx; i++)
      t0.m[i] = (float)(t0.m[i] * scale), t1.m[i] = (float)(t1.m[i] * scale);
    float *xh = expand(&f);
    if (!xh) return 2;
    size_t n = (size_t)t0.n_lv * t0.n_tx;
    btf_metrics_t m0, m1;
    btf_metrics_compute(t0.m, xh, n, &m0);
    btf_metrics_compute(t1.m, xh, n, &m1);
    printf("result vs %s:%llu: mean relative error %.4f, log-RMSE %.4f, relative RMSE %.4f\n",
           argv[4], (unsigned long long)seed, m0.mean_rel, m0.log_rmse, m0.rel_rmse);
    printf("result vs %s:%llu (another leather): mean relative error %.4f, log-RMSE %.4f, "
           "relative RMSE %.4f\n", argv[4], (unsigned long long)seed + 1, m1.mean_rel,
           m1.log_rmse, m1.rel_rmse);
    CHECK(m0.n_nonfinite == 0);
    if (!metrics_only) {
      CHECK_MSG(m0.rel_rmse < max_rmse, "relative RMSE %.4f >= %.4f", m0.rel_rmse, max_rmse);
      CHECK_MSG(m0.mean_rel < 0.25 * m1.mean_rel, "mean relative error %.4f not far below %.4f "
                "against another material", m0.mean_rel, m1.mean_rel);
      CHECK_MSG(m0.log_rmse < 0.5 * m1.log_rmse, "log-RMSE %.4f not clearly below %.4f against "
                "another material", m0.log_rmse, m1.log_rmse);
    }
    btf_free(xh);
    btf_data_free(&t0);
    btf_data_free(&t1);
    btf_rig_free(&rig);
    btf_factor_free(&f);
    return check_result("api-truth");
  }
  if (argc == 9 && !strcmp(argv[1], "row")) {
    btf_factor_t f;
    if (load(argv[2], &f)) return 2;
    btf_rig_t rig;
    btf_error_t err = {0};
    btf_data_t t0;
    if (btf_rig_preset(&rig, argv[3], &err) ||
        btf_sim_render(&rig, argv[4], strtoull(argv[5], NULL, 0), &t0, &err)) {
      fprintf(stderr, "%s\n", err.msg);
      return 2;
    }
    const int rot = atoi(argv[6]), cam = atoi(argv[7]), led = atoi(argv[8]);
    if (!btf_rig_equal(&rig, &f.rig) || rot < 0 || rot >= rig.n_rot || cam < 0 ||
        cam >= rig.n_cam || led < 0 || led >= rig.n_led) {
      fprintf(stderr, "row: another geometry, or (rot, cam, led) outside it\n");
      return 2;
    }
    float *xh = expand(&f);
    if (!xh) return 2;
    const size_t lv = (size_t)btf_rig_lv(&rig, rot, cam, led);
    const float *rows[2] = {xh + lv * f.n_tx, t0.m + lv * t0.n_tx};
    printf("{");
    for (int k = 0; k < 2; k++) {
      printf("%s\"%s\": [", k ? ", " : "", k ? "truth" : "result");
      for (int j = 0; j < f.n_tx; j++) printf("%s%.9g", j ? ", " : "", rows[k][j]);
      printf("]");
    }
    printf("}\n");
    btf_free(xh);
    btf_data_free(&t0);
    btf_rig_free(&rig);
    btf_factor_free(&f);
    return 0;
  }
  if (argc == 5 && !strcmp(argv[1], "compare")) {
    btf_factor_t a, b;
    if (load(argv[2], &a) || load(argv[3], &b)) return 2;
    CHECK(a.n_lv == b.n_lv && a.n_tx == b.n_tx);
    if (a.n_lv != b.n_lv || a.n_tx != b.n_tx) return check_result("api-compare");
    float *xa = expand(&a), *xb = expand(&b);
    if (!xa || !xb) return 2;
    size_t n = (size_t)a.n_lv * a.n_tx;
    double num = 0, den = 0;
    for (size_t i = 0; i < n; i++) {
      double d = (double)xa[i] - xb[i];
      num += d * d;
      den += (double)xb[i] * xb[i];
    }
    double rel = den > 0 ? sqrt(num / den) : INFINITY;
    printf("relative RMS difference %.3g (tolerance %s)\n", rel, argv[4]);
    CHECK_MSG(rel <= atof(argv[4]), "%.3g > %s", rel, argv[4]);
    btf_free(xa);
    btf_free(xb);
    btf_factor_free(&a);
    btf_factor_free(&b);
    return check_result("api-compare");
  }
  fprintf(stderr, "usage: test-api-truth truth RESULT PRESET CLASS SEED MAX_REL_RMSE [SCALE]\n"
                  "       test-api-truth metrics RESULT PRESET CLASS SEED\n"
                  "       test-api-truth compare A.exr B.exr TOL\n");
  return 2;
}
