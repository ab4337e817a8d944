#!/usr/bin/env bash
# Runs `systemd-analyze verify` on the unit files as built, with ExecStart
# pointing at the built executables (verify checks that they exist).
# systemd-analyze only *warns* on unknown keys and bad values, so any output
# at all is a failure. Skipped (77) where systemd-analyze is not installed.
# usage: verify.sh BUILT_UNIT_DIR TIMER_FILE BTFD_EXE BTF_EXE
set -u
command -v systemd-analyze >/dev/null || { echo "SKIP: no systemd-analyze"; exit 77; }
units=$1 timer=$2 btfd=$(realpath "$3") btf=$(realpath "$4")
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for u in btfd.service btfd-batch.service; do
  [[ -f $units/$u ]] || { echo "FAIL: $units/$u missing"; exit 1; }
  sed -e "s#^ExecStart=[^ ]*/btfd #ExecStart=$btfd #" \
      -e "s#^ExecStart=[^ ]*/btf #ExecStart=$btf #" "$units/$u" >"$tmp/$u"
done
cp "$timer" "$tmp/"
# The hardening must actually be there: a unit that lost it still verifies.
for k in Type=notify WatchdogSec= StateDirectory=btfd NoNewPrivileges=yes ProtectSystem=strict \
         SystemCallFilter=@system-service ProtectProc=invisible PrivateMounts=yes; do
  grep -q "^$k" "$tmp/btfd.service" || { echo "FAIL: btfd.service lacks $k"; exit 1; }
done
# a reload that reloads nothing must not be offered
! grep -q '^ExecReload=' "$tmp/btfd.service" || { echo "FAIL: btfd.service offers a reload btfd does not do"; exit 1; }
grep -q '^Unit=\|^OnCalendar=' "$tmp/btfd-batch.timer" || { echo "FAIL: timer has no OnCalendar"; exit 1; }
fail=0
for u in btfd.service btfd-batch.service btfd-batch.timer; do
  out=$(cd "$tmp" && SYSTEMD_LOG_LEVEL=notice systemd-analyze verify --man=no "$tmp/$u" 2>&1)
  if [[ -n $out ]]; then
    echo "FAIL: systemd-analyze verify $u:"; echo "$out"; fail=1
  else
    echo "ok: $u"
  fi
done
exit $fail
