#!/usr/bin/env bash
# shellcheck disable=SC2317 # functions called indirectly (stages, traps)
# The web page's end-to-end test against the real service (issue 6), as CI runs it.
#
#   bash web/ci.sh [BUNDLE]        # from the repository root, after `cargo build --release`
#
# 1. Without BUNDLE it builds a small one (24 subjects, seed 5) into a temp dir.
# 2. It installs Debian's chromium when /usr/bin/chromium is missing (apt-get, with sudo
#    when not root).
# 3. It runs `npm ci` in web/ and tools/gltf-validator/, each only when node_modules is
#    missing or older than the lock, and then `npm run build` in web/. The web/ part holds
#    the same build lock as `facesynth serve`'s own build of the page (src/http/web.rs).
#    Then the page's unit tests (`npm test`, node --test).
# 4. It starts `target/release/facesynth serve --bundle BUNDLE --addr 127.0.0.1:0`, reads
#    the port from the "listening on" line, waits for /readyz, runs web/e2e/e2e.mjs
#    (screenshot: docs/ui.png), and stops the server with SIGTERM, which must exit 0.
# It exits with the e2e test's status (1 when the unit tests failed or the server did not
# stop cleanly), and its last line is the summary. The server is killed on any exit, and
# every wait has a time limit.
set -euo pipefail

# The bundle argument is relative to the caller's directory.
bundle_arg=${1:-}
if [[ -n $bundle_arg && $bundle_arg != /* ]]; then bundle_arg="$PWD/$bundle_arg"; fi
cd "$(dirname "${BASH_SOURCE[0]}")/.."

target=${CARGO_TARGET_DIR:-target}
exe="$target/release/facesynth"
chromium=${CHROMIUM:-/usr/bin/chromium}
ready_timeout=${WEB_CI_READY_TIMEOUT:-120} # s: listening, then /readyz
e2e_timeout=${WEB_CI_E2E_TIMEOUT:-900}     # s: the whole e2e run
stop_timeout=30                            # s: SIGTERM to exit (the service's own grace is 15 s)
lock_timeout=900                           # s: another process's build of web/

say() { printf 'web/ci.sh: %s\n' "$*"; }
die() {
  say "error: $*" >&2
  exit 1
}

tmp=$(mktemp -d "${TMPDIR:-/tmp}/facesynth-web-ci.XXXXXX")
server_pid=
e2e_pid=
tail_pid=
lock_held=
cleanup() {
  local status=$?
  # timeout passes the signal on to node, and playwright closes chromium on SIGTERM.
  if [[ -n $e2e_pid ]]; then kill -TERM "$e2e_pid" 2>/dev/null || true; fi
  if [[ -n $tail_pid ]]; then kill -TERM "$tail_pid" 2>/dev/null || true; fi
  if [[ -n $server_pid ]] && kill -0 "$server_pid" 2>/dev/null; then
    kill -TERM "$server_pid" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$server_pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
  fi
  if [[ -n $lock_held ]]; then rm -rf "$lock_held"; fi
  rm -rf "$tmp"
  exit "$status"
}
trap cleanup EXIT
trap 'say "interrupted (SIGINT)"; exit 130' INT
trap 'say "interrupted (SIGTERM)"; exit 143' TERM

# ------------------------------------------------------------------ the build lock
# Same path and format as src/http/web.rs (BuildLock): a directory in the temp dir named
# after the SHA-256 of web/'s canonical path. Its `pids` file lists the processes of the
# build, and the lock is stale when none of them is alive.
lock_path() {
  local hex
  hex=$(printf '%s' "$(cd "$1" && pwd -P)" | sha256sum | cut -c1-16)
  printf '%s/facesynth-web-build-%s.lock' "${TMPDIR:-/tmp}" "$hex"
}
pid_alive() {
  if [[ -r /proc/self/stat ]]; then
    local stat
    stat=$(cat "/proc/$1/stat" 2>/dev/null) || return 1
    stat=${stat##*) }
    [[ ${stat%% *} != Z && ${stat%% *} != X ]]
  else
    kill -0 "$1" 2>/dev/null
  fi
}
lock_stale() {
  local pid any=0
  if [[ ! -s $1/pids ]]; then
    # just created (the owner writes its pid next), or its owner died before that
    [[ -n $(find "$1" -maxdepth 0 -mmin +0.17 2>/dev/null) ]]
    return
  fi
  while read -r pid; do
    [[ $pid =~ ^[0-9]+$ ]] && pid_alive "$pid" && any=1
  done <"$1/pids"
  ((any == 0))
}
take_lock() {
  local lock deadline=$((SECONDS + lock_timeout)) told=
  lock=$(lock_path "$1")
  until mkdir "$lock" 2>/dev/null; do
    if lock_stale "$lock"; then
      say "removing the stale build lock $lock"
      rm -rf "$lock"
      continue
    fi
    ((SECONDS < deadline)) || die "another process has been building $1 for over ${lock_timeout} s (lock $lock)"
    [[ -n $told ]] || say "another process is building $1 (lock $lock); waiting for it"
    told=1
    sleep 1
  done
  echo $$ >"$lock/pids"
  lock_held=$lock
}
release_lock() {
  if [[ -n $lock_held ]]; then rm -rf "$lock_held"; fi
  lock_held=
}

# ------------------------------------------------------------------ steps
ensure_chromium() {
  if [[ -x $chromium ]]; then return; fi
  [[ $chromium == /usr/bin/chromium ]] || die "no Chromium at $chromium (CHROMIUM)"
  command -v apt-get >/dev/null || die "no /usr/bin/chromium, and no apt-get to install it"
  local sudo=()
  if ((EUID != 0)); then
    command -v sudo >/dev/null || die "no /usr/bin/chromium; installing it needs root or sudo"
    sudo=(sudo)
  fi
  say "installing chromium (apt-get)"
  export DEBIAN_FRONTEND=noninteractive
  if ! "${sudo[@]}" apt-get install -y --no-install-recommends chromium; then
    "${sudo[@]}" apt-get update
    "${sudo[@]}" apt-get install -y --no-install-recommends chromium
  fi
  [[ -x $chromium ]] || die "apt-get did not install $chromium"
}

# node_modules is up to date when npm's hidden lockfile (written at the end of an
# install) is not older than package-lock.json and package.json.
node_modules_fresh() {
  local hidden="$1/node_modules/.package-lock.json"
  [[ -f $hidden && ! $1/package-lock.json -nt $hidden && ! $1/package.json -nt $hidden ]]
}
npm_ci_if_stale() {
  if node_modules_fresh "$1"; then
    say "$1/node_modules is up to date with package-lock.json: no npm ci"
  else
    say "npm ci in $1"
    (cd "$1" && npm ci --no-audit --no-fund)
  fi
}

build_bundle() {
  local out="$tmp/ci.facesynth"
  say "no bundle given: building a small one ($out)" >&2
  "$exe" build --count 24 --seed 5 --out "$out" >&2
  printf '%s' "$out"
}

# Waits for the server's "listening on" line; prints the port.
wait_listening() {
  local log=$1 deadline=$((SECONDS + ready_timeout)) line
  while ((SECONDS < deadline)); do
    line=$(grep -m1 -o 'listening on http://127\.0\.0\.1:[0-9]*' "$log" || true)
    if [[ -n $line ]]; then
      printf '%s' "${line##*:}"
      return
    fi
    kill -0 "$server_pid" 2>/dev/null || return 1
    sleep 0.1
  done
  return 1
}
http_ok() {
  if command -v curl >/dev/null; then
    curl -fsS -o /dev/null --max-time 5 "$1" 2>/dev/null
  else
    node -e 'fetch(process.argv[1], { signal: AbortSignal.timeout(5000) }).then((r) => process.exit(r.ok ? 0 : 1), () => process.exit(1))' "$1"
  fi
}
wait_ready() {
  local deadline=$((SECONDS + ready_timeout))
  until http_ok "$1/readyz"; do
    kill -0 "$server_pid" 2>/dev/null || return 1
    ((SECONDS < deadline)) || return 1
    sleep 0.2
  done
}
server_log_tail() {
  say "the server's log (last 40 lines):"
  tail -n 40 "$tmp/server.log" | sed 's/^/  | /'
}

# ------------------------------------------------------------------ main
[[ -x $exe ]] || die "no $exe: run cargo build --release first"
if ! command -v node >/dev/null || ! command -v npm >/dev/null; then die "node and npm are needed (Node.js 18 or later)"; fi

if [[ -n $bundle_arg ]]; then
  [[ -f $bundle_arg ]] || die "no bundle at $bundle_arg"
  bundle=$bundle_arg
else
  bundle=$(build_bundle)
fi
say "bundle: $bundle"

ensure_chromium
say "chromium: $("$chromium" --version 2>/dev/null || echo "$chromium")"

take_lock web
npm_ci_if_stale web
say "npm run build in web"
(cd web && npm run build)
[[ -f web/dist/index.html ]] || die "npm run build left no web/dist/index.html"
release_lock
npm_ci_if_stale tools/gltf-validator

# The page's unit tests (node --test: request building, the scheduler, formatting, keys).
say "npm test in web"
unit_status=0
(cd web && npm test --silent) >"$tmp/unit.log" 2>&1 || unit_status=$?
cat "$tmp/unit.log"
# The totals: `# pass N` from the TAP reporter (Node < 23), `ℹ pass N` from spec (23+).
unit_summary=$(awk '/^(# |ℹ )pass / { p = $3 } /^(# |ℹ )fail / { f = $3 } END { if (p != "") printf "unit: %d passed, %d failed", p, f }' "$tmp/unit.log")
unit_summary=${unit_summary:-"unit: no summary (exit status $unit_status)"}

# The service under test: only this script's settings (no API keys, CORS or another
# web dir from the caller's environment), text logs at info (for the "listening on" line).
say "starting $exe serve --bundle $bundle --addr 127.0.0.1:0"
(
  for v in "${!FACESYNTH_@}"; do unset "$v"; done
  exec env RUST_LOG=info FACESYNTH_LOG=text "$exe" serve --bundle "$bundle" --addr 127.0.0.1:0
) >"$tmp/server.log" 2>&1 &
server_pid=$!
if ! port=$(wait_listening "$tmp/server.log"); then
  server_log_tail
  die "the server did not start listening within ${ready_timeout} s"
fi
url="http://127.0.0.1:$port"
if ! wait_ready "$url"; then
  server_log_tail
  die "$url/readyz did not answer 200 within ${ready_timeout} s"
fi
grep -q 'web page: serving' "$tmp/server.log" || {
  server_log_tail
  die "the server does not serve web/dist"
}
say "server ready at $url (pid $server_pid)"

# In the background, so that a signal to this script is handled at once (bash runs traps
# only between foreground commands, but interrupts `wait`).
e2e_status=0
: >"$tmp/e2e.log"
timeout --kill-after=10 "$e2e_timeout" node web/e2e/e2e.mjs --url "$url" --screenshot docs/ui.png >"$tmp/e2e.log" 2>&1 &
e2e_pid=$!
tail -n +1 -f --pid="$e2e_pid" "$tmp/e2e.log" &
tail_pid=$!
wait "$e2e_pid" || e2e_status=$?
e2e_pid=
wait "$tail_pid" || true
tail_pid=
((e2e_status != 124)) || say "the e2e test took over ${e2e_timeout} s and was stopped"
summary=$(grep -E '^e2e: [0-9]+ passed, [0-9]+ failed' "$tmp/e2e.log" | tail -n 1 || true)
summary=${summary:-"e2e: no summary (exit status $e2e_status)"}

# Stop the server: SIGTERM, and it must exit 0 in time.
kill -TERM "$server_pid"
stopped=
for _ in $(seq $((stop_timeout * 10))); do
  if ! kill -0 "$server_pid" 2>/dev/null; then
    stopped=1
    break
  fi
  sleep 0.1
done
server_status=0
if [[ -n $stopped ]]; then
  wait "$server_pid" || server_status=$?
  server_pid=
  server_note="server exited $server_status after SIGTERM"
else
  server_note="server still running ${stop_timeout} s after SIGTERM (killed)"
  server_status=1
fi
if ((e2e_status != 0 || server_status != 0)); then server_log_tail; fi

status=$e2e_status
if ((status == 0 && (server_status != 0 || unit_status != 0))); then status=1; fi
say "$unit_summary; $summary; $server_note; exit $status"
exit "$status"
