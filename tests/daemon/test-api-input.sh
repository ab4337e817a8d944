#!/bin/bash
# test-api-input.sh — bad input never crashes btfd nor corrupts its store:
# malformed JSON, wrong types, unknown fields and ids, a 10 MB body (with a
# length and chunked), path traversal in the sample name, wrong content
# types and methods, random bytes; each gets its 4xx with an {"error":
# {"code","message"}} body and the daemon keeps serving. Then tokens:
# missing or wrong is 401 (GET /health stays open), the right one works;
# a non-loopback address without tokens is refused at start; and
# --check-config on good and bad files.
. "$(dirname "$0")/lib.sh"
CONF_SHIPPED=$3

conf "$T/btfd.conf" 0.01
start_btfd "$T/btfd.conf"
submit '{"sample": "good"}'
GOOD=$SCAN

bad() { # bad CODE ERRCODE METHOD PATH [BODY]
  local want=$1 ecode=$2
  shift 2
  api "$@"
  [ "$CODE" = "$want" ] || fail "$1 $2 ${3:-}: HTTP $CODE, expected $want: $(body)"
  grep -q "^{\"error\":{\"code\":\"$ecode\",\"message\":\"[^\"]" "$T/resp" \
    || fail "$1 $2: error body: $(body)"
}
bad 400 invalid_json POST /api/v1/scans '{"sample": "a",'
bad 400 invalid_json POST /api/v1/scans 'not json'
bad 400 invalid_json POST /api/v1/scans '["sample"]'
bad 400 invalid_json POST /api/v1/scans ''
bad 400 invalid_json POST /api/v1/scans '{"sample": "a", "sample": "b"}'
bad 400 invalid_argument POST /api/v1/scans '{}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": 5}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": null}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "n_s": "12"}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "n_s": 1.5}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "n_s": 0}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "n_s": 99999999999}'
# tiny's S-matrix: 4 rotations x 31 patterns; more is refused at submit, named
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "n_s": 125}'
grep -q "n_s = 125: a default scan takes 1..124 samples (4 rotations x 31 patterns" "$T/resp" \
  || fail "n_s beyond the rig not explained: $(body)"
bad 400 invalid_argument POST /api/v1/batches '{"start_at": "2030-01-01T00:00:00Z", "missed": "skip", "scans": [{"sample": "a", "n_s": 600}]}'
grep -q "scans\[0\]: field n_s = 600" "$T/resp" || fail "a batch's n_s beyond the rig not named: $(body)"
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "early_stop": 1}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "target_err": -1}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "target_log_rmse": -1}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "target_log_rmse": "0.3"}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "stop_gain": 0}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "stop_gain": 1}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "stop_gain": -0.1}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "stop_gain": "0.1"}'
grep -q "stop_gain" "$T/resp" || fail "bad stop_gain not named: $(body)"
# a stop rule that would never apply (no early stop here) is refused, not kept
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "target_log_rmse": 0.3}'
grep -q "early_stop" "$T/resp" || fail "a stop rule without early_stop: $(body)"
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "stop_gain": 0.1, "early_stop": false}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "plateau_rel": 0.01}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "colour": "red"}'
grep -q "unknown field 'colour' (known: sample, n_s, early_stop, target_err, target_log_rmse, stop_gain, plateau_rel, plateau_steps, noise_seed, basis, schedule, log_basis, final_fit, class, budget_s, code, rotations)" "$T/resp" \
  || fail "unknown field not named with the known ones: $(body)"
# every body's unknown field is answered the same way, with what is known
bad 400 invalid_argument POST /api/v1/batches '{"start_at": "2030-01-01T00:00:00Z", "scans": [], "when": 1}'
grep -q "unknown field 'when' (known: start_at, missed, scans)" "$T/resp" || fail "batch field: $(body)"
bad 400 invalid_argument POST /api/v1/classes '{"name": "x", "dir": "/x", "size": 1}'
grep -q "unknown field 'size' (known: name, dir)" "$T/resp" || fail "class field: $(body)"
bad 400 invalid_argument POST /api/v1/queue/clear '{"all": true}'
grep -q "unknown field 'all' (no fields)" "$T/resp" || fail "queue/clear field: $(body)"
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "basis": "b.exr"}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "basis": "../x", "schedule": "y"}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "final_fit": "best"}'
grep -q "final_fit" "$T/resp" || fail "bad final_fit not named: $(body)"
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "final_fit": 1}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "final_fit": "relative", "log_basis": "l.exr"}'
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "basis": "b.exr", "schedule": "s.json", "final_fit": "log"}'
grep -q "needs a 'log_basis'" "$T/resp" || fail "library log fit without a log basis: $(body)"
bad 400 invalid_argument POST /api/v1/scans '{"sample": "a", "log_basis": "../l.exr"}'
for s in '../../etc/passwd' '..' 'a/b' '/abs' '.hidden' 'a..b' '' 'x y' "$(printf 'a%.0s' $(seq 1 64))" 'é'; do
  bad 400 invalid_argument POST /api/v1/scans "{\"sample\": \"$s\"}"
done
ok "malformed JSON, wrong types, unknown fields, path traversal: 400"

head -c 10485760 /dev/zero | tr '\0' 'a' > "$T/big"
CODE=$(curl -s -o "$T/resp" -w '%{http_code}' -X POST -H 'Content-Type: application/json' \
       --data-binary @"$T/big" "$URL/api/v1/scans")
[ "$CODE" = 413 ] || fail "10 MB body: $CODE"
CODE=$(curl -s -o "$T/resp" -w '%{http_code}' -X POST -H 'Content-Type: application/json' \
       -H 'Transfer-Encoding: chunked' --data-binary @"$T/big" "$URL/api/v1/scans")
[ "$CODE" = 413 ] || fail "10 MB chunked body: $CODE"
grep -q '"code":"payload_too_large"' "$T/resp" || fail "413 body: $(body)"
ok "10 MB body: 413 (declared length and chunked)"

CODE=$(curl -s -o "$T/resp" -w '%{http_code}' -X POST -H 'Content-Type: text/plain' \
       --data-binary '{"sample":"a"}' "$URL/api/v1/scans")
[ "$CODE" = 415 ] || fail "text/plain: $CODE"
# the media type exactly, in any case, with or without parameters: '{}'
# passes the type check and fails validation (400), never queueing a scan
for ct in 'application/json' 'Application/JSON; charset=utf-8' 'application/json ;charset=UTF-8'; do
  CODE=$(curl -s -o "$T/resp" -w '%{http_code}' -X POST -H "Content-Type: $ct" \
         --data-binary '{}' "$URL/api/v1/scans")
  [ "$CODE" = 400 ] || fail "Content-Type '$ct': $CODE, expected the body's 400"
done
for ct in 'application/jsonx' 'application/json-seq' 'text/json'; do
  CODE=$(curl -s -o "$T/resp" -w '%{http_code}' -X POST -H "Content-Type: $ct" \
         --data-binary '{"sample":"a"}' "$URL/api/v1/scans")
  [ "$CODE" = 415 ] || fail "Content-Type '$ct': $CODE, expected 415"
done
bad 404 not_found GET /api/v1/scans/s999999
bad 404 not_found GET /api/v1/scans/abc
bad 404 not_found GET /api/v1/scans/s1x
bad 404 not_found POST /api/v1/scans/s999999/pause
bad 404 not_found GET /api/v1/scans/$GOOD/nope
bad 404 not_found GET /api/v1/batches/b999999
bad 404 not_found GET /api/v1/nope
bad 404 not_found GET /nope
CODE=$(curl -s --path-as-is -o "$T/resp" -w '%{http_code}' "$URL/api/v1/scans/../../../etc/passwd")
[ "$CODE" = 404 ] || fail "traversal in the URL: $CODE"
bad 405 method_not_allowed DELETE /api/v1/scans
bad 405 method_not_allowed GET /api/v1/scans/$GOOD/pause
bad 405 method_not_allowed PUT /api/v1/queue
bad 400 invalid_argument GET '/api/v1/scans?state=sleeping'
bad 400 invalid_argument GET '/api/v1/scans?limit=0'
bad 400 invalid_argument POST /api/v1/scans/$GOOD/pause '{"immediate": "yes"}'
bad 400 invalid_argument POST /api/v1/scans/$GOOD/stop '{"force": true}'
bad 400 invalid_argument POST /api/v1/queue/move '{"id": 3, "position": 0}'
bad 400 invalid_argument POST /api/v1/queue/move "{\"id\": \"$GOOD\", \"position\": -1}"
bad 400 invalid_argument POST /api/v1/queue/clear '{"all": true}'
bad 400 invalid_argument POST /api/v1/batches '{"scans": [{"sample": "a"}]}'
bad 400 invalid_argument POST /api/v1/batches '{"start_at": "tomorrow", "scans": [{"sample": "a"}]}'
bad 400 invalid_argument POST /api/v1/batches '{"start_at": "2030-01-01T00:00:00+02:00", "scans": [{"sample": "a"}]}'
bad 400 invalid_argument POST /api/v1/batches '{"start_at": 0, "missed": "maybe", "scans": [{"sample": "a"}]}'
bad 400 invalid_argument POST /api/v1/batches '{"start_at": 0, "scans": []}'
bad 400 invalid_argument POST /api/v1/batches '{"start_at": 0, "scans": [{"sample": "ok"}, {"sample": "../x"}]}'
grep -q 'scans\[1\]' "$T/resp" || fail "batch error does not name the entry: $(body)"
ok "unknown ids and routes 404, methods 405, bad commands/queue/batch bodies 400"

for i in $(seq 1 100); do
  head -c $((RANDOM % 3000 + 1)) /dev/urandom > "$T/rnd"
  CODE=$(curl -s -o "$T/resp" -w '%{http_code}' -X POST -H 'Content-Type: application/json' \
         --data-binary @"$T/rnd" "$URL/api/v1/scans")
  [ "$CODE" = 400 ] || fail "random body $i: HTTP $CODE"
done
ok "100 random bodies: 400"

kill -0 "$PID" || fail "btfd died"
api GET /health
expect 200 "health after bad input"
wait_state "$GOOD" completed 60
api GET /api/v1/scans
[ "$(grep -o '"id":"s[0-9]*"' "$T/resp" | wc -l)" = 1 ] || fail "bad input created scans: $(body)"
stop_btfd
ok "daemon kept serving; the store holds exactly the one good scan"

# -- tokens
TOK=0123456789abcdef0123456789abcdef
conf "$T/tok.conf" 0.01 "" "tokens = $TOK, another-token-of-enough-length"
start_btfd "$T/tok.conf"
bad 401 unauthorized GET /api/v1/scans
TOKEN=wrong; bad 401 unauthorized GET /api/v1/scans
TOKEN=0123456789abcdef0123456789abcdeX; bad 401 unauthorized GET /api/v1/scans
TOKEN=${TOK}0; bad 401 unauthorized GET /api/v1/scans
TOKEN=""; bad 401 unauthorized GET /metrics
CODE=$(curl -s -o "$T/resp" -w '%{http_code}' -H "Authorization: Basic $TOK" "$URL/api/v1/scans")
[ "$CODE" = 401 ] || fail "Basic scheme accepted"
api GET /health
expect 200 "health needs no token"
TOKEN=$TOK; api GET /api/v1/scans/$GOOD
expect 200 "right token"
TOKEN=another-token-of-enough-length; api GET /metrics
expect 200 "second token"
# the scheme in any case (RFC 9110), the token exactly
CODE=$(curl -s -o "$T/resp" -w '%{http_code}' -H "Authorization: bearer $TOK" "$URL/api/v1/scans")
[ "$CODE" = 200 ] || fail "scheme 'bearer' refused: $CODE"
CODE=$(curl -s -o "$T/resp" -w '%{http_code}' -H "Authorization: BEARER $TOK" "$URL/api/v1/scans")
[ "$CODE" = 200 ] || fail "scheme 'BEARER' refused: $CODE"
CODE=$(curl -s -o "$T/resp" -w '%{http_code}' -H "Authorization: Bearer ${TOK^^}" "$URL/api/v1/scans")
[ "$CODE" = 401 ] || fail "an upper-cased token accepted: $CODE"
TOKEN=""
# a second btfd on the same state directory is refused as "in use"; one
# that cannot open the lock file is told what is really wrong
if timeout 10 "$BTFD" --config "$T/tok.conf" --state-dir "$T/state" --listen 127.0.0.1:0 > "$T/out2" 2>&1; then
  fail "a second btfd started on a state directory in use"
fi
grep -q "is in use by another btfd" "$T/out2" || fail "second btfd: $(cat "$T/out2")"
stop_btfd
ok "tokens: missing or wrong 401, right 200, /health open; a second btfd refused"
mkdir -p "$T/odd/scans" "$T/odd/btfd.lock"
if timeout 10 "$BTFD" --config "$T/tok.conf" --state-dir "$T/odd" --listen 127.0.0.1:0 > "$T/out3" 2>&1; then
  fail "started with a lock file it cannot open"
fi
grep -q "cannot open .*btfd.lock for writing" "$T/out3" && ! grep -q "in use" "$T/out3" \
  || fail "an unopenable lock file reported as: $(cat "$T/out3")"
ok "an unopenable state directory says why, not \"in use\""

# -- listening off loopback needs tokens; --check-config
if "$BTFD" --config "$T/btfd.conf" --state-dir "$T/state" --listen 0.0.0.0:0 > "$T/out" 2>&1; then
  fail "started on 0.0.0.0 without tokens"
fi
grep -q "tokens are required" "$T/out" || fail "refusal message: $(cat "$T/out")"
"$BTFD" --check-config "$CONF_SHIPPED" > "$T/out" 2>&1 || fail "shipped btfd.conf: $(cat "$T/out")"
printf '[daemon]\nlisten = 0.0.0.0:8470\ntokens = %s\n' "$TOK" > "$T/c1.conf"
"$BTFD" --check-config "$T/c1.conf" > /dev/null 2>&1 || fail "0.0.0.0 with tokens refused"
check_bad() { # check_bad TEXT EXPECTED-MESSAGE
  printf "$1" > "$T/c.conf"
  if "$BTFD" --check-config "$T/c.conf" > "$T/out" 2>&1; then fail "accepted: $1"; fi
  grep -q -- "$2" "$T/out" || fail "message for '$1': $(cat "$T/out")"
}
check_bad '[daemon]\nlisten = 127.0.0.1:8470\nlistne = 1\n' 'c.conf:3: unknown key .listne.'
check_bad '[deamon]\nlisten = 127.0.0.1:1\n' 'c.conf:2: unknown section'
check_bad '[daemon]\nmax_body_kib = 0\n' 'c.conf:2: max_body_kib'
check_bad '[daemon]\ntokens = short\n' 'c.conf:2: tokens'
check_bad '[daemon]\nlisten = localhost:80\n' 'not a numeric IP'
check_bad '[rig]\ncamra = sim\n' "c.conf:2: unknown key 'camra' in \[rig\]"
check_bad '[rig]\ncamera = laser\n' "camera = 'laser': no such backend"
check_bad '[defaults]\npreset = nosuchrig\n' 'preset'
check_bad '[defaults]\nn_s = -3\n' 'c.conf:2: n_s'
check_bad '[defaults]\ncode = hadamard\n' 'c.conf:2: code'
check_bad '[defaults]\ncode = arc:0\n' 'c.conf:2: code'
check_bad '[defaults]\ncode = arc:3x\n' 'c.conf:2: code'
check_bad '[defaults]\ncode = klimit:0\n' 'c.conf:2: code'
check_bad '[defaults]\ncode = klimit:\n' 'c.conf:2: code'
# the name is valid, but the small preset has 198 LEDs: refused against the rig
check_bad '[defaults]\ncode = arc:199\n' "\\[defaults\\] code 'arc:199': K must be a whole number in 1..198"
for c in arc:3 klimit:4 identity; do
  printf '[defaults]\ncode = %s\n' "$c" > "$T/c2.conf"
  "$BTFD" --check-config "$T/c2.conf" > "$T/out" 2>&1 || fail "code = $c refused: $(cat "$T/out")"
done
check_bad '[defaults]\nfinal_fit = logarithmic\n' 'c.conf:2: final_fit'
check_bad '[defaults]\nlog_gamma = -1\n' 'c.conf:2: log_gamma'
check_bad '[defaults]\nlog_shrink_rank = 0\n' 'c.conf:2: log_shrink_rank'
check_bad '[defaults]\nauto_switch = sometimes\n' "c.conf:2: auto_switch = 'sometimes': expected yes or no"
check_bad '[defaults]\nauto_switch_extend = 2\n' 'c.conf:2: auto_switch_extend'
check_bad '[defaults]\nauto_probe_steps = -1\n' 'c.conf:2: auto_probe_steps'
check_bad 'garbage line\n' 'c.conf:1'
# each backend's own keys and values, as its open reads them (issue 19, item 8)
check_bad '[rig]\nsim.noise = maybe\n' "sim.noise = 'maybe' is not on/off"
check_bad '[rig]\nsim.nosie = on\n' "unknown key 'sim.nosie'"
check_bad '[rig]\nsim.material = wood:1\n' 'sim.material'
check_bad '[rig]\nfault = camera.explode@1\n' 'fault'
# the sim's physics file is btfd's to read (the drivers get the records)
check_bad '[rig]\nsim.rig = no-such-rig-file.ini\n' "sim.rig = 'no-such-rig-file.ini'"
printf '[rig]\nsim.rig = no-such-rig-file.ini\n' > "$T/sr.conf"
if "$BTFD" --config "$T/sr.conf" --state-dir "$T/sr" --listen 127.0.0.1:0 > "$T/out" 2>&1; then
  fail "btfd started with sim.rig naming no file"
fi
grep -q "sim.rig = 'no-such-rig-file.ini'" "$T/out" || fail "start with a bad sim.rig: $(cat "$T/out")"
printf '[rig]\nlight = modbus\nmodbus.uri = tcp://127.0.0.1:1\n' > "$T/mb.conf"
if "$BTFD" --check-config "$T/mb.conf" > "$T/out" 2>&1; then
  check_bad '[rig]\nlight = modbus\nmodbus.uri = tcp://127.0.0.1:1\nmodbus.timeout_ms = 0\n' 'modbus.timeout_ms'
  check_bad '[rig]\nstage = modbus\nmodbus.uri = tcp://127.0.0.1:1\nmodbus.axis = circular\n' 'modbus.axis'
fi
ok "--check-config: shipped file valid, bad keys/values refused with file:line"

# -- a database damaged under a running btfd answers 5xx with the store's
# error, never 200 with empty lists
conf "$T/dmg.conf" 0.01 ""
rm -rf "$T/state"
start_btfd "$T/dmg.conf"
api GET /api/v1/queue
expect 200 "queue before the damage"
python3 - "$T/state/btfd.db" <<'PY' || fail "could not damage the database"
import sqlite3, sys
c = sqlite3.connect(sys.argv[1])
c.executescript("ALTER TABLE scans RENAME TO gone; DROP TABLE batches; ALTER TABLE frames RENAME TO gone2;")
c.close()
PY
for u in /api/v1/queue /api/v1/batches /metrics; do
  api GET "$u"
  [ "$CODE" = 500 ] || fail "GET $u on a damaged database: $CODE, expected 500: $(body)"
done
grep -q '"code":"io_error"' "$T/resp" || grep -q 'store: counts' "$T/resp" \
  || fail "the damaged database's error is not said: $(body)"
stop_btfd
ok "a damaged database: queue, batches and metrics answer 500 with the store's error"

# -- scan ids never repeat: a deleted btfd.db beside a spool is refused,
# and --archive-spool moves the old scans aside with ids after theirs
conf "$T/ids.conf" 0 ""
rm -rf "$T/state"
start_btfd "$T/ids.conf"
submit '{"sample": "first", "n_s": 4}'
FIRST=$SCAN
wait_state "$FIRST" completed 120
stop_btfd
rm -f "$T/state/btfd.db" "$T/state/btfd.db-wal" "$T/state/btfd.db-shm"
if timeout 20 "$BTFD" --config "$T/ids.conf" --state-dir "$T/state" --listen 127.0.0.1:0 > "$T/out4" 2>&1; then
  fail "started on an empty database beside a spool"
fi
grep -q "holds 1 scans (up to $FIRST) that btfd.db does not know" "$T/out4" \
  || fail "an empty database beside a spool: $(tail -3 "$T/out4")"
[ -f "$T/state/scans/$FIRST/result.exr" ] || fail "the refused start touched the old result"
launch_btfd "$BTFD" --config "$T/ids.conf" --state-dir "$T/state" --listen 127.0.0.1:0 --archive-spool
ls -d "$T"/state/scans-archive-*/"$FIRST" > /dev/null 2>&1 || fail "the old scan was not archived"
submit '{"sample": "second", "n_s": 4}'
[ "$SCAN" != "$FIRST" ] && [ "${SCAN#s}" -gt "${FIRST#s}" ] \
  || fail "after the archive the new scan got id $SCAN (the old one was $FIRST)"
stop_btfd
ok "a lost btfd.db beside a spool is refused; --archive-spool moves $FIRST aside, the next scan is $SCAN"
