#!/bin/bash
# check-layers-fails.sh SRCDIR — the layer check can fail: on a copy of the
# modules with one upward include added (core/ including daemon/), it must
# fail and name the file and line; on the untouched copy it must pass.
set -eu
SRC=$1
T=$(mktemp -d "${TMPDIR:-/tmp}/layers.XXXXXX")
trap 'rm -rf "$T"' EXIT
for m in core solver patterns sim simscan drivers config daemon tools; do
  cp -r "$SRC/$m" "$T/$m"
done
bash "$SRC/tests/check-layers.sh" "$T" > "$T/out.ok" 2>&1 || { cat "$T/out.ok"; echo "FAIL: the copy does not pass"; exit 1; }
n=$(wc -l < "$T/core/rig.c")
echo '#include "daemon/http.h"' >> "$T/core/rig.c"
if bash "$SRC/tests/check-layers.sh" "$T" > "$T/out" 2>&1; then
  echo "FAIL: an include of daemon/ in core/ passed the check"; exit 1
fi
grep -q "core/rig.c:$((n + 1)): core includes daemon" "$T/out" || { cat "$T/out"; echo "FAIL: the failure does not name core/rig.c:$((n + 1))"; exit 1; }
echo "ok: the check passes the tree and fails an upward include, naming core/rig.c:$((n + 1))"
