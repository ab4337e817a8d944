/* inspect.c — what a stored or in-memory BTF holds that a fit must not
 * take at face value (core.h btf_inspect_t): non-finite entries,
 * negatives, views far darker or brighter than their neighbours, and hot
 * entries far above the data's own high quantile.
 *
 * Two passes over the views, so a stored BTF is read view by view and
 * never has to fit in memory:
 *   1. counts; each view's median (finite entries, negatives as 0); a
 *      strided sample of the positive entries (the global median and the
 *      high quantile) and of the negatives' magnitudes;
 *   2. hot entries, above BTF_INSPECT_HOT x the sample's 1 - 1e-4 quantile.
 * A view's neighbours are the same camera at the adjacent rotations (the
 * same elevation, seen 1 rotation step round), or with one rotation the
 * adjacent cameras. It is too dark against the darker of them and too
 * bright against the brighter.
 * Thresholds were set on btfd's synthetic classes, where every view stays
 * well inside them (test-inspect has the measured spread), and a damaged
 * view well outside.
 */
#include "core/core.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define SAMPLE_MAX 1000000

typedef struct {
  const btf_rig_t *rig;
  btf_inspect_t *o;
  double *vmed;          /* n_view medians */
  float *pos, *neg;      /* strided samples */
  size_t n_pos, n_neg, stride, seen;
  float *scratch;        /* one view */
  double hot_at;
} acc_t;

static int acc_init(acc_t *a, const btf_rig_t *rig, btf_inspect_t *o, btf_error_t *err)
{
  memset(a, 0, sizeof *a);
  memset(o, 0, sizeof *o);
  a->rig = rig, a->o = o;
  const int nv = btf_rig_n_view(rig);
  const size_t per = (size_t)rig->n_led * btf_rig_n_tx(rig), all = per * nv;
  a->stride = all > SAMPLE_MAX ? all / SAMPLE_MAX + 1 : 1;
  a->vmed = calloc(nv, sizeof *a->vmed);
  a->pos = malloc(sizeof(float) * (all / a->stride + 1));
  a->neg = malloc(sizeof(float) * (all / a->stride + 1));
  a->scratch = malloc(sizeof(float) * (per ? per : 1));
  if (!a->vmed || !a->pos || !a->neg || !a->scratch)
    return btf_error_set(err, BTF_ENOMEM, "inspect: out of memory");
  o->views = nv;
  o->n_cam = rig->n_cam;
  o->worst_view = -1;
  o->median = o->high = o->neg_median_rel = o->neg_max_rel = NAN;
  return 0;
}

static void acc_free(acc_t *a)
{
  free(a->vmed), free(a->pos), free(a->neg), free(a->scratch);
}

static void pass1(acc_t *a, int rot, int cam, const float *blk)
{
  btf_inspect_t *o = a->o;
  const size_t per = (size_t)a->rig->n_led * btf_rig_n_tx(a->rig);
  size_t nf = 0;
  for (size_t i = 0; i < per; i++, a->seen++) {
    const float x = blk[i];
    o->entries++;
    if (isnan(x)) { o->nan++; continue; }
    if (isinf(x)) { o->inf++; continue; }
    if (x < 0) o->negative++;
    else if (x == 0) o->zero++;
    a->scratch[nf++] = x > 0 ? x : 0;
    if (a->seen % a->stride) continue;
    if (x > 0) a->pos[a->n_pos++] = x;
    else if (x < 0) a->neg[a->n_neg++] = -x;
  }
  a->vmed[rot * a->rig->n_cam + cam] = nf ? btf_median_inplace_f(a->scratch, nf) : NAN;
}

static double quantile(float *v, size_t n, double q)
{
  if (!n) return NAN;
  size_t k = (size_t)floor(q * (double)(n - 1));
  return btf_kth_f(v, n, k);
}

/* the views' ratios to their neighbours, and the thresholds for pass 2 */
static void middle(acc_t *a)
{
  btf_inspect_t *o = a->o;
  const btf_rig_t *r = a->rig;
  o->median = quantile(a->pos, a->n_pos, 0.5);
  o->high = quantile(a->pos, a->n_pos, 1 - 1e-4);
  if (a->n_neg && o->median > 0) {
    o->neg_median_rel = quantile(a->neg, a->n_neg, 0.5) / o->median;
    o->neg_max_rel = quantile(a->neg, a->n_neg, 1.0) / o->median;
  }
  a->hot_at = o->high > 0 ? BTF_INSPECT_HOT * o->high : INFINITY;
  o->hot_at = a->hot_at;
  double worst = 0;
  for (int rot = 0; rot < r->n_rot; rot++)
    for (int cam = 0; cam < r->n_cam; cam++) {
      double nb[2] = {NAN, NAN};
      int n = 0;
      if (r->n_rot > 1) {
        nb[n++] = a->vmed[((rot + 1) % r->n_rot) * r->n_cam + cam];
        if (r->n_rot > 2) nb[n++] = a->vmed[((rot + r->n_rot - 1) % r->n_rot) * r->n_cam + cam];
      } else {
        if (cam > 0) nb[n++] = a->vmed[cam - 1];
        if (cam + 1 < r->n_cam) nb[n++] = a->vmed[cam + 1];
      }
      /* too dark only against the darker neighbour, too bright only
       * against the brighter: a good view beside a damaged one is judged by
       * its other, good neighbour (with one neighbour it can be flagged) */
      double hi = nb[0], lo = nb[0];
      if (n == 2) hi = fmax(nb[0], nb[1]), lo = fmin(nb[0], nb[1]);
      const double v = a->vmed[rot * r->n_cam + cam];
      if (!n || !(lo > 0) || !isfinite(hi) || !isfinite(v)) continue;
      const double r_lo = v / lo, r_hi = v / hi;
      const double ratio = r_hi > 1 ? r_hi : r_lo;
      const int dead = r_lo < BTF_INSPECT_DEAD;
      const int off = !dead && (r_lo < 1 / BTF_INSPECT_SCALE || r_hi > BTF_INSPECT_SCALE);
      o->dead_views += dead;
      o->scaled_views += off;
      const double dist = fabs(log(ratio > 0 ? ratio : 1e-300));
      if ((dead || off) && o->n_flagged < BTF_INSPECT_MAX_FLAGGED) {
        o->flagged[o->n_flagged] = rot * r->n_cam + cam;
        o->flagged_ratio[o->n_flagged++] = ratio;
      }
      if (dist > worst) worst = dist, o->worst_view = rot * r->n_cam + cam, o->worst_ratio = ratio;
    }
}

static void pass2(acc_t *a, const float *blk)
{
  const size_t per = (size_t)a->rig->n_led * btf_rig_n_tx(a->rig);
  for (size_t i = 0; i < per; i++)
    if (isfinite(blk[i]) && blk[i] > a->hot_at) a->o->hot++;
}

int btf_inspect_data(const btf_data_t *b, btf_inspect_t *out, btf_error_t *err)
{
  if (!b || !b->m || !out) return btf_error_set(err, BTF_EINVAL, "inspect: no data");
  acc_t a;
  int rc = acc_init(&a, &b->rig, out, err);
  const size_t per = (size_t)b->rig.n_led * b->n_tx;
  for (int v = 0; !rc && v < btf_rig_n_view(&b->rig); v++)
    pass1(&a, v / b->rig.n_cam, v % b->rig.n_cam, b->m + per * v);
  if (!rc) middle(&a);
  for (int v = 0; !rc && v < btf_rig_n_view(&b->rig); v++) pass2(&a, b->m + per * v);
  acc_free(&a);
  return rc;
}

int btf_inspect_store(const char *dir, btf_inspect_t *out, btf_error_t *err)
{
  btf_store_t *s;
  int rc = btf_store_open(dir, &s, err);
  if (rc) return rc;
  const btf_rig_t *rig = btf_store_rig(s);
  const size_t per = (size_t)rig->n_led * btf_rig_n_tx(rig);
  float *blk = malloc(sizeof(float) * (per ? per : 1));
  acc_t a;
  rc = blk ? acc_init(&a, rig, out, err) : btf_error_set(err, BTF_ENOMEM, "inspect: out of memory");
  for (int pass = 1; !rc && pass <= 2; pass++) {
    for (int v = 0; !rc && v < btf_rig_n_view(rig); v++) {
      rc = btf_store_read_view(s, v / rig->n_cam, v % rig->n_cam, blk, err);
      if (!rc && pass == 1) pass1(&a, v / rig->n_cam, v % rig->n_cam, blk);
      if (!rc && pass == 2) pass2(&a, blk);
    }
    if (!rc && pass == 1) middle(&a);
  }
  if (blk) acc_free(&a);
  free(blk);
  btf_store_discard(s);
  return rc;
}

int btf_inspect_row_mask(const btf_inspect_t *o, const btf_rig_t *rig, unsigned char *mask)
{
  memset(mask, 0, (size_t)btf_rig_n_lv(rig));
  for (int i = 0; i < o->n_flagged; i++) {
    const int v = o->flagged[i];
    memset(mask + btf_rig_lv(rig, v / rig->n_cam, v % rig->n_cam, 0), 1, (size_t)rig->n_led);
  }
  return o->n_flagged;
}

int btf_inspect_flawed(const btf_inspect_t *o)
{
  return o->nan || o->inf || o->negative || o->hot || o->dead_views || o->scaled_views;
}

static json_t *jnum(double v) { return isfinite(v) ? json_real(v) : json_null(); }

char *btf_inspect_json(const btf_inspect_t *o)
{
  json_t *j = json_pack("{s:I,s:I,s:I,s:I,s:I,s:I,s:i,s:i,s:i}", "entries",
                        (json_int_t)o->entries, "nan", (json_int_t)o->nan, "inf",
                        (json_int_t)o->inf, "negative", (json_int_t)o->negative, "zero",
                        (json_int_t)o->zero, "hot", (json_int_t)o->hot, "views", o->views,
                        "dead_views", o->dead_views, "scaled_views", o->scaled_views);
  if (!j) return NULL;
  json_object_set_new(j, "median", jnum(o->median));
  json_object_set_new(j, "high_quantile", jnum(o->high));
  json_object_set_new(j, "negative_median_rel", jnum(o->neg_median_rel));
  json_object_set_new(j, "negative_max_rel", jnum(o->neg_max_rel));
  json_t *fl = json_array();
  for (int i = 0; i < o->n_flagged; i++) {
    char name[32];
    const int v = o->flagged[i];
    snprintf(name, sizeof name, "r%02d_c%02d", v / o->n_cam, v % o->n_cam);
    json_array_append_new(fl, json_pack("{s:s,s:o}", "view", name, "ratio",
                                        jnum(o->flagged_ratio[i])));
  }
  json_object_set_new(j, "flagged_views", fl);
  char *t = json_dumps(j, JSON_COMPACT | JSON_REAL_PRECISION(4));
  json_decref(j);
  return t;
}

char *btf_inspect_report(const btf_data_t *b, const char *who, FILE *report, btf_inspect_t *out)
{
  btf_inspect_t in;
  btf_error_t e = {0};
  if (out) memset(out, 0, sizeof *out);
  if (btf_inspect_data(b, &in, &e)) {
    if (report) fprintf(report, "  %s: inspection failed: %s\n", who, e.msg);
    BTF_WARN("inspect", "%s: inspection failed: %s", who, e.msg);
    return NULL;
  }
  if (out) *out = in;
  if (!btf_inspect_flawed(&in)) {
    if (report) fprintf(report, "  %s: inspection: clean\n", who);
  } else {
    /* said in full: the reader must see what the fit was given
     * (docs/data.md says what it does with each flaw) */
    if (report)
      fprintf(report, "  %s: inspection: %lld NaN, %lld Inf, %lld negative, %lld hot entries; "
              "%d dead and %d off-scale views of %d\n", who, in.nan, in.inf, in.negative, in.hot,
              in.dead_views, in.scaled_views, in.views);
    BTF_WARN("train", "%s is flawed: %lld non-finite, %lld negative, %lld hot entries, %d dead "
             "and %d off-scale views (btf info on it names them)", who, in.nan + in.inf,
             in.negative, in.hot, in.dead_views, in.scaled_views);
  }
  return btf_inspect_json(&in);
}

double btf_data_noise_floor(const btf_data_t *b)
{
  json_t *j = b->provenance_json ? json_loads(b->provenance_json, 0, NULL) : NULL;
  double v = j ? json_number_value(json_object_get(j, "noise_floor")) : 0;
  json_decref(j);
  return v > 0 && isfinite(v) ? v : 0;
}

int btf_data_measured(const btf_data_t *b)
{
  json_t *j = b->provenance_json ? json_loads(b->provenance_json, 0, NULL) : NULL;
  const int m = j && json_is_string(json_object_get(j, "importer"));
  json_decref(j);
  return m;
}
