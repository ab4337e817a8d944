/* rig.c — rig geometry: presets, direction layout, sample-frame transforms,
 * JSON form and fingerprint.
 *
 * Invariants: every direction is a unit vector with z >= 0 in the rig
 * frame; rot_deg are the turntable angles at which the sample is measured.
 * LEDs are laid on `led_rings` rings of constant inclination, equally spaced
 * in inclination: the lowest ring sits at led_max_incl_deg (as core.h says)
 * and the top one half a spacing from the zenith, spacing =
 * led_max_incl_deg / (rings - 1/2); `small`'s 8 rings sit at 5.5, 16.4, ...,
 * 82 degrees. (Until the shadows of shallow leather grain needed grazing
 * light the lowest ring sat half a spacing inside, at 77 degrees.) Counts
 * are proportional to the ring's circumference (sin of the inclination) so
 * the hemisphere is covered evenly; ring azimuths are staggered by the
 * golden angle so no two rings line up with the camera arc. */
#include "core.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static const btf_rig_params_t presets[] = {
  {"tiny", 24, 3, 4, 8, 8, 8, 32, 3, 80.0, 0.0, 75.0, 90.0},
  {"small", 198, 11, 12, 16, 16, 32, 128, 8, 82.0, 0.0, 75.0, 30.0},
  {"paper", 198, 11, 12, 128, 128, 256, 1024, 8, 82.0, 0.0, 75.0, 30.0},
};

int btf_rig_params_preset(btf_rig_params_t *p, const char *name, btf_error_t *err)
{
  for (size_t i = 0; i < sizeof presets / sizeof presets[0]; i++)
    if (!strcmp(presets[i].name, name)) {
      *p = presets[i];
      return 0;
    }
  return btf_error_set(err, BTF_ENOTFOUND,
                       "unknown rig preset '%s' (known: tiny, small, paper)", name);
}

static void sph(double incl_deg, double az_deg, double *v)
{
  double t = incl_deg * M_PI / 180, p = az_deg * M_PI / 180;
  v[0] = sin(t) * cos(p);
  v[1] = sin(t) * sin(p);
  v[2] = cos(t);
}

int btf_rig_build(btf_rig_t *rig, const btf_rig_params_t *p, btf_error_t *err)
{
  memset(rig, 0, sizeof *rig);
  if (p->n_led < 1 || p->n_cam < 1 || p->n_rot < 1 || p->width < 1 || p->height < 1)
    return btf_error_set(err, BTF_EINVAL, "rig '%s': counts and sizes must be >= 1", p->name);
  if ((double)p->n_led * p->n_cam * p->n_rot > 1e8 || (double)p->width * p->height > 1e8)
    return btf_error_set(err, BTF_ERANGE, "rig '%s': sizes too large", p->name);
  if (p->led_max_incl_deg <= 0 || p->led_max_incl_deg >= 90 || p->cam_min_incl_deg < 0 ||
      p->cam_max_incl_deg >= 90 || p->cam_max_incl_deg < p->cam_min_incl_deg)
    return btf_error_set(err, BTF_EINVAL,
                         "rig '%s': inclinations must lie in [0, 90) degrees", p->name);
  snprintf(rig->name, sizeof rig->name, "%s", p->name);
  rig->n_led = p->n_led;
  rig->n_cam = p->n_cam;
  rig->n_rot = p->n_rot;
  rig->width = p->width;
  rig->height = p->height;
  rig->rank_c = p->rank_c;
  rig->dims_d = p->dims_d;
  rig->led_dir = calloc((size_t)p->n_led * 3, sizeof(double));
  rig->cam_dir = calloc((size_t)p->n_cam * 3, sizeof(double));
  rig->rot_deg = calloc((size_t)p->n_rot, sizeof(double));
  if (!rig->led_dir || !rig->cam_dir || !rig->rot_deg) {
    btf_rig_free(rig);
    return btf_error_set(err, BTF_ENOMEM, "rig: out of memory");
  }

  int rings = p->led_rings > 0 ? p->led_rings : (int)lround(sqrt(p->n_led / 3.0));
  if (rings < 1) rings = 1;
  if (rings > p->n_led) rings = p->n_led;
  /* Largest-remainder apportionment of n_led over rings by sin(inclination),
   * at least one LED per ring. */
  int *count = calloc(rings, sizeof(int));
  double *want = calloc(rings, sizeof(double));
  if (!count || !want) {
    free(count);
    free(want);
    btf_rig_free(rig);
    return btf_error_set(err, BTF_ENOMEM, "rig: out of memory");
  }
  double wsum = 0;
  for (int r = 0; r < rings; r++) {
    double incl = p->led_max_incl_deg * (r + 0.5) / (rings - 0.5);
    want[r] = sin(incl * M_PI / 180);
    wsum += want[r];
  }
  int left = p->n_led - rings;
  int given = 0;
  for (int r = 0; r < rings; r++) {
    want[r] = want[r] / wsum * left;
    count[r] = 1 + (int)floor(want[r]);
    given += count[r] - 1;
    want[r] -= floor(want[r]);
  }
  while (given < left) {
    int best = 0;
    for (int r = 1; r < rings; r++)
      if (want[r] > want[best]) best = r;
    count[best]++;
    want[best] = -1;
    given++;
  }
  int k = 0;
  const double golden = 137.50776405003785;
  for (int r = 0; r < rings; r++) {
    double incl = p->led_max_incl_deg * (r + 0.5) / (rings - 0.5);
    for (int j = 0; j < count[r]; j++, k++)
      sph(incl, fmod(golden * r + 360.0 * (j + 0.5) / count[r], 360.0), rig->led_dir + 3 * k);
  }
  free(count);
  free(want);

  for (int c = 0; c < p->n_cam; c++) {
    double incl = p->n_cam == 1 ? p->cam_min_incl_deg
                                : p->cam_min_incl_deg + (p->cam_max_incl_deg - p->cam_min_incl_deg) * c / (p->n_cam - 1);
    sph(incl, 0, rig->cam_dir + 3 * c);
  }
  for (int r = 0; r < p->n_rot; r++)
    rig->rot_deg[r] = p->rot_step_deg * r;
  return 0;
}

int btf_rig_preset(btf_rig_t *rig, const char *name, btf_error_t *err)
{
  btf_rig_params_t p;
  int rc = btf_rig_params_preset(&p, name, err);
  return rc ? rc : btf_rig_build(rig, &p, err);
}

void btf_rig_free(btf_rig_t *rig)
{
  if (!rig) return;
  free(rig->led_dir);
  free(rig->cam_dir);
  free(rig->rot_deg);
  rig->led_dir = rig->cam_dir = rig->rot_deg = NULL;
}

int btf_rig_copy(btf_rig_t *dst, const btf_rig_t *src)
{
  *dst = *src;
  dst->led_dir = malloc((size_t)src->n_led * 3 * sizeof(double));
  dst->cam_dir = malloc((size_t)src->n_cam * 3 * sizeof(double));
  dst->rot_deg = malloc((size_t)src->n_rot * sizeof(double));
  if (!dst->led_dir || !dst->cam_dir || !dst->rot_deg) {
    btf_rig_free(dst);
    return BTF_ENOMEM;
  }
  memcpy(dst->led_dir, src->led_dir, (size_t)src->n_led * 3 * sizeof(double));
  memcpy(dst->cam_dir, src->cam_dir, (size_t)src->n_cam * 3 * sizeof(double));
  memcpy(dst->rot_deg, src->rot_deg, (size_t)src->n_rot * sizeof(double));
  return 0;
}

static int vec_equal(const double *a, const double *b, int n)
{
  for (int i = 0; i < n; i++)
    if (fabs(a[i] - b[i]) > 1e-9) return 0;
  return 1;
}

int btf_rig_equal(const btf_rig_t *a, const btf_rig_t *b)
{
  return a->n_led == b->n_led && a->n_cam == b->n_cam && a->n_rot == b->n_rot &&
         a->width == b->width && a->height == b->height &&
         vec_equal(a->led_dir, b->led_dir, 3 * a->n_led) &&
         vec_equal(a->cam_dir, b->cam_dir, 3 * a->n_cam) &&
         vec_equal(a->rot_deg, b->rot_deg, a->n_rot);
}

/* The sample turned by phi about z sees a rig-frame vector v as R_z(-phi) v. */
static void to_sample(const btf_rig_t *r, int rot, const double *v, double *out)
{
  double phi = r->rot_deg[rot] * M_PI / 180, c = cos(phi), s = sin(phi);
  out[0] = c * v[0] + s * v[1];
  out[1] = -s * v[0] + c * v[1];
  out[2] = v[2];
}

double btf_rig_led_incl(const btf_rig_t *r, int led)
{
  return acos(fmax(-1.0, fmin(1.0, r->led_dir[3 * led + 2])));
}

void btf_rig_light_dir(const btf_rig_t *r, int rot, int led, double out[3])
{
  to_sample(r, rot, r->led_dir + 3 * led, out);
}

void btf_rig_view_dir(const btf_rig_t *r, int rot, int cam, double out[3])
{
  to_sample(r, rot, r->cam_dir + 3 * cam, out);
}

static uint64_t fnv(uint64_t h, const void *p, size_t n) { return btf_fnv1a(h, p, n); }

static uint64_t fnv_dirs(uint64_t h, const double *v, int n)
{
  for (int i = 0; i < n; i++) {
    long long q = llround(v[i] * 1e9);
    h = fnv(h, &q, sizeof q);
  }
  return h;
}

uint64_t btf_rig_fingerprint(const btf_rig_t *r)
{
  uint64_t h = 14695981039346656037ULL;
  int dims[5] = {r->n_led, r->n_cam, r->n_rot, r->width, r->height};
  h = fnv(h, dims, sizeof dims);
  h = fnv_dirs(h, r->led_dir, 3 * r->n_led);
  h = fnv_dirs(h, r->cam_dir, 3 * r->n_cam);
  return fnv_dirs(h, r->rot_deg, r->n_rot);
}

static json_t *dirs_json(const double *v, int n)
{
  json_t *a = json_array();
  for (int i = 0; i < n; i++)
    json_array_append_new(a, json_pack("[fff]", v[3 * i], v[3 * i + 1], v[3 * i + 2]));
  return a;
}

char *btf_rig_to_json(const btf_rig_t *r)
{
  json_t *rot = json_array();
  for (int i = 0; i < r->n_rot; i++)
    json_array_append_new(rot, json_real(r->rot_deg[i]));
  json_t *o = json_pack("{s:s,s:i,s:i,s:i,s:i,s:i,s:i,s:i,s:s,s:o,s:o,s:o}",
                        "name", r->name, "n_led", r->n_led, "n_cam", r->n_cam,
                        "n_rot", r->n_rot, "width", r->width, "height", r->height,
                        "rank_c", r->rank_c, "dims_d", r->dims_d,
                        "units", "directions: unit vectors, rig frame (z = sample normal); rotations: degrees",
                        "led_dir", dirs_json(r->led_dir, r->n_led),
                        "cam_dir", dirs_json(r->cam_dir, r->n_cam), "rot_deg", rot);
  if (!o) return NULL;
  char *s = json_dumps(o, JSON_COMPACT | JSON_REAL_PRECISION(17));
  json_decref(o);
  return s;
}

static int read_dirs(json_t *a, int n, double *out)
{
  if (!json_is_array(a) || (int)json_array_size(a) != n) return -1;
  for (int i = 0; i < n; i++) {
    json_t *e = json_array_get(a, i);
    if (!json_is_array(e) || json_array_size(e) != 3) return -1;
    double nn = 0;
    for (int k = 0; k < 3; k++) {
      json_t *x = json_array_get(e, k);
      if (!json_is_number(x)) return -1;
      out[3 * i + k] = json_number_value(x);
      nn += out[3 * i + k] * out[3 * i + k];
    }
    if (!(fabs(nn - 1) < 1e-6) || out[3 * i + 2] < -1e-9) return -1;
  }
  return 0;
}

int btf_rig_from_json(btf_rig_t *r, const char *text, btf_error_t *err)
{
  memset(r, 0, sizeof *r);
  json_error_t je;
  json_t *o = json_loads(text, 0, &je);
  if (!o)
    return btf_error_set(err, BTF_EFORMAT, "rig JSON: %s (line %d)", je.text, je.line);
  const char *name = "custom";
  json_t *led, *cam, *rot;
  int rc = BTF_EFORMAT;
  if (json_unpack_ex(o, &je, 0, "{s?s,s:i,s:i,s:i,s:i,s:i,s?i,s?i,s:o,s:o,s:o}", "name", &name,
                     "n_led", &r->n_led, "n_cam", &r->n_cam, "n_rot", &r->n_rot, "width",
                     &r->width, "height", &r->height, "rank_c", &r->rank_c, "dims_d",
                     &r->dims_d, "led_dir", &led, "cam_dir", &cam, "rot_deg", &rot)) {
    btf_error_set(err, rc, "rig JSON: %s", je.text);
    goto out;
  }
  if (r->n_led < 1 || r->n_cam < 1 || r->n_rot < 1 || r->width < 1 || r->height < 1 ||
      r->n_led > 100000 || r->n_cam > 10000 || r->n_rot > 10000 || r->width > 65536 ||
      r->height > 65536) {
    btf_error_set(err, rc, "rig JSON: counts or sizes out of range");
    goto out;
  }
  snprintf(r->name, sizeof r->name, "%s", name);
  r->led_dir = malloc((size_t)r->n_led * 3 * sizeof(double));
  r->cam_dir = malloc((size_t)r->n_cam * 3 * sizeof(double));
  r->rot_deg = malloc((size_t)r->n_rot * sizeof(double));
  if (!r->led_dir || !r->cam_dir || !r->rot_deg) {
    rc = btf_error_set(err, BTF_ENOMEM, "rig JSON: out of memory");
    goto out;
  }
  if (read_dirs(led, r->n_led, r->led_dir) || read_dirs(cam, r->n_cam, r->cam_dir)) {
    btf_error_set(err, rc, "rig JSON: led_dir/cam_dir must be n unit vectors [x,y,z] with z >= 0");
    goto out;
  }
  if (!json_is_array(rot) || (int)json_array_size(rot) != r->n_rot) {
    btf_error_set(err, rc, "rig JSON: rot_deg must hold n_rot numbers");
    goto out;
  }
  for (int i = 0; i < r->n_rot; i++) {
    json_t *x = json_array_get(rot, i);
    if (!json_is_number(x)) {
      btf_error_set(err, rc, "rig JSON: rot_deg must hold numbers");
      goto out;
    }
    r->rot_deg[i] = json_number_value(x);
  }
  rc = 0;
out:
  json_decref(o);
  if (rc) btf_rig_free(r);
  return rc;
}
