#!/bin/bash
# test-api-classes.sh — material classes in btfd's defaults (issue 23), over
# HTTP, on the simulated rig with a metal on the turntable:
#  - GET /api/v1/classes lists leather, fabric, metal and broad, none built, leather
#    the default;
#  - a class btfd does not know, a class that is not a string, and a class
#    with a library basis are refused at submit (400, naming the classes),
#    and nothing is queued;
#  - {"class": "metal"} builds the metal defaults on first use: the scan says
#    it waits for them, its status, its result's meta and /classes name the
#    class, and the basis fingerprint /classes shows is the one the schedule
#    was selected on (in its file name);
#  - scanned on its own class's defaults the metal beats the same metal
#    scanned on the leather defaults (the truth helper's metrics against the
#    rendered metal): relative RMSE under half, and a lower mean relative
#    error. (Measured at n_s 24: 0.084 against 0.230, 1.26 against 17.2;
#    the log-RMSE only 0.81 against 0.83: the S-matrix frames show neither
#    basis a metal's dark entries.)
#  - "class": "auto" starts on the leather schedule; with auto_switch on,
#    after its first frames (the live estimate's first step) they choose
#    the class, and the
#    chosen class's schedule takes over with its steps not yet taken, as
#    many per rotation as the leather steps it leaves out (amend.json; the "class" events, the status's class_switch, the
#    history's steps_total and the result meta say so); the final fit takes
#    the class whose log basis predicts every held-out frame best: on the
#    metal it chooses metal (status message, "class" event, result meta,
#    log) within 1.2x of the log-RMSE with class metal given; killed -9
#    after the switch it resumes on the switched schedule, and its result
#    is the uninterrupted one's; on a
#    fabric, with the lab's fabric class among the candidates, a fabric
#    class within 1.2x of class fabric given; auto with the relative fit or
#    a library log basis is refused;
#  - [defaults] class is the class of a scan that names none, and is stored
#    with the scan at submit; without one it is auto, and /classes says so;
#  - a lab's class: a directory of stored BTFs (here `btf synth` fabrics of
#    another seed) registered with POST /api/v1/classes (bad names, paths,
#    too few entries and another geometry refused, nothing registered); it
#    survives a restart (STATE/classes.json), is trained from those BTFs on
#    its first scan, and beats the leather defaults on a fabric; an entry
#    added to the directory makes it "not built" again;
#  - a sample from outside every class (the outside generator) scanned
#    with class auto completes with the warning that it fits none of them.
# $4 is the btf binary.
. "$(dirname "$0")/lib.sh"
BTF=$4

# judge ID MATERIAL SEED: the truth helper's metrics of scan ID's result
# against that material (its metrics mode: the pass rule, far below another
# sample, is for in-class results) into $T/t-ID.txt
judge() {
  "$TRUTH" metrics "$T/state/scans/$1/result.exr" tiny "$2" "$3" > "$T/t-$1.txt" ||
    fail "scan $1's result has non-finite entries"
  cat "$T/t-$1.txt"
}
# metric ID WHAT: one of judge's numbers ("log-RMSE", "relative RMSE", ...)
metric() { sed -n "s/^result vs [a-z]*:[0-9]*: .*$2 \([0-9.eE+-]*\).*/\1/p" "$T/t-$1.txt"; }

conf "$T/btfd.conf" 0.01 "sim.material = metal:99"
# the switch of schedule is off by default (docs/classes.md: at tiny it
# costs more than it brings); this part tests it, the fabric part below
# tests auto without it
echo "auto_switch = yes" >> "$T/btfd.conf"
start_btfd "$T/btfd.conf"
api GET /api/v1/classes
expect 200 "classes"
python3 - "$T/resp" <<'PY' || fail "classes before any scan: $(body)"
import json, sys
c = json.load(open(sys.argv[1]))["classes"]
assert [x["name"] for x in c] == ["leather", "fabric", "metal", "broad"], c
assert all(x["state"] == "not built" and x["basis_fingerprint"] is None for x in c), c
assert [x["default"] for x in c] == [True, False, False, False], c  # lib.sh's conf: leather
assert all(x["train_count"] == 8 and x["rank"] > 0 and x["dims"] > 0 for x in c), c
PY
ok "GET /api/v1/classes: four classes, none built, leather the default"

for b in '{"sample": "x", "class": "steel"}' '{"sample": "x", "class": 3}' \
         '{"sample": "x", "class": "auto", "final_fit": "relative"}' \
         '{"sample": "x", "class": "auto", "log_basis": "lb.exr"}' \
         '{"sample": "x", "class": "metal", "basis": "b.exr", "schedule": "s.json"}'; do
  api POST /api/v1/scans "$b"
  expect 400 "submit $b"
  grep -q "class" "$T/resp" || fail "the refusal does not name the class: $(body)"
done
api POST /api/v1/scans '{"sample": "x", "class": "steel"}'
grep -q "leather, fabric, metal" "$T/resp" || fail "the known classes are not named: $(body)"
api GET /api/v1/scans
[ "$(grep -o '"id"' "$T/resp" | wc -l)" = 0 ] || fail "a refused scan was queued: $(body)"
ok "unknown and non-string classes, auto with the relative fit or a library log basis, and a class with a library basis: 400"

submit '{"sample": "metal-own", "class": "metal", "n_s": 24, "noise_seed": 5}'
MID=$SCAN
wait_state "$MID" completed 180
grep -q "scan $MID: preparing: waiting for the metal class's defaults" "$LOG" \
  || fail "the scan did not say it waits for the metal defaults"
grep -q "first use: training the default basis for rig tiny (class metal" "$LOG" || fail "no metal training"
api GET "/api/v1/scans/$MID"
[ "$(jfield class)" = metal ] || fail "status class: $(body)"
exrheader "$T/state/scans/$MID/result.exr" > "$T/hdr.txt" 2>&1 || fail "exrheader"
grep -q '\\"class\\":\\"metal\\"\|"class":"metal"' "$T/hdr.txt" || fail "result meta has no class"
api GET /api/v1/classes
FP=$(python3 - "$T/resp" <<'PY'
import json, sys
c = {x["name"]: x for x in json.load(open(sys.argv[1]))["classes"]}
assert c["metal"]["state"] == "ready" and c["metal"]["basis"], c
assert c["leather"]["state"] == "not built" and c["leather"]["basis_fingerprint"] is None, c
print(c["metal"]["basis_fingerprint"])
PY
) || fail "classes after the metal scan: $(body)"
ls "$T"/state/defaults/*-metal/schedule-*-"$FP".json >/dev/null 2>&1 \
  || fail "fingerprint $FP is not the metal schedule's: $(ls "$T"/state/defaults/*/)"
ok "class metal: built on first use and said so; status, result meta and /classes name it (basis $FP)"

submit '{"sample": "metal-on-leather", "class": "leather", "n_s": 24, "noise_seed": 5}'
LID=$SCAN
wait_state "$LID" completed 180
judge "$MID" metal 99
judge "$LID" metal 99
RM=$(metric "$MID" 'relative RMSE'); RL=$(metric "$LID" 'relative RMSE')
MM=$(metric "$MID" 'mean relative error'); ML=$(metric "$LID" 'mean relative error')
EM=$(metric "$MID" 'log-RMSE'); EL=$(metric "$LID" 'log-RMSE')
awk -v m="$RM" -v l="$RL" -v a="$MM" -v b="$ML" 'BEGIN { exit !(m > 0 && l > 2 * m && a < b) }' \
  || fail "metal on the metal basis: relative RMSE $RM, mean relative $MM; on the leather basis $RL, $ML"
ok "the same metal on the metal basis: relative RMSE $RM, mean relative $MM, log-RMSE $EM; on the leather basis $RL, $ML, $EL"

# class auto: the scan runs the leather schedule (the probe), and the final
# fit takes the class whose log basis predicts the held-out frames best
submit '{"sample": "metal-auto", "class": "auto", "n_s": 24, "noise_seed": 5}'
AID=$SCAN
timeout 180 curl -s -N "$URL/api/v1/scans/$AID/events" > "$T/events-a.txt" &
EV=$!
EXTRA_PIDS="$EXTRA_PIDS $EV"
wait_state "$AID" completed 180
for i in $(seq 1 100); do grep -q '"state":"completed"' "$T/events-a.txt" && break; sleep 0.05; done
kill "$EV" 2>/dev/null || true
grep -q '^event: class' "$T/events-a.txt" && grep -q '"chosen":"metal"' "$T/events-a.txt" \
  || fail "no class event: $(grep -c '' "$T/events-a.txt") lines"

api GET "/api/v1/scans/$AID"
[ "$(jfield class)" = auto ] || fail "auto scan's class: $(body)"
grep -q 'class metal (chosen by the frames' "$T/resp" || fail "the auto scan's message: $(body)"
exrheader "$T/state/scans/$AID/result.exr" > "$T/hdr-a.txt" 2>&1 || fail "exrheader"
grep -q 'class_choice' "$T/hdr-a.txt" && grep -q 'lowest held-out frame residual' "$T/hdr-a.txt" \
  || fail "the result's meta has no class choice"
grep -q "scan $AID: preparing: class auto: building the fabric class's defaults, on its first use" "$LOG" \
  || fail "the auto scan did not say it builds the fabric class"
grep -q "scan: $AID: class auto on the first [0-9]* steps: metal (held-out residual .*; the probe leather's .*its schedule takes over" "$LOG" \
  || fail "no choice on the first frames in the log"
grep -q "scan: $AID: class auto on all [0-9]* steps: metal (held-out residual" "$LOG" || fail "no final choice in the log"
# the switch: the events, the status, the history and the result agree on
# it, and the steps run are the leather schedule's first AT and the metal
# schedule's others (amend.json; the spool frames' rotation and pattern)
python3 - "$T/events-a.txt" "$T/resp" "$T/hdr-a.txt" "$T/state/scans/$AID/amend.json" \
    "$T"/state/defaults/*-metal/schedule-smatrix-ns24-*[0-9a-f].json "$T"/state/defaults/*[0-9]/schedule-smatrix-ns24-*[0-9a-f].json <<'PY' || fail "the switch: $(body)"
import json, re, sys
ev = [json.loads(l[6:]) for l in open(sys.argv[1]) if l.startswith("data: {")]
cls = [e for e in ev if "probe" in e and ("stage" in e or "switch" in e)]
first = [e for e in cls if "switch" in e and "stage" not in e]
sw = [e for e in cls if e.get("stage") == "switch"]
assert len(first) == 1 and first[0]["chosen"] == "metal" and first[0]["probe"] == "leather" \
    and first[0]["switch"] is True, cls
assert set(first[0]["residuals"]) == {"leather", "fabric", "metal"}, first  # broad: auto_exclude
assert len(sw) == 1, cls
sw = sw[0]
st = json.load(open(sys.argv[2]))
assert "the metal schedule from step %d)" % sw["at_step"] in st["message"], st
assert st["steps_total"] == sw["steps_total"] == st["steps_done"], (st, sw)
hdr = open(sys.argv[3]).read().replace('\\"', '"')
m = re.search(r'"first_frames":\{.*?"switch":\{"at_step":(\d+),"steps_added":(\d+)', hdr)
assert m and int(m.group(1)) == sw["at_step"] and int(m.group(2)) == sw["steps_added"], hdr[:400]
am = json.load(open(sys.argv[4]))
metal, leather = json.load(open(sys.argv[5])), json.load(open(sys.argv[6]))
at = am["at"]
def key(st): return (st["rotation"], st["pattern"])
taken = {key(x) for x in leather["steps"][:at]}
full = [i for i, x in enumerate(metal["steps"]) if key(x) not in taken]
# the planned length: each rotation gets as many metal steps as it loses
# leather ones, the first in the metal schedule's order; the rest of the
# budget goes to the first not picked
drop = len(leather["steps"]) - at
loses = {}
for x in leather["steps"][at:]:
    loses[x["rotation"]] = loses.get(x["rotation"], 0) + 1
pick = []
for i in full:
    r = metal["steps"][i]["rotation"]
    if len(pick) < drop and loses.get(r, 0) > 0:
        loses[r] -= 1
        pick.append(i)
for i in full:
    if len(pick) < drop and i not in pick:
        pick.append(i)
want = sorted(pick, key=full.index)
assert len(want) == min(drop, len(full)) and len(set(want)) == len(want), (full, want)
assert am["steps"] == want and am["n_steps"] == at + len(want) == st["steps_total"], (am, want)
assert am["dropped"] == len(leather["steps"]) - at, am
print("switch at step %d: %d metal steps added, %d leather steps dropped, %d in all"
      % (at, len(want), am["dropped"], am["n_steps"]))
PY
judge "$AID" metal 99
EA=$(metric "$AID" 'log-RMSE')
awk -v a="$EA" -v m="$EM" 'BEGIN { exit !(a > 0 && a <= 1.2 * m) }' \
  || fail "metal with class auto: log-RMSE $EA, with class metal $EM: not within 1.2x"
ok "class auto on a metal: chose metal on the first frames and switched to its schedule, log-RMSE $EA against $EM with the class given"
# kill -9 after the switch: the resumed scan walks the switched schedule
# (amend.json), replays its frames, and its result is the uninterrupted one's.
# At a tenth of real time, not a hundredth: at 0.01 the 24 steps take about
# a second, and the scan could finish between the status check below and the
# kill (seen once under load). The result does not depend on the time scale.
stop_btfd
conf "$T/btfd-slow.conf" 0.1 "sim.material = metal:99"
echo "auto_switch = yes" >> "$T/btfd-slow.conf"
start_btfd "$T/btfd-slow.conf"
submit '{"sample": "metal-auto-kill", "class": "auto", "n_s": 24, "noise_seed": 5}'
KID=$SCAN
AT=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['at'])" "$T/state/scans/$AID/amend.json")
wait_steps "$KID" $((AT + 3)) 120
[ -f "$T/state/scans/$KID/amend.json" ] || fail "no amend.json after step $((AT + 3))"
api GET "/api/v1/scans/$KID"
python3 - "$T/resp" "$AT" <<'PY' || fail "the running auto scan's status: $(body)"
import json, sys
st = json.load(open(sys.argv[1]))
cs = st["class_switch"]
assert st["state"] == "running" and cs["switched"] and cs["first_frames"] == "metal", st
assert cs["at_step"] == int(sys.argv[2]) and st["steps_total"] == cs["at_step"] + cs["steps_added"], st
PY
kill9_btfd
start_btfd "$T/btfd-slow.conf"
wait_state "$KID" completed 180
api GET "/api/v1/scans/$KID"
[ "$(jfield resumes)" -ge 1 ] || fail "the killed auto scan did not resume: $(body)"
grep -q "scan: $KID: resumes the switch: class metal from step $AT" "$LOG" || fail "the resume did not read the switch"
"$TRUTH" compare "$T/state/scans/$KID/result.exr" "$T/state/scans/$AID/result.exr" 1e-4 \
  || fail "the auto scan killed after its switch differs from the uninterrupted one"
ok "class auto killed -9 after the switch: resumed on the switched schedule, result equal to the uninterrupted one"
# too few steps for the held-out check (fewer than 3): nothing to choose
# by, so the probe's class stays, and the result says the choice was not made
submit '{"sample": "metal-auto-short", "class": "auto", "n_s": 2}'
wait_state "$SCAN" completed 180
exrheader "$T/state/scans/$SCAN/result.exr" > "$T/hdr-s.txt" 2>&1 || fail "exrheader"
grep -q '\\"made\\":false\|"made":false' "$T/hdr-s.txt" || fail "a 2-step auto scan's choice: $(grep -o 'class_choice.\{0,200\}' "$T/hdr-s.txt")"
grep -q "scan: $SCAN: class auto: no class could be checked .*leather is kept" "$LOG" \
  || fail "no warning for the choice not made"
ok "class auto on 2 steps: no held-out check, the probe's leather kept and the choice marked not made"
stop_btfd

conf "$T/btfd2.conf" 0.01 "sim.material = metal:99" "" 
printf 'class = fabric\n' >> "$T/btfd2.conf"
start_btfd "$T/btfd2.conf"
# default_class SAMPLE WANT: a scan submitted without a class gets WANT
# (fixed at submit); it is aborted at once
default_class() {
  submit "{\"sample\": \"$1\", \"n_s\": 12}"
  api GET "/api/v1/scans/$SCAN"
  [ "$(jfield class)" = "$2" ] || fail "a scan that names no class, class $2 expected: $(body)"
  api POST "/api/v1/scans/$SCAN/abort" '{}'
}
default_class default-class fabric
stop_btfd
printf '[defaults]\nclass = steel\n' > "$T/bad.conf"
"$BTFD" --check-config "$T/bad.conf" > "$T/cc.txt" 2>&1 && fail "class = steel accepted"
grep -q "class = 'steel'" "$T/cc.txt" || fail "config error: $(cat "$T/cc.txt")"
# the built-in default is auto: a config that names no class
grep -v '^class = ' "$T/btfd2.conf" | grep -v '^# leather unless\|^# every class on first' > "$T/btfd-auto.conf"
start_btfd "$T/btfd-auto.conf"
api GET /api/v1/classes
python3 - "$T/resp" <<'PY' || fail "classes with the built-in default: $(body)"
import json, sys
r = json.load(open(sys.argv[1]))
assert r["default"] == "auto" and not any(x["default"] for x in r["classes"]), r
PY
default_class default-auto auto
stop_btfd
ok "[defaults] class is a scan's class when it names none (auto when the config names none); an unknown one is a config error"

# -- a lab's class from a directory
"$BTF" synth --preset tiny --class fabric --count 4 --seed 7 --out "$T/labdb" 2>/dev/null
"$BTF" synth --preset tiny --class fabric --count 1 --seed 8 --out "$T/one" 2>/dev/null
"$BTF" synth --preset small --class fabric --count 2 --seed 7 --out "$T/small" 2>/dev/null
conf "$T/btfd3.conf" 0.01 "sim.material = fabric:99"
start_btfd "$T/btfd3.conf"
for b in "{\"name\": \"Lab\", \"dir\": \"$T/labdb\"}:400" \
         "{\"name\": \"lab-fabric\", \"dir\": \"labdb\"}:400" \
         "{\"name\": \"lab-fabric\", \"dir\": \"$T/nowhere\"}:400" \
         "{\"name\": \"lab-fabric\", \"dir\": \"$T/one\"}:400" \
         "{\"name\": \"lab-fabric\", \"dir\": \"$T/small\"}:409" \
         "{\"name\": \"metal\", \"dir\": \"$T/labdb\"}:409" \
         "{\"name\": \"lab-fabric\"}:400"; do
  api POST /api/v1/classes "${b%:*}"
  expect "${b##*:}" "register ${b%:*}"
done
[ ! -e "$T/state/classes.json" ] || fail "a refused registration was written: $(cat "$T/state/classes.json")"
api POST /api/v1/classes "{\"name\": \"lab-fabric\", \"dir\": \"$T/labdb\"}"
expect 201 "register lab-fabric"
[ "$(jfield state)" = "not built" ] && [ "$(jfield train_count)" = 4 ] && [ "$(jfield kind)" = lab ] \
  || fail "the registered class: $(body)"
api POST /api/v1/classes "{\"name\": \"lab-fabric\", \"dir\": \"$T/labdb\"}"
expect 409 "register lab-fabric twice"
stop_btfd
start_btfd "$T/btfd3.conf"
api GET /api/v1/classes
grep -q '"name":"lab-fabric"' "$T/resp" || fail "lab-fabric lost over a restart: $(body)"
ok "a lab's class registered (bad name, relative, missing, 1-entry, other-geometry dirs and a taken name refused), kept over a restart"

submit '{"sample": "fabric-lab", "class": "lab-fabric", "n_s": 24, "noise_seed": 5}'
FID=$SCAN
wait_state "$FID" completed 180
grep -q "first use: training the default basis for rig tiny (class lab-fabric, 4 samples" "$LOG" \
  || fail "lab-fabric not trained on its 4 BTFs"
submit '{"sample": "fabric-leather", "class": "leather", "n_s": 24, "noise_seed": 5}'
GID=$SCAN
wait_state "$GID" completed 180
judge "$FID" fabric 99
judge "$GID" fabric 99
FL=$(metric "$FID" 'log-RMSE'); GL=$(metric "$GID" 'log-RMSE')
awk -v f="$FL" -v g="$GL" 'BEGIN { exit !(f > 0 && f < g) }' \
  || fail "fabric on the lab's fabric class $FL, on the leather defaults $GL"
api GET /api/v1/classes
python3 - "$T/resp" <<'PY' || fail "classes after the lab scan: $(body)"
import json, sys
c = {x["name"]: x for x in json.load(open(sys.argv[1]))["classes"]}
assert c["lab-fabric"]["state"] == "ready" and c["lab-fabric"]["basis_fingerprint"], c
PY
# class auto on a fabric, with the lab's class among the candidates
submit '{"sample": "fabric-auto", "class": "auto", "n_s": 24, "noise_seed": 5}'
UID_=$SCAN
wait_state "$UID_" completed 240
api GET "/api/v1/scans/$UID_"
CH=$(sed -n "s/.*class \([a-z-]*\) (chosen by the frames.*/\1/p" "$T/resp")
judge "$UID_" fabric 99
UL=$(metric "$UID_" 'log-RMSE')
submit '{"sample": "fabric-given", "class": "fabric", "n_s": 24, "noise_seed": 5}'
wait_state "$SCAN" completed 180
judge "$SCAN" fabric 99
BL=$(metric "$SCAN" 'log-RMSE')
echo "fabric with class auto: chose $CH, log-RMSE $UL (fabric given: $BL, lab-fabric given: $FL)"
case "$CH" in fabric|lab-fabric) ;; *) fail "class auto on a fabric chose '$CH': $(body)" ;; esac
awk -v u="$UL" -v f="$BL" 'BEGIN { exit !(u > 0 && u <= 1.2 * f) }' \
  || fail "fabric with class auto: log-RMSE $UL, with class fabric given $BL: not within 1.2x"
# a sample that fits no class (the outside generator's dark leather with
# hard shadows, docs/quality.md): class auto completes with a warning that
# says so, as its headline (the status message)
"$BTF" synth --generator outside --preset tiny --class outside-b --count 1 --out "$T/ob" \
  >/dev/null 2>&1 || fail "btf synth --generator outside"
stop_btfd
conf "$T/ob.conf" 0.01 "sim.btf = $T/ob/outside-b-00.btf.d"
start_btfd "$T/ob.conf"
submit '{"sample": "outside-auto", "class": "auto", "n_s": 24, "noise_seed": 5}'
wait_state "$SCAN" completed 240
grep -q '"message":"quality warning[^"]*: the sample fits none of the 4 classes well (the best is [a-z-]*): sample outside the basis' "$T/resp" \
  || fail "the outside sample with class auto: $(body)"
ok "a sample that fits no class: class auto completes with 'fits none of the 4 classes well' as its warning"
# auto_exclude: broad is left out by default (above: 4 classes, and no
# broad residual); "none" compares it too, a list leaves those out
# excl_scan VALUE SAMPLE N_CLASSES: the outside sample with auto_exclude =
# VALUE; the warning counts N_CLASSES, the log the others; hdr-x.txt the
# result's header
excl_scan() {
  stop_btfd
  printf 'auto_exclude = %s\n' "$1" >> "$T/ob.conf"
  start_btfd "$T/ob.conf"
  submit "{\"sample\": \"$2\", \"class\": \"auto\", \"n_s\": 24, \"noise_seed\": 5}"
  wait_state "$SCAN" completed 240
  grep -q "fits none of the $3 classes well" "$T/resp" || fail "auto_exclude = $1: $(body)"
  grep -q "scan $SCAN: class auto: the leather schedule, $(($3 - 1)) other classes to choose from" \
    "$LOG" || fail "auto_exclude = $1: the log does not say $(($3 - 1)) other classes"
  exrheader "$T/state/scans/$SCAN/result.exr" 2>/dev/null > "$T/hdr-x.txt"
}
excl_scan none outside-all 5
grep -q 'broad' "$T/hdr-x.txt" || fail "auto_exclude = none: no broad in the result's choice"
excl_scan "broad, metal" outside-excl 3
grep -q 'lab-fabric' "$T/hdr-x.txt" && ! grep -q 'broad' "$T/hdr-x.txt" && ! grep -q '"metal"\|\\"metal\\"' "$T/hdr-x.txt" \
  || fail "auto_exclude: the result's class choice: $(grep -o 'residuals[^}]*' "$T/hdr-x.txt")"
ok "auto_exclude: none compares broad too (5 classes); broad, metal leaves both out (3)"
# broad named at submit, left out of auto or not: its own defaults are built
# on first use (basis, schedule, log basis, calibration) and the scan runs
# on them
submit '{"sample": "outside-broad", "class": "broad", "n_s": 24, "noise_seed": 5}'
BID=$SCAN
wait_state "$BID" completed 240
grep -q "first use: training the default basis for rig tiny (class broad" "$LOG" \
  || fail "no broad training"
api GET "/api/v1/scans/$BID"
[ "$(jfield class)" = broad ] || fail "status class: $(body)"
ls "$T"/state/defaults/*-broad/schedule-*.json >/dev/null 2>&1 || fail "no broad schedule"
api GET /api/v1/classes
python3 -c 'import json,sys; c={x["name"]: x for x in json.load(open(sys.argv[1]))["classes"]}; assert c["broad"]["state"] == "ready" and c["broad"]["basis_fingerprint"], c' \
  "$T/resp" || fail "classes after the broad scan: $(body)"
ok "class broad: built on first use, its own schedule, status and /classes name it"
stop_btfd
start_btfd "$T/btfd3.conf"
cp -r "$T/one/fabric-00.btf.d" "$T/labdb/fabric-09.btf.d"
api GET /api/v1/classes
python3 - "$T/resp" <<'PY' || fail "classes after an entry was added: $(body)"
import json, sys
c = {x["name"]: x for x in json.load(open(sys.argv[1]))["classes"]}
assert c["lab-fabric"]["state"] == "not built" and c["lab-fabric"]["train_count"] == 5, c
PY
mv "$T/labdb" "$T/labdb.away"
api GET /api/v1/classes
expect 200 "classes with a lab's directory gone"
python3 - "$T/resp" <<'PY' || fail "classes with the directory gone: $(body)"
import json, sys
c = {x["name"]: x for x in json.load(open(sys.argv[1]))["classes"]}
assert c["lab-fabric"]["state"] == "unavailable" and "labdb" in c["lab-fabric"]["error"], c
assert c["leather"]["state"] == "ready", c
PY
submit '{"sample": "fabric-gone", "class": "lab-fabric", "n_s": 24}'
wait_state "$SCAN" failed 60
grep -q "lab-fabric" "$T/resp" || fail "the failed scan does not name the class: $(body)"
mv "$T/labdb.away" "$T/labdb"
stop_btfd
ok "a fabric on the lab's class: log-RMSE $FL, on the leather defaults $GL, class auto $UL (chose $CH; class fabric given $BL); an added entry makes the class not built again; a vanished directory marks it unavailable and fails its scan by name"

# a damaged class list: btfd refuses to start and says which file, rather
# than failing every scan of its classes later
cp "$T/state/classes.json" "$T/classes.good"
printf '{"kind": "btfd classes/1", "classes": [{"name": "x"' > "$T/state/classes.json"
set +e
timeout 20 "$BTFD" --config "$T/btfd3.conf" --state-dir "$T/state" --listen 127.0.0.1:0 > "$T/bad.log" 2>&1
r=$?
set -e
[ "$r" != 0 ] && [ "$r" != 124 ] && grep -q "classes.json" "$T/bad.log" \
  || fail "a damaged classes.json: exit $r, $(cat "$T/bad.log")"
ok "a damaged classes.json stops btfd at start, naming the file"
