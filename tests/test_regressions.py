"""Regressions of problems found outside the unit tests."""

import os
import subprocess
import sys
import textwrap


def test_batched_force_qp_does_not_deadlock_on_cpu():
    """XLA CPU's concurrency-optimized scheduler deadlocked the vmapped force QP at batch
    4096 on its second call (jaxlib 0.10.2); ``import vnqp`` turns it off. The check runs in
    a fresh process with a time limit: a hang fails the test instead of stalling the run."""
    script = textwrap.dedent("""
        import numpy as np, jax, jax.numpy as jnp
        from vnqp.qp import ForceQPParams, solve_force_qp
        from vnqp.qp import testing as T
        inst = T.random_instances(32, seed=1, dtype=np.float32)
        n = 4096
        big = [jnp.asarray(np.resize(a, (n, *a.shape[1:]))) for a in inst]
        f = jax.jit(jax.vmap(lambda *x: solve_force_qp(*x, ForceQPParams())))
        for _ in range(3):
            out = jax.block_until_ready(f(*big))
        assert np.all(np.isfinite(np.asarray(out.forces)))
        print("ok")
    """)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env=env, timeout=240)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-2000:]
