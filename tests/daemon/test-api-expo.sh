#!/bin/bash
# test-api-expo.sh — auto exposure through btfd as a real process: a sample
# 100x brighter than the leathers its default schedule was planned from
# (sim.btf, written by the truth helper) saturates its first step, which the
# executor retakes with shorter exposures; the meter then shortens every
# later bracket. Checked from outside the daemon: the spool frames'
# exposures (exrheader), the saturated entries it logs, and the result
# against the scaled material. Then a kill -9 in the middle of that retake
# (the fault shim holds the retake's shot for 4 s, a timeout the executor
# retries): the restarted scan redoes the step, retakes it again, and its
# result equals the uninterrupted scan's. Both complete with a quality
# warning that names the level. Then a sample from the outside generator
# (hard shadows, a quarter of it at the floor), which the leather basis
# cannot explain: it completes, its verdict says so, and its calibrated
# estimate is within 2x of its true log-RMSE; and a fabric, which only the
# estimate catches, live and in the result. $4 is btf.
. "$(dirname "$0")/lib.sh"
BTF=$4
command -v exrheader >/dev/null || { echo "exrheader (openexr) not installed"; exit 77; }

"$TRUTH" scaled tiny leather 1 100 "$T/bright.btf.d" || fail "cannot write the bright sample"
# camera shoot 2 is the first step's first retake (shoot 1 is its bracket)
conf "$T/btfd.conf" 0.02 "sim.btf = $T/bright.btf.d
fault = camera.timeout@2
fault.timeout_s = 4
fault.time_scale = 1"
start_btfd "$T/btfd.conf"
OPTS='"n_s": 12, "noise_seed": 3'
submit "{\"sample\": \"bright\", $OPTS}"
REF=$SCAN
wait_state "$REF" completed 120
ok "reference scan $REF of the 100x brighter sample completed"
# the result names its bases relative to the state directory: no server path
exrheader "$T/state/scans/$REF/result.exr" | grep -v "^file " > "$T/hdr.txt" || fail "exrheader"
grep -q 'log_basis\\*"*:\\*"*defaults/' "$T/hdr.txt" || fail "no state-relative log basis in the meta"
! grep -q "$T" "$T/hdr.txt" || fail "the result's metadata holds a server path: $(grep -o "[^\"]*$T[^\"]*" "$T/hdr.txt" | head -2)"

# the schedule's first step as planned, and as taken
SCHED=$(ls "$T"/state/defaults/*/schedule-*.json | head -1)
planned=$(python3 -c 'import json,sys; print(len(json.load(open(sys.argv[1]))["steps"][0]["exposures_s"]))' "$SCHED")
frame_exps() { # frame_exps FILE -> the frame's exposures, one per line
  exrheader "$1" | sed -n 's/^frame (type string): "\(.*\)"$/\1/p' | sed 's/\\"/"/g' |
    python3 -c 'import json,sys; [print(e) for e in json.loads(sys.stdin.read())["exposures_s"]]'
}
F0="$T/state/scans/$REF/frames/s00000.exr"
taken=$(frame_exps "$F0" | wc -l)
[ "$taken" -gt "$planned" ] || fail "step 0 took $taken exposures, planned $planned: no retake"
# every retake is 8x shorter than the shortest before it
python3 - "$F0" "$planned" <<'PY' || fail "retake exposures are not 8x steps down"
import json, subprocess, sys
h = subprocess.run(["exrheader", sys.argv[1]], capture_output=True, text=True).stdout
line = [l for l in h.splitlines() if l.startswith("frame (type string)")][0]
fr = json.loads(line.split(": ", 1)[1].strip().strip('"').replace('\\"', '"'))
e, n = fr["exposures_s"], int(sys.argv[2])
for k in range(n, len(e)):
    want = max(min(e[:k]) / 8, 50e-6)
    assert abs(e[k] - want) <= 1e-9 * want, (k, e[k], want)
print("retakes", e[n:])
PY
ok "step 0: $planned planned exposures, $taken taken (retakes 8x shorter each)"
# the meter: a later step's first exposure is far shorter than planned
later=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["steps"][5]["exposures_s"][0])' "$SCHED")
got=$(frame_exps "$T/state/scans/$REF/frames/s00005.exr" | head -1)
awk -v g="$got" -v p="$later" 'BEGIN{exit !(g < p / 20)}' \
  || fail "step 5's first exposure $got s is not metered down from the plan's $later s"
ok "step 5 metered: first exposure $got s, planned $later s"
# at most 0.1% of the recorded entries saturated (tiny: 12 steps x 4
# cameras x 8x8x3 entries)
line=$(grep "$REF: completed" "$LOG" | grep -o '[0-9]* retakes, [0-9]* entries left saturated' | tail -1)
[ -n "$line" ] || fail "no retake summary in the log"
nsat=$(echo "$line" | awk '{print $3}')
nret=$(echo "$line" | awk '{print $1}')
total=$((12 * 4 * 8 * 8 * 3))
awk -v s="$nsat" -v t="$total" 'BEGIN{exit !(s <= 0.001 * t)}' || fail "$nsat of $total saturated"
[ "$nret" -ge 1 ] || fail "no retake counted"
ok "$nret retakes, $nsat of $total entries left saturated"
"$TRUTH" truth "$T/state/scans/$REF/result.exr" tiny leather 1 0.3 100 || fail "truth"
ok "result matches the 100x brighter material"
api GET "/api/v1/scans/$REF"
body | grep -q '"message":"quality warning (estimated log-RMSE [0-9.]*): the sample reads [0-9.]*x the training' \
  || fail "no level warning in the completed scan's status: $(body)"
grep -q "$REF: quality: the sample reads" "$LOG" || fail "no quality warning in the log"
"$BTF" score "$T/state/scans/$REF/result.exr" --truth "$T/bright.btf.d" > "$T/score.txt" \
  || fail "btf score"
grep -q '^quality: warning; saturated 0, retakes [1-9]' "$T/score.txt" && grep -q '^warning: the sample reads' "$T/score.txt" \
  || fail "btf score does not print the flags: $(cat "$T/score.txt")"
ok "status, log and btf score carry the level warning"

# kill -9 while the retake's shot is held
submit "{\"sample\": \"bright-kill\", $OPTS}"
K=$SCAN
for i in $(seq 1 400); do
  grep -q "$K: step 0: .* retake 1" "$LOG" && break
  sleep 0.05
done
grep -q "$K: step 0: .* retake 1" "$LOG" || fail "scan $K never retook step 0"
sleep 0.5
api GET "/api/v1/scans/$K"
[ "$(jfield steps_done)" = 0 ] || fail "step 0 recorded before its retake ended: $(body)"
kill9_btfd
ok "kill -9 during step 0's retake"
[ ! -e "$T/state/scans/$K/frames/s00000.exr" ] || fail "a frame of the interrupted step was spooled"
start_btfd "$T/btfd.conf"
wait_state "$K" completed 120
"$TRUTH" compare "$T/state/scans/$K/result.exr" "$T/state/scans/$REF/result.exr" 1e-4 \
  || fail "the resumed scan's result differs from the uninterrupted one"
[ "$(frame_exps "$T/state/scans/$K/frames/s00000.exr" | wc -l)" = "$taken" ] \
  || fail "the redone step 0 took another number of exposures"
q_ref=$("$BTF" score "$T/state/scans/$REF/result.exr" --truth "$T/bright.btf.d" | grep '^quality:')
q_k=$("$BTF" score "$T/state/scans/$K/result.exr" --truth "$T/bright.btf.d" | grep '^quality:')
[ "$q_ref" = "$q_k" ] || fail "the resumed scan's flags differ: '$q_k' against '$q_ref'"
ok "resumed after the kill: step 0 redone with its retakes, result and flags equal the reference"
stop_btfd

"$BTF" synth --generator outside --preset tiny --class outside-b --count 1 --out "$T/ob" \
  >/dev/null 2>&1 || fail "btf synth --generator outside"
conf "$T/ob.conf" 0 "sim.btf = $T/ob/outside-b-00.btf.d"
start_btfd "$T/ob.conf"
submit "{\"sample\": \"outside-b\", $OPTS}"
wait_state "$SCAN" completed 120
api GET "/api/v1/scans/$SCAN"
body | grep -q '"message":"quality warning' || fail "the outside sample completed silently: $(body)"
"$BTF" score "$T/state/scans/$SCAN/result.exr" --truth "$T/ob/outside-b-00.btf.d" > "$T/score.txt"
grep -q '^quality: warning' "$T/score.txt" || fail "no warning verdict: $(cat "$T/score.txt")"
lr=$(sed -n 's/.*log-RMSE \([0-9.]*\),.*/\1/p' "$T/score.txt" | head -1)
est=$(sed -n 's/^estimated log-RMSE \([0-9.]*\) .*/\1/p' "$T/score.txt")
# the failed fit's estimate must say it failed, and by about how much
grep -q '^warning: sample outside the basis: estimated log-RMSE' "$T/score.txt" \
  || fail "the estimate did not flag the failed fit: $(cat "$T/score.txt")"
awk -v a="$est" -v b="$lr" 'BEGIN{exit !(a <= 2 * b && b <= 2 * a)}' \
  || fail "outside-b: estimate $est is not within 2x of the true log-RMSE $lr"
ok "outside sample (log-RMSE $lr against its truth, estimated $est) ends completed with: $(grep '^warning' "$T/score.txt" | head -3 | tr '\n' ' ')"
stop_btfd

# A fabric on the leather basis: nothing clamps or stalls, its brightness is
# the leathers'; only the held-out check, through the schedule's calibrated
# estimate, says the basis does not explain it. The estimate is live (an
# "estimate" event before the result) and the result's; it must land within
# 2x of the log-RMSE btf score measures against the fabric's own truth.
CAL=$(ls "$T"/state/defaults/*/schedule-*ns12-*.json.cal.json 2>/dev/null | head -1)
[ -f "$CAL" ] || fail "no estimate calibration beside the default schedule"
python3 -c 'import json,sys; j=json.load(open(sys.argv[1])); assert j["kind"].startswith("btfd estimate calibration") and j["c"] > 0 and len(j["points"]) == 4 and j["reference_prefixes"][-1]["steps"] == 12' "$CAL" \
  || fail "the calibration file is not what defaults.h says: $(cat "$CAL")"
# a damaged calibration is built again, never used and never silently dropped
head -c 40 "$CAL" > "$CAL.tmp" && mv "$CAL.tmp" "$CAL"
conf "$T/fab.conf" 0.02 "sim.material = fabric:1"
start_btfd "$T/fab.conf"
submit "{\"sample\": \"fabric\", $OPTS}"
timeout 120 curl -s -N "$URL/api/v1/scans/$SCAN/events" > "$T/fab-events.txt" &
EVPID=$!
wait_state "$SCAN" completed 120
kill "$EVPID" 2>/dev/null || true
wait "$EVPID" 2>/dev/null || true
grep -A1 '^event: estimate' "$T/fab-events.txt" | grep -q '"final":false' \
  || fail "no live estimate on the event stream: $(grep -c '^event:' "$T/fab-events.txt") events"
grep -q "$SCAN: live estimate after [0-9]* steps: log-RMSE" "$LOG" || fail "no live estimate in the log"
grep -q "is not a usable estimate calibration: building it again" "$LOG" \
  || fail "the damaged calibration was not rebuilt"
python3 -c 'import json,sys; json.load(open(sys.argv[1]))' "$CAL" || fail "the rebuilt calibration is not JSON"
api GET "/api/v1/scans/$SCAN"
body | grep -q '"message":"quality warning (estimated log-RMSE [0-9.]*): sample outside the basis: estimated log-RMSE' \
  || fail "the fabric completed without the estimate's warning: $(body)"
ok "fabric on the leather basis: $(body | sed -n 's/.*"message":"\([^"]*\)".*/\1/p')"
# the simulated rig keeps the material it rendered (sim.cache): the truth
FT=$(ls -d "$T"/state/sim/fabric-*.btf.d | head -1)
[ -d "$FT" ] || fail "no cached fabric truth under state/sim"
"$BTF" score "$T/state/scans/$SCAN/result.exr" --truth "$FT" > "$T/score.txt" || fail "btf score"
lr=$(sed -n 's/.*log-RMSE \([0-9.]*\),.*/\1/p' "$T/score.txt" | head -1)
est=$(sed -n 's/^estimated log-RMSE \([0-9.]*\) .*/\1/p' "$T/score.txt")
[ -n "$lr" ] && [ -n "$est" ] || fail "btf score gave no log-RMSE or estimate: $(cat "$T/score.txt")"
awk -v a="$est" -v b="$lr" 'BEGIN{exit !(a <= 2 * b && b <= 2 * a)}' \
  || fail "estimate $est is not within 2x of the true log-RMSE $lr"
ok "fabric: estimated log-RMSE $est, true $lr"

# Early stop on the estimate: a target every estimate meets stops the scan
# at the first live estimate, which needs d rows (tiny: d = 32, 3 cameras,
# so step 11 at the earliest); n_s 24 leaves room to see it stop.
submit "{\"sample\": \"fabric-stop\", \"early_stop\": true, \"target_log_rmse\": 50, \"n_s\": 24, \"noise_seed\": 3}"
wait_state "$SCAN" completed 180
api GET "/api/v1/scans/$SCAN"
jfield stop_reason | grep -q "estimated log-RMSE reached the target" \
  || fail "no early stop on the estimate: $(body)"
sd=$(jfield steps_done)
[ "$sd" -ge 11 ] && [ "$sd" -lt 24 ] || fail "stopped after $sd steps (d rows need 11; the schedule has 24)"
ok "early stop on the estimate after $sd of 24 steps: $(jfield stop_reason)"

# Two steps are too few for the held-out check: the scan still completes,
# says why it has no estimate, and its result carries none (never a number
# made up)
submit '{"sample": "two", "n_s": 2, "noise_seed": 3}'
wait_state "$SCAN" completed 120
grep -q "has 2 steps: too few for the held-out check" "$LOG" || fail "no word on the missing estimate"
"$BTF" score "$T/state/scans/$SCAN/result.exr" --truth "$FT" > "$T/score2.txt" || fail "btf score"
grep -q '^estimated log-RMSE: none' "$T/score2.txt" || fail "a 2-step result carries an estimate: $(cat "$T/score2.txt")"
ok "a 2-step scan completes without an estimate, and says so"
stop_btfd

# Early stop on the predicted gain, on a schedule in two turntable passes
# (passes = 2): its first pass visits every rotation, its second walks the
# route back (checked on the file: rotation runs A then A reversed). A
# leather the database does not hold runs once to its end and once with
# stop_gain 0.1: the stopped scan must end before the last step, its reason
# must satisfy the rule with the numbers it names (estimate <= 1.1x the
# full schedule's prediction), and its true log-RMSE (btf score against the
# truth the simulated rig kept) must stay within 1.5x of the full scan's
# (btf eval measures 1.09-1.25x at tiny; docs/quality.md).
# A dead camera (fault camera.dark: from shot 4 on camera 1 reads its black
# level): the scan completes with a warning that names the camera, its
# images are counted and left out of the final fit, and the result stays
# near the same leather's scan with every camera live (against the truth
# the simulated rig kept; with the dark images fitted as zeros it is far off).
conf "$T/dk0.conf" 0.02 "sim.material = leather:98"
start_btfd "$T/dk0.conf"
submit '{"sample": "live", "n_s": 16, "noise_seed": 3}'
LIVE=$SCAN
wait_state "$LIVE" completed 120
stop_btfd
conf "$T/dk.conf" 0.02 "sim.material = leather:98
fault = camera.dark@4:1"
start_btfd "$T/dk.conf"
submit '{"sample": "dark", "n_s": 16, "noise_seed": 3}'
wait_state "$SCAN" completed 120
api GET "/api/v1/scans/$SCAN"
body | grep -q '"message":"quality warning[^"]*camera 1 read dark in 1[0-9] of 16 steps' \
  || fail "the dead camera is not the scan's warning: $(body)"
grep -q "$SCAN: step [0-9]*: camera 1 read dark" "$LOG" || fail "no word on the dead camera in the log"
exrheader "$T/state/scans/$SCAN/result.exr" | grep -q 'dead_images\\*"*:1[0-9]' \
  || fail "the result does not count the dead images"
DT=$(ls -d "$T"/state/sim/leather-*.btf.d | head -1)
l0=$("$BTF" score "$T/state/scans/$LIVE/result.exr" --truth "$DT" | sed -n 's/.*log-RMSE \([0-9.]*\),.*/\1/p' | head -1)
l1=$("$BTF" score "$T/state/scans/$SCAN/result.exr" --truth "$DT" | sed -n 's/.*log-RMSE \([0-9.]*\),.*/\1/p' | head -1)
[ -n "$l0" ] && [ -n "$l1" ] || fail "btf score gave no log-RMSE"
awk -v a="$l1" -v b="$l0" 'BEGIN{exit !(a <= 1.5 * b)}' \
  || fail "with camera 1 dead the result reads log-RMSE $l1, beyond 1.5x the live scan's $l0"
ok "dead camera 1: $(body | sed -n 's/.*"message":"\([^"]*\)".*/\1/p'); log-RMSE $l1 against $l0 with every camera live"
stop_btfd
rm -rf "$T"/state/sim/leather-*.btf.d

conf "$T/p2.conf" 0.02 "sim.material = leather:99"
echo "passes = 2" >> "$T/p2.conf"
start_btfd "$T/p2.conf"
submit '{"sample": "lfull", "n_s": 48, "noise_seed": 3}'
FULL=$SCAN
wait_state "$FULL" completed 180
P2=$(ls "$T"/state/defaults/*/schedule-*-ns48-p2-*.json | head -1)
[ -f "$P2" ] || fail "no two-pass default schedule (schedule-CODE-ns48-p2-BFP.json)"
python3 - "$P2" <<'PY' || fail "the two-pass schedule is not a route and its way back"
import json, sys
st = json.load(open(sys.argv[1]))["steps"]
runs = []
for s in st:
    if not runs or runs[-1] != s["rotation"]:
        runs.append(s["rotation"])
rots = sorted({s["rotation"] for s in st})
n = len(rots)
a = runs[:n]
assert sorted(a) == rots, ("first pass misses rotations", runs)
assert runs == a + a[::-1][1:] or runs == a + a[::-1], ("not back along the route", runs)
print("rotation runs", runs)
PY
submit '{"sample": "lstop", "n_s": 48, "noise_seed": 3, "early_stop": true, "stop_gain": 0.1}'
wait_state "$SCAN" completed 180
api GET "/api/v1/scans/$SCAN"
reason=$(jfield stop_reason)
echo "$reason" | grep -q "the rest would gain < 10%" || fail "no stop on the gain: $(body)"
sd=$(jfield steps_done)
[ "$sd" -ge 11 ] && [ "$sd" -lt 48 ] || fail "stopped after $sd steps of 48"
exrheader "$T/state/scans/$SCAN/result.exr" | grep -q 'predicted_full_log_rmse\\*"*:[0-9]' \
  || fail "the result's quality has no predicted full log-RMSE"
python3 - "$reason" <<'PY' || fail "the stop reason does not satisfy its own rule: $reason"
import re, sys
m = re.search(r"estimated log-RMSE ([0-9.e+-]+), ([0-9.e+-]+) for all 48 steps", sys.argv[1])
e, f = float(m.group(1)), float(m.group(2))
assert e <= 1.1 * f * (1 + 2e-3), (e, f)  # the reason rounds to 3 digits
PY
STOP=$SCAN
MT=$(ls -d "$T"/state/sim/leather-*.btf.d | head -1)
[ -d "$MT" ] || fail "no cached leather truth under state/sim"
lf=$("$BTF" score "$T/state/scans/$FULL/result.exr" --truth "$MT" | sed -n 's/.*log-RMSE \([0-9.]*\),.*/\1/p' | head -1)
ls_=$("$BTF" score "$T/state/scans/$STOP/result.exr" --truth "$MT" | sed -n 's/.*log-RMSE \([0-9.]*\),.*/\1/p' | head -1)
[ -n "$lf" ] && [ -n "$ls_" ] || fail "btf score gave no log-RMSE"
awk -v a="$ls_" -v b="$lf" 'BEGIN{exit !(a <= 1.5 * b)}' \
  || fail "the early-stopped result (log-RMSE $ls_) is beyond 1.5x the full scan's ($lf)"
rt_f=$(api GET "/api/v1/scans/$FULL" && jfield rig_elapsed_s)
rt_s=$(api GET "/api/v1/scans/$STOP" && jfield rig_elapsed_s)
ok "stop_gain 0.1 on the 2-pass schedule: $reason; log-RMSE $ls_ against $lf for all 48 steps, rig time $rt_s s against $rt_f s"
stop_btfd
