"""Optimal control: a generic box-constrained DDP and the centroidal locomotion OCP."""

from vnqp.ocp import fused  # noqa: F401  (registers BoxDDPOptions(kernel="fused"))
from vnqp.ocp.centroidal import (
    CentroidalOCP,
    force_bounds,
    gravity_compensation,
    make_problem,
    problem_from_config,
    problem_from_plan,
    reference_state,
    solve,
    state_guess,
    trajectory_cost,
)
from vnqp.ocp.config import (
    DEFAULT_Q,
    PROBLEM_FIELDS,
    SOLVE_FIELDS,
    OCPConfig,
    configs_from_record,
    problem_record,
)
from vnqp.ocp.ddp import (
    BoxDDPOptions,
    BoxDDPSolution,
    Status,
    box_qp,
    boxddp,
    default_tolerance,
)

__all__ = [
    "BoxDDPOptions",
    "BoxDDPSolution",
    "CentroidalOCP",
    "DEFAULT_Q",
    "OCPConfig",
    "PROBLEM_FIELDS",
    "SOLVE_FIELDS",
    "Status",
    "box_qp",
    "boxddp",
    "configs_from_record",
    "default_tolerance",
    "force_bounds",
    "gravity_compensation",
    "make_problem",
    "problem_from_config",
    "problem_from_plan",
    "problem_record",
    "reference_state",
    "solve",
    "state_guess",
    "trajectory_cost",
]
