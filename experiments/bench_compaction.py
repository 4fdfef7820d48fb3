"""Benchmark: straggler compaction of the dataset's BoxDDP solves (``data.compaction_iterations``).

A vmapped BoxDDP batch runs until its slowest problem stops, so the short solves (about 2–3
iterations warm-started, a few need tens) get a first pass of ``compaction_iterations``
and the problems still unconverged continue together in a smaller batch (the long solves:
``compaction_iterations_long``; the JSON of 2026-12-15 was measured when they got four
times the short setting). This times, in one process and after a warm-up call of each setting,
the long stage and one shard of short solves at each setting (the first listed is the
baseline), with their iteration counts and the largest difference of the targets to the
baseline's, and writes JSON with the device, versions and the ratios.

    python experiments/bench_compaction.py --num-long 16 --compaction 15 4 \\
        --out experiments/results/bench_compaction_cpu.json
"""

import argparse
import dataclasses
import time

import jax
import numpy as np

from vnqp.benchmarking import environment, write_json
from vnqp.data import DataConfig
from vnqp.data.generate import _expand
from vnqp.data.solves import solve_long, solve_shard
from vnqp.gait import GaitConfig
from vnqp.ocp import OCPConfig


def quiet(msg):
    """Progress lines of the solves: not printed (the timings are the output)."""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-long", type=int, default=16)
    ap.add_argument("--compaction", type=int, nargs="+", default=[15, 4])
    ap.add_argument("--repeats", type=int, default=2, help="timed calls per setting (best)")
    ap.add_argument("--out", default="experiments/results/bench_compaction_cpu.json")
    a = ap.parse_args()
    base = DataConfig(num_long=a.num_long, shard_long=a.num_long)
    jax.config.update("jax_enable_x64", base.x64)
    gait, ocp = GaitConfig(), OCPConfig()
    rows, ref, out = None, None, {}
    for c in a.compaction:
        data = dataclasses.replace(base, compaction_iterations=c)
        solve_long(data, gait, ocp, quiet, 0, a.num_long)  # compile
        t_long = []
        for _ in range(a.repeats):
            t = time.perf_counter()
            r = solve_long(data, gait, ocp, quiet, 0, a.num_long)
            t_long.append(time.perf_counter() - t)
        rows = rows or r  # every setting's short solves start from the baseline's long ones
        long = _expand(rows, 0, a.num_long)
        solve_shard(data, gait, ocp, long, 0, a.num_long, log=quiet)  # compile
        t_short = []
        for _ in range(a.repeats):
            t = time.perf_counter()
            s, counts = solve_shard(data, gait, ocp, long, 0, a.num_long, log=quiet)
            t_short.append(time.perf_counter() - t)
        ref = ref or s
        same = (s["traj_id"].shape == ref["traj_id"].shape
                and (s["traj_id"] == ref["traj_id"]).all() and (s["knot"] == ref["knot"]).all())
        out[str(c)] = {
            "long_seconds": min(t_long), "short_seconds": min(t_short),
            "long_mean_iterations": float(r["iterations"].mean()),
            "long_converged": int(r["converged"].sum()),
            "short_samples": counts["samples"], "short_attempted": counts["attempted"],
            "short_mean_iterations": float(s["iterations"].mean()),
            "short_max_iterations": int(s["iterations"].max()),
            "short_past_first_pass": int((s["iterations"] > c).sum()),
            "same_samples_as_baseline": bool(same),
            "max_abs_diff_g": float(np.abs(s["g"] - ref["g"]).max()) if same else None,
            "max_rel_diff_Vvv": (float(np.abs(s["Vvv"] - ref["Vvv"]).max()
                                       / np.abs(ref["Vvv"]).max()) if same else None)}
        print(c, out[str(c)], flush=True)
    b = out[str(a.compaction[0])]
    for c in a.compaction[1:]:
        o = out[str(c)]
        o["short_seconds_ratio_to_baseline"] = o["short_seconds"] / b["short_seconds"]
        o["long_seconds_ratio_to_baseline"] = o["long_seconds"] / b["long_seconds"]
    write_json(a.out, {"benchmark": "bench_compaction", **environment(),
                       "num_long": a.num_long, "baseline": a.compaction[0],
                       "gait": gait.name, "dtype": "float64" if base.x64 else "float32",
                       "settings": out})


if __name__ == "__main__":
    main()
