/* rig-fault.c — the fault shim: wraps any backend of a role and injects one
 * fault when that role's op counter reaches a countdown (SQLite's test VFS).
 *
 * Spec ("fault" key): comma-separated items ROLE.KIND@N[:CAM], N >= 1.
 *   ROLE    light | camera | stage | trigger
 *   KIND    timeout  any role: op N is not carried out; after the bounded
 *                    wait ("fault.timeout_s" rig seconds, default 5) it
 *                    returns BTF_ETIMEDOUT. Later ops work (retryable).
 *           lost     any role: op N and every op after it, queries included,
 *                    return BTF_EDEVICE; nothing reaches the device again.
 *           drop     camera: the shot runs, then fails with BTF_ETIMEDOUT
 *                    naming camera CAM (default 0): its frame never came.
 *           corrupt  camera: the shot succeeds, but camera CAM's frames
 *                    carry the previous shot's frame ids (0 before any
 *                    shot; 0 is never a real id) and its stamps (-1 before
 *                    any): a stale buffer. Pixels are left as rendered. An
 *                    executor detects it by frame ids that do not increase
 *                    per camera, or stamps that are not what it applied.
 *           dark     camera: from shot N on, camera CAM's pixels read its
 *                    black level in every exposure (a dead sensor, a lens
 *                    cap); the shots succeed. Persistent, like lost.
 *           slow     stage: the move (or home) runs, then takes 9x its rig
 *                    time again (10x in all, in *rig_s and in wall time).
 *           overtemp light: apply N is refused with BTF_ESTATE "over-
 *           interlock        temperature" / "interlock open" (the dome's
 *                    status bits), and status shows the bit until the next
 *                    apply that goes through. Nothing is lit by it.
 *           blip     light: apply N goes through, and status then shows the
 *                    latched fault bit (a door opened and shut, gone by
 *                    the time it is read) until the next apply.
 *           unready  light: wait_ready call N (counted apart, over
 *                    wait_ready calls only) never sees the dome ready:
 *                    after the bounded wait ("fault.timeout_s") it returns
 *                    BTF_ETIMEDOUT; the next call waits normally. The
 *                    pattern stays latched (a dome stuck settling).
 * Counted ops, 1-based, per role: light apply and off; camera shoot; stage
 * home and move; trigger pulse. Queries (status, position, counters,
 * interlock, n_cam), stage stop, light wait_ready and camera prepare never
 * count (so adding the settle overlap did not shift any countdown) and only
 * fail when lost; wait_ready has its own "unready" countdown above, and a
 * fault in the settle that the dome reports (over-temperature, interlock)
 * comes from the backend itself. An inner backend without wait_ready or
 * prepare (its apply settles, its shoot sets) is forwarded as a no-op of
 * rig time 0.
 * Each item fires once; two items for the same role and N are an error.
 * Wall time of an injected wait: rig seconds x "fault.time_scale" (default
 * the value of sim.time_scale if set, else 1), polling the cancel flag.
 *
 * Invariants: the shim owns the wrapped backend (closing one closes both)
 * and only adds to its counters (timeouts, missing_packets for drop and
 * corrupt). It keeps no other device state.
 */
#include "drivers/rig.h"
#include "drivers/rig-private.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

enum { R_LIGHT, R_CAMERA, R_STAGE, R_TRIGGER, N_ROLE };
enum { K_TIMEOUT = 1, K_LOST, K_DROP, K_CORRUPT, K_SLOW, K_OVERTEMP, K_INTERLOCK, K_UNREADY,
       K_DARK, K_BLIP, K_LAST = K_BLIP };
static const char *const role_names[N_ROLE] = {"light", "camera", "stage", "trigger"};
static const char *const kind_names[] = {"",     "timeout",  "lost",      "drop",   "corrupt",
                                         "slow", "overtemp", "interlock", "unready", "dark",
                                         "blip"};

typedef struct fault_item {
  int role, kind;
  long at;
  int cam;
} fault_item_t;

struct btf_fault_list {
  int n;
  fault_item_t *items;
  double timeout_s, time_scale;
};

void btf__fault_list_free(btf_fault_list_t *fl)
{
  if (!fl) return;
  free(fl->items);
  free(fl);
}

int btf__fault_has_role(const btf_fault_list_t *fl, const char *role)
{
  if (!fl || !role) return 0;
  for (int i = 0; i < fl->n; i++)
    if (strcmp(role_names[fl->items[i].role], role) == 0) return 1;
  return 0;
}

static int kind_ok(int role, int kind)
{
  if (kind == K_TIMEOUT || kind == K_LOST) return 1;
  if (kind == K_DROP || kind == K_CORRUPT || kind == K_DARK) return role == R_CAMERA;
  if (kind == K_SLOW) return role == R_STAGE;
  if (kind == K_OVERTEMP || kind == K_INTERLOCK || kind == K_UNREADY || kind == K_BLIP)
    return role == R_LIGHT;
  return 0;
}

static int parse_num(const btf_kv_t *kv, const char *key, double def, double *out,
                     btf_error_t *err)
{
  return btf__kv_num(kv, "fault", key, def, 0, HUGE_VAL, 0, out, err);
}

int btf__fault_parse(const char *spec, const btf_kv_t *kv, btf_fault_list_t **out,
                     btf_error_t *err)
{
  *out = NULL;
  static const char *const fault_keys[] = {"fault.timeout_s", "fault.time_scale"};
  int rc0 = btf__kv_check_known(kv, "fault", fault_keys, 2, err);
  if (rc0) return rc0;
  btf_fault_list_t *fl = calloc(1, sizeof *fl);
  char *copy = strdup(spec);
  size_t cap = strlen(spec) / 2 + 2;
  if (fl) fl->items = calloc(cap, sizeof *fl->items);
  if (!fl || !copy || !fl->items) {
    free(copy);
    btf__fault_list_free(fl);
    return btf_error_set(err, BTF_ENOMEM, "fault: out of memory");
  }
  int rc = 0;
  /* The sim checks its own key; a bad sim.time_scale just means 1 here. */
  double sim_scale;
  if (parse_num(kv, "sim.time_scale", 1, &sim_scale, NULL)) sim_scale = 1;
  if ((rc = parse_num(kv, "fault.timeout_s", 5, &fl->timeout_s, err)) ||
      (rc = parse_num(kv, "fault.time_scale", sim_scale, &fl->time_scale, err)))
    goto out;
  char *save = NULL;
  for (char *tok = strtok_r(copy, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
    while (*tok == ' ' || *tok == '\t') tok++;
    char *e = tok + strlen(tok);
    while (e > tok && (e[-1] == ' ' || e[-1] == '\t')) *--e = 0;
    if (!*tok) continue;
    fault_item_t it = {-1, 0, 0, 0};
    char *dot = strchr(tok, '.'), *at = strchr(tok, '@');
    int ok = dot && at && at > dot;
    if (ok) {
      for (int r = 0; r < N_ROLE; r++)
        if ((size_t)(dot - tok) == strlen(role_names[r]) &&
            strncmp(tok, role_names[r], (size_t)(dot - tok)) == 0)
          it.role = r;
      for (int k = 1; k <= K_LAST; k++)
        if ((size_t)(at - dot - 1) == strlen(kind_names[k]) &&
            strncmp(dot + 1, kind_names[k], (size_t)(at - dot - 1)) == 0)
          it.kind = k;
      char *end;
      errno = 0;
      long n = strtol(at + 1, &end, 10);
      ok = it.role >= 0 && it.kind && kind_ok(it.role, it.kind) && end != at + 1 && !errno &&
           n >= 1;
      it.at = n;
      if (ok && *end == ':') {
        char *e2;
        long c = strtol(end + 1, &e2, 10);
        ok = (it.kind == K_DROP || it.kind == K_CORRUPT || it.kind == K_DARK) && e2 != end + 1 &&
             !*e2 && c >= 0 &&
             c < 1000;
        it.cam = (int)c;
      } else if (ok && *end) {
        ok = 0;
      }
    }
    if (!ok) {
      rc = btf_error_set(err, BTF_EINVAL,
                         "fault: '%s' is not ROLE.KIND@N[:CAM] (roles light, camera, stage, "
                         "trigger; kinds timeout, lost, camera drop|corrupt|dark, stage slow, light blip|"
                         "overtemp|interlock|unready; N >= 1)",
                         tok);
      goto out;
    }
    for (int i = 0; i < fl->n; i++)
      if (fl->items[i].role == it.role && fl->items[i].at == it.at &&
          (fl->items[i].kind == K_UNREADY) == (it.kind == K_UNREADY)) { /* one countdown each */
        rc = btf_error_set(err, BTF_EINVAL, "fault: two faults for %s op %ld ('%s')",
                           role_names[it.role], it.at, tok);
        goto out;
      }
    fl->items[fl->n++] = it;
  }
  if (fl->n == 0) rc = btf_error_set(err, BTF_EINVAL, "fault: '%s' names no fault", spec);
out:
  free(copy);
  if (rc) {
    btf__fault_list_free(fl);
    return rc;
  }
  *out = fl;
  return 0;
}

/* ---- the shim ----------------------------------------------------------- */

typedef struct shim {
  btf_rigdev_t *owner;
  int role;
  const void *inner;           /* the role's ops */
  void *inner_self;
  int n;
  fault_item_t *items;
  unsigned char *fired;
  long count;
  long count_ready;            /* light: wait_ready calls (the "unready" countdown) */
  int lost;
  double timeout_s, time_scale;
  /* camera: what the previous shot delivered, per camera */
  int n_cam, n_exp_prev;
  uint64_t *prev_id;           /* n_cam * 16 */
  int *prev_pat, *prev_rot;
  long add_timeouts, add_missing;
  btf_cam_counts_t add_per[BTF_CAM_COUNTED]; /* the faults that name a camera */
  int over_temp, interlock;    /* light: status bits an injected refusal left */
  int latched;                 /* light: the latched fault bit a blip left */
  int dark_cam;                /* camera: the one reading its black level (-1: none) */
} shim_t;

static void shim_free(shim_t *s)
{
  if (!s) return;
  free(s->items);
  free(s->fired);
  free(s->prev_id);
  free(s->prev_pat);
  free(s->prev_rot);
  free(s);
}

/* Counts one op; returns the fault item that fires now, or NULL. */
static const fault_item_t *tick(shim_t *s)
{
  s->count++;
  for (int i = 0; i < s->n; i++)
    if (!s->fired[i] && s->items[i].kind != K_UNREADY && s->items[i].at == s->count) {
      s->fired[i] = 1;
      if (s->items[i].kind == K_LOST) s->lost = 1;
      return &s->items[i];
    }
  return NULL;
}

static int lost_err(shim_t *s, btf_error_t *err)
{
  return btf_error_set(err, BTF_EDEVICE, "%s: device lost (fault injected)",
                       role_names[s->role]);
}

/* The injected bounded wait, then BTF_ETIMEDOUT (BTF_ECANCELED if cancelled). */
static int fake_timeout(shim_t *s, double *rig_s, btf_error_t *err)
{
  if (rig_s) *rig_s = s->timeout_s;
  s->add_timeouts++;
  int rc = btf__rig_sleep(s->owner, s->timeout_s * s->time_scale);
  if (rc) return btf_error_set(err, rc, "%s: cancelled", role_names[s->role]);
  return btf_error_set(err, BTF_ETIMEDOUT, "%s: no answer in %g s (fault injected at op %ld)",
                       role_names[s->role], s->timeout_s, s->count);
}

/* Common head of a counted op: 0 to go on (with *f the fault to apply
 * after the inner op, or NULL), else the op's return code. */
static int counted(shim_t *s, const fault_item_t **f, double *rig_s, btf_error_t *err)
{
  *f = NULL;
  if (rig_s) *rig_s = 0;
  if (s->lost) return lost_err(s, err);
  const fault_item_t *it = tick(s);
  if (!it) return 0;
  if (it->kind == K_LOST) return lost_err(s, err);
  if (it->kind == K_TIMEOUT) return fake_timeout(s, rig_s, err);
  *f = it;
  return 0;
}

/* ---- light -------------------------------------------------------------- */

static int f_open(void **self, const btf_rigdev_cfg_t *cfg, btf_error_t *err)
{
  return btf_error_set(err, BTF_EUNSUPPORTED, "fault shim: compose it with the 'fault' key");
}

static int f_light_apply(void *self, const float *drive, int n_led, int pattern_id,
                         double *rig_s, btf_error_t *err)
{
  shim_t *s = self;
  const fault_item_t *f;
  int rc = counted(s, &f, rig_s, err);
  if (rc) return rc;
  if (f && f->kind == K_OVERTEMP) {
    s->over_temp = 1;
    return btf_error_set(err, BTF_ESTATE, "over-temperature (fault injected at apply %ld)",
                         s->count);
  }
  if (f && f->kind == K_INTERLOCK) {
    s->interlock = 1;
    return btf_error_set(err, BTF_ESTATE, "interlock open (fault injected at apply %ld)",
                         s->count);
  }
  rc = ((const btf_light_ops_t *)s->inner)->apply(s->inner_self, drive, n_led, pattern_id,
                                                   rig_s, err);
  if (!rc) s->over_temp = s->interlock = s->latched = 0;
  if (!rc && f && f->kind == K_BLIP) s->latched = 1;
  return rc;
}

static int f_light_wait_ready(void *self, double *rig_s, btf_error_t *err)
{
  shim_t *s = self;
  if (rig_s) *rig_s = 0;
  if (s->lost) return lost_err(s, err);
  s->count_ready++;
  for (int i = 0; i < s->n; i++)
    if (!s->fired[i] && s->items[i].kind == K_UNREADY && s->items[i].at == s->count_ready) {
      s->fired[i] = 1;
      if (rig_s) *rig_s = s->timeout_s;
      s->add_timeouts++;
      int rc = btf__rig_sleep(s->owner, s->timeout_s * s->time_scale);
      if (rc) return btf_error_set(err, rc, "light: cancelled");
      return btf_error_set(err, BTF_ETIMEDOUT,
                           "light: dome not ready in %g s (fault injected at wait %ld)",
                           s->timeout_s, s->count_ready);
    }
  const btf_light_ops_t *in = s->inner;
  return in->wait_ready ? in->wait_ready(s->inner_self, rig_s, err) : 0;
}

static int f_light_off(void *self, btf_error_t *err)
{
  shim_t *s = self;
  const fault_item_t *f;
  int rc = counted(s, &f, NULL, err);
  if (rc) return rc;
  return ((const btf_light_ops_t *)s->inner)->off(s->inner_self, err);
}

static int f_light_status(void *self, btf_light_status_t *st, btf_error_t *err)
{
  shim_t *s = self;
  if (s->lost) return lost_err(s, err);
  int rc = ((const btf_light_ops_t *)s->inner)->status(s->inner_self, st, err);
  if (!rc && s->over_temp) st->over_temp = 1, st->ready = 0;
  if (!rc && s->interlock) st->interlock_open = 1, st->ready = 0;
  if (!rc && s->latched) st->fault_latched = 1;
  return rc;
}

static void f_light_close(void *self)
{
  shim_t *s = self;
  ((const btf_light_ops_t *)s->inner)->close(s->inner_self);
  shim_free(s);
}

static const btf_light_ops_t fault_light_ops = {
  .name = "fault", .open = f_open, .apply = f_light_apply, .off = f_light_off,
  .status = f_light_status, .close = f_light_close, .wait_ready = f_light_wait_ready,
};

/* ---- camera ------------------------------------------------------------- */

static int f_cam_n(void *self)
{
  shim_t *s = self;
  return ((const btf_camera_ops_t *)s->inner)->n_cam(s->inner_self);
}

static int f_cam_shoot(void *self, int n_exp, const double *exposure_s, btf_cam_shot_t *out,
                       double *rig_s, btf_error_t *err)
{
  shim_t *s = self;
  const fault_item_t *f;
  int rc = counted(s, &f, rig_s, err);
  if (rc) return rc;
  rc = ((const btf_camera_ops_t *)s->inner)->shoot(s->inner_self, n_exp, exposure_s, out, rig_s,
                                                    err);
  if (rc) return rc;
  /* wrap() checked the camera index against the array. */
  int nc = out->n_cam < s->n_cam ? out->n_cam : s->n_cam;
  int cam = f && f->cam < nc ? f->cam : -1;
  /* Remember what this shot really delivered before any corruption, so a
   * corrupt frame repeats the previous real ids. */
  uint64_t keep_id[16];
  int keep_pat = -1, keep_rot = -1;
  if (cam >= 0) {
    for (int k = 0; k < out->n_exp && k < 16; k++) keep_id[k] = out->frame_id[cam * out->n_exp + k];
    keep_pat = out->stamp_pattern[cam];
    keep_rot = out->stamp_rot[cam];
  }
  if (f && f->kind == K_CORRUPT && cam >= 0) {
    for (int k = 0; k < out->n_exp; k++)
      out->frame_id[cam * out->n_exp + k] =
          k < s->n_exp_prev ? s->prev_id[cam * 16 + k] : 0;
    out->stamp_pattern[cam] = s->prev_pat[cam];
    out->stamp_rot[cam] = s->prev_rot[cam];
    s->add_missing++;
    if (cam < BTF_CAM_COUNTED) s->add_per[cam].missing_packets++;
  }
  for (int c = 0; c < nc; c++) {
    for (int k = 0; k < out->n_exp && k < 16; k++)
      s->prev_id[c * 16 + k] = c == cam ? keep_id[k] : out->frame_id[c * out->n_exp + k];
    s->prev_pat[c] = c == cam ? keep_pat : out->stamp_pattern[c];
    s->prev_rot[c] = c == cam ? keep_rot : out->stamp_rot[c];
  }
  s->n_exp_prev = out->n_exp;
  if (f && f->kind == K_DARK && cam >= 0) s->dark_cam = cam;
  if (s->dark_cam >= 0 && s->dark_cam < nc && out->raw && out->hdr) {
    const double b = out->hdr[s->dark_cam].black_dn;
    const uint16_t v = (uint16_t)(b > 0 ? (b < 65535 ? lround(b) : 65535) : 0);
    for (int k = 0; k < out->n_exp; k++) {
      uint16_t *px = out->raw + ((size_t)s->dark_cam * out->n_exp + k) * out->n_px;
      for (size_t i = 0; i < out->n_px; i++) px[i] = v;
    }
  }
  if (f && f->kind == K_DROP) {
    s->add_timeouts++;
    s->add_missing++;
    if (cam >= 0 && cam < BTF_CAM_COUNTED)
      s->add_per[cam].timeouts++, s->add_per[cam].missing_packets++;
    return btf_error_set(err, BTF_ETIMEDOUT,
                         "camera %d: frame did not arrive (dropped, fault injected at shot %ld)",
                         cam, s->count);
  }
  return 0;
}

static int f_cam_prepare(void *self, double exposure_s, double *rig_s, btf_error_t *err)
{
  shim_t *s = self;
  if (rig_s) *rig_s = 0;
  if (s->lost) return lost_err(s, err);
  const btf_camera_ops_t *in = s->inner;
  return in->prepare ? in->prepare(s->inner_self, exposure_s, rig_s, err) : 0;
}

static void f_cam_counters(void *self, btf_cam_counters_t *c)
{
  shim_t *s = self;
  ((const btf_camera_ops_t *)s->inner)->counters(s->inner_self, c);
  c->timeouts += s->add_timeouts;
  c->missing_packets += s->add_missing;
  for (int i = 0; i < c->n_per; i++) {
    c->per[i].timeouts += s->add_per[i].timeouts;
    c->per[i].missing_packets += s->add_per[i].missing_packets;
  }
}

static int f_cam_set_noise_seed(void *self, uint64_t seed)
{
  shim_t *s = self;
  const btf_camera_ops_t *in = s->inner;
  return in->set_noise_seed ? in->set_noise_seed(s->inner_self, seed) : BTF_EUNSUPPORTED;
}

static int f_cam_truth_dir(void *self, char *buf, size_t n)
{
  shim_t *s = self;
  const btf_camera_ops_t *in = s->inner;
  return in->truth_dir ? in->truth_dir(s->inner_self, buf, n) : BTF_EUNSUPPORTED;
}

static void f_cam_close(void *self)
{
  shim_t *s = self;
  ((const btf_camera_ops_t *)s->inner)->close(s->inner_self);
  shim_free(s);
}

static const btf_camera_ops_t fault_camera_ops = {
  .name = "fault", .open = f_open, .n_cam = f_cam_n, .shoot = f_cam_shoot,
  .counters = f_cam_counters, .close = f_cam_close, .set_noise_seed = f_cam_set_noise_seed,
  .prepare = f_cam_prepare, .truth_dir = f_cam_truth_dir,
};

/* ---- stage -------------------------------------------------------------- */

static int slowed(shim_t *s, const fault_item_t *f, double *rig_s, double t0, btf_error_t *err)
{
  if (!f || f->kind != K_SLOW) return 0;
  /* Nine times what the move took again, in wall time too. */
  double wall = btf_now_s() - t0;
  if (rig_s) *rig_s *= 10;
  int rc = btf__rig_sleep(s->owner, 9 * wall);
  if (rc) return btf_error_set(err, rc, "stage: cancelled during a slow move");
  return 0;
}

static int f_stage_home(void *self, double *rig_s, btf_error_t *err)
{
  shim_t *s = self;
  const fault_item_t *f;
  double t0 = btf_now_s(), t = 0;
  int rc = counted(s, &f, rig_s, err);
  if (rc) return rc;
  if ((rc = ((const btf_stage_ops_t *)s->inner)->home(s->inner_self, &t, err))) {
    if (rig_s) *rig_s = t;
    return rc;
  }
  if (rig_s) *rig_s = t;
  return slowed(s, f, rig_s, t0, err);
}

static int f_stage_move(void *self, double angle_deg, double *rig_s, btf_error_t *err)
{
  shim_t *s = self;
  const fault_item_t *f;
  double t0 = btf_now_s(), t = 0;
  int rc = counted(s, &f, rig_s, err);
  if (rc) return rc;
  if ((rc = ((const btf_stage_ops_t *)s->inner)->move(s->inner_self, angle_deg, &t, err))) {
    if (rig_s) *rig_s = t;
    return rc;
  }
  if (rig_s) *rig_s = t;
  return slowed(s, f, rig_s, t0, err);
}

static int f_stage_stop(void *self, btf_error_t *err)
{
  shim_t *s = self;
  if (s->lost) return lost_err(s, err);
  return ((const btf_stage_ops_t *)s->inner)->stop(s->inner_self, err);
}

static int f_stage_position(void *self, double *angle_deg, btf_error_t *err)
{
  shim_t *s = self;
  if (s->lost) return lost_err(s, err);
  return ((const btf_stage_ops_t *)s->inner)->position(s->inner_self, angle_deg, err);
}

static void f_stage_close(void *self)
{
  shim_t *s = self;
  ((const btf_stage_ops_t *)s->inner)->close(s->inner_self);
  shim_free(s);
}

static const btf_stage_ops_t fault_stage_ops = {
  .name = "fault", .open = f_open, .home = f_stage_home, .move = f_stage_move,
  .stop = f_stage_stop, .position = f_stage_position, .close = f_stage_close,
};

/* ---- trigger ------------------------------------------------------------ */

static int f_trig_pulse(void *self, btf_error_t *err)
{
  shim_t *s = self;
  const fault_item_t *f;
  int rc = counted(s, &f, NULL, err);
  if (rc) return rc;
  return ((const btf_trigger_ops_t *)s->inner)->pulse(s->inner_self, err);
}

static int f_trig_interlock(void *self, int *is_open, btf_error_t *err)
{
  shim_t *s = self;
  if (s->lost) return lost_err(s, err);
  return ((const btf_trigger_ops_t *)s->inner)->interlock_open(s->inner_self, is_open, err);
}

static void f_trig_close(void *self)
{
  shim_t *s = self;
  ((const btf_trigger_ops_t *)s->inner)->close(s->inner_self);
  shim_free(s);
}

static const btf_trigger_ops_t fault_trigger_ops = {
  .name = "fault", .open = f_open, .pulse = f_trig_pulse,
  .interlock_open = f_trig_interlock, .close = f_trig_close,
};

/* ---- wrapping ------------------------------------------------------------ */

static int wrap(const btf_fault_list_t *fl, btf_rigdev_t *owner, int role, const void *inner,
                void *inner_self, int n_cam, shim_t **out, btf_error_t *err)
{
  *out = NULL;
  int n = 0;
  for (int i = 0; i < fl->n; i++) n += fl->items[i].role == role;
  if (!n) return 0;
  shim_t *s = calloc(1, sizeof *s);
  if (!s) return btf_error_set(err, BTF_ENOMEM, "fault: out of memory");
  s->items = calloc((size_t)n, sizeof *s->items);
  s->fired = calloc((size_t)n, 1);
  if (n_cam > 0) {
    s->n_cam = n_cam;
    s->prev_id = calloc((size_t)n_cam * 16, sizeof *s->prev_id);
    s->prev_pat = malloc((size_t)n_cam * sizeof *s->prev_pat);
    s->prev_rot = malloc((size_t)n_cam * sizeof *s->prev_rot);
  }
  if (!s->items || !s->fired || (n_cam > 0 && (!s->prev_id || !s->prev_pat || !s->prev_rot))) {
    shim_free(s);
    return btf_error_set(err, BTF_ENOMEM, "fault: out of memory");
  }
  for (int c = 0; c < n_cam; c++) s->prev_pat[c] = s->prev_rot[c] = -1;
  s->dark_cam = -1;
  for (int i = 0; i < fl->n; i++)
    if (fl->items[i].role == role) s->items[s->n++] = fl->items[i];
  s->owner = owner;
  s->role = role;
  s->inner = inner;
  s->inner_self = inner_self;
  s->timeout_s = fl->timeout_s;
  s->time_scale = fl->time_scale;
  *out = s;
  return 0;
}

int btf__fault_wrap_light(const btf_fault_list_t *fl, btf_rigdev_t *owner,
                          const btf_light_ops_t **ops, void **self, btf_error_t *err)
{
  shim_t *s;
  int rc = wrap(fl, owner, R_LIGHT, *ops, *self, 0, &s, err);
  if (rc || !s) return rc;
  *ops = &fault_light_ops;
  *self = s;
  return 0;
}

int btf__fault_wrap_camera(const btf_fault_list_t *fl, btf_rigdev_t *owner,
                           const btf_camera_ops_t **ops, void **self, btf_error_t *err)
{
  shim_t *s;
  int n_cam = (*ops)->n_cam(*self);
  int rc = wrap(fl, owner, R_CAMERA, *ops, *self, n_cam > 0 ? n_cam : 1, &s, err);
  if (rc || !s) return rc;
  for (int i = 0; i < s->n; i++)
    if ((s->items[i].kind == K_DROP || s->items[i].kind == K_CORRUPT) &&
        s->items[i].cam >= n_cam) {
      int cam = s->items[i].cam;
      shim_free(s);
      return btf_error_set(err, BTF_EINVAL, "fault: camera %d of a %d-camera array", cam, n_cam);
    }
  *ops = &fault_camera_ops;
  *self = s;
  return 0;
}

int btf__fault_wrap_stage(const btf_fault_list_t *fl, btf_rigdev_t *owner,
                          const btf_stage_ops_t **ops, void **self, btf_error_t *err)
{
  shim_t *s;
  int rc = wrap(fl, owner, R_STAGE, *ops, *self, 0, &s, err);
  if (rc || !s) return rc;
  *ops = &fault_stage_ops;
  *self = s;
  return 0;
}

int btf__fault_wrap_trigger(const btf_fault_list_t *fl, btf_rigdev_t *owner,
                            const btf_trigger_ops_t **ops, void **self, btf_error_t *err)
{
  shim_t *s;
  int rc = wrap(fl, owner, R_TRIGGER, *ops, *self, 0, &s, err);
  if (rc || !s) return rc;
  *ops = &fault_trigger_ops;
  *self = s;
  return 0;
}
