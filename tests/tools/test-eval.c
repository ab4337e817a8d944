/* test-eval.c BTF — `btf eval --preset tiny --folds 4` end to end.
 *
 * Runs the command into a temporary directory and checks what it wrote
 * against independent facts, not against an earlier run:
 *  - every output file exists and starts the way its format must (PNG
 *    signature, SVG root, Markdown title);
 *  - eval.csv has the documented header, 23 fields per row, the rows each
 *    fold must have (paradigms 1-5, the K sweep, the planner, paradigm 4
 *    on fewer rotations and 4L beside paradigm 4 and each of those at n_s =
 *    round(ratio d / n_cam) for the paper's ratios 100, 200, 400 * 11/1024
 *    at d = 32, n_cam = 3: 11, 23, 46), and only finite numbers (est_err
 *    may be empty/NaN outside paradigm 5);
 *  - the rel-L2 basis's weighted projection of the held-out BTF (paradigm
 *    10) minimises the RMS relative error over the basis's span, so no
 *    estimate in that span (paradigms 4, 5, 6, 7, 8: U V, unclamped) may
 *    have a lower mean relative error in its fold;
 *  - every 4L row reconstructs the frames of the paradigm 4 (or fewer
 *    rotations) row of its fold, n_s and code: the same rig time, exactly;
 *    every 4L K-sweep row (paradigm 11) those of its K-sweep twin
 *    (paradigm 6), the 2L row (13) those of paradigm 2; each 4L planner
 *    row (12) is one of its candidates at
 *    its fold and n_s (a paradigm 11 row, 9 on every rotation, or a 4D row
 *    14, its code then marked " designed") with the same numbers;
 *  - each 4D row (14: samples designed for the basis) has its κ twin, the
 *    4L row of the same code and n_s, and every 4L K-sweep and 4D row an
 *    expected log-RMSE (the prediction btf plan prints) within 3x of its
 *    true one;
 *  - paradigm 1 (dense HDR single-LED capture) has small median and
 *    relative-RMSE error, and a smaller relative RMSE (dominated by
 *    bright entries, where its noise is least) than every sparse paradigm
 *    (not log-RMSE: a basis fit can denoise the dark entries below the raw
 *    capture's noise, and the log basis at n_s 46 does);
 *  - the "mean" rows are the means of the fold rows (recomputed here);
 *  - rig time of fold 0's paradigm 1, 2 and 4 schedules, recomputed by hand
 *    from the schedule files with docs/rig-model.md's timing numbers written
 *    out here (LED switch on a pattern change, then the longest of its
 *    settle, the stage motion - homing in the first step, trapezoid moves
 *    the short way round + settle - and the first frame's exposure set on a
 *    change; per frame the exposure set on a change after the first,
 *    trigger, exposure, readout), equals the CSV's, and so does the 4-to-2
 *    ratio.
 */
#include "check.h"
#include "patterns/patterns.h"

#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#define NF 23
enum { C_STAT, C_FOLD, C_HOLD, C_PAR, C_METHOD, C_CODE, C_K, C_NS, C_STEPS, C_FRAMES,
       C_RETAKES, C_EXPSUM, C_RIG, C_COMPUTE, C_KAPPA, C_MREL, C_LOG, C_RRMSE, C_MED, C_PSNR,
       C_EST, C_PICK, C_EXPECTED };

typedef struct { char f[NF][96]; } row_t;

static int split(char *line, row_t *r)
{
  int n = 0, q = 0;
  char *o = r->f[0];
  size_t len = 0;
  for (char *p = line; *p && *p != '\n'; p++) {
    if (*p == '"') { q = !q; continue; }
    if (*p == ',' && !q) {
      o[len] = 0;
      if (++n >= NF) return n + 1;
      o = r->f[n];
      len = 0;
      continue;
    }
    if (len < 95) o[len++] = *p;
  }
  o[len] = 0;
  return n + 1;
}

static double num(const row_t *r, int c)
{
  char *end;
  double v = strtod(r->f[c], &end);
  return *end ? NAN : v;
}

/* docs/rig-model.md, [timing] */
static const double T_TRIG = 0.010, T_READ = 0.080, T_SET = 0.150, T_SWITCH = 0.050,
                    T_SETTLE = 1.5, V = 10, A = 10, T_ROTSET = 1.0, T_HOME = 30;

static double by_hand(const btf_schedule_t *s)
{
  double t = s->n_steps ? 0 : T_HOME, angle = 0, prev_e = -1;
  int prev_pat = -1;
  for (int k = 0; k < s->n_steps; k++) {
    const btf_sched_step_t *st = &s->steps[k];
    double d = fabs(s->rot_deg[st->rot] - angle);
    d = fmod(d, 360);
    if (d > 180) d = 360 - d;
    /* the stage (homing first), the LED settle and the first exposure set
     * run at once after the LED switch; the first trigger waits for all */
    double motion = k == 0 ? T_HOME : 0;
    if (d > 1e-9) motion += (d >= V * V / A ? d / V + V / A : 2 * sqrt(d / A)) + T_ROTSET;
    angle = s->rot_deg[st->rot];
    double settle = 0, set0 = 0;
    if (st->pat != prev_pat) t += T_SWITCH, settle = T_SETTLE;
    prev_pat = st->pat;
    if (st->n_exp > 0 && st->exposures_s[0] != prev_e) set0 = T_SET;
    double pre = settle > motion ? settle : motion;
    t += pre > set0 ? pre : set0;
    for (int e = 0; e < st->n_exp; e++) {
      if (e > 0 && st->exposures_s[e] != prev_e) t += T_SET;
      prev_e = st->exposures_s[e];
      t += T_TRIG + st->exposures_s[e] + T_READ;
    }
  }
  return t;
}

static int file_starts(const char *dir, const char *name, const char *magic, size_t n)
{
  char p[4096], buf[64] = {0};
  snprintf(p, sizeof p, "%s/%s", dir, name);
  FILE *f = fopen(p, "rb");
  if (!f) return 0;
  size_t got = fread(buf, 1, n, f);
  fclose(f);
  return got == n && !memcmp(buf, magic, n);
}

/* unknown.csv (issue 18's sets through btfd's default scan), against the
 * issue's own targets rather than an earlier run: the calibrated estimate
 * within 2x of the true log-RMSE in at least 90% of the scans; every scan
 * that misses the 2x in-class target (or 3x its rig time) carries a
 * warning; at most 0.1% saturated after the retakes; the 100x brighter
 * and 100x darker leathers fitted at their own level. */
enum { U_FOLD, U_HOLD, U_SAMPLE, U_SET, U_NS, U_RIG, U_RETAKES, U_SAT, U_LOG, U_MREL, U_LOG6,
       U_MREL6, U_LEVEL, U_HELD, U_EST, U_CLAMP, U_UNCONV, U_VERDICT, U_WARN, NU };
/* OUT/name's header line into head and up to 64 rows of nf fields into r;
 * returns the rows read (-1: no file) */
static int read_csv(const char *out, const char *name, char *head, size_t hlen, row_t *r,
                    int nf)
{
  char p[4400], line[4096];
  snprintf(p, sizeof p, "%s/%s", out, name);
  FILE *f = fopen(p, "r");
  CHECK_MSG(f != NULL, "no %s", p);
  if (!f) return -1;
  CHECK(fgets(head, (int)hlen, f) != NULL);
  int n = 0;
  while (n < 64 && fgets(line, sizeof line, f)) CHECK(split(line, &r[n++]) == nf);
  fclose(f);
  return n;
}

static void check_unknown(const char *out, int folds)
{
  char line[4096];
  row_t r[64];
  const int n = read_csv(out, "unknown.csv", line, sizeof line, r, NU);
  if (n < 0) return;
  CHECK(!strcmp(line, "fold,holdout,sample,set,n_s,rig_time_s,retakes,saturated_frac,log_rmse,"
                      "mean_rel,eq6_log_rmse,eq6_mean_rel,level,heldout_residual,estimate,"
                      "clamped,unconverged,verdict,warnings\n"));
  CHECK_MSG(n == 9 * folds, "%d unknown rows for %d folds", n, folds);
  int within = 0, bright = 0, dark = 0;
  for (int i = 0; i < n; i++) {
    const double lr = num(&r[i], U_LOG), est = num(&r[i], U_EST);
    CHECK_MSG(isfinite(est) && est > 0, "%s: estimate %s", r[i].f[U_SAMPLE], r[i].f[U_EST]);
    within += est >= 0.5 * lr && est <= 2 * lr;
    CHECK_MSG(num(&r[i], U_SAT) <= 1e-3, "%s: %s saturated", r[i].f[U_SAMPLE], r[i].f[U_SAT]);
    const row_t *h = NULL;
    for (int k = 0; k < n; k++)
      if (!strcmp(r[k].f[U_FOLD], r[i].f[U_FOLD]) && !strcmp(r[k].f[U_SET], "in-class"))
        h = &r[k];
    CHECK(h != NULL);
    if (!h || h == &r[i] || !strcmp(r[i].f[U_SET], "training")) continue;
    const int meets = lr <= 2 * num(h, U_LOG) && num(&r[i], U_RIG) <= 3 * num(h, U_RIG);
    CHECK_MSG(meets || !strcmp(r[i].f[U_VERDICT], "warning"),
              "fold %s, %s: log-RMSE %.3f (in class %.3f) and no warning", r[i].f[U_FOLD],
              r[i].f[U_SAMPLE], lr, num(h, U_LOG));
    const char *s = r[i].f[U_SAMPLE];
    const double lev = num(&r[i], U_LEVEL);
    if (strstr(s, " x100")) {
      bright++;
      CHECK_MSG(lev > 20 && lev < 2000, "%s fitted at level %g", s, lev);
    }
    if (strstr(s, " /100")) {
      dark++;
      CHECK_MSG(lev > 0.002 && lev < 0.2, "%s fitted at level %g", s, lev);
    }
  }
  CHECK(bright == folds && dark == folds);
  CHECK_MSG(within >= 0.9 * n, "estimate within 2x of the truth in %d of %d scans", within, n);
  fprintf(stderr, "unknown samples: estimate within 2x in %d of %d scans\n", within, n);
}

/* fallback.csv (every sample through the default schedule and the fallback
 * code's steps, cut at the budget as btfd's executor cuts it): the
 * estimate, calibrated at that cut, within 2x of the true log-RMSE in at
 * least 90% of the scans, as issue 18 asks of every scan; each scan at
 * least the default's steps and at most the union's (`tiny`: ceil(1.5 d /
 * n_cam) = 16, and 3 x 16 more). */
static void check_fallback(const char *out, int folds)
{
  char line[4096];
  row_t r[64];
  const int n = read_csv(out, "fallback.csv", line, sizeof line, r, NU + 1);
  if (n < 0) return;
  CHECK(!strncmp(line, "schedule,fold,holdout,sample,set,n_s,rig_time_s,", 48));
  CHECK_MSG(n == 9 * folds, "%d fallback rows for %d folds", n, folds);
  int within = 0, cut = 0;
  for (int i = 0; i < n; i++) {
    /* the fields of unknown.csv, one to the right */
    const double lr = num(&r[i], U_LOG + 1), est = num(&r[i], U_EST + 1);
    const int steps = atoi(r[i].f[U_NS + 1]);
    CHECK_MSG(isfinite(est) && est > 0, "%s: estimate %s", r[i].f[U_SAMPLE + 1],
              r[i].f[U_EST + 1]);
    within += est >= 0.5 * lr && est <= 2 * lr;
    CHECK_MSG(steps >= 16 && steps <= 64, "%s: %d steps", r[i].f[U_SAMPLE + 1], steps);
    cut += steps < 64;
  }
  /* the budget cut some scans and not others (a bright sample runs all) */
  CHECK_MSG(cut > 0 && cut < n, "%d of %d fallback scans cut by the budget", cut, n);
  CHECK_MSG(within >= 0.9 * n, "extended scans: estimate within 2x in %d of %d", within, n);
  fprintf(stderr, "fallback: estimate within 2x in %d of %d scans, %d cut by the budget\n",
          within, n, cut);
}

int main(int argc, char **argv)
{
  if (argc < 2) {
    fprintf(stderr, "usage: test-eval BTF\n");
    return 2;
  }
  char tmpl[] = "/tmp/btf-eval-XXXXXX";
  const char *tdir = getenv("TMPDIR");
  char dir[4096];
  snprintf(dir, sizeof dir, "%s", tmpl);
  if (tdir && strlen(tdir) < 3000) snprintf(dir, sizeof dir, "%s/btf-eval-XXXXXX", tdir);
  if (!mkdtemp(dir)) {
    perror("mkdtemp");
    return 1;
  }
  char cmd[16384];
  snprintf(cmd, sizeof cmd,
           "BTF_PROGRESS=0 '%s' eval --preset tiny --folds 4 --out '%s/out' >'%s/stdout.md' "
           "2>'%s/stderr.txt'",
           argv[1], dir, dir, dir);
  int st = system(cmd);
  CHECK_MSG(st == 0, "btf eval exited with %d (see %s/stderr.txt)", st, dir);
  char out[4200];
  snprintf(out, sizeof out, "%s/out", dir);

  CHECK(file_starts(out, "error-vs-time.png", "\x89PNG\r\n\x1a\n", 8));
  CHECK(file_starts(out, "render-1.png", "\x89PNG\r\n\x1a\n", 8));
  CHECK(file_starts(out, "render-2.png", "\x89PNG\r\n\x1a\n", 8));
  CHECK(file_starts(out, "render-3.png", "\x89PNG\r\n\x1a\n", 8));
  CHECK(file_starts(out, "error-vs-time.svg", "<?xml", 5));
  CHECK(file_starts(out, "error-vs-time-4l.png", "\x89PNG\r\n\x1a\n", 8));
  CHECK(file_starts(out, "error-vs-time-4l.svg", "<?xml", 5));
  CHECK(file_starts(out, "eval.md", "# btf eval --preset tiny", 24));

  char p[4400];
  snprintf(p, sizeof p, "%s/eval.csv", out);
  FILE *f = fopen(p, "r");
  CHECK(f != NULL);
  if (!f) return check_result("eval");
  char line[4096];
  CHECK(fgets(line, sizeof line, f) != NULL);
  CHECK(!strcmp(line, "stat,fold,holdout,paradigm,method,code,K,n_s,steps,frames,retakes,"
                      "exposure_sum_s,rig_time_s,compute_s,kappa,mean_rel,log_rmse,rel_rmse,"
                      "median_rel,psnr_tm,est_err,planner_pick,expected\n"));
  row_t *rows = NULL;
  int n = 0, cap = 0, bad_fields = 0, bad_num = 0;
  while (fgets(line, sizeof line, f)) {
    if (n == cap) rows = realloc(rows, sizeof(row_t) * (cap = cap ? 2 * cap : 256));
    if (split(line, &rows[n]) != NF) bad_fields++;
    int par = atoi(rows[n].f[C_PAR]);
    for (int c = C_FOLD; c < NF; c++) {
      if (c == C_HOLD || c == C_METHOD || c == C_CODE) continue;
      if (c == C_EST && par != 5) continue;
      /* the expected error: the 4L fits on every rotation (9), the 4L K
       * sweep (11) and 4D (14), so the planner's copies (12) too */
      if (c == C_EXPECTED && !(par == 11 || par == 12 || par == 14 ||
                               (par == 9 && !strchr(rows[n].f[C_CODE], ' '))))
        continue;
      if (!isfinite(num(&rows[n], c))) {
        bad_num++;
        fprintf(stderr, "row %d column %d: '%s'\n", n + 2, c, rows[n].f[c]);
      }
    }
    n++;
  }
  fclose(f);
  CHECK_MSG(bad_fields == 0, "%d rows without %d fields", bad_fields, NF);
  CHECK_MSG(bad_num == 0, "%d non-finite numbers", bad_num);

  /* per fold: 1 dense, 1 full mux, 3 x (log, paper, online, planner) and the
   * K sweep (K = 1, 2, 3, 5 and round(50 * 24 / 198) = 6; 20 * 24/198 rounds
   * to 2, a duplicate), then the arcs K = 2, 5, 10 (all below the order-31
   * S-matrix's 16), each at the three n_s, in both the paradigm 4 and the 4L
   * sweep: 24 rows each */
  const int ns[3] = {11, 23, 46};
  double ratio[512];
  int n_ratio = 0;
  for (int fold = 0; fold < 4; fold++) {
    int cnt[15] = {0}, ks[8] = {0}, ka[3] = {0};
    double proj = NAN;
    for (int i = 0; i < n; i++)
      if (!strcmp(rows[i].f[C_STAT], "fold") && atoi(rows[i].f[C_FOLD]) == fold &&
          atoi(rows[i].f[C_PAR]) == 10 && !strcmp(rows[i].f[C_CODE], "rel-L2 basis"))
        proj = num(&rows[i], C_MREL);
    CHECK_MSG(isfinite(proj) && proj > 0, "fold %d: no rel-L2 projection row", fold);
    double rig4[3] = {NAN, NAN, NAN}, rig_half[3] = {NAN, NAN, NAN}, rig_2nd[3] = {NAN, NAN, NAN};
    double rig_34[3] = {NAN, NAN, NAN};
    for (int i = 0; i < n; i++) {
      if (strcmp(rows[i].f[C_STAT], "fold") || atoi(rows[i].f[C_FOLD]) != fold) continue;
      int par = atoi(rows[i].f[C_PAR]);
      if (par >= 1 && par <= 14) cnt[par]++;
      if (par == 11 || par == 12 || par == 13 || par == 14) {
        /* 11: the K-sweep row of the same code and n_s captured its frames;
         * 12: a copy of one candidate of its fold and n_s */
        int hits = 0;
        /* a 4L planner's designed pick (a 4D row) says " designed" after the code */
        char code[96];
        snprintf(code, sizeof code, "%s", rows[i].f[C_CODE]);
        const size_t cl = strlen(code);
        const int designed = par == 12 && cl > 9 && !strcmp(code + cl - 9, " designed");
        if (designed) code[cl - 9] = 0;
        for (int k = 0; k < n; k++) {
          if (strcmp(rows[k].f[C_STAT], "fold") || atoi(rows[k].f[C_FOLD]) != fold) continue;
          int pk = atoi(rows[k].f[C_PAR]);
          if (strcmp(rows[k].f[C_NS], rows[i].f[C_NS]) || strcmp(rows[k].f[C_CODE], code))
            continue;
          if ((par == 11 && pk == 6) || (par == 13 && pk == 2))
            hits += num(&rows[k], C_RIG) == num(&rows[i], C_RIG);
          /* 14: its κ selection's 4L row (the S-matrix's on every
           * rotation, an arc's K-sweep row) has the same code and n_s */
          if (par == 14)
            hits += pk == 11 || (pk == 9 && !strchr(rows[k].f[C_CODE], ' '));
          if (par == 12 && (designed ? pk == 14 : pk == 11 || pk == 9))
            hits += num(&rows[k], C_RIG) == num(&rows[i], C_RIG) &&
                    num(&rows[k], C_MREL) == num(&rows[i], C_MREL) &&
                    num(&rows[k], C_LOG) == num(&rows[i], C_LOG);
        }
        CHECK_MSG(hits == 1, "fold %d paradigm %d %s n_s %s: %d matching rows", fold, par,
                  rows[i].f[C_CODE], rows[i].f[C_NS], hits);
      }
      /* the expected log-RMSE, a prediction made before the capture: its
       * ratio to the true one, for the median below */
      if ((par == 11 || par == 14) && n_ratio < 512)
        ratio[n_ratio++] = num(&rows[i], C_LOG) / num(&rows[i], C_EXPECTED);
      if (par >= 4 && par <= 8)
        CHECK_MSG(num(&rows[i], C_MREL) >= proj * (1 - 1e-3), "fold %d paradigm %d %s n_s %s: "
                  "mean relative %g below the weighted projection's %g", fold, par,
                  rows[i].f[C_CODE], rows[i].f[C_NS], num(&rows[i], C_MREL), proj);
      if (par == 9) {
        /* its twin: paradigm 4 (code without a suffix) or 8 (same code) */
        int twin = 0;
        for (int k = 0; k < n; k++) {
          if (strcmp(rows[k].f[C_STAT], "fold") || atoi(rows[k].f[C_FOLD]) != fold) continue;
          int pk = atoi(rows[k].f[C_PAR]);
          if (strcmp(rows[k].f[C_NS], rows[i].f[C_NS]) || strcmp(rows[k].f[C_CODE], rows[i].f[C_CODE]))
            continue;
          if (pk == 4 || pk == 8) {
            twin++;
            CHECK_MSG(num(&rows[k], C_RIG) == num(&rows[i], C_RIG), "fold %d 4L %s n_s %s: rig "
                      "time %g, its paradigm %d twin %g", fold, rows[i].f[C_CODE], rows[i].f[C_NS],
                      num(&rows[i], C_RIG), pk, num(&rows[k], C_RIG));
          }
        }
        CHECK_MSG(twin == 1, "fold %d 4L %s n_s %s: %d twins", fold, rows[i].f[C_CODE],
                  rows[i].f[C_NS], twin);
      }
      if (par == 3 || par == 4 || par == 6 || par == 7 || par == 8) {
        int v = atoi(rows[i].f[C_NS]);
        CHECK_MSG(v == ns[0] || v == ns[1] || v == ns[2], "n_s %d", v);
        for (int q = 0; q < 3; q++)
          if (v == ns[q] && par == 4) rig4[q] = num(&rows[i], C_RIG) - num(&rows[i], C_EXPSUM);
          else if (v == ns[q] && par == 8)
            *(strstr(rows[i].f[C_CODE], "half turn")  ? &rig_half[q]
              : strstr(rows[i].f[C_CODE], "3/4 turn") ? &rig_34[q]
                                                      : &rig_2nd[q]) =
                num(&rows[i], C_RIG) - num(&rows[i], C_EXPSUM);
      }
      if (par == 6) {
        int k = atoi(rows[i].f[C_K]);
        if (!strncmp(rows[i].f[C_CODE], "arc-", 4))
          for (int q = 0; q < 3; q++) ka[q] += k == (int[]){2, 5, 10}[q];
        else
          for (int q = 0; q < 5; q++) ks[q] += k == (int[]){1, 2, 3, 5, 6}[q];
      }
    }
    CHECK_MSG(cnt[1] == 1 && cnt[2] == 1 && cnt[3] == 3 && cnt[4] == 3 && cnt[5] == 3 &&
                  cnt[6] == 24 && cnt[7] == 3 && cnt[8] == 9 && cnt[9] == 12 && cnt[10] == 2 &&
                  cnt[11] == 24 && cnt[12] == 3 && cnt[13] == 1 && cnt[14] == 12,
              "fold %d rows %d %d %d %d %d %d %d %d %d %d %d %d %d %d", fold, cnt[1], cnt[2],
              cnt[3], cnt[4], cnt[5], cnt[6], cnt[7], cnt[8], cnt[9], cnt[10], cnt[11], cnt[12],
              cnt[13], cnt[14]);
    /* the turntable budget on tiny's 4 rotations, 90 degrees apart, against
     * paradigm 4's three 90-degree moves (1 + 8 + 1 s trapezoid + 1 s
     * settle = 11 s each, 1.5 s of it under the LED settle: 28.5 s): the
     * half turn (0, 1) moves once, 9.5 s, so 19 s less; every 2nd (0, 2)
     * moves once by 180 degrees, 19 + 1 - 1.5 = 18.5 s, so 10 s less; the
     * 3/4 turn (0, 1, 2) moves twice, 9.5 s less. Compared net of the
     * time spent exposing: other samples have other brackets, metered on
     * the sample as it is captured (sim.h's auto exposure), which moves the
     * exposure sum by more than a move. The half turn more than one move's
     * 9.5 s shorter, every 2nd and the 3/4 turn shorter. */
    for (int q = 0; q < 3; q++) {
      CHECK_MSG(rig_half[q] < rig4[q] - 9.5, "fold %d n_s %d: half turn %g s, all rotations %g s (net of exposing)",
                fold, ns[q], rig_half[q], rig4[q]);
      CHECK_MSG(rig_2nd[q] < rig4[q], "fold %d n_s %d: every 2nd %g s, all rotations %g s", fold,
                ns[q], rig_2nd[q], rig4[q]);
      CHECK_MSG(rig_34[q] < rig4[q], "fold %d n_s %d: 3/4 turn %g s, all rotations %g s", fold,
                ns[q], rig_34[q], rig4[q]);
    }
    for (int q = 0; q < 5; q++) CHECK_MSG(ks[q] == 3, "fold %d K index %d: %d rows", fold, q, ks[q]);
    for (int q = 0; q < 3; q++) CHECK_MSG(ka[q] == 3, "fold %d arc index %d: %d rows", fold, q, ka[q]);
  }

  /* The expected error's typical aim: the median of true / expected over
   * the 4L K-sweep and 4D fits within 2x. Not each fit: the figure's floor
   * is the basis's training residual, and a held-out leather whose own
   * projection error is twice that (leather-08 here) reads up to 4.9x
   * under (docs/design.md). */
  for (int i = 1; i < n_ratio; i++)
    for (int j = i; j > 0 && ratio[j - 1] > ratio[j]; j--) {
      double t = ratio[j]; ratio[j] = ratio[j - 1]; ratio[j - 1] = t;
    }
  CHECK_MSG(n_ratio == 4 * 36, "%d fits with an expected error, not 4 x 36", n_ratio);
  if (n_ratio) {
    const double med = ratio[n_ratio / 2];
    CHECK_MSG(med > 0.5 && med < 2, "true / expected log-RMSE: median %.3g", med);
    fprintf(stderr, "true / expected log-RMSE over %d fits: %.2f, median %.2f, %.2f\n", n_ratio,
            ratio[0], med, ratio[n_ratio - 1]);
  }

  /* paradigm 1: the noise of a dense HDR capture */
  double p1_rr_max = 0, sparse_rr_min = INFINITY, p1_mean_rig = 0, p1_rig_mean_row = NAN;
  int n_p1 = 0;
  for (int i = 0; i < n; i++) {
    int par = atoi(rows[i].f[C_PAR]);
    int fold_row = !strcmp(rows[i].f[C_STAT], "fold");
    if (par == 1 && fold_row) {
      double lg = num(&rows[i], C_LOG), rr = num(&rows[i], C_RRMSE);
      /* The median entry of a single-LED view is measured at SNR >= 50 by
       * the planned bracket (its long exposure gives the 1% quantile SNR
       * 20), so the median relative error is ~1/50 or less; the relative
       * RMSE is dominated by bright entries, nearer the full well. Not
       * log-RMSE: entries below the 1% quantile (grazing light, shadows)
       * are capped by the 30 s exposure and can be pure noise. */
      double md = num(&rows[i], C_MED);
      CHECK_MSG(md < 0.03 && rr < 0.03 && num(&rows[i], C_PSNR) > 40,
                "dense capture error: median rel %g, rel RMSE %g (log-RMSE %g)", md, rr, lg);
      CHECK(atoi(rows[i].f[C_NS]) == 4 * 24);
      if (rr > p1_rr_max) p1_rr_max = rr;
      p1_mean_rig += num(&rows[i], C_RIG);
      n_p1++;
    }
    if (par == 1 && !strcmp(rows[i].f[C_STAT], "mean")) p1_rig_mean_row = num(&rows[i], C_RIG);
    if (fold_row && (par == 3 || par == 4 || par == 6) && num(&rows[i], C_RRMSE) < sparse_rr_min)
      sparse_rr_min = num(&rows[i], C_RRMSE);
  }
  CHECK(n_p1 == 4);
  CHECK_MSG(p1_rr_max < sparse_rr_min, "dense %g vs best sparse %g", p1_rr_max, sparse_rr_min);
  CHECK_NEAR(p1_rig_mean_row, p1_mean_rig / 4, 1e-5);

  /* rig time by hand from fold 0's schedules */
  double rig_csv[3] = {NAN, NAN, NAN};
  for (int i = 0; i < n; i++) {
    if (strcmp(rows[i].f[C_STAT], "fold") || atoi(rows[i].f[C_FOLD]) != 0) continue;
    int par = atoi(rows[i].f[C_PAR]);
    if (par == 1) rig_csv[0] = num(&rows[i], C_RIG);
    if (par == 2) rig_csv[1] = num(&rows[i], C_RIG);
    if (par == 4 && atoi(rows[i].f[C_NS]) == 46) rig_csv[2] = num(&rows[i], C_RIG);
  }
  const char *sched[3] = {"fold0-p1.json", "fold0-p2.json", "fold0-p4-ns46.json"};
  double hand[3];
  for (int k = 0; k < 3; k++) {
    snprintf(p, sizeof p, "%s/schedules/%s", out, sched[k]);
    btf_schedule_t s;
    btf_error_t err = {0};
    int rc = btf_sched_read(p, &s, &err);
    CHECK_MSG(rc == 0, "%s: %s", sched[k], err.msg);
    if (rc) return check_result("eval");
    hand[k] = by_hand(&s);
    CHECK_NEAR(hand[k], rig_csv[k], 1e-5);
    btf_sched_free(&s);
  }
  CHECK_NEAR(rig_csv[2] / rig_csv[1], hand[2] / hand[1], 1e-5);
  /* the dense protocol takes longest, the sparse one least */
  CHECK(hand[0] > hand[1] && hand[1] > hand[2]);
  free(rows);
  check_unknown(out, 4);
  check_fallback(out, 4);
  if (!check_failures) {
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
    if (system(cmd)) fprintf(stderr, "could not remove %s\n", dir);
  } else {
    fprintf(stderr, "outputs kept in %s\n", dir);
  }
  return check_result("eval");
}
