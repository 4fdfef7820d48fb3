"""Closed loop: the one-step QP controller on the centroidal model (MJX Solo12 to come)."""

from vnqp.sim.centroidal_loop import (
    ControllerState,
    StepLog,
    controller_step,
    ddp_source,
    init_controller,
    plan_from,
    rollout,
    tracking_metrics,
    valuenet_source,
)

__all__ = [
    "ControllerState",
    "StepLog",
    "controller_step",
    "ddp_source",
    "init_controller",
    "plan_from",
    "rollout",
    "tracking_metrics",
    "valuenet_source",
]
