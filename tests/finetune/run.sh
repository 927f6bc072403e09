#!/bin/bash
# SPDX-License-Identifier: MIT
# scripts/ablation_2d.sh as a fine-tuning ablation (ABLATION_CONFIGS + ABLATION_INIT, `make
# finetune-2d`) on the shipped bedroom sample, 2 iterations per variant: every variant starts from
# the shipped 2D model (`train --init`), the 320x240 variant trains at that input, the table has
# the init row first with what `evaluate-2d` of the shipped model gives by hand, and a rerun trains
# and scores nothing again.
#   tests/finetune/run.sh PANOPTIC3D SOURCE_DIR
source "$(dirname "$0")/../shell_test.sh" finetune
bin=${1:?panoptic3d binary}
src=${2:?source dir}
sample=$src/data/samples/front3d-bedroom
model=$src/models/model2d_cpu.pt
# The sample's two views are its training list; the ablation scores on val_list_3d.txt.
data=$work/data
mkdir -p "$data"
for f in "$sample"/*; do [[ $(basename "$f") == val_list_3d.txt ]] || ln -s "$f" "$data/$(basename "$f")"; done
cp "$sample/train_list_3d.txt" "$data/val_list_3d.txt"  # a file of its own: the sample stays as shipped
finetune() {
  ABLATION_CONFIGS="cpu_finetune cpu_input320_finetune" ABLATION_INIT=$model \
    bash "$src/scripts/ablation_2d.sh" "$bin" "$data" "$work/out" 2
}
finetune > "$work/first.txt" 2>&1 || { cat "$work/first.txt"; fail "the ablation failed"; }
for c in cpu_finetune cpu_input320_finetune; do
  grep -q "^\[$c\] .*initialised from $model" "$work/first.txt" || { cat "$work/first.txt"; fail "$c did not start from $model"; }
done
[[ $(jq -c '.model2d.input_size' "$work/out/cpu_input320_finetune/config.json") == "[320,240]" ]] ||
  fail "the 320x240 variant's run config is not at 320x240"
[[ $(jq -c '.model2d.input_size' "$work/out/cpu_finetune/config.json") == "[160,120]" ]] ||
  fail "the control's run config is not at 160x120"
rows=$(grep '^| ' "$work/out/table.md" | tail -n +3 | cut -d'|' -f2 | tr -d ' ' | tr '\n' ' ')
[[ $rows == "init cpu_finetune cpu_input320_finetune " ]] || { cat "$work/out/table.md"; fail "table rows: $rows"; }
"$bin" evaluate-2d --model "$model" --data-root "$data" --list val_list_3d.txt --score-threshold 0.05 \
  --max-detections 100 --json "$work/own.json" > /dev/null 2>&1
[[ $(jq -S . "$work/out/init/val.json") == "$(jq -S . "$work/own.json")" ]] ||
  fail "the init row is not evaluate-2d of the model file"
before=$(stat -c %Y "$work/out/cpu_input320_finetune/val.json")
sleep 1
finetune > "$work/second.txt" 2>&1 || { cat "$work/second.txt"; fail "the rerun failed"; }
! grep -q "training to\|evaluate-2d on" "$work/second.txt" || { cat "$work/second.txt"; fail "the rerun trained or scored again"; }
[[ $(stat -c %Y "$work/out/cpu_input320_finetune/val.json") == "$before" ]] || fail "the rerun rewrote a score"
# A model file that is not there: one line, before anything runs.
status=0
ABLATION_INIT=$work/none.pt bash "$src/scripts/ablation_2d.sh" "$bin" "$data" "$work/out2" 2 > "$work/bad.txt" 2>&1 || status=$?
[[ $status != 0 ]] && grep -q "ABLATION_INIT=$work/none.pt: no such model file" "$work/bad.txt" ||
  { cat "$work/bad.txt"; fail "a missing ABLATION_INIT was not refused by name"; }
[[ ! -e $work/out2 ]] || fail "a refused run made its folder"
echo "finetune test: both variants from the model file, the 320x240 one at its input, the init row, a rerun that repeats nothing"
