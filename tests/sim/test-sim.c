/* test-sim.c — unit tests of the synthetic material renderer (tiny and a few
 * views of small). Every check compares with an independent expectation:
 * bytes of a second render, analytic shadow geometry of a cylindrical pit,
 * the analytic mirror direction, the closed-form Lambert radiance. */
#include "sim/sim.h"
#include "tests/check.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static btf_rig_t tiny, small;

static double angle_deg(const double *a, const double *b)
{
  double d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  return acos(fmax(-1, fmin(1, d))) * 180 / M_PI;
}

static void test_classes(void)
{
  CHECK(btf_sim_class_count() >= 3);
  CHECK(!strcmp(btf_sim_class_name(0), "leather"));
  CHECK(btf_sim_class_default_count("leather") == 12);
  CHECK(btf_sim_class_default_count("fabric") == 8);
  CHECK(btf_sim_class_default_count("nope") == 0);
  CHECK(btf_sim_class_name(btf_sim_class_count()) == NULL);
  /* Seeds: distinct over k and classes, stable across calls. */
  CHECK(btf_sim_sample_seed("leather", 1, 0) != btf_sim_sample_seed("leather", 1, 1));
  CHECK(btf_sim_sample_seed("leather", 1, 0) != btf_sim_sample_seed("fabric", 1, 0));
  CHECK(btf_sim_sample_seed("leather", 1, 0) != btf_sim_sample_seed("leather", 2, 0));
  CHECK(btf_sim_sample_seed("metal", 7, 3) == btf_sim_sample_seed("metal", 7, 3));
  btf_sim_params_t p;
  btf_error_t err = {0};
  CHECK(btf_sim_params_draw("plastic", 1, &p, &err) == BTF_ENOTFOUND);
  CHECK(strstr(err.msg, "plastic") != NULL);
  /* Twelve leathers differ in parameters, and all stay in leather ranges. */
  double prev_alpha = -1;
  int differ = 0;
  for (int k = 0; k < 12; k++) {
    CHECK(btf_sim_params_draw("leather", btf_sim_sample_seed("leather", 1, k), &p, NULL) == 0);
    CHECK(p.relief == BTF_SIM_RELIEF_LEATHER);
    CHECK(p.alpha_u >= 0.15 && p.alpha_u <= 0.6);
    CHECK(p.feature_texel >= 2.5 && p.feature_texel <= 5.0);
    differ += p.alpha_u != prev_alpha;
    prev_alpha = p.alpha_u;
  }
  CHECK(differ == 12);
}

/* The broad class spans what issue 18 asks of a broader database: gloss
 * down to GGX alpha 0.05, coats up to F0 0.5, hard shadows, near-black and
 * pale dyes, and (rendered, below) more decades than leather. */
static void test_broad(void)
{
  CHECK(btf_sim_class_default_count("broad") == 12);
  double a_min = 1, a_max = 0, f_max = 0, pen_min = 90, v_min = 1, v_max = 0, steep = 0;
  for (int k = 0; k < 12; k++) {
    btf_sim_params_t p;
    CHECK(btf_sim_params_draw("broad", btf_sim_sample_seed("broad", 1, k), &p, NULL) == 0);
    CHECK(p.relief == BTF_SIM_RELIEF_LEATHER || p.relief == BTF_SIM_RELIEF_HAMMERED);
    CHECK(p.alpha_u >= 0.05 && p.alpha_u <= 0.6 && p.f0_rgb[0] <= 0.5 && p.floor_irr >= 1e-6);
    double v = fmax(p.albedo_rgb[0], fmax(p.albedo_rgb[1], p.albedo_rgb[2]));
    a_min = fmin(a_min, p.alpha_u), a_max = fmax(a_max, p.alpha_u);
    f_max = fmax(f_max, p.f0_rgb[0]), pen_min = fmin(pen_min, p.penumbra_deg);
    v_min = fmin(v_min, v), v_max = fmax(v_max, v);
    steep = fmax(steep, p.depth_texel / p.feature_texel);
  }
  CHECK_MSG(a_min < 0.08 && a_max > 0.35, "broad: alpha %.3g-%.3g", a_min, a_max);
  CHECK_MSG(f_max > 0.15, "broad: F0 at most %.3g", f_max);
  CHECK_MSG(pen_min < 1, "broad: penumbra at least %.3g deg", pen_min);
  CHECK_MSG(v_min < 0.03 && v_max > 0.4, "broad: albedo %.3g-%.3g", v_min, v_max);
  CHECK_MSG(steep > 0.2, "broad: depth at most %.3g of the cell", steep);
}

static void test_determinism(void)
{
  btf_data_t a, b, c;
  btf_error_t err = {0};
  uint64_t s0 = btf_sim_sample_seed("leather", 1, 0), s1 = btf_sim_sample_seed("leather", 1, 1);
  btf_sim_set_threads(1);
  CHECK(btf_sim_render(&tiny, "leather", s0, &a, &err) == 0);
  btf_sim_set_threads(2);
  CHECK(btf_sim_render(&tiny, "leather", s0, &b, &err) == 0);
  CHECK(btf_sim_render(&tiny, "leather", s1, &c, &err) == 0);
  btf_sim_set_threads(0);
  size_t n = (size_t)a.n_lv * a.n_tx;
  CHECK_MSG(!memcmp(a.m, b.m, n * sizeof(float)), "same seed, 1 vs 2 threads: bytes differ");
  size_t diff = 0;
  for (size_t i = 0; i < n; i++) diff += a.m[i] != c.m[i];
  CHECK_MSG(diff > n / 2, "different seeds differ in only %zu of %zu entries", diff, n);
  CHECK(a.provenance_json && strstr(a.provenance_json, "\"class\":\"leather\""));
  json_error_t je;
  json_t *j = json_loads(a.provenance_json, 0, &je);
  CHECK(j && json_is_object(j));
  json_decref(j);
  btf_data_free(&a);
  btf_data_free(&b);
  btf_data_free(&c);
}

/* Finite, positive, HDR: for every class, every default sample at tiny. */
static void test_range(void)
{
  for (int ci = 0; ci < btf_sim_class_count(); ci++) {
    const char *cls = btf_sim_class_name(ci);
    int n = btf_sim_class_default_count(cls), n_hdr = 0;
    double dr_best = 0;
    for (int k = 0; k < n; k++) {
      btf_data_t b;
      btf_error_t err = {0};
      CHECK(btf_sim_render(&tiny, cls, btf_sim_sample_seed(cls, 1, k), &b, &err) == 0);
      size_t N = (size_t)b.n_lv * b.n_tx, bad = 0;
      double mn = INFINITY, mx = 0;
      for (size_t i = 0; i < N; i++) {
        float v = b.m[i];
        if (!isfinite(v) || !(v > 0)) { bad++; continue; }
        mn = fmin(mn, v);
        mx = fmax(mx, v);
      }
      CHECK_MSG(bad == 0, "%s-%02d: %zu entries not finite and > 0", cls, k, bad);
      double dr = mx / mn;
      dr_best = fmax(dr_best, dr);
      n_hdr += dr >= 1e4;
      /* tiny has 24 LEDs on 3 rings (the lowest at 80 degrees) and 8 x 8
       * texels: too few grazing LEDs and texels for every sample to be HDR.
       * The HDR check is the class's best here and the `small` database
       * test (sim suite). */
      CHECK_MSG(dr >= 20, "%s-%02d: dynamic range %.3g", cls, k, dr);
      fprintf(stderr, "tiny %s-%02d: min %.3g max %.3g dynamic range %.3g\n", cls, k, mn, mx, dr);
      btf_data_free(&b);
    }
    CHECK_MSG(dr_best >= 1e4, "%s: best dynamic range %.3g < 1e4", cls, dr_best);
    /* the broad class reaches the 1e7-1e8 of a lab's darkest dyes with
     * the sharpest gloss (issue 18 item 7), and stays a float's range */
    if (!strcmp(cls, "broad"))
      CHECK_MSG(dr_best >= 1e7 && dr_best <= 1e10, "broad: best dynamic range %.3g", dr_best);
    fprintf(stderr, "tiny %s: %d of %d samples with dynamic range >= 1e4\n", cls, n_hdr, n);
  }
}

static btf_sim_params_t test_params(int relief)
{
  btf_sim_params_t p;
  memset(&p, 0, sizeof p);
  snprintf(p.cls, sizeof p.cls, "test");
  p.seed = 5;
  p.relief = relief;
  for (int k = 0; k < 3; k++) p.albedo_rgb[k] = p.albedo2_rgb[k] = 0.3;
  p.cavity_dark = 1;
  p.alpha_u = p.alpha_v = 0.3;
  p.alpha_cavity = 1;
  p.penumbra_deg = 4;
  p.interrefl = 1;
  p.floor_irr = 1e-5;
  return p;
}

/* A cylindrical pit, radius R = 2 and depth D = 2 texels, seen from the
 * zenith camera: the centre texel's rays land on the flat bottom within
 * rho <= 0.36 of the axis. Geometry says the bottom is lit while
 * D tan(theta) < R - rho and shadowed once D tan(theta) > R + rho (plus the
 * penumbra and a grid point of slack). Lit, the ratio to a flat texel is
 * 1 + rho_mean (1 - V) E_nbr / E, with V = R^2 / (R^2 + D^2) the open
 * fraction of a cosine-weighted hemisphere at the axis; shadowed, only
 * interreflection from shadowed walls remains. */
static void test_pit_shadow(void)
{
  btf_sim_params_t p = test_params(BTF_SIM_RELIEF_PIT);
  double R = 2, D = 2, slack = 0.36 + 0.3, tp = tan(p.penumbra_deg * M_PI / 180);
  p.feature_texel = R;
  p.depth_texel = D;
  btf_sim_material_t *m;
  btf_error_t err = {0};
  CHECK(btf_sim_material_new_params(&tiny, &p, &m, &err) == 0);
  int cam0 = 0;
  double v[3];
  btf_rig_view_dir(&tiny, 0, cam0, v);
  CHECK(v[2] > 0.9999);
  int n_tx = btf_rig_n_tx(&tiny), W = tiny.width;
  float *blk = malloc((size_t)tiny.n_led * n_tx * sizeof(float));
  CHECK(btf_sim_render_view(m, 0, cam0, blk) == 0);
  int c_pit = btf_rig_col(&tiny, W / 2, tiny.height / 2, 0), c_flat = btf_rig_col(&tiny, 0, 0, 0);
  double V = R * R / (R * R + D * D);
  int n_lit = 0, n_dark = 0;
  for (int led = 0; led < tiny.n_led; led++) {
    double l[3];
    btf_rig_light_dir(&tiny, 0, led, l);
    double tan_t = sqrt(1 - l[2] * l[2]) / l[2], cot = 1 / tan_t;
    double flat = blk[(size_t)led * n_tx + c_flat], pit = blk[(size_t)led * n_tx + c_pit];
    /* The flat texel is the Lambert closed form (energy: albedo cos / pi). */
    CHECK_NEAR(flat, 0.3 / M_PI * (l[2] + p.floor_irr), 1e-4);
    double ratio = pit / flat;
    if (cot - D / (R - slack) > tp) {
      n_lit++;
      CHECK_MSG(ratio > 0.97 && ratio < 1 + 0.3 * (1 - V) + 0.05,
                "led %d (theta %.1f deg) should light the pit bottom: ratio %.3f", led,
                acos(l[2]) * 180 / M_PI, ratio);
    } else if (cot - D / (R + slack) < -tp) {
      n_dark++;
      CHECK_MSG(ratio < 0.1, "led %d (theta %.1f deg) should be shadowed: ratio %.3f", led,
                acos(l[2]) * 180 / M_PI, ratio);
    }
  }
  CHECK(n_lit >= 3 && n_dark >= 3);
  free(blk);
  btf_sim_material_free(m);
}

/* A smooth dielectric (flat, GGX alpha 0.15): for every oblique view the
 * brightest LED is (nearly) the LED nearest the mirror direction, and the
 * lobe stands far above the median. */
static void test_ggx_mirror(void)
{
  btf_sim_params_t p = test_params(BTF_SIM_RELIEF_FLAT);
  p.alpha_u = p.alpha_v = 0.15;
  for (int k = 0; k < 3; k++) {
    p.albedo_rgb[k] = 0.02;
    p.f0_rgb[k] = 0.04;
  }
  p.spec_weight = 1;
  btf_sim_material_t *m;
  CHECK(btf_sim_material_new_params(&small, &p, &m, NULL) == 0);
  int n_tx = btf_rig_n_tx(&small);
  float *blk = malloc((size_t)small.n_led * n_tx * sizeof(float));
  float *col = malloc(small.n_led * sizeof(float));
  for (int rot = 0; rot < 2; rot++)
    for (int cam = 2; cam < small.n_cam; cam += 2) {
      CHECK(btf_sim_render_view(m, rot, cam, blk) == 0);
      double v[3], mir[3], l[3];
      btf_rig_view_dir(&small, rot, cam, v);
      mir[0] = -v[0]; mir[1] = -v[1]; mir[2] = v[2];
      int best = 0;
      double nearest = 180;
      for (int led = 0; led < small.n_led; led++) {
        col[led] = blk[(size_t)led * n_tx + 5 * 3];
        if (col[led] > col[best]) best = led;
        btf_rig_light_dir(&small, rot, led, l);
        nearest = fmin(nearest, angle_deg(l, mir));
      }
      btf_rig_light_dir(&small, rot, best, l);
      double off = angle_deg(l, mir);
      CHECK_MSG(off <= nearest + 8, "rot %d cam %d: brightest LED %.1f deg from mirror, nearest %.1f",
                rot, cam, off, nearest);
      int below = 0;
      for (int led = 0; led < small.n_led; led++) below += col[led] * 10 < col[best];
      CHECK_MSG(below > small.n_led / 2, "rot %d cam %d: lobe not 10x above the median", rot, cam);
    }
  free(col);
  free(blk);
  btf_sim_material_free(m);
}

/* Diffuse-only relief: no entry may exceed what a white-lit facet facing
 * the LED sends, albedo / pi, plus the one-bounce and floor terms. */
static void test_energy_bound(void)
{
  btf_sim_params_t p;
  CHECK(btf_sim_params_draw("leather", btf_sim_sample_seed("leather", 1, 3), &p, NULL) == 0);
  p.spec_weight = 0;
  p.on_sigma_deg = 0;
  for (int k = 0; k < 3; k++) p.f0_rgb[k] = 0;
  btf_data_t b;
  CHECK(btf_sim_render_params(&tiny, &p, &b, NULL) == 0);
  double amax = 0;
  for (int k = 0; k < 3; k++) amax = fmax(amax, fmax(p.albedo_rgb[k], p.albedo2_rgb[k]));
  amax *= 1 + p.albedo_var;  /* mottling and per-cell variation */
  amax *= 1 + p.albedo_var;
  double bound = amax / M_PI * (1 + amax * p.interrefl + p.floor_irr);
  size_t N = (size_t)b.n_lv * b.n_tx, over = 0;
  for (size_t i = 0; i < N; i++) over += b.m[i] > bound;
  CHECK_MSG(over == 0, "%zu entries above albedo/pi bound %.4g", over, bound);
  btf_data_free(&b);
}

static void test_errors(void)
{
  btf_sim_material_t *m = NULL;
  btf_error_t err = {0};
  CHECK(btf_sim_material_new(&tiny, "nope", 1, &m, &err) == BTF_ENOTFOUND && m == NULL);
  CHECK(btf_sim_material_new(&tiny, "metal", 1, &m, &err) == 0);
  float dummy;
  CHECK(btf_sim_render_view(m, tiny.n_rot, 0, &dummy) == BTF_ERANGE);
  CHECK(btf_sim_render_view(m, 0, -1, &dummy) == BTF_ERANGE);
  char *js = btf_sim_material_json(m);
  CHECK(js && strstr(js, "\"class\":\"metal\""));
  free(js);
  btf_sim_material_free(m);
}

int main(void)
{
  btf_error_t err = {0};
  if (btf_rig_preset(&tiny, "tiny", &err) || btf_rig_preset(&small, "small", &err)) {
    fprintf(stderr, "%s\n", err.msg);
    return 1;
  }
  test_classes();
  test_broad();
  test_determinism();
  test_range();
  test_pit_shadow();
  test_ggx_mirror();
  test_energy_bound();
  test_errors();
  btf_rig_free(&tiny);
  btf_rig_free(&small);
  return check_result("test-sim");
}
