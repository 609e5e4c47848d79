#!/usr/bin/env bash
# The main job: the `demo` recipe of the accuracy benchmark (scripts/accuracy.sh). Builds
# cullnet (Release) if needed, renders the benchmark data of a real object (glmark2-data's
# cat), trains a small KPN and CullNet within a time budget that scales their schedules,
# fits the z bias correction on a validation split, evaluates on 500 held-out test images
# and leaves a report folder (metrics table argmax vs CullNet vs RANSAC, correlations,
# plots, overlays), then runs `cullnet infer` on a few test images.
#
# Usage: scripts/demo.sh [options]   (every option also reads an environment variable)
#   --seed N        training seed                 (DEMO_SEED, default 1)
#   --out DIR       work folder                   (DEMO_OUT, default out/accuracy)
#   --report DIR    report folder                 (DEMO_REPORT, default report)
#   --build DIR     build folder                  (DEMO_BUILD, default build/release)
#   any other option is passed to scripts/accuracy.sh (--mesh, --mesh-scale, --train,
#   --kpn-minutes, --cull-minutes, --backgrounds, --pretrained; see scripts/accuracy.sh
#   --help)
#   -h, --help
set -euo pipefail
cd "$(dirname "$0")/.."

seed=${DEMO_SEED:-1}
out=${DEMO_OUT:-out/accuracy}
report=${DEMO_REPORT:-report}
build=${DEMO_BUILD:-build/release}
pass=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seed) seed=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --report) report=$2; shift 2 ;;
    --build) build=$2; shift 2 ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    *) pass+=("$1"); shift ;;
  esac
done

start=$(date +%s)
bash scripts/accuracy.sh demo --seed "$seed" --out "$out" --report "$report" --build "$build" \
  "${pass[@]}"

run=$out/demo_s$seed
data=$out/data/test
echo "== cullnet infer on a few test images (JSON + overlays in $report/infer/)"
camera=$(python3 -c "import json,sys; c=json.load(open(sys.argv[1])); print('%s,%s,%s,%s' % (c['fx'], c['fy'], c['cx'], c['cy']))" "$data/camera.json")
# The first four test images (a glob, not `ls | head`: under pipefail, head closing the
# pipe early can kill ls with SIGPIPE and end the script).
test_images=("$data"/test/*/rgb/*)
"$build/apps/cullnet" infer --kpn "$run/kpn/kpn.cnt" --cull "$run/cull/cullnet.cnt" \
  --mesh "$data/models/obj_000001.ply" --mesh-scale 0.001 --camera "$camera" \
  --bias "$run/bias.json" --overlay "$report/infer" --out "$report/infer" \
  "${test_images[@]:0:4}" > /dev/null
echo "== demo done in $(( $(date +%s) - start )) s; report in $report/ (index: $report/metrics.md)"
