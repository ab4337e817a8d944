/* btf-tool.h — what the `btf` sub-commands share: the database listing,
 * basis training over a database, and small option helpers. */
#ifndef BTF_TOOL_H
#define BTF_TOOL_H

#include "core/core.h"
#include "solver/solver.h"
#include "solver/train.h"

#include <jansson.h>

int cmd_synth(int argc, char **argv);
int cmd_train(int argc, char **argv);
int cmd_project(int argc, char **argv);
int cmd_realism(int argc, char **argv);
int cmd_info(int argc, char **argv);
int cmd_import(int argc, char **argv);
int cmd_plan(int argc, char **argv);
int cmd_simulate(int argc, char **argv);
int cmd_reconstruct(int argc, char **argv);
int cmd_render(int argc, char **argv);
int cmd_eval(int argc, char **argv);
int cmd_score(int argc, char **argv);
int cmd_scan(int argc, char **argv);

/* Trains a per-material basis for every database entry, one material in
 * memory at a time, and merges them into d columns. out is a bare basis
 * (V = NULL) with the entries, ranks and per-material fit errors in meta.
 * fit_err (may be NULL) receives each material's final objective. */
int btf_train_db(const btf_db_t *db, const btf_train_opts_t *o, btf_factor_t *out,
                 double *fit_err, btf_error_t *err);

/* Log-space SVD baseline over the same entries (all in memory). */
int btf_train_logbasis_db(const btf_db_t *db, int d, btf_logbasis_t *out, btf_error_t *err);

/* Projects B onto a basis file's basis (relative-L2: weighted projection;
 * log-SVD: log-space projection) and computes the metrics. */
/* The relative-L2 projection is the product's (btf_project_robust) with the
 * views the inspection flags left out; st (may be NULL) gets its counts and
 * *masked_views (may be NULL) how many views were left out. ro: the weight
 * model's options (NULL: its defaults with auto rounds; rounds 0: the plain relative weights
 * of every finite entry, st->n = 0; rounds < 0: auto, the model's default
 * rounds where the inspection finds B flawed, else the plain weights).
 * The metrics are against truth (same geometry; NULL: B itself). */
int btf_project_metrics(const btf_factor_t *basis, const btf_data_t *B, const btf_data_t *truth,
                        const btf_robust_opts_t *ro, btf_metrics_t *m, btf_robust_stats_t *st,
                        int *masked_views, btf_error_t *err);

/* Reconstruction U V of B's shape, in memory: xh = U (n_lv x d) V (d x n_tx). */
int btf_expand(const float *U, int n_lv, int d, const float *V, int n_tx, float *xh);

/* btf_inspect_t as `btf info` prints it. */
void btf_print_inspect(FILE *f, const btf_inspect_t *o);

/* Option parsing helpers: print a clear message and return -1 when bad. */
int btf_opt_int(const char *opt, const char *v, long lo, long hi, int *out);
int btf_opt_u64(const char *opt, const char *v, uint64_t *out);
int btf_opt_double(const char *opt, const char *v, double lo, double hi, double *out);
/* A two-way option: *out = 1 for `yes`, 0 for `no` (e.g. "fast", "exchange");
 * anything else is refused on stderr, naming both. 0 or -1, like the others. */
int btf_opt_choice(const char *opt, const char *v, const char *yes, const char *no, int *out);
/* --weights auto|robust|data: *out = 2, 1, 0 (0 or -1, like the others). */
int btf_opt_weights(const char *v, int *out);

void btf_print_metrics(FILE *f, const char *label, const btf_metrics_t *m);

#endif
