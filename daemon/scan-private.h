/* scan-private.h — what scan.c, executor.c, solver-thread.c and spool.c share
 * (never included outside daemon/ except by the daemon's own tests).
 *
 * Ownership (STYLE.md: one owner per state):
 *  - the executor thread owns the rig device, the schedule walk and the
 *    frame it is capturing; it hands each merged frame (btfd_item_t) to the
 *    solver queue and never touches it again;
 *  - the solver thread owns the online accumulator, the preview and the
 *    final solve; it frees every item it pops;
 *  - everything either thread or a command touches is under s->mu: the
 *    command flags, the status snapshot, the early-stop verdict and the
 *    queue. Hooks (on_frame, on_event) are called with s->mu released.
 * Lock order: only s->mu (the queue has no lock of its own).
 */
#ifndef BTFD_SCAN_PRIVATE_H
#define BTFD_SCAN_PRIVATE_H

#include "daemon/scan.h"
#include "patterns/patterns.h"
#include "model/model.h"
#include "solver/solver.h"

#include <pthread.h>

/* One queue entry: a merged frame (owned) for the solver, or the end marker
 * telling the solver to finish (solve = 1: write result.exr). */
typedef struct btfd_item {
  int end, solve;
  btf_frame_t fr;
  double noise_rel;            /* predicted relative noise RMS of the frame (from the
                                  HDR variance), NaN when unknown (a replayed frame) */
} btfd_item_t;

/* Per-phase wall time, summed over live steps (seconds). */
typedef struct btfd_scan_timing {
  long steps;                  /* live steps captured */
  double rig_s;                /* wall time in rig ops (move, apply, shoot) */
  double merge_s;              /* HDR merge of all cameras */
  double spool_s;              /* btf_frame_write (tmp + fsync + rename) */
  double record_s;             /* on_frame hook */
  double solver_s;             /* solver thread: rows, predict, add, previews */
  long solver_frames;
  double preview_s;            /* part of solver_s: preview solves + preview.png */
  long previews;               /* preview solves in preview_s */
  double preview_solve_s;      /* part of preview_s: the solves alone */
  long pngs;                   /* preview.png writes in preview_s */
  double final_s;              /* final solve + result.exr */
  double queue_wait_s;         /* executor waiting for room in a full queue */
  long previews_deferred;      /* frames at which a due preview waited for the backlog */
} btfd_scan_timing_t;

struct btfd_scan {
  btf_rigdev_t *rig;
  const btf_rig_t *geom;       /* the rig device's geometry (not owned) */
  btfd_scan_spec_t spec;       /* copy; spec.recorded points at recorded below */
  uint8_t *recorded;           /* n_steps flags (owned copy) */
  btfd_scan_hooks_t hooks;
  /* The schedule the executor walks. A switch (spec.probe_steps) replaces
   * its steps from the switch on, in place: steps has room for n_cap, so
   * the array never moves under the solver thread, which reads only the
   * steps of frames it was handed (the queue orders those writes before
   * its reads). n_steps changes under mu; the solver reads it there. */
  btf_schedule_t sched;
  int n_cap;
  uint64_t spool_fp;           /* the schedule as loaded: what every spool frame carries */
  btf_factor_t basis;          /* bare basis U, sigma */
  btf_logbasis_t logb;         /* the final log fit's basis (d 0: the relative solve) */
  btf_logbasis_t alt_logb[BTFD_ALT_MAX]; /* "class": "auto": spec.alt_log_basis, loaded */
  int n_cam, n_tx, d, n_lv;
  char frames_dir[1100];

  pthread_mutex_t mu;
  pthread_cond_t cv;           /* commands, state changes, queue space/items */
  pthread_t exec_thr, solver_thr;
  int exec_started, solver_started, joined;

  /* commands (under mu) */
  int pause_req, pause_immediate, stop_req, abort_req;
  char pause_reason[256];      /* set by the executor for an interlock pause */

  /* solver -> executor (under mu) */
  int early_stop_hit;
  char early_reason[128];
  /* the budget's reference (executor.c budget_reached): rig time and steps
   * once the first step of this run was in; n0 -1 before */
  double budget_t0;
  int budget_n0;
  int solver_failed;
  char solver_msg[256];
  int result_written;
  /* the choice on the first frames (spec.probe_steps): the solver sets
   * cls_decided with switch_path (the chosen class's schedule, "" to stay)
   * and early_json (its residuals, for the event and the result); the
   * executor, waiting at step probe_steps, applies it and sets
   * switch_done */
  int cls_decided, switch_done;
  char switch_path[1024];
  char cls_probe[32];          /* the class whose schedule the scan started on */
  char *early_json;
  /* the fallback extension (fallback.c): fb_from, the default schedule's
   * steps (0: none for this scan); fb_steps, the fallback's fb_n steps
   * after them (owned); the solver sets fb_decided, fb_extend and fb_json
   * (the decision) once fb_from steps are in; the executor, waiting at
   * step fb_from, applies it and sets fb_done */
  int fb_from, fb_n;
  btf_sched_step_t *fb_steps;
  double fb_pred_s;
  uint64_t fb_fp;              /* the fallback schedule's fingerprint, as loaded */
  double fb_t0;                /* rig time when step fb_from began */
  int fb_decided, fb_extend, fb_done;
  char *fb_json;

  /* bounded queue (under mu) */
  btfd_item_t **q;
  int q_cap, q_head, q_len;
  btfd_item_t *end_item;       /* the end marker, allocated at start */

  btfd_scan_status_t st;       /* the snapshot (under mu) */
  btfd_scan_timing_t tm;       /* under mu */
};

/* Test-only knob: seconds the solver thread sleeps before each frame, to
 * make it fall behind in the queue-overflow test. 0 in the product; set
 * before btfd_scan_start. */
extern double btfd_scan__test_solver_delay_s;

/* How long a live frame may wait for room in a full solver queue before the
 * scan fails with an overflow (seconds; solver-thread.c). Tests set 0 to
 * make the overflow strict. */
extern double btfd_scan__queue_grace_s;

/* Timing breakdown (a copy under the lock), for the bench and the log. */
void btfd_scan__timing(btfd_scan_t *s, btfd_scan_timing_t *out);

/* ---- fallback.c ------------------------------------------------------------ */
/* At load, after the switch's: the fallback's steps and patterns (the
 * union's rows widen the schedule's P, so its steps index them), room for
 * them, and a resumed scan's decision (scan_dir/fallback.json). 0, or an
 * error for a damaged or foreign fallback.json; a fallback schedule that
 * does not fit this scan only turns the fallback off (logged). */
int btfd_scan__fallback_load(btfd_scan_t *s, btf_error_t *err);
/* The executor's half at step fb_from: writes fallback.json, and with
 * fb_extend appends the fallback's steps. */
int btfd_scan__fallback_apply(btfd_scan_t *s, btf_error_t *err);
/* The steps a scan_dir's fallback.json adds (0 when there is none, or it
 * did not extend), for btfd_scan_steps. */
int btfd_scan__fallback_steps(const char *scan_dir, int *n_steps, btf_error_t *err);

/* ---- scan.c ---------------------------------------------------------------- */
/* Prefixes err's message (the callee's detail) with a formatted context and
 * sets code: btf_error_set(err, .., "%s", err->msg) would alias. */
int btfd_error_wrap(btf_error_t *err, int code, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
/* Sets the state (under mu, which the caller holds) and returns 1 if it
 * changed, so the caller emits the "state" event after unlocking. */
int btfd_scan__set_state_locked(btfd_scan_t *s, int state);
void btfd_scan__emit_state(btfd_scan_t *s);
void btfd_scan__emit(btfd_scan_t *s, const char *type, const char *json);

/* The switch: scan_dir/amend.json, written by the executor before the
 * first step it adds, read back by a resumed scan's load. Replaces
 * s->sched's steps from `at` on with alt's steps idx[0..n) (room checked)
 * and the prediction pro rata. */
void btfd_scan__amend_steps(btfd_scan_t *s, const btf_schedule_t *alt, const int *idx, int n,
                            int at);
/* alt fits the base schedule for a switch (same rig and code), else
 * BTF_EMISMATCH saying why; plan: alt's steps not taken by base's 0..at-1
 * into idx (room for alt->n_steps; as many as base steps are left out,
 * unless extend), and the base steps left out */
int btfd_scan__alt_fits(const btf_schedule_t *base, const btf_schedule_t *alt, btf_error_t *err);
void btfd_scan__amend_plan(const btf_schedule_t *base, int at, const btf_schedule_t *alt,
                           int extend, int *idx, int *n, int *dropped);
/* Class j of spec.alt_* becomes the scan's (log basis, path, name,
 * calibration: on its own schedule where own_schedule, the switch) and
 * the scan's goes into slot j. The solver thread's, or load's before it. */
void btfd_scan__swap_class(btfd_scan_t *s, int j, int own_schedule);
/* A resumed scan's amend.json, applied (steps and class) at load. */
int btfd_scan__amend_load(btfd_scan_t *s, btf_error_t *err);
int btfd_scan__amend_write(btfd_scan_t *s, const char *probe, const char *chosen,
                           const char *alt_path, const btf_schedule_t *alt, const int *idx,
                           int n, int at, int dropped, btf_error_t *err);

/* ---- executor.c ------------------------------------------------------------- */
void *btfd_executor_main(void *arg);

/* ---- solver-thread.c ----------------------------------------------------------
 * push: a live frame, refused with BTF_EBUSY when the queue is full (the
 * caller fails the scan: frames are never dropped silently); wait = 1 blocks
 * for room instead (replayed frames and the end marker, which lose nothing
 * by waiting). Takes ownership of it on success only. */
int btfd_queue_push(btfd_scan_t *s, btfd_item_t *it, int wait);
void *btfd_solver_main(void *arg);
void btfd_item_free(btfd_item_t *it);

/* ---- spool.c ---------------------------------------------------------------- */
/* Writes the merged frame of a step to frames_dir/s{NNNNN}.exr (tmp + fsync
 * + rename + directory fsync, core btf_frame_write), filling f->checksum
 * and path. */
int btfd_spool_write(btfd_scan_t *s, btf_frame_t *f, char *path, size_t n, btf_error_t *err);
/* Reads back a recorded step's frame and checks it belongs to this scan:
 * checksum (btf_frame_read), step, rotation, pattern, sizes and schedule
 * fingerprint. BTF_EFORMAT / BTF_EMISMATCH naming the file otherwise. */
int btfd_spool_read(btfd_scan_t *s, int step, btf_frame_t *f, btf_error_t *err);
/* The schedule fingerprint a scan's frames carry. */
uint64_t btfd_spool_schedule_fp(const btfd_scan_t *s);

#endif
