/* rig-private.h — what the composer (rig.c) and the backends share, and
 * nothing outside drivers/ includes (STYLE.md: libuv's internal headers).
 *
 * The composer hands each backend it opens cfg->owner; through it a backend
 * polls the cancel flag while it waits and finds the state a family of
 * backends shares (one slot per family: the sim world). Owner NULL (a
 * backend opened alone, as some tests do) means: never cancelled, no slot.
 */
#ifndef BTF_RIG_PRIVATE_H
#define BTF_RIG_PRIVATE_H

#include "drivers/rig.h"

/* The backends rig.c registers (one line each there). */
extern const btf_light_ops_t btf__sim_light_ops;
extern const btf_camera_ops_t btf__sim_camera_ops;
extern const btf_stage_ops_t btf__sim_stage_ops;
extern const btf_trigger_ops_t btf__sim_trigger_ops;
/* Hardware backends, each built only with its meson feature (drivers/
 * meson.build defines BTF_HAVE_<LIB> when it compiles the file). */
/* Each family's key check: what its open parses from the settings (unknown
 * keys, values out of range), without touching a device; for
 * btf_rigdev_check_keys (btfd --check-config). */
#ifdef BTF_HAVE_MODBUS
extern const btf_light_ops_t btf__modbus_light_ops;  /* rig-modbus.c, "modbus" */
extern const btf_stage_ops_t btf__modbus_stage_ops;  /* rig-modbus.c, "modbus" */
int btf__modbus_check(const btf_kv_t *kv, btf_error_t *err);
#endif
#ifdef BTF_HAVE_ARAVIS
extern const btf_camera_ops_t btf__aravis_camera_ops; /* rig-aravis.c, "aravis" */
int btf__aravis_check(const btf_rig_t *rig, const btf_kv_t *kv, btf_error_t *err);
#endif
#ifdef BTF_HAVE_GPIOD
extern const btf_trigger_ops_t btf__gpio_trigger_ops; /* rig-gpio.c, "gpio" */
int btf__gpio_check(const btf_kv_t *kv, btf_error_t *err);
#endif
#ifdef BTF_HAVE_USB
extern const btf_stage_ops_t btf__usb_stage_ops;     /* rig-usb.c, "usb" */
int btf__usb_check(const btf_kv_t *kv, btf_error_t *err);
/* The bulk transfer the usb backend uses (libusb_bulk_transfer's shape,
 * the handle as void *): a test puts a transport in between to make a
 * reply come late, which umockdev's scripts cannot time. */
typedef int (*btf__usb_xfer_fn)(void *h, unsigned char ep, unsigned char *data, int len,
                                int *done, unsigned timeout_ms);
extern btf__usb_xfer_fn btf__usb_xfer;
int btf__usb_xfer_libusb(void *h, unsigned char ep, unsigned char *data, int len, int *done,
                         unsigned timeout_ms);
#endif
int btf__sim_check(const btf_kv_t *kv, btf_error_t *err);

/* The slot of a family of backends: "sim", "modbus" (the dome and the
 * turntable may share one bus: an RTU line can be opened only once),
 * "aravis" (NULL when owner is NULL or the family is unknown). The first backend of
 * the family to open stores its shared state there; the state counts its
 * users and the last one to close frees it and clears the slot. */
void **btf__rigdev_slot(btf_rigdev_t *owner, const char *family);

/* The composed rig's trigger role, for a camera backend set to hardware
 * trigger: calls the trigger's pulse. BTF_EUNSUPPORTED when the rig has
 * no trigger (trigger = none) or owner is NULL. Owner thread only. */
int btf__rigdev_trigger_pulse(btf_rigdev_t *owner, btf_error_t *err);

/* Sleeps wall_s (<= 0: returns at once), polling the owner's cancel flag
 * every 5 ms: returns 0, or BTF_ECANCELED as soon as it is set. */
int btf__rig_sleep(btf_rigdev_t *owner, double wall_s);

/* 1 for "1|on|true|yes", 0 for "0|off|false|no", -1 otherwise. */
int btf__parse_bool(const char *s);

/* Settings checks every backend shares, so their messages read alike.
 * btf__kv_check_known: every key of kv that starts with "FAMILY." must be
 * one of known[0..n): else BTF_EINVAL "FAMILY: unknown key 'K' (known:
 * ...)". btf__kv_num: key absent -> *out = def, 0; else the value must
 * parse whole as a finite number in [lo, hi] (an integer if whole), else
 * BTF_EINVAL "FAMILY: KEY = 'V' is not a [whole ]number in [lo, hi]". */
int btf__kv_check_known(const btf_kv_t *kv, const char *family, const char *const *known, int n,
                        btf_error_t *err);
int btf__kv_num(const btf_kv_t *kv, const char *family, const char *key, double def, double lo,
                double hi, int whole, double *out, btf_error_t *err);

/* ---- the fault shim (rig-fault.c) -------------------------------------
 * btf__fault_parse checks a "fault" value (grammar in rig.h) against the
 * roles and kinds and returns a parsed list, or BTF_EINVAL naming the key
 * and the item. btf__fault_wrap_* wrap an opened backend (*ops, *self) of
 * that role if the list names it, replacing both with the shim's (closing
 * the shim closes the inner backend); without a fault for the role they
 * leave both alone. 0 or BTF_ENOMEM (the inner backend is untouched). */
typedef struct btf_fault_list btf_fault_list_t;
int btf__fault_parse(const char *spec, const btf_kv_t *kv, btf_fault_list_t **out,
                     btf_error_t *err);
void btf__fault_list_free(btf_fault_list_t *fl);
int btf__fault_has_role(const btf_fault_list_t *fl, const char *role);
int btf__fault_wrap_light(const btf_fault_list_t *fl, btf_rigdev_t *owner,
                          const btf_light_ops_t **ops, void **self, btf_error_t *err);
int btf__fault_wrap_camera(const btf_fault_list_t *fl, btf_rigdev_t *owner,
                           const btf_camera_ops_t **ops, void **self, btf_error_t *err);
int btf__fault_wrap_stage(const btf_fault_list_t *fl, btf_rigdev_t *owner,
                          const btf_stage_ops_t **ops, void **self, btf_error_t *err);
int btf__fault_wrap_trigger(const btf_fault_list_t *fl, btf_rigdev_t *owner,
                            const btf_trigger_ops_t **ops, void **self, btf_error_t *err);

/* Test hook (rig-sim.c): the true radiance camera cam's last shot
 * rendered (n_tx floats, before the camera model), or NULL when the owner
 * has no sim world. Valid until the next shot or close. */
const float *btf__sim_truth(btf_rigdev_t *owner, int cam);

#endif
