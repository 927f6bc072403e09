#!/bin/bash
# SPDX-License-Identifier: MIT
# The 2D stage's augmentation / weight-decay / precision ablation: the cpu config and its four
# variants (configs/cpu_blur_noise.json, cpu_weight_decay.json, cpu_blur_noise_weight_decay.json,
# cpu_bf16.json) trained
# from scratch for the same number of iterations on the same training list (same seed), then
# scored by `evaluate-2d` on the validation list (COCO setting: score 0.05, 100 detections). Two
# variants run at a time on one LibTorch thread each (see below).
#   scripts/ablation_2d.sh PANOPTIC3D DATA_ROOT OUT_ROOT ITERATIONS [VAL_IMAGES]
# Resumable: a variant with OUT_ROOT/<config>/val.json is done; one with a checkpoint continues
# from it (`train --resume`). Writes OUT_ROOT/table.md (one row per variant) at the end.
# VAL_IMAGES (default 0: all) limits the evaluation to that many views spread over the list.
# ABLATION_CONFIGS (space-separated config names) replaces the list of variants; ABLATION_INIT (a
# 2D model file) starts every variant from its weights (`train --init`, a fine-tuning ablation)
# and adds its own evaluation as the table's first row, `init`. E.g. the input-size pair:
#   ABLATION_CONFIGS="cpu_finetune cpu_input320_finetune" ABLATION_INIT=models/model2d_cpu.pt \
#   scripts/ablation_2d.sh PANOPTIC3D DATA_ROOT runs/finetune2d 4000
set -euo pipefail
here=${P3D_HERE:-$(cd "$(dirname "$0")/.." && pwd)}
source "$here/scripts/run_from_copy.sh" ABLATION "$@"
bin=${1:?panoptic3d binary}
data=${2:?data root}
out=${3:?output root}
iterations=${4:?iterations}
val_images=${5:-0}
init=${ABLATION_INIT:-}
[[ -z $init || -f $init ]] || { echo "ablation-2d: ABLATION_INIT=$init: no such model file" >&2; exit 1; }
if [[ -n ${ABLATION_CONFIGS:-} ]]; then
  read -r -a configs <<< "$ABLATION_CONFIGS"
else
  configs=(cpu cpu_blur_noise cpu_weight_decay cpu_blur_noise_weight_decay cpu_bf16)
  # cpu_bf16 needs bfloat16 convolutions (AVX-512 CPUs): left out, and said, where there are none.
  if ! "$bin" doctor 2>/dev/null | grep -q '^bfloat16 convolutions (LibTorch oneDNN): yes$'; then
    echo "ablation-2d: this CPU has no bfloat16 convolutions: cpu_bf16 left out"
    configs=(cpu cpu_blur_noise cpu_weight_decay cpu_blur_noise_weight_decay)
  fi
fi
mkdir -p "$out"
score() {  # model file, run folder
  echo "ablation-2d: $(basename "$2"): evaluate-2d on val_list_3d.txt"
  OMP_WAIT_POLICY=PASSIVE "$bin" evaluate-2d --model "$1" --data-root "$data" \
    --list val_list_3d.txt --score-threshold 0.05 --max-detections 100 --max-images "$val_images" \
    --json "$2/val.json.tmp"
  mv "$2/val.json.tmp" "$2/val.json"
}
train_and_score() {  # config
  local c=$1 run="$out/$1" config=$1 start=()
  [[ $c != cpu ]] && config="$here/configs/$c.json"
  if [[ -f "$run/checkpoint.pt" ]]; then
    start=(--resume)
  elif [[ -n $init ]]; then
    start=(--init "$init")
  fi
  echo "ablation-2d: $c: training to $iterations iterations -> $run"
  OMP_WAIT_POLICY=PASSIVE "$bin" train --stage 2d --config "$config" --data-root "$data" --out "$run" \
    --iterations "$iterations" "${start[@]}"
  score "$run/checkpoint.pt" "$run"
}
if [[ -n $init ]]; then
  mkdir -p "$out/init"
  [[ -f "$out/init/val.json" ]] || score "$init" "$out/init"
fi
todo=()
for c in "${configs[@]}"; do
  [[ -f "$out/$c/val.json" ]] || todo+=("$c")
done
# Two variants at a time, one LibTorch thread each (lines prefixed with the config's name): on 2
# cores the 2D trainer makes ~17 % more iterations per second that way than one run on 2 threads
# (40 iterations on the new data: 0.505 s per iteration alone, 0.84 s each of two). An odd last
# one runs alone on every thread.
for (( i = 0; i < ${#todo[@]}; i += 2 )); do
  if (( i + 1 == ${#todo[@]} )); then
    train_and_score "${todo[i]}"
    continue
  fi
  P3D_THREADS=1 train_and_score "${todo[i]}" 2>&1 | sed -u "s/^/[${todo[i]}] /" &
  first=$!
  P3D_THREADS=1 train_and_score "${todo[i + 1]}" 2>&1 | sed -u "s/^/[${todo[i + 1]}] /" &
  second=$!
  status=0
  wait "$first" || status=$?
  wait "$second" || status=$?
  [[ $status == 0 ]] || { echo "ablation-2d: ${todo[i]} or ${todo[i + 1]} failed (exit $status)"; exit "$status"; }
done
{
  echo "| config | val views | depth abs-rel | RMSE (m) | δ1 | box AP | box AP50 | mask AP | mask AP50 |"
  echo "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
  rows=("${configs[@]}")
  [[ -n $init ]] && rows=(init "${configs[@]}")
  for c in "${rows[@]}"; do
    jq -r --arg c "$c" '"| \($c) | \(.num_images) | " + ([.depth_abs_rel, .depth_rmse, .depth_delta1, .box_ap, .box_ap50, .mask_ap, .mask_ap50]
      | map(. * 1000 | round / 1000 | tostring) | join(" | ")) + " |"' "$out/$c/val.json"
  done
} > "$out/table.md.tmp"
mv "$out/table.md.tmp" "$out/table.md"
cat "$out/table.md"
