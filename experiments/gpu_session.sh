#!/usr/bin/env bash
# One device command for all GPU benchmarks (the device tool allows few, long calls).
# Run from the repo root on the GPU machine, after installing the carried wheels:
#   bash experiments/gpu_session.sh "$OUT"
# Each benchmark has its own time limit so one slow stage cannot starve the rest.
set -u
out=${1:-experiments/results}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
run() { local t=$1; shift; echo "=== $* (limit ${t}s)"; timeout "$t" "$@" 2>&1 | grep -v -i -E "warp|polishing"; }
run 210 python3 experiments/bench_datagen.py --num-long 2048 --shard-long 512 --warmup-long 32 \
    --batch-short 8192 --out "$out/bench_datagen_gpu.json"
run 60 python3 experiments/bench_ocp.py --horizons 250 --batch 1 4096 --baseline 1 \
    --out "$out/bench_ocp_gpu.json"
run 70 python3 experiments/bench_qp.py --n 10 --reps 2 --batch 4096 65536 \
    --out "$out/bench_qp_gpu.json"
run 80 python3 experiments/bench_train.py --full --unroll 1 --out "$out/bench_train_gpu.json"
ls -la "$out"
