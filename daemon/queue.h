/* queue.h — the dispatcher: one thread that owns the rig while a scan runs.
 *
 * Model. The store holds the queue (store.h); the dispatcher takes the next
 * eligible scan (queue order; batch scans once their start time came),
 * resolves its basis and schedule (the defaults, built on first use),
 * opens the rig from [rig], runs btfd_scan_start .. join, and writes the
 * history. At most one scan runs. HTTP handlers never touch the rig or the
 * scan object directly: they read snapshots (btfd_queue_snapshot) and post
 * commands (btfd_queue_command), both under the dispatcher's lock, which is
 * also taken before the scan object is freed.
 *
 * Shutdown (btfd_queue_stop): a running scan is interrupted at once and left
 * "running" in the store, so the next start re-queues it at the head and
 * resumes it from its recorded frames (the same path as after kill -9).
 */
#ifndef BTFD_QUEUE_H
#define BTFD_QUEUE_H

#include "daemon/classes.h"
#include "daemon/config.h"
#include "daemon/scan.h"
#include "daemon/store.h"

/* Event sink (the SSE publisher): type "state", "progress", "error", "frame". */
typedef void (*btfd_publish_fn)(void *user, const char *scan_id, const char *type,
                                const char *json);

typedef struct btfd_queue btfd_queue_t;

int btfd_queue_start(const btfd_config_t *cfg, btfd_store_t *store, btfd_publish_fn pub,
                     void *pub_user, btfd_queue_t **out, btf_error_t *err);
/* Returns 0 once the dispatcher ended and q is freed. Returns 1 if the
 * dispatcher is still building the defaults after wait_s (a leather at
 * `small` takes a minute): q is then abandoned, still running, and the
 * caller must exit the process without closing the store (committed
 * transactions are durable; the scan resumes on the next start). */
int btfd_queue_stop(btfd_queue_t *q, double wait_s);
/* Wakes the dispatcher (a scan was queued or the queue changed). */
void btfd_queue_kick(btfd_queue_t *q);
/* The simulated devices' camera and timing models: the [camera] and
 * [timing] of [rig] sim.rig's rig file, else the preset's (built-in
 * defaults for what a file leaves out). The error names the key. */
int btfd_queue_sim_physics(const btfd_config_t *cfg, btf_cam_model_t *cam, btf_timing_t *tim,
                           btf_error_t *err);
/* 0 when code (NULL: the default [defaults] code) is a code for the rig
 * and n_s (0: not given) samples fit it on n_rot rotations (0: all of the
 * rig's) x its patterns, else -1
 * with msg saying why, or what does fit: a submit is refused before it is
 * queued, not failed when it runs. */
int btfd_queue_check_ns(const btfd_queue_t *q, const char *code, int n_rot, int n_s, char *msg,
                        size_t len);
/* The rig geometry the queue's scans run on (fixed for its life). */
const btf_rig_t *btfd_queue_rig(const btfd_queue_t *q);
/* The class registry the queue owns (classes.h; thread-safe). */
btfd_classes_t *btfd_queue_classes(const btfd_queue_t *q);

enum btfd_cmd { BTFD_CMD_PAUSE = 0, BTFD_CMD_RESUME, BTFD_CMD_STOP, BTFD_CMD_ABORT };
/* On the running scan: forwarded to btfd_scan_*. On a queued scan: abort
 * removes it (state aborted); anything else is BTF_ESTATE. Finished scans:
 * BTF_ESTATE. Unknown id: BTF_ENOTFOUND. */
int btfd_queue_command(btfd_queue_t *q, const char *id, int cmd, int immediate,
                       btf_error_t *err);

typedef struct btfd_queue_snap {
  int running;                 /* 1 if a scan object is live */
  char id[40];
  char phase[32];              /* "idle", "preparing", "scanning" */
  char preparing[200];         /* while preparing: what it waits for ("" if nothing said) */
  btfd_scan_status_t st;       /* valid if running */
  int have_rig;
  btf_rigdev_health_t rig;     /* last known health (valid if have_rig) */
  char rig_error[256];         /* last open failure */
  int dome_lit;                /* alarm: an LEDs-off not confirmed yet (queue.c retries) */
  char dome_lit_why[256];
  long dome_off_tries;
  int unrecorded;              /* final states the store refused, held in memory */
  long scans_run, scans_failed;
  long frames_recorded;
} btfd_queue_snap_t;
void btfd_queue_snapshot(btfd_queue_t *q, btfd_queue_snap_t *out);
/* A finished scan whose final state the store refused (a full disk): 1 and
 * its state and message, held until the store takes them; else 0. */
int btfd_queue_unrecorded(btfd_queue_t *q, const char *id, int *state, char *msg, size_t len);

#endif
