/* defaults.c — first-use basis and schedule (see defaults.h for the cache).
 *
 * Training. train_count leathers of sim/ (seeds btf_sim_sample_seed("leather",
 * train_seed, k), k = 0.., which never equal the simulated rig's own
 * material unless configured so) are rendered one at a time in memory,
 * each fitted by the fast relative-L2 WLRA at rank c, and the per-material
 * bases merged to d columns (solver/). Only the n_lv x c bases are kept, so
 * memory is one material (80 MB at `small`) plus the bases.
 *
 * Brightness for exposure planning. While a leather is in memory, every
 * candidate sample's images are formed exactly (Y = P B_view per view, one
 * SGEMM, n_pat x n_led x n_tx per view) and reduced to their brightest
 * value and low quantile (sim's btf_cam_brightness). Over the leathers the
 * planner keeps the maximum of the maxima and the minimum of the low
 * quantiles, so a bracket covers every training leather; a held-out sample
 * brighter than all of them still has the planner's 20% headroom. This is
 * measured data of the class, not a prediction through the basis, so a
 * basis that predicts dark rows badly cannot shorten an exposure.
 *
 * Selection: patterns/ FAST (A-optimal greedy + guided exchange) with the
 * automatic λ, ended by a trial cap (select_trials), so the default
 * schedule is the same on every machine; select_time_s is only a safety cap
 * (the log says when it, not the trial cap, ended the selection). The schedule's predicted time
 * is the rig timing model's figure (sim's btf_timing_schedule) for the
 * preset's [timing]. */
#include "daemon/defaults.h"
#include "config/config.h"
#include "patterns/patterns.h"
#include "sim/sim.h"
#include "solver/solver.h"

#include <cblas.h>
#include <errno.h>
#include <jansson.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>

static pthread_mutex_t build_mu = PTHREAD_MUTEX_INITIALIZER;
static atomic_int cancelled;

void btfd_defaults_cancel(int on) { atomic_store(&cancelled, on); }

/* Per-candidate brightness of one material, folded into bmax/blow. */
static int fold_brightness(const btf_rig_t *rig, const btf_code_t *code, const btf_data_t *B,
                           double low_frac, double *bmax, double *blow, btf_error_t *err)
{
  int n_pat = code->n_pat, n_cam = rig->n_cam, n_led = rig->n_led, n_tx = B->n_tx;
  size_t per = (size_t)n_cam * n_tx;
  float *Y = btf_alloc((size_t)n_pat * per * sizeof(float));
  float *tmp = btf_alloc((size_t)n_pat * n_tx * sizeof(float));
  float *one = btf_alloc(per * sizeof(float));
  int rc = 0;
  if (!Y || !tmp || !one) rc = btf_error_set(err, BTF_ENOMEM, "defaults: out of memory");
  for (int r = 0; r < rig->n_rot && !rc; r++) {
    for (int c = 0; c < n_cam; c++) {
      const float *view = B->m + (size_t)btf_rig_lv(rig, r, c, 0) * n_tx;
      cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_pat, n_tx, n_led, 1.0f,
                  code->P, n_led, view, n_tx, 0.0f, tmp, n_tx);
      for (int p = 0; p < n_pat; p++)
        memcpy(Y + (size_t)p * per + (size_t)c * n_tx, tmp + (size_t)p * n_tx,
               n_tx * sizeof(float));
    }
    for (int p = 0; p < n_pat && !rc; p++) {
      memcpy(one, Y + (size_t)p * per, per * sizeof(float));
      double mx, lo;
      rc = btf_cam_brightness(one, per, low_frac, &mx, &lo, err);
      if (rc) break;
      size_t k = (size_t)r * n_pat + p;
      if (!(bmax[k] >= mx)) bmax[k] = mx;
      if (!(blow[k] <= lo)) blow[k] = lo;
    }
  }
  btf_free(Y);
  btf_free(tmp);
  btf_free(one);
  return rc;
}

static int write_json_atomic(const char *path, json_t *j, btf_error_t *err)
{
  char tmp[PATH_MAX];
  if (snprintf(tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp)
    return btf_error_set(err, BTF_ERANGE, "path too long: %s.tmp", path);
  if (json_dump_file(j, tmp, JSON_COMPACT))
    return btf_error_set(err, BTF_EIO, "cannot write %s", tmp);
  btf_fsync_path(tmp);
  if (rename(tmp, path))
    return btf_error_set(err, -errno, "rename %s: %s", tmp, strerror(errno));
  return 0;
}

static int train(const btfd_config_t *cfg, const btf_rig_t *rig, const char *dir,
                 const char *basis_path, const char *bright_path, btf_error_t *err)
{
  int n = cfg->train_count, c = cfg->rank ? cfg->rank : rig->rank_c;
  int d = cfg->dims ? cfg->dims : rig->dims_d;
  int n_lv = btf_rig_n_lv(rig);
  if (c < 1 || d < 1)
    return btf_error_set(err, BTF_EINVAL, "defaults: rig '%s' gives no rank/dims: set "
                         "[defaults] rank and dims", rig->name);
  if ((long)n * c < d)
    return btf_error_set(err, BTF_EINVAL, "defaults: %d leathers x rank %d < dims %d: raise "
                         "[defaults] train_count", n, c, d);
  btf_code_t code = {0};
  int rc = btf_code_from_spec(cfg->code, rig, &code, err);
  if (rc) return rc;
  size_t n_cand = (size_t)rig->n_rot * code.n_pat;
  double *bmax = malloc(n_cand * sizeof *bmax), *blow = malloc(n_cand * sizeof *blow);
  float **U = calloc(n, sizeof *U), **S = calloc(n, sizeof *S);
  int *cs = calloc(n, sizeof *cs);
  json_t *mats = json_array();
  if (!bmax || !blow || !U || !S || !cs) rc = btf_error_set(err, BTF_ENOMEM, "out of memory");
  for (size_t k = 0; !rc && k < n_cand; k++) bmax[k] = NAN, blow[k] = NAN;
  double t0 = btf_now_s();
  BTF_INFO("defaults", "first use: training the default basis for rig %s (%d leathers, c = %d, "
           "d = %d) in %s", rig->name, n, c, d, dir);
  for (int m = 0; m < n && !rc; m++) {
    if (atomic_load(&cancelled)) {
      rc = btf_error_set(err, BTF_ECANCELED, "defaults: training cancelled");
      break;
    }
    uint64_t seed = btf_sim_sample_seed("leather", cfg->train_seed, m);
    btf_data_t B;
    rc = btf_sim_render(rig, "leather", seed, &B, err);
    if (rc) break;
    btf_wlra_opts_t wo;
    btf_wlra_opts_default(&wo);
    wo.method = BTF_WLRA_FAST;
    wo.rank = c;
    wo.seed = cfg->train_seed;
    wo.max_iter = cfg->train_iters;
    btf_wlra_result_t r;
    rc = btf_wlra(B.m, B.n_lv, B.n_tx, &wo, &r, err);
    if (!rc) rc = fold_brightness(rig, &code, &B, cfg->low_quantile, bmax, blow, err);
    char name[BTF_NAME_MAX];
    snprintf(name, sizeof name, "%s", B.name);
    btf_data_free(&B);
    if (rc) break;
    U[m] = r.U;
    S[m] = r.sigma;
    cs[m] = r.c;
    r.U = r.sigma = NULL;
    json_array_append_new(mats, json_pack("{s:s,s:f}", "name", name, "fit_mean_rel",
                                          r.objective));
    btf_wlra_result_free(&r);
    double el = btf_now_s() - t0;
    BTF_INFO("defaults", "leather %d/%d trained (fit error %.4f), %.0f s elapsed, ETA %.0f s",
             m + 1, n, json_real_value(json_object_get(json_array_get(mats, m),
                                                       "fit_mean_rel")),
             el, el / (m + 1) * (n - m - 1));
  }
  btf_factor_t f = {0};
  if (!rc) rc = btf_factor_alloc(&f, rig, d, 0);
  if (!rc)
    rc = btf_basis_merge(n, (const float *const *)U, (const float *const *)S, cs, n_lv, d, f.U,
                         f.sigma, err);
  if (!rc) {
    json_t *meta = json_pack("{s:s,s:s,s:i,s:i,s:s,s:I,s:o}", "kind", "relative-l2", "method",
                             "fast", "rank", c, "dims", d, "source", "btfd defaults",
                             "train_seed", (json_int_t)cfg->train_seed, "materials", mats);
    mats = NULL;
    f.meta_json = json_dumps(meta, JSON_COMPACT);
    json_decref(meta);
    rc = btf_factor_write(basis_path, &f, err);
  }
  if (!rc) {
    json_t *j = json_object(), *jm = json_array(), *jl = json_array();
    for (size_t k = 0; k < n_cand; k++) {
      json_array_append_new(jm, json_real(bmax[k]));
      json_array_append_new(jl, json_real(blow[k]));
    }
    json_object_set_new(j, "code", json_string(cfg->code));
    json_object_set_new(j, "n_rot", json_integer(rig->n_rot));
    json_object_set_new(j, "n_pat", json_integer(code.n_pat));
    json_object_set_new(j, "low_quantile", json_real(cfg->low_quantile));
    json_object_set_new(j, "max", jm);
    json_object_set_new(j, "low", jl);
    rc = write_json_atomic(bright_path, j, err);
    json_decref(j);
  }
  if (!rc) BTF_INFO("defaults", "basis written to %s in %.1f s", basis_path, btf_now_s() - t0);
  btf_factor_free(&f);
  json_decref(mats);
  for (int m = 0; m < n; m++) {
    free(U ? U[m] : NULL);
    free(S ? S[m] : NULL);
  }
  free(U);
  free(S);
  free(cs);
  free(bmax);
  free(blow);
  btf_code_free(&code);
  return rc;
}

/* The log-SVD basis of the final log fit, from the same leathers as the
 * relative-L2 basis (rendered again: the SVD needs them all at once, 80 MB
 * each at `small`, and a cache that has basis.exr but not logbasis.exr,
 * from before final_fit = log or from a build cut short, needs only this). */
static int train_log(const btfd_config_t *cfg, const btf_rig_t *rig, const char *path,
                     btf_error_t *err)
{
  int n = cfg->train_count, d = cfg->dims ? cfg->dims : rig->dims_d;
  btf_data_t *B = calloc(n, sizeof *B);
  const float **D = calloc(n, sizeof *D);
  btf_logbasis_t lb = {0};
  btf_factor_t f = {0};
  int rc = !B || !D ? btf_error_set(err, BTF_ENOMEM, "out of memory") : 0;
  double t0 = btf_now_s();
  BTF_INFO("defaults", "first use: training the log basis of the final fit (%d leathers, d = "
           "%d; %.0f MB of renderings)", n, d,
           (double)n * btf_rig_n_lv(rig) * btf_rig_n_tx(rig) * 4 / 1e6);
  for (int m = 0; m < n && !rc; m++) {
    if (atomic_load(&cancelled)) {
      rc = btf_error_set(err, BTF_ECANCELED, "defaults: training cancelled");
      break;
    }
    rc = btf_sim_render(rig, "leather", btf_sim_sample_seed("leather", cfg->train_seed, m),
                        &B[m], err);
    if (rc == BTF_ENOMEM)
      btf_error_set(err, rc, "out of memory rendering %d leathers for the log basis: set "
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
  return rc;
}

typedef struct {
  const btfd_config_t *cfg;
  btf_cam_model_t cam;
  int n_pat;
  double *bmax, *blow;
  btf_error_t err;
} plan_t;

static int plan_exposure(void *user, const btf_rig_t *rig, const btf_code_t *code, int rot,
                         int pat, double *exposures_s, int *n_exp)
{
  plan_t *p = user;
  size_t k = (size_t)rot * p->n_pat + pat;
  btf_cam_bracket_t b;
  int rc = btf_cam_plan_bracket(&p->cam, p->bmax[k], p->blow[k], p->cfg->snr_target,
                                p->cfg->max_bracket, &b, &p->err);
  if (rc) return rc;
  for (int i = 0; i < b.n; i++) exposures_s[i] = b.exposure_s[i];
  *n_exp = b.n;
  return 0;
}

static int read_brightness(const char *path, size_t n_cand, double *bmax, double *blow,
                           btf_error_t *err)
{
  json_error_t je;
  json_t *j = json_load_file(path, 0, &je);
  if (!j) return btf_error_set(err, BTF_EFORMAT, "%s: %s", path, je.text);
  json_t *jm = json_object_get(j, "max"), *jl = json_object_get(j, "low");
  int rc = 0;
  if (!json_is_array(jm) || !json_is_array(jl) || json_array_size(jm) != n_cand ||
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

static int build_schedule(const btfd_config_t *cfg, const btf_rig_t *rig, int n_s,
                          const char *basis_path, const char *bright_path, const char *path,
                          btf_error_t *err)
{
  btf_factor_t f = {0};
  btf_code_t code = {0};
  btf_schedule_t sched = {0};
  btf_sample_t *smp = NULL;
  plan_t pl = {cfg, btf_cam_model_default(), 0, NULL, NULL, {0}};
  btf_timing_t tim = btf_timing_default();
  btf_timing_step_t *ts = NULL;
  double t0 = btf_now_s();
  int rc = btf_factor_read(basis_path, &f, err);
  if (!rc) rc = btf_code_from_spec(cfg->code, rig, &code, err);
  if (!rc) rc = btf_config_rig_phys_load(cfg->preset, &pl.cam, &tim, NULL, 0, err);
  if (rc) goto out;
  if (!btf_rig_equal(&f.rig, rig)) {
    rc = btf_error_set(err, BTF_EMISMATCH, "%s: basis geometry differs from rig %s", basis_path,
                       rig->name);
    goto out;
  }
  size_t n_cand = (size_t)rig->n_rot * code.n_pat;
  if (n_s < 1 || (size_t)n_s > n_cand) {
    rc = btf_error_set(err, BTF_ERANGE, "n_s = %d: must be 1..%zu (rotations x patterns)", n_s,
                       n_cand);
    goto out;
  }
  pl.n_pat = code.n_pat;
  pl.bmax = malloc(n_cand * sizeof(double));
  pl.blow = malloc(n_cand * sizeof(double));
  smp = malloc(n_s * sizeof *smp);
  if (!pl.bmax || !pl.blow || !smp) {
    rc = btf_error_set(err, BTF_ENOMEM, "out of memory");
    goto out;
  }
  if ((rc = read_brightness(bright_path, n_cand, pl.bmax, pl.blow, err))) goto out;
  if (atomic_load(&cancelled)) {
    rc = btf_error_set(err, BTF_ECANCELED, "defaults: schedule cancelled");
    goto out;
  }
  BTF_INFO("defaults", "selecting %d samples of %zu (code %s, %d patterns, time limit %g s)",
           n_s, n_cand, code.name, code.n_pat, cfg->select_time_s);
  btf_select_opts_t so;
  btf_select_opts_default(&so);
  btf_select_stats_t stats = {0};
  so.method = BTF_SELECT_FAST;
  so.seed = cfg->train_seed;
  so.time_limit_s = cfg->select_time_s;
  so.max_trials = cfg->select_trials;
  so.stats = &stats;
  double kappa;
  rc = btf_select(rig, f.U, f.sigma, f.d, &code, n_s, &so, smp, &kappa, err);
  if (rc) goto out;
  BTF_INFO("defaults", "selection: kappa %.4g (greedy %.4g), %ld exchange trials, %ld accepted, "
           "%.1f s%s", kappa, stats.kappa_greedy, stats.trials, stats.accepted, stats.time_s,
           stats.timed_out ? " - ended by select_time_s, so this schedule depends on the machine's "
                     "speed (raise select_time_s or lower select_trials)"
                   : stats.converged ? ", converged" : ", trial cap reached");
  btf_sched_opts_t o;
  btf_sched_opts_default(&o);
  o.exposure = plan_exposure;
  o.exposure_user = &pl;
  uint64_t bfp = btf_sched_basis_fingerprint(f.U, f.n_lv, f.d, f.sigma);
  rc = btf_sched_build(rig, &code, smp, n_s, stats.lambda, kappa, bfp, &o, &sched, err);
  if (rc) {
    if (pl.err.code) btf_error_set(err, rc, "exposure planning: %s", pl.err.msg);
    goto out;
  }
  ts = calloc(sched.n_steps, sizeof *ts);
  if (!ts) {
    rc = btf_error_set(err, BTF_ENOMEM, "out of memory");
    goto out;
  }
  for (int i = 0; i < sched.n_steps; i++)
    ts[i] = (btf_timing_step_t){sched.steps[i].rot, sched.steps[i].pat, sched.steps[i].n_exp,
                                sched.steps[i].exposures_s};
  rc = btf_timing_schedule(&tim, rig->rot_deg, rig->n_rot, ts, sched.n_steps, NULL,
                           &sched.predicted_s, err);
  if (!rc) rc = btf_sched_write(path, &sched, err);
  if (!rc)
    BTF_INFO("defaults", "schedule %s: %d steps, kappa %.3g, predicted rig time %.0f s (built "
             "in %.1f s)", path, sched.n_steps, kappa, sched.predicted_s, btf_now_s() - t0);
out:
  free(ts);
  free(smp);
  free(pl.bmax);
  free(pl.blow);
  btf_sched_free(&sched);
  btf_code_free(&code);
  btf_factor_free(&f);
  return rc;
}

int btfd_defaults_get(const btfd_config_t *cfg, const btf_rig_t *rig, int n_s, char *basis,
                      size_t basis_len, char *schedule, size_t schedule_len, char *log_basis,
                      size_t log_len, int *n_s_used, btf_error_t *err)
{
  int d = cfg->dims ? cfg->dims : rig->dims_d;
  if (n_s <= 0) n_s = cfg->n_s;
  if (n_s <= 0) n_s = (int)ceil(1.5 * d / rig->n_cam);
  if (n_s_used) *n_s_used = n_s;
  char dir[1200], bright[1300];
  /* The cache key covers everything the files depend on. */
  snprintf(dir, sizeof dir, "%s/defaults/%s-%016llx-c%d-d%d-n%d-s%llu", cfg->state_dir,
           rig->name, (unsigned long long)btf_rig_fingerprint(rig),
           cfg->rank ? cfg->rank : rig->rank_c, d, cfg->train_count,
           (unsigned long long)cfg->train_seed);
  snprintf(basis, basis_len, "%s/basis.exr", dir);
  snprintf(bright, sizeof bright, "%s/brightness-%s.json", dir, cfg->code);
  snprintf(schedule, schedule_len, "%s/schedule-%s-ns%d.json", dir, cfg->code, n_s);
  if (log_basis) snprintf(log_basis, log_len, "%s/logbasis.exr", dir);
  int rc = 0;
  pthread_mutex_lock(&build_mu);
  if (!btf_path_exists(basis) || !btf_path_exists(bright)) {
    rc = btf_mkdir_p(dir, err);
    if (!rc) rc = train(cfg, rig, dir, basis, bright, err);
  }
  if (!rc && !btf_path_exists(schedule))
    rc = build_schedule(cfg, rig, n_s, basis, bright, schedule, err);
  if (!rc && log_basis && !btf_path_exists(log_basis))
    rc = train_log(cfg, rig, log_basis, err);
  pthread_mutex_unlock(&build_mu);
  return rc;
}
