/* config.h — btfd.conf: the daemon's settings, read with inih.
 *
 * Model. One INI file, three sections; every key has a built-in default
 * (daemon/btfd.conf ships them all, documented), so `btfd` with no file at
 * all runs the simulated rig on the `small` preset, on loopback, without
 * authentication.
 *   [daemon]    listen, state_dir, tokens, log levels, watchdog, limits
 *   [rig]       light/camera/stage/trigger/fault and the backends' own keys
 *               ("sim.time_scale", "modbus.uri", ...), handed to
 *               btf_rigdev_open as btf_kv_t in file order
 *   [defaults]  what a scan submitted with only a sample name uses: preset,
 *               code, n_s, training and exposure planning
 * Parsing is strict: an unknown section or key, or a value out of range, is
 * BTF_EINVAL naming file:line. Command-line overrides (--state-dir,
 * --listen) are applied after the file, then btfd_config_finish checks the
 * combination (tokens are required off loopback).
 */
#ifndef BTFD_CONFIG_H
#define BTFD_CONFIG_H

#include "core/core.h"
#include "drivers/rig.h"
#include "model/physics.h"

#include <stddef.h>
#include <stdint.h>

#define BTFD_MAX_TOKENS 16
#define BTFD_MAX_LOG 16

typedef struct btfd_config {
  /* [daemon] */
  char listen_host[64];        /* numeric IPv4/IPv6 address */
  int listen_port;
  char state_dir[1024];        /* "" until finish: then STATE_DIRECTORY or a per-user dir */
  int n_tokens;
  char tokens[BTFD_MAX_TOKENS][128];
  char log_default[16];
  int n_log;
  char log_subsys[BTFD_MAX_LOG][32];
  char log_level[BTFD_MAX_LOG][16];
  int watchdog;                /* 1: send WATCHDOG=1 when the manager asks for it */
  size_t max_body_bytes;
  int http_threads;
  int max_connections;
  int max_connections_per_ip;  /* one client's share, so others (health) stay reachable */
  double header_timeout_s;     /* a request's headers must arrive within this (0: no limit) */
  double batch_grace_s;        /* a batch seen later than start + grace missed its start */
  double min_free_mb;          /* /health is degraded below this free space in the state dir */
  char console_dir[1024];      /* the operator console's files; "" until finish: the
                                  installed ones, else those beside the executable (a
                                  build tree); "none": no console */
  /* [rig] */
  btf_kv_t rig_kv;
  /* [defaults] */
  char preset[256];            /* rig geometry: preset name or rig file */
  char code[32];               /* smatrix | identity | klimit:K | arc:K (patterns.h) */
  char cls[32];                /* the material class of a default scan that names none
                                  (auto, the built-in default, or a class):
                                  leather, fabric, metal or broad (defaults.h) */
  /* "class": "auto": after auto_probe_steps steps (0: the live estimate's
   * first, max(5, ceil(d / n_cam))) the frames choose a class, and with
   * auto_switch the scan goes on with the chosen class's schedule (scan.h) */
  int auto_switch;
  int auto_switch_extend;      /* the switch adds all its steps not taken, not the planned length */
  /* classes class auto leaves out of the choice ("broad" by default): each
   * class compared costs its log basis on the first auto scan */
  char auto_exclude[8][32];
  int n_auto_exclude;
  int auto_probe_steps;
  int n_s;                     /* 0: automatic, ceil(1.5 d / n_cam) */
  int train_count;             /* leathers synthesised for the default basis */
  uint64_t train_seed;
  int rank, dims;              /* 0: the preset's */
  int train_iters;
  btf_expo_opts_t expo;        /* auto exposure (sim.h): snr_target, low_quantile,
                                  max_bracket, auto_exposure, saturated_tolerance */
  double select_time_s;        /* safety cap on the selection's wall time (0: none) */
  long select_trials;          /* exchange trials (0: until converged); the cap that
                                  normally ends it, so the default schedule is the same
                                  on every machine */
  int early_stop;
  double target_err;
  double target_log_rmse;       /* early stop on the calibrated estimate (0: off) */
  double stop_gain;             /* early stop when the estimate says the rest of the
                                   schedule would gain less than this fraction (0: off) */
  int passes;                   /* turntable passes of the default schedule (patterns.h) */
  /* The fallback extension (docs/quality.md): where the default
   * schedule's frames read "sample outside the basis", the scan goes on
   * with fallback's steps (a code spec, "" none) until its rig time would
   * pass fallback_budget x the default schedule's predicted time */
  char fallback[32];
  double fallback_budget;
  uint64_t rot_mask;            /* the rotations a default schedule may visit, bit r for
                                   rotation r; 0: every one. Not a config key: a scan's
                                   "rotations" sets it on its own copy (queue.c) */
  double plateau_rel;
  int plateau_steps;
  int solver_queue_len;
  uint64_t noise_seed;
  int final_log;               /* final_fit: 1 log (the log-SVD fit), 0 relative (Eq. 6) */
  double log_gamma;            /* the log fit's posterior shrink weight (>= 0) */
  int log_rank;                /* its shrink columns in result.exr */
} btfd_config_t;

/* The material classes btfd's defaults know: sim/'s synthetic database,
 * each trained on first use (defaults.h). NULL-terminated; the text for
 * error messages. */
extern const char *const btfd_builtin_classes[];
/* 1 if s can name a class: 1-31 of a-z 0-9 _ -, starting with a letter */
int btfd_class_name_valid(const char *s);
/* 1 if [defaults] auto_exclude names the class */
int btfd_config_auto_excluded(const btfd_config_t *c, const char *name);
#define BTFD_BUILTIN_CLASSES "leather, fabric, metal, broad"
int btfd_config_class_known(const btfd_config_t *c, const char *name);

/* Built-in defaults (no file). */
void btfd_config_default(btfd_config_t *c);
/* Reads path over the current values of c. */
int btfd_config_load(btfd_config_t *c, const char *path, btf_error_t *err);
/* "HOST:PORT", "[v6]:PORT" or ":PORT". */
int btfd_config_set_listen(btfd_config_t *c, const char *spec, btf_error_t *err);
/* Resolves state_dir, applies log levels, refuses a non-loopback listen
 * address without tokens. */
int btfd_config_finish(btfd_config_t *c, btf_error_t *err);
int btfd_config_is_loopback(const char *host);
void btfd_config_free(btfd_config_t *c);

#endif
