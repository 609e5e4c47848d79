#!/usr/bin/env bash
# Pretrains the networks that a new object's training starts from (models/pretrained/).
#
# The paper starts its KPN from Darknet-53 weights trained on ImageNet; cullnet downloads
# no weights, so it pretrains on its own renders instead: glmark2-data's horse, bunny and
# low-polygon asteroid (never the cat that the accuracy benchmark measures), one or two
# per image over photographs, views over the whole sphere, every camera effect of
# `cullnet synth`. Then:
#   KPN      width 0.125, input 160, batch 8, the `long` recipe's epoch schedule (6 + 54
#            epochs of 8000 images) scaled to --kpn-minutes
#   CullNet  width 0.125, one network for the three objects (train-cull --all-objects),
#            scaled to --cull-minutes
# and copies kpn.cnt and cullnet.cnt to --install. `train-kpn --init` and `train-cull --init`
# start from them (scripts/accuracy.sh does by default); docs/accuracy.md, "Pretrained
# networks", measures what that gives. A rerun resumes: finished steps are kept.
#
# Usage: scripts/pretrain.sh [options]
#   --out DIR          work folder, default out/pretrain
#   --install DIR      where the two files go, default models/pretrained ("none": not copied)
#   --kpn-minutes M    KPN budget, default 40
#   --cull-minutes M   CullNet budget, default 10
#   --images N         training images, default 8000
#   --build DIR        build folder, default build/release
#   --cullnet BIN      use this cullnet program instead of building one
#   -h, --help
set -euo pipefail
cd "$(dirname "$0")/.."

out=out/pretrain
install=models/pretrained
kpn_minutes=40 cull_minutes=10 n_images=8000
build=build/release
cullnet=""
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=$2; shift 2 ;;
    --install) install=$2; shift 2 ;;
    --kpn-minutes) kpn_minutes=$2; shift 2 ;;
    --cull-minutes) cull_minutes=$2; shift 2 ;;
    --images) n_images=$2; shift 2 ;;
    --build) build=$2; shift 2 ;;
    --cullnet) cullnet=$2; shift 2 ;;
    -h|--help) sed -n '2,25p' "$0"; exit 0 ;;
    *) echo "pretrain.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done

models=/usr/share/glmark2/models
for m in horse.3ds bunny.obj asteroid-low.3ds; do
  [ -f "$models/$m" ] || { echo "pretrain.sh: mesh '$models/$m' not found (install glmark2-data)" >&2; exit 1; }
done
backgrounds=""
for d in /usr/share/backgrounds/mate/nature /usr/share/wallpapers; do
  [ -d "$d" ] && backgrounds=${backgrounds:+$backgrounds:}$d
done
[ -n "$backgrounds" ] || echo "pretrain.sh: no photographs found (scripts/install-deps.sh installs them); procedural backgrounds" >&2
bg_args=()
[ -n "$backgrounds" ] && bg_args=(--backgrounds "$backgrounds")

# As scripts/accuracy.sh: a short spin at OpenMP barriers (docs/kernels.md, "OpenMP waiting").
[ -n "${OMP_WAIT_POLICY:-}" ] || export GOMP_SPINCOUNT=${GOMP_SPINCOUNT:-10000}

start=$(date +%s)
mkdir -p "$out"
log=$out/steps.txt
source scripts/lib/train_steps.sh

[ -n "$cullnet" ] || build_cullnet "$build"

# Scales: ~15 cm objects, as LINEMOD's (cullnet synth --help).
synth=(--mesh "$models/horse.3ds" --mesh "$models/bunny.obj" --mesh "$models/asteroid-low.3ds"
       --mesh-scale 0.08 --mesh-scale 0.06 --mesh-scale 0.06 --objects-per-image 1,2
       --size 320x240 --count "$n_images" --split-test 0 --seed 7 "${bg_args[@]}")
data=$out/data
if [ ! -f "$data/.complete" ] || [ "$(cat "$data/.complete")" != "${synth[*]}" ]; then
  step "render $n_images images of three objects into $data"
  rm -rf "$data"
  "$cullnet" synth "${synth[@]}" --out "$data" --quiet
  echo "${synth[*]}" > "$data/.complete"
fi

step "train the KPN (budget $kpn_minutes min)"
train "$out/kpn/kpn.cnt" "$out/kpn/kpn_checkpoint.cnt" \
  "$cullnet" train-kpn --data "$data" --out "$out/kpn" --width 0.125 --input-size 160 \
  --epochs-stage1 6 --epochs-stage2 54 --batch 8 --seed 1 --checkpoint-every 200 \
  --max-seconds $(( kpn_minutes * 60 )) "${bg_args[@]}"

step "train CullNet on the three objects (budget $cull_minutes min)"
train "$out/cull/cullnet.cnt" "$out/cull/cullnet_checkpoint.cnt" \
  "$cullnet" train-cull --data "$data" --kpn "$out/kpn/kpn.cnt" --out "$out/cull" \
  --all-objects --width 0.125 --seed 1 --max-seconds $(( cull_minutes * 60 ))

if [ "$install" != none ]; then
  mkdir -p "$install"
  cp "$out/kpn/kpn.cnt" "$out/cull/cullnet.cnt" "$install/"
  step "copied kpn.cnt and cullnet.cnt to $install"
fi
step "done in $(( $(date +%s) - start )) s"
