#!/usr/bin/env bash
# One device command: two paper-scale bound datasets side by side (2048 long trajectories,
# about 153600 samples each) whose short problems start off the long optimum
# (data.perturb_*), a ValueNet trained on each, then each net on MJX (10 s, 7 commands).
# Run from the repo root on the GPU machine after installing the carried wheels:
#   bash experiments/gpu_bound.sh "$OUT"
# Brings back per variant a tarball: log, metrics.json, checkpoint, plots, MJX evaluation.
set -u
out=${1:?output dir}
mkdir -p "$out" runs
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
quiet() { grep -v -i -E "warp|polishing|libtpu|default device"; }
half="data.perturb_pos=0.01 data.perturb_angle=0.05 data.perturb_vel=0.15 data.perturb_omega=0.25"
wide="data.init_pos=0.03 data.init_angle=0.2 data.init_vel=0.5 data.init_omega=1.0"
cmds='[[0.3,0.0],[0.6,0.0],[-0.3,0.0],[-0.6,0.0],[0.0,0.3],[0.0,-0.3],[0.0,0.6]]'
declare -A over=([half]="$half" [half_wide]="$half $wide")
for v in half half_wide; do
  dir=runs/bound_$v
  ( timeout 380 python3 -m vnqp.cli experiment=paper gait=bound data.shard_long=2048 \
      ${over[$v]} eval_seconds=4.0 reference_gaits=[] hydra.run.dir=$dir 2>&1 | quiet \
      > "$dir.log"
    timeout 180 python3 -c \
      "import sys; sys.argv[0] = 'vnqp-eval'; from vnqp.cli import evaluate; evaluate()" \
      gait=bound eval.sim=mjx eval.checkpoint=$PWD/$dir/checkpoints eval.seconds=10.0 \
      "eval.commands=$cmds" hydra.run.dir=$dir/mjx 2>&1 | quiet > "$dir.mjx.log"
    cp "$dir.log" "$dir.mjx.log" "$dir/" 2>/dev/null
    tar czf "$out/bound_$v.tgz" --exclude='dataset/*.npz' -C "$dir" . ) &
done
wait
for v in half half_wide; do
  echo "=== $v"; grep -E "^(dataset|valuenet|QP forces|closed loop)" runs/bound_$v.log
  tail -n 12 runs/bound_$v.mjx.log
done
ls -la "$out"
