#!/usr/bin/env bash
# cli.sh BTF — the `btf` command line end to end on the tiny preset:
# synth -> info -> train (fast and reference, and log-SVD) -> project, plus
# the usage errors. Checks numbers against what they must be, not against
# an earlier run: a material projected onto a basis it was trained in fits at
# least as well as the held-out one, and the exit codes are 0/1/2 as documented.
set -u
BTF=$1
T=$(mktemp -d "${TMPDIR:-/tmp}/btf-cli-XXXXXX")
trap 'rm -rf "$T"' EXIT
fail=0
check() { if ! eval "$2"; then echo "FAIL: $1" >&2; fail=1; fi; }

"$BTF" synth --preset tiny --class leather --count 4 --seed 7 --out "$T/db" 2>"$T/synth.err"
check "synth exits 0" '[ $? -eq 0 ]'
check "synth wrote 4 entries" '[ $(ls -d "$T"/db/*.btf.d | wc -l) -eq 4 ]'

"$BTF" info "$T/db/leather-00.btf.d" >"$T/info.txt"
check "info names the rig" 'grep -q "24 LEDs x 3 cameras x 4 rotations, 8 x 8 texels" "$T/info.txt"'
check "info shows provenance" 'grep -q "provenance: {" "$T/info.txt"'

# d = 3 x 6 keeps every per-material column, so the merge loses nothing.
"$BTF" train --db "$T/db" --exclude leather-03 --rank 6 --dims 18 --out "$T/basis.exr" 2>"$T/train.err"
check "train exits 0" '[ $? -eq 0 ]'
check "train used 3 materials" 'grep -q "3 materials" "$T/train.err"'
check "train skipped the held-out" '! grep -q "leather-03 " "$T/train.err"'
"$BTF" info "$T/basis.exr" >"$T/binfo.txt"
check "basis info" 'grep -q "d = 18, basis only" "$T/binfo.txt"'

"$BTF" project --json --basis "$T/basis.exr" --btf "$T/db/leather-00.btf.d" >"$T/p0.json"
"$BTF" project --json --basis "$T/basis.exr" --btf "$T/db/leather-03.btf.d" >"$T/p3.json"
check "project json" 'grep -q "\"mean_rel\"" "$T/p3.json"'
# The merged span holds leather-00's own rank-6 basis, and the weighted
# projection is optimal for its span: it fits at least as well as the WLRA.
e0=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/p0.json")
f0=$(sed -n 's/.*leather-00 *rank 6: fit error (mean relative) \([0-9.e+-]*\).*/\1/p' "$T/train.err")
check "projection of a training material ($e0) <= its own fit ($f0)" \
  'awk -v a="$e0" -v b="$f0" "BEGIN{exit !(b > 0 && a >= 0 && a <= b * 1.001 + 1e-5)}"'

"$BTF" train --db "$T/db" --method reference --iters 3 --rank 4 --dims 8 --out "$T/ref.exr" 2>/dev/null
check "reference train" '[ $? -eq 0 ] && [ -f "$T/ref.exr" ]'
"$BTF" train --db "$T/db" --method logsvd --dims 8 --out "$T/log.exr" 2>/dev/null
check "logsvd train" '[ $? -eq 0 ]'
"$BTF" project --basis "$T/log.exr" --btf "$T/db/leather-03.btf.d" >"$T/plog.txt"
check "logsvd project" 'grep -q "log-RMSE" "$T/plog.txt"'

# Usage errors exit 2, run-time errors 1, each with a message.
"$BTF" train --db "$T/db" 2>"$T/e1"; check "missing --out is a usage error" '[ $? -eq 2 ] && [ -s "$T/e1" ]'
"$BTF" train --db "$T/nonesuch" --out "$T/x.exr" 2>"$T/e2"; check "missing db fails" '[ $? -eq 1 ] && grep -q nonesuch "$T/e2"'
"$BTF" synth --preset tiny --count zero --out "$T/x" 2>"$T/e3"; check "bad --count" '[ $? -eq 2 ] && grep -q count "$T/e3"'
"$BTF" synth --preset nonesuch --out "$T/x" 2>"$T/e4"; check "bad preset" '[ $? -eq 1 ] && grep -q nonesuch "$T/e4"'
"$BTF" project --basis "$T/db/leather-00.btf.d/btf.json" --btf "$T/db/leather-00.btf.d" 2>"$T/e5"; check "not an EXR" '[ $? -eq 1 ] && [ -s "$T/e5" ]'
"$BTF" import --utia "$T/nonesuch" --out "$T/imp.btf.d" 2>"$T/e6"; check "import of a missing set fails" '[ $? -eq 1 ] && grep -q nonesuch "$T/e6" && [ ! -e "$T/imp.btf.d/btf.json" ]'
"$BTF" frobnicate 2>/dev/null; check "unknown command" '[ $? -eq 2 ]'
check "no partial output left" '[ ! -e "$T/x.exr" ] && ! ls "$T"/*.tmp >/dev/null 2>&1'

exit $fail
