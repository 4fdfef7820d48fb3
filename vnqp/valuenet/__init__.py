"""ValueNet (DESIGN §5): MLP φ → (g, V^vv), normalisers, training, orbax checkpoints.

One concept per module: ``model`` (the MLP, targets, predict), ``normalizer``, ``data``
(what training sees of a dataset), ``training`` (the loop), ``checkpoint`` (format, save,
restore, resume), ``metrics`` (per-epoch metrics and log files), ``committed`` (the nets
shipped with the package).

Public API::

    cfg = TrainConfig(model=ValueNetConfig(width=256, depth=3, activation="tanh"))
    result = train(cfg, dataset)           # dataset: .features .g .Vvv .traj_id .manifest_hash
    g, Vvv = predict(result.params, phi)   # phi [..., F] -> [..., 6], [..., 6, 6] symmetric
    ckpt = load_checkpoint(ckpt_dir, model=cfg.model)   # ckpt.params for predict
"""

from vnqp.valuenet.checkpoint import Checkpoint, CheckpointMismatchError, load_checkpoint
from vnqp.valuenet.config import TrainConfig, ValueNetConfig
from vnqp.valuenet.data import as_arrays, dataset_hash, split_by_trajectory
from vnqp.valuenet.metrics import plot_learning_curves, write_metrics
from vnqp.valuenet.model import (
    N_TARGETS,
    TARGET_LAYOUT,
    ValueNetModel,
    ValueNetParams,
    init_net,
    make_predict,
    pack_targets,
    predict,
    unpack_targets,
)
from vnqp.valuenet.normalizer import Normalizer, fit_normalizer
from vnqp.valuenet.training import TrainResult, train

__all__ = [
    "N_TARGETS",
    "TARGET_LAYOUT",
    "Checkpoint",
    "CheckpointMismatchError",
    "Normalizer",
    "TrainConfig",
    "TrainResult",
    "ValueNetConfig",
    "ValueNetModel",
    "ValueNetParams",
    "as_arrays",
    "dataset_hash",
    "fit_normalizer",
    "init_net",
    "load_checkpoint",
    "make_predict",
    "pack_targets",
    "plot_learning_curves",
    "predict",
    "split_by_trajectory",
    "train",
    "unpack_targets",
    "write_metrics",
]
