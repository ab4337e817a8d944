#!/usr/bin/env bash
# cli.sh BTF — the `btf` command line end to end on the tiny preset:
# synth -> info -> train (fast and reference, and log-SVD) -> project, the
# capture pipeline plan -> simulate -> reconstruct -> render, plus the usage
# and bad-input errors. Checks numbers against what they must be, not against
# an earlier run: a material projected onto a basis it was trained in fits at
# least as well as the held-out one, and the exit codes are 0/1/2 as documented.
set -u
BTF=$1
BTFD=${2:-}
VERSION=${3:-}
T=$(mktemp -d "${TMPDIR:-/tmp}/btf-cli-XXXXXX")
trap 'rm -rf "$T"' EXIT
fail=0
check() { if ! eval "$2"; then echo "FAIL: $1" >&2; fail=1; fi; }

"$BTF" synth --preset tiny --class leather --count 4 --seed 7 --out "$T/db" 2>"$T/synth.err"
check "synth exits 0" '[ $? -eq 0 ]'

# CLI conventions (issue 22, item 5): --help on every command and every
# `scan` verb prints the usage to stdout and exits 0, sending nothing (no
# daemon listens on the URL given); --version prints meson's version
for c in synth train plan eval simulate reconstruct project score info import realism render \
         "scan" "scan submit" "scan status" "scan wait" "scan pause" "scan result" "scan list"; do
  # shellcheck disable=SC2086
  BTFD_URL=http://127.0.0.1:1 "$BTF" $c --help >"$T/help.txt" 2>"$T/help.err"
  r=$?
  check "btf $c --help: exit $r, stdout $(head -c 60 "$T/help.txt"), stderr $(head -c 80 "$T/help.err")" \
    '[ "$r" -eq 0 ] && grep -q "^usage: btf" "$T/help.txt" && [ ! -s "$T/help.err" ]'
done
check "btf --version" '[ "$("$BTF" --version)" = "btf $VERSION" ]'
[ -n "$BTFD" ] && check "btfd --version" '[ "$("$BTFD" --version)" = "btfd $VERSION" ]'
check "a scan id that is an option is refused, not requested" \
  '! BTFD_URL=http://127.0.0.1:1 "$BTF" scan status --bogus 2>"$T/id.err" && grep -q "bad scan id" "$T/id.err"'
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

# The capture pipeline on the held-out leather-03: 12 samples x 3 cameras =
# 36 rows for d = 18.
"$BTF" plan --basis "$T/basis.exr" --ns 12 --prior "$T/db/leather-00.btf.d" --out "$T/sched.json" >"$T/plan.txt" 2>"$T/plan.err"
check "plan exits 0" '[ $? -eq 0 ] && [ -f "$T/sched.json" ]'
check "plan prints kappa and time" 'grep -q "kappa = " "$T/plan.txt" && grep -q "predicted rig time" "$T/plan.txt"'
nsteps=$(grep -c '"rotation"' "$T/sched.json")
check "schedule has 12 steps ($nsteps)" '[ "$nsteps" -eq 12 ]'
# Rig time lower bound by hand: per step at least an LED switch (0.05 s)
# and one frame (0.09 s + exposure); the first step waits for homing (30 s),
# each later one at least for the LED settle (1.5 s).
tpred=$(sed -n 's/.*"predicted_time_s": \([0-9.e+-]*\).*/\1/p' "$T/sched.json")
check "predicted time $tpred >= 30 + 12 x 0.14 + 11 x 1.5 s" 'awk -v t="$tpred" "BEGIN{exit !(t >= 30 + 12 * 0.14 + 11 * 1.5)}"'

# --rotations: samples only at rotations 0 and 1 of tiny's four (90 degrees
# apart), so one 90-degree move (11 s) instead of three: a shorter plan.
"$BTF" plan --basis "$T/basis.exr" --ns 12 --prior "$T/db/leather-00.btf.d" --rotations 0,1 --out "$T/s01.json" >"$T/p01.txt" 2>&1
check "plan --rotations 0,1 exits 0" '[ $? -eq 0 ] && grep -q "samples at 2 of 4" "$T/p01.txt"'
rots=$(grep -o '"rotation": *[0-9]*' "$T/s01.json" | sed 's/.*: *//' | sort -u | tr '\n' ' ')
check "only rotations 0 and 1 sampled ($rots)" '[ "$rots" = "0 1 " ]'
t01=$(sed -n 's/.*"predicted_time_s": \([0-9.e+-]*\).*/\1/p' "$T/s01.json")
# (two moves saved, 2 x 9.5 s net of the overlapped settle; the brackets of
# other samples may differ, so only more than one move's 11 s is asserted)
check "two rotations plan shorter ($t01 s) than four ($tpred s) by more than a move" 'awk -v a="$t01" -v b="$tpred" "BEGIN{exit !(a < b - 11)}"'
for bad in 0,4 1,1 x 0, -1; do
  "$BTF" plan --basis "$T/basis.exr" --ns 12 --rotations "$bad" --out "$T/sbad.json" 2>"$T/ebad"
  check "--rotations '$bad' refused" '[ $? -eq 1 ] && grep -q -- "--rotations" "$T/ebad" && [ ! -e "$T/sbad.json" ]'
done
"$BTF" plan --basis "$T/basis.exr" --ns 100 --rotations 2 --out "$T/sbad.json" 2>"$T/ebad"
check "more samples than one rotation holds" '[ $? -eq 1 ] && grep -q "1 rotations" "$T/ebad" && [ ! -e "$T/sbad.json" ]'

# --auto-exposure no: the schedule's brackets as planned (nothing saturates
# in this noise-free capture, so nothing is retaken), so the rig time is the
# plan's; the metered exposures have tests of their own (test-expo).
"$BTF" simulate --schedule "$T/sched.json" --btf "$T/db/leather-03.btf.d" --noise-free --auto-exposure no --out "$T/frames" >"$T/sim.txt" 2>"$T/sim.err"
check "simulate exits 0" '[ $? -eq 0 ]'
check "one frame per step" '[ $(ls "$T"/frames/s*.exr | wc -l) -eq "$nsteps" ] && [ -f "$T/frames/s00011.exr" ]'
check "no temporary frame left" '! ls "$T"/frames/*.tmp >/dev/null 2>&1'
tsim=$(sed -n 's/.* rig time \([0-9.]*\) s .*/\1/p' "$T/sim.txt")
check "simulated rig time ($tsim) is the schedule's ($tpred)" 'awk -v a="$tsim" -v b="$tpred" "BEGIN{exit !(a - b < 0.06 && b - a < 0.06)}"'

"$BTF" project --json --weights data --basis "$T/basis.exr" --btf "$T/db/leather-03.btf.d" >"$T/p3b.json"
"$BTF" reconstruct --json --basis "$T/basis.exr" --schedule "$T/sched.json" --frames "$T/frames" --truth "$T/db/leather-03.btf.d" --out "$T/result.exr" >"$T/rec.json" 2>"$T/rec.err"
check "reconstruct exits 0" '[ $? -eq 0 ] && [ -f "$T/result.exr" ]'
check "reconstruct used every frame" 'grep -q "\"frames\":12,\"steps\":12,\"missing\":0" "$T/rec.json"'
"$BTF" info "$T/result.exr" >"$T/rinfo.txt"
check "result has coefficients" 'grep -q "d = 18" "$T/rinfo.txt" && ! grep -q "basis only" "$T/rinfo.txt"'
# The plain weighted projection (--weights data) minimises the mean relative
# error over the basis's span, so no reconstruction in that span can beat it
# (the robust one need not: it trades mean relative error for log-RMSE on
# clean data, docs/data.md): a lower bound that
# must hold. 12 multiplexed samples leave the dark rows unconstrained, so
# above it only a sanity bound: linear relative RMSE within 2x the
# projection's (measured 0.06-0.10 against 0.055-0.12).
ep=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/p3b.json")
er=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/rec.json")
lp=$(sed 's/.*"rel_rmse":\([^,]*\).*/\1/' "$T/p3b.json")
lr=$(sed 's/.*"rel_rmse":\([^,]*\).*/\1/' "$T/rec.json")
check "reconstruction error $er >= projection $ep" 'awk -v r="$er" -v p="$ep" "BEGIN{exit !(p > 0 && r >= p * 0.999)}"'
check "reconstruction relative RMSE $lr <= 2 x projection's $lp" 'awk -v r="$lr" -v p="$lp" "BEGIN{exit !(r > 0 && r <= 2 * p)}"'
# The sharp check: every LED alone at every rotation (identity code, all 96
# samples) measures every row of B, so the noise-free unregularised
# (--lambda 0) reconstruction is the weighted least-squares fit to all of B:
# the projection itself, up to the ADC's rounding (measured 0.048126 against
# 0.048126, 0.10976 against 0.10967 on another rig layout): within 1%.
"$BTF" plan --basis "$T/basis.exr" --ns 96 --code identity --prior "$T/db/leather-00.btf.d" --out "$T/sid.json" >/dev/null 2>&1
"$BTF" simulate --schedule "$T/sid.json" --btf "$T/db/leather-03.btf.d" --noise-free --auto-exposure no --out "$T/fid" >/dev/null 2>&1
"$BTF" reconstruct --json --lambda 0 --basis "$T/basis.exr" --schedule "$T/sid.json" --frames "$T/fid" --truth "$T/db/leather-03.btf.d" --out "$T/rid.exr" >"$T/rid.json" 2>/dev/null
"$BTF" reconstruct --json --lambda 0 --weights data --basis "$T/basis.exr" --schedule "$T/sid.json" --frames "$T/fid" --truth "$T/db/leather-03.btf.d" --out "$T/ridp.exr" >"$T/ridp.json" 2>/dev/null
check "full identity schedule reconstructs" '[ $? -eq 0 ] && grep -q "\"frames\":96" "$T/rid.json"'
# Both under the weight model (docs/data.md): btf project's default, and the
# product's reconstruction options.
ei=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/rid.json")
epr=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/p3.json")
check "full identity schedule error $ei = projection $epr within 1%" 'awk -v r="$ei" -v p="$epr" "BEGIN{exit !(r >= p * 0.99 && r <= p * 1.01)}"'
eip=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/ridp.json")
check "plain weights: full identity schedule error $eip = plain projection $ep within 1%" 'awk -v r="$eip" -v p="$ep" "BEGIN{exit !(r >= p * 0.999 && r <= p * 1.01)}"'

# --log-basis: the same frames fitted in a log-SVD basis (d 18, trained
# without leather-03), written expanded as a stored BTF. A known answer
# and a bound. With every row measured alone and noise-free (the identity
# schedule) and lambda 0, the fit's log residuals are the log map of every
# entry, so it is the least squares in log space over every row: the
# log-space projection, to the float32 frames' rounding (--level off: the
# basis as trained, as the projection uses it; --weights data: the plain
# fit, as the projection is, not the weight model's). The sparse fit
# without the shrink (gamma 0) sees fewer rows, so its mean relative error
# is at least the identity fit's.
"$BTF" train --db "$T/db" --exclude leather-03 --method logsvd --dims 18 --out "$T/log18.exr" 2>/dev/null
"$BTF" project --json --basis "$T/log18.exr" --btf "$T/db/leather-03.btf.d" >"$T/pl18.json"
"$BTF" reconstruct --json --lambda 0 --gamma 0 --level off --weights data --basis "$T/basis.exr" --log-basis "$T/log18.exr" --schedule "$T/sid.json" --frames "$T/fid" --truth "$T/db/leather-03.btf.d" --out "$T/lid.btf.d" >"$T/lid.json" 2>"$T/lid.err"
check "log-basis reconstruct of the identity schedule" '[ $? -eq 0 ] && [ -f "$T/lid.btf.d/btf.json" ] && grep -q "\"frames\":96" "$T/lid.json"'
epl=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/pl18.json")
eli=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/lid.json")
lpl=$(sed 's/.*"log_rmse":\([^,]*\).*/\1/' "$T/pl18.json"); lli=$(sed 's/.*"log_rmse":\([^,]*\).*/\1/' "$T/lid.json")
check "log fit of every row ($eli, $lli) = log projection ($epl, $lpl)" 'awk -v r="$eli" -v p="$epl" -v a="$lli" -v b="$lpl" "BEGIN{exit !(r > 0 && r <= p * 1.001 && r >= p * 0.999 && a <= b * 1.001 && a >= b * 0.999)}"'
# A log basis given to btf plan plans for the log fit (each LED weighted by
# its predicted share of the pattern's sum; κ against an independent SVD in
# test-select-unit); the schedule it writes is captured and fitted.
"$BTF" plan --basis "$T/log18.exr" --ns 12 --code klimit:2 --prior "$T/db/leather-00.btf.d" --out "$T/slog.json" >"$T/plog2.txt" 2>&1
check "plan on a log basis says it selects for the log model" '[ $? -eq 0 ] && grep -q "of the log model.s rows at the prior" "$T/plog2.txt"'
# --design bayes (docs/design.md) on a log basis only, and without the κ
# selection's knobs
"$BTF" plan --basis "$T/log18.exr" --ns 12 --code klimit:2 --design bayes --prior "$T/db/leather-00.btf.d" --out "$T/sbay.json" >"$T/pbay.txt" 2>&1
check "plan --design bayes prints the expected error" '[ $? -eq 0 ] && grep -q "^expected log-RMSE [0-9.]*.*the Bayesian design" "$T/pbay.txt"'
"$BTF" plan --basis "$T/basis.exr" --ns 12 --design bayes --out "$T/sx.json" 2>"$T/ebay"
check "--design bayes on a relative basis refused" '[ $? -ne 0 ] && grep -q "must be a log basis" "$T/ebay" && [ ! -e "$T/sx.json" ]'
"$BTF" plan --basis "$T/log18.exr" --ns 12 --design bayes --lambda 0.1 --out "$T/sx.json" 2>"$T/ebay"
check "--design bayes with --lambda refused" '[ $? -eq 2 ] && grep -q "kappa selection" "$T/ebay" && [ ! -e "$T/sx.json" ]'
"$BTF" simulate --schedule "$T/slog.json" --btf "$T/db/leather-03.btf.d" --out "$T/flog" >/dev/null 2>&1
"$BTF" reconstruct --json --basis "$T/log18.exr" --log-basis "$T/log18.exr" --schedule "$T/slog.json" --frames "$T/flog" --truth "$T/db/leather-03.btf.d" --out "$T/rlog.exr" >"$T/rlog.json" 2>/dev/null
check "its schedule is fitted in the log basis" '[ $? -eq 0 ] && grep -q "\"frames\":12" "$T/rlog.json" && grep -q "\"log_rmse\":[0-9]" "$T/rlog.json"'
"$BTF" reconstruct --json --gamma 0 --basis "$T/basis.exr" --log-basis "$T/log18.exr" --schedule "$T/sched.json" --frames "$T/frames" --truth "$T/db/leather-03.btf.d" --out "$T/ls0.btf.d" >"$T/ls0.json" 2>/dev/null
els=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/ls0.json")
check "sparse log fit ($els) >= the fit of every row ($eli)" 'awk -v r="$els" -v p="$eli" "BEGIN{exit !(r >= p * 0.999)}"'
# The default shrink (gamma 3) lowers what no frame pins down. R.btf.d
# writes it per entry, expanded (a stored BTF that info and render read);
# R.exr factorised: the log model plus 8 columns for the rank-8 variance.
# Without the shrink the factorised file's expansion rule (solver.h, in
# float32) must give the fit's own expansion (solver/logmux.c, float64): the
# same metrics. With it, the rank-8 shrink stays near the exact one
# (measured at gamma 3: mean relative 0.508 against 0.500, log-RMSE 0.2073
# against 0.2075; at rank 1: 1.48).
"$BTF" reconstruct --json --basis "$T/basis.exr" --log-basis "$T/log18.exr" --schedule "$T/sched.json" --frames "$T/frames" --truth "$T/db/leather-03.btf.d" --out "$T/ls.btf.d" >"$T/ls.json" 2>/dev/null
check "log-basis reconstruct, default shrink, expanded" '[ $? -eq 0 ] && grep -q "\"gamma\":3" "$T/ls.json"'
"$BTF" info "$T/ls.btf.d" >"$T/lsinfo.txt"
check "expanded log result is a stored BTF with provenance" 'grep -q "log-basis reconstruction" "$T/lsinfo.txt"'
"$BTF" render "$T/ls.btf.d" --light 3 --view 1 --rot 2 --scale 4 --exposure 10 --out "$T/ls.png" >/dev/null
check "render the expanded log result" '[ $? -eq 0 ] && [ -f "$T/ls.png" ]'
"$BTF" reconstruct --json --basis "$T/basis.exr" --log-basis "$T/log18.exr" --schedule "$T/sched.json" --frames "$T/frames" --truth "$T/db/leather-03.btf.d" --out "$T/lf.exr" >"$T/lf.json" 2>/dev/null
check "log-basis reconstruct, factorised" '[ $? -eq 0 ] && [ -f "$T/lf.exr" ]'
"$BTF" info "$T/lf.exr" >"$T/lfinfo.txt"
check "factorised log result: d = 18 + 8, kind in its meta" 'grep -q "d = 26, with coefficients" "$T/lfinfo.txt" && grep -q "log-svd result" "$T/lfinfo.txt"'
"$BTF" reconstruct --json --gamma 0 --basis "$T/basis.exr" --log-basis "$T/log18.exr" --schedule "$T/sched.json" --frames "$T/frames" --truth "$T/db/leather-03.btf.d" --out "$T/lf0.exr" >"$T/lf0.json" 2>/dev/null
ef0=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/lf0.json"); lf0=$(sed 's/.*"log_rmse":\([^,]*\).*/\1/' "$T/lf0.json")
ls0l=$(sed 's/.*"log_rmse":\([^,]*\).*/\1/' "$T/ls0.json")
check "factorised gamma 0 ($ef0, $lf0) = the fit's expansion ($els, $ls0l)" 'awk -v a="$ef0" -v b="$els" -v c="$lf0" -v d="$ls0l" "BEGIN{exit !(a > 0 && a <= b * 1.0001 && a >= b * 0.9999 && c <= d * 1.0001 && c >= d * 0.9999)}"'
ef=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/lf.json"); lf=$(sed 's/.*"log_rmse":\([^,]*\).*/\1/' "$T/lf.json")
ex=$(sed 's/.*"mean_rel":\([^,]*\).*/\1/' "$T/ls.json"); lx=$(sed 's/.*"log_rmse":\([^,]*\).*/\1/' "$T/ls.json")
check "rank-8 shrink ($ef, $lf) near the exact one ($ex, $lx)" 'awk -v a="$ef" -v b="$ex" -v c="$lf" -v d="$lx" "BEGIN{exit !(a <= b * 1.1 && a >= b * 0.9 && c <= d * 1.02 && c >= d * 0.98)}"'
check "the shrink lowered the mean relative error ($ef < $ef0)" 'awk -v a="$ef" -v b="$ef0" "BEGIN{exit !(a < b)}"'
"$BTF" score "$T/lf.exr" --truth "$T/db/leather-03.btf.d" >"$T/lfs.txt"
sf=$(sed -n 's/.*mean relative error \([0-9.]*\),.*/\1/p' "$T/lfs.txt")
check "btf score reads the factorised log result as written ($sf, $ef)" 'awk -v a="$sf" -v b="$ef" "BEGIN{exit !(a > 0 && a - b < 1e-4 * b + 1e-4 && b - a < 1e-4 * b + 1e-4)}"'
"$BTF" render "$T/lf.exr" --light 3 --view 1 --rot 2 --scale 4 --exposure 10 --out "$T/lf.png" >/dev/null
check "render the factorised log result" '[ $? -eq 0 ] && [ -f "$T/lf.png" ]'
"$BTF" reconstruct --basis "$T/basis.exr" --log-basis "$T/basis.exr" --schedule "$T/sched.json" --frames "$T/frames" --out "$T/lx.btf.d" 2>"$T/e16"
check "a rel-L2 basis as --log-basis refused" '[ $? -eq 1 ] && grep -q "not a log-SVD basis" "$T/e16" && [ ! -e "$T/lx.btf.d/btf.json" ]'
"$BTF" reconstruct --basis "$T/basis.exr" --log-basis "$T/log18.exr" --gamma -1 --schedule "$T/sched.json" --frames "$T/frames" --out "$T/lx.btf.d" 2>"$T/e17"
check "negative --gamma is a usage error" '[ $? -eq 2 ] && grep -q -- "--gamma" "$T/e17" && [ ! -e "$T/lx.btf.d/btf.json" ]'

# Noisy frames are other frames (seeded), and still reconstruct.
"$BTF" simulate --schedule "$T/sched.json" --btf "$T/db/leather-03.btf.d" --noise-seed 3 --out "$T/nframes" >/dev/null 2>&1
check "noisy frames differ from noise-free ones" '! cmp -s "$T/frames/s00004.exr" "$T/nframes/s00004.exr"'
"$BTF" simulate --schedule "$T/sched.json" --btf "$T/db/leather-03.btf.d" --noise-seed 3 --out "$T/nframes2" >/dev/null 2>&1
check "same seed, same frames" 'cmp -s "$T/nframes/s00004.exr" "$T/nframes2/s00004.exr"'

# A missing frame is tolerated and reported.
mkdir "$T/part" && cp "$T"/frames/s*.exr "$T/part/" && rm "$T/part/s00005.exr"
"$BTF" reconstruct --json --basis "$T/basis.exr" --schedule "$T/sched.json" --frames "$T/part" --out "$T/part.exr" >"$T/part.json" 2>"$T/part.err"
check "missing frame tolerated" '[ $? -eq 0 ] && grep -q "\"frames\":11,\"steps\":12,\"missing\":1" "$T/part.json" && grep -q "missing (steps 5)" "$T/part.err"'
"$BTF" reconstruct --json --basis "$T/basis.exr" --log-basis "$T/log18.exr" --schedule "$T/sched.json" --frames "$T/part" --out "$T/lpart.exr" >"$T/lpart.json" 2>"$T/lpart.err"
check "missing frame tolerated by the log-basis fit" '[ $? -eq 0 ] && grep -q "\"frames\":11,\"steps\":12,\"missing\":1" "$T/lpart.json" && grep -q "missing (steps 5)" "$T/lpart.err"'

# Pictures: PNG of the result and of the truth, 8 x 8 texels scaled by 4.
"$BTF" render "$T/result.exr" --light 3 --view 1 --rot 2 --scale 4 --exposure 10 --out "$T/r.png" >/dev/null
check "render result" '[ $? -eq 0 ] && [ -f "$T/r.png" ]'
"$BTF" render "$T/db/leather-03.btf.d" --light 3 --view 1 --rot 2 --scale 4 --exposure 10 --out "$T/t.png" >/dev/null
check "render truth" '[ $? -eq 0 ] && [ -f "$T/t.png" ]'
# PNG signature, then IHDR width and height (big-endian at bytes 16 and 20).
check "PNG is 32 x 32" '[ "$(od -An -tx1 -j0 -N8 "$T/r.png" | tr -d " \n")" = "89504e470d0a1a0a" ] && [ "$(od -An -tx1 -j16 -N8 "$T/r.png" | tr -d " \n")" = "0000002000000020" ]'
"$BTF" render "$T/result.exr" --light 24 --view 0 --out "$T/bad.png" 2>"$T/e10"; check "render of a light outside the rig" '[ $? -eq 1 ] && grep -q "light 24" "$T/e10" && [ ! -e "$T/bad.png" ]'

# Bad input: each a clear error, exit 1, no result.
"$BTF" reconstruct --basis "$T/basis.exr" --schedule "$T/sched.json" --frames "$T/nonesuch" --out "$T/x.exr" 2>"$T/e7"; check "missing frames dir" '[ $? -eq 1 ] && grep -q "nonesuch" "$T/e7"'
mkdir "$T/bad" && cp "$T"/frames/s*.exr "$T/bad/"
sz=$(wc -c <"$T/bad/s00002.exr")
printf '\x5a' | dd of="$T/bad/s00002.exr" bs=1 seek=$((sz - 3)) conv=notrunc 2>/dev/null
"$BTF" reconstruct --basis "$T/basis.exr" --schedule "$T/sched.json" --frames "$T/bad" --out "$T/x.exr" 2>"$T/e8"; check "corrupt frame refused" '[ $? -eq 1 ] && grep -q "s00002.exr" "$T/e8"'
"$BTF" reconstruct --basis "$T/ref.exr" --schedule "$T/sched.json" --frames "$T/frames" --out "$T/x.exr" 2>"$T/e9"; check "schedule of another basis refused" '[ $? -eq 1 ] && grep -q "planned for basis" "$T/e9"'
"$BTF" plan --basis "$T/basis.exr" --ns 10 --out "$T/sched2.json" >/dev/null 2>&1
"$BTF" reconstruct --basis "$T/basis.exr" --schedule "$T/sched2.json" --frames "$T/frames" --out "$T/x.exr" 2>"$T/e11"; check "frames of another schedule refused" '[ $? -eq 1 ] && grep -q "another schedule" "$T/e11"'
"$BTF" plan --basis "$T/basis.exr" --ns 1000 --out "$T/x.json" 2>"$T/e12"; check "plan of more samples than candidates" '[ $? -eq 1 ] && grep -q "candidate" "$T/e12" && [ ! -e "$T/x.json" ]'
"$BTF" plan --basis "$T/basis.exr" --ns 5 --code klimit:0 --out "$T/x.json" 2>"$T/e13"; check "bad code" '[ $? -eq 1 ] && grep -q "klimit:0" "$T/e13"'
# Arc codes (patterns.h): every pattern of the schedule lights 3 LEDs (test-codes
# checks which); an arc of 0 LEDs is refused.
"$BTF" plan --basis "$T/basis.exr" --ns 8 --code arc:3 --out "$T/sarc.json" >/dev/null 2>&1
check "plan with an arc code" '[ $? -eq 0 ] && grep -q "\"code\": *\"arc-3/24\"" "$T/sarc.json" && python3 -c "import json,sys; s=json.load(open(sys.argv[1])); sys.exit(not all(len(s[\"patterns\"][t[\"pattern\"]]) == 3 for t in s[\"steps\"]))" "$T/sarc.json"'
"$BTF" plan --basis "$T/basis.exr" --ns 5 --code arc:0 --out "$T/x.json" 2>"$T/e13b"; check "bad arc code" '[ $? -eq 1 ] && grep -q "arc:0" "$T/e13b" && [ ! -e "$T/x.json" ]'
"$BTF" plan --basis "$T/basis.exr" --ns 5 --rig small --out "$T/x.json" 2>"$T/e14"; check "plan on another rig's geometry" '[ $? -eq 1 ] && grep -q "not the geometry" "$T/e14" && [ ! -e "$T/x.json" ]'
"$BTF" simulate --schedule "$T/sched.json" --btf "$T/db/leather-03.btf.d" --rig small --out "$T/x" 2>"$T/e15"; check "simulate with another rig's model" '[ $? -eq 1 ] && grep -q "not the geometry" "$T/e15"'
"$BTF" simulate --schedule "$T/sched.json" --btf "$T/db/leather-03.btf.d" --out "$T/x" --noise-free --noise-seed 2 2>/dev/null; check "noise-free and a seed" '[ $? -eq 2 ]'

# The outside generator writes stored BTFs like the database's: info reads
# them, their provenance names the generator, and a basis of the database
# projects them (the held-out-from-everything case `btf eval` wants).
"$BTF" synth --generator outside --preset tiny --class outside-b --count 2 --seed 3 --out "$T/out" 2>"$T/osynth.err"
check "synth --generator outside exits 0" '[ $? -eq 0 ] && grep -q "generator outside" "$T/osynth.err"'
check "outside wrote 2 entries" '[ $(ls -d "$T"/out/outside-b-*.btf.d | wc -l) -eq 2 ] && [ -f "$T/out/outside-b-01.btf.d/btf.json" ]'
"$BTF" info "$T/out/outside-b-01.btf.d" >"$T/oinfo.txt"
check "info reads an outside sample" '[ $? -eq 0 ] && grep -q "24 LEDs x 3 cameras x 4 rotations, 8 x 8 texels" "$T/oinfo.txt"'
check "its provenance names the generator" 'grep -q "\"generator\":\"btfd outside v1\"" "$T/oinfo.txt" && grep -q "\"class\":\"outside-b\"" "$T/oinfo.txt"'
"$BTF" project --json --basis "$T/basis.exr" --btf "$T/out/outside-b-00.btf.d" >"$T/pout.json"
check "a database basis projects an outside sample" '[ $? -eq 0 ] && grep -q "\"mean_rel\"" "$T/pout.json"'

# Usage errors exit 2, run-time errors 1, each with a message.
"$BTF" synth --generator nonesuch --preset tiny --out "$T/x" 2>"$T/e18"; check "unknown generator" '[ $? -eq 2 ] && grep -q nonesuch "$T/e18"'
"$BTF" synth --generator outside --class leather --preset tiny --out "$T/xo" 2>"$T/e19"; check "a database class is not an outside class" '[ $? -eq 2 ] && grep -q leather "$T/e19" && [ ! -e "$T/xo" ]'
"$BTF" train --db "$T/db" 2>"$T/e1"; check "missing --out is a usage error" '[ $? -eq 2 ] && [ -s "$T/e1" ]'
"$BTF" train --db "$T/nonesuch" --out "$T/x.exr" 2>"$T/e2"; check "missing db fails" '[ $? -eq 1 ] && grep -q nonesuch "$T/e2"'
"$BTF" synth --preset tiny --count zero --out "$T/x" 2>"$T/e3"; check "bad --count" '[ $? -eq 2 ] && grep -q count "$T/e3"'
"$BTF" synth --preset nonesuch --out "$T/x" 2>"$T/e4"; check "bad preset" '[ $? -eq 1 ] && grep -q nonesuch "$T/e4"'
"$BTF" project --basis "$T/db/leather-00.btf.d/btf.json" --btf "$T/db/leather-00.btf.d" 2>"$T/e5"; check "not an EXR" '[ $? -eq 1 ] && [ -s "$T/e5" ]'
"$BTF" import --utia "$T/nonesuch" --out "$T/imp.btf.d" 2>"$T/e6"; check "import of a missing set fails" '[ $? -eq 1 ] && grep -q nonesuch "$T/e6" && [ ! -e "$T/imp.btf.d/btf.json" ]'
"$BTF" eval --preset tiny --class steel --out "$T/ev" 2>"$T/e20"; check "eval of an unknown class" '[ $? -eq 2 ] && grep -q steel "$T/e20" && [ ! -e "$T/ev" ]'
"$BTF" eval --preset tiny --class metal --unknown-only --out "$T/ev" 2>"$T/e21"; check "the unknown sets beside leather only" '[ $? -eq 2 ] && grep -q "leather only" "$T/e21" && [ ! -e "$T/ev" ]'
"$BTF" frobnicate 2>/dev/null; check "unknown command" '[ $? -eq 2 ]'
check "no partial output left" '[ ! -e "$T/x.exr" ] && ! ls "$T"/*.tmp >/dev/null 2>&1'

exit $fail
