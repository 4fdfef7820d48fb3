"""The dataset (DESIGN §4): features φ and value targets, the batched warm-started solves,
the on-disk format and the resumable, sharded generation driver.

    config.py    DataConfig (JAX-free) and the dataset's hash
    features.py  φ (its layout as named slices, PHI) and the value targets
    symmetry.py  the half turn and mirrors that map a sample onto another (training copies)
    solves.py    sampling and the batched BoxDDP solves (long problems, shards of short ones)
    store.py     Dataset, the directory format (shards, manifests, checksums), load/save
    generate.py  generate(data, gait, ocp, out_dir): one driver for any number of processes
"""

from vnqp.data.config import DataConfig, config_hash, data_from_record
from vnqp.data.features import (
    FEATURE_NAMES,
    NUM_FEATURES,
    PHI,
    FeatureLayout,
    features,
    value_targets,
)
from vnqp.data.generate import generate
from vnqp.data.solves import device_map, sample_long
from vnqp.data.store import CorruptDatasetError, Dataset, load_dataset, save_dataset

__all__ = [
    "FEATURE_NAMES",
    "NUM_FEATURES",
    "PHI",
    "CorruptDatasetError",
    "DataConfig",
    "Dataset",
    "FeatureLayout",
    "config_hash",
    "data_from_record",
    "device_map",
    "features",
    "generate",
    "load_dataset",
    "sample_long",
    "save_dataset",
    "value_targets",
]
