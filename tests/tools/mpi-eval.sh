#!/bin/bash
# mpi-eval.sh BTF — `btf eval` under mpirun (the mpi feature): rank r runs
# the folds f with f % size == r and rank 0 writes the reports. At `tiny`,
# --unknown-only with 2 folds over 2 ranks gives one process's unknown.csv,
# unknown.md, fallback.csv and fallback.md byte for byte: its rows, the
# early-stop prefixes, the extended and fallback scans and the folds'
# calibrations all go through the merge. (The paradigms' rows go through
# the same merge; a full 2-fold eval, measured by hand, gave one process's
# eval.csv in every field but compute_s: docs/mpi.md. It costs 40 s more, so
# it is not run here.) A leather that cannot be read stops both ranks with
# the reason, and no report is written. OpenMPI's flags: ECOSYSTEM.md.
set -eu
BTF=$1
T=$(mktemp -d "${TMPDIR:-/tmp}/mpi-eval.XXXXXX")
trap 'rm -rf "$T"' EXIT
fail() { echo "FAIL: $*" >&2; exit 1; }
export OPENBLAS_NUM_THREADS=1 BTF_PROGRESS=0
MPI=(mpirun --allow-run-as-root --oversubscribe --mca oob_tcp_if_include lo --mca btl self,vader
     -x OPENBLAS_NUM_THREADS -x BTF_PROGRESS)
"$BTF" synth --preset tiny --class leather --count 12 --out "$T/db" > /dev/null 2>&1 || fail "synth"
"$BTF" eval --preset tiny --folds 2 --unknown-only --db "$T/db" --out "$T/one" > "$T/l1" 2>&1 \
  || { tail -5 "$T/l1"; fail "one process"; }
timeout 300 "${MPI[@]}" -np 2 "$BTF" eval --preset tiny --folds 2 --unknown-only --db "$T/db" \
  --out "$T/two" > "$T/l2" 2>&1 || { tail -20 "$T/l2"; fail "-np 2"; }
grep -q "rank 1 of 2: folds 1, 1 + 2" "$T/l2" || fail "rank 1 does not say which folds it ran"
grep -q "rank 1: its 1 fold(s) went to rank 0" "$T/l2" || fail "rank 1 did not send its fold"
[ "$(wc -l < "$T/one/unknown.csv")" = 19 ] || fail "unknown.csv of one process: not 2 x 9 rows"
grep -q "^| 1 |" "$T/one/fallback.md" || fail "fallback.md of one process has no fold 1"
for f in unknown.csv unknown.md fallback.csv fallback.md; do
  cmp -s "$T/one/$f" "$T/two/$f" || fail "$f differs from one process's"
done
echo "ok: 2 folds over 2 ranks write one process's unknown.csv, unknown.md, fallback.csv and fallback.md"
# fold 1 holds out the 6th leather of 12 (leather-05), which fold 0 trains
# on: cut one of its views short, and both ranks stop with the reason
cp -r "$T/db" "$T/bad"
v=$(ls "$T/bad/leather-05.btf.d/views/" | head -1)
head -c 100 "$T/bad/leather-05.btf.d/views/$v" > "$T/cut" && mv "$T/cut" "$T/bad/leather-05.btf.d/views/$v"
if timeout 300 "${MPI[@]}" -np 2 "$BTF" eval --preset tiny --folds 2 --unknown-only --db "$T/bad" \
     --out "$T/bo" > "$T/lb" 2>&1; then
  fail "a broken leather evaluated"
fi
[ "$(grep -c "leather-05.btf.d/views/$v: not a readable OpenEXR" "$T/lb")" = 2 ] \
  || { cat "$T/lb"; fail "not both ranks name the broken view"; }
[ -e "$T/bo/unknown.md" ] || [ -e "$T/bo/unknown.csv" ] && fail "a failed run wrote a report"
echo "ok: a broken leather stops both ranks with the reason, and no report is written"
