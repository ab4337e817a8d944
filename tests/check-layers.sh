#!/bin/bash
# check-layers.sh SRCDIR — includes point only down the table of
# docs/architecture.md (DESIGN.md §2 with model/ added): core includes
# nothing of ours, model core, solver core, patterns core, model and solver,
# sim core and model, simscan those five, drivers core and model (the
# simulated backend, drivers/rig-sim.c, sim too),
# config core and model, daemon all of those, tools everything. An include of another module outside that is a
# failure, naming the file and line. KNOWN would list exceptions; it is
# empty, and one that is gone from the code must leave it, so it only
# shrinks.
set -eu
cd "$1"
python3 - <<'PY'
import os, re, sys
allowed = {
    "core": set(), "model": {"core"}, "solver": {"core"},
    "patterns": {"core", "model", "solver"}, "sim": {"core", "model"},
    "simscan": {"core", "model", "solver", "patterns", "sim"},
    "drivers": {"core", "model"}, "config": {"core", "model"},
    "daemon": {"core", "model", "solver", "patterns", "sim", "simscan", "drivers", "config"},
    "tools": {"core", "model", "solver", "patterns", "sim", "simscan", "drivers", "config",
              "daemon"},
}
# files allowed one module more than their folder: the simulated rig backend
# renders through sim/; the hardware backends must not
EXTRA = {"drivers/rig-sim.c": {"sim"}}
# file -> modules it includes against the table, as a known exception: the
# module moves of issue 22 (item 1) removed the last ones; keep it empty
KNOWN = set()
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
                if m.group(1) in allowed[mod] | EXTRA.get(p, set()):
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
print("layers: %d known exceptions, %d failures" % (len(found), len(bad)))
sys.exit(1 if bad else 0)
PY
