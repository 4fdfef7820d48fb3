"""Hydra entry points. The only module that imports Hydra/OmegaConf.

``vnqp``: the main job (so far: batched BoxDDP solves of the configured gait, with plots and
``metrics.json`` in the run directory). The config schema is :class:`vnqp.config.Config`,
registered in Hydra's ConfigStore, so an unknown key or a wrong type fails at start.
"""

import os

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from vnqp.config import Config, GaitConfig, OCPConfig

CONF_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "conf")

cs = ConfigStore.instance()
cs.store(name="config_schema", node=Config)
cs.store(group="gait", name="gait_schema", node=GaitConfig)
cs.store(group="ocp", name="ocp_schema", node=OCPConfig)


def to_config(cfg: DictConfig) -> Config:
    """The composed Hydra config as a validated :class:`Config` (out_dir = run dir)."""
    obj = OmegaConf.to_object(cfg)
    assert isinstance(obj, Config)
    try:
        obj.out_dir = HydraConfig.get().runtime.output_dir
    except ValueError:  # composed outside a Hydra run (tests)
        pass
    return obj.validate()


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def _main(cfg: DictConfig) -> None:
    from vnqp import pipeline

    metrics = pipeline.run(to_config(cfg))
    print(pipeline.summary(metrics))
    print(f"outputs in {os.path.abspath(to_config(cfg).out_dir)}")


def main() -> None:
    _main()


if __name__ == "__main__":
    main()
