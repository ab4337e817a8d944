/* cmd-realism.c — `btf realism`: how well the database behaves like real
 * BTFs, as numbers, per class. For each class the last sample is held out;
 * a relative-L2 basis is trained on the rest (per-material rank-c fit error
 * reported) and merged into d columns; the held-out sample is projected onto
 * it, onto the log-SVD baseline trained on the same samples, and onto every
 * other class's basis (a basis should serve its own class best). */
#include "tools/btf-tool.h"

#include <getopt.h>
#include <stdlib.h>
#include <string.h>

#define MAX_CLASSES 16

int cmd_realism(int argc, char **argv)
{
  const char *db_dir = NULL;
  int rank = 0, dims = 0;
  static const struct option opts[] = {{"db", required_argument, 0, 'D'},
                                       {"rank", required_argument, 0, 'c'},
                                       {"dims", required_argument, 0, 'd'},
                                       {"help", no_argument, 0, 'h'},
                                       {0, 0, 0, 0}};
  int ch;
  while ((ch = getopt_long(argc, argv, "D:c:d:h", opts, NULL)) != -1) {
    switch (ch) {
    case 'D': db_dir = optarg; break;
    case 'c': if (btf_opt_int("--rank", optarg, 1, 100000, &rank)) return 2; break;
    case 'd': if (btf_opt_int("--dims", optarg, 1, 1000000, &dims)) return 2; break;
    case 'h':
      printf("usage: btf realism --db DIR [--rank c] [--dims d]\n");
      return 0;
    default: return 2;
    }
  }
  if (!db_dir) {
    fprintf(stderr, "btf realism: --db DIR is required\n");
    return 2;
  }
  btf_error_t err = {0};
  btf_db_t all;
  if (btf_db_list(db_dir, NULL, NULL, &all, &err)) {
    fprintf(stderr, "btf realism: %s\n", err.msg);
    return 1;
  }
  char cls[MAX_CLASSES][64];
  int n_cls = 0;
  for (int i = 0; i < all.n; i++) {
    char c[64];
    btf_db_class_of(all.name[i], c, sizeof c);
    int k;
    for (k = 0; k < n_cls && strcmp(cls[k], c); k++);
    if (k == n_cls && n_cls < MAX_CLASSES) snprintf(cls[n_cls++], 64, "%s", c);
  }
  btf_factor_t basis[MAX_CLASSES];
  char holdout[MAX_CLASSES][256];
  int ok[MAX_CLASSES] = {0}, rc = 0;
  printf("| class | train | c | d | fit error mean (max) | held-out | rel-L2: mean rel | "
         "rel-L2: log-RMSE | log-SVD: mean rel | log-SVD: log-RMSE |\n"
         "|---|---|---|---|---|---|---|---|---|---|\n");
  for (int k = 0; k < n_cls; k++) {
    btf_db_t db;
    if (btf_db_list(db_dir, cls[k], NULL, &db, &err)) continue;
    if (db.n < 2) {
      fprintf(stderr, "btf realism: class %s has one sample; nothing to hold out\n", cls[k]);
      btf_db_free(&db);
      continue;
    }
    snprintf(holdout[k], sizeof holdout[k], "%s", db.path[db.n - 1]);
    char hname[256];
    snprintf(hname, sizeof hname, "%s", db.name[db.n - 1]);
    db.n--; /* train on all but the last */
    int n_train = db.n;
    btf_store_t *s;
    btf_store_open(db.path[0], &s, NULL);
    int c = rank ? rank : btf_store_rig(s)->rank_c, d = dims ? dims : btf_store_rig(s)->dims_d;
    btf_store_discard(s);
    btf_train_opts_t to;
    btf_train_opts_product(&to);
    to.wlra.rank = c;
    to.wlra.progress = 1;
    to.dims = d;
    to.report = stderr;
    double *fit = calloc(db.n, sizeof *fit);
    fprintf(stderr, "btf realism: class %s, %d training samples\n", cls[k], db.n);
    rc = btf_train_db(&db, &to, &basis[k], fit, &err);
    btf_logbasis_t lb;
    btf_factor_t lbf;
    int rc2 = rc ? rc : btf_train_logbasis_db(&db, basis[k].d, &lb, &err);
    if (!rc2) {
      rc2 = btf_logbasis_to_factor(&lb, db.path[0], &lbf, &err);
      btf_logbasis_free(&lb);
    }
    db.n++;
    btf_db_free(&db);
    if (rc || rc2) {
      fprintf(stderr, "btf realism: %s: %s\n", cls[k], err.msg);
      free(fit);
      rc = 1;
      break;
    }
    ok[k] = 1;
    double fm = 0, fx = 0;
    for (int i = 0; i < n_train; i++) {
      fm += fit[i] / n_train;
      if (fit[i] > fx) fx = fit[i];
    }
    free(fit);
    btf_data_t h;
    btf_metrics_t mr = {0}, ml = {0};
    if (btf_store_load(holdout[k], &h, &err) || btf_project_metrics(&basis[k], &h, NULL, NULL, &mr, NULL, NULL, &err) ||
        btf_project_metrics(&lbf, &h, NULL, NULL, &ml, NULL, NULL, &err)) {
      fprintf(stderr, "btf realism: %s\n", err.msg);
      rc = 1;
    }
    btf_data_free(&h);
    btf_factor_free(&lbf);
    printf("| %s | %d | %d | %d | %.4f (%.4f) | %s | %.4f | %.4f | %.4f | %.4f |\n", cls[k],
           n_train, c, basis[k].d, fm, fx, hname, mr.mean_rel, mr.log_rmse, ml.mean_rel,
           ml.log_rmse);
    fflush(stdout);
    if (rc) break;
  }
  if (!rc && n_cls > 1) {
    printf("\nHeld-out sample projected onto each class's basis (mean relative error):\n\n"
           "| held-out \\ basis |");
    for (int b = 0; b < n_cls; b++) printf(" %s |", cls[b]);
    printf("\n|---|");
    for (int b = 0; b < n_cls; b++) printf("---|");
    printf("\n");
    for (int k = 0; k < n_cls && !rc; k++) {
      if (!ok[k]) continue;
      btf_data_t h;
      if (btf_store_load(holdout[k], &h, &err)) { rc = 1; break; }
      printf("| %s |", h.name);
      for (int b = 0; b < n_cls; b++) {
        btf_metrics_t m;
        if (ok[b] && !btf_project_metrics(&basis[b], &h, NULL, NULL, &m, NULL, NULL, &err))
          printf(" %.4f |", m.mean_rel);
        else
          printf(" - |");
      }
      printf("\n");
      btf_data_free(&h);
    }
  }
  for (int k = 0; k < n_cls; k++)
    if (ok[k]) btf_factor_free(&basis[k]);
  btf_db_free(&all);
  return rc ? 1 : 0;
}
