#!/usr/bin/env bash
# One device command: the closed-loop benchmark after the consolidation (one controller, one
# rollout) beside the earlier H100 numbers, and the force QP batched at 65 536.
# Run from the repo root on the GPU machine, after installing the carried wheels:
#   bash experiments/gpu_consolidation.sh "$OUT"
set -u
out=${1:-experiments/results}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
run() { local t=$1; shift; echo "=== $* (limit ${t}s)"; timeout "$t" "$@" 2>&1 | grep -v -i -E "warp"; }
run 280 python3 experiments/bench_closed_loop.py --robots 1 1024 4096 32768 --time-limit 260 \
    --checkpoint vnqp/assets/valuenet/trot --out "$out/bench_closed_loop_h100.json"
run 140 python3 experiments/bench_closed_loop.py --gait bound --robots 4096 32768 \
    --time-limit 120 --checkpoint vnqp/assets/valuenet/bound \
    --out "$out/bench_closed_loop_bound_h100.json"
run 120 python3 experiments/bench_qp.py --n 10 --reps 2 --batch 4096 65536 --batched-only \
    --out "$out/bench_qp_gpu.json"
ls -la "$out"
