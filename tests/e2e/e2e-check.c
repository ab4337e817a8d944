/* e2e-check.c — judges a dry run of btfd against the devices' own records
 * (tests/e2e/test-e2e.sh gathers them into one directory).
 *
 * The model. A scan is a sequence of steps (the schedule): move the table to
 * rotation r_k, apply pattern p_k, shoot n_exp exposures on all 11 cameras.
 * Three processes keep independent records of what happened, each stamped
 * with the wall clock (CLOCK_REALTIME) of the one machine:
 *  - btf-emu's log: every pattern applied (and when it had settled), every
 *    move and homing with its target and completion;
 *  - each fake camera's log (arv-fake-gv-camera-0.8 -d device:2): every
 *    GVCP register write, at millisecond resolution (time of day only):
 *    TriggerSoftware (0x30c) and ExposureTimeAbs (0x120, microseconds);
 *  - btfd's spool: per step a frame file whose "frame" attribute holds the
 *    step, rotation, pattern, exposures, rig time and applied_unix_s /
 *    shot_unix_s (when the apply returned, when the accepted shot began).
 * The schedule file and GET /scans/{id} give what was asked for.
 *
 * What is checked, per recorded step k (the daemon's shot_unix_s locates the
 * step's triggers in each camera's log: the first n_exp TriggerSoftware
 * writes at or after it; a failed shot attempt before it is not the step's):
 *  (a) the pattern btf-emu had applied and settled before the step's first
 *      trigger (on any camera) has exactly p_k's LEDs lit, at full drive;
 *      btf-emu lit nothing else and cut nothing (safety-off) between the
 *      step's first and last trigger; btfd's applied_unix_s is not before
 *      btf-emu lit the pattern;
 *  (b) the table's last completed move before the first trigger ended at
 *      rotation r_k's angle (to 0.01 deg, modulo 360), and no move or
 *      homing ran between the step's first and last trigger;
 *  (c) every camera was triggered n_exp times for the step, each time with
 *      ExposureTimeAbs equal to the schedule's exposure (to 1 us, the
 *      register's resolution), and the spool frame's exposures_s, rotation,
 *      pattern and camera count equal the schedule's;
 *  (d) (flow mode) the scan's rig time (GET rig_elapsed_s) and the wall
 *      time from btf-emu's first homing to the last step's last trigger
 *      both match the schedule's predicted_time_s within the given relative
 *      tolerance; (resumed mode: a scan that paused and resumed) the same
 *      checks as flow, except that the rig time has only a lower bound (it
 *      includes the interrupted step, the wall time also the pause) and the
 *      camera frame count may exceed the recorded steps' (a discarded
 *      shot).
 * And for every mode ("no frame lost"): the spool holds exactly the steps
 * the store counts (steps_done, frames_done = 11 x steps_done), as a prefix
 * of the schedule, no step twice, each file's attribute parsed; btfd's
 * camera frame counter covers the recorded steps' exposures (flow: equals
 * them; flow and resumed: no missing packet).
 *
 * Clocks. Camera lines carry HH:MM:SS.mmm of local time; the test runs the
 * cameras with TZ=UTC and passes the run's start (unix seconds) so the day
 * and a midnight wrap are resolved. A camera stamp M stands for [M, M+1 ms):
 * an apply at 12.3456 s and a trigger stamped 12.345 s are in order. The
 * emulator's stamps are unix seconds with microseconds.
 *
 * Usage: e2e-check flow|resumed|recorded DIR [TOLERANCE]
 * DIR holds schedule.json, scan.json, metrics.txt (GET /metrics),
 * frames.jsonl (one frame attribute per line, from exrheader), emu.log,
 * cam00.log .. cam10.log and t0 (the start, unix seconds). Prints one
 * "ok:" or "FAIL:" line per check and the measured figures; exits 1 if any
 * check failed, 2 on unreadable input.
 */
#include <jansson.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define N_CAM 11
#define MAX_LED 198
#define MAX_EXP 16
#define REG_TRIGGER 780   /* 0x30c TriggerSoftware */
#define REG_EXPOSURE 288  /* 0x120 ExposureTimeAbs, us */
#define CAM_RES_S 0.001

static int n_fail;

static void fail(const char *fmt, ...)
{
  va_list ap;
  va_start(ap, fmt);
  fputs("FAIL: ", stdout);
  vprintf(fmt, ap);
  fputc('\n', stdout);
  va_end(ap);
  n_fail++;
}

static void die(const char *fmt, ...)
{
  va_list ap;
  va_start(ap, fmt);
  fputs("e2e-check: ", stderr);
  vfprintf(stderr, fmt, ap);
  fputc('\n', stderr);
  va_end(ap);
  exit(2);
}

/* ---- the schedule and the daemon's records -------------------------------- */

typedef struct step {
  int rot, pat, n_exp;
  double exp_s[MAX_EXP];
} step_t;

typedef struct sched {
  int n_led, n_rot, n_pat, n_steps;
  double *rot_deg;
  unsigned char (*pat)[MAX_LED]; /* lit LEDs per pattern */
  step_t *steps;
  double predicted_s;
} sched_t;

typedef struct frame_rec {
  int have;
  int rot, pat, n_cam, n_exp;
  double exp_s[MAX_EXP];
  double applied_unix_s, shot_unix_s, rig_time_s;
} frame_rec_t;

static json_t *load_json(const char *dir, const char *name)
{
  char p[4096];
  json_error_t je;
  snprintf(p, sizeof p, "%s/%s", dir, name);
  json_t *j = json_load_file(p, 0, &je);
  if (!j) die("%s: line %d: %s", p, je.line, je.text);
  return j;
}

static double jnum(json_t *o, const char *key, const char *what)
{
  json_t *v = json_object_get(o, key);
  if (!json_is_number(v)) die("%s: \"%s\" is missing or not a number", what, key);
  return json_number_value(v);
}

static void load_sched(const char *dir, sched_t *s)
{
  json_t *j = load_json(dir, "schedule.json");
  memset(s, 0, sizeof *s);
  s->n_led = (int)jnum(j, "n_led", "schedule");
  if (s->n_led < 1 || s->n_led > MAX_LED) die("schedule: n_led %d", s->n_led);
  s->predicted_s = jnum(j, "predicted_time_s", "schedule");
  json_t *rd = json_object_get(j, "rotations_deg"), *pa = json_object_get(j, "patterns"),
         *st = json_object_get(j, "steps");
  if (!json_is_array(rd) || !json_is_array(pa) || !json_is_array(st))
    die("schedule: rotations_deg, patterns or steps missing");
  s->n_rot = (int)json_array_size(rd);
  s->n_pat = (int)json_array_size(pa);
  s->n_steps = (int)json_array_size(st);
  s->rot_deg = calloc(s->n_rot, sizeof *s->rot_deg);
  s->pat = calloc(s->n_pat, sizeof *s->pat);
  s->steps = calloc(s->n_steps, sizeof *s->steps);
  if (!s->rot_deg || !s->pat || !s->steps) die("out of memory");
  for (int r = 0; r < s->n_rot; r++) s->rot_deg[r] = json_number_value(json_array_get(rd, r));
  for (int p = 0; p < s->n_pat; p++) {
    json_t *l = json_array_get(pa, p);
    for (size_t i = 0; i < json_array_size(l); i++) {
      int led = (int)json_integer_value(json_array_get(l, i));
      if (led < 0 || led >= s->n_led) die("schedule: pattern %d lists LED %d", p, led);
      s->pat[p][led] = 1;
    }
  }
  for (int k = 0; k < s->n_steps; k++) {
    json_t *o = json_array_get(st, k), *e = json_object_get(o, "exposures_s");
    step_t *x = &s->steps[k];
    x->rot = (int)jnum(o, "rotation", "schedule step");
    x->pat = (int)jnum(o, "pattern", "schedule step");
    x->n_exp = (int)json_array_size(e);
    if (x->rot < 0 || x->rot >= s->n_rot || x->pat < 0 || x->pat >= s->n_pat || x->n_exp < 1 ||
        x->n_exp > MAX_EXP)
      die("schedule: step %d is out of range", k);
    for (int i = 0; i < x->n_exp; i++) x->exp_s[i] = json_number_value(json_array_get(e, i));
  }
  json_decref(j);
}

/* frames.jsonl: one "frame" attribute per spool file. A step that appears
 * twice, or out of the schedule's range, fails the check (the spool names
 * one file per step). */
static frame_rec_t *load_frames(const char *dir, const sched_t *s, int *n_files)
{
  char p[4096], *line = NULL;
  size_t cap = 0;
  snprintf(p, sizeof p, "%s/frames.jsonl", dir);
  FILE *f = fopen(p, "r");
  if (!f) die("%s: cannot open", p);
  frame_rec_t *fr = calloc(s->n_steps, sizeof *fr);
  if (!fr) die("out of memory");
  *n_files = 0;
  while (getline(&line, &cap, f) > 0) {
    if (line[0] == '\n') continue;
    json_error_t je;
    json_t *o = json_loads(line, 0, &je);
    if (!o) {
      fail("spool frame attribute does not parse: %s", je.text);
      continue;
    }
    (*n_files)++;
    int k = (int)jnum(o, "step", "frame");
    if (k < 0 || k >= s->n_steps) {
      fail("spool frame of step %d: the schedule has %d steps", k, s->n_steps);
    } else if (fr[k].have) {
      fail("spool holds step %d twice", k);
    } else {
      frame_rec_t *r = &fr[k];
      r->have = 1;
      r->rot = (int)jnum(o, "rot", "frame");
      r->pat = (int)jnum(o, "pat", "frame");
      r->n_cam = (int)jnum(o, "n_cam", "frame");
      r->rig_time_s = jnum(o, "rig_time_s", "frame");
      r->applied_unix_s = jnum(o, "applied_unix_s", "frame");
      r->shot_unix_s = jnum(o, "shot_unix_s", "frame");
      json_t *e = json_object_get(o, "exposures_s");
      r->n_exp = (int)json_array_size(e);
      for (int i = 0; i < r->n_exp && i < MAX_EXP; i++)
        r->exp_s[i] = json_number_value(json_array_get(e, i));
    }
    json_decref(o);
  }
  free(line);
  fclose(f);
  return fr;
}

/* ---- the fake cameras' logs ------------------------------------------------ */

typedef struct cam_ev {
  double t;            /* start of the millisecond, unix seconds */
  int is_trigger;
  double exposure_us;  /* value of ExposureTimeAbs at the event */
} cam_ev_t;

typedef struct cam_log {
  cam_ev_t *ev;        /* triggers only, in log order */
  int n, cap;
} cam_log_t;

static double day0_s, t0_s;

/* "[HH:MM:SS.mmm] ... Write register command R -> V" */
static int parse_cam_line(const char *l, double *t, long *reg, long *val)
{
  int hh, mm, ss, ms;
  if (sscanf(l, "[%2d:%2d:%2d.%3d]", &hh, &mm, &ss, &ms) != 4) return 0;
  const char *w = strstr(l, "Write register command ");
  if (!w || sscanf(w, "Write register command %ld -> %ld", reg, val) != 2) return 0;
  double tod = hh * 3600.0 + mm * 60.0 + ss + ms * 1e-3;
  *t = day0_s + tod;
  if (*t < t0_s - 3600) *t += 86400; /* the run crossed midnight */
  return 1;
}

static void load_cam(const char *dir, int c, cam_log_t *cl)
{
  char p[4096], *line = NULL;
  size_t cap = 0;
  snprintf(p, sizeof p, "%s/cam%02d.log", dir, c);
  FILE *f = fopen(p, "r");
  if (!f) die("%s: cannot open", p);
  memset(cl, 0, sizeof *cl);
  double exp_us = NAN;
  while (getline(&line, &cap, f) > 0) {
    double t;
    long reg, val;
    if (!parse_cam_line(line, &t, &reg, &val)) continue;
    if (reg == REG_EXPOSURE) exp_us = (double)val;
    if (reg != REG_TRIGGER || val != 1) continue;
    if (cl->n == cl->cap) {
      cl->cap = cl->cap ? 2 * cl->cap : 256;
      cl->ev = realloc(cl->ev, cl->cap * sizeof *cl->ev);
      if (!cl->ev) die("out of memory");
    }
    cl->ev[cl->n++] = (cam_ev_t){t, 1, exp_us};
  }
  free(line);
  fclose(f);
}

/* ---- btf-emu's log ---------------------------------------------------------- */

enum { EMU_APPLY = 1, EMU_MOVE_START, EMU_MOVE_DONE, EMU_HOME_START, EMU_HOME_DONE };

typedef struct emu_ev {
  double t;            /* unix seconds */
  int kind;
  double settled_t;    /* EMU_APPLY: when the LEDs had settled (>= t; INFINITY: never) */
  unsigned seq;        /* EMU_APPLY: btf-emu's sequence number (0 for safety-off) */
  double angle_deg;    /* moves: the target / where it ended */
  unsigned char lit[MAX_LED];
  int n_lit;
  int safety;          /* EMU_APPLY by the controller itself: LEDs cut */
} emu_ev_t;

typedef struct emu_log {
  emu_ev_t *ev;
  int n, cap;
} emu_log_t;

/* "SECONDS.MICROS EVENT key=value ..." (btf-emu's --log; angles in axis
 * millidegrees). An apply line is written when the pattern is latched
 * (lit, after led_switch_s), a "settled seq=S" line led_settle_s later: that
 * is the apply's settled time. An apply with no settled line (a fault cut
 * it while it settled) never settled: a trigger under it fails (a).
 * safety-off (the controller cut the LEDs) counts as an apply of
 * nothing; stop leaves the table idle where it stopped; stage-fault leaves
 * it nowhere. Lit LEDs of an apply must be at full drive (65535): btfd
 * drives a pattern's LEDs at 1. */
static void load_emu(const char *dir, emu_log_t *el)
{
  char p[4096], *line = NULL;
  size_t cap = 0;
  snprintf(p, sizeof p, "%s/emu.log", dir);
  FILE *f = fopen(p, "r");
  if (!f) die("%s: cannot open", p);
  memset(el, 0, sizeof *el);
  int bad_level = 0;
  while (getline(&line, &cap, f) > 0) {
    double t;
    char ev[32];
    int off = 0;
    if (sscanf(line, "%lf %31s %n", &t, ev, &off) < 2) continue;
    const char *rest = line + off;
    emu_ev_t x;
    memset(&x, 0, sizeof x);
    x.t = t;
    x.settled_t = t;
    double mdeg = 0;
    if (!strcmp(ev, "settled")) {
      unsigned sq;
      const char *q = strstr(rest, "seq=");
      if (!q || sscanf(q, "seq=%u", &sq) != 1) die("%s: no seq= in: %s", p, line);
      for (int e = el->n - 1; e >= 0; e--)
        if (el->ev[e].kind == EMU_APPLY && !el->ev[e].safety) {
          if (el->ev[e].seq == sq) el->ev[e].settled_t = t;
          break; /* only the latest apply can settle */
        }
      continue;
    }
    if (!strcmp(ev, "apply")) {
      x.kind = EMU_APPLY;
      x.settled_t = INFINITY;
      const char *q = strstr(rest, "seq=");
      if (!q || sscanf(q, "seq=%u", &x.seq) != 1) die("%s: apply without seq=: %s", p, line);
      const char *l = strstr(rest, "leds=");
      if (!l) die("%s: apply without leds=: %s", p, line);
      l += 5;
      while (*l && *l != '-' && *l != '\n' && *l != ' ') {
        int led, n = 0;
        unsigned level;
        if (sscanf(l, "%d:%u%n", &led, &level, &n) != 2 || led < 0 || led >= MAX_LED)
          die("%s: cannot read the LED list: %s", p, line);
        x.lit[led] = 1;
        x.n_lit++;
        if (level != 65535 && !bad_level++)
          fail("btf-emu lit LED %d at level %u, btfd drives a pattern at 65535", led, level);
        l += n;
        if (*l == ',') l++;
      }
    } else if (!strcmp(ev, "safety-off")) {
      x.kind = EMU_APPLY;
      x.safety = 1;
    } else if (!strcmp(ev, "move")) {
      x.kind = EMU_MOVE_START;
    } else if (!strcmp(ev, "home")) {
      x.kind = EMU_HOME_START;
    } else if (!strcmp(ev, "stage-fault")) {
      x.kind = EMU_MOVE_START;
    } else if (!strcmp(ev, "move-done") || !strcmp(ev, "stop") || !strcmp(ev, "home-done")) {
      x.kind = !strcmp(ev, "home-done") ? EMU_HOME_DONE : EMU_MOVE_DONE;
      const char *a = strstr(rest, "at=");
      if (!a || sscanf(a, "at=%lf", &mdeg) != 1) die("%s: no at= in: %s", p, line);
      x.angle_deg = mdeg / 1000.0;
    } else {
      continue;
    }
    if (el->n == el->cap) {
      el->cap = el->cap ? 2 * el->cap : 256;
      el->ev = realloc(el->ev, el->cap * sizeof *el->ev);
      if (!el->ev) die("out of memory");
    }
    el->ev[el->n++] = x;
  }
  free(line);
  fclose(f);
}

/* ---- the checks --------------------------------------------------------------- */

static double mod360(double a)
{
  a = fmod(a, 360.0);
  return a < 0 ? a + 360.0 : a;
}

static double angle_diff(double a, double b)
{
  double d = fabs(mod360(a) - mod360(b));
  return d > 180 ? 360 - d : d;
}

int main(int argc, char **argv)
{
  if (argc < 3 ||
      (strcmp(argv[1], "flow") && strcmp(argv[1], "resumed") && strcmp(argv[1], "recorded")))
    die("usage: e2e-check flow|resumed|recorded DIR [TOLERANCE]");
  const int resumed = !strcmp(argv[1], "resumed");
  const int flow = resumed || !strcmp(argv[1], "flow");
  const char *dir = argv[2];
  const double tol = argc > 3 ? atof(argv[3]) : 0.25;
  {
    char p[4096];
    snprintf(p, sizeof p, "%s/t0", dir);
    FILE *f = fopen(p, "r");
    if (!f || fscanf(f, "%lf", &t0_s) != 1) die("%s: no start time", p);
    fclose(f);
    day0_s = floor(t0_s / 86400) * 86400;
  }
  sched_t s;
  load_sched(dir, &s);
  int n_files = 0;
  frame_rec_t *fr = load_frames(dir, &s, &n_files);
  json_t *scan = load_json(dir, "scan.json");
  const int steps_done = (int)jnum(scan, "steps_done", "scan");
  const long frames_done = (long)jnum(scan, "frames_done", "scan");
  const char *state = json_string_value(json_object_get(scan, "state"));
  cam_log_t cams[N_CAM];
  for (int c = 0; c < N_CAM; c++) load_cam(dir, c, &cams[c]);
  emu_log_t emu = {0};
  load_emu(dir, &emu);

  /* No frame lost: the spool and the store agree, step by step. The
   * executor walks the schedule in order, so the recorded steps are a
   * prefix. */
  int n_have = 0, prefix = 1;
  for (int k = 0; k < s.n_steps; k++) {
    if (fr[k].have) {
      n_have++;
      if (!prefix) fail("step %d is spooled after a step that is missing", k);
    } else {
      prefix = 0;
    }
  }
  if (n_have == steps_done && frames_done == (long)N_CAM * steps_done && n_files == n_have)
    printf("ok: the spool holds steps 0..%d, the store counts %d steps and %ld frames\n",
           steps_done - 1, steps_done, frames_done);
  else
    fail("the spool holds %d steps (%d files), the store counts %d steps and %ld frames", n_have,
         n_files, steps_done, frames_done);

  int bad_a = 0, bad_b = 0, bad_c = 0, bad_meta = 0, n_checked = 0;
  int next_ev[N_CAM] = {0};
  double first_home = NAN, last_trigger = NAN, apply_rt_sum = 0;
  int apply_rt_n = 0;
  for (int e = 0; e < emu.n; e++)
    if (emu.ev[e].kind == EMU_HOME_START) {
      first_home = emu.ev[e].t;
      break;
    }
  for (int k = 0; k < s.n_steps; k++) {
    if (!fr[k].have) continue;
    const step_t *st = &s.steps[k];
    const frame_rec_t *r = &fr[k];
    n_checked++;
    /* (c) the spool's record of the step */
    int meta_ok = r->rot == st->rot && r->pat == st->pat && r->n_cam == N_CAM &&
                  r->n_exp == st->n_exp;
    for (int i = 0; meta_ok && i < st->n_exp; i++)
      meta_ok = r->exp_s[i] == st->exp_s[i];
    if (!meta_ok) {
      if (!bad_meta++)
        fail("step %d: spool frame is rot %d pat %d, %d cameras, %d exposures; the schedule "
             "says rot %d pat %d, %d cameras, %d exposures",
             k, r->rot, r->pat, r->n_cam, r->n_exp, st->rot, st->pat, N_CAM, st->n_exp);
    }
    /* the step's triggers on each camera */
    double t_first = INFINITY, t_last = -INFINITY;
    int cams_ok = 1;
    for (int c = 0; c < N_CAM; c++) {
      cam_log_t *cl = &cams[c];
      int i = next_ev[c];
      while (i < cl->n && cl->ev[i].t + CAM_RES_S <= r->shot_unix_s) i++;
      if (i + st->n_exp > cl->n) {
        if (!bad_c++)
          fail("step %d: camera %d logged %d triggers after the shot began, the step needs %d",
               k, c, cl->n - i, st->n_exp);
        cams_ok = 0;
        next_ev[c] = cl->n;
        continue;
      }
      for (int e = 0; e < st->n_exp; e++) {
        const cam_ev_t *ev = &cl->ev[i + e];
        double want_us = st->exp_s[e] * 1e6;
        if (!(fabs(ev->exposure_us - want_us) <= 1.0)) {
          if (!bad_c++)
            fail("step %d exposure %d: camera %d was triggered with ExposureTimeAbs %.0f us, "
                 "the schedule says %.1f us",
                 k, e, c, ev->exposure_us, want_us);
          cams_ok = 0;
        }
        if (ev->t < t_first) t_first = ev->t;
        if (ev->t > t_last) t_last = ev->t;
      }
      next_ev[c] = i + st->n_exp;
    }
    if (!cams_ok) continue;
    if (!(last_trigger >= t_last)) last_trigger = t_last;
    /* (a) the pattern btf-emu showed when the step's triggers came */
    const emu_ev_t *ap = NULL, *mv = NULL, *between = NULL;
    int moved_between = 0;
    for (int e = 0; e < emu.n; e++) {
      const emu_ev_t *ev = &emu.ev[e];
      if (ev->t < t_first + CAM_RES_S) {
        if (ev->kind == EMU_APPLY) ap = ev;
        if (ev->kind == EMU_MOVE_DONE || ev->kind == EMU_HOME_DONE) mv = ev;
        if (ev->kind == EMU_MOVE_START || ev->kind == EMU_HOME_START) mv = NULL;
      } else if (ev->t < t_last) {
        if (ev->kind == EMU_APPLY && !between) between = ev;
        if (ev->kind != EMU_APPLY) moved_between = 1;
      }
    }
    if (!ap) {
      if (!bad_a++) fail("step %d: btf-emu applied no pattern before the step's triggers", k);
    } else {
      int same = 1;
      for (int l = 0; l < s.n_led; l++) same &= !!ap->lit[l] == !!s.pat[st->pat][l];
      if (!same) {
        if (!bad_a++)
          fail("step %d: at its first trigger (%.3f) btf-emu showed a pattern of %d LEDs, "
               "not pattern %d",
               k, t_first, ap->n_lit, st->pat);
      } else if (!(ap->settled_t < t_first + CAM_RES_S)) {
        if (!bad_a++)
          fail("step %d: triggered at %.3f, before the pattern settled (%.4f)", k, t_first,
               ap->settled_t);
      } else if (between) {
        const char *what =
            between->safety ? "the dome cut the LEDs (safety-off)" : "another pattern was lit";
        if (!bad_a++)
          fail("step %d: %s at %.4f, between the step's first trigger (%.3f) and its last "
               "(%.3f): its frames are not all of pattern %d",
               k, what, between->t, t_first, t_last, st->pat);
      } else if (!(r->applied_unix_s >= ap->t)) {
        if (!bad_a++)
          fail("step %d: btfd recorded the apply at %.4f, before btf-emu applied it (%.4f)", k,
               r->applied_unix_s, ap->t);
      } else {
        apply_rt_sum += r->applied_unix_s - ap->t;
        apply_rt_n++;
      }
    }
    /* (b) where the table stood */
    double want = s.rot_deg[st->rot];
    if (!mv) {
      if (!bad_b++) fail("step %d: the table was moving (or never moved) at the first trigger", k);
    } else if (angle_diff(mv->angle_deg, want) > 0.01) {
      if (!bad_b++)
        fail("step %d: the table stood at %.3f deg, rotation %d is %.3f deg", k, mv->angle_deg,
             st->rot, want);
    } else if (moved_between) {
      if (!bad_b++) fail("step %d: the table moved during the step's triggers", k);
    }
  }
  if (n_checked == 0) fail("no recorded step to check");
  if (!bad_meta)
    printf("ok: %d spooled steps have the schedule's rotation, pattern, 11 cameras and "
           "exposures\n",
           n_checked);
  if (!bad_c)
    printf("ok: every camera was triggered for every exposure of the %d steps, each with the "
           "schedule's ExposureTimeAbs\n",
           n_checked);
  if (!bad_a)
    printf("ok: every step's pattern was applied and settled in btf-emu before its first "
           "trigger, none between its triggers (btfd saw the apply %.2f ms after btf-emu, "
           "mean)\n",
           apply_rt_n ? 1e3 * apply_rt_sum / apply_rt_n : NAN);
  if (!bad_b)
    printf("ok: the table stood still at every step's rotation angle while it was triggered\n");

  /* The camera counters btfd exports (/metrics): frames, missing packets,
   * underruns. A clean run on loopback loses no packet. Underruns are only
   * printed: Aravis counted a few (4 to 14) in some runs here, paused or
   * not, while every frame of the scan arrived (the frame count is exact),
   * so they are frames nobody asked for, not lost ones. */
  {
    long m_frames = -1, m_missing = -1, m_under = -1, want = 0;
    char p[4096], line[512];
    snprintf(p, sizeof p, "%s/metrics.txt", dir);
    FILE *f = fopen(p, "r");
    if (!f) die("%s: cannot open", p);
    while (fgets(line, sizeof line, f)) {
      sscanf(line, "btfd_rig_camera_frames_total %ld", &m_frames);
      sscanf(line, "btfd_rig_camera_missing_packets_total %ld", &m_missing);
      sscanf(line, "btfd_rig_camera_underruns_total %ld", &m_under);
    }
    fclose(f);
    for (int k = 0; k < s.n_steps; k++)
      if (fr[k].have) want += (long)N_CAM * s.steps[k].n_exp;
    printf("camera counters: %ld frames, %ld missing packets, %ld underruns\n", m_frames,
           m_missing, m_under);
    /* a fault run may have taken frames of a step it then lost, a resumed
     * one a shot it discarded: at least */
    const int exact = flow && !resumed;
    if (exact ? m_frames != want : m_frames < want)
      fail("btfd counted %ld camera frames, the recorded steps need %s%ld", m_frames,
           exact ? "" : "at least ", want);
    else if (flow && m_missing != 0)
      fail("%ld missing packets on loopback", m_missing);
    else
      printf("ok: btfd's camera counters agree with the recorded steps (%ld frames)\n", want);
  }

  if (flow) {
    if (!state || strcmp(state, "completed"))
      fail("scan state %s, expected completed", state ? state : "(none)");
    if (steps_done != s.n_steps) fail("%d of %d steps done", steps_done, s.n_steps);
    const double rig = jnum(scan, "rig_elapsed_s", "scan");
    const double wall = last_trigger - first_home;
    const double rr = rig / s.predicted_s, wr = wall / s.predicted_s;
    printf("rig time: planned %.3f s, btfd's rig_elapsed_s %.3f s (%.3f x), btf-emu homing "
           "to the last trigger %.3f s (%.3f x)\n",
           s.predicted_s, rig, rr, wall, wr);
    if (resumed) {
      /* The wall time includes the pause, and btfd's rig time the redone
       * step (the interrupted apply or shot, the LEDs off), which the plan
       * does not know about: only a lower bound holds. */
      if (rr >= 1 - tol)
        printf("ok: rig time not below the plan by more than %.0f%% (a resumed scan also "
               "spends rig time on the interrupted step)\n",
               100 * tol);
      else
        fail("rig time %.0f%% below the plan", 100 * (1 - rr));
    } else if (fabs(rr - 1) <= tol && fabs(wr - 1) <= tol) {
      printf("ok: rig time within %.0f%% of the plan\n", 100 * tol);
    } else {
      fail("rig time off the plan by more than %.0f%%", 100 * tol);
    }
  }
  /* everything freed, so LeakSanitizer's pass (scripts/test) reads clean */
  json_decref(scan);
  free(fr);
  for (int c = 0; c < N_CAM; c++) free(cams[c].ev);
  free(emu.ev);
  free(s.rot_deg), free(s.pat), free(s.steps);
  return n_fail ? 1 : 0;
}
