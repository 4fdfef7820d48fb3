#!/usr/bin/env bash
# Paper-scale main job on one GPU, trot and bound side by side (two processes sharing the
# GPU: BoxDDP batches are latency-bound, so the two overlap well). Run from the repo root
# on the GPU machine after installing the carried wheels:
#   bash experiments/gpu_paper.sh "$OUT" [seconds per gait]
# Brings back per gait: the log, metrics.json, and a tarball of the ValueNet logs, the
# final checkpoint and the plots (not the dataset).
set -u
out=${1:?output dir}
limit=${2:-560}
mkdir -p "$out"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=0.45
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
for gait in trot bound; do
  dir=runs/paper_$gait
  ( timeout "$limit" python3 -m vnqp.apps.cli experiment=paper gait=$gait data.shard_long=2048 hydra.run.dir=$dir \
      2>&1 | grep -v -i -E "warp|polishing" > "$out/log_$gait.txt"
    cp "$dir/metrics.json" "$out/metrics_$gait.json" 2>/dev/null
    tar czf "$out/paper_$gait.tgz" --exclude='dataset/*.npz' -C "$dir" . ) &
done
wait
tail -n 25 "$out"/log_*.txt
ls -la "$out"
