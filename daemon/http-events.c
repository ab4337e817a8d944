/* http-events.c — the event ring and the event streams of btfd's REST
 * server (http.h lists the routes).
 *
 * One ring of the last RING events (seq, scan id, type, JSON), under
 * ev_mu. A stream (GET /api/v1/scans/{id}/events) starts with a "status"
 * event, then sends every ring event of its scan with seq above its
 * cursor; a final "state" event ends it. With nothing to send it suspends
 * its connection and sits in the waiter list; btfd_http_publish and the
 * keep-alive ticker resume waiters. A stream that falls more than RING
 * events behind gets an "overrun" event (the client should re-read the
 * status), never a silent gap. Every event also goes to its scan's log
 * (view.c), which outlives the ring.
 */
#include "daemon/http-private.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define KEEPALIVE_S 15

struct stream {
  btfd_http_t *h;
  struct MHD_Connection *conn;
  char id[40];
  uint64_t cursor;             /* next seq to send */
  uint64_t ka_seen;
  char *buf;                   /* formatted, not yet sent */
  size_t len, off;
  int done;                    /* final event queued: end after buf drains */
  int suspended;
  stream_t *next;              /* waiter list */
  int sent_status;
};

void http_resume_waiters(btfd_http_t *h, const char *id)
{
  /* Caller holds ev_mu. */
  stream_t **pp = &h->waiters;
  while (*pp) {
    stream_t *s = *pp;
    if (!id || !strcmp(s->id, id)) {
      *pp = s->next;
      s->next = NULL;
      s->suspended = 0;
      MHD_resume_connection(s->conn);
    } else {
      pp = &s->next;
    }
  }
}

void btfd_http_publish(void *hp, const char *scan_id, const char *type, const char *json)
{
  btfd_http_t *h = hp;
  pthread_mutex_lock(&h->ev_mu);
  ev_t *e = &h->ring[h->next_seq % RING];
  free(e->json);
  e->seq = h->next_seq++;
  snprintf(e->id, sizeof e->id, "%s", scan_id);
  snprintf(e->type, sizeof e->type, "%s", type);
  e->json = strdup(json);
  const uint64_t seq = e->seq;
  http_resume_waiters(h, scan_id);
  pthread_mutex_unlock(&h->ev_mu);
  btfd_view_log_event(h, scan_id, seq, type, json);
}

static void stream_append(stream_t *s, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void stream_append(stream_t *s, const char *fmt, ...)
{
  va_list ap;
  va_start(ap, fmt);
  char *t = NULL;
  int n = vasprintf(&t, fmt, ap);
  va_end(ap);
  if (n < 0) return;
  if (s->off == s->len) {
    free(s->buf);
    s->buf = t;
    s->len = (size_t)n;
    s->off = 0;
    return;
  }
  char *b = realloc(s->buf, s->len + n);
  if (!b) {
    free(t);
    return;
  }
  memcpy(b + s->len, t, n);
  s->buf = b;
  s->len += n;
  free(t);
}

static int final_state_event(const ev_t *e)
{
  if (strcmp(e->type, "state")) return 0;
  json_t *j = json_loads(e->json, 0, NULL);
  const char *st = j ? json_string_value(json_object_get(j, "state")) : NULL;
  int s = st ? btfd_state_parse(st) : -1;
  json_decref(j);
  return s >= BTFD_COMPLETED;
}

static ssize_t stream_read(void *cls, uint64_t pos, char *buf, size_t max)
{
  stream_t *s = cls;
  btfd_http_t *h = s->h;
  if (s->off < s->len) {
    size_t n = s->len - s->off < max ? s->len - s->off : max;
    memcpy(buf, s->buf + s->off, n);
    s->off += n;
    return (ssize_t)n;
  }
  if (s->done) return MHD_CONTENT_READER_END_OF_STREAM;
  pthread_mutex_lock(&h->ev_mu);
  if (h->quitting) {
    pthread_mutex_unlock(&h->ev_mu);
    return MHD_CONTENT_READER_END_OF_STREAM;
  }
  uint64_t oldest = h->next_seq > RING ? h->next_seq - RING : 0;
  if (s->cursor < oldest) {
    stream_append(s, "event: overrun\ndata: {\"missed\":%llu}\n\n",
                  (unsigned long long)(oldest - s->cursor));
    s->cursor = oldest;
  }
  for (; s->cursor < h->next_seq && !s->done; s->cursor++) {
    const ev_t *e = &h->ring[s->cursor % RING];
    if (strcmp(e->id, s->id)) continue;
    stream_append(s, "id: %llu\nevent: %s\ndata: %s\n\n", (unsigned long long)e->seq, e->type,
                  e->json);
    if (final_state_event(e)) s->done = 1;
  }
  if (s->off == s->len && s->ka_seen != h->ka_gen) {
    stream_append(s, ": keep-alive\n\n");
    s->ka_seen = h->ka_gen;
  }
  if (s->off == s->len) {
    /* Nothing to send: leave MHD's loop until an event resumes us. */
    s->suspended = 1;
    s->next = h->waiters;
    h->waiters = s;
    MHD_suspend_connection(s->conn);
    pthread_mutex_unlock(&h->ev_mu);
    return 0;
  }
  pthread_mutex_unlock(&h->ev_mu);
  return stream_read(cls, pos, buf, max);
}

static void stream_free(void *cls)
{
  stream_t *s = cls;
  btfd_http_t *h = s->h;
  pthread_mutex_lock(&h->ev_mu);
  for (stream_t **pp = &h->waiters; *pp; pp = &(*pp)->next)
    if (*pp == s) {
      *pp = s->next;
      break;
    }
  h->n_streams--;
  pthread_mutex_unlock(&h->ev_mu);
  free(s->buf);
  free(s);
}

enum MHD_Result http_route_events(btfd_http_t *h, struct MHD_Connection *c,
                                  const btfd_scan_rec_t *r)
{
  stream_t *s = calloc(1, sizeof *s);
  if (!s) return http_send_error(h, c, 503, "unavailable", "out of memory");
  s->h = h;
  s->conn = c;
  snprintf(s->id, sizeof s->id, "%s", r->id);
  json_t *snap = http_scan_json(h, r);
  int final = json_string_value(json_object_get(snap, "state")) &&
              btfd_state_parse(json_string_value(json_object_get(snap, "state"))) >= BTFD_COMPLETED;
  char *t = json_dumps(snap, JSON_COMPACT);
  json_decref(snap);
  pthread_mutex_lock(&h->ev_mu);
  s->cursor = h->next_seq;
  s->ka_seen = h->ka_gen;
  h->n_streams++;
  pthread_mutex_unlock(&h->ev_mu);
  stream_append(s, "retry: 2000\nevent: status\ndata: %s\n\n", t ? t : "{}");
  free(t);
  if (final) s->done = 1;
  struct MHD_Response *resp =
      MHD_create_response_from_callback(MHD_SIZE_UNKNOWN, 4096, stream_read, s, stream_free);
  if (!resp) {
    stream_free(s);
    return MHD_NO;
  }
  MHD_add_response_header(resp, "Content-Type", "text/event-stream");
  MHD_add_response_header(resp, "Cache-Control", "no-store");
  enum MHD_Result ret = MHD_queue_response(c, 200, resp);
  MHD_destroy_response(resp);
  http_count(h, 200);
  return ret;
}

void *http_ticker_main(void *arg)
{
  btfd_http_t *h = arg;
  pthread_mutex_lock(&h->ev_mu);
  while (!h->quitting) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    ts.tv_sec += KEEPALIVE_S;
    pthread_cond_timedwait(&h->tick_cv, &h->ev_mu, &ts);
    h->ka_gen++;
    http_resume_waiters(h, NULL);
  }
  pthread_mutex_unlock(&h->ev_mu);
  return NULL;
}
