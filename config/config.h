/* config.h — configuration files: rig descriptions (config/rigs/NAME.ini).
 * btfd.conf joins this module with the daemon.
 *
 * A rig is named by preset ("small") or by path ("./myrig.ini"). A name is
 * looked up in $BTF_RIG_DIR, then the installed rigs directory, then the
 * presets built into core/ — which the shipped files must equal (a unit test
 * holds them to it), so `btf` works from any directory without files.
 * Parsing is strict: an unknown section or key, or a value that is not a
 * number in range, is an error naming the file and line. Sections: [rig],
 * [camera], [timing] (docs/rig-model.md). */
#ifndef BTF_CONFIG_H
#define BTF_CONFIG_H

#include "core/core.h"
/* Types and defaults only (no link dependency on sim/). */
#include "model/physics.h"

/* Parses one rig INI file into params. */
int btf_config_rig_params_file(const char *path, btf_rig_params_t *p, btf_error_t *err);
/* Resolves spec (a preset name or a path) and builds the rig. If where is
 * non-NULL it receives the file used, or "built-in". */
int btf_config_rig_load(const char *spec, btf_rig_t *rig, char *where, size_t where_len,
                        btf_error_t *err);

/* [camera] and [timing] of a rig file (model/physics.h records); keys a file
 * omits keep the built-in defaults. The _load form resolves spec as
 * btf_config_rig_load does; a built-in preset without a file gives the
 * defaults and where = "built-in". Errors name file and line like the rest. */
int btf_config_rig_phys_file(const char *path, btf_cam_model_t *cam, btf_timing_t *tim,
                             btf_error_t *err);
int btf_config_rig_phys_load(const char *spec, btf_cam_model_t *cam, btf_timing_t *tim,
                             char *where, size_t where_len, btf_error_t *err);
/* Camera and timing records for data of geometry geom: spec (a preset name
 * or a rig file) when given, which must then describe geom (BTF_EMISMATCH
 * naming both otherwise); without spec, the rig file named like geom, or
 * the built-in records for a geometry without one (imported, custom).
 * where receives the file used or "built-in". */
int btf_config_rig_phys_for(const char *spec, const btf_rig_t *geom, btf_cam_model_t *cam,
                            btf_timing_t *tim, char *where, size_t where_len,
                            btf_error_t *err);

#endif
