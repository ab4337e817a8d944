/* cmd-plan.c — `btf plan`: sample selection plus the schedule the rig runs.
 *
 * The basis file gives the geometry (U's rows are in the rig layout); --rig
 * gives the camera and timing records of the rig file (model/physics.h) and
 * must describe the same geometry. Selection minimises κ_λ(S M U Σ)
 * (patterns.h); the schedule's brackets come from patterns/plan.c's brightness
 * prediction (--db: sim's brightness table over a database, the prediction
 * btfd's defaults and btf eval use; --prior: a stored BTF of the class;
 * else the basis's first component at --median-radiance), planned as
 * btfd's executor starts (sim.h's auto exposure), and its predicted time is
 * the timing model's. The schedule's "lambda" is the selection's λ (the one its κ was
 * measured at).
 */
#include "tools/btf-tool.h"
#include "tools/plan-k.h"
#include "patterns/plan.h"
#include "config/config.h"

#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The synthetic database's typical radiance: medians of every entry of a
 * `btf synth` database at `tiny` lie in 0.012..0.082 (fabric, leather,
 * metal), 0.03 the middle one; leathers at `small` have 0.011..0.013.
 * Measured at `small` (basis of 11 leathers, held-out leather-11, QR199,
 * n_s 50, seeded noise; mean relative error / log-RMSE of the result):
 *   --prior leather-00          21.9 s exposing, 3 samples saturated,  1.77 / 0.148
 *   basis only, 0.03 (default)  12.1 s,          none saturated,       2.21 / 0.170
 *   basis only, 0.012           30.3 s,          12553 (3%) saturated, 1.69 / 0.141
 * The basis-only prediction has no texture, so the database's own median
 * leaves no headroom for bright texels; the default errs towards short
 * exposures (no sample lost to saturation), and --prior is the better plan. */
#define PLAN_MEDIAN_RADIANCE 0.03

static void usage(FILE *f)
{
  fprintf(f,
          "usage: btf plan --basis B.exr --ns N --out sched.json [--rig R]\n"
          "                [--code smatrix|identity|klimit:K|arc:K] [--method fast|exchange]\n"
          "                [--time-limit S] [--lambda L] [--seed N]\n"
          "                [--db DIR | --prior DIR.btf.d | --median-radiance R]\n"
          "                [--rotations I,J,...] [--passes P] [--design kappa|bayes]\n"
          "Selects N samples (rotation, pattern) minimising the condition number of\n"
          "S M U Sigma, orders them into rig steps with exposure brackets and prints\n"
          "kappa and the predicted rig time. --rig (default: the basis's rig name)\n"
          "gives the camera and timing model and must match the basis's geometry.\n"
          "Each step stores its predicted brightness, which btfd's executor (and btf\n"
          "simulate, btf eval) meter the sample against: from --db (the brightness of\n"
          "the code's patterns over a database of the class, as btfd's defaults and\n"
          "btf eval plan), --prior (one stored BTF of the class, never the sample to\n"
          "scan) or, without either, the basis's first component scaled to median\n"
          "radiance R (default %g, the synthetic database's). The brackets are the\n"
          "executor's first plan of an in-class sample.\n"
          "--lambda: selection lambda (default automatic, patterns.h).\n"
          "--rotations: sample only at these turntable rotation indices (0-based;\n"
          "default all): less travel for a shorter scan, at some error (docs/rig-model.md).\n"
          "--passes: walk the rotations P times back and forth (1..8, default 1), each\n"
          "pass a share of every rotation's patterns: what an early stop needs\n"
          "(docs/quality.md), for the turntable's moves once more per pass.\n"
          "--design: kappa (default) selects on the condition number; bayes, for a log\n"
          "basis, on the log fit's expected error under the basis prior (patterns.h\n"
          "BTF_GREEDY_BAYES). With a log basis both print that expected error.\n",
          PLAN_MEDIAN_RADIANCE);
}

/* "I,J,..." -> n_rot flags (malloc'd), or NULL after saying why: every
 * entry a whole number in 0..n_rot-1, none twice, at least one. */
static unsigned char *parse_rotations(const char *spec, int n_rot, int *n_ok)
{
  unsigned char *ok = calloc((size_t)n_rot, 1);
  if (!ok) {
    fprintf(stderr, "btf plan: out of memory\n");
    return NULL;
  }
  *n_ok = 0;
  const char *p = spec;
  for (;;) {
    char *end;
    errno = 0;
    long v = strtol(p, &end, 10);
    if (end == p || errno || (*end && *end != ',') || v < 0 || v >= n_rot) {
      fprintf(stderr, "btf plan: --rotations '%s': expected comma-separated rotation indices "
              "in 0..%d\n", spec, n_rot - 1);
      free(ok);
      return NULL;
    }
    if (ok[v]) {
      fprintf(stderr, "btf plan: --rotations '%s': rotation %ld given twice\n", spec, v);
      free(ok);
      return NULL;
    }
    ok[v] = 1;
    ++*n_ok;
    if (!*end) break;
    p = end + 1;
  }
  return ok;
}

int cmd_plan(int argc, char **argv)
{
  const char *basis = NULL, *out = NULL, *rig_spec = NULL, *code_spec = "smatrix";
  const char *prior = NULL, *rot_spec = NULL, *db_dir = NULL;
  int ns = 0, method = BTF_SELECT_FAST, passes = 1, bayes = 0;
  double tlim = 0, lambda = -1, med = PLAN_MEDIAN_RADIANCE;
  uint64_t seed = 1;
  static const struct option opts[] = {
      {"basis", required_argument, 0, 'b'},  {"out", required_argument, 0, 'o'},
      {"rig", required_argument, 0, 'r'},    {"ns", required_argument, 0, 'n'},
      {"code", required_argument, 0, 'c'},   {"method", required_argument, 0, 'm'},
      {"time-limit", required_argument, 0, 't'}, {"lambda", required_argument, 0, 'l'},
      {"seed", required_argument, 0, 's'},   {"prior", required_argument, 0, 'p'},
      {"median-radiance", required_argument, 0, 'M'}, {"help", no_argument, 0, 'h'},
      {"rotations", required_argument, 0, 'R'}, {"db", required_argument, 0, 'D'},
      {"passes", required_argument, 0, 'P'}, {"design", required_argument, 0, 'E'},
      {0, 0, 0, 0}};
  int ch;
  while ((ch = getopt_long(argc, argv, "b:o:r:n:c:m:t:l:s:p:M:hR:D:P:E:", opts, NULL)) != -1) {
    switch (ch) {
    case 'b': basis = optarg; break;
    case 'o': out = optarg; break;
    case 'r': rig_spec = optarg; break;
    case 'n':
      if (btf_opt_int("--ns", optarg, 1, 1 << 24, &ns)) return 2;
      break;
    case 'c': code_spec = optarg; break;
    case 'm': {
      int fast;
      if (btf_opt_choice("--method", optarg, "fast", "exchange", &fast)) return 2;
      method = fast ? BTF_SELECT_FAST : BTF_SELECT_EXCHANGE;
      break;
    }
    case 't':
      if (btf_opt_double("--time-limit", optarg, 0, 1e7, &tlim)) return 2;
      break;
    case 'l':
      if (btf_opt_double("--lambda", optarg, 0, 1e30, &lambda)) return 2;
      break;
    case 's':
      if (btf_opt_u64("--seed", optarg, &seed)) return 2;
      break;
    case 'p': prior = optarg; break;
    case 'D': db_dir = optarg; break;
    case 'R': rot_spec = optarg; break;
    case 'P':
      if (btf_opt_int("--passes", optarg, 1, 8, &passes)) return 2;
      break;
    case 'E': {
      int kap;
      if (btf_opt_choice("--design", optarg, "kappa", "bayes", &kap)) return 2;
      bayes = !kap;
      break;
    }
    case 'M':
      if (btf_opt_double("--median-radiance", optarg, 1e-30, 1e30, &med)) return 2;
      break;
    case 'h': usage(stdout); return 0;
    default: return 2;
    }
  }
  if (!basis || !out || ns < 1) {
    fprintf(stderr, "btf plan: --basis, --ns and --out are required\n");
    return 2;
  }
  if (db_dir && prior) {
    fprintf(stderr, "btf plan: --db and --prior exclude each other\n");
    return 2;
  }
  if (bayes && (method != BTF_SELECT_FAST || lambda >= 0 || tlim > 0)) {
    fprintf(stderr, "btf plan: --method, --lambda and --time-limit are the kappa selection's; "
            "--design bayes takes its noise from the log fit and has no exchange\n");
    return 2;
  }
  btf_error_t err = {0};
  btf_factor_t f;
  btf_code_t code = {0};
  btf_plan_t plan = {0};
  btf_schedule_t sched = {0};
  btf_sample_t *smp = NULL;
  float *gain = NULL;
  btf_expo_table_t table = {0};
  btf_logbasis_t lb = {0};
  int is_log = 0;
  int rc = 1;
  double t0 = btf_now_s();
  if (btf_factor_read(basis, &f, &err)) {
    fprintf(stderr, "btf plan: %s\n", err.msg);
    return 1;
  }
  const btf_rig_t *rig = &f.rig;
  unsigned char *rot_ok = NULL;
  int n_rot_ok = rig->n_rot;
  btf_plan_init(&plan, rig, f.U, f.d);
  char where[512];
  if (btf_config_rig_phys_for(rig_spec, rig, &plan.cam, &plan.timing, where, sizeof where, &err)) {
    fprintf(stderr, "btf plan: --rig: %s\n", err.msg);
    goto done;
  }
  if (btf_code_from_spec(code_spec, rig, &code, &err)) {
    fprintf(stderr, "btf plan: --code: %s\n", err.msg);
    goto done;
  }
  if (rot_spec && !(rot_ok = parse_rotations(rot_spec, rig->n_rot, &n_rot_ok))) goto done;
  int n_cand = n_rot_ok * code.n_pat;
  if (ns > n_cand) {
    fprintf(stderr, "btf plan: --ns %d exceeds the %d candidate samples (%d rotations x %d patterns)\n",
            ns, n_cand, n_rot_ok, code.n_pat);
    goto done;
  }
  if (db_dir) {
    /* btfd's and btf eval's prediction: the code's brightness table over
     * the database's materials (sim.h) */
    btf_db_t db = {0};
    int drc = btf_db_list(db_dir, NULL, NULL, &db, &err);
    if (!drc && db.n < 1) drc = btf_error_set(&err, BTF_EINVAL, "no stored BTF in %s", db_dir);
    if (!drc) drc = btf_expo_table_init(&table, code.name, rig->n_rot, code.n_pat, db.n, &err);
    for (int i = 0; !drc && i < db.n; i++) {
      btf_data_t b;
      if ((drc = btf_store_load(db.path[i], &b, &err))) break;
      drc = !btf_rig_equal(&b.rig, rig)
                ? btf_error_set(&err, BTF_EMISMATCH, "%s: another geometry", db.name[i])
                : btf_expo_table_fold(&table, rig, code.P, &b, plan.expo.low_frac, &err);
      btf_data_free(&b);
    }
    btf_db_free(&db);
    if (drc) {
      fprintf(stderr, "btf plan: --db: %s\n", err.msg);
      btf_expo_table_free(&table);
      goto done;
    }
    plan.tables = &table;
    plan.n_tables = 1;
  } else if (prior) {
    btf_data_t ref;
    if (btf_store_load(prior, &ref, &err)) {
      fprintf(stderr, "btf plan: --prior: %s\n", err.msg);
      goto done;
    }
    int prc = btf_plan_prior_btf(&plan, &ref, &err);
    btf_data_free(&ref);
    if (prc) {
      fprintf(stderr, "btf plan: --prior %s: %s\n", prior, err.msg);
      goto done;
    }
  } else if (btf_plan_prior_basis(&plan, med, &err)) {
    fprintf(stderr, "btf plan: %s\n", err.msg);
    goto done;
  }

  btf_select_opts_t so;
  btf_select_stats_t st = {0};
  btf_select_opts_default(&so);
  so.method = method;
  so.seed = seed;
  so.time_limit_s = tlim;
  so.lambda = lambda;
  so.stats = &st;
  so.rot_allowed = rot_ok;
  /* a log basis plans for the log fit (btf reconstruct --log-basis): its
   * rows weighted by their predicted share of each pattern's sum */
  is_log = btf_logbasis_from_factor(&f, &lb, &err);
  if (is_log < 0) {
    fprintf(stderr, "btf plan: --basis %s: %s\n", basis, err.msg);
    goto done;
  }
  if (bayes && !is_log) {
    fprintf(stderr, "btf plan: --design bayes designs for the log fit: --basis must be a log "
            "basis (btf train --method logsvd)\n");
    goto done;
  }
  if (is_log) {
    if (!(gain = malloc(sizeof(float) * f.n_lv))) {
      fprintf(stderr, "btf plan: out of memory\n");
      goto done;
    }
    for (int l = 0; l < f.n_lv; l++) gain[l] = (float)(lb.ref[l] + lb.eps);
    so.lv_gain = gain;
  }
  /* the log fit's lambda for this code: the design's noise and the
   * expected error's fit (tools/plan-k.h) */
  double fit_lambda = is_log ? btf_plank_fit_lambda(rig, &code) : 0;
  if (is_log && !(fit_lambda > 0)) {
    fprintf(stderr, "btf plan: out of memory\n");
    goto done;
  }
  smp = malloc(sizeof *smp * ns);
  double kappa;
  if (!smp) {
    fprintf(stderr, "btf plan: out of memory\n");
    goto done;
  }
  double ts = btf_now_s();
  if (bayes) {
    if (btf_plank_design_opts(rig, &lb, &code, gain, &so, &err)) {
      fprintf(stderr, "btf plan: %s\n", err.msg);
      goto done;
    }
    so.rot_allowed = rot_ok;
    so.stats = &st;
  }
  if (btf_select(rig, f.U, f.sigma, f.d, &code, ns, &so, smp, &kappa, &err)) {
    fprintf(stderr, "btf plan: selection: %s\n", err.msg);
    goto done;
  }
  ts = btf_now_s() - ts;
  btf_sched_opts_t o;
  btf_plan_sched_opts(&plan, &o);
  o.passes = passes;
  uint64_t bfp = btf_sched_basis_fingerprint(f.U, f.n_lv, f.d, f.sigma);
  if (btf_sched_build(rig, &code, smp, ns, st.lambda, kappa, bfp, &o, &sched, &err)) {
    fprintf(stderr, "btf plan: schedule: %s%s%s\n", err.msg, plan.last_err.msg[0] ? ": " : "",
            plan.last_err.msg);
    goto done;
  }
  if (!isfinite(sched.predicted_s)) {
    fprintf(stderr, "btf plan: timing model: %s\n", plan.last_err.msg);
    goto done;
  }
  if (btf_sched_write(out, &sched, &err)) {
    fprintf(stderr, "btf plan: %s\n", err.msg);
    goto done;
  }
  int n_exp = 0;
  double exp_s = 0;
  for (int i = 0; i < sched.n_steps; i++) {
    n_exp += sched.steps[i].n_exp;
    for (int k = 0; k < sched.steps[i].n_exp; k++) exp_s += sched.steps[i].exposures_s[k];
  }
  printf("schedule %s: %d samples of code %s (%s selection, %.2f s), %d x %d rows, d = %d\n", out,
         ns, code.name, method == BTF_SELECT_FAST ? "fast" : "exchange", ts, ns, rig->n_cam, f.d);
  printf("kappa = %.4g at lambda %.3g (plain %.4g)%s\n", kappa, st.lambda, st.kappa_plain,
         gain ? ", of the log model's rows at the prior" : "");
  if (rot_ok) printf("rotations: samples at %d of %d (--rotations %s)\n", n_rot_ok, rig->n_rot, rot_spec);
  printf("predicted rig time %.1f s (%.2f min): %d exposures, %.1f s exposing; rig model %s\n",
         sched.predicted_s, sched.predicted_s / 60, n_exp, exp_s, where);
  if (is_log) {
    btf_expected_t ex;
    btf_logfit_opts_t fo; /* the final fit's shrink, as btfd's and btf reconstruct's */
    btf_logfit_opts_default(&fo);
    double tot;
    /* the schedule is written and complete: a figure that cannot be formed
     * is said so, not an error of the plan */
    const int erc = btf_plank_expected(rig, &lb, &plan.cam, &code, &sched, fit_lambda, fo.gamma,
                                       &tot, &ex, &err);
    const char *dn = bayes ? "the Bayesian" : "the kappa";
    if (erc)
      printf("expected log-RMSE not computed: %s\n", err.msg);
    else if (btf_plank_basis_own(&lb) > 0)
      printf("expected log-RMSE %.4f: the basis's own %.4f (%s) and the fit's %.4f (noise "
             "%.4f, prior %.4f, shrink %.4f) at lambda %.3g, %s design, linearised at the "
             "prior, the camera's noise at these brackets\n", tot,
             sqrt(btf_plank_basis_own(&lb)),
             lb.loo_ms > 0 ? "of materials held out of its training" : "its training residual",
             sqrt(ex.ms), sqrt(ex.ms_noise), sqrt(ex.ms_prior), sqrt(ex.ms_shrink), fit_lambda,
             dn);
    else
      printf("expected log-RMSE %.4f (noise %.4f, prior %.4f, shrink %.4f) for the log fit at "
             "lambda %.3g, %s design: linearised at the prior, the camera's noise at these "
             "brackets, without the basis's own error (this basis does not record it: train it "
             "again)\n", sqrt(ex.ms), sqrt(ex.ms_noise), sqrt(ex.ms_prior), sqrt(ex.ms_shrink),
             fit_lambda, dn);
  }
  fprintf(stderr, "btf plan: %.2f s\n", btf_now_s() - t0);
  rc = 0;
done:
  free(smp);
  free(gain);
  btf_logbasis_free(&lb);
  free(rot_ok);
  btf_sched_free(&sched);
  btf_code_free(&code);
  btf_plan_free(&plan);
  btf_expo_table_free(&table);
  btf_factor_free(&f);
  return rc;
}
