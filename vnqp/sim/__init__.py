"""The closed loop (DESIGN §7): one controller (:mod:`vnqp.sim.controller`), value sources
(:mod:`vnqp.sim.sources`), plants behind one interface (:mod:`vnqp.sim.plants`: the
centroidal model; :mod:`vnqp.sim.mjx_plant`: a robot in MJX), one scenario
(:mod:`vnqp.sim.scenario`: also the randomised one, :class:`ScenarioConfig`), one rollout
(:mod:`vnqp.sim.rollout`), its evaluation (:func:`evaluate`, :mod:`vnqp.sim.evaluation`),
one metrics module (:mod:`vnqp.sim.metrics`) and the differentiable objective
(:mod:`vnqp.sim.tuning`).
Import the MJX plant directly, so that ``import vnqp.sim`` does not load MJX."""

from vnqp.sim.controller import (
    ControllerConfig,
    ControllerParams,
    ControllerState,
    Estimate,
    Output,
    SensorModel,
    controller_params,
    init,
    ramp_command,
    step,
)
from vnqp.sim.evaluation import Evaluation, evaluate, results
from vnqp.sim.metrics import FALL_HEIGHT, FALL_TILT, finalize, tabulate
from vnqp.sim.plants import CentroidalPlant
from vnqp.sim.rollout import Log, RolloutConfig, RolloutResult, make_rollout, rollout
from vnqp.sim.scenario import Scenario, ScenarioConfig, make_scenario
from vnqp.sim.sources import (
    SourceInput,
    ValueSource,
    ddp_source,
    held,
    tracking_source,
    valuenet_source,
)

__all__ = [
    "FALL_HEIGHT",
    "FALL_TILT",
    "CentroidalPlant",
    "ControllerConfig",
    "ControllerParams",
    "ControllerState",
    "Estimate",
    "Evaluation",
    "Log",
    "Output",
    "RolloutConfig",
    "RolloutResult",
    "Scenario",
    "ScenarioConfig",
    "SensorModel",
    "SourceInput",
    "ValueSource",
    "controller_params",
    "ddp_source",
    "evaluate",
    "finalize",
    "held",
    "init",
    "make_rollout",
    "make_scenario",
    "ramp_command",
    "results",
    "rollout",
    "step",
    "tabulate",
    "tracking_source",
    "valuenet_source",
]
