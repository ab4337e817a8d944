/* cmd-train.c — `btf train`: learn a basis from a database.
 * Methods: the paper's reference ALS, the fast path (the default), or the
 * log-space SVD of the prior art (stored with its per-row reference).
 * Under mpirun (tools/btf-mpi.h) the materials are spread over the ranks and
 * rank 0 merges and writes the basis, the same file one process writes. */
#include "tools/btf-tool.h"
#include "tools/btf-mpi.h"

#include <getopt.h>
#include <jansson.h>
#include <stdlib.h>
#include <string.h>

#define MAX_EXCLUDE 64

static int train_main(int argc, char **argv, int mpi_rank, int mpi_size);

int cmd_train(int argc, char **argv) { return btf_mpi_main("train", argc, argv, train_main); }

static int train_main(int argc, char **argv, int mpi_rank, int mpi_size)
{
  const char *db_dir = NULL, *out = NULL, *method = "fast", *cls = NULL, *trace = NULL;
  const char *exclude[MAX_EXCLUDE + 1] = {0};
  int n_ex = 0, rank = 0, dims = 0, iters = 0, weights = 2, split = 0;
  double tol = -1, noise = 0;
  uint64_t seed = 1;
  static const struct option opts[] = {
    {"db", required_argument, 0, 'D'},      {"rank", required_argument, 0, 'c'},
    {"dims", required_argument, 0, 'd'},    {"out", required_argument, 0, 'o'},
    {"method", required_argument, 0, 'm'},  {"exclude", required_argument, 0, 'x'},
    {"class", required_argument, 0, 'C'},   {"iters", required_argument, 0, 'i'},
    {"tol", required_argument, 0, 't'},     {"seed", required_argument, 0, 's'},
    {"trace-dir", required_argument, 0, 'T'}, {"weights", required_argument, 0, 'w'},
    {"noise-floor", required_argument, 0, 'n'}, {"help", no_argument, 0, 'h'},
    {"split", no_argument, 0, 'S'},         {0, 0, 0, 0}};
  int ch;
  while ((ch = getopt_long(argc, argv, "D:c:d:o:m:x:C:i:t:s:T:w:n:h", opts, NULL)) != -1) {
    switch (ch) {
    case 'D': db_dir = optarg; break;
    case 'c': if (btf_opt_int("--rank", optarg, 1, 100000, &rank)) return 2; break;
    case 'd': if (btf_opt_int("--dims", optarg, 1, 1000000, &dims)) return 2; break;
    case 'o': out = optarg; break;
    case 'm': method = optarg; break;
    case 'x':
      if (n_ex == MAX_EXCLUDE) { fprintf(stderr, "btf train: too many --exclude\n"); return 2; }
      exclude[n_ex++] = optarg;
      break;
    case 'C': cls = optarg; break;
    case 'i': if (btf_opt_int("--iters", optarg, 1, 100000, &iters)) return 2; break;
    case 't': if (btf_opt_double("--tol", optarg, 0, 1, &tol)) return 2; break;
    case 's': if (btf_opt_u64("--seed", optarg, &seed)) return 2; break;
    case 'T': trace = optarg; break;
    case 'w': if (btf_opt_weights(optarg, &weights)) return 2; break;
    case 'n': if (btf_opt_double("--noise-floor", optarg, 0, 1e30, &noise)) return 2; break;
    case 'S': split = 1; break;
    case 'h':
      printf("usage: btf train --db DIR --out basis.exr [--rank c] [--dims d]\n"
             "                 [--method reference|fast|logsvd] [--exclude NAME]... [--class C]\n"
             "                 [--iters N] [--tol T] [--seed S] [--trace-dir DIR]\n"
             "                 [--weights auto|robust|data] [--noise-floor X] [--split]\n"
             "  --rank, --dims  per-material rank c and merged columns d [rig preset's]\n"
             "  --method        reference: the paper's ALS; fast: batched Grams [fast];\n"
             "                  logsvd: the log-mapped SVD baseline (Nielsen et al. 2015)\n"
             "  --exclude NAME  leave a material out (repeatable), e.g. a held-out sample\n"
             "  --trace-dir DIR one objective-against-time CSV per material\n"
             "  --weights       robust: the weight model for measured data (flagged views\n"
             "                  left out, gross flaws rejected; docs/data.md); data: the\n"
             "                  plain 1/max(x, eps) weights of every finite entry; auto:\n"
             "                  robust for a measured (imported) material or one its\n"
             "                  inspection finds flawed [auto]\n"
             "  --noise-floor X the data's noise floor in its units [estimated from the\n"
             "                  darkest entries, at least 1e-3 x the median]\n"
             "Under mpirun (a build with the mpi feature) the materials are spread over\n"
             "the ranks, rank 0 merges them and writes the basis: the file one process\n"
             "writes, bit for bit. With --split every material's fit is spread over all\n"
             "the ranks instead (texel columns for the V step, light-view rows for the U\n"
             "step; docs/mpi.md): any number of ranks, the same fit within 1e-6.\n");
      return 0;
    default: return 2;
    }
  }
  if (!db_dir || !out) {
    fprintf(stderr, "btf train: --db DIR and --out FILE are required\n");
    return 2;
  }
  int m = !strcmp(method, "reference") ? 0 : !strcmp(method, "fast") ? 1
        : !strcmp(method, "logsvd") ? 2 : -1;
  if (m < 0) {
    fprintf(stderr, "btf train: --method must be reference, fast or logsvd\n");
    return 2;
  }
  if (m == 2 && mpi_size > 1) {
    /* one SVD of every material's data: nothing to spread by material */
    fprintf(stderr, "btf train: --method logsvd runs in one process, not under mpirun\n");
    return 2;
  }
  btf_error_t err = {0};
  btf_db_t db;
  if (btf_db_list(db_dir, cls, exclude, &db, &err)) {
    fprintf(stderr, "btf train: %s\n", err.msg);
    return 1;
  }
  btf_store_t *s;
  if (btf_store_open(db.path[0], &s, &err)) {
    fprintf(stderr, "btf train: %s\n", err.msg);
    btf_db_free(&db);
    return 1;
  }
  if (!rank) rank = btf_store_rig(s)->rank_c;
  if (!dims) dims = btf_store_rig(s)->dims_d;
  btf_store_discard(s);
  if (rank < 1 || dims < 1) {
    fprintf(stderr, "btf train: the rig sets no default rank/dims: give --rank and --dims\n");
    btf_db_free(&db);
    return 2;
  }
  if (trace && btf_mkdir_p(trace, &err)) {
    fprintf(stderr, "btf train: %s\n", err.msg);
    btf_db_free(&db);
    return 1;
  }
  if (split && (m != 1 || mpi_size < 2)) {
    fprintf(stderr, "btf train: --split needs --method fast and mpirun with 2 or more ranks\n");
    btf_db_free(&db);
    return 2;
  }
  if (mpi_size > db.n && !split) {
    fprintf(stderr, "btf train: %d ranks for %d materials: use at most %d\n", mpi_size, db.n,
            db.n);
    btf_db_free(&db);
    return 2;
  }
  if (split)
    fprintf(stderr, "btf train: rank %d of %d: a share of every material's fit, %d from %s, c "
            "= %d, d = %d\n", mpi_rank, mpi_size, db.n, db_dir, rank, dims);
  else if (mpi_size > 1)
    fprintf(stderr, "btf train: rank %d of %d: materials %d, %d + %d, ... of %d from %s, method "
            "%s, c = %d, d = %d\n", mpi_rank, mpi_size, mpi_rank, mpi_rank, mpi_size, db.n,
            db_dir, method, rank, dims);
  else
    fprintf(stderr, "btf train: %d materials from %s, method %s, c = %d, d = %d\n", db.n,
            db_dir, method, rank, dims);
  double t0 = btf_now_s();
  int rc;
  btf_factor_t f;
  if (m == 2) {
    btf_logbasis_t lb;
    rc = btf_train_logbasis_db(&db, dims, &lb, &err);
    if (!rc) {
      rc = btf_logbasis_to_factor(&lb, db.path[0], &f, &err);
      btf_logbasis_free(&lb);
    }
  } else {
    btf_train_opts_t to;
    btf_train_opts_product(&to);
    to.wlra.method = m == 0 ? BTF_WLRA_REFERENCE : BTF_WLRA_FAST;
    to.wlra.rank = rank;
    to.wlra.seed = seed;
    to.wlra.progress = 1;
    if (iters) to.wlra.max_iter = iters;
    if (tol >= 0) to.wlra.tol_rel = tol;
    if (!weights) to.wlra.robust.rounds = 0;
    to.weights_auto = weights == 2;
    to.wlra.robust.noise = noise;
    to.dims = dims;
    to.report = stderr;
    to.trace_dir = trace;
    to.rank = mpi_rank;
    to.n_ranks = mpi_size;
    to.gather = mpi_size > 1 ? btf_mpi_train_gather : NULL;
    btf_wlra_comm_t comm;
    rc = split ? btf_mpi_wlra_comm(&comm, &err) : 0;
    if (split) to.split = &comm;
    if (!rc) rc = btf_train_db(&db, &to, &f, NULL, &err);
  }
  btf_db_free(&db);
  if (!rc && mpi_rank != 0) {
    fprintf(stderr, split ? "btf train: rank %d: its shares of the fits done in %.1f s\n"
                          : "btf train: rank %d: its fits went to rank 0 in %.1f s\n",
            mpi_rank, btf_now_s() - t0);
    return 0;
  }
  if (!rc) {
    rc = btf_factor_write(out, &f, &err);
    btf_factor_free(&f);
  }
  if (rc) {
    fprintf(stderr, "btf train: %s\n", err.msg[0] ? err.msg : btf_strerror(rc));
    return 1;
  }
  fprintf(stderr, "btf train: wrote %s in %.1f s\n", out, btf_now_s() - t0);
  return 0;
}
