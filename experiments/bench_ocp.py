"""Benchmark: batched BoxDDP on the centroidal model against the hardware and Crocoddyl.

For each batch size (trot problems of horizon T from random states, commands and phases),
a cold solve (gravity compensation) and a warm one (a nearby start from the cold solution's
controls, as the dataset's short solves are), in float64 unless ``--float32``, with the
Gauss-Newton and/or the full value Hessian. Reported per run:

- useful knot-iterations/s: T × Σ iterations / wall time (one knot of one BoxDDP iteration
  of one problem); the run count T × n × max iterations beside it, and their ratio (the
  tail: a vmapped batch runs until its slowest member is done);
- the fraction of the device's float64 and float32 peak, by :func:`flops_per_knot_iteration`
  (a count of the algorithm as built) against a large matrix product timed in the same run;
- kernels per knot step: instructions in the compiled time-scan bodies (thunks on XLA:CPU,
  kernels on a GPU), from the optimised HLO;
- ``--linalg library unrolled``: XLA's products and factorisations batched by ``vmap``
  (the default), and the same algebra unrolled into scalar arithmetic, one problem after
  another by ``lax.map`` (``BoxDDPOptions.linalg``);
- on CPU, Crocoddyl's native BoxDDP (``--crocoddyl``, the ``bench`` extra) in the same
  process on LQR models of the same size (each knot's linearisation at vnqp's solution,
  same bounds): its cheapest model, so its per-knot cost is its solver's alone.

    python experiments/bench_ocp.py --pin 1 --crocoddyl --out experiments/results/x.json
"""

import argparse
import os
import sys
import time

import numpy as np


def flops_per_knot_iteration(nx: int = 12, nu: int = 12, qp_iterations: int = 1,
                             width: int | None = 4) -> int:
    """Floating-point operations of one knot of one BoxDDP iteration, as built
    (multiply-add = 2): backward pass (Q expansion: 2 products with fx, fu each and 3 more,
    Vx/Qu matvecs; box QP per iteration a Cholesky of the free block, its solve, the
    gradient and 10 candidate objectives; the gains' solve with nx right-hand sides; the
    value update ``V^xx = Q^xx + (Q^ux − μK)ᵀ K`` and the ``V^x`` matvecs), forward pass (one
    step length) and the closed-form derivatives. ``width``: the most non-zeros in a column
    of fx or fu, which the expansion's products multiply by (``Derivatives.fx_pattern``,
    ELLPACK; 4 for the centroidal model); None: dense fx, fu."""
    w = nx if width is None else width

    def mm(a, b, c):  # an [a, b] @ [b, c] product
        return 2 * a * b * c

    q_expansion = (mm(nx, w, nx) * 2 + mm(nu, w, nx) * 2 + mm(nu, w, nu)
                   + 2 * 2 * w * (nx + nu) + 2 * nx * (nx + nu))
    qp = qp_iterations * (nu ** 3 // 3 + 2 * 2 * nu * nu + 2 * nu * nu + 10 * 2 * nu * nu)
    gains = 2 * 2 * nu * nu * nx
    value = mm(nx, nu, nx) + 3 * 2 * nu * nx
    forward = 2 * nu * nx + 150
    derivatives = 300
    return q_expansion + qp + gains + value + forward + derivatives


def random_batch(n: int, horizon: int, seed: int, dtype):
    """n trot problems: random initial states (DESIGN §2 ranges), commands and phases."""
    import jax
    import jax.numpy as jnp

    from vnqp.gait import trot
    from vnqp.ocp import OCPConfig, make_problem

    rng = np.random.default_rng(seed)
    lim = np.array([0.02, 0.02, 0.02, 0.1, 0.1, 0.1, 0.3, 0.3, 0.3, 0.5, 0.5, 0.5])
    x0 = rng.uniform(-1, 1, (n, 12)) * lim
    x0[:, 2] += 0.21
    ang, speed = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 0.6, n)
    v = np.stack([speed * np.cos(ang), speed * np.sin(ang)], -1)
    phase = rng.uniform(0, 1, n)
    x0, v, phase = (jnp.asarray(a, dtype) for a in (x0, v, phase))
    build = jax.jit(jax.vmap(lambda x, v_, p: make_problem(trot(), x, v_, OCPConfig(),
                                                           horizon=horizon, phase=p)))
    return build(x0, v, phase), x0


def kernels_per_knot(hlo: str, horizon: int) -> list[int]:
    """Launches of one trip of each loop body with trip count ``horizon`` (the time scans):
    kernels, thunks and library calls, loops inside it at one iteration each."""
    from vnqp.benchmarking import loop_census, loops_with_trip

    return [b["total"] for b in loops_with_trip(loop_census(hlo), horizon)]


def matmul_peak(dtype, size: int) -> float:
    """Achieved FLOP/s of a size² matrix product on the default device (the peak the
    fractions are taken against)."""
    import jax
    import jax.numpy as jnp

    a = jnp.ones((size, size), dtype) / size
    f = jax.jit(lambda x: x @ x)
    jax.block_until_ready(f(a))
    t0, reps = time.perf_counter(), 0
    while time.perf_counter() - t0 < 1.0:
        jax.block_until_ready(f(a))
        reps += 1
    return 2 * size ** 3 * reps / (time.perf_counter() - t0)


def crocoddyl_rate(ocps, x0, sols, n: int, iterations: int = 50) -> dict:
    """Crocoddyl's BoxDDP on LQR models built from vnqp's linearisation at its solution for
    the first n problems: knot-iterations/s (``th_stop`` 1e-300: every iteration runs)."""
    import crocoddyl
    import jax
    import jax.numpy as jnp

    from vnqp.ocp import centroidal, ddp, gravity_compensation

    T = sols.us.shape[1]
    total_it, total_t, costs = 0, 0.0, []
    for i in range(n):
        o = jax.tree.map(lambda a, i=i: a[i], ocps)
        p = centroidal._Params(o, jnp.linalg.inv(o.inertia))
        xs, us = np.asarray(sols.xs[i], np.float64), np.asarray(sols.us[i], np.float64)
        q = jax.tree.map(lambda a: np.asarray(a, np.float64),
                         ddp.quadratize(centroidal.DERIVATIVES, sols.xs[i], sols.us[i], p))
        models = []
        for t in range(T):
            A, B = q.fx[t], q.fu[t]
            m = crocoddyl.ActionModelLQR(
                A, B, q.lxx[t], q.luu[t], np.zeros((12, 12)), xs[t + 1] - A @ xs[t] - B @ us[t],
                q.lx[t] - q.lxx[t] @ xs[t], q.lu[t] - q.luu[t] @ us[t])
            m.u_lb, m.u_ub = np.asarray(o.u_lb[t], np.float64), np.asarray(o.u_ub[t], np.float64)
            models.append(m)
        term = crocoddyl.ActionModelLQR(
            np.eye(12), np.zeros((12, 12)), q.lxx[T], np.eye(12), np.zeros((12, 12)),
            np.zeros(12), q.lx[T] - q.lxx[T] @ xs[T], np.zeros(12))
        problem = crocoddyl.ShootingProblem(np.asarray(x0[i], np.float64), models, term)
        solver = crocoddyl.SolverBoxDDP(problem)
        solver.th_stop = 1e-300
        us0 = list(np.asarray(gravity_compensation(o.contact, o.mass), np.float64))
        xs0 = problem.rollout(us0)
        solver.solve(xs0, us0, 2, False)  # warm-up
        t0 = time.perf_counter()
        solver.solve(xs0, us0, iterations, False)
        total_t += time.perf_counter() - t0
        total_it += solver.iter
        costs.append(solver.cost)
    return {"solver": "crocoddyl.SolverBoxDDP on ActionModelLQR", "problems": n,
            "iterations": total_it, "seconds": total_t,
            "knot_iterations_per_s": T * total_it / total_t}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, default=250)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 16, 64])
    ap.add_argument("--hessian", nargs="+", default=["gauss_newton", "full"])
    ap.add_argument("--float32", action="store_true", help="float32 (default float64)")
    ap.add_argument("--linalg", nargs="+", default=["library"],
                    choices=["library", "unrolled", "fused"],
                    help="BoxDDPOptions.linalg; fused: BoxDDPOptions(kernel='fused'), the "
                         "passes as one kernel each (vnqp.ocp.fused)")
    ap.add_argument("--lanes", type=int, default=64, help="kernel=fused: problems a program")
    ap.add_argument("--loop", default="auto", choices=["auto", "vmap", "map"],
                    help="how a batch runs: vmap, or lax.map (one problem after another, "
                         "each to its own convergence); auto: vmap for library, lax.map "
                         "for unrolled on a CPU, vmap on a GPU")
    ap.add_argument("--max-iterations", type=int, default=200)
    ap.add_argument("--pin", type=int, default=None,
                    help="run on this one CPU core (set before JAX starts)")
    ap.add_argument("--crocoddyl", type=int, default=0, metavar="N",
                    help="also time Crocoddyl's BoxDDP on N problems (CPU)")
    ap.add_argument("--peak-size", type=int, default=None,
                    help="matrix size of the peak measurement (default 1024 CPU, 8192 GPU)")
    ap.add_argument("--out", default="experiments/results/bench_ocp_cpu.json")
    args = ap.parse_args()
    if args.pin is not None:
        os.sched_setaffinity(0, {args.pin})
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    import jax.numpy as jnp

    from vnqp.benchmarking import environment, write_json
    from vnqp.ocp import BoxDDPOptions, gravity_compensation, solve

    dtype = jnp.float32 if args.float32 else jnp.float64
    T = args.horizon
    cpu = jax.default_backend() == "cpu"
    size = args.peak_size or (1024 if cpu else 8192)
    peaks = {"float64": matmul_peak(jnp.float64, size) if not args.float32 else None,
             "float32": matmul_peak(jnp.float32, size)}
    flops = flops_per_knot_iteration()
    flops_dense = flops_per_knot_iteration(width=None)
    record = {"benchmark": "bench_ocp", **environment(), "horizon": T,
              "dtype": "float32" if args.float32 else "float64", "pinned_core": args.pin,
              "flops_per_knot_iteration": flops,
              "flops_per_knot_iteration_dense_fx_fu": flops_dense, "peak_matmul_flops": peaks,
              "peak_matmul_size": size, "results": []}
    print({k: record[k] for k in ("device", "cpu", "flops_per_knot_iteration")},
          {k: f"{v / 1e9:.1f} GFLOP/s" for k, v in peaks.items() if v}, flush=True)
    for linalg, hessian in [(la, h) for la in args.linalg for h in args.hessian]:
        def one(o, x, u, h=hessian, la=linalg):
            opts = (BoxDDPOptions(kernel="fused", lanes=args.lanes) if la == "fused"
                    else BoxDDPOptions(linalg=la))
            return solve(o, x, u, max_iterations=args.max_iterations, hessian=h,
                         options=opts)

        loop = args.loop if args.loop != "auto" else (
            "map" if cpu and linalg == "unrolled" else "vmap")
        solve_batch = jax.jit(jax.vmap(one) if loop == "vmap" else
                              lambda o, x, u: jax.lax.map(lambda a: one(*a), (o, x, u)))
        for n in args.batch:
            ocps, x0 = random_batch(n, T, seed=1000 + n, dtype=dtype)
            us0 = jax.vmap(gravity_compensation)(ocps.contact, ocps.mass).astype(dtype)
            t0 = time.perf_counter()
            compiled = solve_batch.lower(ocps, x0, us0).compile()
            compile_s = time.perf_counter() - t0
            kernels = kernels_per_knot(compiled.as_text(), T)
            runs = {}
            cold = jax.block_until_ready(compiled(ocps, x0, us0))
            x0w = x0.at[:, :6].add(0.004 * x0[:, 6:])
            for mode, args_ in (("cold", (ocps, x0, us0)), ("warm", (ocps, x0w, cold.us))):
                jax.block_until_ready(compiled(*args_))
                t0 = time.perf_counter()
                sol = jax.block_until_ready(compiled(*args_))
                runs[mode] = (time.perf_counter() - t0, sol)
            for mode, (t, sol) in runs.items():
                it = np.asarray(sol.iterations)
                useful = T * it.sum() / t
                r = {"hessian": hessian, "linalg": linalg,
                     "loop": "vmap" if loop == "vmap" else "lax.map",
                     "mode": mode, "batch": n, "seconds": t,
                     "compile_seconds": compile_s, "problems_per_s": n / t,
                     "mean_iterations": float(it.mean()), "max_iterations": int(it.max()),
                     "useful_knot_iterations_per_s": useful,
                     # lax.map runs each problem only to its own convergence: no tail.
                     "run_knot_iterations_per_s": T * n * max(int(it.max()), 1) / t
                     if loop == "vmap" else useful,
                     "tail_efficiency": float(it.sum() / max(n * it.max(), 1))
                     if loop == "vmap" else 1.0,
                     "converged_fraction": float(np.mean(sol.converged)),
                     "fraction_of_float64_peak": useful * flops / peaks["float64"]
                     if peaks["float64"] else None,
                     "fraction_of_float32_peak": useful * flops / peaks["float32"],
                     "kernels_per_knot_step": kernels}
                record["results"].append(r)
                print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()},
                      flush=True)
            # Crocoddyl once per (linalg, Hessian) group, at its first batch: the ratios use
            # the median of these runs (a shared host's speed drifts over a run).
            if args.crocoddyl and cpu and n == args.batch[0]:
                c = crocoddyl_rate(ocps, x0, cold, min(args.crocoddyl, n) if n > 1 else 1)
                if n < args.crocoddyl:  # more problems than the batch: a batch of its own
                    ocps_c, x0_c = random_batch(args.crocoddyl, T, seed=7, dtype=dtype)
                    us_c = jax.vmap(gravity_compensation)(ocps_c.contact, ocps_c.mass)
                    sol_c = jax.block_until_ready(solve_batch(ocps_c, x0_c, us_c.astype(dtype)))
                    c = crocoddyl_rate(ocps_c, x0_c, sol_c, args.crocoddyl)
                record.setdefault("crocoddyl_runs", []).append(c)
                runs_c = sorted(record["crocoddyl_runs"], key=lambda r: r["knot_iterations_per_s"])
                record["crocoddyl"] = runs_c[len(runs_c) // 2]
                print(c, flush=True)
            write_json(args.out, record)
    if "crocoddyl" in record:
        croc = record["crocoddyl"]["knot_iterations_per_s"]
        for hessian in args.hessian:
            best = max((r for r in record["results"] if r["hessian"] == hessian),
                       key=lambda r: r["useful_knot_iterations_per_s"], default=None)
            if best:
                record[f"best_{hessian}_vs_crocoddyl"] = {
                    "batch": best["batch"], "mode": best["mode"], "linalg": best["linalg"],
                    "useful_ratio": best["useful_knot_iterations_per_s"] / croc,
                    "run_ratio": best["run_knot_iterations_per_s"] / croc}
                print(hessian, record[f"best_{hessian}_vs_crocoddyl"])
    write_json(args.out, record)


if __name__ == "__main__":
    sys.exit(main())
