#!/usr/bin/env bash
# One device command: the bound dataset at twice the paper's count (4096 long trajectories,
# about 307000 samples, like trot's) from a wider initial-state distribution, the ValueNet
# trained on it, then the batched-QP benchmark. Run from the repo root on the GPU machine:
#   bash experiments/gpu_bound.sh "$OUT"
set -u
out=${1:?output dir}
mkdir -p "$out" runs
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
quiet() { grep -v -i -E "warp|polishing|libtpu|default device"; }
dir=runs/paper_bound_wide
timeout 400 python3 -m vnqp.cli experiment=paper gait=bound data.num_long=4096 \
    data.shard_long=4096 data.init_pos=0.03 data.init_angle=0.2 data.init_vel=0.5 \
    data.init_omega=1.0 eval_seconds=2.0 'commands=[[0.3,0.0],[-0.6,0.0],[0.0,-0.3]]' \
    hydra.run.dir=$dir 2>&1 | quiet > "$out/log_bound_wide.txt"
tail -n 12 "$out/log_bound_wide.txt"
tar czf "$out/paper_bound_wide.tgz" --exclude='dataset/*.npz' -C "$dir" .
echo "=== bench_qp"
timeout 80 python3 experiments/bench_qp.py --n 10 --reps 2 --batch 4096 65536 \
    --out "$out/bench_qp_gpu.json" 2>&1 | quiet | tail -20
ls -la "$out"
