"""Helpers for the benchmark scripts in experiments/: environment record, timing, JSON, and a
census of what a compiled program launches."""

import datetime
import importlib.metadata
import json
import os
import platform
import re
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


_TRIVIAL = ("parameter(", "get-tuple-element(", "tuple(", "constant(", "bitcast(",
            "after-all(", "opt-barrier(", "copy-start(", "copy-done(")


def _computations(hlo: str) -> dict:
    """{name: [instruction lines]} of an HLO module's text (fused computations included)."""
    comps, name, body = {}, None, []
    for line in hlo.splitlines():
        m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{\s*$", line)
        if m and not line.startswith(" "):
            name, body = m.group(1), []
            if line.startswith("ENTRY"):
                comps["__entry__"] = name
            continue
        if line.startswith("}") and name is not None:
            comps[name] = body
            name = None
        elif name is not None and " = " in line:
            body.append(line.strip())
    return comps


def loop_census(hlo: str, root: str | None = None) -> dict:
    """What one run of a computation launches: ``kernels`` (instructions that run as a
    kernel, thunk or library call), and for each while loop inside it its trip count (None
    when data-dependent: one host round trip per iteration on a GPU) and its body's census;
    conditionals count their largest branch. ``root`` defaults to the entry computation."""
    comps = _computations(hlo)

    def walk(name, depth=0):
        kernels, loops = 0, []
        for ln in comps.get(name, []):
            rhs = ln.split(" = ", 1)[1]
            if " while(" in " " + rhs:
                body = re.search(r"body=%?([\w.\-]+)", rhs).group(1)
                cond = re.search(r"condition=%?([\w.\-]+)", rhs).group(1)
                trip = re.search(r'"known_trip_count":\{"n":"(\d+)"', rhs)
                loops.append({"trip": int(trip.group(1)) if trip else None,
                              "body": walk(body, depth + 1),
                              "condition": walk(cond, depth + 1)["kernels"]})
            elif " conditional(" in " " + rhs:
                names = re.search(r"branch_computations=\{([^}]*)\}", rhs)
                if names:
                    branches = [walk(b.strip().lstrip("%"), depth + 1)
                                for b in names.group(1).split(",")]
                else:
                    branches = [walk(re.search(r"true_computation=%?([\w.\-]+)", rhs).group(1)),
                                walk(re.search(r"false_computation=%?([\w.\-]+)", rhs).group(1))]
                kernels += 1 + max(b["total"] for b in branches)
            elif " call(" in " " + rhs:
                c = walk(re.search(r"to_apply=%?([\w.\-]+)", rhs).group(1), depth + 1)
                kernels += c["kernels"]
                loops += c["loops"]
            elif not any(t in rhs for t in _TRIVIAL):
                kernels += 1
        total = kernels + sum((lp["trip"] or 1) * (lp["body"]["total"] + lp["condition"])
                              for lp in loops)
        return {"kernels": kernels, "loops": loops, "total": total,
                "dynamic_loops": sum(lp["trip"] is None for lp in loops)
                + sum(lp["body"]["dynamic_loops"] for lp in loops)}

    return walk(root or comps["__entry__"])


def loops_with_trip(census: dict, trip: int) -> list[dict]:
    """The censuses of the bodies of every loop inside ``census`` that runs ``trip`` times."""
    out = []
    for lp in census["loops"]:
        if lp["trip"] == trip:
            out.append(lp["body"])
        out += loops_with_trip(lp["body"], trip)
    return out


def pallas_kernel_sizes(closed_jaxpr) -> list[dict]:
    """Per Pallas kernel of a traced program (``jax.make_jaxpr(f)(...)``): the operations its
    body is written with, loop bodies counted once (what its compiler must compile; the
    fused BoxDDP kernels' size) and its grid."""
    out = []

    def count(jaxpr) -> int:
        n = 0
        for e in jaxpr.eqns:
            subs = [v for v in e.params.values() if hasattr(v, "eqns") or hasattr(v, "jaxpr")]
            if subs:
                for v in subs:
                    n += count(v.jaxpr if hasattr(v, "jaxpr") else v)
            else:
                n += 1
        return n

    def walk(jaxpr):
        for e in jaxpr.eqns:
            if e.primitive.name == "pallas_call":
                grid = getattr(e.params.get("grid_mapping"), "grid", None)
                name = e.params.get("name") or getattr(e.params.get("name_and_src_info"),
                                                        "name", "")
                out.append({"name": name, "operations": count(e.params["jaxpr"]),
                            "grid": list(grid) if grid is not None else None})
                continue
            for v in e.params.values():
                if hasattr(v, "eqns"):
                    walk(v)
                elif hasattr(v, "jaxpr") and hasattr(v.jaxpr, "eqns"):
                    walk(v.jaxpr)
                elif isinstance(v, (tuple, list)):
                    for w in v:
                        if hasattr(w, "jaxpr") and hasattr(w.jaxpr, "eqns"):
                            walk(w.jaxpr)

    walk(closed_jaxpr.jaxpr)
    return out
