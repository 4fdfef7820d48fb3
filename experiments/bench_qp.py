"""Benchmark of the one-step force QP (DESIGN §6): accuracy against a KKT-certified float64
reference, single-solve CPU latency (with and without the committed trot ValueNet's forward
pass in the same jitted call, its weights bound into the compiled function as a controller
binds them) beside OSQP and ProxQP on the same instances, and batched throughput.

    python experiments/bench_qp.py --n 300 --batch 4096 65536 --out experiments/results/x.json
"""

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.benchmarking import environment
from vnqp.qp import ForceQPParams, solve_force_qp
from vnqp.qp import testing as T
from vnqp.valuenet import load_checkpoint, make_predict, predict

FIELDS = T.Instances._fields


def _median_us(fn, reps):
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e6 * float(np.median(times))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=300, help="instances for latency/accuracy")
    ap.add_argument("--reps", type=int, default=5, help="passes over the instances")
    ap.add_argument("--batch", type=int, nargs="*", default=[4096], help="batched sizes")
    ap.add_argument("--jaxopt-batch-max", type=int, default=4096,
                    help="skip jaxopt in batches larger than this")
    ap.add_argument("--x64", action="store_true", help="float64 instead of float32")
    ap.add_argument("--batched-only", action="store_true",
                    help="only the batched throughput (no OSQP/ProxQP needed: GPU machines)")
    ap.add_argument("--out", default="experiments/results/bench_qp_cpu.json")
    a = ap.parse_args()
    jax.config.update("jax_enable_x64", a.x64)
    dtype = np.float64 if a.x64 else np.float32
    inst = T.random_instances(a.n, seed=123, dtype=dtype)
    params = ForceQPParams()
    out = {**environment(), "dtype": np.dtype(dtype).name, "n_instances": a.n,
           "instances": "testing.random_instances(seed=123): cond(H) ≤ 1e4, 2–4 feet in "
                        "contact"}
    if not a.batched_only:
        single(a, inst, params, dtype, out)
    batched(a, inst, params, out)
    with open(a.out, "w") as fh:
        json.dump(out, fh, indent=1)
    print(json.dumps(out, indent=1))


def single(a, inst, params, dtype, out):
    """Accuracy against certified references and single-solve latency, ours beside OSQP and
    ProxQP (re-used objects), into ``out``."""
    x_ref, certified, _ = T.reference_batch(inst)
    out["reference_certified"] = int(certified.sum())

    # ---- accuracy + single-solve latency, our solvers
    net = load_checkpoint(os.path.join(os.path.dirname(__file__), "..", "vnqp", "assets",
                                       "valuenet", "trot")).params
    # one device array per instance: slicing a batch inside the timed call would time an
    # eager gather too
    phi = [jnp.asarray(p, dtype) for p in np.random.default_rng(0).normal(
        size=(a.n, net.feature_dim))]
    # ipm_lapack: the same algorithm on jnp.linalg (LAPACK) calls, the previous default
    for solver in ("ipm", "ipm_lapack", "jaxopt"):
        f = jax.jit(lambda *x, s=solver: solve_force_qp(*x, params, solver=s))

        def with_net(phi, g, H, v, com, feet, contact, s=solver):
            g_net, vvv = predict(net, phi)  # same call: ValueNet forward + QP
            g = g + 0.0 * g_net  # (the instance's g, H keep the accuracy check)
            H = H + 0.0 * vvv
            return solve_force_qp(g, H, v, com, feet, contact, params, solver=s)

        fn = jax.jit(with_net)
        args = [[jnp.asarray(getattr(inst, k)[i]) for k in FIELDS] for i in range(a.n)]
        forces, iters = [], []
        for i in range(a.n):
            r = f(*args[i])
            forces.append(np.asarray(r.forces, np.float64))
            iters.append(int(r.iterations))
        jax.block_until_ready(fn(phi[0], *args[0]))
        lat = [_median_us(lambda i=i, f=f, x=args: jax.block_until_ready(f(*x[i])), a.reps)
               for i in range(a.n)]
        lat_net = [_median_us(lambda i=i, f=fn, x=args: jax.block_until_ready(f(phi[i], *x[i])),
                              a.reps)
                   for i in range(a.n)]
        err = np.abs(np.stack(forces) - x_ref).max(axis=1)
        out[solver] = {"latency_us_median": float(np.median(lat)),
                       "latency_with_valuenet_us_median": float(np.median(lat_net)),
                       "max_force_err_N": float(err.max()), "p99_force_err_N":
                           float(np.quantile(err, 0.99)),
                       "iterations_median": float(np.median(iters)),
                       "iterations_max": int(np.max(iters))}
    jnet = make_predict(net)
    jax.block_until_ready(jnet(phi[0]))
    out["valuenet_alone_us_median"] = _median_us(lambda: jax.block_until_ready(jnet(phi[0])),
                                                 200)
    # the same forward pass with the weights as arguments: Python-side dispatch of the
    # parameter pytree on every call
    jarg = jax.jit(predict)
    jax.block_until_ready(jarg(net, phi[0]))
    out["valuenet_params_as_arguments_us_median"] = _median_us(
        lambda: jax.block_until_ready(jarg(net, phi[0])), 200)
    out["valuenet"] = (f"committed trot ValueNet {net.config.depth}x{net.config.width} "
                       f"{net.config.activation}, φ [{net.feature_dim}]")

    # ---- OSQP / ProxQP, re-used objects (update q and the bounds per instance)
    data = [T.qp_data_np(inst, i) for i in range(a.n)]
    for name in ("osqp", "proxqp"):
        P, q, G, h, rm, _, _ = data[0]
        errs, lat = [], []
        if name == "osqp":
            s = T.osqp_solver(P, q, G, h, rm, eps=1e-9)
        else:
            s = T.proxqp_solver(P, q, G, h, rm, eps=1e-9)
        for i, (P, q, _, h, rm, _, _) in enumerate(data):
            u = np.where(rm, h, np.inf if name == "osqp" else 1e20)
            best = np.inf
            for _ in range(a.reps):
                t = time.perf_counter()
                if name == "osqp":
                    s.update(Px=T.triu_csc(P).data, q=q, u=u)
                    x = s.solve(raise_error=False).x
                else:
                    s.update(H=P, g=q, u=u)
                    s.solve()
                    x = s.results.x
                best = min(best, time.perf_counter() - t)
            lat.append(1e6 * best)
            errs.append(np.abs(x - x_ref[i]).max())
        out[name] = {"latency_us_median": float(np.median(lat)),
                     "max_force_err_N": float(np.max(errs)),
                     "p99_force_err_N": float(np.quantile(errs, 0.99)),
                     "settings": "eps_abs=1e-9 (OSQP: eps_rel=1e-9, polishing), re-used "
                                 "object, P/q/u updated per solve, best of reps"}
    px = out["proxqp"]["latency_us_median"]
    out["ratio_vs_proxqp"] = {k: out[k]["latency_us_median"] / px
                              for k in ("ipm", "ipm_lapack", "jaxopt", "osqp")}
    out["ratio_ipm_vs_ipm_lapack"] = (out["ipm"]["latency_us_median"]
                                      / out["ipm_lapack"]["latency_us_median"])
    out["xla_flags"] = os.environ.get("XLA_FLAGS", "")



def batched(a, inst, params, out):
    """Batched (vmap) solves per second at the ``--batch`` sizes on device 0, into ``out``."""
    out["batched"] = {}
    for n in a.batch:
        big = T.Instances(*(np.resize(arr, (n, *arr.shape[1:])) for arr in inst))
        bargs = [jnp.asarray(getattr(big, k)) for k in FIELDS]
        small = n <= a.jaxopt_batch_max
        for solver in ("ipm", "ipm_lapack", "jaxopt") if small else ("ipm",):
            fb = jax.jit(jax.vmap(lambda *x, s=solver: solve_force_qp(*x, params, solver=s)))
            jax.block_until_ready(fb(*bargs))
            t = time.perf_counter()
            reps = 1 if solver == "jaxopt" else 3
            for _ in range(reps):
                jax.block_until_ready(fb(*bargs))
            dt = (time.perf_counter() - t) / reps
            out["batched"][f"{solver}_{n}"] = {"seconds": dt, "solves_per_s": n / dt}


if __name__ == "__main__":
    main()
