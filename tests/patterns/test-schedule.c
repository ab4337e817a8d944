/* test-schedule.c — step order (rotations grouped, turntable walk equal to a
 * brute-force optimum over all visiting orders), predicted time against a
 * hand sum, the exposure hook, JSON round trip, strict reader errors, the
 * rows of S M U of a step against an independent sum. */
#include "check.h"
#include "patterns/patterns.h"

#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static double circ(double a, double b)
{
  double x = fmod(fabs(a - b), 360.0);
  return x > 180 ? 360 - x : x;
}

/* the placeholder timing model by hand (defaults: LED switch 0.01 s, one
 * 0.1 s exposure, readout 0.05 s; a move |Δ| / 10 °/s + 1 s settle) */
static double hand_time(const btf_rig_t *rig, const btf_schedule_t *s)
{
  double t = 0, at = 0;
  for (int i = 0; i < s->n_steps; i++) {
    double a = rig->rot_deg[s->steps[i].rot], mv = circ(at, a);
    t += 0.01 + 0.1 + 0.05 + (mv > 0 ? mv / 10 + 1 : 0);
    at = a;
  }
  return t;
}

/* brute force: min over all permutations of the walk from 0° */
static double best_walk(const double *ang, int n)
{
  int p[8];
  for (int i = 0; i < n; i++)
    p[i] = i;
  double best = INFINITY;
  while (1) {
    double t = 0, at = 0;
    for (int i = 0; i < n; i++) {
      t += circ(at, ang[p[i]]);
      at = ang[p[i]];
    }
    if (t < best)
      best = t;
    /* next permutation */
    int i = n - 2;
    while (i >= 0 && p[i] > p[i + 1])
      i--;
    if (i < 0)
      break;
    int j = n - 1;
    while (p[j] < p[i])
      j--;
    int tmp = p[i];
    p[i] = p[j];
    p[j] = tmp;
    for (int a = i + 1, b = n - 1; a < b; a++, b--)
      tmp = p[a], p[a] = p[b], p[b] = tmp;
  }
  return best;
}

static int expo(void *user, const btf_rig_t *rig, const btf_code_t *code, int rot, int pat,
                double *e, int *n)
{
  (*(int *)user)++;
  *n = 3;
  e[0] = 0.01 * (1 + pat % 3);
  e[1] = 4 * e[0];
  e[2] = 16 * e[0];
  return 0;
}

static char *slurp(const char *path)
{
  FILE *f = fopen(path, "rb");
  fseek(f, 0, SEEK_END);
  long n = ftell(f);
  rewind(f);
  char *b = malloc(n + 1);
  b[fread(b, 1, n, f)] = 0;
  fclose(f);
  return b;
}

/* replace the first occurrence of a by b in t, parse, expect rc and msg */
static void bad(const char *t, const char *a, const char *b, int rc, const char *msg)
{
  const char *at = strstr(t, a);
  CHECK_MSG(at != NULL, "pattern %s not in the file", a);
  if (!at)
    return;
  size_t n = strlen(t) + strlen(b) + 1;
  char *u = malloc(n);
  memcpy(u, t, at - t);
  strcpy(u + (at - t), b);
  strcat(u, at + strlen(a));
  btf_schedule_t s;
  btf_error_t e = {0};
  int r = btf_sched_from_json(u, &s, &e);
  CHECK_MSG(r == rc && strstr(e.msg, msg), "%s -> %s: rc %d msg '%s'", a, b, r, e.msg);
  free(u);
}

int main(void)
{
  btf_error_t e;
  btf_rig_t rig = {0};
  CHECK(btf_rig_preset(&rig, "small", &e) == 0);
  btf_code_t code;
  CHECK(btf_code_smatrix(198, &code, &e) == 0);

  /* walk optimality on random subsets of the 12 rotations (30° apart) and
   * on irregular angles */
  uint64_t rs = 12345;
  for (int t = 0; t < 200; t++) {
    int n = 1 + t % 7, rots[8];
    double ang[8];
    btf_rig_t r2;
    CHECK(btf_rig_copy(&r2, &rig) == 0);
    if (t % 2)
      for (int i = 0; i < r2.n_rot; i++) {
        rs = rs * 6364136223846793005ULL + 1442695040888963407ULL;
        r2.rot_deg[i] = (double)(rs >> 40) / (1 << 24) * 720 - 360;
      }
    for (int i = 0; i < n; i++) {
      rs = rs * 6364136223846793005ULL + 1442695040888963407ULL;
      rots[i] = (int)((rs >> 33) % 12);
    }
    int m = 0;
    for (int i = 0; i < n; i++) {
      int dup = 0;
      for (int j = 0; j < i; j++)
        dup |= rots[j] == rots[i];
      if (!dup)
        ang[m++] = r2.rot_deg[rots[i]];
    }
    double tr;
    int got = btf_sched_order(&r2, rots, n, &tr);
    CHECK(got == m);
    double bw = best_walk(ang, m);
    CHECK_MSG(fabs(tr - bw) < 1e-9, "walk %.6f vs brute force %.6f (n %d)", tr, bw, m);
    double w = 0, at = 0;
    for (int i = 0; i < got; i++) {
      w += circ(at, r2.rot_deg[rots[i]]);
      at = r2.rot_deg[rots[i]];
    }
    CHECK_NEAR(w, tr, 1e-9);
    btf_rig_free(&r2);
  }

  /* build: grouped by rotation, patterns ascending, predicted time by hand */
  btf_sample_t smp[] = {{5, 10}, {0, 3}, {11, 7}, {5, 2}, {1, 100}, {11, 0}, {0, 198}};
  int ns = 7;
  btf_sched_opts_t o;
  btf_sched_opts_default(&o);
  btf_schedule_t s;
  CHECK(btf_sched_build(&rig, &code, smp, ns, 0.01, 42.5, 0xabcdefULL, &o, &s, &e) == 0);
  CHECK(s.n_steps == 7);
  int ok = 1;
  for (int i = 1; i < s.n_steps; i++) {
    if (s.steps[i].rot == s.steps[i - 1].rot)
      ok &= s.steps[i].pat > s.steps[i - 1].pat;
    else
      for (int j = 0; j < i - 1; j++)
        ok &= s.steps[j].rot != s.steps[i].rot; /* a rotation is never revisited */
  }
  CHECK(ok);
  {
    CHECK_NEAR(s.predicted_s, hand_time(&rig, &s), 1e-12);
    /* rotations {0,1,5,11}: 0 free, then 11 (-30), back to 1, 5: 30+60+120 */
    double tr;
    int rr[4] = {0, 1, 5, 11};
    btf_sched_order(&rig, rr, 4, &tr);
    CHECK_NEAR(tr, 210, 1e-9);
  }
  CHECK(s.rig_fp == btf_rig_fingerprint(&rig) && s.basis_fp == 0xabcdefULL);

  /* passes: 2 walks of the route, the second back; pass p takes patterns
   * p, p+2, ... (ascending) of each rotation. The route from 0° is 11, 0,
   * 1, 5 (210°, tied with 0, 11, 1, 5; checked first). Written out by hand
   * from the samples: rotation 0 has patterns {3, 198}, 1 {100}, 5 {2, 10},
   * 11 {0, 7}. */
  {
    int route[7];
    for (int i = 0; i < ns; i++) route[i] = smp[i].rot;
    CHECK(btf_sched_order(&rig, route, ns, NULL) == 4);
    CHECK(route[0] == 11 && route[1] == 0 && route[2] == 1 && route[3] == 5);
    btf_sched_opts_t o2 = o;
    o2.passes = 2;
    btf_schedule_t s2;
    CHECK(btf_sched_build(&rig, &code, smp, ns, 0.01, 42.5, 1, &o2, &s2, &e) == 0);
    const int want[][2] = {{11, 0}, {0, 3}, {1, 100}, {5, 2}, /* pass 1: 11 -> 0 -> 1 -> 5 */
                           {5, 10}, {0, 198}, {11, 7}};       /* pass 2: back, 1 has none */
    CHECK(s2.n_steps == 7);
    int same = 1;
    for (int i = 0; i < 7 && s2.n_steps == 7; i++)
      same &= s2.steps[i].rot == want[i][0] && s2.steps[i].pat == want[i][1];
    CHECK_MSG(same, "two-pass order differs from the hand-written one");
    CHECK_NEAR(s2.predicted_s, hand_time(&rig, &s2), 1e-12);
    CHECK(s2.predicted_s > s.predicted_s); /* the way back costs moves */
    btf_sched_free(&s2);
    /* more passes than any rotation has patterns: the extra passes are
     * empty, every sample still once; passes <= 1 is one pass */
    o2.passes = 8;
    CHECK(btf_sched_build(&rig, &code, smp, ns, 0.01, 42.5, 1, &o2, &s2, &e) == 0);
    int seen = 0;
    for (int i = 0; i < ns; i++)
      for (int k = 0; k < s2.n_steps; k++)
        seen += s2.steps[k].rot == smp[i].rot && s2.steps[k].pat == smp[i].pat;
    CHECK(s2.n_steps == ns && seen == ns);
    btf_sched_free(&s2);
    o2.passes = 0;
    CHECK(btf_sched_build(&rig, &code, smp, ns, 0.01, 42.5, 1, &o2, &s2, &e) == 0);
    same = 1;
    for (int i = 0; i < ns; i++)
      same &= s2.steps[i].rot == s.steps[i].rot && s2.steps[i].pat == s.steps[i].pat;
    CHECK(same);
    btf_sched_free(&s2);
  }

  /* round trip */
  char path[] = "/tmp/btf-sched-XXXXXX";
  int fd = mkstemp(path);
  close(fd);
  CHECK(btf_sched_write(path, &s, &e) == 0);
  btf_schedule_t r;
  CHECK(btf_sched_read(path, &r, &e) == 0);
  CHECK(r.n_steps == s.n_steps && r.n_pat == 199 && r.n_led == 198 && r.n_rot == 12);
  CHECK(r.lambda == s.lambda && r.kappa == s.kappa && r.predicted_s == s.predicted_s);
  CHECK(r.rig_fp == s.rig_fp && r.basis_fp == s.basis_fp && !strcmp(r.code_name, code.name));
  CHECK(memcmp(r.P, code.P, sizeof(float) * 199 * 198) == 0);
  ok = 1;
  for (int i = 0; i < s.n_steps; i++)
    ok &= r.steps[i].rot == s.steps[i].rot && r.steps[i].pat == s.steps[i].pat &&
          r.steps[i].n_exp == 1 && r.steps[i].exposures_s[0] == 0.1;
  CHECK(ok);
  btf_sched_free(&r);

  /* strict reader */
  char *txt = slurp(path);
  CHECK(btf_sched_from_json(txt, &r, &e) == 0);
  btf_sched_free(&r);
  bad(txt, "\"version\": 1", "\"version\": 2", BTF_EUNSUPPORTED, "version 2");
  bad(txt, "\"format\": \"btfd-schedule\"", "\"format\": \"x\"", BTF_EFORMAT, "format");
  bad(txt, "\"rotation\": 11", "\"rotation\": 12", BTF_ERANGE, "rotation 12 not in 0..11");
  bad(txt, "\"pattern\": 198", "\"pattern\": 199", BTF_ERANGE, "pattern 199");
  bad(txt, "\"exposures_s\": [\n    0.10000000000000001\n   ]",
      "\"exposures_s\": [-1]", BTF_ERANGE, "exposures_s[0]");
  bad(txt, "\"exposures_s\": [\n    0.10000000000000001\n   ]",
      "\"exposures_s\": []", BTF_ERANGE, "0 exposures");
  bad(txt, "\"n_led\": 198", "\"n_led\": 198, \"extra\": 1", BTF_EFORMAT, "unknown key \"extra\"");
  bad(txt, "\"n_led\": 198,", "", BTF_EFORMAT, "missing \"n_led\"");
  bad(txt, "\"rig_fingerprint\": \"", "\"rig_fingerprint\": \"z", BTF_EFORMAT, "rig_fingerprint");
  bad(txt, "[\n   0,\n", "[\n   0,\n   0,\n", BTF_EFORMAT, "patterns[0][1]");
  bad(txt, "\"kappa\": 42.5", "\"kappa\": \"x\"", BTF_EFORMAT, "kappa");
  bad(txt, "\"steps\": [", "\"steps\": 3, \"x\": [", BTF_EFORMAT, "");
  bad(txt, "}", "", BTF_EFORMAT, "JSON");
  free(txt);
  CHECK(btf_sched_read("/nonexistent/x.json", &r, &e) == BTF_EIO);
  /* the steps' predicted brightness (sim.h's auto exposure): written only
   * when present, read back to the bit, part of the fingerprint only when
   * present (a schedule without it keeps its fingerprint), and refused
   * unless it is [max, low] with both > 0 */
  {
    const uint64_t fp0 = btf_sched_fingerprint(&s);
    for (int i = 0; i < s.n_steps; i++)
      s.steps[i].pred_max = 0.5 + 0.1 * i, s.steps[i].pred_low = 1e-4 * (i + 1);
    CHECK(btf_sched_fingerprint(&s) != fp0);
    CHECK(btf_sched_write(path, &s, &e) == 0);
    CHECK(btf_sched_read(path, &r, &e) == 0);
    ok = r.n_steps == s.n_steps;
    for (int i = 0; ok && i < s.n_steps; i++)
      ok = r.steps[i].pred_max == s.steps[i].pred_max && r.steps[i].pred_low == s.steps[i].pred_low;
    CHECK(ok);
    CHECK(btf_sched_fingerprint(&r) == btf_sched_fingerprint(&s));
    btf_sched_free(&r);
    char *tb = slurp(path);
    bad(tb, "\"brightness\": [\n    0.5,", "\"brightness\": [\n    -0.5,", BTF_EFORMAT,
        "steps[0].brightness");
    bad(tb, "\"brightness\": [\n    0.5,", "\"brightness\": [\n    0.5, 1,", BTF_EFORMAT,
        "brightness");
    free(tb);
    for (int i = 0; i < s.n_steps; i++) s.steps[i].pred_max = s.steps[i].pred_low = NAN;
    CHECK(btf_sched_fingerprint(&s) == fp0);
  }
  remove(path);
  btf_sched_free(&s);

  /* exposure hook: called once per step, brackets kept; time sums them */
  int calls = 0;
  o.exposure = expo;
  o.exposure_user = &calls;
  CHECK(btf_sched_build(&rig, &code, smp, ns, 0.01, 42.5, 1, &o, &s, &e) == 0);
  CHECK(calls == ns);
  double texp = 0;
  for (int i = 0; i < s.n_steps; i++) {
    CHECK(s.steps[i].n_exp == 3);
    texp += s.steps[i].exposures_s[0] * 21 + 3 * 0.05;
  }
  {
    btf_schedule_t s0;
    btf_sched_opts_t o0;
    btf_sched_opts_default(&o0);
    o0.fixed_exposure_s = 1e-300; /* isolates the non-exposure time */
    CHECK(btf_sched_build(&rig, &code, smp, ns, 0, 0, 1, &o0, &s0, &e) == 0);
    CHECK_NEAR(s.predicted_s, s0.predicted_s - ns * 0.05 + texp, 1e-9);
    btf_sched_free(&s0);
  }
  btf_sched_free(&s);

  /* rows of S M U: against an independent float64 sum over the pattern's
   * lit LEDs of U[lv(rot, cam, led)], and against btf_select_rows (select.c,
   * sigma = ones) for every step */
  {
    const int d = 5;
    int n_lv = btf_rig_n_lv(&rig);
    float *U = malloc(sizeof(float) * n_lv * d), *a = malloc(sizeof(float) * rig.n_cam * d);
    double *ar = malloc(sizeof(double) * rig.n_cam * d);
    uint64_t x = 77;
    for (int i = 0; i < n_lv * d; i++) {
      x = x * 6364136223846793005ULL + 1442695040888963407ULL;
      U[i] = (float)((double)(x >> 11) / 9007199254740992.0 - 0.5);
    }
    btf_sched_opts_default(&o);
    CHECK(btf_sched_build(&rig, &code, smp, ns, 0, 0, 1, &o, &s, &e) == 0);
    double worst = 0, worst_sel = 0;
    for (int k = 0; k < s.n_steps; k++) {
      CHECK(btf_sched_rows(&s, &rig, U, d, k, a, &e) == 0);
      int rot = s.steps[k].rot, pat = s.steps[k].pat, lit = 0;
      for (int cam = 0; cam < rig.n_cam; cam++)
        for (int j = 0; j < d; j++) {
          double sum = 0;
          for (int led = 0; led < rig.n_led; led++)
            if (code.P[pat * rig.n_led + led] != 0) {
              sum += U[((rot * rig.n_cam + cam) * rig.n_led + led) * d + j];
              lit += cam == 0 && j == 0;
            }
          double dv = fabs(a[cam * d + j] - sum);
          if (dv > worst) worst = dv;
        }
      CHECK(lit >= 99); /* an S-matrix row lights about half the LEDs */
      btf_sample_t one = {rot, pat};
      CHECK(btf_select_rows(&rig, U, NULL, d, &code, &one, 1, ar, &e) == 0);
      for (int i = 0; i < rig.n_cam * d; i++)
        if (fabs(a[i] - ar[i]) > worst_sel) worst_sel = fabs(a[i] - ar[i]);
    }
    /* one float32 rounding of sums of ~100 terms in (-0.5, 0.5): |sum| < 50 */
    CHECK_MSG(worst < 50 * 6e-8, "rows differ from the hand sum by %g", worst);
    CHECK_MSG(worst_sel < 50 * 6e-8, "rows differ from btf_select_rows by %g", worst_sel);
    /* schedule fingerprint: an independent FNV-1a over the documented
     * bytes; any step's exposure changes it */
    {
      uint64_t h = 14695981039346656037ULL;
      const uint8_t *b;
#define HB(ptr, len) for (b = (const uint8_t *)(ptr); b < (const uint8_t *)(ptr) + (len); b++) h = (h ^ *b) * 1099511628211ULL
      HB(&s.rig_fp, 8);
      HB(&s.basis_fp, 8);
      int32_t dm[4] = {s.n_led, s.n_rot, s.n_pat, s.n_steps};
      HB(dm, 16);
      HB(s.P, 4 * (size_t)s.n_pat * s.n_led);
      for (int k = 0; k < s.n_steps; k++) {
        int32_t v[3] = {s.steps[k].rot, s.steps[k].pat, s.steps[k].n_exp};
        HB(v, 12);
        HB(s.steps[k].exposures_s, 8 * (size_t)s.steps[k].n_exp);
      }
#undef HB
      CHECK(btf_sched_fingerprint(&s) == h);
      s.steps[3].exposures_s[0] *= 1 + 1e-15;
      CHECK(btf_sched_fingerprint(&s) != h);
      s.steps[3].exposures_s[0] = o.fixed_exposure_s;
      CHECK(btf_sched_fingerprint(&s) == h);
    }
    CHECK(btf_sched_rows(&s, &rig, U, d, s.n_steps, a, &e) == BTF_ERANGE);
    CHECK(btf_sched_rows(&s, &rig, U, d, -1, a, &e) == BTF_ERANGE);
    btf_rig_t tiny;
    CHECK(btf_rig_preset(&tiny, "tiny", &e) == 0);
    CHECK(btf_sched_rows(&s, &tiny, U, d, 0, a, &e) == BTF_EMISMATCH && strstr(e.msg, "LEDs"));
    btf_rig_free(&tiny);
    btf_sched_free(&s);
    free(U), free(a), free(ar);
  }

  /* errors */
  btf_sample_t dupl[2] = {{1, 2}, {1, 2}};
  btf_sched_opts_default(&o);
  CHECK(btf_sched_build(&rig, &code, dupl, 2, 0, 0, 0, &o, &s, &e) == BTF_EINVAL);
  CHECK(strstr(e.msg, "both") != NULL);
  btf_sample_t oor = {12, 0};
  CHECK(btf_sched_build(&rig, &code, &oor, 1, 0, 0, 0, &o, &s, &e) == BTF_ERANGE);
  o.fixed_exposure_s = 0;
  CHECK(btf_sched_build(&rig, &code, smp, 1, 0, 0, 0, &o, &s, &e) == BTF_EINVAL);

  /* append: another code's steps after the first's. Every step of the
   * union lights exactly the LEDs it lit in its own schedule (against the
   * codes' own matrices), in order; one code twice keeps its patterns */
  {
    btf_code_t arc;
    CHECK(btf_code_arc(&rig, 5, &arc, &e) == 0);
    btf_sample_t sa[] = {{3, 1}, {0, 0}, {7, 2}};
    btf_schedule_t a, b, u;
    btf_sched_opts_default(&o);
    CHECK(btf_sched_build(&rig, &code, smp, ns, 0, 0, 9, &o, &a, &e) == 0);
    CHECK(btf_sched_build(&rig, &arc, sa, 3, 0, 0, 9, &o, &b, &e) == 0);
    CHECK(btf_sched_append(&a, &b, &u, &e) == 0);
    CHECK(u.n_steps == a.n_steps + b.n_steps && u.n_pat == code.n_pat + arc.n_pat);
    char want_name[160];
    snprintf(want_name, sizeof want_name, "%s+%s", code.name, arc.name);
    CHECK(!strcmp(u.code_name, want_name));
    CHECK_NEAR(u.predicted_s, a.predicted_s + b.predicted_s, 1e-9);
    int same = 1;
    for (int k = 0; k < u.n_steps; k++) {
      const btf_sched_step_t *st = &u.steps[k];
      const btf_sched_step_t *src = k < a.n_steps ? &a.steps[k] : &b.steps[k - a.n_steps];
      const float *want = k < a.n_steps ? code.P + (size_t)src->pat * rig.n_led
                                        : arc.P + (size_t)src->pat * rig.n_led;
      same &= st->rot == src->rot && st->n_exp == src->n_exp;
      same &= !memcmp(u.P + (size_t)st->pat * rig.n_led, want, sizeof(float) * rig.n_led);
    }
    CHECK(same);
    btf_sched_free(&u);
    CHECK(btf_sched_append(&a, &a, &u, &e) == 0);
    CHECK(u.n_pat == a.n_pat && u.n_steps == 2 * a.n_steps && !strcmp(u.code_name, a.code_name));
    btf_sched_free(&u);
    b.basis_fp ^= 1; /* another basis's selection */
    CHECK(btf_sched_append(&a, &b, &u, &e) == BTF_EMISMATCH);
    CHECK(u.P == NULL && u.steps == NULL);
    btf_sched_free(&a);
    btf_sched_free(&b);
    btf_code_free(&arc);
  }

  btf_code_free(&code);
  btf_rig_free(&rig);
  return check_result("schedule");
}
