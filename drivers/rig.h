/* rig.h — the rig interface: light, camera, stage and trigger vtables, one
 * .c per backend (STYLE.md: libmodbus's backends), composed by name from the
 * config (DESIGN §4).
 *
 * Model. A rig device (btf_rigdev_t) holds one instance of each role:
 *   light   — the LED dome: apply a pattern of drive levels, off, status;
 *   camera  — the camera *array*: all n_cam cameras expose one bracket
 *             together for one sample and hand back raw frames;
 *   stage   — the turntable: move to an angle, home, stop, position;
 *   trigger — optional (NULL ops): a hardware trigger line and the door
 *             interlock; with no trigger the camera uses software trigger.
 * Each role is a const ops struct and a private self pointer. Backends do
 * not know each other, except through what the composer hands them (the sim
 * backends share one simulated world: the camera renders what the sim light
 * and stage last set).
 *
 * Threads. One owner: the scan executor calls every op from its own thread.
 * Nothing here is thread-safe except btf_rigdev_health (a snapshot under a
 * lock) and btf_rigdev_cancel (an atomic flag that makes a blocking wait
 * return BTF_ECANCELED at its next poll).
 *
 * Time. Every op that takes rig time reports it in *rig_s (seconds of rig
 * time the op took: measured wall time on hardware; the timing model's
 * figure on the sim, which sleeps rig_s * time_scale of wall time).
 *
 * Errors: 0 or a negative core.h code, detail in err. BTF_ETIMEDOUT: the
 * device did not answer in its bounded wait (retryable); BTF_EDEVICE: the
 * device is lost or in fault (not retryable without reopening);
 * BTF_ESTATE with err->msg naming the reason: an interlock, over-temperature
 * or over-current (the executor pauses the scan with that reason).
 */
#ifndef BTF_RIG_H
#define BTF_RIG_H

#include "core/core.h"
#include "model/physics.h"

#include <stdint.h>

/* Backend settings: the key = value pairs of btfd.conf's [rig] section and
 * of each backend's own section ("sim.time_scale", "modbus.uri", ...), in
 * file order. Backends look keys up by full name and reject values they
 * cannot parse (BTF_EINVAL naming the key). */
typedef struct btf_kv {
  int n;
  char **key, **val;
} btf_kv_t;
const char *btf_kv_get(const btf_kv_t *kv, const char *key);   /* NULL if absent */
int btf_kv_set(btf_kv_t *kv, const char *key, const char *val); /* replaces */
void btf_kv_free(btf_kv_t *kv);

/* What a rig is asked to open with. */
typedef struct btf_rigdev_cfg {
  const btf_rig_t *rig;        /* geometry (copied by the backends that need it) */
  const btf_kv_t *kv;          /* settings, see above */
  const char *state_dir;       /* for backends that cache (the sim's material) */
  /* The rig's physics for the simulated devices (model/physics.h), resolved
   * by the owner, which reads the rig file's [camera] and [timing] (btfd:
   * sim.rig, else its preset); NULL: the built-in defaults. Copied. */
  const btf_cam_model_t *sim_cam;
  const btf_timing_t *sim_tim;
  /* Set by btf_rigdev_open for the backends it opens
   * (callers leave it NULL). Backends reach the cancel flag and the state
   * they share (the sim world) through it; a backend opened alone, with
   * owner NULL, has a private world and never sees a cancel. */
  struct btf_rigdev *owner;
} btf_rigdev_cfg_t;

/* ---- light ---------------------------------------------------------------- */
typedef struct btf_light_status {
  int ready;
  int over_temp, over_current, interlock_open;
  /* a fault held at some moment since the last apply went through, even if
   * it has cleared since (0 where the backend cannot tell): a shot taken
   * under it is not the pattern's */
  int fault_latched;
  /* the controller's watchdog cut the LEDs since the last apply (its
   * heartbeat from this host stopped; 0 where the backend has none) */
  int watchdog_cut;
  double temperature_c;        /* NaN if unknown */
  uint32_t seq;                /* applied-pattern sequence number */
} btf_light_status_t;

typedef struct btf_light_ops {
  const char *name;
  int (*open)(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err);
  /* drive: n_led levels in [0, 1]; pattern_id is a stamp the backend may
   * record (the sim returns it with the frames). Returns once the pattern
   * is latched: lit and confirmed (Modbus: the sequence number advanced),
   * though the LEDs may still be settling (wait_ready); rig_s is the time
   * to the latch. */
  int (*apply)(void *self, const float *drive, int n_led, int pattern_id, double *rig_s,
               btf_error_t *err);
  int (*off)(void *self, btf_error_t *err);
  int (*status)(void *self, btf_light_status_t *st, btf_error_t *err);
  void (*close)(void *self);
  /* Optional (NULL: apply already waits for the settle). Blocks,
   * bounded and cancellable through the rig's cancel flag like the other
   * waits, until the dome reports the latched pattern settled (ready,
   * DESIGN §4 status bit 0); *rig_s = the wait, only what was left of the
   * settle. Faults as in apply: an interlock, over-temperature or over-
   * current seen while waiting turns the LEDs off and is BTF_ESTATE with
   * the reason; no answer in the bounded wait is BTF_ETIMEDOUT. The stage
   * and the cameras may be used between apply and wait_ready: that is what
   * the settle is overlapped with. */
  int (*wait_ready)(void *self, double *rig_s, btf_error_t *err);
} btf_light_ops_t;

/* ---- camera array ----------------------------------------------------------
 * One bracket of n_exp exposures on every camera. The caller owns out's
 * buffers via btf_cam_shot_alloc: raw is [cam][exp][n_px] uint16 DN.
 * The backend stamps each camera's frames with what it saw (frame ids, the
 * pattern id and rotation the sim rendered), so tests can check "frame n
 * was taken under pattern n". hdr: the noise record for core's HDR merge,
 * per camera (calibration). */
typedef struct btf_cam_shot {
  int n_cam, n_exp;
  size_t n_px;                 /* width * height * 3 (RGB after demosaic) */
  double exposure_s[16];
  uint16_t *raw;               /* n_cam * n_exp * n_px */
  uint64_t *frame_id;          /* n_cam * n_exp */
  int *stamp_pattern;          /* n_cam: pattern id the frames were taken under (-1 unknown) */
  int *stamp_rot;              /* n_cam: rotation index (-1 unknown) */
  btf_hdr_noise_t *hdr;        /* n_cam */
} btf_cam_shot_t;
int btf_cam_shot_alloc(btf_cam_shot_t *s, int n_cam, int n_exp, size_t n_px);
void btf_cam_shot_free(btf_cam_shot_t *s);

/* The camera array's counters: the totals, and camera by camera for the
 * first n_per (at most BTF_CAM_COUNTED; 0 where a backend keeps totals
 * only) so an operator sees which camera drops packets. */
#define BTF_CAM_COUNTED 32
typedef struct btf_cam_counts {
  long frames, missing_packets, timeouts, reconnects;
} btf_cam_counts_t;
typedef struct btf_cam_counters {
  long frames, missing_packets, underruns, timeouts, reconnects;
  int n_per;
  btf_cam_counts_t per[BTF_CAM_COUNTED];
} btf_cam_counters_t;

typedef struct btf_camera_ops {
  const char *name;
  int (*open)(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err);
  int (*n_cam)(void *self);
  /* Exposes and reads back one bracket on all cameras. A missing or late
   * camera fails the whole shot (BTF_ETIMEDOUT naming the camera). */
  int (*shoot)(void *self, int n_exp, const double *exposure_s, btf_cam_shot_t *out,
               double *rig_s, btf_error_t *err);
  void (*counters)(void *self, btf_cam_counters_t *c);
  void (*close)(void *self);
  /* Optional, NULL on hardware: sets the seed of the simulated
   * camera noise; see btf_rigdev_set_noise_seed. */
  int (*set_noise_seed)(void *self, uint64_t seed);
  /* Optional, NULL on hardware: the stored BTF directory the simulated
   * frames come from; see btf_rigdev_sim_truth. */
  int (*truth_dir)(void *self, char *buf, size_t n);
  /* Optional (NULL: shoot sets every exposure itself). Sets, in
   * advance, the exposure of the next shot's first frame on every camera
   * (while the LEDs settle and the stage moves); a shoot whose first
   * exposure equals it does not set, or charge, it again. rig_s: the time
   * the set took (0 when the cameras already had it). */
  int (*prepare)(void *self, double exposure_s, double *rig_s, btf_error_t *err);
} btf_camera_ops_t;

/* ---- stage ---------------------------------------------------------------- */
typedef struct btf_stage_ops {
  const char *name;
  int (*open)(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err);
  int (*home)(void *self, double *rig_s, btf_error_t *err);
  /* Moves to angle_deg (the shorter way round) and waits, bounded, until
   * the stage reports idle at the target (to 0.01°). */
  int (*move)(void *self, double angle_deg, double *rig_s, btf_error_t *err);
  int (*stop)(void *self, btf_error_t *err);
  int (*position)(void *self, double *angle_deg, btf_error_t *err);
  void (*close)(void *self);
} btf_stage_ops_t;

/* ---- trigger and interlock (optional) ------------------------------------- */
typedef struct btf_trigger_ops {
  const char *name;
  int (*open)(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err);
  int (*pulse)(void *self, btf_error_t *err);
  int (*interlock_open)(void *self, int *is_open, btf_error_t *err);
  void (*close)(void *self);
} btf_trigger_ops_t;

/* ---- the composed rig ------------------------------------------------------ */
/* The Modbus bus's counters (rig-modbus.c), shared by the dome and the
 * turntable when they share the bus. */
typedef struct btf_modbus_counters {
  long requests;               /* transactions started on the bus */
  long timeouts;               /* no answer within modbus.timeout_ms */
  long reconnects;             /* successful reopenings after a dropped link */
  long exceptions;             /* Modbus exception replies */
  long bad_replies;            /* CRC, framing or content errors */
  long busy;                   /* busy (6) or acknowledge (5) replies, sent again */
} btf_modbus_counters_t;

typedef struct btf_rigdev_health {
  char light[32], camera[32], stage[32], trigger[32]; /* backend names */
  int simulated;               /* 1 if any backend is the simulator */
  btf_light_status_t light_st;
  btf_cam_counters_t cam;
  double stage_deg;
  int interlock_open;
  /* where the light or the stage is the "modbus" backend (not behind the
   * fault shim): its bus's counters; have_bus 0 otherwise */
  int have_bus;
  btf_modbus_counters_t bus;
  char last_error[256];
} btf_rigdev_health_t;

typedef struct btf_rigdev btf_rigdev_t;

/* Composes the rig from kv: "light", "camera", "stage", "trigger" name the
 * backends ("sim", "modbus", "aravis", "usb", "gpio", "none" for trigger).
 * "fault" (optional) wraps the named backends in the fault shim, e.g.
 * "camera.timeout@5,camera.lost@12,stage.slow@2,camera.corrupt@3,
 * camera.drop@4,light.timeout@7": each fires once when that role's op
 * counter reaches the countdown (1-based), like SQLite's test VFS. Unknown
 * names are BTF_EINVAL listing the built ones. Kinds, the counted ops and
 * the optional camera suffix (camera.drop@4:2 = camera 2) are documented
 * at the top of rig-fault.c: timeout -> BTF_ETIMEDOUT once; lost ->
 * BTF_EDEVICE from then on; drop -> the shot fails BTF_ETIMEDOUT naming
 * the camera; corrupt -> the shot succeeds but that camera's frame ids and
 * stamps repeat the previous shot's (ids 0 / stamps -1 before any), so an
 * executor must check that frame ids increase per camera and that stamps
 * are what it applied; slow -> a stage move taking 10x its time;
 * light.overtemp / light.interlock -> that apply is BTF_ESTATE with the
 * reason, and light status shows the bit until an apply goes through.
 * cfg and its kv are read during the call only. The sim's keys are listed
 * at the top of rig-sim.c. */
int btf_rigdev_open(const btf_rigdev_cfg_t *cfg, btf_rigdev_t **out, btf_error_t *err);
/* What open would refuse in the settings, without opening anything: each
 * configured backend's keys and values (its family's unknown keys, values
 * out of range or unparsable), and the fault spec. For btfd
 * --check-config; a device's own answers are still open's to judge. */
int btf_rigdev_check_keys(const btf_rig_t *rig, const btf_kv_t *kv, btf_error_t *err);
void btf_rigdev_close(btf_rigdev_t *r);

/* The roles, for the executor (never NULL except trigger ops). */
const btf_light_ops_t *btf_rigdev_light(btf_rigdev_t *r, void **self);
const btf_camera_ops_t *btf_rigdev_camera(btf_rigdev_t *r, void **self);
const btf_stage_ops_t *btf_rigdev_stage(btf_rigdev_t *r, void **self);
const btf_trigger_ops_t *btf_rigdev_trigger(btf_rigdev_t *r, void **self);
const btf_rig_t *btf_rigdev_geometry(const btf_rigdev_t *r);

/* Thread-safe: a snapshot for /rig and /metrics, refreshed by the owner
 * through btf_rigdev_health_update after each op it runs. */
void btf_rigdev_health(btf_rigdev_t *r, btf_rigdev_health_t *out);
void btf_rigdev_health_update(btf_rigdev_t *r, const char *last_error);
void btf_rigdev_cancel(btf_rigdev_t *r, int on);
int btf_rigdev_cancelled(const btf_rigdev_t *r);

/* The simulated camera's noise: shot i (0-based) after this call
 * draws camera c's noise from a seed mixed from (seed, i, c), so an
 * executor that calls it with seed ^ step before each step gets the same
 * frames for that step in a resumed scan as in an uninterrupted one,
 * whatever ran before. Until the first call the seed is 0. Returns 0, or
 * BTF_EUNSUPPORTED when the camera is not simulated (hardware has its own
 * noise). */
int btf_rigdev_set_noise_seed(btf_rigdev_t *r, uint64_t seed);
/* The ground truth of a simulated rig: the stored BTF directory its frames
 * are rendered from (sim.btf, or the material's cache), into buf. 0, or
 * BTF_EUNSUPPORTED when the camera is not simulated, BTF_ENOTFOUND when the
 * material is rendered without a cache (no state directory). The console
 * draws and scores a result against it. */
int btf_rigdev_sim_truth(btf_rigdev_t *r, char *buf, size_t n);

/* Backends register here (one line per backend in rig.c). */
const btf_light_ops_t *btf_light_backend(const char *name);
const btf_camera_ops_t *btf_camera_backend(const char *name);
const btf_stage_ops_t *btf_stage_backend(const char *name);
const btf_trigger_ops_t *btf_trigger_backend(const char *name);

#endif
