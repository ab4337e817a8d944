/* bench/merge.c — which merge weighting serves the relative metric.
 *
 * Renders leathers (sim/) at a preset, trains a fast WLRA basis (c from the
 * preset) on samples 0..n-2, holds out sample n-1, merges to d columns with
 *   pow 1   (default: sigma-weighted, each material normalised to unit norm)
 *   pow 0.5 and pow 0 (flattened within a material),
 *   absolute (plain sigma, no per-material normalisation: a single merge of
 *            the concatenation, i.e. what an absolute-metric merge does),
 * projects the held-out leather (weighted LS) and prints its mean relative
 * error and log-RMSE (DESIGN §1), beside its own rank-c fit.
 *   bench-merge [--preset small] [--count 12] [--cache DIR]
 * --cache keeps the trained bases in DIR between runs.
 */
#include "sim/sim.h"
#include "solver/solver.h"

#include <cblas.h>
#include <stdlib.h>
#include <string.h>

static void metrics_of(const float *U, int n_lv, int d, const btf_data_t *b, btf_metrics_t *m)
{
  btf_error_t err;
  float *V = malloc(sizeof(float) * (size_t)d * b->n_tx);
  float *Bh = malloc(sizeof(float) * (size_t)n_lv * b->n_tx);
  if (btf_project_weighted(U, n_lv, d, b->m, b->n_tx, 0, V, &err)) {
    fprintf(stderr, "project: %s\n", err.msg);
    exit(1);
  }
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_lv, b->n_tx, d, 1, U, d, V,
              b->n_tx, 0, Bh, b->n_tx);
  btf_metrics_compute(b->m, Bh, (size_t)n_lv * b->n_tx, m);
  free(V);
  free(Bh);
}

int main(int argc, char **argv)
{
  const char *preset = "small", *cache_dir = NULL;
  int count = 12;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!strcmp(argv[i], "--preset")) preset = argv[i + 1];
    else if (!strcmp(argv[i], "--cache")) cache_dir = argv[i + 1];
    else if (!strcmp(argv[i], "--count")) count = atoi(argv[i + 1]);
  }
  openblas_set_num_threads(1);
  btf_error_t err;
  btf_rig_t rig;
  memset(&rig, 0, sizeof rig);
  if (btf_rig_preset(&rig, preset, &err)) {
    fprintf(stderr, "%s\n", err.msg);
    return 1;
  }
  const int n_lv = btf_rig_n_lv(&rig), c = rig.rank_c, d = rig.dims_d, nt = count - 1;
  btf_wlra_result_t *res = calloc(nt, sizeof *res);
  const float **U = calloc(nt, sizeof *U), **S = calloc(nt, sizeof *S);
  int *cs = calloc(nt, sizeof *cs);
  double t0 = btf_now_s();
  for (int k = 0; k < nt; k++) {
    btf_data_t b;
    memset(&b, 0, sizeof b);
    if (btf_sim_render(&rig, "leather", btf_sim_sample_seed("leather", 1, k), &b, &err)) {
      fprintf(stderr, "%s\n", err.msg);
      return 1;
    }
    btf_wlra_opts_t o;
    btf_wlra_opts_default(&o);
    o.rank = c;
    char cpath[512] = "";
    FILE *cf = NULL;
    if (cache_dir) {
      snprintf(cpath, sizeof cpath, "%s/%s-leather-%d-c%d.bin", cache_dir, preset, k, c);
      cf = fopen(cpath, "rb");
    }
    if (cf) { /* cached basis from an earlier run */
      res[k].c = c;
      res[k].U = btf_alloc(sizeof(float) * (size_t)n_lv * c);
      res[k].sigma = btf_alloc(sizeof(float) * c);
      if (fread(res[k].U, sizeof(float), (size_t)n_lv * c, cf) != (size_t)n_lv * c ||
          fread(res[k].sigma, sizeof(float), c, cf) != (size_t)c ||
          fread(&res[k].objective, sizeof(double), 1, cf) != 1)
        return 1;
      fclose(cf);
    } else {
      if (btf_wlra(b.m, b.n_lv, b.n_tx, &o, &res[k], &err)) {
        fprintf(stderr, "%s\n", err.msg);
        return 1;
      }
      if (cache_dir && (cf = fopen(cpath, "wb"))) {
        fwrite(res[k].U, sizeof(float), (size_t)n_lv * c, cf);
        fwrite(res[k].sigma, sizeof(float), c, cf);
        fwrite(&res[k].objective, sizeof(double), 1, cf);
        fclose(cf);
      }
    }
    printf("leather %2d: rank-%d fit %.4f (%d sweeps, %.1f s), sigma0 %.3g\n", k, c,
           res[k].objective, res[k].iters, res[k].seconds, res[k].sigma[0]);
    U[k] = res[k].U;
    S[k] = res[k].sigma;
    cs[k] = res[k].c;
    btf_data_free(&b);
  }
  btf_data_t test;
  memset(&test, 0, sizeof test);
  btf_sim_render(&rig, "leather", btf_sim_sample_seed("leather", 1, nt), &test, &err);
  {
    btf_wlra_opts_t o;
    btf_wlra_opts_default(&o);
    o.rank = c;
    btf_wlra_result_t r;
    btf_wlra(test.m, test.n_lv, test.n_tx, &o, &r, &err);
    btf_metrics_t m;
    metrics_of(r.U, n_lv, r.c, &test, &m);
    printf("held-out leather %d, its own rank-%d basis: mean_rel %.4f log_rmse %.4f\n", nt, c,
           m.mean_rel, m.log_rmse);
    btf_wlra_result_free(&r);
  }
  float *Uo = malloc(sizeof(float) * (size_t)n_lv * d), *so = malloc(sizeof(float) * d);
  const double pows[3] = {1.0, 0.5, 0.0};
  for (int k = 0; k < 3; k++) {
    if (btf_basis_merge_pow(nt, U, S, cs, n_lv, d, pows[k], Uo, so, &err)) {
      fprintf(stderr, "%s\n", err.msg);
      return 1;
    }
    btf_metrics_t m;
    metrics_of(Uo, n_lv, d, &test, &m);
    printf("merge pow %.1f normalised: d %d, held-out mean_rel %.4f log_rmse %.4f\n", pows[k], d,
           m.mean_rel, m.log_rmse);
  }
  { /* absolute: one concatenated "material" -> no per-material normalisation */
    int T = nt * c;
    float *Uc = malloc(sizeof(float) * (size_t)n_lv * T), *Sc = malloc(sizeof(float) * T);
    for (int k = 0; k < nt; k++)
      for (int a = 0; a < c; a++) {
        Sc[k * c + a] = S[k][a];
        for (int i = 0; i < n_lv; i++) Uc[(size_t)i * T + k * c + a] = U[k][(size_t)i * c + a];
      }
    const float *U1[1] = {Uc}, *S1[1] = {Sc};
    btf_basis_merge(1, U1, S1, &T, n_lv, d, Uo, so, &err);
    btf_metrics_t m;
    metrics_of(Uo, n_lv, d, &test, &m);
    printf("merge absolute sigma:   d %d, held-out mean_rel %.4f log_rmse %.4f\n", d, m.mean_rel,
           m.log_rmse);
    free(Uc);
    free(Sc);
  }
  for (int rn = 0; rn < 2; rn++) {
    if (btf_basis_merge_rows(nt, U, S, cs, n_lv, d, 1.0, rn ? BTF_MERGE_ROWNORM : 0, Uo, so,
                             &err)) {
      fprintf(stderr, "%s\n", err.msg);
      return 1;
    }
    btf_metrics_t m;
    metrics_of(Uo, n_lv, d, &test, &m);
    printf("merge pow 1 %s: d %d, held-out mean_rel %.4f log_rmse %.4f\n",
           rn ? "row-normalised" : "(rows as is) ", d, m.mean_rel, m.log_rmse);
  }
  printf("total %.1f s\n", btf_now_s() - t0);
  for (int k = 0; k < nt; k++) btf_wlra_result_free(&res[k]);
  btf_data_free(&test);
  btf_rig_free(&rig);
  return 0;
}
