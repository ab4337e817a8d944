/* cmd-project.c — `btf project`: the best a basis can do for a BTF.
 * A relative-L2 basis is fitted per texel column in the weighted metric it
 * was trained for; a log-SVD basis in log space, as its authors do. */
#include "tools/btf-tool.h"

#include <getopt.h>
#include <stdlib.h>

int cmd_project(int argc, char **argv)
{
  const char *basis = NULL, *btf = NULL, *truth = NULL;
  int json = 0, weights = 2;
  double noise = 0;
  static const struct option opts[] = {{"basis", required_argument, 0, 'b'},
                                       {"btf", required_argument, 0, 'B'},
                                       {"json", no_argument, 0, 'j'},
                                       {"weights", required_argument, 0, 'w'},
                                       {"truth", required_argument, 0, 't'},
                                       {"noise-floor", required_argument, 0, 'n'},
                                       {"help", no_argument, 0, 'h'},
                                       {0, 0, 0, 0}};
  int ch;
  while ((ch = getopt_long(argc, argv, "b:B:jw:t:n:h", opts, NULL)) != -1) {
    switch (ch) {
    case 'b': basis = optarg; break;
    case 'B': btf = optarg; break;
    case 'j': json = 1; break;
    case 't': truth = optarg; break;
    case 'n': if (btf_opt_double("--noise-floor", optarg, 0, 1e30, &noise)) return 2; break;
    case 'w': if (btf_opt_weights(optarg, &weights)) return 2; break;
    case 'h':
      printf("usage: btf project --basis basis.exr --btf NAME.btf.d [--weights auto|robust|data]\n"
             "                   [--noise-floor X] [--truth CLEAN.btf.d] [--json]\n"
             "Prints the held-out projection error: mean relative error, log-RMSE,\n"
             "relative RMSE, median relative error and tone-mapped PSNR, all against\n"
             "the BTF as stored. A relative-L2 basis is fitted under the weight model\n"
             "for measured data (docs/data.md) where the BTF is measured (imported) or\n"
             "its inspection finds it flawed (auto; robust: always), and what it\n"
             "rejected is printed; data fits every\n"
             "finite entry with the plain weights 1/max(x, eps) (the minimiser of the\n"
             "mean relative error on clean data). --truth scores the\n"
             "projection of a flawed BTF against its clean truth instead (a non-finite\n"
             "truth entry is skipped). --noise-floor: the data's noise in its units (the\n"
             "camera's read noise after the merge) [estimated from the darkest entries,\n"
             "at least 1e-3 x the median].\n");
      return 0;
    default: return 2;
    }
  }
  if (!basis || !btf) {
    fprintf(stderr, "btf project: --basis and --btf are required\n");
    return 2;
  }
  btf_error_t err = {0};
  btf_factor_t f;
  btf_data_t b;
  if (btf_factor_read(basis, &f, &err)) {
    fprintf(stderr, "btf project: %s\n", err.msg);
    return 1;
  }
  if (btf_store_load(btf, &b, &err)) {
    fprintf(stderr, "btf project: %s\n", err.msg);
    btf_factor_free(&f);
    return 1;
  }
  btf_data_t tb = {0};
  if (truth && btf_store_load(truth, &tb, &err)) {
    fprintf(stderr, "btf project: --truth: %s\n", err.msg);
    btf_data_free(&b);
    btf_factor_free(&f);
    return 1;
  }
  if (truth && (!btf_rig_equal(&tb.rig, &b.rig) || tb.n_tx != b.n_tx)) {
    fprintf(stderr, "btf project: --truth %s has another rig geometry than %s\n", truth, btf);
    btf_data_free(&tb);
    btf_data_free(&b);
    btf_factor_free(&f);
    return 1;
  }
  btf_metrics_t m;
  btf_robust_stats_t rs;
  int masked_views = 0;
  double t0 = btf_now_s();
  btf_robust_opts_t ro;
  btf_robust_opts_default(&ro);
  if (weights == 0) ro.rounds = 0;
  if (weights == 2) ro.rounds = -1; /* auto */
  ro.noise = noise;
  int rc = btf_project_metrics(&f, &b, truth ? &tb : NULL, &ro, &m, &rs, &masked_views, &err);
  btf_data_free(&tb);
  if (rc) {
    fprintf(stderr, "btf project: %s\n", err.msg[0] ? err.msg : btf_strerror(rc));
  } else if (json) {
    json_t *w = rs.n ? btf_robust_json(&rs, masked_views) : json_null();
    char *wt = json_dumps(w, JSON_COMPACT | JSON_ENCODE_ANY);
    json_decref(w);
    printf("{\"btf\":\"%s\",\"d\":%d,\"mean_rel\":%.6g,\"log_rmse\":%.6g,\"rel_rmse\":%.6g,"
           "\"median_rel\":%.6g,\"psnr_tm\":%.6g,\"weights\":%s}\n",
           b.name, f.d, m.mean_rel, m.log_rmse, m.rel_rmse, m.median_rel, m.psnr_tm,
           wt ? wt : "null");
    free(wt);
  } else {
    char label[256];
    snprintf(label, sizeof label, "%s onto %s (d = %d)", b.name, basis, f.d);
    btf_print_metrics(stdout, label, &m);
    if (rs.n) btf_print_robust(stdout, b.name, &rs, masked_views);
    fprintf(stderr, "btf project: %.2f s\n", btf_now_s() - t0);
  }
  btf_data_free(&b);
  btf_factor_free(&f);
  return rc ? 1 : 0;
}
