#!/usr/bin/env bash
# Load test of `facesynth serve` on loopback, against the targets of design §6.
#
#   bash docker/loadtest.sh                    # full run: 60 s phases, writes docs/loadtest.md
#   bash docker/loadtest.sh --smoke --out /tmp/lt.md         # 5 s phases
#   bash docker/loadtest.sh --mode compare     # two servers on one bundle: bytes and shared pages
#   bash docker/loadtest.sh --help
#
# Run from anywhere; it works in the repo root, and relative paths (--bin, --bundle, --out)
# are relative to the repo root. Tools: bash, curl, python3 (stdlib), oha (installed into
# .cache/tools with `cargo install` when not on PATH). All traffic goes to 127.0.0.1 (or to
# --url, which must be a local address); every phase is bounded in time.
#
# Mode "load" (default):
#   start   the release server on 127.0.0.1:PORT, time spawn → first 200 from /readyz
#   (0)     capacity: CAPACITY_DURATION s closed loop over CONNS connections, no rate limit,
#           the same mix; its 200/s is the capacity C that (b) is sized from
#   (a)     DURATION s at RATE req/s over CONNS connections (oha -q, latency-corrected),
#           POST /v1/synthesize with a mix of bodies, one picked at random per request
#           from a file of distinct lines (oha -Z): 10 % average head `{}`, 25 % varied
#           nose widths, 15 % skin colours (every feature's `*_skin_dark` at one value, on
#           the average head or an example, half each: the whole head's tone moves),
#           50 % seeded random faces with distinct seeds, so that almost no two requests
#           are the same; p50/p90/p99, status codes, errors (a 503 here is
#           reported as a missed target, any other status or error fails)
#   (b)     OVERLOAD_DURATION s over OVERLOAD_CONNS connections at 4 × C req/s (issue 7:
#           "4× capacity"; --overload-rate N fixes the rate, 0 = as fast as the answers
#           come back); only 200 and 503 are expected. oha does not show headers, so a curl probe posts
#           alongside every PROBE_INTERVAL s and records status, Retry-After and
#           Content-Type, and also GETs /healthz and /readyz (they must not be shed)
#   (c)     after (b) stops, poll /readyz and a synthesize request: time to the first 200
#           (≤ 1 s is required: "full recovery within a second")
#   memory  VmRSS, RssAnon, RssFile, RssShmem of the server from /proc/PID/status every
#           SAMPLE_INTERVAL s, and /proc/PID/smaps_rollup (Pss, Pss_Anon, Pss_File) before,
#           after each phase and at the end; RssFile is mostly the memory-mapped bundle
#   stop    SIGTERM, time to exit, exit code (0 expected)
# Mode "compare": two servers (PORT, PORT+1) on the same bundle; each request posted
#   twice to A and once to B, responses compared with cmp (and ETags); the bundle
#   mapping's Rss and Pss in /proc/PID/smaps of both processes show the page sharing.
# Mode "all": load, then compare.
#
# The summary (markdown) goes to stdout and to --out; raw data (oha JSON, samples, server
# logs) stays in .cache/loadtest/<timestamp>/. Exit status: 0 when every correctness check
# passed (status codes, Retry-After, recovery, graceful exit, identical bytes); 1 when one
# failed; 2 on a usage or setup error. Performance targets are reported (MET / MISSED),
# never turned into a failure: they are benchmarks, not tests.

set -euo pipefail

OHA_VERSION_PIN=1.16.0

usage() {
    cat <<EOF
usage: bash docker/loadtest.sh [options]

  --mode load|compare|all     what to run (default: load)               [LOADTEST_MODE]
  --bin FILE                  server binary (default: target/release/facesynth) [FACESYNTH_BIN]
  --bundle FILE               bundle (default: models/default.facesynth) [FACESYNTH_BUNDLE]
  --port N                    loopback port; compare also uses N+1 (default: 18181) [LOADTEST_PORT]
  --rate N                    phase (a) requests per second (default: 150) [LOADTEST_RATE]
  --conns N                   phase (a) connections (default: 8)        [LOADTEST_CONNS]
  --duration S                phase (a) seconds (default: 60)           [LOADTEST_DURATION]
  --overload-conns N          phase (b) connections (default: 64)       [LOADTEST_OVERLOAD_CONNS]
  --overload-duration S       phase (b) seconds (default: 60)           [LOADTEST_OVERLOAD_DURATION]
  --overload-rate N|auto      phase (b) requests per second: auto = 4 × the capacity measured in (0),
                              0 = unlimited (default: auto)             [LOADTEST_OVERLOAD_RATE]
  --capacity-duration S       phase (0) seconds (default: 10)           [LOADTEST_CAPACITY_DURATION]
  --recovery-timeout S        phase (c) give-up time (default: 30)      [LOADTEST_RECOVERY_TIMEOUT]
  --ready-timeout S           start → ready give-up time (default: 60)  [LOADTEST_READY_TIMEOUT]
  --sample-interval S         RSS sampling period (default: 1)          [LOADTEST_SAMPLE_INTERVAL]
  --probe-interval S          pause between probes in (b) (default: 0.2) [LOADTEST_PROBE_INTERVAL]
  --settle S                  pause between phases (default: 2)         [LOADTEST_SETTLE]
  --seed N                    seed of the request mix (default: 1)      [LOADTEST_SEED]
  --oha-threads N             oha worker threads (default: 1)           [LOADTEST_OHA_THREADS]
  --api-key KEY               send Authorization: Bearer KEY            [LOADTEST_API_KEY]
  --url URL                   test a running server instead of starting one (mode load only;
                              loopback addresses only; no memory figures unless --pid) [LOADTEST_URL]
  --pid PID                   the process behind --url, for memory sampling [LOADTEST_PID]
  --out FILE                  markdown summary (default: docs/loadtest.md) [LOADTEST_OUT]
  --smoke                     5 s phases, 10 s recovery timeout (a quick check of the plumbing)
  --no-build                  fail instead of building a missing binary or bundle
  -h, --help                  this text

Environment for the server (passed through when set): FACESYNTH_WORKERS,
FACESYNTH_MAX_CONCURRENCY, FACESYNTH_REQUEST_TIMEOUT_MS, FACESYNTH_HEADER_READ_TIMEOUT_MS, RUST_LOG;
OHA=path picks oha.
EOF
}

die() {
    echo "loadtest: $*" >&2
    exit 2
}

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"

MODE=${LOADTEST_MODE:-load}
BIN=${FACESYNTH_BIN:-target/release/facesynth}
BUNDLE=${FACESYNTH_BUNDLE:-models/default.facesynth}
PORT=${LOADTEST_PORT:-18181}
RATE=${LOADTEST_RATE:-150}
CONNS=${LOADTEST_CONNS:-8}
DURATION=${LOADTEST_DURATION:-60}
OVER_CONNS=${LOADTEST_OVERLOAD_CONNS:-64}
OVER_DURATION=${LOADTEST_OVERLOAD_DURATION:-60}
OVER_RATE=${LOADTEST_OVERLOAD_RATE:-auto}
CAP_DURATION=${LOADTEST_CAPACITY_DURATION:-10}
RECOVERY_TIMEOUT=${LOADTEST_RECOVERY_TIMEOUT:-30}
READY_TIMEOUT=${LOADTEST_READY_TIMEOUT:-60}
SAMPLE_INTERVAL=${LOADTEST_SAMPLE_INTERVAL:-1}
PROBE_INTERVAL=${LOADTEST_PROBE_INTERVAL:-0.2}
SETTLE=${LOADTEST_SETTLE:-2}
SEED=${LOADTEST_SEED:-1}
OHA_THREADS=${LOADTEST_OHA_THREADS:-1}
API_KEY=${LOADTEST_API_KEY:-}
URL=${LOADTEST_URL:-}
TARGET_PID=${LOADTEST_PID:-}
OUT=${LOADTEST_OUT:-docs/loadtest.md}
BUILD=1
INVOCATION="bash docker/loadtest.sh${*:+ $*}"

need_arg() { [ "$#" -ge 2 ] || die "$1 needs a value (see --help)"; }
while [ "$#" -gt 0 ]; do
    case $1 in
        --mode) need_arg "$@"; MODE=$2; shift 2 ;;
        --bin) need_arg "$@"; BIN=$2; shift 2 ;;
        --bundle) need_arg "$@"; BUNDLE=$2; shift 2 ;;
        --port) need_arg "$@"; PORT=$2; shift 2 ;;
        --rate) need_arg "$@"; RATE=$2; shift 2 ;;
        --conns) need_arg "$@"; CONNS=$2; shift 2 ;;
        --duration) need_arg "$@"; DURATION=$2; shift 2 ;;
        --overload-conns) need_arg "$@"; OVER_CONNS=$2; shift 2 ;;
        --overload-duration) need_arg "$@"; OVER_DURATION=$2; shift 2 ;;
        --overload-rate) need_arg "$@"; OVER_RATE=$2; shift 2 ;;
        --capacity-duration) need_arg "$@"; CAP_DURATION=$2; shift 2 ;;
        --recovery-timeout) need_arg "$@"; RECOVERY_TIMEOUT=$2; shift 2 ;;
        --ready-timeout) need_arg "$@"; READY_TIMEOUT=$2; shift 2 ;;
        --sample-interval) need_arg "$@"; SAMPLE_INTERVAL=$2; shift 2 ;;
        --probe-interval) need_arg "$@"; PROBE_INTERVAL=$2; shift 2 ;;
        --settle) need_arg "$@"; SETTLE=$2; shift 2 ;;
        --seed) need_arg "$@"; SEED=$2; shift 2 ;;
        --oha-threads) need_arg "$@"; OHA_THREADS=$2; shift 2 ;;
        --api-key) need_arg "$@"; API_KEY=$2; shift 2 ;;
        --url) need_arg "$@"; URL=${2%/}; shift 2 ;;
        --pid) need_arg "$@"; TARGET_PID=$2; shift 2 ;;
        --out) need_arg "$@"; OUT=$2; shift 2 ;;
        --smoke) DURATION=5; OVER_DURATION=5; CAP_DURATION=3; RECOVERY_TIMEOUT=10; SETTLE=1; shift ;;
        --no-build) BUILD=0; shift ;;
        -h | --help) usage; exit 0 ;;
        *) usage >&2; die "unknown argument: $1" ;;
    esac
done

is_uint() { [[ $1 =~ ^[0-9]+$ ]]; }
is_num() { [[ $1 =~ ^[0-9]+([.][0-9]+)?$ ]]; }
case $MODE in load | compare | all) ;; *) die "--mode must be load, compare or all, not '$MODE'" ;; esac
for pair in "port:$PORT" "rate:$RATE" "conns:$CONNS" "duration:$DURATION" \
    "overload-conns:$OVER_CONNS" "overload-duration:$OVER_DURATION" "recovery-timeout:$RECOVERY_TIMEOUT" \
    "ready-timeout:$READY_TIMEOUT" "seed:$SEED" "oha-threads:$OHA_THREADS" "capacity-duration:$CAP_DURATION"; do
    is_uint "${pair#*:}" || die "--${pair%%:*} must be a whole number, not '${pair#*:}'"
done
[ "$OVER_RATE" = auto ] || is_uint "$OVER_RATE" || die "--overload-rate must be auto or a whole number, not '$OVER_RATE'"
for pair in "sample-interval:$SAMPLE_INTERVAL" "probe-interval:$PROBE_INTERVAL" "settle:$SETTLE"; do
    is_num "${pair#*:}" || die "--${pair%%:*} must be a number of seconds, not '${pair#*:}'"
done
if [ "$PORT" -lt 1 ] || [ "$PORT" -gt 65534 ]; then die "--port must be in 1..65534"; fi
for pair in "rate:$RATE" "conns:$CONNS" "duration:$DURATION" "overload-conns:$OVER_CONNS" \
    "overload-duration:$OVER_DURATION" "oha-threads:$OHA_THREADS" "capacity-duration:$CAP_DURATION"; do
    [ "${pair#*:}" -ge 1 ] || die "--${pair%%:*} must be at least 1"
done
if [ -n "$URL" ]; then
    [ "$MODE" = load ] || die "--url works with --mode load only (compare starts its own servers)"
    # loopback only: this script must never load anything but this machine
    [[ $URL =~ ^http://(127\.[0-9]+\.[0-9]+\.[0-9]+|localhost|\[::1\])(:[0-9]+)?$ ]] ||
        die "--url must be http://127.x.x.x[:port], http://localhost[:port] or http://[::1][:port], not '$URL'"
fi
if [ -n "$TARGET_PID" ]; then
    if ! is_uint "$TARGET_PID" || [ ! -r "/proc/$TARGET_PID/status" ]; then die "--pid $TARGET_PID: no such process"; fi
    [ -n "$URL" ] || die "--pid goes with --url"
fi
for tool in curl python3 cmp; do
    command -v "$tool" >/dev/null || die "$tool is not on PATH"
done

# ---------------------------------------------------------------------------------------
# small helpers

now_ms() {
    local t=${EPOCHREALTIME//[.,]/}
    echo $((10#$t / 1000))
}

# oha: PATH, then .cache/tools, else cargo install the pinned version there (~6 min, 2 cores)
find_oha() {
    if [ -n "${OHA:-}" ]; then
        [ -x "$OHA" ] || die "OHA=$OHA is not executable"
    elif command -v oha >/dev/null; then
        OHA=$(command -v oha)
    elif [ -x .cache/tools/bin/oha ]; then
        OHA=$ROOT/.cache/tools/bin/oha
    else
        command -v cargo >/dev/null || die "oha is not installed and cargo is not on PATH"
        echo "loadtest: installing oha $OHA_VERSION_PIN into .cache/tools (cargo install, a few minutes)" >&2
        cargo install oha --locked --version "$OHA_VERSION_PIN" --root .cache/tools >&2 ||
            die "cargo install oha failed"
        OHA=$ROOT/.cache/tools/bin/oha
    fi
    OHA_VERSION=$("$OHA" --version | awk '{print $2}')
    # -Z (one body per line) and --output-format json are what this script relies on
    local help
    help=$("$OHA" --help)
    [[ $help == *"-Z <"* && $help == *--output-format* ]] ||
        die "$OHA ($OHA_VERSION) lacks -Z or --output-format: install $OHA_VERSION_PIN (cargo install oha --locked --version $OHA_VERSION_PIN --root .cache/tools)"
}

ensure_binary_and_bundle() {
    if [ ! -x "$BIN" ]; then
        if [ "$BUILD" != 1 ] || [ "$BIN" != target/release/facesynth ]; then
            die "$BIN does not exist: build it with cargo build --release --locked"
        fi
        echo "loadtest: building the release binary (cargo build --release --locked)" >&2
        cargo build --release --locked >&2 || die "cargo build failed"
    fi
    if [ ! -f "$BUNDLE" ]; then
        [ "$BUILD" = 1 ] || die "$BUNDLE does not exist: build it with $BIN build --out $BUNDLE"
        echo "loadtest: building the bundle ($BIN build --out $BUNDLE, 2-3 minutes)" >&2
        mkdir -p "$(dirname "$BUNDLE")"
        "$BIN" build --out "$BUNDLE" >&2 || die "bundle build failed"
    fi
}

WORK=$ROOT/.cache/loadtest/$(date -u +%Y%m%dT%H%M%SZ)-$$
mkdir -p "$WORK"
PY=$WORK/lt.py
BG_PIDS=()
SERVER_PIDS=()

# shellcheck disable=SC2317,SC2329  # invoked by the EXIT trap
cleanup() {
    local pid
    : >"$WORK/stop"
    for pid in "${BG_PIDS[@]}"; do
        kill "$pid" 2>/dev/null || true
    done
    for pid in "${SERVER_PIDS[@]}"; do
        if kill -0 "$pid" 2>/dev/null; then
            kill -TERM "$pid" 2>/dev/null || true
            for _ in $(seq 1 100); do
                kill -0 "$pid" 2>/dev/null || break
                sleep 0.1
            done
            kill -KILL "$pid" 2>/dev/null || true
        fi
    done
    wait 2>/dev/null || true
}
trap cleanup EXIT
trap 'exit 130' INT TERM

AUTH=()
if [ -n "$API_KEY" ]; then
    AUTH=(-H "Authorization: Bearer $API_KEY")
fi

# server NAME PORT: starts `facesynth serve` in the background; sets LAST_PID
start_server() {
    local name=$1 port=$2
    echo "loadtest: starting server $name on 127.0.0.1:$port" >&2
    env -u FACESYNTH_API_KEYS_FILE -u FACESYNTH_ADDR -u FACESYNTH_BUNDLE -u FACESYNTH_CORS_ORIGINS \
        FACESYNTH_LOG=json \
        "$BIN" serve --bundle "$BUNDLE" --addr "127.0.0.1:$port" >"$WORK/server-$name.log" 2>&1 &
    LAST_PID=$!
    SERVER_PIDS+=("$LAST_PID")
    echo "FACESYNTH_LOG=json $BIN serve --bundle $BUNDLE --addr 127.0.0.1:$port" >>"$WORK/commands.txt"
}

# wait_ready BASE PID: polls /readyz every 10 ms; prints ms from the call to the first 200
wait_ready() {
    local base=$1 pid=$2 t0 code
    t0=$(now_ms)
    while :; do
        code=$(curl -s -o /dev/null -w '%{http_code}' --max-time 1 "${AUTH[@]}" "$base/readyz" || true)
        [ "$code" = 200 ] && break
        if [ -n "$pid" ] && ! kill -0 "$pid" 2>/dev/null; then
            echo "--- server log (last 30 lines) ---" >&2
            tail -n 30 "$WORK"/server-*.log >&2 || true
            die "the server (pid $pid) exited before /readyz answered 200"
        fi
        [ $(($(now_ms) - t0)) -le $((READY_TIMEOUT * 1000)) ] || die "$base/readyz not 200 after ${READY_TIMEOUT}s (last: $code)"
        sleep 0.01
    done
    echo $(($(now_ms) - t0))
}

# stop_server PID NAME: SIGTERM, wait, record "NAME rc ms" in shutdown.tsv
stop_server() {
    local pid=$1 name=$2 t0 rc=0
    t0=$(now_ms)
    kill -TERM "$pid" 2>/dev/null || true
    wait "$pid" || rc=$?
    printf '%s\t%s\t%s\n' "$name" "$rc" $(($(now_ms) - t0)) >>"$WORK/shutdown.tsv"
}

# hdr FILE NAME: value of header NAME in the last response of a curl -D dump, or '-'
hdr() {
    local want=${2,,} line key value=- v
    [ -r "$1" ] || { printf -- '-'; return; }
    while IFS= read -r line || [ -n "$line" ]; do
        line=${line%$'\r'}
        case $line in
            HTTP/*) value=- ;;
            *:*)
                key=${line%%:*}
                if [ "${key,,}" = "$want" ]; then
                    v=${line#*:}
                    v=${v#"${v%%[![:space:]]*}"}
                    value=${v:--}
                fi
                ;;
        esac
    done <"$1"
    printf '%s' "$value"
}

set_phase() { printf '%s\n' "$1" >"$WORK/phase.tmp" && mv "$WORK/phase.tmp" "$WORK/phase"; }

# rss_sampler PID: one line per SAMPLE_INTERVAL: ms phase VmRSS RssAnon RssFile RssShmem (kB)
rss_sampler() {
    local pid=$1 k v _ rss anon file shmem
    while [ ! -e "$WORK/stop" ] && [ -r "/proc/$pid/status" ]; do
        rss=0 anon=0 file=0 shmem=0
        while read -r k v _; do
            case $k in
                VmRSS:) rss=$v ;;
                RssAnon:) anon=$v ;;
                RssFile:) file=$v ;;
                RssShmem:) shmem=$v ;;
            esac
        done <"/proc/$pid/status" 2>/dev/null || break
        printf '%s\t%s\t%s\t%s\t%s\t%s\n' "$(now_ms)" "$(<"$WORK/phase")" "$rss" "$anon" "$file" "$shmem" >>"$WORK/rss.tsv"
        sleep "$SAMPLE_INTERVAL"
    done
}

# probe_loop BASE: during overload, one synthesize POST (status, Retry-After, Content-Type)
# and GETs of /healthz and /readyz per round, until $WORK/stop-probes exists
probe_loop() {
    local base=$1 i=0 hdr=$WORK/probe-headers out
    while [ ! -e "$WORK/stop-probes" ] && [ ! -e "$WORK/stop" ]; do
        i=$((i + 1))
        out=$(curl -s -o /dev/null -D "$hdr" -w '%{http_code}\t%{time_total}' --max-time 10 "${AUTH[@]}" \
            -H 'Content-Type: application/json' \
            -d "{\"random\":{\"seed\":$((900000000 + SEED * 100000 + i))}}" "$base/v1/synthesize" || printf '000\t0')
        printf 'synthesize\t%s\t%s\t%s\n' "$out" "$(hdr "$hdr" retry-after)" "$(hdr "$hdr" content-type)" >>"$WORK/probes.tsv"
        for path in /healthz /readyz; do
            out=$(curl -s -o /dev/null -w '%{http_code}\t%{time_total}' --max-time 10 "${AUTH[@]}" "$base$path" || printf '000\t0')
            printf '%s\t%s\t-\t-\n' "$path" "$out" >>"$WORK/probes.tsv"
        done
        sleep "$PROBE_INTERVAL"
    done
}

# post BASE BODY OUTFILE HEADERFILE: prints the status code
post() {
    curl -s -o "$3" -D "$4" -w '%{http_code}' --max-time 30 "${AUTH[@]}" \
        -H 'Content-Type: application/json' -d "$2" "$1/v1/synthesize" || echo 000
}

# ---------------------------------------------------------------------------------------
# the python helper (stdlib only): body generation, /proc parsing, oha JSON, the report

cat >"$PY" <<'PY'
import collections, json, os, random, re, sys

def kb_fields(path, keys):
    out = {}
    try:
        with open(path) as f:
            for line in f:
                k, _, rest = line.partition(':')
                if k in keys:
                    out[k] = int(rest.split()[0])
    except OSError:
        pass
    return out

STATUS_KEYS = ('VmRSS', 'RssAnon', 'RssFile', 'RssShmem')
ROLLUP_KEYS = ('Rss', 'Pss', 'Pss_Anon', 'Pss_File', 'Pss_Shmem', 'Shared_Clean', 'Private_Clean', 'Private_Dirty')
MAP_KEYS = ('Rss', 'Pss', 'Shared_Clean', 'Shared_Dirty', 'Private_Clean', 'Private_Dirty')

def snapshot(pid):
    snap = kb_fields(f'/proc/{pid}/status', STATUS_KEYS)
    snap.update({'rollup_' + k: v for k, v in kb_fields(f'/proc/{pid}/smaps_rollup', ROLLUP_KEYS).items()})
    return snap

def bundle_mapping(pid, bundle):
    """Sum of the smaps fields over the mappings of the bundle file (matched by device+inode)."""
    st = os.stat(bundle)
    want_ino, real = st.st_ino, os.path.realpath(bundle)
    total, found, current = {k: 0 for k in MAP_KEYS}, 0, False
    head = re.compile(r'^[0-9a-f]+-[0-9a-f]+ ')
    with open(f'/proc/{pid}/smaps') as f:
        for line in f:
            if head.match(line):
                parts = line.split(None, 5)
                path = parts[5].strip() if len(parts) > 5 else ''
                current = (len(parts) > 4 and parts[4] == str(want_ino)) or path == real
                found += current
            elif current:
                k, _, rest = line.partition(':')
                if k in total:
                    total[k] += int(rest.split()[0])
    total['mappings'] = found
    return total

def cmd_gen_bodies(path, n, seed, model_json):
    lo, hi = 31.0, 39.0
    try:
        with open(model_json) as f:
            model = json.load(f)
        def find(o):
            if isinstance(o, dict):
                if o.get('id') == 'nose_width':
                    return o
                o = list(o.values())
            if isinstance(o, list):
                for x in o:
                    r = find(x)
                    if r:
                        return r
            return None
        m = find(model)
        if m and isinstance(m.get('p10'), (int, float)) and isinstance(m.get('p90'), (int, float)):
            lo, hi = float(m['p10']), float(m['p90'])
        examples = [e['id'] for e in model.get('examples', []) if isinstance(e, dict) and 'id' in e]
    except (OSError, ValueError, AttributeError):
        examples = []
    rng = random.Random(int(seed))
    kinds = {'average': 0, 'nose_width': 0, 'skin': 0, 'random': 0}
    with open(path, 'w') as f:
        for _ in range(int(n)):
            r = rng.random()
            if r < 0.10:
                body, kind = {}, 'average'
            elif r < 0.35:
                body = {'features': {'nose': {'measurements': {'nose_width': round(rng.uniform(lo, hi), 2)}}}}
                kind = 'nose_width'
            elif r < 0.50:
                dark = round(rng.uniform(0.05, 0.95), 2)
                body = {'features': {f: {'texture': {f'{f}_skin_dark': dark}} for f in ('eyes', 'nose', 'mouth', 'chin')}}
                if examples and rng.random() < 0.5:
                    body['base'] = rng.choice(examples)
                kind = 'skin'
            else:
                body, kind = {'random': {'seed': rng.getrandbits(53)}}, 'random'
            kinds[kind] += 1
            f.write(json.dumps(body, separators=(',', ':')) + '\n')
    print(f"{int(n)} lines: {kinds['average']} average head `{{}}`, {kinds['nose_width']} nose_width drawn from "
          f"[{lo:.2f}, {hi:.2f}] mm (p10-p90 of /v1/model when it lists them), {kinds['skin']} skin colours "
          f"(all four features' skin_dark at one value in [0.05, 0.95], half on an example of {len(examples)}), "
          f"{kinds['random']} random faces with distinct seeds (seed {seed})")

def cmd_capacity(path):
    s = oha_summary(path)
    print(f"{s['codes'].get('200', 0) / s['duration']:.1f}" if s and s['duration'] else '1')

def cmd_snap(pid, label, out):
    rec = {'label': label, **snapshot(pid)}
    with open(out, 'a') as f:
        f.write(json.dumps(rec) + '\n')

def cmd_smaps(pid, label, bundle, out):
    rec = {'label': label, 'pid': int(pid), **snapshot(pid), 'bundle': bundle_mapping(pid, bundle)}
    with open(out, 'a') as f:
        f.write(json.dumps(rec) + '\n')

def cmd_model_info(model_json):
    """bundle id and example ids from GET /v1/model, best effort: 'id<TAB>ex1<TAB>ex2'."""
    try:
        with open(model_json) as f:
            m = json.load(f)
    except (OSError, ValueError):
        print('-\t-\t-'); return
    bid = '-'
    for k in ('bundle', 'bundle_id', 'id'):
        v = m.get(k) if isinstance(m, dict) else None
        if isinstance(v, str):
            bid = v; break
        if isinstance(v, dict) and isinstance(v.get('id'), str):
            bid = v['id']; break
    ex = m.get('examples', []) if isinstance(m, dict) else []
    ids = [e.get('id') for e in ex if isinstance(e, dict) and isinstance(e.get('id'), str)]
    ids += ['-', '-']
    print(f'{bid}\t{ids[0]}\t{ids[1]}')

# ------------------------------------------------------------------------- the report

def mib(kb):
    return '–' if kb is None else f'{kb / 1024:.1f}'

def ms(sec):
    return '–' if sec is None else f'{sec * 1000:.1f}'

def read_lines(path):
    try:
        with open(path) as f:
            return [l.rstrip('\n') for l in f if l.strip()]
    except OSError:
        return []

def read_kv(path):
    out = {}
    for l in read_lines(path):
        k, _, v = l.partition('=')
        out[k] = v
    return out

def oha_summary(path):
    try:
        with open(path) as f:
            j = json.load(f)
    except (OSError, ValueError):
        return None
    s, pct = j.get('summary', {}), j.get('latencyPercentiles', {})
    codes = {str(k): int(v) for k, v in j.get('statusCodeDistribution', {}).items()}
    errors = {str(k): int(v) for k, v in j.get('errorDistribution', {}).items()}
    return {
        'duration': s.get('total'), 'rps': s.get('requestsPerSec'),
        'requests': sum(codes.values()) + sum(errors.values()),
        'codes': codes, 'errors': errors,
        'p50': pct.get('p50'), 'p90': pct.get('p90'), 'p99': pct.get('p99'), 'max': s.get('slowest'),
        'ok_pct': j.get('latencyPercentilesSuccessful') or {},
        'bad_pct': j.get('latencyPercentilesNotSuccessful') or {},
    }

def cmd_report(work):
    meta = read_kv(os.path.join(work, 'meta.env'))
    checks, lines = [], []
    failed = False

    def check(name, ok, value, hard=True):
        nonlocal failed
        if hard:
            verdict = 'PASS' if ok else 'FAIL'
            failed |= not ok
        else:
            verdict = 'MET' if ok else 'MISSED'
        checks.append((name, value, verdict))

    w = lines.append
    w('# facesynth load test')
    w('')
    w(f"Run {meta.get('date')} on {meta.get('cpu')} ({meta.get('cores')} cores, {meta.get('mem')}), "
      f"commit `{meta.get('commit')}`. Server: `{meta.get('bin')}` on `{meta.get('bundle')}` "
      f"({meta.get('bundle_mb')} MB, bundle id `{meta.get('bundle_id')}`), "
      f"{meta.get('server_env') or 'default FACESYNTH_* settings'}. "
      f"Load: oha {meta.get('oha_version')} with {meta.get('oha_threads')} worker thread(s), "
      f"on the same machine as the server (it takes CPU from it).")
    w('')
    w(f"Load average (1, 5, 15 min) at the start: {meta.get('loadavg_start', '?')}; at the end: "
      f"{meta.get('loadavg_end', '?')} (the end includes this run's own load: server and oha).")
    w('')
    w(f"Command: `{meta.get('invocation')}`")
    w('')
    mode = meta.get('mode', 'load')

    if mode in ('load', 'all'):
        c0 = oha_summary(os.path.join(work, 'phase-0.json'))
        a = oha_summary(os.path.join(work, 'phase-a.json'))
        b = oha_summary(os.path.join(work, 'phase-b.json'))
        mix = meta.get('mix', '')
        w('## Load (mode load)')
        w('')
        w(f'Request mix (oha `-Z`, one line picked at random per request): {mix}.')
        w('')
        if meta.get('start_ready_ms'):
            own = meta.get('server_ready_ms')
            w(f"Start to ready (spawn → first 200 from /readyz, polled every 10 ms): **{meta['start_ready_ms']} ms**"
              + (f" (the server's own log: ready {own} ms after start)." if own else '.'))
            w('')
        w('| phase | connections | rate | duration | requests | req/s | 200/s | 200 | 503 | other status | errors | p50 ms | p90 ms | p99 ms | max ms |')
        w('|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|')
        rate_b = 'unlimited' if meta.get('over_rate', '0') == '0' else meta['over_rate'] + '/s'
        if meta.get('over_rate_rule'):
            rate_b += f" ({meta['over_rate_rule']})"
        for name, s, conns, rate in (('(0) capacity', c0, meta.get('conns'), 'closed loop'),
                                     ('(a) target rate', a, meta.get('conns'), meta.get('rate') + '/s'),
                                     ('(b) overload', b, meta.get('over_conns'), rate_b)):
            if s is None and name.startswith('(0)'):
                continue
            if not s:
                w(f'| {name} | {conns} | {rate} | – | (no oha output) | | | | | | | | | | |')
                continue
            other = sum(v for k, v in s['codes'].items() if k not in ('200', '503'))
            w(f"| {name} | {conns} | {rate} | {s['duration']:.1f} s | {s['requests']} | {s['rps']:.1f} | "
              f"{s['codes'].get('200', 0) / s['duration']:.1f} | {s['codes'].get('200', 0)} | {s['codes'].get('503', 0)} | {other} | {sum(s['errors'].values())} | "
              f"{ms(s['p50'])} | {ms(s['p90'])} | {ms(s['p99'])} | {ms(s['max'])} |")
        w('')
        w("200/s is the goodput. (0) measures the capacity C: every connection sends its next request as soon as "
          "the answer arrives. (b) offers 4 × C (unless --overload-rate says otherwise); oha ignores Retry-After, "
          "so the 503s are answered as fast as the server can refuse them and take some CPU from synthesis "
          "(oha runs on the same cores).")
        w('')
        if b and (b['ok_pct'] or b['bad_pct']):
            w(f"(b) latency by outcome: 2xx p50 {ms(b['ok_pct'].get('p50'))} ms, p99 {ms(b['ok_pct'].get('p99'))} ms; "
              f"non-2xx (503) p50 {ms(b['bad_pct'].get('p50'))} ms, p99 {ms(b['bad_pct'].get('p99'))} ms.")
            w('')
        for name, s in (('(a)', a), ('(b)', b)):
            if s and s['errors']:
                w(f"{name} errors: " + '; '.join(f'{k}: {v}' for k, v in s['errors'].items()))
                w('')

        # checks of (a)
        if a:
            codes_a = ', '.join(f'{k}: {v}' for k, v in sorted(a['codes'].items()))
            check('(a) only 200 and 503, no connection errors or timeouts',
                  set(a['codes']) <= {'200', '503'} and not a['errors'],
                  codes_a + (f"; errors {sum(a['errors'].values())}" if a['errors'] else ''))
            check(f'(a) no 503 at the target rate ({meta.get("rate")} req/s over {meta.get("conns")} connections)',
                  not a['codes'].get('503'), codes_a, hard=False)
            rate = float(meta.get('rate', 0))
            check(f'(a) throughput ≥ {meta.get("rate")} req/s (design §6: ≥ 150 with 8 clients)',
                  a['rps'] >= 0.97 * rate, f"{a['rps']:.1f} req/s", hard=False)
            check('(a) p99 ≤ 100 ms (design §6)', a['p99'] is not None and a['p99'] <= 0.100, f"{ms(a['p99'])} ms", hard=False)
            check('(a) p50 ≤ 15 ms (design §6 sets this for one client; here under load)',
                  a['p50'] is not None and a['p50'] <= 0.015, f"{ms(a['p50'])} ms", hard=False)
        else:
            check('(a) ran', False, 'no oha output')
        if meta.get('start_ready_ms'):
            check('start to ready ≤ 200 ms (design §6, warm page cache)', int(meta['start_ready_ms']) <= 200,
                  f"{meta['start_ready_ms']} ms", hard=False)
        # checks of (b)
        if b:
            check('(b) only 200 and 503', set(b['codes']) <= {'200', '503'},
                  ', '.join(f'{k}: {v}' for k, v in sorted(b['codes'].items())))
            check('(b) no connection errors or timeouts', not b['errors'], f"{sum(b['errors'].values())} errors")
            check('(b) some requests succeed under overload', b['codes'].get('200', 0) > 0, f"{b['codes'].get('200', 0)} × 200")
        else:
            check('(b) ran', False, 'no oha output')
        probes = [l.split('\t') for l in read_lines(os.path.join(work, 'probes.tsv'))]
        syn = [p for p in probes if p[0] == 'synthesize']
        s503 = [p for p in syn if p[1] == '503']
        with_ra = [p for p in s503 if p[3] != '-']
        valid_ra = [p for p in with_ra if re.fullmatch(r'\d+', p[3]) or re.search(r'GMT$', p[3])]
        problem = [p for p in s503 if p[4].startswith('application/problem+json')]
        if s503:
            check('(b) every 503 seen by the probe has Retry-After (delta-seconds or HTTP-date)',
                  len(valid_ra) == len(s503),
                  f"{len(valid_ra)}/{len(s503)}; values: {', '.join(sorted(set(p[3] for p in with_ra))) or 'none'}")
            check('(b) 503 bodies are application/problem+json', len(problem) == len(s503), f'{len(problem)}/{len(s503)}')
        else:
            seen = collections.Counter(p[1] for p in syn)
            bad = bool(b and b['codes'].get('503'))
            checks.append(('(b) Retry-After on 503: the probe saw no 503 (' + ', '.join(f'{c}: {n}' for c, n in sorted(seen.items()))
                           + ('; oha did' if bad else '; nor did oha: no load shedding at this load') + ')',
                           f'{len(syn)} probes', 'FAIL' if bad else 'UNVERIFIED'))
            failed |= bad
        for path in ('/healthz', '/readyz'):
            ps = [p for p in probes if p[0] == path]
            ok = [p for p in ps if p[1] == '200']
            worst = max((float(p[2]) for p in ps), default=0.0)
            check(f'(b) {path} answers 200 during overload (probes must not be shed)', ps and len(ok) == len(ps),
                  f'{len(ok)}/{len(ps)}, slowest {worst * 1000:.0f} ms')
        rec = read_kv(os.path.join(work, 'recovery.env'))
        for key, label in (('readyz_ms', '/readyz'), ('synth_ms', 'POST /v1/synthesize')):
            v = rec.get(key, '')
            check(f'(c) {label} answers 200 within 1 s after the overload stops', v.isdigit() and int(v) <= 1000,
                  f'first 200 after {v} ms' if v.isdigit() else f'no 200 within {meta.get("recovery_timeout")} s')

        samples = [l.split('\t') for l in read_lines(os.path.join(work, 'rss.tsv'))]
        points = [json.loads(l) for l in read_lines(os.path.join(work, 'mem-points.jsonl'))]
        if samples or points:
            w('## Memory of the server process (MiB)')
            w('')
            w('VmRSS = RssAnon (heap, stacks) + RssFile (file-backed: the memory-mapped bundle, the binary) + RssShmem. '
              'Pss divides each shared page by the number of processes mapping it.')
            w('')
            w('| when | VmRSS | RssAnon | RssFile | RssShmem | Pss | Pss_Anon | Pss_File |')
            w('|---|---|---|---|---|---|---|---|')
            for p in points:
                w(f"| {p['label']} | {mib(p.get('VmRSS'))} | {mib(p.get('RssAnon'))} | {mib(p.get('RssFile'))} | "
                  f"{mib(p.get('RssShmem'))} | {mib(p.get('rollup_Pss'))} | {mib(p.get('rollup_Pss_Anon'))} | {mib(p.get('rollup_Pss_File'))} |")
            for phase, label in (('0', 'max during (0)'), ('a', 'max during (a)'), ('b', 'max during (b)'), ('c', 'max during (c)')):
                ss = [s for s in samples if s[1] == phase]
                if ss:
                    mx = lambda i: max(int(s[i]) for s in ss)
                    w(f'| {label} ({len(ss)} samples) | {mib(mx(2))} | {mib(mx(3))} | {mib(mx(4))} | {mib(mx(5))} | | | |')
            w('')
            if points:
                first, last = points[0], points[-1]
                if first.get('RssAnon') is not None and last.get('RssAnon') is not None:
                    grow = (last['RssAnon'] - first['RssAnon']) / 1024
                    w(f'RssAnon from the first to the last snapshot: {grow:+.1f} MiB.')
                    w('')
                after_a = next((p for p in points if p['label'] == 'after (a)'), None)
                if after_a and after_a.get('RssAnon') is not None and last.get('RssAnon') is not None:
                    grow = (last['RssAnon'] - after_a['RssAnon']) / 1024
                    check('no per-request growth: RssAnon after (a) → after recovery ≤ +16 MiB '
                          f"({b['codes'].get('200', 0) if b else 0} more syntheses in (b))",
                          grow <= 16, f'{grow:+.1f} MiB', hard=False)
            if samples:
                peak = max(int(s[3]) for s in samples) / 1024
                check('resident memory beyond the mapped bundle (max RssAnon over all samples) ≤ 150 MiB (design §6)',
                      peak <= 150, f'{peak:.1f} MiB', hard=False)

    if mode in ('compare', 'all'):
        w('## Two processes on one bundle (mode compare)')
        w('')
        rows = [l.split('\t') for l in read_lines(os.path.join(work, 'compare.tsv'))]
        w('| request | status A / A again / B | bytes | same bytes A, A again | same bytes A, B | same ETag A, B |')
        w('|---|---|---|---|---|---|')
        all_same = bool(rows)
        for r in rows:
            name, st, size, aa, ab, etag = r[:6]
            all_same &= (aa == 'yes' and ab == 'yes' and st == '200/200/200')
            w(f'| `{name}` | {st} | {size} | {aa} | {ab} | {etag} |')
        w('')
        check('same request → byte-identical .glb, within a process and across two processes', all_same,
              f"{sum(1 for r in rows if r[3] == 'yes' and r[4] == 'yes')}/{len(rows)} requests")
        mem = [json.loads(l) for l in read_lines(os.path.join(work, 'compare-mem.jsonl'))]
        if mem:
            w('| process | VmRSS | RssAnon | RssFile | Pss | Pss_File | bundle: Rss | bundle: Pss | bundle: Shared | bundle: Private |')
            w('|---|---|---|---|---|---|---|---|---|---|')
            for m in mem:
                bm = m['bundle']
                w(f"| {m['label']} (pid {m['pid']}) | {mib(m.get('VmRSS'))} | {mib(m.get('RssAnon'))} | {mib(m.get('RssFile'))} | "
                  f"{mib(m.get('rollup_Pss'))} | {mib(m.get('rollup_Pss_File'))} | {mib(bm['Rss'])} | {mib(bm['Pss'])} | "
                  f"{mib(bm['Shared_Clean'] + bm['Shared_Dirty'])} | {mib(bm['Private_Clean'] + bm['Private_Dirty'])} |")
            w('')
            w('Shared / Private: pages mapped by more than one process / by this one only (clean or dirty: a bundle '
              'written moments ago still has dirty page-cache pages until writeback).')
            w('')
            if len(mem) >= 2 and mem[0]['bundle']['Rss'] and mem[1]['bundle']['Rss']:
                pss_sum = mem[0]['bundle']['Pss'] + mem[1]['bundle']['Pss']
                rss_max = max(mem[0]['bundle']['Rss'], mem[1]['bundle']['Rss'])
                rss_sum = mem[0]['bundle']['Rss'] + mem[1]['bundle']['Rss']
                w(f"The bundle mapping: {mib(rss_sum)} MiB of RSS over the two processes, {mib(pss_sum)} MiB of PSS "
                  f"(one copy in the page cache would be {mib(rss_max)} MiB).")
                w('')
                check('the bundle\'s pages are shared (Σ PSS ≤ 0.6 × Σ RSS of the mapping)', pss_sum <= 0.6 * rss_sum,
                      f'Σ PSS / Σ RSS = {pss_sum / rss_sum:.2f}')
            else:
                check('the bundle is mapped by both processes', False,
                      'no mapping of the bundle found in /proc/PID/smaps (read into memory instead of mapped?)')

    for l in read_lines(os.path.join(work, 'shutdown.tsv')):
        name, rc, t = l.split('\t')
        check(f'SIGTERM → exit 0 ({name})', rc == '0', f'exit {rc} after {t} ms')

    w('## Checks')
    w('')
    w('| check | value | verdict |')
    w('|---|---|---|')
    for name, value, verdict in checks:
        w(f'| {name} | {value} | {verdict} |')
    w('')
    w('FAIL = a correctness check failed; MET / MISSED = a performance target of design §6 (reported, not enforced); '
      'UNVERIFIED = nothing to check against.')
    w('')
    cmds = read_lines(os.path.join(work, 'commands.txt'))
    if cmds:
        w('## Commands')
        w('')
        w('```')
        lines.extend(cmds)
        w('```')
        w('')
    w(f"Raw data: `{meta.get('work')}` (oha JSON, samples, probes, server logs).")
    print('\n'.join(lines))
    sys.exit(1 if failed else 0)

CMDS = {'gen-bodies': cmd_gen_bodies, 'snap': cmd_snap, 'smaps': cmd_smaps, 'capacity': cmd_capacity,
        'model-info': cmd_model_info, 'report': cmd_report}
if __name__ == '__main__':
    CMDS[sys.argv[1]](*sys.argv[2:])
PY

# ---------------------------------------------------------------------------------------
# meta data for the report

find_oha
if [ -z "$URL" ]; then
    ensure_binary_and_bundle
fi
meta() { printf '%s=%s\n' "$1" "$2" >>"$WORK/meta.env"; }
: >"$WORK/meta.env"
meta date "$(date -u +%Y-%m-%dT%H:%MZ)"
meta cpu "$(awk -F': ' '/^model name/ {print $2; exit}' /proc/cpuinfo 2>/dev/null || echo unknown)"
meta cores "$(nproc)"
meta mem "$(awk '/^MemTotal/ {printf "%.0f GiB", $2 / 1048576}' /proc/meminfo)"
meta loadavg_start "$(cut -d' ' -f1-3 /proc/loadavg)"
meta commit "$(git rev-parse --short HEAD 2>/dev/null || echo none)$(git diff --quiet HEAD 2>/dev/null || echo ' + local changes')"
meta bin "${URL:-$BIN}"
if [ -n "$URL" ]; then meta bundle "(the server's)"; else meta bundle "$BUNDLE"; fi
bundle_mb='?'
if [ -z "$URL" ] && [ -f "$BUNDLE" ]; then
    bundle_mb=$(awk -v b="$(stat -L -c %s "$BUNDLE")" 'BEGIN {printf "%.1f", b / 1e6}')
fi
meta bundle_mb "$bundle_mb"
server_env=
for v in FACESYNTH_WORKERS FACESYNTH_MAX_CONCURRENCY FACESYNTH_REQUEST_TIMEOUT_MS FACESYNTH_HEADER_READ_TIMEOUT_MS RUST_LOG; do
    if [ -n "${!v:-}" ]; then server_env+="${server_env:+, }$v=${!v}"; fi
done
meta server_env "$server_env"
meta oha_version "$OHA_VERSION"
meta oha_threads "$OHA_THREADS"
meta invocation "$INVOCATION"
meta mode "$MODE"
meta rate "$RATE"
meta conns "$CONNS"
meta over_conns "$OVER_CONNS"
meta over_rate "$OVER_RATE"
meta recovery_timeout "$RECOVERY_TIMEOUT"
meta work "${WORK#"$ROOT"/}"
set_phase before

# ---------------------------------------------------------------------------------------
run_load() {
    local base pid="" t0 code ready_ms="" synth_ms="" n_lines sampler_pid probe_pid
    if [ -n "$URL" ]; then
        base=$URL
        pid=$TARGET_PID
        wait_ready "$base" "" >/dev/null
    else
        base=http://127.0.0.1:$PORT
        curl -s -o /dev/null --max-time 1 "$base/healthz" &&
            die "something already listens on 127.0.0.1:$PORT: pick another --port"
        # Design §6's start-to-ready target is for a warm page cache, as a restart on a
        # node that has run the service finds it; right after a build the new binary's
        # pages are not there yet (a first start then takes 0.5 s). Read both files once.
        cat "$BIN" "$BUNDLE" >/dev/null
        start_server main "$PORT"
        pid=$LAST_PID
        ready_ms=$(wait_ready "$base" "$pid") || exit 2
        meta start_ready_ms "$ready_ms"
        ready_ms=""
        # best effort: the server's own figure, a JSON log field ms_since_start
        sleep 0.2
        meta server_ready_ms "$(grep -o '"ms_since_start":[0-9.]*' "$WORK/server-main.log" | head -1 | cut -d: -f2)"
    fi
    curl -s --max-time 10 "${AUTH[@]}" -o "$WORK/model.json" "$base/v1/model" || true
    IFS=$'\t' read -r bundle_id _ _ < <(python3 "$PY" model-info "$WORK/model.json")
    meta bundle_id "$bundle_id"

    # one body per line; enough lines that random picks rarely repeat
    n_lines=$((RATE * DURATION > 20000 ? RATE * DURATION : 20000))
    meta mix "$(python3 "$PY" gen-bodies "$WORK/bodies.jsonl" "$n_lines" "$SEED" "$WORK/model.json")"

    # every kind of body must work before any load is sent
    local kind body
    for kind in average nose skin skin_example random; do
        case $kind in
            average) body='{}' ;;
            nose) body=$(grep -m1 nose_width "$WORK/bodies.jsonl") ;;
            skin) body=$(grep skin_dark "$WORK/bodies.jsonl" | grep -m1 -v '"base"') ;;
            skin_example) body=$(grep skin_dark "$WORK/bodies.jsonl" | grep -m1 '"base"') ;;
            random) body=$(grep -m1 '"random"' "$WORK/bodies.jsonl") ;;
        esac
        # (a model without examples has no skin colours on an example in its mix)
        [ -n "$body" ] || continue
        code=$(post "$base" "$body" "$WORK/check-$kind.glb" "$WORK/check-$kind.headers")
        if [ "$code" != 200 ] || [ "$(head -c 4 "$WORK/check-$kind.glb")" != glTF ]; then
            head -c 600 "$WORK/check-$kind.glb" >&2 || true
            echo >&2
            die "POST /v1/synthesize $body → $code (expected 200 and a glTF binary); see $WORK"
        fi
    done

    if [ -n "$pid" ]; then
        python3 "$PY" snap "$pid" "ready, before load" "$WORK/mem-points.jsonl"
        rss_sampler "$pid" &
        sampler_pid=$!
        BG_PIDS+=("$sampler_pid")
    fi

    local oha_common=(--no-tui -w -t 30s --worker-threads "$OHA_THREADS" --output-format json
        -m POST -T application/json -Z "$WORK/bodies.jsonl" "${AUTH[@]}")
    # (0) capacity: closed loop, no rate limit; its goodput sizes the overload of (b)
    set_phase 0
    echo "loadtest: (0) ${CAP_DURATION}s closed loop over $CONNS connections (capacity)" >&2
    local cmd_0=("$OHA" -z "${CAP_DURATION}s" -c "$CONNS" "${oha_common[@]}" -o "$WORK/phase-0.json" "$base/v1/synthesize")
    echo "${cmd_0[*]}" | sed "s|$WORK/|\$WORK/|g; s|$ROOT/||g" >>"$WORK/commands.txt"
    "${cmd_0[@]}" || die "oha failed in phase (0)"
    local capacity
    capacity=$(python3 "$PY" capacity "$WORK/phase-0.json")
    meta capacity "$capacity"
    if [ "$OVER_RATE" = auto ]; then
        OVER_RATE=$(awk -v c="$capacity" 'BEGIN {r = int(4 * c + 0.5); print (r < 1 ? 1 : r)}')
        meta over_rate "$OVER_RATE"
        meta over_rate_rule "4 × capacity"
    fi
    set_phase idle
    sleep "$SETTLE"
    # (a) target rate
    set_phase a
    echo "loadtest: (a) ${DURATION}s at $RATE req/s over $CONNS connections" >&2
    local cmd_a=("$OHA" -z "${DURATION}s" -q "$RATE" --latency-correction -c "$CONNS" "${oha_common[@]}"
        -o "$WORK/phase-a.json" "$base/v1/synthesize")
    echo "${cmd_a[*]}" | sed "s|$WORK/|\$WORK/|g; s|$ROOT/||g" >>"$WORK/commands.txt"
    "${cmd_a[@]}" || die "oha failed in phase (a)"
    set_phase idle
    [ -z "$pid" ] || python3 "$PY" snap "$pid" "after (a)" "$WORK/mem-points.jsonl"
    sleep "$SETTLE"

    # (b) overload, with the header probe alongside
    set_phase b
    echo "loadtest: (b) ${OVER_DURATION}s over $OVER_CONNS connections, rate $([ "$OVER_RATE" = 0 ] && echo unlimited || echo "$OVER_RATE req/s")" >&2
    rm -f "$WORK/stop-probes"
    probe_loop "$base" &
    probe_pid=$!
    BG_PIDS+=("$probe_pid")
    local rate_b=()
    if [ "$OVER_RATE" -gt 0 ]; then rate_b=(-q "$OVER_RATE"); fi
    local cmd_b=("$OHA" -z "${OVER_DURATION}s" "${rate_b[@]}" -c "$OVER_CONNS" --stats-success-breakdown "${oha_common[@]}"
        -o "$WORK/phase-b.json" "$base/v1/synthesize")
    echo "${cmd_b[*]}" | sed "s|$WORK/|\$WORK/|g; s|$ROOT/||g" >>"$WORK/commands.txt"
    "${cmd_b[@]}" || die "oha failed in phase (b)"
    : >"$WORK/stop-probes"
    wait "$probe_pid" 2>/dev/null || true

    # (c) recovery: time to the first 200 of /readyz and of a synthesize request
    set_phase c
    echo "loadtest: (c) recovery" >&2
    t0=$(now_ms)
    local i=0
    while [ -z "$ready_ms" ] || [ -z "$synth_ms" ]; do
        if [ -z "$ready_ms" ]; then
            code=$(curl -s -o /dev/null -w '%{http_code}' --max-time 2 "${AUTH[@]}" "$base/readyz" || true)
            [ "$code" = 200 ] && ready_ms=$(($(now_ms) - t0))
        fi
        if [ -z "$synth_ms" ]; then
            i=$((i + 1))
            code=$(post "$base" "{\"random\":{\"seed\":$((800000000 + SEED * 100000 + i))}}" /dev/null /dev/null)
            [ "$code" = 200 ] && synth_ms=$(($(now_ms) - t0))
        fi
        [ $(($(now_ms) - t0)) -le $((RECOVERY_TIMEOUT * 1000)) ] || break
        if [ -z "$ready_ms" ] || [ -z "$synth_ms" ]; then sleep 0.05; fi
    done
    printf 'readyz_ms=%s\nsynth_ms=%s\n' "$ready_ms" "$synth_ms" >"$WORK/recovery.env"
    sleep "$SETTLE"
    set_phase after
    if [ -n "$pid" ]; then
        python3 "$PY" snap "$pid" "after recovery" "$WORK/mem-points.jsonl"
        curl -s --max-time 5 -o "$WORK/metrics.txt" "$base/metrics" || true
        kill "$sampler_pid" 2>/dev/null || true
    fi
    if [ -z "$URL" ]; then
        stop_server "$pid" main
    fi
}

run_compare() {
    local a_base=http://127.0.0.1:$PORT b_base=http://127.0.0.1:$((PORT + 1)) pid_a pid_b ex1 ex2 name body
    for base in "$a_base" "$b_base"; do
        curl -s -o /dev/null --max-time 1 "$base/healthz" && die "something already listens at $base: pick another --port"
    done
    start_server A "$PORT"
    pid_a=$LAST_PID
    start_server B "$((PORT + 1))"
    pid_b=$LAST_PID
    wait_ready "$a_base" "$pid_a" >/dev/null
    wait_ready "$b_base" "$pid_b" >/dev/null
    curl -s --max-time 10 "${AUTH[@]}" -o "$WORK/model.json" "$a_base/v1/model" || true
    IFS=$'\t' read -r bundle_id ex1 ex2 < <(python3 "$PY" model-info "$WORK/model.json")
    grep -q '^bundle_id=' "$WORK/meta.env" || meta bundle_id "$bundle_id"

    local names=(average nose_width_36 nose_width_33.25 random_42 random_7_eyes_chin random_123456789 level1_jpeg caricature)
    local bodies=('{}'
        '{"features":{"nose":{"measurements":{"nose_width":36.0}}}}'
        '{"features":{"nose":{"measurements":{"nose_width":33.25}}}}'
        '{"random":{"seed":42}}'
        '{"random":{"seed":7,"features":["eyes","chin"]}}'
        '{"random":{"seed":123456789}}'
        '{"random":{"seed":5},"output":{"level":1,"texture":{"format":"jpeg","quality":80}}}'
        '{"features":{"mouth":{"caricature":1.5}}}')
    if [ "$ex1" != - ]; then
        names+=("base_$ex1")
        bodies+=("{\"base\":\"$ex1\"}")
    fi
    local i sa sa2 sb same_aa same_ab etag_a etag_b d=$WORK/compare
    mkdir -p "$d"
    for i in "${!names[@]}"; do
        name=${names[$i]} body=${bodies[$i]}
        sa=$(post "$a_base" "$body" "$d/$name.A.glb" "$d/$name.A.h")
        sa2=$(post "$a_base" "$body" "$d/$name.A2.glb" "$d/$name.A2.h")
        sb=$(post "$b_base" "$body" "$d/$name.B.glb" "$d/$name.B.h")
        same_aa=no same_ab=no
        cmp -s "$d/$name.A.glb" "$d/$name.A2.glb" && same_aa=yes
        cmp -s "$d/$name.A.glb" "$d/$name.B.glb" && same_ab=yes
        etag_a=$(hdr "$d/$name.A.h" etag)
        etag_b=$(hdr "$d/$name.B.h" etag)
        printf '%s\t%s\t%s\t%s\t%s\t%s\n' "$body" "$sa/$sa2/$sb" "$(stat -c %s "$d/$name.A.glb")" "$same_aa" "$same_ab" \
            "$([ "$etag_a" != - ] && [ "$etag_a" = "$etag_b" ] && echo yes || echo "no ($etag_a / $etag_b)")" >>"$WORK/compare.tsv"
    done
    # transfer between two examples, when the model lists them (best effort, reported like the rest)
    if [ "$ex1" != - ] && [ "$ex2" != - ]; then
        body="{\"source\":{\"base\":\"$ex1\"},\"features\":[{\"feature\":\"nose\",\"from\":{\"example\":\"$ex2\"},\"mode\":\"exact\"}]}"
        for who in A A2 B; do
            local b=$a_base
            [ "$who" = B ] && b=$b_base
            curl -s -o "$d/transfer.$who.glb" -D "$d/transfer.$who.h" -w '%{http_code}' --max-time 30 "${AUTH[@]}" \
                -H 'Content-Type: application/json' -d "$body" "$b/v1/transfer" >"$d/transfer.$who.status" || echo 000 >"$d/transfer.$who.status"
        done
        same_aa=no same_ab=no
        cmp -s "$d/transfer.A.glb" "$d/transfer.A2.glb" && same_aa=yes
        cmp -s "$d/transfer.A.glb" "$d/transfer.B.glb" && same_ab=yes
        etag_a=$(hdr "$d/transfer.A.h" etag)
        etag_b=$(hdr "$d/transfer.B.h" etag)
        printf '%s\t%s\t%s\t%s\t%s\t%s\n' "/v1/transfer $body" \
            "$(cat "$d/transfer.A.status")/$(cat "$d/transfer.A2.status")/$(cat "$d/transfer.B.status")" \
            "$(stat -c %s "$d/transfer.A.glb")" "$same_aa" "$same_ab" \
            "$([ "$etag_a" != - ] && [ "$etag_a" = "$etag_b" ] && echo yes || echo "no ($etag_a / $etag_b)")" >>"$WORK/compare.tsv"
    fi
    python3 "$PY" smaps "$pid_a" A "$BUNDLE" "$WORK/compare-mem.jsonl"
    python3 "$PY" smaps "$pid_b" B "$BUNDLE" "$WORK/compare-mem.jsonl"
    stop_server "$pid_a" A
    stop_server "$pid_b" B
}

case $MODE in
    load) run_load ;;
    compare) run_compare ;;
    all) run_load && run_compare ;;
esac

meta loadavg_end "$(cut -d' ' -f1-3 /proc/loadavg)"
rc=0
python3 "$PY" report "$WORK" >"$WORK/report.md" || rc=$?
[ "$rc" -le 1 ] || die "the report could not be written (python exit $rc); raw data in $WORK"
mkdir -p "$(dirname "$OUT")"
cp "$WORK/report.md" "$OUT"
cat "$WORK/report.md"
echo "loadtest: summary written to $OUT; raw data in ${WORK#"$ROOT"/}" >&2
exit "$rc"
