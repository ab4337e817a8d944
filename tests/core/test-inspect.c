/* test-inspect.c — btf_inspect_* against damage of known size, each put
 * into one view of a clean positive BTF at `tiny` (issue 24's table): the
 * counts must be exactly what was put in, the damaged view must be the one
 * named, and the clean BTF must come out clean. The stored path (read view
 * by view) must agree with the in-memory one. */
#include "check.h"
#include "core/core.h"
#include "util.h"

static void fill_clean(btf_data_t *b)
{
  const btf_rig_t *r = &b->rig;
  for (int lv = 0; lv < b->n_lv; lv++) {
    int rot, cam, led;
    btf_rig_lv_split(r, lv, &rot, &cam, &led);
    const double g = 1 + 0.3 * cos(rot + 2.0 * cam); /* views differ by up to 1.9x */
    for (int c = 0; c < b->n_tx; c++) {
      const double s = sin(0.37 * led + 0.11 * c);
      b->m[(size_t)lv * b->n_tx + c] = (float)(0.05 * g * (1 + 0.8 * s * s));
    }
  }
}

static float *view(btf_data_t *b, int rot, int cam) { return btf_data_view(b, rot, cam); }

/* runs CMD, returns its output (stdout and stderr; caller frees) */
static char *run(const char *cmd)
{
  FILE *p = popen(cmd, "r");
  if (!p) return NULL;
  size_t n = 0, cap = 1 << 16;
  char *buf = malloc(cap);
  size_t k;
  while (buf && (k = fread(buf + n, 1, cap - 1 - n, p)) > 0) n += k;
  pclose(p);
  if (buf) buf[n] = 0;
  return buf;
}

int main(int argc, char **argv)
{
  btf_rig_t rig;
  btf_error_t err = {0};
  CHECK(btf_rig_preset(&rig, "tiny", &err) == 0);
  btf_data_t b;
  CHECK(btf_data_alloc(&b, &rig, "inspect") == 0);
  const size_t per = (size_t)rig.n_led * b.n_tx;
  btf_inspect_t in;

  fill_clean(&b);
  CHECK(btf_inspect_data(&b, &in, &err) == 0);
  CHECK(in.entries == (long long)b.n_lv * b.n_tx && in.views == 12);
  CHECK(!in.nan && !in.inf && !in.negative && !in.zero && !in.hot);
  CHECK(!in.dead_views && !in.scaled_views && !in.n_flagged && !btf_inspect_flawed(&in));
  CHECK(in.median > 0.05 && in.median < 0.2);
  const double med = in.median;

  /* 5% of one view's entries at -0.05 x median (noise after black level) */
  float *v = view(&b, 1, 2);
  long long put = 0;
  for (size_t i = 0; i < per; i += 20, put++) v[i] = (float)(-0.05 * med);
  CHECK(btf_inspect_data(&b, &in, &err) == 0);
  CHECK_EQ(in.negative, put);
  CHECK(btf_inspect_flawed(&in));
  CHECK_NEAR(in.neg_median_rel, 0.05, 0.005);
  CHECK(!in.dead_views && !in.scaled_views);

  /* 200 entries at -(|x| + 1) */
  fill_clean(&b);
  for (int i = 0; i < 200; i++) v[i * 7] = -(fabsf(v[i * 7]) + 1);
  CHECK(btf_inspect_data(&b, &in, &err) == 0);
  CHECK_EQ(in.negative, 200);
  CHECK(in.neg_max_rel > 1 / med * 0.99);

  /* the whole view zero: a dead camera, named */
  fill_clean(&b);
  memset(v, 0, sizeof(float) * per);
  CHECK(btf_inspect_data(&b, &in, &err) == 0);
  CHECK(in.zero == (long long)per && in.dead_views == 1 && in.scaled_views == 0);
  CHECK(in.n_flagged == 1 && in.flagged[0] == 1 * rig.n_cam + 2 && in.flagged_ratio[0] == 0);
  char *j0 = btf_inspect_json(&in);
  CHECK(j0 && strstr(j0, "\"view\":\"r01_c02\"") && strstr(j0, "\"dead_views\":1"));
  free(j0);

  /* the whole view x 1e8: a wrong exposure scale, and not its neighbours */
  fill_clean(&b);
  for (size_t i = 0; i < per; i++) v[i] *= 1e8f;
  CHECK(btf_inspect_data(&b, &in, &err) == 0);
  CHECK(in.scaled_views == 1 && in.dead_views == 0);
  CHECK(in.n_flagged == 1 && in.flagged[0] == 1 * rig.n_cam + 2 && in.flagged_ratio[0] > 1e7);
  /* x 1/100: off-scale, not dead */
  fill_clean(&b);
  for (size_t i = 0; i < per; i++) v[i] *= 0.01f;
  CHECK(btf_inspect_data(&b, &in, &err) == 0);
  CHECK(in.scaled_views == 1 && in.dead_views == 0 && in.flagged_ratio[0] < 0.02);

  /* 200 NaN and 200 +Inf: counted, never silently dropped */
  fill_clean(&b);
  for (int i = 0; i < 200; i++) v[i] = NAN, v[1000 + i] = INFINITY;
  CHECK(btf_inspect_data(&b, &in, &err) == 0);
  CHECK_EQ(in.nan, 200);
  CHECK_EQ(in.inf, 200);
  CHECK(btf_inspect_flawed(&in));
  CHECK(!in.dead_views && !in.scaled_views && !in.hot);

  /* 5 hot entries at 1e4 x max */
  fill_clean(&b);
  float mx = 0;
  for (size_t i = 0; i < (size_t)b.n_lv * b.n_tx; i++) mx = b.m[i] > mx ? b.m[i] : mx;
  for (int i = 0; i < 5; i++) v[100 + 31 * i] = 1e4f * mx;
  CHECK(btf_inspect_data(&b, &in, &err) == 0);
  CHECK_EQ(in.hot, 5);
  CHECK(!in.scaled_views && !in.dead_views);

  /* stored: the same counts, read view by view */
  for (int i = 0; i < 50; i++) v[2000 + i] = -0.5f;
  memset(view(&b, 3, 0), 0, sizeof(float) * per);
  btf_inspect_t mem;
  CHECK(btf_inspect_data(&b, &mem, &err) == 0);
  char *tmp = tu_tmpdir("inspect");
  char *dir = tu_path(tmp, "x.btf.d");
  CHECK_MSG(btf_store_save(dir, &b, BTF_PIXEL_FLOAT, &err) == 0, "%s", err.msg);
  CHECK_MSG(btf_inspect_store(dir, &in, &err) == 0, "%s", err.msg);
  CHECK(in.entries == mem.entries && in.negative == mem.negative && in.hot == mem.hot);
  CHECK(in.zero == mem.zero && in.dead_views == 1 && mem.dead_views == 1);
  CHECK(in.n_flagged == 1 && in.flagged[0] == 3 * rig.n_cam);
  CHECK(btf_inspect_store("/nonexistent/x.btf.d", &in, &err) != 0);
  /* the counts into the store's provenance (btf import), the rest kept */
  char *js = btf_inspect_json(&in);
  CHECK(js != NULL);
  CHECK_MSG(btf_store_amend_provenance(dir, "inspection", js, &err) == 0, "%s", err.msg);
  free(js);
  btf_store_t *st;
  CHECK(btf_store_open(dir, &st, &err) == 0);
  const char *pv = btf_store_provenance(st);
  CHECK(pv && strstr(pv, "\"inspection\"") && strstr(pv, "\"dead_views\":1") &&
        strstr(pv, "\"r03_c00\""));
  btf_store_discard(st);
  CHECK(btf_store_amend_provenance(dir, "inspection", "{not json", &err) == BTF_EINVAL);
  CHECK(btf_store_amend_provenance(tmp, "inspection", "1", &err) != 0); /* no store there */
  /* the command line says it: btf info, and btf train over a database
   * holding this flawed BTF and a clean one */
  if (argc > 1) {
    char cmd[4096];
    snprintf(cmd, sizeof cmd, "'%s' info '%s' 2>&1", argv[1], dir);
    char *out = run(cmd);
    CHECK_MSG(out && strstr(out, "12: 1 dead, 0 off-scale") && strstr(out, "r03_c00 0x") &&
              strstr(out, " 50 negative") && strstr(out, "verdict:    flawed"),
              "btf info: %s", out ? out : "(no output)");
    if (out) fputs(out, stdout);
    free(out);
    char *db = tu_path(tmp, "db"), *clean = tu_path(db, "y.btf.d");
    mkdir(db, 0755);
    fill_clean(&b);
    CHECK(btf_store_save(clean, &b, BTF_PIXEL_FLOAT, &err) == 0);
    snprintf(cmd, sizeof cmd,
             "cp -r '%s' '%s/' && '%s' train --db '%s' --rank 4 --dims 8 --out '%s/b.exr' 2>&1",
             dir, db, argv[1], db, tmp);
    out = run(cmd);
    CHECK_MSG(out && strstr(out, "  x: inspection: 0 NaN, 0 Inf, 50 negative, 5 hot entries; 1 dead and 0 "
                              "off-scale views of 12") &&
              strstr(out, "  y: inspection: clean"), "btf train: %s", out ? out : "(no output)");
    free(out);
    free(db), free(clean);
  }
  tu_rm_rf(tmp);
  free(dir), free(tmp);
  btf_data_free(&b);
  btf_rig_free(&rig);
  return check_result("inspect");
}
