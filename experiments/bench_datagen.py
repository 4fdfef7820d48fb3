"""Benchmark: dataset generation (long solves, then warm-started short solves).

Writes JSON with the device, wall time of each stage, samples/s, short solves/s, mean
iterations (long, short warm, and a cold-started probe of the same short problems: the
baseline the warm start is measured against), the convergence rate and peak device memory.
A second, timed run reuses the compiled functions, so compile time is reported apart.

    python experiments/bench_datagen.py --num-long 2048 --gait trot --out results.json
"""

import argparse
import dataclasses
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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
