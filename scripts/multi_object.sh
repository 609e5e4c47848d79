#!/usr/bin/env bash
# The several-objects benchmark (docs/accuracy.md, "Several objects"): glmark2-data's cat
# (obj_id 1) and horse (obj_id 2), 1 or 2 per image at random poses that hide one another,
# and images without any object, over photographs:
#   <out>/data/train  training images (seed 1)
#   <out>/data/val    200 images (seed 2002): the "not found" threshold is chosen here
#   <out>/data/test   300 images (seed 2001), never trained on; about 45 % of them lack
#                     a given object
#   <out>/kpn/        one KPN for both objects (width 0.125, input 160)
#   <out>/cull_<id>/  one CullNet per object (width 0.125); with --shared-cull instead
#   <out>/cull_all/   one CullNet for both (train-cull --all-objects)
#   <out>/val_report/, <out>/report/  cullnet eval --all-objects (per object, the mean,
#                     detection); <out>/infer.txt: the mean cost of each object in one
#                     image (cullnet infer over both)
# Budgets scale the schedules as in scripts/accuracy.sh; a rerun keeps finished steps.
#
# Usage: scripts/multi_object.sh [options]
#   --out DIR          work folder, default out/multi
#   --train N          training images, default 2000
#   --kpn-minutes M    the KPN's budget, default 8
#   --cull-minutes M   each CullNet's budget, default 3
#   --shared-cull      one CullNet for both objects (budget 2 x --cull-minutes) instead of
#                      one per object, its reports in <out>/val_report_shared/,
#                      report_shared/ and infer_shared.txt (the data and KPN are shared)
#   --seed N           training seed, default 1
#   --cullnet BIN      use this cullnet program (default: build build/release)
#   -h, --help
set -euo pipefail
cd "$(dirname "$0")/.."

out=out/multi
n_train=2000 kpn_minutes=8 cull_minutes=3 seed=1 cullnet="" shared_cull=0
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=$2; shift 2 ;;
    --train) n_train=$2; shift 2 ;;
    --kpn-minutes) kpn_minutes=$2; shift 2 ;;
    --cull-minutes) cull_minutes=$2; shift 2 ;;
    --shared-cull) shared_cull=1; shift ;;
    --seed) seed=$2; shift 2 ;;
    --cullnet) cullnet=$2; shift 2 ;;
    -h|--help) sed -n '2,26p' "$0"; exit 0 ;;
    *) echo "multi_object.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
models=/usr/share/glmark2/models
for m in cat.3ds horse.3ds; do
  [ -f "$models/$m" ] || { echo "multi_object.sh: $models/$m not found (install glmark2-data)" >&2; exit 1; }
done
if [ -z "$cullnet" ]; then
  [ -f build/release/CMakeCache.txt ] || cmake -S . -B build/release -DCMAKE_BUILD_TYPE=Release \
    -DCULLNET_BUILD_TESTS=OFF -DCULLNET_BUILD_BENCH=OFF > /dev/null
  cmake --build build/release -j"$(nproc)" --target cullnet
  cullnet=build/release/apps/cullnet
fi
# As scripts/accuracy.sh: short spins at OpenMP barriers (docs/kernels.md).
[ -n "${OMP_WAIT_POLICY:-}" ] || export GOMP_SPINCOUNT=${GOMP_SPINCOUNT:-10000}
backgrounds=""
for d in /usr/share/backgrounds/mate/nature /usr/share/wallpapers; do
  [ -d "$d" ] && backgrounds=${backgrounds:+$backgrounds:}$d
done
bg=()
[ -n "$backgrounds" ] && bg=(--backgrounds "$backgrounds")

start=$(date +%s)
step() { echo "== [$(( $(date +%s) - start )) s] $*"; }
views=(--mesh "$models/cat.3ds" --mesh "$models/horse.3ds" --mesh-scale 0.03 --mesh-scale 0.08
       --up y --elevation 0,80 --inplane 30 --size 320x240 --objects-per-image 1,2 "${bg[@]}")
synth_once() {  # DIR COUNT SEED EMPTY_SHARE SPLIT_TEST
  local args="${views[*]} --count $2 --seed $3 --empty-share $4 --split-test $5"
  if [ -f "$1/.complete" ] && [ "$(cat "$1/.complete")" = "$args" ]; then return; fi
  step "render $2 images into $1 (seed $3)"
  rm -rf "$1"
  "$cullnet" synth "${views[@]}" --count "$2" --seed "$3" --empty-share "$4" \
    --split-test "$5" --out "$1" --quiet
  echo "$args" > "$1/.complete"
}
synth_once "$out/data/train" "$n_train" 1 0.1 0
synth_once "$out/data/val" 200 2002 0.3 1
synth_once "$out/data/test" 300 2001 0.3 1

if [ ! -f "$out/kpn/kpn.cnt" ]; then
  step "train one KPN for both objects (budget $kpn_minutes min)"
  resume=()
  [ -f "$out/kpn/kpn_checkpoint.cnt" ] && resume=(--resume)
  "$cullnet" train-kpn --data "$out/data/train" --out "$out/kpn" --width 0.125 --input-size 160 \
    --epochs-stage1 10 --epochs-stage2 80 --batch 8 --seed "$seed" --checkpoint-every 200 \
    --max-seconds $(( kpn_minutes * 60 )) "${bg[@]}" "${resume[@]}"
fi
culls=()
train_cull_once() {  # DIR MINUTES WHAT OPTION...: train-cull into DIR unless it is done
  local dir=$1 minutes=$2
  [ -f "$dir/cullnet.cnt" ] && return
  step "train $3 (budget $minutes min)"
  shift 3
  local resume=()
  [ -f "$dir/cullnet_checkpoint.cnt" ] && resume=(--resume)
  "$cullnet" train-cull --data "$out/data/train" --kpn "$out/kpn/kpn.cnt" "$@" --out "$dir" \
    --width 0.125 --seed "$seed" --max-seconds $(( minutes * 60 )) "${resume[@]}"
}
reports=""
if [ "$shared_cull" = 1 ]; then
  train_cull_once "$out/cull_all" $(( 2 * cull_minutes )) "one CullNet for both objects" \
    --all-objects
  culls=(--cull "$out/cull_all/cullnet.cnt")
  reports=_shared
else
  for id in 1 2; do
    train_cull_once "$out/cull_$id" "$cull_minutes" "CullNet for object $id" --object "$id"
    culls+=(--cull "$out/cull_$id/cullnet.cnt")
  done
fi

step "evaluate on the validation images (the threshold is chosen here)"
"$cullnet" eval --data "$out/data/val" --split test --kpn "$out/kpn/kpn.cnt" "${culls[@]}" \
  --all-objects --k 1,6 --overlays 0 --no-progress --out "$out/val_report$reports"
# The mean over the objects of each one's best balanced threshold on the validation images.
threshold=$(sed -n 's/.*"best_threshold": \([0-9.e+-]*\).*/\1/p' "$out"/val_report$reports/obj_*/metrics.json |
  awk '{ s += $1; n++ } END { if (n) printf "%.3f", s / n; else print 0 }')
step "evaluate on the test images at --min-confidence $threshold"
"$cullnet" eval --data "$out/data/test" --split test --kpn "$out/kpn/kpn.cnt" "${culls[@]}" \
  --all-objects --k 1,6 --min-confidence "$threshold" --overlays 4 --no-progress \
  --out "$out/report$reports"
step "infer both objects on 100 test images (the cost of each)"
mapfile -t images < <(ls "$out"/data/test/test/000001/rgb/* | head -100)
key() { sed -n "s/.*\"$1\": *\([0-9.e+-]*\).*/\1/p" "$out/data/test/camera.json"; }
camera="$(key fx),$(key fy),$(key cx),$(key cy)"
"$cullnet" infer --kpn "$out/kpn/kpn.cnt" --mesh "$out/data/test/models/obj_000001.ply" \
  --mesh "$out/data/test/models/obj_000002.ply" --mesh-scale 0.001 --obj-id 1 --obj-id 2 "${culls[@]}" \
  --min-confidence "$threshold" --camera "$camera" \
  "${images[@]}" > /dev/null 2> "$out/infer$reports.txt"
cat "$out/infer$reports.txt"
step "done in $(( $(date +%s) - start )) s (commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown))"
cat "$out/report$reports/metrics.md"
