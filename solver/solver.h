/* solver.h — the one header other modules include from solver/.
 *
 * Basis learning in the relative L2 metric (paper Eq. 4-5), merging of
 * per-material bases, weighted projection, the log-space SVD baseline
 * (Nielsen et al. 2015) and the error metrics every report uses.
 *
 * Matrices are float32, row-major, in the core/ layout: D is n_lv x n_tx
 * (rows = light/view, columns = texel*3+channel). A basis U is n_lv x c,
 * coefficients V are c x n_tx, so D ~ U V.
 *
 * Weights: W = 1 / max(D, eps) with eps = floor_rel * median(D) (default
 * floor_rel = 1e-3, the same eps as the metrics in DESIGN §1), so the
 * training objective *is* the reported mean relative error. Entries that are
 * NaN or Inf are rejected with BTF_ENUMERIC unless mask_nonfinite is set, in
 * which case they get weight 0 (and are counted in the result).
 */
#ifndef BTF_SOLVER_H
#define BTF_SOLVER_H

#include "core/core.h"

/* ---- metrics (DESIGN §1) -------------------------------------------------
 * With x the truth, xh the estimate and eps = 1e-3 * median(x):
 *   mean_rel   = RMS over entries of (xh - x) / max(x, eps)
 *   log_rmse   = RMS of ln max(xh, eps) - ln max(x, eps)
 *   rel_rmse   = ||xh - x||_F / ||x||_F
 *   median_rel = median of |xh - x| / max(x, eps)
 *   psnr_tm    = PSNR (peak 1) of tone-mapped values t(v) = (y/(1+y))^(1/2.2),
 *                y = max(v,0) / (4 median(x))
 * A non-finite xh entry is counted in n_nonfinite and makes every error
 * metric +Inf and psnr_tm -Inf (a wrong number never comes out silently,
 * and never reads as "perfect"). A non-finite truth entry is skipped; m.n
 * counts the entries scored. */
typedef struct btf_metrics {
  double mean_rel, log_rmse, rel_rmse, median_rel, psnr_tm;
  double eps, median_x;
  size_t n, n_nonfinite;
} btf_metrics_t;

/* Whole-array metrics; median(x) computed here. */
int btf_metrics_compute(const float *x, const float *xh, size_t n, btf_metrics_t *m);
/* Streaming metrics for data that never fits in memory: give median(x)
 * up front (e.g. from btf_median_f on x, or a subsample), then add blocks.
 * median_rel is taken from a log-spaced histogram (bins 0.5% wide). */
typedef struct btf_metrics_acc btf_metrics_acc_t;
btf_metrics_acc_t *btf_metrics_acc_new(double median_x);
void btf_metrics_acc_add(btf_metrics_acc_t *a, const float *x, const float *xh, size_t n);
void btf_metrics_acc_finish(btf_metrics_acc_t *a, btf_metrics_t *m); /* frees a */

/* ---- relative-L2 weighted low-rank approximation (WLRA) ------------------ */
enum btf_wlra_method { BTF_WLRA_REFERENCE = 0, BTF_WLRA_FAST = 1 };

/* ---- the weight model for measured data (robust.c) -----------------------
 * Fits weigh entries by 1 / max(s, phi), s taken first from the data (less
 * its entries below -phi) and then, round by round, from the fit's own
 * prediction times Tukey's biweight of the asinh residual: negatives, zeros
 * of dead views, off-scale views and hot entries are rejected instead of
 * spoiling the fit, and noisy negatives near the floor are weighed by what
 * they should be. robust.c says why. rounds = 0 is the plain relative
 * model, weights 1 / max(d, eps) from every finite entry. */
typedef struct btf_robust_opts {
  int rounds;          /* reweighting rounds after the first fit (default 2) */
  double noise;        /* noise floor phi in D's units; <= 0: the metric's eps */
  double k_min;        /* the rejection cut on |r| never falls below (default 3) */
  const unsigned char *row_mask; /* n_lv; nonzero: row left out (a flagged view) */
  double hot_at;       /* > 0: entries above it are left out (the inspection's hot rule) */
  int no_dark_floor;   /* 1: phi as given, never raised to the dark entries' noise */
} btf_robust_opts_t;
void btf_robust_opts_default(btf_robust_opts_t *o);
/* What an inspection (core/inspect.c) gives the fits: its flagged views as
 * ro's row mask (mask: n_lv bytes, the caller's, kept while ro is used) and
 * its hot threshold. A fit of a whole basis needs the views masked: a dead
 * view's rows are fitted as zeros by U itself, so no residual shows them.
 * Returns the number of views masked. */
int btf_robust_from_inspection(btf_robust_opts_t *ro, const btf_inspect_t *in,
                               const btf_rig_t *rig, unsigned char *mask);

typedef struct btf_robust_stats {
  size_t n;            /* entries */
  size_t nonfinite;    /* NaN/Inf: weight 0 */
  size_t masked_rows;  /* entries of the rows the caller left out */
  size_t nonpositive;  /* d <= -20 phi (below 0 beyond noise), out of the first fit */
  size_t hot;          /* above hot_at: left out */
  size_t rejected;     /* weight 0 after the last round (first fit: the non-positive) */
  size_t downweighted; /* kept at less than half their weight */
  double phi, cut;     /* the noise floor; the last round's cut on |r| */
} btf_robust_stats_t;

/* One material's fit over processes (distributed ALS; docs/mpi.md): each
 * process solves the V step for its block of texel columns and the U step
 * for its block of light-view rows, and the factors are exchanged after
 * each half-sweep. Each process owns whole blocks of the fast method's
 * Grams (512 rows, 512 columns; solver/wlra.c), split as evenly as they
 * go, so each block is computed as in one process, bit for bit, and the
 * fit is one process's up to the objective's order of summation (a
 * process may own no block of a small material). Everything else
 * (the floor, the start, the rebalancing, the weight model's rounds, the
 * final orthonormalisation) every process computes alike on the whole
 * material, so each ends with the same factors. The hooks (tools/btf-mpi.c
 * over MPI; a test may give its own):
 *  - gather: X holds off[size] rows of row_len doubles, this process's rows
 *    [off[rank], off[rank + 1]) its own; on return every process holds
 *    every row. rc_local is this process's outcome so far: when any
 *    process's is nonzero, every process gets the first failed one's code
 *    back and X is left as it was (so none waits on a failed one);
 *  - sum: x[0..n) summed over the processes, in rank order (the same
 *    bits on every process, whatever the arrival order). */
typedef struct btf_wlra_comm {
  int rank, size;
  int (*gather)(void *user, double *X, int row_len, const int *off, int rc_local);
  int (*sum)(void *user, double *x, int n);
  void *user;
} btf_wlra_comm_t;
/* rc agreed over cm's processes through its sum: this one's own rc, or
 * BTF_EIO when only another's failed (its own output says why), or the
 * hook's error. */
int btf_wlra_comm_agree(const btf_wlra_comm_t *cm, int rc);

typedef struct btf_wlra_opts {
  int method;           /* BTF_WLRA_REFERENCE or BTF_WLRA_FAST */
  int rank;             /* c */
  int max_iter;         /* ALS sweeps (a sweep = V-step + U-step); default 15 */
  double tol_rel;       /* stop when the objective's relative change < tol
                           (0: run max_iter sweeps). Reference ignores it. */
  double floor_rel;     /* eps = floor_rel * median(D); <= 0 means 1e-3 */
  int mask_nonfinite;   /* 0: NaN/Inf in D is an error; 1: weight 0 */
  uint64_t seed;        /* U starts uniform in (-1/2, 1/2) from this seed */
  double time_limit_s;  /* 0: none */
  FILE *trace_csv;      /* if set: "iter,time_s,objective" per sweep */
  int progress;         /* draw a progress bar */
  btf_robust_opts_t robust; /* the weight model; rounds 0 (the opts_default) is
                           the plain relative model */
  int robust_every;     /* sweeps between reweighting rounds (default 3) */
  const btf_wlra_comm_t *comm; /* the fit over processes (fast method only); NULL or
                           size <= 1: one process */
} btf_wlra_opts_t;
void btf_wlra_opts_default(btf_wlra_opts_t *o);
/* The defaults with the weight model for measured data: what btf train,
 * btf eval and btfd's default basis use. */
void btf_wlra_opts_product(btf_wlra_opts_t *o);

typedef struct btf_wlra_result {
  int n_lv, n_tx, c;
  float *U;             /* n_lv x c, orthonormal columns */
  float *V;             /* c x n_tx, rows mutually orthogonal, D ~ U V */
  float *sigma;         /* c: row norms of V, descending */
  double objective;     /* final mean relative error (RMS of W (UV - D)); under the
                           weight model over the entries it kept, at their weights */
  int iters;
  double seconds;
  size_t n_masked;      /* entries given weight 0 */
  btf_robust_stats_t robust; /* what the weight model did (rounds > 0) */
  long solves;          /* the small systems this process solved (over processes: its
                           share of the V and U steps) */
} btf_wlra_result_t;
void btf_wlra_result_free(btf_wlra_result_t *r);

int btf_wlra(const float *D, int n_lv, int n_tx, const btf_wlra_opts_t *o,
             btf_wlra_result_t *out, btf_error_t *err);

/* Weighted projection of B (n_lv x n_tx) onto basis U (n_lv x d): per column
 * j, V[:,j] = argmin || diag(w_j) (U v - b_j) ||, w = 1/max(B, eps). V is
 * d x n_tx, allocated by the caller. eps <= 0 means 1e-3 * median(B). */
int btf_project_weighted(const float *U, int n_lv, int d, const float *B, int n_tx,
                         double eps, float *V, btf_error_t *err);
/* The same under the weight model for measured data (o NULL: its defaults;
 * o->noise <= 0: eps = 1e-3 * median(B)): what btf project, btf eval and
 * the priors use. st (may be NULL) gets its counts. */
int btf_project_robust(const float *U, int n_lv, int d, const float *B, int n_tx,
                       const btf_robust_opts_t *o, float *V, btf_robust_stats_t *st,
                       btf_error_t *err);

/* Merge per-material bases into one of d columns (paper §3, §4). U[m] is
 * n_lv x c[m], sigma[m] its c[m] values. Writes U_out (n_lv x d, orthonormal
 * columns) and sigma_out (d). */
int btf_basis_merge(int n_mat, const float *const *U, const float *const *sigma,
                    const int *c, int n_lv, int d, float *U_out, float *sigma_out,
                    btf_error_t *err);
/* The same where some materials' fits left rows out (row_mask[k]: n_lv
 * bytes, nonzero = left out, or NULL; row_mask itself may be NULL): those
 * rows are filled from the merged basis, not merged as zeros (merge.c). */
int btf_basis_merge_masked(int n_mat, const float *const *U, const float *const *sigma,
                           const int *c, int n_lv, int d, const unsigned char *const *row_mask,
                           float *U_out, float *sigma_out, btf_error_t *err);
/* btf_basis_merge = btf_basis_merge_rows(pow 1,
 * BTF_MERGE_ROWNORM). btf_basis_merge_pow: no row normalisation; each
 * material's columns are weighted by sigma^pow_sigma, normalised to unit
 * Frobenius norm per material (merge.c). d > sum c is BTF_ERANGE. */
int btf_basis_merge_pow(int n_mat, const float *const *U, const float *const *sigma,
                        const int *c, int n_lv, int d, double pow_sigma, float *U_out,
                        float *sigma_out, btf_error_t *err);
/* flags: BTF_MERGE_ROWNORM merges in row-normalised
 * coordinates (each light/view row of the concatenation scaled to unit
 * norm, then mapped back and re-orthonormalised), see merge.c. */
#define BTF_MERGE_ROWNORM 1
int btf_basis_merge_rows(int n_mat, const float *const *U, const float *const *sigma,
                         const int *c, int n_lv, int d, double pow_sigma, int flags,
                         float *U_out, float *sigma_out, btf_error_t *err);

/* Basis training (btf_wlra, btf_basis_merge*, btf_logbasis_train) runs its
 * BLAS and LAPACK on one OpenBLAS thread inside this scope, so a basis has
 * the same bits under any OPENBLAS_NUM_THREADS (serial.c: why, and that no
 * other BLAS work may run concurrently with training). Nestable. */
void btf_blas_serial_enter(void);
void btf_blas_serial_leave(void);

/* ---- prior art: log-mapped SVD basis (Nielsen et al. 2015) ----------------
 * Data are mapped to y = ln((x + eps) / (ref + eps)) with ref the per-row
 * median over the training set; the basis is the top-d left singular
 * vectors of the mapped training matrix. */
typedef struct btf_logbasis {
  int n_lv, d;
  float *U;             /* n_lv x d */
  float *sigma;         /* d */
  float *ref;           /* n_lv per-row medians */
  double eps;
  double n_cols;        /* training columns behind sigma (0: unknown) */
  double train_max;     /* the brightest training entry (0: unknown) */
  double tail_ms;       /* the training's mean squared mapped residual per entry
                           outside the d columns, |Y|² - sum sigma², over n_lv
                           n_cols: the basis's own error in ln units² (in-sample,
                           so a floor; 0: unknown, a file written before) */
  double loo_ms;        /* the same for materials held out of the training: the
                           mean over up to 6 (material k M / 6) of each one's
                           residual outside the basis of the others, in the full
                           training's mapping (logbasis.c). What a new sample of
                           the class is expected to miss; 0: not computed (fewer
                           than 3 materials, a Gram of order above 2048 (`small`
                           and `paper`: its cost, logbasis.c), or a file written
                           before) */
} btf_logbasis_t;
int btf_logbasis_train(int n_mat, const float *const *D, int n_lv, int n_tx, int d,
                       btf_logbasis_t *out, btf_error_t *err);
/* Projects B in log space and maps back: Bh = exp(U U^T y) (ref+eps) - eps. */
int btf_logbasis_project(const btf_logbasis_t *lb, const float *B, int n_tx, float *Bh,
                         btf_error_t *err);
void btf_logbasis_free(btf_logbasis_t *lb);

/* Fit of the log basis to multiplexed measurements (logmux.c): measurement
 * i is y_i = sum_{q in ptr[i]..ptr[i+1]} w[q] x_{lv[q]} of each texel, with
 * x = (ref + eps) exp(U z) - eps; z per texel by damped Gauss-Newton on
 * relative residuals with a Gaussian prior (see logmux.c), Bh (n_lv x n_tx)
 * the clamped expansion 0 <= Bh <= cap. Returns 0; BTF_EINVAL (bad sizes or
 * options), BTF_ENUMERIC (sigma <= 0, an objective that is not finite),
 * BTF_ENOMEM. */
typedef struct btf_logmux_rows {
  int m;                /* measurements */
  const int *ptr;       /* m + 1 offsets into lv, w */
  const int *lv;        /* basis row of each term */
  const float *w;       /* its weight (the LED level) */
  const float *noise;   /* m, or NULL: each reading's noise SD at zero signal (the
                           HDR merge's, btf_hdr_zero_sd), in Y's units; its log
                           residual's floor is then max(eps W, noise), not eps W */
} btf_logmux_rows_t;
/* That floor of reading i, eps_w = eps W of its row (logmux.c). */
double btf_logmux_row_floor(const btf_logmux_rows_t *rows, int i, double eps_w);
typedef struct btf_logmux_opts {
  double lambda;        /* prior weight = expected relative residual (0.02) */
  int max_iter;         /* evaluations per texel (40) */
  double tol;           /* stop when f falls by less than tol f (1e-5) */
  double floor_rel;     /* relative residuals only: weights 1 / max(y, floor_rel
                           median y) (1e-3) */
  double prior_n;       /* training columns behind sigma (0: sigma is the spread) */
  double cap;           /* brightest plausible entry; required */
  float *logvar;        /* optional out, n_lv x n_tx: the posterior variance of
                           ln(x + eps) per entry (Laplace, see logmux.c) */
  float *coef;          /* optional out, d x n_tx: the fitted z per texel (Bh is
                           the clamped expansion of U z, see logmux.c) */
  int log_resid;        /* 1: residuals ln(max(y,0) + eps W_i) - ln(yh + eps W_i),
                           W_i the row's weight sum (logmux.c); 0: relative
                           residuals (y - yh) / max(y, floor) */
  int robust;           /* log_resid only: reweighting rounds of the weight
                           model for measured data (robust.c): once a texel
                           converges, each reading's weight is multiplied by
                           Tukey's biweight of its log residual (cut 3, a
                           factor 20) and the fit goes on from there; a hot,
                           off-scale or dead reading is rejected (counted in
                           info.n_rejected). 0: none (the plain fit) */
  int reference_path;   /* 1: the per-texel Jacobian loop and the float64
                           triangular solve of the posterior, the code before
                           the texel-batched DGEMMs and the float32 SGEMM-class
                           posterior (bench-logmux's baseline, test-logmux's
                           cross-check; the same iteration) */
} btf_logmux_opts_t;
typedef struct btf_logmux_info {
  long n_clamped, n_unconverged;
  long n_rejected;      /* readings (row, texel) the robust rounds rejected */
  double iters_mean;
  int iters_max;
  double level, cap;    /* the basis's level and the cap the fit used (the
                           leveled fit's; 1 and opts.cap otherwise) */
} btf_logmux_info_t;
void btf_logmux_opts_default(btf_logmux_opts_t *o);
/* The defaults with the weight model (robust 2): what btfd, btf reconstruct
 * and btf eval fit frames with. */
void btf_logmux_opts_product(btf_logmux_opts_t *o);
int btf_logbasis_fit_mux(const btf_logbasis_t *lb, const btf_logmux_rows_t *rows,
                         const float *Y, const uint8_t *mask, int n_tx,
                         const btf_logmux_opts_t *opts, float *Bh, btf_logmux_info_t *info,
                         btf_error_t *err);
/* The fit's level: exp of the median, over the unmasked finite readings
 * y_i of rows with weight W_i > 0 (every texel, or an even subsample of
 * about 1e6 readings), of the log residual ln(max(y_i, 0) + eps W_i) -
 * ln(yh_i + eps W_i) of the fit Bh (yh_i = sum_k w_ik Bh_l). About 1 when
 * the basis explains the frames' brightness; about 100 for a sample 100x
 * brighter than the training, which the prior pulls back and the cap
 * clamps; 1 when nothing is measured. */
double btf_logmux_resid_level(const btf_logbasis_t *lb, const btf_logmux_rows_t *rows,
                              const float *Y, const uint8_t *mask, int n_tx, const float *Bh);
/* btf_logbasis_fit_mux with the basis placed at the sample's level: the
 * frames are fitted as trained; while the fit's level (above) is off by
 * more than 1.5x, they are fitted again with lb at the accumulated level,
 * the second fit at the frames' median ratio to the training median's
 * prediction (z = 0) when that is further from 1 (at most 4 fits;
 * logmux.c says why). Fitting the basis at level g is fitting Y / g with
 * the basis as trained: the prior is centred on the sample's brightness
 * and the cap (opts->cap, the brightest plausible entry) moves with it,
 * so a measured value brighter than anything in training is data, not an
 * outlier. A sample the basis explains (level within 1.5x) is fitted once,
 * exactly as btf_logbasis_fit_mux. *lbl receives the basis used (ref:
 * n_lv floats of the caller's, see btf_logbasis_at_level), *level its
 * level, *cap_used the cap; opts' logvar and coef receive the last fit's. */
int btf_logbasis_fit_mux_leveled(const btf_logbasis_t *lb, const btf_logmux_rows_t *rows,
                                 const float *Y, const uint8_t *mask, int n_tx,
                                 const btf_logmux_opts_t *opts, float *ref, btf_logbasis_t *lbl,
                                 double *level, double *cap_used, float *Bh,
                                 btf_logmux_info_t *info, btf_error_t *err);
/* out = lb at level g > 0: ref_l' + eps' = g (ref_l + eps), eps' = g eps,
 * train_max' = g train_max, so x' = g x for every z. ref (n_lv floats, the
 * caller's) receives ref'; out borrows lb's U and sigma: never pass it to
 * btf_logbasis_free. */
void btf_logbasis_at_level(const btf_logbasis_t *lb, double g, float *ref, btf_logbasis_t *out);

/* Xo = the estimate of each entry that minimises its expected squared
 * relative error under the fit's log-normal posterior: (Bh + eps)
 * exp(-gamma logvar) - eps, at least 0; gamma 1.5 is that minimiser
 * (logmux.c), 0 returns the MAP fit Bh. Xo may be Bh. */
void btf_logmux_shrink(const btf_logbasis_t *lb, const float *Bh, const float *logvar,
                       size_t n, double gamma, float *Xo);
/* A rank-r factorisation logvar ~ A B (A n_lv x r, B r x n_tx), by a
 * randomised range finder (seeded, two power iterations; logmux.c): the
 * shrink of a result is then r more columns of its log model, so the
 * shrunk result stays factorised (btf reconstruct --log-basis). Returns 0,
 * BTF_EINVAL (r < 1, r > min(n_lv, n_tx), a non-finite variance),
 * BTF_ENUMERIC (a LAPACK failure), BTF_ENOMEM. */
int btf_logmux_var_lowrank(const float *logvar, int n_lv, int n_tx, int r, float *A, float *B,
                           btf_error_t *err);

/* A scan's frames as a factorised log-model result (logresult.c; the
 * layout of btf_logresult_t below): the fit above with the basis's
 * recorded training columns (the prior's spread) and brightest entry (the
 * cap), then for gamma > 0 the rank-r factorisation of the posterior
 * log-variance as r shrink columns. btf reconstruct --log-basis and btfd's
 * final solve both write it. Defaults (btf eval --preset small's picks):
 * lambda -1 (btf_logfit_lambda_auto), gamma 3, rank 8. meta_extra: a JSON
 * object text whose fields the result's meta keeps (may be NULL). F is allocated
 * here. Returns 0; BTF_EINVAL (a basis without its training record, bad
 * gamma or rank, no unmasked positive measurement), BTF_EMISMATCH (another
 * rig), BTF_ENUMERIC (a non-finite coefficient: nothing is returned), the
 * fit's errors, BTF_ENOMEM. */
typedef struct btf_logfit_opts {
  double lambda;        /* < 0: the fit's default */
  double gamma;         /* shrink weight, >= 0 (0: the MAP fit, no shrink) */
  int rank;             /* shrink columns r, used when gamma > 0 */
  int level;            /* 1: the basis at the frames' level when the training's
                           does not explain them (btf_logbasis_fit_mux_leveled, the
                           default); 0: as trained */
  int robust;           /* the weight model's rounds (btf_logmux_opts_t.robust;
                           default 2); 0: the plain fit */
} btf_logfit_opts_t;
void btf_logfit_opts_default(btf_logfit_opts_t *o);
/* The default lambda for these rows of rig's LEDs (logresult.c): 0.2 when
 * every row is one LED (single LEDs want the stronger prior; btf eval's
 * picks); 0.2 / sqrt(K) when at least 90% of the summed rows light LEDs of
 * one ring (arc codes, K the median LEDs per row); 0.02 for other
 * multiplexed patterns and for no rows. Used when lambda < 0. */
double btf_logfit_lambda_auto(const btf_rig_t *rig, const btf_logmux_rows_t *rows);
int btf_logmux_result(const btf_logbasis_t *lb, const btf_rig_t *rig,
                      const btf_logmux_rows_t *rows, const float *Y, const uint8_t *mask,
                      const btf_logfit_opts_t *fo, const char *meta_extra, btf_factor_t *F,
                      btf_logmux_info_t *info, btf_error_t *err);

/* Held-out check of a log fit (logresult.c): the rows of every `every`-th
 * step (steps of rows_per_step rows, in order; the held steps are those
 * with index % every == every / 2) are left out, the others fitted as the
 * final fit fits them (btf_logbasis_fit_mux_leveled, the MAP at lambda, <
 * 0: btf_logfit_lambda_auto of all rows), and the held-out readings
 * predicted from that fit: frame_log_rmse is the RMS over their unmasked
 * finite readings of ln(max(y, 0) + eps W) - ln(yh + eps W), the fit's
 * own residual on frames it did not see. It is not an estimate of the
 * result's log-RMSE over every entry: a sum of K LEDs averages its terms'
 * errors, and on btf eval --preset tiny (4 folds, 160 4L fits) the truth
 * was 0.3-0.5x the frame residual for single LEDs and 1-30x for sums;
 * it flags a fit the basis cannot explain (btf_logfit_flags). NaN (and 0
 * steps held) when there are fewer than 3 steps or no held reading. Cost:
 * one MAP fit of the kept rows, without the posterior. */
typedef struct btf_logmux_heldout {
  int steps_held;
  long readings;
  double frame_log_rmse;
  double level;         /* the held-out fit's level */
} btf_logmux_heldout_t;
int btf_logmux_heldout(const btf_logbasis_t *lb, const btf_rig_t *rig,
                       const btf_logmux_rows_t *rows, int rows_per_step, const float *Y,
                       const uint8_t *mask, int n_tx, double lambda, int every,
                       btf_logmux_heldout_t *out, btf_error_t *err);

/* Quality flags of a log fit (logresult.c), one rule each, every warning
 * naming its cause and number:
 *  - level outside [1/2, 2]: the sample reads that many times the
 *    training's brightness (fitted at its level, btf_logbasis_fit_mux_leveled);
 *  - more than 1% of the result's entries clamped (at the cap or the floor);
 *  - more than 10% of the texels stopped at the iteration cap;
 *  - with a calibrated estimate est (btf_logest_t below, of this
 *    schedule), an estimated log-RMSE above BTF_LOGFIT_WARN_EST x the
 *    reference's: a result within 2x of the in-class one is the target;
 *  - else a held-out frame log residual above BTF_LOGFIT_WARN_HELDOUT: the
 *    basis does not explain frames it did not see (in class at `tiny` it
 *    stays at or below 1.3 on every code and n_s of btf eval, 4 folds);
 *  - else, with a reference residual est->r0, a residual above
 *    BTF_LOGFIT_WARN_REF x r0: at `tiny` (btf eval's unknown.md, 3 folds)
 *    every scan within 2x of the in-class log-RMSE read 1.26-1.91x its
 *    reference, every scan beyond it 4.8-37x (a backstop should the
 *    calibration's c be off);
 *  - more than 0.1% of the captured entries still saturated after the
 *    retakes (sat_frac; NaN: not known), the capture's own flag.
 * info, ho or est NULL skips their rules (a relative fit has none). Writes
 * them as strings into warnings (a JSON array; NULL: only counted) and
 * returns how many. */
#define BTF_LOGFIT_WARN_HELDOUT 1.5
#define BTF_LOGFIT_WARN_REF 3.0
#define BTF_LOGFIT_WARN_EST 2.0
struct json_t;
typedef struct btf_logest btf_logest_t;
/* 1 where the first rule above fires, the "sample outside the basis"
 * headline (est may be NULL: the residual rules alone); what btfd's
 * fallback extension asks of a scan's frames (docs/quality.md). */
int btf_logfit_outside(const btf_logmux_heldout_t *ho, const btf_logest_t *est);
int btf_logfit_flags(const btf_logmux_info_t *info, const btf_logmux_heldout_t *ho,
                     const btf_logest_t *est, double sat_frac, long retakes, int n_lv, int n_tx,
                     struct json_t *warnings);

/* ---- calibrated estimate of a log fit's log-RMSE (logest.c) --------------
 * The held-out frame residual r (btf_logmux_heldout) is the fit's error on
 * frames it did not see, not on every entry: a sum of K LEDs averages its
 * terms' errors, and bright entries rule a frame. Per schedule it maps to
 * the result's log-RMSE as
 *   est(r) = sqrt(e0^2 + c^2 (r^2b - r0^2b)),  est = e0 for r <= r0,
 * anchored at a reference: a training leather captured through the
 * schedule, whose true log-RMSE e0 and residual r0 are known (in class,
 * the error is the basis's and the noise's floor, not the residual's).
 * c comes from calibration samples of other classes scanned the same way
 * (simscan/simscan.h btf_simscan_calibrate): the geometric mean of each one's
 * c, over those at least BTF_LOGEST_MIN_SPREAD x the reference in both
 * error and residual; with none, c = BTF_LOGEST_C0. b is fixed: fitted by
 * hand on btf eval --preset tiny (3 folds, 24 scans of every set), where
 * b = 0.85 and a per-fold c (3.7-4.9) put every scan within 0.78-1.82x of
 * its true log-RMSE; b in 0.7-0.9 did as well, 1.0 missed 2x on 9 of 24.
 * The estimate names what a scan's frames say; a sample whose error does
 * not show in frames the basis predicts (an error the schedule's patterns
 * cannot see) is beyond it. */
#define BTF_LOGEST_MAX_K 12
struct btf_logest {
  double e0, r0;  /* the reference's true log-RMSE and held-out residual */
  double c, b;
  int n_cal;      /* calibration samples that set c (0: c = BTF_LOGEST_C0) */
  /* The reference on prefixes of the schedule (a scan's first k steps:
   * what a live estimate or an early-stopped result stands on), k
   * ascending, n_k 0 when not recorded. In class the error falls with the
   * rows, which the residual alone hardly shows: the anchor moves with it. */
  int n_k, k[BTF_LOGEST_MAX_K];
  double e0k[BTF_LOGEST_MAX_K], r0k[BTF_LOGEST_MAX_K];
};
#define BTF_LOGEST_B 0.85
#define BTF_LOGEST_C0 4.0
#define BTF_LOGEST_MIN_SPREAD 1.5
/* n calibration points (r[i], e[i]); BTF_EINVAL when e0 or r0 is not
 * positive and finite. Points that are non-finite or too close to the
 * reference are skipped (not an error). */
int btf_logest_fit(double e0, double r0, const double *r, const double *e, int n,
                   btf_logest_t *out, btf_error_t *err);
/* The same with each point against its own anchor (e0i[i], r0i[i]), both
 * or neither NULL (NULL: e0, r0 for all): a calibration sample whose scan a
 * rig-time budget cut at another step count than the reference's full
 * schedule is compared with the reference at that count (btf_logest_at of
 * its prefixes). out's e0, r0 are the given ones; a point whose anchor is
 * not positive and finite is skipped. */
int btf_logest_fit_anchored(double e0, double r0, const double *r, const double *e,
                            const double *e0i, const double *r0i, int n, btf_logest_t *out,
                            btf_error_t *err);
/* est(r); NaN for a model without a reference or a non-finite r. */
double btf_logest_apply(const btf_logest_t *m, double r);
/* The fewest steps a live estimate (the held-out check on a prefix) stands
 * on: d rows of n_cam per step for the fit, and 5 steps so that one is held
 * out: max(5, ceil(d / n_cam)). */
int btf_logest_min_steps(int d, int n_cam);
/* The model for a result of the schedule's first `steps` steps: e0 and r0
 * interpolated linearly in the step count between the recorded prefixes
 * (clamped to the first and last: before the first there is no live
 * estimate, past the last the full schedule's); m itself when it has no
 * prefixes. */
btf_logest_t btf_logest_at(const btf_logest_t *m, int steps);
/* The calibration a result of `steps` steps is read with, for a scan whose
 * default schedule of n_default steps may have been extended (btfd's
 * fallback, docs/quality.md): ext (the union's, calibrated at the budget's
 * cut) once a step past n_default is in and ext has a reference, else def.
 * A scan the budget left at the default's steps took exactly the default
 * schedule's frames, which def measured. ext may be NULL (not extended). */
const btf_logest_t *btf_logest_pick(const btf_logest_t *def, const btf_logest_t *ext,
                                    int steps, int n_default);
/* The full schedule's log-RMSE predicted from a prefix of `steps` steps
 * whose residual is r: the reference's full-schedule error, plus the
 * sample's excess over the reference at that prefix, held as it is:
 *   sqrt(e0^2 + c^2 max(0, r^2b - r0(steps)^2b)).
 * In class it is e0, so est / final is the reference's own curve e0(k)/e0;
 * out of the basis the excess rules both and the ratio nears 1: more of
 * the same frames would not help. NaN as btf_logest_apply. */
double btf_logest_final(const btf_logest_t *m, int steps, double r);
/* The stop on the predicted gain (btfd's stop_gain, btf eval's "gain < g"
 * rows): 1 when a prefix's estimate est is within (1 + g) of full, its
 * btf_logest_final; 0 when either is NaN. */
int btf_logest_gain_reached(double est, double full, double g);

/* ---- log models in the factorised file (logfile.c) ----------------------- */
/* The log basis travels as a factorised EXR whose meta holds kind
 * "log-svd", the eps and the per-row reference. rig_from: any stored BTF
 * of the database, for the geometry. */
int btf_logbasis_to_factor(const btf_logbasis_t *lb, const char *rig_from, btf_factor_t *f,
                           btf_error_t *err);
/* The same for a rig in hand (btfd's default log basis). */
int btf_logbasis_to_factor_rig(const btf_logbasis_t *lb, const btf_rig_t *rig, btf_factor_t *f,
                               btf_error_t *err);
/* Returns 1 if f is a log basis (and fills lb), 0 if not, < 0 on error. */
int btf_logbasis_from_factor(const btf_factor_t *f, btf_logbasis_t *lb, btf_error_t *err);
/* Reads a log basis that a fit can use: of this rig (BTF_EMISMATCH), a
 * log-SVD basis that records its training column count and brightest entry
 * (BTF_EINVAL, naming the command that fixes it), or the file's read error.
 * btf reconstruct --log-basis and btfd check a log basis with it. */
int btf_logbasis_load(const char *path, const btf_rig_t *rig, btf_logbasis_t *lb,
                      btf_error_t *err);

/* A factorised log-model result (btf reconstruct --log-basis --out R.exr):
 * the basis part holds [U | A] (n_lv x (d + r)), the coefficients [z ; C]
 * ((d + r) x n_tx: z the log-basis fit, C = -gamma B with A B the rank-r
 * posterior log-variance), meta kind "log-svd result" with log_eps,
 * log_cap, log_d (= d) and log_ref (n_lv). Entry (l, j) is
 *   max(0, (ref_l + eps) exp(clamp(U_l z_j, lo_l, hi_l) + min(0, A_l C_j)) - eps),
 * lo_l = ln(eps / (ref_l + eps)), hi_l = ln((cap + eps) / (ref_l + eps)):
 * the clamped fit, lowered by the shrink (never raised). */
typedef struct btf_logresult {
  int d_model;
  double eps, cap;
  float *ref;
} btf_logresult_t;
/* 1 if f is a log-model result (lr filled), 0 if not, < 0 on error. */
int btf_logresult_from_factor(const btf_factor_t *f, btf_logresult_t *lr, btf_error_t *err);
void btf_logresult_free(btf_logresult_t *lr);
/* Rows lv0 .. lv0 + n - 1 of the result, out n x n_tx. */
int btf_logresult_rows(const btf_factor_t *f, const btf_logresult_t *lr, int lv0, int n,
                       float *out, btf_error_t *err);
/* Rows lv0 .. lv0 + n - 1 (n x n_tx into out) of what a result predicts
 * (score.c): lr from btf_logresult_from_factor for a log-model result, NULL
 * for U V. The one rule every picture and score of a result uses.
 * BTF_EINVAL for a bare basis, BTF_ERANGE for rows outside it. */
int btf_result_rows(const btf_factor_t *f, const btf_logresult_t *lr, int lv0, int n,
                    float *out, btf_error_t *err);

/* A result (U V, with coefficients) against a stored BTF, streamed by view:
 * B^ = U V is expanded one view at a time (score.c), so a `paper` result is scored in
 * the memory of one view beside the truth's median sample. median(truth)
 * (the metrics' eps) is taken over every median_stride-th view, 1 when the
 * BTF has at most 2^26 entries (then the truth is read once). BTF_EINVAL
 * for a bare basis, BTF_EMISMATCH for another geometry. */
int btf_score_stored(const btf_factor_t *f, const char *truth, btf_metrics_t *m,
                     int *median_stride, btf_error_t *err);

/* ---- reconstruction from sparse multiplexed samples (paper Eq. 6) --------
 * The measurement operator comes as rows: sample (rot, pat)
 * and camera cam give a = sum_led P[pat,led] U[lv(rot,cam,led),:] (length d)
 * and an image y (n_tx). A is m x d, Y is m x n_tx, float32 row-major.
 * Solved: V = argmin ||A V - Y||^2 + ||lambda Sigma^-1 V||^2 (BTF_RECON_PLAIN)
 * as Tikhonov on A Sigma (V = Sigma Z) through the float64 SVD of A Sigma;
 * or, per column j, with relative row weights w_ij (BTF_RECON_RELATIVE),
 * see recon.c for the model, the weights, the prior scaling and the
 * measured ablation. Result V is d x n_tx float32, B^ = U V.
 * Returns 0; BTF_EINVAL (bad sizes), BTF_ENUMERIC (a non-finite A entry,
 * sigma <= 0, or a non-finite Y entry without mask_nonfinite), BTF_ENOMEM.
 * A column whose rows are all masked gets V = 0 (counted in info). */
enum btf_recon_weighting { BTF_RECON_PLAIN = 0, BTF_RECON_RELATIVE = 1 };
typedef struct btf_recon_opts {
  int weighting;        /* BTF_RECON_PLAIN (Eq. 6) or BTF_RECON_RELATIVE */
  double lambda;        /* >= 0: fixed; < 0: chosen (GCV for PLAIN, held-out
                           samples for RELATIVE; see recon.c) */
  int irls_iter;        /* RELATIVE: reweighting passes with w = 1/max(A v, eps) */
  int robust;           /* RELATIVE: the weight model for measured data
                           (robust.c): the first pass leaves y <= 0 out, and
                           each reweighting pass (irls_iter of them, at least
                           1) multiplies w by the biweight of the asinh
                           residual, so a hot, negative or off-scale reading
                           is rejected (counted in info.n_rejected) */
  double floor_rel;     /* eps = floor_rel * median(Y); <= 0 means 1e-3 */
  const float *row_noise; /* robust: m, or NULL: each row's noise SD at zero signal
                           (btf_frame_t.noise_sd); its floor is max(eps, noise) */
  double rcond;         /* singular values of A Sigma below rcond * s_max are
                           dropped (minimum-norm limit); <= 0 means 1e-12 */
  int mask_nonfinite;   /* 0: NaN/Inf in Y is BTF_ENUMERIC; 1: masked */
  int rows_per_sample;  /* RELATIVE, lambda < 0: rows of one sample (n_cam),
                           held out together by the cross-validation; 0: 1 */
  int nonneg_weights;   /* RELATIVE: weight from the measured y (1) or 1 (0)
                           in the first pass; default 1 */
  const float *nonneg_U; /* RELATIVE: the basis U (nonneg_n_lv x d); if set,
                           rows where U v < 0 are pulled to 0 (see recon.c) */
  int nonneg_n_lv;
  int nonneg_iter;      /* active-set passes (0: 3) */
  double nonneg_gamma;  /* weight of a negative row relative to a measured
                           one; <= 0 means 1 */
} btf_recon_opts_t;
void btf_recon_opts_default(btf_recon_opts_t *o);

/* The reconstruction the product uses (`btf reconstruct`, btfd's final
 * solve, `btf eval` paradigm 4): the options the ablation in recon.c
 * supports, in one place so that an improvement reaches every caller.
 * multiplexed: the code lights more than one LED per pattern. U (n_lv x d)
 * is the basis, kept for the non-negativity passes (not copied). */
void btf_recon_opts_product(btf_recon_opts_t *o, const float *U, int n_lv, int d,
                            int multiplexed);

typedef struct btf_recon_info {
  double lambda;        /* the lambda used */
  double gcv;           /* GCV value at lambda (PLAIN), NaN otherwise */
  double s_max, s_min;  /* extreme kept singular values of A Sigma */
  double kappa;         /* s_max / smallest singular value (Inf if rank < d) */
  int rank;             /* singular values kept */
  size_t n_masked;      /* Y entries given weight 0 */
  int n_empty_cols;     /* columns with every row masked (V = 0) */
  long n_fallback;      /* per-column systems re-solved by QR (ill-conditioned) */
  size_t n_rejected;    /* robust: live Y entries weight 0 after the last pass */
} btf_recon_info_t;

/* mask: m x n_tx bytes (0 = masked) or NULL. sigma: d positive values or NULL
 * (identity prior). V: d x n_tx, caller-allocated. info may be NULL. */
int btf_recon_solve(const float *A, int m, int d, const float *Y, int n_tx,
                    const uint8_t *mask, const float *sigma, const btf_recon_opts_t *o,
                    float *V, btf_recon_info_t *info, btf_error_t *err);

/* Prior in the basis's own relative metric: given coefficients Vt (d x n)
 * of training texels (e.g. btf_project_weighted of training BTFs), each
 * column normalised to unit norm, sigma_out[k] = RMS over columns of row k
 * (floored at 1e-6 * max). Columns of norm 0 or non-finite are skipped. */
int btf_recon_prior_relative(const float *Vt, int d, int n, float *sigma_out,
                             btf_error_t *err);


/* ---- online accumulator (solver/online.c) ---------------------------------
 * Frames (one sample: n_rows = n_cam rows of A and images) are folded in as
 * they arrive: G = Sigma A^T A Sigma (d x d) and H = Sigma A^T (M o Y)
 * (d x n_tx), both float64. Masked entries are zeroed in H and removed from
 * their column's Gram at solve time (a per-column system; see online.c).
 * preview: plain Eq. 6 from G, H (eigendecomposition of G, float64).
 * predict: A_f V_preview against y_f before the frame is added: RMS relative
 * residual over unmasked entries, eps = floor_rel * median of the first
 * frame(s) -- the running error estimate. final: the preview solve, or with
 * keep_frames and RELATIVE weighting, btf_recon_solve on the kept frames. */
typedef struct btf_online btf_online_t;
typedef struct btf_online_opts {
  btf_recon_opts_t recon;  /* weighting, floor, rcond for the final solve */
  int keep_frames;         /* keep rows and images (needed for RELATIVE) */
  int max_rows;            /* capacity hint for kept rows (0: grow) */
  int predict_stride;      /* predict scores columns 0, k, 2k, ... (0/1: all) */
  int flush_rows;          /* rows buffered before G, H are updated (one
                              GEMM per flush; 0: 88 = 8 frames of 11) */
} btf_online_opts_t;
void btf_online_opts_default(btf_online_opts_t *o);
/* sigma NULL: identity prior. lambda >= 0 (a negative lambda is BTF_EINVAL:
 * choose it by btf_recon_solve offline, or on held-out frames). */
int btf_online_create(int d, int n_tx, const float *sigma, double lambda,
                      const btf_online_opts_t *o, btf_online_t **out, btf_error_t *err);
void btf_online_free(btf_online_t *s);
/* a: n_rows x d, y: n_rows x n_tx, mask: n_rows x n_tx or NULL. A frame with
 * non-finite a is refused (BTF_ENUMERIC, nothing added); non-finite y
 * entries are masked. A fully masked frame adds nothing but is counted. */
int btf_online_add_frame(btf_online_t *s, const float *a, int n_rows, const float *y,
                         const uint8_t *mask, btf_error_t *err);
/* Relative RMS residual of the current preview on a frame (not added).
 * Before the first preview the preview is V = 0 (residual ~ 1). */
int btf_online_predict(btf_online_t *s, const float *a, int n_rows, const float *y,
                       const uint8_t *mask, double *rel_rms, btf_error_t *err);
/* Recomputes the preview; V_out (d x n_tx) may be NULL. */
int btf_online_preview(btf_online_t *s, float *V_out, btf_error_t *err);
/* Final solve into V (d x n_tx). */
int btf_online_final(btf_online_t *s, float *V, btf_recon_info_t *info, btf_error_t *err);
/* Counters: rows added, frames added, frames refused/empty. */
void btf_online_counts(const btf_online_t *s, long *rows, long *frames, long *empty);

#endif
