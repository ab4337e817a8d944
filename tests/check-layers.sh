#!/bin/bash
# check-layers.sh SRCDIR — includes point only down DESIGN.md §2's table:
# core includes nothing of ours, solver core, patterns core and solver, sim
# core, drivers core and sim, config core (its error type), daemon all of
# those, tools everything. An include of another module outside that is a
# failure, naming the file and line. KNOWN lists the ones the module moves of
# issue 22 (item 1) are to remove; one that is gone from the code must leave
# the list too, so the list only shrinks.
set -eu
cd "$1"
python3 - <<'PY'
import os, re, sys
allowed = {
    "core": set(), "solver": {"core"}, "patterns": {"core", "solver"}, "sim": {"core"},
    "drivers": {"core", "sim"}, "config": {"core"},
    "daemon": {"core", "solver", "patterns", "sim", "drivers", "config"},
    "tools": {"core", "solver", "patterns", "sim", "drivers", "config", "daemon"},
}
# file -> modules it includes against the table, until the moves land
KNOWN = {
    ("sim/simscan.h", "patterns"),   # the simulated scan drives a schedule
    ("sim/simscan.h", "solver"),     # and fits it: belongs above sim
}
found, bad = set(), []
for mod in allowed:
    for root, _, files in os.walk(mod):
        for f in sorted(files):
            if not f.endswith((".c", ".h")):
                continue
            p = os.path.join(root, f)
            for n, line in enumerate(open(p, errors="replace"), 1):
                m = re.match(r'\s*#\s*include\s+"([a-z]+)/', line)
                if not m or m.group(1) == mod or m.group(1) not in allowed:
                    continue
                if m.group(1) in allowed[mod]:
                    continue
                if (p, m.group(1)) in KNOWN:
                    found.add((p, m.group(1)))
                else:
                    bad.append("%s:%d: %s includes %s (allowed: %s)" % (
                        p, n, mod, m.group(1), ", ".join(sorted(allowed[mod])) or "nothing"))
for k in sorted(KNOWN - found):
    bad.append("%s no longer includes %s: take it off KNOWN in tests/check-layers.sh" % (k[0], k[1]))
for b in bad:
    print("FAIL:", b)
print("layers: %d known exceptions (issue 22, item 1), %d failures" % (len(found), len(bad)))
sys.exit(1 if bad else 0)
PY
