/* rig-ini.c — rig description files, read with inih.
 * Every key is required to be known; missing keys keep the built-in value of
 * the preset named by `name` (or of `small` if the name is not a preset), so
 * a file may state only what differs. Sections: [rig] (geometry, core's
 * btf_rig_params_t), [camera] and [timing] (the rig physics records of
 * model/physics.h, missing keys keep btf_cam_model_default() and
 * btf_timing_default()). Every parse validates all three sections, so a
 * file that loads as a rig is also a valid physics description. */
#include "config/config.h"

#include <errno.h>
#include <ini.h>
#include <limits.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#ifndef BTF_RIGS_DIR
#define BTF_RIGS_DIR "/usr/share/btfd/rigs"
#endif

typedef struct {
  btf_rig_params_t *p;
  btf_cam_model_t *cam;
  btf_timing_t *tim;
  btf_error_t *err;
  const char *path;
  int rc;
  int have_name;
} ctx_t;

/* [camera] and [timing]: ranges are physical plausibility bounds, wide
 * enough for any industrial camera and stage, narrow enough to catch a unit
 * slip (ms for s, e- for ke-). */
static int on_phys(ctx_t *c, const char *section, const char *key, const char *val)
{
  btf_cam_model_t *m = c->cam;
  btf_timing_t *t = c->tim;
  struct { const char *sec, *k; int *i; double *d; double lo, hi; } keys[] = {
    {"camera", "full_well_e", NULL, &m->full_well_e, 100, 1e7},
    {"camera", "read_noise_e", NULL, &m->read_noise_e, 0, 1000},
    {"camera", "gain_e_per_dn", NULL, &m->gain_e_per_dn, 1e-3, 1e4},
    {"camera", "bit_depth", &m->bit_depth, NULL, 8, 16},
    {"camera", "black_dn", NULL, &m->black_dn, 0, 32767},
    {"camera", "dark_e_per_s", NULL, &m->dark_e_per_s, 0, 1e6},
    {"camera", "scale_e_per_s", NULL, &m->scale_e_per_s, 1e-6, 1e12},
    {"camera", "linear_frac", NULL, &m->linear_frac, 0.01, 1},
    {"camera", "min_exposure_s", NULL, &m->min_exposure_s, 1e-7, 3600},
    {"camera", "max_exposure_s", NULL, &m->max_exposure_s, 1e-7, 3600},
    {"timing", "trigger_s", NULL, &t->trigger_s, 0, 60},
    {"timing", "readout_s", NULL, &t->readout_s, 0, 60},
    {"timing", "exposure_set_s", NULL, &t->exposure_set_s, 0, 60},
    {"timing", "led_switch_s", NULL, &t->led_switch_s, 0, 60},
    {"timing", "led_settle_s", NULL, &t->led_settle_s, 0, 600},
    {"timing", "rot_speed_deg_s", NULL, &t->rot_speed_deg_s, 1e-3, 3600},
    {"timing", "rot_accel_deg_s2", NULL, &t->rot_accel_deg_s2, 1e-3, 1e5},
    {"timing", "rot_settle_s", NULL, &t->rot_settle_s, 0, 600},
    {"timing", "home_s", NULL, &t->home_s, 0, 3600},
  };
  for (size_t i = 0; i < sizeof keys / sizeof keys[0]; i++) {
    if (strcmp(section, keys[i].sec) || strcmp(key, keys[i].k)) continue;
    int bad = keys[i].i ? btf_parse_int(val, (int)keys[i].lo, (int)keys[i].hi, keys[i].i)
                        : btf_parse_double(val, keys[i].lo, keys[i].hi, keys[i].d);
    if (bad)
      c->rc = btf_error_set(c->err, BTF_EINVAL, "%s = '%s' is not a number in [%g, %g]", key,
                            val, keys[i].lo, keys[i].hi);
    return !bad;
  }
  c->rc = btf_error_set(c->err, BTF_EINVAL, "unknown key '%s' in [%s]", key, section);
  return 0;
}

static int on_kv(void *user, const char *section, const char *key, const char *val)
{
  ctx_t *c = user;
  btf_rig_params_t *p = c->p;
  if (!strcmp(section, "camera") || !strcmp(section, "timing"))
    return on_phys(c, section, key, val);
  if (strcmp(section, "rig")) {
    c->rc = btf_error_set(c->err, BTF_EINVAL, "unknown section [%s]", section);
    return 0;
  }
  struct { const char *k; int *i; double *d; double lo, hi; } keys[] = {
    {"leds", &p->n_led, NULL, 1, 100000},
    {"cameras", &p->n_cam, NULL, 1, 1000},
    {"rotations", &p->n_rot, NULL, 1, 3600},
    {"width", &p->width, NULL, 1, 65536},
    {"height", &p->height, NULL, 1, 65536},
    {"rank", &p->rank_c, NULL, 1, 100000},
    {"dims", &p->dims_d, NULL, 1, 1000000},
    {"led_rings", &p->led_rings, NULL, 0, 1000},
    {"led_max_inclination_deg", NULL, &p->led_max_incl_deg, 1e-6, 89.999},
    {"camera_min_inclination_deg", NULL, &p->cam_min_incl_deg, 0, 89.999},
    {"camera_max_inclination_deg", NULL, &p->cam_max_incl_deg, 0, 89.999},
    {"rotation_step_deg", NULL, &p->rot_step_deg, -360, 360},
  };
  if (!strcmp(key, "name")) {
    if (!*val || strlen(val) >= sizeof p->name) {
      c->rc = btf_error_set(c->err, BTF_EINVAL, "name must be 1..%zu characters",
                            sizeof p->name - 1);
      return 0;
    }
    btf_rig_params_t base;
    if (btf_rig_params_preset(&base, val, NULL) == 0 && !c->have_name)
      *p = base; /* a file for a known preset starts from its built-in values */
    snprintf(p->name, sizeof p->name, "%s", val);
    c->have_name = 1;
    return 1;
  }
  for (size_t i = 0; i < sizeof keys / sizeof keys[0]; i++) {
    if (strcmp(key, keys[i].k)) continue;
    int bad = keys[i].i ? btf_parse_int(val, (int)keys[i].lo, (int)keys[i].hi, keys[i].i)
                        : btf_parse_double(val, keys[i].lo, keys[i].hi, keys[i].d);
    if (bad)
      c->rc = btf_error_set(c->err, BTF_EINVAL, "%s = '%s' is not a number in [%g, %g]",
                            key, val, keys[i].lo, keys[i].hi);
    return !bad;
  }
  c->rc = btf_error_set(c->err, BTF_EINVAL, "unknown key '%s' in [rig]", key);
  return 0;
}

static int parse_file(const char *path, btf_rig_params_t *p, btf_cam_model_t *cam,
                      btf_timing_t *tim, btf_error_t *err)
{
  btf_rig_params_preset(p, "small", NULL);
  snprintf(p->name, sizeof p->name, "custom");
  *cam = btf_cam_model_default();
  *tim = btf_timing_default();
  ctx_t c = {p, cam, tim, err, path, 0, 0};
  FILE *f = fopen(path, "r");
  if (!f) return btf_error_set(err, -errno, "%s: %s", path, strerror(errno));
  int r = ini_parse_file(f, on_kv, &c);
  fclose(f);
  if (c.rc) {
    /* inih returns the line of the first handler error. */
    if (err) {
      char m[sizeof err->msg];
      memcpy(m, err->msg, sizeof m);
      btf_error_set(err, c.rc, "%s:%d: %.400s", path, r, m);
    }
    return c.rc;
  }
  if (r > 0) return btf_error_set(err, BTF_EINVAL, "%s:%d: syntax error", path, r);
  if (r < 0) return btf_error_set(err, BTF_EIO, "%s: cannot read", path);
  if (p->cam_max_incl_deg < p->cam_min_incl_deg)
    return btf_error_set(err, BTF_EINVAL, "%s: camera_max_inclination_deg < camera_min_inclination_deg", path);
  if (cam->max_exposure_s < cam->min_exposure_s)
    return btf_error_set(err, BTF_EINVAL, "%s: [camera] max_exposure_s < min_exposure_s", path);
  if (cam->black_dn >= ((1 << cam->bit_depth) - 1) / 2.0)
    return btf_error_set(err, BTF_EINVAL, "%s: [camera] black_dn must be below half the ADC range",
                         path);
  return 0;
}

int btf_config_rig_params_file(const char *path, btf_rig_params_t *p, btf_error_t *err)
{
  btf_cam_model_t cam;
  btf_timing_t tim;
  return parse_file(path, p, &cam, &tim, err);
}

int btf_config_rig_phys_file(const char *path, btf_cam_model_t *cam, btf_timing_t *tim,
                             btf_error_t *err)
{
  btf_rig_params_t p;
  return parse_file(path, &p, cam, tim, err);
}

/* The file a spec names, as btf_config_rig_load resolves it; 0 with path ""
 * when the spec is a built-in preset without a file. */
static int resolve(const char *spec, char *path, size_t len, btf_error_t *err)
{
  if (!spec || !*spec) return btf_error_set(err, BTF_EINVAL, "empty rig name");
  if (strchr(spec, '/') || strstr(spec, ".ini")) {
    snprintf(path, len, "%s", spec);
    return 0;
  }
  const char *dirs[2] = {getenv("BTF_RIG_DIR"), BTF_RIGS_DIR};
  for (int i = 0; i < 2; i++) {
    if (!dirs[i] || !*dirs[i]) continue;
    snprintf(path, len, "%s/%s.ini", dirs[i], spec);
    if (btf_path_exists(path)) return 0;
  }
  btf_rig_params_t p;
  int rc = btf_rig_params_preset(&p, spec, err);
  path[0] = 0;
  return rc;
}

int btf_config_rig_phys_load(const char *spec, btf_cam_model_t *cam, btf_timing_t *tim,
                             char *where, size_t where_len, btf_error_t *err)
{
  char path[PATH_MAX];
  int rc = resolve(spec, path, sizeof path, err);
  if (rc) return rc;
  if (!path[0]) {
    *cam = btf_cam_model_default();
    *tim = btf_timing_default();
    if (where) snprintf(where, where_len, "built-in");
    return 0;
  }
  rc = btf_config_rig_phys_file(path, cam, tim, err);
  if (rc == 0 && where) snprintf(where, where_len, "%s", path);
  return rc;
}

int btf_config_rig_load(const char *spec, btf_rig_t *rig, char *where, size_t where_len,
                        btf_error_t *err)
{
  char path[PATH_MAX];
  btf_rig_params_t p;
  /* A preset name: no path characters can reach the filesystem beyond the
   * rigs directories. */
  int rc = resolve(spec, path, sizeof path, err);
  if (rc) return rc;
  if (!path[0]) {
    btf_rig_params_preset(&p, spec, NULL);
    if (where) snprintf(where, where_len, "built-in");
    return btf_rig_build(rig, &p, err);
  }
  rc = btf_config_rig_params_file(path, &p, err);
  if (rc) return rc;
  if (where) snprintf(where, where_len, "%s", path);
  return btf_rig_build(rig, &p, err);
}

int btf_config_rig_phys_for(const char *spec, const btf_rig_t *geom, btf_cam_model_t *cam,
                      btf_timing_t *tim, char *where, size_t where_len, btf_error_t *err)
{
  if (spec) {
    btf_rig_t r = {0};
    int rc = btf_config_rig_load(spec, &r, where, where_len, err);
    if (rc) return rc;
    if (!btf_rig_equal(&r, geom)) {
      rc = btf_error_set(err, BTF_EMISMATCH,
                         "rig %s (%d LEDs x %d cameras x %d rotations, %dx%d texels) is not the "
                         "geometry of the data (%d x %d x %d, %dx%d)",
                         spec, r.n_led, r.n_cam, r.n_rot, r.width, r.height, geom->n_led,
                         geom->n_cam, geom->n_rot, geom->width, geom->height);
      btf_rig_free(&r);
      return rc;
    }
    btf_rig_free(&r);
    return btf_config_rig_phys_load(spec, cam, tim, where, where_len, err);
  }
  if (!btf_config_rig_phys_load(geom->name, cam, tim, where, where_len, NULL)) return 0;
  *cam = btf_cam_model_default();
  *tim = btf_timing_default();
  if (where && where_len) snprintf(where, where_len, "built-in");
  return 0;
}
