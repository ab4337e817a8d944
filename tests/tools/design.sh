#!/usr/bin/env bash
# design.sh BTF — the expected error against the simulated one, through the
# commands a lab runs, on the tiny preset: a log basis trained without
# leather-11 (btf train --method logsvd), the S-matrix and arcs of 3 at n_s
# 8 and 12 planned with both designs (btf plan --design kappa|bayes, the
# brightness from the database less the held-out), leather-11 captured
# through btf simulate (btfd's executor: metering, retakes, noise seed 5)
# and fitted by btf reconstruct --log-basis (btfd's final fit). Each plan's
# printed expected log-RMSE must be within 1.5x of the true one (issue 25's
# bound), and the Bayesian design's at or below the kappa design's (the
# figure it optimises). The 1.5x bound fails when the figure is taken at the
# median texel alone (1.4-1.8x on the S-matrix), so it can fail.
set -u
BTF=$1
. "$(dirname "$0")/util.sh"

"$BTF" synth --preset tiny --class leather --count 12 --seed 1 --out "$T/all" 2>/dev/null
mkdir -p "$T/db"
for m in "$T"/all/leather-*.btf.d; do
  [[ $m == */leather-11.btf.d ]] || ln -s "$m" "$T/db/"
done
"$BTF" train --db "$T/db" --method logsvd --out "$T/log.exr" 2>/dev/null
check "log basis" '[ -f "$T/log.exr" ]'
for code in smatrix arc:3; do
  for n in 8 12; do
    for ds in kappa bayes; do
      t=${code/:/}-$n-$ds
      out=$("$BTF" plan --basis "$T/log.exr" --ns $n --code $code --design $ds --db "$T/db" \
              --out "$T/$t.json" 2>&1)
      ex=$(sed -n 's/^expected log-RMSE \([0-9.]*\).*/\1/p' <<<"$out")
      "$BTF" simulate --schedule "$T/$t.json" --btf "$T/all/leather-11.btf.d" --out "$T/fr-$t" \
        --noise-seed 5 >/dev/null 2>&1
      rec=$("$BTF" reconstruct --basis "$T/log.exr" --log-basis "$T/log.exr" --schedule \
              "$T/$t.json" --frames "$T/fr-$t" --out "$T/r-$t.exr" \
              --truth "$T/all/leather-11.btf.d" 2>&1)
      tr=$(sed -n 's/.*log-RMSE \([0-9.]*\),.*/\1/p' <<<"$rec" | tail -1)
      echo "$code n_s $n $ds design: expected log-RMSE $ex, simulated $tr"
      check "$t: expected $ex within 1.5x of the simulated $tr" \
        'le "$tr" "$ex" 1.5 && le "$ex" "$tr" 1.5'
      eval "ex_$ds=$ex"
    done
    check "$code n_s $n: the Bayesian design's expected $ex_bayes above the kappa's $ex_kappa" \
      'le "$ex_bayes" "$ex_kappa" 1'
  done
done
exit $fail
