#!/bin/bash
# test-api-classes.sh — material classes in btfd's defaults (issue 23), over
# HTTP, on the simulated rig with a metal on the turntable:
#  - GET /api/v1/classes lists leather, fabric and metal, none built, leather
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
#  - [defaults] class is the class of a scan that names none, and is stored
#    with the scan at submit.
. "$(dirname "$0")/lib.sh"

conf "$T/btfd.conf" 0.01 "sim.material = metal:99"
start_btfd "$T/btfd.conf"
api GET /api/v1/classes
expect 200 "classes"
python3 - "$T/resp" <<'PY' || fail "classes before any scan: $(body)"
import json, sys
c = json.load(open(sys.argv[1]))["classes"]
assert [x["name"] for x in c] == ["leather", "fabric", "metal"], c
assert all(x["state"] == "not built" and x["basis_fingerprint"] is None for x in c), c
assert [x["default"] for x in c] == [True, False, False], c
assert all(x["train_count"] == 8 and x["rank"] > 0 and x["dims"] > 0 for x in c), c
PY
ok "GET /api/v1/classes: three classes, none built, leather the default"

for b in '{"sample": "x", "class": "steel"}' '{"sample": "x", "class": 3}' \
         '{"sample": "x", "class": "auto"}' \
         '{"sample": "x", "class": "metal", "basis": "b.exr", "schedule": "s.json"}'; do
  api POST /api/v1/scans "$b"
  expect 400 "submit $b"
  grep -q "class" "$T/resp" || fail "the refusal does not name the class: $(body)"
done
api POST /api/v1/scans '{"sample": "x", "class": "steel"}'
grep -q "leather, fabric, metal" "$T/resp" || fail "the known classes are not named: $(body)"
api GET /api/v1/scans
[ "$(grep -o '"id"' "$T/resp" | wc -l)" = 0 ] || fail "a refused scan was queued: $(body)"
ok "unknown, non-string and auto classes, and a class with a library basis: 400"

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
# the helper's own pass rule (far below another metal) is for in-class
# results; here only its metrics are wanted
"$TRUTH" truth "$T/state/scans/$MID/result.exr" tiny metal 99 1e9 > "$T/t-m.txt" || true
"$TRUTH" truth "$T/state/scans/$LID/result.exr" tiny metal 99 1e9 > "$T/t-l.txt" || true
cat "$T/t-m.txt" "$T/t-l.txt"
metric() { sed -n "s/^result vs metal:99: .*$1 \([0-9.eE+-]*\).*/\1/p" "$2"; }
RM=$(metric 'relative RMSE' "$T/t-m.txt"); RL=$(metric 'relative RMSE' "$T/t-l.txt")
MM=$(metric 'mean relative error' "$T/t-m.txt"); ML=$(metric 'mean relative error' "$T/t-l.txt")
EM=$(metric 'log-RMSE' "$T/t-m.txt"); EL=$(metric 'log-RMSE' "$T/t-l.txt")
awk -v m="$RM" -v l="$RL" -v a="$MM" -v b="$ML" 'BEGIN { exit !(m > 0 && l > 2 * m && a < b) }' \
  || fail "metal on the metal basis: relative RMSE $RM, mean relative $MM; on the leather basis $RL, $ML"
ok "the same metal on the metal basis: relative RMSE $RM, mean relative $MM, log-RMSE $EM; on the leather basis $RL, $ML, $EL"
stop_btfd

conf "$T/btfd2.conf" 0.01 "sim.material = metal:99" "" 
printf 'class = fabric\n' >> "$T/btfd2.conf"
start_btfd "$T/btfd2.conf"
api POST /api/v1/scans '{"sample": "default-class", "n_s": 12}'
expect 202 "submit without a class"
DID=$(jfield id)
api GET "/api/v1/scans/$DID"
[ "$(jfield class)" = fabric ] || fail "[defaults] class = fabric: $(body)"
api POST /api/v1/scans/"$DID"/abort '{}'
stop_btfd
printf '[defaults]\nclass = steel\n' > "$T/bad.conf"
"$BTFD" --check-config "$T/bad.conf" > "$T/cc.txt" 2>&1 && fail "class = steel accepted"
grep -q "class = 'steel'" "$T/cc.txt" || fail "config error: $(cat "$T/cc.txt")"
ok "[defaults] class is a scan's class when it names none; an unknown one is a config error"
