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

# code = arc:3 (patterns.h's arcs): the defaults build an arc schedule, every
# step lights 3 LEDs, and the final fit's default lambda is the arc rule's
# 0.2 / sqrt(3) (solver.h), recorded in the result.
conf "$T/arc.conf" 0.01
sed -i 's/^preset = tiny$/preset = tiny\ncode = arc:3/' "$T/arc.conf"
start_btfd "$T/arc.conf"
submit '{"sample": "ff-arc"}'
ARCID=$SCAN
wait_state "$ARCID" completed 120
ASCHED=$(grep -l '"code": *"arc-3/24"' "$T"/state/defaults/*/schedule-*.json | head -1)
[ -n "$ASCHED" ] || fail "no arc-3/24 schedule among the defaults"
python3 -c "import json,sys; s=json.load(open(sys.argv[1])); sys.exit(not all(len(s['patterns'][t['pattern']]) == 3 for t in s['steps']))" "$ASCHED" \
  || fail "an arc schedule step does not light 3 LEDs"
"$BTF" info "$T/state/scans/$ARCID/result.exr" > "$T/info-arc.txt" || fail "btf info (arc)"
grep -q '"lambda":0.11547' "$T/info-arc.txt" || fail "arc lambda: $(grep -o '"lambda":[0-9.e-]*' "$T/info-arc.txt")"
"$TRUTH" truth "$T/state/scans/$ARCID/result.exr" tiny leather 1 0.15 > "$T/t-arc.txt" \
  || fail "arc result against ground truth: $(cat "$T/t-arc.txt")"
ok "code = arc:3: arc schedule, lambda 0.2/sqrt(3), $(metric 'log-RMSE' "$T/t-arc.txt") log-RMSE against the truth"
stop_btfd

# code = klimit:4 (the circulant power-budget code, by the name btf plan takes):
# every step lights 4 LEDs spread over the dome, so the lambda rule gives the
# sum-across-rings 0.02; the result still matches the truth.
conf "$T/kl.conf" 0.01
sed -i 's/^preset = tiny$/preset = tiny\ncode = klimit:4/' "$T/kl.conf"
start_btfd "$T/kl.conf"
submit '{"sample": "ff-kl"}'
KLID=$SCAN
wait_state "$KLID" completed 120
KSCHED=$(grep -l '"code": *"klimit-4/24"' "$T"/state/defaults/*/schedule-*.json | head -1)
[ -n "$KSCHED" ] || fail "no klimit-4/24 schedule among the defaults"
python3 -c "import json,sys; s=json.load(open(sys.argv[1])); sys.exit(not all(len(s['patterns'][t['pattern']]) == 4 for t in s['steps']))" "$KSCHED" \
  || fail "a klimit:4 schedule step does not light 4 LEDs"
"$BTF" info "$T/state/scans/$KLID/result.exr" > "$T/info-kl.txt" || fail "btf info (klimit)"
grep -q '"lambda":0.02[,}]' "$T/info-kl.txt" || fail "klimit lambda: $(grep -o '"lambda":[0-9.e-]*' "$T/info-kl.txt")"
"$TRUTH" truth "$T/state/scans/$KLID/result.exr" tiny leather 1 0.15 > "$T/t-kl.txt" \
  || fail "klimit result against ground truth: $(cat "$T/t-kl.txt")"
ok "code = klimit:4: 4 LEDs per step, lambda 0.02, $(metric 'log-RMSE' "$T/t-kl.txt") log-RMSE against the truth"
stop_btfd
