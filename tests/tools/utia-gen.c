/* utia-gen.c — a UTIA/Bonn image set as a measurement lab would hand it
 * over (issue 24, item 4): the importer's naming and formats, rendered from
 * a sim material at the set's own light and view directions, with the
 * flaws real captures have. For import-dirty.sh, which runs such sets
 * through btf import -> btf train -> btf project.
 *
 *   utia-gen OUT_DIR CLASS INDEX FLAWS SEED
 *   FLAWS: "none" or a comma list of
 *     black  a residual black-level offset per view, N(0, 0.02 x median):
 *            the dark entries of some views go negative
 *     noise  read noise N(0, 0.005 x median) on every entry
 *     sat    a saturated highlight band: every entry above the 99.7%
 *            quantile clipped there (a sensor's full well)
 *     shift  one view (tv40_pv90) misregistered by one texel in x
 *     dead   one view (tv20_pv180) from a dead camera: all zero
 *
 * The set: 13 views (θv 0; 20, 40, 60 at φv 0, 90, 180, 270), 31 lights (θl
 * 0; 15 .. 75 by 15 at φl 0 .. 300 by 60), 8 x 8 texels, HALF EXR with
 * zero-padded angle names (tv020_pv090/tl045_pl120_tv020_pv090.exr), PIZ. Also
 * writes OUT_DIR.truth.btf.d: the clean BTF on the importer's rig (views and
 * lights sorted by (θ, φ)), to score against. */
#include "core/core.h"
#include "core/exrio-private.h"
#include "sim/sim.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

static uint64_t rng;
#include "rng.h"

#define NV 13
#define NL 31
#define W 8
#define H 8

/* as the importer computes it (import-utia.c), so the rigs compare equal */
static void sph(double t_deg, double p_deg, double *v)
{
  double t = t_deg * M_PI / 180, p = p_deg * M_PI / 180;
  v[0] = sin(t) * cos(p);
  v[1] = sin(t) * sin(p);
  v[2] = cos(t);
}

static int cmp_f(const void *a, const void *b)
{
  float x = *(const float *)a, y = *(const float *)b;
  return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
  if (argc != 6) {
    fprintf(stderr, "usage: utia-gen OUT_DIR CLASS INDEX FLAWS SEED\n");
    return 2;
  }
  (void)nrand;
  const char *out = argv[1], *cls = argv[2], *flaws = argv[4];
  const int index = atoi(argv[3]);
  rng = strtoull(argv[5], NULL, 10) * 0x9e3779b97f4a7c15ull + 1;
  const int f_black = !!strstr(flaws, "black"), f_noise = !!strstr(flaws, "noise");
  const int f_sat = !!strstr(flaws, "sat"), f_shift = !!strstr(flaws, "shift");
  const int f_dead = !!strstr(flaws, "dead");
  double va[NV][2], la[NL][2];
  int nv = 0, nl = 0;
  va[nv][0] = 0, va[nv++][1] = 0;
  for (int t = 20; t <= 60; t += 20)
    for (int p = 0; p < 360; p += 90) va[nv][0] = t, va[nv++][1] = p;
  la[nl][0] = 0, la[nl++][1] = 0;
  for (int t = 15; t <= 75; t += 15)
    for (int p = 0; p < 360; p += 60) la[nl][0] = t, la[nl++][1] = p;
  /* already in (θ, φ) order: the importer's rig order */
  btf_rig_t rig = {0};
  snprintf(rig.name, sizeof rig.name, "imported");
  rig.n_led = NL, rig.n_cam = NV, rig.n_rot = 1, rig.width = W, rig.height = H;
  rig.rank_c = 8, rig.dims_d = 32;
  rig.led_dir = malloc(sizeof(double) * 3 * NL);
  rig.cam_dir = malloc(sizeof(double) * 3 * NV);
  rig.rot_deg = calloc(1, sizeof(double));
  for (int l = 0; l < NL; l++) sph(la[l][0], la[l][1], rig.led_dir + 3 * l);
  for (int v = 0; v < NV; v++) sph(va[v][0], va[v][1], rig.cam_dir + 3 * v);
  btf_error_t err = {0};
  btf_data_t b;
  if (btf_sim_render(&rig, cls, btf_sim_sample_seed(cls, 1, index), &b, &err)) {
    fprintf(stderr, "utia-gen: %s\n", err.msg);
    return 1;
  }
  char tpath[4096];
  snprintf(tpath, sizeof tpath, "%s.truth.btf.d", out);
  if (btf_store_save(tpath, &b, BTF_PIXEL_FLOAT, &err)) {
    fprintf(stderr, "utia-gen: %s\n", err.msg);
    return 1;
  }
  const size_t N = (size_t)b.n_lv * b.n_tx, per = (size_t)NL * b.n_tx;
  float *srt = malloc(sizeof(float) * N);
  memcpy(srt, b.m, sizeof(float) * N);
  qsort(srt, N, sizeof(float), cmp_f);
  const double med = srt[N / 2], sat = srt[(size_t)(0.997 * N)];
  free(srt);
  long n_neg = 0, n_sat = 0;
  for (int v = 0; v < NV; v++) {
    float *blk = b.m + (size_t)v * per;
    const double off = f_black ? 0.02 * med * nrand() : 0;
    if (f_shift && va[v][0] == 40 && va[v][1] == 90)
      for (int l = 0; l < NL; l++)
        for (int y = 0; y < H; y++)
          for (int x = W - 1; x > 0; x--)
            for (int c = 0; c < 3; c++) {
              float *row = blk + (size_t)l * b.n_tx + (size_t)y * W * 3;
              row[x * 3 + c] = row[(x - 1) * 3 + c];
            }
    for (size_t k = 0; k < per; k++) {
      double x = blk[k];
      if (f_sat && x > sat) x = sat, n_sat++;
      x += off;
      if (f_noise) x += 0.005 * med * nrand();
      if (f_dead && va[v][0] == 20 && va[v][1] == 180) x = 0;
      n_neg += x < 0;
      blk[k] = (float)x;
    }
  }
  if (mkdir(out, 0755) && errno != EEXIST) {
    perror(out);
    return 1;
  }
  uint16_t hb[3][W * H];
  for (int v = 0; v < NV; v++) {
    char vd[4096];
    snprintf(vd, sizeof vd, "%s/tv%03.0f_pv%03.0f", out, va[v][0], va[v][1]);
    if (mkdir(vd, 0755) && errno != EEXIST) {
      perror(vd);
      return 1;
    }
    for (int l = 0; l < NL; l++) {
      const float *img = b.m + ((size_t)v * NL + l) * b.n_tx;
      btf__exr_chan_t ch[3];
      for (int c = 0; c < 3; c++) {
        for (int p = 0; p < W * H; p++) hb[c][p] = btf__float_to_half(img[p * 3 + c]);
        snprintf(ch[c].name, sizeof ch[c].name, "%c", "RGB"[c]);
        ch[c].type = BTF__EXR_HALF;
        ch[c].base = (void *)hb[c];
        ch[c].pixel_stride = 2;
        ch[c].line_stride = W * 2;
      }
      /* PIZ (4): the reader must decode a compression, as a lab's files
       * have one. Not ZIP: the C core's ZIP/ZIPS encoder of Debian 12's
       * OpenEXR 3.1 writes a corrupt chunk when zlib's output is exactly
       * the raw size (upstream issue 2306, fixed in 3.4): 12 of these
       * sets' 403 images read back as garbage. */
      btf__exr_part_desc_t pd = {NULL, W, H, 4, 3, ch, 0, NULL};
      char path[8192];
      snprintf(path, sizeof path, "%s/tl%03.0f_pl%03.0f_tv%03.0f_pv%03.0f.exr", vd, la[l][0],
               la[l][1], va[v][0], va[v][1]);
      if (btf__exr_write_atomic(path, &pd, 1, &err)) {
        fprintf(stderr, "utia-gen: %s\n", err.msg);
        return 1;
      }
    }
  }
  printf("%ld negative, %ld saturated of %zu", n_neg, n_sat, N);
  if (f_noise) printf("; noise SD %.6g", 0.005 * med);
  printf("\n");
  btf_data_free(&b);
  btf_rig_free(&rig);
  return 0;
}
