# Shared by scripts/accuracy.sh and scripts/pretrain.sh (sourced, not run): the step log,
# the Release build of the `cullnet` program, and a trainer step that resumes.
#
# Before sourcing, set `start` (date +%s) and `log` (the steps file).

# step TEXT: prints "== [N s] TEXT" and appends it, dated, to $log.
step() {
  echo "== [$(( $(date +%s) - start )) s] $*"
  echo "[$(date -u +%FT%TZ) +$(( $(date +%s) - start )) s] $*" >> "$log"
}

# build_cullnet BUILD_DIR: configures (Release, no tests or benchmarks) when the folder has
# no CMake cache, builds the `cullnet` target and sets $cullnet to the program.
build_cullnet() {
  local build=$1
  step "build ($build, Release)"
  if [ ! -f "$build/CMakeCache.txt" ]; then
    mkdir -p "$(dirname "$build")"
    cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=Release -DCULLNET_BUILD_TESTS=OFF \
      -DCULLNET_BUILD_BENCH=OFF > "$build.configure.log" 2>&1 || { cat "$build.configure.log"; exit 1; }
  fi
  cmake --build "$build" -j"$(nproc)" --target cullnet
  cullnet=$build/apps/cullnet
}

# train WEIGHTS CHECKPOINT COMMAND...: runs a trainer unless its final weights exist;
# continues from its checkpoint (COMMAND --resume) if one does.
train() {
  local weights=$1 checkpoint=$2
  shift 2
  if [ -f "$weights" ]; then
    echo "   (kept $weights; delete it to train again)"
  elif [ -f "$checkpoint" ]; then
    echo "   (resuming from $checkpoint)"
    "$@" --resume
  else
    "$@"
  fi
}
