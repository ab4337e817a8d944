/* test-heldout.c — the basis generalises within a class: a held-out leather
 * (sample 11 of the class) projects onto the merged basis of 11 training
 * leathers with a lower mean relative error than onto a basis merged from
 * another class (fabric), both at the preset's c and d. Runs on the `tiny`
 * rig (seconds); bench-merge measures the `small` figures. */
#include "check.h"
#include "sim/sim.h"
#include "solver/solver.h"

#include <stdlib.h>
#include <string.h>

/* Trains per-material fast WLRA bases on n samples of cls (skipping index
 * skip) and merges them into d columns. */
static int class_basis(const btf_rig_t *rig, const char *cls, int n, int skip, int c,
                       int d, float *U_out, float *s_out)
{
  btf_error_t err;
  float **U = calloc(n, sizeof *U), **S = calloc(n, sizeof *S);
  int *cs = calloc(n, sizeof *cs), k = 0, rc = 0;
  btf_wlra_result_t *res = calloc(n, sizeof *res);
  for (int i = 0; k < n; i++) {
    if (i == skip) continue;
    btf_data_t b;
    memset(&b, 0, sizeof b);
    if ((rc = btf_sim_render(rig, cls, btf_sim_sample_seed(cls, 1, i), &b, &err))) break;
    btf_wlra_opts_t o;
    btf_wlra_opts_default(&o);
    o.rank = c;
    rc = btf_wlra(b.m, b.n_lv, b.n_tx, &o, &res[k], &err);
    btf_data_free(&b);
    if (rc) break;
    U[k] = res[k].U;
    S[k] = res[k].sigma;
    cs[k] = res[k].c;
    k++;
  }
  if (!rc)
    rc = btf_basis_merge(n, (const float *const *)U, (const float *const *)S, cs,
                         rig->n_rot * rig->n_cam * rig->n_led, d, U_out, s_out, &err);
  if (rc) fprintf(stderr, "%s: %s\n", cls, err.msg);
  for (int i = 0; i < k; i++) btf_wlra_result_free(&res[i]);
  free(res);
  free(U);
  free(S);
  free(cs);
  return rc;
}

static double project_err(const float *U, int n_lv, int d, const btf_data_t *b,
                          btf_metrics_t *mt)
{
  btf_error_t err;
  float *V = malloc(sizeof(float) * (size_t)d * b->n_tx);
  float *Bh = malloc(sizeof(float) * (size_t)n_lv * b->n_tx);
  CHECK(btf_project_weighted(U, n_lv, d, b->m, b->n_tx, 0, V, &err) == 0);
  for (int i = 0; i < n_lv; i++)
    for (int j = 0; j < b->n_tx; j++) {
      double s = 0;
      for (int a = 0; a < d; a++) s += (double)U[(size_t)i * d + a] * V[(size_t)a * b->n_tx + j];
      Bh[(size_t)i * b->n_tx + j] = (float)s;
    }
  CHECK(btf_metrics_compute(b->m, Bh, (size_t)n_lv * b->n_tx, mt) == 0);
  free(V);
  free(Bh);
  return mt->mean_rel;
}

int main(void)
{
  btf_error_t err;
  btf_rig_t rig;
  memset(&rig, 0, sizeof rig);
  if (btf_rig_preset(&rig, "tiny", &err)) {
    fprintf(stderr, "%s\n", err.msg);
    return 1;
  }
  const int n_lv = btf_rig_n_lv(&rig), c = rig.rank_c, d = rig.dims_d;
  float *UL = malloc(sizeof(float) * (size_t)n_lv * d), *UF = malloc(sizeof(float) * (size_t)n_lv * d);
  float sL[256], sF[256];
  int nf = btf_sim_class_default_count("fabric");
  CHECK(class_basis(&rig, "leather", 11, 11, c, d, UL, sL) == 0);
  CHECK(class_basis(&rig, "fabric", nf, -1, c, d < nf * c ? d : nf * c, UF, sF) == 0);
  int dF = d < nf * c ? d : nf * c;
  btf_data_t test;
  memset(&test, 0, sizeof test);
  CHECK(btf_sim_render(&rig, "leather", btf_sim_sample_seed("leather", 1, 11), &test, &err) == 0);
  btf_metrics_t mL, mF;
  double eL = project_err(UL, n_lv, d, &test, &mL);
  double eF = project_err(UF, n_lv, dF, &test, &mF);
  fprintf(stderr, "held-out leather: leather basis mean_rel %.4f log_rmse %.4f; fabric basis "
                  "(d %d) mean_rel %.4f log_rmse %.4f\n",
          eL, mL.log_rmse, dF, eF, mF.log_rmse);
  CHECK(isfinite(eL) && isfinite(eF));
  CHECK_MSG(eL < eF, "leather basis %.4f should beat fabric basis %.4f", eL, eF);
  btf_data_free(&test);
  btf_rig_free(&rig);
  free(UL);
  free(UF);
  return check_result("heldout");
}
