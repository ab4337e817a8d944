/* test-image.c — tone mapping and PNG files (core/image.c).
 *
 * Tone map: bytes at points whose value was computed by hand beforehand
 * (y = 1: t = 0.5^(1/2.2) = 0.72974, 255 t = 186.08 -> 186; y = 0.01 ->
 * 31.30 -> 31; y = 0.25 -> 122.69 -> 123; y = 4 -> 230.40 -> 230; y = 100
 * -> 253.85 -> 254; y = 3 -> 223.74 -> 224), exposure scaling (v = 3 at exposure 1/3 is y = 1),
 * zero, negative, NaN, +-Inf and huge input, a bad exposure. PNG: written,
 * read back with libpng's simplified reader independently of the writer,
 * the bytes and size equal; no temporary left; an unwritable path fails
 * cleanly. Heat map: colours worked out by hand from the ramp's stops
 * (rel 0.01 is a third of the way from blue (40, 60, 200) to red (210, 40,
 * 40): (96.7, 53.3, 146.7); rel 0.1 two thirds from red to yellow (250,
 * 210, 40): (236.7, 153.3, 40)), its clamps, NaN, and the error map's
 * floor at 1e-3 x the truth's median. */
#include "check.h"
#include "core/core.h"
#include "util.h"

#include <png.h>

static int px_is(const uint8_t *p, int r, int g, int b) { return p[0] == r && p[1] == g && p[2] == b; }

static void test_heat(void)
{
  uint8_t p[3];
  btf_heat_rgb8(1e-3, p);
  CHECK(px_is(p, 0, 0, 0));
  btf_heat_rgb8(1e-7, p);
  CHECK(px_is(p, 0, 0, 0));
  btf_heat_rgb8(0, p);
  CHECK(px_is(p, 0, 0, 0));
  btf_heat_rgb8(1e-2, p);
  CHECK(px_is(p, 97, 53, 147));
  btf_heat_rgb8(0.1, p);
  CHECK(px_is(p, 237, 153, 40));
  btf_heat_rgb8(1, p);
  CHECK(px_is(p, 255, 255, 255));
  btf_heat_rgb8(50, p);
  CHECK(px_is(p, 255, 255, 255));
  btf_heat_rgb8(NAN, p);
  CHECK(px_is(p, 255, 255, 255));
  btf_heat_rgb8(INFINITY, p);
  CHECK(px_is(p, 255, 255, 255));
  /* truth median 0.5 (of 0, 0, 0, 1, 1, 1), so eps 5e-4: the dark pixel's
   * 5e-6 miss reads 0.01, the bright one's 10% reads 0.1 */
  const float tru[6] = {1, 1, 1, 0, 0, 0}, est[6] = {1.1f, 0.9f, 1.1f, 5e-6f, 5e-6f, 5e-6f};
  uint8_t m[6];
  btf_relerr_heat_rgb8(tru, est, 2, m);
  CHECK(px_is(m, 237, 153, 40));
  CHECK(px_is(m + 3, 97, 53, 147));
}

int main(void)
{
  test_heat();
  float v[] = {1, 0.01f, 0.25f, 4, 100, 3, 0, -2, NAN, INFINITY, -INFINITY, 1e30f};
  uint8_t want[] = {186, 31, 123, 230, 254, 224, 0, 0, 0, 0, 0, 255};
  uint8_t out[12];
  btf_tonemap_srgb8(v, 4, 1.0, out);
  for (int i = 0; i < 12; i++) {
    CHECK_MSG(out[i] == want[i], "sample %d: %u, expected %u", i, out[i], want[i]);
  }
  float three[3] = {3, 3, 3};
  btf_tonemap_srgb8(three, 1, 1.0 / 3, out);
  CHECK(out[0] == 186 && out[1] == 186 && out[2] == 186);
  btf_tonemap_srgb8(three, 1, 0, out);
  CHECK(out[0] == 0);
  btf_tonemap_srgb8(three, 1, NAN, out);
  CHECK(out[0] == 0);
  /* monotone over a sweep */
  float ramp[300];
  uint8_t rb[300];
  for (int i = 0; i < 300; i++) ramp[i] = (float)pow(10, -6 + i * 0.035); /* 1e-6 .. 2.9e4 */
  btf_tonemap_srgb8(ramp, 100, 1.0, rb);
  int mono = 1;
  for (int i = 1; i < 300; i++) mono &= rb[i] >= rb[i - 1];
  CHECK(mono && rb[0] == 0 && rb[299] == 255);

  /* PNG round trip through libpng's independent reader */
  char *tmp = tu_tmpdir("image");
  char *path = tu_path(tmp, "x.png"), *tpath = tu_path(tmp, "x.png.tmp");
  enum { W = 7, H = 5 };
  uint8_t img[W * H * 3];
  for (int i = 0; i < W * H * 3; i++) img[i] = (uint8_t)(i * 37 + 11);
  btf_error_t e = {0};
  CHECK_MSG(btf_png_write_rgb8(path, img, W, H, &e) == 0, "%s", e.msg);
  CHECK(tu_file_size(tpath) < 0);
  png_image pi;
  memset(&pi, 0, sizeof pi);
  pi.version = PNG_IMAGE_VERSION;
  CHECK(png_image_begin_read_from_file(&pi, path));
  CHECK(pi.width == W && pi.height == H);
  pi.format = PNG_FORMAT_RGB;
  uint8_t back[W * H * 3];
  CHECK(png_image_finish_read(&pi, NULL, back, W * 3, NULL));
  CHECK(!memcmp(back, img, sizeof img));
  png_image_free(&pi);
  /* PNG signature */
  FILE *fp = fopen(path, "rb");
  unsigned char sig[8] = {0};
  CHECK(fp && fread(sig, 1, 8, fp) == 8);
  if (fp) fclose(fp);
  CHECK(!memcmp(sig, "\x89PNG\r\n\x1a\n", 8));

  char *bad = tu_path(tmp, "no/such/dir/x.png");
  CHECK(btf_png_write_rgb8(bad, img, W, H, &e) != 0 && strstr(e.msg, "x.png"));
  CHECK(btf_png_write_rgb8(path, img, 0, H, &e) == BTF_EINVAL);

  free(bad), free(path), free(tpath);
  tu_rm_rf(tmp);
  free(tmp);
  return check_result("image");
}
