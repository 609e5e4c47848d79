#!/usr/bin/env bash
# The main job: build cullnet (Release) if needed, synthesise a dataset of a real object
# (a glmark2-data mesh), train a small KPN and CullNet within a time budget, evaluate
# them and leave a report folder (metrics table argmax vs CullNet vs RANSAC, plots, a few
# overlay images).
#
# Usage: scripts/demo.sh [options]    (every option also reads an environment variable)
#   --mesh FILE        object mesh              (DEMO_MESH, default /usr/share/glmark2/models/cat.3ds)
#   --mesh-scale F     mesh units to metres      (DEMO_MESH_SCALE, default 0.03: a ~15 cm cat)
#   --train N          synthetic training images (DEMO_TRAIN, default 1000)
#   --test N           synthetic test images     (DEMO_TEST, default 100)
#   --views ARGS       view range for synth      (DEMO_VIEWS, default "--up y --elevation 0,80
#                      --inplane 30": LINEMOD-like tabletop views of the upright cat)
#   --size WxH         image size                (DEMO_SIZE, default 320x240)
#   --input S          KPN input size            (DEMO_INPUT, default 160)
#   --kpn-width W      KPN width multiplier      (DEMO_KPN_WIDTH, default 0.125)
#   --cull-width W     CullNet width multiplier  (DEMO_CULL_WIDTH, default 0.125)
#   --kpn-minutes M    KPN training budget       (DEMO_KPN_MINUTES, default 12; its 90 epochs
#                      took ~10 min on the idle 2-core Zen 5 of the earlier runs; on today's
#                      Xeon, at 110-116 images/s, the budget ends them at 79-83)
#   --cull-minutes M   CullNet training budget   (DEMO_CULL_MINUTES, default 5; 4 epochs)
#   --cull-lr F        CullNet learning rate     (DEMO_CULL_LR, default 0.003: at train-cull's
#                      0.01 this CullNet's loss averaged ~0.08 from first to last iteration
#                      and its confidence did not track the true one; at 0.003 it fell to 0.024)
#   --out DIR          work folder               (DEMO_OUT, default out/demo)
#   --report DIR       report folder             (DEMO_REPORT, default report)
#   --build DIR        build folder              (DEMO_BUILD, default build/release)
#   -h, --help
set -euo pipefail
cd "$(dirname "$0")/.."

mesh=${DEMO_MESH:-/usr/share/glmark2/models/cat.3ds}
mesh_scale=${DEMO_MESH_SCALE:-0.03}
n_train=${DEMO_TRAIN:-1000}
n_test=${DEMO_TEST:-100}
views=${DEMO_VIEWS:---up y --elevation 0,80 --inplane 30}
size=${DEMO_SIZE:-320x240}
input=${DEMO_INPUT:-160}
kpn_width=${DEMO_KPN_WIDTH:-0.125}
cull_width=${DEMO_CULL_WIDTH:-0.125}
kpn_minutes=${DEMO_KPN_MINUTES:-12}
cull_minutes=${DEMO_CULL_MINUTES:-5}
cull_lr=${DEMO_CULL_LR:-0.003}
out=${DEMO_OUT:-out/demo}
report=${DEMO_REPORT:-report}
build=${DEMO_BUILD:-build/release}

while [ $# -gt 0 ]; do
  case "$1" in
    --mesh) mesh=$2; shift 2 ;;
    --mesh-scale) mesh_scale=$2; shift 2 ;;
    --train) n_train=$2; shift 2 ;;
    --test) n_test=$2; shift 2 ;;
    --views) views=$2; shift 2 ;;
    --size) size=$2; shift 2 ;;
    --input) input=$2; shift 2 ;;
    --kpn-width) kpn_width=$2; shift 2 ;;
    --cull-width) cull_width=$2; shift 2 ;;
    --kpn-minutes) kpn_minutes=$2; shift 2 ;;
    --cull-minutes) cull_minutes=$2; shift 2 ;;
    --cull-lr) cull_lr=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --report) report=$2; shift 2 ;;
    --build) build=$2; shift 2 ;;
    -h|--help) sed -n '2,28p' "$0"; exit 0 ;;
    *) echo "demo.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done

start=$(date +%s)
steps_log=/dev/null
step() {
  echo "== [$(( $(date +%s) - start )) s] $*"
  echo "[$(( $(date +%s) - start )) s] $*" >> "$steps_log"
}
[ -f "$mesh" ] || { echo "demo.sh: mesh '$mesh' not found (install glmark2-data)" >&2; exit 1; }

step "build ($build, Release)"
if [ ! -f "$build/CMakeCache.txt" ]; then
  mkdir -p "$(dirname "$build")"
  cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=Release -DCULLNET_BUILD_TESTS=OFF \
    -DCULLNET_BUILD_BENCH=OFF > "$build.configure.log" 2>&1 || { cat "$build.configure.log"; exit 1; }
fi
cmake --build "$build" -j"$(nproc)" --target cullnet
cullnet=$build/apps/cullnet

mkdir -p "$out" "$report"
steps_log=$report/steps.txt  # the steps with their start times, for the report
: > "$steps_log"
data=$out/data
total=$(( n_train + n_test ))
synth_args=(--mesh "$mesh" --mesh-scale "$mesh_scale" --count "$total"
  --split-test "$(python3 -c "print($n_test / $total)")" --size "$size" --seed 1)
# shellcheck disable=SC2206
synth_args+=($views)
# A rerun reuses what a finished step left (the data when made with the same arguments, the
# trained networks), resumes a training that was cut off, and redoes the rest.
if [ ! -f "$data/.complete" ] || [ "$(cat "$data/.complete")" != "${synth_args[*]}" ]; then
  step "synthesise $n_train training + $n_test test images of $(basename "$mesh") at $size"
  rm -rf "$data" "$out/kpn" "$out/cull"
  "$cullnet" synth "${synth_args[@]}" --out "$data"
  echo "${synth_args[*]}" > "$data/.complete"
fi

# Runs a trainer unless its final weights exist; continues from its checkpoint if one does.
train() {
  local weights=$1 checkpoint=$2
  shift 2
  if [ -f "$weights" ]; then
    echo "   (kept $weights from an earlier run; delete it to train again)"
  elif [ -f "$checkpoint" ]; then
    echo "   (resuming from $checkpoint)"
    "$@" --resume
  else
    "$@"
  fi
}

step "train the KPN (width $kpn_width, input $input, budget $kpn_minutes min)"
train "$out/kpn/kpn.cnt" "$out/kpn/kpn_checkpoint.cnt" \
  "$cullnet" train-kpn --data "$data" --out "$out/kpn" --width "$kpn_width" --input-size "$input" \
  --epochs-stage1 10 --epochs-stage2 80 --lr-steps 80 --batch 8 --lr 1e-3 --seed 1 \
  --checkpoint-every 100 --max-seconds $(( kpn_minutes * 60 ))

step "train CullNet (width $cull_width, budget $cull_minutes min)"
train "$out/cull/cullnet.cnt" "$out/cull/cullnet_checkpoint.cnt" \
  "$cullnet" train-cull --data "$data" --kpn "$out/kpn/kpn.cnt" --out "$out/cull" \
  --width "$cull_width" --k 6 --epochs 4 --lr-step 3 --batch 32 --lr "$cull_lr" --seed 1 \
  --max-seconds $(( cull_minutes * 60 ))

step "bias correction from the training split"
"$cullnet" bias --data "$data" --kpn "$out/kpn/kpn.cnt" --cull "$out/cull/cullnet.cnt" \
  --max-images 300 --out "$out/bias.json"

step "evaluate on the test split"
"$cullnet" eval --data "$data" --split test --kpn "$out/kpn/kpn.cnt" --cull "$out/cull/cullnet.cnt" \
  --bias "$out/bias.json" --k 1,6,16 --out "$report" \
  --learning-curves "$out/kpn/kpn_log.jsonl,$out/cull/cullnet_log.jsonl"

step "cullnet infer on a few test images (JSON + overlays in $report/infer/)"
camera=$(python3 -c "import json,sys; c=json.load(open(sys.argv[1])); print('%s,%s,%s,%s' % (c['fx'], c['fy'], c['cx'], c['cy']))" "$data/camera.json")
# The first four test images (a glob, not `ls | head`: under pipefail, head closing the
# pipe early can kill ls with SIGPIPE and end the script).
test_images=("$data"/test/*/rgb/*)
"$cullnet" infer --kpn "$out/kpn/kpn.cnt" --cull "$out/cull/cullnet.cnt" \
  --mesh "$data/models/obj_000001.ply" --mesh-scale 0.001 --camera "$camera" \
  --bias "$out/bias.json" --overlay "$report/infer" --out "$report/infer" \
  "${test_images[@]:0:4}" > /dev/null

step "done in $(( $(date +%s) - start )) s; report in $report/"
cat "$report/metrics.md"
