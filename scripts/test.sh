#!/usr/bin/env bash
# Builds cullnet three times and runs the tests in each build:
#   build/release   Release (-O3, -march=native unless CULLNET_NATIVE=OFF): every test
#   build/sanitize  AddressSanitizer + UndefinedBehaviorSanitizer (-O1 -g): every test
#   build/portable  Release with CULLNET_NATIVE=OFF (x86-64 baseline, no AVX-512): test_nn,
#                   the kernels' code for other CPUs (Eigen's SSE panels, the fallbacks
#                   of the intrinsics), which nothing else builds
# Usage: scripts/test.sh [--release-only] [--sanitize-only] [--portable-only]
set -euo pipefail
cd "$(dirname "$0")/.."

jobs=$(nproc)
do_release=1
do_sanitize=1
do_portable=1
for arg in "$@"; do
  case "$arg" in
    --release-only) do_sanitize=0; do_portable=0 ;;
    --sanitize-only) do_release=0; do_portable=0 ;;
    --portable-only) do_release=0; do_sanitize=0 ;;
    -h|--help) sed -n '2,8p' "$0"; exit 0 ;;
    *) echo "test.sh: unknown option $arg" >&2; exit 2 ;;
  esac
done

run_suite() {
  local dir=$1; shift
  echo "== configure $dir ($*)"
  cmake -S . -B "$dir" -DCULLNET_BUILD_BENCH=OFF "$@" > "$dir.configure.log" 2>&1 || { cat "$dir.configure.log"; exit 1; }
  echo "== build $dir"
  cmake --build "$dir" -j"$jobs"
  echo "== test $dir"
  (cd "$dir" && ctest --output-on-failure -j"$jobs" --timeout 900)
}

# ctest runs $(nproc) tests at once, each with $(nproc) OpenMP threads: with more threads
# than cores, libgomp's default spin-waiting at every barrier made the training tests ~30x
# slower (a descheduled thread holds up its team for a time slice). Passive waiting sleeps.
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-passive}

mkdir -p build
start=$(date +%s)
if [ $do_release -eq 1 ]; then
  run_suite build/release -DCMAKE_BUILD_TYPE=Release
fi
if [ $do_sanitize -eq 1 ]; then
  # Sanitized builds are slow: tests read CULLNET_SANITIZED to shrink their sizes.
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1
  export CULLNET_SANITIZED=1
  run_suite build/sanitize -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCULLNET_SANITIZE=ON \
    -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g"
fi
if [ $do_portable -eq 1 ]; then
  # (Without it, a static_assert that held only for AVX-512's panel width went unnoticed.)
  dir=build/portable
  echo "== configure $dir (CULLNET_NATIVE=OFF)"
  cmake -S . -B "$dir" -DCULLNET_BUILD_BENCH=OFF -DCMAKE_BUILD_TYPE=Release -DCULLNET_NATIVE=OFF \
    > "$dir.configure.log" 2>&1 || { cat "$dir.configure.log"; exit 1; }
  echo "== build $dir (test_nn)"
  cmake --build "$dir" -j"$jobs" --target test_nn
  echo "== test $dir (test_nn)"
  unset CULLNET_SANITIZED
  "$dir/tests/test_nn"
fi
echo "== all tests passed in $(( $(date +%s) - start )) s"
