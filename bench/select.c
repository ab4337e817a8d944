/* bench/select.c — fast selection (block D-optimal greedy + exchange)
 * against the paper's random exchange, both given the same wall time.
 *
 * Setup: rig `small` (198 LEDs x 11 cams x 12 rots), code QR-199 with one
 * column dropped (2388 candidates), a basis of d = 128 columns: a random
 * orthonormal U (Householder QR of a Gaussian matrix) with sigma decaying
 * over three decades, or a factorised-BTF EXR given with --basis (read by
 * btf_factor_read; its own rig and d are used). n_s at the ratios
 * n_s * n_cam / d ≈ 1.07, 2.15, 4.3. Each method runs with time_limit_s =
 * --time (default 5 s) and otherwise default options (so the exchange may
 * stop earlier on max_stall, "converged"); medians over --seeds seeds
 * (default 3). κ is κ_λ with the automatic λ (patterns.h), the same for both.
 *   bench-select [--time S] [--seeds N] [--basis PATH] [--threads N]
 * Prints per n_s: median κ of the exchange's random start, median κ and
 * wall time of each method, the fast method's
 * κ after its greedy phase and the greedy time, and κ_exchange / κ_fast.
 */
#include "patterns/patterns.h"

#include <cblas.h>
#include <lapacke.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

void openblas_set_num_threads(int);

static uint64_t rs = 0x9e3779b97f4a7c15ULL;
static double u01(void)
{
  rs ^= rs << 13;
  rs ^= rs >> 7;
  rs ^= rs << 17;
  return ((rs >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}
static double gauss(void) { return sqrt(-2 * log(u01())) * cos(2 * M_PI * u01()); }

static int cmpd(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}
static double median(double *v, int n)
{
  qsort(v, n, sizeof(double), cmpd);
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

int main(int argc, char **argv)
{
  double tlim = 5;
  int seeds = 3, threads = 1;
  const char *basis = NULL;
  for (int i = 1; i < argc; i++) {
    if (!strcmp(argv[i], "--time") && i + 1 < argc)
      tlim = atof(argv[++i]);
    else if (!strcmp(argv[i], "--seeds") && i + 1 < argc)
      seeds = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--basis") && i + 1 < argc)
      basis = argv[++i];
    else if (!strcmp(argv[i], "--threads") && i + 1 < argc)
      threads = atoi(argv[++i]);
    else {
      fprintf(stderr, "usage: bench-select [--time S] [--seeds N] [--basis PATH] [--threads N]\n");
      return 2;
    }
  }
  if (seeds < 1 || seeds > 64 || !(tlim > 0)) {
    fprintf(stderr, "bench-select: --seeds 1..64 and --time > 0\n");
    return 2;
  }
  openblas_set_num_threads(threads);
  btf_error_t e;
  btf_rig_t rig = {0};
  float *U = NULL, *sigma = NULL;
  int d = 128;
  btf_factor_t f = {0};
  if (basis) {
    if (btf_factor_read(basis, &f, &e)) {
      fprintf(stderr, "bench-select: %s\n", e.msg);
      return 1;
    }
    btf_rig_copy(&rig, &f.rig);
    U = f.U;
    sigma = f.sigma;
    d = f.d;
  } else {
    if (btf_rig_preset(&rig, "small", &e)) {
      fprintf(stderr, "bench-select: %s\n", e.msg);
      return 1;
    }
    int n = btf_rig_n_lv(&rig);
    double *a = malloc(sizeof(double) * (size_t)n * d), *tau = malloc(sizeof(double) * d);
    for (size_t i = 0; i < (size_t)n * d; i++)
      a[i] = gauss();
    LAPACKE_dgeqrf(LAPACK_ROW_MAJOR, n, d, a, d, tau);
    LAPACKE_dorgqr(LAPACK_ROW_MAJOR, n, d, d, a, d, tau);
    U = malloc(sizeof(float) * (size_t)n * d);
    sigma = malloc(sizeof(float) * d);
    for (size_t i = 0; i < (size_t)n * d; i++)
      U[i] = (float)a[i];
    for (int k = 0; k < d; k++)
      sigma[k] = (float)pow(10.0, -3.0 * k / d);
    free(a), free(tau);
  }
  btf_code_t code;
  if (btf_code_smatrix(rig.n_led, &code, &e)) {
    fprintf(stderr, "bench-select: %s\n", e.msg);
    return 1;
  }
  printf("bench-select: rig %s (%d LEDs x %d cams x %d rots), d %d, code %s (%d candidates), "
         "basis %s, time %.1f s per run, %d seeds, %d BLAS thread(s)\n",
         rig.name, rig.n_led, rig.n_cam, rig.n_rot, d, code.name, rig.n_rot * code.n_pat,
         basis ? basis : "random orthonormal, sigma 1..1e-3", tlim, seeds, threads);
  printf("%5s %7s | %10s %10s %7s %7s | %10s %7s %10s %7s | %9s\n", "n_s", "rows/d", "start κ",
         "exch κ", "t_s", "trials", "fast κ", "t_s", "greedy κ", "t_gr_s", "exch/fast");
  const double ratios[] = {1.07, 2.15, 4.3};
  int max_cand = rig.n_rot * code.n_pat;
  for (int ri = 0; ri < 3; ri++) {
    int ns = (int)lround(ratios[ri] * d / rig.n_cam);
    if (ns < 1)
      ns = 1;
    if (ns > max_cand)
      ns = max_cand;
    double ke[64], te[64], tr[64], k0[64], kf[64], tf[64], kg[64], tg[64], rat[64];
    btf_sample_t *out = malloc(sizeof(btf_sample_t) * ns);
    for (int s = 0; s < seeds; s++) {
      for (int m = 0; m < 2; m++) {
        btf_select_opts_t o;
        btf_select_stats_t st;
        btf_select_opts_default(&o);
        o.method = m ? BTF_SELECT_FAST : BTF_SELECT_EXCHANGE;
        o.seed = 1000 + s;
        o.time_limit_s = tlim;
        o.stats = &st;
        double kap;
        if (btf_select(&rig, U, sigma, d, &code, ns, &o, out, &kap, &e)) {
          fprintf(stderr, "bench-select: %s\n", e.msg);
          return 1;
        }
        if (m) {
          kf[s] = kap, tf[s] = st.time_s, kg[s] = st.kappa_greedy, tg[s] = st.time_greedy_s;
        } else {
          ke[s] = kap, te[s] = st.time_s, tr[s] = st.trials, k0[s] = st.kappa_greedy;
        }
      }
      rat[s] = ke[s] / kf[s];
    }
    printf("%5d %7.2f | %10.4g %10.4g %7.2f %7.0f | %10.4g %7.2f %10.4g %7.2f | %9.3g\n", ns,
           (double)ns * rig.n_cam / d, median(k0, seeds), median(ke, seeds), median(te, seeds), median(tr, seeds),
           median(kf, seeds), median(tf, seeds), median(kg, seeds), median(tg, seeds),
           median(rat, seeds));
    fflush(stdout);
    free(out);
  }
  btf_code_free(&code);
  if (basis)
    btf_factor_free(&f);
  else
    free(U), free(sigma);
  btf_rig_free(&rig);
  return 0;
}
