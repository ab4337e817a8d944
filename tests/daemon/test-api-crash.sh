#!/bin/bash
# test-api-crash.sh — kill -9 at random moments during a scan, five times,
# restarting btfd after each: the scan is re-queued, resumes from its
# recorded frames, completes, no recorded step is ever lost (steps_done
# never goes back, every recorded step's spool frame is on disk), and the
# result equals an uninterrupted scan of the same schedule and noise seed.
. "$(dirname "$0")/lib.sh"

conf "$T/btfd.conf" 0.05
start_btfd "$T/btfd.conf"
OPTS='"n_s": 60, "noise_seed": 7'
submit "{\"sample\": \"ref\", $OPTS}"
REF=$SCAN
wait_state "$REF" completed 120
ok "reference scan $REF completed"

submit "{\"sample\": \"crash\", $OPTS}"
K=$SCAN
wait_state "$K" running 20
LAST=0
KILLS=0
RUNNING_KILLS=0
for round in 1 2 3 4 5 6 7; do
  [ "$KILLS" -ge 5 ] && break
  # a random moment: after the scan has made progress in this life of the
  # daemon (the first round: anywhere, homing included), 0 .. 0.6 s more
  [ "$round" -gt 1 ] && wait_steps "$K" $((LAST + 2)) 60
  sleep "$(awk -v r=$RANDOM 'BEGIN{printf "%.2f", 0.6 * r / 32767}')"
  api GET "/api/v1/scans/$K"
  ST=$(jfield state)
  [ "$ST" = completed ] && break
  N=$(jfield steps_done)
  [ "$N" -ge "$LAST" ] || fail "steps_done went back from $LAST to $N"
  LAST=$N
  kill9_btfd
  KILLS=$((KILLS + 1))
  [ "$ST" = running ] && RUNNING_KILLS=$((RUNNING_KILLS + 1))
  echo "kill -9 #$KILLS at step $N ($ST)"
  start_btfd "$T/btfd.conf"
  api GET "/api/v1/scans/$K"
  N2=$(jfield steps_done)
  [ "$N2" -ge "$LAST" ] || fail "after restart steps_done $N2 < $LAST recorded before the kill"
  NF=$(ls "$T/state/scans/$K/frames" 2>/dev/null | grep -c '^s[0-9]*\.exr$' || true)
  [ "$NF" -ge "$N2" ] || fail "$N2 steps recorded but only $NF spool frames"
  ls "$T/state/scans/$K/frames" 2>/dev/null | grep -q '\.tmp' && echo "(a .tmp spool file from the kill; never recorded)"
  [ "$(jfield state)" = completed ] && break
done
[ "$KILLS" -ge 5 ] || fail "only $KILLS kills before the scan ended"
# A clean stop (SIGTERM) mid-scan takes the same road: interrupted, resumed.
api GET "/api/v1/scans/$K"
if [ "$(jfield state)" = running ]; then
  N=$(jfield steps_done)
  stop_btfd
  start_btfd "$T/btfd.conf"
  api GET "/api/v1/scans/$K"
  [ "$(jfield steps_done)" -ge "$N" ] || fail "SIGTERM lost steps: $N -> $(body)"
  grep -q "interrupted by shutdown; resumes on restart" "$LOG" || fail "no clean interruption"
  ok "SIGTERM at step $N: interrupted cleanly, resumed on restart"
fi
[ "$RUNNING_KILLS" -ge 3 ] || fail "only $RUNNING_KILLS kills hit a running scan"
wait_state "$K" completed 120
api GET "/api/v1/scans/$K"
TOTAL=$(jfield steps_total)
[ "$(jfield steps_done)" = "$TOTAL" ] || fail "incomplete: $(body)"
[ "$(jfield resumes)" -ge 1 ] || fail "resumes: $(body)"
ok "$KILLS kills ($RUNNING_KILLS while running), resumed $(jfield resumes) times, completed $TOTAL steps"
"$TRUTH" compare "$T/state/scans/$K/result.exr" "$T/state/scans/$REF/result.exr" 1e-4 \
  || fail "resumed result differs from the uninterrupted one"
"$TRUTH" truth "$T/state/scans/$K/result.exr" tiny leather 1 0.15 || fail "truth"
ok "resumed result equals the uninterrupted one"
stop_btfd

# kill -9 between the last frame and the final solve (issue 19, item 13):
# the resumed scan replays every frame and solves; its final running error
# is the uninterrupted scan's to the last digit (each residual as its live
# frame predicted it, from running_err.tsv), as is its result. The moment
# is caught by polling: every step recorded while the scan still runs. The
# final solve at tiny is short, so a kill sent on that answer can land
# after it: the restarted btfd then finds the scan completed, never
# resumed. That try missed the window, and the next sample tries again.
caught=""
for try in 1 2 3 4 5 6; do
  start_btfd "$T/btfd.conf"
  [ "$try" = 1 ] && { api GET "/api/v1/scans/$REF"; REF_ERR=$(jfield final_err); }
  submit "{\"sample\": \"last-$try\", $OPTS}"
  L=$SCAN
  TOTAL=60
  killed=""
  while :; do
    api GET "/api/v1/scans/$L"
    ST=$(jfield state) N=$(jfield steps_done)
    [ "$ST" = completed ] && break
    if [ "$ST" = running ] && [ "$N" = "$TOTAL" ]; then
      kill9_btfd
      killed=1
      break
    fi
    sleep 0.02
  done
  if [ -z "$killed" ]; then stop_btfd; continue; fi
  start_btfd "$T/btfd.conf"
  wait_state "$L" completed 120
  api GET "/api/v1/scans/$L"
  if [ "$(jfield resumes)" -ge 1 ]; then caught=$L; break; fi
  echo "try $try: the kill landed after the final solve (completed, never resumed); again"
  stop_btfd
done
[ -n "$caught" ] || fail "6 scans completed before a kill between their last frame and the final solve"
GOT_ERR=$(jfield final_err)
[ -n "$REF_ERR" ] && [ "$GOT_ERR" = "$REF_ERR" ] \
  || fail "final_err after a kill before the final solve: $GOT_ERR, uninterrupted $REF_ERR"
"$TRUTH" compare "$T/state/scans/$caught/result.exr" "$T/state/scans/$REF/result.exr" 1e-4 \
  || fail "the result after a kill before the final solve differs from the uninterrupted one"
ok "kill -9 after all $TOTAL frames, before the final solve (try $try): final_err $GOT_ERR, the uninterrupted scan's"
stop_btfd
