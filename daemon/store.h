/* store.h — btfd's job store: scans (queue, running item, history), their
 * recorded frames, and batches, in one SQLite database (WAL) under the state
 * directory. Everything the daemon knows about its jobs lives here, so a
 * restart (or kill -9) loses nothing that was acknowledged.
 *
 * Model.
 *  - scans: one row per submitted scan; state is the DESIGN §5 state name;
 *    queue_pos orders the queued ones (smaller first); history columns
 *    (started/stopped wall time, message, stop reason, steps and frames
 *    done, rig time, final error, backends) are written as the scan runs.
 *  - frames: (scan, step) rows, inserted in their own transaction by the
 *    executor's on_frame hook after the spool file is renamed into place, so
 *    "recorded" means "the file is whole and the store says so".
 *  - batches: a start time (Unix seconds) and a missed-start policy; their
 *    scans sit in the queue but are not eligible before the start time.
 *  - schema_version: one row; migrations run in order inside a transaction
 *    each. A database newer than this build is refused (BTF_EFORMAT).
 * Threads: one connection guarded by one mutex; every function is
 * thread-safe and holds the lock only for its statements. Times are wall
 * clock (Unix seconds, REAL).
 */
#ifndef BTFD_STORE_H
#define BTFD_STORE_H

#include "core/core.h"

#include <stdint.h>

#define BTFD_STORE_SCHEMA 3

typedef struct btfd_store btfd_store_t;

typedef struct btfd_scan_rec {
  char id[40];
  long seq;
  char sample[64];
  int state;                   /* enum btfd_state */
  char batch_id[40];           /* "" if none */
  long queue_pos;
  double created_s, started_s, stopped_s; /* wall clock; 0 if not yet */
  char message[256];
  char stop_reason[128];
  char backends[128];
  int steps_done, steps_total;
  long frames_done;
  double rig_time_s;           /* rig time of the last recorded frame */
  double final_err;            /* NaN if none */
  int resumes;                 /* times re-queued after a restart */
  char options[2048];          /* JSON object text of the submitted options */
  long retries;                /* device ops retried after timeouts (all runs) */
} btfd_scan_rec_t;

typedef struct btfd_batch_rec {
  char id[40];
  double start_at_s;           /* Unix seconds */
  char missed[16];             /* "run" | "skip" */
  char state[16];              /* "waiting" | "started" | "skipped" */
  double created_s;
  int n_scans;
} btfd_batch_rec_t;

int btfd_store_open(const char *path, btfd_store_t **out, btf_error_t *err);
void btfd_store_close(btfd_store_t *s);
/* Startup: scans found running or paused (the daemon died under them) go
 * back to the head of the queue, in their old order, to be resumed from
 * their recorded frames. *n_requeued may be NULL. */
int btfd_store_recover(btfd_store_t *s, int *n_requeued, btf_error_t *err);

int btfd_store_add_scan(btfd_store_t *s, const char *sample, const char *options_json,
                        const char *batch_id, char id_out[40], btf_error_t *err);
/* A batch and its scans in one transaction: samples[i], options[i]. */
int btfd_store_add_batch(btfd_store_t *s, double start_at_s, const char *missed, int n,
                         const char *const *samples, const char *const *options,
                         char id_out[40], char (*scan_ids)[40], btf_error_t *err);
int btfd_store_get_scan(btfd_store_t *s, const char *id, btfd_scan_rec_t *out,
                        btf_error_t *err);
/* state < 0: all. Newest first, at most limit (<= 0: 1000); before (a
 * scan id, or NULL): only scans older than it, the next page's cursor.
 * *out malloc'd. */
int btfd_store_list_scans(btfd_store_t *s, int state, const char *before, int limit,
                          btfd_scan_rec_t **out, int *n, btf_error_t *err);
int btfd_store_get_batch(btfd_store_t *s, const char *id, btfd_batch_rec_t *out,
                         char (**scan_ids)[40], btf_error_t *err);
/* Newest first, at most limit (<= 0: 1000), older than before (a batch id)
 * when it is not NULL: pages, as btfd_store_list_scans. */
int btfd_store_list_batches(btfd_store_t *s, const char *before, int limit,
                            btfd_batch_rec_t **out, int *n, btf_error_t *err);

/* The queued scan to run next at wall time now_s: the first in queue order
 * whose batch (if any) has started or whose start time has come. Batches
 * whose start passed by more than grace_s with policy "skip" are marked
 * skipped and their scans failed here. BTF_ENOTFOUND if none is eligible;
 * *next_start_s (may be NULL) then gets the earliest waiting batch start (0
 * if none). */
int btfd_store_next(btfd_store_t *s, double now_s, double grace_s, btfd_scan_rec_t *out,
                    double *next_start_s, btf_error_t *err);

/* State changes. start: queued -> running (started_s set on first start).
 * finish: any -> a final state with history fields. */
int btfd_store_set_running(btfd_store_t *s, const char *id, int steps_total,
                           const char *backends, btf_error_t *err);
/* A class auto switch changed the scan's step count (scan.h). */
int btfd_store_set_steps_total(btfd_store_t *s, const char *id, int steps_total,
                               btf_error_t *err);
int btfd_store_set_state(btfd_store_t *s, const char *id, int state, const char *message,
                         btf_error_t *err);
int btfd_store_finish(btfd_store_t *s, const char *id, int state, const char *message,
                      const char *stop_reason, double final_err, long retries,
                      btf_error_t *err);
/* Queued -> aborted (removed from the queue), only if still queued:
 * BTF_ESTATE otherwise. */
int btfd_store_cancel_queued(btfd_store_t *s, const char *id, const char *message,
                             btf_error_t *err);

/* One frame, durably (own transaction): also bumps the scan's counters. A
 * second record of the same step replaces it (a re-captured step). */
int btfd_store_record_frame(btfd_store_t *s, const char *id, int step, const char *path,
                            uint64_t checksum, double rig_time_s, int n_cam, btf_error_t *err);
/* recorded[k] = 1 for each recorded step k < n_steps (caller's buffer). */
int btfd_store_recorded(btfd_store_t *s, const char *id, uint8_t *recorded, int n_steps,
                        int *n_recorded, btf_error_t *err);

/* Queue: ids in order (malloc'd), move one to a 0-based position (clamped
 * to the end), clear (every queued scan -> aborted, "removed from queue"). */
int btfd_store_queue(btfd_store_t *s, char (**ids)[40], int *n, btf_error_t *err);
int btfd_store_queue_move(btfd_store_t *s, const char *id, int position, btf_error_t *err);
int btfd_store_queue_clear(btfd_store_t *s, int *n_removed, btf_error_t *err);

/* Counts per state (index = enum btfd_state, 7 entries) and frames total. */
/* Scan ids never repeat: the next is past every row and past scan_seq
 * (the highest id the spool holds, main.c), whatever is deleted. */
int btfd_store_raise_id_floor(btfd_store_t *s, long scan_seq, btf_error_t *err);
/* Rows in the scans table, in *n. */
int btfd_store_n_scans(btfd_store_t *s, long *n, btf_error_t *err);
int btfd_store_counts(btfd_store_t *s, long counts[7], long *frames_total, btf_error_t *err);
/* 0 if the database answers a trivial query (health checks, watchdog). */
int btfd_store_ping(btfd_store_t *s);
/* Wall clock now, Unix seconds. */
double btfd_wall_s(void);

#endif
