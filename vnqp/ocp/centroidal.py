"""The centroidal locomotion OCP (DESIGN §3) as a plug-in of the generic BoxDDP.

Cost ``l_t = ½ (x_t − x̂_t)ᵀ Q (x_t − x̂_t) + ½ u_tᵀ R u_t``, terminal
``½ (x_T − x̂_T)ᵀ Q_f (x_T − x̂_T)``, diagonal ``Q = diag(q)``, ``Q_f = diag(q_final)``,
``R = diag(r)``; dynamics :func:`vnqp.dynamics.centroidal_dynamics` with the foot positions
of knot ``t``; bounds ``u_lb_t ≤ u_t ≤ u_ub_t`` (see :func:`force_bounds`).
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vnqp.dynamics import (
    GRAVITY,
    NU,
    NX,
    CentroidalParams,
    centroidal_dynamics,
    skew,
    velocity_input_matrix,
)
from vnqp.gait import FootPlan, Gait, plan_footholds
from vnqp.ocp import ddp as _ddp
from vnqp.ocp.config import OCPConfig
from vnqp.ocp.ddp import BoxDDPOptions, BoxDDPSolution, boxddp
from vnqp.robot import robot_constants, solo12_constants


class CentroidalOCP(NamedTuple):
    """One centroidal OCP (a pytree; stack along a leading axis for a batch).

    Attributes:
      mass: [] total mass [kg]. inertia: [3, 3] world inertia about the CoM.
      dt: [] knot interval [s]. foot_pos: [T, 4, 3]. contact: [T, 4] bool.
      x_ref: [T+1, 12] reference states. q, q_final, r: [12] diagonal weights.
      u_lb, u_ub: [T, 12] force bounds.
    """

    mass: jax.Array
    inertia: jax.Array
    dt: jax.Array
    foot_pos: jax.Array
    contact: jax.Array
    x_ref: jax.Array
    q: jax.Array
    q_final: jax.Array
    r: jax.Array
    u_lb: jax.Array
    u_ub: jax.Array

    @property
    def horizon(self) -> int:
        return self.foot_pos.shape[-3]


class _Params(NamedTuple):
    ocp: CentroidalOCP
    inertia_inv: jax.Array


def _dynamics(x, u, t, p: _Params):
    o = p.ocp
    return centroidal_dynamics(x, u, CentroidalParams(o.mass, p.inertia_inv, o.foot_pos[t], o.dt))


def _cost(x, u, t, p: _Params):
    dx = x - p.ocp.x_ref[t]
    return 0.5 * jnp.sum(p.ocp.q * dx * dx) + 0.5 * jnp.sum(p.ocp.r * u * u)


def _terminal_cost(x, p: _Params):
    dx = x - p.ocp.x_ref[-1]
    return 0.5 * jnp.sum(p.ocp.q_final * dx * dx)


def _knot(x, u, t, p: _Params) -> _ddp.Quadratization:
    """The model's and cost's derivatives at knot t in closed form (what automatic
    differentiation gives, :func:`vnqp.ocp.ddp.auto_derivatives`): ``∂c'/∂ċ = ∂α'/∂ω =
    dt I``, ``∂ω'/∂c = dt I⁻¹ [Σ F_i]ₓ``; ``∂v'/∂F`` is the model's velocity input
    matrix (:func:`vnqp.dynamics.velocity_input_matrix`); the cost is diagonal."""
    o = p.ocp
    dtype, dt = u.dtype, o.dt
    eye3 = jnp.eye(3, dtype=dtype)
    fx = jnp.eye(NX, dtype=dtype).at[0:3, 6:9].set(dt * eye3).at[3:6, 9:12].set(dt * eye3)
    fx = fx.at[9:12, 0:3].set(dt * p.inertia_inv @ skew(jnp.sum(u.reshape(4, 3), axis=0)))
    b_f, _ = velocity_input_matrix(x[0:3], o.foot_pos[t], o.mass, p.inertia_inv, dt)
    fu = jnp.zeros((NX, NU), dtype).at[6:12, :].set(b_f)
    return _ddp.Quadratization(
        fx=fx, fu=fu, lx=o.q * (x - o.x_ref[t]), lu=o.r * u, lxx=jnp.diag(o.q),
        luu=jnp.diag(o.r), lux=jnp.zeros((NU, NX), dtype))


def _terminal(x, p: _Params):
    return p.ocp.q_final * (x - p.ocp.x_ref[-1]), jnp.diag(p.ocp.q_final)


def _contract(vx_next, x, u, t, p: _Params):
    """Hessians of ``vx_next · f(x, u)``: only ω' is not affine, ``μ · Σ (r_i − c) × F_i``
    with ``μ = dt I⁻ᵀ vx_next[ω]``, whose only second derivative is ``∂²/∂c ∂F_i = [μ]ₓ``."""
    mu = p.ocp.dt * p.inertia_inv.T @ vx_next[9:12]
    hux = jnp.zeros((NU, NX), x.dtype).at[:, 0:3].set(jnp.tile(skew(mu).T, (4, 1)))
    return jnp.zeros((NX, NX), x.dtype), hux, jnp.zeros((NU, NU), x.dtype)


def _patterns() -> tuple[np.ndarray, np.ndarray]:
    """Where :func:`_knot`'s ``fx`` and ``fu`` can be non-zero: ``fx`` is the identity, the
    two ``dt I`` blocks and ``∂ω'/∂c``; ``fu`` has its six velocity rows, the linear ones
    ``dt/m`` on each foot's own axis."""
    fx = np.eye(NX, dtype=bool)
    fx[0:3, 6:9] = fx[3:6, 9:12] = np.eye(3, dtype=bool)
    fx[9:12, 0:3] = True
    fu = np.zeros((NX, NU), bool)
    fu[6:9] = np.tile(np.eye(3, dtype=bool), (1, 4))
    fu[9:12] = True
    return fx, fu


DERIVATIVES = _ddp.Derivatives(knot=_knot, terminal=_terminal, contract=_contract,
                               fx_pattern=_patterns()[0], fu_pattern=_patterns()[1])


def force_bounds(contact, fz_max, f_xy_max):
    """Box bounds from contact flags: stance ``|F_x|, |F_y| ≤ f_xy_max``, ``0 ≤ F_z ≤ fz_max``;
    swing ``F = 0``. contact [..., 4] -> (u_lb, u_ub) [..., 12]."""
    c = jnp.asarray(contact, bool)[..., None]
    dtype = jnp.result_type(float)
    ub = jnp.asarray([f_xy_max, f_xy_max, fz_max], dtype)
    lb = jnp.asarray([-f_xy_max, -f_xy_max, 0.0], dtype)
    shape = c.shape[:-2] + (NU,)
    u_ub = jnp.where(c, ub, 0.0).reshape(shape)
    u_lb = jnp.where(c, lb, 0.0).reshape(shape)
    return u_lb, u_ub


def gravity_compensation(contact, mass):
    """Weight shared equally by the stance feet: contact [T, 4] -> us [T, 12]."""
    c = jnp.asarray(contact).astype(jnp.result_type(float))
    fz = mass * GRAVITY * c / jnp.maximum(jnp.sum(c, axis=-1, keepdims=True), 1.0)
    f = jnp.zeros(c.shape + (3,), c.dtype).at[..., 2].set(fz)
    return f.reshape(c.shape[:-1] + (NU,))


def reference_state(v_cmd, horizon: int, com_height, dtype=None):
    """``x̂ = [0, 0, h, 0, 0, 0, v_x, v_y, 0, 0, 0, 0]`` at every knot: [T+1, 12]."""
    v = jnp.asarray(v_cmd, dtype)
    x = jnp.zeros(NX, v.dtype).at[2].set(com_height).at[6].set(v[0]).at[7].set(v[1])
    return jnp.broadcast_to(x, (horizon + 1, NX))


def make_problem(gait: Gait, x0, v_cmd, ocp: OCPConfig, *, horizon: int | None = None,
                 phase=0.0, shoulders=None, robot=None) -> CentroidalOCP:
    """A locomotion OCP from state ``x0`` [12] under command ``v_cmd`` [2] with every
    setting of ``ocp`` (jit/vmap-able).

    Footholds come from the Raibert pattern generator along the planned CoM
    (:func:`vnqp.gait.plan_footholds`) from gait ``phase`` [cycles], over ``horizon`` knots
    (None: ``ocp.horizon(gait)``) of ``ocp.dt``; then :func:`vnqp.ocp.problem_from_config`.
    ``robot`` (:class:`vnqp.robot.RobotConstants`; None: ``ocp.robot``'s) gives the mass,
    inertia and, unless ``shoulders`` [4, 3] is given, the neutral footholds relative to the
    CoM (``nominal_feet``).
    """
    if not isinstance(ocp, OCPConfig):
        raise TypeError(f"make_problem(gait, x0, v_cmd, ocp): ocp must be an OCPConfig, got "
                        f"{type(ocp).__name__} (pass the horizon as horizon=)")
    robot = robot_constants(ocp.robot) if robot is None else robot
    if shoulders is None:
        shoulders = robot.nominal_feet
    horizon = ocp.horizon(gait) if horizon is None else horizon
    x0 = jnp.asarray(x0)
    plan = plan_footholds(gait, phase, x0[0:3], x0[6:9], jnp.asarray(v_cmd, x0.dtype),
                          shoulders, horizon, ocp.dt)
    return problem_from_config(plan, v_cmd, ocp, robot=robot, dtype=x0.dtype)


def problem_from_plan(plan: FootPlan, v_cmd, *, mass, inertia, dt, q, q_final, r, fz_max,
                      f_xy_max, com_height, dtype=None) -> CentroidalOCP:
    """The OCP over a foothold plan (horizon = the plan's), reference ``x̂`` from ``v_cmd``,
    from the problem's numbers one by one (``mass``/``inertia`` None: Solo12's); ``q``,
    ``q_final``, ``r``: scalars or [12]. Use :func:`vnqp.ocp.problem_from_config`, which
    takes the settings whole; this is its array-level body."""
    if mass is None or inertia is None:
        robot = solo12_constants()
        mass = robot.mass if mass is None else mass
        inertia = robot.inertia if inertia is None else inertia
    dtype = dtype or plan.foot_pos.dtype
    horizon = plan.foot_pos.shape[0]
    q = jnp.broadcast_to(jnp.asarray(q, dtype), (NX,))
    q_final = jnp.broadcast_to(jnp.asarray(q_final, dtype), (NX,))
    u_lb, u_ub = force_bounds(plan.contact, fz_max, f_xy_max)
    return CentroidalOCP(
        mass=jnp.asarray(mass, dtype), inertia=jnp.asarray(inertia, dtype),
        dt=jnp.asarray(dt, dtype), foot_pos=plan.foot_pos.astype(dtype), contact=plan.contact,
        x_ref=reference_state(jnp.asarray(v_cmd, dtype), horizon, com_height, dtype),
        q=q, q_final=q_final, r=jnp.broadcast_to(jnp.asarray(r, dtype), (NU,)),
        u_lb=u_lb.astype(dtype), u_ub=u_ub.astype(dtype))


def _check(ocp: CentroidalOCP, x0, us_init):
    """Static shape checks and, for concrete inputs, value checks. Raises ValueError."""
    T = ocp.foot_pos.shape[-3] if np.ndim(ocp.foot_pos) >= 3 else None
    expect = {
        "inertia": (3, 3), "foot_pos": (T, 4, 3), "contact": (T, 4), "x_ref": (T + 1, NX)
        if T is not None else None, "q": (NX,), "q_final": (NX,), "r": (NU,),
        "u_lb": (T, NU), "u_ub": (T, NU),
    }
    if T is None:
        raise ValueError(f"foot_pos must be [T, 4, 3], got shape {np.shape(ocp.foot_pos)}")
    for name, shape in expect.items():
        got = tuple(np.shape(getattr(ocp, name)))
        if got != shape:
            raise ValueError(f"CentroidalOCP.{name} must have shape {list(shape)}, got {list(got)}")
    for name in ("mass", "dt"):
        if np.ndim(getattr(ocp, name)) != 0:
            raise ValueError(f"CentroidalOCP.{name} must be a scalar, got shape "
                             f"{np.shape(getattr(ocp, name))}")
    if tuple(np.shape(x0)) != (NX,):
        raise ValueError(f"x0 must have shape [{NX}], got {list(np.shape(x0))}")
    if us_init is not None and tuple(np.shape(us_init)) != (T, NU):
        raise ValueError(f"us_init must have shape [{T}, {NU}], got {list(np.shape(us_init))}")
    if not isinstance(ocp.u_lb, jax.core.Tracer) and not isinstance(ocp.u_ub, jax.core.Tracer):
        bad = np.argwhere(np.asarray(ocp.u_lb) > np.asarray(ocp.u_ub))
        if bad.size:
            t, i = bad[0]
            raise ValueError(f"u_lb > u_ub at knot {t}, control {i}: "
                             f"{float(ocp.u_lb[t, i])} > {float(ocp.u_ub[t, i])}")
    for name in ("mass", "dt"):
        v = getattr(ocp, name)
        if not isinstance(v, jax.core.Tracer) and not float(v) > 0:
            raise ValueError(f"CentroidalOCP.{name} must be positive, got {float(v)}")


def solve(ocp: CentroidalOCP, x0, us_init=None, max_iterations: int = 100,
          tolerance: float | None = None, hessian: str = "gauss_newton",
          options: BoxDDPOptions | None = None, feedback=None,
          xs_guess=None) -> BoxDDPSolution:
    """Solve one centroidal OCP with BoxDDP from ``x0`` [12].

    ``us_init`` [T, 12] warm start (None: gravity compensation on the stance feet);
    ``feedback``: None or ``(xs_ref [T+1, 12], K [T, 12, 12])``, the first rollout then
    tracks ``xs_ref`` with gains ``K`` (a nearby solution's ``xs`` and ``K``, for ``x0``
    off it; :func:`vnqp.ocp.ddp.boxddp`). ``xs_guess`` [T+1, 12]: a state trajectory near
    the solution (e.g. :func:`state_guess` of the foothold plan), the first rollout then
    follows the LQR step linearised along it (:func:`vnqp.ocp.ddp.boxddp`).
    ``tolerance``: stop when the expected improvement of a step is below it (None: 1e-4 in
    float32, 1e-9 in float64). ``hessian``: the value expansion at the solution,
    "gauss_newton" (Crocoddyl's ``Vxx``) or "full" (adds ``V^x f^ux``; the Hessian of the
    optimal cost). jit-able; ``jax.vmap(solve)`` over ``(ocp, x0, us_init)`` is the batched
    solver. Shape errors and (for concrete inputs) ``u_lb > u_ub`` raise ``ValueError``;
    NaN inputs or a failed solve come back with ``converged = False`` and a ``status``.
    """
    _check(ocp, x0, us_init)
    if us_init is None:
        us_init = gravity_compensation(ocp.contact, ocp.mass).astype(jnp.result_type(x0))
    opts = (options or BoxDDPOptions())._replace(max_iterations=0, tolerance=None,
                                                  hessian=hessian)
    # The stopping rule travels as traced scalars: another iteration limit or tolerance
    # reuses the compiled solver instead of compiling BoxDDP again.
    dt = jnp.result_type(x0)
    tol = _ddp.default_tolerance(dt) if tolerance is None else tolerance
    stop = (jnp.asarray(max_iterations, jnp.int32), jnp.asarray(tol, dt))
    if feedback is not None:
        T = ocp.foot_pos.shape[-3]
        xs_ref, K_ref = feedback
        if np.shape(xs_ref) != (T + 1, NX) or np.shape(K_ref) != (T, NU, NX):
            raise ValueError(f"feedback must be (xs_ref [{T + 1}, {NX}], K [{T}, {NU}, {NX}]), "
                             f"got shapes {list(np.shape(xs_ref))}, {list(np.shape(K_ref))}")
        feedback = (jnp.asarray(xs_ref, dt), jnp.asarray(K_ref, dt))
    if xs_guess is not None:
        T = ocp.foot_pos.shape[-3]
        if np.shape(xs_guess) != (T + 1, NX):
            raise ValueError(f"xs_guess must have shape [{T + 1}, {NX}], got "
                             f"{list(np.shape(xs_guess))}")
        xs_guess = jnp.asarray(xs_guess, dt)
    return _solve(ocp, jnp.asarray(x0), jnp.asarray(us_init, dt), opts, stop, feedback,
                  xs_guess)


@functools.partial(jax.jit, static_argnames="options")
def _solve(ocp: CentroidalOCP, x0, us_init, options: BoxDDPOptions, stop,
           feedback=None, xs_guess=None) -> BoxDDPSolution:
    options = options._replace(max_iterations=stop[0], tolerance=stop[1])
    params = _Params(ocp, jnp.linalg.inv(ocp.inertia))
    return boxddp(_dynamics, _cost, _terminal_cost, x0, us_init, params, ocp.u_lb, ocp.u_ub,
                  options, feedback, xs_guess, DERIVATIVES)


def state_guess(plan: FootPlan, x0, com_height):
    """A state trajectory [T+1, 12] for ``xs_guess``: ``x0`` at knot 0, then the plan's
    CoM (``plan.com_plan`` in x/y, ``com_height``) and velocity (``plan.vel_plan``), level
    and not rotating: the motion the footholds were planned for."""
    x0 = jnp.asarray(x0)
    n = plan.com_plan.shape[0]
    xs = jnp.zeros((n, NX), x0.dtype).at[:, 2].set(com_height)
    xs = xs.at[:, 0:2].set(plan.com_plan[:, 0:2]).at[:, 6:8].set(plan.vel_plan[:, 0:2])
    return xs.at[0].set(x0)


def trajectory_cost(ocp: CentroidalOCP, xs, us):
    """Cost [] of a trajectory (xs [T+1, 12], us [T, 12]) under ``ocp``."""
    params = _Params(ocp, jnp.linalg.inv(ocp.inertia))
    return _ddp.trajectory_cost(_cost, _terminal_cost, xs, us, params)


def problem_from_config(plan, v_cmd, ocp: OCPConfig, *, robot=None, dtype=None):
    """The centroidal OCP over foothold ``plan`` (:class:`vnqp.gait.FootPlan`; only its
    ``foot_pos`` [T, 4, 3] and ``contact`` [T, 4] are read) under command ``v_cmd`` [2] with
    every setting of ``ocp`` (:data:`PROBLEM_FIELDS`); ``robot``: mass and inertia
    (:class:`vnqp.robot.RobotConstants`; None: ``ocp.robot``'s)."""
    dtype = dtype or plan.foot_pos.dtype
    robot = robot_constants(ocp.robot) if robot is None else robot
    q = jnp.asarray(ocp.q, dtype)
    return problem_from_plan(
        plan, v_cmd, mass=robot.mass, inertia=robot.inertia, dt=ocp.dt, q=q,
        q_final=ocp.q_final_factor * q, r=ocp.r, fz_max=ocp.fz_max, f_xy_max=ocp.f_xy_max,
        com_height=ocp.com_height, dtype=dtype)
