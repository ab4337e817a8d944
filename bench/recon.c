/* bench/recon.c — reconstruction benchmarks (paper Eq. 6), two modes.
 *
 *   bench-recon latency [d n_tx n_cam frames]
 *     per-frame online update latency at `paper` size by default (d 1024,
 *     128^2 texels x 3 = 49152 columns, 11 cameras): median add_frame and
 *     predict times against their flop counts and the measured DGEMM/SGEMM
 *     rates, one preview solve, and the per-column weighted-Gram design
 *     measured on a column block and extrapolated.
 *   bench-recon ablation BASIS.exr HELDOUT.btf.d
 *     noise-free sparse samples of a held-out stored BTF against the
 *     weighted projection (the best the basis allows): codes
 *     BENCH_RECON_CODES (0 S-matrix, 1 single LED, K > 1 K-limited; default
 *     "0,1,5,20") x samples BENCH_RECON_SAMPLES (0 random distinct, 1
 *     btf_select FAST, 2 FAST on btf_select_relative_basis(U, 0.5)) x
 *     variants BENCH_RECON_VARS (0 plain Eq. 6 GCV, 1 relative, 2 the
 *     product, btf_recon_opts_product), at n_s = 4.3 d / n_cam
 *     (BENCH_RECON_ONLY_Q = 0, 1, 2 for 1.07, 2.15, 4.3). Table in recon.c.
 * Built by default, never run by meson test.
 *
 * Measured (latency, `paper` size, this 2-vCPU machine, one BLAS thread):
 *   per-frame update: 33 frames, amortised over frames 1-32 (4 flushes of
 *     8 frames); three runs at load ~0.3: add 21.4-21.5 ms (51 GFLOP/s),
 *     predict on every 8th column 3.5-3.6 ms: 25.0 / 25.0 / 25.1 ms per
 *     frame, target 50 ms met. The unbuffered DGEMM (k = 11, in the same
 *     process) took 28.4-29.3 ms: buffered / unbuffered 0.73-0.76. A flush
 *     of 88 rows takes ~170 ms.
 *   before the accumulator pre-faulted H at create, its first flush also
 *     paid the page faults of 403 MB of calloc'ed zero pages (1008 ms), and
 *     the old 15-frame window (one flush, that cold one) gave 76.8 ms per
 *     frame on the same machine; earlier sessions' 35-66 ms came from that
 *     window at varying load.
 *   per-column weighted Grams: 11.5 Mflop per column per frame at 41
 *     GFLOP/s -> 14 s per frame for 49152 columns and 206 GB of Grams: not
 *     viable; relative weights are applied at the final solve on kept
 *     frames (recon.c), texel block by block.
 *   preview solve: 6.7-7.0 s (103 Gflop), off the per-frame path.
 */
#include "patterns/patterns.h"
#include "solver/solver.h"

#include <cblas.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double now(void)
{
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}
static uint64_t rs = 88172645463325252ull;
static double urand(void)
{
  rs ^= rs << 13, rs ^= rs >> 7, rs ^= rs << 17;
  return (rs >> 11) * (1.0 / 9007199254740992.0);
}
static int cmpd(const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return x < y ? -1 : x > y;
}
static double median(double *v, int n)
{
  qsort(v, n, sizeof *v, cmpd);
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

static int latency(int d, int n_tx, int n_cam, int frames)
{
  printf("online latency: d %d, n_tx %d, %d rows per frame, %d frames\n", d, n_tx, n_cam,
         frames);
  float *sig = malloc(sizeof(float) * d);
  for (int k = 0; k < d; k++)
    sig[k] = (float)(1.0 / (1 + k));
  float *a = malloc(sizeof(float) * (size_t)n_cam * d);
  float *y = malloc(sizeof(float) * (size_t)n_cam * n_tx);
  btf_online_t *s;
  btf_error_t err;
  btf_online_opts_t oo;
  btf_online_opts_default(&oo);
  oo.predict_stride = 8;
  oo.flush_rows = 8 * n_cam; /* 8 frames per flush: the window below counts on it */
  if (btf_online_create(d, n_tx, sig, 1e-3, &oo, &s, &err)) {
    fprintf(stderr, "%s\n", err.msg);
    return 1;
  }
  double *ta = malloc(sizeof(double) * frames), *tp = malloc(sizeof(double) * frames);
  for (int f = 0; f < frames; f++) {
    for (size_t k = 0; k < (size_t)n_cam * d; k++)
      a[k] = (float)urand();
    for (size_t k = 0; k < (size_t)n_cam * n_tx; k++)
      y[k] = (float)(urand() + 0.01);
    double rel, t0 = now();
    btf_online_predict(s, a, n_cam, y, NULL, &rel, &err);
    double t1 = now();
    btf_online_add_frame(s, a, n_cam, y, NULL, &err);
    double t2 = now();
    tp[f] = t1 - t0, ta[f] = t2 - t1;
  }
  /* Amortised over whole flush cycles: the add of frame 8c folds frames
   * 8(c-1) .. 8c-1, so frames 1 .. 8m hold m flushes of 8 frames each (frame
   * 0 alone also sets the relative floor). Fewer than 9 frames: the mean of
   * what ran, flushes missing. */
  int m8 = (frames - 1) / 8, f0 = m8 ? 1 : 0, f1 = m8 ? 8 * m8 : frames - 1;
  double suma = 0, maxa = 0, maxn = 0;
  for (int f = f0; f <= f1; f++) {
    suma += ta[f];
    if (f % 8) maxn = ta[f] > maxn ? ta[f] : maxn;
    else maxa = ta[f] > maxa ? ta[f] : maxa;
  }
  double ma = suma / (f1 - f0 + 1), mp = median(tp, frames);
  double fl = 2.0 * d * n_cam * n_tx; /* each of the two GEMMs */
  /* reference GEMM rates at this shape */
  double *Kd = malloc(sizeof(double) * (size_t)n_cam * d);
  double *Yd = malloc(sizeof(double) * (size_t)n_cam * n_tx);
  double *Hd = calloc((size_t)d * n_tx, sizeof(double));
  for (size_t k = 0; k < (size_t)n_cam * d; k++)
    Kd[k] = urand();
  for (size_t k = 0; k < (size_t)n_cam * n_tx; k++)
    Yd[k] = urand();
  double td[5];
  for (int r = 0; r < 5; r++) {
    double t0 = now();
    cblas_dgemm(CblasRowMajor, CblasTrans, CblasNoTrans, d, n_tx, n_cam, 1.0, Kd, d, Yd,
                n_tx, 1.0, Hd, n_tx);
    td[r] = now() - t0;
  }
  double mg = median(td, 5);
  printf("  add_frame  mean %.1f ms (amortised over frames %d-%d, %d flushes; max %.1f ms "
         "at a flush of 8 frames = %d rows, %.1f ms between flushes): H += K^T Y is %.2f "
         "Gflop per frame -> %.1f GFLOP/s. Unbuffered, one DGEMM per frame (k = %d) takes "
         "%.1f ms (%.1f GFLOP/s): bound by streaming H, 2 x %.0f MB\n",
         1e3 * ma, f0, f1, m8, 1e3 * maxa, 8 * n_cam, 1e3 * maxn, fl * 1e-9, fl / ma * 1e-9,
         n_cam, 1e3 * mg, fl / mg * 1e-9, 8.0 * d * n_tx * 1e-6);
  printf("  predict    median %.1f ms on every 8th column (%.2f Gflop -> %.1f GFLOP/s "
         "SGEMM) + residual; all columns cost ~8x\n",
         1e3 * mp, fl / 8 * 1e-9, fl / 8 / mp * 1e-9);
  printf("  buffered / unbuffered add: %.2f\n", ma / mg);
  printf("  per frame (predict + add) %.1f ms, target 50 ms: %s\n", 1e3 * (ma + mp),
         ma + mp <= 0.05 ? "met" : "MISSED");
  double t0 = now();
  btf_online_preview(s, NULL, &err);
  double tpv = now() - t0;
  printf("  preview solve %.2f s (Cholesky of d x d + 2 triangular solves on d x n_tx: "
         "~%.2f Gflop), run every few frames, off the per-frame path\n",
         tpv, (d * (double)d * d / 3 + 2.0 * d * d * n_tx) * 1e-9);
  /* per-column weighted design: each frame adds w^2-weighted K^T K to every
   * column's Gram: n_cam d^2 n_tx flop (d^2 n_tx doubles of storage) */
  int nb = 64;
  double *Gb = calloc((size_t)d * d, sizeof(double));
  double *WK = malloc(sizeof(double) * (size_t)n_cam * d);
  t0 = now();
  for (int j = 0; j < nb; j++) {
    for (size_t k = 0; k < (size_t)n_cam * d; k++)
      WK[k] = Kd[k] * (1.0 + 1e-3 * j);
    cblas_dsyrk(CblasRowMajor, CblasUpper, CblasTrans, d, n_cam, 1.0, WK, d, 1.0, Gb, d);
  }
  double tcol = (now() - t0) / nb;
  printf("  per-column weighted Grams: %.2f ms per column per frame (%.1f GFLOP/s on "
         "d^2 n_cam = %.1f Mflop) -> %.1f s per frame for %d columns, and %.0f GB of "
         "Grams: not viable online; the daemon accumulates the shared G, H (above) and "
         "applies relative weights at the final solve (recon.c) on kept frames, or on "
         "texel blocks\n",
         1e3 * tcol, (double)d * d * n_cam / tcol * 1e-9, (double)d * d * n_cam * 1e-6,
         tcol * n_tx, n_tx, (double)d * (d + 1) / 2 * 8 * n_tx * 1e-9);
  btf_online_free(s);
  free(sig), free(a), free(y), free(ta), free(tp), free(Kd), free(Yd), free(Hd), free(Gb),
      free(WK);
  return 0;
}

/* ---- ablation ------------------------------------------------------------ */
typedef struct {
  const btf_factor_t *bs;
  const btf_data_t *B;
  int n_pat;
  uint8_t *P; /* n_pat x n_led */
} rigdata_t;

static void build_rows(const rigdata_t *R, const int *rot, const int *pat, int n_s, float *A,
                       float *Y)
{
  const btf_rig_t *rg = &R->B->rig;
  int d = R->bs->d, n_tx = R->B->n_tx, nl = rg->n_led;
  for (int s = 0; s < n_s; s++)
    for (int c = 0; c < rg->n_cam; c++) {
      float *a = A + (size_t)(s * rg->n_cam + c) * d;
      float *y = Y + (size_t)(s * rg->n_cam + c) * n_tx;
      memset(a, 0, sizeof(float) * d);
      memset(y, 0, sizeof(float) * n_tx);
      for (int l = 0; l < nl; l++) {
        if (!R->P[(size_t)pat[s] * nl + l])
          continue;
        int lv = btf_rig_lv(rg, rot[s], c, l);
        const float *u = R->bs->U + (size_t)lv * d;
        const float *b = R->B->m + (size_t)lv * n_tx;
        for (int k = 0; k < d; k++)
          a[k] += u[k];
        for (int j = 0; j < n_tx; j++)
          y[j] += b[j];
      }
    }
}

/* metrics of B^ = U V, and of max(B^, 0) (non-negative output) into mc;
 * neg_share: fraction of the squared relative error from entries B^ < 0 */
static btf_metrics_t g_clamped;
static double g_neg_share;
static void score(const rigdata_t *R, const float *V, btf_metrics_t *m)
{
  int n_lv = R->B->n_lv, d = R->bs->d, n_tx = R->B->n_tx;
  size_t N = (size_t)n_lv * n_tx;
  float *Bh = malloc(sizeof(float) * N);
  cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, n_lv, n_tx, d, 1.0f, R->bs->U, d,
              V, n_tx, 0.0f, Bh, n_tx);
  btf_metrics_compute(R->B->m, Bh, N, m);
  double eps = m->eps, tot = 0, neg = 0;
  for (size_t k = 0; k < N; k++) {
    double x = R->B->m[k], e = (Bh[k] - x) / (x > eps ? x : eps);
    tot += e * e;
    if (Bh[k] < 0)
      neg += e * e;
    if (Bh[k] < 0)
      Bh[k] = 0;
  }
  g_neg_share = tot > 0 ? neg / tot : 0;
  btf_metrics_compute(R->B->m, Bh, N, &g_clamped);
  free(Bh);
}

/* samples: 0 random distinct (seeded, the same for every variant), 1
 * btf_select FAST on U, 2 btf_select FAST on the relative basis
 * (btf_select_relative_basis, power 0.5) */
static int pick_samples(int mode, const btf_rig_t *rg, const btf_factor_t *bs,
                        const btf_code_t *code, int n_s, int q, btf_sample_t *out,
                        double *sel_s)
{
  btf_error_t err;
  *sel_s = 0;
  if (mode == 0) {
    rs = 1234567 + q;
    for (int s = 0; s < n_s; s++) {
    again:
      out[s].rot = (int)(urand() * rg->n_rot);
      out[s].pat = (int)(urand() * code->n_pat);
      for (int t = 0; t < s; t++)
        if (out[t].rot == out[s].rot && out[t].pat == out[s].pat)
          goto again;
    }
    return 0;
  }
  float *Ur = NULL;
  if (mode == 2) {
    Ur = malloc(sizeof(float) * (size_t)bs->n_lv * bs->d);
    if (!Ur || btf_select_relative_basis(bs->U, bs->n_lv, bs->d, 0.5, Ur, &err)) {
      fprintf(stderr, "relative basis: %s\n", Ur ? err.msg : "out of memory");
      free(Ur);
      return 1;
    }
  }
  btf_select_opts_t so;
  btf_select_opts_default(&so);
  so.method = BTF_SELECT_FAST;
  so.seed = 1;
  so.max_trials = 2000; /* a trial count, not a time limit: the same */
  so.time_limit_s = 120; /* samples on a loaded machine (safety limit only) */
  double t0 = now(), kap;
  int rc = btf_select(rg, Ur ? Ur : bs->U, bs->sigma, bs->d, code, n_s, &so, out, &kap, &err);
  *sel_s = now() - t0;
  if (rc)
    fprintf(stderr, "select: %s\n", err.msg);
  free(Ur);
  return rc;
}

static int ablation(const char *basis, const char *held)
{
  btf_error_t err;
  btf_factor_t bs;
  btf_data_t B;
  if (btf_factor_read(basis, &bs, &err) || btf_store_load(held, &B, &err)) {
    fprintf(stderr, "%s\n", err.msg);
    return 1;
  }
  const btf_rig_t *rg = &B.rig;
  int d = bs.d, n_tx = B.n_tx, nl = rg->n_led, nc = rg->n_cam;
  printf("ablation: basis %s (d %d), held-out %s (%d x %d)\n", basis, d, held, B.n_lv, n_tx);
  float *Vp = malloc(sizeof(float) * (size_t)d * n_tx);
  double t0 = now();
  btf_project_weighted(bs.U, B.n_lv, d, B.m, n_tx, 0, Vp, &err);
  rigdata_t R = {&bs, &B, 0, NULL};
  btf_metrics_t mp;
  score(&R, Vp, &mp);
  printf("weighted projection (%.0f s): mean_rel %.4f log_rmse %.4f rel_rmse %.4f median_rel "
         "%.4f; clamped at 0: mean_rel %.4f log_rmse %.4f\n",
         now() - t0, mp.mean_rel, mp.log_rmse, mp.rel_rmse, mp.median_rel, g_clamped.mean_rel,
         g_clamped.log_rmse);
  float *V = malloc(sizeof(float) * (size_t)d * n_tx);
  /* codes: 0 S-matrix (order 199 at 198 LEDs), 1 single LED, K > 1
   * K-limited circulant; BENCH_RECON_CODES="0,1,5,20" by default */
  const char *codes_env = getenv("BENCH_RECON_CODES");
  char codes_buf[128];
  snprintf(codes_buf, sizeof codes_buf, "%s", codes_env ? codes_env : "0,1,5,20");
  const char *modes_env = getenv("BENCH_RECON_SAMPLES"); /* e.g. "0,1,2" */
  const char *vars = getenv("BENCH_RECON_VARS");          /* e.g. "0,2" */
  const char *only = getenv("BENCH_RECON_ONLY_Q");        /* default: 2 (n_s 4.3 d/n_cam) */
  static const char *mode_name[3] = {"random", "FAST", "FAST-rel"};
  printf("\n| code | n_s | samples | variant | lambda | kappa | mean_rel | log_rmse | "
         "mean_rel/proj | log_rmse/proj | solve s | clamped mean_rel | neg share |\n"
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  for (char *tok = strtok(codes_buf, ","); tok; tok = strtok(NULL, ",")) {
    int K = atoi(tok);
    btf_code_t code;
    int crc = K == 0   ? btf_code_smatrix(nl, &code, &err)
              : K == 1 ? btf_code_identity(nl, &code, &err)
                       : btf_code_klimited(nl, K, 7, &code, &err);
    if (crc) {
      fprintf(stderr, "code %d: %s\n", K, err.msg);
      continue;
    }
    R.n_pat = code.n_pat;
    R.P = malloc((size_t)code.n_pat * nl);
    for (size_t k = 0; k < (size_t)code.n_pat * nl; k++)
      R.P[k] = code.P[k] > 0.5f;
    double ratios[3] = {1.07, 2.15, 4.3};
    for (int q = 0; q < 3; q++) {
      if (only ? atoi(only) != q : q != 2)
        continue;
      int n_s = (int)lround(ratios[q] * d / nc);
      btf_sample_t *smp = malloc(sizeof *smp * n_s);
      int *rot = malloc(sizeof(int) * n_s), *pat = malloc(sizeof(int) * n_s);
      int m = n_s * nc;
      float *A = malloc(sizeof(float) * (size_t)m * d);
      float *Y = malloc(sizeof(float) * (size_t)m * n_tx);
      for (int mode = 0; mode < 3; mode++) {
        char key[8], buf[128];
        snprintf(key, sizeof key, ",%d,", mode);
        snprintf(buf, sizeof buf, ",%s,", modes_env ? modes_env : "0,1,2");
        if (!strstr(buf, key))
          continue;
        double sel_s;
        if (pick_samples(mode, rg, &bs, &code, n_s, q, smp, &sel_s))
          continue;
        for (int s = 0; s < n_s; s++)
          rot[s] = smp[s].rot, pat[s] = smp[s].pat;
        build_rows(&R, rot, pat, n_s, A, Y);
        /* variants: 0 plain Eq. 6 (GCV), 1 relative (product lambda, no
         * non-negativity), 2 the product (btf_recon_opts_product) */
        for (int v = 0; v < 3; v++) {
          snprintf(key, sizeof key, ",%d,", v);
          snprintf(buf, sizeof buf, ",%s,", vars ? vars : "0,1,2");
          if (!strstr(buf, key))
            continue;
          static const char *vname[3] = {"plain Eq. 6, GCV", "relative", "product"};
          btf_recon_opts_t o;
          btf_recon_opts_product(&o, bs.U, B.n_lv, d, code.k_max > 1);
          o.rows_per_sample = nc;
          if (v == 0) {
            o.weighting = BTF_RECON_PLAIN;
            o.lambda = -1;
          }
          if (v < 2)
            o.nonneg_U = NULL, o.nonneg_n_lv = 0;
          btf_recon_info_t inf;
          double t1 = now();
          if (btf_recon_solve(A, m, d, Y, n_tx, NULL, bs.sigma, &o, V, &inf, &err)) {
            printf("| %s | %d | %s | %s: %s |\n", code.name, n_s, mode_name[mode], vname[v],
                   err.msg);
            continue;
          }
          double t = now() - t1;
          btf_metrics_t mt;
          score(&R, V, &mt);
          printf("| %s | %d | %s | %s | %.3g | %.3g | %.4g | %.4g | %.3g | %.3g | %.1f | %.4g "
                 "| %.3f |\n",
                 code.name, n_s, mode_name[mode], vname[v], inf.lambda, inf.kappa, mt.mean_rel,
                 mt.log_rmse, mt.mean_rel / mp.mean_rel, mt.log_rmse / mp.log_rmse, t,
                 g_clamped.mean_rel, g_neg_share);
          fflush(stdout);
        }
      }
      free(A), free(Y), free(rot), free(pat), free(smp);
    }
    free(R.P);
    btf_code_free(&code);
  }
  free(V), free(Vp);
  btf_factor_free(&bs);
  btf_data_free(&B);
  return 0;
}

int main(int argc, char **argv)
{
  if (argc >= 2 && !strcmp(argv[1], "latency")) {
    int d = argc > 2 ? atoi(argv[2]) : 1024, n = argc > 3 ? atoi(argv[3]) : 49152;
    int c = argc > 4 ? atoi(argv[4]) : 11, f = argc > 5 ? atoi(argv[5]) : 33;
    return latency(d, n, c, f);
  }
  if (argc == 4 && !strcmp(argv[1], "ablation"))
    return ablation(argv[2], argv[3]);
  fprintf(stderr, "usage: %s latency [d n_tx n_cam frames] | ablation BASIS HELDOUT\n",
          argv[0]);
  return 2;
}
