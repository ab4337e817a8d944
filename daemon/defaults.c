/* defaults.c — first-use basis and schedule (see defaults.h for the cache).
 *
 * Training. train_count leathers of sim/ (seeds btf_sim_sample_seed("leather",
 * train_seed, k), k = 0.., which never equal the simulated rig's own
 * material unless configured so) are rendered one at a time in memory,
 * each fitted by the fast relative-L2 WLRA at rank c, and the per-material
 * bases merged to d columns: solver/train.h's btf_train_basis, the training
 * `btf train` runs. Only the n_lv x c bases are kept, so memory is one
 * material (80 MB at `small`) plus the bases.
 *
 * Brightness for exposure planning: model.h's brightness table
 * (btf_expo_table, planned through patterns/plan.h as `btf eval` and `btf
 * plan --db` plan) of the code's
 * candidates over the same leathers, while each is in memory. A code whose
 * table is missing renders the leathers again for the table alone: a new
 * code never retrains the basis, so schedules planned on it stay valid.
 * It is measured data of the class, not a prediction through the basis.
 * Each schedule step carries its prediction, and the executor meters the
 * sample against it (model.h's auto exposure).
 *
 * Selection: patterns/ FAST (A-optimal greedy + guided exchange) with the
 * automatic λ, ended by a trial cap (select_trials), so the default
 * schedule is the same on every machine; select_time_s is only a safety cap
 * (the log says when it, not the trial cap, ended the selection). The schedule's predicted time
 * is the rig timing model's figure (model.h's btf_timing_schedule) for the
 * preset's [timing]. */
#include "daemon/defaults.h"
#include "daemon/classes.h"
#include "config/config.h"
#include "patterns/patterns.h"
#include "patterns/plan.h"
#include "sim/sim.h"
#include "simscan/simscan.h"
#include "solver/solver.h"
#include "solver/train.h"

#include <cblas.h>
#include <errno.h>
#include <jansson.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

/* The brightness file's kind: older caches (a minimum of the low
 * quantiles, no kind) are rebuilt under the new name, never misread. */
#define EXPO_TABLE_KIND "btf_expo_table/1"
/* The estimate's calibration file beside a schedule (SCHEDULE.cal.json). */
/* /2: the log fit takes the frames' noise floors (btf_frame_t.noise_sd); a /1 file was
 * calibrated without them, so it is rebuilt, never used */
#define CAL_KIND "btfd estimate calibration/2"

static pthread_mutex_t build_mu = PTHREAD_MUTEX_INITIALIZER;
/* the fallback's turntable passes: each a share of every rotation */
#define FALLBACK_PASSES 3
/* the fallback's samples per step of the default schedule */
#define FALLBACK_FACTOR 3
static atomic_int cancelled;

void btfd_defaults_cancel(int on) { atomic_store(&cancelled, on); }

static int write_json_atomic(const char *path, json_t *j, btf_error_t *err)
{
  char *text = json_dumps(j, JSON_COMPACT);
  int rc = text ? btf_write_text_atomic(path, text, err)
                : btf_error_set(err, BTF_ENOMEM, "%s: out of memory", path);
  free(text);
  return rc;
}

static int write_table(const char *path, const btfd_config_t *cfg, const btf_rig_t *rig,
                       const btf_expo_table_t *t, btf_error_t *err)
{
  size_t n_cand = (size_t)rig->n_rot * t->n_pat;
  json_t *j = json_object(), *jm = json_array(), *jl = json_array();
  for (size_t k = 0; k < n_cand; k++) {
    json_array_append_new(jm, json_real(t->max[k]));
    json_array_append_new(jl, json_real(t->low[k]));
  }
  json_object_set_new(j, "kind", json_string(EXPO_TABLE_KIND));
  json_object_set_new(j, "code", json_string(cfg->code));
  json_object_set_new(j, "n_rot", json_integer(rig->n_rot));
  json_object_set_new(j, "n_pat", json_integer(t->n_pat));
  json_object_set_new(j, "materials", json_integer(t->n_mat));
  json_object_set_new(j, "low_quantile", json_real(cfg->expo.low_frac));
  json_object_set_new(j, "max", jm);
  json_object_set_new(j, "low", jl);
  int rc = write_json_atomic(path, j, err);
  json_decref(j);
  return rc;
}

/* A class's training samples: sim/'s renderings of a built-in class
 * (train_count of them, of train_seed), or a lab's stored BTFs, one
 * loaded at a time. */
typedef struct {
  const btfd_config_t *cfg;
  const btf_rig_t *rig;
  const btfd_class_t *cls;
  btf_db_t db;                 /* a lab's */
  int n;
} samples_t;

static int samples_open(samples_t *s, const btfd_config_t *cfg, const btf_rig_t *rig,
                        const btfd_class_t *cls, btf_error_t *err)
{
  memset(s, 0, sizeof *s);
  s->cfg = cfg, s->rig = rig, s->cls = cls;
  s->n = cfg->train_count;
  if (!cls->dir[0]) return 0;
  int rc = btf_db_list(cls->dir, NULL, NULL, &s->db, err);
  if (rc) {
    char why[sizeof err->msg];
    snprintf(why, sizeof why, "%s", err->msg);
    return btf_error_set(err, rc, "class %s: %s", cls->name, why);
  }
  s->n = s->db.n;
  return 0;
}

static void samples_close(samples_t *s)
{
  if (s->cls && s->cls->dir[0]) btf_db_free(&s->db);
}

static int samples_load(const samples_t *s, int m, btf_data_t *B, btf_error_t *err)
{
  if (!s->cls->dir[0])
    return btf_sim_render(s->rig, s->cls->name,
                          btf_sim_sample_seed(s->cls->name, s->cfg->train_seed, m), B, err);
  int rc = btf_store_load(s->db.path[m], B, err);
  if (!rc && !btf_rig_equal(&B->rig, s->rig)) {
    btf_data_free(B);
    rc = btf_error_set(err, BTF_EMISMATCH, "class %s: %s has another geometry than the rig's "
                       "(%s)", s->cls->name, s->db.name[m], s->rig->name);
  }
  return rc;
}

/* The training materials for btf_train_basis, each folded into the code's
 * brightness table (tab non-NULL) while in memory. */
typedef struct {
  const samples_t *smp;
  const btf_code_t *code;
  btf_expo_table_t *tab;
} render_src_t;

static int render_source(void *user, int m, btf_data_t *B, char *name, btf_error_t *err)
{
  render_src_t *s = user;
  int rc = samples_load(s->smp, m, B, err);
  if (rc) return rc;
  if (s->tab)
    rc = btf_expo_table_fold(s->tab, s->smp->rig, s->code->P, B, s->smp->cfg->expo.low_frac, err);
  if (rc) {
    btf_data_free(B);
    return rc;
  }
  snprintf(name, BTF_NAME_MAX, "%s", B->name);
  return 0;
}

/* Renders the class's training samples once and builds what is missing:
 * the basis (basis_path non-NULL), by the one training btf train runs too
 * (solver/train.h, its product options: the sim's samples are clean, so
 * auto gives them the plain weights), and the code's brightness table
 * (bright_path non-NULL). */
static int train(const btfd_config_t *cfg, const btf_rig_t *rig, const btfd_class_t *klass,
                 const char *dir, const char *basis_path, const char *bright_path,
                 btf_error_t *err)
{
  samples_t smp;
  int rc = samples_open(&smp, cfg, rig, klass, err);
  if (rc) return rc;
  const char *cls = klass->name;
  int n = smp.n, c = cfg->rank ? cfg->rank : rig->rank_c;
  int d = cfg->dims ? cfg->dims : rig->dims_d;
  if (basis_path && (c < 1 || d < 1))
    rc = btf_error_set(err, BTF_EINVAL, "defaults: rig '%s' gives no rank/dims: set "
                       "[defaults] rank and dims", rig->name);
  else if (basis_path && (long)n * c < d)
    rc = btf_error_set(err, BTF_EINVAL, "defaults: %d samples x rank %d < dims %d: %s", n, c, d,
                       klass->dir[0] ? "add stored BTFs to the class's directory"
                                     : "raise [defaults] train_count");
  btf_code_t code = {0};
  btf_expo_table_t tab = {0};
  if (!rc) rc = btf_code_from_spec(cfg->code, rig, &code, err);
  if (!rc && bright_path) rc = btf_expo_table_init(&tab, code.name, rig->n_rot, code.n_pat, n, err);
  if (rc) {
    btf_code_free(&code);
    samples_close(&smp);
    return rc;
  }
  render_src_t src = {&smp, &code, bright_path ? &tab : NULL};
  const double t0 = btf_now_s();
  btf_factor_t f = {0};
  if (basis_path) {
    BTF_INFO("defaults", "first use: training the default basis for rig %s (class %s, %d "
             "samples, c = %d, d = %d) in %s", rig->name, cls, n, c, d, dir);
    btf_train_opts_t to;
    btf_train_opts_product(&to);
    to.wlra.rank = c;
    to.wlra.seed = cfg->train_seed;
    to.wlra.max_iter = cfg->train_iters;
    to.dims = d;
    to.cancel = &cancelled;
    to.log_what = cls;
    rc = btf_train_basis(n, render_source, &src, &to, &f, NULL, err);
    json_t *meta = rc ? NULL : json_loads(f.meta_json, 0, NULL);
    if (meta) {
      /* what the cache key says, and who trained it */
      json_object_set_new(meta, "source", json_string("btfd defaults"));
      if (!klass->dir[0])
        json_object_set_new(meta, "train_seed", json_integer((json_int_t)cfg->train_seed));
      json_object_set_new(meta, "class", json_string(cls));
      free(f.meta_json);
      f.meta_json = json_dumps(meta, JSON_COMPACT);
      json_decref(meta);
    }
    if (!rc) rc = btf_factor_write(basis_path, &f, err);
    if (!rc) BTF_INFO("defaults", "basis written to %s in %.1f s", basis_path, btf_now_s() - t0);
  } else {
    BTF_INFO("defaults", "code %s: the brightness of its patterns over the %d training %s "
             "samples (the basis stays as it is)", cfg->code, n, cls);
    for (int m = 0; m < n && !rc; m++) {
      if (atomic_load(&cancelled)) {
        rc = btf_error_set(err, BTF_ECANCELED, "defaults: training cancelled");
        break;
      }
      btf_data_t B;
      char name[BTF_NAME_MAX];
      rc = render_source(&src, m, &B, name, err);
      if (!rc) btf_data_free(&B);
    }
  }
  if (!rc && bright_path) rc = write_table(bright_path, cfg, rig, &tab, err);
  btf_factor_free(&f);
  btf_expo_table_free(&tab);
  btf_code_free(&code);
  samples_close(&smp);
  return rc;
}

/* The log-SVD basis of the final log fit, from the same leathers as the
 * relative-L2 basis (rendered again: the SVD needs them all at once, 80 MB
 * each at `small`, and a cache that has basis.exr but not logbasis.exr,
 * from before final_fit = log or from a build cut short, needs only this). */
static int train_log(const btfd_config_t *cfg, const btf_rig_t *rig, const btfd_class_t *klass,
                     const char *path, btf_error_t *err)
{
  samples_t smp;
  int rc = samples_open(&smp, cfg, rig, klass, err);
  if (rc) return rc;
  const char *cls = klass->name;
  int n = smp.n, d = cfg->dims ? cfg->dims : rig->dims_d;
  btf_data_t *B = calloc(n, sizeof *B);
  const float **D = calloc(n, sizeof *D);
  btf_logbasis_t lb = {0};
  btf_factor_t f = {0};
  rc = !B || !D ? btf_error_set(err, BTF_ENOMEM, "out of memory") : 0;
  double t0 = btf_now_s();
  BTF_INFO("defaults", "first use: training the log basis of the final fit (class %s, %d "
           "samples, d = %d; %.0f MB of renderings)", cls, n, d,
           (double)n * btf_rig_n_lv(rig) * btf_rig_n_tx(rig) * 4 / 1e6);
  for (int m = 0; m < n && !rc; m++) {
    if (atomic_load(&cancelled)) {
      rc = btf_error_set(err, BTF_ECANCELED, "defaults: training cancelled");
      break;
    }
    rc = samples_load(&smp, m, &B[m], err);
    if (rc == BTF_ENOMEM)
      btf_error_set(err, rc, "out of memory holding %d samples for the log basis: set "
                    "[defaults] final_fit = relative, or give scans a trained log_basis", n);
    D[m] = B[m].m;
  }
  if (!rc && atomic_load(&cancelled))
    rc = btf_error_set(err, BTF_ECANCELED, "defaults: training cancelled");
  if (!rc) rc = btf_logbasis_train(n, D, btf_rig_n_lv(rig), btf_rig_n_tx(rig), d, &lb, err);
  for (int m = 0; B && m < n; m++) btf_data_free(&B[m]);
  free(B);
  free(D);
  if (!rc) rc = btf_logbasis_to_factor_rig(&lb, rig, &f, err);
  if (!rc) rc = btf_factor_write(path, &f, err);
  if (!rc)
    BTF_INFO("defaults", "log basis (d = %d) written to %s in %.1f s", lb.d, path,
             btf_now_s() - t0);
  btf_factor_free(&f);
  btf_logbasis_free(&lb);
  samples_close(&smp);
  return rc;
}

static int read_brightness(const char *path, size_t n_cand, double *bmax, double *blow,
                           btf_error_t *err)
{
  json_error_t je;
  json_t *j = json_load_file(path, 0, &je);
  if (!j) return btf_error_set(err, BTF_EFORMAT, "%s: %s", path, je.text);
  json_t *jm = json_object_get(j, "max"), *jl = json_object_get(j, "low");
  const char *kind = json_string_value(json_object_get(j, "kind"));
  int rc = 0;
  if (!kind || strcmp(kind, EXPO_TABLE_KIND))
    rc = btf_error_set(err, BTF_EFORMAT, "%s: not a brightness table (kind %s)", path,
                       EXPO_TABLE_KIND);
  else if (!json_is_array(jm) || !json_is_array(jl) || json_array_size(jm) != n_cand ||
      json_array_size(jl) != n_cand)
    rc = btf_error_set(err, BTF_EFORMAT, "%s: expected %zu candidates", path, n_cand);
  for (size_t k = 0; !rc && k < n_cand; k++) {
    bmax[k] = json_number_value(json_array_get(jm, k));
    blow[k] = json_number_value(json_array_get(jl, k));
    if (!(bmax[k] > 0) || !(blow[k] > 0) || !isfinite(bmax[k]))
      rc = btf_error_set(err, BTF_EFORMAT, "%s: candidate %zu has no positive brightness",
                         path, k);
  }
  json_decref(j);
  return rc;
}

/* A class's selection of one code's samples: its basis, the code, the
 * code's brightness table and the plan hooks, as `btf plan --db` and
 * `btf eval` plan (patterns/plan.h). The bracket is btf_expo_bracket at
 * gains 1 (no frame metered yet), so a schedule's exposures and its
 * predicted rig time are what an in-class sample gets. */
typedef struct {
  const btfd_config_t *cfg;
  const btf_rig_t *rig;
  btf_factor_t f;
  btf_code_t code;
  btf_expo_table_t tab;
  btf_plan_t pl;
  unsigned char rot_ok[64];
  int n_rot_ok;
} sel_t;

static void sel_close(sel_t *c)
{
  btf_expo_table_free(&c->tab);
  btf_plan_free(&c->pl);
  btf_code_free(&c->code);
  btf_factor_free(&c->f);
}

static int sel_open(sel_t *c, const btfd_config_t *cfg, const btf_rig_t *rig,
                    const char *basis_path, const char *bright_path, btf_error_t *err)
{
  memset(c, 0, sizeof *c);
  c->cfg = cfg, c->rig = rig;
  btf_cam_model_t cam;
  btf_timing_t tim = btf_timing_default();
  int rc = btf_factor_read(basis_path, &c->f, err);
  btf_plan_init(&c->pl, rig, c->f.U, c->f.d);
  if (!rc) rc = btf_code_from_spec(cfg->code, rig, &c->code, err);
  if (!rc) rc = btf_config_rig_phys_load(cfg->preset, &cam, &tim, NULL, 0, err);
  if (!rc) rc = btf_expo_check(&cfg->expo, err);
  if (!rc) rc = btf_cam_check(&cam, err);
  if (!rc && !btf_rig_equal(&c->f.rig, rig))
    rc = btf_error_set(err, BTF_EMISMATCH, "%s: basis geometry differs from rig %s", basis_path,
                       rig->name);
  c->pl.cam = cam;
  c->pl.timing = tim;
  c->pl.expo = cfg->expo;
  c->pl.tables = &c->tab;
  c->pl.n_tables = 1;
  /* a scan's own rotations: samples only there (the brightness table still
   * covers every rotation) */
  c->n_rot_ok = rig->n_rot;
  if (cfg->rot_mask) {
    c->n_rot_ok = 0;
    for (int r = 0; r < rig->n_rot && r < 64; r++)
      c->n_rot_ok += c->rot_ok[r] = (cfg->rot_mask >> r) & 1;
  }
  if (!rc) rc = btf_expo_table_init(&c->tab, c->code.name, rig->n_rot, c->code.n_pat, 1, err);
  if (!rc)
    rc = read_brightness(bright_path, (size_t)rig->n_rot * c->code.n_pat, c->tab.max,
                         c->tab.low, err);
  if (rc) sel_close(c);
  return rc;
}

/* btf_plan_select_fn: n_s samples by FAST, at the configured seed, time
 * limit and trial cap */
static int sel_pick(void *user, int n_s, btf_sample_t *smp, double *lambda, double *kappa,
                    btf_error_t *err)
{
  sel_t *c = user;
  const btfd_config_t *cfg = c->cfg;
  const size_t n_cand = (size_t)c->rig->n_rot * c->code.n_pat;
  if (n_s < 1 || (size_t)n_s > (size_t)c->n_rot_ok * c->code.n_pat)
    return btf_error_set(err, BTF_ERANGE, "n_s = %d: must be 1..%zu (rotations x patterns)",
                         n_s, (size_t)c->n_rot_ok * c->code.n_pat);
  if (atomic_load(&cancelled))
    return btf_error_set(err, BTF_ECANCELED, "defaults: schedule cancelled");
  BTF_INFO("defaults", "selecting %d samples of %zu (code %s, %d patterns, time limit %g s)",
           n_s, n_cand, c->code.name, c->code.n_pat, cfg->select_time_s);
  btf_select_opts_t so;
  btf_select_opts_default(&so);
  btf_select_stats_t stats = {0};
  so.method = BTF_SELECT_FAST;
  so.seed = cfg->train_seed;
  so.time_limit_s = cfg->select_time_s;
  so.max_trials = cfg->select_trials;
  so.stats = &stats;
  if (cfg->rot_mask) so.rot_allowed = c->rot_ok;
  int rc = btf_select(c->rig, c->f.U, c->f.sigma, c->f.d, &c->code, n_s, &so, smp, kappa, err);
  if (rc) return rc;
  *lambda = stats.lambda;
  BTF_INFO("defaults", "selection: kappa %.4g (greedy %.4g), %ld exchange trials, %ld accepted, "
           "%.1f s%s", *kappa, stats.kappa_greedy, stats.trials, stats.accepted, stats.time_s,
           stats.timed_out ? " - ended by select_time_s, so this schedule depends on the machine's "
                     "speed (raise select_time_s or lower select_trials)"
                   : stats.converged ? ", converged" : ", trial cap reached");
  return 0;
}

static int build_schedule(const btfd_config_t *cfg, const btf_rig_t *rig, int n_s,
                          const char *basis_path, const char *bright_path, const char *path,
                          btf_error_t *err)
{
  btf_schedule_t sched = {0};
  btf_sample_t *smp = NULL;
  sel_t c;
  double t0 = btf_now_s(), lambda = 0, kappa = 0;
  int rc = sel_open(&c, cfg, rig, basis_path, bright_path, err);
  if (rc) return rc;
  smp = malloc((n_s > 0 ? n_s : 1) * sizeof *smp);
  rc = smp ? sel_pick(&c, n_s, smp, &lambda, &kappa, err)
           : btf_error_set(err, BTF_ENOMEM, "out of memory");
  if (rc) goto out;
  btf_sched_opts_t o;
  btf_plan_sched_opts(&c.pl, &o);
  o.passes = cfg->passes;
  uint64_t bfp = btf_sched_basis_fingerprint(c.f.U, c.f.n_lv, c.f.d, c.f.sigma);
  rc = btf_sched_build(rig, &c.code, smp, n_s, lambda, kappa, bfp, &o, &sched, err);
  if (rc) {
    if (c.pl.last_err.code) btf_error_set(err, rc, "exposure planning: %s", c.pl.last_err.msg);
    goto out;
  }
  /* the whole schedule through the timing model, not the sum of the
   * per-step differences the hook gave (equal up to rounding) */
  rc = btf_plan_schedule_time(&c.pl.timing, &sched, NULL, &sched.predicted_s, err);
  if (!rc) rc = btf_sched_write(path, &sched, err);
  if (!rc)
    BTF_INFO("defaults", "schedule %s: %d steps, kappa %.3g, predicted rig time %.0f s (built "
             "in %.1f s)", path, sched.n_steps, kappa, sched.predicted_s, btf_now_s() - t0);
out:
  free(smp);
  btf_sched_free(&sched);
  sel_close(&c);
  return rc;
}

/* The fallback's union schedule (defaults.h btfd_defaults_fallback): the
 * default def, then FALLBACK_FACTOR x its steps of fc's code, in
 * FALLBACK_PASSES passes (patterns/plan.h btf_plan_fallback, the plan `btf
 * eval` makes too; why long, not to the budget, is there). */
static int build_fallback(const btfd_config_t *fc, const btf_rig_t *rig,
                          const btf_schedule_t *def, const char *basis_path,
                          const char *bright_path, const char *path, btf_error_t *err)
{
  sel_t c;
  const double t0 = btf_now_s();
  int rc = sel_open(&c, fc, rig, basis_path, bright_path, err);
  if (rc) return rc;
  btf_schedule_t fb = {0}, un = {0};
  rc = btf_plan_fallback(&c.pl, &c.code, def, FALLBACK_FACTOR * def->n_steps, FALLBACK_PASSES,
                         sel_pick, &c, &fb, &un, err);
  if (!rc) rc = btf_sched_write(path, &un, err);
  if (!rc)
    BTF_INFO("defaults", "fallback schedule %s: %d steps of %s after the default's %d, "
             "predicted rig time %.0f s in all; a scan runs them while within %g x the "
             "default's %.0f s (built in %.1f s)", path, fb.n_steps, fb.code_name, def->n_steps,
             un.predicted_s, fc->fallback_budget, def->predicted_s, btf_now_s() - t0);
  btf_sched_free(&fb);
  btf_sched_free(&un);
  sel_close(&c);
  return rc;
}

/* The estimate's calibration (defaults.h): the class's training sample 0
 * as the reference, and simscan/simscan.h's calibration samples (two of the
 * other classes, of train_seed, and the reference at 1/100), each captured through the
 * schedule as the executor would (auto exposure from the steps' stored
 * brightness; noise seeded by noise_seed), fitted by the final fit at the
 * configured gamma and rank, and checked as btfd checks a scan. The file
 * holds the model and its points, so an operator can see what the
 * estimate stands on. */
static int build_cal(const btfd_config_t *cfg, const btf_rig_t *rig, const btfd_class_t *klass,
                     const char *sched_path, const char *lb_path, const char *path,
                     double budget_s, int n_min, btf_error_t *err)
{
  const char *cls = klass->name;
  btf_schedule_t sc = {0};
  btf_logbasis_t lb = {0};
  btf_data_t B = {0};
  btf_cam_model_t cam;
  btf_timing_t tim;
  btf_logest_t est;
  btf_simscan_point_t pts[BTF_SIMSCAN_NCAL + 1];
  const double t0 = btf_now_s();
  int rc = btf_sched_read(sched_path, &sc, err);
  if (!rc && sc.n_steps < 3) {
    /* the held-out check needs 3 steps: such a scan has no estimate (its
     * quality object says so), which is no reason to refuse the scan */
    BTF_WARN("defaults", "%s has %d steps: too few for the held-out check, so its scans carry "
             "no error estimate", sched_path, sc.n_steps);
    btf_sched_free(&sc);
    return 0;
  }
  if (!rc) rc = btf_logbasis_load(lb_path, rig, &lb, err);
  if (!rc) rc = btf_config_rig_phys_load(cfg->preset, &cam, &tim, NULL, 0, err);
  samples_t smp;
  const int have_smp = !rc && !(rc = samples_open(&smp, cfg, rig, klass, err));
  if (!rc) rc = samples_load(&smp, 0, &B, err);
  if (have_smp) samples_close(&smp);
  btf_logfit_opts_t fo;
  btf_logfit_opts_default(&fo);
  fo.gamma = cfg->log_gamma;
  fo.rank = cfg->log_rank;
  BTF_INFO("defaults", "calibrating the error estimate of %s on %d samples", sched_path,
           BTF_SIMSCAN_NCAL + 1);
  if (!rc)
  {
    /* a fallback union: each sample as far as the executor's budget takes it */
    btf_simscan_cut_t cut = {.timing = tim, .budget_s = budget_s, .n_min = n_min};
    rc = btf_simscan_calibrate(rig, &cam, &cfg->expo, &lb, &fo, &sc, budget_s > 0 ? &cut : NULL,
                               &B, cls, cfg->train_seed, cfg->noise_seed, 0, &est, pts, err);
  }
  if (!rc) {
    json_t *jp = json_array();
    for (int k = 0; jp && k <= BTF_SIMSCAN_NCAL; k++)
      json_array_append_new(jp, json_pack("{s:s,s:f,s:f,s:I,s:i}", "sample", pts[k].name,
                                          "heldout_frame_log_residual", pts[k].r, "log_rmse",
                                          pts[k].e, "retakes", (json_int_t)pts[k].retakes,
                                          "steps", pts[k].steps));
    json_t *jk = json_array();
    for (int i = 0; jk && i < est.n_k; i++)
      json_array_append_new(jk, json_pack("{s:i,s:f,s:f}", "steps", est.k[i], "e0", est.e0k[i],
                                          "r0", est.r0k[i]));
    json_t *j = json_pack("{s:s,s:s,s:f,s:f,s:f,s:f,s:i,s:o,s:o}", "kind", CAL_KIND, "reference",
                          B.name, "e0", est.e0, "r0", est.r0, "c", est.c, "b", est.b, "n_cal",
                          est.n_cal, "points", jp, "reference_prefixes", jk);
    /* the cut the points were taken at: the budget, and the steps always run */
    if (j && budget_s > 0)
      json_object_set_new(j, "budget_cut", json_pack("{s:f,s:i}", "rig_time_s", budget_s,
                                                     "min_steps", n_min));
    rc = j ? write_json_atomic(path, j, err) : btf_error_set(err, BTF_ENOMEM, "out of memory");
    json_decref(j);
    if (!rc)
      BTF_INFO("defaults", "error estimate of %s: reference %s at log-RMSE %.3f (held-out "
               "residual %.4f), c %.3g from %d samples, %.1f s", sched_path, B.name, est.e0,
               est.r0, est.c, est.n_cal, btf_now_s() - t0);
  }
  btf_sched_free(&sc);
  btf_logbasis_free(&lb);
  btf_data_free(&B);
  return rc;
}

static int logest_load(const char *path, btf_logest_t *out);

int btfd_defaults_logest(const char *schedule, btf_logest_t *out)
{
  char path[1300];
  snprintf(path, sizeof path, "%s.cal.json", schedule);
  return logest_load(path, out);
}

static int logest_load(const char *path, btf_logest_t *out)
{
  memset(out, 0, sizeof *out);
  json_t *j = json_load_file(path, 0, NULL);
  const char *kind = json_string_value(json_object_get(j, "kind"));
  int ok = kind && !strcmp(kind, CAL_KIND);
  if (ok) {
    out->e0 = json_number_value(json_object_get(j, "e0"));
    out->r0 = json_number_value(json_object_get(j, "r0"));
    out->c = json_number_value(json_object_get(j, "c"));
    out->b = json_number_value(json_object_get(j, "b"));
    out->n_cal = (int)json_integer_value(json_object_get(j, "n_cal"));
    json_t *jk = json_object_get(j, "reference_prefixes");
    for (size_t i = 0; i < json_array_size(jk) && out->n_k < BTF_LOGEST_MAX_K; i++) {
      json_t *p = json_array_get(jk, i);
      const int k = (int)json_integer_value(json_object_get(p, "steps"));
      const double e0 = json_number_value(json_object_get(p, "e0")),
                   r0 = json_number_value(json_object_get(p, "r0"));
      /* ascending, positive, finite; anything else makes the file unusable */
      if (k < 1 || (out->n_k && k <= out->k[out->n_k - 1]) || !(e0 > 0) || !isfinite(e0) ||
          !(r0 > 0) || !isfinite(r0)) {
        ok = 0;
        break;
      }
      out->k[out->n_k] = k, out->e0k[out->n_k] = e0, out->r0k[out->n_k] = r0;
      out->n_k++;
    }
    /* a model the estimate cannot use is none, never a wrong number */
    ok = ok && isfinite(btf_logest_apply(out, out->r0));
  }
  json_decref(j);
  if (!ok) memset(out, 0, sizeof *out);
  return ok;
}

static int basis_fp(const char *path, uint64_t *fp, btf_error_t *err)
{
  btf_factor_t f = {0};
  int rc = btf_factor_read(path, &f, err);
  if (!rc) *fp = btf_sched_basis_fingerprint(f.U, f.n_lv, f.d, f.sigma);
  btf_factor_free(&f);
  return rc;
}

/* What the classes endpoint shows while a build runs (one at a time,
 * under build_mu), and the fingerprints of the bases read so far, so a
 * listing reads a basis file once. */
static pthread_mutex_t info_mu = PTHREAD_MUTEX_INITIALIZER;
static char building[32];
enum { FP_CACHE = 16 };
static struct {
  char path[1300];
  uint64_t fp;
} fp_cache[FP_CACHE];
static int n_fp_cache;

static void set_building(const char *cls)
{
  pthread_mutex_lock(&info_mu);
  snprintf(building, sizeof building, "%s", cls ? cls : "");
  pthread_mutex_unlock(&info_mu);
}

/* The cache directory of a class. The key covers everything the files
 * depend on; leather's has no class suffix, so a cache from before the
 * classes stays in use. A lab's class is keyed by its directory's
 * contents too (each entry's name, btf.json size and time), so an entry
 * added or replaced trains the class again. */
static int class_dir(const btfd_config_t *cfg, const btf_rig_t *rig, const btfd_class_t *cls,
                     char *dir, size_t n, int *n_samples, btf_error_t *err)
{
  const int d = cfg->dims ? cfg->dims : rig->dims_d;
  char suffix[96] = "";
  int count = cfg->train_count;
  if (cls->dir[0]) {
    btf_db_t db;
    int rc = btf_db_list(cls->dir, NULL, NULL, &db, err);
    if (rc) {
      char why[sizeof err->msg];
      snprintf(why, sizeof why, "%s", err->msg);
      return btf_error_set(err, rc, "class %s: %s", cls->name, why);
    }
    uint64_t h = btf_fnv1a(BTF_FNV1A_BASIS, cls->dir, strlen(cls->dir));
    for (int i = 0; i < db.n; i++) {
      char j[1300];
      struct stat st;
      snprintf(j, sizeof j, "%s/btf.json", db.path[i]);
      int64_t v[2] = {0, 0};
      if (!stat(j, &st)) v[0] = (int64_t)st.st_size, v[1] = (int64_t)st.st_mtime;
      h = btf_fnv1a(h, db.name[i], strlen(db.name[i]) + 1);
      h = btf_fnv1a(h, v, sizeof v);
    }
    count = db.n;
    btf_db_free(&db);
    snprintf(suffix, sizeof suffix, "-lab-%s-%016llx", cls->name, (unsigned long long)h);
    snprintf(dir, n, "%s/defaults/%s-%016llx-c%d-d%d%s", cfg->state_dir, rig->name,
             (unsigned long long)btf_rig_fingerprint(rig), cfg->rank ? cfg->rank : rig->rank_c,
             d, suffix);
  } else {
    if (strcmp(cls->name, "leather")) snprintf(suffix, sizeof suffix, "-%s", cls->name);
    snprintf(dir, n, "%s/defaults/%s-%016llx-c%d-d%d-n%d-s%llu%s", cfg->state_dir, rig->name,
             (unsigned long long)btf_rig_fingerprint(rig), cfg->rank ? cfg->rank : rig->rank_c,
             d, cfg->train_count, (unsigned long long)cfg->train_seed, suffix);
  }
  if (n_samples) *n_samples = count;
  return 0;
}

int btfd_defaults_class_info(const btfd_config_t *cfg, const btf_rig_t *rig,
                             const btfd_class_t *cls, btfd_class_info_t *out, btf_error_t *err)
{
  memset(out, 0, sizeof *out);
  char dir[1200], path[1300];
  int rc = class_dir(cfg, rig, cls, dir, sizeof dir, &out->train_count, err);
  if (rc) return rc;
  out->rank = cfg->rank ? cfg->rank : rig->rank_c;
  out->dims = cfg->dims ? cfg->dims : rig->dims_d;
  snprintf(path, sizeof path, "%s/basis.exr", dir);
  out->have_basis = btf_path_exists(path);
  char lpath[1300];
  snprintf(lpath, sizeof lpath, "%s/logbasis.exr", dir);
  out->have_log_basis = btf_path_exists(lpath);
  pthread_mutex_lock(&info_mu);
  const int is_building = !strcmp(building, cls->name);
  if (out->have_basis) {
    int k = 0;
    while (k < n_fp_cache && strcmp(fp_cache[k].path, path)) k++;
    if (k < n_fp_cache) {
      out->basis_fp = fp_cache[k].fp;
    } else if (!(rc = basis_fp(path, &out->basis_fp, err)) && n_fp_cache < FP_CACHE) {
      snprintf(fp_cache[n_fp_cache].path, sizeof fp_cache[0].path, "%s", path);
      fp_cache[n_fp_cache++].fp = out->basis_fp;
    }
  }
  pthread_mutex_unlock(&info_mu);
  snprintf(out->state, sizeof out->state, "%s",
           is_building                                                  ? "building"
           : out->have_basis && (!cfg->final_log || out->have_log_basis) ? "ready"
                                                                         : "not built");
  return rc;
}

int btfd_defaults_get(const btfd_config_t *cfg, const btf_rig_t *rig, const btfd_class_t *cls,
                      int n_s, char *basis, size_t basis_len, char *schedule,
                      size_t schedule_len, char *log_basis, size_t log_len, int *n_s_used,
                      btf_logest_t *est, btf_error_t *err)
{
  btfd_class_t def;
  if (!cls) {
    memset(&def, 0, sizeof def);
    snprintf(def.name, sizeof def.name, "%s", cfg->cls);
    cls = &def;
  }
  int d = cfg->dims ? cfg->dims : rig->dims_d;
  if (n_s <= 0) n_s = cfg->n_s;
  if (n_s <= 0) n_s = (int)ceil(1.5 * d / rig->n_cam);
  if (n_s_used) *n_s_used = n_s;
  char dir[1200], bright[1300];
  int rc = class_dir(cfg, rig, cls, dir, sizeof dir, NULL, err);
  if (rc) return rc;
  snprintf(basis, basis_len, "%s/basis.exr", dir);
  snprintf(bright, sizeof bright, "%s/expo-%s.json", dir, cfg->code);
  if (log_basis) snprintf(log_basis, log_len, "%s/logbasis.exr", dir);
  pthread_mutex_lock(&build_mu);
  set_building(cls->name);
  const int need_basis = !btf_path_exists(basis), need_bright = !btf_path_exists(bright);
  if (need_basis || need_bright) {
    rc = btf_mkdir_p(dir, err);
    if (!rc)
      rc = train(cfg, rig, cls, dir, need_basis ? basis : NULL, need_bright ? bright : NULL,
                 err);
  }
  /* The schedule is named by the basis it was selected on, so a schedule
   * can never be paired with another basis than its own. */
  uint64_t bfp = 0;
  if (!rc) rc = basis_fp(basis, &bfp, err);
  if (!rc) {
    /* one pass keeps the name it always had, so an existing cache stays */
    char pass[48] = "";
    if (cfg->passes > 1) snprintf(pass, sizeof pass, "-p%d", cfg->passes);
    /* a scan's rotations: their mask in the name (bit r, rotation r) */
    if (cfg->rot_mask)
      snprintf(pass + strlen(pass), sizeof pass - strlen(pass), "-r%llx",
               (unsigned long long)cfg->rot_mask);
    snprintf(schedule, schedule_len, "%s/schedule-%s-ns%d%s-%016llx.json", dir, cfg->code, n_s,
             pass, (unsigned long long)bfp);
    if (!btf_path_exists(schedule))
      rc = build_schedule(cfg, rig, n_s, basis, bright, schedule, err);
  }
  if (!rc && log_basis && !btf_path_exists(log_basis))
    rc = train_log(cfg, rig, cls, log_basis, err);
  char cal[1300];
  snprintf(cal, sizeof cal, "%s.cal.json", schedule);
  btf_logest_t own;
  if (!est) est = &own;
  memset(est, 0, sizeof *est);
  /* read once: the check is the load */
  if (!rc && log_basis && !btfd_defaults_logest(schedule, est)) {
    /* missing, or damaged or written by another version: a scan must
     * never run without the estimate its schedule should have */
    if (btf_path_exists(cal))
      BTF_WARN("defaults", "%s is not a usable estimate calibration: building it again", cal);
    rc = build_cal(cfg, rig, cls, schedule, log_basis, cal, 0, 0, err);
    /* a schedule too short for the check has none (build_cal says so) */
    if (!rc) btfd_defaults_logest(schedule, est);
  }
  set_building(NULL);
  pthread_mutex_unlock(&build_mu);
  return rc;
}

int btfd_defaults_fallback(const btfd_config_t *cfg, const btf_rig_t *rig,
                           const btfd_class_t *cls, const char *schedule, const char *log_basis,
                           char *union_path, size_t union_len, btf_logest_t *est,
                           double *default_s, btf_error_t *err)
{
  btfd_class_t def;
  if (!cls) {
    memset(&def, 0, sizeof def);
    snprintf(def.name, sizeof def.name, "%s", cfg->cls);
    cls = &def;
  }
  memset(est, 0, sizeof *est);
  *default_s = 0;
  if (!cfg->fallback[0]) return btf_error_set(err, BTF_EINVAL, "no fallback code configured");
  /* the fallback's own planning: its code, FALLBACK_FACTOR x the default's
   * samples (planned long; the executor's budget decides how many run),
   * the scan's rotations */
  btfd_config_t fc = *cfg;
  snprintf(fc.code, sizeof fc.code, "%s", cfg->fallback);
  char dir[1200], basis[1300], bright[1300];
  int rc = class_dir(cfg, rig, cls, dir, sizeof dir, NULL, err);
  if (rc) return rc;
  snprintf(basis, sizeof basis, "%s/basis.exr", dir);
  snprintf(bright, sizeof bright, "%s/expo-%s.json", dir, fc.code);
  btf_schedule_t def_s = {0};
  pthread_mutex_lock(&build_mu);
  set_building(cls->name);
  rc = btf_sched_read(schedule, &def_s, err);
  if (!rc) *default_s = def_s.predicted_s;
  if (!rc && !btf_path_exists(bright)) rc = train(&fc, rig, cls, dir, NULL, bright, err);
  if (!rc) {
    char rot[24] = "";
    if (cfg->rot_mask) snprintf(rot, sizeof rot, "-r%llx", (unsigned long long)cfg->rot_mask);
    /* fallback-*, never schedule-*: a scan's own schedules keep their
     * names to themselves. The name holds what the union and its
     * calibration depend on: the code, its samples and passes, the budget
     * (the calibration's cut), the rotations and the default schedule (its
     * fingerprint, then its name; the basis is the default's) */
    const char *base = strrchr(schedule, '/');
    snprintf(union_path, union_len, "%s/fallback-%s-ns%d-p%d-b%g%s-%016llx+%s", dir, fc.code,
             FALLBACK_FACTOR * def_s.n_steps, FALLBACK_PASSES, cfg->fallback_budget, rot,
             (unsigned long long)btf_sched_fingerprint(&def_s), base ? base + 1 : schedule);
    if (!btf_path_exists(union_path))
      rc = build_fallback(&fc, rig, &def_s, basis, bright, union_path, err);
  }
  if (!rc && !btfd_defaults_logest(union_path, est)) {
    char cal[1600];
    snprintf(cal, sizeof cal, "%s.cal.json", union_path);
    if (btf_path_exists(cal))
      BTF_WARN("defaults", "%s is not a usable estimate calibration: building it again", cal);
    rc = build_cal(cfg, rig, cls, union_path, log_basis, cal,
                   cfg->fallback_budget * def_s.predicted_s, def_s.n_steps, err);
    if (!rc) btfd_defaults_logest(union_path, est);
  }
  set_building(NULL);
  pthread_mutex_unlock(&build_mu);
  btf_sched_free(&def_s);
  return rc;
}

int btfd_defaults_cross_cal(const btfd_config_t *cfg, const btf_rig_t *rig,
                            const btfd_class_t *cls, const char *schedule,
                            const char *log_basis, btf_logest_t *est, btf_error_t *err)
{
  char path[1400];
  snprintf(path, sizeof path, "%s.cal-%s.json", schedule, cls->name);
  pthread_mutex_lock(&build_mu);
  int rc = 0;
  if (!logest_load(path, est)) {
    if (btf_path_exists(path))
      BTF_WARN("defaults", "%s is not a usable estimate calibration: building it again", path);
    set_building(cls->name);
    rc = build_cal(cfg, rig, cls, schedule, log_basis, path, 0, 0, err);
    set_building(NULL);
    if (!rc) logest_load(path, est); /* a schedule too short has none */
  }
  pthread_mutex_unlock(&build_mu);
  return rc;
}

int btfd_defaults_log_basis(const btfd_config_t *cfg, const btf_rig_t *rig,
                            const btfd_class_t *cls, char *log_basis, size_t log_len,
                            btf_error_t *err)
{
  char dir[1200];
  int rc = class_dir(cfg, rig, cls, dir, sizeof dir, NULL, err);
  if (rc) return rc;
  snprintf(log_basis, log_len, "%s/logbasis.exr", dir);
  pthread_mutex_lock(&build_mu);
  if (!btf_path_exists(log_basis)) {
    set_building(cls->name);
    rc = btf_mkdir_p(dir, err);
    if (!rc) rc = train_log(cfg, rig, cls, log_basis, err);
    set_building(NULL);
  }
  pthread_mutex_unlock(&build_mu);
  return rc;
}
