#!/bin/bash
# check-layers-fails.sh SRCDIR — the layer check can fail: on a copy of the
# modules with one upward include added at a time (core/ including daemon/,
# model/ including sim/, a hardware driver including sim/), it must fail and
# name the file and line; on the untouched copy it must pass.
set -eu
SRC=$1
T=$(mktemp -d "${TMPDIR:-/tmp}/layers.XXXXXX")
trap 'rm -rf "$T"' EXIT
for m in core model solver patterns sim simscan drivers config daemon tools; do
  cp -r "$SRC/$m" "$T/$m"
done
bash "$SRC/tests/check-layers.sh" "$T" > "$T/out.ok" 2>&1 || { cat "$T/out.ok"; echo "FAIL: the copy does not pass"; exit 1; }
# inject FILE HEADER WHAT: the check must fail on FILE's new last line alone
inject() {
  local f=$1 inc=$2 what=$3
  cp "$T/$f" "$T/$f.orig"
  local n; n=$(wc -l < "$T/$f")
  echo "#include \"$inc\"" >> "$T/$f"
  if bash "$SRC/tests/check-layers.sh" "$T" > "$T/out" 2>&1; then
    echo "FAIL: $f including $inc passed the check"; exit 1
  fi
  grep -q "$f:$((n + 1)): $what" "$T/out" || { cat "$T/out"; echo "FAIL: the failure does not name $f:$((n + 1))"; exit 1; }
  [ "$(grep -c '^FAIL:' "$T/out")" = 1 ] || { cat "$T/out"; echo "FAIL: more than the one include failed"; exit 1; }
  mv "$T/$f.orig" "$T/$f"
}
inject core/rig.c daemon/http.h "core includes daemon"
inject model/camera.c sim/sim.h "model includes sim"
inject drivers/rig-aravis.c sim/sim.h "drivers includes sim"
echo "ok: the check passes the tree and fails each upward include, naming its file and line"
