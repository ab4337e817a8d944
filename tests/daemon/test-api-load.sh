#!/bin/bash
# test-api-load.sh — 50 clients polling a scan's status while it runs (wrk,
# 50 connections, keep-alive) do not cost the scan a frame: every step is
# recorded with its spool file, the solver queue never overflowed, every
# poll was answered 200, and the result still matches the ground truth.
# Prints the status requests per second it measured.
. "$(dirname "$0")/lib.sh"
command -v wrk > /dev/null || { echo "wrk not installed (scripts/deps installs it)"; exit 77; }

conf "$T/btfd.conf" 0.1
start_btfd "$T/btfd.conf"
submit '{"sample": "busy", "n_s": 24}'
ID=$SCAN
wait_state "$ID" running 60
wait_steps "$ID" 1 30
nice wrk -t2 -c50 -d4s --latency "$URL/api/v1/scans/$ID" > "$T/wrk.txt" 2>&1 || fail "wrk: $(cat "$T/wrk.txt")"
api GET "/api/v1/scans/$ID"
[ "$(jfield state)" = running ] || fail "the scan ended before the load did; slow the clock"
OVF=$(sed -n 's/.*"overflows":\([0-9]*\).*/\1/p' "$T/resp")
[ "$OVF" = 0 ] || fail "solver queue overflowed under load: $(body)"
wait_state "$ID" completed 120
api GET "/api/v1/scans/$ID"
TOTAL=$(jfield steps_total)
[ "$(jfield steps_done)" = "$TOTAL" ] && [ "$(jfield frames_done)" = $((TOTAL * 3)) ] \
  || fail "frames lost under load: $(body)"
NF=$(ls "$T/state/scans/$ID/frames" | grep -c '^s[0-9]*\.exr$')
[ "$NF" = "$TOTAL" ] || fail "$NF spool frames for $TOTAL steps"
grep -q 'Non-2xx' "$T/wrk.txt" && fail "some polls were not 200: $(cat "$T/wrk.txt")"
grep -q 'Socket errors' "$T/wrk.txt" && fail "socket errors: $(cat "$T/wrk.txt")"
"$TRUTH" truth "$T/state/scans/$ID/result.exr" tiny leather 1 0.15 || fail "truth"
RPS=$(sed -n 's/^Requests\/sec: *\([0-9.]*\).*/\1/p' "$T/wrk.txt")
echo "status polls during the scan: $RPS requests/s (wrk -t2 -c50, same 2-vCPU machine)"
grep -A4 'Latency Distribution' "$T/wrk.txt" || true
ok "50 pollers, $TOTAL steps, none dropped"
stop_btfd
