"""Helpers for the benchmark scripts in experiments/: environment record, timing, JSON."""

import datetime
import importlib.metadata
import json
import os
import platform
import time

import jax

PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax", "jaxopt",
            "orbax-checkpoint", "numpy", "osqp", "proxsuite", "crocoddyl")


def environment() -> dict:
    """Device, versions, date and host facts for a benchmark record."""
    versions = {}
    for p in PACKAGES:
        try:
            versions[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            pass
    dev = jax.devices()[0]
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        "device_count": jax.device_count(),
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
        "cpu": cpu_description(),
        "python": platform.python_version(),
        "x64": bool(jax.config.jax_enable_x64),
        "versions": versions,
    }


def cpu_description() -> str:
    """The host CPU as /proc/cpuinfo names it (model, family/model numbers, widest vector
    extension): CPU timings of the same code differ by host (docs/results.md)."""
    try:
        with open("/proc/cpuinfo") as f:
            info = dict(line.split(":", 1) for line in f.read().split("\n\n")[0].splitlines()
                        if ":" in line)
    except OSError:
        return platform.processor() or platform.machine()
    info = {k.strip(): v.strip() for k, v in info.items()}
    flags = info.get("flags", "").split()
    vec = next((v for v in ("avx512f", "avx2", "avx", "sse4_2") if v in flags), "?")
    return (f"{info.get('model name', '?')} (family {info.get('cpu family', '?')} model "
            f"{info.get('model', '?')}, {vec})")


def time_call(fn, *args, repeats: int = 3, min_time: float = 0.0):
    """Median wall time [s] of ``fn(*args)`` (blocked until ready), after one warm-up call.

    Returns (median_seconds, last_output). Repeats at least ``repeats`` times and until
    ``min_time`` seconds are spent.
    """
    out = jax.block_until_ready(fn(*args))
    times = []
    start = time.perf_counter()
    while len(times) < repeats or time.perf_counter() - start < min_time:
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2], out


def write_json(path: str, record: dict) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(record, f, indent=2, default=float)
    print(f"wrote {path}")
