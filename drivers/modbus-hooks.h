/* modbus-hooks.h — what the Modbus backend (rig-modbus.c) shows its tests
 * and benchmarks beyond the rig interface: the bus counters. Private to
 * drivers/ and its tests, like rig-private.h. */
#ifndef BTF_MODBUS_HOOKS_H
#define BTF_MODBUS_HOOKS_H

#include "drivers/rig.h" /* btf_modbus_counters_t, which the health shows too */

/* Counters of the bus a light or stage self of the "modbus" backend uses
 * (shared by both when they share the bus). 0, or BTF_EINVAL when self is
 * not a Modbus backend's. */
int btf__modbus_counters(const void *self, btf_modbus_counters_t *out);

#endif
