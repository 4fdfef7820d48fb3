"""The dataset in memory and its on-disk format (NumPy only; no JAX, no solves).

On disk a dataset is a directory::

    manifest.json                 config, its hash, package versions, seed, counts, shard
                                  checksums; written when every part is complete
    manifest.part<p>-of-<P>.json  process p's part of a generation over P processes (one
                                  process: part 0 of 1), rewritten after every shard: the
                                  resume state
    long_<lo>-<hi>.npz            the long solutions [lo, hi) (warm starts) of a part
    shard_00000.npz ...           samples of shard i (long trajectories [i·S, (i+1)·S))

NumPy ``.npz`` is readable anywhere without vnqp (``np.load``), needs no extra dependency,
and a shard is small enough to load whole; every file's SHA-256 is in a manifest, so a
corrupt or truncated file is detected before it is used. Files are written to a temporary
name and renamed, so a kill leaves either the old or the new file, never half of one.

The generation driver is :mod:`vnqp.data.generate`; this module only reads and writes.
"""

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

FORMAT = "vnqp-dataset"
# 2: config.data records every DataConfig field, config.problem its robot, and the long
# solutions are listed per part. UPGRADE_SCRIPT re-saves a version-1 directory or manifest.
FORMAT_VERSION = 2
UPGRADE_SCRIPT = "experiments/upgrade_datasets.py"
SAMPLE_FIELDS = ("features", "g", "Vvv", "x0", "foot_pos", "contact", "v_cmd", "traj_id",
                 "knot", "iterations", "cost")
# Stored with data.store_expansion: the value expansion at knot 1 and its point x̂_1.
EXPANSION_FIELDS = ("Vx1", "Vxx1", "x1")
MANIFEST = "manifest.json"


class CorruptDatasetError(ValueError):
    """A file of a dataset is missing, truncated or does not match its checksum."""


def check_version(manifest: dict, path: str) -> None:
    """ValueError naming ``path`` and the upgrade script unless ``manifest`` (a manifest or a
    part's) is of :data:`FORMAT_VERSION`."""
    if manifest.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {manifest.get('format_version')!r}, expected "
                         f"{FORMAT_VERSION}; upgrade the directory with python "
                         f"{UPGRADE_SCRIPT} DIR")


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


def empty_dataset(manifest: dict) -> Dataset:
    return Dataset(**{k: np.zeros(0) for k in SAMPLE_FIELDS}, manifest=manifest)


def concat(parts: list[dict], manifest: dict) -> Dataset:
    """One :class:`Dataset` from shards' sample dicts (empty ones skipped)."""
    parts = [p for p in parts if p and np.asarray(p["features"]).shape[0]]
    if not parts:
        raise ValueError("the dataset has no samples (every solve failed?)")
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in SAMPLE_FIELDS}
    extra = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]
             if k not in SAMPLE_FIELDS and all(k in p for p in parts)}
    return Dataset(**arrays, manifest=manifest, extra=extra)


# --- files --------------------------------------------------------------------------------


def sha256(path: str) -> str:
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


def write_npz(path: str, arrays: dict) -> str:
    """Write ``arrays`` atomically; returns the file's SHA-256."""
    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)

    _atomic_write(path, write)
    return sha256(path)


def write_shard(path: str, samples: dict) -> str:
    """A shard's samples (an empty shard: zero-length arrays); returns its SHA-256."""
    return write_npz(path, samples or {k: np.zeros(0) for k in SAMPLE_FIELDS})


def write_json(path: str, obj: dict) -> None:
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2)

    _atomic_write(path, write)


def read_json(path: str) -> dict | None:
    """A JSON file, or None when missing or unreadable."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError):
        return None


def read_npz(path: str, sha: str | None) -> dict:
    """Arrays of an ``.npz`` after checking its SHA-256 (CorruptDatasetError)."""
    if not os.path.exists(path):
        raise CorruptDatasetError(f"{path}: missing")
    if sha is not None and sha256(path) != sha:
        raise CorruptDatasetError(f"{path}: checksum mismatch (corrupt or truncated)")
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # a truncated zip that still matched nothing
        raise CorruptDatasetError(f"{path}: unreadable ({e})") from e


def shard_file(index: int) -> str:
    return f"shard_{index:05d}.npz"


def long_file(lo: int, hi: int) -> str:
    return f"long_{lo:06d}-{hi:06d}.npz"


def part_file(index: int, count: int) -> str:
    return f"manifest.part{index:03d}-of-{count:03d}.json"


def part_files(out_dir: str) -> list[str]:
    return sorted(n for n in os.listdir(out_dir) if n.startswith("manifest.part"))


# --- manifests ----------------------------------------------------------------------------


def summarise(manifest: dict) -> None:
    """Fill ``manifest["counts"]`` from its shards (in place), and
    ``manifest["solve_seconds"]``: the seconds spent solving the long problems and every
    shard, each counted once however many runs resumed the dataset (shards written before
    shards recorded their seconds count 0; with several processes, a sum over them)."""
    shards = manifest["shards"]
    attempted = sum(s["attempted"] for s in shards)
    samples = sum(s["samples"] for s in shards)
    manifest["counts"] = {
        "long": manifest["config"]["data"]["num_long"], "attempted": attempted,
        "samples": samples, "failed": attempted - samples,
        "failed_long": manifest.get("long", {}).get("failed", 0),
        "convergence_rate": samples / attempted if attempted else 0.0}
    manifest["solve_seconds"] = float(manifest.get("long", {}).get("seconds", 0.0)
                                      + sum(s.get("seconds", 0.0) for s in shards))


def known_shards(out_dir: str, config_hash: str) -> tuple[dict, dict]:
    """What ``out_dir`` already holds of the dataset with ``config_hash``: (index -> shard
    entry, from manifest.json and every part; manifest.json's warm-start probe or {}). A
    manifest of another format version or config raises ValueError: a directory holds one
    dataset."""
    known, warm = {}, {}
    for name in [MANIFEST, *part_files(out_dir)]:
        m = read_json(os.path.join(out_dir, name))
        if m is None:
            continue
        check_version(m, os.path.join(out_dir, name))
        if m.get("config_hash") != config_hash:
            raise ValueError(
                f"{out_dir} holds a dataset of another config ({name}: hash "
                f"{m.get('config_hash')} != {config_hash}); use a new directory")
        known.update({s["index"]: s for s in m.get("shards", [])})
        if name == MANIFEST:
            warm = m.get("warm_start", {})
    return known, warm


def merge_manifests(parts: list[dict]) -> dict:
    """The manifest of a dataset from its complete parts' manifests (pure): shards sorted by
    index, counts summed, the warm-start probe from the part that ran it."""
    if len({p["config_hash"] for p in parts}) != 1:
        raise ValueError("manifest parts of different configs")
    p0 = parts[0]
    shards = sorted((s for p in parts for s in p["shards"]), key=lambda s: s["index"])
    if [s["index"] for s in shards] != list(range(p0["num_shards"])):
        raise ValueError(f"the parts' shards are not 0..{p0['num_shards'] - 1}")
    longs = [p["long"] for p in parts]
    n = [lg["range"][1] - lg["range"][0] for lg in longs]
    merged = {k: v for k, v in p0.items() if k not in ("process", "long", "shards", "counts")}
    merged["warm_start"] = next((p["warm_start"] for p in parts
                                 if p.get("warm_start", {}).get("n")), {"n": 0})
    merged["shards"] = shards
    merged["long"] = {
        "failed": sum(s["failed_long"] for s in shards),
        "mean_iterations": float(sum(lg["mean_iterations"] * k for lg, k in zip(longs, n,
                                                                                  strict=True)
                                     if k) / max(1, sum(n))),
        "seconds": float(sum(lg.get("seconds", 0.0) for lg in longs)),
        "parts": longs}
    merged["processes"] = [{"index": p["process"]["index"], "devices": p["devices"],
                            "seconds": p["seconds"], "shards": p["process"]["shards"]}
                           for p in parts]
    merged["seconds"] = max(p["seconds"] for p in parts)
    merged["complete"] = True
    summarise(merged)
    return merged


def merge_parts(out_dir: str, count: int) -> dict | None:
    """Merge the ``count`` complete parts in ``out_dir`` into ``manifest.json`` (returned);
    None, writing nothing, while a part is missing or incomplete. Idempotent (every merger
    writes the same file, atomically)."""
    parts = [read_json(os.path.join(out_dir, part_file(i, count))) for i in range(count)]
    if any(p is None or not p.get("complete") for p in parts):
        return None
    try:
        merged = merge_manifests(parts)
    except ValueError as e:
        raise ValueError(f"{out_dir}: {e}") from None
    write_json(os.path.join(out_dir, MANIFEST), merged)
    return merged


# --- whole datasets -----------------------------------------------------------------------


def save_dataset(dataset: Dataset, path: str, shard_size: int = 100_000) -> None:
    """Write an in-memory dataset to ``path`` in the on-disk format (shards of samples)."""
    os.makedirs(path, exist_ok=True)
    manifest = dict(dataset.manifest)
    manifest.setdefault("format", FORMAT)
    manifest["format_version"] = FORMAT_VERSION
    if "long" in manifest:  # no long solutions are written here
        manifest["long"] = {k: v for k, v in manifest["long"].items()
                            if k not in ("sha256", "parts")}
    shards = []
    arrays = dataset.arrays()
    n = len(dataset)
    for i, a in enumerate(range(0, max(n, 1), shard_size)):
        part = {k: v[a:a + shard_size] for k, v in arrays.items()}
        sha = write_npz(os.path.join(path, shard_file(i)), part)
        m = int(part["features"].shape[0])
        shards.append({"index": i, "file": shard_file(i), "samples": m, "attempted": m,
                       "sha256": sha})
    old_counts = manifest.get("counts")
    manifest["shards"] = shards
    manifest["num_shards"] = len(shards)
    manifest["complete"] = True
    if old_counts:
        manifest["counts"] = old_counts
    write_json(os.path.join(path, MANIFEST), manifest)


def load_dataset(path: str) -> Dataset:
    """Read a dataset directory, verifying every shard's checksum (CorruptDatasetError)."""
    mpath = os.path.join(path, MANIFEST)
    if not os.path.exists(mpath):
        if os.path.isdir(path) and part_files(path):
            raise CorruptDatasetError(f"{path}: generation did not finish (manifest parts "
                                      f"{part_files(path)}, no {MANIFEST}); rerun it to "
                                      "resume")
        raise CorruptDatasetError(f"{path}: no {MANIFEST} (not a vnqp dataset?)")
    with open(mpath) as f:
        try:
            manifest = json.load(f)
        except json.JSONDecodeError as e:
            raise CorruptDatasetError(f"{mpath}: unreadable ({e})") from e
    if manifest.get("format") != FORMAT:
        raise CorruptDatasetError(f"{mpath}: not a {FORMAT} manifest")
    check_version(manifest, mpath)
    if not manifest.get("complete"):
        raise CorruptDatasetError(f"{path}: generation did not finish; rerun it to resume")
    parts = [read_npz(os.path.join(path, s["file"]), s["sha256"]) for s in manifest["shards"]]
    for s, p in zip(manifest["shards"], parts, strict=True):
        if p and int(p["features"].shape[0]) != s["samples"]:
            raise CorruptDatasetError(f"{s['file']}: {p['features'].shape[0]} samples, "
                                      f"manifest says {s['samples']}")
    parts = [p for p in parts if p and p["features"].shape[0]]
    return concat(parts, manifest)
