/* test-store.c — the stored-BTF directory: layout on disk (DESIGN §3), FLOAT
 * round trip bit-exact, HALF rounding against an independent reference, HALF
 * overflow refused, incomplete and corrupt directories refused (never a
 * crash), wrong channel sets refused. */
#include "check.h"
#include "core/core.h"
#include "core/exrio-private.h"
#include "util.h"

#include <stdint.h>

/* Exact in float: lv <= 288, col < 192. */
static float known(int lv, int col) { return (float)lv * 1000.0f + (float)col + 0.25f; }

static void fill_known(btf_data_t *b)
{
  for (int lv = 0; lv < b->n_lv; lv++)
    for (int col = 0; col < b->n_tx; col++) b->m[(size_t)lv * b->n_tx + col] = known(lv, col);
}

/* extra: one more channel; "=NAME" renames the last channel instead. */
static int write_raw_view(const char *path, int w, int h, int n_led, const char *extra, int type)
{
  int rename_last = extra && extra[0] == '=';
  int n = 3 * n_led + (extra && !rename_last ? 1 : 0);
  btf__exr_chan_t *ch = calloc(n, sizeof *ch);
  float *buf = calloc((size_t)w * h, sizeof(float));
  for (int i = 0; i < n; i++) {
    if (i < 3 * n_led) snprintf(ch[i].name, sizeof ch[i].name, "L%03d.%c", i / 3, "RGB"[i % 3]);
    else snprintf(ch[i].name, sizeof ch[i].name, "%s", extra);
    if (rename_last && i == n - 1) snprintf(ch[i].name, sizeof ch[i].name, "%s", extra + 1);
    ch[i].type = type;
    ch[i].base = buf;
    ch[i].pixel_stride = type == BTF__EXR_HALF ? 2 : 4;
    ch[i].line_stride = (int64_t)w * ch[i].pixel_stride;
  }
  btf__exr_part_desc_t p = {NULL, w, h, 0, n, ch, 0, NULL};
  btf_error_t e = {0};
  int rc = btf__exr_write_atomic(path, &p, 1, &e);
  if (rc) fprintf(stderr, "write_raw_view: %s\n", e.msg);
  free(ch);
  free(buf);
  return rc;
}

static void test_float_round_trip(const char *tmp, const btf_rig_t *rig)
{
  btf_data_t b, c;
  btf_error_t e = {0};
  CHECK(btf_data_alloc(&b, rig, "felt") == 0);
  fill_known(&b);
  b.provenance_json = strdup("{\"source\":\"test\",\"n\":3}");
  char *dir = tu_path(tmp, "felt.btf.d");
  CHECK_MSG(btf_store_save(dir, &b, BTF_PIXEL_FLOAT, &e) == 0, "%s", e.msg);
  char *json = tu_path(dir, "btf.json");
  CHECK(tu_file_size(json) > 0);
  char *tmpf = tu_path(dir, "views/r00_c00.exr.tmp");
  CHECK(tu_file_size(tmpf) < 0); /* no temporaries left */

  CHECK_MSG(btf_store_load(dir, &c, &e) == 0, "%s", e.msg);
  CHECK(btf_rig_equal(&c.rig, rig));
  CHECK(c.n_lv == b.n_lv && c.n_tx == b.n_tx);
  CHECK(!memcmp(c.m, b.m, sizeof(float) * b.n_lv * b.n_tx));
  CHECK(!strcmp(c.name, "felt"));
  CHECK(c.provenance_json && strstr(c.provenance_json, "\"source\":\"test\""));
  btf_data_free(&c);

  /* the layout on disk, read channel by channel: pixel (x,y) of L{l}.{ch}
   * in views/r01_c02.exr is B[lv(1,2,l)][col(x,y,ch)] */
  char *vf = tu_path(dir, "views/r01_c02.exr");
  btf__exr_in_t *in;
  CHECK_MSG(btf__exr_open(vf, &in, &e) == 0, "%s", e.msg);
  if (in) {
    int w, h;
    CHECK(btf__exr_part_info(in, 0, &w, &h, &e) == 0 && w == rig->width && h == rig->height);
    CHECK(btf__exr_n_chan(in, 0) == 3 * rig->n_led);
    int type = -1;
    CHECK(btf__exr_find_chan(in, 0, "L017.G") >= 0);
    btf__exr_chan_name(in, 0, btf__exr_find_chan(in, 0, "L017.G"), &type);
    CHECK(type == BTF__EXR_FLOAT);
    float img[8 * 8];
    int bad = 0;
    for (int c = 0; c < 3; c++) {
      btf__exr_chan_t ch = {"", 0, img, 4, 4 * 8};
      snprintf(ch.name, sizeof ch.name, "L017.%c", "RGB"[c]);
      CHECK(btf__exr_read_part(in, 0, &ch, 1, &e) == 0);
      for (int y = 0; y < 8; y++)
        for (int x = 0; x < 8; x++)
          if (img[y * 8 + x] != known((1 * 3 + 2) * 24 + 17, (y * 8 + x) * 3 + c)) bad++;
    }
    CHECK_MSG(bad == 0, "%d pixels of L017 at the wrong place", bad);
    btf__exr_close(in);
  }

  /* streaming access */
  btf_store_t *s;
  CHECK_MSG(btf_store_open(dir, &s, &e) == 0, "%s", e.msg);
  if (s) {
    CHECK(btf_store_pixel(s) == BTF_PIXEL_FLOAT);
    CHECK(!strcmp(btf_store_name(s), "felt"));
    CHECK(btf_rig_equal(btf_store_rig(s), rig));
    CHECK(strstr(btf_store_provenance(s), "test") != NULL);
    float *blk = malloc(sizeof(float) * rig->n_led * btf_rig_n_tx(rig));
    CHECK(btf_store_read_view(s, 3, 1, blk, &e) == 0);
    CHECK(!memcmp(blk, btf_data_view(&b, 3, 1), sizeof(float) * rig->n_led * btf_rig_n_tx(rig)));
    CHECK(btf_store_read_view(s, 4, 0, blk, &e) == BTF_ERANGE);
    CHECK(btf_store_write_view(s, 0, 0, blk, &e) == BTF_ESTATE); /* opened for reading */
    free(blk);
    btf_store_close(s, NULL);
  }
  /* name defaults to the directory name without .btf.d */
  char *dir2 = tu_path(tmp, "velvet.btf.d/");
  free(b.provenance_json);
  b.provenance_json = NULL;
  b.name[0] = 0;
  CHECK_MSG(btf_store_save(dir2, &b, BTF_PIXEL_FLOAT, &e) == 0, "%s", e.msg);
  CHECK(btf_store_open(dir2, &s, &e) == 0);
  if (s) {
    CHECK(!strcmp(btf_store_name(s), "velvet"));
    btf_store_close(s, NULL);
  }
  btf_data_free(&b);
  free(dir);
  free(dir2);
  free(json);
  free(tmpf);
  free(vf);
}

static void test_half(const char *tmp, const btf_rig_t *rig)
{
  btf_data_t b, c;
  btf_error_t e = {0};
  CHECK(btf_data_alloc(&b, rig, "half") == 0);
  /* exact halves, values needing rounding (incl. ties), subnormals, huge
   * but representable, NaN/Inf (data: passed through) */
  const float special[] = {0.0f, -0.0f, 1.0f, 0.5f, 65504.0f, 65519.0f, -65504.0f, 0x1p-24f,
                           0x1p-25f, 0.1f, 1.0f / 3, 1e-6f, 1e-9f, 1.0f + 0x1p-11f, 12345.678f,
                           INFINITY, -INFINITY, NAN};
  size_t ns = sizeof special / sizeof special[0], n = (size_t)b.n_lv * b.n_tx;
  uint32_t rnd = 12345;
  for (size_t i = 0; i < n; i++) {
    if (i < 4 * ns) {
      b.m[i] = special[i % ns];
      continue;
    }
    rnd = rnd * 1664525u + 1013904223u;
    double mag = ldexp(1.0 + (rnd >> 8) / 16777216.0, (int)(rnd % 40) - 24); /* 2^-24 .. 2^16 */
    if (mag >= 65504) mag = 60000;
    b.m[i] = (float)((rnd & 0x10) ? -mag : mag);
  }
  char *dir = tu_path(tmp, "half.btf.d");
  CHECK_MSG(btf_store_save(dir, &b, BTF_PIXEL_HALF, &e) == 0, "%s", e.msg);
  CHECK_MSG(btf_store_load(dir, &c, &e) == 0, "%s", e.msg);
  int bad = 0, exact = 0;
  for (size_t i = 0; i < n && c.m; i++) {
    float want = tu_half_round(b.m[i]), got = c.m[i];
    if (isnan(want) ? !isnan(got) : (memcmp(&want, &got, 4) != 0)) {
      if (bad++ < 5) fprintf(stderr, "half: %.9g stored as %.9g, want %.9g\n", b.m[i], got, want);
    }
    if (got == b.m[i]) exact++;
  }
  CHECK_MSG(bad == 0, "%d of %zu HALF values differ from correct rounding", bad, n);
  CHECK(c.m && c.m[2] == 1.0f && c.m[4] == 65504.0f && c.m[5] == 65504.0f && c.m[7] == 0x1p-24f);
  CHECK(c.m && isinf(c.m[15]) && c.m[15] > 0 && isinf(c.m[16]) && c.m[16] < 0 && isnan(c.m[17]));
  CHECK(c.m && signbit(c.m[1]) && c.m[1] == 0);
  btf_data_free(&c);

  /* a HALF store is about half the size of a FLOAT one */
  char *v = tu_path(dir, "views/r00_c00.exr");
  long hs = tu_file_size(v);
  CHECK(hs > 0 && hs < (long)(rig->n_led * btf_rig_n_tx(rig) * 4 * 0.75));

  /* overflow: refused, with the place named, instead of storing Inf */
  btf_store_t *s;
  CHECK(btf_store_create(dir, rig, BTF_PIXEL_HALF, NULL, NULL, &s, &e) == 0);
  float *blk = btf_data_view(&b, 0, 0);
  for (size_t i = 0; i < (size_t)rig->n_led * b.n_tx; i++)
    if (!isfinite(blk[i])) blk[i] = 1;
  CHECK_MSG(btf_store_write_view(s, 0, 0, blk, &e) == 0, "%s", e.msg);
  float keep = blk[5 * b.n_tx + 7];
  blk[5 * b.n_tx + 7] = 70000.0f; /* LED 5, texel (2,0), channel G */
  e.msg[0] = 0;
  CHECK(btf_store_write_view(s, 0, 1, blk, &e) == BTF_ERANGE);
  CHECK_MSG(strstr(e.msg, "HALF") && strstr(e.msg, "LED 5") && strstr(e.msg, "(2,0)"), "%s", e.msg);
  blk[5 * b.n_tx + 7] = -65520.0f;
  CHECK(btf_store_write_view(s, 0, 1, blk, &e) == BTF_ERANGE);
  blk[5 * b.n_tx + 7] = 65519.0f; /* rounds to 65504: fine */
  CHECK(btf_store_write_view(s, 0, 1, blk, &e) == 0);
  blk[5 * b.n_tx + 7] = keep;
  btf_store_discard(s);
  btf_data_free(&b);
  free(dir);
  free(v);
}

static void test_incomplete_and_corrupt(const char *tmp, const btf_rig_t *rig)
{
  btf_data_t b;
  btf_error_t e = {0};
  btf_store_t *s;
  CHECK(btf_data_alloc(&b, rig, "x") == 0);
  fill_known(&b);
  char *dir = tu_path(tmp, "inc.btf.d");
  char *json = tu_path(dir, "btf.json");

  /* a writer that stops early leaves no btf.json, and the reader refuses */
  CHECK(btf_store_create(dir, rig, BTF_PIXEL_FLOAT, NULL, NULL, &s, &e) == 0);
  CHECK(btf_store_write_view(s, 0, 0, btf_data_view(&b, 0, 0), &e) == 0);
  CHECK(btf_store_write_view(s, 1, 2, btf_data_view(&b, 1, 2), &e) == 0);
  CHECK(btf_store_write_view(s, 9, 0, btf_data_view(&b, 0, 0), &e) == BTF_ERANGE);
  CHECK(btf_store_close(s, &e) == BTF_ESTATE && strstr(e.msg, "not written"));
  CHECK(tu_file_size(json) < 0);
  s = (btf_store_t *)1;
  CHECK(btf_store_open(dir, &s, &e) == BTF_EFORMAT && s == NULL);
  CHECK_MSG(strstr(e.msg, "incomplete") && strstr(e.msg, "btf.json"), "%s", e.msg);
  btf_data_t c0;
  CHECK(btf_store_load(dir, &c0, &e) == BTF_EFORMAT && c0.m == NULL);
  /* discard: same */
  CHECK(btf_store_create(dir, rig, BTF_PIXEL_FLOAT, NULL, NULL, &s, &e) == 0);
  btf_store_discard(s);
  CHECK(tu_file_size(json) < 0);
  char *nodir = tu_path(tmp, "nothing.btf.d");
  CHECK(btf_store_open(nodir, &s, &e) == BTF_ENOTFOUND);
  CHECK(btf_store_create(dir, rig, 7, NULL, NULL, &s, &e) == BTF_EINVAL);
  CHECK(btf_store_create(dir, rig, BTF_PIXEL_FLOAT, NULL, "[1]", &s, &e) == BTF_EINVAL);

  /* complete, then a view goes missing */
  CHECK_MSG(btf_store_save(dir, &b, BTF_PIXEL_FLOAT, &e) == 0, "%s", e.msg);
  CHECK(btf_store_open(dir, &s, &e) == 0);
  if (s) btf_store_close(s, NULL);
  char *v12 = tu_path(dir, "views/r01_c02.exr"), *save = tu_path(tmp, "r01_c02.save");
  CHECK(tu_copy(v12, save) == 0);
  unlink(v12);
  CHECK(btf_store_open(dir, &s, &e) == BTF_EFORMAT);
  CHECK_MSG(strstr(e.msg, "r01_c02") && strstr(e.msg, "missing"), "%s", e.msg);

  /* re-creating a store removes the old btf.json at once */
  CHECK(btf_store_create(dir, rig, BTF_PIXEL_FLOAT, NULL, NULL, &s, &e) == 0);
  CHECK(tu_file_size(json) < 0);
  btf_store_discard(s);
  CHECK_MSG(btf_store_save(dir, &b, BTF_PIXEL_FLOAT, &e) == 0, "%s", e.msg);
  CHECK(tu_copy(v12, save) == 0);
  long size = tu_file_size(v12);

  /* truncated view: header may parse, pixels must not: an error, not a crash */
  for (int k = 0; k < 4; k++) {
    long cut = k == 0 ? size - 1 : k == 1 ? size / 2 : k == 2 ? 300 : 0;
    CHECK(truncate(v12, cut) == 0);
    btf_data_t c;
    e.msg[0] = 0;
    int rc = btf_store_load(dir, &c, &e);
    CHECK_MSG(rc != 0 && e.msg[0], "truncated to %ld: rc %d", cut, rc);
    CHECK_MSG(strstr(e.msg, "r01_c02"), "message does not name the file: %s", e.msg);
    CHECK(tu_copy(save, v12) == 0);
  }
  /* not an EXR at all */
  FILE *f = fopen(v12, "wb");
  for (int i = 0; i < 5000; i++) fputc((i * 7919) & 255, f);
  fclose(f);
  CHECK(btf_store_open(dir, &s, &e) == BTF_EFORMAT && strstr(e.msg, "r01_c02"));
  CHECK(tu_copy(save, v12) == 0);

  /* random corruption: any outcome but a crash; errors carry a message */
  uint32_t rnd = 7;
  int errors = 0, ok = 0;
  for (int it = 0; it < 150; it++) {
    CHECK(tu_copy(save, v12) == 0);
    f = fopen(v12, "r+b");
    int nflip = 1 + it % 8;
    for (int j = 0; j < nflip; j++) {
      rnd = rnd * 1664525u + 1013904223u;
      long at = it < 100 ? (long)(rnd % 4000) : (long)(rnd % size); /* mostly the header */
      fseek(f, at, SEEK_SET);
      fputc((int)(rnd >> 24), f);
    }
    fclose(f);
    btf_data_t c;
    e.msg[0] = 0;
    int rc = btf_store_load(dir, &c, &e);
    if (rc) {
      errors++;
      CHECK(e.msg[0] != 0);
    } else {
      ok++;
      btf_data_free(&c);
    }
  }
  fprintf(stderr, "corruption: %d refused, %d read\n", errors, ok);
  CHECK(errors > 0);
  CHECK(tu_copy(save, v12) == 0);
  CHECK(btf_store_open(dir, &s, &e) == 0);
  if (s) btf_store_close(s, NULL);

  /* wrong channel sets and sizes */
  CHECK(write_raw_view(v12, 8, 8, 23, NULL, BTF__EXR_FLOAT) == 0); /* an LED short */
  CHECK(btf_store_open(dir, &s, &e) == BTF_EMISMATCH);
  CHECK_MSG(strstr(e.msg, "channels"), "%s", e.msg);
  CHECK(write_raw_view(v12, 8, 8, 24, "=L099.R", BTF__EXR_FLOAT) == 0); /* right count, wrong set */
  CHECK(btf_store_open(dir, &s, &e) == BTF_EMISMATCH && strstr(e.msg, "L099.R"));
  CHECK(write_raw_view(v12, 8, 8, 24, "=L023.X", BTF__EXR_FLOAT) == 0);
  CHECK(btf_store_open(dir, &s, &e) == BTF_EMISMATCH);
  CHECK(write_raw_view(v12, 8, 8, 24, "A", BTF__EXR_FLOAT) == 0); /* an extra channel */
  CHECK(btf_store_open(dir, &s, &e) == BTF_EMISMATCH);
  CHECK(write_raw_view(v12, 8, 7, 24, NULL, BTF__EXR_FLOAT) == 0); /* wrong size */
  CHECK(btf_store_open(dir, &s, &e) == BTF_EMISMATCH && strstr(e.msg, "8x7"));
  CHECK(write_raw_view(v12, 8, 8, 24, NULL, BTF__EXR_HALF) == 0); /* HALF views are fine */
  CHECK_MSG(btf_store_open(dir, &s, &e) == 0, "%s", e.msg);
  if (s) btf_store_close(s, NULL);
  CHECK(tu_copy(save, v12) == 0);

  /* btf.json: wrong format, future version, garbage */
  char *jsave = tu_path(tmp, "btf.json.save");
  CHECK(tu_copy(json, jsave) == 0);
  f = fopen(json, "w");
  fputs("{\"format\":\"something-else\",\"version\":1,\"pixel\":\"float\",\"rig\":{}}", f);
  fclose(f);
  CHECK(btf_store_open(dir, &s, &e) == BTF_EFORMAT && strstr(e.msg, "something-else"));
  f = fopen(json, "w");
  fputs("{\"format\":\"btfd-stored-btf\",\"version\":2,\"pixel\":\"float\",\"rig\":{}}", f);
  fclose(f);
  CHECK(btf_store_open(dir, &s, &e) == BTF_EUNSUPPORTED);
  f = fopen(json, "w");
  fputs("{\"format\":\"btfd-stored-btf\",\"version\":1,\"pixel\":\"float\",\"rig\":{\"n_led\":1}}", f);
  fclose(f);
  CHECK(btf_store_open(dir, &s, &e) == BTF_EFORMAT);
  f = fopen(json, "w");
  fputs("{\"format\":", f);
  fclose(f);
  CHECK(btf_store_open(dir, &s, &e) == BTF_EFORMAT);
  CHECK(tu_copy(jsave, json) == 0);
  CHECK(btf_store_open(dir, &s, &e) == 0);
  if (s) btf_store_close(s, NULL);

  btf_data_free(&b);
  free(dir);
  free(json);
  free(nodir);
  free(v12);
  free(save);
  free(jsave);
}

int main(void)
{
  btf_rig_t rig;
  btf_error_t e = {0};
  char *tmp = tu_tmpdir("store");
  CHECK(btf_rig_preset(&rig, "tiny", &e) == 0);
  test_float_round_trip(tmp, &rig);
  test_half(tmp, &rig);
  test_incomplete_and_corrupt(tmp, &rig);
  btf_rig_free(&rig);
  tu_rm_rf(tmp);
  free(tmp);
  return check_result("store");
}
