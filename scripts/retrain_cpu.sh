#!/bin/bash
# SPDX-License-Identifier: MIT
# The whole retraining of the shipped cpu models on the dataset, as one resumable chain (make
# retrain): every step leaves a file that marks it done, so rerunning the script after an
# interruption (a killed job, a reboot) continues where it stopped and repeats nothing.
#   scripts/retrain_cpu.sh PANOPTIC3D DATA_ROOT OUT_ROOT [ABLATION_ITERATIONS]
# SYNTH_BIN (default PANOPTIC3D) generates step 1: a dataset begun by one binary is finished by it.
# Steps (outputs under OUT_ROOT unless said):
#  1. the dataset: `panoptic3d synth` resumes the 1000 rooms of seed 1 into DATA_ROOT; then the
#     3D stage's class weights on 800 views of its training list (class_weights_train.json);
#  2. the 2D ablation (scripts/ablation_2d.sh into OUT_ROOT/ablation2d, ABLATION_ITERATIONS each);
#  3. the winner (ablation2d/winner.txt): the variant with the lowest sum of its ranks by val
#     depth abs-rel (lower is better) and by val mask AP50 (higher is better), ties broken by mask
#     AP50, then in favour of the plain cpu config;
#  4. the 2D model: the winner's run is copied to train2d and continued with --resume (its own
#     config.json, the config it was started with) to train2d.iterations (same as training them straight: every random choice is derived
#     from (seed, iteration)), exported (train2d/model2d_cpu.pt, float16) and scored by
#     `evaluate-2d` on the val, test and test_unseen_models lists (COCO setting 0.05 / 100; the
#     test list also at the model's settings);
#  5. (only once configs/cpu.json's semantic_class_weights are those of step 1) the 3D stage on that 2D model (configs/cpu.json into train3d, exported to
#     train3d/panoptic_cpu.pt) and, at the same time, the "w/o instance propagation + IC" baseline
#     (configs/cpu_ic.json into train3d_ic, train3d_ic/panoptic_cpu_ic.pt);
#  6. the paper's tables (`panoptic3d paper-tables`, with the oracle-instance row) on the test list
#     into paper_tables.
# Nothing is copied to models/: shipping is a reviewed commit.
set -euo pipefail
here=${P3D_HERE:-$(cd "$(dirname "$0")/.." && pwd)}
source "$here/scripts/run_from_copy.sh" RETRAIN "$@"
bin=${1:?panoptic3d binary}
data=${2:?data root}
out=${3:?output root}
ablation_iterations=${4:-3000}
export OMP_WAIT_POLICY=PASSIVE
# malloc's large blocks (the 64-134 MB volumes each 3D sample inflates) on transparent huge pages:
# 25 iterations of the 3D trainer with every level, alternating runs: 20.5-20.7 s -> 19.0-19.4 s.
export GLIBC_TUNABLES=glibc.malloc.hugetlb=1
mkdir -p "$out"
say() { echo "retrain [$(date -u +%FT%TZ)]: $*"; }

say "1. dataset $data"
"${SYNTH_BIN:-$bin}" synth --out "$data" --rooms 1000 --seed 1 --threads 2

# The 3D stage's class weights belong to the training list: computed here, and step 5 stops until
# configs/cpu.json holds them (a model3d change is a reviewed commit, and --resume refuses a run
# whose model3d config changed afterwards).
class_weights=$out/class_weights_train.json
if [[ ! -f $class_weights ]]; then
  say "1b. class weights on 800 views of the training list"
  "$bin" class-weights --config cpu --data-root "$data" --list train_list_3d.txt --max-images 800 --json "$class_weights.tmp"
  mv "$class_weights.tmp" "$class_weights"
fi

say "2. 2D ablation, $ablation_iterations iterations per variant"
"$here/scripts/ablation_2d.sh" "$bin" "$data" "$out/ablation2d" "$ablation_iterations"

say "3. the winner"
if [[ ! -f $out/ablation2d/winner.txt ]]; then
  # Every variant the ablation scored (scripts/ablation_2d.sh's list; it finished all of them),
  # cpu first: a tie goes to it.
  variants=()
  if [[ -f $out/ablation2d/cpu/val.json ]]; then variants+=(cpu); fi
  for val in "$out"/ablation2d/*/val.json; do
    c=$(basename "$(dirname "$val")")
    if [[ $c != cpu ]]; then variants+=("$c"); fi
  done
  "$here/scripts/ablation_winner.sh" "$out/ablation2d" "${variants[@]}" > "$out/ablation2d/winner.txt.tmp"
  mv "$out/ablation2d/winner.txt.tmp" "$out/ablation2d/winner.txt"
fi
winner=$(cat "$out/ablation2d/winner.txt")
say "   winner: $winner"

say "4. 2D model from $winner"
run2d=$out/train2d
model2d=$run2d/model2d_cpu.pt
if [[ ! -f $model2d ]]; then
  if [[ ! -d $run2d ]]; then
    cp -r "$out/ablation2d/$winner" "$run2d.tmp"
    mv "$run2d.tmp/val.json" "$run2d.tmp/val_at_ablation.json"
    mv "$run2d.tmp" "$run2d"
  fi
  "$bin" train --stage 2d --config "$run2d/config.json" --data-root "$data" --out "$run2d" --resume
  "$bin" export-2d --checkpoint "$run2d/checkpoint.pt" --out "$model2d.tmp"
  mv "$model2d.tmp" "$model2d"
fi
evaluate_2d() {  # list json [extra options]
  local list=$1 json=$2; shift 2
  [[ -f $json ]] && return 0
  "$bin" evaluate-2d --model "$model2d" --data-root "$data" --list "$list" --json "$json.tmp" "$@"
  mv "$json.tmp" "$json"
}
evaluate_2d val_list_3d.txt "$run2d/eval_val_coco.json" --score-threshold 0.05 --max-detections 100
evaluate_2d test_list_3d.txt "$run2d/eval_test_coco.json" --score-threshold 0.05 --max-detections 100
evaluate_2d test_list_3d.txt "$run2d/eval_test_default.json"
evaluate_2d test_unseen_models_list_3d.txt "$run2d/eval_test_unseen_models_coco.json" --score-threshold 0.05 --max-detections 100

train_3d() {  # config run_dir model_file
  local config=$1 run=$2 model=$3
  [[ -f $model ]] && return 0
  local resume=(--model2d "$model2d")
  [[ -f $run/checkpoint.pt ]] && resume=(--resume)
  say "5. 3D stage, config $config -> $run"
  "$bin" train --stage 3d --config "$config" --data-root "$data" --out "$run" "${resume[@]}"
  "$bin" export-3d --checkpoint "$run/checkpoint.pt" --out "$model.tmp"
  mv "$model.tmp" "$model"
}
want=$(jq -c '.semantic_class_weights' "$class_weights")
have=$(grep -o '"semantic_class_weights": *\[[^]]*\]' "$here/configs/cpu.json" | sed 's/^[^:]*: *//' | jq -c .)
if [[ $want != "$have" ]]; then
  say "stop: configs/cpu.json's semantic_class_weights $have are not the training list's $want" \
      "($class_weights): put them in the config, commit, rerun"
  exit 3
fi
# The two 3D runs side by side, one LibTorch thread each: on 2 cores that is ~20 % more iterations
# per second than one after the other on 2 threads (25 iterations of the trainer on the new data,
# generator paused: 0.72 s per iteration alone on 2 threads, 1.15 s each of two on 1 thread).
# Their lines are prefixed with the config's name.
P3D_THREADS=1 train_3d cpu "$out/train3d" "$out/train3d/panoptic_cpu.pt" 2>&1 | sed -u 's/^/[cpu] /' &
cpu_job=$!
P3D_THREADS=1 train_3d cpu_ic "$out/train3d_ic" "$out/train3d_ic/panoptic_cpu_ic.pt" 2>&1 | sed -u 's/^/[cpu_ic] /' &
ic_job=$!
status=0
wait "$cpu_job" || status=$?
wait "$ic_job" || status=$?
[[ $status == 0 ]] || { say "5. a 3D run failed (exit $status)"; exit "$status"; }

say "6. paper tables"
if [[ ! -f $out/paper_tables/paper_tables.md ]]; then
  "$bin" paper-tables --data-root "$data" --list test_list_3d.txt --model "$out/train3d/panoptic_cpu.pt" \
    --model-ic "$out/train3d_ic/panoptic_cpu_ic.pt" --oracle-instances --out "$out/paper_tables"
fi
say "done: $out/paper_tables/paper_tables.md"
