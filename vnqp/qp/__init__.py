"""One-step force QP (DESIGN §6): the problem and its row layout (:mod:`vnqp.qp.problem`),
solvers behind one signature (active set, interior point, jaxopt), one implicit-derivative
layer, and a re-usable single-robot solver object (:class:`ForceQPSolver`)."""

from vnqp.qp.force_qp import SOLVERS, solve_force_qp
from vnqp.qp.problem import (
    ForceQP,
    ForceQPParams,
    ForceQPResult,
    QPSolution,
    QPStatus,
    foot_rows,
)
from vnqp.qp.psd import project_psd
from vnqp.qp.single import ForceQPSolver

__all__ = [
    "SOLVERS",
    "ForceQP",
    "ForceQPParams",
    "ForceQPResult",
    "ForceQPSolver",
    "QPSolution",
    "QPStatus",
    "foot_rows",
    "project_psd",
    "solve_force_qp",
]
