"""The one numeric entry of an evaluation: a scenario on a plant under the controller, with
its per-robot metrics and the logs of its first robots.

:func:`evaluate` is pure (jit it; pass a ValueNet's weights as an argument of the jitted
function, as :mod:`vnqp.apps.evaluate` does, so that they are not compiled in as constants);
:func:`results` turns its output into numpy per-robot metrics
(:func:`vnqp.sim.metrics.finalize`).
"""

from typing import NamedTuple

import jax
import numpy as np

from vnqp.sim.controller import ControllerParams
from vnqp.sim.metrics import Accumulators, finalize
from vnqp.sim.rollout import Log, RolloutConfig, rollout
from vnqp.sim.scenario import Scenario
from vnqp.sim.sources import ValueSource


class Evaluation(NamedTuple):
    """acc: the rollout's full-rate accumulators [N]; log: :class:`vnqp.sim.rollout.Log` of
    the first ``log_robots`` robots [b, T_log, ...] (``t`` [T_log])."""

    acc: Accumulators
    log: Log


def evaluate(plant, params: ControllerParams, source: ValueSource, scenario: Scenario,
             config: RolloutConfig, *, aux0=None, log_robots: int | None = None) -> Evaluation:
    """Run ``scenario`` on ``plant`` (each robot on its own model fields where
    ``scenario.plant`` has them) with the controller ``params`` fed by ``source``
    (:func:`vnqp.sim.rollout.rollout`); keep the logs of the first ``log_robots`` robots
    (None: all). ``config.metrics`` must be on."""
    if not config.metrics:
        raise ValueError("evaluate needs RolloutConfig(metrics=True): its results are the "
                         "metrics")
    res = rollout(plant, params, source, scenario, config, aux0)
    n = scenario.num_robots if log_robots is None else min(log_robots, scenario.num_robots)
    log = jax.tree.map(lambda a: a[:n], res.log._replace(t=None))
    return Evaluation(res.acc, log._replace(t=res.log.t))


def results(ev: Evaluation) -> tuple[dict, Log]:
    """(per-robot metrics {name: [N]} numpy, the log as numpy)."""
    return finalize(ev.acc), jax.tree.map(np.asarray, ev.log)
