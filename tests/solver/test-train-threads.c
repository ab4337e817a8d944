/* test-train-threads.c — basis training gives the same bits under every
 * OpenBLAS thread count (issue 18: btfd retrained its default basis under
 * another OPENBLAS_NUM_THREADS, the basis got another fingerprint, and
 * every default scan then failed its basis_fingerprint check).
 *
 * Each input set is trained under 1, 2 and 3 BLAS threads and every output
 * is compared with memcmp against the 1-thread run:
 *  - btfd's default-basis pipeline (daemon/defaults.c, train and train_log)
 *    on three `tiny` sim leathers: FAST WLRA per leather, btf_basis_merge,
 *    the schedule's btf_sched_basis_fingerprint, btf_logbasis_train; and a
 *    REFERENCE WLRA of the first leather;
 *  - two synthetic HDR low-rank matrices of 4000 x 240 at c = 32, large
 *    enough that OpenBLAS threads its GEMV/QR/eigensolver calls (below a
 *    size threshold it runs a call on one thread whatever the setting, so
 *    the `tiny` leathers alone would not reach those paths).
 * The product's one training (solver/train.h btf_train_basis, as btfd's
 * defaults call it) must give the sequence's merged basis bit for bit under
 * every thread count, so what is compared here is what btfd runs.
 * Exit 77 (skip) if OpenBLAS does not take a second thread. */
#include "check.h"
#include "patterns/patterns.h"
#include "sim/sim.h"
#include "solver/solver.h"
#include "solver/train.h"

#include <cblas.h>
#include <stdlib.h>
#include <string.h>

static uint64_t rng = 0x2545f4914f6cdd1dull;
#include "rng.h"

enum { N_MAT = 3, N_SYN = 2, N_RUNS = 3 };
static const int threads[N_RUNS] = {1, 2, 3};

typedef struct {
  int n_lv, d;
  float *U, *s;
} basis_t;

typedef struct {
  basis_t fast[N_MAT], ref, merged, log;
  uint64_t fp;
} run_t;

static void keep(basis_t *b, int n_lv, int d, const float *U, const float *s)
{
  b->n_lv = n_lv;
  b->d = d;
  b->U = malloc(sizeof(float) * (size_t)n_lv * d);
  b->s = malloc(sizeof(float) * d);
  memcpy(b->U, U, sizeof(float) * (size_t)n_lv * d);
  memcpy(b->s, s, sizeof(float) * d);
}

static void drop(basis_t *b)
{
  free(b->U);
  free(b->s);
  memset(b, 0, sizeof *b);
}

/* memcmp of n floats; on a difference says how many, where and by how much. */
static void same_bits(const char *what, int t, const float *a, const float *b, size_t n)
{
  size_t nd = 0, first = 0;
  double mx = 0;
  for (size_t i = 0; i < n; i++)
    if (memcmp(a + i, b + i, sizeof *a)) {
      if (!nd++) first = i;
      double d = fabs((double)a[i] - b[i]);
      if (d > mx) mx = d;
    }
  CHECK_MSG(nd == 0,
            "%s under %d BLAS threads: %zu of %zu entries differ from 1 thread (first %zu: "
            "%.9g vs %.9g; max |diff| %.3g)",
            what, t, nd, n, first, nd ? (double)b[first] : 0.0, nd ? (double)a[first] : 0.0, mx);
}

static void same_basis(const char *what, int t, const basis_t *a, const basis_t *b)
{
  char nm[96];
  CHECK_MSG(a->n_lv == b->n_lv && a->d == b->d, "%s under %d threads: %d x %d vs %d x %d", what,
            t, b->n_lv, b->d, a->n_lv, a->d);
  if (a->n_lv != b->n_lv || a->d != b->d) return;
  snprintf(nm, sizeof nm, "%s U", what);
  same_bits(nm, t, a->U, b->U, (size_t)a->n_lv * a->d);
  snprintf(nm, sizeof nm, "%s sigma", what);
  same_bits(nm, t, a->s, b->s, (size_t)a->d);
}

/* btf_wlra of D (n_lv x n_tx) by method at rank c, seed 1, iters sweeps. */
static int fit(const float *D, int n_lv, int n_tx, int method, int c, int iters,
               btf_wlra_result_t *r, btf_error_t *err)
{
  btf_wlra_opts_t o;
  btf_wlra_opts_default(&o);
  o.method = method;
  o.rank = c;
  o.seed = 1;
  o.max_iter = iters;
  return btf_wlra(D, n_lv, n_tx, &o, r, err);
}

/* The default-basis sequence of daemon/defaults.c on n materials D[m]
 * (n_lv x n_tx each): FAST WLRA of rank c (seed 1, iters sweeps), merge to
 * d, fingerprint, log basis of d; REFERENCE WLRA (ref_iters sweeps) of D[0]. */
static int train(int n, const float *const *D, int n_lv, int n_tx, int c, int d, int iters,
                 int ref_iters, run_t *out)
{
  btf_error_t err;
  memset(out, 0, sizeof *out);
  const float *U[N_MAT], *S[N_MAT];
  int cs[N_MAT];
  btf_wlra_result_t r[N_MAT];
  int rc = 0, k = 0;
  for (; k < n && !rc; k++) {
    if ((rc = fit(D[k], n_lv, n_tx, BTF_WLRA_FAST, c, iters, &r[k], &err))) break;
    keep(&out->fast[k], n_lv, r[k].c, r[k].U, r[k].sigma);
    U[k] = r[k].U;
    S[k] = r[k].sigma;
    cs[k] = r[k].c;
  }
  float *Um = malloc(sizeof(float) * (size_t)n_lv * d), *sm = malloc(sizeof(float) * d);
  if (!rc) rc = btf_basis_merge(n, U, S, cs, n_lv, d, Um, sm, &err);
  if (!rc) {
    keep(&out->merged, n_lv, d, Um, sm);
    out->fp = btf_sched_basis_fingerprint(Um, n_lv, d, sm);
  }
  btf_logbasis_t lb;
  if (!rc && !(rc = btf_logbasis_train(n, D, n_lv, n_tx, d, &lb, &err))) {
    keep(&out->log, n_lv, lb.d, lb.U, lb.sigma);
    btf_logbasis_free(&lb);
  }
  btf_wlra_result_t rr;
  if (!rc && !(rc = fit(D[0], n_lv, n_tx, BTF_WLRA_REFERENCE, c, ref_iters, &rr, &err))) {
    keep(&out->ref, n_lv, rr.c, rr.U, rr.sigma);
    btf_wlra_result_free(&rr);
  }
  for (int i = 0; i < k; i++) btf_wlra_result_free(&r[i]);
  free(Um);
  free(sm);
  if (rc) fprintf(stderr, "training failed: %s\n", err.msg);
  return rc;
}

static void compare(const char *set, int n, const run_t *r0, const run_t *r, int t)
{
  char nm[64];
  for (int m = 0; m < n; m++) {
    snprintf(nm, sizeof nm, "%s material %d FAST", set, m);
    same_basis(nm, t, &r0->fast[m], &r->fast[m]);
  }
  snprintf(nm, sizeof nm, "%s merged", set);
  same_basis(nm, t, &r0->merged, &r->merged);
  CHECK_MSG(r->fp == r0->fp, "%s basis fingerprint under %d threads %016llx, under 1 %016llx",
            set, t, (unsigned long long)r->fp, (unsigned long long)r0->fp);
  snprintf(nm, sizeof nm, "%s log basis", set);
  same_basis(nm, t, &r0->log, &r->log);
  snprintf(nm, sizeof nm, "%s REFERENCE", set);
  same_basis(nm, t, &r0->ref, &r->ref);
}

static void drop_run(run_t *r)
{
  for (int m = 0; m < N_MAT; m++) drop(&r->fast[m]);
  drop(&r->ref);
  drop(&r->merged);
  drop(&r->log);
}

/* Each pipeline under every thread count, compared with the first. */
static void run_set(const char *set, int n, const float *const *D, int n_lv, int n_tx, int c,
                    int d, int iters, int ref_iters)
{
  run_t r[N_RUNS];
  for (int t = 0; t < N_RUNS; t++) {
    openblas_set_num_threads(threads[t]);
    CHECK(train(n, D, n_lv, n_tx, c, d, iters, ref_iters, &r[t]) == 0);
    if (t) compare(set, n, &r[0], &r[t], threads[t]);
  }
  for (int t = 0; t < N_RUNS; t++) drop_run(&r[t]);
}

/* HDR low-rank data: rows spanning 4 decades, rank 24 nonnegative factors,
 * 2% multiplicative noise; all entries > 0. */
static float *synthetic(int n_lv, int n_tx)
{
  enum { R = 24 };
  float *D = malloc(sizeof(float) * (size_t)n_lv * n_tx);
  double *P = malloc(sizeof(double) * (size_t)n_lv * R), *Q = malloc(sizeof(double) * R * n_tx);
  for (int i = 0; i < n_lv * R; i++) P[i] = urand();
  for (int i = 0; i < R * n_tx; i++) Q[i] = urand();
  for (int i = 0; i < n_lv; i++) {
    double row = pow(10.0, 4 * (urand() - 0.5));
    for (int j = 0; j < n_tx; j++) {
      double s = 0;
      for (int k = 0; k < R; k++) s += P[i * R + k] * Q[k * n_tx + j];
      D[(size_t)i * n_tx + j] = (float)(row * s * (1 + 0.02 * nrand()));
    }
  }
  free(P);
  free(Q);
  return D;
}

static btf_rig_t *g_rig;

static int render_leather(void *user, int m, btf_data_t *b, char *name, btf_error_t *err)
{
  (void)user;
  int rc = btf_sim_render(g_rig, "leather", btf_sim_sample_seed("leather", 1, m), b, err);
  if (!rc) snprintf(name, BTF_NAME_MAX, "%s", b->name);
  return rc;
}

/* btf_train_basis with btfd's defaults' options against the sequence's
 * merged basis (under 1 thread), under every thread count. */
static void product_set(btf_rig_t *rig, const float *const *D, int c, int d)
{
  const int n_lv = btf_rig_n_lv(rig), n_tx = btf_rig_n_tx(rig);
  run_t ref;
  openblas_set_num_threads(1);
  CHECK(train(N_MAT, D, n_lv, n_tx, c, d, 15, 2, &ref) == 0);
  g_rig = rig;
  for (int t = 0; t < N_RUNS; t++) {
    openblas_set_num_threads(threads[t]);
    btf_train_opts_t to;
    btf_train_opts_product(&to);
    to.wlra.rank = c;
    to.wlra.seed = 1;
    to.wlra.max_iter = 15;
    to.dims = d;
    btf_factor_t f;
    btf_error_t err = {0};
    int rc = btf_train_basis(N_MAT, render_leather, NULL, &to, &f, NULL, &err);
    CHECK_MSG(rc == 0, "btf_train_basis: %s", err.msg);
    if (rc) continue;
    basis_t b = {f.n_lv, f.d, f.U, f.sigma};
    same_basis("btf_train_basis against the sequence", threads[t], &ref.merged, &b);
    CHECK_MSG(btf_sched_basis_fingerprint(f.U, f.n_lv, f.d, f.sigma) == ref.fp,
              "btf_train_basis fingerprint under %d threads", threads[t]);
    btf_factor_free(&f);
  }
  drop_run(&ref);
}

int main(void)
{
  openblas_set_num_threads(2);
  if (openblas_get_num_threads() < 2) {
    fprintf(stderr, "OpenBLAS runs one thread only: nothing to compare\n");
    return 77;
  }
  btf_error_t err = {0};
  btf_rig_t rig;
  btf_data_t B[N_MAT];
  const float *D[N_MAT];
  memset(&rig, 0, sizeof rig);
  memset(B, 0, sizeof B);
  int rc = btf_rig_preset(&rig, "tiny", &err);
  for (int m = 0; m < N_MAT && !rc; m++) {
    rc = btf_sim_render(&rig, "leather", btf_sim_sample_seed("leather", 1, m), &B[m], &err);
    D[m] = B[m].m;
  }
  CHECK_MSG(rc == 0, "the tiny rig or its leathers: %s", err.msg);
  /* tiny: c = 8, d = 24 (3 leathers x 8), as btfd with train_count 3. */
  const int n_lv = btf_rig_n_lv(&rig), n_tx = btf_rig_n_tx(&rig), c = rig.rank_c;
  if (!rc)
    run_set("tiny", N_MAT, D, n_lv, n_tx, c, N_MAT * c < rig.dims_d ? N_MAT * c : rig.dims_d,
            15, 2);
  if (!rc) product_set(&rig, D, c, N_MAT * c < rig.dims_d ? N_MAT * c : rig.dims_d);
  for (int m = 0; m < N_MAT; m++) btf_data_free(&B[m]);
  btf_rig_free(&rig);

  float *S[N_SYN];
  for (int m = 0; m < N_SYN; m++) S[m] = synthetic(4000, 240);
  run_set("synthetic", N_SYN, (const float *const *)S, 4000, 240, 32, 48, 4, 1);
  for (int m = 0; m < N_SYN; m++) free(S[m]);
  return check_result("train-threads");
}
