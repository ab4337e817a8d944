/* test-frames.c — merged sample frame files (core/frames.c).
 *
 * Round trip is bit-exact (radiance of every sign and scale, subnormals,
 * per-sample flags that differ between the channels of one pixel, the
 * metadata); the layout is that of core.h (read back channel by channel
 * with the EXR layer); the checksum is FNV-1a 64 as an independent loop
 * here computes it; a flipped pixel byte, a wrong checksum, a missing
 * channel, unknown metadata and truncation are refused with BTF_EFORMAT (or
 * BTF_EIO), f left zeroed; no temporary file is left behind. Built a second
 * time with BTF_TEST_EXRHEADER: exrheader (argv[1]) must read the file. */
#include "check.h"
#include "core/core.h"
#include "core/exrio-private.h"
#include "util.h"

#include <inttypes.h>

enum { NC = 3, W = 5, H = 4 };

static void fill(btf_frame_t *f)
{
  size_t n = (size_t)NC * W * H * 3;
  for (size_t i = 0; i < n; i++) {
    f->radiance[i] = (float)(sin(0.71 * i) * pow(10.0, (double)(i % 9) - 4));
    f->flags[i] = (uint8_t)((i * 7 / 3) % 4);
  }
  f->radiance[5] = 1e-41f; /* subnormal */
  f->radiance[6] = -0.0f;
  f->step = 17, f->rot = 3, f->pat = 150;
  f->rig_time_s = 123.456789012345678;
  f->n_exp = 3;
  f->exposures_s[0] = 0.001, f->exposures_s[1] = 1.0 / 30, f->exposures_s[2] = 0.4;
  f->schedule_fp = 0x0123456789abcdefULL;
}

static __attribute__((unused)) uint64_t ref_fnv(const btf_frame_t *f)
{
  size_t n = (size_t)f->n_cam * f->width * f->height * 3;
  uint64_t h = 14695981039346656037ULL;
  for (size_t i = 0; i < n; i++) {
    uint32_t b;
    memcpy(&b, &f->radiance[i], 4);
    for (int k = 0; k < 4; k++) h = (h ^ ((b >> (8 * k)) & 0xff)) * 1099511628211ULL;
  }
  for (size_t i = 0; i < n; i++) h = (h ^ f->flags[i]) * 1099511628211ULL;
  return h;
}

#ifdef BTF_TEST_EXRHEADER
int main(int argc, char **argv)
{
  if (argc < 2 || !argv[1][0]) {
    printf("SKIP: exrheader not found (package openexr)\n");
    return 77;
  }
  btf_frame_t f;
  btf_error_t e = {0};
  char *tmp = tu_tmpdir("frames-exrh");
  char path[4096];
  btf_frame_path(path, sizeof path, tmp, 17);
  CHECK(btf_frame_alloc(&f, NC, W, H) == 0);
  fill(&f);
  CHECK_MSG(btf_frame_write(path, &f, &e) == 0, "%s", e.msg);
  int st;
  char *out = tu_run_capture(argv[1], path, &st);
  CHECK_MSG(st == 0, "exrheader exit status %d: %s", st, out);
  CHECK(strstr(out, "frame (type string)") != NULL);
  CHECK(strstr(out, "\"step\":17") != NULL);
  CHECK(strstr(out, "c00.R, 32-bit floating-point") != NULL);
  CHECK(strstr(out, "c02.F, 32-bit floating-point") != NULL);
  CHECK(strstr(out, "dataWindow (type box2i): (0 0) - (4 3)") != NULL);
  if (check_failures) fprintf(stderr, "%s\n", out);
  free(out);
  btf_frame_free(&f);
  tu_rm_rf(tmp);
  free(tmp);
  return check_result("frames-exrheader");
}
#else

int main(void)
{
  btf_frame_t f, g;
  btf_error_t e = {0};
  char *tmp = tu_tmpdir("frames");
  char path[4096], tpath[4200], bpath[4200];

  btf_frame_path(path, sizeof path, tmp, 17);
  CHECK(strlen(path) > 11 && !strcmp(path + strlen(path) - 11, "/s00017.exr"));
  snprintf(tpath, sizeof tpath, "%s.tmp", path);
  snprintf(bpath, sizeof bpath, "%s/bad.exr", tmp);

  CHECK(btf_frame_alloc(&f, 0, W, H) == BTF_EINVAL);
  CHECK(btf_frame_alloc(&f, NC, W, H) == 0);
  CHECK(f.n_cam == NC && f.width == W && f.height == H && f.radiance && f.flags);
  fill(&f);

  CHECK(btf_frame_checksum(&f) == ref_fnv(&f));
  CHECK_MSG(btf_frame_write(path, &f, &e) == 0, "%s", e.msg);
  CHECK(f.checksum == ref_fnv(&f));
  CHECK(tu_file_size(tpath) < 0);

  /* round trip, bit-exact */
  CHECK_MSG(btf_frame_read(path, &g, &e) == 0, "%s", e.msg);
  size_t n = (size_t)NC * W * H * 3;
  CHECK(g.n_cam == NC && g.width == W && g.height == H);
  CHECK(g.radiance && !memcmp(g.radiance, f.radiance, n * sizeof(float)));
  CHECK(g.flags && !memcmp(g.flags, f.flags, n));
  CHECK(g.step == 17 && g.rot == 3 && g.pat == 150);
  CHECK(g.rig_time_s == f.rig_time_s);
  CHECK(g.n_exp == 3 && g.exposures_s[0] == 0.001 && g.exposures_s[1] == 1.0 / 30 &&
        g.exposures_s[2] == 0.4);
  CHECK(g.schedule_fp == 0x0123456789abcdefULL);
  CHECK(g.checksum == f.checksum);
  CHECK(g.applied_unix_s == 0 && g.shot_unix_s == 0); /* not recorded: absent */
  for (int c = 0; c < NC; c++) CHECK(g.noise_sd[c] == 0); /* likewise */
  btf_frame_free(&g);
  CHECK(g.radiance == NULL && g.flags == NULL);

  /* wall-clock stamps round-trip exactly when recorded */
  {
    char wpath[1100];
    snprintf(wpath, sizeof wpath, "%s/wall.exr", tmp);
    f.applied_unix_s = 1796000000.123456;
    f.shot_unix_s = 1796000000.654321;
    CHECK_MSG(btf_frame_write(wpath, &f, &e) == 0, "%s", e.msg);
    btf_frame_t w;
    memset(&w, 0, sizeof w);
    CHECK_MSG(btf_frame_read(wpath, &w, &e) == 0, "%s", e.msg);
    CHECK(w.applied_unix_s == f.applied_unix_s && w.shot_unix_s == f.shot_unix_s);
    CHECK(w.checksum == f.checksum); /* stamps are metadata, not pixels */
    btf_frame_free(&w);
    f.applied_unix_s = f.shot_unix_s = 0;
    /* the noise floors likewise, per camera, as floats */
    for (int c = 0; c < NC; c++) f.noise_sd[c] = 1e-4f * (float)(c + 1) / 3;
    CHECK_MSG(btf_frame_write(wpath, &f, &e) == 0, "%s", e.msg);
    CHECK_MSG(btf_frame_read(wpath, &w, &e) == 0, "%s", e.msg);
    for (int c = 0; c < NC; c++) CHECK_EQ(w.noise_sd[c], f.noise_sd[c]);
    btf_frame_free(&w);
    /* a floor that is no SD is refused, and nothing is written */
    f.noise_sd[1] = -1;
    snprintf(wpath, sizeof wpath, "%s/neg.exr", tmp);
    CHECK(btf_frame_write(wpath, &f, &e) == BTF_EINVAL && strstr(e.msg, "noise_sd[1]"));
    CHECK(tu_file_size(wpath) < 0);
    f.noise_sd[1] = NAN;
    CHECK(btf_frame_write(wpath, &f, &e) == BTF_EINVAL);
    memset(f.noise_sd, 0, sizeof f.noise_sd);
  }

  /* layout (core.h): c{CC}.G pixel (x, y) = radiance[cam][(y*W+x)*3+1];
   * F = fR + 4 fG + 16 fB */
  btf__exr_in_t *in;
  CHECK(btf__exr_open(path, &in, &e) == 0);
  if (in) {
    CHECK(btf__exr_n_parts(in) == 1 && btf__exr_n_chan(in, 0) == 4 * NC);
    float img[W * H], fl[W * H];
    btf__exr_chan_t c[2] = {{"c02.G", 0, img, 4, 4 * W}, {"c01.F", 0, fl, 4, 4 * W}};
    CHECK(btf__exr_read_part(in, 0, c, 2, &e) == 0);
    int bad = 0;
    for (int y = 0; y < H; y++)
      for (int x = 0; x < W; x++) {
        size_t i2 = 2 * (size_t)W * H * 3 + (y * W + x) * 3 + 1;
        size_t i1 = 1 * (size_t)W * H * 3 + (y * W + x) * 3;
        if (img[y * W + x] != f.radiance[i2]) bad++;
        if (fl[y * W + x] != f.flags[i1] + 4 * f.flags[i1 + 1] + 16 * f.flags[i1 + 2]) bad++;
      }
    CHECK_MSG(bad == 0, "%d pixels misplaced", bad);
    const char *js;
    CHECK(btf__exr_attr_string(in, 0, "frame", &js) == 0 && strstr(js, "\"checksum\""));
    btf__exr_close(in);
  }

  /* a flag outside the enum is refused on write, nothing written */
  f.flags[4] = 4;
  CHECK(btf_frame_write(bpath, &f, &e) == BTF_EINVAL && strstr(e.msg, "flags"));
  CHECK(tu_file_size(bpath) < 0);
  f.flags[4] = 1;
  f.exposures_s[1] = 0;
  CHECK(btf_frame_write(bpath, &f, &e) == BTF_EINVAL && strstr(e.msg, "exposures_s[1]"));
  f.exposures_s[1] = 1.0 / 30;

  /* one flipped byte in the pixel data: the checksum (or the flag check)
   * refuses it. Uncompressed scanlines: the tail of the file is pixels. */
  long size = tu_file_size(path);
  int refused = 0;
  for (int it = 0; it < 40; it++) {
    CHECK(tu_copy(path, bpath) == 0);
    FILE *fp = fopen(bpath, "r+b");
    long at = size - 1 - (it * 37) % (NC * W * H * 16 / 2);
    fseek(fp, at, SEEK_SET);
    int ch = fgetc(fp);
    fseek(fp, at, SEEK_SET);
    fputc(ch ^ (1 << (it % 8)), fp);
    fclose(fp);
    memset(&e, 0, sizeof e);
    int rc = btf_frame_read(bpath, &g, &e);
    if (rc == BTF_EFORMAT && g.radiance == NULL && e.msg[0]) refused++;
    else if (!rc) btf_frame_free(&g);
  }
  CHECK_MSG(refused == 40, "%d of 40 flipped bytes refused", refused);
  /* one of them by the checksum itself */
  CHECK(tu_copy(path, bpath) == 0);
  {
    FILE *fp = fopen(bpath, "r+b");
    /* last scanline's tail: c02.R..., find a radiance byte: the file ends
     * with line H-1 of channels in name order c00.B c00.F c00.G c00.R ...
     * c02.R; the last W*4 bytes are c02.R of that line. */
    fseek(fp, size - 2, SEEK_SET);
    int ch = fgetc(fp);
    fseek(fp, size - 2, SEEK_SET);
    fputc(ch ^ 0x10, fp);
    fclose(fp);
    CHECK(btf_frame_read(bpath, &g, &e) == BTF_EFORMAT && strstr(e.msg, "checksum"));
  }

  /* truncated at many points: refused, never a crash */
  long cuts[] = {size - 1, size - 50, size / 2, 400, 100, 4, 0};
  for (size_t i = 0; i < sizeof cuts / sizeof *cuts; i++) {
    CHECK(tu_copy(path, bpath) == 0 && truncate(bpath, cuts[i]) == 0);
    memset(&e, 0, sizeof e);
    int rc = btf_frame_read(bpath, &g, &e);
    CHECK_MSG((rc == BTF_EFORMAT || rc == BTF_EIO) && e.msg[0] && g.radiance == NULL,
              "cut at %ld: rc %d", cuts[i], rc);
  }
  CHECK(btf_frame_read(tpath, &g, &e) == BTF_ENOTFOUND);

  /* hand-made files, one thing wrong each */
  float *rad = calloc(n, sizeof(float)), *fl = calloc((size_t)NC * W * H, sizeof(float));
  btf__exr_chan_t chans[4 * NC];
  for (int c = 0; c < NC; c++)
    for (int k = 0; k < 4; k++) {
      btf__exr_chan_t *x = &chans[4 * c + k];
      snprintf(x->name, sizeof x->name, "c%02d.%c", c, "RGBF"[k]);
      x->type = BTF__EXR_FLOAT;
      x->base = k < 3 ? (void *)(rad + c * W * H * 3 + k) : (void *)(fl + c * W * H);
      x->pixel_stride = k < 3 ? 12 : 4;
      x->line_stride = k < 3 ? 12 * W : 4 * W;
    }
  /* all zeros: FNV over zeros, computed here */
  btf_frame_t z = {.n_cam = NC, .width = W, .height = H, .radiance = rad,
                   .flags = calloc(n, 1)};
  char js[512];
  snprintf(js, sizeof js,
           "{\"step\":1,\"rot\":0,\"pat\":2,\"n_cam\":%d,\"rig_time_s\":1.5,\"exposures_s\":[0.1],"
           "\"schedule_fp\":\"00000000000000ff\",\"checksum\":\"%016" PRIx64 "\"}",
           NC, ref_fnv(&z));
  btf__exr_attr_t at = {.name = "frame", .kind = BTF__EXR_ATTR_STRING, .s = js};
  btf__exr_part_desc_t part = {NULL, W, H, 0, 4 * NC, chans, 1, &at};
  CHECK(btf__exr_write_atomic(bpath, &part, 1, &e) == 0);
  CHECK_MSG(btf_frame_read(bpath, &g, &e) == 0, "baseline: %s", e.msg);
  CHECK(g.step == 1 && g.pat == 2 && g.schedule_fp == 0xff && g.n_exp == 1);
  btf_frame_free(&g);
  /* missing channel: drop c01.F (and so one channel short) */
  btf__exr_chan_t miss[4 * NC];
  memcpy(miss, chans, sizeof chans);
  memmove(&miss[7], &miss[8], sizeof(miss[0]) * (4 * NC - 8));
  part.chan = miss, part.n_chan = 4 * NC - 1;
  CHECK(btf__exr_write_atomic(bpath, &part, 1, &e) == 0);
  CHECK(btf_frame_read(bpath, &g, &e) == BTF_EFORMAT && strstr(e.msg, "channels"));
  /* right count, wrong name */
  snprintf(miss[4 * NC - 1].name, sizeof miss[0].name, "c09.F");
  part.n_chan = 4 * NC;
  CHECK(btf__exr_write_atomic(bpath, &part, 1, &e) == 0);
  CHECK(btf_frame_read(bpath, &g, &e) == BTF_EFORMAT && strstr(e.msg, "missing"));
  part.chan = chans;
  /* a non-integer flag */
  fl[3] = 0.5f;
  CHECK(btf__exr_write_atomic(bpath, &part, 1, &e) == 0);
  CHECK(btf_frame_read(bpath, &g, &e) == BTF_EFORMAT && strstr(e.msg, "flag"));
  fl[3] = 0;
  /* metadata: unknown key, missing key, bad hex, no attribute */
  const char *bad_js[] = {
      "{\"step\":1,\"rot\":0,\"pat\":2,\"n_cam\":3,\"rig_time_s\":1.5,\"exposures_s\":[0.1],"
      "\"schedule_fp\":\"00000000000000ff\",\"checksum\":\"0000000000000000\",\"x\":1}",
      "{\"rot\":0,\"pat\":2,\"n_cam\":3,\"rig_time_s\":1.5,\"exposures_s\":[0.1],"
      "\"schedule_fp\":\"00000000000000ff\",\"checksum\":\"0000000000000000\"}",
      "{\"step\":1,\"rot\":0,\"pat\":2,\"n_cam\":3,\"rig_time_s\":1.5,\"exposures_s\":[-1],"
      "\"schedule_fp\":\"00000000000000ff\",\"checksum\":\"0000000000000000\"}",
      "{\"step\":1,\"rot\":0,\"pat\":2,\"n_cam\":3,\"rig_time_s\":1.5,\"exposures_s\":[0.1],"
      "\"schedule_fp\":\"ff\",\"checksum\":\"0000000000000000\"}",
      "not json",
      "{\"step\":1,\"rot\":0,\"pat\":2,\"n_cam\":3,\"rig_time_s\":1.5,\"exposures_s\":[0.1],"
      "\"schedule_fp\":\"00000000000000ff\",\"checksum\":\"0000000000000000\","
      "\"noise_sd\":[0.1,0.2]}",
      "{\"step\":1,\"rot\":0,\"pat\":2,\"n_cam\":3,\"rig_time_s\":1.5,\"exposures_s\":[0.1],"
      "\"schedule_fp\":\"00000000000000ff\",\"checksum\":\"0000000000000000\","
      "\"noise_sd\":[0.1,-0.2,0.3]}"};
  const char *why[] = {"unknown field 'x'", "'step'", "exposures_s[0]", "schedule_fp",
                       "not a JSON object", "'noise_sd' is not 3", "noise_sd[1]"};
  for (int i = 0; i < 7; i++) {
    at.s = bad_js[i];
    CHECK(btf__exr_write_atomic(bpath, &part, 1, &e) == 0);
    memset(&e, 0, sizeof e);
    CHECK_MSG(btf_frame_read(bpath, &g, &e) == BTF_EFORMAT && strstr(e.msg, why[i]),
              "case %d: %s", i, e.msg);
  }
  part.n_attr = 0;
  CHECK(btf__exr_write_atomic(bpath, &part, 1, &e) == 0);
  CHECK(btf_frame_read(bpath, &g, &e) == BTF_EFORMAT && strstr(e.msg, "'frame'"));

  free(rad), free(fl), free(z.flags);
  btf_frame_free(&f);
  tu_rm_rf(tmp);
  free(tmp);
  return check_result("frames");
}
#endif
