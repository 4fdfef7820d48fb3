"""vnqp: learned one-step optimal control (ValueNetQP) on JAX and MuJoCo MJX.

Stages, data flowing one way: robot -> dynamics -> gait -> ocp -> data -> valuenet -> qp -> sim.
"""

import os

__version__ = "0.1.0"

# Work around an XLA CPU deadlock (jaxlib 0.10.2): the vmapped force QP at batch >= 2048
# hangs on its second call, all threads waiting, under the concurrency-optimized scheduler
# (reproduced with experiments/bench_qp.py --batch 4096). Set before JAX creates its CPU
# backend; it only affects CPU compilation. Opt out with VNQP_KEEP_XLA_FLAGS=1.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if not os.environ.get("VNQP_KEEP_XLA_FLAGS") and _FLAG.split("=")[0] not in os.environ.get(
        "XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()
