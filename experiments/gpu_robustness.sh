#!/usr/bin/env bash
# Issue 34's GPU measurements in one device command (run from the repo root on the GPU
# machine after installing the carried wheels, as for gpu_boxddp.sh):
#   bash experiments/gpu_robustness.sh "$OUT" [ROBOTS]
# (A CPU check at tiny sizes: VNQP_EXTRA="eval.seconds=0.2 eval.settle=0.1
#  eval.scenario.push_time=[0.05,0.1]" BENCH_ROBOTS=2 BENCH_DURATION=0.02 bash
#  experiments/gpu_robustness.sh /tmp/out 2: VNQP_EXTRA is added to every vnqp-eval job.)
# 1. vnqp-eval experiment=robustness at ROBOTS (default 4096) randomised robots, 10 s each,
#    for trot and bound on Solo12 and Go2 (the committed nets), and the push row of the
#    paper's claims on MJX (experiment=push, impulses 0, 1, 2, 3 N s x 8 directions, both
#    Solo12 gaits): six jobs in parallel on the one GPU (their compiles use the CPU cores;
#    the GPU memory is not preallocated). These are results, not timings.
# 2. Then alone on the GPU: experiments/bench_closed_loop.py --randomize at 4096 and 32768
#    robots (the closed loop beside bare MJX of the same per-robot models).
# $OUT gets at most 8 files: summary.json (every run's totals, the push tables, the bench),
# runs.tar.gz (every run directory: metrics.json, robustness.csv, robustness.png, logs),
# bench_closed_loop_randomized.json and log.txt. Meant to finish in under 9 minutes.
set -u
out=${1:?output dir}
robots=${2:-4096}
mkdir -p "$out"
export PYTHONUNBUFFERED=1 VNQP_JAX_CACHE=/tmp/vnqp_jax_cache XLA_PYTHON_CLIENT_PREALLOCATE=false
exec > >(tee "$out/log.txt") 2>&1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
t_start=$(date +%s)
runs=runs/robustness  # runs/ is ignored by git
mkdir -p "$runs"
pids=()  # the jobs to wait for (a bare `wait` would also wait for the log's tee)
eval_job() {  # name, limit [s], overrides...
  local name=$1 t=$2
  shift 2
  # shellcheck disable=SC2086  # VNQP_EXTRA: space-separated overrides
  timeout "$t" python3 -c "from vnqp.apps.cli import evaluate; evaluate()" "$@" \
    ${VNQP_EXTRA:-} hydra.run.dir="$runs/$name" > "$runs/$name.log" 2>&1
  echo "--- $name: exit $? after $(( $(date +%s) - t_start )) s"
}
for robot in solo12 go2; do
  for gait in trot bound; do
    damping='[0.0,0.2]'  # Solo12's (vnqp/conf/eval/scenario/robustness.yaml); Go2: the issue's
    [ $robot = go2 ] && damping='[0.0,2.0]'

    eval_job "robustness_${robot}_${gait}" 330 experiment=robustness robot=$robot gait=$gait \
      eval.scenario.robots="$robots" "eval.scenario.damping=$damping" &
    pids+=($!)
  done
done
for gait in trot bound; do
  eval_job "push_solo12_${gait}" 330 experiment=push gait=$gait eval.sim=mjx \
    'eval.push_grid.impulses=[0.0,1.0,2.0,3.0]' &
  pids+=($!)
done
wait "${pids[@]}"
echo "=== evaluation jobs done after $(( $(date +%s) - t_start )) s"
# shellcheck disable=SC2086
timeout 210 python3 experiments/bench_closed_loop.py --randomize --robots ${BENCH_ROBOTS:-4096 32768} \
  --duration "${BENCH_DURATION:-0.2}" --time-limit 200 --out "$out/bench_closed_loop_randomized.json" 2>&1 \
  | grep -v -i -E "warp|polishing"
echo "=== bench done after $(( $(date +%s) - t_start )) s"
python3 - "$runs" "$out" <<'EOF'
import glob, json, os, sys
runs, out = sys.argv[1:]
summary = {}
for path in sorted(glob.glob(os.path.join(runs, "*", "metrics.json"))):
    m = json.load(open(path))
    ex = m.get("experiment") or {}
    row = {"aggregate": m["aggregate"], "timings": m.get("timings"),
           "device": (m.get("environment") or {}).get("devices")}
    if ex.get("name") == "robustness":
        row.update(totals=ex["totals"], by_factor=ex["by_factor"], ranges=ex["ranges"])
    elif ex:
        row["experiment"] = {k: v for k, v in ex.items() if k != "robots"}
    summary[os.path.basename(os.path.dirname(path))] = row
bench = os.path.join(out, "bench_closed_loop_randomized.json")
if os.path.exists(bench):
    summary["bench_closed_loop_randomized"] = json.load(open(bench))
json.dump(summary, open(os.path.join(out, "summary.json"), "w"), indent=1)
for name, row in summary.items():
    if "totals" in row:
        print(name, json.dumps(row["totals"]))
    elif "experiment" in row:
        print(name, json.dumps({k: row["experiment"].get(k) for k in ("impulses", "success_rate")}))
EOF
tar czf "$out/runs.tar.gz" -C "$(dirname "$runs")" "$(basename "$runs")"
echo "=== all done after $(( $(date +%s) - t_start )) s"
ls -la "$out"
