#!/bin/bash
# SPDX-License-Identifier: MIT
# The continuation chain (scripts/continue_cpu.sh, `make continue`) end to end on the shipped
# furniture view from the shipped models, with its configs cut to a few iterations: the four 2D
# runs from the shipped 2D model (as it is, with the mask head's fine features started at zero,
# with the relative depth error, with both), the winner among them, their scores beside the starting model's
# on every list, the 3D stage
# carried over to the new 2D model (its iterations counted on from the shipped model's 10000,
# exported with the lift threshold), the two pairs' paper tables, and a rerun that repeats nothing.
# Step 1's generator is left out (SYNTH_BIN=true): `synth` has tests of its own.
#   tests/continue/run.sh PANOPTIC3D SOURCE_DIR
source "$(dirname "$0")/../shell_test.sh" continue
bin=${1:?panoptic3d binary}
src=${2:?source dir}

one_view_dataset "$src"
# The two configs the chain trains with, cut short; the 3D run starts at the shipped model's 10000
# iterations.
copy_resources "$src"
edit_config cpu_continue2d 's/"lr_steps": \[[^]]*\]/"lr_steps": [4, 5]/' "lr_steps"
edit_config cpu 's/"validate_every": [0-9]+/"validate_every": 2/g' "validate_every"
edit_config cpu 's/"validation_images": [0-9]+/"validation_images": 1/g' "validation_images"
edit_config cpu 's/"checkpoint_every": [0-9]+/"checkpoint_every": 2/g' "checkpoint_every"
edit_config cpu_adapt3d 's/"iterations": [0-9]+/"iterations": 10003/' "iterations"
edit_config cpu_adapt3d 's/"lr_steps": \[[^]]*\]/"lr_steps": [10002]/' "lr_steps"

out=$work/runs
chain() {  # log file
  P3D_DATA_DIR=$res SYNTH_BIN=true P3D_THREADS=1 CONTINUE_MODEL2D=$src/models/model2d_cpu.pt \
    CONTINUE_MODEL3D=$src/models/panoptic_cpu.pt CONTINUE_MODEL_IC=$src/models/panoptic_cpu_ic.pt \
    bash "$res/scripts/continue_cpu.sh" "$bin" "$data" "$out" 6 > "$1" 2>&1
}
chain "$work/first.log" || { cat "$work/first.log"; fail "the chain failed"; }

run2d=$out/continue2d
runs2d=(cpu_continue2d cpu_continue2d_fine_masks cpu_continue2d_rel_depth cpu_continue2d_fine_masks_rel_depth)
for c in "${runs2d[@]}"; do
  [[ $(tail -1 "$run2d/$c/losses.csv" | cut -d, -f1) == 6 ]] || fail "the 2D run $c did not stop at its 6 iterations"
done
grep -q "not in it, so started at zero: detection.mask_lateral_layer1, detection.mask_lateral_layer2" "$work/first.log" ||
  { cat "$work/first.log"; fail "the fine-mask run did not start its fine convolutions at zero"; }
[[ -s $run2d/model2d_cpu.pt ]] || fail "no continue2d/model2d_cpu.pt"
# The exported model is the winner: no run has a lower sum of ranks (abs-rel ascending, mask AP50
# descending), and none with the same sum a higher mask AP50 or, equal there too, an earlier place.
chosen=$(< "$run2d/chosen.txt")
rank_sum() {  # config
  local a m ra=1 rm=1 o
  a=$(jq .depth_abs_rel "$run2d/$1/val.json")
  m=$(jq .mask_ap50 "$run2d/$1/val.json")
  for o in "${runs2d[@]}"; do
    [[ $o == "$1" ]] && continue
    jq -e --argjson a "$a" '.depth_abs_rel < $a' "$run2d/$o/val.json" > /dev/null && ra=$((ra + 1))
    jq -e --argjson m "$m" '.mask_ap50 > $m' "$run2d/$o/val.json" > /dev/null && rm=$((rm + 1))
  done
  echo $((ra + rm))
}
best=$(for c in "${runs2d[@]}"; do echo "$(rank_sum "$c") $c"; done | sort -n -k1,1 -s | head -1)
[[ $(rank_sum "$chosen") == "${best%% *}" ]] || fail "chosen.txt names $chosen, whose rank sum is not the lowest ($best)"
grep -qF "3. $run2d/model2d_cpu.pt ($chosen, the winner by val abs-rel and mask AP50)" "$work/first.log" ||
  { cat "$work/first.log"; fail "the log does not say which run was exported"; }
for m in init "${runs2d[@]}"; do
  for list in val test test_unseen_models; do
    [[ $(jq .num_images "$run2d/$m/$list.json") == 1 ]] || fail "$m/$list.json does not score the one view"
    grep -q "^| $list | $m | 1 | " "$run2d/lists.md" || fail "lists.md has no row for $m on $list"
  done
done
# The starting model scored is the shipped one: its val and test views are the same view.
[[ $(jq .depth_abs_rel "$run2d/init/val.json") == "$(jq .depth_abs_rel "$run2d/init/test.json")" ]] ||
  fail "the starting model scores the same view differently"
for c in "${runs2d[@]}"; do
  [[ $(jq .depth_abs_rel "$run2d/init/test.json") != "$(jq .depth_abs_rel "$run2d/$c/test.json")" ]] ||
    fail "the continued 2D model $c scores as the starting one: did it train?"
done

run3d=$out/adapt3d
grep -q 'validation @10002' "$work/first.log" || { cat "$work/first.log"; fail "the 3D run did not count on from 10000"; }
[[ $(tail -1 "$run3d/losses.csv" | cut -d, -f1) == 10003 ]] || fail "the 3D run did not stop at 10003"
grep -q "^export-3d: .* (float16), model3d.lift_score_threshold=0.3 -> $run3d/panoptic_cpu.pt" "$work/first.log" ||
  { cat "$work/first.log"; fail "the 3D model was not exported with the lift threshold 0.3"; }
"$bin" reconstruct "$sample/synth-4-00000/rgb_0000.png" --model "$run3d/panoptic_cpu.pt" --out "$work/rc" > "$work/rc.log" 2>&1 ||
  { cat "$work/rc.log"; fail "the new panoptic model does not reconstruct"; }
for pair in new start; do
  table=$out/paper_tables_$pair/paper_tables.md
  for method in "w/o instance propagation + IC" "full" "full, ground-truth depth and 2D instances"; do
    grep -qF "| $method |" "$table" || fail "paper_tables_$pair has no row '$method'"
  done
done
[[ $(grep '^| full |' "$out/paper_tables_new/paper_tables.md") != "$(grep '^| full |' "$out/paper_tables_start/paper_tables.md")" ]] ||
  fail "the two pairs' full rows are the same: is the new pair the start?"

sums=$(digest "$out")
chain "$work/second.log" || { cat "$work/second.log"; fail "the rerun failed"; }
grep -q "done: $out/paper_tables_new/paper_tables.md" "$work/second.log" || { cat "$work/second.log"; fail "the rerun did not reach the end"; }
# Only the chain's step lines and the tables it prints: no command trained or scored.
! grep -Ev '^(continue \[|\| )' "$work/second.log" > "$work/ran.log" ||
  { cat "$work/second.log"; fail "the rerun ran commands again: $(head -1 "$work/ran.log")"; }
[[ $(digest "$out") == "$sums" ]] || fail "the rerun changed files of the finished chain"
echo "continue test: the chain ran from the shipped models to both pairs' tables, and a rerun repeated nothing"
