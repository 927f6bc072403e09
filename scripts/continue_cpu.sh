#!/bin/bash
# SPDX-License-Identifier: MIT
# The shipped cpu models trained on, as one resumable chain (make continue): the shipped 2D model
# continued on the dataset's training list, the shipped 3D stage carried over to it, and both
# pairs in the paper's tables on the same test views, so that the next reviewed commit can ship
# the new pair or keep the old. Every step leaves a file that marks it done: rerunning after an
# interruption (the job killed, the machine gone) continues where it stopped and repeats nothing.
#   scripts/continue_cpu.sh PANOPTIC3D DATA_ROOT OUT_ROOT [CONTINUE2D_ITERATIONS [TABLE_VIEWS]]
# CONTINUE_MODEL2D, CONTINUE_MODEL3D, CONTINUE_MODEL_IC (defaults: the shipped models/model2d_cpu.pt,
# panoptic_cpu.pt, panoptic_cpu_ic.pt) are the starting points and the IC row's model;
# CONTINUE_EXPORT_SETTINGS (space-separated KEY=VALUE inference settings) are written into the new
# panoptic model (default: the shipped model's, chosen on the validation list; `train --init` takes
# the run config's instead); SYNTH_BIN (default PANOPTIC3D) generates step 1. Steps (outputs
# under OUT_ROOT):
#  1. the dataset: `panoptic3d synth` resumes the 1000 rooms of seed 1 into DATA_ROOT;
#  2. the 2D continuation: scripts/ablation_2d.sh with ABLATION_CONFIGS=CONTINUE2D_CONFIGS
#     (default "cpu_continue2d cpu_continue2d_fine_masks cpu_continue2d_rel_depth
#     cpu_continue2d_fine_masks_rel_depth": the same schedule as it is, with the mask head's fine
#     features, with the depth term on the relative error, and with both; two at a time, one
#     thread each) and ABLATION_INIT=CONTINUE_MODEL2D
#     into continue2d (CONTINUE2D_ITERATIONS, default 8000: the configs' schedule), val.json of the
#     starting model (init/) and of each run;
#  3. the winner (scripts/ablation_winner.sh: lowest sum of its ranks by val abs-rel and mask
#     AP50; its name in continue2d/chosen.txt) exported (continue2d/model2d_cpu.pt, float16), and every 2D model
#     scored by `evaluate-2d` on the test and test_unseen_models lists (COCO setting 0.05 / 100)
#     into continue2d/<init|config>/{test,test_unseen_models}.json; continue2d/lists.md
#     tabulates the three lists;
#  4. the 3D stage carried over: `train --stage 3d --config cpu_adapt3d --init CONTINUE_MODEL3D
#     --model2d continue2d/model2d_cpu.pt` into adapt3d, exported with CONTINUE_EXPORT_SETTINGS
#     (adapt3d/panoptic_cpu.pt);
#  5. the paper's tables (`paper-tables --oracle-instances`, IC row CONTINUE_MODEL_IC) on
#     TABLE_VIEWS views (default 0: all) spread over the test list, for the new pair
#     (paper_tables_new) and for CONTINUE_MODEL3D (paper_tables_start).
# Nothing is copied to models/: shipping is a reviewed commit.
set -euo pipefail
here=${P3D_HERE:-$(cd "$(dirname "$0")/.." && pwd)}
source "$here/scripts/run_from_copy.sh" CONTINUE "$@"
bin=${1:?panoptic3d binary}
data=${2:?data root}
out=${3:?output root}
iterations=${4:-8000}
table_views=${5:-0}
model2d_start=${CONTINUE_MODEL2D:-$here/models/model2d_cpu.pt}
model3d_start=${CONTINUE_MODEL3D:-$here/models/panoptic_cpu.pt}
model_ic=${CONTINUE_MODEL_IC:-$here/models/panoptic_cpu_ic.pt}
read -r -a export_settings <<< "${CONTINUE_EXPORT_SETTINGS-model3d.lift_score_threshold=0.3}"
for f in "$model2d_start" "$model3d_start" "$model_ic"; do
  [[ -f $f ]] || { echo "continue: $f: no such model file" >&2; exit 1; }
done
export OMP_WAIT_POLICY=PASSIVE
# malloc's large blocks on transparent huge pages (see scripts/retrain_cpu.sh).
export GLIBC_TUNABLES=glibc.malloc.hugetlb=1
mkdir -p "$out"
say() { echo "continue [$(date -u +%FT%TZ)]: $*"; }

say "1. dataset $data"
"${SYNTH_BIN:-$bin}" synth --out "$data" --rooms 1000 --seed 1 --threads 2

run2d=$out/continue2d
read -r -a configs2d <<< "${CONTINUE2D_CONFIGS:-cpu_continue2d cpu_continue2d_fine_masks cpu_continue2d_rel_depth cpu_continue2d_fine_masks_rel_depth}"
say "2. the 2D model continued (${configs2d[*]}), $iterations iterations -> $run2d"
ABLATION_CONFIGS="${configs2d[*]}" ABLATION_INIT=$model2d_start \
  "$here/scripts/ablation_2d.sh" "$bin" "$data" "$run2d" "$iterations"

model2d=$run2d/model2d_cpu.pt
if [[ ! -f $run2d/chosen.txt ]]; then
  "$here/scripts/ablation_winner.sh" "$run2d" "${configs2d[@]}" > "$run2d/chosen.txt.tmp"
  mv "$run2d/chosen.txt.tmp" "$run2d/chosen.txt"
fi
chosen=$(< "$run2d/chosen.txt")
say "3. $model2d ($chosen, the winner by val abs-rel and mask AP50) and the scores"
if [[ ! -f $model2d ]]; then
  "$bin" export-2d --checkpoint "$run2d/$chosen/checkpoint.pt" --out "$model2d.tmp"
  mv "$model2d.tmp" "$model2d"
fi
score_2d() {  # model folder list name
  local json=$2/$4.json
  [[ -f $json ]] && return 0
  "$bin" evaluate-2d --model "$1" --data-root "$data" --list "$3" --score-threshold 0.05 --max-detections 100 \
    --json "$json.tmp"
  mv "$json.tmp" "$json"
}
for list in test test_unseen_models; do
  score_2d "$model2d_start" "$run2d/init" "${list}_list_3d.txt" "$list"
  for c in "${configs2d[@]}"; do
    score_2d "$run2d/$c/checkpoint.pt" "$run2d/$c" "${list}_list_3d.txt" "$list"
  done
done
{
  echo "| list | model | views | depth abs-rel | median-scaled | δ1 | box AP | box AP50 | mask AP | mask AP50 |"
  echo "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
  for list in val test test_unseen_models; do
    for m in init "${configs2d[@]}"; do
      jq -r --arg l "$list" --arg m "$m" '"| \($l) | \($m) | \(.num_images) | " + ([.depth_abs_rel,
        .depth_abs_rel_median_scaled, .depth_delta1, .box_ap, .box_ap50, .mask_ap, .mask_ap50]
        | map(if . == null then "-" else . * 1000 | round / 1000 | tostring end) | join(" | ")) + " |"' "$run2d/$m/$list.json"
    done
  done
} > "$run2d/lists.md.tmp"
mv "$run2d/lists.md.tmp" "$run2d/lists.md"
cat "$run2d/lists.md"

run3d=$out/adapt3d
model3d=$run3d/panoptic_cpu.pt
say "4. the 3D stage carried over -> $run3d"
if [[ ! -f $model3d ]]; then
  start=(--init "$model3d_start" --model2d "$model2d")
  [[ -f $run3d/checkpoint.pt ]] && start=(--resume)
  "$bin" train --stage 3d --config cpu_adapt3d --data-root "$data" --out "$run3d" "${start[@]}"
  "$bin" export-3d --checkpoint "$run3d/checkpoint.pt" --out "$model3d.tmp" "${export_settings[@]/#/--set=}"
  mv "$model3d.tmp" "$model3d"
fi

say "5. paper tables on $table_views views of the test list (0: all)"
for pair in "new:$model3d" "start:$model3d_start"; do
  tables=$out/paper_tables_${pair%%:*}
  [[ -f $tables/paper_tables.md ]] && continue
  # paper-tables keeps each finished row (rows/), so a stopped run goes on where it was.
  "$bin" paper-tables --data-root "$data" --list test_list_3d.txt --model "${pair#*:}" --model-ic "$model_ic" \
    --oracle-instances --max-images "$table_views" --out "$tables.part"
  mv "$tables.part" "$tables"
done
say "done: $out/paper_tables_new/paper_tables.md against $out/paper_tables_start/paper_tables.md"
