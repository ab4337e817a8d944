/* test-rig.c — the rig composer and the sim backends (drivers/rig.h).
 *
 * Expected values come from outside the code under test: radiance is summed
 * here in double from the random stored BTF this test wrote; rig times are
 * the physics.h defaults worked by hand (the trapezoid of docs/rig-model.md);
 * DN from the camera equation of physics.h written out again. */
#include "check.h"
#include "rig-util.h"
#include "sim/sim.h"

#include <dirent.h>
#include <pthread.h>
#include <stdatomic.h>
#include <math.h>
#include <unistd.h>

static btf_rig_t rig;
static char *tmp, *btf_dir;

#define SIM_KV(...) ((const char *const[]){"light=sim", "camera=sim", "stage=sim", __VA_ARGS__, NULL})

static void test_compose(void)
{
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  char bkv[600];
  snprintf(bkv, sizeof bkv, "sim.btf=%s", btf_dir);
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=0"), &r, &err) == 0);
  CHECK(r != NULL);
  if (r) {
    btf_rigdev_health_t h;
    btf_rigdev_health(r, &h);
    CHECK(strcmp(h.light, "sim") == 0 && strcmp(h.camera, "sim") == 0 &&
          strcmp(h.stage, "sim") == 0 && strcmp(h.trigger, "none") == 0);
    CHECK(h.simulated == 1);
    void *self = (void *)1;
    CHECK(btf_rigdev_trigger(r, &self) == NULL);
    CHECK(btf_rigdev_light(r, &self) != NULL && self != NULL);
    CHECK(btf_rigdev_camera(r, &self)->n_cam(self) == rig.n_cam);
    CHECK(btf_rig_equal(btf_rigdev_geometry(r), &rig));
    btf_rigdev_close(r);
  }
  /* All four roles on the sim share one world: opening and closing in any
   * order frees it once (ASan/valgrind would see a double free). */
  r = NULL;
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=0", "trigger=sim"), &r, &err) == 0);
  if (r) {
    void *ts;
    const btf_trigger_ops_t *t = btf_rigdev_trigger(r, &ts);
    int open_ = -1;
    CHECK(t && t->pulse(ts, &err) == 0 && t->interlock_open(ts, &open_, &err) == 0 && open_ == 0);
    btf_rigdev_close(r);
  }
  struct {
    const char *const *kv;
    const char *must;
  } bad[] = {
    {(const char *const[]){"light=sim", "camera=gige", "stage=sim", NULL}, "camera = 'gige'"},
    {(const char *const[]){"light=sim", "camera=sim", NULL}, "'stage' missing"},
    {(const char *const[]){"light=dome", "camera=sim", "stage=sim", NULL}, "light = 'dome'"},
    {(const char *const[]){"light=sim", "camera=sim", "stage=sim", "trigger=gpio9", NULL},
     "trigger = 'gpio9'"},
  };
  for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
    r = (btf_rigdev_t *)1;
    memset(&err, 0, sizeof err);
    int rc = du_open(&rig, bad[i].kv, &r, &err);
    CHECK_MSG(rc == BTF_EINVAL && r == NULL, "case %zu rc %d", i, rc);
    CHECK_MSG(strstr(err.msg, bad[i].must) && strstr(err.msg, "built: sim"), "case %zu: %s", i,
              err.msg);
  }
  CHECK(btf_camera_backend("sim") == &btf__sim_camera_ops);
  CHECK(btf_camera_backend("nope") == NULL && btf_light_backend(NULL) == NULL);
}

static void test_bad_settings(void)
{
  struct {
    const char *kv, *key;
    int code;
  } bad[] = {
    {"sim.time_scale=-1", "sim.time_scale", BTF_EINVAL},
    {"sim.time_scale=fast", "sim.time_scale", BTF_EINVAL},
    {"sim.noise=maybe", "sim.noise", BTF_EINVAL},
    {"sim.cache=2", "sim.cache", BTF_EINVAL},
    {"sim.colour=red", "sim.colour", BTF_EINVAL},
    {"sim.material=wood:1", "sim.material", BTF_EINVAL},
    {"sim.material=leather:-3", "sim.material", BTF_EINVAL},
    {"sim.material=leather", "sim.material", BTF_EINVAL},
    {"sim.btf=/nonexistent/x.btf.d", "x.btf.d", 1},
  };
  for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
    btf_rigdev_t *r = NULL;
    btf_error_t err = {0};
    int rc = du_open(&rig, SIM_KV(bad[i].kv), &r, &err);
    CHECK_MSG(bad[i].code == 1 ? rc < 0 : rc == bad[i].code, "case %s: rc %d", bad[i].kv, rc);
    CHECK_MSG(strstr(err.msg, bad[i].key) != NULL, "case %s: '%s'", bad[i].kv, err.msg);
    CHECK(r == NULL);
    btf_rigdev_close(r);
  }
  /* A stored BTF of another geometry is refused, naming the mismatch. */
  btf_rig_t other = {0};
  btf_rig_preset(&other, "tiny", NULL);
  other.width = 4;
  other.height = 4;
  char *d2 = malloc(strlen(tmp) + 16);
  sprintf(d2, "%s/o.btf.d", tmp);
  CHECK(du_random_btf(&other, d2, 5, NULL) == 0);
  char kvb[600];
  snprintf(kvb, sizeof kvb, "sim.btf=%s", d2);
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  CHECK(du_open(&rig, SIM_KV(kvb), &r, &err) == BTF_EMISMATCH);
  CHECK(strstr(err.msg, "geometry") != NULL);
  btf_rig_free(&other);
  free(d2);
}

static void test_stamps(void)
{
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  char bkv[600];
  snprintf(bkv, sizeof bkv, "sim.btf=%s", btf_dir);
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=0"), &r, &err) == 0);
  if (!r) return;
  du_ops_t o = du_ops_of(r);
  double t;
  float drive[256] = {0};
  btf_cam_shot_t shot;
  CHECK(btf_cam_shot_alloc(&shot, rig.n_cam, 2, (size_t)btf_rig_n_tx(&rig)) == 0);
  double ex[2] = {0.01, 0.02};
  /* Not homed: the stage refuses to move. */
  CHECK(o.S->move(o.ss, 90, &t, &err) == BTF_ESTATE);
  CHECK(o.S->home(o.ss, &t, &err) == 0);
  uint64_t last_id[16] = {0};
  for (int n = 0; n < 10; n++) {
    int rot = (n * 3) % rig.n_rot;
    for (int l = 0; l < rig.n_led; l++) drive[l] = (l + n) % 3 == 0 ? 1.0f : 0.0f;
    CHECK(o.S->move(o.ss, rig.rot_deg[rot], &t, &err) == 0);
    CHECK(o.L->apply(o.ls, drive, rig.n_led, 100 + n, &t, &err) == 0);
    CHECK(o.L->wait_ready(o.ls, &t, &err) == 0); /* settled: ready below */
    CHECK(o.C->shoot(o.cs, 2, ex, &shot, &t, &err) == 0);
    double deg = -1;
    CHECK(o.S->position(o.ss, &deg, &err) == 0 && fabs(deg - rig.rot_deg[rot]) < 1e-9);
    for (int c = 0; c < rig.n_cam; c++) {
      CHECK_MSG(shot.stamp_pattern[c] == 100 + n, "shot %d cam %d: pattern %d", n, c,
                shot.stamp_pattern[c]);
      CHECK_MSG(shot.stamp_rot[c] == rot, "shot %d cam %d: rot %d vs %d", n, c, shot.stamp_rot[c],
                rot);
      for (int k = 0; k < 2; k++) {
        uint64_t id = shot.frame_id[c * 2 + k];
        CHECK(id > last_id[c] && id == (uint64_t)(n * 2 + k + 1));
        last_id[c] = id;
      }
    }
    btf_light_status_t st;
    CHECK(o.L->status(o.ls, &st, &err) == 0 && st.ready && st.seq == (uint32_t)(n + 1));
  }
  CHECK(o.L->off(o.ls, &err) == 0);
  CHECK(o.C->shoot(o.cs, 2, ex, &shot, &t, &err) == 0);
  CHECK(shot.stamp_pattern[0] == -1);
  /* Between rotations: nothing to render. */
  CHECK(o.S->move(o.ss, rig.rot_deg[1] + 5, &t, &err) == 0);
  CHECK(o.C->shoot(o.cs, 2, ex, &shot, &t, &err) == BTF_ESTATE);
  CHECK(strstr(err.msg, "not at a rotation") != NULL);
  /* The shorter way round: 350 deg from 0 is -10, and positions wrap. */
  CHECK(o.S->home(o.ss, &t, &err) == 0);
  CHECK(o.S->move(o.ss, -10, &t, &err) == 0);
  double deg;
  CHECK(o.S->position(o.ss, &deg, &err) == 0 && fabs(deg - 350) < 1e-9);
  CHECK_NEAR(t, 10.0 / 10 + 10.0 / 10 + 1.0, 1e-12); /* d = v^2/a = 10: d/v + v/a, settle */
  CHECK(o.S->move(o.ss, 5, &t, &err) == 0);             /* 15 deg back: d >= 10 */
  CHECK_NEAR(t, 15.0 / 10 + 1.0 + 1.0, 1e-12);
  CHECK(o.S->move(o.ss, 7.5, &t, &err) == 0);           /* 2.5 deg: triangular */
  CHECK_NEAR(t, 2 * sqrt(2.5 / 10) + 1.0, 1e-12);
  /* Wrong shot shape. */
  btf_cam_shot_t s3;
  CHECK(btf_cam_shot_alloc(&s3, rig.n_cam, 3, (size_t)btf_rig_n_tx(&rig)) == 0);
  CHECK(o.C->shoot(o.cs, 2, ex, &s3, &t, &err) == BTF_EINVAL);
  btf_cam_shot_free(&s3);
  CHECK(btf_cam_shot_alloc(&s3, 0, 3, 10) == BTF_EINVAL);
  /* Bad drive. */
  drive[0] = 1.5f;
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 1, &t, &err) == BTF_EINVAL);
  drive[0] = NAN;
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 1, &t, &err) == BTF_EINVAL);
  CHECK(o.L->apply(o.ls, drive, rig.n_led - 1, 1, &t, &err) == BTF_EINVAL);
  btf_cam_shot_free(&shot);
  btf_rigdev_close(r);
}

/* The camera equation of physics.h, noise-free: mean electrons clipped at
 * the well, then DN = round(e / gain + black) clamped to the bit depth. */
static double expect_dn(const btf_cam_model_t *c, double L, double t)
{
  double e = (c->scale_e_per_s * L + c->dark_e_per_s) * t;
  if (e > c->full_well_e) e = c->full_well_e;
  double v = floor(e / c->gain_e_per_dn + c->black_dn + 0.5);
  double mx = (1 << c->bit_depth) - 1;
  return v < 0 ? 0 : v > mx ? mx : v;
}

static void test_radiance(const btf_data_t *truth)
{
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  char bkv[600];
  snprintf(bkv, sizeof bkv, "sim.btf=%s", btf_dir);
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=0", "sim.noise=off"), &r, &err) == 0);
  if (!r) return;
  du_ops_t o = du_ops_of(r);
  const size_t n_tx = (size_t)btf_rig_n_tx(&rig);
  btf_cam_shot_t shot;
  CHECK(btf_cam_shot_alloc(&shot, rig.n_cam, 2, n_tx) == 0);
  const btf_cam_model_t cm = btf_cam_model_default();
  double t;
  CHECK(o.S->home(o.ss, &t, &err) == 0);
  uint64_t s = 77;
  float drive[256];
  double max_rel = 0;
  long dn_exact = 0, dn_total = 0, dn_off = 0;
  for (int trial = 0; trial < 6; trial++) {
    int rot = (trial * 5 + 1) % rig.n_rot;
    for (int l = 0; l < rig.n_led; l++) {
      double u = du_u01(&s);
      drive[l] = u < 0.3 ? 0.0f : (float)u;
    }
    /* Exposures that keep the brightest sum (<= n_led * 1.01) under the well. */
    double sum_max = 0;
    for (int l = 0; l < rig.n_led; l++) sum_max += drive[l] * 1.01;
    double ex[2] = {0.3 * cm.full_well_e / (cm.scale_e_per_s * sum_max),
                    0.9 * cm.full_well_e / (cm.scale_e_per_s * sum_max)};
    CHECK(o.S->move(o.ss, rig.rot_deg[rot], &t, &err) == 0);
    CHECK(o.L->apply(o.ls, drive, rig.n_led, trial, &t, &err) == 0);
    CHECK(o.C->shoot(o.cs, 2, ex, &shot, &t, &err) == 0);
    for (int c = 0; c < rig.n_cam; c++) {
      const float *got = btf__sim_truth(r, c);
      CHECK(got != NULL);
      if (!got) continue;
      for (size_t j = 0; j < n_tx; j++) {
        double want = 0;
        for (int l = 0; l < rig.n_led; l++)
          want += (double)drive[l] *
                  truth->m[(size_t)btf_rig_lv(&rig, rot, c, l) * n_tx + j];
        double rel = fabs(got[j] - want) / want;
        if (rel > max_rel) max_rel = rel;
        for (int k = 0; k < 2; k++) {
          double d = shot.raw[((size_t)c * 2 + k) * n_tx + j] - expect_dn(&cm, want, ex[k]);
          dn_total++;
          dn_exact += d == 0;
          dn_off += fabs(d) > 1;
        }
      }
      CHECK(shot.hdr[c].scale_e_per_s == cm.scale_e_per_s &&
            shot.hdr[c].black_dn == cm.black_dn && shot.hdr[c].gain_e_per_dn == cm.gain_e_per_dn);
    }
  }
  fprintf(stderr, "radiance: max relative error %.3g; DN exact %ld / %ld, off by > 1: %ld\n",
          max_rel, dn_exact, dn_total, dn_off);
  /* summed in double, rounded once to float: half an ulp */
  CHECK(max_rel <= 6e-8);
  CHECK(dn_off == 0);
  CHECK(dn_exact >= dn_total * 99 / 100);
  btf_cam_shot_free(&shot);
  btf_rigdev_close(r);
}

static void test_noise_seed(void)
{
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  char bkv[600];
  snprintf(bkv, sizeof bkv, "sim.btf=%s", btf_dir);
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=0"), &r, &err) == 0);
  if (!r) return;
  du_ops_t o = du_ops_of(r);
  const size_t n_tx = (size_t)btf_rig_n_tx(&rig), n = rig.n_cam * 2 * n_tx;
  btf_cam_shot_t a, b, c;
  btf_cam_shot_alloc(&a, rig.n_cam, 2, n_tx);
  btf_cam_shot_alloc(&b, rig.n_cam, 2, n_tx);
  btf_cam_shot_alloc(&c, rig.n_cam, 2, n_tx);
  double ex[2] = {0.005, 0.01}, t;
  float drive[256];
  for (int l = 0; l < rig.n_led; l++) drive[l] = 0.5f;
  CHECK(o.S->home(o.ss, &t, &err) == 0);
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 1, &t, &err) == 0);
  CHECK(btf_rigdev_set_noise_seed(r, 1234) == 0);
  CHECK(o.C->shoot(o.cs, 2, ex, &a, &t, &err) == 0);
  CHECK(o.C->shoot(o.cs, 2, ex, &c, &t, &err) == 0); /* shot 1 after the seed */
  CHECK(btf_rigdev_set_noise_seed(r, 1234) == 0);
  CHECK(o.C->shoot(o.cs, 2, ex, &b, &t, &err) == 0);
  CHECK(memcmp(a.raw, b.raw, n * sizeof *a.raw) == 0);   /* same seed, same frames */
  CHECK(memcmp(a.raw, c.raw, n * sizeof *a.raw) != 0);   /* next shot, new noise */
  CHECK(btf_rigdev_set_noise_seed(r, 1235) == 0);
  CHECK(o.C->shoot(o.cs, 2, ex, &b, &t, &err) == 0);
  long differ = 0;
  for (size_t i = 0; i < n; i++) differ += a.raw[i] != b.raw[i];
  CHECK(differ > (long)n / 2);
  btf_cam_shot_free(&a);
  btf_cam_shot_free(&b);
  btf_cam_shot_free(&c);
  btf_rigdev_close(r);
}

static uint64_t mix(uint64_t z)
{
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

/* The sim camera is sim/'s camera model: with noise, shot i after
 * set_noise_seed(s) gives btf_sim_frame_views' frames for the seed
 * rig-sim.c documents (s, then mix(s ^ mix(i))), bit for bit. */
static void test_same_as_sim_frame(void)
{
  char bkv[600];
  snprintf(bkv, sizeof bkv, "sim.btf=%s", btf_dir);
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=0"), &r, &err) == 0);
  if (!r) return;
  du_ops_t o = du_ops_of(r);
  const size_t n_tx = (size_t)btf_rig_n_tx(&rig);
  btf_store_t *st = NULL;
  CHECK(btf_store_open(btf_dir, &st, &err) == 0);
  float **views = malloc(rig.n_cam * sizeof *views);
  const int rot = 3;
  for (int c = 0; c < rig.n_cam; c++) {
    views[c] = malloc((size_t)rig.n_led * n_tx * sizeof(float));
    CHECK(st && btf_store_read_view(st, rot, c, views[c], &err) == 0);
  }
  btf_store_discard(st);
  btf_cam_shot_t shot;
  btf_cam_shot_alloc(&shot, rig.n_cam, 3, n_tx);
  double ex[3] = {0.001, 0.01, 0.1}, t;
  float drive[256];
  for (int l = 0; l < rig.n_led; l++) drive[l] = l % 3 ? 0.0f : 0.6f;
  CHECK(o.S->home(o.ss, &t, &err) == 0);
  CHECK(o.S->move(o.ss, rig.rot_deg[rot], &t, &err) == 0);
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 2, &t, &err) == 0);
  const uint64_t s = 0xfeedULL ^ 17;
  CHECK(btf_rigdev_set_noise_seed(r, s) == 0);
  btf_cam_model_t cm = btf_cam_model_default();
  for (int i = 0; i < 3; i++) {
    CHECK(o.C->shoot(o.cs, 3, ex, &shot, &t, &err) == 0);
    btf_sim_frame_t f;
    uint64_t seed = i == 0 ? s : mix(s ^ mix((uint64_t)i));
    CHECK(btf_sim_frame_views(&rig, (const float *const *)views, rot, -1, drive, 3, ex, &cm,
                              NULL, seed, 0, &f, &err) == 0);
    CHECK_MSG(memcmp(f.raw, shot.raw, rig.n_cam * 3 * n_tx * sizeof *f.raw) == 0,
              "shot %d differs from btf_sim_frame_views", i);
    for (int c = 0; c < rig.n_cam; c++)
      CHECK(memcmp(f.truth + c * n_tx, btf__sim_truth(r, c), n_tx * sizeof(float)) == 0);
    btf_sim_frame_free(&f);
  }
  for (int c = 0; c < rig.n_cam; c++) free(views[c]);
  free(views);
  btf_cam_shot_free(&shot);
  btf_rigdev_close(r);
}

/* Frames do not depend on how many threads rendered them. */
static void test_threads(void)
{
  char bkv[600];
  snprintf(bkv, sizeof bkv, "sim.btf=%s", btf_dir);
  const size_t n_tx = (size_t)btf_rig_n_tx(&rig), n = rig.n_cam * 2 * n_tx;
  btf_cam_shot_t a[2];
  const char *nt[2] = {"sim.threads=1", "sim.threads=3"};
  for (int i = 0; i < 2; i++) {
    btf_rigdev_t *r = NULL;
    btf_error_t err = {0};
    btf_cam_shot_alloc(&a[i], rig.n_cam, 2, n_tx);
    CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=0", nt[i]), &r, &err) == 0);
    if (!r) continue;
    du_ops_t o = du_ops_of(r);
    double ex[2] = {0.003, 0.03}, t;
    float drive[256];
    for (int l = 0; l < rig.n_led; l++) drive[l] = (float)(l % 5) / 4;
    CHECK(o.S->home(o.ss, &t, &err) == 0);
    CHECK(o.S->move(o.ss, rig.rot_deg[2], &t, &err) == 0);
    CHECK(o.L->apply(o.ls, drive, rig.n_led, 9, &t, &err) == 0);
    CHECK(btf_rigdev_set_noise_seed(r, 99) == 0);
    CHECK(o.C->shoot(o.cs, 2, ex, &a[i], &t, &err) == 0);
    btf_rigdev_close(r);
  }
  CHECK(memcmp(a[0].raw, a[1].raw, n * sizeof *a[0].raw) == 0);
  long nonzero = 0;
  for (size_t i = 0; i < n; i++) nonzero += a[0].raw[i] > 64;
  CHECK(nonzero > (long)n / 2);
  btf_cam_shot_free(&a[0]);
  btf_cam_shot_free(&a[1]);
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.threads=2.5"), &r, &err) == BTF_EINVAL);
  CHECK(strstr(err.msg, "sim.threads") != NULL);
}

static void test_timing(void)
{
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  char bkv[600];
  snprintf(bkv, sizeof bkv, "sim.btf=%s", btf_dir);
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=0.01"), &r, &err) == 0);
  if (!r) return;
  du_ops_t o = du_ops_of(r);
  double t, w0 = btf_now_s();
  CHECK(o.S->home(o.ss, &t, &err) == 0);
  double wall = btf_now_s() - w0;
  CHECK_NEAR(t, 30.0, 1e-12);          /* home_s */
  CHECK_MSG(wall >= 0.30 && wall < 0.30 + 0.25, "home wall %.3f s for 30 rig s at 0.01", wall);
  /* 90 deg at 10 deg/s, 10 deg/s^2: d >= v^2/a, so 90/10 + 10/10 = 10 s,
   * plus 1 s settling. */
  w0 = btf_now_s();
  CHECK(o.S->move(o.ss, 90, &t, &err) == 0);
  wall = btf_now_s() - w0;
  CHECK_NEAR(t, 11.0, 1e-12);
  CHECK_MSG(wall >= 0.11 && wall < 0.11 + 0.25, "move wall %.3f s", wall);
  /* Apply latches after the switch, 0.05 s; the settle, 1.5 s, is what
   * wait_ready waits when nothing ran in between (wall 15 ms at 0.01).
   * Again with the same id and drive: nothing to do, nothing to wait. */
  float drive[256] = {0};
  drive[0] = 1;
  CHECK(o.L->wait_ready && o.C->prepare);
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 4, &t, &err) == 0);
  CHECK_NEAR(t, 0.05, 1e-12);
  btf_light_status_t lst;
  CHECK(o.L->status(o.ls, &lst, &err) == 0 && !lst.ready); /* still settling */
  w0 = btf_now_s();
  CHECK(o.L->wait_ready(o.ls, &t, &err) == 0);
  wall = btf_now_s() - w0;
  CHECK_NEAR(t, 1.5, 1e-12);
  CHECK_MSG(wall >= 0.015 && wall < 0.015 + 0.25, "settle wall %.3f s", wall);
  CHECK(o.L->status(o.ls, &lst, &err) == 0 && lst.ready);
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 4, &t, &err) == 0);
  CHECK(t == 0);
  CHECK(o.L->wait_ready(o.ls, &t, &err) == 0 && t == 0);
  /* Shot: two exposures, each new: 2 x (0.15 + 0.01 + 0.08) + 0.01 + 0.04. */
  btf_cam_shot_t shot;
  btf_cam_shot_alloc(&shot, rig.n_cam, 2, (size_t)btf_rig_n_tx(&rig));
  double ex[2] = {0.01, 0.04};
  CHECK(o.C->shoot(o.cs, 2, ex, &shot, &t, &err) == 0);
  CHECK_NEAR(t, 2 * 0.24 + 0.05, 1e-12);
  /* A new pattern, then a 90-degree move (11 s): the settle and the
   * exposure set (0.01 after 0.04) ran during the move, so prepare and
   * wait_ready take nothing, and the shot sets only its second exposure:
   * 0.01 + 0.01 + 0.08 + 0.15 + 0.01 + 0.04 + 0.08 = 0.38. */
  drive[1] = 1;
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 5, &t, &err) == 0);
  CHECK_NEAR(t, 0.05, 1e-12);
  CHECK(o.S->move(o.ss, 180, &t, &err) == 0);
  CHECK_NEAR(t, 11.0, 1e-12);
  CHECK(o.C->prepare(o.cs, 0.01, &t, &err) == 0 && t == 0);
  CHECK(o.L->wait_ready(o.ls, &t, &err) == 0 && t == 0);
  CHECK(o.C->shoot(o.cs, 2, ex, &shot, &t, &err) == 0);
  CHECK_NEAR(t, 0.38, 1e-12);
  /* A new pattern without a move: the set (0.15, 0.02 after 0.04) runs
   * under the settle, which then has 1.35 s left: 0.05 + max(1.5, 0.15). A
   * prepare of the current exposure costs nothing. */
  drive[2] = 1;
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 6, &t, &err) == 0);
  CHECK_NEAR(t, 0.05, 1e-12);
  CHECK(o.C->prepare(o.cs, 0.04, &t, &err) == 0 && t == 0);
  CHECK(o.C->prepare(o.cs, 0.02, &t, &err) == 0);
  CHECK_NEAR(t, 0.15, 1e-12);
  CHECK(o.L->wait_ready(o.ls, &t, &err) == 0);
  CHECK_NEAR(t, 1.35, 1e-12);
  CHECK(o.C->prepare(o.cs, -1, &t, &err) == BTF_EINVAL);
  /* The bracket again: the cameras hold 0.02, so both exposures are set. */
  CHECK(o.C->shoot(o.cs, 2, ex, &shot, &t, &err) == 0);
  CHECK_NEAR(t, 2 * 0.24 + 0.05, 1e-12);
  /* And again: its last exposure (0.04) differs from its first. */
  CHECK(o.C->shoot(o.cs, 2, ex, &shot, &t, &err) == 0);
  CHECK_NEAR(t, 2 * 0.24 + 0.05, 1e-12);
  double ex1[1] = {0.04};
  btf_cam_shot_t s1;
  btf_cam_shot_alloc(&s1, rig.n_cam, 1, (size_t)btf_rig_n_tx(&rig));
  CHECK(o.C->shoot(o.cs, 1, ex1, &s1, &t, &err) == 0);
  CHECK_NEAR(t, 0.01 + 0.04 + 0.08, 1e-12); /* unchanged exposure: no set */
  btf_cam_shot_free(&s1);
  btf_cam_shot_free(&shot);
  btf_rigdev_close(r);

  /* time_scale 0: the same rig time, no wall time. */
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=0"), &r, &err) == 0);
  if (!r) return;
  o = du_ops_of(r);
  w0 = btf_now_s();
  CHECK(o.S->home(o.ss, &t, &err) == 0);
  CHECK(t == 30.0);
  CHECK(btf_now_s() - w0 < 0.05);
  btf_rigdev_close(r);
}

/* ---- cancel and the health snapshot across threads ---------------------- */

static void *cancel_later(void *arg)
{
  usleep(100000);
  btf_rigdev_cancel(arg, 1);
  return NULL;
}

static void test_cancel(void)
{
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  char bkv[600];
  snprintf(bkv, sizeof bkv, "sim.btf=%s", btf_dir);
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=1"), &r, &err) == 0);
  if (!r) return;
  du_ops_t o = du_ops_of(r);
  pthread_t th;
  double t, w0 = btf_now_s();
  pthread_create(&th, NULL, cancel_later, r);
  CHECK(o.S->home(o.ss, &t, &err) == BTF_ECANCELED); /* 30 s of homing */
  pthread_join(th, NULL);
  double wall = btf_now_s() - w0;
  CHECK_MSG(wall < 0.5, "cancel took %.3f s", wall);
  CHECK(btf_rigdev_cancelled(r) == 1);
  /* While set, every wait returns at once; the cancelled home left the
   * stage unhomed. */
  float drive[256] = {0};
  w0 = btf_now_s();
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 1, &t, &err) == BTF_ECANCELED);
  CHECK(btf_now_s() - w0 < 0.1);
  btf_rigdev_cancel(r, 0);
  CHECK(btf_rigdev_cancelled(r) == 0);
  CHECK(o.S->move(o.ss, 30, &t, &err) == BTF_ESTATE);
  btf_rigdev_close(r);
}

typedef struct reader {
  btf_rigdev_t *r;
  atomic_int stop, started;
  atomic_long reads, bad;
} reader_t;

static void *read_health(void *arg)
{
  reader_t *rd = arg;
  uint32_t last_seq = 0;
  atomic_fetch_add(&rd->started, 1);
  for (long i = 0; !atomic_load(&rd->stop) || i < 1000; i++) {
    btf_rigdev_health_t h;
    btf_rigdev_health(rd->r, &h);
    atomic_fetch_add(&rd->reads, 1);
    /* Each update publishes (seq, stage) from one moment: the test moves
     * the stage to rotation (seq % n_rot), so a torn snapshot shows a
     * stage angle that does not belong to its seq. */
    if (strcmp(h.camera, "sim") != 0 || h.light_st.seq < last_seq) atomic_fetch_add(&rd->bad, 1);
    if (h.light_st.seq > 0 &&
        fabs(h.stage_deg - rig.rot_deg[h.light_st.seq % rig.n_rot]) > 1e-9)
      atomic_fetch_add(&rd->bad, 1);
    last_seq = h.light_st.seq;
  }
  return NULL;
}

static void test_health_threads(void)
{
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  char bkv[600];
  snprintf(bkv, sizeof bkv, "sim.btf=%s", btf_dir);
  CHECK(du_open(&rig, SIM_KV(bkv, "sim.time_scale=0"), &r, &err) == 0);
  if (!r) return;
  du_ops_t o = du_ops_of(r);
  reader_t rd = {.r = r};
  atomic_init(&rd.stop, 0);
  atomic_init(&rd.started, 0);
  atomic_init(&rd.reads, 0);
  atomic_init(&rd.bad, 0);
  pthread_t th[2];
  double t;
  CHECK(o.S->home(o.ss, &t, &err) == 0);
  btf_rigdev_health_update(r, "");
  for (int i = 0; i < 2; i++) pthread_create(&th[i], NULL, read_health, &rd);
  while (atomic_load(&rd.started) < 2) usleep(1000);
  float drive[256] = {0};
  for (int n = 1; n <= 3000; n++) {
    CHECK(o.S->move(o.ss, rig.rot_deg[n % rig.n_rot], &t, &err) == 0);
    CHECK(o.L->apply(o.ls, drive, rig.n_led, n, &t, &err) == 0);
    char msg[64];
    snprintf(msg, sizeof msg, "op %d", n);
    btf_rigdev_health_update(r, msg);
  }
  atomic_store(&rd.stop, 1);
  for (int i = 0; i < 2; i++) pthread_join(th[i], NULL);
  btf_rigdev_health_t h;
  btf_rigdev_health(r, &h);
  CHECK(h.light_st.seq == 3000 && strcmp(h.last_error, "op 3000") == 0);
  btf_rigdev_health_update(r, NULL); /* keeps the message */
  btf_rigdev_health(r, &h);
  CHECK(strcmp(h.last_error, "op 3000") == 0);
  fprintf(stderr, "health: %ld snapshot reads, %ld inconsistent\n", (long)atomic_load(&rd.reads), (long)atomic_load(&rd.bad));
  CHECK(rd.bad == 0 && rd.reads > 0);
  btf_rigdev_close(r);
}

/* The daemon's default: a material rendered once into the state directory,
 * reused by the next open; frames from the cache equal frames rendered on
 * demand (same views, one through a FLOAT store). */
static void test_material_cache(void)
{
  char *state = malloc(strlen(tmp) + 16);
  sprintf(state, "%s/state", tmp);
  const char *const kv[] = {"light=sim", "camera=sim", "stage=sim", "sim.material=leather:7",
                            "sim.time_scale=0", "sim.noise=off", NULL};
  btf_kv_t k;
  du_kv(&k, kv);
  btf_rigdev_cfg_t cfg = {.rig = &rig, .kv = &k, .state_dir = state};
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  double w0 = btf_now_s();
  CHECK(btf_rigdev_open(&cfg, &r, &err) == 0);
  double first = btf_now_s() - w0;
  char dir[1400];
  snprintf(dir, sizeof dir, "%s/sim/leather-%016llx-%016llx.btf.d/btf.json", state, 7ULL,
           (unsigned long long)btf_rig_fingerprint(&rig));
  CHECK_MSG(btf_path_exists(dir), "no cache at %s (%s)", dir, err.msg);
  /* Only the finished cache is left: no temporary directory beside it. */
  snprintf(dir, sizeof dir, "%s/sim", state);
  DIR *dd = opendir(dir);
  int n_ent = 0;
  for (struct dirent *de; dd && (de = readdir(dd));)
    n_ent += de->d_name[0] != '.';
  if (dd) closedir(dd);
  CHECK(n_ent == 1);
  const size_t n_tx = (size_t)btf_rig_n_tx(&rig);
  btf_cam_shot_t a, b;
  btf_cam_shot_alloc(&a, rig.n_cam, 1, n_tx);
  btf_cam_shot_alloc(&b, rig.n_cam, 1, n_tx);
  float drive[256];
  for (int l = 0; l < rig.n_led; l++) drive[l] = l % 2 ? 1.0f : 0.25f;
  double ex[1] = {0.02}, t;
  for (int pass = 0; pass < 2 && r; pass++) {
    du_ops_t o = du_ops_of(r);
    CHECK(o.S->home(o.ss, &t, &err) == 0);
    CHECK(o.S->move(o.ss, rig.rot_deg[1], &t, &err) == 0);
    CHECK(o.L->apply(o.ls, drive, rig.n_led, 3, &t, &err) == 0);
    CHECK(o.C->shoot(o.cs, 1, ex, pass ? &b : &a, &t, &err) == 0);
    btf_rigdev_close(r);
    r = NULL;
    if (pass == 0) {
      /* Second open: from the cache (no rendering), then on demand. */
      w0 = btf_now_s();
      CHECK(btf_rigdev_open(&cfg, &r, &err) == 0);
      fprintf(stderr, "material cache: first open %.3f s, second %.3f s\n", first,
              btf_now_s() - w0);
    }
  }
  CHECK(memcmp(a.raw, b.raw, rig.n_cam * n_tx * sizeof *a.raw) == 0);
  btf_kv_set(&k, "sim.cache", "off");
  cfg.state_dir = NULL;
  CHECK(btf_rigdev_open(&cfg, &r, &err) == 0);
  if (r) {
    du_ops_t o = du_ops_of(r);
    CHECK(o.S->home(o.ss, &t, &err) == 0);
    CHECK(o.S->move(o.ss, rig.rot_deg[1], &t, &err) == 0);
    CHECK(o.L->apply(o.ls, drive, rig.n_led, 3, &t, &err) == 0);
    CHECK(o.C->shoot(o.cs, 1, ex, &b, &t, &err) == 0);
    CHECK(memcmp(a.raw, b.raw, rig.n_cam * n_tx * sizeof *a.raw) == 0);
    /* The renders are not trivially dark: some DN well above black. */
    int bright = 0;
    for (size_t j = 0; j < rig.n_cam * n_tx; j++) bright += b.raw[j] > 100;
    CHECK(bright > 0);
    btf_rigdev_close(r);
  }
  btf_cam_shot_free(&a);
  btf_cam_shot_free(&b);
  btf_kv_free(&k);
  free(state);
}

int main(void)
{
  btf_log_set_level(NULL, BTF_LOG_WARN);
  if (btf_rig_preset(&rig, "tiny", NULL)) return 2;
  tmp = tu_tmpdir("drivers");
  btf_dir = malloc(strlen(tmp) + 16);
  sprintf(btf_dir, "%s/r.btf.d", tmp);
  btf_data_t truth;
  if (du_random_btf(&rig, btf_dir, 2026, &truth)) return 2;
  test_compose();
  test_bad_settings();
  test_stamps();
  test_radiance(&truth);
  test_noise_seed();
  test_threads();
  test_same_as_sim_frame();
  test_timing();
  test_cancel();
  test_health_threads();
  test_material_cache();
  btf_data_free(&truth);
  tu_rm_rf(tmp);
  free(tmp);
  free(btf_dir);
  btf_rig_free(&rig);
  return check_result("test-rig (drivers)");
}
