"""The app layer: Hydra entry points (:mod:`vnqp.apps.cli`), the main job
(:mod:`vnqp.apps.pipeline`), the evaluation app (:mod:`vnqp.apps.evaluate`) and the
per-run analysis of the paper's experiments (:mod:`vnqp.apps.experiments`), sweep summaries,
Hydra callbacks and the figures (:mod:`vnqp.apps.plots`). Only this layer sees the whole config
(:mod:`vnqp.apps.config`); the numeric stages below never import it or Hydra."""
