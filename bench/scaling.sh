#!/bin/bash
# scaling.sh — wall time and peak memory of each stage of btfd's pipeline,
# as the `btf` commands run it, at one rig preset (issue 20, item 4; the
# tables in docs/scaling.md):
#   synth       the leather database (`btf synth`, FLOAT), N samples
#   train       the relative-L2 basis on N-1 of them (`btf train`, fast)
#   train-log   the log-SVD basis of the final fit, on the same
#   plan        the default S-matrix schedule (`btf plan`, n_s = ceil(1.5 d / n_cam))
#   simulate    the held-out sample's frames (`btf simulate`, camera noise)
#   reconstruct the product's final solve of those frames (`btf reconstruct
#               --log-basis`), with its error against the truth
# Every stage is the product's own command, so the numbers are the
# product's; each runs alone under /usr/bin/time (wall s, max RSS). The
# per-step online update and the daemon's per-step cost are bench-scan's.
#   bench/scaling.sh BTF PRESET [N] [OUT]     (N default 12; OUT a fresh dir)
set -eu
BTF=$1 PRESET=$2 N=${3:-12}
OUT=${4:-$(mktemp -d /tmp/btf-scaling.XXXXXX)}
mkdir -p "$OUT"
[ -x /usr/bin/time ] || { echo "scaling.sh: needs /usr/bin/time (Debian: time)" >&2; exit 2; }
ROWS="$OUT/stages.tsv"
: > "$ROWS"

stage() { # stage NAME COMMAND...: runs it, records wall and peak RSS
  local name=$1
  shift
  /usr/bin/time -f '%e %M' -o "$OUT/$name.time" "$@" > "$OUT/$name.out" 2> "$OUT/$name.err" \
    || { echo "scaling.sh: $name failed:" >&2; tail -5 "$OUT/$name.err" >&2; exit 1; }
  read -r wall rss < "$OUT/$name.time"
  printf '%s\t%s\t%s\n' "$name" "$wall" "$rss" >> "$ROWS"
  printf '%-12s %8.1f s  %8.0f MB\n' "$name" "$wall" "$(awk -v k="$rss" 'BEGIN{print k/1024}')"
}

HOLD=leather-$(printf %02d $((N - 1)))
stage synth "$BTF" synth --preset "$PRESET" --class leather --count "$N" --out "$OUT/db"
stage train "$BTF" train --db "$OUT/db" --exclude "$HOLD" --out "$OUT/basis.exr"
stage train-log "$BTF" train --db "$OUT/db" --exclude "$HOLD" --method logsvd \
  --out "$OUT/logbasis.exr"
# btfd's default n_s: ceil(1.5 d / n_cam), from the basis's d and the rig's cameras
INFO=$("$BTF" info "$OUT/basis.exr")
D=$(sed -n 's/.*d = \([0-9]*\).*/\1/p' <<< "$INFO" | head -1)
NC=$(sed -n 's/^rig: *[a-z]*: [0-9]* LEDs x \([0-9]*\) cameras.*/\1/p' <<< "$INFO")
NS=$(( (3 * D + 2 * NC - 1) / (2 * NC) ))
stage plan "$BTF" plan --basis "$OUT/basis.exr" --ns "$NS" --db "$OUT/db" \
  --out "$OUT/schedule.json"
stage simulate "$BTF" simulate --schedule "$OUT/schedule.json" --btf "$OUT/db/$HOLD.btf.d" \
  --out "$OUT/frames" --noise-seed 5
stage reconstruct "$BTF" reconstruct --basis "$OUT/basis.exr" --log-basis "$OUT/logbasis.exr" \
  --schedule "$OUT/schedule.json" --frames "$OUT/frames" --out "$OUT/result.exr" \
  --truth "$OUT/db/$HOLD.btf.d"
echo "preset $PRESET: d $D, $NC cameras, n_s $NS, $N samples ($HOLD held out); in $OUT"
grep -h "log-RMSE\|rig time" "$OUT/plan.out" "$OUT/plan.err" "$OUT/reconstruct.out" \
  "$OUT/reconstruct.err" 2>/dev/null | head -4
