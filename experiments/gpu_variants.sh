#!/usr/bin/env bash
# One device command: paper-scale ValueNets of one gait from datasets that differ in where
# the short problems start (2048 long trajectories each, side by side on the GPU):
#   opt   on the long optimum (the paper);
#   half  off it, data.perturb_* = half the init_* ranges (the committed bound net).
# Each is trained (256 epochs), closed on the centroidal model (4 s) and then on MJX (10 s,
# 7 commands). The gait's preset applies (vnqp/conf/gait/<gait>.yaml: bound has its own OCP
# weights). Run from the repo root on the GPU machine after installing the carried wheels:
#   bash experiments/gpu_variants.sh "$OUT" [gait, default bound] [variants, default "opt half"]
# Brings back per variant a tarball: logs, metrics.json, checkpoints, plots, MJX evaluation
# (not the dataset's shards).
set -u
out=${1:?output dir}
gait=${2:-bound}
variants=${3:-opt half}
mkdir -p "$out" runs
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=0.45
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
quiet() { grep -v -i -E "warp|polishing|libtpu|default device"; }
half="data.perturb_pos=0.01 data.perturb_angle=0.05 data.perturb_vel=0.15 data.perturb_omega=0.25"
cmds='[[0.3,0.0],[0.6,0.0],[-0.3,0.0],[-0.6,0.0],[0.0,0.3],[0.0,-0.3],[0.0,0.6]]'
declare -A over=([opt]="" [half]="$half data.seed=1")
for v in $variants; do
  dir=runs/${gait}_$v
  ( timeout 400 python3 -m vnqp.apps.cli experiment=paper gait=$gait data.shard_long=2048 \
      ${over[$v]} eval_seconds=4.0 reference_gaits=[] hydra.run.dir=$dir 2>&1 | quiet \
      > "$dir.log"
    timeout 170 python3 -c \
      "import sys; sys.argv[0] = 'vnqp-eval'; from vnqp.apps.cli import evaluate; evaluate()" \
      gait=$gait eval.sim=mjx eval.checkpoint=$PWD/$dir/checkpoints eval.seconds=10.0 \
      "eval.commands=$cmds" hydra.run.dir=$dir/mjx 2>&1 | quiet > "$dir.mjx.log"
    cp "$dir.log" "$dir.mjx.log" "$dir/" 2>/dev/null
    tar czf "$out/${gait}_$v.tgz" --exclude='dataset/*.npz' -C "$dir" . ) &
done
wait
for v in $variants; do
  echo "=== $gait $v"; grep -E "^(dataset|valuenet|QP forces|closed loop)" runs/${gait}_$v.log
  tail -n 12 runs/${gait}_$v.mjx.log
done
ls -la "$out"
