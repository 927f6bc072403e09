#!/bin/bash
# SPDX-License-Identifier: MIT
# scripts/sweep_settings.sh on the shipped bedroom sample (2 views) with the shipped model: one row per
# setting, the model's own setting scoring what `evaluate` of its reconstruct prediction scores, a
# changed setting scored with it (its JSON differs), a rerun that computes nothing again, and a
# refused setting failing with the command's message.
#   tests/sweep/run.sh PANOPTIC3D SOURCE_DIR
source "$(dirname "$0")/../shell_test.sh" sweep
bin=${1:?panoptic3d binary}
src=${2:?source dir}
sample=$src/data/samples/front3d-bedroom
model=$src/models/panoptic_cpu.pt
sweep() { bash "$src/scripts/sweep_settings.sh" "$bin" "$model" "$sample" train_list_3d.txt 1 "$work/out" "$@"; }

sweep "" "model3d.prune_threshold=0.9" > "$work/first.txt" 2>&1 || { cat "$work/first.txt"; fail "the sweep failed"; }
[[ $(grep -c '^| ' "$work/out/sweep.md") == 4 ]] || { cat "$work/out/sweep.md"; fail "sweep.md has not one row per setting"; }
grep -q "^| the model's own | 2 | " "$work/out/sweep.md" || fail "no row of the model's own setting on the two views"
grep -q '^| model3d.prune_threshold=0.9 | 2 | ' "$work/out/sweep.md" || fail "no row of the changed setting"
# The model's own row is what reconstruct --pred-root and evaluate give by hand.
"$bin" reconstruct --model "$model" --pred-root "$work/pred" --data-root "$sample" --list train_list_3d.txt > /dev/null 2>&1
"$bin" evaluate --gt-root "$sample" --pred-root "$work/pred" --list train_list_3d.txt --voxel-size 0.06 --json "$work/own.json" > /dev/null 2>&1
[[ $(jq .prq "$work/out/model.json") == "$(jq .prq "$work/own.json")" ]] ||
  fail "the model's own PRQ $(jq .prq "$work/out/model.json") is not evaluate's $(jq .prq "$work/own.json")"
# prune 0.9 keeps fewer voxels of each level than the model's 0.5: another score.
[[ $(jq .prq "$work/out/model3d.prune_threshold_0.9.json") != "$(jq .prq "$work/own.json")" ]] ||
  fail "prune_threshold 0.9 scored as the model's own setting: the setting was not applied"
[[ ! -e $work/out/pred_model ]] || fail "the predictions were not removed"
# A rerun computes nothing (no log rewritten) and prints the same rows.
before=$(stat -c %Y "$work/out/model.log")
sleep 1
sweep "" "model3d.prune_threshold=0.9" > "$work/second.txt" 2>&1 || fail "the rerun failed"
[[ $(stat -c %Y "$work/out/model.log") == "$before" ]] || fail "the rerun computed the model's own setting again"
diff -q "$work/first.txt" "$work/second.txt" > /dev/null || fail "the rerun printed other rows"
# A setting reconstruct refuses: the sweep fails with its message.
status=0
sweep "model3d.levels=2" > "$work/bad.txt" 2>&1 || status=$?
[[ $status != 0 ]] || fail "a refused setting did not fail the sweep"
grep -q "model3d.levels is not an inference setting" "$work/bad.txt" || { cat "$work/bad.txt"; fail "the refusal is not named"; }
echo "sweep test: one row per setting, the model's own as evaluate scores it, a rerun that repeats nothing"
