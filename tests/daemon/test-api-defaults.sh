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
