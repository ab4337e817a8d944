/* logresult.c — a scan's frames as a factorised log-model result: the fit
 * of the multiplexed sums in a log-SVD basis (logmux.c), its posterior
 * shrink as r more columns, and the layout solver.h's btf_logresult_t
 * reads. One function, because two products write this file: `btf
 * reconstruct --log-basis` offline and btfd's final solve; the two must not
 * drift apart in what they fit or how they lay it out.
 *
 * The prior's spread and the cap are the basis's recorded training column
 * count and brightest entry. A basis without them is refused rather than
 * fitted with sigma itself as the spread: that prior is ~sqrt(columns) =
 * 92x too loose at `small`, and on the demo's frames the fit ran away
 * (mean relative error 136 against 1.7).
 *
 * The basis is placed at the sample's level when the training's does not
 * explain the frames (btf_logbasis_fit_mux_leveled), so a sample 100x
 * brighter than the training is fitted about its own brightness and its
 * highlights are not clamped at the training's. The result's meta keeps
 * the level, and its model (ref, eps, cap) is the leveled basis's, so
 * readers expand it unchanged.
 *
 * Memory beyond the inputs: the fit's expanded BTF and, for gamma > 0, the
 * per-entry log-variance (n_lv x n_tx floats each), freed before return. */
#include "solver.h"

#include <jansson.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* The default priors of the log fit: a sum of several LEDs is measured at
 * a better relative noise than a single dim LED, and the shrink (gamma)
 * rather than the prior tames its fit's overshoots; btf eval's pick
 * agreed (docs/perf/solver.md, "logresult: lambda"). */
#define LOGFIT_LAMBDA_MUX 0.02
#define LOGFIT_LAMBDA_SINGLE 0.2

/* Why the arc rule: a sum of LEDs of one ring (patterns.h's arcs) informs
 * each member almost as a single LED does, so it wants a prior near the
 * single-LED one, weakening with the LEDs per row: 0.2 / sqrt(K) sat at or
 * next to the best lambda of arcs of 2, 5 and 10, and the circulant codes'
 * sums did best at 0.02-0.05 (docs/perf/solver.md, "logresult: the arc
 * rule"). */
static int one_ring(const btf_rig_t *rig, const btf_logmux_rows_t *rows, int i)
{
  double z0 = btf_rig_led_incl(rig, rows->lv[rows->ptr[i]] % rig->n_led);
  for (int q = rows->ptr[i] + 1; q < rows->ptr[i + 1]; q++)
    if (fabs(btf_rig_led_incl(rig, rows->lv[q] % rig->n_led) - z0) >
        BTF_RIG_RING_TOL_DEG * M_PI / 180)
      return 0;
  return 1;
}

static int int_cmp(const void *a, const void *b)
{
  int x = *(const int *)a, y = *(const int *)b;
  return (x > y) - (x < y);
}

double btf_logfit_lambda_auto(const btf_rig_t *rig, const btf_logmux_rows_t *rows)
{
  if (!rows->m) return LOGFIT_LAMBDA_MUX;
  int n_mux = 0, n_ring = 0;
  for (int i = 0; i < rows->m; i++)
    if (rows->ptr[i + 1] - rows->ptr[i] > 1) {
      n_mux++;
      n_ring += rig && rig->led_dir && one_ring(rig, rows, i);
    }
  if (!n_mux) return LOGFIT_LAMBDA_SINGLE;
  if (10 * n_ring < 9 * n_mux) return LOGFIT_LAMBDA_MUX;
  int *k = malloc(sizeof(int) * rows->m);
  if (!k) return LOGFIT_LAMBDA_MUX;
  for (int i = 0; i < rows->m; i++) k[i] = rows->ptr[i + 1] - rows->ptr[i];
  qsort(k, rows->m, sizeof(int), int_cmp);
  int med = k[rows->m / 2];
  free(k);
  return LOGFIT_LAMBDA_SINGLE / sqrt(med > 1 ? med : 1);
}

void btf_logfit_opts_default(btf_logfit_opts_t *o)
{
  o->lambda = -1;
  o->gamma = 3;
  o->rank = 8;
  o->level = 1;
  o->robust = 2;
}

int btf_logmux_result(const btf_logbasis_t *lb, const btf_rig_t *rig,
                      const btf_logmux_rows_t *rows, const float *Y, const uint8_t *mask,
                      const btf_logfit_opts_t *fo, const char *meta_extra, btf_factor_t *F,
                      btf_logmux_info_t *info_out, btf_error_t *err)
{
  const int n_lv = btf_rig_n_lv(rig), n_tx = btf_rig_n_tx(rig), d = lb->d;
  memset(F, 0, sizeof *F);
  if (!(lb->n_cols > 0) || !(lb->train_max > 0))
    return btf_error_set(err, BTF_EINVAL, "the log basis does not record its training column "
                         "count and brightest entry (the prior's spread and the cap); train it "
                         "again with `btf train --method logsvd`");
  if (lb->n_lv != n_lv)
    return btf_error_set(err, BTF_EMISMATCH, "the log basis has %d light/view rows, the rig %d",
                         lb->n_lv, n_lv);
  if (!(fo->gamma >= 0) || !isfinite(fo->gamma) || fo->rank < 0 ||
      (fo->gamma > 0 && (fo->rank < 1 || fo->rank > (n_lv < n_tx ? n_lv : n_tx))))
    return btf_error_set(err, BTF_EINVAL, "log fit: gamma %g must be >= 0 and finite, and with "
                         "gamma > 0 the shrink rank %d in 1..%d", fo->gamma, fo->rank,
                         n_lv < n_tx ? n_lv : n_tx);
  /* all-dark or all-saturated frames carry no level for the log model:
   * refused rather than fitted to the prior alone */
  int any = 0;
  for (size_t e = 0; e < (size_t)rows->m * n_tx && !any; e++)
    any = (!mask || mask[e]) && Y[e] > 0 && isfinite(Y[e]);
  if (!any)
    return btf_error_set(err, BTF_EINVAL, "log fit: no frame holds a positive unsaturated value; "
                         "nothing to fit");
  const int r = fo->gamma > 0 ? fo->rank : 0, D = d + r;
  float *Bh = btf_alloc(sizeof(float) * (size_t)n_lv * n_tx);
  float *lvar = r ? btf_alloc(sizeof(float) * (size_t)n_lv * n_tx) : NULL;
  float *coef = btf_alloc(sizeof(float) * (size_t)d * n_tx);
  float *A = r ? malloc(sizeof(float) * (size_t)n_lv * r) : NULL;
  float *Bv = r ? malloc(sizeof(float) * (size_t)r * n_tx) : NULL;
  float *lref = malloc(sizeof(float) * n_lv);
  btf_logbasis_t lbl;
  json_t *meta = NULL;
  int rc = 0;
  if (!Bh || !coef || !lref || (r && (!lvar || !A || !Bv))) {
    rc = btf_error_set(err, BTF_ENOMEM, "log fit: out of memory (%d x %d)", n_lv, n_tx);
    goto out;
  }
  btf_logmux_opts_t o;
  btf_logmux_opts_product(&o);
  o.robust = fo->robust;
  o.lambda = fo->lambda >= 0 ? fo->lambda : btf_logfit_lambda_auto(rig, rows);
  o.cap = lb->train_max;
  o.prior_n = lb->n_cols;
  o.logvar = lvar;
  o.coef = coef;
  btf_logmux_info_t info;
  /* the basis at the sample's level (solver.h): the prior and the cap
   * follow the frames' brightness, and the result's model is the leveled
   * basis's (ref, eps, cap), so readers expand it unchanged */
  double level = 1;
  if (fo->level)
    rc = btf_logbasis_fit_mux_leveled(lb, rows, Y, mask, n_tx, &o, lref, &lbl, &level, &o.cap,
                                      Bh, &info, err);
  else
    rc = btf_logbasis_fit_mux(lb, rows, Y, mask, n_tx, &o, Bh, &info, err), lbl = *lb;
  if (rc) goto out;
  lb = &lbl;
  if (r && (rc = btf_logmux_var_lowrank(lvar, n_lv, n_tx, r, A, Bv, err))) goto out;
  if ((rc = btf_factor_alloc(F, rig, D, 1))) {
    rc = btf_error_set(err, rc, "log fit: out of memory for the result");
    goto out;
  }
  /* [U | A] and [z ; -gamma B]: the shrunk log is U z - gamma A B */
  for (int l = 0; l < n_lv; l++) {
    memcpy(F->U + (size_t)l * D, lb->U + (size_t)l * d, sizeof(float) * d);
    if (r) memcpy(F->U + (size_t)l * D + d, A + (size_t)l * r, sizeof(float) * r);
  }
  for (int k = 0; k < D; k++) F->sigma[k] = k < d ? lb->sigma[k] : 1.f;
  memcpy(F->V, coef, sizeof(float) * (size_t)d * n_tx);
  for (size_t e = 0; e < (size_t)r * n_tx; e++)
    F->V[(size_t)d * n_tx + e] = (float)(-fo->gamma * Bv[e]);
  for (size_t e = 0; e < (size_t)D * n_tx; e++)
    if (!isfinite(F->V[e])) {
      rc = btf_error_set(err, BTF_ENUMERIC, "log fit: a non-finite coefficient (%zu); nothing "
                         "written", e);
      goto out;
    }
  for (size_t e = 0; e < (size_t)n_lv * D; e++)
    if (!isfinite(F->U[e])) {
      rc = btf_error_set(err, BTF_ENUMERIC, "log fit: a non-finite shrink column entry (%zu); "
                         "nothing written", e);
      goto out;
    }
  meta = meta_extra ? json_loads(meta_extra, 0, NULL) : json_object();
  if (!json_is_object(meta)) {
    rc = btf_error_set(err, BTF_EINVAL, "log fit: the extra meta is not a JSON object");
    goto out;
  }
  json_t *ref = json_array();
  for (int l = 0; l < n_lv; l++) json_array_append_new(ref, json_real(lb->ref[l]));
  json_object_set_new(meta, "kind", json_string("log-svd result"));
  json_object_set_new(meta, "lambda", json_real(o.lambda));
  json_object_set_new(meta, "gamma", json_real(fo->gamma));
  json_object_set_new(meta, "shrink_rank", json_integer(r));
  json_object_set_new(meta, "clamped", json_integer(info.n_clamped));
  json_object_set_new(meta, "unconverged", json_integer(info.n_unconverged));
  json_object_set_new(meta, "log_cap", json_real(o.cap));
  json_object_set_new(meta, "level", json_real(level));
  json_object_set_new(meta, "log_eps", json_real(lb->eps));
  json_object_set_new(meta, "log_d", json_integer(d));
  json_object_set_new(meta, "log_ref", ref);
  F->meta_json = json_dumps(meta, JSON_COMPACT | JSON_REAL_PRECISION(9));
  if (!F->meta_json) rc = btf_error_set(err, BTF_ENOMEM, "log fit: out of memory for the meta");
  if (info_out) *info_out = info;
out:
  if (rc) btf_factor_free(F);
  json_decref(meta);
  btf_free(Bh);
  btf_free(lvar);
  btf_free(coef);
  free(A);
  free(Bv);
  free(lref);
  return rc;
}

int btf_logmux_heldout(const btf_logbasis_t *lb, const btf_rig_t *rig,
                       const btf_logmux_rows_t *rows, int rows_per_step, const float *Y,
                       const uint8_t *mask, int n_tx, double lambda, int every,
                       btf_logmux_heldout_t *out, btf_error_t *err)
{
  memset(out, 0, sizeof *out);
  out->frame_log_rmse = NAN;
  out->level = 1;
  if (!lb || !rows || rows_per_step < 1 || rows->m % rows_per_step || every < 2 || n_tx < 1)
    return btf_error_set(err, BTF_EINVAL, "held-out check: bad arguments");
  const int n_steps = rows->m / rows_per_step, n_lv = lb->n_lv;
  if (n_steps < 3) return 0;
  int *ptr = malloc(sizeof(int) * (rows->m + 1)), *lv = malloc(sizeof(int) * rows->ptr[rows->m]);
  float *w = malloc(sizeof(float) * rows->ptr[rows->m]);
  float *Yt = malloc(sizeof(float) * (size_t)rows->m * n_tx);
  uint8_t *mt = malloc((size_t)rows->m * n_tx);
  float *Bh = btf_alloc(sizeof(float) * (size_t)n_lv * n_tx), *ref = malloc(sizeof(float) * n_lv);
  float *nz = rows->noise ? malloc(sizeof(float) * rows->m) : NULL;
  int rc = 0;
  if (!ptr || !lv || !w || !Yt || !mt || !Bh || !ref || (rows->noise && !nz)) {
    rc = btf_error_set(err, BTF_ENOMEM, "held-out check: out of memory");
    goto out;
  }
  btf_logmux_rows_t tr = {0, ptr, lv, w, nz};
  ptr[0] = 0;
  int held = 0;
  for (int st = 0; st < n_steps; st++) {
    if (st % every == every / 2) {
      held++;
      continue;
    }
    for (int r = st * rows_per_step; r < (st + 1) * rows_per_step; r++) {
      int nq = 0;
      for (int q = rows->ptr[r]; q < rows->ptr[r + 1]; q++, nq++) {
        lv[ptr[tr.m] + nq] = rows->lv[q];
        w[ptr[tr.m] + nq] = rows->w[q];
      }
      memcpy(Yt + (size_t)tr.m * n_tx, Y + (size_t)r * n_tx, sizeof(float) * n_tx);
      if (nz) nz[tr.m] = rows->noise[r];
      for (int j = 0; j < n_tx; j++)
        mt[(size_t)tr.m * n_tx + j] = !mask || mask[(size_t)r * n_tx + j];
      ptr[tr.m + 1] = ptr[tr.m] + nq;
      tr.m++;
    }
  }
  btf_logmux_opts_t o;
  btf_logmux_opts_product(&o); /* as the final fit it estimates */
  o.lambda = lambda >= 0 ? lambda : btf_logfit_lambda_auto(rig, rows);
  o.cap = lb->train_max;
  o.prior_n = lb->n_cols;
  btf_logbasis_t lbl;
  double level, cap;
  if ((rc = btf_logbasis_fit_mux_leveled(lb, &tr, Yt, mt, n_tx, &o, ref, &lbl, &level, &cap, Bh,
                                         NULL, err)))
    goto out;
  double ss = 0;
  long n = 0;
  for (int st = 0; st < n_steps; st++) {
    if (st % every != every / 2) continue;
    for (int r = st * rows_per_step; r < (st + 1) * rows_per_step; r++) {
      double W = 0;
      for (int q = rows->ptr[r]; q < rows->ptr[r + 1]; q++) W += rows->w[q];
      if (!(W > 0)) continue;
      for (int j = 0; j < n_tx; j++) {
        size_t e = (size_t)r * n_tx + j;
        if ((mask && !mask[e]) || !isfinite(Y[e])) continue;
        double yh = 0;
        for (int q = rows->ptr[r]; q < rows->ptr[r + 1]; q++)
          yh += rows->w[q] * (double)Bh[(size_t)rows->lv[q] * n_tx + j];
        const double fl = btf_logmux_row_floor(rows, r, lbl.eps * W);
        double res = log(fmax(Y[e], 0.0) + fl) - log(fmax(yh, 0.0) + fl);
        if (!isfinite(res)) continue;
        ss += res * res;
        n++;
      }
    }
  }
  out->steps_held = held;
  out->readings = n;
  out->level = level;
  if (n) out->frame_log_rmse = sqrt(ss / n);
out:
  free(ptr), free(lv), free(w), free(Yt), free(mt), free(ref), free(nz);
  btf_free(Bh);
  return rc;
}

static int warn(json_t *w, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static int warn(json_t *w, const char *fmt, ...)
{
  char buf[256];
  va_list ap;
  va_start(ap, fmt);
  vsnprintf(buf, sizeof buf, fmt, ap);
  va_end(ap);
  if (w) json_array_append_new(w, json_string(buf));
  return 1;
}

/* Which of the "sample outside the basis" rules (solver.h) fires first: 1
 * the estimate, 2 the held-out residual, 3 its ratio to the reference's;
 * 0 none. One place, for the flags and btf_logfit_outside. */
static int outside_rule(const btf_logmux_heldout_t *ho, const btf_logest_t *est, double *e)
{
  *e = ho ? btf_logest_apply(est, ho->frame_log_rmse) : NAN;
  if (!ho) return 0;
  if (est && *e > BTF_LOGFIT_WARN_EST * est->e0) return 1;
  if (ho->frame_log_rmse > BTF_LOGFIT_WARN_HELDOUT) return 2;
  if (est && est->r0 > 0 && ho->frame_log_rmse > BTF_LOGFIT_WARN_REF * est->r0) return 3;
  return 0;
}

int btf_logfit_outside(const btf_logmux_heldout_t *ho, const btf_logest_t *est)
{
  double e;
  return outside_rule(ho, est, &e) != 0;
}

int btf_logfit_flags(const btf_logmux_info_t *info, const btf_logmux_heldout_t *ho,
                     const btf_logest_t *est, double sat_frac, long retakes, int n_lv, int n_tx,
                     json_t *warnings)
{
  int n = 0;
  /* the headline first: the status shows the first warning only, and
   * "outside the basis" is what the operator must act on (the others are
   * often its symptoms) */
  double e;
  const int rule = outside_rule(ho, est, &e);
  const double ref = est ? est->r0 : 0;
  if (rule == 1)
    n += warn(warnings, "sample outside the basis: estimated log-RMSE %.2f, %.1fx a training "
              "leather's %.3f (held-out log residual %.3f against %.3f)", e, e / est->e0,
              est->e0, ho->frame_log_rmse, ref);
  else if (rule == 2)
    n += warn(warnings, "sample outside the basis: frames it did not see are predicted with a "
              "log residual of %.2f (above %.2g)", ho->frame_log_rmse, BTF_LOGFIT_WARN_HELDOUT);
  else if (rule == 3)
    n += warn(warnings, "sample outside the basis: frames it did not see are predicted %.1fx "
              "worse than a training leather's (log residual %.3f against %.3f)",
              ho->frame_log_rmse / ref, ho->frame_log_rmse, ref);
  if (sat_frac > 1e-3)
    n += warn(warnings, "%.2f%% of the recorded entries stayed saturated after %ld retakes",
              100 * sat_frac, retakes);
  const double entries = (double)n_lv * n_tx;
  if (info && (info->level > 2 || info->level < 0.5))
    n += warn(warnings, "the sample reads %.3gx the training's brightness (fitted at that level)",
              info->level);
  if (info && entries > 0 && info->n_clamped > 0.01 * entries)
    n += warn(warnings, "%.1f%% of the result's entries are clamped at the cap or the floor",
              100.0 * info->n_clamped / entries);
  if (info && n_tx > 0 && info->n_unconverged > 0.1 * n_tx)
    n += warn(warnings, "%.0f%% of the texels stopped at the iteration cap",
              100.0 * info->n_unconverged / n_tx);
  return n;
}
