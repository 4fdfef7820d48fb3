#!/usr/bin/env bash
# Issue 34's robustness runs on one GPU in one device command, the controller's defaults
# beside the paper's controller (docs/robustness.md), run from the repo root on the
# GPU machine after installing the carried wheels:
#   bash experiments/gpu_robustness.sh "$OUT" [ROBOTS]
# (A CPU check at tiny sizes: ONLY=solo12_trot VNQP_EXTRA="eval.seconds=0.2
#  eval.settle=0.1 eval.scenario.push_time=[0.05,0.1]" bash experiments/gpu_robustness.sh
#  /tmp/out 2: VNQP_EXTRA is added to every vnqp-eval job.)
# ONLY names the <robot>_<gait> pairs to run (default "solo12_trot solo12_bound go2_trot",
# the issue's three; ONLY="solo12_trot solo12_bound go2_trot go2_bound" adds Go2 bound, two
# more jobs: about 2 minutes more on one GPU, past the 8 minutes).
# vnqp-eval experiment=robustness at ROBOTS (default 4096) randomised robots, 10 s each,
# seed 0 (every pair of jobs of one robot and gait sees the same draws), for Solo12 trot
# and bound and Go2 trot (the committed nets; Go2 with the issue's 0-2 N m s/rad damping),
# each with the controller's defaults ("default": since issue 34 the robust settings of
# docs/robustness.md) and with the paper's controller, $PAPER ("paper"): six jobs in
# parallel on the one GPU (their compiles share the CPU cores; the GPU memory is not
# preallocated). Results, not timings. Six jobs at once do not fit one device call: on an
# H200 (2026-12-24) two of them finished after 430 s and four passed the limit, while three
# jobs finished in 292-311 s; so CTRLS picks the controllers (default "paper default";
# CTRLS=paper or CTRLS=default: three jobs, about 5 minutes) and LIMIT the seconds a job
# may take (default 540).
# $OUT gets at most 4 files: summary.json (every run's totals, per-factor tables, ranges and
# controller settings), robustness_csv.tar.xz (every run's per-robot robustness.csv),
# log.txt and the jobs' logs (logs.tar.gz).
set -u
out=${1:?output dir}
mkdir -p "$out" && out=$(cd "$out" && pwd)  # absolute: the archives are made from runs/
robots=${2:-4096}
ONLY=${ONLY:-"solo12_trot solo12_bound go2_trot"}
# The paper's controller, against the defaults (vnqp.sim.ControllerConfig; docs/robustness.md).
PAPER=${PAPER:-"eval.controller.friction_faces=4 eval.controller.plan_feedback=0"}
export PYTHONUNBUFFERED=1 VNQP_JAX_CACHE=/tmp/vnqp_jax_cache XLA_PYTHON_CLIENT_PREALLOCATE=false
exec > >(tee "$out/log.txt") 2>&1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
echo "the paper's controller: $PAPER"
t_start=$(date +%s)
runs=runs/robustness  # runs/ is ignored by git
rm -rf "$runs"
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
    [[ " $ONLY " != *" ${robot}_${gait} "* ]] && continue
    for ctrl in ${CTRLS:-paper default}; do
      extra=""
      [ $ctrl = paper ] && extra=$PAPER
      # shellcheck disable=SC2086  # $extra: space-separated overrides
      eval_job "${robot}_${gait}_${ctrl}" "${LIMIT:-540}" experiment=robustness robot=$robot gait=$gait \
        eval.scenario.robots="$robots" "eval.scenario.damping=$damping" eval.plot_robots=0 \
        $extra &
      pids+=($!)
    done
  done
done
wait "${pids[@]}"
echo "=== evaluation jobs done after $(( $(date +%s) - t_start )) s"
python3 - "$runs" "$out" <<'EOF'
import glob, json, os, sys
runs, out = sys.argv[1:]
summary = {}
for path in sorted(glob.glob(os.path.join(runs, "*", "metrics.json"))):
    m = json.load(open(path))
    ex = m.get("experiment") or {}
    row = {"aggregate": m["aggregate"], "timings": m.get("timings"),
           "device": (m.get("environment") or {}).get("devices"),
           "controller": m["config"]["eval"]["controller"]}
    if ex.get("name") == "robustness":
        row.update(totals=ex["totals"], by_factor=ex["by_factor"], ranges=ex["ranges"])
    summary[os.path.basename(os.path.dirname(path))] = row
json.dump(summary, open(os.path.join(out, "summary.json"), "w"), indent=1)
for name, row in summary.items():
    if "totals" in row:
        print(name, json.dumps(row["totals"]))
EOF
# Every run's per-robot robustness.csv (metrics.json's totals are in summary.json; the plots
# stay on the machine).
(cd "$(dirname "$runs")" && tar cJf "$out/robustness_csv.tar.xz" \
  "$(basename "$runs")"/*/robustness.csv)
(cd "$(dirname "$runs")" && tar czf "$out/logs.tar.gz" "$(basename "$runs")"/*.log)
echo "=== all done after $(( $(date +%s) - t_start )) s"
ls -la "$out"
