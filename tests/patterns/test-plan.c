/* test-plan.c — the schedule hooks of patterns/plan.c.
 *
 * - Brightness: for a BTF that lies in the basis's span (B = U V, all
 *   entries > 0), the prior from B recovers V, so the predicted images of a
 *   sample equal the sum over its lit LEDs of B's rows, computed here by
 *   hand; the bracket equals btf_cam_plan_bracket fed with the maximum and
 *   the 1% quantile of those hand sums.
 * - Basis-only prior: the median over every (rot, cam, led) of the
 *   single-LED predictions is the requested median radiance.
 * - Timing: a schedule built with the hooks has predicted_s equal to the
 *   timing model's figure for the whole schedule, and a two-step schedule's
 *   time equals the hand sum of the model's terms (model/physics.h defaults).
 * - A prior that predicts nothing bright fails the build, naming the step.
 */
#include "check.h"
#include "patterns/plan.h"

#include <stdlib.h>
#include <string.h>

static int cmp_f(const void *a, const void *b)
{
  float x = *(const float *)a, y = *(const float *)b;
  return (x > y) - (x < y);
}

int main(void)
{
  btf_error_t e = {0};
  btf_rig_t rig;
  CHECK(btf_rig_preset(&rig, "tiny", &e) == 0);
  int n_lv = btf_rig_n_lv(&rig), n_tx = btf_rig_n_tx(&rig), d = 4;
  float *U = malloc(sizeof(float) * n_lv * d), *V = malloc(sizeof(float) * d * n_tx);
  uint64_t x = 5;
#define RND() (x = x * 6364136223846793005ULL + 1442695040888963407ULL, (double)(x >> 11) / 9007199254740992.0)
  for (int i = 0; i < n_lv * d; i++) U[i] = (float)(0.1 + RND());
  for (int i = 0; i < d * n_tx; i++) V[i] = (float)(0.01 + 0.2 * RND());
  btf_data_t B;
  CHECK(btf_data_alloc(&B, &rig, "span") == 0);
  for (int i = 0; i < n_lv; i++)
    for (int j = 0; j < n_tx; j++) {
      double s = 0;
      for (int k = 0; k < d; k++) s += (double)U[i * d + k] * V[k * n_tx + j];
      B.m[(size_t)i * n_tx + j] = (float)s;
    }
  btf_code_t code;
  CHECK(btf_code_smatrix(rig.n_led, &code, &e) == 0);

  btf_plan_t p;
  btf_plan_init(&p, &rig, U, d);
  CHECK_MSG(btf_plan_prior_btf(&p, &B, &e) == 0, "%s", e.msg);
  CHECK(p.n_prior == n_tx);
  double worst = 0;
  for (int i = 0; i < d * n_tx; i++) worst = fmax(worst, fabs(p.prior[i] - V[i]) / V[i]);
  CHECK_MSG(worst < 1e-3, "prior recovers V to %g", worst);

  int rot = 2, pat = 5, nc = rig.n_cam;
  float *y = malloc(sizeof(float) * nc * n_tx), *h = malloc(sizeof(float) * nc * n_tx);
  CHECK(btf_plan_predict(&p, &code, rot, pat, y, &e) == 0);
  worst = 0;
  for (int c = 0; c < nc; c++)
    for (int j = 0; j < n_tx; j++) {
      double s = 0;
      for (int l = 0; l < rig.n_led; l++)
        if (code.P[pat * rig.n_led + l] != 0)
          s += B.m[(size_t)((rot * nc + c) * rig.n_led + l) * n_tx + j];
      h[c * n_tx + j] = (float)s;
      worst = fmax(worst, fabs(y[c * n_tx + j] - s) / s);
    }
  CHECK_MSG(worst < 1e-3, "predicted image vs hand sum: %g", worst);
  qsort(h, (size_t)nc * n_tx, sizeof(float), cmp_f);
  double mx = h[nc * n_tx - 1], lo = h[(size_t)floor(0.01 * (nc * n_tx - 1))];
  btf_cam_bracket_t want, got;
  btf_cam_model_t cm = btf_cam_model_default();
  CHECK(btf_cam_plan_bracket(&cm, mx, lo, 20, BTF_CAM_MAX_BRACKET, &want, &e) == 0);
  CHECK(btf_plan_bracket(&p, &code, rot, pat, &got, &e) == 0);
  CHECK(got.n == want.n && want.n >= 1);
  for (int k = 0; k < want.n && k < got.n; k++)
    CHECK_NEAR(got.exposure_s[k], want.exposure_s[k], 1e-3);

  /* schedule with the hooks: one bracket per step, time = timing model */
  btf_sample_t smp[] = {{3, 1}, {0, 7}, {3, 0}, {1, 2}, {2, 5}};
  btf_sched_opts_t o;
  btf_plan_sched_opts(&p, &o);
  btf_schedule_t s;
  CHECK_MSG(btf_sched_build(&rig, &code, smp, 5, 0.01, 3, 1, &o, &s, &e) == 0, "%s", e.msg);
  CHECK(p.n_calls == 5);
  double total, end[5];
  CHECK(btf_plan_schedule_time(&p.timing, &s, end, &total, &e) == 0);
  CHECK_NEAR(s.predicted_s, total, 1e-9);
  CHECK_NEAR(end[4], total, 1e-12);
  for (int k = 1; k < 5; k++) CHECK(end[k] > end[k - 1]);
  for (int k = 0; k < 5; k++)
    if (s.steps[k].rot == 2 && s.steps[k].pat == 5) {
      CHECK(s.steps[k].n_exp == want.n);
      CHECK_NEAR(s.steps[k].exposures_s[0], want.exposure_s[0], 1e-3);
    }
  btf_sched_free(&s);

  /* two steps by hand: step 1 at rot 1 (90 deg at tiny): LED switch 0.05,
   * then the longest of settle 1.5, the stage (home 30, then the move
   * d = 90 >= v^2/a = 10 -> 90/10 + 10/10 = 10 s, settle 1) and the first
   * exposure set 0.15; the frame: trigger 0.01, e, readout 0.08. Step 2,
   * same rotation and exposure, other pattern: 0.05 + settle 1.5 and its
   * frame. */
  {
    btf_sched_opts_t o2;
    btf_plan_sched_opts(&p, &o2);
    o2.exposure = NULL; /* one fixed 0.1 s exposure per step */
    o2.fixed_exposure_s = 0.1;
    btf_sample_t two[] = {{1, 3}, {1, 4}};
    CHECK(btf_sched_build(&rig, &code, two, 2, 0, 0, 1, &o2, &s, &e) == 0);
    double rot1 = rig.rot_deg[1];
    double mv = rot1 >= 10 ? rot1 / 10 + 1 : 2 * sqrt(rot1 / 10);
    double hand = 0.05 + (30 + mv + 1) + (0.01 + 0.1 + 0.08) + (0.05 + 1.5) +
                  (0.01 + 0.1 + 0.08);
    CHECK_NEAR(s.predicted_s, hand, 1e-9);
    btf_sched_free(&s);
  }

  /* basis-only prior: the median single-LED prediction is what was asked */
  CHECK(btf_plan_prior_basis(&p, 0.37, &e) == 0 && p.n_prior == 1);
  btf_code_t id;
  CHECK(btf_code_identity(rig.n_led, &id, &e) == 0);
  float *all = malloc(sizeof(float) * n_lv), yy[16];
  for (int r = 0; r < rig.n_rot; r++)
    for (int l = 0; l < rig.n_led; l++) {
      CHECK(btf_plan_predict(&p, &id, r, l, yy, &e) == 0);
      for (int c = 0; c < nc; c++) all[(r * nc + c) * rig.n_led + l] = yy[c];
    }
  qsort(all, n_lv, sizeof(float), cmp_f);
  CHECK_NEAR(0.5 * (all[n_lv / 2 - 1] + all[n_lv / 2]), 0.37, 1e-5);
  CHECK(btf_plan_prior_basis(&p, -1, &e) == BTF_EINVAL);

  /* a prior predicting nothing positive fails the build */
  for (int k = 0; k < d; k++) p.prior[k] = -1;
  CHECK(btf_sched_build(&rig, &code, smp, 5, 0.01, 3, 1, &o, &s, &e) != 0 &&
        strstr(e.msg, "brightness prediction"));
  CHECK(strstr(p.last_err.msg, "positive") != NULL);

  free(all), free(y), free(h), free(U), free(V);
  btf_code_free(&id), btf_code_free(&code);
  btf_plan_free(&p);
  btf_data_free(&B);
  btf_rig_free(&rig);
  return check_result("plan");
}
