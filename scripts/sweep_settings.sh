#!/bin/bash
# SPDX-License-Identifier: MIT
# Scores inference settings of a trained panoptic model on a list (the validation list: settings
# are chosen there, never on the test list), without retraining. For each SETTING (KEY=VALUE
# pairs joined by commas, the keys of `reconstruct --set`; "" = the model's own), `reconstruct
# --pred-root` predicts every STRIDE-th view of LIST and `evaluate` scores the predictions at
# VOXEL_SIZE (default 0.06 m, the cpu model grid) into OUT/<setting>.json; OUT/sweep.md gets one
# row per setting. A rerun keeps the settings already scored.
#   scripts/sweep_settings.sh PANOPTIC3D MODEL DATA_ROOT LIST STRIDE OUT SETTING...
set -euo pipefail
bin=${1:?panoptic3d binary} model=${2:?model file} data=${3:?data root} list=${4:?list} stride=${5:?stride}
out=${6:?output folder}
shift 6
(($# > 0)) || { echo "sweep_settings: no SETTING given" >&2; exit 2; }
voxel=${VOXEL_SIZE:-0.06}
mkdir -p "$out"
# The views: every STRIDE-th line of the list, as a list file of the data root's scenes.
sub=$out/views_list_3d.txt
awk -v s="$stride" 'NF && (NR - 1) % s == 0' "$data/$list" > "$sub.tmp"
[[ -s $sub.tmp ]] || { echo "sweep_settings: $data/$list lists no views" >&2; exit 2; }
mv "$sub.tmp" "$sub"
views=$(wc -l < "$sub")
rows=()
for setting in "$@"; do
  name=${setting:-model}
  name=${name//[=,\/]/_}
  sets=()
  IFS=, read -ra pairs <<< "$setting"
  for kv in "${pairs[@]}"; do sets+=(--set "$kv"); done
  json=$out/$name.json
  if [[ ! -f $json ]]; then
    rm -rf "$out/pred_$name"
    "$bin" reconstruct --model "$model" --pred-root "$out/pred_$name" --data-root "$data" --list "$(realpath "$sub")" \
      "${sets[@]}" > "$out/$name.log" 2>&1 || { tail -3 "$out/$name.log" >&2; exit 1; }
    "$bin" evaluate --gt-root "$data" --pred-root "$out/pred_$name" --list "$(realpath "$sub")" --voxel-size "$voxel" \
      --json "$json.tmp" >> "$out/$name.log" 2>&1 || { tail -3 "$out/$name.log" >&2; exit 1; }
    mv "$json.tmp" "$json"
    rm -rf "$out/pred_$name"
  fi
  label=${setting:-the model\'s own}
  row=$(jq -r --arg s "$label" \
    '"| \($s) | \(.num_images) | " + ([.prq, .prq_things, .prq_stuff, .rsq, .rrq] | map(. * 100 | round / 100 | tostring) | join(" | ")) + " |"' "$json")
  echo "$row"
  rows+=("$row")
done
{
  echo "| setting | views | PRQ | PRQ things | PRQ stuff | RSQ | RRQ |"
  echo "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"
  printf '%s\n' "${rows[@]}"
  echo
  echo "$views views (one in $stride of $data/$list), $model, ${voxel} m voxels."
} > "$out/sweep.md.tmp"
mv "$out/sweep.md.tmp" "$out/sweep.md"
