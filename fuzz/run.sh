#!/usr/bin/env bash
# One fuzzing run of a target on its corpus (fuzz/corpus/TARGET, which it grows), with this
# project's limits; appends what it did to fuzz/runs.log (date, target, seconds, executions, result).
#   fuzz/run.sh TARGET [SECONDS]     e.g. fuzz/run.sh cdr_messages 60
# Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). Built optimised with
# AddressSanitizer and 16 codegen units (one, cargo-fuzz's default, took over an hour for burn
# here); FUZZ_FLAGS adds build options (e.g. FUZZ_FLAGS=--dev: unoptimised, builds faster).
set -uo pipefail
target=${1:?usage: fuzz/run.sh TARGET [SECONDS]}
seconds=${2:-60}
cd "$(dirname "$0")"
# Inputs as large as a target's files need to be, no larger (bundles: the tiny presets).
case $target in
    bundle) max_len=262144 ;;
    jacquard | cornell_crops | compressed_to_frame | image_to_frame | cdr_messages) max_len=16384 ;;
    cornell_pcd) max_len=8192 ;;
    *) max_len=4096 ;;
esac
extra=()
# The log filter notes bad directives on stderr: keep libFuzzer's own output only.
[ "$target" = ros_args ] && extra+=(-close_fd_mask=2)
log=$(mktemp)
# shellcheck disable=SC2086
cargo +nightly fuzz run --codegen-units 16 ${FUZZ_FLAGS:-} "$target" -- -max_total_time="$seconds" -rss_limit_mb=2048 \
    -timeout=10 -max_len="$max_len" -print_final_stats=1 "${extra[@]}" 2>&1 | tee "$log"
status=${PIPESTATUS[0]}
runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
result=ok
[ "$status" -ne 0 ] && result="failed ($(grep -o -m1 'ERROR: libFuzzer: [a-z-]*\|panicked at [^:]*' "$log" || echo "exit $status"))"
echo "$(date -u +%FT%TZ) $target ${seconds}s ${runs:-0} $result release-asan-cgu16${FUZZ_FLAGS:+ $FUZZ_FLAGS}" >>runs.log
rm -f "$log"
exit "$status"
