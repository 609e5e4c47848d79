#!/usr/bin/env bash
# The fixed accuracy benchmark that every change is judged on (docs/accuracy.md).
#
# Builds cullnet (Release) if needed, renders the benchmark data with fixed seeds, trains a
# KPN and a CullNet with one of two recipes, fits the z bias correction on a validation
# split the networks never saw, and evaluates on a held-out test split:
#   <out>/data/train_<recipe>  training images (seed 1)
#   <out>/data/val             200 validation images (seed 1002): the bias correction
#   <out>/data/test            500 test images (seed 1001), never trained on
#   <out>/<recipe>_s<seed>/    kpn/, cull/, bias.json, report/ (test), report_train/
# The report (report/metrics.md) has the KPN argmax, CullNet and RANSAC over k = 1, 6, 16,
# with and without the bias correction, the Pearson and Spearman correlation of each
# confidence with the true one; report_train/ the same on training images (demo 100, long 300).
#
# Recipes (both at width 0.125, KPN input 160, the demo's object and views):
#   demo  1000 training images; KPN 7 min, CullNet 3 min: the README's main job, under
#         20 minutes in all on a 2-core machine, build included
#   long  8000 training images; KPN 60 min, CullNet 15 min: under 2 hours
# A budget scales each schedule (stage switch and lr steps at fixed fractions) to what the
# machine does in it, so a slower machine runs a shorter but complete schedule.
# A rerun resumes: finished steps are kept, a cut-off training continues from its checkpoint.
#
# Usage: scripts/accuracy.sh [demo|long] [options]
#   --seed N          training seed (networks' init, augmentation), default 1
#   --out DIR         work folder, default out/accuracy
#   --report DIR      also copy the test report there (the demo: report/)
#   --build DIR       build folder, default build/release
#   --mesh FILE       object mesh (default /usr/share/glmark2/models/cat.3ds)
#   --mesh-scale F    mesh units to metres (default 0.03: a ~15 cm cat)
#   --kpn-minutes M   override the recipe's KPN budget
#   --cull-minutes M  override the recipe's CullNet budget
#   --train N         override the recipe's number of training images
#   --backgrounds DIRS photographs for the backgrounds, folders separated by ':' (default:
#                     those of /usr/share/backgrounds/mate/nature and /usr/share/wallpapers
#                     that exist, from scripts/install-deps.sh; "none": procedural)
#   --pretrained DIR  start the KPN and CullNet from DIR/kpn.cnt and DIR/cullnet.cnt
#                     (train-kpn/train-cull --init; scripts/pretrain.sh makes them, on
#                     other objects than the cat); default models/pretrained when it holds
#                     both, "none": from scratch. The demo's KPN then fine-tunes at lr 6e-3
#   --kpn-extra "ARGS" more train-kpn options, appended (ablations: "--lr 1e-3")
#   --cull-extra "ARGS" more train-cull options, appended
#   --cullnet BIN     use this cullnet program instead of building one
#   --stop-after S    stop after step S: data, kpn, cull (default: run everything)
#   -h, --help
set -euo pipefail
cd "$(dirname "$0")/.."

recipe=demo
if [ $# -gt 0 ] && [[ "$1" != -* ]]; then recipe=$1; shift; fi
seed=1
out=out/accuracy
report_copy=""
build=build/release
mesh=/usr/share/glmark2/models/cat.3ds
mesh_scale=0.03
kpn_minutes="" cull_minutes="" n_train=""
backgrounds=auto
cullnet=""
stop_after=""
pretrained=auto
kpn_extra=() cull_extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seed) seed=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --report) report_copy=$2; shift 2 ;;
    --build) build=$2; shift 2 ;;
    --mesh) mesh=$2; shift 2 ;;
    --mesh-scale) mesh_scale=$2; shift 2 ;;
    --kpn-minutes) kpn_minutes=$2; shift 2 ;;
    --cull-minutes) cull_minutes=$2; shift 2 ;;
    --train) n_train=$2; shift 2 ;;
    --backgrounds) backgrounds=$2; shift 2 ;;
    --cullnet) cullnet=$2; shift 2 ;;
    --pretrained) pretrained=$2; shift 2 ;;
    --stop-after) stop_after=$2; shift 2 ;;
    --kpn-extra) read -r -a kpn_extra <<< "$2"; shift 2 ;;
    --cull-extra) read -r -a cull_extra <<< "$2"; shift 2 ;;
    -h|--help) sed -n '2,44p' "$0"; exit 0 ;;
    *) echo "accuracy.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done

case "$recipe" in
  # tuned_lr: the KPN's lr when it starts from the pretrained networks (docs/accuracy.md,
  # "Fine-tuning lr and the pick": the demo's argmax 58.2 / 61.6 % at train-kpn's 3e-3,
  # 60.6 / 64.8 % at 6e-3, seeds 1 / 2); empty: train-kpn's default. `long` was not measured
  # at another lr.
  demo) : "${n_train:=1000}" "${kpn_minutes:=7}" "${cull_minutes:=3}"; epochs1=10; epochs2=80
        n_train_eval=100; tuned_lr=6e-3 ;;
  long) : "${n_train:=8000}" "${kpn_minutes:=60}" "${cull_minutes:=15}"; epochs1=6; epochs2=54
        n_train_eval=300; tuned_lr="" ;;
  *) echo "accuracy.sh: unknown recipe '$recipe' (demo or long)" >&2; exit 2 ;;
esac
[ -f "$mesh" ] || { echo "accuracy.sh: mesh '$mesh' not found (install glmark2-data)" >&2; exit 1; }
if [ "$backgrounds" = auto ]; then
  backgrounds=""
  for d in /usr/share/backgrounds/mate/nature /usr/share/wallpapers; do
    [ -d "$d" ] && backgrounds=${backgrounds:+$backgrounds:}$d
  done
elif [ "$backgrounds" = none ]; then
  backgrounds=""
fi
if [ "$pretrained" = auto ]; then
  pretrained=none
  [ -f models/pretrained/kpn.cnt ] && [ -f models/pretrained/cullnet.cnt ] && pretrained=models/pretrained
fi
kpn_init=() cull_init=() kpn_lr=()
if [ "$pretrained" != none ]; then
  for f in kpn.cnt cullnet.cnt; do
    [ -f "$pretrained/$f" ] || { echo "accuracy.sh: --pretrained $pretrained has no $f" >&2; exit 1; }
  done
  kpn_init=(--init "$pretrained/kpn.cnt")
  # The recipe's fine-tuning lr, unless --kpn-extra sets one.
  if [ -n "$tuned_lr" ] && [[ " ${kpn_extra[*]-} " != *" --lr "* ]]; then
    kpn_lr=(--lr "$tuned_lr")
  fi
  cull_init=(--init "$pretrained/cullnet.cnt")
fi

# OpenMP threads spin briefly at barriers, then sleep: spinning doubled the KPN loop's speed
# on an idle 2-core machine against OMP_WAIT_POLICY=passive, and a short spin count keeps
# a shared machine from the cost of long spins (docs/kernels.md, "OpenMP waiting").
[ -n "${OMP_WAIT_POLICY:-}" ] || export GOMP_SPINCOUNT=${GOMP_SPINCOUNT:-10000}

start=$(date +%s)
run=$out/${recipe}_s$seed
mkdir -p "$run"
log=$run/steps.txt
source scripts/lib/train_steps.sh

[ -n "$cullnet" ] || build_cullnet "$build"

# The demo's object and LINEMOD-like tabletop views of the upright cat.
views=(--up y --elevation 0,80 --inplane 30 --size 320x240 --mesh "$mesh" --mesh-scale "$mesh_scale")
[ -n "$backgrounds" ] && views+=(--backgrounds "$backgrounds")
# synth_once DIR COUNT SPLIT_TEST SEED: renders unless DIR holds the same finished render.
synth_once() {
  local dir=$1 count=$2 split=$3 s=$4
  local args="${views[*]} --count $count --split-test $split --seed $s"
  if [ -f "$dir/.complete" ] && [ "$(cat "$dir/.complete")" = "$args" ]; then return; fi
  step "render $count images into $dir (seed $s)"
  rm -rf "$dir"
  "$cullnet" synth "${views[@]}" --count "$count" --split-test "$split" --seed "$s" \
    --out "$dir" --quiet
  echo "$args" > "$dir/.complete"
}
data=$out/data
synth_once "$data/test" 500 1 1001
synth_once "$data/val" 200 1 1002
synth_once "$data/train_$recipe" "$n_train" 0 1
train_data=$data/train_$recipe
[ "$stop_after" = data ] && exit 0

bg_args=()
[ -n "$backgrounds" ] && bg_args=(--backgrounds "$backgrounds")
step "train the KPN ($recipe: $n_train images, budget $kpn_minutes min, from ${kpn_init[1]:-scratch}${kpn_lr[1]:+, lr ${kpn_lr[1]}})"
train "$run/kpn/kpn.cnt" "$run/kpn/kpn_checkpoint.cnt" \
  "$cullnet" train-kpn --data "$train_data" --out "$run/kpn" --width 0.125 --input-size 160 \
  --epochs-stage1 "$epochs1" --epochs-stage2 "$epochs2" --batch 8 --seed "$seed" \
  --checkpoint-every 200 --max-seconds $(( kpn_minutes * 60 )) "${bg_args[@]}" "${kpn_init[@]}" \
  ${kpn_lr[@]+"${kpn_lr[@]}"} ${kpn_extra[@]+"${kpn_extra[@]}"}

[ "$stop_after" = kpn ] && exit 0

step "train CullNet (budget $cull_minutes min, from ${cull_init[1]:-scratch})"
train "$run/cull/cullnet.cnt" "$run/cull/cullnet_checkpoint.cnt" \
  "$cullnet" train-cull --data "$train_data" --kpn "$run/kpn/kpn.cnt" --out "$run/cull" \
  --width 0.125 --seed "$seed" --max-seconds $(( cull_minutes * 60 )) "${cull_init[@]}" \
  ${cull_extra[@]+"${cull_extra[@]}"}

[ "$stop_after" = cull ] && exit 0

nets=(--kpn "$run/kpn/kpn.cnt" --cull "$run/cull/cullnet.cnt")
step "bias correction from the validation split"
"$cullnet" bias --data "$data/val" --split test "${nets[@]}" --out "$run/bias.json" --no-progress

step "evaluate on the 500 test images"
"$cullnet" eval --data "$data/test" --split test "${nets[@]}" --bias "$run/bias.json" \
  --k 1,6,16 --out "$run/report" --no-progress \
  --learning-curves "$run/kpn/kpn_log.jsonl,$run/cull/cullnet_log.jsonl"
step "evaluate on $n_train_eval training images"
"$cullnet" eval --data "$train_data" --split train "${nets[@]}" --bias "$run/bias.json" \
  --k 1,6,16 --out "$run/report_train" --max-images "$n_train_eval" --overlays 0 --no-progress

commit=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
[ -z "$(git status --porcelain --untracked-files=no 2>/dev/null)" ] || commit="$commit+changes"
cpu=$(lscpu 2>/dev/null | sed -n 's/^Model name: *//p' | head -1)
step "done in $(( $(date +%s) - start )) s (commit $commit, $(nproc) cores, $cpu)"
{
  echo "# Accuracy benchmark: recipe $recipe, seed $seed"
  echo
  echo "$(date -u +%F), commit $commit, $(nproc) cores ($cpu), $(( $(date +%s) - start )) s in all"
  echo
  echo "Networks started from: ${pretrained/#none/scratch (no pretrained networks)}${kpn_lr[1]:+; KPN lr ${kpn_lr[1]}}"
  [ ${#kpn_extra[@]} -eq 0 ] || echo "Extra train-kpn options: ${kpn_extra[*]}"
  [ ${#cull_extra[@]} -eq 0 ] || echo "Extra train-cull options: ${cull_extra[*]}"
  echo
  echo "## Test split (500 images, never trained on)"
  cat "$run/report/metrics.md"
  echo
  echo "## $n_train_eval training images"
  cat "$run/report_train/metrics.md"
} > "$run/summary.md"
if [ -n "$report_copy" ]; then
  mkdir -p "$report_copy"
  cp -r "$run/report/." "$report_copy/"
  cp "$run/summary.md" "$log" "$report_copy/"
fi
cat "$run/report/metrics.md"
