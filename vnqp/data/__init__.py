"""Dataset generation (DESIGN §4): features, value targets, batched warm-started solves,
sharded resumable storage."""

from vnqp.data.dataset import (
    CorruptDatasetError,
    Dataset,
    generate,
    load_dataset,
    save_dataset,
)
from vnqp.data.features import FEATURE_NAMES, NUM_FEATURES, features, value_targets
from vnqp.data.generate import DataConfig, Problem, config_hash, device_map, sample_long

__all__ = [
    "FEATURE_NAMES",
    "NUM_FEATURES",
    "CorruptDatasetError",
    "DataConfig",
    "Dataset",
    "Problem",
    "config_hash",
    "device_map",
    "features",
    "generate",
    "load_dataset",
    "sample_long",
    "save_dataset",
    "value_targets",
]
