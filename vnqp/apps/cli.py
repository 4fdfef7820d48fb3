"""Hydra entry points. With :mod:`vnqp.apps.hydra_callbacks` (the sweep summary), the only
module that imports Hydra/OmegaConf.

``vnqp``: the main job (so far: batched BoxDDP solves of the configured gait, with plots and
``metrics.json`` in the run directory). ``vnqp-datagen``: dataset generation into
``<run dir>/dataset``; rerun with the same overrides to resume. ``vnqp-train
train_data=DIR``: ValueNet training from a dataset on disk. The config schema is
:class:`vnqp.apps.config.Config`, registered in Hydra's ConfigStore, so an unknown key or a wrong
type fails at start; its defaults are the schema's (the YAML files under ``vnqp/conf/`` hold
presets). Every job first calls :func:`vnqp.distributed.initialize_from_env`
(``jax.distributed`` across hosts when the environment says so; README "Scaling").
"""

import hashlib
import logging
import os
import sys
from importlib import resources

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from vnqp.apps.config import Config, EvalConfig
from vnqp.data.config import DataConfig
from vnqp.gait.config import GaitConfig
from vnqp.ocp.config import OCPConfig
from vnqp.valuenet.config import TrainConfig

# The Hydra configs ship inside the package (vnqp/conf/), so every install finds them.
CONF_DIR = str(resources.files("vnqp") / "conf")

def run_name(overrides: str) -> str:
    """A directory name from the override string: itself when short, else a readable
    prefix and a hash (file names are limited to 255 bytes); "default" when empty. Path
    separators in values (``eval.checkpoint=runs/a/checkpoints``) become ``%`` so that a
    run is one directory, not a tree (the hash is of the original string)."""
    if not overrides:
        return "default"
    name = overrides.replace(os.sep, "%")
    if len(name) <= 120:
        return name
    digest = hashlib.sha1(overrides.encode()).hexdigest()[:12]
    return f"{name[:100]}..{digest}"


OmegaConf.register_new_resolver("vnqp_run_name", run_name, replace=True)

# Orbax logs every checkpoint step through absl at INFO; Hydra's logging shows INFO.
logging.getLogger("absl").setLevel(logging.WARNING)

cs = ConfigStore.instance()
cs.store(name="config_schema", node=Config)
cs.store(group="gait", name="gait_schema", node=GaitConfig)
cs.store(group="ocp", name="ocp_schema", node=OCPConfig)
cs.store(group="data", name="data_schema", node=DataConfig)
cs.store(group="valuenet", name="valuenet_schema", node=TrainConfig)
cs.store(group="eval", name="eval_schema", node=EvalConfig)


def to_config(cfg: DictConfig) -> Config:
    """The composed Hydra config as a validated :class:`Config` (out_dir = run dir)."""
    obj = OmegaConf.to_object(cfg)
    assert isinstance(obj, Config)
    try:
        obj.out_dir = HydraConfig.get().runtime.output_dir
    except ValueError:  # composed outside a Hydra run (tests)
        pass
    return obj.validate()


def compose_config(overrides=()) -> Config:
    """The main config composed with Hydra ``overrides`` outside an app (scripts, notebooks),
    as :func:`to_config` returns it: ``compose_config(["gait=bound"])`` is the config
    ``vnqp gait=bound`` runs with."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return to_config(compose(config_name="config", overrides=list(overrides)))


def compilation_cache() -> str | None:
    """Turn on JAX's persistent compilation cache for the apps: ``$VNQP_JAX_CACHE``, else
    ``~/.cache/vnqp/jax`` (an empty ``VNQP_JAX_CACHE`` turns it off). Compiles of the same
    program (a rerun, the runs of a sweep that vary only runtime arrays) are then read back
    instead of redone. Returns the directory (None: off)."""
    import jax

    path = os.environ.get("VNQP_JAX_CACHE",
                          os.path.join(os.path.expanduser("~"), ".cache", "vnqp", "jax"))
    if not path:
        return None
    jax.config.update("jax_compilation_cache_dir", os.path.abspath(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path


def _processes(job: str, split_ok: bool = False):
    """``jax.distributed.initialize`` when the environment says so (:mod:`vnqp.distributed`,
    README "Scaling"); independent processes (no coordinator) only for ``split_ok`` jobs.
    Also turns on the persistent compilation cache (:func:`compilation_cache`)."""
    from vnqp.distributed import initialize_from_env

    compilation_cache()

    info = initialize_from_env()
    if info.mode == "independent" and not split_ok:
        raise ValueError(f"{job}: VNQP_NUM_PROCESSES/VNQP_PROCESS_ID without VNQP_COORDINATOR "
                         "split only vnqp-datagen; set VNQP_COORDINATOR=host:port for a "
                         "jax.distributed run")
    return info


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def _main(cfg: DictConfig) -> None:
    from vnqp.apps import pipeline

    _processes("vnqp")
    metrics = pipeline.run(to_config(cfg))
    print(pipeline.summary(metrics))
    print(f"outputs in {os.path.abspath(to_config(cfg).out_dir)}")


def main() -> None:
    _main()


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def _datagen(cfg: DictConfig) -> None:
    from vnqp.data import generate

    info = _processes("vnqp-datagen", split_ok=True)
    c = to_config(cfg)
    out = os.path.join(c.out_dir, "dataset")
    ds = generate(c.data, c.gait, c.ocp, out_dir=out, process_index=info.index,
                  process_count=info.count)
    print(f"{len(ds)} samples in {os.path.abspath(out)}")


def datagen() -> None:
    """``vnqp-datagen``: generate a dataset into ``<run dir>/dataset`` (resumable)."""
    _datagen()


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def _train(cfg: DictConfig) -> None:
    from vnqp.apps import pipeline
    from vnqp.data import load_dataset

    _processes("vnqp-train")
    c = to_config(cfg)
    if not c.train_data:
        raise ValueError("vnqp-train needs train_data=<dataset dir> (written by vnqp-datagen)")
    metrics = pipeline.train_and_evaluate(c, load_dataset(c.train_data))
    print(pipeline.summary_train(metrics))


def train() -> None:
    """``vnqp-train train_data=DIR``: train the ValueNet; rerun the same command to resume."""
    _train()


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def _evaluate(cfg: DictConfig) -> None:
    from vnqp.apps import evaluate as ev

    _processes("vnqp-eval")
    c = to_config(cfg)
    metrics = ev.run(c)
    print(ev.summary(metrics))
    print(f"outputs in {os.path.abspath(c.out_dir)}")


def evaluate() -> None:
    """``vnqp-eval eval.checkpoint=DIR``: run the closed-loop scenario ``eval.*`` (metrics.json,
    plots; run directories under outputs/vnqp-eval/, multirun/vnqp-eval/)."""
    if not any(a.startswith("hydra.job.name=") for a in sys.argv[1:]):
        sys.argv.append("hydra.job.name=vnqp-eval")
    _evaluate()


if __name__ == "__main__":  # python -m vnqp.apps.cli (the main job)
    main()
