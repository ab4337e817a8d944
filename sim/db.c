/* db.c — writing a synthetic database: outdir/{cls}-{NN}.btf.d per sample.
 *
 * Streams: one material at a time; within it, rotations in groups that fit
 * the table slots, each group's views rendered in parallel into per-task
 * blocks (n_led x n_tx floats) and handed to btf_store_write_view under one
 * mutex (the store is not assumed thread-safe). Peak memory is the tables
 * plus one block per thread, never the whole BTF, so `paper` works.
 * Kept apart from render.c so programs that only render in memory do not
 * pull in the store.
 */
#include "sim/sim-private.h"

#include <stdlib.h>
#include <string.h>

typedef struct db_ctx {
  btf_sim_material_t *m;
  btf_store_t *st;
  int rot0;
  pthread_mutex_t lock;
  btf_progress_t *prog;
  double done;
  int rc;
  btf_error_t err;
} db_ctx_t;

static void db_task(void *arg, int i)
{
  db_ctx_t *c = arg;
  if (__atomic_load_n(&c->rc, __ATOMIC_RELAXED)) return;
  const btf_rig_t *rig = &c->m->rig;
  int rot = c->rot0 + i / rig->n_cam, cam = i % rig->n_cam;
  size_t n = (size_t)rig->n_led * btf_rig_n_tx(rig);
  float *block = btf_alloc(n * sizeof(float));
  int rc = block ? btf_sim_render_view(c->m, rot, cam, block) : BTF_ENOMEM;
  pthread_mutex_lock(&c->lock);
  if (!rc && !c->rc) {
    btf_error_t e = {0};
    rc = btf_store_write_view(c->st, rot, cam, block, &e);
    if (rc) c->err = e;
  } else if (rc && !c->rc) {
    btf_error_set(&c->err, rc, "sim: rendering view r%02d c%02d: %s", rot, cam, btf_strerror(rc));
  }
  if (rc && !c->rc) __atomic_store_n(&c->rc, rc, __ATOMIC_RELAXED);
  c->done += 1;
  btf_progress_update(c->prog, c->done);
  pthread_mutex_unlock(&c->lock);
  btf_free(block);
}

static int write_one(const char *outdir, const btf_rig_t *rig, const char *cls, int k,
                     uint64_t db_seed, int pixel, btf_progress_t *prog, double *done,
                     btf_error_t *err)
{
  char name[BTF_NAME_MAX], path[4096];
  snprintf(name, sizeof name, "%s-%02d", cls, k);
  if (snprintf(path, sizeof path, "%s/%s.btf.d", outdir, name) >= (int)sizeof path)
    return btf_error_set(err, BTF_ERANGE, "sim: output path too long");
  btf_sim_material_t *m;
  int rc = btf_sim_material_new(rig, cls, btf_sim_sample_seed(cls, db_seed, k), &m, err);
  if (rc) return rc;
  char *json = btf_sim_material_json(m);
  btf_store_t *st;
  rc = btf_store_create(path, rig, pixel, name, json, &st, err);
  free(json);
  if (rc) {
    btf_sim_material_free(m);
    return rc;
  }
  db_ctx_t c = {.m = m, .st = st, .prog = prog, .done = *done};
  pthread_mutex_init(&c.lock, NULL);
  for (int r0 = 0; r0 < rig->n_rot && !c.rc; r0 += m->n_slots) {
    int r1 = r0 + m->n_slots > rig->n_rot ? rig->n_rot : r0 + m->n_slots;
    btf_sim__slot_t *held[64];
    int nh = 0;
    for (int r = r0; r < r1 && nh < 64; r++) {
      btf_sim__slot_t *s = btf_sim__rot_acquire(m, r);
      if (!s) {
        c.rc = btf_error_set(&c.err, BTF_ENOMEM, "sim: out of memory for shadow tables");
        break;
      }
      held[nh++] = s;
    }
    c.rot0 = r0;
    if (!c.rc) btf_parallel_for((r1 - r0) * rig->n_cam, btf_sim__threads(), db_task, &c);
    for (int i = 0; i < nh; i++) btf_sim__rot_release(m, held[i]);
  }
  pthread_mutex_destroy(&c.lock);
  btf_sim_material_free(m);
  *done = c.done;
  if (c.rc) {
    btf_store_discard(st);
    if (err) *err = c.err;
    return c.rc;
  }
  return btf_store_close(st, err);
}

int btf_sim_synth_db(const char *outdir, const btf_rig_t *rig, const char *cls, int count,
                     uint64_t seed, int pixel, btf_error_t *err)
{
  if (!outdir || !rig) return btf_error_set(err, BTF_EINVAL, "sim: outdir and rig are required");
  if (cls && !btf_sim_class_default_count(cls))
    return btf_error_set(err, BTF_ENOTFOUND, "sim: unknown material class '%s'", cls);
  int rc = btf_mkdir_p(outdir, err);
  if (rc) return rc;
  double total = 0;
  for (int i = 0; i < btf_sim_class_count(); i++) {
    const char *c = btf_sim_class_name(i);
    if (cls && strcmp(cls, c)) continue;
    total += (count > 0 ? count : btf_sim_class_default_count(c)) * (double)btf_rig_n_view(rig);
  }
  btf_progress_t prog;
  btf_progress_begin(&prog, "synth", total);
  double done = 0;
  for (int i = 0; i < btf_sim_class_count() && !rc; i++) {
    const char *c = btf_sim_class_name(i);
    if (cls && strcmp(cls, c)) continue;
    int n = count > 0 ? count : btf_sim_class_default_count(c);
    for (int k = 0; k < n && !rc; k++) {
      rc = write_one(outdir, rig, c, k, seed, pixel, &prog, &done, err);
      if (!rc) BTF_DBG("sim", "wrote %s-%02d", c, k);
    }
  }
  btf_progress_end(&prog);
  return rc;
}
