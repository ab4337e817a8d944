/* btf-emu — a Modbus server that plays the rig's LED dome and turntable
 * (DESIGN §4), over TCP and/or one RTU line, with the rig spec's timing,
 * selectable faults and an event log; the peer that drivers/rig-modbus.c
 * is tested and benchmarked against. `btf-emu --help` lists the options.
 *
 * Model. One process holds one dome and one turntable; every request,
 * whichever transport brought it, acts on that state. Requests are
 * dispatched by unit id (--light-unit, default 1: the dome; --stage-unit,
 * default 2: the turntable). Over TCP, libmodbus's modbus_receive does not
 * filter on the unit, so each request is answered through the mapping of
 * its unit byte (an unknown unit: exception 0x0B, gateway target failed).
 * Over RTU, libmodbus 3.1.6's receive drops frames for other units and then
 * expects the other slave's reply to follow, swallowing the next frame as a
 * "confirmation to ignore": two units cannot share one RTU context's
 * receive. So RTU frames are read here (length from the function code as
 * libmodbus computes it, CRC-16 checked; a bad CRC or a partial frame is
 * dropped without a reply, as on a real line) and answered with
 * modbus_reply on the RTU context; frames for other units are ignored.
 *
 * Registers. Dome: coils 0..n-1 and holding 0..n-1 (levels) are staged
 * storage; holding 1000 := 1 applies: the staged coils and levels are
 * copied at that moment, and after led_switch_s x time_scale the copy is
 * latched: lit, the sequence number (input 1001) increments and the
 * pattern is logged ("apply"); the LEDs then settle for led_settle_s x
 * time_scale more, logged "settled" at the end. Holding 1000 reads 1 while
 * an apply is pending (before its latch). Input 1002: bit 0 ready (no
 * apply pending, the latched pattern settled, no fault), 1
 * over-temperature, 2 over-current, 3 interlock open; input 1003: the
 * temperature in 0.1 degC (25 degC plus 20 degC x the lit fraction of full
 * drive; 85 degC while over-temperature). With a fault bit set the
 * controller has cut the LEDs: an apply whose pattern has any coil on is
 * refused (logged, sequence unchanged), an all-off apply goes through; a
 * fault during the settle cuts the settling pattern (no "settled"). An
 * apply while the previous pattern settles is accepted (the settle starts
 * again at its latch); only one before its latch is busy. Input 1002 bit 4
 * is the latched fault: set whenever a fault bit sets, held after the fault
 * clears, and cleared by the next apply that goes through (unless a fault
 * still holds), so a door opened and shut within one shot is still seen.
 * The watchdog (docs/hardware.md): holding 1001 is its timeout in ms (0,
 * the default: off; above 60000 exception 3), and any write to holding
 * 1001 or 1002 (the heartbeat) feeds it. When more than that time passes
 * without one, the controller cuts the LEDs itself, drops a pending apply
 * and sets input 1002 bits 4 and 5 (logged "watchdog-off"), held until
 * the next apply goes through; the timeout counts in wall time, whatever
 * --time-scale says.
 * Turntable: the axis is continuous, in millidegrees (signed 32-bit, high
 * word first in input 0..1); command 1 moves to the absolute target in
 * holding 0..1 along the trapezoid of the rig's turntable speed and
 * acceleration, then settles (rot_settle_s; state stays 1 until settled);
 * 2 homes (home_s, then the axis is 0; allowed from fault and clears it);
 * 3 stops at once where the table is. A move while homing is exception 6
 * (busy), while in fault exception 4. Every LED time and move time is the
 * rig time times --time-scale (0: at once, before the reply goes out).
 *
 * Bad requests never crash it: an unsupported function is exception 1, an
 * address outside the map (the holes 198..999, LEDs past n, a table
 * address past 2) exception 2, a bad count or value (apply value not 1,
 * command not 1..3, a coil value not 0/0xFF00, byte counts that disagree)
 * exception 3, an apply while one is pending exception 6. A TCP client
 * whose stream stops parsing is disconnected; others carry on.
 *
 * Log (--log FILE, default stderr): one line per event, flushed per line,
 * "SECONDS.MICROS EVENT key=value ..." with CLOCK_REALTIME. Events: start,
 * connect, disconnect, apply (seq=S n=K leds=I:LEVEL,... or leds=-; at
 * the latch), settled (seq=S; the settle's end), refuse (apply=N
 * reason=R), safety-off (reason=R), watchdog (timeout_ms=T), watchdog-off
 * (silent_ms=S timeout_ms=T lit=0|1), interlock
 * (open|closed), overtemp (on temp=T|off), overcurrent (on|off), mute,
 * unmute, move (from=P to=T slow=F), move-done (at=P), home (from=P),
 * home-done (at=0), stop (at=P), stage-fault (at=P|off), mark (TEXT),
 * exit. Angles in millidegrees of the axis.
 *
 * Faults. Counted from 1: requests (every request received on any unit),
 * applies (every write of 1 to holding 1000, off patterns included), moves
 * (command 1). --mute-at-request N / --mute-at-apply N: that request and
 * all later ones get no reply (until unmuted; nothing they ask is done);
 * --interlock-at-apply N, --overtemp-at-apply N, --overcurrent-at-apply N:
 * the fault starts as that apply arrives (so it is refused);
 * --slow-move-at N: that move takes --slow-factor times its time;
 * --stage-fault-at-move N: that move stops half way in state 3;
 * --busy-at-request N: that request and the --busy-count K - 1 after it
 * (default 3) are answered with exception --busy-code (6, busy, or 5,
 * acknowledge: both temporary) and not carried out;
 * --axis wrapped: the table reports its position in [0, 360000) and takes
 * targets only there (others are exception 3), moving the shorter way
 * round (180 deg forward); the default, unwrapped, is the continuous axis
 * above.
 * --lose-reply-at-apply N: apply N is carried out (latched as any) but its
 * reply is never sent, a reply lost on the line. At run
 * time: SIGUSR1 toggles the interlock, SIGUSR2 toggles answering, and
 * lines written to the --control FIFO (created if missing, see --help)
 * set any of them. SIGTERM or SIGINT: a clean exit (log "exit").
 */
#include "config/config.h"
#include "core/core.h"
#include "model/model.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <math.h>
#include <modbus.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#define EMU_MAX_LED 198
#define EMU_MAX_CLIENTS 32
#define EMU_REG_APPLY 1000
#define EMU_REG_WD_MS 1001   /* the watchdog's timeout, ms (0: off) */
#define EMU_REG_WD_BEAT 1002 /* heartbeat: any write feeds the watchdog */
#define EMU_TEMP_BASE_C 25.0
#define EMU_TEMP_HOT_C 85.0
#define ST_READY 0x1
#define ST_OVERTEMP 0x2
#define ST_OVERCURRENT 0x4
#define ST_INTERLOCK 0x8
#define ST_LATCHED 0x10
#define ST_WATCHDOG 0x20

enum { T_IDLE = 0, T_MOVING = 1, T_HOMING = 2, T_FAULT = 3 };

typedef struct emu {
  /* settings */
  int n_led, light_unit, stage_unit;
  double k;                    /* wall seconds per rig second */
  btf_timing_t tim;
  FILE *log;
  long mute_at_req, mute_at_apply, ilk_at_apply, hot_at_apply, amp_at_apply, slow_at_move,
      fault_at_move;
  long busy_at_req, busy_count, lose_at_apply;
  int fault_seen;              /* the latched fault bit (input 1002 bit 4) */
  int wd_ms;                   /* holding 1001: the watchdog's timeout (0: off) */
  double wd_last;              /* wall time of the last heartbeat (or of arming it) */
  int wd_tripped;              /* input 1002 bit 5: the watchdog cut the LEDs */
  int no_watchdog;             /* --no-watchdog: 1001..1002 outside the map */
  int wrapped;                 /* --axis wrapped */
  int busy_code;
  double slow_factor;
  /* counters */
  long n_req, n_apply, n_move;
  /* faults now */
  int muted, interlock, overtemp, overcurrent;
  /* dome */
  modbus_mapping_t *dome;      /* coils 0..n-1, holding 0..1000, input 1001..1003 (at 0..2) */
  int pending;
  double apply_done;           /* wall time the pending apply latches */
  int settling;
  double settle_done;          /* wall time the latched pattern has settled */
  uint8_t snap_coil[EMU_MAX_LED];
  uint16_t snap_level[EMU_MAX_LED];
  uint8_t lit_coil[EMU_MAX_LED];
  uint16_t lit_level[EMU_MAX_LED];
  uint16_t seq;
  /* turntable */
  modbus_mapping_t *table;     /* holding 0..2, input 0..2 */
  int tstate;
  double pos_mdeg;             /* when idle or fault; else from the plan */
  double p0, p1, t0, t_motion, t_end, t_fault; /* plan: wall times; t_fault < 0: none */
  double slow;
} emu_t;

static volatile sig_atomic_t sig_quit, sig_usr1, sig_usr2;
static int sig_pipe[2] = {-1, -1};

static void on_signal(int s)
{
  int e = errno;
  if (s == SIGUSR1) sig_usr1++;
  else if (s == SIGUSR2) sig_usr2++;
  else sig_quit = 1;
  if (sig_pipe[1] >= 0) {
    ssize_t w = write(sig_pipe[1], "x", 1);
    (void)w;
  }
  errno = e;
}

static double now_wall(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void logf_(emu_t *e, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void logf_(emu_t *e, const char *fmt, ...)
{
  struct timespec ts;
  clock_gettime(CLOCK_REALTIME, &ts);
  fprintf(e->log, "%lld.%06ld ", (long long)ts.tv_sec, ts.tv_nsec / 1000);
  va_list ap;
  va_start(ap, fmt);
  vfprintf(e->log, fmt, ap);
  va_end(ap);
  fputc('\n', e->log);
  fflush(e->log);
}

/* ---- dome ------------------------------------------------------------------ */

static int faults(const emu_t *e) { return e->interlock || e->overtemp || e->overcurrent; }

static const char *fault_name(const emu_t *e)
{
  return e->interlock ? "interlock" : e->overtemp ? "overtemp" : "overcurrent";
}

static void log_pattern(emu_t *e)
{
  char buf[EMU_MAX_LED * 12 + 8];
  size_t at = 0;
  int n = 0;
  for (int i = 0; i < e->n_led; i++)
    if (e->lit_coil[i]) {
      at += (size_t)snprintf(buf + at, sizeof buf - at, "%s%d:%u", n ? "," : "", i,
                             e->lit_level[i]);
      n++;
    }
  if (!n) snprintf(buf, sizeof buf, "-");
  logf_(e, "apply seq=%u n=%d leds=%s", e->seq, n, buf);
}

/* The controller cuts the LEDs (a fault bit came on). */
static void safety_cut(emu_t *e)
{
  int lit = 0;
  for (int i = 0; i < e->n_led; i++) lit |= e->lit_coil[i];
  if (e->pending) {
    e->pending = 0;
    logf_(e, "refuse apply=pending reason=%s", fault_name(e));
  }
  e->settling = 0; /* nothing left lit to settle */
  if (lit) {
    memset(e->lit_coil, 0, sizeof e->lit_coil);
    logf_(e, "safety-off reason=%s", fault_name(e));
  }
}

static void set_fault(emu_t *e, int *flag, int on, const char *name)
{
  if (*flag == on) return;
  *flag = on;
  if (flag == &e->interlock)
    logf_(e, "interlock %s", on ? "open" : "closed");
  else if (flag == &e->overtemp && on)
    logf_(e, "overtemp on temp=%.1f", EMU_TEMP_HOT_C);
  else
    logf_(e, "%s %s", name, on ? "on" : "off");
  if (on) {
    e->fault_seen = 1;
    safety_cut(e);
  }
}

static void set_mute(emu_t *e, int on, const char *why)
{
  if (e->muted == on) return;
  e->muted = on;
  logf_(e, "%s%s%s", on ? "mute" : "unmute", why ? " reason=" : "", why ? why : "");
}

/* The latch: the pattern is lit and counted; it settles until
 * settle_done (from the scheduled latch time, so polling late does not
 * stretch the settle). */
static void apply_complete(emu_t *e)
{
  memcpy(e->lit_coil, e->snap_coil, sizeof e->lit_coil);
  memcpy(e->lit_level, e->snap_level, sizeof e->lit_level);
  e->seq++;
  e->pending = 0;
  log_pattern(e);
  e->settling = e->k != 0;
  e->settle_done = e->apply_done + e->tim.led_settle_s * e->k;
  if (!e->settling) logf_(e, "settled seq=%u", e->seq);
}

static void apply_command(emu_t *e, double now)
{
  e->n_apply++;
  if (e->ilk_at_apply == e->n_apply) set_fault(e, &e->interlock, 1, "interlock");
  if (e->hot_at_apply == e->n_apply) set_fault(e, &e->overtemp, 1, "overtemp");
  if (e->amp_at_apply == e->n_apply) set_fault(e, &e->overcurrent, 1, "overcurrent");
  int lit = 0;
  for (int i = 0; i < e->n_led; i++) {
    e->snap_coil[i] = e->dome->tab_bits[i] ? 1 : 0;
    e->snap_level[i] = e->dome->tab_registers[i];
    lit |= e->snap_coil[i];
  }
  if (faults(e) && lit) {
    logf_(e, "refuse apply=%ld reason=%s", e->n_apply, fault_name(e));
    return;
  }
  e->fault_seen = faults(e); /* held until an apply goes through */
  e->wd_tripped = 0;
  e->pending = 1;
  e->settling = 0;
  e->apply_done = now + e->tim.led_switch_s * e->k;
  if (e->k == 0) apply_complete(e);
}

static void dome_inputs(emu_t *e)
{
  uint16_t st = 0;
  if (!e->pending && !e->settling && !faults(e)) st |= ST_READY;
  if (e->overtemp) st |= ST_OVERTEMP;
  if (e->overcurrent) st |= ST_OVERCURRENT;
  if (e->interlock) st |= ST_INTERLOCK;
  if (e->fault_seen) st |= ST_LATCHED;
  if (e->wd_tripped) st |= ST_WATCHDOG;
  double sum = 0;
  for (int i = 0; i < e->n_led; i++)
    if (e->lit_coil[i]) sum += e->lit_level[i];
  double t = e->overtemp ? EMU_TEMP_HOT_C : EMU_TEMP_BASE_C + 20.0 * sum / (e->n_led * 65535.0);
  e->dome->tab_input_registers[0] = e->seq;
  e->dome->tab_input_registers[1] = st;
  e->dome->tab_input_registers[2] = (uint16_t)(int16_t)lrint(t * 10);
  e->dome->tab_registers[EMU_REG_APPLY] = e->pending ? 1 : 0;
  e->dome->tab_registers[EMU_REG_WD_MS] = (uint16_t)e->wd_ms;
}

/* The host fell silent for longer than the watchdog's timeout: the
 * controller cuts the LEDs itself, as for a fault (an apply on its way is
 * dropped), and says so in bits 4 and 5 until the next apply goes through. */
static void watchdog_check(emu_t *e, double now)
{
  if (e->wd_ms <= 0 || e->wd_tripped || now - e->wd_last <= e->wd_ms / 1000.0) return;
  int lit = e->pending;
  for (int i = 0; i < e->n_led; i++) lit |= e->lit_coil[i];
  e->wd_tripped = 1;
  e->fault_seen = 1;
  e->pending = 0;
  e->settling = 0;
  memset(e->lit_coil, 0, sizeof e->lit_coil);
  logf_(e, "watchdog-off silent_ms=%.0f timeout_ms=%d lit=%d", 1e3 * (now - e->wd_last),
        e->wd_ms, lit);
}

/* A write to the watchdog's registers (holding 1001..1002). */
static void watchdog_write(emu_t *e, int addr, uint16_t v, double now)
{
  if (addr == EMU_REG_WD_MS && v != e->wd_ms) {
    e->wd_ms = v;
    logf_(e, "watchdog timeout_ms=%u", v);
  }
  e->wd_last = now;
}

/* ---- turntable ------------------------------------------------------------- */

/* Distance covered after tr rig seconds of a trapezoid over d. */
static double profile(const btf_timing_t *t, double d, double tr)
{
  double v = t->rot_speed_deg_s * 1000, a = t->rot_accel_deg_s2 * 1000;
  if (tr <= 0) return 0;
  if (d >= v * v / a) {
    double ta = v / a, T = d / v + v / a;
    if (tr < ta) return 0.5 * a * tr * tr;
    if (tr < T - ta) return 0.5 * v * ta + v * (tr - ta);
    if (tr < T) return d - 0.5 * a * (T - tr) * (T - tr);
    return d;
  }
  double th = sqrt(d / a), T = 2 * th;
  if (tr < th) return 0.5 * a * tr * tr;
  if (tr < T) return d - 0.5 * a * (T - tr) * (T - tr);
  return d;
}

static double table_pos(const emu_t *e, double now)
{
  if (e->tstate != T_MOVING) return e->pos_mdeg;
  double d = fabs(e->p1 - e->p0);
  double tr = e->k > 0 ? (now - e->t0) / e->k / e->slow : 1e30;
  double s = profile(&e->tim, d, tr);
  return e->p0 + (e->p1 >= e->p0 ? s : -s);
}

static void table_cmd(emu_t *e, int cmd, int32_t target_mdeg, double now)
{
  double at = table_pos(e, now);
  if (cmd == 3) {
    e->pos_mdeg = at;
    if (e->tstate == T_MOVING || e->tstate == T_HOMING) e->tstate = T_IDLE;
    logf_(e, "stop at=%.0f", at);
    return;
  }
  if (cmd == 2) {
    e->pos_mdeg = at;
    e->tstate = T_HOMING;
    e->t0 = now;
    e->t_end = now + e->tim.home_s * e->k;
    logf_(e, "home from=%.0f", at);
    if (e->k == 0) {
      e->pos_mdeg = 0;
      e->tstate = T_IDLE;
      logf_(e, "home-done at=0");
    }
    return;
  }
  double target = target_mdeg;
  if (e->wrapped) { /* the shorter way round, then reported mod 360 deg */
    double dd = fmod(target - at, 360000.0);
    if (dd > 180000) dd -= 360000;
    if (dd <= -180000) dd += 360000;
    target = at + dd;
  }
  e->n_move++;
  e->slow = e->slow_at_move == e->n_move ? e->slow_factor : 1;
  e->p0 = at;
  e->p1 = target;
  e->t0 = now;
  double d = fabs(target - at);
  double motion = d > 0 ? btf_timing_move_s(&e->tim, d / 1000.0) * e->slow : 0;
  e->t_motion = now + motion * e->k;
  e->t_end = e->t_motion + (d > 0 ? e->tim.rot_settle_s : 0) * e->k;
  e->t_fault = e->fault_at_move == e->n_move ? now + 0.5 * motion * e->k : -1;
  e->tstate = T_MOVING;
  logf_(e, "move from=%.0f to=%.0f slow=%g", at, target, e->slow);
}

/* ---- time -------------------------------------------------------------------- */

/* Brings timed state up to now; returns the wall time of the next event. */
static double advance(emu_t *e, double now)
{
  double next = now + 1.0;
  watchdog_check(e, now);
  if (e->wd_ms > 0 && !e->wd_tripped && e->wd_last + e->wd_ms / 1000.0 < next)
    next = e->wd_last + e->wd_ms / 1000.0;
  if (e->pending) {
    if (now >= e->apply_done) apply_complete(e);
    else if (e->apply_done < next) next = e->apply_done;
  }
  if (e->settling) {
    if (now >= e->settle_done) {
      e->settling = 0;
      logf_(e, "settled seq=%u", e->seq);
    } else if (e->settle_done < next) {
      next = e->settle_done;
    }
  }
  if (e->tstate == T_MOVING) {
    if (e->t_fault >= 0 && now >= e->t_fault) {
      double half = e->p0 + 0.5 * (e->p1 - e->p0);
      e->pos_mdeg = e->k == 0 ? half : table_pos(e, e->t_fault);
      e->tstate = T_FAULT;
      logf_(e, "stage-fault at=%.0f", e->pos_mdeg);
    } else if (now >= e->t_end) {
      e->pos_mdeg = e->p1;
      if (e->wrapped) {
        e->pos_mdeg = fmod(e->pos_mdeg, 360000.0);
        if (e->pos_mdeg < 0) e->pos_mdeg += 360000;
      }
      e->tstate = T_IDLE;
      logf_(e, "move-done at=%.0f", e->pos_mdeg);
    } else {
      double n2 = e->t_fault >= 0 && e->t_fault < e->t_end ? e->t_fault : e->t_end;
      if (n2 < next) next = n2;
    }
  } else if (e->tstate == T_HOMING) {
    if (now >= e->t_end) {
      e->pos_mdeg = 0;
      e->tstate = T_IDLE;
      logf_(e, "home-done at=0");
    } else if (e->t_end < next) {
      next = e->t_end;
    }
  }
  return next;
}

static void table_inputs(emu_t *e, double now)
{
  double p = table_pos(e, now);
  if (e->wrapped) {
    p = fmod(p, 360000.0);
    if (p < 0) p += 360000;
    if (llround(p) >= 360000) p = 0;
  }
  int32_t v = (int32_t)llround(p);
  e->table->tab_input_registers[0] = (uint16_t)((uint32_t)v >> 16);
  e->table->tab_input_registers[1] = (uint16_t)((uint32_t)v & 0xffff);
  e->table->tab_input_registers[2] = (uint16_t)e->tstate;
}

/* ---- requests ---------------------------------------------------------------- */

static int in_range(int addr, int nb, int lo, int hi_excl)
{
  return addr >= lo && nb >= 1 && addr + nb <= hi_excl;
}

/* Value written to address a by a write request (FC6 or FC16 covering a). */
static uint16_t written(const uint8_t *req, int h, int fc, int addr, int a)
{
  if (fc == MODBUS_FC_WRITE_SINGLE_REGISTER) return (uint16_t)(req[h + 3] << 8 | req[h + 4]);
  int i = a - addr;
  return (uint16_t)(req[h + 6 + 2 * i] << 8 | req[h + 7 + 2 * i]);
}

/* Checks the request against the unit's map; 0 or the exception code. On
 * success *apply / *cmd say what the write asks once it is stored. */
static int validate(emu_t *e, int dome, const uint8_t *req, int len, int h, int *apply, int *cmd,
                    int32_t *target)
{
  *apply = 0;
  *cmd = 0;
  int fc = req[h];
  int ok_fc = fc == 1 || fc == 3 || fc == 4 || fc == 5 || fc == 6 || fc == 15 || fc == 16;
  if (!dome && (fc == 1 || fc == 5 || fc == 15)) ok_fc = 0;
  if (!ok_fc || len < h + 5) return MODBUS_EXCEPTION_ILLEGAL_FUNCTION;
  int addr = req[h + 1] << 8 | req[h + 2];
  int nb = req[h + 3] << 8 | req[h + 4];
  switch (fc) {
  case 1:
    if (nb < 1 || nb > MODBUS_MAX_READ_BITS) return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
    return in_range(addr, nb, 0, e->n_led) ? 0 : MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS;
  case 3:
  case 4:
    if (nb < 1 || nb > MODBUS_MAX_READ_REGISTERS) return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
    if (fc == 4)
      return (dome ? in_range(addr, nb, 1001, 1004) : in_range(addr, nb, 0, 3))
                 ? 0 : MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS;
    return (dome ? in_range(addr, nb, 0, e->n_led) ||
                       in_range(addr, nb, 1000, e->no_watchdog ? 1001 : 1003)
                 : in_range(addr, nb, 0, 3))
               ? 0 : MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS;
  case 5:
    if (nb != 0 && nb != 0xFF00) return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
    return in_range(addr, 1, 0, e->n_led) ? 0 : MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS;
  case 15:
    if (nb < 1 || nb > MODBUS_MAX_WRITE_BITS || len < h + 6 || req[h + 5] != (nb + 7) / 8 ||
        len < h + 6 + req[h + 5])
      return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
    return in_range(addr, nb, 0, e->n_led) ? 0 : MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS;
  default: /* 6, 16 */
    if (fc == 16) {
      if (nb < 1 || nb > MODBUS_MAX_WRITE_REGISTERS || len < h + 6 || req[h + 5] != 2 * nb ||
          len < h + 6 + 2 * nb)
        return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
    } else {
      nb = 1;
    }
    if (dome) {
      if (in_range(addr, nb, 0, e->n_led)) return 0;
      if (!e->no_watchdog && in_range(addr, nb, EMU_REG_WD_MS, EMU_REG_WD_BEAT + 1)) {
        if (addr == EMU_REG_WD_MS && written(req, h, fc, addr, EMU_REG_WD_MS) > 60000)
          return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
        *apply = -1; /* a watchdog write */
        return 0;
      }
      if (!in_range(addr, nb, 1000, 1001)) return MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS;
      if (written(req, h, fc, addr, 1000) != 1) return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
      if (e->pending) return MODBUS_EXCEPTION_SLAVE_OR_SERVER_BUSY;
      *apply = 1;
      return 0;
    }
    if (!in_range(addr, nb, 0, 3)) return MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS;
    if (addr + nb == 3) {
      int c = written(req, h, fc, addr, 2);
      if (c < 1 || c > 3) return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
      if (c == 1 && e->tstate == T_HOMING) return MODBUS_EXCEPTION_SLAVE_OR_SERVER_BUSY;
      if (c == 1 && e->tstate == T_FAULT) return MODBUS_EXCEPTION_SLAVE_OR_SERVER_FAILURE;
      *cmd = c;
      /* the target as it stands once this write is stored */
      uint16_t w[2] = {e->table->tab_registers[0], e->table->tab_registers[1]};
      for (int a = 0; a < 2; a++)
        if (a >= addr && a < addr + nb) w[a] = written(req, h, fc, addr, a);
      *target = (int32_t)(((uint32_t)w[0] << 16) | w[1]);
      if (c == 1 && e->wrapped && (*target < 0 || *target >= 360000))
        return MODBUS_EXCEPTION_ILLEGAL_DATA_VALUE;
    }
    return 0;
  }
}

/* One received request (req[h - 1] is the unit); rtu: no reply for units
 * that are not ours. */
static void handle(emu_t *e, modbus_t *ctx, const uint8_t *req, int len, int h, int rtu)
{
  double now = now_wall();
  advance(e, now);
  int unit = req[h - 1];
  int dome = unit == e->light_unit, table = unit == e->stage_unit;
  if (rtu && !dome && !table) return;
  e->n_req++;
  if (e->mute_at_req == e->n_req) set_mute(e, 1, "request");
  if (e->muted) return;
  if (e->busy_at_req > 0 && e->n_req >= e->busy_at_req &&
      e->n_req < e->busy_at_req + e->busy_count) {
    logf_(e, "busy request=%ld code=%d", e->n_req, e->busy_code);
    modbus_reply_exception(ctx, req, e->busy_code);
    return;
  }
  if (!dome && !table) {
    modbus_reply_exception(ctx, req, MODBUS_EXCEPTION_GATEWAY_TARGET);
    return;
  }
  int apply, cmd;
  int32_t target = 0;
  int ex = validate(e, dome, req, len, h, &apply, &cmd, &target);
  if (ex) {
    modbus_reply_exception(ctx, req, ex);
    return;
  }
  if (apply < 0) {
    const int addr = req[h + 1] << 8 | req[h + 2];
    const int nb = req[h] == MODBUS_FC_WRITE_SINGLE_REGISTER ? 1 : (req[h + 3] << 8 | req[h + 4]);
    for (int a = addr; a < addr + nb; a++) watchdog_write(e, a, written(req, h, req[h], addr, a), now);
    apply = 0;
  }
  if (apply && e->mute_at_apply == e->n_apply + 1) {
    e->n_apply++;
    set_mute(e, 1, "apply");
    return;
  }
  /* Act before the reply goes out, so the log line exists by the time
   * the client sees the answer. The staged coils and levels an apply
   * copies came with earlier requests (holding 1000 shares no request
   * with them: the map has a hole between). */
  if (apply) apply_command(e, now);
  if (apply && e->lose_at_apply == e->n_apply) {
    logf_(e, "reply-lost apply=%ld", e->n_apply);
    return;
  }
  if (cmd) table_cmd(e, cmd, target, now);
  if (dome) dome_inputs(e);
  else table_inputs(e, now);
  modbus_reply(ctx, req, len, dome ? e->dome : e->table);
}

/* ---- RTU framing --------------------------------------------------------------- */

static uint16_t crc16(const uint8_t *p, int n)
{
  uint16_t c = 0xFFFF;
  for (int i = 0; i < n; i++) {
    c ^= p[i];
    for (int b = 0; b < 8; b++) c = (c & 1) ? (uint16_t)((c >> 1) ^ 0xA001) : (uint16_t)(c >> 1);
  }
  return c;
}

/* Reads n bytes, each within byte_ms; 0, or -1 on a timeout or error. */
static int read_full(int fd, uint8_t *p, int n, int byte_ms)
{
  while (n > 0) {
    struct pollfd pf = {fd, POLLIN, 0};
    int r = poll(&pf, 1, byte_ms);
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) return -1;
    ssize_t k = read(fd, p, (size_t)n);
    if (k < 0 && (errno == EINTR || errno == EAGAIN)) continue;
    if (k <= 0) return -1;
    p += k;
    n -= (int)k;
  }
  return 0;
}

/* One request frame from the RTU line, framed as libmodbus frames
 * indications: unit, function, a function-dependent meta part and data.
 * Returns the length, or 0 when the frame was dropped. */
static int rtu_frame(int fd, uint8_t *buf)
{
  if (read_full(fd, buf, 2, 100)) return 0;
  int fc = buf[1], meta;
  if (fc <= 6) meta = 4;
  else if (fc == 15 || fc == 16) meta = 5;
  else if (fc == 22) meta = 6;
  else if (fc == 23) meta = 9;
  else meta = 0;
  if (meta && read_full(fd, buf + 2, meta, 100)) goto drop;
  int data = fc == 15 || fc == 16 ? buf[2 + 4] : fc == 23 ? buf[2 + 8] : 0;
  int n = 2 + meta + data + 2;
  if (n > MODBUS_RTU_MAX_ADU_LENGTH) goto drop;
  if (read_full(fd, buf + 2 + meta, data + 2, 100)) goto drop;
  uint16_t c = crc16(buf, n - 2);
  if (buf[n - 2] != (c & 0xff) || buf[n - 1] != (c >> 8)) goto drop;
  return n;
drop:
  tcflush(fd, TCIFLUSH);
  return 0;
}

/* ---- control ------------------------------------------------------------------- */

static int onoff(const char *v)
{
  if (!strcmp(v, "on") || !strcmp(v, "open") || !strcmp(v, "1")) return 1;
  if (!strcmp(v, "off") || !strcmp(v, "closed") || !strcmp(v, "0")) return 0;
  return -1;
}

/* One control line; returns 1 for quit. */
static int control_line(emu_t *e, char *line)
{
  char *nl = strchr(line, '\n');
  if (nl) *nl = 0;
  char *arg = strchr(line, ' ');
  if (arg) *arg++ = 0;
  if (!*line) return 0;
  if (!strcmp(line, "quit")) return 1;
  if (!strcmp(line, "mark")) {
    logf_(e, "mark %s", arg ? arg : "");
    return 0;
  }
  int v = arg ? onoff(arg) : -1;
  if (!strcmp(line, "interlock") && arg && !strcmp(arg, "toggle")) v = !e->interlock;
  if (!strcmp(line, "slow-factor") && arg) {
    /* a factor that is not a number > 0 is a control error like any other */
    double f;
    if (btf_parse_double(arg, 1e-9, 1e9, &f)) logf_(e, "control-error line=%s %s", line, arg);
    else e->slow_factor = f;
    return 0;
  }
  if (v < 0) {
    logf_(e, "control-error line=%s", line);
    return 0;
  }
  if (!strcmp(line, "interlock")) set_fault(e, &e->interlock, v, "interlock");
  else if (!strcmp(line, "overtemp")) set_fault(e, &e->overtemp, v, "overtemp");
  else if (!strcmp(line, "overcurrent")) set_fault(e, &e->overcurrent, v, "overcurrent");
  else if (!strcmp(line, "reply")) set_mute(e, !v, "control");
  else if (!strcmp(line, "stage-fault")) {
    double now = now_wall();
    if (v && e->tstate != T_FAULT) {
      e->pos_mdeg = table_pos(e, now);
      e->tstate = T_FAULT;
      logf_(e, "stage-fault at=%.0f", e->pos_mdeg);
    } else if (!v && e->tstate == T_FAULT) {
      e->tstate = T_IDLE;
      logf_(e, "stage-fault off");
    }
  } else logf_(e, "control-error line=%s", line);
  return 0;
}

/* ---- main ------------------------------------------------------------------------ */

static void usage(FILE *f)
{
  fputs(
      "usage: btf-emu [--tcp ADDR:PORT] [--rtu DEVICE] [options]\n"
      "A Modbus server playing the btfd LED dome (unit 1) and turntable (unit 2).\n"
      "Transports (at least one; both may run at once, on one shared state):\n"
      "  --tcp ADDR:PORT         listen for Modbus TCP on an IPv4 address (PORT 0: any)\n"
      "  --port-file FILE        write the bound TCP port to FILE (tmp + rename)\n"
      "  --rtu DEVICE            serve Modbus RTU on DEVICE (e.g. one end of\n"
      "                          socat -d -d pty,raw,echo=0,link=A pty,raw,echo=0,link=B)\n"
      "  --baud B --parity N|E|O --data D --stop S   RTU line (default 19200 E 8 1)\n"
      "Devices:\n"
      "  --leds N                dome LEDs, 1..198 (default 198)\n"
      "  --light-unit U          dome unit id (default 1)\n"
      "  --stage-unit U          turntable unit id (default 2)\n"
      "  --rig SPEC              rig preset or .ini whose [timing] gives led_switch_s,\n"
      "                          led_settle_s, rot_speed_deg_s, rot_accel_deg_s2,\n"
      "                          rot_settle_s, home_s (default: built-in timing)\n"
      "  --time-scale K          wall seconds per rig second (default 1; 0: at once)\n"
      "  --log FILE              event log, one line per event (default stderr)\n"
      "Faults (counted from 1; applies = writes of 1 to holding 1000):\n"
      "  --mute-at-request N     no reply from request N on (any unit)\n"
      "  --mute-at-apply N       no reply from apply command N on\n"
      "  --interlock-at-apply N  the interlock opens as apply N arrives\n"
      "  --overtemp-at-apply N   over-temperature from apply N\n"
      "  --overcurrent-at-apply N  over-current from apply N\n"
      "  --slow-move-at N        move N takes --slow-factor F (default 10) times longer\n"
      "  --stage-fault-at-move N move N stops half way in fault (state 3)\n"
      "  --busy-at-request N     requests N .. N+K-1 get exception C, not carried out\n"
      "  --busy-count K          (default 3)\n"
      "  --busy-code C           6 (busy, default) or 5 (acknowledge)\n"
      "  --lose-reply-at-apply N apply N is carried out, its reply never sent\n"
      "  --axis unwrapped|wrapped  the table's position: continuous (default) or 0..360 deg\n"
      "  --no-watchdog           a controller without the watchdog: holding 1001..1002\n"
      "                          are outside the map (exception 2)\n"
      "Run time:\n"
      "  SIGUSR1 toggles the interlock; SIGUSR2 toggles answering (mute/unmute);\n"
      "  SIGTERM/SIGINT exit cleanly.\n"
      "  --control FIFO          read command lines from FIFO (created if missing):\n"
      "      interlock open|closed|toggle   overtemp on|off   overcurrent on|off\n"
      "      reply on|off   stage-fault on|off   slow-factor F   mark TEXT   quit\n"
      "Log lines: 'SECONDS.MICROS EVENT key=value...' (CLOCK_REALTIME), events\n"
      "  apply seq=S n=K leds=I:LEVEL,...|- (latched)   settled seq=S   refuse\n"
      "  safety-off   watchdog timeout_ms=T   watchdog-off   interlock\n"
      "  overtemp   overcurrent   mute   unmute   move from=P to=T   move-done at=P\n"
      "  home   home-done   stop at=P   stage-fault   connect   disconnect   mark   exit\n"
      "  (angles: axis millidegrees).\n",
      f);
}

static long arg_long(const char *opt, const char *v, long lo, long hi)
{
  long x;
  if (btf_parse_long(v, lo, hi, &x)) {
    fprintf(stderr, "btf-emu: %s '%s' is not a whole number in [%ld, %ld]\n", opt, v, lo, hi);
    exit(2);
  }
  return x;
}

static double arg_double(const char *opt, const char *v, double lo, double hi)
{
  double x;
  if (btf_parse_double(v, lo, hi, &x)) {
    fprintf(stderr, "btf-emu: %s '%s' is not a number in [%g, %g]\n", opt, v, lo, hi);
    exit(2);
  }
  return x;
}

static int tcp_listen(const char *spec, int *port_out)
{
  char host[256];
  const char *colon = strrchr(spec, ':');
  if (!colon || colon == spec || (size_t)(colon - spec) >= sizeof host) {
    fprintf(stderr, "btf-emu: --tcp '%s' is not HOST:PORT\n", spec);
    exit(2);
  }
  snprintf(host, sizeof host, "%.*s", (int)(colon - spec), spec);
  int port = (int)arg_long("--tcp port", colon + 1, 0, 65535);
  struct sockaddr_in sa = {0};
  sa.sin_family = AF_INET;
  sa.sin_port = htons((uint16_t)port);
  if (inet_pton(AF_INET, host, &sa.sin_addr) != 1) {
    fprintf(stderr, "btf-emu: --tcp host '%s' is not an IPv4 address\n", host);
    exit(2);
  }
  int s = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  int one = 1;
  setsockopt(s, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
  if (s < 0 || bind(s, (struct sockaddr *)&sa, sizeof sa) || listen(s, 8)) {
    fprintf(stderr, "btf-emu: cannot listen on %s: %s\n", spec, strerror(errno));
    exit(1);
  }
  socklen_t sl = sizeof sa;
  getsockname(s, (struct sockaddr *)&sa, &sl);
  *port_out = ntohs(sa.sin_port);
  return s;
}

static void write_port_file(const char *path, int port)
{
  char tmp[4200];
  snprintf(tmp, sizeof tmp, "%s.tmp-%ld", path, (long)getpid());
  FILE *f = fopen(tmp, "w");
  if (!f || fprintf(f, "%d\n", port) < 0 || fflush(f) || fsync(fileno(f)) || fclose(f) ||
      rename(tmp, path)) {
    fprintf(stderr, "btf-emu: cannot write the port file %s: %s\n", path, strerror(errno));
    exit(1);
  }
}

int main(int argc, char **argv)
{
  emu_t E = {0}, *e = &E;
  e->n_led = EMU_MAX_LED;
  e->light_unit = 1;
  e->stage_unit = 2;
  e->k = 1;
  e->slow_factor = 10;
  e->busy_count = 3;
  e->busy_code = MODBUS_EXCEPTION_SLAVE_OR_SERVER_BUSY;
  e->tim = btf_timing_default();
  e->log = stderr;
  const char *tcp = NULL, *rtu = NULL, *port_file = NULL, *log_path = NULL, *ctl = NULL,
             *rig = NULL;
  long baud = 19200, data = 8, stop = 1;
  char parity = 'E';
  enum { O_TCP = 256, O_PORTF, O_RTU, O_BAUD, O_PAR, O_DATA, O_STOP, O_LEDS, O_LU, O_SU, O_RIG,
         O_TS, O_LOG, O_CTL, O_MREQ, O_MAPP, O_ILK, O_HOT, O_AMP, O_SLOW, O_SLOWF, O_SFAULT,
         O_BUSY, O_BUSYN, O_BUSYC, O_LOSE, O_AXIS, O_NOWD };
  static const struct option opts[] = {
    {"tcp", 1, 0, O_TCP}, {"port-file", 1, 0, O_PORTF}, {"rtu", 1, 0, O_RTU},
    {"baud", 1, 0, O_BAUD}, {"parity", 1, 0, O_PAR}, {"data", 1, 0, O_DATA},
    {"stop", 1, 0, O_STOP}, {"leds", 1, 0, O_LEDS}, {"light-unit", 1, 0, O_LU},
    {"stage-unit", 1, 0, O_SU}, {"rig", 1, 0, O_RIG}, {"time-scale", 1, 0, O_TS},
    {"log", 1, 0, O_LOG}, {"control", 1, 0, O_CTL}, {"mute-at-request", 1, 0, O_MREQ},
    {"mute-at-apply", 1, 0, O_MAPP}, {"interlock-at-apply", 1, 0, O_ILK},
    {"overtemp-at-apply", 1, 0, O_HOT}, {"overcurrent-at-apply", 1, 0, O_AMP},
    {"slow-move-at", 1, 0, O_SLOW}, {"slow-factor", 1, 0, O_SLOWF},
    {"stage-fault-at-move", 1, 0, O_SFAULT}, {"busy-at-request", 1, 0, O_BUSY},
    {"busy-count", 1, 0, O_BUSYN}, {"busy-code", 1, 0, O_BUSYC},
    {"lose-reply-at-apply", 1, 0, O_LOSE}, {"axis", 1, 0, O_AXIS},
    {"no-watchdog", 0, 0, O_NOWD},
    {"help", 0, 0, 'h'}, {0, 0, 0, 0}};
  int c;
  while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
    switch (c) {
    case O_TCP: tcp = optarg; break;
    case O_PORTF: port_file = optarg; break;
    case O_RTU: rtu = optarg; break;
    case O_BAUD: baud = arg_long("--baud", optarg, 50, 4000000); break;
    case O_PAR:
      if (strlen(optarg) != 1 || !strchr("NEO", optarg[0])) {
        fprintf(stderr, "btf-emu: --parity '%s' is not N, E or O\n", optarg);
        return 2;
      }
      parity = optarg[0];
      break;
    case O_DATA: data = arg_long("--data", optarg, 5, 8); break;
    case O_STOP: stop = arg_long("--stop", optarg, 1, 2); break;
    case O_LEDS: e->n_led = (int)arg_long("--leds", optarg, 1, EMU_MAX_LED); break;
    case O_LU: e->light_unit = (int)arg_long("--light-unit", optarg, 1, 247); break;
    case O_SU: e->stage_unit = (int)arg_long("--stage-unit", optarg, 1, 247); break;
    case O_RIG: rig = optarg; break;
    case O_TS: e->k = arg_double("--time-scale", optarg, 0, 1e6); break;
    case O_LOG: log_path = optarg; break;
    case O_CTL: ctl = optarg; break;
    case O_MREQ: e->mute_at_req = arg_long("--mute-at-request", optarg, 1, 1L << 40); break;
    case O_MAPP: e->mute_at_apply = arg_long("--mute-at-apply", optarg, 1, 1L << 40); break;
    case O_ILK: e->ilk_at_apply = arg_long("--interlock-at-apply", optarg, 1, 1L << 40); break;
    case O_HOT: e->hot_at_apply = arg_long("--overtemp-at-apply", optarg, 1, 1L << 40); break;
    case O_AMP: e->amp_at_apply = arg_long("--overcurrent-at-apply", optarg, 1, 1L << 40); break;
    case O_SLOW: e->slow_at_move = arg_long("--slow-move-at", optarg, 1, 1L << 40); break;
    case O_SLOWF: e->slow_factor = arg_double("--slow-factor", optarg, 1e-3, 1e6); break;
    case O_SFAULT: e->fault_at_move = arg_long("--stage-fault-at-move", optarg, 1, 1L << 40); break;
    case O_BUSY: e->busy_at_req = arg_long("--busy-at-request", optarg, 1, 1L << 40); break;
    case O_LOSE: e->lose_at_apply = arg_long("--lose-reply-at-apply", optarg, 1, 1L << 40); break;
    case O_NOWD: e->no_watchdog = 1; break;
    case O_AXIS:
      if (strcmp(optarg, "wrapped") && strcmp(optarg, "unwrapped")) {
        fprintf(stderr, "btf-emu: --axis must be wrapped or unwrapped, not '%s'\n", optarg);
        return 2;
      }
      e->wrapped = !strcmp(optarg, "wrapped");
      break;
    case O_BUSYN: e->busy_count = arg_long("--busy-count", optarg, 1, 1L << 40); break;
    case O_BUSYC:
      e->busy_code = (int)arg_long("--busy-code", optarg, 5, 6);
      break;
    case 'h': usage(stdout); return 0;
    default: usage(stderr); return 2;
    }
  }
  if (optind < argc || (!tcp && !rtu)) {
    usage(stderr);
    return 2;
  }
  if (e->light_unit == e->stage_unit) {
    fprintf(stderr, "btf-emu: the dome and the turntable need different unit ids\n");
    return 2;
  }
  if (rig) {
    btf_cam_model_t cam = btf_cam_model_default();
    char where[1024];
    btf_error_t err = {0};
    if (btf_config_rig_phys_load(rig, &cam, &e->tim, where, sizeof where, &err) ||
        btf_timing_check(&e->tim, &err)) {
      fprintf(stderr, "btf-emu: --rig %s: %s\n", rig, err.msg);
      return 2;
    }
  }
  if (log_path && !(e->log = fopen(log_path, "a"))) {
    fprintf(stderr, "btf-emu: cannot open the log %s: %s\n", log_path, strerror(errno));
    return 1;
  }
  e->dome = modbus_mapping_new_start_address(0, (unsigned)e->n_led, 0, 0, 0, EMU_REG_WD_BEAT + 1,
                                             1001, 3);
  e->table = modbus_mapping_new(0, 0, 3, 3);
  if (!e->dome || !e->table) {
    fprintf(stderr, "btf-emu: out of memory\n");
    return 1;
  }
  if (pipe2(sig_pipe, O_CLOEXEC | O_NONBLOCK)) return 1;
  struct sigaction sa = {0};
  sa.sa_handler = on_signal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGTERM, &sa, NULL);
  sigaction(SIGINT, &sa, NULL);
  sigaction(SIGUSR1, &sa, NULL);
  sigaction(SIGUSR2, &sa, NULL);
  signal(SIGPIPE, SIG_IGN);

  int lfd = -1, port = 0, cfd = -1, clients[EMU_MAX_CLIENTS];
  for (int i = 0; i < EMU_MAX_CLIENTS; i++) clients[i] = -1;
  modbus_t *tctx = NULL, *rctx = NULL;
  int rfd = -1;
  if (tcp) {
    lfd = tcp_listen(tcp, &port);
    tctx = modbus_new_tcp("127.0.0.1", port);
    modbus_set_byte_timeout(tctx, 0, 100000);
  }
  if (rtu) {
    rctx = modbus_new_rtu(rtu, (int)baud, parity, (int)data, (int)stop);
    if (!rctx || modbus_connect(rctx) == -1) {
      fprintf(stderr, "btf-emu: cannot open %s: %s\n", rtu, modbus_strerror(errno));
      return 1;
    }
    modbus_set_slave(rctx, e->light_unit);
    rfd = modbus_get_socket(rctx);
  }
  if (ctl) {
    struct stat st;
    if (stat(ctl, &st) != 0 && mkfifo(ctl, 0600) != 0) {
      fprintf(stderr, "btf-emu: cannot make the control FIFO %s: %s\n", ctl, strerror(errno));
      return 1;
    }
    /* O_RDWR: writers never block and EOF never comes while we hold it. */
    cfd = open(ctl, O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (cfd < 0) {
      fprintf(stderr, "btf-emu: cannot open %s: %s\n", ctl, strerror(errno));
      return 1;
    }
  }
  logf_(e, "start tcp=%s port=%d rtu=%s leds=%d light_unit=%d stage_unit=%d time_scale=%g pid=%ld",
        tcp ? tcp : "-", port, rtu ? rtu : "-", e->n_led, e->light_unit, e->stage_unit,
        e->k, (long)getpid());
  if (port_file && tcp) write_port_file(port_file, port);

  char cbuf[4096];
  size_t cn = 0;
  int quit = 0;
  long u1 = 0, u2 = 0;
  while (!quit && !sig_quit) {
    double now = now_wall();
    double next = advance(e, now);
    double wait = next - now;
    if (wait > 0.05) wait = 0.05;
    if (wait < 0) wait = 0;
    fd_set rs;
    FD_ZERO(&rs);
    int mx = sig_pipe[0];
    FD_SET(sig_pipe[0], &rs);
#define ADD(fd) do { if ((fd) >= 0) { FD_SET((fd), &rs); if ((fd) > mx) mx = (fd); } } while (0)
    ADD(lfd);
    ADD(rfd);
    ADD(cfd);
    for (int i = 0; i < EMU_MAX_CLIENTS; i++) ADD(clients[i]);
    struct timeval tv = {(time_t)wait, (long)((wait - (time_t)wait) * 1e6)};
    int n = select(mx + 1, &rs, NULL, NULL, &tv);
    if (n < 0 && errno != EINTR) break;
    if (n < 0) FD_ZERO(&rs);
    if (FD_ISSET(sig_pipe[0], &rs)) {
      char b[64];
      while (read(sig_pipe[0], b, sizeof b) > 0) {
      }
    }
    while (u1 < sig_usr1) {
      u1++;
      set_fault(e, &e->interlock, !e->interlock, "interlock");
    }
    while (u2 < sig_usr2) {
      u2++;
      set_mute(e, !e->muted, "signal");
    }
    if (lfd >= 0 && FD_ISSET(lfd, &rs)) {
      struct sockaddr_in pa;
      socklen_t pl = sizeof pa;
      int fd = accept4(lfd, (struct sockaddr *)&pa, &pl, SOCK_CLOEXEC);
      if (fd >= 0) {
        int slot = -1;
        for (int i = 0; i < EMU_MAX_CLIENTS; i++)
          if (clients[i] < 0) slot = i;
        if (slot < 0) {
          close(fd);
        } else {
          clients[slot] = fd;
          char ip[INET_ADDRSTRLEN];
          inet_ntop(AF_INET, &pa.sin_addr, ip, sizeof ip);
          logf_(e, "connect peer=%s:%d", ip, ntohs(pa.sin_port));
        }
      }
    }
    for (int i = 0; i < EMU_MAX_CLIENTS; i++) {
      if (clients[i] < 0 || !FD_ISSET(clients[i], &rs)) continue;
      uint8_t req[MODBUS_TCP_MAX_ADU_LENGTH];
      modbus_set_socket(tctx, clients[i]);
      int len = modbus_receive(tctx, req);
      if (len > 0) {
        handle(e, tctx, req, len, 7, 0);
      } else if (len < 0) {
        /* closed, reset, or a stream that no longer parses */
        logf_(e, "disconnect reason=%s", modbus_strerror(errno));
        close(clients[i]);
        clients[i] = -1;
      }
    }
    if (rfd >= 0 && FD_ISSET(rfd, &rs)) {
      uint8_t req[MODBUS_RTU_MAX_ADU_LENGTH + 8];
      int len = rtu_frame(rfd, req);
      if (len > 0) handle(e, rctx, req, len, 1, 1);
    }
    if (cfd >= 0 && FD_ISSET(cfd, &rs)) {
      ssize_t k = read(cfd, cbuf + cn, sizeof cbuf - 1 - cn);
      if (k > 0) {
        cn += (size_t)k;
        cbuf[cn] = 0;
        char *p = cbuf, *nl;
        while (!quit && (nl = strchr(p, '\n'))) {
          *nl = 0;
          quit = control_line(e, p);
          p = nl + 1;
        }
        cn = strlen(p);
        memmove(cbuf, p, cn + 1);
        if (cn >= sizeof cbuf - 1) cn = 0; /* a line too long: dropped */
      }
    }
  }
  logf_(e, "exit");
  for (int i = 0; i < EMU_MAX_CLIENTS; i++)
    if (clients[i] >= 0) close(clients[i]);
  if (lfd >= 0) close(lfd);
  if (tctx) modbus_free(tctx);
  if (rctx) {
    modbus_close(rctx);
    modbus_free(rctx);
  }
  if (cfd >= 0) close(cfd);
  modbus_mapping_free(e->dome);
  modbus_mapping_free(e->table);
  if (e->log != stderr) fclose(e->log);
  return 0;
}
