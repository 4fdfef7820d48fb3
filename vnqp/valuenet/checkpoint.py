"""ValueNet checkpoints: the on-disk format, save, restore, and resume-or-init of a run.

A checkpoint directory (a ``TrainConfig.ckpt_dir``) is an
``orbax.checkpoint.CheckpointManager`` with one step per saved epoch. Each step holds three
items:

- ``params``: the Flax variables ``{"params": ...}`` (arrays);
- ``opt_state``: the optax Adam state (arrays);
- ``meta``: one JSON object, :data:`CHECKPOINT_FORMAT`. Written once per run
  (:func:`run_header`): ``format``, ``target_layout``, ``config`` (the whole
  :class:`TrainConfig`), ``fingerprint`` (:meth:`TrainConfig.fingerprint`: what a resume must
  match), ``dataset_hash``, ``feature_dim``, ``dtype``, ``steps_per_epoch``, both
  normalisers (``targets``, ``features``: exact float64 values), ``n_train``, ``n_val``,
  ``symmetries_used``, ``val_traj`` and ``problem`` (the dataset's
  :func:`vnqp.ocp.problem_record`, or None). Per save: ``epoch``, ``step`` and ``metrics``
  (one dict per epoch so far).

:func:`resume_or_init` continues a run from the latest matching step, so a killed run ends
bit-identical to an uninterrupted one (same device); a checkpoint of another config or data
raises :class:`CheckpointMismatchError` listing every difference (``restart=True`` discards
it instead). :func:`load_checkpoint` restores a trained net for prediction, onto this
process's first device whatever device saved it.
"""

import contextlib
import dataclasses
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as orbax

from vnqp.valuenet.config import TrainConfig, ValueNetConfig
from vnqp.valuenet.model import ValueNetParams, init_net, n_targets, target_layout
from vnqp.valuenet.normalizer import Normalizer

# 3: the whole TrainConfig and its fingerprint recorded with every field (no defaults filled
# in on reading); 4: ``problem`` records its robot (Solo12's too). UPGRADE_SCRIPT rewrites
# the metadata of a directory of an older format.
CHECKPOINT_FORMAT = "vnqp.valuenet/4"
UPGRADE_SCRIPT = "experiments/upgrade_checkpoints.py"


class CheckpointMismatchError(ValueError):
    """A checkpoint does not match the architecture, normaliser, config or data expected."""


class Checkpoint(NamedTuple):
    """What :func:`load_checkpoint` returns."""

    params: ValueNetParams
    config: TrainConfig
    epoch: int
    step: int
    dataset_hash: str
    metrics: list[dict]
    path: str
    # The dataset's gait and problem settings, a vnqp.ocp.problem_record dict (None: not
    # recorded); vnqp.ocp.configs_from_record turns it into (GaitConfig, OCPConfig).
    problem: dict | None


# ----------------------------------------------------------------------------- the format


def run_header(cfg: TrainConfig, *, dataset_hash: str, feature_dim: int, dtype,
               steps_per_epoch: int, targets: Normalizer, features: Normalizer,
               n_train: int, n_val: int, symmetries_used, val_traj,
               problem: dict | None) -> dict:
    """The part of every save's ``meta`` that is fixed for a run (see the module docstring)."""
    return {"format": CHECKPOINT_FORMAT, "target_layout": target_layout(cfg.model),
            "config": dataclasses.asdict(cfg), "fingerprint": cfg.fingerprint(),
            "dataset_hash": dataset_hash, "feature_dim": int(feature_dim),
            "dtype": jnp.dtype(dtype).name, "steps_per_epoch": int(steps_per_epoch),
            "targets": targets.to_json(), "features": features.to_json(),
            "n_train": int(n_train), "n_val": int(n_val),
            "symmetries_used": list(symmetries_used), "val_traj": [int(t) for t in val_traj],
            "problem": problem}


def config_from_meta(meta: dict) -> TrainConfig:
    """The :class:`TrainConfig` a checkpoint's ``meta`` records."""
    d = dict(meta["config"])
    return TrainConfig(**{**d, "model": ValueNetConfig(**d["model"])})


def _diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k, "<missing>"), b.get(k, "<missing>")
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: checkpoint {va!r}, expected {vb!r}")
    return out


def _check_meta(meta: dict, path: str, *, fingerprint: dict | None = None,
                model: ValueNetConfig | None = None, feature_dim: int | None = None,
                data_hash: str | None = None) -> None:
    """Raise CheckpointMismatchError listing every difference from what is expected."""
    if meta.get("format") != CHECKPOINT_FORMAT:
        lacks = {"vnqp.valuenet/2": "config.symmetries, config.init_from, problem.robot",
                 "vnqp.valuenet/3": "problem.robot"}.get(meta.get("format"))
        hint = f" (it lacks {lacks}; upgrade it: python {UPGRADE_SCRIPT} DIR)" if lacks else ""
        raise CheckpointMismatchError(
            f"checkpoint {path}: format {meta.get('format')!r}, expected "
            f"{CHECKPOINT_FORMAT!r}{hint}")
    diffs = []
    want_layout = target_layout(ValueNetConfig(**meta["config"]["model"]))
    if meta["target_layout"] != want_layout:
        diffs.append(f"target_layout: checkpoint {meta['target_layout']!r}, expected "
                     f"{want_layout!r}")
    if model is not None:
        diffs += _diff(meta["config"]["model"], dataclasses.asdict(model), "model.")
    if fingerprint is not None:
        diffs += [d for d in _diff(meta["fingerprint"], fingerprint)
                  if model is None or not d.startswith("model.")]
    if feature_dim is not None and meta["feature_dim"] != feature_dim:
        diffs.append(f"feature_dim: checkpoint {meta['feature_dim']}, expected {feature_dim}")
    if data_hash is not None and meta["dataset_hash"] != data_hash:
        diffs.append(f"dataset_hash: checkpoint {meta['dataset_hash']!r}, expected "
                     f"{data_hash!r}")
    if diffs:
        raise CheckpointMismatchError(
            f"checkpoint {path} (epoch {meta.get('epoch')}) does not match: "
            + "; ".join(diffs))


def _check_normalizer(name: str, stored: Normalizer, expected: Normalizer, path: str,
                      rtol: float = 1e-12) -> None:
    s_m, s_s = np.asarray(stored.mean, np.float64), np.asarray(stored.std, np.float64)
    e_m, e_s = np.asarray(expected.mean, np.float64), np.asarray(expected.std, np.float64)
    if s_m.shape != e_m.shape:
        raise CheckpointMismatchError(
            f"checkpoint {path}: {name} normaliser has dimension {s_m.shape[-1]}, expected "
            f"{e_m.shape[-1]}")
    scale = np.abs(e_m) + e_s
    bad = (np.abs(s_m - e_m) > rtol * scale) | (np.abs(s_s - e_s) > rtol * e_s)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise CheckpointMismatchError(
            f"checkpoint {path}: {name} normaliser differs from the expected one in "
            f"{int(bad.sum())} components (first: {k}, mean {s_m[k]!r} vs {e_m[k]!r}, std "
            f"{s_s[k]!r} vs {e_s[k]!r}); the network was trained on other data")


# ----------------------------------------------------------------------------- orbax


def manager(ckpt_dir: str, max_to_keep: int | None = 3, create: bool = True):
    """The orbax ``CheckpointManager`` of ``ckpt_dir`` with vnqp's three items."""
    opts = orbax.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
    handlers = {"params": orbax.StandardCheckpointHandler(),
                "opt_state": orbax.StandardCheckpointHandler(),
                "meta": orbax.JsonCheckpointHandler()}
    return orbax.CheckpointManager(os.path.abspath(ckpt_dir), options=opts,
                                   item_handlers=handlers)


@contextlib.contextmanager
def opened(ckpt_dir: str | None, max_to_keep: int | None = 3):
    """``with opened(dir) as mngr``: the manager of ``dir`` (None without one), its
    asynchronous saves finished and closed on the way out, also on an exception."""
    mngr = manager(ckpt_dir, max_to_keep) if ckpt_dir else None
    try:
        yield mngr
    finally:
        if mngr is not None:
            mngr.wait_until_finished()
            mngr.close()


def read_meta(mngr, step: int) -> dict:
    """The ``meta`` JSON of ``step``."""
    return mngr.restore(step, args=orbax.args.Composite(meta=orbax.args.JsonRestore()))["meta"]


def save(mngr, epoch: int, net, opt_state, header: dict, metrics: list[dict]) -> None:
    """Save ``epoch``: the arrays and ``header`` with the epoch, step and ``metrics``."""
    meta = {**header, "epoch": epoch, "step": epoch * header["steps_per_epoch"],
            "metrics": [dict(m) for m in metrics]}  # a copy: the save may be asynchronous
    mngr.save(epoch, args=orbax.args.Composite(
        params=orbax.args.StandardSave(net), opt_state=orbax.args.StandardSave(opt_state),
        meta=orbax.args.JsonSave(meta)), force=True)


def _shapes(tree) -> dict:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(k): tuple(a.shape) for k, a in flat}


def restore_arrays(mngr, step: int, path: str, items: dict) -> dict:
    """Restore ``items`` ({name: target tree}) after checking the stored parameter shapes,
    onto this process's first device (a checkpoint written on a GPU loads on a CPU)."""
    stored = mngr.item_metadata(step)["params"]
    stored = _shapes(getattr(stored, "tree", stored))
    want = _shapes(items["params"])
    if stored != want:
        diff = [f"{k}: stored {stored.get(k)}, architecture {want.get(k)}"
                for k in sorted(set(stored) | set(want)) if stored.get(k) != want.get(k)]
        raise CheckpointMismatchError(
            f"checkpoint {path} (epoch {step}): stored parameter shapes differ from the "
            f"architecture in its metadata: " + "; ".join(diff))
    local = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    items = {k: jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=local),
                             v) for k, v in items.items()}
    return mngr.restore(step, args=orbax.args.Composite(
        **{k: orbax.args.StandardRestore(v) for k, v in items.items()}))


# ----------------------------------------------------------------------------- a run


def resume_or_init(mngr, cfg: TrainConfig, header: dict, net, opt_state, *,
                   log: bool = False):
    """``(net, opt_state, metrics, epoch)`` to continue from: the latest step of ``mngr``
    (at most ``cfg.epochs``) when it matches ``header``'s fingerprint, feature dimension,
    dataset hash and normalisers; else the given initial ``net`` and ``opt_state`` at epoch
    0 (no manager, an empty one, or a mismatch under ``cfg.restart``, whose steps are
    deleted). A mismatch without ``restart`` raises :class:`CheckpointMismatchError`."""
    if mngr is None:
        return net, opt_state, [], 0
    path = str(mngr.directory)
    latest = mngr.latest_step()
    if latest is not None:
        meta = read_meta(mngr, latest)
        try:
            _check_meta(meta, path, fingerprint=header["fingerprint"],
                        feature_dim=header["feature_dim"], data_hash=header["dataset_hash"])
            for name in ("target", "feature"):
                _check_normalizer(name, Normalizer.from_json(meta[name + "s"]),
                                  Normalizer.from_json(header[name + "s"]), path)
        except CheckpointMismatchError as e:
            if not cfg.restart:
                raise CheckpointMismatchError(
                    f"{e}. Use another ckpt_dir, or restart=True to discard these "
                    f"checkpoints and train from scratch") from None
            for step in mngr.all_steps():  # only orbax's step dirs, nothing else
                mngr.delete(step)
            latest = None
    if latest is None:
        return net, opt_state, [], 0
    resume = latest
    if latest > cfg.epochs:
        if cfg.epochs not in mngr.all_steps():
            raise ValueError(f"{path} holds epoch {latest} > epochs={cfg.epochs} and no "
                             f"checkpoint at epoch {cfg.epochs}")
        resume = cfg.epochs
        meta = read_meta(mngr, resume)
    out = restore_arrays(mngr, resume, path, {"params": net, "opt_state": opt_state})
    if log:
        print(f"[valuenet] resuming from {path} at epoch {resume}", flush=True)
    return out["params"], out["opt_state"], list(meta["metrics"]), resume


# ----------------------------------------------------------------------------- loading


def _param_dtype(name: str):
    dt = jnp.dtype(name)
    return dt if jax.config.jax_enable_x64 or dt.itemsize <= 4 else jnp.dtype(jnp.float32)


def load_checkpoint(path: str, step: int | None = None, *, model: ValueNetConfig | None = None,
                    feature_dim: int | None = None, targets: Normalizer | None = None,
                    features: Normalizer | None = None) -> Checkpoint:
    """Restore the network saved in ``path`` (a ``ckpt_dir``) at ``step`` (default: latest).

    The optional ``model``, ``feature_dim``, ``targets`` and ``features`` are what the
    caller expects; any difference raises :class:`CheckpointMismatchError` naming it (as
    does a checkpoint of another format or target layout, or arrays whose shapes disagree
    with the stored architecture). Normalisers are compared to rtol 1e-12.
    """
    path = os.path.abspath(path)
    if not os.path.isdir(path):
        raise FileNotFoundError(f"no checkpoint directory {path}")
    mngr = manager(path, max_to_keep=None, create=False)
    try:
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {path}")
        meta = read_meta(mngr, step)
        _check_meta(meta, path, model=model, feature_dim=feature_dim)
        cfg = config_from_meta(meta)
        stored_t = Normalizer.from_json(meta["targets"])
        stored_f = Normalizer.from_json(meta["features"])
        for name, norm, dim in (("target", stored_t, n_targets(cfg.model)),
                                ("feature", stored_f, meta["feature_dim"])):
            if norm.dim != dim:
                raise CheckpointMismatchError(f"checkpoint {path}: {name} normaliser has "
                                              f"dimension {norm.dim}, expected {dim}")
        if targets is not None:
            _check_normalizer("target", stored_t, targets, path)
        if features is not None:
            _check_normalizer("feature", stored_f, features, path)
        abstract = jax.eval_shape(
            lambda k: init_net(cfg.model, meta["feature_dim"], k, _param_dtype(meta["dtype"])),
            jax.random.PRNGKey(0))
        net = restore_arrays(mngr, step, path, {"params": abstract})["params"]
    finally:
        mngr.close()
    params = ValueNetParams(net=net, features=stored_f, targets=stored_t, config=cfg.model)
    return Checkpoint(params, cfg, int(meta["epoch"]), int(meta["step"]),
                      meta["dataset_hash"], meta["metrics"], path, meta["problem"])
