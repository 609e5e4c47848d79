#!/usr/bin/env bash
# Configures and builds the fuzz build (CULLNET_FUZZ=ON, tests/fuzz/CMakeLists.txt) in
# DIR: the reader libraries and the given targets (default: everything, i.e. every fuzz
# target and the generated seed corpus DIR/fuzz_seeds). Used by scripts/test.sh and
# scripts/fuzz.sh.
#   scripts/build-fuzz.sh DIR [TARGET...]
set -euo pipefail
cd "$(dirname "$0")/.."
dir=$1; shift
mkdir -p "$(dirname "$dir")"
if ! command -v clang++ > /dev/null; then
  echo "build-fuzz.sh: clang++ not found (scripts/install-deps.sh installs clang)" >&2
  exit 1
fi
# -O0: the loaders spend their time in file I/O, not in optimisable loops, and -O0 halves
# the compile time of the Eigen-heavy libraries; line tables are all that reports need.
cmake -S . -B "$dir" -DCMAKE_CXX_COMPILER=clang++ -DCULLNET_FUZZ=ON \
  -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O0 -gline-tables-only" \
  > "$dir.configure.log" 2>&1 || { cat "$dir.configure.log"; exit 1; }
targets=()
for t in "$@"; do targets+=(--target "$t"); done
cmake --build "$dir" -j"$(nproc)" "${targets[@]}"
