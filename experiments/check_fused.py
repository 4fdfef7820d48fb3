"""The fused BoxDDP kernels against the XLA passes on the same batch (the reference test of
``BoxDDPOptions(kernel="fused")`` where it compiles, a GPU): trot problems of horizon T from
random states (``bench_ocp.random_batch``), float64, the full value Hessian, each solved by
both; per field the largest difference relative to the field's largest value, iterations
and statuses compared, compile and run times, and each kernel's size (operations in its
body, loops once: what the GPU compiler must compile). Writes JSON; ``--sizes-only``: the
kernel sizes alone (no compile; a CPU does it in a minute).

    python experiments/check_fused.py --batch 1024 --out experiments/results/x.json
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--horizon", type=int, default=250)
    ap.add_argument("--lanes", type=int, default=64)
    ap.add_argument("--hessian", default="full")
    ap.add_argument("--out", default="experiments/results/check_fused.json")
    ap.add_argument("--sizes-only", action="store_true")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    from bench_ocp import random_batch

    from vnqp.benchmarking import environment, write_json
    from vnqp.ocp import BoxDDPOptions, gravity_compensation, solve

    ocps, x0 = random_batch(args.batch, args.horizon, seed=3, dtype=np.float64)
    us0 = jax.vmap(gravity_compensation)(ocps.contact, ocps.mass)
    record = {"benchmark": "check_fused", **environment(), "batch": args.batch,
              "horizon": args.horizon, "hessian": args.hessian, "lanes": args.lanes}
    sols = {}
    for kernel in (("fused",) if args.sizes_only else ("xla", "fused")):
        opts = BoxDDPOptions(kernel=kernel, lanes=args.lanes, line_search="parallel",
                             box_qp_unroll=True)
        f = jax.jit(jax.vmap(lambda o, x, u, opts=opts: solve(
            o, x, u, max_iterations=200, hessian=args.hessian, options=opts)))
        if kernel == "fused":
            from vnqp.benchmarking import pallas_kernel_sizes

            record["kernels"] = pallas_kernel_sizes(jax.make_jaxpr(f)(ocps, x0, us0))
            print("kernels", record["kernels"], flush=True)
            if args.sizes_only:
                write_json(args.out, record)
                return
        t0 = time.perf_counter()
        c = f.lower(ocps, x0, us0).compile()
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(c(ocps, x0, us0))
        t0 = time.perf_counter()
        sols[kernel] = jax.block_until_ready(c(ocps, x0, us0))
        run_s = time.perf_counter() - t0
        it = np.asarray(sols[kernel].iterations)
        record[kernel] = {"compile_seconds": compile_s, "seconds": run_s,
                          "mean_iterations": float(it.mean()), "max_iterations": int(it.max()),
                          "converged_fraction": float(np.mean(sols[kernel].converged)),
                          "useful_knot_iterations_per_s": args.horizon * it.sum() / run_s}
        print(kernel, record[kernel], flush=True)
    a, b = sols["xla"], sols["fused"]
    diff = {}
    for name in ("xs", "us", "cost", "Vx", "Vxx", "K"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        scale = np.abs(x).reshape(len(x), -1).max(axis=1) + 1e-300
        rel = np.abs(x - y).reshape(len(x), -1).max(axis=1) / scale
        diff[name] = {"max": float(rel.max()), "median": float(np.median(rel))}
    record["relative_difference"] = diff
    record["same_iterations"] = float(np.mean(np.asarray(a.iterations) == np.asarray(b.iterations)))
    record["same_status"] = float(np.mean(np.asarray(a.status) == np.asarray(b.status)))
    record["same_free"] = float(np.mean(np.asarray(a.free) == np.asarray(b.free)))
    record["speedup"] = record["xla"]["seconds"] / record["fused"]["seconds"]
    print({k: record[k] for k in ("relative_difference", "same_iterations", "same_status",
                                  "same_free", "speedup")}, flush=True)
    write_json(args.out, record)


if __name__ == "__main__":
    sys.exit(main())
