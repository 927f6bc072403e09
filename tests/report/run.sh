#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Browser test of the training report (run by ctest as report.browser): a 20-iteration 3D
# training of the tiny config on the shipped sample, its report (the trainer's and `panoptic3d
# report`'s), a copy with a damaged CSV row, an empty folder; the pages checked in chromium.
set -euo pipefail
cli=$1
root=$(cd "$(dirname "$0")/../.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
command -v node >/dev/null || { echo "report test: node is missing (scripts/setup.sh installs it)"; exit 1; }
[ -x /usr/bin/chromium ] || { echo "report test: /usr/bin/chromium is missing (scripts/setup.sh installs it)"; exit 1; }
cat > "$work/config.json" <<JSON
{"extends": "$root/tests/data/tiny_train3d.json",
 "train3d": {"checkpoint_every": 10, "validate_every": 10, "log_every": 2}}
JSON
"$cli" train --stage 3d --config "$work/config.json" --data-root "$root/data/samples/front3d-furniture" \
  --out "$work/run" --iterations 20 >/dev/null 2>"$work/train.log" || { cat "$work/train.log"; exit 1; }
[ -f "$work/run/report.html" ] || { echo "report test: the trainer wrote no report.html"; exit 1; }
# A refused command (no data there) adds no line to the run's command.txt.
if "$cli" train --stage 3d --config "$work/config.json" --data-root "$work/nowhere" --out "$work/run" \
  --iterations 30 >/dev/null 2>&1; then echo "report test: training without data succeeded"; exit 1; fi
[ "$(wc -l < "$work/run/command.txt")" -eq 1 ] || { echo "report test: command.txt:"; cat "$work/run/command.txt"; exit 1; }
# The trainer's page is the one the command writes for the finished run.
"$cli" report "$work/run" --out "$work/good.html" >/dev/null
cmp -s "$work/good.html" "$work/run/report.html" || { echo "report test: the trainer's report.html is not the final one"; exit 1; }
cp -r "$work/run" "$work/bad"
sed -i '4s/.*/6,0.0005,garbage/' "$work/bad/losses.csv"  # line 4: 3 fields
"$cli" report "$work/bad" --out "$work/bad.html" >/dev/null
# An empty folder: one line naming it, exit 2.
mkdir "$work/empty"
set +e
out=$("$cli" report "$work/empty" 2>&1)
code=$?
set -e
[ "$code" -eq 2 ] && [ "$(printf '%s\n' "$out" | wc -l)" -eq 1 ] && [[ "$out" == *"$work/empty"*"not a training run folder"* ]] ||
  { echo "report test: empty folder gave exit $code: $out"; exit 1; }
mkdir -p "${P3D_REPORT_SHOTS:-$work/shots}"
node "$root/tests/report/report_test.mjs" "$work/good.html" "$work/run/losses.csv" "$work/run/validation.jsonl" \
  "$work/bad.html" 4 "${P3D_REPORT_SHOTS:-$work/shots}"
