"""Closed loop: the one-step QP controller on the centroidal model (``centroidal_loop``) and
on Solo12 in MJX (``wholebody``: controller; ``mjx_loop``: rollout and metrics; import those
modules directly, so that ``import vnqp.sim`` does not load MJX)."""

from vnqp.sim.centroidal_loop import (
    ControllerState,
    StepLog,
    controller_step,
    ddp_source,
    init_controller,
    initial_command,
    plan_from,
    ramp_command,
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
    "initial_command",
    "plan_from",
    "ramp_command",
    "rollout",
    "tracking_metrics",
    "valuenet_source",
]
