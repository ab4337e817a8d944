/* test-wlra-split.c — one material's fit over processes (solver.h
 * btf_wlra_comm_t, distributed ALS), with the processes played by threads
 * through hooks of the test's own (a shared buffer and a barrier), so the
 * algorithm is checked without MPI; tests/tools/mpi-train.sh runs it under
 * mpirun.
 *
 * Known answers:
 *  - a 1200 x 1100 HDR matrix (3 row blocks of the U step, 3 column blocks
 *    of the V step) fitted over 2 and 3 processes gives the single
 *    process's objective within 1e-12 (only the objective's order of
 *    summation differs) and its U within 1e-9, and every process ends with
 *    the same factors, bit for bit;
 *  - each process solves a share of the systems, and the shares add up to
 *    the single process's count;
 *  - a failure on one process (its hook told it failed at the third
 *    exchange) ends the fit on every process with that code, none waiting;
 *  - in btf_train_basis, a process that cannot read a material stops every
 *    process, and rank 0 says so. */
#include "check.h"
#include "solver/solver.h"
#include "solver/train.h"
#include "wlra-data.h"

#include <pthread.h>
#include <unistd.h>

enum { MAXP = 4 };

typedef struct {
  int size;
  pthread_barrier_t bar;
  double *xs[MAXP];
  int rcs[MAXP];
  double sums[MAXP][8];
  int fail_rank, fail_call, calls[MAXP];
} shared_t;

typedef struct {
  shared_t *sh;
  int rank;
} me_t;

static int gather(void *user, double *X, int row_len, const int *off, int rc_local)
{
  me_t *me = user;
  shared_t *sh = me->sh;
  if (me->rank == sh->fail_rank && ++sh->calls[me->rank] == sh->fail_call) rc_local = BTF_ENOMEM;
  sh->xs[me->rank] = X;
  sh->rcs[me->rank] = rc_local;
  pthread_barrier_wait(&sh->bar);
  int code = 0;
  for (int p = 0; p < sh->size && !code; p++) code = sh->rcs[p];
  if (!code)
    for (int p = 0; p < sh->size; p++)
      if (p != me->rank)
        memcpy(X + (size_t)off[p] * row_len, sh->xs[p] + (size_t)off[p] * row_len,
               sizeof(double) * (size_t)(off[p + 1] - off[p]) * row_len);
  pthread_barrier_wait(&sh->bar);
  return code;
}

static int sum(void *user, double *x, int n)
{
  me_t *me = user;
  shared_t *sh = me->sh;
  memcpy(sh->sums[me->rank], x, sizeof(double) * n);
  pthread_barrier_wait(&sh->bar);
  for (int i = 0; i < n; i++) {
    double s = 0;
    for (int p = 0; p < sh->size; p++) s += sh->sums[p][i];
    x[i] = s;
  }
  pthread_barrier_wait(&sh->bar);
  return 0;
}

typedef struct {
  me_t me;
  btf_wlra_comm_t cm;
  const float *D;
  int m, n;
  btf_wlra_opts_t o;
  btf_wlra_result_t r;
  btf_error_t err;
  int rc;
  /* btf_train_basis: the materials, and the one this rank cannot read */
  int train, bad_mat;
  btf_factor_t f;
} job_t;

static int source(void *user, int i, btf_data_t *out, char *name, btf_error_t *err)
{
  job_t *j = user;
  snprintf(name, BTF_NAME_MAX, "m%d", i);
  if (i == j->bad_mat) return btf_error_set(err, BTF_EIO, "m%d: cannot read it here", i);
  btf_rig_t rig;
  int rc = btf_rig_preset(&rig, "tiny", err);
  if (!rc) rc = btf_data_alloc(out, &rig, name);
  if (!rc) {
    for (size_t k = 0; k < (size_t)out->n_lv * out->n_tx; k++)
      out->m[k] = (float)(0.1 + 0.05 * ((k * 2654435761u + i) % 97) / 97.0);
  }
  btf_rig_free(&rig);
  return rc;
}

static void *run(void *arg)
{
  job_t *j = arg;
  if (j->train) {
    btf_train_opts_t to;
    btf_train_opts_product(&to);
    to.wlra.rank = 4;
    to.wlra.max_iter = 2;
    to.dims = 8;
    to.split = &j->cm;
    j->rc = btf_train_basis(3, source, j, &to, &j->f, NULL, &j->err);
  } else {
    j->o.comm = &j->cm;
    j->rc = btf_wlra(j->D, j->m, j->n, &j->o, &j->r, &j->err);
  }
  return NULL;
}

/* np threads, each a process; returns with every job finished */
static void split(shared_t *sh, job_t *jobs, int np)
{
  sh->size = np;
  pthread_barrier_init(&sh->bar, NULL, (unsigned)np);
  pthread_t t[MAXP];
  for (int p = 0; p < np; p++) {
    jobs[p].me = (me_t){sh, p};
    jobs[p].cm = (btf_wlra_comm_t){p, np, gather, sum, &jobs[p].me};
    pthread_create(&t[p], NULL, run, &jobs[p]);
  }
  for (int p = 0; p < np; p++) pthread_join(t[p], NULL);
  pthread_barrier_destroy(&sh->bar);
}

int main(void)
{
  alarm(240); /* a process left waiting fails the test instead of hanging it */
  const int m = 1200, n = 1100;
  float *D = td_hdr(m, n, 6, 4, 0.02);
  btf_wlra_opts_t o;
  btf_wlra_opts_default(&o);
  o.method = BTF_WLRA_FAST;
  o.rank = 8;
  o.max_iter = 4;
  o.tol_rel = 0;
  btf_wlra_result_t r1;
  btf_error_t e = {0};
  CHECK_MSG(btf_wlra(D, m, n, &o, &r1, &e) == 0, "%s", e.msg);
  for (int np = 2; np <= 3; np++) {
    shared_t sh;
    memset(&sh, 0, sizeof sh);
    sh.fail_rank = -1;
    job_t jobs[MAXP];
    memset(jobs, 0, sizeof jobs);
    for (int p = 0; p < np; p++) jobs[p].D = D, jobs[p].m = m, jobs[p].n = n, jobs[p].o = o;
    split(&sh, jobs, np);
    long solves = 0;
    for (int p = 0; p < np; p++) {
      btf_wlra_result_t *r = &jobs[p].r;
      CHECK_MSG(jobs[p].rc == 0, "np %d, rank %d: %s", np, p, jobs[p].err.msg);
      if (jobs[p].rc) continue;
      CHECK_NEAR(r->objective, r1.objective, 1e-12 * r1.objective);
      CHECK(r->iters == r1.iters && r->c == r1.c);
      double du = 0;
      for (size_t k = 0; k < (size_t)m * r1.c; k++) du = fmax(du, fabs(r->U[k] - r1.U[k]));
      CHECK_MSG(du <= 1e-9, "np %d, rank %d: U differs from one process's by %g", np, p, du);
      CHECK(!memcmp(r->U, jobs[0].r.U, sizeof(float) * (size_t)m * r1.c));
      CHECK(!memcmp(r->V, jobs[0].r.V, sizeof(float) * (size_t)r1.c * n));
      CHECK_MSG(r->solves > 0, "np %d: rank %d solved nothing", np, p);
      solves += r->solves;
    }
    CHECK_MSG(solves == r1.solves, "np %d: %ld systems in all, one process solves %ld", np,
              solves, r1.solves);
    fprintf(stderr, "np %d: objective %.15g (one process %.15g), %ld systems\n", np,
            jobs[0].r.objective, r1.objective, solves);
    for (int p = 0; p < np; p++) btf_wlra_result_free(&jobs[p].r);
  }
  /* a failure on rank 1 at its third exchange: every rank ends with it */
  {
    shared_t sh;
    memset(&sh, 0, sizeof sh);
    sh.fail_rank = 1, sh.fail_call = 3;
    job_t jobs[MAXP];
    memset(jobs, 0, sizeof jobs);
    for (int p = 0; p < 3; p++) jobs[p].D = D, jobs[p].m = m, jobs[p].n = n, jobs[p].o = o;
    split(&sh, jobs, 3);
    for (int p = 0; p < 3; p++) {
      CHECK_MSG(jobs[p].rc == BTF_ENOMEM, "rank %d ended with %d", p, jobs[p].rc);
      CHECK(jobs[p].r.U == NULL);
    }
  }
  /* the reference method, or a rank outside 0..size-1, is refused */
  {
    btf_wlra_opts_t ro = o;
    btf_wlra_comm_t cm = {2, 2, gather, sum, NULL};
    ro.comm = &cm;
    btf_wlra_result_t rr;
    CHECK(btf_wlra(D, m, n, &ro, &rr, &e) == BTF_EINVAL);
    cm.rank = 0;
    ro.method = BTF_WLRA_REFERENCE;
    CHECK(btf_wlra(D, m, n, &ro, &rr, &e) == BTF_EINVAL);
  }
  /* btf_train_basis: rank 1 cannot read material 1 */
  {
    shared_t sh;
    memset(&sh, 0, sizeof sh);
    sh.fail_rank = -1;
    job_t jobs[MAXP];
    memset(jobs, 0, sizeof jobs);
    for (int p = 0; p < 2; p++) jobs[p].train = 1, jobs[p].bad_mat = p == 1 ? 1 : -1;
    split(&sh, jobs, 2);
    CHECK(jobs[0].rc != 0 && jobs[1].rc == BTF_EIO);
    CHECK_MSG(strstr(jobs[0].err.msg, "another process could not read material 1") != NULL,
              "rank 0: %s", jobs[0].err.msg);
    CHECK(strstr(jobs[1].err.msg, "m1: cannot read it here") != NULL);
    CHECK(jobs[0].f.U == NULL);
    /* and with every material readable, rank 0 merges a basis, the others none */
    memset(&sh, 0, sizeof sh);
    sh.fail_rank = -1;
    memset(jobs, 0, sizeof jobs);
    for (int p = 0; p < 2; p++) jobs[p].train = 1, jobs[p].bad_mat = -1;
    split(&sh, jobs, 2);
    CHECK_MSG(jobs[0].rc == 0 && jobs[1].rc == 0, "%s / %s", jobs[0].err.msg, jobs[1].err.msg);
    CHECK(jobs[0].f.U != NULL && jobs[0].f.d == 8 && jobs[1].f.U == NULL);
    btf_factor_free(&jobs[0].f);
  }
  btf_wlra_result_free(&r1);
  free(D);
  return check_result("wlra-split");
}
