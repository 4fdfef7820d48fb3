#!/usr/bin/env bash
# Main-job runs from a list, WORKERS at a time (on a GPU several overlap well: BoxDDP
# batches of small runs are latency-bound; on a 2-core CPU use 1), then everything small
# they wrote, packed for the way back from a GPU machine. From the repo root (on a GPU
# machine after installing the carried wheels):
#   [PYTHON=.venv/bin/python] bash experiments/run_list.sh OUT SECONDS WORKERS MEM_FRACTION LIST
# LIST: a file with one run per line, "name overrides...", e.g.
#   paper_trot experiment=paper gait=trot reference_gaits=[]
#   lc_trot_on_16 experiment=learning_curve gait=trot sampling=on_optimum data.num_long=16
# Runs start in the order listed, WORKERS at a time; all are stopped SECONDS after the
# start (a run still going leaves its log; run the list again on the same machine and it
# resumes from its dataset shards and checkpoints, skipping runs that finished). Brings back OUT/runs.tgz (each run's
# metrics.json files, log, plots and final checkpoint; no datasets) and OUT/summary.txt.
set -u
out=${1:?output dir}; limit=${2:?seconds}; workers=${3:?workers}; frac=${4:?mem fraction}
list=${5:?run list}
mkdir -p "$out" runs
rm -f runs/done.txt
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=$frac VNQP_JAX_CACHE=$PWD/runs/jax_cache
{ nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null || nproc; } \
  | tee "$out/summary.txt"
one() {
  name=$1; shift
  if [ -f "runs/$name/metrics.json" ]; then  # finished in an earlier call on this machine
    echo "$name: done before" >> runs/done.txt; return
  fi
  t0=$(date +%s)
  ${PYTHON:-python3} -m vnqp.apps.cli "$@" hydra.run.dir=runs/$name > "runs/$name.log" 2>&1
  echo "$name: rc $? after $(( $(date +%s) - t0 )) s" >> runs/done.txt
}
export -f one
grep -v '^\s*\(#\|$\)' "$list" | timeout "$limit" xargs -P "$workers" -L 1 bash -c 'one "$@"' _
pkill -f "vnqp.apps.cli" 2>/dev/null; sleep 2  # runs cut off at the limit
echo "--- finished runs" >> "$out/summary.txt"
cat runs/done.txt >> "$out/summary.txt" 2>/dev/null
for f in runs/*.log; do
  echo "--- $f" >> "$out/summary.txt"
  grep -E "MJX |dataset:|valuenet:|Error|error" "$f" | tail -n 12 >> "$out/summary.txt"
done
# Small files only: metrics, logs, plots, the newest checkpoint of each run.
find runs -path runs/jax_cache -prune -o \( -name '*.json' -o -name '*.log' -o -name '*.png' \
  -o -name '*.csv' \) -size -2M -print | grep -v '/dataset/' > runs/files.txt
for c in runs/*/checkpoints; do
  [ -d "$c" ] && ls -d "$c"/* | sort -V | tail -n 1 >> runs/files.txt
done
tar czf "$out/runs.tgz" -T runs/files.txt
ls -la "$out"
