#!/bin/bash
# test-api-faults.sh — rig faults through the fault shim ([rig] fault):
#  - a camera timeout on the 3rd shot is retried, the scan completes, and the
#    retry is in its history;
#  - a camera lost at the 5th shot fails the scan with a message naming the
#    device, the 4 steps captured before stay recorded with their spool
#    frames, no result; the daemon keeps serving and the next scan (a fresh
#    rig open) runs into the same countdown, which shows the shim re-arms.
. "$(dirname "$0")/lib.sh"

# a material cache left half-written by a writer that is gone is removed
# when the simulated rig opens; one whose writer lives (this shell) stays
sleep 300 & LIVE_PID=$!
EXTRA_PIDS="$LIVE_PID"
mkdir -p "$T/state/sim/leather-0.btf.d.tmp-4194303/views" "$T/state/sim/leather-1.btf.d.tmp-$LIVE_PID"
conf "$T/t.conf" 0.01 "fault = camera.timeout@3
fault.time_scale = 0.01"
start_btfd "$T/t.conf"
submit '{"sample": "flaky"}'
wait_state "$SCAN" completed 90
[ ! -e "$T/state/sim/leather-0.btf.d.tmp-4194303" ] || fail "a dead writer's cache was left"
[ -d "$T/state/sim/leather-1.btf.d.tmp-$LIVE_PID" ] || fail "a live writer's cache was removed"
kill "$LIVE_PID"; wait "$LIVE_PID" 2>/dev/null || true
grep -q "removing .*leather-0.btf.d.tmp-4194303, left by a writer that is gone" "$LOG" \
  || fail "the removal is not logged"
ok "a dead writer's half-written cache removed, a live one's kept"
api GET "/api/v1/scans/$SCAN"
[ "$(jfield retries)" -ge 1 ] || fail "no retry recorded: $(body)"
[ "$(jfield steps_done)" = "$(jfield steps_total)" ] || fail "incomplete: $(body)"
ok "camera timeout retried ($(jfield retries)), scan completed"
stop_btfd

conf "$T/l.conf" 0.01 "fault = camera.lost@5"
start_btfd "$T/l.conf"
submit '{"sample": "lost"}'
L=$SCAN
wait_state "$L" failed 60
api GET "/api/v1/scans/$L"
MSG=$(jfield message)
SD=$(jfield steps_done)
[ "$SD" = 4 ] || fail "lost at shot 5: $SD steps recorded, expected 4: $(body)"
[ "$(jfield has_result)" = false ] || fail "failed scan has a result"
[ -n "$MSG" ] || fail "no failure message"
NF=$(ls "$T/state/scans/$L/frames" | grep -c '^s[0-9]*\.exr$' || true)
[ "$NF" -ge 4 ] || fail "frames not kept: $NF"
echo "failure message: $MSG"
api GET /health
expect 200 "health after a lost device"
api GET /api/v1/rig
expect 200 rig
grep -q '"last_error":"[^"]' "$T/resp" || fail "rig health shows no error: $(body)"
submit '{"sample": "lost2"}'
wait_state "$SCAN" failed 60
ok "lost camera failed the scan at step 4 with frames kept; daemon serving"
stop_btfd

# The dome lost mid-scan (light.lost@5): the scan fails and its LEDs-off at
# the end cannot be confirmed, so the dome may be lit. btfd raises the
# alarm, starts no scan while it holds, and keeps turning the dome off (a
# fresh rig open each try) until the dome confirms; the queued scan runs
# only after that.
conf "$T/d.conf" 0.01 "fault = light.lost@5"
start_btfd "$T/d.conf"
submit '{"sample": "dome-lost"}'
DL=$SCAN
submit '{"sample": "after", "n_s": 4}'
AFTER=$SCAN
wait_state "$DL" failed 60
for i in $(seq 1 100); do grep -q "confirmed its LEDs off" "$LOG" && break; sleep 0.1; done
grep -q "ALARM: the dome may be lit (scan $DL: LEDs off not confirmed" "$LOG" \
  || fail "no alarm for an unconfirmed LEDs-off"
grep -q "the dome confirmed its LEDs off (try 1): alarm cleared" "$LOG" \
  || fail "the dome was not turned off after the failure"
api GET /metrics
grep -q '^btfd_dome_may_be_lit 0$' "$T/resp" && grep -q '^btfd_dome_off_tries_total 1$' "$T/resp" \
  || fail "metrics after the alarm: $(grep dome "$T/resp")"
check_metrics "$T/resp" || fail "/metrics is not what btfd promises"
api GET /health
grep -q '"status":"ok"' "$T/resp" && grep -q '"alarms":\[\]' "$T/resp" || fail "health: $(body)"
# the next scan started only after the alarm cleared (4 steps: done before
# the re-armed countdown's 5th light op)
wait_state "$AFTER" completed 60
a=$(grep -n "ALARM: the dome may be lit" "$LOG" | head -1 | cut -d: -f1)
c=$(grep -n "confirmed its LEDs off" "$LOG" | head -1 | cut -d: -f1)
s=$(grep -n "scan $AFTER: [0-9]* steps" "$LOG" | head -1 | cut -d: -f1)
[ -n "$a" ] && [ -n "$c" ] && [ -n "$s" ] && [ "$a" -lt "$c" ] && [ "$c" -lt "$s" ] \
  || fail "scan $AFTER started before the dome confirmed off (log lines $a, $c, $s)"
stop_btfd
ok "dome lost: alarm raised, LEDs off retried and confirmed before the next scan"

# A nearly full state directory (a 32 MiB tmpfs, min_free_mb 8): /health
# answers 503 "degraded" with the free space, and ok again once space
# returns. Skipped where this user may not mount.
mkdir -p "$T/small"
if mount -t tmpfs -o size=32m tmpfs "$T/small" 2>/dev/null; then
  EXTRA_MOUNTS="$T/small"
  conf "$T/full.conf" 0.01 "" "min_free_mb = 8"
  launch_btfd "$BTFD" --config "$T/full.conf" --state-dir "$T/small/state" --listen 127.0.0.1:0
  api GET /health
  expect 200 "health with room"
  head -c $((27 * 1024 * 1024)) /dev/zero > "$T/small/filler" 2>/dev/null || true
  api GET /health
  expect 503 "health with the state directory nearly full"
  grep -q '"status":"degraded: the state directory has [0-9.]* MiB free (min_free_mb 8)"' "$T/resp" \
    || fail "degraded health does not say why: $(body)"
  rm -f "$T/small/filler"
  api GET /health
  expect 200 "health once space returned"
  ok "a nearly full state directory: /health 503 degraded, then ok once space returned"

  # The disk fills during a scan: the scan ends failed in the API (never
  # "running"), its end reaches the store once space returns (held in
  # memory meanwhile, /health degraded), and a restart finds it failed,
  # not resumable.
  submit '{"sample": "fills", "n_s": 16, "noise_seed": 3}'
  FS=$SCAN
  wait_steps "$FS" 1 60
  head -c $((40 * 1024 * 1024)) /dev/zero > "$T/small/filler" 2>/dev/null || true
  for i in $(seq 1 200); do
    api GET "/api/v1/scans/$FS"
    [ "$(jfield state)" = failed ] && break
    sleep 0.1
  done
  [ "$(jfield state)" = failed ] || fail "a scan on a full disk: $(body)"
  echo "on the full disk: $(jfield message)"
  api GET /health
  expect 503 "health on a full disk"
  rm -f "$T/small/filler"
  for i in $(seq 1 50); do api GET /health; [ "$CODE" = 200 ] && break; sleep 0.1; done
  expect 200 "health once the disk has room again"
  stop_btfd
  launch_btfd "$BTFD" --config "$T/full.conf" --state-dir "$T/small/state" --listen 127.0.0.1:0
  api GET "/api/v1/scans/$FS"
  [ "$(jfield state)" = failed ] && [ "$(jfield resumes)" = 0 ] \
    || fail "after the restart the full-disk scan reads: $(body)"
  stop_btfd
  umount "$T/small" && EXTRA_MOUNTS=""
  ok "the disk filled during scan $FS: failed in the API and, once space returned, in the store"
else
  echo "skipped: cannot mount a tmpfs here"
fi
