#!/bin/bash
# SPDX-License-Identifier: MIT
# The retraining chain (scripts/retrain_cpu.sh, `make retrain`) end to end on the shipped furniture
# view, with the cpu configs cut to a dozen iterations: the 2D ablation and its table, the
# winner, the 2D model and its four evaluations, the stop until configs/cpu.json holds the
# training list's class weights, the two 3D runs side by side, the paper's tables, and a rerun
# that repeats nothing. Step 1's generator is left out (SYNTH_BIN=true): `synth` has tests of its
# own, and the chain only calls it.
#   tests/retrain/run.sh PANOPTIC3D SOURCE_DIR
source "$(dirname "$0")/../shell_test.sh" retrain
bin=${1:?panoptic3d binary}
src=${2:?source dir}

one_view_dataset "$src"
# The configs, cut short.
copy_resources "$src"
edit_config cpu 's/"iterations": [0-9]+/"iterations": 12/g' "iterations"
edit_config cpu 's/"lr_steps": \[[^]]*\]/"lr_steps": [8, 10]/g' "lr_steps"
edit_config cpu 's/"level_start": \[[^]]*\]/"level_start": [0, 3, 6]/' "level_start"
edit_config cpu 's/"checkpoint_every": [0-9]+/"checkpoint_every": 5/g' "checkpoint_every"
edit_config cpu 's/"validate_every": [0-9]+/"validate_every": 6/g' "validate_every"
edit_config cpu 's/"validation_images": [0-9]+/"validation_images": 1/g' "validation_images"

out=$work/runs
chain() {  # log file
  P3D_DATA_DIR=$res SYNTH_BIN=true P3D_THREADS=1 bash "$res/scripts/retrain_cpu.sh" "$bin" "$data" "$out" 6 > "$1" 2>&1
}

# 1. Up to the stop: the ablation, the winner, the 2D model and its scores.
status=0
chain "$work/first.log" || status=$?
[[ $status == 3 ]] || { cat "$work/first.log"; fail "the first run ended with exit $status, not the class-weight stop (3)"; }
grep -q "stop: configs/cpu.json's semantic_class_weights .* are not the training list's .*class_weights_train.json" "$work/first.log" ||
  { cat "$work/first.log"; fail "the stop does not name the class weights it wants"; }
variants=(cpu cpu_blur_noise cpu_weight_decay cpu_blur_noise_weight_decay)
"$bin" doctor 2>/dev/null | grep -q '^bfloat16 convolutions (LibTorch oneDNN): yes$' && variants+=(cpu_bf16)
rows=$(grep -c '^| cpu' "$out/ablation2d/table.md") || true
[[ $rows == "${#variants[@]}" ]] || fail "the ablation table has $rows rows, not one per variant (${variants[*]})"
for v in "${variants[@]}"; do
  [[ $(jq .num_images "$out/ablation2d/$v/val.json") == 1 ]] || fail "$v: val.json does not score the one val view"
  grep -q "^| $v | 1 | " "$out/ablation2d/table.md" || fail "the ablation table has no row for $v"
done
winner=$(cat "$out/ablation2d/winner.txt")
[[ " ${variants[*]} " == *" $winner "* ]] || fail "the winner '$winner' is not a variant"
[[ $(jq -r .train2d.iterations "$out/train2d/config.json") == 12 ]] || fail "train2d/config.json is not the cut config"
[[ $(tail -1 "$out/train2d/losses.csv" | cut -d, -f1) -le 12 ]] || fail "the 2D run went past its 12 iterations"
[[ -s $out/train2d/model2d_cpu.pt ]] || fail "no train2d/model2d_cpu.pt"
for e in eval_val_coco eval_test_coco eval_test_default eval_test_unseen_models_coco; do
  [[ $(jq .num_images "$out/train2d/$e.json") == 1 ]] || fail "train2d/$e.json does not score its one view"
done
[[ ! -e $out/train3d ]] || fail "a 3D run began before the class weights were in the config"

# 2. The class weights into the config, as the stop asks: the 3D runs and the tables.
weights=$(jq -c .semantic_class_weights "$out/class_weights_train.json" | sed 's/,/, /g')
edit_config cpu "s/\"semantic_class_weights\": *\[[^]]*\]/\"semantic_class_weights\": $weights/" "semantic_class_weights"
chain "$work/second.log" || { cat "$work/second.log"; fail "the second run failed"; }
grep -q '^\[cpu\] .*validation @12' "$work/second.log" || { cat "$work/second.log"; fail "no validation line of the cpu 3D run"; }
grep -q '^\[cpu_ic\] .*validation @12' "$work/second.log" || { cat "$work/second.log"; fail "no validation line of the cpu_ic 3D run"; }
[[ -s $out/train3d/panoptic_cpu.pt && -s $out/train3d_ic/panoptic_cpu_ic.pt ]] || fail "a 3D model file is missing"
[[ $(jq -r .model3d.use_instances "$out/train3d_ic/config.json") == false ]] || fail "train3d_ic is not the IC config"
table=$out/paper_tables/paper_tables.md
for method in "back-projection (w/o 3D)" "w/o instance propagation + IC" "full" "full, ground-truth depth" \
              "full, ground-truth 2D instances" "full, ground-truth depth and 2D instances"; do
  grep -qF "| $method |" "$table" || fail "paper_tables.md has no row '$method'"
done

# 3. A rerun repeats nothing.
sums=$(digest "$out")
chain "$work/third.log" || { cat "$work/third.log"; fail "the rerun failed"; }
grep -q "done: $table" "$work/third.log" || { cat "$work/third.log"; fail "the rerun did not reach the end"; }
# Only the chain's step lines and the ablation table it prints: no command trained or scored.
! grep -Ev '^(retrain \[|\| )' "$work/third.log" > "$work/ran.log" ||
  { cat "$work/third.log"; fail "the rerun ran commands again: $(head -1 "$work/ran.log")"; }
[[ $(digest "$out") == "$sums" ]] ||
  { cat "$work/third.log"; fail "the rerun changed files of the finished chain"; }
echo "retrain test: the chain ran to its tables, stopped for the class weights, and a rerun repeated nothing"
