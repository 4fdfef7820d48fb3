"""Re-save dataset manifests of format version 1 as version 2 (vnqp.data.store).

Version 1 left to the reader what older generations did not record: ``config.data`` fields
added after the first datasets (at the values that reproduce what came before them, not at
today's defaults; the reader filled them in and left them out of the hash), ``robot`` in
``config.problem`` for Solo12, and a single-process directory's long solutions as
``long.npz`` in manifest.json. Version 2 records all of them, and the config hash
(:func:`vnqp.data.config_hash`) covers the complete record, so every hash changes; the old
one is checked against the version-1 rule first and kept, with the old manifest hash (what a
checkpoint trained on the dataset records as ``dataset_hash``), in ``upgraded_from``. This
script is the only code that knows version 1. A directory's manifest.json and its parts
are rewritten in place and its ``long.npz`` renamed; shards are unchanged.

    python experiments/upgrade_datasets.py DIR [MANIFEST.json ...]
    python experiments/upgrade_datasets.py --committed  # the manifests under experiments/results
"""

import argparse
import dataclasses
import glob
import hashlib
import json
import os
import sys

from vnqp.data import store
from vnqp.data.config import PERTURB_FIELDS, DataConfig, config_hash
from vnqp.ocp.config import configs_from_record, problem_record

OLD_VERSION = 1
RESULTS = os.path.join(os.path.dirname(__file__), "results")
# The fields version 1 may lack, at the values that reproduce the datasets made before them.
V1_VALUES = {**{k: 0.0 for k in PERTURB_FIELDS}, "store_expansion": False, "knot_stride": 1,
             "command_sampling": "speed", "compaction_iterations_long": 60,
             "knot_stagger": False, "long_start": "gravity"}
V1_ROBOT = "solo12"  # version 1 recorded no robot for Solo12


def v1_data(record: dict) -> DataConfig:
    """The DataConfig version 1 read from ``config.data``: the fields it lacks at
    :data:`V1_VALUES` (else today's defaults), unknown ones ignored."""
    known = {f.name for f in dataclasses.fields(DataConfig)}
    return DataConfig(**{**V1_VALUES, **{k: v for k, v in record.items() if k in known}})


def v1_hash(record: dict) -> str:
    """The config hash version 1 gave ``record`` (``config``: data and problem)."""
    d = dataclasses.asdict(v1_data(record["data"]))
    for k in ("batch_long", "batch_short", "cold_start_probe", "workers"):
        d.pop(k)
    for k, v in V1_VALUES.items():
        if d[k] == v:
            d.pop(k)
    blob = json.dumps({"data": d, "problem": record["problem"]}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def upgraded(m: dict, where: str) -> dict:
    """Version 2 of a version-1 manifest or part ``m`` (``where``: its file, for errors)."""
    if m.get("format_version") != OLD_VERSION:
        raise ValueError(f"{where}: format_version {m.get('format_version')!r}, expected "
                         f"{OLD_VERSION}")
    if v1_hash(m["config"]) != m["config_hash"]:
        raise ValueError(f"{where}: config_hash {m['config_hash']} is not its config's")
    data = v1_data(m["config"]["data"])
    gait, ocp = configs_from_record({"robot": V1_ROBOT, **m["config"]["problem"]})
    config = {**m["config"], "data": dataclasses.asdict(data),
              "problem": problem_record(gait, ocp)}
    out = {**m, "format_version": store.FORMAT_VERSION, "config": config,
           "config_hash": config_hash(data, gait, ocp),
           "upgraded_from": {"format_version": OLD_VERSION, "config_hash": m["config_hash"],
                             "manifest_hash": store.manifest_hash(m)}}
    lg = m.get("long", {})
    if "sha256" in lg and "parts" not in lg and "file" not in lg:  # manifest.json, long.npz
        n = data.num_long
        part = {"file": store.long_file(0, n), "range": [0, n], **lg}
        out["long"] = {k: lg[k] for k in ("failed", "mean_iterations", "seconds") if k in lg}
        out["long"]["parts"] = [part]
    return out


def upgrade_manifest(path: str) -> dict:
    with open(path) as f:
        m = upgraded(json.load(f), path)
    store.write_json(path, m)
    return m


def upgrade_dir(path: str) -> None:
    """manifest.json and every part of ``path``, and ``long.npz`` renamed to its part's name.
    A half-written one-process directory (no part) gets its part from manifest.json."""
    names = [n for n in [store.MANIFEST, *store.part_files(path)]
             if os.path.exists(os.path.join(path, n))]
    if not names:
        raise ValueError(f"{path}: no {store.MANIFEST} or manifest part")
    for name in names:
        m = upgrade_manifest(os.path.join(path, name))
    legacy = os.path.join(path, "long.npz")
    if os.path.exists(legacy):
        m = store.read_json(os.path.join(path, store.MANIFEST))
        (part,) = m["long"]["parts"]
        os.replace(legacy, os.path.join(path, part["file"]))
        if not m.get("complete") and not store.part_files(path):
            own = {**m, "long": part, "process": {"index": 0, "count": 1,
                                                  "shards": [0, m["num_shards"]],
                                                  "long_range": part["range"]}}
            store.write_json(os.path.join(path, store.part_file(0, 1)), own)
    print(f"{path}: {names} upgraded to format_version {store.FORMAT_VERSION}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="*", help="dataset directories or manifest JSON files")
    ap.add_argument("--committed", action="store_true",
                    help="every dataset manifest under experiments/results")
    a = ap.parse_args(argv)
    paths = list(a.paths)
    if a.committed:
        paths += sorted(glob.glob(os.path.join(RESULTS, "**", "dataset_manifest*.json"),
                                  recursive=True))
    if not paths:
        ap.error("name a directory or manifest, or pass --committed")
    for p in paths:
        if os.path.isdir(p):
            upgrade_dir(p)
        else:
            upgrade_manifest(p)
            print(f"{p}: upgraded to format_version {store.FORMAT_VERSION}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
