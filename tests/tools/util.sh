# util.sh — sourced by the command-line tests (dirty-recon.sh, design.sh,
# import-dirty.sh): a temporary directory removed on exit, and the checks.
#   check NAME EXPR   evaluates EXPR; a false one prints "FAIL: NAME" and
#                     makes the test fail (exit $fail at the end)
#   num KEY FILE      the number after "KEY": in a one-line JSON file
#   le A B F          true when 0 < A <= F x B (an empty A is false)
T=$(mktemp -d "${TMPDIR:-/tmp}/btf-test-XXXXXX")
trap 'rm -rf "$T"' EXIT
fail=0
check() { if ! eval "$2"; then echo "FAIL: $1" >&2; fail=1; fi; }
num() { sed -n "s/.*\"$1\":\\([^,}]*\\).*/\\1/p" "$2"; }
le() { awk -v a="$1" -v b="$2" -v f="$3" 'BEGIN{exit !(a > 0 && a <= b * f)}'; }
