/* test-dirty.c — dirty measured data against the weight model (issue 24):
 * each damage of the table put into one view of a held-out leather,
 * projected under the product's weight model (btf_project_robust); 5% of the
 * entries of every view at -0.05 x the median, projected and trained on.
 *
 * Known answers: the clean BTF's projection (plain weights, the model the
 * issue measured against) is the reference, and every damaged projection is
 * scored against the clean truth. The bounds are the issue's: one damaged
 * view leaves the other views within 1.2x of the clean log-RMSE; damage in
 * every view leaves projection and training within 1.1x. Counts: what the
 * model rejected must cover what was put in (and, for the clean BTF, stay a
 * small fraction). The plain weights must fail the same cases (the test's
 * damage is big enough to matter).
 *
 * Rig: `tiny`'s geometry with 96 LEDs (1152 light/view rows): with 24 LEDs
 * (288 rows for 32 coefficients) leaving out 5% of every column's rows
 * already costs 1.45x (as NaN too), which is the data's loss, not the
 * model's. BTF_DIRTY_PRESET=small runs the `small` rig (minutes). */
#include "check.h"
#include "sim/sim.h"
#include "solver/solver.h"
#include "solver/train.h"

#include <cblas.h>
#include <stdlib.h>
#include <string.h>

static uint64_t rng = 0x9e3779b97f4a7c15ull;
#include "rng.h"

typedef void (*damage_fn)(btf_data_t *b);

static size_t g_masked; /* entries of flagged views the last class_basis left out */

typedef struct {
  const btf_rig_t *rig;
  int skip;
  damage_fn damage;
} src_t;

/* leather i of seed 1, the held-out one (skip) passed over, damaged */
static int leather_source(void *user, int i, btf_data_t *b, char *name, btf_error_t *err)
{
  const src_t *s = user;
  const int k = i < s->skip ? i : i + 1;
  int rc = btf_sim_render(s->rig, "leather", btf_sim_sample_seed("leather", 1, k), b, err);
  if (rc) return rc;
  if (s->damage) s->damage(b);
  snprintf(name, BTF_NAME_MAX, "%s", b->name);
  return 0;
}

/* The class basis of n leathers as btf train makes it (btf_train_basis,
 * the inspection's flagged views and hot entries left out) under the WLRA
 * options ob, the weight model on (ob->robust.rounds > 0) or off, without
 * auto. *rejected and g_masked: the meta's counts over the materials. */
static int class_basis(const btf_rig_t *rig, int n, int skip, const btf_wlra_opts_t *ob,
                       damage_fn damage, float *U_out, size_t *rejected)
{
  btf_error_t err;
  btf_train_opts_t to;
  btf_train_opts_product(&to);
  const int mask_nonfinite = to.wlra.mask_nonfinite;
  to.wlra = *ob;
  to.wlra.rank = rig->rank_c;
  to.wlra.mask_nonfinite = mask_nonfinite;
  to.weights_auto = 0;
  to.dims = rig->dims_d;
  src_t src = {rig, skip, damage};
  btf_factor_t f;
  *rejected = 0;
  g_masked = 0;
  int rc = btf_train_basis(n, leather_source, &src, &to, &f, NULL, &err);
  if (rc) {
    fprintf(stderr, "train: %s\n", err.msg);
    return rc;
  }
  CHECK(f.d == rig->dims_d && f.n_lv == btf_rig_n_lv(rig));
  memcpy(U_out, f.U, sizeof(float) * (size_t)f.n_lv * f.d);
  json_t *meta = json_loads(f.meta_json, 0, NULL), *mats = json_object_get(meta, "materials");
  CHECK_MSG(json_array_size(mats) == (size_t)n, "meta has %zu materials of %d",
            json_array_size(mats), n);
  for (size_t k = 0; k < json_array_size(mats); k++) {
    json_t *w = json_object_get(json_array_get(mats, k), "weights");
    *rejected += (size_t)json_integer_value(json_object_get(w, "rejected"));
    g_masked += (size_t)json_integer_value(json_object_get(w, "masked_entries"));
  }
  json_decref(meta);
  btf_factor_free(&f);
  return 0;
}

/* log-RMSE against truth X of B projected onto U (robust or plain): over
 * all rows (*all) and over the rows outside [r0, r1) (*other). */
static void proj_err(const float *U, int d, const btf_data_t *X, const float *B, int robust,
                     int r0, int r1, btf_robust_stats_t *st, double *all, double *other)
{
  btf_error_t err;
  const int n_lv = X->n_lv, n_tx = X->n_tx;
  const size_t N = (size_t)n_lv * n_tx;
  float *V = malloc(sizeof(float) * (size_t)d * n_tx), *Bh = malloc(sizeof(float) * N);
  btf_robust_opts_t o;
  btf_robust_opts_default(&o);
  if (!robust) o.rounds = 0;
  /* as btf project does (tools/db.c): the inspection's flagged views and hot
   * entries left out */
  unsigned char *mask = malloc((size_t)n_lv);
  btf_data_t Bd = *X;
  Bd.m = (float *)B;
  btf_inspect_t in;
  if (robust && !btf_inspect_data(&Bd, &in, &err)) btf_robust_from_inspection(&o, &in, &X->rig, mask);
  CHECK_MSG(btf_project_robust(U, n_lv, d, B, n_tx, &o, V, st, &err) == 0, "%s", err.msg);
  free(mask);
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_lv, n_tx, d, 1.f, U, d, V, n_tx,
              0.f, Bh, n_tx);
  btf_metrics_t m;
  CHECK(btf_metrics_compute(X->m, Bh, N, &m) == 0);
  *all = m.log_rmse;
  if (r0 >= 0) { /* drop the damaged view's rows from both */
    const size_t a = (size_t)r0 * n_tx, b = (size_t)r1 * n_tx;
    float *Xs = malloc(sizeof(float) * N);
    memcpy(Xs, X->m, sizeof(float) * N);
    memmove(Bh + a, Bh + b, sizeof(float) * (N - b));
    memmove(Xs + a, Xs + b, sizeof(float) * (N - b));
    CHECK(btf_metrics_compute(Xs, Bh, N - (b - a), &m) == 0);
    free(Xs);
  }
  *other = m.log_rmse;
  free(V);
  free(Bh);
}

static size_t n_put; /* entries the last damage changed */
static void dmg_neg_every_view(btf_data_t *b)
{
  const size_t N = (size_t)b->n_lv * b->n_tx;
  const double med = btf_median_f(b->m, N);
  n_put = 0;
  for (size_t k = 0; k < N; k++)
    if (urand() < 0.05) {
      b->m[k] = (float)(-0.05 * med);
      n_put++;
    }
}

enum { NONE, NEG5, NEG200, ZERO, SCALE, NAN200, INF200, HOT5, N_CASES };
static const char *names[N_CASES] = {
  "none", "5% at -0.05 x median", "200 at -(|x|+1)", "view zero", "view x 1e8",
  "200 NaN", "200 +Inf", "5 hot at 1e4 x max"};

/* damage t into the view v (per entries) of a BTF of median med and
 * maximum mx; returns how many entries it changed */
static size_t damage_view(int t, float *v, size_t per, double med, float mx)
{
  size_t put = 0;
  switch (t) {
  case NEG5:
    for (size_t k = 0; k < per; k++)
      if (urand() < 0.05) v[k] = (float)(-0.05 * med), put++;
    break;
  case NEG200:
    while (put < 200) {
      size_t k = (size_t)(urand() * per);
      if (v[k] < 0) continue;
      v[k] = -(fabsf(v[k]) + 1);
      put++;
    }
    break;
  case ZERO: memset(v, 0, sizeof(float) * per); put = per; break;
  case SCALE: for (size_t k = 0; k < per; k++) v[k] *= 1e8f; put = per; break;
  case NAN200: for (; put < 200; put++) v[(size_t)(urand() * per)] = NAN; break;
  case INF200: for (; put < 200; put++) v[(size_t)(urand() * per)] = INFINITY; break;
  case HOT5: for (; put < 5; put++) v[(size_t)(urand() * per)] = 1e4f * mx; break;
  }
  return put;
}

/* the same damage in one view of each training BTF (for class_basis):
 * the same view in all (train_same) or view k in the k-th */
static int train_case, train_same, train_k;
static void dmg_train_view(btf_data_t *b)
{
  const size_t N = (size_t)b->n_lv * b->n_tx;
  float mx = 0;
  for (size_t k = 0; k < N; k++) mx = b->m[k] > mx ? b->m[k] : mx;
  const btf_rig_t *r = &b->rig;
  const int v = train_same ? (1 % r->n_rot) * r->n_cam + r->n_cam / 2
                           : train_k++ % (r->n_rot * r->n_cam);
  damage_view(train_case, btf_data_view(b, v / r->n_cam, v % r->n_cam),
              (size_t)r->n_led * b->n_tx, btf_median_f(b->m, N), mx);
}

int main(void)
{
  btf_error_t err;
  btf_rig_t rig;
  memset(&rig, 0, sizeof rig);
  const char *preset = getenv("BTF_DIRTY_PRESET");
  if (preset) {
    CHECK(btf_rig_preset(&rig, preset, &err) == 0);
  } else {
    btf_rig_params_t p;
    CHECK(btf_rig_params_preset(&p, "tiny", &err) == 0);
    p.n_led = 96;
    snprintf(p.name, sizeof p.name, "tiny-96");
    CHECK(btf_rig_build(&rig, &p, &err) == 0);
  }
  (void)nrand;
  const int n_lv = btf_rig_n_lv(&rig), d = rig.dims_d;
  float *U = malloc(sizeof(float) * (size_t)n_lv * d);
  btf_wlra_opts_t plain, product;
  btf_wlra_opts_default(&plain);
  btf_wlra_opts_product(&product);
  size_t rej;
  CHECK(class_basis(&rig, 11, 11, &plain, NULL, U, &rej) == 0);
  btf_data_t X;
  memset(&X, 0, sizeof X);
  CHECK(btf_sim_render(&rig, "leather", btf_sim_sample_seed("leather", 1, 11), &X, &err) == 0);
  const size_t N = (size_t)X.n_lv * X.n_tx, per = (size_t)rig.n_led * X.n_tx;
  const double med = btf_median_f(X.m, N);
  float mx = 0;
  for (size_t k = 0; k < N; k++) mx = X.m[k] > mx ? X.m[k] : mx;
  float *B = malloc(sizeof(float) * N);
  const int r0 = btf_rig_lv(&rig, 1 % rig.n_rot, rig.n_cam / 2, 0), r1 = r0 + rig.n_led;

  /* the reference: the clean BTF under the plain weights */
  double ref_all, ref_other, all, other;
  proj_err(U, d, &X, X.m, 0, r0, r1, NULL, &ref_all, &ref_other);
  printf("%-22s | %-15s | %-15s | %s\n", "one view damaged", "plain: other", "robust: other",
         "rejected (put in)");
  size_t clean_rej = 0;
  for (int t = 0; t < N_CASES; t++) {
    memcpy(B, X.m, sizeof(float) * N);
    float *v = B + (size_t)r0 * X.n_tx;
    size_t put = damage_view(t, v, per, med, mx);
    btf_robust_stats_t s0, s1;
    double pa, po;
    proj_err(U, d, &X, B, 0, r0, r1, &s0, &pa, &po);
    proj_err(U, d, &X, B, 1, r0, r1, &s1, &all, &other);
    size_t gone = s1.rejected + s1.nonfinite + s1.masked_rows;
    printf("%-22s | %.4f (%5.2fx) | %.4f (%5.2fx) | %zu (%zu)\n", names[t], po,
           po / ref_other, other, other / ref_other, gone, put);
    CHECK_MSG(other <= 1.2 * ref_other, "%s: other views %.4f > 1.2 x clean %.4f", names[t],
              other, ref_other);
    CHECK_MSG(all <= 1.5 * ref_all, "%s: all views %.4f > 1.5 x clean %.4f", names[t], all,
              ref_all);
    if (t == NONE) {
      clean_rej = s1.rejected;
      CHECK_MSG(clean_rej < N / 1000, "clean: %zu of %zu rejected", clean_rej, N);
      continue;
    }
    /* NaN/Inf are masked (counted as non-finite, never silently), a dead or
     * off-scale view masked whole by the inspection, the rest rejected by
     * the weight model: at least what was put in */
    if (t == NAN200 || t == INF200) {
      size_t distinct = 0;
      for (size_t k = 0; k < per; k++) distinct += !isfinite(v[k]);
      CHECK_EQ(s1.nonfinite, distinct);
    } else if (t == ZERO || t == SCALE) { /* the inspection's: the view masked whole */
      CHECK_EQ(s1.masked_rows, per);
      CHECK_MSG(s1.rejected <= clean_rej + N / 1000, "%s: rejected %zu", names[t], s1.rejected);
    } else {
      CHECK_MSG(s1.rejected >= clean_rej + put * 99 / 100, "%s: rejected %zu, put in %zu",
                names[t], s1.rejected, put);
      CHECK_MSG(s1.rejected <= clean_rej + put + N / 1000, "%s: rejected %zu, put in %zu",
                names[t], s1.rejected, put);
    }
    /* the damage matters: under the plain weights it spoils the fit */
    if (t == NEG5 || t == NEG200 || t == ZERO)
      CHECK_MSG(po > 2 * ref_other, "%s: plain %.4f, clean %.4f", names[t], po, ref_other);
  }

  /* 5% of every view's entries at -0.05 x median: projection */
  memcpy(B, X.m, sizeof(float) * N);
  btf_data_t Bd = X;
  Bd.m = B;
  dmg_neg_every_view(&Bd);
  btf_robust_stats_t s1;
  double pa, po;
  proj_err(U, d, &X, B, 0, -1, -1, NULL, &pa, &po);
  proj_err(U, d, &X, B, 1, -1, -1, &s1, &all, &other);
  printf("every view 5%% at -0.05 x median: projection plain %.4f, robust %.4f (%.2fx clean "
         "%.4f), rejected %zu (put in %zu)\n", pa, all, all / ref_all, ref_all, s1.rejected,
         n_put);
  CHECK_MSG(all <= 1.1 * ref_all, "projection %.4f > 1.1 x clean %.4f", all, ref_all);
  CHECK(pa > 5 * ref_all);
  CHECK(s1.rejected >= n_put && s1.rejected <= n_put + N / 1000);

  /* ... training: every training leather damaged so; the basis scored by
   * the product's projection of the clean held-out leather */
  float *U2 = malloc(sizeof(float) * (size_t)n_lv * d);
  size_t rej_clean, rej_dirty;
  double t_clean, t_dirty, t_plain;
  CHECK(class_basis(&rig, 11, 11, &product, NULL, U2, &rej_clean) == 0);
  proj_err(U2, d, &X, X.m, 1, -1, -1, NULL, &t_clean, &other);
  rng = 0x2545f4914f6cdd1dull;
  CHECK(class_basis(&rig, 11, 11, &product, dmg_neg_every_view, U2, &rej_dirty) == 0);
  proj_err(U2, d, &X, X.m, 1, -1, -1, NULL, &t_dirty, &other);
  rng = 0x2545f4914f6cdd1dull;
  CHECK(class_basis(&rig, 11, 11, &plain, dmg_neg_every_view, U2, &rej) == 0);
  proj_err(U2, d, &X, X.m, 1, -1, -1, NULL, &t_plain, &other);
  printf("every view 5%% at -0.05 x median: training: robust on clean %.4f, robust on dirty "
         "%.4f (%.2fx), plain on dirty %.4f; rejected over the 11: %zu clean, %zu dirty\n",
         t_clean, t_dirty, t_dirty / t_clean, t_plain, rej_clean, rej_dirty);
  CHECK_MSG(t_dirty <= 1.1 * t_clean, "trained on dirty %.4f > 1.1 x clean %.4f", t_dirty,
            t_clean);
  CHECK_MSG(t_clean <= 1.1 * ref_all, "robust training on clean %.4f > 1.1 x plain %.4f",
            t_clean, ref_all);
  CHECK(t_plain > 2 * t_clean);
  CHECK(rej_dirty > rej_clean + (size_t)(0.04 * 11 * N));

  /* ... training with each single-view damage in every training leather,
   * a different view in each (every view is clean in 10 of the 11): the
   * clean held-out leather projects within 1.2x of the clean basis's; and
   * the same view in all 11: the other views within 1.2x (that view's rows
   * of U are then unknown: no training BTF shows them) */
  double tc_other;
  {
    CHECK(class_basis(&rig, 11, 11, &product, NULL, U2, &rej_clean) == 0);
    proj_err(U2, d, &X, X.m, 1, r0, r1, NULL, &all, &tc_other);
  }
  for (int t = 1; t < N_CASES; t++) {
    train_case = t;
    train_same = 0;
    train_k = 0;
    CHECK(class_basis(&rig, 11, 11, &product, dmg_train_view, U2, &rej) == 0);
    proj_err(U2, d, &X, X.m, 1, -1, -1, NULL, &all, &other);
    train_same = 1;
    size_t rej_same;
    double all_s, other_s;
    CHECK(class_basis(&rig, 11, 11, &product, dmg_train_view, U2, &rej_same) == 0);
    proj_err(U2, d, &X, X.m, 1, r0, r1, NULL, &all_s, &other_s);
    printf("training, one view of each damaged, %-22s: a view each %.4f (%.2fx), rejected "
           "%zu; the same view, other views %.4f (%.2fx)\n", names[t], all, all / t_clean, rej,
           other_s, other_s / tc_other);
    CHECK_MSG(all <= 1.2 * t_clean, "training with %s: %.4f > 1.2 x %.4f", names[t], all,
              t_clean);
    CHECK_MSG(other_s <= 1.2 * tc_other, "training with %s in one view: %.4f > 1.2 x %.4f",
              names[t], other_s, tc_other);
    /* a dead or off-scale view is the inspection's (masked whole, every
     * material's), the rest the weight model's */
    const size_t per_view = (size_t)rig.n_led * X.n_tx;
    if (t == ZERO || t == SCALE)
      CHECK_EQ(g_masked, 11 * per_view);
    else
      CHECK_EQ(g_masked, 0);
    if (t != NAN200 && t != INF200 && t != ZERO && t != SCALE)
      CHECK_MSG(rej > rej_clean, "training with %s: rejected %zu, clean %zu", names[t], rej,
                rej_clean);
  }

  free(U);
  free(U2);
  free(B);
  btf_data_free(&X);
  btf_rig_free(&rig);
  return check_result("dirty");
}
