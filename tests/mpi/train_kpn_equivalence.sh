#!/bin/sh
# Usage: train_kpn_equivalence.sh CULLNET COMPARE WORKDIR MPIRUN [MPIRUN ARGS...]
# (MPIRUN ... is the launcher prefix for 2 ranks, e.g. "mpiexec -n 2 --oversubscribe".)
#
# Data-parallel train-kpn against one process, on 8 synthetic 64x64 images of a cube,
# global batch 4 (2 optimiser steps per epoch, 1 + 1 epochs: 4 steps):
#   one  1 process, micro-batch 2 (gradient accumulation over 2 micro-batches)
#   two  2 ranks, 2 images each
# With per-rank BatchNorm both see the same micro-batches, so the weights agree to float
# rounding (tolerance 1e-5 relative; BatchNorm running statistics skipped: they are per
# rank). Then resume: 2 ranks stopped after 3 steps (checkpoint at step 2) and resumed
# equal the uninterrupted 2-rank run exactly; 1 process stopped and resumed on 2 ranks
# equals the 1-process run within the tolerance.
set -eu
cullnet=$1 compare=$2 work=$3
shift 3
rm -rf "$work"
mkdir -p "$work"
# One thread per process, so that 1 and 2 processes run the same kernels.
export OMP_NUM_THREADS=1

cat > "$work/cube.obj" <<'OBJ'
v -0.03 -0.03 -0.03
v 0.03 -0.03 -0.03
v 0.03 0.03 -0.03
v -0.03 0.03 -0.03
v -0.03 -0.03 0.03
v 0.03 -0.03 0.03
v 0.03 0.03 0.03
v -0.03 0.03 0.03
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
OBJ
"$cullnet" synth --mesh "$work/cube.obj" --mesh-scale 1 --out "$work/data" --count 8 \
  --size 64x64 --split-test 0 --seed 4 --quiet

train() {  # train OUT [extra args]: the common settings
  out=$1
  shift
  "$@" --data "$work/data" --out "$work/$out" --width 0.03125 --input-size 64 --batch 4 \
    --epochs-stage1 1 --epochs-stage2 1 --lr 0.01 --seed 3 --workers 1 --checkpoint-every 1 \
    --no-progress
}
step() { echo "== $*"; }

step "1 process, micro-batch 2"
train one "$cullnet" train-kpn --micro-batch 2
step "2 ranks"
train two "$@" "$cullnet" train-kpn
lines=$(wc -l < "$work/two/kpn_log.jsonl")
[ "$lines" -eq 4 ] || { echo "expected 4 log lines (rank 0 only), found $lines"; exit 1; }
"$compare" "$work/one/kpn.cnt" "$work/two/kpn.cnt" 1e-5 running_

step "2 ranks, stopped after 3 steps, resumed on 2 ranks"
train three "$@" "$cullnet" train-kpn --max-iterations 3
[ ! -e "$work/three/kpn.cnt" ] || { echo "a stopped run wrote final weights"; exit 1; }
train three "$@" "$cullnet" train-kpn --resume
"$compare" "$work/two/kpn.cnt" "$work/three/kpn.cnt" 0

step "1 process, stopped after 3 steps, resumed on 2 ranks"
train four "$cullnet" train-kpn --micro-batch 2 --max-iterations 3
train four "$@" "$cullnet" train-kpn --resume
"$compare" "$work/one/kpn.cnt" "$work/four/kpn.cnt" 1e-5 running_
echo "train_kpn_equivalence: all runs agree"
