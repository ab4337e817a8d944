#!/bin/bash
# test-e2e.sh — a dry run of the hw rig through the real daemon: btfd with
# light = modbus, stage = modbus, camera = aravis (trigger none: software
# trigger), against btf-emu (Modbus TCP on loopback, logging every applied
# pattern and move) and 11 arv-fake-gv-camera-0.8 processes, one per address
# 127.0.0.2..12, all inside a network namespace made for the run (only lo:
# GigE Vision discovery broadcasts on every interface) and deleted at exit.
# Every process it starts it stops by its PID.
#
#   test-e2e.sh MODE BTFD BTF_EMU RIG_INI E2E_CHECK HW_CONF
#
# HW_CONF is config/btfd-hw.conf, the example config for a real rig: the run
# uses it with only the addresses, the trigger and the sizes replaced.
#
# MODE:
#   scan                 one scan to completion; e2e-check flow judges it
#                        against the devices' logs (see e2e-check.c: pattern
#                        before triggers, table at the angle, every frame with
#                        its exposures, rig time against the plan)
#   scan-rtu             the same with Modbus RTU: dome and turntable on one
#                        serial line, a socat pty pair
#   fault-emu-stops      btf-emu is stopped (SIGSTOP) mid-scan: the scan fails
#                        with a message naming the Modbus timeout
#   fault-camera-killed  one fake camera is killed (SIGKILL) mid-scan: the scan
#                        fails with a message naming that camera
#   fault-interlock      btf-emu opens the interlock mid-scan (as the 4th
#                        pattern apply arrives): the scan pauses
#                        with the interlock as its reason and the LEDs off (the
#                        emulator's log), then resumes once it is closed and
#                        completes
#   fault-interlock-mid-shot  the same, but the interlock opens 30 ms after
#                        step 3's pattern was lit, while its exposures are
#                        being taken: the dome cuts the LEDs under the shot,
#                        so that shot must not be recorded as step 3: the
#                        scan pauses with the interlock reason, resume redoes
#                        the step (the flow check of step 3 finds the LEDs
#                        cut between its triggers if the shot was kept)
# Every fault run then checks that no frame was lost: the spool holds every
# step the store counts, each as the schedule says and taken under its
# pattern (e2e-check recorded). The fallback extension is off here
# (fallback = none): the emulated sample reads outside the basis, and its
# arcs would add 30 steps that the flow check's timing plan does not model
# once the budget cuts them (test-api-fallback covers the extension; its
# steps go through the same LED-list path as any other pattern).
#
# The run is two processes: tests/drivers/aravis/netns-cams.sh creates the
# namespace and runs this script inside it (BTF_ARAVIS_NS set), where
# everything else happens, and deletes the namespace when it has ended.
set -eu
MODE=$1 BTFD=$2 EMU=$3 RIG=$4 CHECK=$5 HW_CONF=$6
HERE=$(cd "$(dirname "$0")" && pwd)
N_CAM=11
# Rig time against the plan, relative. The plan is the rig file's timing
# model; the fake cameras' 25 Hz trigger polling makes each shot wait for the
# slowest of 11 poll phases (rig-e2e.ini charges a calibrated 28 ms for it;
# runs came to 0.94..1.03 x the plan) and the machine is shared: 15% covers
# both.
RIG_TOL=0.15

skip() { echo "SKIP: $*"; exit 77; }

if [ -z "${BTF_ARAVIS_NS:-}" ]; then
  # The namespace (lo up, 127.0.0.2..12) from the Aravis tests' harness,
  # with no camera of its own (they are started below, with register
  # logging); it runs this script again inside, deletes the namespace when
  # it ends, and skips (77) where it cannot be made (not root).
  command -v exrheader >/dev/null || skip "exrheader (openexr) not installed"
  command -v curl >/dev/null || skip "curl not installed"
  NETNS_CAMS_START=0 exec "$HERE/../drivers/aravis/netns-cams.sh" run "$N_CAM" -- "$0" "$@"
fi

# ---- inside the namespace --------------------------------------------------
set -- "$BTFD"
. "$HERE/../daemon/lib.sh"   # T, LOG, start/stop_btfd, api, jfield, expect
EMU_PID=""
CAM_PID=()
EMU_PORT=1502                # the namespace is ours: fixed ports cannot collide
SOCAT_PID=""
# scan-rtu: the dome and the turntable on one RTU line (a socat pty pair:
# btfd on one end, btf-emu on the other), units 1 and 2 sharing it
EMU_WHERE=(--tcp "127.0.0.1:$EMU_PORT")
MODBUS_URI="tcp://127.0.0.1:$EMU_PORT"
if [ "$MODE" = scan-rtu ]; then
  EMU_WHERE=(--rtu "$T/tty-emu")
  MODBUS_URI="rtu:$T/tty-btfd"
fi

e2e_cleanup() {
  local p
  for p in "${CAM_PID[@]}" $EMU_PID $SOCAT_PID; do
    kill -CONT "$p" 2>/dev/null || true
    kill -TERM "$p" 2>/dev/null || true
  done
  for p in "${CAM_PID[@]}" $EMU_PID $SOCAT_PID; do
    wait "$p" 2>/dev/null || true
  done
  # E2E_KEEP=DIR keeps the run's records and logs in DIR/MODE (for a look by hand)
  if [ -n "${E2E_KEEP:-}" ]; then
    rm -rf "$E2E_KEEP/$MODE" && mkdir -p "$E2E_KEEP" && cp -r "$T" "$E2E_KEEP/$MODE" || true
  fi
  cleanup
}
trap e2e_cleanup EXIT
trap 'exit 143' TERM INT     # bash skips the EXIT trap on a signal it does not trap

emu_ctl() { echo "$*" > "$T/emu.ctl"; } # btf-emu holds the FIFO open (O_RDWR)

# The LEDs are off now, and btfd turned them off itself after the interlock
# opened: btf-emu's log has an all-off apply after "interlock open" and no
# lit apply since.
leds_off_since_interlock() {
  awk '$2 == "interlock" && $3 == "open" { o = 1; off = 0; lit = 0; next }
       o && $2 == "apply" && $4 == "n=0" { off = 1 }
       o && $2 == "apply" && $4 != "n=0" { lit = 1 }
       END { exit !(o && off && !lit) }' "$T/emu.log"
}

efail() {
  echo "--- last lines of the btf-emu log:" >&2
  tail -15 "$T/emu.log" 2>/dev/null | cut -c1-160 >&2 || true
  fail "$@"
}

# ---- the devices ---------------------------------------------------------------
start_emu() { # start_emu [btf-emu fault options]
  : > "$T/emu.log"
  if [ "$MODE" = scan-rtu ]; then
    socat -d -d pty,raw,echo=0,link="$T/tty-btfd" pty,raw,echo=0,link="$T/tty-emu" \
      >> "$LOG" 2>&1 &
    SOCAT_PID=$!
    local j
    for j in $(seq 1 100); do
      [ -e "$T/tty-btfd" ] && [ -e "$T/tty-emu" ] && break
      sleep 0.05
    done
    [ -e "$T/tty-emu" ] || fail "socat made no pty pair"
  fi
  # the rig file's [timing] times its applies (switch + settle), moves and
  # homing, at time scale 1: the plan's clock
  env -u MALLOC_PERTURB_ "$EMU" "${EMU_WHERE[@]}" --rig "$RIG" --time-scale 1 \
    --log "$T/emu.log" --control "$T/emu.ctl" "$@" >> "$LOG" 2>&1 &
  EMU_PID=$!
  local i
  for i in $(seq 1 100); do
    grep -q '^[0-9.]* start ' "$T/emu.log" && return 0
    kill -0 "$EMU_PID" 2>/dev/null || efail "btf-emu exited during start"
    sleep 0.05
  done
  efail "btf-emu did not start listening in 5 s"
}

start_cameras() {
  local c
  for c in $(seq 0 $((N_CAM - 1))); do
    # -d device:2 logs every register write with a timestamp (local time of
    # day: UTC here, e2e-check resolves the date). The peers are not under
    # test, so they run without meson's MALLOC_PERTURB_ (btfd keeps it).
    env -u MALLOC_PERTURB_ TZ=UTC arv-fake-gv-camera-0.8 -i "127.0.0.$((c + 2))" -s "E2E$(printf %02d "$c")" \
      -d device:2 > "$T/cam$(printf %02d "$c").log" 2>&1 &
    CAM_PID[c]=$!
  done
  for c in $(seq 0 $((N_CAM - 1))); do
    local i
    for i in $(seq 1 100); do
      grep -q 'Listening to' "$T/cam$(printf %02d "$c").log" && break
      kill -0 "${CAM_PID[c]}" 2>/dev/null || fail "fake camera $c exited during start"
      sleep 0.05
    done
    grep -q 'Listening to' "$T/cam$(printf %02d "$c").log" || fail "fake camera $c did not start"
  done
}

# A calibration generated here (rectify.c's format): camera C maps texel
# (u, v) to pixel (20 + C + 50 u, 30 + 60 v) of its 256 x 256 ROI, so the
# daemon runs the calibrated path, not the default map.
write_calib() {
  local c
  { echo "# e2e: affine maps, one per camera"; echo "btf-homography 1"
    for c in $(seq 0 $((N_CAM - 1))); do echo "camera $c 50 0 $((20 + c)) 0 60 30 0 0 1"; done
  } > "$T/calib.txt"
}

# The daemon's config is config/btfd-hw.conf itself, with only what must
# differ on loopback replaced: addresses, the software trigger (no GPIO
# here), the fake cameras' format and a ROI, short timeouts, this test's rig
# file and a small basis of one class (leather: the class choice is
# test-api-classes's, and its first-use builds would only slow the run).
# The fake cameras' images do not depend on the LEDs
# or the exposure (a fill pattern, saturated in places at any exposure), so
# auto exposure is off and no step is retaken: each camera is triggered with
# the schedule's exposures, which the checker holds it to. Every replaced
# key must exist in the example, so
# the test also keeps the example complete; every other key of it goes
# through the backends' own key checks when the rig opens.
write_conf() {
  write_calib
  local cams="" c
  for c in $(seq 0 $((N_CAM - 1))); do cams="${cams:+$cams,}127.0.0.$((c + 2))"; done
  local ovr="trigger = none
modbus.uri = $MODBUS_URI
modbus.timeout_ms = 200
modbus.apply_timeout_s = 2
modbus.move_timeout_s = 10
modbus.home_timeout_s = 10
aravis.cameras = $cams
aravis.trigger = software
aravis.pixel_format = Mono8
aravis.roi = 0,0,256,256
aravis.timeout_s = 1
aravis.reconnect_s = 1
aravis.calibration = $T/calib.txt
aravis.black_dn = 0
aravis.gain_e_per_dn = 78
preset = $RIG
class = leather
train_count = 4
train_iters = 8
n_s = 10
fallback = none
snr_target = 100
auto_exposure = no
saturated_tolerance = 0.5
select_trials = 200
select_time_s = 0"
  awk -v ovr="$ovr" '
    BEGIN { n = split(ovr, L, "\n")
            for (i = 1; i <= n; i++) { k = L[i]; sub(/ *=.*/, "", k); V[k] = L[i]; used[k] = 0 } }
    /^[A-Za-z_.]+[ \t]*=/ { k = $0; sub(/[ \t]*=.*/, "", k)
                            if (k in V) { print V[k]; used[k] = 1; next } }
    { print }
    END { for (k in V) if (!used[k]) { print "no key " k " in the example config" > "/dev/stderr"; bad = 1 }
          exit bad }' "$HW_CONF" > "$T/btfd.conf" || fail "config/btfd-hw.conf lacks a key the test sets"
}

# ---- the records e2e-check reads -----------------------------------------------
collect() { # collect SCAN_ID -> $T/run/
  local d="$T/run" f c
  rm -rf "$d"
  mkdir -p "$d"
  api GET "/api/v1/scans/$1"
  expect 200 "scan $1"
  cp "$T/resp" "$d/scan.json"
  api GET /metrics
  expect 200 metrics
  cp "$T/resp" "$d/metrics.txt"
  f=$(ls "$T"/state/defaults/*/schedule-*.json 2>/dev/null | head -1)
  # a scan the fallback extended ran the default schedule with its steps
  # appended (docs/quality.md): that schedule is the one its frames hold to
  if [ -f "$T/state/scans/$1/fallback.json" ]; then
    f=$(python3 -c 'import json,sys; d=json.load(open(sys.argv[1])); print(d["schedule"] if d["extend"] else sys.argv[2])' \
        "$T/state/scans/$1/fallback.json" "$f") || fail "cannot read fallback.json"
  fi
  [ -n "$f" ] || fail "no schedule file in the state directory"
  cp "$f" "$d/schedule.json"
  : > "$d/frames.jsonl"
  for f in "$T/state/scans/$1/frames"/s*.exr; do
    [ -e "$f" ] || continue
    exrheader "$f" | sed -n 's/^frame (type string): "\(.*\)"$/\1/p' >> "$d/frames.jsonl" \
      || fail "exrheader cannot read $f"
  done
  cp "$T/emu.log" "$d/emu.log"
  for c in $(seq 0 $((N_CAM - 1))); do
    cp "$T/cam$(printf %02d "$c").log" "$d/cam$(printf %02d "$c").log"
  done
  echo "$T0" > "$d/t0"
}

# await ID FIELD VALUE SECONDS: polls GET /scans/ID until FIELD is VALUE
# (steps_done: at least VALUE), with a deadline in wall seconds (lib.sh's
# wait_state counts polls, and each poll here takes a few tens of ms).
await() {
  local end=$((SECONDS + $4)) v
  while [ "$SECONDS" -lt "$end" ]; do
    api GET "/api/v1/scans/$1"
    v=$(jfield "$2")
    if [ "$2" = steps_done ]; then [ "${v:-0}" -ge "$3" ] 2>/dev/null && return 0
    else [ "$v" = "$3" ] && return 0; fi
    case "$(jfield state)" in completed|stopped|aborted|failed) # final: it will not come
      efail "scan $1 ended before $2 reached $3: $(body)" ;; esac
    sleep 0.1
  done
  efail "scan $1: $2 did not reach $3 in $4 s (now: $(body))"
}

check() { # check flow|resumed|recorded
  "$CHECK" "$1" "$T/run" "$RIG_TOL" || efail "e2e-check $1 (records kept in the log above)"
}

# ---- the run ----------------------------------------------------------------------
T0=$(date +%s.%N)
case "$MODE" in
# The interlock opens as the 4th apply arrives (step 3's pattern): the apply
# is refused. In the mid-shot run it opens through btf-emu's control FIFO.
fault-interlock) start_emu --interlock-at-apply 4 ;;
*) start_emu ;;
esac
start_cameras
write_conf
"$BTFD" --check-config "$HW_CONF" >> "$LOG" 2>&1 || fail "btfd --check-config refused $HW_CONF"
"$BTFD" --check-config "$T/btfd.conf" >> "$LOG" 2>&1 || fail "btfd --check-config refused the test's config"
# btfd runs without CAP_NET_RAW, so Aravis receives each stream on a UDP
# socket rather than its packet socket. On loopback here the packet socket
# left one of the 11 cameras without a single frame, from the first shot on,
# in 3 of 24 runs; UDP sockets in none of 24.
NORAW=()
command -v setpriv > /dev/null && NORAW=(setpriv --bounding-set -net_raw --inh-caps -net_raw --)
launch_btfd "${NORAW[@]}" "$BTFD" --config "$T/btfd.conf" --state-dir "$T/state" --listen 127.0.0.1:0
api GET /api/v1/rig
expect 200 rig
grep -q '"configured":{"light":"modbus","camera":"aravis","stage":"modbus","trigger":"none"}' \
  "$T/resp" || fail "rig configuration: $(body)"
ok "btfd up with light=modbus camera=aravis stage=modbus trigger=none"

submit '{"sample": "e2e-1"}'
ID=$SCAN

case "$MODE" in
scan|scan-rtu)
  await "$ID" state completed 60
  collect "$ID"
  check flow
  api GET /api/v1/scans/$ID
  [ "$(jfield retries)" = 0 ] || fail "retries on a clean run: $(body)"
  case "$(jfield backends)" in "light=modbus camera=aravis stage=modbus trigger=none") ;;
    *) fail "backends recorded: $(body)" ;; esac
  api GET /api/v1/rig
  grep -q '"simulated":false' "$T/resp" || fail "rig health: $(body)"
  # the bus counters btfd exports: a clean run against btf-emu timed out,
  # dropped and was refused nothing, and took at least two transactions a
  # step (the apply and its status)
  bus() { sed -n "s/^btfd_rig_bus_$1_total \([0-9]*\)$/\1/p" "$T/run/metrics.txt"; }
  N=$(jfield steps_total)
  [ "$(bus timeouts)" = 0 ] && [ "$(bus reconnects)" = 0 ] && [ "$(bus exceptions)" = 0 ] \
    && [ "$(bus bad_replies)" = 0 ] && [ "${MODE}" = scan-rtu -o "$(bus requests)" -ge $((2 * N)) ] \
    || fail "bus counters of a clean run ($N steps): $(grep btfd_rig_bus "$T/run/metrics.txt" | tr '\n' ' ')"
  ok "scan $ID: flow checked against btf-emu's and the cameras' logs; bus: $(bus requests) requests, no timeout"
  ;;
fault-emu-stops)
  await "$ID" steps_done 3 60
  kill -STOP "$EMU_PID"
  BEFORE=$(jfield steps_done) # recorded before the fault (or more: the poll is older)
  ok "btf-emu stopped (SIGSTOP) after step $BEFORE"
  await "$ID" state failed 30
  MSG=$(jfield message)
  kill -CONT "$EMU_PID"
  case "$MSG" in *modbus*) ;; *) fail "the failure does not name the Modbus device: $MSG" ;; esac
  [ "$(jfield steps_done)" -ge "$BEFORE" ] || fail "steps recorded before the fault are gone: $(body)"
  collect "$ID"
  check recorded
  T_OUT=$(sed -n 's/^btfd_rig_bus_timeouts_total \([0-9]*\)$/\1/p' "$T/run/metrics.txt")
  [ "${T_OUT:-0}" -ge 1 ] || fail "btf-emu stopped, but /metrics counts ${T_OUT:-no} bus timeouts"
  ok "scan $ID failed: $MSG; /metrics counts $T_OUT bus timeouts"
  ;;
fault-camera-killed)
  await "$ID" steps_done 3 60
  KILLED=5
  kill -KILL "${CAM_PID[KILLED]}"
  wait "${CAM_PID[KILLED]}" 2>/dev/null || true
  BEFORE=$(jfield steps_done)
  ok "fake camera $KILLED (127.0.0.$((KILLED + 2))) killed after step $BEFORE"
  await "$ID" state failed 30
  MSG=$(jfield message)
  [ "$(jfield steps_done)" -ge "$BEFORE" ] || fail "steps recorded before the fault are gone: $(body)"
  case "$MSG" in *127.0.0.$((KILLED + 2))*|*"camera $KILLED"*) ;;
    *) fail "the failure does not name camera $KILLED: $MSG" ;; esac
  collect "$ID"
  check recorded
  ok "scan $ID failed: $MSG"
  ;;
fault-interlock|fault-interlock-mid-shot)
  if [ "$MODE" = fault-interlock-mid-shot ]; then
    # step 3's pattern (seq 4) has settled and the table has arrived (its
    # move starts right after the apply, the settle runs during it): the
    # shot comes next
    for i in $(seq 1 4000); do
      awk '$2 == "apply" && $3 == "seq=4" { a = 1; next }
           a && $2 == "move" { mv = 1 } a && $2 == "move-done" { md = 1 }
           a && $2 == "settled" && $3 == "seq=4" { st = 1 }
           END { exit !(st && (!mv || md)) }' "$T/emu.log" && break
      sleep 0.005
    done
    sleep 0.03
    emu_ctl interlock open
  fi
  await "$ID" state paused 60
  MSG=$(jfield message)
  case "$MSG" in *interlock*) ;; *) fail "paused, but not for the interlock: $MSG" ;; esac
  DONE_AT_PAUSE=$(jfield steps_done)
  leds_off_since_interlock || efail "LEDs not turned off by btfd after the interlock opened"
  if [ "$MODE" = fault-interlock-mid-shot ]; then
    # it did open under a shot: camera 0 was triggered after step 3's pattern
    # had settled and before the door opened (seconds of the day, UTC)
    LIT=$(awk '$2 == "settled" && $3 == "seq=4" { printf "%.6f\n", $1 % 86400; exit }' "$T/emu.log")
    OPEN=$(awk '$2 == "interlock" && $3 == "open" { printf "%.6f\n", $1 % 86400; exit }' "$T/emu.log")
    N=$(awk -v a="$LIT" -v b="$OPEN" '/Write register command 780 -> 1/ {
          t = substr($0, 2, 2) * 3600 + substr($0, 5, 2) * 60 + substr($0, 8, 6)
          if (t + 0.001 >= a && t <= b) n++ } END { print n + 0 }' \
          "$T/cam00.log")
    [ "$N" -ge 1 ] && [ "$DONE_AT_PAUSE" = 3 ] \
      || efail "the interlock did not open under step 3's shot ($N triggers between, $DONE_AT_PAUSE steps)"
    ok "the door opened under step 3's shot ($N of its triggers before it); step 3 not recorded"
  fi
  ok "paused after $DONE_AT_PAUSE steps: $MSG; LEDs off (btf-emu's log)"
  sleep 0.5
  api GET "/api/v1/scans/$ID"
  [ "$(jfield state)" = paused ] && [ "$(jfield steps_done)" = "$DONE_AT_PAUSE" ] \
    || fail "the scan went on while the interlock was open: $(body)"
  emu_ctl interlock closed
  api POST "/api/v1/scans/$ID/resume"
  expect 202 "resume"
  await "$ID" state completed 60
  collect "$ID"
  check resumed
  ok "scan $ID paused for the interlock ($MSG), resumed and completed"
  ;;
*)
  fail "unknown mode $MODE"
  ;;
esac
stop_btfd
