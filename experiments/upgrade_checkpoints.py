"""Re-save ValueNet checkpoint directories of format 2 as format 3 (vnqp.valuenet.checkpoint).

Format 2 filled in on reading what older runs did not record: ``model.targets`` ("g"),
``symmetries`` ([]), ``init_from`` (None), a fingerprint without the last two, a missing
``problem``; it also recorded ``model.normalize_features`` (always true since). Format 3
records every field, so reading needs no defaults. This script is the only code that knows
format 2: it rewrites each step's metadata and saves its arrays again unchanged, then checks
that every array of every step is bit-identical to the original before replacing it.

    python experiments/upgrade_checkpoints.py vnqp/assets/valuenet/trot [DIR ...]
    python experiments/upgrade_checkpoints.py --committed    # every committed net
"""

import argparse
import dataclasses
import os
import shutil
import sys

import jax
import numpy as np
import optax

from vnqp.valuenet import checkpoint as C
from vnqp.valuenet.config import TrainConfig, ValueNetConfig
from vnqp.valuenet.model import init_net

OLD_FORMAT = "vnqp.valuenet/2"


def upgraded_meta(meta: dict) -> dict:
    """Format 3's metadata of a format-2 ``meta`` (the arrays are unchanged)."""
    if meta.get("format") != OLD_FORMAT:
        raise ValueError(f"format {meta.get('format')!r}, expected {OLD_FORMAT!r}")
    config = {"init_from": None, "symmetries": [], **meta["config"]}
    model = {"targets": "g", **config["model"]}
    if not model.pop("normalize_features", True):
        raise ValueError("model.normalize_features=false: format 3 always normalises φ")
    cfg = TrainConfig(**{**config, "model": ValueNetConfig(**model)})
    return {**meta, "format": C.CHECKPOINT_FORMAT, "config": dataclasses.asdict(cfg),
            "fingerprint": cfg.fingerprint(), "problem": meta.get("problem")}


def _arrays(mngr, step: int, meta: dict) -> dict:
    """Both array items of ``step``, restored onto the first local device."""
    cfg = TrainConfig(**{**meta["config"], "model": ValueNetConfig(**meta["config"]["model"])})
    dtype = np.dtype(meta["dtype"])
    params = jax.eval_shape(lambda k: init_net(cfg.model, meta["feature_dim"], k, dtype),
                            jax.random.PRNGKey(0))
    opt = jax.eval_shape(optax.adam(cfg.learning_rate).init, params)
    out = C.restore_arrays(mngr, step, os.fspath(mngr.directory),
                           {"params": params, "opt_state": opt})
    return {"params": out["params"], "opt_state": out["opt_state"]}


def _same(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        x.dtype == y.dtype and x.shape == y.shape and np.asarray(x).tobytes() ==
        np.asarray(y).tobytes() for x, y in zip(la, lb, strict=True))


def upgrade(path: str) -> None:
    """Re-save every step of ``path`` in format 3, in place, after checking the copy."""
    path = os.path.abspath(path)
    new_dir = path + ".format3"
    old = C.manager(path, max_to_keep=None, create=False)
    steps = list(old.all_steps())
    if not steps:
        raise ValueError(f"no checkpoint in {path}")
    kept = {}
    new = C.manager(new_dir, max_to_keep=None)
    try:
        for step in steps:
            meta = C.read_meta(old, step)
            arrays = _arrays(old, step, {**meta, **upgraded_meta(meta)})
            kept[step] = arrays
            new.save(step, args=C.orbax.args.Composite(
                params=C.orbax.args.StandardSave(arrays["params"]),
                opt_state=C.orbax.args.StandardSave(arrays["opt_state"]),
                meta=C.orbax.args.JsonSave(upgraded_meta(meta))), force=True)
        new.wait_until_finished()
        for step in steps:  # read back through the format-3 reader
            meta = C.read_meta(new, step)
            C._check_meta(meta, new_dir)
            if not _same(_arrays(new, step, meta), kept[step]):
                raise RuntimeError(f"{new_dir} step {step}: arrays differ from {path}'s")
    finally:
        old.close()
        new.close()
    shutil.rmtree(path)
    os.rename(new_dir, path)
    print(f"{path}: steps {steps} re-saved as {C.CHECKPOINT_FORMAT}")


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
