#!/usr/bin/env bash
# Builds the libFuzzer harnesses of fuzz/ with clang (into build-fuzz/) and runs each for a
# given number of executions, one after the other, on one core.
#
# Usage: scripts/fuzz.sh [--runs N] [--seeds] [--build-only] [HARNESS...]
#   --runs N       executions per harness (default 1000000)
#   --seeds        regenerate the committed seed corpus fuzz/corpus/<harness>/ first
#   --build-only   configure and build, run nothing
#   HARNESS        fuzz_pfm fuzz_png_disparity fuzz_config fuzz_dataset_decode
#                  fuzz_checkpoint_zip fuzz_checkpoint_pickle (default: all)
# Environment: BUILD_DIR (default <repo>/build-fuzz), JOBS (build parallelism, default 1),
#   FUZZ_ARGS (extra libFuzzer flags, e.g. "-max_total_time=600").
# Needs clang and libclang-rt-14-dev (scripts/setup.sh --fuzz). Inputs the harnesses find
# interesting go to BUILD_DIR/corpus/<harness>/ (the committed seeds are only read); crashes to
# BUILD_DIR/crashes/<harness>/. Exit status: 0 when every harness finished cleanly.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BUILD_DIR="${BUILD_DIR:-$ROOT/build-fuzz}"
JOBS="${JOBS:-1}"
RUNS=1000000
SEEDS=0
BUILD_ONLY=0
ALL=(fuzz_pfm fuzz_png_disparity fuzz_config fuzz_dataset_decode fuzz_checkpoint_zip
     fuzz_checkpoint_pickle)
HARNESSES=()
while [ $# -gt 0 ]; do
  case "$1" in
    --runs) RUNS="$2"; shift 2 ;;
    --seeds) SEEDS=1; shift ;;
    --build-only) BUILD_ONLY=1; shift ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    fuzz_*) HARNESSES+=("$1"); shift ;;
    *) echo "fuzz.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
[ ${#HARNESSES[@]} -eq 0 ] && HARNESSES=("${ALL[@]}")

# Largest input per harness: the seeds are a few hundred bytes to a few KB; small inputs keep
# every execution fast.
max_len() {
  case "$1" in
    fuzz_checkpoint_zip) echo 8192 ;;
    fuzz_checkpoint_pickle) echo 4096 ;;
    *) echo 4096 ;;
  esac
}

if [ ! -f "$BUILD_DIR/CMakeCache.txt" ]; then
  command -v clang++ >/dev/null || { echo "fuzz.sh: clang++ not found (scripts/setup.sh --fuzz)" >&2; exit 1; }
  cmake -S "$ROOT" -B "$BUILD_DIR" -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DDEFOM_BUILD_TESTS=OFF -DDEFOM_BUILD_FUZZERS=ON
fi
cmake --build "$BUILD_DIR" -j"$JOBS" --target "${HARNESSES[@]}"
[ "$BUILD_ONLY" = 1 ] && exit 0

# A small quarantine keeps use-after-free detection but makes the leak checks and page faults
# of every execution far cheaper (about 6x more executions per second here).
export ASAN_OPTIONS="${ASAN_OPTIONS:-abort_on_error=1:detect_leaks=1:quarantine_size_mb=8}"
export UBSAN_OPTIONS="${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}"

if [ "$SEEDS" = 1 ]; then
  for h in "${HARNESSES[@]}"; do
    rm -rf "$ROOT/fuzz/corpus/$h"
    DEFOM_FUZZ_WRITE_SEEDS="$ROOT/fuzz/corpus/$h" "$BUILD_DIR/fuzz/$h"
    echo "seeds: $h: $(ls "$ROOT/fuzz/corpus/$h" | wc -l) files, $(du -sb "$ROOT/fuzz/corpus/$h" | cut -f1) bytes"
  done
fi

status=0
summary=()
for h in "${HARNESSES[@]}"; do
  work="$BUILD_DIR/corpus/$h"
  crashes="$BUILD_DIR/crashes/$h"
  log="$BUILD_DIR/logs/$h.log"
  mkdir -p "$work" "$crashes" "$(dirname "$log")"
  start=$(date +%s)
  set +e
  # shellcheck disable=SC2086
  nice -n 10 "$BUILD_DIR/fuzz/$h" -runs="$RUNS" -workers=1 -max_len="$(max_len "$h")" \
    -rss_limit_mb=4096 -print_final_stats=1 -artifact_prefix="$crashes/" ${FUZZ_ARGS:-} \
    "$work" "$ROOT/fuzz/corpus/$h" >"$log" 2>&1
  rc=$?
  set -e
  secs=$(( $(date +%s) - start ))
  done_line=$(grep -E '^Done [0-9]+ runs' "$log" | tail -1 || true)
  execs=$(grep -E 'stat::number_of_executed_units' "$log" | tail -1 | awk '{print $2}' || true)
  if [ "$rc" = 0 ]; then result="ok"; else result="FAILED (exit $rc, see $log)"; status=1; fi
  line="$h: ${execs:-?} executions in ${secs} s, corpus $(ls "$work" | wc -l) files: $result"
  echo "$line"
  [ -n "$done_line" ] && echo "  $done_line"
  summary+=("$line")
done
echo "---- summary"
printf '%s\n' "${summary[@]}"
exit $status
