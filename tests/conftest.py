"""Shared test setup: JAX's persistent compilation cache and robot constants."""

import os

# The tests compile far more than they run, so LLVM runs at -O0 (measured: docs/testing.md).
# XLA's graph passes are the same, so results differ from the default level only by
# round-off. VNQP_TEST_XLA_O0=0 tests at the default level.
if os.environ.get("VNQP_TEST_XLA_O0", "1") != "0" and \
        "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402  (after XLA_FLAGS: the backend reads them when it starts)

_CACHE = os.environ.get("VNQP_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..",
                                                       ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", os.path.abspath(_CACHE))
# The apps the tests start as subprocesses read $VNQP_JAX_CACHE (vnqp.apps.cli): the same
# cache, so that they share the suite's compiled programs and a run does not depend on the
# user's ~/.cache/vnqp.
os.environ["VNQP_JAX_CACHE"] = os.path.abspath(_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
