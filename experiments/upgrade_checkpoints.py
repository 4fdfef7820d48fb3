"""Upgrade ValueNet checkpoint directories of format 2 or 3 to format 4 (vnqp.valuenet.checkpoint).

Format 2 filled in on reading what older runs did not record: ``model.targets`` ("g"),
``symmetries`` ([]), ``init_from`` (None), a fingerprint without the last two, a missing
``problem``; it also recorded ``model.normalize_features`` (always true since). Format 3
records every field of the config; format 4 also the robot of ``problem`` (format 3 left it
out for Solo12). This script is the only code that knows formats 2 and 3: it rewrites each
step's metadata item (a JSON file) in place and reads it back through the format-4 reader;
the parameter and optimiser arrays are not touched.

    python experiments/upgrade_checkpoints.py vnqp/assets/valuenet/trot [DIR ...]
    python experiments/upgrade_checkpoints.py --committed    # every committed net
"""

import argparse
import dataclasses
import json
import os
import sys

from vnqp.valuenet import checkpoint as C
from vnqp.valuenet.config import TrainConfig, ValueNetConfig

OLD_FORMATS = ("vnqp.valuenet/2", "vnqp.valuenet/3")
SOLO12 = "solo12"  # format 3 recorded no robot for Solo12


def upgraded_meta(meta: dict) -> dict:
    """Format 4's metadata of a format-2 or format-3 ``meta`` (the arrays are unchanged)."""
    if meta.get("format") not in OLD_FORMATS:
        raise ValueError(f"format {meta.get('format')!r}, expected one of {OLD_FORMATS}")
    if meta["format"] == OLD_FORMATS[0]:
        config = {"init_from": None, "symmetries": [], **meta["config"]}
        model = {"targets": "g", **config["model"]}
        if not model.pop("normalize_features", True):
            raise ValueError("model.normalize_features=false: format 3 always normalises φ")
        cfg = TrainConfig(**{**config, "model": ValueNetConfig(**model)})
        meta = {**meta, "config": dataclasses.asdict(cfg), "fingerprint": cfg.fingerprint(),
                "problem": meta.get("problem")}
    problem = meta["problem"]
    if problem is not None:
        problem = {**problem, "robot": problem.get("robot", SOLO12)}
    return {**meta, "format": C.CHECKPOINT_FORMAT, "problem": problem}


def upgrade(path: str) -> None:
    """Rewrite every step's metadata of ``path`` in format 4, then check it reads back."""
    path = os.path.abspath(path)
    mngr = C.manager(path, max_to_keep=None, create=False)
    try:
        steps = list(mngr.all_steps())
        if not steps:
            raise ValueError(f"no checkpoint in {path}")
        for step in steps:
            meta = upgraded_meta(C.read_meta(mngr, step))
            with open(os.path.join(path, str(step), "meta", "metadata"), "w") as f:
                json.dump(meta, f)
    finally:
        mngr.close()
    for step in steps:  # read back through the format-4 reader
        C.load_checkpoint(path, step)
    print(f"{path}: steps {steps} upgraded to {C.CHECKPOINT_FORMAT}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="*", help="checkpoint directories (a ckpt_dir)")
    ap.add_argument("--committed", action="store_true", help="every committed ValueNet")
    a = ap.parse_args(argv)
    dirs = list(a.dirs)
    if a.committed:
        from vnqp.robot.constants import ROBOTS
        from vnqp.valuenet.committed import committed_checkpoint, committed_valuenets

        dirs += [committed_checkpoint(g, r) for r in ROBOTS for g in committed_valuenets(r)]
    if not dirs:
        ap.error("name a directory or pass --committed")
    for d in dirs:
        upgrade(d)
    return 0


if __name__ == "__main__":
    sys.exit(main())
