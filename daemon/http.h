/* http.h — btfd's REST surface (DESIGN §5) on libmicrohttpd.
 *
 * Routes (JSON unless noted; every route but GET /health and the console's
 * files needs "Authorization: Bearer TOKEN" when tokens are configured):
 *   POST /api/v1/scans                      {"sample": NAME, ...} -> 202 {id, state}
 *   GET  /api/v1/scans[?state=S&limit=N&before=ID]  newest first; "next" pages on
 *   GET  /api/v1/scans/{id}                 state, progress, rig time, running error
 *   POST /api/v1/scans/{id}/pause|resume|stop|abort   ({"immediate": true} for pause)
 *   GET  /api/v1/scans/{id}/result          the factorised EXR (application/octet-stream)
 *   GET  /api/v1/scans/{id}/preview.png     image/png
 *   GET  /api/v1/scans/{id}/events          text/event-stream
 *   GET  /api/v1/scans/{id}/view|render|score|log   the console's viewer (view.c)
 *   GET  /api/v1/queue                      {"order": [ids]}
 *   POST /api/v1/queue/move                 {"id": ID, "position": N}
 *   POST /api/v1/queue/clear
 *   POST /api/v1/batches                    {"start_at", "missed", "scans": [...]} -> 202
 *   GET  /api/v1/batches[?limit=N&before=ID], /api/v1/batches/{id}
 *   GET  /api/v1/rig, /health, /metrics (Prometheus text 0.0.4)
 *   GET  /, /console/FILE                   the operator console (console.c; no token)
 *   GET  /api/v1/openapi.json               this surface described (OpenAPI 3; no token)
 * Errors: {"error": {"code": "...", "message": "..."}}; btfd_http_status is
 * the one place that maps core.h codes to HTTP statuses.
 *
 * Threads: MHD's epoll loop on a pool of http_threads. Handlers read store
 * rows and queue snapshots and post commands; none blocks on the rig. An
 * event stream that has nothing to send suspends its connection (so it
 * holds no pool thread) until an event or the 15 s keep-alive resumes it.
 */
#ifndef BTFD_HTTP_H
#define BTFD_HTTP_H

#include "daemon/config.h"
#include "daemon/queue.h"
#include "daemon/store.h"

#include <stdio.h>

typedef struct btfd_http btfd_http_t;

/* Creates the server (events can be published before start). */
int btfd_http_new(const btfd_config_t *cfg, btfd_store_t *store, btfd_http_t **out,
                  btf_error_t *err);
/* Binds and serves; *port_out (may be NULL) gets the bound port. */
int btfd_http_start(btfd_http_t *h, btfd_queue_t *q, int *port_out, btf_error_t *err);
void btfd_http_stop(btfd_http_t *h);
void btfd_http_free(btfd_http_t *h);
/* The publisher the dispatcher calls (btfd_publish_fn). Thread-safe. */
void btfd_http_publish(void *h, const char *scan_id, const char *type, const char *json);
/* Every route, a line each ("GET /api/v1/scans/{id}/result"): btfd
 * --routes, which the OpenAPI description's test compares with it. */
void btfd_http_print_routes(FILE *f);
/* core.h code -> HTTP status and the error's "code" string. */
int btfd_http_status(int btf_code, const char **code_name);

#endif
