"""Benchmark: the Riccati step's dense core on XLA:CPU, three ways, against each other.

One knot of the backward pass without the box QP (12 states, 12 controls, float64): the
expansion ``Q = [fx fu]ᵀ V [fx fu] + l``, a Cholesky of ``Quu``, the gains ``K = −Quu⁻¹ Qux``
and ``V = Qxx + Quxᵀ K``, in a ``lax.scan`` over T knots for B problems. Written

- ``library``: batched 12 × 12 products, ``cholesky``, ``cho_solve`` (XLA's library calls;
  how :func:`vnqp.ocp.ddp.backward_pass` is written);
- ``merged``: the same with the five expansion products as two of ``F = [fx fu]``;
- ``batch_minor``: problems on the last axis, every product and the Cholesky unrolled into
  element-wise operations over the batch (SIMD over problems, one fused loop per op).

Reports µs per knot per problem for each batch size, the gains' agreement (they must
match), and the ratios to ``library`` measured in the same run. What this bounds: the
whole BoxDDP iteration cannot be cheaper per knot than its Riccati core.

    python experiments/bench_riccati_cpu.py --pin 1 --batch 1 16 64
"""

import argparse
import os
import sys
import time

import numpy as np

N = 12


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 16, 64])
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--pin", type=int, default=None, help="run on this one CPU core")
    ap.add_argument("--out", default="experiments/results/bench_riccati_cpu.json")
    args = ap.parse_args()
    if args.pin is not None:
        os.sched_setaffinity(0, {args.pin})
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from vnqp.benchmarking import environment, write_json
    from vnqp.ocp.ddp import ALGEBRA

    def swap(a):
        return jnp.swapaxes(a, -1, -2)

    def library(V, inp):
        fx, fu, lxx, luu = inp
        fxV, fuV = swap(fx) @ V, swap(fu) @ V
        Qxx, Qux, Quu = lxx + fxV @ fx, fuV @ fx, luu + fuV @ fu
        K = -jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(Quu), True), Qux)
        Vn = Qxx + swap(Qux) @ K
        return 0.5 * (Vn + swap(Vn)), K

    def merged(V, inp):
        fx, fu, lxx, luu = inp
        F = jnp.concatenate([fx, fu], axis=-1)
        Q = (swap(F) @ V) @ F
        Qxx, Qux, Quu = lxx + Q[:, :N, :N], Q[:, N:, :N], luu + Q[:, N:, N:]
        K = -jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(Quu), True), Qux)
        Vn = Qxx + swap(Qux) @ K
        return 0.5 * (Vn + swap(Vn)), K

    def mm(A, B):  # [i, k, batch] @ [k, j, batch]
        return jnp.sum(A[:, :, None, :] * B[None, :, :, :], axis=1)

    def tr(A):
        return jnp.transpose(A, (1, 0, 2))

    def chol_solve(H, R):  # H [n, n, batch] SPD, R [n, m, batch] -> H⁻¹ R, unrolled
        return ALGEBRA["unrolled"].cho_solve(ALGEBRA["unrolled"].chol(H), R)

    def batch_minor(V, inp):
        fx, fu, lxx, luu = inp
        fxV, fuV = mm(tr(fx), V), mm(tr(fu), V)
        Qxx, Qux, Quu = lxx + mm(fxV, fx), mm(fuV, fx), luu + mm(fuV, fu)
        K = -chol_solve(Quu, Qux)
        Vn = Qxx + mm(tr(Qux), K)
        return 0.5 * (Vn + tr(Vn)), K

    T = args.horizon
    results = []
    for B in args.batch:
        rng = np.random.default_rng(0)

        def spd(*s, rng=rng):
            a = rng.normal(size=s + (N, N))
            return a @ np.swapaxes(a, -1, -2) + N * np.eye(N)

        major = (np.eye(N) + 0.01 * rng.normal(size=(T, B, N, N)),
                 0.01 * rng.normal(size=(T, B, N, N)), spd(T, B), spd(T, B))
        V0 = spd(B)
        row = {"batch": B}
        K_ref = None
        for name, step in (("library", library), ("merged", merged),
                           ("batch_minor", batch_minor)):
            minor = name == "batch_minor"
            xs = tuple(jnp.asarray(np.moveaxis(a, 1, -1) if minor else a) for a in major)
            v = jnp.asarray(np.moveaxis(V0, 0, -1) if minor else V0)
            f = jax.jit(lambda v, *xs, step=step: jax.lax.scan(step, v, xs))
            t0 = time.perf_counter()
            out = jax.block_until_ready(f(v, *xs))
            compile_s = time.perf_counter() - t0
            times = []
            for _ in range(5):
                t0 = time.perf_counter()
                out = jax.block_until_ready(f(v, *xs))
                times.append(time.perf_counter() - t0)
            K = np.asarray(out[1])
            K = np.moveaxis(K, -1, 1) if minor else K
            if K_ref is None:
                K_ref = K
            row[name] = {"us_per_knot_per_problem": min(times) / T / B * 1e6,
                         "compile_seconds": compile_s,
                         "max_abs_gain_difference": float(np.abs(K - K_ref).max())}
        for name in ("merged", "batch_minor"):
            row[name]["speedup_vs_library"] = (row["library"]["us_per_knot_per_problem"]
                                               / row[name]["us_per_knot_per_problem"])
        print({k: (v if k == "batch" else round(v["us_per_knot_per_problem"], 3))
               for k, v in row.items()}, flush=True)
        results.append(row)
    write_json(args.out, {"benchmark": "bench_riccati_cpu", **environment(),
                          "horizon": T, "pinned_core": args.pin, "results": results})


if __name__ == "__main__":
    main()
