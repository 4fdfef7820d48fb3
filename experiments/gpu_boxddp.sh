#!/usr/bin/env bash
# The BoxDDP issue's GPU measurements in one device command (the device tool allows few,
# long calls). Run from the repo root on the GPU machine after installing the carried wheels:
#   bash experiments/gpu_boxddp.sh "$OUT" trot|bound [bench]
# 1. (with "bench") experiments/bench_ocp.py: batched float64 BoxDDP, Gauss-Newton and full
#    Hessian, against the device's measured matrix-product peak;
# 2. the paper-scale main job for the gait on a cold compilation cache (datagen, training,
#    MJX check; its log reports each stage's time);
# 3. the same dataset generated again into a new directory on the now warm cache: the
#    datagen stage without compilation.
set -u
out=${1:?output dir}
gait=${2:-trot}
mkdir -p "$out"
export PYTHONUNBUFFERED=1 VNQP_JAX_CACHE=/tmp/vnqp_jax_cache
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
run() { local t=$1; shift; echo "=== $* (limit ${t}s)"; timeout "$t" "$@" 2>&1 | grep -v -i -E "warp|polishing"; }
if [ "${3:-}" = bench ]; then
  run 140 python3 experiments/bench_ocp.py --batch 1 4096 16384 --out "$out/bench_ocp_gpu.json"
fi
t0=$(date +%s)
run 330 python3 -m vnqp.apps.cli experiment=paper gait=$gait hydra.run.dir=runs/paper_$gait \
  > "$out/log_paper_$gait.txt"
echo "paper $gait: $(( $(date +%s) - t0 )) s"
cp runs/paper_$gait/metrics.json "$out/metrics_paper_$gait.json" 2>/dev/null
cp runs/paper_$gait/mjx_metrics.json "$out/mjx_metrics_paper_$gait.json" 2>/dev/null
t0=$(date +%s)
run 100 python3 -c "from vnqp.apps.cli import datagen; datagen()" experiment=paper gait=$gait \
  hydra.run.dir=runs/paper_${gait}_again > "$out/log_datagen_again_$gait.txt"
echo "datagen again (warm cache) $gait: $(( $(date +%s) - t0 )) s"
grep -h "datagen\]" "$out"/log_*"$gait".txt | grep -E "long problems|done|shard" | tail -n 8
tail -n 30 "$out/log_paper_$gait.txt"
ls -la "$out"
