#!/usr/bin/env bash
# Issue 34's point 5 on one GPU in one device command: the batched closed loop on the
# robustness distribution's randomised plants against bare MJX of the same per-robot models
# (experiments/bench_closed_loop.py --randomize), run from the repo root on the GPU machine
# after installing the carried wheels:
#   bash experiments/gpu_closed_loop.sh "$OUT"
# Runs, each a JSON in $OUT: the controller's defaults at 4096 and 32768 robots with the
# census of one control step's kernels and the per-piece breakdown (closed_loop.json);
# the same with an older checkout's vnqp package ($BASE, a directory holding vnqp/: an A/B
# in one command; closed_loop_base.json); the paper's 4-face pyramid
# (closed_loop_faces4.json); the defaults with XLA's command buffers for while loops and
# conditionals (closed_loop_cmdbuf.json). VARIANTS picks among "default base faces4 cmdbuf"
# (default: "default base cmdbuf", about 9 minutes on an H100).
set -u
out=${1:?output dir}
mkdir -p "$out" && out=$(cd "$out" && pwd)
export PYTHONUNBUFFERED=1 VNQP_JAX_CACHE=/tmp/vnqp_jax_cache XLA_PYTHON_CLIENT_PREALLOCATE=false
exec > >(tee "$out/log.txt") 2>&1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
bench() {  # seconds, name, args...
  local t=$1 name=$2
  shift 2
  timeout "$t" python3 experiments/bench_closed_loop.py --randomize --time-limit $((t - 20)) \
    --out "$out/$name.json" "$@"
  echo "--- $name: exit $? at $SECONDS s"
}
for v in ${VARIANTS:-default base cmdbuf}; do
  case $v in
    default) bench 260 closed_loop --robots 4096 32768 --census --breakdown 4096 32768 ;;
    base) PYTHONPATH=${BASE:?BASE: a directory holding the old vnqp/}:$PYTHONPATH \
      bench 150 closed_loop_base --robots 4096 32768 ;;
    faces4) bench 150 closed_loop_faces4 --robots 4096 32768 --friction-faces 4 ;;
    cmdbuf) XLA_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1" \
      bench 120 closed_loop_cmdbuf --robots 4096 ;;
  esac
done
