/* test-api-store.c — the job store in process: schema versions and
 * migration (a version-1 database written here by hand keeps its rows and
 * gains the version-2 column), refusal of a newer schema and of a file
 * that is not a database, queue order and moves, restart recovery
 * (running -> head of the queue, resumes counted), frame recording
 * (a re-recorded step counts once), and batch eligibility (held until the
 * start time; a missed start with policy skip fails its scans). */
#include "check.h"
#include "daemon/scan.h"
#include "daemon/store.h"

#include <math.h>
#include <sqlite3.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static char dir[256];

static void path(char *buf, size_t n, const char *name)
{
  snprintf(buf, n, "%s/%s", dir, name);
}

static int version_of(const char *p)
{
  sqlite3 *db;
  sqlite3_stmt *st;
  int v = -1;
  if (sqlite3_open(p, &db) == SQLITE_OK &&
      sqlite3_prepare_v2(db, "SELECT version FROM schema_version", -1, &st, NULL) == SQLITE_OK) {
    if (sqlite3_step(st) == SQLITE_ROW) v = sqlite3_column_int(st, 0);
    sqlite3_finalize(st);
  }
  sqlite3_close(db);
  return v;
}

static void test_versions(void)
{
  char p[512];
  path(p, sizeof p, "v1.db");
  /* The version-1 schema exactly as the first btfd wrote it. */
  sqlite3 *db;
  CHECK(sqlite3_open(p, &db) == SQLITE_OK);
  CHECK(sqlite3_exec(db,
    "CREATE TABLE schema_version (version INTEGER NOT NULL); INSERT INTO schema_version VALUES (1);"
    "CREATE TABLE scans (id TEXT PRIMARY KEY, seq INTEGER NOT NULL UNIQUE, sample TEXT NOT NULL,"
    " state TEXT NOT NULL, batch_id TEXT, queue_pos INTEGER, created_s REAL NOT NULL,"
    " started_s REAL NOT NULL DEFAULT 0, stopped_s REAL NOT NULL DEFAULT 0,"
    " message TEXT NOT NULL DEFAULT '', stop_reason TEXT NOT NULL DEFAULT '',"
    " backends TEXT NOT NULL DEFAULT '', steps_done INTEGER NOT NULL DEFAULT 0,"
    " steps_total INTEGER NOT NULL DEFAULT 0, frames_done INTEGER NOT NULL DEFAULT 0,"
    " rig_time_s REAL NOT NULL DEFAULT 0, final_err REAL, resumes INTEGER NOT NULL DEFAULT 0,"
    " options TEXT NOT NULL);"
    "CREATE TABLE frames (scan_id TEXT NOT NULL REFERENCES scans(id), step INTEGER NOT NULL,"
    " path TEXT NOT NULL, checksum INTEGER NOT NULL, rig_time_s REAL NOT NULL,"
    " n_cam INTEGER NOT NULL, recorded_s REAL NOT NULL, PRIMARY KEY (scan_id, step));"
    "CREATE TABLE batches (id TEXT PRIMARY KEY, seq INTEGER NOT NULL UNIQUE,"
    " start_at_s REAL NOT NULL, missed TEXT NOT NULL, state TEXT NOT NULL,"
    " created_s REAL NOT NULL);"
    "INSERT INTO scans (id, seq, sample, state, created_s, steps_done, steps_total, final_err,"
    " options) VALUES ('s000001', 1, 'old', 'completed', 1e9, 7, 7, 0.125, '{}');",
    NULL, NULL, NULL) == SQLITE_OK);
  sqlite3_close(db);
  btfd_store_t *s;
  btf_error_t err = {0};
  CHECK(btfd_store_open(p, &s, &err) == 0);
  if (!s) return;
  btfd_scan_rec_t r;
  CHECK(btfd_store_get_scan(s, "s000001", &r, &err) == 0);
  CHECK(!strcmp(r.sample, "old") && r.state == BTFD_COMPLETED && r.steps_done == 7);
  CHECK(r.final_err == 0.125 && r.retries == 0);
  /* the migrated id floor continues after the old rows */
  char nid[40];
  CHECK(btfd_store_add_scan(s, "new", "{}", NULL, nid, &err) == 0 && !strcmp(nid, "s000002"));
  btfd_store_close(s);
  CHECK(version_of(p) == BTFD_STORE_SCHEMA && BTFD_STORE_SCHEMA == 3);

  /* A newer schema is refused, and the file is left as it was. */
  CHECK(sqlite3_open(p, &db) == SQLITE_OK);
  sqlite3_exec(db, "UPDATE schema_version SET version = 99", NULL, NULL, NULL);
  sqlite3_close(db);
  CHECK(btfd_store_open(p, &s, &err) == BTF_EFORMAT);
  CHECK(strstr(err.msg, "newer") != NULL);
  CHECK(version_of(p) == 99);

  /* Not a database at all. */
  path(p, sizeof p, "junk.db");
  FILE *f = fopen(p, "w");
  for (int i = 0; i < 8192; i++) fputc((i * 7919) & 0xff, f);
  fclose(f);
  CHECK(btfd_store_open(p, &s, &err) < 0);
  CHECK(s == NULL);
}

static void test_queue(void)
{
  char p[512];
  path(p, sizeof p, "q.db");
  btfd_store_t *s;
  btf_error_t err = {0};
  CHECK(btfd_store_open(p, &s, &err) == 0);
  char a[40], b[40], c[40];
  CHECK(btfd_store_add_scan(s, "a", "{}", NULL, a, &err) == 0);
  CHECK(btfd_store_add_scan(s, "b", "{}", NULL, b, &err) == 0);
  CHECK(btfd_store_add_scan(s, "c", "{\"n_s\":3}", NULL, c, &err) == 0);
  CHECK(!strcmp(a, "s000001") && !strcmp(c, "s000003"));
  char (*ids)[40];
  int n;
  btfd_store_queue_move(s, c, 0, &err);
  btfd_store_queue(s, &ids, &n, &err);
  CHECK(n == 3 && !strcmp(ids[0], c) && !strcmp(ids[1], a) && !strcmp(ids[2], b));
  free(ids);
  btfd_store_queue_move(s, c, 99, &err); /* clamped to the end */
  btfd_store_queue(s, &ids, &n, &err);
  CHECK(n == 3 && !strcmp(ids[0], a) && !strcmp(ids[2], c));
  free(ids);
  CHECK(btfd_store_queue_move(s, "s000042", 0, &err) == BTF_ENOTFOUND);

  /* a runs, records steps 0, 1 and 1 again (a re-captured step) */
  btfd_scan_rec_t r;
  CHECK(btfd_store_next(s, btfd_wall_s(), 60, &r, NULL, &err) == 0 && !strcmp(r.id, a));
  CHECK(btfd_store_set_running(s, a, 5, "light=sim", &err) == 0);
  CHECK(btfd_store_record_frame(s, a, 0, "f0", 0xfedcba9876543210ull, 1.5, 3, &err) == 0);
  CHECK(btfd_store_record_frame(s, a, 1, "f1", 2, 2.5, 3, &err) == 0);
  CHECK(btfd_store_record_frame(s, a, 1, "f1", 3, 2.75, 3, &err) == 0);
  CHECK(btfd_store_record_frame(s, "s000077", 0, "x", 1, 1, 3, &err) < 0);
  btfd_store_get_scan(s, a, &r, &err);
  CHECK(r.state == BTFD_RUNNING && r.steps_done == 2 && r.frames_done == 6);
  CHECK(r.rig_time_s == 2.75 && r.queue_pos == -1);
  btfd_store_close(s);

  /* "Restart": a is re-queued at the head, its frames are kept. */
  CHECK(btfd_store_open(p, &s, &err) == 0);
  int nq = -1;
  CHECK(btfd_store_recover(s, &nq, &err) == 0 && nq == 1);
  btfd_store_queue(s, &ids, &n, &err);
  CHECK(n == 3 && !strcmp(ids[0], a) && !strcmp(ids[1], b) && !strcmp(ids[2], c));
  free(ids);
  btfd_store_get_scan(s, a, &r, &err);
  CHECK(r.state == BTFD_QUEUED && r.resumes == 1 && r.steps_done == 2);
  uint8_t rec[5];
  int nr;
  CHECK(btfd_store_recorded(s, a, rec, 5, &nr, &err) == 0);
  CHECK(nr == 2 && rec[0] == 1 && rec[1] == 1 && rec[2] == 0 && rec[4] == 0);
  CHECK(btfd_store_finish(s, a, BTFD_COMPLETED, "", "schedule complete", 0.5, 2, &err) == 0);
  btfd_store_get_scan(s, a, &r, &err);
  CHECK(r.state == BTFD_COMPLETED && r.retries == 2 && r.stopped_s > 0 && r.final_err == 0.5);
  int removed;
  CHECK(btfd_store_queue_clear(s, &removed, &err) == 0 && removed == 2);
  btfd_store_get_scan(s, c, &r, &err);
  CHECK(r.state == BTFD_ABORTED && r.queue_pos == -1);
  CHECK(btfd_store_cancel_queued(s, c, "x", &err) == BTF_ESTATE);
  long counts[7], frames;
  btfd_store_counts(s, counts, &frames, &err);
  CHECK(counts[BTFD_COMPLETED] == 1 && counts[BTFD_ABORTED] == 2 && frames == 6);
  btfd_store_close(s);
}

static void test_batches(void)
{
  char p[512];
  path(p, sizeof p, "b.db");
  btfd_store_t *s;
  btf_error_t err = {0};
  CHECK(btfd_store_open(p, &s, &err) == 0);
  double now = 2e9;
  const char *smp[2] = {"x", "y"}, *opt[2] = {"{}", "{}"};
  char bid[40], ids[2][40], lid[40], lids[1][40];
  CHECK(btfd_store_add_batch(s, now + 100, "run", 2, smp, opt, bid, ids, &err) == 0);
  btfd_scan_rec_t r;
  double next = 0;
  CHECK(btfd_store_next(s, now, 60, &r, &next, &err) == BTF_ENOTFOUND);
  CHECK(next == now + 100);
  CHECK(btfd_store_next(s, now + 100, 60, &r, &next, &err) == 0 && !strcmp(r.id, ids[0]));
  btfd_batch_rec_t b;
  char (*bs)[40];
  CHECK(btfd_store_get_batch(s, bid, &b, &bs, &err) == 0);
  CHECK(!strcmp(b.state, "started") && b.n_scans == 2 && !strcmp(bs[1], ids[1]));
  free(bs);
  /* missed by more than the grace, policy skip: failed, never eligible */
  const char *one[1] = {"z"};
  CHECK(btfd_store_add_batch(s, now - 1000, "skip", 1, one, opt, lid, lids, &err) == 0);
  CHECK(btfd_store_next(s, now + 200, 60, &r, NULL, &err) == 0 && strcmp(r.id, lids[0]));
  btfd_store_get_scan(s, lids[0], &r, &err);
  CHECK(r.state == BTFD_FAILED && strstr(r.message, "missed") != NULL);
  btfd_store_close(s);
}

/* A damaged database answers with errors, never with empty lists (the
 * REST layer maps them to 5xx): a table gone from under the store. */
/* Ids never repeat: not after rows are deleted, not below a floor raised
 * from the spool, not after a restart. */
static void test_ids(void)
{
  char p[300];
  path(p, sizeof p, "ids.db");
  btfd_store_t *s;
  btf_error_t err = {0};
  CHECK(btfd_store_open(p, &s, &err) == 0);
  char id[40];
  for (int i = 0; i < 3; i++) CHECK(btfd_store_add_scan(s, "q", "{}", NULL, id, &err) == 0);
  CHECK(!strcmp(id, "s000003"));
  long n = -1;
  CHECK(btfd_store_n_scans(s, &n, &err) == 0 && n == 3);
  /* rows gone from under the store (a hand-edited database): the floor holds */
  sqlite3 *db;
  CHECK(sqlite3_open(p, &db) == SQLITE_OK);
  CHECK(sqlite3_exec(db, "DELETE FROM scans", NULL, NULL, NULL) == SQLITE_OK);
  sqlite3_close(db);
  CHECK(btfd_store_n_scans(s, &n, &err) == 0 && n == 0);
  CHECK(btfd_store_add_scan(s, "q", "{}", NULL, id, &err) == 0);
  CHECK_MSG(!strcmp(id, "s000004"), "after the rows went the next id is %s", id);
  CHECK(btfd_store_raise_id_floor(s, 41, &err) == 0);
  CHECK(btfd_store_raise_id_floor(s, 7, &err) == 0); /* never lowered */
  CHECK(btfd_store_add_scan(s, "q", "{}", NULL, id, &err) == 0);
  CHECK_MSG(!strcmp(id, "s000042"), "past a floor of 41 the next id is %s", id);
  btfd_store_close(s);
  /* and after a restart */
  CHECK(btfd_store_open(p, &s, &err) == 0);
  CHECK(btfd_store_add_scan(s, "q", "{}", NULL, id, &err) == 0 && !strcmp(id, "s000043"));
  btfd_store_close(s);
}

static void test_read_errors(void)
{
  char p[300];
  path(p, sizeof p, "damaged.db");
  btfd_store_t *s;
  btf_error_t err = {0};
  CHECK(btfd_store_open(p, &s, &err) == 0);
  char id[40];
  CHECK(btfd_store_add_scan(s, "a", "{}", NULL, id, &err) == 0);
  char (*ids)[40];
  int n;
  long counts[7], frames;
  btfd_batch_rec_t *bs;
  CHECK(btfd_store_queue(s, &ids, &n, &err) == 0 && n == 1);
  free(ids);
  CHECK(btfd_store_counts(s, counts, &frames, &err) == 0 && counts[BTFD_QUEUED] == 1);
  CHECK(btfd_store_list_batches(s, NULL, 0, &bs, &n, &err) == 0 && n == 0);
  free(bs);
  sqlite3 *db;
  CHECK(sqlite3_open(p, &db) == SQLITE_OK);
  CHECK(sqlite3_exec(db, "ALTER TABLE scans RENAME TO gone; DROP TABLE batches; "
                         "ALTER TABLE frames RENAME TO gone2;", NULL, NULL, NULL) == SQLITE_OK);
  sqlite3_close(db);
  memset(&err, 0, sizeof err);
  CHECK(btfd_store_queue(s, &ids, &n, &err) == BTF_EIO && n == 0 && !ids);
  CHECK_MSG(strstr(err.msg, "queue") != NULL, "%s", err.msg);
  CHECK(btfd_store_counts(s, counts, &frames, &err) == BTF_EIO);
  CHECK(btfd_store_list_batches(s, NULL, 0, &bs, &n, &err) == BTF_EIO && n == 0 && !bs);
  btfd_store_close(s);
}

int main(void)
{
  snprintf(dir, sizeof dir, "%s/btfd-store.XXXXXX", getenv("TMPDIR") ? getenv("TMPDIR") : "/tmp");
  if (!mkdtemp(dir)) return 2;
  test_versions();
  test_queue();
  test_batches();
  test_ids();
  test_read_errors();
  char cmd[600];
  snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
  if (system(cmd)) fprintf(stderr, "could not remove %s\n", dir);
  return check_result("api-store");
}
