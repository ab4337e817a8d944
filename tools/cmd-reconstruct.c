/* cmd-reconstruct.c — `btf reconstruct`: the factorised BTF from a
 * schedule's merged frames (paper Eq. 6, solved as btfd solves it).
 *
 * Model: step k's frame holds Y_k (n_cam x n_tx) = A_k V + noise with A_k
 * the step's rows of S M U (btf_sched_rows). Frames are folded one at a
 * time into solver/online.c's accumulator (keep_frames, so the final solve
 * is the relative-weighted one of btf_recon_opts_product, the options every
 * product path shares). Before a frame is folded its prediction from the
 * running preview is scored (the running error estimate the daemon shows;
 * here for about ten frames of the schedule, BTF_LOG=debug lists them),
 * and the last one is reported. Samples the HDR merge flagged saturated
 * are masked (the value is only a lower bound). Samples flagged dark (SNR <
 * 3) are kept: their merged value is the unbiased estimate, and "this is
 * near 0" is exactly what the relative metric needs to know of a shadowed
 * row. Masking them, measured on the complete identity schedule at `tiny`
 * (every row of B seen, noise-free), left 24 dark entries unconstrained and
 * the mean relative error at 5.8 against the projection's 0.11; kept, the
 * result is the projection to 0.1%.
 *
 * --log-basis LB.exr (a `btf train --method logsvd` basis of the same rig):
 * the frames are fitted in the log basis instead (btf eval's paradigm 4L,
 * solver/logmux.c): damped Gauss-Newton on relative residuals with the
 * training coefficients' Gaussian prior, then the posterior shrink
 * exp(-gamma v) of every entry. Written factorised (R.exr) by default: the
 * per-entry variance v is replaced by its rank-r factorisation A B
 * (btf_logmux_var_lowrank, --shrink-rank, 8), so that the shrunk log is U z
 * - gamma A B, a log model with r more columns (solver.h
 * btf_logresult_t has the expansion rule; render, score and info read
 * it). On the demo's 18 frames (`small`, gamma 3) rank 8 gave mean relative
 * error 1.71 and log-RMSE 0.2378 against the exact shrink's 2.05 and
 * 0.2383, in 15 MB instead of 79. An --out ending in .btf.d writes the exact
 * per-entry result expanded instead, as a stored BTF (btf.json last: an
 * interrupted write is refused by every reader).
 * Defaults, from `btf eval --preset small` (docs/eval-small): lambda 0.02
 * (its pick at most points), 0.2 when every pattern is one LED, 0.2 /
 * sqrt(K) for arcs of K LEDs on one ring (btf_logfit_lambda_auto), gamma 3 (the smallest of its picks, 3 to 6
 * from n_s 13 to 50; a larger gamma lowers the mean relative error and
 * raises the log-RMSE). The prior's spread is sigma over the square root
 * of the basis's training columns, and an entry is capped at the
 * brightest training entry, both recorded in the basis (as the eval does).
 * A basis written before they were recorded is refused: with sigma itself
 * as the spread the prior is ~sqrt(columns) = 92x too loose at `small`,
 * and on the demo's 18 frames the fit ran away (mean relative error 136,
 * log-RMSE 3.3, against 7.1 and 0.26 with the recorded count).
 * The basis the schedule was planned for (--basis) is still required, to
 * check the schedule. Cost: minutes at `small`, hours at `paper`
 * (solver/logmux.c); memory two full BTFs (n_lv x n_tx floats each).
 *
 * What is refused: a schedule planned for another basis or rig (its
 * fingerprints), a frame of another schedule (schedule_fp), of another
 * step / rotation / pattern than its file name says, of another size, or
 * corrupt (core's checksum). Missing frames are tolerated: the result is
 * solved from the rest and the missing steps are listed, in the output and
 * in the result's meta. No frame at all is an error.
 */
#include "tools/btf-tool.h"
#include "patterns/plan.h"

#include <getopt.h>
#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* --weights data: the plain fits, every unmasked reading at its relative
 * weight (no reweighting rounds), for comparison and for the checks that a
 * fit of every row is the projection */
static int weights_data;

static void usage(FILE *f)
{
  fprintf(f,
          "usage: btf reconstruct --basis B.exr --schedule S.json --frames DIR --out result.exr\n"
          "                       [--lambda L] [--truth DIR.btf.d] [--json] [--weights robust|data]\n"
          "       btf reconstruct --basis B.exr --log-basis LB.exr [--gamma G] [--shrink-rank R]\n"
          "                       [--level auto|off] ... --out R.exr|R.btf.d\n"
          "Folds the frames DIR/s{NNNNN}.exr of the schedule's steps into the online\n"
          "reconstruction and writes the factorised result (basis U and coefficients V).\n"
          "Missing frames are skipped and listed. --lambda overrides the product's\n"
          "regularisation; --truth prints the error metrics against a stored BTF;\n"
          "--json prints them as one JSON line. --log-basis fits the frames in a log-SVD\n"
          "basis instead (lambda 0.02, 0.2 for single-LED patterns, posterior shrink gamma 3\n"
          "by default): R.exr holds it factorised (the shrink at rank R, 8), R.btf.d\n"
          "expanded with the exact shrink. --level auto (btfd's) fits the frames with the\n"
          "log basis placed at their own brightness (a sample brighter or darker than the\n"
          "training is not pulled to the training's level, nor clamped at its brightest\n"
          "entry); off fits the basis as trained. Both fits use the weight model for\n"
          "measured data (docs/data.md): a hot, negative or off-scale reading is rejected\n"
          "and counted, a dead camera's images (btfd's rule) left out and named;\n"
          "--weights data fits every unmasked reading with the plain weights.\n");
}

/* Reads step k's frame at path into fr and checks that it is that step's
 * frame of this schedule and rig: 0, or 1 with the reason printed. */
static int read_frame(const char *path, int k, const btf_schedule_t *s, uint64_t sfp,
                      const btf_rig_t *rig, btf_frame_t *fr)
{
  btf_error_t err = {0};
  if (btf_frame_read(path, fr, &err)) {
    fprintf(stderr, "btf reconstruct: %s\n", err.msg);
    return 1;
  }
  const btf_sched_step_t *st = &s->steps[k];
  const int nc = rig->n_cam;
  const char *bad = fr->schedule_fp != sfp ? "belongs to another schedule (schedule_fp)"
                    : fr->step != k ? "holds another step"
                    : fr->rot != st->rot || fr->pat != st->pat ? "is of another sample"
                    : fr->n_cam != nc || fr->width != rig->width || fr->height != rig->height
                        ? "has another size"
                        : NULL;
  if (!bad) return 0;
  fprintf(stderr,
          "btf reconstruct: frame %s %s: step %d rot %d pattern %d, %d cameras %dx%d, "
          "schedule %016llx; expected step %d rot %d pattern %d, %d cameras %dx%d, "
          "schedule %016llx\n",
          path, bad, fr->step, fr->rot, fr->pat, fr->n_cam, fr->width, fr->height,
          (unsigned long long)fr->schedule_fp, k, st->rot, st->pat, nc, rig->width, rig->height,
          (unsigned long long)sfp);
  return 1;
}

/* The dead-camera rule (btf_frame_dead_cameras, as btfd applies it): a dead
 * camera's image of this frame leaves the fit (mask, nc x n_tx rows of this
 * frame, zeroed). Counts into dead_per_cam (nc) and returns the count. */
static int mask_dead(const btf_frame_t *fr, uint8_t *mask, int n_tx, int *dead_per_cam)
{
  unsigned char dead[64];
  if (fr->n_cam > 64 || !btf_frame_dead_cameras(fr, dead, NULL, NULL)) return 0;
  int k = 0;
  for (int cam = 0; cam < fr->n_cam; cam++)
    if (dead[cam]) {
      memset(mask + (size_t)cam * n_tx, 0, (size_t)n_tx);
      dead_per_cam[cam]++;
      k++;
    }
  return k;
}

/* Names each camera the rule found dead (stderr); the total. */
static int report_dead(const int *dead_per_cam, int nc, int n_frames)
{
  int tot = 0;
  for (int cam = 0; cam < nc; cam++) {
    if (!dead_per_cam[cam]) continue;
    tot += dead_per_cam[cam];
    fprintf(stderr, "btf reconstruct: camera %d read dark in %d of %d frames while the others "
            "did not (a dead camera or a lens cap?): those images were left out of the fit\n",
            cam, dead_per_cam[cam], n_frames);
  }
  return tot;
}

/* After the frame loop: 1 (printed) if no frame was there; else lists the
 * missing steps, if any, and returns 0. */
static int frames_used(int n_used, int n_missing, const int *missing, int n_steps,
                       const char *frames)
{
  if (n_used == 0) {
    fprintf(stderr, "btf reconstruct: none of the %d frames of the schedule is in %s\n", n_steps,
            frames);
    return 1;
  }
  if (n_missing) {
    fprintf(stderr, "btf reconstruct: %d of %d frames missing (steps", n_missing, n_steps);
    for (int i = 0; i < n_missing && i < 20; i++) fprintf(stderr, " %d", missing[i]);
    fprintf(stderr, "%s); solving from the other %d\n", n_missing > 20 ? " ..." : "", n_used);
  }
  return 0;
}

/* --log-basis: every present frame fitted in the log basis (see the top),
 * the expanded result written to the stored BTF directory out. */
static int reconstruct_log(const btf_factor_t *f, const btf_schedule_t *s, const char *lb_path,
                           const char *frames, const char *out, const char *truth,
                           double lambda, double gamma, int shrink_rank, int level, int json)
{
  const btf_rig_t *rig = &f->rig;
  const int nc = rig->n_cam, n_tx = btf_rig_n_tx(rig), n_lv = f->n_lv;
  btf_error_t err = {0};
  btf_logbasis_t lb = {0};
  btf_frame_t fr = {0};
  btf_data_t res = {0}, tb = {0};
  btf_factor_t F = {0};
  float *Y = NULL, *lvar = NULL, *noise = NULL;
  btf_logmux_rows_t rows = {0};
  /* R.btf.d: the exact per-entry shrink, expanded; otherwise factorised */
  const size_t ol = strlen(out);
  const int expanded = ol >= 6 && !strcmp(out + ol - 6, ".btf.d");
  uint8_t *mask = NULL;
  int *used = NULL, *missing = NULL, n_missing = 0, n_used = 0, rc = 1, n_dead = 0;
  int dead_cam[64] = {0};
  double t0 = btf_now_s(), last_time_s = 0, y_max = 0;
  if (btf_logbasis_load(lb_path, rig, &lb, &err)) {
    fprintf(stderr, "btf reconstruct: %s\n", err.msg);
    return 1;
  }
  size_t m_max = (size_t)s->n_steps * nc;
  Y = malloc(sizeof(float) * m_max * n_tx);
  mask = malloc(m_max * n_tx);
  noise = malloc(sizeof(float) * (m_max ? m_max : 1));
  used = calloc(s->n_steps ? s->n_steps : 1, sizeof(int));
  missing = calloc(s->n_steps ? s->n_steps : 1, sizeof(int));
  if (!Y || !mask || !noise || !used || !missing) {
    fprintf(stderr, "btf reconstruct: out of memory\n");
    goto done;
  }
  uint64_t sfp = btf_sched_fingerprint(s);
  int m = 0;
  btf_progress_t pg;
  btf_progress_begin(&pg, "reconstruct", s->n_steps);
  for (int k = 0; k < s->n_steps; k++) {
    char path[4096];
    btf_frame_path(path, sizeof path, frames, k);
    if (!btf_path_exists(path)) {
      missing[n_missing++] = k;
      continue;
    }
    if (read_frame(path, k, s, sfp, rig, &fr)) {
      btf_progress_end(&pg);
      goto done;
    }
    const int m0 = m;
    for (int cam = 0; cam < nc; cam++, m++) {
      noise[m] = fr.noise_sd[cam]; /* the merge's floor, as btfd's fit takes it */
      for (int j = 0; j < n_tx; j++) {
        size_t e = (size_t)cam * n_tx + j, o = (size_t)m * n_tx + j;
        float y = fr.radiance[e];
        Y[o] = y;
        /* saturated: a lower bound only; non-finite: no measurement */
        mask[o] = !(fr.flags[e] & BTF_HDR_SATURATED) && isfinite(y);
        if (mask[o] && y > y_max) y_max = y;
      }
    }
    mask_dead(&fr, mask + (size_t)m0 * n_tx, n_tx, dead_cam);
    last_time_s = fr.rig_time_s;
    used[n_used++] = k;
    btf_frame_free(&fr);
    btf_progress_update(&pg, k + 1);
  }
  btf_progress_end(&pg);
  if (frames_used(n_used, n_missing, missing, s->n_steps, frames)) goto done;
  n_dead = report_dead(dead_cam, nc, n_used);
  size_t n_masked = 0; /* saturated, non-finite, a dead camera's */
  for (size_t e = 0; e < (size_t)m * n_tx; e++) n_masked += !mask[e];
  if (!(y_max > 0)) {
    fprintf(stderr, "btf reconstruct: no frame holds a positive unsaturated value; nothing to "
            "fit\n");
    goto done;
  }
  /* the rows of the present steps, in the order their frames went into Y */
  if (btf_sched_logmux_rows(s, rig, used, n_used, &rows, &err)) {
    fprintf(stderr, "btf reconstruct: %s\n", err.msg);
    goto done;
  }
  rows.noise = noise;
  json_t *miss = json_array();
  for (int i = 0; i < n_missing; i++) json_array_append_new(miss, json_integer(missing[i]));
  json_t *meta = json_pack("{s:s,s:i,s:i,s:o,s:f}", "log_basis", lb_path, "frames", n_used,
                           "steps", s->n_steps, "missing_steps", miss, "rig_time_s", last_time_s);
  if (!meta) {
    fprintf(stderr, "btf reconstruct: out of memory\n");
    goto done;
  }
  btf_logmux_info_t info;
  btf_logfit_opts_t fo;
  btf_logfit_opts_default(&fo);
  fo.gamma = gamma;
  fo.rank = shrink_rank;
  fo.level = level;
  if (weights_data) fo.robust = 0;
  btf_logmux_opts_t o;
  btf_logmux_opts_product(&o);
  if (weights_data) o.robust = 0;
  o.lambda = lambda >= 0 ? lambda : btf_logfit_lambda_auto(rig, &rows);
  fo.lambda = o.lambda;
  o.prior_n = lb.n_cols;
  o.cap = lb.train_max;
  double lev = 1;
  double ts = btf_now_s();
  if (!expanded) {
    /* factorised: [U | A] and [z ; -gamma B] with A B the rank-r variance */
    char *extra = json_dumps(meta, JSON_COMPACT | JSON_REAL_PRECISION(9));
    if (!extra) btf_error_set(&err, BTF_ENOMEM, "out of memory");
    int frc = !extra ||
              btf_logmux_result(&lb, rig, &rows, Y, mask, &fo, extra, &F, &info, &err);
    free(extra);
    json_decref(meta);
    if (frc) {
      fprintf(stderr, "btf reconstruct: log-basis fit: %s\n", err.msg);
      goto done;
    }
    ts = btf_now_s() - ts;
    lev = info.level;
    o.cap = info.cap;
    if (btf_factor_write(out, &F, &err)) {
      fprintf(stderr, "btf reconstruct: %s\n", err.msg);
      goto done;
    }
  } else {
    /* expanded: the exact per-entry shrink */
    if (btf_data_alloc(&res, rig, "reconstruction")) {
      fprintf(stderr, "btf reconstruct: out of memory for the %d x %d result\n", n_lv, n_tx);
      json_decref(meta);
      goto done;
    }
    if (gamma > 0 && !(lvar = btf_alloc(sizeof(float) * (size_t)n_lv * n_tx))) {
      fprintf(stderr, "btf reconstruct: out of memory for the posterior\n");
      json_decref(meta);
      goto done;
    }
    o.logvar = lvar;
    /* the basis at the frames' level, as btf_logmux_result places it */
    float *lref = malloc(sizeof(float) * n_lv);
    btf_logbasis_t lbl = lb;
    int frc = !lref ? BTF_ENOMEM
              : level ? btf_logbasis_fit_mux_leveled(&lb, &rows, Y, mask, n_tx, &o, lref, &lbl,
                                                     &lev, &o.cap, res.m, &info, &err)
                      : btf_logbasis_fit_mux(&lb, &rows, Y, mask, n_tx, &o, res.m, &info, &err);
    if (frc) {
      fprintf(stderr, "btf reconstruct: log-basis fit: %s\n", lref ? err.msg : "out of memory");
      free(lref);
      json_decref(meta);
      goto done;
    }
    if (lvar) btf_logmux_shrink(&lbl, res.m, lvar, (size_t)n_lv * n_tx, gamma, res.m);
    free(lref);
    ts = btf_now_s() - ts;
    int bad = 0;
    for (size_t i = 0; i < (size_t)n_lv * n_tx && !bad; i++) bad = !isfinite(res.m[i]);
    if (bad) {
      fprintf(stderr, "btf reconstruct: the fit gave a non-finite entry; not written\n");
      json_decref(meta);
      goto done;
    }
    json_object_set_new(meta, "kind", json_string("log-basis reconstruction"));
    json_object_set_new(meta, "lambda", json_real(o.lambda));
    json_object_set_new(meta, "gamma", json_real(gamma));
    json_object_set_new(meta, "log_cap", json_real(o.cap));
    json_object_set_new(meta, "level", json_real(lev));
    json_object_set_new(meta, "clamped", json_integer(info.n_clamped));
    json_object_set_new(meta, "unconverged", json_integer(info.n_unconverged));
    json_object_set_new(meta, "rejected", json_integer(info.n_rejected));
    json_object_set_new(meta, "dead_images", json_integer(n_dead));
    json_object_set_new(meta, "shrink_rank", json_integer(0));
    res.provenance_json = json_dumps(meta, JSON_COMPACT | JSON_REAL_PRECISION(9));
    json_decref(meta);
    if (btf_store_save(out, &res, BTF_PIXEL_FLOAT, &err)) {
      fprintf(stderr, "btf reconstruct: %s\n", err.msg);
      goto done;
    }
  }
  const int r = gamma > 0 && expanded == 0 ? shrink_rank : 0;
  char form[64];
  if (expanded) snprintf(form, sizeof form, "expanded");
  else snprintf(form, sizeof form, "factorised, rank-%d shrink", r);
  if (!json)
    printf("result %s: %d of %d frames (%d rows, log basis d = %d), lambda %.3g, gamma %.3g "
           "(%s), level %.3g, cap %.4g, %ld entries clamped, %ld of %d texels unconverged, "
           "%ld of %zu readings rejected (docs/data.md); rig time %.1f s; fit %.2f s\n",
           out, n_used, s->n_steps, m, lb.d, o.lambda, gamma, form, lev, o.cap, info.n_clamped,
           info.n_unconverged, n_tx, info.n_rejected, (size_t)m * n_tx, last_time_s, ts);
  if (truth) {
    /* the metrics of what was written: the factorised result by its
     * expansion rule, the expanded one as it is */
    btf_metrics_t mt;
    if (!expanded) {
      if (btf_score_stored(&F, truth, &mt, NULL, &err)) {
        fprintf(stderr, "btf reconstruct: --truth: %s\n", err.msg);
        goto done;
      }
    } else {
      if (btf_store_load(truth, &tb, &err)) {
        fprintf(stderr, "btf reconstruct: --truth: %s\n", err.msg);
        goto done;
      }
      if (!btf_rig_equal(&tb.rig, rig)) {
        fprintf(stderr, "btf reconstruct: --truth: %s has another rig geometry than the result\n",
                truth);
        goto done;
      }
      btf_metrics_compute(tb.m, res.m, (size_t)n_lv * n_tx, &mt);
    }
    if (json)
      printf("{\"frames\":%d,\"steps\":%d,\"missing\":%d,\"lambda\":%.6g,\"gamma\":%.6g,"
             "\"masked\":%zu,\"rejected\":%ld,\"dead_images\":%d,\"mean_rel\":%.6g,"
             "\"log_rmse\":%.6g,\"rel_rmse\":%.6g,\"median_rel\":%.6g,\"psnr_tm\":%.6g}\n",
             n_used, s->n_steps, n_missing, o.lambda, gamma, n_masked, info.n_rejected, n_dead,
             mt.mean_rel, mt.log_rmse, mt.rel_rmse, mt.median_rel, mt.psnr_tm);
    else {
      char label[4200];
      snprintf(label, sizeof label, "%s against %s", out, truth);
      btf_print_metrics(stdout, label, &mt);
    }
  } else if (json) {
    printf("{\"frames\":%d,\"steps\":%d,\"missing\":%d,\"lambda\":%.6g,\"gamma\":%.6g}\n",
           n_used, s->n_steps, n_missing, o.lambda, gamma);
  }
  fprintf(stderr, "btf reconstruct: %.2f s\n", btf_now_s() - t0);
  rc = 0;
done:
  btf_frame_free(&fr);
  free(Y), free(mask), free(noise), free(used), free(missing);
  btf_sched_logmux_rows_free(&rows);
  btf_free(lvar);
  btf_data_free(&res);
  btf_data_free(&tb);
  btf_factor_free(&F);
  btf_logbasis_free(&lb);
  return rc;
}

int cmd_reconstruct(int argc, char **argv)
{
  const char *basis = NULL, *sched_path = NULL, *frames = NULL, *out = NULL, *truth = NULL;
  const char *log_basis = NULL;
  double lambda = -1, gamma = 3;
  int shrink_rank = 8, level = 1;
  int json = 0;
  static const struct option opts[] = {
      {"basis", required_argument, 0, 'b'}, {"schedule", required_argument, 0, 's'},
      {"frames", required_argument, 0, 'f'}, {"out", required_argument, 0, 'o'},
      {"lambda", required_argument, 0, 'l'}, {"truth", required_argument, 0, 't'},
      {"json", no_argument, 0, 'j'},         {"help", no_argument, 0, 'h'},
      {"log-basis", required_argument, 0, 'L'}, {"gamma", required_argument, 0, 'g'},
      {"shrink-rank", required_argument, 0, 'r'}, {"level", required_argument, 0, 'V'},
      {"weights", required_argument, 0, 'w'}, {0, 0, 0, 0}};
  int ch, robust = 1;
  while ((ch = getopt_long(argc, argv, "b:s:f:o:l:t:jhL:g:r:V:w:", opts, NULL)) != -1) {
    switch (ch) {
    case 'b': basis = optarg; break;
    case 's': sched_path = optarg; break;
    case 'f': frames = optarg; break;
    case 'o': out = optarg; break;
    case 'l':
      if (btf_opt_double("--lambda", optarg, 0, 1e30, &lambda)) return 2;
      break;
    case 't': truth = optarg; break;
    case 'L': log_basis = optarg; break;
    case 'g':
      if (btf_opt_double("--gamma", optarg, 0, 100, &gamma)) return 2;
      break;
    case 'r':
      if (btf_opt_int("--shrink-rank", optarg, 1, 64, &shrink_rank)) return 2;
      break;
    case 'V':
      if (btf_opt_choice("--level", optarg, "auto", "off", &level)) return 2;
      break;
    case 'j': json = 1; break;
    case 'w':
      if (btf_opt_choice("--weights", optarg, "robust", "data", &robust)) return 2;
      weights_data = !robust;
      break;
    case 'h': usage(stdout); return 0;
    default: return 2;
    }
  }
  if (!basis || !sched_path || !frames || !out) {
    fprintf(stderr, "btf reconstruct: --basis, --schedule, --frames and --out are required\n");
    return 2;
  }
  btf_error_t err = {0};
  btf_factor_t f = {0}, res = {0};
  btf_schedule_t s = {0};
  btf_online_t *on = NULL;
  btf_frame_t fr = {0};
  float *a = NULL, *row_noise = NULL;
  uint8_t *mask = NULL;
  int *missing = NULL, n_missing = 0, n_used = 0, rc = 1, n_dead = 0;
  int dead_cam[64] = {0};
  double t0 = btf_now_s(), last_pred = NAN, last_time_s = 0;
  if (btf_factor_read(basis, &f, &err)) {
    fprintf(stderr, "btf reconstruct: %s\n", err.msg);
    return 1;
  }
  if (btf_sched_read(sched_path, &s, &err)) {
    fprintf(stderr, "btf reconstruct: %s\n", err.msg);
    goto done;
  }
  const btf_rig_t *rig = &f.rig;
  uint64_t bfp = btf_sched_basis_fingerprint(f.U, f.n_lv, f.d, f.sigma);
  if (s.basis_fp != bfp || s.rig_fp != btf_rig_fingerprint(rig)) {
    fprintf(stderr,
            "btf reconstruct: schedule %s was planned for basis %016llx on rig %016llx; %s is "
            "basis %016llx on rig %016llx (plan it again for this basis)\n",
            sched_path, (unsigned long long)s.basis_fp, (unsigned long long)s.rig_fp, basis,
            (unsigned long long)bfp, (unsigned long long)btf_rig_fingerprint(rig));
    goto done;
  }
  if (!btf_path_exists(frames)) {
    fprintf(stderr, "btf reconstruct: frames directory %s does not exist\n", frames);
    goto done;
  }
  if (log_basis) {
    rc = reconstruct_log(&f, &s, log_basis, frames, out, truth, lambda, gamma, shrink_rank, level,
                         json);
    goto done;
  }
  int multiplexed = 0;
  for (int p = 0; p < s.n_pat && !multiplexed; p++) {
    int lit = 0;
    for (int l = 0; l < s.n_led; l++) lit += s.P[(size_t)p * s.n_led + l] != 0;
    multiplexed = lit > 1;
  }
  btf_online_opts_t oo;
  btf_online_opts_default(&oo);
  btf_recon_opts_product(&oo.recon, f.U, f.n_lv, f.d, multiplexed);
  if (weights_data) oo.recon.robust = 0, oo.recon.irls_iter = 0;
  if (lambda >= 0) oo.recon.lambda = lambda;
  oo.keep_frames = 1;
  oo.max_rows = s.n_steps * rig->n_cam;
  int n_tx = btf_rig_n_tx(rig), nc = rig->n_cam;
  /* each added row's noise floor, filled as the frames go in (the final
   * solve reads it through the options, as btfd's does) */
  row_noise = calloc((size_t)s.n_steps * nc + 1, sizeof(float));
  oo.recon.row_noise = row_noise;
  if (!row_noise) btf_error_set(&err, BTF_ENOMEM, "out of memory");
  if (!row_noise || btf_online_create(f.d, n_tx, f.sigma, oo.recon.lambda, &oo, &on, &err)) {
    fprintf(stderr, "btf reconstruct: %s\n", err.msg);
    goto done;
  }
  a = malloc(sizeof(float) * nc * f.d);
  mask = malloc((size_t)nc * n_tx);
  missing = calloc(s.n_steps ? s.n_steps : 1, sizeof(int));
  if (!a || !mask || !missing) {
    fprintf(stderr, "btf reconstruct: out of memory\n");
    goto done;
  }
  uint64_t sfp = btf_sched_fingerprint(&s);
  int pred_stride = s.n_steps / 10 > 1 ? s.n_steps / 10 : 1;
  btf_progress_t pg;
  btf_progress_begin(&pg, "reconstruct", s.n_steps);
  for (int k = 0; k < s.n_steps; k++) {
    char path[4096];
    btf_frame_path(path, sizeof path, frames, k);
    if (!btf_path_exists(path)) {
      missing[n_missing++] = k;
      continue;
    }
    if (read_frame(path, k, &s, sfp, rig, &fr)) {
      btf_progress_end(&pg);
      goto done;
    }
    if (btf_sched_rows(&s, rig, f.U, f.d, k, a, &err)) {
      btf_progress_end(&pg);
      fprintf(stderr, "btf reconstruct: %s\n", err.msg);
      goto done;
    }
    for (size_t i = 0; i < (size_t)nc * n_tx; i++) mask[i] = !(fr.flags[i] & BTF_HDR_SATURATED);
    mask_dead(&fr, mask, n_tx, dead_cam);
    /* a preview costs d^2 n_tx (5e10 flop at `paper`): score about ten
     * frames of the schedule, always the last one present */
    int score = n_used > 0 && (n_used % pred_stride == 0 || k == s.n_steps - 1);
    if (score && btf_online_preview(on, NULL, &err) == 0 &&
        btf_online_predict(on, a, nc, fr.radiance, mask, &last_pred, &err) == 0)
      BTF_DBG("reconstruct", "step %d at %.1f s rig time: predicted relative residual %.4g", k,
              fr.rig_time_s, last_pred);
    if (btf_online_add_frame(on, a, nc, fr.radiance, mask, &err)) {
      btf_progress_end(&pg);
      fprintf(stderr, "btf reconstruct: frame %s: %s\n", path, err.msg);
      goto done;
    }
    for (int cam = 0; cam < nc; cam++) row_noise[(size_t)n_used * nc + cam] = fr.noise_sd[cam];
    last_time_s = fr.rig_time_s;
    n_used++;
    btf_frame_free(&fr);
    btf_progress_update(&pg, k + 1);
  }
  btf_progress_end(&pg);
  if (frames_used(n_used, n_missing, missing, s.n_steps, frames)) goto done;
  n_dead = report_dead(dead_cam, nc, n_used);
  if (btf_factor_alloc(&res, rig, f.d, 1)) {
    fprintf(stderr, "btf reconstruct: out of memory\n");
    goto done;
  }
  memcpy(res.U, f.U, sizeof(float) * (size_t)f.n_lv * f.d);
  memcpy(res.sigma, f.sigma, sizeof(float) * f.d);
  btf_recon_info_t info;
  double ts = btf_now_s();
  if (btf_online_final(on, res.V, &info, &err)) {
    fprintf(stderr, "btf reconstruct: final solve: %s\n", err.msg);
    goto done;
  }
  ts = btf_now_s() - ts;
  for (size_t i = 0; i < (size_t)f.d * n_tx; i++)
    if (!isfinite(res.V[i])) {
      fprintf(stderr, "btf reconstruct: the solve gave a non-finite coefficient; not written\n");
      goto done;
    }
  json_t *miss = json_array();
  for (int i = 0; i < n_missing; i++) json_array_append_new(miss, json_integer(missing[i]));
  json_t *meta = json_pack("{s:s,s:i,s:i,s:o,s:f,s:f,s:f,s:i,s:I,s:I,s:i}", "kind",
                           "reconstruction", "frames", n_used, "steps", s.n_steps,
                           "missing_steps", miss, "lambda", info.lambda, "kappa", info.kappa,
                           "rig_time_s", last_time_s, "rank", info.rank, "masked",
                           (json_int_t)info.n_masked, "rejected", (json_int_t)info.n_rejected,
                           "dead_images", n_dead);
  res.meta_json = meta ? json_dumps(meta, JSON_COMPACT | JSON_REAL_PRECISION(9)) : NULL;
  json_decref(meta);
  if (btf_factor_write(out, &res, &err)) {
    fprintf(stderr, "btf reconstruct: %s\n", err.msg);
    goto done;
  }
  if (!json)
    printf("result %s: %d of %d frames (%d x %d rows, d = %d), lambda %.3g, kappa %.4g, %zu "
           "samples masked, %zu readings rejected (docs/data.md); rig time %.1f s; predicted "
           "residual of the last frame %.4g; solve %.2f s\n",
           out, n_used, s.n_steps, n_used, nc, f.d, info.lambda, info.kappa, info.n_masked,
           info.n_rejected, last_time_s, last_pred, ts);
  if (truth) {
    btf_metrics_t m;
    if (btf_score_stored(&res, truth, &m, NULL, &err)) {
      fprintf(stderr, "btf reconstruct: --truth: %s\n", err.msg);
      goto done;
    }
    if (json)
      printf("{\"frames\":%d,\"steps\":%d,\"missing\":%d,\"lambda\":%.6g,\"masked\":%zu,"
             "\"rejected\":%zu,\"dead_images\":%d,\"mean_rel\":%.6g,\"log_rmse\":%.6g,"
             "\"rel_rmse\":%.6g,\"median_rel\":%.6g,\"psnr_tm\":%.6g}\n",
             n_used, s.n_steps, n_missing, info.lambda, info.n_masked, info.n_rejected, n_dead,
             m.mean_rel, m.log_rmse, m.rel_rmse, m.median_rel, m.psnr_tm);
    else {
      char label[4200];
      snprintf(label, sizeof label, "%s against %s", out, truth);
      btf_print_metrics(stdout, label, &m);
    }
  } else if (json) {
    printf("{\"frames\":%d,\"steps\":%d,\"missing\":%d,\"lambda\":%.6g}\n", n_used, s.n_steps,
           n_missing, info.lambda);
  }
  fprintf(stderr, "btf reconstruct: %.2f s\n", btf_now_s() - t0);
  rc = 0;
done:
  btf_frame_free(&fr);
  free(a), free(mask), free(missing), free(row_noise);
  btf_online_free(on);
  btf_factor_free(&res);
  btf_sched_free(&s);
  btf_factor_free(&f);
  return rc;
}
