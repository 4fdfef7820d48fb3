#!/usr/bin/env bash
# One device command: the closed-loop benchmark (controlled vs bare MJX steps/s, 1 to 32768
# robots, committed trot ValueNet, then the committed bound ValueNet at 4096 / 32768) and,
# with QP=1, the force-QP benchmark (batched 4096 / 65536; OSQP and ProxQP, the CPU
# references, are not on the device image). Run
# from the repo root on the GPU machine after installing the carried wheels:
#   bash experiments/gpu_final.sh "$OUT"
set -u
out=${1:?output dir}
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
quiet() { grep -v -i -E "warp|polishing|libtpu|default device"; }
echo "=== bench_closed_loop"
timeout 330 python3 experiments/bench_closed_loop.py --robots 1 1024 4096 32768 --time-limit 300 \
    --breakdown 4096 --checkpoint vnqp/assets/valuenet/trot --out "$out/bench_closed_loop_gpu.json" 2>&1 | quiet | tail -40
echo "=== bench_closed_loop bound"
timeout 200 python3 experiments/bench_closed_loop.py --gait bound --robots 4096 32768 --time-limit 180 \
    --checkpoint vnqp/assets/valuenet/bound --out "$out/bench_closed_loop_bound_gpu.json" 2>&1 | quiet | tail -20
[ "${QP:-0}" = 1 ] || { ls -la "$out"; exit 0; }
echo "=== bench_qp"
timeout 150 python3 experiments/bench_qp.py --n 64 --batched-only --batch 4096 65536 \
    --out "$out/bench_qp_gpu.json" 2>&1 | quiet | tail -30
ls -la "$out"
