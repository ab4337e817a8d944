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
 * What is refused: a schedule planned for another basis or rig (its
 * fingerprints), a frame of another schedule (schedule_fp), of another
 * step / rotation / pattern than its file name says, of another size, or
 * corrupt (core's checksum). Missing frames are tolerated: the result is
 * solved from the rest and the missing steps are listed, in the output and
 * in the result's meta. No frame at all is an error.
 */
#include "tools/btf-tool.h"
#include "tools/plan.h"

#include <getopt.h>
#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static void usage(FILE *f)
{
  fprintf(f,
          "usage: btf reconstruct --basis B.exr --schedule S.json --frames DIR --out result.exr\n"
          "                       [--lambda L] [--truth DIR.btf.d] [--json]\n"
          "Folds the frames DIR/s{NNNNN}.exr of the schedule's steps into the online\n"
          "reconstruction and writes the factorised result (basis U and coefficients V).\n"
          "Missing frames are skipped and listed. --lambda overrides the product's\n"
          "regularisation; --truth prints the error metrics against a stored BTF;\n"
          "--json prints them as one JSON line.\n");
}

int cmd_reconstruct(int argc, char **argv)
{
  const char *basis = NULL, *sched_path = NULL, *frames = NULL, *out = NULL, *truth = NULL;
  double lambda = -1;
  int json = 0;
  static const struct option opts[] = {
      {"basis", required_argument, 0, 'b'}, {"schedule", required_argument, 0, 's'},
      {"frames", required_argument, 0, 'f'}, {"out", required_argument, 0, 'o'},
      {"lambda", required_argument, 0, 'l'}, {"truth", required_argument, 0, 't'},
      {"json", no_argument, 0, 'j'},         {"help", no_argument, 0, 'h'},
      {0, 0, 0, 0}};
  int ch;
  while ((ch = getopt_long(argc, argv, "b:s:f:o:l:t:jh", opts, NULL)) != -1) {
    switch (ch) {
    case 'b': basis = optarg; break;
    case 's': sched_path = optarg; break;
    case 'f': frames = optarg; break;
    case 'o': out = optarg; break;
    case 'l':
      if (btf_opt_double("--lambda", optarg, 0, 1e30, &lambda)) return 2;
      break;
    case 't': truth = optarg; break;
    case 'j': json = 1; break;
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
  float *a = NULL;
  uint8_t *mask = NULL;
  int *missing = NULL, n_missing = 0, n_used = 0, rc = 1;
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
  int multiplexed = 0;
  for (int p = 0; p < s.n_pat && !multiplexed; p++) {
    int lit = 0;
    for (int l = 0; l < s.n_led; l++) lit += s.P[(size_t)p * s.n_led + l] != 0;
    multiplexed = lit > 1;
  }
  btf_online_opts_t oo;
  btf_online_opts_default(&oo);
  btf_recon_opts_product(&oo.recon, f.U, f.n_lv, f.d, multiplexed);
  if (lambda >= 0) oo.recon.lambda = lambda;
  oo.keep_frames = 1;
  oo.max_rows = s.n_steps * rig->n_cam;
  int n_tx = btf_rig_n_tx(rig), nc = rig->n_cam;
  if (btf_online_create(f.d, n_tx, f.sigma, oo.recon.lambda, &oo, &on, &err)) {
    fprintf(stderr, "btf reconstruct: %s\n", err.msg);
    goto done;
  }
  a = malloc(sizeof(float) * nc * f.d);
  mask = malloc((size_t)nc * n_tx);
  missing = malloc(sizeof(int) * (s.n_steps ? s.n_steps : 1));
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
    if (btf_frame_read(path, &fr, &err)) {
      btf_progress_end(&pg);
      fprintf(stderr, "btf reconstruct: %s\n", err.msg);
      goto done;
    }
    const btf_sched_step_t *st = &s.steps[k];
    const char *bad = fr.schedule_fp != sfp ? "belongs to another schedule (schedule_fp)"
                      : fr.step != k ? "holds another step"
                      : fr.rot != st->rot || fr.pat != st->pat ? "is of another sample"
                      : fr.n_cam != nc || fr.width != rig->width || fr.height != rig->height
                          ? "has another size"
                          : NULL;
    if (bad) {
      btf_progress_end(&pg);
      fprintf(stderr,
              "btf reconstruct: frame %s %s: step %d rot %d pattern %d, %d cameras %dx%d, "
              "schedule %016llx; expected step %d rot %d pattern %d, %d cameras %dx%d, "
              "schedule %016llx\n",
              path, bad, fr.step, fr.rot, fr.pat, fr.n_cam, fr.width, fr.height,
              (unsigned long long)fr.schedule_fp, k, st->rot, st->pat, nc, rig->width,
              rig->height, (unsigned long long)sfp);
      goto done;
    }
    if (btf_sched_rows(&s, rig, f.U, f.d, k, a, &err)) {
      btf_progress_end(&pg);
      fprintf(stderr, "btf reconstruct: %s\n", err.msg);
      goto done;
    }
    for (size_t i = 0; i < (size_t)nc * n_tx; i++) mask[i] = !(fr.flags[i] & BTF_HDR_SATURATED);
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
    last_time_s = fr.rig_time_s;
    n_used++;
    btf_frame_free(&fr);
    btf_progress_update(&pg, k + 1);
  }
  btf_progress_end(&pg);
  if (n_used == 0) {
    fprintf(stderr, "btf reconstruct: none of the %d frames of the schedule is in %s\n",
            s.n_steps, frames);
    goto done;
  }
  if (n_missing) {
    fprintf(stderr, "btf reconstruct: %d of %d frames missing (steps", n_missing, s.n_steps);
    for (int i = 0; i < n_missing && i < 20; i++) fprintf(stderr, " %d", missing[i]);
    fprintf(stderr, "%s); solving from the other %d\n", n_missing > 20 ? " ..." : "", n_used);
  }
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
  json_t *meta = json_pack("{s:s,s:i,s:i,s:o,s:f,s:f,s:f,s:i,s:I}", "kind", "reconstruction",
                           "frames", n_used, "steps", s.n_steps, "missing_steps", miss,
                           "lambda", info.lambda, "kappa", info.kappa, "rig_time_s",
                           last_time_s, "rank", info.rank, "masked", (json_int_t)info.n_masked);
  res.meta_json = meta ? json_dumps(meta, JSON_COMPACT | JSON_REAL_PRECISION(9)) : NULL;
  json_decref(meta);
  if (btf_factor_write(out, &res, &err)) {
    fprintf(stderr, "btf reconstruct: %s\n", err.msg);
    goto done;
  }
  if (!json)
    printf("result %s: %d of %d frames (%d x %d rows, d = %d), lambda %.3g, kappa %.4g, %zu "
           "samples masked; rig time %.1f s; predicted residual of the last frame %.4g; solve %.2f s\n",
           out, n_used, s.n_steps, n_used, nc, f.d, info.lambda, info.kappa, info.n_masked,
           last_time_s, last_pred, ts);
  if (truth) {
    btf_metrics_t m;
    if (btf_score_stored(&res, truth, &m, NULL, &err)) {
      fprintf(stderr, "btf reconstruct: --truth: %s\n", err.msg);
      goto done;
    }
    if (json)
      printf("{\"frames\":%d,\"steps\":%d,\"missing\":%d,\"lambda\":%.6g,\"mean_rel\":%.6g,"
             "\"log_rmse\":%.6g,\"rel_rmse\":%.6g,\"median_rel\":%.6g,\"psnr_tm\":%.6g}\n",
             n_used, s.n_steps, n_missing, info.lambda, m.mean_rel, m.log_rmse, m.rel_rmse,
             m.median_rel, m.psnr_tm);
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
  free(a), free(mask), free(missing);
  btf_online_free(on);
  btf_factor_free(&res);
  btf_sched_free(&s);
  btf_factor_free(&f);
  return rc;
}
