#!/bin/bash
# mpi-train.sh BTF — `btf train` under mpirun (the mpi feature): the basis
# of -np 2 and -np 3 is the single process's file byte for byte (each rank
# fits its materials, rank 0 merges them in order), each material is fitted
# exactly once, and cmp can tell bases apart (one trained without a material
# differs). A material that cannot be read on rank 1 fails every rank with
# the reason and writes no basis; more ranks than materials, and logsvd, are
# refused. With --split every material's fit is spread over all the ranks
# (distributed ALS, docs/mpi.md): at `small` (52 row blocks, 2 column
# blocks of the Grams) the fit of -np 2 and -np 3 equals one process's
# within 1e-6 of the relative objective, every rank solves a share of the
# systems and together at least (rows + columns) x sweeps, and two runs give
# the same file. OpenMPI's flags for this machine: ECOSYSTEM.md.
set -eu
BTF=$1
T=$(mktemp -d "${TMPDIR:-/tmp}/mpi-train.XXXXXX")
trap 'rm -rf "$T"' EXIT
fail() { echo "FAIL: $*" >&2; exit 1; }
export OPENBLAS_NUM_THREADS=1
MPI=(mpirun --allow-run-as-root --oversubscribe --mca oob_tcp_if_include lo --mca btl self,vader
     -x OPENBLAS_NUM_THREADS)
"$BTF" synth --preset tiny --class leather --count 5 --out "$T/db" > /dev/null 2>&1 || fail "synth"
"$BTF" train --db "$T/db" --out "$T/b1.exr" --iters 3 > "$T/l1" 2>&1 || { cat "$T/l1"; fail "one process"; }
for np in 2 3; do
  timeout 120 "${MPI[@]}" -np $np "$BTF" train --db "$T/db" --out "$T/b$np.exr" --iters 3 \
    > "$T/l$np" 2>&1 || { cat "$T/l$np"; fail "-np $np"; }
  cmp -s "$T/b1.exr" "$T/b$np.exr" || fail "-np $np: the basis differs from one process's"
  n=$(grep -c "fit error" "$T/l$np")
  [ "$n" = 5 ] || { cat "$T/l$np"; fail "-np $np: $n material fits, not 5"; }
  for m in 0 1 2 3 4; do
    [ "$(grep -c "leather-0$m .*fit error" "$T/l$np")" = 1 ] || fail "-np $np: leather-0$m not fitted once"
  done
  echo "ok: -np $np trains the single process's basis byte for byte, each of 5 materials once"
done
"$BTF" train --db "$T/db" --out "$T/bx.exr" --iters 3 --exclude leather-04 > /dev/null 2>&1
cmp -s "$T/b1.exr" "$T/bx.exr" && fail "a basis without leather-04 compares equal: cmp cannot tell"
# a view of leather-01 (rank 1's at -np 2) cut short
cp -r "$T/db" "$T/bad"
v=$(ls "$T/bad/leather-01.btf.d/views/" | head -1)
head -c 100 "$T/bad/leather-01.btf.d/views/$v" > "$T/cut" && mv "$T/cut" "$T/bad/leather-01.btf.d/views/$v"
if timeout 120 "${MPI[@]}" -np 2 "$BTF" train --db "$T/bad" --out "$T/bb.exr" --iters 3 > "$T/lb" 2>&1; then
  fail "a broken material on rank 1 trained"
fi
[ -e "$T/bb.exr" ] && fail "a failed run left a basis"
grep -q "rank 1 of 2 failed" "$T/lb" || { cat "$T/lb"; fail "rank 0 does not say that rank 1 failed"; }
grep -q "leather-01\|$v" "$T/lb" || { cat "$T/lb"; fail "no rank names the broken material"; }
echo "ok: a broken material on rank 1 fails both ranks, says where, and writes no basis"
timeout 60 "${MPI[@]}" -np 6 "$BTF" train --db "$T/db" --out "$T/b6.exr" > "$T/l6" 2>&1 && fail "6 ranks for 5 materials ran"
grep -q "6 ranks for 5 materials" "$T/l6" || { cat "$T/l6"; fail "6 ranks: no reason"; }
timeout 60 "${MPI[@]}" -np 2 "$BTF" train --db "$T/db" --out "$T/bl.exr" --method logsvd > "$T/ll" 2>&1 && fail "logsvd ran under mpirun"
grep -q "runs in one process" "$T/ll" || { cat "$T/ll"; fail "logsvd: no reason"; }
echo "ok: more ranks than materials, and logsvd under mpirun, are refused with the reason"

# --split: one material's fit over the ranks
"$BTF" synth --preset small --class leather --count 1 --out "$T/dbs" > /dev/null 2>&1 || fail "synth small"
fits() { exrheader "$1" 2>/dev/null | grep -o '"fit_mean_rel":[0-9.e+-]*' | cut -d: -f2; }
"$BTF" train --db "$T/dbs" --out "$T/s1.exr" --iters 2 > "$T/ls1" 2>&1 || { cat "$T/ls1"; fail "small, one process"; }
[ "$(fits "$T/s1.exr" | wc -l)" = 1 ] || fail "no fit in the basis meta"
for np in 2 3; do
  timeout 300 "${MPI[@]}" -np $np "$BTF" train --db "$T/dbs" --out "$T/s$np.exr" --iters 2 --split \
    > "$T/ls$np" 2>&1 || { cat "$T/ls$np"; fail "--split -np $np"; }
  paste <(fits "$T/s1.exr") <(fits "$T/s$np.exr") |
    awk '{d = $1 - $2; if (d < 0) d = -d; if (!(d <= 1e-6 * $1)) bad = 1; print} END {exit bad}' \
    > "$T/cmp$np" || { cat "$T/cmp$np"; fail "--split -np $np: a fit differs from one process's by more than 1e-6"; }
  # rows 26,136, columns 768, 2 sweeps: every system of a sweep solved once
  for mat in leather-00; do
    tot=0
    for r in $(seq 0 $((np - 1))); do
      k=$(sed -n "s/.*$mat: rank $r of $np solved \([0-9]*\) .*/\1/p" "$T/ls$np")
      [ -n "$k" ] && [ "$k" -gt 0 ] || { cat "$T/ls$np"; fail "--split -np $np: rank $r solved nothing of $mat"; }
      tot=$((tot + k))
    done
    [ "$tot" -ge $(((26136 + 768) * 2)) ] || fail "--split -np $np: $tot systems for $mat"
  done
  echo "ok: --split -np $np: each material's fit over $np ranks equals one process's within 1e-6 ($(tr '\t\n' '  ' < "$T/cmp$np"))"
done
timeout 300 "${MPI[@]}" -np 2 "$BTF" train --db "$T/dbs" --out "$T/s2b.exr" --iters 2 --split \
  > /dev/null 2>&1 || fail "--split -np 2, again"
cmp -s "$T/s2.exr" "$T/s2b.exr" || fail "--split -np 2 twice: the bases differ"
echo "ok: --split is deterministic: two -np 2 runs write the same file"
"$BTF" train --db "$T/dbs" --out "$T/sx.exr" --split > "$T/lsx" 2>&1 && fail "--split ran in one process"
grep -q "needs --method fast and mpirun" "$T/lsx" || { cat "$T/lsx"; fail "--split alone: no reason"; }
echo "ok: --split without mpirun is refused with the reason"
