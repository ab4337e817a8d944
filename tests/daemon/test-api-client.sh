#!/bin/bash
# test-api-client.sh — `btf scan`, the operator's client, against a real
# btfd: submit with --wait follows a scan to completion (exit 0, final line
# names the state), status/list print the daemon's JSON, result downloads
# the same bytes the daemon spooled (and only under the final name when
# whole), `btf score` judges it against the simulated material, pause /
# resume / abort drive a second scan, and the error paths (unknown id, a
# daemon that is not there, a wrong token, bad usage) exit non-zero with
# the daemon's message. $3 of this test is the btf binary.
. "$(dirname "$0")/lib.sh"
BTF=$4

conf "$T/btfd.conf" 0.02
start_btfd "$T/btfd.conf"
export BTFD_URL=$URL

"$BTF" scan submit cli-1 --wait > "$T/wait.txt" 2> "$T/wait.err" || fail "submit --wait: $(cat "$T/wait.err")"
grep -q '^scan s000001 completed' "$T/wait.txt" || fail "wait output: $(cat "$T/wait.txt")"
grep -q '^rig time [0-9.]* s' "$T/wait.txt" || fail "no rig time: $(cat "$T/wait.txt")"
# the result's calibrated estimate, kept in the completed scan's message
grep -q '^scan s000001 completed.*: quality \(ok: \|warning (\)estimated log-RMSE [0-9.]*' "$T/wait.txt" \
  || fail "no estimate in the wait output: $(cat "$T/wait.txt")"
ok "submit --wait followed the scan to completion"

"$BTF" scan status s000001 > "$T/status.json" || fail "status"
grep -q '"state": "completed"' "$T/status.json" || fail "status: $(cat "$T/status.json")"
"$BTF" scan list --json > "$T/list.json" || fail "list"
grep -q '"s000001"' "$T/list.json" || fail "list: $(cat "$T/list.json")"
"$BTF" scan list > "$T/list.txt" || fail "list table"
# a row per scan, each as its JSON says (id, state, steps done/total)
python3 - "$T/list.json" "$T/list.txt" <<'PY' || fail "list table: $(cat "$T/list.txt")"
import json, sys
scans = json.load(open(sys.argv[1]))["scans"]
rows = [l.split() for l in open(sys.argv[2]).read().splitlines()]
assert rows[0][:4] == ["ID", "STATE", "STEPS", "RIG"], rows[0]
assert len(rows) == 1 + len(scans), rows
for s, r in zip(scans, rows[1:]):
    assert r[0] == s["id"] and r[1] == s["state"], (s, r)
    assert r[2] == "%d/%d" % (s["steps_done"], s["steps_total"]), (s, r)
PY
ok "status, and list as JSON and as a table"

"$BTF" scan result s000001 --out "$T/r.exr" > /dev/null || fail "result"
cmp -s "$T/r.exr" "$T/state/scans/s000001/result.exr" || fail "downloaded result differs from the spool's"
[ ! -e "$T/r.exr.part" ] || fail "partial download left behind"
TRUTHDIR=$(ls -d "$T"/state/sim/*.btf.d | head -1)
"$BTF" score "$T/r.exr" --truth "$TRUTHDIR" > "$T/score.txt" || fail "score"
# An independent bound: the daemon's own truth judge, same material.
"$TRUTH" truth "$T/r.exr" tiny leather 1 0.15 || fail "result against ground truth"
grep -q 'result vs truth: mean relative error' "$T/score.txt" || fail "score output: $(cat "$T/score.txt")"
ok "result downloaded and scored: $(cat "$T/score.txt")"

"$BTF" info "$T/r.exr" | grep -q '"fit":"log"' || fail "default scan not fitted in the log basis"
set +e
"$BTF" scan submit cli-x --final-fit best > /dev/null 2>&1; r0=$?
set -e
[ "$r0" = 2 ] || fail "--final-fit best exited $r0, expected 2 (usage)"
ok "the default final fit is log; a bad --final-fit is a usage error"

# classes: listed, and a scan's class from --class (btfd refuses one it
# does not know: the client exits 1 with its message)
"$BTF" scan classes --json > "$T/classes.json" || fail "classes"
python3 -c "import json,sys; c={x['name']: x for x in json.load(open(sys.argv[1]))['classes']}; sys.exit(not (sorted(c) == ['broad', 'fabric', 'leather', 'metal'] and c['leather']['state'] == 'ready' and c['metal']['state'] == 'not built'))" "$T/classes.json" \
  || fail "btf scan classes: $(cat "$T/classes.json")"
set +e
"$BTF" scan submit cli-steel --class steel > /dev/null 2> "$T/cls.err"; r0=$?
set -e
[ "$r0" = 1 ] && grep -q "leather, fabric, metal" "$T/cls.err" || fail "--class steel: exit $r0, $(cat "$T/cls.err")"
# the table for people: a row per class, its state as the JSON has it
"$BTF" scan classes > "$T/classes.txt" || fail "classes table"
grep -q '^NAME  *KIND  *STATE' "$T/classes.txt" && grep -q '^leather  *built-in  *ready  *8 ' "$T/classes.txt" \
  && grep -q '^metal  *built-in  *not built ' "$T/classes.txt" && grep -q '^a scan that names no class: leather$' "$T/classes.txt" \
  || fail "btf scan classes (table): $(cat "$T/classes.txt")"
ok "btf scan classes lists the built leather (JSON and table); --class steel is refused with the known classes"
"$BTF" synth --preset tiny --class fabric --count 2 --seed 3 --out "$T/labdb" 2>/dev/null
BTF_ABS=$(cd "$(dirname "$BTF")" && pwd)/$(basename "$BTF")
(cd "$T" && "$BTF_ABS" scan class-add lab-x labdb) > "$T/add.json" || fail "class-add: $(cat "$T/add.json")"
grep -q '"state": "not built"' "$T/add.json" && grep -q "\"dir\": \"$T/labdb\"" "$T/add.json" \
  || fail "class-add's answer (a relative dir made absolute): $(cat "$T/add.json")"
set +e
"$BTF" scan class-add lab-x "$T/labdb" > /dev/null 2> "$T/add.err"; r0=$?
set -e
[ "$r0" = 1 ] && grep -q "exists already" "$T/add.err" || fail "class-add twice: exit $r0, $(cat "$T/add.err")"
ok "btf scan class-add registers a lab's class from a relative directory; twice is refused"

# A slow second scan to drive: pause, resume, abort.
stop_btfd
conf "$T/btfd.conf" 0.3
start_btfd "$T/btfd.conf"
export BTFD_URL=$URL
"$BTF" scan submit cli-2 > "$T/sub.json" || fail "submit"
ID=$(sed -n 's/.*"id": "\([^"]*\)".*/\1/p' "$T/sub.json")
[ "$ID" = s000002 ] || fail "second id: $(cat "$T/sub.json")"
wait_steps "$ID" 1 60
"$BTF" scan pause "$ID" > /dev/null || fail "pause"
wait_state "$ID" paused 60
"$BTF" scan resume "$ID" > /dev/null || fail "resume"
wait_state "$ID" running 30
"$BTF" scan abort "$ID" > /dev/null || fail "abort"
wait_state "$ID" aborted 60
set +e
"$BTF" scan wait "$ID" > "$T/wait2.txt" 2>/dev/null; rc=$?
set -e
[ "$rc" = 3 ] || fail "wait on an aborted scan exited $rc, expected 3"
ok "pause, resume, abort; wait reports the aborted scan (exit 3)"

set +e
"$BTF" scan status s999999 > /dev/null 2> "$T/e1"; r1=$?
"$BTF" scan result "$ID" --out "$T/none.exr" > /dev/null 2> "$T/e2"; r2=$?
"$BTF" scan --url http://127.0.0.1:1 status s000001 > /dev/null 2> "$T/e3"; r3=$?
"$BTF" scan frobnicate > /dev/null 2>&1; r4=$?
"$BTF" scan status 'a/../b' > /dev/null 2>&1; r5=$?
set -e
[ "$r1" = 1 ] && grep -q 'HTTP 404' "$T/e1" || fail "unknown id: rc $r1, $(cat "$T/e1")"
[ "$r2" = 1 ] && [ ! -e "$T/none.exr" ] && [ ! -e "$T/none.exr.part" ] || fail "result of an aborted scan: rc $r2, $(cat "$T/e2")"
[ "$r3" = 1 ] || fail "no daemon: rc $r3"
[ "$r4" = 2 ] || fail "bad usage: rc $r4"
[ "$r5" = 1 ] || fail "bad id: rc $r5"
ok "errors: unknown id, no result, no daemon, bad usage, bad id"
stop_btfd

# With tokens: no token and a wrong one are refused, the right one works.
conf "$T/btfd.conf" 0.02 "" "tokens = cli-test-token-0123456789"
start_btfd "$T/btfd.conf"
export BTFD_URL=$URL
set +e
BTFD_TOKEN= "$BTF" scan list > /dev/null 2> "$T/e5"; r6=$?
BTFD_TOKEN=wrong-token-0123456789 "$BTF" scan list > /dev/null 2>&1; r7=$?
set -e
[ "$r6" = 1 ] && grep -q 'HTTP 401' "$T/e5" || fail "no token: rc $r6, $(cat "$T/e5")"
[ "$r7" = 1 ] || fail "wrong token: rc $r7"
BTFD_TOKEN=cli-test-token-0123456789 "$BTF" scan list > /dev/null || fail "right token refused"
ok "tokens: missing and wrong refused, right accepted"
stop_btfd
