/* train.h — the one basis training: a per-material WLRA under the weight
 * model, merged into d columns (paper §3, §4). `btf train` (a database on
 * disk) and btfd's defaults (synthetic materials rendered on first use)
 * both call btf_train_basis, so the two can never train differently. */
#ifndef BTF_SOLVER_TRAIN_H
#define BTF_SOLVER_TRAIN_H

#include "core/core.h"
#include "solver/solver.h"

#include <jansson.h>
#include <stdatomic.h>
#include <stdio.h>

/* One material's fit, as the merge takes it. */
typedef struct btf_train_mat {
  float *U, *sigma;        /* n_lv x c and c (owned) */
  int c, n_lv;
  unsigned char *mask;     /* n_lv: the views its fit left out, or NULL (owned) */
  char name[BTF_NAME_MAX];
  json_t *meta;            /* its record in the basis meta (a reference) */
  double fit;              /* its final objective */
  uint64_t rig_fp;         /* btf_rig_fingerprint of its geometry */
} btf_train_mat_t;

/* A training spread over processes (an MPI run of `btf train`, tools/mpi.h):
 * called once by every process after it fitted its share, with rc_local its
 * own outcome (0 or an error code). It returns an error on every process if
 * any failed (err saying which), and otherwise fills, on rank 0, each
 * material another process fitted (the owner keeps nothing it needs). */
typedef int (*btf_train_gather_fn)(void *user, int n, btf_train_mat_t *mats, int rc_local,
                                   btf_error_t *err);

typedef struct btf_train_opts {
  btf_wlra_opts_t wlra;   /* rank, method, iterations, seed ... */
  int dims;               /* d of the merged basis (fewer when the ranks sum to less) */
  FILE *report;           /* per-material lines (NULL: quiet) */
  const char *trace_dir;  /* write one CSV trace per material here (NULL: none) */
  int weights_auto;       /* the weight model (wlra.robust) only for a material
                             that is measured or that its inspection finds
                             flawed; a clean synthetic one gets the plain
                             weights (docs/data.md says why) */
  const atomic_int *cancel; /* nonzero: give up between materials (NULL: never) */
  const char *log_what;   /* non-NULL: an INFO line per material with the ETA,
                             "leather 3/8 done, ..." (log domain "train") */
  /* Materials over processes: this one fits the materials i with
   * i % n_ranks == rank, then gather (above) brings every fit to rank 0,
   * which merges them in material order: the basis one process trains,
   * bit for bit. A rank other than 0 returns 0 with no basis (out->U NULL).
   * n_ranks <= 1 (the default): one process fits every material. */
  int rank, n_ranks;
  btf_train_gather_fn gather;
  void *gather_user;
  /* Each material over every process instead (solver.h btf_wlra_comm_t,
   * distributed ALS): all of them fit every material together, in order,
   * and rank 0 merges; rank, n_ranks and gather are then not used. The
   * processes agree after reading each material, so one that cannot read
   * it stops them all. Only rank 0 reports, traces and shows progress. */
  const btf_wlra_comm_t *split;
} btf_train_opts_t;
/* The product's defaults: the fast WLRA with the weight model, auto. */
void btf_train_opts_product(btf_train_opts_t *o);

/* Material i of n into *out (a loaded or rendered BTF, freed by the
 * training) and its name into name (BTF_NAME_MAX). */
typedef int (*btf_train_source_fn)(void *user, int i, btf_data_t *out, char *name,
                                   btf_error_t *err);

/* Trains every material, one in memory at a time (80 MB at `small`), and
 * merges their bases; only the per-material bases (n_lv x c each) are kept.
 * Every material must have the first one's rig geometry. out is a bare
 * basis (V = NULL) whose meta holds kind, method, weights, rank, dims and
 * per material its name, inspection, weights, rank, fit and sweeps. fit_err
 * (may be NULL, n entries) receives each material's final objective. */
int btf_train_basis(int n, btf_train_source_fn source, void *user, const btf_train_opts_t *o,
                    btf_factor_t *out, double *fit_err, btf_error_t *err);
void btf_train_mat_free(btf_train_mat_t *m);

/* The weight model's decision for one BTF, the same for training and for
 * projection: ro's floor is the BTF's own (provenance noise_floor) unless
 * ro has one; under auto a clean synthetic BTF gets the plain weights
 * (rounds 0); otherwise the inspection's flagged views become ro's row
 * mask (mask: n_lv bytes, may be NULL) and its hot threshold. Returns the
 * number of views masked. */
int btf_train_weights(const btf_data_t *b, const btf_inspect_t *in, int automatic,
                      btf_robust_opts_t *ro, unsigned char *mask);

/* What the weight model did (btf_project_robust, training): one line, and
 * the same as JSON (the basis meta, btf project --json). */
void btf_print_robust(FILE *f, const char *who, const btf_robust_stats_t *s, int masked_views);
json_t *btf_robust_json(const btf_robust_stats_t *s, int masked_views);

#endif
