"""The dataset in memory and on disk, and the resumable generation driver.

On disk a dataset is a directory::

    manifest.json         config, its hash, package versions, seed, counts, shard checksums
    long.npz              the long solutions (warm starts), with its checksum in the manifest
    shard_00000.npz ...   samples of shard i (long trajectories [i·S, (i+1)·S))

NumPy ``.npz`` is readable anywhere without vnqp (``np.load``), needs no extra dependency,
and a shard is small enough to load whole; every file's SHA-256 is in the manifest, so a
corrupt or truncated file is detected before it is used. Files are written to a temporary
name and renamed, so a kill leaves either the old or the new file, never half of one.
"""

import dataclasses
import hashlib
import importlib.metadata
import json
import os
import tempfile
import time
from dataclasses import dataclass, field

import jax
import numpy as np

from vnqp.data.generate import (
    SAMPLE_FIELDS,
    DataConfig,
    Problem,
    check_speed,
    config_hash,
    solve_long,
    solve_shard,
    warm_start_probe,
)

FORMAT = "vnqp-dataset"
FORMAT_VERSION = 1


class CorruptDatasetError(ValueError):
    """A file of a dataset is missing, truncated or does not match its checksum."""


def manifest_hash(manifest: dict, samples: int | None = None) -> str:
    """:attr:`Dataset.manifest_hash` from a manifest alone (``samples``: default its
    ``counts``), e.g. to find the dataset a ValueNet checkpoint was trained on."""
    m = manifest
    if not m.get("config_hash"):
        return ""
    if samples is None:
        samples = m.get("counts", {}).get("samples", 0)
    blob = json.dumps({"config_hash": m.get("config_hash", ""),
                       "shards": [s.get("sha256", "") for s in m.get("shards", [])],
                       "samples": samples}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass
class Dataset:
    """Samples as arrays (N samples): features [N, F], g [N, 6], Vvv [N, 6, 6], x0 [N, 12],
    foot_pos [N, 4, 3], contact [N, 4] bool, v_cmd [N, 2], traj_id [N], knot [N],
    iterations [N], cost [N]; ``manifest``: config, counts and checksums."""

    features: np.ndarray
    g: np.ndarray
    Vvv: np.ndarray
    x0: np.ndarray
    foot_pos: np.ndarray
    contact: np.ndarray
    v_cmd: np.ndarray
    traj_id: np.ndarray
    knot: np.ndarray
    iterations: np.ndarray
    cost: np.ndarray
    manifest: dict = field(default_factory=dict)
    # Optional per-sample arrays beyond SAMPLE_FIELDS (data.store_expansion: Vx1, Vxx1, x1).
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.features.shape[0])

    @property
    def manifest_hash(self) -> str:
        """Identifies the data (config hash and shard checksums) for checkpoints; "" for a
        dataset without a manifest (consumers then hash the arrays themselves)."""
        return manifest_hash(self.manifest, len(self))

    def arrays(self) -> dict:
        return {**{k: getattr(self, k) for k in SAMPLE_FIELDS}, **self.extra}


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _atomic_write(path: str, write) -> None:
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp_", suffix=os.path.basename(path))
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _save_npz(path: str, arrays: dict) -> str:
    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)

    _atomic_write(path, write)
    return _sha256(path)


def _save_json(path: str, obj: dict) -> None:
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2)

    _atomic_write(path, write)


def _load_npz_checked(path: str, sha256: str | None) -> dict:
    if not os.path.exists(path):
        raise CorruptDatasetError(f"{path}: missing")
    if sha256 is not None and _sha256(path) != sha256:
        raise CorruptDatasetError(f"{path}: checksum mismatch (corrupt or truncated)")
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # a truncated zip that still matched nothing
        raise CorruptDatasetError(f"{path}: unreadable ({e})") from e


def _versions() -> dict:
    out = {}
    for p in ("vnqp", "jax", "jaxlib", "numpy", "mujoco"):
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def _manifest(data: DataConfig, problem: Problem) -> dict:
    return {"format": FORMAT, "format_version": FORMAT_VERSION,
            "config": {"data": dataclasses.asdict(data), "problem": dataclasses.asdict(problem)},
            "config_hash": config_hash(data, problem), "seed": data.seed,
            "versions": _versions(), "devices": [str(d) for d in jax.local_devices()],
            "dtype": "float64" if data.x64 else "float32", "hessian": data.hessian,
            "num_shards": -(-data.num_long // data.shard_long), "shards": [],
            "complete": False}


def _concat(parts: list[dict], manifest: dict) -> Dataset:
    parts = [p for p in parts if p and np.asarray(p["features"]).shape[0]]
    if not parts:
        raise ValueError("the dataset has no samples (every solve failed?)")
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in SAMPLE_FIELDS}
    extra = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]
             if k not in SAMPLE_FIELDS and all(k in p for p in parts)}
    return Dataset(**arrays, manifest=manifest, extra=extra)


def _summarise(manifest: dict) -> None:
    shards = manifest["shards"]
    attempted = sum(s["attempted"] for s in shards)
    samples = sum(s["samples"] for s in shards)
    manifest["counts"] = {
        "long": manifest["config"]["data"]["num_long"], "attempted": attempted,
        "samples": samples, "failed": attempted - samples,
        "failed_long": manifest.get("long", {}).get("failed", 0),
        "convergence_rate": samples / attempted if attempted else 0.0}


def generate(data: DataConfig, problem: Problem, out_dir: str | None = None,
             log=print, *, process_index: int | None = None,
             process_count: int | None = None) -> Dataset:
    """Generate the dataset; with ``out_dir``, write it there shard by shard and resume.

    An existing ``out_dir`` made with the same config continues: finished shards whose
    checksums verify are kept, missing or corrupt ones are (re)generated. A directory made
    with another config is refused. Returns the whole dataset in memory.

    Several processes (``process_count`` > 1; default ``jax.process_count()``): each
    generates its own range of shards into ``out_dir`` with its own manifest part, merged
    into ``manifest.json`` once all are complete (:mod:`vnqp.data.parts`); a process
    returns the whole dataset once it is merged, else its own part.
    """
    data.validate()
    check_speed(data, problem)
    index = jax.process_index() if process_index is None else process_index
    count = jax.process_count() if process_count is None else process_count
    if not 0 <= index < count:
        raise ValueError(f"process_index={index} must be in [0, process_count={count})")
    if count > 1 and out_dir is None:
        raise ValueError("generation over several processes needs out_dir (one directory "
                         "all of them write into)")
    with jax.enable_x64(data.x64):
        if count > 1:
            from vnqp.data.parts import generate_part

            return generate_part(data, problem, out_dir, log, index, count)
        return _generate(data, problem, out_dir, log)


def _generate(data: DataConfig, problem: Problem, out_dir, log) -> Dataset:
    manifest = _manifest(data, problem)
    old = None
    if out_dir is not None:
        os.makedirs(out_dir, exist_ok=True)
        mpath = os.path.join(out_dir, "manifest.json")
        if os.path.exists(mpath):
            with open(mpath) as f:
                old = json.load(f)
            if old.get("config_hash") != manifest["config_hash"]:
                raise ValueError(
                    f"{out_dir} holds a dataset of another config (hash "
                    f"{old.get('config_hash')} != {manifest['config_hash']}); use a new "
                    "directory")
    t_start = time.perf_counter()
    # Stage 1: long problems (or their saved solutions).
    long = None
    if old is not None and "sha256" in old.get("long", {}):  # (merged parts: per part)
        try:
            long = _load_npz_checked(os.path.join(out_dir, "long.npz"), old["long"]["sha256"])
            manifest["long"] = old["long"]
            manifest["warm_start"] = old.get("warm_start", {})
            log("[datagen] resuming: long solutions verified")
        except CorruptDatasetError as e:
            log(f"[datagen] {e}; solving the long problems again")
    if long is None:
        t0 = time.perf_counter()
        long = solve_long(data, problem, log)
        manifest["long"] = {"failed": int((~long["converged"]).sum()),
                            "mean_iterations": float(long["iterations"].mean()),
                            "seconds": time.perf_counter() - t0}
        if out_dir is not None:
            manifest["long"]["sha256"] = _save_npz(os.path.join(out_dir, "long.npz"), long)
        manifest["warm_start"] = warm_start_probe(data, problem, long)
        if out_dir is not None:
            _save_json(os.path.join(out_dir, "manifest.json"), manifest)
        log(f"[datagen] warm start: {manifest['warm_start']}")
    # Stage 2: shards of short problems.
    done = {s["index"]: s for s in (old or {}).get("shards", [])}
    n_shards = manifest["num_shards"]
    parts, t_shards, new_samples = [], time.perf_counter(), 0
    for i in range(n_shards):
        lo, hi = i * data.shard_long, min((i + 1) * data.shard_long, data.num_long)
        name = f"shard_{i:05d}.npz"
        if i in done and out_dir is not None:
            try:
                parts.append(_load_npz_checked(os.path.join(out_dir, name), done[i]["sha256"]))
                manifest["shards"].append(done[i])
                continue
            except CorruptDatasetError as e:
                log(f"[datagen] {e}; regenerating")
        samples, counts = solve_shard(data, problem, long, lo, hi)
        entry = {"index": i, "file": name, "long": [lo, hi], **counts}
        if out_dir is not None:
            entry["sha256"] = _save_npz(os.path.join(out_dir, name),
                                        samples or {k: np.zeros(0) for k in SAMPLE_FIELDS})
        manifest["shards"].append(entry)
        parts.append(samples)
        new_samples += counts["samples"]
        if out_dir is not None:
            _summarise(manifest)
            _save_json(os.path.join(out_dir, "manifest.json"), manifest)
        elapsed = time.perf_counter() - t_shards
        todo = n_shards - i - 1
        rate = new_samples / elapsed if elapsed > 0 else float("nan")
        eta = elapsed / max(1, sum(1 for s in manifest["shards"] if s["index"] not in done)) * todo
        log(f"[datagen] shard {i + 1}/{n_shards}: {counts['samples']}/{counts['attempted']} "
            f"converged ({counts['samples'] / max(1, counts['attempted']):.1%}), "
            f"{rate:.1f} samples/s, ETA {eta:.0f} s")
    manifest["complete"] = True
    manifest["seconds"] = time.perf_counter() - t_start
    _summarise(manifest)
    if out_dir is not None:
        _save_json(os.path.join(out_dir, "manifest.json"), manifest)
    c = manifest["counts"]
    log(f"[datagen] done: {c['samples']} samples from {c['long']} long trajectories, "
        f"{c['failed']} failed ({c['failed_long']} long), {manifest['seconds']:.1f} s")
    return _concat(parts, manifest)


def save_dataset(dataset: Dataset, path: str, shard_size: int = 100_000) -> None:
    """Write an in-memory dataset to ``path`` in the on-disk format (shards of samples)."""
    os.makedirs(path, exist_ok=True)
    manifest = dict(dataset.manifest)
    manifest.setdefault("format", FORMAT)
    manifest["format_version"] = FORMAT_VERSION
    if "long" in manifest:  # long.npz is not written here
        manifest["long"] = {k: v for k, v in manifest["long"].items() if k != "sha256"}
    shards = []
    arrays = dataset.arrays()
    n = len(dataset)
    for i, a in enumerate(range(0, max(n, 1), shard_size)):
        name = f"shard_{i:05d}.npz"
        part = {k: v[a:a + shard_size] for k, v in arrays.items()}
        sha = _save_npz(os.path.join(path, name), part)
        m = int(part["features"].shape[0])
        shards.append({"index": i, "file": name, "samples": m, "attempted": m, "sha256": sha})
    old_counts = manifest.get("counts")
    manifest["shards"] = shards
    manifest["num_shards"] = len(shards)
    manifest["complete"] = True
    if old_counts:
        manifest["counts"] = old_counts
    _save_json(os.path.join(path, "manifest.json"), manifest)


def load_dataset(path: str) -> Dataset:
    """Read a dataset directory, verifying every shard's checksum (CorruptDatasetError)."""
    mpath = os.path.join(path, "manifest.json")
    if not os.path.exists(mpath):
        raise CorruptDatasetError(f"{path}: no manifest.json (not a vnqp dataset?)")
    with open(mpath) as f:
        try:
            manifest = json.load(f)
        except json.JSONDecodeError as e:
            raise CorruptDatasetError(f"{mpath}: unreadable ({e})") from e
    if manifest.get("format") != FORMAT:
        raise CorruptDatasetError(f"{mpath}: not a {FORMAT} manifest")
    if not manifest.get("complete"):
        raise CorruptDatasetError(f"{path}: generation did not finish; rerun it to resume")
    parts = [_load_npz_checked(os.path.join(path, s["file"]), s["sha256"])
             for s in manifest["shards"]]
    for s, p in zip(manifest["shards"], parts, strict=True):
        if p and int(p["features"].shape[0]) != s["samples"]:
            raise CorruptDatasetError(f"{s['file']}: {p['features'].shape[0]} samples, "
                                      f"manifest says {s['samples']}")
    parts = [p for p in parts if p and p["features"].shape[0]]
    return _concat(parts, manifest)
