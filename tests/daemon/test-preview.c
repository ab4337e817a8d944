/* test-preview.c — preview.png's labelled grid (daemon/preview.c).
 *
 * The LEDs: on the tiny and small domes, against a brute-force reading of
 * the rule (one LED per ring, as many as there are rings up to 4: the
 * highest first, the lowest last, the others nearest a third and two
 * thirds of the way down among the rings not taken). The picture: read back
 * with libpng's reader, its size equals the layout worked out by hand (8 x 8
 * texels scale by 16 to 128 px; 2 cells: 2 x 128 + 3 x 8 = 280 wide, 44 +
 * 18 + 128 + 8 = 198 high); a constant cell of value v is tone-mapped at
 * exposure 1 / (4 v) to y = 0.25, byte 123 (test-image's hand value), in
 * every pixel of the cell, whatever v; the title band holds drawn text (dark
 * pixels) and the gap between cells stays white. Bad arguments and an
 * unwritable path fail without leaving a file. */
#include "check.h"
#include "daemon/preview.h"

#include <math.h>
#include <png.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static void test_leds(const char *preset)
{
  btf_rig_t g;
  btf_error_t err;
  CHECK(btf_rig_preset(&g, preset, &err) == 0);
  int leds[BTFD_PREVIEW_MAX];
  int n = btfd_preview_leds(&g, leds, BTFD_PREVIEW_MAX);
  const double tol = BTF_RIG_RING_TOL_DEG * M_PI / 180;
  /* rings: distinct inclinations (tiny has 3, small more than 4) */
  int rings = 0;
  for (int l = 0; l < g.n_led; l++) {
    int seen = 0;
    for (int m = 0; m < l; m++) seen |= fabs(btf_rig_led_incl(&g, m) - btf_rig_led_incl(&g, l)) <= tol;
    rings += !seen;
  }
  CHECK_MSG(n == (rings < 4 ? rings : 4), "%s: %d LEDs of %d rings", preset, n, rings);
  double lo = INFINITY, hi = -INFINITY;
  int ilo = -1, ihi = -1;
  for (int l = 0; l < g.n_led; l++) {
    double z = btf_rig_led_incl(&g, l);
    if (z < lo) lo = z, ilo = l;
    if (z > hi) hi = z, ihi = l;
  }
  CHECK_MSG(leds[0] == ilo, "%s: first LED %d, the highest is %d", preset, leds[0], ilo);
  CHECK_MSG(fabs(btf_rig_led_incl(&g, leds[n - 1]) - hi) < 1e-12, "%s: last LED %d", preset,
            leds[n - 1]);
  (void)ihi;
  for (int a = 0; a < n; a++)
    for (int b = a + 1; b < n; b++)
      CHECK(fabs(btf_rig_led_incl(&g, leds[a]) - btf_rig_led_incl(&g, leds[b])) > tol);
  const int m4 = rings < 4 ? rings : 4;
  for (int q = 1; q < n - 1 && n == 4; q++) {
    double want = lo + (hi - lo) * q / (m4 - 1), got = fabs(btf_rig_led_incl(&g, leds[q]) - want);
    for (int l = 0; l < g.n_led; l++) {
      int used = 0;
      for (int k = 0; k < q; k++) used |= fabs(btf_rig_led_incl(&g, leds[k]) - btf_rig_led_incl(&g, l)) <= tol;
      if (!used) CHECK(got <= fabs(btf_rig_led_incl(&g, l) - want) + 1e-12);
    }
  }
  CHECK(btfd_preview_leds(&g, leds, 0) == 0);
  CHECK(btfd_preview_leds(&g, leds, 1) == 1 && leds[0] == ilo);
  btf_rig_free(&g);
}

int main(void)
{
  test_leds("tiny");
  test_leds("small");
  const int w = 8, h = 8, n = 2;
  float *a = malloc(sizeof(float) * w * h * 3), *b = malloc(sizeof(float) * w * h * 3);
  for (int i = 0; i < w * h * 3; i++) a[i] = 0.37f, b[i] = 2e-6f;
  const float *img[2] = {a, b};
  const char *lab[2] = {"LED 0, 0 deg", "LED 9, 80 deg"};
  char dir[] = "/tmp/test-preview.XXXXXX", path[128];
  CHECK(mkdtemp(dir) != NULL);
  snprintf(path, sizeof path, "%s/preview.png", dir);
  btf_error_t err = {0};
  CHECK_MSG(btfd_preview_write(path, w, h, n, img, lab, "scan 3: step 2 of 9", "no estimate yet",
                               &err) == 0,
            "%s", err.msg);
  int f, W, H;
  btfd_preview_size(w, h, n, &f, &W, &H);
  CHECK(f == 16 && W == 280 && H == 198);
  png_image pi;
  memset(&pi, 0, sizeof pi);
  pi.version = PNG_IMAGE_VERSION;
  CHECK(png_image_begin_read_from_file(&pi, path));
  pi.format = PNG_FORMAT_RGB;
  CHECK(pi.width == 280 && pi.height == 198);
  uint8_t *px = malloc((size_t)280 * 198 * 3);
  CHECK(png_image_finish_read(&pi, NULL, px, 280 * 3, NULL));
  png_image_free(&pi);
  /* cells: x 8..135 and 144..271, y 62..189 */
  long off = 0, dark_title = 0, gap_white = 1;
  for (int c = 0; c < 2; c++)
    for (int y = 62; y < 190; y++)
      for (int x = 8 + 136 * c; x < 136 + 136 * c; x++)
        for (int k = 0; k < 3; k++) off += px[((size_t)y * 280 + x) * 3 + k] != 123;
  CHECK_MSG(off == 0, "%ld cell bytes are not 123", off);
  for (int y = 0; y < 40; y++)
    for (int x = 0; x < 280; x++) dark_title += px[((size_t)y * 280 + x) * 3] < 128;
  CHECK_MSG(dark_title > 20, "the title band has %ld dark pixels: no text drawn", dark_title);
  for (int y = 62; y < 190; y++)
    for (int x = 136; x < 144; x++) gap_white &= px[((size_t)y * 280 + x) * 3] == 255;
  CHECK(gap_white);
  free(px);
  CHECK(btfd_preview_write(path, w, h, 0, img, lab, NULL, NULL, &err) == BTF_EINVAL);
  CHECK(btfd_preview_write(path, w, h, BTFD_PREVIEW_MAX + 1, img, lab, NULL, NULL, &err) ==
        BTF_EINVAL);
  char bad[160];
  snprintf(bad, sizeof bad, "%s/no-such-dir/preview.png", dir);
  CHECK(btfd_preview_write(bad, w, h, n, img, lab, NULL, NULL, &err) != 0);
  CHECK(access(bad, F_OK) != 0);
  unlink(path);
  rmdir(dir);
  free(a), free(b);
  return check_result("preview");
}
