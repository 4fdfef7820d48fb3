"""The force QP by :class:`jaxopt.BoxOSQP` (ADMM; :mod:`vnqp.qp.problem`), kept selectable
for comparison. jaxopt is no longer maintained upstream; its answers are checked against
the KKT-certified reference in tests (raw ADMM: accurate to its tolerance, not certified).
Any pyramid; derivatives come from :mod:`vnqp.qp.implicit` on the rows its duals hold."""

import jax.numpy as jnp

from vnqp.qp.problem import ForceQP, QPSolution, QPStatus, SolverOptions


def solve(qp: ForceQP, warm, opts: SolverOptions) -> QPSolution:
    """One BoxOSQP run (``warm`` is not used). Defaults: 4000 iterations, tolerance 1e-6."""
    from jaxopt import BoxOSQP

    G, h = qp.dense_rows()
    upper = jnp.where(qp.row_mask, h, jnp.inf)
    solver = BoxOSQP(tol=1e-6 if opts.tol is None else opts.tol,
                     maxiter=4000 if opts.max_iter is None else opts.max_iter,
                     check_primal_dual_infeasability=False)
    out = solver.run(params_obj=(qp.P, qp.q), params_eq=G,
                     params_ineq=(jnp.full_like(upper, -jnp.inf), upper))
    x = jnp.where(qp.var_mask, out.params.primal[0], 0.0).astype(qp.P.dtype)
    status = jnp.where(out.state.status == 1, 0, int(QPStatus.MAX_ITER)).astype(jnp.int32)
    active = (out.params.dual_eq > 0) & qp.row_mask  # multipliers of the bounds on G x
    return QPSolution(x, active, status, out.state.iter_num.astype(jnp.int32))
