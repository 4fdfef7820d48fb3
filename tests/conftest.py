"""Shared test setup: JAX's persistent compilation cache and robot constants."""

import os

import jax

_CACHE = os.environ.get("VNQP_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..",
                                                       ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", os.path.abspath(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
