# lib.sh — what the REST tests share: start btfd as a real process on a free
# loopback port (it binds port 0 and logs the port it got, so there is no
# race with another test picking the same one), talk to it with curl, stop
# it by PID. Sourced by test-api-*.sh; $1 of the test is the btfd binary,
# $2 the truth helper. Each test runs in its own temporary directory, removed
# at exit, and kills the daemon it started (only that PID) on any exit.
set -eu
BTFD=$1
TRUTH=${2:-}
T=$(mktemp -d "${TMPDIR:-/tmp}/btfd-api.XXXXXX")
PID=""
URL=""
TOKEN=""
LOG="$T/btfd.log"
: > "$LOG"

EXTRA_PIDS=""  # other processes a test starts, stopped by PID at exit
EXTRA_MOUNTS="" # file systems a test mounts under $T, unmounted at exit
cleanup() {
  if [ -n "$PID" ] && kill -0 "$PID" 2>/dev/null; then
    kill -9 "$PID" 2>/dev/null || true
    wait "$PID" 2>/dev/null || true
  fi
  for p in $EXTRA_PIDS; do
    kill "$p" 2>/dev/null || true
    wait "$p" 2>/dev/null || true
  done
  for m in $EXTRA_MOUNTS; do umount "$m" 2>/dev/null || true; done
  rm -rf "$T"
}
trap cleanup EXIT

fail() {
  echo "FAIL: $*" >&2
  echo "--- last lines of the btfd log:" >&2
  tail -25 "$LOG" >&2 || true
  exit 1
}
ok() { echo "ok: $*"; }

# A config for tests: the tiny preset, a fast simulated clock. Extra lines
# (KEY=VALUE in SECTION order) come from stdin-free arguments: conf FILE
# TIME_SCALE [extra INI text].
conf() {
  cat > "$1" <<EOC
[daemon]
log_level = info
${4:-}
[rig]
sim.time_scale = $2
${3:-}
[defaults]
preset = tiny
select_trials = 200
select_time_s = 0
# leather unless a test says otherwise: the built-in class auto builds
# every class on first use, which test-api-classes and the demo exercise
class = leather
# no fallback unless a test says otherwise (a later line wins): it builds
# another schedule and calibration on first use, and extends every sample
# the basis cannot explain; test-api-fallback exercises it
fallback = none
EOC
}

# start_btfd CONF: starts, waits (10 s) for the "listening on" line.
start_btfd() {
  launch_btfd "$BTFD" --config "$1" --state-dir "$T/state" --listen 127.0.0.1:0
}

# launch_btfd COMMAND...: runs COMMAND (btfd, or `env VAR=... btfd`, which
# execs it, so $! is btfd's PID) in the background with its output in the
# log, and waits (10 s) for the "listening on" line; sets PID and URL.
launch_btfd() {
  local before
  before=$(wc -l < "$LOG")
  "$@" >> "$LOG" 2>&1 &
  PID=$!
  local port="" i
  for i in $(seq 1 200); do
    port=$(tail -n +"$((before + 1))" "$LOG" | sed -n 's/.*listening on 127\.0\.0\.1:\([0-9]*\).*/\1/p' | head -1)
    [ -n "$port" ] && break
    kill -0 "$PID" 2>/dev/null || fail "btfd exited during start"
    sleep 0.05
  done
  [ -n "$port" ] || fail "btfd did not report its port"
  URL="http://127.0.0.1:$port"
}

stop_btfd() {
  kill -TERM "$PID"
  local i
  for i in $(seq 1 200); do
    kill -0 "$PID" 2>/dev/null || break
    sleep 0.05
  done
  kill -0 "$PID" 2>/dev/null && fail "btfd did not stop within 10 s of SIGTERM"
  wait "$PID" || fail "btfd exited with status $? after SIGTERM"
  PID=""
}

kill9_btfd() {
  kill -9 "$PID"
  wait "$PID" 2>/dev/null || true
  PID=""
}

# api METHOD PATH [BODY]: sets CODE and writes the body to $T/resp.
api() {
  local auth=()
  [ -n "$TOKEN" ] && auth=(-H "Authorization: Bearer $TOKEN")
  if [ $# -ge 3 ]; then
    CODE=$(curl -s -D "$T/hdrs" -o "$T/resp" -w '%{http_code}' -X "$1" "${auth[@]}" \
           -H 'Content-Type: application/json' --data-binary "$3" "$URL$2")
  else
    CODE=$(curl -s -D "$T/hdrs" -o "$T/resp" -w '%{http_code}' -X "$1" "${auth[@]}" "$URL$2")
  fi
}
body() { cat "$T/resp"; }
# jfield KEY: a top-level scalar of the last response (compact JSON).
jfield() { sed -n "s/.*\"$1\":\(\"[^\"]*\"\|[^,}]*\).*/\1/p" "$T/resp" | head -1 | tr -d '"'; }
expect() { # expect CODE what
  [ "$CODE" = "$1" ] || fail "$2: HTTP $CODE, expected $1: $(body)"
}

submit() { # submit BODY -> SCAN id; the 202 names the new scan in Location too
  api POST /api/v1/scans "$1"
  expect 202 "submit $1"
  SCAN=$(jfield id)
  tr -d '\r' < "$T/hdrs" | grep -qx "Location: /api/v1/scans/$SCAN" \
    || fail "submit $1: no Location: /api/v1/scans/$SCAN in $(tr -d '\r' < "$T/hdrs" | tr '\n' '|')"
}

# wait_state ID STATE SECONDS: polls GET until the state matches.
wait_state() {
  local i n=$(( $3 * 20 ))
  for i in $(seq 1 "$n"); do
    api GET "/api/v1/scans/$1"
    [ "$(jfield state)" = "$2" ] && return 0
    sleep 0.05
  done
  fail "scan $1 did not reach $2 in $3 s (now: $(body))"
}
# wait_steps ID N SECONDS: until steps_done >= N.
wait_steps() {
  local i n=$(( $3 * 20 ))
  for i in $(seq 1 "$n"); do
    api GET "/api/v1/scans/$1"
    [ "$(jfield steps_done)" -ge "$2" ] 2>/dev/null && return 0
    sleep 0.05
  done
  fail "scan $1 did not reach $2 steps in $3 s (now: $(body))"
}

# check_metrics FILE: a /metrics body in the Prometheus text format as
# btfd promises it (issue 22, item 6): every sample's metric has its # HELP
# and # TYPE lines before it, btfd_build_info names the version, and while a
# scan runs its series carry the scan's id as a label
check_metrics() {
  python3 - "$1" <<'PY'
import re, sys
help_, type_, errs = set(), {}, []
running = None
for line in open(sys.argv[1]):
    line = line.rstrip("\n")
    if line.startswith("# HELP "):
        help_.add(line.split()[2])
    elif line.startswith("# TYPE "):
        type_[line.split()[2]] = line.split()[3]
    elif line:
        m = re.match(r'([a-z_]+)(\{[^}]*\})? (\S+)$', line)
        if not m:
            errs.append("not a sample: " + line)
            continue
        name, labels, value = m.groups()
        if name not in help_ or name not in type_:
            errs.append("no HELP/TYPE before " + name)
        if name == "btfd_build_info" and not re.match(r'\{version="[0-9][^"]*"\}$', labels or ""):
            errs.append("build_info: " + line)
        if name == "btfd_scan_running":
            running = value == "1"
        if name.startswith("btfd_scan_") and name != "btfd_scan_running" and \
                not re.match(r'\{scan="s[0-9]+"\}$', labels or ""):
            errs.append("a running scan's series without its id: " + line)
        if type_.get(name) == "counter" and not name.endswith("_total"):
            errs.append("a counter not named _total: " + name)
if "btfd_build_info" not in type_:
    errs.append("no btfd_build_info")
for e in errs:
    print(e, file=sys.stderr)
sys.exit(1 if errs else 0)
PY
}
