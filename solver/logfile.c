/* logfile.c — the log models in the factorised file (DESIGN §3): a log-SVD
 * basis (logbasis.c) and a log-model result (btf reconstruct --log-basis)
 * travel as a factorised EXR whose JSON meta carries what U and V alone do
 * not: the per-row reference, eps, the cap and, for a result, which columns
 * are the log model and which the rank-r shrink (solver.h has the expansion
 * rule). Here, beside the models, so that every layer that reads a result
 * (tools/, and btfd's solver thread) reads it the same way. */
#include "solver.h"

#include <cblas.h>
#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

int btf_logbasis_to_factor(const btf_logbasis_t *lb, const char *rig_from, btf_factor_t *f,
                           btf_error_t *err)
{
  btf_store_t *s;
  int rc = btf_store_open(rig_from, &s, err);
  if (rc) return rc;
  rc = btf_logbasis_to_factor_rig(lb, btf_store_rig(s), f, err);
  btf_store_discard(s);
  return rc;
}

int btf_logbasis_to_factor_rig(const btf_logbasis_t *lb, const btf_rig_t *rig, btf_factor_t *f,
                               btf_error_t *err)
{
  int rc = btf_factor_alloc(f, rig, lb->d, 0);
  if (rc) return btf_error_set(err, rc, "log basis: out of memory");
  memcpy(f->U, lb->U, sizeof(float) * lb->n_lv * lb->d);
  memcpy(f->sigma, lb->sigma, sizeof(float) * lb->d);
  json_t *ref = json_array();
  for (int i = 0; i < lb->n_lv; i++) json_array_append_new(ref, json_real(lb->ref[i]));
  json_t *meta = json_pack("{s:s,s:f,s:o,s:f,s:f,s:f,s:f}", "kind", "log-svd", "log_eps",
                           lb->eps, "log_ref", ref, "log_columns", lb->n_cols, "log_train_max",
                           lb->train_max, "log_tail_ms", lb->tail_ms, "log_loo_ms", lb->loo_ms);
  f->meta_json = json_dumps(meta, JSON_COMPACT | JSON_REAL_PRECISION(9));
  json_decref(meta);
  if (!f->meta_json) {
    btf_factor_free(f);
    return btf_error_set(err, BTF_ENOMEM, "log basis: out of memory for the meta");
  }
  return 0;
}

int btf_logbasis_from_factor(const btf_factor_t *f, btf_logbasis_t *lb, btf_error_t *err)
{
  memset(lb, 0, sizeof *lb);
  if (!f->meta_json) return 0;
  json_t *meta = json_loads(f->meta_json, 0, NULL);
  const char *kind = NULL;
  json_t *ref = NULL;
  double eps = 0;
  if (!meta || json_unpack(meta, "{s:s}", "kind", &kind) || strcmp(kind, "log-svd")) {
    json_decref(meta);
    return 0;
  }
  if (json_unpack(meta, "{s:F,s:o}", "log_eps", &eps, "log_ref", &ref) || !json_is_array(ref) ||
      (int)json_array_size(ref) != f->n_lv) {
    json_decref(meta);
    return btf_error_set(err, BTF_EFORMAT, "log basis: meta lacks log_eps or an n_lv log_ref");
  }
  lb->n_lv = f->n_lv;
  lb->d = f->d;
  lb->eps = eps;
  /* bases written before these were recorded read 0: unknown */
  json_t *nc = json_object_get(meta, "log_columns"), *tm = json_object_get(meta, "log_train_max");
  lb->n_cols = json_is_number(nc) && json_number_value(nc) > 0 ? json_number_value(nc) : 0;
  lb->train_max = json_is_number(tm) && json_number_value(tm) > 0 ? json_number_value(tm) : 0;
  json_t *tl = json_object_get(meta, "log_tail_ms");
  lb->tail_ms = json_is_number(tl) && json_number_value(tl) > 0 ? json_number_value(tl) : 0;
  json_t *lo = json_object_get(meta, "log_loo_ms");
  lb->loo_ms = json_is_number(lo) && json_number_value(lo) > 0 ? json_number_value(lo) : 0;
  lb->U = malloc(sizeof(float) * f->n_lv * f->d);
  lb->sigma = malloc(sizeof(float) * f->d);
  lb->ref = malloc(sizeof(float) * f->n_lv);
  memcpy(lb->U, f->U, sizeof(float) * f->n_lv * f->d);
  memcpy(lb->sigma, f->sigma, sizeof(float) * f->d);
  for (int i = 0; i < f->n_lv; i++) {
    json_t *v = json_array_get(ref, i);
    if (!json_is_number(v) || !(json_number_value(v) >= 0)) {
      json_decref(meta);
      btf_logbasis_free(lb);
      return btf_error_set(err, BTF_EFORMAT, "log basis: log_ref[%d] is not a number >= 0", i);
    }
    lb->ref[i] = (float)json_number_value(v);
  }
  json_decref(meta);
  return 1;
}

int btf_logbasis_load(const char *path, const btf_rig_t *rig, btf_logbasis_t *lb,
                      btf_error_t *err)
{
  btf_factor_t f = {0};
  memset(lb, 0, sizeof *lb);
  int rc = btf_factor_read(path, &f, err);
  if (rc) return rc;
  if (!btf_rig_equal(&f.rig, rig))
    rc = btf_error_set(err, BTF_EMISMATCH, "%s: the log basis is for rig \"%s\", not \"%s\"",
                       path, f.rig.name, rig->name);
  int is_log = rc ? 0 : btf_logbasis_from_factor(&f, lb, err);
  if (!rc && is_log < 0)
    rc = is_log;
  else if (!rc && !is_log)
    rc = btf_error_set(err, BTF_EINVAL, "%s is not a log-SVD basis (train one with `btf train "
                       "--method logsvd`)", path);
  else if (!rc && (!(lb->n_cols > 0) || !(lb->train_max > 0)))
    rc = btf_error_set(err, BTF_EINVAL, "log basis %s does not record its training column count "
                       "and brightest entry (the prior's spread and the cap); train it again "
                       "with `btf train --method logsvd`", path);
  btf_factor_free(&f);
  if (rc) btf_logbasis_free(lb);
  return rc;
}

int btf_logresult_from_factor(const btf_factor_t *f, btf_logresult_t *lr, btf_error_t *err)
{
  memset(lr, 0, sizeof *lr);
  if (!f->meta_json) return 0;
  json_t *meta = json_loads(f->meta_json, 0, NULL), *ref = NULL;
  const char *kind = NULL;
  if (!meta || json_unpack(meta, "{s:s}", "kind", &kind) || strcmp(kind, "log-svd result")) {
    json_decref(meta);
    return 0;
  }
  double eps = 0, cap = 0;
  int dm = 0;
  if (json_unpack(meta, "{s:F,s:F,s:i,s:o}", "log_eps", &eps, "log_cap", &cap, "log_d", &dm,
                  "log_ref", &ref) ||
      !json_is_array(ref) || (int)json_array_size(ref) != f->n_lv || !(eps > 0) ||
      !(cap > 0) || dm < 1 || dm > f->d || !f->V) {
    json_decref(meta);
    return btf_error_set(err, BTF_EFORMAT, "log-model result: meta lacks log_eps > 0, log_cap "
                         "> 0, log_d in 1..d, an n_lv log_ref, or the coefficients");
  }
  lr->ref = malloc(sizeof(float) * f->n_lv);
  if (!lr->ref) {
    json_decref(meta);
    return btf_error_set(err, BTF_ENOMEM, "log-model result: out of memory");
  }
  for (int i = 0; i < f->n_lv; i++) {
    json_t *v = json_array_get(ref, i);
    if (!json_is_number(v) || !(json_number_value(v) >= 0)) {
      json_decref(meta);
      btf_logresult_free(lr);
      return btf_error_set(err, BTF_EFORMAT, "log-model result: log_ref[%d] is not a number >= 0",
                           i);
    }
    lr->ref[i] = (float)json_number_value(v);
  }
  lr->d_model = dm;
  lr->eps = eps;
  lr->cap = cap;
  json_decref(meta);
  return 1;
}

void btf_logresult_free(btf_logresult_t *lr)
{
  free(lr->ref);
  memset(lr, 0, sizeof *lr);
}

int btf_logresult_rows(const btf_factor_t *f, const btf_logresult_t *lr, int lv0, int n,
                       float *out, btf_error_t *err)
{
  const int D = f->d, dm = lr->d_model, nt = f->n_tx;
  float *s2 = D > dm ? malloc(sizeof(float) * (size_t)n * nt) : NULL;
  if (D > dm && !s2) return btf_error_set(err, BTF_ENOMEM, "log-model result: out of memory");
  const float *U = f->U + (size_t)lv0 * D;
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n, nt, dm, 1.f, U, D, f->V, nt, 0.f,
              out, nt);
  if (s2)
    cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n, nt, D - dm, 1.f, U + dm, D,
                f->V + (size_t)dm * nt, nt, 0.f, s2, nt);
  for (int i = 0; i < n; i++) {
    double rf = (double)lr->ref[lv0 + i] + lr->eps, lo = log(lr->eps / rf);
    double hi = log((lr->cap + lr->eps) / rf);
    for (int j = 0; j < nt; j++) {
      size_t e = (size_t)i * nt + j;
      double v = out[e];
      v = v < lo ? lo : v > hi ? hi : v; /* NaN stays NaN: it is drawn and scored as such */
      if (s2 && s2[e] < 0) v += s2[e];
      double x = exp(v) * rf - lr->eps;
      out[e] = (float)(isnan(x) || x > 0 ? x : 0);
    }
  }
  free(s2);
  return 0;
}

