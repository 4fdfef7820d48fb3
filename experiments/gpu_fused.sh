#!/usr/bin/env bash
# One device call: the fused BoxDDP kernels (BoxDDPOptions(kernel="fused")) against the XLA
# passes on one GPU: answers and times on one batch (check_fused.py), then bench_ocp.py at
# batch 4096 and 16384 with both. Usage: bash experiments/gpu_fused.sh OUT
set -u
out=${1:?OUT}
mkdir -p "$out"
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target .site .whl/*.whl
export PYTHONPATH=$PWD/.site:$PWD
export VNQP_JAX_CACHE=/tmp/jax_cache
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
echo "$(date +%T) check_fused"
timeout 300 python3 -u experiments/check_fused.py --batch 1024 --out "$out/check_fused.json" 2>&1 | grep -v -i warn | tail -8
echo "$(date +%T) bench_ocp"
timeout 240 python3 -u experiments/bench_ocp.py --batch 4096 16384 --hessian gauss_newton --linalg library fused --out "$out/bench_ocp_fused.json" 2>&1 | grep -v -i warn | tail -8
echo "$(date +%T) done"
