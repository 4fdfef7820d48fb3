"""Dataset generation, the driver: sharded, resumable, for any number of processes.

Work is split into ``n`` shards of ``data.shard_long`` long trajectories. Process ``p`` of
``P`` (a single process is part 0 of 1) owns the contiguous shards ``[p·n/P, (p+1)·n/P)``,
hence the long trajectories ``[lo, hi)`` they start from: it solves only those long
problems (:func:`vnqp.data.solves.solve_long`, saved as ``long_<lo>-<hi>.npz``), writes
only its shards, and records them in its own manifest part ``manifest.part<p>-of-<P>.json``
(rewritten atomically after every shard), so no two processes write the same file and a
killed process resumes from its part. Shards already listed in ``manifest.json`` or in any
part of the same config are reused once their checksums verify (so a rerun with another
process count reuses them too); a directory holding another config's dataset is refused.

When a process completes its part and finds every part complete, it merges them into
``manifest.json`` (:func:`vnqp.data.store.merge_parts`: idempotent, so the last process to
finish, or any rerun, can do it). Under ``jax.distributed`` the processes instead meet at
a barrier, process 0 merges, and after a second barrier every process loads the whole
dataset (the directory must be on a filesystem all hosts share). Without ``out_dir`` (one
process) nothing is written and the dataset stays in memory.

Each shard depends only on the config, not on the order shards run in or on the process
count; the format on disk is :mod:`vnqp.data.store`.

On one machine the same split serves its cores: one XLA:CPU process runs these small,
sequential solves on about one core, so with ``data.workers`` > 1 (auto: the CPU's cores)
:func:`generate` starts ``workers - 1`` processes beside itself, each generating one part
as a separate host would, and loads the merged dataset when all are done.
"""

import dataclasses
import importlib.metadata
import multiprocessing
import os
import time

import jax
import numpy as np

from vnqp import distributed
from vnqp.data import store
from vnqp.data.config import DataConfig, check_speed, config_hash
from vnqp.data.solves import solve_long, solve_shard
from vnqp.data.store import CorruptDatasetError, Dataset
from vnqp.gait.config import GaitConfig
from vnqp.ocp.config import OCPConfig, problem_record


def part_shards(num_shards: int, index: int, count: int) -> tuple[int, int]:
    """The shards [a, b) that process ``index`` of ``count`` generates."""
    return index * num_shards // count, (index + 1) * num_shards // count


def _versions() -> dict:
    out = {}
    for p in ("vnqp", "jax", "jaxlib", "numpy", "mujoco"):
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def new_manifest(data: DataConfig, gait: GaitConfig, ocp: OCPConfig) -> dict:
    """The manifest of a dataset before any shard: format, config and its hash, versions."""
    return {"format": store.FORMAT, "format_version": store.FORMAT_VERSION,
            "config": {"data": dataclasses.asdict(data), "problem": problem_record(gait, ocp)},
            "config_hash": config_hash(data, gait, ocp), "seed": data.seed,
            "versions": _versions(), "devices": [str(d) for d in jax.local_devices()],
            "dtype": "float64" if data.x64 else "float32", "hessian": data.hessian,
            "num_shards": -(-data.num_long // data.shard_long), "shards": [],
            "complete": False}


def generate(data: DataConfig, gait: GaitConfig, ocp: OCPConfig, out_dir: str | None = None,
             log=print, *, process_index: int | None = None,
             process_count: int | None = None) -> Dataset:
    """Generate the dataset of ``(data, gait, ocp)``; with ``out_dir``, write it there shard
    by shard and resume what is there (module docstring).

    ``process_index`` of ``process_count`` (default ``jax.process_index()`` of
    ``jax.process_count()``): this process's part; several processes need ``out_dir``.
    Returns the whole dataset once every part is complete (always, for one process), else
    this process's part (``complete`` False in its manifest).
    """
    data.validate()
    ocp.validate()
    check_speed(data, gait)
    index = jax.process_index() if process_index is None else process_index
    count = jax.process_count() if process_count is None else process_count
    if not 0 <= index < count:
        raise ValueError(f"process_index={index} must be in [0, process_count={count})")
    if count > 1 and out_dir is None:
        raise ValueError("generation over several processes needs out_dir (one directory "
                         "all of them write into)")
    workers = local_workers(data) if count == 1 and out_dir is not None else 1
    if workers > 1:
        return _generate_local(data, gait, ocp, out_dir, log, workers)
    with jax.enable_x64(data.x64):
        return _generate_part(data, gait, ocp, out_dir, log, index, count)


def local_workers(data: DataConfig) -> int:
    """Processes that generate ``data`` on this machine: ``data.workers``, or where that is
    0 (auto) on a CPU backend its cores, at most one per two shards and at most 8; else 1."""
    if data.workers:
        return data.workers
    if jax.default_backend() != "cpu":
        return 1
    shards = -(-data.num_long // data.shard_long)
    return max(1, min(os.cpu_count() or 1, shards // 2, 8))


def _worker(data, gait, ocp, out_dir, index, count, cache):
    """A local worker process (:func:`_generate_local`): part ``index`` of ``count``."""
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", cache[1])
    with jax.enable_x64(data.x64):
        _generate_part(data, gait, ocp, out_dir, lambda m: print(m, flush=True), index, count)


def _generate_local(data, gait, ocp, out_dir, log, workers: int) -> Dataset:
    """Parts 1..workers-1 in processes of their own, part 0 here; then the merged dataset."""
    cache = jax.config.jax_compilation_cache_dir
    cache = (cache, jax.config.jax_persistent_cache_min_compile_time_secs) if cache else None
    ctx = multiprocessing.get_context("spawn")  # a fresh JAX runtime in each
    procs = [ctx.Process(target=_worker, args=(data, gait, ocp, out_dir, i, workers, cache),
                         daemon=True, name=f"vnqp-datagen-part{i}")
             for i in range(1, workers)]
    t0 = time.perf_counter()
    log(f"[datagen] {workers} processes on this machine, one part each")
    for p in procs:
        p.start()
    try:
        with jax.enable_x64(data.x64):
            _generate_part(data, gait, ocp, out_dir, log, 0, workers)
        for p in procs:
            p.join()
    finally:
        for p in procs:  # on an error or an interrupt here (finished shards stay on disk)
            if p.is_alive():
                p.terminate()
    failed = {p.name: p.exitcode for p in procs if p.exitcode != 0}
    if failed:
        raise RuntimeError(f"dataset generation in {out_dir}: worker processes failed "
                           f"(exit codes {failed}); rerun to resume (finished shards are "
                           "kept)")
    merged = store.merge_parts(out_dir, workers)
    if merged is None:
        raise RuntimeError(f"dataset generation in {out_dir}: a part is incomplete after "
                           "every worker finished")
    c = merged["counts"]
    log(f"[datagen] done: {c['samples']} samples from {c['long']} long trajectories, "
        f"{c['failed']} failed ({c['failed_long']} long), {time.perf_counter() - t0:.1f} s "
        f"in {workers} processes")
    return store.load_dataset(out_dir)


def _reuse_long(out_dir: str, entries: list, lo: int, hi: int, log) -> dict | None:
    """Long-solution rows [lo, hi) from the first saved file covering them, else None."""
    for e in entries:
        if not e or not e.get("file") or "sha256" not in e:
            continue
        r0, r1 = e.get("range", [None, None])
        if r0 is None or not r0 <= lo <= hi <= r1:
            continue
        try:
            rows = store.read_npz(os.path.join(out_dir, e["file"]), e["sha256"])
        except CorruptDatasetError as err:
            log(f"[datagen] {err}; solving the long problems again")
            continue
        return {k: a[lo - r0:hi - r0] for k, a in rows.items()}
    return None


def _expand(rows: dict, lo: int, n: int) -> dict:
    """Long-solution rows [lo, lo + m) into arrays [n, ...]; other rows unconverged."""
    out = {}
    for k, a in rows.items():
        full = np.zeros((n, *a.shape[1:]), a.dtype)
        full[lo:lo + a.shape[0]] = a
        out[k] = full
    return out


def _generate_part(data: DataConfig, gait: GaitConfig, ocp: OCPConfig, out_dir, log,
                   index: int, count: int) -> Dataset:
    t_start = time.perf_counter()
    template = new_manifest(data, gait, ocp)
    n_shards, S, N = template["num_shards"], data.shard_long, data.num_long
    a, b = part_shards(n_shards, index, count)
    lo, hi = a * S, min(b * S, N)
    who = "" if count == 1 else f" part {index}/{count}"
    disk = out_dir is not None
    known, old_warm, old, ppath = {}, {}, {}, None
    if disk:
        os.makedirs(out_dir, exist_ok=True)
        known, old_warm = store.known_shards(out_dir, template["config_hash"])
        ppath = os.path.join(out_dir, store.part_file(index, count))
        old = store.read_json(ppath) or {}

    def save_part():
        if disk:
            store.write_json(ppath, part)

    part = {**template, "process": {"index": index, "count": count, "shards": [a, b],
                                    "long_range": [lo, hi]}}
    # Owned shards already on disk (checksums verified) are kept.
    parts, todo = {}, []
    for i in range(a, b):
        if i in known:
            try:
                parts[i] = store.read_npz(os.path.join(out_dir, known[i]["file"]),
                                          known[i]["sha256"])
                continue
            except CorruptDatasetError as e:
                log(f"[datagen] {e}; regenerating")
        todo.append(i)
    if parts:
        log(f"[datagen] resuming{who}: {len(parts)}/{b - a} shards verified on disk")
    # Stage 1: the long problems (or their saved solutions), only if a shard needs them.
    if "long" in old:
        part["long"], part["warm_start"] = old["long"], old.get("warm_start", {"n": 0})
    long = None
    if todo:
        rows = _reuse_long(out_dir, [old.get("long")], lo, hi, log) if disk else None
        if rows is not None:
            long = _expand(rows, lo, N)
            log(f"[datagen] resuming{who}: long solutions verified")
    if todo and long is None:
        t0 = time.perf_counter()
        rows = solve_long(data, gait, ocp, log, lo, hi)
        part["long"] = {"file": None, "range": [lo, hi],
                        "failed": int((~rows["converged"]).sum()),
                        "mean_iterations": float(rows["iterations"].mean()),
                        "seconds": time.perf_counter() - t0}
        if disk:
            name = store.long_file(lo, hi)
            part["long"].update(file=name,
                                sha256=store.write_npz(os.path.join(out_dir, name),
                                                       {k: v for k, v in rows.items()
                                                        if k != "K"}))  # gains: memory only
        long = _expand(rows, lo, N)
        save_part()
    # Every owned shard was on disk already (e.g. from a run with another process count).
    part.setdefault("long", {"file": None, "range": [lo, hi], "mean_iterations": float("nan")})
    part.setdefault("warm_start", old_warm if b == n_shards else {"n": 0})
    # Stage 2: the shards of short problems.
    t_shards, new_samples, new_shards = time.perf_counter(), 0, 0
    for i in range(a, b):
        if i not in todo:
            part["shards"].append(known[i])
            continue
        s_lo, s_hi = i * S, min((i + 1) * S, N)
        t_shard = time.perf_counter()
        # The last shard also measures the warm start against cold starts (the warm-start
        # probe; in the last part, which has no fewer shards than the others).
        probe = data.cold_start_probe if i == n_shards - 1 else 0
        samples, counts = solve_shard(data, gait, ocp, long, s_lo, s_hi, log=log,
                                      cold_probe=probe)
        if probe:
            part["warm_start"] = counts.pop("warm_start")
            log(f"[datagen] warm start: {part['warm_start']}")
        entry = {"index": i, "file": store.shard_file(i), "long": [s_lo, s_hi], **counts,
                 "seconds": time.perf_counter() - t_shard}
        if disk:
            entry["sha256"] = store.write_shard(os.path.join(out_dir, entry["file"]), samples)
        part["shards"].append(entry)
        parts[i] = samples
        new_samples += counts["samples"]
        new_shards += 1
        store.summarise(part)
        save_part()
        elapsed = time.perf_counter() - t_shards
        rate = new_samples / elapsed if elapsed > 0 else float("nan")
        eta = elapsed / new_shards * (len(todo) - new_shards)
        log(f"[datagen]{who} shard {i + 1 - a}/{b - a}: {counts['samples']}/"
            f"{counts['attempted']} converged "
            f"({counts['samples'] / max(1, counts['attempted']):.1%}), "
            f"{rate:.1f} samples/s, ETA {eta:.0f} s")
    part["complete"] = True
    part["seconds"] = time.perf_counter() - t_start
    store.summarise(part)
    part["counts"]["long"] = hi - lo
    save_part()
    # Merge the parts into the dataset's manifest.
    if not disk:
        merged = store.merge_manifests([part])
    elif distributed.process_info().mode == "distributed":
        distributed.barrier("vnqp.data: parts written")
        if index == 0:
            store.merge_parts(out_dir, count)
        distributed.barrier("vnqp.data: manifest merged")
        return store.load_dataset(out_dir)
    else:
        merged = store.merge_parts(out_dir, count)
    if merged is None:
        log(f"[datagen]{who} complete; manifest.json is merged when every part is")
        own = [parts[i] for i in sorted(parts) if parts[i]]
        return store.concat(own, part) if own else store.empty_dataset(part)
    c = merged["counts"]
    if count > 1:
        log(f"[datagen] all {count} parts complete: merged into manifest.json")
    log(f"[datagen] done: {c['samples']} samples from {c['long']} long trajectories, "
        f"{c['failed']} failed ({c['failed_long']} long), {merged['seconds']:.1f} s")
    if sorted(parts) == list(range(n_shards)):  # every shard in memory: no need to reload
        return store.concat([parts[i] for i in range(n_shards)], merged)
    return store.load_dataset(out_dir)
