/* bench/scan.c — per-step overhead of a scan (daemon/ btfd_scan): what the
 * executor, the HDR merge, the spool write (tmp + fsync + rename) and the
 * solver thread cost per step, against the rig time the step takes.
 *
 *   bench-scan [PRESET [STEPS [N_EXP]]]     (default small 24 3)
 *
 * Runs a real scan on the sim rig (time_scale 0, so the rig's own cost is
 * only the simulator's rendering and exposure) with a random orthonormal
 * basis of the preset's d (the numbers here are costs, not accuracy), all
 * steps at rotation 0 (one rotation to render), patterns 0..STEPS-1 of the
 * S-matrix, N_EXP exposures per bracket (1, 10, 100 ms, ...). The scan is
 * aborted after its last step, so no final solve is timed (that is once per
 * scan, not per step); the solver thread still drains every frame.
 * Prints the mean per live step of each phase and the ratio of the daemon's
 * work (merge + spool + record + solver) to the step's rig time predicted by
 * model.h's timing model (led settle, exposures, readout: the wall time the
 * hardware takes anyway). The scan directory is a temporary one, removed.
 * Built by default, never run by meson test.
 */
#include "daemon/scan-private.h"
#include "model/model.h"

#include <inttypes.h>
#include <lapacke.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static btfd_scan_t *volatile g_scan;
static int g_last;

static int on_frame(void *user, const char *id, int step, const char *path, uint64_t ck,
                    double t)
{
  if (step == g_last) {
    while (!__atomic_load_n(&g_scan, __ATOMIC_ACQUIRE))
      usleep(100);
    btfd_scan_abort(g_scan);
  }
  return 0;
}

static void die(const char *what, const btf_error_t *e)
{
  fprintf(stderr, "bench-scan: %s: %s\n", what, e->msg);
  exit(1);
}

int main(int argc, char **argv)
{
  const char *preset = argc > 1 ? argv[1] : "small";
  const int n_steps = argc > 2 ? atoi(argv[2]) : 24;
  const int n_exp = argc > 3 ? atoi(argv[3]) : 3;
  btf_error_t err;
  btf_rig_t rig;
  memset(&rig, 0, sizeof rig);
  if (btf_rig_preset(&rig, preset, &err))
    die("rig", &err);
  const int n_lv = btf_rig_n_lv(&rig), d = rig.dims_d;
  if (n_steps < 2 || n_exp < 1 || n_exp > 6) {
    fprintf(stderr, "bench-scan: STEPS >= 2, N_EXP 1..6\n");
    return 2;
  }
  btf_log_set_level(NULL, BTF_LOG_WARN);
  /* random orthonormal basis (Householder QR), decaying sigma */
  double *a = malloc(sizeof(double) * (size_t)n_lv * d), *tau = malloc(sizeof(double) * d);
  uint64_t x = 88172645463325252ULL;
  for (size_t i = 0; i < (size_t)n_lv * d; i++) {
    x ^= x << 13, x ^= x >> 7, x ^= x << 17;
    a[i] = ((x >> 11) * (1.0 / 9007199254740992.0)) - 0.5;
  }
  LAPACKE_dgeqrf(LAPACK_ROW_MAJOR, n_lv, d, a, d, tau);
  LAPACKE_dorgqr(LAPACK_ROW_MAJOR, n_lv, d, d, a, d, tau);
  btf_factor_t f;
  memset(&f, 0, sizeof f);
  if (btf_factor_alloc(&f, &rig, d, 0))
    return 1;
  for (size_t i = 0; i < (size_t)n_lv * d; i++)
    f.U[i] = (float)a[i];
  for (int k = 0; k < d; k++)
    f.sigma[k] = (float)pow(10.0, -2.0 * k / d);
  free(a), free(tau);
  char dir[256];
  const char *tmp = getenv("TMPDIR");
  snprintf(dir, sizeof dir, "%s/bench-scan-XXXXXX", tmp && *tmp ? tmp : "/tmp");
  if (!mkdtemp(dir))
    return 1;
  btfd_scan_spec_t sp;
  memset(&sp, 0, sizeof sp);
  snprintf(sp.id, sizeof sp.id, "bench");
  snprintf(sp.sample, sizeof sp.sample, "bench");
  snprintf(sp.scan_dir, sizeof sp.scan_dir, "%s/scan", dir);
  snprintf(sp.basis_path, sizeof sp.basis_path, "%s/basis.exr", dir);
  snprintf(sp.schedule_path, sizeof sp.schedule_path, "%s/schedule.json", dir);
  if (btf_factor_write(sp.basis_path, &f, &err))
    die("basis", &err);
  btf_code_t code;
  if (btf_code_smatrix(rig.n_led, &code, &err))
    die("code", &err);
  btf_sample_t *smp = malloc(sizeof *smp * n_steps);
  for (int i = 0; i < n_steps; i++)
    smp[i].rot = 0, smp[i].pat = i % code.n_pat;
  btf_sched_opts_t so;
  btf_sched_opts_default(&so);
  so.fixed_exposure_s = 0.001;
  btf_schedule_t sc;
  uint64_t bfp = btf_sched_basis_fingerprint(f.U, n_lv, d, f.sigma);
  if (btf_sched_build(&rig, &code, smp, n_steps, 0.01, 1, bfp, &so, &sc, &err))
    die("schedule", &err);
  for (int i = 0; i < sc.n_steps; i++) {
    sc.steps[i].n_exp = n_exp;
    for (int e = 0; e < n_exp; e++)
      sc.steps[i].exposures_s[e] = 0.001 * pow(10.0, e);
  }
  if (btf_sched_write(sp.schedule_path, &sc, &err))
    die("schedule write", &err);
  btf_kv_t kv = {0};
  btf_kv_set(&kv, "light", "sim");
  btf_kv_set(&kv, "camera", "sim");
  btf_kv_set(&kv, "stage", "sim");
  btf_kv_set(&kv, "sim.material", "leather:1");
  btf_kv_set(&kv, "sim.cache", "off");
  btf_kv_set(&kv, "sim.time_scale", "0");
  btf_rigdev_cfg_t cfg = {.rig = &rig, .kv = &kv};
  btf_rigdev_t *dev;
  if (btf_rigdev_open(&cfg, &dev, &err))
    die("rig device", &err);
  g_last = n_steps - 1;
  btfd_scan_hooks_t h = {.on_frame = on_frame};
  btfd_scan_t *s;
  double t0 = btf_now_s();
  if (btfd_scan_start(dev, &sp, &h, &s, &err))
    die("start", &err);
  __atomic_store_n(&g_scan, s, __ATOMIC_RELEASE);
  int state = btfd_scan_join(s);
  double wall = btf_now_s() - t0;
  btfd_scan_status_t st;
  btfd_scan_status(s, &st);
  btfd_scan_timing_t t;
  btfd_scan__timing(s, &t);
  btfd_scan_free(s);
  btf_rigdev_close(dev);
  /* the rig time of one step on the hardware: the sim timing model */
  btf_timing_t tm = btf_timing_default();
  double step_rig_s = tm.led_switch_s + tm.led_settle_s;
  for (int e = 0; e < n_exp; e++)
    step_rig_s += tm.trigger_s + sc.steps[0].exposures_s[e] + tm.readout_s +
                  (e || n_exp > 1 ? tm.exposure_set_s : 0);
  const double ns = t.steps ? (double)t.steps : 1, nf = t.solver_frames ? t.solver_frames : 1;
  printf("bench-scan %s: %d x %d texels, %d cameras, d %d, %d steps x %d exposures, state %s, "
         "%.2f s wall\n",
         preset, rig.width, rig.height, rig.n_cam, d, (int)t.steps, n_exp,
         btfd_state_name(state), wall);
  const double frame_s = (t.solver_s - t.preview_s) / nf;
  const double prev_s = t.previews ? t.preview_solve_s / t.previews : 0;
  const double png_s = t.pngs ? (t.preview_s - t.preview_solve_s) / t.pngs : 0;
  const int every = (double)d * d * rig.width * rig.height * 3 <= (double)(1 << 30) ? 1 : 8;
  /* preview.png: at most one a second, so per step png_s / step_rig_s */
  const double ours = (t.merge_s + t.spool_s + t.record_s) / ns + frame_s + prev_s / every +
                      png_s * (step_rig_s < 1 ? 1 : 1 / step_rig_s);
  printf("  per step (means): sim rig %.1f ms | merge %.2f ms | spool %.2f ms | record %.2f ms "
         "| queue wait %.2f ms | solver %.2f ms per frame + %.1f ms per preview solve (%ld, "
         "one due every %d frames, %ld deferred by backlog) + %.1f ms per preview.png (%ld)\n",
         1e3 * t.rig_s / ns, 1e3 * t.merge_s / ns, 1e3 * t.spool_s / ns,
         1e3 * t.record_s / ns, 1e3 * t.queue_wait_s / ns, 1e3 * frame_s, 1e3 * prev_s,
         t.previews, every, t.previews_deferred, 1e3 * png_s, t.pngs);
  printf("  daemon work per step (previews amortised) %.1f ms = %.4f of the step's %.2f s "
         "hardware rig time; queue high-water %d of %d, overflows %ld\n",
         1e3 * ours, ours / step_rig_s, step_rig_s, st.queue_high, 8, st.queue_overflows);
  char cmd[400];
  snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
  if (system(cmd))
    fprintf(stderr, "could not remove %s\n", dir);
  btf_sched_free(&sc);
  btf_code_free(&code);
  btf_factor_free(&f);
  btf_kv_free(&kv);
  free(smp);
  btf_rig_free(&rig);
  return 0;
}
