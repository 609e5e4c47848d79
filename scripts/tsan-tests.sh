#!/usr/bin/env bash
# Runs the threaded tests of a ThreadSanitizer build (CULLNET_TSAN=ON; scripts/test.sh
# makes build/tsan):
#   scripts/tsan-tests.sh DIR
# OpenMP: the build uses clang's libomp, and OMP_TOOL_LIBRARIES loads its libarcher,
# which annotates OpenMP's barriers, locks and task dependencies for TSan (libgomp is not
# instrumented, so a GCC build would report its barriers as races). tests/tsan.supp holds
# the suppressions, each with its reason. Any report fails the run (halt_on_error).
set -euo pipefail
cd "$(dirname "$0")/.."
dir=$1
archer="$(clang++ -print-resource-dir)/../../libarcher.so"
if [ ! -f "$archer" ]; then
  echo "tsan-tests.sh: $archer not found (scripts/install-deps.sh installs libomp-14-dev)" >&2
  exit 1
fi
export OMP_TOOL_LIBRARIES=$archer
# ignore_noninstrumented_modules=1: what libarcher asks for, so that libomp's own
# (uninstrumented) internals are not reported; tests/tsan.supp says the same per report.
export TSAN_OPTIONS="halt_on_error=1 second_deadlock_stack=1 ignore_noninstrumented_modules=1 suppressions=$PWD/tests/tsan.supp"
export CULLNET_SANITIZED=1
# Two threads are enough to race, and keep TSan's cost down on a small machine.
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
# The tests that run threads: OpenMP kernels at several thread counts, the gemm row
# ranges, concurrent PoseEstimator instances, a training run (the loader's worker
# threads feeding batches while OpenMP kernels run, CullNet on replicas) and the replicas'
# own tests (pipeline/replicas.h).
"$dir/tests/test_nn" --gtest_brief=1 --gtest_filter='*AtEveryThreadCount*:*GemmTable.*RowRanges*:BatchNorm2d.FastMatchesReferenceOnShapeTable:MaxPool2d.FastMatchesReferenceOnShapeTable'
"$dir/tests/test_pipeline" --gtest_brief=1 --gtest_filter='Estimator.SeparateInstancesRunConcurrently:TrainCull.ResumeIsExact:OneThreadEach.*:Replicas.*'
