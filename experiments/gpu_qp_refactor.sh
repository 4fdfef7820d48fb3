#!/usr/bin/env bash
# The force QP before issue 35's refactor (commit f3d77f9, extracted under _base/:
#   mkdir _base && git archive f3d77f9 vnqp experiments/bench_qp.py | tar -x -C _base)
# against this tree, interleaved: base, new, base, new.
#   bash experiments/gpu_qp_refactor.sh "$OUT"        batched, on a GPU (after installing the
#                                                     carried wheels)
#   bash experiments/gpu_qp_refactor.sh "$OUT" cpu 1  single-solve latency, pinned to CPU core 1
set -u
out=$1
mode=${2:-gpu}
core=${3:-1}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
site=$PWD/.site
for run in base_1 new_1 base_2 new_2; do
  if [ ${run%_*} = base ]; then pp=$site:$PWD/_base; bq=_base/experiments/bench_qp.py
  else pp=$site:$PWD; bq=experiments/bench_qp.py; fi
  echo "=== $run"
  if [ "$mode" = gpu ]; then
    PYTHONPATH=$pp timeout 110 python3 $bq --n 10 --rounds 2 --batch 4096 65536 --batched-only \
      --batched-timeout 90 --out $out/bench_qp_gpu_$run.json 2>&1 | grep -v -i warp | tail -3
  else
    PYTHONPATH=$pp taskset -c "$core" python3 $bq --n 10 --latency-only \
      --out $out/bench_qp_cpu_$run.json 2>&1 | tail -3
  fi
done
ls $out
