"""Benchmark: dataset generation (long solves, then warm-started short solves).

Writes JSON with the device, wall time of each stage, samples/s, short solves/s, mean
iterations (long, short warm, and a cold-started probe of the same short problems: the
baseline the warm start is measured against), the convergence rate and peak device memory.
A second, timed run reuses the compiled functions, so compile time is reported apart.

    python experiments/bench_datagen.py --num-long 2048 --gait trot --out results.json

``--main-job``: the main job's default dataset (``vnqp-datagen`` with no overrides) as a
new user's machine makes it: each run a fresh process, first with an empty compilation
cache, then again with the cache that run filled, with ``data.workers=1`` and with the
default (auto: one process per core); wall time per run, its stages, and the ratios.
"""

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

import jax
import numpy as np

from vnqp.benchmarking import environment, write_json
from vnqp.data import DataConfig, generate
from vnqp.gait import GaitConfig
from vnqp.ocp import OCPConfig


def peak_memory() -> int | None:
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def _datagen_run(out: str, cache: str, workers: int | None) -> dict:
    """One ``vnqp-datagen`` run into ``out`` (a fresh process): wall time and the stages."""
    args = [f"hydra.run.dir={out}"] + ([] if workers is None else [f"data.workers={workers}"])
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "from vnqp.apps.cli import datagen; datagen()",
                    *args], check=True, env=dict(os.environ, VNQP_JAX_CACHE=cache),
                   stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    with open(os.path.join(out, "dataset", "manifest.json")) as f:
        m = json.load(f)
    return {"workers": workers or "auto", "wall_seconds_incl_startup": wall,
            "datagen_seconds": m["seconds"], "samples": m["counts"]["samples"],
            "processes": [{k: p[k] for k in ("index", "seconds", "shards")}
                          for p in m["processes"]],
            "long_seconds_per_part": [p["seconds"] for p in m["long"]["parts"]],
            "shard_seconds": [e["seconds"] for e in m["shards"]]}


def main_job(out: str) -> None:
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, None):
            cache = os.path.join(tmp, f"cache-{workers}")
            for state in ("empty", "filled"):
                r = _datagen_run(os.path.join(tmp, f"run-{workers}-{state}"), cache, workers)
                runs.append({"compilation_cache": state, **r})
                print({k: r[k] for k in ("workers", "datagen_seconds", "samples")}, state,
                      flush=True)
    by = {(r["workers"], r["compilation_cache"]): r["datagen_seconds"] for r in runs}
    record = {"benchmark": "bench_datagen --main-job", **environment(),
              "config": "vnqp-datagen defaults (the main job's dataset)", "runs": runs,
              "auto_vs_one_process": {c: by[(1, c)] / by[("auto", c)]
                                      for c in ("empty", "filled")}}
    print(record["auto_vs_one_process"])
    write_json(out, record)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--main-job", action="store_true",
                    help="the main job's default dataset, fresh processes (module docstring)")
    ap.add_argument("--num-long", type=int, default=8)
    ap.add_argument("--gait", default="trot")
    ap.add_argument("--cycle", type=float, default=None)
    ap.add_argument("--shard-long", type=int, default=None)
    ap.add_argument("--batch-short", type=int, default=0)
    ap.add_argument("--float32", action="store_true", help="float32 solves (default float64)")
    ap.add_argument("--hessian", default="full")
    ap.add_argument("--warmup-long", type=int, default=None,
                    help="long trajectories of the compile/warm-up run (default: shard size)")
    ap.add_argument("--out", default="experiments/results/bench_datagen_cpu.json")
    args = ap.parse_args()
    if args.main_job:
        return main_job(args.out if args.out != ap.get_default("out")
                        else "experiments/results/bench_datagen_main_job_cpu.json")

    cycle = args.cycle or {"bound": 0.2}.get(args.gait, 0.4)
    gait, ocp = GaitConfig(name=args.gait, cycle=cycle), OCPConfig()
    shard = args.shard_long or max(1, min(args.num_long, 256))
    data = DataConfig(num_long=args.num_long, shard_long=shard, batch_short=args.batch_short,
                      x64=not args.float32, hessian=args.hessian, cold_start_probe=64)
    logs = []

    def log(msg):
        logs.append(msg)
        print(msg, flush=True)

    # Warm-up run at the same shapes (one shard): compiles everything the timed run uses.
    warm_n = args.warmup_long or shard
    t0 = time.perf_counter()
    generate(dataclasses.replace(data, num_long=warm_n, seed=99), gait, ocp, log=log)
    compile_and_first = time.perf_counter() - t0

    t0 = time.perf_counter()
    ds = generate(data, gait, ocp, log=log)
    wall = time.perf_counter() - t0
    m = ds.manifest
    short_seconds = wall - m["long"]["seconds"]
    record = {
        "benchmark": "bench_datagen", **environment(), "gait": args.gait, "cycle": cycle,
        "dtype": m["dtype"], "hessian": m["hessian"], "num_long": args.num_long,
        "shard_long": shard, "batch_short": args.batch_short or "auto",
        "wall_seconds": wall, "warmup_run_seconds_incl_compile": compile_and_first,
        "long_seconds": m["long"]["seconds"], "short_seconds_incl_probe": short_seconds,
        "samples": len(ds), "counts": m["counts"],
        "samples_per_s": len(ds) / wall,
        "short_solves_per_s": m["counts"]["attempted"] / short_seconds,
        "mean_iterations_long": m["long"]["mean_iterations"],
        "mean_iterations_short_warm": float(np.mean(ds.iterations)),
        "warm_start_probe": m["warm_start"], "peak_device_bytes": peak_memory(),
        "log_tail": logs[-6:],
    }
    print({k: v for k, v in record.items() if k not in ("versions", "log_tail")})
    write_json(args.out, record)


if __name__ == "__main__":
    main()
