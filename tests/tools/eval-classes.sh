#!/usr/bin/env bash
# eval-classes.sh BTF — `btf eval --preset tiny --classes --folds 3` end to
# end (issue 23: can the frames choose the class?). Checks what it wrote
# against an independent reading of its own CSV, not against an earlier run:
#  - classes.csv has the documented header and 3 rows (the prefixes) for
#    each of the 12 held-out samples (3 folds x leather, fabric, metal,
#    broad), each
#    sample's class read from its name, every residual and error finite and
#    positive, the prefixes' rig time rising to the whole schedule's;
#  - "chosen" is the class of the lowest held-out residual among leather,
#    fabric and metal (what class auto compares by default), "chosen_all"
#    among all four, both recomputed here;
#  - classes.md's confusion matrices and "N of M right" are those counts:
#    the main ones over the 9 samples of the three, the last over all 12;
#  - the rule is far better than chance: at least 7 of 9 right on the whole
#    schedule (chance: 3; measured 8; at --folds 8, 23 of 24).
set -u
BTF=$1
. "$(dirname "$0")/util.sh"
"$BTF" eval --preset tiny --classes --folds 3 --out "$T/ev" > "$T/out.md" 2> "$T/err" 
check "btf eval --classes exits 0" '[ $? -eq 0 ] && [ -s "$T/ev/classes.md" ] && [ -s "$T/ev/classes.csv" ]'
check "the report is printed" 'cmp -s "$T/out.md" "$T/ev/classes.md"'
python3 - "$T/ev/classes.csv" "$T/ev/classes.md" <<'PY' || fail=1
import csv, math, re, sys
rows = list(csv.DictReader(open(sys.argv[1])))
allc = ["leather", "fabric", "metal", "broad"]
cls = allc[:3]
N = 3 * len(allc)
hdr = ["fold", "sample", "class", "steps", "rig_time_s", "chosen", "chosen_all"] + \
      [f"{a}_{c}" for c in allc for a in ("heldout", "log_rmse")]
ok = True
def bad(msg):
    global ok
    print("FAIL:", msg); ok = False
if list(rows[0].keys()) != hdr: bad(f"header {list(rows[0].keys())}")
if len(rows) != 3 * N: bad(f"{len(rows)} rows, expected {3 * N}")
samples = {}
for r in rows:
    samples.setdefault(r["sample"], []).append(r)
    if r["class"] != r["sample"].rsplit("-", 1)[0]: bad(f"class of {r['sample']}: {r['class']}")
    ho = [float(r[f"heldout_{c}"]) for c in allc]
    e = [float(r[f"log_rmse_{c}"]) for c in allc]
    if not all(math.isfinite(x) and x > 0 for x in ho + e): bad(f"non-finite or zero in {r}")
    if r["chosen"] != cls[min(range(3), key=lambda k: ho[k])]: bad(f"chosen {r['chosen']} in {r}")
    if r["chosen_all"] != allc[min(range(4), key=lambda k: ho[k])]: bad(f"chosen_all in {r}")
if len(samples) != N: bad(f"{len(samples)} samples")
for s, rs in samples.items():
    t = [float(r["rig_time_s"]) for r in rs]; st = [int(r["steps"]) for r in rs]
    if st != sorted(st) or t != sorted(t) or len(rs) != 3: bad(f"prefixes of {s}: {st} {t}")
md = open(sys.argv[2]).read()
full = [rs[-1] for rs in samples.values()]
def table(title, names, key):
    """the md section's confusion matrix and count against the CSV's"""
    rows = [r for r in full if r["class"] in names]
    right = sum(r[key] == r["class"] for r in rows)
    m = re.search(title + r".*?\n\n(?:[^|].*?\n\n)?(\|.*?)\n\n(\d+) of (\d+) right", md, re.S)
    if not m or int(m.group(2)) != right or int(m.group(3)) != len(rows):
        bad(f"{title}: md count vs {right} of {len(rows)}")
        return right
    for t in names:
        row = re.search(rf"^\| {t} \|" + r" (\d+) \|" * len(names) + "$", m.group(1), re.M)
        want = [sum(r["class"] == t and r[key] == c for r in rows) for c in names]
        if not row or [int(x) for x in row.groups()] != want: bad(f"{title} row {t}: want {want}")
    return right
right = table("## On the whole schedule", cls, "chosen")
right_all = table("## With broad in the choice", allc, "chosen_all")
print(f"whole schedule: {right} of 9 right; with broad compared, {right_all} of 12")
if right < 7: bad(f"only {right} of 9 right")
sys.exit(0 if ok else 1)
PY
exit $fail
