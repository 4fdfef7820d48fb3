#!/usr/bin/env bash
# One device call for BoxDDP's fused kernels (BoxDDPOptions(kernel="fused")) on one GPU:
# 1. check_fused.py: the fused and the XLA passes on the same 4096 trot problems (answers,
#    compile and run times, kernel sizes);
# 2. if the fused program compiled: bench_ocp.py at 4096 and 16384, XLA then fused;
# 3. the paper-scale trot dataset with data.kernel=fused (the datagen stage as the app
#    reports it). Each step has its own time limit; results land in $OUT.
# Usage (device): bash experiments/gpu_fused_check.sh   (carry .whl)
set -u
out=${OUT:-/tmp/out}
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target .site .whl/*.whl
export PYTHONPATH=$PWD/.site:$PWD
export VNQP_JAX_CACHE=/tmp/jax_cache
echo "$(date +%T) check_fused"
timeout 300 python3 -u experiments/check_fused.py --batch 4096 --out "$out/check_fused.json" 2>&1 | grep -v -i warn | tail -12
if [ -f "$out/check_fused.json" ] && grep -q '"fused"' "$out/check_fused.json"; then
  echo "$(date +%T) bench_ocp"
  timeout 150 python3 -u experiments/bench_ocp.py --batch 4096 16384 --hessian gauss_newton --linalg library fused --out "$out/bench_ocp_fused.json" 2>&1 | grep -v -i warn | tail -6
  echo "$(date +%T) paper trot dataset, fused"
  timeout 200 python3 -u -c "import sys; sys.argv = ['vnqp-datagen', 'experiment=paper', 'gait=trot', 'data.kernel=fused']; from vnqp.apps.cli import datagen; datagen()" 2>&1 | grep "datagen\]" | tail -4
fi
echo "$(date +%T) done"
