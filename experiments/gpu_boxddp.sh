#!/usr/bin/env bash
# The BoxDDP issue's GPU measurements in one device command (the device tool allows few,
# long calls). Run from the repo root on the GPU machine after installing the carried wheels:
#   bash experiments/gpu_boxddp.sh "$OUT" STEP...
# Steps, run in the order given:
#   bench[=BATCH]   experiments/bench_ocp.py: batched float64 BoxDDP (Gauss-Newton) at batch 1
#                   and BATCH (default 4096), against the device's measured matmul peak;
#   benchcb[=BATCH] the same with XLA's command buffers (CUDA graphs) also for while loops
#                   and conditionals: the time scans and the solver's loops as graphs;
#   datagencb=GAIT  the paper-scale dataset with those command buffers;
#   paper=GAIT      the paper-scale main job (datagen, training, MJX check; the log reports
#                   each stage's time) on the current compilation cache;
#   datagen=GAIT    the paper-scale dataset only (vnqp-datagen experiment=paper), into a new
#                   directory each time: run it twice for cold and warm compilation caches.
set -u
out=${1:?output dir}
shift
mkdir -p "$out"
export PYTHONUNBUFFERED=1 VNQP_JAX_CACHE=/tmp/vnqp_jax_cache
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
CB="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1"
run() { local t=$1; shift; echo "=== $* (limit ${t}s)"; timeout "$t" "$@" 2>&1 | grep -v -i -E "warp|polishing"; }
n=0
for step in "$@"; do
  n=$((n + 1))
  what=${step%%=*}
  arg=${step#*=}
  t0=$(date +%s)
  case $what in
    bench)
      [ "$arg" = bench ] && arg=4096
      run 150 python3 experiments/bench_ocp.py --batch 1 "$arg" --hessian gauss_newton \
        --out "$out/bench_ocp_gpu.json" ;;
    benchcb)
      [ "$arg" = benchcb ] && arg=4096
      XLA_FLAGS="$CB" run 200 python3 experiments/bench_ocp.py --batch 1 "$arg" \
        --hessian gauss_newton --out "$out/bench_ocp_gpu_command_buffers.json" ;;
    datagencb)
      XLA_FLAGS="$CB" run 200 python3 -c "from vnqp.apps.cli import datagen; datagen()" \
        experiment=paper gait=$arg hydra.run.dir=runs/datagen_cb_${arg}_$n \
        > "$out/log_datagen_cb_${arg}_$n.txt"
      grep -v "short problems of" "$out/log_datagen_cb_${arg}_$n.txt" | grep datagen ;;
    paper)
      run 400 python3 -m vnqp.apps.cli experiment=paper gait=$arg hydra.run.dir=runs/paper_$arg \
        > "$out/log_paper_$arg.txt"
      cp runs/paper_$arg/metrics.json "$out/metrics_paper_$arg.json" 2>/dev/null ;;
    datagen)
      run 200 python3 -c "from vnqp.apps.cli import datagen; datagen()" experiment=paper \
        gait=$arg hydra.run.dir=runs/datagen_${arg}_$n > "$out/log_datagen_${arg}_$n.txt"
      grep -v "short problems of" "$out/log_datagen_${arg}_$n.txt" | grep datagen ;;
  esac
  echo "--- step $n ($step): $(( $(date +%s) - t0 )) s"
done
ls -la "$out"
