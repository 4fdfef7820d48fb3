"""Hydra callbacks (configured in vnqp/conf/config.yaml under ``hydra.callbacks``).

:class:`SweepSummary` writes the sweep table (:func:`vnqp.apps.sweep.summarize`) into the sweep
directory when a multirun ends. Besides :mod:`vnqp.apps.cli`, the only module importing Hydra.
"""

import logging

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

log = logging.getLogger(__name__)


class SweepSummary(Callback):
    """``on_multirun_end``: ``summary.csv`` and ``summary.md`` in ``hydra.sweep.dir``."""

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        from vnqp.apps.sweep import summarize

        sweep_dir = str(config.hydra.sweep.dir)
        try:
            out = summarize(sweep_dir)
        except Exception as e:  # a broken table must not fail a finished sweep
            log.warning(f"sweep summary of {sweep_dir} failed: {e!r}; rerun it with "
                        f"`python -m vnqp.apps.sweep {sweep_dir}`")
            return
        log.info(f"sweep summary of {out['runs']} runs: {out['markdown']}, {out['csv']}")
