"""Benchmark: batched BoxDDP on the centroidal model (trot).

Measures problems/s and knot-iterations/s (T × iterations summed over the batch, per second)
for horizons 100 and 250 and growing batch sizes, cold-started (gravity compensation) and
warm-started (from the solution of a nearby problem, as the dataset's short solves are),
beside a baseline measured in the same run: the same jitted solver called on the problems
one at a time. Projects the paper-scale workload (313000 warm-started short solves of
T = 250) from the largest batch's warm rate.

    python experiments/bench_ocp.py --batch 1 16 256 1024 --out experiments/results/x.json
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.benchmarking import environment, time_call, write_json
from vnqp.gait import trot
from vnqp.ocp import OCPConfig, gravity_compensation, make_problem, solve

PAPER_SAMPLES = 313_000


def random_batch(n: int, horizon: int, seed: int):
    """n trot problems: random initial states (DESIGN §2 ranges), commands and phases."""
    rng = np.random.default_rng(seed)
    lim = np.array([0.02, 0.02, 0.02, 0.1, 0.1, 0.1, 0.3, 0.3, 0.3, 0.5, 0.5, 0.5])
    x0 = rng.uniform(-1, 1, (n, 12)) * lim
    x0[:, 2] += 0.21
    ang, speed = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 0.6, n)
    v = np.stack([speed * np.cos(ang), speed * np.sin(ang)], -1)
    phase = rng.uniform(0, 1, n)
    x0, v, phase = (jnp.asarray(a, jnp.float32) for a in (x0, v, phase))
    build = jax.jit(jax.vmap(lambda x, v_, p: make_problem(trot(), x, v_, OCPConfig(),
                                                           horizon=horizon, phase=p)))
    return build(x0, v, phase), x0


def _take(tree, i):
    """Problem i of a batched pytree."""
    return jax.tree.map(lambda a: a[i], tree)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[100, 250])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 16, 64, 256])
    ap.add_argument("--baseline", type=int, default=8, help="problems solved one at a time")
    ap.add_argument("--max-iterations", type=int, default=100)
    ap.add_argument("--out", default="experiments/results/bench_ocp_cpu.json")
    args = ap.parse_args()

    solve_batch = jax.jit(jax.vmap(
        lambda o, x, u: solve(o, x, u, max_iterations=args.max_iterations)))
    solve_one = jax.jit(lambda o, x, u: solve(o, x, u, max_iterations=args.max_iterations))
    record = {"benchmark": "bench_ocp", **environment(), "max_iterations": args.max_iterations,
              "gait": "trot", "dtype": "float32", "results": []}
    for T in args.horizons:
        # Baseline: the same solver, one problem per call.
        ocps, x0 = random_batch(args.baseline, T, seed=T)
        us0 = jax.vmap(gravity_compensation)(ocps.contact, ocps.mass)
        jax.block_until_ready(solve_one(_take(ocps, 0), x0[0], us0[0]))
        t0 = time.perf_counter()
        iters = 0
        for i in range(args.baseline):
            s = jax.block_until_ready(solve_one(_take(ocps, i), x0[i], us0[i]))
            iters += int(s.iterations)
        dt = time.perf_counter() - t0
        base = {"horizon": T, "mode": "one_at_a_time", "batch": 1, "problems": args.baseline,
                "seconds": dt, "problems_per_s": args.baseline / dt,
                "knot_iterations_per_s": T * iters / dt, "mean_iterations": iters / args.baseline}
        record["results"].append(base)
        print(base, flush=True)
        for n in args.batch:
            ocps, x0 = random_batch(n, T, seed=1000 + n + T)
            us0 = jax.vmap(gravity_compensation)(ocps.contact, ocps.mass)
            try:
                t_cold, cold = time_call(solve_batch, ocps, x0, us0, repeats=2)
                # Warm start: re-solve nearby problems (x0 shifted by about one knot of
                # motion) from the cold solutions' controls, like the dataset's short solves.
                x0w = x0.at[:, :6].add(0.004 * x0[:, 6:])
                t_warm, warm = time_call(solve_batch, ocps, x0w, cold.us, repeats=2)
            except Exception as e:  # out of memory at this batch: record and stop growing
                record["results"].append({"horizon": T, "batch": n, "error": repr(e)[:300]})
                print(f"T={T} batch={n}: {e!r}"[:300], flush=True)
                break
            for mode, t, sol in (("cold", t_cold, cold), ("warm", t_warm, warm)):
                it = np.asarray(sol.iterations)
                r = {"horizon": T, "mode": mode, "batch": n, "seconds": t,
                     "problems_per_s": n / t, "knot_iterations_per_s": T * it.sum() / t,
                     "mean_iterations": float(it.mean()), "max_iterations_in_batch": int(it.max()),
                     "converged_fraction": float(np.mean(sol.converged)),
                     "knot_iteration_rate_vs_one_at_a_time":
                         (T * it.sum() / t) / base["knot_iterations_per_s"]}
                record["results"].append(r)
                print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()},
                      flush=True)
            write_json(args.out, record)  # keep what is measured if a later size fails
    warm250 = [r for r in record["results"]
               if r.get("mode") == "warm" and r["horizon"] == 250]
    if warm250:
        best = max(warm250, key=lambda r: r["problems_per_s"])
        record["paper_scale_projection"] = {
            "short_solves": PAPER_SAMPLES, "batch": best["batch"],
            "seconds": PAPER_SAMPLES / best["problems_per_s"],
            "note": "313000 warm-started T=250 solves at the best measured warm batch rate"}
        print("paper-scale projection:", record["paper_scale_projection"])
    write_json(args.out, record)


if __name__ == "__main__":
    main()
