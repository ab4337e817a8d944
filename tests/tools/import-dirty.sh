#!/usr/bin/env bash
# import-dirty.sh BTF UTIA-GEN — issue 24, item 4: a lab's UTIA/Bonn sets with
# the flaws real captures have, through btf import -> btf info -> btf train
# -> btf project. utia-gen renders 12 leathers at a 13-view x 31-light set
# of its own, once clean and once as measured: a residual black-level
# offset per view, read noise (negatives in the dark entries), a saturated
# highlight band (the top 0.3% clipped), one view misregistered by a texel,
# and in two of the training leathers a dead view.
#
# Known answers: the clean pipeline (clean sets, clean basis) is the
# reference; every score is against the clean truth utia-gen writes beside
# the set (btf project --truth). Read noise, black-level offsets, clipping
# and misregistration are real information loss, not outliers: no weight
# can give back what they took. So the bounds are against the plain weights
# (--weights data), which the weight model must beat on training and on
# projection, and loose ones against the clean pipeline (measured: 1.75x and
# 2.52x; the plain projection 3.97x). The importer's inspection must report
# the negatives and the dead view, and btf train the views it left out.
# FLAWS=... runs every leather with those flaws only (an experiment).
set -u
BTF=$1
GEN=$2
. "$(dirname "$0")/util.sh"

mkdir -p "$T/src" "$T/dbc" "$T/dbd"
for k in 00 01 02 03 04 05 06 07 08 09 10 11; do
  flaws=${FLAWS:-black,noise,sat,shift}
  [ -z "${FLAWS:-}" ] && { [ $k = 02 ] || [ $k = 05 ]; } && flaws=$flaws,dead
  "$GEN" "$T/src/c-$k" leather $((10#$k)) none 1 >/dev/null || fail=1
  "$GEN" "$T/src/d-$k" leather $((10#$k)) $flaws $((10#$k + 100)) >"$T/gen-$k.txt" || fail=1
  "$BTF" import --utia "$T/src/c-$k" --out "$T/dbc/leather-$k.btf.d" 2>"$T/impc-$k.err" || fail=1
  "$BTF" import --utia "$T/src/d-$k" --out "$T/dbd/leather-$k.btf.d" 2>"$T/impd-$k.err" || fail=1
done
check "24 sets imported" '[ $(ls -d "$T"/dbc/*.btf.d "$T"/dbd/*.btf.d | wc -l) -eq 24 ]'

# the importer's inspection: the clean set is clean; the dirty one's
# negatives are counted as utia-gen made them, and the dead view is named
neg=$(sed -n 's/^\([0-9]*\) negative.*/\1/p' "$T/gen-05.txt")
check "clean import reads clean" 'grep -q "verdict:    clean" "$T/impc-05.err"'
check "dirty import counts its $neg negatives" 'grep -q " $neg negative" "$T/impd-05.err"'
check "dirty import names the dead view" 'grep -q "1 dead" "$T/impd-05.err" && grep -q "r00_c" "$T/impd-05.err"'
check "the counts are in the provenance" 'python3 -c "import json,sys; j=json.load(open(sys.argv[1])); sys.exit(j[\"provenance\"][\"inspection\"][\"negative\"] != int(sys.argv[2]))" "$T/dbd/leather-05.btf.d/btf.json" "$neg"'

# an imported rig has no preset's rank and dims: tiny's
"$BTF" train --db "$T/dbc" --exclude leather-11 --rank 8 --dims 32 --out "$T/bc.exr" 2>"$T/trc.err"
"$BTF" train --db "$T/dbd" --exclude leather-11 --rank 8 --dims 32 --out "$T/bd.exr" 2>"$T/trd.err"
"$BTF" train --db "$T/dbd" --exclude leather-11 --rank 8 --dims 32 --weights data --out "$T/bdp.exr" 2>"$T/trdp.err"
check "three bases" '[ -f "$T/bc.exr" ] && [ -f "$T/bd.exr" ] && [ -f "$T/bdp.exr" ]'
check "training says what it left out" 'grep -q "leather-05: weights: .* 1 flagged views" "$T/trd.err" && grep -q "leather-02: inspection: .* 1 dead" "$T/trd.err"'

P() { "$BTF" project --json --basis "$1" --btf "$2" --truth "$T/src/$3.truth.btf.d" ${4:-} >"$T/p.json" && num log_rmse "$T/p.json"; }
ecc=$(P "$T/bc.exr" "$T/dbc/leather-11.btf.d" c-11)
edc=$(P "$T/bd.exr" "$T/dbc/leather-11.btf.d" c-11)
ecd=$(P "$T/bc.exr" "$T/dbd/leather-11.btf.d" d-11)
edd=$(P "$T/bd.exr" "$T/dbd/leather-11.btf.d" d-11)
edcp=$(P "$T/bdp.exr" "$T/dbc/leather-11.btf.d" c-11 "--weights data")
ecdp=$(P "$T/bc.exr" "$T/dbd/leather-11.btf.d" d-11 "--weights data")
# a noise floor given at import is the provenance's, and the floor btf
# project then weighs that BTF with (docs/data.md: the lab's own noise)
"$BTF" import --utia "$T/src/d-11" --out "$T/dn.btf.d" --noise-floor 2.5e-4 2>/dev/null
"$BTF" project --json --basis "$T/bc.exr" --btf "$T/dn.btf.d" --truth "$T/src/d-11.truth.btf.d" >"$T/pn.json"
check "the imported noise floor is kept and used" 'python3 -c "import json,sys; j=json.load(open(sys.argv[1])); p=json.load(open(sys.argv[2])); sys.exit(not (j[\"provenance\"][\"noise_floor\"] == 2.5e-4 and abs(p[\"weights\"][\"noise_floor\"] - 2.5e-4) < 1e-12))" "$T/dn.btf.d/btf.json" "$T/pn.json"'
"$BTF" import --utia "$T/src/d-11" --out "$T/bad.btf.d" --noise-floor -1 2>"$T/bad.err"
check "a negative noise floor is refused" '[ $? -eq 2 ] && grep -q -- "--noise-floor" "$T/bad.err" && [ ! -e "$T/bad.btf.d" ]'
# read noise alone, which the inspection does not flag: a measured BTF
# gets the model all the same, its floor is the noise's own (known: the SD
# utia-gen drew with) and its projection no worse than the plain weights'
# (measured 0.02732 against 0.02742; held at eps, the floor 0.2 x the
# noise, one noisy dark entry taken for a miss cost 0.0311)
"$GEN" "$T/src/n-11" leather 11 noise 111 >"$T/gen-n.txt"
sd=$(sed -n 's/.*noise SD \([0-9.e+-]*\).*/\1/p' "$T/gen-n.txt")
"$BTF" import --utia "$T/src/n-11" --out "$T/n.btf.d" 2>/dev/null
en=$(P "$T/bc.exr" "$T/n.btf.d" n-11)
floor=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["weights"]["noise_floor"])' "$T/p.json")
enp=$(P "$T/bc.exr" "$T/n.btf.d" n-11 "--weights data")
echo "read noise alone: floor $floor for an SD of $sd; log-RMSE $en (plain weights $enp)"
check "read noise: the floor $floor is the SD $sd within 0.7-1.5x" 'awk -v f="$floor" -v s="$sd" "BEGIN{exit !(s > 0 && f >= 0.7 * s && f <= 1.5 * s)}"'
check "read noise: the model ($en) is no worse than the plain weights ($enp)" 'le "$en" "$enp" 1.01'
# (each score needs utia-gen's truth on the importer's rig: btf project
# refuses another geometry, and le refuses an empty number)
check "the clean pipeline scores ($ecc)" 'le "$ecc" 1 1'
echo "held-out leather-11, log-RMSE against its clean truth:"
echo "  clean set onto the clean basis          $ecc"
echo "  clean set onto the basis of dirty sets  $edc (plain weights: $edcp)"
echo "  dirty set onto the clean basis          $ecd (plain weights: $ecdp)"
echo "  dirty set onto the basis of dirty sets  $edd"
check "training on dirty sets: the model ($edc) beats the plain weights ($edcp)" 'awk -v a="$edc" -v b="$edcp" "BEGIN{exit !(a > 0 && a < b)}"'
check "projecting a dirty set: the model ($ecd) beats the plain weights ($ecdp)" 'awk -v a="$ecd" -v b="$ecdp" "BEGIN{exit !(a > 0 && a < b)}"'
check "training on dirty sets: $edc within 2 x the clean $ecc" 'le "$edc" "$ecc" 2'
check "projecting a dirty set: $ecd within 3 x the clean $ecc" 'le "$ecd" "$ecc" 3'
check "both dirty: $edd within 5 x the clean $ecc" 'le "$edd" "$ecc" 5'
check "the plain projection of a dirty set is outside that ($ecdp > 3 x $ecc)" '! le "$ecdp" "$ecc" 3'
exit $fail
