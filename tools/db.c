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

static int cmp_str(const void *a, const void *b)
{
  return strcmp(*(char *const *)a, *(char *const *)b);
}

void btf_db_class_of(const char *name, char *buf, size_t n)
{
  snprintf(buf, n, "%s", name);
  char *dash = strrchr(buf, '-');
  if (dash) *dash = 0;
}

int btf_db_list(const char *dir, const char *cls, const char *const *exclude, btf_db_t *db,
                btf_error_t *err)
{
  memset(db, 0, sizeof *db);
  DIR *d = opendir(dir);
  if (!d) return btf_error_set(err, -errno, "database %s: %s", dir, strerror(errno));
  char **names = NULL;
  int n = 0, cap = 0;
  struct dirent *e;
  while ((e = readdir(d))) {
    size_t len = strlen(e->d_name);
    if (len <= 6 || strcmp(e->d_name + len - 6, ".btf.d")) continue;
    char name[256], klass[256], json[4096];
    snprintf(name, sizeof name, "%.*s", (int)(len - 6), e->d_name);
    btf_db_class_of(name, klass, sizeof klass);
    if (cls && strcmp(cls, klass)) continue;
    int skip = 0;
    for (int i = 0; exclude && exclude[i]; i++)
      if (!strcmp(exclude[i], name)) skip = 1;
    snprintf(json, sizeof json, "%s/%s/btf.json", dir, e->d_name);
    if (skip) continue;
    if (!btf_path_exists(json)) {
      BTF_WARN("db", "%s/%s is incomplete (no btf.json): skipped", dir, e->d_name);
      continue;
    }
    if (n == cap) {
      cap = cap ? 2 * cap : 16;
      names = realloc(names, cap * sizeof *names);
    }
    names[n++] = strdup(name);
  }
  closedir(d);
  if (!n) {
    free(names);
    return btf_error_set(err, BTF_ENOTFOUND, "database %s: no %s entries", dir,
                         cls ? cls : "complete");
  }
  qsort(names, n, sizeof *names, cmp_str);
  db->n = n;
  db->name = names;
  db->path = calloc(n, sizeof *db->path);
  for (int i = 0; i < n; i++) {
    size_t l = strlen(dir) + strlen(names[i]) + 16;
    db->path[i] = malloc(l);
    snprintf(db->path[i], l, "%s/%s.btf.d", dir, names[i]);
  }
  return 0;
}

void btf_db_free(btf_db_t *db)
{
  for (int i = 0; i < db->n; i++) {
    free(db->name[i]);
    free(db->path[i]);
  }
  free(db->name);
  free(db->path);
  memset(db, 0, sizeof *db);
}

char *btf_db_inspect(const btf_data_t *b, const char *who, FILE *report, btf_inspect_t *out)
{
  btf_inspect_t in;
  btf_error_t e = {0};
  if (out) memset(out, 0, sizeof *out);
  if (!report) report = stderr;
  if (btf_inspect_data(b, &in, &e)) {
    fprintf(report, "  %s: inspection failed: %s\n", who, e.msg);
    return NULL;
  }
  if (out) *out = in;
  if (!btf_inspect_flawed(&in)) {
    fprintf(report, "  %s: inspection: clean\n", who);
  } else {
    /* said in full: the reader must see what the fit was given
     * (docs/data.md says what it does with each flaw) */
    fprintf(report, "  %s: inspection: %lld NaN, %lld Inf, %lld negative, %lld hot entries; "
            "%d dead and %d off-scale views of %d\n", who, in.nan, in.inf, in.negative, in.hot,
            in.dead_views, in.scaled_views, in.views);
    BTF_WARN("train", "%s is flawed: %lld non-finite, %lld negative, %lld hot entries, %d dead "
             "and %d off-scale views (btf info on it names them)", who, in.nan + in.inf,
             in.negative, in.hot, in.dead_views, in.scaled_views);
  }
  return btf_inspect_json(&in);
}

static void add_inspection(json_t *mat, const btf_data_t *b, const char *who, FILE *report,
                           btf_inspect_t *in)
{
  char *t = btf_db_inspect(b, who, report, in);
  json_t *j = t ? json_loads(t, 0, NULL) : NULL;
  free(t);
  if (j) json_object_set_new(mat, "inspection", j);
}

void btf_train_opts_product(btf_train_opts_t *o)
{
  memset(o, 0, sizeof *o);
  btf_wlra_opts_product(&o->wlra);
  o->weights_auto = 1;
}

/* A measured BTF (btf import's provenance names its importer), as opposed
 * to one btf synth rendered: clean by construction. */
static int btf_data_measured(const btf_data_t *b)
{
  json_t *j = b->provenance_json ? json_loads(b->provenance_json, 0, NULL) : NULL;
  const int m = j && json_is_string(json_object_get(j, "importer"));
  json_decref(j);
  return m;
}

/* The weight model for one BTF, as training and projection both apply it:
 * auto leaves a synthetic BTF its inspection finds clean to the plain
 * weights (rounds 0). A measured one always gets the model: its flaws
 * include some no inspection sees (a misregistered view: projected 0.0511
 * against 0.0916 plain in import-dirty's sets), and on a clean measured
 * set the model costs nothing (0.02496 against 0.02504; trained, 0.0247
 * against 0.0250). A flawed one (or any, when not auto) gets the inspection's flagged
 * views as a row mask (mask: n_lv bytes) and its hot threshold. The floor
 * is the BTF's own (provenance noise_floor) unless ro has one. Returns the
 * number of views masked. */
static int weights_for(const btf_data_t *b, const btf_inspect_t *in, int automatic,
                       btf_robust_opts_t *ro, unsigned char *mask)
{
  if (!(ro->noise > 0)) ro->noise = btf_data_noise_floor(b);
  if (automatic && !btf_inspect_flawed(in) && !btf_data_measured(b)) ro->rounds = 0;
  return ro->rounds > 0 && mask ? btf_robust_from_inspection(ro, in, &b->rig, mask) : 0;
}

int btf_train_db(const btf_db_t *db, const btf_train_opts_t *o, btf_factor_t *out,
                 double *fit_err, btf_error_t *err)
{
  int rc = 0, n = db->n;
  float **U = calloc(n, sizeof *U), **S = calloc(n, sizeof *S);
  int *c = calloc(n, sizeof *c);
  unsigned char **masks = calloc(n, sizeof *masks); /* views each fit left out */
  btf_rig_t rig = {0};
  json_t *mats = json_array();
  int n_lv = 0;
  memset(out, 0, sizeof *out);
  for (int i = 0; i < n && !rc; i++) {
    btf_data_t b;
    rc = btf_store_load(db->path[i], &b, err);
    if (rc) break;
    if (i == 0) {
      btf_rig_copy(&rig, &b.rig);
      n_lv = b.n_lv;
    } else if (!btf_rig_equal(&rig, &b.rig)) {
      rc = btf_error_set(err, BTF_EMISMATCH, "%s: rig geometry differs from %s", db->name[i],
                         db->name[0]);
      btf_data_free(&b);
      break;
    }
    json_t *mat = json_pack("{s:s}", "name", db->name[i]);
    btf_inspect_t in;
    memset(&in, 0, sizeof in);
    if (mat) add_inspection(mat, &b, db->name[i], o->report, &in);
    btf_wlra_opts_t wo = o->wlra;
    unsigned char *rmask = masks ? malloc((size_t)b.n_lv) : NULL;
    int n_masked_views = weights_for(&b, &in, o->weights_auto, &wo.robust, rmask);
    if (n_masked_views) { /* kept for the merge, which fills those rows */
      masks[i] = rmask;
      rmask = NULL;
    }
    FILE *trace = NULL;
    if (o->trace_dir) {
      char p[4096];
      snprintf(p, sizeof p, "%s/%s.csv", o->trace_dir, db->name[i]);
      trace = fopen(p, "w");
      wo.trace_csv = trace;
    }
    btf_wlra_result_t r;
    double t0 = btf_now_s();
    rc = btf_wlra(b.m, b.n_lv, b.n_tx, &wo, &r, err);
    free(rmask);
    if (trace) fclose(trace);
    btf_data_free(&b);
    if (rc) {
      json_decref(mat);
      break;
    }
    U[i] = r.U;
    S[i] = r.sigma;
    c[i] = r.c;
    r.U = r.sigma = NULL;
    if (fit_err) fit_err[i] = r.objective;
    if (o->report)
      fprintf(o->report, "  %-14s rank %d: fit error (mean relative) %.4f, %d sweeps, %.1f s\n",
              db->name[i], r.c, r.objective, r.iters, btf_now_s() - t0);
    const btf_robust_stats_t *rs = &r.robust;
    if (wo.robust.rounds > 0 && o->report)
      btf_print_robust(o->report, db->name[i], rs, n_masked_views);
    if (mat) {
      if (wo.robust.rounds > 0)
        json_object_set_new(mat, "weights", btf_robust_json(rs, n_masked_views));
      json_object_set_new(mat, "rank", json_integer(r.c));
      json_object_set_new(mat, "fit_mean_rel", json_real(r.objective));
      json_object_set_new(mat, "sweeps", json_integer(r.iters));
      json_array_append_new(mats, mat);
    }
    btf_wlra_result_free(&r);
  }
  if (!rc) {
    int total = 0;
    for (int i = 0; i < n; i++) total += c[i];
    int d = o->dims < total ? o->dims : total;
    if (d < o->dims)
      BTF_WARN("train", "only %d basis columns in all; merged basis has d = %d, not %d", total,
               d, o->dims);
    rc = btf_factor_alloc(out, &rig, d, 0);
    if (!rc)
      rc = btf_basis_merge_masked(n, (const float *const *)U, (const float *const *)S, c, n_lv,
                                  d, (const unsigned char *const *)masks, out->U, out->sigma,
                                  err);
    if (!rc) {
      json_t *meta = json_pack("{s:s,s:s,s:s,s:i,s:i,s:o}", "kind", "relative-l2", "method",
                               o->wlra.method == BTF_WLRA_REFERENCE ? "reference" : "fast",
                               "weights", o->wlra.robust.rounds <= 0 ? "data"
                                          : o->weights_auto         ? "auto"
                                                                    : "robust",
                               "rank", o->wlra.rank, "dims", d, "materials", mats);
      mats = NULL;
      out->meta_json = json_dumps(meta, JSON_COMPACT);
      json_decref(meta);
    } else {
      btf_factor_free(out);
    }
  }
  json_decref(mats);
  for (int i = 0; i < n; i++) {
    free(U[i]);
    free(S[i]);
    if (masks) free(masks[i]);
  }
  free(U);
  free(S);
  free(c);
  free(masks);
  btf_rig_free(&rig);
  return rc;
}

int btf_train_logbasis_db(const btf_db_t *db, int d, btf_logbasis_t *out, btf_error_t *err)
{
  btf_data_t *b = calloc(db->n, sizeof *b);
  const float **D = calloc(db->n, sizeof *D);
  int rc = 0, k = 0;
  for (; k < db->n && !rc; k++) {
    rc = btf_store_load(db->path[k], &b[k], err);
    if (rc) break;
    free(btf_db_inspect(&b[k], db->name[k], NULL, NULL));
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
  char *end;
  errno = 0;
  long x = strtol(v ? v : "", &end, 10);
  if (!v || errno || end == v || *end || x < lo || x > hi) {
    fprintf(stderr, "btf: %s needs a whole number in [%ld, %ld], not '%s'\n", opt, lo, hi,
            v ? v : "");
    return -1;
  }
  *out = (int)x;
  return 0;
}

int btf_opt_u64(const char *opt, const char *v, uint64_t *out)
{
  char *end;
  errno = 0;
  unsigned long long x = strtoull(v ? v : "", &end, 0);
  if (!v || errno || end == v || *end || *v == '-') {
    fprintf(stderr, "btf: %s needs a non-negative whole number, not '%s'\n", opt, v ? v : "");
    return -1;
  }
  *out = x;
  return 0;
}

int btf_opt_double(const char *opt, const char *v, double lo, double hi, double *out)
{
  char *end;
  errno = 0;
  double x = strtod(v ? v : "", &end);
  if (!v || errno || end == v || *end || !(x >= lo && x <= hi)) {
    fprintf(stderr, "btf: %s needs a number in [%g, %g], not '%s'\n", opt, lo, hi, v ? v : "");
    return -1;
  }
  *out = x;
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
    /* the weights as training gives them (weights_for) */
    if (mask && ro.rounds > 0 && !btf_inspect_data(B, &in, &ie)) {
      int k = weights_for(B, &in, automatic, &ro, mask);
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

double btf_data_noise_floor(const btf_data_t *b)
{
  json_t *j = b->provenance_json ? json_loads(b->provenance_json, 0, NULL) : NULL;
  double v = j ? json_number_value(json_object_get(j, "noise_floor")) : 0;
  json_decref(j);
  return v > 0 && isfinite(v) ? v : 0;
}

void btf_print_robust(FILE *f, const char *who, const btf_robust_stats_t *s, int masked_views)
{
  fprintf(f, "  %s: weights: %zu of %zu entries rejected (%zu hot), %zu down-weighted, %zu "
          "non-finite masked, %d flagged views (%zu entries) left out; noise floor %.3g, "
          "cut %.2f\n", who, s->rejected, s->n, s->hot, s->downweighted, s->nonfinite,
          masked_views, s->masked_rows, s->phi, s->cut);
}

json_t *btf_robust_json(const btf_robust_stats_t *s, int masked_views)
{
  return json_pack("{s:I,s:I,s:I,s:I,s:I,s:i,s:I,s:f,s:f}", "entries", (json_int_t)s->n,
                   "rejected", (json_int_t)s->rejected, "hot", (json_int_t)s->hot, "nonfinite",
                   (json_int_t)s->nonfinite, "downweighted", (json_int_t)s->downweighted,
                   "masked_views", masked_views, "masked_entries", (json_int_t)s->masked_rows,
                   "noise_floor", s->phi, "cut", s->cut);
}

int btf_score_stored(const btf_factor_t *f, const char *truth, btf_metrics_t *m,
                     int *median_stride, btf_error_t *err)
{
  if (!f->V)
    return btf_error_set(err, BTF_EINVAL, "a bare basis, not a result (no coefficients part)");
  btf_store_t *st = NULL;
  btf_logresult_t lr;
  int is_log = btf_logresult_from_factor(f, &lr, err);
  if (is_log < 0) return is_log;
  int rc = btf_store_open(truth, &st, err);
  if (rc) {
    btf_logresult_free(&lr);
    return rc;
  }
  const btf_rig_t *rig = btf_store_rig(st);
  if (!btf_rig_equal(rig, &f->rig) || f->n_tx != btf_rig_n_tx(rig)) {
    btf_store_close(st, NULL);
    btf_logresult_free(&lr);
    return btf_error_set(err, BTF_EMISMATCH, "%s has another rig geometry than the result", truth);
  }
  int nl = rig->n_led, ntx = f->n_tx, nview = btf_rig_n_view(rig);
  size_t vsz = (size_t)nl * ntx;
  int stride = 1;
  while ((size_t)(nview / stride) * vsz > ((size_t)1 << 26))
    stride++;
  size_t ns = (size_t)((nview + stride - 1) / stride) * vsz, k = 0;
  float *samp = malloc(ns * sizeof(float)), *blk = malloc(vsz * sizeof(float)),
        *hat = malloc(vsz * sizeof(float));
  btf_metrics_acc_t *acc = NULL;
  if (!samp || !blk || !hat) {
    rc = btf_error_set(err, BTF_ENOMEM, "out of memory scoring against %s", truth);
    goto out;
  }
  for (int v = 0; v < nview && !rc; v += stride, k += vsz)
    rc = btf_store_read_view(st, v / rig->n_cam, v % rig->n_cam, samp + k, err);
  if (rc) goto out;
  /* btf_median_f copies, so samp still holds the views in order: with
   * stride 1 it is the whole truth and nothing is read twice. */
  if (!(acc = btf_metrics_acc_new(btf_median_f(samp, k)))) {
    rc = btf_error_set(err, BTF_ENOMEM, "out of memory scoring against %s", truth);
    goto out;
  }
  for (int v = 0; v < nview; v++) {
    int rot = v / rig->n_cam, cam = v % rig->n_cam;
    const float *x = samp + (size_t)v * vsz;
    if (stride > 1) {
      if ((rc = btf_store_read_view(st, rot, cam, blk, err))) goto out;
      x = blk;
    }
    const int lv0 = btf_rig_lv(rig, rot, cam, 0);
    if (is_log) {
      if ((rc = btf_logresult_rows(f, &lr, lv0, nl, hat, err))) goto out;
    } else {
      cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, nl, ntx, f->d, 1.0f,
                  f->U + (size_t)lv0 * f->d, f->d, f->V, ntx, 0.0f, hat, ntx);
    }
    btf_metrics_acc_add(acc, x, hat, vsz);
  }
  btf_metrics_acc_finish(acc, m);
  acc = NULL;
  if (median_stride) *median_stride = stride;
out:
  if (acc) {
    btf_metrics_t dummy;
    btf_metrics_acc_finish(acc, &dummy);
  }
  free(samp);
  free(blk);
  free(hat);
  btf_store_close(st, NULL);
  btf_logresult_free(&lr);
  return rc;
}
