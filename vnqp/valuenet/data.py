"""What training sees of a dataset: its arrays, the split by trajectory, the targets the net
regresses, the symmetric copies of the training split, and the fitted normalisers.

Data (duck-typed, numpy or jax arrays): ``features`` [N, F], ``g`` [N, 6], ``Vvv`` [N, 6, 6],
``traj_id`` [N] (long-trajectory id) and ``manifest_hash: str`` ("" allowed: the arrays are
then hashed); optionally ``manifest`` (its ``config.problem`` names the gait and robot),
``extra`` and ``x0`` (for ``targets="full"``). Trajectories, not samples, are split into
train/validation, so neighbouring knots of one trajectory never sit on both sides.
"""

import hashlib
from typing import NamedTuple

import numpy as np

from vnqp.ocp.config import configs_from_record, problem_record
from vnqp.valuenet.config import TrainConfig
from vnqp.valuenet.model import FULL_DT, N_G, encode_targets, full_targets, input_features
from vnqp.valuenet.normalizer import Normalizer, fit_normalizer


class DatasetArrays(NamedTuple):
    """The arrays train() uses, as numpy: features [N, F], targets [N, 42], traj_id [N]."""

    features: np.ndarray
    targets: np.ndarray
    traj_id: np.ndarray
    manifest_hash: str


class TrainingData(NamedTuple):
    """A dataset prepared for :func:`vnqp.valuenet.train` (host, float64, normalised).

    ``x_train`` [R, F], ``y_train`` [R, T]: the rows trained on (the training split, then its
    symmetric copies); ``x_val`` [N_val, F], ``y_val`` [N_val, T] (None without a validation
    split) with ``val_var`` (per-component variance of ``y_val``, 0 where constant) and
    ``val_abs_mean`` (mean |target| in physical units) for the metrics. ``train_index``,
    ``val_index``: sample indices into the dataset. ``base_net``: the ``init_from`` net's
    variables (None: a fresh start).
    """

    x_train: np.ndarray
    y_train: np.ndarray
    x_val: np.ndarray | None
    y_val: np.ndarray | None
    val_var: np.ndarray | None
    val_abs_mean: np.ndarray | None
    features: Normalizer
    targets: Normalizer
    train_index: np.ndarray
    val_index: np.ndarray
    val_traj: np.ndarray
    symmetries_used: tuple
    dataset_hash: str
    problem: dict | None
    feature_dim: int
    base_net: dict | None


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


def dataset_problem(dataset) -> dict | None:
    """The dataset's recorded gait and problem settings (its manifest's ``config.problem``)
    as a :func:`vnqp.ocp.problem_record` dict, checked by a round trip through
    :func:`vnqp.ocp.configs_from_record` (unknown keys raise); None when not recorded."""
    raw = (getattr(dataset, "manifest", None) or {}).get("config", {}).get("problem")
    return None if raw is None else problem_record(*configs_from_record(raw))


def with_symmetric_copies(cfg: TrainConfig, dataset, data: DatasetArrays, train_idx):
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


def full_targets_of(dataset, symmetries=(), train_idx=None) -> np.ndarray:
    """The "full" targets [N, 156] from a dataset generated with data.store_expansion (then
    those of each symmetry's copy of the rows ``train_idx``, as appended by
    :func:`with_symmetric_copies`)."""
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


def prepare(cfg: TrainConfig, dataset, *, log: bool = False) -> TrainingData:
    """Split ``dataset`` by trajectory, append the training split's symmetric copies, encode
    the targets (``cfg.model.targets``), fit the normalisers on the rows trained on (or take
    the ``cfg.init_from`` net's) and normalise both splits (host, float64)."""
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
        data, rows, used = with_symmetric_copies(cfg, dataset, data, train_idx)
        if used and log:
            print(f"[valuenet] training split: {len(train_idx)} samples and their copies "
                  f"under {', '.join(used)} ({len(rows)} rows)", flush=True)
    if cfg.model.targets == "full":
        y = full_targets_of(dataset, used, train_idx)
    else:
        y = encode_targets(cfg.model, data.features, data.targets[:, :N_G],
                           data.targets[:, N_G:].reshape(-1, N_G, N_G))
    F = data.features.shape[1]
    x = input_features(cfg.model, np.asarray(data.features)).astype(np.float64)
    base_net = None
    if cfg.init_from:  # fine-tune: the base network's weights and normalisers
        from vnqp.valuenet.checkpoint import load_checkpoint

        base = load_checkpoint(cfg.init_from, model=cfg.model, feature_dim=F)
        t_norm, f_norm, base_net = base.params.targets, base.params.features, base.params.net
    else:
        t_norm = (fit_normalizer(y[rows]) if cfg.model.normalize_targets
                  else Normalizer(np.zeros(y.shape[1]), np.ones(y.shape[1])))
        f_norm = fit_normalizer(x[rows])
    x_va = y_va = val_var = val_abs_mean = None
    if len(val_idx):
        x_va = f_norm.normalize(x[val_idx])
        y_va = t_norm.normalize(y[val_idx].astype(np.float64))
        val_var = y_va.var(axis=0)
        val_var = np.where(val_var > 1e-24, val_var, 0.0)
        val_abs_mean = np.abs(y[val_idx]).mean(axis=0)
    return TrainingData(
        x_train=f_norm.normalize(x[rows]), y_train=t_norm.normalize(y[rows].astype(np.float64)),
        x_val=x_va, y_val=y_va, val_var=val_var, val_abs_mean=val_abs_mean,
        features=f_norm, targets=t_norm, train_index=train_idx, val_index=val_idx,
        val_traj=np.unique(data.traj_id[val_idx]), symmetries_used=tuple(used),
        dataset_hash=data_hash, problem=dataset_problem(dataset), feature_dim=F,
        base_net=base_net)
