/* cmd-render.c — `btf render`: one picture of a BTF under one light and
 * view, for people to look at.
 *
 * The image is row lv = (rot * n_cam + view) * n_led + light of B: for a
 * factorised result what btf_result_rows predicts (U[lv,:] V, or a log-model
 * result's expansion rule), for a stored
 * BTF the row itself, so a reconstruction and its ground truth render side
 * by side with the same --exposure. Tone mapping is core's one curve
 * (btf_tonemap_srgb8, the PSNR metric's); the default exposure is the
 * metric's rule applied to the picture itself, 1 / (4 median), so pass
 * --exposure explicitly when two pictures are to be compared. --scale K
 * repeats every texel K x K times (no filtering: texels stay visible).
 * A non-finite value draws black and is counted in the output line.
 */
#include "tools/btf-tool.h"

#include <getopt.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static void usage(FILE *f)
{
  fprintf(f,
          "usage: btf render PATH --light L --view V --out x.png [--rot R] [--exposure E]\n"
          "                  [--scale K]\n"
          "PATH is a factorised BTF (result.exr: U V is evaluated) or a stored BTF\n"
          "directory (ground truth). L: LED index, V: camera index, R: rotation index.\n"
          "Default exposure 1/(4 median) of the picture; pass the same --exposure to\n"
          "compare two pictures.\n");
}

int cmd_render(int argc, char **argv)
{
  const char *out = NULL;
  int light = -1, view = -1, rot = 0, scale = 1;
  double exposure = -1;
  static const struct option opts[] = {
      {"light", required_argument, 0, 'L'}, {"view", required_argument, 0, 'V'},
      {"rot", required_argument, 0, 'R'},   {"exposure", required_argument, 0, 'e'},
      {"scale", required_argument, 0, 'k'}, {"out", required_argument, 0, 'o'},
      {"help", no_argument, 0, 'h'},        {0, 0, 0, 0}};
  int ch;
  while ((ch = getopt_long(argc, argv, "L:V:R:e:k:o:h", opts, NULL)) != -1) {
    switch (ch) {
    case 'L':
      if (btf_opt_int("--light", optarg, 0, 1 << 20, &light)) return 2;
      break;
    case 'V':
      if (btf_opt_int("--view", optarg, 0, 1 << 20, &view)) return 2;
      break;
    case 'R':
      if (btf_opt_int("--rot", optarg, 0, 1 << 20, &rot)) return 2;
      break;
    case 'e':
      if (btf_opt_double("--exposure", optarg, 1e-30, 1e30, &exposure)) return 2;
      break;
    case 'k':
      if (btf_opt_int("--scale", optarg, 1, 64, &scale)) return 2;
      break;
    case 'o': out = optarg; break;
    case 'h': usage(stdout); return 0;
    default: return 2;
    }
  }
  if (optind != argc - 1 || !out || light < 0 || view < 0) {
    fprintf(stderr, "btf render: one PATH, --light, --view and --out are required\n");
    return 2;
  }
  const char *path = argv[optind];
  btf_error_t err = {0};
  btf_factor_t f = {0};
  btf_store_t *st = NULL;
  const btf_rig_t *rig;
  int is_store = 0, is_log = 0;
  btf_logresult_t lr = {0};
  char js[4096];
  snprintf(js, sizeof js, "%s/btf.json", path);
  if (btf_path_exists(js)) {
    if (btf_store_open(path, &st, &err)) {
      fprintf(stderr, "btf render: %s\n", err.msg);
      return 1;
    }
    rig = btf_store_rig(st);
    is_store = 1;
  } else {
    if (btf_factor_read(path, &f, &err)) {
      fprintf(stderr, "btf render: %s\n", err.msg);
      return 1;
    }
    if (!f.V) {
      fprintf(stderr, "btf render: %s is a bare basis (no coefficients): nothing to render\n",
              path);
      btf_factor_free(&f);
      return 1;
    }
    rig = &f.rig;
    is_log = btf_logresult_from_factor(&f, &lr, &err);
    if (is_log < 0) {
      fprintf(stderr, "btf render: %s: %s\n", path, err.msg);
      btf_factor_free(&f);
      return 1;
    }
  }
  int rc = 1;
  float *img = NULL, *blk = NULL;
  uint8_t *px = NULL, *big = NULL;
  if (light >= rig->n_led || view >= rig->n_cam || rot >= rig->n_rot) {
    fprintf(stderr, "btf render: --light %d / --view %d / --rot %d outside the rig's %d LEDs, %d "
                    "cameras, %d rotations\n",
            light, view, rot, rig->n_led, rig->n_cam, rig->n_rot);
    goto done;
  }
  int w = rig->width, h = rig->height, n_tx = btf_rig_n_tx(rig);
  img = malloc(sizeof(float) * n_tx);
  px = malloc((size_t)n_tx);
  big = malloc((size_t)n_tx * scale * scale);
  if (!img || !px || !big) {
    fprintf(stderr, "btf render: out of memory\n");
    goto done;
  }
  if (is_store) {
    blk = btf_alloc(sizeof(float) * (size_t)rig->n_led * n_tx);
    if (!blk || btf_store_read_view(st, rot, view, blk, &err)) {
      fprintf(stderr, "btf render: %s\n", blk ? err.msg : "out of memory");
      goto done;
    }
    memcpy(img, blk + (size_t)light * n_tx, sizeof(float) * n_tx);
  } else if (btf_result_rows(&f, is_log ? &lr : NULL, btf_rig_lv(rig, rot, view, light), 1, img,
                             &err)) {
    fprintf(stderr, "btf render: %s\n", err.msg);
    goto done;
  }
  int n_bad = 0;
  for (int j = 0; j < n_tx; j++) n_bad += !isfinite(img[j]);
  if (exposure < 0) {
    double med = btf_median_f(img, n_tx);
    exposure = med > 0 && isfinite(med) ? 1 / (4 * med) : 1;
  }
  btf_tonemap_srgb8(img, (size_t)w * h, exposure, px);
  int W = w * scale, H = h * scale;
  for (int y = 0; y < H; y++)
    for (int x = 0; x < W; x++)
      memcpy(big + ((size_t)y * W + x) * 3, px + ((size_t)(y / scale) * w + x / scale) * 3, 3);
  if (btf_png_write_rgb8(out, big, W, H, &err)) {
    fprintf(stderr, "btf render: %s\n", err.msg);
    goto done;
  }
  printf("%s: %s rot %d view %d light %d, %dx%d px, exposure %.6g%s\n", out,
         is_store ? "stored BTF" : "reconstruction", rot, view, light, W, H, exposure,
         n_bad ? " (non-finite texels drawn black)" : "");
  if (n_bad) fprintf(stderr, "btf render: %d non-finite values\n", n_bad);
  rc = 0;
done:
  free(img), free(px), free(big);
  btf_free(blk);
  if (st) btf_store_close(st, NULL);
  btf_factor_free(&f);
  btf_logresult_free(&lr);
  return rc;
}
