#!/bin/bash
# test-e2e-check.sh — the judge of the dry runs can fail. e2e-check reads a
# hand-made record of a 2-step scan (schedule, spool attributes, btf-emu's
# log, 11 fake cameras' logs, GET /scans and /metrics) that is right, and
# passes it; then the same record with one thing wrong at a time, each of
# which it must fail with the check that names it:
#   a pattern lit after the step's trigger, a pattern still settling (or
#   never settled) at it, the LEDs cut between a step's
#   triggers, a lit LED below full drive, the table at another angle, a
#   camera triggered with another exposure, a camera short of a trigger, a
#   step missing from the spool, a rig time off the plan.
# No namespace, no device: runs anywhere.
#   test-e2e-check.sh E2E_CHECK
set -eu
CHECK=$1
T=$(mktemp -d "${TMPDIR:-/tmp}/e2e-check.XXXXXX")
trap 'rm -rf "$T"' EXIT
fail() { echo "FAIL: $*" >&2; exit 1; }

# Times: seconds after B (unix), chosen near midnight UTC so the cameras'
# time-of-day stamps cross it (23:59:59.5 + 1.2 s).
B=1797119999.5       # 2026-12-12 23:59:59.5 UTC
at() { awk -v b="$B" -v s="$1" 'BEGIN { printf "%.6f", b + s }'; }
tod() { # tod S: [HH:MM:SS.mmm] of B + S, UTC
  awk -v b="$B" -v s="$1" 'BEGIN { t = b + s; d = t - int(t / 86400) * 86400
    printf "[%02d:%02d:%06.3f]", int(d / 3600), int(d / 60) % 60, d - int(d / 60) * 60 }'
}

make_good() { # the right record in $T/good
  local d=$T/good c
  rm -rf "$d"
  mkdir -p "$d"
  at -1 > "$d/t0"
  cat > "$d/schedule.json" <<EOF
{"format": "btfd-schedule", "version": 1, "n_led": 198,
 "rotations_deg": [0, 30, 60, 90, 120, 150, 180, 210, 240, 270, 300, 330],
 "patterns": [[0, 1, 2], [3, 4]],
 "steps": [{"rotation": 1, "pattern": 0, "exposures_s": [0.002, 0.004]},
           {"rotation": 2, "pattern": 1, "exposures_s": [0.003]}],
 "predicted_time_s": 1.2}
EOF
  {
    printf '{"step":0,"rot":1,"pat":0,"n_cam":11,"rig_time_s":0.9,"exposures_s":[0.002,0.004],'
    printf '"applied_unix_s":%s,"shot_unix_s":%s}\n' "$(at 0.802)" "$(at 0.803)"
    printf '{"step":1,"rot":2,"pat":1,"n_cam":11,"rig_time_s":1.2,"exposures_s":[0.003],'
    printf '"applied_unix_s":%s,"shot_unix_s":%s}\n' "$(at 1.202)" "$(at 1.203)"
  } > "$d/frames.jsonl"
  printf '%s\n' '{"id":"s000001","state":"completed","steps_done":2,"steps_total":2,' \
    '"frames_done":22,"rig_elapsed_s":1.2}' | tr -d '\n' > "$d/scan.json"
  printf 'btfd_rig_camera_frames_total 33\nbtfd_rig_camera_missing_packets_total 0\n' \
    > "$d/metrics.txt"
  printf 'btfd_rig_camera_underruns_total 0\n' >> "$d/metrics.txt"
  {
    echo "$(at 0.000) home from=0"
    echo "$(at 0.500) home-done at=0"
    echo "$(at 0.510) move from=0 to=30000 slow=1"
    echo "$(at 0.760) move-done at=30000"
    echo "$(at 0.700) apply seq=1 n=3 leds=0:65535,1:65535,2:65535"
    echo "$(at 0.800) settled seq=1"
    echo "$(at 0.900) move from=30000 to=60000 slow=1"
    echo "$(at 1.000) apply seq=2 n=2 leds=3:65535,4:65535"
    echo "$(at 1.150) move-done at=60000"
    echo "$(at 1.200) settled seq=2"
  } > "$d/emu.log"
  for c in $(seq 0 10); do
    local w="device> [GvFakeCamera::handle_control_packet] Write register command"
    {
      echo "$(tod 0.804) $w 288 -> 2000"
      echo "$(tod 0.805) $w 780 -> 1"
      echo "$(tod 0.850) $w 288 -> 4000"
      echo "$(tod 0.851) $w 780 -> 1"
      echo "$(tod 1.204) $w 288 -> 3000"
      echo "$(tod 1.205) $w 780 -> 1"
    } > "$d/cam$(printf %02d "$c").log"
  done
}

# bad NAME WHAT SED_FILE SED_EXPR: a copy of the good record with SED_EXPR
# applied to SED_FILE must fail, with a FAIL line matching WHAT.
bad() {
  local d=$T/$1
  rm -rf "$d"
  cp -r "$T/good" "$d"
  sed -i "$4" "$d/$3"
  if "$CHECK" flow "$d" 0.15 > "$d/out" 2>&1; then
    cat "$d/out" >&2
    fail "$1: e2e-check passed a record with $2"
  fi
  grep -q "^FAIL: .*$2" "$d/out" || { cat "$d/out" >&2; fail "$1: no FAIL line naming '$2'"; }
  echo "ok: $1 fails: $(grep '^FAIL' "$d/out" | head -1)"
}

make_good
"$CHECK" flow "$T/good" 0.15 > "$T/good.out" 2>&1 || { cat "$T/good.out" >&2; fail "the right record does not pass"; }
[ "$(grep -c '^ok:' "$T/good.out")" -ge 7 ] || { cat "$T/good.out" >&2; fail "too few checks ran"; }
echo "ok: the right record passes ($(grep -c '^ok:' "$T/good.out") checks)"

bad lit-late "pattern" emu.log "s/^$(at 1.000 | sed 's/\./\\./') apply/$(at 1.206) apply/"
bad settle-late "settled" emu.log "s/^$(at 1.200 | sed 's/\./\\./') settled/$(at 1.206) settled/"
bad never-settled "settled" emu.log "/ settled seq=2/d"
bad cut-mid "safety-off" emu.log "/ move from=30000 to=60000/i $(at 0.830) safety-off reason=interlock"
bad dim-led "level" emu.log "s/3:65535,4:65535/3:65535,4:30000/"
bad wrong-angle "rotation 2" emu.log "s/move-done at=60000/move-done at=90000/"
bad wrong-exposure "ExposureTimeAbs" cam04.log "s/288 -> 4000/288 -> 4100/"
bad lost-trigger "triggers" cam07.log "\$d"
bad lost-frame "spool" frames.jsonl "1d"
bad slow-rig "rig time" scan.json "s/\"rig_elapsed_s\":1.2/\"rig_elapsed_s\":2.0/"
echo "ok: e2e-check fails each wrong record by the check that names it"
