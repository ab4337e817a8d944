#!/usr/bin/env bash
# dirty-recon.sh BTF BTF-DAMAGE — issue 24's flaws through the command line's
# reconstruction (btf simulate -> btf reconstruct, both fits: the relative
# one with the rel-L2 basis and the log fit), on the tiny preset.
#
# A BTF is radiance, so the sim refuses to render a negative or non-finite
# entry: those flaws reach a reconstruction in the frames, so each damage of
# the table is put into one camera's image of one step (btf-damage --frame;
# a black image is flagged dark, as the HDR merge flags one). The damages
# the sim can render are also put into one view of the held-out BTF itself
# (a dead view, one at 1e8, hot entries). Scores are against the clean
# truth with that view NaN (btf score skips and counts a non-finite truth
# entry): the other views. Bounds: each damage leaves both fits within 1.2x
# of the clean frames' error, and what was put in is counted (rejected, a
# dead image named, non-finite masked). The plain weights (--weights data)
# must fail the damages that matter, so the test can fail.
set -u
BTF=$1
DMG=$2
. "$(dirname "$0")/util.sh"

"$BTF" synth --preset tiny --class leather --count 12 --seed 1 --out "$T/db" 2>/dev/null
"$BTF" train --db "$T/db" --exclude leather-11 --out "$T/rel.exr" 2>/dev/null
"$BTF" train --db "$T/db" --exclude leather-11 --method logsvd --out "$T/log.exr" 2>/dev/null
"$BTF" plan --basis "$T/rel.exr" --ns 12 --prior "$T/db/leather-00.btf.d" --out "$T/s.json" >/dev/null 2>&1
check "setup" '[ -f "$T/s.json" ]'
"$BTF" simulate --schedule "$T/s.json" --btf "$T/db/leather-11.btf.d" --noise-free --out "$T/clean" >/dev/null 2>&1
check "clean frames" '[ -f "$T/clean/s00003.exr" ]'
STEP=3
ROT=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['steps'][$STEP]['rotation'])" "$T/s.json")
"$DMG" "$T/db/leather-11.btf.d" "$T/same.btf.d" "$T/truth.btf.d" none "$ROT" 1 7 >/dev/null

# recon FRAMES TAG [--weights data]: both fits, JSON in $T/TAG-{rel,log}.json
recon() {
  "$BTF" reconstruct --json ${3:-} --basis "$T/rel.exr" --schedule "$T/s.json" --frames "$1" \
    --truth "$T/truth.btf.d" --out "$T/r.exr" >"$T/$2-rel.json" 2>"$T/$2-rel.err"
  "$BTF" reconstruct --json ${3:-} --basis "$T/rel.exr" --log-basis "$T/log.exr" --schedule "$T/s.json" \
    --frames "$1" --truth "$T/truth.btf.d" --out "$T/l.exr" >"$T/$2-log.json" 2>"$T/$2-log.err"
}
recon "$T/clean" clean
r0=$(num log_rmse "$T/clean-rel.json"); l0=$(num log_rmse "$T/clean-log.json")
check "clean reconstructions ($r0, $l0)" 'le "$r0" 1 1 && le "$l0" 1 1'
check "clean: nothing rejected" '[ "$(num rejected "$T/clean-rel.json")" = 0 ] && [ "$(num rejected "$T/clean-log.json")" = 0 ]'

for c in neg5 neg200 zero scale hot5 nan200 inf200; do
  rm -rf "$T/fr" && cp -r "$T/clean" "$T/fr"
  put=$("$DMG" --frame "$T/fr/$(printf 's%05d.exr' $STEP)" $c 1 7)
  recon "$T/fr" $c
  for f in rel log; do
    e=$(num log_rmse "$T/$c-$f.json"); e0=$r0; [ $f = log ] && e0=$l0
    rej=$(num rejected "$T/$c-$f.json"); dead=$(num dead_images "$T/$c-$f.json")
    msk=$(num masked "$T/$c-$f.json")
    echo "frame $c ($put entries): $f log-RMSE $e (clean $e0), rejected $rej, dead images $dead, masked $msk"
    check "frame $c, $f fit: $e within 1.2 x clean $e0" 'le "$e" "$e0" 1.2'
    case $c in
      zero) check "frame zero, $f: the dead image counted and named" '[ "$dead" = 1 ] && grep -q "camera 1 read dark in 1 of" "$T/$c-$f.err"' ;;
      nan200|inf200) check "frame $c, $f: non-finite masked ($msk >= $put)" '[ "$msk" -ge "$put" ]' ;;
      *) check "frame $c, $f: rejected $rej >= put in $put" '[ "$rej" -ge "$put" ]' ;;
    esac
  done
  # the damage matters: the plain weights fail it (the negatives and the
  # wrong scale; a hot pixel is bounded in the relative fit's metric)
  case $c in
    neg5|neg200|scale)
      recon "$T/fr" $c-plain "--weights data"
      ep=$(num log_rmse "$T/$c-plain-log.json")
      check "frame $c: the plain log fit fails it ($ep > 1.2 x $l0)" '! le "$ep" "$l0" 1.2' ;;
  esac
done

# flaws the sim can render: one view of the held-out BTF itself
for c in zero scale hot5; do
  rm -rf "$T/d.btf.d" "$T/t2.btf.d" "$T/fr"
  "$DMG" "$T/db/leather-11.btf.d" "$T/d.btf.d" "$T/t2.btf.d" $c "$ROT" 1 7 >/dev/null
  "$BTF" simulate --schedule "$T/s.json" --btf "$T/d.btf.d" --noise-free --out "$T/fr" >/dev/null 2>&1
  recon "$T/fr" v$c
  for f in rel log; do
    e=$(num log_rmse "$T/v$c-$f.json"); e0=$r0; [ $f = log ] && e0=$l0
    echo "view $c: $f log-RMSE $e (clean $e0), rejected $(num rejected "$T/v$c-$f.json"), dead images $(num dead_images "$T/v$c-$f.json")"
    check "view $c, $f fit: $e within 1.2 x clean $e0" 'le "$e" "$e0" 1.2'
  done
  [ $c = zero ] && check "a dead view: its images named dead" '[ "$(num dead_images "$T/vzero-log.json")" -ge 1 ]'
done

# NaN and Inf in a training BTF (a failed merge): btf train masks and counts
# them (before, it refused the whole training: "wlra: D has 200 NaN/Inf
# entries"), and the basis projects the held-out leather within 1.2x of the
# clean basis's. The log-SVD basis needs every entry: it refuses, naming it.
"$BTF" project --json --basis "$T/rel.exr" --btf "$T/db/leather-11.btf.d" >"$T/p0.json" 2>/dev/null
p0=$(num log_rmse "$T/p0.json")
for c in nan200 inf200; do
  rm -rf "$T/db2" && cp -r "$T/db" "$T/db2" && rm -rf "$T/db2/leather-03.btf.d"
  put=$("$DMG" "$T/db/leather-03.btf.d" "$T/db2/leather-03.btf.d" "$T/t3.btf.d" $c "$ROT" 1 7)
  "$BTF" train --db "$T/db2" --exclude leather-11 --out "$T/rel2.exr" 2>"$T/train2.err"
  check "btf train with $c in leather-03: trained" '[ -f "$T/rel2.exr" ]'
  check "btf train with $c: $put non-finite masked and counted" \
    'grep -q "leather-03: weights: .* $put non-finite masked" "$T/train2.err"'
  "$BTF" project --json --basis "$T/rel2.exr" --btf "$T/db/leather-11.btf.d" >"$T/p2.json" 2>/dev/null
  p2=$(num log_rmse "$T/p2.json")
  echo "training with $c in one leather: held-out projection $p2 (clean basis $p0)"
  check "training with $c: held-out projection $p2 within 1.2 x $p0" 'le "$p2" "$p0" 1.2'
  rm -f "$T/rel2.exr"
done
"$BTF" train --db "$T/db2" --exclude leather-11 --method logsvd --out "$T/log2.exr" 2>"$T/log2.err"
check "log-SVD training refuses a non-finite entry, naming it" \
  '[ ! -e "$T/log2.exr" ] && grep -q "material 3 entry .* is inf" "$T/log2.err"'
exit $fail
