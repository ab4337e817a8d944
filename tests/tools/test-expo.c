/* test-expo.c — auto exposure (sim.h btf_expo_*), the one plan btfd's
 * executor, btf simulate and btf eval share, checked against hand
 * computations, and a simulated capture (tools/plan-k.h) of samples 100x
 * brighter and 100x darker than the database they were planned from.
 *
 * Known answers: the bracket at gains g is btf_cam_plan_bracket at
 * (g_hi pred_max, g_lo pred_low); the gains are the largest ratio of the
 * frames' brightest values to their predictions and the median of their
 * low-quantile ratios; a retake appends the shortest exposure / 8 once
 * more than sat_tol of the entries are saturated; the brightness table is
 * the maximum over materials of the brightest value and the median of the
 * low quantiles, summed by hand over the lit LEDs. */
#include "check.h"
#include "config/config.h"
#include "tools/plan-k.h"
#include "sim/sim.h"

#include <stdlib.h>
#include <string.h>

static int cmp_f(const void *a, const void *b)
{
  float x = *(const float *)a, y = *(const float *)b;
  return (x > y) - (x < y);
}

/* a frame of n entries whose brightest value is mx and whose low_frac
 * quantile (element floor(0.01 (n - 1)) sorted) is lo: the first 2% at lo,
 * the rest rising to mx */
static void frame_with(float *y, size_t n, double mx, double lo)
{
  size_t m = n / 50;
  for (size_t i = 0; i < n; i++)
    y[i] = (float)(i < m ? lo : lo + (mx - lo) * (double)(i - m) / (double)(n - 1 - m));
}

static void unit(void)
{
  btf_error_t e;
  btf_cam_model_t cm = btf_cam_model_default();
  btf_expo_opts_t o = btf_expo_opts_default();
  btf_expo_t x;
  CHECK(btf_expo_init(&x, &cm, &o, &e) == 0 && x.g_hi == 1 && x.g_lo == 1);

  /* bad options are named */
  btf_expo_opts_t b = o;
  b.max_bracket = 9;
  CHECK(btf_expo_check(&b, &e) == BTF_EINVAL && strstr(e.msg, "max_bracket"));
  b = o, b.retake_factor = 1;
  CHECK(btf_expo_check(&b, &e) == BTF_EINVAL && strstr(e.msg, "retake_factor"));
  b = o, b.sat_tol = NAN;
  CHECK(btf_expo_check(&b, &e) == BTF_EINVAL && strstr(e.msg, "sat_tol"));
  b = o, b.max_exp = 17;
  CHECK(btf_expo_check(&b, &e) == BTF_EINVAL && strstr(e.msg, "max_exp"));

  /* before any frame: the camera model's bracket of the prediction */
  double ex[16];
  int n = 0;
  btf_cam_bracket_t want;
  CHECK(btf_expo_bracket(&x, 2.0, 0.01, NULL, 0, ex, &n, &e) == 0);
  CHECK(btf_cam_plan_bracket(&cm, 2.0, 0.01, 20, 8, &want, &e) == 0);
  CHECK(n == want.n);
  for (int k = 0; k < n && k < want.n; k++) CHECK(ex[k] == want.exposure_s[k]);
  /* no prediction: the planned exposures stand */
  double planned[3] = {0.01, 0.1, 1};
  CHECK(btf_expo_bracket(&x, NAN, 0.01, planned, 3, ex, &n, &e) == 0 && n == 3 &&
        ex[0] == 0.01 && ex[2] == 1);
  CHECK(btf_expo_bracket(&x, NAN, NAN, planned, 0, ex, &n, &e) == BTF_EINVAL);

  /* metering: ratios (max, low) of three frames 100/50, 40/20, 70/80 ->
   * g_hi = 100 (the largest), g_lo = 50 (the median of 50, 20, 80) */
  size_t nn = 1001;
  float *y = malloc(sizeof(float) * nn);
  double r_hi[3] = {100, 40, 70}, r_lo[3] = {50, 20, 80};
  for (int f = 0; f < 3; f++) {
    frame_with(y, nn, 2.0 * r_hi[f], 0.01 * r_lo[f]);
    CHECK(btf_expo_meter(&x, 2.0, 0.01, y, nn, &e) == 0);
  }
  CHECK_NEAR(x.g_hi, 100, 1e-6);
  CHECK_NEAR(x.g_lo, 50, 1e-4);
  CHECK(x.n_metered == 3);
  /* a fourth frame at 30 -> median of 20, 30, 50, 80 = 40 */
  frame_with(y, nn, 2.0, 0.01 * 30);
  CHECK(btf_expo_meter(&x, 2.0, 0.01, y, nn, &e) == 0);
  CHECK_NEAR(x.g_lo, 40, 1e-4);
  CHECK_NEAR(x.g_hi, 100, 1e-6);
  /* the bracket now plans for a sample 100x brighter at the top, 40x at
   * the low quantile */
  CHECK(btf_expo_bracket(&x, 2.0, 0.01, NULL, 0, ex, &n, &e) == 0);
  CHECK(btf_cam_plan_bracket(&cm, 200.0, 0.4, 20, 8, &want, &e) == 0);
  CHECK(n == want.n);
  for (int k = 0; k < n && k < want.n; k++) CHECK_NEAR(ex[k] / want.exposure_s[k], 1, 1e-6);
  /* metering off: the prediction as it is */
  btf_expo_t xo = x;
  xo.o.meter = 0;
  CHECK(btf_expo_bracket(&xo, 2.0, 0.01, NULL, 0, ex, &n, &e) == 0);
  CHECK(btf_cam_plan_bracket(&cm, 2.0, 0.01, 20, 8, &want, &e) == 0 && ex[0] == want.exposure_s[0]);
  /* an all-dark frame (a dead LED) and a step without a prediction meter
   * nothing */
  for (size_t i = 0; i < nn; i++) y[i] = 0;
  CHECK(btf_expo_meter(&x, 2.0, 0.01, y, nn, &e) == 0 && x.n_metered == 4);
  frame_with(y, nn, 1e6, 1e3);
  CHECK(btf_expo_meter(&x, NAN, NAN, y, nn, &e) == 0 && x.n_metered == 4 && x.g_hi == 100);
  free(y);

  /* retakes: 10000 entries, tolerance 1e-4 -> 1 saturated entry stands, 2 do not */
  memcpy(ex, (double[]){0.004, 0.04, 0.4}, sizeof(double) * 3);
  n = 3;
  CHECK(btf_expo_retake(&x, 1, 10000, ex, &n) == 0 && n == 3);
  CHECK(btf_expo_retake(&x, 2, 10000, ex, &n) == 1 && n == 4 && ex[3] == 0.0005);
  CHECK(btf_expo_retake(&x, 2, 10000, ex, &n) == 1 && n == 5 && ex[4] == 0.0005 / 8);
  /* never below the camera's shortest exposure, and not again from there */
  CHECK(cm.min_exposure_s == 50e-6);
  CHECK(btf_expo_retake(&x, 2, 10000, ex, &n) == 1 && n == 6 && ex[5] == cm.min_exposure_s);
  CHECK(btf_expo_retake(&x, 9999, 10000, ex, &n) == 0 && n == 6);
  /* at most max_exp exposures */
  n = 16;
  for (int k = 0; k < 16; k++) ex[k] = 1;
  CHECK(btf_expo_retake(&x, 9999, 10000, ex, &n) == 0 && n == 16);
  uint8_t fl[5] = {BTF_HDR_OK, BTF_HDR_SATURATED, BTF_HDR_DARK, BTF_HDR_SATURATED, BTF_HDR_OK};
  CHECK(btf_expo_saturated(fl, 5) == 2);
  btf_expo_free(&x);
}

/* The table against a hand sum over the lit LEDs: two materials, two
 * patterns. */
static void table(const btf_rig_t *rig)
{
  btf_error_t e;
  int n_led = rig->n_led, n_cam = rig->n_cam, n_tx = btf_rig_n_tx(rig), n_pat = 2;
  float *P = calloc((size_t)n_pat * n_led, sizeof(float));
  P[3] = 1, P[7] = 1;                   /* pattern 0: LEDs 3 and 7 */
  P[n_led + 0] = 1, P[n_led + 5] = 0.5f; /* pattern 1: LED 0, LED 5 at half drive */
  btf_data_t B[3];
  btf_expo_table_t t;
  CHECK(btf_expo_table_init(&t, "test", rig->n_rot, n_pat, 3, &e) == 0);
  size_t per = (size_t)n_cam * n_tx;
  float *img = malloc(sizeof(float) * per);
  double want_max[64], lows[3][64];
  for (int m = 0; m < 3; m++) {
    CHECK(btf_sim_render(rig, "leather", 100 + m, &B[m], &e) == 0);
    CHECK(btf_expo_table_fold(&t, rig, P, &B[m], 0.01, &e) == 0);
    for (int r = 0; r < rig->n_rot; r++)
      for (int p = 0; p < n_pat; p++) {
        for (int c = 0; c < n_cam; c++)
          for (int j = 0; j < n_tx; j++) {
            double s = 0;
            for (int l = 0; l < n_led; l++)
              s += P[p * n_led + l] * B[m].m[(size_t)btf_rig_lv(rig, r, c, l) * n_tx + j];
            img[(size_t)c * n_tx + j] = (float)s;
          }
        qsort(img, per, sizeof(float), cmp_f);
        int k = r * n_pat + p;
        if (m == 0 || img[per - 1] > want_max[k]) want_max[k] = img[per - 1];
        lows[m][k] = fmax(img[(size_t)floor(0.01 * (double)(per - 1))], 1e-6 * img[per - 1]);
      }
  }
  for (int k = 0; k < rig->n_rot * n_pat; k++) {
    double a = lows[0][k], b = lows[1][k], c = lows[2][k];
    double med = fmax(fmin(a, b), fmin(fmax(a, b), c));
    CHECK_NEAR(t.max[k], want_max[k], 1e-5);
    CHECK_NEAR(t.low[k] / med, 1, 1e-5);
  }
  /* a fourth material has no room */
  CHECK(btf_expo_table_fold(&t, rig, P, &B[0], 0.01, &e) == BTF_ERANGE);
  for (int m = 0; m < 3; m++) btf_data_free(&B[m]);
  btf_expo_table_free(&t);
  free(img);
  free(P);
}

/* A capture of truth scaled by `scale`, planned from a table of three other
 * leathers; returns the fraction of saturated entries, *retakes, and the
 * mean first exposure of the steps after the first. */
static double capture(const btf_rig_t *rig, const btf_code_t *code, const btf_expo_table_t *t,
                      const btf_data_t *truth, double scale, int meter, long *retakes,
                      double *t1_later, double *rig_s)
{
  btf_error_t e;
  btf_plan_t pl;
  btf_plan_init(&pl, rig, NULL, 0);
  pl.tables = t;
  pl.n_tables = 1;
  pl.expo.meter = meter;
  btf_data_t B;
  CHECK(btf_data_alloc(&B, rig, "scaled") == 0);
  for (size_t i = 0; i < (size_t)B.n_lv * B.n_tx; i++) B.m[i] = (float)(truth->m[i] * scale);
  int n_s = 12;
  btf_sample_t s[12];
  for (int i = 0; i < n_s; i++) s[i] = (btf_sample_t){i % rig->n_rot, (5 * i) % code->n_pat};
  btf_schedule_t sch;
  CHECK_MSG(btf_plank_schedule(&pl, code, s, n_s, &sch, &e) == 0, "%s", e.msg);
  size_t n = (size_t)n_s * rig->n_cam * btf_rig_n_tx(rig);
  float *Y = malloc(sizeof(float) * n);
  uint8_t *mk = malloc(n);
  CHECK_MSG(btf_plank_capture(&pl, &B, &sch, 7, 0, Y, mk, retakes, &e) == 0, "%s", e.msg);
  size_t sat = 0;
  for (size_t i = 0; i < n; i++) sat += !mk[i];
  *t1_later = 0;
  for (int k = 1; k < n_s; k++) *t1_later += sch.steps[k].exposures_s[0] / (n_s - 1);
  btf_plank_time_t tm;
  CHECK(btf_plank_time(&pl, &sch, sch.n_steps, &tm, &e) == 0);
  *rig_s = tm.total_s;
  free(Y), free(mk);
  btf_sched_free(&sch);
  btf_data_free(&B);
  btf_plan_free(&pl);
  return (double)sat / (double)n;
}

static void captures(const btf_rig_t *rig)
{
  btf_error_t e;
  btf_code_t code;
  CHECK(btf_code_arc(rig, 3, &code, &e) == 0);
  btf_expo_table_t t;
  CHECK(btf_expo_table_init(&t, code.name, rig->n_rot, code.n_pat, 3, &e) == 0);
  for (int m = 0; m < 3; m++) {
    btf_data_t B;
    CHECK(btf_sim_render(rig, "leather", 200 + m, &B, &e) == 0);
    CHECK(btf_expo_table_fold(&t, rig, code.P, &B, 0.01, &e) == 0);
    btf_data_free(&B);
  }
  btf_data_t truth;
  CHECK(btf_sim_render(rig, "leather", 300, &truth, &e) == 0);
  long rt1, rt100, rt100n, rtd;
  double t1_1, t1_100, t1_100n, t1_d, rs1, rs100, rs100n, rsd;
  double f1 = capture(rig, &code, &t, &truth, 1, 1, &rt1, &t1_1, &rs1);
  double f100 = capture(rig, &code, &t, &truth, 100, 1, &rt100, &t1_100, &rs100);
  double f100n = capture(rig, &code, &t, &truth, 100, 0, &rt100n, &t1_100n, &rs100n);
  double fd = capture(rig, &code, &t, &truth, 0.01, 1, &rtd, &t1_d, &rsd);
  /* a quarter of the entries at an ambient floor 1e-4 of the median */
  btf_data_t fl;
  CHECK(btf_data_alloc(&fl, rig, "floor") == 0);
  size_t nt = (size_t)truth.n_lv * truth.n_tx;
  memcpy(fl.m, truth.m, sizeof(float) * nt);
  float *tmp = malloc(sizeof(float) * nt);
  memcpy(tmp, truth.m, sizeof(float) * nt);
  qsort(tmp, nt, sizeof(float), cmp_f);
  double med = tmp[nt / 2];
  free(tmp);
  for (size_t i = 0; i < nt; i += 4) fl.m[i] = (float)(1e-4 * med);
  long rtf;
  double t1_f, rsf;
  double ff = capture(rig, &code, &t, &fl, 1, 1, &rtf, &t1_f, &rsf);
  fprintf(stderr, "25%% at the floor: %.2e saturated, %ld retakes, %.1f s\n", ff, rtf, rsf);
  CHECK(ff <= 1e-3);
  btf_data_free(&fl);
  fprintf(stderr, "in class: %.2e saturated, %ld retakes, %.1f s; 100x brighter: %.2e, %ld "
          "retakes, %.1f s (unmetered %.2e, %ld retakes, %.1f s); 100x darker %.2e, %ld "
          "retakes, %.1f s\n", f1, rt1, rs1, f100, rt100, rs100, f100n, rt100n, rs100n, fd, rtd,
          rsd);
  /* the target: at most 0.1% saturated, 100x either way */
  CHECK_MSG(f1 <= 1e-3 && f100 <= 1e-3 && fd <= 1e-3, "%g %g %g", f1, f100, fd);
  /* the bright sample is retaken at its first step(s), then metered: its
   * later brackets start about 100x shorter than the in-class sample's */
  CHECK(rt100 >= 1);
  CHECK_MSG(t1_100 < t1_1 / 30 && t1_100 > t1_1 / 300, "%g vs %g", t1_100, t1_1);
  /* without metering every step has to be retaken: more retakes */
  CHECK_MSG(rt100n > 3 * rt100 && rt100n >= 12, "%ld vs %ld", rt100n, rt100);
  /* the dark sample's brackets end later: the low quantile keeps its SNR,
   * at more rig time */
  CHECK(rtd == 0);
  CHECK_MSG(rsd > rs1, "%g vs %g", rsd, rs1);
  btf_data_free(&truth);
  btf_expo_table_free(&t);
  btf_code_free(&code);
}

int main(void)
{
  unit();
  btf_rig_t rig;
  btf_error_t e;
  CHECK_MSG(btf_config_rig_load("tiny", &rig, NULL, 0, &e) == 0, "%s", e.msg);
  table(&rig);
  captures(&rig);
  btf_rig_free(&rig);
  return check_result("expo");
}
