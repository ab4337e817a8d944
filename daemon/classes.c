/* classes.c — the registry of material classes (classes.h).
 *
 * STATE/classes.json: {"kind": "btfd classes/1", "classes": [{"name",
 * "dir", "entries"}]}, the lab's classes only (the built-ins are the
 * config's). Rewritten whole, atomically, on every registration. */
#include "daemon/classes.h"
#include "daemon/config.h"

#include <jansson.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>

#define CLASSES_KIND "btfd classes/1"

struct btfd_classes {
  pthread_mutex_t mu;
  char path[1100];
  int n;                       /* the lab's, after the built-ins */
  btfd_class_t lab[BTFD_CLASSES_MAX];
};

static int n_builtin(void)
{
  int n = 0;
  while (btfd_builtin_classes[n]) n++;
  return n;
}

static int save(const btfd_classes_t *r, btf_error_t *err)
{
  json_t *a = json_array();
  for (int i = 0; a && i < r->n; i++)
    json_array_append_new(a, json_pack("{s:s,s:s,s:i}", "name", r->lab[i].name, "dir",
                                       r->lab[i].dir, "entries", r->lab[i].n_entries));
  json_t *j = a ? json_pack("{s:s,s:o}", "kind", CLASSES_KIND, "classes", a) : NULL;
  char *text = j ? json_dumps(j, JSON_INDENT(2)) : NULL;
  json_decref(j);
  int rc = text ? btf_write_text_atomic(r->path, text, err)
                : btf_error_set(err, BTF_ENOMEM, "classes: out of memory");
  free(text);
  return rc;
}

int btfd_classes_open(const char *state_dir, btfd_classes_t **out, btf_error_t *err)
{
  *out = NULL;
  btfd_classes_t *r = calloc(1, sizeof *r);
  if (!r) return btf_error_set(err, BTF_ENOMEM, "classes: out of memory");
  pthread_mutex_init(&r->mu, NULL);
  snprintf(r->path, sizeof r->path, "%s/classes.json", state_dir);
  int rc = 0;
  if (btf_path_exists(r->path)) {
    json_error_t je;
    json_t *j = json_load_file(r->path, 0, &je);
    const char *kind = json_string_value(json_object_get(j, "kind"));
    json_t *a = json_object_get(j, "classes");
    if (!j)
      rc = btf_error_set(err, BTF_EFORMAT, "%s:%d: %s", r->path, je.line, je.text);
    else if (!kind || strcmp(kind, CLASSES_KIND) || !json_is_array(a))
      rc = btf_error_set(err, BTF_EFORMAT, "%s: not a class list (kind %s)", r->path,
                         CLASSES_KIND);
    for (size_t i = 0; !rc && i < json_array_size(a); i++) {
      json_t *e = json_array_get(a, i);
      const char *name = json_string_value(json_object_get(e, "name"));
      const char *dir = json_string_value(json_object_get(e, "dir"));
      if (!name || !dir || !btfd_class_name_valid(name) || dir[0] != '/' ||
          strlen(dir) >= sizeof r->lab[0].dir || btfd_config_class_known(NULL, name) ||
          r->n == BTFD_CLASSES_MAX) {
        rc = btf_error_set(err, BTF_EFORMAT, "%s: entry %zu is not a usable class", r->path, i);
        break;
      }
      for (int k = 0; k < r->n; k++)
        if (!strcmp(r->lab[k].name, name))
          rc = btf_error_set(err, BTF_EFORMAT, "%s: class '%s' twice", r->path, name);
      btfd_class_t *c = &r->lab[r->n++];
      snprintf(c->name, sizeof c->name, "%s", name);
      snprintf(c->dir, sizeof c->dir, "%s", dir);
      c->n_entries = (int)json_integer_value(json_object_get(e, "entries"));
    }
    json_decref(j);
  }
  if (rc) {
    btfd_classes_free(r);
    return rc;
  }
  *out = r;
  return 0;
}

void btfd_classes_free(btfd_classes_t *r)
{
  if (!r) return;
  pthread_mutex_destroy(&r->mu);
  free(r);
}

int btfd_classes_count(btfd_classes_t *r)
{
  pthread_mutex_lock(&r->mu);
  const int n = n_builtin() + r->n;
  pthread_mutex_unlock(&r->mu);
  return n;
}

int btfd_classes_at(btfd_classes_t *r, int i, btfd_class_t *out)
{
  memset(out, 0, sizeof *out);
  const int nb = n_builtin();
  if (i >= 0 && i < nb) {
    snprintf(out->name, sizeof out->name, "%s", btfd_builtin_classes[i]);
    return 1;
  }
  pthread_mutex_lock(&r->mu);
  const int ok = i >= nb && i - nb < r->n;
  if (ok) *out = r->lab[i - nb];
  pthread_mutex_unlock(&r->mu);
  return ok;
}

int btfd_classes_get(btfd_classes_t *r, const char *name, btfd_class_t *out)
{
  btfd_class_t c;
  for (int i = 0; name && btfd_classes_at(r, i, &c); i++)
    if (!strcmp(c.name, name)) {
      if (out) *out = c;
      return 1;
    }
  return 0;
}

void btfd_classes_names(btfd_classes_t *r, char *buf, size_t n)
{
  size_t at = 0;
  btfd_class_t c;
  buf[0] = 0;
  for (int i = 0; btfd_classes_at(r, i, &c) && at < n; i++)
    at += (size_t)snprintf(buf + at, n - at, "%s%s", i ? ", " : "", c.name);
}

/* dir's complete entries, checked against the rig, into *n_entries. */
static int check_dir(const char *dir, const btf_rig_t *rig, int *n_entries, btf_error_t *err)
{
  btf_db_t db;
  int rc = btf_db_list(dir, NULL, NULL, &db, err);
  if (rc) {
    char why[sizeof err->msg];
    snprintf(why, sizeof why, "%s", err->msg);
    return btf_error_set(err, BTF_EINVAL, "%s", why);
  }
  if (db.n < 2)
    rc = btf_error_set(err, BTF_EINVAL, "%s holds %d complete stored BTF: a class needs at "
                       "least 2", dir, db.n);
  for (int i = 0; !rc && i < db.n; i++) {
    btf_store_t *st = NULL;
    rc = btf_store_open(db.path[i], &st, err);
    if (rc) {
      char why[sizeof err->msg];
      snprintf(why, sizeof why, "%s", err->msg);
      rc = btf_error_set(err, BTF_EINVAL, "%s: %s", db.name[i], why);
      break;
    }
    if (!btf_rig_equal(btf_store_rig(st), rig))
      rc = btf_error_set(err, BTF_EMISMATCH, "%s/%s has another geometry than the rig's (%s)",
                         dir, db.name[i], rig->name);
    btf_store_close(st, NULL);
  }
  *n_entries = db.n;
  btf_db_free(&db);
  return rc;
}

int btfd_classes_add(btfd_classes_t *r, const char *name, const char *dir,
                     const btf_rig_t *rig, btf_error_t *err)
{
  if (!name || !btfd_class_name_valid(name))
    return btf_error_set(err, BTF_EINVAL, "class name '%.40s': 1..31 of a-z 0-9 _ -, starting "
                         "with a letter", name ? name : "");
  if (!dir || dir[0] != '/' || strlen(dir) >= sizeof r->lab[0].dir)
    return btf_error_set(err, BTF_EINVAL, "class %s: dir must be an absolute path (under %zu "
                         "characters)", name, sizeof r->lab[0].dir);
  if (btfd_classes_get(r, name, NULL))
    return btf_error_set(err, BTF_ESTATE, "class '%s' exists already", name);
  /* outside the lock: reading every entry's header can take a while */
  int n_entries = 0;
  int rc = check_dir(dir, rig, &n_entries, err);
  if (rc) return rc;
  pthread_mutex_lock(&r->mu);
  for (int k = 0; k < r->n && !rc; k++)
    if (!strcmp(r->lab[k].name, name))
      rc = btf_error_set(err, BTF_ESTATE, "class '%s' exists already", name);
  if (!rc && r->n == BTFD_CLASSES_MAX)
    rc = btf_error_set(err, BTF_ERANGE, "%d classes registered: no room for another",
                       BTFD_CLASSES_MAX);
  if (!rc) {
    btfd_class_t *c = &r->lab[r->n++];
    memset(c, 0, sizeof *c);
    snprintf(c->name, sizeof c->name, "%s", name);
    snprintf(c->dir, sizeof c->dir, "%s", dir);
    c->n_entries = n_entries;
    /* on disk before anyone can name it, or not at all */
    if ((rc = save(r, err))) r->n--;
  }
  pthread_mutex_unlock(&r->mu);
  if (!rc) BTF_INFO("classes", "class %s registered: %d stored BTFs in %s", name, n_entries, dir);
  return rc;
}
