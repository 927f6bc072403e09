#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Browser test of `panoptic3d view` (run by ctest as viewer.browser): inspect the shipped sample,
# write its viewer, write the viewer of a folder of broken PLY files, check both in chromium.
set -euo pipefail
cli=$1
root=$(cd "$(dirname "$0")/../.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
command -v node >/dev/null || { echo "viewer test: node is missing (scripts/setup.sh installs it)"; exit 1; }
[ -x /usr/bin/chromium ] || { echo "viewer test: /usr/bin/chromium is missing (scripts/setup.sh installs it)"; exit 1; }
"$cli" inspect --data-root "$root/data/samples/front3d-boxroom" --sample boxroom-1/0001 --json "$work/summary.json" --out "$work/good" >/dev/null
"$cli" view "$work/good" --out "$work/good.html" >/dev/null
mkdir -p "$work/bad"
printf 'ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 1\nnan 0 1\n1 1 1\n' > "$work/bad/nan_positions.ply"
printf 'ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 1\n1 0 1\n' > "$work/bad/wrong_count.ply"
cp "$work/good/depth_points.ply" "$work/bad/"
"$cli" view "$work/bad" --out "$work/bad.html" >/dev/null
mkdir -p "$work/split"
cp "$work/good/gt_semantic.ply" "$work/split/gt_semantic.ply"
cp "$work/good/gt_instance.ply" "$work/split/pred_instance.ply"
"$cli" view "$work/split" --out "$work/split.html" >/dev/null
mkdir -p "${P3D_VIEWER_SHOTS:-$work/shots}"
node "$root/tests/viewer/viewer_test.mjs" "$work/good.html" "$work/summary.json" "$work/bad.html" "$work/split.html" "${P3D_VIEWER_SHOTS:-$work/shots}"
