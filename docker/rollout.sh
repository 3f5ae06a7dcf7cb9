#!/usr/bin/env bash
# A replica leaving HAProxy under load, with and without the shutdown delay.
#
#   bash docker/rollout.sh                     # delays 0 and 5000 ms, 14 s of load each
#   bash docker/rollout.sh 0 2000 5000         # the delays to compare
#
# For each delay: two release servers on one bundle (one worker each) behind
# docker/haproxy.cfg (its DNS template replaced by the two static servers, loopback binds),
# 8 connections of oha posting through HAProxy for 14 s, SIGTERM to the first server 3 s
# in. It prints what the clients got, how many requests HAProxy redispatched to the other
# server after a refused connection, and how the first server left the pool (DOWN on a
# 503 from /readyz, or on a refused connection). Needs the release binary, a bundle
# (FACESYNTH_BUNDLE, default models/default.facesynth), haproxy, and oha (on PATH or in
# .cache/tools/bin, where docker/loadtest.sh installs it). Ports: ROLLOUT_PORT_BASE
# (default 19280) to +12.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${FACESYNTH_BIN:-target/release/facesynth}
BUNDLE=${FACESYNTH_BUNDLE:-models/default.facesynth}
OHA=$(command -v oha || echo .cache/tools/bin/oha)
BASE=${ROLLOUT_PORT_BASE:-19280}
LB=$BASE ST=$((BASE + 1)) B1=$((BASE + 11)) B2=$((BASE + 12))
for need in "$BIN" "$BUNDLE" "$OHA"; do
    [ -e "$need" ] || { echo "rollout: $need is missing (cargo build --release; bash docker/loadtest.sh installs oha)" >&2; exit 2; }
done
command -v haproxy >/dev/null || { echo "rollout: haproxy is missing (apt-get install haproxy)" >&2; exit 2; }
TMP=$(mktemp -d)
PIDS=()
cleanup() {
    for p in "${PIDS[@]}"; do kill -9 "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    rm -rf "$TMP"
}
trap cleanup EXIT
port_free() { ! (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }

bash docker/haproxy-local.sh "$LB" "$ST" "$B1" "$B2" >"$TMP/haproxy.cfg"

echo "| shutdown delay | 200 | other statuses | redispatched | s1 left the pool on | s1 log |"
echo "|---|---|---|---|---|---|"
DELAYS=("$@")
[ "${#DELAYS[@]}" -gt 0 ] || DELAYS=(0 5000)
for delay in "${DELAYS[@]}"; do
    for p in "$LB" "$ST" "$B1" "$B2"; do
        for _ in $(seq 1 100); do port_free "$p" && break; sleep 0.1; done
        port_free "$p" || { echo "rollout: port $p is in use (set ROLLOUT_PORT_BASE)" >&2; exit 2; }
    done
    for port in "$B1" "$B2"; do
        FACESYNTH_SHUTDOWN_DELAY_MS=$delay "$BIN" serve --bundle "$BUNDLE" --addr "127.0.0.1:$port" --workers 1 \
            >"$TMP/s$port.log" 2>&1 &
        PIDS+=("$!")
        if [ "$port" = "$B1" ]; then S1=$!; fi
    done
    haproxy -W -db -f "$TMP/haproxy.cfg" >"$TMP/haproxy.log" 2>&1 &
    PIDS+=("$!")
    up=0
    for _ in $(seq 1 100); do
        [ "$(curl -s "http://127.0.0.1:$ST/stats;csv" | grep -c ',UP,')" -ge 3 ] && { up=1; break; }
        sleep 0.1
    done
    [ "$up" = 1 ] || { echo "rollout: haproxy did not mark both servers UP" >&2; cat "$TMP/haproxy.log" >&2; exit 1; }
    (sleep 3 && kill -TERM "$S1") &
    "$OHA" -z 14s -c 8 -m POST -H 'content-type: application/json' -d '{"random":{"seed":3}}' \
        --no-tui --output-format json "http://127.0.0.1:$LB/v1/synthesize" >"$TMP/oha.json" 2>/dev/null
    wait "$S1" || true
    redispatched=$(grep -c '/+[0-9] ' "$TMP/haproxy.log" || true)
    # the last time: a first check may catch s1 before its bundle is open
    left=$(grep -o 'Server facesynth/s1 is DOWN, reason: [^,]*, [^,]*' "$TMP/haproxy.log" | tail -n 1 | sed 's/.*reason: //' || true)
    s1=$(grep -o 'SIGTERM: shutting down\|not ready: serving on for the shutdown delay\|stopped' "$TMP/s$B1.log" | paste -sd ';' -)
    python3 - "$TMP/oha.json" "$delay" "$redispatched" "${left:-still UP when it stopped}" "$s1" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
codes = d.get('statusCodeDistribution', {})
other = {k: v for k, v in codes.items() if k != '200'}
# oha's "aborted due to deadline" are the requests in flight when its 14 s end: not failures.
errors = {k: v for k, v in d.get('errorDistribution', {}).items() if 'deadline' not in k}
other_text = ', '.join(f'{k}: {v}' for k, v in {**other, **errors}.items()) or 'none'
print(f"| {sys.argv[2]} ms | {codes.get('200', 0)} | {other_text} | {sys.argv[3]} | {sys.argv[4]} | {sys.argv[5]} |")
PY
    for p in "${PIDS[@]}"; do kill -9 "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    PIDS=()
done
