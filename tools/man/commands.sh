#!/bin/sh
# commands.sh BTF OUT — help2man's include file for btf(1): a COMMANDS
# section with each command's own --help, taken from the built binary, so
# the page says what the program says (and cannot drift from it).
set -eu
btf=$1
out=$2
{
  echo '[COMMANDS]'
  "$btf" --help | sed -n 's/^  \([a-z][a-z-]*\)  .*/\1/p' | while read -r c; do
    echo ".SS $c"
    echo '.nf'
    "$btf" "$c" --help 2>&1 | sed 's/\\/\\\\/g; s/^\./\\\&./; s/^'"'"'/\\\&'"'"'/'
    echo '.fi'
  done
  echo '[SEE ALSO]'
  echo 'btfd(8); docs/operator.md and docs/troubleshooting.md in the source.'
} > "$out"
