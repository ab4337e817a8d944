/* import-utia.c — import a BTF in the UTIA/Bonn layout into a stored BTF.
 *
 * Model: src/tv{θv}_pv{φv}/tl{θl}_pl{φl}_tv{θv}_pv{φv}.exr, one RGB image
 * per (view, light) direction pair. Angles are degrees, written as integers
 * or decimals with or without zero padding ("tv015_pv000", "tv15_pv0",
 * "tl7.5_pl30"): θ is the inclination from the zenith (0..90), φ the azimuth.
 * A direction is (sinθ cosφ, sinθ sinφ, cosθ).
 *
 * The result is an "imported" rig: one rotation at 0°, one camera per view
 * folder, one LED per light direction, both sorted by (θ, φ). Each view
 * folder must hold the same set of light directions (compared as numbers, so
 * "tl15" and "tl015" are the same light); each image must be a scanline EXR
 * of one size with channels R, G, B (HALF or FLOAT; other channels are
 * ignored). Folders and files that do not look like view folders or images
 * are skipped; an .exr file whose name does not parse, or whose tv/pv differ
 * from its folder's, is an error rather than a silently dropped sample.
 *
 * Streams: one view block (n_led x width x height x 3 floats) in memory.
 */
#include "exrio-private.h"

#include <dirent.h>
#include <errno.h>
#include <jansson.h>
#include <limits.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

typedef struct {
  double t, p;  /* θ, φ in degrees */
  char *name;   /* folder or file name */
} btf_utia_dir_t;

typedef struct {
  btf_utia_dir_t *v;
  int n, cap;
} btf_utia_list_t;

/* A number: digits, optionally '.' and digits. Returns characters used, 0 if none. */
static int parse_num(const char *s, double *out)
{
  int k = 0;
  while (s[k] >= '0' && s[k] <= '9') k++;
  if (!k) return 0;
  if (s[k] == '.' && s[k + 1] >= '0' && s[k + 1] <= '9') {
    k++;
    while (s[k] >= '0' && s[k] <= '9') k++;
  }
  char buf[64];
  if (k >= (int)sizeof buf) return 0;
  memcpy(buf, s, k);
  buf[k] = 0;
  *out = strtod(buf, NULL);
  return k;
}

/* Matches `pfx` then a number; advances *s. */
static int take(const char **s, const char *pfx, double *v)
{
  size_t n = strlen(pfx);
  if (strncmp(*s, pfx, n)) return 0;
  int k = parse_num(*s + n, v);
  if (!k) return 0;
  *s += n + k;
  return 1;
}

static int parse_view_name(const char *s, double *tv, double *pv)
{
  return take(&s, "tv", tv) && take(&s, "_pv", pv) && !*s;
}

static int parse_light_name(const char *s, double *tl, double *pl, double *tv, double *pv)
{
  return take(&s, "tl", tl) && take(&s, "_pl", pl) && take(&s, "_tv", tv) &&
         take(&s, "_pv", pv) && !strcmp(s, ".exr");
}

static int same_angle(double a, double b) { return fabs(a - b) < 1e-6; }

static int cmp_dir(const void *a, const void *b)
{
  const btf_utia_dir_t *x = a, *y = b;
  if (!same_angle(x->t, y->t)) return x->t < y->t ? -1 : 1;
  if (!same_angle(x->p, y->p)) return x->p < y->p ? -1 : 1;
  return 0;
}

static int list_push(btf_utia_list_t *l, double t, double p, const char *name)
{
  if (l->n == l->cap) {
    int cap = l->cap ? 2 * l->cap : 64;
    btf_utia_dir_t *v = realloc(l->v, sizeof *v * cap);
    if (!v) return BTF_ENOMEM;
    l->v = v;
    l->cap = cap;
  }
  if (!(l->v[l->n].name = strdup(name))) return BTF_ENOMEM;
  l->v[l->n].t = t;
  l->v[l->n].p = p;
  l->n++;
  return 0;
}

static void list_free(btf_utia_list_t *l)
{
  for (int i = 0; i < l->n; i++) free(l->v[i].name);
  free(l->v);
  memset(l, 0, sizeof *l);
}

static int check_angles(const char *where, const btf_utia_dir_t *d, btf_error_t *err)
{
  if (!(d->t >= 0 && d->t <= 90) || !(d->p >= 0 && d->p <= 360))
    return btf_error_set(err, BTF_EFORMAT,
                         "UTIA import: %s/%s: inclination must be 0..90 and azimuth 0..360 degrees",
                         where, d->name);
  return 0;
}

/* Sorts and refuses two entries with the same direction. */
static int sort_unique(btf_utia_list_t *l, const char *where, btf_error_t *err)
{
  qsort(l->v, l->n, sizeof *l->v, cmp_dir);
  for (int i = 1; i < l->n; i++)
    if (!cmp_dir(&l->v[i - 1], &l->v[i]))
      return btf_error_set(err, BTF_EFORMAT,
                           "UTIA import: %s: %s and %s name the same direction", where,
                           l->v[i - 1].name, l->v[i].name);
  return 0;
}

static int list_views(const char *src, btf_utia_list_t *views, btf_error_t *err)
{
  DIR *d = opendir(src);
  if (!d) return btf_error_set(err, BTF_ENOTFOUND, "UTIA import: cannot open %s: %s", src,
                               strerror(errno));
  struct dirent *e;
  int rc = 0;
  while (!rc && (e = readdir(d))) {
    double t, p;
    char path[PATH_MAX];
    struct stat st;
    if (!parse_view_name(e->d_name, &t, &p)) continue;
    if (snprintf(path, sizeof path, "%s/%s", src, e->d_name) >= (int)sizeof path) continue;
    if (stat(path, &st) || !S_ISDIR(st.st_mode)) continue;
    if (list_push(views, t, p, e->d_name)) rc = btf_error_set(err, BTF_ENOMEM, "out of memory");
    else rc = check_angles(src, &views->v[views->n - 1], err);
  }
  closedir(d);
  if (!rc && !views->n)
    rc = btf_error_set(err, BTF_ENOTFOUND,
                       "UTIA import: %s holds no view folders named tv{θ}_pv{φ}", src);
  return rc ? rc : sort_unique(views, src, err);
}

static int list_lights(const char *src, const btf_utia_dir_t *view, btf_utia_list_t *lights,
                       btf_error_t *err)
{
  char dpath[PATH_MAX];
  snprintf(dpath, sizeof dpath, "%s/%s", src, view->name);
  DIR *d = opendir(dpath);
  if (!d) return btf_error_set(err, BTF_EIO, "UTIA import: cannot open %s: %s", dpath,
                               strerror(errno));
  struct dirent *e;
  int rc = 0;
  while (!rc && (e = readdir(d))) {
    size_t n = strlen(e->d_name);
    if (n < 4 || strcmp(e->d_name + n - 4, ".exr")) continue;
    double tl, pl, tv, pv;
    if (!parse_light_name(e->d_name, &tl, &pl, &tv, &pv)) {
      rc = btf_error_set(err, BTF_EFORMAT,
                         "UTIA import: %s/%s: name is not tl{θ}_pl{φ}_tv{θ}_pv{φ}.exr", view->name,
                         e->d_name);
      break;
    }
    if (!same_angle(tv, view->t) || !same_angle(pv, view->p)) {
      rc = btf_error_set(err, BTF_EFORMAT, "UTIA import: %s/%s: view angles differ from the folder's",
                         view->name, e->d_name);
      break;
    }
    if (list_push(lights, tl, pl, e->d_name)) rc = btf_error_set(err, BTF_ENOMEM, "out of memory");
    else rc = check_angles(view->name, &lights->v[lights->n - 1], err);
  }
  closedir(d);
  if (!rc && !lights->n)
    rc = btf_error_set(err, BTF_EFORMAT, "UTIA import: view folder %s holds no images", view->name);
  return rc ? rc : sort_unique(lights, view->name, err);
}

/* The light set of view `v` must equal the reference set (first view). */
static int same_lights(const btf_utia_list_t *ref, const char *ref_view, const btf_utia_list_t *l,
                       const char *view, btf_error_t *err)
{
  int i = 0, j = 0;
  while (i < ref->n || j < l->n) {
    int c = i >= ref->n ? 1 : j >= l->n ? -1 : cmp_dir(&ref->v[i], &l->v[j]);
    if (c < 0)
      return btf_error_set(err, BTF_EMISMATCH,
                           "UTIA import: view %s lacks light (θ %g, φ %g) that view %s has (%s); "
                           "every view must hold the same light directions",
                           view, ref->v[i].t, ref->v[i].p, ref_view, ref->v[i].name);
    if (c > 0)
      return btf_error_set(err, BTF_EMISMATCH,
                           "UTIA import: view %s has light %s (θ %g, φ %g) that view %s lacks; "
                           "every view must hold the same light directions",
                           view, l->v[j].name, l->v[j].t, l->v[j].p, ref_view);
    i++;
    j++;
  }
  return 0;
}

static void sph(double t_deg, double p_deg, double *v)
{
  double t = t_deg * M_PI / 180, p = p_deg * M_PI / 180;
  v[0] = sin(t) * cos(p);
  v[1] = sin(t) * sin(p);
  v[2] = cos(t);
}

static json_t *angle_list(const btf_utia_list_t *l)
{
  json_t *a = json_array();
  for (int i = 0; a && i < l->n; i++)
    json_array_append_new(a, json_pack("[ff]", l->v[i].t, l->v[i].p));
  return a;
}

static int image_size(const char *path, int *w, int *h, btf_error_t *err)
{
  btf__exr_in_t *f;
  int rc = btf__exr_open(path, &f, err);
  if (rc) return rc;
  rc = btf__exr_part_info(f, 0, w, h, err);
  btf__exr_close(f);
  return rc;
}

/* Reads R, G, B of one image into row `led` of a view block. */
static int read_image(const char *path, const btf_rig_t *rig, float *block, int led,
                      btf_error_t *err)
{
  btf__exr_in_t *f;
  int rc = btf__exr_open(path, &f, err), w, h;
  if (rc) return rc;
  if ((rc = btf__exr_part_info(f, 0, &w, &h, err))) goto out;
  if (w != rig->width || h != rig->height) {
    rc = btf_error_set(err, BTF_EMISMATCH, "UTIA import: %s is %dx%d, the first image is %dx%d",
                       path, w, h, rig->width, rig->height);
    goto out;
  }
  int n_tx = btf_rig_n_tx(rig);
  btf__exr_chan_t ch[3];
  for (int c = 0; c < 3; c++) {
    snprintf(ch[c].name, sizeof ch[c].name, "%c", "RGB"[c]);
    ch[c].type = BTF__EXR_FLOAT;
    ch[c].base = block + (size_t)led * n_tx + c;
    ch[c].pixel_stride = 3 * sizeof(float);
    ch[c].line_stride = (int64_t)rig->width * 3 * sizeof(float);
  }
  rc = btf__exr_read_part(f, 0, ch, 3, err);
out:
  btf__exr_close(f);
  return rc;
}

int btf_import_utia(const char *src, const char *dst, int pixel, btf_error_t *err)
{
  if (!src || !dst) return btf_error_set(err, BTF_EINVAL, "UTIA import: no source or destination");
  btf_utia_list_t views = {0}, ref = {0}, lights = {0};
  btf_rig_t rig = {0};
  btf_store_t *store = NULL;
  float *block = NULL;
  char *prov_text = NULL;
  json_t *prov = NULL;
  int rc;
  if ((rc = list_views(src, &views, err))) goto out;
  if ((rc = list_lights(src, &views.v[0], &ref, err))) goto out;
  for (int v = 1; v < views.n; v++) {
    list_free(&lights);
    if ((rc = list_lights(src, &views.v[v], &lights, err)) ||
        (rc = same_lights(&ref, views.v[0].name, &lights, views.v[v].name, err)))
      goto out;
  }
  char path[PATH_MAX];
  snprintf(path, sizeof path, "%s/%s/%s", src, views.v[0].name, ref.v[0].name);
  int w, h;
  if ((rc = image_size(path, &w, &h, err))) goto out;

  snprintf(rig.name, sizeof rig.name, "imported");
  rig.n_led = ref.n;
  rig.n_cam = views.n;
  rig.n_rot = 1;
  rig.width = w;
  rig.height = h;
  rig.led_dir = malloc(sizeof(double) * 3 * rig.n_led);
  rig.cam_dir = malloc(sizeof(double) * 3 * rig.n_cam);
  rig.rot_deg = calloc(1, sizeof(double));
  block = btf_alloc((size_t)rig.n_led * btf_rig_n_tx(&rig) * sizeof(float));
  if (!rig.led_dir || !rig.cam_dir || !rig.rot_deg || !block) {
    rc = btf_error_set(err, BTF_ENOMEM, "UTIA import: out of memory (%d lights, %dx%d)", ref.n, w, h);
    goto out;
  }
  for (int l = 0; l < ref.n; l++) sph(ref.v[l].t, ref.v[l].p, rig.led_dir + 3 * l);
  for (int c = 0; c < views.n; c++) sph(views.v[c].t, views.v[c].p, rig.cam_dir + 3 * c);

  prov = json_pack("{s:s,s:s,s:s,s:s,s:o,s:o}", "importer", "utia", "source", src, "layout",
                   "tv{tv}_pv{pv}/tl{tl}_pl{pl}_tv{tv}_pv{pv}.exr", "angles",
                   "[inclination from zenith, azimuth] in degrees; cam c = views[c], led l = lights[l]",
                   "views", angle_list(&views), "lights", angle_list(&ref));
  if (!prov || !(prov_text = json_dumps(prov, JSON_COMPACT | JSON_REAL_PRECISION(17)))) {
    rc = btf_error_set(err, BTF_ENOMEM, "UTIA import: out of memory");
    goto out;
  }
  if ((rc = btf_store_create(dst, &rig, pixel, NULL, prov_text, &store, err))) goto out;
  BTF_INFO("import", "UTIA %s: %d views x %d lights, %dx%d texels -> %s", src, views.n, ref.n, w,
           h, dst);
  btf_progress_t pr;
  btf_progress_begin(&pr, "import", (double)views.n * ref.n);
  for (int c = 0; c < views.n && !rc; c++) {
    /* file names of this view: the same lights (checked above), sorted the
     * same way, but spelt with this view's tv/pv */
    list_free(&lights);
    if ((rc = list_lights(src, &views.v[c], &lights, err))) break;
    for (int l = 0; l < ref.n && !rc; l++) {
      char fname[PATH_MAX];
      snprintf(fname, sizeof fname, "%s/%s/%s", src, views.v[c].name, lights.v[l].name);
      rc = read_image(fname, &rig, block, l, err);
      btf_progress_update(&pr, (double)c * ref.n + l + 1);
    }
    if (!rc) rc = btf_store_write_view(store, 0, c, block, err);
  }
  btf_progress_end(&pr);
  if (!rc) {
    rc = btf_store_close(store, err);
    store = NULL;
  }
out:
  if (store) btf_store_discard(store);
  json_decref(prov);
  free(prov_text);
  btf_free(block);
  btf_rig_free(&rig);
  list_free(&views);
  list_free(&ref);
  list_free(&lights);
  return rc;
}
