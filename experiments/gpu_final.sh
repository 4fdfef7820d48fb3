#!/usr/bin/env bash
# One device command: the MJX closed loop with the committed ValueNets (trot and bound side
# by side, 10 s per command), then the closed-loop and batched-QP benchmarks. Run from the
# repo root on the GPU machine after installing the carried wheels:
#   bash experiments/gpu_final.sh "$OUT"
set -u
out=${1:?output dir}
mkdir -p "$out" runs
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
quiet() { grep -v -i -E "warp|polishing|libtpu|default device"; }
cmds='eval.commands=[[0.3,0.0],[0.6,0.0],[-0.3,0.0],[-0.6,0.0],[0.0,0.3],[0.0,-0.3],[0.0,0.6]]'
for gait in trot bound; do
  ( XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 timeout 150 python3 -c \
      "import sys; sys.argv[0] = 'vnqp-eval'; from vnqp.cli import evaluate; evaluate()" \
      gait=$gait eval.sim=mjx eval.checkpoint=$PWD/vnqp/assets/valuenet/$gait \
      eval.seconds=10.0 "$cmds" hydra.run.dir=runs/mjx_$gait 2>&1 | quiet ) &
done
wait
tar czf "$out/mjx_eval.tgz" runs/mjx_trot runs/mjx_bound
echo "=== bench_closed_loop"
timeout 170 python3 experiments/bench_closed_loop.py --robots 1 1024 4096 32768 --time-limit 150 \
    --checkpoint vnqp/assets/valuenet/trot --out "$out/bench_closed_loop_gpu.json" 2>&1 | quiet
echo "=== bench_qp"
timeout 80 python3 experiments/bench_qp.py --n 10 --reps 2 --batch 4096 65536 \
    --out "$out/bench_qp_gpu.json" 2>&1 | quiet | tail -20
ls -la "$out"
