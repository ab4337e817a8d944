#!/bin/bash
# classes-auto.sh — what "class": "auto" costs and gains through btfd itself
# (issue 23), at `tiny` on the simulated rig: for held-out samples of each
# built-in class (sim.material = CLASS:SEED, seeds the defaults never train
# on), three scans of the same frames' noise seed:
#   given   the sample's own class named at submit (its schedule, its basis);
#   final   class auto as shipped (auto_switch off): the leather schedule
#           throughout, the final fit chooses;
#   switch  class auto with auto_switch: the first frames choose, the chosen
#           class's schedule takes over for the planned length, the final
#           fit chooses again;
#   extend  the same with auto_switch_extend: every step of the chosen
#           schedule not yet taken.
# Each is scored against the rendered sample (the truth helper's log-RMSE),
# with its rig time and steps. Prints one row per sample and scan kind, then
# the medians of the ratios to `given`.
#   bench/classes-auto.sh BTFD TRUTH [SEEDS...]   (default seeds: 97 98 99)
# Run from the build directory's parent or anywhere: paths are as given.
set -eu
HERE=$(cd "$(dirname "$0")" && pwd)
. "$HERE/../tests/daemon/lib.sh"
shift 2
SEEDS=${*:-97 98 99}
OPTS='"n_s": 24, "noise_seed": 5'
ROWS="$T/rows.tsv"
: > "$ROWS"

scan_one() { # KIND CLASS SEED BODY
  submit "$4"
  local id=$SCAN
  wait_state "$id" completed 600
  api GET "/api/v1/scans/$id"
  local rig steps ch
  rig=$(jfield rig_elapsed_s)
  steps=$(jfield steps_total)
  ch=$(sed -n 's/.*class \([a-z-]*\) (chosen by the frames.*/\1/p' "$T/resp")
  # the switch, where the first frames made one: "the metal schedule from step 11"
  local sw
  sw=$(sed -n 's/.*(chosen by the frames; the \([a-z-]*\) schedule from step \([0-9]*\)).*/\1@\2/p' "$T/resp")
  "$TRUTH" truth "$T/state/scans/$id/result.exr" tiny "$2" "$3" 1e9 > "$T/t.txt" 2>/dev/null || true
  local e
  e=$(sed -n "s/^result vs [a-z]*:[0-9]*: .*log-RMSE \([0-9.eE+-]*\).*/\1/p" "$T/t.txt" | head -1)
  [ "$1" = given ] && ch=$2
  printf '%s\t%s:%s\t%s\t%s\t%s\t%s\t%s\n' "$1" "$2" "$3" "${ch:-?}" "$e" "$rig" "$steps" \
    "${sw:--}" >> "$ROWS"
  printf '%-7s %-12s chose %-8s log-RMSE %-8s rig %6.1f s, %s steps, switch %s\n' "$1" "$2:$3" \
    "${ch:-?}" "$e" "$rig" "$steps" "${sw:--}"
}

for cls in leather fabric metal; do
  for seed in $SEEDS; do
    for mode in switch final extend; do
      conf "$T/btfd.conf" 0.01 "sim.material = $cls:$seed"
      case $mode in
        switch) set -- yes no ;;
        final) set -- no no ;;
        extend) set -- yes yes ;;
      esac
      sed -i "s/^\[defaults\]$/[defaults]\nauto_switch = $1\nauto_switch_extend = $2/" "$T/btfd.conf"
      start_btfd "$T/btfd.conf"
      [ "$mode" = switch ] && scan_one given "$cls" "$seed" \
        "{\"sample\": \"$cls-$seed-given\", \"class\": \"$cls\", $OPTS}"
      scan_one "$mode" "$cls" "$seed" "{\"sample\": \"$cls-$seed-$mode\", \"class\": \"auto\", $OPTS}"
      stop_btfd
    done
  done
done

python3 - "$ROWS" <<'PY'
import statistics, sys
rows = [l.rstrip("\n").split("\t") for l in open(sys.argv[1])]
by = {}
for kind, sample, chose, e, rig, steps, sw in rows:
    by.setdefault(sample, {})[kind] = (chose, float(e), float(rig), int(steps), sw)
kinds = ("final", "switch", "extend")
print()
print("| sample | given: log-RMSE / rig s | auto, final choice only | auto, switch (planned "
      "length) | auto, switch (all its steps) |")
print("|---|---|---|---|---|")
ratios = {k: ([], []) for k in kinds}
right = {k: 0 for k in kinds}
for s, k in by.items():
    g = k["given"]
    cells = ["%.3f / %.0f" % (g[1], g[2])]
    for kind in kinds:
        c = k[kind]
        sw = "" if c[4] == "-" else ", %s from step %s" % tuple(c[4].split("@"))
        cells.append("%.3f / %.0f (%s%s; %.2fx, rig %.2fx)" % (c[1], c[2], c[0], sw,
                                                              c[1] / g[1], c[2] / g[2]))
        ratios[kind][0].append(c[1] / g[1])
        ratios[kind][1].append(c[2] / g[2])
        right[kind] += c[0] == s.split(":")[0]
    print("| %s | %s |" % (s, " | ".join(cells)))
print()
n = len(by)
for kind in kinds:
    e, r = ratios[kind]
    print("- %s: %d of %d chose the sample's class; log-RMSE against the class given: median "
          "%.2fx, worst %.2fx; rig time: median %.2fx, worst %.2fx" % (
              kind, right[kind], n, statistics.median(e), max(e), statistics.median(r), max(r)))
PY
