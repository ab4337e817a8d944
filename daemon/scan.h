/* scan.h — one scan in btfd: the executor thread that owns the rig, the
 * solver thread behind a bounded queue, and the frame spool. The REST side
 * (http.c, store.c, main.c) talks to a running scan only through this
 * header: it reads snapshots and posts commands (STYLE.md: one owner).
 *
 * Model. A scan executes a schedule (patterns/patterns.h) on a rig device
 * (drivers/rig.h). Step k: move the stage to the step's rotation, apply its
 * pattern, shoot its exposure bracket on every camera, HDR-merge each
 * camera (core btf_hdr_merge), write the merged frame to the spool
 * (core btf_frame_write: tmp + fsync + rename) and only then report it
 * through on_frame, which the store records. The merged frame then goes to
 * the solver thread through a bounded queue; if the queue is full the scan
 * fails (state FAILED, message says so): frames are never dropped silently.
 * The solver predicts each frame before folding it in (the running error
 * estimate), keeps a preview solution and writes preview.png.
 *
 * Spool layout (scan_dir = STATE/scans/ID):
 *   scan_dir/frames/s{NNNNN}.exr   merged frames, one per finished step
 *   scan_dir/preview.png           refreshed by the solver thread
 *   scan_dir/result.exr            the factorised BTF (DESIGN §3), at the end
 * Resume: spec.recorded[k] = 1 for the steps the store has recorded. The
 * executor reads and verifies (checksum) those frames, feeds them to the
 * solver, and continues at the first step not recorded. A spool file that
 * exists but is not recorded (a crash between rename and the store's
 * commit) is re-captured and overwritten. The result of a resumed scan
 * equals an uninterrupted one to float tolerance (noise comes from a seed
 * per step, not from a stream).
 *
 * States (DESIGN §5): queued -> running -> (paused) -> completed | stopped |
 * aborted | failed. btfd_scan_* never block on the rig except join.
 */
#ifndef BTFD_SCAN_H
#define BTFD_SCAN_H

#include "core/core.h"
#include "drivers/rig.h"
#include "model/physics.h"
#include "solver/solver.h"

#include <stdint.h>

enum btfd_state {
  BTFD_QUEUED = 0,
  BTFD_RUNNING,
  BTFD_PAUSED,
  BTFD_COMPLETED,
  BTFD_STOPPED,
  BTFD_ABORTED,
  BTFD_FAILED
};
const char *btfd_state_name(int state);          /* "queued", ... */
int btfd_state_parse(const char *s);             /* -1 if unknown */

#define BTFD_ALT_MAX 8
typedef struct btfd_scan_spec {
  char id[40];
  char sample[64];
  char cls[32];                /* the material class of a default scan ("" for a library basis) */
  char scan_dir[1024];         /* created if missing */
  char basis_path[1024];       /* factorised EXR (bare basis) */
  char schedule_path[1024];    /* schedule JSON (patterns/) */
  /* The final solve: "" the relative Eq. 6 solve (solver/recon.c), else a
   * log-SVD basis (`btf train --method logsvd`, or the defaults' own) in
   * which the frames are fitted (solver/logresult.c), result.exr then a
   * log-model result with log_rank shrink columns at weight log_gamma. */
  char log_basis_path[1024];
  double log_gamma;
  int log_rank;
  /* Early stop: when the running error estimate (relative RMS residual of
   * predicted frames) falls below target_err (> 0), or when it levels off
   * (relative change < plateau_rel over plateau_steps steps; 0 disables). */
  int early_stop;
  double target_err;
  /* > 0: the target is the calibrated estimate of the result's log-RMSE
   * (est below), checked when the live estimate is, and target_err is not
   * used */
  double target_log_rmse;
  /* > 0: stop once the calibrated estimate is within (1 + stop_gain) of
   * what the full schedule is predicted to reach (solver.h
   * btf_logest_final): the rest would gain less than that; as
   * target_log_rmse, checked with the live estimate, replaces target_err */
  double stop_gain;
  double plateau_rel;
  int plateau_steps;
  /* > 0: a rig-time budget, seconds. Before each step after the first the
   * executor predicts the step's time (the mean of the steps taken) and
   * ends the scan, solved and completed, when it would pass the budget. */
  double budget_s;
  uint64_t noise_seed;         /* the sim camera's noise: per step, seed ^ step */
  /* Auto exposure (sim.h btf_expo_*): the camera model the brackets are
   * planned for and the options. Zero (full_well_e 0, max_bracket 0): the
   * built-in model and btf_expo_opts_default(). */
  btf_cam_model_t cam;
  btf_expo_opts_t expo;
  /* The error estimate's calibration for this schedule (defaults.h), all
   * zero when there is none: there is then no estimate, and the quality
   * flags have only the absolute held-out rule (solver.h btf_logfit_flags). */
  btf_logest_t est;
  /* "class": "auto" (classes.h): the other classes' log bases, each with
   * its calibration for this schedule. The final fit then takes the class
   * (cls above, the probe whose schedule the scan runs, or one of these)
   * whose held-out frame residual is lowest, and reports the choice. */
  int n_alt;
  char alt_cls[BTFD_ALT_MAX][32];
  char alt_log_basis[BTFD_ALT_MAX][1024];
  btf_logest_t alt_est[BTFD_ALT_MAX];
  /* The switch (probe_steps > 0): once the frames of the first probe_steps
   * steps are in, the solver thread chooses the class on them (the same
   * rule), and where it is not the probe and its class has a schedule
   * (alt_schedule, "" none), the executor goes on with that schedule's
   * steps not yet taken (same code: the rotation and pattern of a step
   * decide whether it was). The amendment is written to
   * scan_dir/amend.json before any of its steps runs, and a resumed scan
   * reads it back, so the schedule it resumes is the one its frames were
   * taken for. alt_sched_est: each class's calibration on its own
   * schedule, which the estimate uses from the switch on. */
  int switch_extend;           /* 1: all the chosen schedule's steps not yet taken; 0: as
                                  many as the probe's left out (the planned length) */
  int probe_steps;             /* 0: no choice before the final fit; BTFD_PROBE_LIVE: */
#define BTFD_PROBE_LIVE (-1)   /* the live estimate's first step, max(5, ceil(d / n_cam)) */
  char alt_schedule[BTFD_ALT_MAX][1024];
  btf_logest_t alt_sched_est[BTFD_ALT_MAX];
  /* The fallback extension (fallback.c; docs/quality.md): the default
   * schedule with the fallback code's steps appended (defaults.h
   * btfd_defaults_fallback; "" none), its estimate calibration, and the
   * rig-time budget of the whole scan. Once the default schedule's steps
   * are in, the solver checks their frames; where they read "sample
   * outside the basis" the executor goes on with the fallback's steps,
   * each only while the budget leaves room for it. Off while class auto
   * may switch schedules (probe_steps > 0). */
  char fallback_schedule[1024];
  btf_logest_t fallback_est;
  double fallback_budget_s;
  const uint8_t *recorded;     /* n_steps flags from the store, or NULL */
  int n_recorded_len;
  int solver_queue_len;        /* bounded queue depth (0: 8) */
} btfd_scan_spec_t;

typedef struct btfd_scan_status {
  int state;
  int steps_done, steps_total; /* steps with a recorded frame */
  long frames_done;            /* merged frames written (steps x cameras) */
  double rig_elapsed_s, rig_remaining_s; /* remaining from the schedule's timing */
  double running_err;          /* last predicted-frame residual, NaN before the 2nd frame */
  double final_err;            /* at the end: the final running estimate (NaN if none) */
  int queue_depth, queue_high; /* solver queue now and its high-water mark */
  long queue_overflows;
  long retries;                /* device ops retried after BTF_ETIMEDOUT */
  long retakes;                /* exposures added to the recorded steps (auto exposure) */
  long saturated;              /* entries still saturated in the recorded frames */
  /* the calibrated estimate of the result's log-RMSE (solver.h
   * btf_logest_t): live from the held-out check on the frames so far,
   * final from the result's; NaN when there is none yet (or no
   * calibration) */
  double est_log_rmse;
  double est_full_log_rmse;    /* what the whole schedule is predicted to reach (NaN: none) */
  int dome_lit;                /* the last LEDs-off was not confirmed: the dome may be lit */
  char dome_lit_why[208];
  long dead_images;            /* (step, camera) images read dark while the others were not,
                                  left out of the final fit (solver-thread.c) */
  int est_steps, est_final;    /* the steps it stands on; 1 once it is the result's */
  char stop_reason[128];       /* "schedule complete", "target error reached", ... */
  char message[256];           /* failure or pause reason */
  char verdict[16];            /* the result's quality verdict: "ok", "warning", "" before */
  char warning[256];           /* its first warning ("" when ok) */
  char cls_chosen[32];         /* "class": "auto": the class the final fit chose ("" before) */
  /* the choice on the first frames (spec.probe_steps): "" before it */
  char cls_early[32];
  int switch_at;               /* the step the chosen schedule took over at (0: no switch) */
  int switch_added;            /* steps it added (its steps not yet taken) */
  int switch_dropped;          /* steps of the probe's schedule it left out */
  int fallback_at;             /* the step the fallback's steps began at (0: none) */
  int fallback_added;          /* the fallback steps planned (the budget may end it sooner) */
  char backends[128];          /* "light=sim camera=sim stage=sim trigger=none" */
} btfd_scan_status_t;

/* Callbacks, called from the scan's threads (never with a scan lock held,
 * so they may call btfd_scan_status). on_frame must return 0 only once the
 * step is durably recorded; non-zero fails the scan (the frame file stays). */
typedef struct btfd_scan_hooks {
  void *user;
  int (*on_frame)(void *user, const char *id, int step, const char *path, uint64_t checksum,
                  double rig_time_s);
  /* type: "progress", "state", "error"; json: a JSON object text */
  void (*on_event)(void *user, const char *id, const char *type, const char *json);
} btfd_scan_hooks_t;

typedef struct btfd_scan btfd_scan_t;

/* Loads the basis and schedule, checks that they fit the rig (fingerprints,
 * sizes), starts the executor and solver threads. The rig device stays
 * owned by the caller but is used only by this scan's executor until join
 * returns. */
int btfd_scan_start(btf_rigdev_t *rig, const btfd_scan_spec_t *spec,
                    const btfd_scan_hooks_t *hooks, btfd_scan_t **out, btf_error_t *err);
/* Commands (thread-safe, return at once). pause: immediate = 0 pauses at the
 * next checkpoint (after the current step's frame is recorded), 1 also
 * interrupts a running move or exposure (that step is then redone). stop
 * finishes cleanly: the result is solved from the frames so far and kept
 * (state STOPPED). abort: state ABORTED, frames kept, no result. Invalid in
 * the current state: BTF_ESTATE. */
int btfd_scan_pause(btfd_scan_t *s, int immediate);
int btfd_scan_resume(btfd_scan_t *s);
int btfd_scan_stop(btfd_scan_t *s);
int btfd_scan_abort(btfd_scan_t *s);
void btfd_scan_status(btfd_scan_t *s, btfd_scan_status_t *out);
/* The steps a scan of spec has: its schedule's, or, once a class auto
 * switch was written (scan_dir/amend.json), the amended count; the length
 * of spec.recorded. */
int btfd_scan_steps(const btfd_scan_spec_t *spec, int *n_steps, btf_error_t *err);
/* Waits for the threads to end; returns the final state. */
int btfd_scan_join(btfd_scan_t *s);
void btfd_scan_free(btfd_scan_t *s);

#endif
