"""One-step box/friction force QP of the ValueNetQP controller (paper eq.
"min_qp_min_final", DESIGN §6).

With the learned value expansion ``g`` [6], ``H`` [6, 6] of the next velocity
``v' = v + B^F F + B^0`` (:func:`vnqp.dynamics.velocity_input_matrix`)::

    min_F  gᵀv' + ½ v'ᵀ H̃ v' + ½ Fᵀ diag(r) F          H̃ = project_psd(H, psd_floor)
    s.t.   |F_x,i| ≤ μ F_z,i,  |F_y,i| ≤ μ F_z,i,  0 ≤ F_z,i ≤ fz_max     (feet in contact)
           F_i = 0                                                   (feet in swing)

i.e. ``min ½ Fᵀ P F + qᵀ F`` with ``P = B_Fᵀ H̃ B_F + diag(r)`` and
``q = B_Fᵀ (g + H̃ (v + B^0))`` [12]. Swing feet are pinned by masking (identity block in
``P``, zero in ``q``, rows off), so every instance has the same shapes and ``vmap`` applies.
``F = 0`` is always feasible: no instance is infeasible.
"""

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from vnqp.dynamics import velocity_input_matrix
from vnqp.ocp.config import OCPConfig
from vnqp.qp.linalg import as_one_loop, inv3, matmul
from vnqp.qp.psd import project_psd_min
from vnqp.qp.solvers import (
    LAPACK,
    LOOPS,
    ROWS_PER_FOOT,
    QPStatus,
    _eq_solve,
    _ipm_forward_ops,
    constraint_rows,
    default_tol,
    pyramid_rows,
    solve_ipm,
    solve_jaxopt,
    solve_unconstrained,
)

SOLVERS = ("ipm", "ipm_lapack", "jaxopt")
_OCP = OCPConfig()  # the knot interval, force bound and weight the value is learned with


def _robot_inertia():
    from vnqp.robot import solo12_constants

    return jnp.asarray(solo12_constants().inertia)


@struct.dataclass
class ForceQPParams:
    """Parameters of the force QP (a pytree; ``constrained``, ``solver``, ``max_iter`` and
    ``tol`` are static).

    Attributes:
      mass: total mass [kg]; inertia: [3, 3] world-frame inertia about the CoM [kg m²];
      dt: knot interval of the learned value [s] (default: the OCP's, ``OCPConfig().dt``);
      mu: friction coefficient; fz_max: normal-force bound [N]; r: force weight, scalar or
      [12] (defaults: the OCP's);
      psd_floor: eigenvalue floor of the projection of ``H``;
      constrained: False drops friction, unilateral and fz bounds (ablation);
      solver: ``"ipm"`` (default, interior point + active-set polish; on CPU fused into one
        XLA kernel, on other backends the same as ``"ipm_lapack"``), ``"ipm_lapack"`` (the
        same algorithm on ``jnp.linalg`` calls: the previous implementation, slower for a
        single CPU solve, 3-8x faster for vmapped CPU batches of 4096) or ``"jaxopt"``;
      max_iter: iteration cap (None: 30 for ipm, 4000 for jaxopt);
      tol: stopping tolerance (None: per dtype, :func:`vnqp.qp.solvers.default_tol`).
    """

    mass: float = 2.5
    inertia: jax.Array = struct.field(default_factory=_robot_inertia)  # Solo12's
    dt: float = _OCP.dt
    mu: float = 0.6
    fz_max: float = _OCP.fz_max
    r: jax.Array | float = _OCP.r
    psd_floor: float = 1e-6
    constrained: bool = struct.field(pytree_node=False, default=True)
    solver: str = struct.field(pytree_node=False, default="ipm")
    max_iter: int | None = struct.field(pytree_node=False, default=None)
    tol: float | None = struct.field(pytree_node=False, default=None)


class ForceQPResult(NamedTuple):
    """Result of :func:`solve_force_qp`.

    Attributes:
      forces: [12] world-frame foot forces, exactly 0 for swing feet.
      status: int32 bit set of :class:`QPStatus` (0 = SOLVED).
      violation: max constraint violation of ``forces`` [N] (0 when unconstrained).
      iterations: solver iterations (int32).
      objective: gᵀv' + ½v'ᵀH̃v' + ½FᵀRF at ``forces`` (with the projected H̃).
    """

    forces: jax.Array
    status: jax.Array
    violation: jax.Array
    iterations: jax.Array
    objective: jax.Array


class ForceQP(NamedTuple):
    """Dense QP data: P [12, 12], q [12], G [24, 12], h [24], row_mask [24], B_F [6, 12],
    B_0 [6], H [6, 6] (projected), foot mask [12], smallest eigenvalue of ½(H + Hᵀ)
    before the projection."""

    P: jax.Array
    q: jax.Array
    G: jax.Array
    h: jax.Array
    row_mask: jax.Array
    B_F: jax.Array
    B_0: jax.Array
    H: jax.Array
    var_mask: jax.Array
    h_min_eig: jax.Array


def build_force_qp(g, H, v, com, foot_pos, contact, params: ForceQPParams) -> ForceQP:
    """Assemble the dense QP. g [6], H [6, 6], v [6], com [3], foot_pos [4, 3], contact [4]."""
    dtype = g.dtype
    Hp, h_min = project_psd_min(H, jnp.asarray(params.psd_floor, dtype))
    r = jnp.broadcast_to(jnp.asarray(params.r, dtype), (12,))
    phys = _physical(params, dtype)
    return _assemble(g, Hp, v, com, foot_pos, contact, r, phys)._replace(
        h_min_eig=jax.lax.stop_gradient(h_min))


def _physical(params: ForceQPParams, dtype):
    """(mass, inertia [3, 3], dt, mu, fz_max) of ``params`` as arrays of ``dtype``."""
    return tuple(jnp.asarray(getattr(params, k), dtype)
                 for k in ("mass", "inertia", "dt", "mu", "fz_max"))


def _assemble(g, Hp, v, com, foot_pos, contact, r, phys) -> ForceQP:
    """The dense QP from the projected Hessian Hp [6, 6] (``h_min_eig`` left at 0)."""
    mass, inertia, dt, mu, fz_max = phys
    dtype = g.dtype
    b_f, b_0 = velocity_input_matrix(com, foot_pos, mass, inv3(inertia), dt)
    var_mask = jnp.repeat(contact, 3)
    b_f = b_f * var_mask[None, :].astype(dtype)
    P = matmul(b_f.T, matmul(Hp, b_f)) + jnp.diag(r)
    pair = var_mask[:, None] & var_mask[None, :]
    P = jnp.where(pair, P, jnp.eye(12, dtype=dtype))
    P = 0.5 * (P + P.T)
    q = b_f.T @ (g + Hp @ (v + b_0))
    G, h = constraint_rows(mu, fz_max, dtype)
    row_mask = jnp.repeat(contact, ROWS_PER_FOOT)
    return ForceQP(P, q, G, h, row_mask, b_f, b_0, Hp, var_mask, jnp.zeros((), dtype))


def qp_objective(forces, g, Hp, v, b_f, b_0, r):
    """gᵀv' + ½v'ᵀ Hp v' + ½Fᵀdiag(r)F with v' = v + B_F F + B_0; forces [12] -> scalar."""
    vn = v + b_f @ forces + b_0
    return g @ vn + 0.5 * vn @ Hp @ vn + 0.5 * jnp.sum(r * forces * forces)


def _finite(*xs):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in xs]))


# --------------------------------------------------------------- fused default path ("ipm")
# Forward: everything after the eigendecomposition of H (problem assembly, interior point,
# polish, status, objective) runs inside one `as_one_loop`, i.e. one XLA:CPU kernel. Backward
# (custom VJP): implicit differentiation on the final active set, then the VJP of the
# assembly by ordinary autodiff.


def _fused_core(static, g, Hp, v, com, foot_pos, r, contact, phys, finite, projected):
    max_iter, tol = static
    qp = _assemble(g, Hp, v, com, foot_pos, contact, r, phys)
    d = jnp.where(qp.var_mask, r, 1.0)
    sol, fac = _ipm_forward_ops(qp.P, qp.q, qp.G, qp.h, qp.row_mask, phys[3], (qp.B_F, qp.H, d),
                                max_iter, tol, LOOPS)
    forces = jnp.where(finite & qp.var_mask, sol.x, 0.0)
    violation = jnp.max(jnp.where(qp.row_mask, pyramid_rows(phys[3]).apply(forces) - qp.h,
                                  -jnp.inf), initial=0.0)
    status = sol.status | jnp.where(projected, int(QPStatus.H_PROJECTED), 0)
    status = jnp.where(jnp.any(contact), status, int(QPStatus.NO_CONTACT))
    status = jnp.where(finite, status, int(QPStatus.NONFINITE_INPUT)).astype(jnp.int32)
    violation = jnp.where(finite, violation, 0.0).astype(g.dtype)
    objective = qp_objective(forces, g, qp.H, v, qp.B_F, qp.B_0, r)
    return ForceQPResult(forces, status, violation, sol.iterations, objective), fac


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def _fused_solve(static, g, Hp, v, com, foot_pos, r, contact, phys, finite, projected):
    return as_one_loop(partial(_fused_core, static), g, Hp, v, com, foot_pos, r, contact, phys,
                       finite, projected)[0]


def _fused_fwd(static, *args):
    res, fac = as_one_loop(partial(_fused_core, static), *args)
    return res, (args, res.forces, fac)


def _fused_bwd(static, saved, ct):
    (g, Hp, v, com, foot_pos, r, contact, phys, finite, projected), x, fac = saved

    def pq_obj(g, Hp, v, com, foot_pos, r, phys):
        qp = _assemble(g, Hp, v, com, foot_pos, contact, r, phys)
        return qp.P, qp.q, qp_objective(x, g, qp.H, v, qp.B_F, qp.B_0, r)

    (P, q, _), vjp = jax.vjp(pq_obj, g, Hp, v, com, foot_pos, r, phys)
    live = finite.astype(x.dtype)
    ct_obj = live * ct.objective
    # forces: dF/dθ through the active-set KKT (∂obj/∂F = P F + q, folded into x̄)
    xbar = live * jnp.where(jnp.repeat(contact, 3), ct.forces + ct_obj * (P @ x + q), 0.0)
    u, _ = _eq_solve(fac, -xbar, jnp.zeros(fac.Ga.shape[0], x.dtype), LOOPS)
    grads = vjp((-jnp.outer(u, x), -u, ct_obj))
    return (*grads[:6], None, grads[6], None, None)


_fused_solve.defvjp(_fused_fwd, _fused_bwd)


def solve_force_qp(
    g, H, v, com, foot_pos, contact, params: ForceQPParams, solver: str | None = None
) -> ForceQPResult:
    """Solve the one-step force QP for one robot (``vmap`` for a batch; ``jit``-able).

    Args:
      g: [6] value gradient w.r.t. v'; H: [6, 6] value Hessian (any square matrix; it is
        symmetrised and its eigenvalues clamped at ``params.psd_floor``); v: [6] = [ċ, ω];
        com: [3]; foot_pos: [4, 3]; contact: [4] bool; params: :class:`ForceQPParams`;
      solver: overrides ``params.solver`` (static under jit).

    Returns:
      :class:`ForceQPResult`. NaN/inf anywhere in the inputs gives zero forces and
      ``NONFINITE_INPUT``; the output is always finite. Differentiable (reverse mode) in
      g, H, v, r, com and foot_pos where the active set does not change.
    """
    solver = params.solver if solver is None else solver
    if solver not in SOLVERS:
        raise ValueError(f"unknown force-QP solver {solver!r}; choose from {SOLVERS}")
    if solver == "ipm" and jax.default_backend() != "cpu":
        # The fused loop-based path is a CPU latency design; on GPU the batched LAPACK-style
        # (cuSOLVER) factorisations of the previous implementation are kept.
        solver = "ipm_lapack"
    g, H, v = jnp.asarray(g), jnp.asarray(H), jnp.asarray(v)
    dtype = jnp.result_type(g, H, v, com, foot_pos, jnp.float32)
    g, H, v = g.astype(dtype), H.astype(dtype), v.astype(dtype)
    com, foot_pos = jnp.asarray(com, dtype), jnp.asarray(foot_pos, dtype)
    r = jnp.broadcast_to(jnp.asarray(params.r, dtype), (12,))
    contact = jnp.asarray(contact).astype(bool)
    finite = _finite(g, H, v, com, foot_pos, r)
    # Sanitise (where-guarded so that neither values nor gradients become NaN).
    g = jnp.where(finite, g, 0.0)
    H = jnp.where(finite, H, jnp.eye(6, dtype=dtype))
    v = jnp.where(finite, v, 0.0)
    com = jnp.where(finite, com, 0.0)
    foot_pos = jnp.where(finite, foot_pos, 0.0)
    r = jnp.where(finite, r, 1.0)
    params = params.replace(r=r)
    if solver == "ipm" and params.constrained:
        Hp, h_min = project_psd_min(H, jnp.asarray(params.psd_floor, dtype))
        projected = jax.lax.stop_gradient(h_min) < params.psd_floor
        tol = default_tol(dtype) if params.tol is None else params.tol
        max_iter = 30 if params.max_iter is None else params.max_iter
        return _fused_solve((max_iter, tol), g, Hp, v, com, foot_pos, r, contact,
                            _physical(params, dtype), finite, projected)
    qp = build_force_qp(g, H, v, com, foot_pos, contact, params)

    la = LAPACK if solver == "ipm_lapack" else LOOPS
    if not params.constrained:
        forces = jnp.where(qp.var_mask, solve_unconstrained(qp.P, qp.q, la), 0.0)
        status = jnp.zeros((), jnp.int32)
        iterations = jnp.zeros((), jnp.int32)
        violation = jnp.zeros((), dtype)
    else:
        mu = jnp.asarray(params.mu, dtype)
        if solver in ("ipm", "ipm_lapack"):
            tol = default_tol(dtype) if params.tol is None else params.tol
            max_iter = 30 if params.max_iter is None else params.max_iter
            d = jnp.where(qp.var_mask, r, 1.0)
            factors = (qp.B_F, qp.H, d)
            sol = solve_ipm(qp.P, qp.q, qp.G, qp.h, qp.row_mask, mu, factors, max_iter, tol, la)
        else:
            tol = 1e-6 if params.tol is None else params.tol
            max_iter = 4000 if params.max_iter is None else params.max_iter
            sol = solve_jaxopt(qp.P, qp.q, qp.G, qp.h, qp.row_mask, mu, max_iter, tol)
        forces = jnp.where(qp.var_mask, sol.x, 0.0)
        status, iterations = sol.status, sol.iterations
        violation = jnp.max(
            jnp.where(qp.row_mask, qp.G @ forces - qp.h, -jnp.inf), initial=0.0
        ).astype(dtype)

    projected = qp.h_min_eig < params.psd_floor
    status = status | jnp.where(projected, int(QPStatus.H_PROJECTED), 0)
    status = jnp.where(jnp.any(contact), status, int(QPStatus.NO_CONTACT))
    status = jnp.where(finite, status, int(QPStatus.NONFINITE_INPUT)).astype(jnp.int32)
    forces = jnp.where(finite & qp.var_mask, forces, 0.0)
    violation = jnp.where(finite, violation, 0.0)
    objective = qp_objective(forces, g, qp.H, v, qp.B_F, qp.B_0, r)
    return ForceQPResult(forces, status, violation, iterations, objective)
