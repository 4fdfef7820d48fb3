"""One-step force QP (DESIGN §6): PSD projection, problem build, solvers, and a re-usable
single-robot solver object (:class:`ForceQPSolver`)."""

from vnqp.qp.force_qp import (
    SOLVERS,
    ForceQP,
    ForceQPParams,
    ForceQPResult,
    build_force_qp,
    qp_objective,
    solve_force_qp,
)
from vnqp.qp.psd import project_psd
from vnqp.qp.single import ForceQPSolver
from vnqp.qp.solvers import QPStatus, constraint_rows, solve_ipm, solve_jaxopt

__all__ = [
    "SOLVERS",
    "ForceQP",
    "ForceQPParams",
    "ForceQPResult",
    "ForceQPSolver",
    "QPStatus",
    "build_force_qp",
    "constraint_rows",
    "project_psd",
    "qp_objective",
    "solve_force_qp",
    "solve_ipm",
    "solve_jaxopt",
]
