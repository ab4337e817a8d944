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

# The same siege from 20 addresses (127.0.0.10..29, 40 connections each:
# under every per-address limit, and 3x max_connections 256 in all): the
# per-address limit cannot help, the connection guard must (daemon/http.c).
# header_timeout_s 2 shuts the slow ones (a byte every 1 s) and the idle
# ones 2 s after they came, and the shedding above 7/8 of max_connections
# frees slots at once, so /health and the status answer within 1 s, while
# the attacker keeps reconnecting what was shut. The metrics count both.
# Without the guard this phase fails: every slot is held and the client is
# refused.
conf "$T/btfd.conf" 0.1 "" "header_timeout_s = 2"
start_btfd "$T/btfd.conf"
submit '{"sample": "besieged-wide", "n_s": 12}'
ID=$SCAN
wait_state "$ID" running 60
PORT=${URL##*:}
python3 - "$PORT" > "$T/siege2.txt" 2>&1 <<'PY' &
import socket, sys, time
port = int(sys.argv[1])
conns = []  # (socket, slow, source)
def connect(i):
    src = "127.0.0.%d" % (10 + i % 20)
    try:
        s = socket.create_connection(("127.0.0.1", port), timeout=1, source_address=(src, 0))
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\0" * 8)
        slow = i % 8 >= 5  # 300 of 800 slow
        if slow:
            s.send(b"G")
        return (s, slow)
    except OSError:
        return None
for i in range(800):
    c = connect(i)
    if c: conns.append(c)
print("opened", len(conns), flush=True)
t0, n_re = time.time(), 0
while time.time() - t0 < 10:
    time.sleep(1)
    keep = []
    for s, slow in conns:
        try:
            s.setblocking(False)
            if s.recv(1) == b"":  # shut by btfd
                raise OSError("closed")
        except BlockingIOError:
            try:
                if slow:
                    s.send(b"E")
                keep.append((s, slow))
                continue
            except OSError:
                pass
        except OSError:
            pass
        s.close()
    # reconnect what the guard shut, as an attacker would
    for i in range(len(keep), 800):
        c = connect(i)
        if c: keep.append(c); n_re += 1
    conns = keep
print("reconnected", n_re, flush=True)
PY
SIEGE=$!
EXTRA_PIDS="$EXTRA_PIDS $SIEGE"
for i in $(seq 1 100); do grep -q opened "$T/siege2.txt" && break; sleep 0.1; done
sleep 1
for u in /health "/api/v1/scans/$ID" /health; do
  t=$(curl -s --interface 127.0.0.2 -o "$T/resp" -w '%{http_code} %{time_total}' --max-time 5 "$URL$u")
  code=${t% *} secs=${t#* }
  [ "$code" = 200 ] && awk -v s="$secs" 'BEGIN{exit !(s < 1)}' \
    || fail "GET $u under a siege from 20 addresses: HTTP $code in $secs s ($(cat "$T/siege2.txt"))"
done
wait "$SIEGE" 2>/dev/null || true
# the deadline alone, without pressure: 5 slowloris connections (a byte
# every 0.5 s) are shut after header_timeout_s 2, and a client that sends
# its request at once on a connection as old is not (it is served)
python3 - "$PORT" > "$T/slow.txt" 2>&1 <<'PY'
import socket, sys, time
port = int(sys.argv[1])
slow = [socket.create_connection(("127.0.0.1", port), timeout=1) for _ in range(5)]
t0 = time.time()
shut_at = [None] * 5
while time.time() - t0 < 6 and None in shut_at:
    for i, s in enumerate(slow):
        if shut_at[i] is not None:
            continue
        try:
            s.send(b"G")
            s.setblocking(False)
            if s.recv(1) == b"":
                shut_at[i] = time.time() - t0
        except BlockingIOError:
            pass
        except OSError:
            shut_at[i] = time.time() - t0
    time.sleep(0.5)
print("shut after", " ".join("%.1f" % x if x is not None else "never" for x in shut_at))
PY
grep -q never "$T/slow.txt" && fail "slowloris connections outlived header_timeout_s 2: $(cat "$T/slow.txt")"
awk '{for (i = 3; i <= NF; i++) if ($i < 1.5 || $i > 4.5) exit 1}' "$T/slow.txt" \
  || fail "slowloris connections shut outside 2 s (+ the guard's and the poll's cadence): $(cat "$T/slow.txt")"
api GET /metrics
check_metrics "$T/resp" || fail "/metrics is not what btfd promises"
grep -q "^btfd_scan_steps_done{scan=\"$ID\"} " "$T/resp" || ! grep -q '^btfd_scan_running 1$' "$T/resp" \
  || fail "a running scan's metrics without its id: $(grep btfd_scan_ "$T/resp")"
SHUT_T=$(sed -n 's/^btfd_http_connections_shut_total{reason="header_timeout"} \([0-9]*\)/\1/p' "$T/resp")
SHUT_P=$(sed -n 's/^btfd_http_connections_shut_total{reason="pressure"} \([0-9]*\)/\1/p' "$T/resp")
[ "${SHUT_T:-0}" -ge 5 ] && [ "${SHUT_P:-0}" -gt 0 ] \
  || fail "the guard's counts: header_timeout ${SHUT_T:-none}, pressure ${SHUT_P:-none}"
wait_state "$ID" completed 120
api GET "/api/v1/scans/$ID"
[ "$(jfield steps_done)" = "$(jfield steps_total)" ] || fail "the besieged scan lost steps: $(body)"
stop_btfd
ok "800 idle and slow connections from 20 addresses, reconnecting: /health and status answered in < 1 s, $SHUT_P shut under pressure; 5 slowloris $(cat "$T/slow.txt") s (header_timeout_s 2); scan completed ($(tr '\n' ' ' < "$T/siege2.txt"))"
