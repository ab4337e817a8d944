/* test-fallback-plan.c — the fallback extension's one plan
 * (patterns/plan.h btf_plan_fallback), the executor's budget cut as the
 * eval and the calibration apply it (simscan.h btf_simscan_cut_steps), and
 * the calibration at that cut (btf_simscan_calibrate with a cut), at `tiny`.
 *
 * Known answers:
 *  - the union is the default's steps unchanged, then the fallback's, each
 *    lighting the LEDs its own code's row does; its predicted time is the
 *    timing model's over the union;
 *  - in 3 passes the fallback's first n_rot steps visit every rotation,
 *    in 1 pass they do not (3 samples per rotation);
 *  - the cut keeps the longest prefix of at least n_min steps whose end
 *    time is within the budget (end times from the timing model);
 *  - a budget no scan reaches calibrates exactly as no cut; a budget below
 *    the default's time fits every calibration sample on the default's
 *    steps; a budget between leaves the samples cut at the default's steps
 *    out of the slope; and c is the geometric mean of each point's c
 *    against the reference at those steps, worked out here from the
 *    formula (solver.h btf_logest_t). */
#include "check.h"
#include "patterns/plan.h"
#include "simscan/simscan.h"
#include "sim/sim.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* btf_plan_select_fn: a fixed selection, 3 samples per rotation */
typedef struct {
  int n_rot, n_pat, fail;
} sel_t;

static int pick(void *user, int n, btf_sample_t *s, double *lambda, double *kappa,
                btf_error_t *err)
{
  sel_t *c = user;
  if (c->fail) return btf_error_set(err, BTF_ECANCELED, "selection cancelled");
  for (int i = 0; i < n; i++) s[i] = (btf_sample_t){i % c->n_rot, (7 * i + i / c->n_rot) % c->n_pat};
  *lambda = 0.5, *kappa = 7;
  return 0;
}

static int all_rotations(const btf_schedule_t *s, int from, int n, int n_rot)
{
  int seen[64] = {0}, k = 0;
  for (int i = from; i < from + n && i < s->n_steps; i++) k += !seen[s->steps[i].rot]++;
  return k == n_rot;
}

int main(void)
{
  btf_error_t e = {0};
  btf_rig_t rig;
  CHECK(btf_rig_preset(&rig, "tiny", &e) == 0);
  const int n_lv = btf_rig_n_lv(&rig), n_tx = btf_rig_n_tx(&rig);
  btf_code_t sm, arc;
  CHECK(btf_code_from_spec("smatrix", &rig, &sm, &e) == 0);
  CHECK(btf_code_arc(&rig, 3, &arc, &e) == 0);
  /* the brightness tables of both codes from two leathers, and a log
   * basis from four */
  btf_data_t L[4];
  const float *D[4];
  btf_expo_table_t tab[2];
  CHECK(btf_expo_table_init(&tab[0], sm.name, rig.n_rot, sm.n_pat, 2, &e) == 0);
  CHECK(btf_expo_table_init(&tab[1], arc.name, rig.n_rot, arc.n_pat, 2, &e) == 0);
  for (int m = 0; m < 4; m++) {
    CHECK(btf_sim_render(&rig, "leather", btf_sim_sample_seed("leather", 1, m), &L[m], &e) == 0);
    D[m] = L[m].m;
    if (m < 2) {
      CHECK(btf_expo_table_fold(&tab[0], &rig, sm.P, &L[m], 0.01, &e) == 0);
      CHECK(btf_expo_table_fold(&tab[1], &rig, arc.P, &L[m], 0.01, &e) == 0);
    }
  }
  btf_logbasis_t lb;
  CHECK_MSG(btf_logbasis_train(4, D, n_lv, n_tx, 16, &lb, &e) == 0, "%s", e.msg);
  btf_plan_t pl;
  btf_plan_init(&pl, &rig, NULL, 0);
  pl.tables = tab;
  pl.n_tables = 2;

  /* the default: 10 S-matrix steps */
  const int n_def = 10, n_fb = 3 * rig.n_rot;
  btf_sample_t ds[10];
  for (int i = 0; i < n_def; i++) ds[i] = (btf_sample_t){i % rig.n_rot, (3 * i) % sm.n_pat};
  btf_sched_opts_t so;
  btf_plan_sched_opts(&pl, &so);
  btf_schedule_t def;
  CHECK_MSG(btf_sched_build(&rig, &sm, ds, n_def, 0, 0, 42, &so, &def, &e) == 0, "%s", e.msg);
  double t_def;
  CHECK(btf_plan_schedule_time(&pl.timing, &def, NULL, &t_def, &e) == 0);

  /* the union */
  sel_t sel = {rig.n_rot, arc.n_pat, 0};
  btf_schedule_t fb, un, fb1, un1;
  CHECK_MSG(btf_plan_fallback(&pl, &arc, &def, n_fb, 3, pick, &sel, &fb, &un, &e) == 0, "%s",
            e.msg);
  CHECK(fb.n_steps == n_fb && un.n_steps == n_def + n_fb);
  CHECK(fb.basis_fp == 42 && un.basis_fp == 42 && fb.kappa == 7);
  for (int k = 0; k < n_def; k++) {
    const btf_sched_step_t *a = &def.steps[k], *b = &un.steps[k];
    CHECK(a->rot == b->rot && a->n_exp == b->n_exp &&
          !memcmp(a->exposures_s, b->exposures_s, sizeof(double) * (size_t)a->n_exp));
    CHECK(!memcmp(def.P + (size_t)a->pat * rig.n_led, un.P + (size_t)b->pat * rig.n_led,
                  sizeof(float) * rig.n_led));
  }
  for (int k = 0; k < n_fb; k++) {
    const btf_sched_step_t *a = &fb.steps[k], *b = &un.steps[n_def + k];
    CHECK(a->rot == b->rot && a->n_exp == b->n_exp);
    CHECK(!memcmp(arc.P + (size_t)a->pat * rig.n_led, un.P + (size_t)b->pat * rig.n_led,
                  sizeof(float) * rig.n_led));
  }
  double t_un;
  CHECK(btf_plan_schedule_time(&pl.timing, &un, NULL, &t_un, &e) == 0);
  CHECK_NEAR(un.predicted_s, t_un, 1e-9 * t_un);
  CHECK(t_un > t_def);
  /* passes: 3 samples per rotation; in 3 passes the first pass is one per
   * rotation, in one pass each rotation's 3 come together */
  CHECK(all_rotations(&un, n_def, rig.n_rot, rig.n_rot));
  CHECK(btf_plan_fallback(&pl, &arc, &def, n_fb, 1, pick, &sel, &fb1, &un1, &e) == 0);
  CHECK(!all_rotations(&un1, n_def, rig.n_rot, rig.n_rot));
  btf_sched_free(&fb1), btf_sched_free(&un1);
  /* refusals, with nothing left allocated */
  sel.fail = 1;
  CHECK(btf_plan_fallback(&pl, &arc, &def, n_fb, 3, pick, &sel, &fb1, &un1, &e) == BTF_ECANCELED);
  CHECK(fb1.steps == NULL && un1.steps == NULL && fb1.n_steps == 0);
  sel.fail = 0;
  CHECK(btf_plan_fallback(&pl, &arc, &def, 0, 3, pick, &sel, &fb1, &un1, &e) == BTF_EINVAL);
  CHECK(btf_plan_fallback(&pl, &arc, &def, n_fb, 0, pick, &sel, &fb1, &un1, &e) == BTF_EINVAL);
  CHECK(btf_plan_fallback(&pl, &arc, &def, n_fb, 3, NULL, &sel, &fb1, &un1, &e) == BTF_EINVAL);

  /* the cut */
  double end[64];
  CHECK(un.n_steps <= 64);
  CHECK(btf_plan_schedule_time(&pl.timing, &un, end, &t_un, &e) == 0);
  btf_simscan_cut_t cut = {.timing = pl.timing, .n_min = n_def};
  int k;
  cut.budget_s = 0.5 * (end[n_def + 3] + end[n_def + 4]);
  CHECK(btf_simscan_cut_steps(&cut, &un, &k, &e) == 0 && k == n_def + 4);
  cut.budget_s = end[n_def + 3];
  CHECK(btf_simscan_cut_steps(&cut, &un, &k, &e) == 0 && k == n_def + 4);
  cut.budget_s = 0.5 * end[0]; /* below the default's time: the default */
  CHECK(btf_simscan_cut_steps(&cut, &un, &k, &e) == 0 && k == n_def);
  cut.budget_s = 2 * t_un;
  CHECK(btf_simscan_cut_steps(&cut, &un, &k, &e) == 0 && k == un.n_steps);
  CHECK(btf_simscan_cut_steps(NULL, &un, &k, &e) == 0 && k == un.n_steps);

  /* the calibration: no cut, a cut no scan reaches, a cut at the default */
  btf_cam_model_t cam = btf_cam_model_default();
  btf_logfit_opts_t fo;
  btf_logfit_opts_default(&fo);
  btf_logest_t e_none, e_far, e_def;
  btf_simscan_point_t pn[BTF_SIMSCAN_NCAL + 1], pd[BTF_SIMSCAN_NCAL + 1];
  CHECK_MSG(btf_simscan_calibrate(&rig, &cam, &pl.expo, &lb, &fo, &un, NULL, &L[0], NULL, 1, 9,
                                  0, &e_none, pn, &e) == 0, "%s", e.msg);
  cut.budget_s = 1e12;
  CHECK(btf_simscan_calibrate(&rig, &cam, &pl.expo, &lb, &fo, &un, &cut, &L[0], NULL, 1, 9, 0,
                              &e_far, NULL, &e) == 0);
  CHECK(e_far.c == e_none.c && e_far.e0 == e_none.e0 && e_far.r0 == e_none.r0 &&
        e_far.n_k == e_none.n_k);
  for (int i = 0; i <= BTF_SIMSCAN_NCAL; i++) CHECK(pn[i].steps == un.n_steps);
  /* below the default's planned time: every sample, however bright, runs
   * the default's steps alone (the executor always runs those) */
  cut.budget_s = 0.5 * end[0];
  CHECK(btf_simscan_calibrate(&rig, &cam, &pl.expo, &lb, &fo, &un, &cut, &L[0], NULL, 1, 9, 0,
                              &e_def, pd, &e) == 0);
  /* the reference's anchor stays the full union; the cut's steps are a prefix */
  CHECK(pd[0].steps == un.n_steps && e_def.e0 == e_none.e0);
  int at = -1;
  for (int i = 0; i < e_def.n_k; i++)
    if (e_def.k[i] == n_def) at = i;
  CHECK_MSG(at >= 0, "the default's %d steps are not among the reference's prefixes", n_def);
  double acc = 0;
  int used = 0;
  const double b2 = 2 * BTF_LOGEST_B;
  for (int i = 1; i <= BTF_SIMSCAN_NCAL; i++) {
    CHECK_MSG(pd[i].steps == n_def, "%s fitted on %d steps, not the default's %d", pd[i].name,
              pd[i].steps, n_def);
    const double ae = e_def.e0k[at], ar = e_def.r0k[at];
    if (pd[i].r < BTF_LOGEST_MIN_SPREAD * ar || pd[i].e < BTF_LOGEST_MIN_SPREAD * ae) continue;
    acc += 0.5 * log((pd[i].e * pd[i].e - ae * ae) / (pow(pd[i].r, b2) - pow(ar, b2)));
    used++;
  }
  CHECK_MSG(used >= 1, "no calibration sample at the cut is worse than the reference");
  CHECK(e_def.n_cal == used);
  CHECK_NEAR(e_def.c, exp(acc / used), 1e-9 * e_def.c);

  /* a budget between: the points the budget left at the default's steps
   * carry no slope (btfd reads those scans with the default's
   * calibration), unless all were left there; each other point against the
   * reference's prefixes, interpolated here by hand */
  btf_logest_t e_mid;
  btf_simscan_point_t pm[BTF_SIMSCAN_NCAL + 1];
  cut.budget_s = end[n_def + 5];
  CHECK(btf_simscan_calibrate(&rig, &cam, &pl.expo, &lb, &fo, &un, &cut, &L[0], NULL, 1, 9, 0,
                              &e_mid, pm, &e) == 0);
  int beyond = 0;
  for (int i = 1; i <= BTF_SIMSCAN_NCAL; i++) beyond += pm[i].steps > n_def;
  acc = 0, used = 0;
  for (int i = 1; i <= BTF_SIMSCAN_NCAL; i++) {
    if (beyond && pm[i].steps <= n_def) continue;
    int j = 0;
    while (j + 1 < e_mid.n_k && e_mid.k[j + 1] <= pm[i].steps) j++;
    double ae = e_mid.e0k[j], ar = e_mid.r0k[j];
    if (j + 1 < e_mid.n_k && pm[i].steps > e_mid.k[j]) {
      const double t = (double)(pm[i].steps - e_mid.k[j]) / (e_mid.k[j + 1] - e_mid.k[j]);
      ae += t * (e_mid.e0k[j + 1] - ae), ar += t * (e_mid.r0k[j + 1] - ar);
    }
    if (pm[i].r < BTF_LOGEST_MIN_SPREAD * ar || pm[i].e < BTF_LOGEST_MIN_SPREAD * ae) continue;
    acc += 0.5 * log((pm[i].e * pm[i].e - ae * ae) / (pow(pm[i].r, b2) - pow(ar, b2)));
    used++;
  }
  fprintf(stderr, "budget %.0f s: calibration samples at %d, %d, %d steps, %d of them past the "
          "default's %d; c %.3f from %d\n", cut.budget_s, pm[1].steps, pm[2].steps, pm[3].steps,
          beyond, n_def, e_mid.c, e_mid.n_cal);
  CHECK(e_mid.n_cal == used);
  if (used) CHECK_NEAR(e_mid.c, exp(acc / used), 1e-9 * e_mid.c);

  btf_sched_free(&fb), btf_sched_free(&un), btf_sched_free(&def);
  btf_logbasis_free(&lb);
  for (int m = 0; m < 4; m++) btf_data_free(&L[m]);
  btf_expo_table_free(&tab[0]), btf_expo_table_free(&tab[1]);
  btf_plan_free(&pl);
  btf_code_free(&sm), btf_code_free(&arc);
  btf_rig_free(&rig);
  return check_result("fallback-plan");
}
