#!/bin/bash
# test-api-defaults.sh — btfd with no config file at all (only the port,
# and the state directory through systemd's STATE_DIRECTORY): the built-in
# defaults serve loopback without authentication on the simulated rig at
# the `small` preset, and POST {"sample": NAME} alone is accepted and starts
# building the default basis. A SIGTERM during that build stops the daemon
# within seconds (the build is abandoned, not waited for), and the next
# start re-queues the scan to resume.
. "$(dirname "$0")/lib.sh"

start_bare() {
  launch_btfd env STATE_DIRECTORY="$T/sd" "$BTFD" --listen 127.0.0.1:0
}
start_bare
grep -q "state $T/sd, rig sim/sim/sim, preset small, no authentication, loopback only" "$LOG" \
  || fail "built-in defaults: $(grep listening "$LOG")"
submit '{"sample": "first"}'
wait_state "$SCAN" running 20
api GET "/api/v1/scans/$SCAN"
[ "$(jfield phase)" = preparing ] || fail "phase: $(body)"
for i in $(seq 1 100); do grep -q "first use: training" "$LOG" && break; sleep 0.05; done
grep -q "first use: training the default basis for rig small" "$LOG" || fail "no training started"
T0=$(date +%s)
stop_btfd
[ $(( $(date +%s) - T0 )) -le 8 ] || fail "stop took $(( $(date +%s) - T0 )) s"
grep -q "build is abandoned" "$LOG" || fail "no abandon message"
[ ! -e "$T/sd/defaults/"*/basis.exr ] || fail "a basis file exists after an abandoned build"
[ ! -e "$T/sd/defaults/"*/logbasis.exr ] || fail "a log basis file exists after an abandoned build"
ok "no-config daemon: small preset, loopback, POST {sample}; SIGTERM mid-build stops in time"
start_bare
api GET "/api/v1/scans/$SCAN"
[ "$(jfield resumes)" = 1 ] || fail "not re-queued: $(body)"
stop_btfd
ok "the interrupted scan is re-queued on the next start"

# An operator's abort while a scan prepares its defaults (here 64 training
# samples at tiny, seconds of building): 202 at once, the build stops at
# its next check, the scan ends aborted with nothing built left behind, and
# the next scan builds the defaults in full and completes. Pause and stop
# have nothing to act on yet: 409 naming why.
conf "$T/tiny.ini" 0.001
sed -i 's/^select_trials = 200$/select_trials = 200\ntrain_count = 64/' "$T/tiny.ini"
grep -q "^train_count = 64" "$T/tiny.ini" || fail "the config did not take train_count"
launch_btfd "$BTFD" --config "$T/tiny.ini" --state-dir "$T/st2" --listen 127.0.0.1:0
submit '{"sample": "leather-01"}'
for i in $(seq 1 200); do grep -q "first use: training" "$LOG" && break; sleep 0.05; done
grep -q "first use: training" "$LOG" || fail "no build started"
api POST "/api/v1/scans/$SCAN/pause"
expect 409 "pause while preparing"
grep -q "has taken nothing to pause yet" "$T/resp" || fail "pause while preparing: $(body)"
T0=$(date +%s%N)
api POST "/api/v1/scans/$SCAN/abort"
expect 202 "abort while preparing"
wait_state "$SCAN" aborted 20
MS=$(( ($(date +%s%N) - T0) / 1000000 ))
[ "$(jfield message)" = "aborted while preparing its defaults" ] || fail "message: $(body)"
[ "$(jfield steps_done)" = 0 ] || fail "steps: $(body)"
ls "$T/st2/defaults/"*/basis.exr >/dev/null 2>&1 && fail "a basis file exists after an aborted build"
grep -q "training cancelled" "$LOG" || fail "the build did not stop on the cancel"
ABORTED=$SCAN
submit '{"sample": "leather-02"}'
wait_state "$SCAN" completed 180
ls "$T/st2/defaults/"*/basis.exr >/dev/null 2>&1 || fail "no basis after the next scan's build"
api GET "/api/v1/scans/$ABORTED"
[ "$(jfield state)" = aborted ] || fail "the aborted scan is now $(jfield state)"
stop_btfd
ok "abort while preparing: 202, $ABORTED aborted in $MS ms with nothing built; the next scan built and completed; pause is 409"
