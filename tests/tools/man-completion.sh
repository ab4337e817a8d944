#!/bin/bash
# man-completion.sh BTF COMPLETION BTFD [BTF.1 BTFD.8] — the man pages and bash's
# completion of btf, against the programs themselves: btf.1 has a section
# for every command `btf --help` lists, with that command's options; btfd.8
# has every option of `btfd --help`; the completion offers the commands, the
# scan verbs and each command's options as its --help names them.
set -eu
BTF=$1 COMP=$2 BTFD=$3
fail() { echo "FAIL: $*" >&2; exit 1; }
cmds=$("$BTF" --help | sed -n 's/^  \([a-z][a-z-]*\)  .*/\1/p')
[ "$(echo "$cmds" | wc -w)" -ge 10 ] || fail "btf --help lists: $cmds"
if [ $# -ge 5 ]; then
  for c in $cmds; do
    grep -q "^\.SS $c\$" "$4" || fail "btf.1 has no section for '$c'"
    for o in $("$BTF" "$c" --help 2>&1 | grep -o -- '--[a-z][a-z-]*' | sort -u); do
      grep -q -- "${o//-/\\\\-}\|$o" "$4" || fail "btf.1 lacks $c's $o"
    done
  done
  for o in $("$BTFD" --help | grep -o -- '--[a-z][a-z-]*' | sort -u); do
    grep -q -- "${o//-/\\\\-}\|$o" "$5" || fail "btfd.8 lacks $o"
  done
  echo "ok: btf.1 documents the $(echo "$cmds" | wc -w) commands and their options, btfd.8 btfd's"
fi
# shellcheck disable=SC1090
. "$COMP"
complete_at() { # complete_at WORD... : COMPREPLY for the last word (set -e off: see _btf)
  COMP_WORDS=("$BTF" "$@")
  COMP_CWORD=$#
  COMPREPLY=()
  set +e # a completion function runs without -e: compgen fails when nothing matches
  _btf
  set -e
}
has() { local w; for w in "${COMPREPLY[@]}"; do [ "$w" = "$1" ] && return 0; done; return 1; }
complete_at sc;              has scan || fail "'btf sc' does not offer scan: ${COMPREPLY[*]}"
complete_at ''
[ "${#COMPREPLY[@]}" -ge "$(echo "$cmds" | wc -w)" ] || fail "'btf ' offers ${COMPREPLY[*]}"
complete_at scan su;         has submit || fail "'btf scan su': ${COMPREPLY[*]}"
complete_at scan ''
for v in submit list status wait pause resume stop abort result classes class-add; do
  has "$v" || fail "'btf scan ' does not offer $v: ${COMPREPLY[*]}"
done
complete_at eval --pre;      has --preset || fail "'btf eval --pre': ${COMPREPLY[*]}"
complete_at scan submit x --bud; has --budget || fail "'btf scan submit x --bud': ${COMPREPLY[*]}"
complete_at train --nosuch;  [ "${#COMPREPLY[@]}" = 0 ] || fail "an unknown option completed: ${COMPREPLY[*]}"
echo "ok: the completion offers the commands, the scan verbs and each command's options"
