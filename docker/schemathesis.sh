#!/usr/bin/env bash
# Schemathesis against openapi.yaml: property-based requests generated from the contract,
# sent to a release server started here on loopback with a small bundle; fails on any 5xx
# and on any response that the contract does not describe (status, content type, headers,
# body schema), and on valid requests refused / invalid ones accepted.
#
#   bash docker/schemathesis.sh                 # 40 examples per operation, at most 150 s
#   bash docker/schemathesis.sh --max-examples 200 --max-time 600
#
# - schemathesis (pinned) is installed into a venv in .cache/tools/venv-schemathesis when
#   missing (python3 -m venv; pip from the configured package index);
# - the server: $FACESYNTH_BIN, else target/release/facesynth (cargo build --release first);
# - the bundle: FACESYNTH_TEST_BUNDLE=FILE, else .cache/bundles/small.facesynth (24 subjects,
#   seed 5, built once: ~15 s);
# - the JUnit XML report and the server log go to .cache/schemathesis/, replacing the last
#   run's (no NDJSON event log: it records every response body, and one 150 s run wrote
#   3.8 GB of .glb);
# - exit status: schemathesis's (0 = every check passed), 2 on a setup error.
#
# Checks: all of schemathesis's, less `ignored_auth` (the operations declare `security`
# alternatives including `{}`, i.e. no key: the server here runs without API keys, so a
# request without credentials rightly succeeds; tests/http.rs covers the key case). And
# for POST /v1/synthesize and /v1/transfer, `positive_data_acceptance` also accepts 422:
# the contract types the controls as open maps (id → number) and leaves what depends on
# the bundle or spans several members to the model (which ids exist, each one's accepted
# range in GET /v1/model, a measurement in only one of `measurements` and `normalized`,
# each feature transferred once), so a schema-valid body may rightly be refused with 422.

set -euo pipefail

SCHEMATHESIS_VERSION=4.32.5
MAX_EXAMPLES=40
MAX_TIME=150
SEED=1
while [ "$#" -gt 0 ]; do
    case $1 in
        --max-examples) MAX_EXAMPLES=${2:?--max-examples needs a number}; shift 2 ;;
        --max-time) MAX_TIME=${2:?--max-time needs seconds}; shift 2 ;;
        --seed) SEED=${2:?--seed needs a number}; shift 2 ;;
        -h | --help) sed -n '2,25p' "$0"; exit 0 ;;
        *) echo "schemathesis.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done

die() {
    echo "schemathesis.sh: $*" >&2
    exit 2
}

# a relative FACESYNTH_TEST_BUNDLE / FACESYNTH_BIN is relative to the caller's folder
for v in FACESYNTH_TEST_BUNDLE FACESYNTH_BIN; do
    if [ -n "${!v:-}" ] && [[ ${!v} != /* ]]; then printf -v "$v" '%s' "$PWD/${!v}"; fi
done
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
WORK=$ROOT/.cache/schemathesis
VENV=$ROOT/.cache/tools/venv-schemathesis
mkdir -p "$WORK"

if ! "$VENV/bin/schemathesis" --version 2>/dev/null | grep -q "$SCHEMATHESIS_VERSION"; then
    echo "schemathesis.sh: installing schemathesis $SCHEMATHESIS_VERSION into ${VENV#"$ROOT"/}" >&2
    python3 -m venv "$VENV" || die "python3 -m venv failed (Debian: apt-get install python3-venv)"
    "$VENV/bin/python" -m pip install -q "schemathesis==$SCHEMATHESIS_VERSION" >&2 || die "pip install failed"
fi

BIN=${FACESYNTH_BIN:-target/release/facesynth}
# The default binary is brought up to date (the server under test must be this code); a
# given one is used as it is.
if [ -z "${FACESYNTH_BIN:-}" ] || [ ! -x "$BIN" ]; then
    echo "schemathesis.sh: cargo build --release" >&2
    cargo build --release --locked >&2 || die "cargo build failed"
fi
BUNDLE=${FACESYNTH_TEST_BUNDLE:-$ROOT/.cache/bundles/small.facesynth}
# A cached bundle left by an older version (another format) is rebuilt; a given one is
# used as it is (the server says what is wrong with it).
if [ ! -f "$BUNDLE" ] || { [ -z "${FACESYNTH_TEST_BUNDLE:-}" ] && ! "$BIN" inspect "$BUNDLE" >/dev/null 2>&1; }; then
    echo "schemathesis.sh: building a small bundle into ${BUNDLE#"$ROOT"/} (about 15 s)" >&2
    mkdir -p "$(dirname "$BUNDLE")"
    "$BIN" build --count 24 --seed 5 --out "$BUNDLE" >&2 || die "bundle build failed"
fi

# The server: an ephemeral port, read back from its "listening on http://…" line.
LOG=$WORK/server.log
env -u FACESYNTH_API_KEYS_FILE -u FACESYNTH_ADDR -u FACESYNTH_BUNDLE -u FACESYNTH_CORS_ORIGINS \
    -u FACESYNTH_MAX_CONCURRENCY -u FACESYNTH_WORKERS -u FACESYNTH_REQUEST_TIMEOUT_MS \
    -u FACESYNTH_HEADER_READ_TIMEOUT_MS RUST_LOG=warn,facesynth=info \
    "$BIN" serve --bundle "$BUNDLE" --addr 127.0.0.1:0 >"$LOG" 2>&1 &
SERVER=$!
# shellcheck disable=SC2317,SC2329  # invoked by the EXIT trap
cleanup() {
    if kill -0 "$SERVER" 2>/dev/null; then
        kill -TERM "$SERVER" 2>/dev/null || true
        wait "$SERVER" 2>/dev/null || true
    fi
}
trap cleanup EXIT
URL=
for _ in $(seq 1 300); do
    URL=$(grep -o 'listening on http://[0-9.:]*' "$LOG" | head -1 | cut -d' ' -f3 || true)
    [ -n "$URL" ] && break
    kill -0 "$SERVER" 2>/dev/null || { cat "$LOG" >&2; die "the server exited"; }
    sleep 0.1
done
[ -n "$URL" ] || die "no 'listening on' line in $LOG"
for _ in $(seq 1 300); do
    [ "$(curl -s -o /dev/null -w '%{http_code}' "$URL/readyz")" = 200 ] && break
    sleep 0.1
done
[ "$(curl -s -o /dev/null -w '%{http_code}' "$URL/readyz")" = 200 ] || die "$URL/readyz is not 200"
echo "schemathesis.sh: server $URL (pid $SERVER) on ${BUNDLE#"$ROOT"/}" >&2

# only what the server logs from here on counts (the readiness polling above saw 503s)
log_from=$(($(wc -l <"$LOG") + 1))
cat >"$WORK/schemathesis.toml" <<'TOML'
# written by docker/schemathesis.sh
[[operations]]
include-operation-id = ["synthesize", "transfer"]
checks.positive_data_acceptance.expected-statuses = ["2XX", "3XX", 401, 403, 404, 409, 422, 429]
TOML

rc=0
# run from .cache/schemathesis: schemathesis keeps its replay cache (.schemathesis/) in the
# current folder
rm -rf "$WORK/report"
cd "$WORK"
"$VENV/bin/schemathesis" --config-file "$WORK/schemathesis.toml" run "$ROOT/openapi.yaml" --url "$URL" \
    --checks all --exclude-checks ignored_auth \
    --max-examples "$MAX_EXAMPLES" --max-time "$MAX_TIME" --seed "$SEED" --workers 1 \
    --request-timeout 30 --generation-database none --no-color \
    --report junit --report-dir "$WORK/report" || rc=$?

# Whatever schemathesis says, the server must still be up and must not have logged a 5xx.
if ! kill -0 "$SERVER" 2>/dev/null; then
    echo "schemathesis.sh: FAIL: the server died during the run" >&2
    rc=1
fi
bad=$(tail -n +"$log_from" "$LOG" | grep -E 'status=5[0-9][0-9]|"status":5[0-9][0-9]|panic' || true)
if [ -n "$bad" ]; then
    echo "schemathesis.sh: FAIL: the server logged a 5xx or a panic during the run:" >&2
    head -20 <<<"$bad" >&2
    rc=1
fi
echo "schemathesis.sh: server log during the run: $(tail -n +"$log_from" "$LOG" | grep -c 'served status=') responses," \
    "$(tail -n +"$log_from" "$LOG" | grep -Eo 'served status=[0-9]+' | sed 's/.*=//' | sort | uniq -c |
        awk '{printf "%s%s × %s", sep, $1, $2; sep=", "}')" >&2
echo "schemathesis.sh: exit $rc (reports in ${WORK#"$ROOT"/}/report, server log ${LOG#"$ROOT"/})" >&2
exit "$rc"
