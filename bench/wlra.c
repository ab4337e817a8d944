/* bench/wlra.c — reference vs fast relative-L2 WLRA at the `small` size.
 *
 * Data: --btf NAME.btf.d (e.g. a leather from `btf synth`), or by default
 * synthetic HDR low-rank + noise of the small preset's shape (n_lv 26136,
 * n_tx 768, c 32): D = diag(10^(4(u-1/2))) P Q o (1 + 0.02 N), P, Q >= 0 of
 * rank 48, so c = 32 is an approximation (objective > 0) over four decades
 * of row brightness. Same data, same BLAS threads for both.
 *
 * Prints: SGEMM peak measured here (median of 5, square 2048 and the
 * solver's block shape), reference time for max_iter = 15 sweeps and its
 * objective R15, the time fast needs to reach R15 (median of repeats) and
 * the ratio; GFLOP/s of a fast sweep (its GEMM flops over its wall time,
 * median of sweeps) against the peak; peak RSS (getrusage) beside the
 * formula; and paper-scale arithmetic scaled from the measured sweep.
 * Every rate is given twice: by wall time and by this thread's CPU time
 * (peak and sweeps alike; a sweep's CPU time is that of a 30-sweep run
 * less a 0-sweep run). On a machine shared with other jobs the wall
 * figures move with the load between the peak reading and the sweeps;
 * the CPU-time ratio is the one to compare across runs.
 *   bench-wlra [--quick] [--ref-iters N] [--reps N] [--ntx N] [--threads N] [--btf NAME.btf.d]
 * BLAS threads default to 1 for both methods: the 2 vCPUs share one core's
 * vector units (ECOSYSTEM.md), and a second OpenBLAS thread only spins in
 * sched_yield around the many small calls (measured: 16% of the fast run).
 * --quick: one fast repeat and 5 reference sweeps (R5 instead of R15).
 * --ref-iters 0: no reference run (no time-to-R ratio), only the fast
 *   sweeps' GFLOP/s against the peak: for repeated rate measurements.
 */
#include "solver/solver.h"
#include "solver/wlra-private.h"

#include <cblas.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>

static uint64_t rs = 0x9e3779b97f4a7c15ULL;
static double u01(void)
{
  rs ^= rs >> 12;
  rs ^= rs << 25;
  rs ^= rs >> 27;
  return ((double)((rs * 0x2545f4914f6cdd1dULL) >> 11) + 0.5) * 0x1.0p-53;
}

static int cmpd(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}
static double median(double *x, int n)
{
  qsort(x, n, sizeof *x, cmpd);
  return n % 2 ? x[n / 2] : 0.5 * (x[n / 2 - 1] + x[n / 2]);
}

/* CPU time of this thread: on a machine shared with other jobs, wall time
 * also counts the time the scheduler gives them; CPU time does not (it
 * still feels their use of the shared caches and vector units). */
static double cpu_now_s(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* GFLOP/s of one SGEMM shape, median of reps, by wall time (returned) and
 * by CPU time (*cpu_gf). */
static double sgemm_gflops(int M, int N, int K, int reps, double *cpu_gf)
{
  float *A = btf_alloc(sizeof(float) * (size_t)M * K), *B = btf_alloc(sizeof(float) * (size_t)K * N);
  float *C = btf_alloc(sizeof(float) * (size_t)M * N);
  for (size_t i = 0; i < (size_t)M * K; i++) A[i] = (float)u01();
  for (size_t i = 0; i < (size_t)K * N; i++) B[i] = (float)u01();
  double t[16], tc[16];
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, M, N, K, 1, A, K, B, N, 0, C, N);
  for (int r = 0; r < reps; r++) {
    double t0 = btf_now_s(), c0 = cpu_now_s();
    cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, M, N, K, 1, A, K, B, N, 0, C, N);
    t[r] = btf_now_s() - t0;
    tc[r] = cpu_now_s() - c0;
  }
  btf_free(A);
  btf_free(B);
  btf_free(C);
  *cpu_gf = 2.0 * M * N * K / median(tc, reps) / 1e9;
  return 2.0 * M * N * K / median(t, reps) / 1e9;
}

typedef struct trace { int n; double t[256], obj[256]; } trace_t;
static void read_trace(FILE *f, trace_t *tr)
{
  char line[256];
  rewind(f);
  tr->n = 0;
  if (!fgets(line, sizeof line, f)) return;
  while (tr->n < 256 && fgets(line, sizeof line, f)) {
    int it;
    if (sscanf(line, "%d,%lf,%lf", &it, &tr->t[tr->n], &tr->obj[tr->n]) == 3) tr->n++;
  }
}

/* The default data: HDR low rank plus 2% noise, D = diag(10^(4(u-1/2))) P Q,
 * P, Q >= 0 of rank r. */
static float *synth_data(int m, int n, int r)
{
  float *P = btf_alloc(sizeof(float) * (size_t)m * r), *Q = btf_alloc(sizeof(float) * (size_t)r * n);
  float *D = btf_alloc(sizeof(float) * (size_t)m * n);
  for (size_t i = 0; i < (size_t)m * r; i++) P[i] = (float)u01();
  for (size_t i = 0; i < (size_t)r * n; i++) Q[i] = (float)(u01() * u01() * u01());
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, m, n, r, 1, P, r, Q, n, 0, D, n);
  for (int i = 0; i < m; i++) {
    float s = (float)pow(10.0, 4.0 * (u01() - 0.5));
    for (int j = 0; j < n; j++) {
      double e = 1 + 0.02 * sqrt(-2 * log(u01())) * cos(6.283185307179586 * u01());
      D[(size_t)i * n + j] *= s * (float)e;
    }
  }
  btf_free(P);
  btf_free(Q);
  return D;
}

int main(int argc, char **argv)
{
  int m = 26136, n = 768, c = 32, r = 48, ref_iters = 15, reps = 3, quick = 0, threads = 1;
  const char *btf_dir = NULL;
  for (int i = 1; i < argc; i++) {
    if (!strcmp(argv[i], "--quick")) { quick = 1; ref_iters = 5; reps = 1; }
    else if (!strcmp(argv[i], "--ref-iters") && i + 1 < argc) ref_iters = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--reps") && i + 1 < argc) reps = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--ntx") && i + 1 < argc) n = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--threads") && i + 1 < argc) threads = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--btf") && i + 1 < argc) btf_dir = argv[++i];
    else { fprintf(stderr, "usage: %s [--quick] [--ref-iters N] [--reps N] [--ntx N] [--threads N] [--btf NAME.btf.d]\n", argv[0]); return 2; }
  }
  if (threads > 0)
    openblas_set_num_threads(threads);
  if (reps < 1) reps = 1;
  if (reps > 15) reps = 15;
  const size_t p = btf_wlra__p(c);
  printf("bench-wlra: n_lv %d, n_tx %d, c %d (p = %zu), data rank %d, BLAS threads %d%s\n",
         m, n, c, p, r, openblas_get_num_threads(), quick ? " (quick)" : "");
  /* btf_alloc advises its buffers of 2 MB and more for huge pages; the
   * sweep rate depends on whether the kernel honours that (solver header). */
  {
    char thp[128] = "unknown (no /sys/kernel/mm/transparent_hugepage)";
    FILE *f = fopen("/sys/kernel/mm/transparent_hugepage/enabled", "r");
    if (f) {
      if (!fgets(thp, sizeof thp, f))
        snprintf(thp, sizeof thp, "unreadable");
      thp[strcspn(thp, "\n")] = 0;
      fclose(f);
    }
    printf("transparent huge pages: %s (btf_alloc advises buffers >= 2 MB; \"never\" slows a "
           "sweep by ~15%%)\n", thp);
  }

  double cpk_sq, cpk_blk;
  double pk_sq = sgemm_gflops(2048, 2048, 2048, 5, &cpk_sq);
  double pk_blk = sgemm_gflops(512, (int)p, 1024, 5, &cpk_blk);
  double peak = pk_sq > pk_blk ? pk_sq : pk_blk; /* lowered to the adjacent reading below */
  double cpeak = cpk_sq > cpk_blk ? cpk_sq : cpk_blk;
  printf("SGEMM peak here: %.1f GFLOP/s (2048^3), %.1f GFLOP/s (512 x %zu x 1024, solver block); "
         "by CPU time %.1f, %.1f\n",
         pk_sq, pk_blk, p, cpk_sq, cpk_blk);

  /* Data: a stored BTF (e.g. a synthetic leather from `btf synth`), or the
   * synthetic low-rank HDR matrix. */
  float *D = NULL;
  btf_data_t stored = {0};
  if (btf_dir) {
    btf_error_t e = {0};
    if (btf_store_load(btf_dir, &stored, &e)) {
      fprintf(stderr, "bench-wlra: %s\n", e.msg);
      return 1;
    }
    m = stored.n_lv;
    n = stored.n_tx;
    D = stored.m;
    printf("data: %s (%d x %d)\n", btf_dir, m, n);
  } else {
    D = synth_data(m, n, r);
  }
  float dmin = INFINITY, dmax = 0;
  for (size_t k = 0; k < (size_t)m * n; k++) {
    if (D[k] < dmin) dmin = D[k];
    if (D[k] > dmax) dmax = D[k];
  }
  printf("data dynamic range %.3g\n", dmax / dmin);

  btf_error_t err;
  btf_wlra_opts_t o;
  btf_wlra_opts_default(&o);
  o.rank = c;
  o.seed = 1;

  /* Reference (--ref-iters 0: skipped, for the GFLOP/s figures alone). */
  double R = -INFINITY, t_ref = 0, cpu_ref = 0;
  btf_wlra_result_t res = {0};
  if (ref_iters > 0) {
    o.method = BTF_WLRA_REFERENCE;
    o.max_iter = ref_iters;
    o.trace_csv = tmpfile();
    memset(&res, 0, sizeof res);
    double c0 = cpu_now_s();
    if (btf_wlra(D, m, n, &o, &res, &err)) {
      fprintf(stderr, "reference: %s\n", err.msg);
      return 1;
    }
    cpu_ref = cpu_now_s() - c0;
    trace_t tref;
    read_trace(o.trace_csv, &tref);
    fclose(o.trace_csv);
    R = res.objective;
    t_ref = tref.t[tref.n - 1];
    printf("reference: %d sweeps in %.2f s (%.2f s/sweep), R%d = %.6f (iter 0: %.4f)\n", res.iters,
           t_ref, t_ref / res.iters, ref_iters, R, tref.obj[0]);
    btf_wlra_result_free(&res);
  }

  /* The machine is shared: measure the peak again next to the fast runs
   * and compare each sweep with the peak of its own moment. */
  double cpk_now, pk_now = sgemm_gflops(512, (int)p, 1024, 5, &cpk_now);
  printf("SGEMM (solver block) before the fast runs: %.1f GFLOP/s (by CPU time %.1f)\n", pk_now,
         cpk_now);
  if (pk_now < peak) peak = pk_now;
  if (cpk_now < cpeak) cpeak = cpk_now;

  /* Fast: time to reach R, repeated. */
  double t_reach[16], sweep_s[256 * 16], obj_end[16], sweep_cpu[16], init_cpu[16];
  int nsw = 0, reached_all = 1, it_reach = 0;
  double *Ubest = NULL;
  o.method = BTF_WLRA_FAST;
  o.max_iter = 30;
  o.tol_rel = 0;
  for (int k = 0; k < reps; k++) {
    /* CPU time per sweep: a 30-sweep run minus a 0-sweep run (same
     * initialisation, objective and output). */
    o.max_iter = 0;
    o.trace_csv = NULL;
    memset(&res, 0, sizeof res);
    double c0 = cpu_now_s();
    if (btf_wlra(D, m, n, &o, &res, &err)) {
      fprintf(stderr, "fast: %s\n", err.msg);
      return 1;
    }
    double cpu_init = cpu_now_s() - c0;
    init_cpu[k] = cpu_init;
    btf_wlra_result_free(&res);
    o.max_iter = 30;
    o.trace_csv = tmpfile();
    memset(&res, 0, sizeof res);
    c0 = cpu_now_s();
    if (btf_wlra(D, m, n, &o, &res, &err)) {
      fprintf(stderr, "fast: %s\n", err.msg);
      return 1;
    }
    sweep_cpu[k] = (cpu_now_s() - c0 - cpu_init) / (res.iters > 0 ? res.iters : 1);
    trace_t tf;
    read_trace(o.trace_csv, &tf);
    fclose(o.trace_csv);
    t_reach[k] = INFINITY;
    for (int i = 0; i < tf.n; i++)
      if (tf.obj[i] <= R) { t_reach[k] = tf.t[i]; it_reach = i; break; }
    if (!isfinite(t_reach[k])) reached_all = 0;
    for (int i = 2; i < tf.n; i++) sweep_s[nsw++] = tf.t[i] - tf.t[i - 1];
    obj_end[k] = res.objective;
    if (k == 0) {
      Ubest = malloc(sizeof(double) * (size_t)m * c);
      for (size_t q = 0; q < (size_t)m * c; q++) Ubest[q] = res.U[q];
    }
    if (k == 0)
      printf("fast trace (run 1): init %.2f s obj %.6f; sweep 1 %.6f; sweep 3 %.6f; sweep %d %.6f\n",
             tf.t[0], tf.obj[0], tf.obj[1], tf.obj[tf.n > 3 ? 3 : tf.n - 1], tf.n - 1,
             tf.obj[tf.n - 1]);
    btf_wlra_result_free(&res);
  }
  double tr_med = median(t_reach, reps), sw_med = median(sweep_s, nsw);
  if (ref_iters > 0) {
    printf("fast: reaches R%d in %.3f s (median of %d; at sweep %d)%s; after 30 sweeps %.6f\n",
           ref_iters, tr_med, reps, it_reach, reached_all ? "" : " [NOT REACHED in some runs]",
           median(obj_end, reps));
    printf("RATIO time-to-R%d reference / fast: %.1fx (target >= 10x)\n", ref_iters,
           t_ref / tr_med);
    /* By CPU time: fast to R = its initialisation + it_reach sweeps. */
    double cpu_fast = median(init_cpu, reps) + it_reach * median(sweep_cpu, reps);
    printf("RATIO by CPU time: reference %.2f s / fast %.3f s = %.1fx\n", cpu_ref, cpu_fast,
           cpu_ref / cpu_fast);
  } else {
    printf("fast: after 30 sweeps %.6f (median of %d); reference skipped (--ref-iters 0)\n",
           median(obj_end, reps), reps);
  }

  /* One sweep's kernels alone, for the GEMM rate (flops counted inside). */
  {
    btf_wlra__prob_t Pb = {D, m, n, (size_t)n, 1.0, 1e-3, NULL};
    double med = btf_wlra__median(D, (size_t)m * n);
    Pb.inv_scale = 1.0 / med;
    double *U = malloc(sizeof(double) * (size_t)m * c), *V = malloc(sizeof(double) * (size_t)c * n);
    /* Start as the solver does after rebalancing: orthonormal U (the fast
     * result's), then V rows normalised (they are orthogonal). */
    for (size_t k = 0; k < (size_t)m * c; k++) U[k] = Ubest[k];
    double tv[8], tu[8], tvc[8], tuc[8];
    btf_wlra__stats_t st = {0};
    int nrep = quick ? 1 : 3;
    for (int k = 0; k < nrep; k++) {
      double t0 = btf_now_s(), c0 = cpu_now_s();
      btf_wlra__vstep(&Pb, c, U, V, 0, n, &st);
      tv[k] = btf_now_s() - t0;
      tvc[k] = cpu_now_s() - c0;
      for (int a = 0; a < c; a++) {
        double nn = 0;
        for (int j = 0; j < n; j++) nn += V[(size_t)a * n + j] * V[(size_t)a * n + j];
        for (int j = 0; j < n; j++) V[(size_t)a * n + j] /= sqrt(nn) > 0 ? sqrt(nn) : 1;
      }
      t0 = btf_now_s();
      c0 = cpu_now_s();
      btf_wlra__ustep(&Pb, c, V, U, 0, m, &st);
      tu[k] = btf_now_s() - t0;
      tuc[k] = cpu_now_s() - c0;
      for (size_t q = 0; q < (size_t)m * c; q++) U[q] = Ubest[q];
    }
    double fl_half = 2.0 * m * n * (double)(p + c);
    double v_s = median(tv, nrep), u_s = median(tu, nrep);
    double gf_sweep = 2 * fl_half / sw_med / 1e9;
    printf("fast sweep: %.3f s median (V-step %.3f s, U-step %.3f s alone); GEMM flops %.3g per sweep\n",
           sw_med, v_s, u_s, 2 * fl_half);
    printf("GFLOP/s per fast sweep: %.1f = %.0f%% of SGEMM peak %.1f (kernels alone: V %.0f%%, U %.0f%%; target >= 50%%)\n",
           gf_sweep, 100 * gf_sweep / peak, peak, 100 * fl_half / v_s / 1e9 / peak,
           100 * fl_half / u_s / 1e9 / peak);
    double swc = median(sweep_cpu, reps), gfc = 2 * fl_half / swc / 1e9;
    double vc = median(tvc, nrep), uc = median(tuc, nrep);
    printf("by CPU time: fast sweep %.3f s (median of %d), V-step %.3f s, U-step %.3f s alone\n",
           swc, reps, vc, uc);
    printf("CPU-TIME GFLOP/s per fast sweep: %.1f = %.0f%% of SGEMM peak %.1f (kernels alone: V %.0f%%, "
           "U %.0f%%; target >= 50%%)\n",
           gfc, 100 * gfc / cpeak, cpeak, 100 * fl_half / vc / 1e9 / cpeak,
           100 * fl_half / uc / 1e9 / cpeak);
    printf("small systems %ld, rebuilt in float64 %ld (%.2f%%), ridge %ld\n", st.n_solve, st.n_refine64,
           100.0 * st.n_refine64 / (st.n_solve ? st.n_solve : 1), st.n_ridge);
    free(U);
    free(V);
    free(Ubest);

    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    /* Formula (bytes) for the fast path beside D: */
    double kr_v = ((size_t)m * p <= ((size_t)1 << 26) ? m : 1024) * (double)p * 4;
    double kr_u = ((size_t)n * p <= ((size_t)1 << 26) ? n : 1024) * (double)p * 4;
    double work = fmax(kr_v + 512.0 * p * 4, kr_u + 512.0 * p * 4) + 12.0 * (m + n) * c +
                  8.0 * 1024 * 1024 * 2 + 8.0 * (double)(m > n ? m : n) * c;
    printf("memory: peak RSS %.0f MB; D %.0f MB; fast working set (formula) %.0f MB\n",
           ru.ru_maxrss / 1024.0, 4.0 * m * n / 1e6, work / 1e6);

    /* Paper scale. */
    double M = 26136, N = 49152, C = 256, Pp = C * (C + 1) / 2;
    double fl_paper = 4 * M * N * (Pp + C);
    double rate = gf_sweep * 1e9;
    double work_p = (1024 + 512) * Pp * 4 + 12 * (M + N) * C + 8 * N * C;
    printf("paper (26136 x 49152, c 256): %.3g flop per sweep = %.1fx small's %.3g; "
           "at the measured %.0f GFLOP/s: %.0f s (%.1f min) per sweep, 15 sweeps %.1f h\n",
           fl_paper, fl_paper / (2 * fl_half), 2 * fl_half, gf_sweep, fl_paper / rate,
           fl_paper / rate / 60, 15 * fl_paper / rate / 3600);
    printf("paper memory: D %.2f GB + working set %.2f GB (KR block 1024 x p, Gram 512 x p, U/V)\n",
           4 * M * N / 1e9, work_p / 1e9);
  }
  btf_free(D);
  return 0;
}
