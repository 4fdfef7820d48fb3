"""Several processes (hosts): when to call ``jax.distributed.initialize``, and which part
of the work is this process's.

:func:`initialize_from_env` (called first thing by the ``vnqp*`` entry points) reads the
environment; the first rule that matches wins:

1. ``VNQP_DISTRIBUTED=0``: one process, nothing initialised.
2. ``VNQP_COORDINATOR=host:port`` with ``VNQP_NUM_PROCESSES=N`` and ``VNQP_PROCESS_ID=i``:
   ``jax.distributed.initialize(host:port, N, i)``; start the same command on every host
   (any launcher: ssh, pdsh, mpirun, a container scheduler). Process 0 hosts the
   coordinator at that address.
3. A SLURM job step of several tasks (``srun``; ``SLURM_STEP_NODELIST`` set and
   ``SLURM_STEP_NUM_TASKS`` > 1): ``jax.distributed.initialize()``, which reads SLURM's
   variables (coordinator: the step's first node).
4. ``VNQP_NUM_PROCESSES=N`` and ``VNQP_PROCESS_ID=i`` without a coordinator: independent
   processes (e.g. a SLURM job array), no collective communication. Only dataset
   generation divides its work this way (each process writes its own shards; the last
   one to finish merges the manifest); jobs that train refuse to start.

After 2 or 3, ``jax.devices()`` lists every process's devices: dataset generation splits
its shards by ``jax.process_index()`` and training is data parallel over all devices.
"""

import os
from dataclasses import dataclass

import jax


@dataclass(frozen=True)
class ProcessInfo:
    """This process's place: ``index`` of ``count``; ``mode``: ``"single"``,
    ``"distributed"`` (jax.distributed initialised: collectives across processes) or
    ``"independent"`` (no communication; only datagen splits its work)."""

    index: int = 0
    count: int = 1
    mode: str = "single"


_INFO = ProcessInfo()


def _int_env(env, name: str) -> int:
    try:
        return int(env[name])
    except ValueError:
        raise ValueError(f"{name}={env[name]!r} is not an integer") from None


def settings_from_env(env=None) -> tuple[str, dict]:
    """What :func:`initialize_from_env` would do: ``(mode, jax.distributed.initialize
    kwargs)``; mode is one of ``single``, ``explicit``, ``slurm``, ``independent``."""
    env = os.environ if env is None else env
    if env.get("VNQP_DISTRIBUTED", "1") == "0":
        return "single", {}
    has_n, has_i = "VNQP_NUM_PROCESSES" in env, "VNQP_PROCESS_ID" in env
    if "VNQP_COORDINATOR" in env or has_n or has_i:
        if not (has_n and has_i):
            raise ValueError("set VNQP_NUM_PROCESSES and VNQP_PROCESS_ID together (and "
                             "VNQP_COORDINATOR=host:port for a jax.distributed run)")
        n, i = _int_env(env, "VNQP_NUM_PROCESSES"), _int_env(env, "VNQP_PROCESS_ID")
        if not 0 <= i < n:
            raise ValueError(f"VNQP_PROCESS_ID={i} must be in [0, VNQP_NUM_PROCESSES={n})")
        if "VNQP_COORDINATOR" in env:
            return "explicit", {"coordinator_address": env["VNQP_COORDINATOR"],
                                "num_processes": n, "process_id": i}
        return "independent", {"num_processes": n, "process_id": i}
    if "SLURM_STEP_NODELIST" in env and int(env.get("SLURM_STEP_NUM_TASKS", "1")) > 1:
        return "slurm", {}
    return "single", {}


def initialize_from_env(env=None) -> ProcessInfo:
    """Initialise ``jax.distributed`` if the environment says so (module docstring); call
    before any JAX computation. Idempotent (a reused worker process calls it again)."""
    global _INFO
    mode, kwargs = settings_from_env(env)
    if mode in ("explicit", "slurm"):
        if not jax.distributed.is_initialized():
            jax.distributed.initialize(**kwargs)
        _INFO = ProcessInfo(jax.process_index(), jax.process_count(), "distributed")
    elif mode == "independent":
        _INFO = ProcessInfo(kwargs["process_id"], kwargs["num_processes"], "independent")
    else:
        _INFO = ProcessInfo()
    return _INFO


def process_info() -> ProcessInfo:
    """This process's place, as set by :func:`initialize_from_env` (else one process)."""
    if _INFO.mode == "single" and jax.distributed.is_initialized():
        return ProcessInfo(jax.process_index(), jax.process_count(), "distributed")
    return _INFO


def barrier(name: str) -> None:
    """Wait for every process (a no-op unless jax.distributed is initialised)."""
    if jax.distributed.is_initialized() and jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)
