/* db.c — database listing, training over a database, shared helpers.
 * Training keeps one material in memory at a time (80 MB at `small`), so a
 * database of any length trains in bounded memory; only the per-material
 * bases (n_lv x c each) are kept for the merge. */
#include "tools/btf-tool.h"

#include <cblas.h>
#include <dirent.h>
#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The database's entries, loaded one at a time. */
static int load_source(void *user, int i, btf_data_t *b, char *name, btf_error_t *err)
{
  const btf_db_t *db = user;
  snprintf(name, BTF_NAME_MAX, "%s", db->name[i]);
  return btf_store_load(db->path[i], b, err);
}

int btf_train_db(const btf_db_t *db, const btf_train_opts_t *o, btf_factor_t *out,
                 double *fit_err, btf_error_t *err)
{
  return btf_train_basis(db->n, load_source, (void *)db, o, out, fit_err, err);
}

int btf_train_logbasis_db(const btf_db_t *db, int d, btf_logbasis_t *out, btf_error_t *err)
{
  btf_data_t *b = calloc(db->n, sizeof *b);
  const float **D = calloc(db->n, sizeof *D);
  int rc = 0, k = 0;
  for (; k < db->n && !rc; k++) {
    rc = btf_store_load(db->path[k], &b[k], err);
    if (rc) break;
    free(btf_inspect_report(&b[k], db->name[k], stderr, NULL));
    D[k] = b[k].m;
    if (k && (b[k].n_lv != b[0].n_lv || b[k].n_tx != b[0].n_tx))
      rc = btf_error_set(err, BTF_EMISMATCH, "%s: size differs from %s", db->name[k],
                         db->name[0]);
  }
  if (!rc) rc = btf_logbasis_train(db->n, D, b[0].n_lv, b[0].n_tx, d, out, err);
  for (int i = 0; i < db->n; i++) btf_data_free(&b[i]);
  free(b);
  free(D);
  return rc;
}

int btf_expand(const float *U, int n_lv, int d, const float *V, int n_tx, float *xh)
{
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_lv, n_tx, d, 1.0f, U, d, V, n_tx,
              0.0f, xh, n_tx);
  return 0;
}

int btf_opt_int(const char *opt, const char *v, long lo, long hi, int *out)
{
  long x;
  if (btf_parse_long(v, lo, hi, &x)) {
    fprintf(stderr, "btf: %s needs a whole number in [%ld, %ld], not '%s'\n", opt, lo, hi,
            v ? v : "");
    return -1;
  }
  *out = (int)x;
  return 0;
}

int btf_opt_u64(const char *opt, const char *v, uint64_t *out)
{
  if (btf_parse_u64(v, out)) {
    fprintf(stderr, "btf: %s needs a non-negative whole number, not '%s'\n", opt, v ? v : "");
    return -1;
  }
  return 0;
}

int btf_opt_double(const char *opt, const char *v, double lo, double hi, double *out)
{
  if (btf_parse_double(v, lo, hi, out)) {
    fprintf(stderr, "btf: %s needs a number in [%g, %g], not '%s'\n", opt, lo, hi, v ? v : "");
    return -1;
  }
  return 0;
}

int btf_opt_weights(const char *v, int *out)
{
  if (!strcmp(v, "auto")) *out = 2;
  else if (!strcmp(v, "robust")) *out = 1;
  else if (!strcmp(v, "data")) *out = 0;
  else {
    fprintf(stderr, "--weights: '%s' is not auto, robust or data\n", v);
    return -1;
  }
  return 0;
}

int btf_opt_choice(const char *opt, const char *v, const char *yes, const char *no, int *out)
{
  if (v && !strcmp(v, yes)) return *out = 1, 0;
  if (v && !strcmp(v, no)) return *out = 0, 0;
  fprintf(stderr, "btf: %s must be %s or %s, not '%s'\n", opt, yes, no, v ? v : "");
  return -1;
}

void btf_print_inspect(FILE *f, const btf_inspect_t *o)
{
  fprintf(f, "inspection: %lld entries: %lld NaN, %lld Inf, %lld negative", o->entries, o->nan,
          o->inf, o->negative);
  if (o->negative && isfinite(o->neg_median_rel))
    fprintf(f, " (|x| / median: median %.3g, max %.3g)", o->neg_median_rel, o->neg_max_rel);
  fprintf(f, ", %lld zero, %lld hot (above %g x the 1e-4 high quantile %.4g)\n", o->zero, o->hot,
          BTF_INSPECT_HOT, o->high);
  fprintf(f, "views:      %d: %d dead, %d off-scale against their neighbours", o->views,
          o->dead_views, o->scaled_views);
  for (int i = 0; i < o->n_flagged; i++)
    fprintf(f, "%s r%02d_c%02d %.3gx", i ? "," : ":", o->flagged[i] / o->n_cam,
            o->flagged[i] % o->n_cam, o->flagged_ratio[i]);
  if (o->worst_view >= 0 && !o->n_flagged)
    fprintf(f, "; furthest: r%02d_c%02d at %.3gx", o->worst_view / o->n_cam,
            o->worst_view % o->n_cam, o->worst_ratio);
  fprintf(f, "\n%s\n", btf_inspect_flawed(o) ? "verdict:    flawed (docs/data.md says what each fit "
                                                  "does with it)"
                                                : "verdict:    clean");
}

void btf_print_metrics(FILE *f, const char *label, const btf_metrics_t *m)
{
  fprintf(f,
          "%s: mean relative error %.4f, log-RMSE %.4f, relative RMSE %.4f, "
          "median relative error %.4f, tone-mapped PSNR %.2f dB\n",
          label, m->mean_rel, m->log_rmse, m->rel_rmse, m->median_rel, m->psnr_tm);
}

int btf_project_metrics(const btf_factor_t *basis, const btf_data_t *B, const btf_data_t *truth,
                        const btf_robust_opts_t *ro_in, btf_metrics_t *m, btf_robust_stats_t *st,
                        int *masked_views, btf_error_t *err)
{
  if (basis->n_lv != B->n_lv)
    return btf_error_set(err, BTF_EMISMATCH, "basis has %d light/view rows, the BTF %d",
                         basis->n_lv, B->n_lv);
  size_t n = (size_t)B->n_lv * B->n_tx;
  if (st) memset(st, 0, sizeof *st);
  if (masked_views) *masked_views = 0;
  float *xh = btf_alloc(n * sizeof(float));
  if (!xh) return btf_error_set(err, BTF_ENOMEM, "projection: out of memory");
  btf_logbasis_t lb;
  int rc = btf_logbasis_from_factor(basis, &lb, err);
  if (rc == 1) {
    rc = btf_logbasis_project(&lb, B->m, B->n_tx, xh, err);
    btf_logbasis_free(&lb);
  } else if (rc == 0) {
    float *V = btf_alloc(sizeof(float) * basis->d * B->n_tx);
    unsigned char *mask = malloc((size_t)B->n_lv);
    btf_inspect_t in;
    btf_error_t ie = {0};
    btf_robust_opts_t ro, def;
    btf_robust_opts_default(&def);
    ro = ro_in ? *ro_in : def;
    const int automatic = !ro_in || ro.rounds < 0; /* NULL: btf project's default, auto */
    if (automatic) ro.rounds = def.rounds;
    /* the weights as training gives them (btf_train_weights) */
    if (mask && ro.rounds > 0 && !btf_inspect_data(B, &in, &ie)) {
      int k = btf_train_weights(B, &in, automatic, &ro, mask);
      if (masked_views) *masked_views = k;
    } else if (!(ro.noise > 0)) {
      ro.noise = btf_data_noise_floor(B);
    }
    rc = V && mask ? btf_project_robust(basis->U, B->n_lv, basis->d, B->m, B->n_tx, &ro, V, st,
                                        err)
                   : btf_error_set(err, BTF_ENOMEM, "projection: out of memory");
    if (!rc) btf_expand(basis->U, B->n_lv, basis->d, V, B->n_tx, xh);
    btf_free(V);
    free(mask);
  }
  if (!rc) rc = btf_metrics_compute(truth ? truth->m : B->m, xh, n, m);
  btf_free(xh);
  return rc;
}

