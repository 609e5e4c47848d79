#!/usr/bin/env bash
# Checks the format (scripts/format.sh), then builds cullnet four times and runs the tests
# in each build:
#   build/release   Release (-O3, -march=native unless CULLNET_NATIVE=OFF): every test
#   build/sanitize  clang, AddressSanitizer + UndefinedBehaviorSanitizer (-O1), and
#                   CULLNET_NATIVE=OFF (x86-64 baseline, no AVX-512): every test, on the
#                   kernels' code for other CPUs (Eigen's SSE panels, the fallbacks of the
#                   intrinsics), which the release build does not compile
#   build/fuzz      clang, ASan + UBSan + libFuzzer (CULLNET_FUZZ=ON): each fuzz target of
#                   tests/fuzz for a fixed number of inputs, and every kept regression input
#   build/tsan      clang, ThreadSanitizer (CULLNET_TSAN=ON): the tests of test_nn and
#                   test_pipeline that run threads (docs/robustness.md)
# Usage: scripts/test.sh [--release-only] [--sanitize-only] [--fuzz-only] [--tsan-only]
set -euo pipefail
cd "$(dirname "$0")/.."

jobs=$(nproc)
do_release=1
do_sanitize=1
do_fuzz=1
do_tsan=1
only() { do_release=0; do_sanitize=0; do_fuzz=0; do_tsan=0; }
for arg in "$@"; do
  case "$arg" in
    --release-only) only; do_release=1 ;;
    --sanitize-only) only; do_sanitize=1 ;;
    --fuzz-only) only; do_fuzz=1 ;;
    --tsan-only) only; do_tsan=1 ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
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
echo "== format (scripts/format.sh)"
scripts/format.sh
if [ $do_release -eq 1 ]; then
  run_suite build/release -DCMAKE_BUILD_TYPE=Release
fi
if [ $do_sanitize -eq 1 ]; then
  # Sanitized builds are slow: tests read CULLNET_SANITIZED to shrink their sizes.
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1
  # assimp's own leak on an OBJ face beyond the vertices (Mesh.FacesBeyondTheVertices...),
  # suppressed with its reason in the file.
  export LSAN_OPTIONS="suppressions=$PWD/tests/fuzz/lsan.supp"
  export CULLNET_SANITIZED=1
  # Clang with line tables only: it compiles the sanitized sources in about 40 % less time
  # than GCC with -g (docs/robustness.md, "CI time"). Portable code (no -march=native):
  # the one build of the other CPUs' kernel paths, which once hid a static_assert that held
  # only for AVX-512's panel width; a separate portable build of test_nn took 185 s of CI.
  # Precompiled headers: 12 % less CPU for this build (docs/robustness.md).
  run_suite build/sanitize -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DCULLNET_SANITIZE=ON -DCULLNET_NATIVE=OFF -DCULLNET_PCH=ON \
    -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -gline-tables-only"
  unset CULLNET_SANITIZED
fi
if [ $do_fuzz -eq 1 ]; then
  dir=build/fuzz
  echo "== build $dir (tests/fuzz)"
  scripts/build-fuzz.sh "$dir"
  # Leaks inside assimp itself, each with its reason.
  export LSAN_OPTIONS="suppressions=$PWD/tests/fuzz/lsan.supp"
  # A fixed number of inputs per target (not a time), so that a run is reproducible
  # (-seed=1) and takes the same work on any machine: a few seconds a target (the counts
  # follow each target's speed: network_file builds a network per input, bop and linemod
  # write a dataset). docs/robustness.md has the long runs.
  declare -A runs=([tensor_file]=3000 [network_file]=100 [darknet_weights]=1000 [bop]=300
                   [linemod]=300 [mesh]=1000 [image]=3000)
  for t in tensor_file network_file darknet_weights bop linemod mesh image; do
    echo "== fuzz $t"
    rm -rf "$dir/ci_corpus/$t" && mkdir -p "$dir/ci_corpus/$t" "$dir/ci_findings/$t"
    regressions=()
    if [ -d "tests/fuzz/regressions/$t" ]; then
      regressions=(tests/fuzz/regressions/"$t"/*)
      # Replays each kept input once: each was a crash, hang or sanitizer report once.
      OMP_NUM_THREADS=1 "$dir/tests/fuzz/fuzz_$t" -timeout=30 -rss_limit_mb=2048 \
        "${regressions[@]}" > "$dir/ci_findings/$t.replay.log" 2>&1 ||
        { cat "$dir/ci_findings/$t.replay.log"; exit 1; }
    fi
    OMP_NUM_THREADS=1 "$dir/tests/fuzz/fuzz_$t" -runs="${runs[$t]}" -seed=1 \
      -timeout=30 -rss_limit_mb=2048 -artifact_prefix="$dir/ci_findings/$t/" \
      "$dir/ci_corpus/$t" "$dir/fuzz_seeds/$t" > "$dir/ci_findings/$t.log" 2>&1 ||
      { tail -n 60 "$dir/ci_findings/$t.log"; exit 1; }
    grep -E "^(#[0-9]+|Done)" "$dir/ci_findings/$t.log" | tail -n 1
  done
fi
if [ $do_tsan -eq 1 ]; then
  dir=build/tsan
  echo "== configure $dir (CULLNET_TSAN=ON)"
  cmake -S . -B "$dir" -DCMAKE_CXX_COMPILER=clang++ -DCULLNET_TSAN=ON -DCULLNET_BUILD_BENCH=OFF \
    -DCULLNET_PCH=ON \
    -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -gline-tables-only" \
    > "$dir.configure.log" 2>&1 || { cat "$dir.configure.log"; exit 1; }
  echo "== build $dir (test_nn test_pipeline)"
  cmake --build "$dir" -j"$jobs" --target test_nn test_pipeline
  echo "== test $dir"
  scripts/tsan-tests.sh "$dir"
fi
echo "== all tests passed in $(( $(date +%s) - start )) s"
