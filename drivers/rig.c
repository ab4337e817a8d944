/* rig.c — composition of a rig device from backends named in the settings
 * (rig.h), the settings list, the health snapshot and the cancel flag.
 *
 * Model. btf_rigdev_open reads "light", "camera", "stage" (required) and
 * "trigger" (optional, default "none"), looks each name up in the backend
 * tables below (one line per backend, as libmodbus adds a transport), opens
 * them in that order with cfg->owner pointing at the new device, then wraps
 * the roles the "fault" key names in the fault shim (rig-fault.c). A failed
 * open closes what was opened, in reverse order, and leaves *out NULL.
 *
 * Invariants. The device owns the backends' selves and the geometry copy.
 * The health snapshot is the only state read from other threads: it is
 * written and copied under mu and nowhere else. The cancel flag is an
 * atomic int that backends poll while they wait (btf__rig_sleep). The
 * per-family slots (the sim world) belong to the backends of that family;
 * the device only holds the pointer.
 */
#include "drivers/rig.h"
#include "drivers/rig-private.h"
#include "drivers/modbus-hooks.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <time.h>

/* ---- settings ---------------------------------------------------------- */

const char *btf_kv_get(const btf_kv_t *kv, const char *key)
{
  if (!kv || !key) return NULL;
  for (int i = 0; i < kv->n; i++)
    if (strcmp(kv->key[i], key) == 0) return kv->val[i];
  return NULL;
}

int btf_kv_set(btf_kv_t *kv, const char *key, const char *val)
{
  if (!kv || !key || !val) return BTF_EINVAL;
  for (int i = 0; i < kv->n; i++)
    if (strcmp(kv->key[i], key) == 0) {
      char *v = strdup(val);
      if (!v) return BTF_ENOMEM;
      free(kv->val[i]);
      kv->val[i] = v;
      return 0;
    }
  char **nk = realloc(kv->key, (size_t)(kv->n + 1) * sizeof *nk);
  if (!nk) return BTF_ENOMEM;
  kv->key = nk;
  char **nv = realloc(kv->val, (size_t)(kv->n + 1) * sizeof *nv);
  if (!nv) return BTF_ENOMEM;
  kv->val = nv;
  char *k = strdup(key), *v = strdup(val);
  if (!k || !v) {
    free(k);
    free(v);
    return BTF_ENOMEM;
  }
  kv->key[kv->n] = k;
  kv->val[kv->n] = v;
  kv->n++;
  return 0;
}

void btf_kv_free(btf_kv_t *kv)
{
  if (!kv) return;
  for (int i = 0; i < kv->n; i++) {
    free(kv->key[i]);
    free(kv->val[i]);
  }
  free(kv->key);
  free(kv->val);
  memset(kv, 0, sizeof *kv);
}

int btf__parse_bool(const char *s)
{
  if (!s) return -1;
  static const char *on[] = {"1", "on", "true", "yes"}, *off[] = {"0", "off", "false", "no"};
  for (int i = 0; i < 4; i++) {
    if (strcasecmp(s, on[i]) == 0) return 1;
    if (strcasecmp(s, off[i]) == 0) return 0;
  }
  return -1;
}

int btf__kv_check_known(const btf_kv_t *kv, const char *family, const char *const *known, int n,
                        btf_error_t *err)
{
  size_t fl = strlen(family);
  for (int i = 0; kv && i < kv->n; i++) {
    if (strncmp(kv->key[i], family, fl) != 0 || kv->key[i][fl] != '.') continue;
    int k = 0;
    while (k < n && strcmp(kv->key[i], known[k]) != 0) k++;
    if (k < n) continue;
    char list[1024];
    size_t at = 0;
    list[0] = 0;
    for (int j = 0; j < n && at < sizeof list; j++)
      at += (size_t)snprintf(list + at, sizeof list - at, "%s%s", j ? ", " : "", known[j]);
    return btf_error_set(err, BTF_EINVAL, "%s: unknown key '%.100s' (known: %s)", family,
                         kv->key[i], list);
  }
  return 0;
}

int btf__kv_num(const btf_kv_t *kv, const char *family, const char *key, double def, double lo,
                double hi, int whole, double *out, btf_error_t *err)
{
  const char *v = btf_kv_get(kv, key);
  *out = def;
  if (!v) return 0;
  double d;
  if (btf_parse_double(v, lo, hi, &d) || (whole && d != floor(d)))
    return btf_error_set(err, BTF_EINVAL, "%s: %s = '%.100s' is not a %snumber in [%g, %g]",
                         family, key, v, whole ? "whole " : "", lo, hi);
  *out = d;
  return 0;
}

/* ---- camera shots ------------------------------------------------------ */

int btf_cam_shot_alloc(btf_cam_shot_t *s, int n_cam, int n_exp, size_t n_px)
{
  if (!s) return BTF_EINVAL;
  memset(s, 0, sizeof *s);
  if (n_cam < 1 || n_exp < 1 || n_exp > 16 || n_px < 1) return BTF_EINVAL;
  s->n_cam = n_cam;
  s->n_exp = n_exp;
  s->n_px = n_px;
  s->raw = btf_alloc((size_t)n_cam * n_exp * n_px * sizeof *s->raw);
  s->frame_id = calloc((size_t)n_cam * n_exp, sizeof *s->frame_id);
  s->stamp_pattern = malloc((size_t)n_cam * sizeof *s->stamp_pattern);
  s->stamp_rot = malloc((size_t)n_cam * sizeof *s->stamp_rot);
  s->hdr = calloc((size_t)n_cam, sizeof *s->hdr);
  if (!s->raw || !s->frame_id || !s->stamp_pattern || !s->stamp_rot || !s->hdr) {
    btf_cam_shot_free(s);
    return BTF_ENOMEM;
  }
  for (int c = 0; c < n_cam; c++) s->stamp_pattern[c] = s->stamp_rot[c] = -1;
  return 0;
}

void btf_cam_shot_free(btf_cam_shot_t *s)
{
  if (!s) return;
  btf_free(s->raw);
  free(s->frame_id);
  free(s->stamp_pattern);
  free(s->stamp_rot);
  free(s->hdr);
  memset(s, 0, sizeof *s);
}

/* ---- backend tables ---------------------------------------------------- */

static const btf_light_ops_t *const light_backends[] = {
    &btf__sim_light_ops,
#ifdef BTF_HAVE_MODBUS
    &btf__modbus_light_ops,
#endif
};
static const btf_camera_ops_t *const camera_backends[] = {
    &btf__sim_camera_ops,
#ifdef BTF_HAVE_ARAVIS
    &btf__aravis_camera_ops,
#endif
};
static const btf_stage_ops_t *const stage_backends[] = {
    &btf__sim_stage_ops,
#ifdef BTF_HAVE_MODBUS
    &btf__modbus_stage_ops,
#endif
#ifdef BTF_HAVE_USB
    &btf__usb_stage_ops,
#endif
};
static const btf_trigger_ops_t *const trigger_backends[] = {
    &btf__sim_trigger_ops,
#ifdef BTF_HAVE_GPIOD
    &btf__gpio_trigger_ops,
#endif
};
#define N_OF(a) ((int)(sizeof(a) / sizeof((a)[0])))

#define LOOKUP(tab, name)                                                      \
  do {                                                                         \
    if (!(name)) return NULL;                                                  \
    for (int i_ = 0; i_ < N_OF(tab); i_++)                                     \
      if (strcmp(tab[i_]->name, (name)) == 0) return tab[i_];                  \
    return NULL;                                                               \
  } while (0)

const btf_light_ops_t *btf_light_backend(const char *name) { LOOKUP(light_backends, name); }
const btf_camera_ops_t *btf_camera_backend(const char *name) { LOOKUP(camera_backends, name); }
const btf_stage_ops_t *btf_stage_backend(const char *name) { LOOKUP(stage_backends, name); }
const btf_trigger_ops_t *btf_trigger_backend(const char *name)
{
  LOOKUP(trigger_backends, name);
}

/* "sim" or "sim, none" for error messages. */
static void built_list(char *buf, size_t n, const char *const *names, int count, int with_none)
{
  buf[0] = 0;
  size_t at = 0;
  for (int i = 0; i < count + with_none && at < n; i++)
    at += (size_t)snprintf(buf + at, n - at, "%s%s", i ? ", " : "",
                           i < count ? names[i] : "none");
}

/* ---- the device -------------------------------------------------------- */

#define N_FAMILY 3
static const char *const families[N_FAMILY] = {"sim", "modbus", "aravis"};

struct btf_rigdev {
  btf_rig_t rig;
  const btf_light_ops_t *light;
  void *light_self;
  const btf_camera_ops_t *camera;
  void *camera_self;
  const btf_stage_ops_t *stage;
  void *stage_self;
  const btf_trigger_ops_t *trigger; /* NULL for "none" */
  void *trigger_self;
  atomic_int cancel;
  void *slot[N_FAMILY];
  pthread_mutex_t mu;
  btf_rigdev_health_t health; /* under mu */
};

void **btf__rigdev_slot(btf_rigdev_t *owner, const char *family)
{
  if (!owner || !family) return NULL;
  for (int i = 0; i < N_FAMILY; i++)
    if (strcmp(families[i], family) == 0) return &owner->slot[i];
  return NULL;
}

int btf__rigdev_trigger_pulse(btf_rigdev_t *owner, btf_error_t *err)
{
  if (!owner || !owner->trigger)
    return btf_error_set(err, BTF_EUNSUPPORTED, "rig: hardware trigger needs a trigger backend "
                                                "(trigger = none)");
  return owner->trigger->pulse(owner->trigger_self, err);
}

int btf__rig_sleep(btf_rigdev_t *owner, double wall_s)
{
  if (owner && atomic_load(&owner->cancel)) return BTF_ECANCELED;
  if (!(wall_s > 0)) return 0;
  double end = btf_now_s() + wall_s;
  for (;;) {
    double left = end - btf_now_s();
    if (left <= 0) return 0;
    double nap = left < 0.005 ? left : 0.005;
    struct timespec ts = {(time_t)nap, (long)((nap - (time_t)nap) * 1e9)};
    nanosleep(&ts, NULL);
    if (owner && atomic_load(&owner->cancel)) return BTF_ECANCELED;
  }
}

static int role_name(const btf_kv_t *kv, const char *role, int optional, const char **out,
                     const char *const *names, int count, btf_error_t *err)
{
  const char *v = btf_kv_get(kv, role);
  char built[256];
  built_list(built, sizeof built, names, count, optional);
  if (!v || !*v) {
    if (optional) {
      *out = "none";
      return 0;
    }
    return btf_error_set(err, BTF_EINVAL, "rig: key '%s' missing (built: %s)", role, built);
  }
  if (optional && strcmp(v, "none") == 0) {
    *out = v;
    return 0;
  }
  for (int i = 0; i < count; i++)
    if (strcmp(names[i], v) == 0) {
      *out = v;
      return 0;
    }
  return btf_error_set(err, BTF_EINVAL, "rig: %s = '%s' is not a built backend (built: %s)", role,
                       v, built);
}

static void close_roles(btf_rigdev_t *r)
{
  if (r->trigger && r->trigger_self) r->trigger->close(r->trigger_self);
  if (r->stage && r->stage_self) r->stage->close(r->stage_self);
  if (r->camera && r->camera_self) r->camera->close(r->camera_self);
  if (r->light && r->light_self) r->light->close(r->light_self);
  r->trigger_self = r->stage_self = r->camera_self = r->light_self = NULL;
}

int btf_rigdev_check_keys(const btf_rig_t *rig, const btf_kv_t *kv, btf_error_t *err)
{
  const char *roles[4] = {"light", "camera", "stage", "trigger"};
  int rc = 0;
  for (int i = 0; i < 4 && !rc; i++) {
    const char *v = btf_kv_get(kv, roles[i]);
    if (!v) continue;
    if (!strcmp(v, "sim")) rc = btf__sim_check(kv, err);
#ifdef BTF_HAVE_MODBUS
    else if (!strcmp(v, "modbus")) rc = btf__modbus_check(kv, err);
#endif
#ifdef BTF_HAVE_ARAVIS
    else if (!strcmp(v, "aravis")) rc = btf__aravis_check(rig, kv, err);
#endif
#ifdef BTF_HAVE_GPIOD
    else if (!strcmp(v, "gpio")) rc = btf__gpio_check(kv, err);
#endif
#ifdef BTF_HAVE_USB
    else if (!strcmp(v, "usb")) rc = btf__usb_check(kv, err);
#endif
  }
  (void)rig;
  const char *fspec = btf_kv_get(kv, "fault");
  if (!rc && fspec && *fspec) {
    btf_fault_list_t *fl = NULL;
    rc = btf__fault_parse(fspec, kv, &fl, err);
    btf__fault_list_free(fl);
  }
  return rc;
}

int btf_rigdev_open(const btf_rigdev_cfg_t *cfg, btf_rigdev_t **out, btf_error_t *err)
{
  if (!out) return btf_error_set(err, BTF_EINVAL, "rig: no output");
  *out = NULL;
  if (!cfg || !cfg->rig || !cfg->kv)
    return btf_error_set(err, BTF_EINVAL, "rig: missing geometry or settings");
  const char *ln[N_OF(light_backends)], *cn[N_OF(camera_backends)], *sn[N_OF(stage_backends)],
      *tn[N_OF(trigger_backends)];
  for (int i = 0; i < N_OF(light_backends); i++) ln[i] = light_backends[i]->name;
  for (int i = 0; i < N_OF(camera_backends); i++) cn[i] = camera_backends[i]->name;
  for (int i = 0; i < N_OF(stage_backends); i++) sn[i] = stage_backends[i]->name;
  for (int i = 0; i < N_OF(trigger_backends); i++) tn[i] = trigger_backends[i]->name;
  const char *lname = NULL, *cname = NULL, *sname = NULL, *tname = NULL;
  int rc;
  if ((rc = role_name(cfg->kv, "light", 0, &lname, ln, N_OF(ln), err)) ||
      (rc = role_name(cfg->kv, "camera", 0, &cname, cn, N_OF(cn), err)) ||
      (rc = role_name(cfg->kv, "stage", 0, &sname, sn, N_OF(sn), err)) ||
      (rc = role_name(cfg->kv, "trigger", 1, &tname, tn, N_OF(tn), err)))
    return rc;
  btf_fault_list_t *fl = NULL;
  const char *fspec = btf_kv_get(cfg->kv, "fault");
  if (fspec && *fspec && (rc = btf__fault_parse(fspec, cfg->kv, &fl, err))) return rc;
  if (fl && strcmp(tname, "none") == 0 && btf__fault_has_role(fl, "trigger")) {
    btf__fault_list_free(fl);
    return btf_error_set(err, BTF_EINVAL, "rig: fault names the trigger but trigger = none");
  }

  btf_rigdev_t *r = calloc(1, sizeof *r);
  if (!r) {
    btf__fault_list_free(fl);
    return btf_error_set(err, BTF_ENOMEM, "rig: out of memory");
  }
  atomic_init(&r->cancel, 0);
  pthread_mutex_init(&r->mu, NULL);
  if (btf_rig_copy(&r->rig, cfg->rig)) {
    rc = btf_error_set(err, BTF_ENOMEM, "rig: out of memory");
    goto fail;
  }
  btf_rigdev_cfg_t c = *cfg;
  c.owner = r;
  c.rig = &r->rig;
  r->light = btf_light_backend(lname);
  r->camera = btf_camera_backend(cname);
  r->stage = btf_stage_backend(sname);
  r->trigger = strcmp(tname, "none") == 0 ? NULL : btf_trigger_backend(tname);
  /* Each open leaves self NULL on failure, so close_roles closes exactly
   * the roles that opened. */
  if ((rc = r->light->open(&r->light_self, &c, err))) goto fail;
  if ((rc = r->camera->open(&r->camera_self, &c, err))) goto fail;
  if ((rc = r->stage->open(&r->stage_self, &c, err))) goto fail;
  if (r->trigger && (rc = r->trigger->open(&r->trigger_self, &c, err))) goto fail;

  btf_rigdev_health_t *h = &r->health;
  snprintf(h->light, sizeof h->light, "%s", lname);
  snprintf(h->camera, sizeof h->camera, "%s", cname);
  snprintf(h->stage, sizeof h->stage, "%s", sname);
  snprintf(h->trigger, sizeof h->trigger, "%s", tname);
  h->simulated = !strcmp(lname, "sim") || !strcmp(cname, "sim") || !strcmp(sname, "sim") ||
                 !strcmp(tname, "sim");
  h->light_st.temperature_c = NAN;
  h->stage_deg = NAN;
  if (fl) {
    /* The shim marks itself in the names so /rig shows that faults are on. */
    if ((rc = btf__fault_wrap_light(fl, r, &r->light, &r->light_self, err)) ||
        (rc = btf__fault_wrap_camera(fl, r, &r->camera, &r->camera_self, err)) ||
        (rc = btf__fault_wrap_stage(fl, r, &r->stage, &r->stage_self, err)) ||
        (r->trigger && (rc = btf__fault_wrap_trigger(fl, r, &r->trigger, &r->trigger_self, err))))
      goto fail;
    const char *roles[4] = {"light", "camera", "stage", "trigger"};
    char *names[4] = {h->light, h->camera, h->stage, h->trigger};
    for (int i = 0; i < 4; i++)
      if (btf__fault_has_role(fl, roles[i])) {
        char tmp[32];
        snprintf(tmp, sizeof tmp, "%s", names[i]);
        snprintf(names[i], 32, "%.24s+fault", tmp);
      }
    btf__fault_list_free(fl);
    fl = NULL;
  }
  *out = r;
  return 0;
fail:
  btf__fault_list_free(fl);
  close_roles(r);
  btf_rig_free(&r->rig);
  pthread_mutex_destroy(&r->mu);
  free(r);
  return rc;
}

void btf_rigdev_close(btf_rigdev_t *r)
{
  if (!r) return;
  close_roles(r);
  btf_rig_free(&r->rig);
  pthread_mutex_destroy(&r->mu);
  free(r);
}

const btf_light_ops_t *btf_rigdev_light(btf_rigdev_t *r, void **self)
{
  if (self) *self = r->light_self;
  return r->light;
}
const btf_camera_ops_t *btf_rigdev_camera(btf_rigdev_t *r, void **self)
{
  if (self) *self = r->camera_self;
  return r->camera;
}
const btf_stage_ops_t *btf_rigdev_stage(btf_rigdev_t *r, void **self)
{
  if (self) *self = r->stage_self;
  return r->stage;
}
const btf_trigger_ops_t *btf_rigdev_trigger(btf_rigdev_t *r, void **self)
{
  if (self) *self = r->trigger_self;
  return r->trigger;
}
const btf_rig_t *btf_rigdev_geometry(const btf_rigdev_t *r) { return &r->rig; }

void btf_rigdev_health(btf_rigdev_t *r, btf_rigdev_health_t *out)
{
  pthread_mutex_lock(&r->mu);
  *out = r->health;
  pthread_mutex_unlock(&r->mu);
}

/* Owner thread only: asks every role for its state (status, counters,
 * position, interlock: none of these count as fault-shim ops), then
 * publishes under mu. A role whose query fails keeps its previous values
 * and its error becomes last_error unless the caller gave one. last_error
 * NULL keeps the previous message; "" clears it. */
void btf_rigdev_health_update(btf_rigdev_t *r, const char *last_error)
{
  btf_light_status_t ls;
  btf_cam_counters_t cc = {0};
  double deg = NAN;
  int lock_open = 0, have_ls = 0, have_deg = 0, have_lock = 0;
  btf_error_t e = {0};
  char qerr[256] = "";
  if (r->light->status(r->light_self, &ls, &e) == 0)
    have_ls = 1;
  else
    snprintf(qerr, sizeof qerr, "light status: %.200s", e.msg);
  r->camera->counters(r->camera_self, &cc);
  if (r->stage->position(r->stage_self, &deg, &e) == 0)
    have_deg = 1;
  else if (!qerr[0])
    snprintf(qerr, sizeof qerr, "stage position: %.200s", e.msg);
  if (r->trigger) {
    if (r->trigger->interlock_open(r->trigger_self, &lock_open, &e) == 0)
      have_lock = 1;
    else if (!qerr[0])
      snprintf(qerr, sizeof qerr, "interlock: %.200s", e.msg);
  }
  btf_modbus_counters_t bus = {0};
  int have_bus = 0;
#ifdef BTF_HAVE_MODBUS
  /* the backend checks that self is its own (the fault shim's is not) */
  have_bus = (!strcmp(r->light->name, "modbus") && !btf__modbus_counters(r->light_self, &bus)) ||
             (!strcmp(r->stage->name, "modbus") && !btf__modbus_counters(r->stage_self, &bus));
#endif
  pthread_mutex_lock(&r->mu);
  btf_rigdev_health_t *h = &r->health;
  h->have_bus = have_bus;
  h->bus = bus;
  if (have_ls) h->light_st = ls;
  h->cam = cc;
  if (have_deg) h->stage_deg = deg;
  if (have_lock) h->interlock_open = lock_open;
  if (have_ls && ls.interlock_open) h->interlock_open = 1;
  if (last_error)
    snprintf(h->last_error, sizeof h->last_error, "%s", last_error);
  else if (qerr[0])
    snprintf(h->last_error, sizeof h->last_error, "%s", qerr);
  pthread_mutex_unlock(&r->mu);
}

void btf_rigdev_cancel(btf_rigdev_t *r, int on) { atomic_store(&r->cancel, on ? 1 : 0); }

int btf_rigdev_cancelled(const btf_rigdev_t *r)
{
  return atomic_load(&((btf_rigdev_t *)r)->cancel);
}

int btf_rigdev_set_noise_seed(btf_rigdev_t *r, uint64_t seed)
{
  if (!r) return BTF_EINVAL;
  if (!r->camera->set_noise_seed) return BTF_EUNSUPPORTED;
  return r->camera->set_noise_seed(r->camera_self, seed);
}

int btf_rigdev_sim_truth(btf_rigdev_t *r, char *buf, size_t n)
{
  if (!r || !buf || n == 0) return BTF_EINVAL;
  buf[0] = 0;
  if (!r->camera->truth_dir) return BTF_EUNSUPPORTED;
  return r->camera->truth_dir(r->camera_self, buf, n);
}
