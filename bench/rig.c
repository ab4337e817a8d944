/* bench-rig — shot rate of the simulated camera array (drivers/rig-sim.c).
 *
 * usage: bench-rig [PRESET [SHOTS [N_EXP [THREADS]]]]   (default small 40 3 0)
 * THREADS is sim.threads (0: one per online CPU).
 *
 * Opens a sim rig on PRESET's geometry (material leather:1 rendered on
 * demand: no state directory), homes, and shoots SHOTS brackets of N_EXP
 * exposures at rotation 1 under a 100-LED pattern with time_scale 0, so
 * the wall time is the renderer's: the sgemv over the view blocks and the
 * camera model per exposure. The first shot at a rotation also renders its
 * n_cam views (reported apart: a schedule ordered by rotation pays it once
 * per rotation). Prints the median and best wall time per shot with noise
 * on and off, the process CPU time per shot (which a loaded machine does
 * not inflate), and the shot rate, to compare with the rig's own pace (the
 * timing model's rig seconds per shot, printed beside it).
 */
#include "core/core.h"
#include "drivers/rig.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double cpu_s(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static int cmp_d(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return x < y ? -1 : x > y;
}

static int run(const btf_rig_t *rig, const char *noise, int shots, int n_exp,
               const char *threads, double *med, double *best, double *cpu_med, double *fill,
               double *rig_shot_s)
{
  btf_kv_t kv = {0};
  btf_kv_set(&kv, "light", "sim");
  btf_kv_set(&kv, "camera", "sim");
  btf_kv_set(&kv, "stage", "sim");
  btf_kv_set(&kv, "sim.material", "leather:1");
  btf_kv_set(&kv, "sim.time_scale", "0");
  btf_kv_set(&kv, "sim.noise", noise);
  btf_kv_set(&kv, "sim.cache_mb", "1");   /* one rotation in memory */
  btf_kv_set(&kv, "sim.threads", threads);
  btf_rigdev_cfg_t cfg = {.rig = rig, .kv = &kv};
  btf_rigdev_t *r;
  btf_error_t err = {0};
  int rc = btf_rigdev_open(&cfg, &r, &err);
  btf_kv_free(&kv);
  if (rc) {
    fprintf(stderr, "bench-rig: %s\n", err.msg);
    return rc;
  }
  void *ls, *cs, *ss;
  const btf_light_ops_t *L = btf_rigdev_light(r, &ls);
  const btf_camera_ops_t *C = btf_rigdev_camera(r, &cs);
  const btf_stage_ops_t *S = btf_rigdev_stage(r, &ss);
  float *drive = calloc((size_t)rig->n_led, sizeof *drive);
  for (int l = 0; l < rig->n_led; l++) drive[l] = (l * 7) % 199 < 100 ? 1.0f : 0.0f;
  double ex[16];
  for (int k = 0; k < n_exp; k++) ex[k] = 0.002 * (1 << (2 * k));
  btf_cam_shot_t shot;
  btf_cam_shot_alloc(&shot, rig->n_cam, n_exp, (size_t)btf_rig_n_tx(rig));
  double t, *w = malloc((size_t)shots * sizeof *w), *cw = malloc((size_t)shots * sizeof *cw);
  int rot = rig->n_rot > 1 ? 1 : 0;
  if ((rc = S->home(ss, &t, &err)) || (rc = S->move(ss, rig->rot_deg[rot], &t, &err)) ||
      (rc = L->apply(ls, drive, rig->n_led, 1, &t, &err)))
    goto out;
  double t0 = btf_now_s();
  if ((rc = C->shoot(cs, n_exp, ex, &shot, &t, &err))) goto out;
  *fill = btf_now_s() - t0;
  for (int i = 0; i < shots; i++) {
    t0 = btf_now_s();
    double c0 = cpu_s();
    if ((rc = C->shoot(cs, n_exp, ex, &shot, rig_shot_s, &err))) goto out;
    w[i] = btf_now_s() - t0;
    cw[i] = cpu_s() - c0;
  }
  *fill -= w[0]; /* the view rendering, beyond an ordinary shot */
  qsort(w, (size_t)shots, sizeof *w, cmp_d);
  *med = w[shots / 2];
  *best = w[0];
  qsort(cw, (size_t)shots, sizeof *cw, cmp_d);
  *cpu_med = cw[shots / 2];
out:
  free(cw);
  if (rc) fprintf(stderr, "bench-rig: %s\n", err.msg);
  free(w);
  free(drive);
  btf_cam_shot_free(&shot);
  btf_rigdev_close(r);
  return rc;
}

int main(int argc, char **argv)
{
  const char *preset = argc > 1 ? argv[1] : "small";
  int shots = argc > 2 ? atoi(argv[2]) : 40, n_exp = argc > 3 ? atoi(argv[3]) : 3;
  const char *threads = argc > 4 ? argv[4] : "0";
  if (shots < 1 || n_exp < 1 || n_exp > 16) {
    fprintf(stderr, "usage: bench-rig [PRESET [SHOTS [N_EXP]]]\n");
    return 2;
  }
  btf_log_set_level(NULL, BTF_LOG_WARN);
  btf_rig_t rig = {0};
  btf_error_t err = {0};
  if (btf_rig_preset(&rig, preset, &err)) {
    fprintf(stderr, "bench-rig: %s\n", err.msg);
    return 2;
  }
  printf("bench-rig: %s (%d LEDs, %d cameras, %dx%d texels), %d exposures per shot, %d shots, "
         "sim.threads %s\n",
         preset, rig.n_led, rig.n_cam, rig.width, rig.height, n_exp, shots, threads);
  const char *modes[2] = {"off", "on"};
  double med[2], best[2], cpu[2], fill[2], rig_s = 0;
  for (int m = 0; m < 2; m++) {
    if (run(&rig, modes[m], shots, n_exp, threads, &med[m], &best[m], &cpu[m], &fill[m], &rig_s))
      return 1;
    printf("  noise %-3s  median %8.2f ms/shot  best %8.2f ms  cpu %8.2f ms  -> %7.1f shots/s;"
           "  rotation's views %.2f s\n",
           modes[m], 1e3 * med[m], 1e3 * best[m], 1e3 * cpu[m], 1 / med[m], fill[m]);
  }
  printf("  the rig itself takes %.3f s per shot (timing model): the sim is %.1fx faster with "
         "noise, noise costs %.2fx\n",
         rig_s, rig_s / med[1], med[1] / med[0]);
  btf_rig_free(&rig);
  return 0;
}
