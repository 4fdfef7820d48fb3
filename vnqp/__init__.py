"""vnqp: learned one-step optimal control (ValueNetQP) on JAX and MuJoCo MJX.

Stages, data flowing one way: robot -> dynamics -> gait -> ocp -> data -> valuenet -> qp -> sim.
"""

import os

__version__ = "0.1.0"

# Work around an XLA CPU deadlock: the vmapped force QP at large batches can hang on its
# second call, all threads waiting, under the concurrency-optimized scheduler (history in
# docs/deviations.md, "XLA CPU flags"). Set before JAX creates its CPU backend; it only
# affects CPU compilation. Opt out with VNQP_KEEP_XLA_FLAGS=1.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if not os.environ.get("VNQP_KEEP_XLA_FLAGS") and _FLAG.split("=")[0] not in os.environ.get(
        "XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()
# Let XLA:CPU compile small while loops (up to 1 MiB of data) into one kernel each instead of
# one thunk per op (default limit 1 kB). The force QP is written for this (vnqp/qp/linalg.py;
# what it gains: docs/deviations.md, "XLA CPU flags"). Skipped when XLA_FLAGS already sets
# backend extra options (they would clash).
_EXTRA = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1048576"
if not os.environ.get("VNQP_KEEP_XLA_FLAGS") and "xla_backend_extra_options" not in \
        os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _EXTRA).strip()


def _quiet_mjx_warp_import() -> None:
    """mujoco-mjx prints ``Failed to import warp: ...`` and ``Failed to import mujoco_warp:
    ...`` on stdout when importing ``mujoco.mjx.warp`` without NVIDIA Warp (an optional GPU
    backend vnqp does not use). An import hook drops exactly those two lines and passes any
    other output of that import through."""
    import contextlib
    import importlib.abc
    import importlib.machinery
    import io
    import sys

    name, noise = "mujoco.mjx.warp", ("Failed to import warp:", "Failed to import mujoco_warp:")
    if name in sys.modules:
        return

    class QuietWarp(importlib.abc.MetaPathFinder):
        def find_spec(self, fullname, path, target=None):
            if fullname != name:
                return None
            sys.meta_path.remove(self)
            spec = importlib.machinery.PathFinder.find_spec(fullname, path)
            if spec is None or spec.loader is None:
                return spec
            exec_module = spec.loader.exec_module

            def quiet_exec(module):
                out = io.StringIO()
                try:
                    with contextlib.redirect_stdout(out):
                        exec_module(module)
                finally:
                    sys.stdout.writelines(line for line in out.getvalue().splitlines(True)
                                          if not line.startswith(noise))

            spec.loader.exec_module = quiet_exec
            return spec

    sys.meta_path.insert(0, QuietWarp())


_quiet_mjx_warp_import()


def __getattr__(name):
    """Lazy top-level exports (``import vnqp`` stays light): ``vnqp.Controller``."""
    if name == "Controller":
        from vnqp.sim.public import Controller

        return Controller
    raise AttributeError(f"module 'vnqp' has no attribute {name!r}")
