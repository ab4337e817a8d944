/* http-private.h — what the REST server's files share:
 *   http.c         the request life, the route table, replies, the
 *                  connection guard, start and stop;
 *   http-events.c  the event ring and the event streams;
 *   http-scans.c   scans, the queue and batches, and body validation;
 *   http-admin.c   /health, /metrics, /api/v1/rig and /api/v1/classes;
 *   console.c      the operator console's files;
 *   view.c         a result's pictures, its score and the scan's log.
 * Not an interface for anything outside those files.
 */
#ifndef BTFD_HTTP_PRIVATE_H
#define BTFD_HTTP_PRIVATE_H

#include "daemon/http.h"

#include <jansson.h>
#include <microhttpd.h>
#include <pthread.h>
#include <stdatomic.h>

typedef struct btfd_view btfd_view_t;

#define RING 1024

typedef struct ev {
  uint64_t seq;
  char id[40];
  char type[16];
  char *json;
} ev_t;

typedef struct stream stream_t;

typedef struct conn_rec {
  struct conn_rec *prev, *next;
  int fd;
  double since;                /* waiting for headers since */
  int waiting;                 /* 1: no request's headers in yet */
  int shut;                    /* the guard shut it */
} conn_rec_t;

struct btfd_http {
  const btfd_config_t *cfg;
  btfd_store_t *store;
  btfd_queue_t *q;
  struct MHD_Daemon *d;
  double t0;
  /* events, under ev_mu */
  pthread_mutex_t ev_mu;
  ev_t ring[RING];
  uint64_t next_seq;           /* seq of the next event; ring[seq % RING] */
  stream_t *waiters;           /* suspended streams */
  uint64_t ka_gen;
  int quitting;
  int n_streams;
  pthread_t ticker;
  pthread_cond_t tick_cv;
  int ticker_on;
  /* counters */
  atomic_long req_2xx, req_3xx, req_4xx, req_5xx, req_total;
  /* the connection guard (top) */
  pthread_mutex_t guard_mu;
  pthread_cond_t guard_cv;
  conn_rec_t *conns;
  int guard_on, guard_quit;
  pthread_t guard;
  atomic_long shut_deadline, shut_pressure;
  /* the result viewer's cache (view.c) */
  btfd_view_t *view;
};



typedef struct req {
  char *body;
  size_t len, cap;
  int too_large;
  int answered_early;
} req_t;

/* Counts a reply's status in /metrics' request counters. */
void http_count(btfd_http_t *h, int status);
/* Replies. Each counts its status in the request counters. text is
 * malloc'd and taken (freed by MHD). location: the Location header of a
 * 201/202, or NULL. */
enum MHD_Result http_send_text_at(btfd_http_t *h, struct MHD_Connection *c, int status,
                                  const char *ctype, char *text, size_t len,
                                  const char *location);
enum MHD_Result http_send_text(btfd_http_t *h, struct MHD_Connection *c, int status,
                               const char *ctype, char *text, size_t len);
/* j is taken. */
enum MHD_Result http_send_json_at(btfd_http_t *h, struct MHD_Connection *c, int status,
                                  json_t *j, const char *location);
enum MHD_Result http_send_json(btfd_http_t *h, struct MHD_Connection *c, int status, json_t *j);
/* {"error": {"code", "message"}} */
enum MHD_Result http_send_error(btfd_http_t *h, struct MHD_Connection *c, int status,
                                const char *code, const char *fmt, ...)
    __attribute__((format(printf, 5, 6)));
enum MHD_Result http_send_btf_error(btfd_http_t *h, struct MHD_Connection *c, int rc,
                                    const btf_error_t *err);
/* A file replaced by rename, never in place: ETag from inode, size and
 * mtime, 304 on If-None-Match. disposition may be NULL. */
enum MHD_Result http_send_file(btfd_http_t *h, struct MHD_Connection *c, const char *path,
                               const char *ctype, const char *disposition);
/* The same, with extra headers: {name, value, name, value, ..., NULL}. */
enum MHD_Result http_send_file_with(btfd_http_t *h, struct MHD_Connection *c, const char *path,
                                    const char *ctype, const char *disposition,
                                    const char *const *headers);
enum MHD_Result http_method_not_allowed(btfd_http_t *h, struct MHD_Connection *c,
                                        const char *m, const char *url);
json_t *http_jnum(double v); /* null for a non-finite value */
/* A sample or library file name: [A-Za-z0-9._-], starting alphanumeric,
 * no "..", 1..63 characters. */
int btfd_http_valid_name(const char *s);
/* "s000012" / "b000003": prefix, then 1..19 digits */
int http_valid_id(const char *s, char prefix);

/* Methods a route allows (HEAD goes with GET). */
enum { HTTP_GET = 1, HTTP_POST = 2 };
/* The routes under a prefix route that has some: the name after the
 * prefix's {id} ("" the resource itself) and its methods; NULL-terminated.
 * The one list of what exists there: the handler refuses anything else,
 * btfd --routes prints it, the OpenAPI test holds the description to it. */
typedef struct http_sub {
  const char *name;
  int methods;
  int cmd;                     /* the scan command it is (BTFD_CMD_*), or -1 */
} http_sub_t;
extern const http_sub_t http_scan_subs[];

/* One request as the route table (http.c) hands it to its handler: the
 * method is one the route allows; rest is what follows a prefix route's
 * prefix (non-empty), "" for an exact route. */
typedef struct http_call {
  const char *url, *method, *rest;
  req_t *rq;
  int get, post;               /* GET or HEAD; POST */
} http_call_t;
typedef enum MHD_Result (*http_route_fn)(btfd_http_t *h, struct MHD_Connection *c,
                                         const http_call_t *k);

/* Handlers of the route table. */
enum MHD_Result http_route_console(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k);
enum MHD_Result http_route_health(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k);
enum MHD_Result http_route_metrics(btfd_http_t *h, struct MHD_Connection *c,
                                   const http_call_t *k);
enum MHD_Result http_route_rig(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k);
enum MHD_Result http_route_classes(btfd_http_t *h, struct MHD_Connection *c,
                                   const http_call_t *k);
enum MHD_Result http_route_scans(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k);
enum MHD_Result http_route_scan(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k);
enum MHD_Result http_route_queue(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k);
enum MHD_Result http_route_queue_edit(btfd_http_t *h, struct MHD_Connection *c,
                                      const http_call_t *k);
enum MHD_Result http_route_batches(btfd_http_t *h, struct MHD_Connection *c,
                                   const http_call_t *k);
enum MHD_Result http_route_batch(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k);

/* Body validation (http-scans.c). parse_body: the request's body as a JSON
 * object (allow_empty: no body is {}), or NULL with *ret the 4xx already
 * queued. unknown_field: the first key of j that known (NULL-terminated)
 * does not list, with "unknown field 'K' (known: a, b)" or "(no fields)"
 * in msg; NULL when every key is known. */
json_t *http_parse_body(btfd_http_t *h, struct MHD_Connection *c, req_t *r, int allow_empty,
                        enum MHD_Result *ret);
const char *http_unknown_field(json_t *j, const char *const *known, char *msg, size_t n);
/* A scan's status object (GET /api/v1/scans/{id}, the streams' first event). */
json_t *http_scan_json(btfd_http_t *h, const btfd_scan_rec_t *r);
/* The alarms of a queue snapshot, as /health and /api/v1/rig show them. */
json_t *http_alarms_json(const btfd_queue_snap_t *s);

/* Events (http-events.c). resume_waiters: resumes the suspended streams of
 * scan id (NULL: all); the caller holds ev_mu. The ticker resumes every
 * stream each KEEPALIVE_S for its keep-alive, until quitting. */
void http_resume_waiters(btfd_http_t *h, const char *id);
void *http_ticker_main(void *arg);
enum MHD_Result http_route_events(btfd_http_t *h, struct MHD_Connection *c,
                                  const btfd_scan_rec_t *r);

/* The result viewer (view.c): GET /api/v1/scans/{id}/view, render, score
 * and log. 1 and *ret set when sub is one of them, 0 when not. */
int btfd_view_new(btfd_view_t **out);
void btfd_view_free(btfd_view_t *v);
int btfd_view_route(btfd_http_t *h, struct MHD_Connection *c, const char *id, const char *sub,
                    const char *method, enum MHD_Result *ret);
/* Appends an event to the scan's log (scan_dir/events.jsonl), which the
 * scan detail reads back after the event ring has moved on. */
void btfd_view_log_event(btfd_http_t *h, const char *id, uint64_t seq, const char *type,
                         const char *json);

#endif
