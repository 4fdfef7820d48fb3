"""Training of the value network: L1 on normalised targets, Adam, orbax checkpoints.

Data (duck-typed, numpy or jax arrays): ``features`` [N, F], ``g`` [N, 6], ``Vvv`` [N, 6, 6],
``traj_id`` [N] (long-trajectory id) and ``manifest_hash: str`` ("" allowed: the arrays are
then hashed). Trajectories, not samples, are split into train/validation, so neighbouring
knots of one trajectory never sit on both sides.

The training split lives on the device for the whole run. One epoch is one jitted call: a
permutation from ``fold_in(shuffle_key, epoch)`` (so a resumed run draws the same batches),
the last partial batch dropped, and a ``lax.scan`` of Adam steps over the ``N // B``
minibatches gathered on device; the host sees one scalar (mean train loss) per epoch.
Validation is one more jitted call per epoch.

Data parallel (``TrainConfig.devices``; default all devices, across processes after
``jax.distributed.initialize``): a 1-D mesh ``("batch",)``; the data, parameters and
optimiser state are replicated on every device, and inside the scan each minibatch's
indices and rows are sharded over the mesh, so every device gathers and differentiates
``B / n`` rows and XLA all-reduces the gradient. The result equals one device's up to the
order of the sums (tested: ``tests/test_scaling.py``); choose ``batch_size`` divisible by
the device count.

Checkpoints (``orbax.checkpoint.CheckpointManager``, one step per saved epoch) hold the
network parameters and optimiser state (arrays) and a JSON item with the format, config,
dataset hash, both normalisers (exact float64 values), epoch, optimiser step and the metrics
so far. ``train`` on a ``ckpt_dir`` with a checkpoint of the same config fingerprint and
data resumes from its last epoch and ends bit-identical to an uninterrupted run (same
device); a checkpoint of another config or data raises :class:`CheckpointMismatchError`.
"""

import csv
import dataclasses
import functools
import hashlib
import json
import os
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from vnqp.ocp.config import configs_from_record, problem_record
from vnqp.valuenet.config import TrainConfig, ValueNetConfig
from vnqp.valuenet.model import (
    FULL_DT,
    FULL_LAYOUT,
    N_G,
    N_X,
    TARGET_LAYOUT,
    ValueNetModel,
    ValueNetParams,
    encode_targets,
    full_targets,
    init_net,
    input_features,
    n_targets,
    target_layout,
)
from vnqp.valuenet.normalizer import Normalizer, fit_normalizer

CHECKPOINT_FORMAT = "vnqp.valuenet/2"  # 2: the whole model config recorded
TARGET_NAMES = ([f"g{i}" for i in range(N_G)]
                + [f"V{i}{j}" for i in range(N_G) for j in range(N_G)])
FULL_NAMES = ([f"a{i}" for i in range(N_X)]
              + [f"X{i}_{j}" for i in range(N_X) for j in range(N_X)])


def _first_block(config: ValueNetConfig) -> int:
    """Outputs before the Hessian block: 6, or 12 for "full" (reported as the "g" metrics)."""
    return N_X if config.targets == "full" else N_G


class CheckpointMismatchError(ValueError):
    """A checkpoint does not match the architecture, normaliser, config or data expected."""


class DatasetArrays(NamedTuple):
    """The arrays train() uses, as numpy: features [N, F], targets [N, 42], traj_id [N]."""

    features: np.ndarray
    targets: np.ndarray
    traj_id: np.ndarray
    manifest_hash: str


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
    problem: dict | None = None


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """Outcome of :func:`train`.

    ``params``: trained :class:`ValueNetParams` (use with :func:`predict`); ``metrics``: one
    dict per epoch (all epochs, including those before a resume); ``train_index``,
    ``val_index``: sample indices [N_train], [N_val] into the dataset (the symmetric copies
    trained on as well are not in it; ``symmetries_used`` names them); ``resumed_from``:
    epoch of the checkpoint training resumed from (0: fresh start).
    """

    params: ValueNetParams
    opt_state: Any
    metrics: list[dict]
    epoch: int
    steps_per_epoch: int
    resumed_from: int
    train_index: np.ndarray
    val_index: np.ndarray
    dataset_hash: str
    wall_time_s: float
    symmetries_used: tuple = ()  # names, vnqp.data.symmetry

    @property
    def normalizer(self) -> Normalizer:
        """The target normaliser (also in ``params.targets``)."""
        return self.params.targets


# ----------------------------------------------------------------------------- data


def as_arrays(dataset) -> DatasetArrays:
    """Read the duck-typed dataset into numpy; check shapes and finiteness."""
    x = np.asarray(dataset.features)
    g = np.asarray(dataset.g)
    v = np.asarray(dataset.Vvv)
    tid = np.asarray(dataset.traj_id)
    n = x.shape[0]
    if x.ndim != 2 or g.shape != (n, N_G) or v.shape != (n, N_G, N_G) or tid.shape != (n,):
        raise ValueError(f"dataset shapes: features {x.shape} (want [N, F]), g {g.shape} "
                         f"(want [N, 6]), Vvv {v.shape} (want [N, 6, 6]), traj_id "
                         f"{tid.shape} (want [N])")
    if not np.issubdtype(tid.dtype, np.integer):
        raise ValueError(f"traj_id must be integer, got {tid.dtype}")
    y = np.concatenate([g, v.reshape(n, N_G * N_G)], axis=1)
    for name, a in (("features", x), ("targets", y)):
        if not np.isfinite(a).all():
            raise ValueError(f"dataset {name} contain non-finite values")
    return DatasetArrays(x, y, tid, str(getattr(dataset, "manifest_hash", "") or ""))


def dataset_hash(data: DatasetArrays) -> str:
    """The manifest hash if there is one, else a SHA-256 of the arrays (shape, dtype, bytes)."""
    if data.manifest_hash:
        return data.manifest_hash
    h = hashlib.sha256()
    for a in (data.features, data.targets, data.traj_id):
        h.update(f"{a.shape}{a.dtype}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return "sha256:" + h.hexdigest()


def split_by_trajectory(traj_id, val_fraction: float, seed: int):
    """Sample indices (train [N_train], val [N_val]), sorted, split by whole trajectories.

    ``round(val_fraction · n_traj)`` trajectories (at least one when ``val_fraction > 0`` and
    there are two or more) drawn with ``numpy.random.default_rng(seed)`` go to validation.
    """
    traj_id = np.asarray(traj_id)
    ids = np.unique(traj_id)
    n_val = int(round(val_fraction * len(ids)))
    if val_fraction > 0 and len(ids) > 1:
        n_val = min(max(n_val, 1), len(ids) - 1)
    val_ids = np.random.default_rng(seed).permutation(ids)[:n_val]
    is_val = np.isin(traj_id, val_ids)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


# ----------------------------------------------------------------------------- jitted steps


def _l1(model, net, x, y):
    return jnp.mean(jnp.abs(model.apply(net, x) - y))


def _shard_rows(a, mesh: Mesh | None):
    """``a`` [B, ...] split over the mesh's batch axis (inside jit); unchanged without one."""
    if mesh is None:
        return a
    return jax.lax.with_sharding_constraint(a, NamedSharding(mesh, P("batch")))


@functools.partial(jax.jit, static_argnames=("config", "batch_size", "unroll", "mesh"))
def _train_epoch(net, opt_state, x, y, key, learning_rate, *, config: ValueNetConfig,
                 batch_size: int, unroll: int, mesh: Mesh | None = None):
    """One epoch of Adam steps. x [N, F], y [N, 42] normalised, on device (replicated
    over ``mesh``, whose batch axis then splits every minibatch).

    Returns (net, opt_state, mean minibatch loss over the epoch).
    """
    dtype = x.dtype
    model = ValueNetModel(config, param_dtype=dtype)
    tx = optax.adam(learning_rate)
    n_batches = x.shape[0] // batch_size
    perm = jax.random.permutation(key, x.shape[0])[: n_batches * batch_size]
    batches = perm.reshape(n_batches, batch_size)

    def step(carry, idx):
        net, opt_state = carry
        idx = _shard_rows(idx, mesh)
        xb, yb = _shard_rows(x[idx], mesh), _shard_rows(y[idx], mesh)
        loss, grads = jax.value_and_grad(functools.partial(_l1, model))(net, xb, yb)
        updates, opt_state = tx.update(grads, opt_state, net)
        return (optax.apply_updates(net, updates), opt_state), loss

    (net, opt_state), losses = jax.lax.scan(step, (net, opt_state), batches, unroll=unroll)
    return net, opt_state, jnp.mean(losses)


@functools.partial(jax.jit, static_argnames=("config", "mesh"))
def _evaluate(net, x, y, *, config: ValueNetConfig, mesh: Mesh | None = None):
    """Per-component mean |error| and mean squared error [42] in normalised units."""
    x, y = _shard_rows(x, mesh), _shard_rows(y, mesh)
    err = ValueNetModel(config, param_dtype=x.dtype).apply(net, x) - y
    return jnp.mean(jnp.abs(err), axis=0), jnp.mean(err**2, axis=0)


def _init_opt_state(net, learning_rate):
    return optax.adam(learning_rate).init(net)


def train_mesh(devices: int = 0) -> Mesh | None:
    """The 1-D ``("batch",)`` mesh of data-parallel training over the first ``devices`` of
    ``jax.devices()`` (0: all of them, every process's after ``jax.distributed.initialize``);
    None for one device."""
    devs = jax.devices()
    n = len(devs) if devices == 0 else devices
    if n > len(devs):
        raise ValueError(f"devices={devices}, but JAX sees {len(devs)}: {devs}")
    if jax.process_count() > 1 and n != len(devs):
        raise ValueError(f"with {jax.process_count()} processes training uses every device: "
                         f"devices must be 0 or {len(devs)}, got {devices}")
    return None if n == 1 else Mesh(np.array(devs[:n]), ("batch",))


def _replicated(tree, mesh: Mesh | None):
    """Every leaf as a global array replicated over ``mesh`` (works across processes)."""
    if mesh is None:
        return tree
    sharding = NamedSharding(mesh, P())

    def put(a):
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])

    return jax.tree.map(put, tree)


def _unreplicated(tree, mesh: Mesh | None):
    """Replicated global arrays back to ordinary (uncommitted) single-device ones."""
    if mesh is None:
        return tree
    return jax.tree.map(lambda a: jnp.asarray(np.asarray(a)), tree)


# ----------------------------------------------------------------------------- checkpoints


def _manager(ckpt_dir: str, max_to_keep: int | None = 3, create: bool = True):
    opts = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
    handlers = {"params": ocp.StandardCheckpointHandler(),
                "opt_state": ocp.StandardCheckpointHandler(),
                "meta": ocp.JsonCheckpointHandler()}
    return ocp.CheckpointManager(os.path.abspath(ckpt_dir), options=opts,
                                 item_handlers=handlers)


def _read_meta(mngr, step: int) -> dict:
    return mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]


def _config_from_dict(d: dict) -> TrainConfig:
    d = dict(d)
    # Checkpoints written before ValueNetConfig.targets existed learned g.
    d["model"] = ValueNetConfig(**{"targets": "g", **d["model"]})
    d.setdefault("symmetries", [])  # and before TrainConfig.symmetries, without them
    return TrainConfig(**d)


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
    diffs = []
    if meta.get("format") != CHECKPOINT_FORMAT:
        diffs.append(f"format: checkpoint {meta.get('format')!r}, expected "
                     f"{CHECKPOINT_FORMAT!r}")
    stored_kind = meta.get("config", {}).get("model", {}).get("targets", "g")
    want_layout = FULL_LAYOUT if stored_kind == "full" else TARGET_LAYOUT
    if meta.get("target_layout") != want_layout:
        diffs.append(f"target_layout: checkpoint {meta.get('target_layout')!r}, expected "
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


def _abstract_net(config: ValueNetConfig, feature_dim: int, dtype):
    return jax.eval_shape(lambda k: init_net(config, feature_dim, k, dtype),
                          jax.random.PRNGKey(0))


def _shapes(tree) -> dict:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(k): tuple(a.shape) for k, a in flat}


def _restore_arrays(mngr, step: int, path: str, items: dict):
    """Restore ``items`` ({name: target tree}) after checking the stored parameter shapes."""
    stored = mngr.item_metadata(step)["params"]
    stored = _shapes(getattr(stored, "tree", stored))
    want = _shapes(items["params"])
    if stored != want:
        diff = [f"{k}: stored {stored.get(k)}, architecture {want.get(k)}"
                for k in sorted(set(stored) | set(want)) if stored.get(k) != want.get(k)]
        raise CheckpointMismatchError(
            f"checkpoint {path} (epoch {step}): stored parameter shapes differ from the "
            f"architecture in its metadata: " + "; ".join(diff))
    # Restore onto this process's first device whatever device saved it (a checkpoint
    # written on a GPU must load on a CPU, and vice versa).
    local = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    items = {k: jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=local),
                             v) for k, v in items.items()}
    return mngr.restore(step, args=ocp.args.Composite(
        **{k: ocp.args.StandardRestore(v) for k, v in items.items()}))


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
    mngr = _manager(path, max_to_keep=None, create=False)
    try:
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {path}")
        meta = _read_meta(mngr, step)
        _check_meta(meta, path, model=model, feature_dim=feature_dim)
        cfg = _config_from_dict(meta["config"])
        stored_t = Normalizer.from_json(meta["targets"])
        stored_f = Normalizer.from_json(meta["features"])
        if stored_t.dim != n_targets(cfg.model):
            raise CheckpointMismatchError(f"checkpoint {path}: target normaliser has "
                                          f"dimension {stored_t.dim}, expected "
                                          f"{n_targets(cfg.model)}")
        if stored_f.dim != meta["feature_dim"]:
            raise CheckpointMismatchError(f"checkpoint {path}: feature normaliser has "
                                          f"dimension {stored_f.dim}, expected "
                                          f"{meta['feature_dim']}")
        if targets is not None:
            _check_normalizer("target", stored_t, targets, path)
        if features is not None:
            _check_normalizer("feature", stored_f, features, path)
        abstract = _abstract_net(cfg.model, meta["feature_dim"], _param_dtype(meta["dtype"]))
        net = _restore_arrays(mngr, step, path, {"params": abstract})["params"]
    finally:
        mngr.close()
    params = ValueNetParams(net=net, features=stored_f, targets=stored_t, config=cfg.model)
    return Checkpoint(params, cfg, int(meta["epoch"]), int(meta["step"]),
                      meta["dataset_hash"], meta["metrics"], path, meta.get("problem"))


# ----------------------------------------------------------------------------- metrics


def _epoch_metrics(epoch, step, train_l1, mae, mse, val_var, val_abs_mean, t_std,
                   config: ValueNetConfig | None = None):
    k = N_G if config is None else _first_block(config)
    names = FULL_NAMES if k == N_X else TARGET_NAMES
    m = {"epoch": epoch, "step": step, "train_l1": float(train_l1)}
    if mae is None:
        m.update(val_l1=float("nan"), val_rel_l1_g=float("nan"), val_rel_l1_vvv=float("nan"),
                 val_r2_g=float("nan"), val_r2_vvv=float("nan"))
        return m
    mae, mse = np.asarray(mae, np.float64), np.asarray(mse, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = np.where(val_var > 0, 1.0 - mse / val_var, np.nan)
        phys = mae * t_std  # mean |error| per component, physical units
        rel_g = phys[:k].sum() / val_abs_mean[:k].sum()
        rel_v = phys[k:].sum() / val_abs_mean[k:].sum()
    m.update(val_l1=float(mae.mean()), val_rel_l1_g=float(rel_g), val_rel_l1_vvv=float(rel_v),
             val_r2_g=float(np.nanmean(r2[:k])) if np.isfinite(r2[:k]).any() else np.nan,
             val_r2_vvv=(float(np.nanmean(r2[k:])) if np.isfinite(r2[k:]).any()
                         else float("nan")))
    m.update({f"r2_{n}": float(v) for n, v in zip(names, r2, strict=True)})
    return m


def write_metrics(log_dir: str, metrics: list[dict]) -> None:
    """``metrics.csv`` and ``metrics.json`` (one row / entry per epoch) in ``log_dir``."""
    os.makedirs(log_dir, exist_ok=True)
    with open(os.path.join(log_dir, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=1)
    if metrics:
        keys = list(dict.fromkeys(k for m in metrics for k in m))
        with open(os.path.join(log_dir, "metrics.csv"), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(metrics)


def plot_learning_curves(metrics: list[dict], path: str) -> None:
    """Train/val L1 (normalised) and validation R² of g and V^vv against epoch, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [m["epoch"] for m in metrics]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.semilogy(ep, [m["train_l1"] for m in metrics], label="train")
    a.semilogy(ep, [m["val_l1"] for m in metrics], label="validation")
    a.set(xlabel="epoch", ylabel="L1 (normalised targets)", title="loss")
    a.legend()
    b.plot(ep, [m["val_r2_g"] for m in metrics], label="g (mean over 6)")
    b.plot(ep, [m["val_r2_vvv"] for m in metrics], label="V^vv (mean over 36)")
    b.set(xlabel="epoch", ylabel="R²", title="validation R²")
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt_time(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


# ----------------------------------------------------------------------------- training


def dataset_problem(dataset) -> dict | None:
    """The dataset's recorded gait and problem settings (its manifest's ``config.problem``)
    as a :func:`vnqp.ocp.problem_record` dict, checked by a round trip through
    :func:`vnqp.ocp.configs_from_record` (unknown keys raise); None when not recorded."""
    raw = (getattr(dataset, "manifest", None) or {}).get("config", {}).get("problem")
    return None if raw is None else problem_record(*configs_from_record(raw))


def _with_symmetric_copies(cfg: TrainConfig, dataset, data: DatasetArrays, train_idx):
    """(data, rows, names): ``data`` with the symmetric copies of its training rows appended
    (raw targets), the rows to train on (train_idx, then the copies) and the symmetries
    used. Named symmetries must hold for the dataset's recorded gait and robot (ValueError
    otherwise); ``["auto"]`` takes those that do, none where the dataset records neither
    or its features are not φ's."""
    from vnqp.data.features import NUM_FEATURES
    from vnqp.data.symmetry import AUTO, augment, resolve

    auto = list(cfg.symmetries) == [AUTO]
    problem = dataset_problem(dataset)
    if problem is None or data.features.shape[1] != NUM_FEATURES:
        if auto:
            return data, train_idx, []
        raise ValueError("valuenet.symmetries needs a dataset that records its gait and robot "
                         f"(a manifest's config.problem) and has φ's {NUM_FEATURES} features")
    gait, ocp_config = configs_from_record(problem)
    syms = resolve(cfg.symmetries, gait, ocp_config.robot)
    if not syms:
        return data, train_idx, []
    n = len(data.features)
    g, V = data.targets[:, :N_G], data.targets[:, N_G:].reshape(-1, N_G, N_G)
    f2, g2, V2 = augment(data.features[train_idx], g[train_idx], V[train_idx], syms)
    k = len(train_idx)
    copies = np.concatenate([g2[k:], V2[k:].reshape(-1, N_G * N_G)], axis=1)
    data = data._replace(features=np.concatenate([data.features, f2[k:]]),
                         targets=np.concatenate([data.targets, copies]),
                         traj_id=np.concatenate([data.traj_id,
                                                 np.tile(data.traj_id[train_idx], len(syms))]))
    return (data, np.concatenate([train_idx, n + np.arange(len(syms) * k)]),
            [sym.name for sym in syms])


def _full_targets_of(dataset, symmetries=(), train_idx=None) -> np.ndarray:
    """The "full" targets [N, 156] from a dataset generated with data.store_expansion (then
    those of each symmetry's copy of the rows ``train_idx``, as appended by
    :func:`_with_symmetric_copies`)."""
    extra = getattr(dataset, "extra", None) or {}
    missing = [k for k in ("Vx1", "Vxx1", "x1") if k not in extra]
    if missing:
        raise ValueError(f"valuenet.model.targets=full needs a dataset generated with "
                         f"data.store_expansion=true (missing {missing})")
    problem = dataset_problem(dataset)
    dt = FULL_DT if problem is None else configs_from_record(problem)[1].dt
    if abs(dt - FULL_DT) > 1e-12:
        raise ValueError(f"valuenet.model.targets=full assumes the knot interval {FULL_DT} s; "
                         f"the dataset's is {dt}")
    parts = [(extra["Vx1"], extra["Vxx1"], extra["x1"], dataset.x0)]
    if symmetries:
        from vnqp.data.symmetry import get

        Vx, Vxx, x1, x0 = (np.asarray(a)[train_idx] for a in parts[0])
        for sym in map(get, symmetries):
            parts.append((*sym.expansion(Vx, Vxx), sym.state(x1), sym.state(x0)))
    y = np.concatenate([full_targets(*p) for p in parts])
    if not np.isfinite(y).all():
        raise ValueError("dataset expansion (Vx1, Vxx1, x1) contains non-finite values")
    return y


def train(cfg: TrainConfig, dataset, *,
          callback: Callable[[dict], None] | None = None) -> TrainResult:
    """Train a ValueNet on ``dataset`` (in memory; see module docstring for its fields).

    Splits by trajectory, fits the normalisers on the training split (float64, host),
    trains ``cfg.epochs`` epochs, resuming from ``cfg.ckpt_dir`` when it holds a matching
    checkpoint, saves checkpoints every ``cfg.checkpoint_every`` epochs and after the last,
    and writes ``metrics.csv``/``metrics.json``/``learning_curves.png`` to ``cfg.log_dir``.
    ``callback(metrics)`` runs after each epoch (and its checkpoint); an exception there
    stops training like a kill would. Compute dtype: float32, or float64 under x64.
    """
    cfg.validate()
    t_start = time.perf_counter()
    data = as_arrays(dataset)
    data_hash = dataset_hash(data)
    train_idx, val_idx = split_by_trajectory(data.traj_id, cfg.val_fraction, cfg.seed)
    if len(train_idx) < cfg.batch_size:
        raise ValueError(f"training split has {len(train_idx)} samples, fewer than one batch "
                         f"({cfg.batch_size})")
    # Rows trained on: the training split and its symmetric copies (after the dataset's
    # rows, so train_idx/val_idx keep indexing the dataset).
    rows, used = train_idx, []
    if cfg.symmetries:
        data, rows, used = _with_symmetric_copies(cfg, dataset, data, train_idx)
        if used and cfg.log_every and jax.process_index() == 0:
            print(f"[valuenet] training split: {len(train_idx)} samples and their copies "
                  f"under {', '.join(used)} ({len(rows)} rows)", flush=True)
    if cfg.model.targets == "full":
        data = data._replace(targets=_full_targets_of(dataset, used, train_idx))
    else:
        data = data._replace(targets=encode_targets(
            cfg.model, data.features, data.targets[:, :N_G],
            data.targets[:, N_G:].reshape(-1, N_G, N_G)))
    F = data.features.shape[1]
    dtype = jnp.asarray(0.0).dtype
    data = data._replace(features=input_features(cfg.model, np.asarray(data.features)))
    n_y = data.targets.shape[1]
    base = None
    if cfg.init_from:  # fine-tune: the base network's weights and normalisers
        base = load_checkpoint(cfg.init_from, model=cfg.model, feature_dim=F)
        t_norm, f_norm = base.params.targets, base.params.features
    else:
        t_norm = (fit_normalizer(data.targets[rows]) if cfg.model.normalize_targets
                  else Normalizer(np.zeros(n_y), np.ones(n_y)))
        f_norm = (fit_normalizer(data.features[rows]) if cfg.model.normalize_features
                  else Normalizer(np.zeros(F), np.ones(F)))
    x_tr = jnp.asarray(f_norm.normalize(data.features[rows].astype(np.float64)), dtype)
    y_tr = jnp.asarray(t_norm.normalize(data.targets[rows].astype(np.float64)), dtype)
    if len(val_idx):
        x_va = jnp.asarray(f_norm.normalize(data.features[val_idx].astype(np.float64)), dtype)
        y_va_np = t_norm.normalize(data.targets[val_idx].astype(np.float64))
        y_va = jnp.asarray(y_va_np, dtype)
        val_var = y_va_np.var(axis=0)
        val_var = np.where(val_var > 1e-24, val_var, 0.0)
        val_abs_mean = np.abs(data.targets[val_idx]).mean(axis=0)
    steps_per_epoch = len(rows) // cfg.batch_size
    lr = jnp.asarray(cfg.learning_rate, dtype)
    mesh = train_mesh(cfg.devices)
    x_tr, y_tr = _replicated((x_tr, y_tr), mesh)
    if len(val_idx):
        x_va, y_va = _replicated((x_va, y_va), mesh)
    is_main = jax.process_index() == 0  # writes logs and metrics files
    problem = dataset_problem(dataset)

    init_key, shuffle_key = jax.random.split(jax.random.PRNGKey(cfg.seed))
    net = init_net(cfg.model, F, init_key, dtype)
    if base is not None:
        net = jax.tree.map(lambda a, b: jnp.asarray(b, a.dtype), net, base.params.net)
    opt_state = _init_opt_state(net, lr)
    history: list[dict] = []
    start_epoch = 0

    mngr = None
    ckpt_path = os.path.abspath(cfg.ckpt_dir) if cfg.ckpt_dir else None
    try:
        if ckpt_path:
            mngr = _manager(ckpt_path, cfg.max_to_keep)
            latest = mngr.latest_step()
            if latest is not None:
                meta = _read_meta(mngr, latest)
                try:
                    _check_meta(meta, ckpt_path, fingerprint=cfg.fingerprint(),
                                feature_dim=F, data_hash=data_hash)
                    _check_normalizer("target", Normalizer.from_json(meta["targets"]),
                                      t_norm, ckpt_path)
                    _check_normalizer("feature", Normalizer.from_json(meta["features"]),
                                      f_norm, ckpt_path)
                except CheckpointMismatchError as e:
                    if not cfg.restart:
                        raise CheckpointMismatchError(
                            f"{e}. Use another ckpt_dir, or restart=True to discard these "
                            f"checkpoints and train from scratch") from None
                    for step in mngr.all_steps():  # only orbax's step dirs, nothing else
                        mngr.delete(step)
                    latest = None
            if latest is not None:
                resume = latest
                if latest > cfg.epochs:
                    if cfg.epochs not in mngr.all_steps():
                        raise ValueError(f"{ckpt_path} holds epoch {latest} > epochs="
                                         f"{cfg.epochs} and no checkpoint at epoch "
                                         f"{cfg.epochs}")
                    resume = cfg.epochs
                    meta = _read_meta(mngr, resume)
                out = _restore_arrays(mngr, resume, ckpt_path,
                                      {"params": net, "opt_state": opt_state})
                net, opt_state = out["params"], out["opt_state"]
                history = list(meta["metrics"])
                start_epoch = resume
                if cfg.log_every and is_main:
                    print(f"[valuenet] resuming from {ckpt_path} at epoch {resume}",
                          flush=True)

        def save(epoch: int) -> None:
            meta = {
                "format": CHECKPOINT_FORMAT, "target_layout": target_layout(cfg.model),
                "config": dataclasses.asdict(cfg), "fingerprint": cfg.fingerprint(),
                "dataset_hash": data_hash, "feature_dim": F, "dtype": jnp.dtype(dtype).name,
                "epoch": epoch, "step": epoch * steps_per_epoch,
                "steps_per_epoch": steps_per_epoch,
                "targets": t_norm.to_json(), "features": f_norm.to_json(),
                "n_train": len(rows), "n_val": len(val_idx), "symmetries_used": used,
                "val_traj": [int(t) for t in np.unique(data.traj_id[val_idx])],
                "metrics": [dict(m) for m in history],  # a copy: the save may be async
                # The dataset's gait/OCP settings (vnqp-eval checks the gait against them).
                "problem": problem,
            }
            mngr.save(epoch, args=ocp.args.Composite(
                params=ocp.args.StandardSave(net), opt_state=ocp.args.StandardSave(opt_state),
                meta=ocp.args.JsonSave(meta)), force=True)

        net, opt_state = _replicated((net, opt_state), mesh)
        run_times = []
        for epoch in range(start_epoch + 1, cfg.epochs + 1):
            t0 = time.perf_counter()
            net, opt_state, loss = _train_epoch(
                net, opt_state, x_tr, y_tr, jax.random.fold_in(shuffle_key, epoch), lr,
                config=cfg.model, batch_size=cfg.batch_size, unroll=cfg.scan_unroll, mesh=mesh)
            mae = mse = None
            if len(val_idx):
                mae, mse = _evaluate(net, x_va, y_va, config=cfg.model, mesh=mesh)
                mae, mse = np.asarray(mae), np.asarray(mse)
            loss = float(loss)
            dt = time.perf_counter() - t0
            run_times.append(dt)
            m = _epoch_metrics(epoch, epoch * steps_per_epoch, loss, mae, mse,
                               val_var if len(val_idx) else None,
                               val_abs_mean if len(val_idx) else None, t_norm.std,
                               cfg.model)
            m["epoch_time_s"] = dt
            history.append(m)
            due = epoch % cfg.checkpoint_every == 0 or epoch == cfg.epochs
            if mngr is not None and due:
                save(epoch)
            # Each write rewrites the whole history (O(epochs)): at the checkpoint or
            # progress cadence, not every epoch, so a long run is not O(epochs²).
            if cfg.log_dir and is_main and (due or (cfg.log_every and
                                                    epoch % cfg.log_every == 0)):
                write_metrics(cfg.log_dir, history)
            if cfg.log_every and is_main and (epoch % cfg.log_every == 0
                                              or epoch == cfg.epochs):
                rate = steps_per_epoch / dt
                typical = float(np.median(run_times[1:] if len(run_times) > 1 else run_times))
                print(f"[valuenet] epoch {epoch}/{cfg.epochs} train_l1 {m['train_l1']:.4f} "
                      f"val_l1 {m['val_l1']:.4f} R²(g) {m['val_r2_g']:.3f} "
                      f"R²(Vvv) {m['val_r2_vvv']:.3f} | {rate:,.0f} steps/s "
                      f"{rate * cfg.batch_size:,.0f} samples/s | "
                      f"ETA {_fmt_time(typical * (cfg.epochs - epoch))}", flush=True)
            if callback is not None:
                callback(m)
    finally:
        if mngr is not None:
            mngr.wait_until_finished()
            mngr.close()
    net, opt_state = _unreplicated((net, opt_state), mesh)
    if cfg.log_dir and is_main:
        write_metrics(cfg.log_dir, history)
        if history:
            plot_learning_curves(history, os.path.join(cfg.log_dir, "learning_curves.png"))
    params = ValueNetParams(net=net, features=f_norm, targets=t_norm, config=cfg.model)
    return TrainResult(params=params, opt_state=opt_state, metrics=history,
                       epoch=max(start_epoch, cfg.epochs), steps_per_epoch=steps_per_epoch,
                       resumed_from=start_epoch, train_index=train_idx, val_index=val_idx,
                       dataset_hash=data_hash, wall_time_s=time.perf_counter() - t_start,
                       symmetries_used=tuple(used))
