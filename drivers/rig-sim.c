/* rig-sim.c — the simulated rig: light, camera array, stage and trigger
 * backends named "sim", sharing one simulated world.
 *
 * Model. The world holds what the devices would hold: the drive levels the
 * light last applied (and its pattern id), the angle the stage stands at,
 * per-camera frame counters, and the material. A shot renders, for the
 * rotation the stage is at, camera c's true image
 *   L[c][col] = sum_led drive[led] * B[(rot, c, led)][col]
 * (summed in double over the view's n_led x n_tx block, rounded once to
 * float) and exposes each of the n_exp exposures through sim/'s camera
 * model (btf_cam_expose: Poisson shot noise, read noise, clipping,
 * quantisation). Sum order and per-camera seeds are btf_sim_frame's: a
 * shot's raw frames equal btf_sim_frame_views(seed = the shot's seed) bit
 * for bit (tests/drivers holds it to that). The cost is streaming the
 * blocks once (paper: 11 x 39 MB) plus the camera model per pixel. The stage must stand at one
 * of the rig's rotations (to 0.01 deg), else the shot is BTF_ESTATE.
 *
 * Material. "sim.btf" = a stored BTF directory (its geometry must equal the
 * rig's), or "sim.material" = "CLASS:SEED" (default "leather:1") rendered
 * by sim/'s btf_sim_material_new. With a state directory and sim.cache on
 * (default), the material is rendered once into
 *   STATE/sim/CLASS-SEED16-RIGFP16.btf.d   (FLOAT, written to a temporary
 * directory and renamed, so a half-written cache is never used) and later
 * opens read it; without, views are rendered on demand. Either way the
 * camera keeps the n_cam view blocks of recent rotations in memory (LRU,
 * "sim.cache_mb", default 1024 MiB, at least one rotation): a schedule
 * ordered by rotation reads or renders each view once.
 *
 * Time. Every op reports the timing model's rig time (model/physics.h: the
 * owner's cfg->sim_tim, read from "sim.rig" or its preset's rig file, else
 * the built-in defaults; the camera model likewise), and the world keeps a
 * rig clock, the sum of every
 * op's rig_s. apply = led_switch_s unless the same pattern id and drive
 * are already lit (then 0): at its end the pattern is latched and settles
 * until settle_end = clock + led_settle_s; wait_ready = max(0, settle_end
 * - clock), so the stage ops and the exposure set run in between for free
 * up to the settle; move = trapezoid + rot_settle_s (0 when already
 * there); home = home_s; prepare = what is left of exposure_set_s (when
 * the exposure differs from the cameras' current one) after the rig time
 * spent since the step began (the last latch or the end of the last shot:
 * the stage moving meanwhile; the cameras are another device, so the set
 * runs in parallel with the motion, as in model/timing.c); shoot = per
 * exposure exposure_set_s (when it differs from the cameras' current one,
 * so not for a prepared first frame), trigger_s, the exposure, readout_s.
 * In the executor's order (apply, home/move, prepare, wait_ready, shoot)
 * the sum is btf_timing_schedule's step time exactly. Each op then sleeps
 * rig_s * "sim.time_scale" wall seconds (default 1, 0 = no sleep) less the
 * wall time it already spent computing, polling the cancel flag. A
 * cancelled move leaves the stage where the elapsed fraction of the move
 * put it.
 *
 * Threads. "sim.threads" (default 0 = one per online CPU, used for shots
 * of >= 16384 pixels x exposures per camera and for rendering a
 * rotation's views; N > 0: always N). Camera c's work depends on c only,
 * so frames do not depend on the thread count.
 *
 * Noise. "sim.noise" (default on). Shot i (0-based) after
 * btf_rigdev_set_noise_seed(s) renders as btf_sim_frame with seed s for
 * i = 0 and mix(s ^ mix(i)) after (mix: the splitmix64 finaliser), so a
 * step's frames depend only on the seed set for it, and `seed ^ step`
 * reproduces a scan's frames outside the daemon.
 *
 * Stamps. Frame ids count per camera from 1 (0 is never a real id);
 * stamp_pattern is the pattern id of the last apply (-1 before any or after
 * off), stamp_rot the rotation index rendered.
 *
 * Invariants. One world per composed rig (the "sim" slot of the owner),
 * freed by the last of its users to close. Settings are checked once, when
 * the world is made: any "sim.*" key not listed above, or a value that does
 * not parse, is BTF_EINVAL naming the key.
 */
#include "drivers/rig.h"
#include "drivers/rig-private.h"
#include "sim/sim.h"

#include <pthread.h>
#include <dirent.h>
#include <errno.h>
#include <ftw.h>
#include <signal.h>
#include <inttypes.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

/* Cameras per array the per-camera job tables hold. */
#define BTF_SIM_MAX_CAM 64

typedef struct rot_slot {
  int rot;                     /* -1: empty */
  uint64_t used;               /* LRU clock */
  float *blocks;               /* n_cam blocks of n_led x n_tx */
} rot_slot_t;

typedef struct sim_world {
  int users;
  void **slot;                 /* owner's "sim" slot, or NULL */
  btf_rigdev_t *owner;
  btf_rig_t rig;
  btf_cam_model_t cam;
  btf_timing_t tim;
  double time_scale;
  int noise;
  int threads;                 /* for the per-camera work, >= 1 */
  int threads_auto;            /* sim.threads unset or 0: small shots stay on one */
  /* material source: exactly one of store and mat */
  btf_store_t *store;
  btf_sim_material_t *mat;
  char source[1100];
  char truth_dir[1200];          /* the store's directory, "" without one */
  int n_slot;
  rot_slot_t *slots;
  uint64_t clock;
  size_t n_tx;
  /* rig time: the sum of every op's rig_s */
  double clock_s;
  double step_start_s;         /* clock at the last latch or shot end */
  /* light */
  double settle_end_s;         /* clock when the latched pattern has settled */
  float *drive;                /* n_led, zeros when off */
  int pattern;                 /* -1: none lit */
  uint32_t seq;
  /* stage */
  double angle_deg;
  int homed;
  /* camera */
  uint64_t noise_seed, shots_since_seed;
  uint64_t *next_id;           /* n_cam, from 1 */
  double last_exposure_s;      /* -1 before the first frame */
  btf_cam_counters_t counters;
  float *truth;                /* n_cam x n_tx: the last shot's true images */
  double *acc;                 /* n_cam x n_tx scratch */
  long pulses;
} sim_world_t;

/* sim.rig is the owner's to read (it hands over sim_cam, sim_tim): known
 * here so a config naming it is not refused as a typo */
static const char *const sim_keys[] = {"sim.btf",   "sim.material", "sim.rig",
                                       "sim.time_scale", "sim.noise", "sim.cache",
                                       "sim.cache_mb", "sim.threads"};

static uint64_t mix64(uint64_t z)
{
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

/* btf_sim_frame's seed for shot i after set_noise_seed(s) (see the top). */
static uint64_t shot_seed(uint64_t s, uint64_t i) { return i == 0 ? s : mix64(s ^ mix64(i)); }

static void world_free(sim_world_t *w)
{
  if (!w) return;
  if (w->store) btf_store_discard(w->store);
  btf_sim_material_free(w->mat);
  for (int i = 0; i < w->n_slot; i++) btf_free(w->slots[i].blocks);
  free(w->slots);
  free(w->drive);
  free(w->next_id);
  btf_free(w->truth);
  btf_free(w->acc);
  btf_rig_free(&w->rig);
  free(w);
}

static int parse_double(const btf_kv_t *kv, const char *key, double def, double lo, double hi,
                        double *out, btf_error_t *err)
{
  return btf__kv_num(kv, "sim", key, def, lo, hi, 0, out, err);
}

static int parse_onoff(const btf_kv_t *kv, const char *key, int def, int *out, btf_error_t *err)
{
  const char *v = btf_kv_get(kv, key);
  *out = def;
  if (!v) return 0;
  int b = btf__parse_bool(v);
  if (b < 0)
    return btf_error_set(err, BTF_EINVAL, "sim: %s = '%s' is not on/off", key, v);
  *out = b;
  return 0;
}

/* "CLASS:SEED" with SEED decimal or 0x hex. */
static int parse_material(const char *v, char *cls, size_t n, uint64_t *seed, btf_error_t *err)
{
  const char *colon = strchr(v, ':');
  int ok = colon && colon > v && (size_t)(colon - v) < n && colon[1];
  if (ok) {
    memcpy(cls, v, (size_t)(colon - v));
    cls[colon - v] = 0;
    char *end;
    errno = 0;
    unsigned long long s = strtoull(colon + 1, &end, 0);
    ok = !*end && !errno && colon[1] != '-';
    *seed = s;
  }
  if (ok) {
    ok = 0;
    for (int i = 0; i < btf_sim_class_count(); i++)
      if (strcmp(btf_sim_class_name(i), cls) == 0) ok = 1;
  }
  if (!ok)
    return btf_error_set(err, BTF_EINVAL,
                         "sim: sim.material = '%s' is not CLASS:SEED with CLASS one of leather, "
                         "fabric, metal, broad",
                         v);
  return 0;
}

static int rm_one(const char *path, const struct stat *st, int flag, struct FTW *f)
{
  (void)st, (void)flag, (void)f;
  return remove(path);
}

/* Removes sdir's *.tmp-PID directories whose writer is gone (a btfd killed
 * while it rendered a cache): they are never complete and never read, but
 * each holds a material's worth of disk. A live writer's is left alone. */
static void clean_stale(const char *sdir)
{
  DIR *d = opendir(sdir);
  if (!d) return;
  struct dirent *e;
  while ((e = readdir(d))) {
    const char *t = strstr(e->d_name, ".tmp-");
    if (!t) continue;
    char *end;
    errno = 0;
    const long pid = strtol(t + 5, &end, 10);
    if (errno || *end || end == t + 5 || pid <= 0 || pid == (long)getpid()) continue;
    if (kill((pid_t)pid, 0) == 0 || errno != ESRCH) continue;
    char p[1400];
    snprintf(p, sizeof p, "%s/%s", sdir, e->d_name);
    BTF_INFO("rig", "sim: removing %s, left by a writer that is gone (pid %ld)", p, pid);
    nftw(p, rm_one, 16, FTW_DEPTH | FTW_PHYS);
  }
  closedir(d);
}

/* Renders every view of the material into a FLOAT stored BTF at dir,
 * through dir.tmp-PID and a rename. */
static int render_cache(sim_world_t *w, const char *dir, const char *name, btf_error_t *err)
{
  char tmp[1300];
  snprintf(tmp, sizeof tmp, "%s.tmp-%ld", dir, (long)getpid());
  char *prov = btf_sim_material_json(w->mat);
  btf_store_t *st;
  int rc = btf_store_create(tmp, &w->rig, BTF_PIXEL_FLOAT, name, prov, &st, err);
  free(prov);
  if (rc) return rc;
  float *block = btf_alloc((size_t)w->rig.n_led * w->n_tx * sizeof(float));
  if (!block) {
    btf_store_discard(st);
    return btf_error_set(err, BTF_ENOMEM, "sim: out of memory");
  }
  btf_progress_t pg;
  btf_progress_begin(&pg, "sim material cache", btf_rig_n_view(&w->rig));
  int done = 0;
  for (int r = 0; r < w->rig.n_rot && !rc; r++)
    for (int c = 0; c < w->rig.n_cam && !rc; c++) {
      if ((rc = btf_sim_render_view(w->mat, r, c, block)))
        btf_error_set(err, rc, "sim: rendering view (%d, %d): %s", r, c, btf_strerror(rc));
      else
        rc = btf_store_write_view(st, r, c, block, err);
      btf_progress_update(&pg, ++done);
    }
  btf_progress_end(&pg);
  btf_free(block);
  if (rc) {
    btf_store_discard(st);
    nftw(tmp, rm_one, 16, FTW_DEPTH | FTW_PHYS);
    return rc;
  }
  if ((rc = btf_store_close(st, err))) {
    nftw(tmp, rm_one, 16, FTW_DEPTH | FTW_PHYS);
    return rc;
  }
  if (rename(tmp, dir) != 0) {
    int e = errno;
    /* A concurrent writer may have won the rename: its copy is as good,
     * and ours goes. */
    nftw(tmp, rm_one, 16, FTW_DEPTH | FTW_PHYS);
    if (!btf_path_exists(dir))
      return btf_error_set(err, BTF_EIO, "sim: cannot rename the material cache into place: %s",
                           strerror(e));
  }
  return 0;
}

static int world_source(sim_world_t *w, const btf_rigdev_cfg_t *cfg, int cache,
                        btf_error_t *err)
{
  const char *btf = btf_kv_get(cfg->kv, "sim.btf");
  const char *mat = btf_kv_get(cfg->kv, "sim.material");
  int rc;
  if (btf && mat)
    return btf_error_set(err, BTF_EINVAL, "sim: set sim.btf or sim.material, not both");
  if (btf) {
    if ((rc = btf_store_open(btf, &w->store, err))) return rc;
    if (!btf_rig_equal(btf_store_rig(w->store), &w->rig))
      return btf_error_set(err, BTF_EMISMATCH,
                           "sim: sim.btf = %s has a different geometry from the rig", btf);
    snprintf(w->source, sizeof w->source, "stored BTF %s", btf);
    snprintf(w->truth_dir, sizeof w->truth_dir, "%s", btf);
    return 0;
  }
  char cls[32];
  uint64_t seed = 1;
  snprintf(cls, sizeof cls, "leather");
  if (mat && (rc = parse_material(mat, cls, sizeof cls, &seed, err))) return rc;
  if ((rc = btf_sim_material_new(&w->rig, cls, seed, &w->mat, err))) return rc;
  snprintf(w->source, sizeof w->source, "material %s:%" PRIu64, cls, seed);
  if (!cache || !cfg->state_dir || !*cfg->state_dir) return 0;

  char sdir[1100], dir[1200], name[BTF_NAME_MAX];
  snprintf(sdir, sizeof sdir, "%s/sim", cfg->state_dir);
  snprintf(name, sizeof name, "%s-%016" PRIx64, cls, seed);
  snprintf(dir, sizeof dir, "%s/%s-%016" PRIx64 ".btf.d", sdir, name,
           btf_rig_fingerprint(&w->rig));
  if ((rc = btf_mkdir_p(sdir, err))) return rc;
  clean_stale(sdir);
  btf_error_t e2 = {0};
  if (btf_store_open(dir, &w->store, &e2) != 0) {
    BTF_INFO("rig", "sim: rendering %s into %s once", w->source, dir);
    if ((rc = render_cache(w, dir, name, err))) return rc;
    if ((rc = btf_store_open(dir, &w->store, err))) return rc;
  }
  if (!btf_rig_equal(btf_store_rig(w->store), &w->rig))
    return btf_error_set(err, BTF_EMISMATCH, "sim: cached material %s has another geometry",
                         dir);
  /* The cache is the source now; the renderer's tables can go. */
  btf_sim_material_free(w->mat);
  w->mat = NULL;
  snprintf(w->source + strlen(w->source), sizeof w->source - strlen(w->source),
           " (cached in %s)", dir);
  snprintf(w->truth_dir, sizeof w->truth_dir, "%s", dir);
  return 0;
}

/* The sim family's plain settings: what world_new and the key check read. */
typedef struct sim_keys {
  double time_scale, cache_mb, threads;
  int noise, cache;
} sim_keys_t;

static int parse_keys(const btf_kv_t *kv, sim_keys_t *k, btf_error_t *err)
{
  int rc = btf__kv_check_known(kv, "sim", sim_keys, (int)(sizeof sim_keys / sizeof *sim_keys), err);
  if (!rc) rc = parse_double(kv, "sim.time_scale", 1, 0, 1e6, &k->time_scale, err);
  if (!rc) rc = parse_onoff(kv, "sim.noise", 1, &k->noise, err);
  if (!rc) rc = parse_onoff(kv, "sim.cache", 1, &k->cache, err);
  if (!rc) rc = parse_double(kv, "sim.cache_mb", 1024, 0, 1e9, &k->cache_mb, err);
  if (!rc) rc = btf__kv_num(kv, "sim", "sim.threads", 0, 0, BTF_SIM_MAX_CAM, 1, &k->threads, err);
  return rc;
}

/* The sim family's keys and their values, as world_new parses them, and
 * the material as world_source does. */
int btf__sim_check(const btf_kv_t *kv, btf_error_t *err)
{
  sim_keys_t k;
  int rc = parse_keys(kv, &k, err);
  const char *mat = btf_kv_get(kv, "sim.material");
  if (!rc && mat) {
    char cls[32];
    uint64_t seed;
    rc = parse_material(mat, cls, sizeof cls, &seed, err);
  }
  return rc;
}

static int world_new(const btf_rigdev_cfg_t *cfg, sim_world_t **out, btf_error_t *err)
{
  *out = NULL;
  if (!cfg || !cfg->rig || !cfg->kv)
    return btf_error_set(err, BTF_EINVAL, "sim: missing geometry or settings");
  const btf_kv_t *kv = cfg->kv;
  sim_keys_t k;
  int rc = parse_keys(kv, &k, err);
  if (rc) return rc;
  sim_world_t *w = calloc(1, sizeof *w);
  if (!w) return btf_error_set(err, BTF_ENOMEM, "sim: out of memory");
  const int cache = k.cache;
  const double cache_mb = k.cache_mb;
  w->time_scale = k.time_scale;
  w->noise = k.noise;
  w->threads = (int)k.threads;
  w->threads_auto = w->threads == 0;
  if (w->threads == 0) {
    long n = sysconf(_SC_NPROCESSORS_ONLN);
    w->threads = n < 1 ? 1 : n > BTF_SIM_MAX_CAM ? BTF_SIM_MAX_CAM : (int)n;
  }
  w->cam = cfg->sim_cam ? *cfg->sim_cam : btf_cam_model_default();
  w->tim = cfg->sim_tim ? *cfg->sim_tim : btf_timing_default();
  if ((rc = btf_cam_check(&w->cam, err)) || (rc = btf_timing_check(&w->tim, err))) goto fail;
  if ((rc = btf_rig_copy(&w->rig, cfg->rig))) {
    rc = btf_error_set(err, BTF_ENOMEM, "sim: out of memory");
    goto fail;
  }
  w->n_tx = (size_t)btf_rig_n_tx(&w->rig);
  if (w->rig.n_cam > BTF_SIM_MAX_CAM) {
    rc = btf_error_set(err, BTF_ERANGE, "sim: %d cameras (at most %d)", w->rig.n_cam,
                       BTF_SIM_MAX_CAM);
    goto fail;
  }
  if ((rc = world_source(w, cfg, cache, err))) goto fail;

  size_t per_rot = (size_t)w->rig.n_cam * w->rig.n_led * w->n_tx * sizeof(float);
  double fit = cache_mb * 1048576.0 / (double)per_rot;
  w->n_slot = fit < 1 ? 1 : fit > w->rig.n_rot ? w->rig.n_rot : (int)fit;
  w->slots = calloc((size_t)w->n_slot, sizeof *w->slots);
  w->drive = calloc((size_t)w->rig.n_led, sizeof *w->drive);
  w->next_id = malloc((size_t)w->rig.n_cam * sizeof *w->next_id);
  w->truth = btf_alloc((size_t)w->rig.n_cam * w->n_tx * sizeof(float));
  w->acc = btf_alloc((size_t)w->rig.n_cam * w->n_tx * sizeof(double));
  if (!w->slots || !w->drive || !w->next_id || !w->truth || !w->acc) {
    rc = btf_error_set(err, BTF_ENOMEM, "sim: out of memory");
    goto fail;
  }
  for (int i = 0; i < w->n_slot; i++) w->slots[i].rot = -1;
  for (int c = 0; c < w->rig.n_cam; c++) w->next_id[c] = 1;
  w->pattern = -1;
  w->last_exposure_s = -1;
  w->owner = cfg->owner;
  BTF_INFO("rig", "sim: %s, time scale %g, noise %s, %d rotation(s) in memory", w->source,
           w->time_scale, w->noise ? "on" : "off", w->n_slot);
  *out = w;
  return 0;
fail:
  world_free(w);
  return rc;
}

/* The owner's shared world (made on first use), or a private one. */
static int world_get(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  *self = NULL;
  void **slot = cfg ? btf__rigdev_slot(cfg->owner, "sim") : NULL;
  if (slot && *slot) {
    sim_world_t *w = *slot;
    w->users++;
    *self = w;
    return 0;
  }
  sim_world_t *w;
  int rc = world_new(cfg, &w, err);
  if (rc) return rc;
  w->users = 1;
  w->slot = slot;
  if (slot) *slot = w;
  *self = w;
  return 0;
}

static void world_put(void *self)
{
  sim_world_t *w = self;
  if (!w || --w->users > 0) return;
  if (w->slot) *w->slot = NULL;
  world_free(w);
}

/* Sleeps what is left of rig_s * time_scale after the op's own work
 * (started at t0). */
static int pace(sim_world_t *w, double rig_s, double t0)
{
  if (w->time_scale == 0) return btf__rig_sleep(w->owner, 0);
  return btf__rig_sleep(w->owner, rig_s * w->time_scale - (btf_now_s() - t0));
}

/* ---- light ------------------------------------------------------------- */

static int light_apply(void *self, const float *drive, int n_led, int pattern_id,
                       double *rig_s, btf_error_t *err)
{
  sim_world_t *w = self;
  double t0 = btf_now_s();
  if (rig_s) *rig_s = 0;
  if (!drive || n_led != w->rig.n_led)
    return btf_error_set(err, BTF_EINVAL, "sim light: %d drive levels for %d LEDs", n_led,
                         w->rig.n_led);
  for (int l = 0; l < n_led; l++)
    if (!(drive[l] >= 0 && drive[l] <= 1))
      return btf_error_set(err, BTF_EINVAL, "sim light: drive[%d] = %g not in [0, 1]", l,
                           drive[l]);
  int same = w->pattern == pattern_id && pattern_id >= 0 &&
             memcmp(w->drive, drive, (size_t)n_led * sizeof *drive) == 0;
  double t = same ? 0 : w->tim.led_switch_s;
  if (rig_s) *rig_s = t;
  /* The pattern is lit (latched) from the switch's end on and settles in
   * the background; a cancelled switch leaves it lit anyway. */
  memcpy(w->drive, drive, (size_t)n_led * sizeof *drive);
  w->pattern = pattern_id;
  w->seq++;
  w->clock_s += t;
  if (!same) {
    w->settle_end_s = w->clock_s + w->tim.led_settle_s;
    w->step_start_s = w->clock_s;
  }
  return pace(w, t, t0);
}

static int light_wait_ready(void *self, double *rig_s, btf_error_t *err)
{
  sim_world_t *w = self;
  double t0 = btf_now_s();
  double t = w->settle_end_s > w->clock_s ? w->settle_end_s - w->clock_s : 0;
  if (rig_s) *rig_s = t;
  w->clock_s += t;
  int rc = pace(w, t, t0);
  if (rc) return btf_error_set(err, rc, "sim light: settle wait cancelled");
  return 0;
}

static int light_off(void *self, btf_error_t *err)
{
  sim_world_t *w = self;
  memset(w->drive, 0, (size_t)w->rig.n_led * sizeof *w->drive);
  w->pattern = -1;
  w->seq++;
  w->settle_end_s = w->clock_s; /* nothing lit, nothing to settle */
  return 0;
}

static int light_status(void *self, btf_light_status_t *st, btf_error_t *err)
{
  sim_world_t *w = self;
  memset(st, 0, sizeof *st);
  st->ready = w->clock_s >= w->settle_end_s; /* settled by the rig clock */
  st->temperature_c = NAN; /* the sim has no thermal model */
  st->seq = w->seq;
  return 0;
}

static int light_open(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  return world_get(self, cfg, err);
}

const btf_light_ops_t btf__sim_light_ops = {
  .name = "sim", .open = light_open, .apply = light_apply, .off = light_off,
  .status = light_status, .close = world_put, .wait_ready = light_wait_ready,
};

/* ---- stage ------------------------------------------------------------- */

static double wrap180(double d)
{
  d = fmod(d, 360.0);
  if (d > 180) d -= 360;
  if (d < -180) d += 360;
  return d;
}

static int stage_home(void *self, double *rig_s, btf_error_t *err)
{
  sim_world_t *w = self;
  double t0 = btf_now_s();
  if (rig_s) *rig_s = w->tim.home_s;
  w->clock_s += w->tim.home_s;
  int rc = pace(w, w->tim.home_s, t0);
  if (rc) return btf_error_set(err, rc, "sim stage: homing cancelled");
  w->angle_deg = 0;
  w->homed = 1;
  return 0;
}

static int stage_move(void *self, double angle_deg, double *rig_s, btf_error_t *err)
{
  sim_world_t *w = self;
  double t0 = btf_now_s();
  if (rig_s) *rig_s = 0;
  if (!isfinite(angle_deg))
    return btf_error_set(err, BTF_EINVAL, "sim stage: target %g deg", angle_deg);
  if (!w->homed) return btf_error_set(err, BTF_ESTATE, "sim stage: not homed (home first)");
  double delta = wrap180(angle_deg - w->angle_deg);
  double t = fabs(delta) > 1e-9 ? btf_timing_move_s(&w->tim, delta) + w->tim.rot_settle_s : 0;
  if (rig_s) *rig_s = t;
  w->clock_s += t;
  int rc = pace(w, t, t0);
  if (rc) {
    /* Stopped part way: where the elapsed fraction of the move got to. */
    double frac = w->time_scale > 0 && t > 0 ? (btf_now_s() - t0) / (t * w->time_scale) : 0;
    if (frac > 1) frac = 1;
    w->angle_deg = fmod(w->angle_deg + frac * delta + 360.0, 360.0);
    return btf_error_set(err, rc, "sim stage: move cancelled at %.3f deg", w->angle_deg);
  }
  w->angle_deg = fmod(fmod(angle_deg, 360.0) + 360.0, 360.0);
  return 0;
}

static int stage_stop(void *self, btf_error_t *err) { return 0; }

static int stage_position(void *self, double *angle_deg, btf_error_t *err)
{
  sim_world_t *w = self;
  *angle_deg = w->angle_deg;
  return 0;
}

static int stage_open(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  return world_get(self, cfg, err);
}

const btf_stage_ops_t btf__sim_stage_ops = {
  .name = "sim", .open = stage_open, .home = stage_home, .move = stage_move,
  .stop = stage_stop, .position = stage_position, .close = world_put,
};

/* ---- camera array ------------------------------------------------------ */

/* The rotation index the stage stands at, or -1. */
static int current_rot(const sim_world_t *w)
{
  for (int r = 0; r < w->rig.n_rot; r++)
    if (fabs(wrap180(w->angle_deg - w->rig.rot_deg[r])) <= 0.01) return r;
  return -1;
}

/* Per-camera work on up to w->threads threads (core's parallel for). Each
 * camera's result depends on its index only, so frames do not depend on the
 * thread count. */
typedef struct shot_job {
  sim_world_t *w;
  const float *blocks;
  int n_exp;
  const double *exposure_s;
  btf_cam_shot_t *out;
  uint64_t seed;
  int rc[BTF_SIM_MAX_CAM];
  char msg[BTF_SIM_MAX_CAM][160];
} shot_job_t;

static void run_per_camera(sim_world_t *w, int parallel, void (*fn)(void *, int), void *arg)
{
  btf_parallel_for(w->rig.n_cam, parallel ? w->threads : 1, fn, arg);
}

typedef struct fill_job {
  sim_world_t *w;
  int rot;
  float *blocks;
  int rc[BTF_SIM_MAX_CAM];
} fill_job_t;

/* btf_sim_render_view is thread-safe over views of one material. */
static void fill_camera(void *arg, int c)
{
  fill_job_t *j = arg;
  j->rc[c] = btf_sim_render_view(j->w->mat, j->rot, c,
                                 j->blocks + (size_t)c * j->w->rig.n_led * j->w->n_tx);
}

/* The n_cam view blocks of rotation rot, read or rendered into the least
 * recently used slot when not in memory. */
static int rot_blocks(sim_world_t *w, int rot, const float **out, btf_error_t *err)
{
  rot_slot_t *s = NULL;
  for (int i = 0; i < w->n_slot; i++)
    if (w->slots[i].rot == rot) s = &w->slots[i];
  if (!s) {
    s = &w->slots[0];
    for (int i = 1; i < w->n_slot; i++)
      if (w->slots[i].used < s->used) s = &w->slots[i];
    size_t blk = (size_t)w->rig.n_led * w->n_tx;
    if (!s->blocks) s->blocks = btf_alloc((size_t)w->rig.n_cam * blk * sizeof(float));
    if (!s->blocks) return btf_error_set(err, BTF_ENOMEM, "sim camera: out of memory");
    s->rot = -1;
    if (w->store) {
      /* The store reads through one scratch buffer: one view at a time. */
      for (int c = 0; c < w->rig.n_cam; c++) {
        int rc = btf_store_read_view(w->store, rot, c, s->blocks + c * blk, err);
        if (rc) return rc;
      }
    } else {
      fill_job_t job = {w, rot, s->blocks, {0}};
      run_per_camera(w, 1, fill_camera, &job);
      for (int c = 0; c < w->rig.n_cam; c++)
        if (job.rc[c])
          return btf_error_set(err, job.rc[c], "sim camera: rendering view (%d, %d) of %s: %s",
                               rot, c, w->source, btf_strerror(job.rc[c]));
    }
    s->rot = rot;
  }
  s->used = ++w->clock;
  *out = s->blocks;
  return 0;
}

static void shot_camera(void *arg, int c)
{
  shot_job_t *j = arg;
  sim_world_t *w = j->w;
  const int n_led = w->rig.n_led;
  const size_t n_tx = w->n_tx;
  float *y = w->truth + c * n_tx;
  double *acc = w->acc + c * n_tx;
  const float *view = j->blocks + (size_t)c * n_led * n_tx;
  /* Summed in double in LED order, skipping dark LEDs, exactly as sim/'s
   * btf_sim_frame does, so the frames are bit-identical to its. */
  memset(acc, 0, n_tx * sizeof *acc);
  for (int l = 0; l < n_led; l++) {
    const double d = w->drive[l];
    if (d == 0) continue;
    const float *row = view + (size_t)l * n_tx;
    for (size_t t = 0; t < n_tx; t++) acc[t] += d * row[t];
  }
  for (size_t t = 0; t < n_tx; t++) y[t] = (float)acc[t];
  btf_sim_rng_t rng;
  btf_sim_rng_seed(&rng, mix64(j->seed + 0x9e3779b97f4a7c15ULL * (uint64_t)(c + 1)));
  j->rc[c] = 0;
  for (int k = 0; k < j->n_exp && !j->rc[c]; k++) {
    btf_error_t e2 = {0};
    j->rc[c] = btf_cam_expose(&w->cam, y, n_tx, j->exposure_s[k], w->noise ? &rng : NULL,
                              j->out->raw + ((size_t)c * j->n_exp + k) * n_tx, NULL, &e2);
    if (j->rc[c]) snprintf(j->msg[c], sizeof j->msg[c], "%.150s", e2.msg);
  }
}

static int cam_n(void *self) { return ((sim_world_t *)self)->rig.n_cam; }

static int cam_shoot(void *self, int n_exp, const double *exposure_s, btf_cam_shot_t *out,
                     double *rig_s, btf_error_t *err)
{
  sim_world_t *w = self;
  double t0 = btf_now_s();
  if (rig_s) *rig_s = 0;
  const int n_cam = w->rig.n_cam;
  const size_t n_tx = w->n_tx;
  if (!out || !exposure_s || n_exp < 1 || n_exp > 16)
    return btf_error_set(err, BTF_EINVAL, "sim camera: %d exposures (1..16)", n_exp);
  if (out->n_cam != n_cam || out->n_exp != n_exp || out->n_px != n_tx)
    return btf_error_set(err, BTF_EINVAL,
                         "sim camera: shot allocated for %d cameras x %d exposures x %zu px, "
                         "the rig gives %d x %d x %zu",
                         out->n_cam, out->n_exp, out->n_px, n_cam, n_exp, n_tx);
  for (int k = 0; k < n_exp; k++)
    if (!(exposure_s[k] > 0) || !isfinite(exposure_s[k]))
      return btf_error_set(err, BTF_EINVAL, "sim camera: exposure %d = %g s", k, exposure_s[k]);
  int rot = current_rot(w);
  if (rot < 0)
    return btf_error_set(err, BTF_ESTATE,
                         "sim camera: stage at %.3f deg is not at a rotation of the rig",
                         w->angle_deg);
  const float *blocks = NULL;
  int rc = rot_blocks(w, rot, &blocks, err);
  if (rc) return rc;

  shot_job_t job = {.w = w, .blocks = blocks, .n_exp = n_exp, .exposure_s = exposure_s,
                    .out = out,
                    .seed = shot_seed(w->noise_seed, w->shots_since_seed)};
  /* Threads pay off once a camera's bracket is large (paper: 49152 px);
   * an explicit sim.threads always uses them. */
  run_per_camera(w, !w->threads_auto || n_tx * (size_t)n_exp >= 16384, shot_camera, &job);
  for (int c = 0; c < n_cam; c++)
    if (job.rc[c]) {
      const char *m = job.msg[c];
      return btf_error_set(err, job.rc[c], "sim camera %d (view %d, %d of %s): %s", c, rot, c,
                           w->source, m);
    }
  btf_hdr_noise_t nz;
  btf_cam_hdr_noise(&w->cam, &nz);
  for (int c = 0; c < n_cam; c++) {
    for (int k = 0; k < n_exp; k++) out->frame_id[c * n_exp + k] = w->next_id[c]++;
    out->stamp_pattern[c] = w->pattern;
    out->stamp_rot[c] = rot;
    out->hdr[c] = nz;
  }
  double t = 0;
  for (int k = 0; k < n_exp; k++) {
    out->exposure_s[k] = exposure_s[k];
    if (exposure_s[k] != w->last_exposure_s) t += w->tim.exposure_set_s;
    w->last_exposure_s = exposure_s[k];
    t += w->tim.trigger_s + exposure_s[k] + w->tim.readout_s;
  }
  w->shots_since_seed++;
  w->counters.frames += (long)n_cam * n_exp;
  w->counters.n_per = n_cam < BTF_CAM_COUNTED ? n_cam : BTF_CAM_COUNTED;
  for (int c = 0; c < w->counters.n_per; c++) w->counters.per[c].frames += n_exp;
  if (rig_s) *rig_s = t;
  w->clock_s += t;
  w->step_start_s = w->clock_s;
  rc = pace(w, t, t0);
  if (rc) return btf_error_set(err, rc, "sim camera: shot cancelled");
  return 0;
}

static int cam_prepare(void *self, double exposure_s, double *rig_s, btf_error_t *err)
{
  sim_world_t *w = self;
  double t0 = btf_now_s();
  if (rig_s) *rig_s = 0;
  if (!(exposure_s > 0) || !isfinite(exposure_s))
    return btf_error_set(err, BTF_EINVAL, "sim camera: exposure %g s", exposure_s);
  double t = 0;
  if (exposure_s != w->last_exposure_s) {
    /* In parallel with whatever the stage did since the step began. */
    double overlap = w->clock_s - w->step_start_s;
    t = w->tim.exposure_set_s > overlap ? w->tim.exposure_set_s - overlap : 0;
  }
  w->last_exposure_s = exposure_s;
  if (rig_s) *rig_s = t;
  w->clock_s += t;
  int rc = pace(w, t, t0);
  if (rc) return btf_error_set(err, rc, "sim camera: exposure set cancelled");
  return 0;
}

static void cam_counters(void *self, btf_cam_counters_t *c) { *c = ((sim_world_t *)self)->counters; }

static int cam_truth_dir(void *self, char *buf, size_t n)
{
  const sim_world_t *w = self;
  if (!w->truth_dir[0]) return BTF_ENOTFOUND;
  return (size_t)snprintf(buf, n, "%s", w->truth_dir) < n ? 0 : BTF_ERANGE;
}

static int cam_set_noise_seed(void *self, uint64_t seed)
{
  sim_world_t *w = self;
  w->noise_seed = seed;
  w->shots_since_seed = 0;
  return 0;
}

static int cam_open(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  return world_get(self, cfg, err);
}

const btf_camera_ops_t btf__sim_camera_ops = {
  .name = "sim", .open = cam_open, .n_cam = cam_n, .shoot = cam_shoot,
  .counters = cam_counters, .close = world_put, .set_noise_seed = cam_set_noise_seed,
  .truth_dir = cam_truth_dir,
  .prepare = cam_prepare,
};

/* ---- trigger: software pulses, a door that is always shut ------------- */

static int trig_pulse(void *self, btf_error_t *err)
{
  ((sim_world_t *)self)->pulses++;
  return 0;
}

static int trig_interlock(void *self, int *is_open, btf_error_t *err)
{
  *is_open = 0;
  return 0;
}

static int trig_open(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  return world_get(self, cfg, err);
}

const btf_trigger_ops_t btf__sim_trigger_ops = {
  .name = "sim", .open = trig_open, .pulse = trig_pulse, .interlock_open = trig_interlock,
  .close = world_put,
};

/* ---- test hook ---------------------------------------------------------- */

const float *btf__sim_truth(btf_rigdev_t *owner, int cam)
{
  void **slot = btf__rigdev_slot(owner, "sim");
  sim_world_t *w = slot ? *slot : NULL;
  if (!w || cam < 0 || cam >= w->rig.n_cam) return NULL;
  return w->truth + (size_t)cam * w->n_tx;
}
