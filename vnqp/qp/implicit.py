"""One implicit-derivative layer around any force-QP solver (:mod:`vnqp.qp.problem`).

The forward pass is one kernel: build the problem from the raw inputs, run the solver, clean
the result (:func:`vnqp.qp.problem.finish`); for fused solvers inside
:func:`vnqp.qp.linalg.as_one_loop` (one XLA:CPU kernel). The derivative (``custom_jvp``, so
reverse mode by transposition) differentiates the KKT system of the final active set ``A``,

    P x + q + G_Aᵀ λ = 0,   G_A x = h_A     ⇒     dx = −Z (dP x + dq),

``Z = Π − Π G_Aᵀ (G_A Π G_Aᵀ)⁻¹ G_A Π`` the reduced inverse (the solver's own where it forms
it, else :func:`vnqp.qp.active_set.reduced_inverse`), ``dP x + dq`` the JVP of the
Lagrangian gradient at fixed ``x`` and the projection's derivative from
:func:`vnqp.qp.psd.project_psd_min` where it acted. Exact where the active set does not
change; at a point where it does, the derivative with the final set held (one-sided), never
NaN. ``mu`` and ``fz_max`` (the rows) carry no derivative.
"""

from collections.abc import Callable
from functools import cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.dynamics import velocity_input_matrix
from vnqp.qp import active_set
from vnqp.qp.linalg import as_one_loop, inv3, positive_definite
from vnqp.qp.problem import ForceQPResult, Inputs, SolverOptions, build, finish, sanitise
from vnqp.qp.psd import project_psd_min


class Spec(NamedTuple):
    """A solve's static settings: the solver's ``solve(problem, warm, opts) -> QPSolution``,
    its options, the pyramid's faces, ``constrained``, whether it fuses into one loop,
    and the build's form."""

    solve: Callable
    opts: SolverOptions
    faces: int = 4
    constrained: bool = True
    fused: bool = True
    elementwise: bool = True  # the problem's build (vnqp.qp.problem.build)


def _core(spec: Spec, x: Inputs, contact, phys, warm, floor):
    """Raw inputs to (result, Z or None)."""
    qp = build(x, contact, phys, floor, spec.faces, spec.constrained, spec.elementwise)
    sol = spec.solve(qp, warm, spec.opts)
    Z = None
    if spec.opts.sensitivity:
        Z = sol.Z if sol.Z is not None else active_set.reduced_inverse(qp, sol.active)
    return finish(qp, sol), Z


@cache
def kernel(spec: Spec):
    """``_core`` for this spec, jitted once: every trace of a caller (a rollout, a vmap, a
    derivative) reuses its one trace and its batched form; XLA inlines the call."""
    if spec.fused:
        return jax.jit(lambda *args: as_one_loop(partial(_core, spec), *args))
    return jax.jit(partial(_core, spec))


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def solve(spec: Spec, x: Inputs, contact, phys, warm, floor) -> ForceQPResult:
    """The result of ``spec``'s solver on these inputs (:class:`ForceQPResult`)."""
    return kernel(spec)(x, contact, phys, warm, floor)[0]


def _zero_tangent(a):
    if jnp.issubdtype(a.dtype, jnp.inexact):
        return jnp.zeros_like(a)
    return np.zeros(a.shape, jax.dtypes.float0)


def _input_matrices(com, foot_pos, phys, var_mask):
    mass, inertia, dt, _, _ = phys
    b_f, b_0 = velocity_input_matrix(com, foot_pos, mass, inv3(inertia), dt)
    return b_f * var_mask[None, :].astype(com.dtype), b_0


@solve.defjvp
def _solve_jvp(spec, primals, tangents):
    x, contact, phys, warm, floor = primals
    dx, _, dphys, _, _ = tangents
    sens = spec._replace(opts=spec.opts._replace(sensitivity=True))
    res, Z = kernel(sens)(*primals)
    F = res.forces
    finite, (g, H, v, com, foot_pos, r) = sanitise(x)
    dg, dH, dv, dcom, dfeet, dr = (jnp.where(finite, t, 0.0) for t in dx)
    A, dA = 0.5 * (H + H.T), 0.5 * (dH + dH.T)
    projected = ~positive_definite(A, floor)
    hp, dhp = jax.jvp(lambda m: project_psd_min(m, floor)[0], (A,), (dA,))
    hp, dhp = jnp.where(projected, hp, A), jnp.where(projected, dhp, dA)
    var_mask = jnp.repeat(contact, 3)

    def lagrangian_grad(g, hp, v, com, foot_pos, r, phys):  # P F + q at fixed F
        b_f, b_0 = _input_matrices(com, foot_pos, phys, var_mask)
        return b_f.T @ (g + hp @ (v + b_0 + b_f @ F)) + r * F

    def objective(F, g, hp, v, com, foot_pos, r, phys):
        b_f, b_0 = _input_matrices(com, foot_pos, phys, var_mask)
        vn = v + b_f @ F + b_0
        return g @ vn + 0.5 * vn @ hp @ vn + 0.5 * jnp.sum(r * F * F)

    prim = (g, hp, v, com, foot_pos, r, phys)
    tang = (dg, dhp, dv, dcom, dfeet, dr, dphys)
    _, dgrad = jax.jvp(lagrangian_grad, prim, tang)
    dF = jnp.where(finite & var_mask, -(Z @ dgrad), 0.0)
    _, dobj = jax.jvp(objective, (F, *prim), (dF, *tang))
    tangent = jax.tree.map(_zero_tangent, res)._replace(forces=dF,
                                                        objective=jnp.where(finite, dobj, 0.0))
    return res, tangent
