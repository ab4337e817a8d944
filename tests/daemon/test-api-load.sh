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

# Connection exhaustion before authentication (issue 19, item 9): 500 idle
# connections and 300 slow ones (a byte every 2 s) from one address
# (127.0.0.1) take only that address's share (max_connections_per_ip), so
# another client (source 127.0.0.2) gets /health and a running scan's
# status within 1 s each, and the scan completes. The attacker is a child
# process stopped by its PID.
start_btfd "$T/btfd.conf"
submit '{"sample": "besieged", "n_s": 12}'
ID=$SCAN
wait_state "$ID" running 60
PORT=${URL##*:}
python3 - "$PORT" > "$T/siege.txt" 2>&1 <<'PY' &
import socket, sys, time
port = int(sys.argv[1])
idle, slow = [], []
for i in range(800):
    try:
        s = socket.create_connection(("127.0.0.1", port), timeout=2)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\0" * 8)
        (idle if i < 500 else slow).append(s)
        if i >= 500:
            s.send(b"G")
    except OSError:
        pass
print("opened", len(idle) + len(slow), flush=True)
t0 = time.time()
while time.time() - t0 < 8:
    time.sleep(2)
    for s in slow:
        try:
            s.send(b"E")
        except OSError:
            pass
PY
SIEGE=$!
EXTRA_PIDS="$EXTRA_PIDS $SIEGE"
for i in $(seq 1 50); do grep -q opened "$T/siege.txt" && break; sleep 0.1; done
for u in /health "/api/v1/scans/$ID"; do
  t=$(curl -s --interface 127.0.0.2 -o "$T/resp" -w '%{http_code} %{time_total}' --max-time 5 "$URL$u")
  code=${t% *} secs=${t#* }
  [ "$code" = 200 ] && awk -v s="$secs" 'BEGIN{exit !(s < 1)}' \
    || fail "GET $u under siege from another address: HTTP $code in $secs s ($(cat "$T/siege.txt"))"
done
# the siege ends by itself (8 s); this shell's own curl is 127.0.0.1's
wait "$SIEGE" 2>/dev/null || true
wait_state "$ID" completed 120
api GET "/api/v1/scans/$ID"
[ "$(jfield steps_done)" = "$(jfield steps_total)" ] || fail "the besieged scan lost steps: $(body)"
stop_btfd
ok "800 idle and slow connections from one address: /health and status answered in < 1 s from another, scan completed ($(cat "$T/siege.txt"))"
