/* test-aravis.c — the Aravis camera backend (drivers/rig-aravis.c) against
 * arv-fake-gv-camera-0.8 processes, one per camera, in a network namespace
 * that netns-cams.sh made (run through it: see meson.build). Usage:
 *   test-aravis full     3 cameras: keys, image content, ids, exposure,
 *                        counters, serials, kill and restart, composer,
 *                        hardware trigger
 *   test-aravis many     11 cameras by serial: every frame arrives
 *
 * Expected images come from the fake camera's documented pattern, written
 * out again here (Aravis arvfakecamera.c, diagonal ramp): Mono8 pixel
 *   (x, y) = clamp(((x + y + frame) mod 255) * s, 0, 255), truncated,
 *   s = 1 + gain + log10(exposure_us / 10000),
 * and resampled by this file's own bilinear code at the points the default
 * texel map names (rectify.h). The frame number the camera used is found
 * by trying all 255 (one matches; the others miss by tens of DN), and must
 * advance by one per frame. Exposure is read back from the fake camera's
 * exposure register (0x120, whole microseconds) over a second connection.
 */
#include "check.h"
#include "../rig-util.h"
#include "drivers/rig.h"
#include "drivers/rig-private.h"
#include "drivers/rectify.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <errno.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#define TEX_W 8
#define TEX_H 6
#define ROI_W 64
#define ROI_H 48

static char addrs[1024], serials[1024], dir[1024], fake[512];
static char addr[16][64], serial[16][64];
static int n_addr;

static void split(const char *list, char out[16][64], int *n)
{
  char buf[1024];
  snprintf(buf, sizeof buf, "%s", list);
  *n = 0;
  for (char *s = NULL, *t = strtok_r(buf, ",", &s); t && *n < 16; t = strtok_r(NULL, ",", &s))
    snprintf(out[(*n)++], 64, "%s", t);
}

static int env_setup(void)
{
  const char *a = getenv("BTF_ARAVIS_ADDRS"), *s = getenv("BTF_ARAVIS_SERIALS"),
             *d = getenv("BTF_ARAVIS_DIR"), *f = getenv("BTF_ARAVIS_FAKE");
  if (!a || !s || !d || !f) {
    fprintf(stderr, "test-aravis: run me through netns-cams.sh run N -- test-aravis MODE\n");
    return -1;
  }
  snprintf(addrs, sizeof addrs, "%s", a);
  snprintf(serials, sizeof serials, "%s", s);
  snprintf(dir, sizeof dir, "%s", d);
  snprintf(fake, sizeof fake, "%s", f);
  int ns;
  split(addrs, addr, &n_addr);
  split(serials, serial, &ns);
  return ns == n_addr ? 0 : -1;
}

static btf_rig_t make_rig(int n_cam, int w, int h)
{
  btf_rig_params_t p;
  btf_error_t err = {0};
  btf_rig_params_preset(&p, "tiny", &err);
  p.n_cam = n_cam;
  p.width = w;
  p.height = h;
  btf_rig_t rig = {0};
  if (btf_rig_build(&rig, &p, &err)) fprintf(stderr, "rig: %s\n", err.msg);
  return rig;
}

static int open_cam(const btf_rig_t *rig, const char *const *pairs, void **self, btf_error_t *err)
{
  return du_open_role(btf__aravis_camera_ops.open, rig, pairs, self, err);
}

/* ---- the fake camera's pattern, and our own bilinear sampling ---------- */

/* Which pattern and which texel map the expected values use. */
typedef struct model {
  int bits16;                  /* Mono16 (else Mono8) */
  double gain;                 /* GainRaw */
  double h[9];                 /* texel (u, v, 1) -> image (x', y', w') */
} model_t;

static model_t model_default(void)
{
  model_t m = {0};
  const double sx = (double)ROI_W / TEX_W, sy = (double)ROI_H / TEX_H;
  const double h[9] = {sx, 0, 0.5 * sx - 0.5, 0, sy, 0.5 * sy - 0.5, 0, 0, 1};
  memcpy(m.h, h, sizeof h);
  return m;
}

static double fake_px(const model_t *m, int x, int y, int frame, double exposure_us)
{
  double s = 1.0 + m->gain + log10(exposure_us / 10000.0);
  if (m->bits16) {
    double v = (256.0 * (x + frame + y)) - 65535.0 * floor(256.0 * (x + frame + y) / 65535.0);
    v *= s;
    v = v < 0 ? 0 : v > 65535 ? 65535 : v;
    return (double)(unsigned short)v;
  }
  double v = ((x + frame + y) % 255) * s;
  v = v < 0 ? 0 : v > 255 ? 255 : v;
  return (double)(unsigned char)v;
}

/* The texel (u, v) under m, and whether its footprint touches a pixel
 * >= sat. */
static double expect_texel(const model_t *m, int u, int v, int frame, double exposure_us,
                           double sat, int *is_sat)
{
  const double *h = m->h;
  double w = h[6] * u + h[7] * v + h[8];
  double x = (h[0] * u + h[1] * v + h[2]) / w, y = (h[3] * u + h[4] * v + h[5]) / w;
  int x0 = (int)floor(x), y0 = (int)floor(y);
  if (x0 > ROI_W - 2) x0 = ROI_W - 2;
  if (y0 > ROI_H - 2) y0 = ROI_H - 2;
  double fx = x - x0, fy = y - y0, acc = 0;
  *is_sat = 0;
  for (int dy = 0; dy < 2; dy++)
    for (int dx = 0; dx < 2; dx++) {
      double wt = (dx ? fx : 1 - fx) * (dy ? fy : 1 - fy);
      if (wt == 0) continue;
      double p = fake_px(m, x0 + dx, y0 + dy, frame, exposure_us);
      if (p >= sat) *is_sat = 1;
      acc += wt * p;
    }
  return acc;
}

/* The frame number (mod 255 for Mono8, mod 65535 for Mono16) that explains
 * a camera's texels, or -1. */
static int match_model(const model_t *m, const uint16_t *tex, double exposure_us, double sat,
                       int *bad_out)
{
  int best = -1, best_bad = 1 << 30;
  const int n_f = m->bits16 ? 65535 : 255, max = m->bits16 ? 65535 : 255;
  const double tol = m->bits16 ? 0.51 : 0.5 + 1e-6; /* float weights at 16 bits */
  for (int f = 0; f < n_f; f++) {
    int bad = 0;
    for (int v = 0; v < TEX_H && bad < best_bad; v++)
      for (int u = 0; u < TEX_W; u++) {
        int st;
        double e = expect_texel(m, u, v, f, exposure_us, sat, &st);
        for (int ch = 0; ch < 3; ch++) {
          double got = tex[3 * (v * TEX_W + u) + ch];
          bad += st ? got != max : fabs(got - e) > tol;
        }
      }
    if (bad < best_bad) best_bad = bad, best = f;
    if (best_bad == 0) break;
  }
  *bad_out = best_bad;
  return best_bad == 0 ? best : -1;
}

static int match_frame(const uint16_t *tex, double exposure_us, double sat, int *bad_out)
{
  model_t m = model_default();
  return match_model(&m, tex, exposure_us, sat, bad_out);
}

/* The exposure register of the fake camera at address (microseconds), or
 * -1: one GVCP READREG (command 0x0080) written out here over a UDP socket
 * of our own, so the value comes from the device, not from the backend.
 * (A second Aravis connection would try to take control and wait 2.5 s.) */
static double read_exposure_us(const char *address)
{
  int fd = socket(AF_INET, SOCK_DGRAM, 0);
  if (fd < 0) return -1;
  struct sockaddr_in sa = {.sin_family = AF_INET, .sin_port = htons(3956)};
  inet_pton(AF_INET, address, &sa.sin_addr);
  struct timeval tv = {0, 500000};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  static uint16_t req = 0x4100;
  req++;
  const uint32_t reg = 0x120;
  unsigned char pkt[12] = {0x42, 0x01, 0x00, 0x80, 0x00, 0x04, (unsigned char)(req >> 8),
                           (unsigned char)req, 0, 0, (unsigned char)(reg >> 8), (unsigned char)reg};
  double out = -1;
  if (sendto(fd, pkt, sizeof pkt, 0, (struct sockaddr *)&sa, sizeof sa) == sizeof pkt) {
    unsigned char ack[64];
    for (int tries = 0; tries < 4; tries++) {
      ssize_t n = recv(fd, ack, sizeof ack, 0);
      if (n < 0) break;
      /* status 0, READREG_ACK 0x0081, our request id */
      if (n >= 12 && ack[0] == 0 && ack[1] == 0 && ack[2] == 0x00 && ack[3] == 0x81 &&
          ack[6] == (unsigned char)(req >> 8) && ack[7] == (unsigned char)req) {
        out = (double)((uint32_t)ack[8] << 24 | (uint32_t)ack[9] << 16 | (uint32_t)ack[10] << 8 |
                       ack[11]);
        break;
      }
    }
  }
  close(fd);
  return out;
}

/* ---- processes ------------------------------------------------------------ */

static pid_t cam_pid(int k)
{
  char p[1100];
  snprintf(p, sizeof p, "%s/cam-%d.pid", dir, k);
  FILE *f = fopen(p, "r");
  long pid = -1;
  if (f) {
    if (fscanf(f, "%ld", &pid) != 1) pid = -1;
    fclose(f);
  }
  return (pid_t)pid;
}

static void kill_cam(int k)
{
  pid_t pid = cam_pid(k);
  if (pid > 0) {
    kill(pid, SIGKILL);
    waitpid(pid, NULL, WNOHANG);
    for (int i = 0; i < 50 && kill(pid, 0) == 0; i++) {
      usleep(20000);
      waitpid(pid, NULL, WNOHANG);
    }
  }
}

/* Starts camera k again after delay_s (in a child, so the caller can be
 * inside a shot meanwhile); the PID goes to the harness's file. */
static void restart_cam(int k, double delay_s)
{
  pid_t pid = fork();
  if (pid == 0) {
    if (delay_s > 0) usleep((useconds_t)(delay_s * 1e6));
    char log[1100];
    snprintf(log, sizeof log, "%s/cam-%d.log", dir, k);
    FILE *l = freopen(log, "a", stdout);
    (void)l;
    dup2(1, 2);
    execl(fake, fake, "-i", addr[k], "-s", serial[k], (char *)NULL);
    _exit(127);
  }
  char p[1100];
  snprintf(p, sizeof p, "%s/cam-%d.pid", dir, k);
  FILE *f = fopen(p, "w");
  if (f) {
    fprintf(f, "%ld\n", (long)pid);
    fclose(f);
  }
}

/* ---- tests ---------------------------------------------------------------- */

#define BASE_KEYS(cams)                                                                    \
  "aravis.cameras=" cams, "aravis.roi=0,0,64,48", "aravis.full_well_e=25500",              \
      "aravis.gain_e_per_dn=100", "aravis.linear_frac=0.9"

static void test_bad_keys(const btf_rig_t *rig)
{
  struct {
    const char *k, *v, *name;
  } bad[] = {
      {"aravis.colour", "1", "aravis.colour"},
      {"aravis.trigger", "sideways", "aravis.trigger"},
      {"aravis.timeout_s", "soon", "aravis.timeout_s"},
      {"aravis.timeout_s", "-1", "aravis.timeout_s"},
      {"aravis.pixel_format", "Mono10", "aravis.pixel_format"},
      {"aravis.roi", "1,2,3", "aravis.roi"},
      {"aravis.roi", "0,0,0,10", "aravis.roi"},
      {"aravis.buffers", "2.5", "aravis.buffers"},
      {"aravis.reconnect_s", "nan", "aravis.reconnect_s"},
      {"aravis.calibration", "/nonexistent/cal.txt", "aravis.calibration"},
      {"aravis.black_dn", "300", "aravis.black_dn"},
      {"aravis.packet_socket", "maybe", "aravis.packet_socket"},
  };
  char cams[1100];
  snprintf(cams, sizeof cams, "aravis.cameras=%s", addrs);
  for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
    char kv[256];
    snprintf(kv, sizeof kv, "%s=%s", bad[i].k, bad[i].v);
    const char *pairs[] = {cams, kv, NULL};
    void *self = NULL;
    btf_error_t err = {0};
    int rc = open_cam(rig, pairs, &self, &err);
    CHECK_MSG(rc == BTF_EINVAL && strstr(err.msg, bad[i].name), "%s: rc %d: %s", kv, rc, err.msg);
    CHECK(self == NULL);
  }
  /* the camera list: missing, wrong count, an empty entry, a duplicate */
  const char *none[] = {"aravis.trigger=software", NULL};
  const char *two[] = {"aravis.cameras=127.0.0.2,127.0.0.3", NULL};
  const char *empty[] = {"aravis.cameras=127.0.0.2,,127.0.0.3", NULL};
  const char *dup[] = {"aravis.cameras=127.0.0.2,127.0.0.3,127.0.0.2", NULL};
  const char *const *lists[] = {none, two, empty, dup};
  for (int i = 0; i < 4; i++) {
    void *self = NULL;
    btf_error_t err = {0};
    int rc = open_cam(rig, lists[i], &self, &err);
    CHECK_MSG(rc == BTF_EINVAL && strstr(err.msg, "aravis.cameras"), "list %d: %d %s", i, rc,
              err.msg);
  }
}

/* Shoots and checks every camera's texels against the fake's pattern;
 * returns the frame numbers found (mod 255) in frames[cam][exp]. */
static int shoot_and_match(void *self, int n_cam, int n_exp, const double *exp_s,
                           btf_cam_shot_t *shot, int frames[][4], btf_error_t *err)
{
  double rig_s = 0;
  int rc = btf__aravis_camera_ops.shoot(self, n_exp, exp_s, shot, &rig_s, err);
  if (rc) return rc;
  CHECK(rig_s > 0 && rig_s < 10);
  for (int c = 0; c < n_cam; c++) {
    CHECK(shot->stamp_pattern[c] == -1 && shot->stamp_rot[c] == -1);
    CHECK_NEAR(shot->hdr[c].sat_dn, 229.5, 1e-9);
    CHECK_NEAR(shot->hdr[c].gain_e_per_dn, 100, 1e-12);
    CHECK(shot->hdr[c].black_dn == 0);
    for (int k = 0; k < n_exp; k++) {
      int bad;
      frames[c][k] = match_frame(shot->raw + ((size_t)c * n_exp + k) * shot->n_px,
                                 exp_s[k] * 1e6, 229.5, &bad);
      CHECK_MSG(frames[c][k] >= 0, "camera %d exposure %d: no frame number explains the "
                                   "texels (best misses %d values)",
                frames[c][k], k, bad);
    }
  }
  return 0;
}

static void test_shots(const btf_rig_t *rig)
{
  char cams[1100];
  snprintf(cams, sizeof cams, "aravis.cameras=%s", addrs);
  const char *pairs[] = {cams, "aravis.roi=0,0,64,48", "aravis.full_well_e=25500",
                         "aravis.gain_e_per_dn=100", "aravis.linear_frac=0.9",
                         "aravis.timeout_s=2", NULL};
  void *self = NULL;
  btf_error_t err = {0};
  int rc = open_cam(rig, pairs, &self, &err);
  CHECK_MSG(rc == 0, "open by address: %s", err.msg);
  if (rc) return;
  CHECK(btf__aravis_camera_ops.n_cam(self) == n_addr);
  btf_cam_shot_t shot;
  const int n_exp = 2;
  CHECK(btf_cam_shot_alloc(&shot, n_addr, n_exp, TEX_W * TEX_H * 3) == 0);
  /* 20 ms and 60 ms: scales 1.30 and 1.78, both above the fake's black */
  const double exp_s[2] = {0.020, 0.060};
  int f1[16][4], f2[16][4];
  uint64_t id1[16][2];
  rc = shoot_and_match(self, n_addr, n_exp, exp_s, &shot, f1, &err);
  CHECK_MSG(rc == 0, "shot 1: %s", err.msg);
  for (int c = 0; c < n_addr; c++) {
    id1[c][0] = shot.frame_id[c * n_exp];
    id1[c][1] = shot.frame_id[c * n_exp + 1];
    CHECK(id1[c][0] >= 1 && id1[c][1] == id1[c][0] + 1);
    CHECK_MSG((f1[c][0] + 1) % 255 == f1[c][1], "camera %d frames %d then %d", c, f1[c][0],
              f1[c][1]);
  }
  /* the last exposure is what the device holds now */
  for (int c = 0; c < n_addr; c++) {
    double us = read_exposure_us(addr[c]);
    CHECK_MSG(fabs(us - 60000) <= 1, "camera %d exposure register %g us", c, us);
  }
  /* the saturation rule on real frames: 60 ms puts the ramp's top above
   * 229.5 DN; at least one texel must have come out saturated */
  int n_sat = 0;
  for (int c = 0; c < n_addr; c++)
    for (size_t i = 0; i < shot.n_px; i++) n_sat += shot.raw[(c * n_exp + 1) * shot.n_px + i] == 255;
  CHECK(n_sat > 0);

  const double exp3[1] = {0.030};
  btf_cam_shot_t s1;
  CHECK(btf_cam_shot_alloc(&s1, n_addr, 1, TEX_W * TEX_H * 3) == 0);
  rc = shoot_and_match(self, n_addr, 1, exp3, &s1, f2, &err);
  CHECK_MSG(rc == 0, "shot 2: %s", err.msg);
  for (int c = 0; c < n_addr; c++) {
    CHECK(s1.frame_id[c] == id1[c][1] + 1);
    CHECK((f1[c][1] + 1) % 255 == f2[c][0]);
    double us = read_exposure_us(addr[c]);
    CHECK_MSG(fabs(us - 30000) <= 1, "camera %d exposure register %g us", c, us);
  }
  /* a shot allocated for another size is refused before any trigger */
  btf_cam_shot_t wrong;
  btf_cam_shot_alloc(&wrong, n_addr, 1, 12);
  CHECK(btf__aravis_camera_ops.shoot(self, 1, exp3, &wrong, NULL, &err) == BTF_EINVAL);
  btf_cam_shot_free(&wrong);
  const double bad_exp[1] = {-1};
  CHECK(btf__aravis_camera_ops.shoot(self, 1, bad_exp, &s1, NULL, &err) == BTF_EINVAL);
  /* 20 s is beyond the fake camera's ExposureTimeAbs range (10 us .. 10 s):
   * refused by the camera, not clamped */
  const double long_exp[1] = {20};
  rc = btf__aravis_camera_ops.shoot(self, 1, long_exp, &s1, NULL, &err);
  CHECK_MSG(rc == BTF_EINVAL && strstr(err.msg, "camera 0") && strstr(err.msg, "ExposureTimeAbs"),
            "%d %s", rc, err.msg);
  CHECK(fabs(read_exposure_us(addr[0]) - 30000) <= 1);

  btf_cam_counters_t cc;
  btf__aravis_camera_ops.counters(self, &cc);
  CHECK(cc.frames == 3L * n_addr);
  CHECK(cc.missing_packets == 0 && cc.timeouts == 0 && cc.reconnects == 0);
  /* camera by camera: each delivered its three */
  CHECK_MSG(cc.n_per == n_addr, "n_per %d", cc.n_per);
  for (int i = 0; i < cc.n_per; i++)
    CHECK_MSG(cc.per[i].frames == 3 && cc.per[i].timeouts == 0 && cc.per[i].missing_packets == 0,
              "camera %d: %ld frames, %ld timeouts", i, cc.per[i].frames, cc.per[i].timeouts);
  btf__aravis_camera_ops.close(self);

  /* by serial, in another order: camera 0 is now the third address */
  char by_serial[1100];
  snprintf(by_serial, sizeof by_serial, "aravis.cameras=%s,%s,%s", serial[2], serial[0],
           serial[1]);
  const char *sp[] = {by_serial, "aravis.roi=0,0,64,48", "aravis.full_well_e=25500",
                      "aravis.gain_e_per_dn=100", "aravis.linear_frac=0.9", NULL};
  rc = open_cam(rig, sp, &self, &err);
  CHECK_MSG(rc == 0, "open by serial: %s", err.msg);
  if (!rc) {
    const double e4[1] = {0.045};
    rc = shoot_and_match(self, n_addr, 1, e4, &s1, f2, &err);
    CHECK_MSG(rc == 0, "shot by serial: %s", err.msg);
    /* the exposure register of each address moved, whatever the order */
    for (int c = 0; c < n_addr; c++) CHECK(fabs(read_exposure_us(addr[c]) - 45000) <= 1);
    btf__aravis_camera_ops.close(self);
    self = NULL;
  }
  /* an unknown serial names itself */
  char nope[1100];
  snprintf(nope, sizeof nope, "aravis.cameras=%s,%s,NOSUCHCAM", serial[0], serial[1]);
  const char *np[] = {nope, NULL};
  rc = open_cam(rig, np, &self, &err);
  CHECK_MSG(rc == BTF_EDEVICE && strstr(err.msg, "NOSUCHCAM") && strstr(err.msg, "camera 2"),
            "%d %s", rc, err.msg);
  btf_cam_shot_free(&shot);
  btf_cam_shot_free(&s1);
}

static void test_loss(const btf_rig_t *rig)
{
  char cams[1100];
  snprintf(cams, sizeof cams, "aravis.cameras=%s", addrs);
  /* killed and not back: the error names the camera, and ends in
   * EDEVICE. Opened by serial in another order, so camera 1 is the first
   * address: the name must follow the configured order. */
  char by_serial[1100];
  snprintf(by_serial, sizeof by_serial, "aravis.cameras=%s,%s,%s", serial[2], serial[0],
           serial[1]);
  const char *pairs[] = {by_serial, "aravis.roi=0,0,64,48", "aravis.timeout_s=0.5",
                         "aravis.reconnect_s=1", NULL};
  void *self = NULL;
  btf_error_t err = {0};
  int rc = open_cam(rig, pairs, &self, &err);
  CHECK_MSG(rc == 0, "open: %s", err.msg);
  if (rc) return;
  btf_cam_shot_t shot;
  btf_cam_shot_alloc(&shot, n_addr, 1, TEX_W * TEX_H * 3);
  const double e[1] = {0.01};
  rc = btf__aravis_camera_ops.shoot(self, 1, e, &shot, NULL, &err);
  CHECK_MSG(rc == 0, "%s", err.msg);
  kill_cam(0);
  int saw_edevice = 0, named = 1;
  double t0 = btf_now_s();
  for (int attempt = 0; attempt < 5 && !saw_edevice; attempt++) {
    rc = btf__aravis_camera_ops.shoot(self, 1, e, &shot, NULL, &err);
    CHECK_MSG(rc == BTF_ETIMEDOUT || rc == BTF_EDEVICE, "attempt %d: rc %d %s", attempt, rc,
              err.msg);
    if (!strstr(err.msg, "camera 1 (") || !strstr(err.msg, addr[0]) || !strstr(err.msg, serial[0]))
      named = 0;
    fprintf(stderr, "killed camera, attempt %d: %s\n", attempt, err.msg);
    saw_edevice = rc == BTF_EDEVICE;
  }
  CHECK(saw_edevice);
  CHECK(named);
  CHECK_MSG(btf_now_s() - t0 < 20, "took %g s", btf_now_s() - t0);
  btf__aravis_camera_ops.close(self);
  restart_cam(0, 0);
  uint64_t last1;

  /* killed and restarted within the window: reconnected, ids go on */
  usleep(300000);
  const char *p2[] = {cams, "aravis.roi=0,0,64,48", "aravis.timeout_s=0.5",
                      "aravis.reconnect_s=8", NULL};
  rc = open_cam(rig, p2, &self, &err);
  CHECK_MSG(rc == 0, "reopen: %s", err.msg);
  if (rc) {
    btf_cam_shot_free(&shot);
    return;
  }
  rc = btf__aravis_camera_ops.shoot(self, 1, e, &shot, NULL, &err);
  CHECK_MSG(rc == 0, "%s", err.msg);
  last1 = shot.frame_id[1];
  kill_cam(1);
  restart_cam(1, 1.0);
  int ok = 0;
  for (int attempt = 0; attempt < 5 && !ok; attempt++) {
    rc = btf__aravis_camera_ops.shoot(self, 1, e, &shot, NULL, &err);
    fprintf(stderr, "restarted camera, attempt %d: rc %d %s\n", attempt, rc, rc ? err.msg : "");
    CHECK(rc == 0 || rc == BTF_ETIMEDOUT);
    ok = rc == 0;
  }
  CHECK(ok);
  CHECK(shot.frame_id[1] > last1);
  btf_cam_counters_t cc;
  btf__aravis_camera_ops.counters(self, &cc);
  CHECK_MSG(cc.reconnects == 1, "reconnects %ld", cc.reconnects);
  /* the one that was killed, and only it */
  for (int i = 0; i < cc.n_per; i++)
    CHECK_MSG(cc.per[i].reconnects == (i == 1), "camera %d: %ld reconnects", i,
              cc.per[i].reconnects);
  btf__aravis_camera_ops.close(self);
  btf_cam_shot_free(&shot);
}

/* A calibration file with a different projective map per camera, and
 * Mono16: the texels must be the fake's 16-bit pattern at the points each
 * camera's own matrix names. A matrix that leaves the ROI is refused at
 * open, naming the key. */
static void test_calibration(const btf_rig_t *rig)
{
  char path[1100];
  snprintf(path, sizeof path, "%s/cal.txt", dir);
  model_t m[16];
  FILE *f = fopen(path, "w");
  CHECK(f != NULL);
  if (!f) return;
  fprintf(f, "# test calibration\nbtf-homography 1\n");
  for (int c = 0; c < n_addr; c++) {
    /* a perspective view, shifted per camera; corners stay inside 64x48 */
    const double h[9] = {5.0 + 0.3 * c, 0.4, 3.0 + 2 * c, -0.2, 5.5, 4.0 + c, 0.004, 0.006, 1.0};
    m[c].bits16 = 1;
    m[c].gain = 1;
    memcpy(m[c].h, h, sizeof h);
    fprintf(f, "camera %d", c);
    for (int i = 0; i < 9; i++) fprintf(f, " %.17g", h[i]);
    fprintf(f, "\n");
  }
  fclose(f);
  char cams[1100], cal[1200];
  snprintf(cams, sizeof cams, "aravis.cameras=%s", addrs);
  snprintf(cal, sizeof cal, "aravis.calibration=%s", path);
  /* UDP sockets only (aravis.packet_socket=off): the same frames must come */
  const char *pairs[] = {cams, cal, "aravis.packet_socket=off", "aravis.roi=0,0,64,48",
                         "aravis.pixel_format=Mono16",
                         "aravis.linear_frac=0.9", "aravis.gain=1", NULL};
  void *self = NULL;
  btf_error_t err = {0};
  int rc = open_cam(rig, pairs, &self, &err);
  CHECK_MSG(rc == 0, "open with calibration: %s", err.msg);
  if (!rc) {
    btf_cam_shot_t shot;
    btf_cam_shot_alloc(&shot, n_addr, 1, TEX_W * TEX_H * 3);
    /* scale 1 + gain 1 + log10(0.1) = 1: gain makes up for a short exposure */
    const double e[1] = {0.001};
    rc = btf__aravis_camera_ops.shoot(self, 1, e, &shot, NULL, &err);
    CHECK_MSG(rc == 0, "%s", err.msg);
    /* 16 bits, full well 20000 e- over 65535 DN, 90% linear */
    const double sat = 0.9 * 20000 / (20000.0 / 65535);
    for (int c = 0; !rc && c < n_addr; c++) {
      CHECK_NEAR(shot.hdr[c].sat_dn, sat, 1e-9);
      int bad;
      int fr = match_model(&m[c], shot.raw + c * shot.n_px, 1000, sat, &bad);
      CHECK_MSG(fr >= 0, "camera %d: calibrated Mono16 texels match no frame (best misses %d)",
                c, bad);
      /* camera c's map is not camera 0's: under another camera's matrix the
       * same texels do not fit (the matrices really are per camera) */
      if (c > 0) {
        int bad2;
        CHECK(match_model(&m[0], shot.raw + c * shot.n_px, 1000, sat, &bad2) < 0);
      }
    }
    btf_cam_shot_free(&shot);
    btf__aravis_camera_ops.close(self);
  }
  /* a gain the camera refuses (GainRaw is 0..10 on the fake camera) */
  const char *pg[] = {cams, "aravis.gain=50", NULL};
  rc = open_cam(rig, pg, &self, &err);
  CHECK_MSG(rc == BTF_EDEVICE && strstr(err.msg, "aravis.gain") && strstr(err.msg, "camera 0"),
            "%d %s", rc, err.msg);
  if (!rc) btf__aravis_camera_ops.close(self);
  /* a matrix that sends texels outside the ROI */
  f = fopen(path, "w");
  fprintf(f, "btf-homography 1\n");
  for (int c = 0; c < n_addr; c++) fprintf(f, "camera %d 10 0 0 0 10 0 0 0 1\n", c);
  fclose(f);
  rc = open_cam(rig, pairs, &self, &err);
  CHECK_MSG(rc == BTF_ERANGE && strstr(err.msg, "aravis.calibration") && strstr(err.msg, "camera 0"),
            "%d %s", rc, err.msg);
  if (!rc) btf__aravis_camera_ops.close(self);
  /* a file with too few cameras */
  f = fopen(path, "w");
  fprintf(f, "btf-homography 1\ncamera 0 1 0 0 0 1 0 0 0 1\n");
  fclose(f);
  rc = open_cam(rig, pairs, &self, &err);
  CHECK_MSG(rc == BTF_EINVAL && strstr(err.msg, "aravis.calibration"), "%d %s", rc, err.msg);
  if (!rc) btf__aravis_camera_ops.close(self);
  remove(path);
}

/* The colour formats of the fake camera (its diagonal ramp through a jet
 * colour map; the map's table is not restated here, so this is a smoke
 * check): RGB8 and every Bayer order shoot, and the texels carry colour
 * (the channels differ), unlike Mono8's replicated grey. */
static void test_colour(const btf_rig_t *rig)
{
  const char *formats[] = {"RGB8", "BayerRG8", "BayerGR8", "BayerGB8", "BayerBG8", "Mono8"};
  char cams[1100];
  snprintf(cams, sizeof cams, "aravis.cameras=%s", addr[0]);
  btf_rig_t one = make_rig(1, TEX_W, TEX_H);
  for (int i = 0; i < 6; i++) {
    char pf[64];
    snprintf(pf, sizeof pf, "aravis.pixel_format=%s", formats[i]);
    const char *pairs[] = {cams, pf, "aravis.roi=0,0,64,48", "aravis.gain=0", NULL};
    void *self = NULL;
    btf_error_t err = {0};
    int rc = open_cam(&one, pairs, &self, &err);
    CHECK_MSG(rc == 0, "%s: %s", formats[i], err.msg);
    if (rc) continue;
    btf_cam_shot_t shot;
    btf_cam_shot_alloc(&shot, 1, 1, TEX_W * TEX_H * 3);
    const double e[1] = {0.02};
    rc = btf__aravis_camera_ops.shoot(self, 1, e, &shot, NULL, &err);
    CHECK_MSG(rc == 0, "%s: %s", formats[i], err.msg);
    int coloured = 0;
    for (int t = 0; t < TEX_W * TEX_H; t++)
      coloured += shot.raw[3 * t] != shot.raw[3 * t + 1] || shot.raw[3 * t + 1] != shot.raw[3 * t + 2];
    if (i < 5)
      CHECK_MSG(coloured > TEX_W * TEX_H / 2, "%s: only %d coloured texels", formats[i], coloured);
    else
      CHECK(coloured == 0);
    btf_cam_shot_free(&shot);
    btf__aravis_camera_ops.close(self);
  }
  btf_rig_free(&one);
  (void)rig;
}

static void test_composer(const btf_rig_t *rig)
{
  char cams[1100];
  snprintf(cams, sizeof cams, "aravis.cameras=%s", addrs);
  /* the gain stays where the last user left it unless set */
  const char *pairs[] = {"light=sim", "camera=aravis", "stage=sim", "sim.time_scale=0", cams,
                         "aravis.gain=0", "aravis.roi=0,0,64,48", "aravis.full_well_e=25500",
                         "aravis.gain_e_per_dn=100", "aravis.linear_frac=0.9", NULL};
  btf_kv_t kv;
  du_kv(&kv, pairs);
  btf_rigdev_cfg_t cfg = {.rig = rig, .kv = &kv};
  btf_rigdev_t *r = NULL;
  btf_error_t err = {0};
  int rc = btf_rigdev_open(&cfg, &r, &err);
  CHECK_MSG(rc == 0, "composer: %s", err.msg);
  if (!rc) {
    void *cs;
    const btf_camera_ops_t *ops = btf_rigdev_camera(r, &cs);
    CHECK(strcmp(ops->name, "aravis") == 0);
    CHECK(btf_rigdev_set_noise_seed(r, 1) == BTF_EUNSUPPORTED);
    btf_cam_shot_t shot;
    btf_cam_shot_alloc(&shot, n_addr, 1, TEX_W * TEX_H * 3);
    const double e[1] = {0.02};
    int fr[16][4];
    double rs;
    rc = ops->shoot(cs, 1, e, &shot, &rs, &err);
    CHECK_MSG(rc == 0, "%s", err.msg);
    for (int c = 0; !rc && c < n_addr; c++) {
      int bad;
      fr[c][0] = match_frame(shot.raw + c * shot.n_px, 20000, 229.5, &bad);
      CHECK(fr[c][0] >= 0);
    }
    btf_rigdev_health_update(r, NULL);
    btf_rigdev_health_t h;
    btf_rigdev_health(r, &h);
    CHECK(strcmp(h.camera, "aravis") == 0 && h.simulated == 1);
    CHECK(h.cam.frames == n_addr);
    btf_cam_shot_free(&shot);
    btf_rigdev_close(r);
  }
  btf_kv_free(&kv);

  /* hardware trigger with no trigger role: the pulse is refused */
  const char *hw[] = {"light=sim", "camera=aravis", "stage=sim", "sim.time_scale=0", cams,
                      "aravis.roi=0,0,64,48", "aravis.trigger=hardware", "aravis.timeout_s=0.3",
                      NULL};
  du_kv(&kv, hw);
  rc = btf_rigdev_open(&cfg, &r, &err);
  CHECK_MSG(rc == 0, "hardware: %s", err.msg);
  if (!rc) {
    void *cs;
    const btf_camera_ops_t *ops = btf_rigdev_camera(r, &cs);
    btf_cam_shot_t shot;
    btf_cam_shot_alloc(&shot, n_addr, 1, TEX_W * TEX_H * 3);
    const double e[1] = {0.01};
    rc = ops->shoot(cs, 1, e, &shot, NULL, &err);
    CHECK_MSG(rc == BTF_EUNSUPPORTED && strstr(err.msg, "trigger"), "%d %s", rc, err.msg);
    btf_cam_shot_free(&shot);
    btf_rigdev_close(r);
  }
  /* with the sim trigger the pulse goes out, but the fake camera has no
   * line to see it: a timeout naming camera 0, never a frame */
  btf_kv_set(&kv, "trigger", "sim");
  rc = btf_rigdev_open(&cfg, &r, &err);
  CHECK_MSG(rc == 0, "hardware + sim trigger: %s", err.msg);
  if (!rc) {
    void *cs;
    const btf_camera_ops_t *ops = btf_rigdev_camera(r, &cs);
    btf_cam_shot_t shot;
    btf_cam_shot_alloc(&shot, n_addr, 1, TEX_W * TEX_H * 3);
    const double e[1] = {0.01};
    rc = ops->shoot(cs, 1, e, &shot, NULL, &err);
    CHECK_MSG(rc == BTF_ETIMEDOUT && strstr(err.msg, "camera 0") && strstr(err.msg, "no frame"),
              "%d %s", rc, err.msg);
    btf_cam_counters_t cc;
    ops->counters(cs, &cc);
    CHECK(cc.timeouts == 1 && cc.frames == 0);
    CHECK(cc.n_per == n_addr && cc.per[0].timeouts == 1);
    btf_cam_shot_free(&shot);
    btf_rigdev_close(r);
  }
  btf_kv_free(&kv);
}

static void test_many(const btf_rig_t *rig)
{
  char cams[1100];
  snprintf(cams, sizeof cams, "aravis.cameras=%s", serials);
  const char *pairs[] = {cams, "aravis.roi=0,0,64,48", "aravis.full_well_e=25500",
                         "aravis.gain_e_per_dn=100", "aravis.linear_frac=0.9", NULL};
  void *self = NULL;
  btf_error_t err = {0};
  int rc = open_cam(rig, pairs, &self, &err);
  CHECK_MSG(rc == 0, "open %d by serial: %s", n_addr, err.msg);
  if (rc) return;
  btf_cam_shot_t shot;
  btf_cam_shot_alloc(&shot, n_addr, 1, TEX_W * TEX_H * 3);
  uint64_t last[16] = {0};
  int fr[16][4];
  for (int s = 0; s < 3; s++) {
    const double e[1] = {0.015 + 0.01 * s};
    rc = shoot_and_match(self, n_addr, 1, e, &shot, fr, &err);
    CHECK_MSG(rc == 0, "shot %d: %s", s, err.msg);
    for (int c = 0; c < n_addr; c++) {
      CHECK(shot.frame_id[c] > last[c]);
      last[c] = shot.frame_id[c];
    }
  }
  btf_cam_counters_t cc;
  btf__aravis_camera_ops.counters(self, &cc);
  CHECK(cc.frames == 3L * n_addr && cc.timeouts == 0);
  btf__aravis_camera_ops.close(self);
  btf_cam_shot_free(&shot);
}

/* Camera 0 drops GVSP packets (netns-cams.sh NETNS_CAMS_LOSSY=0:P): the
 * stream asks for resends; a frame that still misses packets must fail
 * the shot (ETIMEDOUT naming the camera and the status) and never come out
 * as a picture, and the missing packets must show in the counters. */
static void test_lossy(const btf_rig_t *rig)
{
  char cams[1100];
  snprintf(cams, sizeof cams, "aravis.cameras=%s", addrs);
  const char *pairs[] = {cams, "aravis.roi=0,0,512,96", "aravis.timeout_s=1", NULL};
  void *self = NULL;
  btf_error_t err = {0};
  int rc = open_cam(rig, pairs, &self, &err);
  CHECK_MSG(rc == 0, "open: %s", err.msg);
  if (rc) return;
  btf_cam_shot_t shot;
  btf_cam_shot_alloc(&shot, n_addr, 1, TEX_W * TEX_H * 3);
  int ok = 0, failed = 0, other = 0, said_missing = 0;
  for (int s = 0; s < 20; s++) {
    const double e[1] = {0.01};
    rc = btf__aravis_camera_ops.shoot(self, 1, e, &shot, NULL, &err);
    if (rc == 0)
      ok++;
    else if (rc == BTF_ETIMEDOUT && strstr(err.msg, "camera 0")) {
      failed++;
      /* Aravis marks a frame whose packets never came as 'timeout' (frame
       * retention) or 'missing packets' */
      said_missing += strstr(err.msg, "arrived with status 'timeout'") != NULL ||
                      strstr(err.msg, "arrived with status 'missing packets'") != NULL;
      if (failed == 1) fprintf(stderr, "lossy: first failure: %s\n", err.msg);
    }
    else {
      other++;
      fprintf(stderr, "lossy shot %d: %d %s\n", s, rc, err.msg);
    }
  }
  btf_cam_counters_t cc;
  btf__aravis_camera_ops.counters(self, &cc);
  fprintf(stderr, "lossy: %d ok, %d failed, missing packets %ld, underruns %ld, timeouts %ld\n",
          ok, failed, cc.missing_packets, cc.underruns, cc.timeouts);
  CHECK(other == 0);
  CHECK(failed > 0 && said_missing > 0);
  CHECK(cc.missing_packets > 0);
  CHECK(cc.frames == (long)ok * n_addr);
  CHECK(cc.timeouts == failed);
  btf__aravis_camera_ops.close(self);
  btf_cam_shot_free(&shot);
}

int main(int argc, char **argv)
{
  if (argc != 2 || (strcmp(argv[1], "full") && strcmp(argv[1], "many") && strcmp(argv[1], "lossy"))) {
    fprintf(stderr, "usage: test-aravis full|many|lossy (inside netns-cams.sh run)\n");
    return 2;
  }
  if (env_setup()) return 2;
  btf_rig_t rig = make_rig(n_addr, TEX_W, TEX_H);
  if (strcmp(argv[1], "full") == 0) {
    double t0 = btf_now_s();
    test_bad_keys(&rig);
    fprintf(stderr, "keys: %.2f s\n", btf_now_s() - t0);
    test_shots(&rig);
    fprintf(stderr, "shots: %.2f s\n", btf_now_s() - t0);
    test_calibration(&rig);
    fprintf(stderr, "calibration: %.2f s\n", btf_now_s() - t0);
    test_colour(&rig);
    fprintf(stderr, "colour: %.2f s\n", btf_now_s() - t0);
    test_composer(&rig);
    fprintf(stderr, "composer: %.2f s\n", btf_now_s() - t0);
    test_loss(&rig);
    fprintf(stderr, "loss: %.2f s\n", btf_now_s() - t0);
  } else if (strcmp(argv[1], "many") == 0)
    test_many(&rig);
  else
    test_lossy(&rig);
  btf_rig_free(&rig);
  return check_result(argv[1][0] == 'f' ? "drivers-aravis" : argv[1][0] == 'm' ? "drivers-aravis-11" : "drivers-aravis-lossy");
}
