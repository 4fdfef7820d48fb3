"""Dataset generation split over several processes, all writing into one directory.

Process ``p`` of ``P`` owns the contiguous shards ``[p·n/P, (p+1)·n/P)`` of the ``n``
shards, hence the long trajectories ``[lo, hi)`` they start from. It solves only those
long problems (``long_<lo>-<hi>.npz``), writes only its shards, and records them in its own
manifest part ``manifest.part<p>-of-<P>.json``, so no two processes ever write the same
file. A part is written like ``manifest.json`` (atomically, after every shard), so a
killed process resumes from it; shards already listed in ``manifest.json`` or in any
part of the same config are reused after their checksums verify, so a rerun with another
process count reuses them too.

When a process completes its part and finds every part complete, it merges them into
``manifest.json``: the shards sorted by index, counts summed, the warm-start probe from
process 0. Merging is idempotent (every merger writes the same file, atomically), so the
last process to finish, or any rerun, can do it. Under ``jax.distributed`` the processes
instead meet at a barrier, process 0 merges, and after a second barrier every process
loads the whole dataset (the directory must be on a filesystem all hosts share).
"""

import json
import os
import time

import numpy as np

from vnqp import distributed
from vnqp.data.dataset import (
    CorruptDatasetError,
    Dataset,
    _concat,
    _load_npz_checked,
    _manifest,
    _save_json,
    _save_npz,
    _summarise,
    load_dataset,
)
from vnqp.data.generate import (
    SAMPLE_FIELDS,
    DataConfig,
    Problem,
    solve_long,
    solve_shard,
    warm_start_probe,
)


def part_shards(num_shards: int, index: int, count: int) -> tuple[int, int]:
    """The shards [a, b) that process ``index`` of ``count`` generates."""
    return index * num_shards // count, (index + 1) * num_shards // count


def part_file(index: int, count: int) -> str:
    return f"manifest.part{index:03d}-of-{count:03d}.json"


def _read(path: str) -> dict | None:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError):
        return None


def _known_shards(out_dir: str, config_hash: str) -> tuple[dict, dict]:
    """(index -> shard entry, from manifest.json and every manifest part of this config;
    manifest.json's warm-start probe or {})."""
    known, warm = {}, {}
    names = ["manifest.json"] + sorted(n for n in os.listdir(out_dir)
                                       if n.startswith("manifest.part"))
    for name in names:
        m = _read(os.path.join(out_dir, name))
        if m is None:
            continue
        if m.get("config_hash") != config_hash:
            if name == "manifest.json":
                raise ValueError(
                    f"{out_dir} holds a dataset of another config (hash "
                    f"{m.get('config_hash')} != {config_hash}); use a new directory")
            continue
        known.update({s["index"]: s for s in m.get("shards", [])})
        if name == "manifest.json":
            warm = m.get("warm_start", {})
    return known, warm


def _expand(rows: dict, lo: int, n: int) -> dict:
    """Long-solution rows [lo, lo + m) into arrays [n, ...]; other rows unconverged."""
    out = {}
    for k, a in rows.items():
        full = np.zeros((n, *a.shape[1:]), a.dtype)
        full[lo:lo + a.shape[0]] = a
        out[k] = full
    return out


def generate_part(data: DataConfig, problem: Problem, out_dir: str, log, index: int,
                  count: int) -> Dataset:
    """Process ``index`` of ``count``'s part of the dataset (module docstring); returns the
    whole dataset once every part is complete, else this part alone (``complete`` False
    in its manifest)."""
    os.makedirs(out_dir, exist_ok=True)
    t_start = time.perf_counter()
    template = _manifest(data, problem)
    n_shards, S, N = template["num_shards"], data.shard_long, data.num_long
    a, b = part_shards(n_shards, index, count)
    lo, hi = a * S, min(b * S, N)
    known, old_warm = _known_shards(out_dir, template["config_hash"])
    ppath = os.path.join(out_dir, part_file(index, count))
    old = _read(ppath) or {}
    if old.get("config_hash") != template["config_hash"]:
        old = {}
    part = {**template, "process": {"index": index, "count": count, "shards": [a, b],
                                    "long_range": [lo, hi]}}
    # Owned shards already on disk (checksums verified) are kept.
    parts, todo = {}, []
    for i in range(a, b):
        if i in known:
            try:
                parts[i] = _load_npz_checked(os.path.join(out_dir, known[i]["file"]),
                                             known[i]["sha256"])
                continue
            except CorruptDatasetError as e:
                log(f"[datagen] {e}; regenerating")
        todo.append(i)
    long = None
    long_name = f"long_{lo:06d}-{hi:06d}.npz"
    if "long" in old:
        part["long"], part["warm_start"] = old["long"], old.get("warm_start", {"n": 0})
    if todo and "long" in old:
        try:
            rows = _load_npz_checked(os.path.join(out_dir, long_name), old["long"]["sha256"])
            long = _expand(rows, lo, N)
            log(f"[datagen] resuming part {index}/{count}: long solutions verified")
        except CorruptDatasetError as e:
            log(f"[datagen] {e}; solving the long problems again")
    if todo and long is None:
        t0 = time.perf_counter()
        rows = solve_long(data, problem, log, lo, hi)
        part["long"] = {"file": long_name, "range": [lo, hi],
                        "failed": int((~rows["converged"]).sum()),
                        "mean_iterations": float(rows["iterations"].mean()),
                        "seconds": time.perf_counter() - t0,
                        "sha256": _save_npz(os.path.join(out_dir, long_name), rows)}
        long = _expand(rows, lo, N)
        part["warm_start"] = warm_start_probe(data, problem, long) if index == 0 else {"n": 0}
        _save_json(ppath, part)
    # Every owned shard was on disk already (e.g. from a run with another process count).
    part.setdefault("long", {"file": None, "range": [lo, hi], "mean_iterations": float("nan")})
    part.setdefault("warm_start", old_warm if index == 0 else {"n": 0})
    for i in range(a, b):
        if i not in todo:
            part["shards"].append(known[i])
            continue
        s_lo, s_hi = i * S, min((i + 1) * S, N)
        samples, counts = solve_shard(data, problem, long, s_lo, s_hi)
        name = f"shard_{i:05d}.npz"
        entry = {"index": i, "file": name, "long": [s_lo, s_hi], **counts,
                 "sha256": _save_npz(os.path.join(out_dir, name),
                                     samples or {k: np.zeros(0) for k in SAMPLE_FIELDS})}
        part["shards"].append(entry)
        parts[i] = samples
        _summarise(part)
        _save_json(ppath, part)
        log(f"[datagen] part {index}/{count} shard {i + 1 - a}/{b - a}: {counts['samples']}/"
            f"{counts['attempted']} converged")
    part["complete"] = True
    part["seconds"] = time.perf_counter() - t_start
    _summarise(part)
    part["counts"]["long"] = hi - lo
    _save_json(ppath, part)
    if distributed.process_info().mode == "distributed":
        distributed.barrier("vnqp.data: parts written")
        if index == 0:
            merge_parts(out_dir, count)
        distributed.barrier("vnqp.data: manifest merged")
        return load_dataset(out_dir)
    merged = merge_parts(out_dir, count)
    if merged is not None:
        log(f"[datagen] all {count} parts complete: merged into manifest.json")
        return load_dataset(out_dir)
    log(f"[datagen] part {index}/{count} complete; manifest.json is merged when every part "
        "is")
    own = [parts[i] for i in sorted(parts) if parts[i]]
    if not own:
        return Dataset(**{k: np.zeros(0) for k in SAMPLE_FIELDS}, manifest=part)
    return _concat(own, part)


def merge_parts(out_dir: str, count: int) -> dict | None:
    """Merge the ``count`` complete parts into ``manifest.json`` (returned); None, writing
    nothing, while a part is missing or incomplete."""
    parts = [_read(os.path.join(out_dir, part_file(i, count))) for i in range(count)]
    if any(p is None or not p.get("complete") for p in parts):
        return None
    if len({p["config_hash"] for p in parts}) != 1:
        raise ValueError(f"{out_dir}: manifest parts of different configs")
    p0 = parts[0]
    shards = sorted((s for p in parts for s in p["shards"]), key=lambda s: s["index"])
    if [s["index"] for s in shards] != list(range(p0["num_shards"])):
        raise ValueError(f"{out_dir}: the parts' shards are not 0..{p0['num_shards'] - 1}")
    longs = [p["long"] for p in parts]
    n = [lg["range"][1] - lg["range"][0] for lg in longs]
    merged = {k: v for k, v in p0.items() if k not in ("process", "long", "shards", "counts")}
    merged["shards"] = shards
    merged["long"] = {
        "failed": sum(s["failed_long"] for s in shards),
        "mean_iterations": float(sum(lg["mean_iterations"] * k for lg, k in zip(longs, n,
                                                                                  strict=True)
                                     if k) / max(1, sum(n))),
        "parts": longs}
    merged["processes"] = [{"index": p["process"]["index"], "devices": p["devices"],
                            "seconds": p["seconds"], "shards": p["process"]["shards"]}
                           for p in parts]
    merged["seconds"] = max(p["seconds"] for p in parts)
    merged["complete"] = True
    _summarise(merged)
    _save_json(os.path.join(out_dir, "manifest.json"), merged)
    return merged
