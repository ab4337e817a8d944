/* console.c — the operator console's files: GET / is console_dir/index.html,
 * GET /console/NAME is console_dir/NAME, GET /api/v1/openapi.json is
 * console_dir/openapi.json (the REST surface described, installed with the
 * page that uses it).
 *
 * The page is plain HTML, CSS and JavaScript with no build step and no
 * external asset, and talks to btfd only through the public REST API (see
 * docs/operator.md). Its files hold no secret, so they are served without a
 * token: the page must load to ask for one, and every API call it makes
 * carries the token.
 *
 * Names are [a-z0-9][a-z0-9._-]* with a known extension and no "..", so no
 * request reaches a path outside console_dir. Every reply sends a strict
 * Content-Security-Policy: scripts, styles, images and connections from
 * btfd itself only (images also from blob:, which is how the page shows a
 * PNG it fetched with the token), no inline script or style, no frames,
 * no forms posted anywhere, no plugins.
 */
#include "daemon/http-private.h"

#include <string.h>

#define CSP                                                                                \
  "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob:; "        \
  "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'; "       \
  "object-src 'none'"

static const char *const security_headers[] = {
    "Content-Security-Policy", CSP, "X-Content-Type-Options", "nosniff",
    "Referrer-Policy", "no-referrer", "X-Frame-Options", "DENY", NULL};

static const char *mime_of(const char *name)
{
  static const struct { const char *ext, *mime; } map[] = {
      {".html", "text/html; charset=utf-8"},     {".js", "text/javascript; charset=utf-8"},
      {".css", "text/css; charset=utf-8"},       {".svg", "image/svg+xml"},
      {".png", "image/png"},                     {".txt", "text/plain; charset=utf-8"},
      {".json", "application/json"},
  };
  const char *dot = strrchr(name, '.');
  for (size_t i = 0; dot && i < sizeof map / sizeof map[0]; i++)
    if (!strcmp(dot, map[i].ext)) return map[i].mime;
  return NULL;
}

static int valid_name(const char *s)
{
  if (!((s[0] >= 'a' && s[0] <= 'z') || (s[0] >= '0' && s[0] <= '9'))) return 0;
  if (strlen(s) > 64 || strstr(s, "..")) return 0;
  for (const char *p = s; *p; p++)
    if (!((*p >= 'a' && *p <= 'z') || (*p >= '0' && *p <= '9') || *p == '.' || *p == '_' ||
          *p == '-'))
      return 0;
  return 1;
}

enum MHD_Result http_route_console(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k)
{
  const char *name = k->rest[0]                                  ? k->rest
                     : !strcmp(k->url, "/api/v1/openapi.json") ? "openapi.json"
                                                                : "index.html";
  if (!strcmp(h->cfg->console_dir, "none"))
    return http_send_error(h, c, 404, "not_found",
                           "the operator console is not installed (console_dir = none); the "
                           "REST API is under /api/v1/");
  const char *mime = valid_name(name) ? mime_of(name) : NULL;
  if (!mime) return http_send_error(h, c, 404, "not_found", "no console file %.80s", k->url);
  char path[1200];
  snprintf(path, sizeof path, "%s/%s", h->cfg->console_dir, name);
  return http_send_file_with(h, c, path, mime, NULL, security_headers);
}
