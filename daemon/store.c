/* store.c — the job store on SQLite (see store.h for the model).
 *
 * Durability: journal_mode=WAL with synchronous=FULL, so a committed
 * transaction (a recorded frame, a state change) survives kill -9 and power
 * loss; busy_timeout covers a second process (btfd --check-config never
 * opens the store, tests may read it). Every write is one transaction, so a
 * crash leaves either the old or the new row, never half. Invariants kept
 * by the statements, not by callers: queue_pos is set exactly for queued
 * scans; frames rows exist only for steps whose spool file was whole when
 * recorded; steps_done = count of frames rows of the scan.
 */
#include "daemon/store.h"
#include "daemon/scan.h"

#include <math.h>
#include <pthread.h>
#include <sqlite3.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

struct btfd_store {
  sqlite3 *db;
  pthread_mutex_t mu;
  sqlite3_stmt *get_st;        /* the status poll's statement, prepared once (under mu) */
};

double btfd_wall_s(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_REALTIME, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* Migration k brings the schema from version k to k + 1. Append only. */
static const char *const migrations[] = {
  "CREATE TABLE scans ("
  " id TEXT PRIMARY KEY, seq INTEGER NOT NULL UNIQUE, sample TEXT NOT NULL,"
  " state TEXT NOT NULL, batch_id TEXT, queue_pos INTEGER,"
  " created_s REAL NOT NULL, started_s REAL NOT NULL DEFAULT 0,"
  " stopped_s REAL NOT NULL DEFAULT 0, message TEXT NOT NULL DEFAULT '',"
  " stop_reason TEXT NOT NULL DEFAULT '', backends TEXT NOT NULL DEFAULT '',"
  " steps_done INTEGER NOT NULL DEFAULT 0, steps_total INTEGER NOT NULL DEFAULT 0,"
  " frames_done INTEGER NOT NULL DEFAULT 0, rig_time_s REAL NOT NULL DEFAULT 0,"
  " final_err REAL, resumes INTEGER NOT NULL DEFAULT 0, options TEXT NOT NULL);"
  "CREATE INDEX scans_queue ON scans(queue_pos) WHERE queue_pos IS NOT NULL;"
  "CREATE TABLE frames ("
  " scan_id TEXT NOT NULL REFERENCES scans(id), step INTEGER NOT NULL,"
  " path TEXT NOT NULL, checksum INTEGER NOT NULL, rig_time_s REAL NOT NULL,"
  " n_cam INTEGER NOT NULL, recorded_s REAL NOT NULL, PRIMARY KEY (scan_id, step));"
  "CREATE TABLE batches ("
  " id TEXT PRIMARY KEY, seq INTEGER NOT NULL UNIQUE, start_at_s REAL NOT NULL,"
  " missed TEXT NOT NULL, state TEXT NOT NULL, created_s REAL NOT NULL);",
  /* 1 -> 2: device operations retried after timeouts, kept in the history */
  "ALTER TABLE scans ADD COLUMN retries INTEGER NOT NULL DEFAULT 0;",
  /* 2 -> 3: the last id ever issued per kind ('s' scans, 'b' batches), so
   * an id never repeats when rows go (a cleared queue) or the spool holds
   * scans the database does not (btfd --archive-spool) */
  "CREATE TABLE id_floor (kind TEXT PRIMARY KEY, last INTEGER NOT NULL);"
  "INSERT INTO id_floor SELECT 's', COALESCE(MAX(seq), 0) FROM scans;"
  "INSERT INTO id_floor SELECT 'b', COALESCE(MAX(seq), 0) FROM batches;",
};
#define N_MIGRATIONS ((int)(sizeof migrations / sizeof migrations[0]))

static int db_err(btfd_store_t *s, btf_error_t *err, const char *what)
{
  return btf_error_set(err, BTF_EIO, "store: %s: %s", what, sqlite3_errmsg(s->db));
}

static int exec(btfd_store_t *s, const char *sql, btf_error_t *err)
{
  char *msg = NULL;
  if (sqlite3_exec(s->db, sql, NULL, NULL, &msg) != SQLITE_OK) {
    int rc = btf_error_set(err, BTF_EIO, "store: %s", msg ? msg : "error");
    sqlite3_free(msg);
    return rc;
  }
  return 0;
}

static int migrate(btfd_store_t *s, btf_error_t *err)
{
  int rc = exec(s, "CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);",
                err);
  if (rc) return rc;
  sqlite3_stmt *st;
  int ver = -1;
  if (sqlite3_prepare_v2(s->db, "SELECT version FROM schema_version", -1, &st, NULL))
    return db_err(s, err, "schema_version");
  if (sqlite3_step(st) == SQLITE_ROW) ver = sqlite3_column_int(st, 0);
  sqlite3_finalize(st);
  if (ver < 0) {
    if ((rc = exec(s, "INSERT INTO schema_version VALUES (0);", err))) return rc;
    ver = 0;
  }
  if (ver > N_MIGRATIONS)
    return btf_error_set(err, BTF_EFORMAT,
                         "store schema version %d is newer than this btfd knows (%d)", ver,
                         N_MIGRATIONS);
  for (int v = ver; v < N_MIGRATIONS; v++) {
    if ((rc = exec(s, "BEGIN IMMEDIATE;", err))) return rc;
    char upd[64];
    snprintf(upd, sizeof upd, "UPDATE schema_version SET version = %d;", v + 1);
    if ((rc = exec(s, migrations[v], err)) || (rc = exec(s, upd, err))) {
      exec(s, "ROLLBACK;", NULL);
      return rc;
    }
    if ((rc = exec(s, "COMMIT;", err))) return rc;
    BTF_INFO("store", "schema migrated to version %d", v + 1);
  }
  return 0;
}

int btfd_store_open(const char *path, btfd_store_t **out, btf_error_t *err)
{
  *out = NULL;
  btfd_store_t *s = calloc(1, sizeof *s);
  if (!s) return btf_error_set(err, BTF_ENOMEM, "store: out of memory");
  pthread_mutex_init(&s->mu, NULL);
  if (sqlite3_open_v2(path, &s->db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE |
                      SQLITE_OPEN_FULLMUTEX, NULL) != SQLITE_OK) {
    int rc = btf_error_set(err, BTF_EIO, "store %s: %s", path,
                           s->db ? sqlite3_errmsg(s->db) : "cannot open");
    btfd_store_close(s);
    return rc;
  }
  sqlite3_busy_timeout(s->db, 5000);
  int rc = exec(s, "PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL; "
                   "PRAGMA foreign_keys=ON;", err);
  if (!rc) {
    /* A damaged file is refused at start, not discovered mid-scan. */
    sqlite3_stmt *st;
    if (sqlite3_prepare_v2(s->db, "PRAGMA quick_check", -1, &st, NULL) != SQLITE_OK) {
      rc = db_err(s, err, path);
    } else {
      if (sqlite3_step(st) != SQLITE_ROW ||
          strcmp((const char *)sqlite3_column_text(st, 0), "ok"))
        rc = btf_error_set(err, BTF_EFORMAT, "store %s fails its integrity check", path);
      sqlite3_finalize(st);
    }
  }
  if (!rc) rc = migrate(s, err);
  if (rc) {
    if (err && !strstr(err->msg, path)) {
      char m[sizeof err->msg];
      memcpy(m, err->msg, sizeof m);
      btf_error_set(err, rc, "%s: %.400s", path, m);
    }
    btfd_store_close(s);
    return rc;
  }
  *out = s;
  return 0;
}

void btfd_store_close(btfd_store_t *s)
{
  if (!s) return;
  sqlite3_finalize(s->get_st);
  if (s->db) sqlite3_close(s->db);
  pthread_mutex_destroy(&s->mu);
  free(s);
}

/* ---- small statement helpers ---------------------------------------------- */

static void bind_text(sqlite3_stmt *st, int i, const char *v)
{
  if (v)
    sqlite3_bind_text(st, i, v, -1, SQLITE_TRANSIENT);
  else
    sqlite3_bind_null(st, i);
}

static void col_str(sqlite3_stmt *st, int i, char *dst, size_t n)
{
  const unsigned char *t = sqlite3_column_text(st, i);
  snprintf(dst, n, "%s", t ? (const char *)t : "");
}

#define SCAN_COLS \
  "id, seq, sample, state, batch_id, queue_pos, created_s, started_s, stopped_s, message," \
  " stop_reason, backends, steps_done, steps_total, frames_done, rig_time_s, final_err," \
  " resumes, options, retries"

static void read_scan(sqlite3_stmt *st, btfd_scan_rec_t *r)
{
  memset(r, 0, sizeof *r);
  char state[32];
  col_str(st, 0, r->id, sizeof r->id);
  r->seq = (long)sqlite3_column_int64(st, 1);
  col_str(st, 2, r->sample, sizeof r->sample);
  col_str(st, 3, state, sizeof state);
  r->state = btfd_state_parse(state);
  col_str(st, 4, r->batch_id, sizeof r->batch_id);
  r->queue_pos = sqlite3_column_type(st, 5) == SQLITE_NULL ? -1
                                                           : (long)sqlite3_column_int64(st, 5);
  r->created_s = sqlite3_column_double(st, 6);
  r->started_s = sqlite3_column_double(st, 7);
  r->stopped_s = sqlite3_column_double(st, 8);
  col_str(st, 9, r->message, sizeof r->message);
  col_str(st, 10, r->stop_reason, sizeof r->stop_reason);
  col_str(st, 11, r->backends, sizeof r->backends);
  r->steps_done = sqlite3_column_int(st, 12);
  r->steps_total = sqlite3_column_int(st, 13);
  r->frames_done = (long)sqlite3_column_int64(st, 14);
  r->rig_time_s = sqlite3_column_double(st, 15);
  r->final_err = sqlite3_column_type(st, 16) == SQLITE_NULL ? NAN : sqlite3_column_double(st, 16);
  r->resumes = sqlite3_column_int(st, 17);
  col_str(st, 18, r->options, sizeof r->options);
  r->retries = (long)sqlite3_column_int64(st, 19);
}

/* Runs one statement with bound values; returns the number of changed rows
 * or a negative code. Caller holds the lock. */
typedef struct {
  int type; /* 't' text, 'i' int64, 'd' double, 'n' null */
  const char *t;
  int64_t i;
  double d;
} arg_t;
#define T(x) ((arg_t){'t', (x), 0, 0})
#define I(x) ((arg_t){'i', NULL, (int64_t)(x), 0})
#define D(x) ((arg_t){'d', NULL, 0, (x)})

static int run(btfd_store_t *s, btf_error_t *err, const char *sql, int n, const arg_t *a)
{
  sqlite3_stmt *st;
  if (sqlite3_prepare_v2(s->db, sql, -1, &st, NULL) != SQLITE_OK) return db_err(s, err, sql);
  for (int k = 0; k < n; k++) {
    if (a[k].type == 't') bind_text(st, k + 1, a[k].t);
    else if (a[k].type == 'i') sqlite3_bind_int64(st, k + 1, a[k].i);
    else if (a[k].type == 'd') {
      if (isfinite(a[k].d)) sqlite3_bind_double(st, k + 1, a[k].d);
      else sqlite3_bind_null(st, k + 1);
    } else sqlite3_bind_null(st, k + 1);
  }
  int r = sqlite3_step(st);
  sqlite3_finalize(st);
  if (r != SQLITE_DONE && r != SQLITE_ROW) return db_err(s, err, "write");
  return sqlite3_changes(s->db);
}
#define RUN(s, err, sql, ...)                                                   \
  run(s, err, sql, (int)(sizeof((arg_t[]){__VA_ARGS__}) / sizeof(arg_t)), (arg_t[]){__VA_ARGS__})

static int64_t scalar(btfd_store_t *s, const char *sql, int64_t dflt)
{
  sqlite3_stmt *st;
  int64_t v = dflt;
  if (sqlite3_prepare_v2(s->db, sql, -1, &st, NULL) != SQLITE_OK) return dflt;
  if (sqlite3_step(st) == SQLITE_ROW && sqlite3_column_type(st, 0) != SQLITE_NULL)
    v = sqlite3_column_int64(st, 0);
  sqlite3_finalize(st);
  return v;
}

static void lock(btfd_store_t *s) { pthread_mutex_lock(&s->mu); }
static void unlock(btfd_store_t *s) { pthread_mutex_unlock(&s->mu); }

static int begin(btfd_store_t *s, btf_error_t *err) { return exec(s, "BEGIN IMMEDIATE;", err); }
static int end(btfd_store_t *s, int rc, btf_error_t *err)
{
  if (rc < 0) {
    exec(s, "ROLLBACK;", NULL);
    return rc;
  }
  int c = exec(s, "COMMIT;", err);
  if (c) exec(s, "ROLLBACK;", NULL);
  return c;
}

/* ---- scans ---------------------------------------------------------------- */

/* The next seq of a kind: past every row and every id issued before. Under
 * the caller's transaction, which records it. */
static int64_t next_seq(btfd_store_t *s, char kind, btf_error_t *err, int *rc)
{
  const int64_t hi = scalar(s, kind == 's' ? "SELECT COALESCE(MAX(seq), 0) FROM scans"
                                           : "SELECT COALESCE(MAX(seq), 0) FROM batches", -1);
  const int64_t fl = scalar(s, kind == 's' ? "SELECT last FROM id_floor WHERE kind = 's'"
                                           : "SELECT last FROM id_floor WHERE kind = 'b'", 0);
  if (hi < 0 || fl < 0) {
    *rc = db_err(s, err, "next id");
    return -1;
  }
  const int64_t seq = (hi > fl ? hi : fl) + 1;
  int r = RUN(s, err, "INSERT INTO id_floor (kind, last) VALUES (?, ?) ON CONFLICT(kind) DO "
                      "UPDATE SET last = excluded.last", T(kind == 's' ? "s" : "b"), I(seq));
  *rc = r < 0 ? r : 0;
  return *rc ? -1 : seq;
}

static int insert_scan(btfd_store_t *s, const char *sample, const char *options,
                       const char *batch_id, char id_out[40], btf_error_t *err)
{
  int rc0;
  int64_t seq = next_seq(s, 's', err, &rc0);
  if (rc0) return rc0;
  int64_t pos = scalar(s, "SELECT MAX(queue_pos) FROM scans", 0) + 1;
  snprintf(id_out, 40, "s%06lld", (long long)seq);
  int rc = RUN(s, err,
               "INSERT INTO scans (id, seq, sample, state, batch_id, queue_pos, created_s,"
               " options) VALUES (?, ?, ?, 'queued', ?, ?, ?, ?)",
               T(id_out), I(seq), T(sample), T(batch_id), I(pos), D(btfd_wall_s()),
               T(options ? options : "{}"));
  return rc < 0 ? rc : 0;
}

int btfd_store_add_scan(btfd_store_t *s, const char *sample, const char *options_json,
                        const char *batch_id, char id_out[40], btf_error_t *err)
{
  lock(s);
  int rc = begin(s, err);
  if (!rc) rc = end(s, insert_scan(s, sample, options_json, batch_id, id_out, err), err);
  unlock(s);
  return rc;
}

int btfd_store_raise_id_floor(btfd_store_t *s, long scan_seq, btf_error_t *err)
{
  lock(s);
  int rc = begin(s, err);
  if (!rc) {
    int r = RUN(s, err, "INSERT INTO id_floor (kind, last) VALUES ('s', ?) ON CONFLICT(kind) "
                        "DO UPDATE SET last = MAX(last, excluded.last)", I(scan_seq));
    rc = end(s, r < 0 ? r : 0, err);
  }
  unlock(s);
  return rc;
}

int btfd_store_n_scans(btfd_store_t *s, long *n, btf_error_t *err)
{
  lock(s);
  const int64_t k = scalar(s, "SELECT COUNT(*) FROM scans", -1);
  const int rc = k < 0 ? db_err(s, err, "scan count") : 0;
  unlock(s);
  *n = k < 0 ? 0 : (long)k;
  return rc;
}

int btfd_store_add_batch(btfd_store_t *s, double start_at_s, const char *missed, int n,
                         const char *const *samples, const char *const *options,
                         char id_out[40], char (*scan_ids)[40], btf_error_t *err)
{
  lock(s);
  int rc = begin(s, err);
  if (!rc) {
    int64_t seq = next_seq(s, 'b', err, &rc);
    if (!rc) {
      snprintf(id_out, 40, "b%06lld", (long long)seq);
      rc = RUN(s, err,
               "INSERT INTO batches (id, seq, start_at_s, missed, state, created_s)"
               " VALUES (?, ?, ?, ?, 'waiting', ?)",
               T(id_out), I(seq), D(start_at_s), T(missed), D(btfd_wall_s()));
    }
    for (int i = 0; i < n && rc >= 0; i++)
      rc = insert_scan(s, samples[i], options[i], id_out, scan_ids[i], err);
    rc = end(s, rc, err);
  }
  unlock(s);
  return rc;
}

int btfd_store_get_scan(btfd_store_t *s, const char *id, btfd_scan_rec_t *out,
                        btf_error_t *err)
{
  lock(s);
  int rc = 0;
  if (!s->get_st && sqlite3_prepare_v2(s->db, "SELECT " SCAN_COLS " FROM scans WHERE id = ?",
                                       -1, &s->get_st, NULL) != SQLITE_OK) {
    s->get_st = NULL;
    rc = db_err(s, err, "get");
  } else {
    sqlite3_stmt *st = s->get_st;
    bind_text(st, 1, id);
    int r = sqlite3_step(st);
    if (r == SQLITE_ROW) read_scan(st, out);
    else if (r == SQLITE_DONE) rc = btf_error_set(err, BTF_ENOTFOUND, "no scan '%s'", id);
    else rc = db_err(s, err, "get");
    sqlite3_reset(st);
    sqlite3_clear_bindings(st);
  }
  unlock(s);
  return rc;
}

/* sql's parameters: ?1 and ?2 the texts a1, a2 (NULL binds NULL), ?3 the limit */
static int list_where(btfd_store_t *s, const char *sql, const char *a1, const char *a2,
                      int limit, btfd_scan_rec_t **out, int *n, btf_error_t *err)
{
  *out = NULL;
  *n = 0;
  sqlite3_stmt *st;
  if (sqlite3_prepare_v2(s->db, sql, -1, &st, NULL) != SQLITE_OK) return db_err(s, err, sql);
  if (a1) bind_text(st, 1, a1);
  if (a2) bind_text(st, 2, a2);
  sqlite3_bind_int(st, 3, limit);
  int cap = 0, r;
  while ((r = sqlite3_step(st)) == SQLITE_ROW) {
    if (*n == cap) {
      cap = cap ? 2 * cap : 16;
      btfd_scan_rec_t *p = realloc(*out, cap * sizeof **out);
      if (!p) {
        sqlite3_finalize(st);
        free(*out);
        *out = NULL;
        *n = 0;
        return btf_error_set(err, BTF_ENOMEM, "store: out of memory");
      }
      *out = p;
    }
    read_scan(st, &(*out)[(*n)++]);
  }
  sqlite3_finalize(st);
  if (r != SQLITE_DONE) {
    free(*out);
    *out = NULL;
    *n = 0;
    return db_err(s, err, "list");
  }
  return 0;
}

int btfd_store_list_scans(btfd_store_t *s, int state, const char *before, int limit,
                          btfd_scan_rec_t **out, int *n, btf_error_t *err)
{
  if (limit <= 0) limit = 1000;
  lock(s);
  int rc = list_where(s,
                      "SELECT " SCAN_COLS " FROM scans WHERE (?1 IS NULL OR state = ?1) AND"
                      " (?2 IS NULL OR seq < (SELECT seq FROM scans WHERE id = ?2))"
                      " ORDER BY seq DESC LIMIT ?3",
                      state < 0 ? NULL : btfd_state_name(state), before, limit, out, n, err);
  unlock(s);
  return rc;
}

static void read_batch(sqlite3_stmt *st, btfd_batch_rec_t *b)
{
  memset(b, 0, sizeof *b);
  col_str(st, 0, b->id, sizeof b->id);
  b->start_at_s = sqlite3_column_double(st, 1);
  col_str(st, 2, b->missed, sizeof b->missed);
  col_str(st, 3, b->state, sizeof b->state);
  b->created_s = sqlite3_column_double(st, 4);
  b->n_scans = sqlite3_column_int(st, 5);
}
#define BATCH_SQL \
  "SELECT id, start_at_s, missed, state, created_s, (SELECT COUNT(*) FROM scans" \
  " WHERE batch_id = batches.id) FROM batches"

int btfd_store_get_batch(btfd_store_t *s, const char *id, btfd_batch_rec_t *out,
                         char (**scan_ids)[40], btf_error_t *err)
{
  if (scan_ids) *scan_ids = NULL;
  lock(s);
  sqlite3_stmt *st;
  int rc = 0;
  if (sqlite3_prepare_v2(s->db, BATCH_SQL " WHERE id = ?", -1, &st, NULL) != SQLITE_OK) {
    unlock(s);
    return db_err(s, err, "batch");
  }
  bind_text(st, 1, id);
  int r = sqlite3_step(st);
  if (r == SQLITE_ROW) read_batch(st, out);
  else rc = r == SQLITE_DONE ? btf_error_set(err, BTF_ENOTFOUND, "no batch '%s'", id)
                             : db_err(s, err, "batch");
  sqlite3_finalize(st);
  if (!rc && scan_ids && out->n_scans > 0) {
    *scan_ids = calloc(out->n_scans, 40);
    if (sqlite3_prepare_v2(s->db, "SELECT id FROM scans WHERE batch_id = ? ORDER BY seq", -1,
                           &st, NULL) == SQLITE_OK) {
      bind_text(st, 1, id);
      int k = 0;
      while (k < out->n_scans && sqlite3_step(st) == SQLITE_ROW)
        col_str(st, 0, (*scan_ids)[k++], 40);
      sqlite3_finalize(st);
    }
  }
  unlock(s);
  return rc;
}

int btfd_store_list_batches(btfd_store_t *s, const char *before, int limit,
                            btfd_batch_rec_t **out, int *n, btf_error_t *err)
{
  *out = NULL;
  *n = 0;
  lock(s);
  sqlite3_stmt *st;
  if (sqlite3_prepare_v2(s->db, BATCH_SQL
                         " WHERE (?1 IS NULL OR seq < (SELECT seq FROM batches WHERE id = ?1))"
                         " ORDER BY seq DESC LIMIT ?2",
                         -1, &st, NULL) != SQLITE_OK) {
    unlock(s);
    return db_err(s, err, "batches");
  }
  if (before) sqlite3_bind_text(st, 1, before, -1, SQLITE_TRANSIENT);
  else sqlite3_bind_null(st, 1);
  sqlite3_bind_int(st, 2, limit > 0 ? limit : 1000);
  int cap = 0, rc = 0, step;
  while ((step = sqlite3_step(st)) == SQLITE_ROW) {
    if (*n == cap) {
      cap = cap ? 2 * cap : 8;
      btfd_batch_rec_t *p = realloc(*out, cap * sizeof **out);
      if (!p) {
        rc = btf_error_set(err, BTF_ENOMEM, "store: batches: out of memory");
        break;
      }
      *out = p;
    }
    read_batch(st, &(*out)[(*n)++]);
  }
  /* a locked or damaged database is an error, never an empty list */
  if (!rc && step != SQLITE_DONE) rc = db_err(s, err, "batches");
  sqlite3_finalize(st);
  unlock(s);
  if (rc) {
    free(*out);
    *out = NULL;
    *n = 0;
  }
  return rc;
}

int btfd_store_recover(btfd_store_t *s, int *n_requeued, btf_error_t *err)
{
  lock(s);
  int rc = begin(s, err);
  if (!rc) {
    /* Head of the queue, keeping the interrupted scans' own order. */
    int64_t lo = scalar(s, "SELECT MIN(queue_pos) FROM scans", 1);
    int64_t k = scalar(s, "SELECT COUNT(*) FROM scans WHERE state IN ('running','paused')", 0);
    rc = RUN(s, err,
             "UPDATE scans SET queue_pos = ? + seq - (SELECT MAX(seq) FROM scans"
             " WHERE state IN ('running','paused')) - 1, state = 'queued',"
             " resumes = resumes + 1, message = 'interrupted by a daemon restart: resumes"
             " from its recorded frames' WHERE state IN ('running','paused')",
             I(lo));
    if (rc >= 0 && n_requeued) *n_requeued = (int)k;
    rc = end(s, rc, err);
  }
  unlock(s);
  return rc;
}

int btfd_store_next(btfd_store_t *s, double now_s, double grace_s, btfd_scan_rec_t *out,
                    double *next_start_s, btf_error_t *err)
{
  if (next_start_s) *next_start_s = 0;
  lock(s);
  int rc = begin(s, err);
  if (rc) goto done;
  /* Missed starts first: a batch whose start passed more than grace ago,
   * still waiting, with policy skip. */
  rc = RUN(s, err,
           "UPDATE scans SET state = 'failed', queue_pos = NULL, stopped_s = ?,"
           " message = 'batch start missed (policy skip)' WHERE state = 'queued' AND"
           " batch_id IN (SELECT id FROM batches WHERE state = 'waiting' AND missed = 'skip'"
           " AND start_at_s + ? < ?)",
           D(now_s), D(grace_s), D(now_s));
  if (rc >= 0)
    rc = RUN(s, err,
             "UPDATE batches SET state = 'skipped' WHERE state = 'waiting' AND"
             " missed = 'skip' AND start_at_s + ? < ?",
             D(grace_s), D(now_s));
  if (rc >= 0)
    rc = RUN(s, err,
             "UPDATE batches SET state = 'started' WHERE state = 'waiting' AND start_at_s <= ?",
             D(now_s));
  if (rc < 0) {
    end(s, rc, NULL);
    goto done;
  }
  rc = end(s, 0, err);
  if (rc) goto done;
  sqlite3_stmt *st;
  if (sqlite3_prepare_v2(s->db,
                         "SELECT " SCAN_COLS " FROM scans WHERE state = 'queued' AND"
                         " (batch_id IS NULL OR batch_id IN (SELECT id FROM batches WHERE"
                         " state = 'started')) ORDER BY queue_pos LIMIT 1",
                         -1, &st, NULL) != SQLITE_OK) {
    rc = db_err(s, err, "next");
    goto done;
  }
  int r = sqlite3_step(st);
  if (r == SQLITE_ROW) read_scan(st, out);
  else rc = r == SQLITE_DONE ? BTF_ENOTFOUND : db_err(s, err, "next");
  sqlite3_finalize(st);
  if (rc == BTF_ENOTFOUND && next_start_s) {
    sqlite3_stmt *q;
    if (sqlite3_prepare_v2(s->db, "SELECT MIN(start_at_s) FROM batches WHERE state ="
                                  " 'waiting'", -1, &q, NULL) == SQLITE_OK) {
      if (sqlite3_step(q) == SQLITE_ROW && sqlite3_column_type(q, 0) != SQLITE_NULL)
        *next_start_s = sqlite3_column_double(q, 0);
      sqlite3_finalize(q);
    }
  }
done:
  unlock(s);
  return rc;
}

int btfd_store_set_running(btfd_store_t *s, const char *id, int steps_total,
                           const char *backends, btf_error_t *err)
{
  lock(s);
  int rc = RUN(s, err,
               "UPDATE scans SET state = 'running', queue_pos = NULL, steps_total = ?,"
               " backends = ?, started_s = CASE WHEN started_s = 0 THEN ? ELSE started_s END"
               " WHERE id = ?",
               I(steps_total), T(backends), D(btfd_wall_s()), T(id));
  unlock(s);
  if (rc == 0) return btf_error_set(err, BTF_ENOTFOUND, "no scan '%s'", id);
  return rc < 0 ? rc : 0;
}

int btfd_store_set_steps_total(btfd_store_t *s, const char *id, int steps_total,
                               btf_error_t *err)
{
  lock(s);
  int rc = RUN(s, err, "UPDATE scans SET steps_total = ? WHERE id = ?", I(steps_total), T(id));
  unlock(s);
  if (rc == 0) return btf_error_set(err, BTF_ENOTFOUND, "no scan '%s'", id);
  return rc < 0 ? rc : 0;
}

int btfd_store_set_state(btfd_store_t *s, const char *id, int state, const char *message,
                         btf_error_t *err)
{
  lock(s);
  int rc = message ? RUN(s, err, "UPDATE scans SET state = ?, message = ? WHERE id = ?",
                         T(btfd_state_name(state)), T(message), T(id))
                   : RUN(s, err, "UPDATE scans SET state = ? WHERE id = ?",
                         T(btfd_state_name(state)), T(id));
  unlock(s);
  if (rc == 0) return btf_error_set(err, BTF_ENOTFOUND, "no scan '%s'", id);
  return rc < 0 ? rc : 0;
}

int btfd_store_finish(btfd_store_t *s, const char *id, int state, const char *message,
                      const char *stop_reason, double final_err, long retries,
                      btf_error_t *err)
{
  lock(s);
  int rc = RUN(s, err,
               "UPDATE scans SET state = ?, queue_pos = NULL, stopped_s = ?, message = ?,"
               " stop_reason = ?, final_err = ?, retries = retries + ? WHERE id = ?",
               T(btfd_state_name(state)), D(btfd_wall_s()), T(message ? message : ""),
               T(stop_reason ? stop_reason : ""), D(final_err), I(retries), T(id));
  unlock(s);
  if (rc == 0) return btf_error_set(err, BTF_ENOTFOUND, "no scan '%s'", id);
  return rc < 0 ? rc : 0;
}

int btfd_store_cancel_queued(btfd_store_t *s, const char *id, const char *message,
                             btf_error_t *err)
{
  lock(s);
  int rc = RUN(s, err,
               "UPDATE scans SET state = 'aborted', queue_pos = NULL, stopped_s = ?,"
               " message = ? WHERE id = ? AND state = 'queued'",
               D(btfd_wall_s()), T(message), T(id));
  unlock(s);
  if (rc == 0) return btf_error_set(err, BTF_ESTATE, "scan '%s' is not queued", id);
  return rc < 0 ? rc : 0;
}

int btfd_store_record_frame(btfd_store_t *s, const char *id, int step, const char *path,
                            uint64_t checksum, double rig_time_s, int n_cam, btf_error_t *err)
{
  lock(s);
  int rc = begin(s, err);
  if (!rc) {
    rc = RUN(s, err,
             "INSERT OR REPLACE INTO frames (scan_id, step, path, checksum, rig_time_s,"
             " n_cam, recorded_s) VALUES (?, ?, ?, ?, ?, ?, ?)",
             T(id), I(step), T(path), I((int64_t)checksum), D(rig_time_s), I(n_cam),
             D(btfd_wall_s()));
    if (rc >= 0)
      rc = RUN(s, err,
               "UPDATE scans SET steps_done = (SELECT COUNT(*) FROM frames WHERE scan_id = ?1),"
               " frames_done = (SELECT COALESCE(SUM(n_cam), 0) FROM frames WHERE"
               " scan_id = ?1), rig_time_s = MAX(rig_time_s, ?2) WHERE id = ?1",
               T(id), D(rig_time_s));
    if (rc == 0) rc = btf_error_set(err, BTF_ENOTFOUND, "no scan '%s'", id);
    rc = end(s, rc, err);
  }
  unlock(s);
  return rc;
}

int btfd_store_recorded(btfd_store_t *s, const char *id, uint8_t *recorded, int n_steps,
                        int *n_recorded, btf_error_t *err)
{
  memset(recorded, 0, n_steps);
  int n = 0;
  lock(s);
  sqlite3_stmt *st;
  if (sqlite3_prepare_v2(s->db, "SELECT step FROM frames WHERE scan_id = ?", -1, &st, NULL) !=
      SQLITE_OK) {
    unlock(s);
    return db_err(s, err, "frames");
  }
  bind_text(st, 1, id);
  while (sqlite3_step(st) == SQLITE_ROW) {
    int k = sqlite3_column_int(st, 0);
    if (k >= 0 && k < n_steps && !recorded[k]) {
      recorded[k] = 1;
      n++;
    }
  }
  sqlite3_finalize(st);
  unlock(s);
  if (n_recorded) *n_recorded = n;
  return 0;
}

/* ---- queue ---------------------------------------------------------------- */

int btfd_store_queue(btfd_store_t *s, char (**ids)[40], int *n, btf_error_t *err)
{
  *ids = NULL;
  *n = 0;
  lock(s);
  int rc = 0;
  int64_t k = scalar(s, "SELECT COUNT(*) FROM scans WHERE state = 'queued'", -1);
  if (k < 0) rc = db_err(s, err, "queue");
  if (!rc && k > 0) {
    *ids = calloc(k, 40);
    sqlite3_stmt *st;
    if (!*ids) {
      rc = btf_error_set(err, BTF_ENOMEM, "store: queue: out of memory");
    } else if (sqlite3_prepare_v2(s->db, "SELECT id FROM scans WHERE state = 'queued' ORDER"
                                         " BY queue_pos", -1, &st, NULL) != SQLITE_OK) {
      rc = db_err(s, err, "queue");
    } else {
      int step;
      while (*n < k && (step = sqlite3_step(st)) == SQLITE_ROW) col_str(st, 0, (*ids)[(*n)++], 40);
      if (*n < k && step != SQLITE_DONE) rc = db_err(s, err, "queue");
      sqlite3_finalize(st);
    }
  }
  unlock(s);
  if (rc) {
    free(*ids);
    *ids = NULL;
    *n = 0;
  }
  return rc;
}

int btfd_store_queue_move(btfd_store_t *s, const char *id, int position, btf_error_t *err)
{
  lock(s);
  int rc = begin(s, err);
  if (rc) {
    unlock(s);
    return rc;
  }
  /* Renumber: read the order, move the id, write positions 1..n back. */
  sqlite3_stmt *st;
  char (*ids)[40] = NULL;
  int n = 0, at = -1;
  int64_t k = scalar(s, "SELECT COUNT(*) FROM scans WHERE state = 'queued'", 0);
  if (k > 0 && (ids = calloc(k, 40)) &&
      sqlite3_prepare_v2(s->db, "SELECT id FROM scans WHERE state = 'queued' ORDER BY"
                                " queue_pos", -1, &st, NULL) == SQLITE_OK) {
    while (n < k && sqlite3_step(st) == SQLITE_ROW) {
      col_str(st, 0, ids[n], 40);
      if (!strcmp(ids[n], id)) at = n;
      n++;
    }
    sqlite3_finalize(st);
  }
  if (at < 0) {
    free(ids);
    end(s, -1, NULL);
    unlock(s);
    btfd_scan_rec_t r;
    if (btfd_store_get_scan(s, id, &r, err)) return BTF_ENOTFOUND;
    return btf_error_set(err, BTF_ESTATE, "scan '%s' is %s, not queued", id,
                         btfd_state_name(r.state));
  }
  if (position < 0) position = 0;
  if (position > n - 1) position = n - 1;
  char tmp[40];
  memcpy(tmp, ids[at], 40);
  if (position < at) memmove(ids[position + 1], ids[position], (size_t)(at - position) * 40);
  else memmove(ids[at], ids[at + 1], (size_t)(position - at) * 40);
  memcpy(ids[position], tmp, 40);
  int64_t base = scalar(s, "SELECT MIN(queue_pos) FROM scans", 1);
  for (int i = 0; i < n && rc >= 0; i++)
    rc = RUN(s, err, "UPDATE scans SET queue_pos = ? WHERE id = ?", I(base + i), T(ids[i]));
  free(ids);
  rc = end(s, rc, err);
  unlock(s);
  return rc;
}

int btfd_store_queue_clear(btfd_store_t *s, int *n_removed, btf_error_t *err)
{
  lock(s);
  int rc = RUN(s, err,
               "UPDATE scans SET state = 'aborted', queue_pos = NULL, stopped_s = ?,"
               " message = 'removed from the queue' WHERE state = 'queued'",
               D(btfd_wall_s()));
  unlock(s);
  if (rc < 0) return rc;
  if (n_removed) *n_removed = rc;
  return 0;
}

int btfd_store_counts(btfd_store_t *s, long counts[7], long *frames_total, btf_error_t *err)
{
  for (int i = 0; i < 7; i++) counts[i] = 0;
  lock(s);
  sqlite3_stmt *st;
  int rc = 0;
  if (sqlite3_prepare_v2(s->db, "SELECT state, COUNT(*) FROM scans GROUP BY state", -1, &st,
                         NULL) != SQLITE_OK) {
    rc = db_err(s, err, "counts");
  } else {
    int step;
    while ((step = sqlite3_step(st)) == SQLITE_ROW) {
      int k = btfd_state_parse((const char *)sqlite3_column_text(st, 0));
      if (k >= 0 && k < 7) counts[k] = (long)sqlite3_column_int64(st, 1);
    }
    if (step != SQLITE_DONE) rc = db_err(s, err, "counts");
    sqlite3_finalize(st);
  }
  if (!rc && frames_total) {
    const int64_t f = scalar(s, "SELECT COALESCE(SUM(n_cam),0) FROM frames", -1);
    if (f < 0) rc = db_err(s, err, "counts");
    else *frames_total = (long)f;
  }
  unlock(s);
  return rc;
}

int btfd_store_ping(btfd_store_t *s)
{
  lock(s);
  int v = (int)scalar(s, "SELECT 1", -1);
  unlock(s);
  return v == 1 ? 0 : BTF_EIO;
}
