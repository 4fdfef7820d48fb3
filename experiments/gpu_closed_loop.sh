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
# conditionals (closed_loop_cmdbuf.json); "tables": the README's MJX tables (Solo12, both
# gaits, 7 commands, 10 s) with the base and with this tree, four jobs at once
# (mjx_<gait>_<base|new>.json). VARIANTS picks among "default base faces4 cmdbuf tables"
# (default: "default base cmdbuf", about 9 minutes on an H100). BASE_OVERLAY: a directory of
# files laid over a copy of this tree's vnqp/ to make the base (instead of BASE).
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
if [ -n "${BASE_OVERLAY:-}" ]; then  # files over a copy of this tree's vnqp/: the base
  rm -rf /tmp/vnqp_base && mkdir -p /tmp/vnqp_base && cp -r vnqp /tmp/vnqp_base/
  cp -r "$BASE_OVERLAY"/. /tmp/vnqp_base/vnqp/ && BASE=/tmp/vnqp_base
fi
CMDS='[[0.3,0.0],[0.6,0.0],[-0.3,0.0],[-0.6,0.0],[0.0,0.3],[0.0,-0.3],[0.0,0.6]]'
table() {  # name, python path, gait: the README's MJX table run (7 commands, 10 s)
  PYTHONPATH=$2:$PYTHONPATH timeout "${TABLE_LIMIT:-400}" python3 -c "from vnqp.apps.cli import evaluate; evaluate()" \
    gait="$3" eval.sim=mjx eval.checkpoint=auto eval.seconds=10 "eval.commands=$CMDS" \
    hydra.run.dir="runs/tables/$1" > "runs/tables/$1.log" 2>&1
  echo "--- table $1: exit $? at $SECONDS s"
  cp "runs/tables/$1/metrics.json" "$out/mjx_$1.json"
}
for v in ${VARIANTS:-default base cmdbuf}; do
  case $v in
    default) # shellcheck disable=SC2086  # DEFAULT_EXTRA: the bench's extra flags
      bench "${DEFAULT_LIMIT:-260}" closed_loop --robots 4096 32768 \
        ${DEFAULT_EXTRA---census --breakdown 4096 32768} ;;
    base) PYTHONPATH=${BASE:?BASE: a directory holding the old vnqp/}:$PYTHONPATH \
      bench "${BASE_LIMIT:-150}" closed_loop_base --robots 4096 32768 ;;
    faces4) bench 150 closed_loop_faces4 --robots 4096 32768 --friction-faces 4 ;;
    tables) rm -rf runs/tables && mkdir -p runs/tables  # base and this tree, both gaits
      pids=()  # (a bare `wait` would also wait for the log's tee)
      for g in trot bound; do
        table "${g}_base" "${BASE:?}" $g & pids+=($!)
        table "${g}_new" "$PWD" $g & pids+=($!)
      done
      wait "${pids[@]}" ;;
    cmdbuf) XLA_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1" \
      bench 120 closed_loop_cmdbuf --robots 4096 ;;
  esac
done
