/* cmd-simulate.c — `btf simulate`: what the rig would capture of a stored
 * BTF under a schedule, one merged frame file per step.
 *
 * Model: step k lights the LEDs of pattern pat at full drive, so camera cam
 * sees radiance sum_led P[pat,led] B[lv(rot,cam,led)][col]; each exposure
 * of the bracket goes through sim's camera model (btf_cam_expose: shot,
 * dark and read noise, 12-bit ADC, clipping) and the bracket through core's
 * HDR merge (btf_sim_frame_views). The frame's flags are the merge's
 * (saturated / dark), its rig time the timing model's at the end of the
 * step (tools/plan.c), so reconstructing the first k frames is what the
 * rig would know k frames in. Noise of step k comes from
 * btf_plan_step_seed(seed, k) only: one step re-simulated gives the same
 * frame.
 *
 * Streaming: the views of one rotation (n_cam blocks of n_led x n_tx) are
 * read when the schedule reaches it; steps are grouped by rotation, so
 * each view is read once (n_cam x 37 MB at `paper`).
 */
#include "tools/btf-tool.h"
#include "tools/plan.h"

#include <getopt.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define BTF_FRAME_CAM_MAX_TOOL 100 /* frame files: two-digit camera channels (core/frames.c) */

static void usage(FILE *f)
{
  fprintf(f,
          "usage: btf simulate --schedule S.json --btf DIR.btf.d --out FRAMES_DIR\n"
          "                    [--rig R] [--noise-seed N | --noise-free]\n"
          "Renders every step of the schedule from the stored BTF through the camera\n"
          "model and the HDR merge, and writes FRAMES_DIR/s{NNNNN}.exr (the files the\n"
          "daemon's spool writes, read by `btf reconstruct --frames`). --rig (default:\n"
          "the BTF's rig name) gives the camera and timing model.\n");
}

int cmd_simulate(int argc, char **argv)
{
  const char *sched_path = NULL, *btf = NULL, *out = NULL, *rig_spec = NULL;
  uint64_t seed = 1;
  int noise_free = 0;
  static const struct option opts[] = {
      {"schedule", required_argument, 0, 's'}, {"btf", required_argument, 0, 'B'},
      {"out", required_argument, 0, 'o'},      {"rig", required_argument, 0, 'r'},
      {"noise-seed", required_argument, 0, 'n'}, {"noise-free", no_argument, 0, 'F'},
      {"help", no_argument, 0, 'h'},           {0, 0, 0, 0}};
  int ch, have_seed = 0;
  while ((ch = getopt_long(argc, argv, "s:B:o:r:n:Fh", opts, NULL)) != -1) {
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
  double *end_s = NULL;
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
  if (btf_plan_rig_phys(rig_spec, rig, &cam, &tim, where, sizeof where, &err)) {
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
  end_s = malloc(sizeof(double) * (s.n_steps ? s.n_steps : 1));
  double total_s;
  if (!drive || !end_s || btf_frame_alloc(&fr, rig->n_cam, rig->width, rig->height)) {
    fprintf(stderr, "btf simulate: out of memory\n");
    goto done;
  }
  if (btf_plan_schedule_time(&tim, &s, end_s, &total_s, &err)) {
    fprintf(stderr, "btf simulate: timing: %s\n", err.msg);
    goto done;
  }
  uint64_t sfp = btf_sched_fingerprint(&s);
  btf_progress_t pg;
  btf_progress_begin(&pg, "simulate", s.n_steps);
  int have_rot = -1;
  size_t n_flag = 0, n_sat = 0;
  for (int k = 0; k < s.n_steps; k++) {
    const btf_sched_step_t *step = &s.steps[k];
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
    btf_sim_frame_t sf;
    if (btf_sim_frame_views(rig, (const float *const *)views, step->rot, -1, drive, step->n_exp,
                            step->exposures_s, &cam, NULL, btf_plan_step_seed(seed, k),
                            noise_free, &sf, &err)) {
      fprintf(stderr, "btf simulate: step %d (rot %d, pattern %d): %s\n", k, step->rot,
              step->pat, err.msg);
      goto done_pg;
    }
    size_t n = (size_t)rig->n_cam * n_tx;
    memcpy(fr.radiance, sf.radiance, sizeof(float) * n);
    memcpy(fr.flags, sf.flags, n);
    for (size_t i = 0; i < n; i++) {
      n_flag += fr.flags[i] != 0;
      n_sat += fr.flags[i] == BTF_HDR_SATURATED;
    }
    btf_sim_frame_free(&sf);
    fr.step = k, fr.rot = step->rot, fr.pat = step->pat;
    fr.rig_time_s = end_s[k];
    fr.n_exp = step->n_exp;
    memcpy(fr.exposures_s, step->exposures_s, sizeof(double) * step->n_exp);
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
         s.n_steps, btf_store_name(st), out, total_s, total_s / 60,
         noise_free ? "no" : "seeded", where);
  printf("flagged samples %zu of %zu (%zu saturated)\n", n_flag,
         (size_t)s.n_steps * rig->n_cam * n_tx, n_sat);
  fprintf(stderr, "btf simulate: %.2f s\n", btf_now_s() - t0);
  rc = 0;
  goto done;
done_pg:
  btf_progress_end(&pg);
done:
  for (int c = 0; c < BTF_FRAME_CAM_MAX_TOOL; c++) btf_free(views[c]);
  free(drive);
  free(end_s);
  btf_frame_free(&fr);
  if (st) btf_store_close(st, NULL); /* a reader: only frees */
  btf_sched_free(&s);
  return rc;
}
