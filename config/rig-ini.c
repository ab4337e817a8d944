/* rig-ini.c — rig description files, read with inih.
 * Every key is required to be known; missing keys keep the built-in value of
 * the preset named by `name` (or of `small` if the name is not a preset), so
 * a file may state only what differs. */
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
  btf_error_t *err;
  const char *path;
  int rc;
  int have_name;
} ctx_t;

static int parse_int(const char *v, int lo, int hi, int *out)
{
  char *end;
  errno = 0;
  long x = strtol(v, &end, 10);
  if (errno || end == v || *end || x < lo || x > hi) return -1;
  *out = (int)x;
  return 0;
}

static int parse_real(const char *v, double lo, double hi, double *out)
{
  char *end;
  errno = 0;
  double x = strtod(v, &end);
  if (errno || end == v || *end || !isfinite(x) || x < lo || x > hi) return -1;
  *out = x;
  return 0;
}

static int on_kv(void *user, const char *section, const char *key, const char *val)
{
  ctx_t *c = user;
  btf_rig_params_t *p = c->p;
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
    int bad = keys[i].i ? parse_int(val, (int)keys[i].lo, (int)keys[i].hi, keys[i].i)
                        : parse_real(val, keys[i].lo, keys[i].hi, keys[i].d);
    if (bad)
      c->rc = btf_error_set(c->err, BTF_EINVAL, "%s = '%s' is not a number in [%g, %g]",
                            key, val, keys[i].lo, keys[i].hi);
    return !bad;
  }
  c->rc = btf_error_set(c->err, BTF_EINVAL, "unknown key '%s' in [rig]", key);
  return 0;
}

int btf_config_rig_params_file(const char *path, btf_rig_params_t *p, btf_error_t *err)
{
  btf_rig_params_preset(p, "small", NULL);
  snprintf(p->name, sizeof p->name, "custom");
  ctx_t c = {p, err, path, 0, 0};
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
  return 0;
}

int btf_config_rig_load(const char *spec, btf_rig_t *rig, char *where, size_t where_len,
                        btf_error_t *err)
{
  char path[PATH_MAX];
  btf_rig_params_t p;
  int rc;
  if (!spec || !*spec) return btf_error_set(err, BTF_EINVAL, "empty rig name");
  if (strchr(spec, '/') || strstr(spec, ".ini")) {
    snprintf(path, sizeof path, "%s", spec);
    goto from_file;
  }
  /* A preset name: no path characters can reach the filesystem beyond the
   * rigs directories. */
  const char *dirs[2] = {getenv("BTF_RIG_DIR"), BTF_RIGS_DIR};
  for (int i = 0; i < 2; i++) {
    if (!dirs[i] || !*dirs[i]) continue;
    snprintf(path, sizeof path, "%s/%s.ini", dirs[i], spec);
    if (btf_path_exists(path)) goto from_file;
  }
  rc = btf_rig_params_preset(&p, spec, err);
  if (rc) return rc;
  if (where) snprintf(where, where_len, "built-in");
  return btf_rig_build(rig, &p, err);
from_file:
  rc = btf_config_rig_params_file(path, &p, err);
  if (rc) return rc;
  if (where) snprintf(where, where_len, "%s", path);
  return btf_rig_build(rig, &p, err);
}
