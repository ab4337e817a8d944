/* config.h — configuration files: rig descriptions (config/rigs/NAME.ini).
 * btfd.conf joins this module with the daemon.
 *
 * A rig is named by preset ("small") or by path ("./myrig.ini"). A name is
 * looked up in $BTF_RIG_DIR, then the installed rigs directory, then the
 * presets built into core/ — which the shipped files must equal (a unit test
 * holds them to it), so `btf` works from any directory without files.
 * Parsing is strict: an unknown section or key, or a value that is not a
 * number in range, is an error naming the file and line. */
#ifndef BTF_CONFIG_H
#define BTF_CONFIG_H

#include "core/core.h"

/* Parses one rig INI file into params. */
int btf_config_rig_params_file(const char *path, btf_rig_params_t *p, btf_error_t *err);
/* Resolves spec (a preset name or a path) and builds the rig. If where is
 * non-NULL it receives the file used, or "built-in". */
int btf_config_rig_load(const char *spec, btf_rig_t *rig, char *where, size_t where_len,
                        btf_error_t *err);

#endif
