#!/bin/bash
# test-api-fallback.sh — the fallback extension through btfd as a real
# process (docs/quality.md): a sample from the outside generator, which the
# leather basis cannot explain, scanned without and with `fallback =
# arc:5`. With it, the default schedule's frames read "sample outside the
# basis", so the scan goes on with the arcs' steps: the decision is in a
# "fallback" event, fallback.json, the status, the result's quality and the
# completed message, and the result against the sample's own truth (btf
# score) must be clearly better than the default scan's. An in-class
# leather is not extended. A tight budget ends the extension inside it, and
# the extension's estimate is calibrated at each budget's cut.
# Then a kill -9 in the middle of the extension, and a restart with the
# fallback turned off in the config: the restarted scan keeps the decision
# on record, takes the rest of the fallback's steps, and its result equals
# the uninterrupted scan's. $4 is btf.
. "$(dirname "$0")/lib.sh"
BTF=$4
command -v python3 >/dev/null || { echo "python3 not installed"; exit 77; }

"$BTF" synth --generator outside --preset tiny --class outside-a --count 1 --out "$T/oa" \
  >/dev/null 2>&1 || fail "btf synth --generator outside"
OA="$T/oa/outside-a-00.btf.d"
OPTS='"n_s": 12, "noise_seed": 3'
score() { # score RESULT TRUTH -> log-RMSE
  "$BTF" score "$1" --truth "$2" > "$T/score.txt" || fail "btf score $1"
  sed -n 's/.*log-RMSE \([0-9.]*\),.*/\1/p' "$T/score.txt" | head -1
}

# the default scan alone: what the fallback must beat
conf "$T/plain.conf" 0 "sim.btf = $OA"
start_btfd "$T/plain.conf"
submit "{\"sample\": \"oa-plain\", $OPTS}"
P=$SCAN
wait_state "$P" completed 120
api GET "/api/v1/scans/$P"
[ "$(jfield steps_total)" = 12 ] || fail "the plain scan's steps: $(body)"
LP=$(score "$T/state/scans/$P/result.exr" "$OA")
ok "outside-a, default schedule only: 12 steps, log-RMSE $LP"
stop_btfd

conf "$T/fb.conf" 0 "sim.btf = $OA"
cat >> "$T/fb.conf" <<EOC
fallback = arc:5
fallback_budget = 50
EOC
start_btfd "$T/fb.conf"
submit "{\"sample\": \"oa-fb\", $OPTS}"
F=$SCAN
timeout 180 curl -s -N "$URL/api/v1/scans/$F/events" > "$T/events.txt" &
EV=$!
EXTRA_PIDS="$EXTRA_PIDS $EV"
wait_state "$F" completed 180
for i in $(seq 1 100); do grep -q '"state":"completed"' "$T/events.txt" && break; sleep 0.05; done
kill "$EV" 2>/dev/null || true
grep -q '^event: fallback' "$T/events.txt" && grep -q '"extend":true' "$T/events.txt" &&
  grep -q '"stage":"extend"' "$T/events.txt" || fail "no fallback events: $(grep -A1 fallback "$T/events.txt")"
FJ="$T/state/scans/$F/fallback.json"
[ -f "$FJ" ] || fail "no fallback.json"
N_ALL=$(python3 -c 'import json,sys; d=json.load(open(sys.argv[1])); assert d["extend"] and d["at"] == 12, d; print(d["n_steps"])' "$FJ") \
  || fail "fallback.json: $(cat "$FJ")"
api GET "/api/v1/scans/$F"
[ "$(jfield steps_total)" = "$N_ALL" ] && [ "$(jfield steps_done)" = "$N_ALL" ] \
  || fail "steps of the extended scan against fallback.json's $N_ALL: $(body)"
body | grep -q 'fallback from step 12 (36 of 36 steps)' || fail "the message: $(body)"
[ -f "$T/state/scans/$F/frames/s$(printf %05d $((N_ALL - 1))).exr" ] || fail "no frame of the last step"
# the added steps light 5 LEDs of one ring each: the union's patterns
python3 - "$T/state/scans/$F/fallback.json" "$T/state" <<'PY' || fail "the fallback schedule's steps"
import json, os, sys
fb = json.load(open(sys.argv[1]))
path = fb["schedule"]
u = json.load(open(path if os.path.isabs(path) else os.path.join(sys.argv[2], path)))
steps = u["steps"][fb["at"]:fb["n_steps"]]
assert len(steps) == fb["n_steps"] - fb["at"] > 0
assert "+arc-5/" in u["code"], u["code"]
for st in steps:
    assert len(u["patterns"][st["pattern"]]) == 5, st
for st in u["steps"][:fb["at"]]:
    assert len(u["patterns"][st["pattern"]]) > 5, st
PY
LF=$(score "$T/state/scans/$F/result.exr" "$OA")
grep -q '^quality: warning' "$T/score.txt" || fail "the extended scan's flags: $(cat "$T/score.txt")"
awk -v f="$LF" -v p="$LP" 'BEGIN{exit !(f < 0.8 * p)}' \
  || fail "the fallback's log-RMSE $LF is not clearly below the default scan's $LP"
ok "outside-a with the fallback: $N_ALL steps, log-RMSE $LF against $LP"
exrheader "$T/state/scans/$F/result.exr" 2>/dev/null | grep -q 'fallback' \
  || fail "the result's metadata has no fallback decision"

# an in-class leather: its frames are explained, so nothing is added
conf "$T/in.conf" 0 "sim.material = leather:99"
cat >> "$T/in.conf" <<EOC
fallback = arc:5
EOC
stop_btfd
start_btfd "$T/in.conf"
submit "{\"sample\": \"in-class\", $OPTS}"
I=$SCAN
wait_state "$I" completed 120
api GET "/api/v1/scans/$I"
[ "$(jfield steps_total)" = 12 ] || fail "the in-class leather was extended: $(body)"
python3 -c 'import json,sys; d=json.load(open(sys.argv[1])); assert not d["extend"] and d["n_steps"] == 12, d' \
  "$T/state/scans/$I/fallback.json" || fail "in-class fallback.json: $(cat "$T/state/scans/$I/fallback.json")"
ok "in-class leather: checked after 12 steps, not extended"
stop_btfd

# a tight budget: the extension ends inside it
conf "$T/tight.conf" 0 "sim.btf = $OA"
cat >> "$T/tight.conf" <<EOC
fallback = arc:5
fallback_budget = 1.6
EOC
start_btfd "$T/tight.conf"
submit "{\"sample\": \"oa-tight\", $OPTS}"
B=$SCAN
wait_state "$B" completed 180
api GET "/api/v1/scans/$B"
done_b=$(jfield steps_done)
[ "$done_b" -gt 12 ] && [ "$done_b" -lt "$N_ALL" ] || fail "the tight budget ran $done_b steps: $(body)"
body | grep -q '"stop_reason":"fallback: rig-time budget' || fail "no budget reason: $(body)"
SCHED=$(ls "$T"/state/defaults/*/schedule-*ns12-*.json | head -1)
pred=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["predicted_time_s"])' "$SCHED")
el=$(jfield rig_elapsed_s)
awk -v e="$el" -v p="$pred" 'BEGIN{exit !(e <= 1.6 * p)}' \
  || fail "rig time $el s passed the budget 1.6 x $pred s"
ok "budget 1.6x: $done_b steps, rig time $el s of $(awk -v p="$pred" 'BEGIN{print 1.6*p}') s"
# the extension's estimate is calibrated where the executor cuts it: one
# calibration per budget, its samples fitted on the steps the budget left
# (at 1.6x the dark sample keeps the default's 12 alone; a tighter budget
# never leaves more), at least 12
python3 - "$pred" "$N_ALL" "$T"/state/defaults/*/fallback-arc:5-ns36-p3-b*.json.cal.json <<'PY' \
  || fail "the extension's calibrations: $(ls "$T"/state/defaults/*/)"
import json, re, sys
pred, n_all, files = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
seen = {}
for f in files:
    b = float(re.search(r"-b([0-9.]+)-", f).group(1))
    j = json.load(open(f))
    cut = j["budget_cut"]
    assert abs(cut["rig_time_s"] - b * pred) <= 1e-6 * b * pred, (f, cut, pred)
    assert cut["min_steps"] == 12, cut
    pts = j["points"]
    assert pts[0]["steps"] == n_all, pts[0]
    for p in pts[1:]:
        assert 12 <= p["steps"] <= n_all, p
    seen[b] = [p["steps"] for p in pts[1:]]
# 50x (the first scans), 3x (the in-class leather's default), 1.6x
assert sorted(seen) == [1.6, 3, 50], seen
assert seen[50] == [n_all] * 3, seen
assert min(seen[1.6]) == 12 and max(seen[1.6]) < n_all, seen
assert all(a <= b for a, b in zip(seen[1.6], seen[3])), seen
print("calibration steps per budget:", seen)
PY
stop_btfd

# kill -9 in the middle of the extension, on a slower clock
conf "$T/slow.conf" 0.02 "sim.btf = $OA"
cat >> "$T/slow.conf" <<EOC
fallback = arc:5
fallback_budget = 50
EOC
start_btfd "$T/slow.conf"
submit "{\"sample\": \"oa-kill\", $OPTS}"
K=$SCAN
for i in $(seq 1 1200); do
  api GET "/api/v1/scans/$K"
  [ "$(jfield steps_done)" -ge 16 ] 2>/dev/null && break
  sleep 0.05
done
[ "$(jfield steps_done)" -ge 16 ] || fail "the scan never got 4 steps into the fallback: $(body)"
body | grep -q "\"fallback\":{\"at_step\":12,\"steps_added\":$((N_ALL - 12))}" \
  || fail "no fallback in the live status: $(body)"
cp "$T/state/scans/$K/fallback.json" "$T/fb-before.json"
kill9_btfd
ok "kill -9 at step $(jfield steps_done) of $N_ALL"
# restarted with the fallback turned off since: the decision on record holds
sed 's/^fallback = arc:5$/fallback = none/' "$T/slow.conf" > "$T/slow-none.conf"
! grep -q '^fallback = arc:5$' "$T/slow-none.conf" || fail "the restart config still names the fallback"
start_btfd "$T/slow-none.conf"
wait_state "$K" completed 240
grep -q "$K: resumes the fallback it took" "$LOG" || fail "the resume did not say it keeps the fallback"
cmp -s "$T/fb-before.json" "$T/state/scans/$K/fallback.json" || fail "the decision was taken again"
api GET "/api/v1/scans/$K"
[ "$(jfield steps_done)" = "$N_ALL" ] || fail "the resumed scan's steps: $(body)"
"$TRUTH" compare "$T/state/scans/$K/result.exr" "$T/state/scans/$F/result.exr" 1e-4 \
  || fail "the resumed scan's result differs from the uninterrupted one"
ok "resumed with fallback = none: the decision kept, all $N_ALL steps, result equal to the uninterrupted scan's"

# kill_mid ID: the scan killed 4 steps into its extension; leaves NF, its frame count
kill_mid() {
  wait_steps "$1" 16 60
  kill9_btfd
  NF=$(ls "$T/state/scans/$1/frames" | wc -l)
}
# fails_named ID WHAT: the resume fails, the message names WHAT, no frame is lost
fails_named() {
  wait_state "$1" failed 60
  api GET "/api/v1/scans/$1"
  body | grep -q "$2" || fail "the failed resume does not say '$2': $(body)"
  [ "$(ls "$T/state/scans/$1/frames" | wc -l)" = "$NF" ] || fail "frames of $1 changed"
}
# a fallback.json cut short (a disk that filled, a hand edit): the resume
# must fail with the file named, not resume without the decision
stop_btfd
start_btfd "$T/slow.conf"
submit "{\"sample\": \"oa-torn\", $OPTS}"
TORN=$SCAN
kill_mid "$TORN"
printf '{"extend": true, "at": 1' > "$T/state/scans/$TORN/fallback.json"
start_btfd "$T/slow.conf"
fails_named "$TORN" "fallback.json"
ok "a torn fallback.json: the resume fails and names it, $NF frames kept"

# the extended schedule changed under a scan on record as extended (an
# exposure of an added step): its recorded steps are no longer the file's
submit "{\"sample\": \"oa-changed\", $OPTS}"
CH=$SCAN
kill_mid "$CH"
UNION=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["schedule"])' \
        "$T/state/scans/$CH/fallback.json")
case $UNION in /*) ;; *) UNION="$T/state/$UNION" ;; esac
python3 - "$UNION" <<'PY' || fail "editing the union schedule"
import json, sys
u = json.load(open(sys.argv[1]))
st = u["steps"][-1]
st["exposures_s"] = [2 * e for e in st["exposures_s"]]
json.dump(u, open(sys.argv[1], "w"))
PY
start_btfd "$T/slow.conf"
fails_named "$CH" "has changed since the decision"
ok "the extended schedule edited after the decision: the resume fails and says so, $NF frames kept"
stop_btfd
echo "PASS"
