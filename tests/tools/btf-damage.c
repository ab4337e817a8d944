/* btf-damage.c — puts one of issue 24's damages into one view of a stored
 * BTF, for the tests that run measured-data flaws through the command line
 * (dirty-recon.sh). Also writes the truth to score against: the clean BTF
 * with that view NaN, so that a score (which skips and counts a non-finite
 * truth entry) is over the other views.
 *
 *   btf-damage IN.btf.d OUT.btf.d TRUTH.btf.d CASE ROT CAM SEED
 *   btf-damage --frame FRAME.exr CASE CAM SEED   (in place: camera CAM's image)
 *   CASE: none neg5 neg200 zero scale hot5 nan200 inf200
 * A BTF is radiance, so the sim refuses to render one with a negative or
 * non-finite entry: those damages reach a reconstruction as frames do, in
 * one camera's image of one step. Prints the number of entries changed. */
#include "core/core.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static uint64_t rng;
#include "rng.h"

/* CASE into v[0..per) of median med and maximum mx; returns the count */
static size_t damage(const char *cs, float *v, size_t per, double med, float mx)
{
  size_t put = 0;
  if (!strcmp(cs, "neg5")) {
    for (size_t k = 0; k < per; k++)
      if (urand() < 0.05) v[k] = (float)(-0.05 * med), put++;
  } else if (!strcmp(cs, "neg200")) {
    while (put < 200 && put < per) {
      size_t k = (size_t)(urand() * per);
      if (v[k] < 0) continue;
      v[k] = -(fabsf(v[k]) + 1);
      put++;
    }
  } else if (!strcmp(cs, "zero")) {
    memset(v, 0, sizeof(float) * per), put = per;
  } else if (!strcmp(cs, "scale")) {
    for (size_t k = 0; k < per; k++) v[k] *= 1e8f;
    put = per;
  } else if (!strcmp(cs, "hot5") || !strcmp(cs, "nan200") || !strcmp(cs, "inf200")) {
    /* n draws; the count is of distinct entries changed */
    const int hot = cs[0] == 'h', n = hot ? 5 : 200;
    const float val = hot ? 1e4f * mx : cs[0] == 'n' ? NAN : INFINITY;
    for (int q = 0; q < n; q++) {
      size_t k = (size_t)(urand() * per);
      if (isfinite(v[k]) && v[k] != val) put++;
      v[k] = val;
    }
  } else if (strcmp(cs, "none")) {
    return (size_t)-1;
  }
  return put;
}

static double median_of(const float *x, size_t n)
{
  float *c = malloc(sizeof(float) * n);
  size_t k = 0;
  for (size_t i = 0; c && i < n; i++)
    if (isfinite(x[i])) c[k++] = x[i];
  double m = c && k ? btf_median_inplace_f(c, k) : 0;
  free(c);
  return m;
}

static int frame_mode(int argc, char **argv)
{
  if (argc != 6) {
    fprintf(stderr, "usage: btf-damage --frame FRAME.exr CASE CAM SEED\n");
    return 2;
  }
  btf_error_t err = {0};
  btf_frame_t f = {0};
  if (btf_frame_read(argv[2], &f, &err)) {
    fprintf(stderr, "btf-damage: %s\n", err.msg);
    return 1;
  }
  const int cam = atoi(argv[4]);
  rng = strtoull(argv[5], NULL, 10) * 0x9e3779b97f4a7c15ull + 1;
  if (cam < 0 || cam >= f.n_cam) {
    fprintf(stderr, "btf-damage: no camera %d\n", cam);
    return 1;
  }
  const size_t per = (size_t)f.width * f.height * 3, all = per * f.n_cam;
  float mx = 0;
  for (size_t k = 0; k < all; k++) mx = f.radiance[k] > mx ? f.radiance[k] : mx;
  size_t put = damage(argv[3], f.radiance + cam * per, per, median_of(f.radiance, all), mx);
  if (put == (size_t)-1) {
    fprintf(stderr, "btf-damage: unknown case %s\n", argv[3]);
    return 2;
  }
  /* a black image merges as the HDR merge flags it: every entry dark */
  if (!strcmp(argv[3], "zero"))
    for (size_t k = 0; k < per; k++) f.flags[cam * per + k] |= BTF_HDR_DARK;
  if (btf_frame_write(argv[2], &f, &err)) {
    fprintf(stderr, "btf-damage: %s\n", err.msg);
    return 1;
  }
  btf_frame_free(&f);
  printf("%zu\n", put);
  return 0;
}

int main(int argc, char **argv)
{
  (void)nrand;
  if (argc > 1 && !strcmp(argv[1], "--frame")) return frame_mode(argc, argv);
  if (argc != 8) {
    fprintf(stderr, "usage: btf-damage IN OUT TRUTH CASE ROT CAM SEED\n");
    return 2;
  }
  btf_error_t err = {0};
  btf_data_t b;
  if (btf_store_load(argv[1], &b, &err)) {
    fprintf(stderr, "btf-damage: %s\n", err.msg);
    return 1;
  }
  const char *cs = argv[4];
  const int rot = atoi(argv[5]), cam = atoi(argv[6]);
  rng = strtoull(argv[7], NULL, 10) * 0x9e3779b97f4a7c15ull + 1;
  if (rot < 0 || rot >= b.rig.n_rot || cam < 0 || cam >= b.rig.n_cam) {
    fprintf(stderr, "btf-damage: no view r%02d_c%02d\n", rot, cam);
    return 1;
  }
  const size_t N = (size_t)b.n_lv * b.n_tx, per = (size_t)b.rig.n_led * b.n_tx;
  float mx = 0;
  for (size_t k = 0; k < N; k++) mx = b.m[k] > mx ? b.m[k] : mx;
  float *tmp = malloc(sizeof(float) * N);
  float *keep = malloc(sizeof(float) * per);
  if (!tmp || !keep) {
    fprintf(stderr, "btf-damage: out of memory\n");
    return 1;
  }
  const double med = btf_median_inplace_f(memcpy(tmp, b.m, sizeof(float) * N), N);
  free(tmp);
  float *v = btf_data_view(&b, rot, cam);
  memcpy(keep, v, sizeof(float) * per);
  size_t put = damage(cs, v, per, med, mx);
  int rc = 0;
  if (put == (size_t)-1) {
    fprintf(stderr, "btf-damage: unknown case %s\n", cs);
    rc = 2;
  }
  /* FLOAT pixels: a half would turn 1e8 x and 1e4 x max into Inf */
  if (!rc && btf_store_save(argv[2], &b, BTF_PIXEL_FLOAT, &err)) {
    fprintf(stderr, "btf-damage: %s\n", err.msg);
    rc = 1;
  }
  memcpy(v, keep, sizeof(float) * per);
  for (size_t k = 0; k < per; k++) v[k] = NAN;
  if (!rc && btf_store_save(argv[3], &b, BTF_PIXEL_FLOAT, &err)) {
    fprintf(stderr, "btf-damage: %s\n", err.msg);
    rc = 1;
  }
  if (!rc) printf("%zu\n", put);
  free(keep);
  btf_data_free(&b);
  return rc;
}
