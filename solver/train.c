/* train.c — the one basis training (train.h): per material, the inspection,
 * the weight model's decision and the WLRA; then the masked merge. */
#include "solver/train.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

void btf_train_opts_product(btf_train_opts_t *o)
{
  memset(o, 0, sizeof *o);
  btf_wlra_opts_product(&o->wlra);
  /* NaN and Inf are masked and counted (the inspection's and the weights'
   * counts say how many), never a refused training or a silent drop */
  o->wlra.mask_nonfinite = 1;
  o->weights_auto = 1;
}

/* Measured data always gets the model: its flaws include some no inspection
 * sees (a misregistered view: projected 0.0511 against 0.0916 plain in
 * import-dirty's sets), and on a clean measured set the model costs nothing
 * (0.02496 against 0.02504; trained, 0.0247 against 0.0250). */
int btf_train_weights(const btf_data_t *b, const btf_inspect_t *in, int automatic,
                      btf_robust_opts_t *ro, unsigned char *mask)
{
  if (!(ro->noise > 0)) ro->noise = btf_data_noise_floor(b);
  if (automatic && !btf_inspect_flawed(in) && !btf_data_measured(b)) ro->rounds = 0;
  return ro->rounds > 0 && mask ? btf_robust_from_inspection(ro, in, &b->rig, mask) : 0;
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

/* One material: its inspection, weights and fit, recorded in mat. Takes
 * *rmask when the fit left views out (the merge fills those rows). */
static int train_one(btf_data_t *b, const char *name, const btf_train_opts_t *o, json_t *mat,
                     btf_wlra_result_t *r, unsigned char **rmask, btf_error_t *err)
{
  btf_inspect_t in;
  memset(&in, 0, sizeof in);
  char *it = btf_inspect_report(b, name, o->report, &in);
  json_t *ij = it ? json_loads(it, 0, NULL) : NULL;
  free(it);
  if (ij) json_object_set_new(mat, "inspection", ij);
  btf_wlra_opts_t wo = o->wlra;
  unsigned char *mask = malloc((size_t)b->n_lv);
  if (!mask) return btf_error_set(err, BTF_ENOMEM, "train: out of memory");
  const int n_masked = btf_train_weights(b, &in, o->weights_auto, &wo.robust, mask);
  FILE *trace = NULL;
  if (o->trace_dir) {
    char p[4096];
    snprintf(p, sizeof p, "%s/%s.csv", o->trace_dir, name);
    trace = fopen(p, "w");
    if (!trace) BTF_WARN("train", "%s: cannot write the trace (%s)", p, strerror(errno));
    wo.trace_csv = trace;
  }
  const double t0 = btf_now_s();
  int rc = btf_wlra(b->m, b->n_lv, b->n_tx, &wo, r, err);
  if (trace) fclose(trace);
  if (!rc && n_masked) {
    *rmask = mask;
    mask = NULL;
  }
  free(mask);
  if (rc) return rc;
  if (o->report)
    fprintf(o->report, "  %-14s rank %d: fit error (mean relative) %.4f, %d sweeps, %.1f s\n",
            name, r->c, r->objective, r->iters, btf_now_s() - t0);
  if (wo.robust.rounds > 0 && o->report) btf_print_robust(o->report, name, &r->robust, n_masked);
  if (wo.robust.rounds > 0)
    json_object_set_new(mat, "weights", btf_robust_json(&r->robust, n_masked));
  json_object_set_new(mat, "rank", json_integer(r->c));
  json_object_set_new(mat, "fit_mean_rel", json_real(r->objective));
  json_object_set_new(mat, "sweeps", json_integer(r->iters));
  return 0;
}

void btf_train_mat_free(btf_train_mat_t *m)
{
  if (!m) return;
  free(m->U), free(m->sigma), free(m->mask);
  json_decref(m->meta);
  memset(m, 0, sizeof *m);
}

int btf_train_basis(int n, btf_train_source_fn source, void *user, const btf_train_opts_t *o,
                    btf_factor_t *out, double *fit_err, btf_error_t *err)
{
  memset(out, 0, sizeof *out);
  if (n < 1) return btf_error_set(err, BTF_EINVAL, "train: no materials");
  const btf_wlra_comm_t *split = o->split && o->split->size > 1 ? o->split : NULL;
  /* split: every process takes every material (n_ranks 1 here), rank 0 merges */
  const int n_ranks = !split && o->n_ranks > 1 ? o->n_ranks : 1,
            rank = split ? split->rank : n_ranks > 1 ? o->rank : 0;
  if (n_ranks > 1 && (!o->gather || rank < 0 || rank >= n_ranks))
    return btf_error_set(err, BTF_EINVAL, "train: rank %d of %d without a gather", rank,
                         n_ranks);
  btf_train_opts_t ol = *o;
  if (split) {
    ol.wlra.comm = split;
    if (rank) ol.report = NULL, ol.trace_dir = NULL, ol.wlra.progress = 0, ol.log_what = NULL;
    o = &ol;
  }
  int rc = 0;
  btf_train_mat_t *mats = calloc(n, sizeof *mats);
  btf_rig_t rig = {0};
  json_t *jmats = json_array();
  if (!mats || !jmats) rc = btf_error_set(err, BTF_ENOMEM, "train: out of memory");
  const double t0 = btf_now_s();
  int n_mine = 0, first = 0;
  for (int i = 0; i < n; i++) n_mine += split || i % n_ranks == rank;
  for (int i = 0, done = 0; i < n && !rc; i++) {
    if (!split && i % n_ranks != rank) continue;
    if (o->cancel && atomic_load(o->cancel)) {
      rc = btf_error_set(err, BTF_ECANCELED, "training cancelled");
      break;
    }
    btf_train_mat_t *m = &mats[i];
    btf_data_t b;
    memset(&b, 0, sizeof b);
    rc = source(user, i, &b, m->name, err);
    if (split) {
      /* one process that cannot read the material stops them all */
      const int ag = btf_wlra_comm_agree(split, rc);
      if (!rc && ag) {
        btf_data_free(&b);
        rc = ag != BTF_EIO ? ag : btf_error_set(err, BTF_EIO, "train: another process could not "
                                                "read material %d (its output says why)", i);
      }
    }
    if (rc) break;
    if (!rig.n_led) btf_rig_copy(&rig, &b.rig), first = i;
    else if (!btf_rig_equal(&rig, &b.rig))
      rc = btf_error_set(err, BTF_EMISMATCH, "%s: rig geometry differs from %s", m->name,
                         mats[first].name);
    m->meta = json_pack("{s:s}", "name", m->name);
    btf_wlra_result_t r;
    memset(&r, 0, sizeof r);
    if (!rc && !m->meta) rc = btf_error_set(err, BTF_ENOMEM, "train: out of memory");
    if (!rc) rc = train_one(&b, m->name, o, m->meta, &r, &m->mask, err);
    m->n_lv = b.n_lv;
    m->rig_fp = btf_rig_fingerprint(&b.rig);
    btf_data_free(&b);
    if (rc) {
      btf_wlra_result_free(&r);
      break;
    }
    if (split)
      BTF_INFO("train", "%s: rank %d of %d solved %ld of the fit's small systems", m->name,
               split->rank, split->size, r.solves);
    m->U = r.U;
    m->sigma = r.sigma;
    m->c = r.c;
    m->fit = r.objective;
    r.U = r.sigma = NULL;
    btf_wlra_result_free(&r);
    done++;
    if (o->log_what) {
      const double el = btf_now_s() - t0;
      BTF_INFO("train", "%s %d/%d done, %.0f s elapsed, ETA %.0f s", o->log_what, done, n_mine,
               el, el / done * (n_mine - done));
    }
  }
  if (n_ranks > 1) {
    /* every process takes part, the failed ones too, so none waits forever */
    int rg = o->gather(o->gather_user, n, mats, rc, err);
    if (!rc) rc = rg;
  }
  if (!rc && rank == 0) {
    /* the merge, on the fits of every material in order */
    const uint64_t fp = btf_rig_fingerprint(&rig);
    int total = 0;
    for (int i = 0; i < n && !rc; i++) {
      if (mats[i].rig_fp != fp || mats[i].n_lv != mats[0].n_lv)
        rc = btf_error_set(err, BTF_EMISMATCH, "%s: rig geometry differs from %s", mats[i].name,
                           mats[0].name);
      total += mats[i].c;
    }
    const int d = o->dims < total ? o->dims : total;
    if (!rc && d < o->dims)
      BTF_WARN("train", "only %d basis columns in all; merged basis has d = %d, not %d", total,
               d, o->dims);
    float **U = calloc(n, sizeof *U), **S = calloc(n, sizeof *S);
    int *c = calloc(n, sizeof *c);
    unsigned char **masks = calloc(n, sizeof *masks);
    if (!rc && (!U || !S || !c || !masks)) rc = btf_error_set(err, BTF_ENOMEM, "train: out of memory");
    for (int i = 0; i < n && !rc; i++) {
      U[i] = mats[i].U, S[i] = mats[i].sigma, c[i] = mats[i].c, masks[i] = mats[i].mask;
      if (fit_err) fit_err[i] = mats[i].fit;
      json_array_append(jmats, mats[i].meta);
    }
    if (!rc) rc = btf_factor_alloc(out, &rig, d, 0);
    if (!rc)
      rc = btf_basis_merge_masked(n, (const float *const *)U, (const float *const *)S, c,
                                  mats[0].n_lv, d, (const unsigned char *const *)masks, out->U,
                                  out->sigma, err);
    free(U), free(S), free(c), free(masks);
    json_t *meta = NULL;
    if (!rc) {
      meta = json_pack("{s:s,s:s,s:s,s:i,s:i,s:O}", "kind", "relative-l2", "method",
                       o->wlra.method == BTF_WLRA_REFERENCE ? "reference" : "fast", "weights",
                       o->wlra.robust.rounds <= 0 ? "data"
                       : o->weights_auto          ? "auto"
                                                  : "robust",
                       "rank", o->wlra.rank, "dims", d, "materials", jmats);
      out->meta_json = meta ? json_dumps(meta, JSON_COMPACT) : NULL;
      if (!out->meta_json) rc = btf_error_set(err, BTF_ENOMEM, "train: out of memory");
    }
    json_decref(meta);
    if (rc) btf_factor_free(out);
  }
  json_decref(jmats);
  for (int i = 0; mats && i < n; i++) btf_train_mat_free(&mats[i]);
  free(mats);
  btf_rig_free(&rig);
  return rc;
}
