/* test-rig.c — rig presets, indexing, sample-frame transforms, JSON form and
 * fingerprint, checked against DESIGN §1 and §6 and independent formulas. */
#include "check.h"
#include "core/core.h"

#include <stdlib.h>
#include <string.h>

static double norm3(const double *v) { return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }
static double deg(double r) { return r * 180 / M_PI; }

static void check_preset(const char *name, int n_led, int n_cam, int n_rot, int w, int h, int c,
                         int d, double rot_step)
{
  btf_rig_t r;
  btf_error_t e = {0};
  CHECK_MSG(btf_rig_preset(&r, name, &e) == 0, "%s: %s", name, e.msg);
  CHECK(!strcmp(r.name, name));
  CHECK(r.n_led == n_led && r.n_cam == n_cam && r.n_rot == n_rot);
  CHECK(r.width == w && r.height == h && r.rank_c == c && r.dims_d == d);
  CHECK(btf_rig_n_lv(&r) == n_led * n_cam * n_rot);
  CHECK(btf_rig_n_tx(&r) == w * h * 3);
  CHECK(btf_rig_n_view(&r) == n_cam * n_rot);
  for (int i = 0; i < n_rot; i++) CHECK_NEAR(r.rot_deg[i], rot_step * i, 1e-12);
  int bad_unit = 0, bad_z = 0, dup = 0;
  for (int i = 0; i < n_led; i++) {
    const double *v = r.led_dir + 3 * i;
    if (fabs(norm3(v) - 1) > 1e-12) bad_unit++;
    if (!(v[2] > 0)) bad_z++;
    for (int j = 0; j < i; j++) {
      const double *u = r.led_dir + 3 * j;
      if (fabs(u[0] - v[0]) + fabs(u[1] - v[1]) + fabs(u[2] - v[2]) < 1e-6) dup++;
    }
  }
  CHECK_MSG(bad_unit == 0 && bad_z == 0 && dup == 0, "%s: %d non-unit, %d z<=0, %d duplicate LEDs",
            name, bad_unit, bad_z, dup);
  /* cameras: an arc at azimuth 0, inclination 0..75 degrees evenly spaced */
  for (int i = 0; i < n_cam; i++) {
    const double *v = r.cam_dir + 3 * i;
    CHECK_NEAR(norm3(v), 1, 1e-12);
    CHECK(v[2] > 0);
    CHECK(fabs(v[1]) < 1e-12 && v[0] >= -1e-12);
    CHECK_NEAR(deg(acos(v[2])), 75.0 * i / (n_cam - 1), 1e-9);
  }
  btf_rig_free(&r);
}

int main(void)
{
  btf_error_t e = {0};
  check_preset("tiny", 24, 3, 4, 8, 8, 8, 32, 90);
  check_preset("small", 198, 11, 12, 16, 16, 32, 128, 30);
  check_preset("paper", 198, 11, 12, 128, 128, 256, 1024, 30);
  btf_rig_t r;
  CHECK(btf_rig_preset(&r, "huge", &e) == BTF_ENOTFOUND && strstr(e.msg, "huge"));

  /* lv and col: the formulas of DESIGN §1, round trips over every index */
  CHECK(btf_rig_preset(&r, "small", &e) == 0);
  int bad = 0, next = 0;
  for (int rot = 0; rot < r.n_rot; rot++)
    for (int cam = 0; cam < r.n_cam; cam++)
      for (int led = 0; led < r.n_led; led++) {
        int lv = btf_rig_lv(&r, rot, cam, led), a, b, c;
        if (lv != (rot * 11 + cam) * 198 + led || lv != next++) bad++;
        btf_rig_lv_split(&r, lv, &a, &b, &c);
        if (a != rot || b != cam || c != led) bad++;
      }
  CHECK_MSG(bad == 0 && next == btf_rig_n_lv(&r), "%d lv mismatches", bad);
  bad = 0;
  next = 0;
  for (int y = 0; y < r.height; y++)
    for (int x = 0; x < r.width; x++)
      for (int ch = 0; ch < 3; ch++)
        if (btf_rig_col(&r, x, y, ch) != (y * 16 + x) * 3 + ch || btf_rig_col(&r, x, y, ch) != next++)
          bad++;
  CHECK(bad == 0 && next == btf_rig_n_tx(&r));

  /* Sample frame: the sample turned by phi sees a rig vector at azimuth a as
   * azimuth a - phi, same inclination (independent: via spherical angles). */
  bad = 0;
  for (int rot = 0; rot < r.n_rot; rot++)
    for (int led = 0; led < r.n_led; led += 7) {
      double out[3];
      const double *v = r.led_dir + 3 * led;
      btf_rig_light_dir(&r, rot, led, out);
      double az = atan2(v[1], v[0]) - r.rot_deg[rot] * M_PI / 180;
      double s = hypot(v[0], v[1]);
      double want[3] = {s * cos(az), s * sin(az), v[2]};
      for (int k = 0; k < 3; k++)
        if (fabs(out[k] - want[k]) > 1e-12) bad++;
    }
  CHECK_MSG(bad == 0, "%d light-direction components off", bad);
  /* rotation by 90 degrees maps x -> -y (rot index 3 of small is 90) */
  CHECK_NEAR(r.rot_deg[3], 90, 1e-12);
  double out[3];
  btf_rig_view_dir(&r, 3, 10, out); /* cam 10 at 75 deg, azimuth 0: (sin75, 0, cos75) */
  CHECK_NEAR(out[0], 0, 1e-12);
  CHECK_NEAR(out[1], -sin(75 * M_PI / 180), 1e-12);
  CHECK_NEAR(out[2], cos(75 * M_PI / 180), 1e-12);
  btf_rig_view_dir(&r, 0, 10, out); /* rotation 0 is the identity */
  CHECK_NEAR(out[0], sin(75 * M_PI / 180), 1e-12);
  CHECK_NEAR(out[1], 0, 1e-12);

  /* JSON round trip: equal and bit-exact */
  char *js = btf_rig_to_json(&r);
  CHECK(js != NULL);
  btf_rig_t q;
  CHECK_MSG(btf_rig_from_json(&q, js, &e) == 0, "%s", e.msg);
  CHECK(btf_rig_equal(&r, &q));
  CHECK(!strcmp(q.name, "small") && q.rank_c == 32 && q.dims_d == 128);
  CHECK(!memcmp(q.led_dir, r.led_dir, sizeof(double) * 3 * r.n_led));
  CHECK(!memcmp(q.cam_dir, r.cam_dir, sizeof(double) * 3 * r.n_cam));
  CHECK(!memcmp(q.rot_deg, r.rot_deg, sizeof(double) * r.n_rot));
  CHECK(btf_rig_fingerprint(&q) == btf_rig_fingerprint(&r));
  btf_rig_free(&q);
  free(js);

  /* fingerprint and equality react to a changed direction */
  btf_rig_t c;
  CHECK(btf_rig_copy(&c, &r) == 0);
  CHECK(btf_rig_equal(&c, &r) && btf_rig_fingerprint(&c) == btf_rig_fingerprint(&r));
  c.led_dir[3 * 17 + 0] += 1e-6;
  CHECK(!btf_rig_equal(&c, &r) && btf_rig_fingerprint(&c) != btf_rig_fingerprint(&r));
  c.led_dir[3 * 17 + 0] = r.led_dir[3 * 17 + 0];
  c.cam_dir[3 * 2 + 2] += 1e-6;
  CHECK(btf_rig_fingerprint(&c) != btf_rig_fingerprint(&r));
  c.cam_dir[3 * 2 + 2] = r.cam_dir[3 * 2 + 2];
  c.rot_deg[1] = 31;
  CHECK(!btf_rig_equal(&c, &r) && btf_rig_fingerprint(&c) != btf_rig_fingerprint(&r));
  btf_rig_free(&c);

  /* bad JSON is refused with a message */
  CHECK(btf_rig_from_json(&q, "{", &e) == BTF_EFORMAT && e.msg[0]);
  CHECK(btf_rig_from_json(&q, "{\"n_led\":1,\"n_cam\":1,\"n_rot\":1,\"width\":1,\"height\":1,"
                              "\"led_dir\":[[0,0,2]],\"cam_dir\":[[0,0,1]],\"rot_deg\":[0]}",
                          &e) == BTF_EFORMAT);
  CHECK(btf_rig_from_json(&q, "{\"n_led\":2,\"n_cam\":1,\"n_rot\":1,\"width\":1,\"height\":1,"
                              "\"led_dir\":[[0,0,1]],\"cam_dir\":[[0,0,1]],\"rot_deg\":[0]}",
                          &e) == BTF_EFORMAT);
  CHECK(btf_rig_from_json(&q, "{\"n_led\":1,\"n_cam\":1,\"n_rot\":1,\"width\":2,\"height\":3,"
                              "\"led_dir\":[[0,0,1]],\"cam_dir\":[[0,0,1]],\"rot_deg\":[0]}",
                          &e) == 0);
  CHECK(q.width == 2 && q.height == 3);
  btf_rig_free(&q);
  btf_rig_free(&r);
  return check_result("rig");
}
