/* test-logest.c — the calibrated estimate's model (solver.h btf_logest_t)
 * against answers worked out by hand from its formula:
 *   est(r) = sqrt(e0^2 + c^2 (r^2b - r0^2b)), est = e0 for r <= r0.
 * Also its refusals and the edges: no usable calibration point, points at
 * the reference, NaN and Inf, r = 0, a zero reference. */
#include "check.h"
#include "solver/solver.h"

#include <math.h>

int main(void)
{
  btf_error_t err = {0};
  const double e0 = 0.25, r0 = 0.03, b = BTF_LOGEST_B;
  /* points made by the model with c = 4.2: the fit must recover it */
  const double c_true = 4.2;
  double r[4] = {0.1, 0.3, 0.7, 0.031}, e[4];
  for (int i = 0; i < 4; i++)
    e[i] = sqrt(e0 * e0 + c_true * c_true * (pow(r[i], 2 * b) - pow(r0, 2 * b)));
  btf_logest_t m;
  CHECK(btf_logest_fit(e0, r0, r, e, 4, &m, &err) == 0);
  CHECK_NEAR(m.c, c_true, 1e-12);
  /* the fourth point sits at the reference (1.03x): too close to carry c */
  CHECK(m.n_cal == 3);
  CHECK(m.b == b && m.e0 == e0 && m.r0 == r0);
  /* known answers: at the reference its own error; 0.5 worked by hand:
   * 0.5^1.7 = 0.307786, 0.03^1.7 = 0.002585, 0.0625 + 17.64 * 0.305201 */
  CHECK_NEAR(btf_logest_apply(&m, r0), e0, 1e-12);
  CHECK_NEAR(btf_logest_apply(&m, 0.5), sqrt(0.0625 + 17.64 * (pow(0.5, 1.7) - pow(0.03, 1.7))),
             1e-12);
  CHECK_NEAR(btf_logest_apply(&m, 0.5), 2.3338, 1e-3);
  /* a smaller residual than the reference's is no better than in class */
  CHECK(btf_logest_apply(&m, 0.0) == e0);
  CHECK(btf_logest_apply(&m, 0.01) == e0);
  /* monotone in r */
  double prev = 0;
  for (double x = 0.03; x < 5; x *= 1.3) {
    double v = btf_logest_apply(&m, x);
    CHECK_MSG(v >= prev, "est(%g) = %g below est of a smaller r (%g)", x, v, prev);
    prev = v;
  }
  /* non-finite or negative residuals, no model: NaN, never a number */
  CHECK(isnan(btf_logest_apply(&m, NAN)));
  CHECK(isnan(btf_logest_apply(&m, INFINITY)));
  CHECK(isnan(btf_logest_apply(&m, -1)));
  CHECK(isnan(btf_logest_apply(NULL, 0.1)));
  btf_logest_t z = {0};
  CHECK(isnan(btf_logest_apply(&z, 0.1)));
  /* points that are NaN, Inf or no worse than the reference are skipped; with
   * none left, c is the documented default and n_cal says so */
  double rb[3] = {NAN, 0.2, 0.02}, eb[3] = {1.0, INFINITY, 0.2};
  CHECK(btf_logest_fit(e0, r0, rb, eb, 3, &m, &err) == 0);
  CHECK(m.n_cal == 0 && m.c == BTF_LOGEST_C0);
  CHECK(btf_logest_fit(e0, r0, NULL, NULL, 0, &m, &err) == 0);
  CHECK(m.n_cal == 0 && m.c == BTF_LOGEST_C0);
  /* a point with e well above e0 but r below r0 is inconsistent: skipped */
  double rc_[1] = {0.01}, ec_[1] = {1.0};
  CHECK(btf_logest_fit(e0, r0, rc_, ec_, 1, &m, &err) == 0 && m.n_cal == 0);
  /* the reference must be a measurement */
  CHECK(btf_logest_fit(0, r0, r, e, 3, &m, &err) == BTF_EINVAL);
  CHECK(btf_logest_fit(e0, NAN, r, e, 3, &m, &err) == BTF_EINVAL);
  CHECK(btf_logest_fit(e0, INFINITY, r, e, 3, &m, &err) == BTF_EINVAL);
  CHECK(btf_logest_fit(e0, r0, NULL, e, 3, &m, &err) == BTF_EINVAL);
  /* two calibration points with their own c's: the geometric mean */
  double r2[2] = {0.2, 0.6}, e2[2];
  const double c1 = 3.0, c2 = 6.0;
  e2[0] = sqrt(e0 * e0 + c1 * c1 * (pow(r2[0], 2 * b) - pow(r0, 2 * b)));
  e2[1] = sqrt(e0 * e0 + c2 * c2 * (pow(r2[1], 2 * b) - pow(r0, 2 * b)));
  CHECK(btf_logest_fit(e0, r0, r2, e2, 2, &m, &err) == 0);
  CHECK_NEAR(m.c, sqrt(c1 * c2), 1e-12);
  /* anchored: each point made by the model against its own anchor, with
   * c = 4.2; against the reference's full-schedule anchor instead, the
   * same points give another c (so the test can fail). The second point's
   * anchor is not finite and the fourth sits 1.2x its anchor: skipped. */
  {
    const double ra[4] = {0.25, 0.5, 0.4, 0.12}, a0e[4] = {0.3, 0.35, 0.3, 0.3},
                 a0r[4] = {0.1, NAN, 0.12, 0.1};
    double ea[4];
    for (int i = 0; i < 4; i++)
      ea[i] = sqrt(a0e[i] * a0e[i] +
                   c_true * c_true * (pow(ra[i], 2 * b) - pow(isfinite(a0r[i]) ? a0r[i] : r0, 2 * b)));
    btf_logest_t ma, mf;
    CHECK(btf_logest_fit_anchored(e0, r0, ra, ea, a0e, a0r, 4, &ma, &err) == 0);
    CHECK_NEAR(ma.c, c_true, 1e-12);
    CHECK(ma.n_cal == 2 && ma.e0 == e0 && ma.r0 == r0);
    CHECK(btf_logest_fit_anchored(e0, r0, ra, ea, NULL, NULL, 4, &mf, &err) == 0);
    CHECK_MSG(fabs(mf.c - c_true) > 0.05, "unanchored c %g should differ from %g", mf.c, c_true);
    /* NULL anchors are btf_logest_fit's */
    CHECK(btf_logest_fit(e0, r0, ra, ea, 4, &ma, &err) == 0 && ma.c == mf.c);
    /* both anchors or neither */
    CHECK(btf_logest_fit_anchored(e0, r0, ra, ea, a0e, NULL, 4, &ma, &err) == BTF_EINVAL);
  }
  /* which calibration reads an extended scan: the union's only past the
   * default's steps and only with a reference */
  {
    btf_logest_t d = {0}, x = {0}, none = {0};
    d.e0 = 0.2, x.e0 = 0.3;
    CHECK(btf_logest_pick(&d, &x, 19, 18) == &x);
    CHECK(btf_logest_pick(&d, &x, 18, 18) == &d);
    CHECK(btf_logest_pick(&d, &x, 12, 18) == &d);
    CHECK(btf_logest_pick(&d, NULL, 40, 18) == &d);
    CHECK(btf_logest_pick(&d, &none, 40, 18) == &d);
  }
  /* prefixes: e0 and r0 interpolated linearly in the steps, clamped */
  btf_logest_t p = m;
  p.n_k = 3;
  p.k[0] = 10, p.e0k[0] = 0.4, p.r0k[0] = 0.05;
  p.k[1] = 14, p.e0k[1] = 0.3, p.r0k[1] = 0.04;
  p.k[2] = 16, p.e0k[2] = 0.25, p.r0k[2] = 0.03;
  btf_logest_t a = btf_logest_at(&p, 12);
  CHECK_NEAR(a.e0, 0.35, 1e-12);
  CHECK_NEAR(a.r0, 0.045, 1e-12);
  CHECK(a.c == p.c && a.b == p.b);
  a = btf_logest_at(&p, 15);
  CHECK_NEAR(a.e0, 0.275, 1e-12);
  a = btf_logest_at(&p, 14);
  CHECK(a.e0 == 0.3 && a.r0 == 0.04);
  a = btf_logest_at(&p, 3);      /* before the first: the first */
  CHECK(a.e0 == 0.4 && a.r0 == 0.05);
  a = btf_logest_at(&p, 40);     /* past the last: the full schedule's */
  CHECK(a.e0 == 0.25 && a.r0 == 0.03);
  /* at a prefix, a residual at its reference reads its reference error */
  a = btf_logest_at(&p, 12);
  CHECK_NEAR(btf_logest_apply(&a, 0.045), 0.35, 1e-12);
  /* no prefixes: the model itself */
  a = btf_logest_at(&m, 12);
  CHECK(a.e0 == m.e0 && a.r0 == m.r0);
  /* the full schedule's prediction from a prefix: the reference's full
   * error plus the sample's excess over the prefix's reference, by hand */
  p.e0 = 0.25, p.r0 = 0.03;
  CHECK_NEAR(btf_logest_final(&p, 12, 0.045), 0.25, 1e-12); /* in class: e0 */
  CHECK_NEAR(btf_logest_final(&p, 12, 0.01), 0.25, 1e-12);  /* below r0(k): e0 */
  {
    const double rr = 0.5, x = p.c * p.c * (pow(rr, 2 * b) - pow(0.045, 2 * b));
    const double fin = sqrt(0.25 * 0.25 + x), now = sqrt(0.35 * 0.35 + x);
    CHECK_NEAR(btf_logest_final(&p, 12, rr), fin, 1e-12);
    a = btf_logest_at(&p, 12);
    CHECK_NEAR(btf_logest_apply(&a, rr), now, 1e-12);
    /* out of the basis the rest of the schedule is predicted to gain
     * little: the stop_gain rule's ratio nears 1 */
    CHECK(now / fin < 1.1 && 0.35 / 0.25 > 1.1);
  }
  CHECK_NEAR(btf_logest_final(&p, 40, 0.03), 0.25, 1e-12); /* at the end: e0 */
  /* the stop rule on it: within (1 + g), and never on NaN */
  CHECK(btf_logest_gain_reached(0.33, 0.30, 0.1) && !btf_logest_gain_reached(0.34, 0.30, 0.1));
  CHECK(!btf_logest_gain_reached(NAN, 0.3, 0.1) && !btf_logest_gain_reached(0.3, NAN, 0.1));
  CHECK(isnan(btf_logest_final(&p, 12, NAN)));
  CHECK(isnan(btf_logest_final(&p, 12, -1)));
  btf_logest_t none = {0};
  CHECK(isnan(btf_logest_final(&none, 12, 0.1)));
  /* fit resets the prefixes */
  CHECK(btf_logest_fit(e0, r0, r, e, 4, &p, &err) == 0 && p.n_k == 0);
  return check_result("logest");
}
