#!/bin/bash
# SPDX-License-Identifier: MIT
# Data-parallel training speed on this machine: the same global batch trained by 1 process with
# all cores' threads and by RANKS processes with cores / RANKS threads each, for the 2D and the 3D
# stage of the cpu config, measured in one run (ratios, not absolute times, are what carries over).
#   bench/data_parallel.sh DATA_ROOT [ITERATIONS]      (a dataset root with train_list_3d.txt)
# Prints, per stage: seconds per iteration (mean over the log rows after the first), images per
# second, and each rank's gradient all-reduce bytes and seconds per iteration (the seconds include
# waiting for the slower rank).
set -eu
root=${1:?usage: bench/data_parallel.sh DATA_ROOT [ITERATIONS]}
iterations=${2:-15}
ranks=${RANKS:-2}
bin=${BIN:-build/panoptic3d}
here=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
log_every=$(( iterations / 3 ))
cores=$(nproc)
# Global batches of 4 (2D, the cpu config's) and 2 (3D; the cpu config trains at 1, which
# cannot be shared); every level of the 3D stage from the start; no validation.
cat > "$work/bench.json" <<JSON
{"extends": "$here/configs/cpu.json",
 "train2d": {"log_every": $log_every, "val_list": "none.txt"},
 "train3d": {"batch_size": 2, "log_every": $log_every, "level_start": [0, 0, 0], "val_list": "none.txt"}}
JSON
calc() { awk "BEGIN { print $1 }"; }
seconds_per_iteration() {  # mean of the last column over the rows after the first
  awk -F, 'NR > 2 { s += $NF; n++ } END { printf "%.3f", s / n }' "$1"
}
printf "| stage | processes x threads | global batch | s / iteration | images / s | all-reduce per iteration (rank 0) |\n"
printf "| --- | --- | --- | --- | --- | --- |\n"
for stage in 2d 3d; do
  batch=$([ $stage = 2d ] && echo 4 || echo 2)
  args=(train --stage $stage --config "$work/bench.json" --data-root "$root" --iterations "$iterations")
  out="$work/one_$stage"
  P3D_THREADS=$cores OMP_WAIT_POLICY=PASSIVE "$bin" "${args[@]}" --out "$out" > "$work/one_$stage.log" 2>&1
  s=$(seconds_per_iteration "$out/losses.csv")
  printf "| %s | 1 x %d | %d | %s | %.2f | - |\n" $stage "$cores" $batch "$s" "$(calc "$batch / $s")"
  out="$work/ranks_$stage"
  RANKS=$ranks PORT=$(( 29700 + RANDOM % 200 )) OMP_WAIT_POLICY=PASSIVE "$here/scripts/train_ranks.sh" "$bin" "${args[@]}" \
    --out "$out" > "$work/ranks_$stage.log" 2>&1
  s=$(seconds_per_iteration "$out/losses.csv")
  line=$(grep "^train $stage: .*(rank 0 of" "$work/ranks_$stage.log")
  bytes=$(echo "$line" | sed -E 's/.*all-reduce ([0-9]+) bytes sent in ([0-9.e+-]+) s.*/\1/')
  secs=$(echo "$line" | sed -E 's/.*all-reduce ([0-9]+) bytes sent in ([0-9.e+-]+) s.*/\2/')
  printf "| %s | %d x %d | %d | %s | %.2f | %.2f MB, %.1f ms |\n" $stage "$ranks" $(( cores / ranks )) $batch "$s" \
    "$(calc "$batch / $s")" "$(calc "$bytes / $iterations / 1000000")" \
    "$(calc "$secs / $iterations * 1000")"
done
