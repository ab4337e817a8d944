#!/bin/bash
# test-api-openapi.sh — the OpenAPI description held against btfd itself.
#
# 1. Its paths and methods are exactly the route table's (btfd --routes):
#    a route added to one and not the other fails here.
# 2. Each of them answers on a running btfd (with a completed scan and a
#    batch to name): never 404 "no route" nor 405, so every described
#    route exists with that method.
# 3. Its scan request lists exactly the fields btfd accepts (btfd's own
#    unknown-field message names them).
# 4. It is served at /api/v1/openapi.json without a token, as the file
#    installed with the console, while the API refuses that token-less
#    client.
. "$(dirname "$0")/lib.sh"
SPEC=$(dirname "$0")/../../daemon/console/openapi.json

"$BTFD" --routes > "$T/routes.txt" || fail "btfd --routes"
python3 - "$SPEC" "$T/routes.txt" <<'PY' || fail "the description and the route table differ"
import json, sys
spec = json.load(open(sys.argv[1]))
described = {(m.upper(), p) for p, ops in spec["paths"].items() for m in ops}
table = {tuple(l.split(" ", 1)) for l in open(sys.argv[2]).read().splitlines() if l}
for what, s in (("described but not routed", described - table),
                ("routed but not described", table - described)):
    for m, p in sorted(s):
        print(f"{what}: {m} {p}", file=sys.stderr)
sys.exit(1 if described != table else 0)
PY
ok "the description's $(wc -l < "$T/routes.txt") routes are the route table's"

TOK=openapi-test-token-0123456789
conf "$T/btfd.conf" 0.01 "" "tokens = $TOK"
start_btfd "$T/btfd.conf"
CODE=$(curl -s -o "$T/served.json" -w '%{http_code}' "$URL/api/v1/openapi.json")
[ "$CODE" = 200 ] && cmp -s "$T/served.json" "$SPEC" || fail "openapi.json without a token: $CODE"
CODE=$(curl -s -o /dev/null -w '%{http_code}' "$URL/api/v1/rig")
[ "$CODE" = 401 ] || fail "the API without a token: $CODE"
TOKEN=$TOK
submit '{"sample": "described"}'
SID=$SCAN
wait_state "$SID" completed 60
api POST /api/v1/batches '{"start_at": "2099-01-01T00:00:00Z", "scans": [{"sample": "later"}]}'
expect 202 "a batch"
BID=$(jfield id)

# every described operation, called: the answer may refuse the call (409 on
# a completed scan, 400 for an empty body) but never says the route or the
# method does not exist
python3 - "$SPEC" "$SID" "$BID" > "$T/calls.txt" <<'PY'
import json, sys
spec, sid, bid = json.load(open(sys.argv[1])), sys.argv[2], sys.argv[3]
for p, ops in spec["paths"].items():
    url = p.replace("{file}", "app.js").replace("{id}", bid if p.startswith("/api/v1/batches/") else sid)
    if url.endswith("/render"):
        url += "?led=0&cam=0&rot=0"
    for m in ops:
        print(m.upper(), url)
PY
n=0
while read -r m u; do
  case "$u" in */events) args=(--max-time 2) ;; *) args=() ;; esac
  if [ "$m" = POST ]; then
    CODE=$(curl -s "${args[@]}" -o "$T/resp" -w '%{http_code}' -X POST \
           -H "Authorization: Bearer $TOK" -H 'Content-Type: application/json' --data-binary '{}' "$URL$u")
  else
    CODE=$(curl -s "${args[@]}" -o "$T/resp" -w '%{http_code}' -H "Authorization: Bearer $TOK" "$URL$u")
  fi
  case "$CODE" in
    404|405) fail "$m $u: $CODE $(head -c 200 "$T/resp")" ;;
    2??|304|400|409) ;;
    *) fail "$m $u: unexpected $CODE $(head -c 200 "$T/resp")" ;;
  esac
  n=$((n + 1))
done < "$T/calls.txt"
[ "$n" -ge 25 ] || fail "only $n operations called"
ok "all $n described operations answer on btfd (none 404 or 405)"

api POST /api/v1/scans '{"sample": "x", "colour": "red"}'
expect 400 "an unknown field"
python3 - "$SPEC" "$T/resp" <<'PY' || fail "the scan request's fields differ from btfd's: $(body)"
import json, re, sys
spec = json.load(open(sys.argv[1]))
described = set(spec["components"]["schemas"]["ScanRequest"]["properties"])
msg = json.load(open(sys.argv[2]))["error"]["message"]
accepted = set(re.search(r"\(known: ([^)]*)\)", msg).group(1).split(", "))
if described != accepted:
    print("described only:", described - accepted, "accepted only:", accepted - described,
          file=sys.stderr)
    sys.exit(1)
PY
ok "the scan request's fields are the ones btfd accepts"
stop_btfd
