/* test-import.c — UTIA/Bonn import: a small generated set (3 views x 5
 * lights, 4x3 pixels, value = f(view, light, x, y, ch)) with mixed angle
 * spellings, imported and loaded; every value must land at
 * lv = (0 * n_cam + view) * n_led + light, col = (y*4+x)*3+ch, with views
 * and lights sorted by (θ, φ). Mismatched light sets are refused. */
#include "check.h"
#include "core/core.h"
#include "core/exrio-private.h"
#include "util.h"

#include <stdint.h>

/* sorted by (θ, φ): the order the importer must produce */
static const double VIEW[3][2] = {{0, 0}, {15, 90}, {30.5, 0}};
static const char *VIEW_DIR[3] = {"tv000_pv000", "tv15_pv90", "tv30.5_pv0"};
static const char *VIEW_TAG[3] = {"tv000_pv000", "tv015_pv090", "tv30.5_pv000"}; /* as in file names */
static const double LIGHT[5][2] = {{0, 0}, {15, 0}, {15, 120}, {45, 240}, {75, 7.5}};
static const char *LIGHT_TAG[2][5] = {{"tl000_pl000", "tl015_pl000", "tl015_pl120", "tl045_pl240", "tl075_pl7.5"},
                                      {"tl0_pl0", "tl15_pl0", "tl15_pl120", "tl45_pl240", "tl75_pl7.50"}};

/* exact in half for view 0 (< 512, quarter steps) and in float elsewhere */
static float value(int v, int l, int x, int y, int ch)
{
  return (float)(v * 1000 + l * 100 + y * 10 + x) + 0.25f * ch;
}

static int write_image(const char *path, int v, int l, int type, int w, int h)
{
  float img[3][16 * 16];
  uint16_t hb[3][16 * 16];
  btf__exr_chan_t ch[4];
  for (int c = 0; c < 3; c++) {
    for (int y = 0; y < h; y++)
      for (int x = 0; x < w; x++) {
        img[c][y * w + x] = value(v, l, x, y, c);
        hb[c][y * w + x] = btf__float_to_half(img[c][y * w + x]);
      }
    snprintf(ch[c].name, sizeof ch[c].name, "%c", "RGB"[c]);
    ch[c].type = type;
    ch[c].base = type == BTF__EXR_HALF ? (void *)hb[c] : (void *)img[c];
    ch[c].pixel_stride = type == BTF__EXR_HALF ? 2 : 4;
    ch[c].line_stride = w * ch[c].pixel_stride;
  }
  ch[3] = ch[0]; /* an alpha channel the importer must ignore */
  snprintf(ch[3].name, sizeof ch[3].name, "A");
  btf__exr_part_desc_t p = {NULL, w, h, v == 2 ? 3 /* ZIP: any compression reads */ : 0, 4, ch, 0, NULL};
  btf_error_t e = {0};
  int rc = btf__exr_write_atomic(path, &p, 1, &e);
  if (rc) fprintf(stderr, "write_image: %s\n", e.msg);
  return rc;
}

/* Builds the set; skip_light >= 0 drops that light from view 2, extra adds
 * one unknown light to view 1. */
static char *make_set(const char *tmp, const char *name, int skip_light, int extra)
{
  char *src = tu_path(tmp, name);
  mkdir(src, 0777);
  for (int v = 2; v >= 0; v--) { /* creation order must not matter */
    char *vd = tu_path(src, VIEW_DIR[v]);
    mkdir(vd, 0777);
    for (int l = 4; l >= 0; l--) {
      if (v == 2 && l == skip_light) continue;
      char fn[256];
      snprintf(fn, sizeof fn, "%s/%s_%s.exr", vd, LIGHT_TAG[v == 1][l], VIEW_TAG[v]);
      CHECK(write_image(fn, v, l, v == 0 ? BTF__EXR_HALF : BTF__EXR_FLOAT, 4, 3) == 0);
    }
    if (extra && v == 1) {
      char fn[256];
      snprintf(fn, sizeof fn, "%s/tl60_pl60_%s.exr", vd, VIEW_TAG[v]);
      CHECK(write_image(fn, v, 0, BTF__EXR_FLOAT, 4, 3) == 0);
    }
    char *note = tu_path(vd, "notes.txt");
    FILE *f = fopen(note, "w");
    fputs("ignored\n", f);
    fclose(f);
    free(note);
    free(vd);
  }
  char *other = tu_path(src, "calibration");
  mkdir(other, 0777); /* not a view folder: ignored */
  free(other);
  return src;
}

static void sph(double t, double p, double *v)
{
  t *= M_PI / 180;
  p *= M_PI / 180;
  v[0] = sin(t) * cos(p);
  v[1] = sin(t) * sin(p);
  v[2] = cos(t);
}

int main(void)
{
  btf_error_t e = {0};
  char *tmp = tu_tmpdir("import");
  char *src = make_set(tmp, "utia", -1, 0);
  char *dst = tu_path(tmp, "imported.btf.d");
  CHECK_MSG(btf_import_utia(src, dst, BTF_PIXEL_FLOAT, &e) == 0, "%s", e.msg);
  btf_data_t b;
  CHECK_MSG(btf_store_load(dst, &b, &e) == 0, "%s", e.msg);
  if (b.m) {
    CHECK(!strcmp(b.rig.name, "imported"));
    CHECK(b.rig.n_rot == 1 && b.rig.rot_deg[0] == 0);
    CHECK(b.rig.n_cam == 3 && b.rig.n_led == 5 && b.rig.width == 4 && b.rig.height == 3);
    for (int v = 0; v < 3; v++) {
      double d[3];
      sph(VIEW[v][0], VIEW[v][1], d);
      for (int k = 0; k < 3; k++) CHECK_NEAR(b.rig.cam_dir[3 * v + k], d[k], 1e-12);
    }
    for (int l = 0; l < 5; l++) {
      double d[3];
      sph(LIGHT[l][0], LIGHT[l][1], d);
      for (int k = 0; k < 3; k++) CHECK_NEAR(b.rig.led_dir[3 * l + k], d[k], 1e-12);
    }
    int bad = 0;
    for (int v = 0; v < 3; v++)
      for (int l = 0; l < 5; l++)
        for (int y = 0; y < 3; y++)
          for (int x = 0; x < 4; x++)
            for (int ch = 0; ch < 3; ch++) {
              int lv = (0 * 3 + v) * 5 + l, col = (y * 4 + x) * 3 + ch;
              float got = b.m[(size_t)lv * b.n_tx + col];
              if (got != value(v, l, x, y, ch)) {
                if (bad++ < 5)
                  fprintf(stderr, "view %d light %d (%d,%d) ch %d: %g, want %g\n", v, l, x, y, ch,
                          got, value(v, l, x, y, ch));
              }
            }
    CHECK_MSG(bad == 0, "%d imported values misplaced", bad);
    CHECK(b.provenance_json && strstr(b.provenance_json, "\"importer\":\"utia\""));
    CHECK(b.provenance_json && strstr(b.provenance_json, "[30.5,0.0]"));
    CHECK(b.provenance_json && strstr(b.provenance_json, "[75.0,7.5]"));
    btf_data_free(&b);
  }

  /* HALF destination: view 0 is exact in half, the others round */
  char *dst2 = tu_path(tmp, "half.btf.d");
  CHECK_MSG(btf_import_utia(src, dst2, BTF_PIXEL_HALF, &e) == 0, "%s", e.msg);
  CHECK(btf_store_load(dst2, &b, &e) == 0);
  if (b.m) {
    CHECK(b.m[(size_t)(0 * 5 + 4) * b.n_tx + (2 * 4 + 3) * 3 + 2] == value(0, 4, 3, 2, 2));
    CHECK(b.m[(size_t)(2 * 5 + 4) * b.n_tx + (2 * 4 + 3) * 3 + 2] == tu_half_round(value(2, 4, 3, 2, 2)));
    CHECK(tu_half_round(value(2, 4, 3, 2, 2)) != value(2, 4, 3, 2, 2)); /* the test can tell */
    btf_data_free(&b);
  }

  /* light sets that differ between views are refused, naming the view */
  char *dst3 = tu_path(tmp, "bad.btf.d");
  char *src2 = make_set(tmp, "utia-missing", 3, 0);
  e.msg[0] = 0;
  CHECK(btf_import_utia(src2, dst3, BTF_PIXEL_FLOAT, &e) == BTF_EMISMATCH);
  CHECK_MSG(strstr(e.msg, "tv30.5_pv0") && strstr(e.msg, "lacks"), "%s", e.msg);
  char *json3 = tu_path(dst3, "btf.json");
  CHECK(tu_file_size(json3) < 0);
  char *src3 = make_set(tmp, "utia-extra", -1, 1);
  CHECK(btf_import_utia(src3, dst3, BTF_PIXEL_FLOAT, &e) == BTF_EMISMATCH);
  CHECK_MSG(strstr(e.msg, "tv15_pv90") && strstr(e.msg, "tl60_pl60"), "%s", e.msg);

  /* a wrongly named image, an image of another size, an empty source */
  char *odd = tu_path(src3, "tv15_pv90/tl60_pl60_tv015_pv090.exr");
  char *odd2 = tu_path(src3, "tv15_pv90/light7.exr");
  rename(odd, odd2);
  CHECK(btf_import_utia(src3, dst3, BTF_PIXEL_FLOAT, &e) == BTF_EFORMAT && strstr(e.msg, "light7"));
  unlink(odd2);
  CHECK_MSG(btf_import_utia(src3, dst3, BTF_PIXEL_FLOAT, &e) == 0, "%s", e.msg);
  char *big = tu_path(src3, "tv30.5_pv0/tl015_pl000_tv30.5_pv000.exr");
  CHECK(write_image(big, 2, 1, BTF__EXR_FLOAT, 5, 3) == 0);
  CHECK(btf_import_utia(src3, dst3, BTF_PIXEL_FLOAT, &e) == BTF_EMISMATCH && strstr(e.msg, "5x3"));
  char *empty = tu_path(tmp, "empty");
  mkdir(empty, 0777);
  CHECK(btf_import_utia(empty, dst3, BTF_PIXEL_FLOAT, &e) == BTF_ENOTFOUND);
  char *none = tu_path(tmp, "no-such-dir");
  CHECK(btf_import_utia(none, dst3, BTF_PIXEL_FLOAT, &e) == BTF_ENOTFOUND);

  tu_rm_rf(tmp);
  free(tmp);
  free(src);
  free(src2);
  free(src3);
  free(dst);
  free(dst2);
  free(dst3);
  free(json3);
  free(odd);
  free(odd2);
  free(big);
  free(empty);
  free(none);
  return check_result("import");
}
