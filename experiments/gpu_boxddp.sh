#!/usr/bin/env bash
# One device command: receding-horizon BoxDDP as the force source on Solo12 in MJX (the
# issue-6 comparison rows) at rates a CPU cannot reach in reasonable time, 10 s x 7 commands
# per gait, then one JSON of all runs. From the repo root on the GPU machine:
#   bash experiments/gpu_boxddp.sh "$OUT" [SECONDS]
set -u
out=${1:?output dir}
secs=${2:-10}
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
quiet() { grep -v -i -E "warp|polishing|libtpu|default device"; }
cmds='eval.commands=[[0.3,0.0],[0.6,0.0],[-0.3,0.0],[-0.6,0.0],[0.0,0.3],[0.0,-0.3],[0.0,0.6]]'
runs=runs/gpu_boxddp
run() {  # name timeout overrides...
  local name=$1 limit=$2; shift 2
  echo "=== $name"
  timeout "$limit" python3 -c \
      "import sys; sys.argv[0] = 'vnqp-eval'; from vnqp.cli import evaluate; evaluate()" \
      eval.sim=mjx eval.source=boxddp eval.seconds="$secs" "$cmds" \
      "$@" hydra.run.dir="$runs/$name" 2>&1 | quiet | grep -E "^ +[0-9]|^all:|Error|rror" \
      || echo "$name: timed out or failed"
}
run trot_125hz_30it 200 gait=trot eval.value_divisor=4 eval.ddp_iterations=30
run bound_125hz_30it 200 gait=bound eval.value_divisor=4 eval.ddp_iterations=30
run trot_500hz_10it 150 gait=trot eval.value_divisor=1 eval.ddp_iterations=10
python3 - "$runs" "$out/gpu_boxddp.json" <<'PY'
import json, os, sys
root, dst = sys.argv[1:]
res = {}
for name in sorted(os.listdir(root)) if os.path.isdir(root) else []:
    p = os.path.join(root, name, "metrics.json")
    if os.path.exists(p):
        m = json.load(open(p))
        res[name] = {k: m[k] for k in ("gait", "source", "sim", "control_hz", "value_hz",
                                        "seconds", "aggregate", "timings", "environment")}
        res[name]["robots"] = [{k: r.get(k) for k in ("v_cmd", "velocity_rmse",
                                                      "velocity_rmse_cycle", "fell",
                                                      "qp_failures")} for r in m["robots"]]
json.dump(res, open(dst, "w"), indent=1)
print("wrote", dst, list(res))
PY
