/* test-select-relative.c — btf_select_relative_basis (patterns.h):
 *  - every entry equals U[l,k] * max(|U[l,0]|, 1e-3 median |U[:,0]|)^-power,
 *    the median recomputed here by sorting (independent of core's select);
 *  - power 0 is the identity; in place equals out of place;
 *  - on a basis whose rows for half the LEDs are 100x darker (same shapes),
 *    FAST on the relative basis (power 1) takes more dark-LED samples than
 *    FAST on U, and at least a quarter of its samples
 *    (the point of the relative metric: the dark rows get sampled);
 *  - errors: bad power/sizes, a NaN in the first column, a first column that
 *    is zero on most rows.
 * Rig `tiny` (24 LEDs x 3 cams x 4 rots), d = 16, single-LED code. */
#include "check.h"
#include "sel-util.h"

static int cmpf(const void *a, const void *b)
{
  float x = *(const float *)a, y = *(const float *)b;
  return x < y ? -1 : x > y;
}

int main(void)
{
  btf_error_t e;
  btf_rig_t rig = {0};
  CHECK(btf_rig_preset(&rig, "tiny", &e) == 0);
  const int d = 16, n_lv = btf_rig_n_lv(&rig), nl = rig.n_led;
  float *U = malloc(sizeof(float) * n_lv * d), *R = malloc(sizeof(float) * n_lv * d);
  float *S = malloc(sizeof(float) * n_lv * d), *b = malloc(sizeof(float) * n_lv);
  float sigma[16];
  su_basis(n_lv, d, U, sigma);
  /* half the LEDs 100x darker: the row brightness spreads over two decades */
  for (int l = 0; l < n_lv; l++)
    if (l % nl < nl / 2)
      for (int k = 0; k < d; k++)
        U[(size_t)l * d + k] *= 0.01f;

  /* exact values against an independent median */
  for (int l = 0; l < n_lv; l++)
    b[l] = fabsf(U[(size_t)l * d]);
  qsort(b, n_lv, sizeof *b, cmpf);
  double med = n_lv % 2 ? b[n_lv / 2] : 0.5 * ((double)b[n_lv / 2 - 1] + b[n_lv / 2]);
  double pw[3] = {0.0, 0.5, 1.0};
  for (int t = 0; t < 3; t++) {
    CHECK(btf_select_relative_basis(U, n_lv, d, pw[t], R, &e) == 0);
    double worst = 0;
    for (int l = 0; l < n_lv; l++) {
      double v = fabs((double)U[(size_t)l * d]), fl = 1e-3 * med;
      double s = pow(v > fl ? v : fl, -pw[t]);
      for (int k = 0; k < d; k++) {
        double ref = s * U[(size_t)l * d + k];
        double err = fabs(R[(size_t)l * d + k] - ref) / (fabs(ref) + 1e-30);
        worst = err > worst ? err : worst;
      }
    }
    CHECK_MSG(worst < 1e-6, "power %g: worst relative entry error %g", pw[t], worst);
    if (t == 0)
      CHECK(memcmp(R, U, sizeof(float) * n_lv * d) == 0);
  }
  /* in place == out of place */
  memcpy(S, U, sizeof(float) * n_lv * d);
  CHECK(btf_select_relative_basis(S, n_lv, d, 0.5, S, &e) == 0);
  CHECK(btf_select_relative_basis(U, n_lv, d, 0.5, R, &e) == 0);
  CHECK(memcmp(R, S, sizeof(float) * n_lv * d) == 0);

  /* the relative basis makes FAST sample the dark LEDs: power 1 maps both
   * halves to the same brightness, so they should be taken about equally */
  CHECK(btf_select_relative_basis(U, n_lv, d, 1.0, R, &e) == 0);
  {
    btf_code_t code;
    CHECK(btf_code_identity(nl, &code, &e) == 0);
    const int ns = 12;
    int dark[2];
    for (int t = 0; t < 2; t++) {
      btf_select_opts_t o;
      btf_select_opts_default(&o);
      o.method = BTF_SELECT_FAST;
      o.seed = 3;
      o.max_trials = 400;
      btf_sample_t out[12];
      double kap;
      CHECK(btf_select(&rig, t ? R : U, sigma, d, &code, ns, &o, out, &kap, &e) == 0);
      dark[t] = 0;
      for (int i = 0; i < ns; i++)
        dark[t] += out[i].pat < nl / 2;
    }
    fprintf(stderr, "dark-LED samples of %d: %d on U, %d on the relative basis\n", ns, dark[0],
            dark[1]);
    CHECK(dark[1] >= ns / 4);
    CHECK_MSG(dark[1] > dark[0], "relative selection took %d dark samples, plain %d", dark[1],
              dark[0]);
    btf_code_free(&code);
  }

  /* errors */
  CHECK(btf_select_relative_basis(U, n_lv, d, -1, R, &e) == BTF_EINVAL);
  CHECK(btf_select_relative_basis(U, n_lv, d, NAN, R, &e) == BTF_EINVAL);
  CHECK(btf_select_relative_basis(U, 0, d, 0.5, R, &e) == BTF_EINVAL);
  CHECK(btf_select_relative_basis(NULL, n_lv, d, 0.5, R, &e) == BTF_EINVAL);
  memcpy(S, U, sizeof(float) * n_lv * d);
  S[5 * d] = NAN;
  CHECK(btf_select_relative_basis(S, n_lv, d, 0.5, R, &e) == BTF_ENUMERIC);
  CHECK(strstr(e.msg, "U[5][0]") != NULL);
  for (int l = 0; l < n_lv; l++)
    S[(size_t)l * d] = l < n_lv / 2 + 1 ? 0.0f : 1.0f;
  CHECK(btf_select_relative_basis(S, n_lv, d, 0.5, R, &e) == BTF_ENUMERIC);
  free(U), free(R), free(S), free(b);
  btf_rig_free(&rig);
  return check_result("select-relative");
}
