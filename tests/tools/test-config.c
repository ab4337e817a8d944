/* test-config.c — the shipped rig files equal the built-in presets (geometry
 * and the [camera]/[timing] physics defaults), and bad rig files are refused
 * with the file and line named. */
#include "check.h"
#include "config/config.h"

#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static const char *write_tmp(const char *text)
{
  static char path[256];
  const char *t = getenv("TMPDIR");
  snprintf(path, sizeof path, "%s/btf-rig-XXXXXX.ini", t ? t : "/tmp");
  int fd = mkstemps(path, 4);
  if (fd < 0) return NULL;
  if (write(fd, text, strlen(text)) < 0) path[0] = 0;
  close(fd);
  return path;
}

/* Field by field: struct padding makes memcmp unreliable. */
static int cam_eq(const btf_cam_model_t *a, const btf_cam_model_t *b)
{
  return a->full_well_e == b->full_well_e && a->read_noise_e == b->read_noise_e &&
         a->gain_e_per_dn == b->gain_e_per_dn && a->bit_depth == b->bit_depth &&
         a->black_dn == b->black_dn && a->dark_e_per_s == b->dark_e_per_s &&
         a->scale_e_per_s == b->scale_e_per_s && a->linear_frac == b->linear_frac &&
         a->min_exposure_s == b->min_exposure_s && a->max_exposure_s == b->max_exposure_s;
}

static int tim_eq(const btf_timing_t *a, const btf_timing_t *b)
{
  return a->trigger_s == b->trigger_s && a->readout_s == b->readout_s &&
         a->exposure_set_s == b->exposure_set_s && a->led_switch_s == b->led_switch_s &&
         a->led_settle_s == b->led_settle_s && a->rot_speed_deg_s == b->rot_speed_deg_s &&
         a->rot_accel_deg_s2 == b->rot_accel_deg_s2 && a->rot_settle_s == b->rot_settle_s &&
         a->home_s == b->home_s;
}

int main(int argc, char **argv)
{
  const char *dir = argc > 1 ? argv[1] : "config/rigs";
  const char *names[] = {"tiny", "small", "paper"};
  for (int i = 0; i < 3; i++) {
    char path[512];
    snprintf(path, sizeof path, "%s/%s.ini", dir, names[i]);
    btf_rig_t a, b;
    btf_error_t err = {0};
    int rc = btf_config_rig_load(path, &a, NULL, 0, &err);
    CHECK_MSG(rc == 0, "%s: %s", path, err.msg);
    CHECK(btf_rig_preset(&b, names[i], NULL) == 0);
    if (rc) continue;
    CHECK_MSG(btf_rig_equal(&a, &b), "%s differs from the built-in preset", path);
    CHECK(a.rank_c == b.rank_c && a.dims_d == b.dims_d);
    CHECK(!strcmp(a.name, names[i]));
    btf_rig_free(&a);
    btf_rig_free(&b);
    btf_cam_model_t cam, cd = btf_cam_model_default();
    btf_timing_t tim, td = btf_timing_default();
    rc = btf_config_rig_phys_load(path, &cam, &tim, NULL, 0, &err);
    CHECK_MSG(rc == 0, "%s: %s", path, err.msg);
    CHECK_MSG(cam_eq(&cam, &cd), "%s [camera] differs from the defaults", path);
    CHECK_MSG(tim_eq(&tim, &td), "%s [timing] differs from the defaults", path);
  }
  /* Values by hand from the shipped file (docs/rig-model.md), not from the
   * defaults, so that a default and a file drifting together still fail. */
  {
    char path[512];
    snprintf(path, sizeof path, "%s/small.ini", dir);
    btf_cam_model_t cam;
    btf_timing_t tim;
    CHECK(btf_config_rig_phys_file(path, &cam, &tim, NULL) == 0);
    CHECK(cam.full_well_e == 20000 && cam.read_noise_e == 7 && cam.gain_e_per_dn == 5 &&
          cam.bit_depth == 12 && cam.scale_e_per_s == 15000 && cam.max_exposure_s == 30);
    CHECK(tim.readout_s == 0.080 && tim.led_settle_s == 1.5 && tim.rot_speed_deg_s == 10 &&
          tim.home_s == 30);
    /* A built-in preset without a file gives the defaults. */
    char where[64];
    CHECK(btf_config_rig_phys_load("tiny", &cam, &tim, where, sizeof where, NULL) == 0);
  }
  /* The presets' documented sizes (DESIGN §6). */
  btf_rig_t s;
  CHECK(btf_config_rig_load("small", &s, NULL, 0, NULL) == 0);
  CHECK(s.n_led == 198 && s.n_cam == 11 && s.n_rot == 12 && s.width == 16 && s.rank_c == 32 &&
        s.dims_d == 128);
  btf_rig_free(&s);

  struct { const char *text, *needle; } bad[] = {
    {"[rig]\nleds = 12x\n", ":2: leds = '12x'"},
    {"[rig]\nname = tiny\ncolour = red\n", ":3: unknown key 'colour'"},
    {"[camera]\nleds = 3\n", ":2: unknown key 'leds' in [camera]"},
    {"[lens]\nfocal_mm = 3\n", ":2: unknown section [lens]"},
    {"[rig]\nname = tiny\n[camera]\nfull_well_e = 20ke\n", ":4: full_well_e = '20ke'"},
    {"[camera]\nbit_depth = 24\n", ":2: bit_depth = '24'"},
    {"[camera]\nread_noise_e = -1\n", ":2: read_noise_e = '-1'"},
    {"[camera]\nmin_exposure_s = 2\nmax_exposure_s = 1\n", "max_exposure_s < min_exposure_s"},
    {"[camera]\nbit_depth = 8\nblack_dn = 200\n", "black_dn must be below"},
    {"[timing]\nreadout_s = 0.08\nrot_speed_deg_s = 0\n", ":3: rot_speed_deg_s = '0'"},
    {"[timing]\nled_settle_s = nan\n", ":2: led_settle_s = 'nan'"},
    {"[timing]\nexposure_s = 1\n", ":2: unknown key 'exposure_s' in [timing]"},
    {"[rig]\ncamera_max_inclination_deg = 95\n", "camera_max_inclination_deg"},
    {"[rig]\nleds = 0\n", "leds = '0'"},
    {"[rig\n", "syntax error"},
  };
  for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
    const char *p = write_tmp(bad[i].text);
    btf_rig_t r;
    btf_error_t err = {0};
    CHECK(p && *p);
    int rc = btf_config_rig_load(p, &r, NULL, 0, &err);
    CHECK_MSG(rc < 0, "bad rig file %zu accepted", i);
    CHECK_MSG(strstr(err.msg, bad[i].needle) != NULL, "message '%s' lacks '%s'", err.msg,
              bad[i].needle);
    if (rc == 0) btf_rig_free(&r);
    unlink(p);
  }
  /* A partial file for a preset keeps the preset's other values. */
  const char *p = write_tmp("[rig]\nname = small\nwidth = 4\n");
  btf_rig_t r;
  CHECK(btf_config_rig_load(p, &r, NULL, 0, NULL) == 0);
  CHECK(r.width == 4 && r.height == 16 && r.n_led == 198);
  btf_rig_free(&r);
  unlink(p);
  /* A partial [timing] keeps the other defaults. */
  p = write_tmp("[rig]\nname = small\n[timing]\nreadout_s = 0.5\n");
  btf_cam_model_t cam;
  btf_timing_t tim, td = btf_timing_default();
  CHECK(btf_config_rig_phys_load(p, &cam, &tim, NULL, 0, NULL) == 0);
  CHECK(tim.readout_s == 0.5 && tim.home_s == td.home_s && cam.full_well_e == 20000);
  unlink(p);
  /* An unknown preset name is an error, not a silent default. */
  btf_error_t err = {0};
  CHECK(btf_config_rig_load("nonesuch", &r, NULL, 0, &err) == BTF_ENOTFOUND);
  return check_result("test-config");
}
