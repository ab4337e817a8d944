/* cmd-simulate.c — `btf simulate`: what the rig would capture of a stored
 * BTF under a schedule, one merged frame file per step.
 *
 * Model: step k lights the LEDs of pattern pat at full drive, so camera cam
 * sees radiance sum_led P[pat,led] B[lv(rot,cam,led)][col]; each exposure
 * of the bracket goes through sim's camera model (btf_cam_expose: shot,
 * dark and read noise, 12-bit ADC, clipping) and the bracket through core's
 * HDR merge (btf_sim_frame_views). Exposures are btfd's executor's (sim.h's
 * auto exposure): the step's bracket from its prediction and the gains
 * metered so far, and retakes of a saturated step, each retake r a shot of
 * its own with seed btf_sim_step_seed(step seed, r). The frame's flags are
 * the merge's (saturated / dark), its rig time the timing model's at the
 * end of the step with the exposures taken (patterns/plan.c), so
 * reconstructing the first k frames is what the rig would know k frames
 * in. Noise of step k comes from btf_sim_step_seed(seed, k) only: one step
 * re-simulated after the same frames gives the same frame.
 *
 * Streaming: the views of one rotation (n_cam blocks of n_led x n_tx) are
 * read when the schedule reaches it; steps are grouped by rotation, so
 * each view is read once (n_cam x 37 MB at `paper`).
 */
#include "tools/btf-tool.h"
#include "patterns/plan.h"
#include "config/config.h"
#include "sim/sim.h"

#include <getopt.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define BTF_FRAME_CAM_MAX_TOOL 100 /* frame files: two-digit camera channels (core/frames.c) */

static void usage(FILE *f)
{
  fprintf(f,
          "usage: btf simulate --schedule S.json --btf DIR.btf.d --out FRAMES_DIR\n"
          "                    [--rig R] [--noise-seed N | --noise-free] [--auto-exposure yes|no]\n"
          "Renders every step of the schedule from the stored BTF through the camera\n"
          "model and the HDR merge, and writes FRAMES_DIR/s{NNNNN}.exr (the files the\n"
          "daemon's spool writes, read by `btf reconstruct --frames`). --rig (default:\n"
          "the BTF's rig name) gives the camera and timing model. Exposures are btfd's\n"
          "executor's: each step's bracket from its predicted brightness scaled by the\n"
          "gains metered on the frames before it (--auto-exposure no: the schedule's\n"
          "brackets as planned, btfd's auto_exposure = no), and a saturated step is\n"
          "retaken with a shorter exposure; the rig time counts what was taken.\n");
}

int cmd_simulate(int argc, char **argv)
{
  const char *sched_path = NULL, *btf = NULL, *out = NULL, *rig_spec = NULL;
  uint64_t seed = 1;
  int noise_free = 0, meter = 1;
  static const struct option opts[] = {
      {"schedule", required_argument, 0, 's'}, {"btf", required_argument, 0, 'B'},
      {"out", required_argument, 0, 'o'},      {"rig", required_argument, 0, 'r'},
      {"noise-seed", required_argument, 0, 'n'}, {"noise-free", no_argument, 0, 'F'},
      {"auto-exposure", required_argument, 0, 'A'},
      {"help", no_argument, 0, 'h'},           {0, 0, 0, 0}};
  int ch, have_seed = 0;
  while ((ch = getopt_long(argc, argv, "s:B:o:r:n:FA:h", opts, NULL)) != -1) {
    switch (ch) {
    case 's': sched_path = optarg; break;
    case 'B': btf = optarg; break;
    case 'o': out = optarg; break;
    case 'r': rig_spec = optarg; break;
    case 'n':
      if (btf_opt_u64("--noise-seed", optarg, &seed)) return 2;
      have_seed = 1;
      break;
    case 'F': noise_free = 1; break;
    case 'A':
      if (btf_opt_choice("--auto-exposure", optarg, "yes", "no", &meter)) return 2;
      break;
    case 'h': usage(stdout); return 0;
    default: return 2;
    }
  }
  if (!sched_path || !btf || !out) {
    fprintf(stderr, "btf simulate: --schedule, --btf and --out are required\n");
    return 2;
  }
  if (have_seed && noise_free) {
    fprintf(stderr, "btf simulate: --noise-seed and --noise-free exclude each other\n");
    return 2;
  }
  btf_error_t err = {0};
  btf_schedule_t s = {0};
  btf_store_t *st = NULL;
  float *views[BTF_FRAME_CAM_MAX_TOOL] = {0};
  float *drive = NULL;
  uint16_t *raw = NULL;
  btf_expo_t ex = {0};
  btf_frame_t fr = {0};
  int rc = 1;
  double t0 = btf_now_s();
  if (btf_sched_read(sched_path, &s, &err)) {
    fprintf(stderr, "btf simulate: %s\n", err.msg);
    return 1;
  }
  if (btf_store_open(btf, &st, &err)) {
    fprintf(stderr, "btf simulate: %s\n", err.msg);
    goto done;
  }
  const btf_rig_t *rig = btf_store_rig(st);
  if (s.rig_fp != btf_rig_fingerprint(rig) || s.n_led != rig->n_led || s.n_rot != rig->n_rot) {
    fprintf(stderr,
            "btf simulate: schedule %s is for rig %016llx (%d LEDs, %d rotations); BTF %s has "
            "rig %016llx (%d LEDs, %d rotations)\n",
            sched_path, (unsigned long long)s.rig_fp, s.n_led, s.n_rot, btf,
            (unsigned long long)btf_rig_fingerprint(rig), rig->n_led, rig->n_rot);
    goto done;
  }
  if (rig->n_cam > BTF_FRAME_CAM_MAX_TOOL) {
    fprintf(stderr, "btf simulate: %d cameras; frame files hold at most %d\n", rig->n_cam,
            BTF_FRAME_CAM_MAX_TOOL);
    goto done;
  }
  btf_cam_model_t cam;
  btf_timing_t tim;
  char where[512];
  if (btf_config_rig_phys_for(rig_spec, rig, &cam, &tim, where, sizeof where, &err)) {
    fprintf(stderr, "btf simulate: --rig: %s\n", err.msg);
    goto done;
  }
  if (btf_mkdir_p(out, &err)) {
    fprintf(stderr, "btf simulate: %s\n", err.msg);
    goto done;
  }
  int n_tx = btf_rig_n_tx(rig);
  size_t blk = (size_t)rig->n_led * n_tx;
  for (int c = 0; c < rig->n_cam; c++)
    if (!(views[c] = btf_alloc(sizeof(float) * blk))) {
      fprintf(stderr, "btf simulate: out of memory (%d views of %zu floats)\n", rig->n_cam, blk);
      goto done;
    }
  drive = malloc(sizeof(float) * rig->n_led);
  raw = malloc(sizeof(uint16_t) * (size_t)rig->n_cam * BTF_EXPO_MAX_EXP * n_tx);
  double end_k = 0;
  long n_retakes = 0;
  if (!drive || !raw || btf_frame_alloc(&fr, rig->n_cam, rig->width, rig->height)) {
    fprintf(stderr, "btf simulate: out of memory\n");
    goto done;
  }
  btf_expo_opts_t eo = btf_expo_opts_default();
  eo.meter = meter;
  if (btf_expo_init(&ex, &cam, &eo, &err)) {
    fprintf(stderr, "btf simulate: %s\n", err.msg);
    goto done;
  }
  btf_hdr_noise_t nz;
  btf_cam_hdr_noise(&cam, &nz);
  /* the frames carry the fingerprint of the schedule as planned */
  uint64_t sfp = btf_sched_fingerprint(&s);
  btf_progress_t pg;
  btf_progress_begin(&pg, "simulate", s.n_steps);
  int have_rot = -1;
  size_t n_flag = 0, n_sat = 0;
  for (int k = 0; k < s.n_steps; k++) {
    btf_sched_step_t *step = &s.steps[k];
    /* btfd's executor's exposure (sim.h): the bracket from the step's
     * prediction and the gains metered so far, then retakes. The step is
     * rewritten with the exposures taken, so its rig time is the run's. */
    if (btf_expo_bracket(&ex, step->pred_max, step->pred_low, step->exposures_s, step->n_exp,
                         step->exposures_s, &step->n_exp, &err)) {
      fprintf(stderr, "btf simulate: step %d: %s\n", k, err.msg);
      goto done_pg;
    }
    if (step->n_exp > BTF_CAM_MAX_BRACKET) {
      fprintf(stderr, "btf simulate: step %d has %d exposures; the camera model brackets at most %d\n",
              k, step->n_exp, BTF_CAM_MAX_BRACKET);
      goto done_pg;
    }
    if (step->rot != have_rot) {
      for (int c = 0; c < rig->n_cam; c++)
        if (btf_store_read_view(st, step->rot, c, views[c], &err)) {
          fprintf(stderr, "btf simulate: %s\n", err.msg);
          goto done_pg;
        }
      have_rot = step->rot;
    }
    for (int l = 0; l < rig->n_led; l++) drive[l] = s.P[(size_t)step->pat * s.n_led + l];
    size_t n = (size_t)rig->n_cam * n_tx;
    /* shot r = 0 the bracket, r > 0 retake r (one exposure, its own seed) */
    for (int r = 0, first = 0;; r++) {
      btf_sim_frame_t sf;
      uint64_t sseed = btf_sim_step_seed(seed, k);
      if (r) sseed = btf_sim_step_seed(sseed, r);
      if (btf_sim_frame_views(rig, (const float *const *)views, step->rot, -1, drive,
                              step->n_exp - first, step->exposures_s + first, &cam, NULL, sseed,
                              noise_free, &sf, &err)) {
        fprintf(stderr, "btf simulate: step %d (rot %d, pattern %d): %s\n", k, step->rot,
                step->pat, err.msg);
        goto done_pg;
      }
      for (int c = 0; c < rig->n_cam; c++)
        memcpy(raw + ((size_t)c * BTF_EXPO_MAX_EXP + first) * n_tx,
               sf.raw + (size_t)c * sf.n_exp * n_tx, sizeof(uint16_t) * sf.n_exp * n_tx);
      btf_sim_frame_free(&sf);
      for (int c = 0; c < rig->n_cam; c++)
        if (btf_hdr_merge(&nz, step->n_exp, step->exposures_s,
                          raw + (size_t)c * BTF_EXPO_MAX_EXP * n_tx, (size_t)n_tx,
                          fr.radiance + (size_t)c * n_tx, NULL, fr.flags + (size_t)c * n_tx,
                          &err)) {
          fprintf(stderr, "btf simulate: step %d: %s\n", k, err.msg);
          goto done_pg;
        }
      first = step->n_exp;
      if (!btf_expo_retake(&ex, btf_expo_saturated(fr.flags, n), n, step->exposures_s,
                           &step->n_exp))
        break;
      n_retakes++;
    }
    if (btf_expo_meter(&ex, step->pred_max, step->pred_low, fr.radiance, n, &err)) {
      fprintf(stderr, "btf simulate: step %d: %s\n", k, err.msg);
      goto done_pg;
    }
    for (size_t i = 0; i < n; i++) {
      n_flag += fr.flags[i] != 0;
      n_sat += fr.flags[i] == BTF_HDR_SATURATED;
    }
    btf_schedule_t upto = s;
    upto.n_steps = k + 1;
    if (btf_plan_schedule_time(&tim, &upto, NULL, &end_k, &err)) {
      fprintf(stderr, "btf simulate: timing: %s\n", err.msg);
      goto done_pg;
    }
    fr.step = k, fr.rot = step->rot, fr.pat = step->pat;
    fr.rig_time_s = end_k;
    fr.n_exp = step->n_exp;
    memcpy(fr.exposures_s, step->exposures_s, sizeof(double) * step->n_exp);
    const double sd0 = btf_hdr_zero_sd(&nz, step->n_exp, step->exposures_s);
    /* noise-free frames have no floor to give the fits */
    for (int c = 0; c < fr.n_cam; c++) fr.noise_sd[c] = isfinite(sd0) && !noise_free ? (float)sd0 : 0.f;
    fr.schedule_fp = sfp;
    char path[4096];
    btf_frame_path(path, sizeof path, out, k);
    if (btf_frame_write(path, &fr, &err)) {
      fprintf(stderr, "btf simulate: %s\n", err.msg);
      goto done_pg;
    }
    btf_progress_update(&pg, k + 1);
  }
  btf_progress_end(&pg);
  printf("simulated %d frames of %s into %s: rig time %.1f s (%.2f min), %s noise, rig model %s\n",
         s.n_steps, btf_store_name(st), out, end_k, end_k / 60,
         noise_free ? "no" : "seeded", where);
  printf("flagged samples %zu of %zu (%zu saturated); %ld retakes; metered gains %.3g "
         "(bright end) %.3g (low quantile)\n", n_flag,
         (size_t)s.n_steps * rig->n_cam * n_tx, n_sat, n_retakes, ex.g_hi, ex.g_lo);
  fprintf(stderr, "btf simulate: %.2f s\n", btf_now_s() - t0);
  rc = 0;
  goto done;
done_pg:
  btf_progress_end(&pg);
done:
  for (int c = 0; c < BTF_FRAME_CAM_MAX_TOOL; c++) btf_free(views[c]);
  free(drive);
  free(raw);
  btf_expo_free(&ex);
  btf_frame_free(&fr);
  if (st) btf_store_close(st, NULL); /* a reader: only frees */
  btf_sched_free(&s);
  return rc;
}
