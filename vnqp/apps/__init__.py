"""The app layer: Hydra entry points (:mod:`vnqp.apps.cli`), the main job
(:mod:`vnqp.apps.pipeline`), the evaluation app (:mod:`vnqp.apps.evaluate`), sweep summaries,
Hydra callbacks, plots and the paper-claim analyses. Only this layer sees the whole config
(:mod:`vnqp.apps.config`); the numeric stages below never import it or Hydra."""
