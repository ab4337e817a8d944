/* http-admin.c — btfd's routes about the daemon and the rig: /health,
 * /metrics (Prometheus text 0.0.4, every metric with HELP and TYPE),
 * /api/v1/rig and /api/v1/classes (http.h lists the routes).
 */
#include "daemon/http-private.h"
#include "btf-version.h"
#include "daemon/defaults.h"

#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/statvfs.h>

/* What an operator must act on: the dome may be lit after an LEDs-off the
 * controller did not confirm (queue.c keeps retrying). */
json_t *http_alarms_json(const btfd_queue_snap_t *s)
{
  json_t *a = json_array();
  if (s->dome_lit) {
    char m[400];
    snprintf(m, sizeof m, "dome may be lit: %.250s (%ld tries to turn it off so far)",
             s->dome_lit_why, s->dome_off_tries);
    json_array_append_new(a, json_string(m));
  }
  return a;
}

enum MHD_Result http_route_health(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k)
{
  int st = btfd_store_ping(h->store);
  btfd_queue_snap_t qs;
  btfd_queue_snapshot(h->q, &qs);
  /* a full disk loses frames: say so before a scan finds out */
  struct statvfs fs;
  double free_mb = NAN;
  if (statvfs(h->cfg->state_dir, &fs) == 0)
    free_mb = (double)fs.f_bavail * (double)fs.f_frsize / (1024.0 * 1024.0);
  const int low = (isfinite(free_mb) && free_mb < h->cfg->min_free_mb) || qs.unrecorded;
  char deg[200];
  if (qs.unrecorded)
    snprintf(deg, sizeof deg, "degraded: %d scan end(s) not recorded, the store cannot be "
             "written (%.1f MiB free)", qs.unrecorded, free_mb);
  else
    snprintf(deg, sizeof deg, "degraded: the state directory has %.1f MiB free (min_free_mb "
             "%g)", free_mb, h->cfg->min_free_mb);
  json_t *o = json_pack("{s:s,s:s,s:f}", "status",
                        st ? "store unavailable" : low ? deg : qs.dome_lit ? "alarm" : "ok",
                        "version", BTF_VERSION, "uptime_s", btf_now_s() - h->t0);
  json_object_set_new(o, "free_mb", http_jnum(free_mb));
  json_object_set_new(o, "alarms", http_alarms_json(&qs));
  return http_send_json(h, c, st || low ? 503 : 200, o);
}

enum MHD_Result http_route_rig(btfd_http_t *h, struct MHD_Connection *c, const http_call_t *k)
{
  btfd_queue_snap_t s;
  btfd_queue_snapshot(h->q, &s);
  json_t *o = json_object();
  const btf_kv_t *kv = &h->cfg->rig_kv;
  json_t *cfg = json_object();
  for (int i = 0; i < kv->n; i++)
    if (!strchr(kv->key[i], '.')) json_object_set_new(cfg, kv->key[i], json_string(kv->val[i]));
  json_object_set_new(o, "configured", cfg);
  json_object_set_new(o, "preset", json_string(h->cfg->preset));
  json_object_set_new(o, "in_use", json_boolean(s.running));
  json_object_set_new(o, "open_error", s.rig_error[0] ? json_string(s.rig_error) : json_null());
  json_object_set_new(o, "alarms", http_alarms_json(&s));
  if (s.have_rig) {
    const btf_rigdev_health_t *r = &s.rig;
    json_t *per = json_array();
    for (int i = 0; i < r->cam.n_per; i++)
      json_array_append_new(per, json_pack("{s:i,s:I,s:I,s:I,s:I}", "camera", i, "frames",
                                           (json_int_t)r->cam.per[i].frames, "missing_packets",
                                           (json_int_t)r->cam.per[i].missing_packets, "timeouts",
                                           (json_int_t)r->cam.per[i].timeouts, "reconnects",
                                           (json_int_t)r->cam.per[i].reconnects));
    json_t *ho = json_pack(
        "{s:s,s:s,s:s,s:s,s:b,s:{s:b,s:b,s:b,s:b,s:o,s:I},s:{s:I,s:I,s:I,s:I,s:I},"
        "s:o,s:b,s:s}",
        "light", r->light, "camera", r->camera, "stage", r->stage, "trigger", r->trigger,
        "simulated", r->simulated, "light_status", "ready", r->light_st.ready, "over_temp",
        r->light_st.over_temp, "over_current", r->light_st.over_current, "interlock_open",
        r->light_st.interlock_open, "temperature_c", http_jnum(r->light_st.temperature_c), "seq",
        (json_int_t)r->light_st.seq, "camera_counters", "frames", (json_int_t)r->cam.frames,
        "missing_packets", (json_int_t)r->cam.missing_packets, "underruns",
        (json_int_t)r->cam.underruns, "timeouts", (json_int_t)r->cam.timeouts, "reconnects",
        (json_int_t)r->cam.reconnects, "stage_deg", http_jnum(r->stage_deg), "interlock_open",
        r->interlock_open, "last_error", r->last_error);
    /* camera by camera: which one drops packets */
    if (ho) json_object_set_new(ho, "cameras", per);
    else json_decref(per);
    json_object_set_new(o, "health", ho);
    json_object_set_new(o, "health_live", json_boolean(s.running));
  } else {
    json_object_set_new(o, "health", json_null());
  }
  return http_send_json(h, c, 200, o);
}

/* Prometheus text format: every metric gets its HELP and TYPE lines */
static void mhead(FILE *f, const char *name, const char *type, const char *help)
{
  fprintf(f, "# HELP %s %s\n# TYPE %s %s\n", name, help, name, type);
}

/* a metric of one sample: its head, then "NAME[LABELS] VALUE" (fmt, one value) */
static void metric(FILE *f, const char *name, const char *type, const char *help,
                   const char *labels, const char *fmt, ...) __attribute__((format(printf, 6, 7)));
static void metric(FILE *f, const char *name, const char *type, const char *help,
                   const char *labels, const char *fmt, ...)
{
  mhead(f, name, type, help);
  fprintf(f, "%s%s ", name, labels ? labels : "");
  va_list ap;
  va_start(ap, fmt);
  vfprintf(f, fmt, ap);
  va_end(ap);
  fputc('\n', f);
}

enum MHD_Result http_route_metrics(btfd_http_t *h, struct MHD_Connection *c,
                                   const http_call_t *k)
{
  btfd_queue_snap_t s;
  btfd_queue_snapshot(h->q, &s);
  long counts[7], frames = 0;
  btf_error_t err = {0};
  int rc = btfd_store_counts(h->store, counts, &frames, &err);
  if (rc) return http_send_btf_error(h, c, rc, &err); /* a scrape must see the store fail */
  char *buf = NULL;
  size_t len = 0;
  FILE *f = open_memstream(&buf, &len);
  if (!f) return http_send_error(h, c, 503, "unavailable", "out of memory");
  mhead(f, "btfd_build_info", "gauge", "Always 1; the labels name this btfd.");
  fprintf(f, "btfd_build_info{version=\"%s\"} 1\n", BTF_VERSION);
  metric(f, "btfd_uptime_seconds", "gauge", "Seconds since btfd started.", NULL, "%.3f",
         btf_now_s() - h->t0);
  metric(f, "btfd_dome_may_be_lit", "gauge",
         "1 while an LEDs-off is unconfirmed (btfd retries it).", NULL, "%d", s.dome_lit);
  metric(f, "btfd_dome_off_tries_total", "counter",
         "LEDs-off retries sent while the dome may be lit.", NULL, "%ld", s.dome_off_tries);
  mhead(f, "btfd_scans", "gauge", "Scans in the store by state.");
  for (int i = 0; i < 7; i++)
    fprintf(f, "btfd_scans{state=\"%s\"} %ld\n", btfd_state_name(i), counts[i]);
  metric(f, "btfd_frames_stored", "gauge", "Merged camera frames recorded in the store.", NULL,
         "%ld", frames);
  metric(f, "btfd_steps_recorded_total", "counter", "Steps recorded since start.", NULL, "%ld",
         s.frames_recorded);
  metric(f, "btfd_scans_started_total", "counter", "Scans the dispatcher started since start.",
         NULL, "%ld", s.scans_run);
  metric(f, "btfd_scans_failed_total", "counter", "Scans that failed since start.", NULL, "%ld",
         s.scans_failed);
  mhead(f, "btfd_http_requests_total", "counter", "Answered requests by status class.");
  fprintf(f, "btfd_http_requests_total{class=\"2xx\"} %ld\n"
             "btfd_http_requests_total{class=\"3xx\"} %ld\n"
             "btfd_http_requests_total{class=\"4xx\"} %ld\n"
             "btfd_http_requests_total{class=\"5xx\"} %ld\n",
          atomic_load(&h->req_2xx), atomic_load(&h->req_3xx), atomic_load(&h->req_4xx),
          atomic_load(&h->req_5xx));
  mhead(f, "btfd_http_connections_shut_total", "counter",
        "Connections the guard shut before their headers came: past header_timeout_s, or "
        "the oldest waiting under pressure.");
  fprintf(f, "btfd_http_connections_shut_total{reason=\"header_timeout\"} %ld\n"
             "btfd_http_connections_shut_total{reason=\"pressure\"} %ld\n",
          atomic_load(&h->shut_deadline), atomic_load(&h->shut_pressure));
  pthread_mutex_lock(&h->ev_mu);
  int ns = h->n_streams;
  pthread_mutex_unlock(&h->ev_mu);
  metric(f, "btfd_event_streams", "gauge", "Open event streams (GET .../events).", NULL, "%d", ns);
  metric(f, "btfd_scan_running", "gauge", "1 while a scan holds the rig.", NULL, "%d", s.running);
  if (s.running) {
    /* the running scan's figures; its id is the label, so a series never
     * carries two scans' numbers */
    const btfd_scan_status_t *t = &s.st;
    char l[80];
    snprintf(l, sizeof l, "{scan=\"%.40s\"}", s.id);
    metric(f, "btfd_scan_steps_done", "gauge", "Steps recorded of the running scan.", l, "%d",
           t->steps_done);
    metric(f, "btfd_scan_steps_total", "gauge", "Steps of the running scan's schedule.", l, "%d",
           t->steps_total);
    metric(f, "btfd_scan_rig_elapsed_seconds", "gauge", "Rig time the running scan has taken.", l,
           "%.3f", t->rig_elapsed_s);
    metric(f, "btfd_scan_rig_remaining_seconds", "gauge",
           "Rig time the running scan's schedule predicts is left.", l, "%.3f", t->rig_remaining_s);
    metric(f, "btfd_scan_solver_queue_depth", "gauge", "Frames waiting for the solver.", l, "%d",
           t->queue_depth);
    metric(f, "btfd_scan_solver_queue_high", "gauge", "The solver queue's high-water mark.", l,
           "%d", t->queue_high);
    metric(f, "btfd_scan_solver_queue_overflows", "gauge",
           "Frames the running scan found the solver queue full for.", l, "%ld",
           t->queue_overflows);
    metric(f, "btfd_scan_device_retries", "gauge",
           "Device operations the running scan retried after a timeout.", l, "%ld", t->retries);
    if (isfinite(t->running_err)) {
      metric(f, "btfd_scan_running_error", "gauge",
             "The running scan's last predicted-frame residual.", l, "%.6g", t->running_err);
    }
  }
  if (s.have_rig) {
    const btf_rigdev_health_t *r = &s.rig;
    metric(f, "btfd_rig_camera_frames_total", "counter", "Frames the cameras delivered.", NULL,
           "%ld", r->cam.frames);
    metric(f, "btfd_rig_camera_missing_packets_total", "counter",
           "GigE packets the cameras' streams missed.", NULL, "%ld", r->cam.missing_packets);
    metric(f, "btfd_rig_camera_underruns_total", "counter", "Camera buffer underruns.", NULL, "%ld",
           r->cam.underruns);
    metric(f, "btfd_rig_camera_timeouts_total", "counter", "Camera frames that timed out.", NULL,
           "%ld", r->cam.timeouts);
    metric(f, "btfd_rig_camera_reconnects_total", "counter", "Camera reconnections.", NULL, "%ld",
           r->cam.reconnects);
    /* camera by camera, where the backend counts them (the totals above sum them) */
    static const struct { const char *name, *help; size_t off; } percam[] = {
        {"btfd_rig_camera_frames_by_camera_total", "Frames each camera delivered.",
         offsetof(btf_cam_counts_t, frames)},
        {"btfd_rig_camera_missing_packets_by_camera_total", "GigE packets each camera's stream missed.",
         offsetof(btf_cam_counts_t, missing_packets)},
        {"btfd_rig_camera_timeouts_by_camera_total", "Frames of each camera that timed out.",
         offsetof(btf_cam_counts_t, timeouts)},
        {"btfd_rig_camera_reconnects_by_camera_total", "Reconnections of each camera.",
         offsetof(btf_cam_counts_t, reconnects)}};
    for (size_t m = 0; r->cam.n_per > 0 && m < sizeof percam / sizeof percam[0]; m++) {
      mhead(f, percam[m].name, "counter", percam[m].help);
      for (int i = 0; i < r->cam.n_per; i++)
        fprintf(f, "%s{camera=\"%d\"} %ld\n", percam[m].name, i,
                *(const long *)((const char *)&r->cam.per[i] + percam[m].off));
    }
    metric(f, "btfd_rig_interlock_open", "gauge", "1 while the dome's interlock is open.", NULL,
           "%d", r->interlock_open);
    metric(f, "btfd_rig_simulated", "gauge", "1 when the rig is the simulator.", NULL, "%d",
           r->simulated);
    if (r->have_bus) {
      /* the Modbus bus of the dome and the turntable (docs/hardware.md) */
      const btf_modbus_counters_t *b = &r->bus;
      metric(f, "btfd_rig_bus_requests_total", "counter", "Modbus transactions started.", NULL,
             "%ld", b->requests);
      metric(f, "btfd_rig_bus_timeouts_total", "counter",
             "Modbus transactions with no answer within modbus.timeout_ms.", NULL, "%ld",
             b->timeouts);
      metric(f, "btfd_rig_bus_reconnects_total", "counter", "Modbus links reopened after a drop.",
             NULL, "%ld", b->reconnects);
      metric(f, "btfd_rig_bus_exceptions_total", "counter", "Modbus exception replies.", NULL,
             "%ld", b->exceptions);
      metric(f, "btfd_rig_bus_bad_replies_total", "counter",
             "Modbus replies with a CRC, framing or content error.", NULL, "%ld", b->bad_replies);
      metric(f, "btfd_rig_bus_busy_total", "counter",
             "Modbus busy (6) or acknowledge (5) replies, sent again.", NULL, "%ld", b->busy);
    }
    if (isfinite(r->light_st.temperature_c)) {
      metric(f, "btfd_rig_light_temperature_celsius", "gauge", "The LED dome's temperature.", NULL,
             "%.1f", r->light_st.temperature_c);
    }
  }
  fclose(f);
  return http_send_text(h, c, 200, "text/plain; version=0.0.4", buf, len);
}

static json_t *class_json(btfd_http_t *h, const btfd_class_t *cl, btf_error_t *err, int *rc)
{
  btfd_class_info_t ci;
  *rc = btfd_defaults_class_info(h->cfg, btfd_queue_rig(h->q), cl, &ci, err);
  if (*rc) return NULL;
  char fp[20];
  snprintf(fp, sizeof fp, "%016llx", (unsigned long long)ci.basis_fp);
  json_t *o = json_pack("{s:s,s:s,s:s,s:b,s:i,s:i,s:i,s:b,s:b,s:o}", "name", cl->name, "kind",
                        cl->dir[0] ? "lab" : "built-in", "state", ci.state, "default",
                        !strcmp(cl->name, h->cfg->cls), "train_count", ci.train_count, "rank",
                        ci.rank, "dims", ci.dims, "basis", ci.have_basis, "log_basis",
                        ci.have_log_basis, "basis_fingerprint",
                        ci.have_basis ? json_string(fp) : json_null());
  if (o && cl->dir[0]) json_object_set_new(o, "dir", json_string(cl->dir));
  return o;
}

/* GET /api/v1/classes: the material classes a default scan may name, and
 * the state of each one's defaults (defaults.h). POST registers a lab's
 * class, {"name": N, "dir": "/abs/database"}: 201 with its entry. */
enum MHD_Result http_route_classes(btfd_http_t *h, struct MHD_Connection *c,
                                   const http_call_t *k)
{
  btfd_classes_t *reg = btfd_queue_classes(h->q);
  btf_error_t err = {0};
  int rc = 0;
  const int post = k->post;
  req_t *rq = k->rq;
  if (post) {
    enum MHD_Result ret;
    json_t *j = http_parse_body(h, c, rq, 0, &ret);
    if (!j) return ret;
    static const char *const known[] = {"name", "dir", NULL};
    char um[200];
    if (http_unknown_field(j, known, um, sizeof um)) {
      json_decref(j);
      return http_send_error(h, c, 400, "invalid_argument", "%s", um);
    }
    const char *name = json_string_value(json_object_get(j, "name"));
    const char *dir = json_string_value(json_object_get(j, "dir"));
    if (!name || !dir) {
      json_decref(j);
      return http_send_error(h, c, 400, "invalid_argument", "'name' and 'dir' are required strings");
    }
    rc = btfd_classes_add(reg, name, dir, btfd_queue_rig(h->q), &err);
    btfd_class_t cl;
    if (!rc && !btfd_classes_get(reg, name, &cl))
      rc = btf_error_set(&err, BTF_ESTATE, "class %s vanished", name);
    json_decref(j);
    if (rc) return http_send_btf_error(h, c, rc, &err);
    json_t *o = class_json(h, &cl, &err, &rc);
    return rc ? http_send_btf_error(h, c, rc, &err) : http_send_json(h, c, 201, o);
  }
  json_t *a = json_array();
  btfd_class_t cl;
  for (int i = 0; btfd_classes_at(reg, i, &cl); i++) {
    json_t *o = class_json(h, &cl, &err, &rc);
    /* a lab's directory gone or unreadable spoils its class, not the list */
    if (rc)
      o = json_pack("{s:s,s:s,s:s,s:s,s:s}", "name", cl.name, "kind",
                    cl.dir[0] ? "lab" : "built-in", "state", "unavailable", "error", err.msg,
                    "dir", cl.dir);
    json_array_append_new(a, o);
  }
  /* "auto": no class is the default, the frames choose */
  return http_send_json(h, c, 200, json_pack("{s:o,s:s}", "classes", a, "default", h->cfg->cls));
}
