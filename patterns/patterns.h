/* patterns.h — multiplexing codes, sample selection and schedules.
 *
 * Model (DESIGN §1): a code P is n_pat x n_led, float 0/1, row-major, one row
 * per pattern (the LEDs lit together). Patterns act per view, M = I ⊗ P. A
 * sample is (rotation, pattern); all n_cam cameras expose at once, so one
 * sample gives n_cam rows of A = S M U Σ:
 *   row(rot, cam, p) = (Σ_led P[p,led] U[lv(rot,cam,led), :]) ∘ sigma
 * The selection S picks n_s distinct samples out of n_rot * n_pat.
 *
 * Conditioning figure (both selection methods optimise and report the same
 * one, so they can be compared). With m = n_s * n_cam rows, μ_1 >= μ_2 >= ...
 * the eigenvalues of AᵀA and r = min(m, d):
 *   κ_λ = sqrt((μ_1 + λ²) / (μ_r + λ²))
 * For m >= d this is exactly κ([A; λI]), the matrix the Tikhonov solve of
 * paper Eq. 6 factors (A = SMUΣ, V = ΣZ). For m < d, κ([A; λI]) would be
 * sqrt((μ_1+λ²)/λ²) whatever the rows are (d-m eigenvalues are exactly 0),
 * a useless objective; there κ_λ is κ([Aᵀ; λI]), the conditioning of the
 * m x m system A Aᵀ + λ²I that the minimum-norm Tikhonov solve
 * Z = Aᵀ(AAᵀ + λ²I)⁻¹Y factors. It measures redundancy among the rows taken,
 * and stays finite for duplicated rows. λ = 0 gives the plain κ (Inf when
 * rows are dependent). See select.c for λ's default.
 *
 * All functions return 0 or a negative code (core.h); err may be NULL.
 */
#ifndef BTF_PATTERNS_H
#define BTF_PATTERNS_H

#include "core/core.h"

#include <stdint.h>

/* ---- codes (codes.c) ------------------------------------------------------ */
enum btf_code_kind {
  BTF_CODE_IDENTITY = 1,  /* one LED per pattern */
  BTF_CODE_QR = 2,        /* cyclic quadratic-residue S-matrix, prime p ≡ 3 mod 4 */
  BTF_CODE_SYLVESTER = 3, /* S-matrix from the Sylvester Hadamard matrix, 2^k-1 */
  BTF_CODE_KLIMIT = 4,    /* circulant, exactly K LEDs per pattern */
  BTF_CODE_ARC = 5        /* K azimuthal neighbours of one LED ring per pattern */
};

typedef struct btf_code {
  int kind;
  int n_pat, n_led;
  int order;   /* S-matrix order before columns were dropped (n_led otherwise) */
  int k_max;   /* most LEDs lit in one pattern */
  float *P;    /* n_pat * n_led, row-major, 0/1; owned (btf_free) */
  char name[64];
} btf_code_t;

/* Identity: n_led patterns, one LED each. κ = 1. */
int btf_code_identity(int n_led, btf_code_t *c, btf_error_t *err);
/* QR S-matrix of prime order p ≡ 3 mod 4 (p >= n_led), first row the
 * indicator of {0} ∪ {quadratic residues}, cyclic shifts below; the last
 * p - n_led columns dropped. p rows. */
int btf_code_qr(int p, int n_led, btf_code_t *c, btf_error_t *err);
/* Sylvester S-matrix of order n = 2^k - 1 (n >= n_led): S[i][j] = 1 iff
 * popcount((i+1) & (j+1)) is odd; the last n - n_led columns dropped. */
int btf_code_sylvester(int n, int n_led, btf_code_t *c, btf_error_t *err);
/* The smallest S-matrix order >= n_led among QR primes ≡ 3 mod 4 and 2^k-1
 * (QR preferred on a tie, i.e. at the Mersenne primes 7, 31, 127, ...),
 * columns dropped as above. Dropping the last n - n_led columns keeps
 * PᵀP = ((n+1)/4)(I + J) exactly (a principal block of SᵀS), so
 * κ(P) = sqrt(n_led + 1) <= sqrt(n + 1); what is lost is the constant row
 * weight: rows then light between (n+1)/2 - (n - n_led) and (n+1)/2 LEDs. */
int btf_code_smatrix(int n_led, btf_code_t *c, btf_error_t *err);
/* Order btf_code_smatrix would choose (0 if none below 2^20). */
int btf_code_smatrix_order(int n_led);
/* Power-limited code: n_led x n_led circulant, row i lights LEDs
 * (j + i) mod n_led for j in a K-subset J, so every row lights exactly K
 * LEDs and every LED is lit in exactly K patterns. J is chosen by a seeded
 * search that maximises min_ω |Σ_{j∈J} e^{-2πiωj/n}|; the circulant's
 * singular values are exactly those moduli, so κ = K / min_ω|.|. Measured
 * at n_led 198, seed 7: κ = 1 (K 1), 2 (2), 5 (5), 13.2 (20), 19.5 (50),
 * 44.2 (100); the S-matrix at 100 on has √199 = 14.1, so for K near
 * (n+1)/2 prefer btf_code_smatrix. */
int btf_code_klimited(int n_led, int K, uint64_t seed, btf_code_t *c, btf_error_t *err);
/* Arc code: pattern i lights LED i and the K - 1 LEDs after it in azimuth
 * on its ring (LEDs whose inclinations are within 0.5 degrees), wrapping
 * round the ring; a ring of fewer than K LEDs is filled up with the LEDs
 * nearest LED i by angle. Duplicate sets are dropped, so n_pat <= n_led and
 * every pattern lights exactly K LEDs. Neighbours at one inclination see
 * nearly the same reflectance, so an arc acts as one K times brighter LED:
 * K times the photons for a little azimuthal detail, and a dark grazing
 * direction is summed with dark neighbours instead of hidden under a
 * highlight as the spread-out circulant codes hide it (codes.c has the
 * measurement). κ(P) may be Inf; what selection needs is κ of S M U Σ.
 * BTF_EINVAL (no rig), BTF_ERANGE (K outside 1..n_led), BTF_ENOMEM. */
int btf_code_arc(const btf_rig_t *rig, int K, btf_code_t *c, btf_error_t *err);
void btf_code_free(btf_code_t *c);

/* Codes by name, as `btf plan --code` and btfd's [defaults] code = take
 * them: "smatrix" (btf_code_smatrix), "identity", "klimit:K"
 * (btf_code_klimited, seed 7 as measured above) or "arc:K" (btf_code_arc),
 * K a whole number of LEDs >= 1. btf_code_spec_check checks the name alone,
 * and K <= n_led when n_led > 0 (a config file is checked before its rig is
 * known); btf_code_from_spec checks it against rig's LEDs and builds the
 * code. BTF_EINVAL naming the spec on a bad name. */
int btf_code_spec_check(const char *spec, int n_led, btf_error_t *err);
int btf_code_from_spec(const char *spec, const btf_rig_t *rig, btf_code_t *c, btf_error_t *err);
/* κ(P) from the singular values (float64 LAPACKE_dgesdd); Inf if singular. */
double btf_code_kappa(const btf_code_t *c);

/* ---- selection (select.c) ------------------------------------------------- */
typedef struct btf_sample {
  int rot, pat;
} btf_sample_t;

enum btf_select_method {
  BTF_SELECT_EXCHANGE = 0, /* paper §3: random start, random exchanges on κ */
  BTF_SELECT_FAST = 1      /* block A-optimal greedy (Woodbury), then guided exchanges */
};

/* FAST's greedy criterion. A-optimal (min trace (λ²I + AᵀA)⁻¹) weighs the
 * weak directions that decide κ; D-optimal (max log det) is blind to Σ for
 * λ -> 0 (det(AᵀA) = det(Σ)² det(UᵀMᵀSᵀSMU)), measured worse on κ. */
enum btf_select_greedy { BTF_GREEDY_A = 0, BTF_GREEDY_D = 1, BTF_GREEDY_BAYES = 2 };
/* BTF_GREEDY_BAYES, the expected-error design (design.c's btf_expected_error
 * is its figure): the block greedy on the Bayesian A-criterion of the rows
 * (P U) ∘ sigma, trace(diag(sigma²) (λ²I + AᵀA)⁻¹). With sigma the
 * training's singular values over prior_n columns (coefficient spread s_k =
 * sigma_k / sqrt(prior_n), as the log fit's prior) and λ = ν sqrt(prior_n)
 * for a relative noise ν per row, that is (ν²)⁻¹ times the posterior's
 * summed variance of z: the expected squared error of the fit, over the
 * entries, up to n_lv. κ is not looked at: FAST's exchange on κ_λ, which
 * would trade the design back for conditioning, is skipped, and λ must be
 * given (> 0). */

typedef struct btf_select_stats {
  double lambda;        /* λ used */
  double kappa;         /* κ_λ of the result (also *kappa_out) */
  double kappa_plain;   /* κ with λ = 0 over the r = min(m,d) values (Inf if dependent) */
  double kappa_greedy;  /* FAST: κ_λ after the greedy phase; EXCHANGE: of the random start */
  double time_s, time_greedy_s;
  long trials, accepted;
  int converged;        /* 1 if max_stall rejections in a row ended the exchange */
  int timed_out;        /* 1 if time_limit_s ended it (the result then depends on the
                           machine's speed) */
} btf_select_stats_t;

typedef struct btf_select_opts {
  int method;           /* enum btf_select_method */
  uint64_t seed;
  double time_limit_s;  /* wall limit of the whole call; <= 0: none */
  double lambda;        /* >= 0: absolute λ; < 0: automatic, see lambda_rel */
  double lambda_rel;    /* automatic λ = lambda_rel * sqrt(n_s ‖C‖_F² / (n_cand d)),
                           the RMS singular value a selection of n_s average
                           candidates would have; default 1e-3 */
  long max_trials;      /* exchange trials cap; <= 0: none */
  long max_stall;       /* rejections in a row that count as converged;
                           <= 0: min(n_s * (n_cand - n_s), 5000), the
                           number of distinct swaps capped */
  int greedy;           /* FAST's greedy criterion: BTF_GREEDY_A (default) or _D */
  const unsigned char *rot_allowed; /* n_rot flags, NULL = all: samples only at rotations
                           flagged non-zero (a turntable budget: fewer or closer
                           rotations, less travel). λ's automatic scale still counts
                           every candidate. Fewer allowed candidates than n_s:
                           BTF_ERANGE (none allowed: BTF_EINVAL) */
  const float *lv_gain;  /* n_lv, NULL = none: select for the log model, whose
                           measurement of a pattern is ln sum_l P_l x_l, not a
                           sum of rows. Its row at the prior (x_l = g_l, the log
                           basis's ref + eps) is sum_l P_l g_l u_l / sum_l P_l
                           g_l: a term counts by its predicted share of the sum,
                           so a dark LED beside a bright one adds little (see
                           docs on 4L). All > 0 and finite. */
  btf_select_stats_t *stats; /* optional out */
} btf_select_opts_t;
void btf_select_opts_default(btf_select_opts_t *o);

/* Picks n_s distinct samples. U: n_lv x d row-major (rig layout), sigma: d
 * (NULL = ones). out: n_s samples, sorted by (rot, pat). kappa_out may be
 * NULL. Memory: the candidate rows, n_rot*n_pat*n_cam*d doubles (27 MB at
 * `small`, 215 MB at `paper`), twice that for FAST's A-optimal greedy.
 * Time: the limit bounds the exchange; FAST's greedy phase always runs to
 * the end first (0.7-2.4 s at `small`, n_s 12-50), the rest of the budget
 * goes to exchanges. */
int btf_select(const btf_rig_t *rig, const float *U, const float *sigma, int d,
               const btf_code_t *code, int n_s, const btf_select_opts_t *o,
               btf_sample_t *out, double *kappa_out, btf_error_t *err);
/* κ_λ (above) of a given selection; lambda < 0 means the automatic λ for
 * these n_s (o's lambda_rel default). kappa_plain may be NULL. */
int btf_select_kappa(const btf_rig_t *rig, const float *U, const float *sigma, int d,
                     const btf_code_t *code, const btf_sample_t *s, int n_s,
                     double lambda, double *kappa, double *kappa_plain,
                     btf_error_t *err);
/* Builds the rows of A for the given samples (n_s*n_cam x d, float64,
 * row (i*n_cam + cam)), e.g. for an independent check. */
int btf_select_rows(const btf_rig_t *rig, const float *U, const float *sigma, int d,
                    const btf_code_t *code, const btf_sample_t *s, int n_s,
                    double *A, btf_error_t *err);

/* Selection in the relative metric: btf_select optimises
 * κ of the rows as they are, so bright rows dominate and the dark, shadowed
 * light/view rows that decide the relative error stay unsampled. Passing
 * U_out = diag(b)^-power U instead of U, b_l = |U[l,0]| (the basis's first
 * column predicts row brightness; floored at 1e-3 of its median), makes
 * btf_select optimise the conditioning of the relatively weighted system.
 * power 0.5 is what recon.c's ablation measured best (power 1 over-weights
 * the darkest rows). Reconstruct with the unscaled U. U_out may equal U.
 * BTF_EINVAL (bad sizes, power outside [0, 4]), BTF_ENUMERIC (non-finite
 * U[:,0], or zero on half the rows). */
int btf_select_relative_basis(const float *U, int n_lv, int d, double power, float *U_out,
                              btf_error_t *err);

/* ---- expected error (design.c) --------------------------------------------
 * What a selection is expected to cost in error, from the basis prior and
 * the camera's noise, rather than κ alone (Bayesian A-optimal design).
 *
 * Model: the log fit (solver.h btf_logmux_*), linearised at the prior
 * (every row at its training median, z = 0): a step's reading of camera
 * view v is y = sum_l P_l g_l exp(u_l z), g_l = lv_gain (the log basis's
 * ref + eps), so ln y ≈ ln y0 + j z with y0 = sum_l P_l g_l and the row
 * j = sum_l P_l g_l u_l / y0 (btf_select's log rows). Truth: z ~ N(0, S²),
 * S = diag(sigma / sqrt(prior_n)) (prior_n <= 0: sigma), the training's
 * spread; each row's reading has relative noise sd ν_r. The fit is the MAP
 * z^ = argmin |J z - ln y|² + λ_f² |S⁻¹ z|² (λ_f: the relative residual
 * the fit assumes, solver.h btf_logfit_opts_t lambda). Then with M = JᵀJ +
 * λ_f² S⁻², z^ - z = M⁻¹(Jᵀn - λ_f² S⁻² z) and, G = UᵀU / n_lv,
 *   ms_noise = tr(G M⁻¹ Jᵀ diag(ν²) J M⁻¹)   (the frames' noise)
 *   ms_prior = λ_f⁴ tr(G M⁻¹ S⁻² M⁻¹)        (the prior's pull on z)
 * are the expected squared log errors per entry, exactly for the linearised
 * model (the unit test checks it by Monte Carlo). The fit's posterior shrink
 * (solver.h btf_logmux_shrink, γ = shrink_gamma, 0: none) lowers each entry
 * by γ v_l, v_l = λ_f² u_l M⁻¹ u_lᵀ its Laplace variance, which adds
 *   ms_shrink = γ² mean_l v_l²
 * (uncorrelated with the rest: z^ - z has mean zero under the prior). Not in it: the basis's
 * own error (add the projection's floor), the nonlinearity away from the
 * prior, clamping. Without lv_gain the rows are the linear model's, (P U)
 * with y0 = 1. All float64; the d x d system by Cholesky.
 * Returns 0 and the figures; ms = +Inf where M is singular (λ_f = 0 and the
 * rows do not span z: the fit leaves directions undetermined); BTF_EINVAL
 * for bad sizes or a sigma entry <= 0 or not finite, a row_sd entry < 0 or
 * not finite, λ_f < 0 or γ < 0; BTF_ERANGE for a sample outside the code or rig;
 * BTF_ENOMEM. */
typedef struct btf_expected {
  double ms_noise, ms_prior, ms_shrink, ms; /* per entry, in ln units²; ms = their sum */
} btf_expected_t;
int btf_expected_error(const btf_rig_t *rig, const float *U, const float *sigma, int d,
                       double prior_n, const float *lv_gain, const btf_code_t *code,
                       const btf_sample_t *s, int n_s, const double *row_sd, double noise_sd,
                       double fit_lambda, double shrink_gamma, btf_expected_t *out,
                       btf_error_t *err);

/* ---- schedules (schedule.c, DESIGN §3) ------------------------------------
 * A schedule is what the rig executes: steps {rotation, pattern,
 * exposures_s[]} in order. Steps are grouped by rotation, rotations visited
 * along the shortest turntable path from the home position 0° (the table is
 * assumed to turn either way without a cable limit, so travel between two
 * angles is their circular distance; see btf_sched_order), patterns in
 * increasing index within a rotation; in passes (opts.passes) that path is
 * walked there and back, each pass a share of every rotation's patterns.
 *
 * Exposure hook: the camera model (sim/, another module) plans brackets. Until
 * it is wired in, btf_sched_opts_t.exposure is NULL and every step gets the
 * single fixed_exposure_s. When set, it is called once per step with the
 * sample and the code and fills up to BTF_SCHED_MAX_EXP exposures; the
 * intended planner predicts the brightness of the sample's rows from the
 * basis (row of SMU times a prior coefficient) and brackets from the camera's
 * full well and read noise. Timing hook likewise: opts.step_time NULL uses
 * the placeholder model below (readout, LED switch, turntable speed + settle).
 */
#define BTF_SCHED_MAX_EXP 16
typedef struct btf_sched_step {
  int rot, pat;
  int n_exp;
  double exposures_s[BTF_SCHED_MAX_EXP];
  /* The predicted brightest value and low quantile of the step's images
   * (sim.h's auto exposure meters the sample against them); NaN when the
   * schedule has none (a hand-made one: the exposures then stand). */
  double pred_max, pred_low;
} btf_sched_step_t;

typedef struct btf_schedule {
  uint64_t rig_fp, basis_fp;   /* btf_rig_fingerprint, btf_sched_basis_fingerprint */
  int n_led, n_rot, n_pat;
  double *rot_deg;             /* n_rot; owned */
  char code_name[64];
  float *P;                    /* n_pat x n_led 0/1 (written as LED lists); owned */
  double lambda, kappa;
  int n_steps;
  btf_sched_step_t *steps;     /* owned */
  double predicted_s;          /* predicted acquisition time */
} btf_schedule_t;

/* The measurement rows of the log-basis fit (solver.h btf_logmux_rows_t)
 * for steps[0..n) of s (steps NULL: the first n), n_cam rows per step in
 * camera order, each the step pattern's lit LEDs of that view at their
 * level: the row order of the steps' frames. Allocated here, freed by
 * btf_sched_logmux_rows_free. BTF_EINVAL for a step outside s, BTF_ENOMEM. */
struct btf_logmux_rows;
int btf_sched_logmux_rows(const btf_schedule_t *s, const btf_rig_t *rig, const int *steps, int n,
                          struct btf_logmux_rows *rows, btf_error_t *err);
void btf_sched_logmux_rows_free(struct btf_logmux_rows *rows);

/* exposures_s: room for BTF_SCHED_MAX_EXP; *n_exp set to 1..that. 0 or an error code. */
typedef int (*btf_sched_exposure_fn)(void *user, const btf_rig_t *rig, const btf_code_t *code,
                                     int rot, int pat, double *exposures_s, int *n_exp);
/* The step's predicted brightness (pred_max, pred_low), called before the
 * exposure hook; both finite and > 0, or an error code. */
typedef int (*btf_sched_brightness_fn)(void *user, const btf_rig_t *rig, const btf_code_t *code,
                                       int rot, int pat, double *pred_max, double *pred_low);
/* Seconds the rig needs for step (prev NULL for the first, from home 0°). */
typedef double (*btf_sched_time_fn)(void *user, const btf_rig_t *rig,
                                    const btf_sched_step_t *prev, const btf_sched_step_t *step);

typedef struct btf_sched_opts {
  btf_sched_exposure_fn exposure;  /* NULL: one fixed_exposure_s per step */
  void *exposure_user;
  btf_sched_brightness_fn brightness; /* NULL: steps without a prediction */
  void *brightness_user;
  double fixed_exposure_s;         /* default 0.1 s */
  btf_sched_time_fn step_time;     /* NULL: the placeholder model: */
  void *step_time_user;
  double readout_s;                /* per exposure, default 0.05 s (cameras in parallel) */
  double led_switch_s;             /* per step, default 0.01 s */
  double turn_deg_s;               /* turntable speed, default 10 °/s */
  double turn_settle_s;            /* per move, default 1 s */
  int passes;                      /* turntable passes, default 1 (<= 1: one). With P > 1
                                      the route is walked P times, back and forth; pass p
                                      takes patterns p, p+P, ... (ascending) of each
                                      rotation, so the end of the first pass has seen
                                      every rotation. Costs about a route's moves per
                                      extra pass; buys prefixes that cover the dome (an
                                      early stop on the estimate, quality.md). */
} btf_sched_opts_t;
void btf_sched_opts_default(btf_sched_opts_t *o);

/* FNV-1a over d, n_lv and the bits of U and sigma (NULL: ones). */
uint64_t btf_sched_basis_fingerprint(const float *U, int n_lv, int d, const float *sigma);
/* Order in which to visit rotations: the n distinct indices in rots[] (any
 * order, duplicates ignored) rewritten as the visiting order; returns the
 * count and the travel in degrees in *travel_deg. Exact: the optimal open
 * path from 0° over points on a circle turns back at most once, so it is one
 * of 2(n+1) "go one way to a split point, come back, go the other way". */
int btf_sched_order(const btf_rig_t *rig, int *rots, int n, double *travel_deg);
/* Builds the schedule for the selection (samples in any order). */
int btf_sched_build(const btf_rig_t *rig, const btf_code_t *code, const btf_sample_t *s,
                    int n_s, double lambda, double kappa, uint64_t basis_fp,
                    const btf_sched_opts_t *o, btf_schedule_t *out, btf_error_t *err);
void btf_sched_free(btf_schedule_t *s);
/* out = a's steps, then b's: one schedule over the union of their codes.
 * out's patterns are a's, then b's where b's code differs (b's steps then
 * index b's rows after a's), so a step still lights the LEDs it did. Both
 * must be for the same rig (rig and basis fingerprints, LEDs, rotations);
 * the code name is "A+B" (A alone when the codes are equal), the predicted
 * time the sum (the caller's timing model gives the real one, turntable
 * moves between the two included). BTF_EMISMATCH, BTF_ENOMEM. The
 * fallback extension (docs/quality.md) appends a second code's steps so. */
int btf_sched_append(const btf_schedule_t *a, const btf_schedule_t *b, btf_schedule_t *out,
                     btf_error_t *err);
/* JSON (written to PATH.tmp, then renamed). */
int btf_sched_write(const char *path, const btf_schedule_t *s, btf_error_t *err);
/* Strict: every key required, no unknown keys, indices in range, LED lists
 * strictly increasing, exposures finite and > 0; errors name the field. */
int btf_sched_read(const char *path, btf_schedule_t *s, btf_error_t *err);
int btf_sched_from_json(const char *text, btf_schedule_t *s, btf_error_t *err);

/* FNV-1a 64 over the rig and basis fingerprints, (n_led, n_rot, n_pat,
 * n_steps) as int32, the pattern matrix's float bits and every step's
 * (rot, pat, n_exp) as int32 and exposures' double bits: ties a merged
 * frame (core btf_frame_t.schedule_fp) to the schedule it was taken for. */
uint64_t btf_sched_fingerprint(const btf_schedule_t *s);

/* Rows of A = S M U (not sigma-scaled, as btf_online_add_frame takes them)
 * for step k of a schedule: a is n_cam x d floats, row cam = sum over LEDs of
 * P[pat, led] * U[lv(rot, cam, led), :]. Sizes checked against rig. */
int btf_sched_rows(const btf_schedule_t *s, const btf_rig_t *rig, const float *U, int d,
                   int step, float *a, btf_error_t *err);

/* ---- expected error, continued (design.c) ---- */
struct btf_cam_model;
struct btf_logbasis;
/* btf_expected_error averaged over the sample rather than taken at its
 * median texel: n_pts texels, the first the median (z = 0), the rest drawn
 * from the prior z ~ N(0, S²) (xorshift from seed: the same everywhere),
 * each linearised at its own values x = (ref + eps) exp(U z) (at most the
 * training's brightest) with its rows' noise from cam at sch's brackets
 * (btf_expected_row_sd). A texel away from the median weighs a pattern's
 * LEDs otherwise and reads darker or brighter, so the rows and their noise
 * are its own; at the median alone the figure read 1.4-1.8x under the
 * simulated error of S-matrix scans at `tiny` (docs/design.md). The
 * components are the means of each point's. */
int btf_expected_error_sample(const btf_rig_t *rig, const struct btf_logbasis *lb,
                              const struct btf_cam_model *cam, const btf_code_t *code,
                              const btf_schedule_t *sch, double fit_lambda, double shrink_gamma,
                              int n_pts, uint64_t seed, btf_expected_t *out, btf_error_t *err);
/* The rows' relative noise sd for btf_expected_error, from the camera
 * model: for steps[0..n) of s (n_cam rows per step, camera order), the
 * reading y0 = sum_l P_l lv_radiance_l (the predicted radiance: the log
 * basis's ref + eps at the sample's level) at each exposure the step holds,
 * shot, dark, read and quantisation noise (model.h btf_cam_var_dn),
 * combined by inverse variance over the exposures it leaves in the linear
 * range (none: the shortest, as a retake would at least give), over y0.
 * BTF_EINVAL for a row predicted <= 0, BTF_ERANGE for a step outside. */
int btf_expected_row_sd(const struct btf_cam_model *cam, const btf_rig_t *rig,
                        const btf_schedule_t *s, int n, const float *lv_radiance,
                        double *row_sd, btf_error_t *err);

#endif
