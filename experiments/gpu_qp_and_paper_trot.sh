#!/usr/bin/env bash
# One GPU call: the force QP's batched throughput at 4096 and 65 536 (bench_qp.py
# --batched-only, ~1 min), then the paper-scale trot run (run_list.sh; a second call on the
# same warm machine resumes it). From the repo root on the device, after the wheels:
#   bash experiments/gpu_qp_and_paper_trot.sh $OUT SECONDS_FOR_PAPER_TROT [LIST WORKERS]
# (LIST, WORKERS: another run list for run_list.sh instead, e.g. the learning curve's points)
set -u
out=${1:?output dir}; limit=${2:?seconds}
list=${3:-experiments/runlists/gpu_paper_trot.txt}; workers=${4:-1}
mkdir -p "$out" runs
[ -f "$out/bench_qp_gpu.json" ] || [ -f runs/bench_qp_gpu.json ] || \
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 timeout 150 python3 experiments/bench_qp.py --batched-only \
    --batch 4096 65536 --jaxopt-batch-max 4096 --out runs/bench_qp_gpu.json > "$out/bench_qp.log" 2>&1
cp runs/bench_qp_gpu.json "$out/" 2>/dev/null
bash experiments/run_list.sh "$out" "$limit" "$workers" 0.6 "$list"
