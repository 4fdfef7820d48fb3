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
``F = 0`` is always feasible: no instance is infeasible (for ``fz_max ≥ 0``, ``r > 0``).

Warm start (default solver ``"active_set"``): pass the previous control step's
``result.active`` as ``active0``; it changes the iteration count, never the answer::

    res = solve_force_qp(g, H, v, com, feet, contact, params, active0=prev.active)
"""

import warnings
from functools import cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vnqp.dynamics import velocity_input_matrix
from vnqp.dynamics.centroidal import GRAVITY
from vnqp.ocp.config import OCPConfig
from vnqp.qp import active_set
from vnqp.qp.linalg import as_one_loop, inv3, matmul, vany, vdot, vsum
from vnqp.qp.psd import project_psd_jacobi, project_psd_min
from vnqp.qp.solvers import (
    LAPACK,
    LOOPS,
    ROWS_PER_FOOT,
    QPStatus,
    _clip_to_pyramid,
    _eq_solve,
    _ipm_forward_ops,
    constraint_rows,
    default_tol,
    pyramid_rows,
    solve_ipm,
    solve_jaxopt,
    solve_unconstrained,
)

SOLVERS = ("active_set", "ipm", "ipm_lapack", "jaxopt")
_OCP = OCPConfig()  # the knot interval, force bound and weight the value is learned with


def _robot_inertia():
    from vnqp.robot import solo12_constants

    return jnp.asarray(solo12_constants().inertia)


@struct.dataclass
class ForceQPParams:
    """Parameters of the force QP (a pytree; ``constrained``, ``solver``, ``max_iter``,
    ``tol`` and ``fallback`` are static).

    Attributes:
      mass: total mass [kg]; inertia: [3, 3] world-frame inertia about the CoM [kg m²];
      dt: knot interval of the learned value [s] (default: the OCP's, ``OCPConfig().dt``);
      mu: friction coefficient; fz_max: normal-force bound [N]; r: force weight, scalar or
      [12] (defaults: the OCP's);
      psd_floor: eigenvalue floor of the projection of ``H``;
      constrained: False drops friction, unilateral and fz bounds (ablation);
      solver: ``"active_set"`` (default: dual active-set method, :mod:`vnqp.qp.active_set`;
        one fused XLA kernel per solve on CPU, the same code vmapped elsewhere; warm-started
        by ``solve_force_qp(..., active0=)``; a solve its certificate rejects is redone in
        the careful mode, see ``fallback``), ``"ipm"`` (interior point + active-set polish;
        on CPU fused into one XLA kernel, on other backends the same as ``"ipm_lapack"``),
        ``"ipm_lapack"`` (the interior point on ``jnp.linalg`` calls; on CPU it warns: its
        vmapped solve hangs in some calls at batch 4096 under jaxlib 0.10.2) or
        ``"jaxopt"``;
      max_iter: iteration cap (None: 40 rows added + dropped for active_set, 30 for ipm,
        4000 for jaxopt);
      tol: stopping tolerance (None: per dtype, :func:`vnqp.qp.active_set.default_tol`,
        :func:`vnqp.qp.solvers.default_tol`);
      fallback: ``"active_set"`` only: re-solve an uncertified solve in the careful mode
        (:mod:`vnqp.qp.active_set`); under ``vmap`` it then runs for the whole batch (about
        7x fewer solves/s on CPU), so batched callers that accept an uncertified status on
        ill-conditioned float32 problems may pass False.
    """

    mass: float = 2.5
    inertia: jax.Array = struct.field(default_factory=_robot_inertia)  # Solo12's
    dt: float = _OCP.dt
    mu: float = 0.6
    fz_max: float = _OCP.fz_max
    r: jax.Array | float = _OCP.r
    psd_floor: float = 1e-6
    constrained: bool = struct.field(pytree_node=False, default=True)
    solver: str = struct.field(pytree_node=False, default="active_set")
    max_iter: int | None = struct.field(pytree_node=False, default=None)
    tol: float | None = struct.field(pytree_node=False, default=None)
    fallback: bool = struct.field(pytree_node=False, default=True)


class ForceQPResult(NamedTuple):
    """Result of :func:`solve_force_qp`.

    Attributes:
      forces: [12] world-frame foot forces, exactly 0 for swing feet.
      status: int32 bit set of :class:`QPStatus` (0 = SOLVED).
      violation: max constraint violation of ``forces`` [N] (0 when unconstrained).
      iterations: solver iterations (int32; for ``"active_set"`` rows added + dropped).
      objective: gᵀv' + ½v'ᵀH̃v' + ½FᵀRF at ``forces`` (with the projected H̃).
      active: [24] bool rows of :func:`constraint_rows` held as equalities at the solution,
        the warm start (``active0``) of the next control step.
    """

    forces: jax.Array
    status: jax.Array
    violation: jax.Array
    iterations: jax.Array
    objective: jax.Array
    active: jax.Array | None = None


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


def _input_matrix(com, foot_pos, mass, inertia_inv, dt):
    """:func:`vnqp.dynamics.velocity_input_matrix` (B_F [6, 12], B_0 [6]) in elementwise
    form: ``I⁻¹ [a]ₓ`` written out column by column instead of four 3×3 ``dot``s (each a
    separate op on XLA:CPU); equal up to round-off (tests/test_qp.py checks)."""
    a = foot_pos - com
    i = inertia_inv
    cols = [a[:, 2, None] * i[None, :, 1] - a[:, 1, None] * i[None, :, 2],  # I⁻¹ (a × e_x)
            a[:, 0, None] * i[None, :, 2] - a[:, 2, None] * i[None, :, 0],
            a[:, 1, None] * i[None, :, 0] - a[:, 0, None] * i[None, :, 1]]
    ang = jnp.stack(cols, axis=2).transpose(1, 0, 2).reshape(3, 12)
    lin = jnp.tile(jnp.eye(3, dtype=com.dtype) / mass, (1, 4))
    b_0 = jnp.zeros(6, com.dtype).at[2].set(-GRAVITY)
    return dt * jnp.concatenate([lin, ang], axis=0), dt * b_0


def _assemble(g, Hp, v, com, foot_pos, contact, r, phys, elementwise=False) -> ForceQP:
    """The dense QP from the projected Hessian Hp [6, 6] (``h_min_eig`` left at 0).
    ``elementwise``: B_F and P from unrolled elementwise products (the active-set kernel's
    choice; same values up to round-off)."""
    mass, inertia, dt, mu, fz_max = phys
    dtype = g.dtype
    b_matrix = _input_matrix if elementwise else velocity_input_matrix
    b_f, b_0 = b_matrix(com, foot_pos, mass, inv3(inertia), dt)
    var_mask = jnp.repeat(contact, 3)
    b_f = b_f * var_mask[None, :].astype(dtype)
    P = matmul(b_f.T, matmul(Hp, b_f, elementwise), elementwise) + jnp.diag(r)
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
    """True when every entry of ``xs`` is finite: one sum of ``x·0`` (0 for finite x, NaN for
    NaN/inf; no overflow), one reduction where ``all(isfinite)`` per array is one each."""
    return vsum(jnp.concatenate([jnp.ravel(x) for x in xs]) * 0.0) == 0.0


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
    active = sol.active & qp.row_mask & finite
    return ForceQPResult(forces, status, violation, sol.iterations, objective, active), fac


@cache
def _kernel(core, static):
    """``core`` (``_fused_core`` or ``_as_core``) with these static settings as one fused
    kernel, jitted once: every trace of a caller (a rollout, a vmap, a derivative) then
    reuses its one trace and its batched form instead of tracing the solver again (seconds
    each on a CPU); XLA inlines the call, so the compiled code is the same."""
    return jax.jit(lambda *args: as_one_loop(partial(core, static), *args))


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def _fused_solve(static, g, Hp, v, com, foot_pos, r, contact, phys, finite, projected):
    return _kernel(_fused_core, static)(g, Hp, v, com, foot_pos, r, contact, phys, finite,
                                        projected)[0]


def _fused_fwd(static, *args):
    res, fac = _kernel(_fused_core, static)(*args)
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


# ------------------------------------------------------ fused active-set path ("active_set")
# Forward: input check and sanitising, the PD test of ½(H + Hᵀ) (and, where it fails, the
# Jacobi projection), problem assembly, dual active-set solve, polish, status and objective
# in one `as_one_loop` (one XLA:CPU kernel, no custom call). Derivatives (custom JVP, hence
# also VJP by transposition): dF = −Z (dP F + dq) with the reduced inverse Z of the final
# working set, dP F + dq from the JVP of the Lagrangian gradient P F + q at fixed F, and the
# projection's derivative from `project_psd_min` (eigh, outside the kernel) where it acted.


class _ASStatic(NamedTuple):
    max_iter: int
    tol: float
    n_refine: int
    fallback: bool = True
    with_sens: bool = False


def _as_static(params: ForceQPParams, dtype) -> _ASStatic:
    """The active-set kernel's static settings from ``params`` (defaults: 40 adds + drops,
    the dtype's tolerance, one refinement step)."""
    tol = active_set.default_tol(dtype) if params.tol is None else params.tol
    max_iter = 40 if params.max_iter is None else params.max_iter
    return _ASStatic(max_iter, tol, 1, params.fallback)


def _sanitise(g, H, v, com, foot_pos, r):
    """(finite, inputs with non-finite ones replaced by a harmless instance)."""
    finite = _finite(g, H, v, com, foot_pos, r)
    eye = jnp.eye(6, dtype=H.dtype)
    return finite, (jnp.where(finite, g, 0.0), jnp.where(finite, H, eye),
                    jnp.where(finite, v, 0.0), jnp.where(finite, com, 0.0),
                    jnp.where(finite, foot_pos, 0.0), jnp.where(finite, r, 1.0))


def _as_core(static: _ASStatic, g, H, v, com, foot_pos, r, contact, phys, active0, floor):
    """The kernel: raw inputs to (result, Z)."""
    finite, (g, H, v, com, foot_pos, r) = _sanitise(g, H, v, com, foot_pos, r)
    A = 0.5 * (H + H.T)
    pd = active_set.positive_definite(A, floor)
    hp = project_psd_jacobi(A, floor, skip=pd)
    qp = _assemble(g, hp, v, com, foot_pos, contact, r, phys, elementwise=True)
    d = jnp.where(qp.var_mask, r, 1.0)
    b_f = qp.B_F
    mu, fz_max = phys[3], phys[4]
    factors = (b_f, hp, d, g, v + qp.B_0)
    sol = active_set.solve_active_set(
        qp.P, qp.q, contact, mu, fz_max, factors, active0, max_iter=static.max_iter,
        tol=static.tol, n_refine=static.n_refine,
        careful_fallback=static.fallback, with_sensitivity=static.with_sens)
    forces = _clip_to_pyramid(sol.x, qp.row_mask, mu, fz_max)
    forces = jnp.where(finite & qp.var_mask, forces, 0.0)
    violation = active_set.max_violation(forces, contact, mu, fz_max)
    failed = jnp.where(sol.iterations >= static.max_iter, int(QPStatus.MAX_ITER),
                       int(QPStatus.POLISH_FAILED))
    status = jnp.where(sol.certified, 0, failed)
    status = status | jnp.where(pd, 0, int(QPStatus.H_PROJECTED))
    status = jnp.where(vany(contact), status, int(QPStatus.NO_CONTACT))
    status = jnp.where(finite, status, int(QPStatus.NONFINITE_INPUT)).astype(jnp.int32)
    violation = jnp.where(finite, violation, 0.0).astype(g.dtype)
    vn = v + qp.B_0 + b_f @ forces
    objective = vdot(g, vn) + 0.5 * vdot(vn, hp @ vn) + 0.5 * vdot(r * forces, forces)
    active = active_set.rows_to_24(sol.active) & qp.row_mask
    return ForceQPResult(forces, status, violation, sol.iterations, objective, active), sol.Z


def _as_primal(static, g, H, v, com, foot_pos, r, contact, phys, active0, floor):
    """(result, Z) from one fused kernel."""
    return _kernel(_as_core, static)(g, H, v, com, foot_pos, r, contact, phys, active0,
                                     floor)


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def _as_solve(static, g, H, v, com, foot_pos, r, contact, phys, active0, floor):
    return _as_primal(static, g, H, v, com, foot_pos, r, contact, phys, active0, floor)[0]


def _zero_tangent(x):
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(x.shape, jax.dtypes.float0)


@_as_solve.defjvp
def _as_solve_jvp(static, primals, tangents):
    g, H, v, com, foot_pos, r, contact, phys, active0, floor = primals
    dg, dH, dv, dcom, dfeet, dr, _, dphys, _, _ = tangents
    res, Z = _as_primal(static._replace(with_sens=True), *primals)
    x = res.forces
    finite, (g, H, v, com, foot_pos, r) = _sanitise(g, H, v, com, foot_pos, r)
    dg, dH, dv, dcom, dfeet, dr = (jnp.where(finite, t, 0.0)
                                   for t in (dg, dH, dv, dcom, dfeet, dr))
    A, dA = 0.5 * (H + H.T), 0.5 * (dH + dH.T)
    projected = ~active_set.positive_definite(A, floor)
    hp, dhp = jax.jvp(lambda m: project_psd_min(m, floor)[0], (A,), (dA,))
    hp, dhp = jnp.where(projected, hp, A), jnp.where(projected, dhp, dA)
    var_mask = jnp.repeat(contact, 3)

    def b_matrices(com, foot_pos, phys):
        mass, inertia, dt, _, _ = phys
        b_f, b_0 = velocity_input_matrix(com, foot_pos, mass, inv3(inertia), dt)
        return b_f * var_mask[None, :].astype(x.dtype), b_0

    def lagrangian_grad(g, hp, v, com, foot_pos, r, phys):  # P x + q at fixed x
        b_f, b_0 = b_matrices(com, foot_pos, phys)
        return b_f.T @ (g + hp @ (v + b_0 + b_f @ x)) + r * x

    _, dgrad = jax.jvp(lagrangian_grad, (g, hp, v, com, foot_pos, r, phys),
                       (dg, dhp, dv, dcom, dfeet, dr, dphys))
    dx = jnp.where(finite & var_mask, -(Z @ dgrad), 0.0)

    def objective(x, g, hp, v, com, foot_pos, r, phys):
        b_f, b_0 = b_matrices(com, foot_pos, phys)
        return qp_objective(x, g, hp, v, b_f, b_0, r)

    _, dobj = jax.jvp(objective, (x, g, hp, v, com, foot_pos, r, phys),
                      (dx, dg, dhp, dv, dcom, dfeet, dr, dphys))
    tangent = jax.tree.map(_zero_tangent, res)._replace(forces=dx,
                                                        objective=jnp.where(finite, dobj, 0.0))
    return res, tangent


def solve_force_qp(
    g, H, v, com, foot_pos, contact, params: ForceQPParams, solver: str | None = None,
    active0=None,
) -> ForceQPResult:
    """Solve the one-step force QP for one robot (``vmap`` for a batch; ``jit``-able).

    Args:
      g: [6] value gradient w.r.t. v'; H: [6, 6] value Hessian (any square matrix; it is
        symmetrised and its eigenvalues clamped at ``params.psd_floor``); v: [6] = [ċ, ω];
        com: [3]; foot_pos: [4, 3]; contact: [4] bool; params: :class:`ForceQPParams`;
      solver: overrides ``params.solver`` (static under jit);
      active0: optional [24] bool warm start for ``"active_set"``: rows of
        :func:`constraint_rows` expected to hold, typically the previous control step's
        ``result.active`` (any pattern is accepted; it changes the iteration count, never
        the answer). Ignored by the other solvers.

    Returns:
      :class:`ForceQPResult`. NaN/inf anywhere in the inputs gives zero forces and
      ``NONFINITE_INPUT``; the output is always finite. Differentiable in g, H, v, r, com
      and foot_pos (and mass, inertia, dt) where the active set does not change
      (``"active_set"``: forward and reverse mode, custom JVP; the others: reverse mode); at
      a point where it changes, the derivative with the final active set held (one-sided),
      never NaN. ``mu`` and ``fz_max`` carry no derivative.
    """
    solver = params.solver if solver is None else solver
    if solver not in SOLVERS:
        raise ValueError(f"unknown force-QP solver {solver!r}; choose from {SOLVERS}")
    if solver == "ipm" and jax.default_backend() != "cpu":
        # The fused loop-based path is a CPU latency design; on GPU the batched LAPACK-style
        # (cuSOLVER) factorisations of the previous implementation are kept.
        solver = "ipm_lapack"
    elif solver == "ipm_lapack" and jax.default_backend() == "cpu":
        warnings.warn("solver='ipm_lapack' on CPU: under jaxlib 0.10.2 its vmapped solve "
                      "hangs in some calls at batch 4096 (docs/results.md, 'A hang of the "
                      "batched interior point on CPU'); 'active_set' (fallback=False for "
                      "large batches) is faster there", RuntimeWarning, stacklevel=2)
    g, H, v = jnp.asarray(g), jnp.asarray(H), jnp.asarray(v)
    dtype = jnp.result_type(g, H, v, com, foot_pos, jnp.float32)
    g, H, v = g.astype(dtype), H.astype(dtype), v.astype(dtype)
    com, foot_pos = jnp.asarray(com, dtype), jnp.asarray(foot_pos, dtype)
    r = jnp.broadcast_to(jnp.asarray(params.r, dtype), (12,))
    contact = jnp.asarray(contact).astype(bool)
    if solver == "active_set" and params.constrained:
        static = _as_static(params, dtype)
        a0 = None if active0 is None else active_set.rows_from_24(active0)
        return _as_solve(static, g, H, v, com, foot_pos, r, contact, _physical(params, dtype),
                         a0, jnp.asarray(params.psd_floor, dtype))
    finite = _finite(g, H, v, com, foot_pos, r)
    # Sanitise (where-guarded so that neither values nor gradients become NaN).
    g = jnp.where(finite, g, 0.0)
    H = jnp.where(finite, H, jnp.eye(6, dtype=dtype))
    v = jnp.where(finite, v, 0.0)
    com = jnp.where(finite, com, 0.0)
    foot_pos = jnp.where(finite, foot_pos, 0.0)
    r = jnp.where(finite, r, 1.0)
    params = params.replace(r=r)
    if solver == "active_set":
        solver = "ipm"  # unconstrained ablation: the shared closed form below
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
        active = jnp.zeros(24, bool)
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
        active = sol.active & qp.row_mask & finite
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
    return ForceQPResult(forces, status, violation, iterations, objective, active)
