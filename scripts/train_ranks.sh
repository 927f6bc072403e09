#!/bin/bash
# SPDX-License-Identifier: MIT
# A data-parallel `panoptic3d train` job of RANKS processes on this machine:
#   RANKS=2 [PORT=29500] scripts/train_ranks.sh build/panoptic3d train --stage 3d --config cpu ...
# Each rank gets nproc / RANKS LibTorch threads; rank 0 writes the run folder and prints as usual,
# the other ranks' lines are prefixed with their rank. If one rank fails the others fail within
# the collective timeout (--timeout); the script exits with the first non-zero code.
# On several machines run one command per machine instead (see the README):
#   panoptic3d train ... --world-size N --rank R --master HOST0:PORT
set -u
ranks=${RANKS:?set RANKS to the number of processes}
port=${PORT:-29500}
threads=$(( $(nproc) / ranks ))
(( threads < 1 )) && threads=1
pids=()
for (( r = 0; r < ranks; ++r )); do
  if (( r == 0 )); then
    P3D_THREADS=$threads "$@" --world-size "$ranks" --rank 0 --master "127.0.0.1:$port" &
  else
    P3D_THREADS=$threads "$@" --world-size "$ranks" --rank "$r" --master "127.0.0.1:$port" 2>&1 | sed -u "s/^/[rank $r] /" &
  fi
  pids+=($!)
done
trap 'kill -TERM "${pids[@]}" 2>/dev/null' INT TERM
code=0
for pid in "${pids[@]}"; do
  wait "$pid"
  c=$?
  (( code == 0 && c != 0 )) && code=$c
done
exit $code
