"""Optimal control: a generic box-constrained DDP and the centroidal locomotion OCP."""

from vnqp.ocp.centroidal import (
    CentroidalOCP,
    force_bounds,
    gravity_compensation,
    make_problem,
    problem_from_plan,
    reference_state,
    solve,
    trajectory_cost,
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
    "Status",
    "box_qp",
    "boxddp",
    "default_tolerance",
    "force_bounds",
    "gravity_compensation",
    "make_problem",
    "problem_from_plan",
    "reference_state",
    "solve",
    "trajectory_cost",
]
