/* test-rig-fault.c — the fault shim (rig-fault.c) over the sim backends:
 * each fault fires exactly at its countdown and only once (lost: for
 * good), the rest of the rig is untouched, and bad specs are refused
 * naming the item. */
#include "check.h"
#include "rig-util.h"

#include <math.h>

static btf_rig_t rig;
static char *tmp, *btf_dir;
static char bkv[600];

static int open_fault(const char *spec, du_ops_t *o, const char *extra)
{
  memset(o, 0, sizeof *o);
  char f[256];
  snprintf(f, sizeof f, "fault=%s", spec);
  const char *kv[] = {"light=sim", "camera=sim", "stage=sim", "sim.time_scale=0",
                      "fault.timeout_s=2", bkv, f, extra, NULL};
  btf_error_t err = {0};
  int rc = du_open(&rig, kv, &o->r, &err);
  if (rc) {
    fprintf(stderr, "open with fault=%s: %s\n", spec, err.msg);
    return rc;
  }
  *o = du_ops_of(o->r);
  btf_cam_shot_alloc(&o->shot, rig.n_cam, 1, (size_t)btf_rig_n_tx(&rig));
  double t;
  return o->S->home(o->ss, &t, &err);
}

static void close_ops(du_ops_t *o)
{
  btf_cam_shot_free(&o->shot);
  btf_rigdev_close(o->r);
}

static int shoot(du_ops_t *o, double *t, btf_error_t *err)
{
  double ex[1] = {0.01};
  return o->C->shoot(o->cs, 1, ex, &o->shot, t, err);
}

static void test_camera_timeout(void)
{
  du_ops_t o;
  CHECK(open_fault("camera.timeout@3", &o, NULL) == 0);
  if (!o.r) return;
  btf_rigdev_health_t h;
  btf_rigdev_health(o.r, &h);
  CHECK(strcmp(h.camera, "sim+fault") == 0 && strcmp(h.light, "sim") == 0);
  for (int n = 1; n <= 8; n++) {
    btf_error_t err = {0};
    double t = -1;
    int rc = shoot(&o, &t, &err);
    if (n == 3) {
      CHECK_MSG(rc == BTF_ETIMEDOUT, "shot %d rc %d", n, rc);
      CHECK(t == 2.0); /* fault.timeout_s */
    } else {
      CHECK_MSG(rc == 0, "shot %d rc %d: %s", n, rc, err.msg);
    }
  }
  btf_cam_counters_t c;
  o.C->counters(o.cs, &c);
  CHECK(c.timeouts == 1);
  CHECK(c.frames == 7L * rig.n_cam); /* the timed-out shot never reached the camera */
  close_ops(&o);
}

static void test_camera_lost(void)
{
  du_ops_t o;
  CHECK(open_fault("camera.lost@2", &o, NULL) == 0);
  if (!o.r) return;
  btf_error_t err = {0};
  double t;
  CHECK(shoot(&o, &t, &err) == 0);
  for (int n = 2; n <= 5; n++) CHECK(shoot(&o, &t, &err) == BTF_EDEVICE);
  CHECK(strstr(err.msg, "lost") != NULL);
  /* The other roles still work. */
  float drive[256] = {0};
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 1, &t, &err) == 0);
  CHECK(o.S->move(o.ss, rig.rot_deg[1], &t, &err) == 0);
  close_ops(&o);

  CHECK(open_fault("stage.lost@2", &o, NULL) == BTF_OK); /* home is op 1 */
  if (!o.r) return;
  CHECK(o.S->move(o.ss, rig.rot_deg[1], &t, &err) == BTF_EDEVICE);
  double deg;
  CHECK(o.S->position(o.ss, &deg, &err) == BTF_EDEVICE); /* queries too */
  CHECK(o.S->stop(o.ss, &err) == BTF_EDEVICE);
  CHECK(o.S->home(o.ss, &t, &err) == BTF_EDEVICE);
  btf_rigdev_health_update(o.r, NULL);
  btf_rigdev_health_t h;
  btf_rigdev_health(o.r, &h);
  CHECK_MSG(strstr(h.last_error, "stage") && strstr(h.last_error, "lost"), "'%s'", h.last_error);
  close_ops(&o);
}

static void test_drop(void)
{
  du_ops_t o;
  CHECK(open_fault("camera.drop@2:1", &o, NULL) == 0);
  if (!o.r) return;
  btf_error_t err = {0};
  double t;
  CHECK(shoot(&o, &t, &err) == 0);
  memset(&err, 0, sizeof err);
  CHECK(shoot(&o, &t, &err) == BTF_ETIMEDOUT);
  CHECK_MSG(strstr(err.msg, "camera 1") != NULL, "'%s'", err.msg);
  CHECK(t > 0); /* the shot itself ran */
  CHECK(shoot(&o, &t, &err) == 0);
  CHECK(shoot(&o, &t, &err) == 0);
  btf_cam_counters_t c;
  o.C->counters(o.cs, &c);
  CHECK(c.timeouts == 1 && c.missing_packets == 1);
  close_ops(&o);
}

static void test_corrupt(void)
{
  du_ops_t o;
  CHECK(open_fault("camera.corrupt@3:2", &o, NULL) == 0);
  if (!o.r) return;
  btf_error_t err = {0};
  double t;
  float drive[256] = {0};
  drive[0] = 1;
  uint64_t ids[6][16];
  int pats[6][16];
  for (int n = 1; n <= 5; n++) {
    CHECK(o.L->apply(o.ls, drive, rig.n_led, 10 + n, &t, &err) == 0);
    CHECK(shoot(&o, &t, &err) == 0);
    for (int c = 0; c < rig.n_cam; c++) {
      ids[n][c] = o.shot.frame_id[c];
      pats[n][c] = o.shot.stamp_pattern[c];
    }
  }
  for (int n = 1; n <= 5; n++)
    for (int c = 0; c < rig.n_cam; c++) {
      int bad = n == 3 && c == 2;
      /* The sim numbers frames 1, 2, ... per camera (one exposure a shot). */
      if (bad) {
        CHECK(ids[n][c] == ids[n - 1][c] && pats[n][c] == pats[n - 1][c]);
      } else {
        CHECK_MSG(ids[n][c] == (uint64_t)n && pats[n][c] == 10 + n, "shot %d cam %d: id %llu pat %d",
                  n, c, (unsigned long long)ids[n][c], pats[n][c]);
      }
    }
  close_ops(&o);
  /* Corrupt on the first shot: no previous frame, so id 0 and stamp -1. */
  CHECK(open_fault("camera.corrupt@1", &o, NULL) == 0);
  if (!o.r) return;
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 5, &t, &err) == 0);
  CHECK(shoot(&o, &t, &err) == 0);
  CHECK(o.shot.frame_id[0] == 0 && o.shot.stamp_pattern[0] == -1 && o.shot.stamp_rot[0] == -1);
  CHECK(o.shot.frame_id[1] == 1 && o.shot.stamp_pattern[1] == 5);
  close_ops(&o);
}

static void test_slow_and_light(void)
{
  du_ops_t o;
  /* time_scale 0.002: an 11 rig-second move takes 22 ms, slowed 220 ms. */
  CHECK(open_fault("stage.slow@3,light.timeout@1", &o, "sim.time_scale=0.002") == 0);
  if (!o.r) return;
  btf_error_t err = {0};
  double t;
  CHECK(o.S->move(o.ss, 90, &t, &err) == 0); /* op 2 */
  CHECK_NEAR(t, 11.0, 1e-12);
  double w0 = btf_now_s();
  CHECK(o.S->move(o.ss, 0, &t, &err) == 0);  /* op 3: slow */
  double wall = btf_now_s() - w0;
  CHECK_NEAR(t, 110.0, 1e-9);
  CHECK_MSG(wall >= 0.2 && wall < 0.6, "slow move wall %.3f s", wall);
  CHECK(o.S->move(o.ss, 90, &t, &err) == 0); /* op 4: normal again */
  CHECK_NEAR(t, 11.0, 1e-12);
  /* light.timeout@1: the first apply never reached the LEDs. The fault
   * wait is timeout_s x sim.time_scale = 4 ms. */
  float drive[256] = {0};
  drive[1] = 1;
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 42, &t, &err) == BTF_ETIMEDOUT);
  CHECK(t == 2.0);
  CHECK(shoot(&o, &t, &err) == 0);
  CHECK(o.shot.stamp_pattern[0] == -1);
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 42, &t, &err) == 0);
  CHECK(shoot(&o, &t, &err) == 0);
  CHECK(o.shot.stamp_pattern[0] == 42);
  close_ops(&o);
}

static void test_light_state(void)
{
  du_ops_t o;
  CHECK(open_fault("light.overtemp@2,light.interlock@4", &o, NULL) == 0);
  if (!o.r) return;
  btf_error_t err = {0};
  double t;
  float drive[256] = {0};
  drive[2] = 1;
  btf_light_status_t st;
  for (int n = 1; n <= 5; n++) {
    memset(&err, 0, sizeof err);
    int rc = o.L->apply(o.ls, drive, rig.n_led, n, &t, &err);
    if (rc == 0) CHECK(o.L->wait_ready(o.ls, &t, &err) == 0); /* ready once settled */
    CHECK(o.L->status(o.ls, &st, &err) == 0);
    CHECK(shoot(&o, &t, &err) == 0);
    if (n == 2) {
      CHECK(rc == BTF_ESTATE && st.over_temp == 1 && !st.interlock_open && !st.ready);
      CHECK(o.shot.stamp_pattern[0] == 1); /* still the pattern lit before */
    } else if (n == 4) {
      CHECK(rc == BTF_ESTATE && st.interlock_open == 1 && !st.over_temp && !st.ready);
      CHECK(o.shot.stamp_pattern[0] == 3);
    } else {
      CHECK_MSG(rc == 0 && st.ready && !st.over_temp && !st.interlock_open, "apply %d", n);
      CHECK(o.shot.stamp_pattern[0] == n);
    }
  }
  btf_rigdev_health_update(o.r, NULL);
  close_ops(&o);
}

/* light.unready@2 with light.timeout@2: the two countdowns are apart, so
 * the second apply times out and so does the second wait_ready (not the
 * third light op); the settle overlap's ops (wait_ready, prepare) never
 * shift the apply count; prepare is forwarded (the sim's set, 0.15 s, runs
 * under the 1.5 s settle). */
static void test_unready(void)
{
  du_ops_t o;
  CHECK(open_fault("light.unready@2,light.timeout@2", &o, NULL) == 0);
  if (!o.r) return;
  btf_error_t err = {0};
  double t;
  float drive[256] = {0};
  drive[3] = 1;
  CHECK(o.L->wait_ready && o.C->prepare);
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 1, &t, &err) == 0);  /* apply 1 */
  CHECK(o.C->prepare(o.cs, 0.02, &t, &err) == 0);
  CHECK_NEAR(t, 0.15, 1e-12);                                   /* the sim's set */
  CHECK(o.L->wait_ready(o.ls, &t, &err) == 0);                 /* wait 1 */
  CHECK_NEAR(t, 1.35, 1e-12);                                   /* the settle left */
  drive[4] = 1;
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 2, &t, &err) == BTF_ETIMEDOUT); /* apply 2 */
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 2, &t, &err) == 0);             /* apply 3 */
  memset(&err, 0, sizeof err);
  CHECK(o.L->wait_ready(o.ls, &t, &err) == BTF_ETIMEDOUT);     /* wait 2: stuck */
  CHECK(t == 2.0 && strstr(err.msg, "not ready") != NULL);
  CHECK(o.L->wait_ready(o.ls, &t, &err) == 0);                 /* wait 3: settles */
  btf_light_status_t st;
  CHECK(o.L->status(o.ls, &st, &err) == 0 && st.ready);
  CHECK(shoot(&o, &t, &err) == 0 && o.shot.stamp_pattern[0] == 2);
  close_ops(&o);
  /* lost: wait_ready and prepare fail like the queries. */
  CHECK(open_fault("light.lost@2,camera.lost@1", &o, NULL) == 0);
  if (!o.r) return;
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 1, &t, &err) == 0);
  CHECK(o.L->wait_ready(o.ls, &t, &err) == 0);
  CHECK(o.L->apply(o.ls, drive, rig.n_led, 2, &t, &err) == BTF_EDEVICE);
  CHECK(o.L->wait_ready(o.ls, &t, &err) == BTF_EDEVICE);
  CHECK(o.C->prepare(o.cs, 0.02, &t, &err) == 0); /* not counted: camera not lost yet */
  CHECK(shoot(&o, &t, &err) == BTF_EDEVICE);
  CHECK(o.C->prepare(o.cs, 0.03, &t, &err) == BTF_EDEVICE);
  close_ops(&o);
}

static void test_bad_specs(void)
{
  const char *bad[] = {"camera.slow@1",   "camera.drop@0",    "foo.timeout@1",
                       "camera.timeout@1,camera.lost@1",      "stage.drop@2",
                       "camera.drop@2:99", "camera.timeout@x", "camera.timeout",
                       "light.lost@3:1",  ",",                "camera.corrupt@2:-1",
                       "camera.overtemp@1", "stage.interlock@2", "camera.unready@1",
                       "light.unready@1,light.unready@1"};
  for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
    char f[256];
    snprintf(f, sizeof f, "fault=%s", bad[i]);
    const char *kv[] = {"light=sim", "camera=sim", "stage=sim", "sim.time_scale=0", bkv, f, NULL};
    btf_rigdev_t *r = NULL;
    btf_error_t err = {0};
    int rc = du_open(&rig, kv, &r, &err);
    CHECK_MSG(rc == BTF_EINVAL && r == NULL, "'%s': rc %d", bad[i], rc);
    CHECK_MSG(strstr(err.msg, "fault") != NULL, "'%s': '%s'", bad[i], err.msg);
    btf_rigdev_close(r);
  }
  const char *kv[] = {"light=sim", "camera=sim", "stage=sim", "sim.time_scale=0", bkv,
                      "fault=trigger.timeout@1", NULL};
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  CHECK(du_open(&rig, kv, &r, &err) == BTF_EINVAL && strstr(err.msg, "trigger") != NULL);
  const char *kv2[] = {"light=sim", "camera=sim", "stage=sim", "sim.time_scale=0", bkv,
                       "fault=camera.lost@1", "fault.timeout_s=-3", NULL};
  CHECK(du_open(&rig, kv2, &r, &err) == BTF_EINVAL && strstr(err.msg, "fault.timeout_s") != NULL);
  const char *kv3[] = {"light=sim", "camera=sim", "stage=sim", "sim.time_scale=0", bkv,
                       "fault=camera.lost@1", "fault.when=now", NULL};
  CHECK(du_open(&rig, kv3, &r, &err) == BTF_EINVAL && strstr(err.msg, "fault.when") != NULL);
}

int main(void)
{
  btf_log_set_level(NULL, BTF_LOG_WARN);
  if (btf_rig_preset(&rig, "tiny", NULL)) return 2;
  tmp = tu_tmpdir("drivers-fault");
  btf_dir = malloc(strlen(tmp) + 16);
  sprintf(btf_dir, "%s/r.btf.d", tmp);
  if (du_random_btf(&rig, btf_dir, 9, NULL)) return 2;
  snprintf(bkv, sizeof bkv, "sim.btf=%s", btf_dir);
  test_camera_timeout();
  test_camera_lost();
  test_drop();
  test_corrupt();
  test_slow_and_light();
  test_light_state();
  test_unready();
  test_bad_specs();
  tu_rm_rf(tmp);
  free(tmp);
  free(btf_dir);
  btf_rig_free(&rig);
  return check_result("test-rig-fault");
}
