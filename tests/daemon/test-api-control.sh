#!/bin/bash
# test-api-control.sh — job control through the REST API on the simulated
# rig: pause and resume, stop (clean end with a result), abort (frames
# kept, no result), commands invalid in the state (409), a queue of three
# with a move, clearing the queue, aborting a queued scan, and batches: one
# with a start time in the future (held until then), one whose start was
# missed with policy skip (failed, never run) and one with policy run.
. "$(dirname "$0")/lib.sh"

conf "$T/btfd.conf" 0.02 "" "batch_grace_s = 60"
start_btfd "$T/btfd.conf"

# -- pause / resume
submit '{"sample": "p1"}'
P=$SCAN
wait_steps "$P" 2 90
api POST "/api/v1/scans/$P/pause" '{}'
expect 202 pause
wait_state "$P" paused 20
api GET "/api/v1/scans/$P"
N1=$(jfield steps_done)
TOTAL=$(jfield steps_total)
sleep 1
api GET "/api/v1/scans/$P"
[ "$(jfield state)" = paused ] && [ "$(jfield steps_done)" = "$N1" ] \
  || fail "paused scan moved on: $N1 -> $(body)"
api POST "/api/v1/scans/$P/pause" '{}'
expect 409 "pause while paused"
grep -q '"code":"conflict"' "$T/resp" || fail "409 body: $(body)"
api POST "/api/v1/scans/$P/resume"
expect 202 resume
wait_state "$P" completed 60
api GET "/api/v1/scans/$P"
[ "$(jfield steps_done)" = "$TOTAL" ] || fail "after resume: $(body)"
api POST "/api/v1/scans/$P/resume"
expect 409 "resume a completed scan"
ok "pause at $N1/$TOTAL steps, resume, complete; invalid commands are 409"

# -- stop: a clean end, result from the frames so far
submit '{"sample": "st1"}'
S=$SCAN
wait_steps "$S" 3 30
api POST "/api/v1/scans/$S/stop"
expect 202 stop
wait_state "$S" stopped 30
api GET "/api/v1/scans/$S"
SD=$(jfield steps_done)
[ "$SD" -ge 3 ] && [ "$SD" -lt "$TOTAL" ] || fail "stop: steps $SD of $TOTAL"
[ "$(jfield has_result)" = true ] || fail "stopped scan has no result: $(body)"
api GET "/api/v1/scans/$S/result"
expect 200 "stopped scan's result"
ok "stop after $SD steps keeps a result"

# -- a rig-time budget: the scan ends, solved and completed, within it and
# not much before it: another step of its own mean (after the first, which
# holds the homing) would have passed it
submit '{"sample": "bud1"}'
S=$SCAN
wait_state "$S" completed 60
api GET "/api/v1/scans/$S"
FULL=$(jfield rig_elapsed_s)
BUDGET=$(awk -v f="$FULL" 'BEGIN { printf "%.0f", f / 2 }')
submit "{\"sample\": \"bud2\", \"budget_s\": $BUDGET}"
S=$SCAN
wait_state "$S" completed 60
api GET "/api/v1/scans/$S"
BD=$(jfield steps_done)
BT=$(jfield rig_elapsed_s)
grep -q '"stop_reason":"rig-time budget' "$T/resp" && [ "$(jfield has_result)" = true ] \
  || fail "budget: $(body)"
awk -v t="$BT" -v n="$BD" -v b="$BUDGET" -v f="$FULL" -v m="$TOTAL" \
  'BEGIN { exit !(n >= 2 && t <= b && t + 2 * f / m > b) }' \
  || fail "budget $BUDGET s: $BD steps in $BT s (must end within it, and not a step early)"
[ "$BD" -lt "$TOTAL" ] || fail "budget: every step ran"
for b in 0 -5 '"60"' 1e9; do
  api POST /api/v1/scans "{\"sample\": \"bud3\", \"budget_s\": $b}"
  expect 400 "budget_s $b"
done
ok "budget $BUDGET s of a $FULL s scan: completed after $BD of $TOTAL steps, $BT s of rig time; bad budgets 400"

# refused FIELD SAMPLE VALUE...: each value of FIELD in a submit is a 400
# whose message names the field
refused() {
  local field=$1 sample=$2 b
  shift 2
  for b in "$@"; do
    api POST /api/v1/scans "{\"sample\": \"$sample\", \"$field\": $b}"
    expect 400 "$field $b"
    grep -q "'$field'" "$T/resp" || fail "$field $b: the field is not named: $(body)"
  done
}

# -- a scan's own code: its schedule is built for it on the same basis (a
# code is no reason to train again), and a scan that names none keeps the
# one btfd had when it was submitted
api GET "/api/v1/scans/$S"
grep -q '"options":{[^}]*"code":"smatrix"' "$T/resp" || fail "the default code is not fixed at submit: $(body)"
submit '{"sample": "code1", "code": "arc:3", "n_s": 10}'
S=$SCAN
wait_state "$S" completed 90
api GET "/api/v1/scans/$S"
[ "$(jfield steps_total)" = 10 ] || fail "code arc:3, n_s 10: $(body)"
grep -q "schedule .*/schedule-arc:3-ns10-[0-9a-f]*\.json: 10 steps" "$LOG" || fail "no arc:3 schedule built"
[ "$(grep -c 'first use: training the default basis' "$LOG")" = 1 ] || fail "a code trained the basis again"
refused code code2 '"bogus"' '"arc:0"' '3' '""'
api POST /api/v1/scans '{"sample": "code3", "code": "arc:3", "n_s": 100000}'
expect 400 "n_s beyond the arc:3 candidates"
grep -q "patterns of arc:3" "$T/resp" || fail "n_s against arc:3: $(body)"
ok "code arc:3 per scan: 10 steps on the same basis; bad codes and n_s beyond its candidates 400"

# -- a scan's own rotations: its schedule visits only those (read from the
# schedule file it ran), on the same basis
submit '{"sample": "rot1", "rotations": [1, 3], "n_s": 8}'
S=$SCAN
wait_state "$S" completed 90
api GET "/api/v1/scans/$S"
[ "$(jfield steps_total)" = 8 ] || fail "rotations [1, 3], n_s 8: $(body)"
RS=$(sed -n 's/.*schedule \(.*\/schedule-smatrix-ns8-ra-[0-9a-f]*\.json\): 8 steps.*/\1/p' "$LOG" | head -1)
[ -n "$RS" ] && [ -f "$RS" ] || fail "no schedule built for rotations 1 and 3 (mask a)"
python3 - "$RS" <<'PY' || fail "the schedule visits other rotations: $RS"
import json, sys
steps = json.load(open(sys.argv[1]))["steps"]
rots = {s["rotation"] for s in steps}
assert len(steps) == 8 and rots <= {1, 3} and rots == {1, 3}, rots
PY
[ "$(grep -c 'first use: training the default basis' "$LOG")" = 1 ] || fail "rotations trained the basis again"
refused rotations rot2 '[]' '[4]' '[-1]' '[1, 1]' '"1,3"' '[1.5]'
api POST /api/v1/scans '{"sample": "rot3", "rotations": [0], "n_s": 40}'
expect 400 "n_s beyond one rotation's patterns"
grep -q "1 rotations x 31 patterns" "$T/resp" || fail "n_s against one rotation: $(body)"
ok "rotations [1, 3] per scan: an 8-step schedule on those two only; bad rotations and n_s beyond them 400"

# -- abort: frames kept, no result
submit '{"sample": "ab1"}'
A=$SCAN
wait_steps "$A" 2 30
api POST "/api/v1/scans/$A/abort"
expect 202 abort
wait_state "$A" aborted 30
api GET "/api/v1/scans/$A"
AD=$(jfield steps_done)
[ "$(jfield has_result)" = false ] || fail "aborted scan has a result"
NF=$(ls "$T/state/scans/$A/frames" | grep -c '^s[0-9]*\.exr$' || true)
[ "$NF" -ge "$AD" ] && [ "$AD" -ge 2 ] || fail "abort: $NF spool frames, $AD recorded"
api GET "/api/v1/scans/$A/result"
expect 409 "result of an aborted scan"
ok "abort after $AD steps: frames kept, no result (409)"

# -- a queue of three, with a move
submit '{"sample": "q1"}'; Q1=$SCAN
wait_state "$Q1" running 20
submit '{"sample": "q2"}'; Q2=$SCAN
submit '{"sample": "q3"}'; Q3=$SCAN
api GET /api/v1/queue
grep -q "\"order\":\[\"$Q2\",\"$Q3\"\],\"running\":\"$Q1\"" "$T/resp" || fail "queue order: $(body)"
api POST /api/v1/queue/move "{\"id\": \"$Q3\", \"position\": 0}"
expect 200 move
grep -q "\"order\":\[\"$Q3\",\"$Q2\"\]" "$T/resp" || fail "after move: $(body)"
api POST /api/v1/queue/move "{\"id\": \"$Q1\", \"position\": 0}"
expect 409 "move the running scan"
api POST /api/v1/queue/move '{"id": "s999999", "position": 0}'
expect 404 "move an unknown scan"
wait_state "$Q2" completed 90
api GET "/api/v1/scans/$Q3"
[ "$(jfield state)" = completed ] || fail "q3 not done before q2: $(body)"
L1=$(grep -n "scan $Q1 (sample" "$LOG" | cut -d: -f1)
L3=$(grep -n "scan $Q3 (sample" "$LOG" | cut -d: -f1)
L2=$(grep -n "scan $Q2 (sample" "$LOG" | cut -d: -f1)
[ "$L1" -lt "$L3" ] && [ "$L3" -lt "$L2" ] || fail "run order not q1 q3 q2"
ok "queue of three ran in order q1, q3, q2 after the move"

# -- clear, and abort while queued
submit '{"sample": "c1"}'; C1=$SCAN
wait_state "$C1" running 20
submit '{"sample": "c2"}'; C2=$SCAN
submit '{"sample": "c3"}'; C3=$SCAN
submit '{"sample": "c4"}'; C4=$SCAN
api POST "/api/v1/scans/$C4/abort"
expect 202 "abort a queued scan"
api GET "/api/v1/scans/$C4"
[ "$(jfield state)" = aborted ] || fail "queued abort: $(body)"
api POST /api/v1/queue/clear
expect 200 clear
[ "$(jfield removed)" = 2 ] || fail "clear: $(body)"
for s in "$C2" "$C3"; do
  api GET "/api/v1/scans/$s"
  [ "$(jfield state)" = aborted ] && [ "$(jfield steps_done)" = 0 ] || fail "cleared $s: $(body)"
done
wait_state "$C1" completed 60
ok "clear removed 2 queued scans, the running one completed"

# -- batches
NOW=$(date +%s)
api POST /api/v1/batches "{\"start_at\": $((NOW + 4)), \"scans\": [{\"sample\": \"b1\"}, {\"sample\": \"b2\", \"n_s\": 12}]}"
expect 202 "batch"
B=$(jfield id)
tr -d '\r' < "$T/hdrs" | grep -qx "Location: /api/v1/batches/$B" || fail "the batch's 202 has no Location"
B1=$(sed -n 's/.*"scans":\["\([^"]*\)","\([^"]*\)"\].*/\1/p' "$T/resp")
B2=$(sed -n 's/.*"scans":\["\([^"]*\)","\([^"]*\)"\].*/\2/p' "$T/resp")
[ -n "$B1" ] && [ -n "$B2" ] || fail "batch reply: $(body)"
sleep 2
api GET "/api/v1/scans/$B1"
[ "$(jfield state)" = queued ] || fail "batch scan started before its time: $(body)"
api GET "/api/v1/batches/$B"
[ "$(jfield state)" = waiting ] || fail "batch state: $(body)"
wait_state "$B2" completed 90
api GET "/api/v1/scans/$B1"
[ "$(jfield state)" = completed ] || fail "b1: $(body)"
START1=$(jfield started_at)
[ "$(date -u -d "$START1" +%s)" -ge "$((NOW + 4))" ] || fail "b1 started at $START1, before $((NOW + 4))"
api GET "/api/v1/scans/$B2"
[ "$(jfield steps_total)" = 12 ] || fail "b2's n_s = 12 not used: $(body)"
api GET "/api/v1/batches/$B"
[ "$(jfield state)" = started ] || fail "batch state after: $(body)"
ok "batch held until its start time, then ran both scans"

api POST /api/v1/batches "{\"start_at\": $((NOW - 1000)), \"missed\": \"skip\", \"scans\": [{\"sample\": \"late\"}]}"
expect 202 "late batch, skip"
grep -q '"start_at":"' "$T/resp" || fail "batch start_at"
LS=$(sed -n 's/.*"scans":\["\([^"]*\)"\].*/\1/p' "$T/resp")
wait_state "$LS" failed 10
grep -q 'missed' "$T/resp" || fail "missed message: $(body)"
api POST /api/v1/batches "{\"start_at\": \"$(date -u -d @$((NOW - 1000)) +%Y-%m-%dT%H:%M:%SZ)\", \"missed\": \"run\", \"scans\": [{\"sample\": \"late2\"}]}"
expect 202 "late batch, run"
LR=$(sed -n 's/.*"scans":\["\([^"]*\)"\].*/\1/p' "$T/resp")
wait_state "$LR" completed 60
ok "missed start: skip fails the scan, run runs it late"

# the history page by page: following "next" from limit=2 gives every scan
# of the one-page list, newest first, each once; the cursor is checked
api GET "/api/v1/scans?limit=1000"
cp "$T/resp" "$T/all.json"
# walk_pages URL KEY OUT: follows "next" from URL, writing the ids of each
# page's KEY list to OUT in order
walk_pages() {
  local url=$1 i
  : > "$3"
  for i in $(seq 1 50); do
    api GET "$url"
    expect 200 "page $i of $1"
    python3 -c "import json,sys; r=json.load(open(sys.argv[1])); [print(x['id']) for x in r[sys.argv[2]]]; print('NEXT', r['next'] or '')" "$T/resp" "$2" > "$T/page.txt"
    grep -v '^NEXT' "$T/page.txt" >> "$3" || true
    url=$(sed -n 's/^NEXT //p' "$T/page.txt")
    [ -n "$url" ] || break
  done
}
walk_pages "/api/v1/scans?limit=2" scans "$T/pages.txt"
python3 - "$T/all.json" "$T/pages.txt" <<'PY' || fail "paging: $(cat "$T/pages.txt" | tr '\n' ' ')"
import json, sys
want = [x["id"] for x in json.load(open(sys.argv[1]))["scans"]]
got = open(sys.argv[2]).read().split()
assert len(want) >= 5 and got == want, (want, got)
PY
api GET "/api/v1/scans?before=s999999"
expect 404 "before a scan that does not exist"
api GET "/api/v1/scans?before=x;drop"
expect 400 "before that is not a scan id"
ok "history pages: limit=2 and next walk every scan once, newest first ($(wc -l < "$T/pages.txt") scans)"

# the batches page the same way
for i in 1 2 3 4; do
  api POST /api/v1/batches "{\"start_at\": \"2099-01-0${i}T00:00:00Z\", \"scans\": [{\"sample\": \"bp$i\"}]}"
  expect 202 "batch $i"
done
api GET /api/v1/batches
cp "$T/resp" "$T/allb.json"
walk_pages "/api/v1/batches?limit=2" batches "$T/bpages.txt"
python3 - "$T/allb.json" "$T/bpages.txt" <<'PY' || fail "batch paging: $(tr '\n' ' ' < "$T/bpages.txt")"
import json, sys
want = [x["id"] for x in json.load(open(sys.argv[1]))["batches"]]
got = open(sys.argv[2]).read().split()
assert len(want) >= 5 and got == want and want == sorted(want, reverse=True), (want, got)
PY
api GET "/api/v1/batches?before=b999999"
expect 404 "before a batch that does not exist"
api GET "/api/v1/batches?before=s000001"
expect 400 "before that is not a batch id"
ok "batch pages: limit=2 and next walk every batch once, newest first ($(wc -l < "$T/bpages.txt") batches)"
stop_btfd
