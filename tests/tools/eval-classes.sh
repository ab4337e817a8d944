#!/usr/bin/env bash
# eval-classes.sh BTF — `btf eval --preset tiny --classes --folds 3` end to
# end (issue 23: can the frames choose the class?). Checks what it wrote
# against an independent reading of its own CSV, not against an earlier run:
#  - classes.csv has the documented header and 3 rows (the prefixes) for
#    each of the 9 held-out samples (3 folds x leather, fabric, metal), each
#    sample's class read from its name, every residual and error finite and
#    positive, the prefixes' rig time rising to the whole schedule's;
#  - "chosen" is the class of the lowest held-out residual, recomputed here;
#  - classes.md's confusion matrices and "N of M right" are those counts;
#  - the rule is far better than chance: at least 7 of 9 right on the whole
#    schedule (measured: 8; at --folds 8, 23 of 24).
set -u
BTF=$1
. "$(dirname "$0")/util.sh"
"$BTF" eval --preset tiny --classes --folds 3 --out "$T/ev" > "$T/out.md" 2> "$T/err" 
check "btf eval --classes exits 0" '[ $? -eq 0 ] && [ -s "$T/ev/classes.md" ] && [ -s "$T/ev/classes.csv" ]'
check "the report is printed" 'cmp -s "$T/out.md" "$T/ev/classes.md"'
python3 - "$T/ev/classes.csv" "$T/ev/classes.md" <<'PY' || fail=1
import csv, math, re, sys
rows = list(csv.DictReader(open(sys.argv[1])))
cls = ["leather", "fabric", "metal"]
hdr = ["fold", "sample", "class", "steps", "rig_time_s", "chosen"] + \
      [f"{a}_{c}" for c in cls for a in ("heldout", "log_rmse")]
ok = True
def bad(msg):
    global ok
    print("FAIL:", msg); ok = False
if list(rows[0].keys()) != hdr: bad(f"header {list(rows[0].keys())}")
if len(rows) != 27: bad(f"{len(rows)} rows, expected 27")
samples = {}
for r in rows:
    samples.setdefault(r["sample"], []).append(r)
    if r["class"] != r["sample"].rsplit("-", 1)[0]: bad(f"class of {r['sample']}: {r['class']}")
    ho = [float(r[f"heldout_{c}"]) for c in cls]
    e = [float(r[f"log_rmse_{c}"]) for c in cls]
    if not all(math.isfinite(x) and x > 0 for x in ho + e): bad(f"non-finite or zero in {r}")
    if r["chosen"] != cls[min(range(3), key=lambda k: ho[k])]: bad(f"chosen {r['chosen']} in {r}")
if len(samples) != 9: bad(f"{len(samples)} samples")
for s, rs in samples.items():
    t = [float(r["rig_time_s"]) for r in rs]; st = [int(r["steps"]) for r in rs]
    if st != sorted(st) or t != sorted(t) or len(rs) != 3: bad(f"prefixes of {s}: {st} {t}")
md = open(sys.argv[2]).read()
full = [rs[-1] for rs in samples.values()]
right = sum(r["chosen"] == r["class"] for r in full)
m = re.search(r"## On the whole schedule.*?\n\n(.*?)\n\n(\d+) of (\d+) right", md, re.S)
if not m or int(m.group(2)) != right or int(m.group(3)) != 9: bad(f"md count vs {right} of 9")
else:
    for t in cls:
        row = re.search(rf"^\| {t} \| (\d+) \| (\d+) \| (\d+) \|$", m.group(1), re.M)
        want = [sum(r["class"] == t and r["chosen"] == c for r in full) for c in cls]
        if not row or [int(x) for x in row.groups()] != want: bad(f"confusion row {t}: want {want}")
print(f"whole schedule: {right} of 9 right")
if right < 7: bad(f"only {right} of 9 right")
sys.exit(0 if ok else 1)
PY
exit $fail
