#!/usr/bin/env bash
# bench/design.sh — the expected-error design (btf plan --design bayes,
# patterns.h BTF_GREEDY_BAYES) against the κ design, through the product's
# commands: each fold trains a log basis without its held-out leather (btf
# train --method logsvd), plans both designs on it for every code and n_s
# (brightness from the database less the held-out, as btfd's defaults plan),
# captures the held-out leather through btf simulate (btfd's executor:
# metering, retakes, noise seed 5) and fits it with btf reconstruct
# --log-basis (btfd's final fit). Prints one row per plan, then per code and
# n_s the ratios bayes / kappa of the true log-RMSE and of the rig time, and
# the expected log-RMSE's ratio to the true one.
#   bench/design.sh BTF DB_DIR OUT_DIR [HOLDOUT...]
#   (defaults: leather-11 leather-05; NS="13 18 25 50", CODES="smatrix arc:5")
set -euo pipefail
BTF=$1 DB=$2 OUT=$3
shift 3
if (($#)); then HOLD=("$@"); else HOLD=(leather-11 leather-05); fi
NS=${NS:-13 18 25 50}
CODES=${CODES:-smatrix arc:5}
mkdir -p "$OUT"
rows=$OUT/rows.tsv
printf 'fold\tcode\tn_s\tdesign\trig_s\texpected\ttrue\tmean_rel\n' > "$rows"
for h in "${HOLD[@]}"; do
  db=$OUT/db-$h
  rm -rf "$db" && mkdir -p "$db"
  for m in "$DB"/leather-*.btf.d; do
    [[ $(basename "$m" .btf.d) == "$h" ]] || ln -s "$(readlink -f "$m")" "$db/"
  done
  lb=$OUT/lb-$h.exr
  [[ -f $lb ]] || "$BTF" train --db "$db" --class leather --method logsvd --out "$lb" >/dev/null 2>&1
  for code in $CODES; do
    for n in $NS; do
      for ds in kappa bayes; do
        tag=$h-${code/:/}-$n-$ds
        plan=$("$BTF" plan --basis "$lb" --ns "$n" --code "$code" --design "$ds" --db "$db" \
                 --out "$OUT/$tag.json" 2>/dev/null)
        ex=$(sed -n 's/^expected log-RMSE \([0-9.]*\).*/\1/p' <<<"$plan")
        rm -rf "$OUT/fr-$tag"
        "$BTF" simulate --schedule "$OUT/$tag.json" --btf "$DB/$h.btf.d" --out "$OUT/fr-$tag" \
          --noise-seed 5 >/dev/null 2>&1
        rec=$("$BTF" reconstruct --basis "$lb" --log-basis "$lb" --schedule "$OUT/$tag.json" \
                --frames "$OUT/fr-$tag" --out "$OUT/r-$tag.exr" --truth "$DB/$h.btf.d" 2>&1)
        rm -rf "$OUT/fr-$tag" "$OUT/r-$tag.exr"
        rig=$(sed -n 's/.*rig time \([0-9.]*\) s.*/\1/p' <<<"$rec" | head -1)
        tru=$(sed -n 's/.*log-RMSE \([0-9.]*\),.*/\1/p' <<<"$rec" | tail -1)
        mr=$(sed -n 's/.*mean relative error \([0-9.]*\),.*/\1/p' <<<"$rec" | tail -1)
        printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$h" "$code" "$n" "$ds" "$rig" "$ex" "$tru" "$mr" |
          tee -a "$rows"
      done
    done
  done
done
python3 - "$rows" <<'PY'
import csv, statistics as st, sys
rows = list(csv.DictReader(open(sys.argv[1]), delimiter='\t'))
key = lambda r: (r['fold'], r['code'], r['n_s'])
by = {}
for r in rows:
    by.setdefault(key(r), {})[r['design']] = r
print('\n| code | n_s | fold | kappa log-RMSE | bayes log-RMSE | ratio | kappa rig s | bayes rig s | ratio |')
print('|---|---|---|---|---|---|---|---|---|')
er, tr, pr = [], [], []
for k in sorted(by, key=lambda k: (k[1], int(k[2]), k[0])):
    a, b = by[k].get('kappa'), by[k].get('bayes')
    if not a or not b: continue
    e = float(b['true']) / float(a['true']); t = float(b['rig_s']) / float(a['rig_s'])
    er.append(e); tr.append(t)
    print(f"| {k[1]} | {k[2]} | {k[0]} | {float(a['true']):.4f} | {float(b['true']):.4f} | {e:.3f} "
          f"| {float(a['rig_s']):.0f} | {float(b['rig_s']):.0f} | {t:.3f} |")
for r in rows:
    pr.append(float(r['true']) / float(r['expected']))
print(f"\nbayes / kappa, median over {len(er)}: log-RMSE {st.median(er):.3f} "
      f"(min {min(er):.3f}, max {max(er):.3f}), rig time {st.median(tr):.3f}")
print(f"true / expected log-RMSE over {len(pr)} plans: median {st.median(pr):.3f}, "
      f"min {min(pr):.3f}, max {max(pr):.3f}; within 1.5x: {sum(1/1.5 <= p <= 1.5 for p in pr)}")
PY
