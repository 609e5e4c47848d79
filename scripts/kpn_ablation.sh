#!/usr/bin/env bash
# A fixed-iteration KPN ablation on the accuracy benchmark's demo data (docs/accuracy.md,
# "Optimiser"): for each NAME:ARGS, trains a KPN for 1250 iterations (10 epochs of the 1000
# training images, stage 2 from epoch 1, lr / 10 at epochs 5 and 7; width 0.125 and input
# 160 unless ARGS give --width or --input-size) with the extra train-kpn ARGS, evaluates
# its argmax on the first 200 test images, and appends one line to <out>/summary.txt. A
# fixed number of iterations makes the result independent of how busy the machine is (only
# the seconds change). Finished configurations are skipped.
#
# Usage: scripts/kpn_ablation.sh [--out DIR] [--cullnet BIN] [--epochs S1,S2] NAME:ARGS...
#   e.g. scripts/kpn_ablation.sh "adam3e-3:--optimizer adam --lr 3e-3" "sgd:--optimizer sgd"
#   --epochs S1,S2: epochs of stage 1 and stage 2 instead of 1,9 (125 iterations each).
# Needs the benchmark data: bash scripts/accuracy.sh demo --stop-after data
set -uo pipefail
cd "$(dirname "$0")/.."
out=out/ablation
bin=build/release/apps/cullnet
epochs=1,9
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=$2; shift 2 ;;
    --cullnet) bin=$2; shift 2 ;;
    --epochs) epochs=$2; shift 2 ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) break ;;
  esac
done
[[ "$epochs" =~ ^[0-9]+,[0-9]+$ ]] ||
  { echo "kpn_ablation.sh: --epochs wants S1,S2 (two whole numbers), got '$epochs'" >&2; exit 2; }
[ $# -gt 0 ] || { echo "kpn_ablation.sh: give at least one NAME:ARGS (see --help)" >&2; exit 2; }
data=out/accuracy/data
[ -f "$data/train_demo/.complete" ] && [ -f "$data/test/.complete" ] ||
  { echo "kpn_ablation.sh: no benchmark data in $data (bash scripts/accuracy.sh demo --stop-after data)" >&2; exit 1; }
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-passive}
bg=""
for d in /usr/share/backgrounds/mate/nature /usr/share/wallpapers; do
  [ -d "$d" ] && bg=${bg:+$bg:}$d
done
mkdir -p "$out"
for cfg in "$@"; do
  name=${cfg%%:*}; args=${cfg#*:}
  [ "$name" = "$cfg" ] && args=""
  d=$out/$name
  [ -f "$d/report/metrics.json" ] && { echo "(kept $d)"; continue; }
  rm -rf "$d"; mkdir -p "$d"
  s=$(date +%s)
  # shellcheck disable=SC2086  # ARGS are train-kpn options, split on purpose
  # ARGS may give their own --width / --input-size (CLI11 takes each option once).
  net=()
  [[ " $args " == *" --width "* ]] || net+=(--width 0.125)
  [[ " $args " == *" --input-size "* ]] || net+=(--input-size 160)
  "$bin" train-kpn --data "$data/train_demo" --out "$d/kpn" "${net[@]}" \
    --batch 8 --epochs-stage1 "${epochs%,*}" --epochs-stage2 "${epochs#*,}" --seed 1 --checkpoint-every 1000 --no-progress \
    ${bg:+--backgrounds "$bg"} $args > "$d/train.log" 2>&1 || { echo "$name: train-kpn failed, see $d/train.log" >&2; continue; }
  t=$(date +%s)
  "$bin" eval --data "$data/test" --split test --kpn "$d/kpn/kpn.cnt" --k 1 --max-images 200 \
    --out "$d/report" --no-progress --overlays 0 > "$d/eval.log" 2>&1 || { echo "$name: eval failed, see $d/eval.log" >&2; continue; }
  line="$name ($args): train $((t - s)) s, eval $(( $(date +%s) - t )) s: $(grep -m1 'kpn-argmax | 1 | no' "$d/report/metrics.md")"
  echo "$line" | tee -a "$out/summary.txt"
done
