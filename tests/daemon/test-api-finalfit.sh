#!/bin/bash
# test-api-finalfit.sh — btfd's final solve in the log basis (final_fit =
# log, the default), over HTTP:
#  - a default scan trains the log basis with the default basis, and its
#    result.exr is a log-model result (btf info);
#  - it is the same result as `btf reconstruct --log-basis` of the scan's
#    spooled frames with the defaults' files: so the solver thread fed the
#    fit the kept frames' rows in the right order (1e-6 relative RMS, the
#    truth helper's own expansion of both);
#  - against the ground truth it beats the relative Eq. 6 solve of the same
#    frames (a second scan with "final_fit": "relative": same material,
#    same noise seed, so the same frames) in mean relative error and
#    log-RMSE (the reason it is the default);
#  - a library basis, schedule and log basis give the same result as the
#    defaults; a relative-L2 basis named as log_basis fails the scan with a
#    message that says so, before any rig time is spent.
# $4 is the btf binary.
. "$(dirname "$0")/lib.sh"
BTF=$4

conf "$T/btfd.conf" 0.01
start_btfd "$T/btfd.conf"
submit '{"sample": "ff-log"}'
LOGID=$SCAN
wait_state "$LOGID" completed 120
submit '{"sample": "ff-rel", "final_fit": "relative"}'
RELID=$SCAN
wait_state "$RELID" completed 120
grep -q 'first use: training the log basis' "$LOG" || fail "no log basis trained"
DEF=$(ls -d "$T"/state/defaults/*/ | head -1)
[ -f "$DEF/logbasis.exr" ] || fail "no logbasis.exr in $DEF"
"$BTF" info "$T/state/scans/$LOGID/result.exr" > "$T/info-log.txt" || fail "btf info"
grep -q 'log-svd result' "$T/info-log.txt" || fail "not a log-model result: $(cat "$T/info-log.txt")"
grep -q '"fit":"log"' "$T/info-log.txt" || fail "fit not recorded: $(cat "$T/info-log.txt")"
"$BTF" info "$T/state/scans/$RELID/result.exr" > "$T/info-rel.txt" || fail "btf info"
grep -q '"fit":"relative"' "$T/info-rel.txt" || fail "relative fit: $(cat "$T/info-rel.txt")"
ok "default scan: log basis trained, result.exr a log-model result; final_fit relative honoured"

SCHED=$(ls "$DEF"/schedule-*.json | head -1)
"$BTF" reconstruct --basis "$DEF/basis.exr" --log-basis "$DEF/logbasis.exr" --schedule "$SCHED" \
  --frames "$T/state/scans/$LOGID/frames" --out "$T/offline.exr" > "$T/offline.txt" 2>&1 \
  || fail "offline reconstruct: $(cat "$T/offline.txt")"
"$TRUTH" compare "$T/state/scans/$LOGID/result.exr" "$T/offline.exr" 1e-6 \
  || fail "btfd's log result differs from btf reconstruct --log-basis of its frames"
ok "btfd's final log fit is btf reconstruct --log-basis of its spooled frames"

"$TRUTH" truth "$T/state/scans/$LOGID/result.exr" tiny leather 1 0.15 > "$T/t-log.txt" \
  || fail "log result against ground truth: $(cat "$T/t-log.txt")"
"$TRUTH" truth "$T/state/scans/$RELID/result.exr" tiny leather 1 0.15 > "$T/t-rel.txt" \
  || fail "relative result against ground truth: $(cat "$T/t-rel.txt")"
metric() { sed -n "s/^result vs leather:1: .*$1 \([0-9.eE+-]*\).*/\1/p" "$2"; }
LM=$(metric 'mean relative error' "$T/t-log.txt"); RM=$(metric 'mean relative error' "$T/t-rel.txt")
LL=$(metric 'log-RMSE' "$T/t-log.txt"); RL=$(metric 'log-RMSE' "$T/t-rel.txt")
awk -v a="$LM" -v b="$RM" -v c="$LL" -v d="$RL" 'BEGIN { exit !(a < b && c < d) }' \
  || fail "log fit ($LM / $LL) not below the relative solve ($RM / $RL)"
ok "against the truth: log fit $LM / $LL, relative solve $RM / $RL (mean rel / log-RMSE)"

mkdir -p "$T/state/library"
cp "$DEF/basis.exr" "$T/state/library/b.exr"
cp "$SCHED" "$T/state/library/s.json"
cp "$DEF/logbasis.exr" "$T/state/library/lb.exr"
submit '{"sample": "ff-lib", "basis": "b.exr", "schedule": "s.json", "log_basis": "lb.exr"}'
LIBID=$SCAN
wait_state "$LIBID" completed 120
"$TRUTH" compare "$T/state/scans/$LIBID/result.exr" "$T/state/scans/$LOGID/result.exr" 1e-6 \
  || fail "library log basis: another result than the defaults'"
submit '{"sample": "ff-bad", "basis": "b.exr", "schedule": "s.json", "log_basis": "b.exr"}'
wait_state "$SCAN" failed 60
grep -q 'not a log-SVD basis' "$T/resp" || fail "failure message: $(body)"
[ "$(jfield steps_done)" = 0 ] || fail "rig time spent before the log basis was checked: $(body)"
ok "library log basis: same result; a relative-L2 basis as log_basis fails before the first step"
stop_btfd

# code_scan SPEC NAME LEDS LAMBDA: a btfd scan with `code = SPEC` in
# [defaults]. Its default schedule is of code NAME and every step lights LEDS
# LEDs; the final fit's default lambda (solver.h's rule for these rows) is
# LAMBDA (within 1e-5), recorded in the result; the result matches the
# truth.
code_scan() {
  local spec=$1 name=$2 leds=$3 lambda=$4 tag
  tag=$(echo "$spec" | tr -c 'a-z0-9\n' '-')
  conf "$T/$tag.conf" 0.01
  sed -i "s/^preset = tiny\$/preset = tiny\ncode = $spec/" "$T/$tag.conf"
  start_btfd "$T/$tag.conf"
  submit "{\"sample\": \"ff-$tag\"}"
  local id=$SCAN sched
  wait_state "$id" completed 120
  sched=$(grep -l "\"code\": *\"$name\"" "$T"/state/defaults/*/schedule-*.json | head -1)
  [ -n "$sched" ] || fail "no $name schedule among the defaults"
  python3 -c "import json,sys; s=json.load(open(sys.argv[1])); sys.exit(not all(len(s['patterns'][t['pattern']]) == int(sys.argv[2]) for t in s['steps']))" "$sched" "$leds" \
    || fail "a $spec schedule step does not light $leds LEDs"
  "$BTF" info "$T/state/scans/$id/result.exr" > "$T/info-$tag.txt" || fail "btf info ($spec)"
  local got
  got=$(grep -o '"lambda":[0-9.e-]*' "$T/info-$tag.txt" | head -1 | cut -d: -f2)
  python3 -c "import sys; sys.exit(not abs(float(sys.argv[1]) - float(sys.argv[2])) < 1e-5)" \
    "${got:-nan}" "$lambda" || fail "$spec lambda $got, expected $lambda"
  "$TRUTH" truth "$T/state/scans/$id/result.exr" tiny leather 1 0.15 > "$T/t-$tag.txt" \
    || fail "$spec result against ground truth: $(cat "$T/t-$tag.txt")"
  ok "code = $spec: $leds LEDs per step, lambda $lambda, $(metric 'log-RMSE' "$T/t-$tag.txt") log-RMSE against the truth"
  stop_btfd
}
# arcs (patterns.h): the arc rule's 0.2 / sqrt(3)
code_scan arc:3 arc-3/24 3 0.11547
# the circulant power-budget code, by the name btf plan takes: its LEDs are
# spread over the dome, so the rule gives the sum-across-rings 0.02
code_scan klimit:4 klimit-4/24 4 0.02
