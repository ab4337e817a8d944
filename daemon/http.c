/* http.c — the REST server (see http.h for the routes).
 *
 * Request life (libmicrohttpd): the handler is called once with the headers
 * (we allocate a request context and return, so MHD can keep the
 * connection alive), then with each body chunk (appended, up to
 * max_body_bytes; a declared Content-Length above it is answered 413 at
 * once, a chunked body above it is drained and answered 413), then once
 * more with no data, when the request is routed and answered. Queuing on
 * that later call, not the first, keeps HTTP/1.1 keep-alive: about 3x the
 * throughput (docs: ECOSYSTEM.md).
 *
 * Routes: a table of {path, prefix or exact, methods, open} (below); a
 * route's handler lives in the file of its kind (http-private.h). Every
 * route but the open ones needs the token, checked before a route is
 * matched or refused, so an unauthenticated client learns nothing of the
 * routes.
 *
 * Connection guard. MHD's own timeout restarts on every
 * byte, so a slowloris client sending a byte now and then holds its slot
 * for ever, and enough of them from enough addresses lock everyone out.
 * Every connection is tracked from MHD's connect notification: it waits
 * for headers from its start, and again from the end of each request (a
 * keep-alive connection's next one). The guard thread shuts (shutdown(2),
 * MHD then closes it) a connection that has waited longer than
 * header_timeout_s, and while more than 7/8 of max_connections are open it
 * shuts the oldest waiting ones first, down to that mark, so new clients
 * find a slot. A connection whose headers are in (its request being
 * served, an event stream) is never touched. The list is under guard_mu,
 * which MHD's close notification takes too: a tracked fd is not closed
 * while the guard holds it.
 */
#include "daemon/http-private.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <jansson.h>
#include <math.h>
#include <microhttpd.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

static void conn_mark(btfd_http_t *h, struct MHD_Connection *c, int waiting);

/* ---- errors ---------------------------------------------------------------- */

int btfd_http_status(int code, const char **name)
{
  struct { int code, status; const char *name; } map[] = {
    {BTF_EINVAL, 400, "invalid_argument"}, {BTF_ERANGE, 400, "out_of_range"},
    {BTF_EFORMAT, 400, "bad_format"},      {BTF_ENOTFOUND, 404, "not_found"},
    {BTF_ESTATE, 409, "conflict"},         {BTF_EBUSY, 409, "busy"},
    {BTF_EMISMATCH, 409, "mismatch"},      {BTF_EUNSUPPORTED, 501, "unsupported"},
    {BTF_ENOMEM, 503, "unavailable"},      {BTF_ETIMEDOUT, 504, "device_timeout"},
    {BTF_EDEVICE, 502, "device_error"},    {BTF_ECANCELED, 409, "canceled"},
    {BTF_EIO, 500, "io_error"},            {BTF_ENUMERIC, 500, "numeric_error"},
  };
  for (size_t i = 0; i < sizeof map / sizeof map[0]; i++)
    if (map[i].code == code) {
      if (name) *name = map[i].name;
      return map[i].status;
    }
  if (name) *name = "internal";
  return 500;
}

void http_count(btfd_http_t *h, int status)
{
  atomic_fetch_add(&h->req_total, 1);
  if (status < 300) atomic_fetch_add(&h->req_2xx, 1);
  else if (status < 400) atomic_fetch_add(&h->req_3xx, 1);
  else if (status < 500) atomic_fetch_add(&h->req_4xx, 1);
  else atomic_fetch_add(&h->req_5xx, 1);
}

/* location: the Location header of a 201/202 (what was created), or NULL */
enum MHD_Result http_send_text_at(btfd_http_t *h, struct MHD_Connection *c, int status,
                                    const char *ctype, char *text, size_t len,
                                    const char *location)
{
  struct MHD_Response *r =
      MHD_create_response_from_buffer(len, text, MHD_RESPMEM_MUST_FREE);
  if (!r) {
    free(text);
    return MHD_NO;
  }
  MHD_add_response_header(r, "Content-Type", ctype);
  MHD_add_response_header(r, "Cache-Control", "no-store");
  if (status == 401) MHD_add_response_header(r, "WWW-Authenticate", "Bearer realm=\"btfd\"");
  if (location) MHD_add_response_header(r, "Location", location);
  enum MHD_Result ret = MHD_queue_response(c, status, r);
  MHD_destroy_response(r);
  http_count(h, status);
  return ret;
}

enum MHD_Result http_send_text(btfd_http_t *h, struct MHD_Connection *c, int status,
                                 const char *ctype, char *text, size_t len)
{
  return http_send_text_at(h, c, status, ctype, text, len, NULL);
}

enum MHD_Result http_send_json_at(btfd_http_t *h, struct MHD_Connection *c, int status,
                                    json_t *j, const char *location)
{
  char *s = json_dumps(j, JSON_COMPACT);
  json_decref(j);
  if (!s) return MHD_NO;
  size_t n = strlen(s);
  char *t = realloc(s, n + 2);
  if (t) {
    t[n] = '\n';
    t[n + 1] = 0;
    s = t;
    n++;
  }
  return http_send_text_at(h, c, status, "application/json", s, n, location);
}

enum MHD_Result http_send_json(btfd_http_t *h, struct MHD_Connection *c, int status,
                                 json_t *j)
{
  return http_send_json_at(h, c, status, j, NULL);
}

enum MHD_Result http_send_error(btfd_http_t *h, struct MHD_Connection *c, int status,
                                  const char *code, const char *fmt, ...)
{
  char msg[600];
  va_list ap;
  va_start(ap, fmt);
  vsnprintf(msg, sizeof msg, fmt, ap);
  va_end(ap);
  if (status >= 500) BTF_WARN("http", "%d %s: %s", status, code, msg);
  else BTF_DBG("http", "%d %s: %s", status, code, msg);
  return http_send_json(h, c, status, json_pack("{s:{s:s,s:s}}", "error", "code", code, "message", msg));
}

enum MHD_Result http_send_btf_error(btfd_http_t *h, struct MHD_Connection *c, int rc,
                                      const btf_error_t *err)
{
  const char *name;
  int status = btfd_http_status(rc, &name);
  return http_send_error(h, c, status, name, "%s", err && err->msg[0] ? err->msg : btf_strerror(rc));
}

/* ---- small helpers --------------------------------------------------------- */


json_t *http_jnum(double v) { return isfinite(v) ? json_real(v) : json_null(); }

/* Constant time in the token's length: no early exit on the first
 * mismatching byte, and every configured token is compared. */
static int token_ok(const btfd_config_t *cfg, const char *hdr)
{
  if (cfg->n_tokens == 0) return 1;
  /* the scheme is case-insensitive (RFC 9110 11.1), the token is not */
  if (!hdr || strncasecmp(hdr, "Bearer ", 7)) return 0;
  const char *t = hdr + 7;
  size_t n = strlen(t);
  int ok = 0;
  for (int k = 0; k < cfg->n_tokens; k++) {
    const char *want = cfg->tokens[k];
    size_t m = strlen(want);
    volatile unsigned char diff = (unsigned char)(n != m);
    for (size_t i = 0; i < m; i++) diff |= (unsigned char)(want[i] ^ (i < n ? t[i] : 0));
    ok |= diff == 0;
  }
  return ok;
}

int btfd_http_valid_name(const char *s)
{
  size_t n = strlen(s);
  if (n < 1 || n > 63) return 0;
  if (!((s[0] >= 'a' && s[0] <= 'z') || (s[0] >= 'A' && s[0] <= 'Z') ||
        (s[0] >= '0' && s[0] <= '9')))
    return 0;
  for (size_t i = 0; i < n; i++) {
    char ch = s[i];
    if (!((ch >= 'a' && ch <= 'z') || (ch >= 'A' && ch <= 'Z') || (ch >= '0' && ch <= '9') ||
          ch == '.' || ch == '_' || ch == '-'))
      return 0;
  }
  return strstr(s, "..") == NULL;
}

int http_valid_id(const char *s, char prefix)
{
  if (s[0] != prefix) return 0;
  size_t n = strlen(s);
  if (n < 2 || n > 20) return 0;
  for (size_t i = 1; i < n; i++)
    if (s[i] < '0' || s[i] > '9') return 0;
  return 1;
}

/* ---- routes ------------------------------------------------------------------- */

enum MHD_Result http_send_file(btfd_http_t *h, struct MHD_Connection *c, const char *path,
                               const char *ctype, const char *disposition)
{
  return http_send_file_with(h, c, path, ctype, disposition, NULL);
}

enum MHD_Result http_send_file_with(btfd_http_t *h, struct MHD_Connection *c, const char *path,
                                    const char *ctype, const char *disposition,
                                    const char *const *headers)
{
  int fd = open(path, O_RDONLY | O_CLOEXEC);
  struct stat st;
  if (fd < 0 || fstat(fd, &st) || !S_ISREG(st.st_mode)) {
    if (fd >= 0) close(fd);
    return http_send_error(h, c, 404, "not_found", "file not available");
  }
  /* The files are replaced by rename (a new inode and time), never
   * rewritten in place: inode, size and mtime name a version. A client
   * that has it gets 304 and no body (a preview polled every second). */
  char etag[96];
  const unsigned long long mtime_ns = (unsigned long long)st.st_mtim.tv_sec * 1000000000ull +
                                      (unsigned long long)st.st_mtim.tv_nsec;
  snprintf(etag, sizeof etag, "\"%llx-%llx-%llx\"", (unsigned long long)st.st_ino,
           (unsigned long long)st.st_size, mtime_ns);
  const char *inm = MHD_lookup_connection_value(c, MHD_HEADER_KIND, "If-None-Match");
  const int same = inm && (!strcmp(inm, "*") || strstr(inm, etag));
  struct MHD_Response *r =
      same ? MHD_create_response_from_buffer(0, (void *)"", MHD_RESPMEM_PERSISTENT)
           : MHD_create_response_from_fd((uint64_t)st.st_size, fd);
  if (same || !r) close(fd);
  if (!r) return MHD_NO;
  MHD_add_response_header(r, "ETag", etag);
  MHD_add_response_header(r, "Cache-Control", "no-cache");
  for (int i = 0; headers && headers[i]; i += 2) MHD_add_response_header(r, headers[i], headers[i + 1]);
  if (!same) {
    MHD_add_response_header(r, "Content-Type", ctype);
    if (disposition) MHD_add_response_header(r, "Content-Disposition", disposition);
  }
  const int status = same ? 304 : 200;
  enum MHD_Result ret = MHD_queue_response(c, status, r);
  MHD_destroy_response(r);
  http_count(h, status);
  return ret;
}










enum MHD_Result http_method_not_allowed(btfd_http_t *h, struct MHD_Connection *c,
                                          const char *m, const char *url)
{
  return http_send_error(h, c, 405, "method_not_allowed", "%s is not allowed on %.200s", m, url);
}




/* ---- the route table ----------------------------------------------------------- */

/* prefix: the path is a prefix and the rest of the url (non-empty) goes to
 * the handler, shown: how --routes names it, subs: the routes under it;
 * open: no token needed (the console's files and the API's description
 * hold no data, /health is for probes). Methods outside the mask answer
 * 405. */
static const struct http_route {
  const char *path;
  int prefix, methods, open;
  http_route_fn fn;
  const char *shown;
  const http_sub_t *subs;
} routes[] = {
    {"/", 0, HTTP_GET, 1, http_route_console, NULL, NULL},
    {"/index.html", 0, HTTP_GET, 1, http_route_console, NULL, NULL},
    {"/console/", 1, HTTP_GET, 1, http_route_console, "/console/{file}", NULL},
    {"/health", 0, HTTP_GET, 1, http_route_health, NULL, NULL},
    {"/metrics", 0, HTTP_GET, 0, http_route_metrics, NULL, NULL},
    {"/api/v1/openapi.json", 0, HTTP_GET, 1, http_route_console, NULL, NULL},
    {"/api/v1/rig", 0, HTTP_GET, 0, http_route_rig, NULL, NULL},
    {"/api/v1/classes", 0, HTTP_GET | HTTP_POST, 0, http_route_classes, NULL, NULL},
    {"/api/v1/scans", 0, HTTP_GET | HTTP_POST, 0, http_route_scans, NULL, NULL},
    {"/api/v1/scans/", 1, HTTP_GET | HTTP_POST, 0, http_route_scan, "/api/v1/scans/{id}",
     http_scan_subs},
    {"/api/v1/queue", 0, HTTP_GET, 0, http_route_queue, NULL, NULL},
    {"/api/v1/queue/move", 0, HTTP_POST, 0, http_route_queue_edit, NULL, NULL},
    {"/api/v1/queue/clear", 0, HTTP_POST, 0, http_route_queue_edit, NULL, NULL},
    {"/api/v1/batches", 0, HTTP_GET | HTTP_POST, 0, http_route_batches, NULL, NULL},
    {"/api/v1/batches/", 1, HTTP_GET, 0, http_route_batch, "/api/v1/batches/{id}", NULL},
};

static void print_route(FILE *f, int methods, const char *path, const char *sub)
{
  static const struct { int bit; const char *name; } ms[] = {{HTTP_GET, "GET"}, {HTTP_POST, "POST"}};
  for (size_t i = 0; i < sizeof ms / sizeof ms[0]; i++)
    if (methods & ms[i].bit) fprintf(f, "%s %s%s%s\n", ms[i].name, path, sub && *sub ? "/" : "",
                                     sub ? sub : "");
}

void btfd_http_print_routes(FILE *f)
{
  for (size_t i = 0; i < sizeof routes / sizeof routes[0]; i++) {
    const struct http_route *r = &routes[i];
    if (!r->subs) print_route(f, r->methods, r->shown ? r->shown : r->path, NULL);
    for (const http_sub_t *s = r->subs; s && s->name; s++)
      print_route(f, s->methods, r->shown, s->name);
  }
}

static enum MHD_Result dispatch(btfd_http_t *h, struct MHD_Connection *c, const char *url,
                                const char *m, req_t *rq)
{
  http_call_t k = {.url = url, .method = m, .rest = "", .rq = rq,
                   .get = !strcmp(m, "GET") || !strcmp(m, "HEAD"), .post = !strcmp(m, "POST")};
  const struct http_route *r = NULL;
  for (size_t i = 0; i < sizeof routes / sizeof routes[0] && !r; i++) {
    const size_t n = strlen(routes[i].path);
    if (routes[i].prefix ? !strncmp(url, routes[i].path, n) && url[n] : !strcmp(url, routes[i].path)) {
      r = &routes[i];
      if (r->prefix) k.rest = url + n;
    }
  }
  /* the token before anything else is said about a route */
  if ((!r || !r->open) &&
      !token_ok(h->cfg, MHD_lookup_connection_value(c, MHD_HEADER_KIND, "Authorization")))
    return http_send_error(h, c, 401, "unauthorized", "missing or wrong bearer token");
  if (!r) return http_send_error(h, c, 404, "not_found", "no route %.200s", url);
  if (!((k.get && (r->methods & HTTP_GET)) || (k.post && (r->methods & HTTP_POST))))
    return http_method_not_allowed(h, c, m, url);
  return r->fn(h, c, &k);
}

static enum MHD_Result handler(void *cls, struct MHD_Connection *c, const char *url,
                               const char *method, const char *version,
                               const char *upload_data, size_t *upload_data_size, void **con_cls)
{
  btfd_http_t *h = cls;
  req_t *rq = *con_cls;
  if (!rq) {
    conn_mark(h, c, 0); /* the headers are in: the guard leaves it be */
    rq = calloc(1, sizeof *rq);
    if (!rq) return MHD_NO;
    *con_cls = rq;
    const char *cl = MHD_lookup_connection_value(c, MHD_HEADER_KIND, "Content-Length");
    if (cl) {
      char *e;
      unsigned long long v = strtoull(cl, &e, 10);
      if (*e || v > h->cfg->max_body_bytes) {
        rq->answered_early = 1;
        return http_send_error(h, c, 413, "payload_too_large", "body over the limit of %zu bytes",
                          h->cfg->max_body_bytes);
      }
    }
    return MHD_YES;
  }
  if (*upload_data_size) {
    size_t n = *upload_data_size;
    *upload_data_size = 0;
    if (rq->answered_early || rq->too_large) return MHD_YES;
    if (rq->len + n > h->cfg->max_body_bytes) {
      rq->too_large = 1;
      free(rq->body);
      rq->body = NULL;
      rq->len = rq->cap = 0;
      return MHD_YES;
    }
    if (rq->len + n + 1 > rq->cap) {
      size_t cap = rq->cap ? rq->cap : 1024;
      while (cap < rq->len + n + 1) cap *= 2;
      char *b = realloc(rq->body, cap);
      if (!b) return MHD_NO;
      rq->body = b;
      rq->cap = cap;
    }
    memcpy(rq->body + rq->len, upload_data, n);
    rq->len += n;
    rq->body[rq->len] = 0;
    return MHD_YES;
  }
  if (rq->answered_early) return MHD_YES;
  if (rq->too_large)
    return http_send_error(h, c, 413, "payload_too_large", "body over the limit of %zu bytes",
                      h->cfg->max_body_bytes);
  return dispatch(h, c, url, method, rq);
}

/* ---- the connection guard (top) ------------------------------------------- */

static conn_rec_t *conn_of(struct MHD_Connection *c)
{
  const union MHD_ConnectionInfo *ci =
      MHD_get_connection_info(c, MHD_CONNECTION_INFO_SOCKET_CONTEXT);
  return ci ? ci->socket_context : NULL;
}

/* The request's headers are in (waiting 0) or it has ended (1: waiting for
 * the next one's). */
static void conn_mark(btfd_http_t *h, struct MHD_Connection *c, int waiting)
{
  conn_rec_t *r = conn_of(c);
  if (!r) return;
  pthread_mutex_lock(&h->guard_mu);
  r->waiting = waiting;
  r->since = btf_now_s();
  pthread_mutex_unlock(&h->guard_mu);
}

static void notify_conn(void *cls, struct MHD_Connection *c, void **socket_context,
                        enum MHD_ConnectionNotificationCode toe)
{
  btfd_http_t *h = cls;
  if (toe == MHD_CONNECTION_NOTIFY_STARTED) {
    conn_rec_t *r = calloc(1, sizeof *r);
    const union MHD_ConnectionInfo *ci =
        MHD_get_connection_info(c, MHD_CONNECTION_INFO_CONNECTION_FD);
    *socket_context = r;
    if (!r || !ci) return; /* untracked: MHD's own timeout still bounds it */
    r->fd = ci->connect_fd;
    r->waiting = 1;
    r->since = btf_now_s();
    pthread_mutex_lock(&h->guard_mu);
    r->next = h->conns;
    if (h->conns) h->conns->prev = r;
    h->conns = r;
    pthread_mutex_unlock(&h->guard_mu);
    return;
  }
  conn_rec_t *r = *socket_context;
  if (!r) return;
  pthread_mutex_lock(&h->guard_mu);
  if (r->prev) r->prev->next = r->next;
  else if (h->conns == r) h->conns = r->next;
  if (r->next) r->next->prev = r->prev;
  pthread_mutex_unlock(&h->guard_mu);
  free(r);
  *socket_context = NULL;
}

static void *guard_main(void *arg)
{
  btfd_http_t *h = arg;
  const double limit = h->cfg->header_timeout_s;
  const int mark = h->cfg->max_connections - h->cfg->max_connections / 8;
  int pressed = 0;
  pthread_mutex_lock(&h->guard_mu);
  while (!h->guard_quit) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    /* under pressure every 20 ms: at its limit MHD stops accepting, and a
     * client queues in the kernel's accept queue behind every connection
     * an attacker made before it; each pass frees the slots that drain
     * that queue (measured: /health in 3.5 s at 200 ms, under 1 s here) */
    ts.tv_nsec += (pressed ? 20 : 200) * 1000000L;
    if (ts.tv_nsec >= 1000000000L) ts.tv_sec++, ts.tv_nsec -= 1000000000L;
    pthread_cond_timedwait(&h->guard_cv, &h->guard_mu, &ts);
    if (h->guard_quit) break;
    const double now = btf_now_s();
    int open = 0;
    for (conn_rec_t *r = h->conns; r; r = r->next) open += !r->shut;
    for (conn_rec_t *r = h->conns; r; r = r->next)
      if (r->waiting && !r->shut && limit > 0 && now - r->since > limit) {
        shutdown(r->fd, SHUT_RDWR);
        r->shut = 1, open--;
        h->shut_deadline++;
      }
    /* under pressure: the longest-waiting first */
    while (open > mark) {
      conn_rec_t *old = NULL;
      for (conn_rec_t *r = h->conns; r; r = r->next)
        if (r->waiting && !r->shut && (!old || r->since <= old->since)) old = r;
      if (!old) break;
      shutdown(old->fd, SHUT_RDWR);
      old->shut = 1, open--;
      h->shut_pressure++;
    }
    pressed = open >= mark;
  }
  pthread_mutex_unlock(&h->guard_mu);
  return NULL;
}

static void completed(void *cls, struct MHD_Connection *c, void **con_cls,
                      enum MHD_RequestTerminationCode toe)
{
  conn_mark(cls, c, 1);
  req_t *rq = *con_cls;
  if (rq) {
    free(rq->body);
    free(rq);
    *con_cls = NULL;
  }
}

static void mhd_log(void *cls, const char *fmt, va_list ap)
{
  char b[512];
  vsnprintf(b, sizeof b, fmt, ap);
  size_t n = strlen(b);
  while (n && b[n - 1] == '\n') b[--n] = 0;
  BTF_DBG("http", "microhttpd: %s", b);
}

int btfd_http_new(const btfd_config_t *cfg, btfd_store_t *store, btfd_http_t **out,
                  btf_error_t *err)
{
  btfd_http_t *h = calloc(1, sizeof *h);
  if (!h) return btf_error_set(err, BTF_ENOMEM, "out of memory");
  h->cfg = cfg;
  h->store = store;
  h->t0 = btf_now_s();
  if (btfd_view_new(&h->view)) {
    free(h);
    return btf_error_set(err, BTF_ENOMEM, "out of memory");
  }
  pthread_mutex_init(&h->ev_mu, NULL);
  pthread_cond_init(&h->tick_cv, NULL);
  pthread_mutex_init(&h->guard_mu, NULL);
  pthread_cond_init(&h->guard_cv, NULL);
  *out = h;
  return 0;
}

int btfd_http_start(btfd_http_t *h, btfd_queue_t *q, int *port_out, btf_error_t *err)
{
  h->q = q;
  struct sockaddr_storage ss;
  memset(&ss, 0, sizeof ss);
  unsigned flags = MHD_USE_EPOLL_INTERNAL_THREAD | MHD_ALLOW_SUSPEND_RESUME | MHD_USE_ERROR_LOG;
  struct sockaddr_in *a4 = (struct sockaddr_in *)&ss;
  struct sockaddr_in6 *a6 = (struct sockaddr_in6 *)&ss;
  if (inet_pton(AF_INET, h->cfg->listen_host, &a4->sin_addr) == 1) {
    a4->sin_family = AF_INET;
    a4->sin_port = htons(h->cfg->listen_port);
  } else if (inet_pton(AF_INET6, h->cfg->listen_host, &a6->sin6_addr) == 1) {
    a6->sin6_family = AF_INET6;
    a6->sin6_port = htons(h->cfg->listen_port);
    flags |= MHD_USE_IPv6;
  } else {
    return btf_error_set(err, BTF_EINVAL, "listen: bad address %s", h->cfg->listen_host);
  }
  h->d = MHD_start_daemon(flags, 0, NULL, NULL, handler, h, MHD_OPTION_SOCK_ADDR, &ss,
                          MHD_OPTION_THREAD_POOL_SIZE, (unsigned)h->cfg->http_threads,
                          MHD_OPTION_CONNECTION_LIMIT, (unsigned)h->cfg->max_connections,
                          MHD_OPTION_PER_IP_CONNECTION_LIMIT,
                          (unsigned)h->cfg->max_connections_per_ip,
                          MHD_OPTION_CONNECTION_TIMEOUT, 60u, MHD_OPTION_NOTIFY_COMPLETED,
                          completed, h, MHD_OPTION_NOTIFY_CONNECTION, notify_conn, h,
                          MHD_OPTION_EXTERNAL_LOGGER, mhd_log, h, MHD_OPTION_END);
  if (!h->d)
    return btf_error_set(err, BTF_EIO, "cannot listen on %s:%d: %s", h->cfg->listen_host,
                         h->cfg->listen_port, strerror(errno ? errno : EADDRINUSE));
  const union MHD_DaemonInfo *di = MHD_get_daemon_info(h->d, MHD_DAEMON_INFO_BIND_PORT);
  if (port_out) *port_out = di ? di->port : h->cfg->listen_port;
  /* without the ticker event streams stall, and without the guard a
   * slowloris locks everyone out: neither is a daemon to run */
  if (pthread_create(&h->ticker, NULL, http_ticker_main, h) == 0) h->ticker_on = 1;
  if (h->ticker_on && pthread_create(&h->guard, NULL, guard_main, h) == 0) h->guard_on = 1;
  if (!h->guard_on) {
    btfd_http_stop(h);
    return btf_error_set(err, BTF_ENOMEM, "cannot start the HTTP threads (ticker, guard)");
  }
  return 0;
}

void btfd_http_stop(btfd_http_t *h)
{
  if (!h) return;
  pthread_mutex_lock(&h->ev_mu);
  h->quitting = 1;
  http_resume_waiters(h, NULL);
  pthread_cond_signal(&h->tick_cv);
  pthread_mutex_unlock(&h->ev_mu);
  if (h->ticker_on) pthread_join(h->ticker, NULL);
  h->ticker_on = 0;
  if (h->guard_on) {
    pthread_mutex_lock(&h->guard_mu);
    h->guard_quit = 1;
    pthread_cond_signal(&h->guard_cv);
    pthread_mutex_unlock(&h->guard_mu);
    pthread_join(h->guard, NULL);
    h->guard_on = 0;
  }
  if (h->d) {
    /* Give resumed streams a moment to end before the sockets close. */
    struct timespec ts = {0, 50 * 1000000L};
    nanosleep(&ts, NULL);
    MHD_stop_daemon(h->d);
    h->d = NULL;
  }
}

void btfd_http_free(btfd_http_t *h)
{
  if (!h) return;
  for (int i = 0; i < RING; i++) free(h->ring[i].json);
  btfd_view_free(h->view);
  pthread_mutex_destroy(&h->ev_mu);
  pthread_cond_destroy(&h->tick_cv);
  free(h);
}
