/* schedule.c — ordering a selection into rig steps, and the schedule file.
 *
 * Model (DESIGN §3, patterns.h): steps {rotation, pattern, exposures_s[]},
 * grouped by rotation, rotations in the order of the shortest turntable
 * walk from home (0°), patterns ascending within a rotation. With passes
 * P > 1 (an extension of DESIGN §3's order; the file format is unchanged)
 * that walk is made P times, back and forth, pass p taking patterns p,
 * p+P, ... of each rotation: a scan cut short after the first pass has
 * seen every rotation. Angles are
 * taken mod 360 and the distance between two is the circular one (the table
 * turns either way). The predicted time is the sum of the per-step times
 * (opts.step_time, or the placeholder model: exposures + readout each,
 * one LED switch, and when the rotation changes |Δangle| / speed + settle).
 *
 * File: one JSON object,
 *   {"format": "btfd-schedule", "version": 1,
 *    "rig_fingerprint": "16 hex", "basis_fingerprint": "16 hex",
 *    "n_led": L, "rotations_deg": [n_rot], "code": "name",
 *    "lambda": λ, "kappa": κ, "patterns": [[led, ...], ...],
 *    "steps": [{"rotation": r, "pattern": p, "exposures_s": [..]
 *               [, "brightness": [pred_max, pred_low]]}, ...],
 *    "predicted_time_s": t}
 * A step's "brightness" (the prediction sim.h's auto exposure meters the
 * sample against) is written when the schedule has one; a file without it
 * reads as NaN, so older schedules keep their exposures as planned.
 * Doubles are written with 17 significant digits, so a round trip is exact.
 * The reader is strict: a schedule drives hardware, so anything unexpected
 * is refused with the offending field named.
 */
#include "patterns/patterns.h"
#include "solver/solver.h"

#include <errno.h>
#include <inttypes.h>
#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

void btf_sched_opts_default(btf_sched_opts_t *o)
{
  memset(o, 0, sizeof *o);
  o->fixed_exposure_s = 0.1;
  o->readout_s = 0.05;
  o->led_switch_s = 0.01;
  o->turn_deg_s = 10;
  o->turn_settle_s = 1;
  o->passes = 1;
}

uint64_t btf_sched_basis_fingerprint(const float *U, int n_lv, int d, const float *sigma)
{
  int32_t dims[2] = {n_lv, d};
  uint64_t h = btf_fnv1a(BTF_FNV1A_BASIS, dims, sizeof dims);
  if (U) h = btf_fnv1a(h, U, (size_t)n_lv * d * sizeof(float));
  for (int k = 0; k < d; k++) {
    float v = sigma ? sigma[k] : 1.0f;
    h = btf_fnv1a(h, &v, sizeof v);
  }
  return h;
}

static double norm360(double a)
{
  a = fmod(a, 360.0);
  return a < 0 ? a + 360.0 : a;
}
static double circ(double a, double b)
{
  double x = fabs(norm360(a) - norm360(b));
  return x > 180 ? 360 - x : x;
}

static int cmp_rot(const void *a, const void *b, void *arg)
{
  const btf_rig_t *rig = arg;
  double x = norm360(rig->rot_deg[*(const int *)a]);
  double y = norm360(rig->rot_deg[*(const int *)b]);
  return (x > y) - (x < y);
}

static double walk(const btf_rig_t *rig, const int *ord, int n)
{
  double t = 0, at = 0;
  for (int i = 0; i < n; i++) {
    t += circ(at, rig->rot_deg[ord[i]]);
    at = rig->rot_deg[ord[i]];
  }
  return t;
}

int btf_sched_order(const btf_rig_t *rig, int *rots, int n, double *travel_deg)
{
  if (!rig || (!rots && n > 0) || n < 0)
    return BTF_EINVAL;
  /* distinct, then ascending angle in [0, 360) */
  int m = 0;
  for (int i = 0; i < n; i++) {
    if (rots[i] < 0 || rots[i] >= rig->n_rot)
      return BTF_ERANGE;
    int dup = 0;
    for (int j = 0; j < m; j++)
      dup |= rots[j] == rots[i];
    if (!dup)
      rots[m++] = rots[i];
  }
  qsort_r(rots, m, sizeof(int), cmp_rot, (void *)rig);
  int *cand = malloc(sizeof(int) * (m + 1)), *best = malloc(sizeof(int) * (m + 1));
  if (!cand || !best) {
    free(cand), free(best);
    return BTF_ENOMEM;
  }
  double bt = INFINITY;
  for (int j = 0; j <= m; j++)
    for (int dir = 0; dir < 2; dir++) {
      int k = 0;
      if (dir == 0) { /* up to the j-th, back, then down from the top */
        for (int i = 0; i < j; i++)
          cand[k++] = rots[i];
        for (int i = m - 1; i >= j; i--)
          cand[k++] = rots[i];
      } else {
        for (int i = m - 1; i >= j; i--)
          cand[k++] = rots[i];
        for (int i = 0; i < j; i++)
          cand[k++] = rots[i];
      }
      double t = walk(rig, cand, m);
      if (t < bt - 1e-12) {
        bt = t;
        memcpy(best, cand, sizeof(int) * m);
      }
    }
  memcpy(rots, best, sizeof(int) * m);
  free(cand), free(best);
  if (travel_deg)
    *travel_deg = m ? bt : 0;
  return m;
}

static double default_step_time(const btf_sched_opts_t *o, const btf_rig_t *rig,
                                const btf_sched_step_t *prev, const btf_sched_step_t *st)
{
  double t = o->led_switch_s;
  for (int e = 0; e < st->n_exp; e++)
    t += st->exposures_s[e] + o->readout_s;
  double from = prev ? rig->rot_deg[prev->rot] : 0.0;
  double mv = circ(from, rig->rot_deg[st->rot]);
  if (mv > 1e-9)
    t += mv / o->turn_deg_s + o->turn_settle_s;
  return t;
}

void btf_sched_free(btf_schedule_t *s)
{
  if (!s)
    return;
  free(s->rot_deg);
  btf_free(s->P);
  free(s->steps);
  memset(s, 0, sizeof *s);
}

int btf_sched_append(const btf_schedule_t *a, const btf_schedule_t *b, btf_schedule_t *out,
                     btf_error_t *err)
{
  memset(out, 0, sizeof *out);
  if (a->rig_fp != b->rig_fp || a->basis_fp != b->basis_fp || a->n_led != b->n_led ||
      a->n_rot != b->n_rot)
    return btf_error_set(err, BTF_EMISMATCH, "schedule append: the two schedules are for "
                         "another rig or basis");
  for (int r = 0; r < a->n_rot; r++)
    if (a->rot_deg[r] != b->rot_deg[r])
      return btf_error_set(err, BTF_EMISMATCH, "schedule append: other rotations");
  const int same = a->n_pat == b->n_pat &&
                   !memcmp(a->P, b->P, sizeof(float) * (size_t)a->n_pat * a->n_led);
  const int n_pat = same ? a->n_pat : a->n_pat + b->n_pat, n = a->n_steps + b->n_steps;
  out->rot_deg = malloc(sizeof(double) * (size_t)a->n_rot);
  out->P = btf_alloc(sizeof(float) * (size_t)n_pat * a->n_led);
  out->steps = malloc(sizeof *out->steps * (size_t)(n ? n : 1));
  if (!out->rot_deg || !out->P || !out->steps) {
    btf_sched_free(out);
    return btf_error_set(err, BTF_ENOMEM, "schedule append: out of memory");
  }
  out->rig_fp = a->rig_fp, out->basis_fp = a->basis_fp;
  out->n_led = a->n_led, out->n_rot = a->n_rot, out->n_pat = n_pat;
  memcpy(out->rot_deg, a->rot_deg, sizeof(double) * (size_t)a->n_rot);
  memcpy(out->P, a->P, sizeof(float) * (size_t)a->n_pat * a->n_led);
  if (!same)
    memcpy(out->P + (size_t)a->n_pat * a->n_led, b->P, sizeof(float) * (size_t)b->n_pat * b->n_led);
  if (same) snprintf(out->code_name, sizeof out->code_name, "%s", a->code_name);
  else snprintf(out->code_name, sizeof out->code_name, "%.31s+%.31s", a->code_name, b->code_name);
  out->lambda = a->lambda, out->kappa = a->kappa;
  memcpy(out->steps, a->steps, sizeof *out->steps * (size_t)a->n_steps);
  for (int k = 0; k < b->n_steps; k++) {
    out->steps[a->n_steps + k] = b->steps[k];
    if (!same) out->steps[a->n_steps + k].pat += a->n_pat;
  }
  out->n_steps = n;
  out->predicted_s = a->predicted_s + b->predicted_s;
  return 0;
}

static int cmp_int(const void *a, const void *b)
{
  int x = *(const int *)a, y = *(const int *)b;
  return (x > y) - (x < y);
}

int btf_sched_build(const btf_rig_t *rig, const btf_code_t *code, const btf_sample_t *smp,
                    int n_s, double lambda, double kappa, uint64_t basis_fp,
                    const btf_sched_opts_t *o, btf_schedule_t *out, btf_error_t *err)
{
  btf_sched_opts_t def;
  if (!o) {
    btf_sched_opts_default(&def);
    o = &def;
  }
  if (!rig || !code || !code->P || !smp || !out || n_s < 1)
    return btf_error_set(err, BTF_EINVAL, "schedule: NULL argument or n_s %d < 1", n_s);
  if (code->n_led != rig->n_led)
    return btf_error_set(err, BTF_EMISMATCH, "schedule: code has %d LEDs, rig %d", code->n_led,
                         rig->n_led);
  if (!o->exposure && !(o->fixed_exposure_s > 0 && isfinite(o->fixed_exposure_s)))
    return btf_error_set(err, BTF_EINVAL, "schedule: fixed exposure %g s", o->fixed_exposure_s);
  if (!o->step_time && !(o->turn_deg_s > 0))
    return btf_error_set(err, BTF_EINVAL, "schedule: turntable speed %g deg/s", o->turn_deg_s);
  memset(out, 0, sizeof *out);
  int *rots = malloc(sizeof(int) * n_s), *pats = malloc(sizeof(int) * n_s);
  out->steps = calloc(n_s, sizeof *out->steps);
  out->rot_deg = malloc(sizeof(double) * rig->n_rot);
  out->P = btf_alloc(sizeof(float) * (size_t)code->n_pat * code->n_led);
  int rc = 0;
  if (!rots || !pats || !out->steps || !out->rot_deg || !out->P) {
    rc = btf_error_set(err, BTF_ENOMEM, "schedule: %d steps", n_s);
    goto fail;
  }
  for (int i = 0; i < n_s; i++) {
    if (smp[i].rot < 0 || smp[i].rot >= rig->n_rot || smp[i].pat < 0 || smp[i].pat >= code->n_pat) {
      rc = btf_error_set(err, BTF_ERANGE, "schedule: sample %d (rot %d, pattern %d) out of range",
                         i, smp[i].rot, smp[i].pat);
      goto fail;
    }
    for (int j = 0; j < i; j++)
      if (smp[j].rot == smp[i].rot && smp[j].pat == smp[i].pat) {
        rc = btf_error_set(err, BTF_EINVAL, "schedule: samples %d and %d are both (rot %d, pattern %d)",
                           j, i, smp[i].rot, smp[i].pat);
        goto fail;
      }
    rots[i] = smp[i].rot;
  }
  int nr = btf_sched_order(rig, rots, n_s, NULL);
  const int n_pass = o->passes > 1 ? o->passes : 1;
  int k = 0;
  for (int pass = 0; pass < n_pass; pass++)
  for (int q = 0; q < nr; q++) {
    /* odd passes walk the route back from where the last one ended */
    const int r = pass % 2 ? nr - 1 - q : q;
    int np = 0;
    for (int i = 0; i < n_s; i++)
      if (smp[i].rot == rots[r])
        pats[np++] = smp[i].pat;
    qsort(pats, np, sizeof(int), cmp_int);
    for (int i = pass; i < np; i += n_pass, k++) {
      btf_sched_step_t *st = &out->steps[k];
      st->rot = rots[r];
      st->pat = pats[i];
      st->pred_max = st->pred_low = NAN;
      if (o->brightness) {
        rc = o->brightness(o->brightness_user, rig, code, st->rot, st->pat, &st->pred_max,
                           &st->pred_low);
        if (!rc && !(st->pred_max > 0 && st->pred_low > 0 && isfinite(st->pred_max) &&
                     isfinite(st->pred_low)))
          rc = BTF_ERANGE;
        if (rc) {
          rc = btf_error_set(err, rc < 0 ? rc : BTF_EINVAL,
                             "schedule: brightness prediction failed at (rot %d, pattern %d)",
                             st->rot, st->pat);
          goto fail;
        }
      }
      if (o->exposure) {
        st->n_exp = 0;
        rc = o->exposure(o->exposure_user, rig, code, st->rot, st->pat, st->exposures_s, &st->n_exp);
        if (rc) {
          rc = btf_error_set(err, rc < 0 ? rc : BTF_EINVAL,
                             "schedule: exposure planner failed at (rot %d, pattern %d)", st->rot, st->pat);
          goto fail;
        }
        if (st->n_exp < 1 || st->n_exp > BTF_SCHED_MAX_EXP) {
          rc = btf_error_set(err, BTF_ERANGE, "schedule: planner gave %d exposures (1..%d)",
                             st->n_exp, BTF_SCHED_MAX_EXP);
          goto fail;
        }
        for (int e = 0; e < st->n_exp; e++)
          if (!(st->exposures_s[e] > 0 && isfinite(st->exposures_s[e]))) {
            rc = btf_error_set(err, BTF_ERANGE, "schedule: planner exposure %g s at (rot %d, pattern %d)",
                               st->exposures_s[e], st->rot, st->pat);
            goto fail;
          }
      } else {
        st->n_exp = 1;
        st->exposures_s[0] = o->fixed_exposure_s;
      }
    }
  }
  out->n_steps = n_s;
  double t = 0;
  for (int i = 0; i < n_s; i++) {
    const btf_sched_step_t *prev = i ? &out->steps[i - 1] : NULL;
    t += o->step_time ? o->step_time(o->step_time_user, rig, prev, &out->steps[i])
                      : default_step_time(o, rig, prev, &out->steps[i]);
  }
  out->predicted_s = t;
  out->rig_fp = btf_rig_fingerprint(rig);
  out->basis_fp = basis_fp;
  out->n_led = rig->n_led;
  out->n_rot = rig->n_rot;
  out->n_pat = code->n_pat;
  memcpy(out->rot_deg, rig->rot_deg, sizeof(double) * rig->n_rot);
  memcpy(out->P, code->P, sizeof(float) * (size_t)code->n_pat * code->n_led);
  snprintf(out->code_name, sizeof out->code_name, "%s", code->name);
  out->lambda = lambda;
  out->kappa = kappa;
  free(rots), free(pats);
  return 0;
fail:
  free(rots), free(pats);
  btf_sched_free(out);
  return rc;
}

static int has_pred(const btf_sched_step_t *st)
{
  return st->pred_max > 0 && st->pred_low > 0 && isfinite(st->pred_max) &&
         isfinite(st->pred_low);
}

static json_t *jreal(double v)
{
  /* JSON has no Inf/NaN: a non-finite κ is written as null */
  return isfinite(v) ? json_real(v) : json_null();
}

int btf_sched_write(const char *path, const btf_schedule_t *s, btf_error_t *err)
{
  if (!path || !s || !s->steps || !s->P || !s->rot_deg)
    return btf_error_set(err, BTF_EINVAL, "schedule write: NULL argument");
  char fp[2][17];
  snprintf(fp[0], 17, "%016" PRIx64, s->rig_fp);
  snprintf(fp[1], 17, "%016" PRIx64, s->basis_fp);
  json_t *root = json_object(), *rd = json_array(), *pats = json_array(), *steps = json_array();
  for (int r = 0; r < s->n_rot; r++)
    json_array_append_new(rd, json_real(s->rot_deg[r]));
  for (int p = 0; p < s->n_pat; p++) {
    json_t *l = json_array();
    for (int j = 0; j < s->n_led; j++)
      if (s->P[(size_t)p * s->n_led + j] != 0.0f)
        json_array_append_new(l, json_integer(j));
    json_array_append_new(pats, l);
  }
  for (int i = 0; i < s->n_steps; i++) {
    json_t *e = json_array();
    for (int k = 0; k < s->steps[i].n_exp; k++)
      json_array_append_new(e, json_real(s->steps[i].exposures_s[k]));
    json_t *jst = json_pack("{s:i,s:i,s:o}", "rotation", s->steps[i].rot, "pattern",
                            s->steps[i].pat, "exposures_s", e);
    if (has_pred(&s->steps[i]))
      json_object_set_new(jst, "brightness",
                          json_pack("[ff]", s->steps[i].pred_max, s->steps[i].pred_low));
    json_array_append_new(steps, jst);
  }
  json_object_set_new(root, "format", json_string("btfd-schedule"));
  json_object_set_new(root, "version", json_integer(1));
  json_object_set_new(root, "rig_fingerprint", json_string(fp[0]));
  json_object_set_new(root, "basis_fingerprint", json_string(fp[1]));
  json_object_set_new(root, "n_led", json_integer(s->n_led));
  json_object_set_new(root, "rotations_deg", rd);
  json_object_set_new(root, "code", json_string(s->code_name));
  json_object_set_new(root, "lambda", jreal(s->lambda));
  json_object_set_new(root, "kappa", jreal(s->kappa));
  json_object_set_new(root, "patterns", pats);
  json_object_set_new(root, "steps", steps);
  json_object_set_new(root, "predicted_time_s", jreal(s->predicted_s));
  char tmp[4096];
  if (snprintf(tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp) {
    json_decref(root);
    return btf_error_set(err, BTF_EINVAL, "schedule write: path too long");
  }
  int jr = json_dump_file(root, tmp, JSON_INDENT(1) | JSON_REAL_PRECISION(17) | JSON_PRESERVE_ORDER);
  json_decref(root);
  if (jr || btf_fsync_path(tmp) || rename(tmp, path)) {
    int e = errno;
    remove(tmp);
    return btf_error_set(err, BTF_EIO, "schedule write: %s: %s", path, strerror(e));
  }
  return 0;
}

static int need(json_t *o, const char *key, int type, json_t **v, btf_error_t *err)
{
  *v = json_object_get(o, key);
  if (!*v)
    return btf_error_set(err, BTF_EFORMAT, "schedule: missing \"%s\"", key);
  int ok = type == JSON_REAL ? json_is_number(*v) : (int)json_typeof(*v) == type;
  if (!ok)
    return btf_error_set(err, BTF_EFORMAT, "schedule: \"%s\" has the wrong type", key);
  return 0;
}

static int hex64(const char *s, uint64_t *v)
{
  if (strlen(s) != 16)
    return -1;
  for (int i = 0; i < 16; i++)
    if (!strchr("0123456789abcdef", s[i]))
      return -1;
  *v = strtoull(s, NULL, 16);
  return 0;
}

int btf_sched_from_json(const char *text, btf_schedule_t *s, btf_error_t *err)
{
  if (!text || !s)
    return btf_error_set(err, BTF_EINVAL, "schedule: NULL argument");
  memset(s, 0, sizeof *s);
  json_error_t je;
  json_t *root = json_loads(text, JSON_REJECT_DUPLICATES, &je);
  if (!root)
    return btf_error_set(err, BTF_EFORMAT, "schedule: JSON line %d: %s", je.line, je.text);
  int rc = 0;
  json_t *v;
  static const char *keys[] = {"format", "version", "rig_fingerprint", "basis_fingerprint",
                               "n_led", "rotations_deg", "code", "lambda", "kappa", "patterns",
                               "steps", "predicted_time_s"};
  if (!json_is_object(root)) {
    rc = btf_error_set(err, BTF_EFORMAT, "schedule: top level is not an object");
    goto fail;
  }
  const char *key;
  json_object_foreach(root, key, v) {
    int known = 0;
    for (size_t i = 0; i < sizeof keys / sizeof *keys; i++)
      known |= !strcmp(key, keys[i]);
    if (!known) {
      rc = btf_error_set(err, BTF_EFORMAT, "schedule: unknown key \"%s\"", key);
      goto fail;
    }
  }
  if ((rc = need(root, "format", JSON_STRING, &v, err)))
    goto fail;
  if (strcmp(json_string_value(v), "btfd-schedule")) {
    rc = btf_error_set(err, BTF_EFORMAT, "schedule: format \"%s\" is not btfd-schedule", json_string_value(v));
    goto fail;
  }
  if ((rc = need(root, "version", JSON_INTEGER, &v, err)))
    goto fail;
  if (json_integer_value(v) != 1) {
    rc = btf_error_set(err, BTF_EUNSUPPORTED, "schedule: version %lld (this build reads 1)",
                       (long long)json_integer_value(v));
    goto fail;
  }
  const char *fpk[2] = {"rig_fingerprint", "basis_fingerprint"};
  for (int i = 0; i < 2; i++) {
    if ((rc = need(root, fpk[i], JSON_STRING, &v, err)))
      goto fail;
    if (hex64(json_string_value(v), i ? &s->basis_fp : &s->rig_fp)) {
      rc = btf_error_set(err, BTF_EFORMAT, "schedule: \"%s\" is not 16 lower-case hex digits", fpk[i]);
      goto fail;
    }
  }
  if ((rc = need(root, "n_led", JSON_INTEGER, &v, err)))
    goto fail;
  s->n_led = (int)json_integer_value(v);
  if (s->n_led < 1 || s->n_led > 100000) {
    rc = btf_error_set(err, BTF_ERANGE, "schedule: n_led %d", s->n_led);
    goto fail;
  }
  if ((rc = need(root, "rotations_deg", JSON_ARRAY, &v, err)))
    goto fail;
  s->n_rot = (int)json_array_size(v);
  if (s->n_rot < 1) {
    rc = btf_error_set(err, BTF_ERANGE, "schedule: no rotations");
    goto fail;
  }
  s->rot_deg = malloc(sizeof(double) * s->n_rot);
  if (!s->rot_deg) {
    rc = btf_error_set(err, BTF_ENOMEM, "schedule: rotations");
    goto fail;
  }
  for (int r = 0; r < s->n_rot; r++) {
    json_t *a = json_array_get(v, r);
    if (!json_is_number(a) || !isfinite(json_number_value(a))) {
      rc = btf_error_set(err, BTF_EFORMAT, "schedule: rotations_deg[%d] is not a number", r);
      goto fail;
    }
    s->rot_deg[r] = json_number_value(a);
  }
  if ((rc = need(root, "code", JSON_STRING, &v, err)))
    goto fail;
  snprintf(s->code_name, sizeof s->code_name, "%s", json_string_value(v));
  const char *rk[3] = {"lambda", "kappa", "predicted_time_s"};
  double *rv[3] = {&s->lambda, &s->kappa, &s->predicted_s};
  for (int i = 0; i < 3; i++) {
    v = json_object_get(root, rk[i]);
    if (!v) {
      rc = btf_error_set(err, BTF_EFORMAT, "schedule: missing \"%s\"", rk[i]);
      goto fail;
    }
    if (json_is_null(v) && i == 1) {
      s->kappa = INFINITY; /* written as null when not finite */
      continue;
    }
    if (!json_is_number(v) || !(json_number_value(v) >= 0) || !isfinite(json_number_value(v))) {
      rc = btf_error_set(err, BTF_EFORMAT, "schedule: \"%s\" is not a finite number >= 0", rk[i]);
      goto fail;
    }
    *rv[i] = json_number_value(v);
  }
  if ((rc = need(root, "patterns", JSON_ARRAY, &v, err)))
    goto fail;
  s->n_pat = (int)json_array_size(v);
  if (s->n_pat < 1) {
    rc = btf_error_set(err, BTF_ERANGE, "schedule: no patterns");
    goto fail;
  }
  s->P = btf_calloc((size_t)s->n_pat * s->n_led, sizeof(float));
  if (!s->P) {
    rc = btf_error_set(err, BTF_ENOMEM, "schedule: %d patterns", s->n_pat);
    goto fail;
  }
  for (int p = 0; p < s->n_pat; p++) {
    json_t *l = json_array_get(v, p);
    if (!json_is_array(l) || json_array_size(l) < 1) {
      rc = btf_error_set(err, BTF_EFORMAT, "schedule: patterns[%d] is not a non-empty LED list", p);
      goto fail;
    }
    long last = -1;
    for (size_t j = 0; j < json_array_size(l); j++) {
      json_t *x = json_array_get(l, j);
      long led = json_is_integer(x) ? (long)json_integer_value(x) : -2;
      if (led < 0 || led >= s->n_led || led <= last) {
        rc = btf_error_set(err, BTF_EFORMAT,
                           "schedule: patterns[%d][%zu] is not an LED index in 0..%d above the previous",
                           p, j, s->n_led - 1);
        goto fail;
      }
      last = led;
      s->P[(size_t)p * s->n_led + led] = 1.0f;
    }
  }
  if ((rc = need(root, "steps", JSON_ARRAY, &v, err)))
    goto fail;
  s->n_steps = (int)json_array_size(v);
  if (s->n_steps < 1) {
    rc = btf_error_set(err, BTF_ERANGE, "schedule: no steps");
    goto fail;
  }
  s->steps = calloc(s->n_steps, sizeof *s->steps);
  if (!s->steps) {
    rc = btf_error_set(err, BTF_ENOMEM, "schedule: %d steps", s->n_steps);
    goto fail;
  }
  for (int i = 0; i < s->n_steps; i++) {
    json_t *st = json_array_get(v, i), *r, *p, *e, *b = NULL;
    size_t n_keys = json_is_object(st) ? json_object_size(st) : 0;
    if (n_keys == 4) b = json_object_get(st, "brightness");
    if ((n_keys != 3 && !b) || !json_is_integer(r = json_object_get(st, "rotation")) ||
        !json_is_integer(p = json_object_get(st, "pattern")) ||
        !json_is_array(e = json_object_get(st, "exposures_s"))) {
      rc = btf_error_set(err, BTF_EFORMAT,
                         "schedule: steps[%d] is not {rotation, pattern, exposures_s[, "
                         "brightness]} exactly", i);
      goto fail;
    }
    btf_sched_step_t *o = &s->steps[i];
    o->pred_max = o->pred_low = NAN;
    if (b) {
      json_t *b0 = json_array_get(b, 0), *b1 = json_array_get(b, 1);
      o->pred_max = json_is_number(b0) ? json_number_value(b0) : NAN;
      o->pred_low = json_is_number(b1) ? json_number_value(b1) : NAN;
      if (!json_is_array(b) || json_array_size(b) != 2 || !has_pred(o)) {
        rc = btf_error_set(err, BTF_EFORMAT,
                           "schedule: steps[%d].brightness is not [max, low] with 0 < values", i);
        goto fail;
      }
    }
    o->rot = (int)json_integer_value(r);
    o->pat = (int)json_integer_value(p);
    if (json_integer_value(r) < 0 || json_integer_value(r) >= s->n_rot) {
      rc = btf_error_set(err, BTF_ERANGE, "schedule: steps[%d].rotation %lld not in 0..%d", i,
                         (long long)json_integer_value(r), s->n_rot - 1);
      goto fail;
    }
    if (json_integer_value(p) < 0 || json_integer_value(p) >= s->n_pat) {
      rc = btf_error_set(err, BTF_ERANGE, "schedule: steps[%d].pattern %lld not in 0..%d", i,
                         (long long)json_integer_value(p), s->n_pat - 1);
      goto fail;
    }
    o->n_exp = (int)json_array_size(e);
    if (o->n_exp < 1 || o->n_exp > BTF_SCHED_MAX_EXP) {
      rc = btf_error_set(err, BTF_ERANGE, "schedule: steps[%d] has %d exposures (1..%d)", i,
                         o->n_exp, BTF_SCHED_MAX_EXP);
      goto fail;
    }
    for (int k = 0; k < o->n_exp; k++) {
      json_t *x = json_array_get(e, k);
      double t = json_is_number(x) ? json_number_value(x) : NAN;
      if (!(t > 0) || !isfinite(t)) {
        rc = btf_error_set(err, BTF_ERANGE, "schedule: steps[%d].exposures_s[%d] is not a time > 0", i, k);
        goto fail;
      }
      o->exposures_s[k] = t;
    }
    for (int j = 0; j < i; j++)
      if (s->steps[j].rot == o->rot && s->steps[j].pat == o->pat) {
        rc = btf_error_set(err, BTF_EFORMAT, "schedule: steps[%d] repeats steps[%d]", i, j);
        goto fail;
      }
  }
  json_decref(root);
  return 0;
fail:
  json_decref(root);
  btf_sched_free(s);
  return rc;
}

int btf_sched_read(const char *path, btf_schedule_t *s, btf_error_t *err)
{
  if (!path || !s)
    return btf_error_set(err, BTF_EINVAL, "schedule read: NULL argument");
  FILE *f = fopen(path, "rb");
  if (!f)
    return btf_error_set(err, BTF_EIO, "schedule read: %s: %s", path, strerror(errno));
  size_t cap = 1 << 16, n = 0;
  char *buf = malloc(cap + 1);
  size_t got;
  while (buf && (got = fread(buf + n, 1, cap - n, f)) > 0) {
    n += got;
    if (n == cap) {
      char *nb = cap < (1u << 28) ? realloc(buf, 2 * cap + 1) : NULL;
      if (!nb) {
        free(buf);
        buf = NULL;
        break;
      }
      buf = nb;
      cap *= 2;
    }
  }
  int ioerr = ferror(f);
  fclose(f);
  if (!buf)
    return btf_error_set(err, BTF_ENOMEM, "schedule read: %s too large", path);
  if (ioerr) {
    free(buf);
    return btf_error_set(err, BTF_EIO, "schedule read: %s: read error", path);
  }
  buf[n] = 0;
  int rc = btf_sched_from_json(buf, s, err);
  free(buf);
  if (rc && err) {
    char m[sizeof err->msg];
    snprintf(m, sizeof m, "%.200s: %.300s", path, err->msg);
    memcpy(err->msg, m, sizeof m);
  }
  return rc;
}

/* Rows of S M U for one step. Sums run in float64 and are rounded once, so
 * a pattern lighting 100 LEDs loses no more than one rounding per entry
 * (U entries of mixed sign cancel). Cost n_cam * k * d for k lit LEDs. */
int btf_sched_rows(const btf_schedule_t *s, const btf_rig_t *rig, const float *U, int d,
                   int step, float *a, btf_error_t *err)
{
  if (!s || !rig || !U || !a || d < 1)
    return btf_error_set(err, BTF_EINVAL, "schedule rows: NULL argument or d %d < 1", d);
  if (step < 0 || step >= s->n_steps)
    return btf_error_set(err, BTF_ERANGE, "schedule rows: step %d outside 0..%d", step,
                         s->n_steps - 1);
  if (s->n_led != rig->n_led || s->n_rot != rig->n_rot)
    return btf_error_set(err, BTF_EMISMATCH,
                         "schedule rows: schedule is for %d LEDs x %d rotations, rig has %d x %d",
                         s->n_led, s->n_rot, rig->n_led, rig->n_rot);
  const btf_sched_step_t *st = &s->steps[step];
  if (st->rot < 0 || st->rot >= rig->n_rot || st->pat < 0 || st->pat >= s->n_pat)
    return btf_error_set(err, BTF_ERANGE, "schedule rows: step %d (rot %d, pattern %d) out of range",
                         step, st->rot, st->pat);
  double *acc = malloc(sizeof(double) * d);
  if (!acc) return btf_error_set(err, BTF_ENOMEM, "schedule rows: out of memory");
  const float *p = s->P + (size_t)st->pat * s->n_led;
  for (int cam = 0; cam < rig->n_cam; cam++) {
    for (int k = 0; k < d; k++) acc[k] = 0;
    for (int led = 0; led < s->n_led; led++) {
      if (p[led] == 0) continue;
      const float *u = U + (size_t)btf_rig_lv(rig, st->rot, cam, led) * d;
      for (int k = 0; k < d; k++) acc[k] += (double)p[led] * u[k];
    }
    for (int k = 0; k < d; k++) a[(size_t)cam * d + k] = (float)acc[k];
  }
  free(acc);
  return 0;
}

uint64_t btf_sched_fingerprint(const btf_schedule_t *sc)
{
  uint64_t h = BTF_FNV1A_BASIS;
#define FNV_BYTES(ptr, len) (h = btf_fnv1a(h, (ptr), (size_t)(len)))
  FNV_BYTES(&sc->rig_fp, sizeof sc->rig_fp);
  FNV_BYTES(&sc->basis_fp, sizeof sc->basis_fp);
  int32_t dims[4] = {sc->n_led, sc->n_rot, sc->n_pat, sc->n_steps};
  FNV_BYTES(dims, sizeof dims);
  FNV_BYTES(sc->P, sizeof(float) * (size_t)sc->n_pat * sc->n_led);
  for (int k = 0; k < sc->n_steps; k++) {
    const btf_sched_step_t *st = &sc->steps[k];
    int32_t v[3] = {st->rot, st->pat, st->n_exp};
    FNV_BYTES(v, sizeof v);
    FNV_BYTES(st->exposures_s, sizeof(double) * (size_t)st->n_exp);
    /* only when present, so a schedule without predictions keeps the
     * fingerprint its frames were spooled under */
    if (has_pred(st)) {
      double pb[2] = {st->pred_max, st->pred_low};
      FNV_BYTES(pb, sizeof pb);
    }
  }
#undef FNV_BYTES
  return h;
}

int btf_sched_logmux_rows(const btf_schedule_t *s, const btf_rig_t *rig, const int *steps, int n,
                          btf_logmux_rows_t *rows, btf_error_t *err)
{
  memset(rows, 0, sizeof *rows);
  if (!s || !rig || n < 0 || n > s->n_steps || !s->P)
    return btf_error_set(err, BTF_EINVAL, "schedule: %d steps for the log-basis rows", n);
  const int nc = rig->n_cam;
  size_t nnz = 0;
  for (int a = 0; a < n; a++) {
    int k = steps ? steps[a] : a;
    if (k < 0 || k >= s->n_steps)
      return btf_error_set(err, BTF_EINVAL, "schedule: step %d outside 0..%d", k, s->n_steps - 1);
    const float *P = s->P + (size_t)s->steps[k].pat * s->n_led;
    for (int l = 0; l < s->n_led; l++) nnz += P[l] != 0;
  }
  nnz *= nc;
  int m = n * nc, *ptr = malloc(sizeof(int) * (m + 1)), *lv = malloc(sizeof(int) * (nnz ? nnz : 1));
  float *w = malloc(sizeof(float) * (nnz ? nnz : 1));
  if (!ptr || !lv || !w) {
    free(ptr), free(lv), free(w);
    return btf_error_set(err, BTF_ENOMEM, "schedule: out of memory for the log-basis rows");
  }
  int q = 0;
  for (int a = 0; a < n; a++) {
    const btf_sched_step_t *st = &s->steps[steps ? steps[a] : a];
    const float *P = s->P + (size_t)st->pat * s->n_led;
    for (int cam = 0; cam < nc; cam++) {
      ptr[a * nc + cam] = q;
      for (int l = 0; l < s->n_led; l++)
        if (P[l] != 0) {
          lv[q] = btf_rig_lv(rig, st->rot, cam, l);
          w[q++] = P[l];
        }
    }
  }
  ptr[m] = q;
  *rows = (btf_logmux_rows_t){m, ptr, lv, w, NULL};
  return 0;
}

void btf_sched_logmux_rows_free(btf_logmux_rows_t *rows)
{
  free((void *)rows->ptr);
  free((void *)rows->lv);
  free((void *)rows->w);
  memset(rows, 0, sizeof *rows);
}
