/* scan-fixture.h — what the scan tests share: a `tiny` rig, a basis trained
 * in the test (fast WLRA on 5 sim leathers, merged to d = 32), a held-out
 * leather as the sample (its ground truth rendered by sim/, the same
 * renderer the sim rig uses), an S-matrix schedule of N_S samples with
 * brackets planned from the truth, and a frame recorder (the store's part:
 * on_frame records a step only once, and counts duplicates).
 *
 * Each test runs in its own process (meson), so nothing is shared between
 * tests but the code. Scan directories live under a mkdtemp directory that
 * the test removes at the end. */
#ifndef SCAN_FIXTURE_H
#define SCAN_FIXTURE_H

#include "check.h"
#include "daemon/scan-private.h"
#include "patterns/patterns.h"
#include "sim/sim.h"
#include "solver/solver.h"

#include <inttypes.h>
#include <pthread.h>
#include <sched.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#define N_S 24
#define N_TRAIN 5

typedef struct fixture {
  btf_rig_t rig;
  btf_data_t truth;            /* the sample's BTF */
  uint64_t truth_seed;
  int d;
  float *U, *sigma;            /* basis */
  btf_code_t code;
  btf_schedule_t sched;
  char dir[256];               /* temporary root */
  char basis_path[300], sched_path[300];
  double proj_mean_rel;        /* weighted projection of truth onto U: the basis's floor */
} fixture_t;

/* The bracket for one sample, planned from the true images under it (the
 * product plans from a prediction; the test may use the truth). */
static int fx_exposure(void *user, const btf_rig_t *rig, const btf_code_t *code, int rot,
                       int pat, double *exposures_s, int *n_exp)
{
  fixture_t *fx = user;
  const int n_tx = fx->truth.n_tx;
  float *v = malloc(sizeof(float) * (size_t)rig->n_cam * n_tx);
  for (int c = 0; c < rig->n_cam; c++)
    for (int j = 0; j < n_tx; j++) {
      double acc = 0;
      for (int l = 0; l < rig->n_led; l++)
        if (code->P[(size_t)pat * rig->n_led + l] != 0)
          acc += fx->truth.m[(size_t)btf_rig_lv(rig, rot, c, l) * n_tx + j];
      v[(size_t)c * n_tx + j] = (float)acc;
    }
  double mx, lo;
  btf_cam_model_t cm = btf_cam_model_default();
  int rc = btf_cam_brightness(v, (size_t)rig->n_cam * n_tx, 0.02, &mx, &lo, NULL);
  btf_cam_bracket_t br;
  if (!rc)
    rc = btf_cam_plan_bracket(&cm, mx, lo, 30, 4, &br, NULL);
  free(v);
  if (rc)
    return rc;
  *n_exp = br.n;
  memcpy(exposures_s, br.exposure_s, sizeof(double) * br.n);
  return 0;
}

static void fx_fail(const char *what, const btf_error_t *e)
{
  fprintf(stderr, "fixture: %s: %s\n", what, e->msg);
  exit(1);
}

static void fx_init(fixture_t *fx)
{
  btf_error_t err;
  memset(fx, 0, sizeof *fx);
  btf_log_set_level(NULL, getenv("BTF_TEST_LOG") ? BTF_LOG_INFO : BTF_LOG_WARN);
  if (btf_rig_preset(&fx->rig, "tiny", &err))
    fx_fail("rig", &err);
  const int n_lv = btf_rig_n_lv(&fx->rig), c = fx->rig.rank_c;
  fx->d = fx->rig.dims_d;
  fx->U = malloc(sizeof(float) * (size_t)n_lv * fx->d);
  fx->sigma = malloc(sizeof(float) * fx->d);
  float *Us[N_TRAIN], *Ss[N_TRAIN];
  int cs[N_TRAIN];
  btf_wlra_result_t res[N_TRAIN];
  for (int i = 0; i < N_TRAIN; i++) {
    btf_data_t b;
    memset(&b, 0, sizeof b);
    if (btf_sim_render(&fx->rig, "leather", btf_sim_sample_seed("leather", 1, i), &b, &err))
      fx_fail("render", &err);
    btf_wlra_opts_t o;
    btf_wlra_opts_default(&o);
    o.method = BTF_WLRA_FAST;
    o.rank = c;
    memset(&res[i], 0, sizeof res[i]);
    if (btf_wlra(b.m, b.n_lv, b.n_tx, &o, &res[i], &err))
      fx_fail("wlra", &err);
    btf_data_free(&b);
    Us[i] = res[i].U, Ss[i] = res[i].sigma, cs[i] = res[i].c;
  }
  if (btf_basis_merge(N_TRAIN, (const float *const *)Us, (const float *const *)Ss, cs, n_lv,
                      fx->d, fx->U, fx->sigma, &err))
    fx_fail("merge", &err);
  for (int i = 0; i < N_TRAIN; i++)
    btf_wlra_result_free(&res[i]);
  /* the sample: a leather the basis never saw */
  fx->truth_seed = btf_sim_sample_seed("leather", 1, N_TRAIN + 2);
  if (btf_sim_render(&fx->rig, "leather", fx->truth_seed, &fx->truth, &err))
    fx_fail("truth", &err);
  /* the basis's own floor: weighted projection of the truth */
  {
    const int n_tx = fx->truth.n_tx;
    float *V = malloc(sizeof(float) * (size_t)fx->d * n_tx);
    float *Bh = malloc(sizeof(float) * (size_t)n_lv * n_tx);
    if (btf_project_weighted(fx->U, n_lv, fx->d, fx->truth.m, n_tx, 0, V, &err))
      fx_fail("project", &err);
    for (int i = 0; i < n_lv; i++)
      for (int j = 0; j < n_tx; j++) {
        double s = 0;
        for (int a = 0; a < fx->d; a++)
          s += (double)fx->U[(size_t)i * fx->d + a] * V[(size_t)a * n_tx + j];
        Bh[(size_t)i * n_tx + j] = (float)s;
      }
    btf_metrics_t m;
    btf_metrics_compute(fx->truth.m, Bh, (size_t)n_lv * n_tx, &m);
    fx->proj_mean_rel = m.mean_rel;
    free(V), free(Bh);
  }
  /* schedule */
  if (btf_code_smatrix(fx->rig.n_led, &fx->code, &err))
    fx_fail("code", &err);
  btf_sample_t smp[N_S];
  btf_select_opts_t so;
  btf_select_opts_default(&so);
  so.time_limit_s = 0; /* deterministic: a trial cap, not a wall-time limit */
  so.max_trials = 400;
  double kappa;
  if (btf_select(&fx->rig, fx->U, fx->sigma, fx->d, &fx->code, N_S, &so, smp, &kappa, &err))
    fx_fail("select", &err);
  btf_sched_opts_t sco;
  btf_sched_opts_default(&sco);
  sco.exposure = fx_exposure;
  sco.exposure_user = fx;
  uint64_t bfp = btf_sched_basis_fingerprint(fx->U, n_lv, fx->d, fx->sigma);
  if (btf_sched_build(&fx->rig, &fx->code, smp, N_S, 0.01, kappa, bfp, &sco, &fx->sched, &err))
    fx_fail("schedule", &err);
  const char *tmp = getenv("TMPDIR");
  snprintf(fx->dir, sizeof fx->dir, "%s/btfd-scan-test-XXXXXX", tmp && *tmp ? tmp : "/tmp");
  if (!mkdtemp(fx->dir)) {
    perror("mkdtemp");
    exit(1);
  }
  snprintf(fx->basis_path, sizeof fx->basis_path, "%s/basis.exr", fx->dir);
  snprintf(fx->sched_path, sizeof fx->sched_path, "%s/schedule.json", fx->dir);
  btf_factor_t f;
  memset(&f, 0, sizeof f);
  if (btf_factor_alloc(&f, &fx->rig, fx->d, 0))
    exit(1);
  memcpy(f.U, fx->U, sizeof(float) * (size_t)n_lv * fx->d);
  memcpy(f.sigma, fx->sigma, sizeof(float) * fx->d);
  if (btf_factor_write(fx->basis_path, &f, &err))
    fx_fail("basis write", &err);
  btf_factor_free(&f);
  if (btf_sched_write(fx->sched_path, &fx->sched, &err))
    fx_fail("schedule write", &err);
}

static void fx_free(fixture_t *fx)
{
  char cmd[400];
  snprintf(cmd, sizeof cmd, "rm -rf '%s'", fx->dir);
  if (system(cmd) != 0)
    fprintf(stderr, "could not remove %s\n", fx->dir);
  btf_rig_free(&fx->rig);
  btf_data_free(&fx->truth);
  free(fx->U), free(fx->sigma);
  btf_code_free(&fx->code);
  btf_sched_free(&fx->sched);
}

/* A sim rig of the fixture's geometry rendering the truth material; fault
 * is the fault shim's spec or NULL; time_scale the sim's wall/rig ratio. */
static btf_rigdev_t *fx_rig(fixture_t *fx, const char *fault, const char *time_scale,
                            const char *trigger)
{
  btf_kv_t kv = {0};
  char mat[64];
  snprintf(mat, sizeof mat, "leather:%" PRIu64, fx->truth_seed);
  btf_kv_set(&kv, "light", "sim");
  btf_kv_set(&kv, "camera", "sim");
  btf_kv_set(&kv, "stage", "sim");
  btf_kv_set(&kv, "trigger", trigger ? trigger : "none");
  btf_kv_set(&kv, "sim.material", mat);
  btf_kv_set(&kv, "sim.cache", "off");
  btf_kv_set(&kv, "sim.time_scale", time_scale ? time_scale : "0");
  if (fault)
    btf_kv_set(&kv, "fault", fault);
  btf_rigdev_cfg_t cfg = {.rig = &fx->rig, .kv = &kv, .state_dir = NULL};
  btf_rigdev_t *r = NULL;
  btf_error_t err;
  if (btf_rigdev_open(&cfg, &r, &err))
    fx_fail("rigdev", &err);
  btf_kv_free(&kv);
  return r;
}

/* ---- the recorder (the store's role) --------------------------------------- */
typedef struct recorder {
  pthread_mutex_t mu;
  int n_steps;
  uint8_t recorded[N_S];
  int calls[N_S];
  uint64_t checksum[N_S];
  int n_calls, n_dup;
  int order_ok;                /* steps recorded in increasing order */
  int last_step;
  /* a command issued from on_frame once step cmd_at is recorded */
  int cmd_at;
  int (*cmd)(btfd_scan_t *);
  btfd_scan_t *scan;           /* set after start, under mu */
  int n_events, n_state_events;
  char last_state[64];
} recorder_t;

static void rec_init(recorder_t *r, int n_steps)
{
  memset(r, 0, sizeof *r);
  pthread_mutex_init(&r->mu, NULL);
  r->n_steps = n_steps;
  r->order_ok = 1;
  r->last_step = -1;
  r->cmd_at = -1;
}

static int pause_deferred(btfd_scan_t *s) { return btfd_scan_pause(s, 0); }

static int rec_on_frame(void *user, const char *id, int step, const char *path,
                        uint64_t checksum, double rig_time_s)
{
  recorder_t *r = user;
  pthread_mutex_lock(&r->mu);
  r->n_calls++;
  if (step < 0 || step >= r->n_steps) {
    pthread_mutex_unlock(&r->mu);
    return -1;
  }
  if (r->recorded[step])
    r->n_dup++;
  r->recorded[step] = 1;
  r->calls[step]++;
  r->checksum[step] = checksum;
  if (step <= r->last_step)
    r->order_ok = 0;
  r->last_step = step;
  int fire = step == r->cmd_at && r->cmd;
  pthread_mutex_unlock(&r->mu);
  /* the file must be whole under its name before the record (spool rule) */
  btf_frame_t f;
  memset(&f, 0, sizeof f);
  if (btf_frame_read(path, &f, NULL) || f.checksum != checksum || f.step != step) {
    btf_frame_free(&f);
    return -1;
  }
  btf_frame_free(&f);
  if (fire) {
    btfd_scan_t *s;
    for (;;) {
      pthread_mutex_lock(&r->mu);
      s = r->scan;
      pthread_mutex_unlock(&r->mu);
      if (s)
        break;
      sched_yield();
    }
    r->cmd(s);
  }
  return 0;
}

static void rec_on_event(void *user, const char *id, const char *type, const char *json)
{
  recorder_t *r = user;
  pthread_mutex_lock(&r->mu);
  r->n_events++;
  if (!strcmp(type, "state")) {
    r->n_state_events++;
    snprintf(r->last_state, sizeof r->last_state, "%.63s", json);
  }
  pthread_mutex_unlock(&r->mu);
}

static void fx_spec(fixture_t *fx, btfd_scan_spec_t *sp, const char *name)
{
  memset(sp, 0, sizeof *sp);
  snprintf(sp->id, sizeof sp->id, "%s", name);
  snprintf(sp->sample, sizeof sp->sample, "leather-held-out");
  snprintf(sp->scan_dir, sizeof sp->scan_dir, "%s/%s", fx->dir, name);
  snprintf(sp->basis_path, sizeof sp->basis_path, "%s", fx->basis_path);
  snprintf(sp->schedule_path, sizeof sp->schedule_path, "%s", fx->sched_path);
  sp->noise_seed = 42;
}

/* Starts a scan with the recorder, publishes it to the recorder, joins it;
 * returns the final state and fills st. */
static int fx_run(fixture_t *fx, btf_rigdev_t *rig, const btfd_scan_spec_t *sp, recorder_t *r,
                  btfd_scan_status_t *st, btfd_scan_t **keep)
{
  btfd_scan_hooks_t h = {.user = r, .on_frame = rec_on_frame, .on_event = rec_on_event};
  btfd_scan_t *s = NULL;
  btf_error_t err;
  if (btfd_scan_start(rig, sp, &h, &s, &err)) {
    fprintf(stderr, "start: %s\n", err.msg);
    return -1;
  }
  pthread_mutex_lock(&r->mu);
  r->scan = s;
  pthread_mutex_unlock(&r->mu);
  if (keep) {
    *keep = s;
    return BTFD_RUNNING;
  }
  int state = btfd_scan_join(s);
  btfd_scan_status(s, st);
  btfd_scan_free(s);
  return state;
}

/* result.exr of a scan; returns 0 and fills f, or -1 if absent. */
static int fx_result(const char *scan_dir, btf_factor_t *f)
{
  char path[1200];
  snprintf(path, sizeof path, "%s/result.exr", scan_dir);
  memset(f, 0, sizeof *f);
  btf_error_t err;
  if (!btf_path_exists(path))
    return -1;
  if (btf_factor_read(path, f, &err)) {
    fprintf(stderr, "result: %s\n", err.msg);
    return -1;
  }
  return 0;
}

/* Metrics of U V against the truth. */
static void fx_result_metrics(fixture_t *fx, const btf_factor_t *f, btf_metrics_t *m)
{
  const int n_lv = btf_rig_n_lv(&fx->rig), n_tx = fx->truth.n_tx, d = f->d;
  float *Bh = malloc(sizeof(float) * (size_t)n_lv * n_tx);
  for (int i = 0; i < n_lv; i++)
    for (int j = 0; j < n_tx; j++) {
      double s = 0;
      for (int a = 0; a < d; a++)
        s += (double)f->U[(size_t)i * d + a] * f->V[(size_t)a * n_tx + j];
      Bh[(size_t)i * n_tx + j] = (float)s;
    }
  btf_metrics_compute(fx->truth.m, Bh, (size_t)n_lv * n_tx, m);
  free(Bh);
}

/* max |a - b| / max |b| over the coefficients. */
static double fx_result_diff(const btf_factor_t *a, const btf_factor_t *b)
{
  if (a->d != b->d || a->n_tx != b->n_tx)
    return INFINITY;
  double mx = 0, mb = 0;
  for (size_t k = 0; k < (size_t)a->d * a->n_tx; k++) {
    double dlt = fabs((double)a->V[k] - b->V[k]);
    if (!(dlt <= mx))
      mx = isfinite(dlt) ? dlt : INFINITY;
    if (fabs(b->V[k]) > mb)
      mb = fabs(b->V[k]);
  }
  return mb > 0 ? mx / mb : mx;
}

static int fx_frame_exists(const char *scan_dir, int step)
{
  char dir[1100], path[1200];
  snprintf(dir, sizeof dir, "%s/frames", scan_dir);
  btf_frame_path(path, sizeof path, dir, step);
  return btf_path_exists(path);
}

static void wait_state(btfd_scan_t *s, int state, double timeout_s)
{
  double t0 = btf_now_s();
  btfd_scan_status_t st;
  for (;;) {
    btfd_scan_status(s, &st);
    if (st.state == state || st.state >= BTFD_COMPLETED || btf_now_s() - t0 > timeout_s)
      return;
    usleep(2000);
  }
}

#endif
