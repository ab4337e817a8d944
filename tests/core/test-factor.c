/* test-factor.c — the factorised BTF file: bit-exact round trip with and
 * without coefficients, the layout of DESIGN §3 (read back channel by
 * channel), validation of bad files, no temporary left behind. Built a
 * second time with BTF_TEST_EXRHEADER: then it checks that exrheader (the
 * OpenEXR tool, argv[1]) reads the file and shows both parts. */
#include "check.h"
#include "core/core.h"
#include "core/exrio-private.h"
#include "util.h"

#include <stdint.h>

static void fill(btf_factor_t *f)
{
  for (size_t i = 0; i < (size_t)f->n_lv * f->d; i++) f->U[i] = (float)sin(0.37 * i) * 1e3f;
  for (int k = 0; k < f->d; k++) f->sigma[k] = 100.0f / (k + 1);
  if (f->V)
    for (size_t i = 0; i < (size_t)f->d * f->n_tx; i++) f->V[i] = (float)i * 0.125f - 7;
  f->U[3] = 1e-40f; /* a subnormal survives too */
}

#ifdef BTF_TEST_EXRHEADER
int main(int argc, char **argv)
{
  if (argc < 2 || !argv[1][0]) {
    printf("SKIP: exrheader not found (package openexr); cannot check third-party reading\n");
    return 77;
  }
  btf_rig_t rig;
  btf_factor_t f;
  btf_error_t e = {0};
  char *tmp = tu_tmpdir("exrheader");
  char *path = tu_path(tmp, "result.exr");
  CHECK(btf_rig_preset(&rig, "tiny", &e) == 0);
  CHECK(btf_factor_alloc(&f, &rig, 6, 1) == 0);
  fill(&f);
  CHECK_MSG(btf_factor_write(path, &f, &e) == 0, "%s", e.msg);
  int st;
  char *out = tu_run_capture(argv[1], path, &st);
  CHECK_MSG(st == 0, "exrheader exit status %d: %s", st, out);
  CHECK(strstr(out, "name (type string): \"basis\"") != NULL);
  CHECK(strstr(out, "name (type string): \"coefficients\"") != NULL);
  CHECK(strstr(out, "sigma (type floatvector)") != NULL);
  CHECK(strstr(out, "geometry (type string)") != NULL);
  CHECK(strstr(out, "btfd_format (type string): \"btfd-factorised-btf\"") != NULL);
  CHECK(strstr(out, "U, 32-bit floating-point") != NULL);
  CHECK(strstr(out, "c0005.B, 32-bit floating-point") != NULL);
  CHECK(strstr(out, "dataWindow (type box2i): (0 0) - (5 287)") != NULL); /* d x n_lv */
  CHECK(strstr(out, "dataWindow (type box2i): (0 0) - (7 7)") != NULL);   /* texels */
  if (check_failures) fprintf(stderr, "%s\n", out);
  free(out);
  btf_factor_free(&f);
  btf_rig_free(&rig);
  tu_rm_rf(tmp);
  free(tmp);
  free(path);
  return check_result("factor-exrheader");
}
#else

static int write_custom(const char *path, int d, int h, int nsig, const char *geom, int with_u,
                        const char *part2)
{
  float *u = calloc((size_t)d * h, sizeof(float)), sig[64] = {0};
  btf__exr_chan_t ch = {"U", BTF__EXR_FLOAT, u, 4, 4 * d};
  if (!with_u) snprintf(ch.name, sizeof ch.name, "V");
  btf__exr_attr_t at[4] = {
    {.name = "btfd_format", .kind = BTF__EXR_ATTR_STRING, .s = "btfd-factorised-btf"},
    {.name = "btfd_version", .kind = BTF__EXR_ATTR_INT, .i = 1},
    {.name = "sigma", .kind = BTF__EXR_ATTR_FLOATV, .fv = sig, .n = nsig},
    {.name = "geometry", .kind = BTF__EXR_ATTR_STRING, .s = geom},
  };
  btf__exr_part_desc_t parts[2] = {{"basis", d, h, 0, 1, &ch, 4, at},
                                   {part2, 2, 2, 0, 1, &ch, 0, NULL}};
  btf_error_t e = {0};
  int rc = btf__exr_write_atomic(path, parts, part2 ? 2 : 1, &e);
  if (rc) fprintf(stderr, "write_custom: %s\n", e.msg);
  free(u);
  return rc;
}

int main(void)
{
  btf_rig_t rig;
  btf_factor_t f, g;
  btf_error_t e = {0};
  char *tmp = tu_tmpdir("factor");
  char *path = tu_path(tmp, "basis.exr"), *tmpf = tu_path(tmp, "basis.exr.tmp");
  CHECK(btf_rig_preset(&rig, "tiny", &e) == 0);

  /* bare basis */
  CHECK(btf_factor_alloc(&f, &rig, 7, 0) == 0);
  CHECK(f.n_lv == 288 && f.d == 7 && f.n_tx == 192 && f.V == NULL);
  fill(&f);
  CHECK_MSG(btf_factor_write(path, &f, &e) == 0, "%s", e.msg);
  CHECK(tu_file_size(tmpf) < 0);
  CHECK_MSG(btf_factor_read(path, &g, &e) == 0, "%s", e.msg);
  CHECK(g.d == 7 && g.n_lv == 288 && g.V == NULL && g.meta_json == NULL);
  CHECK(btf_rig_equal(&g.rig, &rig) && btf_rig_fingerprint(&g.rig) == btf_rig_fingerprint(&rig));
  CHECK(g.U && !memcmp(g.U, f.U, sizeof(float) * 288 * 7));
  CHECK(g.sigma && !memcmp(g.sigma, f.sigma, sizeof(float) * 7));
  btf_factor_free(&g);
  btf_factor_free(&f);

  /* with coefficients and meta */
  char *rpath = tu_path(tmp, "result.exr");
  CHECK(btf_factor_alloc(&f, &rig, 5, 1) == 0);
  fill(&f);
  f.meta_json = strdup("{\"lambda\":0.01,\"sample\":\"felt\"}");
  CHECK_MSG(btf_factor_write(rpath, &f, &e) == 0, "%s", e.msg);
  CHECK_MSG(btf_factor_read(rpath, &g, &e) == 0, "%s", e.msg);
  CHECK(g.d == 5 && g.V && g.n_tx == 192);
  CHECK(g.U && !memcmp(g.U, f.U, sizeof(float) * 288 * 5));
  CHECK(g.V && !memcmp(g.V, f.V, sizeof(float) * 5 * 192));
  CHECK(g.sigma && !memcmp(g.sigma, f.sigma, sizeof(float) * 5));
  CHECK(g.meta_json && !strcmp(g.meta_json, f.meta_json));
  btf_factor_free(&g);

  /* layout (DESIGN §3): basis pixel (k, lv) = U[lv][k]; coefficient channel
   * c{k}.{ch} pixel (x, y) = V[k][(y*width+x)*3+ch] */
  btf__exr_in_t *in;
  CHECK(btf__exr_open(rpath, &in, &e) == 0);
  if (in) {
    CHECK(btf__exr_n_parts(in) == 2);
    int bp = btf__exr_find_part(in, "basis"), cp = btf__exr_find_part(in, "coefficients");
    CHECK(bp >= 0 && cp >= 0);
    float *all = malloc(sizeof(float) * 288 * 5);
    btf__exr_chan_t ua = {"U", 0, all, 4, 20};
    CHECK(btf__exr_read_part(in, bp, &ua, 1, &e) == 0);
    int bad = 0;
    for (int lv = 0; lv < 288; lv++)
      for (int k = 0; k < 5; k++)
        if (all[lv * 5 + k] != (lv * 5 + k == 3 ? 1e-40f : (float)sin(0.37 * (lv * 5 + k)) * 1e3f))
          bad++;
    CHECK_MSG(bad == 0, "%d basis pixels misplaced", bad);
    float img[64];
    bad = 0;
    for (int k = 0; k < 5; k++)
      for (int c = 0; c < 3; c++) {
        btf__exr_chan_t cc = {"", 0, img, 4, 32};
        snprintf(cc.name, sizeof cc.name, "c%04d.%c", k, "RGB"[c]);
        CHECK(btf__exr_read_part(in, cp, &cc, 1, &e) == 0);
        for (int y = 0; y < 8; y++)
          for (int x = 0; x < 8; x++)
            if (img[y * 8 + x] != (float)(k * 192 + (y * 8 + x) * 3 + c) * 0.125f - 7) bad++;
      }
    CHECK_MSG(bad == 0, "%d coefficient pixels misplaced", bad);
    const float *sig;
    int32_t ns;
    CHECK(btf__exr_attr_floatv(in, bp, "sigma", &sig, &ns) == 0 && ns == 5 && sig[1] == 50.0f);
    free(all);
    btf__exr_close(in);
  }

  /* truncated: refused with a message */
  char *tpath = tu_path(tmp, "trunc.exr");
  long size = tu_file_size(rpath);
  long cuts[] = {size - 1, size - 700, size / 2, 2000, 100, 4, 0};
  for (size_t i = 0; i < sizeof cuts / sizeof cuts[0]; i++) {
    CHECK(tu_copy(rpath, tpath) == 0 && truncate(tpath, cuts[i]) == 0);
    e.msg[0] = 0;
    int rc = btf_factor_read(tpath, &g, &e);
    CHECK_MSG(rc != 0 && e.msg[0] && g.U == NULL, "cut at %ld: rc %d", cuts[i], rc);
  }
  /* random corruption: never a crash */
  uint32_t rnd = 99;
  int refused = 0;
  for (int it = 0; it < 100; it++) {
    CHECK(tu_copy(rpath, tpath) == 0);
    FILE *fp = fopen(tpath, "r+b");
    for (int j = 0; j < 1 + it % 6; j++) {
      rnd = rnd * 1664525u + 1013904223u;
      fseek(fp, (long)(rnd % (it < 70 ? 20000u : (uint32_t)size)), SEEK_SET);
      fputc((int)(rnd >> 24), fp);
    }
    fclose(fp);
    if (btf_factor_read(tpath, &g, &e)) refused++;
    else btf_factor_free(&g);
  }
  fprintf(stderr, "corruption: %d of 100 refused\n", refused);
  CHECK(btf_factor_read(tmpf, &g, &e) == BTF_ENOTFOUND);

  /* hand-made files with one thing wrong each */
  char *geom = btf_rig_to_json(&rig);
  char *bad = tu_path(tmp, "bad.exr");
  CHECK(write_custom(bad, 4, 288, 4, geom, 1, NULL) == 0); /* baseline: valid */
  CHECK_MSG(btf_factor_read(bad, &g, &e) == 0, "%s", e.msg);
  btf_factor_free(&g);
  CHECK(write_custom(bad, 4, 288, 3, geom, 1, NULL) == 0);
  CHECK(btf_factor_read(bad, &g, &e) == BTF_EFORMAT && strstr(e.msg, "sigma"));
  CHECK(write_custom(bad, 4, 287, 4, geom, 1, NULL) == 0);
  CHECK(btf_factor_read(bad, &g, &e) == BTF_EMISMATCH && strstr(e.msg, "n_lv"));
  CHECK(write_custom(bad, 4, 288, 4, "{\"n_led\":3}", 1, NULL) == 0);
  CHECK(btf_factor_read(bad, &g, &e) == BTF_EFORMAT && strstr(e.msg, "geometry"));
  CHECK(write_custom(bad, 4, 288, 4, geom, 0, NULL) == 0);
  CHECK(btf_factor_read(bad, &g, &e) == BTF_EFORMAT && strstr(e.msg, "'U'"));
  CHECK(write_custom(bad, 4, 288, 4, geom, 1, "extra") == 0);
  CHECK(btf_factor_read(bad, &g, &e) == BTF_EFORMAT && strstr(e.msg, "extra"));
  CHECK(write_custom(bad, 4, 288, 4, geom, 1, "coefficients") == 0); /* 2x2, channel U */
  CHECK(btf_factor_read(bad, &g, &e) == BTF_EMISMATCH);
  /* coefficients with one channel missing (the right count, a wrong name) */
  CHECK(btf_factor_alloc(&g, &rig, 2, 1) == 0);
  {
    btf__exr_chan_t ch[6];
    for (int i = 0; i < 6; i++) {
      snprintf(ch[i].name, sizeof ch[i].name, "c%04d.%c", i / 3, "RGB"[i % 3]);
      ch[i].type = BTF__EXR_FLOAT;
      ch[i].base = g.V;
      ch[i].pixel_stride = 4;
      ch[i].line_stride = 32;
    }
    snprintf(ch[5].name, sizeof ch[5].name, "c0001.X");
    btf__exr_chan_t u = {"U", BTF__EXR_FLOAT, g.U, 4, 8};
    btf__exr_attr_t at[4] = {
      {.name = "btfd_format", .kind = BTF__EXR_ATTR_STRING, .s = "btfd-factorised-btf"},
      {.name = "btfd_version", .kind = BTF__EXR_ATTR_INT, .i = 1},
      {.name = "sigma", .kind = BTF__EXR_ATTR_FLOATV, .fv = g.sigma, .n = 2},
      {.name = "geometry", .kind = BTF__EXR_ATTR_STRING, .s = geom},
    };
    btf__exr_part_desc_t parts[2] = {{"basis", 2, 288, 0, 1, &u, 4, at},
                                     {"coefficients", 8, 8, 0, 6, ch, 0, NULL}};
    CHECK(btf__exr_write_atomic(bad, parts, 2, &e) == 0);
    btf_factor_t h;
    CHECK(btf_factor_read(bad, &h, &e) == BTF_EFORMAT && strstr(e.msg, "c0001.B"));
    at[1].i = 2;
    snprintf(ch[5].name, sizeof ch[5].name, "c0001.B");
    CHECK(btf__exr_write_atomic(bad, parts, 2, &e) == 0);
    CHECK(btf_factor_read(bad, &h, &e) == BTF_EUNSUPPORTED);
    at[0].s = "other";
    CHECK(btf__exr_write_atomic(bad, parts, 2, &e) == 0);
    CHECK(btf_factor_read(bad, &h, &e) == BTF_EFORMAT && strstr(e.msg, "btfd_format"));
  }
  btf_factor_free(&g);

  /* write-side validation */
  free(f.meta_json);
  f.meta_json = strdup("not json");
  CHECK(btf_factor_write(rpath, &f, &e) == BTF_EINVAL);
  free(f.meta_json);
  f.meta_json = NULL;
  f.n_lv = 5;
  CHECK(btf_factor_write(rpath, &f, &e) == BTF_EMISMATCH);
  btf_factor_free(&f);
  CHECK(btf_factor_alloc(&f, &rig, 11000, 1) == 0);
  CHECK(btf_factor_write(rpath, &f, &e) == BTF_EUNSUPPORTED);
  btf_factor_free(&f);
  CHECK(btf_factor_alloc(&f, &rig, 0, 0) == BTF_EINVAL);

  free(geom);
  btf_rig_free(&rig);
  tu_rm_rf(tmp);
  free(tmp);
  free(path);
  free(tmpf);
  free(rpath);
  free(tpath);
  free(bad);
  return check_result("factor");
}
#endif
