"""``solve_force_qp``: the force QP of one robot (:mod:`vnqp.qp.problem`) by a solver chosen by
name, behind the one derivative layer (:mod:`vnqp.qp.implicit`).

Warm start (default solver ``"active_set"``): pass the previous control step's
``result.active`` as ``active0``; it changes the iteration count, never the answer::

    res = solve_force_qp(g, H, v, com, feet, contact, params, active0=prev.active)
"""

import warnings

import jax
import jax.numpy as jnp

from vnqp.qp import active_set, implicit, interior_point, jaxopt_backend
from vnqp.qp.problem import (
    NV,
    ForceQPParams,
    ForceQPResult,
    Inputs,
    SolverOptions,
    check_faces,
    physical,
)

#: name -> (the solver's ``solve``, fused into one loop, elementwise build)
_SOLVERS = {"active_set": (active_set.solve, True, True),
            "ipm": (interior_point.solve, True, False),
            "ipm_lapack": (interior_point.solve_lapack, False, False),
            "jaxopt": (jaxopt_backend.solve, False, False)}
SOLVERS = tuple(_SOLVERS)
#: the one friction pyramid a solver is limited to (the others: any even number of faces)
_ONLY_FACES = {"ipm": 4, "ipm_lapack": 4}


def check_solver(solver: str, faces: int | None = None) -> None:
    """ValueError naming an unknown solver, or a pyramid of ``faces`` it does not solve
    (None: no pyramid, the unconstrained QP)."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown force-QP solver {solver!r}; choose from {SOLVERS}")
    only = _ONLY_FACES.get(solver, faces)
    if faces is not None and faces != only:
        raise ValueError(f"solver {solver!r} solves the {only}-face pyramid only, got faces="
                         f"{faces}; use solver='active_set' or 'jaxopt'")


def _solver_name(params: ForceQPParams, solver: str | None) -> str:
    """The solver to run (ValueError naming an unknown one). The unconstrained ablation is
    the active set's closed form; ``"ipm"`` off the CPU runs on LAPACK (cuSOLVER)."""
    solver = params.solver if solver is None else solver
    check_solver(solver, params.faces if params.constrained else None)
    on_cpu = jax.default_backend() == "cpu"
    if solver == "ipm_lapack" and on_cpu:
        warnings.warn("solver='ipm_lapack' on CPU: its vmapped solve hangs in some calls at "
                      "large batches (docs/results.md, 'A hang of the batched interior point "
                      "on CPU'); 'active_set' is faster there", RuntimeWarning, stacklevel=3)
    if not params.constrained:
        return "active_set"
    return "ipm_lapack" if solver == "ipm" and not on_cpu else solver


def solve_force_qp(g, H, v, com, foot_pos, contact, params: ForceQPParams,
                   solver: str | None = None, active0=None) -> ForceQPResult:
    """Solve the one-step force QP for one robot (``vmap`` for a batch; ``jit``-able).

    Args:
      g: [6] value gradient w.r.t. v'; H: [6, 6] value Hessian (any square matrix; it is
        symmetrised and its eigenvalues clamped at ``params.psd_floor``); v: [6] = [ċ, ω];
        com: [3]; foot_pos: [4, 3]; contact: [4] bool; params: :class:`ForceQPParams`;
      solver: overrides ``params.solver`` (static under jit);
      active0: optional [4R] bool warm start (``"active_set"`` only): rows of the layout
        expected to hold, typically the previous step's ``result.active`` (any pattern).

    Returns:
      :class:`ForceQPResult`. NaN/inf anywhere in the inputs gives zero forces and
      ``NONFINITE_INPUT``; the output is always finite. Forward- and reverse-mode
      differentiable in g, H, v, r, com, foot_pos, mass, inertia and dt
      (:mod:`vnqp.qp.implicit`).
    """
    fn, fused, elementwise = _SOLVERS[_solver_name(params, solver)]
    dtype = jnp.result_type(g, H, v, com, foot_pos, jnp.float32)
    x = Inputs(*(jnp.asarray(a).astype(dtype) for a in (g, H, v, com, foot_pos)),
               jnp.broadcast_to(jnp.asarray(params.r, dtype), (NV,)))
    spec = implicit.Spec(fn, SolverOptions(params.max_iter, params.tol, params.fallback),
                         check_faces(params.faces), params.constrained, fused, elementwise)
    warm = None if active0 is None else jnp.asarray(active0, bool)
    return implicit.solve(spec, x, jnp.asarray(contact).astype(bool), physical(params, dtype),
                          warm, jnp.asarray(params.psd_floor, dtype))
