#!/bin/bash
# test-api-scan.sh — end to end through the REST API: a scan submitted with
# nothing but a sample name runs on the defaults (the tiny preset's basis and
# schedule built on first use), completes, and its downloaded result matches
# the simulated material's ground truth (rendered afresh by the truth
# helper). Also: the event stream, history across a restart, /rig,
# /metrics, /health, and the systemd notifications (READY, STATUS, WATCHDOG,
# STOPPING)
# through a socat notify socket.
. "$(dirname "$0")/lib.sh"

conf "$T/btfd.conf" 0.01
socat -u UNIX-RECV:"$T/notify.sock",unlink-early OPEN:"$T/notify.txt",creat,append &
SOCAT=$!
trap 'kill $SOCAT 2>/dev/null || true; cleanup' EXIT
for i in $(seq 1 100); do [ -S "$T/notify.sock" ] && break; sleep 0.02; done
NOTIFY_SOCKET="$T/notify.sock" WATCHDOG_USEC=400000 start_btfd "$T/btfd.conf"

api GET /health
expect 200 "health"
[ "$(jfield status)" = ok ] || fail "health: $(body)"

submit '{"sample": "hide-1"}'
ID1=$SCAN
[ "$ID1" = s000001 ] || fail "first id $ID1"
# The event stream of the scan, read while it runs (ends at the final state).
timeout 120 curl -s -N "$URL/api/v1/scans/$ID1/events" > "$T/events.txt" &
CURL=$!
wait_state "$ID1" completed 120
wait $CURL || fail "event stream did not end at the final state"
ok "scan $ID1 completed"

api GET "/api/v1/scans/$ID1"
STEPS=$(jfield steps_total)
[ "$STEPS" -gt 0 ] || fail "no steps: $(body)"
[ "$(jfield steps_done)" = "$STEPS" ] || fail "steps_done != steps_total: $(body)"
# tiny: 3 cameras, one merged frame per camera per step
[ "$(jfield frames_done)" = "$((STEPS * 3))" ] || fail "frames_done: $(body)"
[ "$(jfield has_result)" = true ] || fail "has_result: $(body)"
[ "$(jfield progress)" = 1.0 ] || fail "progress: $(body)"
case "$(jfield backends)" in *camera=sim*) ;; *) fail "backends: $(body)" ;; esac
RIG=$(jfield rig_elapsed_s)
awk "BEGIN{exit !($RIG > 0)}" || fail "rig time $RIG"
NFR=$(ls "$T/state/scans/$ID1/frames" | grep -c '^s[0-9]*\.exr$')
[ "$NFR" = "$STEPS" ] || fail "$NFR spool frames for $STEPS steps"
ok "history: $STEPS steps, $((STEPS * 3)) frames, rig time $RIG s"

grep -q '^event: status' "$T/events.txt" || fail "no status event"
NEV=$(grep -c '^event: frame' "$T/events.txt")
[ "$NEV" = "$STEPS" ] || fail "$NEV frame events for $STEPS steps"
grep -q '"state":"completed"' "$T/events.txt" || fail "no completed event"
ok "event stream: status, $NEV frame events, final state"

CODE=$(curl -s -o "$T/result.exr" -w '%{http_code}' "$URL/api/v1/scans/$ID1/result")
[ "$CODE" = 200 ] || fail "result download: $CODE"
cmp -s "$T/result.exr" "$T/state/scans/$ID1/result.exr" || fail "downloaded result differs"
[ "$(head -c 4 "$T/result.exr" | od -An -tx1 | tr -d ' ')" = 762f3101 ] || fail "not an EXR"
"$TRUTH" truth "$T/result.exr" tiny leather 1 0.15 || fail "result against ground truth"
ok "result matches the ground truth"

CODE=$(curl -s -o "$T/p.png" -w '%{http_code}' "$URL/api/v1/scans/$ID1/preview.png")
[ "$CODE" = 200 ] || fail "preview: $CODE"
[ "$(head -c 4 "$T/p.png" | od -An -tx1 | tr -d ' ')" = 89504e47 ] || fail "preview not PNG"
# ETag: the same file again is 304 with no body; another version (the
# preview replaced by rename, as the solver does) is 200 with a new tag
CODE=$(curl -s -D "$T/h1" -o /dev/null -w '%{http_code}' "$URL/api/v1/scans/$ID1/preview.png")
TAG=$(tr -d '\r' < "$T/h1" | sed -n 's/^ETag: //p')
[ "$CODE" = 200 ] && [ -n "$TAG" ] || fail "preview: $CODE, ETag '$TAG'"
CODE=$(curl -s -D "$T/h2" -o "$T/p2" -w '%{http_code}' -H "If-None-Match: $TAG" "$URL/api/v1/scans/$ID1/preview.png")
[ "$CODE" = 304 ] && [ ! -s "$T/p2" ] || fail "preview with its own ETag: $CODE, $(wc -c < "$T/p2") bytes"
cp "$T/state/scans/$ID1/preview.png" "$T/pp.tmp" && mv "$T/pp.tmp" "$T/state/scans/$ID1/preview.png"
CODE=$(curl -s -D "$T/h3" -o "$T/p3" -w '%{http_code}' -H "If-None-Match: $TAG" "$URL/api/v1/scans/$ID1/preview.png")
TAG3=$(tr -d '\r' < "$T/h3" | sed -n 's/^ETag: //p')
[ "$CODE" = 200 ] && [ "$TAG3" != "$TAG" ] && cmp -s "$T/p3" "$T/p.png" \
  || fail "a replaced preview with the old ETag: $CODE, tag $TAG3 (was $TAG)"
CODE=$(curl -s -o /dev/null -w '%{http_code}' -H "If-None-Match: $TAG3" "$URL/api/v1/scans/$ID1/result")
[ "$CODE" = 200 ] || fail "the result with the preview's ETag: $CODE"
ok "preview and result: ETag, 304 for the same version, 200 for a new one"

# the console's routes (daemon/view.c, console.c): their refusals; the
# browser test (tests/console) checks their pictures against the judge
api GET "/api/v1/scans/$ID1/render?led=0&cam=0&rot=0"
expect 200 "render"
grep -qi '^X-Btf-Exposure: [0-9]' "$T/hdrs" || fail "render without X-Btf-Exposure"
for q in 'cam=0&rot=0' 'led=24&cam=0&rot=0' 'led=-1&cam=0&rot=0' 'led=0&cam=3&rot=0' \
         'led=0&cam=0&rot=4' 'led=x&cam=0&rot=0' 'led=0&cam=0&rot=0&of=both' \
         'led=0&cam=0&rot=0&exposure=0' 'led=0&cam=0&rot=0&ev=99'; do
  api GET "/api/v1/scans/$ID1/render?$q"
  expect 400 "render?$q"
  grep -q '"invalid_argument"' "$T/resp" || fail "render?$q: $(body)"
done
api POST "/api/v1/scans/$ID1/render" '{}'
expect 405 "POST render"
api GET "/api/v1/scans/s999999/view"
expect 404 "view of an unknown scan"
api GET "/api/v1/scans/$ID1/view"
expect 200 "view"
grep -q '"n_led":24' "$T/resp" && grep -q '"truth":true' "$T/resp" || fail "view: $(body)"
api GET "/api/v1/scans/$ID1/log"
expect 200 "log"
grep -q '"type":"quality"' "$T/resp" || fail "the log has no quality event: $(body | head -c 300)"
# the truth known, a sample from hardware's point of view: the truth file gone
mv "$T/state/scans/$ID1/truth" "$T/truth.saved"
touch "$T/state/scans/$ID1/result.exr"  # a new version: the viewer reads it again
api GET "/api/v1/scans/$ID1/score"
expect 409 "score without a truth"
grep -q '"no_truth"' "$T/resp" || fail "score without a truth: $(body)"
api GET "/api/v1/scans/$ID1/render?led=0&cam=0&rot=0&of=truth"
expect 409 "truth picture without a truth"
mv "$T/truth.saved" "$T/state/scans/$ID1/truth"
CODE=$(curl -s --path-as-is -o "$T/resp" -w '%{http_code}' "$URL/console/../btfd.db")
[ "$CODE" = 404 ] || fail "console traversal: $CODE"
CODE=$(curl -s -D "$T/hdrs" -o "$T/resp" -w '%{http_code}' "$URL/")
[ "$CODE" = 200 ] && grep -qi "^Content-Security-Policy: default-src 'none'" "$T/hdrs" \
  || fail "console: $CODE, $(tr -d '\r' < "$T/hdrs" | tr '\n' '|')"
ok "console routes: render's bad arguments 400, no truth 409, traversal 404, CSP on /"
# the cameras one by one: three of them, each with the same frames (a
# simulated shot takes every camera), summing to the total
api GET /api/v1/rig
expect 200 rig
python3 - "$T/resp" <<'PY' || fail "per-camera counters: $(body)"
import json, sys
h = json.load(open(sys.argv[1]))["health"]
per = h["cameras"]
assert [c["camera"] for c in per] == [0, 1, 2], per
assert sum(c["frames"] for c in per) == h["camera_counters"]["frames"] > 0, per
assert len({c["frames"] for c in per}) == 1, per
PY
api GET /metrics
expect 200 metrics
for c in 0 1 2; do
  grep -q "^btfd_rig_camera_frames_by_camera_total{camera=\"$c\"} [1-9]" "$T/resp" \
    || fail "no per-camera frames for camera $c in /metrics"
done
ok "per-camera counters in /api/v1/rig and /metrics"

api GET /api/v1/rig
expect 200 rig
grep -q '"simulated":true' "$T/resp" || fail "rig health: $(body)"
api GET /metrics
expect 200 metrics
grep -q '^btfd_scans{state="completed"} 1$' "$T/resp" || fail "metrics: $(body)"
grep -q "^btfd_frames_stored $((STEPS * 3))\$" "$T/resp" || fail "metrics frames: $(body)"
api GET /api/v1/scans
grep -q "\"id\":\"$ID1\"" "$T/resp" || fail "list"

# History survives a restart.
stop_btfd
grep -q READY=1 "$T/notify.txt" || fail "no READY=1 notification"
grep -q "STATUS=scan $ID1" "$T/notify.txt" || fail "no STATUS with the scan's progress"
grep -q STOPPING=1 "$T/notify.txt" || fail "no STOPPING=1 notification"
# WatchdogSec=0.4 s: pings at 0.2 s; the scan took several seconds
[ "$(grep -o WATCHDOG=1 "$T/notify.txt" | wc -l)" -ge 5 ] || fail "too few WATCHDOG=1 pings"
ok "sd_notify READY, STATUS, WATCHDOG, STOPPING"
start_btfd "$T/btfd.conf"
api GET "/api/v1/scans/$ID1"
[ "$(jfield state)" = completed ] && [ "$(jfield steps_done)" = "$STEPS" ] \
  && [ "$(jfield rig_elapsed_s)" = "$RIG" ] || fail "history after restart: $(body)"
# The defaults are cached: a second scan does not train again.
submit '{"sample": "hide-2"}'
wait_state "$SCAN" completed 60
[ "$(grep -c 'first use: training the default basis' "$LOG")" = 1 ] \
  && [ "$(grep -c 'first use: training the log basis' "$LOG")" = 1 ] || fail "defaults built twice"
ok "history and cached defaults survive a restart"
stop_btfd
