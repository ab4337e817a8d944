/* view.c — what the operator console shows of a scan: its result's pictures,
 * its score against the truth, and its events log.
 *
 *   GET /api/v1/scans/{id}/view    the result's geometry (LED and camera
 *       directions, rotations, texels), its meta (fit, class, quality
 *       flags) and whether the truth is known; 409 no_result before a result
 *   GET /api/v1/scans/{id}/render?led=L&cam=C&rot=R[&of=O][&exposure=E][&ev=S]
 *       image/png of row (R, C, L): O = result (default), truth, or error
 *       (the per-texel relative error |x^ - x| / max(x, eps), the mean of the
 *       three channels, eps = 1e-3 x the truth picture's median, on a log
 *       colour scale from 1e-3 (black) to 1 and above (white)). The default
 *       exposure is the result picture's 1 / (4 median), the rule of btf
 *       render, for the truth too, so result and truth are drawn alike; ev
 *       multiplies it by 2^S (the console's slider). The reply's
 *       X-Btf-Exposure header says the exposure used
 *   GET /api/v1/scans/{id}/score   the result against the truth (btf score's
 *       numbers, btf_score_stored); 409 no_truth where the rig is not
 *       simulated
 *   GET /api/v1/scans/{id}/log     every event the scan published, in order
 *       (scan_dir/events.jsonl), when the event ring has moved on
 *
 * The rows are what btf_result_rows predicts: the one rule btf render and
 * btf score use. The truth is the stored BTF the simulated rig rendered the
 * frames from (scan_dir/truth, written at the scan's start, drivers/rig.h
 * btf_rigdev_sim_truth).
 *
 * State: one cached result (the last scan viewed, keyed by its file's inode,
 * size and mtime, so a result replaced by rename is read again), its truth
 * store and last truth view, and its score; all under mu. A console clicking
 * through LEDs reads the EXR once, not per picture.
 */
#include "daemon/http-private.h"
#include "solver/solver.h"

#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#define LOG_MAX_EVENTS 20000

struct btfd_view {
  pthread_mutex_t mu;
  /* the cached result */
  char id[40];
  uint64_t ino, size, mtime_ns;
  int loaded;
  btf_factor_t f;
  btf_logresult_t lr;
  int is_log;
  /* its truth, if any */
  char truth[1200];
  btf_store_t *st;
  int t_rot, t_cam;            /* the view in tview, -1 none */
  float *tview;                /* n_led x n_tx */
  int have_score;
  btf_metrics_t score;
  int score_stride;
};

int btfd_view_new(btfd_view_t **out)
{
  btfd_view_t *v = calloc(1, sizeof *v);
  if (!v) return BTF_ENOMEM;
  pthread_mutex_init(&v->mu, NULL);
  v->t_rot = v->t_cam = -1;
  *out = v;
  return 0;
}

static void drop(btfd_view_t *v)
{
  if (v->loaded) {
    btf_factor_free(&v->f);
    btf_logresult_free(&v->lr);
  }
  if (v->st) btf_store_close(v->st, NULL);
  btf_free(v->tview);
  v->st = NULL;
  v->tview = NULL;
  v->t_rot = v->t_cam = -1;
  v->loaded = 0;
  v->have_score = 0;
  v->truth[0] = 0;
  v->id[0] = 0;
}

void btfd_view_free(btfd_view_t *v)
{
  if (!v) return;
  drop(v);
  pthread_mutex_destroy(&v->mu);
  free(v);
}

/* Loads scan id's result (and opens its truth) unless the cache holds this
 * version of it. Under v->mu. */
static int load(btfd_http_t *h, btfd_view_t *v, const char *id, btf_error_t *err)
{
  char path[1200];
  snprintf(path, sizeof path, "%s/scans/%s/result.exr", h->cfg->state_dir, id);
  struct stat sb;
  if (stat(path, &sb) != 0)
    return btf_error_set(err, BTF_ESTATE, "scan %s has no result yet", id);
  const uint64_t mt = (uint64_t)sb.st_mtim.tv_sec * 1000000000ull + (uint64_t)sb.st_mtim.tv_nsec;
  if (v->loaded && !strcmp(v->id, id) && v->ino == (uint64_t)sb.st_ino &&
      v->size == (uint64_t)sb.st_size && v->mtime_ns == mt)
    return 0;
  drop(v);
  memset(&v->f, 0, sizeof v->f);
  memset(&v->lr, 0, sizeof v->lr);
  int rc = btf_factor_read(path, &v->f, err);
  if (rc) return rc;
  if (!v->f.V) {
    btf_factor_free(&v->f);
    return btf_error_set(err, BTF_EFORMAT, "scan %s: its result has no coefficients", id);
  }
  v->is_log = btf_logresult_from_factor(&v->f, &v->lr, err);
  if (v->is_log < 0) {
    btf_factor_free(&v->f);
    return BTF_EFORMAT;
  }
  v->loaded = 1;
  snprintf(v->id, sizeof v->id, "%s", id);
  v->ino = (uint64_t)sb.st_ino, v->size = (uint64_t)sb.st_size, v->mtime_ns = mt;
  /* the truth: a missing or unreadable one only means "not known" */
  char tp[1200], buf[1200] = "";
  snprintf(tp, sizeof tp, "%s/scans/%s/truth", h->cfg->state_dir, id);
  FILE *fp = fopen(tp, "r");
  if (fp) {
    if (!fgets(buf, sizeof buf, fp)) buf[0] = 0;
    fclose(fp);
  }
  buf[strcspn(buf, "\n")] = 0;
  btf_error_t te = {0};
  if (buf[0] && btf_store_open(buf, &v->st, &te) == 0) {
    if (btf_rig_equal(btf_store_rig(v->st), &v->f.rig)) {
      snprintf(v->truth, sizeof v->truth, "%s", buf);
    } else {
      BTF_WARN("http", "scan %s: its truth %s has another geometry; not shown", id, buf);
      btf_store_close(v->st, NULL);
      v->st = NULL;
    }
  } else if (buf[0]) {
    BTF_WARN("http", "scan %s: its truth is unreadable (%s); not shown", id, te.msg);
  }
  return 0;
}

static json_t *dirs_json(const double *d, int n)
{
  json_t *a = json_array();
  for (int i = 0; i < n; i++)
    json_array_append_new(a, json_pack("[f,f,f]", d[3 * i], d[3 * i + 1], d[3 * i + 2]));
  return a;
}

static enum MHD_Result route_info(btfd_http_t *h, struct MHD_Connection *c, btfd_view_t *v)
{
  const btf_rig_t *r = &v->f.rig;
  json_t *rot = json_array();
  for (int i = 0; i < r->n_rot; i++) json_array_append_new(rot, json_real(r->rot_deg[i]));
  json_t *meta = v->f.meta_json ? json_loads(v->f.meta_json, 0, NULL) : NULL;
  json_t *o = json_pack("{s:s,s:{s:s,s:i,s:i,s:i,s:i,s:i,s:o,s:o,s:o},s:i,s:s,s:o,s:b}", "id",
                        v->id, "rig", "name", r->name, "n_led", r->n_led, "n_cam", r->n_cam,
                        "n_rot", r->n_rot, "width", r->width, "height", r->height, "led_dir",
                        dirs_json(r->led_dir, r->n_led), "cam_dir",
                        dirs_json(r->cam_dir, r->n_cam), "rot_deg", rot, "d", v->f.d, "model",
                        v->is_log ? "log" : "relative", "meta", meta ? meta : json_null(),
                        "truth", v->st != NULL);
  return http_send_json(h, c, 200, o);
}

/* One query parameter as an integer in [0, hi). */
static int arg_index(struct MHD_Connection *c, const char *name, int hi, int *out, char *msg,
                     size_t n)
{
  const char *s = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, name);
  if (!s) {
    snprintf(msg, n, "'%s' is required (0..%d)", name, hi - 1);
    return 1;
  }
  if (btf_parse_int(s, 0, hi - 1, out)) {
    snprintf(msg, n, "%s = '%.20s': expected an integer 0..%d", name, s, hi - 1);
    return 1;
  }
  return 0;
}

/* The truth's row (rot, cam, led) into out (n_tx). Under v->mu. */
static int truth_row(btfd_view_t *v, int rot, int cam, int led, float *out, btf_error_t *err)
{
  const btf_rig_t *r = &v->f.rig;
  const int n_tx = v->f.n_tx;
  if (v->t_rot != rot || v->t_cam != cam) {
    if (!v->tview && !(v->tview = btf_alloc(sizeof(float) * (size_t)r->n_led * n_tx)))
      return btf_error_set(err, BTF_ENOMEM, "out of memory");
    v->t_rot = v->t_cam = -1;
    int rc = btf_store_read_view(v->st, rot, cam, v->tview, err);
    if (rc) return rc;
    v->t_rot = rot, v->t_cam = cam;
  }
  memcpy(out, v->tview + (size_t)led * n_tx, sizeof(float) * n_tx);
  return 0;
}

static enum MHD_Result route_render(btfd_http_t *h, struct MHD_Connection *c, btfd_view_t *v)
{
  const btf_rig_t *r = &v->f.rig;
  char msg[160];
  int led, cam, rot;
  if (arg_index(c, "led", r->n_led, &led, msg, sizeof msg) ||
      arg_index(c, "cam", r->n_cam, &cam, msg, sizeof msg) ||
      arg_index(c, "rot", r->n_rot, &rot, msg, sizeof msg))
    return http_send_error(h, c, 400, "invalid_argument", "%s", msg);
  const char *of = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "of");
  if (!of) of = "result";
  const int want_truth = !strcmp(of, "truth"), want_err = !strcmp(of, "error");
  if (!want_truth && !want_err && strcmp(of, "result"))
    return http_send_error(h, c, 400, "invalid_argument",
                           "of = '%.20s': expected result, truth or error", of);
  if ((want_truth || want_err) && !v->st)
    return http_send_error(h, c, 409, "no_truth",
                           "scan %s: the truth is known only on the simulated rig", v->id);
  double exposure = -1;
  const char *es = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "exposure");
  if (es && btf_parse_double(es, 1e-30, 1e30, &exposure))
    return http_send_error(h, c, 400, "invalid_argument",
                           "exposure = '%.20s': expected a number > 0", es);
  double ev = 0;
  const char *evs = MHD_lookup_connection_value(c, MHD_GET_ARGUMENT_KIND, "ev");
  if (evs && btf_parse_double(evs, -30, 30, &ev))
    return http_send_error(h, c, 400, "invalid_argument",
                           "ev = '%.20s': expected stops, -30..30", evs);
  const int n_tx = v->f.n_tx, w = r->width, ht = r->height;
  float *img = malloc(sizeof(float) * n_tx), *tru = malloc(sizeof(float) * n_tx);
  uint8_t *px = malloc((size_t)n_tx), *png = NULL;
  size_t len = 0;
  btf_error_t err = {0};
  int rc = img && tru && px ? 0 : btf_error_set(&err, BTF_ENOMEM, "out of memory");
  const int lv = btf_rig_lv(r, rot, cam, led);
  if (!rc) rc = btf_result_rows(&v->f, v->is_log ? &v->lr : NULL, lv, 1, img, &err);
  if (!rc && (want_truth || want_err)) rc = truth_row(v, rot, cam, led, tru, &err);
  if (!rc && exposure < 0) {
    const double med = btf_median_f(img, n_tx);
    exposure = med > 0 && isfinite(med) ? 1 / (4 * med) : 1;
  }
  exposure *= exp2(ev);
  if (!rc && want_err) {
    btf_relerr_heat_rgb8(tru, img, (size_t)w * ht, px);
  } else if (!rc) {
    btf_tonemap_srgb8(want_truth ? tru : img, (size_t)w * ht, exposure, px);
  }
  if (!rc) rc = btf_png_encode_rgb8(px, w, ht, &png, &len, &err);
  free(img);
  free(tru);
  free(px);
  if (rc) return http_send_btf_error(h, c, rc, &err);
  struct MHD_Response *resp = MHD_create_response_from_buffer(len, png, MHD_RESPMEM_MUST_FREE);
  if (!resp) {
    free(png);
    return MHD_NO;
  }
  char ex[40];
  snprintf(ex, sizeof ex, "%.9g", exposure);
  MHD_add_response_header(resp, "Content-Type", "image/png");
  MHD_add_response_header(resp, "Cache-Control", "no-store");
  MHD_add_response_header(resp, "X-Btf-Exposure", ex);
  enum MHD_Result ret = MHD_queue_response(c, 200, resp);
  MHD_destroy_response(resp);
  http_count(h, 200);
  return ret;
}

static enum MHD_Result route_score(btfd_http_t *h, struct MHD_Connection *c, btfd_view_t *v)
{
  if (!v->st)
    return http_send_error(h, c, 409, "no_truth",
                           "scan %s: the truth is known only on the simulated rig", v->id);
  if (!v->have_score) {
    btf_error_t err = {0};
    int rc = btf_score_stored(&v->f, v->truth, &v->score, &v->score_stride, &err);
    if (rc) return http_send_btf_error(h, c, rc, &err);
    v->have_score = 1;
  }
  const btf_metrics_t *m = &v->score;
  json_t *o = json_pack("{s:s,s:o,s:o,s:o,s:o,s:o,s:o,s:I,s:I,s:i}", "id", v->id, "log_rmse",
                        http_jnum(m->log_rmse), "mean_rel", http_jnum(m->mean_rel), "rel_rmse",
                        http_jnum(m->rel_rmse), "median_rel", http_jnum(m->median_rel),
                        "psnr_tm", http_jnum(m->psnr_tm), "eps", http_jnum(m->eps), "n",
                        (json_int_t)m->n, "n_nonfinite", (json_int_t)m->n_nonfinite,
                        "median_stride", v->score_stride);
  return http_send_json(h, c, 200, o);
}

/* The events log, sorted by seq (two publishers may append out of order);
 * a torn last line (a crash mid-append) is left out. */
static int by_seq(const void *a, const void *b)
{
  json_int_t x = json_integer_value(json_object_get(*(json_t *const *)a, "seq"));
  json_int_t y = json_integer_value(json_object_get(*(json_t *const *)b, "seq"));
  return (x > y) - (x < y);
}

static enum MHD_Result route_log(btfd_http_t *h, struct MHD_Connection *c, const char *id)
{
  char path[1200];
  snprintf(path, sizeof path, "%s/scans/%s/events.jsonl", h->cfg->state_dir, id);
  FILE *fp = fopen(path, "r");
  json_t **ev = NULL;
  size_t n = 0, cap = 0, skipped = 0;
  char *line = NULL;
  size_t lcap = 0;
  while (fp && getline(&line, &lcap, fp) > 0) {
    json_t *j = json_loads(line, 0, NULL);
    if (!j || !json_is_object(j)) {
      json_decref(j);
      continue;
    }
    if (n == cap) {
      size_t nc = cap ? 2 * cap : 256;
      json_t **t = realloc(ev, nc * sizeof *t);
      if (!t) {
        json_decref(j);
        break;
      }
      ev = t, cap = nc;
    }
    ev[n++] = j;
  }
  free(line);
  if (fp) fclose(fp);
  qsort(ev, n, sizeof *ev, by_seq);
  /* the newest LOG_MAX_EVENTS: a page, not the daemon's memory */
  if (n > LOG_MAX_EVENTS) skipped = n - LOG_MAX_EVENTS;
  json_t *a = json_array();
  for (size_t i = 0; i < n; i++) {
    if (i >= skipped) json_array_append(a, ev[i]);
    json_decref(ev[i]);
  }
  free(ev);
  return http_send_json(h, c, 200, json_pack("{s:s,s:o,s:I}", "id", id, "events", a,
                                             "omitted", (json_int_t)skipped));
}

int btfd_view_route(btfd_http_t *h, struct MHD_Connection *c, const char *id, const char *sub,
                    const char *method, enum MHD_Result *ret)
{
  const int is_log = !strcmp(sub, "log");
  if (!is_log && strcmp(sub, "view") && strcmp(sub, "render") && strcmp(sub, "score")) return 0;
  if (strcmp(method, "GET") && strcmp(method, "HEAD")) {
    *ret = http_method_not_allowed(h, c, method, sub);
    return 1;
  }
  if (is_log) {
    *ret = route_log(h, c, id);
    return 1;
  }
  btfd_view_t *v = h->view;
  btf_error_t err = {0};
  pthread_mutex_lock(&v->mu);
  int rc = load(h, v, id, &err);
  if (rc == BTF_ESTATE)
    *ret = http_send_error(h, c, 409, "no_result", "%s", err.msg);
  else if (rc)
    *ret = http_send_btf_error(h, c, rc, &err);
  else if (!strcmp(sub, "view"))
    *ret = route_info(h, c, v);
  else if (!strcmp(sub, "render"))
    *ret = route_render(h, c, v);
  else
    *ret = route_score(h, c, v);
  pthread_mutex_unlock(&v->mu);
  return 1;
}

void btfd_view_log_event(btfd_http_t *h, const char *id, uint64_t seq, const char *type,
                         const char *json)
{
  if (!id || !http_valid_id(id, 's')) return;
  char dir[1200], path[1300];
  snprintf(dir, sizeof dir, "%s/scans/%s", h->cfg->state_dir, id);
  btf_error_t err = {0};
  if (btf_mkdir_p(dir, &err)) return;
  snprintf(path, sizeof path, "%s/events.jsonl", dir);
  struct timespec ts;
  clock_gettime(CLOCK_REALTIME, &ts);
  char *line = NULL;
  int n = asprintf(&line, "{\"seq\":%" PRIu64 ",\"t\":%.3f,\"type\":\"%s\",\"data\":%s}\n", seq,
                   (double)ts.tv_sec + 1e-9 * ts.tv_nsec, type, json && *json ? json : "null");
  if (n < 0) return;
  /* one write(2) of one line with O_APPEND: lines from two threads do not
   * interleave; a lost line loses a log entry, never a frame */
  int fd = open(path, O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd >= 0) {
    if (write(fd, line, (size_t)n) != n) BTF_DBG("http", "%s: short write", path);
    close(fd);
  }
  free(line);
}
