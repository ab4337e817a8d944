/* classes.h — the material classes a default scan may name.
 *
 * Two kinds:
 *  - built-in: sim/'s synthetic leather, fabric, metal and broad (config.h), whose
 *    training samples are rendered;
 *  - a lab's: a directory of stored BTFs of one class (measured ones
 *    through `btf import`, or synthetic), registered while btfd runs
 *    (POST /api/v1/classes, `btf scan class-add`) and kept in
 *    STATE/classes.json, so it survives a restart.
 * Either is trained on its first scan by the defaults (defaults.h). The
 * registry owns the list; every call takes its mutex, so the REST threads
 * and the dispatcher share it.
 */
#ifndef BTFD_CLASSES_H
#define BTFD_CLASSES_H

#include "core/core.h"

#define BTFD_CLASSES_MAX 32

typedef struct btfd_class {
  char name[32];
  char dir[1024];              /* a lab's: its database; "" for a built-in */
  int n_entries;               /* a lab's: complete entries when registered */
} btfd_class_t;

typedef struct btfd_classes btfd_classes_t;

/* Reads STATE/classes.json if it exists (a damaged one is an error: the
 * scans that name its classes would otherwise fail later, one by one). */
int btfd_classes_open(const char *state_dir, btfd_classes_t **out, btf_error_t *err);
void btfd_classes_free(btfd_classes_t *r);

/* 1 and *out (may be NULL) for a known class, else 0. */
int btfd_classes_get(btfd_classes_t *r, const char *name, btfd_class_t *out);
/* Every class, built-ins first: the count, and class i into *out. */
int btfd_classes_count(btfd_classes_t *r);
int btfd_classes_at(btfd_classes_t *r, int i, btfd_class_t *out);
/* The names, comma-separated, for messages. */
void btfd_classes_names(btfd_classes_t *r, char *buf, size_t n);

/* Registers a lab's class: name 1..31 of [a-z0-9_-] starting with a letter,
 * not taken; dir an absolute path to a database (core.h btf_db_list) of at
 * least 2 complete stored BTFs, all of the rig's geometry. Written to
 * classes.json before it is visible. BTF_EINVAL (bad name or directory),
 * BTF_ESTATE (taken), BTF_EMISMATCH (another geometry), BTF_ERANGE (full). */
int btfd_classes_add(btfd_classes_t *r, const char *name, const char *dir,
                     const btf_rig_t *rig, btf_error_t *err);

#endif
