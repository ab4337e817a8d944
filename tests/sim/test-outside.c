/* test-outside.c — the outside generator (sim/outside.h) against answers
 * that do not come from its code:
 *  - determinism: the same sample on 1 and 2 threads, and one view rendered
 *    alone, give the same bytes; another seed changes most entries;
 *  - every entry of every class at `tiny` is finite and >= the floor;
 *  - hard shadows: a flat plane with one flat-topped column, lit by the
 *    lowest LED from 10 degrees above the horizon, seen from the zenith.
 *    Its shadow, worked out here from the geometry (a ground point is dark
 *    iff the segment from it toward the light, as long as column height /
 *    tan(elevation), passes within the column's radius of its axis, for any
 *    periodic image), must read exactly the ambient floor, and every texel
 *    clear of it rho/pi cos(theta_l) + floor (Lambert, no specular);
 *  - the BRDF: the Beckmann NDF integrates to 1 against cos(theta_h) (by
 *    quadrature here), f(l, v) = f(v, l) to the last bit, at l = v = n it
 *    equals rho/pi + f0 / (4 pi m^2), and the directional albedo of each
 *    preset is <= 1, integrated over the half-vector hemisphere;
 *  - the classes: outside-b at `tiny` has 15-40 % of its entries within 10x
 *    of the floor; outside-bright's brightest entry is 50-200 times that of
 *    leather-00 of the synthetic database rendered at the same preset (the
 *    one place the old generator serves, as the reference); outside-dark
 *    is outside-b with every lit entry a hundredth.
 */
#include "sim/outside.h"
#include "sim/sim.h"
#include "tests/check.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static uint64_t rng = 0x5eed0075;
#include "tests/rng.h"

/* Uniform on the upper hemisphere: a normalised normal 3-vector, z > 0. */
static void unit_upper(double d[3])
{
  double s;
  do {
    d[0] = nrand(), d[1] = nrand(), d[2] = fabs(nrand());
    s = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
  } while (!(s > 1e-6 && d[2] > 0));
  for (int c = 0; c < 3; c++) d[c] /= s;
}

static size_t n_entries(const btf_data_t *b) { return (size_t)b->n_lv * b->n_tx; }

static void test_determinism(const btf_rig_t *rig)
{
  btf_outside_params_t p, q;
  btf_error_t err = {0};
  CHECK(btf_outside_params_class("outside-a", 11, &p, &err) == 0);
  CHECK(btf_outside_params_class("outside-a", 12, &q, &err) == 0);
  btf_data_t a, b, c;
  btf_outside_set_threads(1);
  CHECK(btf_outside_render(rig, &p, &a, &err) == 0);
  btf_outside_set_threads(2);
  CHECK(btf_outside_render(rig, &p, &b, &err) == 0);
  CHECK(btf_outside_render(rig, &q, &c, &err) == 0);
  btf_outside_set_threads(0);
  size_t n = n_entries(&a), diff = 0;
  CHECK_MSG(!memcmp(a.m, b.m, n * sizeof(float)), "same seed, 1 vs 2 threads: bytes differ");
  for (size_t i = 0; i < n; i++) diff += a.m[i] != c.m[i];
  CHECK_MSG(diff > n / 2, "seeds 11 and 12 differ in only %zu of %zu entries", diff, n);
  /* One view alone (its rotation's shadow maps made for it only). */
  btf_outside_t *o;
  CHECK(btf_outside_new(rig, &p, &o, &err) == 0);
  float *blk = malloc((size_t)rig->n_led * btf_rig_n_tx(rig) * sizeof(float));
  CHECK(btf_outside_render_view(o, 2, 1, blk) == 0);
  CHECK_MSG(!memcmp(blk, btf_data_view(&a, 2, 1), (size_t)rig->n_led * btf_rig_n_tx(rig) * 4),
            "view r02 c01 rendered alone differs from the whole render");
  CHECK(btf_outside_render_view(o, rig->n_rot, 0, blk) == BTF_ERANGE);
  free(blk);
  btf_outside_free(o);
  /* Provenance names the generator and the parameters. */
  CHECK(a.provenance_json && strstr(a.provenance_json, "\"generator\":\"btfd outside v1\""));
  CHECK(a.provenance_json && strstr(a.provenance_json, "\"beckmann_m\""));
  btf_data_free(&a);
  btf_data_free(&b);
  btf_data_free(&c);
}

static void test_finite(const btf_rig_t *rig)
{
  btf_error_t err = {0};
  for (int i = 0; i < btf_outside_class_count(); i++) {
    const char *cls = btf_outside_class_name(i);
    for (int k = 0; k < 2; k++) {
      btf_outside_params_t p;
      CHECK(btf_outside_params_class(cls, btf_outside_sample_seed(cls, 1, k), &p, &err) == 0);
      btf_data_t b;
      if (btf_outside_render(rig, &p, &b, &err)) {
        CHECK_MSG(0, "%s-%02d: %s", cls, k, err.msg);
        continue;
      }
      size_t n = n_entries(&b), bad = 0;
      float fl = (float)p.ambient;
      for (size_t e = 0; e < n; e++) bad += !(isfinite(b.m[e]) && b.m[e] >= fl && b.m[e] > 0);
      CHECK_MSG(bad == 0, "%s-%02d: %zu entries not finite or below the floor %g", cls, k, bad,
                p.ambient);
      btf_data_free(&b);
    }
  }
  btf_outside_params_t p;
  CHECK(btf_outside_params_class("leather", 1, &p, &err) == BTF_ENOTFOUND);
}

/* Distance from point (px, py) to the segment a + s (b - a), s in [0, 1]. */
static double seg_dist(double px, double py, double ax, double ay, double bx, double by)
{
  double dx = bx - ax, dy = by - ay, s = ((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy);
  s = s < 0 ? 0 : s > 1 ? 1 : s;
  return hypot(px - ax - s * dx, py - ay - s * dy);
}

static void test_hard_shadow(void)
{
  btf_rig_params_t rp;
  btf_rig_t rig;
  btf_error_t err = {0};
  CHECK(btf_rig_params_preset(&rp, "tiny", &err) == 0);
  rp.width = rp.height = 16;
  CHECK(btf_rig_build(&rig, &rp, &err) == 0);
  const int W = 16, H = 16;
  /* The lowest LED, rotation 0, the zenith camera. */
  int led = 0;
  for (int i = 1; i < rig.n_led; i++)
    if (btf_rig_led_incl(&rig, i) > btf_rig_led_incl(&rig, led)) led = i;
  double l[3], v[3];
  btf_rig_light_dir(&rig, 0, led, l);
  btf_rig_view_dir(&rig, 0, 0, v);
  CHECK_MSG(v[2] > 1 - 1e-12, "camera 0 of tiny is not at the zenith (v.z = %.17g)", v[2]);
  double tan_el = l[2] / hypot(l[0], l[1]);
  CHECK_MSG(fabs(atan(tan_el) * 180 / M_PI - 10) < 0.01, "lowest LED elevation %g deg",
            atan(tan_el) * 180 / M_PI);

  btf_outside_params_t p;
  CHECK(btf_outside_params_class("outside-b", 1, &p, &err) == 0);
  p.relief = BTF_OUTSIDE_RELIEF_COLUMN;
  p.column_x = 8;
  p.column_y = 8;
  p.column_r = 2.5;
  p.column_h = 1.0;
  p.albedo_rgb[0] = p.albedo_rgb[1] = p.albedo_rgb[2] = 0.5;
  p.albedo_var = 0;
  p.cavity_dark = 1;
  p.f0 = 0; /* Lambert only: the lit value is known in closed form */
  p.led_radius_deg = 0;
  btf_outside_t *o;
  CHECK(btf_outside_new(&rig, &p, &o, &err) == 0);
  float *blk = malloc((size_t)rig.n_led * btf_rig_n_tx(&rig) * sizeof(float));
  CHECK(btf_outside_render_view(o, 0, 0, blk) == 0);
  const float *row = blk + (size_t)led * btf_rig_n_tx(&rig);

  /* Shadow stadium: the column's disk swept away from the light by L. */
  double len = p.column_h / tan_el, hx = l[0] / hypot(l[0], l[1]), hy = l[1] / hypot(l[0], l[1]);
  const double margin = 0.25; /* texels: one grid cell (the column's bilinear rim) */
  float floor_f = (float)p.ambient;
  double lit = p.ambient + 0.5 / M_PI * l[2];
  int n_in = 0, n_out = 0;
  for (int y = 0; y < H; y++)
    for (int x = 0; x < W; x++) {
      double in_d = 1e9, out_d = 1e9, col_d = 1e9;
      for (int iy = -1; iy <= 1; iy++)
        for (int ix = -1; ix <= 1; ix++) {
          double cx = p.column_x + ix * W, cy = p.column_y + iy * H;
          double ex = cx - len * hx, ey = cy - len * hy;
          /* farthest corner from the stadium's axis, for this image */
          double worst = 0;
          for (int k = 0; k < 4; k++) {
            double d = seg_dist(x + (k & 1), y + (k >> 1), cx, cy, ex, ey);
            worst = d > worst ? d : worst;
          }
          in_d = worst < in_d ? worst : in_d;
          double dc = seg_dist(x + 0.5, y + 0.5, cx, cy, ex, ey) - M_SQRT1_2;
          out_d = dc < out_d ? dc : out_d;
          double dcol = hypot(x + 0.5 - cx, y + 0.5 - cy) - M_SQRT1_2;
          col_d = dcol < col_d ? dcol : col_d;
        }
      const float *e = row + 3 * (y * W + x);
      if (in_d < p.column_r - margin && col_d > p.column_r + margin) {
        n_in++;
        CHECK_MSG(e[0] == floor_f && e[1] == floor_f && e[2] == floor_f,
                  "texel (%d, %d) in the cast shadow reads %.9g, not the floor %.9g", x, y,
                  e[0], floor_f);
      } else if (out_d > p.column_r + margin) {
        n_out++;
        CHECK_MSG(fabs(e[1] - lit) <= 1e-6 * lit,
                  "texel (%d, %d) clear of the shadow reads %.9g, want %.9g", x, y, e[1], lit);
      }
    }
  CHECK_MSG(n_in >= 10, "only %d texels checked inside the shadow", n_in);
  CHECK_MSG(n_out >= 100, "only %d texels checked clear of it", n_out);
  fprintf(stderr, "hard shadow: %d texels inside (floor), %d clear (lit %.6g)\n", n_in, n_out,
          lit);
  free(blk);
  btf_outside_free(o);
  btf_rig_free(&rig);
}

static void test_brdf(void)
{
  /* Beckmann NDF: int D cos dw = 2 pi int D(theta) cos sin dtheta. */
  const double ms[] = {0.003, 0.01, 0.05, 0.2, 0.5};
  for (size_t i = 0; i < sizeof ms / sizeof *ms; i++) {
    const int N = 400000;
    double sum = 0, dth = (M_PI / 2) / N;
    for (int k = 0; k < N; k++) {
      double th = (k + 0.5) * dth;
      sum += btf_outside_beckmann(cos(th), ms[i]) * cos(th) * sin(th) * dth;
    }
    sum *= 2 * M_PI;
    CHECK_MSG(fabs(sum - 1) < 0.01, "Beckmann m = %g integrates to %.6f", ms[i], sum);
  }

  btf_outside_params_t p;
  btf_error_t err = {0};
  const char *cls[] = {"outside-a", "outside-b", "outside-bright", "outside"};
  for (size_t c = 0; c < sizeof cls / sizeof *cls; c++) {
    CHECK(btf_outside_params_class(cls[c], 3, &p, &err) == 0);
    /* reciprocity, to the bit */
    int bad = 0;
    for (int k = 0; k < 2000; k++) {
      double l[3], v[3], f1[3], f2[3];
      unit_upper(l);
      unit_upper(v);
      btf_outside_brdf(&p, l, v, f1);
      btf_outside_brdf(&p, v, l, f2);
      bad += memcmp(f1, f2, sizeof f1) != 0 || !(f1[0] >= 0) || !isfinite(f1[0]);
    }
    CHECK_MSG(bad == 0, "%s: %d of 2000 pairs not reciprocal (or < 0, non-finite)", cls[c], bad);
    /* normal incidence and exit: F = f0, D = 1/(pi m^2), G = 1 */
    double z[3] = {0, 0, 1}, f[3];
    btf_outside_brdf(&p, z, z, f);
    for (int ch = 0; ch < 3; ch++) {
      double want = p.albedo_rgb[ch] / M_PI +
                    p.spec_rgb[ch] * p.f0 / (4 * M_PI * p.beckmann_m * p.beckmann_m);
      CHECK_NEAR(f[ch], want, 1e-12);
    }
    /* Directional albedo int f cos(theta_v) dw_v <= 1, over the
     * half-vector: v = 2 (l.h) h - l, dw_v = 4 (v.h) dw_h; tan(theta_h) =
     * m u, u up to 6 (D below e^-36 beyond), 1500 x 720 points. */
    for (int a = 0; a <= 3; a++) {
      double tl = (a == 3 ? 80 : 30 * a) * M_PI / 180, l[3] = {sin(tl), 0, cos(tl)};
      double m = p.beckmann_m, sum = 0;
      const int NU = 1500, NP = 720;
      double du = 6.0 / NU, dp = 2 * M_PI / NP;
      for (int iu = 0; iu < NU; iu++) {
        double u = (iu + 0.5) * du, th = atan(m * u), dth = m * du / (1 + m * m * u * u);
        for (int ip = 0; ip < NP; ip++) {
          double ph = (ip + 0.5) * dp, h[3] = {sin(th) * cos(ph), sin(th) * sin(ph), cos(th)};
          double lh = l[0] * h[0] + l[1] * h[1] + l[2] * h[2];
          if (lh <= 0) continue;
          double v[3] = {2 * lh * h[0] - l[0], 2 * lh * h[1] - l[1], 2 * lh * h[2] - l[2]};
          if (v[2] <= 0) continue;
          double fs[3], fd = p.albedo_rgb[0] / M_PI;
          btf_outside_brdf(&p, l, v, fs);
          sum += (fs[0] - fd) * v[2] * 4 * lh * sin(th) * dth * dp;
        }
      }
      double total = sum + p.albedo_rgb[0]; /* Lambert: rho exactly */
      CHECK_MSG(sum >= 0 && total <= 1.0, "%s: albedo at %g deg = %.4f (specular %.4f)", cls[c],
                tl * 180 / M_PI, total, sum);
      if (a == 0) {
        /* at normal incidence almost all of the lobe is in the hemisphere
         * and G = 1 where D lives: the specular part is F(l.h) ~ f0 */
        CHECK_MSG(fabs(sum / p.f0 - 1) < 0.05 + 2 * m, "%s: specular albedo at 0 deg %.5f, f0 %.5f",
                  cls[c], sum, p.f0);
      }
    }
  }
}

static double max_of(const btf_data_t *b)
{
  double mx = 0;
  for (size_t i = 0; i < n_entries(b); i++) mx = b->m[i] > mx ? b->m[i] : mx;
  return mx;
}

static void test_classes(const btf_rig_t *rig)
{
  btf_error_t err = {0};
  btf_outside_params_t pb, pd, pr;
  btf_data_t b, d, r, leather;
  CHECK(btf_outside_params_class("outside-b", btf_outside_sample_seed("outside-b", 1, 0), &pb, &err) == 0);
  CHECK(btf_outside_params_class("outside-dark", btf_outside_sample_seed("outside-b", 1, 0), &pd, &err) == 0);
  CHECK(btf_outside_params_class("outside-bright",
                                 btf_outside_sample_seed("outside-bright", 1, 0), &pr, &err) == 0);
  CHECK(btf_outside_render(rig, &pb, &b, &err) == 0);
  CHECK(btf_outside_render(rig, &pd, &d, &err) == 0);
  CHECK(btf_outside_render(rig, &pr, &r, &err) == 0);
  CHECK(btf_sim_render(rig, "leather", btf_sim_sample_seed("leather", 1, 0), &leather, &err) == 0);

  size_t n = n_entries(&b), near = 0, bad = 0;
  for (size_t i = 0; i < n; i++) {
    near += b.m[i] <= 10 * pb.ambient;
    /* outside-dark = outside-b, every lit entry a hundredth (float rounding) */
    double lb = b.m[i] - pb.ambient, ld = d.m[i] - pd.ambient;
    bad += fabs(ld - 0.01 * lb) > 2.5e-7 * (d.m[i] + 0.01 * b.m[i]);
  }
  double frac = (double)near / n;
  CHECK_MSG(frac >= 0.15 && frac <= 0.40, "outside-b: %.3f of the entries within 10x of the floor",
            frac);
  CHECK_MSG(bad == 0, "outside-dark: %zu entries not a hundredth of outside-b's", bad);
  double ratio = max_of(&r) / max_of(&leather);
  CHECK_MSG(ratio >= 50 && ratio <= 200,
            "outside-bright max %.4g / leather-00 max %.4g = %.1f, want 50..200", max_of(&r),
            max_of(&leather), ratio);
  fprintf(stderr, "outside-b: %.3f of entries within 10x of the floor; outside-bright max %.4g = "
          "%.1f x leather-00's %.4g\n", frac, max_of(&r), ratio, max_of(&leather));
  btf_data_free(&b);
  btf_data_free(&d);
  btf_data_free(&r);
  btf_data_free(&leather);
}

int main(void)
{
  btf_rig_t rig;
  btf_error_t err = {0};
  if (btf_rig_preset(&rig, "tiny", &err)) {
    fprintf(stderr, "%s\n", err.msg);
    return 1;
  }
  test_determinism(&rig);
  test_finite(&rig);
  test_hard_shadow();
  test_brdf();
  test_classes(&rig);
  btf_rig_free(&rig);
  return check_result("test-outside");
}
