/* defaults.h — the basis and schedule a scan gets when it names neither.
 *
 * One set per material class (config.h: leather, fabric, metal, broad; a scan's
 * "class", else [defaults] class). Built on first use and cached under
 * STATE/defaults/RIG-FP16-cC-dD-nN-sS[-CLASS]/ (the rig's name and geometry
 * fingerprint, so changing the preset never reuses a stale basis; the
 * training's rank, dims, count and seed; no suffix for leather):
 *   basis.exr                 relative-L2 basis trained on train_count
 *                             synthetic samples of the class (sim/),
 *                             merged to d columns
 *   expo-CODE.json            sim's brightness table of the code's candidate
 *                             samples (rot, pat) over the training samples:
 *                             the prediction the executor meters against
 *   schedule-CODE-nsN-BFP.json
 *                             selection (patterns/ FAST, κ_λ) on the basis
 *                             with fingerprint BFP, each step with its
 *                             predicted brightness and its first bracket
 *   logbasis.exr              log-SVD basis of the same samples (solver/
 *                             logbasis.c), for the final log fit; built only
 *                             when log_basis is asked for (final_fit = log)
 *   SCHEDULE.cal.json         the error estimate's calibration for that
 *                             schedule (solver.h btf_logest_t): training
 *                             sample 0 and simscan/simscan.h's calibration
 *                             samples captured through it, fitted and
 *                             checked as a scan is; with the log basis only
 * Each file is written to a temporary name and renamed, so a crash while
 * building leaves no file that looks complete. Concurrent callers are
 * serialised (one build at a time); progress goes to the log ("defaults").
 */
#ifndef BTFD_DEFAULTS_H
#define BTFD_DEFAULTS_H

#include "daemon/classes.h"
#include "daemon/config.h"
#include "solver/solver.h"

/* For the material class cls (classes.h; NULL: the built-in cfg->cls):
 * n_s <= 0: cfg->n_s, and if that is 0 too, ceil(1.5 d / n_cam). Writes
 * the paths of the (now existing) basis and schedule, and with log_basis
 * non-NULL the log basis's and the schedule's estimate calibration into
 * *est (zeroed when it has none: too few steps); *n_s_used and est may be
 * NULL. */
int btfd_defaults_get(const btfd_config_t *cfg, const btf_rig_t *rig, const btfd_class_t *cls,
                      int n_s, char *basis, size_t basis_len, char *schedule,
                      size_t schedule_len, char *log_basis, size_t log_len, int *n_s_used,
                      btf_logest_t *est, btf_error_t *err);

/* A class's defaults as GET /api/v1/classes shows them. state: "ready"
 * (the basis, and the log basis where final_fit is log, are built),
 * "building" (a scan is building them now) or "not built" (built on the
 * first scan of the class). basis_fp: the basis's fingerprint
 * (patterns.h btf_sched_basis_fingerprint, as in its schedules' names),
 * 0 before it exists; train_count: the samples it is (or will be) trained
 * on. Thread-safe. */
typedef struct btfd_class_info {
  char state[16];
  int train_count, rank, dims;
  int have_basis, have_log_basis;
  uint64_t basis_fp;
} btfd_class_info_t;
int btfd_defaults_class_info(const btfd_config_t *cfg, const btf_rig_t *rig,
                             const btfd_class_t *cls, btfd_class_info_t *out, btf_error_t *err);

/* The error estimate's calibration recorded beside a default schedule
 * (above) into *out: 1, or 0 with *out zeroed when there is none (a library
 * schedule) or it is unusable. */
int btfd_defaults_logest(const char *schedule, btf_logest_t *out);

/* "class": "auto": another class's log basis alone (its logbasis.exr in
 * the class's cache, built on first use), into log_basis. */
int btfd_defaults_log_basis(const btfd_config_t *cfg, const btf_rig_t *rig,
                            const btfd_class_t *cls, char *log_basis, size_t log_len,
                            btf_error_t *err);

/* "class": "auto": the estimate's calibration of another class's log
 * basis on a schedule (SCHEDULE.cal-CLASS.json beside it: cls's training
 * sample 0 as the reference, as for its own), built on first use; *est is
 * zeroed when the schedule is too short for one. */
int btfd_defaults_cross_cal(const btfd_config_t *cfg, const btf_rig_t *rig,
                            const btfd_class_t *cls, const char *schedule,
                            const char *log_basis, btf_logest_t *est, btf_error_t *err);

/* The fallback extension (config.h fallback; docs/quality.md): beside the
 * default schedule, cfg->fallback's brightness table (expo-CODE.json), its
 * schedule of 3x the default's samples in 3 turntable passes, selected on
 * the same basis (fallback-CODE-nsN-p3-BFP.json), the two appended
 * (patterns.h btf_sched_append) into union_path =
 * fallback-CODE-nsN-p3-BFP+SCHEDULE (SCHEDULE the default's file name),
 * and that schedule's estimate calibration (its .cal.json, as build_cal
 * makes one) into *est; *default_s the default schedule's predicted rig
 * time (the budget's unit). Built on first use, like the rest. */
int btfd_defaults_fallback(const btfd_config_t *cfg, const btf_rig_t *rig,
                           const btfd_class_t *cls, const char *schedule, const char *log_basis,
                           char *union_path, size_t union_len, btf_logest_t *est,
                           double *default_s, btf_error_t *err);

/* Asks a build in progress to give up at its next checkpoint (between
 * samples, before the selection): it then returns BTF_ECANCELED and leaves
 * no file. Thread-safe; for shutdown. */
void btfd_defaults_cancel(int on);

#endif
