"""Probe: Pallas Triton, float64, lanes = problems; an unrolled Cholesky + solves per knot
inside a fori_loop over T knots. Compile time and throughput against XLA's vmapped
library path on the same work (docs/results.md, "Fused kernels"). Settings by environment:
T (knots), BK (problems a program), REPS (factorisations a knot), WARPS, BATCHES, OUT.

    OUT=/tmp BATCHES="4096 16384" python experiments/probe_pallas.py
"""
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plt

jax.config.update("jax_enable_x64", True)

N = 12
T = int(os.environ.get("T", 250))
BK = int(os.environ.get("BK", 128))
REPS = int(os.environ.get("REPS", 1))  # repeats of the factor+solve per knot (body size)


def chol_lanes(H):
    n = len(H)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = H[j][j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        d = jnp.sqrt(s)
        inv = 1.0 / d
        L[j][j] = d
        for i in range(j + 1, n):
            s = H[i][j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * inv
    return L


def solve_lanes(L, b):
    n = len(L)
    y = []
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y.append(s / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return x


def kernel(h_ref, b_ref, x_ref):
    # h_ref [T, N*N, BK], b_ref [T, N, BK], x_ref [T, N, BK]
    def body(i, carry):
        t = T - 1 - i
        H = [[h_ref[t, a * N + c, :] for c in range(N)] for a in range(N)]
        b = [b_ref[t, a, :] + 1e-3 * carry[a] for a in range(N)]
        for _ in range(REPS):
            L = chol_lanes(H)
            b = solve_lanes(L, b)
            b = [jnp.where(v > 1e3, 1e3, v) for v in b]
        for a in range(N):
            x_ref[t, a, :] = b[a]
        return tuple(b)
    zero = jnp.zeros((BK,), jnp.float64)
    jax.lax.fori_loop(0, T, body, tuple(zero for _ in range(N)))


def fused(h, b):  # h [T, N*N, B], b [T, N, B]
    B = h.shape[-1]
    return pl.pallas_call(
        kernel, out_shape=jax.ShapeDtypeStruct(b.shape, b.dtype), grid=(B // BK,),
        in_specs=[pl.BlockSpec((T, N * N, BK), lambda i: (0, 0, i)),
                  pl.BlockSpec((T, N, BK), lambda i: (0, 0, i))],
        out_specs=pl.BlockSpec((T, N, BK), lambda i: (0, 0, i)),
        compiler_params=plt.CompilerParams(num_warps=int(os.environ.get("WARPS", 4)), num_stages=1),
    )(h, b)


def xla(h, b):  # h [B, T, N, N], b [B, T, N]; the library path, a scan over knots
    def one(hp, bp):
        def step(carry, inp):
            H, bb = inp
            v = bb + 1e-3 * carry
            for _ in range(REPS):
                Lc = jnp.linalg.cholesky(H)
                v = jax.scipy.linalg.cho_solve((Lc, True), v)
                v = jnp.minimum(v, 1e3)
            return v, v
        _, xs = jax.lax.scan(step, jnp.zeros(N), (hp, bp), reverse=True)
        return xs
    return jax.vmap(one)(h, b)


def timeit(f, *a, n=3):
    t0 = time.perf_counter()
    jax.block_until_ready(f(*a))
    c = time.perf_counter() - t0
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*a))
        ts.append(time.perf_counter() - t0)
    return c, min(ts)


out = {"jax": jax.__version__, "device": str(jax.devices()[0].device_kind), "T": T, "BK": BK,
       "REPS": REPS}
rng = np.random.default_rng(0)
for B in [int(s) for s in os.environ.get("BATCHES", "4096 65536").split()]:
    key = jax.random.PRNGKey(B)
    A = jax.random.normal(key, (B, T, N, N)) * 0.3
    hx = A @ jnp.swapaxes(A, -1, -2) + 3 * jnp.eye(N)
    del A
    bx = jax.random.normal(jax.random.PRNGKey(1), (B, T, N))
    hf = jnp.transpose(hx.reshape(B, T, N * N), (1, 2, 0))
    bf = jnp.transpose(bx, (1, 2, 0))
    jf, jx = jax.jit(fused), jax.jit(xla)
    r = {"B": B}
    try:
        r["fused_first_s"], r["fused_s"] = timeit(jf, hf, bf)
        xf = np.asarray(jf(hf, bf)).transpose(2, 0, 1)
    except Exception as e:
        r["fused_error"] = repr(e)[:2000]
        xf = None
    r["xla_first_s"], r["xla_s"] = timeit(jx, hx, bx)
    xx = np.asarray(jx(hx, bx))
    if xf is not None:
        r["max_diff"] = float(np.max(np.abs(xf - xx)))
        r["speedup"] = r["xla_s"] / r["fused_s"]
        r["fused_knots_per_s"] = B * T / r["fused_s"]
    r["xla_knots_per_s"] = B * T / r["xla_s"]
    out.setdefault("runs", []).append(r)
    print(json.dumps(r), flush=True)
with open(os.path.join(os.environ.get("OUT", "/tmp"), f"probe_{REPS}_{BK}.json"), "w") as f:
    json.dump(out, f, indent=1)
