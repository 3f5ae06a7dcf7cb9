#!/usr/bin/env bash
# Fuzzes request parsing and parameter resolution (fuzz_targets/request.rs) for a fixed time.
#
#   bash fuzz/run.sh SECONDS            # default 60
#
# - installs cargo-fuzz (pinned) into .cache/tools when it is not on PATH;
# - resolution needs a model: FACESYNTH_FUZZ_BUNDLE=FILE uses that bundle; unset, a small
#   bundle (24 subjects, seed 5) is built once into .cache/bundles/small.facesynth with
#   $FACESYNTH_BIN, else target/release/facesynth (cargo build --release first), and
#   rebuilt when that binary refuses it (an older format);
#   FACESYNTH_FUZZ_BUNDLE= (set but empty) fuzzes the parser only;
# - seeds: fuzz/corpus/request/ (request bodies from docs/api.md, read only); what the
#   fuzzer finds goes to .cache/fuzz/corpus/request/ (kept between runs), a crashing input
#   to .cache/fuzz/artifacts/request/;
# - exit status: 0 when the time ran out without a crash, non-zero on a crash (or a build
#   failure); the last lines print executions, exec/s, coverage and corpus size.
#
# Why RUSTC_BOOTSTRAP=1: cargo-fuzz is made for a nightly compiler, and this machine and CI
# have stable Rust only. With a sanitizer (FUZZ_SANITIZER=address) it passes
# `-Zsanitizer=address` to rustc, and some of its modes `-Zbuild-std` to cargo; a stable
# compiler refuses every `-Z` option ("only accepted on the nightly compiler") unless
# RUSTC_BOOTSTRAP=1 is set, the switch with which the Rust project builds its own compiler.
# The default build (no sanitizer) passes only stable `-C` options (SanitizerCoverage via
# `-Cpasses=sancov-module`, `-Cllvm-args`); the variable is set anyway, so that every mode
# works the same way. It is set in this script only, for the build in fuzz/target, which is
# its own workspace: the main build never sees it.
#
# Environment: FUZZ_SANITIZER (default none: what the inputs reach is safe Rust, the one
# `unsafe` being the bundle's mapping, which they do not feed; `address` builds with ASan,
# slower per execution and a separate rebuild), FUZZ_MAX_LEN (default 8192 bytes: the
# service accepts 64 KiB, but the structure of a request fits in far less).

set -euo pipefail

SECS=${1:-60}
if ! [[ $SECS =~ ^[0-9]+$ ]] || [ "$SECS" -lt 1 ]; then
    echo "usage: bash fuzz/run.sh SECONDS" >&2
    exit 2
fi
CARGO_FUZZ_VERSION=0.13.2
# a relative FACESYNTH_FUZZ_BUNDLE / FACESYNTH_BIN is relative to the caller's folder
if [ -n "${FACESYNTH_FUZZ_BUNDLE:-}" ] && [[ $FACESYNTH_FUZZ_BUNDLE != /* ]]; then
    FACESYNTH_FUZZ_BUNDLE=$PWD/$FACESYNTH_FUZZ_BUNDLE
fi
if [ -n "${FACESYNTH_BIN:-}" ] && [[ $FACESYNTH_BIN != /* ]]; then FACESYNTH_BIN=$PWD/$FACESYNTH_BIN; fi
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
TOOLS=$ROOT/.cache/tools
WORK=$ROOT/.cache/fuzz
mkdir -p "$WORK/corpus/request" "$WORK/artifacts/request"
export PATH="$TOOLS/bin:$PATH"
export RUSTC_BOOTSTRAP=1
export CARGO_TERM_COLOR=never

if ! command -v cargo-fuzz >/dev/null; then
    echo "fuzz: installing cargo-fuzz $CARGO_FUZZ_VERSION into .cache/tools (about a minute)" >&2
    cargo install cargo-fuzz --locked --version "$CARGO_FUZZ_VERSION" --root "$TOOLS" >&2
fi

if [ -z "${FACESYNTH_FUZZ_BUNDLE+set}" ]; then
    bundle=$ROOT/.cache/bundles/small.facesynth
    bin=${FACESYNTH_BIN:-target/release/facesynth}
    # The default binary is brought up to date (a stale one would build, or pass, a
    # bundle of its own format); a given one is used as it is.
    if [ -z "${FACESYNTH_BIN:-}" ] || [ ! -x "$bin" ]; then
        echo "fuzz: cargo build --release (for the small bundle)" >&2
        cargo build --release --locked >&2
    fi
    # A bundle left by an older version (another format) is rebuilt, not fuzzed against.
    if [ ! -f "$bundle" ] || ! "$bin" inspect "$bundle" >/dev/null 2>&1; then
        echo "fuzz: building a small bundle into .cache/bundles (about 15 s)" >&2
        mkdir -p "$(dirname "$bundle")"
        "$bin" build --count 24 --seed 5 --out "$bundle" >&2
    fi
    export FACESYNTH_FUZZ_BUNDLE=$bundle
fi
if [ -n "$FACESYNTH_FUZZ_BUNDLE" ]; then
    echo "fuzz: parsing and resolution, bundle $FACESYNTH_FUZZ_BUNDLE" >&2
else
    echo "fuzz: parsing only (FACESYNTH_FUZZ_BUNDLE is empty)" >&2
fi

flags=(--sanitizer "${FUZZ_SANITIZER:-none}" --debug-assertions --fuzz-dir fuzz)
echo "fuzz: cargo fuzz build ${flags[*]} request" >&2
cargo fuzz build "${flags[@]}" request >&2

log=$WORK/run-$(date -u +%Y%m%dT%H%M%SZ).log
echo "fuzz: running for ${SECS}s (log: ${log#"$ROOT"/})" >&2
rc=0
cargo fuzz run "${flags[@]}" request "$WORK/corpus/request" fuzz/corpus/request -- \
    -max_total_time="$SECS" -timeout=20 -rss_limit_mb=4096 -max_len="${FUZZ_MAX_LEN:-8192}" \
    -dict=fuzz/request.dict \
    -artifact_prefix="$WORK/artifacts/request/" -print_final_stats=1 >"$log" 2>&1 || rc=$?

tail -n 25 "$log" >&2
execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
cov=$(grep -Eo 'cov: [0-9]+ ft: [0-9]+ corp: [0-9]+/[0-9]+[a-zA-Z]*' "$log" | tail -1 || true)
echo "fuzz: ${SECS}s, ${execs:-?} executions, ${rate:-?} exec/s, ${cov:-no coverage line}, exit $rc" >&2
if [ "$rc" -ne 0 ]; then
    echo "fuzz: FAILED; the crashing input is in .cache/fuzz/artifacts/request/:" >&2
    ls -1 "$WORK/artifacts/request/" >&2 || true
    echo "fuzz: reproduce with: RUSTC_BOOTSTRAP=1 cargo fuzz run --fuzz-dir fuzz ${flags[*]} request FILE" >&2
fi
exit "$rc"
