#!/usr/bin/env bash
# Fuzzes one target for longer than scripts/test.sh does:
#   scripts/fuzz.sh TARGET SECONDS
# TARGET is one of tensor_file network_file darknet_weights bop linemod mesh image
# (tests/fuzz/fuzz_TARGET.cpp). Builds build/fuzz (clang, ASan + UBSan + libFuzzer) when
# needed, then fuzzes with the corpus build/fuzz/corpus/TARGET (kept between runs, started
# from the generated seeds) for SECONDS on one core. Crashes, timeouts and out-of-memory
# inputs are saved as build/fuzz/findings/TARGET/crash-*, timeout-*, oom-*; keep one as
# tests/fuzz/regressions/TARGET/<name> once fixed (scripts/test.sh replays them).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -ne 2 ]; then sed -n '2,9p' "$0"; exit 2; fi
target=$1 seconds=$2
dir=build/fuzz
if [ ! -f "tests/fuzz/fuzz_$target.cpp" ]; then
  echo "fuzz.sh: no target '$target' (tests/fuzz/fuzz_*.cpp)" >&2
  exit 2
fi
scripts/build-fuzz.sh "$dir" "fuzz_$target" fuzz_seeds
mkdir -p "$dir/corpus/$target" "$dir/findings/$target"
export LSAN_OPTIONS="suppressions=$PWD/tests/fuzz/lsan.supp"
# One thread: the loaders do not need OpenMP, and libFuzzer measures one process.
# -timeout=30: the largest images the limits allow (render/image.h) take seconds to decode
# and convert in this -O0 ASan build, 13 s on the shared machine for 31M pixels.
OMP_NUM_THREADS=1 "$dir/tests/fuzz/fuzz_$target" -max_total_time="$seconds" -timeout=30 \
  -rss_limit_mb=2048 -print_final_stats=1 -artifact_prefix="$dir/findings/$target/" \
  "$dir/corpus/$target" "$dir/fuzz_seeds/$target"
