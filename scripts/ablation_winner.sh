#!/bin/bash
# SPDX-License-Identifier: MIT
# The winner of a 2D ablation (scripts/ablation_2d.sh): of the named runs' ROOT/<config>/val.json,
# the config with the lowest sum of its ranks by validation depth abs-rel (lowest first) and mask
# AP50 (highest first), equal values sharing a rank; a tie goes to the higher mask AP50, then to
# the config named first.
#   scripts/ablation_winner.sh ROOT CONFIG...
set -euo pipefail
root=${1:?ablation root}
shift
(( $# > 0 )) || { echo "ablation-winner: no config named" >&2; exit 2; }
order=0
for c in "$@"; do
  [[ -f $root/$c/val.json ]] || { echo "ablation-winner: $root/$c/val.json: no such file" >&2; exit 1; }
  jq -c --arg c "$c" --argjson o "$order" '{config: $c, order: $o, abs_rel: .depth_abs_rel, mask_ap50: .mask_ap50}' \
    "$root/$c/val.json"
  order=$((order + 1))
done | jq -rs '
  # A rank is 1 + the number of configs strictly better: equal values share it.
  . as $all
  | map(. as $c | . + {rank: (([$all[] | select(.abs_rel < $c.abs_rel)] | length)
                             + ([$all[] | select(.mask_ap50 > $c.mask_ap50)] | length))})
  | sort_by(.rank, -.mask_ap50, .order) | .[0].config'
